import numpy as np
import pytest

import dmpkit as dk

pytest.importorskip("sklearn", reason="needs the learning extra (scikit-learn)")
from dmpkit.learning import GMR, StiffnessProfile, StiffnessRunner, stiffness_along  # noqa: E402

K_MIN, K_MAX = 10.0, 1000.0


def _via_point_demos(n=8, seed=0):
    """Demonstrations that differ at the start (and a little at the end), agree at s = 0.5."""
    rng = np.random.default_rng(seed)
    demos = []
    for j in range(n):
        m = 120 + 15 * j
        s = np.linspace(0, 1, m)
        a = rng.normal(size=2) * 0.15
        y = np.stack([s, np.sin(np.pi * s)], 1) + a * ((1 - 2 * s) ** 2)[:, None]
        y += 1e-3 * rng.normal(size=(m, 2))
        demos.append(dk.Trajectory(s * (1 + 0.1 * j), y))
    return demos


@pytest.fixture(scope="module")
def profile():
    return StiffnessProfile(GMR(7).fit(_via_point_demos()), K_MIN, K_MAX)


def test_stiffness_is_highest_at_the_via_point_and_within_bounds(profile):
    s = np.linspace(0, 1, 201)
    k = profile.stiffness(s)
    assert k.shape == (201, 2, 2)
    assert np.allclose(k, np.swapaxes(k, 1, 2))
    eig = np.linalg.eigvalsh(k)
    assert np.all(eig >= K_MIN * (1 - 1e-9)) and np.all(eig <= K_MAX * (1 + 1e-9))
    softest = eig[:, 0]  # the stiffness in the most compliant direction
    assert abs(s[np.argmax(softest)] - 0.5) <= 0.1
    assert softest[np.argmin(np.abs(s - 0.5))] > 3 * softest[0]
    # the component matrices are clipped inverse covariances
    ev = np.linalg.eigvalsh(profile.components)
    assert np.all(ev >= K_MIN * (1 - 1e-9)) and np.all(ev <= K_MAX * (1 + 1e-9))


def test_damping_rule_is_critical(profile):
    k, d = profile.gains(np.linspace(0, 1, 11))
    assert np.allclose(d @ d, 4.0 * k)  # D = 2 sqrt(K)
    half = StiffnessProfile(profile.gmr, K_MIN, K_MAX, damping_ratio=0.5)
    assert np.allclose(half.gains([0.3])[1], 0.5 * profile.gains([0.3])[1])


def test_runner_wrapper_reports_the_models_gains(profile):
    dmp = profile.gmr.fit_dmp(30)
    run = StiffnessRunner(dmp.runner(), profile)
    states = [run.state] + [run.step(0.01) for _ in range(60)]
    for state, k, d in states:
        assert state.y.shape == (2,)
        k_model, d_model = profile.at_time(state.t, dmp.duration)
        assert np.allclose(k, k_model[0], rtol=1e-9, atol=1e-9)
        assert np.allclose(d, d_model[0], rtol=1e-9, atol=1e-9)
    out = dmp.rollout()
    k_path, _ = stiffness_along(profile, out)
    assert k_path.shape == (out.t.size, 2, 2)


def test_save_load_and_bad_bounds(tmp_path, profile):
    dk.save(profile, tmp_path / "k.json")
    back = dk.load(tmp_path / "k.json")
    assert np.array_equal(back.stiffness([0.2, 0.7]), profile.stiffness([0.2, 0.7]))
    with pytest.raises(dk.InvalidInputError, match="k_max"):
        StiffnessProfile(profile.gmr, 100.0, 10.0)
    with pytest.raises(dk.InvalidInputError, match="k_min"):
        StiffnessProfile(profile.gmr, np.nan, 10.0)


def test_at_rest_at_the_goal_the_stiffness_stays_that_of_the_end(profile):
    """The runner's s = -ln(x) / alpha_x keeps growing after the movement: clipped at 1."""
    dmp = profile.gmr.fit_dmp(30)
    run = StiffnessRunner(dmp.runner(), profile)
    dt, tau = 0.01, dmp.duration
    k_end = profile.stiffness([1.0])[0]
    after = []
    for _ in range(int(round(3 * tau / dt))):
        state, k, d = run.step(dt)
        if state.t >= tau:
            after.append((k, d))
    assert len(after) > 100
    for k, d in after:
        assert np.allclose(k, k_end, rtol=1e-12, atol=0)
        assert np.allclose(d @ d, 4.0 * k_end)
    # the same for the profile in seconds and in phase
    k_t, _ = profile.at_time([tau, 2 * tau, 3 * tau], tau)
    assert np.allclose(k_t, k_end, rtol=1e-12, atol=0)
    assert np.allclose(profile.stiffness([1.5, 3.0, 100.0]), k_end, rtol=1e-12, atol=0)
    assert np.allclose(profile.stiffness([-1.0]), profile.stiffness([0.0]), rtol=1e-12, atol=0)


def test_runner_and_profile_arguments_are_checked(profile):
    dmp = profile.gmr.fit_dmp(30)
    with pytest.raises(dk.InvalidInputError, match="runner must be a dmpkit Runner"):
        StiffnessRunner(None, profile)
    with pytest.raises(dk.InvalidInputError, match="arguments are StiffnessRunner"):
        StiffnessRunner(profile, dmp.runner())
    with pytest.raises(dk.InvalidInputError, match="profile must be a StiffnessProfile"):
        StiffnessRunner(dmp.runner(), profile.gmr)
    with pytest.raises(dk.InvalidInputError, match="gmr must be a fitted GMR"):
        StiffnessProfile(None, K_MIN, K_MAX)
    with pytest.raises(dk.InvalidInputError, match="t must be a number or a 1-D array"):
        profile.at_time(np.zeros((2, 2)))

"""Coupling defects found by a new-user trial: ExpectedSignal and ForceSlowdown validation."""

import numpy as np
import pytest

import dmpkit as dk
from dmpkit.couplings import Context, ExpectedSignal, ForceFeedback, ForceSlowdown


@pytest.fixture(scope="module")
def signal():
    phases = [np.linspace(1, 0.01, 200) for _ in range(3)]
    rng = np.random.default_rng(0)
    signals = [
        np.stack([np.sin(3 * p), p], 1) + 0.01 * rng.standard_normal((200, 2)) for p in phases
    ]
    return ExpectedSignal(20).fit(phases, signals)


def _ctx(phase, force):
    z = np.zeros(3)
    return Context(0.0, phase, z, z, z, z, 1.0, {"force": np.asarray(force, float)})


def test_expected_signal_refuses_bad_phases_and_signals(signal):
    # old: NaN phase or signal gave False / NaN instead of an error; a wrong length a
    # broadcast ValueError
    for bad in (np.nan, np.inf, 0.0, -0.1, 1.5, "a"):
        with pytest.raises(dk.InvalidInputError, match="phase"):
            signal.is_anomalous(bad, [0.0, 0.5])
        with pytest.raises(dk.InvalidInputError, match="phase"):
            signal.mean(bad)
        with pytest.raises(dk.InvalidInputError, match="phase"):
            signal.std(bad)
    for bad in ([np.nan, 0.5], [0.0, 0.5, 1.0], [0.0], "a"):
        with pytest.raises(dk.InvalidInputError, match="signal"):
            signal.is_anomalous(0.5, bad)
    with pytest.raises(dk.InvalidInputError, match="n_std"):
        signal.is_anomalous(0.5, [0.0, 0.5], n_std=np.nan)
    # the valid calls still work, arrays of phases included
    assert signal.mean(np.array([0.2, 1.0])).shape == (2, 2)
    assert not signal.is_anomalous(0.5, [np.sin(1.5), 0.5])
    assert signal.is_anomalous(0.5, [np.sin(1.5) + 0.5, 0.5])


def test_expected_signal_fit_and_unfitted_errors():
    empty = ExpectedSignal(10)
    for call in (lambda: empty.is_anomalous(0.5, [0.0]), lambda: empty.mean(0.5)):
        with pytest.raises(dk.InvalidInputError, match="not fitted"):
            call()
    with pytest.raises(dk.InvalidInputError, match="phases is empty"):
        empty.fit([], [])
    with pytest.raises(dk.InvalidInputError, match="phases"):
        empty.fit([np.linspace(1, 0, 5)], [np.zeros(5)])  # phase 0 is outside (0, 1]
    with pytest.raises(dk.InvalidInputError, match=r"signals\[0\] has 4 samples"):
        empty.fit([np.linspace(1, 0.1, 5)], [np.zeros(4)])
    with pytest.raises(dk.InvalidInputError, match="signals"):
        empty.fit([np.linspace(1, 0.1, 5)], [[np.nan] * 5])
    with pytest.raises(dk.InvalidInputError, match=r"signals\[1\] has 3 components"):
        empty.fit([np.linspace(1, 0.1, 5)] * 2, [np.zeros((5, 2)), np.zeros((5, 3))])
    # an unfitted model given to the force couplings says so at the first force
    fb = ForceFeedback(expected=ExpectedSignal(10))
    with pytest.raises(dk.InvalidInputError, match="not fitted"):
        fb.acceleration(_ctx(0.5, [1.0, 0.0, 0.0]))


def test_force_couplings_use_the_expected_signal_at_the_runners_phase(signal):
    jac = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    fb = ForceFeedback(jacobian=jac, expected=signal)
    assert np.allclose(fb.acceleration(_ctx(0.5, signal.mean(0.5) + [1.0, 0.0])), [1, 0, 0])
    slow = ForceSlowdown(gain=1.0, expected=signal)
    with pytest.raises(dk.InvalidInputError, match="expected has 2 components"):
        slow.phase_rate(_ctx(0.5, np.zeros(3)))
    assert slow.phase_rate(_ctx(0.5, signal.mean(0.5))) == pytest.approx(1.0)


def test_force_slowdown_torque_indices_are_checked():
    # old: torque_indices=[7] was accepted and raised IndexError at the first step;
    # torque_indices='a' a bare ValueError
    for bad in ("a", 3, [1.5], [-1], [True], [1, 1]):
        with pytest.raises(dk.InvalidInputError, match="torque_indices"):
            ForceSlowdown(gain=1.0, max_force=1.0, max_torque=1.0, torque_indices=bad)
    slow = ForceSlowdown(gain=1.0, max_force=1.0, max_torque=1.0, torque_indices=[7])
    with pytest.raises(dk.InvalidInputError, match=r"torque_indices \[7\].*6 components"):
        slow.phase_rate(_ctx(0.5, np.full(6, 5.0)))
    ok = ForceSlowdown(gain=1.0, max_force=1.0, max_torque=0.1, torque_indices=np.array([3, 4]))
    assert ok.phase_rate(_ctx(0.5, [0.5, 0.5, 0.5, 0.05, 0.05, 0.05])) == 1.0
    assert ok.phase_rate(_ctx(0.5, [0.5, 0.5, 0.5, 0.05, 0.2, 0.05])) < 1.0
    # the real stepping path
    t = np.linspace(0.0, 1.0, 100)
    dmp = dk.DMP(10).fit(dk.Trajectory(t, np.c_[t, t**2, t]))
    run = dmp.runner(couplings=[slow])
    with pytest.raises(dk.InvalidInputError, match="torque_indices"):
        run.step(0.01, force=np.full(6, 5.0))


def _reach_with_sphere_near_goal(strength_of):
    """docs/scripts/accuracy.py's 3-D reach; a sphere of radius 15 % of the extent whose
    surface is 10 % of the extent from the goal: distances from the goal (fractions of the
    extent) over the last two durations of 12, and the closest approach to the surface."""
    duration, goal = 1.5, np.array([0.4, 0.1, -0.2])
    t = np.linspace(0, duration, 1000)
    s = t / duration
    y = np.outer(10 * s**3 - 15 * s**4 + 6 * s**5, goal)
    y += 0.08 * (np.sin(np.pi * s) ** 2)[:, None] * np.sin(np.outer(2 * np.pi * s, [1, 2, 3]) + 0.3)
    dmp = dk.DMP(50).fit(dk.Trajectory(t, y))
    ext = dmp.extent
    u = (y[750] - dmp.goal) / np.linalg.norm(y[750] - dmp.goal)
    centre, radius, q = dmp.goal + 0.25 * ext * u, 0.15 * ext, 0.1 * ext
    field = dk.PotentialField(centre, radius, strength=strength_of(ext, q, dmp.damping))
    out = dmp.runner(couplings=[field]).run(0.01, end_time=12 * duration)
    near = np.linalg.norm(out.y[-300:] - dmp.goal, axis=1) / ext
    return near, (np.min(np.linalg.norm(out.y - centre, axis=1)) - radius) / ext


def test_potential_field_near_a_goal_follows_the_documented_strength_rule():
    # strength = extent^2 keeps circling 2.0-2.4 % of the extent from the goal (the
    # velocity-dependent U makes -grad U do positive work); 2 D q^2 converges
    near, _ = _reach_with_sphere_near_goal(lambda ext, q, d: ext**2)
    assert 0.015 < near.min() and near.max() < 0.03
    near, clearance = _reach_with_sphere_near_goal(lambda ext, q, d: min(ext**2, 2 * d * q**2))
    assert near.max() < 1e-6 and clearance > 0.05

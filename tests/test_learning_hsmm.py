import numpy as np
import pytest

import dmpkit as dk

pytest.importorskip("sklearn", reason="needs the learning extra (scikit-learn)")
from dmpkit.learning import GMR, HSMM, reproduce  # noqa: E402

DT = 0.01


@pytest.fixture(scope="module")
def hsmm():
    rng = np.random.default_rng(0)
    demos = []
    for j in range(5):
        s = np.linspace(0, 1, 200)
        arc = np.stack([np.cos(np.pi * s), np.sin(np.pi * s)], 1) * (1 + 0.03 * rng.normal())
        demos.append(dk.Trajectory(s * (1.0 + 0.05 * j), arc + 0.01 * rng.normal(size=2)))
    model = HSMM(GMR(8).fit(demos), demos, DT)
    model._demos = demos
    return model


def test_free_reproduction_visits_the_states_in_order_and_reaches_the_goal(hsmm):
    x, h = reproduce(hsmm, 400)
    state = np.argmax(h, axis=1)
    assert np.all(np.diff(state) >= 0) and state[-1] == hsmm.n_states - 1
    assert np.linalg.norm(x[-1] - hsmm.targets[-1]) < 1e-2


def test_after_a_spatial_perturbation_hsmm_resumes_where_time_weighting_skips(hsmm):
    free, _ = reproduce(hsmm, 400)
    hold = (30, 90, free[30])  # held in place from 0.3 s to 0.9 s
    missed = hsmm.means[3:5]  # the states the clock passes during the hold
    results = {}
    for weighting in ("hsmm", "time"):
        x, h = reproduce(hsmm, 400, weighting=weighting, hold=hold)
        after = x[hold[1] :]
        closest = np.linalg.norm(after[:, None, :] - missed[None], axis=2).min(axis=0)
        results[weighting] = (x, h, closest)
    x, h, closest = results["hsmm"]
    # the state estimate stays with the position during the hold ...
    assert np.argmax(h[hold[1] - 1]) <= 3
    # ... so the reproduction resumes from there, passes through the states missed
    assert np.all(closest < 0.02)
    assert np.linalg.norm(x[-1] - hsmm.targets[-1]) < 1e-2  # and still reaches the goal
    x_t, h_t, closest_t = results["time"]
    assert np.argmax(h_t[hold[1] - 1]) >= 5  # time weighting has moved on with the clock
    assert np.all(closest_t > 0.2)  # it cuts the corner
    assert np.linalg.norm(x_t[-1] - hsmm.targets[-1]) < 1e-2


def test_a_weaker_observation_lets_the_durations_drive(hsmm):
    def arrival(model):
        _, h = reproduce(model, 400)
        return np.argmax(np.argmax(h, axis=1) == model.n_states - 1)

    light = HSMM(hsmm.gmr, hsmm._demos, DT, observation_weight=0.1)
    assert arrival(light) < 0.7 * arrival(hsmm)


def test_forward_variable_is_normalized_and_save_load(hsmm, tmp_path):
    hsmm.reset()
    for x in np.linspace(hsmm.means[0], hsmm.means[-1], 50):
        h = hsmm.step(x)
        assert h.shape == (hsmm.n_states,) and abs(h.sum() - 1) < 1e-12
    dk.save(hsmm, tmp_path / "h.json")
    back = dk.load(tmp_path / "h.json")
    a, _ = reproduce(hsmm, 100)
    b, _ = reproduce(back, 100)
    assert np.allclose(a, b)
    with pytest.raises(dk.InvalidInputError, match="x contains NaN"):
        hsmm.step([np.nan, 0.0])
    with pytest.raises(dk.InvalidInputError, match="weighting"):
        reproduce(hsmm, 10, weighting="space")


def test_bad_model_input_names_the_argument(hsmm):
    demos, gmr = hsmm._demos, hsmm.gmr
    with pytest.raises(dk.InvalidInputError, match=r"demonstrations\[0\] is a ndarray"):
        HSMM(gmr, [demos[0].y, demos[1].y], DT)
    three = [dk.Trajectory(d.t, np.c_[d.y, d.y[:, :1]]) for d in demos[:2]]
    with pytest.raises(dk.InvalidInputError, match=r"demonstrations\[0\] has 3 dimensions"):
        HSMM(gmr, three, DT)
    for d_max in (0.5, 0, -2, "10"):
        with pytest.raises(dk.InvalidInputError, match="d_max"):
            HSMM(gmr, demos, DT, d_max=d_max)
    with pytest.raises(dk.InvalidInputError, match="gmr must be a fitted GMR"):
        HSMM(demos, gmr, DT)
    with pytest.raises(dk.InvalidInputError, match="min_duration_std"):
        HSMM(gmr, demos, DT, min_duration_std=-1)
    # a single Trajectory is one demonstration
    one = HSMM(gmr, demos[0], DT)
    assert one.n_states == hsmm.n_states and np.all(one.duration_std >= 1.0)
    assert HSMM(gmr, demos, DT, d_max=40).d_max == 40


def test_bad_reproduction_input_names_the_argument(hsmm):
    for n_steps in (-5, 0, 2.5, "20"):
        with pytest.raises(dk.InvalidInputError, match="n_steps"):
            reproduce(hsmm, n_steps)
    with pytest.raises(dk.InvalidInputError, match=r"hold must be a tuple"):
        reproduce(hsmm, 20, hold=(2, 5))
    with pytest.raises(dk.InvalidInputError, match=r"hold\[2\] \(position\) must have length 2"):
        reproduce(hsmm, 20, hold=(2, 5, [1, 2, 3]))
    with pytest.raises(dk.InvalidInputError, match=r"hold\[2\] \(position\) must be one"):
        reproduce(hsmm, 20, hold=(2, 5, [[1, 2], [3, 4]]))
    with pytest.raises(dk.InvalidInputError, match=r"hold\[0\]"):
        reproduce(hsmm, 20, hold=(-1, 5, [0, 0]))
    with pytest.raises(dk.InvalidInputError, match=r"step_to \(2\) must be at least"):
        reproduce(hsmm, 20, hold=(5, 2, [0, 0]))
    with pytest.raises(dk.InvalidInputError, match="hsmm must be an HSMM"):
        reproduce(hsmm.gmr, 20)
    with pytest.raises(dk.InvalidInputError, match="start must be one position"):
        reproduce(hsmm, 20, start=[[0, 0], [1, 1]])
    with pytest.raises(dk.InvalidInputError, match="x must be one position"):
        hsmm.step(np.zeros((3, 2)))
    hsmm.reset()
    x, _ = reproduce(hsmm, 20, hold=(2, 5, (0.5, 0.25)))
    assert np.array_equal(x[2:5], [[0.5, 0.25]] * 3)


def test_targets_are_checked_when_assigned_and_before_a_reproduction(hsmm):
    from dmpkit.errors import InvalidInputError

    original = hsmm.targets.copy()
    try:
        moved = original.copy()
        moved[-1] += [0.3, -0.2]  # a new goal: the reproduction ends there
        hsmm.targets = moved
        x, _ = reproduce(hsmm, 400)
        assert np.linalg.norm(x[-1] - moved[-1]) < 1e-2
        with pytest.raises(InvalidInputError, match=r"targets must have shape \(8, 2\)"):
            hsmm.targets = moved[:, :1]
        with pytest.raises(InvalidInputError, match="targets must be finite"):
            hsmm.targets = np.full_like(moved, np.nan)
        with pytest.raises(InvalidInputError, match="targets must be numbers"):
            hsmm.targets = [["a", "b"]] * 8
        hsmm.targets[2] = np.nan  # a row changed in place escapes the setter
        with pytest.raises(InvalidInputError, match="targets must be finite"):
            reproduce(hsmm, 10)
    finally:
        hsmm.targets = original

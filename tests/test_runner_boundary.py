"""What a runner accepts at its boundary: couplings, one point (not a batch), measurements."""

import numpy as np
import pytest
from conftest import smooth_demo

import dmpkit as dk


@pytest.fixture(scope="module")
def dmp():
    return dk.DMP(20).fit(smooth_demo(300))


def test_one_coupling_needs_no_list(dmp):
    # a single coupling raised "not iterable" deep in the runner
    obstacle = dk.ObstacleAvoidance(dmp.rollout().y[150] + 0.01, 0.02, gamma=3000.0)
    listed = dmp.rollout(couplings=[obstacle])
    single = dmp.rollout(couplings=obstacle)
    assert np.array_equal(single.y, listed.y)
    assert np.max(np.abs(single.y - dmp.rollout().y)) > 1e-4  # it acts
    run = dmp.runner()
    run.couplings = obstacle
    assert run.couplings == (obstacle,)


def test_couplings_are_changed_by_assignment_only(dmp):
    run = dmp.runner()
    with pytest.raises(AttributeError):  # a tuple: appending 3 failed at the next step
        run.couplings.append(3)
    for bad in (3, "obstacle", [dk.ObstacleAvoidance([0.0, 0.0, 0.0]), 3]):
        with pytest.raises(dk.InvalidInputError, match="oupling"):
            run.couplings = bad
    assert run.couplings == ()


@pytest.mark.parametrize("name", ["goal", "start", "start_velocity"])
def test_a_runner_takes_one_point_not_a_batch(dmp, name):
    with pytest.raises(dk.InvalidInputError, match=rf"{name} must be one point of shape \(3,\)"):
        dmp.runner(**{name: np.zeros((2, 3))})
    run = dmp.runner()
    if name == "goal":
        with pytest.raises(dk.InvalidInputError, match="goal must be one point"):
            run.goal = np.zeros((1, 3))
    with pytest.raises(dk.InvalidInputError, match="y must be one point"):
        run.step(0.001, y=np.zeros((2, 3)))


def test_a_measurement_no_coupling_reads_is_an_error_without_couplings_too(dmp):
    # with no coupling at all, step(dt, forces=F) was silently ignored
    run = dmp.runner()
    with pytest.raises(dk.InvalidInputError, match="measurement 'forces' is read by no coupling"):
        run.step(0.001, forces=[1.0, 2.0, 3.0])
    with pytest.raises(dk.InvalidInputError, match="measurement 'force'"):
        run.step(0.001, y=run.state.y, force=[1.0, 2.0, 3.0])
    state = run.step(0.001)  # the runner is unharmed
    np.testing.assert_allclose(state.y, dmp.rollout(dt=0.001).y[1], rtol=0, atol=1e-12)


def test_the_rhythmic_runner_refuses_unread_measurements_and_batches():
    t = np.linspace(0.0, 2.0, 400)
    orbit = np.stack([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)], 1)
    rhythmic = dk.RhythmicDMP(20).fit(dk.Trajectory(t, orbit))
    run = rhythmic.runner()
    with pytest.raises(dk.InvalidInputError, match="measurement 'forces' is read by no coupling"):
        run.step(0.001, forces=[1.0, 2.0])
    with pytest.raises(dk.InvalidInputError, match="y must be one point"):
        run.step(0.001, y=np.zeros((2, 2)))
    with pytest.raises(dk.InvalidInputError, match="baseline must be one point"):
        rhythmic.runner(baseline=np.zeros((3, 2)))
    with pytest.raises(dk.InvalidInputError, match="samples, more than dmpkit builds"):
        rhythmic.rollout(duration=1e6, dt=1e-3)


@pytest.mark.parametrize(
    "bad, says",
    [([1, "2", 3], "got text"), ([b"1", 2, 3], "got text"), ([1, None, 3], "got None")],
)
def test_a_point_given_as_text_is_refused_not_parsed(dmp, bad, says):
    # numpy's float conversion parsed [1, "2", 3] as the goal (1, 2, 3) and ran with it
    with pytest.raises(dk.InvalidInputError, match=f"goal must be numbers, {says}"):
        dmp.rollout(goal=bad)
    run = dmp.runner()
    with pytest.raises(dk.InvalidInputError, match=f"goal must be numbers, {says}"):
        run.goal = bad
    with pytest.raises(dk.InvalidInputError, match=f"y must be numbers, {says}"):
        run.step(0.001, y=bad)
    from fractions import Fraction

    # numbers of other kinds are numbers
    got = dmp.rollout(goal=[Fraction(1, 2), 1, np.float32(2)]).y
    assert np.array_equal(got, dmp.rollout(goal=np.array([0.5, 1.0, 2.0])).y)


@pytest.mark.parametrize("formulation", ["goal_tangent", "ude"])
@pytest.mark.parametrize("bad", [["1", "0", "0", "0"], [1.0, "0", 0, 0], [1.0, None, 0, 0]])
def test_a_measured_quaternion_given_as_text_is_refused(formulation, bad):
    # the quaternion runner's float path parsed ["1", "0", "0", "0"] and ran with it
    from dmpkit.spaces import UnitQuaternion, quat_exp

    t = np.linspace(0.0, 1.0, 100)
    s = t * t * (3 - 2 * t)
    q = quat_exp(np.stack([0.3 * s, 0.1 * s, -0.2 * s], 1))
    run = dk.DMP(10, formulation, space=UnitQuaternion()).fit(dk.Trajectory(t, q)).runner()
    with pytest.raises(dk.InvalidInputError, match="y must be numbers, got (text|None)"):
        run.step(0.002, y=bad)
    assert np.all(np.isfinite(run.step(0.002, y=[1.0, 0, 0, 0]).y))  # numbers in a list: fine

"""The execution loop: DMP runner -> WDLS IK -> robot -> measured pose -> runner."""

import math

import numpy as np
import pytest

pytest.importorskip("pinocchio")

import dmpkit as dk  # noqa: E402
from dmpkit.couplings import Coupling  # noqa: E402
from dmpkit.errors import InvalidInputError  # noqa: E402
from dmpkit.robot import models  # noqa: E402
from dmpkit.robot.execute import KinematicRobot, execute  # noqa: E402
from dmpkit.robot.planar import PlanarArm  # noqa: E402
from dmpkit.spaces import Pose, UnitQuaternion, quat_exp, quat_multiply  # noqa: E402


def smooth(t, duration):
    s = np.clip(t / duration, 0, 1)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


@pytest.fixture(scope="module")
def panda():
    return models.panda()


@pytest.fixture(scope="module")
def pose_dmp(panda):
    """A 1 s Pose DMP from the ready pose: 0.2 m along a curve, turning 0.6 rad."""
    x0 = panda.forward(panda.home)
    t = np.linspace(0.0, 1.0, 401)
    s = smooth(t, 1.0)
    pos = x0[:3] + np.stack([0.12 * s, 0.15 * np.sin(np.pi * s), -0.08 * s], 1)
    quat = quat_multiply(quat_exp(np.stack([0.3 * s, -0.2 * s, 0.45 * s], 1)), x0[3:])
    demo = dk.Trajectory(t, np.concatenate([pos, quat], 1))
    return dk.DMP(n_basis=30, space=Pose()).fit(demo)


def position_dmp(start, goal, duration=1.0, bump=(0.0, 0.0, 0.05)):
    t = np.linspace(0.0, duration, 201)
    s = smooth(t, duration)
    y = start + np.outer(s, np.asarray(goal) - start) + np.outer(np.sin(np.pi * s), bump)
    return dk.DMP(n_basis=20).fit(dk.Trajectory(t, y))


def test_pose_dmp_tracking_on_the_kinematic_panda_at_1khz(panda, pose_dmp):
    robot = KinematicRobot(panda)
    log = execute(pose_dmp.runner(), robot, dt=0.001, end_time=1.0)
    assert log.mode == "pose" and log.t.size == 1001
    assert log.position_error.max() <= 1e-4, log.position_error.max()
    assert log.orientation_error.max() <= 1e-3, log.orientation_error.max()
    # final pose: within 1e-5 m of the DMP's final point and of its goal
    assert log.final_position_error <= 1e-5
    assert np.linalg.norm(log.measured[-1, :3] - pose_dmp.goal[:3]) <= 1e-5
    assert log.reached
    # joint limits never exceeded, joint velocities within their limits, no NaN
    assert np.all(log.joints >= panda.lower) and np.all(log.joints <= panda.upper)
    assert np.all(np.abs(log.joint_velocities) <= panda.velocity_limit * (1 + 1e-12))
    assert np.all(np.isfinite(log.joints))
    # the log holds what the robot did: measured = forward kinematics of the measured joints
    np.testing.assert_allclose(log.measured[500], panda.forward(log.joints[500]), atol=1e-12)
    # the feedback dead band (the fast path for 1 kHz) tracks the same
    fast = execute(
        pose_dmp.runner(), KinematicRobot(panda), dt=0.001, end_time=1.0, feedback_tolerance=1e-5
    )
    assert fast.position_error.max() <= 1e-4 and fast.orientation_error.max() <= 1e-3
    np.testing.assert_allclose(fast.measured[-1], log.measured[-1], atol=1e-5)
    assert np.linalg.norm(fast.measured[-1, :3] - pose_dmp.goal[:3]) <= 1e-5


def test_stretching_past_the_workspace_keeps_velocities_in_limits(panda):
    """The goal lies 1.3 m out: the arm passes into the stretched (singular) configuration,
    the damping takes over, joint velocities stay within limits, nothing is NaN, the run is
    flagged as not reached (best effort: the tip as close as the arm gets)."""
    x0 = panda.forward(panda.home)[:3]
    goal = np.array([1.3, 0.0, 0.45])
    dmp = position_dmp(x0, goal, duration=1.0, bump=(0, 0, 0))
    log = execute(dmp.runner(), KinematicRobot(panda), dt=0.002, end_time=1.5)
    assert log.mode == "position"
    assert np.all(np.isfinite(log.joints)) and np.all(np.isfinite(log.joint_velocities))
    assert np.all(np.abs(log.joint_velocities) <= panda.velocity_limit * (1 + 1e-12))
    assert np.all(log.joints >= panda.lower) and np.all(log.joints <= panda.upper)
    assert log.damped.any()
    assert not log.reached
    reach = np.linalg.norm(log.measured[-1] - goal)
    assert 0.3 < reach < 0.6  # stretched towards the goal (the Panda reaches ~0.85 m)


def test_held_robot_makes_the_dmp_wait_and_finish(panda):
    """Hold the arm from 0.3 s to 0.8 s: with the measured pose fed back the phase slows
    down (phase stopping), and after the release the movement finishes at the goal."""
    x0 = panda.forward(panda.home)[:3]
    goal = x0 + np.array([0.15, -0.1, -0.1])
    dmp = position_dmp(x0, goal)

    def hold(t, state, robot):
        if abs(t - 0.3) < 1e-9:
            robot.hold()
        if abs(t - 0.8) < 1e-9:
            robot.release()

    phases = {}
    for feedback, tol in ((True, 0.0), (True, 1e-5), (False, 0.0)):
        robot = KinematicRobot(panda)
        log = execute(
            dmp.runner(),
            robot,
            dt=0.002,
            end_time=2.5,
            feedback=feedback,
            feedback_tolerance=tol,
            callback=hold,
        )
        i, j = np.searchsorted(log.t, [0.3, 0.8])
        phases[feedback, tol] = log.phase[j] / log.phase[i]
        assert np.all(np.isfinite(log.joints))
        assert np.all(np.abs(log.joint_velocities) <= panda.velocity_limit * (1 + 1e-12))
        if feedback:
            assert np.linalg.norm(log.measured[-1] - goal) < 1e-3
    # the phase runs on while held without feedback; with it, it (nearly) waits, also with
    # the dead band (the held robot's error exceeds it at once)
    nominal = phases[False, 0.0]
    assert phases[True, 0.0] > nominal + 0.5 * (1 - nominal)
    assert phases[True, 1e-5] > nominal + 0.5 * (1 - nominal)


def test_goal_change_during_the_run_reaches_the_new_goal(panda):
    x0 = panda.forward(panda.home)[:3]
    dmp = position_dmp(x0, x0 + [0.1, 0.1, 0.0])
    new_goal = x0 + np.array([0.05, -0.15, -0.1])
    run = dmp.runner()

    def move(t, state, robot):
        if abs(t - 0.4) < 1e-9:
            run.goal = new_goal

    log = execute(run, KinematicRobot(panda), dt=0.002, end_time=2.5, callback=move)
    assert np.linalg.norm(log.measured[-1] - new_goal) < 1e-3
    assert log.position_error.max() < 1e-4


def test_joint_space_dmp_is_executed_directly(panda):
    t = np.linspace(0.0, 1.0, 201)
    s = smooth(t, 1.0)
    q_goal = panda.home + np.array([0.3, -0.2, 0.4, 0.3, -0.3, 0.2, 0.5])
    demo = dk.Trajectory(t, panda.home + np.outer(s, q_goal - panda.home))
    dmp = dk.DMP(n_basis=20).fit(demo)
    log = execute(dmp.runner(), KinematicRobot(panda), dt=0.002, end_time=1.0)
    assert log.mode == "joints"
    np.testing.assert_allclose(log.joints[1:], log.commanded[1:], atol=1e-12)
    np.testing.assert_allclose(log.joints[-1], q_goal, atol=1e-4)
    # a joint goal beyond a limit: commands are clipped into it and flagged
    beyond = dmp.runner(goal=np.where(np.arange(7) == 3, 0.3, q_goal))  # joint 4 upper limit 0
    # (joint 4 would move 2.4 rad in 1 s, over its 2.175 rad/s: the speed is scaled down too)
    log = execute(beyond, KinematicRobot(panda), dt=0.002, end_time=3.0)
    assert log.limit_clamped.any() and log.velocity_scaled.any()
    assert np.all(np.abs(log.joint_velocities) <= panda.velocity_limit * (1 + 1e-9))
    assert np.all(log.joints <= panda.upper) and np.all(log.joints >= panda.lower)


def test_planar_arm_plays_a_2d_dmp():
    arm = PlanarArm([0.6, 0.5])
    q0, _ = arm.inverse([0.7, 0.2])
    start = arm.forward(q0)
    t = np.linspace(0.0, 1.0, 201)
    s = smooth(t, 1.0)
    y = start + np.outer(s, [-0.4, 0.5]) + np.outer(np.sin(np.pi * s), [0.05, 0.05])
    dmp = dk.DMP(n_basis=20).fit(dk.Trajectory(t, y))
    # two dimensions and two joints: the mode must be named
    with pytest.raises(InvalidInputError, match="mode"):
        execute(dmp.runner(), KinematicRobot(arm, q0), dt=0.002)
    log = execute(dmp.runner(), KinematicRobot(arm, q0), dt=0.002, end_time=1.0, mode="position")
    assert log.mode == "position"
    assert log.position_error.max() < 1e-4
    np.testing.assert_allclose(log.measured[-1], y[-1], atol=1e-3)


def test_measurements_reach_the_couplings(panda):
    seen = []

    class Recorder(Coupling):
        def acceleration(self, ctx):
            seen.append(ctx.measurements.get("force"))
            return None

    x0 = panda.forward(panda.home)[:3]
    dmp = position_dmp(x0, x0 + [0.05, 0.0, 0.0])
    execute(
        dmp.runner(),
        KinematicRobot(panda),
        dt=0.01,
        end_time=0.1,
        couplings=[Recorder()],
        measurements=lambda robot: {"force": np.array([1.0, 2.0, 3.0])},
    )
    assert len(seen) >= 10 and all(np.array_equal(f, [1.0, 2.0, 3.0]) for f in seen)


def test_kinematic_robot_hold_and_release(panda):
    robot = KinematicRobot(panda)
    q1 = panda.home + 0.01
    robot.hold()
    robot.command(q1, np.ones(7), 0.01)
    np.testing.assert_array_equal(robot.joint_positions(), panda.home)
    robot.release()
    robot.command(q1, np.ones(7), 0.01)
    np.testing.assert_array_equal(robot.joint_positions(), q1)
    assert math.isclose(robot.t, 0.02) and robot.wrench() is None
    robot.command(panda.upper + 1.0, np.ones(7), 0.01)  # clipped into the limits
    np.testing.assert_array_equal(robot.joint_positions(), panda.upper)


def test_nan_measurement_is_an_error_naming_it(panda, pose_dmp):
    def break_sensor(t, state, robot):
        if t > 0.05:
            q = robot.joint_positions()
            q[2] = np.nan
            robot.set_joint_positions(q)

    with pytest.raises(InvalidInputError, match="measured joint positions .* NaN"):
        execute(pose_dmp.runner(), KinematicRobot(panda), dt=0.01, callback=break_sensor)


def test_bad_input(panda, pose_dmp):
    with pytest.raises(InvalidInputError, match="robot must have 'kinematics'"):
        execute(pose_dmp.runner(), object(), dt=0.01)
    t = np.linspace(0, 1, 50)
    quat = dk.DMP(n_basis=5, space=UnitQuaternion()).fit(
        dk.Trajectory(t, quat_exp(np.outer(t, [0.0, 0.0, 0.5])))
    )
    with pytest.raises(InvalidInputError, match="runner: a DMP on UnitQuaternion"):
        execute(quat.runner(), KinematicRobot(panda), dt=0.01)
    two = dk.DMP(n_basis=5).fit(dk.Trajectory(t, np.outer(t, [1.0, 2.0])))
    with pytest.raises(InvalidInputError, match="runner: its DMP has 2 dimensions"):
        execute(two.runner(), KinematicRobot(panda), dt=0.01)
    with pytest.raises(InvalidInputError, match="mode"):
        execute(pose_dmp.runner(), KinematicRobot(PlanarArm([1.0, 1.0])), dt=0.01)
    three = dk.DMP(n_basis=5).fit(dk.Trajectory(t, np.outer(t, [1.0, 2.0, 0.0])))
    # three numbers on a three-link planar arm are joints (its tip position has two)
    log = execute(three.runner(), KinematicRobot(PlanarArm([1.0, 1.0, 1.0])), dt=0.1, end_time=0.2)
    assert log.mode == "joints"
    with pytest.raises(InvalidInputError, match="dt"):
        execute(pose_dmp.runner(), KinematicRobot(panda), dt=-1.0)
    with pytest.raises(InvalidInputError, match="q0"):
        KinematicRobot(panda, np.zeros(3))

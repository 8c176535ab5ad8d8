"""Defects from the third user trial: phase stopping in physics, mode and model checks, joint
limits, obstacles, a closed simulation, and the ``dmpkit sim`` output folder."""

import argparse
import math
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("pinocchio")
pytest.importorskip("pybullet")

import dmpkit as dk  # noqa: E402
from dmpkit.errors import InvalidInputError  # noqa: E402
from dmpkit.robot import models, scenes  # noqa: E402
from dmpkit.robot.cli import MANIFEST, add_parser  # noqa: E402
from dmpkit.robot.execute import KinematicRobot, execute  # noqa: E402
from dmpkit.robot.kinematics import Kinematics  # noqa: E402
from dmpkit.robot.sim import PANDA_HOME, PybulletArm, Simulation  # noqa: E402
from dmpkit.robot.wholebody import MobileBase, WholeBody  # noqa: E402
from dmpkit.spaces import Pose, quat_exp, quat_log_of_product, quat_multiply  # noqa: E402

PANDA = models.panda(tip="panda_grasptarget")
DQ = np.array([0.3, 0.4, -0.2, 0.6, 0.2, -0.3, 0.4])  # the largest joint change 0.6 rad


def _min_jerk(t, duration):
    s = t / duration
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _joint_dmp(duration=2.0):
    t = np.linspace(0.0, duration, 401)
    demo = dk.Trajectory(t, PANDA_HOME + np.outer(_min_jerk(t, duration), DQ))
    return dk.DMP().fit(demo)


def _ideal_done_time(dmp, dt):
    """When the runner is done stepped without feedback (an ideal robot's run)."""
    run = dmp.runner()
    while not (run.t >= run.duration and run.done):
        run.step(dt)
    return run.t


@pytest.mark.parametrize("duration", [1.0, 2.0])
def test_a_joint_dmp_on_the_simulated_panda_finishes_at_its_nominal_time(duration):
    # the trial: a 2 s joint move tracked within ~1 mrad ran until max_time (7 s), done and
    # reached False, phase 0.12 at 2 s: the runner was fed the motors' lag every tick and its
    # pull accumulated it (sigma ~12 times the error), s about 0.2. Now only the error beyond
    # two ticks of the robot's own motion is fed. Seen: done at 1.004 / 2.004 s, the same
    # tick as without feedback; 7 of 481 ticks fed at 240 Hz
    dmp = _joint_dmp(duration)
    dt = 1.0 / 240.0
    with Simulation() as sim:
        log = execute(dmp.runner(), PybulletArm(sim), dt=dt)
    assert log.done and log.reached and log.info["stopped"] == "done", log
    assert log.t[-1] <= 1.1 * _ideal_done_time(dmp, dt), log
    i = int(np.searchsorted(log.t, duration))
    assert log.phase[i] <= 2.0 * math.exp(-dmp.alpha_phase), log.phase[i]  # nominal 0.01
    assert log.info["fed_ticks"] < 0.2 * (log.t.size - 1)
    # the arm follows: within one tick of its command's motion (seen 3.8 mrad at 0.9 rad/s)
    assert log.position_error.max() < 0.01
    assert np.linalg.norm(log.measured[-1] - dmp.goal) < 1e-3


def test_a_held_simulated_arm_still_makes_the_joint_dmp_wait():
    dmp = _joint_dmp(2.0)
    dt = 1.0 / 240.0
    hold_at, hold_for = 0.5, 1.0

    def hold(t, state, robot):
        if abs(t - hold_at) < dt / 2:
            robot.hold()
        elif abs(t - hold_at - hold_for) < dt / 2:
            robot.release()

    with Simulation() as sim:
        log = execute(dmp.runner(), PybulletArm(sim), dt=dt, callback=hold)
    i0 = int(np.searchsorted(log.t, hold_at + 0.05))
    i1 = int(np.searchsorted(log.t, hold_at + hold_for))
    advance = 1.0 - log.phase[i1] / log.phase[i0]
    nominal = 1.0 - math.exp(-dmp.alpha_phase * (log.t[i1] - log.t[i0]) / dmp.duration)
    assert advance < 0.25 * nominal, (advance, nominal)
    # the command waits with the arm (within 2 % of the extent), then the move completes
    gap = np.abs(log.commanded[i0:i1] - log.joints[i0:i1]).max()
    assert gap <= 0.02 * dmp.extent + 0.01, gap
    assert log.done and log.reached, log
    assert log.t[-1] > _ideal_done_time(dmp, dt) + 0.5 * hold_for


def test_a_held_kinematic_robot_makes_the_dmp_wait_and_the_reasons_are_reported():
    dmp = _joint_dmp(1.0)
    robot = KinematicRobot(PANDA, q0=PANDA_HOME)
    robot.hold()
    log = execute(dmp.runner(), robot, dt=0.01, max_time=2.0)
    assert not log.done and not log.reached and log.info["stopped"] == "max_time"
    # it waited (seen: phase 0.34 after 2 s, nominally 1e-4), the command with the robot
    assert log.phase[-1] > 0.2
    assert np.abs(log.commanded - log.joints).max() < 0.02 * dmp.extent  # seen 2.3 mrad
    log = execute(dmp.runner(), KinematicRobot(PANDA, q0=PANDA_HOME), dt=0.01)
    assert log.done and log.reached and log.info["stopped"] == "done"
    log = execute(dmp.runner(), KinematicRobot(PANDA, q0=PANDA_HOME), dt=0.01, end_time=0.5)
    assert not log.done and not log.reached and log.info["stopped"] == "end_time"


def test_feedback_lag_zero_feeds_every_tick_and_the_band_is_validated():
    dmp = _joint_dmp(1.0)
    robot = KinematicRobot(PANDA, q0=PANDA_HOME)
    log = execute(dmp.runner(), robot, dt=0.01, end_time=0.3, feedback_lag=0.0)
    # an ideal robot has no error: nothing beyond a zero band either
    assert log.info["feedback_lag"] == 0.0 and log.info["fed_ticks"] == 0
    with pytest.raises(InvalidInputError, match="feedback_lag"):
        execute(dmp.runner(), robot, dt=0.01, feedback_lag=-1.0)


def _pose_runner():
    x0 = PANDA.forward(PANDA.home)
    t = np.linspace(0.0, 1.0, 101)
    y = np.repeat(x0[None], t.size, 0)
    y[:, 0] += 0.1 * _min_jerk(t, 1.0)
    return dk.DMP(n_basis=10, space=Pose()).fit(dk.Trajectory(t, y)).runner()


def test_the_mode_must_fit_the_runner():
    robot = KinematicRobot(PANDA)
    # a Pose runner has 7 numbers, as many as the Panda's joints: it used to be accepted and
    # fail on a measured "quaternion" of norm 2.9
    with pytest.raises(InvalidInputError, match=r"mode='joints'.*Pose\(\).*mode='pose'"):
        execute(_pose_runner(), robot, mode="joints")
    with pytest.raises(InvalidInputError, match=r"mode='position'.*Pose\(\)"):
        execute(_pose_runner(), robot, mode="position")
    t = np.linspace(0.0, 1.0, 50)
    six = dk.DMP(n_basis=5).fit(dk.Trajectory(t, np.outer(t, np.ones(6))))
    with pytest.raises(InvalidInputError, match=r"mode='joints'.*7 dimensions.*6-dimensional"):
        execute(six.runner(), robot, mode="joints")
    seven = dk.DMP(n_basis=5).fit(dk.Trajectory(t, PANDA.home + np.outer(t, 0.1 * np.ones(7))))
    with pytest.raises(InvalidInputError, match=r"mode='pose'.*7-dimensional Euclidean"):
        execute(seven.runner(), robot, mode="pose")
    with pytest.raises(InvalidInputError, match=r"mode='position'.*3 dimensions"):
        execute(seven.runner(), robot, mode="position")
    assert execute(seven.runner(), robot, dt=0.01, end_time=0.1, mode="joints").mode == "joints"


def test_pybullet_arm_refuses_a_model_of_another_arm_or_tip():
    with Simulation(table=False) as sim:
        with pytest.raises(InvalidInputError, match="joints .* not the simulated robot's"):
            PybulletArm(sim, kinematics=models.iiwa())
        with pytest.raises(InvalidInputError, match="tip frame is 'panda_hand'"):
            PybulletArm(sim, kinematics=models.panda())  # default tip panda_grasptarget
        with pytest.raises(InvalidInputError, match="tip frame is 'panda_hand'"):
            PybulletArm(sim, kinematics=models.panda(), tip="panda_grasptarget")
        moved = models.panda(tip="panda_grasptarget")
        moved.placement = np.array([0.2, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
        with pytest.raises(InvalidInputError, match="tip pose at q0"):
            PybulletArm(sim, kinematics=moved)
        with pytest.raises(InvalidInputError, match="must be a dmpkit.robot.kinematics"):
            PybulletArm(sim, kinematics=object())
        # the right models are accepted
        assert PybulletArm(sim, kinematics=PANDA).kinematics is PANDA
        hand = models.panda()
        assert PybulletArm(sim, kinematics=hand, tip="panda_hand").kinematics is hand


def test_wholebody_obstacles_are_rows_of_x_y_and_a_non_negative_radius():
    arm = models.panda()
    with pytest.raises(InvalidInputError, match=r"shape \(k, 3\), got \(1, 2\).*radius"):
        WholeBody(arm, MobileBase(), obstacles=[[1.0, 2.0]])
    with pytest.raises(InvalidInputError, match="radius must be non-negative, got -0.5"):
        WholeBody(arm, MobileBase(), obstacles=[[1.0, 2.0, -0.5]])
    with pytest.raises(InvalidInputError, match="finite|NaN"):
        WholeBody(arm, MobileBase(), obstacles=[[1.0, np.nan, 0.5]])
    with pytest.raises(InvalidInputError, match=r"shape \(k, 3\), got \(3,\)"):
        WholeBody(arm, MobileBase(), obstacles=[1.0, 2.0, 0.5])
    given = np.array([[3.0, 4.0, 0.5], [0.0, -2.0, 0.0]])
    wb = WholeBody(arm, MobileBase(), obstacles=given)
    given[0, 2] = 9.0  # the caller's array is copied
    assert wb.obstacle_distance() == pytest.approx(2.0)  # the point at 2 m, not 5 - 0.5
    np.testing.assert_array_equal(wb.obstacles[0], [3.0, 4.0, 0.5])
    wb.obstacles = None
    assert wb.obstacle_distance() == math.inf


def test_a_closed_simulation_is_named_by_every_arm_method():
    sim = Simulation(table=False)
    arm = PybulletArm(sim)
    sim.close()
    calls = {
        "wrench": arm.wrench,
        "tip_pose": arm.tip_pose,
        "joint_positions": arm.joint_positions,
        "joint_velocities": arm.joint_velocities,
        "gripper_width": arm.gripper_width,
        "open_gripper": arm.open_gripper,
        "close_gripper": arm.close_gripper,
        "hold": arm.hold,
        "reset": lambda: arm.reset(PANDA_HOME),
        "command": lambda: arm.command(PANDA_HOME, np.zeros(7), 1 / 240),
        "render": sim.render,
        "body_pose": lambda: sim.body_pose(arm.body),
        "add_cube": lambda: sim.add_cube([0.5, 0.0, 0.1]),
    }
    for name, call in calls.items():
        with pytest.raises(InvalidInputError, match="simulation is closed"):
            print(name)  # which one failed shows in pytest's report
            call()


def test_one_joint_limit_rule_for_configurations():
    beyond = np.full(7, 5.0)
    with Simulation(table=False) as sim:
        arm = PybulletArm(sim)
        with pytest.raises(InvalidInputError, match="q: joint 'panda_joint1' = 5 lies outside"):
            arm.reset(beyond)
        with pytest.raises(InvalidInputError, match="q0: joint 'panda_joint4'"):
            PybulletArm(sim, q0=np.where(np.arange(7) == 3, 0.5, PANDA_HOME))
        # rounding of a limit is not a violation: clipped into it
        at = PANDA_HOME.copy()
        at[0] = arm.upper[0] + 1e-8
        assert arm.reset(at)[0] == arm.upper[0]
        assert np.all(arm.joint_positions() <= arm.upper)
    with pytest.raises(InvalidInputError, match="q0: joint 'panda_joint1' = 5 lies outside"):
        KinematicRobot(PANDA, q0=beyond)
    with pytest.raises(InvalidInputError, match="q0: joint 'panda_joint2'"):
        WholeBody(PANDA, MobileBase(), q0=np.where(np.arange(7) == 1, -2.0, PANDA_HOME))
    q = PANDA_HOME.copy()
    q[6] = PANDA.upper[6] + 1e-8
    assert KinematicRobot(PANDA, q0=q).joint_positions()[6] == PANDA.upper[6]
    urdf = models.data_path(models.PANDA_URDF)
    with pytest.raises(InvalidInputError, match="panda_finger_joint1.*outside"):
        Kinematics.from_urdf(urdf, "panda_hand", q_fixed={"panda_finger_joint1": 0.05})
    opened = Kinematics.from_urdf(urdf, "panda_hand", q_fixed={"panda_finger_joint1": 0.04 + 1e-8})
    assert opened.n_joints == 7


def _sim_parser():
    parser = argparse.ArgumentParser(prog="dmpkit")
    add_parser(parser.add_subparsers(dest="command", required=True))
    return parser


def test_dmpkit_sim_checks_its_arguments_and_folder_before_running(tmp_path, monkeypatch):
    ran = []

    def fake(**kw):
        ran.append(kw)
        return scenes.SceneResult("fake", {})

    monkeypatch.setitem(scenes.SCENES, "held", fake)
    monkeypatch.setitem(scenes.SCENES, "reach", fake)
    parser = _sim_parser()

    def run(*argv):
        args = parser.parse_args(["sim", *argv])
        return args.func(args)

    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(InvalidInputError, match="cannot be written.*nothing was run"):
        run("held", "-o", str(afile / "sub"))  # a folder under a file cannot be made
    if os.path.isdir("/proc"):  # the trial's folder: refused up front, not after the scene
        with pytest.raises(InvalidInputError, match="cannot be written.*nothing was run"):
            run("held", "-o", "/proc/foo")
    with pytest.raises(InvalidInputError, match="--gif writes a file: give the folder with -o"):
        run("held", "--gif")
    with pytest.raises(InvalidInputError, match="--trials: scene 'held' takes no trials"):
        run("held", "--trials", "3")
    with pytest.raises(InvalidInputError, match="--seed: scene 'held' takes no seed"):
        run("held", "--seed", "3")
    assert ran == []  # nothing ran
    assert run("reach", "--trials", "2") == 0 and ran[-1]["n_goals"] == 2


def test_dmpkit_sim_removes_only_the_files_it_wrote_before(tmp_path, monkeypatch, capsys):
    def fake(output_dir=None, gif=False, **kw):
        result = scenes.SceneResult("held", {"x": 1.0})
        png = output_dir / "robot_held.png"
        png.write_bytes(b"png")
        result.files.append(png)
        if gif:
            result.files.append(output_dir / "robot_held.gif")
            result.files[-1].write_bytes(b"gif")
        return result

    monkeypatch.setitem(scenes.SCENES, "held", fake)
    parser = _sim_parser()

    def run(*argv):
        args = parser.parse_args(["sim", *argv])
        return args.func(args)

    out = tmp_path / "new" / "folder"  # made when missing
    assert run("held", "--gif", "-o", str(out)) == 0
    assert (out / "robot_held.gif").exists() and (out / MANIFEST).exists()
    (out / "notes.txt").write_text("the user's")
    (out / "robot_other.gif").write_bytes(b"the user's too")
    with pytest.raises(InvalidInputError, match="--overwrite"):
        run("held", "-o", str(out))
    assert run("held", "-o", str(out), "--overwrite") == 0
    # the earlier run's GIF would look like this run's: removed, and said so
    assert not (out / "robot_held.gif").exists()
    assert "removed" in capsys.readouterr().out
    assert (out / "robot_held.png").read_bytes() == b"png"
    assert (out / "notes.txt").read_text() == "the user's"
    assert (out / "robot_other.gif").exists()
    # a user's file with a scene's name, never written by dmpkit sim, is kept
    (out / MANIFEST).unlink()
    (out / "robot_held.gif").write_bytes(b"the user's gif")
    # robot_held.png is no longer listed either: the run is refused before it starts
    with pytest.raises(InvalidInputError, match="robot_held.png"):
        run("held", "-o", str(out), "--overwrite")
    (out / "robot_held.png").unlink()
    assert run("held", "-o", str(out), "--overwrite") == 0
    assert (out / "robot_held.gif").read_bytes() == b"the user's gif"


def test_a_pose_dmp_in_physics_finishes_when_it_does_on_an_ideal_robot():
    # the trial's `dmpkit sim reach`: 2 s reaches took 5.6-7.9 s (now 2.8-3.5 s, the time the
    # command takes to settle within 1 mm / 0.25 degrees of a new goal). Here: a 1.5 s Pose
    # DMP, 0.15 m while turning 0.3 rad; seen: done on the same tick in physics as on the
    # kinematic robot (2.71 s at 240 Hz: the Pose runner's own done test settles then),
    # 72 of 651 ticks fed; before: 3.62 s
    x0 = PANDA.forward(PANDA_HOME)
    t = np.linspace(0.0, 1.5, 301)
    s = _min_jerk(t, 1.5)
    y = np.repeat(x0[None], t.size, 0)
    y[:, 0] += 0.15 * s
    y[:, 1] -= 0.05 * s
    y[:, 3:] = quat_multiply(quat_exp(np.outer(s, [0.0, 0.0, 0.3])), x0[3:])
    dmp = dk.DMP(n_basis=20, space=Pose()).fit(dk.Trajectory(t, y))
    dt = 1.0 / 240.0
    ideal = execute(dmp.runner(), KinematicRobot(PANDA, q0=PANDA_HOME), dt=dt)
    with Simulation(table=False) as sim:
        log = execute(dmp.runner(), PybulletArm(sim, kinematics=PANDA), dt=dt)
    assert ideal.done and log.done and log.reached, (ideal, log)
    assert log.t[-1] <= 1.1 * ideal.t[-1], (log.t[-1], ideal.t[-1])
    assert log.orientation_error.max() < 0.01 and log.position_error.max() < 0.005


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6),
    st.lists(st.floats(-0.5, 0.5), min_size=6, max_size=6),
    st.floats(0.0, 1.5),
    st.floats(0.0, 1.5),
)
def test_the_fed_pose_is_the_measured_one_moved_towards_the_command_by_the_band(a, b, fp, fo):
    """The runner sees the error shortened by the band along itself: position by ``band_p``,
    rotation by ``band_o`` along the geodesic (a unit quaternion), nothing past the command."""
    from dmpkit.robot.execute import _beyond_band

    cmd = np.r_[a[:3], quat_exp(np.array(a[3:]))]
    x = np.r_[cmd[:3] + np.array(b[:3]), quat_multiply(quat_exp(np.array(b[3:])), cmd[3:])]
    ep = float(np.linalg.norm(b[:3]))
    eo = float(np.linalg.norm(quat_log_of_product(cmd[3:], x[3:])))
    band_p, band_o = fp * ep, fo * eo
    fed = _beyond_band(cmd, x, ep, eo, band_p, band_o, True)
    assert np.linalg.norm(fed[3:]) == pytest.approx(1.0, abs=1e-12)
    want_p = cmd[:3] + max(0.0, 1.0 - fp) * (x[:3] - cmd[:3]) if ep > band_p else cmd[:3]
    np.testing.assert_allclose(fed[:3], want_p, atol=1e-12)
    rot = np.array(quat_log_of_product(fed[3:], cmd[3:]))  # from the command to the fed
    full = np.array(quat_log_of_product(x[3:], cmd[3:]))
    k = max(0.0, 1.0 - fo) if eo > band_o else 0.0
    np.testing.assert_allclose(rot, k * full, atol=1e-9)

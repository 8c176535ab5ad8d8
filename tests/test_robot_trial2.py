"""Defects from the second user trial: limits, validation and error messages."""

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import dmpkit as dk  # noqa: E402
from dmpkit.errors import InvalidInputError  # noqa: E402
from dmpkit.robot import ik, models  # noqa: E402
from dmpkit.robot.execute import KinematicRobot, execute  # noqa: E402

PANDA = models.panda()


@settings(max_examples=25, deadline=None)
@given(
    joint=st.integers(0, 6),
    past=st.floats(1e-4, 0.5),
    side=st.sampled_from([-1.0, 1.0]),
    dt=st.sampled_from([0.001, 0.004]),
)
def test_recovery_from_past_a_position_limit_respects_the_speed_limits(joint, past, side, dt):
    arm = PANDA
    q = arm.home.copy()
    q[joint] = (arm.upper[joint] if side > 0 else arm.lower[joint]) + side * past
    _, jac = arm.forward_and_jacobian(q)
    w = ik.WDLS(arm)
    for xd in (np.zeros(6), np.r_[0.05, 0.0, 0.0, 0.0, 0.0, 0.0]):
        qd = w.velocity(q, xd, jac, dt=dt)
        assert np.all(np.abs(qd) <= w.velocity_limit * (1 + 1e-12)), qd
        # pulled back towards the limit (never pushed further out); flagged when the stop acted
        assert -side * qd[joint] > 0.0
        if not xd.any():
            assert w.clamped
        np.testing.assert_allclose(w.q_next, q + qd * dt, atol=1e-12)


def test_execute_from_past_a_limit_logs_speeds_within_limits():
    arm = PANDA
    q = arm.home.copy()
    q[3] = arm.upper[3] + 0.01
    t = np.linspace(0, 1, 101)
    s = t**2 * (3 - 2 * t)
    x0 = arm.forward(q)
    d = dk.DMP(n_basis=10).fit(dk.Trajectory(t, x0[:3] + np.outer(s, [0.05, 0, 0])))
    r = KinematicRobot(arm)
    r.set_joint_positions(q)
    log = execute(d.runner(), r, dt=0.001)
    assert np.all(np.abs(log.joint_velocities) <= arm.velocity_limit * (1 + 1e-9))
    assert log.limit_clamped[0]


def test_joint_mode_approaches_a_distant_start_at_the_speed_limits():
    arm = PANDA
    t = np.linspace(0, 1, 101)
    s = t**2 * (3 - 2 * t)
    offset = np.array([0.8, 0, 0, 0, 0, 0, 0])
    demo = dk.Trajectory(t, (arm.home + offset) + np.outer(s, [0.1, 0.1, 0, 0.1, 0, 0, 0]))
    j = dk.DMP(n_basis=10).fit(demo)
    dt = 0.001
    log = execute(j.runner(), KinematicRobot(arm), dt=dt, end_time=0.5)
    vlim = arm.velocity_limit
    assert np.all(np.abs(np.diff(log.joints, axis=0)) <= vlim * dt * (1 + 1e-9))
    assert np.all(np.abs(log.joint_velocities) <= vlim * (1 + 1e-9))
    assert log.velocity_scaled[0]
    assert log.info["start_offset"] == pytest.approx(0.8)
    assert np.all(log.joints <= arm.upper) and np.all(log.joints >= arm.lower)


def test_kinematic_robot_refuses_bad_commands():
    r = KinematicRobot(PANDA)
    q0 = r.joint_positions()
    bad = [
        ((np.zeros(3), np.zeros(7), 0.001), "q_ref"),
        ((np.full(7, np.nan), np.zeros(7), 0.001), "q_ref"),
        ((q0, np.r_[np.nan, np.zeros(6)], 0.001), "qd_ref"),
        ((q0, np.zeros(2), 0.001), "qd_ref"),
        ((q0, np.zeros(7), -1.0), "dt"),
        ((q0, np.zeros(7), np.nan), "dt"),
        (("x", np.zeros(7), 0.001), "q_ref"),
    ]
    for args, name in bad:
        with pytest.raises(InvalidInputError, match=name):
            r.command(*args)
    with pytest.raises(InvalidInputError, match="q"):
        r.set_joint_positions(np.zeros(2))
    np.testing.assert_array_equal(r.joint_positions(), q0)
    assert r.t == 0.0


def _position_dmp():
    t = np.linspace(0, 1, 51)
    s = t**2 * (3 - 2 * t)
    x0 = PANDA.forward(PANDA.home)
    return dk.DMP(n_basis=10).fit(dk.Trajectory(t, x0[:3] + np.outer(s, [0.05, 0, 0])))


def test_execute_names_bad_arguments():
    d = _position_dmp()
    with pytest.raises(InvalidInputError, match=r"dmp\.runner\(\)"):
        execute(d, KinematicRobot(PANDA))
    with pytest.raises(InvalidInputError, match="runner"):
        execute(None, KinematicRobot(PANDA))
    with pytest.raises(InvalidInputError, match="couplings"):
        execute(d.runner(), KinematicRobot(PANDA), couplings=5)
    with pytest.raises(InvalidInputError, match="measurements"):
        execute(d.runner(), KinematicRobot(PANDA), measurements=lambda r: 5, end_time=0.01)
    with pytest.raises(InvalidInputError, match="measurements"):
        execute(d.runner(), KinematicRobot(PANDA), measurements=5, end_time=0.01)


def test_ik_names_bad_arguments():
    q = PANDA.home
    x, jac = PANDA.forward_and_jacobian(q)
    tip = ik.WDLS(PANDA, weights=[1, 1, 1, 1, 1, 0], weights_frame="tip")
    with pytest.raises(InvalidInputError, match="rotation"):
        tip.velocity(q, np.zeros(6), jac)
    with pytest.raises(InvalidInputError, match="rotation"):
        tip.velocity(q, np.zeros(6), jac, rotation=np.eye(2))
    with pytest.raises(InvalidInputError, match="jacobian"):
        ik.WDLS(PANDA).velocity(q, np.zeros(6), jac[:3])
    with pytest.raises(InvalidInputError, match="jacobian"):
        ik.WDLS(PANDA).velocity(q, np.zeros(6), jac[:, :5])
    with pytest.raises(InvalidInputError, match="broadcast"):
        ik.pose_error(np.tile(x, (3, 1)), np.tile(x, (2, 1)))
    with pytest.raises(InvalidInputError, match="target"):
        ik.pose_error(x, np.r_[x[:3], 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(InvalidInputError, match="pose"):
        ik.pose_error(np.r_[x[:3], 2.0, 0.0, 0.0, 0.0], x)
    with pytest.raises(InvalidInputError, match="seed"):
        ik.solve_pose(PANDA, x, seed="x")
    # a quaternion unit within 1e-2 is normalized: the same error as the unit one
    near = x.copy()
    near[3:] *= 1.005
    np.testing.assert_allclose(ik.pose_error(near, x), np.zeros(6), atol=1e-12)


def test_from_urdf_refuses_reordered_repeated_joints_and_bad_locked_values():
    from dmpkit.robot import Kinematics

    urdf = models.data_path(models.PANDA_URDF)
    with pytest.raises(InvalidInputError, match="order|chain"):
        Kinematics.from_urdf(urdf, "panda_hand", joints=["panda_joint4", "panda_joint1"])
    with pytest.raises(InvalidInputError, match="twice"):
        Kinematics.from_urdf(urdf, "panda_hand", joints=["panda_joint1", "panda_joint1"])
    with pytest.raises(InvalidInputError, match="active"):
        Kinematics.from_urdf(
            urdf, "panda_hand", joints=["panda_joint1"], q_fixed={"panda_joint1": 0.3}
        )
    with pytest.raises(InvalidInputError, match="limits"):
        Kinematics.from_urdf(
            urdf, "panda_hand", joints=["panda_joint1"], q_fixed={"panda_joint4": 1.0}
        )
    # the chain order and in-limit locked values are accepted
    arm = Kinematics.from_urdf(
        urdf, "panda_hand", joints=["panda_joint1", "panda_joint4"], q_fixed={"panda_joint2": 0.5}
    )
    assert arm.joint_names == ["panda_joint1", "panda_joint4"]
    with pytest.raises(InvalidInputError, match="tip") as info:
        models.panda(tip="panda_link3")
    assert "joints:" not in str(info.value)


def test_simulation_and_pybullet_arm_refuse_bad_settings():
    pytest.importorskip("pybullet")
    from dmpkit.robot.sim import PybulletArm, Simulation

    for kwargs, name in (
        ({"gravity": np.nan}, "gravity"),
        ({"solver_iterations": 0}, "solver_iterations"),
        ({"solver_iterations": -5}, "solver_iterations"),
        ({"camera": {"width": -1}}, "width"),
        ({"camera": {"fov": np.nan}}, "fov"),
    ):
        with pytest.raises(InvalidInputError, match=name):
            Simulation(table=False, robot=False, **kwargs)
    sim = Simulation(table=False)
    try:
        with pytest.raises(InvalidInputError, match="forces"):
            PybulletArm(sim, forces=-np.ones(7))
        arm = PybulletArm(sim)
        q = arm.joint_positions()
        for width in (np.nan, 1.0, -0.01):
            with pytest.raises(InvalidInputError, match="width"):
                arm.open_gripper(width)
        with pytest.raises(InvalidInputError, match="dt"):
            arm.command(q, np.zeros(7), 1e9)  # used to step the world for 1e9 s
        t0 = sim.time
        arm.command(q, np.zeros(7), 2 / 240)
        assert sim.time > t0
    finally:
        sim.close()
    with pytest.raises(InvalidInputError, match="closed"):
        arm.joint_positions()
    with pytest.raises(InvalidInputError, match="closed"):
        arm.command(q, np.zeros(7), 2 / 240)


def test_solve_pose_names_an_unknown_option():
    x = PANDA.forward(PANDA.home)
    with pytest.raises(InvalidInputError, match="bogus"):
        ik.solve_pose(PANDA, x, bogus=1)
    assert ik.solve_pose(PANDA, x, damping=0.05).success


def test_xdot_of_strings_and_a_missing_search_state_name_the_problem(tmp_path):
    from dmpkit.learning.optimizers import load_optimizer

    arm = models.panda()
    _, jac = arm.tip_state(arm.home)
    with pytest.raises(InvalidInputError, match="xdot must be a sequence of numbers"):
        ik.WDLS(arm).velocity(arm.home, ["a"] * 6, jac)
    with pytest.raises(InvalidInputError, match="does not exist"):
        load_optimizer(tmp_path / "no_such_state.json")
    with pytest.raises(InvalidInputError, match="is a folder"):
        load_optimizer(tmp_path)

"""The pybullet world of dmpkit.robot.sim: physics, sensors, gripper, constraint, pictures."""

import numpy as np
import pytest

pytest.importorskip("pybullet")

from dmpkit.couplings import ObstacleAvoidance, PotentialField  # noqa: E402
from dmpkit.errors import InvalidInputError  # noqa: E402
from dmpkit.robot.sim import PANDA_HOME, PybulletArm, Simulation  # noqa: E402


@pytest.fixture
def world():
    sim = Simulation()
    arm = PybulletArm(sim)  # the Pinocchio model is made on first use (no IK needed here)
    yield sim, arm
    sim.close()


def test_motors_hold_home_and_respect_torque_limits(world):
    sim, arm = world
    sim.wait(0.5)
    assert np.max(np.abs(arm.joint_positions() - PANDA_HOME)) < 1e-4  # gravity held
    target = PANDA_HOME + np.array([0.8, 0.5, -0.5, 0.5, 0.8, -0.5, 0.8])
    import pybullet as pb

    torques = []
    q_before = arm.joint_positions()
    for _ in range(30):  # a far target: the motors saturate at the URDF torque limits
        arm.command(target, np.zeros(7), sim.time_step)
        states = pb.getJointStates(arm.body, arm.arm_joints, physicsClientId=sim.client)
        torques.append([s[3] for s in states])
    torques = np.abs(np.array(torques))
    assert np.all(torques <= arm.forces * (1 + 1e-6))
    assert np.any(torques > 0.99 * arm.forces)  # saturated: the motion is force-limited
    step = np.abs(arm.joint_positions() - q_before)
    assert np.all(step <= arm.velocity_limit * 30 * sim.time_step * 1.05)  # not teleported
    assert np.all(step > 1e-3)  # but it moves


def test_time_runs_with_physics_steps(world):
    sim, arm = world
    t0 = sim.time
    arm.command(PANDA_HOME, np.zeros(7), 5 * sim.time_step)  # 5 steps
    assert sim.time - t0 == pytest.approx(5 * sim.time_step)
    # 0.02 s is 4.8 steps at 240 Hz: it used to take 5 (the world ran ahead of the control
    # clock); now refused (tests/test_robot_trial4.py)
    with pytest.raises(InvalidInputError, match="time_step"):
        arm.command(PANDA_HOME, np.zeros(7), 0.02)
    with pytest.raises(InvalidInputError, match="time_step"):
        Simulation(time_step=0.01)


def test_wrench_is_zero_at_rest_and_reads_an_applied_force(world):
    import pybullet as pb

    sim, arm = world
    sim.wait(0.3)
    assert np.max(np.abs(arm.wrench())) < 0.02  # hand and finger weights compensated
    point = arm.tip_pose()[:3] + [0.03, 0.02, 0.0]
    force = np.array([2.0, -3.0, 10.0])
    for _ in range(3):
        pb.applyExternalForce(
            arm.body, arm.sensor_link, force, point, pb.WORLD_FRAME, physicsClientId=sim.client
        )
        sim.step()
    origin = np.array(pb.getLinkState(arm.body, arm.sensor_link, physicsClientId=sim.client)[4])
    w = arm.wrench()
    np.testing.assert_allclose(w[:3], force, atol=0.05)
    np.testing.assert_allclose(w[3:], np.cross(point - origin, force), atol=0.02)


def test_gripper_closes_on_a_cube_and_reopens(world):
    sim, arm = world
    tip = arm.tip_pose()[:3]
    cube = sim.add_cube(tip, mass=0.1)  # in the open hand, gravity off for the cube
    import pybullet as pb

    pb.changeDynamics(cube, -1, mass=0.0, physicsClientId=sim.client)  # pinned while closing
    arm.close_gripper()
    sim.wait(0.5)
    assert arm.gripper_width() == pytest.approx(0.05, abs=2e-3)  # stopped by the 5 cm cube
    assert arm.fingers_touch(cube)
    pb.changeDynamics(cube, -1, mass=0.1, physicsClientId=sim.client)
    sim.wait(1.0)  # friction holds the cube's weight
    assert np.linalg.norm(sim.body_pose(cube)[:3] - tip) < 3e-3
    arm.open_gripper()
    sim.wait(0.6)
    assert arm.gripper_width() > 0.075
    assert sim.body_pose(cube)[2] < tip[2] - 0.05  # dropped


def test_hold_constraint_keeps_the_hand_still_until_released(world):
    sim, arm = world
    sim.wait(0.2)
    start = arm.tip_pose()
    arm.hold()
    assert arm.held
    target = PANDA_HOME + np.array([0.4, 0.3, 0.0, 0.3, 0.0, 0.0, 0.0])
    for _ in range(240):  # the motors push for 1 s
        arm.command(target, np.zeros(7), sim.time_step)
    assert np.linalg.norm(arm.tip_pose()[:3] - start[:3]) < 2e-3
    arm.release()
    assert not arm.held
    for _ in range(240):
        arm.command(target, np.zeros(7), sim.time_step)
    assert np.max(np.abs(arm.joint_positions() - target)) < 2e-3


def test_contacts_with_the_table(world):
    sim, arm = world
    cube = sim.add_cube([0.5, 0.2, 0.1])
    sim.wait(0.5)
    assert sim.body_pose(cube)[2] == pytest.approx(0.025, abs=2e-3)  # resting on the top
    touching = sim.contacts(cube, sim.table_id)
    assert touching
    total = sum(c["force"] for c in touching)
    assert total == pytest.approx(0.1 * 9.81, rel=0.05)  # the table carries its weight


def test_obstacles_become_couplings(world):
    sim, _ = world
    assert sim.obstacle_couplings() == []
    sim.add_sphere([0.5, 0.0, 0.3], 0.05)
    sim.add_sphere([0.4, 0.2, 0.2], 0.08, collide=False)
    (avoid,) = sim.obstacle_couplings(margin=0.02)
    assert isinstance(avoid, ObstacleAvoidance)
    np.testing.assert_allclose(avoid.obstacles, [[0.5, 0.0, 0.3], [0.4, 0.2, 0.2]])
    np.testing.assert_allclose(avoid.radius, [0.07, 0.1])
    (field,) = sim.obstacle_couplings("potential")
    assert isinstance(field, PotentialField)
    with pytest.raises(InvalidInputError, match="kind"):
        sim.obstacle_couplings("walls")
    with pytest.raises(InvalidInputError, match="radius"):
        sim.add_sphere([0.0, 0.0, 0.0], -1.0)


def test_renders_and_gif(world, tmp_path):
    from PIL import Image

    sim, arm = world
    sim.add_cube([0.5, 0.1, 0.025])
    empty = Simulation(robot=False, table=False)
    blank = empty.render()
    empty.close()
    img = sim.render()
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    assert np.mean(np.any(img != blank, axis=2)) > 0.2  # robot and table fill the view
    sim.start_recording(fps=20)
    for _ in range(24):  # 0.1 s of motion
        arm.command(PANDA_HOME + 0.3, np.zeros(7), sim.time_step)
    frames = sim.stop_recording()
    assert len(frames) == 3  # the first frame, then one every 1/20 s
    assert np.any(frames[0] != frames[-1])  # the arm moved between them
    gif = sim.save_gif(tmp_path / "run.gif", frames, fps=20)
    with Image.open(gif) as im:
        assert im.n_frames == 3 and im.size == (320, 240)
    png = sim.save_png(tmp_path / "last.png", frames[-1])
    with Image.open(png) as im:
        assert im.size == (320, 240)
    with pytest.raises(InvalidInputError, match="frames"):
        sim.save_gif(tmp_path / "none.gif", [])


def test_bad_input(world):
    sim, arm = world
    with pytest.raises(InvalidInputError, match="q_ref"):
        arm.command(np.zeros(6), None, sim.time_step)
    with pytest.raises(InvalidInputError, match="q_ref"):
        arm.command(np.full(7, np.nan), None, sim.time_step)
    with pytest.raises(InvalidInputError, match="tip"):
        PybulletArm(sim, kinematics=object(), tip="no_such_link")
    with pytest.raises(InvalidInputError, match="control"):
        PybulletArm(sim, kinematics=object(), control="torque")
    with pytest.raises(InvalidInputError, match="camera"):
        Simulation(camera={"zoom": 2})

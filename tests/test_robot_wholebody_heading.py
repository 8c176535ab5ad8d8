"""Whole body with heading control: the base drives (x, y) and turns (theta), its share of both
by seed 001's caps (equations 9-12)."""

import math

import numpy as np
import pytest

pytest.importorskip("pinocchio")

import dmpkit as dk  # noqa: E402
from dmpkit.errors import InvalidInputError  # noqa: E402
from dmpkit.robot import models  # noqa: E402
from dmpkit.robot.ik import WDLS  # noqa: E402
from dmpkit.robot.wholebody import (  # noqa: E402
    MobileBase,
    WholeBody,
    base_cap,
    manipulability_cap,
)


def wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


@pytest.mark.parametrize("task", ["position", "pose"])
@pytest.mark.parametrize("distance", [5.0, 0.8, 0.5, 0.2])
def test_drive_and_turn_shares_follow_the_caps(task, distance):
    """One step with the target beside the base and an obstacle at ``distance``: the base's
    translation is b/(m+b) v (eq. 12), its heading rate b/(m+b) (omega_z + k phi), the tip
    gets v_t + omega e_z x r from the base and the rest from the arm."""
    arm = models.panda()
    base = MobileBase(0.2, -0.1, 0.4, max_speed=10.0, max_yaw_rate=10.0)
    ik = WDLS(arm, task=task)
    # obstacle straight behind the base centre
    wb = WholeBody(arm, base, ik, obstacles=[[0.2 - distance, -0.1, 0.0]], heading_gain=1.5)
    tip = wb.tip()
    jac = arm.jacobian(wb.q)  # at the step's start (the step moves the arm's placement)
    bx, by, th = base.x, base.y, base.theta
    target = tip.copy() if task == "pose" else tip[:3].copy()
    v_des = np.array([0.05, 0.12, -0.02, 0.0, 0.1, 0.3])[: ik.m]
    info = wb.step(target, v_des, 0.01)
    m = float(manipulability_cap(info["sigma_min"]))
    b = float(base_cap(distance))
    share = b / (m + b)
    np.testing.assert_allclose(info["v"], v_des, atol=1e-12)  # the tip is at the target
    # eq. 12: the base's translation
    np.testing.assert_allclose(info["base_twist"][:2], share * v_des[:2], atol=1e-12)
    # the heading rate: the same share of the tip's yaw rate and the facing term
    phi = wrap(math.atan2(target[1] - by, target[0] - bx) - th)
    np.testing.assert_allclose(info["heading_error"], phi, atol=1e-12)
    omega_z = v_des[5] if task == "pose" else 0.0
    np.testing.assert_allclose(info["base_twist"][2], share * (omega_z + 1.5 * phi), atol=1e-12)
    # the tip velocity from the base (translation and sweep); the arm has the rest
    omega = info["base_twist"][2]
    r = tip[:2] - [bx, by]
    sweep = omega * np.array([-r[1], r[0]])
    np.testing.assert_allclose(info["v_base"][:2], share * v_des[:2] + sweep, atol=1e-12)
    np.testing.assert_allclose(info["v_arm"][:2] + info["v_base"][:2], v_des[:2], atol=1e-12)
    np.testing.assert_allclose(info["v_arm"][2], v_des[2])
    if task == "pose":
        np.testing.assert_allclose(info["v_arm"][5], v_des[5] - omega, atol=1e-12)
    # the base moved by its twist
    np.testing.assert_allclose(
        [base.x, base.y, base.theta], [bx, by, th] + 0.01 * info["base_twist"]
    )
    if distance <= 0.3:  # at the obstacle: the base neither drives nor turns
        assert np.all(info["base_twist"] == 0.0)
    # the arm executes its share: J qd = v_arm (no damping or scaling here)
    assert ik.scale == 1.0 and ik.damping_used == 0.0
    np.testing.assert_allclose(jac[: ik.m] @ info["qd"], info["v_arm"], atol=1e-10)


def test_yaw_rate_is_clipped_and_near_the_centre_the_bearing_is_ignored():
    arm = models.panda()
    base = MobileBase(max_yaw_rate=0.2)
    wb = WholeBody(arm, base, heading_gain=50.0)
    tip = wb.tip()[:3]
    target = tip.copy()
    target[:2] = [-0.5, 0.6]  # far to the side: a large heading error
    info = wb.step(target, np.zeros(3), 0.01)
    assert abs(info["base_twist"][2]) == pytest.approx(0.2)
    wb2 = WholeBody(models.panda(), MobileBase(), face_radius=0.5)
    near = wb2.tip()[:3].copy()
    near[:2] = [0.1, 0.3]  # 0.32 m from the centre
    info = wb2.step(near, np.zeros(3), 0.01)
    assert info["heading_error"] == 0.0


def reach(offset, heading_gain):
    arm = models.panda()
    wb = WholeBody(arm, MobileBase(max_speed=1.5), heading_gain=heading_gain)
    x0 = wb.tip()[:3]
    goal = x0 + np.array(offset)
    t = np.linspace(0.0, 4.0, 401)
    s = 10 * (t / 4) ** 3 - 15 * (t / 4) ** 4 + 6 * (t / 4) ** 5
    dmp = dk.DMP(n_basis=20).fit(dk.Trajectory(t, x0 + np.outer(s, goal - x0)))
    log = wb.execute(dmp.runner(), dt=0.01)
    bx, by, th = log.info["base"][-1]
    tip = log.measured[-1]
    forward = (tip[0] - bx) * math.cos(th) + (tip[1] - by) * math.sin(th)
    phi = wrap(math.atan2(goal[1] - by, goal[0] - bx) - th)
    return log, goal, forward, phi, th


@pytest.mark.parametrize(
    ("offset", "turn"),
    [([-1.6, 0.4, -0.2], (2.2, math.pi)), ([0.0, 1.6, 0.0], (0.9, 1.5))],
    ids=["behind", "aside"],
)
def test_target_behind_or_aside_is_reached_by_turning_and_driving(offset, turn):
    """A target 1.6 m behind (or beside) the base, beyond the arm's 0.85 m reach: the base
    drives towards it and turns to face it, the arm ends in front of its base; without the
    heading term the same motion ends with the arm reaching backwards (or sideways)."""
    log, goal, forward, phi, th = reach(offset, 1.0)
    assert log.done and log.reached
    assert np.linalg.norm(log.measured[-1] - goal) < 2e-3
    assert log.position_error.max() < 2e-3  # tracked all the way
    base = log.info["base"]
    assert np.linalg.norm(base[-1, :2] - base[0, :2]) > 0.7  # it drove
    assert turn[0] < abs(th) < turn[1]  # and turned towards the target
    assert abs(phi) < 0.3 and forward > 0.3  # the target ends in front of the arm
    rates = np.abs(np.diff(base[:, 2])) / 0.01
    assert rates.max() <= 1.0 + 1e-9  # within max_yaw_rate
    fixed, goal0, forward0, phi0, th0 = reach(offset, 0.0)
    assert th0 == 0.0 and fixed.reached
    assert abs(phi0) > 1.0 and forward0 < forward - 0.2


def test_bad_input():
    arm = models.panda()
    with pytest.raises(InvalidInputError, match="max_yaw_rate"):
        MobileBase(max_yaw_rate=0.0)
    with pytest.raises(InvalidInputError, match="heading_gain"):
        WholeBody(arm, MobileBase(), heading_gain=-1.0)
    with pytest.raises(InvalidInputError, match="face_radius"):
        WholeBody(arm, MobileBase(), face_radius=np.nan)


def test_in_physics_a_path_to_the_side_is_followed_by_driving_and_turning():
    """pybullet: the Panda's joints in physics on a kinematic base, the inverse parabola run
    1.2 m to the robot's left (beyond the arm's reach): the base turns towards it."""
    pytest.importorskip("pybullet")
    from dmpkit.robot import scenes

    m = scenes.wholebody_scene(direction=math.pi / 2).metrics
    assert m["final_error_m"] < 5e-3, m
    assert m["tracking_max_m"] < 5e-3
    assert m["goal_from_start_base_m"] > 1.0  # beyond the arm's 0.85 m
    assert m["base_travel_m"] > 0.5
    assert 0.4 < m["base_turn_rad"] < math.pi / 2  # turned left, towards the path

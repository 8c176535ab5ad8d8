"""WDLS velocity IK and position IK: the equations, their limits and the bad-input paths."""

import math

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from dmpkit.errors import InvalidInputError  # noqa: E402
from dmpkit.robot import models  # noqa: E402
from dmpkit.robot.ik import WDLS, _rotation_error, pose_error, solve_pose  # noqa: E402
from dmpkit.robot.kinematics import Kinematics  # noqa: E402
from dmpkit.robot.planar import PlanarArm  # noqa: E402
from dmpkit.spaces import quat_exp, quat_multiply  # noqa: E402


@pytest.fixture(scope="module")
def panda():
    return models.panda()


def jacobian_with_singular_values(sv, n=7, seed=0):
    rng = np.random.default_rng(seed)
    u, _ = np.linalg.qr(rng.normal(size=(len(sv), len(sv))))
    v, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return u @ np.diag(sv) @ v[: len(sv)]


def reference_wdls(jac, xdot, w, lam2):
    """qdot = W^-1 J^T (J W^-1 J^T + lambda^2 I)^-1 xdot, written out."""
    winv = np.diag(1.0 / w)
    return winv @ jac.T @ np.linalg.solve(jac @ winv @ jac.T + lam2 * np.eye(jac.shape[0]), xdot)


def test_undamped_solution_is_exact_and_minimum_norm(panda):
    ik = WDLS(panda, joint_limit_weighting=False)
    q = panda.home
    jac = panda.jacobian(q)
    xdot = np.array([0.05, -0.02, 0.03, 0.1, -0.2, 0.05])
    qd = ik.velocity(q, xdot, jac)
    assert ik.damping_used == 0.0 and ik.sigma_min > ik.epsilon
    np.testing.assert_allclose(jac @ qd, xdot, atol=1e-12)
    np.testing.assert_allclose(qd, np.linalg.pinv(jac) @ xdot, atol=1e-12)


def test_damping_grows_as_the_smallest_singular_value_falls(panda):
    ik = WDLS(panda, joint_limit_weighting=False, damping=0.05, threshold=0.1)
    xdot = np.array([0.1, 0.2, -0.1, 0.3, 0.1, 0.2])
    used = []
    for smin in [0.3, 0.1, 0.08, 0.05, 0.01, 0.0]:
        jac = jacobian_with_singular_values([1.5, 1.2, 0.9, 0.6, 0.4, smin])
        qd = ik.velocity(panda.home, xdot, jac)
        lam2 = 0.0 if smin >= 0.1 else 0.05**2 * (1 - (smin / 0.1) ** 2)
        np.testing.assert_allclose(ik.sigma_min, smin, atol=1e-7)
        np.testing.assert_allclose(ik.damping_used**2, lam2, rtol=1e-6, atol=1e-12)
        np.testing.assert_allclose(qd, reference_wdls(jac, xdot, np.ones(7), lam2), atol=1e-9)
        assert np.all(np.isfinite(qd))
        used.append(ik.damping_used)
    # at the threshold itself sigma_min is 0.1 only to rounding (LAPACK's, without the C
    # kernel, came out below it: damping 3e-9), so "no damping" there is to within 1e-8
    assert used[0] == 0.0 and used[1] <= 1e-8
    assert all(a < b for a, b in zip(used[1:], used[2:], strict=False))


def test_chan_lawrence_weights_are_one_plus_the_criterion_gradient(panda):
    ik = WDLS(panda)
    lo, hi = panda.lower, panda.upper

    def h_criterion(q):
        return np.sum((hi - lo) ** 2 / (4 * (hi - q) * (q - lo)))

    q = lo + (hi - lo) * np.array([0.05, 0.3, 0.5, 0.8, 0.97, 0.6, 0.2])
    grad = np.array(
        [(h_criterion(q + 1e-7 * e) - h_criterion(q - 1e-7 * e)) / 2e-7 for e in np.eye(7)]
    )
    toward = np.sign(grad)  # moving towards the nearer limit everywhere
    np.testing.assert_allclose(ik.joint_weights(q, toward), 1 + np.abs(grad), rtol=1e-5)
    np.testing.assert_allclose(ik.joint_weights(q, -toward), np.ones(7))
    # the weighted solution is the WDLS formula with that W
    jac = panda.jacobian(q)
    xdot = np.array([0.05, 0.0, -0.05, 0.0, 0.1, 0.0])
    ik._qd_prev = toward
    qd = ik.velocity(q, xdot, jac)
    assert ik.scale == 1.0
    want = reference_wdls(jac, xdot, 1 + np.abs(grad), ik.damping_used**2)
    np.testing.assert_allclose(qd, want, rtol=1e-4, atol=1e-9)


def test_joint_limit_weighting_keeps_a_joint_off_its_limit(panda):
    """Carry the Panda's tip around the base (position task) with joint 1 near its upper limit:
    the minimum-norm solution turns joint 1 into the limit (where the last safety net stops
    it); Chan & Lawrence's weighting slows it down and hands the motion to the other joints."""
    closest = {}
    for weighting in (False, True):
        ik = WDLS(panda, task="position", joint_limit_weighting=weighting)
        q = panda.home.copy()
        q[0] = 2.5
        for _ in range(400):
            p, _, jac = panda.transform_and_jacobian(q)
            v = 0.5 * np.array([-p[1], p[0], 0.0])  # 0.5 rad/s about the base's z axis
            q = q + 0.01 * ik.velocity(q, v, jac, dt=0.01)
        assert panda.within_limits(q)
        closest[weighting] = panda.upper[0] - q[0]
    assert closest[False] < 1e-4
    assert closest[True] > 0.2


def test_null_space_posture_term_leaves_the_task_alone(panda):
    q = panda.home + np.array([0.3, 0.2, -0.4, 0.1, 0.3, -0.2, 0.5])
    jac = panda.jacobian(q)
    xdot = np.array([0.02, 0.01, -0.03, 0.0, 0.05, 0.0])
    plain = WDLS(panda, joint_limit_weighting=False).velocity(q, xdot, jac)
    ik = WDLS(panda, joint_limit_weighting=False, posture_gain=2.0)
    qd = ik.velocity(q, xdot, jac)
    np.testing.assert_allclose(jac @ qd, xdot, atol=1e-12)
    assert np.linalg.norm(qd - plain) > 1e-2
    # with no task motion the posture term moves q towards the posture, tip still
    pose0 = panda.forward(q)
    for _ in range(300):
        _, _, jac = panda.transform_and_jacobian(q)
        q = q + 0.01 * ik.velocity(q, np.zeros(6), jac)
    start = panda.home + np.array([0.3, 0.2, -0.4, 0.1, 0.3, -0.2, 0.5])
    # only the one-dimensional null space of the pose task can move
    assert np.linalg.norm(q - ik.posture) < 0.9 * np.linalg.norm(start - ik.posture)
    np.testing.assert_allclose(panda.forward(q)[:3], pose0[:3], atol=1e-4)


def test_velocity_limits_scale_the_whole_vector(panda):
    ik = WDLS(panda, joint_limit_weighting=False)
    q = panda.home
    jac = panda.jacobian(q)
    xdot = np.array([3.0, -2.0, 1.0, 4.0, 0.0, 2.0])
    unscaled = np.linalg.pinv(jac) @ xdot
    qd = ik.velocity(q, xdot, jac)
    ratio = np.abs(qd) / panda.velocity_limit
    np.testing.assert_allclose(ratio.max(), 1.0)
    np.testing.assert_allclose(
        qd / np.linalg.norm(qd), unscaled / np.linalg.norm(unscaled), atol=1e-12
    )
    assert ik.scale < 1.0


def test_position_limits_with_dt(panda):
    ik = WDLS(panda, joint_limit_weighting=False)
    q = panda.home.copy()
    q[3] = panda.upper[3] - 1e-4
    jac = panda.jacobian(q)
    e = np.zeros(7)
    e[3] = 1.0
    xdot = jac @ e  # a motion that needs joint 4 to move up, past its limit
    qd = ik.velocity(q, xdot, jac, dt=0.01)
    assert ik.clamped
    assert q[3] + qd[3] * 0.01 <= panda.upper[3] - ik.limit_margin + 1e-15


def test_per_axis_weights_drop_an_orientation_axis():
    """A 5-DOF arm (Panda with joints 6 and 7 locked) cannot hold a full pose; with the
    rotation about the tool axis given weight 0 the other five axes are met."""
    arm5 = Kinematics.from_urdf(
        models.data_path(models.PANDA_URDF),
        "panda_hand",
        joints=[f"panda_joint{i}" for i in range(1, 6)],
        q_fixed={"panda_joint6": 1.6, "panda_joint7": 0.8},
    )
    q_true = np.array([0.2, -0.3, 0.1, -2.0, 0.4])
    pose = arm5.forward(q_true)
    # the target turned about its own z axis (the tool axis): out of a 5-DOF arm's reach
    turn = quat_exp(np.array([0.0, 0.0, 0.4]))
    target = np.concatenate([pose[:3], quat_multiply(pose[3:], turn)])
    full = solve_pose(arm5, target, q0=arm5.home)
    assert not full.success and np.all(np.isfinite(full.q))
    five = solve_pose(arm5, target, q0=arm5.home, weights=[1, 1, 1, 1, 1, 0], weights_frame="tip")
    assert five.success, five
    got = arm5.forward(five.q)
    np.testing.assert_allclose(got[:3], target[:3], atol=1e-6)
    # the tool axis points where the target's does
    z_got = quat_to_z(got[3:])
    z_want = quat_to_z(target[3:])
    assert np.arccos(np.clip(z_got @ z_want, -1, 1)) < 1e-5


def quat_to_z(q):
    w, x, y, z = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


@pytest.mark.parametrize("make", [models.panda, models.iiwa])
def test_solve_pose_reaches_reachable_poses(make):
    arm = make()
    rng = np.random.default_rng(5)
    for k in range(4):
        q_true = arm.random_configuration(rng)
        target = arm.forward(q_true)
        res = solve_pose(arm, target, restarts=4, seed=k)
        assert res.success, res
        assert arm.within_limits(res.q)
        got = arm.forward(res.q)
        assert np.linalg.norm(got[:3] - target[:3]) < 1e-6
        assert np.linalg.norm(pose_error(got, target)[3:]) < 1e-6


def test_solve_pose_unreachable_is_best_effort_never_nan(panda):
    target = np.array([2.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0])
    res = solve_pose(panda, target, max_iterations=100)
    assert not res.success
    assert np.all(np.isfinite(res.q)) and panda.within_limits(res.q)
    # best effort: the arm reaches out towards it (about 2 - 0.85 m short)
    assert 1.0 < res.position_error < 1.3
    assert np.isclose(res.position_error, np.linalg.norm(panda.forward(res.q)[:3] - target[:3]))


def test_planar_arm_position_ik():
    arm = PlanarArm([0.5, 0.4, 0.3])
    res = solve_pose(arm, [0.6, 0.5], task="position")
    assert res.success and res.orientation_error == 0.0
    np.testing.assert_allclose(arm.forward(res.q), [0.6, 0.5], atol=1e-6)
    two = PlanarArm([1.0, 1.0])
    q_analytic, ok = two.inverse([1.2, 0.7])
    res = solve_pose(two, [1.2, 0.7], q0=q_analytic + 0.05, task="position")
    assert ok and res.success
    np.testing.assert_allclose(res.q, q_analytic, atol=1e-5)


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
    st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
)
def test_scalar_rotation_error_is_the_quaternion_log(r1, r2):
    """The hot path's error equals :func:`pose_error`, the quaternion log of dmpkit.spaces."""
    from scipy.spatial.transform import Rotation

    qa = quat_exp(np.array(r1))
    qb = quat_exp(np.array(r2))
    pose = np.concatenate([np.zeros(3), qa])
    target = np.concatenate([np.ones(3), qb])
    want = pose_error(pose, target)[3:]
    rot = Rotation.from_quat(qa[[1, 2, 3, 0]]).as_matrix()
    got = np.array(_rotation_error(qb.tolist(), rot))
    if np.linalg.norm(want) > math.pi - 1e-6:  # +-pi: the same rotation either way
        np.testing.assert_allclose(np.abs(got), np.abs(want), atol=1e-6)
    else:
        np.testing.assert_allclose(got, want, atol=1e-9)


def test_track_is_the_seed_reference_velocity(panda):
    ik = WDLS(panda, joint_limit_weighting=False)
    q = panda.home
    target = panda.forward(q + 0.01)
    vel = np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.02])
    q_ref, qd, err = ik.track(q, target, vel, 0.001, gain=10.0)
    np.testing.assert_allclose(err, pose_error(panda.forward(q), target), atol=1e-12)
    np.testing.assert_allclose(panda.jacobian(q) @ qd, vel + 10.0 * err, atol=1e-10)
    np.testing.assert_allclose(q_ref, q + 0.001 * qd)


def test_bad_input(panda):
    with pytest.raises(InvalidInputError, match="task"):
        WDLS(panda, task="orientation")
    with pytest.raises(InvalidInputError, match=r"weights must have shape \(6,\)"):
        WDLS(panda, weights=[1, 1, 1])
    with pytest.raises(InvalidInputError, match="weights must be >= 0"):
        WDLS(panda, weights=[0] * 6)
    with pytest.raises(InvalidInputError, match="weights must be >= 0"):
        WDLS(panda, weights=[1, 1, 1, 1, 1, -1])
    with pytest.raises(InvalidInputError, match="velocity_limit"):
        WDLS(panda, velocity_limit=[1.0, 2.0])
    with pytest.raises(InvalidInputError, match="damping"):
        WDLS(panda, damping=-1.0)
    with pytest.raises(InvalidInputError, match="planar"):
        WDLS(PlanarArm([1.0, 1.0]), task="pose")
    with pytest.raises(InvalidInputError, match=r"target must be a pose .* got \(3,\)"):
        solve_pose(panda, [0.5, 0.0, 0.5])
    with pytest.raises(InvalidInputError, match="target: the quaternion must have unit norm"):
        solve_pose(panda, [0.5, 0.0, 0.5, 1.0, 1.0, 0.0, 0.0])
    with pytest.raises(InvalidInputError, match="target contains NaN"):
        solve_pose(panda, [np.nan, 0.0, 0.5])
    with pytest.raises(InvalidInputError, match=r"target must be a position \(x, y, z\)"):
        solve_pose(panda, [0.5, 0.0], task="position")
    with pytest.raises(InvalidInputError, match="q0"):
        solve_pose(panda, panda.forward(panda.home), q0=np.zeros(3))
    ik = WDLS(panda)
    with pytest.raises(InvalidInputError, match="xdot, q or the Jacobian contains NaN"):
        ik.velocity(panda.home, np.full(6, np.nan), panda.jacobian(panda.home))
    with pytest.raises(InvalidInputError, match="target_velocity"):
        ik.track(panda.home, panda.forward(panda.home), np.zeros(3), 0.001)
    with pytest.raises(InvalidInputError, match="dt"):
        ik.track(panda.home, panda.forward(panda.home), np.zeros(6), 0.0)

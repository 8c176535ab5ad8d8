"""The lean control tick (issue 10) against the implementation it replaced.

Every solve test runs on both kernels of ``WDLS.velocity``: the C kernel
(``dmpkit.robot._wdls_kernel``, when built) and the generated float kernel with LAPACK.

``reference_velocity`` is the WDLS solve as it was before it was rewritten for speed: the
Chan & Lawrence weights as numpy vectors, ``dsyevd`` for sigma_min every call, ``dposv``
for the solve. The fast path (plain-float weights, one Cholesky factor, the certified bound
``lambda_min >= 1 / tr(A^-1)`` instead of an eigen-decomposition away from singularities)
must give the same joint velocities, joint references and flags to rounding, over random
configurations, directions of motion, task options and near-singular Jacobians.
"""

import math

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from scipy.linalg.lapack import dposv, dsyevd  # noqa: E402

import dmpkit as dk  # noqa: E402
from dmpkit.robot import ik as ik_module  # noqa: E402
from dmpkit.robot import models  # noqa: E402
from dmpkit.robot.execute import KinematicRobot, execute  # noqa: E402
from dmpkit.robot.ik import WDLS, _rotation_error  # noqa: E402
from dmpkit.robot.kinematics import Kinematics  # noqa: E402
from dmpkit.spaces import Pose, quat_exp, quat_multiply  # noqa: E402

PANDA = models.panda()
ARM5 = Kinematics.from_urdf(
    models.data_path(models.PANDA_URDF),
    "panda_hand",
    joints=[f"panda_joint{i}" for i in range(1, 6)],
    q_fixed={"panda_joint6": 1.6, "panda_joint7": 0.8},
)

# the kernels of WDLS.velocity under test: the C kernel when it is built, the float kernel
KERNELS = ["c", "float"] if ik_module._ckernel is not None else ["float"]


def make_ik(arm, kernel, **kw):
    """A WDLS on ``kernel``: "c" (the C kernel, which WDLS picks when built) or "float"."""
    ik = WDLS(arm, **kw)
    if kernel == "float":
        ik._use_float_kernel()
    else:
        assert ik._fast
    return ik


def reference_velocity(ik, q, xdot, jac, qd_prev, dt=None, rotation=None):
    """The WDLS solve before the rewrite; returns (qd, q_next, sigma_min, damping, scale,
    clamped)."""
    kin = ik.kinematics
    lo, hi = np.asarray(kin.lower, float), np.asarray(kin.upper, float)
    jac, xdot = _weighted_task(ik, jac, np.asarray(xdot, dtype=float), rotation)
    jw = jac * _inverse_joint_weights(ik, q, qd_prev)
    a = jw @ jac.T
    e, _, _ = dsyevd(a, compute_v=0)
    e0 = float(e[0])
    smin2 = max(e0, 0.0)
    eps2 = ik.epsilon**2
    lam2 = 0.0 if smin2 >= eps2 else ik.lambda_max**2 * (1.0 - smin2 / eps2)
    if ik.posture_gain > 0.0:
        qd0 = ik.posture_gain * (ik.posture - q)
        rhs = xdot - jac @ qd0
    else:
        qd0 = None
        rhs = xdot
    sol = None
    if e0 + lam2 > 1e-12:
        _, sol, info = dposv(a + lam2 * np.eye(a.shape[0]), rhs)
        if info != 0:
            sol = None
    if sol is None:
        e, v, _ = dsyevd(a)
        den = np.maximum(e, 0.0) + lam2
        inv = np.where(den > 1e-12, 1.0 / np.maximum(den, 1e-12), 0.0)
        sol = v @ (inv * (v.T @ rhs))
    qd = jw.T @ sol if qd0 is None else qd0 + jw.T @ sol
    ratio = float((np.abs(qd) / ik.velocity_limit).max())
    scale = 1.0
    if ratio > 1.0:
        qd = qd / ratio
        scale = 1.0 / ratio
    clamped = False
    q_next = None
    if dt is not None:
        q_next = q + qd * dt
        q_safe = np.clip(q_next, lo + ik.limit_margin, hi - ik.limit_margin)
        if (q_safe != q_next).any():
            # the recovery into the limits, clamped per joint to the speed limits
            qd = (q_safe - q) / dt
            vlim = ik.velocity_limit
            over = np.abs(qd) > vlim
            qd = np.clip(qd, -vlim, vlim)
            q_safe = np.where(over, q + qd * dt, q_safe)
            clamped = True
        q_next = q_safe
    return qd, q_next, math.sqrt(smin2), math.sqrt(lam2), scale, clamped


def _weighted_task(ik, jac, xdot, rotation):
    """The task rows the WDLS solves: the first ``m`` rows, in the tip frame if asked, rows of
    weight 0 dropped and the rest scaled by sqrt(weight); ``xdot`` alike (None: rows only)."""
    m = ik.m
    jac = jac[:m]
    w = ik.weights
    if not (np.all(w == 1.0) and ik.weights_frame == "world"):
        if ik.weights_frame == "tip":
            rt = rotation.T
            jac = np.vstack([rt @ jac[:3], rt @ jac[3:]]) if m == 6 else rt @ jac
            if xdot is not None:
                xdot = np.concatenate([rt @ xdot[:3], rt @ xdot[3:]]) if m == 6 else rt @ xdot
        keep = np.flatnonzero(w > 0)
        jac = jac[keep] * np.sqrt(w[keep])[:, None]
        if xdot is not None:
            xdot = xdot[keep] * np.sqrt(w[keep])
    return jac, xdot


def _inverse_joint_weights(ik, q, qd_prev):
    """Chan & Lawrence's inverse joint weights W^-1 (ones without joint-limit weighting)."""
    if not ik.joint_limit_weighting:
        return np.ones(q.size)
    kin = ik.kinematics
    lo, hi = np.asarray(kin.lower, float), np.asarray(kin.upper, float)
    mid, h2 = 0.5 * (hi + lo), (0.5 * (hi - lo)) ** 2
    u = q - mid
    d = np.maximum(h2 - u * u, 1e-6 * h2)
    d2 = d * d
    return d2 / (d2 + 2.0 * h2 * np.maximum(u * np.sign(qd_prev), 0.0))


def reference_gram(ik, q, jac, qd_prev, rotation=None):
    """The reference's A = J W^-1 J^T (weighted rows), for the rounding allowance of sigma_min."""
    jac, _ = _weighted_task(ik, jac, None, rotation)
    return (jac * _inverse_joint_weights(ik, q, qd_prev)) @ jac.T


def compare(ik, q, xdot, jac, qd_prev, dt=None, rotation=None, as_list=False):
    want = reference_velocity(ik, q, xdot, jac, qd_prev, dt, rotation)
    ik._qd_prev = np.array(qd_prev, dtype=float)
    x_in = [float(v) for v in xdot] if as_list else np.array(xdot, dtype=float)
    qd = ik.velocity(q, x_in, jac, dt=dt, rotation=rotation)
    scale_qd = max(1.0, float(np.abs(want[0]).max()))
    # rounding of the solve is relative to the whole vector (a damped, velocity-scaled solve
    # with singular values up to 30 put 5e-11 on a component of 0.02 next to one of 2.175)
    np.testing.assert_allclose(qd, want[0], rtol=1e-9, atol=1e-9 * scale_qd)
    if dt is not None:
        np.testing.assert_allclose(ik.q_next, want[1], rtol=0, atol=1e-12)
    # sigma_min^2 is an eigenvalue of A = J W^-1 J^T, which the fast path forms in floats and
    # the reference with BLAS: they agree to Weyl's bound |d lambda| <= |dA|_2 ~ u tr(A), which
    # near an exact singularity is most of sigma_min^2 (compare in the eigenvalue domain)
    tr_a = float(np.sum(reference_gram(ik, q, jac, qd_prev, rotation).diagonal()))
    np.testing.assert_allclose(ik.sigma_min**2, want[2] ** 2, rtol=1e-9, atol=1e-14 * tr_a)
    # lambda^2 = lambda_max^2 (1 - sigma_min^2 / eps^2): the same allowance, scaled
    atol_lam2 = 1e-14 * tr_a * ik.lambda_max**2 / ik.epsilon**2
    np.testing.assert_allclose(ik.damping_used**2, want[3] ** 2, rtol=1e-9, atol=atol_lam2)
    np.testing.assert_allclose(ik.scale, want[4], rtol=1e-9)  # the tolerance of qd
    assert ik.clamped == want[5]
    return qd


unit = st.floats(0.0, 1.0)


@settings(max_examples=400, deadline=None)
@given(
    st.lists(unit, min_size=7, max_size=7),
    st.lists(st.sampled_from([-1.0, 0.0, 1.0, 0.3, -2.0]), min_size=7, max_size=7),
    st.lists(st.floats(-2.0, 2.0), min_size=6, max_size=6),
    st.sampled_from([None, 1e-3, 0.05]),
    st.sampled_from(["plain", "posture", "position", "no_weighting", "tip", "world_drop"]),
    st.sampled_from([1.0, 0.2, 0.05, 0.01, 0.0]),
    st.booleans(),
    st.sampled_from(KERNELS),
)
def test_fast_wdls_equals_the_reference(frac, prev, xdot, dt, option, shrink, as_list, kernel):
    """Random configurations (also at and near the limits), previous velocities (signs and
    zeros), task velocities, ticks, task options; ``shrink`` scales the Jacobian's weakest
    direction towards a singularity so that both the certified and the damped paths run."""
    lo, hi = PANDA.lower, PANDA.upper
    f = np.array(frac)
    f = np.where(f < 0.05, 0.0, np.where(f > 0.95, 1.0, f))  # some joints exactly at a limit
    q = lo + (hi - lo) * f
    jac = PANDA.jacobian(q)
    u, s, vt = np.linalg.svd(jac, full_matrices=False)
    s[-1] *= shrink
    jac = (u * s) @ vt
    kw = {}
    if option == "posture":
        kw = {"posture_gain": 1.5}
    elif option == "position":
        kw = {"task": "position"}
    elif option == "no_weighting":
        kw = {"joint_limit_weighting": False}
    elif option == "tip":
        kw = {"weights": [1, 1, 1, 0.5, 0.5, 0], "weights_frame": "tip"}
    elif option == "world_drop":
        kw = {"weights": [1, 2, 1, 0, 1, 1]}
    ik = make_ik(PANDA, kernel, **kw)
    x = np.array(xdot)[: ik.m]
    rot = PANDA.forward_matrix(q)[:3, :3]
    compare(ik, q, x, jac, prev, dt=dt, rotation=rot, as_list=as_list)


@pytest.mark.parametrize("kernel", KERNELS)
def test_both_paths_are_taken_and_damping_rises_near_the_singularity(kernel):
    """Stretch the Panda towards its straight-arm singularity: far from it the damping is 0
    and sigma_min is not computed in the solve (the certified bound suffices; it is computed
    when read); as sigma_min falls below the threshold the damping rises monotonically, as
    ``lambda^2 = (1 - (sigma/eps)^2) lambda_max^2`` says, equal to the reference."""
    ik = make_ik(PANDA, kernel, joint_limit_weighting=False, damping=0.05, threshold=0.1)
    xdot = np.array([0.1, 0.0, -0.05, 0.0, 0.1, 0.0])
    q0 = PANDA.home.copy()
    q0[3] = -2.4  # elbow bent
    q1 = PANDA.home.copy()
    q1[3] = -0.0698  # the elbow's upper limit: arm almost straight
    sigmas, damping, certified = [], [], []
    for s in np.linspace(0.0, 1.0, 60):
        q = (1 - s) * q0 + s * q1
        jac = PANDA.jacobian(q)
        compare(ik, q, xdot, jac, np.zeros(7), dt=1e-3)
        ik.velocity(q, xdot, jac, dt=1e-3)
        certified.append(ik._gram is not None)  # the bound decided: no eigenvalues computed
        sigmas.append(ik.sigma_min)
        damping.append(ik.damping_used)
        lam2 = 0.0 if ik.sigma_min >= 0.1 else 0.05**2 * (1 - (ik.sigma_min / 0.1) ** 2)
        np.testing.assert_allclose(ik.damping_used**2, lam2, rtol=1e-9, atol=1e-15)
    sigmas, damping, certified = map(np.array, (sigmas, damping, certified))
    assert certified[0] and not certified[-1]
    assert sigmas[0] > 0.2 and sigmas[-1] < 0.06  # from dexterous to nearly singular
    assert np.all(damping[certified] == 0.0)
    near = sigmas < 0.1
    assert near.sum() > 5 and np.all(damping[near] > 0)
    order = np.argsort(sigmas[near])  # smaller sigma, larger damping
    assert np.all(np.diff(damping[near][order]) <= 1e-15)
    # the certificate never claims too much: certified implies sigma_min >= threshold
    assert np.all(sigmas[certified] >= 0.1)


@pytest.mark.parametrize("kernel", KERNELS)
def test_exactly_singular_jacobian_is_finite_with_and_without_damping(kernel):
    jac = PANDA.jacobian(PANDA.home)
    jac[5] = jac[4]  # rank 5
    for lam in (0.04, 0.0):
        ik = make_ik(PANDA, kernel, damping=lam)
        qd = compare(ik, PANDA.home, np.ones(6) * 0.1, jac, np.ones(7), dt=1e-3)
        assert np.all(np.isfinite(qd))
        assert ik.sigma_min < 1e-7


@pytest.mark.parametrize("kernel", KERNELS)
def test_five_dof_arm_with_a_dropped_tip_axis_equals_the_reference(kernel):
    rng = np.random.default_rng(3)
    ik = make_ik(ARM5, kernel, weights=[1, 1, 1, 1, 1, 0], weights_frame="tip")
    for _ in range(20):
        q = ARM5.random_configuration(rng)
        pose_jac = ARM5.jacobian(q)
        rot = ARM5.forward_matrix(q)[:3, :3]
        compare(ik, q, rng.normal(size=6), pose_jac, rng.normal(size=5), 1e-3, rot)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7), st.booleans())
def test_tip_state_is_forward_and_jacobian(frac, placed):
    """The tick's one-call kinematics equals forward / jacobian / forward_matrix (with and
    without a base placement)."""
    arm = models.panda()
    if placed:
        arm.placement = np.concatenate([[0.3, -0.2, 0.1], quat_exp(np.array([0.1, -0.2, 0.7]))])
    q = arm.lower + (arm.upper - arm.lower) * np.array(frac)
    pose, jac = arm.tip_state(q)
    assert isinstance(pose, list) and len(pose) == 7 and pose[3] >= 0.0
    np.testing.assert_allclose(pose, arm.forward(q), atol=1e-14)
    np.testing.assert_allclose(jac, arm.jacobian(q), atol=1e-14)
    np.testing.assert_allclose(arm.tip_rotation(), arm.forward_matrix(q)[:3, :3], atol=1e-14)
    p, r, j2 = arm.transform_and_jacobian(q)
    np.testing.assert_allclose(p, pose[:3], atol=1e-14)
    np.testing.assert_allclose(j2, jac, atol=1e-14)
    jac[:] = 0.0  # a fresh array each call: the caller may keep or change it
    assert np.abs(arm.tip_state(q)[1]).max() > 0


def reference_execute(runner, arm, ik, dt, end_time):
    """execute()'s pose loop as it was (numpy error vector, numpy reference velocity, the
    reference solve), without logging: the joint references sent every tick."""
    q = arm.home.copy()
    lo, hi = arm.lower, arm.upper
    state = runner.state
    qd_prev = np.zeros(7)
    sent = []
    for _ in range(int(round(end_time / dt))):
        p, rot, jac = (a.copy() for a in arm.transform_and_jacobian(q))
        x = arm.forward(q)
        ex, ey, ez = _rotation_error(state.y[3:].tolist(), rot)
        e = np.array([*(state.y[:3] - p), ex, ey, ez])
        new = runner.step(dt, y=x)
        xdot = 0.5 * (state.yd + new.yd) + (0.5 / dt) * e
        qd, q_next, *_ = reference_velocity(ik, q, xdot, jac, qd_prev, dt, rot)
        qd_prev = qd
        q = np.clip(q_next, lo, hi)
        sent.append(q)
        state = new
    return np.array(sent)


@pytest.mark.parametrize("kernel", KERNELS)
def test_execute_sends_the_reference_loops_commands(kernel):
    """The whole loop (lean kinematics, float error and reference velocity, fast solve) sends
    the same joint references as the loop it replaced, tick by tick, on a Pose DMP."""
    x0 = PANDA.forward(PANDA.home)
    t = np.linspace(0.0, 1.0, 201)
    s = 0.5 - 0.5 * np.cos(np.pi * t)
    pos = x0[:3] + np.stack([0.15 * s, 0.2 * np.sin(np.pi * s), -0.1 * s], 1)
    quat = quat_multiply(quat_exp(np.stack([0.3 * s, -0.2 * s, 0.5 * s], 1)), x0[3:])
    dmp = dk.DMP(n_basis=20, space=Pose()).fit(dk.Trajectory(t, np.concatenate([pos, quat], 1)))
    dt, end = 0.002, 1.2
    want = reference_execute(dmp.runner(), PANDA, WDLS(PANDA), dt, end)
    # feedback_lag=0: the whole tracking error is fed every tick, as the reference loop does
    log = execute(
        dmp.runner(),
        KinematicRobot(PANDA),
        make_ik(PANDA, kernel),
        dt,
        end_time=end,
        feedback_lag=0.0,
    )
    np.testing.assert_allclose(log.joints[1:], want, rtol=0, atol=1e-10)
    assert log.position_error.max() < 1e-4


def test_a_deep_copy_has_its_own_live_tip_reference():
    import copy

    arm = models.panda()
    twin = copy.deepcopy(arm)
    qa, qb = arm.home, arm.home + 0.3
    pose_a, _ = arm.tip_state(qa)
    pose_b, _ = twin.tip_state(qb)
    np.testing.assert_allclose(pose_a, arm.forward(qa), atol=1e-14)
    np.testing.assert_allclose(pose_b, arm.forward(qb), atol=1e-14)
    np.testing.assert_allclose(twin.tip_rotation(), arm.forward_matrix(qb)[:3, :3], atol=1e-14)


def _jacobian(rng, m, n, singular):
    """An (m, n) Jacobian with the singular values ``singular`` (random singular vectors)."""
    u, _ = np.linalg.qr(rng.normal(size=(m, m)))
    v, _ = np.linalg.qr(rng.normal(size=(n, n)))
    k = min(m, n)
    return (u[:, :k] * np.asarray(singular[:k])) @ v[:, :k].T


@settings(max_examples=400, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from([PANDA, ARM5]),
    st.sampled_from(["plain", "posture", "position", "no_weighting", "tip", "world_drop"]),
    st.sampled_from(["spread", "near_threshold", "tiny", "rank_deficient", "large"]),
    st.sampled_from([None, 1e-3]),
    st.sampled_from(KERNELS),
)
def test_fast_wdls_equals_the_reference_on_random_jacobians(seed, arm, option, kind, dt, kernel):
    """Random Jacobians (not the arm's: random singular vectors, chosen singular values) from
    well conditioned to exactly singular, with the smallest singular value on either side of
    and within 1e-12..1e-3 of the threshold, at random joints (also at their limits) and
    previous velocities: the float kernel's joint velocity, reference, sigma_min, damping and
    flags equal the reference formula's (numpy, dsyevd on every call) to 1e-9."""
    rng = np.random.default_rng(seed)
    kw = {
        "plain": {},
        "posture": {"posture_gain": 2.0},
        "position": {"task": "position"},
        "no_weighting": {"joint_limit_weighting": False},
        "tip": {"weights": [1, 1, 1, 0.5, 0.5, 0], "weights_frame": "tip"},
        "world_drop": {"weights": [1, 2, 1, 0, 1, 1]},
    }[option]
    threshold = float(rng.choice([0.04, 0.1, 0.3]))
    ik = make_ik(arm, kernel, threshold=threshold, **kw)
    n = arm.n_joints
    if kind == "spread":
        sv = np.sort(rng.uniform(0.05, 2.0, 6))[::-1]
    elif kind == "near_threshold":  # sigma_min = eps (1 + delta), either side
        delta = float(rng.choice([-1e-3, -1e-7, -1e-12, 0.0, 1e-12, 1e-7, 1e-3]))
        sv = np.array([1.5, 1.2, 0.9, 0.7, 0.5, threshold * (1.0 + delta)])
    elif kind == "tiny":
        sv = np.array([1.0, 0.8, 0.6, 0.4, 0.3, float(rng.choice([1e-4, 1e-8, 1e-12]))])
    elif kind == "rank_deficient":
        sv = np.array([1.0, 0.8, 0.6, 0.4, 0.0, 0.0])
    else:
        sv = np.sort(rng.uniform(1.0, 30.0, 6))[::-1]
    jac = _jacobian(rng, 6, n, sv)
    f = rng.uniform(0.0, 1.0, n)
    f[rng.uniform(size=n) < 0.15] = 0.0  # some joints exactly at a limit
    f[rng.uniform(size=n) < 0.15] = 1.0
    q = arm.lower + (arm.upper - arm.lower) * f
    prev = rng.choice([-1.0, 0.0, 0.5, 1.0], n)
    x = rng.normal(scale=0.3, size=ik.m)
    rot = arm.forward_matrix(q)[:3, :3]
    compare(ik, q, x, jac, prev, dt=dt, rotation=rot, as_list=bool(seed % 2))


@pytest.mark.parametrize("kernel", KERNELS)
def test_the_damping_decision_is_exact_at_the_threshold(kernel):
    """W = I and sigma_min(J) = eps (1 + delta): the solve is undamped (no eigenvalues
    computed) exactly when sigma_min >= eps beyond the rounding allowance, and damped with the
    formula's lambda below; the certificate never passes a sigma_min below the threshold."""
    rng = np.random.default_rng(11)
    eps = 0.05
    ik = make_ik(PANDA, kernel, joint_limit_weighting=False, threshold=eps)
    xdot = np.array([0.1, -0.2, 0.05, 0.3, 0.0, -0.1])
    for delta in (-1e-3, -1e-9, -1e-12, 1e-9, 1e-6, 1e-3):
        jac = _jacobian(rng, 6, 7, [1.4, 1.1, 0.8, 0.6, 0.3, eps * (1.0 + delta)])
        compare(ik, PANDA.home, xdot, jac, np.zeros(7))
        ik.velocity(PANDA.home, xdot, jac)
        certified = ik._gram is not None
        if delta < 0:
            assert not certified and ik.damping_used > 0.0
        elif delta >= 1e-9:  # far above the allowance ~1e-14 tr(A) / eps^2 ~ 1e-11
            assert certified and ik.damping_used == 0.0
        np.testing.assert_allclose(ik.sigma_min, eps * (1.0 + delta), rtol=1e-9)


@settings(max_examples=200, deadline=None)
@given(
    st.integers(1, 6),
    st.integers(1, 9),
    st.integers(0, 2**32 - 1),
    st.booleans(),
    st.sampled_from([1e-6, 1e-3, 0.1]),
)
def test_generated_kernel_is_sound_and_equals_numpy(m, n, seed, weighting, eps2):
    """The generated solve for every size (1-6 rows, 1-9 joints): A equals numpy's
    J W^-1 J^T; when it solves, lambda_min(A) >= eps^2 (the certificate is sound) and
    qd = W^-1 J^T A^-1 b; when it declines, lambda_min(A) is below eps^2 + the allowance."""
    from dmpkit.robot._wdls import solve_kernel

    rng = np.random.default_rng(seed)
    sv = np.exp(rng.uniform(np.log(1e-5), np.log(3.0), min(m, n)))
    jac = _jacobian(rng, m, n, sv)
    if weighting:
        lo = -rng.uniform(0.5, 3.0, n)
        hi = rng.uniform(0.5, 3.0, n)
        mid, h2 = 0.5 * (hi + lo), (0.5 * (hi - lo)) ** 2
        joints = tuple(zip(mid, h2, 2.0 * h2, 1e-6 * h2, strict=True))
        q = rng.uniform(lo, hi)
        prev = rng.choice([-1.0, 0.0, 1.0], n)
        u = q - mid
        d = np.maximum(h2 - u * u, 1e-6 * h2)
        winv = d * d / (d * d + 2.0 * h2 * np.maximum(u * np.sign(prev), 0.0))
    else:
        joints, q, prev, winv = None, np.zeros(n), np.zeros(n), np.ones(n)
    b = rng.normal(size=m)
    rho = 2.0 * (m * n + m + 1) * 1.1102230246251565e-16
    qd, gram, w = solve_kernel(m, n, joints)(q.tolist(), prev.tolist(), jac.tolist(), b, eps2, rho)
    a = (jac * winv) @ jac.T
    tr = float(np.trace(a))
    np.testing.assert_allclose(w, winv, rtol=1e-15)
    np.testing.assert_allclose(np.array(gram), a, rtol=0, atol=1e-14 * tr)
    lam = np.linalg.eigvalsh(a)[0]
    if qd is not None:
        assert lam >= eps2 * (1.0 - 1e-9)
        want = (jac * winv).T @ np.linalg.solve(a, b)
        np.testing.assert_allclose(qd, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())
    else:
        assert lam <= eps2 + 4.0 * rho * tr

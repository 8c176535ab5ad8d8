"""The C kernel of the WDLS tick (``dmpkit.robot._wdls_kernel``) against the generated float
kernel it stands in for, its Jacobi eigenvalues against LAPACK, the C tick of ``execute``
against the Python loop, and the kernel being the one in use when it is built.

The C kernel against the reference formula is ``tests/test_robot_fast_tick.py`` (every solve
test there runs on both kernels).
"""

import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from test_robot_fast_tick import ARM5, PANDA, _jacobian, reference_gram  # noqa: E402

import dmpkit as dk  # noqa: E402
from dmpkit.errors import InvalidInputError  # noqa: E402
from dmpkit.robot import execute as execute_module  # noqa: E402
from dmpkit.robot import ik as ik_module  # noqa: E402
from dmpkit.robot.execute import KinematicRobot, execute  # noqa: E402
from dmpkit.robot.ik import WDLS  # noqa: E402
from dmpkit.robot.planar import PlanarArm  # noqa: E402
from dmpkit.spaces import Pose, quat_exp, quat_multiply  # noqa: E402

BUILT = any(
    p.suffix in (".so", ".pyd") for p in Path(ik_module.__file__).parent.glob("_wdls_kernel*")
)
needs_c = pytest.mark.skipif(ik_module._ckernel is None, reason="the C kernel is not built")

OPTIONS = {
    "plain": {},
    "posture": {"posture_gain": 2.0},
    "position": {"task": "position"},
    "no_weighting": {"joint_limit_weighting": False},
    "tip": {"weights": [1, 1, 1, 0.5, 0.5, 0], "weights_frame": "tip"},
    "world_drop": {"weights": [1, 2, 1, 0, 1, 1]},
}


def test_the_c_kernel_is_the_one_in_use_when_built(monkeypatch):
    """With the extension built, WDLS solves in C and execute() ticks in C (one call each
    for the measurement and the solve per tick), not with the float kernel."""
    if not BUILT:
        pytest.skip("the C kernel is not built (no compiler at install)")
    ck = ik_module._ckernel
    assert ck is not None and execute_module._ckernel is ck
    ik = WDLS(PANDA)
    assert ik._fast
    calls = {"solve": 0, "tick": 0, "measure": 0}

    def counting(name):
        real = getattr(ck, name)

        def wrapped(*args):
            calls[name] += 1
            return real(*args)

        return wrapped

    for name in calls:
        monkeypatch.setattr(ck, name, counting(name))
    monkeypatch.setattr(ik_module, "_c_solve", ck.solve)
    monkeypatch.setattr(ik_module, "solve_kernel", None)  # the float kernel is not reached
    ik.velocity(PANDA.home, np.full(6, 0.1), PANDA.jacobian(PANDA.home), dt=1e-3)
    assert calls["solve"] == 1
    x0 = PANDA.forward(PANDA.home)
    t = np.linspace(0.0, 0.2, 21)
    demo = dk.Trajectory(t, np.tile(x0, (21, 1)) + np.outer(t, [0.1, 0, 0, 0, 0, 0, 0]))
    demo.y[:, 3:] = x0[3:]
    dmp = dk.DMP(n_basis=5, space=Pose()).fit(demo)
    log = execute(dmp.runner(), KinematicRobot(PANDA), ik, 0.01, end_time=0.1)
    assert calls["tick"] == calls["measure"] - 1 == log.t.size - 1 == 10


def _pair(arm, option, threshold):
    c = WDLS(arm, threshold=threshold, **OPTIONS[option])
    f = WDLS(arm, threshold=threshold, **OPTIONS[option])
    f._use_float_kernel()
    assert c._fast and not f._fast
    return c, f


@needs_c
@settings(max_examples=300, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from([PANDA, ARM5]),
    st.sampled_from(sorted(OPTIONS)),
    st.sampled_from(["spread", "near_threshold", "tiny", "rank_deficient"]),
    st.sampled_from([None, 1e-3]),
)
def test_c_and_float_kernels_agree_over_a_run_of_ticks(seed, arm, option, kind, dt):
    """Five ticks in a row (the previous velocity carried: the weights' direction test) on
    random Jacobians from well conditioned to rank-deficient, sigma_min on either side of and
    within 1e-12..1e-3 of the threshold, joints at and near their limits: where both certify
    the undamped solve, the C kernel repeats the float kernel's operations and gives the
    same floats (the tip frame's rotated rows aside, a BLAS product there); elsewhere they
    agree to 1e-9, with the same flags and diagnostics."""
    rng = np.random.default_rng(seed)
    threshold = float(rng.choice([0.04, 0.1]))
    c, f = _pair(arm, option, threshold)
    n = arm.n_joints
    for _ in range(5):
        if kind == "spread":
            sv = np.sort(rng.uniform(0.05, 2.0, 6))[::-1]
        elif kind == "near_threshold":
            delta = float(rng.choice([-1e-3, -1e-7, -1e-12, 0.0, 1e-12, 1e-7, 1e-3]))
            sv = np.array([1.5, 1.2, 0.9, 0.7, 0.5, threshold * (1.0 + delta)])
        elif kind == "tiny":
            sv = np.array([1.0, 0.8, 0.6, 0.4, 0.3, float(rng.choice([1e-4, 1e-8, 1e-12]))])
        else:
            sv = np.array([1.0, 0.8, 0.6, 0.4, 0.0, 0.0])
        jac = _jacobian(rng, 6, n, sv)
        frac = rng.uniform(0.0, 1.0, n)
        frac[rng.uniform(size=n) < 0.2] = 0.0
        frac[rng.uniform(size=n) < 0.2] = 1.0
        q = arm.lower + (arm.upper - arm.lower) * frac
        x = rng.normal(scale=0.5, size=c.m)
        rot = arm.forward_matrix(q)[:3, :3]
        tr = float(np.trace(reference_gram(c, q, jac, c._qd_prev, rot)))
        qc = c.velocity(q, x, jac, dt=dt, rotation=rot)
        qf = f.velocity(q, x.tolist(), jac, dt=dt, rotation=rot)
        certified = c._gram is not None
        assert certified == (f._gram is not None)
        if certified and option != "tip":
            np.testing.assert_array_equal(qc, qf)
            if dt is not None:
                np.testing.assert_array_equal(c.q_next, f.q_next)
            assert c._gram == f._gram
        else:
            scale = max(1.0, float(np.abs(qf).max()))
            np.testing.assert_allclose(qc, qf, rtol=1e-9, atol=1e-9 * scale)
            if dt is not None:
                np.testing.assert_allclose(c.q_next, f.q_next, rtol=0, atol=1e-12)
        np.testing.assert_allclose(c.sigma_min**2, f.sigma_min**2, rtol=1e-9, atol=1e-14 * tr)
        lam_tol = 1e-14 * tr * c.lambda_max**2 / c.epsilon**2
        np.testing.assert_allclose(c.damping_used**2, f.damping_used**2, rtol=1e-9, atol=lam_tol)
        np.testing.assert_allclose(c.scale, f.scale, rtol=1e-9)
        assert c.clamped == f.clamped


@needs_c
@settings(max_examples=300, deadline=None)
@given(
    st.integers(1, 6),
    st.integers(0, 2**32 - 1),
    st.sampled_from(["random", "graded", "singular", "clustered"]),
)
def test_jacobi_eigenvalues_equal_lapack(k, seed, kind):
    """The cyclic Jacobi method of the damped path: every eigenvalue of symmetric positive
    semi-definite k x k matrices (condition numbers up to 1e16, exactly singular, clustered
    eigenvalues) equals LAPACK's to rounding, |d lambda| <= 1e-14 |A|_2 (Weyl)."""
    rng = np.random.default_rng(seed)
    v, _ = np.linalg.qr(rng.normal(size=(k, k)))
    if kind == "random":
        e = rng.uniform(0.0, 3.0, k)
    elif kind == "graded":
        e = 10.0 ** rng.uniform(-16, 1, k)
    elif kind == "singular":
        e = rng.uniform(0.5, 2.0, k)
        e[: max(1, k // 2)] = 0.0
    else:
        e = 1.0 + rng.choice([0.0, 1e-9, 1e-14], k)
    a = (v * e) @ v.T
    a = 0.5 * (a + a.T)
    got = np.array(ik_module._ckernel.eigenvalues(a.tolist()))
    want = np.linalg.eigvalsh(a)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14 * max(np.abs(want).max(), 1e-300))


def _pose_dmp(duration=1.0):
    x0 = PANDA.forward(PANDA.home)
    t = np.linspace(0.0, duration, 201)
    s = 0.5 - 0.5 * np.cos(np.pi * t / duration)
    pos = x0[:3] + np.stack([0.15 * s, 0.2 * np.sin(np.pi * s), -0.1 * s], 1)
    quat = quat_multiply(quat_exp(np.stack([0.3 * s, -0.2 * s, 0.5 * s], 1)), x0[3:])
    return dk.DMP(n_basis=20, space=Pose()).fit(dk.Trajectory(t, np.concatenate([pos, quat], 1)))


def _float_ik(kin, **kw):
    ik = WDLS(kin, **kw)
    ik._use_float_kernel()
    return ik


@needs_c
@pytest.mark.parametrize(
    "case", ["pose", "pose_tip_weights", "pose_posture", "position", "planar", "held"]
)
def test_execute_with_the_c_tick_equals_the_python_loop(case):
    """execute() with the C tick (measure + tick) logs what the Python loop with the float
    kernel logs, tick by tick: joints, measured points, velocities, errors and flags; also
    with tip-frame weights, a posture term, a position DMP, a planar arm and a held robot."""
    dt, end = 0.002, 1.1
    kin, mode, kw, hold = PANDA, None, {}, False
    q0 = None
    if case.startswith("pose"):
        dmp = _pose_dmp()
        if case == "pose_tip_weights":
            kw = {"weights": [1, 1, 1, 1, 0.5, 0], "weights_frame": "tip"}
        elif case == "pose_posture":
            kw = {"posture_gain": 1.0}
    elif case in ("position", "held"):
        start = PANDA.forward(PANDA.home)[:3]
        t = np.linspace(0.0, 1.0, 201)
        s = 0.5 - 0.5 * np.cos(np.pi * t)
        y = start + np.outer(s, [0.1, -0.2, 0.25]) + np.outer(np.sin(np.pi * s), [0, 0, 0.05])
        dmp = dk.DMP(n_basis=20).fit(dk.Trajectory(t, y))
        kw = {"task": "position"}
        hold = case == "held"
    else:
        kin = PlanarArm([0.6, 0.5])
        q0, _ = kin.inverse([0.7, 0.2])
        t = np.linspace(0.0, 1.0, 201)
        s = 0.5 - 0.5 * np.cos(np.pi * t)
        y = kin.forward(q0) + np.outer(s, [-0.4, 0.5])
        dmp = dk.DMP(n_basis=20).fit(dk.Trajectory(t, y))
        kw, mode = {"task": "position"}, "position"

    def callback(t, state, robot):
        if hold and 0.3 <= t < 0.5:
            robot.hold()
        else:
            robot.release()

    logs = []
    for ik in (WDLS(kin, **kw), _float_ik(kin, **kw)):
        robot = KinematicRobot(kin, q0)
        logs.append(
            execute(dmp.runner(), robot, ik, dt, end_time=end, mode=mode, callback=callback)
        )
    c, f = logs
    for name in ("joints", "measured", "joint_velocities", "position_error"):
        np.testing.assert_allclose(getattr(c, name), getattr(f, name), rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.orientation_error, f.orientation_error, rtol=0, atol=1e-12)
    for name in ("velocity_scaled", "limit_clamped", "damped"):
        np.testing.assert_array_equal(getattr(c, name), getattr(f, name))
    np.testing.assert_array_equal(c.t, f.t)
    assert c.measured.shape == f.measured.shape and c.joint_velocities.shape == f.joints.shape
    assert c.reached == f.reached and c.done == f.done
    if case == "pose_posture":
        # the posture term was in play: not the loop without it
        plain = execute(dmp.runner(), KinematicRobot(kin), WDLS(kin), dt, end_time=end)
        assert np.abs(plain.joints - c.joints).max() > 1e-6


@needs_c
def test_execute_c_tick_stopped_early_and_stretched_past_the_workspace():
    """A callback that stops the run early gives logs of the ticks run; a goal out of reach
    (the arm stretched: damping, speed scaling) logs the same flags as the Python loop."""
    start = PANDA.forward(PANDA.home)[:3]
    t = np.linspace(0.0, 1.0, 101)
    y = start + np.outer(t, [1.2, 0.0, 0.3])  # 1.2 m out: beyond the Panda's reach
    dmp = dk.DMP(n_basis=10).fit(dk.Trajectory(t, y))
    logs = [
        execute(dmp.runner(), KinematicRobot(PANDA), ik, 0.005, end_time=1.5)
        for ik in (WDLS(PANDA, task="position"), _float_ik(PANDA, task="position"))
    ]
    c, f = logs
    assert c.damped.any() and c.velocity_scaled.any()
    np.testing.assert_array_equal(c.damped, f.damped)
    np.testing.assert_array_equal(c.velocity_scaled, f.velocity_scaled)
    np.testing.assert_allclose(c.joints, f.joints, rtol=0, atol=1e-9)
    assert np.isfinite(c.joint_velocities).all()
    stop = execute(
        dmp.runner(),
        KinematicRobot(PANDA),
        WDLS(PANDA, task="position"),
        0.005,
        end_time=1.5,
        callback=lambda t, s, r: t >= 0.1,
    )
    assert stop.t.size == 21 and stop.joints.shape == (21, 7)
    assert stop.joint_velocities.shape == (21, 7) and stop.measured.shape == (21, 3)
    assert not stop.joint_velocities[-1].any()
    np.testing.assert_allclose(stop.joints, c.joints[:21], rtol=0, atol=1e-12)


@needs_c
def test_c_kernel_bad_input_names_it():
    ik = WDLS(PANDA)
    jac = PANDA.jacobian(PANDA.home)
    x = np.full(6, 0.1)
    bad = jac.copy()
    bad[2, 3] = math.nan
    for args, match in (
        ((PANDA.home, x, bad), "NaN"),
        ((np.full(7, math.nan), x, jac), "NaN"),
        ((PANDA.home, [0.1] * 5 + [math.inf], jac), "NaN"),
        ((PANDA.home[:6], x, jac), "q must have 7"),
        ((PANDA.home, x, jac[:, :6]), "jacobian must have"),
        ((PANDA.home, x, jac[:4]), "jacobian must have shape"),
        ((PANDA.home, x[:5], jac), "xdot must have 6"),
        ((PANDA.home, ["a"] * 6, jac), "xdot must be a sequence of numbers"),
    ):
        with pytest.raises(InvalidInputError, match=match):
            ik.velocity(*args, dt=1e-3)
    tip = WDLS(PANDA, weights=[1, 1, 1, 1, 1, 0], weights_frame="tip")
    with pytest.raises(InvalidInputError, match="rotation"):
        tip.velocity(PANDA.home, x, jac)
    with pytest.raises(InvalidInputError, match=r"rotation must have shape \(3, 3\)"):
        tip.velocity(PANDA.home, x, jac, rotation=np.eye(2))
    # inputs the kernel does not read directly are converted: lists, ints, float32
    want = ik.velocity(PANDA.home, x, jac, dt=1e-3)
    ik.reset()
    for q, xd, j in (
        (PANDA.home.tolist(), x.tolist(), jac.tolist()),
        (PANDA.home.astype(np.float32).astype(float), tuple(x), jac.astype(np.float64)),
    ):
        ik.reset()
        np.testing.assert_allclose(ik.velocity(q, xd, j, dt=1e-3), want, rtol=0, atol=1e-15)


def test_kinematic_robot_command_checks_and_clips():
    """The robot's command (one C check for q_ref and one for qd_ref when built): within the
    limits it is followed, outside it is clipped, NaN is refused naming the argument, a held
    robot ignores it; the caller's arrays are copied."""
    robot = KinematicRobot(PANDA)
    q = PANDA.home + 0.01
    qd = np.full(7, 0.2)
    robot.command(q, qd, 0.001)
    q[:] = 0.0
    qd[:] = 0.0
    np.testing.assert_array_equal(robot.joint_positions(), PANDA.home + 0.01)
    np.testing.assert_array_equal(robot.joint_velocities(), np.full(7, 0.2))
    far = PANDA.upper + 0.5
    far[0] = PANDA.lower[0] - 1.0
    robot.command(far, qd, 0.001)
    want = np.clip(far, PANDA.lower, PANDA.upper)
    np.testing.assert_array_equal(robot.joint_positions(), want)
    for q_ref, qd_ref, match in (
        (np.full(7, math.nan), qd, "q_ref"),
        (PANDA.home, np.full(7, math.inf), "qd_ref"),
        (PANDA.home[:5], qd, "q_ref"),
    ):
        with pytest.raises(InvalidInputError, match=match):
            robot.command(q_ref, qd_ref, 0.001)
    with pytest.raises(InvalidInputError, match="dt"):
        robot.command(PANDA.home, qd, -1.0)
    robot.hold()
    with pytest.raises(InvalidInputError, match="q_ref"):
        robot.command(np.full(7, math.nan), qd, 0.001)  # refused also while held
    robot.command(PANDA.home, np.ones(7), 0.001)
    np.testing.assert_array_equal(robot.joint_positions(), want)
    assert not robot.joint_velocities().any()
    assert robot.t == pytest.approx(0.003)
    # a copy (or a pickled robot) has its own joints, which its commands move
    import copy
    import pickle

    for twin in (copy.deepcopy(robot), pickle.loads(pickle.dumps(robot))):
        twin.release()
        twin.command(PANDA.home + 0.02, qd, 0.001)
        np.testing.assert_array_equal(twin.joint_positions(), PANDA.home + 0.02)
        np.testing.assert_array_equal(robot.joint_positions(), want)
    robot.set_joint_positions(PANDA.home)
    robot.release()
    robot.command(PANDA.home + 0.03, qd, 0.001)
    np.testing.assert_array_equal(robot.joint_positions(), PANDA.home + 0.03)

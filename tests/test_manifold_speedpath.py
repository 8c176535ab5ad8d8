"""The lean one-sample paths of the manifold runners equal the reference formulas to rounding
(issue 9 item 3: the runner steps avoid per-step work, not accuracy)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import dmpkit as dk
from dmpkit.errors import InvalidInputError
from dmpkit.spaces import (
    SO3,
    SPD,
    Pose,
    UnitQuaternion,
    _sym_fn,
    expm_symmetric_derivatives,
    quat_exp,
    quat_matrix,
    quat_multiply,
    quat_to_rotation,
    spd_sample,
    unmandel,
)


def _spd(rng, n, cond):
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    lam = np.exp(rng.uniform(-0.5, 0.5, n) * np.log(cond))
    return (q * lam) @ q.T


@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(1, 4),
    seed=st.integers(0, 2**32 - 1),
    log_scale=st.floats(-9.0, 0.7),
    degenerate=st.sampled_from(["none", "equal", "close"]),
)
def test_spd_sample_equals_daleckii_krein(n, seed, log_scale, degenerate):
    """X, dX/dt, d2X/dt2 of one sample equal SPD.from_tangent and expm_symmetric_derivatives
    (the vectorized rollout path) to rounding, also for coincident and nearly coincident
    eigenvalues of U (the series branch of the second divided differences)."""
    rng = np.random.default_rng(seed)
    m = n * (n + 1) // 2
    r = rng.normal(size=m) * 10**log_scale
    rd, rdd = rng.normal(size=(2, m))
    if degenerate == "equal":
        r[n:] = 0.0
        r[:n] = r[0]
    elif degenerate == "close" and n > 1:
        r[n:] = 0.0
        r[1] = r[0] + 1e-7 * (1 + abs(r[0]))
    goal = _spd(rng, n, 100.0)
    half = _sym_fn(goal, np.sqrt)
    x, xd, xdd = spd_sample(half, r, rd, rdd)
    _, ud, udd = expm_symmetric_derivatives(unmandel(r, n), unmandel(rd, n), unmandel(rdd, n))
    ref = (SPD(n).from_tangent(r, goal), half @ ud @ half, half @ udd @ half)
    for got, want in zip((x, xd, xdd), ref, strict=True):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * np.abs(want).max())
    np.testing.assert_array_equal(x, x.T)


def _spd_dmp():
    t = np.linspace(0.0, 2.0, 400)
    s = t / 2.0
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    a = np.diag([1.0, 2.0, 0.5])
    b = np.array([[3.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 2.0]])
    sp = SPD(3)
    pts = np.array([sp.exp(a, v * sp.log(a, b)) for v in mj])
    return dk.DMP(20, space=sp).fit((t, pts))


def test_spd_runner_matches_rollout():
    """The SPD runner (one-sample path) reproduces the rollout (vectorized path) to rounding:
    points, dX/dt and d2X/dt2 on the whole grid."""
    dmp = _spd_dmp()
    dt = 0.004
    roll = dmp.rollout(dt=dt)
    run = dmp.runner()
    states = [run.state] + [run.step(dt) for _ in range(len(roll.t) - 1)]
    for got, want in (
        (np.array([s.y for s in states]), roll.y),
        (np.array([s.yd for s in states]), roll.yd),
        (np.array([s.ydd for s in states]), roll.ydd),
    ):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * np.abs(want).max())


def _plain(run):
    """Switch a ManifoldRunner's SPD shortcuts off (the general path of before)."""
    run._move_spd_goal = lambda decay: False
    run._spd_measured = lambda y: None
    return run


def _compare(lean, plain, steps, measured=None, dt=0.002):
    """Step both runners alike: the same states to 1e-9 while both take the same kind of
    step. The two decide that the goal filter has converged (gap below 1e-12) from gaps
    rounded differently (the lean one keeps the first gap times the decays, the general one
    takes the logarithm every step), so they may resume the nominal path one step apart: from
    then on they differ by the nominal table's interpolation of the forced response against
    the general step's integration of the input (seen 9e-9 at dt = 0.01), so 1e-7."""
    tol, switched = 1e-9, 0
    for k in range(steps):
        y = None if measured is None else measured(k, lean.state.y)
        a, b = lean.step(dt, y=y), plain.step(dt, y=y)
        if (lean._g is lean._g_target) != (plain._g is plain._g_target):
            tol, switched = 1e-7, switched + 1
        for u, v in zip(a[2:], b[2:], strict=True):
            np.testing.assert_allclose(u, v, rtol=0, atol=tol * max(np.abs(v).max(), 1.0))
        assert abs(a.phase - b.phase) <= 1e-12
    assert switched <= 1  # one step apart at most


def test_spd_goal_filter_lean_equals_general():
    """The SPD goal filter (decay product on one decomposition of the gap, batched eigh)
    gives the states of the general path (to_tangent / from_tangent every step) to rounding,
    through the filter's convergence and a second goal change mid-filter."""
    dmp = _spd_dmp()
    sp = SPD(3)
    lean, plain = dmp.runner(), _plain(dmp.runner())
    g1 = sp.exp(dmp.goal, 0.3 * sp.log(dmp.goal, np.eye(3)))
    g2 = sp.exp(dmp.goal, -0.2 * sp.log(dmp.goal, np.diag([2.0, 1.0, 1.5])))
    for run in (lean, plain):
        run.step(0.01)
        run.goal = g1
    _compare(lean, plain, 30, dt=0.01)
    assert lean._spd_filter is not None  # the lean path ran
    for run in (lean, plain):
        run.goal = g2
    _compare(lean, plain, 500, dt=0.01)  # the filter converges and the nominal path resumes
    assert lean._g is lean._g_target and plain._g is plain._g_target


def test_spd_measured_lean_equals_general():
    """Phase stopping with a measured SPD matrix: the lean tangent map (no validation
    decompositions) gives the general path's states; a non-symmetric measurement within the
    tolerance, and one that validation rejects, take the validating path."""
    dmp = _spd_dmp()
    lean, plain = dmp.runner(), _plain(dmp.runner())

    def measured(k, y):
        if k >= 200:  # released
            return None
        m = y * 1.01
        if k % 7 == 0:
            m[0, 1] += 1e-12 * abs(m[0, 1])  # not exactly symmetric: validated
        return m

    assert lean._spd_measured(lean.state.y * 1.01) is not None  # the lean path runs
    _compare(lean, plain, 400, measured)
    bad = lean.state.y.copy()
    bad[0, 1] += 1.0
    with pytest.raises(InvalidInputError, match="y"):
        lean.step(0.002, y=bad)
    with pytest.raises(InvalidInputError, match="y"):
        lean.step(0.002, y=-np.eye(3))


def _rotation_dmps():
    t = np.linspace(0.0, 1.0, 300)
    s = t / t[-1]
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    axis = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    rv = np.outer(mj * 2.0, axis) + 0.2 * np.stack([np.sin(np.pi * s) ** 2, 0 * s, mj], 1)
    q = quat_multiply(
        quat_exp(rv), np.array([0.9, 0.1, 0.3, -0.3]) / np.linalg.norm([0.9, 0.1, 0.3, -0.3])
    )
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    pose = np.concatenate([np.outer(mj, [0.3, -0.2, 0.4]), q], 1)
    return {
        "quaternion": (dk.DMP(15, space=UnitQuaternion()).fit((t, q)), quat_exp([0.0, 0.5, 0.2])),
        "so3": (
            dk.DMP(15, space=SO3()).fit((t, quat_to_rotation(q).as_matrix())),
            quat_matrix(quat_exp([0.0, 0.5, 0.2])),
        ),
        "pose": (
            dk.DMP(15, space=Pose()).fit((t, pose)),
            np.concatenate([[0.1, 0.2, 0.0], quat_exp([0.0, 0.5, 0.2])]),
        ),
    }


def _rotation_plain(run):
    """The goal filter of before: the gap Log(g conj(g*)) recomputed every step, and the inner
    runner's forcing at the current phase looked up again after every re-anchoring."""
    move, inner = run._move_rotation_goal, run._inner
    reanchor = inner._reanchor_moving

    def move_plain(decay):
        run._rot_filter = None  # the filter state starts afresh: c = decay, gap from Log
        move(decay)

    def reanchor_plain(y, yd, start, goal, goal_list=None):
        reanchor(np.array(y, dtype=float), np.array(yd, dtype=float), np.array(start), goal)
        inner._z = None

    run._move_rotation_goal = move_plain
    inner._reanchor_moving = inner._reanchor_moving_floats = reanchor_plain
    return run


@pytest.mark.parametrize("name", ["quaternion", "so3", "pose"])
def test_rotation_goal_filter_lean_equals_general(name):
    """Quaternion, SO3 and pose goal filter with the decaying gap kept (not recomputed) and the
    inner forcing updated with the amplitude (not looked up) give the states of the general
    formulas to rounding: a goal change, phase stopping while the goal moves, the filter's
    convergence and the nominal path after it."""
    dmp, other = _rotation_dmps()[name]
    lean, plain = dmp.runner(), _rotation_plain(dmp.runner())
    for run in (lean, plain):
        run.step(0.005)
        run.goal = other
    _compare(lean, plain, 40, dt=0.005)
    assert lean._rot_filter is not None and lean._inner._moving is not None

    def measured(k, y):
        if k >= 40:  # released: no measurement (sigma is forgotten, the nominal path resumes)
            return None
        return y * 1.001 if name != "so3" else quat_matrix(quat_exp([0.003, 0, 0])) @ y

    _compare(lean, plain, 500, measured, dt=0.005)
    assert lean._g is lean._g_target and plain._g is plain._g_target


# -- the one-sample rotation maps in plain floats (issue 9 item 3, issue 10's control tick) --
_unit4 = st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
    lambda v: sum(x * x for x in v) > 1e-2
)
_vec3 = st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3)


@settings(max_examples=300, deadline=None)
@given(
    r=_vec3,
    scale=st.sampled_from([1.0, 0.3, 1e-3, 9e-4, 1e-6, 1e-9, 0.0]),
    rd=_vec3,
    rdd=_vec3,
    g=_unit4,
)
def test_rotation_floats_equal_vectorized_maps(r, scale, rd, rdd, g):
    """The runner's one-sample output (quaternion Exp(r) g, angular velocity and acceleration)
    in plain floats equals UnitQuaternion.from_tangent and angular_rates (the rollout's
    vectorized formulas) to 1e-12, on both branches of the small-angle series (|r| around
    1e-3 and 1e-8, and 0) and up to angles beyond pi."""
    from dmpkit.manifold import _rotation_floats
    from dmpkit.spaces import angular_rates

    g = np.array(g) / np.linalg.norm(g)
    r = np.array(r) * scale
    q, w, a = _rotation_floats(r.tolist(), rd, rdd, g.tolist())
    w_ref, a_ref = angular_rates(r, np.array(rd), np.array(rdd))
    size = 1.0 + np.abs(rd).max() ** 2 + np.abs(rdd).max()
    np.testing.assert_allclose(q, UnitQuaternion().from_tangent(r, g), rtol=0, atol=1e-14)
    np.testing.assert_allclose(w, w_ref, rtol=0, atol=1e-12 * size)
    np.testing.assert_allclose(a, a_ref, rtol=0, atol=1e-12 * size)


@settings(max_examples=200, deadline=None)
@given(q=_unit4)
def test_quat_matrix_floats_equals_quat_matrix(q):
    """The flat-list rotation matrix of the SO3 runner is quat_matrix exactly."""
    from dmpkit.spaces import _quat_matrix_floats

    q = (np.array(q) / np.linalg.norm(q)).tolist()
    np.testing.assert_array_equal(_quat_matrix_floats(q), quat_matrix(q))


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(["quaternion", "so3", "pose"]),
    rv=_vec3,
    p=_vec3,
    filtering=st.booleans(),
)
def test_measured_rotation_fast_path_equals_to_tangent(name, rv, p, filtering):
    """The tangent coordinates of a measured point, mapped in plain floats, equal the space's
    to_tangent at the current goal to 1e-12, also while the goal filter moves the goal (then
    kept as floats, made a point only where one is read)."""
    dmp, other = _ROT[name]
    run = dmp.runner()
    run.step(0.01)
    if filtering:
        run.goal = other
        run.step(0.01)
        run.step(0.01)
        assert run._g is not run._g_target
    base = {"quaternion": dmp.goal, "so3": _G_Q, "pose": dmp.goal[3:]}[name]
    q = quat_multiply(quat_exp(np.array(rv) * 0.6), base)
    y = {"quaternion": q, "so3": quat_matrix(q), "pose": np.concatenate([p, q])}[name]
    fast = run._tangent_of_measured(y)
    ref = run.space.to_tangent(y, run._goal_point())
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12 * max(1.0, np.abs(ref).max()))


_ROT = _rotation_dmps()
_G_Q = dk.spaces.as_quaternion(_ROT["so3"][0].goal, True)


@pytest.mark.parametrize("name", ["quaternion", "so3", "pose"])
def test_goal_filter_goal_kept_as_floats(name):
    """While the rotation goal filter moves the goal, reading it as a point (a measured point
    that takes the validating path, a new goal mid-filter) gives what the floats hold, and
    the runner steps on exactly as one that never made it a point."""
    dmp, other = _ROT[name]
    a, b = dmp.runner(), dmp.runner()
    for run in (a, b):
        run.step(0.01)
        run.goal = other
        run.step(0.01)
    assert type(a._g) is list
    point = a._goal_point()
    gq = a._gq
    want = quat_matrix(gq) if name == "so3" else np.array(gq)
    np.testing.assert_array_equal(point[3:] if name == "pose" else point, want)
    for k in range(30):
        y = a.state.y
        sa = a.step(0.01, y=y.tolist() if k % 3 == 0 else y)  # lists: validated, goal as point
        sb = b.step(0.01, y=y.copy())
        for u, v in zip(sa[2:], sb[2:], strict=True):
            np.testing.assert_allclose(u, v, rtol=0, atol=1e-12)
    for run in (a, b):
        run.goal = dmp.goal  # a new goal mid-filter: the hemisphere test reads the goal
    for _ in range(400):
        sa, sb = a.step(0.01), b.step(0.01)
    np.testing.assert_allclose(sa.y, sb.y, rtol=0, atol=1e-12)
    assert a._g is a._g_target


def _ude_dmps():
    dmps = {}
    for name in ("quaternion", "so3"):
        dmp, other = _ROT[name]
        data = dmp.rollout(dt=1.0 / 299)
        space = UnitQuaternion() if name == "quaternion" else SO3()
        dmps[name] = (dk.DMP(15, "ude", space=space).fit((data.t, data.y)), other)
    return dmps


_UDE = _ude_dmps()


@pytest.mark.parametrize("name", ["quaternion", "so3"])
def test_ude_goal_filter_floats_equal_vectorized(name):
    """The Ude runner's geodesic goal filter in plain floats gives the goal of the vectorized
    formula Exp(d Log(g conj(g*))) g* every step, through its convergence to g*."""
    from dmpkit.spaces import as_quaternion, quat_conjugate, quat_log

    dmp, other = _UDE[name]
    run = dmp.runner()
    run.step(0.01)
    run.goal = other
    target = as_quaternion(other, name == "so3")
    g = np.array(run._g_tuple)
    for _ in range(600):
        run.step(0.01)
        decay = np.exp(-dmp.alpha_goal * 0.01 / run.duration)
        gap = quat_log(quat_multiply(g, quat_conjugate(target)))
        g = (
            target
            if np.abs(gap).max() * decay < 1e-12
            else quat_multiply(quat_exp(decay * gap), target)
        )
        np.testing.assert_allclose(run._g_tuple, g, rtol=0, atol=1e-14)
    assert run._g is run._g_target


@settings(max_examples=80, deadline=None)
@given(rv=_vec3, noise=st.sampled_from([0.0, 1e-14, 1e-13, 1e-9, 1e-7]), seed=st.integers(0, 99))
def test_ude_measured_matrix_fast_path_equals_validation(rv, noise, seed):
    """A measured rotation matrix orthonormal within 1e-12 is mapped in plain floats
    (Shepperd); it gives the validating path's quaternion (SO3.validate, then scipy) as the
    same rotation to 1e-12; matrices further off take the validating path."""
    from dmpkit.spaces import as_quaternion

    run = _UDE["so3"][0].runner()
    m = quat_matrix(quat_exp(np.array(rv) * 0.6))
    m = m + noise * np.random.default_rng(seed).uniform(-1, 1, (3, 3))
    fast = np.array(run._measured(m))
    ref = as_quaternion(SO3().validate(m, "y"), True)
    np.testing.assert_allclose(fast * np.sign(fast @ ref), ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("space", ["quaternion", "pose"])
def test_measured_quaternions_are_checked_alike_as_lists_and_arrays(space):
    # an array used to be normalized at any norm above 0.5 (even 3) while the same values as a
    # list were refused at 1e-6 with advice to pass an argument step() does not have
    t = np.linspace(0.0, 1.0, 200)
    q = quat_exp(np.c_[0.5 * t, 0.2 * t, 0 * t])
    sp, pts = (dk.UnitQuaternion(), q) if space == "quaternion" else (dk.Pose(), np.c_[t, t, t, q])
    dmp = dk.DMP(20, space=sp).fit((t, pts))
    steps = {}
    for kind in ("array", "list"):
        run = dmp.runner()
        run.step(0.01)
        y = run.state.y.copy()
        y[-4:] *= 1.001  # sensor drift: normalized
        steps[kind] = run.step(0.01, y=y if kind == "array" else y.tolist()).y
        for bad in (0.6, 3.0):
            z = run.state.y.copy()
            z[-4:] *= bad
            with pytest.raises(dk.InvalidInputError, match="^y.*: a measured quaternion must be"):
                run.step(0.01, y=z if kind == "array" else z.tolist())
    assert np.array_equal(steps["array"], steps["list"])

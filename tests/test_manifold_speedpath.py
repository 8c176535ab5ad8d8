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
    for k in range(steps):
        y = None if measured is None else measured(k, lean.state.y)
        a, b = lean.step(dt, y=y), plain.step(dt, y=y)
        for u, v in zip(a[2:], b[2:], strict=True):
            np.testing.assert_allclose(u, v, rtol=0, atol=1e-9 * max(np.abs(v).max(), 1.0))
        assert abs(a.phase - b.phase) <= 1e-12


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

    def reanchor_plain(y, yd, start, goal):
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
    assert lean._rot_filter is not None and lean._inner._shift is not None

    def measured(k, y):
        if k >= 40:  # released: no measurement (sigma is forgotten, the nominal path resumes)
            return None
        return y * 1.001 if name != "so3" else quat_matrix(quat_exp([0.003, 0, 0])) @ y

    _compare(lean, plain, 500, measured, dt=0.005)
    assert lean._g is lean._g_target and plain._g is plain._g_target

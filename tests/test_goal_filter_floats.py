"""The rotation goal filter's lean inner step (issue 9, speed item 3): the inner runner keeps a
state re-anchored in plain floats as lists and steps it with one small product
(``Runner._reanchor_moving_floats`` then ``Runner._step_moving_lists``). It must give the
general step's states (the vectorized ``_forcing`` and ``_step_general``, unchanged) to
rounding, whatever comes next: the lean step, a measured step, a new goal, the filter's end."""

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import dmpkit as dk
from dmpkit.spaces import (
    SO3,
    SPD,
    Pose,
    UnitQuaternion,
    quat_exp,
    quat_matrix,
    quat_multiply,
    quat_to_rotation,
)

TOL = 1e-12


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
    a = np.diag([1.0, 2.0, 0.5])
    b = np.array([[3.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 2.0]])
    spd = np.array([SPD(3).exp(a, v * SPD(3).log(a, b)) for v in mj])
    return {
        "spd": dk.DMP(15, space=SPD(3)).fit((t, spd)),
        "quaternion": dk.DMP(15, space=UnitQuaternion()).fit((t, q)),
        "so3": dk.DMP(15, space=SO3()).fit((t, quat_to_rotation(q).as_matrix())),
        "pose": dk.DMP(15, space=Pose()).fit((t, pose)),
    }


_DMPS = _rotation_dmps()


def _turned(name, point, rv, shift=0.0):
    """``point`` turned by the rotation vector ``rv`` (and a pose moved by ``shift``)."""
    if name == "spd":  # R X R^T (1 + shift): still positive definite
        m = quat_matrix(quat_exp(rv))
        x = (m @ point @ m.T) * (1.0 + shift)
        return 0.5 * (x + x.T)  # exactly symmetric: the lean path of a measured SPD matrix
    if name == "so3":
        return quat_matrix(quat_exp(rv)) @ point
    if name == "pose":
        return np.concatenate([point[:3] + shift, quat_multiply(quat_exp(rv), point[3:])])
    return quat_multiply(quat_exp(rv), point)


def _general(run):
    """``run`` with its inner runner re-anchored by the array path and stepped by the general
    step (the forcing looked up in the table every step, phase stopping by the general
    step's matrices): the reference."""
    inner = run._inner

    def reanchor(y, yd, start, goal, goal_list=None):
        inner._reanchor_moving(
            np.array(y, dtype=float), np.array(yd, dtype=float), np.array(start, dtype=float), goal
        )
        inner._z = None  # the general step evaluates the forcing at the current phase itself

    inner._reanchor_moving_floats = reanchor
    inner._step_measured_lists = lambda dt, y, *rotation: None  # phase stopping: general step
    inner._step_moving_lists = lambda dt: None
    inner._step_nominal_kernel = lambda dt, *rotation: None  # the numpy nominal step
    return run


def _assert_close(a, b):
    assert abs(a.t - b.t) <= 1e-12 and abs(a.phase - b.phase) <= TOL
    for u, v in zip(a[2:], b[2:], strict=True):
        np.testing.assert_allclose(u, v, rtol=0, atol=TOL * max(np.abs(v).max(), 1.0))


@pytest.mark.parametrize("name", ["quaternion", "so3", "pose", "spd"])
def test_lean_goal_filter_trajectory_equals_general_step(name):
    """1200 steps of a rotation or SPD runner: phase stopping (a robot tracking the command,
    then held off it), a goal change, a second one while the filter moves, phase stopping
    while the goal moves (a measured point held off the command) and after, the release (sigma
    fades), the filter's convergence, a change of the control period and a third goal change:
    every state equals the general step's to rounding, and the lean steps carried it all."""
    dmp = _DMPS[name]
    lean, ref = dmp.runner(), _general(dmp.runner())
    general = []
    step_general = lean._inner._step_general

    def counted(*args):
        general.append(lean.t)
        return step_general(*args)

    lean._inner._step_general = counted
    goals = {
        20: _turned(name, dmp.goal, [0.0, 0.5, 0.2], 0.1),
        90: _turned(name, dmp.goal, [0.3, -0.2, 0.1], -0.05),
        1140: _turned(name, dmp.goal, [-0.2, 0.0, 0.4], 0.02),
    }
    got, want = [], []
    for k in range(1200):
        dt = 0.002 if k < 600 else 0.003
        if k in goals:
            lean.goal = ref.goal = goals[k]
        if k == 1099:
            assert lean._g is lean._g_target and ref._g is ref._g_target  # converged
        y = None
        if k < 10:  # the robot tracks the command
            y = ref.state.y
        elif k < 20 or 200 <= k < 230 or 700 <= k < 730 or 1110 <= k < 1140:
            y = _turned(name, ref.state.y, [0.004, 0.0, -0.002], 0.001)
        got.append(lean.step(dt, y=y))
        want.append(ref.step(dt, y=y))
    for part, tol in enumerate((TOL, TOL, TOL, 10 * TOL, 10 * TOL)):
        # t, phase, point to 1e-12 of the peak; velocity and acceleration to 1e-11 of theirs:
        # the acceleration carries K (g - y) / tau^2 and, while the phase is stopped, both
        # carry the slow-down factor, whose gain (1e4 / extent^2) amplifies the rounding of
        # the tracking error (the SPD runner's reach 1.4e-12 there, the rotations' 1e-13)
        a = np.array([np.ravel(s[part]) for s in got])
        b = np.array([np.ravel(s[part]) for s in want])
        np.testing.assert_allclose(a, b, rtol=0, atol=tol * max(np.abs(b).max(), 1.0))
    assert len(general) <= 2  # the lean steps carried it all (the first step sets dt)


_floats = st.floats(-2.0, 2.0)


@settings(max_examples=100, deadline=None)
@given(
    name=st.sampled_from(["quaternion", "pose"]),
    phase_at=st.floats(0.0, 1.0),
    state=st.lists(_floats, min_size=24, max_size=24),
    dt=st.sampled_from([0.001, 0.002, 0.0137]),
    carried=st.booleans(),
)
def test_lean_inner_step_equals_general_step(name, phase_at, state, dt, carried):
    """One re-anchoring and inner step at any phase inside the table, any state, start and
    goal (the inner runner of a rotation runner, 3-D and 6-D): the lean float step gives the
    general step's ``y, yd, ydd`` and phase, also when its forcing is carried over from a
    previous lean step with another amplitude (``u_old - K x (shift - shift_old)``)."""
    dmp = _DMPS[name]
    n = 6 if name == "pose" else 3
    runs = [dmp.runner()._inner for _ in range(2)]
    for r in runs:
        r.step(dt)
        r._theta = phase_at * r._theta_end
    y, yd, start, goal = (state[k * 6 : k * 6 + n] for k in range(4))
    goal = goal if name == "pose" else [0.0] * n
    lean, ref = runs
    if carried:  # a lean step first, from another state with another start
        lean._reanchor_moving_floats(yd, y, goal, np.array(goal))
        if lean._step_moving_lists(dt) is None:  # only at the table's end
            assert lean._theta + lean._h >= lean._theta_end
            return
        ref._reanchor_moving(np.array(yd), np.array(y), np.array(goal, dtype=float), np.array(goal))
        ref._z = None
        ref.step(dt)
    lean._reanchor_moving_floats(y, yd, start, np.array(goal))
    out = lean._step_moving_lists(dt)
    ref._reanchor_moving(
        np.array(y), np.array(yd), np.array(start, dtype=float), np.array(goal, dtype=float)
    )
    ref._z = None
    s = ref.step(dt)
    if out is None:  # only at the table's end
        assert lean._theta + lean._h >= lean._theta_end
        return
    phase, rows = out
    assert abs(phase - s.phase) <= TOL
    for got, want in zip(rows, (s.y, s.yd, s.ydd), strict=True):
        np.testing.assert_allclose(got, want, rtol=0, atol=TOL * max(np.abs(want).max(), 1.0))
    np.testing.assert_array_equal(lean._out, np.array(rows))  # the array state is the same


@settings(max_examples=100, deadline=None)
@given(
    theta=st.floats(0.0, 1.0),
    shift=st.lists(_floats, min_size=6, max_size=6),
)
def test_forcing_floats_equals_forcing(theta, shift):
    """The input ``u`` in plain floats equals the vectorized :meth:`Runner._forcing` with the
    same amplitude shift, anywhere inside the table (Hermite weights, one interval's rows)."""
    inner = _DMPS["pose"].runner()._inner
    theta *= inner._theta_end * (1 - 1e-9)
    inner._shift = np.array(shift)
    want = inner._forcing(theta, np.empty(6))
    got = inner._forcing_floats(theta, shift, inner._stiffness * math.exp(-inner._alpha_x * theta))
    np.testing.assert_allclose(got, want, rtol=0, atol=TOL * max(np.abs(want).max(), 1.0))


@pytest.mark.parametrize("name", ["quaternion", "pose"])
def test_floats_state_settles_for_every_other_step(name):
    """A state re-anchored in floats and then stepped any other way (a measured point, a goal
    set on the inner runner) is first made the arrays the general step reads, and a plain
    ``step`` takes the lean step: the same states as the array re-anchoring, then and on the
    steps after."""
    dmp = _DMPS[name]
    n = 6 if name == "pose" else 3
    rng = np.random.default_rng(3)
    y, yd, start = (rng.normal(size=n).tolist() for _ in range(3))
    goal = np.zeros(n)
    for case in ("measured", "goal", "plain step"):
        lean, ref = dmp.runner()._inner, dmp.runner()._inner
        for r in (lean, ref):
            r.step(0.002)
        lean._reanchor_moving_floats(y, yd, start, goal)
        ref._reanchor_moving(np.array(y), np.array(yd), np.array(start), goal)
        ref._z = None
        kwargs = {}
        if case == "measured":
            kwargs = {"y": np.array(y) + 0.01}
        elif case == "goal":
            lean.goal = ref.goal = np.full(n, 0.1)
        a = lean.step(0.002, **kwargs)
        b = ref.step(0.002, **kwargs)
        assert (lean._moving is None) == (case != "plain step")  # plain: the lean step ran
        _assert_close(a, b)
        for _ in range(20):
            _assert_close(lean.step(0.002), ref.step(0.002))


@settings(max_examples=100, deadline=None)
@given(
    name=st.sampled_from(["quaternion", "pose"]),
    phase_at=st.floats(0.0, 1.0),
    state=st.lists(_floats, min_size=30, max_size=30),
    dt=st.sampled_from([0.001, 0.002, 0.0137]),
    case=st.sampled_from(["measured", "sigma only", "re-anchored", "re-anchored after lean"]),
)
def test_lean_phase_stopping_step_equals_general_step(name, phase_at, state, dt, case):
    """Phase stopping in plain floats (``Runner._step_measured_lists``), at any phase inside
    the table, any state and measurement: a measured step after a free one, a step with only
    the displacement sigma of an earlier pull (no measurement), and a measured step of a state
    re-anchored by the goal filter (after a general or after a lean step) give the general
    step's ``y, yd, ydd`` and phase, and the same states on the general steps after it."""
    dmp = _DMPS[name]
    n = 6 if name == "pose" else 3
    y, yd, start, goal, meas = (np.array(state[k * 6 : k * 6 + n]) * 0.1 for k in range(5))
    if name != "pose":
        goal = np.zeros(n)
    lean, ref = dmp.runner()._inner, dmp.runner()._inner
    for r in (lean, ref):
        r.step(dt)
        r._theta = phase_at * r._theta_end
    if case != "measured":  # an earlier pull: sigma is not zero
        for r in (lean, ref):
            r.step(dt, y=r.state.y + meas)
        if case == "re-anchored after lean":
            out = lean._step_measured_lists(dt, (lean.state.y + meas).tolist())
            ref.step(dt, y=ref.state.y + meas)
            if out is None:
                return
    if case.startswith("re-anchored"):
        lean._reanchor_moving_floats(y.tolist(), yd.tolist(), start.tolist(), goal)
        ref._reanchor_moving(y.copy(), yd.copy(), start.copy(), goal)
        ref._z = None
    m = None if case == "sigma only" else (y + meas).tolist()
    out = lean._step_measured_lists(dt, m)
    s = ref.step(dt, y=None if m is None else np.array(m))
    if out is None:  # only at the table's end
        assert lean._theta + lean._h >= lean._theta_end
        return
    phase, rows = out
    assert abs(phase - s.phase) <= TOL
    for got, want in zip(rows, (s.y, s.yd, s.ydd), strict=True):
        np.testing.assert_allclose(got, want, rtol=0, atol=TOL * max(np.abs(want).max(), 1.0))
    for _ in range(3):  # the lists settle into the arrays the general step reads
        if lean._theta + lean._h >= lean._theta_end:
            break
        _assert_close(
            lean.step(dt, y=lean.state.y + 0.5 * meas), ref.step(dt, y=ref.state.y + 0.5 * meas)
        )


def test_spd_goal_filter_trajectory_equals_vectorized_filter():
    """The SPD goal filter in one call (:func:`~dmpkit.spaces.spd_goal_filter_step`: the goal
    as ``L L^T``, its whitening, the point's, start's and velocity's tangent
    coordinates) against the vectorized filter of ``ManifoldRunner._move_goal`` (the geodesic
    ``from_tangent(decay * to_tangent(G, T), T)``, ``SPD.to_tangent``, the Daleckii-Krein
    inverse) on 700 steps with two goal changes, one while the filter moves, a measured
    stretch while it moves and a change of the control period: the same states to 1e-12 of
    their peaks (velocity and acceleration 1e-11), and the lean filter carried every step."""
    dmp = _DMPS["spd"]
    lean, ref = dmp.runner(), dmp.runner()
    ref._move_spd_goal = lambda decay: False  # the vectorized filter of _move_goal
    calls = []
    move = lean._move_spd_goal

    def counted(decay):
        calls.append(decay)
        return move(decay)

    lean._move_spd_goal = counted
    goals = {
        5: _turned("spd", dmp.goal, [0.0, 0.5, 0.2], 0.1),
        60: _turned("spd", dmp.goal, [0.3, -0.2, 0.1], -0.05),
    }
    got, want = [], []
    for k in range(700):
        dt = 0.002 if k < 300 else 0.003
        if k in goals:
            lean.goal = ref.goal = goals[k]
        y = None
        if 100 <= k < 120:
            y = _turned("spd", ref.state.y, [0.004, 0.0, -0.002], 0.001)
        got.append(lean.step(dt, y=y))
        want.append(ref.step(dt, y=y))
    for part, tol in enumerate((TOL, TOL, TOL, 10 * TOL, 10 * TOL)):
        a = np.array([np.ravel(s[part]) for s in got])
        b = np.array([np.ravel(s[part]) for s in want])
        np.testing.assert_allclose(a, b, rtol=0, atol=tol * max(np.abs(b).max(), 1.0))
    assert len(calls) > 600  # the filter moved the goal on (almost) every step


def _spd_from(v, scale):
    """An SPD matrix ``expm(scale * unmandel(v))``."""
    from dmpkit.spaces import expm_symmetric_derivatives, unmandel

    u = scale * unmandel(np.array(v), 3)
    return expm_symmetric_derivatives(u, 0 * u, 0 * u)[0]


@settings(max_examples=100, deadline=None)
@given(
    vals=st.lists(_floats, min_size=30, max_size=30),
    c=st.floats(1e-6, 1.0),
    scale=st.sampled_from([0.05, 0.5, 1.5]),
)
# seen in CI: a tangent 5.1e-12 off at scale 1.5, over the 1e-12 this test once asked
@example(
    vals=[0.0] * 6 + [-1.9375, 0.0, 0.0, 1.5, 2.0, 0.0, 2.0, -2.0] + [0.0] * 16, c=1.0, scale=1.5
)
def test_spd_goal_filter_step_equals_vectorized_formula(vals, c, scale):
    """:func:`~dmpkit.spaces.spd_goal_filter_step` for any target, initial goal, point, start,
    velocity and filter fraction ``c``: the goal ``T^1/2 expm(c log(T^-1/2 G0 T^-1/2)) T^1/2``
    (``SPD.exp``/``SPD.log``), its whitening (``SPD.whitening``), ``SPD.to_tangent`` of the
    point and the start and the tangent velocity
    (:func:`~dmpkit.spaces.expm_symmetric_derivative_inverse`): the goal and its whitening
    to 1e-12 of their largest entry, the tangents to 1e-11, the velocity to 1e-10."""
    from dmpkit.spaces import (
        expm_symmetric_derivative_inverse,
        mandel,
        spd_goal_filter_step,
        unmandel,
    )

    sp = SPD(3)
    target, g0, point, start = (_spd_from(vals[k * 6 : k * 6 + 6], scale) for k in range(4))
    velocity = unmandel(np.array(vals[24:30]), 3)
    t_inv, t_half, _ = sp.whitening(target)
    lam, vec = np.linalg.eigh(t_inv @ g0 @ t_inv)
    out = spd_goal_filter_step(
        t_half @ vec, (0.5 * np.log(lam)).tolist(), c, point, start, velocity
    )
    assert out is not None
    g, inv_half, half, gmax, r, r0, rd = out
    want_g = sp.exp(target, c * sp.log(target, g0))
    np.testing.assert_allclose(g, want_g, rtol=0, atol=TOL * np.abs(want_g).max())
    np.testing.assert_array_equal(g, g.T)  # exactly symmetric
    w_inv, w_half, w_lam = sp.whitening(want_g)
    for got, want in ((inv_half, w_inv), (half, w_half)):
        np.testing.assert_allclose(got, want, rtol=0, atol=TOL * np.abs(want).max())
    assert abs(gmax - np.max(np.abs(np.log(w_lam)))) <= TOL * max(gmax, 1.0)
    want_r = sp.to_tangent(point, want_g)
    want_r0 = sp.to_tangent(start, want_g)
    want_rd = mandel(
        expm_symmetric_derivative_inverse(unmandel(want_r, 3), w_inv @ velocity @ w_inv)
    )
    # the tangents are logarithms of whitened matrices and the tangent velocity goes through
    # the inverse of the exponential's derivative; the rounding of both grows with the spread
    # of the eigenvalues (at scale 1.5: 5.1e-12 seen on a tangent, 1.1e-12 on a velocity),
    # so 1e-11 and 1e-10 of the largest entry
    for got, want, tol in (
        (r, want_r, 10 * TOL),
        (r0, want_r0, 10 * TOL),
        (rd, want_rd, 100 * TOL),
    ):
        np.testing.assert_allclose(got, want, rtol=0, atol=tol * max(np.abs(want).max(), 1.0))

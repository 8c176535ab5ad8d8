"""The C kernel of the runners' lean steps (``dmpkit._rotation_kernel``) against its twin.

The twin is the plain-float code of dmpkit where there is one (``Runner._forcing_floats``,
``ManifoldRunner._measured_floats`` and ``_convert_floats``, which call
``quat_log_of_product`` and ``_rotation_floats``) and, for the two matrix products the
Python paths leave to numpy, explicit sums in the kernel's order: the kernel must give the
same floats, bit for bit (it is built with ``-ffp-contract=off``). Without the kernel the
runners take their numpy paths, which agree with it to rounding (the last test, and the
lean-versus-general tests of ``test_goal_filter_floats.py`` run either way).
"""

import math
import types
from bisect import bisect_right

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import dmpkit as dk
from dmpkit import runner as runner_module
from dmpkit.errors import InvalidInputError
from dmpkit.manifold import _HIGH, _LOW, ManifoldRunner, _jl_inverse_times
from dmpkit.runner import Runner
from dmpkit.spaces import Pose, UnitQuaternion, quat_exp, quat_log_of_product, quat_multiply
from dmpkit.ude import _exp_times

_rk = runner_module._rk
pytestmark = pytest.mark.skipif(_rk is None, reason="dmpkit._rotation_kernel not built")

_T = np.linspace(0.0, 1.0, 201)
_S = 0.5 - 0.5 * np.cos(np.pi * _T)
_Q = quat_multiply(
    quat_exp(np.stack([0.6 * _S, -0.4 * _S, 0.9 * _S], 1)), np.array([0.5, 0.5, -0.5, 0.5])
)
_P = np.stack([0.3 * _S, 0.2 * np.sin(np.pi * _S), -0.1 * _S], 1)
_DMPS = {
    0: dk.DMP(n_basis=15).fit(dk.Trajectory(_T, _P)),
    1: dk.DMP(n_basis=15, space=UnitQuaternion()).fit((_T, _Q)),
    2: dk.DMP(n_basis=15, space=Pose()).fit((_T, np.concatenate([_P, _Q], 1))),
}


def _inner(mode, dt):
    """A runner on the tangent coordinates (a plain runner for mode 0) with its step
    matrices built for ``dt``."""
    run = _DMPS[mode].runner()
    run.step(dt)
    return run if mode == 0 else run._inner


def _table(nodes, steps, uin):
    """What :meth:`Runner._forcing_floats` reads, for one input table."""
    return types.SimpleNamespace(
        _nodes=list(nodes),
        _n_int=len(nodes) - 1,
        _steps_list=list(steps),
        _uin=np.asarray(uin),
        _uin_at=None,
        _uin_of=None,
    )


def _rotation(mode, gq, prev):
    """What :meth:`ManifoldRunner._measured_floats` and ``_convert_floats`` read."""
    return types.SimpleNamespace(
        _rot=True, _pose=mode == 2, _so3=False, _spd=False, _g_quat=list(gq), _q_out=prev
    )


def _output(rot, phase, y, yd, ydd):
    """(point, q, p, yd, ydd) of :meth:`ManifoldRunner._convert_floats`."""
    state = ManifoldRunner._convert_floats(rot, 0.0, phase, y, yd, ydd)
    p = getattr(rot, "_p_out", None)  # set for poses only
    return (state.y.tolist(), rot._q_out, p, rot._yd_out, state.ydd.tolist())


def twin_measured(
    ctx, nodes, steps, uin, y, z, sig, ysig, u, shift, meas, goal, theta, gain, out, mode, gq,
    prev, low, high,
):  # fmt: skip
    """``_rotation_kernel.measured`` in plain floats (see the module notes)."""
    assert (low, high) == (_LOW, _HIGH)  # _measured_floats reads the module's bounds
    n = len(y)
    c = list(ctx)
    h, alpha_x, stiffness = c[:3]
    rot = _rotation(mode, gq, prev)
    zeros = [0.0] * n
    if meas is not None:
        if mode:
            try:
                meas = ManifoldRunner._measured_floats(rot, meas)
            except InvalidInputError:
                return None
            if meas is None:
                return None
        ref = y if sig is None else ysig
        err = [m - v for m, v in zip(meas, ref, strict=True)]
    else:
        err = [-v for v in sig]
    ee = 0.0
    for e in err:
        ee += e * e
    if not math.isfinite(ee):
        return None
    slow = 1.0 / (1.0 + gain * ee)
    theta = theta + slow * h
    s2 = slow * slow
    s3 = s2 * slow
    powers = [c[3 + 42 * p : 3 + 42 * (p + 1)] for p in range(4)]
    mat = [a + slow * b + s2 * d + s3 * e for a, b, d, e in zip(*powers, strict=True)]
    phase = math.exp(-alpha_x * theta)
    u_next = Runner._forcing_floats(
        _table(nodes, steps, uin), theta, shift or zeros, stiffness * phase
    )
    rows = [y, z, sig or zeros, err, u, u_next, goal]
    full = []
    for r in range(6):
        m = mat[7 * r : 7 * r + 7]
        row = []
        for k in range(n):
            acc = m[0] * rows[0][k]
            for j in range(1, 7):
                acc = acc + m[j] * rows[j][k]
            row.append(acc)
        full.append(row)
    new_sig = full[4]
    if meas is None:
        ss = 0.0
        for v in new_sig:
            ss += v * v
        if gain * ss < 1e-9:
            new_sig = None
    out[:] = full[:3]
    lists = mode == 0
    head = (
        theta,
        phase,
        full[0],
        full[1] if lists else None,
        full[2] if lists else None,
        full[3],
        new_sig,
        full[5],
        u_next,
    )
    if lists:
        return head
    return head + _output(rot, phase, *full[:3])


def twin_nominal(m3, comb, nodes, steps, hom, theta, alpha_x, hom_out, out, mode, gq, prev):
    """``_rotation_kernel.nominal`` in plain floats: the nominal step of :meth:`Runner.step`
    with its two products as sums in the kernel's order."""
    m = np.asarray(m3).ravel().tolist()
    x = np.asarray(hom).tolist()
    n = len(x[0])
    new = [
        [m[3 * r] * x[0][k] + m[3 * r + 1] * x[1][k] + m[3 * r + 2] * x[2][k] for k in range(n)]
        for r in range(3)
    ]
    nodes, steps = list(nodes), list(steps)
    i = bisect_right(nodes, theta) - 1
    if i >= len(nodes) - 1:
        i = len(nodes) - 2
    h = steps[i]
    s = (theta - nodes[i]) / h
    s2 = s * s
    s3 = s2 * s
    w0, w1, w2, w3 = 1 - 3 * s2 + 2 * s3, (s - 2 * s2 + s3) * h, 3 * s2 - 2 * s3, (s3 - s2) * h
    a, b, c, d = np.asarray(comb)[i].tolist()
    flat = [v for row in new for v in row]
    res = [
        v + (w0 * p + w1 * q + w2 * r + w3 * t)
        for v, p, q, r, t in zip(flat, a, b, c, d, strict=True)
    ]
    rows = [res[k * n : (k + 1) * n] for k in range(3)]
    hom_out[:] = new
    out[:] = rows
    phase = math.exp(-alpha_x * theta)
    if mode == 0:
        return phase
    return (phase,) + _output(_rotation(mode, gq, prev), phase, *rows)


def twin_goal(
    ctx, mm, nodes, steps, uin, c, gap, tq, q_out, yd_out, start_q, p_out, start_p, ptarget,
    pgap, amp, theta, out, mode, lean, tau, meas, sig, ysig, gain, low, high,
):  # fmt: skip
    """``_rotation_kernel.goal`` in plain floats: ``ManifoldRunner._move_rotation_goal``'s
    arithmetic, the shift of :meth:`Runner._reanchor_moving_floats`, the forcing at the
    current phase looked up, then the step of :meth:`Runner._step_moving_lists` with its
    product as sums in the kernel's order and the output map at the new goal (``lean`` 0),
    or :func:`twin_measured` on the re-anchored state (``lean`` 1)."""
    pose = mode == 2
    gx, gy, gz = gap
    qw, qx, qy, qz = _exp_times(c * gx, c * gy, c * gz, tq)
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    nq = [qw / n, qx / n, qy / n, qz / n]
    r = quat_log_of_product(q_out, nq)
    rd = _jl_inverse_times(r, yd_out[3:] if pose else yd_out)
    r0 = quat_log_of_product(start_q, nq)
    if pose:
        (tx, ty, tz), (px, py, pz) = ptarget, pgap
        pos = [tx + c * px, ty + c * py, tz + c * pz]
        goal = pos + [0.0, 0.0, 0.0]
        y, yd, start = p_out + [*r], yd_out[:3] + [*rd], start_p + [*r0]
        new_g = pos + nq
    else:
        goal = [0.0, 0.0, 0.0]
        y, yd, start = list(r), list(rd), list(r0)
        new_g = nq
    shift = [(g - s) - a for g, s, a in zip(goal, start, amp, strict=True)]
    h, alpha_x, stiffness = list(ctx)[:3]
    table = _table(nodes, steps, uin)
    u = Runner._forcing_floats(table, theta, shift, stiffness * math.exp(-alpha_x * theta))
    head = (nq, new_g, goal, start, shift)
    if lean:
        z = [v * tau for v in yd]
        res = twin_measured(
            ctx, nodes, steps, uin, y, z, sig, ysig, u, shift, meas, goal, theta, gain, out,
            mode, nq, list(q_out), low, high,
        )  # fmt: skip
        if res is None:
            return None
        return res[:2] + head + res[9:] + (res[2], res[5], res[6], res[7], res[8])
    theta = theta + h
    phase = math.exp(-alpha_x * theta)
    u_next = Runner._forcing_floats(table, theta, shift, stiffness * phase)
    m = np.asarray(mm).ravel().tolist()
    rows = [y, yd, u, u_next, goal]
    res = []
    for i in range(3):
        row = []
        for k in range(len(y)):
            acc = m[5 * i] * rows[0][k]
            for j in range(1, 5):
                acc = acc + m[5 * i + j] * rows[j][k]
            row.append(acc)
        res.append(row)
    out[:] = res
    rot = _rotation(mode, nq, list(q_out))
    return (theta, phase) + head + _output(rot, phase, *res)


def _bits(x):
    """Every float of a nested result by its bits (``float.hex`` tells -0.0 from 0.0)."""
    if isinstance(x, list | tuple):
        return [_bits(v) for v in x]
    return x.hex() if isinstance(x, float) else x


_SCALES = st.sampled_from([0.0, 1e-10, 1e-6, 1e-3, 0.3, 2.0, 3.1])


@st.composite
def _vectors(draw, n, scale=None):
    scale = draw(_SCALES) if scale is None else scale
    return [scale * draw(st.floats(-1.0, 1.0)) for _ in range(n)]


@st.composite
def _quaternions(draw, norm=1.0):
    v = np.array([draw(st.floats(-1.0, 1.0)) for _ in range(4)]) + [1e-3, 0.0, 0.0, 0.0]
    return (norm * v / np.linalg.norm(v)).tolist()


@st.composite
def _measured_cases(draw):
    mode = draw(st.sampled_from([0, 1, 2]))
    dt = draw(st.sampled_from([0.001, 0.002, 0.0137]))
    n = {0: 3, 1: 3, 2: 6}[mode]
    vec = lambda: draw(_vectors(n))  # noqa: E731
    lag = draw(st.booleans())
    sig = vec() if lag else None
    ysig = vec() if lag else None
    kind = draw(st.sampled_from(["point", "none", "bad norm", "bad position", "list"]))
    if not lag and kind == "none":
        kind = "point"
    gq = draw(_quaternions())
    prev = draw(st.one_of(st.none(), _quaternions()))
    if kind == "none":
        meas = None
    elif mode == 0:
        meas = vec()
    else:
        norm = draw(st.floats(0.995, 1.005)) if kind != "bad norm" else 1.02
        q = draw(_quaternions(norm))
        if mode == 2:
            pos = draw(_vectors(3))
            if kind == "bad position":
                pos[1] = math.inf
            q = pos + q
        meas = q if kind == "list" else np.array(q)
    return dict(
        mode=mode,
        dt=dt,
        y=vec(),
        z=vec(),
        sig=sig,
        ysig=ysig,
        u=vec(),
        shift=draw(st.one_of(st.none(), _vectors(n))),
        meas=meas,
        goal=vec() if mode == 2 else [0.0] * n,
        phase_at=draw(st.floats(0.0, 1.0)),
        gain=draw(st.sampled_from([None, 0.0, 3.0, 1e6])),
        gq=gq,
        prev=prev,
    )


@settings(max_examples=300, deadline=None)
@given(case=_measured_cases())
@example(  # a rotation vector below 1e-8 and a held robot (sigma only, forgotten)
    case=dict(mode=2, dt=0.002, y=[0.0] * 6, z=[1e-9] * 6, sig=[1e-12] * 6, ysig=[0.0] * 6,
              u=[0.0] * 6, shift=None, meas=None, goal=[0.1, 0.2, 0.3, 0.0, 0.0, 0.0],
              phase_at=0.3, gain=None, gq=[1.0, 0.0, 0.0, 0.0], prev=[-1.0, 0.0, 0.0, 0.0])
)  # fmt: skip
def test_measured_kernel_is_the_twin(case):
    """The phase-stopping step at any phase inside the table, for any state (with or without
    sigma, an amplitude shift), any measurement (tangent coordinates; a measured quaternion
    or pose as an array or a list, unit within the tolerance or not, a pose with an infinite
    position) and slow-down gain: the same result and output rows, bit for bit."""
    inner = _inner(case["mode"], case["dt"])
    theta = case["phase_at"] * (inner._theta_end - inner._h) * (1 - 1e-12)
    gain = inner.phase_stop_gain if case["gain"] is None else case["gain"]
    args = [
        inner._kctx,
        inner._knodes,
        inner._ksteps,
        memoryview(inner._uin),
        case["y"],
        case["z"],
        case["sig"],
        case["ysig"],
        case["u"],
        case["shift"],
        case["meas"],
        case["goal"],
        theta,
        gain,
    ]
    rot = [case["mode"], case["gq"], case["prev"], _LOW, _HIGH]
    n = len(case["y"])
    out_c, out_t = np.full((3, n), np.nan), np.full((3, n), np.nan)
    got = _rk.measured(*args, memoryview(out_c), *rot)
    want = twin_measured(*args, out_t, *rot)
    assert _bits(got) == _bits(want)
    if want is not None:
        assert out_c.tobytes() == out_t.tobytes()
    if case["mode"] and case["meas"] is not None and not isinstance(case["meas"], list):
        bad = abs(np.linalg.norm(case["meas"][-4:]) - 1.0) >= 1e-2 or not np.all(
            np.isfinite(case["meas"])
        )
        assert (got is None) == bad  # refused exactly when the Python path validates


@settings(max_examples=300, deadline=None)
@given(
    mode=st.sampled_from([0, 1, 2]),
    dt=st.sampled_from([0.001, 0.002, 0.0137]),
    hom=st.lists(st.floats(-3.0, 3.0), min_size=18, max_size=18),
    scale=_SCALES,
    phase_at=st.floats(0.0, 1.0),
    gq=_quaternions(),
    prev=st.one_of(st.none(), _quaternions()),
    fresh=st.booleans(),
)
def test_nominal_kernel_is_the_twin(mode, dt, hom, scale, phase_at, gq, prev, fresh):
    """The nominal step anywhere on the table (its last node included), any homogeneous
    state (read from an array or from the kernel's own buffer, which it overwrites): the
    same result, state and output rows, bit for bit."""
    inner = _inner(mode, dt)
    n = 6 if mode == 2 else 3
    x = scale * np.array(hom[: 3 * n]).reshape(3, n)
    theta = phase_at * inner._theta_end
    args = [inner._km3, memoryview(inner._comb), inner._knodes, inner._ksteps]
    rot = [mode, gq, prev]
    hom_c, out_c = np.full((3, n), np.nan), np.full((3, n), np.nan)
    hom_t, out_t = np.full((3, n), np.nan), np.full((3, n), np.nan)
    if fresh:
        src = x
    else:  # in place: the kernel reads its own output buffer
        hom_c[:] = x
        src = memoryview(hom_c)
    got = _rk.nominal(*args, src, theta, inner._alpha_x, memoryview(hom_c), memoryview(out_c), *rot)
    want = twin_nominal(*args, x, theta, inner._alpha_x, hom_t, out_t, *rot)
    assert _bits(got) == _bits(want)
    assert hom_c.tobytes() == hom_t.tobytes() and out_c.tobytes() == out_t.tobytes()


@settings(max_examples=300, deadline=None)
@given(
    mode=st.sampled_from([1, 2]),
    dt=st.sampled_from([0.001, 0.002, 0.0137]),
    c=st.floats(1e-9, 1.0),
    gap=_vectors(3),
    quats=st.lists(_quaternions(), min_size=3, max_size=3),
    vecs=st.lists(_vectors(6), min_size=8, max_size=8),
    phase_at=st.floats(0.0, 1.0),
    feedback=st.sampled_from(["none", "measured", "measured, sigma", "sigma", "bad norm"]),
    meas_q=_quaternions(),
    gain=st.sampled_from([None, 0.0, 1e6]),
)
def test_goal_kernel_is_the_twin(
    mode, dt, c, gap, quats, vecs, phase_at, feedback, meas_q, gain
):  # fmt: skip
    """A goal-filter step for any filter state (decay product, first gap, target), any last
    output, start and amplitude, at any phase inside the table, without feedback or with
    phase stopping (a measured point, unit within the tolerance or not; sigma): the same
    result and output rows, bit for bit."""
    inner = _inner(mode, dt)
    n = 6 if mode == 2 else 3
    tq, q_out, start_q = quats
    yd_out, p_out, start_p, ptarget, pgap, amp, sig, ysig = vecs
    pose = mode == 2
    theta = phase_at * (inner._theta_end - inner._h) * (1 - 1e-12)
    args = [
        inner._kctx,
        inner._kmm,
        inner._knodes,
        inner._ksteps,
        memoryview(inner._uin),
        c,
        gap,
        tq,
        q_out,
        yd_out[:n],
        start_q,
        p_out[:3] if pose else None,
        start_p[:3] if pose else None,
        ptarget[:3] if pose else None,
        pgap[:3] if pose else None,
        amp[:n],
        theta,
    ]
    lean = 0 if feedback == "none" else 1
    meas = None
    if "measured" in feedback or feedback == "bad norm":
        q = (np.array(meas_q) * (1.02 if feedback == "bad norm" else 1.0)).tolist()
        meas = np.array(p_out[:3] + q if pose else q)
    with_sig = "sigma" in feedback
    gain = inner.phase_stop_gain if gain is None else gain
    fb = [
        lean,
        inner.duration,
        meas,
        sig[:n] if with_sig else None,
        ysig[:n] if with_sig else None,
        gain,
        _LOW,
        _HIGH,
    ]
    out_c, out_t = np.full((3, n), np.nan), np.full((3, n), np.nan)
    got = _rk.goal(*args, memoryview(out_c), mode, *fb)
    want = twin_goal(*args, out_t, mode, *fb)
    assert _bits(got) == _bits(want)
    assert (got is None) == (feedback == "bad norm")
    if got is not None:
        assert out_c.tobytes() == out_t.tobytes()


def _turned(point, rv, shift=0.0):
    """``point`` with its quaternion turned by the rotation vector ``rv`` (and a pose's
    position shifted)."""
    point = point.copy()
    point[-4:] = quat_multiply(quat_exp(np.array(rv)), point[-4:])
    if point.size == 7:
        point[:3] += shift
    return point


@pytest.mark.parametrize("scenario", ["fed", "goal"])
@pytest.mark.parametrize("mode", [1, 2])
def test_runners_with_and_without_the_kernel_agree(mode, scenario, monkeypatch):
    """1200 steps of a quaternion or pose runner, "fed": nominal, a robot that tracks, one held
    off the command, the release (sigma fades), a goal change with the robot measured while
    the goal moves; "goal": nominal, a goal change, a second one while the goal moves, the
    filter's convergence; both with a change of the control period. With the kernel and on the numpy paths the same
    states to rounding (1e-12 of the peaks; 1e-11 for velocities and accelerations, which
    carry the slow-down's gain), and the kernel made the lean steps."""
    dmp = _DMPS[mode]
    calls = {"measured": 0, "nominal": 0, "goal": 0}

    def counted(name):
        fn = getattr(_rk, name)

        def call(*args):
            calls[name] += 1
            return fn(*args)

        return call

    kernel = types.SimpleNamespace(**{name: counted(name) for name in calls})
    if scenario == "fed":
        goals = {300: _turned(dmp.goal, [0.2, -0.1, 0.3])}
    else:
        goals = {20: _turned(dmp.goal, [0.2, -0.1, 0.3], 0.05), 150: _turned(dmp.goal, [0, 0.3, 0])}
    runs = {}
    for name, k in (("kernel", kernel), ("numpy", None)):
        monkeypatch.setattr(runner_module, "_rk", k)
        run = dmp.runner()
        states = []
        for i in range(1200):
            dt = 0.002 if i < 400 else 0.003
            if i in goals:
                run.goal = goals[i]
            y = None
            if scenario == "goal":
                pass
            elif 50 <= i < 100 or 300 <= i < 320:
                y = run.state.y
            elif 100 <= i < 140 or 320 <= i < 330:
                y = _turned(run.state.y, [0.01, 0.0, -0.01], 0.002)
            states.append(run.step(dt, y=y))
        runs[name] = states
    if scenario == "fed":
        # the first 50 steps nominal (the first one sets dt), then the lean measured steps:
        # while sigma fades after the release (about tau / lambda) they carry the steps
        # without y too
        assert calls["measured"] > 400 and calls["nominal"] >= 45
    else:  # the filter's steps but its first for each target, the period change and its
        # convergence, then the nominal path
        assert calls["goal"] > 900 and calls["nominal"] > 250
    for part, tol in ((0, 1e-12), (1, 1e-12), (2, 1e-12), (3, 1e-11), (4, 1e-11)):
        a = np.array([np.ravel(s[part]) for s in runs["kernel"]])
        b = np.array([np.ravel(s[part]) for s in runs["numpy"]])
        # seen: 3e-15 of the peak (point), 1e-14 (velocity), 1.5e-14 (acceleration)
        np.testing.assert_allclose(a, b, rtol=0, atol=tol * max(np.abs(b).max(), 1.0))


def test_runner_copies_and_pickles_with_the_kernel_views():
    """A runner holds memoryviews for the kernel (which pickle refuses): deep copies and
    pickled runners view their own arrays, step on the kernel and give the same states."""
    import copy
    import pickle

    run = _DMPS[2].runner()
    for k in range(40):
        run.step(0.002, y=run.state.y if 20 <= k else None)
    copies = [copy.deepcopy(run), pickle.loads(pickle.dumps(run))]
    for c in copies:
        assert c._inner._kout_v.obj is c._inner._kout is not run._inner._kout
    for k in range(60):
        fed = k < 10
        want = run.step(0.002, y=run.state.y if fed else None)
        for c in copies:
            got = c.step(0.002, y=c.state.y if fed else None)
            for a, b in zip(got, want, strict=True):
                assert np.array_equal(a, b)
    assert run._inner._out is run._inner._kout  # the kernel's steps ran

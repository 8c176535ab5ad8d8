"""The compiled SPD goal filter step (``dmpkit._spd_kernel``) against its numpy twin
(``spaces._spd_goal_filter_step_numpy``) and against the reference formulas.

The twin's eigendecompositions are LAPACK's, the kernel's cyclic Jacobi, so the two agree to
the rounding of the decompositions, not bit for bit. That rounding grows with the conditions:
an eigenvalue of ``G`` is off by about ``eps ||G||`` (LAPACK; Jacobi is more accurate,
Demmel & Veselic 1992), which moves ``G^-1/2`` by about ``eps cond(G)`` of its largest entry
(the divided differences of ``x^-1/2`` are at most ``g_min^-3/2 / 2``), and the logarithm of
the whitened point ``W`` adds its own ``cond(W)`` (``d log / dl = 1 / l``). So the tolerance
is ``KAPPA_TOL * kappa`` of the largest entry (at least 1), ``kappa = cond(G)`` for ``G``'s
square roots and ``cond(G) cond(W)`` for the tangents, ``W`` the whitened point (or start),
for ``cond(G) cond(W)`` up to the spaces' ``MAX_CONDITION`` (1e12).

Seen on this machine (OpenBLAS; 6000 random cases, n = 2, 3, 4, 6, nearly and exactly
repeated eigenvalues, conditions log-uniform up to 1e12): kernel against twin at most
11 eps kappa (2.4e-15 kappa); reference identities at most 25 eps (``G^1/2 G^1/2 = G``),
13 eps sqrt(cond G) (``G^-1/2 G^1/2 = I``), 13 eps kappa (``G^-1/2 G G^-1/2 = I``), 10 eps
kappa (``G^1/2 expm(U) G^1/2`` = the point), 4 eps kappa (the tangent velocity of ``X' = X``
is the identity). ``KAPPA_TOL = 5e-14`` (225 eps): the checks of the tests below came to at
most 6.3% of it in 3000 random draws of their arguments.
"""

import inspect
import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from dmpkit import spaces
from dmpkit.spaces import (
    MAX_CONDITION,
    SPD,
    _spd_goal_filter_step_numpy,
    expm_symmetric_derivative_inverse,
    mandel,
    spd_goal_filter_step,
    unmandel,
)

pytestmark = pytest.mark.skipif(spaces._spd_kernel is None, reason="dmpkit._spd_kernel not built")

EPS = np.finfo(float).eps
#: tolerance per unit of condition, of the largest entry (see the module docstring)
KAPPA_TOL = 5e-14
#: spacings of a nearly repeated eigenvalue pair (0: repeated up to the rounding of Q D Q^T)
SPACINGS = [None, 0.0, 1e-15, 1e-12, 1e-9, 1e-6]


def _spd(rng, n, cond, spacing):
    """A random ``Q diag(l) Q^T`` with ``l`` from 1 to ``cond`` (log-uniform between), the
    first two ``spacing`` apart relatively when ``spacing`` is not None."""
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    lam = np.exp(rng.uniform(0.0, math.log(cond), n))
    lam[0], lam[-1] = 1.0, cond
    if spacing is not None:
        lam[1] = lam[0] * (1.0 + spacing)
    x = (q * lam) @ q.T
    return 0.5 * (x + x.T)


def _case(n, seed, log_g, log_w, log_s, spacing, scale):
    """Kernel arguments: ``m``, ``mu/2`` and ``c`` giving a goal ``G`` of condition
    ``10^log_g`` (times ``10^scale``), a point and a start whose whitened forms have
    conditions ``10^log_w``, ``10^log_s``, and a random symmetric velocity."""
    rng = np.random.default_rng(seed)
    g = _spd(rng, n, 10.0**log_g, spacing) * 10.0**scale
    lam, vec = np.linalg.eigh(g)
    mu_half = rng.normal(size=n).tolist()
    c = float(rng.uniform(0.0, 1.0))
    m = vec * np.sqrt(lam) / np.exp(c * np.array(mu_half))  # G = m diag(e^(c mu)) m^T
    half = (vec * np.sqrt(lam)) @ vec.T
    point = half @ _spd(rng, n, 10.0**log_w, spacing) @ half
    start = half @ _spd(rng, n, 10.0**log_s, spacing) @ half
    v = rng.normal(size=(n, n))
    velocity = half @ (v + v.T) @ half
    return m, mu_half, c, 0.5 * (point + point.T), 0.5 * (start + start.T), velocity


def _close(got, want, kappa, what):
    got, want = np.asarray(got), np.asarray(want)
    err = float(np.max(np.abs(got - want)))
    bound = KAPPA_TOL * kappa * max(float(np.max(np.abs(want))), 1.0)
    assert err <= bound, f"{what}: {err:.3g} > {bound:.3g} (kappa {kappa:.3g})"


def _conditions(g, inv_half, point, start):
    whitened = (inv_half @ x @ inv_half for x in (point, start))
    return (np.linalg.cond(g), *(np.linalg.cond(0.5 * (w + w.T)) for w in whitened))


_cases = dict(
    n=st.sampled_from([2, 3, 4, 6]),
    seed=st.integers(0, 2**32 - 1),
    log_g=st.floats(0.0, 12.0),
    log_w=st.floats(0.0, 1.0),
    log_s=st.floats(0.0, 1.0),
    spacing=st.sampled_from(SPACINGS),
    scale=st.floats(-3.0, 3.0),
)


def _split(log_g, log_w, log_s):
    """Conditions with ``cond(G) cond(W) <= MAX_CONDITION``: ``log_w``, ``log_s`` in [0, 1]
    are fractions of what ``G`` leaves."""
    room = math.log10(MAX_CONDITION) - log_g
    return log_g, log_w * room, log_s * room


@settings(max_examples=300, deadline=None)
@given(**_cases)
@example(n=3, seed=1, log_g=12.0, log_w=0.0, log_s=0.0, spacing=None, scale=0.0)
@example(n=3, seed=2, log_g=0.0, log_w=1.0, log_s=1.0, spacing=0.0, scale=0.0)
@example(n=6, seed=3, log_g=6.0, log_w=1.0, log_s=0.5, spacing=1e-15, scale=3.0)
@example(n=2, seed=4, log_g=0.0, log_w=0.0, log_s=0.0, spacing=0.0, scale=0.0)
def test_kernel_equals_numpy_twin(n, seed, log_g, log_w, log_s, spacing, scale):
    """The compiled step and the numpy twin: the same goal (to 1e-13 of its largest entry:
    both form ``L L^T``), its whitening and ``max |log g|`` to ``KAPPA_TOL cond(G)``, the
    tangents of the point and the start and the tangent velocity to
    ``KAPPA_TOL cond(G) cond(W)``; both None or neither."""
    args = _case(n, seed, *_split(log_g, log_w, log_s), spacing, scale)
    got = spd_goal_filter_step(*args)
    want = _spd_goal_filter_step_numpy(*args)
    assert got is not None and want is not None
    g, inv_half, half, gmax, r, r0, rd = got
    kg, kw, ks = _conditions(want[0], want[1], args[3], args[4])
    np.testing.assert_array_equal(g, g.T)
    np.testing.assert_array_equal(inv_half, inv_half.T)  # the kernel's are exactly symmetric
    np.testing.assert_array_equal(half, half.T)
    _close(g, want[0], 1.0, "G")
    _close(inv_half, want[1], kg, "G^-1/2")
    _close(half, want[2], kg, "G^1/2")
    _close(gmax, want[3], kg, "max |log g|")
    _close(r, want[4], kg * kw, "r")
    _close(r0, want[5], kg * ks, "r0")
    _close(rd, want[6], kg * kw, "rd")
    assert all(type(v) is list and len(v) == n * (n + 1) // 2 for v in (r, r0, rd))
    assert type(gmax) is float


@settings(max_examples=300, deadline=None)
@given(**_cases)
@example(n=3, seed=5, log_g=12.0, log_w=0.0, log_s=1.0, spacing=None, scale=0.0)
@example(n=3, seed=6, log_g=0.0, log_w=1.0, log_s=0.0, spacing=0.0, scale=-3.0)
def test_kernel_satisfies_the_reference_formulas(n, seed, log_g, log_w, log_s, spacing, scale):
    """The compiled step against the formulas it evaluates, on its own goal ``G``:
    ``G^1/2 G^1/2 = G`` (to 1e-13 of ``max |G|``), ``G^-1/2 G^1/2 = I`` (to
    ``KAPPA_TOL sqrt(cond G)``), ``G^-1/2 G G^-1/2 = I`` (``KAPPA_TOL cond G``),
    ``SPD.whitening``, ``SPD.from_tangent(r, G)`` = the point and ``SPD.to_tangent``,
    ``expm_symmetric_derivative_inverse`` (Daleckii-Krein) for the velocity, and the velocity
    ``X' = X`` (which commutes with ``X``: ``d/dt log`` is ``X^-1 X' = I``) giving
    ``mandel(I)``; the tangents to ``KAPPA_TOL cond(G) cond(W)``."""
    sp = SPD(n)
    m, mu_half, c, point, start, velocity = _case(
        n, seed, *_split(log_g, log_w, log_s), spacing, scale
    )
    g, inv_half, half, gmax, r, r0, rd = spd_goal_filter_step(m, mu_half, c, point, start, velocity)
    w_inv, w_half, w_lam = sp.whitening(g)
    kg, kw, ks = _conditions(g, w_inv, point, start)
    eye = np.eye(n)
    _close(half @ half, g, 2.0, "G^1/2 G^1/2")  # 1e-13 of max |G|
    _close(inv_half @ half, eye, math.sqrt(kg), "G^-1/2 G^1/2")
    _close(inv_half @ g @ inv_half, eye, kg, "G^-1/2 G G^-1/2")
    _close(inv_half, w_inv, kg, "whitening G^-1/2")
    _close(half, w_half, kg, "whitening G^1/2")
    _close(gmax, np.max(np.abs(np.log(w_lam))), kg, "max |log g|")
    _close(sp.from_tangent(np.array(r), g), point, kg * kw, "from_tangent(r)")
    _close(sp.from_tangent(np.array(r0), g), start, kg * ks, "from_tangent(r0)")
    _close(r, sp.to_tangent(point, g), kg * kw, "to_tangent(point)")
    _close(r0, sp.to_tangent(start, g), kg * ks, "to_tangent(start)")
    want_rd = mandel(
        expm_symmetric_derivative_inverse(unmandel(np.array(r), n), w_inv @ velocity @ w_inv)
    )
    _close(rd, want_rd, kg * kw, "Daleckii-Krein inverse")
    *_, rd_self = spd_goal_filter_step(m, mu_half, c, point, start, point)
    _close(rd_self, mandel(eye), kg * kw, "velocity X' = X")


@pytest.mark.parametrize("n", [1, 2, 3, 6])
def test_identity_goal_is_exact(n):
    """``G = I`` (``m = I``, ``mu = 0``): Jacobi leaves diagonal matrices as they are, so
    ``G``, ``G^-1/2``, ``G^1/2`` are exactly ``I``, ``max |log g| = 0``, the tangents of
    ``X = I`` exactly 0 and of a diagonal ``X`` exactly ``log`` of its diagonal (exactly
    repeated eigenvalues), and the tangent velocity at ``X = I`` (``F1 = 1``) exactly
    ``mandel(X')``."""
    rng = np.random.default_rng(n)
    v = rng.normal(size=(n, n))
    velocity = v + v.T
    diag = np.diag([0.5] * (n - 1) + [2.0])  # 0.5 (repeated), then 2.0
    for point, start in ((np.eye(n), diag), (diag, np.eye(n))):
        g, inv_half, half, gmax, r, r0, rd = spd_goal_filter_step(
            np.eye(n), [0.0] * n, 0.7, point, start, velocity
        )
        for a in (g, inv_half, half):
            np.testing.assert_array_equal(a, np.eye(n))
        assert gmax == 0.0
        for tangent, x in ((r, point), (r0, start)):
            np.testing.assert_array_equal(tangent, mandel(np.diag(np.log(np.diag(x)))))
    _, _, _, _, r, _, rd = spd_goal_filter_step(
        np.eye(n), [0.0] * n, 0.7, np.eye(n), diag, velocity
    )
    assert r == [0.0] * (n * (n + 1) // 2)
    np.testing.assert_array_equal(rd, mandel(velocity))


@pytest.mark.parametrize("n", [2, 3, 6])
@pytest.mark.parametrize("which", ["point", "start"])
@pytest.mark.parametrize("low", [0.0, -1e-3, 1e-18, 1e-16])
def test_numerically_singular_whitened_matrix_is_none(n, which, low):
    """A point or start whose whitened eigenvalues are ``low`` and 1 to 100: None from both
    the kernel and the twin when ``low`` is 0, negative or 1e-18, 1e-16 of the largest (below
    the 1e-15 of :func:`~dmpkit.spaces.spd_goal_filter_step` by more than the rounding of the
    whitening of a goal of condition 10, about 1e-15 of the largest eigenvalue); a step from
    both at 1e-13 of it."""
    m, mu_half, c, point, start, velocity = _case(n, 7, 1.0, 0.5, 0.5, None, 0.0)
    g = _spd_goal_filter_step_numpy(m, mu_half, c, point, start, velocity)[0]
    lam, vec = np.linalg.eigh(g)
    half = (vec * np.sqrt(lam)) @ vec.T
    rng = np.random.default_rng(n)
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    for tiny, none in ((low, True), (1e-11, False)):
        x = half @ ((q * np.r_[tiny, np.linspace(100.0, 1.0, n - 1)]) @ q.T) @ half
        x = 0.5 * (x + x.T)
        args = (
            (m, mu_half, c, x, start, velocity)
            if which == "point"
            else (m, mu_half, c, point, x, velocity)
        )
        got, want = spd_goal_filter_step(*args), _spd_goal_filter_step_numpy(*args)
        assert (got is None) == none and (want is None) == none, (tiny, got is None)


@pytest.mark.parametrize("which", ["point", "start"])
def test_singular_threshold_is_the_twins(which):
    """At ``G = I`` and a diagonal point or start (exact whitening and eigenvalues in both),
    None exactly when the smallest eigenvalue is at most 1e-15 of the largest, as the twin."""
    n = 3
    eye = np.eye(n)
    for ratio, none in ((1e-15, True), (0.99e-15, True), (1.01e-15, False), (1e-12, False)):
        x = np.diag([ratio * 100.0, 3.0, 100.0])
        args = (
            (eye, [0.0] * n, 0.5, x, eye, eye)
            if which == "point"
            else (eye, [0.0] * n, 0.5, eye, x, eye)
        )
        got, want = spd_goal_filter_step(*args), _spd_goal_filter_step_numpy(*args)
        assert (got is None) == none and (want is None) == none, ratio


def test_kernel_reads_strided_arrays_and_refuses_others():
    """Any float64 array of the right shape (a transposed or sliced view too) gives the step of
    its contiguous copy; what the callers never pass (another shape or dtype, n > 6, a wrong
    ``out``) raises TypeError."""
    k = spaces._spd_kernel
    m, mu_half, c, point, start, velocity = _case(3, 8, 2.0, 0.5, 0.5, None, 0.0)
    big = np.zeros((3, 6, 6))
    big[1, ::2, ::2] = start.T
    out_a, out_b = np.empty((3, 3, 3)), np.empty((3, 3, 3))
    a = k.goal_filter_step(
        np.asfortranarray(m), mu_half, c, point.T, big[1, ::2, ::2], velocity, out_a
    )
    b = k.goal_filter_step(m, tuple(mu_half), c, point, start.T.copy(), velocity, out_b)
    assert a == b
    np.testing.assert_array_equal(out_a, out_b)
    bad = [
        (m.astype(np.float32), mu_half, c, point, start, velocity, out_a),
        (m, mu_half[:2], c, point, start, velocity, out_a),
        (m, mu_half, c, point[:2, :2], start, velocity, out_a),
        (m, mu_half, c, point.tolist(), start, velocity, out_a),
        (m, mu_half, c, point, start, velocity, np.empty((3, 3, 2))),
        (m, mu_half, c, point, start, velocity, np.empty((3, 3, 3))[:, ::-1]),
        (np.eye(7), [0.0] * 7, c, np.eye(7), np.eye(7), np.eye(7), np.empty((3, 7, 7))),
        (m, mu_half, c, point, start, velocity),
    ]
    for args in bad:
        with pytest.raises(TypeError):
            k.goal_filter_step(*args)


@settings(max_examples=200, deadline=None)
@given(
    n=st.integers(1, 6),
    seed=st.integers(0, 2**32 - 1),
    log_cond=st.floats(0.0, 12.0),
    spacing=st.sampled_from(SPACINGS),
)
def test_jacobi_eigh_equals_lapack(n, seed, log_cond, spacing):
    """The kernel's eigensolver: ascending eigenvalues within ``KAPPA_TOL`` of ``max |l|`` of
    LAPACK's (both are backward stable: ``eps ||A||``), an orthonormal eigenvector matrix
    (``V^T V = I`` to 5e-14; 13 eps = 2.9e-15 seen in 5000 cases) and ``V diag(l) V^T = A`` to
    1e-13 of ``max |A|`` (seen: 6 and 7 eps)."""
    a = _spd(np.random.default_rng(seed), n, 10.0**log_cond, spacing if n > 1 else None)
    a[0, -1] = a[-1, 0] = a[0, -1] - 0.3 * np.abs(a).max() * (n > 1)  # not always definite
    vals, rows = spaces._spd_kernel.eigh(a)
    lam, vec = np.array(vals), np.array(rows)
    assert all(x <= y for x, y in zip(vals, vals[1:], strict=False))
    _close(lam, np.linalg.eigvalsh(a), 1.0, "eigenvalues")
    np.testing.assert_allclose(vec.T @ vec, np.eye(n), rtol=0, atol=5e-14)
    _close((vec * lam) @ vec.T, a, 2.0, "V diag(l) V^T")


# -- the numpy twin: the SPD tests of the other files again, without the kernel ----------


def _spd_filter_tests():
    import test_goal_filter_floats as gf
    import test_manifold as tm
    import test_manifold_speedpath as msp

    return [
        gf.test_spd_goal_filter_trajectory_equals_vectorized_filter,
        gf.test_spd_goal_filter_step_equals_vectorized_formula,
        msp.test_spd_goal_filter_lean_equals_general,
        tm.test_spd_reproduction_and_far_goals,
    ]


@pytest.mark.parametrize("test", _spd_filter_tests(), ids=lambda f: f.__name__)
def test_spd_filter_tests_pass_with_the_numpy_twin(test, monkeypatch, tmp_path):
    """The SPD goal filter's tests of the other files, which take the kernel when it is
    built, also pass on the numpy twin that runs without it."""
    monkeypatch.setattr(spaces, "_spd_kernel", None)
    calls = []
    twin = spaces._spd_goal_filter_step_numpy

    def counted(*args):
        calls.append(1)
        return twin(*args)

    monkeypatch.setattr(spaces, "_spd_goal_filter_step_numpy", counted)
    test(*([tmp_path] if "tmp_path" in inspect.signature(test).parameters else []))
    assert calls  # the twin ran


def test_runner_goal_filter_calls_the_kernel(monkeypatch):
    """While the goal filter moves an SPD runner's goal, every step is one kernel call."""
    import dmpkit as dk

    t = np.linspace(0.0, 1.0, 200)
    a, b = np.diag([1.0, 2.0, 0.5]), np.array([[3.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 2.0]])
    sp = SPD(3)
    dmp = dk.DMP(10, space=sp).fit((t, np.array([sp.exp(a, s * sp.log(a, b)) for s in t])))
    calls = []
    kernel = spaces._spd_kernel

    class Counting:
        @staticmethod
        def goal_filter_step(*args):
            calls.append(1)
            return kernel.goal_filter_step(*args)

    monkeypatch.setattr(spaces, "_spd_kernel", Counting)
    run = dmp.runner()
    run.step(0.01)
    run.goal = sp.exp(dmp.goal, 0.3 * sp.log(dmp.goal, np.eye(3)))
    for _ in range(20):
        run.step(0.01)
    assert len(calls) == 20

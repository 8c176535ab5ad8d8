r"""The WDLS solve of one control tick in plain Python floats: the kernel of
:meth:`dmpkit.robot.ik.WDLS.velocity` when the C kernel (:mod:`dmpkit.robot._wdls_kernel`,
``_wdls_kernel.c``) is not built. On the undamped path that kernel does these operations one
for one, in the same order.

On a 6 x 7 problem a numpy or LAPACK call costs as much as 20-100 float operations in the
interpreter (more inside a control loop, where every library call runs with cold caches), so
the undamped solve is one generated function of straight-line float code per problem size
``(m, n)`` and joint-limit constants (:func:`solve_kernel`; the constants are literals of its
code): no loop, no indexing, no call but ``sqrt``. Given the joints ``q``, the previous joint
velocity, the ``m`` rows of the task Jacobian ``J``, the right-hand side ``b`` and a shift
:math:`s > 0`, it computes the inverse Chan & Lawrence weights
:math:`W^{-1} = \mathrm{diag}(w_i)` (see :mod:`dmpkit.robot.ik`; in the centred form
:math:`u = q_i - \bar q_i`, :math:`d = \max(h_i^2 - u^2, 10^{-6} h_i^2)`,
:math:`w_i = d^2 / (d^2 + 2 h_i^2 |u|)` while the joint moves towards its nearer limit, else
1), then

.. math::

    V = J W^{-1},\qquad A = V J^T = J W^{-1} J^T \quad (m \times m,\ \text{lower half}),

then tests :math:`\lambda_{min}(A) > s` **exactly** with the Cholesky factorization of
:math:`A - s I` (a symmetric matrix is positive definite if and only if its Cholesky
factorization exists, i.e. every pivot is positive; the smallest eigenvalue is
:math:`\sigma_{min}^2` of the weighted Jacobian :math:`J W^{-1/2}`). When the test passes, the
damping of the module notes of :mod:`dmpkit.robot.ik` is exactly 0, and it factors
:math:`A = L L^T`, solves :math:`L L^T y = b` (forward and back substitution) and returns
:math:`\dot q = V^T y = W^{-1} J^T A^{-1} b` with ``A``'s rows. When it fails (or ``A`` is not
positive definite) it returns ``None`` for :math:`\dot q` and the caller computes
:math:`\sigma_{min}` and the damping exactly.

Rounding: the test is made on the computed ``A`` with a shift :math:`s = \varepsilon^2 +
\rho\,\mathrm{tr}(A)`, :math:`\rho = 2 (m n + m + 1) u` (``u`` the unit roundoff). Forming
``A`` errs by :math:`\|\Delta A\|_2 \le \gamma_n \sum_i w_i (\sum_k |J_{ki}|)^2 \le m
\gamma_n \mathrm{tr}(A)`, and Cholesky is backward stable (Higham 2002, "Accuracy and
Stability of Numerical Algorithms", thm. 10.3: the computed factor of :math:`A - sI` is exact
for a matrix within :math:`\gamma_{m+1} \mathrm{tr}(A)` of it in the 2-norm), with
:math:`\gamma_k \approx k u`. A passed test therefore certifies :math:`\sigma_{min}^2 =
\lambda_{min}(J W^{-1} J^T) \ge \varepsilon^2`; the margin only sends ticks within
:math:`\rho\,\mathrm{tr}(A)` (about :math:`10^{-14}\,\mathrm{tr}(A)`) above the threshold
to the exact path.

The velocity limits and the position limits of a tick are a second generated function
(:func:`limit_kernel`), with the limits as literals.
"""

from __future__ import annotations

import math
from functools import lru_cache

__all__ = ["solve_kernel", "limit_kernel"]


def _cholesky(put, m: int, name: str, shift: str, keep, fail: str) -> None:
    """Emit the Cholesky factorization of ``A - shift`` (lower half ``a{i}_{j}``) into the
    factor ``{name}{i}_{j}``, returning ``fail`` at the first pivot that is not positive.
    ``keep``: prefix of the stored reciprocal pivots (``{keep}{j} = 1 / L_jj``); None keeps
    none (a scratch ``r``, not needed for the last row)."""
    for j in range(m):
        piv = f"a{j}_{j}{shift}" + "".join(f" - {name}{j}_{k} * {name}{j}_{k}" for k in range(j))
        put(f"    s = {piv}")
        put("    if not s > 0.0:")
        put(fail)
        if keep is None and j == m - 1:
            continue
        recip = "r" if keep is None else f"{keep}{j}"
        put(f"    {recip} = 1.0 / sqrt(s)")
        for i in range(j + 1, m):
            e = f"a{i}_{j}" + "".join(f" - {name}{i}_{k} * {name}{j}_{k}" for k in range(j))
            put(f"    {name}{i}_{j} = ({e}) * {recip}")


def _solve_source(m: int, n: int, joints) -> str:
    """Source of ``kernel(ql, vl, jr, b, shift, rel) -> (qd | None, A rows, W^-1)``."""
    out = [f"def kernel(ql, vl, jr, b, shift, rel):  # m={m}, n={n}"]
    put = out.append
    rows = ", ".join("(" + ", ".join(f"j{k}_{i}" for i in range(n)) + ",)" for k in range(m))
    put(f"    {rows}, = jr")
    put("    " + "".join(f"b{k}, " for k in range(m)) + "= b")
    if joints is None:
        for i in range(n):
            put(f"    w{i} = 1.0")
    else:
        put("    " + "".join(f"q{i}, " for i in range(n)) + "= ql")
        put("    " + "".join(f"p{i}, " for i in range(n)) + "= vl")
        for i, consts in enumerate(joints):
            mid, h2, two_h2, floor = map(float, consts)  # literals: repr of Python floats
            # 1/w = d^2 / (d^2 + 2 h^2 |u|) while u = q - mid and qd_prev share a sign, else 1
            put(f"    u = q{i} - {mid!r}")
            put(f"    if (u > 0.0 and p{i} > 0.0) or (u < 0.0 and p{i} < 0.0):")
            put(f"        d = {h2!r} - u * u")
            put(f"        if d < {floor!r}:")
            put(f"            d = {floor!r}")
            put("        d = d * d")
            put(f"        w{i} = d / (d + {two_h2!r} * (u if u > 0.0 else -u))")
            put("    else:")
            put(f"        w{i} = 1.0")
    winv = "(" + "".join(f"w{i}, " for i in range(n)) + ")"
    for k in range(m):  # V = J W^-1
        put(
            "    "
            + ", ".join(f"v{k}_{i}" for i in range(n))
            + " = "
            + ", ".join(f"j{k}_{i} * w{i}" for i in range(n))
        )
    for k in range(m):  # A = V J^T, lower half
        for c in range(k + 1):
            put(f"    a{k}_{c} = " + " + ".join(f"v{k}_{i} * j{c}_{i}" for i in range(n)))
    a_rows = (
        "("
        + ", ".join(
            "(" + ", ".join(f"a{max(k, c)}_{min(k, c)}" for c in range(m)) + ",)" for k in range(m)
        )
        + ",)"
    )
    fail = f"        return None, {a_rows}, {winv}"
    # the exact test lambda_min(A) > shift + rel tr(A): the Cholesky pivots of A - shift I
    put("    shift = shift + rel * (" + " + ".join(f"a{k}_{k}" for k in range(m)) + ")")
    _cholesky(put, m, "c", " - shift", None, fail)  # only its pivots' signs are needed
    # A = L L^T (d_j = 1 / L_jj), L z = b, L^T y = z
    _cholesky(put, m, "l", "", "d", fail)
    for i in range(m):
        e = f"b{i}" + "".join(f" - l{i}_{k} * z{k}" for k in range(i))
        put(f"    z{i} = ({e}) * d{i}")
    for i in reversed(range(m)):
        e = f"z{i}" + "".join(f" - l{k}_{i} * y{k}" for k in range(i + 1, m))
        put(f"    y{i} = ({e}) * d{i}")
    qd = ", ".join(" + ".join(f"v{k}_{i} * y{k}" for k in range(m)) for i in range(n))
    put(f"    return [{qd}], {a_rows}, {winv}")
    return "\n".join(out) + "\n"


def _limit_source(n: int, ivl, lo, hi) -> str:
    """Source of ``limit(ql, qdl, dt) -> (qdl, q_next | None, ratio, clamped)``."""
    ivl, lo, hi = ([float(v) for v in seq] for seq in (ivl, lo, hi))
    out = [f"def limit(ql, qdl, dt):  # n={n}"]
    put = out.append
    qs = "".join(f"q{i}, " for i in range(n))
    ds = "".join(f"d{i}, " for i in range(n))
    put(f"    {ds}= qdl")
    # joint speed limits: the whole vector scaled by min_i qdmax_i / |qd_i| (keeps the direction)
    put("    ratio = max(" + ", ".join(f"abs(d{i} * {c!r})" for i, c in enumerate(ivl)) + ")")
    put("    if ratio > 1.0:")
    put(
        "        "
        + ", ".join(f"d{i}" for i in range(n))
        + " = "
        + ", ".join(f"d{i} / ratio" for i in range(n))
    )
    put("    if dt is None:")
    put(f"        return [{ds}], None, ratio, False")
    put(f"    {qs}= ql")
    # stop each joint at its position limit within this tick
    put(
        "    "
        + ", ".join(f"n{i}" for i in range(n))
        + " = "
        + ", ".join(f"q{i} + d{i} * dt" for i in range(n))
    )
    test = " or ".join(
        f"n{i} < {a!r} or n{i} > {b!r}" for i, (a, b) in enumerate(zip(lo, hi, strict=True))
    )
    put(f"    if {test}:")
    for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
        put(f"        if n{i} < {a!r}:")
        put(f"            n{i} = {a!r}")
        put(f"        elif n{i} > {b!r}:")
        put(f"            n{i} = {b!r}")
    # a joint measured past its limit is pulled back at most at its speed limit per tick:
    # the recovery (limit - q) / dt is clamped per joint to [-qdmax_i, qdmax_i]
    for i, c in enumerate(ivl):
        vmax = 1.0 / c if c > 0.0 else math.inf
        put(f"        r{i} = (n{i} - q{i}) / dt")
        if math.isfinite(vmax):
            put(f"        if r{i} > {vmax!r}:")
            put(f"            r{i} = {vmax!r}")
            put(f"            n{i} = q{i} + r{i} * dt")
            put(f"        elif r{i} < {-vmax!r}:")
            put(f"            r{i} = {-vmax!r}")
            put(f"            n{i} = q{i} + r{i} * dt")
    put(
        "        return ["
        + ", ".join(f"r{i}" for i in range(n))
        + "], ["
        + ", ".join(f"n{i}" for i in range(n))
        + "], ratio, True"
    )
    put(f"    return [{ds}], [" + ", ".join(f"n{i}" for i in range(n)) + "], ratio, False")
    return "\n".join(out) + "\n"


def _compile(source: str, name: str, title: str):
    namespace = {"sqrt": math.sqrt}
    exec(compile(source, f"<dmpkit.robot WDLS {title}>", "exec"), namespace)
    return namespace[name]


@lru_cache(maxsize=64)
def solve_kernel(m: int, n: int, joints=None):
    """The generated ``kernel(ql, vl, jr, b, shift, rel)`` for ``m`` task rows, ``n`` joints.

    ``joints``: ``None`` (no joint-limit weighting, :math:`W = I`) or ``n`` tuples
    ``(mid, h^2, 2 h^2, floor)`` of floats. ``ql``, ``vl``: ``n`` floats (the joints and the
    previous joint velocity); ``jr``: ``m`` sequences of ``n`` floats (the rows of ``J``);
    ``b``: ``m`` floats; ``shift``, ``rel``: the eigenvalue threshold is
    ``shift + rel * tr(A)``. Returns ``(qd, A, w)``: ``qd`` the list
    :math:`W^{-1} J^T A^{-1} b` when :math:`\\lambda_{min}(A)` exceeds the threshold, else
    ``None``; ``A`` the rows of :math:`J W^{-1} J^T` as tuples; ``w`` the ``n`` inverse
    weights.
    """
    return _compile(_solve_source(m, n, joints), "kernel", f"solve {m}x{n}")


@lru_cache(maxsize=64)
def limit_kernel(n: int, inverse_speed_limits, lower, upper):
    """The generated ``limit(ql, qdl, dt)``: the joint velocity ``qdl`` scaled by
    :math:`\\min(1, 1/r)`, :math:`r = \\max_i |\\dot q_i| / \\dot q_{i,max}`, then (with a
    tick ``dt``) ``q + qd dt`` clipped into ``[lower, upper]`` and, when a joint was clipped,
    every :math:`\\dot q_i = (q_{i,next} - q_i)/dt`, clamped per joint to
    :math:`[-\\dot q_{i,max}, \\dot q_{i,max}]` (a joint measured past its limit is pulled back
    at most at its speed limit, over as many ticks as that takes). Returns ``(qd, q_next, r, clamped)``
    (``q_next`` ``None`` without ``dt``); all arguments are tuples of floats."""
    return _compile(_limit_source(n, inverse_speed_limits, lower, upper), "limit", f"limits n={n}")

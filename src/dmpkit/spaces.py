"""Where a DMP lives: Euclidean space, unit quaternions, rotation matrices, SPD matrices, poses.

Conventions (stated once, used everywhere):

* Quaternions are ``(w, x, y, z)``, scalar first, shape ``(..., 4)``. ``q`` and ``-q`` are the
  same rotation. :func:`quat_to_rotation` / :func:`rotation_to_quat` convert to and from
  :class:`scipy.spatial.transform.Rotation` (which stores ``(x, y, z, w)``).
* Rotation vectors ``r`` (axis times angle, radians) are the tangent coordinates of rotations:
  ``Exp(r)`` is the rotation by ``|r|`` about ``r / |r|``; for quaternions ``Exp(r) =
  (cos(|r|/2), sin(|r|/2) r/|r|)`` and ``Log(q) = 2 log(q)`` of Ude et al. 2014.
* Angular velocities are expressed in the world (spatial) frame: ``dq/dt = 1/2 (0, omega) q``.
* SPD matrices use the affine-invariant metric (Pennec 2006; Abu-Dakka & Kyrki 2020):
  ``Log_X(Y) = X^1/2 logm(X^-1/2 Y X^-1/2) X^1/2``, ``Exp_X(U) = X^1/2 expm(X^-1/2 U X^-1/2)
  X^1/2``, parallel transport ``E U E^T`` with ``E = (Y X^-1)^1/2``. Symmetric matrices are
  vectorized in Mandel notation (diagonal, then off-diagonals times sqrt 2).

Validation (:meth:`validate`, applied wherever points enter: demonstrations, start, goal, a
runner's new goal and measured point): a quaternion must have unit norm within
:data:`UNIT_TOLERANCE` (1e-6), a rotation matrix must be orthonormal within
:data:`ROTATION_TOLERANCE` (every entry of ``R^T R - I`` at most 1e-6) with ``det R = +1``, an
SPD matrix symmetric within 1e-9 of its largest entry and positive definite. Anything else raises
:class:`~dmpkit.errors.InvalidInputError` naming the argument, unless ``normalize=True`` asks for
the projection: quaternions are divided by their norm, rotation matrices replaced by the nearest
rotation (the orthogonal polar factor ``U V^T`` of the SVD ``M = U S V^T``, nearest in the
Frobenius norm; Higham 1986, "Computing the polar decomposition", SIAM J. Sci. Stat. Comput.
7(4)), SPD matrices by their symmetric part. Projection refuses what has no meaningful nearest
point: the zero quaternion, rank-deficient matrices (zero, rank 1 or 2) and reflections
(``det < 0``, a left-handed frame, not a rotation).

Each space maps points to *tangent coordinates at a goal* (:meth:`to_tangent`) and back
(:meth:`from_tangent`). A DMP on those coordinates is an ordinary Euclidean DMP with goal 0
(the goal-tangent formulation, Koutras & Doulgeri 2019; Abu-Dakka & Kyrki 2020), so the exact
integrator and batch rollouts apply, and :meth:`from_tangent` returns a valid point for any
tangent vector (a unit quaternion, an orthonormal matrix, an SPD matrix).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ._checks import as_array, count
from .errors import InvalidInputError

try:  # the SPD goal filter step in C (optional: the numpy twin below runs without it)
    from . import _spd_kernel
except ImportError:  # pragma: no cover - built without a C compiler
    _spd_kernel = None

__all__ = [
    "Euclidean",
    "UnitQuaternion",
    "SO3",
    "SPD",
    "Pose",
    "quat_multiply",
    "quat_conjugate",
    "quat_exp",
    "quat_log",
    "quat_log_of_product",
    "quat_to_rotation",
    "quat_matrix",
    "rotation_to_quat",
    "make_sign_continuous",
    "left_jacobian",
    "left_jacobian_rate",
    "angular_rates",
    "unwrap_rotvec",
    "mandel",
    "unmandel",
    "expm_symmetric_derivatives",
    "expm_symmetric_derivative_inverse",
    "as_quaternion",
    "nearest_rotation",
    "UNIT_TOLERANCE",
    "ROTATION_TOLERANCE",
    "ManifoldTrajectory",
]


# -- quaternion and rotation-vector algebra (vectorized, (w, x, y, z)) ---------------------
def quat_multiply(a, b):
    """Hamilton product ``a b`` of quaternions (..., 4)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q):
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_exp(rotvec):
    """Unit quaternion of rotation vectors (..., 3): ``(cos(|r|/2), sin(|r|/2) r/|r|)``."""
    r = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half)/angle with its limit 1/2 at 0
    k = np.where(
        angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0), 0.5 - angle**2 / 48
    )
    return np.concatenate([np.cos(half), k * r], axis=-1)


def quat_log(q):
    """Rotation vector of unit quaternions (..., 4), angle in [0, pi] (shortest rotation)."""
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    k = np.where(
        s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0 / np.maximum(q[..., :1], 1e-300)
    )
    return k * v


def quat_matrix(q):
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _quat_matrix_floats(q):
    """:func:`quat_matrix` of one quaternion given as 4 floats, from a flat list (the same
    entries; a numpy array from nested lists costs about twice as much)."""
    w, x, y, z = q
    return np.array(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ]
    ).reshape(3, 3)


def _matrix_quaternion(m, tol=1e-9):
    """Unit quaternion of a rotation matrix given as nested lists (Shepperd's method), or
    None when the matrix is not orthonormal within ``tol`` (its rows' norms and dot
    products) or is a reflection: the caller then validates it. NaN entries pass through
    to a NaN quaternion, which the caller's finite check rejects."""
    (a, b, c), (d, e, f), (g, h, k) = m
    if (
        abs(a * a + b * b + c * c - 1.0) > tol
        or abs(d * d + e * e + f * f - 1.0) > tol
        or abs(g * g + h * h + k * k - 1.0) > tol
        or abs(a * d + b * e + c * f) > tol
        or abs(a * g + b * h + c * k) > tol
        or abs(d * g + e * h + f * k) > tol
        or a * (e * k - f * h) - b * (d * k - f * g) + c * (d * h - e * g) < 0
    ):
        return None
    tr = a + e + k
    if tr > 0:
        w = 0.5 * math.sqrt(1.0 + tr)
        s = 4 * w
        qw, qx, qy, qz = w, (h - f) / s, (c - g) / s, (d - b) / s
    elif a >= e and a >= k:
        x = 0.5 * math.sqrt(max(1.0 + a - e - k, 0.0))
        s = 4 * x
        qw, qx, qy, qz = (h - f) / s, x, (b + d) / s, (c + g) / s
    elif e >= k:
        y = 0.5 * math.sqrt(max(1.0 - a + e - k, 0.0))
        s = 4 * y
        qw, qx, qy, qz = (c - g) / s, (b + d) / s, y, (f + h) / s
    else:
        z = 0.5 * math.sqrt(max(1.0 - a - e + k, 0.0))
        s = 4 * z
        qw, qx, qy, qz = (d - b) / s, (c + g) / s, (f + h) / s, z
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    return (qw / n, qx / n, qy / n, qz / n)


def _rotation_class():
    from scipy.spatial.transform import Rotation  # imported on first use

    return Rotation


def quat_to_rotation(q):
    """scipy Rotation from ``(w, x, y, z)`` quaternions."""
    Rotation = _rotation_class()
    q = np.asarray(q, dtype=float)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def rotation_to_quat(rotation) -> np.ndarray:
    """``(w, x, y, z)`` quaternions (w >= 0) of a scipy Rotation."""
    xyzw = rotation.as_quat()
    q = xyzw[..., [3, 0, 1, 2]]
    return np.where(q[..., :1] < 0, -q, q)


def make_sign_continuous(q):
    """Flip signs so that consecutive quaternions (..., T, 4) have a positive dot product."""
    q = np.array(q, dtype=float)
    dots = np.sum(q[..., 1:, :] * q[..., :-1, :], axis=-1)  # (..., T - 1)
    flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=-1)
    signs = np.concatenate([np.ones(dots.shape[:-1] + (1,)), flips], axis=-1)
    return q * signs[..., None]


def _hat(v):
    """Skew matrices [v]x of vectors (..., 3): (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    x, y, z = np.moveaxis(v, -1, 0)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -z, y
    out[..., 1, 0], out[..., 1, 2] = z, -x
    out[..., 2, 0], out[..., 2, 1] = -y, x
    return out


def _jacobian_coefficients(angle):
    """a = (1 - cos t)/t^2, b = (t - sin t)/t^3 and their derivatives, with series near 0."""
    t = np.asarray(angle, dtype=float)
    small = t < 1e-3
    any_small = bool(np.any(small))
    ts = np.where(small, 1.0, t) if any_small else t
    c, sn = np.cos(ts), np.sin(ts)
    t2 = ts * ts
    t3 = t2 * ts
    omc, tms = 1 - c, ts - sn
    a = omc / t2
    b = tms / t3
    da = (ts * sn - 2 * omc) / t3
    db = (ts * omc - 3 * tms) / (t2 * t2)
    if any_small:
        a = np.where(small, 0.5 - t**2 / 24, a)
        b = np.where(small, 1 / 6 - t**2 / 120, b)
        da = np.where(small, -t / 12, da)
        db = np.where(small, -t / 60, db)
    return a, b, da, db


def left_jacobian(r):
    """Left Jacobian of SO(3) at rotation vectors (..., 3): ``omega = J_l(r) dr/dt``."""
    r = np.asarray(r, dtype=float)
    a, b, _, _ = _jacobian_coefficients(np.linalg.norm(r, axis=-1))
    h = _hat(r)
    return np.eye(3) + a[..., None, None] * h + b[..., None, None] * (h @ h)


def left_jacobian_rate(r, rd):
    """Time derivative of ``J_l(r(t))`` given ``dr/dt``: (..., 3, 3)."""
    r = np.asarray(r, dtype=float)
    angle = np.linalg.norm(r, axis=-1)
    a, b, da, db = _jacobian_coefficients(angle)
    rate = np.sum(r * rd, axis=-1) / np.where(angle > 0, angle, 1.0)  # d|r|/dt
    h, hd = _hat(r), _hat(rd)
    e = lambda s: s[..., None, None]  # noqa: E731
    return e(da * rate) * h + e(a) * hd + e(db * rate) * (h @ h) + e(b) * (hd @ h + h @ hd)


def _cross(ax, ay, az, bx, by, bz):
    """Components of the cross product of two vectors given by their components."""
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


def angular_rates(r, rd, rdd):
    """Angular velocity and acceleration (world frame) of rotations ``Exp(r(t)) g``.

    ``omega = J_l(r) r'`` and ``omega' = J_l(r) r'' + (d/dt J_l(r)) r'`` with the left Jacobian
    ``J_l(r) = I + a [r]x + b [r]x^2``, ``a = (1 - cos t) / t^2``, ``b = (t - sin t) / t^3``,
    ``t = |r|`` (the left Jacobian of SO(3); Sola, Deray, Atchuthan 2018, "A micro Lie theory
    for state estimation in robotics", section on SO(3)), written with cross products:
    ``omega = r' + a r x r' + b r x (r x r')`` and
    ``omega' = r'' + a r x r'' + b r x (r x r'') + t' (a' r x r' + b' r x (r x r'))
    + b r' x (r x r')``, ``t' = r . r' / t`` (the same as :func:`left_jacobian` and
    :func:`left_jacobian_rate`, without building the matrices).

    Parameters
    ----------
    r, rd, rdd : ndarray, shape (..., 3)
        Rotation vectors and their first two time derivatives.

    Returns
    -------
    omega, omega_dot : ndarray, shape (..., 3)
    """
    rx, ry, rz = np.moveaxis(np.asarray(r, dtype=float), -1, 0)
    vx, vy, vz = np.moveaxis(np.asarray(rd, dtype=float), -1, 0)
    ux, uy, uz = np.moveaxis(np.asarray(rdd, dtype=float), -1, 0)
    angle = np.sqrt(rx * rx + ry * ry + rz * rz)
    a, b, da, db = _jacobian_coefficients(angle)
    cx, cy, cz = _cross(rx, ry, rz, vx, vy, vz)  # r x r'
    ccx, ccy, ccz = _cross(rx, ry, rz, cx, cy, cz)  # r x (r x r')
    dx, dy, dz = _cross(rx, ry, rz, ux, uy, uz)  # r x r''
    ddx, ddy, ddz = _cross(rx, ry, rz, dx, dy, dz)  # r x (r x r'')
    ex, ey, ez = _cross(vx, vy, vz, cx, cy, cz)  # r' x (r x r')
    rate = (rx * vx + ry * vy + rz * vz) / np.where(angle > 0, angle, 1.0)  # d|r|/dt
    ra, rb = da * rate, db * rate
    omega = np.stack([vx + a * cx + b * ccx, vy + a * cy + b * ccy, vz + a * cz + b * ccz], axis=-1)
    omega_dot = np.stack(
        [
            ux + a * dx + b * ddx + ra * cx + rb * ccx + b * ex,
            uy + a * dy + b * ddy + ra * cy + rb * ccy + b * ey,
            uz + a * dz + b * ddz + ra * cz + rb * ccz + b * ez,
        ],
        axis=-1,
    )
    return omega, omega_dot


def unwrap_rotvec(r):
    """Make rotation vectors (T, 3) continuous across angle pi.

    ``r`` and ``r - 2 pi r/|r|`` are the same rotation; at every jump (consecutive samples more
    than pi apart) the later samples take the representation closest to their predecessor.
    """
    r = np.array(r, dtype=float)
    for _ in range(8):  # each pass resolves the first jump; a recording has few of them
        jumps = np.nonzero(np.linalg.norm(np.diff(r, axis=0), axis=1) > math.pi)[0]
        if jumps.size == 0:
            break
        k = jumps[0] + 1
        tail = r[k:]
        ang = np.linalg.norm(tail, axis=1, keepdims=True)
        unit = tail / np.where(ang > 0, ang, 1.0)
        best = None
        for n in (-2, -1, 1, 2):
            cand = tail + 2 * math.pi * n * unit
            if best is None or np.linalg.norm(cand[0] - r[k - 1]) < np.linalg.norm(
                best[0] - r[k - 1]
            ):
                best = cand
        r[k:] = best
    return r


def mandel(s):
    """Mandel vector of symmetric matrices (..., n, n): diagonal, then off-diagonals * sqrt 2."""
    s = np.asarray(s, dtype=float)
    n = s.shape[-1]
    iu = np.triu_indices(n, 1)
    return np.concatenate(
        [np.diagonal(s, axis1=-2, axis2=-1), math.sqrt(2) * s[..., iu[0], iu[1]]], -1
    )


def unmandel(v, n):
    """Symmetric matrices (..., n, n) from Mandel vectors (..., n (n + 1) / 2)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (n, n))
    idx = np.arange(n)
    out[..., idx, idx] = v[..., :n]
    iu = np.triu_indices(n, 1)
    off = v[..., n:] / math.sqrt(2)
    out[..., iu[0], iu[1]] = off
    out[..., iu[1], iu[0]] = off
    return out


def _sym_fn(s, fn):
    """Apply a scalar function to symmetric matrices through their eigen-decomposition."""
    lam, vec = np.linalg.eigh(s)
    return (vec * fn(lam)[..., None, :]) @ np.swapaxes(vec, -1, -2)


def _exp_first_divided(hi, lo):
    """``(e^hi - e^lo) / (hi - lo) = e^hi (1 - e^-(hi - lo)) / (hi - lo)`` for ``hi >= lo``,
    through ``expm1`` (``e^hi`` when equal); overflows only where ``e^hi`` does."""
    d = hi - lo
    zero = d == 0
    return np.exp(hi) * np.where(zero, 1.0, -np.expm1(-d) / np.where(zero, 1.0, d))


@lru_cache(maxsize=16)
def _triples(n: int):
    """Sorted index triples ``i <= k <= j`` of ``range(n)`` and, for every ``(i, k, j)``, the
    position of its sorted triple (divided differences are symmetric in their arguments)."""
    import itertools

    combos = list(itertools.combinations_with_replacement(range(n), 3))
    where = {c: m for m, c in enumerate(combos)}
    full = np.array(
        [where[tuple(sorted(c))] for c in itertools.product(range(n), repeat=3)]
    ).reshape(n, n, n)
    return np.array(combos).T, full  # (3, M), (n, n, n)


def _exp_second_divided(lo, mid, hi):
    """Second divided difference ``exp[lo, mid, hi]`` for ``lo <= mid <= hi`` (same shapes).

    Within a spread of 0.1 the series ``e^m sum_j h_j(x - m) / (j + 2)!`` (``h_j`` the complete
    homogeneous symmetric polynomials of the deviations from the mean ``m``, by Newton's
    identities; 10 terms reach rounding), the recursion elsewhere.
    """
    spread = hi - lo
    out = np.empty_like(spread)
    far = spread > 0.1
    out[far] = (
        _exp_first_divided(hi[far], mid[far]) - _exp_first_divided(mid[far], lo[far])
    ) / spread[far]
    near = ~far
    mean = (lo[near] + mid[near] + hi[near]) / 3.0
    devs = [lo[near] - mean, mid[near] - mean, hi[near] - mean]
    runs = [d.copy() for d in devs]
    power = [None, np.zeros_like(mean)]  # p_1 = 0: the deviations sum to zero
    for _ in range(2, 11):
        runs = [r * d for r, d in zip(runs, devs, strict=True)]
        power.append(runs[0] + runs[1] + runs[2])
    h = [np.ones_like(mean)]
    total = h[0] / 2.0
    for j in range(1, 11):
        h.append(sum(power[i] * h[j - i] for i in range(2, j + 1)) / j)
        total = total + h[j] / math.factorial(j + 2)
    out[near] = np.exp(mean) * total
    return out


def _exp_divided_differences(lam):
    """First and second divided differences of ``exp`` at ascending eigenvalues ``lam``.

    Returns ``first[..., i, j] = exp[l_i, l_j]`` (..., n, n) and
    ``second[..., i, k, j] = exp[l_i, l_k, l_j]`` (..., n, n, n), accurate to rounding for
    coincident and nearly coincident eigenvalues.
    """
    n = lam.shape[-1]
    a = lam[..., :, None]
    b = lam[..., None, :]
    first = _exp_first_divided(np.maximum(a, b), np.minimum(a, b))
    combos, full = _triples(n)
    second = _exp_second_divided(lam[..., combos[0]], lam[..., combos[1]], lam[..., combos[2]])
    return first, np.take(second, full, axis=-1)


def expm_symmetric_derivatives(u, ud, udd):
    """``exp(U)`` and its first two time derivatives along a curve of symmetric matrices.

    Daleckii-Krein formulas in the eigenbasis ``U = V diag(l) V^T`` with ``A = V^T U' V``,
    ``B = V^T U'' V``: ``d/dt exp(U) = V (F1 o A) V^T`` and
    ``d2/dt2 exp(U) = V (F1 o B + 2 sum_k F2[:, k, :] A[:, k] A[k, :]) V^T``, ``F1``, ``F2`` the
    first and second divided differences of ``exp`` at the eigenvalues (Bhatia, Matrix
    Analysis, 1997, Thm. V.3.3 and Eq. V.15).

    Parameters
    ----------
    u, ud, udd : ndarray, shape (..., n, n)
        Symmetric ``U(t)``, ``U'(t)``, ``U''(t)``.

    Returns
    -------
    x, xd, xdd : ndarray, shape (..., n, n)
    """
    lam, vec = np.linalg.eigh(u)
    vt = np.swapaxes(vec, -1, -2)
    first, second = _exp_divided_differences(lam)
    a = vt @ ud @ vec
    b = vt @ udd @ vec
    curv = 2.0 * np.einsum("...ikj,...ik,...kj->...ij", second, a, a)
    x = (vec * np.exp(lam)[..., None, :]) @ vt
    return x, vec @ (first * a) @ vt, vec @ (first * b + curv) @ vt


def expm_symmetric_derivative_inverse(u, xd):
    """The ``U'`` with ``d/dt exp(U) = xd``: the inverse of the first formula of
    :func:`expm_symmetric_derivatives` (its divided differences are positive)."""
    lam, vec = np.linalg.eigh(u)
    vt = np.swapaxes(vec, -1, -2)
    first, _ = _exp_divided_differences(lam)
    return vec @ ((vt @ xd @ vec) / first) @ vt


def quat_log_of_product(a, b) -> tuple[float, float, float]:
    """``Log(a conj(b))`` of two unit quaternions given as (w, x, y, z) float sequences: the
    rotation vector (3 floats) of the shortest rotation from ``b`` to ``a``.

    Plain float arithmetic for control loops (a step on a few numbers, where a numpy call
    costs as much as dozens of float operations); :func:`quat_log` and
    :func:`quat_multiply` are the vectorized forms.
    """
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    pw = aw * bw + ax * bx + ay * by + az * bz
    px = -aw * bx + ax * bw - ay * bz + az * by
    py = -aw * by + ax * bz + ay * bw - az * bx
    pz = -aw * bz - ax * by + ay * bx + az * bw
    if pw < 0:
        pw, px, py, pz = -pw, -px, -py, -pz
    s = math.sqrt(px * px + py * py + pz * pz)
    k = 2.0 * math.atan2(s, pw) / s if s > 1e-12 else 2.0 / max(pw, 1e-300)
    return k * px, k * py, k * pz


try:  # the gufunc behind np.linalg.eigh, without its per-call checks (~50 us here on a 3 x 3)
    from numpy.linalg._umath_linalg import eigh_lo as _eigh_gufunc
except ImportError:  # pragma: no cover - other numpy layouts
    _eigh_gufunc = None


def _eigh(m):
    """``np.linalg.eigh`` of one finite symmetric float matrix (lower triangle), through the
    gufunc when numpy exposes it (same LAPACK routine, same results)."""
    if _eigh_gufunc is None:  # pragma: no cover
        return np.linalg.eigh(m)
    return _eigh_gufunc(m)


@lru_cache(maxsize=16)
def _mandel_index(n: int):
    """``(idx, div)`` with ``unmandel(v, n) = v[..., idx] / div``: the Mandel position of every
    entry of an ``n x n`` symmetric matrix and ``1`` (diagonal) or ``sqrt 2`` (off-diagonal)."""
    idx = np.empty((n, n), dtype=np.intp)
    div = np.full((n, n), math.sqrt(2))
    idx[np.arange(n), np.arange(n)] = np.arange(n)
    div[np.arange(n), np.arange(n)] = 1.0
    iu = np.triu_indices(n, 1)
    idx[iu] = n + np.arange(len(iu[0]))
    idx[iu[1], iu[0]] = idx[iu]
    return idx, div


#: ``1 / (j + 2)!`` for the series of the second divided difference of ``exp``
_SERIES = tuple(1.0 / math.factorial(j + 2) for j in range(11))
#: ``1 / (2 j!)``: ``|h_j(x - m)| / (j + 2)! <= spread^j / (2 j!)`` bounds the series' terms
_SERIES_BOUND = tuple(0.5 / math.factorial(j) for j in range(11))


def _second_divided_float(lo, mid, hi, f_hi_mid, f_mid_lo, e_lo):
    """``exp[lo, mid, hi]`` (``lo <= mid <= hi``) as :func:`_exp_second_divided`, in floats.

    Beyond a spread of 0.1 the recursion from the first divided differences ``f_hi_mid``,
    ``f_mid_lo``; within it ``e^m sum_j h_j(x - m) / (j + 2)!`` with the complete homogeneous
    polynomials of the three deviations from the mean built by the recurrence
    ``h_j(x_1..x_k) = h_j(x_1..x_k-1) + x_k h_j-1(x_1..x_k)`` (instead of Newton's identities),
    stopped once the bound ``spread^j / (2 j!)`` of the next terms is below ``1e-17`` of the
    sum (at most the reference's 10 terms): equal to rounding.
    """
    spread = hi - lo
    if spread > 0.1:
        return (f_hi_mid - f_mid_lo) / spread
    if spread == 0.0:
        return 0.5 * e_lo
    m = (lo + mid + hi) / 3.0
    d1, d2, d3 = lo - m, mid - m, hi - m
    a = b = c = 1.0  # h_j of (d1), (d1, d2), (d1, d2, d3)
    total = 0.5
    power = 1.0
    for j in range(1, 11):
        a *= d1
        b = a + d2 * b
        c = b + d3 * c
        total += c * _SERIES[j]
        power *= spread
        if j >= 2 and power * _SERIES_BOUND[j] < 1e-17 * total:
            break
    return math.exp(m) * total


def _first_divided_floats(lam):
    """``(e^l, F1)`` for ascending eigenvalues ``lam`` (a list): ``F1[i][j] = exp[l_i, l_j]``
    as :func:`_exp_first_divided` (``e^hi (1 - e^-(hi - lo)) / (hi - lo)`` through ``expm1``),
    in plain floats (nested lists)."""
    n = len(lam)
    e = [math.exp(v) for v in lam]
    first = [[0.0] * n for _ in range(n)]
    for i in range(n):
        first[i][i] = e[i]
        for j in range(i):  # lam[j] <= lam[i]
            d = lam[i] - lam[j]
            v = e[i] * (-math.expm1(-d) / d) if d != 0 else e[i]
            first[i][j] = first[j][i] = v
    return e, first


@lru_cache(maxsize=16)
def _mandel_gather(n: int):
    """``(flat, mult)`` with ``mandel(s) = s.reshape(..., n * n)[..., flat] * mult``."""
    iu = np.triu_indices(n, 1)
    flat = np.concatenate([np.arange(n) * (n + 1), iu[0] * n + iu[1]])
    mult = np.concatenate([np.ones(n), np.full(len(iu[0]), math.sqrt(2))])
    return flat, mult


@lru_cache(maxsize=16)
def _mandel_pick(n: int):
    """``((flat index, multiplier), ...)`` of :func:`_mandel_gather` as plain numbers."""
    flat, mult = _mandel_gather(n)
    return tuple(zip(flat.tolist(), mult.tolist(), strict=True))


def spd_goal_filter_step(m, mu_half, c, point, start, velocity):
    """One step of the SPD goal filter: the moving goal, its whitening and the tangent
    coordinates there of one point, of the start and of the point's velocity.

    The goal ``G_k = T^1/2 expm(c log(T^-1/2 G_0 T^-1/2)) T^1/2 = L L^T`` with
    ``L = M diag(e^(c mu / 2))``, ``M = T^1/2 P`` and ``T^-1/2 G_0 T^-1/2 = P diag(e^mu) P^T``
    (the geodesic filter, ``c`` the product of the decays; ``L L^T`` is exactly symmetric);
    ``G_k = V diag(g) V^T`` (one ``eigh``) gives ``G_k^-1/2`` and ``G_k^1/2``; then one
    batched ``eigh`` of the whitened point and start (:meth:`SPD.to_tangent`),
    ``r = mandel(V_p diag(log l) V_p^T)``, and the tangent velocity
    ``U' = V_p ((V_p^T W' V_p) / F1) V_p^T``, ``W' = G_k^-1/2 X' G_k^-1/2`` (the inverse of the
    Daleckii-Krein derivative, Bhatia 1997, Eq. V.15), reusing the point's eigenbasis and the
    first divided differences in plain floats. Fewer numpy calls than :meth:`SPD.whitening`
    and :meth:`SPD.to_tangent` apart (equal to rounding, ``tests/test_goal_filter_floats.py``).

    With the compiled kernel (``dmpkit._spd_kernel``, ``n <= 6``) the whole step is one C
    call: the same formulas, with cyclic Jacobi eigendecompositions (Demmel & Veselic 1992)
    instead of LAPACK's and ``G_k^-1/2``, ``G_k^1/2`` exactly symmetric; it agrees with the
    numpy twin (:func:`_spd_goal_filter_step_numpy`) to the rounding of the decompositions,
    which grows with the condition of ``G_k`` and of the whitened point
    (``tests/test_spd_kernel.py`` states the tolerance). ``G_k``, ``G_k^-1/2`` and ``G_k^1/2``
    are then views of one new ``(3, n, n)`` array.

    Parameters
    ----------
    m : ndarray, shape (n, n)
        ``T^1/2 P``.
    mu_half : sequence of n floats
        ``mu / 2``.
    c : float
        Fraction of the initial gap left.
    point, start, velocity : ndarray, shape (n, n)

    Returns
    -------
    tuple or None
        ``(G_k, G_k^-1/2, G_k^1/2, max |log g|, r, r0, rd)`` (the last three lists of floats),
        or None when a whitened matrix is numerically singular (``l_min <= 1e-15 l_max``; the
        kernel also when ``G_k`` has no positive eigenvalues in floating point, where the twin
        would take square roots of negative numbers).
    """
    n = m.shape[0]
    if _spd_kernel is not None and n <= 6:
        out = np.empty((3, n, n))
        got = _spd_kernel.goal_filter_step(m, mu_half, c, point, start, velocity, out)
        if got is None:
            return None
        gmax, r, r0, rd = got
        return out[0], out[1], out[2], gmax, r, r0, rd
    return _spd_goal_filter_step_numpy(m, mu_half, c, point, start, velocity)


def _spd_goal_filter_step_numpy(m, mu_half, c, point, start, velocity):
    """:func:`spd_goal_filter_step` in numpy (LAPACK's ``eigh``): the twin of the compiled
    kernel and the step when ``dmpkit._spd_kernel`` is not built."""
    n = m.shape[0]
    low = m * [math.exp(c * v) for v in mu_half]
    g = low @ low.T
    glam, gvec = _eigh(g)
    gvt = gvec.T
    root = np.sqrt(glam)
    inv_half = (gvec / root) @ gvt
    half = (gvec * root) @ gvt
    w = inv_half @ np.array((point, start, velocity)) @ inv_half
    lam, vec = _eigh(w[:2])
    (l0, l1) = lam.tolist()
    if l0[0] <= 1e-15 * l0[-1] or l1[0] <= 1e-15 * l1[-1]:
        return None
    logs = np.log(lam)  # (2, n): the point's and the start's log-eigenvalues
    _, first = _first_divided_floats([math.log(v) for v in l0])
    v = vec[0]
    out = np.empty((3, n, n))
    np.matmul(vec * logs[:, None, :], vec.transpose(0, 2, 1), out=out[:2])
    np.matmul(v @ ((v.T @ w[2] @ v) / np.array(first)), v.T, out=out[2])
    pick = _mandel_pick(n)
    r, r0, rd = ([row[i] * k for i, k in pick] for row in out.reshape(3, n * n).tolist())
    g_lo, *_, g_hi = glam.tolist()  # ascending: max |log g| is at an end
    gmax = max(math.log(g_hi), -math.log(g_lo))
    return g, inv_half, half, gmax, r, r0, rd


def spd_log_sample(inv_half, point):
    """``mandel(logm(G^-1/2 X G^-1/2))`` of one point (:meth:`SPD.to_tangent` with the
    whitening given), or None when the whitened matrix is numerically singular."""
    n = inv_half.shape[0]
    lam, vec = _eigh(inv_half @ point @ inv_half)
    vals = lam.tolist()
    if vals[0] <= 1e-15 * vals[-1]:
        return None
    flat, mult = _mandel_gather(n)
    return ((vec * np.log(lam)) @ vec.T).reshape(n * n)[flat] * mult


def _eigen_products(lam, a, b):
    """The eigenbasis matrices of :func:`spd_sample` in plain floats: ``diag(e^l)``,
    ``F1 o A`` and ``F1 o B + 2 sum_k F2[:, k, :] A[:, k] A[k, :]`` (nested lists), with
    ``F1[i][j] = exp[l_i, l_j]`` (through ``expm1``, as :func:`_exp_first_divided`) and the
    second divided differences ``F2`` from :func:`_second_divided_float`, each computed once
    per sorted index triple and added for its distinct permutations (Bhatia 1997, Eq. V.15)."""
    n = len(lam)
    e, first = _first_divided_floats(lam)
    curv = [[0.0] * n for _ in range(n)]
    for i in range(n):
        for k in range(i, n):
            for j in range(k, n):
                v = _second_divided_float(lam[i], lam[k], lam[j], first[j][k], first[k][i], e[i])
                if i == j:
                    perms = ((i, i, i),)
                elif i == k:
                    perms = ((i, i, j), (i, j, i), (j, i, i))
                elif k == j:
                    perms = ((i, k, k), (k, i, k), (k, k, i))
                else:
                    perms = ((i, k, j), (i, j, k), (k, i, j), (k, j, i), (j, i, k), (j, k, i))
                for p, q, t in perms:  # F2[p, q, t] A[p, q] A[q, t] adds to entry (p, t)
                    curv[p][t] += v * a[p][q] * a[q][t]
    zero = [0.0] * n
    diag = [zero[:i] + [e[i]] + zero[i + 1 :] for i in range(n)]
    fa = [[f * x for f, x in zip(fr, ar, strict=True)] for fr, ar in zip(first, a, strict=True)]
    fb = [
        [f * x + 2.0 * c for f, x, c in zip(fr, br, cr, strict=True)]
        for fr, br, cr in zip(first, b, curv, strict=True)
    ]
    return diag, fa, fb


def spd_sample(half, r, rd, rdd):
    """``X = G^1/2 expm(U) G^1/2`` and ``dX/dt``, ``d^2X/dt^2`` for one sample.

    The formulas of :func:`expm_symmetric_derivatives` (Daleckii-Krein, Bhatia 1997) with one
    ``eigh`` of the small symmetric ``U = V diag(l) V^T``: with ``A = V^T U' V``,
    ``B = V^T U'' V`` and ``M = G^1/2 V``,

        X = M diag(e^l) M^T,   X' = M (F1 o A) M^T,
        X'' = M (F1 o B + 2 sum_k F2[:, k, :] A[:, k] A[k, :]) M^T,

    the divided differences ``F1``, ``F2`` and the eigenbasis products in plain floats
    (:func:`_eigen_products`), the three products with ``M`` in one batched ``matmul``;
    ``X`` is symmetrized as :meth:`SPD.from_tangent` does. Equal to the vectorized path to
    rounding (``tests/test_manifold_speedpath.py``).

    Parameters
    ----------
    half : ndarray, shape (n, n)
        ``G^1/2`` of the goal.
    r, rd, rdd : ndarray, shape (n (n + 1) / 2,)
        Mandel vectors of ``U``, ``U'``, ``U''``.

    Returns
    -------
    x, xd, xdd : ndarray, shape (n, n)
    """
    n = half.shape[0]
    idx, div = _mandel_index(n)
    u = np.array((r, rd, rdd))[:, idx] / div  # (3, n, n)
    lam, vec = _eigh(u[0])
    a, b = (vec.T @ u[1:] @ vec).tolist()  # A = V^T U' V, B = V^T U'' V
    diag, fa, fb = _eigen_products(lam.tolist(), a, b)
    m = half @ vec
    out = m @ np.array((diag, fa, fb)) @ m.T
    x = out[0]
    return 0.5 * (x + x.T), out[1], out[2]


# -- validation ----------------------------------------------------------------------------
#: largest accepted deviation of a quaternion's norm from 1
UNIT_TOLERANCE = 1e-6
#: largest accepted entry of ``R^T R - I`` for a rotation matrix ``R``
ROTATION_TOLERANCE = 1e-6
#: smallest accepted ratio of the smallest to the largest singular value when projecting a
#: matrix onto the rotations (below it the matrix is numerically rank deficient)
RANK_TOLERANCE = 1e-8


def _orthonormalize(r):
    """Two Bjorck-Bowie steps ``R <- R (3 I - R^T R) / 2`` towards the polar factor; each
    squares the deviation from orthonormality, so from within :data:`ROTATION_TOLERANCE` two
    reach rounding (Bjorck & Bowie 1971, SIAM J. Numer. Anal. 8(2))."""
    eye = np.eye(3)
    for _ in range(2):
        r = r @ (1.5 * eye - 0.5 * (np.swapaxes(r, -1, -2) @ r))
    return r


def nearest_rotation(m, name: str = "matrices") -> np.ndarray:
    """The nearest rotation to each matrix (..., 3, 3): the polar factor ``U V^T``.

    With the SVD ``M = U S V^T``, ``U V^T`` minimizes ``|R - M|_F`` over orthogonal ``R``
    (Higham 1986); it is a rotation when ``det M > 0``.

    Raises
    ------
    InvalidInputError
        For a rank-deficient matrix (smallest singular value at most :data:`RANK_TOLERANCE`
        times the largest: the zero matrix, rank 1 or 2, whose nearest rotation is not unique)
        and for ``det M < 0`` (a reflection: its nearest orthogonal matrix is no rotation).
    """
    m = as_array(m, name)
    if m.shape[-2:] != (3, 3):
        raise InvalidInputError(f"{name} must be matrices of shape (..., 3, 3), got {m.shape}")
    if m.size == 0:
        return m.copy()
    with np.errstate(over="ignore", invalid="ignore"):
        u, sv, vt = np.linalg.svd(m)
    low = ~(sv[..., -1] > RANK_TOLERANCE * sv[..., 0])  # also all-zero matrices
    if np.any(low):
        ranks = np.sum(sv > RANK_TOLERANCE * sv[..., :1], axis=-1)[low]
        raise InvalidInputError(
            f"{name} holds degenerate matrices (rank {int(ranks.min())} < 3): no rotation is "
            "nearest to them, so they cannot be projected onto the rotations"
        )
    rot = u @ vt
    if np.any(np.linalg.det(rot) < 0):
        raise InvalidInputError(
            f"{name} holds reflections (det < 0), not rotations: projecting cannot make them "
            "rotations (is a frame left-handed?)"
        )
    return rot


def _plain_point(points, shape):
    """``points`` if it is already a float64 array of ``shape`` (one point), else None: a
    control loop validates a measured point every step, and plain float arithmetic on one
    point costs a fraction of the vectorized checks."""
    if type(points) is np.ndarray and points.shape == shape and points.dtype == np.float64:
        return points
    return None


def _is_clean_rotation(m) -> bool:
    """True if the 3x3 array ``m`` is orthonormal to 1e-14 with ``det > 0`` (False for NaN)."""
    (a, b, c), (d, e, f), (g, h, i) = rows = m.tolist()
    if not all(math.isfinite(v) for row in rows for v in row):
        return False
    err = max(
        abs(a * a + d * d + g * g - 1.0),
        abs(b * b + e * e + h * h - 1.0),
        abs(c * c + f * f + i * i - 1.0),
        abs(a * b + d * e + g * h),
        abs(a * c + d * f + g * i),
        abs(b * c + e * f + h * i),
    )
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    return err <= 1e-14 and det > 0.0


def _is_unit(q) -> bool:
    """True if the quaternion (4,) has unit norm within :data:`UNIT_TOLERANCE` (False for NaN)."""
    w, x, y, z = q.tolist()
    return abs(math.sqrt(w * w + x * x + y * y + z * z) - 1.0) <= UNIT_TOLERANCE


# -- spaces --------------------------------------------------------------------------------
class _Space:
    #: shape of one point, and dimension of the tangent coordinates
    point_shape: tuple = ()
    n_tangent: int = 0

    def validate(self, points, name="points", *, normalize=False) -> np.ndarray:
        raise NotImplementedError

    def to_tangent(self, points, goal) -> np.ndarray:
        """Tangent coordinates at ``goal`` of ``points`` (T, ...) -> (T, n_tangent)."""
        raise NotImplementedError

    def from_tangent(self, v, goal) -> np.ndarray:
        raise NotImplementedError

    def tangent_goal(self, goal) -> np.ndarray:
        """Tangent coordinates of the goal itself (zero except for positions)."""
        return np.zeros(self.n_tangent)

    def __eq__(self, other):
        return type(self) is type(other) and self.point_shape == other.point_shape

    def __hash__(self):
        return hash((type(self).__name__, self.point_shape))


class Euclidean(_Space):
    """``R^n``: the space of ordinary DMPs."""

    def __init__(self, n: int = 1):
        self.n = count(n, "n", minimum=1)
        self.point_shape = (self.n,)
        self.n_tangent = self.n

    def validate(self, points, name="points", *, normalize=False):
        p = as_array(points, name)
        if p.shape[-1:] != (self.n,):
            raise InvalidInputError(f"{name} must have shape (..., {self.n}), got {p.shape}")
        return p

    def to_tangent(self, points, goal):
        return np.asarray(points, dtype=float)

    def from_tangent(self, v, goal):
        return np.asarray(v, dtype=float)

    def tangent_goal(self, goal):
        return np.asarray(goal, dtype=float)

    def log(self, x, y):
        return np.asarray(y, float) - np.asarray(x, float)

    def exp(self, x, v):
        return np.asarray(x, float) + np.asarray(v, float)

    def distance(self, x, y):
        return np.linalg.norm(np.asarray(y, float) - np.asarray(x, float), axis=-1)

    def __repr__(self):
        return f"Euclidean({self.n})"


class UnitQuaternion(_Space):
    """Unit quaternions ``(w, x, y, z)``; tangent coordinates: rotation vectors (rad).

    :meth:`validate` accepts norms within :data:`UNIT_TOLERANCE` of 1; ``normalize=True``
    divides any non-zero quaternion by its norm.
    """

    point_shape = (4,)
    n_tangent = 3

    def validate(self, points, name="points", *, normalize=False):
        one = None if normalize else _plain_point(points, (4,))
        if one is not None and _is_unit(one):  # one unit quaternion (a control loop)
            return one
        q = as_array(points, name)
        if q.shape[-1:] != (4,):
            raise InvalidInputError(
                f"{name} must be quaternions (w, x, y, z) of shape (..., 4), got {q.shape}"
            )
        with np.errstate(over="ignore"):  # huge components give inf: rejected just below
            norm = np.linalg.norm(q, axis=-1)
        if np.any(norm < 1e-12):
            raise InvalidInputError(f"{name} contains a zero quaternion")
        if normalize:
            if not np.all(np.isfinite(norm)):
                raise InvalidInputError(f"{name} holds quaternions too large to normalize")
            q = q / norm[..., None]
        elif not np.all(np.abs(norm - 1.0) <= UNIT_TOLERANCE):
            worst = float(np.max(np.abs(norm - 1.0)))
            raise InvalidInputError(
                f"{name} holds quaternions that are not unit length (off by {worst:.2g} > "
                f"{UNIT_TOLERANCE:g}); pass normalize=True to normalize them"
            )
        return q

    def to_tangent(self, points, goal):
        r = quat_log(quat_multiply(points, quat_conjugate(goal)))
        return unwrap_rotvec(r) if r.ndim == 2 else r

    def from_tangent(self, v, goal):
        goal = np.asarray(goal, dtype=float)
        if goal.shape == (4,):  # Exp(v) g as one product with g's right-multiplication matrix
            gw, gx, gy, gz = goal
            right = np.array(
                [[gw, -gx, -gy, -gz], [gx, gw, gz, -gy], [gy, -gz, gw, gx], [gz, gy, -gx, gw]]
            )
            q = quat_exp(v) @ right.T
        else:
            q = quat_multiply(quat_exp(v), goal)
        return q / np.sqrt(np.sum(q * q, axis=-1, keepdims=True))

    def log(self, x, y):
        """Rotation vector taking ``x`` to ``y`` (world frame): ``y = Exp(r) x``."""
        return quat_log(quat_multiply(y, quat_conjugate(x)))

    def exp(self, x, r):
        return quat_multiply(quat_exp(r), x)

    def distance(self, x, y):
        """Rotation angle between ``x`` and ``y`` in [0, pi]."""
        return np.linalg.norm(self.log(x, y), axis=-1)

    def __repr__(self):
        return "UnitQuaternion()"


class SO3(_Space):
    """Rotation matrices (3, 3); tangent coordinates: rotation vectors (rad).

    :meth:`validate` accepts matrices orthonormal within :data:`ROTATION_TOLERANCE` with
    ``det = +1`` (and returns them orthonormal to rounding); ``normalize=True`` projects any
    full-rank matrix with ``det > 0`` onto the nearest rotation (:func:`nearest_rotation`).
    """

    point_shape = (3, 3)
    n_tangent = 3

    def validate(self, points, name="points", *, normalize=False):
        one = _plain_point(points, (3, 3))
        if one is not None and _is_clean_rotation(one):  # one exact rotation (a control loop)
            return one
        r = as_array(points, name)
        if r.shape[-2:] != (3, 3):
            raise InvalidInputError(
                f"{name} must be rotation matrices of shape (..., 3, 3), got {r.shape}"
            )
        if r.size == 0:
            return r
        if normalize:
            return nearest_rotation(r, name)
        with np.errstate(over="ignore", invalid="ignore"):  # huge entries: inf, rejected below
            err = np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(3)).max(axis=(-2, -1))
        worst = float(np.max(err))
        if not worst <= ROTATION_TOLERANCE:
            rank = int(np.min(np.linalg.matrix_rank(r))) if np.all(np.isfinite(err)) else 3
            what = f"degenerate (rank {rank})" if rank < 3 else "not orthonormal"
            raise InvalidInputError(
                f"{name} holds matrices that are not rotations: {what}, |R^T R - I| up to "
                f"{worst:.2g} > {ROTATION_TOLERANCE:g}"
                + (
                    ""
                    if rank < 3
                    else "; pass normalize=True to project them onto the nearest rotation"
                )
            )
        if np.any(np.linalg.det(r) < 0):
            raise InvalidInputError(
                f"{name} holds matrices that are not rotations: reflections (det -1)"
            )
        return r if worst <= 1e-14 else _orthonormalize(r)

    def to_tangent(self, points, goal):
        rel = np.asarray(points) @ np.swapaxes(np.asarray(goal), -1, -2)
        r = (
            _rotation_class()
            .from_matrix(rel.reshape(-1, 3, 3))
            .as_rotvec()
            .reshape(rel.shape[:-2] + (3,))
        )
        return unwrap_rotvec(r) if r.ndim == 2 else r

    def from_tangent(self, v, goal):
        v = np.asarray(v, dtype=float)
        rot = (
            _rotation_class()
            .from_rotvec(v.reshape(-1, 3))
            .as_matrix()
            .reshape(v.shape[:-1] + (3, 3))
        )
        return rot @ goal

    def log(self, x, y):
        rel = np.asarray(y) @ np.swapaxes(np.asarray(x), -1, -2)
        return (
            _rotation_class()
            .from_matrix(rel.reshape(-1, 3, 3))
            .as_rotvec()
            .reshape(rel.shape[:-2] + (3,))
        )

    def exp(self, x, r):
        r = np.asarray(r, dtype=float)
        return (
            _rotation_class()
            .from_rotvec(r.reshape(-1, 3))
            .as_matrix()
            .reshape(r.shape[:-1] + (3, 3))
            @ x
        )

    def distance(self, x, y):
        return np.linalg.norm(self.log(x, y), axis=-1)

    def __repr__(self):
        return "SO3()"


#: largest condition number of an SPD point accepted (whitening and logm stay accurate)
MAX_CONDITION = 1e12


class SPD(_Space):
    """Symmetric positive definite ``n x n`` matrices with the affine-invariant metric.

    Tangent coordinates at ``G``: the Mandel vector of ``logm(G^-1/2 X G^-1/2)`` (the tangent
    vector ``Log_G(X)`` transported to the identity), length ``n (n + 1) / 2``.

    :meth:`validate` accepts matrices symmetric within 1e-9 of their largest entry (returning
    the symmetric part), positive definite, with a condition number of at most
    :data:`MAX_CONDITION`; ``normalize=True`` takes the symmetric part of any matrix (the
    nearest symmetric one), which must still be positive definite.
    """

    def __init__(self, n: int = 3):
        self.n = count(n, "n", minimum=1)
        self.point_shape = (self.n, self.n)
        self.n_tangent = self.n * (self.n + 1) // 2

    def validate(self, points, name="points", *, normalize=False):
        s = as_array(points, name)
        if s.shape[-2:] != (self.n, self.n):
            raise InvalidInputError(
                f"{name} must have shape (..., {self.n}, {self.n}), got {s.shape}"
            )
        scale = np.maximum(np.abs(s).max(axis=(-2, -1), keepdims=True), 1e-300)
        if not normalize and np.any(np.abs(s - np.swapaxes(s, -1, -2)) > 1e-9 * scale):
            raise InvalidInputError(
                f"{name} holds matrices that are not symmetric; pass normalize=True to use "
                "their symmetric parts"
            )
        s = 0.5 * (s + np.swapaxes(s, -1, -2))
        lam = np.linalg.eigvalsh(s)
        if np.any(lam[..., 0] <= 0):
            raise InvalidInputError(f"{name} holds matrices that are not positive definite")
        cond = float(np.max(lam[..., -1] / lam[..., 0]))
        if cond > MAX_CONDITION:
            raise InvalidInputError(
                f"{name} holds numerically singular matrices (condition number {cond:.3g} > "
                f"{MAX_CONDITION:g}): their logarithms are not accurate in floating point"
            )
        return s

    def _whiten(self, goal):
        """``(G^-1/2, G^1/2)`` from one ``eigh`` of ``G`` (batched over leading dims)."""
        return self.whitening(goal)[:2]

    def whitening(self, goal):
        """``(G^-1/2, G^1/2, eigenvalues of G)`` from one ``eigh`` (batched over leading dims)."""
        lam, vec = _eigh(goal)  # a validated goal: finite and symmetric
        vt = vec.T if vec.ndim == 2 else np.swapaxes(vec, -1, -2)
        root = np.sqrt(lam)[..., None, :]
        return (vec * (1.0 / root)) @ vt, (vec * root) @ vt, lam

    def to_tangent(self, points, goal):
        inv_half, _ = self._whiten(goal)
        lam, vec = np.linalg.eigh(inv_half @ points @ inv_half)
        if np.any(lam[..., 0] <= 1e-15 * lam[..., -1]):
            raise InvalidInputError(
                "points and goal differ by more than floating point resolves (G^-1/2 X G^-1/2 is "
                "numerically singular): use better conditioned matrices"
            )
        return mandel((vec * np.log(lam)[..., None, :]) @ np.swapaxes(vec, -1, -2))

    def from_tangent(self, v, goal):
        _, half = self._whiten(goal)
        out = half @ _sym_fn(unmandel(v, self.n), np.exp) @ half
        return 0.5 * (out + np.swapaxes(out, -1, -2))

    def log(self, x, y):
        """``Log_X(Y)`` (a symmetric matrix, tangent at ``X``)."""
        inv_half, half = self._whiten(x)
        return half @ _sym_fn(inv_half @ y @ inv_half, np.log) @ half

    def exp(self, x, u):
        inv_half, half = self._whiten(x)
        return half @ _sym_fn(inv_half @ u @ inv_half, np.exp) @ half

    def distance(self, x, y):
        inv_half, _ = self._whiten(x)
        lam = np.linalg.eigvalsh(inv_half @ y @ inv_half)
        return np.sqrt(np.sum(np.log(lam) ** 2, axis=-1))

    def transport(self, x, y, u):
        """Parallel transport of the tangent vector ``u`` at ``x`` to ``y``: ``E u E^T``."""
        e = _sqrtm_general(y @ np.linalg.inv(x))
        return e @ u @ np.swapaxes(e, -1, -2)

    def __repr__(self):
        return f"SPD({self.n})"


def _sqrtm_general(m):
    """Principal square root of a matrix with positive real eigenvalues (like Y X^-1)."""
    lam, vec = np.linalg.eig(m)
    return np.real((vec * np.sqrt(lam)[..., None, :]) @ np.linalg.inv(vec))


class Pose(_Space):
    """Position (3) and unit quaternion (4): points ``(x, y, z, qw, qx, qy, qz)``.

    Tangent coordinates: the position itself and the rotation vector to the goal orientation.
    """

    point_shape = (7,)
    n_tangent = 6

    def __init__(self):
        self._q = UnitQuaternion()

    def validate(self, points, name="points", *, normalize=False):
        one = None if normalize else _plain_point(points, (7,))
        if one is not None and _is_unit(one[3:]) and all(map(math.isfinite, one[:3].tolist())):
            return one
        p = as_array(points, name)
        if p.shape[-1:] != (7,):
            raise InvalidInputError(
                f"{name} must be poses (x, y, z, qw, qx, qy, qz) of shape (..., 7), got {p.shape}"
            )
        q = self._q.validate(p[..., 3:], f"{name} (quaternion part)", normalize=normalize)
        return np.concatenate([p[..., :3], q], axis=-1)

    def to_tangent(self, points, goal):
        return np.concatenate([points[..., :3], self._q.to_tangent(points[..., 3:], goal[3:])], -1)

    def from_tangent(self, v, goal):
        return np.concatenate([v[..., :3], self._q.from_tangent(v[..., 3:], goal[3:])], -1)

    def tangent_goal(self, goal):
        return np.concatenate([np.asarray(goal[:3], float), np.zeros(3)])

    def distance(self, x, y):
        """(position distance, rotation angle)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        return np.linalg.norm(y[..., :3] - x[..., :3], axis=-1), self._q.distance(
            x[..., 3:], y[..., 3:]
        )

    def __repr__(self):
        return "Pose()"


#: a measured orientation (sensor data: a quaternion alone or in a pose, or a rotation matrix)
#: is normalized (projected) when it is valid within this: the quaternion's norm within it of
#: 1, the matrix's ``max |R^T R - I|`` within it (and ``det R > 0``); refused beyond
MEASURED_QUATERNION_TOLERANCE = 1e-2
#: the same tolerance for a measured rotation matrix (``max |R^T R - I|``)
MEASURED_ROTATION_TOLERANCE = MEASURED_QUATERNION_TOLERANCE


def check_measured_norm(n: float, name: str = "y") -> None:
    """InvalidInputError for a finite measured quaternion norm ``n`` off unit length by more
    than :data:`MEASURED_QUATERNION_TOLERANCE` (a NaN is left to the space's validation,
    which names it)."""
    tol = MEASURED_QUATERNION_TOLERANCE
    if math.isfinite(n) and not 1.0 - tol < n < 1.0 + tol:
        raise InvalidInputError(
            f"{name}: a measured quaternion must be unit within {tol:g} (it is normalized), "
            f"got norm {n:.6g}"
        )


def validate_measured(space, y, name: str = "y") -> np.ndarray:
    """One measured point (sensor data, ``runner.step(dt, y=...)``) of ``space``, validated.

    A measured orientation drifts from valid: a quaternion (alone or in a pose) whose norm is
    within :data:`MEASURED_QUATERNION_TOLERANCE` of 1 is divided by its norm, a rotation
    matrix with ``max |R^T R - I| <= MEASURED_ROTATION_TOLERANCE`` and ``det R > 0`` is
    projected onto the nearest rotation (the polar factor, :func:`nearest_rotation`); beyond
    the tolerance :class:`~dmpkit.errors.InvalidInputError` naming ``name``. Points of other
    spaces are validated by the space as starts and goals are.
    """
    if not isinstance(space, UnitQuaternion | Pose | SO3):
        p = space.validate(y, name)
    else:
        p = as_array(y, name)
        if p.shape != space.point_shape:
            raise InvalidInputError(
                f"{name} must be one point of shape {space.point_shape}, got {p.shape}"
            )
        if isinstance(space, SO3):
            with np.errstate(over="ignore", invalid="ignore"):
                err = float(np.abs(p.T @ p - np.eye(3)).max())
                det = float(np.linalg.det(p))
            tol = MEASURED_ROTATION_TOLERANCE
            if not (err <= tol and det > 0.0):
                what = "a reflection" if det < 0.0 and err <= tol else "not a rotation"
                raise InvalidInputError(
                    f"{name} must be a rotation matrix within {tol:g} (a measured rotation "
                    f"with max |R^T R - I| <= {tol:g} and det R > 0 is projected onto the "
                    f"nearest rotation), got {what}: max |R^T R - I| = {err:.3g}, "
                    f"det R = {det:.3g}"
                )
            return nearest_rotation(p, name)
        pose = isinstance(space, Pose)
        with np.errstate(over="ignore"):
            n = float(np.linalg.norm(p[3:] if pose else p))
        check_measured_norm(n, f"{name} (quaternion part)" if pose else name)
        p = space.validate(p, name, normalize=True)
    if p.shape != space.point_shape:
        raise InvalidInputError(
            f"{name} must be one point of shape {space.point_shape}, got {p.shape}"
        )
    return p


def as_quaternion(point, so3: bool) -> np.ndarray:
    """The unit quaternion ``(w, x, y, z)`` of a point of :class:`UnitQuaternion` (itself) or
    of :class:`SO3` (a rotation matrix), shape (4,)."""
    if so3:
        return rotation_to_quat(_rotation_class().from_matrix(point))
    return np.asarray(point, dtype=float)


class ManifoldTrajectory:
    """Sampled movement on a manifold.

    Attributes
    ----------
    t : ndarray, shape (T,)
    y : ndarray, shape (..., T, *point_shape)
        Points: quaternions (T, 4), rotation matrices (T, 3, 3), SPD matrices (T, n, n) or
        poses (T, 7).
    yd, ydd : ndarray
        Velocities and accelerations: angular (T, 3) for rotations, (T, n, n) for SPD, (T, 6)
        ``[linear, angular]`` for poses.
    space : the space of the points
    """

    __slots__ = ("t", "y", "yd", "ydd", "space")

    def __init__(self, t, y, yd, ydd, space):
        self.t, self.y, self.yd, self.ydd, self.space = t, y, yd, ydd, space

    @property
    def n_samples(self) -> int:
        return self.t.shape[0]

    @property
    def quaternions(self) -> np.ndarray:
        if isinstance(self.space, Pose):
            return self.y[..., 3:]
        if isinstance(self.space, UnitQuaternion):
            return self.y
        raise InvalidInputError(f"a trajectory on {self.space!r} has no quaternions")

    @property
    def positions(self) -> np.ndarray:
        if not isinstance(self.space, Pose):
            raise InvalidInputError(f"a trajectory on {self.space!r} has no positions")
        return self.y[..., :3]

    @property
    def angular_velocity(self) -> np.ndarray:
        return self.yd[..., 3:] if isinstance(self.space, Pose) else self.yd

    @property
    def angular_acceleration(self) -> np.ndarray:
        return self.ydd[..., 3:] if isinstance(self.space, Pose) else self.ydd

    def __repr__(self) -> str:
        return f"ManifoldTrajectory({self.space!r}, T={self.n_samples})"

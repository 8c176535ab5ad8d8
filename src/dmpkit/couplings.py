"""Coupling terms: online modifications of a running DMP.

A coupling sees the runner's state through a :class:`Context` and returns

* an acceleration term ``c`` (shape (D,)) added to the transformation system,
  ``tau z' = K (g - y) - D z + u + c`` (the ``p(x, v)`` of Pastor et al. 2009, Eq. 5), and/or
* a phase-rate factor ``r`` in (0, 1] that slows the canonical system,
  ``tau x' = -alpha_x x r``.

Write your own by subclassing :class:`Coupling` and overriding one or both methods::

    class Spring(dk.Coupling):
        '''Pull the movement towards an anchor point.'''
        def __init__(self, anchor, stiffness=50.0):
            self.anchor = np.asarray(anchor, float)
            self.stiffness = stiffness

        def acceleration(self, ctx):
            return -self.stiffness * (ctx.y - self.anchor)

    run = dmp.runner(couplings=[Spring([0.1, 0.2])])

Velocities follow the literature's convention ``v = z = tau * dy/dt`` (scaled velocity).
Couplings are held constant over one control step.

Evaluation of the obstacle couplings (:class:`ObstacleAvoidance`, :class:`PotentialField`):
the runner's nominal step passes its position and velocity once as lists of floats, without
a :class:`Context`, takes back D floats and holds their sum over the step in the same matrix
product that propagates its state (``[m3 | h] [state; c]``). The term itself is one compiled
loop over the obstacles (``dmpkit._kernels``, built by ``pip install`` where a C compiler is
found; ``make test`` checks that it is): it repeats the plain-float loop below operation for
operation, compiled without fused multiply-adds, so both give the same floats. Where the
extension is not built, the plain-float loop runs in Python (``math.acos``, ``math.sqrt``,
...) up to 32 obstacles (on 2-3 coordinates a numpy call costs as much as 20-40 float
operations) and a vectorized pass over the obstacles above that. All paths compute the same
equations (tests/test_coupling_speedpath.py checks them against each other and against
independent vectorized code to rounding); the potential field's loop skips, before computing
its distance, a sphere (``r > 0``) the velocity moves away from (``(y - o)^T v / |v| >= r``,
that is ``psi >= pi/2``), where its term is zero. Both terms are bounded inside and near a
sphere (:class:`PotentialField` continues ``1 / p`` linearly below :attr:`PotentialField.min_gap`;
see each class for a start or a goal inside a sphere).
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from ._checks import as_array, positive
from .errors import InvalidInputError

try:  # the obstacle terms compiled (setup.py); without a compiler the plain-float loops below
    from . import _kernels
except ImportError:  # pragma: no cover - exercised where the extension is not built
    _kernels = None

__all__ = [
    "Context",
    "Coupling",
    "ObstacleAvoidance",
    "PotentialField",
    "ForceFeedback",
    "ForceSlowdown",
    "ExpectedSignal",
]


class Context:
    """What a coupling sees at the start of a control step.

    Attributes
    ----------
    t : float
        Time since the start (s).
    phase : float
        Phase ``x`` in (0, 1].
    y, yd : ndarray, shape (D,)
        Commanded position and velocity (``yd = dy/dt``).
    z : ndarray, shape (D,)
        Scaled velocity ``tau * yd``.
    goal : ndarray, shape (D,)
        The goal the transformation system sees now (filtered).
    duration : float
        ``tau``.
    measurements : dict
        Keyword arguments passed to :meth:`Runner.step` (``y`` the measured position, and any
        others such as ``force=``).
    """

    __slots__ = ("t", "phase", "y", "yd", "_z", "goal", "duration", "measurements")

    def __init__(self, t, phase, y, yd, z, goal, duration, measurements=None):
        self.t, self.phase, self.y, self.yd, self._z = t, phase, y, yd, z
        self.goal, self.duration = goal, duration
        self.measurements = {} if measurements is None else measurements

    @property
    def z(self) -> np.ndarray:
        """Scaled velocity ``tau * yd`` (computed on first use)."""
        if self._z is None:
            self._z = self.yd * self.duration
        return self._z


class Coupling:
    """Base class of coupling terms; override :meth:`acceleration` and/or :meth:`phase_rate`.

    A coupling may name the measurements it reads in ``reads`` (e.g. ``("force",)``; the
    obstacle terms read none). When every coupling of a runner names them, a measurement
    no coupling reads (``runner.step(dt, forces=F)`` for ``force=``) is an error instead of
    being ignored; ``reads = None`` (the default, for couplings written before this) accepts
    any.
    """

    reads: tuple[str, ...] | None = None

    def acceleration(self, ctx: Context):
        """Term added to ``tau z'``, shape (D,), or None for none."""
        return None

    def phase_rate(self, ctx: Context) -> float:
        """Factor in (0, 1] on the phase speed (1: no slow-down)."""
        return 1.0

    def check(self, n_dims: int) -> None:
        """Raise InvalidInputError if the coupling cannot act on ``n_dims`` dimensions."""


def measurements_read(couplings) -> frozenset | None:
    """The names of the measurements ``couplings`` read, or None when one of them does not
    say (:attr:`Coupling.reads`)."""
    known = set()
    for c in couplings:
        reads = getattr(c, "reads", None)
        if reads is None:
            return None
        known.update(reads)
    return frozenset(known)


def check_measurements(known, measurements) -> None:
    """Raise InvalidInputError for a measurement not in ``known`` (from
    :func:`measurements_read`; None accepts any)."""
    if known is None or known.issuperset(measurements):
        return
    unknown = sorted(set(measurements) - known)
    names = ", ".join(sorted(known)) if known else "none"
    raise InvalidInputError(
        f"measurement {unknown[0]!r} is read by no coupling of this runner (they read: {names})"
    )


def _points(value, name, n_dims=None):
    pts = as_array(value, name)
    if pts.ndim == 1:
        pts = pts[None, :]
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise InvalidInputError(f"{name} must have shape (M, 2) or (M, 3), got {pts.shape}")
    if n_dims is not None and pts.shape[1] != n_dims:
        raise InvalidInputError(f"{name} has {pts.shape[1]} dimensions, the DMP has {n_dims}")
    return pts


def _radii(value, n):
    r = as_array(value, "radius")
    if r.ndim == 0:
        r = np.full(n, float(r))
    if r.shape != (n,):
        raise InvalidInputError(f"radius must be a number or one per obstacle ({n}), got {r.shape}")
    if np.any(r < 0):
        raise InvalidInputError("radius must be non-negative")
    return r


_FEW = 32  # up to this many obstacles a control step computes in plain floats (measured)
_HALF_PI = 0.5 * math.pi
_MIN_GAP = 1e-9  # smallest band width (PotentialField.min_gap) the potential field accepts
_GAP_FRACTION = 0.05  # PotentialField.min_gap by default: this times sqrt(strength)
_TINY = 1e-300  # keeps a denominator non-zero where its term is masked to zero


class _Obstacles(Coupling):
    """Shared handling of obstacle positions (movable) and radii."""

    reads = ()

    _trusted = True  # returns finite (D,) arrays by construction

    def __init__(self, obstacles, radius=0.0, velocities=None):
        pts = _points(obstacles, "obstacles")
        self._obstacles = pts
        self.radius = radius
        self.velocities = velocities

    @property
    def velocities(self):
        """Velocities of the obstacles (units of position per second), shape (M, D), or None
        for obstacles at rest. Set them with :attr:`obstacles` for moving obstacles: the term
        of each obstacle is then taken on the velocity relative to it,
        ``v_j = tau (dy/dt - do_j/dt)`` (each obstacle's term in its own frame, summed), so
        that a sphere crossing the path is avoided ahead of it, not where it was. A vector
        (D,) gives every obstacle the same velocity."""
        return self._velocities

    @velocities.setter
    def velocities(self, value) -> None:
        if value is None:
            self._velocities = None
            self._packed_vel = None
            return
        vel = as_array(value, "velocities")
        if vel.ndim == 1:
            vel = np.broadcast_to(vel, self._obstacles.shape)
        if vel.shape != self._obstacles.shape:
            raise InvalidInputError(
                f"velocities must have the obstacles' shape {self._obstacles.shape}, "
                f"got {vel.shape}"
            )
        self._velocities = np.array(vel, dtype=float)
        self._packed_vel = self._velocities.tobytes()

    def _check_velocities(self):
        if self._velocities.shape != self._obstacles.shape:
            raise InvalidInputError(
                f"velocities have shape {self._velocities.shape}, the obstacles "
                f"{self._obstacles.shape}: set both together"
            )

    def _moving_few(self, y, yd, tau):
        """The sum over the obstacles of each one's plain-float term on the velocity
        relative to it (lists in, D floats out), in the order of the obstacles."""
        acc = None
        for row, vel in zip(self._flat, self._velocities.tolist(), strict=True):
            term = self._few(y, [a - b for a, b in zip(yd, vel, strict=True)], tau, (row,))
            acc = term if acc is None else [a + b for a, b in zip(acc, term, strict=True)]
        return np.zeros(len(y)) if acc is None else acc

    @property
    def obstacles(self) -> np.ndarray:
        """Obstacle centres, shape (M, D); assign to move them between steps."""
        return self._obstacles

    @obstacles.setter
    def obstacles(self, value) -> None:
        pts = _points(value, "obstacles", self._obstacles.shape[1])
        radius = self._radius if pts.shape[0] == self._obstacles.shape[0] else self._radius[0]
        self._obstacles = pts
        self.radius = radius

    @property
    def radius(self) -> np.ndarray:
        """Obstacle radii, shape (M,)."""
        return self._radius

    @radius.setter
    def radius(self, value) -> None:
        self._radius = _radii(value, self._obstacles.shape[0])
        # rows (o_1, ..., o_D, r) for the plain-float path
        self._ones = np.ones(self._obstacles.shape[1])
        self._flat = [
            (*o, r) for o, r in zip(self._obstacles.tolist(), self._radius.tolist(), strict=True)
        ]
        # the same rows packed as doubles for the compiled kernels
        self._packed = np.array(self._flat, dtype=float).tobytes()

    def check(self, n_dims: int) -> None:
        if self._obstacles.shape[1] != n_dims:
            raise InvalidInputError(
                f"obstacles have {self._obstacles.shape[1]} dimensions, the DMP has {n_dims}"
            )


class ObstacleAvoidance(_Obstacles):
    """Steering-angle obstacle avoidance around spheres (Hoffmann et al. 2009; Pastor et al.
    2009, Eq. 6), with the angle measured to the sphere's surface.

    ``p(y, v) = sum_j gamma * phi_j * exp(-beta * max(phi_j - alpha_j, 0)) * s_j * R_j v``

    * ``phi_j = arccos((o_j - y)^T v / (|o_j - y| |v|))``: angle between the velocity and the
      direction to the centre of obstacle ``j``;
    * ``alpha_j = arcsin(min(r_j / |o_j - y|, 1))``: half-angle of the cone that the sphere of
      radius ``r_j`` fills as seen from ``y`` (``pi/2`` inside it). ``phi_j - alpha_j`` is the
      angle between the velocity and the sphere's surface: the steering is strongest while the
      velocity points into the sphere and fades with ``exp(-beta (phi - alpha))`` once it
      points past it, so a sphere is avoided as a sphere, whatever its radius;
    * ``R_j v``: ``v`` turned by 90 degrees away from the obstacle in the plane of ``v`` and
      ``o_j - y`` (``R_j`` rotates about ``(o_j - y) x v``; in 2-D the rotation in the plane);
    * ``s_j = exp(-max(|o_j - y| - r_j, 0) / distance_scale)``: fade with the distance to the
      surface, so that only nearby obstacles act (1, no fade, when ``distance_scale=None``).

    For point obstacles (``r_j = 0``) the term is exactly Hoffmann's. It vanishes when the
    velocity points exactly at a centre (``phi = 0``): any offset or curvature breaks the tie.
    The term is perpendicular to the velocity and scales with the speed, so it turns the path
    without speeding it up, and its effect does not depend on the units of position.

    **Start or goal inside a sphere.** Inside (``alpha = pi/2``, no fade) the term is
    bounded, ``|p_j| <= gamma pi |v|``, and turns the velocity away from the centre; it does
    not push along the normal, so the movement leaves the sphere where its turned velocity
    takes it. A start inside, on or just beyond a sphere (radius 5 % of the extent, 2-D and
    3-D, the recommended parameters) was left and the goal reached (2e-5 of the extent) at
    1 kHz with excursions from the free path up to 0.22 of the extent. Held over 10 ms
    steps (``dt / tau`` about 1e-2) the turn ``gamma phi dt / tau`` exceeds a radian per
    step while the velocity points into the sphere, and the speed grows over those steps:
    excursions of 1.4 extents from a start inside, 2.9 from one on the surface and 2.7 from
    one 0.5 % of the extent beyond it were measured before the goal was reached (finite,
    bounded: the term fades once the velocity points past the sphere). Use ``dt <= tau / 1000`` near
    spheres, or a smaller ``gamma``. A goal inside a sphere is not reached: the movement
    comes nearly to rest 0.4-2 % of the extent beyond the surface and creeps along it.

    Recommended: ``gamma=3000, distance_scale=0.1 * extent`` (the movement's extent,
    ``dmp.extent``): on the LASA shapes and 3-D reaches this keeps 1-10 % of the extent outside
    spheres of radius 0 to 15 % of the extent on the path, and the goal is reached. Obstacles
    can move: assign :attr:`obstacles` between steps.

    **Head-on** (not handled): a velocity pointing exactly at a centre (an obstacle on a
    straight path, the movement aimed at its middle) is a symmetric equilibrium: ``phi = 0``,
    so the term is zero, and in 2-D the movement passes through the sphere (in 3-D one reach
    kept 0.198 of the extent from the centre). Any asymmetry breaks it: with the centre 1e-3
    of the extent off the line the path kept 13-20 % of the extent from it. A robot's
    measurements have that; in a simulation, do not place obstacles exactly on a line.

    Parameters
    ----------
    obstacles : array_like, shape (M, D) or (D,), D = 2 or 3
    radius : float or array_like, shape (M,), default 0 (point obstacles)
    gamma : float, default 1000
    beta : float, default 20 / pi
    distance_scale : float, optional
        Length over which the term fades with the distance to the obstacle's surface; about
        0.1 of the movement's extent keeps the avoidance local (with ``gamma`` 3000).
    velocities : array_like, shape (M, D) or (D,), optional
        Velocities of moving obstacles (see :attr:`velocities`).
    """

    def __init__(
        self,
        obstacles,
        radius=0.0,
        *,
        gamma=1000.0,
        beta=20.0 / math.pi,
        distance_scale=None,
        velocities=None,
    ):
        super().__init__(obstacles, radius, velocities)
        self.gamma = positive(gamma, "gamma", allow_zero=True)
        self.beta = positive(beta, "beta", allow_zero=True)
        self.distance_scale = (
            None if distance_scale is None else positive(distance_scale, "distance_scale")
        )

    def acceleration(self, ctx: Context):
        return np.array(self._fast(ctx.y, ctx.yd, ctx.duration), dtype=float)

    def _fast_lists(self, y, yd, tau):
        """:meth:`_fast` for ``y`` and ``yd`` given as lists of floats (the runner's nominal
        step converts its state once for all its couplings)."""
        if _kernels is not None:
            if self._velocities is not None:
                self._check_velocities()
            scale = self.distance_scale
            return _kernels.steering(
                y,
                yd,
                tau,
                self._packed,
                self.gamma,
                self.beta,
                0.0 if scale is None else 1.0 / scale,
                self._packed_vel,
            )
        if self._velocities is None and len(self._flat) <= _FEW:
            return self._few(y, yd, tau)
        return self._fast(np.array(y), np.array(yd), tau)

    def _fast(self, y, yd, tau):
        """The term from position and velocity arrays (the runner's shortcut, no Context):
        a sequence of D floats (few obstacles, no array built) or an array, shape (D,)."""
        if _kernels is not None:
            return self._fast_lists(y.tolist(), yd.tolist(), tau)
        if self._velocities is not None:
            self._check_velocities()
            if len(self._flat) <= _FEW:  # each obstacle in floats with its relative velocity
                return self._moving_few(y.tolist(), yd.tolist(), tau)
            rel = tau * (yd - self._velocities)  # (M, D): velocity relative to each obstacle
            return sum(
                steering_term(
                    y,
                    rel[j],
                    self._obstacles[j : j + 1],
                    self._radius[j : j + 1],
                    self.gamma,
                    self.beta,
                    self.distance_scale,
                )
                for j in range(rel.shape[0])
            )
        if len(self._flat) <= _FEW:
            return self._few(y.tolist(), yd.tolist(), tau)
        return self._many(y, tau * yd)

    def _few(self, y, v, tau=1.0, rows=None):
        """The term in plain floats for the velocity ``tau * v`` (``y``, ``v`` lists; ``rows``
        the obstacles as ``(o_1, ..., o_D, r)``, default all): on this scale a numpy call
        costs as much as 20-40 float operations, so up to ``_FEW`` obstacles one loop in
        floats is the cheapest evaluation. With ``R_j v = |v|
        (-d_perp) / |d_perp|``, ``d_perp`` the part of ``d = o_j - y`` across ``v``
        (``|d_perp| = |d| sin phi_j``), the sum is ``v * sum_j w_j (d^T v) - |v|^2 sum_j w_j
        d`` with ``w_j = gain_j / (|d| |v| sin phi_j)``.
        """
        beta, scale = self.beta, self.distance_scale
        inv_scale = 0.0 if scale is None else 1.0 / scale
        acos, asin, exp, sqrt = math.acos, math.asin, math.exp, math.sqrt
        if rows is None:
            rows = self._flat
        # the 2-D loop is the 3-D one without its third coordinate, kept apart on purpose: one
        # loop with a zero third coordinate costs 16-25 % more per obstacle in 2-D
        if len(y) == 2:
            y0, y1 = y
            v0, v1 = v
            v0 *= tau
            v1 *= tau
            speed2 = v0 * v0 + v1 * v1
            speed = sqrt(speed2)
            c0 = c1 = cv = 0.0
            for o0, o1, radius in rows:
                d0 = o0 - y0
                d1 = o1 - y1
                dist = sqrt(d0 * d0 + d1 * d1)
                ds = dist * speed
                if ds < 1e-12:
                    continue
                proj = d0 * v0 + d1 * v1
                cos = proj / ds
                sin2 = 1.0 - cos * cos
                if sin2 < 1e-24:  # also |cos| >= 1 (rounding); below, |cos| < 1
                    continue
                phi = acos(cos)
                if radius < dist:
                    alpha = asin(radius / dist)
                    expo = (dist - radius) * inv_scale
                else:
                    alpha = _HALF_PI
                    expo = 0.0
                if phi > alpha:
                    expo += beta * (phi - alpha)
                w = phi * exp(-expo) / (ds * sqrt(sin2))
                cv += w * proj
                c0 += w * d0
                c1 += w * d1
            g = self.gamma
            return (g * (cv * v0 - speed2 * c0), g * (cv * v1 - speed2 * c1))
        y0, y1, y2 = y
        v0, v1, v2 = v
        v0 *= tau
        v1 *= tau
        v2 *= tau
        speed2 = v0 * v0 + v1 * v1 + v2 * v2
        speed = sqrt(speed2)
        c0 = c1 = c2 = cv = 0.0
        for o0, o1, o2, radius in rows:
            d0 = o0 - y0
            d1 = o1 - y1
            d2 = o2 - y2
            dist = sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            ds = dist * speed
            if ds < 1e-12:
                continue
            proj = d0 * v0 + d1 * v1 + d2 * v2
            cos = proj / ds
            sin2 = 1.0 - cos * cos
            if sin2 < 1e-24:  # also |cos| >= 1 (rounding); below, |cos| < 1
                continue
            phi = acos(cos)
            if radius < dist:
                alpha = asin(radius / dist)
                expo = (dist - radius) * inv_scale
            else:
                alpha = _HALF_PI
                expo = 0.0
            if phi > alpha:
                expo += beta * (phi - alpha)
            w = phi * exp(-expo) / (ds * sqrt(sin2))
            cv += w * proj
            c0 += w * d0
            c1 += w * d1
            c2 += w * d2
        g = self.gamma
        return (
            g * (cv * v0 - speed2 * c0),
            g * (cv * v1 - speed2 * c1),
            g * (cv * v2 - speed2 * c2),
        )

    def _many(self, y, v):
        """The same term vectorized over many obstacles for one state (masks as arithmetic:
        each numpy call on a few dozen numbers costs about a microsecond)."""
        speed2 = float(v @ v)
        if speed2 < 1e-24:
            return np.zeros_like(v)
        d = self._obstacles - y  # (M, D)
        dist = np.sqrt((d * d) @ self._ones)
        proj = d @ v
        ds = dist * math.sqrt(speed2)
        cos = np.minimum(np.maximum(proj / (ds + _TINY), -1.0), 1.0)
        sin = np.sqrt(1.0 - cos * cos)
        phi = np.arccos(cos)
        alpha = np.arcsin(np.minimum(self._radius / (dist + _TINY), 1.0))
        expo = np.maximum(phi - alpha, 0.0) * self.beta
        if self.distance_scale is not None:
            expo += np.maximum(dist - self._radius, 0.0) * (1.0 / self.distance_scale)
        w = phi * np.exp(-expo) * (sin > 1e-12)
        w /= ds * sin + _TINY
        return self.gamma * ((w @ proj) * v - speed2 * (w @ d))


def steering_term(y, v, obstacles, radius, gamma, beta, distance_scale=None):
    """Vectorized steering-angle term (see :class:`ObstacleAvoidance`) for positions ``y``
    (..., D) and velocities ``v`` (..., D): the sum over the obstacles (M, D), shape (..., D).
    """
    diff = obstacles - y[..., None, :]  # (..., M, D) from y to each obstacle
    dist = np.sqrt(np.sum(diff * diff, axis=-1))  # (..., M)
    speed = np.sqrt(np.sum(v * v, axis=-1))[..., None]  # (..., 1)
    denom = dist * speed
    proj = np.sum(diff * v[..., None, :], axis=-1)
    safe = denom > 1e-12
    cos = np.clip(np.where(safe, proj / np.where(safe, denom, 1.0), 1.0), -1.0, 1.0)
    sin = np.sqrt(1.0 - cos * cos)
    safe &= sin > 1e-12
    phi = np.arccos(cos)  # (..., M)
    alpha = np.arcsin(np.minimum(radius / np.where(dist > 1e-12, dist, 1.0), 1.0))
    gain = gamma * phi * np.exp(-beta * np.maximum(phi - alpha, 0.0))
    if distance_scale is not None:
        gain = gain * np.exp(np.minimum(radius - dist, 0.0) / distance_scale)
    # R v = speed * (-d_perp / |d_perp|), |d_perp| = |d| sin phi, d_perp = d - v (d.v) / |v|^2
    w = np.where(safe, gain / np.where(safe, denom * sin, 1.0), 0.0)  # (..., M)
    speed2 = speed * speed
    return np.sum((w * proj)[..., None], axis=-2) * v - speed2 * np.sum(
        w[..., None] * diff, axis=-2
    )


class PotentialField(_Obstacles):
    """Dynamic potential field around spheres (Park, Hoffmann, Pastor, Schaal 2008), with the
    heading measured to the sphere's surface.

    ``U = lambda cos(psi)^beta |v| / p`` for ``psi < pi/2`` (moving towards the sphere), else
    0, where ``p = |y - o| - r`` is the distance to the surface, ``theta' = arccos((o - y)^T v
    / (|o - y| |v|))`` the angle between the velocity and the direction to the centre,
    ``alpha = arcsin(min(r / |y - o|, 1))`` the half-angle of the sphere seen from ``y`` and
    ``psi = max(theta' - alpha, 0)`` the angle from the velocity to the sphere's surface (zero
    while the velocity points into the sphere). The coupling is ``-grad_y U``:

        lambda |v| [beta cos^(beta-1)(psi) sin(psi) grad(psi) / p + cos^beta(psi) e / p^2],

    ``e = (y - o) / |y - o|``, ``grad(psi) = (v/|v| - c e) / (|y - o| sin theta')
    + r e / (|y - o|^2 cos alpha)``, ``c = e^T v / |v|``. For a point obstacle (``r = 0``) this
    is exactly Park's field (``cos psi = -cos theta``).

    **Near and inside a sphere.** Park's ``1 / p`` is singular at the surface and meaningless
    inside it (``p <= 0``). Below a gap ``g`` (:attr:`min_gap`, default ``0.05 *
    sqrt(strength)``: 5 % of the extent with the recommended strength) it is continued by
    its tangent at ``p = g``,

        h(p) = 1 / p  (p >= g),    h(p) = (2 g - p) / g^2  (p < g, also p < 0: inside),

    so ``U = lambda cos^beta(psi) |v| h(p)`` is continuous and its radial slope is
    ``-1 / g^2`` throughout the band and the sphere: a movement in the band or inside is
    pushed out along the outward normal ``e`` with ``lambda |v| cos^beta(psi) / g^2``
    (exactly ``lambda |v| / g^2 e`` while ``v`` points at the centre). In the band the
    angles are those seen from the band's edge on the same ray (``alpha = arcsin(r / (r +
    g))``, ``|y - o|`` replaced by ``r + g`` in ``grad(psi)``), so the term is continuous at
    ``p = g`` and, for ``beta >= 1``, bounded everywhere by

        |c_j| <= lambda |v| / g^2 * (1 + 2 beta (1 + tan alpha_g)),
        tan alpha_g = r / sqrt(g (2 r + g))

    (for each obstacle; at ``y = o`` exactly, where ``e`` is undefined, the term is zero).
    Beyond the band (``p >= g``) the term is Park's, unchanged. The field is no longer an
    infinite wall: a fast movement can enter the band, and the sphere, and is then pushed
    out. It scales with ``|v|`` like a radial damping of ``lambda / g^2`` at most (400 with
    the defaults), so the term held over a control step brakes, reverses and stops acting
    (moving away, ``psi >= pi/2``) instead of growing without bound. Before this, a start
    inside the sphere divided by a gap clamped to 1e-9 and the movement diverged (``|y|``
    to 1e8-1e14 on a 2-D movement of extent 2 at 1 kHz); just outside (``p = 0.005`` of the
    extent) at 100 Hz one held step threw it 11 extents away.

    Measured (tests/test_couplings_inside.py, 2-D and 3-D movements of extent 2, a sphere of
    radius 0.1 with the start at its centre, inside, on its surface or 0.01 beyond,
    ``strength = extent^2``, dt 1 ms and 10 ms): the path leaves the sphere, deviates from
    the free path by at most 0.19 of the extent, and ends within 2e-5 of the extent from the
    goal at ``3 tau``. Over 600 random centres within 1.2 radii + 2.5 % of the extent of the
    start (radius 0-7.5 % of the extent, at rest or told a velocity) the deviation beyond
    ``2 r`` was at most 0.07 of the extent at 1 kHz, 0.25 at 100 Hz (point obstacles told a
    velocity: the held term overshoots), and the goal was reached in every case. A start at
    rest feels no field until it moves (``U`` scales with ``|v|``); a velocity pointing out
    of the sphere is left alone (``psi >= pi/2``).

    **Head-on** (not handled): a velocity pointing exactly at a centre (an obstacle on a
    straight path, aimed at its middle) meets a purely radial field: it brakes the movement
    but never turns it, and the bounded band then lets it pass through the sphere (2-D and
    3-D, ``beta`` 1 and 2; ``strength = 4`` braked it to 1e-4 of the centre). With the centre
    1e-3 of the extent off the line the path kept 13-20 % of the extent from it; a robot's
    measurements break the symmetry, a simulation should not place obstacles exactly on a
    line.

    **A goal inside a sphere** (or on its surface) is not a case the field handles: the
    output stays bounded and finite, but what the movement does depends on how it arrives.
    A movement that reaches the sphere at speed (the cases of
    ``tests/test_couplings_inside.py``) is kept out and, near the goal, the field's positive
    work (see below) keeps it circling the sphere at about its own speed, 11-14 % of the
    extent beyond the surface, without settling (``Runner.done`` stays False). A rest-to-rest
    reach arrives slowly, where the field (which scales with the speed) is weak: with a
    sphere of radius 15 % of the extent on the goal it entered the sphere and crept towards
    the goal (0.2 of the extent from the centre after 3 s, 0.03 after 8 s, at dt <= 5 ms);
    at dt 10 ms it circled 5 % of the extent outside; with radius 5 % it ended inside, 2-5 %
    of the extent from the centre. Move the goal out, or use :class:`ObstacleAvoidance`,
    which comes nearly to rest at the surface.

    ``lambda`` carries units of length squared: if positions are scaled by ``s`` the same
    behaviour needs ``lambda * s^2``. Recommended: ``strength = extent^2`` (``dmp.extent``),
    which keeps 2-15 % of the extent outside spheres of radius 0 to 15 % of the extent on
    LASA shapes and 3-D reaches (Park's ``lambda = 1`` assumes positions in metres on a
    movement of about a metre). On 12 LASA shapes (spheres on the path at 1/3 and 1/2 of its
    length, radius 0, 5 and 15 % of the extent, dt 1 ms) the band changed only the two paths
    that came within ``g`` of the surface: NShape 3.6 -> 2.5 % of the extent, Zshape 4.8 ->
    4.8 %; the others, and every goal error (2e-5 of the extent at most), are unchanged.

    **A goal near a sphere.** ``U`` grows with the speed, so ``-grad_y U`` (Park's coupling)
    is not a conservative force: it scales with ``|v|`` like a damping, and does positive work
    on a movement passing the side of the sphere (where ``U`` falls along the motion). Near a
    goal close to a sphere it can then outweigh the DMP's own damping ``D`` and keep the
    movement circling: on a 3-D reach (docs/scripts/accuracy.py) with a sphere of radius 15 %
    of the extent whose surface is 10 % of the extent from the goal, ``strength = extent^2``
    settles into a cycle 2.0-2.4 % of the extent from the goal (at dt 10 and 1.5 ms alike;
    the term's power reaches 1.17 times the damping's, and it is ``-grad_y U`` to 1e-9 by
    finite differences: the equations, not their evaluation). It converged in every case
    measured (sphere radius 5 % and 15 %, surface 5-30 % of the extent from the goal) with
    ``strength <= 2 D q^2``, ``q`` the distance from the goal to the sphere's surface
    (``D = dmp.damping``, 25 by default), and circled in some with ``4 D q^2`` or more. So
    for an obstacle near the goal use ``strength = min(extent^2, 2 D q^2)`` (clearance then
    drops: 6.7 % instead of 10 % of the extent in the case above), or
    :class:`ObstacleAvoidance`, whose term is perpendicular to the velocity and does no work.

    Moving obstacles (``velocities=``, see :attr:`velocities`): the field of obstacle ``j`` is
    taken on the velocity relative to it, ``v_j = tau (dy/dt - do_j/dt)``, in ``U``, ``psi``
    and ``|v|`` alike (Park's potential depends on the position and the velocity relative to
    the obstacle; REFERENCES.md section 3 states it for an obstacle at rest), so that a
    sphere crossing the path repels while it approaches and not once it has passed. Measured
    on a 2-D reach of 1 unit (peak speed 1.9 units/s, ``strength = extent^2``) with a sphere of
    radius 0.1 on a collision course, crossing at 0.5-4 units/s from 11 directions at 3 times
    (tests/test_potential_moving.py has four of them): closest approach to its surface
    0.031-0.137 with ``velocities=``, 0.005-0.135 with the sphere taken as at rest where it is.
    The static field keeps more clearance only for some spheres no faster than the movement
    (it speeds past ahead of them, where the relative field brakes and lets them pass).

    Parameters
    ----------
    obstacles : array_like, shape (M, D) or (D,)
    radius : float or array_like, default 0
    strength : float, default 1 (``lambda``)
    beta : float, default 2
        At least 1 (Park et al. 2008 use 2; below 1 the gradient is unbounded).
    velocities : array_like, shape (M, D) or (D,), optional
        Velocities of moving obstacles (see :attr:`velocities`).
    min_gap : float, optional
        ``g``, the width of the band over each surface in which ``1 / p`` is continued
        linearly (see above); default ``0.05 * sqrt(strength)``.
    """

    def __init__(
        self, obstacles, radius=0.0, *, strength=1.0, beta=2.0, velocities=None, min_gap=None
    ):
        super().__init__(obstacles, radius, velocities)
        self._min_gap = None
        self.strength = strength
        self.beta = positive(beta, "beta")
        if self.beta < 1.0:  # grad cos^beta(psi) ~ cos^(beta-1): unbounded at psi = pi/2
            raise InvalidInputError(
                f"beta must be at least 1, got {beta!r}: below 1 the field's gradient grows "
                "without bound as the velocity turns perpendicular to the sphere"
            )
        self.min_gap = min_gap

    @property
    def strength(self) -> float:
        """``lambda`` (length squared); the default :attr:`min_gap` follows it."""
        return self._strength

    @strength.setter
    def strength(self, value) -> None:
        self._strength = positive(value, "strength", allow_zero=True)
        self._update_gap()

    @property
    def min_gap(self) -> float:
        """Width ``g`` of the band over each sphere's surface (the ball round a point
        obstacle) in which ``1 / p`` is continued by its tangent (see the class docstring).
        Assign a length, or None for the default ``0.05 * sqrt(strength)`` (5 % of the
        extent with the recommended strength), which follows :attr:`strength`."""
        return self._gap

    @min_gap.setter
    def min_gap(self, value) -> None:
        self._min_gap = None if value is None else positive(value, "min_gap")
        self._update_gap()

    def _update_gap(self) -> None:
        gap = self._min_gap
        if gap is None:
            gap = _GAP_FRACTION * math.sqrt(self._strength)
        self._gap = gap if gap > _MIN_GAP else _MIN_GAP

    def acceleration(self, ctx: Context):
        return np.array(self._fast(ctx.y, ctx.yd, ctx.duration), dtype=float)

    def _fast_lists(self, y, yd, tau):
        """:meth:`_fast` for ``y`` and ``yd`` given as lists of floats."""
        if _kernels is not None:
            if self._velocities is None:
                return _kernels.potential(
                    y, yd, tau, self._packed, self._strength, self.beta, self._gap
                )
            self._check_velocities()
            return _kernels.potential(
                y, yd, tau, self._packed, self._strength, self.beta, self._gap, self._packed_vel
            )
        if len(self._flat) <= _FEW:
            if self._velocities is None:
                return self._few(y, yd, tau)
            self._check_velocities()
            return self._moving_few(y, yd, tau)
        return self._fast(np.array(y), np.array(yd), tau)

    def _fast(self, y, yd, tau):
        """The term from position and velocity arrays (the runner's shortcut, no Context):
        a sequence of D floats (few obstacles, no array built) or an array, shape (D,)."""
        if _kernels is not None:
            return self._fast_lists(y.tolist(), yd.tolist(), tau)
        if self._velocities is not None:
            self._check_velocities()
            if len(self._flat) <= _FEW:
                return self._moving_few(y.tolist(), yd.tolist(), tau)
            return self._many(y, tau * (yd - self._velocities))
        if len(self._flat) <= _FEW:
            return self._few(y.tolist(), yd.tolist(), tau)
        return self._many(y, tau * yd)

    def _few(self, y, v, tau=1.0, rows=None):
        """The term in plain floats for the velocity ``tau * v`` (lists; few obstacles). With
        ``theta'`` and ``alpha`` from their sines and cosines, ``cos psi = cos theta' cos alpha
        + sin theta' sin alpha`` and ``sin psi = sin theta' cos alpha - cos theta' sin alpha``
        need no trigonometry. A sphere (``r > 0``) the velocity moves away from (``psi >=
        pi/2``, that is ``(y - o)^T v / |v| >= r``) contributes nothing and is skipped before
        its distance is computed."""
        beta = self.beta
        pw = beta - 1.0
        gap = self._gap
        inv_gap2 = 1.0 / (gap * gap)
        sqrt = math.sqrt
        if rows is None:
            rows = self._flat
        # the 2-D loop is the 3-D one without its third coordinate, kept apart on purpose: one
        # loop with a zero third coordinate costs 16-25 % more per obstacle in 2-D
        if len(y) == 2:
            y0, y1 = y
            v0, v1 = v
            v0 *= tau
            v1 *= tau
            speed = sqrt(v0 * v0 + v1 * v1)
            if speed < 1e-12:
                return (0.0, 0.0)
            inv = 1.0 / speed
            u0, u1 = v0 * inv, v1 * inv
            cu = e0 = e1 = 0.0  # coefficient of v / |v|; sum of (coefficient of e) * e
            for o0, o1, radius in rows:
                d0 = y0 - o0
                d1 = y1 - o1
                du = d0 * u0 + d1 * u1
                if du >= radius and radius > 0.0:  # moving away from the sphere: no term
                    continue
                dist = sqrt(d0 * d0 + d1 * d1)
                if dist < 1e-12:
                    continue
                ct = -du / dist  # cos theta'
                ct = -1.0 if ct < -1.0 else 1.0 if ct > 1.0 else ct
                st = sqrt(1.0 - ct * ct)
                p = dist - radius  # gap to the surface (negative inside)
                near = p < gap  # in the band below the smallest gap, or inside
                dd = radius + gap if near else dist  # geometry at the band's edge there
                sa = radius / dd
                ca = sqrt(1.0 - sa * sa)
                sp = st * ca - ct * sa  # sin psi; <= 0 while v points into the sphere
                if sp > 0.0:
                    cp = ct * ca + st * sa
                    if cp <= 0.0:  # psi >= pi / 2: moving away
                        continue
                else:
                    sp, cp = 0.0, 1.0
                cpb = cp**pw
                if near:  # 1 / p continued by its tangent at the band's edge: bounded
                    h = (gap + gap - p) * inv_gap2
                    a_e = cpb * cp * inv_gap2  # radial part, along e
                    if sp > 0.0 and st > 1e-12:
                        a_u = beta * cpb * sp * h / (dd * st)
                        cu += a_u
                        a_e += a_u * ct
                        a_e += a_u * st * sa / ca
                else:
                    a_e = cpb * cp / (p * p)  # radial part, along e
                    if sp > 0.0 and st > 1e-12:
                        # grad theta' = (u - c e) / (|d| sin theta'), c = -ct; grad alpha
                        # along e
                        a_u = beta * cpb * sp / (p * dist * st)
                        cu += a_u
                        a_e += a_u * ct
                        a_e += a_u * st * sa / ca
                a_e /= dist
                e0 += a_e * d0
                e1 += a_e * d1
            k = self._strength * speed
            return (k * (cu * u0 + e0), k * (cu * u1 + e1))
        y0, y1, y2 = y
        v0, v1, v2 = v
        v0 *= tau
        v1 *= tau
        v2 *= tau
        speed = sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        if speed < 1e-12:
            return (0.0, 0.0, 0.0)
        inv = 1.0 / speed
        u0, u1, u2 = v0 * inv, v1 * inv, v2 * inv
        cu = e0 = e1 = e2 = 0.0
        for o0, o1, o2, radius in rows:
            d0 = y0 - o0
            d1 = y1 - o1
            d2 = y2 - o2
            du = d0 * u0 + d1 * u1 + d2 * u2
            if du >= radius and radius > 0.0:  # moving away from the sphere: no term
                continue
            dist = sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if dist < 1e-12:
                continue
            ct = -du / dist
            ct = -1.0 if ct < -1.0 else 1.0 if ct > 1.0 else ct
            st = sqrt(1.0 - ct * ct)
            p = dist - radius
            near = p < gap
            dd = radius + gap if near else dist
            sa = radius / dd
            ca = sqrt(1.0 - sa * sa)
            sp = st * ca - ct * sa
            if sp > 0.0:
                cp = ct * ca + st * sa
                if cp <= 0.0:
                    continue
            else:
                sp, cp = 0.0, 1.0
            cpb = cp**pw
            if near:
                h = (gap + gap - p) * inv_gap2
                a_e = cpb * cp * inv_gap2
                if sp > 0.0 and st > 1e-12:
                    a_u = beta * cpb * sp * h / (dd * st)
                    cu += a_u
                    a_e += a_u * ct
                    a_e += a_u * st * sa / ca
            else:
                a_e = cpb * cp / (p * p)
                if sp > 0.0 and st > 1e-12:
                    a_u = beta * cpb * sp / (p * dist * st)
                    cu += a_u
                    a_e += a_u * ct
                    a_e += a_u * st * sa / ca
            a_e /= dist
            e0 += a_e * d0
            e1 += a_e * d1
            e2 += a_e * d2
        k = self._strength * speed
        return (k * (cu * u0 + e0), k * (cu * u1 + e1), k * (cu * u2 + e2))

    def _many(self, y, v):
        """The same term vectorized over many obstacles for one state (masks as arithmetic).
        ``v`` is the velocity (D,), or one per obstacle (M, D) for moving obstacles (each
        obstacle's term on the velocity relative to it)."""
        per = v.ndim == 2
        if per:
            speed = np.sqrt(np.sum(v * v, axis=1))  # (M,)
            moving = speed >= 1e-12  # an obstacle moving with y contributes nothing
            speed = np.where(moving, speed, 1.0)
            proj = np.sum((y - self._obstacles) * v, axis=1)
        else:
            speed = math.sqrt(float(v @ v))
            if speed < 1e-12:
                return np.zeros_like(v)
            proj = None
        d = y - self._obstacles  # (M, D) from each obstacle to y
        dist = np.sqrt((d * d) @ self._ones)
        off = dist >= 1e-12  # at a centre the direction is undefined: no term (as in _few)
        dist = np.where(off, dist, 1.0)
        r = self._radius
        if proj is None:
            proj = d @ v
        ct = np.minimum(np.maximum(proj / (dist * -speed), -1.0), 1.0)  # cos theta'
        st = np.sqrt(1.0 - ct * ct)
        gap = self._gap
        p = dist - r  # gap to the surface (negative inside)
        near = p < gap  # in the band below the smallest gap, or inside
        dd = np.where(near, r + gap, dist)  # the geometry at the band's edge there
        sa = r / dd
        ca = np.sqrt(1.0 - sa * sa)  # > 0: dd >= r + gap
        ss = st * sa
        sp = st * ca - ct * sa  # sin psi (<= 0: v points into the sphere, psi = 0)
        cp = np.where(sp > 0.0, np.maximum(ct * ca + ss, 0.0), 1.0)  # cos psi (0: away)
        cp = cp * off
        sp = np.maximum(sp, 0.0)
        pn = np.where(near, gap, p)
        h = np.where(near, (2.0 * gap - p) / (gap * gap), 1.0 / pn)  # 1 / p, continued
        q = np.where(near, 1.0 / (gap * gap), 1.0 / (pn * pn))  # -dh/dp
        if self.beta > 1.0:
            cpb = cp ** (self.beta - 1.0)  # zero where the velocity points away (cp = 0)
        else:  # cp^(beta - 1) would be 1 or infinite there: the term is zero, as in _few
            towards = cp > 0.0
            cpb = np.where(towards, cp, 1.0) ** (self.beta - 1.0) * towards
        # sp / st is finite where the term acts (st = 0 there only for r = 0, where sp = st)
        a_u = (self.beta * cpb) * sp * h / (dd * (st + _TINY))
        a_e = cpb * cp * q + a_u * (ct + ss / ca)
        if per:
            k = self._strength * speed * moving  # (M,)
            return (k * a_u) @ (v / speed[:, None]) + (k * a_e / dist) @ d
        return (self._strength * speed) * (a_u.sum() * (v / speed) + (a_e / dist) @ d)


class ExpectedSignal:
    """A signal's mean and variance as functions of the phase (Pastor et al. 2013, seed 000).

    Fitted from sensor traces recorded over several executions against their phase; used as
    the expected wrench ``F_des`` of :class:`ForceFeedback` and to flag failures (a measurement
    outside ``mean +- n_std * std``). The mean and variance are ridge regressions on the same
    normalized Gaussian basis as the DMP's forcing term (without the factor ``x``).

    Every phase is the discrete phase ``x`` in (0, 1] (the runner's ``state.phase``); a phase
    outside it, NaN or infinite raises InvalidInputError, as do a signal of the wrong length
    and an unfitted model. :class:`ForceFeedback` and :class:`ForceSlowdown` evaluate the mean
    at the runner's own phase without these checks.

    Parameters
    ----------
    n_basis : int, default 30
    alpha_phase : float, optional
    """

    def __init__(self, n_basis: int = 30, alpha_phase: float | None = None):
        from .basis import GaussianBasis
        from .phase import DiscretePhase

        self.basis = GaussianBasis(n_basis, DiscretePhase(alpha_phase))
        self.mean_weights = None
        self.var_weights = None

    @property
    def is_fitted(self) -> bool:
        return self.mean_weights is not None

    def _require_fitted(self):
        if self.mean_weights is None:
            raise InvalidInputError(
                "this ExpectedSignal is not fitted yet: call fit(phases, signals) first"
            )

    def _design(self, phase):
        x = np.asarray(phase, dtype=float)
        return self.basis.features(x) / np.maximum(x, 1e-300)[..., None]  # normalized psi

    def _mean_at(self, phase):
        """The mean at a phase the runner computed (trusted: no checks but the fit)."""
        if self.mean_weights is None:
            raise InvalidInputError(
                "expected is an ExpectedSignal that is not fitted yet: call fit(phases, signals)"
            )
        return self._design(phase) @ self.mean_weights

    def fit(self, phases, signals, regularization: float = 1e-8) -> ExpectedSignal:
        """Fit from ``phases`` (list of (T_j,), each in (0, 1]) and ``signals`` (list of
        (T_j, S) or (T_j,)); one array each for a single execution."""
        from .regression import ridge

        if isinstance(phases, np.ndarray):
            phases, signals = [phases], [signals]
        try:
            phases, signals = list(phases), list(signals)
        except TypeError:
            raise InvalidInputError(
                "phases and signals must be lists of arrays (one per execution)"
            ) from None
        if not phases:
            raise InvalidInputError("phases is empty: give at least one execution")
        if len(phases) != len(signals):
            raise InvalidInputError(f"phases has {len(phases)} executions, signals {len(signals)}")
        xs, fs = [], []
        for j, (p, sig) in enumerate(zip(phases, signals, strict=True)):
            x = as_array(p, f"phases[{j}]", ndim=1)
            if x.size == 0:
                raise InvalidInputError(f"phases[{j}] is empty")
            if np.any((x <= 0.0) | (x > 1.0)):
                raise InvalidInputError(f"phases[{j}] must lie in (0, 1]")
            f = as_array(sig, f"signals[{j}]", ndim=(1, 2))
            f = f[:, None] if f.ndim == 1 else f
            if f.shape[0] != x.shape[0]:
                raise InvalidInputError(
                    f"signals[{j}] has {f.shape[0]} samples, phases[{j}] {x.shape[0]}"
                )
            if fs and f.shape[1] != fs[0].shape[1]:
                raise InvalidInputError(
                    f"signals[{j}] has {f.shape[1]} components, signals[0] {fs[0].shape[1]}"
                )
            xs.append(x)
            fs.append(f)
        x, f = np.concatenate(xs), np.concatenate(fs)
        regularization = positive(regularization, "regularization", allow_zero=True)
        design = self._design(x)
        self.mean_weights = ridge(design, f, regularization)
        resid = (f - design @ self.mean_weights) ** 2
        self.var_weights = ridge(design, resid, regularization)
        return self

    def _phases(self, phase):
        self._require_fitted()
        x = as_array(phase, "phase")
        if np.any((x <= 0.0) | (x > 1.0)):
            bad = float(x[(x <= 0.0) | (x > 1.0)].flat[0])
            raise InvalidInputError(f"phase must lie in (0, 1], got {bad!r}")
        return x

    def mean(self, phase) -> np.ndarray:
        """Expected signal at ``phase`` (in (0, 1], shape (...)): shape (..., S)."""
        return self._design(self._phases(phase)) @ self.mean_weights

    def std(self, phase) -> np.ndarray:
        """Standard deviation at ``phase`` (in (0, 1], shape (...)): shape (..., S)."""
        design = self._design(self._phases(phase))
        return np.sqrt(np.maximum(design @ self.var_weights, 0.0))

    def is_anomalous(self, phase, signal, n_std: float = 3.0) -> bool:
        """True if ``signal`` (shape (..., S), finite) leaves the band ``mean +- n_std * std``
        at ``phase`` (in (0, 1])."""
        x = self._phases(phase)
        sig = as_array(signal, "signal")
        n_sig = self.mean_weights.shape[1]
        if sig.ndim == 0 and n_sig == 1:
            sig = sig.reshape(1)
        if sig.shape[-1:] != (n_sig,):
            raise InvalidInputError(
                f"signal must have {n_sig} components (the fitted signals'), got shape {sig.shape}"
            )
        n_std = positive(n_std, "n_std", allow_zero=True)
        design = self._design(x)
        dev = np.abs(sig - design @ self.mean_weights)
        std = np.sqrt(np.maximum(design @ self.var_weights, 0.0))
        return bool(np.any(dev > n_std * np.maximum(std, 1e-12)))


def _expected_value(expected, phase, shape):
    """``F_des`` of the force couplings at the runner's phase, shape ``shape``."""
    if expected is None:
        return np.zeros(shape)
    if type(expected) is ExpectedSignal:  # the runner's phase: no checks needed
        value = expected._mean_at(phase)
    elif callable(getattr(expected, "mean", None)):  # SkillMemory and other models
        value = np.asarray(expected.mean(phase), dtype=float)
    else:
        value = as_array(expected, "expected")
    if value.shape != shape:
        raise InvalidInputError(
            f"expected has {value.shape[0] if value.ndim == 1 else value.shape} "
            f"components, the measured force {shape[0]}"
        )
    return value


class ForceFeedback(Coupling):
    """Sensory feedback ``zeta = K1 J^T K2 (F - F_des)`` (Pastor et al. 2009, seed 000 2.5.2).

    ``F`` is the measured wrench, passed as ``runner.step(dt, force=F)``; ``F_des`` the wrench
    expected at the current phase (an :class:`ExpectedSignal`, a constant, or zero). The term
    makes the movement yield in the direction of ``F - F_des``.

    Parameters
    ----------
    k1 : float or array_like, shape (D, D)
    k2 : float or array_like, shape (S, S)
    jacobian : array_like, shape (S, D), or callable y -> (S, D), optional
        Maps DMP-space velocities to the sensor's space (identity when absent).
    expected : ExpectedSignal or array_like, shape (S,), optional
    """

    reads = ("force",)

    def __init__(self, k1=1.0, k2=1.0, *, jacobian=None, expected=None):
        self.k1 = as_array(k1, "k1")
        self.k2 = as_array(k2, "k2")
        self.jacobian = (
            jacobian
            if callable(jacobian) or jacobian is None
            else as_array(jacobian, "jacobian", ndim=2)
        )
        self.expected = expected

    def _expected(self, ctx, shape):
        return _expected_value(self.expected, ctx.phase, shape)

    def check(self, n_dims: int) -> None:
        """The gains' shapes must fit the DMP's ``n_dims`` (and, without a jacobian, the
        sensor's components must be the DMP's dimensions)."""
        if self.k1.ndim == 2 and self.k1.shape != (n_dims, n_dims):
            raise InvalidInputError(
                f"k1 must be a scalar or have shape ({n_dims}, {n_dims}) for this "
                f"{n_dims}-D DMP, got {self.k1.shape}"
            )
        if self.jacobian is None and self.k2.ndim == 2 and self.k2.shape != (n_dims, n_dims):
            raise InvalidInputError(
                f"k2 must be a scalar or have shape ({n_dims}, {n_dims}) without a jacobian "
                f"(the force has the DMP's {n_dims} components), got {self.k2.shape}"
            )
        if self.jacobian is not None and not callable(self.jacobian):
            if self.jacobian.shape[1] != n_dims:
                raise InvalidInputError(
                    f"jacobian must have {n_dims} columns (the DMP's dimensions), got "
                    f"shape {self.jacobian.shape}"
                )

    def acceleration(self, ctx: Context):
        force = ctx.measurements.get("force")
        if force is None:
            return None
        force = as_array(force, "force", ndim=1)
        err = force - self._expected(ctx, force.shape)
        if self.k2.ndim == 2 and self.k2.shape != (err.shape[0],) * 2:
            raise InvalidInputError(
                f"k2 has shape {self.k2.shape}, the force {err.shape[0]} components"
            )
        err = self.k2 @ err if self.k2.ndim == 2 else self.k2 * err
        jac = self.jacobian(ctx.y) if callable(self.jacobian) else self.jacobian
        if jac is not None:
            jac = as_array(jac, "jacobian", ndim=2)
            if jac.shape != (err.shape[0], ctx.y.shape[0]):
                raise InvalidInputError(
                    f"jacobian must have shape ({err.shape[0]}, {ctx.y.shape[0]}), got {jac.shape}"
                )
            err = jac.T @ err
        elif err.shape != ctx.y.shape:
            raise InvalidInputError(
                f"force has {err.shape[0]} components; give a jacobian to map it to the DMP's {ctx.y.shape[0]} dimensions"
            )
        return self.k1 @ err if self.k1.ndim == 2 else self.k1 * err


def _indices(value, name):
    """A tuple of distinct non-negative integers."""
    if isinstance(value, str | bytes) or not hasattr(value, "__iter__"):
        raise InvalidInputError(f"{name} must be a sequence of integers, got {value!r}")
    out = []
    for i in value:
        if isinstance(i, bool) or not isinstance(i, numbers.Integral) or i < 0:
            raise InvalidInputError(f"{name} must hold non-negative integers, got {i!r}")
        out.append(int(i))
    if len(set(out)) != len(out):
        raise InvalidInputError(f"{name} has repeated indices: {out}")
    return tuple(out)


class ForceSlowdown(Coupling):
    """Slow the phase on force error with a dead band (Abu-Dakka et al. 2015, seed 003).

    ``tau x' = -alpha_x x / (1 + alpha_p |e|)``, ``e = F - F_des`` set to zero while every
    position component is below ``max_force`` and every orientation component (indices
    ``torque_indices``) below ``max_torque``.

    Parameters
    ----------
    gain : float
        ``alpha_p``.
    max_force, max_torque : float
        Dead band.
    expected : ExpectedSignal or array_like, optional
    torque_indices : sequence of int, default () (all components are forces)
        Non-negative indices of the torque components of the measured force (each below its
        length, checked at the first force).
    """

    reads = ("force",)

    def __init__(
        self, gain=1.0, *, max_force=0.0, max_torque=0.0, expected=None, torque_indices=()
    ):
        self.gain = positive(gain, "gain", allow_zero=True)
        self.max_force = positive(max_force, "max_force", allow_zero=True)
        self.max_torque = positive(max_torque, "max_torque", allow_zero=True)
        self.expected = expected
        self.torque_indices = _indices(torque_indices, "torque_indices")
        self._mask = None

    def phase_rate(self, ctx: Context) -> float:
        force = ctx.measurements.get("force")
        if force is None:
            return 1.0
        force = as_array(force, "force", ndim=1)
        if self.expected is not None:
            force = force - _expected_value(self.expected, ctx.phase, force.shape)
        mask = self._mask
        if mask is None or mask.shape[0] != force.shape[0]:
            if self.torque_indices and max(self.torque_indices) >= force.shape[0]:
                raise InvalidInputError(
                    f"torque_indices {list(self.torque_indices)} do not fit a force of "
                    f"{force.shape[0]} components"
                )
            mask = np.zeros(force.shape[0], dtype=bool)
            mask[list(self.torque_indices)] = True
            self._mask = mask
        f_part, t_part = np.abs(force[~mask]), np.abs(force[mask])
        inside = (f_part.size == 0 or f_part.max() < self.max_force) and (
            t_part.size == 0 or t_part.max() < self.max_torque
        )
        if inside:
            return 1.0
        return 1.0 / (1.0 + self.gain * float(np.linalg.norm(force)))

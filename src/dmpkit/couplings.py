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
"""

from __future__ import annotations

import math

import numpy as np

from ._checks import as_array, positive
from .errors import InvalidInputError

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
    """Base class of coupling terms; override :meth:`acceleration` and/or :meth:`phase_rate`."""

    def acceleration(self, ctx: Context):
        """Term added to ``tau z'``, shape (D,), or None for none."""
        return None

    def phase_rate(self, ctx: Context) -> float:
        """Factor in (0, 1] on the phase speed (1: no slow-down)."""
        return 1.0

    def check(self, n_dims: int) -> None:
        """Raise InvalidInputError if the coupling cannot act on ``n_dims`` dimensions."""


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


class _Obstacles(Coupling):
    """Shared handling of obstacle positions (movable) and radii."""

    _trusted = True  # returns finite (D,) arrays by construction

    def __init__(self, obstacles, radius=0.0):
        pts = _points(obstacles, "obstacles")
        self._obstacles = pts
        self.radius = radius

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
        self._lists = list(zip(self._obstacles.tolist(), self._radius.tolist(), strict=True))

    def check(self, n_dims: int) -> None:
        if self._obstacles.shape[1] != n_dims:
            raise InvalidInputError(
                f"obstacles have {self._obstacles.shape[1]} dimensions, the DMP has {n_dims}"
            )


class ObstacleAvoidance(_Obstacles):
    """Steering-angle obstacle avoidance (Hoffmann et al. 2009; Pastor et al. 2009, Eq. 6).

    ``p(y, v) = sum_j gamma * R_j v * phi_j * exp(-beta * phi_j) * s_j``, where
    ``phi_j = arccos((o_j - y)^T v / (|o_j - y| |v|))`` is the angle between the velocity and the
    direction to obstacle ``j``, ``R_j`` rotates by +90 degrees about ``(o_j - y) x v`` (so
    ``R_j v`` turns the velocity away from the obstacle; in 2-D the rotation in the plane), and
    ``s_j`` is a distance factor: 1 in the original formulation (``distance_scale=None``), or
    ``exp(-max(|o_j - y| - r_j, 0) / distance_scale)`` so that a sphere of radius ``r_j`` acts
    only nearby.

    The term vanishes when the velocity points exactly at an obstacle (``phi = 0``): an obstacle
    lying exactly on a straight path is not avoided (any offset or curvature breaks the tie).
    The term scales with the speed, so its effect does not depend on the units of position.

    Parameters
    ----------
    obstacles : array_like, shape (M, D) or (D,), D = 2 or 3
    radius : float or array_like, shape (M,), default 0 (point obstacles)
    gamma : float, default 1000
    beta : float, default 20 / pi
    distance_scale : float, optional
        Length over which the term fades with the distance to the obstacle's surface; about
        0.1-0.2 of the movement's extent keeps the avoidance local (with ``gamma`` around 1e4).
    """

    def __init__(
        self, obstacles, radius=0.0, *, gamma=1000.0, beta=20.0 / math.pi, distance_scale=None
    ):
        super().__init__(obstacles, radius)
        self.gamma = positive(gamma, "gamma", allow_zero=True)
        self.beta = positive(beta, "beta", allow_zero=True)
        self.distance_scale = (
            None if distance_scale is None else positive(distance_scale, "distance_scale")
        )

    def acceleration(self, ctx: Context):
        return self._fast(ctx.y, ctx.yd, ctx.duration)

    def _fast(self, y, yd, tau):
        """The term from position and velocity arrays (the runner's shortcut, no Context)."""
        if self._obstacles.shape[0] <= 4:
            return self._few(y.tolist(), [tau * v for v in yd.tolist()])
        return steering_term(
            y, tau * yd, self._obstacles, self.radius, self.gamma, self.beta, self.distance_scale
        )

    def _few(self, y, v):
        """The same term in plain floats: a control step on 2-3 numbers gains nothing from
        numpy's per-call overhead."""
        gamma, beta, scale = self.gamma, self.beta, self.distance_scale
        if len(y) == 2:
            vx, vy = v
            speed = math.sqrt(vx * vx + vy * vy)
            ax = ay = 0.0
            if speed > 1e-12:
                for (ox, oy), radius in self._lists:
                    dx, dy = ox - y[0], oy - y[1]
                    dist = math.sqrt(dx * dx + dy * dy)
                    if dist < 1e-12:
                        continue
                    cos = (dx * vx + dy * vy) / (dist * speed)
                    phi = math.acos(-1.0 if cos < -1.0 else 1.0 if cos > 1.0 else cos)
                    gain = gamma * phi * math.exp(-beta * phi)
                    if scale is not None:
                        gain *= math.exp(-max(dist - radius, 0.0) / scale)
                    if dx * vy - dy * vx < 0:
                        gain = -gain
                    ax -= gain * vy
                    ay += gain * vx
            return np.array((ax, ay))
        vx, vy, vz = v
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        out = [0.0, 0.0, 0.0]
        if speed > 1e-12:
            for (ox, oy, oz), radius in self._lists:
                dx, dy, dz = ox - y[0], oy - y[1], oz - y[2]
                dist = math.sqrt(dx * dx + dy * dy + dz * dz)
                if dist < 1e-12:
                    continue
                cos = (dx * vx + dy * vy + dz * vz) / (dist * speed)
                phi = math.acos(-1.0 if cos < -1.0 else 1.0 if cos > 1.0 else cos)
                gain = gamma * phi * math.exp(-beta * phi)
                if scale is not None:
                    gain *= math.exp(-max(dist - radius, 0.0) / scale)
                rx, ry, rz = dy * vz - dz * vy, dz * vx - dx * vz, dx * vy - dy * vx
                rn = math.sqrt(rx * rx + ry * ry + rz * rz)
                if rn < 1e-12:
                    continue
                gain /= rn  # R v = (r / |r|) x v for v perpendicular to r
                out[0] += gain * (ry * vz - rz * vy)
                out[1] += gain * (rz * vx - rx * vz)
                out[2] += gain * (rx * vy - ry * vx)
        return np.array(out)


def steering_term(y, v, obstacles, radius, gamma, beta, distance_scale=None):
    """Vectorized steering-angle term for positions ``y`` (..., D) and velocities ``v``.

    Returns the sum over the obstacles (M, D), shape (..., D).
    """
    diff = obstacles - y[..., None, :]  # (..., M, D) from y to each obstacle
    dist = np.sqrt(np.sum(diff * diff, axis=-1))  # (..., M)
    speed = np.sqrt(np.sum(v * v, axis=-1))[..., None]  # (..., 1)
    denom = dist * speed
    safe = denom > 1e-12
    cos = np.where(safe, np.sum(diff * v[..., None, :], axis=-1) / np.where(safe, denom, 1.0), 1.0)
    phi = np.arccos(np.clip(cos, -1.0, 1.0))  # (..., M)
    if y.shape[-1] == 2:
        # rotation by +-90 degrees in the plane, away from the obstacle
        cross = diff[..., 0] * v[..., None, 1] - diff[..., 1] * v[..., None, 0]  # (..., M)
        sign = np.where(cross >= 0, 1.0, -1.0)
        # r = diff x v is (0, 0, cross); rotating v by +90 degrees about it: sign (-v_y, v_x)
        turned = np.stack([-sign * v[..., None, 1], sign * v[..., None, 0]], axis=-1)  # (..., M, 2)
    else:
        r = np.cross(diff, v[..., None, :])  # (..., M, 3)
        rn = np.sqrt(np.sum(r * r, axis=-1, keepdims=True))
        axis = np.where(rn > 1e-12, r / np.where(rn > 1e-12, rn, 1.0), 0.0)
        turned = np.cross(axis, v[..., None, :])  # R v for v perpendicular to the axis
    gain = gamma * phi * np.exp(-beta * phi) * safe
    if distance_scale is not None:
        gain = gain * np.exp(-np.maximum(dist - radius, 0.0) / distance_scale)
    return np.sum(gain[..., None] * turned, axis=-2)


class PotentialField(_Obstacles):
    """Dynamic potential field (Park, Hoffmann, Pastor, Schaal 2008).

    ``U = lambda (-cos theta)^beta |v| / p`` for ``theta`` in (pi/2, pi] (moving towards the
    obstacle), else 0, with ``p = |y - o| - r`` the distance to the obstacle's surface and
    ``cos theta = v^T (y - o) / (|v| |y - o|)``. The coupling is ``-grad_y U``:

        lambda |v| (-c)^(beta-1) / p^2 * [beta v/|v| - (beta + 1) c (y - o)/|y - o|]

    (for a point obstacle; with a radius the ``1/p`` factor uses the surface distance).

    ``lambda`` carries units of length squared: if positions are scaled by ``s`` the same
    behaviour needs ``lambda * s^2``. About ``0.2-0.3 * extent^2`` clears obstacles on the path
    by a few per cent of the movement's extent.

    Parameters
    ----------
    obstacles : array_like, shape (M, D) or (D,)
    radius : float or array_like, default 0
    strength : float, default 1 (``lambda``)
    beta : float, default 2
    """

    def __init__(self, obstacles, radius=0.0, *, strength=1.0, beta=2.0):
        super().__init__(obstacles, radius)
        self.strength = positive(strength, "strength", allow_zero=True)
        self.beta = positive(beta, "beta")

    def acceleration(self, ctx: Context):
        y, v = ctx.y, ctx.z
        d = y - self._obstacles  # (M, D) from each obstacle to y
        centre = np.sqrt(np.sum(d * d, axis=-1))  # (M,)
        p = np.maximum(centre - self.radius, 1e-9)  # distance to the surface
        speed = math.sqrt(float(v @ v))
        if speed < 1e-12:
            return None
        unit_d = d / np.maximum(centre, 1e-12)[:, None]
        c = unit_d @ v / speed  # cos theta, (M,)
        active = c < 0
        if not np.any(active):
            return None
        mc = np.where(active, -c, 0.0)
        # -grad U with U = lam (-c)^b |v| / p, grad c = (v/|v| - c d/|d|) / |d|
        term_c = self.beta * mc ** (self.beta - 1) * speed / (p * np.maximum(centre, 1e-12))
        term_p = mc**self.beta * speed / p**2
        grad_c = (v / speed)[None, :] - c[:, None] * unit_d  # (M, D), times 1/|d| in term_c
        # grad U = lam [ b (-c)^(b-1) (-grad c) |v|/p + (-c)^b |v| (-1/p^2) unit_d ]
        grad_u = -term_c[:, None] * grad_c - term_p[:, None] * unit_d
        return -self.strength * np.sum(np.where(active[:, None], grad_u, 0.0), axis=0)


class ExpectedSignal:
    """A signal's mean and variance as functions of the phase (Pastor et al. 2013, seed 000).

    Fitted from sensor traces recorded over several executions against their phase; used as
    the expected wrench ``F_des`` of :class:`ForceFeedback` and to flag failures (a measurement
    outside ``mean +- n_std * std``). The mean and variance are ridge regressions on the same
    normalized Gaussian basis as the DMP's forcing term (without the factor ``x``).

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

    def _design(self, phase):
        x = np.asarray(phase, dtype=float)
        return self.basis.features(x) / np.maximum(x, 1e-300)[..., None]  # normalized psi

    def fit(self, phases, signals, regularization: float = 1e-8) -> ExpectedSignal:
        """Fit from ``phases`` (list of (T_j,)) and ``signals`` (list of (T_j, S))."""
        from .regression import ridge

        if isinstance(phases, np.ndarray):
            phases, signals = [phases], [signals]
        x = np.concatenate([as_array(p, "phases", ndim=1) for p in phases])
        f = np.concatenate([np.atleast_2d(as_array(s, "signals").T).T for s in signals])
        if f.shape[0] != x.shape[0]:
            raise InvalidInputError("phases and signals must have the same number of samples")
        design = self._design(x)
        self.mean_weights = ridge(design, f, regularization)
        resid = (f - design @ self.mean_weights) ** 2
        self.var_weights = ridge(design, resid, regularization)
        return self

    def mean(self, phase) -> np.ndarray:
        return self._design(phase) @ self.mean_weights

    def std(self, phase) -> np.ndarray:
        return np.sqrt(np.maximum(self._design(phase) @ self.var_weights, 0.0))

    def is_anomalous(self, phase, signal, n_std: float = 3.0) -> bool:
        """True if ``signal`` leaves the band ``mean +- n_std * std`` at ``phase``."""
        dev = np.abs(np.asarray(signal, dtype=float) - self.mean(phase))
        return bool(np.any(dev > n_std * np.maximum(self.std(phase), 1e-12)))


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
        if self.expected is None:
            return np.zeros(shape)
        if isinstance(self.expected, ExpectedSignal):
            return self.expected.mean(ctx.phase)
        return as_array(self.expected, "expected")

    def acceleration(self, ctx: Context):
        force = ctx.measurements.get("force")
        if force is None:
            return None
        force = as_array(force, "force", ndim=1)
        err = force - self._expected(ctx, force.shape)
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
    """

    def __init__(
        self, gain=1.0, *, max_force=0.0, max_torque=0.0, expected=None, torque_indices=()
    ):
        self.gain = positive(gain, "gain", allow_zero=True)
        self.max_force = positive(max_force, "max_force", allow_zero=True)
        self.max_torque = positive(max_torque, "max_torque", allow_zero=True)
        self.expected = expected
        self.torque_indices = tuple(int(i) for i in torque_indices)

    def phase_rate(self, ctx: Context) -> float:
        force = ctx.measurements.get("force")
        if force is None:
            return 1.0
        force = as_array(force, "force", ndim=1)
        if isinstance(self.expected, ExpectedSignal):
            force = force - self.expected.mean(ctx.phase)
        elif self.expected is not None:
            force = force - as_array(self.expected, "expected")
        mask = np.zeros(force.shape[0], dtype=bool)
        mask[list(self.torque_indices)] = True
        f_part, t_part = np.abs(force[~mask]), np.abs(force[mask])
        inside = (f_part.size == 0 or f_part.max() < self.max_force) and (
            t_part.size == 0 or t_part.max() < self.max_torque
        )
        if inside:
            return 1.0
        return 1.0 / (1.0 + self.gain * float(np.linalg.norm(force)))

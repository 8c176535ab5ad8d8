"""The orientation DMP of Ude, Nemec, Petric and Morimoto (2014, ICRA), for quaternions.

In normalized time ``theta = t / tau``, with ``eta = tau omega`` (world-frame angular
velocity) and ``Log`` the rotation vector (``= 2 log`` of the paper):

    d eta / d theta = K Log(g conj(q)) - D eta + f(x),     dq / d theta = 1/2 eta * q,
    dx / d theta = -alpha_x x

``K = alpha beta``, ``D = alpha``, ``f(x) = b(x) @ w`` as in :mod:`dmpkit.basis`. The attractor is
nonlinear in ``q``, so there is no exact propagator: each interval of the requested time grid
(or each control step) is split into equal steps of at most :data:`MAX_STEP` normalized time,
each a second-order midpoint step on the exponential map, which keeps ``|q| = 1`` and the
rollout and the runner on the same path. The weights are fitted by ridge regression on the
forcing target computed from the demonstration's exact tangent derivatives.

:class:`UdeRunner` steps it online with a geodesic goal filter, phase stopping on the angle
to the measured orientation with temporal coupling and a pull towards the measured
orientation, as the core :class:`~dmpkit.runner.Runner` does for positions (see its module
notes: one slow-down factor for the phase and the transformation system, Karlsson et al. 2017).
"""

from __future__ import annotations

import math

import numpy as np

from . import regression
from ._checks import as_array, seconds
from .errors import InvalidInputError
from .runner import State, feedback_gains, recovery, steps_until
from .spaces import (
    MEASURED_QUATERNION_TOLERANCE,
    SO3,
    UNIT_TOLERANCE,
    ManifoldTrajectory,
    _matrix_quaternion,
    _quat_matrix_floats,
    as_quaternion,
    left_jacobian,
    left_jacobian_rate,
    make_sign_continuous,
    quat_conjugate,
    quat_exp,
    quat_log,
    quat_multiply,
    validate_measured,
)
from .spaces import quat_log_of_product as _log_of_product

__all__ = ["MAX_STEP", "UdeRunner", "fit_ude", "integrate"]

#: largest integration step in normalized time
MAX_STEP = 2e-3


def fit_ude(inner, demos, tangents) -> None:
    """Ridge regression on Ude's forcing target; sets the weights and defaults of ``inner``.

    ``f = tau^2 omega' - (K Log(g conj(q)) - D tau omega)`` with ``Log(g conj(q)) = -r`` for the
    tangent coordinates ``r = Log(q conj(g))``, ``omega = J_l(r) r'`` and
    ``omega' = J_l(r) r'' + (d/dt J_l(r)) r'``.
    """
    basis = inner.basis
    k, d = inner.stiffness, inner.damping
    rows, targets = [], []
    for (t, _points), tan in zip(demos, tangents, strict=True):
        tau = tan.duration
        r, rd, rdd = tan.y, tan.yd, tan.ydd
        jac = left_jacobian(r)
        omega = np.einsum("tij,tj->ti", jac, rd)
        omega_dot = np.einsum("tij,tj->ti", jac, rdd) + np.einsum(
            "tij,tj->ti", left_jacobian_rate(r, rd), rd
        )
        targets.append(tau**2 * omega_dot - (k * (-r) - d * tau * omega))
        rows.append(basis.features(basis.phase.value((t - t[0]) / tau)))
    inner._weights = regression.ridge(
        np.concatenate(rows), np.concatenate(targets), inner.regularization
    )
    inner.start = tangents[0].y[0]
    inner.goal = np.zeros(3)
    inner.start_velocity = tangents[0].start_velocity
    inner.duration = float(np.mean([tn.duration for tn in tangents]))
    inner.dt = float(np.mean([tn.sample_time for tn in tangents]))
    inner.extent = float(max(tn.extent for tn in tangents))


class _System:
    """The right-hand side ``d eta / d theta`` for a batch of weights, goal fixed per call."""

    def __init__(self, inner, weights):
        self.basis = inner.basis
        self.k, self.d = inner.stiffness, inner.damping
        self.alpha_x = inner.alpha_phase
        self.weights = weights  # (..., N, 3)

    def rate(self, q, eta, x, g):
        """``K Log(g conj(q)) - D eta + f(x)``: shape of ``eta`` (..., 3)."""
        f = np.einsum("n,...nd->...d", self.basis.features(x), self.weights)
        return self.k * quat_log(quat_multiply(g, quat_conjugate(q))) - self.d * eta + f


def _substeps(span: float) -> tuple[int, float]:
    """Equal integration steps of at most :data:`MAX_STEP` covering ``span``: (count, length)."""
    n_sub = max(1, math.ceil(span / MAX_STEP - 1e-9))
    return n_sub, span / n_sub


def _step_phases(x: float, n_sub: int, rate: float, h: float) -> tuple[list, float]:
    """The phase at the start and the middle of each of ``n_sub`` steps of length ``h`` from
    ``x`` decaying at ``rate``, and the phase after them."""
    full, half = math.exp(-rate * h), math.exp(-0.5 * rate * h)
    phases = []
    for _ in range(n_sub):
        phases += (x, x * half)
        x *= full
    return phases, x


def _advance(system, q, eta, x, g, h, half, full):
    """One midpoint step of length ``h`` for a batch (normalized time); ``half`` and ``full``
    are the phase factors over half and the whole step. Returns ``q, eta, x`` after it."""
    k1 = system.rate(q, eta, x, g)
    e_half = eta + 0.5 * h * k1
    q_half = quat_multiply(quat_exp(0.5 * h * eta), q)
    k2 = system.rate(q_half, e_half, x * half, g)
    q = quat_multiply(quat_exp(h * e_half), q)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return q, eta + h * k2, x * full


def _exp_times(rx, ry, rz, q):
    """``Exp(r) q`` of a rotation vector and a quaternion tuple: 4 floats."""
    t2 = rx * rx + ry * ry + rz * rz
    t = math.sqrt(t2)
    k = math.sin(0.5 * t) / t if t > 1e-8 else 0.5 - t2 / 48
    aw, ax, ay, az = math.cos(0.5 * t), k * rx, k * ry, k * rz
    qw, qx, qy, qz = q
    return (
        aw * qw - ax * qx - ay * qy - az * qz,
        aw * qx + ax * qw + ay * qz - az * qy,
        aw * qy - ax * qz + ay * qw + az * qx,
        aw * qz + ax * qy - ay * qx + az * qw,
    )


def _advance_floats(q, eta, g, h, f1, f2, pull, k, d):
    """:func:`_advance` for one trajectory in plain floats, the forcing at the step's start
    (``f1``) and middle (``f2``) given. Returns ``q, eta`` (tuples)."""
    e0, e1, e2 = eta
    l0, l1, l2 = _log_of_product(g, q)
    hh = 0.5 * h
    m0 = e0 + hh * (k * l0 - d * e0 + f1[0])
    m1 = e1 + hh * (k * l1 - d * e1 + f1[1])
    m2 = e2 + hh * (k * l2 - d * e2 + f1[2])
    p0, p1, p2 = pull
    q_half = _exp_times(hh * (e0 + p0), hh * (e1 + p1), hh * (e2 + p2), q)
    l0, l1, l2 = _log_of_product(g, q_half)
    eta = (
        e0 + h * (k * l0 - d * m0 + f2[0]),
        e1 + h * (k * l1 - d * m1 + f2[1]),
        e2 + h * (k * l2 - d * m2 + f2[2]),
    )
    qw, qx, qy, qz = _exp_times(h * (m0 + p0), h * (m1 + p1), h * (m2 + p2), q)
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    return (qw / n, qx / n, qy / n, qz / n), eta


def _integrate_single(system, q0, eta0, g, theta):
    """:func:`integrate` for one weight set (N, 3): the forcing at every phase the steps need
    is evaluated in one product, the steps run on plain floats."""
    alpha_x = system.alpha_x
    plan = []  # (n_sub, h) per grid point
    phases = []  # per interval: start and middle of each step; then the grid point
    th = 0.0
    for target in theta:
        span = float(target) - th
        if span > 1e-15:
            n_sub, h = _substeps(span)
            phases += _step_phases(math.exp(-alpha_x * th), n_sub, alpha_x, h)[0]
            th = float(target)
        else:
            n_sub, h = 0, 0.0
        plan.append((n_sub, h))
        phases.append(math.exp(-alpha_x * th))
    forcing = (system.basis.features(np.array(phases)) @ system.weights).tolist()
    k, d = system.k, system.d
    q, eta, gq = tuple(q0.tolist()), tuple(np.asarray(eta0, float).tolist()), tuple(g.tolist())
    zero = (0.0, 0.0, 0.0)
    qs, etas, rates = [], [], []
    j = 0
    for n_sub, h in plan:
        for _ in range(n_sub):
            q, eta = _advance_floats(q, eta, gq, h, forcing[j], forcing[j + 1], zero, k, d)
            j += 2
        f = forcing[j]
        j += 1
        lg = _log_of_product(gq, q)
        qs.append(q)
        etas.append(eta)
        rates.append([k * lg[i] - d * eta[i] + f[i] for i in range(3)])
    return make_sign_continuous(np.array(qs)), np.array(etas), np.array(rates)


def integrate(inner, weights, q0, eta0, g, theta):
    """Open-loop integration on a grid of normalized times.

    Parameters
    ----------
    inner : DMP
        The tangent-space DMP holding gains, basis and phase.
    weights : ndarray, shape (..., N, 3)
    q0, g : ndarray, shape (4,)
        Start and goal quaternions ``(w, x, y, z)``.
    eta0 : ndarray, shape (3,)
        ``tau omega`` at the start.
    theta : ndarray, shape (T,)
        Non-decreasing normalized times from 0.

    Returns
    -------
    q : ndarray, shape (..., T, 4)
    eta, deta : ndarray, shape (..., T, 3)
        ``tau omega`` and its derivative ``d eta / d theta``.
    """
    system = _System(inner, weights)
    if weights.ndim == 2:
        return _integrate_single(system, np.asarray(q0, float), eta0, np.asarray(g, float), theta)
    batch = weights.shape[:-2]
    q = np.broadcast_to(q0, batch + (4,)).astype(float)
    eta = np.broadcast_to(eta0, batch + (3,)).astype(float)
    alpha_x = system.alpha_x
    qs = np.empty(batch + (theta.size, 4))
    etas = np.empty(batch + (theta.size, 3))
    rates = np.empty(batch + (theta.size, 3))
    th = 0.0
    x = 1.0
    for i, target in enumerate(theta):
        span = target - th
        if span > 1e-15:
            n_sub, h = _substeps(span)
            half, full = math.exp(-0.5 * alpha_x * h), math.exp(-alpha_x * h)
            for _ in range(n_sub):
                q, eta, x = _advance(system, q, eta, x, g, h, half, full)
            th = float(target)
            x = math.exp(-alpha_x * th)  # no drift of the phase over long rollouts
        qs[..., i, :] = q
        etas[..., i, :] = eta
        rates[..., i, :] = system.rate(q, eta, x, g)
    return make_sign_continuous(qs), etas, rates


class UdeRunner:
    """Closed-loop stepping of a ``formulation="ude"`` :class:`~dmpkit.manifold.ManifoldDMP`.

    Each step integrates the system over ``dt`` with the same midpoint steps as the rollout, so
    on the rollout's grid the two agree to rounding. Setting ``goal`` moves the goal along the
    geodesic, ``Log(g_{k+1} conj(g*)) = exp(-alpha_g dt / tau) Log(g_k conj(g*))``. Passing the
    measured orientation ``y`` to :meth:`step` slows the whole system (temporal coupling, as
    :class:`~dmpkit.runner.Runner`): with ``t' = t / tau``, ``e = Log(q_meas conj(q))``,

        dx/dt' = -s alpha_x x,     deta/dt' = s (K Log(g conj(q)) - D eta + f(x)),
        dq/dt' = 1/2 (s eta + alpha_py e) * q,
        s = 1 / (1 + alpha_px |e - sigma|^2),     dsigma/dt' = -alpha_py e - lambda sigma,

    ``sigma`` the rotation the pull has taken off the command (a world-frame rotation vector),
    forgotten at the rate ``lambda``; ``e`` and ``s`` are held over each step. A held robot
    stops the phase and keeps the command with it; after release the movement resumes
    smoothly. The commanded angular velocity is ``(s eta + alpha_py e) / tau``.

    Parameters
    ----------
    dmp : ManifoldDMP
    start, goal : quaternion (4,) or rotation matrix (3, 3), optional
    duration : float, optional
    start_velocity : ndarray, shape (3,), optional
        Angular velocity (world frame).
    phase_stop_gain : float, optional
        ``alpha_px`` in 1/rad^2. Default ``1e4 / extent^2`` (extent: the demonstration's
        largest range of rotation-vector coordinates).
    position_gain : float, default ``dmp.alpha``
        ``alpha_py``; 0 disables the pull. Limited per step to ``alpha_py dt / tau <= 1``.
    recovery_rate : float, default 2
        ``lambda`` (per duration), as for :class:`~dmpkit.runner.Runner`.
    """

    def __init__(
        self,
        dmp,
        start=None,
        goal=None,
        duration=None,
        *,
        start_velocity=None,
        phase_stop_gain: float | None = None,
        position_gain: float | None = None,
        recovery_rate: float | None = None,
    ):
        self.dmp = dmp
        self.space = dmp.space
        self._so3 = isinstance(dmp.space, SO3)
        inner = dmp._inner
        self.duration = dmp.duration if duration is None else seconds(duration, "duration")
        start = dmp.start if start is None else dmp._point(start, "start")
        goal = dmp.goal if goal is None else dmp._point(goal, "goal")
        if start_velocity is None:
            v0 = dmp.start_velocity * (dmp.duration / self.duration)
        else:
            v0 = as_array(start_velocity, "start_velocity")
            if v0.shape != (3,):
                raise InvalidInputError(f"start_velocity must have shape (3,), got {v0.shape}")
        self.phase_stop_gain, self.position_gain = feedback_gains(
            max(inner.extent, 1e-12), dmp.alpha, phase_stop_gain, position_gain
        )
        self.recovery_rate = recovery(recovery_rate)
        self._lag = None  # sigma, world-frame rotation vector (None: zero)
        self._slow = 1.0  # s and the pull of the last step (for the commanded velocity)
        self._pull = (0.0, 0.0, 0.0)
        self._system = _System(inner, inner.weights)
        self._q = tuple(as_quaternion(start, self._so3).tolist())  # plain floats: one sample
        self._g = as_quaternion(goal, self._so3)
        self._g_tuple = tuple(self._g.tolist())
        self._g_target = self._g
        self._target_of = self._target_tuple = None  # the target as floats (cached)
        self._eta = tuple((self.duration * np.asarray(v0, dtype=float)).tolist())
        self._x = 1.0
        self._phase_free = True  # never slowed: the phase is exp(-alpha_x theta), as in rollouts
        self._t = 0.0
        self._theta = 0.0
        self._state = self._make_state()

    # -- public -------------------------------------------------------------------------
    @property
    def goal(self):
        return self._point(tuple(self._g_target.tolist()))

    @goal.setter
    def goal(self, value):
        self._g_target = as_quaternion(self.dmp._point(value, "goal"), self._so3)

    @property
    def t(self) -> float:
        return self._t

    @property
    def state(self):
        return self._state

    @property
    def done(self) -> bool:
        """True once ``t >= duration`` and the orientation has converged to the goal (angle
        below 1e-3 of the extent, angular speed below 1e-3 extent / duration)."""
        tol = 1e-3 * max(self.dmp._inner.extent, 1e-12)
        angle = float(
            np.linalg.norm(quat_log(quat_multiply(self._g_target, quat_conjugate(self._q))))
        )
        return (
            self._theta >= 1.0
            and angle <= tol
            and float(np.linalg.norm(self._eta)) <= tol
            and self._g is self._g_target
        )

    def step(self, dt: float, y=None):
        """Advance by ``dt`` seconds; ``y`` (the measured orientation) enables phase stopping
        and the pull towards it. Returns the new :class:`~dmpkit.runner.State`."""
        dt = seconds(dt, "dt")
        h = dt / self.duration
        if self._g is not self._g_target:
            self._move_goal(h)
        slow = 1.0
        pull = scaled = (0.0, 0.0, 0.0)
        if y is not None or self._lag is not None:
            if y is None:  # no measurement: no error, but sigma still slows it down
                e0 = e1 = e2 = 0.0
            else:
                e0, e1, e2 = _log_of_product(self._measured(y), self._q)  # Log(q_meas conj(q))
            l0, l1, l2 = self._lag or (0.0, 0.0, 0.0)
            d0, d1, d2 = e0 - l0, e1 - l1, e2 - l2
            # temporal coupling: the system runs s h of its own time; at least 1e-9 so that
            # the real-time pull can be written as a rate in that time
            slow = max(1.0 / (1.0 + self.phase_stop_gain * (d0 * d0 + d1 * d1 + d2 * d2)), 1e-9)
            gain = min(self.position_gain, 1.0 / h)
            pull = (gain * e0, gain * e1, gain * e2)
            scaled = (pull[0] / slow, pull[1] / slow, pull[2] / slow)
            lam = self.recovery_rate
            keep = math.exp(-lam * h)
            c = -gain * (1.0 - keep) / lam  # sigma' = -alpha_py e - lambda sigma, e held
            lag = (l0 * keep + c * e0, l1 * keep + c * e1, l2 * keep + c * e2)
            forgotten = y is None and self.phase_stop_gain * sum(v * v for v in lag) < 1e-9
            self._lag = None if forgotten else lag
        self._slow, self._pull = slow, pull
        n_sub, sub = _substeps(h)
        alpha_x = self.dmp._inner.alpha_phase
        self._theta += h
        self._phase_free = self._phase_free and slow == 1.0
        own = slow * sub  # the system's own time per integration step
        phases, x = _step_phases(self._x, n_sub, alpha_x, own)
        if self._phase_free:
            x = math.exp(-alpha_x * self._theta)
        phases.append(x)
        system = self._system
        forcing = (system.basis.features(np.array(phases)) @ system.weights).tolist()
        q, eta = self._q, self._eta
        g = self._g_tuple
        for j in range(n_sub):
            q, eta = _advance_floats(
                q, eta, g, own, forcing[2 * j], forcing[2 * j + 1], scaled, system.k, system.d
            )
        if sum(a * b for a, b in zip(q, self._q, strict=True)) < 0:  # keep the sign continuous
            q = tuple(-v for v in q)
        self._q, self._eta, self._x = q, eta, x
        self._t += dt
        self._state = self._make_state(forcing[-1])
        return self._state

    def run(self, dt: float, end_time: float | None = None):
        """Step without feedback until ``end_time`` (default: the duration); returns a
        :class:`~dmpkit.spaces.ManifoldTrajectory` including the initial state."""
        states = steps_until(self, dt, end_time)
        return ManifoldTrajectory(
            np.array([s.t for s in states]),
            np.array([s.y for s in states]),
            np.array([s.yd for s in states]),
            np.array([s.ydd for s in states]),
            self.space,
        )

    # -- internals ----------------------------------------------------------------------
    def _point(self, q):
        return _quat_matrix_floats(q) if self._so3 else np.array(q)

    def _measured(self, y):
        """The measured orientation as a quaternion (4 floats), validated. A float64 point is
        checked in plain floats: a unit quaternion within :data:`~dmpkit.spaces.UNIT_TOLERANCE`
        (taken as it is, as validation returns it) or within
        :data:`~dmpkit.spaces.MEASURED_QUATERNION_TOLERANCE` (sensor data: divided by its
        norm), a rotation matrix orthonormal within 1e-12 (its quaternion by Shepperd's
        method, equal to the validating path's to rounding); anything else goes through
        :func:`~dmpkit.spaces.validate_measured` (normalized or projected within 1e-2,
        refused beyond)."""
        if type(y) is np.ndarray and y.dtype == np.float64:
            if self._so3:
                if y.shape == (3, 3):
                    q = _matrix_quaternion(y.tolist(), 1e-12)
                    if q is not None and all(map(math.isfinite, q)):
                        return q
            elif y.shape == (4,):
                q = y.tolist()
                w, x, v, z = q
                n = math.sqrt(w * w + x * x + v * v + z * z)
                if abs(n - 1.0) <= UNIT_TOLERANCE:
                    return q
                if 1.0 - MEASURED_QUATERNION_TOLERANCE < n < 1.0 + MEASURED_QUATERNION_TOLERANCE:
                    return [w / n, x / n, v / n, z / n]
        return as_quaternion(validate_measured(self.dmp.space, y), self._so3).tolist()

    def _make_state(self, forcing=None):
        """The state; ``forcing`` (3 floats) is ``f`` at the current phase when known."""
        system = self._system
        if forcing is None:
            forcing = (system.basis.features(self._x) @ system.weights).tolist()
        lg = _log_of_product(self._g_tuple, self._q)
        k, d, tau = system.k, system.d, self.duration
        eta, s, p = self._eta, self._slow, self._pull
        acc = s * s / tau**2
        return State(
            self._t,
            self._x,
            self._point(self._q),
            np.array([(s * eta[i] + p[i]) / tau for i in range(3)]),
            np.array([(k * lg[i] - d * eta[i] + forcing[i]) * acc for i in range(3)]),
        )

    def _move_goal(self, h):
        """One step of the geodesic goal filter, ``g_{k+1} = Exp(d Log(g_k conj(g*))) g*``,
        ``d = exp(-alpha_g h)``, in plain floats (:func:`~dmpkit.spaces.quat_log_of_product`
        and :func:`_exp_times`, the formulas of ``quat_log`` and ``quat_exp``)."""
        decay = math.exp(-self.dmp.alpha_goal * h)
        target = self._g_target
        tq = self._target_tuple if self._target_of is target else self._target_floats()
        gx, gy, gz = _log_of_product(self._g_tuple, tq)
        if max(abs(gx), abs(gy), abs(gz)) * decay < 1e-12:
            self._g = target
            self._g_tuple = tq
            return
        q = _exp_times(decay * gx, decay * gy, decay * gz, tq)
        self._g = q  # a new object every step: the goal is moving while it is not g*
        self._g_tuple = q

    def _target_floats(self):
        self._target_tuple = tuple(self._g_target.tolist())
        self._target_of = self._g_target
        return self._target_tuple

"""DMPs that arrive with a given velocity (Muelling, Kober, Kroemer, Peters 2013, IJRR 32(3)).

    tau^2 y'' = alpha (beta (g_m - y) + tau g_m' - tau y') + f(x) + tau^2 g_m''     (Eq. 6)

``g_m(t)`` is the fifth-order polynomial from ``(y0, y0', y0'')`` at ``t = 0`` to ``(g, g', 0)``
at ``t = tau``. With ``eps = y - g_m`` this is the ordinary transformation system with goal 0,
``eps'' = -K eps - D eps' + f`` in normalized time, started at rest at 0 (the polynomial takes
the start state). So ``y = g_m + sum_i w_i G_i(theta)`` with the tabulated responses ``G_i`` of
:mod:`dmpkit.dynamics`, exactly. Past ``t = tau`` the moving goal stops at ``g`` (as in
movement_primitives' DMPWithFinalVelocity) and the system settles there; with ``g' != 0`` the
acceleration therefore jumps by ``D g' / tau`` at ``t = tau``.

The fit constrains ``eps(1) = eps'(1) = 0``, so every rollout, for any goal and final velocity,
arrives at ``g`` with velocity ``g'`` at ``t = tau`` (to rounding).
"""

from __future__ import annotations

import math

import numpy as np

from .dynamics import ResponseTable, linear_map, transition
from .runner import Runner, State

__all__ = ["boundary_basis", "final_velocity_map", "BOUNDARY", "FinalVelocityRunner"]

#: boundary conditions of the moving goal, in the order of the map's columns
BOUNDARY = ("start", "start_velocity", "start_acceleration", "goal", "goal_velocity")

_QUINTIC = np.linalg.inv(
    np.array(
        [
            [1, 0, 0, 0, 0, 0],
            [0, 1, 0, 0, 0, 0],
            [0, 0, 2, 0, 0, 0],
            [1, 1, 1, 1, 1, 1],
            [0, 1, 2, 3, 4, 5],
            [0, 0, 2, 6, 12, 20],
        ],
        dtype=float,
    )
)  # monomial coefficients of the quintic in s = t / tau from (p0, p0', p0'', p1, p1', p1'')


def boundary_basis(s: np.ndarray, duration: float) -> np.ndarray:
    """Position, velocity and acceleration of ``g_m`` per boundary condition.

    Parameters
    ----------
    s : ndarray, shape (T,), in [0, 1]
        Normalized time ``t / tau``.
    duration : float

    Returns
    -------
    ndarray, shape (3, T, 5)
        ``[k, :, j]`` is derivative ``k`` of ``g_m`` for a unit value of ``BOUNDARY[j]``.
    """
    powers = np.arange(6)
    mono = s[:, None] ** powers  # (T, 6)
    d1 = np.zeros_like(mono)
    d1[:, 1:] = powers[1:] * s[:, None] ** (powers[1:] - 1)
    d2 = np.zeros_like(mono)
    d2[:, 2:] = powers[2:] * (powers[2:] - 1) * s[:, None] ** (powers[2:] - 2)
    scale = np.array([1.0, duration, duration**2, 1.0, duration])  # d/ds = tau d/dt
    cols = _QUINTIC[:, :5] * scale  # (6, 5): boundary values -> monomial coefficients
    return np.stack([mono @ cols, d1 @ cols / duration, d2 @ cols / duration**2])


def final_velocity_map(table: ResponseTable, t: np.ndarray, duration: float) -> np.ndarray:
    """Map from ``[w (N), 0, y0, v0, a0, g, g']`` to ``[y; yd; ydd]``: shape (3T, N + 6).

    Columns ``0..N`` are those of :func:`~dmpkit.dynamics.linear_map` (the phase column's
    coefficient is zero here).
    """
    n_t = t.shape[0]
    n_c = table.n_columns
    base = linear_map(table, t, duration).reshape(3, n_t, n_c + 3)
    out = np.zeros((3, n_t, n_c + 5))
    out[:, :, :n_c] = base[:, :, :n_c]
    theta = t / duration
    inside = theta <= 1.0
    out[:, inside, n_c:] = boundary_basis(theta[inside], duration)
    if not np.all(inside):
        after = theta[~inside] - 1.0
        phi = transition(table.stiffness, table.damping, after)  # (T', 2, 2)
        out[0, ~inside, n_c + 3] = 1.0  # rests at g
        # the final velocity g' becomes the initial scaled velocity tau g' of y - g
        out[0, ~inside, n_c + 4] = phi[:, 0, 1] * duration
        out[1, ~inside, n_c + 4] = phi[:, 1, 1]
        out[2, ~inside, n_c + 4] = (
            -table.stiffness * phi[:, 0, 1] - table.damping * phi[:, 1, 1]
        ) / duration
    return out.reshape(3 * n_t, n_c + 5)


class FinalVelocityRunner:
    """Closed-loop stepping of a ``final_velocity`` DMP.

    A :class:`~dmpkit.runner.Runner` steps ``eps = y - g_m`` (goal 0, started at rest at 0) with
    the exact propagator; the moving goal ``g_m`` is the quintic evaluated at the runner's
    normalized time ``theta = -ln(x) / alpha_x``, so phase stopping (``step(dt, y=...)``) holds
    the polynomial too. Setting ``goal`` (and ``goal_velocity``) re-plans the quintic from the
    current ``(g_m, g_m', g_m'')`` to the new end conditions, so position, velocity and
    acceleration stay continuous. After ``t = duration`` the goal rests at ``g`` as in
    :meth:`DMP.rollout`.
    """

    def __init__(
        self,
        dmp,
        start=None,
        goal=None,
        duration=None,
        *,
        start_velocity=None,
        start_acceleration=None,
        goal_velocity=None,
        **kwargs,
    ):
        from ._checks import as_vector, seconds

        n = dmp.n_dims
        self.dmp = dmp
        self.duration = dmp.duration if duration is None else seconds(duration, "duration")
        scale = dmp.duration / self.duration
        y0 = dmp.start if start is None else as_vector(start, "start", n)
        v0 = (
            dmp.start_velocity * scale
            if start_velocity is None
            else as_vector(start_velocity, "start_velocity", n)
        )
        a0 = (
            dmp.start_acceleration * scale**2
            if start_acceleration is None
            else as_vector(start_acceleration, "start_acceleration", n)
        )
        g = dmp.goal if goal is None else as_vector(goal, "goal", n)
        gv = (
            dmp.goal_velocity
            if goal_velocity is None
            else as_vector(goal_velocity, "goal_velocity", n)
        )
        zero = np.zeros(n)
        self._inner = Runner(
            dmp, start=zero, goal=zero, duration=self.duration, start_velocity=zero, **kwargs
        )
        self._alpha_x = dmp.alpha_phase
        self._plan(0.0, np.stack([y0, v0, a0]), g, gv)
        self._state = self._compose(self._inner.state)

    def _plan(self, s0, start_state, goal, goal_velocity):
        """Quintic over normalized time [s0, 1] from (p, p', p'') to (goal, goal_velocity, 0)."""
        self._s0 = s0
        self._span = max(1.0 - s0, 0.0) * self.duration  # seconds left
        self._goal = np.array(goal, dtype=float)
        self._goal_velocity = np.array(goal_velocity, dtype=float)
        if self._span <= 0:
            self._coef = None
            return
        span = self._span
        bc = np.stack(
            [
                start_state[0],
                start_state[1] * span,
                start_state[2] * span**2,
                self._goal,
                self._goal_velocity * span,
                np.zeros_like(self._goal),
            ]
        )
        self._coef = _QUINTIC @ bc  # (6, D) monomial coefficients in u = (s - s0) / (1 - s0)

    def _moving_goal(self, theta):
        """g_m, g_m', g_m'' (per second) at normalized time theta (before the end)."""
        u = min((theta - self._s0) / (1.0 - self._s0), 1.0)
        p = np.array([1.0, u, u**2, u**3, u**4, u**5])
        d1 = np.array([0.0, 1.0, 2 * u, 3 * u**2, 4 * u**3, 5 * u**4]) / self._span
        d2 = np.array([0.0, 0.0, 2.0, 6 * u, 12 * u**2, 20 * u**3]) / self._span**2
        return p @ self._coef, d1 @ self._coef, d2 @ self._coef

    def _theta(self, state):
        return -math.log(state.phase) / self._alpha_x

    def _compose(self, s):
        theta = self._theta(s)
        if theta <= 1.0 + 1e-12 and self._coef is not None:  # (theta from the phase: rounding)
            g, gd, gdd = self._moving_goal(theta)
            return State(s.t, s.phase, g + s.y, gd + s.yd, gdd + s.ydd)
        # after the duration: the goal rests at g; its velocity became that of y - g
        after = (theta - 1.0) if self._coef is not None else 0.0
        phi = transition(self.dmp.stiffness, self.dmp.damping, after)
        tau = self.duration
        e = phi[0, 1] * tau * self._goal_velocity
        v = phi[1, 1] * self._goal_velocity
        a = (
            (-self.dmp.stiffness * phi[0, 1] - self.dmp.damping * phi[1, 1])
            / tau
            * self._goal_velocity
        )
        return State(s.t, s.phase, self._goal + s.y + e, s.yd + v, s.ydd + a)

    @property
    def state(self):
        return self._state

    @property
    def t(self) -> float:
        return self._inner.t

    @property
    def done(self) -> bool:
        return self._inner.done and self._theta(self._state) >= 1.0

    @property
    def goal(self) -> np.ndarray:
        return self._goal.copy()

    def set_goal(self, goal, goal_velocity=None) -> None:
        """Re-plan the moving goal towards ``goal`` (and ``goal_velocity``) from now on."""
        from ._checks import as_vector

        n = self.dmp.n_dims
        g = as_vector(goal, "goal", n)
        gv = (
            self._goal_velocity
            if goal_velocity is None
            else as_vector(goal_velocity, "goal_velocity", n)
        )
        theta = self._theta(self._state)
        if theta >= 1.0 or self._coef is None:
            self._goal, self._goal_velocity = g, gv
            self._coef = None
            return
        now = np.stack(self._moving_goal(theta))
        self._plan(theta, now, g, gv)

    @goal.setter
    def goal(self, value) -> None:
        self.set_goal(value)

    def step(self, dt: float, y=None):
        """Advance by ``dt``; ``y`` (measured position) enables phase stopping."""
        meas = None
        if y is not None:
            from ._checks import as_vector

            y = as_vector(y, "y", self.dmp.n_dims)
            meas = y - (self._state.y - self._inner.state.y)  # measured eps
        s = self._inner.step(dt, y=meas)
        self._state = self._compose(s)
        return self._state

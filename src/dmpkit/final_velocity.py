"""DMPs that arrive with a given velocity (Muelling, Kober, Kroemer, Peters 2013, IJRR 32(3)).

    tau^2 y'' = alpha (beta (g_m - y) + tau g_m' - tau y') + f(x) + tau^2 g_m''     (Eq. 6)

``g_m(t)`` is the fifth-order polynomial from ``(y0, y0', y0'')`` at ``t = 0`` to ``(g, g', 0)``
at ``t = tau``. With ``eps = y - g_m`` this is the ordinary transformation system with goal 0,
``eps'' = -K eps - D eps' + f`` in normalized time, started at rest at 0 (the polynomial takes
the start state). So ``y = g_m + sum_i w_i G_i(theta)`` with the tabulated responses ``G_i`` of
:mod:`dmpkit.dynamics`, exactly. Past ``t = tau`` the moving goal stops at ``g`` (as in
movement_primitives' DMPWithFinalVelocity) and the system settles there.

The fit constrains ``eps(1) = eps'(1) = 0``, so every rollout, for any goal and final velocity,
arrives at ``g`` with velocity ``g'`` at ``t = tau`` (to rounding).
"""

from __future__ import annotations

import numpy as np

from .dynamics import ResponseTable, linear_map, transition

__all__ = ["boundary_basis", "final_velocity_map", "BOUNDARY"]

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

"""Least squares in trajectory space on a fixed quadrature of normalized time.

The default learning method (``method="trajectory"``) chooses the weights so that the exact
rollout's positions match the demonstrations' over the whole movement:

    min_w  (1/J) sum_j  int_0^1 |y_w(theta) - y_j(theta)|^2 dtheta  +  lam |w - w0|^2

with ``y_w`` the rollout of :mod:`dmpkit.dynamics` from demonstration ``j``'s start, start
velocity and goal, ``theta = (t - t_0) / tau_j`` and ``lam`` relative to the mean diagonal of
the Gram matrix (see :func:`~dmpkit.regression.ridge_operator`). The rollout is linear in the
weights, so this is a linear least-squares problem.

The integral is a composite two-point Gauss-Legendre rule on ``[0, 1]`` whose panels span two
intervals of the response table (about 12 nodes per spacing of the basis centres); it depends
on the hyperparameters only. The demonstration enters through its positions at the nodes,
interpolated from its samples with :func:`~dmpkit.trajectory.local_cubic` (exact for cubics,
error ``O(h^4)``), so non-uniform and differently sampled recordings are handled alike and
every demonstration counts the same, however long or densely sampled it is.

Everything else (the rollout's responses at the nodes and a QR factorization) is computed once
per hyperparameters in :func:`trajectory_fit`; a fit is then one interpolation of the
demonstration and one ``(N, Q) @ (Q, D)`` product.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from . import regression
from .dynamics import response_table, transition
from .trajectory import Trajectory, local_cubic

__all__ = ["TrajectoryFit", "quadrature", "trajectory_fit", "fit_pastor", "fit_ijspeert"]

_GAUSS_2 = np.array([0.5 - 0.5 / np.sqrt(3.0), 0.5 + 0.5 / np.sqrt(3.0)])  # on [0, 1]


def quadrature(table) -> tuple[np.ndarray, np.ndarray]:
    """Composite two-point Gauss-Legendre rule on ``[0, 1]`` for a response table.

    One panel per two table intervals of ``[0, 1]`` (at least one panel).

    Returns
    -------
    nodes, weights : ndarray, shape (Q,)
        Increasing nodes in ``(0, 1)``; the weights sum to 1.
    """
    n_panels = max(1, int(round(0.5 / float(table.steps[0]))))
    left = np.arange(n_panels) / n_panels
    nodes = (left[:, None] + _GAUSS_2 / n_panels).ravel()
    return nodes, np.full(nodes.shape, 0.5 / n_panels)


class TrajectoryFit:
    """What a trajectory-space fit needs, for one set of hyperparameters.

    Attributes
    ----------
    nodes, weights : ndarray, shape (Q,)
        The quadrature rule (:func:`quadrature`).
    bases : ndarray, shape (Q, N)
        Position responses of the transformation system to each basis regressor.
    known : ndarray, shape (Q, 4)
        Responses multiplying ``[g, e0, z0, u_phase]``: 1, the two entries of the first row
        of the state transition, and the response to the phase column.
    gram : ndarray, shape (N, N)
        ``bases^T W bases``.
    solve : ndarray, shape (N, Q)
        Ridge solution map (:func:`~dmpkit.regression.ridge_operator`) of ``bases``.
    solve_known : ndarray, shape (N, 4)
        ``solve @ known``.
    prior : ndarray, shape (N,)
        Row sums of the ridge prior map: the weights' pull towards a constant prior value.
    """

    def __init__(self, stiffness, damping, n_basis, alpha_phase, regularization):
        table = response_table(stiffness, damping, n_basis, alpha_phase)
        self.nodes, self.weights = quadrature(table)
        responses = table.sample_position(self.nodes)  # (Q, N + 1)
        self.bases = np.ascontiguousarray(responses[:, :n_basis])
        known = np.empty((self.nodes.shape[0], 4))
        known[:, 0] = 1.0
        known[:, 1:3] = transition(stiffness, damping, self.nodes)[:, 0, :]
        known[:, 3] = responses[:, n_basis]
        self.known = known
        self.gram = self.bases.T @ (self.weights[:, None] * self.bases)
        self.solve, prior = regression.ridge_operator(self.bases, self.weights, regularization)
        self.solve_known = self.solve @ known
        self.prior = prior.sum(axis=1)


@lru_cache(maxsize=8)
def trajectory_fit(stiffness, damping, n_basis, alpha_phase, regularization) -> TrajectoryFit:
    """The :class:`TrajectoryFit` of these hyperparameters, built once and cached."""
    return TrajectoryFit(stiffness, damping, n_basis, alpha_phase, regularization)


def positions_at_nodes(op: TrajectoryFit, demo: Trajectory) -> np.ndarray:
    """The demonstration's positions at the quadrature nodes: shape (Q, D)."""
    theta = (demo.t - demo.t[0]) / demo.duration
    return local_cubic(theta, demo.y, op.nodes)


def _known_coefficients(demo: Trajectory, phase_coefficient) -> np.ndarray:
    """``[g, e0, z0, u_phase]`` of one demonstration: shape (4, D)."""
    y0, g = demo.y[0], demo.y[-1]
    coef = np.empty((4, y0.shape[0]))
    coef[0] = g
    coef[1] = y0 - g
    coef[2] = demo.duration * demo.start_velocity
    coef[3] = phase_coefficient
    return coef


def fit_pastor(op: TrajectoryFit, demos: list[Trajectory], stiffness: float) -> np.ndarray:
    """Weights ``(N, D)`` of the Pastor form ``u = K b @ w - K (g - y0) x``.

    The rollout is ``y = known @ [g, e0, z0, -K (g - y0)] + K bases @ w``; the demonstrations'
    residuals are averaged (each counts the same) and the weights are pulled towards the
    mean ``g - y0``, the value that cancels the phase term.
    """
    positions = 0.0
    coef = 0.0
    for demo in demos:
        positions = positions + positions_at_nodes(op, demo)
        coef = coef + _known_coefficients(demo, -stiffness * (demo.y[-1] - demo.y[0]))
    n = len(demos)
    amplitude = coef[3] / -stiffness  # sum of g - y0
    if n > 1:
        positions, coef, amplitude = positions / n, coef / n, amplitude / n
    w = (op.solve @ positions - op.solve_known @ coef) / stiffness
    w += op.prior[:, None] * amplitude
    return w


def fit_ijspeert(op: TrajectoryFit, demos: list[Trajectory]) -> np.ndarray:
    """Weights ``(N, D)`` of the Ijspeert form ``u = (g - y0) b @ w``.

    Per dimension ``d`` the forcing is scaled by each demonstration's ``a_jd = g - y0``:
    ``w_d = solve @ (sum_j a_jd r_jd) / sum_j a_jd^2`` with ``r_jd`` the residual of the known
    part. A dimension with ``g == y0`` in every demonstration gets zero weights.
    """
    amps = np.array([demo.y[-1] - demo.y[0] for demo in demos])  # (J, D)
    scale = np.abs(amps).max(axis=0)  # amplitudes scaled to at most 1: no overflow
    unit = amps / np.where(scale > 0, scale, 1.0)
    num = 0.0
    for demo, a in zip(demos, unit, strict=True):
        coef = _known_coefficients(demo, 0.0)
        residual = op.solve @ positions_at_nodes(op, demo) - op.solve_known[:, :3] @ coef[:3]
        num = num + a * residual
    den = np.sum(unit * unit, axis=0) * scale
    return np.divide(num, den, out=np.zeros(np.shape(num)), where=den > 0)


def final_velocity_normal_equations(op: TrajectoryFit, demos: list[Trajectory]):
    """Gram ``(N, N)`` and right-hand side ``(N, D)`` for the final-velocity form.

    The rollout is ``y = g_m(theta) + bases @ w`` with the quintic moving goal ``g_m`` of
    :func:`~dmpkit.final_velocity.boundary_basis`; the right-hand sides are averaged.
    """
    from .final_velocity import boundary_basis

    rhs = 0.0
    for demo in demos:
        bc = np.stack([demo.y[0], demo.yd[0], demo.ydd[0], demo.y[-1], demo.yd[-1]])  # (5, D)
        moving_goal = boundary_basis(op.nodes, demo.duration)[0] @ bc  # (Q, D)
        residual = positions_at_nodes(op, demo) - moving_goal
        rhs = rhs + op.bases.T @ (op.weights[:, None] * residual)
    return op.gram, rhs / len(demos)

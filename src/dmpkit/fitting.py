"""Least squares in trajectory space on a fixed quadrature of normalized time.

The default learning method (``method="trajectory"``) chooses the weights, and each
demonstration's start velocity, so that the exact rollout's positions match the
demonstrations' over the whole movement:

    min_{w, z_j}  (1/J) sum_j  int_0^1 |y_{w, z_j}(theta) - y_j(theta)|^2 dtheta  +  lam |w - w0|^2

with ``y_{w, z}`` the rollout of :mod:`dmpkit.dynamics` from demonstration ``j``'s first sample
towards its last one with the scaled start velocity ``z = tau y'(0)``, ``theta = (t - t_0) /
tau_j`` and ``lam`` relative to the mean diagonal of the Gram matrix (see
:func:`~dmpkit.regression.ridge_operator`). The rollout is linear in the weights and in ``z``,
so this is a linear least-squares problem. Fitting ``z`` instead of differentiating the
recording makes the method need no numerical derivative at all: a noisy recording's start
velocity estimated from its first few samples is dominated by the noise, and with it every
rollout. The ``z_j`` are eliminated exactly: with ``Pi`` the projection on the response
``phi`` to ``z`` (the second entry of the state transition's first row), the weights solve
the ridge problem of ``(I - Pi) bases`` against the mean residual, and each ``z_j`` follows from
its demonstration's residual, ``z_j = phi^T W r_j / phi^T W phi``.

A demonstration says nothing about what follows its end, and a recording is usually cut
where it reaches the goal, often still moving. Fitted on ``[0, 1]`` alone, the weights of the
last basis functions are free to keep a large forcing term acting after ``t = duration`` (the
phase is still 1 % there and decays over several more durations): on LASA shapes the movement
then leaves the goal by 7-50 % of its extent before it settles. With ``settle_weight > 0``
the objective also covers a settling interval of :data:`SETTLE_DURATION` durations after the
end, in which the demonstration is taken to rest at its goal, weighted by ``settle_weight``
relative to the movement:

    ... + settle_weight (1/J) sum_j int_1^2 |y_{w, z_j}(theta) - g_j|^2 dtheta

The integral is a composite two-point Gauss-Legendre rule on ``[0, 1]`` whose panels span two
intervals of the response table (about 12 nodes per spacing of the basis centres); it depends
on the hyperparameters only. The demonstration enters through its positions at the nodes,
interpolated from its samples with :func:`~dmpkit.trajectory.local_cubic` (exact for cubics,
error ``O(h^4)``), so non-uniform and differently sampled recordings are handled alike and
every demonstration counts the same, however long or densely sampled it is.

Everything else (the rollout's responses at the nodes and a QR factorization) is computed once
per hyperparameters in :func:`trajectory_fit`; a fit is then one interpolation of the
demonstration and a few ``(N, Q) @ (Q, D)`` products.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from . import regression
from .dynamics import response_table, transition
from .trajectory import Trajectory, local_cubic

__all__ = [
    "TrajectoryFit",
    "quadrature",
    "sample_weights",
    "trajectory_fit",
    "fit_pastor",
    "fit_ijspeert",
]

SETTLE_DURATION = 1.0
"""Length of the settling interval after the movement, in durations (see :class:`TrajectoryFit`)."""

_GAUSS_2 = np.array([0.5 - 0.5 / np.sqrt(3.0), 0.5 + 0.5 / np.sqrt(3.0)])  # on [0, 1]


def quadrature(table, settle_weight: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Composite two-point Gauss-Legendre rule on ``[0, 1]`` for a response table, and on the
    settling interval ``(1, 1 + SETTLE_DURATION]`` when ``settle_weight > 0``.

    One panel per two table intervals of ``[0, 1]`` (at least one panel); the settling
    interval has panels of the same width, their weights scaled by ``settle_weight``.

    Returns
    -------
    nodes, weights : ndarray, shape (Q,)
        Increasing nodes in ``(0, 1)`` (then in ``(1, 1 + SETTLE_DURATION)``); the weights
        of the nodes in ``(0, 1)`` sum to 1.
    """
    n_panels = max(1, int(round(0.5 / float(table.steps[0]))))
    n_settle = int(round(n_panels * SETTLE_DURATION)) if settle_weight > 0 else 0
    left = np.arange(n_panels + n_settle) / n_panels
    nodes = (left[:, None] + _GAUSS_2 / n_panels).ravel()
    weights = np.full(nodes.shape, 0.5 / n_panels)
    weights[2 * n_panels :] *= settle_weight
    return nodes, weights


def sample_weights(theta: np.ndarray) -> np.ndarray:
    """Trapezoidal quadrature weights of samples at normalized times ``theta`` (T,): they sum
    to ``theta[-1] - theta[0]`` (1 for a whole demonstration), so that sample-by-sample
    regressions weight every demonstration, and every stretch of it, by its length in time
    rather than by how densely it was sampled."""
    steps = np.diff(theta)
    w = np.empty_like(theta)
    w[0], w[-1] = 0.5 * steps[0], 0.5 * steps[-1]
    w[1:-1] = 0.5 * (steps[:-1] + steps[1:])
    return w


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
        of the state transition (``phi`` is the second), and the response to the phase column.
    gram : ndarray, shape (N, N)
        ``bases^T W bases``.
    solve : ndarray, shape (N, Q)
        Ridge solution map (:func:`~dmpkit.regression.ridge_operator`) of ``(I - Pi) bases``,
        the bases with their component along ``phi`` removed (the start velocity is fitted).
    solve_known : ndarray, shape (N, 4)
        ``solve @ known`` (its ``z0`` column vanishes).
    prior : ndarray, shape (N,)
        Row sums of the ridge prior map: the weights' pull towards a constant prior value.
    start_rate : ndarray, shape (Q,)
        ``W phi / phi^T W phi``: ``start_rate @ r`` is the least-squares ``z0`` of a residual.
    """

    def __init__(self, stiffness, damping, n_basis, alpha_phase, regularization, settle_weight=0.0):
        table = response_table(stiffness, damping, n_basis, alpha_phase)
        self.nodes, self.weights = quadrature(table, settle_weight)
        responses = table.sample_position(self.nodes)  # (Q, N + 1)
        self.bases = np.ascontiguousarray(responses[:, :n_basis])
        known = np.empty((self.nodes.shape[0], 4))
        known[:, 0] = 1.0
        known[:, 1:3] = transition(stiffness, damping, self.nodes)[:, 0, :]
        known[:, 3] = responses[:, n_basis]
        self.known = known
        self.gram = self.bases.T @ (self.weights[:, None] * self.bases)
        phi = known[:, 2]
        self.start_rate = self.weights * phi / float(self.weights @ (phi * phi))  # (Q,)
        projected = self.bases - np.outer(phi, self.start_rate @ self.bases)  # (I - Pi) bases
        self.solve, prior = regression.ridge_operator(projected, self.weights, regularization)
        self.solve_known = self.solve @ known
        self.prior = prior.sum(axis=1)


@lru_cache(maxsize=8)
def trajectory_fit(
    stiffness, damping, n_basis, alpha_phase, regularization, settle_weight=0.0
) -> TrajectoryFit:
    """The :class:`TrajectoryFit` of these hyperparameters, built once and cached."""
    return TrajectoryFit(stiffness, damping, n_basis, alpha_phase, regularization, settle_weight)


def positions_at_nodes(op: TrajectoryFit, demo: Trajectory) -> np.ndarray:
    """The demonstration's positions at the quadrature nodes: shape (Q, D). Past its end
    (the settling interval) the demonstration rests at its last sample."""
    theta = (demo.t - demo.t[0]) / demo.duration
    nodes = op.nodes
    if nodes[-1] <= 1.0:
        return local_cubic(theta, demo.y, nodes)
    inside = int(np.searchsorted(nodes, 1.0, side="right"))
    out = np.empty((nodes.shape[0], demo.y.shape[1]))
    out[:inside] = local_cubic(theta, demo.y, nodes[:inside])
    out[inside:] = demo.y[-1]
    return out


def _known_coefficients(demo: Trajectory, phase_coefficient) -> np.ndarray:
    """``[g, e0, 0, u_phase]`` of one demonstration (``z0`` is fitted): shape (4, D)."""
    y0, g = demo.y[0], demo.y[-1]
    coef = np.empty((4, y0.shape[0]))
    coef[0] = g
    coef[1] = y0 - g
    coef[2] = 0.0
    coef[3] = phase_coefficient
    return coef


def fit_pastor(op: TrajectoryFit, demos: list[Trajectory], stiffness: float):
    """Weights ``(N, D)`` of the Pastor form ``u = K b @ w - K (g - y0) x``, and the start
    velocities ``(J, D)`` fitted with them.

    The rollout is ``y = known @ [g, e0, z0, -K (g - y0)] + K bases @ w``; the demonstrations'
    residuals are averaged (each counts the same) and the weights are pulled towards the
    mean ``g - y0``, the value that cancels the phase term.
    """
    positions, coefs = [], []
    for demo in demos:
        positions.append(positions_at_nodes(op, demo))
        coefs.append(_known_coefficients(demo, -stiffness * (demo.y[-1] - demo.y[0])))
    n = len(demos)
    mean_positions = positions[0] if n == 1 else sum(positions) / n
    mean_coef = coefs[0] if n == 1 else sum(coefs) / n
    amplitude = mean_coef[3] / -stiffness  # mean g - y0
    w = (op.solve @ mean_positions - op.solve_known @ mean_coef) / stiffness
    w += op.prior[:, None] * amplitude
    forced = op.bases @ (stiffness * w)  # (Q, D)
    starts = [
        op.start_rate @ (y - op.known @ c - forced) / demo.duration
        for y, c, demo in zip(positions, coefs, demos, strict=True)
    ]
    return w, np.array(starts)


def fit_ijspeert(op: TrajectoryFit, demos: list[Trajectory]):
    """Weights ``(N, D)`` of the Ijspeert form ``u = (g - y0) b @ w``, and the start velocities
    ``(J, D)`` fitted with them.

    Per dimension ``d`` the forcing is scaled by each demonstration's ``a_jd = g - y0``:
    ``w_d = solve @ (sum_j a_jd r_jd) / sum_j a_jd^2`` with ``r_jd`` the residual of the known
    part. A dimension with ``g == y0`` in every demonstration gets zero weights.
    """
    amps = np.array([demo.y[-1] - demo.y[0] for demo in demos])  # (J, D)
    scale = np.abs(amps).max(axis=0)  # amplitudes scaled to at most 1: no overflow
    unit = amps / np.where(scale > 0, scale, 1.0)
    num = 0.0
    residuals = []
    for demo, a in zip(demos, unit, strict=True):
        residual = positions_at_nodes(op, demo) - op.known @ _known_coefficients(demo, 0.0)
        residuals.append(residual)
        num = num + a * (op.solve @ residual)
    den = np.sum(unit * unit, axis=0) * scale
    w = np.divide(num, den, out=np.zeros(np.shape(num)), where=den > 0)
    shape = op.bases @ w  # (Q, D), times g - y0 per demonstration
    starts = [
        op.start_rate @ (r - a * shape) / demo.duration
        for r, a, demo in zip(residuals, amps, demos, strict=True)
    ]
    return w, np.array(starts)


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

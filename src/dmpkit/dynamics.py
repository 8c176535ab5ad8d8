"""Transformation systems and their exact discretization.

Both formulations dmpkit implements share one linear time-invariant shape in normalized time
``theta = t / tau`` (REFERENCES.md section 2):

    dz/dtheta = K (g - y) - D z + u(theta),      dy/dtheta = z,      z = tau * dy/dt

* ``"ijspeert"`` (Ijspeert et al. 2013, Eq. 2.1): ``K = alpha*beta``, ``D = alpha``,
  ``u = (g - y0) * f(x)``.
* ``"pastor"`` (Pastor et al. 2009; Hoffmann et al. 2009): same gains,
  ``u = K f(x) - K (g - y0) x``.

with ``f(x) = b(x) @ w`` (see :mod:`dmpkit.basis`). The input ``u`` is a weighted sum of
*columns*: the ``N`` basis regressors ``b_i(theta)`` and the phase itself ``x(theta)``.

Because the system is linear and time-invariant in ``theta`` and does not involve ``tau``,
its zero-state response to each column is a fixed function of ``theta``. :class:`ResponseTable`
tabulates those responses once per (gains, n_basis, alpha_phase) on a fine grid, integrating
each interval exactly for a cubic (Hermite) input, and then evaluates them at any ``theta`` by
cubic Hermite interpolation. Past the table's end the phase is below 1e-15 and the response is
the closed-form homogeneous one. An open-loop rollout on any time grid is then a product of a
``(3T, N + 4)`` matrix (:func:`linear_map`) with the per-dimension coefficients, or, without
building that matrix, the table combined with the coefficients first and interpolated at the
grid (:func:`rollout_response`: what a single rollout on an explicit time grid costs; the
two orders agree to rounding, not bit for bit, so a given kind of call always takes one).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .basis import GaussianBasis
from .errors import InvalidInputError
from .phase import DiscretePhase

__all__ = [
    "FORMULATIONS",
    "transition",
    "polynomial_input_matrices",
    "ResponseTable",
    "response_table",
    "linear_map",
    "rollout_response",
    "ResponsePlan",
]

FORMULATIONS = ("pastor", "ijspeert", "final_velocity")

#: Hermite basis polynomials h00, h10, h01, h11 as monomial coefficients (rows), degree 0..3.
_HERMITE = np.array(
    [[1.0, 0.0, -3.0, 2.0], [0.0, 1.0, -2.0, 1.0], [0.0, 0.0, 3.0, -2.0], [0.0, 0.0, -1.0, 1.0]]
)

_PHASE_FLOOR = 1e-15  # the table ends where the phase falls below this
_NODES_PER_BASIS = 12  # table nodes per spacing of the basis centres
_CAP = 0.06  # node spacing at most _CAP / (fastest rate of the system)
_MAX_TABLE_BYTES = 2 * 2**30  # refuse hyperparameters whose table would not fit comfortably


class Gains:
    """Mixin: ``K = alpha * beta`` and ``D = alpha`` from a model's ``alpha`` and ``beta``."""

    @property
    def stiffness(self) -> float:
        """``K = alpha * beta``."""
        return self.alpha * self.beta

    @property
    def damping(self) -> float:
        """``D = alpha``."""
        return self.alpha


def transition(stiffness: float, damping: float, theta) -> np.ndarray:
    """State transition matrix ``expm(A theta)`` of ``[e, z]' = A [e, z]``, closed form.

    ``A = [[0, 1], [-K, -D]]``. With ``mu = -D/2`` and ``delta^2 = D^2/4 - K``:
    ``expm(A theta) = exp(mu theta) (C I + S (A - mu I))``, ``C = cosh(delta theta)``,
    ``S = sinh(delta theta) / delta`` (cos / sin for the underdamped case, ``C = 1, S = theta``
    when critically damped).

    Parameters
    ----------
    stiffness, damping : float
        ``K > 0`` and ``D > 0``.
    theta : array_like, shape (...)
        Normalized times, ``theta >= 0``.

    Returns
    -------
    ndarray, shape (..., 2, 2)
    """
    theta = np.asarray(theta, dtype=float)
    mu = -0.5 * damping
    d2 = 0.25 * damping**2 - stiffness
    if d2 > 0:  # overdamped: exp(mu theta) cosh(delta theta) from the two real modes
        delta = math.sqrt(d2)
        arg = np.minimum(delta * theta, 1.0)  # small-argument form, no cancellation
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            decay = np.exp(np.maximum(mu * theta, -745.0))
            c_small = np.cosh(arg) * decay
            s_small = np.where(arg == 0, theta, np.sinh(arg) / delta) * decay
            fast = np.exp(np.maximum((mu - delta) * theta, -745.0))
            slow = np.exp(np.maximum((mu + delta) * theta, -745.0))
            big = delta * theta > 1.0
            c = np.where(big, 0.5 * (slow + fast), c_small)
            s = np.where(big, 0.5 * (slow - fast) / delta, s_small)
        return _assemble(c, s, mu, stiffness, damping, theta.shape)
    elif d2 < 0:
        omega = math.sqrt(-d2)
        arg = omega * theta
        c = np.cos(arg)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(arg == 0, theta, np.sin(arg) / omega)
    else:
        c = np.ones_like(theta)
        s = theta
    decay = np.exp(np.maximum(mu * theta, -745.0))
    return _assemble(c * decay, s * decay, mu, stiffness, damping, theta.shape)


def _assemble(c, s, mu, stiffness, damping, shape):
    """``C I + S (A - mu I)`` with the decay already folded into ``C`` and ``S``."""
    out = np.empty(shape + (2, 2))
    out[..., 0, 0] = c - mu * s
    out[..., 0, 1] = s
    out[..., 1, 0] = -stiffness * s
    out[..., 1, 1] = c + (-damping - mu) * s
    return out


def polynomial_input_matrices(a: np.ndarray, b: np.ndarray, step: float, degree: int):
    """Exact discretization of ``s' = A s + B v(sigma)`` over one step for polynomial inputs.

    Over ``theta in [0, step]`` with ``sigma = theta / step`` and input ``v = sigma^p``, the
    state moves as ``s(step) = Phi s(0) + Gamma[:, p]``. Computed as one matrix exponential of
    an augmented system (Van Loan's method): a chain of integrators generating the monomials.

    Parameters
    ----------
    a : ndarray, shape (n, n)
    b : ndarray, shape (n,)
    step : float
    degree : int
        Highest monomial degree ``p``.

    Returns
    -------
    phi : ndarray, shape (n, n)
    gamma : ndarray, shape (n, degree + 1)
        Column ``p`` is the response to the input ``sigma^p``.
    """
    import scipy.linalg  # imported on first use: it is slow to import

    n = a.shape[0]
    m = degree + 1
    big = np.zeros((n + m, n + m))
    big[:n, :n] = a * step
    big[:n, n + m - 1] = b * step  # the state is driven by the chain's last element
    for k in range(1, m):
        big[n + k, n + k - 1] = 1.0  # xi_k' = xi_{k-1}
    e = scipy.linalg.expm(big)
    phi = e[:n, :n]
    chain = e[:n, n:]  # column j: response when xi_j(0) = 1 -> input sigma^(m-1-j)/(m-1-j)!
    gamma = np.empty((n, m))
    for p in range(m):
        gamma[:, p] = chain[:, m - 1 - p] * math.factorial(p)
    return phi, gamma


def zero_state_response(stiffness, damping, nodes, u, du, initial=None) -> np.ndarray:
    """State ``[e, z]`` at the nodes of ``e' = z, z' = -K e - D z + u`` started at ``initial``.

    Every interval is integrated exactly for the cubic Hermite input through the node values
    ``u`` and derivatives ``du`` (one matrix exponential per distinct step length).

    Parameters
    ----------
    nodes : ndarray, shape (J,)
    u, du : ndarray, shape (J, C)
        Input and its derivative with respect to ``theta``, one column per input.
    initial : ndarray, shape (2, C), optional (zero)

    Returns
    -------
    ndarray, shape (J, 2, C)
    """
    a = np.array([[0.0, 1.0], [-stiffness, -damping]])
    steps = np.diff(nodes)
    uniq, inverse = np.unique(np.round(steps, 15), return_inverse=True)
    phis = np.empty((uniq.size, 2, 2))
    gammas = np.empty((uniq.size, 2, 4))
    for k, h in enumerate(uniq):
        phi, gamma_mono = polynomial_input_matrices(a, np.array([0.0, 1.0]), h, 3)
        phis[k] = phi
        gammas[k] = gamma_mono @ _HERMITE.T  # columns: h00, h10, h01, h11
    h = steps[:, None]
    drive = np.stack([u[:-1], h * du[:-1], u[1:], h * du[1:]], axis=1)  # (J-1, 4, C)
    forced = np.einsum("jsm,jmc->jsc", gammas[inverse], drive)  # (J-1, 2, C)
    state = np.zeros((nodes.size, 2, u.shape[1]))
    if initial is not None:
        state[0] = initial
    cur = state[0]
    phis_j = phis[inverse]
    for j in range(nodes.size - 1):  # one pass over ~10^3 nodes, once per hyperparameters
        cur = phis_j[j] @ cur + forced[j]
        state[j + 1] = cur
    return state


class _HermiteTable:
    """Tabulated responses ``values (J, 4, C)`` = (e, z, dz, d2z) at ``nodes``, interpolated
    with cubic Hermite polynomials on the pairs (e, z), (z, dz), (dz, d2z)."""

    def _set_values(self, state, u, du):
        e, z = state[:, 0], state[:, 1]
        dz = -self.stiffness * e - self.damping * z + u
        d2z = -self.stiffness * z - self.damping * dz + du
        values = np.stack([e, z, dz, d2z], axis=1)  # (J, 4, C)
        values[np.abs(values) < 1e-200] = 0.0  # subnormals (and near-subnormals) slow BLAS
        self.values = np.ascontiguousarray(values)
        # Hermite slots per interval j: rows 4j..4j+3 hold (v_j, v'_j, v_{j+1}, v'_{j+1}) so
        # that interpolation is one sparse (T x 4(J-1)) product; columns: e, z, dz per column
        pairs = np.stack(
            [
                self.values[:-1, 0:3],
                self.values[:-1, 1:4],
                self.values[1:, 0:3],
                self.values[1:, 1:4],
            ],
            axis=1,
        )  # (J-1, 4, 3, C)
        n_c = self.values.shape[2]
        self._pairs = np.ascontiguousarray(pairs.reshape(-1, 3 * n_c))
        self._pairs_pos = np.ascontiguousarray(self._pairs[:, :n_c])


class ResponseTable(_HermiteTable):
    """Zero-state responses of the transformation system to each forcing column.

    Columns ``0 .. N-1`` are the basis regressors ``b_i(theta)``, column ``N`` the phase
    ``x(theta)``. ``values[j, q, c]`` holds, at node ``theta_j``, the quantities
    ``q = 0: e`` (position), ``1: z = de/dtheta``, ``2: dz/dtheta``, ``3: d^2z/dtheta^2`` of the
    response to column ``c``, so that ``(e, z)``, ``(z, dz)`` and ``(dz, d2z)`` are
    value/derivative pairs for cubic Hermite interpolation.

    Parameters
    ----------
    stiffness, damping : float
        ``K`` and ``D`` of the transformation system.
    basis : GaussianBasis
    """

    def __init__(self, stiffness: float, damping: float, basis: GaussianBasis):
        self.stiffness = float(stiffness)
        self.damping = float(damping)
        self.basis = basis
        alpha = basis.phase.alpha
        a = np.array([[0.0, 1.0], [-self.stiffness, -self.damping]])
        fastest = max(float(np.max(np.abs(np.linalg.eigvals(a)))), alpha)
        cap = _CAP / fastest
        fine = min(basis.theta_spacing / _NODES_PER_BASIS, cap)
        self.theta_end = max(1.0, -math.log(_PHASE_FLOOR) / alpha)
        self.n_columns = basis.n_basis + 1
        nodes = self._nodes(fine, cap, alpha)
        self.nodes = nodes  # (J,)
        self.steps = np.diff(nodes)  # (J-1,)

        b, db = basis.features_and_rate(nodes)  # (J, N)
        x = basis.phase.value(nodes)[:, None]
        u = np.concatenate([b, x], axis=1)  # (J, C)
        du = np.concatenate([db, -alpha * x], axis=1)  # (J, C)

        state = zero_state_response(self.stiffness, self.damping, nodes, u, du)
        self._set_values(state, u, du)
        self.end_state = state[-1]  # (2, C) at theta_end
        self._nodes_list = nodes.tolist()

    def _nodes(self, fine: float, cap: float, alpha: float) -> np.ndarray:
        segments = self._segments(fine, cap, alpha)
        count = sum(n for _, _, n in segments)
        size = count * self.n_columns * 8 * 20  # values, Hermite pairs and work arrays
        if size > _MAX_TABLE_BYTES:
            raise InvalidInputError(
                f"these hyperparameters need a response table of {count} nodes x "
                f"{self.n_columns} columns ({size / 2**30:.1f} GiB): use fewer basis functions, "
                f"a faster phase decay (alpha_phase) or smaller gains (alpha)"
            )
        parts = [np.linspace(0.0, 1.0, segments[0][2])]
        parts += [start + step * np.arange(1, n + 1) for start, step, n in segments[1:]]
        nodes = np.concatenate(parts)
        self.theta_end = float(nodes[-1])
        return nodes

    def _segments(self, fine, cap, alpha):
        """Uniform pieces (start, spacing, count) of the node grid, without building it."""
        n_fine = int(math.ceil(1.0 / fine))
        segments = [(0.0, 1.0 / n_fine, n_fine + 1)]  # linspace(0, 1, n_fine + 1)
        theta, spacing = 1.0, 1.0 / n_fine
        # past theta = 1 the bases vary ever more slowly (their rate falls with x): widen the
        # spacing by doubling, up to the cap; about 50 pieces whatever the hyperparameters
        while theta < self.theta_end:
            allowed = min(cap, (1.0 / n_fine) * math.exp(min(alpha * (theta - 1.0), 700.0)))
            while spacing * 2 <= allowed:
                spacing *= 2
            seg_end = min(self.theta_end, theta + math.log(2.0) / alpha)
            n = max(1, int(math.ceil((seg_end - theta) / spacing - 1e-9)))
            segments.append((theta, spacing, n))
            theta = theta + spacing * n
        return segments

    @property
    def nbytes(self) -> int:
        return self.values.nbytes

    def hermite_weights(self, theta: np.ndarray):
        """Interval index and the four Hermite weights (derivative slots scaled by the step).

        Parameters
        ----------
        theta : ndarray, shape (T,), all ``<= theta_end``

        Returns
        -------
        idx : ndarray of int, shape (T,)
        wts : ndarray, shape (T, 4)
        """
        idx = np.searchsorted(self.nodes, theta, side="right") - 1
        np.clip(idx, 0, self.nodes.size - 2, out=idx)
        h = self.steps[idx]
        s = (theta - self.nodes[idx]) / h
        s2 = s * s
        s3 = s2 * s
        wts = np.stack(
            [1 - 3 * s2 + 2 * s3, (s - 2 * s2 + s3) * h, 3 * s2 - 2 * s3, (s3 - s2) * h], axis=1
        )
        return idx, wts

    def interpolation_matrix(self, theta: np.ndarray):
        """Sparse ``(T, 4 (J - 1))`` matrix of Hermite weights: ``S @ pairs`` interpolates."""
        import scipy.sparse

        idx, wts = self.hermite_weights(theta)
        n_t = theta.shape[0]
        cols = (4 * idx)[:, None] + np.arange(4)
        return scipy.sparse.csr_matrix(
            (wts.ravel(), cols.ravel(), np.arange(0, 4 * n_t + 1, 4)),
            shape=(n_t, self._pairs.shape[0]),
        )

    def sample_position(self, theta) -> np.ndarray:
        """Position responses ``e`` to every column at ``theta``: shape (T, C).

        The part of :meth:`sample` that fitting in trajectory space needs.
        """
        theta = np.asarray(theta, dtype=float)
        if np.any(theta > self.theta_end):
            return self.sample(theta)[:, 0, :]
        return self.interpolation_matrix(theta) @ self._pairs_pos

    def sample(self, theta) -> np.ndarray:
        """Responses ``e, z, dz/dtheta`` to every column at normalized times ``theta``.

        Parameters
        ----------
        theta : array_like, shape (T,), ``theta >= 0``

        Returns
        -------
        ndarray, shape (T, 3, C)
        """
        theta = np.asarray(theta, dtype=float)
        c = self.n_columns
        inside = theta <= self.theta_end
        if np.all(inside):
            return (self.interpolation_matrix(theta) @ self._pairs).reshape(-1, 3, c)
        out = np.empty((theta.shape[0], 3, c))
        if np.any(inside):
            out[inside] = (self.interpolation_matrix(theta[inside]) @ self._pairs).reshape(-1, 3, c)
        tail = theta[~inside] - self.theta_end
        phi = transition(self.stiffness, self.damping, tail)  # (T', 2, 2)
        ez = phi @ self.end_state  # (T', 2, C)
        out[~inside, 0:2] = ez
        out[~inside, 2] = -self.stiffness * ez[:, 0] - self.damping * ez[:, 1]
        return out


@lru_cache(maxsize=64)
def estimate_table_bytes(stiffness, damping, n_basis, alpha_phase) -> int:
    """Memory the :class:`ResponseTable` of these hyperparameters would take (bytes)."""
    probe = ResponseTable.__new__(ResponseTable)
    alpha = float(alpha_phase)
    a = np.array([[0.0, 1.0], [-stiffness, -damping]])
    fastest = max(float(np.max(np.abs(np.linalg.eigvals(a)))), alpha)
    cap = _CAP / fastest
    spacing = 1.0 / (n_basis - 1) if n_basis > 1 else 1.0
    fine = min(spacing / _NODES_PER_BASIS, cap)
    probe.theta_end = max(1.0, -math.log(_PHASE_FLOOR) / alpha)
    count = sum(n for _, _, n in probe._segments(fine, cap, alpha))
    return count * (n_basis + 1) * 8 * 20


@lru_cache(maxsize=16)
def response_table(
    stiffness: float, damping: float, n_basis: int, alpha_phase: float
) -> ResponseTable:
    """The :class:`ResponseTable` for these hyperparameters, built once and cached."""
    return ResponseTable(stiffness, damping, GaussianBasis(n_basis, DiscretePhase(alpha_phase)))


def linear_map(table: ResponseTable, t: np.ndarray, duration: float) -> np.ndarray:
    """Matrix mapping DMP coefficients to positions, velocities and accelerations on a grid.

    With per-dimension coefficients ``c = [u_0 .. u_{N-1}, u_phase, e0, z0, g]`` (the forcing
    column coefficients, the initial offset ``e0 = y0 - g``, the initial scaled velocity
    ``z0 = tau * yd0`` and the goal), the open-loop rollout is ``[y; yd; ydd] = L @ c``.

    Parameters
    ----------
    table : ResponseTable
    t : ndarray, shape (T,)
        Times in seconds from the start of the movement (``t >= 0``).
    duration : float
        ``tau`` in seconds.

    Returns
    -------
    ndarray, shape (3 T, N + 4)
        Rows ``0:T`` give ``y``, ``T:2T`` give ``yd``, ``2T:3T`` give ``ydd``.
    """
    theta = t / duration
    n_t = theta.shape[0]
    n_c = table.n_columns
    forced = table.sample(theta)  # (T, 3, C)
    phi = transition(table.stiffness, table.damping, theta)  # (T, 2, 2)
    out = np.zeros((3, n_t, n_c + 3))
    out[:, :, :n_c] = forced.transpose(1, 0, 2)
    out[0, :, n_c : n_c + 2] = phi[:, 0, :]
    out[1, :, n_c : n_c + 2] = phi[:, 1, :]
    out[2, :, n_c : n_c + 2] = -table.stiffness * phi[:, 0, :] - table.damping * phi[:, 1, :]
    out[0, :, n_c + 2] = 1.0
    out[1] /= duration
    out[2] /= duration**2
    return out.reshape(3 * n_t, n_c + 3)


class ResponsePlan:
    """What :func:`rollout_response` computes from the time grid alone, kept for a grid used
    again: the interval index and the four Hermite weights of each sample inside the table,
    the nodes reached, the transition matrices of the tail and the free response. Computed by
    the same code whether kept or not, so a rollout with a kept plan is bit for bit the one
    without.

    Attributes
    ----------
    theta : ndarray, shape (T,)
        Normalized times ``t / tau``.
    inside : ndarray of bool, shape (T,)
        Samples at ``theta <= theta_end`` (interpolated from the table).
    all_inside : bool
    hermite : tuple or None
        ``(idx, w0, w1, w2, w3, last)`` for the samples inside (None if there are none).
    tail : ndarray, shape (T'', 2, 2), or None
        Transition matrices from the table's end to the samples past it.
    free : ndarray, shape (3, 2, T)
        ``e, z, dz`` of the free response to ``e0`` and ``z0``.
    """

    __slots__ = ("theta", "inside", "all_inside", "hermite", "tail", "free")

    def __init__(self, table: ResponseTable, t: np.ndarray, duration: float):
        k, d = table.stiffness, table.damping
        theta = np.asarray(t, dtype=float) / duration  # (T,)
        inside = theta <= table.theta_end
        all_inside = bool(inside.all())
        th = theta if all_inside else theta[inside]
        hermite = None
        if th.size:
            nodes = table.nodes
            idx = np.searchsorted(nodes, th, side="right") - 1
            np.clip(idx, 0, nodes.size - 2, out=idx)
            h = table.steps[idx]
            s = (th - nodes[idx]) / h
            s2 = s * s
            s3 = s2 * s
            w2 = 3 * s2 - 2 * s3  # Hermite weights h01, h00 = 1 - h01, h10 * h, h11 * h
            w0 = 1 - w2
            w1 = (s - 2 * s2 + s3) * h
            w3 = (s3 - s2) * h
            last = int(idx.max()) + 2  # nodes 0 .. last - 1 are reached
            hermite = (idx, w0, w1, w2, w3, last)
        tail = None if all_inside else transition(k, d, theta[~inside] - table.theta_end)
        phi = transition(k, d, theta)  # (T, 2, 2)
        free = np.empty((3, 2, theta.shape[0]))
        free[0:2] = phi.transpose(1, 2, 0)
        free[2] = -k * free[0] - d * free[1]
        self.theta, self.inside, self.all_inside = theta, inside, all_inside
        self.hermite, self.tail, self.free = hermite, tail, free


def rollout_response(
    table: ResponseTable,
    t: np.ndarray,
    duration: float,
    coef: np.ndarray,
    plan: ResponsePlan | None = None,
):
    """Open-loop rollout ``[y; yd; ydd]`` of coefficients on a grid, without building a map.

    The same trajectory as ``linear_map(table, t, duration) @ coef``, evaluated in the other
    order: the tabulated responses are first combined with the forcing coefficients,
    ``v_j = values[j] @ c_u`` (only the nodes the grid reaches), then interpolated at
    ``theta = t / tau`` by cubic Hermite polynomials on the pairs ``(e, z)``, ``(z, dz)``,
    ``(dz, d2z)``, and the start-state response is added in closed form,

    ``[e, z](theta) = Phi(theta) [e0, z0] + sum_c u_c [e_c, z_c](theta)``,
    ``y = g + e``, ``yd = z / tau``, ``ydd = (-K e_h - D z_h + du) / tau^2``

    (``Phi`` the transition matrix, :func:`transition`). Nothing depends on the grid but the
    interval indices and the four Hermite weights of each sample and the transition matrices
    (:class:`ResponsePlan`), so a grid seen for the first time costs little more than a known
    one; past the table's end (phase below 1e-15) the forced part is the homogeneous response
    of the table's end state. Equal to the map product to rounding (not bit for bit).

    Parameters
    ----------
    table : ResponseTable
    t : ndarray, shape (T,)
        Times in seconds, ``t >= 0``.
    duration : float
        ``tau`` in seconds.
    coef : ndarray, shape (N + 4, M)
        Coefficient columns as for :func:`linear_map` (one per dimension and batch member).
    plan : ResponsePlan, optional
        The grid's plan, if kept from an earlier call on the same ``table``, ``t`` and
        ``duration`` (the result is the same bit for bit).

    Returns
    -------
    ndarray, shape (3, T, M)
        ``y``, ``yd`` and ``ydd``.
    """
    if plan is None:
        plan = ResponsePlan(table, t, duration)
    k, d = table.stiffness, table.damping
    n_c = table.n_columns
    theta, inside, all_inside = plan.theta, plan.inside, plan.all_inside
    m = coef.shape[1]
    forcing = coef[:n_c]  # (C, M)
    out = np.empty((3, m, theta.shape[0]))  # samples last: every operation runs along T
    if plan.hermite is not None:
        idx, w0, w1, w2, w3, last = plan.hermite
        comb = table.values[:last].reshape(-1, n_c) @ forcing  # (J' * 4, M)
        comb = np.ascontiguousarray(comb.reshape(last, 4, m).transpose(1, 2, 0))  # (4, M, J')
        lo = comb.take(idx, axis=2)  # (4, M, T): (e, z, dz, d2z) at the interval's left node
        hi = comb.take(idx + 1, axis=2)
        forced = w0 * lo[0:3] + w1 * lo[1:4] + w2 * hi[0:3] + w3 * hi[1:4]  # (3, M, T)
        if all_inside:
            out = forced
        else:
            out[:, :, inside] = forced
    if not all_inside:
        end = (table.end_state @ forcing)[:, :, None]  # (2, M, 1)
        phi_tail = plan.tail  # (T'', 2, 2)
        e = phi_tail[:, 0, 0] * end[0] + phi_tail[:, 0, 1] * end[1]  # (M, T'')
        z = phi_tail[:, 1, 0] * end[0] + phi_tail[:, 1, 1] * end[1]
        out[0, :, ~inside] = e.T
        out[1, :, ~inside] = z.T
        out[2, :, ~inside] = (-k * e - d * z).T
    out += np.matmul(coef[n_c : n_c + 2].T, plan.free)  # (M, 2) @ (3, 2, T) -> (3, M, T)
    out[0] += coef[n_c + 2, :, None]  # the goal
    out[1] *= 1.0 / duration
    out[2] *= 1.0 / duration**2
    return np.ascontiguousarray(out.transpose(0, 2, 1))

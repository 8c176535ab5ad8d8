"""Linear regression solvers used to learn DMP weights.

All solvers take design matrices and targets as arrays and return weights; they know nothing
about DMPs. Shapes: ``T`` samples, ``K`` regressors, ``D`` output dimensions.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ridge_normal", "ridge", "ridge_operator", "locally_weighted"]


def ridge_normal(gram, rhs, regularization: float, prior=None) -> np.ndarray:
    """Solve ``(G + lam I) w = r + lam w0`` with ``lam = regularization * trace(G) / K``.

    The penalty ``lam * |w - w0|^2`` pulls weights that the data barely determine towards the
    prior ``w0`` (zero by default). Scaling ``lam`` by the mean diagonal of ``G`` makes
    ``regularization`` dimensionless.

    Parameters
    ----------
    gram : ndarray, shape (..., K, K)
        ``A^T A``, symmetric positive semi-definite.
    rhs : ndarray, shape (..., K, D)
        ``A^T y``.
    regularization : float
        Relative ridge strength (``>= 0``).
    prior : ndarray, broadcastable to (..., K, D), optional

    Returns
    -------
    ndarray, shape (..., K, D)
    """
    k = gram.shape[-1]
    lhs = np.array(gram, dtype=float)  # a copy: the diagonal is shifted in place
    diag = np.einsum("...ii->...i", lhs)  # a writable view of the diagonals
    scale = diag.sum(axis=-1, keepdims=True) / k  # (..., 1) mean diagonal
    scale[scale <= 0] = 1.0
    lam = regularization * scale
    diag += lam
    lam = lam[..., None]
    b = rhs if prior is None else rhs + lam * prior
    try:
        return np.linalg.solve(lhs, b)
    except np.linalg.LinAlgError:  # singular without regularization: least-norm solution
        return np.linalg.pinv(lhs) @ b


def ridge(design, target, regularization: float, prior=None) -> np.ndarray:
    """Ridge regression ``w = (A^T A + lam I)^-1 (A^T y + lam w0)``.

    Parameters
    ----------
    design : ndarray, shape (T, K)
    target : ndarray, shape (T, D)
    """
    return ridge_normal(design.T @ design, design.T @ target, regularization, prior)


def ridge_operator(design, weights, regularization: float):
    """The linear maps of weighted ridge regression, for solving many right-hand sides.

    The minimizer of ``sum_q weights_q |design_q @ w - y_q|^2 + lam |w - w0|^2`` with
    ``lam = regularization * trace(A^T W A) / K`` (as in :func:`ridge_normal`) is
    ``w = solve @ y + prior @ w0``. Both maps come from a QR factorization of the stacked
    ``[sqrt(W) A; sqrt(lam) I]``, which avoids squaring the condition number the way the
    normal equations do; without regularization, from the pseudo-inverse (least-norm
    solution).

    Parameters
    ----------
    design : ndarray, shape (Q, K)
    weights : ndarray, shape (Q,)
        Non-negative weights of the rows (quadrature weights, for instance).
    regularization : float
        Relative ridge strength (``>= 0``).

    Returns
    -------
    solve : ndarray, shape (K, Q)
    prior : ndarray, shape (K, K)
    """
    from scipy.linalg import solve_triangular

    n_rows, k = design.shape
    root = np.sqrt(weights)
    scaled = root[:, None] * design  # (Q, K)
    lam = regularization * float(np.sum(scaled * scaled)) / k
    if lam <= 0:
        return np.linalg.pinv(scaled) * root, np.zeros((k, k))
    q, r = np.linalg.qr(np.vstack([scaled, math.sqrt(lam) * np.eye(k)]))  # reduced QR
    maps = solve_triangular(r, q.T)  # (K, Q + K) = R^-1 Q^T
    return maps[:, :n_rows] * root, maps[:, n_rows:] * math.sqrt(lam)


def locally_weighted(psi, s, target, prior=None) -> np.ndarray:
    """Locally weighted regression, one weight per basis (Schaal & Atkeson 1998).

    ``w_i = s^T Gamma_i f / s^T Gamma_i s`` with ``Gamma_i = diag(psi_i(x_t))`` (Ijspeert et al.
    2013, Eq. 2.14). A basis with no support in the data keeps the prior (zero by default).

    Parameters
    ----------
    psi : ndarray, shape (T, K)
        Unnormalized basis activations.
    s : ndarray, shape (T,) or (T, D)
        Regressor per sample (the phase, times ``g - y0`` for the Ijspeert form).
    target : ndarray, shape (T, D)

    Returns
    -------
    ndarray, shape (K, D)
    """
    if s.ndim == 1:
        s = s[:, None]
    num = psi.T @ (s * target)  # (K, D)
    den = np.broadcast_to(psi.T @ (s * s), num.shape)  # (K, D)
    out = np.zeros(num.shape) if prior is None else np.broadcast_to(prior, num.shape).copy()
    ok = den > 1e-300
    out[ok] = num[ok] / den[ok]
    return out

"""Normalized Gaussian basis functions of the discrete phase.

Forcing term of Ijspeert et al. 2013 (Eq. 2.3), without the amplitude factor:

    f(x) = sum_i psi_i(x) w_i / sum_i psi_i(x) * x,     psi_i(x) = exp(-h_i (x - c_i)^2)

:meth:`GaussianBasis.features` returns the regressors ``b_i(x) = x psi_i / sum_j psi_j`` so
that ``f = b @ w``. Centres are equally spaced in normalized time,
``c_i = exp(-alpha_x * theta_i)`` with ``theta_i = linspace(0, 1, N)``; widths follow the
Schaal-lab rule ``h_i = 1 / (2 (0.55 (c_{i+1} - c_i))^2)``, the last width repeating the one
before. The normalization is computed in log space (max-subtracted) so it never divides zero by
zero, and values that would be subnormal are flushed to zero.
"""

from __future__ import annotations

import numpy as np

from ._checks import count
from .phase import DiscretePhase

__all__ = ["GaussianBasis"]

_FLUSH = -700.0  # exp(-700) ~ 1e-304: below this a normalized weight is set to 0


class GaussianBasis:
    """``n_basis`` normalized Gaussians in the phase ``x``.

    Parameters
    ----------
    n_basis : int
        Number of basis functions ``N >= 1``.
    phase : DiscretePhase
        The canonical system whose decay places the centres.
    """

    def __init__(self, n_basis: int, phase: DiscretePhase):
        self.n_basis = count(n_basis, "n_basis", minimum=1)
        self.phase = phase
        theta_c = np.linspace(0.0, 1.0, self.n_basis)
        self.centers = phase.value(theta_c)  # (K,)
        if self.n_basis > 1:
            spacing = np.abs(np.diff(self.centers))
            spacing = np.append(spacing, spacing[-1])
            self.widths = 1.0 / (2.0 * (0.55 * spacing) ** 2)  # (K,)
        else:
            self.widths = np.ones(1)
        #: normalized weights of the bases in the limit x -> 0
        self.limit_weights = self._softmax(-self.widths * self.centers**2)

    @staticmethod
    def _softmax(logits):
        shifted = logits - logits.max(axis=-1, keepdims=True)
        e = np.exp(np.maximum(shifted, _FLUSH))
        e[shifted < _FLUSH] = 0.0
        return e / e.sum(axis=-1, keepdims=True)

    @property
    def theta_spacing(self) -> float:
        """Spacing of the centres in normalized time (1 for a single basis)."""
        return 1.0 / (self.n_basis - 1) if self.n_basis > 1 else 1.0

    def features(self, x) -> np.ndarray:
        """Regressors ``b_i(x) = x psi_i(x) / sum_j psi_j(x)``.

        Parameters
        ----------
        x : array_like, shape (...,)
            Phase values in (0, 1].

        Returns
        -------
        ndarray, shape (..., K)
        """
        x = np.asarray(x, dtype=float)[..., None]  # (..., 1)
        return x * self._softmax(-self.widths * (x - self.centers) ** 2)

    def features_and_rate(self, theta) -> tuple[np.ndarray, np.ndarray]:
        """Regressors and their derivative with respect to normalized time.

        With ``p_i`` the normalized weights and ``l_i = -h_i (x - c_i)^2``:
        ``db_i/dx = p_i + x p_i (l_i' - sum_j p_j l_j')`` and ``dx/dtheta = -alpha_x x``.

        Parameters
        ----------
        theta : array_like, shape (T,)

        Returns
        -------
        b, db_dtheta : ndarray, shape (T, K)
        """
        x = self.phase.value(theta)[..., None]  # (T, 1)
        p = self._softmax(-self.widths * (x - self.centers) ** 2)  # (T, K)
        dl = -2.0 * self.widths * (x - self.centers)  # (T, K)
        db_dx = p + x * p * (dl - np.sum(p * dl, axis=-1, keepdims=True))
        return x * p, (-self.phase.alpha * x) * db_dx

    def __repr__(self) -> str:
        return f"GaussianBasis(n_basis={self.n_basis}, {self.phase!r})"

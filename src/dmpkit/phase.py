"""Canonical systems: the phase that drives a DMP's forcing term.

The discrete phase (Ijspeert et al. 2013, Eq. 2.2) obeys ``tau * x' = -alpha_x * x`` with
``x(0) = 1``, so in normalized time ``theta = t / tau`` it is ``x(theta) = exp(-alpha_x * theta)``.
dmpkit works in normalized time throughout: the phase, and hence everything derived from it,
does not depend on the duration ``tau``.
"""

from __future__ import annotations

import math

import numpy as np

from ._checks import positive
from .errors import InvalidInputError

__all__ = ["DiscretePhase", "PHASE_AT_END"]

#: Phase value reached at ``t = tau`` with the default decay rate (1 %).
PHASE_AT_END = 0.01
#: decay rates accepted (the phase is exp(-alpha) at t = tau)
MIN_ALPHA, MAX_ALPHA = 1e-3, 100.0


class DiscretePhase:
    """Exponentially decaying phase ``x(theta) = exp(-alpha * theta)``, ``theta = t / tau``.

    Parameters
    ----------
    alpha : float, optional
        Decay rate ``alpha_x``. Default ``-ln(0.01) ~= 4.605``: the phase is at 1 % when
        ``t = tau`` (Ijspeert et al. 2013).
    """

    def __init__(self, alpha: float | None = None):
        self.alpha = -math.log(PHASE_AT_END) if alpha is None else positive(alpha, "alpha_phase")
        if not MIN_ALPHA <= self.alpha <= MAX_ALPHA:
            raise InvalidInputError(
                f"alpha_phase must be in [{MIN_ALPHA:g}, {MAX_ALPHA:g}] (the phase at t = duration "
                f"is exp(-alpha_phase): below, it has barely decayed; above, the basis centres "
                f"underflow), got {self.alpha:.3g}"
            )

    def value(self, theta):
        """Phase ``x`` at normalized times ``theta`` (any shape)."""
        return np.exp(-self.alpha * np.asarray(theta, dtype=float))

    def theta(self, x):
        """Normalized time at which the undisturbed phase equals ``x`` (inverse of value)."""
        return -np.log(x) / self.alpha

    def __repr__(self) -> str:
        return f"DiscretePhase(alpha={self.alpha:.6g})"

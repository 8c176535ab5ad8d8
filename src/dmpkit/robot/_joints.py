"""What every robot model of :mod:`dmpkit.robot` offers about its joints: shape checks of a
configuration, the joint-limit test and uniform samples within the limits.

A model mixes in :class:`JointSpace` and sets ``n_joints``, ``lower`` and ``upper`` (shape
``(n_joints,)``).
"""

from __future__ import annotations

import numpy as np

from .._checks import as_array
from ..errors import InvalidInputError

__all__ = ["JointSpace"]


class JointSpace:
    """Joint-space checks shared by :class:`~dmpkit.robot.kinematics.Kinematics` and
    :class:`~dmpkit.robot.planar.PlanarArm`."""

    n_joints: int
    lower: np.ndarray
    upper: np.ndarray

    def _joint_hint(self) -> str:
        """Added to a shape error after the expected shape (e.g. the joint names)."""
        return ""

    def check_q(self, q, name: str = "q") -> np.ndarray:
        """``q`` as a finite float vector of the chain's size (else InvalidInputError)."""
        arr = as_array(q, name)
        if arr.shape[-1:] != (self.n_joints,):
            raise InvalidInputError(
                f"{name} must have shape (..., {self.n_joints}){self._joint_hint()}, "
                f"got {arr.shape}"
            )
        return arr

    def within_limits(self, q, tol: float = 1e-9) -> bool:
        """Whether every joint of ``q`` is within its limits (``tol`` of slack)."""
        q = self.check_q(q)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    def random_configuration(self, rng=None, size=None) -> np.ndarray:
        """Uniform samples within the joint limits, shape ``(n,)`` or ``(size, n)``."""
        rng = np.random.default_rng(rng)
        shape = (self.n_joints,) if size is None else (size, self.n_joints)
        return rng.uniform(self.lower, self.upper, shape)

"""What every robot model of :mod:`dmpkit.robot` offers about its joints: shape checks of a
configuration, the joint-limit test and uniform samples within the limits.

A model mixes in :class:`JointSpace` and sets ``n_joints``, ``lower`` and ``upper`` (shape
``(n_joints,)``).
"""

from __future__ import annotations

import numpy as np

from .._checks import as_array
from ..errors import InvalidInputError

__all__ = ["JointSpace", "LIMIT_TOLERANCE", "check_limits"]

#: how far (rad, or m for a prismatic joint) a configuration that dmpkit puts a robot in
#: (``KinematicRobot(q0=...)``, ``PybulletArm(q0=...)`` and ``reset``, ``from_urdf(q_fixed=...)``)
#: may lie outside a joint's limits: rounding of the limits (a URDF's 2.8973, a float32
#: copy), not a configuration past them. Beyond it: InvalidInputError naming the joint.
LIMIT_TOLERANCE = 1e-6


def check_limits(q, lower, upper, names, label: str) -> np.ndarray:
    """``q`` (finite, shape (n,)) clipped into ``[lower, upper]`` if no joint lies more than
    :data:`LIMIT_TOLERANCE` outside its limits, else InvalidInputError naming the first such
    joint (``names[i]``), its value and its limits. Infinite limits are no limits."""
    q = np.asarray(q, dtype=float)
    lo = np.asarray(lower, dtype=float)
    hi = np.asarray(upper, dtype=float)
    bad = np.flatnonzero((q < lo - LIMIT_TOLERANCE) | (q > hi + LIMIT_TOLERANCE))
    if bad.size:
        i = int(bad[0])
        more = f" (and {bad.size - 1} more joints)" if bad.size > 1 else ""
        raise InvalidInputError(
            f"{label}: joint {names[i]!r} = {q[i]:.6g} lies outside its limits "
            f"[{lo[i]:.6g}, {hi[i]:.6g}]{more}"
        )
    return np.minimum(np.maximum(q, lo), hi)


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

    def check_configuration(self, q, name: str = "q") -> np.ndarray:
        """``q`` as a finite (n,) float vector within the joint limits (up to
        :data:`LIMIT_TOLERANCE`, then clipped into them), else InvalidInputError naming the
        joint: the one rule for a configuration a robot is put in (commands are clipped)."""
        arr = self.check_q(q, name)
        if arr.shape != (self.n_joints,):
            raise InvalidInputError(
                f"{name} must have shape ({self.n_joints},){self._joint_hint()}, got {arr.shape}"
            )
        names = getattr(self, "joint_names", None) or [f"joint {i + 1}" for i in range(arr.size)]
        return check_limits(arr, self.lower, self.upper, names, name)

    def within_limits(self, q, tol: float = 1e-9) -> bool:
        """Whether every joint of ``q`` is within its limits (``tol`` of slack)."""
        q = self.check_q(q)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    def random_configuration(self, rng=None, size=None) -> np.ndarray:
        """Uniform samples within the joint limits, shape ``(n,)`` or ``(size, n)``."""
        rng = np.random.default_rng(rng)
        shape = (self.n_joints,) if size is None else (size, self.n_joints)
        return rng.uniform(self.lower, self.upper, shape)

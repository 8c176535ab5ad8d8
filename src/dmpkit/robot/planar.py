"""A planar N-link arm built in code, with analytic inverse kinematics for two links.

Revolute joints about the plane's normal, link ``i`` of length ``l_i``, absolute angles
``phi_i = q_1 + ... + q_i``:

    p(q) = base + sum_i l_i (cos phi_i, sin phi_i)
    J(q)[:, j] = sum_{i >= j} l_i (-sin phi_i, cos phi_i)

Two links (the law of cosines, e.g. Siciliano et al. 2009, "Robotics", section 2.12.1):

    c2 = (x^2 + y^2 - l1^2 - l2^2) / (2 l1 l2),   q2 = +-acos(c2)
    q1 = atan2(y, x) - atan2(l2 sin q2, l1 + l2 cos q2)

``elbow="down"`` takes ``q2 >= 0`` (the elbow on the clockwise side of the line from the base
to the target), ``elbow="up"`` takes ``q2 <= 0``.
"""

from __future__ import annotations

import math

import numpy as np

from .._checks import as_array, choice
from ..errors import InvalidInputError
from ._joints import JointSpace

__all__ = ["PlanarArm"]


class PlanarArm(JointSpace):
    """Planar serial arm with ``len(lengths)`` revolute joints.

    Parameters
    ----------
    lengths : sequence of float
        Link lengths in metres (positive).
    lower, upper : array_like (n,), optional
        Joint limits in radians (default ``-pi``, ``pi``).
    velocity_limit : array_like (n,) or float, optional
        Joint velocity limits in rad/s (default 3).
    base : array_like (2,), optional
        Position of the first joint (default the origin).

    Attributes
    ----------
    joint_names, n_joints, lower, upper, velocity_limit, home
        The same attributes as :class:`~dmpkit.robot.kinematics.Kinematics`, so the IK and the
        execution loop take either. The task space is the 2-D tip position.
    """

    task_dim = 2

    def __init__(self, lengths, *, lower=None, upper=None, velocity_limit=None, base=None):
        lengths = as_array(lengths, "lengths", ndim=1)
        if lengths.size < 1 or np.any(lengths <= 0):
            raise InvalidInputError(f"lengths must be positive link lengths, got {lengths}")
        self.lengths = lengths.copy()
        n = lengths.size
        self.n_joints = n
        self.joint_names = [f"joint_{i + 1}" for i in range(n)]
        self.lower = self._per_joint(-np.pi if lower is None else lower, "lower")
        self.upper = self._per_joint(np.pi if upper is None else upper, "upper")
        if np.any(self.lower >= self.upper):
            raise InvalidInputError("lower must be below upper for every joint")
        self.velocity_limit = self._per_joint(
            3.0 if velocity_limit is None else velocity_limit, "velocity_limit"
        )
        if np.any(self.velocity_limit <= 0):
            raise InvalidInputError("velocity_limit must be positive")
        self.base = np.zeros(2) if base is None else as_array(base, "base")
        if self.base.shape != (2,):
            raise InvalidInputError(f"base must have shape (2,), got {self.base.shape}")
        self.home = np.clip(np.zeros(n), self.lower, self.upper)
        self._tri = np.triu(np.ones((n, n)))  # row j sums links j..n-1 (suffix sums)

    def _per_joint(self, value, name):
        v = as_array(value, name)
        if v.ndim == 0:
            v = np.full(self.n_joints, float(v))
        if v.shape != (self.n_joints,):
            raise InvalidInputError(f"{name} must have shape ({self.n_joints},), got {v.shape}")
        return v.astype(float)

    @property
    def reach(self) -> float:
        """Largest distance from the base the tip can reach."""
        return float(self.lengths.sum())

    def __repr__(self) -> str:
        return f"PlanarArm(lengths={self.lengths.tolist()})"

    # -- kinematics ----------------------------------------------------------------------
    def points(self, q) -> np.ndarray:
        """Positions of the base, every joint and the tip: ``(..., n + 1, 2)`` (for drawing)."""
        q = self.check_q(q)
        phi = np.cumsum(q, axis=-1)  # (..., n)
        steps = self.lengths[:, None] * np.stack([np.cos(phi), np.sin(phi)], -1)  # (..., n, 2)
        pts = np.cumsum(steps, axis=-2) + self.base  # (..., n, 2)
        base = np.broadcast_to(self.base, (*q.shape[:-1], 1, 2))
        return np.concatenate([base, pts], axis=-2)

    def forward(self, q) -> np.ndarray:
        """Tip position ``(2,)`` (or ``(..., 2)``)."""
        q = self.check_q(q)
        phi = np.cumsum(q, axis=-1)
        return self.base + np.stack(
            [np.cos(phi) @ self.lengths, np.sin(phi) @ self.lengths], axis=-1
        )

    def jacobian(self, q) -> np.ndarray:
        """``(2, n)``: ``J[:, j] = sum_{i >= j} l_i (-sin phi_i, cos phi_i)``."""
        q = self.check_q(q)
        if q.ndim != 1:
            raise InvalidInputError(f"q must have shape ({self.n_joints},), got {q.shape}")
        return self._fj(q)[1]

    def _fj(self, q):
        phi = np.cumsum(q)
        lc = self.lengths * np.cos(phi)
        ls = self.lengths * np.sin(phi)
        # suffix sums: column j sums links j..n-1
        sc = self._tri @ lc
        ss = self._tri @ ls
        return self.base + np.array([sc[0], ss[0]]), np.array([-ss, sc])

    def forward_and_jacobian(self, q):
        """Tip position ``(2,)`` and Jacobian ``(2, n)`` in one pass."""
        q = self.check_q(q)
        if q.ndim != 1:
            raise InvalidInputError(f"q must have shape ({self.n_joints},), got {q.shape}")
        return self._fj(q)

    position_and_jacobian = _fj  # unchecked hot path used by the IK

    def inverse(self, target, elbow: str = "up") -> tuple[np.ndarray, bool]:
        """Analytic IK of a two-link arm: joint angles ``(2,)`` and whether the target is reachable.

        Parameters
        ----------
        target : array_like (2,)
            Tip position.
        elbow : {"up", "down"}
            ``"up"``: ``q2 <= 0``; ``"down"``: ``q2 >= 0``.

        Returns
        -------
        q : ndarray (2,)
            Angles in ``(-pi, pi]``. For an unreachable target (farther than ``l1 + l2`` or
            nearer than ``|l1 - l2|``), the angles reach the nearest reachable point on the
            ray from the base through the target (the documented clamp): the arm stretched
            towards it, or folded. For a target on the base itself (only reachable when
            ``l1 == l2``) the first link points along +x.
        reachable : bool
            False when the target was clamped. Joint limits are not applied here: compare with
            :meth:`within_limits`.
        """
        if self.n_joints != 2:
            raise InvalidInputError(
                f"analytic inverse kinematics is for two links; this arm has {self.n_joints} "
                "(use dmpkit.robot.ik.solve_pose)"
            )
        choice(elbow, "elbow", ("up", "down"))
        p = as_array(target, "target")
        if p.shape != (2,):
            raise InvalidInputError(f"target must have shape (2,), got {p.shape}")
        x, y = (p - self.base).tolist()
        l1, l2 = self.lengths.tolist()
        r = math.hypot(x, y)
        lo, hi = abs(l1 - l2), l1 + l2
        reachable = lo - 1e-12 <= r <= hi + 1e-12
        r_c = min(max(r, lo), hi)
        heading = math.atan2(y, x) if r > 0 else 0.0
        c2 = (r_c * r_c - l1 * l1 - l2 * l2) / (2 * l1 * l2)
        c2 = min(1.0, max(-1.0, c2))
        q2 = math.acos(c2) * (1.0 if elbow == "down" else -1.0)
        q1 = heading - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
        q1 = math.atan2(math.sin(q1), math.cos(q1))
        return np.array([q1, q2]), bool(reachable)

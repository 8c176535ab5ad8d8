"""Robots that need no download: the URDFs that ship inside the pybullet wheel (``pybullet_data``).

* :func:`panda` -- Franka Emika Panda, 7 joints (``franka_panda/panda.urdf``; the fingers are
  locked, open).
* :func:`iiwa` -- KUKA LBR iiwa 14, 7 joints (``kuka_iiwa/model.urdf``).
* :func:`two_joint` -- a planar two-joint arm with 1 m links (``TwoJointRobot_w_fixedJoints.urdf``).

For a planar N-link arm built in code (with analytic inverse kinematics), see
:class:`dmpkit.robot.planar.PlanarArm`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InvalidInputError
from .kinematics import Kinematics

__all__ = [
    "data_path",
    "panda",
    "iiwa",
    "two_joint",
    "PANDA_URDF",
    "IIWA_URDF",
    "TWO_JOINT_URDF",
    "PANDA_READY",
    "IIWA_READY",
]

PANDA_URDF = "franka_panda/panda.urdf"
IIWA_URDF = "kuka_iiwa/model.urdf"
TWO_JOINT_URDF = "TwoJointRobot_w_fixedJoints.urdf"

#: Panda's usual "ready" configuration (elbow bent, hand pointing down)
PANDA_READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
#: an iiwa configuration away from its singularities
IIWA_READY = np.array([0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0])

PANDA_TIPS = ("panda_hand", "panda_grasptarget", "panda_link8", "panda_link7")


def data_path(relative: str = "") -> Path:
    """A path inside ``pybullet_data`` (installed with pybullet, the ``robot`` extra)."""
    try:
        import pybullet_data
    except ImportError:  # pragma: no cover - the extra is installed in the tests
        raise ImportError(
            "dmpkit.robot.models needs pybullet_data: pip install 'dmpkit[robot]'"
        ) from None
    return Path(pybullet_data.getDataPath()) / relative


def panda(tip: str = "panda_hand", *, finger_opening: float = 0.04) -> Kinematics:
    """Franka Emika Panda, the 7 arm joints active.

    Parameters
    ----------
    tip : str
        ``"panda_hand"`` (the flange with the hand's rotation, default), ``"panda_grasptarget"``
        (between the fingertips, 0.105 m further along the hand's z axis), ``"panda_link8"`` (the
        flange) or any other frame of the URDF.
    finger_opening : float
        Where the (locked) finger joints sit, metres in [0, 0.04].
    """
    if not 0.0 <= float(finger_opening) <= 0.04:
        raise InvalidInputError(f"finger_opening must lie in [0, 0.04] m, got {finger_opening}")
    try:
        arm = Kinematics.from_urdf(
            data_path(PANDA_URDF),
            tip,
            joints=[f"panda_joint{i}" for i in range(1, 8)],
            q_fixed={
                "panda_finger_joint1": float(finger_opening),
                "panda_finger_joint2": float(finger_opening),
            },
        )
    except InvalidInputError as exc:
        if "does not move the tip" not in str(exc):
            raise
        raise InvalidInputError(
            f"tip: {tip!r} is not moved by all 7 arm joints; models.panda needs a tip at or "
            "past panda_link7 (e.g. 'panda_hand', 'panda_link8', 'panda_grasptarget'); for a "
            "shorter chain use Kinematics.from_urdf(models.data_path(models.PANDA_URDF), tip)"
        ) from None
    arm.home = PANDA_READY.copy()
    return arm


def iiwa(tip: str = "lbr_iiwa_link_7") -> Kinematics:
    """KUKA LBR iiwa, 7 joints, tip at the flange link ``lbr_iiwa_link_7``."""
    arm = Kinematics.from_urdf(data_path(IIWA_URDF), tip)
    arm.home = IIWA_READY.copy()
    return arm


def two_joint(tip: str = "link_23_cyl") -> Kinematics:
    """pybullet's planar two-joint robot (links of 1 m, joint axes along z, limits +-3 rad).

    The tip ``link_23_cyl`` is the end of the second link; the arm moves in the plane
    ``z = 0.125`` m.
    """
    return Kinematics.from_urdf(data_path(TWO_JOINT_URDF), tip)

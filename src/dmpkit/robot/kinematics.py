"""Serial-chain kinematics from a URDF, computed by Pinocchio.

dmpkit does not parse URDF files or compute kinematics itself: :class:`Kinematics` wraps a
Pinocchio model (Carpentier et al. 2019, "The Pinocchio C++ library", SII) reduced to the joints
that move one *tip* frame, and adds what a DMP executor needs around it: the chain's joint limits
and velocity limits, poses as dmpkit's ``Pose`` points, world-aligned Jacobians, input checks.

Conventions
-----------
* A pose is an ndarray ``(7,)``: position ``(x, y, z)`` in metres and the unit quaternion
  ``(qw, qx, qy, qz)`` (scalar first, ``qw >= 0``), the same layout as :class:`dmpkit.spaces.Pose`.
* Poses are those of the tip frame in the *world*: ``world_T_tip = placement * base_T_tip``,
  where ``placement`` (default identity) is where the chain's base frame sits in the world.
* Jacobians are ``(6, n)``, rows ``[linear; angular]``: the velocity of the tip frame's origin and
  its angular velocity, both expressed in world axes (Pinocchio's ``LOCAL_WORLD_ALIGNED``),
  ``[v; omega] = J(q) qd``. This is the Jacobian whose angular part matches the world-frame
  angular velocity of :mod:`dmpkit.spaces` (``dq/dt = 1/2 (0, omega) q``).
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pinocchio as pin

from .._checks import as_array
from ..errors import InvalidInputError
from ._joints import LIMIT_TOLERANCE, JointSpace

__all__ = ["Kinematics", "pose_from_matrix", "matrix_from_pose"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _quat_from_rotation(r: np.ndarray) -> list[float]:
    """(w, x, y, z) of a rotation matrix, ``w >= 0`` (Pinocchio's Eigen conversion)."""
    x, y, z, w = pin.Quaternion(r).coeffs()
    if w < 0:
        return [-w, -x, -y, -z]
    return [w, x, y, z]


def pose_from_matrix(m) -> np.ndarray:
    """Pose ``(x, y, z, qw, qx, qy, qz)`` of a homogeneous transform ``(4, 4)``."""
    m = as_array(m, "matrix", ndim=2)
    if m.shape != (4, 4):
        raise InvalidInputError(f"matrix must have shape (4, 4), got {m.shape}")
    return np.array([*m[:3, 3], *_quat_from_rotation(m[:3, :3])])


def matrix_from_pose(pose) -> np.ndarray:
    """Homogeneous transform ``(4, 4)`` of a pose ``(x, y, z, qw, qx, qy, qz)``."""
    p = _as_pose(pose, "pose")
    w, x, y, z = p[3:]
    out = np.eye(4)
    out[:3, :3] = pin.Quaternion(w, x, y, z).toRotationMatrix()
    out[:3, 3] = p[:3]
    return out


def _as_pose(value, name: str) -> np.ndarray:
    p = as_array(value, name)
    if p.shape != (7,):
        raise InvalidInputError(
            f"{name} must be a pose (x, y, z, qw, qx, qy, qz) of shape (7,), got {p.shape}"
        )
    n = math.sqrt(float(p[3:] @ p[3:]))
    if abs(n - 1.0) > 1e-6:
        raise InvalidInputError(f"{name}: the quaternion part must have unit norm, got {n:.6g}")
    return np.concatenate([p[:3], p[3:] / n])


def _se3(value, name: str) -> pin.SE3:
    """An SE3 from a pose (7,) or a homogeneous matrix (4, 4)."""
    if isinstance(value, pin.SE3):
        return value.copy()
    arr = as_array(value, name)
    if arr.shape == (4, 4):
        rot = arr[:3, :3]
        if np.abs(rot @ rot.T - np.eye(3)).max() > 1e-6 or np.linalg.det(rot) < 0:
            raise InvalidInputError(f"{name}: the rotation block is not a rotation matrix")
        return pin.SE3(rot.copy(), arr[:3, 3].copy())
    p = _as_pose(arr, name)
    w, x, y, z = p[3:]
    return pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(), p[:3].copy())


def _load_model(urdf, name: str) -> tuple[pin.Model, str]:
    """Build the full Pinocchio model of a URDF file path or an XML string."""
    text = str(urdf) if isinstance(urdf, str | Path) else None
    if text is None:
        raise InvalidInputError(f"{name} must be a path or a URDF XML string, got {type(urdf)}")
    if text.lstrip().startswith("<"):
        try:
            return pin.buildModelFromXML(text), "<string>"
        except (ValueError, RuntimeError) as exc:
            raise InvalidInputError(f"{name}: not a valid URDF document ({exc})") from None
    path = Path(text)
    if not path.is_file():
        raise InvalidInputError(f"{name}: URDF file not found: {path}")
    try:
        return pin.buildModelFromUrdf(str(path)), str(path)
    except (ValueError, RuntimeError) as exc:
        raise InvalidInputError(f"{name}: {path} is not a valid URDF model ({exc})") from None


class Kinematics(JointSpace):
    """Forward kinematics and Jacobians of the chain that moves one tip frame.

    Build it with :meth:`from_urdf`. The *active* joints (the ones dmpkit commands) are, by
    default, every one-degree-of-freedom joint between the base frame and the tip; the others
    (a gripper's fingers, joints of other branches) are locked at ``q_fixed``. Pinocchio's
    ``buildReducedModel`` removes the locked joints, so every call works on ``n`` numbers.

    Attributes
    ----------
    joint_names : list of str
        The active joints, root to tip.
    n_joints : int
    lower, upper : ndarray (n,)
        Position limits from the URDF (radians or metres).
    velocity_limit : ndarray (n,)
        Velocity limits from the URDF (rad/s or m/s).
    home : ndarray (n,)
        A default configuration (the middle of the limits unless a model sets another).
    tip, base : str
        Frame names. ``base`` is the model's root when not given.
    placement : ndarray (4, 4)
        Pose of the base frame in the world (settable: a (4, 4) matrix or a (7,) pose).
    model, data : pinocchio.Model, pinocchio.Data
        The reduced model (for anything this class does not wrap).

    Examples
    --------
    >>> from dmpkit.robot import models
    >>> arm = models.panda()
    >>> pose, jac = arm.forward_and_jacobian(arm.home)     # (7,), (6, 7)
    """

    def __init__(self, model: pin.Model, tip: str, *, base: str | None = None, source: str = ""):
        self.model = model
        self.data = model.createData()
        self.source = source
        if not model.existFrame(tip):
            raise InvalidInputError(
                f"tip: unknown frame {tip!r}; frames are {', '.join(self.frame_names)}"
            )
        self.tip = tip
        self._fid = model.getFrameId(tip)
        self.n_joints = int(model.nq)
        if model.nq != model.nv:
            raise InvalidInputError("the active joints must be revolute or prismatic (nq == nv)")
        self.joint_names = [model.names[i] for i in range(1, model.njoints)]
        self.lower = np.array(model.lowerPositionLimit, dtype=float)
        self.upper = np.array(model.upperPositionLimit, dtype=float)
        self.velocity_limit = np.array(model.velocityLimit, dtype=float)
        self.home = np.clip(np.zeros(self.n_joints), self.lower, self.upper)
        # base frame: constant, since no active joint lies upstream of it (checked in from_urdf)
        if base is None:
            base = model.frames[0].name if model.nframes else "universe"
            root = pin.SE3.Identity()
        else:
            if not model.existFrame(base):
                raise InvalidInputError(
                    f"base: unknown frame {base!r}; frames are {', '.join(self.frame_names)}"
                )
            pin.framesForwardKinematics(model, self.data, pin.neutral(model))
            root = self.data.oMf[model.getFrameId(base)].copy()
        self.base = base
        # a live reference to the tip's placement in ``data`` (updated by every kinematics
        # call on this object; ``data`` is never replaced)
        self._oMtip = self.data.oMf[self._fid]
        self._last = self._oMtip
        self._root_inv = root.inverse()
        self._placement = pin.SE3.Identity()
        self._update_offset()

    # -- construction --------------------------------------------------------------------
    @classmethod
    def from_urdf(
        cls,
        urdf,
        tip: str,
        *,
        base: str | None = None,
        joints=None,
        q_fixed=None,
    ) -> Kinematics:
        """Kinematics of the chain from ``base`` to ``tip`` of a URDF.

        Parameters
        ----------
        urdf : str or Path
            Path of a ``.urdf`` file, or the URDF XML itself (a string starting with ``<``).
            Meshes are not loaded.
        tip : str
            The frame whose pose is computed (any URDF link or joint name).
        base : str, optional
            A frame upstream of the tip the poses are expressed in (default: the model root).
        joints : sequence of str, optional
            Names of the active joints (default: every 1-DOF joint between base and tip).
            Each must move the tip and lie downstream of ``base``, listed once, in the order of
            the chain from the base to the tip (the order of ``q``).
        q_fixed : dict or array_like, optional
            Positions of the locked joints: ``{name: value}`` (locked joints only), or a vector
            over all the model's joints (Pinocchio's ``nq``), within the joints' limits.
            Default: 0 (clipped into the joint's limits).

        Raises
        ------
        InvalidInputError
            A missing or malformed URDF, an unknown frame or joint name, a joint that does not
            move the tip, joints repeated or out of chain order, a locked-joint value of the
            wrong shape, outside its limits or given for an active joint.
        """
        full, source = _load_model(urdf, "urdf")
        for name, what in ((tip, "tip"), (base, "base")):
            if name is not None and not full.existFrame(name):
                names = ", ".join(f.name for f in full.frames)
                raise InvalidInputError(f"{what}: unknown frame {name!r}; frames are {names}")
        tip_joint = full.frames[full.getFrameId(tip)].parentJoint
        chain = [j for j in full.supports[tip_joint].tolist() if j != 0]
        upstream: list[int] = []
        if base is not None:
            base_joint = full.frames[full.getFrameId(base)].parentJoint
            upstream = [j for j in full.supports[base_joint].tolist() if j != 0]
            if not set(upstream) <= set(chain):
                raise InvalidInputError(f"base: frame {base!r} is not upstream of tip {tip!r}")
        candidates = [j for j in chain if j not in upstream]
        if joints is None:
            active = [j for j in candidates if full.nqs[j] == 1 and full.nvs[j] == 1]
        else:
            if isinstance(joints, str):
                joints = [joints]
            active = []
            for name in joints:
                if not isinstance(name, str) or not full.existJointName(name):
                    names = ", ".join(full.names[1:])
                    raise InvalidInputError(f"joints: unknown joint {name!r}; joints are {names}")
                j = full.getJointId(name)
                if j not in candidates:
                    raise InvalidInputError(
                        f"joints: {name!r} does not move the tip {tip!r}"
                        + (f" below base {base!r}" if base else "")
                    )
                if full.nqs[j] != 1 or full.nvs[j] != 1:
                    raise InvalidInputError(
                        f"joints: {name!r} is not a revolute or prismatic joint (nq={full.nqs[j]})"
                    )
                if j in active:
                    raise InvalidInputError(f"joints: {name!r} is listed twice")
                active.append(j)
            if active != sorted(active):
                order = [full.names[j] for j in sorted(active)]
                raise InvalidInputError(
                    f"joints must follow the chain from the base to the tip: {order}, "
                    f"got {list(joints)}"
                )
        if not active:
            raise InvalidInputError(f"tip: no movable joint between the base and {tip!r}")
        q_ref = _fixed_configuration(full, q_fixed, active)
        locked = [j for j in range(1, full.njoints) if j not in active]
        model = pin.buildReducedModel(full, locked, q_ref) if locked else full
        return cls(model, tip, base=base, source=source)

    def __deepcopy__(self, memo):
        """A copy with its own Pinocchio data (the live tip reference re-bound to it)."""
        new = object.__new__(type(self))
        memo[id(self)] = new
        for key, value in self.__dict__.items():
            if key not in ("_oMtip", "_last"):
                setattr(new, key, copy.deepcopy(value, memo))
        new._oMtip = new._last = new.data.oMf[new._fid]
        return new

    # -- names and placement -------------------------------------------------------------
    @property
    def frame_names(self) -> list[str]:
        return [f.name for f in self.model.frames]

    @property
    def placement(self) -> np.ndarray:
        return self._placement.homogeneous.copy()

    @placement.setter
    def placement(self, value) -> None:
        self._placement = _se3(value, "placement")
        self._update_offset()

    def _update_offset(self):
        off = self._placement * self._root_inv
        self._offset = off
        self._identity = bool(np.abs(off.homogeneous - np.eye(4)).max() == 0.0)
        self._r_off = off.rotation.copy()
        self._p_off = off.translation.copy()
        self._r6 = np.zeros((6, 6))  # blockdiag(R, R): rotates [v; omega] into the world
        self._r6[:3, :3] = self._r6[3:, 3:] = self._r_off

    def __repr__(self) -> str:
        return (
            f"Kinematics(tip={self.tip!r}, base={self.base!r}, n_joints={self.n_joints}, "
            f"joints={self.joint_names})"
        )

    # -- checks --------------------------------------------------------------------------
    def _joint_hint(self) -> str:
        return f" (joints {self.joint_names})"

    def _frame(self, frame) -> int:
        if frame is None:
            return self._fid
        if not isinstance(frame, str) or not self.model.existFrame(frame):
            raise InvalidInputError(
                f"frame: unknown frame {frame!r}; frames are {', '.join(self.frame_names)}"
            )
        return self.model.getFrameId(frame)

    # -- kinematics ----------------------------------------------------------------------
    def _placement_of(self, q: np.ndarray, fid: int) -> pin.SE3:
        pin.forwardKinematics(self.model, self.data, q)
        m = pin.updateFramePlacement(self.model, self.data, fid)
        return m if self._identity else self._offset * m

    def forward_matrix(self, q, *, frame: str | None = None) -> np.ndarray:
        """Homogeneous transform ``(4, 4)`` (or ``(..., 4, 4)``) of the tip (or ``frame``)."""
        q = self.check_q(q)
        fid = self._frame(frame)
        if q.ndim == 1:
            return self._placement_of(q, fid).homogeneous.copy()
        flat = q.reshape(-1, self.n_joints)
        out = np.array([self._placement_of(qi, fid).homogeneous for qi in flat])
        return out.reshape(*q.shape[:-1], 4, 4)

    def forward(self, q, *, frame: str | None = None) -> np.ndarray:
        """Pose ``(x, y, z, qw, qx, qy, qz)`` of the tip (or ``frame``): ``(7,)`` or ``(..., 7)``.

        Parameters
        ----------
        q : array_like (n,) or (..., n)
            Active joint positions.
        frame : str, optional
            Another frame of the model (a link frame, say) instead of the tip.
        """
        q = self.check_q(q)
        fid = self._frame(frame)
        if q.ndim == 1:
            return np.array(_xyzquat(self._placement_of(q, fid)))
        flat = q.reshape(-1, self.n_joints)
        out = np.empty((flat.shape[0], 7))
        for i, qi in enumerate(flat):
            out[i] = _xyzquat(self._placement_of(qi, fid))
        return out.reshape(*q.shape[:-1], 7)

    def position(self, q, *, frame: str | None = None) -> np.ndarray:
        """Position ``(3,)`` of the tip (or ``frame``)."""
        q = self.check_q(q, "q")
        if q.ndim != 1:
            return self.forward(q, frame=frame)[..., :3]
        return self._placement_of(q, self._frame(frame)).translation.copy()

    def jacobian(self, q, *, frame: str | None = None) -> np.ndarray:
        """World-aligned Jacobian ``(6, n)``: ``[v; omega] = J(q) qd`` (``LOCAL_WORLD_ALIGNED``).

        ``v`` is the velocity of the frame's origin and ``omega`` the frame's angular velocity,
        both in world axes.
        """
        q = self.check_q(q)
        if q.ndim != 1:
            raise InvalidInputError(f"q must have shape ({self.n_joints},), got {q.shape}")
        return self._jacobian(q, self._frame(frame))[1]

    def _jacobian(self, q: np.ndarray, fid: int):
        # computeFrameJacobian runs the forward kinematics and places the frame (data.oMf)
        jac = pin.computeFrameJacobian(self.model, self.data, q, fid, _LWA)
        m = self._oMtip if fid == self._fid else self.data.oMf[fid]
        if self._identity:
            return m, jac
        return self._offset * m, self._r6 @ jac

    def forward_and_jacobian(self, q, *, frame: str | None = None):
        """Pose ``(7,)`` and Jacobian ``(6, n)`` from one kinematics pass (the fast path)."""
        q = self.check_q(q)
        if q.ndim != 1:
            raise InvalidInputError(f"q must have shape ({self.n_joints},), got {q.shape}")
        m, jac = self._jacobian(q, self._frame(frame))
        return np.array(_xyzquat(m)), jac

    def transform_and_jacobian(self, q: np.ndarray):
        """Unchecked hot path for the IK: ``(p (3,), R (3, 3), J (6, n))`` of the tip.

        ``q`` must be a finite float vector of length ``n`` (not checked). ``p`` and ``R`` may be
        views into Pinocchio's data, valid until the next kinematics call on this object: copy
        them to keep them.
        """
        m, jac = self._jacobian(q, self._fid)
        return m.translation, m.rotation, jac

    def tip_state(self, q: np.ndarray):
        """Unchecked hot path of a control tick: the tip pose and the world-aligned Jacobian.

        One Pinocchio call (``computeFrameJacobian``: forward kinematics, the frame's
        placement and its ``LOCAL_WORLD_ALIGNED`` Jacobian) and one conversion
        (``SE3ToXYZQUAT``) of the live placement; no other objects are made.

        Parameters
        ----------
        q : ndarray (n,)
            Finite joint positions (not checked).

        Returns
        -------
        pose : list of 7 floats
            ``[x, y, z, qw, qx, qy, qz]`` (``qw >= 0``), the same numbers as :meth:`forward`.
        jacobian : ndarray (6, n)
            A new array, as :meth:`jacobian`.

        See :meth:`tip_rotation` for the rotation matrix of the same pose.
        """
        jac = pin.computeFrameJacobian(self.model, self.data, q, self._fid, _LWA)
        if self._identity:
            m = self._last = self._oMtip
        else:
            m = self._last = self._offset * self._oMtip
            jac = self._r6 @ jac
        x, y, z, qx, qy, qz, qw = pin.SE3ToXYZQUAT(m).tolist()
        if qw < 0.0:
            return [x, y, z, -qw, -qx, -qy, -qz], jac
        return [x, y, z, qw, qx, qy, qz], jac

    def _tick_state(self, q: np.ndarray):
        """The control tick's kinematics (unchecked, as :meth:`tip_state`): Pinocchio's
        ``SE3ToXYZQUAT`` array ``(x, y, z, qx, qy, qz, qw)`` of the tip (any sign of the
        quaternion; the C kernel of :mod:`dmpkit.robot.ik` reorders it) and the world-aligned
        Jacobian ``(6, n)``, a new array."""
        jac = pin.computeFrameJacobian(self.model, self.data, q, self._fid, _LWA)
        if self._identity:
            self._last = self._oMtip
            return pin.SE3ToXYZQUAT(self._oMtip), jac
        m = self._last = self._offset * self._oMtip
        return pin.SE3ToXYZQUAT(m), self._r6 @ jac

    def tip_rotation(self) -> np.ndarray:
        """The tip's rotation matrix ``(3, 3)`` (a copy) of the last :meth:`tip_state`; read it
        before any other kinematics call on this object (which moves Pinocchio's data)."""
        return self._last.rotation.copy()


def _xyzquat(m: pin.SE3) -> list[float]:
    """``[x, y, z, qw, qx, qy, qz]`` of a placement, ``qw >= 0`` (Pinocchio's conversion)."""
    x, y, z, qx, qy, qz, qw = pin.SE3ToXYZQUAT(m).tolist()
    if qw < 0.0:
        return [x, y, z, -qw, -qx, -qy, -qz]
    return [x, y, z, qw, qx, qy, qz]


def _fixed_configuration(full: pin.Model, q_fixed, active=()) -> np.ndarray:
    """The full configuration the locked joints are frozen at (within their limits)."""
    lo = np.asarray(full.lowerPositionLimit, dtype=float)
    hi = np.asarray(full.upperPositionLimit, dtype=float)
    q = pin.neutral(full).copy()
    finite = np.isfinite(lo) & np.isfinite(hi) & (lo <= hi)
    q[finite] = np.clip(q[finite], lo[finite], hi[finite])
    if q_fixed is None:
        return q

    def check_limits(j, v, label):
        """``v`` within the joint's limits up to LIMIT_TOLERANCE (then clipped), in place."""
        a, b = full.idx_qs[j], full.idx_qs[j] + full.nqs[j]
        f = finite[a:b]
        tol = LIMIT_TOLERANCE
        if np.any((v[f] < lo[a:b][f] - tol) | (v[f] > hi[a:b][f] + tol)):
            raise InvalidInputError(
                f"{label} = {v.tolist()} lies outside the joint's limits "
                f"[{lo[a:b].tolist()}, {hi[a:b].tolist()}]"
            )
        v[f] = np.clip(v[f], lo[a:b][f], hi[a:b][f])

    if isinstance(q_fixed, dict):
        for name, value in q_fixed.items():
            if not isinstance(name, str) or not full.existJointName(name):
                raise InvalidInputError(f"q_fixed: unknown joint {name!r}")
            j = full.getJointId(name)
            if j in active:
                raise InvalidInputError(
                    f"q_fixed: {name!r} is an active joint (only locked joints take a value)"
                )
            v = as_array(value, f"q_fixed[{name!r}]").ravel().copy()
            if v.size != full.nqs[j]:
                raise InvalidInputError(
                    f"q_fixed[{name!r}] must have {full.nqs[j]} value(s), got {v.size}"
                )
            check_limits(j, v, f"q_fixed[{name!r}]")
            q[full.idx_qs[j] : full.idx_qs[j] + full.nqs[j]] = v
        return q
    v = as_array(q_fixed, "q_fixed").copy()
    if v.shape != (full.nq,):
        raise InvalidInputError(f"q_fixed must have shape ({full.nq},), got {v.shape}")
    for j in range(1, full.njoints):
        if j not in active:
            check_limits(
                j, v[full.idx_qs[j] : full.idx_qs[j] + full.nqs[j]], f"q_fixed of {full.names[j]!r}"
            )
    return v

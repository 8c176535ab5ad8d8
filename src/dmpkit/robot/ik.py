r"""Weighted damped least-squares (WDLS) inverse kinematics.

Velocity IK (one control tick). For a task velocity :math:`\dot x` (``m`` rows of the Jacobian
``J``, ``n`` joints) the joint velocity is

.. math::

    \dot q = \dot q_0 + W^{-1} J^T (J W^{-1} J^T + \lambda^2 I)^{-1} (\dot x - J \dot q_0)

the minimizer of :math:`|J \dot q - \dot x|^2 + \lambda^2 |\dot q - \dot q_0|_W^2`: the weighted
damped least-squares solution (Wampler 1986; Nakamura & Hanafusa 1986), written so that the
posture term :math:`\dot q_0` moves only in the null space of the task,
:math:`\dot q = J^\# \dot x + (I - J^\# J) \dot q_0` (Liegeois 1977), with
:math:`J^\# = W^{-1} J^T (J W^{-1} J^T + \lambda^2 I)^{-1}`.

* **Joint-limit weighting** (Chan & Lawrence 1995, "General inverse kinematics with the weighted
  damped least-squares solution", IEEE T-RA 11(2), built on Chan & Dubey 1995's weighted
  least-norm): the performance criterion

  .. math::

      H(q) = \sum_i \frac{(q_{i,max} - q_{i,min})^2}{4 (q_{i,max} - q_i)(q_i - q_{i,min})},\qquad
      \frac{\partial H}{\partial q_i} = \frac{(q_{i,max} - q_{i,min})^2 (2 q_i - q_{i,max} -
      q_{i,min})}{4 (q_{i,max} - q_i)^2 (q_i - q_{i,min})^2}

  is 1 at the middle of the range and grows without bound at a limit;
  :math:`W = \mathrm{diag}(w_i)`, :math:`w_i = 1 + |\partial H/\partial q_i|` while joint ``i``
  moves towards its nearer limit (:math:`\Delta |\partial H / \partial q_i| > 0`, tested on the
  previous tick's velocity) and :math:`w_i = 1` while it moves away, so a joint is slowed only
  on its way into a limit.
* **Damping near singularities**: :math:`\lambda^2 = 0` while the smallest singular value
  :math:`\sigma_{min}` of the weighted Jacobian :math:`J W^{-1/2}` is at least
  :math:`\varepsilon`, else :math:`\lambda^2 = (1 - (\sigma_{min}/\varepsilon)^2)
  \lambda_{max}^2`. This is the singular-value form of the variable damping of Nakamura &
  Hanafusa 1986 (who grew the damping as the manipulability measure fell below a threshold) and
  Maciejewski & Klein 1988 (damping from the smallest singular value), in the form of Chiaverini,
  Siciliano & Egeland 1994 (IEEE TCST 2(2)). Away from singularities the solution is exact.
  :math:`\sigma_{min}^2` is the smallest eigenvalue of the ``m x m`` matrix
  :math:`A = J W^{-1} J^T` and the solve is a Cholesky solve of
  :math:`(A + \lambda^2 I) y = \dot x`. To spare the eigenvalues on every tick, whether
  damping applies is decided exactly and cheaply: :math:`\lambda_{min}(A) > s` if and only if
  the Cholesky factorization of :math:`A - s I` exists (all its pivots are positive), with
  :math:`s = \varepsilon^2 + \rho\,\mathrm{tr}(A)` and :math:`\rho \approx 10^{-14}` the
  rounding allowance (:mod:`dmpkit.robot._wdls`); a passed test proves
  :math:`\sigma_{min} \ge \varepsilon`, where the damping is exactly 0. Only when the test
  fails is :math:`\sigma_{min}` computed and the damped system solved: the result is the
  formula's either way. Only an undamped, exactly singular matrix (``damping=0``) falls back
  to a truncated eigen-decomposition.

  Two kernels do this work. The C kernel (:mod:`dmpkit.robot._wdls_kernel`, an optional
  extension that ``setup.py`` builds) does a whole call in C: task rows, weights, posture term,
  test, solve and limits. When damping applies it computes :math:`\sigma_{min}^2` as the
  smallest eigenvalue of the :math:`k \times k` matrix (:math:`k \le 6`) by cyclic Jacobi
  (Golub & Van Loan, sec. 8.5), to rounding (:math:`|\delta\lambda| \lesssim u\,|A|_2`),
  and then solves by Cholesky. Without the extension, the generated plain-float kernel of
  :mod:`dmpkit.robot._wdls` factors and solves on the undamped path, and LAPACK (``dsyevd``
  for the eigenvalues only, then ``dposv``) takes the damped path. On the undamped path the
  two kernels make the same floating-point operations in the same order and give the same
  floats (except with ``weights_frame="tip"``, where the float kernel rotates the rows with
  a BLAS product).
* **Task**: ``"pose"`` (6 rows, ``[v; omega]``, world-aligned) or ``"position"`` (3 rows; 2 for a
  :class:`~dmpkit.robot.planar.PlanarArm`). The pose error is ``[p_d - p; Log(q_d q^*)]``, the
  rotation vector of the quaternion log map of :mod:`dmpkit.spaces` (:func:`pose_error`).
* **Per-axis task weights** :math:`S = \mathrm{diag}(s_k)`: the rows solved are ``S J`` and
  ``S xdot``; a zero weight removes the row (a 5-DOF arm cannot hold all three orientation
  axes: give the one it cannot control weight 0, in the world or the tip frame).
* **Joint-velocity limits**: when some :math:`|\dot q_i| > \dot q_{i,max}` the whole vector is
  scaled by :math:`\min_i \dot q_{i,max}/|\dot q_i|`, which keeps its direction (the tool slows
  down along its path instead of leaving it). Given the tick ``dt``, each joint is also stopped
  exactly at its position limit (a last safety net behind the weighting).

Task-space execution (seed 000, section 4.2): the DMP's desired :math:`x_d, \dot x_d` become the
reference :math:`\dot x_r = \dot x_d + K_p (x_d - x)` (:meth:`WDLS.track`), the IK turns it into
:math:`\dot q`, integrated to the joint reference :math:`q_r = q + \dot q\,dt`.

Position IK for one pose (:func:`solve_pose`) iterates the velocity IK with ``dt = 1`` and the
error as the task velocity (damped Gauss-Newton, Levenberg-Marquardt style), the step bounded.
"""

from __future__ import annotations

import inspect
import math
from operator import mul
from typing import NamedTuple

import numpy as np
from scipy.linalg.lapack import dposv, dsyevd

from .._checks import as_array, choice, count, positive
from ..errors import InvalidInputError
from ..spaces import quat_conjugate, quat_log, quat_log_of_product, quat_multiply
from ._wdls import limit_kernel, solve_kernel

try:  # the C kernel (optional: setup.py builds it; the generated float kernel otherwise)
    from . import _wdls_kernel as _ckernel
except ImportError:  # pragma: no cover - no compiler at install
    _ckernel = None
_c_solve = None if _ckernel is None else _ckernel.solve

__all__ = ["WDLS", "IKResult", "solve_pose", "pose_error"]


def pose_error(pose, target) -> np.ndarray:
    """Task error ``[p_d - p; Log(q_d q^*)]`` (6,) (or (..., 6)) from ``pose`` to ``target``.

    The rotation vector ``r`` satisfies ``q_d = Exp(r) q`` (world frame): an angular velocity
    ``omega = K r`` turns ``q`` towards ``q_d``. Both are ``(x, y, z, qw, qx, qy, qz)`` arrays
    with broadcastable batch shapes; their quaternions are normalized when unit within 1e-2 and
    refused (InvalidInputError) beyond, e.g. a zero quaternion.
    """
    x = as_array(pose, "pose")
    xd = as_array(target, "target")
    if x.shape[-1:] != (7,) or xd.shape[-1:] != (7,):
        raise InvalidInputError(
            f"pose and target must be poses of shape (..., 7), got {x.shape} and {xd.shape}"
        )
    try:
        np.broadcast_shapes(x.shape, xd.shape)
    except ValueError:
        raise InvalidInputError(
            f"pose and target: batch shapes {x.shape[:-1]} and {xd.shape[:-1]} do not broadcast"
        ) from None
    quats = []
    for arr, name in ((x, "pose"), (xd, "target")):
        quat = arr[..., 3:]
        norm = np.linalg.norm(quat, axis=-1, keepdims=True)
        off = np.abs(norm - 1.0)
        if np.any(off > 1e-2):  # a zero or far from unit quaternion is no orientation
            worst = float(norm.ravel()[int(np.argmax(off))])
            raise InvalidInputError(
                f"{name}: the quaternion ({name}[..., 3:]) must be a unit quaternion "
                f"(norm within 1e-2 of 1, then normalized), got norm {worst:.6g}"
            )
        quats.append(quat / norm)
    rot = quat_log(quat_multiply(quats[1], quat_conjugate(quats[0])))
    return np.concatenate([xd[..., :3] - x[..., :3], rot], axis=-1)


def _rotation_error(qd, r) -> tuple[float, float, float]:
    """``Log(q_d q(R)^*)`` as three floats (the scalar twin of :func:`pose_error`'s rotation).

    ``qd`` is a (w, x, y, z) sequence of floats, ``r`` a rotation matrix.
    """
    # quaternion of R (Shepperd's method), then q_d * conj(q)
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r.tolist()
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    return quat_log_of_product(qd, (w, x, y, z))


class IKResult(NamedTuple):
    """Outcome of :func:`solve_pose`.

    Attributes
    ----------
    q : ndarray (n,)
        The best configuration found (always finite and within the joint limits).
    success : bool
        True when both errors are within the tolerances.
    position_error : float
        Distance from the target in metres (for ``task="position"`` the only error).
    orientation_error : float
        Rotation angle to the target in radians (0 for ``task="position"``).
    iterations : int
    """

    q: np.ndarray
    success: bool
    position_error: float
    orientation_error: float
    iterations: int


class WDLS:
    """Weighted damped least-squares velocity IK (see the module notes for the equations).

    Parameters
    ----------
    kinematics : Kinematics or PlanarArm
        The chain (its Jacobian, joint limits and velocity limits are used).
    task : {"pose", "position"}
        Rows of the task: 6 (position and orientation) or 3 (position; 2 for a planar arm).
    weights : array_like (m,), optional
        Per-axis task weights >= 0 (default all 1). Zero drops the axis.
    weights_frame : {"world", "tip"}
        Axes the weights refer to: the world's, or the tip frame's (``"tip"`` rotates the rows
        into the tip frame before weighting; what a 5-DOF wrist needs).
    damping : float
        :math:`\\lambda_{max}`, the damping at a singularity (default 0.04; 0 disables damping).
    threshold : float
        :math:`\\varepsilon`: damping starts when :math:`\\sigma_{min} < \\varepsilon`
        (default 0.04; the Panda's :math:`\\sigma_{min}` is about 0.2 at its ready pose).
    joint_limit_weighting : bool
        Chan & Lawrence's weighting (default True).
    posture : array_like (n,), optional
        Preferred configuration for the null-space term (default ``kinematics.home``).
    posture_gain : float
        :math:`k` of :math:`\\dot q_0 = -k (q - q_{posture})`, 1/s (default 0: no posture term).
    velocity_limit : array_like (n,) or float, optional
        Joint speed limits (default ``kinematics.velocity_limit``).
    limit_margin : float
        Distance kept from the position limits when ``dt`` is given (default 1e-6).

    Attributes
    ----------
    sigma_min, damping_used, scale, clamped
        Diagnostics of the last :meth:`velocity` call: the weighted Jacobian's smallest singular
        value, :math:`\\lambda`, the velocity scale applied (1 if none) and whether a joint was
        stopped at a position limit.
    """

    def __init__(
        self,
        kinematics,
        *,
        task: str = "pose",
        weights=None,
        weights_frame: str = "world",
        damping: float = 0.04,
        threshold: float = 0.04,
        joint_limit_weighting: bool = True,
        posture=None,
        posture_gain: float = 0.0,
        velocity_limit=None,
        limit_margin: float = 1e-6,
    ):
        self.kinematics = kin = kinematics
        self.task = choice(task, "task", ("pose", "position"))
        planar = getattr(kin, "task_dim", None) == 2
        if planar and task == "pose":
            raise InvalidInputError("task: a planar arm has the 'position' task only")
        self._planar = planar
        self.m = 2 if planar else (6 if task == "pose" else 3)
        n = self.n = kin.n_joints
        self.weights_frame = choice(weights_frame, "weights_frame", ("world", "tip"))
        if planar and self.weights_frame == "tip":
            raise InvalidInputError("weights_frame: a planar arm's weights are in the world frame")
        if weights is None:
            w = np.ones(self.m)
        else:
            w = as_array(weights, "weights")
            if w.shape != (self.m,):
                raise InvalidInputError(
                    f"weights must have shape ({self.m},) for task {task!r}, got {w.shape}"
                )
            if np.any(w < 0) or not np.any(w > 0):
                raise InvalidInputError("weights must be >= 0 with at least one positive")
        self.weights = w.copy()
        keep = np.flatnonzero(w > 0)
        self._all_ones = bool(np.all(w == 1.0)) and self.weights_frame == "world"
        self._keep = keep
        self._sqrt_w = np.sqrt(w[keep])
        self._eye = np.eye(keep.size)
        self._fast = False  # the C kernel's context is built at the end of __init__
        self.lambda_max = positive(damping, "damping", allow_zero=True)
        self.epsilon = positive(threshold, "threshold")
        self.joint_limit_weighting = bool(joint_limit_weighting)
        self.posture = kin.home.copy() if posture is None else kin.check_q(posture, "posture")
        if self.posture.shape != (n,):
            raise InvalidInputError(f"posture must have shape ({n},), got {self.posture.shape}")
        self.posture_gain = positive(posture_gain, "posture_gain", allow_zero=True)
        if velocity_limit is None:
            vlim = np.asarray(kin.velocity_limit, dtype=float).copy()
        else:
            vlim = as_array(velocity_limit, "velocity_limit")
            if vlim.ndim == 0:
                vlim = np.full(n, float(vlim))
        if vlim.shape != (n,) or np.any(vlim <= 0):
            raise InvalidInputError(f"velocity_limit must be {n} positive speeds, got {vlim}")
        self.velocity_limit = vlim
        self._inv_vlim = 1.0 / vlim
        self.limit_margin = positive(limit_margin, "limit_margin", allow_zero=True)
        lo = np.asarray(kin.lower, dtype=float)
        hi = np.asarray(kin.upper, dtype=float)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise InvalidInputError("the kinematics must have finite joint limits")
        self._lo, self._hi = lo, hi
        self._lo_m, self._hi_m = lo + self.limit_margin, hi - self.limit_margin
        # Chan & Lawrence's gradient in centred form: with u = q - mid and h the half range,
        # (q_max - q)(q - q_min) = h^2 - u^2 and dH/dq = 2 h^2 u / (h^2 - u^2)^2
        self._mid = 0.5 * (hi + lo)
        self._h2 = (0.5 * (hi - lo)) ** 2
        self._two_h2 = 2.0 * self._h2
        self._d_floor = 1e-6 * self._h2  # bounds the gradient (and w) at a limit: no inf
        # the hot path's plain-float copies (literals of the generated kernels, robot._wdls)
        self._jl = tuple(
            zip(
                self._mid.tolist(),
                self._h2.tolist(),
                self._two_h2.tolist(),
                self._d_floor.tolist(),
                strict=True,
            )
        )
        self._ivl = self._inv_vlim.tolist()
        self._lo_ml, self._hi_ml = self._lo_m.tolist(), self._hi_m.tolist()
        self._kernels = {}  # (rows solved, weighting) -> the generated solve kernel
        self._limit = limit_kernel(n, tuple(self._ivl), tuple(self._lo_ml), tuple(self._hi_ml))
        # the rounding allowance of the exact damping test, rho = 2 (m n + m + 1) u
        self._rho = {k: 2.0 * (k * n + k + 1) * 1.1102230246251565e-16 for k in range(1, 7)}
        self._build_context()
        self.reset()

    # -- the C kernel's context and state (dmpkit.robot._wdls_kernel) --------------------
    def _build_context(self) -> None:
        """Pack the constants of the C kernel (layout: the notes of ``_wdls_kernel.c``).

        The kernel is used when it is built and the problem fits it (at most 16 joints);
        ``lambda_max``, ``epsilon``, ``posture_gain`` and ``joint_limit_weighting`` are
        written into the context when they are set."""
        n, k = self.n, int(self._keep.size)
        self._fast = _ckernel is not None and n <= 16
        if not self._fast:
            return
        keep = np.zeros(6)
        keep[:k] = self._keep
        sqw = np.zeros(6)
        sqw[:k] = self._sqrt_w
        head = [
            n,
            self.m,
            k,
            1.0 if self.weights_frame == "tip" else 0.0,
            1.0 if self._all_ones else 0.0,
            1.0 if self._joint_limit_weighting else 0.0,
            self._epsilon,
            self._lambda_max,
            self._posture_gain,
            self._rho[k],
        ]
        joints = np.stack([self._mid, self._h2, self._two_h2, self._d_floor], 1).ravel()
        ivl = np.array(self._ivl)
        vmax = np.array([1.0 / c if c > 0.0 else math.inf for c in self._ivl])
        ctx = np.concatenate([head, keep, sqw, joints, ivl, self._lo_m, self._hi_m, vmax])
        self._ctx = bytearray(ctx.astype(np.float64).tobytes())
        self._ctxv = memoryview(self._ctx).cast("d")
        self._state = bytearray(8 * (n + 5 + 36 + 6))
        self._sv = memoryview(self._state).cast("d")
        self._o = n  # offset of the outputs in the state
        self._flags = 0

    def __getstate__(self):
        state = self.__dict__.copy()  # memoryviews do not pickle: rebuilt on load
        state.pop("_ctxv", None)
        state.pop("_sv", None)
        return state

    def __setstate__(self, state) -> None:
        self.__dict__.update(state)
        if self._fast:
            if _ckernel is None:  # loaded where the C kernel is not built
                self._use_float_kernel()
            else:
                self._ctxv = memoryview(self._ctx).cast("d")
                self._sv = memoryview(self._state).cast("d")

    def _use_float_kernel(self) -> None:
        """Solve with the generated float kernel and LAPACK from now on, even when the C
        kernel is built (for tests and benchmarks that compare the two); resets the IK."""
        self._fast = False
        self.reset()

    def _set(self, name: str, slot: int, value) -> None:
        setattr(self, name, value)
        if self._fast:
            self._ctxv[slot] = float(value)

    lambda_max = property(
        lambda self: self._lambda_max,
        lambda self, v: self._set("_lambda_max", 7, v),
        doc="The damping at a singularity, :math:`\\lambda_{max}`.",
    )
    epsilon = property(
        lambda self: self._epsilon,
        lambda self, v: self._set("_epsilon", 6, v),
        doc="The threshold :math:`\\varepsilon` of :math:`\\sigma_{min}` where damping starts.",
    )
    posture_gain = property(
        lambda self: self._posture_gain,
        lambda self, v: self._set("_posture_gain", 8, v),
        doc="The gain :math:`k` of the null-space posture term (1/s).",
    )
    joint_limit_weighting = property(
        lambda self: self._joint_limit_weighting,
        lambda self, v: self._set("_joint_limit_weighting", 5, bool(v)),
        doc="Whether Chan & Lawrence's joint-limit weighting is applied.",
    )

    @property
    def damping_used(self) -> float:
        """:math:`\\lambda` of the last :meth:`velocity` call (0: undamped)."""
        return self._sv[self._o] if self._fast else self._damping

    @damping_used.setter
    def damping_used(self, value) -> None:
        if self._fast:
            self._sv[self._o] = value
        else:
            self._damping = value

    @property
    def scale(self) -> float:
        """The joint-velocity scale the speed limits applied in the last call (1: none)."""
        if not self._fast:
            return self._scale
        ratio = self._sv[self._o + 1]
        return 1.0 / ratio if ratio > 1.0 else 1.0

    @scale.setter
    def scale(self, value) -> None:
        if self._fast:
            self._sv[self._o + 1] = 1.0 / value if value < 1.0 else 0.0
        else:
            self._scale = value

    @property
    def clamped(self) -> bool:
        """Whether the last call stopped a joint at a position limit."""
        return self._sv[self._o + 2] != 0.0 if self._fast else self._clamped

    @clamped.setter
    def clamped(self, value) -> None:
        if self._fast:
            self._sv[self._o + 2] = 1.0 if value else 0.0
        else:
            self._clamped = value

    @property
    def _gram(self):
        """The rows of :math:`A = J W^{-1} J^T` of the last call when its undamped solve was
        certified (``sigma_min`` not yet computed), else None."""
        if not self._fast:
            return self._gram_f
        if not self._flags & 8:
            return None
        o = self._o + 5
        k = int(self._sv[self._o + 4])
        flat = self._sv[o : o + k * k].tolist()
        return tuple(tuple(flat[r * k : (r + 1) * k]) for r in range(k))

    @_gram.setter
    def _gram(self, value) -> None:
        self._gram_f = value

    def reset(self) -> None:
        """Forget the previous tick (the joint-limit weighting's direction test)."""
        self._qdl = [0.0] * self.n
        self._sigma_min = math.nan
        self._gram = None
        if self._fast:
            self._state[:] = bytes(len(self._state))
            self._sv[self._o + 3] = math.nan
            self._flags = 0
        self.damping_used = 0.0
        self.scale = 1.0
        self.clamped = False
        self.q_next = None

    def __repr__(self) -> str:
        return (
            f"WDLS(task={self.task!r}, weights={self.weights.tolist()}, "
            f"damping={self.lambda_max}, threshold={self.epsilon})"
        )

    # -- the solve -----------------------------------------------------------------------
    def joint_weights(self, q, qd_prev=None) -> np.ndarray:
        """Chan & Lawrence 1995 diagonal :math:`w_i = 1 + |\\partial H/\\partial q_i|` while
        joint ``i`` moves towards its nearer limit (per ``qd_prev``), else 1; shape (n,)."""
        q = np.asarray(q, dtype=float)
        qd_prev = self._qd_prev if qd_prev is None else np.asarray(qd_prev, dtype=float)
        return 1.0 / self._inverse_weights(q, qd_prev)

    def _inverse_weights(self, q, qd_prev):
        """``1 / w_i``: ``1 / (1 + |dH/dq_i|)`` where ``dH/dq_i`` and ``qd_prev_i`` share a sign
        (moving towards the nearer limit), else 1."""
        # 1 / (1 + max(dH/dq_i sign(qd_i), 0)) with dH/dq = 2 h^2 u / d^2, d = h^2 - u^2 > 0
        u = q - self._mid
        d = np.maximum(self._h2 - u * u, self._d_floor)
        d2 = d * d
        return d2 / (d2 + self._two_h2 * np.maximum(u * np.sign(qd_prev), 0.0))

    def velocity(self, q, xdot, jacobian, *, dt: float | None = None, rotation=None) -> np.ndarray:
        """Joint velocity (n,) for the task velocity ``xdot`` (m,) at ``q`` with ``jacobian``.

        Parameters
        ----------
        q : ndarray (n,)
            Current joints (finite; not checked here: the hot path).
        xdot : ndarray (m,) or sequence of m floats
            Task velocity ``[v; omega]`` (pose), ``v`` (position).
        jacobian : ndarray (6, n) or (m, n)
            The world-aligned Jacobian at ``q`` (a pose Jacobian is cut to the task's rows).
        dt : float, optional
            The tick: joints are then stopped at their position limits.
        rotation : ndarray (3, 3), optional
            The tip's rotation (needed for ``weights_frame="tip"``).

        Notes
        -----
        The hot path of a control tick, in plain Python floats (a numpy or LAPACK call costs
        as much as 20-100 float operations on a 7 x 6 problem, more inside a control loop):
        the Chan & Lawrence weights, then one generated straight-line function
        (:func:`dmpkit.robot._wdls.undamped_kernel`) that forms :math:`A = J W^{-1} J^T`,
        decides whether damping is needed and, when it is not, solves. The decision is exact:

        .. math::

            \\sigma_{min}^2 = \\lambda_{min}(A) > s \\iff A - s I \\succ 0 \\iff
            \\text{the Cholesky factorization of } A - s I \\text{ exists},

        with :math:`s = \\varepsilon^2 + \\rho\\,\\mathrm{tr}(A)`, :math:`\\rho \\approx
        10^{-14}` the rounding allowance of the factorization (see :mod:`dmpkit.robot._wdls`),
        so a passed test proves :math:`\\sigma_{min} \\ge \\varepsilon`, where the damping is
        exactly 0: then :math:`A = L L^T` and :math:`\\dot q = W^{-1} J^T L^{-T} L^{-1} \\dot x`
        by substitution. Only when the test fails (:math:`\\sigma_{min}` below the threshold,
        or within :math:`\\rho\\,\\mathrm{tr}(A)` above it) is :math:`\\sigma_{min}` computed
        exactly (LAPACK ``dsyevd``, eigenvalues only) and the damped system
        :math:`(A + \\lambda^2 I) y = \\dot x` solved (``dposv``) with the damping of the
        module notes. Either way the result is the formula's; only the work differs.
        :attr:`sigma_min` is computed on demand from the last :math:`A` when it is read.

        With the C kernel (:mod:`dmpkit.robot._wdls_kernel`, built by ``setup.py``) the whole
        call is one C function: the same formulas, the same floats on the undamped path, and
        :math:`\\sigma_{min}` of the damped path by cyclic Jacobi instead of ``dsyevd``.
        """
        if self._fast:
            qd = np.empty(self.n)
            qn = None if dt is None else np.empty(self.n)
            f = _c_solve(
                self._ctx, self._state, q, jacobian, xdot, dt, rotation, self.posture, qd, qn
            )
            if f < 0:
                return self._velocity_retry(f, q, xdot, jacobian, dt, rotation)
            self._flags = f
            if qn is not None:
                self.q_next = qn
            return qd
        return self._velocity_float(q, xdot, jacobian, dt, rotation)

    def _velocity_retry(self, code, q, xdot, jacobian, dt, rotation):
        """The C kernel refused an input: convert it (or raise the error naming it) and
        solve again."""
        m, n = self.m, self.n
        if code == -1:
            raise InvalidInputError("xdot, q or the Jacobian contains NaN or inf values")
        q = np.asarray(q, dtype=float)
        if q.shape != (n,):
            raise InvalidInputError(f"q must have {n} values, got {q.size}")
        jacobian = np.asarray(jacobian, dtype=float)
        if jacobian.ndim != 2 or jacobian.shape[0] not in (m, 6):
            shapes = f"(6, {n})" if m == 6 else f"({m}, {n}) or (6, {n})"
            raise InvalidInputError(f"jacobian must have shape {shapes}, got {jacobian.shape}")
        if jacobian.shape[1] != n:
            raise InvalidInputError(
                f"jacobian must have {n} columns (one per joint), got {jacobian.shape[1]}"
            )
        try:
            xdot = [float(v) for v in xdot]
        except (TypeError, ValueError):
            raise InvalidInputError(
                f"xdot must be a sequence of numbers, got {xdot!r:.80}"
            ) from None
        if len(xdot) != m:
            raise InvalidInputError(f"xdot must have {m} values, got {len(xdot)}")
        if self.weights_frame == "tip":
            if rotation is None:
                raise InvalidInputError(
                    'rotation: weights_frame="tip" needs the tip rotation (3, 3), '
                    "e.g. kinematics.tip_rotation()"
                )
            rotation = np.asarray(rotation, dtype=float)
            if rotation.shape != (3, 3):
                raise InvalidInputError(f"rotation must have shape (3, 3), got {rotation.shape}")
        posture = np.asarray(self.posture, dtype=float)
        qd = np.empty(n)
        qn = None if dt is None else np.empty(n)
        f = _c_solve(self._ctx, self._state, q, jacobian, xdot, dt, rotation, posture, qd, qn)
        if f < 0:
            if f == -1:
                raise InvalidInputError("xdot, q or the Jacobian contains NaN or inf values")
            raise InvalidInputError(f"posture must have shape ({n},), got {posture.shape}")
        self._flags = f
        if qn is not None:
            self.q_next = qn
        return qd

    def _velocity_float(self, q, xdot, jacobian, dt, rotation):
        """:meth:`velocity` without the C kernel: the generated float kernel and LAPACK."""
        m = self.m
        if type(q) is not np.ndarray:
            q = np.asarray(q, dtype=float)
        ql = q.tolist()
        if type(jacobian) is not np.ndarray or jacobian.ndim != 2 or jacobian.shape[0] < m:
            jacobian = np.asarray(jacobian, dtype=float)
            if jacobian.ndim != 2 or jacobian.shape[0] not in (m, 6):
                shapes = f"(6, {self.n})" if m == 6 else f"({m}, {self.n}) or (6, {self.n})"
                raise InvalidInputError(f"jacobian must have shape {shapes}, got {jacobian.shape}")
        if not self._all_ones:
            jac = jacobian if jacobian.shape[0] == m else jacobian[:m]
            xdot = np.asarray(xdot, dtype=float)
            if self.weights_frame == "tip":
                if rotation is None:
                    raise InvalidInputError(
                        'rotation: weights_frame="tip" needs the tip rotation (3, 3), '
                        "e.g. kinematics.tip_rotation()"
                    )
                if type(rotation) is not np.ndarray or rotation.shape != (3, 3):
                    rotation = np.asarray(rotation, dtype=float)
                    if rotation.shape != (3, 3):
                        raise InvalidInputError(
                            f"rotation must have shape (3, 3), got {rotation.shape}"
                        )
                if xdot.shape != (m,):
                    raise InvalidInputError(f"xdot must have {m} values, got shape {xdot.shape}")
                rt = rotation.T
                jac = np.vstack([rt @ jac[:3], rt @ jac[3:]]) if m == 6 else rt @ jac
                xdot = np.concatenate([rt @ xdot[:3], rt @ xdot[3:]]) if m == 6 else rt @ xdot
            jr = (jac[self._keep] * self._sqrt_w[:, None]).tolist()
            xl = (xdot[self._keep] * self._sqrt_w).tolist()
        else:
            jr = jacobian.tolist()
            if len(jr) != m:
                jr = jr[:m]
            if type(xdot) is np.ndarray:
                xl = xdot.tolist()
            else:
                try:
                    xl = [float(v) for v in xdot]
                except (TypeError, ValueError):
                    raise InvalidInputError(
                        f"xdot must be a sequence of numbers, got {xdot!r:.80}"
                    ) from None
        n = self.n
        if len(xl) != len(jr) or len(jr[0]) != n or len(ql) != n:
            if len(ql) != n:
                raise InvalidInputError(f"q must have {n} values, got {len(ql)}")
            if len(jr[0]) != n:
                raise InvalidInputError(
                    f"jacobian must have {n} columns (one per joint), got {len(jr[0])}"
                )
            raise InvalidInputError(f"xdot must have {len(jr)} values, got {len(xl)}")
        if not math.isfinite(sum(ql)):
            raise InvalidInputError("xdot, q or the Jacobian contains NaN or inf values")
        if self.posture_gain > 0.0:  # xdot - J qd0, qd0 = k (q_posture - q)
            g = self.posture_gain
            qd0 = [g * (a - b) for a, b in zip(self.posture.tolist(), ql, strict=True)]
            xl = [x - sum(map(mul, row, qd0)) for x, row in zip(xl, jr, strict=True)]
        else:
            qd0 = None
        k = len(jr)
        kernel = self._kernels.get((k, self.joint_limit_weighting))
        if kernel is None:
            joints = self._jl if self.joint_limit_weighting else None
            kernel = self._kernels[k, self.joint_limit_weighting] = solve_kernel(k, n, joints)
        qdl, gram, winv = kernel(ql, self._qdl, jr, xl, self.epsilon * self.epsilon, self._rho[k])
        if qdl is not None:
            self._gram = gram
            self._sigma_min = None  # computed from the Gram matrix when read
            self.damping_used = 0.0
        else:
            sol = self._damped_solve(np.array(gram), np.array(xl))
            qdl = np.dot(sol, np.array(jr) * winv).tolist()  # W^-1 J^T y
        if qd0 is not None:
            qdl = [a + b for a, b in zip(qdl, qd0, strict=True)]
        if not math.isfinite(sum(qdl)):  # never a NaN command
            raise InvalidInputError("xdot, q or the Jacobian contains NaN or inf values")
        # joint speed limits (the whole vector scaled), then each joint stopped at its
        # position limit within the tick dt
        qdl, qn, ratio, self.clamped = self._limit(ql, qdl, dt)
        self.scale = 1.0 / ratio if ratio > 1.0 else 1.0
        if qn is not None:
            self.q_next = np.array(qn)  # q + qd dt within the limits (the joint reference)
        self._qdl = qdl
        return np.array(qdl)

    @property
    def _qd_prev(self) -> np.ndarray:
        """The previous tick's joint velocity (the joint-limit weighting's direction test)."""
        if self._fast:
            return np.array(self._sv[: self.n])
        return np.array(self._qdl)

    @_qd_prev.setter
    def _qd_prev(self, value) -> None:
        self._qdl = np.asarray(value, dtype=float).reshape(self.n).tolist()
        if self._fast:
            for i, v in enumerate(self._qdl):
                self._sv[i] = v

    def _damped_solve(self, a, rhs):
        """``(A + lambda^2 I)^-1 rhs`` with the damping from the exact sigma_min of ``A``."""
        e, _, info = dsyevd(a, compute_v=0)  # ascending eigenvalues: sigma_min^2 = e[0]
        if info != 0 or not math.isfinite(float(e[0])):  # a matrix with NaN or inf
            raise InvalidInputError("xdot, q or the Jacobian contains NaN or inf values")
        e0 = float(e[0])
        smin2 = e0 if e0 > 0.0 else 0.0
        eps2 = self.epsilon * self.epsilon
        lam2 = 0.0 if smin2 >= eps2 else self.lambda_max * self.lambda_max * (1.0 - smin2 / eps2)
        self._gram = None
        self._sigma_min = math.sqrt(smin2)
        self.damping_used = math.sqrt(lam2)
        sol = None
        if e0 + lam2 > 1e-12:  # (J W^-1 J^T + lambda^2 I) y = rhs by Cholesky
            if lam2 > 0.0:
                a = a + lam2 * np.eye(a.shape[0])
            _, sol, info = dposv(a, rhs)
            if info != 0:
                sol = None
        if sol is None:  # undamped and singular: a truncated pseudo-inverse
            e, v, _ = dsyevd(a)
            den = np.maximum(e, 0.0) + lam2
            inv = np.where(den > 1e-12, 1.0 / np.maximum(den, 1e-12), 0.0)
            sol = v @ (inv * (v.T @ np.asarray(rhs, dtype=float)))
        return sol

    @property
    def sigma_min(self) -> float:
        """Smallest singular value of the weighted Jacobian :math:`J W^{-1/2}` of the last
        :meth:`velocity` call (``nan`` before the first)."""
        if self._fast:
            s = self._sv[self._o + 3]
            if s != s and self._sv[self._o + 4] > 0.0:  # certified: computed when read
                s = self._sv[self._o + 3] = _ckernel.sigma_min(self._state, self.n)
            return s
        s = self._sigma_min
        if s is None:
            e, _, _ = dsyevd(np.array(self._gram), compute_v=0)
            e0 = float(e[0])
            s = self._sigma_min = math.sqrt(e0 if e0 > 0.0 else 0.0)
        return s

    # -- task-space tracking -------------------------------------------------------------
    def error(self, q, target) -> np.ndarray:
        """Task error (m,) at ``q``: ``[p_d - p; Log(q_d q^*)]`` (pose) or ``p_d - p``."""
        q = self.kinematics.check_q(q)
        target = self._target(target)
        if self._planar:
            return target - self.kinematics.forward(q)
        pose = self.kinematics.forward(q)
        if self.task == "position":
            return target - pose[:3]
        return pose_error(pose, target)

    def _target(self, target, name="target") -> np.ndarray:
        t = as_array(target, name)
        want = 2 if self._planar else (7 if self.task == "pose" else 3)
        if t.shape != (want,):
            what = {
                2: "a 2-D position",
                3: "a position (x, y, z)",
                7: "a pose (x, y, z, qw, qx, qy, qz)",
            }
            raise InvalidInputError(
                f"{name} must be {what[want]} of shape ({want},), got {t.shape}"
            )
        if want == 7:
            nq = math.sqrt(float(t[3:] @ t[3:]))
            if abs(nq - 1.0) > 1e-6:
                raise InvalidInputError(f"{name}: the quaternion must have unit norm, got {nq:.6g}")
        return t

    def task_state(self, q):
        """``(x, err_fn, J, R)`` internals: the tip state at ``q`` for :meth:`track` (unchecked)."""
        kin = self.kinematics
        if self._planar:
            p, jac = kin.position_and_jacobian(q)
            return p, None, jac
        p, r, jac = kin.transform_and_jacobian(q)
        return p, r, jac

    def track(self, q, target, target_velocity, dt: float, *, gain: float | None = None):
        """One tick of task-space execution: :math:`\\dot x_r = \\dot x_d + K_p (x_d - x)`.

        Parameters
        ----------
        q : array_like (n,)
            Measured joints.
        target : array_like (7,) or (3,) or (2,)
            Desired pose / position ``x_d``.
        target_velocity : array_like (6,) or (3,) or (2,)
            Desired velocity ``xdot_d`` (``[v; omega]`` for a pose, world frame).
        dt : float
            The tick in seconds.
        gain : float, optional
            :math:`K_p` in 1/s (default ``0.5 / dt``).

        Returns
        -------
        q_ref : ndarray (n,)
            ``q + qdot dt``, within the joint limits.
        qdot : ndarray (n,)
        error : ndarray (m,)
            :math:`x_d - x` at ``q`` before the step.
        """
        q = self.kinematics.check_q(q)
        if q.shape != (self.n,):
            raise InvalidInputError(f"q must have shape ({self.n},), got {q.shape}")
        target = self._target(target)
        xd = as_array(target_velocity, "target_velocity")
        if xd.shape != (self.m,):
            raise InvalidInputError(f"target_velocity must have shape ({self.m},), got {xd.shape}")
        dt = positive(dt, "dt")
        kp = 0.5 / dt if gain is None else positive(gain, "gain", allow_zero=True)
        p, r, jac = self.task_state(q)
        err = self._error_at(p, r, target)
        qd = self.velocity(q, xd + kp * err, jac, dt=dt, rotation=r)
        return q + qd * dt, qd, err

    def _error_at(self, p, r, target) -> np.ndarray:
        if r is None:
            return target - p
        if self.task == "position":
            return target[:3] - p
        ex, ey, ez = _rotation_error(target[3:].tolist(), r)
        return np.array([target[0] - p[0], target[1] - p[1], target[2] - p[2], ex, ey, ez])


def solve_pose(
    kinematics,
    target,
    q0=None,
    *,
    task: str = "pose",
    tol_position: float = 1e-6,
    tol_orientation: float = 1e-6,
    max_iterations: int = 200,
    max_step: float = 0.3,
    restarts: int = 0,
    seed=None,
    **wdls_options,
) -> IKResult:
    """Joint positions that put the tip at ``target``: the velocity IK iterated.

    Each iteration takes ``dq = J^# e`` (the WDLS solution with the pose error ``e`` as the task
    velocity and ``dt = 1``), the whole step scaled down to at most ``max_step`` rad, and clips
    the joints into their limits. It stops when the position error is below ``tol_position`` m
    and the rotation error below ``tol_orientation`` rad.

    Parameters
    ----------
    kinematics : Kinematics or PlanarArm
    target : array_like (7,) pose, (3,) position (``task="position"``), (2,) for a planar arm
    q0 : array_like (n,), optional
        Start (default ``kinematics.home``).
    restarts : int
        Further attempts from random configurations (``seed``) when the first one fails.
    **wdls_options
        Passed to :class:`WDLS` (weights, damping, threshold, ...).

    Returns
    -------
    IKResult
        For an unreachable target: the best effort (the configuration with the smallest error
        met, finite and within the limits) with ``success=False``, never NaN.
    """
    if "velocity_limit" in wdls_options:
        raise InvalidInputError("solve_pose bounds its steps by max_step, not velocity_limit")
    known = set(inspect.signature(WDLS).parameters) - {"kinematics", "task", "velocity_limit"}
    unknown = sorted(set(wdls_options) - known)
    if unknown:
        raise InvalidInputError(
            f"solve_pose: unknown option(s) {unknown}; WDLS options are {sorted(known)}"
        )
    max_step = positive(max_step, "max_step")
    ik = WDLS(
        kinematics, task=task, velocity_limit=np.full(kinematics.n_joints, max_step), **wdls_options
    )
    target = ik._target(target)
    q = kinematics.home.copy() if q0 is None else kinematics.check_q(q0, "q0")
    if q.shape != (ik.n,):
        raise InvalidInputError(f"q0 must have shape ({ik.n},), got {q.shape}")
    max_iterations = count(max_iterations, "max_iterations")
    restarts = count(restarts, "restarts", minimum=0)
    tol_p = positive(tol_position, "tol_position")
    tol_o = positive(tol_orientation, "tol_orientation")
    try:
        rng = np.random.default_rng(seed)
    except (TypeError, ValueError):
        raise InvalidInputError(
            f"seed must be None, an integer or a numpy Generator, got {type(seed).__name__}"
        ) from None
    lo, hi = ik._lo, ik._hi
    lam0 = ik.lambda_max
    best = None
    total = 0
    for attempt in range(restarts + 1):
        if attempt:
            q = kinematics.random_configuration(rng)
        q = np.clip(q, lo, hi)
        ik.reset()
        for _ in range(max_iterations):
            total += 1
            p, r, jac = ik.task_state(q)
            err = ik._error_at(p, r, target)
            ep, eo = _split_error(err, ik, r)
            score = ep + eo
            if best is None or score < best[0]:
                best = (score, q.copy(), ep, eo)
            if ep <= tol_p and eo <= tol_o:
                return IKResult(q.copy(), True, ep, eo, total)
            # Levenberg-Marquardt: the damping shrinks with the error (Sugihara 2011), so the
            # last iterations are Gauss-Newton steps (quadratic convergence)
            ik.lambda_max = min(lam0, math.sqrt(0.5 * (ep * ep + eo * eo) + 1e-12))
            dq = ik.velocity(q, err, jac, dt=1.0, rotation=r)
            q = np.clip(q + dq, lo, hi)
        p, r, jac = ik.task_state(q)
        ep, eo = _split_error(ik._error_at(p, r, target), ik, r)
        if ep + eo < best[0]:
            best = (ep + eo, q.copy(), ep, eo)
        if ep <= tol_p and eo <= tol_o:
            return IKResult(q.copy(), True, ep, eo, total)
    _, q_best, ep, eo = best
    return IKResult(q_best, False, ep, eo, total)


def _split_error(err, ik, r) -> tuple[float, float]:
    """Position and rotation error norms over the task's weighted axes."""
    if not ik._all_ones:
        if ik.weights_frame == "tip":
            rt = r.T
            err = np.concatenate([rt @ err[:3], rt @ err[3:]]) if ik.m == 6 else rt @ err
        err = np.where(ik.weights > 0, err, 0.0)
    if ik.m == 6:
        return float(math.sqrt(err[:3] @ err[:3])), float(math.sqrt(err[3:] @ err[3:]))
    return float(math.sqrt(err @ err)), 0.0

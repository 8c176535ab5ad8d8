r"""Whole-body motion: an arm on a mobile base, the end-effector velocity split between them.

Seed 001 (Padalkar, "Dynamic Motion Primitives", equations 9-12):

.. math::

    m_{cap} = \frac{\sigma_{min} - \sigma_l}{\sigma_h - \sigma_l} \quad (9) \qquad
    b_{cap} = \frac{d - d_l}{d_h - d_l} \quad (10)

    v_{ee} = \frac{m_{cap}}{m_{cap} + b_{cap}}\, v \quad (11) \qquad
    v_b = \frac{b_{cap}}{m_{cap} + b_{cap}}\, v \quad (12)

with :math:`\sigma_{min}` the arm Jacobian's smallest singular value (the arm's remaining
dexterity), :math:`d` the distance from the base to the nearest obstacle, :math:`v` the desired
end-effector velocity in the world frame, :math:`v_{ee}` the arm's share and :math:`v_b` the
base's. Both caps are clipped to [0, 1] (REFERENCES section 8), so a dexterous arm far from
obstacles shares the motion evenly, an arm near a singularity hands it to the base, and a base
near an obstacle hands it to the arm. When both caps are 0 (a singular arm on a base at an
obstacle), nothing moves: both shares are 0 and the step is flagged ``stalled``.

The base (:class:`MobileBase`) is planar and kinematic: position ``(x, y)`` and heading
``theta``, driven by a planar twist ``(v_x, v_y, omega)`` of its centre (an omnidirectional
base such as seed 001's YouBot). Its translation is the horizontal part of :math:`v_b` (12),
scaled to ``max_speed`` (direction kept). Its heading rate is the base's share, by the same
caps, of

.. math::

    \omega = \frac{b_{cap}}{m_{cap} + b_{cap}}\,(\omega_z + k_\theta\, \phi)

clipped to ``max_yaw_rate``: :math:`\omega_z` is the tip's desired rotation about the
vertical (``task="pose"``; 0 for a position task) and :math:`k_\theta \phi` a *facing* term,
:math:`\phi` the angle from the arm's forward axis (the mount's x axis) to the bearing of the
target from the base centre, wrapped to :math:`(-\pi, \pi]`, ``heading_gain``
:math:`k_\theta` in 1/s (not used within ``face_radius`` of the centre, where the bearing is
undefined). So the base turns to keep the target in front of the arm, where the arm is most
dexterous: a target behind or beside the base is reached by turning and driving; an arm near a
singularity hands the turning to the base as it hands it the translation; near an obstacle
(:math:`b_{cap} \to 0`) the base neither drives nor turns.

The arm is given the rest at the tip: with ``r`` the horizontal vector from the base centre to
the tip, the base's twist moves the tip by :math:`v_{base} = v_t + \omega e_z \times r`, and the
arm gets :math:`v - v_{base}` (the vertical part, the sweep of the turning, whatever the base
could not do) and, for a pose task, :math:`\omega_{task} - \omega e_z` (it turns the hand back
by what the base's turning adds). Without a speed limit, for a horizontal ``v`` and a base that
does not turn this is exactly (11)-(12); turning adds the sweep :math:`\omega e_z \times r` to
the base's part and takes it from the arm's.
"""

from __future__ import annotations

import math

import numpy as np

from .._checks import as_array, positive, seconds
from ..errors import InvalidInputError
from .execute import ExecutionLog, _infer_mode
from .ik import WDLS, _rotation_error
from .kinematics import Kinematics

__all__ = ["manipulability_cap", "base_cap", "split_velocity", "MobileBase", "WholeBody"]


def _ramp(value, low, high, name_low, name_high):
    if not high > low:
        raise InvalidInputError(
            f"{name_high} must be greater than {name_low}, got {low} and {high}"
        )
    return np.clip((np.asarray(value, dtype=float) - low) / (high - low), 0.0, 1.0)


def manipulability_cap(sigma_min, sigma_l: float = 0.02, sigma_h: float = 0.15):
    """Equation 9, clipped to [0, 1]: ``(sigma_min - sigma_l) / (sigma_h - sigma_l)``."""
    return _ramp(sigma_min, sigma_l, sigma_h, "sigma_l", "sigma_h")


def base_cap(distance, d_l: float = 0.3, d_h: float = 1.0):
    """Equation 10, clipped to [0, 1]: ``(d - d_l) / (d_h - d_l)`` (``d = inf``: no obstacle)."""
    return _ramp(distance, d_l, d_h, "d_l", "d_h")


def split_velocity(
    v,
    sigma_min,
    distance,
    *,
    sigma_l: float = 0.02,
    sigma_h: float = 0.15,
    d_l: float = 0.3,
    d_h: float = 1.0,
):
    """Equations 9-12: the arm's and the base's shares of the end-effector velocity ``v``.

    Parameters
    ----------
    v : array_like (..., k)
        Desired end-effector velocity (world frame).
    sigma_min : float or array_like (...)
        The arm Jacobian's smallest singular value.
    distance : float or array_like (...)
        Distance from the base to the nearest obstacle (``np.inf`` for none).

    Returns
    -------
    v_arm, v_base : ndarray (..., k)
        ``m/(m + b) v`` and ``b/(m + b) v`` (both 0 where ``m + b = 0``).
    m_cap, b_cap : ndarray (...)
    """
    v = as_array(v, "v")
    m = manipulability_cap(sigma_min, sigma_l, sigma_h)
    b = base_cap(distance, d_l, d_h)
    total = m + b
    safe = np.where(total > 0, total, 1.0)
    fa = np.where(total > 0, m / safe, 0.0)[..., None]
    fb = np.where(total > 0, b / safe, 0.0)[..., None]
    return fa * v, fb * v, m, b


class MobileBase:
    """A planar kinematic base: ``(x, y, theta)``, driven by world-frame velocities.

    Parameters
    ----------
    x, y, theta : float
        Start pose (metres, radians).
    mount : array_like (4, 4), optional
        Where the arm's base sits on the mobile base (default 0.3 m above its centre).
    max_speed : float
        Largest planar speed in m/s (default 0.5); faster commands are scaled (direction kept).
    max_yaw_rate : float
        Largest heading rate in rad/s (default 1.0); faster commands are clipped.
    """

    def __init__(
        self,
        x=0.0,
        y=0.0,
        theta=0.0,
        *,
        mount=None,
        max_speed: float = 0.5,
        max_yaw_rate: float = 1.0,
    ):
        self.x, self.y, self.theta = float(x), float(y), float(theta)
        for name, value in (("x", self.x), ("y", self.y), ("theta", self.theta)):
            if not math.isfinite(value):
                raise InvalidInputError(f"{name} must be finite, got {value}")
        if mount is None:
            mount = np.eye(4)
            mount[2, 3] = 0.3
        self.mount = as_array(mount, "mount")
        if self.mount.shape != (4, 4):
            raise InvalidInputError(f"mount must have shape (4, 4), got {self.mount.shape}")
        self.max_speed = positive(max_speed, "max_speed")
        self.max_yaw_rate = positive(max_yaw_rate, "max_yaw_rate")

    @property
    def forward_angle(self) -> float:
        """World angle of the arm's forward axis (the mount's x axis turned by ``theta``)."""
        return self.theta + math.atan2(self.mount[1, 0], self.mount[0, 0])

    @property
    def position(self) -> np.ndarray:
        return np.array([self.x, self.y])

    def matrix(self) -> np.ndarray:
        """World pose of the arm's base: ``Trans(x, y, 0) Rz(theta) mount``."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        m = np.array(
            [[c, -s, 0.0, self.x], [s, c, 0.0, self.y], [0.0, 0.0, 1.0, 0.0], [0, 0, 0, 1.0]]
        )
        return m @ self.mount

    def limit(self, v) -> np.ndarray:
        """A planar velocity (2,) scaled down to ``max_speed`` (direction kept)."""
        speed = math.hypot(v[0], v[1])
        if speed > self.max_speed:
            return np.asarray(v, dtype=float) * (self.max_speed / speed)
        return np.asarray(v, dtype=float)

    def limit_yaw_rate(self, omega: float) -> float:
        """A heading rate clipped to ``[-max_yaw_rate, max_yaw_rate]``."""
        w = self.max_yaw_rate
        return -w if omega < -w else (w if omega > w else float(omega))

    def command(self, v, dt: float, omega: float = 0.0) -> None:
        """Move with the planar world velocity ``v`` (2,) of the centre and the heading rate
        ``omega`` for ``dt`` (explicit Euler)."""
        self.x += float(v[0]) * dt
        self.y += float(v[1]) * dt
        self.theta += omega * dt

    def __repr__(self) -> str:
        return f"MobileBase(x={self.x:.4g}, y={self.y:.4g}, theta={self.theta:.4g})"


class WholeBody:
    """An arm (:class:`~dmpkit.robot.kinematics.Kinematics`) on a :class:`MobileBase`.

    Parameters
    ----------
    arm : Kinematics
        The arm; its ``placement`` is set from the base at every step.
    base : MobileBase
    ik : WDLS, optional
        The arm's velocity IK (default ``WDLS(arm, task="position")``: seed 001 splits the
        end-effector's translation; ``task="pose"`` also works, the arm keeps the rotation).
    obstacles : array_like (k, 3), optional
        One row ``(x, y, radius)`` per obstacle: its centre in the world and its radius (finite,
        ``radius >= 0``; 0 for a point), else InvalidInputError. ``d`` of equation 10 is the
        smallest distance from the base centre to an obstacle's surface.
    sigma_l, sigma_h : float
        Equation 9's limits on the smallest singular value of the arm's task Jacobian (defaults
        0.02 and 0.15: the Panda's position Jacobian has about 0.26 at its ready pose, 0.13 at
        0.8 m reach and 0.04 at 0.85 m).
    d_l, d_h : float
        Equation 10's limits on the obstacle distance in metres (defaults 0.3 and 1.0).
    heading_gain : float
        :math:`k_\\theta` of the facing term in 1/s (default 1.0; 0 turns the base only with
        a pose task's rotation about the vertical).
    face_radius : float
        Within this horizontal distance (m) of the base centre the target's bearing is not
        used (default 0.15).
    q0 : array_like (n,), optional
        The arm's start joints (default ``arm.home``), within the joint limits (else
        InvalidInputError naming the joint).
    """

    def __init__(
        self,
        arm: Kinematics,
        base: MobileBase,
        ik: WDLS | None = None,
        *,
        obstacles=None,
        sigma_l: float = 0.02,
        sigma_h: float = 0.15,
        d_l: float = 0.3,
        d_h: float = 1.0,
        heading_gain: float = 1.0,
        face_radius: float = 0.15,
        q0=None,
    ):
        if not isinstance(arm, Kinematics):
            raise InvalidInputError("arm must be a dmpkit.robot.Kinematics")
        if not isinstance(base, MobileBase):
            raise InvalidInputError("base must be a MobileBase")
        self.arm, self.base = arm, base
        self.ik = WDLS(arm, task="position") if ik is None else ik
        if self.ik.kinematics is not arm:
            raise InvalidInputError("ik must be a WDLS built on arm")
        self.sigma_l, self.sigma_h, self.d_l, self.d_h = map(float, (sigma_l, sigma_h, d_l, d_h))
        manipulability_cap(0.0, self.sigma_l, self.sigma_h)  # checks the order
        base_cap(0.0, self.d_l, self.d_h)
        self.heading_gain = positive(heading_gain, "heading_gain", allow_zero=True)
        self.face_radius = positive(face_radius, "face_radius", allow_zero=True)
        self.obstacles = obstacles
        self.q = arm.home.copy() if q0 is None else arm.check_configuration(q0, "q0")
        self.arm.placement = base.matrix()

    @property
    def obstacles(self) -> np.ndarray:
        return self._obstacles

    @obstacles.setter
    def obstacles(self, value) -> None:
        if value is None:
            self._obstacles = np.zeros((0, 3))
            return
        o = as_array(value, "obstacles")  # finite numbers
        if o.ndim != 2 or o.shape[1] != 3:
            hint = (
                " (each obstacle is x, y and its radius: [[x, y, 0.0]] for a point)"
                if o.shape[-1:] == (2,)
                else " ([[x, y, radius], ...], one row per obstacle)"
            )
            raise InvalidInputError(f"obstacles must have shape (k, 3), got {o.shape}{hint}")
        if np.any(o[:, 2] < 0.0):
            k = int(np.flatnonzero(o[:, 2] < 0.0)[0])
            raise InvalidInputError(
                f"obstacles: radius must be non-negative, got {o[k, 2]:g} in row {k}"
            )
        self._obstacles = o.copy()

    def obstacle_distance(self) -> float:
        """``d`` of equation 10: the base centre's distance to the nearest obstacle surface."""
        if self._obstacles.shape[0] == 0:
            return math.inf
        o = self._obstacles
        d = np.hypot(o[:, 0] - self.base.x, o[:, 1] - self.base.y) - o[:, 2]
        return float(max(d.min(), 0.0))

    def tip(self) -> np.ndarray:
        """The end effector's world pose (7,)."""
        self.arm.placement = self.base.matrix()
        return self.arm.forward(self.q)

    def step(self, target, target_velocity, dt: float, *, gain: float | None = None) -> dict:
        """One tick: split :math:`\\dot x_r = \\dot x_d + K_p (x_d - x)` between base and arm.

        Parameters
        ----------
        target : array_like (3,) or (7,)
            Desired position (``task="position"``) or pose.
        target_velocity : array_like (3,) or (6,)
        dt : float
        gain : float, optional
            :math:`K_p` (default ``0.5 / dt``).

        Returns
        -------
        dict
            ``v`` (the reference velocity), ``v_arm`` (the arm's share, world) and ``v_base``
            (3,: the tip velocity the base's twist gives, eq. 12 up to speed limits),
            ``base_twist`` (``v_x, v_y, omega`` of the base centre), ``heading_error``
            (:math:`\\phi`, rad), ``m_cap``, ``b_cap``, ``sigma_min``, ``distance``,
            ``stalled``, ``error``, ``qd``.
        """
        dt = seconds(dt, "dt")
        kp = 0.5 / dt if gain is None else positive(gain, "gain", allow_zero=True)
        ik = self.ik
        target = ik._target(target)
        xd = as_array(target_velocity, "target_velocity")
        if xd.shape != (ik.m,):
            raise InvalidInputError(f"target_velocity must have shape ({ik.m},), got {xd.shape}")
        self.arm.placement = self.base.matrix()
        p, rot, jac = self.arm.transform_and_jacobian(self.q)
        err = ik._error_at(p, rot, target)
        v = xd + kp * err
        sigma = float(np.linalg.svd(jac[: ik.m], compute_uv=False)[-1])
        dist = self.obstacle_distance()
        _, v_b, m, b = split_velocity(
            v[:3],
            sigma,
            dist,
            sigma_l=self.sigma_l,
            sigma_h=self.sigma_h,
            d_l=self.d_l,
            d_h=self.d_h,
        )
        m, b = float(m), float(b)
        stalled = m + b == 0.0
        share = 0.0 if stalled else b / (m + b)
        base = self.base
        # the target's bearing from the base centre against the arm's forward axis
        tx, ty = float(target[0]) - base.x, float(target[1]) - base.y
        phi = 0.0
        if math.hypot(tx, ty) > self.face_radius:
            phi = math.atan2(ty, tx) - base.forward_angle
            phi = math.atan2(math.sin(phi), math.cos(phi))
        omega_task = float(v[5]) if ik.m == 6 else 0.0
        omega = base.limit_yaw_rate(share * (omega_task + self.heading_gain * phi))
        # the base's translation is its share (eq. 12); turning about its centre sweeps the tip
        # by omega e_z x r, which the arm takes back
        rx, ry = float(p[0]) - base.x, float(p[1]) - base.y
        v_trans = base.limit(v_b[:2])
        v_tip = np.array([v_trans[0] - omega * ry, v_trans[1] + omega * rx, 0.0])
        v_arm = v.copy()
        if stalled:
            v_arm[:] = 0.0
        else:
            v_arm[:2] -= v_tip[:2]
            if ik.m == 6:
                v_arm[5] -= omega
        qd = ik.velocity(self.q, v_arm, jac, dt=dt, rotation=rot)
        self.q = self.q + qd * dt
        base.command(v_trans, dt, omega)
        self.arm.placement = base.matrix()
        return {
            "v": v,
            "v_arm": v_arm,
            "v_base": v_tip,
            "base_twist": np.array([v_trans[0], v_trans[1], omega]),
            "heading_error": phi,
            "m_cap": m,
            "b_cap": b,
            "sigma_min": sigma,
            "distance": dist,
            "stalled": stalled,
            "error": err,
            "qd": qd,
        }

    def execute(
        self, runner, dt: float = 0.01, *, end_time=None, max_time=None, gain=None, callback=None
    ):
        """Run a position (or Pose) DMP with the whole body; the runner is fed the measured tip.

        Returns an :class:`~dmpkit.robot.execute.ExecutionLog` whose ``info`` holds the base
        path (``"base"``, (T, 3): x, y, theta) and the caps (``"m_cap"``, ``"b_cap"``).
        """
        mode = _infer_mode(runner, self.arm)
        want = "pose" if self.ik.task == "pose" else "position"
        if mode != want:
            raise InvalidInputError(
                f"runner: the whole body's IK task is {want!r}, the DMP is {mode}"
            )
        dt = seconds(dt, "dt")
        duration = float(getattr(runner, "duration", 1.0))
        t_stop = end_time if end_time is not None else (max_time or 3.0 * duration + 1.0)
        t_stop = seconds(t_stop, "end_time")
        ticks = int(math.ceil(t_stop / dt - 1e-9))
        rows = {
            k: []
            for k in (
                "t",
                "cmd",
                "meas",
                "q",
                "qd",
                "phase",
                "ep",
                "eo",
                "base",
                "m",
                "b",
                "sc",
                "cl",
                "da",
            )
        }
        state = runner.state
        t = 0.0
        k = 0
        while True:
            pose = self.tip()
            x = pose if mode == "pose" else pose[:3]
            if mode == "pose":
                rot = self.arm.forward_matrix(self.q)[:3, :3]
                eo = float(np.linalg.norm(_rotation_error(state.y[3:].tolist(), rot)))
            else:
                eo = 0.0
            rows["t"].append(t)
            rows["cmd"].append(state.y.copy())
            rows["meas"].append(x.copy())
            rows["q"].append(self.q.copy())
            rows["phase"].append(state.phase)
            rows["ep"].append(float(np.linalg.norm(state.y[:3] - pose[:3])))
            rows["eo"].append(eo)
            rows["base"].append([self.base.x, self.base.y, self.base.theta])
            if k >= ticks:
                rows["qd"].append(np.zeros(self.arm.n_joints))
                rows["m"].append(np.nan)
                rows["b"].append(np.nan)
                for key in ("sc", "cl", "da"):
                    rows[key].append(False)
                break
            new = runner.step(dt, y=x)
            vel = 0.5 * (state.yd + new.yd)
            info = self.step(state.y, vel, dt, gain=gain)
            rows["qd"].append(info["qd"])
            rows["m"].append(info["m_cap"])
            rows["b"].append(info["b_cap"])
            rows["sc"].append(self.ik.scale < 1.0)
            rows["cl"].append(self.ik.clamped)
            rows["da"].append(self.ik.damping_used > 0.0)
            state = new
            k += 1
            t = k * dt
            if callback is not None and callback(t, state, self):
                ticks = k
            elif end_time is None and runner.done:
                ticks = k
        arr = {key: np.asarray(val) for key, val in rows.items()}
        return ExecutionLog(
            t=arr["t"],
            commanded=arr["cmd"],
            measured=arr["meas"],
            joints=arr["q"],
            joint_velocities=arr["qd"],
            phase=arr["phase"],
            position_error=arr["ep"],
            orientation_error=arr["eo"],
            velocity_scaled=arr["sc"].astype(bool),
            limit_clamped=arr["cl"].astype(bool),
            damped=arr["da"].astype(bool),
            mode=mode,
            done=bool(runner.done),
            reached=bool(arr["ep"][-1] <= 1e-3),
            info={"base": arr["base"], "m_cap": arr["m"], "b_cap": arr["b"], "dt": dt},
        )

    def __repr__(self) -> str:
        return f"WholeBody({self.arm!r}, {self.base!r}, obstacles={len(self._obstacles)})"

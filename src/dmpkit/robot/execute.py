r"""Executing a DMP on a robot: one loop, closed through the measured pose.

Every control tick ``k`` (period ``dt``), :func:`execute`

1. reads the measured joints ``q_k`` from the robot backend (``robot.joint_positions()``) and
   computes the measured tip pose ``x_k`` and the Jacobian ``J(q_k)`` in one kinematics pass;
2. steps the DMP runner with the measurement, ``run.step(dt, y=...)``: phase stopping, goal
   changes (``run.goal = ...``) and coupling terms act on the real robot state, as in the
   runner itself; the new state gives :math:`x_d(t_{k+1}), \dot x_d(t_{k+1})`. The runner is
   given the tracking error beyond a band (see "Phase stopping on a physical robot" below);
   within it, it takes its nominal step;
3. forms the reference task velocity of seed 000, section 4.2,
   :math:`\dot x_r = \dot x_d + K_p (x_d - x)`, with the feed-forward taken over the tick
   (:math:`\dot x_d = (\dot x_d(t_k) + \dot x_d(t_{k+1}))/2`, which moves :math:`x_d(t_k)` to
   :math:`x_d(t_{k+1})` to third order in ``dt``) and the error :math:`x_d(t_k) - x_k`
   (``[p_d - p; Log(q_d q^*)]`` for a pose);
4. turns it into joint velocities with the WDLS IK (:class:`~dmpkit.robot.ik.WDLS`) and sends
   :math:`q_r = q_k + \dot q\,dt, \dot q` to the robot (``robot.command(q_r, qd_r, dt)``),
   which advances time by ``dt``.

The error recursion is :math:`e_{k+1} = (1 - K_p dt) e_k + O(dt^3) + O(|\Delta q|^2)` (the
linearization of the kinematics over one tick), so the tip follows the DMP to a few
micrometres at 1 kHz with the default :math:`K_p = 0.5/dt`.

Three kinds of DMP run this way (``mode``):

* ``"pose"``: a :class:`~dmpkit.manifold.ManifoldDMP` on :class:`~dmpkit.spaces.Pose` (its runner's
  ``y`` is ``(x, y, z, qw, qx, qy, qz)`` and ``yd`` is ``[v; omega]``, world frame);
* ``"position"``: a Euclidean DMP on the tip position (3-D, or 2-D for a planar arm); the
  orientation is left free (the IK solves the position rows only);
* ``"joints"``: a DMP learned on joint trajectories, executed directly (``q_r = y``,
  ``qd_r = yd``, clipped into the joint limits) and fed back with the measured joints. The
  step ``q_r - q_k`` and ``yd`` are scaled together (one factor, the direction kept) to the
  joint speed limits, flagged in ``log.velocity_scaled``: a runner that starts away from the
  robot's joints (``log.info["start_offset"]``, the largest joint offset at the start, in rad)
  is approached at the speed limits, never jumped to.

Phase stopping on a physical robot
----------------------------------
A robot that follows its command still lags behind it: the measured point at :math:`t_k` is
where the robot got to on its way to :math:`x_d(t_k)`. In pybullet the Panda's position motors
trail by about one physics step of motion (at 240 Hz, up to 3.8 mrad at 0.9 rad/s; 1 mm at
0.4 m/s). The runner's phase stopping (:mod:`dmpkit.runner`) takes every persistent error for
a robot that is held back: its pull and the displacement ``sigma`` it accumulates (about
``alpha_py / lambda``, 12.5 times the error with the default gains) slow the phase with
:math:`s = 1 / (1 + \alpha_{px} |e - \sigma|^2)`. Fed the whole error, a 2 s joint move
tracked within 1 mrad ran at ``s`` of about 0.2 and was still 0.2 rad from its goal at 3 s.
So the error passed to the runner is shortened by a band, position and rotation apart,

.. math:: e_{fed} = e \max(0, 1 - b / |e|), \qquad
          b = \mathrm{feedback\_tolerance} + \frac{\mathrm{feedback\_lag}}{dt}
          |x_k - x_{k-1}|,

the robot's own motion over ``feedback_lag`` (default two ticks: the tick it executes and
one of latency) plus a fixed dead band (for a pose, the rotation band is the angle the tip
turned, ``|Log(q_k q_{k-1}^*)|``; the fed quaternion is :math:`\mathrm{Exp}(k\,\mathrm{Log}(q
q_d^*)) q_d`). Within the band the runner takes its nominal step (no ``y``). A robot that
follows finishes at the nominal time (the 2 s joint move above: done at 2.004 s, as on an
ideal robot); a robot that is held stops moving, its band falls to ``feedback_tolerance`` at
once and the DMP waits as before (``tests/test_robot_trial3.py``). ``feedback_lag=0`` feeds
the whole error every tick.

With the C kernel of the IK built (:mod:`dmpkit.robot._wdls_kernel`), steps 1, 3 and 4 of a
pose or position tick are two C calls around Pinocchio's: one writes the measured point
into its row of the log and computes the tracking error and its norms; the other forms
:math:`\dot x_r`, solves the WDLS and applies the joint limits, writing the joint velocity
and reference into their rows of the log. Without it the same loop runs in plain Python
floats with the float kernel; on the undamped path both give the same floats.

A robot backend is any object with ``kinematics`` (a :class:`~dmpkit.robot.kinematics.Kinematics`
or :class:`~dmpkit.robot.planar.PlanarArm`), ``joint_positions() -> (n,)`` (a new array each
call),
``command(q_ref, qd_ref, dt)`` and ``wrench() -> (6,) or None``. :class:`KinematicRobot` is the
ideal one (the command is followed exactly); ``dmpkit.robot.sim.PybulletArm`` is a physical one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from operator import gt, lt

import numpy as np

from .._checks import choice, positive, seconds
from ..errors import InvalidInputError
from ..spaces import Pose, quat_log_of_product
from ..ude import _exp_times
from .ik import WDLS, _ckernel

__all__ = ["KinematicRobot", "ExecutionLog", "execute"]

_follow = None if _ckernel is None else _ckernel.follow


class KinematicRobot:
    """An ideal robot: the commanded joint positions are reached exactly at every tick.

    Parameters
    ----------
    kinematics : Kinematics or PlanarArm
    q0 : array_like (n,), optional
        Start configuration (default ``kinematics.home``).

    Notes
    -----
    :meth:`hold` freezes the joints (as if something held the arm): commands are ignored until
    :meth:`release`. Commands are clipped into the joint limits; a ``q0`` outside them (by
    more than ``dmpkit.robot._joints.LIMIT_TOLERANCE``, 1e-6) is refused with InvalidInputError
    naming the joint, as ``PybulletArm(q0=...)``, ``PybulletArm.reset`` and
    ``Kinematics.from_urdf(q_fixed=...)`` refuse one.
    """

    def __init__(self, kinematics, q0=None):
        self.kinematics = kinematics
        q = kinematics.home.copy() if q0 is None else kinematics.check_configuration(q0, "q0")
        self._lo = np.asarray(kinematics.lower, dtype=float)
        self._hi = np.asarray(kinematics.upper, dtype=float)
        self._lol, self._hil = self._lo.tolist(), self._hi.tolist()
        # the limits as the C kernel's command reads them (bytearrays of doubles)
        self._lo_b, self._hi_b = bytearray(self._lo.tobytes()), bytearray(self._hi.tobytes())
        self._n = (kinematics.n_joints,)
        self._link_state(bytearray(8 * kinematics.n_joints), bytearray(8 * kinematics.n_joints))
        self._q[:] = np.clip(q.astype(float), self._lo, self._hi)
        self.t = 0.0
        self.held = False

    def _link_state(self, qb: bytearray, qdb: bytearray) -> None:
        """The joints and velocities live in two bytearrays (the C command writes them
        without a buffer export); ``_q`` and ``_qd`` are numpy views of them."""
        self._qb, self._qdb = qb, qdb
        self._q = np.frombuffer(qb)
        self._qd = np.frombuffer(qdb)

    def __getstate__(self):
        state = self.__dict__.copy()
        del state["_q"], state["_qd"]  # views of the bytearrays: re-linked on load
        return state

    def __setstate__(self, state) -> None:
        self.__dict__.update(state)
        self._link_state(self._qb, self._qdb)

    def joint_positions(self) -> np.ndarray:
        return self._q.copy()

    def joint_velocities(self) -> np.ndarray:
        return self._qd.copy()

    def _vector(self, value, name: str) -> np.ndarray:
        """``value`` as a new float array of shape (n,), or InvalidInputError naming it."""
        try:
            arr = np.array(value, dtype=float)  # a copy: the caller may reuse its array
        except (TypeError, ValueError):
            raise InvalidInputError(
                f"{name} must be {self.kinematics.n_joints} numbers, got {type(value).__name__}"
            ) from None
        if arr.shape != (self.kinematics.n_joints,):
            raise InvalidInputError(
                f"{name} must have shape ({self.kinematics.n_joints},), got {arr.shape}"
            )
        return arr

    def set_joint_positions(self, q) -> None:
        """Teleport (for tests: a perturbation, a NaN sensor): shape (n,), NaN allowed."""
        self._q[:] = self._vector(q, "q")

    def command(self, q_ref, qd_ref, dt: float) -> None:
        """Follow ``q_ref`` exactly (clipped into the limits) unless held; time advances by dt.

        ``q_ref`` and ``qd_ref``: finite, shape (n,); ``dt`` finite and positive, else
        InvalidInputError naming the argument."""
        if (
            _follow is not None
            and type(q_ref) is np.ndarray
            and type(qd_ref) is np.ndarray
            and type(dt) is float
            and 0.0 < dt < math.inf
            and _follow(q_ref, qd_ref, self._lo_b, self._hi_b, self._qb, self._qdb, self.held) == 0
        ):  # the common case in one C call: finite (n,) float vectors, copied into the
            # robot's own arrays (q_ref clipped into the limits; held: qd = 0)
            self.t += dt
            return
        n = self._n
        if type(q_ref) is np.ndarray and q_ref.shape == n and q_ref.dtype == np.float64:
            q = q_ref.copy()  # a copy: the caller may reuse its array
        else:
            q = self._vector(q_ref, "q_ref")
        ql = q.tolist()
        if not math.isfinite(sum(ql)):
            raise InvalidInputError("q_ref contains NaN or inf values")
        if type(qd_ref) is np.ndarray and qd_ref.shape == n and qd_ref.dtype == np.float64:
            qd = qd_ref.copy()
        else:
            qd = self._vector(qd_ref, "qd_ref")
        if not math.isfinite(sum(qd.tolist())):
            raise InvalidInputError("qd_ref contains NaN or inf values")
        if type(dt) is not float or not 0.0 < dt < math.inf:
            dt = positive(dt, "dt")
        if not self.held:
            if any(map(lt, ql, self._lol)) or any(map(gt, ql, self._hil)):
                q = np.minimum(np.maximum(q, self._lo), self._hi)
            self._q[:] = q
            self._qd[:] = qd
        else:
            self._qd[:] = 0.0
        self.t += dt

    def wrench(self):
        """No force sensor on a kinematic robot: ``None``."""
        return None

    def hold(self) -> None:
        """Freeze the joints (commands are ignored) until :meth:`release`."""
        self.held = True

    def release(self) -> None:
        self.held = False

    def __repr__(self) -> str:
        return f"KinematicRobot({self.kinematics!r}, held={self.held})"


@dataclass
class ExecutionLog:
    """What :func:`execute` did, one row per control tick (plus the final measurement).

    Attributes
    ----------
    t : ndarray (T,)
        Times of the measurements.
    commanded : ndarray (T, d)
        The DMP's desired point ``x_d(t)`` (pose, position or joints).
    measured : ndarray (T, d)
        The measured point ``x(t)`` (from the measured joints).
    joints : ndarray (T, n)
        Measured joint positions.
    joint_velocities : ndarray (T, n)
        Commanded joint velocities (0 in the last row).
    phase : ndarray (T,)
        The runner's phase.
    position_error, orientation_error : ndarray (T,)
        ``|p_d - p|`` in metres (joints mode: ``|q_d - q|`` in rad) and the rotation angle
        ``|Log(q_d q^*)|`` in radians (0 unless ``mode="pose"``).
    velocity_scaled, limit_clamped, damped : ndarray (T,) of bool
        The IK's flags per tick: joint velocities scaled down to their limits, a joint stopped
        at a position limit, singularity damping active.
    mode : str
    done : bool
        The DMP finished: its runner is ``done`` at the end (phase over, ``t >= duration``,
        and the *command* settled on the goal: within 1e-3 of the DMP's extent, velocity
        within 1e-3 extent / duration; :attr:`dmpkit.runner.Runner.done`). Without
        ``end_time`` the loop stops as soon as it is (``info["stopped"] == "done"``); False
        means it stopped first, on ``max_time`` (a held robot makes the DMP wait), on
        ``end_time`` or on the callback (``info["stopped"]``).
    reached : bool
        The *robot* got there: the final measured point is within ``tolerance`` (of
        :func:`execute`) of both the DMP's final command and its goal (the position part for
        poses). ``done and reached``: the movement finished and the robot is at its goal.
        ``done and not reached``: the command finished but the robot could not follow (a goal
        outside the workspace, where the arm stretches towards it; a robot still held).
        ``reached and not done``: the robot is at the goal but the command had not settled
        when the run was stopped.
    info : dict
        ``dt``, ``gain``, ``feedback``, ``feedback_tolerance``, ``feedback_lag``,
        ``fed_ticks`` (ticks on which the runner was given a measurement, i.e. the error
        exceeded the band), ``stopped`` (``"done"``, ``"max_time"``, ``"end_time"`` or
        ``"callback"``), ``start_offset`` (joints mode).
    """

    t: np.ndarray
    commanded: np.ndarray
    measured: np.ndarray
    joints: np.ndarray
    joint_velocities: np.ndarray
    phase: np.ndarray
    position_error: np.ndarray
    orientation_error: np.ndarray
    velocity_scaled: np.ndarray
    limit_clamped: np.ndarray
    damped: np.ndarray
    mode: str
    done: bool
    reached: bool
    info: dict = field(default_factory=dict)

    @property
    def final_position_error(self) -> float:
        return float(self.position_error[-1])

    @property
    def final_orientation_error(self) -> float:
        return float(self.orientation_error[-1])

    def __repr__(self) -> str:
        return (
            f"ExecutionLog(mode={self.mode!r}, ticks={self.t.size - 1}, t_end={self.t[-1]:.4g}, "
            f"max position error={self.position_error.max():.3g}, "
            f"final={self.final_position_error:.3g}, done={self.done}, reached={self.reached})"
        )


def _beyond_band(cmd, x, ep, eo, band_p, band_o, pose_mode):
    """The measured point moved towards the command ``cmd`` by the band: the error
    ``x - cmd`` shortened by ``band_p`` (its rotation part, for a pose, by ``band_o`` along
    the geodesic), zero within the band; a new array. ``ep``, ``eo``: the error's norms."""
    kp = 1.0 - band_p / ep if ep > band_p else 0.0
    if not pose_mode:
        return cmd + kp * (x - cmd)
    c, m = cmd.tolist(), x.tolist()
    out = [a + kp * (b - a) for a, b in zip(c[:3], m[:3], strict=True)]
    if eo > band_o:  # Exp(k Log(q q_d^*)) q_d: the rotation from q_d towards q, shortened
        k = 1.0 - band_o / eo
        rx, ry, rz = (k * v for v in quat_log_of_product(m[3:], c[3:]))
        out.extend(_exp_times(rx, ry, rz, c[3:]))
    else:
        out.extend(c[3:])
    return np.array(out)


def _check_runner_fits(runner, mode: str, kin, planar: bool) -> None:
    """InvalidInputError naming the mode and the runner unless the runner's space fits the
    mode: a Pose runner for ``"pose"``; a Euclidean runner with the tip position's dimension
    for ``"position"``, with one dimension per joint for ``"joints"``."""
    space = getattr(runner, "space", None)
    d = len(runner.state.y)
    what = f"a DMP on {space!r}" if space is not None else f"a {d}-dimensional Euclidean DMP"
    name = type(runner).__name__
    if mode == "pose":
        if not isinstance(space, Pose):
            raise InvalidInputError(
                f"mode='pose' needs a runner of a Pose DMP (x, y, z, qw, qx, qy, qz); the "
                f"runner ({name}) is {what}"
            )
        return
    if space is not None:
        hint = "; use mode='pose'" if isinstance(space, Pose) else ""
        raise InvalidInputError(
            f"mode={mode!r} needs a runner of a Euclidean DMP; the runner ({name}) is {what}{hint}"
        )
    want = (2 if planar else 3) if mode == "position" else kin.n_joints
    if d != want:
        unit = "the tip position" if mode == "position" else f"the robot's {want} joints"
        raise InvalidInputError(
            f"mode={mode!r} needs a runner with {want} dimensions ({unit}); the runner "
            f"({name}) is {what}"
        )


def _infer_mode(runner, kin) -> str:
    space = getattr(runner, "space", None)
    if space is not None:
        if isinstance(space, Pose):
            return "pose"
        raise InvalidInputError(
            f"runner: a DMP on {space!r} cannot drive a robot; use Pose, a position or joints"
        )
    d = len(runner.state.y)
    pos_dim = 2 if getattr(kin, "task_dim", None) == 2 else 3
    n = kin.n_joints
    if d == pos_dim and d == n:
        raise InvalidInputError(
            f"mode: the runner has {d} dimensions, both the tip position and the joints; "
            "pass mode='position' or mode='joints'"
        )
    if d == pos_dim:
        return "position"
    if d == n:
        return "joints"
    raise InvalidInputError(
        f"runner: its DMP has {d} dimensions; the robot needs a pose (Pose DMP), a position "
        f"({pos_dim}) or joints ({n})"
    )


def execute(
    runner,
    robot,
    ik: WDLS | None = None,
    dt: float | None = None,
    *,
    end_time: float | None = None,
    max_time: float | None = None,
    feedback: bool = True,
    feedback_tolerance: float = 0.0,
    feedback_lag: float | None = None,
    gain: float | None = None,
    mode: str | None = None,
    couplings=None,
    measurements=None,
    callback=None,
    tolerance: float = 1e-3,
) -> ExecutionLog:
    """Run a DMP runner on a robot backend, closed loop (see the module notes).

    Parameters
    ----------
    runner
        ``dmp.runner(...)`` of a Pose DMP, a Euclidean DMP (tip position) or a joint-space DMP.
        Its start should be the robot's current pose (or joints).
    robot
        A backend: ``kinematics``, ``joint_positions()``, ``command(q_ref, qd_ref, dt)``.
    ik : WDLS, optional
        The velocity IK (default ``WDLS(robot.kinematics, task=...)`` with its defaults).
    dt : float, optional
        Control period in seconds. Default: the robot's own period when it has one (its
        ``control_period`` attribute: one physics step, ``sim.time_step``, for
        :class:`~dmpkit.robot.sim.PybulletArm`, whose ``command`` refuses a ``dt`` that is not a
        whole multiple of it), else 1 ms.
    end_time : float, optional
        Stop at this time. Default: when the runner is ``done`` (at most ``max_time``).
    max_time : float, optional
        Safety cap without ``end_time`` (default ``3 * runner.duration + 1`` s): a robot held
        forever makes the DMP wait forever.
    feedback : bool
        Pass the measured pose to ``run.step(dt, y=...)`` (phase stopping). Default True.
    feedback_tolerance : float
        A fixed dead band added to the lag band (metres for the position, radians for the
        rotation, rad for joints; default 0): the runner is given only the tracking error
        beyond ``feedback_tolerance + feedback_lag / dt * |x_k - x_k-1|`` (see "Phase
        stopping on a physical robot"), and no measurement on ticks within it. Use it for a
        robot with a steady error that is not motion (sensor noise, a static offset under
        load, a controller with a steady-state error): below it phase stopping ignores the
        robot. A held robot exceeds any small band at once.
    feedback_lag : float, optional
        Seconds of the robot's own motion that count as following (default ``2 * dt``: a
        robot up to two ticks behind its command is not slowed). Raise it for a robot with
        more latency (a real arm over a network): about the robot's delay ``n dt`` (or
        ``2 n dt``); 0 feeds the whole error every tick.
    gain : float, optional
        :math:`K_p` of :math:`\\dot x_r = \\dot x_d + K_p (x_d - x)` in 1/s (default ``0.5/dt``).
        For a robot that moves by its commanded step ``n`` ticks late the loop
        :math:`e_{k+1} = e_k - K_p dt\\, e_{k-n}` is stable only for :math:`K_p dt < 2
        \\sin(\\pi / (2 (2n + 1)))` (0.45 for ``n = 3``): lower it for ``n > 2``, e.g.
        ``gain = 1 / feedback_lag`` (docs/robot.md, "A robot that lags"; the bound: Levin and
        May 1976, a delayed linear difference equation).
    mode : {"pose", "position", "joints"}, optional
        Inferred from the runner (see the module notes) unless given; a given mode must fit
        the runner (a Pose runner for ``"pose"``, a Euclidean runner with the tip position's
        dimension for ``"position"`` or one dimension per joint for ``"joints"``), else
        InvalidInputError naming both.
    couplings : list, optional
        Set ``runner.couplings`` before the run (Euclidean runners).
    measurements : callable, optional
        ``measurements(robot) -> dict`` passed to ``run.step(dt, y=..., **dict)`` each tick,
        e.g. ``lambda r: {"force": r.wrench()[:3]}`` for a force coupling.
    callback : callable, optional
        ``callback(t, state, robot)`` after every tick (the place to hold the robot, move the
        goal, log more); a return value of True stops the run.
    tolerance : float
        Final position error (m, or rad in joints mode: the norm over the joints) under which
        ``log.reached`` is True (default 1e-3).

    Returns
    -------
    ExecutionLog

    Raises
    ------
    InvalidInputError
        A robot without the backend methods, a runner whose dimension fits no mode, a
        measurement with NaN (named with the time), bad ``dt`` / ``gain``.
    """
    for attr in ("kinematics", "joint_positions", "command"):
        if not hasattr(robot, attr):
            raise InvalidInputError(
                f"robot must have {attr!r} (a backend: see dmpkit.robot.execute)"
            )
    if not (callable(getattr(runner, "step", None)) and hasattr(runner, "state")):
        hint = " (pass dmp.runner(), not the DMP)" if hasattr(runner, "runner") else ""
        raise InvalidInputError(
            f"runner must be a DMP runner, e.g. dmp.runner(), got {type(runner).__name__}{hint}"
        )
    if callback is not None and not callable(callback):
        raise InvalidInputError(f"callback must be callable, got {type(callback).__name__}")
    if measurements is not None and not callable(measurements):
        raise InvalidInputError(
            f"measurements must be callable (robot -> dict), got {type(measurements).__name__}"
        )
    kin = robot.kinematics
    if dt is None:
        dt = getattr(robot, "control_period", None)
        dt = 1e-3 if dt is None else dt
    dt = seconds(dt, "dt")
    steps_of = getattr(robot, "_physics_steps", None)
    if steps_of is not None:  # a simulator advances by whole physics steps: refused up front,
        steps_of(dt)  # before the runner has stepped
    mode = (
        _infer_mode(runner, kin)
        if mode is None
        else choice(mode, "mode", ("pose", "position", "joints"))
    )
    planar = getattr(kin, "task_dim", None) == 2
    if mode == "pose" and planar:
        raise InvalidInputError("mode: a planar arm executes position or joint DMPs")
    _check_runner_fits(runner, mode, kin, planar)
    kp = 0.5 / dt if gain is None else positive(gain, "gain", allow_zero=True)
    fb_tol = positive(feedback_tolerance, "feedback_tolerance", allow_zero=True)
    lag = (
        2.0 * dt
        if feedback_lag is None
        else positive(feedback_lag, "feedback_lag", allow_zero=True)
    )
    if mode != "joints":
        if ik is None:
            ik = WDLS(kin, task="pose" if mode == "pose" else "position")
        elif not isinstance(ik, WDLS) or ik.kinematics is not kin:
            raise InvalidInputError("ik must be a WDLS built on robot.kinematics")
        elif (mode == "pose") != (ik.task == "pose"):
            raise InvalidInputError(f"ik: task {ik.task!r} does not fit a {mode} DMP")
        ik.reset()
    if couplings is not None:
        if not hasattr(type(runner), "couplings"):
            raise InvalidInputError("couplings: this runner takes its couplings at construction")
        if isinstance(couplings, str) or not hasattr(couplings, "__iter__"):
            raise InvalidInputError(
                f"couplings must be a list of Coupling objects, got {type(couplings).__name__}"
            )
        runner.couplings = couplings
    duration = float(getattr(runner, "duration", 1.0))
    if end_time is not None:
        t_stop = seconds(end_time, "end_time")
    else:
        t_stop = seconds(max_time, "max_time") if max_time is not None else 3.0 * duration + 1.0
    n = kin.n_joints
    ticks = int(math.ceil(t_stop / dt - 1e-9))
    state = runner.state

    # logs: Python lists of per-tick values (appending is cheaper than writing into arrays);
    # every appended array is a fresh one (runner states, measurements, IK outputs)
    log_t, log_cmd, log_meas, log_q, log_qd, log_phase = [], [], [], [], [], []
    log_ep, log_eo, log_scaled, log_clamped, log_damped = [], [], [], [], []
    zeros_n = np.zeros(n)

    lo = np.asarray(kin.lower, dtype=float)
    hi = np.asarray(kin.upper, dtype=float)
    ivl = 1.0 / np.asarray(kin.velocity_limit, dtype=float)  # joints mode's speed limits
    ivl_dt = ivl / dt
    start_offset = None  # joints mode: max |y0 - q0| (rad)
    step = runner.step
    n_fed = 0  # ticks on which the runner was given a measurement
    reason = "end_time" if end_time is not None else "max_time"  # why the loop ends
    lag_ticks = lag / dt
    prev = None  # the last tick's measured point (floats)
    t = 0.0
    k = 0
    stopped = False
    pose_mode = mode == "pose"
    tip_weights = ik is not None and ik.weights_frame == "tip"
    joint_mode = mode == "joints"
    velocity = None if ik is None else ik.velocity
    tip_state = None if (joint_mode or planar) else kin.tip_state
    jac = rot = None
    # the C kernel's tick (dmpkit.robot._wdls_kernel): one call for the measured point and
    # the tracking error, one for the reference velocity, the WDLS solve and the limits; the
    # measured points, joint velocities and joint references are rows of arrays made once
    fast = ik is not None and ik._fast and (planar or hasattr(kin, "_tick_state"))
    if fast:
        c_measure, c_tick, c_check = _ckernel.measure, _ckernel.tick, _ckernel.check_joints
        ctx, cstate = ik._ctx, ik._state
        c_mode = 2 if planar else (0 if pose_mode else 1)
        tick_state = None if planar else kin._tick_state
        # the logs the kernel writes by row: bytearrays (no buffer export per tick) and numpy
        # views of them (the rows passed to the runner and the robot)
        width = 7 if pose_mode else 3
        meas_buf = bytearray(8 * (ticks + 1) * width)
        qd_buf = bytearray(8 * (ticks + 1) * n)
        qr_buf = bytearray(8 * max(ticks, 1) * n)
        meas_rows = None if planar else np.frombuffer(meas_buf).reshape(ticks + 1, width)
        qd_rows = np.frombuffer(qd_buf).reshape(ticks + 1, n)
        qr_rows = np.frombuffer(qr_buf).reshape(max(ticks, 1), n)
        log_flags = []
        no_lo = bytearray(np.full(n, -np.inf).tobytes())
        no_hi = bytearray(np.full(n, np.inf).tobytes())
    while True:
        q = robot.joint_positions()  # a new array each call (the log keeps it)
        if not fast or type(q) is not np.ndarray or c_check(q, no_lo, no_hi) != 0:
            if type(q) is not np.ndarray or q.dtype != np.float64:
                q = np.array(q, dtype=float)
            if q.shape != (n,) or not math.isfinite(sum(q.tolist())):
                if q.shape != (n,):
                    raise InvalidInputError(
                        f"robot.joint_positions() must return shape ({n},), got {q.shape}"
                    )
                raise InvalidInputError(
                    "measured joint positions (robot.joint_positions()) contain NaN or inf "
                    f"at t={t:.6g} s"
                )
        # measured point and Jacobian in one pass; the tracking error at t_k in plain floats
        yd_prev = state.y
        if fast:
            if planar:
                x, jac = kin.position_and_jacobian(q)
                ep, eo = c_measure(ctx, cstate, yd_prev, x, None, 2)
            else:
                xq, jac = tick_state(q)
                if tip_weights:  # R is read before any measurement callback moves the data
                    rot = kin.tip_rotation()
                ep, eo = c_measure(ctx, cstate, yd_prev, xq, meas_buf, c_mode, k)
                x = meas_rows[k]
        elif joint_mode:
            if start_offset is None:
                start_offset = float(np.max(np.abs(yd_prev - q)))
            x = q
            el = (yd_prev - q).tolist()
        elif planar:
            p, jac = kin.position_and_jacobian(q)
            x = p
            el = (yd_prev - p).tolist()
        else:
            xl, jac = tip_state(q)
            if tip_weights:  # R is read after the runner step (and any measurement callback)
                rot = kin.tip_rotation()
            if pose_mode:
                x = np.array(xl)
                cx, cy, cz, *cq = yd_prev.tolist()
                ex, ey, ez = quat_log_of_product(cq, xl[3:])
                el = [cx - xl[0], cy - xl[1], cz - xl[2], ex, ey, ez]
            else:
                x = np.array(xl[:3])
                el = [c - p for c, p in zip(yd_prev.tolist(), xl, strict=False)]
        if fast:
            pass
        elif pose_mode:
            dx, dy, dz, ex, ey, ez = el
            ep = math.sqrt(dx * dx + dy * dy + dz * dz)
            eo = math.sqrt(ex * ex + ey * ey + ez * ez)
        else:
            ep = math.sqrt(sum([v * v for v in el]))
            eo = 0.0
        log_t.append(t)
        log_cmd.append(yd_prev)
        log_meas.append(x)
        log_q.append(q)
        log_phase.append(state.phase)
        log_ep.append(ep)
        log_eo.append(eo)
        if stopped or k >= ticks:
            break
        # the DMP tick, fed with the part of the tracking error a following robot does not
        # explain: the band feedback_tolerance + (feedback_lag / dt) |x_k - x_k-1| (the
        # robot's own motion over the lag, two ticks of it by default; zero for a robot that
        # stands still) is taken off the error, position and rotation apart
        feed = False
        if feedback:
            xl = x.tolist()
            band_p = band_o = fb_tol
            if prev is not None:
                if pose_mode:
                    dx, dy, dz = xl[0] - prev[0], xl[1] - prev[1], xl[2] - prev[2]
                    band_p += lag_ticks * math.sqrt(dx * dx + dy * dy + dz * dz)
                    if eo > fb_tol:
                        rx, ry, rz = quat_log_of_product(xl[3:], prev[3:])
                        band_o += lag_ticks * math.sqrt(rx * rx + ry * ry + rz * rz)
                else:
                    band_p += lag_ticks * math.sqrt(
                        sum([(a - b) * (a - b) for a, b in zip(xl, prev, strict=True)])
                    )
            prev = xl
            if ep > band_p or eo > band_o:
                feed = True
                # no band (feedback_lag=0, a robot standing still): the measurement itself
                no_band = band_p == 0.0 and band_o == 0.0
                fed = x if no_band else _beyond_band(yd_prev, x, ep, eo, band_p, band_o, pose_mode)
                n_fed += 1
        if measurements is not None:
            extra = measurements(robot)
            if type(extra) is not dict and not isinstance(extra, Mapping):
                raise InvalidInputError(
                    f"measurements(robot) must return a dict of keyword arguments of "
                    f"run.step, got {type(extra).__name__} at t={t:.6g} s"
                )
            new = step(dt, y=fed, **extra) if feed else step(dt, **extra)
        else:
            new = step(dt, y=fed) if feed else step(dt)
        if joint_mode:
            # the same limits as the IK: positions clipped into [lower, upper], then the step
            # from the measured joints (and the DMP's velocity) scaled to the speed limits,
            # keeping its direction: a runner starting away from the robot is approached at
            # the joint speed limits, never jumped to (phase stopping makes the DMP wait)
            q_ref = np.minimum(np.maximum(new.y, lo), hi)
            qd = new.yd
            log_clamped.append(bool((q_ref != new.y).any()))
            step_q = q_ref - q
            ratio = max(float(np.max(np.abs(step_q) * ivl_dt)), float(np.max(np.abs(qd) * ivl)))
            if ratio > 1.0:
                q_ref = q + step_q / ratio
                qd = step_q / (ratio * dt)
                log_scaled.append(True)
            else:
                log_scaled.append(False)
            log_damped.append(False)
        elif fast:
            # xdot_r = (xdot_d(t_k) + xdot_d(t_k+1)) / 2 + K_p e, the WDLS solve and the limits
            f = c_tick(
                ctx, cstate, q, jac, state.yd, new.yd, kp, dt, rot, ik.posture, qd_buf, qr_buf, k
            )
            qd = qd_rows[k]
            q_ref = qr_rows[k]
            if f < 0:  # an input the kernel does not read: velocity() converts it or says why
                o = ik._o + 41
                el = ik._sv[o : o + ik.m].tolist()
                xdot_r = [
                    0.5 * (a + b) + kp * c
                    for a, b, c in zip(state.yd.tolist(), new.yd.tolist(), el, strict=True)
                ]
                qd[:] = velocity(q, xdot_r, jac, dt=dt, rotation=rot)
                q_ref[:] = ik.q_next
                f = ik._flags
            ik._flags = f
            ik.q_next = q_ref
            log_flags.append(f)
        else:
            # xdot_r = (xdot_d(t_k) + xdot_d(t_k+1)) / 2 + K_p e, as floats (the IK takes them)
            xdot_r = [
                0.5 * (a + b) + kp * c
                for a, b, c in zip(state.yd.tolist(), new.yd.tolist(), el, strict=True)
            ]
            qd = velocity(q, xdot_r, jac, dt=dt, rotation=rot)
            q_ref = ik.q_next
            log_scaled.append(ik.scale < 1.0)
            log_clamped.append(ik.clamped)
            log_damped.append(ik.damping_used > 0.0)
        if not fast:
            log_qd.append(qd)
        robot.command(q_ref, qd, dt)
        state = new
        t = (k + 1) * dt
        k += 1
        if callback is not None and callback(t, state, robot):
            stopped, reason = True, "callback"
        elif end_time is None and t >= duration and runner.done:  # done needs t >= duration
            stopped, reason = True, "done"
    rows = len(log_t)
    if fast:
        qd_log = qd_rows[:rows].copy()  # arrays of their own (not views of the bytearrays)
        if planar:
            measured = np.array(log_meas)
        else:  # log_meas holds the rows of meas_rows
            measured = meas_rows[:rows].copy()
        fl = np.array(log_flags + [0], dtype=np.int64)
        scaled, clamped, damped = (fl & 1) != 0, (fl & 2) != 0, (fl & 4) != 0
    else:
        log_qd.append(zeros_n)
        qd_log = np.array(log_qd)
        measured = np.array(log_meas)
        scaled, clamped, damped = (
            np.array([*flags, False], dtype=bool) for flags in (log_scaled, log_clamped, log_damped)
        )
    final_err = log_ep[-1]
    goal = getattr(runner, "goal", None)  # also off the goal? (phase stopping waits for the arm)
    if goal is not None:
        goal = np.asarray(goal, dtype=float).ravel()
        k = min(goal.size, 3) if not joint_mode else goal.size
        final_err = max(final_err, float(np.linalg.norm(measured[-1][:k] - goal[:k])))
    return ExecutionLog(
        t=np.array(log_t),
        commanded=np.array(log_cmd),
        measured=measured,
        joints=np.array(log_q),
        joint_velocities=qd_log,
        phase=np.array(log_phase),
        position_error=np.array(log_ep),
        orientation_error=np.array(log_eo),
        velocity_scaled=scaled,
        limit_clamped=clamped,
        damped=damped,
        mode=mode,
        done=bool(runner.done),
        reached=final_err <= positive(tolerance, "tolerance"),
        info={
            "dt": dt,
            "gain": kp,
            "feedback": feedback,
            "feedback_tolerance": fb_tol,
            "feedback_lag": lag,
            "stopped": reason,
            "fed_ticks": n_fed,
            "start_offset": start_offset,
        },
    )

"""Robot scenes: seed 001's experiments and seed 002's drawing demo, run and measured.

Every scene learns its DMPs from a demonstration made in code, runs them closed loop on a
robot and returns a :class:`SceneResult` (figures of merit, the files written, the log):

* :func:`trajectory_scene` -- seed 001's end-effector trajectories on the simulated Panda:
  ``"parabola"`` (inverse parabola), ``"step"`` (a step-like rise), ``"square"`` (a square
  wave), learned by a position DMP and executed with the orientation held; tracking error.
* :func:`reach_scene` -- a Pose DMP reach generalized to new goal poses (final errors).
* :func:`pick_and_place_scene` -- two DMPs in sequence (approach-grasp, lift-carry-place)
  that grasp a cube with the Panda's gripper and put it at a new place.
* :func:`tray_scene` -- the same two DMPs put cubes from random spots into a tray.
* :func:`obstacle_scene` -- a sphere on the demonstrated path, avoided through the scene's
  obstacle couplings (clearance).
* :func:`held_scene` -- the arm held still by a constraint for a while (phase stopping).
* :func:`force_scene` -- pressing on the table: the force coupling yields.
* :func:`wholebody_scene` -- seed 001's whole-body inverse parabola beyond the arm's reach.
* :func:`drawing_scene` -- seed 002: a 2-D DMP from a drawn curve played on a 2-link arm.

``SCENES`` maps the names used by ``dmpkit sim`` to these functions; :func:`demo_scene` writes
the robot picture and animation of ``dmpkit demo``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import couplings as cp
from ..dmp import DMP
from ..errors import InvalidInputError
from ..spaces import Pose, quat_conjugate, quat_exp, quat_log, quat_multiply
from ..trajectory import Trajectory

__all__ = [
    "SceneResult",
    "SCENES",
    "trajectory_scene",
    "reach_scene",
    "pick_and_place_scene",
    "tray_scene",
    "obstacle_scene",
    "held_scene",
    "force_scene",
    "wholebody_scene",
    "drawing_scene",
    "demo_scene",
    "DOWN",
]

#: the hand pointing straight down (gripper closing along the world y axis), (w, x, y, z)
DOWN = np.array([0.0, 1.0, 0.0, 0.0])
#: control period of the scenes: 120 Hz, two physics steps (240 Hz) per tick
CONTROL_DT = 1.0 / 120.0


@dataclass
class SceneResult:
    """What a scene measured.

    Attributes
    ----------
    name : str
    metrics : dict
        Figures of merit (errors in metres and degrees, counts, seconds), documented by
        each scene.
    files : list of Path
        Pictures and animations written.
    logs : list of dict
        Per-run arrays (``t``, ``commanded``, ``measured``, ``phase``, ...).
    """

    name: str
    metrics: dict = field(default_factory=dict)
    files: list = field(default_factory=list)
    logs: list = field(default_factory=list)
    details: list = field(default_factory=list)

    def summary(self) -> str:
        """One line per metric."""
        lines = [f"{self.name}:"]
        for k, v in self.metrics.items():
            if isinstance(v, float):
                lines.append(f"  {k}: {v:.4g}")
            elif isinstance(v, list):
                lines.append(f"  {k}: [{', '.join(f'{x:.3g}' for x in v)}]")
            else:
                lines.append(f"  {k}: {v}")
        return "\n".join(lines)


# -- helpers -------------------------------------------------------------------------------
def _smoothstep(s):
    """Minimum-jerk profile ``10 s^3 - 15 s^4 + 6 s^5`` on [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def _yaw_down(yaw: float) -> np.ndarray:
    """The down-pointing hand turned by ``yaw`` about the world z axis."""
    return quat_multiply(quat_exp(np.array([0.0, 0.0, float(yaw)])), DOWN)


def _angle(q_a, q_b) -> float:
    """Rotation angle between two unit quaternions (rad)."""
    return float(np.linalg.norm(quat_log(quat_multiply(q_a, quat_conjugate(q_b)))))


def _pose_error(target, current) -> np.ndarray:
    """``[p* - p, log(q* q^-1)]`` (6,): the world-frame twist that moves ``current`` to
    ``target`` in unit time."""
    dq = quat_multiply(target[3:], quat_conjugate(current[3:]))
    return np.concatenate([target[:3] - current[:3], quat_log(dq)])


def _world(output_dir=None, **kwargs):
    from .sim import PybulletArm, Simulation

    sim = Simulation(**kwargs)
    arm = PybulletArm(sim)
    sim.wait(0.1)
    return sim, arm


class Oriented:
    """A position DMP's runner with the hand held at a fixed orientation, as a Pose runner.

    :func:`dmpkit.robot.execute.execute` drives a Euclidean runner with the orientation free
    (position rows of the IK only); a pick and place needs the hand to stay turned to the
    cube. This wrapper presents ``y = (position, quaternion)``, ``yd = (velocity, 0)`` so the
    loop runs the full pose task, and hands the measured position (and any other
    measurement, e.g. ``force=``) to the wrapped runner, whose couplings and phase stopping
    act as usual.
    """

    space = Pose()

    def __init__(self, runner, orientation):
        self.runner = runner
        self.orientation = np.asarray(orientation, dtype=float)
        self._zero = np.zeros(3)

    @property
    def duration(self) -> float:
        return self.runner.duration

    @property
    def done(self) -> bool:
        return self.runner.done

    @property
    def goal(self) -> np.ndarray:
        return np.concatenate([self.runner.goal, self.orientation])

    @property
    def couplings(self):
        return self.runner.couplings

    @couplings.setter
    def couplings(self, value):
        self.runner.couplings = value

    def _wrap(self, s):
        from ..runner import State

        z = self._zero
        return State(
            s.t,
            s.phase,
            np.concatenate([s.y, self.orientation]),
            np.concatenate([s.yd, z]),
            np.concatenate([s.ydd, z]),
        )

    @property
    def state(self):
        return self._wrap(self.runner.state)

    def step(self, dt, y=None, **measurements):
        meas = None if y is None else np.asarray(y)[:3]
        return self._wrap(self.runner.step(dt, y=meas, **measurements))


def _run(
    arm,
    runner,
    end_time,
    *,
    feedback=True,
    force=False,
    callback=None,
    tolerance=(1e-3, 0.25 * math.pi / 180),
    dt=None,
    feedback_tolerance=0.0,
):
    """:func:`~dmpkit.robot.execute.execute` on the simulated arm every ``CONTROL_DT``.

    With ``force`` the wrist force goes into ``log.wrench``, and to the runner as ``force=``
    when one of its couplings reads it (a runner refuses a measurement nothing reads).
    ``end_time=None`` runs until the movement has settled: past the runner's duration, the
    commanded pose within ``tolerance`` (m, rad) of the goal and the measured one within it
    of the commanded one (at most six durations and 2 s: phase stopping may slow it).
    """
    from ..couplings import measurements_read
    from .execute import execute

    forces = []
    reads = measurements_read(getattr(runner, "couplings", ()))
    passed = reads is None or "force" in reads

    def measure(robot):
        f = robot.wrench()[:3]
        forces.append(f)
        return {"force": f} if passed else {}

    stop = callback
    if end_time is None:
        goal = np.asarray(runner.goal, dtype=float)
        kin = arm.kinematics
        tol_p, tol_r = tolerance

        def stop(t, state, robot):
            if callback is not None and callback(t, state, robot):
                return True
            if t < runner.duration or np.linalg.norm(state.y[:3] - goal[:3]) > tol_p:
                return False
            x = kin.forward(robot.joint_positions())
            if np.linalg.norm(x[:3] - state.y[:3]) > tol_p:
                return False
            return len(goal) < 7 or (
                _angle(state.y[3:], goal[3:]) <= tol_r and _angle(x[3:], state.y[3:]) <= tol_r
            )

    from .ik import WDLS

    # a null-space pull towards the Panda's ready posture keeps the elbow from drifting over
    # long sequences (it does not touch the tip's motion)
    ik = WDLS(
        arm.kinematics, task="pose" if len(runner.state.y) == 7 else "position", posture_gain=1.0
    )
    log = execute(
        runner,
        arm,
        ik,
        CONTROL_DT if dt is None else dt,
        end_time=end_time,
        max_time=None if end_time is not None else 6.0 * runner.duration + 2.0,
        feedback=feedback,
        feedback_tolerance=feedback_tolerance,
        measurements=measure if force else None,
        callback=stop,
    )
    log.wrench = np.array(forces) if force else None
    return log


def _line(start, goal, duration, n=200):
    """A minimum-jerk straight-line Pose demonstration (slerp for the orientation)."""
    t = np.linspace(0.0, duration, n)
    s = _smoothstep(t / duration)
    p = start[:3] + s[:, None] * (goal[:3] - start[:3])
    rot = quat_log(quat_multiply(goal[3:], quat_conjugate(start[3:])))
    q = quat_multiply(quat_exp(s[:, None] * rot), start[3:])
    return Trajectory(t, np.hstack([p, q]))


def _move_to(arm, pose, duration, *, settle: float = 0.3, feedback_tolerance: float = 0.0):
    """Set-up move of the hand to ``pose``: a straight-line Pose DMP, executed until the hand
    is there (within 1 mm and 0.25 degrees), then ``settle`` s of the motors holding."""
    start = _measured(arm)
    dmp = DMP(n_basis=10, space=Pose()).fit(_line(start, np.asarray(pose, float), duration))
    log = _run(arm, dmp.runner(), None, feedback_tolerance=feedback_tolerance)
    if settle > 0:
        arm.sim.wait(settle)
    return log


def _measured(arm) -> np.ndarray:
    return arm.kinematics.forward(arm.joint_positions())


def _write(result: SceneResult, sim, frames, output_dir, gif: bool, fps: float = 12.0):
    """PNG of the last frame (and a GIF of all) into ``output_dir``."""
    if output_dir is None:
        return
    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    png = out / f"robot_{result.name}.png"
    sim.save_png(png, frames[-1] if frames else None)
    result.files.append(png)
    if gif and frames:
        result.files.append(sim.save_gif(out / f"robot_{result.name}.gif", frames, fps=fps))


# -- seed 001: trajectories learned and executed -------------------------------------------
def demo_path(kind: str, n: int = 600, duration: float = 4.0):
    """A demonstration of seed 001's end-effector trajectories in front of the Panda.

    ``"parabola"``: an inverse parabola, ``z = z0 + h (1 - u^2)``, ``u`` from -1 to 1 along
    a line on the table; ``"step"``: a smooth step up halfway along; ``"square"``: a square
    wave, two periods (low at both ends), edges smoothed over about 10 % of a period. The path starts and ends at rest
    (minimum-jerk timing). Returns a 3-D :class:`~dmpkit.trajectory.Trajectory`.
    """
    t = np.linspace(0.0, duration, n)
    s = _smoothstep(t / duration)  # progress along the path, at rest at both ends
    start, end = np.array([0.45, -0.25, 0.12]), np.array([0.55, 0.25, 0.12])
    p = start + s[:, None] * (end - start)
    if kind == "parabola":
        u = 2.0 * s - 1.0
        p[:, 2] += 0.18 * (1.0 - u**2)
    elif kind == "step":
        p[:, 2] += 0.12 * 0.5 * (1.0 + np.tanh((s - 0.5) / 0.04))
    elif kind == "square":
        edge = 0.025  # edges smoothed over about 10 % of a period
        high = sum(
            sign * 0.5 * (1.0 + np.tanh((s - c) / edge))
            for sign, c in ((1, 0.125), (-1, 0.375), (1, 0.625), (-1, 0.875))
        )  # two periods, low at both ends
        p[:, 2] += 0.08 * high
    else:
        raise InvalidInputError(f"kind must be 'parabola', 'step' or 'square', got {kind!r}")
    return Trajectory(t, p)


def trajectory_scene(kind: str = "parabola", output_dir=None, gif: bool = False, n_basis=None):
    """Learn one of seed 001's trajectories and execute it on the simulated Panda.

    The Panda first moves to the demonstration's start (a short reach), then the position
    DMP (``n_basis`` Gaussians: 30, the step 50, the square wave 80) runs with the hand
    pointing down.

    Metrics: ``fit_error_m`` (DMP rollout vs demonstration, max), ``tracking_max_m`` and
    ``tracking_rms_m`` (measured tip vs commanded DMP position), ``path_error_m`` (measured
    tip vs demonstration at the same time, max), ``final_error_m``.
    """
    demo = demo_path(kind)
    nb = n_basis or {"parabola": 30, "step": 50, "square": 80}[kind]
    dmp = DMP(n_basis=nb).fit(demo)
    fit_err = float(np.max(np.linalg.norm(dmp.rollout(t=demo.t).y - demo.y, axis=1)))
    sim, arm = _world()
    try:
        _move_to(arm, np.concatenate([demo.start, DOWN]), 1.5)
        if output_dir is not None:
            for p in demo.y[::12]:  # the demonstration, as dots
                sim.add_marker(p, 0.008, (0.95, 0.55, 0.1, 1.0), shape="sphere")
            sim.camera.update(target=(0.45, 0.0, 0.2), distance=1.3, yaw=70.0, pitch=-20.0)
            sim.start_recording(fps=10)
        # open loop (seed 001 played the DMP as a reference trajectory): the tracking error is
        # the robot's, not hidden by phase stopping
        log = _run(arm, Oriented(dmp.runner(), DOWN), demo.duration + 0.5, feedback=False)
        frames = sim.stop_recording()
        meas, cmd = log.measured[:, :3], log.commanded[:, :3]
        err = np.linalg.norm(meas - cmd, axis=1)
        ref = np.array([np.interp(log.t, demo.t, demo.y[:, d]) for d in range(3)]).T
        result = SceneResult(
            kind,
            {
                "n_basis": nb,
                "fit_error_m": fit_err,
                "tracking_max_m": float(err.max()),
                "tracking_rms_m": float(np.sqrt(np.mean(err**2))),
                "path_error_m": float(np.max(np.linalg.norm(meas - ref, axis=1))),
                "orientation_error_max_deg": float(np.degrees(log.orientation_error.max())),
                "final_error_m": float(np.linalg.norm(meas[-1] - demo.goal)),
            },
            logs=[log],
        )
        if output_dir is not None:
            result.files.append(_path_figure(kind, demo, log, output_dir))
        _write(result, sim, frames, output_dir, gif, fps=10)
        return result
    finally:
        sim.close()


def _path_figure(name, demo, log, output_dir) -> Path:
    """Side view (x-z and y-z) of demonstration, command and measured tip."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    for a, (i, lab) in zip(ax, ((1, "y (m)"), (0, "t (s)")), strict=True):
        if i == 1:
            a.plot(demo.y[:, 1], demo.y[:, 2], color="0.6", lw=4, label="demonstration")
            a.plot(log.commanded[:, 1], log.commanded[:, 2], "C0", lw=1.5, label="DMP")
            a.plot(log.measured[:, 1], log.measured[:, 2], "C3--", lw=1, label="Panda tip")
            a.set_xlabel(lab)
            a.set_aspect("equal", adjustable="datalim")
        else:
            err = np.linalg.norm(log.measured[:, :3] - log.commanded[:, :3], axis=1)
            a.plot(log.t, 1e3 * err, "C3")
            a.set_xlabel(lab)
            a.set_ylabel("tracking error (mm)")
        a.grid(alpha=0.3)
    ax[0].set_ylabel("z (m)")
    ax[0].legend(fontsize=8)
    fig.suptitle(f"{name}: learned and executed on the simulated Panda")
    fig.tight_layout()
    path = out / f"robot_{name}_path.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# -- reaches to new goal poses ------------------------------------------------------------
def _reach_demo(start, goal, duration=2.0, n=400, lift=0.08):
    """A Pose demonstration: minimum-jerk position with a lift, slerp orientation."""
    t = np.linspace(0.0, duration, n)
    s = _smoothstep(t / duration)
    p = start[:3] + s[:, None] * (goal[:3] - start[:3])
    p[:, 2] += lift * np.sin(np.pi * s)
    rot = quat_log(quat_multiply(goal[3:], quat_conjugate(start[3:])))
    q = quat_multiply(quat_exp(s[:, None] * rot), start[3:])
    return Trajectory(t, np.hstack([p, q]))


def random_goal_poses(n: int, rng=None) -> np.ndarray:
    """``n`` goal poses over the table: positions in a box in front of the Panda, the hand
    pointing down within 25 degrees, turned by up to 60 degrees about z."""
    rng = np.random.default_rng(rng)
    out = []
    for _ in range(n):
        pos = rng.uniform([0.35, -0.3, 0.08], [0.65, 0.3, 0.35])
        tilt = rng.normal(size=2)
        tilt *= rng.uniform(0.0, math.radians(25)) / np.linalg.norm(tilt)
        q = quat_multiply(
            quat_exp(np.array([tilt[0], tilt[1], 0.0])), _yaw_down(rng.uniform(-1, 1))
        )
        out.append(np.concatenate([pos, q]))
    return np.array(out)


def reach_scene(n_goals: int = 10, rng=0, output_dir=None, gif: bool = False, settle=0.2):
    """A Pose DMP reach learned once and run to ``n_goals`` new goal poses in physics.

    Each run starts where the last one ended and lasts until the runner is done (it has
    converged to its goal, measured pose fed back); the motors then hold for ``settle`` s.
    Metrics: ``position_errors_m`` and ``angle_errors_deg`` (measured tip vs goal pose),
    their maxima, ``within_5mm_2deg`` (count), ``run_times_s`` (simulated time of each run).
    """
    goals = random_goal_poses(n_goals, rng)
    sim, arm = _world()
    try:
        start = _measured(arm)
        demo = _reach_demo(start, np.concatenate([[0.55, 0.15, 0.15], _yaw_down(0.5)]))
        dmp = DMP(n_basis=30, space=Pose()).fit(demo)
        pos_err, ang_err, logs = [], [], []
        if output_dir is not None:
            sim.start_recording(fps=8)
        for g in goals:
            log = _run(arm, dmp.runner(start=_measured(arm), goal=g), None)
            sim.wait(settle)  # the motors hold the last command
            final = _measured(arm)
            pos_err.append(float(np.linalg.norm(final[:3] - g[:3])))
            ang_err.append(math.degrees(_angle(final[3:], g[3:])))
            logs.append(log)
        frames = sim.stop_recording()
        pos_err, ang_err = np.array(pos_err), np.array(ang_err)
        result = SceneResult(
            "reach",
            {
                "n_goals": n_goals,
                "max_position_error_m": float(pos_err.max()),
                "max_angle_error_deg": float(ang_err.max()),
                "within_5mm_2deg": int(np.sum((pos_err <= 5e-3) & (ang_err <= 2.0))),
                "position_errors_m": pos_err.tolist(),
                "angle_errors_deg": ang_err.tolist(),
                "run_times_s": [float(lg.t[-1]) for lg in logs],
            },
            logs=logs,
        )
        _write(result, sim, frames, output_dir, gif, fps=8)
        return result
    finally:
        sim.close()


# -- pick and place -------------------------------------------------------------------------
HOVER = 0.12  # approach from this height above the grasp


def _approach_demo(duration=1.5, n=300):
    """Approach-grasp demonstration: from a hover pose down onto the object, the last part
    vertical (relative to the object: starts at (-0.15, 0.1, 0.2), ends at 0)."""
    t = np.linspace(0.0, duration, n)
    s = _smoothstep(t / duration)
    start = np.array([-0.15, 0.1, 0.25])
    p = (1.0 - s)[:, None] * start  # towards the origin (the grasp point)
    p[:, :2] *= (1.0 - s)[:, None] ** 2  # horizontal part done first: a vertical descent
    return Trajectory(t, p)


def _carry_demo(duration=2.0, n=400, height=0.15):
    """Lift-carry-place demonstration: up, across, down (from 0 to (0.3, -0.2, 0))."""
    t = np.linspace(0.0, duration, n)
    s = _smoothstep(t / duration)
    goal = np.array([0.3, -0.2, 0.0])
    # horizontal motion delayed until lifted, vertical bump
    h = _smoothstep((s - 0.2) / 0.6)
    p = h[:, None] * goal
    p[:, 2] = height * np.sin(np.pi * s) ** 0.7
    return Trajectory(t, p)


def random_pick_place(n: int, rng=None):
    """``n`` (cube xy, cube yaw, target xy, target yaw) on the table, 0.15 m or more apart."""
    rng = np.random.default_rng(rng)
    out = []
    while len(out) < n:
        a = rng.uniform([0.35, -0.3], [0.65, 0.3])
        b = rng.uniform([0.35, -0.3], [0.65, 0.3])
        if np.linalg.norm(a - b) < 0.15:
            continue
        out.append((a, rng.uniform(-0.7, 0.7), b, rng.uniform(-0.7, 0.7)))
    return out


def _pick_place_once(
    sim,
    arm,
    approach,
    carry,
    cube_xy,
    cube_yaw,
    target_xy,
    record=False,
    surface=None,
    feedback_tolerance=0.0,
):
    """One pick and place; returns (position error, tilt (deg), height above the surface,
    logs, details). ``surface``: height the cube is put down on (default the table's top; the
    tray's floor for :func:`tray_scene`). ``feedback_tolerance``: the dead band of
    :func:`~dmpkit.robot.execute.execute` (0: the measured pose every tick)."""
    fb = feedback_tolerance
    from .sim import TABLE_TOP

    z_c = TABLE_TOP + 0.025
    z_place = (TABLE_TOP if surface is None else float(surface)) + 0.025
    info = {}
    cube = sim.add_cube([cube_xy[0], cube_xy[1], z_c], cube_yaw)
    marker = None
    if surface is None:
        marker = sim.add_marker([target_xy[0], target_xy[1], TABLE_TOP + 0.0005], 0.03)
    sim.wait(0.1)
    if record:
        sim.start_recording(fps=10)
    arm.open_gripper()
    grasp = np.array([cube_xy[0], cube_xy[1], z_c + 0.005])
    # a cube looks the same every 90 degrees: grasp at the turn nearest the hand's
    yaw = (cube_yaw + math.pi / 4) % (math.pi / 2) - math.pi / 4
    hand = _yaw_down(yaw)
    start = _measured(arm)
    log1 = _run(
        arm,
        Oriented(approach.runner(start=start[:3], goal=grasp), hand),
        None,
        feedback_tolerance=fb,
    )
    info["approach_error_m"] = float(np.linalg.norm(_measured(arm)[:3] - grasp))
    info["cube_pushed_m"] = float(np.linalg.norm(sim.body_pose(cube)[:2] - grasp[:2]))
    arm.close_gripper()
    sim.wait(0.3)
    held = sim.body_pose(cube)[:3] - _measured(arm)[:3]  # where the cube sits in the hand
    # carry with the hand turned as it grasped (a cube looks the same every 90 degrees);
    # the cube's centre goes to the target, 4 mm above where it rests: correct for where it
    # sits in the hand (the grasp point is 5 mm above its centre; without that height the
    # cube was pressed 1 mm into the surface at the nominal speed of the carry)
    place = np.array([target_xy[0], target_xy[1], z_place + 0.004]) - held
    run = Oriented(carry.runner(start=_measured(arm)[:3], goal=place), hand)
    log2 = _run(arm, run, None, feedback_tolerance=fb)
    info["held_offset_m"] = float(np.linalg.norm(held[:2]))
    info["carry_error_m"] = float(np.linalg.norm(_measured(arm)[:3] - place))
    info["slip_m"] = float(np.linalg.norm(sim.body_pose(cube)[:3] - _measured(arm)[:3] - held))
    info["time_s"] = float(log1.t[-1] + log2.t[-1])
    info["before_release_m"] = float(np.linalg.norm(sim.body_pose(cube)[:2] - target_xy))
    arm.open_gripper()
    sim.wait(0.25)
    up = _measured(arm)
    up[2] += 0.1
    _move_to(arm, up, 0.5, settle=0.0, feedback_tolerance=fb)
    sim.wait(0.1)
    info["frames"] = sim.stop_recording() if record else []
    pose = sim.body_pose(cube)
    err = float(np.linalg.norm(pose[:2] - target_xy))
    # upright: one of its faces points up (a cube looks the same on each face), i.e. the
    # largest |z component| of its axes is cos(tilt)
    tilt = math.degrees(math.acos(min(1.0, float(np.max(np.abs(_rot_of(pose[3:])[2]))))))
    height = float(pose[2] - z_place)
    info["cube_pose"] = pose
    sim.remove(cube)
    if marker is not None:
        sim.remove(marker)
    return err, tilt, height, (log1, log2), info


def _rot_of(q):
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def pick_and_place_scene(
    n_trials: int = 10, rng=0, output_dir=None, gif: bool = False, tolerance: float = 0.01
):
    """Pick and place by sequencing two DMPs, for ``n_trials`` random cube and target spots.

    DMP 1 (approach-grasp) is learned from a descent onto an object, DMP 2 (lift-carry-place)
    from a lift, carry and lowering; both are position DMPs whose start and goal are set
    from the cube and the target. The hand points down, turned to the cube's faces; the
    gripper closes between the two (friction holds the cube) and opens at the end.

    Metrics: ``successes`` (cube within ``tolerance`` of its target in the plane, upright
    within 10 degrees, resting on the table), ``position_errors_m``, ``tilts_deg``,
    ``max_slip_m`` (how far the cube moved in the hand while carried), ``max_cube_pushed_m``
    (how far the approach pushed it before the grasp), ``mean_task_time_s`` (simulated time
    of the two DMPs).
    """
    # approach: each axis's profile scales with its own distance (Ijspeert), so the horizontal
    # motion ends before the vertical descent from any start; carry: the lift is an absolute
    # bump (Pastor), there to be the same for every carry
    approach = DMP(n_basis=30, formulation="ijspeert").fit(_approach_demo())
    carry = DMP(n_basis=30).fit(_carry_demo())
    trials = random_pick_place(n_trials, rng)
    sim, arm = _world()
    try:
        errs, tilts, heights, logs, infos = [], [], [], [], []
        record = output_dir is not None
        frames = []
        for k, (a, ya, b, _) in enumerate(trials):
            e, tilt, h, lg, info = _pick_place_once(
                sim, arm, approach, carry, a, ya, b, record=record and k == 0
            )
            frames = frames or info.pop("frames")
            infos.append(info)
            errs.append(e)
            tilts.append(tilt)
            heights.append(h)
            logs.extend(lg)
        errs, tilts, heights = np.array(errs), np.array(tilts), np.array(heights)
        ok = (errs <= tolerance) & (tilts <= 10.0) & (np.abs(heights) < 5e-3)
        result = SceneResult(
            "pick_place",
            {
                "n_trials": n_trials,
                "successes": int(ok.sum()),
                "max_position_error_m": float(errs.max()),
                "max_tilt_deg": float(tilts.max()),
                "position_errors_m": errs.tolist(),
                "tilts_deg": tilts.tolist(),
                "max_slip_m": max(i["slip_m"] for i in infos),
                "max_cube_pushed_m": max(i["cube_pushed_m"] for i in infos),
                "mean_task_time_s": float(np.mean([i["time_s"] for i in infos])),
            },
            logs=logs,
        )
        result.details = infos  # per trial
        if record:
            _write(result, sim, frames, output_dir, gif, fps=10)
        return result
    finally:
        sim.close()


#: where :func:`tray_scene` puts the tray on the table (its centre), and its scale (0.24 m)
TRAY_XY = (0.5, -0.3)
TRAY_SCALE = 0.4


def tray_footprint(scale: float = TRAY_SCALE) -> tuple[float, float]:
    """``(half width of the tray's flat floor, height of the floor's top above the position
    given to Simulation.add_tray)`` in metres for ``tray/traybox.urdf`` at ``scale``.

    The URDF's floor is a 0.6 m square, 0.02 m thick, centred 0.005 m above its origin, with
    walls sloping outwards from ``+-0.25`` (tilted 0.575 rad, 0.15 m long, 0.02 m thick): the
    walls' inner faces meet the floor ``0.25 - 0.075 sin(0.575) - 0.01 cos(0.575)`` = 0.2 from
    the centre (at scale 1). ``add_tray`` lifts the origin by 0.0104 scale.
    """
    k = float(scale)
    half = (0.25 - 0.075 * math.sin(0.575469961) - 0.01 * math.cos(0.575469961)) * k
    return half, (0.0104 + 0.015) * k


def random_tray_picks(n: int, rng=None, tray_xy=TRAY_XY):
    """``n`` (cube xy, cube yaw) on the table, clear of the tray (at least 0.12 m from its
    rim) and within the Panda's comfortable reach."""
    rng = np.random.default_rng(rng)
    out = []
    while len(out) < n:
        a = rng.uniform([0.35, -0.3], [0.65, 0.3])
        if np.max(np.abs(a - tray_xy)) < 0.3 * TRAY_SCALE + 0.12:  # the rim at 0.3 scale
            continue
        out.append((a, rng.uniform(-0.7, 0.7)))
    return out


def tray_scene(
    n_trials: int = 10,
    rng=0,
    output_dir=None,
    gif: bool = False,
    tray_xy=TRAY_XY,
    feedback_tolerance: float = 0.0,
):
    """Pick and place into the tray (``tray/traybox.urdf``): each of ``n_trials`` cubes at a
    random spot on the table is grasped and put down in the tray beside it.

    The same two DMPs as :func:`pick_and_place_scene` (approach-grasp, lift-carry-place); the
    carry's goal is the tray's centre at the height of its floor, its lift (0.15 m) clears the
    tray's walls (about 0.05 m), and the cube is let go 4 mm above the floor.
    ``feedback_tolerance``: the dead band of :func:`~dmpkit.robot.execute.execute` (default 0:
    its default band, the arm's own motion over two ticks, lets each movement end at its
    nominal time; 2 mm, which this scene used before that band existed, gives the same
    results).

    Metrics: ``successes`` (the cube's centre inside the tray's flat floor by at least half a
    cube, upright within 10 degrees, resting on the floor within 5 mm), ``offsets_m`` (the
    cube's distance from the tray's centre in the plane), ``tilts_deg``, ``heights_m`` (above
    the floor), ``margin_m`` (the smallest distance kept from the floor's edge by a cube's
    side, over the successes), ``max_slip_m``.
    """
    from .sim import TABLE_TOP

    approach = DMP(n_basis=30, formulation="ijspeert").fit(_approach_demo())
    carry = DMP(n_basis=30).fit(_carry_demo())
    trials = random_tray_picks(n_trials, rng, np.asarray(tray_xy, dtype=float))
    half, floor = tray_footprint(TRAY_SCALE)
    target = np.asarray(tray_xy, dtype=float)
    sim, arm = _world()
    try:
        tray = sim.add_tray([target[0], target[1], TABLE_TOP], TRAY_SCALE)
        surface = TABLE_TOP + floor
        record = output_dir is not None
        frames, infos, offsets, tilts, heights, inner, logs = [], [], [], [], [], [], []
        for k, (a, ya) in enumerate(trials):
            e, tilt, h, lg, info = _pick_place_once(
                sim,
                arm,
                approach,
                carry,
                a,
                ya,
                target,
                record=record and k == 0,
                surface=surface,
                feedback_tolerance=feedback_tolerance,
            )
            frames = frames or info.pop("frames")
            infos.append(info)
            pose = info["cube_pose"]
            # the cube's farthest corner from the floor's edge, along the tray's (world) axes
            extent = 0.025 * np.abs(_rot_of(pose[3:])[:2]).sum(axis=1)
            inner.append(half - float(np.max(np.abs(pose[:2] - target) + extent)))
            offsets.append(e)
            tilts.append(tilt)
            heights.append(h)
            logs.extend(lg)
        offsets, tilts, heights, inner = map(np.array, (offsets, tilts, heights, inner))
        ok = (inner >= 0.0) & (tilts <= 10.0) & (np.abs(heights) < 5e-3)
        result = SceneResult(
            "tray",
            {
                "n_trials": n_trials,
                "successes": int(ok.sum()),
                "offsets_m": offsets.tolist(),
                "tilts_deg": tilts.tolist(),
                "heights_m": heights.tolist(),
                "margin_m": float(inner[ok].min()) if ok.any() else float("nan"),
                "floor_half_width_m": half,
                "max_slip_m": max(i["slip_m"] for i in infos),
                "mean_task_time_s": float(np.mean([i["time_s"] for i in infos])),
            },
            logs=logs,
        )
        result.details = infos
        result.tray = tray
        if record:
            _write(result, sim, frames, output_dir, gif, fps=10)
        return result
    finally:
        sim.close()


# -- obstacle ----------------------------------------------------------------------------------
def obstacle_scene(
    clearance: float = 0.03,
    output_dir=None,
    gif: bool = False,
    radius: float = 0.05,
    gamma: float = 3e4,
    distance_scale: float = 0.05,
    baseline: bool = True,
):
    """A reach whose demonstrated path runs through a sphere, avoided by the coupling the
    scene makes from its obstacles (:meth:`Simulation.obstacle_couplings`: steering angle
    with ``gamma`` and a ``distance_scale`` that keeps it local, the sphere grown by the
    ``clearance`` to keep).

    Metrics: ``clearance_m`` (smallest distance from the tip to the sphere's surface), the
    same without the coupling (``clearance_without_m``, negative: through it; NaN unless
    ``baseline``), ``final_error_m``.
    """
    start = np.array([0.4, -0.25, 0.2])
    goal = np.array([0.55, 0.25, 0.2])
    t = np.linspace(0.0, 2.5, 500)
    demo = Trajectory(t, start + _smoothstep(t / 2.5)[:, None] * (goal - start))
    dmp = DMP(n_basis=30).fit(demo)
    centre = 0.5 * (start + goal) + np.array([0.01, 0.0, 0.0])
    out = {False: (float("nan"), float("nan"))}
    for coupled in (False, True) if baseline else (True,):
        sim, arm = _world()
        try:
            sim.add_sphere(centre, radius, collide=False)
            _move_to(arm, np.concatenate([start, DOWN]), 1.2)
            couplings = (
                sim.obstacle_couplings(margin=clearance, gamma=gamma, distance_scale=distance_scale)
                if coupled
                else []
            )
            if coupled and output_dir is not None:
                sim.start_recording(fps=10)
            run = Oriented(dmp.runner(couplings=couplings), DOWN)
            log = _run(arm, run, None)  # until settled
            frames = sim.stop_recording()
            d = np.linalg.norm(log.measured[:, :3] - centre, axis=1) - radius
            out[coupled] = (float(d.min()), float(np.linalg.norm(log.measured[-1, :3] - goal)))
            if coupled:
                result = SceneResult(
                    "obstacle",
                    {
                        "clearance_m": out[True][0],
                        "clearance_without_m": out[False][0],
                        "required_clearance_m": clearance,
                        "final_error_m": out[True][1],
                    },
                    logs=[log],
                )
                _write(result, sim, frames, output_dir, gif, fps=10)
        finally:
            sim.close()
    return result


# -- held arm (phase stopping) ------------------------------------------------------------------
def held_scene(
    hold_at: float = 0.6,
    hold_for: float = 1.0,
    output_dir=None,
    gif: bool = False,
    baseline: bool = True,
):
    """The arm held still by a constraint while the DMP runs with the measured pose fed back.

    The same reach runs twice: free, and held (:meth:`PybulletArm.hold`) from ``hold_at`` for
    ``hold_for`` seconds. Metrics: ``phase_advance_while_held`` (fraction of the phase lost
    during the hold; ``nominal_phase_advance`` is what an unheld run loses in that time),
    ``gap_while_held`` (largest distance between commanded and measured tip during the
    hold, relative to the movement's extent), ``peak_speed_after_release`` and
    ``peak_speed_unheld`` (measured tip speed, m/s; NaN unless ``baseline``),
    ``peak_speed_nominal`` (the demonstration's), ``largest_command_step_m`` (largest change
    of the commanded position in one tick: the command's peak speed times the tick, compare
    ``peak_speed_nominal * CONTROL_DT``; the unheld run's as ``largest_command_step_unheld_m``),
    ``final_error_m`` (once settled), ``finish_time_s``. No position jump: the held run's
    largest step is at most the unheld run's (seen 2.4 mm at the moment of the hold, the
    command braking with the arm, against 3.4 mm at the nominal peak speed).
    """
    start = np.array([0.45, -0.2, 0.25])
    goal = np.array([0.55, 0.2, 0.12])
    t = np.linspace(0.0, 2.0, 400)
    demo = Trajectory(t, start + _smoothstep(t / 2.0)[:, None] * (goal - start))
    dmp = DMP(n_basis=30).fit(demo)
    logs = {}
    for held in (False, True) if baseline else (True,):
        sim, arm = _world()
        try:
            _move_to(arm, np.concatenate([start, DOWN]), 1.0)

            def hold(t, state, robot, held=held):
                if held and abs(t - hold_at) < CONTROL_DT / 2:
                    robot.hold()
                elif held and abs(t - hold_at - hold_for) < CONTROL_DT / 2:
                    robot.release()

            if held and output_dir is not None:
                sim.start_recording(fps=10)
            run = Oriented(dmp.runner(), DOWN)
            logs[held] = _run(arm, run, None, callback=hold)  # until it has settled
            frames = sim.stop_recording()
            if held:
                result = _held_metrics(logs, dmp, start, goal, hold_at, hold_for)
                _write(result, sim, frames, output_dir, gif, fps=10)
        finally:
            sim.close()
    return result


def _held_metrics(logs, dmp, start, goal, hold_at, hold_for) -> SceneResult:
    log = logs[True]
    tt = log.t
    during = (tt > hold_at + 0.05) & (tt <= hold_at + hold_for)
    after = (tt > hold_at + hold_for) & (tt <= hold_at + hold_for + 0.6)
    meas = log.measured[:, :3]
    dts = np.diff(tt)
    speed = np.linalg.norm(np.diff(meas, axis=0), axis=1) / dts
    unheld = logs.get(False)
    speed0 = (
        np.linalg.norm(np.diff(unheld.measured[:, :3], axis=0), axis=1) / np.diff(unheld.t)
        if unheld is not None
        else np.array([np.nan])
    )
    gap = np.linalg.norm(log.commanded[:, :3] - meas, axis=1)
    i0 = int(np.argmax(during))
    i1 = len(tt) - int(np.argmax(during[::-1])) - 1
    steps = np.linalg.norm(np.diff(log.commanded[:, :3], axis=0), axis=1)
    return SceneResult(
        "held",
        {
            "phase_advance_while_held": float(1 - log.phase[i1] / log.phase[i0]),
            "nominal_phase_advance": float(
                1 - math.exp(-dmp.alpha_phase * (tt[i1] - tt[i0]) / dmp.duration)
            ),
            "gap_while_held": float(gap[during].max() / np.linalg.norm(goal - start)),
            "peak_speed_after_release": float(speed[after[1:]].max()),
            "peak_speed_unheld": float(speed0.max()),
            # the demonstration's peak speed (minimum jerk: 1.875 extent / duration)
            "peak_speed_nominal": float(1.875 * np.linalg.norm(goal - start) / dmp.duration),
            "largest_command_step_m": float(steps.max()),
            "largest_command_step_unheld_m": float(
                np.linalg.norm(np.diff(unheld.commanded[:, :3], axis=0), axis=1).max()
                if unheld is not None
                else np.nan
            ),
            "final_error_m": float(np.linalg.norm(meas[-1] - goal)),
            "finish_time_s": float(tt[-1]),
        },
        logs=[lg for lg in (unheld, log) if lg is not None],
    )


# -- force coupling -----------------------------------------------------------------------------
def force_scene(
    k1: float = 0.3,
    output_dir=None,
    gif: bool = False,
    cases=("plain", "feedback", "slowdown"),
    pose_feedback: bool = False,
):
    """Pressing on the table: a DMP whose goal lies 3 cm inside the table top, run without a
    coupling, with :class:`~dmpkit.couplings.ForceFeedback` (``zeta = k1 F``, the measured
    wrist force) and with :class:`~dmpkit.couplings.ForceSlowdown` (phase slowed by the force).
    The measured pose is fed back only with ``pose_feedback`` (phase stopping and the
    runner's position pull would also limit the pressing); by default the coupling alone
    decides how hard the arm presses.

    Metrics: ``peak_force_<case>_N`` (largest vertical contact force at the wrist, the
    impact), ``final_force_<case>_N`` (mean over the last 0.25 s: what the arm keeps
    pressing with),
    ``lowest_command_<case>_m`` (how far down the command went; the table top is at 0 and the
    closed fingertips reach 5 mm below the tip frame), ``phase_end_<case>`` (phase at the
    end: the slowed one has further to go), for ``<case>`` = plain, feedback, slowdown.
    """
    start = np.array([0.5, 0.0, 0.15])
    goal = np.array([0.5, 0.0, -0.03])  # 3 cm into the table
    t = np.linspace(0.0, 2.0, 400)
    demo = Trajectory(t, start + _smoothstep(t / 2.0)[:, None] * (goal - start))
    dmp = DMP(n_basis=20).fit(demo)
    couplings_of = {
        "plain": [],
        "feedback": [cp.ForceFeedback(k1=k1)],
        # dead band above the inertial reading of the hand starting to move (about 5 N)
        "slowdown": [cp.ForceSlowdown(gain=0.5, max_force=8.0)],
    }
    metrics, logs = {}, []
    result = SceneResult("force", metrics, logs=logs)
    for name in cases:
        couplings = couplings_of[name]
        sim, arm = _world()
        try:
            arm.open_gripper(0.0)  # fingers together (position control: no squeeze)
            _move_to(arm, np.concatenate([start, DOWN]), 1.0)
            if name == "feedback" and output_dir is not None:
                sim.start_recording(fps=10)
            run = Oriented(dmp.runner(couplings=couplings), DOWN)
            log = _run(arm, run, dmp.duration + 0.5, force=True, feedback=pose_feedback)
            frames = sim.stop_recording()
            metrics[f"peak_force_{name}_N"] = float(log.wrench[:, 2].max())
            last = log.t[1:] > log.t[-1] - 0.25
            metrics[f"final_force_{name}_N"] = float(log.wrench[last, 2].mean())
            metrics[f"lowest_command_{name}_m"] = float(log.commanded[:, 2].min())
            metrics[f"phase_end_{name}"] = float(log.phase[-1])
            logs.append(log)
            if name == "feedback":
                _write(result, sim, frames, output_dir, gif, fps=10)
        finally:
            sim.close()
    return result


# -- whole body --------------------------------------------------------------------------------
def wholebody_scene(
    output_dir=None,
    gif: bool = False,
    length: float = 1.2,
    height: float = 0.25,
    direction: float = 0.0,
):
    """Seed 001's whole-body inverse parabola: an end-effector path ``length`` m long, far
    beyond the Panda's 0.85 m reach, executed by the arm on a mobile base.

    ``direction`` (rad) turns the path about the vertical from straight ahead (0): at
    ``pi/2`` it runs to the robot's left, and the base turns towards it (heading control of
    :class:`~dmpkit.robot.wholebody.WholeBody`) while it drives.

    The Panda stands on a :class:`~dmpkit.robot.wholebody.MobileBase` (0.3 m above the floor).
    Every control tick the reference velocity of the DMP is split between arm and base by
    :class:`~dmpkit.robot.wholebody.WholeBody` (equations 9-12: manipulability and obstacle
    caps); the arm's share goes to the joint motors (physics), the base's moves the arm's
    base in the simulator: a *kinematic* base, placed with ``resetBasePositionAndOrientation``
    each tick (no wheels), carrying the arm with its joint state.

    Metrics: ``final_error_m`` (measured tip vs goal), ``tracking_max_m`` (measured vs
    commanded tip), ``path_length_m``, ``base_travel_m``, ``goal_from_start_base_m`` (the
    goal's horizontal distance from where the base started: beyond the arm's reach),
    ``arm_reach_max_m`` (largest horizontal tip distance from the arm's base during the run),
    ``mean_m_cap`` / ``mean_b_cap``, ``base_turn_rad`` (the base's final heading).
    """
    from ..runner import State
    from .ik import WDLS
    from .sim import PybulletArm, Simulation
    from .wholebody import MobileBase, WholeBody

    sim = Simulation(table=False, floor=True)
    try:
        arm = PybulletArm(sim)
        kin = arm.kinematics
        base = MobileBase(0.0, 0.0, 0.0)
        cart = sim.add_box([0.0, 0.0, 0.15], [0.3, 0.22, 0.15])

        def place_base():
            m = base.matrix()
            sim.set_robot_base(m[:3, 3], base.theta)
            sim.move_body(cart, [base.x, base.y, 0.15], base.theta)

        place_base()
        wb = WholeBody(kin, base, WDLS(kin, task="pose"), q0=arm.joint_positions())
        sim.wait(0.2)
        wb.q = arm.joint_positions()
        start = wb.tip()
        t = np.linspace(0.0, 6.0, 600)
        s = _smoothstep(t / 6.0)
        path = start[:3] + s[:, None] * (
            length * np.array([math.cos(direction), math.sin(direction), 0.0])
        )
        path[:, 2] += height * (1.0 - (2.0 * s - 1.0) ** 2)  # inverse parabola
        demo = Trajectory(t, path)
        dmp = DMP(n_basis=30).fit(demo)
        run = Oriented(dmp.runner(), start[3:])
        dt = CONTROL_DT
        state = run.state
        rows = {k: [] for k in ("t", "cmd", "meas", "base", "theta", "m", "b", "reach")}
        if output_dir is not None:
            for p in path[::25]:  # the demonstrated path, as dots
                sim.add_marker(p, 0.012, (0.95, 0.55, 0.1, 1.0), shape="sphere")
            sim.camera.update(target=(0.75, 0.0, 0.35), distance=2.3, yaw=0.0, pitch=-18.0)
            sim.start_recording(fps=8)
        n = int(round((dmp.duration + 1.5) / dt))
        for k in range(n):
            wb.q = arm.joint_positions()
            x = wb.tip()
            new = run.step(dt, y=x)
            info = wb.step(state.y, 0.5 * (state.yd + new.yd), dt)
            place_base()
            arm.command(wb.q, info["qd"], dt)
            rows["t"].append(k * dt)
            rows["cmd"].append(state.y[:3])
            rows["meas"].append(x[:3])
            rows["base"].append([base.x, base.y])
            rows["theta"].append(base.theta)
            rows["m"].append(info["m_cap"])
            rows["b"].append(info["b_cap"])
            rows["reach"].append(math.hypot(x[0] - base.x, x[1] - base.y))
            state = State(new.t, new.phase, new.y, new.yd, new.ydd)
        frames = sim.stop_recording()
        wb.q = arm.joint_positions()
        final = wb.tip()
        r = {k: np.asarray(v) for k, v in rows.items()}
        track = np.linalg.norm(r["cmd"] - r["meas"], axis=1)
        result = SceneResult(
            "wholebody",
            {
                "final_error_m": float(np.linalg.norm(final[:3] - demo.goal)),
                "tracking_max_m": float(track.max()),
                "path_length_m": float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))),
                "base_travel_m": float(np.sum(np.linalg.norm(np.diff(r["base"], axis=0), axis=1))),
                "goal_from_start_base_m": float(np.hypot(demo.goal[0], demo.goal[1])),
                "arm_reach_max_m": float(r["reach"].max()),
                "mean_m_cap": float(np.mean(r["m"])),
                "mean_b_cap": float(np.mean(r["b"])),
                "base_turn_rad": float(r["theta"][-1]),
            },
            logs=[r],
        )
        _write(result, sim, frames, output_dir, gif, fps=8)
        return result
    finally:
        sim.close()


# -- seed 002: a drawn curve on a 2-link arm ---------------------------------------------------
def drawn_curve(rng=0, n: int = 180):
    """A curve as a mouse would record it: a loop-the-loop stroke, pixel-quantized positions
    at jittered sample times (seed 002 recorded the cursor in a MATLAB figure), then
    resampled uniformly. Returns a 2-D :class:`~dmpkit.trajectory.Trajectory` (metres, in
    front of a 2-link arm with 1 m and 0.8 m links)."""
    rng = np.random.default_rng(rng)
    dt = 1.0 / 60.0
    t = np.cumsum(rng.uniform(0.7, 1.3, n) * dt)
    t -= t[0]
    s = _smoothstep(t / t[-1])
    x = 0.6 + 0.8 * s + 0.18 * np.sin(2 * np.pi * 1.5 * s)
    y = 0.5 + 0.3 * s + 0.25 * (1 - np.cos(2 * np.pi * 1.5 * s)) * np.sin(np.pi * s)
    pix = 1.0 / 400.0  # a pixel: 2.5 mm
    y_rec = np.round(np.stack([x, y], 1) / pix) * pix
    return Trajectory(t, y_rec).resample(200)


def drawing_scene(output_dir=None, gif: bool = False, elbow: str = "up", new_goal=(1.5, 0.6)):
    """Seed 002: learn a 2-D DMP from a drawn curve and play it, and a version to a new goal,
    on a planar 2-link arm (:class:`dmpkit.robot.planar.PlanarArm`, analytic IK).

    Metrics: ``fit_error_m`` (reproduction vs the recording, max), ``tracking_error_m`` (arm
    tip from the IK vs the DMP, max over both runs), ``reachable`` (every point reached),
    ``new_goal_error_m``.
    """
    from .planar import PlanarArm

    arm = PlanarArm([1.0, 0.8])
    demo = drawn_curve()
    dmp = DMP(n_basis=40).fit(demo)
    repro = dmp.rollout(dt=0.01)
    moved = dmp.rollout(goal=np.asarray(new_goal, float), dt=0.01)
    joints, track, ok = [], 0.0, True
    for path in (repro.y, moved.y):
        qs = []
        for p in path:
            q, reach = arm.inverse(p, elbow=elbow)
            ok &= reach
            qs.append(q)
        qs = np.array(qs)
        track = max(track, float(np.max(np.linalg.norm(arm.forward(qs) - path, axis=1))))
        joints.append(qs)
    fit_err = float(np.max(np.linalg.norm(dmp.rollout(t=demo.t).y - demo.y, axis=1)))
    result = SceneResult(
        "drawing",
        {
            "fit_error_m": fit_err,
            "tracking_error_m": track,
            "reachable": bool(ok),
            "new_goal_error_m": float(np.linalg.norm(moved.y[-1] - np.asarray(new_goal))),
        },
        logs=[
            {"t": repro.t, "y": repro.y, "q": joints[0]},
            {"t": moved.t, "y": moved.y, "q": joints[1]},
        ],
    )
    if output_dir is not None:
        out = Path(output_dir)
        out.mkdir(parents=True, exist_ok=True)
        frames = _planar_frames(arm, demo, [repro.y, moved.y], joints, every=5)
        png = out / "robot_drawing.png"
        frames[-1].save(png)
        result.files.append(png)
        if gif:
            from .sim import Simulation

            result.files.append(Simulation.save_gif(out / "robot_drawing.gif", frames, fps=16))
    return result


def _planar_frames(arm, demo, paths, joints, every=4, size=(480, 400)):
    """PIL frames of the 2-link arm drawing ``paths`` in turn, over the recording."""
    from PIL import Image, ImageDraw

    w, h = size
    lo, hi = np.array([-0.3, -0.3]), np.array([2.0, 1.6])
    scale = min(w / (hi[0] - lo[0]), h / (hi[1] - lo[1]))

    def px(p):  # metres (..., 2) -> pixel tuples
        p = np.atleast_2d(p)
        return list(
            map(tuple, np.column_stack([(p[:, 0] - lo[0]) * scale, h - (p[:, 1] - lo[1]) * scale]))
        )

    colors = [(30, 90, 200), (200, 60, 40)]
    back = Image.new("RGB", size, (255, 255, 255))
    d = ImageDraw.Draw(back)
    d.line(px(demo.y), fill=(170, 170, 170), width=6)  # the recording
    d.text((8, 8), "seed 002: drawn curve -> 2-D DMP -> 2-link arm", fill=(0, 0, 0))
    d.text((8, 22), "grey: recording, blue: DMP, red: DMP to a new goal", fill=(0, 0, 0))
    frames = []
    for k, (path, qs) in enumerate(zip(paths, joints, strict=True)):
        path_px = px(path)
        links_px = [px(pts) for pts in arm.points(qs)]  # (T, 3, 2)
        for i in list(range(0, len(path), every)) + [len(path) - 1]:
            im = back.copy()
            d = ImageDraw.Draw(im)
            if i > 0:
                d.line(path_px[: i + 1], fill=colors[k], width=3)
            pts = links_px[i]
            d.line(pts, fill=(60, 60, 60), width=9)
            for x, y in pts[:-1]:
                d.ellipse([x - 7, y - 7, x + 7, y + 7], fill=(240, 180, 40), outline=(60, 60, 60))
            bx, by = pts[0]
            d.rectangle([bx - 14, by + 7, bx + 14, by + 17], fill=(90, 90, 90))
            frames.append(im)
        ImageDraw.Draw(back).line(path_px, fill=colors[k], width=2)
    return frames


SCENES = {
    "parabola": lambda **kw: trajectory_scene("parabola", **kw),
    "step": lambda **kw: trajectory_scene("step", **kw),
    "square": lambda **kw: trajectory_scene("square", **kw),
    "reach": reach_scene,
    "pick_place": pick_and_place_scene,
    "tray": tray_scene,
    "obstacle": obstacle_scene,
    "held": held_scene,
    "force": force_scene,
    "wholebody": wholebody_scene,
    "drawing": drawing_scene,
}


def demo_scene(output_dir) -> list[Path]:
    """The robot scenes of ``dmpkit demo``: one pick and place on the simulated Panda (PNG +
    GIF) and seed 002's drawing on the 2-link arm (PNG + GIF); returns the files written."""
    files = pick_and_place_scene(1, output_dir=output_dir, gif=True).files
    files += drawing_scene(output_dir=output_dir, gif=True).files
    return files

"""A pybullet world for running DMPs on a simulated Franka Panda, headless.

:class:`Simulation` owns one pybullet physics server in ``DIRECT`` mode (no display): a
Franka Panda with a fixed base at the world origin, a table whose top is the plane ``z = 0``,
and whatever objects are added (``cube_small.urdf`` cubes, the ``tray/traybox.urdf`` tray,
sphere obstacles). Everything comes from ``pybullet_data``, nothing is downloaded.

:class:`PybulletArm` is a *robot backend* for :func:`dmpkit.robot.execute.execute`
(``kinematics``, ``joint_positions()``, ``command(q_ref, qd_ref, dt)``, ``wrench()``): the
commands go to pybullet's joint motors with the Panda's torque limits and the world is
stepped with physics; nothing is teleported. It also opens and closes the gripper, reads the
wrist force/torque sensor and holds the arm still with a constraint.

Renders come from a fixed camera through pybullet's software TinyRenderer
(``ER_TINY_RENDERER``): :meth:`Simulation.render` returns an RGB array, and
:meth:`Simulation.start_recording` collects frames while the world is stepped, which
:meth:`Simulation.save_gif` writes as an animated GIF (Pillow).

Conventions: positions in metres, poses as ``(7,)`` arrays ``[x, y, z, qw, qx, qy, qz]`` (the
quaternion order of :class:`dmpkit.spaces.Pose`; pybullet's own order is x, y, z, w).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .._checks import as_array, as_vector, count, positive
from ..errors import InvalidInputError
from ._joints import check_limits

try:
    import pybullet as _pb
    import pybullet_data as _pbd
except ImportError as exc:  # pragma: no cover - depends on the install
    raise ImportError("dmpkit.robot.sim needs pybullet: pip install 'dmpkit[robot]'") from exc

__all__ = ["Simulation", "PybulletArm", "PANDA_HOME", "TABLE_TOP"]

#: joint configuration the Panda starts in: hand above the table, pointing down
PANDA_HOME = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, math.pi / 4])
#: the table top is the plane z = TABLE_TOP (the Panda's base stands on it)
TABLE_TOP = 0.0
_TABLE_HEIGHT = 0.625  # top of table/table.urdf above its origin
_CUBE_HALF = 0.025  # cube_small.urdf is a 5 cm cube


def _to_pb_quat(q_wxyz):
    return [float(q_wxyz[1]), float(q_wxyz[2]), float(q_wxyz[3]), float(q_wxyz[0])]


def _from_pb_pose(pos, orn) -> np.ndarray:
    return np.array([pos[0], pos[1], pos[2], orn[3], orn[0], orn[1], orn[2]])


class Simulation:
    """A headless pybullet world with a Panda on a table.

    Parameters
    ----------
    time_step : float, default 1/240
        Physics step in seconds (pybullet's default; 240 Hz or faster is what the robot tests
        use).
    gravity : float, default -9.81
        Gravity along z (m/s^2).
    table : bool, default True
        Load ``table/table.urdf`` with its top at ``z = 0`` in front of the robot.
    robot : bool, default True
        Load ``franka_panda/panda.urdf`` with a fixed base at the origin (inertias from the
        file, not recomputed from the collision shapes).
    floor : bool, default False
        Load ``plane.urdf`` at ``z = 0`` (for a mobile base; use with ``table=False``).
    solver_iterations : int, default 150
        Constraint solver iterations per step (pybullet's default is 50; more make grasps and
        motors stiffer).
    camera : dict, optional
        Fixed camera: ``target`` (3,), ``distance``, ``yaw``, ``pitch`` (degrees), ``fov``
        (degrees), ``width``, ``height`` (pixels). Defaults look at the table from the front
        right.

    Notes
    -----
    The physics server is closed by :meth:`close` (or by using the simulation as a context
    manager); each simulation is its own server, so several can run side by side.
    """

    def __init__(
        self,
        time_step: float = 1.0 / 240.0,
        *,
        gravity: float = -9.81,
        table: bool = True,
        robot: bool = True,
        floor: bool = False,
        solver_iterations: int = 150,
        camera: dict | None = None,
    ):
        self.time_step = positive(time_step, "time_step")
        if self.time_step > 1.0 / 240.0 + 1e-12:
            raise InvalidInputError(
                f"time_step must be at most 1/240 s (physics at 240 Hz or faster), got {time_step}"
            )
        gravity = float(as_array(gravity, "gravity", ndim=0))
        solver_iterations = count(solver_iterations, "solver_iterations")
        cam = {
            "target": (0.35, 0.0, 0.25),
            "distance": 1.6,
            "yaw": 40.0,
            "pitch": -30.0,
            "fov": 50.0,
            "width": 320,
            "height": 240,
        }
        if camera:
            if not isinstance(camera, dict):
                raise InvalidInputError(f"camera must be a dict, got {type(camera).__name__}")
            unknown = set(camera) - set(cam)
            if unknown:
                raise InvalidInputError(f"camera has unknown keys {sorted(unknown)}")
            cam.update(camera)
            cam["target"] = tuple(as_vector(cam["target"], "camera['target']", 3).tolist())
            for key in ("width", "height"):
                cam[key] = count(cam[key], f"camera[{key!r}]")
            cam["distance"] = positive(cam["distance"], "camera['distance']")
            for key in ("yaw", "pitch"):
                cam[key] = float(as_array(cam[key], f"camera[{key!r}]", ndim=0))
            cam["fov"] = positive(cam["fov"], "camera['fov']")
            if cam["fov"] >= 180.0:
                raise InvalidInputError(
                    f"camera['fov'] must be below 180 degrees, got {cam['fov']}"
                )
        self.client = _pb.connect(_pb.DIRECT)
        self._p = _pb
        c = self.client
        _pb.setAdditionalSearchPath(_pbd.getDataPath(), physicsClientId=c)
        _pb.setGravity(0.0, 0.0, gravity, physicsClientId=c)
        _pb.setPhysicsEngineParameter(
            fixedTimeStep=self.time_step,
            numSolverIterations=solver_iterations,
            physicsClientId=c,
        )
        self.time = 0.0
        self.obstacles: list[tuple[int, np.ndarray, float]] = []  # (body, centre, radius)
        self.objects: list[int] = []
        self.table_id = None
        self.robot_id = None
        self.floor_id = None
        if floor:
            self.floor_id = _pb.loadURDF("plane.urdf", physicsClientId=c)
        if table:
            self.table_id = _pb.loadURDF(
                "table/table.urdf",
                [0.5, 0.0, TABLE_TOP - _TABLE_HEIGHT],
                useFixedBase=True,
                physicsClientId=c,
            )
        if robot:
            self.robot_id = _pb.loadURDF(
                "franka_panda/panda.urdf",
                [0.0, 0.0, 0.0],
                useFixedBase=True,
                flags=_pb.URDF_USE_INERTIA_FROM_FILE,
                physicsClientId=c,
            )
        self.camera = cam
        self._recording = None  # (period, next time, frames)
        self._hooks = []

    # -- lifetime ---------------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the physics server (idempotent)."""
        if self.client is not None:
            try:
                _pb.disconnect(physicsClientId=self.client)
            except _pb.error:  # pragma: no cover - already gone
                pass
            self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):  # pragma: no cover - garbage collection
        try:
            self.close()
        except Exception:
            pass

    # -- objects ----------------------------------------------------------------------------
    def add_cube(
        self,
        position,
        yaw: float = 0.0,
        *,
        mass: float = 0.1,
        friction: float = 1.0,
        color=(0.15, 0.35, 0.9, 1.0),
    ):
        """Put a 5 cm ``cube_small.urdf`` cube with its centre at ``position`` (3,).

        Returns the pybullet body id. A cube resting on the table has its centre at
        ``z = TABLE_TOP + 0.025``; ``yaw`` turns it about the vertical (radians).
        """
        pos = as_vector(position, "position", 3)
        orn = _pb.getQuaternionFromEuler([0.0, 0.0, float(yaw)])
        body = _pb.loadURDF("cube_small.urdf", pos.tolist(), orn, physicsClientId=self._client())
        _pb.changeDynamics(
            body,
            -1,
            mass=positive(mass, "mass"),
            lateralFriction=positive(friction, "friction"),
            spinningFriction=0.001,
            rollingFriction=0.0001,
            physicsClientId=self._client(),
        )
        _pb.changeVisualShape(body, -1, rgbaColor=list(color), physicsClientId=self._client())
        self.objects.append(body)
        return body

    def add_tray(self, position, scale: float = 0.4):
        """Put ``tray/traybox.urdf`` (fixed; 0.6 m square at ``scale`` 1, 0.24 m by default)
        with the centre of its floor at ``position`` (3,)."""
        pos = as_vector(position, "position", 3)
        k = positive(scale, "scale")
        body = _pb.loadURDF(
            "tray/traybox.urdf",
            (pos + [0.0, 0.0, 0.0104 * k]).tolist(),
            useFixedBase=True,
            globalScaling=k,
            physicsClientId=self._client(),
        )
        self.objects.append(body)
        return body

    def add_sphere(self, centre, radius: float, *, collide: bool = True, color=(0.9, 0.2, 0.2, 1)):
        """A fixed sphere obstacle of ``radius`` at ``centre`` (3,); returns its body id.

        With ``collide=False`` it is only drawn (a keep-out zone the physics ignores).
        :meth:`obstacle_couplings` turns these spheres into DMP coupling terms.
        """
        ctr = as_vector(centre, "centre", 3)
        rad = positive(radius, "radius")
        c = self._client()
        vis = _pb.createVisualShape(_pb.GEOM_SPHERE, radius=rad, rgbaColor=color, physicsClientId=c)
        col = (
            _pb.createCollisionShape(_pb.GEOM_SPHERE, radius=rad, physicsClientId=c)
            if collide
            else -1
        )
        body = _pb.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=ctr.tolist(),
            physicsClientId=c,
        )
        self.obstacles.append((body, ctr.copy(), rad))
        return body

    def add_marker(
        self, position, radius: float = 0.03, color=(0.1, 0.7, 0.2, 1.0), *, shape: str = "disc"
    ):
        """A flat disc (or a ``shape="sphere"`` dot) drawn at ``position`` (3,) that nothing
        collides with (a target marker, a path); returns its body id."""
        pos = as_vector(position, "position", 3)
        rad = positive(radius, "radius")
        if shape == "disc":
            vis = _pb.createVisualShape(
                _pb.GEOM_CYLINDER,
                radius=rad,
                length=0.001,
                rgbaColor=list(color),
                physicsClientId=self._client(),
            )
        elif shape == "sphere":
            vis = _pb.createVisualShape(
                _pb.GEOM_SPHERE, radius=rad, rgbaColor=list(color), physicsClientId=self._client()
            )
        else:
            raise InvalidInputError(f"shape must be 'disc' or 'sphere', got {shape!r}")
        return _pb.createMultiBody(
            baseMass=0.0,
            baseVisualShapeIndex=vis,
            basePosition=pos.tolist(),
            physicsClientId=self._client(),
        )

    def add_box(self, position, half_extents, *, color=(0.35, 0.35, 0.4, 1.0)):
        """A box drawn at ``position`` (3,) that nothing collides with (e.g. the body of a
        kinematic mobile base); move it with :meth:`move_body`."""
        pos = as_vector(position, "position", 3)
        half = as_vector(half_extents, "half_extents", 3)
        vis = _pb.createVisualShape(
            _pb.GEOM_BOX,
            halfExtents=half.tolist(),
            rgbaColor=list(color),
            physicsClientId=self._client(),
        )
        return _pb.createMultiBody(
            baseMass=0.0,
            baseVisualShapeIndex=vis,
            basePosition=pos.tolist(),
            physicsClientId=self._client(),
        )

    def move_body(self, body: int, position, yaw: float = 0.0) -> None:
        """Place a body's base at ``position`` (3,) turned by ``yaw`` about z (teleport)."""
        pos = as_vector(position, "position", 3)
        orn = _pb.getQuaternionFromEuler([0.0, 0.0, float(yaw)])
        _pb.resetBasePositionAndOrientation(body, pos.tolist(), orn, physicsClientId=self._client())

    def remove(self, body: int) -> None:
        """Take a body out of the world (and out of the obstacles)."""
        _pb.removeBody(body, physicsClientId=self._client())
        self.objects = [b for b in self.objects if b != body]
        self.obstacles = [o for o in self.obstacles if o[0] != body]

    def obstacle_couplings(self, kind: str = "avoidance", *, margin: float = 0.0, **kwargs):
        """The sphere obstacles as coupling terms for a 3-D position DMP.

        Parameters
        ----------
        kind : {"avoidance", "potential"}
            :class:`dmpkit.couplings.ObstacleAvoidance` (steering angle, Pastor et al. 2009;
            Hoffmann et al. 2009) or :class:`dmpkit.couplings.PotentialField` (Park et al.
            2008).
        margin : float, default 0
            Added to every sphere's radius (e.g. the gripper's half-width, so that the
            tool's surface rather than its centre point keeps away).
        **kwargs
            Passed to the coupling (``gamma``, ``beta``, ``strength``, ...).

        Returns
        -------
        list of Coupling
            One coupling holding all spheres (empty if the scene has none).
        """
        from .. import couplings as cp

        if not self.obstacles:
            return []
        m = positive(margin, "margin", allow_zero=True)
        centres = np.array([o[1] for o in self.obstacles])  # (M, 3)
        radii = np.array([o[2] for o in self.obstacles]) + m  # (M,)
        if kind == "avoidance":
            return [cp.ObstacleAvoidance(centres, radius=radii, **kwargs)]
        if kind == "potential":
            return [cp.PotentialField(centres, radius=radii, **kwargs)]
        raise InvalidInputError(f"kind must be 'avoidance' or 'potential', got {kind!r}")

    def body_pose(self, body: int) -> np.ndarray:
        """Pose ``[x, y, z, qw, qx, qy, qz]`` of a body's base."""
        pos, orn = _pb.getBasePositionAndOrientation(body, physicsClientId=self._client())
        return _from_pb_pose(pos, orn)

    def contacts(self, body_a: int, body_b: int | None = None) -> list:
        """Contact points of ``body_a`` (with ``body_b`` if given) after the last step.

        Each entry is a dict with ``position`` (3,) on body b, ``normal`` (3,) from b to a,
        ``force`` (N, normal), ``link_a``, ``link_b`` and ``body_b``.
        """
        kw = {"bodyA": body_a, "physicsClientId": self._client()}
        if body_b is not None:
            kw["bodyB"] = body_b
        out = []
        for cp_ in _pb.getContactPoints(**kw):
            out.append(
                {
                    "body_b": cp_[2],
                    "link_a": cp_[3],
                    "link_b": cp_[4],
                    "position": np.array(cp_[6]),
                    "normal": np.array(cp_[7]),
                    "force": float(cp_[9]),
                }
            )
        return out

    def set_robot_base(self, position, yaw: float = 0.0) -> None:
        """Move the robot's (fixed) base to ``position`` (3,) with heading ``yaw``.

        A kinematic mobile base: the base is placed, not driven by wheels; the arm's joint
        motors keep acting, so a base moved a little every control tick carries the arm with
        it (the whole-body scene).
        """
        pos = as_vector(position, "position", 3)
        orn = _pb.getQuaternionFromEuler([0.0, 0.0, float(yaw)])
        _pb.resetBasePositionAndOrientation(
            self.robot_id, pos.tolist(), orn, physicsClientId=self._client()
        )

    # -- time -------------------------------------------------------------------------------
    def _client(self) -> int:
        """The physics client, or InvalidInputError once :meth:`close` has run."""
        c = self.client
        if c is None:
            raise InvalidInputError("the simulation is closed (Simulation.close() was called)")
        return c

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps of ``time_step`` (recording frames if asked)."""
        c = self.client
        if c is None:
            c = self._client()
        for _ in range(int(n)):
            _pb.stepSimulation(physicsClientId=c)
            self.time += self.time_step
            for hook in self._hooks:
                hook(self)
            rec = self._recording
            if rec is not None and self.time + 1e-9 >= rec[1]:
                rec[2].append(self.render())
                rec[1] += rec[0]

    def wait(self, seconds: float) -> None:
        """Step the world for ``seconds`` with the motors holding their last commands."""
        self.step(round(positive(seconds, "seconds", allow_zero=True) / self.time_step))

    # -- pictures ---------------------------------------------------------------------------
    def render(self, width: int | None = None, height: int | None = None) -> np.ndarray:
        """An RGB image (H, W, 3) uint8 from the fixed camera (TinyRenderer, no display)."""
        cam = self.camera
        w = int(width or cam["width"])
        h = int(height or cam["height"])
        c = self._client()
        view = _pb.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=list(cam["target"]),
            distance=float(cam["distance"]),
            yaw=float(cam["yaw"]),
            pitch=float(cam["pitch"]),
            roll=0.0,
            upAxisIndex=2,
            physicsClientId=c,
        )
        proj = _pb.computeProjectionMatrixFOV(
            fov=float(cam["fov"]), aspect=w / h, nearVal=0.05, farVal=5.0, physicsClientId=c
        )
        img = _pb.getCameraImage(
            w,
            h,
            view,
            proj,
            renderer=_pb.ER_TINY_RENDERER,
            shadow=1,
            lightDirection=[0.6, -0.5, 1.2],
            physicsClientId=c,
        )
        rgba = np.reshape(np.asarray(img[2], dtype=np.uint8), (h, w, 4))
        return rgba[:, :, :3].copy()

    def start_recording(self, fps: float = 12.0) -> None:
        """Collect a frame every ``1 / fps`` simulated seconds from now on."""
        period = 1.0 / positive(fps, "fps")
        frames = self._recording[2] if self._recording is not None else []
        if not frames:
            frames.append(self.render())
        self._recording = [period, self.time + period, frames]

    def stop_recording(self) -> list:
        """Stop collecting frames and return them (list of (H, W, 3) uint8 arrays)."""
        frames = [] if self._recording is None else self._recording[2]
        self._recording = None
        return frames

    @property
    def frames(self) -> list:
        """The frames collected so far."""
        return [] if self._recording is None else self._recording[2]

    def save_png(self, path, image=None) -> Path:
        """Write ``image`` (default: a fresh render) as a PNG file."""
        from PIL import Image

        path = Path(path)
        img = self.render() if image is None else np.asarray(image, dtype=np.uint8)
        Image.fromarray(img).save(path)
        return path

    @staticmethod
    def save_gif(path, frames, fps: float = 12.0) -> Path:
        """Write ``frames`` ((H, W, 3) uint8 arrays or PIL images) as a looping animated GIF.

        All frames share one 128-colour palette (from four frames spread over the run), so
        colours stay steady from frame to frame and the mapping is fast.
        """
        from PIL import Image

        if not frames:
            raise InvalidInputError("frames is empty: nothing to write")
        path = Path(path)
        images = [
            f.convert("RGB")
            if isinstance(f, Image.Image)
            else Image.fromarray(np.asarray(f, np.uint8))
            for f in frames
        ]
        # the palette of a strip of a few frames: colours that come and go are in it too
        picks = [
            images[i] for i in sorted({0, len(images) // 3, 2 * len(images) // 3, len(images) - 1})
        ]
        strip = Image.new("RGB", (picks[0].width, picks[0].height * len(picks)))
        for i, im in enumerate(picks):
            strip.paste(im, (0, i * picks[0].height))
        # plus swatches of the scene's marker colours: small objects keep their colour
        swatch = Image.new("RGB", (picks[0].width, 8))
        keys = [(26, 178, 51), (242, 140, 26), (230, 51, 51), (38, 89, 230), (255, 255, 255)]
        step = picks[0].width // len(keys)
        for i, rgb in enumerate(keys):
            swatch.paste(rgb, (i * step, 0, (i + 1) * step, 8))
        full = Image.new("RGB", (strip.width, strip.height + 8 * 40))
        full.paste(strip, (0, 0))
        for i in range(40):
            full.paste(swatch, (0, strip.height + 8 * i))
        palette = full.quantize(colors=128, method=Image.Quantize.MEDIANCUT)
        quant = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
        quant[0].save(
            path,
            save_all=True,
            append_images=quant[1:],
            duration=int(round(1000.0 / positive(fps, "fps"))),
            loop=0,
            optimize=False,
        )
        return path


class PybulletArm:
    """The simulated Panda as a robot backend (see ROBOT_API / :mod:`dmpkit.robot.execute`).

    Parameters
    ----------
    sim : Simulation
    kinematics : Kinematics, optional
        The model the IK uses; default ``dmpkit.robot.models.panda(tip=tip)`` (Pinocchio,
        the same URDF).
    q0 : array_like, shape (7,), default PANDA_HOME
        Joint positions to start in (set directly, before any physics step).
    control : {"position", "velocity"}, default "position"
        pybullet motor mode. ``"position"``: the motor tracks ``q_ref`` and ``qd_ref`` with
        gains ``position_gain`` and ``velocity_gain``, ``tau = kp (q_ref - q) + kd (qd_ref -
        qd)`` solved as a velocity constraint, clipped to the torque limit, the joint speed
        to the URDF's velocity limit. ``"velocity"``:
        target velocity ``qd_ref + position_gain / time_step * (q_ref - q)`` within the
        torque limit.
    position_gain, velocity_gain : float
        Motor gains (defaults 0.2 and 1.0 for position control, 0.1 for velocity control).
    forces : array_like, shape (7,), optional
        Torque limits (N m); default the URDF's (87 N m for joints 1-4, 12 N m for 5-7).
    tip : str, default "panda_grasptarget"
        The end-effector frame (between the fingertips).
    sensor_joint : str, default "panda_hand_joint"
        Fixed joint whose force/torque sensor gives :meth:`wrench` (between flange and hand).

    Notes
    -----
    ``command(q_ref, qd_ref, dt)`` sets the motors and steps the physics ``k = dt /
    time_step`` times, so the world advances by exactly ``dt``: ``dt`` must be a whole
    multiple of the simulation's time step (``k`` an integer within 1e-9 relative), else
    InvalidInputError (pass ``dt = k * sim.time_step`` or make the simulation with
    ``Simulation(time_step=...)`` dividing ``dt``). Before this, ``round(dt / time_step)``
    steps were taken (at least one): with ``dt = 1e-3`` and the default 1/240 s step the world
    ran 4.17 times faster than the control clock and a DMP never finished. ``dt=None``: one
    step. :attr:`control_period` (the physics step) is the period
    :func:`~dmpkit.robot.execute.execute` uses when given no ``dt``.
    """

    def __init__(
        self,
        sim: Simulation,
        kinematics=None,
        *,
        q0=None,
        control: str = "position",
        position_gain: float | None = None,
        velocity_gain: float | None = None,
        forces=None,
        tip: str = "panda_grasptarget",
        sensor_joint: str = "panda_hand_joint",
    ):
        if sim.robot_id is None:
            raise InvalidInputError("sim has no robot (Simulation(robot=False))")
        if control not in ("position", "velocity"):
            raise InvalidInputError(f"control must be 'position' or 'velocity', got {control!r}")
        self.sim = sim
        self.body = sim.robot_id
        c = sim._client()
        names = {}
        self._info = []
        for j in range(_pb.getNumJoints(self.body, physicsClientId=c)):
            info = _pb.getJointInfo(self.body, j, physicsClientId=c)
            names[info[1].decode()] = j
            names[info[12].decode()] = j  # link name -> link index (== joint index)
            self._info.append(info)
        self._names = names
        self.arm_joints = [j for j, i in enumerate(self._info) if i[2] == _pb.JOINT_REVOLUTE]
        self.finger_joints = [j for j, i in enumerate(self._info) if i[2] == _pb.JOINT_PRISMATIC]
        n = len(self.arm_joints)
        self.n_joints = n
        for key, what in ((tip, "tip"), (sensor_joint, "sensor_joint")):
            if key not in names:
                raise InvalidInputError(f"{what} {key!r} is not a link or joint of the robot")
        self.tip_link = names[tip]
        self.sensor_link = names[sensor_joint]
        self.control = control
        self.position_gain = (
            (0.2 if control == "position" else 0.1)
            if position_gain is None
            else positive(position_gain, "position_gain")
        )
        self.velocity_gain = (
            1.0 if velocity_gain is None else positive(velocity_gain, "velocity_gain")
        )
        limits = np.array([self._info[j][10] for j in self.arm_joints])
        self.forces = limits if forces is None else as_vector(forces, "forces", n)
        if np.any(self.forces < 0.0):
            raise InvalidInputError(f"forces must be non-negative (N m), got {self.forces}")
        self.velocity_limit = np.array([self._info[j][11] for j in self.arm_joints])
        self._forces_list = self.forces.tolist()
        self._vmax_list = self.velocity_limit.tolist()
        self.lower = np.array([self._info[j][8] for j in self.arm_joints])
        self.upper = np.array([self._info[j][9] for j in self.arm_joints])
        self.joint_names = [self._info[j][1].decode() for j in self.arm_joints]
        self._tip_name = tip
        q0 = PANDA_HOME if q0 is None else as_vector(q0, "q0", n)
        q0 = self.reset(q0, name="q0")
        self._kinematics = None
        if kinematics is not None:
            self._check_kinematics(kinematics, q0)
        self._kinematics = kinematics
        # the fingers: grip firmly, with friction that holds a cube
        for j in self.finger_joints:
            _pb.changeDynamics(
                self.body,
                j,
                lateralFriction=1.5,
                spinningFriction=0.01,
                frictionAnchor=True,
                physicsClientId=c,
            )
        if len(self.finger_joints) == 2:
            # the fingers move together, as the Panda's gripper does (one mechanism): without
            # this, a held object pushes both fingers sideways until one hits its limit
            a, b = self.finger_joints
            gear = _pb.createConstraint(
                self.body,
                a,
                self.body,
                b,
                jointType=_pb.JOINT_GEAR,
                jointAxis=[1, 0, 0],
                parentFramePosition=[0, 0, 0],
                childFramePosition=[0, 0, 0],
                physicsClientId=c,
            )
            _pb.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=100, physicsClientId=c)
        self.open_gripper()
        _pb.enableJointForceTorqueSensor(self.body, self.sensor_link, True, physicsClientId=c)
        # links carried by the sensor (hand, fingers, tip): their weight is compensated
        subtree = {self.sensor_link}
        for j, info in enumerate(self._info):
            if info[16] in subtree:
                subtree.add(j)
        self._payload = sorted(subtree)
        self._masses = np.array(
            [_pb.getDynamicsInfo(self.body, j, physicsClientId=c)[0] for j in self._payload]
        )
        self._gravity = np.array([0.0, 0.0, -9.81])
        grav = _pb.getPhysicsEngineParameters(physicsClientId=c).get("gravityAccelerationZ")
        if grav is not None:
            self._gravity[2] = grav
        self._hold = None
        self._last_q_ref = q0.copy()

    def _check_kinematics(self, kin, q0) -> None:
        """InvalidInputError unless ``kin`` is a model of the simulated arm with its tip: the
        same active joints (names, in order), the tip frame named ``tip``, and the tip pose
        at ``q0`` where pybullet puts it (within 0.1 mm and 1 mrad; the models of
        :mod:`~dmpkit.robot.models` agree to 1e-7 m): another robot's model, or the right
        one placed elsewhere, would make the IK solve for a different arm."""
        names = getattr(kin, "joint_names", None)
        if names is None or not hasattr(kin, "tip") or not callable(getattr(kin, "forward", None)):
            raise InvalidInputError(
                "kinematics must be a dmpkit.robot.kinematics.Kinematics (e.g. "
                f"dmpkit.robot.models.panda(tip={self._tip_name!r})), got {type(kin).__name__}"
            )
        if list(names) != self.joint_names:
            raise InvalidInputError(
                f"kinematics: its {len(names)} joints {list(names)} are not the simulated "
                f"robot's {len(self.joint_names)} arm joints {self.joint_names} (a model of "
                "another robot?)"
            )
        if kin.tip != self._tip_name:
            raise InvalidInputError(
                f"kinematics: its tip frame is {kin.tip!r}, the arm's tip is "
                f"{self._tip_name!r}; pass tip={kin.tip!r} or a model with "
                f"tip={self._tip_name!r} (e.g. models.panda(tip={self._tip_name!r}))"
            )
        want = self.tip_pose()
        got = np.asarray(kin.forward(q0), dtype=float)
        dp = float(np.linalg.norm(got[:3] - want[:3]))
        da = 2.0 * math.acos(min(1.0, abs(float(got[3:] @ want[3:]))))
        if dp > 1e-4 or da > 1e-3:
            raise InvalidInputError(
                f"kinematics: its tip pose at q0 is {dp:.3g} m and {da:.3g} rad from the "
                "simulator's (another model of the arm, or its placement is not the robot's "
                "base pose)"
            )

    # -- the backend protocol ---------------------------------------------------------------
    @property
    def kinematics(self):
        """The Pinocchio model of the arm (made on first use when not given)."""
        if self._kinematics is None:
            from .models import panda

            self._kinematics = panda(tip=self._tip_name)
        return self._kinematics

    def joint_positions(self) -> np.ndarray:
        """Measured joint positions (7,)."""
        c = self.sim.client
        if c is None:
            c = self.sim._client()
        states = _pb.getJointStates(self.body, self.arm_joints, physicsClientId=c)
        return np.array([s[0] for s in states])

    def joint_velocities(self) -> np.ndarray:
        """Measured joint velocities (7,)."""
        states = _pb.getJointStates(self.body, self.arm_joints, physicsClientId=self.sim._client())
        return np.array([s[1] for s in states])

    @property
    def control_period(self) -> float:
        """The control period the arm is commanded at by default: one physics step,
        ``sim.time_step`` (s). :func:`~dmpkit.robot.execute.execute` uses it when given no
        ``dt``; any whole multiple of it is also a valid ``dt`` for :meth:`command`."""
        return self.sim.time_step

    def _physics_steps(self, dt: float) -> int:
        """The number of physics steps in one tick of ``dt`` s: ``k = dt / time_step``, which
        must be a whole number (within 1e-9 relative), else InvalidInputError."""
        h = self.sim.time_step
        k = dt / h
        steps = round(k)
        if steps < 1 or abs(k - steps) > 1e-9 * k:
            # a physics step dividing dt within the simulator's limit (at most 1/240 s)
            fit = dt / max(1, math.ceil(dt * 240.0 - 1e-9))
            raise InvalidInputError(
                f"dt = {dt!r} s is not a whole multiple of the simulation's time step "
                f"{h!r} s (dt / time_step = {k:.6g}): the world can only advance "
                f"by whole physics steps. Pass dt = k * time_step (e.g. dt={h!r} or "
                f"dt={2 * h!r}), or make the simulation with Simulation(time_step=...) "
                f"dividing dt (e.g. Simulation(time_step={fit!r}))"
            )
        return steps

    def command(self, q_ref, qd_ref=None, dt: float | None = None) -> None:
        """Send joint references to the motors and advance the world by ``dt`` seconds.

        ``dt`` must be a whole multiple ``k * sim.time_step`` (``k`` physics steps are taken,
        the world's time advances by exactly ``dt``), else InvalidInputError naming both and
        what to pass; at most 1 s. ``dt=None``: one physics step.
        """
        n = self.n_joints
        q_ref = as_vector(q_ref, "q_ref", n)
        qd_ref = np.zeros(n) if qd_ref is None else as_vector(qd_ref, "qd_ref", n)
        steps = 1
        if dt is not None:
            dt = positive(dt, "dt")
            if dt > 1.0:
                raise InvalidInputError(
                    f"dt is one control tick, at most 1 s, got {dt} (sim.wait() for longer)"
                )
            steps = self._physics_steps(dt)
        c = self.sim._client()
        if self.control == "position":
            body, mode, kp, kd = (
                self.body,
                _pb.POSITION_CONTROL,
                self.position_gain,
                self.velocity_gain,
            )
            for j, qj, vj, fj, vmax in zip(
                self.arm_joints,
                q_ref.tolist(),
                qd_ref.tolist(),
                self._forces_list,
                self._vmax_list,
                strict=True,
            ):
                _pb.setJointMotorControl2(
                    body,
                    j,
                    mode,
                    targetPosition=qj,
                    targetVelocity=vj,
                    force=fj,
                    positionGain=kp,
                    velocityGain=kd,
                    maxVelocity=vmax,
                    physicsClientId=c,
                )
        else:
            q = self.joint_positions()
            vel = qd_ref + self.position_gain / self.sim.time_step * (q_ref - q)
            vel = np.clip(vel, -self.velocity_limit, self.velocity_limit)
            _pb.setJointMotorControlArray(
                self.body,
                self.arm_joints,
                _pb.VELOCITY_CONTROL,
                targetVelocities=vel.tolist(),
                forces=self.forces.tolist(),
                physicsClientId=c,
            )
        self._last_q_ref = q_ref
        self.sim.step(steps)

    def wrench(self) -> np.ndarray:
        """External wrench on the hand, world frame: ``[F (3,), M (3,)]`` (N, N m).

        From the force/torque sensor of ``sensor_joint`` (pybullet
        ``enableJointForceTorqueSensor``): the reaction ``(f, m)`` the flange exerts on the
        hand, in the sensor frame (pybullet puts it at the hand's centre of mass ``c``),
        rotated to the world; the weight of the carried links (hand, fingers) is removed, so at
        rest in free space the reading is zero: ``F = -R f - sum_i m_i g``, ``M_c = -R m -
        sum_i (c_i - c) x m_i g``, reported about the hand frame's origin ``o``: ``M = M_c +
        (c - o) x F``. It is the force the environment applies to the robot (pushing the hand down
        on the table gives ``F_z > 0``), the sign :class:`dmpkit.couplings.ForceFeedback`
        yields to. A grasped object's weight is part of the reading.
        """
        c = self.sim._client()
        reaction = np.asarray(
            _pb.getJointState(self.body, self.sensor_link, physicsClientId=c)[2], dtype=float
        )
        ls = _pb.getLinkState(
            self.body, self.sensor_link, computeForwardKinematics=True, physicsClientId=c
        )
        centre = np.asarray(ls[0])  # pybullet's joint frame: the hand's inertial frame
        origin = np.asarray(ls[4])  # the hand's URDF frame: torques are reported about it
        rot = np.reshape(_pb.getMatrixFromQuaternion(ls[1]), (3, 3))
        weights = self._masses[:, None] * self._gravity  # (L, 3)
        coms = np.array(
            [
                _pb.getLinkState(self.body, j, computeForwardKinematics=True, physicsClientId=c)[0]
                for j in self._payload
            ]
        )  # (L, 3)
        force = -rot @ reaction[:3] - weights.sum(axis=0)
        torque = -rot @ reaction[3:] - np.cross(coms - centre, weights).sum(axis=0)
        torque += np.cross(centre - origin, force)  # moved from the centre to the origin
        return np.concatenate([force, torque])

    # -- extras -----------------------------------------------------------------------------
    def reset(self, q, *, name: str = "q") -> np.ndarray:
        """Set the joints to ``q`` at rest (no physics; for setting a scene up); returns them.

        A ``q`` outside the URDF's joint limits by more than
        ``dmpkit.robot._joints.LIMIT_TOLERANCE`` (1e-6 rad) is refused (InvalidInputError
        naming the joint); within it, ``q`` is clipped into them."""
        q = as_vector(q, name, self.n_joints)
        q = check_limits(q, self.lower, self.upper, self.joint_names, name)
        c = self.sim._client()
        for j, v in zip(self.arm_joints, q, strict=True):
            _pb.resetJointState(self.body, j, float(v), 0.0, physicsClientId=c)
        _pb.setJointMotorControlArray(
            self.body,
            self.arm_joints,
            _pb.POSITION_CONTROL,
            targetPositions=q.tolist(),
            forces=np.array([self._info[j][10] for j in self.arm_joints], dtype=float).tolist(),
            physicsClientId=c,
        )
        self._last_q_ref = q.copy()
        return q

    def tip_pose(self) -> np.ndarray:
        """The tip frame's pose as pybullet computes it, ``[x, y, z, qw, qx, qy, qz]``."""
        ls = _pb.getLinkState(
            self.body,
            self.tip_link,
            computeForwardKinematics=True,
            physicsClientId=self.sim._client(),
        )
        return _from_pb_pose(ls[4], ls[5])

    def open_gripper(self, width: float = 0.08, force: float = 40.0) -> None:
        """Drive the fingers apart to ``width`` (m, in [0, 0.08]); takes effect as the world
        is stepped."""
        width = positive(width, "width", allow_zero=True)
        if width > 0.08 + 1e-12:
            raise InvalidInputError(f"width must lie in [0, 0.08] m, got {width}")
        half = min(width / 2.0, 0.04)
        _pb.setJointMotorControlArray(
            self.body,
            self.finger_joints,
            _pb.POSITION_CONTROL,
            targetPositions=[half] * len(self.finger_joints),
            forces=[positive(force, "force")] * len(self.finger_joints),
            physicsClientId=self.sim._client(),
        )

    def close_gripper(self, force: float = 40.0, speed: float = 0.1) -> None:
        """Squeeze the fingers together at ``speed`` (m/s) with up to ``force`` (N per finger).

        Velocity control: a finger that touches the object keeps pressing with the full
        ``force`` (it never reaches its target speed), the grip friction holds the object.
        """
        n = len(self.finger_joints)
        _pb.setJointMotorControlArray(
            self.body,
            self.finger_joints,
            _pb.VELOCITY_CONTROL,
            targetVelocities=[-positive(speed, "speed")] * n,
            forces=[positive(force, "force")] * n,
            physicsClientId=self.sim._client(),
        )

    def gripper_width(self) -> float:
        """The distance between the fingers (m)."""
        states = _pb.getJointStates(
            self.body, self.finger_joints, physicsClientId=self.sim._client()
        )
        return float(sum(s[0] for s in states))

    def hold(self, max_force: float = 5000.0) -> None:
        """Hold the hand still where it is with a fixed constraint to the world.

        A stand-in for a person grabbing the robot: the motors keep pushing (within their
        torque limits) but the hand cannot move until :meth:`release`.
        """
        if self._hold is not None:
            return
        c = self.sim._client()
        ls = _pb.getLinkState(
            self.body, self.sensor_link, computeForwardKinematics=True, physicsClientId=c
        )
        # constraint frames are relative to the link's inertial frame: pin that one where it is
        self._hold = _pb.createConstraint(
            self.body,
            self.sensor_link,
            -1,
            -1,
            _pb.JOINT_FIXED,
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0],
            ls[0],
            childFrameOrientation=ls[1],
            physicsClientId=c,
        )
        _pb.changeConstraint(
            self._hold, maxForce=positive(max_force, "max_force"), physicsClientId=c
        )

    def release(self) -> None:
        """Remove the constraint of :meth:`hold`."""
        if self._hold is not None:
            _pb.removeConstraint(self._hold, physicsClientId=self.sim._client())
            self._hold = None

    @property
    def held(self) -> bool:
        return self._hold is not None

    def fingers_touch(self, body: int) -> bool:
        """True if both fingers are in contact with ``body``."""
        links = {cp_["link_a"] for cp_ in self.sim.contacts(self.body, body)}
        return all(j in links for j in self.finger_joints)

    def __repr__(self) -> str:
        return f"PybulletArm(control={self.control!r}, tip link {self.tip_link})"


def as_pose(value, name: str = "pose") -> np.ndarray:
    """A (7,) pose ``[x, y, z, qw, qx, qy, qz]`` with a unit quaternion."""
    pose = as_array(value, name)
    if pose.shape != (7,):
        raise InvalidInputError(f"{name} must have shape (7,), got {pose.shape}")
    nq = np.linalg.norm(pose[3:])
    if nq < 1e-9:
        raise InvalidInputError(f"{name} has a zero quaternion")
    return np.concatenate([pose[:3], pose[3:] / nq])

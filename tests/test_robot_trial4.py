"""Defects from the fourth user trial: the simulated world's time follows the control clock
(``PybulletArm.command`` refuses a ``dt`` that is not a whole number of physics steps, and
``execute`` on a ``PybulletArm`` defaults to its physics step)."""

import collections

import numpy as np
import pytest

pytest.importorskip("pinocchio")
pytest.importorskip("pybullet")

import dmpkit as dk  # noqa: E402
from dmpkit.errors import InvalidInputError  # noqa: E402
from dmpkit.robot import models  # noqa: E402
from dmpkit.robot.execute import KinematicRobot, execute  # noqa: E402
from dmpkit.robot.sim import PANDA_HOME, PybulletArm, Simulation  # noqa: E402

DQ = np.array([0.3, 0.4, -0.2, 0.6, 0.2, -0.3, 0.4])


def _joint_dmp(duration=2.0):
    t = np.linspace(0.0, duration, 401)
    s = t / duration
    demo = dk.Trajectory(t, PANDA_HOME + np.outer(10 * s**3 - 15 * s**4 + 6 * s**5, DQ))
    return dk.DMP().fit(demo)


@pytest.fixture(scope="module")
def world():
    sim = Simulation(table=False)
    yield sim, PybulletArm(sim)
    sim.close()


@pytest.mark.parametrize("dt", [1e-3, 1.0 / 480.0, 1.5 / 240.0, 0.01])
def test_a_dt_that_is_not_a_whole_number_of_physics_steps_is_refused(world, dt):
    # the trial: execute's default dt=1e-3 took round(0.24) -> 1 step of 1/240 s per tick, the
    # world ran 4.17 times faster than the control clock and a joint DMP never finished
    # (stopped by max_time at 7 s of control time, 29 s of simulated time)
    sim, arm = world
    t0, q0 = sim.time, arm.joint_positions()
    with pytest.raises(InvalidInputError, match=r"dt = .*time_step = .*dt = k \* time_step") as e:
        arm.command(PANDA_HOME, np.zeros(7), dt)
    assert "Simulation(time_step=" in str(e.value)
    assert sim.time == t0  # refused before stepping the world
    np.testing.assert_array_equal(arm.joint_positions(), q0)


def test_the_suggested_time_step_is_one_the_simulation_accepts():
    with pytest.raises(InvalidInputError, match=r"Simulation\(time_step=0\.001\)"):
        with Simulation(table=False) as sim:
            PybulletArm(sim).command(PANDA_HOME, np.zeros(7), 1e-3)
    with Simulation(table=False, time_step=1e-3) as sim:
        arm = PybulletArm(sim)
        arm.command(PANDA_HOME, np.zeros(7), 1e-3)
        assert sim.time == pytest.approx(1e-3, rel=1e-12)


def test_execute_on_the_simulated_arm_defaults_to_its_physics_step():
    # seen: done at 2.0042 s (the tick an ideal robot finishes on), sim time equal to it
    dmp = _joint_dmp(2.0)
    with Simulation() as sim:
        arm = PybulletArm(sim)
        assert arm.control_period == sim.time_step
        log = execute(dmp.runner(), arm)
        assert log.info["dt"] == sim.time_step
        assert log.done and log.reached and log.info["stopped"] == "done", log
        assert 2.0 <= log.t[-1] <= 2.05
        assert abs(sim.time - log.t[-1]) <= sim.time_step
    # other robots keep 1 ms
    log = execute(dmp.runner(), KinematicRobot(models.panda(), q0=PANDA_HOME), end_time=0.01)
    assert log.info["dt"] == 1e-3


def test_a_dt_of_two_physics_steps_advances_the_world_by_dt():
    # seen: done at 2.0083 s, the world at the same time
    dmp = _joint_dmp(2.0)
    with Simulation() as sim:
        dt = 2 * sim.time_step
        log = execute(dmp.runner(), PybulletArm(sim), dt=dt)
        assert log.done and log.reached and log.info["stopped"] == "done", log
        assert 2.0 <= log.t[-1] <= 2.05
        assert abs(sim.time - log.t[-1]) <= sim.time_step


class _LateRobot(KinematicRobot):
    """Moves by each commanded joint step ``n`` ticks late (a robot with a delay)."""

    def __init__(self, n):
        super().__init__(models.panda(tip="panda_grasptarget"), q0=PANDA_HOME)
        self._late = collections.deque([np.zeros(7)] * n)

    def command(self, q_ref, qd_ref, dt):
        q = self.joint_positions()
        self._late.append(np.asarray(q_ref, dtype=float) - q)
        super().command(q + self._late.popleft(), qd_ref, dt)


def test_a_robot_five_ticks_late_follows_with_the_documented_settings():
    # docs/robot.md, "A robot that lags": with the defaults (K_p dt = 0.5, unstable for a
    # 5-tick delay) the IK hits the speed limits and the run ends at max_time (seen: 10.8 mm,
    # 5324 of 5500 ticks speed-scaled);
    # with feedback_lag = 2 n dt and gain = 1 / feedback_lag it is done on the ideal tick
    # (seen: 1.501 s, error 0.02 mm)
    t = np.linspace(0.0, 1.5, 301)
    s = t / 1.5
    x0 = models.panda(tip="panda_grasptarget").forward(PANDA_HOME)[:3]
    dmp = dk.DMP().fit(
        dk.Trajectory(t, x0 + np.outer(10 * s**3 - 15 * s**4 + 6 * s**5, [0.15, -0.05, 0.0]))
    )
    dt, n = 1e-3, 5
    bad = execute(dmp.runner(), _LateRobot(n), dt=dt, mode="position")
    assert not bad.reached and np.any(bad.velocity_scaled), bad
    lag = 2 * n * dt
    good = execute(dmp.runner(), _LateRobot(n), dt=dt, feedback_lag=lag, gain=1.0 / lag)
    assert good.done and good.reached and good.t[-1] <= 1.6, good
    assert good.position_error.max() < 1e-3


def test_a_refused_dt_leaves_the_runner_unstepped():
    # execute stepped the runner once before the simulator refused dt: a retry with the same
    # runner started 1 ms in
    t = np.linspace(0.0, 1.0, 200)
    with Simulation() as sim:
        arm = PybulletArm(sim)
        q0 = arm.joint_positions()
        dmp = dk.DMP(10).fit(dk.Trajectory(t, q0 + np.outer(t * t * (3 - 2 * t), 0.1 * np.ones(7))))
        run = dmp.runner()
        with pytest.raises(dk.InvalidInputError, match="whole multiple"):
            execute(run, arm, dt=1e-3)
        assert run.state.t == 0.0

"""The Ude et al. 2014 quaternion DMP: batches, runner, goal filter, phase stopping."""

import numpy as np
import pytest

import dmpkit as dk
from dmpkit.spaces import SO3, UnitQuaternion, quat_exp, quat_multiply, quat_to_rotation
from dmpkit.ude import UdeRunner

Q = UnitQuaternion()
T = np.linspace(0, 2.0, 500)
S = T / T[-1]
MJ = 10 * S**3 - 15 * S**4 + 6 * S**5


@pytest.fixture(scope="module")
def dmp():
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    wiggle = 0.3 * np.sin(np.pi * S) ** 2
    rotvec = np.outer(2.0 * MJ, axis) + np.outer(wiggle, [1.0, 0.0, 0.0])
    quats = quat_multiply(quat_exp(rotvec), np.array([0.9, 0.1, -0.3, 0.3]) / 1.0)
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    return dk.DMP(30, "ude", space=Q).fit((T, quats))


def angles(a, b):
    return Q.distance(a, b)


def test_runner_agrees_with_rollout_on_its_grid(dmp):
    for dt in (dmp.dt, 0.05):  # one or several integration steps per control step
        ref = dmp.rollout(dt=dt)
        run = dmp.runner()
        assert isinstance(run, UdeRunner)
        states = [run.state] + [run.step(dt) for _ in range(ref.n_samples - 1)]
        assert angles(np.array([s.y for s in states]), ref.y).max() < 1e-12
        assert np.abs(np.array([s.yd for s in states]) - ref.yd).max() < 1e-10
        assert np.abs(np.array([s.ydd for s in states]) - ref.ydd).max() < 1e-8
        assert np.allclose(
            [s.phase for s in states], np.exp(-dmp.alpha_phase * ref.t / dmp.duration)
        )


def test_rotation_matrix_runner_gives_matrices(dmp):
    mats = quat_to_rotation(dmp.rollout(t=T).y).as_matrix()
    so3 = dk.DMP(30, "ude", space=SO3()).fit((T, mats))
    s = so3.runner().run(so3.dt)
    assert s.y.shape == (T.size, 3, 3)
    assert np.abs(s.y - so3.rollout().y).max() < 1e-9


def test_batch_of_weights_equals_single_rollouts(dmp):
    rng = np.random.default_rng(4)
    w = dmp.weights + 0.5 * rng.standard_normal((3,) + dmp.weights.shape)
    batch = dmp.rollout(weights=w, dt=0.01)
    assert batch.y.shape == (3, batch.t.size, 4)
    for b in range(3):
        single = dmp.rollout(weights=w[b], dt=0.01)
        assert np.abs(batch.y[b] - single.y).max() < 1e-13
        assert np.abs(batch.ydd[b] - single.ydd).max() < 1e-10
    with pytest.raises(dk.InvalidInputError, match="weights"):
        dmp.rollout(weights=np.zeros((3, 4)))


def test_goal_change_mid_run_is_reached_without_a_jump(dmp):
    dt = 0.002
    new_goal = quat_multiply(quat_exp([0.0, 0.6, -0.4]), dmp.goal)
    run = dmp.runner()
    states = []
    for k in range(3000):
        if k == 300:
            run.goal = new_goal
        states.append(run.step(dt))
    y = np.array([s.y for s in states])
    w = np.array([s.yd for s in states])
    nominal = dmp.rollout(dt=dt)
    jump = angles(y[1:], y[:-1]).max()
    assert jump < 1.5 * angles(nominal.y[1:], nominal.y[:-1]).max()
    assert np.linalg.norm(np.diff(w, axis=0), axis=1).max() < 0.05 * np.abs(w).max()
    assert angles(y[-1], new_goal) < 1e-4
    assert run.done


def test_phase_stopping_holds_and_resumes_smoothly(dmp):
    dt = 0.002
    run = dmp.runner()
    for _ in range(100):
        run.step(dt)
    away = 0.1 * dmp._inner.extent  # blocked 10 % of the extent away, as in the core test
    held = quat_multiply(quat_exp([away, 0.0, 0.0]), run.state.y)
    phase_before = run.state.phase
    for _ in range(500):
        s = run.step(dt, y=held)
    nominal_fall = dmp.alpha_phase * 500 * dt / dmp.duration  # of log(phase), unheld
    assert np.log(phase_before / s.phase) < 0.2 * nominal_fall  # (the core runner: 0.11)
    assert angles(s.y, held) < angles(held, dmp.rollout(t=[0.2]).y[0])  # pulled towards it
    prev = s
    worst = 0.0
    for _ in range(4000):
        s = run.step(dt)
        worst = max(worst, float(np.linalg.norm(s.yd - prev.yd)))
        prev = s
    assert worst < 0.05 * np.abs(dmp.rollout().yd).max()
    assert angles(s.y, dmp.goal) < 1e-4 and run.done


def test_runner_rejects_bad_arguments(dmp):
    with pytest.raises(dk.InvalidInputError, match="start_velocity"):
        dmp.runner(start_velocity=[1.0, 2.0])
    with pytest.raises(dk.InvalidInputError, match="dt"):
        dmp.runner().step(0.0)
    with pytest.raises(dk.InvalidInputError, match="goal"):
        dmp.runner().goal = [1.0, 0.0]

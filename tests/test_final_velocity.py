import numpy as np
import pytest

import dmpkit as dk


@pytest.fixture(scope="module")
def hit():
    """A hitting movement: it arrives at its goal with a large velocity."""
    t = np.linspace(0, 1.0, 1000)
    y = np.stack([0.5 * t**2 + 0.1 * np.sin(3 * t), 0.3 * t**3 - 0.05 * np.sin(5 * t)], 1)
    return dk.Trajectory(t, y)


def test_reproduces_the_demonstration_and_its_final_velocity(hit):
    dmp = dk.DMP(50, "final_velocity").fit(hit)
    out = dmp.rollout()
    assert np.max(np.abs(out.y - hit.y)) < 1e-3 * hit.extent
    speed = np.linalg.norm(hit.yd[-1])
    assert np.linalg.norm(out.yd[-1] - hit.yd[-1]) < 1e-3 * speed


@pytest.mark.parametrize("seed", range(5))
def test_new_goals_with_new_final_velocities(hit, seed):
    rng = np.random.default_rng(seed)
    dmp = dk.DMP(50, "final_velocity").fit(hit)
    goal = dmp.goal + rng.uniform(-0.3, 0.3, 2)
    velocity = rng.uniform(-2, 2, 2)
    out = dmp.rollout(goal=goal, goal_velocity=velocity, duration=1.5, dt=0.01)
    assert np.linalg.norm(out.y[-1] - goal) < 1e-6
    assert np.linalg.norm(out.yd[-1] - velocity) < 1e-3 * max(np.linalg.norm(velocity), 1e-3)
    assert np.all(np.isfinite(out.ydd))


def test_after_the_duration_it_settles_at_the_goal(hit):
    dmp = dk.DMP(50, "final_velocity").fit(hit)
    out = dmp.rollout(end_time=6.0, dt=0.001)
    assert np.linalg.norm(out.y[-1] - dmp.goal) < 1e-6
    dy = np.max(np.abs(np.diff(out.y, axis=0)))
    assert dy < 2 * np.max(np.abs(out.yd)) * 0.001  # continuous across t = duration


def test_batch_and_save_load(hit, tmp_path):
    dmp = dk.DMP(30, "final_velocity").fit(hit)
    goals = dmp.goal + np.array([[0.1, 0.0], [0.0, 0.1], [-0.1, 0.0]])
    batch = dmp.rollout(goal=goals)
    for k in range(3):
        assert np.allclose(batch.y[k], dmp.rollout(goal=goals[k]).y)
    dmp.save(tmp_path / "fv.json")
    back = dk.load(tmp_path / "fv.json")
    assert np.array_equal(back.rollout().y, dmp.rollout().y)


def test_final_velocity_bad_input(hit):
    with pytest.raises(dk.InvalidInputError, match="trajectory"):
        dk.DMP(10, "final_velocity", method="ridge")
    dmp = dk.DMP(10, "final_velocity").fit(hit)
    with pytest.raises(dk.InvalidInputError, match="goal_velocity"):
        dmp.rollout(goal_velocity=[1.0])
    with pytest.raises(dk.InvalidInputError, match="final_velocity"):
        dk.DMP(10).fit(hit).rollout(goal_velocity=[1.0, 1.0])


def test_runner_agrees_with_rollout_and_replans_goals(hit):
    dmp = dk.DMP(50, "final_velocity").fit(hit)
    out = dmp.rollout(dt=0.001, end_time=2.0)
    run = dmp.runner()
    states = [run.state] + [run.step(0.001) for _ in range(out.n_samples - 1)]
    assert np.abs(np.array([s.y for s in states]) - out.y).max() < 1e-9
    assert np.abs(np.array([s.yd for s in states]) - out.yd).max() < 1e-9
    assert np.abs(np.array([s.ydd for s in states]) - out.ydd).max() < 1e-6
    run = dmp.runner()
    before = [run.step(0.001) for _ in range(400)]
    run.set_goal([0.8, 0.5], goal_velocity=[1.0, -1.0])
    after = [run.step(0.001) for _ in range(600)]
    assert np.allclose(after[-1].y, [0.8, 0.5], atol=1e-9)
    assert np.allclose(after[-1].yd, [1.0, -1.0], atol=1e-6)
    # re-planning keeps position and velocity continuous
    assert np.abs(after[0].y - before[-1].y).max() < 2e-3 * 0.001 * 1e3
    assert np.abs(after[0].yd - before[-1].yd).max() < 0.05

"""After the movement: the settling interval of the fit keeps a movement whose recording was cut
while moving near its goal after ``t = duration`` (dmpkit.fitting, ``settle_weight``), for the
runner at 1 kHz as for the rollout, in Euclidean space and on rotations."""

import numpy as np
import pytest

import dmpkit as dk
from dmpkit import datasets


def _cut_while_moving(n=600, duration=2.0):
    """A 2-D movement stopped at 70 % of a sine: it ends at its top speed's half."""
    t = np.linspace(0.0, duration, n)
    s = 0.7 * t / duration
    return dk.Trajectory(t, np.stack([np.sin(np.pi * s), 0.4 * s + 0.2 * np.sin(3 * s)], 1))


def _after(y, goal, extent):
    return float(np.max(np.linalg.norm(y - goal, axis=-1)) / extent)


@pytest.mark.parametrize("formulation", ["pastor", "ijspeert"])
def test_a_movement_cut_while_moving_stays_near_its_goal_after_the_end(formulation):
    demo = _cut_while_moving()
    free = dk.DMP(30, formulation, settle_weight=0).fit(demo)
    fitted = dk.DMP(30, formulation).fit(demo)
    outs = {}
    for key, dmp in (("free", free), ("settled", fitted)):
        out = dmp.rollout(end_time=4 * dmp.duration)
        outs[key] = _after(out.y[out.t >= dmp.duration], dmp.goal, dmp.extent)
    assert outs["free"] > 0.05, outs  # the defect the settling interval fixes
    # arriving at the goal at its end speed, the spring-damper alone runs past it by
    # v tau / (sqrt(K) e) = 3.8 % of the extent here: the settled fit comes close to that
    assert outs["settled"] < 0.5 * outs["free"] and outs["settled"] < 0.07, outs
    # and it still reproduces the recording
    rep = fitted.rollout(t=demo.t)
    assert np.max(np.linalg.norm(rep.y - demo.y, axis=1)) / demo.extent < 5e-3


def test_the_runner_at_1khz_settles_as_the_rollout():
    demo = datasets.lasa("Angle")[0]
    dmp = dk.DMP(50).fit(demo)
    runner = dmp.runner()
    dt = 1e-3
    states = [runner.step(dt) for _ in range(int(round(3 * dmp.duration / dt)))]
    t = np.array([s.t for s in states])
    y = np.array([s.y for s in states])
    ref = dmp.rollout(t=t)
    assert np.max(np.abs(y - ref.y)) <= 1e-9 * dmp.extent
    assert _after(y[t >= dmp.duration], dmp.goal, dmp.extent) < 0.03
    assert np.linalg.norm(y[-1] - dmp.goal) / dmp.extent < 1e-3


def test_a_held_robot_released_after_the_end_does_not_overshoot():
    """Held until past the nominal end, then released: the phase waited, so the rest of the
    movement and its settling follow, and the command never leaves the goal's neighbourhood
    by more than the movement itself does."""
    demo = datasets.lasa("Sshape")[0]
    dmp = dk.DMP(50).fit(demo)
    runner = dmp.runner()
    dt = 1e-3
    held_at = None
    ys = []
    while runner.t < 4 * dmp.duration:
        if runner.t < 0.3 * dmp.duration or runner.t > 1.2 * dmp.duration:
            state = runner.step(dt)
            held_at = None
        else:
            held_at = ys[-1] if held_at is None else held_at
            state = runner.step(dt, y=held_at)
        ys.append(state.y)
    ys = np.array(ys)
    assert np.linalg.norm(ys[-1] - dmp.goal) / dmp.extent < 2e-3
    ref = dmp.rollout(end_time=3 * dmp.duration)
    overshoot_free = _after(ref.y[ref.t >= dmp.duration], dmp.goal, dmp.extent)
    # past the end of the recording nothing beyond its own settling
    final_part = ys[-int(dmp.duration / dt) :]
    assert _after(final_part, dmp.goal, dmp.extent) <= overshoot_free + 0.01


def test_quaternion_dmp_cut_while_moving_stays_near_its_goal():
    t = np.linspace(0.0, 2.0, 400)
    angle = 1.2 * np.sin(0.8 * np.pi * t / 2.0)  # ends turning
    axis = np.array([0.3, 0.5, 0.81])
    axis /= np.linalg.norm(axis)
    q = np.concatenate([np.cos(angle / 2)[:, None], np.sin(angle / 2)[:, None] * axis], 1)
    demo = dk.Trajectory(t, q)
    space = dk.UnitQuaternion()
    gaps = {}
    for sw in (0.0, 1e-5):
        dmp = dk.DMP(30, space=space, settle_weight=sw).fit(demo)
        out = dmp.rollout(end_time=4 * dmp.duration)
        past = out.y[out.t >= dmp.duration]
        dots = np.clip(np.abs(past @ dmp.goal), 0.0, 1.0)
        gaps[sw] = float(np.max(2 * np.arccos(dots)))  # rotation angle to the goal
    assert gaps[1e-5] < 0.5 * gaps[0.0], gaps

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import dmpkit as dk
from dmpkit.rhythmic import RhythmicDMP, estimate_period

PERIOD = 1.3


def signal(t, period=PERIOD):
    ph = 2 * np.pi * t / period
    return np.stack(
        [np.sin(ph) + 0.3 * np.sin(2 * ph + 0.5), 0.5 * np.cos(ph) + 0.2 * np.cos(3 * ph)], 1
    ) + np.array([1.0, -2.0])


@pytest.fixture(scope="module")
def demo():
    t = np.linspace(0, 3.7 * PERIOD, 1500)
    return dk.Trajectory(t, signal(t))


@pytest.fixture(scope="module")
def model(demo):
    return RhythmicDMP(50).fit(demo)


def amplitude(y):
    return float(np.max(np.ptp(y, axis=0)) / 2)


def test_period_and_baseline_are_learned(model):
    assert model.period == pytest.approx(PERIOD, rel=1e-4)
    assert np.allclose(model.baseline, [1.0, -2.0], atol=1e-2)


def test_periodic_reproduction_after_the_transient(model, demo):
    out = model.rollout(demo.duration, demo.sample_time)
    assert np.max(np.abs(out.y - demo.y)) <= 1e-3 * amplitude(demo.y)
    # from another start the transient dies out within a period
    off = model.rollout(4 * PERIOD, 0.001, start=[0.0, 0.0], start_velocity=[0.0, 0.0])
    late = off.t > PERIOD
    assert np.max(np.abs(off.y[late] - signal(off.t[late]))) <= 1e-3 * amplitude(demo.y)


def test_rollout_for_many_periods_at_any_dt(model, demo):
    for dt in (0.05, 0.001):
        out = model.rollout(duration=20 * PERIOD, dt=dt)
        assert np.max(np.abs(out.y - signal(out.t))) <= 1e-3 * amplitude(demo.y)


def test_one_period_demonstration_with_given_period():
    t = np.linspace(0, PERIOD, 400, endpoint=True)
    dmp = RhythmicDMP(50).fit(dk.Trajectory(t, signal(t)), period=PERIOD)
    out = dmp.rollout(3 * PERIOD, 0.002)
    assert np.max(np.abs(out.y - signal(out.t))) <= 1e-3 * amplitude(signal(t))


@settings(max_examples=10, deadline=None)
@given(st.floats(0.5, 3.0), st.integers(0, 2**31))
def test_period_estimation_on_noisy_data(period, seed):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 4.2 * period, 2000)
    y = signal(t, period) + 0.05 * rng.standard_normal((t.size, 2))
    assert estimate_period(dk.Trajectory(t, y, window=15)) == pytest.approx(period, rel=0.01)


def test_frequency_change_settles_within_one_period(model):
    run = model.runner()
    dt = 0.001
    for _ in range(1000):
        run.step(dt)
    new = 0.7 * PERIOD
    run.period = new
    states = [run.step(dt) for _ in range(int(3 * new / dt))]
    y = np.array([s.y for s in states])
    t = np.array([s.t for s in states])
    # after one new period the movement is on the new orbit (same shape, new frequency)
    phase = np.array([s.phase for s in states])
    ref = model.rollout(duration=0.0011, dt=0.001, period=new)  # for the API check
    assert ref.y.shape[1] == 2
    orbit = np.array([model.steady_state(p, period=new)[0] for p in phase])
    settled = t > t[0] + new
    assert np.max(np.abs(y[settled] - orbit[settled])) < 1e-3 * amplitude(y)


def _switch(model, change, dt):
    run = model.runner()
    before = [run.step(dt) for _ in range(int(0.7 / dt))]
    if change == "amplitude":
        run.amplitude = 2.0
    else:
        run.baseline = model.baseline + np.array([0.5, -0.3])
    after = [run.step(dt) for _ in range(int(3.0 / dt))]
    return run, before, after


@pytest.mark.parametrize("change", ["amplitude", "baseline"])
def test_amplitude_and_baseline_changes_are_continuous(model, change):
    jumps = []
    for dt in (1e-3, 1e-4):
        run, before, after = _switch(model, change, dt)
        jumps.append(
            (np.max(np.abs(after[0].y - before[-1].y)), np.max(np.abs(after[0].yd - before[-1].yd)))
        )
    # position and velocity increments across the switch shrink with the step: no jump
    for k in (0, 1):
        assert jumps[1][k] < 0.15 * jumps[0][k]
    late = after[-1000:]
    amp = 2.0 if change == "amplitude" else 1.0
    orbit = np.array(
        [model.steady_state(s.phase, amplitude=amp, baseline=run.baseline)[0] for s in late]
    )
    y = np.array([s.y for s in late])
    assert np.max(np.abs(y - orbit)) < 1e-3 * amplitude(y)


def test_runner_agrees_with_rollout(model):
    out = model.rollout(3 * PERIOD, 0.002)
    run = model.runner()
    ys = np.array([run.state.y] + [run.step(0.002).y for _ in range(out.n_samples - 1)])
    assert np.max(np.abs(ys - out.y)) < 1e-9


def test_save_load_round_trip(model, tmp_path):
    model.save(tmp_path / "r.json")
    back = dk.load(tmp_path / "r.json")
    assert isinstance(back, RhythmicDMP)
    assert np.array_equal(back.rollout(2.0, 0.01).y, model.rollout(2.0, 0.01).y)
    data = model.to_dict()
    data["defaults"]["period"] = -1.0
    with pytest.raises(dk.ModelFormatError, match="period"):
        RhythmicDMP.from_dict(data)


def test_rhythmic_bad_input(demo):
    t = np.linspace(0, 0.5 * PERIOD, 200)
    short = dk.Trajectory(t, signal(t))
    with pytest.raises(dk.InvalidInputError, match="shorter than one period"):
        RhythmicDMP(20).fit(short, period=PERIOD)
    with pytest.raises(dk.InvalidInputError):
        RhythmicDMP(20).fit(short)  # too short to find a period
    with pytest.raises(dk.InvalidInputError, match="n_basis"):
        RhythmicDMP(0)
    dmp = RhythmicDMP(20).fit(demo)
    with pytest.raises(dk.InvalidInputError, match="period"):
        dmp.rollout(period=0.0)
    with pytest.raises(dk.InvalidInputError, match="baseline"):
        dmp.rollout(baseline=[1.0])


def test_rhythmic_rollout_with_a_coupling(model):
    pull = dk.Coupling()

    class Spring(dk.Coupling):
        def acceleration(self, ctx):
            return -100.0 * (ctx.y - np.array([1.0, -2.0]))

    free = model.rollout(3 * PERIOD, 0.002)
    same = model.rollout(3 * PERIOD, 0.002, couplings=[pull])  # a coupling that does nothing
    assert np.max(np.abs(same.y - free.y)) < 1e-9
    damped = model.rollout(3 * PERIOD, 0.002, couplings=[Spring()])
    late = damped.t > PERIOD
    assert np.ptp(damped.y[late, 0]) < 0.9 * np.ptp(free.y[late, 0])  # the spring shrinks it


def test_recordings_count_by_time_not_by_sample_count():
    # the same number of periods, one recorded at 40 Hz, one at 2 kHz with another shape
    sparse_t = np.linspace(0, 2 * PERIOD, 105)
    dense_t = np.linspace(0, 2 * PERIOD, 5200)
    other = signal(dense_t) + 0.2 * np.sin(4 * np.pi * dense_t / PERIOD)[:, None]
    model = RhythmicDMP(40).fit(
        [dk.Trajectory(sparse_t, signal(sparse_t)), dk.Trajectory(dense_t, other)], period=PERIOD
    )
    t = np.linspace(0, 2 * PERIOD, 400)
    steady = np.array([model.steady_state(2 * np.pi * s / PERIOD)[0] for s in t])
    off_sparse = np.abs(steady - signal(t)).max()
    off_dense = np.abs(steady - (signal(t) + 0.2 * np.sin(4 * np.pi * t / PERIOD)[:, None])).max()
    assert off_sparse > 0.05 and 0.8 < off_sparse / off_dense < 1.25  # halfway between them

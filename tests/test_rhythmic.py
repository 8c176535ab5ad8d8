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
    after = [run.step(dt) for _ in range(int(2.0 / dt))]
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


# -- online changes, initial acceleration, phase stopping (issue 9, defects 5, 6, 1) ----------


def _orbit_scale(model, dt, period=PERIOD, amp=1.0):
    """Largest per-step velocity change and peak speed of the periodic orbit."""
    o = model.rollout(period, dt, period=period, amplitude=amp)
    return (
        np.max(np.linalg.norm(np.diff(o.yd, axis=0), axis=1)),
        np.max(np.linalg.norm(o.yd, axis=1)),
    )


@pytest.mark.parametrize("change", ["amplitude", "baseline", "period"])
@pytest.mark.parametrize("dt", [1e-3, 1e-2])
def test_online_changes_are_smooth_and_reach_the_new_orbit_within_a_period(model, change, dt):
    new = {"period": PERIOD, "amp": 1.0, "base": model.baseline}
    run = model.runner()
    before = [run.step(dt) for _ in range(int(round(0.9 / dt)))]  # switch at a fast phase
    if change == "amplitude":
        new["amp"] = run.amplitude = 2.0
    elif change == "baseline":
        new["base"] = model.baseline + np.array([0.5, -0.3])
        run.baseline = new["base"]
    else:
        new["period"] = run.period = 0.7 * PERIOD
    after = [run.step(dt) for _ in range(int(round(2 * new["period"] / dt)))]
    dv_old, v_old = _orbit_scale(model, dt)
    dv_new, v_new = _orbit_scale(model, dt, new["period"], new["amp"])
    yd = np.array([s.yd for s in before[-1:] + after])
    # every per-step velocity change within what the old or new orbit does itself (a step
    # change made 15-34 times that at 1 ms, 3-20 at 10 ms)
    assert np.max(np.linalg.norm(np.diff(yd, axis=0), axis=1)) <= 1.15 * max(dv_old, dv_new)
    # on the new orbit (position and velocity within 1 %) after one new period
    late = [s for s in after if s.t - before[-1].t >= new["period"]]
    kw = {"amplitude": new["amp"], "baseline": new["base"], "period": new["period"]}
    orbit = [model.steady_state(s.phase, **kw) for s in late]
    amp_new = new["amp"] * amplitude(signal(np.linspace(0, PERIOD, 200)))
    assert np.max(np.abs([s.y - o[0] for s, o in zip(late, orbit, strict=True)])) <= 0.01 * amp_new
    assert np.max(np.abs([s.yd - o[1] for s, o in zip(late, orbit, strict=True)])) <= 0.01 * v_new


def test_a_change_during_a_change_stays_smooth(model):
    dt = 1e-3
    run = model.runner()
    states = [run.step(dt) for _ in range(300)]
    run.amplitude = 2.0
    run.period = 0.8 * PERIOD
    states += [run.step(dt) for _ in range(150)]
    run.amplitude = 0.5  # reversed half-way through the ramp
    run.baseline = model.baseline + 0.4
    states += [run.step(dt) for _ in range(int(2 * PERIOD / dt))]
    yd = np.array([s.yd for s in states])
    dv = np.max(np.linalg.norm(np.diff(yd, axis=0), axis=1))
    assert dv <= 1.1 * max(
        _orbit_scale(model, dt, 0.8 * PERIOD, 2.0)[0], _orbit_scale(model, dt)[0]
    )
    assert run.current["period"] == pytest.approx(0.8 * PERIOD)
    assert np.allclose(run.current["amplitude"], 0.5) and run.amplitude == 0.5


def test_transition_zero_applies_a_change_at_once(model):
    run = model.runner(transition=0)
    for _ in range(200):
        run.step(0.002)
    run.amplitude = 2.0
    assert np.allclose(run.current["amplitude"], 2.0)
    with pytest.raises(dk.InvalidInputError, match="transition"):
        model.runner(transition=-1.0)


@settings(max_examples=30, deadline=None)
@given(
    st.lists(st.tuples(st.floats(0.01, 0.6), st.floats(-3.0, 3.0)), min_size=1, max_size=4),
    st.floats(0.05, 1.0),
)
def test_ramp_is_continuous_to_second_order_and_ends_on_target(changes, length):
    from dmpkit.rhythmic import _Ramp

    ramp = _Ramp(np.array(0.0))
    t = 0.0
    for wait, target in changes:
        before = np.array([ramp.at(t), *ramp.rates(t)], dtype=float)
        ramp.set(target, t, length)
        after = np.array([ramp.at(t), *ramp.rates(t)], dtype=float)
        assert np.allclose(before, after, atol=1e-9 * (1 + np.max(np.abs(before))))
        t += wait
    end = t - changes[-1][0] + length
    p, (v, a) = ramp.at(end + 1e-9), ramp.rates(end + 1e-9)
    assert p == changes[-1][1] and v == 0.0 and a == 0.0
    near = end - 1e-7 * length  # and arrives there smoothly
    p, (v, a) = ramp.at(near), ramp.rates(near)
    scale = 1.0 + np.max(np.abs([c[1] for c in changes]))
    assert p == pytest.approx(changes[-1][1], abs=1e-9 * scale)
    assert abs(v) < 1e-9 * scale / length and abs(a) < 1e-4 * scale / length**2
    # the phase advances by the exact integral of the ramped frequency
    t_last = t - changes[-1][0]
    ts = np.linspace(t_last, end, 2001)
    vals = np.array([float(ramp.at(x)) for x in ts])
    trapezoid = float(np.sum(vals[:-1] + vals[1:]) / 2 * (ts[1] - ts[0]))
    assert float(ramp.integral(t_last, end)) == pytest.approx(trapezoid, abs=1e-5)


def test_initial_acceleration_is_the_rollouts(model):
    for kw in ({}, {"phase": 1.0, "amplitude": 1.5}):
        ref = model.rollout(0.1, 0.001, **kw).ydd[0]
        assert np.allclose(model.runner(**kw).state.ydd, ref, rtol=1e-9, atol=1e-9)
        coupled = model.rollout(0.1, 0.001, couplings=[dk.Coupling()], **kw).ydd[0]
        assert np.allclose(coupled, ref, rtol=1e-9, atol=1e-9)
    assert np.max(np.abs(model.rollout(0.1, 0.001).ydd[0])) > 1.0  # not a trivial zero


def _hold_and_release(model, robot_time_constant, hold_at_step, dt=1e-3):
    run = model.runner()
    states = [run.state]
    for _ in range(hold_at_step):
        states.append(run.step(dt, y=states[-1].y))  # tracks perfectly: no effect
    held_at = states[-1].y.copy()
    phase0 = run.phase
    hold = [run.step(dt, y=held_at) for _ in range(1000)]  # held for 1 s at 1 kHz
    y_meas = held_at.copy()
    release = []
    for _ in range(int(PERIOD / dt)):
        cmd = (release[-1] if release else hold[-1]).y
        if robot_time_constant:
            y_meas = y_meas + (cmd - y_meas) * (1 - np.exp(-dt / robot_time_constant))
        else:
            y_meas = cmd
        release.append(run.step(dt, y=y_meas))
    return held_at, phase0, hold, release


@pytest.mark.parametrize("hold_at_step", [400, 1210])  # 1210: where the drift is fastest
def test_a_held_robot_is_not_outrun_and_is_released_smoothly(model, hold_at_step):
    dt = 1e-3
    extent = model.extent
    dv_nom, v_nom = _orbit_scale(model, dt)
    nominal_rate = 2 * np.pi / PERIOD
    free = model.runner()
    free_states = [free.step(dt) for _ in range(1400)]
    for tc in (0.0, 0.005):
        held_at, phase0, hold, release = _hold_and_release(model, tc, hold_at_step)
        gap = max(np.max(np.abs(s.y - held_at)) for s in hold)
        assert gap <= 0.02 * extent  # the command stays with the robot
        assert hold[-1].phase - phase0 <= 0.1 * nominal_rate * 1.0  # phase practically stopped
        assert hold[-1].phase - hold[-2].phase <= 0.05 * nominal_rate * dt
        ys = np.array([hold[-1].y] + [s.y for s in release])
        # no commanded jump on release: per-step motion within the orbit's own
        assert np.max(np.linalg.norm(np.diff(ys, axis=0), axis=1)) <= 1.05 * v_nom * dt
        peak = np.max(np.abs([s.ydd for s in free_states]))
        assert np.max(np.abs([s.ydd for s in release])) <= peak
        if tc:  # a robot with a controller: no velocity spike either
            yd = np.array([hold[-1].yd] + [s.yd for s in release])
            assert np.max(np.linalg.norm(np.diff(yd, axis=0), axis=1)) <= dv_nom
        else:  # after the release the phase runs again
            assert release[-1].phase - release[0].phase > 0.5 * nominal_rate * PERIOD


def test_phase_stopping_does_nothing_for_a_robot_that_tracks(model):
    free = model.rollout(2 * PERIOD, 0.002)
    run = model.runner()
    ys = [run.state.y]
    for _ in range(free.n_samples - 1):
        ys.append(run.step(0.002, y=ys[-1]).y)
    assert np.max(np.abs(np.array(ys) - free.y)) < 1e-9
    with pytest.raises(dk.InvalidInputError, match="y"):
        run.step(0.002, y=[1.0])


def test_a_demonstration_that_does_not_repeat_is_named():
    t = np.linspace(0.0, 1.0, 100)
    ok = dk.Trajectory(t, np.c_[np.sin(6 * np.pi * t)])
    with pytest.raises(dk.InvalidInputError, match=r"demonstrations\[1\] does not repeat"):
        dk.RhythmicDMP(10).fit([ok, dk.Trajectory(t, np.c_[t])])

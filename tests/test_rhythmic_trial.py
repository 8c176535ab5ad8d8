"""RhythmicDMP defects found by a new-user trial: phase handling and the baseline."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import dmpkit as dk


@pytest.fixture(scope="module")
def cosine():
    # 0.5 cos over exactly 4 periods, the closing sample repeating the first
    t = np.linspace(0.0, 4 * 2 * np.pi, 801)
    y = np.stack([0.5 * np.cos(t), np.sin(t) + 0.3 * np.sin(2 * t)], 1)
    return dk.RhythmicDMP(20).fit(dk.Trajectory(t, y), period=2 * np.pi)


@settings(max_examples=25, deadline=None)
@given(st.floats(-1e300, 1e300, allow_nan=False, allow_infinity=False))
def test_any_finite_phase_advances(cosine, phase):
    # phase=1e300 froze the rollout (every row the same): the float phase no longer advanced
    out = cosine.rollout(phase=phase, duration=1.0, dt=0.25)
    reduced = math.fmod(phase, 2 * math.pi)
    ref = cosine.rollout(phase=reduced, duration=1.0, dt=0.25)
    np.testing.assert_array_equal(out.y, ref.y)
    assert np.min(np.linalg.norm(np.diff(out.y, axis=0), axis=1)) > 0.05
    y, v = cosine.steady_state(phase)
    assert np.array_equal(y, ref.y[0]) and np.all(np.isfinite(v))
    run = cosine.runner(phase=phase)
    run.step(0.25)
    np.testing.assert_allclose(run.state.y, ref.y[1], atol=1e-9)


def test_small_phases_are_kept_exactly(cosine):
    for phase in (0.0, 1.0, -1.0, 6.2, -6.2):
        assert cosine.runner(phase=phase).phase == phase


def test_bad_phases_are_named(cosine):
    for bad in (np.nan, np.inf, "a", None, [1.0]):
        with pytest.raises(dk.InvalidInputError, match="phase"):
            cosine.steady_state(bad)
        with pytest.raises(dk.InvalidInputError, match="phase"):
            cosine.rollout(phase=bad)
        with pytest.raises(dk.InvalidInputError, match="phase"):
            cosine.runner(phase=bad)
    assert cosine.steady_state(np.float32(1.0))[0].shape == (2,)
    assert cosine.steady_state(np.array(1.0))[0].shape == (2,)


def test_baseline_is_the_time_average_over_whole_periods(cosine):
    # the sample mean counted the repeated closing sample: 6.24e-4 instead of 0
    assert np.all(np.abs(cosine.baseline) < 1e-12)
    # and a given baseline is the centre of the orbit (was 4.99938 for 5)
    out = cosine.rollout(baseline=[5.0, 5.0], duration=2 * np.pi, dt=2 * np.pi / 1000)
    centre = np.mean(out.y[:-1], axis=0)  # one whole period, closing sample left out
    np.testing.assert_allclose(centre, 5.0, atol=1e-6)


@settings(max_examples=10, deadline=None)
@given(
    st.floats(0.0, 2 * np.pi),
    st.integers(150, 700),
    st.floats(-3.0, 3.0),
    st.floats(1.0, 3.6),
)
def test_baseline_of_any_sampling_and_length(offset, n, centre, periods):
    # a cosine started at any phase, sampled at any rate over a non-integer number of
    # periods: the average over its whole periods is its centre
    period = 1.3
    t = np.linspace(0.0, periods * period, n)
    y = centre + np.cos(2 * np.pi * t / period + offset)[:, None]
    dmp = dk.RhythmicDMP(15).fit(dk.Trajectory(t, y), period=period)
    dt = t[1] - t[0]
    assert abs(dmp.baseline[0] - centre) < 0.7 * (2 * np.pi * dt / period) ** 2


def test_online_changes_keep_the_documented_bounds_on_a_one_harmonic_orbit():
    # the docstring said 1.15 and 1 % half a period after; measured 1.27 and 1.48 % on this
    # orbit (16 phases): now stated as 1.3, 1.5 % at the ramp's end and 0.1 % 5 % later
    period, dt = 1.3, 0.01
    t = np.linspace(0, 3.7 * period, 1500)
    ph = 2 * np.pi * t / period
    model = dk.RhythmicDMP(50).fit(dk.Trajectory(t, np.c_[np.sin(ph), 0.5 * np.cos(ph)]), period)
    orbit = model.rollout(period, dt)
    dv_old = np.max(np.linalg.norm(np.diff(orbit.yd, axis=0), axis=1))
    doubled = model.rollout(period, dt, amplitude=2.0)
    dv_new = np.max(np.linalg.norm(np.diff(doubled.yd, axis=0), axis=1))
    worst = {"ratio": 0.0, "end": 0.0, "later": 0.0}
    for change in ("amplitude", "baseline"):
        amp = 2.0 if change == "amplitude" else 1.0
        base = model.baseline + (0.0 if change == "amplitude" else np.array([0.4, -0.24]))
        v_new = np.max(np.abs(doubled.yd if change == "amplitude" else orbit.yd))
        for k in range(6):
            run = model.runner()
            before = [run.step(dt) for _ in range(int(round((1 + k / 6) * period / dt)))]
            if change == "amplitude":
                run.amplitude = 2.0
            else:
                run.baseline = base
            after = [run.step(dt) for _ in range(int(round(0.7 * period / dt)))]
            yd = np.array([s.yd for s in before[-1:] + after])
            dv = np.max(np.linalg.norm(np.diff(yd, axis=0), axis=1))
            worst["ratio"] = max(worst["ratio"], dv / max(dv_old, dv_new))
            for key, frac in (("end", 0.5), ("later", 0.55)):
                late = [s for s in after if s.t - before[-1].t >= frac * period - 1e-9]
                for s in late:
                    y, v = model.steady_state(s.phase, amplitude=amp, baseline=base)
                    off = max(np.max(np.abs(s.y - y)) / amp, np.max(np.abs(s.yd - v)) / v_new)
                    worst[key] = max(worst[key], off)
    assert worst["ratio"] <= 1.3
    assert worst["end"] <= 0.015
    assert worst["later"] <= 0.001
    assert worst["ratio"] > 1.15 and worst["end"] > 0.01  # the old claim did not hold here

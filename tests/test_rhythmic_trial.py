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

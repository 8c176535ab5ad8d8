"""Associative skill memory: expectation, z-scores, failure detection, force feedback."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import dmpkit as dk
from dmpkit.errors import InvalidInputError, ModelFormatError
from dmpkit.memory import SkillMemory

RATE = 1000.0  # Hz
DURATION = 1.0
T = np.arange(0.0, DURATION + 0.5 / RATE, 1.0 / RATE)
ALPHA = 4.605170185988091
PHASE = np.exp(-ALPHA * T / DURATION)
SIGNALS = ("fx", "fy", "fz")


def smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def nominal(rng):
    """A wiping execution: press down (fz up to ~10 N), wipe (friction in fx, fy), lift.

    Executions differ by their force level (+-5 %), timing (+-5 ms), the wiping pattern's
    amplitude, and white sensor noise of 0.15 N.
    """
    shift = rng.normal(0.0, 0.005)
    gain = 1.0 + rng.normal(0.0, 0.05)
    tt = T - shift
    contact = smoothstep((tt - 0.15) / 0.12) * (1 - smoothstep((tt - 0.8) / 0.12))
    fz = gain * 10.0 * contact * (1 + 0.05 * np.sin(2 * np.pi * 3 * tt))
    wipe = 1.0 + rng.normal(0.0, 0.05)
    fx = 0.3 * fz * np.sin(2 * np.pi * 2 * tt) * wipe
    fy = 0.3 * fz * np.cos(2 * np.pi * 2 * tt) * wipe
    return np.stack([fx, fy, fz], 1) + rng.normal(0.0, 0.15, (T.size, 3))


@pytest.fixture(scope="module")
def memory():
    rng = np.random.default_rng(2013)
    runs = [nominal(rng) for _ in range(20)]
    return SkillMemory(SIGNALS, n_basis=40, alpha_phase=ALPHA).fit([PHASE] * 20, runs)


def inject(trace, kind, onset):
    out = trace.copy()
    k = int(round(onset * RATE))
    if kind == "drop":  # contact lost: every force reads zero (plus sensor noise)
        out[k:] = np.random.default_rng(k).normal(0.0, 0.15, out[k:].shape)
    else:  # a collision: +8 N on fz for 15 ms
        out[k : k + 15, 2] += 8.0
    return out


def test_expectation_tracks_the_mean_execution(memory):
    rng = np.random.default_rng(7)
    runs = np.array([nominal(rng) for _ in range(200)])
    err = np.abs(memory.mean(PHASE) - runs.mean(0))
    assert err.max() < 0.4  # N, against a 10 N signal
    ratio = memory.std(PHASE)[200:800] / runs.std(0)[200:800]  # in contact
    assert 0.5 < np.median(ratio) < 1.5


@pytest.mark.parametrize("kind", ["drop", "spike"])
def test_failure_detected_within_20_ms_without_false_alarms(memory, kind):
    rng = np.random.default_rng(99)
    held_out = [nominal(rng) for _ in range(100)]
    for run in held_out:  # no false alarm on 100 nominal executions
        assert memory.detect(T, PHASE, run) is None
    delays = []
    for j, run in enumerate(held_out[:30]):
        onset = 0.3 + 0.45 * j / 30  # during contact
        event = memory.detect(T, PHASE, inject(run, kind, onset))
        assert event is not None
        assert onset - 1e-9 <= event.t <= onset + 0.020
        assert event.onset >= onset - 1e-9
        delays.append(event.t - onset)
        if kind == "spike":
            assert event.signal == "fz" and event.z > 0
    assert max(delays) <= 0.020


def test_online_monitor_agrees_with_detect(memory):
    rng = np.random.default_rng(5)
    run = inject(nominal(rng), "drop", 0.5)
    mon = memory.monitor()
    first = None
    for t, x, f in zip(T, PHASE, run, strict=True):
        event = mon.update(t, x, f)
        if event is not None and first is None:
            first = event
    offline = memory.detect(T, PHASE, run)
    assert (first.t, first.signal, first.onset) == (offline.t, offline.signal, offline.onset)
    assert first.z == pytest.approx(offline.z, rel=1e-12)
    assert mon.failed and mon.events[0] is first
    mon.reset()
    assert not mon.failed


def test_expected_wrench_feeds_force_feedback(memory):
    """ForceFeedback(expected=memory) uses F_des = mu(x): no reaction to the nominal force."""
    t = np.linspace(0, DURATION, 200)
    dmp = dk.DMP(10).fit(dk.Trajectory(t, np.outer(t, [0.3, 0.1, -0.2])))
    fb = dk.ForceFeedback(1.0, 0.01, expected=memory)
    run = dmp.runner(couplings=[fb])
    ref = dmp.runner()
    for _ in range(100):
        s = run.step(0.005, force=memory.mean(run.state.phase))
        r = ref.step(0.005)
    np.testing.assert_allclose(s.y, r.y, atol=1e-12)
    # a memory of more signals: select the wrench
    wrench = memory.select(["fz", "fx"])
    np.testing.assert_array_equal(wrench.mean(0.3), memory.mean(0.3)[[2, 0]])


def test_round_trip_and_bad_input(memory):
    back = SkillMemory.from_dict(memory.to_dict())
    np.testing.assert_array_equal(back.std(PHASE), memory.std(PHASE))
    assert back.signals == SIGNALS
    bad = memory.to_dict()
    bad["mean_weights"] = bad["mean_weights"][:-1]
    with pytest.raises(ModelFormatError, match="mean_weights"):
        SkillMemory.from_dict(bad)
    with pytest.raises(InvalidInputError, match=r"signals\[0\]"):
        SkillMemory(SIGNALS).fit([PHASE], [np.zeros((T.size, 2))])
    with pytest.raises(InvalidInputError, match="readings"):
        memory.zscore(0.5, [1.0, 2.0])
    with pytest.raises(InvalidInputError, match="threshold"):
        memory.monitor(threshold=-1)
    with pytest.raises(InvalidInputError, match="not fitted"):
        SkillMemory(2).mean(0.5)
    with pytest.raises(InvalidInputError, match="phases"):
        SkillMemory(1).fit([np.array([0.5, 1.5])], [np.zeros(2)])


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-5, 5), min_size=4, max_size=4), st.floats(0.01, 3.0))
def test_zscore_is_affine_invariant(offsets, scale):
    """Shifting and scaling every execution's signals shifts and scales mu and sigma alike:
    the z-score of a transformed reading is unchanged."""
    rng = np.random.default_rng(0)
    x = np.exp(-3.0 * np.linspace(0, 1, 300))
    runs = [
        np.outer(np.sin(4 * x), [1, 2, 3, 4]) + 0.1 * rng.standard_normal((300, 4))
        for _ in range(5)
    ]
    a = SkillMemory(4, 12, 3.0).fit([x] * 5, runs)
    b = SkillMemory(4, 12, 3.0).fit([x] * 5, [scale * r + offsets for r in runs])
    probe = runs[0] + 0.3
    np.testing.assert_allclose(
        b.zscore(x, scale * probe + offsets), a.zscore(x, probe), rtol=1e-3, atol=1e-3
    )


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_phase_time_or_reading_is_refused_not_ignored(memory, bad):
    """A NaN phase gives NaN z-scores, which never exceed the threshold: detection would be
    switched off silently. Every entry point refuses it, naming the argument."""
    mon = memory.monitor(threshold=5.0, consecutive=3)
    for i in range(3):  # a valid far-out sample alarms (the check below is not vacuous)
        event = mon.update(0.001 * i, 0.5, [100.0, 2.0, 3.0])
    assert event is not None
    mon.reset()
    with pytest.raises(InvalidInputError, match="phase"):
        mon.update(0.0, bad, [100.0, 2.0, 3.0])
    with pytest.raises(InvalidInputError, match=r"\bt\b"):
        mon.update(bad, 0.5, [100.0, 2.0, 3.0])
    with pytest.raises(InvalidInputError, match="readings"):
        mon.update(0.0, 0.5, [bad, 2.0, 3.0])
    for method in (memory.mean, memory.std):
        with pytest.raises(InvalidInputError, match="phase"):
            method(bad)
        with pytest.raises(InvalidInputError, match="phase"):
            method(np.array([0.5, bad]))
    with pytest.raises(InvalidInputError, match="phase"):
        memory.zscore(bad, [1.0, 2.0, 3.0])
    with pytest.raises(InvalidInputError, match="readings"):
        memory.zscore(0.5, [1.0, bad, 3.0])


def test_detect_names_the_argument_whose_length_is_wrong(memory):
    t, phase = np.arange(5.0), np.full(5, 0.5)
    with pytest.raises(InvalidInputError, match="readings"):
        memory.detect(t, phase, np.zeros((4, 3)))
    with pytest.raises(InvalidInputError, match="readings"):
        memory.detect(t, phase, np.zeros((5, 2)))
    with pytest.raises(InvalidInputError, match="phase"):
        memory.detect(t, np.full(4, 0.5), np.zeros((5, 3)))
    assert memory.detect(t, phase, memory.mean(phase)) is None


@pytest.mark.parametrize("bad", [0.0, -0.2, 1.5])
def test_a_phase_outside_the_unit_interval_is_refused(memory, bad):
    """A DMP's phase lies in (0, 1]: outside it the basis is extrapolated (at 0 and below,
    the normalized features divide by the phase), so the expectation would be made up."""
    assert np.all(np.isfinite(memory.mean(np.array([1.0, 0.5, 1e-6]))))
    for call in (
        lambda: memory.mean(bad),
        lambda: memory.std(np.array([0.5, bad])),
        lambda: memory.zscore(bad, [1.0, 2.0, 3.0]),
        lambda: memory.detect(np.arange(3.0), np.array([0.9, 0.5, bad]), np.zeros((3, 3))),
        lambda: memory.monitor().update(0.0, bad, [1.0, 2.0, 3.0]),
    ):
        with pytest.raises(InvalidInputError, match=r"phase must lie in \(0, 1\]"):
            call()

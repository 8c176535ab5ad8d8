import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import dmpkit as dk
from dmpkit.trajectory import differentiate, local_cubic


def test_derivatives_of_smooth_signal_on_nonuniform_grid():
    rng = np.random.default_rng(0)
    t = np.sort(np.concatenate([[0.0, 2.0], rng.uniform(0, 2, 998)]))
    y = np.stack([np.sin(3 * t), t**3], axis=1)
    traj = dk.Trajectory(t, y)
    yd_true = np.stack([3 * np.cos(3 * t), 3 * t**2], axis=1)
    ydd_true = np.stack([-9 * np.sin(3 * t), 6 * t], axis=1)
    assert np.max(np.abs(traj.yd - yd_true)) < 1e-5
    assert np.max(np.abs(traj.ydd - ydd_true)) < 1e-2
    assert np.allclose(traj.start_velocity, yd_true[0], atol=1e-5)


def test_wider_window_reduces_noise_in_velocity():
    rng = np.random.default_rng(1)
    t = np.linspace(0, 1, 2000)
    y = np.sin(2 * np.pi * t)[:, None] + 1e-4 * rng.standard_normal((2000, 1))
    true = 2 * np.pi * np.cos(2 * np.pi * t)[:, None]
    narrow = np.std(dk.Trajectory(t, y).yd - true)
    wide = np.std(dk.Trajectory(t, y, window=31).yd - true)
    assert wide < narrow / 5


def test_given_derivatives_are_kept():
    t = np.linspace(0, 1, 10)
    y = t[:, None] ** 2
    yd = np.full_like(y, 7.0)
    traj = dk.Trajectory(t, y, yd=yd)
    assert np.array_equal(traj.yd, yd)
    assert traj.ydd.shape == y.shape


def test_resample_nonuniform_recording_to_uniform_grid():
    rng = np.random.default_rng(2)
    t = np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0, 1, 300)]))
    y = np.stack([np.cos(2 * t), np.sin(t)], axis=1)
    r = dk.Trajectory(t, y).resample(500)
    assert r.is_uniform and r.n_samples == 500
    assert np.max(np.abs(r.y - np.stack([np.cos(2 * r.t), np.sin(r.t)], axis=1))) < 1e-6
    r2 = dk.Trajectory(t, y).resample(dt=0.01)
    assert np.allclose(np.diff(r2.t), 0.01)


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"t": [0, 1], "y": [[0], [1]]}, "at least 3"),
        ({"t": [0, 1, 1], "y": [[0], [1], [2]]}, "strictly increasing"),
        ({"t": [0, 2, 1], "y": [[0], [1], [2]]}, "strictly increasing"),
        ({"t": [0, 1, 2], "y": [[0], [np.nan], [2]]}, "NaN"),
        ({"t": [0, 1, np.inf], "y": [[0], [1], [2]]}, "NaN or infinite"),
        ({"t": [0, 1, 2], "y": [[0], [1]]}, "samples"),
        ({"t": [[0, 1, 2]], "y": [[0], [1], [2]]}, "dimension"),
        ({"t": [0, 1, 2], "y": [[0], [1], [2]], "yd": [[0], [1]]}, "yd must have the shape"),
        ({"t": [0, 1, 2], "y": "abc"}, "numeric"),
    ],
)
def test_invalid_trajectories_name_the_argument(kwargs, word):
    with pytest.raises(dk.InvalidInputError, match=word):
        dk.Trajectory(**kwargs)


@settings(max_examples=40, deadline=None)
@given(
    st.integers(min_value=4, max_value=60),
    st.integers(min_value=1, max_value=4),
    st.floats(min_value=1e-3, max_value=1e3),
)
def test_derivatives_are_exact_for_cubics(n, dims, scale):
    t = np.linspace(0, scale, n)
    coef = np.arange(1, dims + 1, dtype=float)
    y = np.outer((t / scale) ** 3, coef)
    yd, ydd = differentiate(t, y)
    assert np.allclose(yd, np.outer(3 * t**2 / scale**3, coef), rtol=1e-6, atol=1e-8 / scale)
    assert np.allclose(ydd, np.outer(6 * t / scale**3, coef), rtol=1e-5, atol=1e-6 / scale**2)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(min_value=4, max_value=80),
    st.integers(min_value=1, max_value=3),
    st.floats(min_value=1e-3, max_value=1e3),
    st.integers(min_value=0, max_value=2**31 - 1),
)
def test_local_cubic_reproduces_cubics_on_any_grid(n, dims, scale, seed):
    rng = np.random.default_rng(seed)
    t = scale * np.sort(rng.uniform(0, 1, n))
    t = t[np.concatenate([[True], np.diff(t) > 1e-6 * scale])]  # strictly increasing
    if t.size < 4:
        return
    coef = rng.standard_normal((4, dims))
    cubic = lambda s: np.stack([np.polyval(coef[:, k], s / scale) for k in range(dims)], 1)  # noqa: E731
    x = np.linspace(t[0], t[-1], 37)
    assert np.allclose(
        local_cubic(t, cubic(t), x), cubic(x), rtol=0, atol=1e-7 * np.abs(coef).sum()
    )
    assert np.allclose(
        local_cubic(t, cubic(t), t), cubic(t), rtol=0, atol=1e-12 * np.abs(coef).sum()
    )


def test_local_cubic_error_falls_with_the_fourth_power_of_the_sample_time():
    errors = []
    for n in (50, 100, 200):
        t = np.linspace(0, 1, n)  # a non-uniform grid: every step jittered by up to 30 %
        t[1:-1] += 0.3 / (n - 1) * np.random.default_rng(n).uniform(-1, 1, n - 2)
        x = np.linspace(0, 1, 1001)
        errors.append(
            np.max(np.abs(local_cubic(t, np.sin(5 * t)[:, None], x)[:, 0] - np.sin(5 * x)))
        )
    assert errors[1] < errors[0] / 10 and errors[2] < errors[1] / 10, errors  # 16 for h^4


def test_local_cubic_with_three_samples_is_the_parabola():
    t = np.array([0.0, 0.3, 1.0])
    y = (t**2 - t + 2)[:, None]
    x = np.linspace(0, 1, 11)
    assert np.allclose(local_cubic(t, y, x)[:, 0], x**2 - x + 2, atol=1e-14)


def test_a_window_beyond_the_recording_or_below_a_cubic_is_refused():
    # a window of more samples than the recording was cut to T: one cubic through the whole
    # movement, velocities 27 % off at the start, without a word
    t = np.linspace(0.0, 1.5, 200)
    y = np.stack([np.sin(2 * t), t**2], 1)
    for bad in (1000, 201, 3, 2):
        with pytest.raises(dk.InvalidInputError, match="window"):
            dk.Trajectory(t, y, window=bad)
    exact = dk.Trajectory(t, y, window=4).yd[0]
    assert abs(exact[0] - 2.0) < 1e-3  # d/dt sin(2t) at 0
    assert abs(dk.Trajectory(t, y, window=200).yd[0, 0] - 2.0) > 0.1  # allowed: T itself
    short = dk.Trajectory(t[:3], y[:3])  # the default fits a short recording
    assert short.yd.shape == (3, 2)
    assert dk.Trajectory(t[:3], y[:3], window=3).yd.shape == (3, 2)


@pytest.mark.parametrize("bad", ["a", np.nan, np.inf, None, 1e301])
def test_shifted_needs_a_finite_start_time(bad):
    traj = dk.Trajectory(np.linspace(0.0, 1.0, 10), np.linspace(0.0, 1.0, 10))
    with pytest.raises(dk.InvalidInputError, match="t0"):
        traj.shifted(bad)
    assert traj.shifted(2.0).t[0] == 2.0

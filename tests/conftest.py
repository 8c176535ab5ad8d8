import numpy as np
import pytest

import dmpkit as dk


def minimum_jerk(t, start, goal):
    s = (t - t[0]) / (t[-1] - t[0])
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5
    return start + np.outer(shape, np.asarray(goal) - np.asarray(start))


def smooth_positions(t, duration=1.5, dims=3):
    """Minimum jerk plus a sum of sines at times ``t`` in ``[0, duration]``: (T, dims)."""
    s = t / duration
    bump = np.sin(np.pi * s) ** 2  # zero value and slope at both ends
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5
    y = np.outer(shape, np.linspace(0.4, -0.2, dims))
    y += 0.08 * bump[:, None] * np.sin(np.outer(2 * np.pi * s, np.arange(1, dims + 1)) + 0.3)
    return y


def smooth_demo(n=1000, duration=1.5, dims=3):
    """Minimum jerk plus a sum of sines: a smooth 3-D reach that starts and ends at rest."""
    t = np.linspace(0.0, duration, n)
    return dk.Trajectory(t, smooth_positions(t, duration, dims))


@pytest.fixture
def demo():
    return smooth_demo()


def relative_error(a, b, extent):
    return float(np.max(np.linalg.norm(np.asarray(a) - np.asarray(b), axis=-1)) / extent)


# CI runs the property tests with a fixed seed so that a green main stays green; locally they
# explore new examples every run (raise HYPOTHESIS_PROFILE=thorough for a longer search).
import os  # noqa: E402

from hypothesis import settings  # noqa: E402

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("thorough", max_examples=2000)
settings.load_profile(
    os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "default")
)

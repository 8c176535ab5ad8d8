import numpy as np
import pytest
import scipy.linalg
from conftest import smooth_demo
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

import dmpkit as dk
from dmpkit.dynamics import (
    linear_map,
    polynomial_input_matrices,
    response_table,
    rollout_response,
    transition,
)


@pytest.mark.parametrize(("k", "d"), [(156.25, 25.0), (100.0, 5.0), (10.0, 30.0)])
def test_transition_matches_matrix_exponential(k, d):
    a = np.array([[0.0, 1.0], [-k, -d]])
    theta = np.array([0.0, 1e-9, 0.013, 0.5, 3.0])
    phi = transition(k, d, theta)
    for th, p in zip(theta, phi, strict=True):
        assert np.allclose(p, scipy.linalg.expm(a * th), rtol=1e-12, atol=1e-14)
    assert np.all(np.isfinite(transition(k, d, np.array([1e6]))))


def test_polynomial_input_matrices_integrate_a_ramp_exactly():
    a = np.array([[0.0, 1.0], [-4.0, -1.0]])
    b = np.array([0.0, 1.0])
    h = 0.3
    phi, gamma = polynomial_input_matrices(a, b, h, 3)
    for p in range(4):
        sol = solve_ivp(
            lambda th, s, p=p: a @ s + b * (th / h) ** p, (0, h), [0.0, 0.0], rtol=1e-12, atol=1e-14
        )
        assert np.allclose(gamma[:, p], sol.y[:, -1], atol=1e-11)
    assert np.allclose(phi, scipy.linalg.expm(a * h))


@pytest.mark.parametrize("column", [0, 17, 49, 50])
def test_response_table_matches_a_tight_ode_solution(column):
    k, d = 156.25, 25.0
    tab = response_table(k, d, 50, -np.log(0.01))
    alpha = tab.basis.phase.alpha

    def rhs(th, s):
        x = np.exp(-alpha * th)
        u = x if column == 50 else tab.basis.features(x)[column]
        return [s[1], -k * s[0] - d * s[1] + u]

    theta = np.linspace(0, 10, 401)
    sol = solve_ivp(
        rhs, (0, 10), [0, 0], t_eval=theta, rtol=1e-12, atol=1e-16, method="DOP853", max_step=2e-3
    )
    got = tab.sample(theta)
    for q in (0, 1):
        scale = np.max(np.abs(sol.y[q]))
        assert np.max(np.abs(got[:, q, column] - sol.y[q])) < 2e-6 * scale


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from([(156.25, 25.0, 50), (100.0, 5.0, 20), (10.0, 30.0, 8)]),
    st.floats(min_value=0.05, max_value=20.0),
    st.integers(min_value=1, max_value=400),
    st.floats(min_value=0.1, max_value=12.0),
    st.integers(min_value=1, max_value=12),
    st.integers(min_value=0, max_value=2**31 - 1),
)
def test_direct_rollout_equals_the_linear_map_product(gains, duration, n, reach, m, seed):
    """The map-free rollout (combine the table with the coefficients, then interpolate) is the
    map product to rounding on any grid, also past the table's end (closed-form tail)."""
    k, d, n_basis = gains
    tab = response_table(k, d, n_basis, -np.log(0.01))
    rng = np.random.default_rng(seed)
    t = np.sort(rng.random(n)) * reach * duration  # theta up to `reach`, beyond theta_end too
    coef = rng.normal(size=(n_basis + 4, m)) * np.exp(rng.uniform(-3, 3, size=m))
    lmap = linear_map(tab, t, duration)
    want = (lmap @ coef).reshape(3, n, m)
    # the two orders round differently, by at most a few eps times the sum of the magnitudes
    # of the terms (|map| @ |coef|): the result alone can be far smaller (deep in the tail a
    # column of 1e-10 differed by 4.9e-23, 4.4e-13 of itself)
    terms = (np.abs(lmap) @ np.abs(coef)).reshape(3, n, m)
    got = rollout_response(tab, t, duration, coef)
    assert got.shape == (3, n, m)
    for q in range(3):
        scale = np.max(terms[q], axis=0)  # per column
        assert np.all(np.abs(got[q] - want[q]) <= 1e-13 * scale + 1e-300)


@pytest.mark.parametrize("formulation", ["pastor", "ijspeert"])
def test_rollout_on_fresh_grids_equals_the_cached_map(formulation):
    """A single rollout on a grid never seen (a new duration, an explicit t) agrees to rounding
    with the linear map of that grid (what a batch rollout, or a grid used again, uses)."""
    dmp = dk.DMP(30, formulation).fit(smooth_demo())
    batch = 20  # 20 x 3 columns: the batch goes through the (cached) linear map
    for duration, dt, end in [(1.5, None, None), (1.234567, 0.0013, 2.5), (0.7, 0.002, 9.0)]:
        one = dmp.rollout(duration=duration, dt=dt, end_time=end)  # new grid: its map, built
        twice = dmp.rollout(duration=duration, dt=dt, end_time=end)  # used again: cached
        for q in ("y", "yd", "ydd"):  # the first rollout on a grid is no different
            np.testing.assert_array_equal(getattr(one, q), getattr(twice, q))
        many = dmp.rollout(
            duration=duration, dt=dt, end_time=end, weights=np.repeat(dmp.weights[None], batch, 0)
        )
        again = dmp.rollout(duration=duration, t=one.t)  # explicit t: the map-free path
        for got in (one, twice, again):
            for q in ("y", "yd", "ydd"):
                want = getattr(many, q)[7]
                assert np.max(np.abs(getattr(got, q) - want)) <= 1e-13 * np.max(np.abs(want))


_FIRST_AND_SECOND = """
import numpy as np
import dmpkit as dk
from dmpkit.learning import ViaPoint

t = np.linspace(0.0, 1.0, 101)
y = np.stack([np.sin(2 * t), t**2 - 0.5 * t], axis=1)
d = dk.DMP(n_basis=10).fit(dk.Trajectory(t, y))
a, b = d.rollout(), d.rollout()
w = d.weights + 0.1 * np.arange(11.0)[:, None, None]  # 11 x 2 columns
c, e = d.rollout(weights=w, duration=1.3), d.rollout(weights=w, duration=1.3)
task = ViaPoint()
theta = task.initial + 0.01 * np.arange(task.initial.size)
first, second = task(theta), task(theta)
batch = np.stack([theta, task.initial])
costs1, costs2 = task.costs(batch), task.costs(batch)
bad = [name for name, u, v in [
    ("y", a.y, b.y), ("yd", a.yd, b.yd), ("ydd", a.ydd, b.ydd), ("batch y", c.y, e.y),
    ("batch ydd", c.ydd, e.ydd), ("cost", first, second), ("batched costs", costs1, costs2),
] if not np.array_equal(u, v)]
print("differ:", bad, np.max(np.abs(a.y - b.y)), repr(first), repr(second))
"""


def test_first_rollout_in_a_fresh_process_equals_the_second():
    """Nothing cached yet (response table, linear maps): the first rollout on a grid and the
    first ViaPoint cost are bit for bit the later ones. They used to take a map-free path on
    the first call (2-3e-16 apart), so a search through worker processes, whose copies roll
    out for the first time, agreed with a serial one only when the serial one ran first."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    src = str(Path(dk.__file__).resolve().parent.parent)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([src, os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run(
        [sys.executable, "-c", _FIRST_AND_SECOND], capture_output=True, text=True, env=env
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("differ: [] "), out.stdout

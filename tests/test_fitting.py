"""Least squares in trajectory space: the quadrature, the ridge operator, grid independence."""

import warnings

import numpy as np
import pytest
from conftest import relative_error, smooth_demo, smooth_positions
from hypothesis import given, settings
from hypothesis import strategies as st

import dmpkit as dk
from dmpkit import fitting, regression
from dmpkit.dynamics import response_table


@pytest.mark.parametrize("n_basis", [1, 10, 50])
def test_quadrature_integrates_piecewise_cubics_exactly(n_basis):
    nodes, weights = fitting.quadrature(response_table(156.25, 25.0, n_basis, 4.605170185988091))
    assert np.all(np.diff(nodes) > 0) and 0 < nodes[0] and nodes[-1] < 1
    assert weights.sum() == pytest.approx(1.0, abs=1e-14)
    for k in range(4):  # exact for cubics, so for sin an error of order panel^4
        assert weights @ nodes**k == pytest.approx(1.0 / (k + 1), abs=1e-14)
    assert weights @ np.sin(7 * nodes) == pytest.approx((1 - np.cos(7)) / 7, abs=1e-8)


@settings(max_examples=40, deadline=None)
@given(
    st.integers(min_value=2, max_value=12),
    st.integers(min_value=0, max_value=2**31 - 1),
    st.sampled_from([0.0, 1e-10, 1e-3, 1.0]),
)
def test_ridge_operator_solves_the_weighted_ridge_problem(k, seed, regularization):
    rng = np.random.default_rng(seed)
    design = rng.standard_normal((3 * k + 5, k))
    weights = rng.uniform(0.1, 2.0, design.shape[0])
    target = rng.standard_normal((design.shape[0], 2))
    prior = rng.standard_normal((k, 2))
    solve, prior_map = regression.ridge_operator(design, weights, regularization)
    gram = design.T @ (weights[:, None] * design)
    expected = regression.ridge_normal(
        gram, design.T @ (weights[:, None] * target), regularization, prior
    )
    assert np.allclose(
        solve @ target + prior_map @ prior, expected, atol=1e-9 * np.linalg.cond(gram)
    )


def _jittered(duration, n, seed):
    t = np.linspace(0, duration, n)
    t[1:-1] += 0.4 * duration / (n - 1) * np.random.default_rng(seed).uniform(-1, 1, n - 2)
    return t


@pytest.mark.parametrize("formulation", ["pastor", "ijspeert", "final_velocity"])
def test_fit_does_not_depend_on_the_time_grid(formulation):
    reference = smooth_demo(1000)
    duration = reference.duration
    grids = [
        np.linspace(0, duration, 1000),
        _jittered(duration, 1500, 1),
        duration * np.linspace(0, 1, 2000) ** 2,  # dense at the start, sparse at the end
    ]
    weights = []
    for t in grids:
        demo = dk.Trajectory(t, smooth_positions(t, duration))
        dmp = dk.DMP(50, formulation).fit(demo)
        weights.append(dmp.weights)
        out = dmp.rollout(t=reference.t)
        assert relative_error(out.y, reference.y, reference.extent) <= 1e-4
    scale = np.max(np.abs(weights[0]))
    for w in weights[1:]:
        assert np.max(np.abs(w - weights[0])) <= 1e-2 * scale


def test_every_demonstration_counts_the_same_however_densely_it_was_sampled():
    slow = smooth_demo(100)  # 66 Hz
    t = np.linspace(0, slow.duration, 3000)  # 2 kHz
    s = t / slow.duration
    other = smooth_demo(3000).y + 0.05 * np.sin(np.pi * s)[:, None] ** 2 * [1.0, -1.0, 0.5]
    dense = dk.Trajectory(t, other)
    dmp = dk.DMP(30).fit([slow, dense])
    err_slow = relative_error(dmp.rollout(t=slow.t).y, slow.y, slow.extent)
    err_dense = relative_error(dmp.rollout(t=dense.t).y, dense.y, dense.extent)
    assert err_slow > 0.01  # the two movements differ: the joint fit lies between them
    assert 0.8 < err_slow / err_dense < 1.25


def test_fit_operator_is_cached_per_hyperparameters():
    a = dk.DMP(20)._trajectory_fit()
    assert dk.DMP(20)._trajectory_fit() is a
    assert dk.DMP(20, regularization=1e-6)._trajectory_fit() is not a
    assert dk.DMP(21)._trajectory_fit().solve.shape == (
        21,
        fitting.quadrature(dk.DMP(21).table, dk.DMP(21).settle_weight)[0].size,
    )


@settings(max_examples=120, deadline=None)
@given(
    st.integers(min_value=3, max_value=50),
    st.integers(min_value=1, max_value=3),
    st.floats(min_value=-12, max_value=3),
    st.floats(min_value=-150, max_value=150),
    st.integers(min_value=1, max_value=30),
    st.sampled_from(["pastor", "ijspeert", "final_velocity"]),
    st.integers(min_value=0, max_value=2**31 - 1),
)
def test_any_valid_recording_fits_to_finite_weights_or_fails_clearly(
    n, dims, log_step, log_size, n_basis, formulation, seed
):
    rng = np.random.default_rng(seed)
    t = np.cumsum(10.0 ** (log_step + rng.uniform(-3, 3, n)))  # steps over six decades
    y = 10.0**log_size * rng.standard_normal((n, dims))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", dk.DmpkitWarning)
            warnings.simplefilter("error", RuntimeWarning)  # no overflow, no 0/0 on the way
            dmp = dk.DMP(n_basis, formulation).fit(dk.Trajectory(t, y))
            out = dmp.rollout(dt=dmp.duration / 10)
    except dk.InvalidInputError:
        return
    assert np.all(np.isfinite(dmp.weights)) and np.all(np.isfinite(out.y))

import warnings

import numpy as np
import pytest
from conftest import relative_error, smooth_demo
from hypothesis import given, settings
from hypothesis import strategies as st

import dmpkit as dk


@pytest.mark.parametrize("formulation", ["pastor", "ijspeert"])
@pytest.mark.parametrize("method", ["trajectory", "ridge"])
def test_reproduces_smooth_demonstration(demo, formulation, method):
    dmp = dk.DMP(50, formulation, method=method).fit(demo)
    out = dmp.rollout()
    assert np.array_equal(out.t, demo.t - demo.t[0]) or np.allclose(out.t, demo.t, atol=1e-12)
    assert relative_error(out.y, demo.y, demo.extent) <= 1e-3


def test_sum_of_sines_reproduction():
    t = np.linspace(0, 2.0, 1000)
    y = np.stack([np.sin(2 * t) + 0.3 * np.sin(5 * t), np.cos(3 * t) - 0.2 * np.sin(7 * t)], 1)
    demo = dk.Trajectory(t, y)
    # a recording cut while moving: exact on [0, 1] without the settling interval
    out = dk.DMP(50, settle_weight=0).fit(demo).rollout()
    assert relative_error(out.y, y, demo.extent) <= 1e-3
    # with it (the default) the end is traded for staying near the goal afterwards
    out = dk.DMP(50).fit(demo).rollout()
    assert relative_error(out.y, y, demo.extent) <= 2e-3


def test_lwr_is_a_coarser_approximation_but_close(demo):
    out = dk.DMP(50, method="lwr").fit(demo).rollout()
    assert relative_error(out.y, demo.y, demo.extent) <= 2e-2


def test_error_falls_as_n_basis_grows():
    t = np.linspace(0, 2.0, 1000)
    y = np.stack([np.sin(4 * t) * np.exp(-t), np.cos(6 * t) * t], 1)
    demo = dk.Trajectory(t, y)
    errs = [
        relative_error(dk.DMP(n, settle_weight=0).fit(demo).rollout().y, y, demo.extent)
        for n in (5, 10, 20, 40, 80)
    ]
    assert all(b < a for a, b in zip(errs, errs[1:], strict=False)), errs


def test_accuracy_does_not_depend_on_dt(demo):
    dmp = dk.DMP(50).fit(demo)
    ref = dmp.rollout(dt=0.001)
    coarse = dmp.rollout(dt=0.05)
    fine_err = relative_error(ref.y, _interp(demo, ref.t), demo.extent)
    coarse_err = relative_error(coarse.y, _interp(demo, coarse.t), demo.extent)
    assert coarse_err <= 1.5 * fine_err + 1e-12
    # the coarse samples are the fine rollout's samples at the same times
    idx = np.round(coarse.t / 0.001).astype(int)
    assert np.max(np.abs(coarse.y - ref.y[idx])) < 1e-9 * demo.extent


def _interp(demo, t):
    return np.stack([np.interp(t, demo.t, demo.y[:, k]) for k in range(demo.n_dims)], axis=1)


@pytest.mark.parametrize("factor", [0.1, 0.5, 2.0, 10.0, 12.0, 15.0])
def test_accuracy_does_not_depend_on_duration(demo, factor):
    dmp = dk.DMP(50).fit(demo)
    base_err = relative_error(dmp.rollout().y, demo.y, demo.extent)
    out = dmp.rollout(duration=factor * dmp.duration, dt=factor * dmp.dt)
    assert out.n_samples == demo.n_samples
    err = relative_error(out.y, demo.y, demo.extent)
    assert err <= 1.5 * base_err
    # velocities scale with 1 / factor
    assert np.allclose(out.yd * factor, dmp.rollout().yd, atol=1e-9 * demo.extent / dmp.duration)


@pytest.mark.parametrize("formulation", ["pastor", "ijspeert"])
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_random_bounded_weights_reach_new_goal(formulation, seed):
    rng = np.random.default_rng(seed)
    dmp = dk.DMP(20, formulation).fit(smooth_demo(200))
    start = rng.uniform(-1, 1, 3)
    goal = rng.uniform(-1, 1, 3)
    weights = rng.uniform(-1, 1, (20, 3))
    out = dmp.rollout(start=start, goal=goal, weights=weights, end_time=4 * dmp.duration)
    extent = max(np.max(np.ptp(out.y, axis=0)), 1e-9)
    assert np.all(np.isfinite(out.y))
    assert np.max(np.abs(out.y[-1] - goal)) < 1e-3 * extent
    assert np.allclose(out.y[0], start)


def test_pastor_is_translation_invariant(demo):
    dmp = dk.DMP(50).fit(demo)
    shift = np.array([0.3, -1.0, 2.0])
    a = dmp.rollout()
    b = dmp.rollout(start=dmp.start + shift, goal=dmp.goal + shift)
    assert np.allclose(b.y - shift, a.y, atol=1e-12 * 10)
    assert np.allclose(b.yd, a.yd, atol=1e-10)


def test_new_start_and_goal_are_reached(demo):
    dmp = dk.DMP(50).fit(demo)
    goal = dmp.goal + np.array([0.2, 0.1, -0.3])
    out = dmp.rollout(start=[0.1, 0.1, 0.1], goal=goal, end_time=3 * dmp.duration)
    assert np.allclose(out.y[0], [0.1, 0.1, 0.1])
    assert np.max(np.abs(out.y[-1] - goal)) < 1e-3 * demo.extent


def loop_demo():
    t = np.linspace(0, 2, 600)
    s = t / 2
    y = np.stack([np.sin(2 * np.pi * s) * 0.3, (1 - np.cos(2 * np.pi * s)) * 0.2], 1)
    return dk.Trajectory(t, y)


def test_loop_returning_to_start_reproduces_with_pastor():
    demo = loop_demo()  # ends moving: exact on [0, 1] without the settling interval
    out = dk.DMP(50, settle_weight=0).fit(demo).rollout()
    assert relative_error(out.y, demo.y, demo.extent) <= 1e-3


def test_loop_with_ijspeert_warns_and_stays_at_start():
    demo = loop_demo()
    with pytest.warns(dk.DmpkitWarning, match="g - y0"):
        dmp = dk.DMP(50, "ijspeert").fit(demo)
    assert np.all(dmp.weights == 0.0)
    out = dmp.rollout()
    assert np.all(np.isfinite(out.y))
    assert relative_error(out.y, demo.y, demo.extent) > 0.1  # it cannot draw the loop
    # g == y0: the forcing is zero; started at rest the system stays at its start
    rest = dmp.rollout(start_velocity=[0.0, 0.0])
    assert np.max(np.abs(rest.y - demo.y[0])) < 1e-12


def test_several_demonstrations_with_different_grids_fit_jointly(demo):
    fast = demo.resample(400).shifted(0)
    slow = dk.Trajectory(demo.t * 2.0, demo.y)
    dmp = dk.DMP(50).fit([fast, slow])
    assert dmp.duration == pytest.approx(0.5 * (demo.duration + 2 * demo.duration))
    for d in (fast, slow):
        out = dmp.rollout(duration=d.duration, t=d.t - d.t[0])
        assert relative_error(out.y, d.y, d.extent) <= 1e-3


def test_batch_rollout_equals_single_rollouts(demo):
    dmp = dk.DMP(30).fit(demo)
    rng = np.random.default_rng(3)
    w = dmp.weights + 0.01 * rng.standard_normal((5, 30, 3))
    goals = dmp.goal + 0.1 * rng.standard_normal((5, 3))
    batch = dmp.rollout(weights=w, goal=goals)
    assert batch.y.shape == (5, demo.n_samples, 3)
    for k in range(5):
        one = dmp.rollout(weights=w[k], goal=goals[k])
        assert np.allclose(batch.y[k], one.y, atol=1e-12)
        assert np.allclose(batch.ydd[k], one.ydd, atol=1e-8)
    grid = dmp.rollout(weights=w[:, None], goal=goals[None, :])
    assert grid.y.shape == (5, 5, demo.n_samples, 3)


def test_rollout_is_consistent_with_its_derivatives(demo):
    out = dk.DMP(50).fit(demo).rollout(dt=1e-4)
    yd_num = np.gradient(out.y, out.t, axis=0)
    ydd_num = np.gradient(out.yd, out.t, axis=0)
    assert np.max(np.abs(yd_num - out.yd)[1:-1]) < 1e-3 * np.max(np.abs(out.yd))
    assert np.max(np.abs(ydd_num - out.ydd)[1:-1]) < 1e-2 * np.max(np.abs(out.ydd))


def test_weights_are_settable_and_validated(demo):
    dmp = dk.DMP(10).fit(demo)
    w = np.zeros((10, 3))
    dmp.weights = w
    assert np.array_equal(dmp.weights, w)
    with pytest.raises(dk.InvalidInputError, match="weights"):
        dmp.weights = np.zeros((9, 3))
    with pytest.raises(dk.InvalidInputError, match="weights"):
        dmp.weights = np.full((10, 3), np.nan)


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"n_basis": 0}, "n_basis"),
        ({"n_basis": 2.5}, "n_basis"),
        ({"formulation": "foo"}, "formulation"),
        ({"alpha": -1.0}, "alpha"),
        ({"alpha_phase": 0.0}, "alpha_phase"),
        ({"alpha_phase": 1000.0}, "alpha_phase"),  # the basis centres would underflow
        ({"alpha_phase": 2.2e-311}, "alpha_phase"),  # a subnormal: the table would be endless
        ({"alpha": 3e307}, "alpha"),  # alpha * beta would overflow
        ({"beta": 1e7}, "beta"),
        ({"alpha_goal": float("inf")}, "alpha_goal"),
        ({"regularization": float("nan")}, "regularization"),
        ({"method": "magic"}, "method"),
    ],
)
def test_bad_hyperparameters(kwargs, word):
    with pytest.raises(dk.InvalidInputError, match=word):
        dk.DMP(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"goal": [1.0, 2.0]}, "goal"),
        ({"start": [np.nan, 0, 0]}, "start"),
        ({"duration": 0.0}, "duration"),
        ({"duration": -1.0}, "duration"),
        ({"dt": 0.0}, "dt"),
        ({"dt": -0.01}, "dt"),
        ({"weights": np.zeros((4, 3))}, "weights"),
        ({"start_velocity": [0, 0]}, "start_velocity"),
        ({"t": [0.0, 0.2, 0.1]}, "t"),
    ],
)
def test_bad_rollout_arguments(demo, kwargs, word):
    dmp = dk.DMP(10).fit(demo)
    with pytest.raises(dk.InvalidInputError, match=word):
        dmp.rollout(**kwargs)


def test_fit_rejects_bad_demonstrations(demo):
    with pytest.raises(dk.InvalidInputError, match="dimensions"):
        dk.DMP(10).fit([demo, dk.Trajectory(demo.t, demo.y[:, :2])])
    with pytest.raises(dk.InvalidInputError, match="Trajectory"):
        dk.DMP(10).fit(np.zeros((10, 2)))
    with pytest.raises(dk.InvalidInputError, match="empty"):
        dk.DMP(10).fit([])
    with pytest.raises(dk.InvalidInputError, match="does not move"):
        dk.DMP(10).fit(dk.Trajectory(demo.t, np.ones_like(demo.y)))
    with pytest.raises(dk.InvalidInputError, match="not fitted"):
        dk.DMP(10).rollout()


def test_no_warning_for_ordinary_ijspeert_fit(demo):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dk.DMP(20, "ijspeert").fit(demo)


def test_trajectory_method_is_robust_to_measurement_noise(demo):
    level = 1e-3  # Gaussian noise of 0.1 % of the extent on every coordinate
    errors = {"trajectory": [], "ridge": []}
    for seed in range(5):
        rng = np.random.default_rng(seed)
        noisy = demo.y + level * demo.extent * rng.standard_normal(demo.y.shape)
        for method, found in errors.items():
            dmp = dk.DMP(50, method=method).fit(dk.Trajectory(demo.t, noisy))
            found.append(relative_error(dmp.rollout().y, demo.y, demo.extent))
    trajectory, ridge = np.median(errors["trajectory"]), np.median(errors["ridge"])
    # fitting positions (and the start velocity with them) needs no derivative of the noisy
    # recording: the error stays at a few times the noise, which the first and last samples
    # (start and goal) carry anyway
    assert trajectory < 4 * level
    assert trajectory < 0.2 * ridge


def test_start_velocity_is_fitted_with_the_weights():
    t = np.linspace(0.0, 1.0, 500)
    y = np.stack([np.sin(2 * t), 0.5 * t + t**3], axis=1)  # starts moving: y'(0) = (2, 0.5)
    for formulation in ("pastor", "ijspeert"):  # ends moving too: no settling interval
        dmp = dk.DMP(50, formulation, settle_weight=0).fit(dk.Trajectory(t, y))
        # it absorbs a little of the approximation error near the start (measured 0.4 %)
        assert np.allclose(dmp.start_velocity, [2.0, 0.5], rtol=1e-2)
        assert relative_error(dmp.rollout().y, y, 1.0) < 2e-5
    several = dk.DMP(50, settle_weight=0).fit([dk.Trajectory(t, y), dk.Trajectory(2 * t, y)])
    assert np.allclose(several.start_velocity, [1.5, 0.375], rtol=1e-2)  # the mean of y'(0)


def test_a_pickled_dmp_carries_no_grid_caches_and_rolls_out_the_same_bits(demo):
    import pickle

    dmp = dk.DMP(30).fit(demo)
    single = dmp.rollout()
    batch_w = dmp.weights + 0.01 * np.random.default_rng(1).normal(size=(20, 30, 3))
    batch = dmp.rollout(weights=batch_w)  # 60 columns: the grid's map, now cached
    bare = len(pickle.dumps(dk.DMP(30).fit(demo)))
    text = pickle.dumps(dmp)
    assert len(text) <= bare + 100  # the map (3000 x 34 floats) and the plan stay behind
    copy = pickle.loads(text)
    for got, want in ((copy.rollout(), single), (copy.rollout(weights=batch_w), batch)):
        for a, b in ((got.y, want.y), (got.yd, want.yd), (got.ydd, want.ydd)):
            assert np.array_equal(a, b)
    # a batch member and the single rollout of its weights: the two paths agree to rounding
    one = dmp.rollout(weights=batch_w[3])
    np.testing.assert_allclose(batch.y[3], one.y, rtol=0, atol=1e-12)
    assert not np.shares_memory(one.y, batch.y)

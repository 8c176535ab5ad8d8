"""Defects from a new user's trial of the policy search: a batched cost that raises is
retried and reported like a per-vector one (resumable bit for bit), the progress line numbers
updates as the results and the plot do, and DMPSearchSpace checks goal_sigma's length and
bounds the sampled durations from above."""

import io
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpkit.errors import InvalidInputError
from dmpkit.learning import (
    CMAES,
    PIBB,
    DMPSearchSpace,
    EvaluationError,
    PoWER,
    ViaPoint,
    optimize,
    optimizer_from_state,
)

TASK = ViaPoint()

MAKERS = {
    "power": lambda seed: PoWER(TASK.initial, 1.0, 10, decay=0.9, seed=seed),
    "pibb": lambda seed: PIBB(TASK.initial, 1.0, 10, decay=0.9, seed=seed),
    "cmaes": lambda seed: CMAES(TASK.initial, 1.0, 10, decay=0.9, seed=seed, mu=2),
}


class BatchFailAt:
    """The task's batched cost, raising on the calls numbered in ``fail`` (from 1)."""

    def __init__(self, *fail):
        self.fail, self.calls = set(fail), 0

    def __call__(self, samples):
        self.calls += 1
        if self.calls in self.fail:
            raise RuntimeError("simulation crashed")
        return TASK.costs(samples)


# -- 1. a batched cost that raises ------------------------------------------------------------


def test_batched_cost_that_always_raises_is_an_evaluation_error_with_a_state():
    def boom(samples):
        raise RuntimeError("boom")

    opt = MAKERS["pibb"](0)
    with pytest.raises(EvaluationError, match="update 0: the batched cost of samples 0-9 and "
                       "the mean failed 1 times.*RuntimeError: boom") as info:  # fmt: skip
        optimize(opt, boom, 5, batched=True, retries=0)
    err = info.value
    assert sorted(err.failures) == [-1, *range(10)]  # every row of the call lost its cost
    assert all(isinstance(e, RuntimeError) for e in err.failures.values())
    assert isinstance(err.__cause__, RuntimeError)
    assert err.state["n_updates"] == 0 and err.retried == []


@pytest.mark.parametrize("method", sorted(MAKERS))
def test_batched_failure_state_resumes_the_same_search(method):
    """One call per update: call 3 is update 2 (numbered from 0), after 2 updates done."""
    make = MAKERS[method]
    with pytest.raises(EvaluationError, match="update 2: the batched cost") as info:
        optimize(make(0), BatchFailAt(3), 5, batched=True, retries=0)
    state = json.loads(json.dumps(info.value.state))  # what a file would give back
    assert state["n_updates"] == 2 and len(state["history"]) == 2
    resumed = optimize(optimizer_from_state(state), TASK.costs, 3, batched=True)
    reference = optimize(make(0), TASK.costs, 5, batched=True)
    assert resumed.optimizer.n_updates == 5
    np.testing.assert_array_equal(resumed.mean, reference.mean)
    np.testing.assert_array_equal(resumed.costs, reference.costs)
    np.testing.assert_array_equal(resumed.mean_curve, reference.mean_curve)


def test_batched_cost_is_retried_and_the_retries_are_recorded():
    # calls 2 and 3 fail: update 1 succeeds at its 3rd attempt (retries=2)
    result = optimize(MAKERS["pibb"](0), BatchFailAt(2, 3), 4, batched=True, retries=2)
    reference = optimize(MAKERS["pibb"](0), TASK.costs, 4, batched=True)
    assert [(r.update, r.sample, r.attempt) for r in result.retried] == [(1, None, 1),
                                                                         (1, None, 2)]  # fmt: skip
    assert all("RuntimeError: simulation crashed" in r.error for r in result.retried)
    np.testing.assert_array_equal(result.mean, reference.mean)  # a retried cost is the real one
    np.testing.assert_array_equal(result.mean_curve, reference.mean_curve)
    # rows evaluated, the failed calls' included: 4 updates of 11, 2 more calls, final mean
    assert result.n_evaluations == 4 * 11 + 2 * 11 + 1
    # one failure too many: reported, with the retries so far and the state before update 1
    with pytest.raises(EvaluationError, match="update 1: .* failed 2 times") as info:
        optimize(MAKERS["pibb"](0), BatchFailAt(2, 3), 4, batched=True, retries=1)
    assert [(r.update, r.attempt) for r in info.value.retried] == [(1, 1)]
    assert info.value.state["n_updates"] == 1


def test_batched_final_mean_failure_has_the_finished_state():
    with pytest.raises(EvaluationError, match="final mean .after 2 updates") as info:
        optimize(MAKERS["pibb"](0), BatchFailAt(3), 2, batched=True, retries=0)
    assert list(info.value.failures) == [-1] and info.value.state["n_updates"] == 2
    done = optimizer_from_state(info.value.state)
    reference = optimize(MAKERS["pibb"](0), TASK.costs, 2, batched=True)
    np.testing.assert_array_equal(done.mean, reference.mean)


def test_batched_bad_cost_is_not_retried():
    calls = []

    def nan_cost(samples):
        calls.append(1)
        return np.full(len(samples), np.nan)

    with pytest.raises(InvalidInputError):
        optimize(MAKERS["pibb"](0), nan_cost, 2, batched=True, retries=2)
    assert len(calls) == 1  # a bug, not bad luck: at once


# -- 2. progress numbering --------------------------------------------------------------------


def _lines(**kwargs):
    stream = io.StringIO()
    result = optimize(MAKERS["pibb"](0), TASK.costs, 4, batched=True, progress=stream, **kwargs)
    return result, stream.getvalue().splitlines()


def test_best_sample_progress_lines_number_updates_from_0_like_costs_and_the_plot():
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    result, lines = _lines(evaluate_mean=False)
    assert len(lines) == 4
    for u, line in enumerate(lines):  # update u: costs[u], the u-th of 0 .. U - 1
        assert f"{u + 1}/4 update {u}: best sample's cost {result.costs[u].min():.3g}" in line
    line = result.plot()
    x, y = line.get_lines()[-1].get_data()
    # the plot draws update u's best sample at x = u: the number on the progress line
    np.testing.assert_array_equal(x, np.arange(4))
    np.testing.assert_array_equal(y, result.costs.min(axis=1))


def test_mean_progress_lines_show_the_mean_curve_at_the_plotted_x():
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    result, lines = _lines()
    for n, line in enumerate(lines, start=1):  # update n's mean: mean_curve[n], drawn at n
        assert line.endswith(f"update {n}: mean's cost {result.mean_curve[n]:.3g}")
    x, y = result.plot().get_lines()[-1].get_data()
    np.testing.assert_array_equal(x, np.arange(5))
    np.testing.assert_array_equal(y, result.mean_curve)


# -- 3. DMPSearchSpace ------------------------------------------------------------------------


def test_goal_sigma_of_the_wrong_length_names_it_and_the_length():
    for bad in ([0.1, 0.1, 0.1], [0.1], np.ones(5)):
        with pytest.raises(InvalidInputError, match=r"goal_sigma must be one number or 2"):
            DMPSearchSpace(TASK.dmp, goal=True, goal_sigma=bad)
    with pytest.raises(InvalidInputError, match="goal_sigma"):
        DMPSearchSpace(TASK.dmp, goal=True, goal_sigma=[[0.1, 0.1]])
    with pytest.raises(InvalidInputError, match="goal_sigma must be positive"):
        DMPSearchSpace(TASK.dmp, goal=True, goal_sigma=[0.1, 0.0])
    space = DMPSearchSpace(TASK.dmp, goal=True, goal_sigma=[0.1, 0.2])
    np.testing.assert_array_equal(space.sigma[-2:], [0.1, 0.2])
    np.testing.assert_array_equal(DMPSearchSpace(TASK.dmp, goal=True, goal_sigma=0.3).sigma[-2:],
                                  [0.3, 0.3])  # fmt: skip


def test_max_duration_default_and_validation():
    space = DMPSearchSpace(TASK.dmp, duration=True)
    assert space.max_duration == 10.0 * TASK.dmp.duration
    assert DMPSearchSpace(TASK.dmp, duration=True, max_duration=1.5).max_duration == 1.5
    # the search starts at the DMP's duration (1 s): the ceiling must lie above it
    for ceiling in (1.0, 0.5, 0.01):
        with pytest.raises(InvalidInputError, match="max_duration must be above the DMP's"):
            DMPSearchSpace(TASK.dmp, duration=True, max_duration=ceiling)
    for bad in (0.0, -1.0, np.inf, np.nan, "2"):
        with pytest.raises(InvalidInputError, match="max_duration"):
            DMPSearchSpace(TASK.dmp, duration=True, max_duration=bad)
    with pytest.raises(InvalidInputError, match="max_duration.*duration=True"):
        DMPSearchSpace(TASK.dmp, max_duration=5.0)
    with pytest.raises(InvalidInputError, match="max_duration.*search_duration=True"):
        ViaPoint(max_duration=5.0)
    assert ViaPoint(search_duration=True, max_duration=3.0).space.max_duration == 3.0


def test_a_huge_sampled_duration_is_clipped_and_rolls_out():
    task = ViaPoint(search_duration=True)
    theta = task.initial
    theta[-1] = 1e9  # was: InvalidInputError (too many samples) from space.rollout
    _, _, tau = task.space.split(theta)
    assert tau[0] == task.space.max_duration == 10.0
    traj = task.space.rollout(theta)
    assert traj.t[-1] == pytest.approx(10.0, rel=1e-12)
    assert np.isfinite(task.costs(theta[None])).all()


@settings(max_examples=40, deadline=None)
@given(
    st.floats(1.01, 100.0),
    st.lists(st.floats(-1e12, 1e12, allow_nan=False), min_size=1, max_size=6),
)
def test_sampled_durations_lie_within_both_bounds(ceiling, taus):
    space = DMPSearchSpace(TASK.dmp, duration=True, max_duration=ceiling)
    samples = np.tile(space.initial, (len(taus), 1))
    samples[:, -1] = taus
    _, _, durations = space.split(samples)
    assert np.all((space.min_duration <= durations) & (durations <= ceiling))
    inside = (np.asarray(taus) >= space.min_duration) & (np.asarray(taus) <= ceiling)
    np.testing.assert_array_equal(durations[inside], np.asarray(taus)[inside])  # untouched


def test_search_with_a_huge_duration_proposal_runs_through():
    """A per-vector cost through space.rollout: a sample of 1e9 s used to raise mid-search."""
    task = ViaPoint(search_duration=True)
    sigma = task.sigma
    sigma[-1] = 1e9  # proposals of ~1e9 s, far above the ceiling
    result = optimize(PIBB(task.initial, sigma, 4, seed=0), lambda th: float(
        task.space.rollout(th).t[-1]), 2, retries=0)  # fmt: skip
    assert np.all(result.costs <= task.space.max_duration + 1e-9)
    assert np.all(result.costs >= task.space.min_duration - 1e-12)

"""Policy improvement: PoWER, PI-BB, CMA-ES on dmpbbo's via-point task; executors, retries,
saved and resumed searches, bad input."""

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpkit.errors import InvalidInputError, ModelFormatError
from dmpkit.learning import (
    CMAES,
    PIBB,
    EvaluationError,
    PoWER,
    ViaPoint,
    load_optimizer,
    optimize,
    optimizer_from_state,
)

TASK = ViaPoint()

#: settings that solve the via-point task (documented in docs/policy.md)
MAKERS = {
    "power": lambda seed: PoWER(TASK.initial, 1.0, 10, decay=0.9, seed=seed),
    "pibb": lambda seed: PIBB(TASK.initial, 1.0, 10, decay=0.9, seed=seed),
    "cmaes": lambda seed: CMAES(TASK.initial, 1.0, 10, decay=0.9, seed=seed, options={"CMA_mu": 2}),
}


@pytest.mark.parametrize("method", sorted(MAKERS))
def test_via_point_solved_within_100_updates_reproducibly(method):
    start = TASK.distance(TASK.initial)
    assert start > 0.5
    result = optimize(MAKERS[method](3), TASK.costs, 100, batched=True)
    assert TASK.distance(result.mean) < 1e-3
    assert result.costs.shape == (100, 10)
    # what remains is mostly the acceleration cost of passing the via-point (the squared
    # distance is below 1e-6): 2.6e-4 to 1.8e-3 of the first cost over seeds 3-5
    assert result.mean_costs[-1] < 2.5e-3 * result.mean_costs[0]
    again = optimize(MAKERS[method](3), TASK.costs, 100, batched=True)
    np.testing.assert_array_equal(again.mean, result.mean)  # same seed: the same search
    other = optimize(MAKERS[method](4), TASK.costs, 100, batched=True)
    assert not np.array_equal(other.mean, result.mean)
    assert TASK.distance(other.mean) < 1e-3


def test_batched_and_per_vector_costs_agree():
    samples = MAKERS["pibb"](0).ask()
    per = np.array([TASK(s) for s in samples])
    np.testing.assert_allclose(TASK.costs(samples), per, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("method", sorted(MAKERS))
def test_saved_state_resumes_the_same_search(tmp_path, method):
    full = optimize(MAKERS[method](7), TASK.costs, 30, batched=True)
    path = tmp_path / "state.json"
    optimize(MAKERS[method](7), TASK.costs, 15, batched=True, state_path=path)
    resumed = load_optimizer(path)
    assert resumed.n_updates == 15
    rest = optimize(resumed, TASK.costs, 15, batched=True)
    np.testing.assert_array_equal(rest.mean, full.mean)
    # the curve survives the resume, bit for bit (a rollout no longer depends on whether it
    # is the first on its grid: that was what made a test run alone differ, by ~1e-16)
    np.testing.assert_array_equal(rest.costs, full.costs)
    np.testing.assert_array_equal(rest.mean_curve, full.mean_curve)


def test_state_rejects_other_json():
    with pytest.raises(ModelFormatError, match="search state"):
        optimizer_from_state({"format": "dmpkit.dmp"})
    state = MAKERS["pibb"](0).state_dict()
    state["method"] = "magic"
    with pytest.raises(ModelFormatError, match="magic"):
        optimizer_from_state(state)


class Flaky:
    """The task's cost, raising on the first attempt of every sample whose first parameter
    lies in a band (about a third of them), as a crashing simulation would."""

    def __init__(self, folder, always=False):
        self.folder, self.always = str(folder), always

    def __call__(self, theta):
        key = f"{theta[0]:.17g}"
        mark = os.path.join(self.folder, key)
        if (theta[0] * 1e6) % 3 < 1:
            if self.always or not os.path.exists(mark):
                open(mark, "w").close()
                raise RuntimeError("simulation crashed")
        return TASK(theta)


class Slow:
    """The task's cost, sleeping 2 s on the first evaluation of sample 0 of update 0."""

    def __init__(self, folder, theta):
        self.mark, self.theta = os.path.join(str(folder), "slow"), np.array(theta)

    def __call__(self, theta):
        if np.array_equal(theta, self.theta) and not os.path.exists(self.mark):
            open(self.mark, "w").close()
            time.sleep(2.0)
        return TASK(theta)


@pytest.fixture(scope="module")
def pool():
    with ProcessPoolExecutor(2) as ex:
        yield ex


def test_process_pool_gives_exactly_the_serial_result(pool, tmp_path):
    serial = optimize(MAKERS["pibb"](11), TASK, 8)
    parallel = optimize(MAKERS["pibb"](11), TASK, 8, executor=pool)
    np.testing.assert_array_equal(parallel.mean, serial.mean)
    np.testing.assert_array_equal(parallel.costs, serial.costs)
    assert parallel.retried == [] and parallel.n_evaluations == 8 * 11 + 1  # + the final mean


def test_process_pool_equals_the_serial_search_whatever_ran_before(pool):
    """A task never rolled out before goes to the workers first (each evaluation unpickles a
    fresh copy, so every rollout there is the first on its grid), then runs serially. The
    first rollout on a grid used to take another path (equal to rounding, ~1e-16), so the
    order of the two searches decided whether they agreed bit for bit."""
    task = ViaPoint()
    parallel = optimize(PIBB(task.initial, 1.0, 10, decay=0.9, seed=3), task, 5, executor=pool)
    serial = optimize(PIBB(task.initial, 1.0, 10, decay=0.9, seed=3), task, 5)
    np.testing.assert_array_equal(parallel.costs, serial.costs)
    np.testing.assert_array_equal(parallel.mean_curve, serial.mean_curve)
    np.testing.assert_array_equal(parallel.mean, serial.mean)


class FailAt:
    """The task's cost, raising on its ``n``-th call (counted in this process)."""

    def __init__(self, n):
        self.n, self.calls = n, 0

    def __call__(self, theta):
        self.calls += 1
        if self.calls == self.n:
            raise RuntimeError("simulation crashed")
        return TASK(theta)


def _makers_with_cma():
    makers = dict(MAKERS)
    try:
        import cma  # noqa: F401
    except ImportError:
        return makers
    makers["cmaes-cma"] = lambda seed: CMAES(
        TASK.initial, 1.0, 10, decay=0.9, seed=seed, mu=2, backend="cma"
    )
    return makers


MAKERS_ALL = _makers_with_cma()


@pytest.mark.parametrize("method", sorted(MAKERS_ALL))
def test_evaluation_error_state_resumes_the_same_search(method):
    """optimize documents: the error's state is the one before the failed update, and a
    resumed optimizer runs ``n_updates`` more updates. 11 evaluations per update (10 samples
    and the mean), so call 25 fails in update 2 (numbered from 0), after 2 updates done:
    resuming for 3 more gives the 5-update search, bit for bit."""
    make = MAKERS_ALL[method]
    with pytest.raises(EvaluationError, match="update 2: sample 2") as info:
        optimize(make(0), FailAt(25), 5, retries=0)
    state = info.value.state
    assert state["n_updates"] == 2 and len(state["history"]) == 2
    state = json.loads(json.dumps(state))  # what a file would give back
    resumed = optimize(optimizer_from_state(state), TASK, 3)
    reference = optimize(make(0), TASK, 5)
    assert resumed.optimizer.n_updates == 5 == reference.optimizer.n_updates
    assert resumed.costs.shape == (5, 10)
    np.testing.assert_array_equal(resumed.mean, reference.mean)
    np.testing.assert_array_equal(resumed.costs, reference.costs)
    np.testing.assert_array_equal(resumed.mean_curve, reference.mean_curve)
    assert resumed.n_evaluations == 3 * 11 + 1


def test_a_failed_final_mean_is_reported_with_the_finished_state():
    # 2 updates: 22 evaluations, then the final mean's (call 23) fails
    with pytest.raises(EvaluationError, match="final mean .after 2 updates") as info:
        optimize(MAKERS["pibb"](0), FailAt(23), 2, retries=0)
    assert info.value.state["n_updates"] == 2 and list(info.value.failures) == [-1]
    done = optimizer_from_state(info.value.state)
    np.testing.assert_array_equal(done.mean, optimize(MAKERS["pibb"](0), TASK, 2).mean)


def test_failed_rollouts_are_retried_and_reported(pool, tmp_path):
    serial = optimize(MAKERS["power"](5), TASK, 6)
    flaky = optimize(MAKERS["power"](5), Flaky(tmp_path), 6, executor=pool)
    assert flaky.retried, "some evaluations failed once"
    assert all(r.attempt == 1 and "simulation crashed" in r.error for r in flaky.retried)
    np.testing.assert_array_equal(flaky.mean, serial.mean)  # a retried cost is the real one
    assert flaky.n_evaluations == 6 * 11 + 1 + len(flaky.retried)
    # the same in-process
    (tmp_path / "b").mkdir()
    inproc = optimize(MAKERS["power"](5), Flaky(tmp_path / "b"), 6)
    assert len(inproc.retried) == len(flaky.retried)
    np.testing.assert_array_equal(inproc.mean, serial.mean)


def test_rollouts_failing_every_retry_are_reported_not_dropped(pool, tmp_path):
    opt = MAKERS["pibb"](5)
    with pytest.raises(EvaluationError, match="failed 3 times") as info:
        optimize(opt, Flaky(tmp_path, always=True), 3, executor=pool, retries=2)
    err = info.value
    assert err.failures and all(isinstance(e, RuntimeError) for e in err.failures.values())
    for k in err.failures:  # tried 3 times: two retries recorded, then reported
        assert [r.attempt for r in err.retried if r.sample == k] == [1, 2]
    assert err.state["n_updates"] == opt.n_updates  # resumable from before the failed update


def test_timed_out_rollout_is_retried(pool, tmp_path):
    opt = MAKERS["pibb"](2)
    first = PIBB(TASK.initial, 1.0, 10, decay=0.9, seed=2).ask()[0]
    result = optimize(opt, Slow(tmp_path, first), 2, executor=pool, timeout=0.5)
    assert [(r.update, r.sample) for r in result.retried] == [(0, 0)]
    assert "TimeoutError" in result.retried[0].error
    np.testing.assert_array_equal(result.mean, optimize(MAKERS["pibb"](2), TASK, 2).mean)


def test_bad_input():
    with pytest.raises(InvalidInputError, match="sample 2"):
        optimize(
            MAKERS["pibb"](0),
            lambda s: np.where(np.arange(len(s)) == 2, np.nan, 1.0),
            1,
            batched=True,
        )
    with pytest.raises(InvalidInputError, match="shape"):
        optimize(MAKERS["pibb"](0), lambda s: np.ones(3), 1, batched=True)
    with pytest.raises(InvalidInputError, match="sample 0"):
        optimize(MAKERS["power"](0), lambda th: float("nan"), 1)
    with pytest.raises(InvalidInputError, match="one number"):
        optimize(MAKERS["power"](0), lambda th: [1.0, 2.0], 1)
    with pytest.raises(InvalidInputError, match="sigma"):
        PIBB(TASK.initial, -0.1)
    with pytest.raises(InvalidInputError, match="sigma"):
        PoWER(TASK.initial, np.r_[np.ones(19), 0.0])
    with pytest.raises(InvalidInputError, match="shape"):
        PIBB(TASK.initial, np.ones(3))
    with pytest.raises(InvalidInputError, match="decay"):
        PIBB(TASK.initial, 1.0, decay=1.5)
    with pytest.raises(InvalidInputError, match="n_samples"):
        CMAES(TASK.initial, 1.0, 1)
    with pytest.raises(InvalidInputError, match="batched"):
        optimize(MAKERS["pibb"](0), TASK.costs, 1, batched=True, executor=object())


def test_learning_curve_figure(tmp_path):
    pytest.importorskip("matplotlib")
    from dmpkit.learning import plot_learning_curve
    from dmpkit.plotting import require_matplotlib

    plt = require_matplotlib()
    results = {m: optimize(MAKERS[m](0), TASK.costs, 40, batched=True) for m in MAKERS}
    results["pibb"].plot(tmp_path / "one.png")
    size = (tmp_path / "one.png").stat().st_size
    assert size > 1000
    # an existing file is kept unless the caller says to replace it
    with pytest.raises(InvalidInputError, match="exists; pass overwrite=True"):
        results["cmaes"].plot(tmp_path / "one.png")
    assert (tmp_path / "one.png").stat().st_size == size
    with pytest.raises(InvalidInputError, match="folder"):
        results["cmaes"].plot(tmp_path)
    results["cmaes"].plot(tmp_path / "one.png", overwrite=True)
    assert (tmp_path / "one.png").read_bytes() != b"" and plt.get_fignums() == []
    fig, ax = plt.subplots()
    for name, r in results.items():
        plot_learning_curve(r, ax=ax, label=name)
    assert len(ax.get_legend().get_texts()) == 3
    plt.close(fig)


def test_learning_curve_ends_at_the_final_mean_on_integer_ticks():
    pytest.importorskip("matplotlib")
    from dmpkit.learning import plot_learning_curve
    from dmpkit.plotting import require_matplotlib

    plt = require_matplotlib()
    result = optimize(MAKERS["pibb"](0), TASK.costs, 3, batched=True)
    ax = plot_learning_curve(result, label="PI-BB")
    line = ax.get_lines()[-1]
    np.testing.assert_array_equal(line.get_xdata(), [0, 1, 2, 3])  # updates done
    np.testing.assert_array_equal(line.get_ydata(), result.mean_curve)
    assert line.get_ydata()[-1] == TASK.costs(result.mean[None])[0]  # the final mean
    assert line.get_label() == "PI-BB: mean"
    ax.figure.canvas.draw()
    ticks = [t for t in ax.get_xticks() if ax.get_xlim()[0] <= t <= ax.get_xlim()[1]]
    assert ticks and all(float(t).is_integer() for t in ticks)  # 3 updates: 0.5 steps before
    plt.close(ax.figure)
    no_mean = optimize(MAKERS["pibb"](0), TASK.costs, 3, batched=True, evaluate_mean=False)
    ax = plot_learning_curve(no_mean)
    line = ax.get_lines()[-1]
    assert line.get_label() == "PIBB: best sample"
    np.testing.assert_array_equal(line.get_ydata(), no_mean.costs.min(axis=1))
    plt.close(ax.figure)


# -- saving over an existing file ------------------------------------------------------------


def test_state_path_refuses_to_overwrite_another_file(tmp_path):
    path = tmp_path / "notes.json"
    path.write_text('{"mine": 1}\n')
    with pytest.raises(InvalidInputError, match="notes.json.*overwrite=True"):
        optimize(MAKERS["pibb"](0), TASK.costs, 2, batched=True, state_path=path)
    assert path.read_text() == '{"mine": 1}\n'  # untouched, and no update ran
    other = tmp_path / "other.json"  # another search's state is refused as well
    optimize(MAKERS["pibb"](1), TASK.costs, 2, batched=True, state_path=other)
    before = other.read_bytes()
    with pytest.raises(InvalidInputError, match="other.json"):
        optimize(MAKERS["pibb"](2), TASK.costs, 2, batched=True, state_path=other)
    with pytest.raises(InvalidInputError, match="other.json"):
        MAKERS["power"](1).save(other)
    assert other.read_bytes() == before
    optimize(MAKERS["pibb"](0), TASK.costs, 2, batched=True, state_path=path, overwrite=True)
    assert load_optimizer(path).n_updates == 2
    MAKERS["power"](1).save(other, overwrite=True)
    assert load_optimizer(other).method == "power"


def test_state_checkpoints_touch_no_other_file(tmp_path):
    # the checkpoint goes through a temporary file of a unique hidden name
    (tmp_path / "search.json.tmp").write_text("my notes")
    optimize(MAKERS["pibb"](0), TASK.costs, 3, batched=True, state_path=tmp_path / "search.json")
    assert (tmp_path / "search.json.tmp").read_text() == "my notes"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["search.json", "search.json.tmp"]


@pytest.mark.parametrize("method", sorted(MAKERS))
def test_resuming_into_the_same_file_is_allowed(tmp_path, method):
    """The file holds an earlier state of this search: replacing it loses nothing."""
    path = tmp_path / "state.json"
    optimize(MAKERS[method](7), TASK.costs, 4, batched=True, state_path=path)
    resumed = optimize(load_optimizer(path), TASK.costs, 3, batched=True, state_path=path)
    assert load_optimizer(path).n_updates == 7 == resumed.optimizer.n_updates
    # but a search that went elsewhere from the same seed is not this one's continuation
    stale = MAKERS[method](7)
    optimize(stale, lambda s: TASK.costs(s) + 1.0, 5, batched=True)
    with pytest.raises(InvalidInputError, match="state.json"):
        stale.save(path)


# -- progress bar ----------------------------------------------------------------------------


def test_progress_bar_written_to_a_stream():
    """Line n shows the cost of the mean after n updates; the last one the final mean's."""
    import io

    stream = io.StringIO()
    result = optimize(MAKERS["pibb"](0), TASK.costs, 5, batched=True, progress=stream)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 5  # not a terminal: one line per update
    assert lines[0].startswith("[") and "1/5 update 1: mean's cost" in lines[0]
    assert "5/5 update 5" in lines[-1] and "#" * 24 in lines[-1]
    final = TASK.costs(result.mean[None])[0]
    assert result.final_mean_cost == final
    for n, line in enumerate(lines, start=1):
        assert line.endswith(f"update {n}: mean's cost {result.mean_curve[n]:.3g}")
    assert lines[-1].endswith(f"{final:.3g}")
    stream = io.StringIO()  # without the mean: each update's best sample, said so
    result = optimize(MAKERS["pibb"](0), TASK.costs, 2, batched=True, progress=stream,
                      evaluate_mean=False)  # fmt: skip
    last = stream.getvalue().splitlines()[-1]
    # numbered from 0 like costs and the plot: the last of 2 updates is update 1
    assert last.endswith(f"update 1: best sample's cost {result.costs[1].min():.3g}")
    assert np.isnan(result.final_mean_cost) and result.n_evaluations == 20


def test_progress_bar_redraws_one_line_on_a_terminal_and_is_off_by_default(capsys):
    import io

    class Tty(io.StringIO):
        def isatty(self):
            return True

    stream = Tty()
    optimize(MAKERS["pibb"](0), TASK.costs, 3, batched=True, progress=stream)
    text = stream.getvalue()
    assert text.count("\r") == 3 and text.endswith("\n") and text.count("\n") == 1
    stopped = Tty()  # stopped early by the callback: the line is still ended
    optimize(MAKERS["pibb"](0), TASK.costs, 9, batched=True, progress=stopped,
             callback=lambda opt, u: u == 1)  # fmt: skip
    assert stopped.getvalue().count("\r") == 2 and stopped.getvalue().endswith("\n")
    optimize(MAKERS["pibb"](0), TASK.costs, 3, batched=True)
    assert capsys.readouterr().err == ""
    with pytest.raises(InvalidInputError, match="progress"):
        optimize(MAKERS["pibb"](0), TASK.costs, 1, batched=True, progress="yes")


# -- goals and durations ---------------------------------------------------------------------


def make_goal_task():
    return ViaPoint(target_goal=(1.2, 0.8), search_goal=True)


@pytest.mark.parametrize("method", sorted(MAKERS))
def test_goal_search_reaches_a_target_the_weights_alone_cannot(method):
    cls = {"power": PoWER, "pibb": PIBB, "cmaes": CMAES}[method]
    extra = {"mu": 2} if method == "cmaes" else {}
    moving = make_goal_task()
    fixed = ViaPoint(target_goal=(1.2, 0.8))  # same cost, goal not searched
    assert moving.space.n_params == 22 and fixed.space.n_params == 20
    assert moving.end_error(moving.initial) > 0.25
    a = optimize(cls(moving.initial, moving.sigma, 10, decay=0.9, seed=1, **extra),
                 moving.costs, 100, batched=True)  # fmt: skip
    b = optimize(cls(fixed.initial, fixed.sigma, 10, decay=0.9, seed=1, **extra),
                 fixed.costs, 100, batched=True)  # fmt: skip
    assert moving.end_error(a.mean) < 1e-3 and moving.distance(a.mean) < 1e-3
    assert fixed.end_error(b.mean) > 0.1  # the weights alone leave the end far off
    assert np.linalg.norm(a.mean[-2:] - [1, 1]) > 0.2  # the goal moved
    # the learned vector runs as one movement with its own goal
    traj = moving.space.rollout(a.mean)
    np.testing.assert_allclose(traj.y[-1], moving.rollouts(a.mean[None]).y[0, -1], atol=1e-9)


def test_duration_search_finds_the_optimal_time():
    """Time price w_t tau against lambda mean|y''|^2 ~ tau^-4: optimum tau* = (4 lambda A /
    w_t)^(1/5) (A at tau_0 = 1 for the final weights)."""
    lam, wt = 1e-5, 0.05
    task = ViaPoint(acceleration_weight=lam, time_weight=wt, search_duration=True,
                    duration_sigma=0.2)  # fmt: skip
    for cls, extra in ((PIBB, {}), (CMAES, {"mu": 2})):
        r = optimize(cls(task.initial, task.sigma, 10, decay=0.95, seed=1, **extra),
                     task.costs, 100, batched=True)  # fmt: skip
        acc = np.mean(np.sum(task.rollouts(r.mean[None]).ydd ** 2, axis=-1))
        tau_star = (4 * lam * acc / wt) ** 0.2
        assert r.mean[-1] < 0.9  # moved from the demonstration's 1 s
        assert abs(r.mean[-1] - tau_star) < 0.05 * tau_star
        traj = task.space.rollout(r.mean)
        assert traj.t[-1] == pytest.approx(r.mean[-1], abs=0.01)


def test_batched_costs_with_durations_equal_rollouts_of_their_own_duration():
    task = ViaPoint(search_goal=True, search_duration=True, target_goal=(1.1, 0.9),
                    time_weight=0.01, duration_sigma=0.3)  # fmt: skip
    samples = PIBB(task.initial, task.sigma, 10, seed=4).ask()
    costs = task.costs(samples)
    for theta, c in zip(samples, costs, strict=True):
        w, g, tau = task.space.split(theta)
        n = task.dmp.rollout().t.size
        traj = task.dmp.rollout(goal=g[0], duration=tau[0], t=np.linspace(0, tau[0], n),
                                weights=w[0])  # fmt: skip
        d2 = np.sum((traj.y[task.index] - task.via) ** 2)
        acc = np.mean(np.sum(traj.ydd**2, axis=-1))
        end = np.sum((traj.y[-1] - task.target_goal) ** 2)
        assert c == pytest.approx(d2 + 1e-7 * acc + end + 0.01 * tau[0], rel=1e-9)


TASK_D = ViaPoint(search_duration=True)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=6))
def test_sampled_durations_are_clipped_to_valid_ones(taus):
    space = TASK_D.space
    samples = np.tile(space.initial, (len(taus), 1))
    samples[:, -1] = taus
    _, _, durations = space.split(samples)
    assert np.all(durations >= space.min_duration) and space.min_duration > 0
    assert np.all(durations <= space.max_duration)
    np.testing.assert_array_equal(durations, np.clip(taus, space.min_duration, space.max_duration))
    assert np.all(np.isfinite(TASK_D.costs(samples)))


def test_bad_search_space_input():
    from dmpkit.learning import DMPSearchSpace

    with pytest.raises(InvalidInputError, match="min_duration"):
        DMPSearchSpace(TASK.dmp, duration=True, min_duration=0.0)
    # the floor must lie below the DMP's duration (1 s), where the search starts
    for floor in (5.0, 1.0):
        with pytest.raises(InvalidInputError, match="min_duration must be below the DMP's"):
            DMPSearchSpace(TASK.dmp, duration=True, min_duration=floor)
    with pytest.raises(InvalidInputError, match="min_duration must be below"):
        ViaPoint(search_duration=True, min_duration=2.0)
    assert DMPSearchSpace(TASK.dmp, duration=True, min_duration=0.999).min_duration == 0.999
    # arguments of a part that is not searched would be ignored: refused, naming them
    for kwargs in ({"min_duration": 0.1}, {"duration_sigma": 0.1}):
        with pytest.raises(InvalidInputError, match=f"{next(iter(kwargs))}.*duration=True"):
            DMPSearchSpace(TASK.dmp, **kwargs)
    with pytest.raises(InvalidInputError, match="goal_sigma.*search_goal=True"):
        ViaPoint(goal_sigma=0.1)
    with pytest.raises(InvalidInputError, match="goal_sigma"):
        DMPSearchSpace(TASK.dmp, goal=True, goal_sigma=-1.0)
    with pytest.raises(InvalidInputError, match="duration_sigma"):
        DMPSearchSpace(TASK.dmp, duration=True, duration_sigma=-1.0)
    with pytest.raises(InvalidInputError, match="dmp"):
        DMPSearchSpace("a dmp")
    with pytest.raises(InvalidInputError, match="shape"):
        make_goal_task().costs(np.zeros((3, 20)))


# --- arguments checked up front, with messages that say what was wrong --------------------


def test_a_non_executor_is_refused_before_any_evaluation():
    calls = []

    def cost(theta):
        calls.append(1)
        return 0.0

    for bad in (5, "pool", object()):
        with pytest.raises(InvalidInputError, match=r"executor must be a concurrent\.futures"):
            optimize(MAKERS["pibb"](0), cost, 1, executor=bad)
    assert calls == []  # refused up front, not retried 3 times then an EvaluationError


def test_a_cost_returning_none_says_none():
    with pytest.raises(InvalidInputError, match="returned None"):
        optimize(MAKERS["pibb"](0), lambda theta: None, 1)
    with pytest.raises(InvalidInputError, match="returned None"):
        optimize(MAKERS["pibb"](0), lambda samples: None, 1, batched=True)


def test_state_path_in_a_missing_folder_is_refused_before_the_search(tmp_path):
    calls = []

    def cost(samples):
        calls.append(1)
        return TASK.costs(samples)

    missing = tmp_path / "no" / "such" / "state.json"
    with pytest.raises(InvalidInputError, match="does not exist"):
        optimize(MAKERS["pibb"](0), cost, 2, batched=True, state_path=missing)
    with pytest.raises(InvalidInputError, match="folder"):
        optimize(MAKERS["pibb"](0), cost, 2, batched=True, state_path=tmp_path, overwrite=True)
    assert calls == [] and not missing.parent.exists()


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"dt": np.nan}, "dt"),  # was ValueError
        ({"dt": -0.01}, "dt"),  # was IndexError
        ({"dt": 0.0}, "dt"),  # was ZeroDivisionError
        ({"duration": np.inf}, "duration"),  # was OverflowError
        ({"duration": -1.0}, "duration"),
        ({"dt": 5.0}, "dt"),  # fewer than 2 steps: was NaN positions
        ({"duration": 1e6}, "duration"),  # 1e8 samples
    ],
)
def test_via_point_checks_duration_and_dt(kwargs, word):
    with pytest.raises(InvalidInputError, match=word):
        ViaPoint(**kwargs)


def test_split_refuses_non_finite_samples():
    space = TASK.space
    for bad in (np.nan, np.inf):
        samples = np.tile(space.initial, (2, 1))
        samples[1, 3] = bad
        with pytest.raises(InvalidInputError, match="NaN or infinite.*sample 1, parameter 3"):
            space.split(samples)
    with pytest.raises(InvalidInputError, match="NaN"):
        space.split(np.full((2, space.n_params), np.nan))

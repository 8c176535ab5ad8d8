"""Running a policy search: costs of rollouts, evaluated in-process or through an Executor.

Two kinds of cost, one driver (:func:`optimize`):

* **batched** (``batched=True``): ``cost(samples) -> costs``, samples of shape (K, P), costs of
  shape (K,). The natural form for DMP rollouts: all samples' trajectories come from one
  matrix product, ``dmp.rollout(weights=samples.reshape(K, N, D))`` (see
  :class:`~dmpkit.learning.tasks.ViaPoint`).
* **per parameter vector** (default): ``cost(theta) -> float``, for rollouts that run
  elsewhere, a simulation for instance. With ``executor=`` (any
  :class:`concurrent.futures.Executor`: a ``ProcessPoolExecutor`` on one machine, or
  ``dask.distributed.Client(...).get_executor()`` on a cluster) the samples are evaluated in
  parallel; the results are placed by sample index, so the search is the same, bit for bit,
  as the serial one for the same seed.

An evaluation that raises (a crashed simulation, a killed worker) or exceeds ``timeout`` is
submitted again, at most ``retries`` times (a batched cost: its call ``cost(samples)`` as a
whole, in this process, so without ``timeout``); every retry is recorded in
:attr:`SearchResult.retried`. An evaluation that still fails raises :class:`EvaluationError`,
which names the samples and carries the optimizer's state before that update (resuming from
it continues the same search, bit for bit): a failed rollout is never dropped nor counted as
a good cost. A cost that is NaN, infinite or of the
wrong shape raises :class:`~dmpkit.errors.InvalidInputError` at once (a bug, not bad luck).
"""

from __future__ import annotations

import concurrent.futures as cf
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._checks import count, positive
from ..errors import DmpkitError, InvalidInputError
from .optimizers import Optimizer, _check_costs, _rng_state

__all__ = ["optimize", "evaluate", "SearchResult", "Retry", "EvaluationError"]


@dataclass(frozen=True)
class Retry:
    """One failed evaluation that was submitted again (``sample == -1``: the mean;
    ``sample is None``: a batched cost's call, all its rows)."""

    update: int
    sample: int
    attempt: int
    error: str


class EvaluationError(DmpkitError):
    """Rollouts that still failed after the allowed retries.

    Attributes
    ----------
    failures : dict of int to BaseException
        The last error of each failed sample.
    retried : list of Retry
    state : dict
        The optimizer's :meth:`~dmpkit.learning.Optimizer.state_dict` before the failed
        update (resume with :func:`~dmpkit.learning.optimizer_from_state`).
    """

    def __init__(self, message, failures, retried, state=None):
        super().__init__(message)
        self.failures, self.retried, self.state = failures, retried, state


def _call(cost, theta, attempt):
    """The task sent to an executor (``attempt`` keeps retries distinct for dask's keys)."""
    return cost(theta)


def _check_executor(executor):
    """``executor`` is None or has a callable ``submit`` (any concurrent.futures.Executor)."""
    if executor is not None and not callable(getattr(executor, "submit", None)):
        raise InvalidInputError(
            "executor must be a concurrent.futures.Executor (has submit), got "
            f"{type(executor).__name__}"
        )


def _scalar(value, index):
    label = "the mean" if index < 0 else f"sample {index}"
    if value is None:  # np.asarray(None, dtype=float) is NaN: say what it was
        raise InvalidInputError(
            f"cost returned None for {label}: it must return a finite number (missing return?)"
        )
    try:
        v = float(np.asarray(value, dtype=float).reshape(()))
    except (TypeError, ValueError):
        raise InvalidInputError(
            f"cost must return one number per parameter vector; for {label} it returned "
            f"{type(value).__name__} {np.shape(value)}"
        ) from None
    if not np.isfinite(v):
        raise InvalidInputError(f"cost returned {v!r} for {label}: costs must be finite numbers")
    return v


def _rows_label(labels):
    """'samples 0-9 and the mean', 'the mean', ... for reports of a batch."""
    k = [i for i in labels if i >= 0]
    parts = [f"sample {k[0]}" if len(k) == 1 else f"samples {k[0]}-{k[-1]}"] if k else []
    parts += ["the mean"] if -1 in labels else []
    return " and ".join(parts)


def evaluate(
    cost, thetas, *, executor=None, retries: int = 2, timeout=None, update: int = 0, labels=None
):
    """Costs of the parameter vectors ``thetas`` (K, P), one call ``cost(theta)`` each.

    Parameters
    ----------
    cost : callable theta -> float
        Must be picklable when an executor runs it in other processes.
    thetas : ndarray, shape (K, P)
    executor : concurrent.futures.Executor, optional
        None: evaluated here, one after the other.
    retries : int, default 2
        Further attempts of an evaluation that raised or timed out.
    timeout : float, optional
        Seconds an evaluation may take (from its submission) before it is abandoned and
        submitted again (executors only).
    update : int
        Recorded in the :class:`Retry` entries.
    labels : sequence of int, optional
        Sample numbers for reports (default ``0 .. K-1``).

    Returns
    -------
    costs : ndarray, shape (K,)
    retried : list of Retry

    Raises
    ------
    EvaluationError
        If an evaluation failed ``retries + 1`` times.
    """
    retries = count(retries, "retries", minimum=0)
    if timeout is not None:
        timeout = positive(timeout, "timeout")
    _check_executor(executor)
    thetas = np.asarray(thetas, dtype=float)
    n = thetas.shape[0]
    labels = list(range(n)) if labels is None else list(labels)
    out = np.empty(n)
    retried: list[Retry] = []
    failures: dict[int, BaseException] = {}
    attempts = [0] * n

    def failed(i, exc) -> bool:
        """Record a failure; True if sample i may be tried again."""
        attempts[i] += 1
        if attempts[i] > retries:
            failures[labels[i]] = exc
            return False
        retried.append(Retry(update, labels[i], attempts[i], f"{type(exc).__name__}: {exc}"))
        return True

    if executor is None:
        for i in range(n):
            while True:
                try:
                    value = cost(thetas[i])
                except Exception as exc:  # a failed rollout: retry, then report
                    if failed(i, exc):
                        continue
                    break
                out[i] = _scalar(value, labels[i])
                break
    else:
        pending: dict[cf.Future, tuple[int, float]] = {}

        def submit(i):
            try:
                fut = executor.submit(_call, cost, thetas[i], attempts[i])
            except Exception as exc:  # a broken pool refuses new work
                if failed(i, exc):
                    submit(i)
                return
            pending[fut] = (i, time.monotonic())

        for i in range(n):
            submit(i)
        while pending:
            wait_for = None
            if timeout is not None:
                oldest = min(t0 for _, t0 in pending.values())
                wait_for = max(0.0, oldest + timeout - time.monotonic())
            done, _ = cf.wait(list(pending), timeout=wait_for, return_when=cf.FIRST_COMPLETED)
            for fut in done:
                i, _ = pending.pop(fut)
                try:
                    value = fut.result()
                except Exception as exc:  # raised in the worker, or the worker died
                    if failed(i, exc):
                        submit(i)
                    continue
                out[i] = _scalar(value, labels[i])
            if timeout is not None:
                now = time.monotonic()
                for fut, (i, t0) in list(pending.items()):
                    if now - t0 >= timeout and not fut.done():
                        fut.cancel()
                        del pending[fut]
                        if failed(i, TimeoutError(f"no result after {timeout:g} s")):
                            submit(i)
    if failures:
        names = ", ".join("the mean" if k < 0 else f"sample {k}" for k in sorted(failures))
        first = failures[min(failures)]
        raise EvaluationError(
            f"update {update}: {names} failed {retries + 1} times (last error: "
            f"{type(first).__name__}: {first})",
            failures,
            retried,
        )
    return out, retried


@dataclass
class SearchResult:
    """What :func:`optimize` returns.

    Updates are numbered from 0 over the optimizer's whole history: update ``u`` starts from
    the mean after ``u`` updates, draws its samples around it and moves the mean.

    Attributes
    ----------
    optimizer : Optimizer
        In its final state (``optimizer.mean`` is the learned parameter vector,
        ``optimizer.n_updates`` the number of updates done, ``U``).
    costs : ndarray, shape (U, K)
        ``costs[u]``: the samples' costs of update ``u`` (over the whole history).
    mean_costs : ndarray, shape (U,)
        ``mean_costs[u]``: cost of the mean update ``u`` started from, i.e. after ``u``
        updates (NaN where not evaluated).
    retried : list of Retry
        Evaluations that failed and were submitted again (in this call).
    n_evaluations : int
        Cost evaluations in this call, retries and the final mean's included.
    final_mean_cost : float
        Cost of the final mean (after all ``U`` updates), evaluated once at the end of the
        call (NaN with ``evaluate_mean=False`` or when the call ran no update).
    """

    optimizer: Optimizer
    costs: np.ndarray
    mean_costs: np.ndarray
    retried: list = field(default_factory=list)
    n_evaluations: int = 0
    final_mean_cost: float = float("nan")

    @property
    def mean(self) -> np.ndarray:
        return self.optimizer.mean

    @property
    def mean_curve(self) -> np.ndarray:
        """Cost of the mean after 0, 1, ..., U updates, shape (U + 1,): :attr:`mean_costs`
        followed by :attr:`final_mean_cost` (what the learning curve draws)."""
        return np.append(self.mean_costs, self.final_mean_cost)

    def plot(self, path=None, ax=None, label=None, *, overwrite=False):
        """The learning curve (see :func:`~dmpkit.learning.plot_learning_curve`); an existing
        file at ``path`` is replaced only with ``overwrite=True``."""
        from .plot import plot_learning_curve

        return plot_learning_curve(self, path=path, ax=ax, label=label, overwrite=overwrite)


def _progress(progress, total):
    """A :class:`~dmpkit.progress.Progress` for ``progress`` (False/None: none)."""
    if progress is None or progress is False or total == 0:
        return None
    from ..progress import Progress

    if progress is True:
        return Progress(total)
    if not all(callable(getattr(progress, m, None)) for m in ("write", "flush", "isatty")):
        raise InvalidInputError(
            f"progress must be True, False or a text stream, got {type(progress).__name__}"
        )
    return Progress(total, stream=progress)


def optimize(
    optimizer: Optimizer,
    cost,
    n_updates: int,
    *,
    batched: bool = False,
    executor=None,
    retries: int = 2,
    timeout=None,
    evaluate_mean: bool = True,
    callback=None,
    state_path=None,
    overwrite: bool = False,
    progress=False,
) -> SearchResult:
    """Run ``n_updates`` updates of ``optimizer`` on ``cost``.

    Parameters
    ----------
    optimizer : PoWER, PIBB or CMAES
        Fresh, or resumed from a saved state (:func:`~dmpkit.learning.load_optimizer`, or
        the ``state`` of an :class:`EvaluationError` through
        :func:`~dmpkit.learning.optimizer_from_state`): then ``n_updates`` *more* updates
        are run, numbered on from ``optimizer.n_updates`` (the updates done so far), and the
        continued search is the uninterrupted one, bit for bit (for a deterministic cost).
    cost : callable
        ``batched=True``: samples (K, P) -> costs (K,); else theta (P,) -> float.
    n_updates : int
        Updates to run in this call (``optimizer.n_updates`` grows by as many, unless the
        callback stops early).
    batched : bool, default False
    executor : concurrent.futures.Executor, optional
        Evaluates per-vector costs in parallel (not with ``batched=True``).
    retries, timeout
        See :func:`evaluate`. With ``batched=True`` a call ``cost(samples)`` that raises is
        made again as a whole, at most ``retries`` times (``Retry.sample`` is None); the
        cost runs in this process, so ``timeout`` does not apply to it.
    evaluate_mean : bool, default True
        Also evaluate the distribution's mean each update, for the learning curve (with a
        batched cost, as one more row of the same product), and the final mean once after the
        last update (:attr:`SearchResult.final_mean_cost`: one more evaluation per call).
    callback : callable (optimizer, update) -> bool, optional
        Called after every update with the number of the update just done (from 0, so
        ``update + 1 == optimizer.n_updates``); return True to stop early.
    state_path : path, optional
        Save the search state there (JSON) after every update, to resume after a crash with
        ``optimize(load_optimizer(state_path), ..., state_path=state_path)``. An existing file
        that is not an earlier state of this same search (see
        :meth:`~dmpkit.learning.Optimizer.save`) is refused before any update runs.
    overwrite : bool, default False
        Replace an existing ``state_path`` whatever it holds.
    progress : bool or text stream, default False
        A progress bar (:class:`dmpkit.progress.Progress`), one step per update of this
        call. Updates are numbered from 0, as everywhere: ``update n: mean's cost c`` is
        update ``n``'s mean, the mean after ``n`` updates (``mean_curve[n]``, n = 1 .. U;
        shown once that mean is evaluated: with update ``n``'s samples, or, for the last, the
        final mean's evaluation); with ``evaluate_mean=False``, ``update u: best sample's
        cost c`` is ``costs[u].min()``, u = 0 .. U - 1 (the curve's point at ``x = u``). True writes to stderr (one line redrawn on a
        terminal, a line per update otherwise), a stream (``sys.stdout``, a file) writes
        there. Off by default so that library calls stay quiet.

    Returns
    -------
    SearchResult

    Raises
    ------
    EvaluationError
        An evaluation (batched: the call ``cost(samples)``, and then ``failures`` has the
        error for every row of it) failed ``retries + 1`` times. Its ``state`` is the optimizer's state
        before the failed update (``state["n_updates"]`` updates done; the random generator
        as it was before that update drew its samples), so that
        ``optimize(optimizer_from_state(exc.state), cost, n)`` runs the search on from there
        exactly as if nothing had failed; when the final mean's evaluation fails, every update
        is done and ``state`` is the search after them.
    """
    if not isinstance(optimizer, Optimizer):
        raise InvalidInputError(f"optimizer must be a PoWER, PIBB or CMAES, got {optimizer!r}")
    if not callable(cost):
        raise InvalidInputError("cost must be callable")
    n_updates = count(n_updates, "n_updates", minimum=0)
    retries = count(retries, "retries", minimum=0)
    if timeout is not None:
        timeout = positive(timeout, "timeout")
    if batched and executor is not None:
        raise InvalidInputError(
            "a batched cost is evaluated in this process (one matrix product); pass executor "
            "only with a per-vector cost"
        )
    _check_executor(executor)
    if state_path is not None:
        state_path = Path(state_path)
        if state_path.is_dir():
            raise InvalidInputError(f"state_path {str(state_path)!r} is a folder, not a file")
        if not state_path.parent.is_dir():  # else the first save fails after an update
            raise InvalidInputError(
                f"state_path {str(state_path)!r}: the folder {str(state_path.parent)!r} "
                "does not exist"
            )
        if not overwrite and state_path.exists() and not optimizer._extends(state_path):
            raise InvalidInputError(
                f"state_path {str(state_path)!r} exists and is not an earlier state of this "
                "search: pass overwrite=True to replace it"
            )
    bar = _progress(progress, n_updates)
    retried: list[Retry] = []
    n_eval = 0

    def batch_costs(rows, labels, update):
        """One call ``cost(rows)``: the same retry rules as :func:`evaluate`, per call (a
        batch fails or succeeds as a whole; ``Retry.sample`` is None: all its rows)."""
        nonlocal n_eval, retried
        more: list[Retry] = []
        for attempt in range(retries + 1):
            n_eval += rows.shape[0]
            try:
                values = cost(rows)
            except Exception as exc:  # a failed batch of rollouts: retry, then report
                if attempt < retries:
                    more.append(Retry(update, None, attempt + 1, f"{type(exc).__name__}: {exc}"))
                    continue
                raise EvaluationError(
                    f"update {update}: the batched cost of {_rows_label(labels)} failed "
                    f"{retries + 1} times (last error: {type(exc).__name__}: {exc})",
                    dict.fromkeys(labels, exc),
                    retried + more,
                ) from exc
            retried += more
            return _check_costs(values, rows.shape[0])  # a bad cost: at once, not retried

    def costs_of(rows, labels, update):
        """Costs of ``rows`` (batched: one call; else per vector, through the executor)."""
        nonlocal n_eval, retried
        if batched:
            return batch_costs(rows, labels, update)
        try:
            values, more = evaluate(
                cost,
                rows,
                executor=executor,
                retries=retries,
                timeout=timeout,
                update=update,
                labels=labels,
            )
        except EvaluationError as exc:
            exc.retried = retried + exc.retried
            raise
        retried += more
        n_eval += rows.shape[0] + len(more)
        return values

    def end_line():
        if bar is not None and bar.tty and 0 < bar.done < bar.total:  # the line is open
            bar.stream.write("\n")
            bar.stream.flush()

    waiting = None  # updates done whose mean (update ``waiting``'s, 0-based) awaits its cost
    ran = 0
    for _ in range(n_updates):
        update = optimizer.n_updates
        # ask() draws from the generator: keep its state from before, so that the state an
        # EvaluationError carries is the one before this update (resuming redraws the samples)
        rng_before = _rng_state(optimizer._rng)
        samples = optimizer.ask()  # (K, P)
        rows = np.vstack([samples, optimizer.mean]) if evaluate_mean else samples
        k = samples.shape[0]
        labels = list(range(k)) + ([-1] if evaluate_mean else [])
        try:
            values = costs_of(rows, labels, update)
        except EvaluationError as exc:
            state = optimizer.state_dict()
            state["rng"] = rng_before
            exc.state = state
            end_line()
            raise
        entry = {"costs": values[:k].tolist()}
        if evaluate_mean:
            entry["mean_cost"] = float(values[k])
            if waiting is not None:  # this mean is the one the last update arrived at
                bar.update(f"update {waiting}: mean's cost {values[k]:.3g}")
                waiting = None
        optimizer._tell_checked(samples, values[:k])
        optimizer.history.append(entry)
        ran += 1
        if state_path is not None:
            optimizer.save(state_path, overwrite=True)  # checked above; ours since
        if bar is not None:
            if evaluate_mean:  # shown once the new mean is evaluated (next update, or below)
                waiting = update + 1
            else:
                # update ``update``'s samples (costs[update], drawn at x = update)
                bar.update(f"update {update}: best sample's cost {values[:k].min():.3g}")
        if callback is not None and callback(optimizer, update):
            break
    final = float("nan")
    if evaluate_mean and ran:
        # the mean the last update arrived at: the learning curve's last point
        try:
            final = float(costs_of(optimizer.mean[None], [-1], optimizer.n_updates)[0])
        except EvaluationError as exc:
            end_line()
            raise EvaluationError(
                f"the final mean (after {optimizer.n_updates} updates) failed {retries + 1} "
                f"times (last error: {exc.failures[-1]!r}); every update is done, and .state "
                "holds the search after them",
                exc.failures,
                exc.retried,
                optimizer.state_dict(),
            ) from None
        if waiting is not None:
            bar.update(f"update {waiting}: mean's cost {final:.3g}")
    end_line()  # stopped early: end the line
    hist = optimizer.history
    costs = np.array([h["costs"] for h in hist]) if hist else np.empty((0, optimizer.n_samples))
    mean_costs = np.array([h.get("mean_cost", np.nan) for h in hist])
    return SearchResult(optimizer, costs, mean_costs, retried, n_eval, final)

"""The same policy search on a dask.distributed LocalCluster of 4 worker processes.

One cluster for the module (starting one takes seconds). The scheduler is configured with
``allowed-failures=0`` so that a rollout on a killed worker fails at once (dask would
otherwise re-run it silently) and the search's own retries handle and report it.
"""

import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")
import cloudpickle  # noqa: E402  (a dependency of distributed)
import dask  # noqa: E402

from dmpkit.learning import PIBB, ViaPoint, optimize  # noqa: E402

TASK = ViaPoint()
N_UPDATES = 4

cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers need not import tests/


def make(seed=21):
    return PIBB(TASK.initial, 1.0, 10, decay=0.9, seed=seed)


@pytest.fixture(scope="module")
def client():
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = distributed.LocalCluster(
            n_workers=4,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=40,
        )
        c = distributed.Client(cluster)
        try:
            c.wait_for_workers(4, timeout=60)
            yield c
        finally:
            c.close()
            cluster.close()


@pytest.fixture(scope="module")
def serial():
    return optimize(make(), TASK, N_UPDATES)


class KillOnce:
    """The task's cost; the first evaluation after ``arm`` kills its own worker process
    (SIGKILL, no clean-up), as a crashed machine would."""

    def __init__(self, folder):
        self.armed = os.path.join(str(folder), "armed")
        self.count = os.path.join(str(folder), "count")

    def __call__(self, theta):
        with open(self.count, "a") as f:
            f.write("x")
        if os.path.getsize(self.count) >= 14:  # mid-search: the 2nd update
            try:
                os.rename(self.armed, self.armed + ".taken")  # exactly one process wins
            except FileNotFoundError:
                pass
            else:
                os.kill(os.getpid(), signal.SIGKILL)
        return TASK(theta)


def test_cluster_and_process_pool_give_exactly_the_serial_result(client, serial):
    on_cluster = optimize(make(), TASK, N_UPDATES, executor=client.get_executor())
    with ProcessPoolExecutor(2) as pool:
        on_pool = optimize(make(), TASK, N_UPDATES, executor=pool)
    for result in (on_cluster, on_pool):
        np.testing.assert_array_equal(result.mean, serial.mean)
        np.testing.assert_array_equal(result.costs, serial.costs)
        assert result.retried == []
    assert TASK.distance(on_cluster.mean) < TASK.distance(TASK.initial)


def test_cluster_equals_the_serial_search_when_it_runs_first(client):
    """A task never rolled out here goes to the cluster before the serial search: the
    workers' first rollouts on the grid are the serial ones bit for bit (they took a
    map-free path, 2e-15 apart after 5 updates, so this held only in the other order)."""
    task = ViaPoint()
    make3 = lambda: PIBB(task.initial, 1, 10, seed=3, decay=0.9)  # noqa: E731
    on_cluster = optimize(make3(), task, 5, executor=client.get_executor())
    alone = optimize(make3(), task, 5)
    np.testing.assert_array_equal(on_cluster.costs, alone.costs)
    np.testing.assert_array_equal(on_cluster.mean_curve, alone.mean_curve)
    np.testing.assert_array_equal(on_cluster.mean, alone.mean)


def test_search_survives_a_killed_worker_and_reports_it(client, serial, tmp_path):
    pids = set(client.run(os.getpid).values())
    assert len(pids) == 4
    cost = KillOnce(tmp_path)
    open(cost.armed, "w").close()
    result = optimize(make(), cost, N_UPDATES, executor=client.get_executor())
    assert os.path.exists(cost.armed + ".taken"), "a worker was killed"
    assert result.retried, "the rollouts of the killed worker were retried"
    assert {r.update for r in result.retried} == {1}
    assert all("KilledWorker" in r.error or "died" in r.error.lower() for r in result.retried)
    # and nothing was lost: the killed worker's rollouts ran again in a fresh process, whose
    # first rollout on the grid is the same product as any other: the same search exactly
    np.testing.assert_array_equal(result.mean, serial.mean)
    np.testing.assert_array_equal(result.costs, serial.costs)
    assert result.n_evaluations == N_UPDATES * 11 + 1 + len(result.retried)  # + final mean

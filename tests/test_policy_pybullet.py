"""The pybullet policy-improvement example, short: a Panda learns to reach over a sphere.

Rollouts are physics simulations (``examples/policy_pybullet.py``): the cost comes from the
contact forces between robot and sphere, the measured end point and the commanded
accelerations. The search through a ProcessPoolExecutor of 2 workers (each with its own
pybullet client) must lower the cost and equal the serial search for the same seed.
"""

import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet", reason="the example needs pybullet (the robot extra)")
pytest.importorskip("pinocchio", reason="the example needs pinocchio (the robot extra)")

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "examples"))
import policy_pybullet as example  # noqa: E402

from dmpkit.learning import PIBB, optimize  # noqa: E402

N_UPDATES, N_ROLLOUTS, SEED = 3, 4, 0


def make(task):
    return PIBB(task.initial, 0.3, N_ROLLOUTS, decay=0.85, seed=SEED)


@pytest.fixture(scope="module")
def searches():
    task = example.ReachOverSphere()
    with ProcessPoolExecutor(2) as pool:
        parallel = optimize(make(task), task, N_UPDATES, executor=pool)
    serial = optimize(make(task), task, N_UPDATES)
    return task, parallel, serial


def test_physics_search_lowers_the_cost(searches):
    task, parallel, _ = searches
    before = parallel.mean_costs[0]  # the demonstrated straight line: through the sphere
    parts, _ = task.run(task.initial)
    assert parts["contact_impulse"] > 10  # N s: the arm pushes against the sphere
    after_parts, log = task.run(parallel.mean)
    after = task(parallel.mean)
    assert after < 0.1 * before
    assert after_parts["contact_impulse"] < 0.1 * parts["contact_impulse"]
    assert after_parts["end_distance"] < 0.02  # m: still arrives at the target
    assert log.measured[:, 2].max() > example.SPHERE[0][2] + example.SPHERE[1]  # went over


def test_process_pool_equals_the_serial_search(searches):
    _, parallel, serial = searches
    assert parallel.retried == []
    np.testing.assert_array_equal(parallel.costs, serial.costs)
    np.testing.assert_array_equal(parallel.mean, serial.mean)

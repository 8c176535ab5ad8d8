"""Policy improvement: wall time per update on dmpbbo's via-point task (issue 12).

Run alone with ``python bench/policy.py``. 10 rollouts per update, batched costs (all
rollouts from one ``dmp.rollout(weights=W)`` product), 100 updates per method; the figure is
the median over 3 runs. As a load-independent yardstick, each time is also given in units of
one batched rollout of the 11 trajectories (10 samples and the mean) alone.
dmpbbo itself is not on PyPI (it installs from its repository), so it is not timed beside.
CMA-ES runs twice: dmpkit's numpy backend (the default) and the cma package (logging, display
and termination checks off, arrays passed, no point checks in tell).
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from dmpkit.learning import CMAES, PIBB, PoWER, ViaPoint, optimize  # noqa: E402

N_UPDATES = 100


def makers(task):
    return {
        "PoWER": lambda: PoWER(task.initial, 1.0, 10, decay=0.9, seed=0),
        "PI-BB": lambda: PIBB(task.initial, 1.0, 10, decay=0.9, seed=0),
        "CMA-ES (numpy, default)": lambda: CMAES(task.initial, 1.0, 10, decay=0.9, seed=0, mu=2),
        "CMA-ES (cma package)": lambda: CMAES(
            task.initial, 1.0, 10, decay=0.9, seed=0, mu=2, backend="cma"
        ),
    }


def measure():
    task = ViaPoint()
    rows = np.vstack([task.initial] * 11)
    ref = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(200):
            task.costs(rows)
        ref.append((time.perf_counter() - t0) / 200)
    one_batch = statistics.median(ref)
    out = {}
    for name, make in makers(task).items():
        times, dist = [], None
        for _ in range(3):
            opt = make()
            t0 = time.perf_counter()
            result = optimize(opt, task.costs, N_UPDATES, batched=True)
            times.append((time.perf_counter() - t0) / N_UPDATES)
            dist = task.distance(result.mean)
        t0 = time.perf_counter()
        optimize(make(), task, 10)  # per-vector, serial: 11 rollouts of one trajectory each
        per_vector = (time.perf_counter() - t0) / 10
        out[name] = (statistics.median(times), dist, per_vector)
    return out, one_batch


#: cma options tried to cut its overhead (all with logging, display and termination off)
CMA_VARIANTS = {
    "as dmpkit calls it": {},
    "+ CMA_diagonal (separable CMA, another algorithm)": {"CMA_diagonal": True},
    "+ CMA_active off": {"CMA_active": False},
    "+ updatecovwait 5 (eigen decomposition every 5 updates)": {"updatecovwait": 5},
    "all three": {"CMA_diagonal": True, "CMA_active": False, "updatecovwait": 5},
}


def measure_cma(task, n_updates=30, repeats=3):
    """Per update: ask + tell alone (costs computed beforehand), the fastest of ``repeats``
    runs (the least disturbed by the machine's load), in units of one batched cost of 11
    rollouts timed the same way; and the via-point distance after 100 updates of the search."""
    costs = task.costs(np.vstack([task.initial] * 10))
    rows11 = np.vstack([task.initial] * 11)

    def fastest(make):
        best = float("inf")
        for _ in range(repeats):
            opt = make()
            t0 = time.perf_counter()
            for _ in range(n_updates):
                opt.tell(opt.ask(), costs)
            best = min(best, (time.perf_counter() - t0) / n_updates)
        return best

    def batch():
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(n_updates):
                task.costs(rows11)
            best = min(best, (time.perf_counter() - t0) / n_updates)
        return best

    makers = {
        name: (
            lambda o=opts: CMAES(
                task.initial, 1.0, 10, decay=0.9, seed=0, mu=2, backend="cma", options=o
            )
        )  # fmt: skip
        for name, opts in CMA_VARIANTS.items()
    }
    makers["dmpkit numpy backend"] = lambda: CMAES(task.initial, 1.0, 10, decay=0.9, seed=0, mu=2)
    rows = {}
    for name, make in makers.items():
        ref = batch()
        per = fastest(make)
        dist = task.distance(optimize(make(), task.costs, 100, batched=True).mean)
        rows[name] = (per, per / ref, dist)
    return rows


def run() -> list[str]:
    res, one_batch = measure()
    lines = [
        "## Policy improvement (via-point task)",
        "",
        "dmpbbo's via-point task: 2-D DMP, 10 basis functions, start (0, 0), goal (1, 1), "
        "via-point (0.4, 0.7) at 30 % of 1 s (dt = 10 ms), 10 rollouts per update, cost = "
        "squared via-point distance + 1e-7 * mean squared acceleration; 100 updates, seed 0.",
        "",
        "| method | time per update (batched) | in batched-cost units | optimizer's share "
        "(update - one batched cost) | per update, per-vector costs | via-point distance "
        "after 100 |",
        "|---|---|---|---|---|---|",
    ]
    for name, (t, d, pv) in res.items():
        lines.append(
            f"| {name} | {1e3 * t:.2f} ms | {t / one_batch:.2f} | {1e3 * (t - one_batch):.2f} ms "
            f"| {1e3 * pv:.2f} ms | {d:.1e} |"
        )
    lines += [
        "",
        f"One batched cost of 11 rollouts alone: {1e3 * one_batch:.3f} ms. Load average: "
        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores.",
        "",
        "CMA-ES ask + tell alone per update (no cost evaluated; fastest of 3 runs of 30 "
        "updates, and in units of one batched cost of 11 rollouts timed just before), cma "
        "options tried:",
        "",
        "| CMA-ES | ask + tell per update | in batched-cost units | via-point distance after 100 |",
        "|---|---|---|---|",
    ]
    for name, (per, units, d) in measure_cma(ViaPoint()).items():
        lines.append(f"| {name} | {1e3 * per:.2f} ms | {units:.2f} | {d:.1e} |")
    lines.append("")
    return lines


if __name__ == "__main__":
    print("\n".join(run()))

"""Motion library throughput: 10,000 primitives added and queried by tag (issue 12).

Run alone with ``python bench/memory.py``. Times are wall-clock on this machine, which is
shared and whose speed varies several-fold within minutes, so every time is also given as a
ratio to what ``json.dumps(model.to_dict(), indent=1)`` (how ``dmpkit.save`` encodes) costs
for the same 10,000 models, measured in the same run (best of two runs each, the reference
timed before, between and after them); nothing here is asserted.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

import dmpkit as dk  # noqa: E402
from dmpkit.memory import Library  # noqa: E402

N_PRIMITIVES, N_TAGS, N_BASIS, N_NAMES = 10_000, 100, 10, 1000


def _model():
    t = np.linspace(0.0, 1.0, 100)
    s = 10 * t**3 - 15 * t**4 + 6 * t**5
    return dk.DMP(N_BASIS).fit(dk.Trajectory(t, np.outer(s, [0.5, 0.3, 0.1])))


def _items(dmp, goals):
    """(name, model, options) for add_many: a distinct model each time (its goal)."""
    for j in range(len(goals)):
        dmp.goal = goals[j]  # the item is encoded before the next one is made
        yield (f"p{j % N_NAMES}", dmp, {"tags": [f"tag{j % N_TAGS}", "all"], "object": "cup"})


def _serialize(dmp, goals) -> float:
    """Seconds ``json.dumps(to_dict(), indent=1)`` takes for all of ``goals``' models,
    timed on a fifth of them (what dmpkit.save spends on the text)."""
    n = len(goals) // 5
    t0, c0 = time.perf_counter(), time.process_time()
    for j in range(n):
        dmp.goal = goals[j]
        json.dumps(dmp.to_dict(), indent=1)
    scale = len(goals) / n
    return (time.perf_counter() - t0) * scale, (time.process_time() - c0) * scale


def _fill(dmp, goals, tmp, rep):
    path = Path(tmp) / f"lib{rep}.db"
    lib = Library(path)
    t0, c0 = time.perf_counter(), time.process_time()
    lib.add_many(_items(dmp, goals))  # one transaction, one INSERT for all rows
    add = time.perf_counter() - t0
    t1 = time.perf_counter()
    hits = sum(len(lib.query(tag=f"tag{k}")) for k in range(N_TAGS))
    query, cpu = time.perf_counter() - t1, time.process_time() - c0
    return add, query, cpu, hits, lib, path


def measure(repeats: int = 2) -> dict:
    """Best of ``repeats`` runs of each (the machine is shared: the least disturbed run),
    the json.dumps reference timed before, between and after them."""
    dmp = _model()
    rng = np.random.default_rng(0)
    goals = rng.uniform(-1, 1, (N_PRIMITIVES, 3))
    out = {"load": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory() as tmp:
        ser, adds, queries, cpus = [_serialize(dmp, goals)], [], [], []
        for rep in range(repeats):
            add, query, cpu, hits, lib, path = _fill(dmp, goals, tmp, rep)
            adds.append(add)
            queries.append(query)
            cpus.append(cpu)
            ser.append(_serialize(dmp, goals))
            if rep < repeats - 1:
                lib.close()
        out.update(add=min(adds), query=min(queries), cpu=min(cpus), hits=hits)
        out.update(serialize=min(s for s, _ in ser), serialize_cpu=min(c for _, c in ser))
        t0 = time.perf_counter()
        near = lib.query(tag="tag7", goal=[0.2, 0.1, 0.0], k=5)
        out["nearest_tag"] = time.perf_counter() - t0
        assert len(near) == 5
        t0 = time.perf_counter()
        near = lib.query(goal=[0.2, 0.1, 0.0], k=5)
        out["nearest_all"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        for j in range(N_NAMES):
            lib.get(f"p{j}")
        out["get"] = (time.perf_counter() - t0) / N_NAMES
        lib.close()  # checkpoints the WAL into the file
        out["size_mb"] = path.stat().st_size / 2**20
        out["bytes_per_model"] = path.stat().st_size / N_PRIMITIVES
        lib = Library(Path(tmp) / "single.db")
        t0 = time.perf_counter()
        for _ in range(200):
            lib.add("single", dmp)  # one transaction (commit) each
        out["add_single"] = (time.perf_counter() - t0) / 200
        t0 = time.perf_counter()
        with lib.transaction():
            for j in range(1000):
                lib.add(f"t{j}", dmp, tags=["bulk"])
        out["add_in_transaction"] = (time.perf_counter() - t0) / 1000
        lib.close()
    return out


def run() -> list[str]:
    m = measure()
    ser = m["serialize"]
    total = m["add"] + m["query"]

    return [
        "## Motion library (SQLite)",
        "",
        f"{N_PRIMITIVES:,} DMPs ({N_BASIS} basis functions, 3-D) added with `add_many` (one "
        f"transaction), then queried by each of {N_TAGS} tags ({m['hits']:,} hits in all); one "
        "file, WAL mode, schema 3 (each model a compact record: its structure as JSON, its "
        "floats as one float64 BLOB). Ratio: the time over what "
        "`json.dumps(to_dict(), indent=1)` (how `dmpkit.save` encodes) takes for as many "
        "models in the same run (best of two runs each).",
        "",
        "| operation | time | ratio to json.dumps(indent=1) |",
        "|---|---|---|",
        f"| for reference: {N_PRIMITIVES:,} x `json.dumps(to_dict(), indent=1)` "
        f"| {ser:.2f} s | 1 |",
        f"| add {N_PRIMITIVES:,} (`add_many`, one transaction) | {m['add']:.2f} s "
        f"| {m['add'] / ser:.3f} |",
        f"| {N_TAGS} tag queries | {m['query']:.2f} s | {m['query'] / ser:.3f} |",
        f"| **add + query, total** | **{total:.2f} s** | **{total / ser:.3f}** |",
        f"| get one model by name | {1e3 * m['get']:.2f} ms "
        f"| {m['get'] / (ser / N_PRIMITIVES):.2f} (one model) |",
        f"| nearest goal among one tag's {N_PRIMITIVES // N_TAGS} (k=5) "
        f"| {1e3 * m['nearest_tag']:.1f} ms | |",
        f"| nearest goal among all {N_PRIMITIVES:,} (k=5) | {1e3 * m['nearest_all']:.1f} ms | |",
        f"| add one model (its own transaction) | {1e3 * m['add_single']:.2f} ms "
        f"| {m['add_single'] / (ser / N_PRIMITIVES):.2f} (one model) |",
        f"| add one model inside `transaction()` | {1e3 * m['add_in_transaction']:.2f} ms "
        f"| {m['add_in_transaction'] / (ser / N_PRIMITIVES):.2f} (one model) |",
        f"| file size | {m['size_mb']:.1f} MiB ({m['bytes_per_model']:.0f} B a model) | |",
        "",
        f"CPU time of this process for add + query: {m['cpu']:.2f} s, "
        f"{m['cpu'] / m['serialize_cpu']:.3f} x the reference's CPU time "
        f"({m['serialize_cpu']:.2f} s); wall time is longer when other processes take the "
        "cores. "
        f"Load average during the run: {m['load']:.1f} ({os.cpu_count()} cores). Adding "
        "never formats the indented text: a model's `to_dict()` is matched against the "
        "structures met last (code compiled per structure, which also gives the record's "
        "JSON), its floats go into one `struct.pack`, it is hashed (SHA-256) and inserted. `export` rebuilds the document and writes exactly what "
        "`dmpkit.save` writes.",
        "",
    ]


if __name__ == "__main__":
    print("\n".join(run()))

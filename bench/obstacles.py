"""Obstacle couplings at control rate: cost per step against a plain step, 2-D and 3-D.

Runnable alone (``python bench/obstacles.py``); ``run()`` returns Markdown lines. Speeds are
ratios within one process (a step with the coupling / a plain step of the same runner), which
survive a loaded machine. Every case times warmed-up steps: a fresh runner takes two steps
untimed (the first builds its tables), then steps 3 .. N are timed (CPU time of this process).
The cases are interleaved round by round, and a ratio is the median over rounds of the ratio
within a round, so that a burst of load on the machine hits the step and its reference alike.
"""

from __future__ import annotations

import functools
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))
sys.path.insert(0, str(HERE))

from run import N_BASIS, demo_arrays, mp_steps  # noqa: E402

import dmpkit as dk  # noqa: E402
from dmpkit.couplings import ObstacleAvoidance, PotentialField  # noqa: E402

N_WARM = 2  # untimed steps of every fresh runner (the first one builds the step tables)


class _Zero(dk.Coupling):
    """A coupling that costs nothing: what is left is the runner's share of a coupled step."""

    _trusted = True

    def __init__(self, n_dims):
        self._zero = np.zeros(n_dims)

    def _fast_lists(self, y, yd, tau):
        return self._zero


def warm_step_times(prepares, n_steps, rounds=7, reference="plain"):
    """Seconds per warmed-up step and ratio to ``reference`` for each ``prepare()`` (which
    returns a fresh step function): per round and case, ``N_WARM`` untimed steps, then
    ``n_steps`` timed ones; cases interleaved within a round. Returns ``{key: (median
    seconds, median ratio)}``."""
    times = {k: [] for k in prepares}
    for _ in range(rounds + 1):  # the first round warms caches and is dropped
        for key, prepare in prepares.items():
            step = prepare()
            for _ in range(N_WARM):
                step()
            t0 = time.process_time()
            for _ in range(n_steps):
                step()
            times[key].append((time.process_time() - t0) / n_steps)
    times = {k: np.array(v[1:]) for k, v in times.items()}
    ref = times.get(reference)
    return {
        k: (float(np.median(v)), float(np.median(v / ref)) if ref is not None else float("nan"))
        for k, v in times.items()
    }


def _setting(dims):
    t, y3 = demo_arrays()
    y = y3[:, :dims]
    dmp = dk.DMP(N_BASIS).fit(dk.Trajectory(t, y))
    ext = dmp.extent
    one = y[450] + 0.01 * ext
    many = y[np.linspace(100, 900, 20).astype(int)] + 0.01 * ext
    return t, y, dmp, ext, one, many


def _couplings(ext, one, many):
    return {
        "steering, 1 obstacle": [ObstacleAvoidance(one, 0.05 * ext, distance_scale=0.1 * ext)],
        "steering, 20 obstacles": [ObstacleAvoidance(many, 0.02 * ext, distance_scale=0.1 * ext)],
        "potential field, 1 obstacle": [PotentialField(one, 0.05 * ext, strength=ext**2)],
        "potential field, 20 obstacles": [PotentialField(many, 0.02 * ext, strength=ext**2)],
    }


def _n_steps(dmp):
    """Steps 3 .. 800 of the demonstration's 1000: inside the movement, where obstacles act."""
    return min(798, int(round(dmp.duration / dmp.dt)) - N_WARM)


def bench_steps(dims, rounds=7):
    """Seconds per warmed-up runner step at the demonstration's rate and ratio to a plain
    step: plain, a zero coupling (the runner's share) and each obstacle coupling."""
    t, y, dmp, ext, one, many = _setting(dims)
    dt = dmp.dt
    cases = {"plain": [], "zero coupling (runner's share)": [_Zero(dims)]}
    cases |= _couplings(ext, one, many)
    prepares = {
        key: (lambda c=c: functools.partial(dmp.runner(couplings=c).step, dt))
        for key, c in cases.items()
    }
    return warm_step_times(prepares, _n_steps(dmp), rounds=rounds)


def bench_mp_2d(rounds=3, n_steps=300):
    """movement_primitives' 2-D step with and without its obstacle term (None if missing),
    warmed up the same way."""
    try:
        from movement_primitives.dmp import DMP, CouplingTermObstacleAvoidance2D
    except ImportError:
        return None
    t, y, dmp, ext, one, many = _setting(2)
    mp = DMP(n_dims=2, execution_time=t[-1], dt=dmp.dt, n_weights_per_dim=N_BASIS)
    mp.imitate(t, y)
    prepares = {
        key: mp_steps(mp, y[0], y[-1], 2, coupling_term=term)
        for key, term in (("plain", None), ("obstacle", CouplingTermObstacleAvoidance2D(one)))
    }
    return warm_step_times(prepares, n_steps, rounds=rounds)


def bench_coupled_rollout(dims=3, dt=1e-3, repeat=5):
    """``rollout(couplings=...)`` against stepping a runner over the same grid (seconds)."""
    t, y, dmp, ext, one, many = _setting(dims)
    coupling = [ObstacleAvoidance(one, 0.05 * ext, distance_scale=0.1 * ext)]
    n = dmp.time_grid(dt=dt).size

    def loop():
        run = dmp.runner(couplings=coupling)
        states = [run.state]
        for _ in range(n - 1):
            states.append(run.step(dt))
        return np.array([s.y for s in states])

    def roll():
        return dmp.rollout(dt=dt, couplings=coupling).y

    diff = float(np.max(np.abs(roll() - loop())))
    times = {"rollout": [], "loop": []}
    for _ in range(repeat):  # interleaved, so that both see the same load
        for key, fn in (("rollout", roll), ("loop", loop)):
            t0 = time.process_time()
            fn()
            times[key].append(time.process_time() - t0)
    return {k: float(np.median(v)) for k, v in times.items()} | {"diff": diff, "n": n}


def _us(s):
    return f"{s * 1e6:.1f} us"


def run() -> list[str]:
    steps = {d: bench_steps(d) for d in (2, 3)}
    mp = bench_mp_2d()
    roll = bench_coupled_rollout()
    lines = [
        "## Obstacle couplings per control step",
        "",
        "A warmed-up runner step (steps 3 to 800 of a fresh runner; demonstration of 1000 "
        "samples, 50 basis functions) with one coupling, against a plain step of the same "
        "runner (ratio: median over 7 interleaved rounds of the ratio within a round); "
        "obstacles near the path (radius 5 % of the extent for one, 2 % for 20), the "
        "parameters the docstrings recommend. Targets: at most 1.5x for one obstacle and 3x "
        "for 20. The zero-coupling row is a coupling that does no work: the runner's share "
        "of every coupled step (holding the term over the step).",
        "",
        "| coupling | 2-D step | 2-D ratio | 3-D step | 3-D ratio |",
        "|---|---|---|---|---|",
    ]
    for key in steps[2]:
        row = [key]
        for d in (2, 3):
            sec, ratio = steps[d][key]
            row += [_us(sec), f"{ratio:.2f}x"]
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    if mp is None:
        lines.append("movement_primitives not installed: no side-by-side 2-D row.")
    else:
        ours = steps[2]
        plain, steer = ours["plain"][0], ours["steering, 1 obstacle"][0]
        lines += [
            "| 2-D step, one obstacle (steering angle) | dmpkit | movement_primitives 0.9.1 | speed-up |",
            "|---|---|---|---|",
            f"| plain | {_us(plain)} | {_us(mp['plain'][0])} | {mp['plain'][0] / plain:.0f}x |",
            f"| with the obstacle | {_us(steer)} | {_us(mp['obstacle'][0])} | "
            f"{mp['obstacle'][0] / steer:.0f}x |",
        ]
    lines += [
        "",
        f"`rollout(couplings=[steering])` on a 1 kHz grid ({roll['n']} samples, 3-D): "
        f"{roll['rollout'] * 1e3:.1f} ms against {roll['loop'] * 1e3:.1f} ms for a runner "
        f"stepped over the same grid: {roll['rollout'] / roll['loop']:.2f}x (target <= 1.2x); "
        f"largest difference {roll['diff']:.1e}.",
    ]
    return lines


if __name__ == "__main__":
    print("\n".join(run()))

"""Side-by-side benchmarks: dmpkit, movement_primitives 0.9.1 and pydmps 0.2 in one process.

Run with ``make bench`` (installs the ``bench`` extra). Writes a Markdown report with medians
and ratios. The set-up is the one the core issue names: a 1000-sample, 3-D demonstration,
50 basis functions per dimension.
"""

from __future__ import annotations

import argparse
import functools
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

import dmpkit as dk  # noqa: E402

N_SAMPLES, N_DIMS, N_BASIS, DURATION = 1000, 3, 50, 1.5


def demo_arrays(duration=DURATION):
    t = np.linspace(0.0, duration, N_SAMPLES)
    s = t / duration
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5
    y = np.outer(shape, [0.4, 0.1, -0.2])
    y += 0.08 * (np.sin(np.pi * s) ** 2)[:, None] * np.sin(np.outer(2 * np.pi * s, [1, 2, 3]) + 0.3)
    return t, y


def median_time(fn, repeat=15, number=None, budget=0.4):
    """Median seconds per call over ``repeat`` rounds of ``number`` calls."""
    fn()  # warm up
    if number is None:
        t0 = time.perf_counter()
        fn()
        one = max(time.perf_counter() - t0, 1e-7)
        number = max(1, int(budget / repeat / one))
    rounds = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        rounds.append((time.perf_counter() - t0) / number)
    return statistics.median(rounds)


def step_time(prepare, n_steps, repeat=5):
    """Median seconds per call of the step function ``prepare()`` returns, over ``n_steps``
    calls on a freshly prepared one each round (preparation not timed; one warm-up round)."""

    def once():
        step = prepare()
        t0 = time.perf_counter()
        for _ in range(n_steps):
            step()
        return (time.perf_counter() - t0) / n_steps

    once()
    return statistics.median(once() for _ in range(repeat))


def runner_steps(dmp, dt, **step_kwargs):
    """``prepare`` for :func:`step_time`: a fresh dmpkit runner's step at ``dt``."""
    return lambda: functools.partial(dmp.runner().step, dt, **step_kwargs)


def mp_steps(dmp, y0, goal, n_dims, **step_kwargs):
    """``prepare`` for :func:`step_time`: movement_primitives' step, fed back its own state."""

    def prepare():
        dmp.configure(start_y=y0, goal_y=goal)
        dmp.reset()
        state = [y0.copy(), np.zeros(n_dims)]

        def step():
            state[0], state[1] = dmp.step(state[0], state[1], **step_kwargs)

        return step

    return prepare


def bench_dmpkit(t, y):
    res = {}
    rng = np.random.default_rng(0)
    # fit on a new time grid every call: no cache keyed by the demonstration's grid can help
    grids = [t * f for f in rng.uniform(0.8, 1.25, 64)]
    k = [0]

    def fit_new_grid():
        k[0] = (k[0] + 1) % len(grids)
        dk.DMP(N_BASIS).fit(dk.Trajectory(grids[k[0]], y))

    res["fit"] = median_time(fit_new_grid)
    # non-uniform grids (every sample time jittered by up to 40 % of the step), new every call
    step = t[1] - t[0]
    jittered = []
    for _ in range(64):
        tj = t.copy()
        tj[1:-1] += 0.4 * step * rng.uniform(-1, 1, t.size - 2)
        jittered.append(tj)

    def fit_jittered():
        k[0] = (k[0] + 1) % len(jittered)
        dk.DMP(N_BASIS).fit(dk.Trajectory(jittered[k[0]], y))

    res["fit_jittered"] = median_time(fit_jittered)
    # the one-time cost per hyperparameters: response table and fit operator built anew
    from dmpkit.dynamics import response_table
    from dmpkit.fitting import trajectory_fit

    def fit_cold():
        response_table.cache_clear()
        trajectory_fit.cache_clear()
        dk.DMP(N_BASIS).fit(dk.Trajectory(t, y))

    res["fit_cold"] = median_time(fit_cold, repeat=5, number=1)
    # seven demonstrations of different durations fitted jointly
    seven = [dk.Trajectory(g, y) for g in grids[:7]]
    res["fit_seven"] = median_time(lambda: dk.DMP(N_BASIS).fit(seven))
    dmp = dk.DMP(N_BASIS).fit(dk.Trajectory(t, y))
    res["rollout"] = median_time(lambda: dmp.rollout())
    durations = iter(np.linspace(1.0, 2.0, 100000))
    res["rollout_new_duration"] = median_time(lambda: dmp.rollout(duration=next(durations)))
    dt = dmp.dt
    n_steps = int(round(dmp.duration / dt))
    goals = np.tile([dmp.goal + 0.1, dmp.goal - 0.1], (n_steps, 1))
    held = dmp.start + 0.01

    def filtering():
        run = dmp.runner()
        run.goal = goals[0]  # the filter stays active for the whole movement
        return functools.partial(run.step, dt)

    import gc

    gc.collect()
    gc.disable()  # no collector pauses inside the timed loops
    try:
        for key, prepare in (
            ("step", runner_steps(dmp, dt)),
            ("step_goal_filter", filtering),
            ("step_phase_stop", runner_steps(dmp, dt, y=held)),
        ):
            res[key] = step_time(prepare, n_steps, repeat=15)
    finally:
        gc.enable()

    weights = dmp.weights + 0.01 * rng.standard_normal((1000, N_BASIS, N_DIMS))
    res["batch_1000"] = median_time(lambda: dmp.rollout(weights=weights), repeat=7, number=1)
    lmap = dmp._map(dmp.time_grid(), dmp.duration, None)
    coef = rng.standard_normal((1000, lmap.shape[1], N_DIMS))
    res["batch_baseline"] = median_time(lambda: np.matmul(lmap, coef), repeat=7, number=1)
    res["error"] = float(np.max(np.abs(dmp.rollout().y - y)) / np.max(np.ptp(y, axis=0)))
    return res


def bench_movement_primitives(t, y):
    try:
        from movement_primitives.dmp import DMP
    except ImportError as exc:
        return {"missing": str(exc)}
    res = {}
    dt = t[1] - t[0]

    def make():
        return DMP(n_dims=N_DIMS, execution_time=DURATION, dt=dt, n_weights_per_dim=N_BASIS)

    dmp = make()
    res["fit"] = median_time(lambda: make().imitate(t, y), repeat=7)
    dmp.imitate(t, y)
    dmp.configure(start_y=y[0], goal_y=y[-1])
    res["rollout"] = median_time(lambda: dmp.open_loop(), repeat=5)
    _, yy = dmp.open_loop()
    n = min(len(yy), len(y))
    res["error"] = float(np.max(np.abs(yy[:n] - y[:n])) / np.max(np.ptp(y, axis=0)))
    n_steps = int(round(DURATION / dt))
    res["step"] = step_time(mp_steps(dmp, y[0], y[-1], N_DIMS), n_steps, repeat=7)
    return res


def bench_pydmps(t, y):
    try:
        from pydmps.dmp_discrete import DMPs_discrete
    except ImportError as exc:
        return {"missing": str(exc)}
    res = {}
    dt = 1.0 / (N_SAMPLES - 1)  # pydmps runs on a unit canonical time

    def make():
        return DMPs_discrete(n_dmps=N_DIMS, n_bfs=N_BASIS, dt=dt)

    def fit():
        d = make()
        d.imitate_path(y_des=y.T)
        return d

    res["fit"] = median_time(fit, repeat=7)
    d = fit()
    res["rollout"] = median_time(lambda: (d.reset_state(), d.rollout()), repeat=5)
    d.reset_state()
    yy = d.rollout()[0]
    n = min(len(yy), len(y))
    res["error"] = float(np.max(np.abs(yy[:n] - y[:n])) / np.max(np.ptp(y, axis=0)))

    def prepare():
        d.reset_state()
        return d.step

    res["step"] = step_time(prepare, N_SAMPLES - 1, repeat=7)
    return res


def bench_obstacle_2d():
    """Control steps of a 2-D movement with one obstacle coupling, dmpkit and movement_primitives."""
    from dmpkit.couplings import ObstacleAvoidance

    t, y3 = demo_arrays()
    y = y3[:, :2]
    obstacle = y[450] + np.array([0.01, 0.0])
    dmp = dk.DMP(N_BASIS).fit(dk.Trajectory(t, y))
    dt = dmp.dt
    n_steps = int(round(dmp.duration / dt))
    res = {}

    coupling = ObstacleAvoidance(obstacle)
    for key, c in (("plain", []), ("obstacle", [coupling])):
        prepare = lambda c=c: functools.partial(dmp.runner(couplings=c).step, dt)  # noqa: E731
        res[key] = step_time(prepare, n_steps, repeat=15)
    try:
        from movement_primitives.dmp import DMP, CouplingTermObstacleAvoidance2D
    except ImportError:
        return res
    mp = DMP(n_dims=2, execution_time=DURATION, dt=dt, n_weights_per_dim=N_BASIS)
    mp.imitate(t, y)
    ct = CouplingTermObstacleAvoidance2D(obstacle)

    for key, term in (("mp_plain", None), ("mp_obstacle", ct)):
        res[key] = step_time(mp_steps(mp, y[0], y[-1], 2, coupling_term=term), n_steps)
    return res


def pose_demo():
    from dmpkit.spaces import quat_exp, quat_multiply

    t = np.linspace(0.0, DURATION, N_SAMPLES)
    s = t / DURATION
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5
    q = quat_multiply(quat_exp(np.outer(shape, [0.5, 1.0, -1.2])), quat_exp([0.1, 0.2, 0.3]))
    p = np.outer(shape, [0.3, -0.2, 0.4]) + 0.05 * np.sin(np.pi * s)[:, None]
    return t, np.concatenate([p, q], axis=1)


def bench_pose():
    """Pose DMPs (position + quaternion, one phase) against movement_primitives' CartesianDMP."""
    from dmpkit.spaces import Pose

    t, y = pose_demo()
    res = {}
    res["fit"] = median_time(lambda: dk.DMP(N_BASIS, space=Pose()).fit((t, y)))
    dmp = dk.DMP(N_BASIS, space=Pose()).fit((t, y))
    res["rollout"] = median_time(lambda: dmp.rollout())
    n_steps = int(round(dmp.duration / dmp.dt))
    res["step"] = step_time(runner_steps(dmp, dmp.dt), n_steps)
    # the orientation part alone with Ude et al. 2014's (numerically integrated) formulation
    from dmpkit.spaces import UnitQuaternion

    ude = dk.DMP(N_BASIS, "ude", space=UnitQuaternion()).fit((t, y[:, 3:]))
    res["ude_rollout"] = median_time(lambda: ude.rollout(), repeat=5)

    res["ude_step"] = step_time(runner_steps(ude, ude.dt), n_steps)
    try:
        from movement_primitives.dmp import CartesianDMP
    except ImportError:
        return res
    dt = t[1] - t[0]

    def make():
        return CartesianDMP(execution_time=DURATION, dt=dt, n_weights_per_dim=N_BASIS)

    res["mp_fit"] = median_time(lambda: make().imitate(t, y), repeat=5)
    mp = make()
    mp.imitate(t, y)
    mp.configure(start_y=y[0], goal_y=y[-1])
    res["mp_rollout"] = median_time(lambda: mp.open_loop(), repeat=3)

    res["mp_step"] = step_time(mp_steps(mp, y[0], y[-1], 6), n_steps, repeat=3)
    return res


def fmt(sec):
    if sec is None:
        return "n/a"
    if sec >= 1e-3:
        return f"{sec * 1e3:.3g} ms"
    return f"{sec * 1e6:.3g} us"


def ratio(other, ours):
    if other is None or ours is None:
        return "n/a"
    return f"{other / ours:.1f}x"


def report(ours, mp, pd, obst, pose):
    lines = [
        "# Benchmarks",
        "",
        f"Made by `make bench` (bench/run.py) on {time.strftime('%Y-%m-%d')}, in one process: "
        f"Python {platform.python_version()}, numpy {np.__version__}, "
        f"{platform.machine()}, {platform.processor() or 'cpu'}; 2 cores.",
        f"Set-up: a {N_SAMPLES}-sample, {N_DIMS}-D demonstration ({DURATION} s), "
        f"{N_BASIS} basis functions per dimension. Medians of repeated rounds.",
        "",
        "| operation | dmpkit | movement_primitives 0.9.1 | speed-up | pydmps 0.2 | speed-up |",
        "|---|---|---|---|---|---|",
    ]
    rows = [
        ("fit (new time grid every call)", "fit", "fit"),
        ("one full rollout", "rollout", "rollout"),
        ("one control step (mean over a whole movement)", "step", "step"),
    ]
    for label, key_ours, key in rows:
        lines.append(
            f"| {label} | {fmt(ours[key_ours])} | {fmt(mp.get(key))} | {ratio(mp.get(key), ours[key_ours])} "
            f"| {fmt(pd.get(key))} | {ratio(pd.get(key), ours[key_ours])} |"
        )
    lines += [
        "",
        "dmpkit only:",
        "",
        "| operation | time | note |",
        "|---|---|---|",
        f"| fit on a non-uniform time grid (sample times jittered by up to 40 %), new every call | "
        f"{fmt(ours['fit_jittered'])} | {ratio(mp.get('fit'), ours['fit_jittered'])} faster than "
        f"movement_primitives' imitate (uniform grid) |",
        f"| first fit with new hyperparameters (response table and fit operator built, once) | "
        f"{fmt(ours['fit_cold'])} | then cached (16 tables, 8 operators) |",
        f"| fit of 7 demonstrations of different durations jointly | {fmt(ours['fit_seven'])} | "
        f"{fmt(ours['fit_seven'] / 7)} per demonstration |",
        f"| rollout with a new duration every call (interpolation plan rebuilt) | {fmt(ours['rollout_new_duration'])} | "
        f"{ratio(mp.get('rollout'), ours['rollout_new_duration'])} faster than movement_primitives' open_loop |",
        f"| step with the goal filter active | {fmt(ours['step_goal_filter'])} | "
        f"{ours['step_goal_filter'] / ours['step']:.1f}x the nominal step |",
        f"| step with phase stopping (measured position passed) | {fmt(ours['step_phase_stop'])} | "
        f"{ours['step_phase_stop'] / ours['step']:.1f}x the nominal step |",
        f"| 1000 rollouts with different weights (y, yd, ydd: 1000 x 3000 x 3) | {fmt(ours['batch_1000'])} | "
        f"{ours['batch_1000'] / ours['batch_baseline']:.2f}x numpy's matmul writing the same output "
        f"({fmt(ours['batch_baseline'])}) |",
        "",
        "2-D obstacle avoidance (steering angle, one obstacle, literature defaults), per control "
        "step over a whole movement:",
        "",
        "| | dmpkit | movement_primitives 0.9.1 (CouplingTermObstacleAvoidance2D) | speed-up |",
        "|---|---|---|---|",
        f"| step without coupling | {fmt(obst['plain'])} | {fmt(obst.get('mp_plain'))} | "
        f"{ratio(obst.get('mp_plain'), obst['plain'])} |",
        f"| step with one obstacle | {fmt(obst['obstacle'])} | {fmt(obst.get('mp_obstacle'))} | "
        f"{ratio(obst.get('mp_obstacle'), obst['obstacle'])} |",
        f"| cost of the coupling (with / without) | {obst['obstacle'] / obst['plain']:.1f}x | "
        + (f"{obst['mp_obstacle'] / obst['mp_plain']:.1f}x |" if "mp_plain" in obst else "n/a |")
        + " |",
        "",
        "Pose DMP (position + unit quaternion, one shared phase; 1000-sample pose demonstration, "
        "50 basis functions per dimension):",
        "",
        "| operation | dmpkit `DMP(space=Pose())` | movement_primitives 0.9.1 CartesianDMP | speed-up |",
        "|---|---|---|---|",
        f"| fit | {fmt(pose['fit'])} | {fmt(pose.get('mp_fit'))} | {ratio(pose.get('mp_fit'), pose['fit'])} |",
        f"| one full rollout | {fmt(pose['rollout'])} | {fmt(pose.get('mp_rollout'))} | "
        f"{ratio(pose.get('mp_rollout'), pose['rollout'])} |",
        f"| one control step | {fmt(pose['step'])} | {fmt(pose.get('mp_step'))} | "
        f"{ratio(pose.get('mp_step'), pose['step'])} |",
        "",
        'The orientation part alone as a `DMP(space=UnitQuaternion(), formulation="ude")` '
        "(Ude et al. 2014, integrated with midpoint steps of at most 2e-3 normalized time; "
        "movement_primitives' CartesianDMP integrates the same kind of quaternion system, plus "
        "the position):",
        "",
        "| operation | dmpkit `ude` (orientation only) | movement_primitives 0.9.1 CartesianDMP "
        "(pose) |",
        "|---|---|---|",
        f"| one full rollout | {fmt(pose['ude_rollout'])} | {fmt(pose.get('mp_rollout'))} |",
        f"| one control step | {fmt(pose['ude_step'])} | {fmt(pose.get('mp_step'))} |",
        "",
        "Reproduction error on this demonstration (max position error / extent, each library's own "
        "defaults and its own rollout):",
        "",
        "| dmpkit | movement_primitives 0.9.1 | pydmps 0.2 |",
        "|---|---|---|",
        f"| {ours['error']:.2e} | {mp.get('error', float('nan')):.2e} | {pd.get('error', float('nan')):.2e} |",
        "",
    ]
    for name, res in (("movement_primitives", mp), ("pydmps", pd)):
        if "missing" in res:
            lines.append(f"{name} was not installed: {res['missing']}")
    return "\n".join(lines) + "\n"


# benchmark modules of their own (bench/<name>.py with ``run() -> list[str]`` of Markdown
# lines), appended to the report in this order when present
SECTIONS = (
    "closed_loop",
    "manifold_step",
    "obstacles",
    "pose_fresh",
    "rhythmic_runner",
    "sequence_subgoals",
    "robot",
    "memory",
    "policy",
    "learning",
    "studio",
)


def extra_sections(names=SECTIONS):
    """Markdown of each bench module in ``names``; a module that fails says why in its place."""
    import importlib

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    lines = []
    for name in names:
        if not (Path(__file__).resolve().parent / f"{name}.py").exists():
            continue
        try:
            lines += importlib.import_module(name).run()
        except Exception as exc:  # report and go on: one broken section must not lose the rest
            lines += [f"## {name}", "", f"failed: {type(exc).__name__}: {exc}"]
        lines.append("")
    return lines


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--output", default=None)
    parser.add_argument("--only", nargs="*", default=None, help="run only these extra sections")
    args = parser.parse_args()
    if args.only is not None:
        print("\n".join(extra_sections(args.only)))
        return
    t, y = demo_arrays()
    ours = bench_dmpkit(t, y)
    mp = bench_movement_primitives(t, y)
    pd = bench_pydmps(t, y)
    obst = bench_obstacle_2d()
    pose = bench_pose()
    text = report(ours, mp, pd, obst, pose) + "\n".join(extra_sections()) + "\n"
    print(text)
    if args.output:
        Path(args.output).write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()

"""Closed loop (issue 9): the held robot, and the step time of the manifold runners while the
goal filter or phase stopping acts, as ratios to their nominal step in one process.

Held robot: the measured position is frozen where the command was at 30 % of the duration,
for one second at 1 kHz, then the robot tracks the command again (it is at the commanded
point of the previous step). Figures: the largest gap between command and held robot (of the
extent), the fall of log(phase) while held against the free fall (1 = not slowed), the largest
per-step change of the command after release against the largest nominal one, the largest
per-step change of the commanded velocity after release (of the peak speed) and the final
distance to the goal (of the extent, three durations after release).

Run alone: ``python bench/closed_loop.py`` (``--ratios``: only the step-time table).
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import dmpkit as dk  # noqa: E402
from dmpkit.spaces import SO3, SPD, Pose, UnitQuaternion, quat_exp, quat_multiply  # noqa: E402

T = np.linspace(0.0, 2.0, 1000)
S = T / 2.0
MJ = 10 * S**3 - 15 * S**4 + 6 * S**5
Q = UnitQuaternion()


def reach():
    t = np.linspace(0.0, 1.5, 1000)
    s = t / 1.5
    y = np.outer(10 * s**3 - 15 * s**4 + 6 * s**5, [0.4, 0.1, -0.2])
    y += 0.08 * (np.sin(np.pi * s) ** 2)[:, None] * np.sin(np.outer(2 * np.pi * s, [1, 2, 3]) + 0.3)
    return dk.Trajectory(t, y)


def quats():
    axis = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    bump = np.sin(np.pi * S) ** 2
    rv = np.outer(MJ * np.deg2rad(120.0), axis)
    rv += 0.2 * np.stack([bump * np.sin(2 * np.pi * S), bump, 0 * S], 1)
    q0 = np.array([0.98, 0.05, 0.1, -0.15])
    q = quat_multiply(quat_exp(rv), q0 / np.linalg.norm(q0))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def poses():
    p = np.outer(MJ, [0.3, -0.2, 0.4]) + 0.05 * np.sin(np.pi * S)[:, None]
    return np.concatenate([p, quats()], 1)


def spds():
    a = np.diag([1.0, 2.0, 0.5])
    b = np.array([[3.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 2.0]])
    return np.array([SPD(3).exp(a, s * SPD(3).log(a, b)) for s in MJ])


def distance(dmp, a, b):
    space = getattr(dmp, "space", None)
    if space is None:
        return np.linalg.norm(np.asarray(a) - np.asarray(b), axis=-1)
    if isinstance(space, Pose):
        a, b = np.asarray(a), np.asarray(b)
        return np.maximum(
            Q.distance(a[..., 3:], b[..., 3:]), np.linalg.norm(a[..., :3] - b[..., :3], axis=-1)
        )
    return Q.distance(a, b)


def held_robot(dmp, dt=0.001, hold=1.0, after=3.0):
    extent = dmp._inner.extent if hasattr(dmp, "_inner") else dmp.extent
    run = dmp.runner()
    n0 = int(round(0.3 * dmp.duration / dt))
    n1 = n0 + int(round(hold / dt))
    states = [run.state] + [run.step(dt) for _ in range(n0)]
    held = states[-1].y.copy()
    states += [run.step(dt, y=held) for _ in range(n1 - n0)]
    for _ in range(int(round(after * dmp.duration / dt))):
        states.append(run.step(dt, y=states[-1].y))
    y = np.array([s.y for s in states])
    yd = np.array([s.yd for s in states])
    phase = np.array([s.phase for s in states])
    steps = distance(dmp, y[1:], y[:-1])
    dyd = np.linalg.norm(np.diff(yd, axis=0), axis=1)
    return (
        distance(dmp, y[n0 : n1 + 1], held).max() / extent,
        np.log(phase[n0] / phase[n1]) / (dmp.alpha_phase * hold / dmp.duration),
        steps[n1 - 1 :].max() / steps[:n0].max(),
        dyd[n1 - 1 :].max() / np.linalg.norm(yd[:n0], axis=1).max(),
        distance(dmp, y[-1], dmp.goal) / extent,
    )


def lagging_robot(dmp, lag=0.01, dt=0.001):
    """Normalized time the phase has reached at the nominal end when the robot follows the
    command with a first-order lag of ``lag`` seconds (1: not slowed down)."""
    run = dmp.runner()
    robot = run.state.y.copy()
    for _ in range(int(round(dmp.duration / dt))):
        s = run.step(dt, y=robot)
        robot = robot + (s.y - robot) * (dt / lag)
    return -np.log(s.phase) / dmp.alpha_phase


def other_goal(dmp):
    g = dmp.goal
    sp = dmp.space
    if isinstance(sp, UnitQuaternion):
        return quat_multiply(quat_exp([0.0, 0.5, 0.0]), g)
    if isinstance(sp, SO3):
        return quat_matrix_of(
            quat_multiply(quat_exp([0.0, 0.5, 0.0]), dk.spaces.as_quaternion(g, True))
        )
    if isinstance(sp, Pose):
        return np.concatenate([g[:3] + 0.1, quat_multiply(quat_exp([0.0, 0.5, 0.0]), g[3:])])
    return SPD(3).exp(g, 0.3 * SPD(3).log(g, np.eye(3)))


def quat_matrix_of(q):
    from dmpkit.spaces import quat_matrix

    return quat_matrix(q)


def off_point(dmp, y):
    sp = dmp.space
    if isinstance(sp, UnitQuaternion):
        return quat_multiply(quat_exp([0.01, 0.0, 0.0]), y)
    if isinstance(sp, SO3):
        return quat_matrix_of(quat_exp([0.01, 0.0, 0.0])) @ y
    if isinstance(sp, Pose):
        return np.concatenate([y[:3] + 0.002, quat_multiply(quat_exp([0.01, 0.0, 0.0]), y[3:])])
    return y * 1.01


def warm(run, dt, steps=2, **kwargs):
    """``run`` after ``steps`` steps: the first steps of a runner (or of a new path: goal
    filter, phase stopping) build tables, which the timed steps must not include."""
    for _ in range(steps):
        run.step(dt, **kwargs)
    return run


def manifold_ratios(dmp, dt=0.001, n=400):
    def nominal():
        run = warm(dmp.runner(), dt)
        return lambda: run.step(dt)

    def filtering():
        run = warm(dmp.runner(), dt)
        run.goal = other_goal(dmp)  # the filter moves the goal for about two durations
        warm(run, dt)
        return lambda: run.step(dt)

    def stopping():
        run = dmp.runner()
        y = off_point(dmp, run.step(dt).y)
        warm(run, dt, y=y)
        return lambda: run.step(dt, y=y)

    return interleaved((nominal, filtering, stopping), n) + per_step((nominal, filtering, stopping))


def per_step(prepares, n_steps=1500):
    """Ratios of the median single-step times (each step timed alone, ``n_steps`` per variant,
    one fresh runner each) of the second, third... variant to the first: a second estimate,
    less sensitive to load bursts than the round totals."""
    medians = []
    for prepare in prepares:
        step = prepare()
        clock = time.perf_counter
        times = []
        for _ in range(n_steps):
            t0 = clock()
            step()
            times.append(clock() - t0)
        medians.append(statistics.median(times))
    return tuple(m / medians[0] for m in medians[1:])


def interleaved(prepares, n_steps, repeat=7):
    """``(median seconds per step of the first, median ratio of the second to the first, ...)``
    with the variants timed in turn within each round, so that a change of the machine's load
    between variants does not enter the ratios (each runner prepared fresh, not timed)."""

    def once(prepare):
        step = prepare()
        t0 = time.perf_counter()
        for _ in range(n_steps):
            step()
        return (time.perf_counter() - t0) / n_steps

    for p in prepares:  # warm-up round
        once(p)
    rounds = [[once(p) for p in prepares] for _ in range(repeat)]
    base = statistics.median(r[0] for r in rounds)
    ratios = [statistics.median(r[k] / r[0] for r in rounds) for k in range(1, len(prepares))]
    return (base, *ratios)


def run() -> list[str]:
    from dmpkit import datasets

    lines = ["## Closed loop: held robot, manifold goal filter and phase stopping", ""]
    lines += [__doc__.split("\n\n")[1].replace("\n", " "), ""]
    cases = [("3-D reach (pastor)", dk.DMP(50).fit(reach()))]
    try:
        cases.append(("LASA Angle", dk.DMP(50).fit(datasets.lasa("Angle")[0])))
    except Exception:  # the data extra is not installed
        pass
    cases += [
        ("quaternion", dk.DMP(30, space=UnitQuaternion()).fit((T, quats()))),
        ("pose", dk.DMP(30, space=Pose()).fit((T, poses()))),
        ("quaternion, Ude", dk.DMP(30, "ude", space=UnitQuaternion()).fit((T, quats()))),
    ]
    lines += [
        "| held robot | gap (of extent) | phase fall (of free) | step after release "
        "(of nominal) | velocity step (of peak speed) | final error |",
        "|---|---|---|---|---|---|",
    ]
    for name, dmp in cases:
        g, ph, jump, vel, fin = held_robot(dmp)
        lines.append(f"| {name} | {g:.4f} | {ph:.3f} | {jump:.2f} | {vel:.3f} | {fin:.1e} |")
    lines += [
        "",
        "A robot that follows its command with a first-order lag (10 ms, 50 ms): the "
        "normalized time the phase has reached at the nominal end (1: not slowed down).",
        "",
        "| lagging robot | 10 ms | 50 ms |",
        "|---|---|---|",
    ]
    for name, dmp in cases[:2]:
        lines.append(
            f"| {name} | {lagging_robot(dmp, 0.01):.3f} | {lagging_robot(dmp, 0.05):.3f} |"
        )
    return lines + ratio_table()


def ratio_table() -> list[str]:
    """The step-time ratios (goal filter, phase stopping) of every runner (markdown lines)."""
    lines = [
        "",
        "Step time while the goal filter moves the goal (for about two durations after a goal "
        "change) and with phase stopping (a measured point off the command), as ratios to the "
        "nominal step of the same runner (target: at most 2x); every runner warmed up by two "
        "steps first (steps 3.. timed), the three variants timed in turn, median of 7 rounds; the "
        "last two columns: ratios of the median single-step times (1500 steps each).",
        "",
        "| runner | nominal step | goal filter / nominal | phase stopping / nominal "
        "| goal filter, per step | phase stopping, per step |",
        "|---|---|---|---|---|---|",
    ]
    euclid = dk.DMP(50).fit(reach())

    def e_nominal():
        r = warm(euclid.runner(), 0.001)
        return lambda: r.step(0.001)

    def e_stop():
        r = euclid.runner()
        y = r.state.y + 0.01
        warm(r, 0.001, y=y)
        return lambda: r.step(0.001, y=y)

    def e_goal():
        r = warm(euclid.runner(), 0.001)
        r.goal = euclid.goal + 0.1
        warm(r, 0.001)
        return lambda: r.step(0.001)

    prepares = (e_nominal, e_goal, e_stop)
    base, filt, stop = interleaved(prepares, 1000)
    filt1, stop1 = per_step(prepares)
    lines.append(
        f"| Euclidean 3-D | {base * 1e6:.1f} us | {filt:.2f} | {stop:.2f} | {filt1:.2f} | "
        f"{stop1:.2f} |"
    )
    spaces = [
        ("UnitQuaternion", lambda: dk.DMP(30, space=UnitQuaternion()).fit((T, quats()))),
        ("SO3", lambda: dk.DMP(30, space=SO3()).fit((T, quats_to_mats(quats())))),
        ("Pose", lambda: dk.DMP(30, space=Pose()).fit((T, poses()))),
        ("SPD(3)", lambda: dk.DMP(30, space=SPD(3)).fit((T, spds()))),
    ]
    for name, make in spaces:
        base, filt, stop, filt1, stop1 = manifold_ratios(make())
        lines.append(
            f"| {name} | {base * 1e6:.1f} us | {filt:.2f} | {stop:.2f} | {filt1:.2f} | "
            f"{stop1:.2f} |"
        )
    return lines


def quats_to_mats(q):
    from dmpkit.spaces import quat_to_rotation

    return quat_to_rotation(q).as_matrix()


if __name__ == "__main__":
    # ``--ratios``: only the step-time table (seconds instead of minutes)
    print("\n".join(ratio_table() if "--ratios" in sys.argv else run()))

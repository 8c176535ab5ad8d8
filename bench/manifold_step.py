"""Step time of the manifold runners (issue 9 item 3, issue 10's control tick), as ratios to a
plain 3-D Euclidean runner's nominal step in the same process.

Every runner is warmed up by two steps (the first steps build tables; steps 3.. are timed);
the variants step in turn, one single step each, 400 steps on fresh runners per round, 6
rounds, and the table gives the medians of the single-step times, so that a change of the
machine's load enters every variant alike. Rows: the nominal step, a step with a measured
point (phase stopping: the robot tracks the command, ``y`` = the last commanded point, as
in the robot's control tick; and a point held off the command), and a step while the goal
filter moves the goal. The second table splits the steps (a second pass, the methods
``step`` calls timed each, which adds their call overhead to the parts; against a Euclidean
step timed in that pass) into:
moving the goal (the inner runner's re-anchoring in brackets), mapping the measured point to
tangent coordinates, the inner Euclidean step on the tangent coordinates (6-D for poses and
SPD(3) matrices, 3-D for rotations) and the map of its output to the manifold (point,
velocity, acceleration), and the steps the C kernel (``dmpkit._rotation_kernel``) makes in one
call for quaternions and poses (nominal and goal-filter steps: all parts; a measured step's
tangent, inner step and output map are one call too, counted as the inner step); the Ude
runners (quaternion dynamics integrated directly, no inner runner) only in the first table.

Run alone: ``python bench/manifold_step.py``.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import closed_loop as cl  # noqa: E402

import dmpkit as dk  # noqa: E402
from dmpkit.manifold import ManifoldRunner  # noqa: E402
from dmpkit.runner import Runner  # noqa: E402
from dmpkit.spaces import SO3, SPD, Pose, UnitQuaternion  # noqa: E402

DT = 0.001
N_STEPS = 400
ROUNDS = 6


def _models():
    quats = cl.quats()
    return {
        "Pose": dk.DMP(30, space=Pose()).fit((cl.T, cl.poses())),
        "UnitQuaternion": dk.DMP(30, space=UnitQuaternion()).fit((cl.T, quats)),
        "SO3": dk.DMP(30, space=SO3()).fit((cl.T, cl.quats_to_mats(quats))),
        "SPD(3)": dk.DMP(30, space=SPD(3)).fit((cl.T, cl.spds())),
        "UnitQuaternion, Ude": dk.DMP(30, "ude", space=UnitQuaternion()).fit((cl.T, quats)),
        "SO3, Ude": dk.DMP(30, "ude", space=SO3()).fit((cl.T, cl.quats_to_mats(quats))),
    }


def _variants(dmp, euclid):
    """Fresh runners, warmed up: name -> (runner, measured point or None, follow)."""
    e = cl.warm(euclid.runner(), DT)
    out = {"euclidean": (e, None, False)}
    out["nominal"] = (cl.warm(dmp.runner(), DT), None, False)
    out["measured, tracking"] = (cl.warm(dmp.runner(), DT), True, True)
    r = dmp.runner()
    y = cl.off_point(dmp, r.step(DT).y)
    out["measured, held off"] = (cl.warm(r, DT, y=y), y, False)
    r = cl.warm(dmp.runner(), DT)
    r.goal = cl.other_goal(dmp)
    out["goal filter"] = (cl.warm(r, DT), None, False)
    return out


_PARTS = {  # part -> methods of the manifold runner (m) and of its inner runner (i)
    "move": (("m", "_move_goal"),),
    "tangent": (("m", "_measured_floats"), ("m", "_tangent_of_measured")),
    "inner": (("i", "step"), ("i", "_step_moving_lists"), ("i", "_step_measured_lists")),
    "output": (("m", "_convert"), ("m", "_convert_floats"), ("m", "_convert_spd")),
    "kernel": (("m", "_step_goal_kernel"), ("i", "_step_nominal_kernel")),
}


def _instrument(r, clock):
    """Wrap the methods :meth:`ManifoldRunner.step` calls (on this runner only) so that a
    step adds its time in each part to ``acc``; calls nested in a timed one are not counted
    again. Returns ``acc`` (part -> seconds of the current step)."""
    acc = dict.fromkeys(_PARTS, 0.0)
    depth = [0]

    def wrap(part, f):
        def timed(*args, **kwargs):
            if depth[0]:
                return f(*args, **kwargs)
            depth[0] = 1
            t0 = clock()
            try:
                return f(*args, **kwargs)
            finally:
                acc[part] += clock() - t0
                depth[0] = 0

        return timed

    for part, methods in _PARTS.items():
        for owner, name in methods:
            obj = r if owner == "m" else r._inner
            f = getattr(obj, name, None)
            if f is not None:
                setattr(obj, name, wrap(part, f))
    return acc


def measure(dmp, euclid):
    """Median single-step times (s) of every variant (``step`` itself) and of the parts of
    each (a second pass, the step taken apart as :func:`_parts` does)."""
    clock = time.perf_counter
    reanchor = []
    original = Runner._reanchor_moving_floats

    def timed(self, *args):
        t0 = clock()
        original(self, *args)
        reanchor.append(clock() - t0)

    totals, parts, base = {}, {}, []
    for _ in range(ROUNDS):
        runs = _variants(dmp, euclid)
        for _ in range(N_STEPS):
            for name, (r, y, follow) in runs.items():
                if follow:
                    y = r.state.y
                t0 = clock()
                if y is None:
                    r.step(DT)
                else:
                    r.step(DT, y=y)
                totals.setdefault(name, []).append(clock() - t0)
    Runner._reanchor_moving_floats = timed
    try:
        for _ in range(ROUNDS // 2 if isinstance(dmp.runner(), ManifoldRunner) else 0):
            runs = _variants(dmp, euclid)
            e = runs.pop("euclidean")[0]
            accs = {name: _instrument(r, clock) for name, (r, _, _) in runs.items()}
            for _ in range(N_STEPS):
                t0 = clock()
                e.step(DT)
                base.append(clock() - t0)
                for name, (r, y, follow) in runs.items():
                    acc = accs[name]
                    for k in acc:
                        acc[k] = 0.0
                    if follow:
                        y = r.state.y
                    if y is None:
                        r.step(DT)
                    else:
                        r.step(DT, y=y)
                    out = parts.setdefault(name, ([], [], [], [], []))
                    for k, v in enumerate(acc.values()):
                        out[k].append(v)
    finally:
        Runner._reanchor_moving_floats = original
    med = statistics.median
    scale = med(totals["euclidean"]) / med(base) if base else 1.0  # parts: their own base
    return (
        {k: med(v) for k, v in totals.items()},
        {k: [med(p) * scale for p in v] for k, v in parts.items()},
        med(reanchor) * scale if reanchor else 0.0,
    )


def run() -> list[str]:
    euclid = dk.DMP(50).fit(cl.reach())
    lines = ["## Manifold runner steps against a plain Euclidean step", ""]
    lines += [__doc__.split("\n\n")[1].replace("\n", " "), ""]
    lines += [
        "| runner | Euclidean 3-D nominal | nominal | measured, tracking | measured, held off "
        "| goal filter | goal filter / nominal | measured (tracking) / nominal |",
        "|---|---|---|---|---|---|---|---|",
    ]
    split = []
    for name, dmp in _models().items():
        tot, parts, re = measure(dmp, euclid)
        b = tot["euclidean"]
        x = {k: v / b for k, v in tot.items()}
        lines.append(
            f"| {name} | {b * 1e6:.1f} us | {x['nominal']:.2f}x | {x['measured, tracking']:.2f}x "
            f"| {x['measured, held off']:.2f}x | {x['goal filter']:.2f}x "
            f"| {tot['goal filter'] / tot['nominal']:.2f} "
            f"| {tot['measured, tracking'] / tot['nominal']:.2f} |"
        )
        for variant, (mv, tm, inner, conv, kern) in parts.items():
            # the re-anchoring's time where the goal is moved in Python (not by the kernel)
            shown = variant == "goal filter" and mv > 0
            move = f"{mv / b:.2f}x" + (f" ({re / b:.2f}x)" if shown else "")
            split.append(
                f"| {name}, {variant} | {move} | {tm / b:.2f}x | {inner / b:.2f}x "
                f"| {conv / b:.2f}x | {kern / b:.2f}x |"
            )
    lines += [
        "",
        "Parts of the steps (medians, of the Euclidean 3-D nominal step):",
        "",
        "| runner, step | move goal (inner re-anchoring) | measured point to tangent "
        "| inner Euclidean step | output map | C kernel step |",
        "|---|---|---|---|---|---|",
    ]
    return lines + split


if __name__ == "__main__":
    print("\n".join(run()))

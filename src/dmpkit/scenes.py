"""The demo scenes of ``dmpkit demo``: each learns, generalizes, draws a figure and measures.

Every scene takes the matplotlib module ``plt``, an output folder and ``n_basis``, writes its
figure (and models) there and returns rows for the error table. :func:`run_demo` runs them all and
writes ``errors.md`` / ``errors.csv``; the command line only parses its arguments and calls it.

* :func:`lasa_scene`: LASA handwriting shapes reproduced, sent to new goals, slowed down.
* :func:`obstacle_scene`: a LASA shape around one and three obstacles, both couplings.
* :func:`rhythmic_sequence_scene`: a rhythmic DMP with online changes; pick and place.
* :func:`orientation_scene`: Ude et al. 2014 experiment 1 and a pose DMP.
* :func:`robot_scene`: ``dmpkit.robot.scenes.demo_scene(output_dir)`` when the ``robot``
  extra is installed; one line saying so otherwise.
* :func:`learning_scene`: ``dmpkit.learning.scenes.demo_scene(output_dir)`` (GMR and variable
  stiffness) when the ``learning`` extra is installed; one line saying so otherwise.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np

from .couplings import ObstacleAvoidance, PotentialField
from .datasets import UDE_EXPERIMENT_1 as UDE
from .datasets import lasa, lasa_names, ude_experiment_1
from .dmp import DMP
from .errors import InvalidInputError
from .plotting import plot_paths, require_matplotlib, save_figure
from .progress import Progress
from .rhythmic import RhythmicDMP
from .sequence import pick_and_place
from .spaces import Pose, UnitQuaternion, quat_exp, quat_multiply
from .trajectory import Trajectory

__all__ = [
    "DEMO_SHAPES",
    "run_demo",
    "lasa_scene",
    "obstacle_scene",
    "rhythmic_sequence_scene",
    "orientation_scene",
    "robot_scene",
    "learning_scene",
    "optional_scene",
]

DEMO_SHAPES = ("Angle", "GShape", "Sshape", "Worm", "heee", "Snake")
#: the optional robot scene (``robot`` extra), looked up by name
ROBOT_SCENES = "dmpkit.robot.scenes"
LEARNING_SCENES = "dmpkit.learning.scenes"


def run_demo(output, shapes=None, n_basis: int = 50, *, echo=print) -> dict:
    """Run every scene into the folder ``output``; write ``errors.md`` and ``errors.csv``.

    Parameters
    ----------
    output : str or Path
        Created if absent; files in it are replaced.
    shapes : list of str, optional
        LASA shapes (default: :data:`DEMO_SHAPES`).
    n_basis : int
    echo : callable
        Where one-line notes go (the robot scene's "extra missing").

    Returns
    -------
    dict
        ``table`` (the markdown of ``errors.md``), ``figures`` and ``models`` (paths written).
    """
    plt = require_matplotlib()
    out = Path(output)
    shapes = list(shapes or DEMO_SHAPES)
    # the arguments are checked before the folder is made: a typo leaves nothing behind
    DMP(n_basis=n_basis)
    known = lasa_names()
    for name in shapes:
        if name not in known:
            raise InvalidInputError(
                f"shapes: {name!r} is not a LASA shape (one of {', '.join(known)})"
            )
    out.mkdir(parents=True, exist_ok=True)
    (out / "models").mkdir(exist_ok=True)
    rows = lasa_scene(plt, out, shapes, n_basis)
    obstacle_rows = obstacle_scene(plt, out, n_basis)
    extra_rows = rhythmic_sequence_scene(plt, out, n_basis)
    extra_rows += orientation_scene(plt, out, n_basis)
    extra_rows += robot_scene(out, echo=echo)
    extra_rows += learning_scene(out, echo=echo)
    lines = [
        "| shape | n_basis | reproduction error / extent | goal error / extent | time-scaling error / extent |",
        "|---|---|---|---|---|",
    ]
    lines += [f"| {n} | {b} | {e:.2e} | {g:.2e} | {s:.2e} |" for n, b, e, g, s in rows]
    table = "\n".join(lines) + "\n"
    table += "\n| obstacle scene | coupling | min clearance / extent | goal error / extent |\n"
    table += "|---|---|---|---|\n"
    table += "".join(f"| {a} | {b} | {c:.3f} | {d:.1e} |\n" for a, b, c, d in obstacle_rows)
    table += "\n| primitive | check | value |\n|---|---|---|\n"
    table += "".join(f"| {a} | {b} | {c:.2e} |\n" for a, b, c in extra_rows)
    (out / "errors.md").write_text(table, encoding="utf-8")
    with open(out / "errors.csv", "w", encoding="utf-8") as f:
        f.write("shape,n_basis,reproduction_error,goal_error,time_scaling_error\n")
        for n, b, e, g, s in rows:
            f.write(f"{n},{b},{e:.6e},{g:.6e},{s:.6e}\n")
    return {
        "table": table,
        "figures": sorted(out.glob("*.png")),
        "errors": [out / "errors.md", out / "errors.csv"],
        "models": [out / "models" / f"{name}.json" for name in shapes],
    }


def lasa_scene(plt, out, shapes, n_basis=50):
    """LASA shapes: reproduction, four new goals, twice the duration; one model file each."""
    out = Path(out)
    progress = Progress(len(shapes))
    rows = []
    fig, axes = plt.subplots(2, len(shapes), figsize=(2.6 * len(shapes), 5.4))
    axes = np.atleast_2d(axes).reshape(2, len(shapes))
    rng = np.random.default_rng(0)
    for k, name in enumerate(shapes):
        demos = lasa(name)
        demo = demos[0]
        dmp = DMP(n_basis=n_basis).fit(demo)
        rep = dmp.rollout(t=demo.t)
        err = np.max(np.linalg.norm(rep.y - demo.y, axis=1)) / demo.extent
        # generalize: new goals around the demonstrated one, and a slower, longer movement
        goals = demo.goal + rng.uniform(-0.3, 0.3, size=(4, 2)) * demo.extent
        gen = dmp.rollout(goal=goals, end_time=3.0 * dmp.duration)
        goal_err = np.max(np.linalg.norm(gen.y[:, -1] - goals, axis=1)) / demo.extent
        slow = dmp.rollout(duration=2.0 * dmp.duration)
        # time scaling: the slow movement at twice the time equals the original
        idx = np.arange(0, slow.t.size, 2)
        scale_err = np.max(np.linalg.norm(slow.y[idx] - dmp.rollout().y[: idx.size], axis=1))
        scale_err /= demo.extent
        dmp.save(out / "models" / f"{name}.json", overwrite=True)
        rows.append((name, dmp.n_basis, err, goal_err, scale_err))
        plot_paths(axes[0, k], [demo], [rep], title=f"{name}: reproduction\nmax err {err:.1e}")
        plot_paths(
            axes[1, k], [demo], [gen[i] for i in range(len(goals))], goals=goals, title="new goals"
        )
        progress.update(name)
    save_figure(plt, fig, out / "lasa_demo.png")
    return rows


def robot_scene(out, *, echo=print) -> list:
    """``dmpkit.robot.scenes.demo_scene(out)`` if the robot extra is there, else one line.

    The robot subpackage sits above the core, which never imports it: it is looked up by name.
    Returns the rows (primitive, check, value) the robot scene returns, if any.
    """
    return optional_scene(ROBOT_SCENES, "robot", out, echo=echo)


def learning_scene(out, *, echo=print) -> list:
    """``dmpkit.learning.scenes.demo_scene(out)`` (GMR and variable stiffness on LASA) if the
    ``learning`` extra is there, else one line."""
    return optional_scene(LEARNING_SCENES, "learning", out, echo=echo)


def optional_scene(module_name: str, extra: str, out, *, echo=print) -> list:
    """Run ``module_name.demo_scene(out)`` of a subpackage above the core, looked up by name;
    when it (or its optional dependency) is missing, print one line naming the extra."""
    package = module_name.rsplit(".", 1)[0]
    try:
        module = importlib.import_module(module_name)
        rows = module.demo_scene(Path(out))
    except ImportError as exc:
        absent = isinstance(exc, ModuleNotFoundError) and exc.name in (package, module_name)
        why = "not installed" if absent else str(exc)
        echo(f"{extra} scene skipped ({why}): pip install 'dmpkit[{extra}]'")
        return []
    if not isinstance(rows, list | tuple):
        return []
    return [tuple(r) for r in rows if isinstance(r, list | tuple) and len(r) == 3]


def obstacle_scene(plt, out, n_basis=50):
    """A LASA shape generalized to a new goal around one and around three obstacles."""
    demo = lasa("Sshape")[0]
    dmp = DMP(n_basis=n_basis).fit(demo)
    ext = demo.extent
    goal = dmp.goal + np.array([0.1, -0.15]) * ext
    free = dmp.rollout(goal=goal, end_time=3 * dmp.duration)
    scenes = {
        "one obstacle": free.y[[450]] + np.array([[0.005, 0.0]]) * ext,
        "three obstacles": free.y[[250, 450, 700]] + np.array([[0.005, 0.0]] * 3) * ext,
    }
    radius = 0.04 * ext
    rows = []
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.2))
    for ax, (scene, centres) in zip(axes, scenes.items(), strict=True):
        ax.plot(demo.y[:, 0], demo.y[:, 1], color="0.75", lw=2.5, label="demonstration")
        ax.plot(free.y[:, 0], free.y[:, 1], "k--", lw=1, label="new goal, no coupling")
        couplings = {
            "steering angle": ObstacleAvoidance(
                centres, radius, gamma=3000, distance_scale=0.1 * ext
            ),
            "potential field": PotentialField(centres, radius, strength=ext**2),
        }
        for name, coupling in couplings.items():
            path = dmp.rollout(goal=goal, end_time=3 * dmp.duration, couplings=[coupling])
            ax.plot(path.y[:, 0], path.y[:, 1], lw=1.4, label=name)
            clearance = min(np.min(np.linalg.norm(path.y - c, axis=1)) for c in centres) - radius
            rows.append((scene, name, clearance / ext, np.linalg.norm(path.y[-1] - goal) / ext))
        for c in centres:
            ax.add_patch(plt.Circle(c, radius, color="tab:red", alpha=0.5))
        ax.plot(*goal, "k*", ms=9)
        ax.set_title(f"Sshape, new goal, {scene}", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=7)
    axes[0].legend(fontsize=7, loc="upper right")
    save_figure(plt, fig, out / "obstacles.png")
    return rows


def rhythmic_sequence_scene(plt, out, n_basis=50):
    """A rhythmic movement with online changes, and a pick-and-place sequence."""
    rng = np.random.default_rng(1)
    period = 1.2
    t = np.linspace(0, 3.5 * period, 1200)
    ph = 2 * np.pi * t / period
    clean = np.stack([np.sin(ph) + 0.3 * np.sin(2 * ph), 0.6 * np.cos(ph)], 1)
    demo = Trajectory(t, clean + 0.01 * rng.standard_normal(clean.shape), window=15)
    dmp = RhythmicDMP(n_basis).fit(demo)
    rep = dmp.rollout(demo.duration, demo.sample_time)
    amp = float(np.max(np.ptp(clean, axis=0)) / 2)
    rows = [
        ("rhythmic", "period estimation error (relative)", abs(dmp.period - period) / period),
        ("rhythmic", "reproduction error / amplitude", float(np.max(np.abs(rep.y - clean))) / amp),
    ]
    run = dmp.runner()
    states, marks = [], []
    for k in range(int(8 * period / 0.002)):
        if k == 1500:
            run.period = 0.6 * period
            marks.append(k)
        if k == 2500:
            run.amplitude = 1.6
            marks.append(k)
        if k == 3300:
            run.baseline = dmp.baseline + np.array([0.8, 0.0])
            marks.append(k)
        states.append(run.step(0.002))
    ts = np.array([s.t for s in states])
    ys = np.array([s.y for s in states])
    seq = pick_and_place([0.4, 0.2, 0.05], [0.1, -0.3, 0.1], scheme="carry")
    task, junctions = seq.rollout(0.002, return_junctions=True)
    rest = pick_and_place([0.4, 0.2, 0.05], [0.1, -0.3, 0.1], scheme="rest").rollout(0.002)
    ext = float(np.max(np.ptp(task.y, axis=0)))
    goal_err = max(
        np.linalg.norm(task.y[j - 1] - sg.goal)
        for sg, j in zip(seq.segments, junctions, strict=False)
    )
    peak_a = float(np.max(np.abs(task.ydd)))
    acc_jump = max(float(np.max(np.abs(task.ydd[j] - task.ydd[j - 1]))) for j in junctions)
    rows += [
        ("pick and place (carry)", "worst sub-goal error / extent", goal_err / ext),
        (
            "pick and place (carry)",
            "worst acceleration step at a junction / peak",
            acc_jump / peak_a,
        ),
    ]
    fig = plt.figure(figsize=(12, 4))
    ax1 = fig.add_subplot(1, 3, 1)
    ax1.plot(demo.t, demo.y[:, 0], color="0.7", lw=2.5, label="noisy demonstration")
    ax1.plot(rep.t, rep.y[:, 0], lw=1.2, label="rhythmic DMP")
    ax1.set_title(f"rhythmic: period {dmp.period:.4f} s (true {period})", fontsize=9)
    ax1.legend(fontsize=7)
    ax2 = fig.add_subplot(1, 3, 2)
    ax2.plot(ts, ys[:, 0], lw=1.0)
    for k, label in zip(marks, ("faster", "larger", "shifted"), strict=True):
        ax2.axvline(ts[k], color="k", ls=":", lw=0.8)
        ax2.text(ts[k], 1.9, label, fontsize=7)
    ax2.set_title("online period, amplitude, baseline changes", fontsize=9)
    ax3 = fig.add_subplot(1, 3, 3, projection="3d")
    # the two schemes take the same path (within 2 mm here) at different speeds: the grey
    # line is drawn wider so that it shows around the blue one, the durations in the title
    ax3.plot(*rest.y.T, color="0.7", lw=4.0, label=f"rest-to-rest ({rest.t[-1]:.1f} s)")
    ax3.plot(*task.y.T, lw=1.2, label=f"carry-over, blended ({task.t[-1]:.1f} s)")
    for sg in seq.segments:
        ax3.scatter(*sg.goal, color="k", s=12)
    ax3.set_title("pick and place: 5 primitives, one path", fontsize=9)
    ax3.legend(fontsize=7)
    save_figure(plt, fig, out / "rhythmic_sequence.png")
    return rows


def orientation_scene(plt, out, n_basis=50):
    """Ude et al. 2014 experiment 1, and a pose demonstration generalized to a new goal pose."""
    sp = UnitQuaternion()
    t, demo, q0, g = ude_experiment_1()
    runs = {}
    for form in ("ude", "goal_tangent"):
        dmp = DMP(
            UDE["n_basis"],
            form,
            space=sp,
            alpha=UDE["alpha"],
            beta=UDE["beta"],
            alpha_phase=UDE["alpha_phase"],
        ).fit((t, demo))
        runs[form] = dmp.rollout(end_time=2 * 3.5, dt=0.005)
    rows = [
        (f"Ude experiment 1 ({f})", "final angle to g [rad]", float(sp.distance(r.y[-1], g)))
        for f, r in runs.items()
    ]
    # a pose demonstration generalized to a new goal pose
    tp = np.linspace(0, 2.0, 1000)
    sp_ = tp / 2.0
    mj = 10 * sp_**3 - 15 * sp_**4 + 6 * sp_**5
    quats = quat_multiply(quat_exp(np.outer(mj, [0.5, 1.0, -1.2])), quat_exp([0.1, 0.2, 0.3]))
    pos = np.outer(mj, [0.3, -0.2, 0.4]) + 0.05 * np.sin(np.pi * sp_)[:, None]
    pose = np.concatenate([pos, quats], axis=1)
    pdmp = DMP(n_basis, space=Pose()).fit((tp, pose))
    goal = pose[-1].copy()
    goal[:3] += [0.15, 0.2, -0.1]
    goal[3:] = quat_multiply(quat_exp([0.0, 1.2, 0.4]), goal[3:])
    gen = pdmp.rollout(goal=goal, end_time=2 * pdmp.duration)
    rep = pdmp.rollout(t=tp)
    rows.append(
        (
            "pose",
            "reproduction: worst orientation error [rad]",
            float(np.max(sp.distance(rep.quaternions, quats))),
        )
    )
    rows.append(
        (
            "pose",
            "new goal: final position error",
            float(np.linalg.norm(gen.positions[-1] - goal[:3])),
        )
    )
    rows.append(
        (
            "pose",
            "new goal: final orientation error [rad]",
            float(sp.distance(gen.quaternions[-1], goal[3:])),
        )
    )
    fig = plt.figure(figsize=(12, 4))
    ax = fig.add_subplot(1, 3, 1)
    g_shown = g if float(runs["ude"].y[-1] @ g) >= 0 else -g  # q and -q: the same rotation
    for k, name in enumerate("wxyz"):
        ax.plot(t, demo[:, k], color="0.75", lw=2.5)
        ax.plot(runs["ude"].t, runs["ude"].y[:, k], lw=1.2, label=f"q{name} (Ude)")
        ax.plot(runs["goal_tangent"].t, runs["goal_tangent"].y[:, k], "k:", lw=1.0)
        ax.plot(runs["ude"].t[-1], g_shown[k], "k*", ms=6)
    ax.set_title("Ude et al. 2014 exp. 1: Ude (colour), goal-tangent (dotted), g (*)", fontsize=9)
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=7)
    ax3 = fig.add_subplot(1, 3, 2, projection="3d")
    ax3.plot(*pos.T, color="0.7", lw=2.5, label="demonstration")
    ax3.plot(*gen.positions.T, lw=1.2, label="new goal pose")
    ax3.scatter(*goal[:3], color="k", s=15)
    ax3.set_title("pose DMP: positions", fontsize=9)
    ax3.legend(fontsize=7)
    ax4 = fig.add_subplot(1, 3, 3)
    ax4.plot(
        gen.t, sp.distance(gen.quaternions, goal[3:]), label="angle to the new goal orientation"
    )
    ax4.plot(
        gen.t, np.linalg.norm(gen.angular_velocity, axis=1), label="|angular velocity| [rad/s]"
    )
    ax4.set_xlabel("t [s]")
    ax4.set_title("pose DMP: orientation", fontsize=9)
    ax4.legend(fontsize=7)
    save_figure(plt, fig, out / "orientation.png")
    return rows

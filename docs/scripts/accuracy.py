"""Accuracy tables in the form of REFERENCES.md section 9 (seed 001's tables).

Writes docs/accuracy.md: reproduction error by number of basis functions, by sample time and
by duration scaling, for dmpkit and (when installed, ``make bench`` installs it)
movement_primitives 0.9.1 on the same demonstration. Run: ``make docs`` or
``python docs/scripts/accuracy.py --output docs/accuracy.md``.

Error: maximum over samples of the position error, divided by the movement's extent. The
demonstration is an analytic smooth 3-D reach (minimum jerk plus sines), so the reference at
any time is exact.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "src"))

import dmpkit as dk  # noqa: E402

DURATION = 1.5
GOAL = np.array([0.4, 0.1, -0.2])


def demo_function(t, duration=DURATION):
    s = np.clip(t / duration, 0, 1)
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5
    y = np.outer(shape, GOAL)
    y += 0.08 * (np.sin(np.pi * s) ** 2)[:, None] * np.sin(np.outer(2 * np.pi * s, [1, 2, 3]) + 0.3)
    return y


def extent():
    y = demo_function(np.linspace(0, DURATION, 10001))
    return float(np.max(np.ptp(y, axis=0)))


def err(y, ref):
    return float(np.max(np.linalg.norm(y - ref, axis=1)) / extent())


def ours_by_basis(n_basis, n=1000):
    t = np.linspace(0, DURATION, n)
    dmp = dk.DMP(n_basis).fit(dk.Trajectory(t, demo_function(t)))
    return err(dmp.rollout().y, demo_function(t))


def ours_by_dt(dt, n_basis=50):
    t = np.linspace(0, DURATION, 1000)
    dmp = dk.DMP(n_basis).fit(dk.Trajectory(t, demo_function(t)))
    out = dmp.rollout(dt=dt)
    return err(out.y, demo_function(out.t))


def ours_by_tau(factor, n_basis=50):
    t = np.linspace(0, DURATION, 1000)
    dmp = dk.DMP(n_basis).fit(dk.Trajectory(t, demo_function(t)))
    out = dmp.rollout(duration=factor * DURATION, dt=0.001 * factor)
    return err(out.y, demo_function(out.t / factor))


def ours_by_method(method, case, n_basis=50):
    """Error of a fit from a recording of the demonstration, against the exact movement
    (for the noisy recording the median over 8 noise draws)."""
    errors = []
    for seed in range(8 if case == "noise 0.1 %" else 1):
        rng = np.random.default_rng(seed)
        n = 100 if case == "100 samples" else 1000
        t = np.linspace(0, DURATION, n)
        if case == "non-uniform":  # every sample time jittered by up to 40 % of the step
            t[1:-1] += 0.4 * DURATION / (n - 1) * rng.uniform(-1, 1, n - 2)
        y = demo_function(t)
        if case == "noise 0.1 %":
            y = y + 1e-3 * extent() * rng.standard_normal(y.shape)
        dmp = dk.DMP(n_basis, method=method).fit(dk.Trajectory(t, y))
        dense = np.linspace(0, DURATION, 3001)
        errors.append(err(dmp.rollout(t=dense).y, demo_function(dense)))
    return float(np.median(errors))


def mp_available():
    try:
        import movement_primitives.dmp  # noqa: F401
    except ImportError:
        return False
    return True


def mp_run(n_basis=50, dt=0.001, factor=1.0, n=1000):
    from movement_primitives.dmp import DMP

    t = np.linspace(0, DURATION, n)
    d = DMP(n_dims=3, execution_time=DURATION, dt=t[1] - t[0], n_weights_per_dim=n_basis)
    d.imitate(t, demo_function(t))
    d.configure(start_y=demo_function(t)[0], goal_y=demo_function(t)[-1])
    d.dt_ = dt  # output sample time (it integrates internally with int_dt = 1 ms)
    d.execution_time_ = factor * DURATION
    tt, yy = d.open_loop()
    return err(yy, demo_function(tt / factor))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--output", default="docs/accuracy.md")
    args = parser.parse_args()
    mp = mp_available()
    head = "| {} | dmpkit |" + (" movement_primitives 0.9.1 |" if mp else "")
    sep = "|---|---|" + ("---|" if mp else "")
    lines = [
        "# Accuracy",
        "",
        "Made by `python docs/scripts/accuracy.py` (also `make docs`). Error = max position error "
        "/ extent against the analytic demonstration (1000 samples, 1.5 s, 3-D minimum jerk plus "
        "sines). Seed 001's figures (REFERENCES.md 9) are given for comparison; they are for another "
        "demonstration, so only their trend compares.",
    ]

    def table(title, label, rows):
        """A section comparing dmpkit, movement_primitives and seed 001 row by row; ``rows``
        holds (value, dmpkit error, movement_primitives arguments, seed 001 figure)."""
        lines.extend(["", title, "", head.format(label) + " seed 001 |", sep + "---|"])
        for value, ours, mp_kwargs, seed in rows:
            row = f"| {value} | {ours:.2e} |"
            if mp:
                row += f" {mp_run(**mp_kwargs):.2e} |"
            lines.append(row + f" {seed} |")

    seed_basis = {10: 0.093, 30: 0.038, 50: 0.021, 100: 0.009, 500: 0.002}
    table(
        "## By number of basis functions (dt = demonstration's, duration unchanged)",
        "n_basis",
        [
            (n, ours_by_basis(n), {"n_basis": n}, seed_basis.get(n, ""))
            for n in (10, 30, 50, 100, 200, 500)
        ],
    )
    seed_dt = {0.05: 0.062, 0.01: 0.017, 0.005: 0.011, 0.001: 0.007}
    table(
        "## By sample time of the rollout (50 basis functions)",
        "dt [s]",
        [(dt, ours_by_dt(dt), {"dt": dt}, seed_dt[dt]) for dt in (0.05, 0.01, 0.005, 0.001)],
    )
    seed_tau = {0.1: 0.007, 1: 0.007, 10: 0.010, 12: 0.036, 15: 0.292}
    table(
        "## By duration scaling factor (50 basis functions, dt = 1 ms x factor)",
        "factor",
        [
            (f, ours_by_tau(f), {"dt": 0.001 * f, "factor": f}, seed_tau[f])
            for f in (0.1, 1, 10, 12, 15)
        ],
    )
    cases = ("clean", "100 samples", "non-uniform", "noise 0.1 %")
    lines += [
        "",
        "## By learning method (50 basis functions, error on a dense grid against the exact "
        "movement)",
        "",
        "Recordings of the same movement: 1000 uniform samples; 100 samples; 1000 samples at "
        "jittered times; 1000 samples with Gaussian noise of 0.1 % of the extent (median of 8 "
        "draws).",
        "",
        "| method | " + " | ".join(cases) + " |",
        "|---|" + "---|" * len(cases),
    ]
    for method in ("trajectory", "ridge", "lwr"):
        lines.append(
            f"| {method} | " + " | ".join(f"{ours_by_method(method, c):.2e}" for c in cases) + " |"
        )
    lines += [
        "",
        "dmpkit's error does not change with dt or duration: rollouts are the exact solution of the",
        "linear transformation system (matrix exponential, tabulated forcing response), sampled at",
        "the requested times. The remaining error is the approximation of the demonstration by",
        "n_basis Gaussians, which falls as n_basis grows.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    Path(args.output).write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()

"""Policy improvement in physics: a Panda learns to reach over a sphere in pybullet.

Run: python examples/policy_pybullet.py [--updates 3] [--rollouts 6] [--workers 2] [--png F]

The hand (pointing down) must go from (0.45, -0.25, 0.12) to (0.45, 0.25, 0.12) m. A fixed
sphere of radius 7 cm stands on the table halfway, its top at 0.13 m: the demonstrated
straight line runs through it. A 3-D position DMP (5 basis functions per axis, 15 weights)
is executed closed loop by :func:`dmpkit.robot.execute.execute` (WDLS IK at 120 Hz, the
Panda's joint motors in pybullet physics at 240 Hz, DIRECT mode). The cost of one rollout
comes from the simulation:

    J = w_c * contact impulse (N s: the normal forces between robot and sphere, summed over
        the physics ticks, times the tick)
        + w_d * |tip(T) - target| (m, measured at the end)
        + w_e * mean |x_d''|^2 (effort: the commanded tip acceleration)

Every rollout builds its own pybullet world (one client per call, in whatever process runs
it), so the rollouts of one update run in parallel through a ``ProcessPoolExecutor`` and the
search equals the serial one exactly for the same seed (pybullet is deterministic from a
restored state). PI-BB over the weights, 6 rollouts per update, decaying exploration.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from dmpkit import DMP, Trajectory

START = np.array([0.45, -0.25, 0.12])
TARGET = np.array([0.45, 0.25, 0.12])
SPHERE = (np.array([0.45, 0.0, 0.06]), 0.07)  # centre, radius: top at 0.13 m
DURATION = 0.8  # s
SETTLE = 0.2  # s after the duration before the end point is measured
SOLVER_ITERATIONS = 50  # pybullet's default (the robot scenes use 150 for firm grasps)
_CACHE: dict = {}  # per process: the pybullet world, saved at the start
_INHERITED: list = []


def _straight_line(n=120):
    t = np.linspace(0.0, DURATION, n)
    s = t / DURATION
    s = 10 * s**3 - 15 * s**4 + 6 * s**5
    return Trajectory(t, START + s[:, None] * (TARGET - START))


class ReachOverSphere:
    """Picklable per-vector cost: theta (the DMP's 15 weights) -> cost from the physics.

    Parameters
    ----------
    n_basis : int, default 5
    contact_weight, distance_weight, effort_weight : float
        ``w_c`` (per N s), ``w_d`` (per m), ``w_e`` (per (m/s^2)^2).
    """

    def __init__(self, n_basis=5, contact_weight=1.0, distance_weight=10.0, effort_weight=1e-3):
        self.n_basis = n_basis
        self.weights = (contact_weight, distance_weight, effort_weight)
        self.demo = _straight_line()
        self.initial = DMP(n_basis).fit(self.demo).weights.ravel().copy()

    def _world(self):
        """This process's pybullet world, built once: the Panda at the start pose and the
        sphere, saved with ``saveState``; every rollout starts from ``restoreState``, so a
        rollout does not depend on the ones before it in this process (tested: the same
        costs serially and in 2 worker processes, whatever the order)."""
        if _CACHE.get("pid") != os.getpid():  # a new process (a forked worker too): its own
            _INHERITED.append(dict(_CACHE))  # the parent's world: not closed from here
            _CACHE.clear()
            import pybullet

            from dmpkit.robot.ik import solve_pose
            from dmpkit.robot.models import panda
            from dmpkit.robot.scenes import DOWN
            from dmpkit.robot.sim import PANDA_HOME, PybulletArm, Simulation

            kin = panda(tip="panda_grasptarget")
            q0 = solve_pose(kin, np.concatenate([START, DOWN]), PANDA_HOME).q
            sim = Simulation(table=False, solver_iterations=SOLVER_ITERATIONS)
            arm = PybulletArm(sim, kinematics=kin, q0=q0)
            sphere = sim.add_sphere(SPHERE[0], SPHERE[1], collide=True)
            state = pybullet.saveState(physicsClientId=sim.client)
            dmp = DMP(self.n_basis).fit(self.demo)  # its weights are set for every rollout
            _CACHE.update(
                sim=sim, arm=arm, sphere=sphere, state=state, q0=q0, dmp=dmp, pid=os.getpid()
            )
        return _CACHE

    def run(self, theta):
        """Execute the DMP with weights ``theta`` from the saved start: (cost parts, log)."""
        import pybullet

        from dmpkit.robot.execute import execute
        from dmpkit.robot.ik import WDLS
        from dmpkit.robot.scenes import CONTROL_DT, DOWN, Oriented

        w = self._world()
        sim, arm, sphere = w["sim"], w["arm"], w["sphere"]
        pybullet.restoreState(w["state"], physicsClientId=sim.client)
        arm.reset(w["q0"])  # the motors' targets too (restoreState keeps the last ones)
        dmp = w["dmp"]
        dmp.weights = np.asarray(theta, dtype=float).reshape(dmp.weights.shape)
        impulse = 0.0

        def contact(t, state, robot):
            nonlocal impulse
            impulse += sum(c["force"] for c in sim.contacts(arm.body, sphere)) * CONTROL_DT
            return False

        log = execute(
            Oriented(dmp.runner(start=START), DOWN),
            arm,
            WDLS(arm.kinematics, task="pose", posture_gain=1.0),
            CONTROL_DT,
            end_time=DURATION + SETTLE,
            feedback=False,  # the DMP keeps its clock; the arm tracks it (or is blocked)
            callback=contact,
        )
        acc = np.diff(log.commanded[:, :3], 2, axis=0) / CONTROL_DT**2
        parts = {
            "contact_impulse": impulse,
            "end_distance": float(np.linalg.norm(log.measured[-1, :3] - TARGET)),
            "effort": float(np.mean(np.sum(acc**2, axis=1))),
        }
        return parts, log

    def __call__(self, theta) -> float:
        parts, _ = self.run(theta)
        wc, wd, we = self.weights
        return wc * parts["contact_impulse"] + wd * parts["end_distance"] + we * parts["effort"]


def search(n_updates=3, n_rollouts=6, workers=2, seed=0, sigma=0.3, progress=True):
    """The policy search; ``workers=0`` runs serially in this process."""
    from concurrent.futures import ProcessPoolExecutor

    from dmpkit.learning import PIBB, optimize

    task = ReachOverSphere()
    opt = PIBB(task.initial, sigma, n_rollouts, decay=0.85, seed=seed)
    if workers:
        with ProcessPoolExecutor(workers) as pool:
            result = optimize(opt, task, n_updates, executor=pool, progress=progress)
    else:
        result = optimize(opt, task, n_updates, progress=progress)
    return task, result


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    ap.add_argument("--updates", type=int, default=3)
    ap.add_argument("--rollouts", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--png", help="write the learning curve there")
    args, _ = ap.parse_known_args()  # (tests/test_examples.py runs it under pytest's argv)
    t0 = time.perf_counter()
    task, result = search(args.updates, args.rollouts, args.workers, args.seed)
    wall = time.perf_counter() - t0
    before, _ = task.run(task.initial)
    after, _ = task.run(result.mean)
    print(
        f"{args.updates} updates x {args.rollouts} rollouts, {args.workers} workers: {wall:.1f} s"
    )
    print(f"cost of the mean: {result.mean_costs[0]:.3g} -> {result.final_mean_cost:.3g}")
    for key in before:
        print(f"  {key:16s} {before[key]:10.4g} -> {after[key]:10.4g}")
    if args.png:
        result.plot(args.png, label="PI-BB, reach over a sphere")
        print("wrote", args.png)


if __name__ == "__main__":
    main()

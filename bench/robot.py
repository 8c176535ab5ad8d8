"""Robot control tick: DMP step + WDLS IK with forward kinematics and Jacobian on the Panda,
side by side with movement_primitives' kinematics (``Kinematics(urdf).create_chain(...)``,
``forward`` and ``inverse``) in the same process.

Each timed round starts ``SETTLE`` s after its runner was built, once OpenBLAS's worker threads
(woken by the fit and the runner's set-up) have stopped spinning: their CPU time would otherwise
be counted as the tick's (20-25 us of a 2000-tick round here).

Run alone: ``python bench/robot.py`` (needs the ``robot`` and ``bench`` extras; movement_primitives'
kinematics also needs numba). Times are the fastest of several rounds of this process's CPU time
(``time.process_time``), so time the scheduler gives to other processes on a shared machine is
not counted; the ratios to a plain runner step measured in the same run are the robust figure.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

import dmpkit as dk  # noqa: E402
from dmpkit.spaces import Pose, quat_exp, quat_multiply  # noqa: E402

DT = 0.001
DURATION = 2.0


def _median(fn, repeat=7, number=None, budget=0.3):
    fn()
    if number is None:
        t0 = time.process_time()
        fn()
        one = max(time.process_time() - t0, 1e-7)
        number = max(1, int(budget / repeat / one))
    rounds = []
    for _ in range(repeat):
        t0 = time.process_time()
        for _ in range(number):
            fn()
        rounds.append((time.process_time() - t0) / number)
    return min(rounds)


SETTLE = 0.15  # s: OpenBLAS's worker threads busy-wait about 0.1 s after a threaded call


def _round(prepare, n_steps):
    """Seconds per call of ``n_steps`` calls of the step ``prepare()`` returns (a fresh one).

    ``prepare`` builds a runner (threaded BLAS in the fit of its step matrices); OpenBLAS's
    worker threads then spin for about 0.1 s, and ``process_time`` counts their CPU time as
    this process's: the round starts after they have gone idle."""
    step = prepare()
    time.sleep(SETTLE)
    t0 = time.process_time()
    for _ in range(n_steps):
        step()
    return (time.process_time() - t0) / n_steps


def _per_step(prepare, n_steps, repeat=5):
    """Fastest seconds per call of the step ``prepare()`` returns, a fresh one per round
    (``prepare`` warms its runner up: the steps timed are steps 3..N)."""
    _round(prepare, n_steps)
    return min(_round(prepare, n_steps) for _ in range(repeat))


def pose_dmp(arm):
    """A Pose DMP from the Panda's ready pose: 0.2 m and 0.6 rad in 2 s (a demonstration)."""
    x0 = arm.forward(arm.home)
    t = np.linspace(0.0, DURATION, 501)
    s = 0.5 - 0.5 * np.cos(np.pi * t / DURATION)
    pos = x0[:3] + np.stack([0.15 * s, 0.2 * np.sin(np.pi * s), -0.1 * s], 1)
    quat = quat_multiply(quat_exp(np.stack([0.3 * s, -0.2 * s, 0.5 * s], 1)), x0[3:])
    demo = dk.Trajectory(t, np.concatenate([pos, quat], 1))
    return dk.DMP(n_basis=30, space=Pose()).fit(demo), demo


def _replaced_parts(arm):
    """The tick's kinematics and WDLS solve as they were before the rewrite for speed (kept
    here only to time them in the same process; ``tests/test_robot_fast_tick.py`` checks the
    new code against the same formulas): the frame Jacobian, then the placement's translation
    and rotation, the quaternion by ``pin.Quaternion``; the weights as numpy vectors,
    ``dsyevd`` for sigma_min on every call, ``dposv`` for the solve."""
    import math

    import pinocchio as pin
    from scipy.linalg.lapack import dposv, dsyevd

    from dmpkit.robot.ik import WDLS
    from dmpkit.robot.kinematics import _quat_from_rotation

    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

    def fk(q):
        jac = pin.computeFrameJacobian(arm.model, arm.data, q, arm._fid, lwa)
        m = arm.data.oMf[arm._fid]
        p, r = m.translation, m.rotation
        return p.tolist() + _quat_from_rotation(r), jac

    class Replaced(WDLS):
        def velocity(self, q, xdot, jac, *, dt=None, rotation=None):
            winv = self._inverse_weights(q, self._qd_prev)
            jw = jac * winv
            a = jw @ jac.T
            e, _, info = dsyevd(a, compute_v=0)
            e0 = float(e[0])
            smin2 = e0 if e0 > 0.0 else 0.0
            eps2 = self.epsilon * self.epsilon
            lam2 = 0.0 if smin2 >= eps2 else self.lambda_max**2 * (1.0 - smin2 / eps2)
            self._sigma_min = math.sqrt(smin2)
            self.damping_used = math.sqrt(lam2)
            if lam2 > 0.0:
                a = a + lam2 * self._eye
            _, sol, info = dposv(a, xdot)
            qd = jw.T @ sol
            ratio = float((np.abs(qd) * self._inv_vlim).max())
            if ratio > 1.0:
                qd = qd / ratio
            self.scale = min(1.0, 1.0 / ratio)
            if dt is not None:
                q_next = q + qd * dt
                q_safe = np.minimum(np.maximum(q_next, self._lo_m), self._hi_m)
                if (q_safe != q_next).any():
                    qd = (q_safe - q) / dt
                self.q_next = q_safe
            self._qd_prev = qd
            return qd

    replaced = Replaced(arm)
    replaced._use_float_kernel()  # its own Python attributes, as then
    return fk, replaced


def _previous_lapack_wdls(arm):
    """The WDLS solve of the previous tick (before the float kernel; default options only):
    the weights in plain floats, ``np.dot`` for ``A``, one ``dposv`` for the factor and the
    undamped solve, ``dtrtri`` for the bound ``lambda_min >= 1 / tr(A^-1)``."""
    import math
    from operator import gt, lt, mul

    from scipy.linalg.lapack import dposv, dtrtri

    from dmpkit.robot.ik import WDLS

    class Previous(WDLS):
        def velocity(self, q, xdot, jac, *, dt=None, rotation=None):
            ql = q.tolist()
            winv = []
            put = winv.append
            for qi, vi, (mi, hh, tt, ff) in zip(ql, self._qdl, self._jl, strict=True):
                u = qi - mi
                if (u > 0.0 and vi > 0.0) or (u < 0.0 and vi < 0.0):
                    d = hh - u * u
                    if d < ff:
                        d = ff
                    d2 = d * d
                    put(d2 / (d2 + tt * (u if u > 0.0 else -u)))
                else:
                    put(1.0)
            jw = jac * np.array(winv)
            a = np.dot(jw, jac.T)
            chol, sol, info = dposv(a, xdot, lower=1)
            inv_l, info = dtrtri(chol, lower=1)
            r = inv_l.ravel("K")
            eps2 = self.epsilon * self.epsilon
            if not float(r @ r) * eps2 <= 0.999:
                sol = self._damped_solve(a, np.asarray(xdot, dtype=float))
            qd = np.dot(sol, jw)
            qdl = qd.tolist()
            if not math.isfinite(sum(qdl)):
                raise ValueError("NaN")
            ratio = max(map(abs, map(mul, qdl, self._ivl)))
            if ratio > 1.0:
                qd = qd / ratio
                qdl = qd.tolist()
            qn = [a + b * dt for a, b in zip(ql, qdl, strict=True)]
            if any(map(lt, qn, self._lo_ml)) or any(map(gt, qn, self._hi_ml)):
                q_safe = np.minimum(np.maximum(np.array(qn), self._lo_m), self._hi_m)
                qd = (q_safe - q) / dt
                self.q_next = q_safe
            else:
                self.q_next = np.array(qn)
            self._qdl = qd.tolist()
            return qd

    previous = Previous(arm)
    previous._use_float_kernel()
    return previous


def _split_round(arm, dmp, ik, n_steps):
    """The fed C tick (as ``bare_tick``) with timers around its parts: seconds per tick of
    ``(tick, runner step, Pinocchio's two calls, the rest)``, all by ``perf_counter`` (wall
    time: the caller keeps the round with the fastest tick, the one least disturbed by other
    processes). The timers (4 calls a tick) are counted in the tick and the rest."""
    import pinocchio as pin

    from dmpkit.robot import _wdls_kernel as ck
    from dmpkit.robot.execute import KinematicRobot

    r = dmp.runner()
    r.step(DT)
    r.step(DT)
    robot = KinematicRobot(arm)
    ik.reset()
    ctx, st, posture = ik._ctx, ik._state, ik.posture
    model, data, fid, o_m = arm.model, arm.data, arm._fid, arm._oMtip
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    cfj, xyzquat, pc = pin.computeFrameJacobian, pin.SE3ToXYZQUAT, time.perf_counter
    bufs = [bytearray(8 * 7 * n_steps) for _ in range(3)]
    x_rows, qd_rows, qr_rows = (np.frombuffer(b).reshape(-1, 7) for b in bufs)
    x_buf, qd_buf, qr_buf = bufs
    s0 = r.state
    t_run = t_pin = 0.0
    time.sleep(SETTLE)
    t0 = pc()
    for k in range(n_steps):
        qm = robot.joint_positions()
        a = pc()
        jac = cfj(model, data, qm, fid, lwa)
        xq = xyzquat(o_m)
        b = pc()
        ck.measure(ctx, st, s0.y, xq, x_buf, 0, k)
        x = x_rows[k]
        c = pc()
        new = r.step(DT, y=x)
        d = pc()
        ck.tick(ctx, st, qm, jac, s0.yd, new.yd, 500.0, DT, None, posture, qd_buf, qr_buf, k)
        robot.command(qr_rows[k], qd_rows[k], DT)
        s0 = new
        t_pin += b - a
        t_run += d - c
    tick = (pc() - t0) / n_steps
    t_run /= n_steps
    t_pin /= n_steps
    return tick, t_run, t_pin, tick - t_run - t_pin


def measure() -> dict:
    from dmpkit.robot import models
    from dmpkit.robot.execute import KinematicRobot, execute
    from dmpkit.robot.ik import WDLS
    from dmpkit.spaces import quat_log_of_product as _quaternion_error

    arm = models.panda()
    dmp, demo = pose_dmp(arm)
    n_ticks = int(DURATION / DT)
    res = {}

    # the unit: a plain 3-D Euclidean runner's nominal step
    eucl = dk.DMP(n_basis=30).fit(dk.Trajectory(demo.t, demo.y[:, :3]))

    def plain(model):
        def prepare():
            r = model.runner()
            r.step(DT)  # the first steps build the step matrices for DT: set-up, not timed
            r.step(DT)
            return lambda: r.step(DT)

        return prepare

    res["euclidean step"] = _per_step(plain(eucl), n_ticks)
    res["pose step"] = _per_step(plain(dmp), n_ticks)

    def fed_pose():
        r = dmp.runner()
        r.step(DT)
        r.step(DT)
        y = r.state.y
        return lambda: r.step(DT, y=y)

    res["pose step with measured pose"] = _per_step(fed_pose, n_ticks)

    q = arm.home.copy()
    res["FK + Jacobian (tip_state: pose and J)"] = _median(lambda: arm.tip_state(q))
    ik = WDLS(arm)
    xl, jac = arm.tip_state(q)
    xdot = [0.1, -0.05, 0.02, 0.1, 0.2, -0.1]
    ik._qd_prev = np.array([0.1, -0.2, 0.3, -0.1, 0.2, -0.3, 0.1])  # weights in play
    res["WDLS velocity (7 x 6)"] = _median(lambda: ik.velocity(q, xdot, jac, dt=DT))
    float_ik = WDLS(arm)
    float_ik._use_float_kernel()  # the generated float kernel + LAPACK (the C kernel's twin)
    float_ik._qd_prev = ik._qd_prev
    res["previous WDLS velocity (float kernel)"] = _median(
        lambda: float_ik.velocity(q, xdot, jac, dt=DT)
    )
    prev_ik = _previous_lapack_wdls(arm)
    prev_ik._qd_prev = ik._qd_prev
    res["previous WDLS velocity (LAPACK dposv + dtrtri bound)"] = _median(
        lambda: prev_ik.velocity(q, xdot, jac, dt=DT)
    )
    q_str = arm.home.copy()
    q_str[3] = -0.0698  # elbow straight: sigma_min 0.057, below a threshold of 0.1: damped
    _, jac_str = arm.tip_state(q_str)
    ik_str = WDLS(arm, threshold=0.1)
    ik_str.velocity(q_str, xdot, jac_str, dt=DT)
    assert ik_str.damping_used > 0.0
    res["WDLS velocity near a singularity (damped: exact sigma_min)"] = _median(
        lambda: ik_str.velocity(q_str, xdot, jac_str, dt=DT)
    )
    float_str = WDLS(arm, threshold=0.1)
    float_str._use_float_kernel()
    float_str.velocity(q_str, xdot, jac_str, dt=DT)
    assert float_str.damping_used > 0.0
    res["previous WDLS near a singularity (float kernel, dsyevd + dposv)"] = _median(
        lambda: float_str.velocity(q_str, xdot, jac_str, dt=DT)
    )
    target = arm.forward(q + 0.01)
    tq = target[3:].tolist()
    res["pose error (quaternion log)"] = _median(lambda: _quaternion_error(tq, xl[3:]))
    old_fk, old_ik = _replaced_parts(arm)
    old_ik._qd_prev = ik._qd_prev.copy()
    xdot_a = np.array(xdot)
    res["replaced FK + Jacobian + quaternion (before the rewrite)"] = _median(lambda: old_fk(q))
    res["replaced WDLS velocity (before the rewrite)"] = _median(
        lambda: old_ik.velocity(q, xdot_a, jac, dt=DT)
    )

    def bare_tick(feedback, with_runner=True, solver=ik, rounds=False):
        """execute()'s tick without its log: measure, FK + J, DMP step, error, IK, command
        (with the C kernel when ``solver`` uses it, as execute() does)."""
        ik = solver

        def prepare_c():
            from dmpkit.robot import _wdls_kernel as ck

            r = dmp.runner()
            r.step(DT)
            r.step(DT)
            robot = KinematicRobot(arm)
            ik.reset()
            ctx, st, posture = ik._ctx, ik._state, ik.posture
            measure, c_tick, tick_state = ck.measure, ck.tick, arm._tick_state
            # the logs as execute() keeps them: bytearrays the kernel writes by row, numpy views
            bufs = [bytearray(8 * 7 * (n_ticks + 1)) for _ in range(3)]
            x_rows, qd_rows, qr_rows = (np.frombuffer(b).reshape(-1, 7) for b in bufs)
            x_buf, qd_buf, qr_buf = bufs
            box = [r.state, 0]
            stay = r.state

            def tick():
                s0, k = box
                qm = robot.joint_positions()
                xq, jac = tick_state(qm)
                measure(ctx, st, s0.y, xq, x_buf, 0, k)
                x = x_rows[k]
                if with_runner:
                    new = r.step(DT, y=x) if feedback else r.step(DT)
                else:  # the IK side alone: a runner that stands still
                    new = stay
                c_tick(ctx, st, qm, jac, s0.yd, new.yd, 500.0, DT, None, posture, qd_buf, qr_buf, k)
                robot.command(qr_rows[k], qd_rows[k], DT)
                box[0] = new
                box[1] = k + 1

            return tick

        def prepare():
            if ik._fast:
                return prepare_c()
            r = dmp.runner()
            r.step(DT)
            r.step(DT)
            robot = KinematicRobot(arm)
            ik.reset()
            box = [r.state]
            stay = r.state

            def tick():
                qm = robot.joint_positions()
                xl, jac = arm.tip_state(qm)
                s0 = box[0]
                if with_runner:
                    x = np.array(xl)
                    new = r.step(DT, y=x) if feedback else r.step(DT)
                else:  # the IK side alone: a runner that stands still
                    new = stay
                cx, cy, cz, *cq = s0.y.tolist()
                ex, ey, ez = _quaternion_error(cq, xl[3:])
                el = (cx - xl[0], cy - xl[1], cz - xl[2], ex, ey, ez)
                xdot_r = [
                    0.5 * (a + b) + 500.0 * c
                    for a, b, c in zip(s0.yd.tolist(), new.yd.tolist(), el, strict=True)
                ]
                qd = ik.velocity(qm, xdot_r, jac, dt=DT)
                robot.command(ik.q_next, qd, DT)
                box[0] = new

            return tick

        if rounds:
            return prepare
        return _per_step(prepare, n_ticks)

    res["IK side of a tick (no runner step)"] = bare_tick(False, with_runner=False)
    res["IK side of a tick, previous float kernel"] = bare_tick(
        False, with_runner=False, solver=float_ik
    )
    res["control tick (no feedback)"] = bare_tick(False)
    res["control tick (measured pose fed back)"] = bare_tick(True)

    def through_execute(tol, lag=None):
        r = dmp.runner()
        r.step(DT)  # set-up of the step matrices outside the timing (the robot lags 2 ticks)
        r.step(DT)
        robot = KinematicRobot(arm)
        time.sleep(SETTLE)
        t0 = time.process_time()
        log = execute(r, robot, ik, DT, end_time=DURATION, feedback_tolerance=tol, feedback_lag=lag)
        return (time.process_time() - t0) / (log.t.size - 1)

    through_execute(0.0, 0.0)
    res["execute() per tick, pose fed back every tick (feedback_lag=0)"] = min(
        through_execute(0.0, 0.0) for _ in range(5)
    )
    res["execute() per tick, defaults (lag band of two ticks)"] = min(
        through_execute(0.0) for _ in range(5)
    )
    res["execute() per tick, feedback dead band 1e-5"] = min(
        through_execute(1e-5) for _ in range(5)
    )

    # movement_primitives 0.9.1 on the same URDF
    try:
        from movement_primitives.kinematics import Kinematics as MPKinematics
    except ImportError as exc:  # numba or the package missing
        res["movement_primitives"] = f"not measured ({exc})"
        return res
    urdf = models.data_path(models.PANDA_URDF).read_text()
    chain = MPKinematics(urdf).create_chain(arm.joint_names, "panda_link0", "panda_hand")
    res["mp forward"] = _median(lambda: chain.forward(q))
    # the ratio, robust to the load: the tick, the IK side and mp's forward kinematics
    # timed in alternating rounds of this process, the fastest round of each
    fed_tick = bare_tick(True, rounds=True)
    ik_tick = bare_tick(False, with_runner=False, rounds=True)

    def mp_round(number=400):
        t0 = time.process_time()
        for _ in range(number):
            chain.forward(q)
        return (time.process_time() - t0) / number

    nominal_tick = bare_tick(False, rounds=True)
    t_tick, t_ik, t_mp, t_split, t_nom = [], [], [], [], []
    for _ in range(5):
        t_tick.append(_round(fed_tick, n_ticks))
        t_mp.append(mp_round())
        t_ik.append(_round(ik_tick, n_ticks))
        t_nom.append(_round(nominal_tick, n_ticks))
        t_split.append(_split_round(arm, dmp, ik, n_ticks))
    res["tick / mp forward (alternating rounds)"] = min(t_tick) / min(t_mp)
    res["tick without feedback / mp forward (alternating rounds)"] = min(t_nom) / min(t_mp)
    res["IK side / mp forward (alternating rounds)"] = min(t_ik) / min(t_mp)
    mp_min = min(t_mp)
    best = min(t_split)  # the round with the fastest tick, its parts
    for part, v in zip(("tick", "runner step", "Pinocchio", "rest"), best, strict=True):
        res[f"split: {part} / mp forward"] = v / mp_min
    res["mp forward (alternating rounds)"] = min(t_mp)
    res["ours forward (pose)"] = _median(lambda: arm.forward(q))
    rng = np.random.default_rng(0)
    targets = [arm.random_configuration(rng) for _ in range(5)]
    poses = [chain.forward(t) for t in targets]
    q0 = arm.home.copy()
    mp_times, mp_err = [], []
    for pose in poses:
        t0 = time.process_time()
        qs = chain.inverse(pose, q0)
        mp_times.append(time.process_time() - t0)
        mp_err.append(np.linalg.norm(chain.forward(qs)[:3, 3] - pose[:3, 3]))
    res["mp inverse"] = statistics.median(mp_times)  # one call per pose: the median of 5
    res["mp inverse position error"] = float(np.median(mp_err))
    from dmpkit.robot.ik import solve_pose
    from dmpkit.robot.kinematics import pose_from_matrix

    our_times, our_err, ok = [], [], 0
    for pose in poses:
        t0 = time.process_time()
        out = solve_pose(arm, pose_from_matrix(pose), q0, restarts=3, seed=1)
        our_times.append(time.process_time() - t0)
        our_err.append(out.position_error)
        ok += out.success
    res["ours solve_pose"] = statistics.median(our_times)
    res["ours solve_pose position error"] = float(np.median(our_err))
    res["ours solve_pose successes"] = f"{ok}/{len(poses)}"
    return res


def _us(v) -> str:
    if isinstance(v, str):
        return v
    if v >= 1e-3:
        return f"{v * 1e3:.3g} ms"
    return f"{v * 1e6:.3g} us"


def run() -> list[str]:
    res = measure()
    unit = res["euclidean step"]
    lines = [
        "## Robot control tick (Panda, Pose DMP, 1 kHz)",
        "",
        "One tick of `dmpkit.robot.execute`: the Pose DMP runner's step, forward kinematics and "
        "the world-aligned Jacobian (Pinocchio, one pass), the pose error by the quaternion log, "
        "and the WDLS velocity IK (joint-limit weighting, singular-value damping, velocity "
        "limits). Times are the fastest of several rounds (process CPU time) over a 2 s movement; the last column divides by a plain "
        "3-D runner step measured in the same run (robust to machine load). `execute()` includes "
        "its per-tick log. By default (`feedback_lag`: two ticks) the runner is given only the "
        "tracking error beyond the robot's own motion over two ticks, and on ticks within that "
        "band it takes its nominal step; `feedback_lag=0` feeds the measured pose every tick; "
        "with `feedback_tolerance=1e-5` the band is widened by 10 um (a held robot leaves it at "
        "once). The two `replaced` "
        "rows time the kinematics and the WDLS solve as they were before they were rewritten "
        "for speed (same formulas, more numpy calls), in the same process; the `previous` rows "
        "time the WDLS solves the C kernel (`dmpkit.robot._wdls_kernel`) replaced: the "
        "generated plain-float kernel (with `dsyevd` + `dposv` when damped), which dmpkit uses "
        "when the extension is not built, and before it the LAPACK solve. With the C kernel a "
        "tick's IK side is two C calls (measured pose and error; reference velocity, WDLS and "
        "limits) around Pinocchio's, and the Pose runner's step one more (`dmpkit._rotation_kernel`: "
        "the measured pose's tangent, the phase-stopping or nominal step and the output map) and "
        "its `State`. Steps 3..N of a warmed-up runner are timed (the first steps build its "
        "tables).",
        "",
        "| operation | time | / plain 3-D step |",
        "|---|---|---|",
    ]
    for key, v in res.items():
        if (
            key.startswith(
                ("mp ", "ours ", "tick /", "tick without feedback /", "IK side /", "split")
            )
            or key == "movement_primitives"
        ):
            continue
        lines.append(f"| {key} | {_us(v)} | {v / unit:.2f}x |")
    fed = res["control tick (measured pose fed back)"]
    ik_side = res["IK side of a tick (no runner step)"]
    lines += [
        "",
        f"Against the issue's 30 us for one tick: {_us(fed)} with the pose fed back, of which "
        f"the pose runner's step with the measured pose is {_us(res['pose step with measured pose'])}"
        f" and the IK side (measure, FK + Jacobian, error, WDLS, command) {_us(ik_side)}. "
        f"New / replaced in this run: FK + Jacobian + quaternion "
        f"{res['FK + Jacobian (tip_state: pose and J)'] / res['replaced FK + Jacobian + quaternion (before the rewrite)']:.2f}x, "
        f"WDLS {res['WDLS velocity (7 x 6)'] / res['replaced WDLS velocity (before the rewrite)']:.2f}x; "
        f"float kernel / previous LAPACK solve: WDLS "
        f"{res['previous WDLS velocity (float kernel)'] / res['previous WDLS velocity (LAPACK dposv + dtrtri bound)']:.2f}x; "
        f"C kernel / float kernel: WDLS "
        f"{res['WDLS velocity (7 x 6)'] / res['previous WDLS velocity (float kernel)']:.2f}x, "
        f"damped {res['WDLS velocity near a singularity (damped: exact sigma_min)'] / res['previous WDLS near a singularity (float kernel, dsyevd + dposv)']:.2f}x, "
        f"IK side of a tick {ik_side / res['IK side of a tick, previous float kernel']:.2f}x.",
    ]
    lines += [
        "",
        "movement_primitives 0.9.1 kinematics on the same URDF (`Kinematics(urdf).create_chain(...)`):",
        "",
        "| operation | movement_primitives | dmpkit.robot | ratio |",
        "|---|---|---|---|",
    ]
    if "mp forward" in res:
        lines.append(
            f"| forward kinematics, one pose | {_us(res['mp forward'])} | "
            f"{_us(res['ours forward (pose)'])} | {res['mp forward'] / res['ours forward (pose)']:.1f}x |"
        )
        lines.append(
            f"| inverse kinematics, one pose (median of 5 random reachable poses) | "
            f"{_us(res['mp inverse'])} (position error {res['mp inverse position error']:.1e} m) | "
            f"{_us(res['ours solve_pose'])} (error {res['ours solve_pose position error']:.1e} m, "
            f"{res['ours solve_pose successes']} within 1e-6) | "
            f"{res['mp inverse'] / res['ours solve_pose']:.1f}x |"
        )
        lines.append(
            f"| one control tick (ours) vs one forward kinematics (mp) | {_us(res['mp forward'])} | "
            f"{_us(res['control tick (measured pose fed back)'])} | "
            f"{res['mp forward'] / res['control tick (measured pose fed back)']:.2f}x |"
        )
        lines += [
            "",
            "Against the issue's row (a tick of at most 30 us where movement_primitives' forward "
            "kinematics takes about 55 us, i.e. a tick at most 0.55x one mp forward), timed in "
            "alternating rounds of this run (mp forward "
            f"{_us(res['mp forward (alternating rounds)'])}): "
            f"**control tick / mp forward = {res['tick / mp forward (alternating rounds)']:.2f}x** "
            "(target 0.55x); the IK side of the tick (measure, FK + Jacobian, pose error, WDLS, "
            f"command; no runner step) / mp forward = "
            f"{res['IK side / mp forward (alternating rounds)']:.2f}x; a tick on the runner's "
            "nominal step (no feedback: what `execute(feedback_tolerance=1e-5)` runs while the "
            "robot follows within 10 um) / mp forward = "
            f"{res['tick without feedback / mp forward (alternating rounds)']:.2f}x. Inside the fed tick "
            "(timers around its parts, same rounds, wall time of the fastest round; the timers "
            f"counted in the tick and the rest): tick {res['split: tick / mp forward']:.2f}x = the Pose runner's step with "
            f"the measured pose {res['split: runner step / mp forward']:.2f}x + Pinocchio's "
            f"`computeFrameJacobian` and `SE3ToXYZQUAT` {res['split: Pinocchio / mp forward']:.2f}x"
            f" + the rest (reading the robot, the two C calls, the command, Python glue) "
            f"{res['split: rest / mp forward']:.2f}x.",
        ]
    else:
        lines.append(f"| all | {res.get('movement_primitives')} | | |")
    return lines


if __name__ == "__main__":
    print("\n".join(run()))

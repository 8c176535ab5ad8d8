"""Joining primitives into one movement (seed 000 section 3.3; Pastor et al. 2009).

Two schemes:

* ``"rest"``: every primitive starts and ends at rest, with zero velocity *and* zero
  acceleration (seed 000 3.3 (a); REFERENCES.md section 6(a)). Each one runs from the previous
  one's final position with zero start velocity until it has settled at its goal (speed below
  ``1e-6`` of its typical speed), then the next one starts. A DMP started at rest still starts
  with the acceleration of its forcing term (``K f(1) / tau^2`` for Pastor's formulation),
  and a settled one still has a tiny one, so the primitive is played on a clock that starts
  and stops smoothly: the command is ``y(sigma(t))`` with ``sigma' = w(t / W)`` over the first
  ``W = blend * duration`` seconds (rounded to an even number of steps), ``1`` in between and ``w((L - t) / W)`` over the last ``W``
  (``w`` the quintic smoothstep below, ``L`` the primitive's length: its settling time plus
  ``W``). Then ``dy/dt = y'(sigma) sigma'`` and ``d2y/dt2 = y''(sigma) sigma'^2 +
  y'(sigma) sigma''`` are exactly zero at both ends, and continuous in between: the
  primitive's path is its own, only its timing at the start and the end changes (it starts
  ``W / 2`` later and stops ``W / 2`` after it has settled). Over the last ``W`` the
  settled primitive's residual to its goal (below ``1e-6`` of its extent) is closed along the
  same smoothstep, so every sub-goal is reached exactly. A first primitive given a non-zero
  ``start_velocity`` starts in that state, without the onset.
* ``"carry"``: each primitive starts from the previous one's position and velocity at the
  moment the previous one reaches its goal (``t = duration``, phase 1 %). A primitive
  reproducing its demonstration is at its goal then; one given another goal is not (it is still
  0.5-2 % of the extent short and moving, since its forcing term was learned for another goal,
  and its spring would need about one more duration to pull it in). So every primitive but the
  last is blended towards its goal: with ``r = g - y(T)`` its residual at ``t = T = duration``,
  the command is ``y(t) + w(t / T) r`` with the quintic smoothstep ``w`` (``w = 0`` at the
  start, ``w = 1`` from ``T`` on, ``w' = w'' = 0`` at both ends). It passes the sub-goal exactly
  at ``t = T``, with the primitive's own velocity and acceleration, and the correction adds at
  most ``1.875 |r| / T`` to the velocity. The next primitive's acceleration at the junction
  generally differs (a DMP's start acceleration is set by its own forcing term), so dmpkit blends
  again: over a window of ``blend`` times the next duration (``blend`` at most 1: a longer
  window would run past the next junction), the command is ``(1 - s) y_prev + s y_next`` with
  the same smoothstep ``s`` while both primitives keep running. Position, velocity and
  acceleration are then continuous at every junction. This is a simple form of the
  overlapping schemes of Kulvicius et al. 2012 (T-RO 28(1)) and Nemec & Ude 2012 (Robotica
  30(5)); unlike them it needs no change to the primitives themselves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._checks import as_vector, choice, positive, seconds
from .errors import InvalidInputError
from .trajectory import Trajectory

__all__ = ["Segment", "Sequence", "pick_and_place"]

SCHEMES = ("carry", "rest")


@dataclass
class Segment:
    """One primitive of a sequence: a fitted DMP, its goal and duration (defaults: the DMP's,
    read when a :class:`Sequence` is built; the sequence keeps its own copy in
    :attr:`Sequence.segments` and leaves this one as it was)."""

    dmp: object
    goal: object = None
    duration: float | None = None
    name: str = ""


def _smoothstep(s):
    """Quintic 0 -> 1 with zero first and second derivatives at both ends: s, s', s''."""
    s = np.clip(s, 0.0, 1.0)
    return (
        10 * s**3 - 15 * s**4 + 6 * s**5,
        30 * s**2 - 60 * s**3 + 30 * s**4,
        60 * s - 180 * s**2 + 120 * s**3,
    )


class Sequence:
    """Primitives played one after the other as one movement.

    Parameters
    ----------
    segments : sequence of Segment (or (dmp, goal, duration) tuples)
        All DMPs fitted, with the same number of dimensions.
    scheme : {"carry", "rest"}, default "carry"
    blend : float in (0, 1], default 0.3
        Blend window of the ``"carry"`` scheme, as a fraction of the next primitive's
        duration; for ``"rest"``, the length ``W`` of the clock's smooth start and stop, as a
        fraction of the primitive's own duration (see the module notes).
    """

    def __init__(self, segments, scheme: str = "carry", *, blend: float = 0.3):
        items = []
        for k, seg in enumerate(segments):
            if not isinstance(seg, Segment):
                if not isinstance(seg, tuple | list) or not 1 <= len(seg) <= 4:
                    raise InvalidInputError(
                        f"segments[{k}] must be a Segment or (dmp, goal, duration)"
                    )
                seg = Segment(*seg)
            if not getattr(seg.dmp, "is_fitted", False):
                raise InvalidInputError(f"segments[{k}].dmp must be a fitted DMP")
            items.append(seg)
        if not items:
            raise InvalidInputError("segments is empty")
        n = items[0].dmp.n_dims
        resolved = []
        for k, seg in enumerate(items):
            if seg.dmp.n_dims != n:
                raise InvalidInputError(
                    f"segments[{k}] has {seg.dmp.n_dims} dimensions, segments[0] has {n}"
                )
            goal = (
                seg.dmp.goal.copy()
                if seg.goal is None
                else as_vector(seg.goal, f"segments[{k}].goal", n)
            )
            duration = (
                seg.dmp.duration
                if seg.duration is None
                else seconds(seg.duration, f"segments[{k}].duration")
            )
            # the sequence keeps its own resolved copy: the caller's Segment stays as given,
            # so a Segment reused after its DMP is refitted takes the new defaults
            resolved.append(Segment(seg.dmp, goal, duration, seg.name))
        self.segments = resolved
        self.scheme = choice(scheme, "scheme", SCHEMES)
        self.blend = positive(blend, "blend")
        if self.blend > 1.0:  # the window would run past the next junction
            raise InvalidInputError(
                f"blend must lie in (0, 1] (a fraction of the next primitive's duration), "
                f"got {self.blend}"
            )
        self.n_dims = n

    def rollout(self, dt: float, start=None, start_velocity=None, *, return_junctions=False):
        """The whole movement on a uniform grid of step ``dt``.

        Parameters
        ----------
        dt : float
        start : array_like (D,), optional
            Start of the first primitive (default: its DMP's start).
        start_velocity : array_like (D,), optional
            Default: zero for ``"rest"``, the first DMP's start velocity for ``"carry"``.
        return_junctions : bool
            Also return the sample indices where each primitive after the first takes over.

        Returns
        -------
        Trajectory, or (Trajectory, list of int)
        """
        dt = seconds(dt, "dt")
        for k, seg in enumerate(self.segments):
            if dt > 0.5 * seg.duration:
                raise InvalidInputError(
                    f"dt={dt:g} s is too long: segments[{k}] lasts {seg.duration:g} s and needs "
                    "at least two steps"
                )
        first = self.segments[0]
        y0 = first.dmp.start if start is None else as_vector(start, "start", self.n_dims)
        if start_velocity is None:
            v0 = np.zeros(self.n_dims) if self.scheme == "rest" else None
        else:
            v0 = as_vector(start_velocity, "start_velocity", self.n_dims)
        if self.scheme == "rest":
            parts, junctions = self._rest(dt, y0, v0)
        else:
            parts, junctions = self._carry(dt, y0, v0)
        y = np.concatenate([p[0] for p in parts])
        yd = np.concatenate([p[1] for p in parts])
        ydd = np.concatenate([p[2] for p in parts])
        traj = Trajectory._trusted(dt * np.arange(y.shape[0]), y, yd, ydd)
        return (traj, junctions) if return_junctions else traj

    def _rest(self, dt, y0, v0):
        parts, junctions, count = [], [], 0
        y, v = y0, v0
        for k, seg in enumerate(self.segments):
            out = seg.dmp.rollout(
                start=y,
                goal=seg.goal,
                duration=seg.duration,
                dt=dt,
                start_velocity=v,
                end_time=8.0 * seg.duration,
            )
            speed = np.linalg.norm(out.yd, axis=1)
            typical = max(float(speed.max()), 1e-300)
            n_min = int(math.ceil(seg.duration / dt))
            settled = np.nonzero((speed < 1e-6 * typical) & (np.arange(speed.size) >= n_min))[0]
            end = int(settled[0]) if settled.size else speed.size - 1
            onset = k > 0 or not np.any(v)  # a given start velocity is kept as it is
            y_c, yd_c, ydd_c = _smooth_clock(
                seg, out, end, y, v, self.blend * seg.duration, dt, onset
            )
            take = slice(0 if k == 0 else 1, None)  # the junction sample belongs to one part
            parts.append((y_c[take], yd_c[take], ydd_c[take]))
            if k:
                junctions.append(count)
            count += parts[-1][0].shape[0]
            y, v = y_c[-1], np.zeros(self.n_dims)
        return parts, junctions

    def _carry(self, dt, y0, v0):
        parts, junctions = [], []
        segs = self.segments
        y, v = y0, v0
        count = 0
        prev = None  # (y, yd, ydd) of the running previous primitive over the blend window
        for k, seg in enumerate(segs):
            n_own = int(round(seg.duration / dt))
            n_blend = int(round(self.blend * segs[k + 1].duration / dt)) if k + 1 < len(segs) else 0
            extra = (
                max(n_blend, int(round(4.0 * seg.duration / dt))) if k + 1 == len(segs) else n_blend
            )
            out = seg.dmp.rollout(
                start=y,
                goal=seg.goal,
                duration=seg.duration,
                dt=dt,
                start_velocity=v,
                end_time=dt * (n_own + extra),
            )
            last = k + 1 == len(segs)
            if not last:  # blended towards the goal: the sub-goal is passed at t = duration
                out = _towards(out, seg.goal, n_own, dt)
            cur = (out.y, out.yd, out.ydd)
            if prev is not None:
                m = prev[0].shape[0]
                s, ds, dds = _smoothstep(np.arange(m) / max(m - 1, 1))
                ds = ds[:, None] / (dt * max(m - 1, 1))
                dds = dds[:, None] / (dt * max(m - 1, 1)) ** 2
                s = s[:, None]
                a, b = prev, (cur[0][:m], cur[1][:m], cur[2][:m])
                blended = (
                    (1 - s) * a[0] + s * b[0],
                    (1 - s) * a[1] + s * b[1] + ds * (b[0] - a[0]),
                    (1 - s) * a[2] + s * b[2] + 2 * ds * (b[1] - a[1]) + dds * (b[0] - a[0]),
                )
                cur = tuple(np.concatenate([bl, c[m:]]) for bl, c in zip(blended, cur, strict=True))
            stop = cur[0].shape[0] if last else n_own
            take = slice(0 if k == 0 else 1, stop if last else n_own + 1)
            parts.append(tuple(c[take] for c in cur))
            if k:
                junctions.append(count)
            count += parts[-1][0].shape[0]
            if not last:
                y, v = out.y[n_own], out.yd[n_own]
                prev = tuple(c[n_own : n_own + n_blend + 1] for c in (out.y, out.yd, out.ydd))
        return parts, junctions


def _smooth_clock(seg, out, end, y0, v0, ramp, dt, onset=True):
    """The primitive ``seg`` from ``(y0, v0)`` played on the clock ``sigma(t)``: ``sigma' =
    w(t / W)`` over the first ``W`` seconds (only when ``onset``), 1, then ``w((L - t) / W)``
    over the last ``W``, with ``sigma(L) = end dt`` (``end`` the settled sample of ``out``, the
    primitive's uniform rollout) and ``W`` the ramp rounded to an even number of steps, so that
    between the ramps ``sigma`` falls on ``out``'s grid (only the ramps are evaluated anew).

    Returns ``y(sigma)``, ``y'(sigma) sigma'`` and ``y''(sigma) sigma'^2 + y'(sigma) sigma''``
    on the grid ``0, dt, ..., L``: the velocity and acceleration are zero at ``L`` (and at 0
    with ``onset``), exactly; the residual to the goal is closed over the last ``W``.
    """
    half = max(1, min(int(round(0.5 * ramp / dt)), end // 2))
    ramp = 2 * half * dt
    shift = half if onset else 0  # sigma = t - shift dt between the ramps
    n = end + shift + half  # last sample: sigma(L) = (n - shift - half) dt = end dt
    head = np.arange(2 * shift)  # samples on the starting ramp
    tail = np.arange(n - 2 * half + 1, n + 1)  # samples on the stopping ramp
    prim = lambda u: 2.5 * u**4 - 3.0 * u**5 + u**6  # noqa: E731  (integral of w)
    u_head = head / (2.0 * half) if onset else head * 0.0
    u_tail = (n - tail) / (2.0 * half)
    w_h, wd_h, _ = _smoothstep(u_head)
    w_t, wd_t, _ = _smoothstep(u_tail)
    sig_h = ramp * prim(u_head)
    sig_t = (n - shift - half) * dt - ramp * prim(u_tail)
    # sigma is non-decreasing (flat to rounding at the ends): evaluate each distinct time once
    sigma = np.maximum.accumulate(np.maximum(np.concatenate([sig_h, sig_t]), 0.0))
    times, where = np.unique(sigma, return_inverse=True)
    ramps = seg.dmp.rollout(
        start=y0, goal=seg.goal, duration=seg.duration, start_velocity=v0, t=times
    )
    rate = np.concatenate([w_h, w_t])[:, None]
    drate = np.concatenate([wd_h, -wd_t])[:, None] / ramp
    r_y, r_yd, r_ydd = ramps.y[where], ramps.yd[where], ramps.ydd[where]
    r_yd, r_ydd = r_yd * rate, r_ydd * rate * rate + r_yd * drate
    mid = slice(2 * shift - shift, n - 2 * half + 1 - shift)  # out's samples between the ramps
    y = np.concatenate([r_y[: head.size], out.y[mid], r_y[head.size :]])
    yd = np.concatenate([r_yd[: head.size], out.yd[mid], r_yd[head.size :]])
    ydd = np.concatenate([r_ydd[: head.size], out.ydd[mid], r_ydd[head.size :]])
    # the settled primitive is within ~1e-6 of its extent of the goal: the last W seconds
    # close that residual along the smoothstep, so the sub-goal is reached exactly, still at
    # rest (the smoothstep's rate and acceleration vanish at both ends of its window)
    residual = seg.goal - y[-1]
    w, wd, wdd = _smoothstep(1.0 - u_tail)
    y[-tail.size :] += w[:, None] * residual
    yd[-tail.size :] += (wd / ramp)[:, None] * residual
    ydd[-tail.size :] += (wdd / ramp**2)[:, None] * residual
    y[-1] = seg.goal
    return y, yd, ydd


def _towards(out, goal, n_own, dt):
    """``out`` (T, D) plus ``w(t / t_n) (goal - y_n)``, ``n = n_own``: at the goal at sample n.

    ``w`` is the quintic smoothstep (1 from sample n on), so the correction adds nothing to the
    position, velocity or acceleration at the start and nothing to the velocity or acceleration
    from sample n on.
    """
    residual = goal - out.y[n_own]  # (D,)
    span = dt * max(n_own, 1)
    w, wd, wdd = _smoothstep(out.t / span)  # (T,) each
    return Trajectory._trusted(
        out.t,
        out.y + w[:, None] * residual,
        out.yd + (wd / span)[:, None] * residual,
        out.ydd + (wdd / span**2)[:, None] * residual,
    )


def _demo(t, start, goal, lift=0.0, wiggle=0.0):
    """A smooth synthetic demonstration: minimum jerk with an optional arc and wiggle."""
    s = (t - t[0]) / (t[-1] - t[0])
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5
    y = np.asarray(start) + np.outer(shape, np.asarray(goal) - np.asarray(start))
    bump = np.sin(np.pi * s) ** 2
    y[:, 2] += lift * bump
    y[:, 0] += wiggle * bump * np.sin(2 * np.pi * s)
    return Trajectory(t, y)


def pick_and_place(
    pick,
    place,
    *,
    scheme: str = "carry",
    hover: float = 0.1,
    n_basis: int = 30,
    demonstrated=None,
):
    """A pick-and-place task as a :class:`Sequence` of five primitives.

    approach (to ``hover`` above the object), grasp (down to it), lift, carry (an arc to
    ``hover`` above ``place``), place (down). Each primitive is learned from a built-in
    synthetic demonstration and given its own goal.

    Parameters
    ----------
    pick, place : array_like, shape (3,)
        Object and target positions (x, y, z), z up.
    hover : float, default 0.1
        Height above the object and the target (positive) where the approach and carry end.
    demonstrated : (array_like (3,), array_like (3,)), optional
        Object and target positions of the demonstrations the primitives are learned from
        (default: ``pick`` and ``place``, so every primitive reproduces its demonstration).
        Other positions make every sub-goal differ from its demonstration's goal, as when
        primitives learned once are reused for a new task.
    """
    from .dmp import DMP

    pick = as_vector(pick, "pick", 3)
    place = as_vector(place, "place", 3)
    if demonstrated is None:
        demo_pick, demo_place = pick, place
    else:
        if not isinstance(demonstrated, tuple | list) or len(demonstrated) != 2:
            raise InvalidInputError("demonstrated must be a (pick, place) pair")
        demo_pick = as_vector(demonstrated[0], "demonstrated[0]", 3)
        demo_place = as_vector(demonstrated[1], "demonstrated[1]", 3)
    hover = positive(hover, "hover")  # the approach and carry goals are above the objects
    up = np.array([0.0, 0.0, hover])
    home = np.array([0.0, 0.0, 0.5])

    def plan(pick, place):
        return [
            ("approach", home, pick + up, 1.2, 0.05, 0.02),
            ("grasp", pick + up, pick, 0.6, 0.0, 0.0),
            ("lift", pick, pick + up, 0.6, 0.0, 0.0),
            ("carry", pick + up, place + up, 1.5, 0.1, 0.03),
            ("place", place + up, place, 0.6, 0.0, 0.0),
        ]

    segments = []
    for (name, a, b, duration, lift, wiggle), task in zip(
        plan(demo_pick, demo_place), plan(pick, place), strict=True
    ):
        t = np.linspace(0.0, duration, 300)
        dmp = DMP(n_basis).fit(_demo(t, a, b, lift, wiggle))
        segments.append(Segment(dmp, goal=task[2], duration=duration, name=name))
    return Sequence(segments, scheme)

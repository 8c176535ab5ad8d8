"""Search spaces and benchmark tasks for policy improvement.

:class:`DMPSearchSpace` maps a parameter vector to what a DMP rollout takes: the weights, and
optionally the goal and the duration, each with its own exploration scale.

:class:`ViaPoint` is the task of dmpbbo's demonstration (Stulp): a 2-D DMP from (0, 0) to
(1, 1), first fitted to a minimum-jerk straight line, must pass through a via-point at a given
fraction of its duration. The cost of a rollout is the squared distance to the via-point at
that time plus a small penalty on the accelerations,

    J(theta) = |y_theta(t_v) - v|^2 + lambda * mean_t |y''_theta(t)|^2 .

Instances are picklable, so the same object serves as a batched cost (:meth:`ViaPoint.costs`,
all samples from one ``dmp.rollout(weights=W)`` product) and as a per-vector cost sent to an
executor (calling the instance). Optionally the goal and the duration are searched too, with
cost terms that need them: a target the end of the movement must reach (different from the
demonstration's goal) and a price on the movement time.
"""

from __future__ import annotations

import numpy as np

from .._checks import as_array, positive, seconds
from ..dmp import DMP
from ..errors import InvalidInputError
from ..trajectory import Trajectory

__all__ = ["DMPSearchSpace", "ViaPoint"]

#: most samples of :class:`ViaPoint`'s demonstration (``duration / dt``)
MAX_STEPS = 1e6


class DMPSearchSpace:
    """The parameter vector of a policy search on a DMP: weights, and optionally goal and
    duration.

    ``theta = [vec(W), g, tau]``: the ``N*D`` weights (row-major, ``W.ravel()``), then the
    goal ``g`` (``D`` values, if ``goal=True``), then the duration ``tau`` (one value, if
    ``duration=True``). :attr:`sigma` is the matching vector of exploration scales, to pass
    as an optimizer's ``sigma``, so that each part explores on its own scale. A sampled
    duration is clipped to [``min_duration``, ``max_duration``] before it is used
    (:meth:`split`): the optimizer may propose any real number, the rollout always gets a
    valid duration (positive, and not so long that its grid is refused: at the default
    ``max_duration`` it has at most 10x the DMP's own samples).

    Parameters
    ----------
    dmp : DMP
        Fitted; its weights, goal and duration are the search's starting point.
    goal, duration : bool, default False
        Search over the goal / the duration too.
    weight_sigma : float, default 1
    goal_sigma : float or array_like (D,), optional
        Default: 0.1 x the largest ``|g - y0|`` of the demonstration (1 if that is 0)
        (``goal=True`` only).
    duration_sigma : float, optional
        Default: 0.1 x the DMP's duration (``duration=True`` only).
    min_duration : float, optional
        Floor of the sampled durations, in seconds, with ``0 < min_duration < dmp.duration``
        (the search starts at the DMP's duration, which must lie above the floor); default
        0.05 x the DMP's duration (``duration=True`` only).
    max_duration : float, optional
        Ceiling of the sampled durations, in seconds, with ``max_duration > dmp.duration``
        (hence above ``min_duration``); default 10 x the DMP's duration (``duration=True``
        only). A sample far above it (1e9 s) would otherwise make :meth:`rollout` build a grid
        too large to refuse only mid-search.

    Raises
    ------
    InvalidInputError
        Naming the argument: an unfitted ``dmp``, a non-positive scale, a ``goal_sigma`` of
        another length than the DMP's dimension, ``min_duration`` not in (0,
        ``dmp.duration``), ``max_duration`` not above ``dmp.duration``, or ``goal_sigma``
        without ``goal=True``, or ``min_duration`` / ``max_duration`` / ``duration_sigma``
        without ``duration=True`` (they would be ignored).
    """

    def __init__(
        self,
        dmp: DMP,
        *,
        goal: bool = False,
        duration: bool = False,
        weight_sigma: float = 1.0,
        goal_sigma=None,
        duration_sigma=None,
        min_duration=None,
        max_duration=None,
    ):
        if not isinstance(dmp, DMP):
            raise InvalidInputError(f"dmp must be a fitted DMP, got {type(dmp).__name__}")
        self.dmp = dmp
        self.shape = dmp.weights.shape  # (N, D), raises if not fitted
        n_w, n_d = int(np.prod(self.shape)), self.shape[1]
        self.goal, self.duration = bool(goal), bool(duration)
        self.n_params = n_w + (n_d if self.goal else 0) + (1 if self.duration else 0)
        self.tau0 = float(dmp.duration)
        extent = float(np.max(np.abs(dmp.goal - dmp.start)))
        parts = [np.full(n_w, positive(weight_sigma, "weight_sigma"))]
        init = [dmp.weights.ravel()]
        if self.goal:
            gs = 0.1 * (extent or 1.0) if goal_sigma is None else goal_sigma
            gs = as_array(gs, "goal_sigma", ndim=(0, 1))
            if gs.ndim == 1 and gs.shape != (n_d,):  # (np.broadcast_to's ValueError else)
                raise InvalidInputError(
                    f"goal_sigma must be one number or {n_d} (one per dimension of the DMP), "
                    f"got {gs.size}"
                )
            gs = np.broadcast_to(gs, (n_d,))
            if not np.all(gs > 0):
                raise InvalidInputError(f"goal_sigma must be positive, got {gs.tolist()}")
            parts.append(gs)
            init.append(dmp.goal)
        unused = [("goal_sigma", goal_sigma, "goal")] if not self.goal else []
        if not self.duration:
            unused += [("min_duration", min_duration, "duration")]
            unused += [("max_duration", max_duration, "duration")]
            unused += [("duration_sigma", duration_sigma, "duration")]
        for name, value, part in unused:
            if value is not None:  # it would be ignored: say so rather than run without it
                raise InvalidInputError(
                    f"{name} is used only when the {part} is searched: pass {part}=True "
                    f"(ViaPoint: search_{part}=True)"
                )
        if self.duration:
            ds = 0.1 * self.tau0 if duration_sigma is None else duration_sigma
            parts.append([positive(ds, "duration_sigma")])
            init.append([self.tau0])
        self.min_duration = positive(
            0.05 * self.tau0 if min_duration is None else min_duration, "min_duration"
        )
        if self.duration and not self.min_duration < self.tau0:
            # the search starts at the DMP's duration: with the floor at or above it, every
            # sample below the floor would get the floor's cost, the start itself clipped
            raise InvalidInputError(
                f"min_duration must be below the DMP's duration {self.tau0:g} s (the search's "
                f"starting point), got {self.min_duration:g} s"
            )
        self.max_duration = positive(
            10.0 * self.tau0 if max_duration is None else max_duration, "max_duration"
        )
        if self.duration and not self.max_duration > self.tau0:
            # the same reason from above: the start must lie strictly inside the interval
            raise InvalidInputError(
                f"max_duration must be above the DMP's duration {self.tau0:g} s (the search's "
                f"starting point) and min_duration {self.min_duration:g} s, got "
                f"{self.max_duration:g} s"
            )
        self.sigma = np.concatenate(parts).astype(float)  # (P,)
        self._initial = np.concatenate(init).astype(float)
        self._goal_slice = slice(n_w, n_w + n_d)

    @property
    def initial(self) -> np.ndarray:
        """The DMP's own parameters as a vector, shape (P,)."""
        return self._initial.copy()

    def split(self, samples):
        """Weights (K, N, D), goals (K, D) or None, durations (K,) or None of ``samples``
        (K, P); durations clipped to [``min_duration``, ``max_duration``]. A vector (P,) gives
        K = 1."""
        try:
            x = np.asarray(samples, dtype=float)
        except (TypeError, ValueError):
            raise InvalidInputError(
                f"samples must be a numeric array (K, {self.n_params})"
            ) from None
        x = x[None] if x.ndim == 1 else x
        if x.ndim != 2 or x.shape[1] != self.n_params:
            raise InvalidInputError(
                f"samples must have shape (K, {self.n_params}), got {np.shape(samples)}"
            )
        if not np.all(np.isfinite(x)):
            bad = np.argwhere(~np.isfinite(x))[0]
            raise InvalidInputError(
                f"samples contains NaN or infinite values (sample {bad[0]}, parameter {bad[1]})"
            )
        n_w = self._goal_slice.start
        weights = x[:, :n_w].reshape((-1,) + self.shape)
        goals = x[:, self._goal_slice] if self.goal else None
        durations = (
            np.clip(x[:, -1], self.min_duration, self.max_duration) if self.duration else None
        )
        return weights, goals, durations

    def rollout(self, theta, dt=None) -> Trajectory:
        """The movement of one parameter vector (its own goal and duration), e.g. to send to
        a robot."""
        w, g, tau = self.split(as_array(theta, "theta", ndim=1))
        return self.dmp.rollout(
            goal=None if g is None else g[0],
            duration=None if tau is None else float(tau[0]),
            dt=dt,
            weights=w[0],
        )


class ViaPoint:
    """dmpbbo's via-point task, optionally with a target end point and a time price.

    Cost of a rollout (``y`` in normalized time ``s = t / tau``, ``tau_0`` the fitted
    duration)::

        J = |y(s_v) - v|^2 + lambda mean_s |y''|^2
            + w_g |y(1) - g*|^2          (target_goal given)
            + w_t tau                    (time_weight > 0)

    A DMP is invariant to time scaling: with the start velocity scaled by ``tau_0 / tau``
    (the rollout's default), ``y`` as a function of ``s`` does not depend on ``tau`` and
    ``y'' = (tau_0 / tau)^2 y''_{tau_0}``. So all samples, whatever their durations, come from
    one batched rollout at ``tau_0`` (exact, not interpolated), and the acceleration term is
    scaled by ``(tau_0 / tau)^4``. With only the weights searched, ``y(1)`` stays at the
    demonstration's goal: a ``target_goal`` elsewhere needs ``search_goal=True``. The time
    price against the acceleration term has its optimum at ``tau* = (4 lambda A tau_0^4 /
    w_t)^(1/5)``, ``A = mean |y''_{tau_0}|^2`` of the final weights.

    Parameters
    ----------
    n_basis : int, default 10
    duration, dt : float, default 1 s and 10 ms
        Seconds in [1e-9, 1e9], with ``duration / dt`` between 2 and 1e6 steps.
    start, goal : array_like, shape (2,), default (0, 0) and (1, 1)
    via : array_like, shape (2,), default (0.4, 0.7)
    via_time : float, default 0.3
        Fraction of the duration at which the via-point is to be passed.
    acceleration_weight : float, default 1e-7
        ``lambda``; small enough that the optimum passes within ~1e-5 of the via-point.
    search_goal, search_duration : bool, default False
        Search over the goal / the duration too (see :class:`DMPSearchSpace`).
    weight_sigma, goal_sigma, duration_sigma, min_duration, max_duration
        Exploration scales and duration bounds of :attr:`space`.
    target_goal : array_like, shape (2,), optional
        Where the movement must end, ``g*``.
    goal_weight : float, default 1
        ``w_g``.
    time_weight : float, default 0
        ``w_t``, cost per second of movement time.
    """

    def __init__(
        self,
        n_basis: int = 10,
        duration: float = 1.0,
        dt: float = 0.01,
        start=(0.0, 0.0),
        goal=(1.0, 1.0),
        via=(0.4, 0.7),
        via_time: float = 0.3,
        acceleration_weight: float = 1e-7,
        *,
        search_goal: bool = False,
        search_duration: bool = False,
        weight_sigma: float = 1.0,
        goal_sigma=None,
        duration_sigma=None,
        min_duration=None,
        max_duration=None,
        target_goal=None,
        goal_weight: float = 1.0,
        time_weight: float = 0.0,
    ):
        start = as_array(start, "start", ndim=1)
        goal = as_array(goal, "goal", ndim=1)
        self.via = as_array(via, "via", ndim=1)
        if not start.shape == goal.shape == self.via.shape:
            raise InvalidInputError("start, goal and via must have the same length")
        duration, dt = seconds(duration, "duration"), seconds(dt, "dt")
        steps = duration / dt
        if not 2 <= steps <= MAX_STEPS:
            raise InvalidInputError(
                f"duration / dt must be between 2 and {MAX_STEPS:g} steps, got {steps:.3g} "
                f"(duration {duration:g} s, dt {dt:g} s)"
            )
        t = np.arange(int(round(steps)) + 1) * dt
        s = t / t[-1]
        y = start + np.outer(10 * s**3 - 15 * s**4 + 6 * s**5, goal - start)
        self.dmp = DMP(n_basis).fit(Trajectory(t, y))
        if not 0 < via_time < 1:
            raise InvalidInputError(f"via_time must be in (0, 1), got {via_time}")
        self.index = int(round(via_time * (t.size - 1)))
        self.acceleration_weight = positive(
            acceleration_weight, "acceleration_weight", allow_zero=True
        )
        self.target_goal = None
        if target_goal is not None:
            self.target_goal = as_array(target_goal, "target_goal", ndim=1)
            if self.target_goal.shape != goal.shape:
                raise InvalidInputError(f"target_goal must have shape {goal.shape}")
        self.goal_weight = positive(goal_weight, "goal_weight", allow_zero=True)
        self.time_weight = positive(time_weight, "time_weight", allow_zero=True)
        self.space = DMPSearchSpace(
            self.dmp,
            goal=search_goal,
            duration=search_duration,
            weight_sigma=weight_sigma,
            goal_sigma=goal_sigma,
            duration_sigma=duration_sigma,
            min_duration=min_duration,
            max_duration=max_duration,
        )
        self.shape = self.dmp.weights.shape  # (N, D)

    @property
    def initial(self) -> np.ndarray:
        """The search's starting point (the fitted DMP's weights, goal, duration), (P,)."""
        return self.space.initial

    @property
    def sigma(self) -> np.ndarray:
        """Exploration scale per parameter, (P,) (see :class:`DMPSearchSpace`)."""
        return self.space.sigma.copy()

    def rollouts(self, samples) -> Trajectory:
        """Rollouts of parameter vectors ``samples`` (K, P) at the fitted duration (one
        batched matrix product); with ``search_duration`` this is each movement in normalized
        time (positions exact, see the class docstring)."""
        w, g, _ = self.space.split(samples)
        return self.dmp.rollout(goal=g, weights=w)

    def _parts(self, samples):
        samples = np.asarray(samples, dtype=float)
        _, _, tau = self.space.split(samples)
        traj = self.rollouts(samples)
        d2 = np.sum((traj.y[:, self.index] - self.via) ** 2, axis=-1)  # (K,)
        acc = np.mean(np.sum(traj.ydd**2, axis=-1), axis=-1)  # (K,) at tau_0
        return traj, d2, acc, tau

    def costs(self, samples) -> np.ndarray:
        """Batched cost: shape (K,) for samples (K, P)."""
        traj, d2, acc, tau = self._parts(samples)
        if tau is not None:
            acc = acc * (self.space.tau0 / tau) ** 4
        cost = d2 + self.acceleration_weight * acc
        if self.target_goal is not None:
            cost = cost + self.goal_weight * np.sum((traj.y[:, -1] - self.target_goal) ** 2, -1)
        if self.time_weight > 0:
            cost = cost + self.time_weight * (self.space.tau0 if tau is None else tau)
        return cost

    def distance(self, samples) -> np.ndarray:
        """Distance of each rollout to the via-point at the via time: shape (K,) (or a float
        for one vector)."""
        samples = np.asarray(samples, dtype=float)
        traj = self.rollouts(samples)
        d = np.linalg.norm(traj.y[:, self.index] - self.via, axis=-1)
        return float(d[0]) if samples.ndim == 1 else d

    def end_error(self, samples) -> np.ndarray:
        """Distance of each rollout's end ``y(tau)`` to ``target_goal`` (K,) (float for one
        vector)."""
        if self.target_goal is None:
            raise InvalidInputError("end_error needs a target_goal")
        samples = np.asarray(samples, dtype=float)
        d = np.linalg.norm(self.rollouts(samples).y[:, -1] - self.target_goal, axis=-1)
        return float(d[0]) if samples.ndim == 1 else d

    def __call__(self, theta) -> float:
        """Per-vector cost of one parameter vector (P,)."""
        return float(self.costs(np.asarray(theta, dtype=float)[None])[0])

"""The discrete Dynamic Movement Primitive: learn from demonstrations, roll out, run online.

Equations (REFERENCES.md sections 1-2), in normalized time ``theta = t / tau``:

    dz/dtheta = K (g - y) - D z + u,       dy/dtheta = z,       x = exp(-alpha_x theta)

    "pastor"   (Pastor et al. 2009):   u = K f(x) - K (g - y0) x,   f(x) = b(x) @ w
    "ijspeert" (Ijspeert et al. 2013): u = (g - y0) * f(x)

with ``K = alpha * beta`` and ``D = alpha`` (critically damped for ``beta = alpha / 4``).
Rollouts are computed with the exact discretization of :mod:`dmpkit.dynamics`.
"""

from __future__ import annotations

import math
import warnings
from collections import OrderedDict

import numpy as np

from . import fitting, regression
from . import modelformat as mf
from ._checks import (
    as_array,
    as_vector,
    choice,
    count,
    gain,
    positive,
    samples,
    seconds,
    weights_like,
)
from .basis import GaussianBasis
from .dynamics import (
    FORMULATIONS,
    Gains,
    ResponsePlan,
    linear_map,
    response_table,
    rollout_response,
)
from .errors import DmpkitWarning, InvalidInputError
from .phase import DiscretePhase
from .spaces import Euclidean
from .trajectory import Trajectory, as_trajectory_list

__all__ = ["DMP", "METHODS", "register_space_model"]

#: learning methods: least squares in trajectory space, ridge / LWR on the forcing target
METHODS = ("trajectory", "ridge", "lwr")

_MAP_CACHE_SIZE = 8
#: rollouts of at most this many columns (batch x dimensions) skip the linear map (on any
#: grid, first call or not: see DMP.rollout)
_DIRECT_COLUMNS = 32


@mf.register("dmpkit.dmp")
class DMP(Gains):
    """Discrete DMP in Euclidean space.

    Parameters
    ----------
    n_basis : int, default 50
        Number of Gaussian basis functions per dimension.
    formulation : {"pastor", "ijspeert", "final_velocity"}, default "pastor"
        Transformation system. ``"pastor"`` (Pastor et al. 2009) has weights in position units
        and generalizes to any new start and goal (translation invariant, works when start
        equals goal). ``"ijspeert"`` (Ijspeert et al. 2013) scales the forcing by ``g - y0``.
        ``"final_velocity"`` (Muelling et al. 2013) arrives at the goal with a given velocity
        (see the notes below; fitted with ``method="trajectory"``).
    alpha : float, default 25
        ``alpha_z``; the stiffness is ``K = alpha * beta``, the damping ``D = alpha``.
    beta : float, default ``alpha / 4`` (critical damping)
    alpha_phase : float, default ``-ln(0.01)``
        Decay of the phase: 1 % at ``t = duration``.
    alpha_goal : float, default ``alpha / 2``
        Rate of the goal filter ``tau g' = alpha_goal (g_new - g)`` used by the runner.
    method : {"trajectory", "ridge", "lwr"}, default "trajectory"
        How :meth:`fit` learns the weights. ``"trajectory"``: least squares between the
        demonstration and the (exact) rollout, which needs no numerical second derivative of
        the recording and minimizes the reproduction error itself. ``"ridge"``: regression on
        the forcing target ``f_target`` of Ijspeert 2013 / Pastor 2009. ``"lwr"``: locally
        weighted regression on ``f_target``, one basis at a time.
    regularization : float, default 1e-10
        Relative ridge strength (see :func:`dmpkit.regression.ridge_normal`). Weights the data
        barely determine are pulled to the prior: 0 for ``"ijspeert"`` and ``g - y0`` for
        ``"pastor"`` (the weights that cancel the ``- K (g - y0) x`` term).
    settle_weight : float, default 1e-5
        Weight, relative to the movement, of a settling interval of one duration after the
        demonstration's end in which the fit takes the demonstration to rest at its goal (see
        :mod:`dmpkit.fitting`). Without it (0) a recording cut while still moving leaves the
        last weights free to drive the movement far past its goal after ``t = duration``
        (on the 30 LASA shapes' first demonstrations: 17 % of the extent median, 1-54 %)
        before it settles; with the default the distance from the goal after the end falls
        to 1.2 % of the extent (median; at most 5.0 %, JShape) while the reproduction error
        grows by a few 1e-4 of the extent near the end (README, "The end of a recording"). Used by
        ``method="trajectory"`` only: ``"ridge"`` and ``"lwr"`` regress the recording's
        forcing target as published, and ``formulation="final_velocity"`` ends moving by
        design.

    Attributes
    ----------
    weights : ndarray, shape (n_basis, n_dims)
        Learned weights, settable (policy search sets them).
    start, goal, start_velocity : ndarray, shape (n_dims,)
        Defaults for rollouts, from the demonstration(s) (mean over several).
    duration, dt : float
        Default movement time ``tau`` and sample time, from the demonstration(s).
    extent : float
        Size of the demonstrated movement (largest range of a dimension).
    """

    def __new__(cls, *args, space=None, **kwargs):
        # DMP(space=UnitQuaternion()) and friends build the registered model (a ManifoldDMP)
        if space is not None and not isinstance(space, Euclidean):
            for space_type, model in _SPACE_MODELS.items():
                if isinstance(space, space_type):
                    return model(*args, space=space, **kwargs)
            names = ", ".join(["Euclidean", *(t.__name__ for t in _SPACE_MODELS)])
            raise InvalidInputError(f"space must be one of {names}, got {space!r}")
        return super().__new__(cls)

    def __init__(
        self,
        n_basis: int = 50,
        formulation: str = "pastor",
        *,
        space=None,
        alpha: float = 25.0,
        beta: float | None = None,
        alpha_phase: float | None = None,
        alpha_goal: float | None = None,
        method: str = "trajectory",
        regularization: float = 1e-10,
        settle_weight: float = 1e-5,
    ):
        self.n_basis = count(n_basis, "n_basis", minimum=1)
        self.formulation = choice(formulation, "formulation", FORMULATIONS)
        self.alpha = gain(alpha, "alpha")
        self.beta = self.alpha / 4.0 if beta is None else gain(beta, "beta")
        self.alpha_phase = DiscretePhase(alpha_phase).alpha
        self.alpha_goal = self.alpha / 2.0 if alpha_goal is None else gain(alpha_goal, "alpha_goal")
        self.method = choice(method, "method", METHODS)
        if self.formulation == "final_velocity" and self.method != "trajectory":
            raise InvalidInputError(
                "formulation 'final_velocity' is fitted with method='trajectory' only"
            )
        self.regularization = positive(regularization, "regularization", allow_zero=True)
        self.settle_weight = positive(settle_weight, "settle_weight", allow_zero=True)
        _check_table_size(self)
        self._weights: np.ndarray | None = None
        self._maps: OrderedDict = OrderedDict()
        self._plans: OrderedDict = OrderedDict()  # ResponsePlan of uniform grids (few columns)

    def __getstate__(self):
        """Pickled without the grid caches (maps and plans, up to megabytes): they are
        rebuilt on first use by the same code, so a copy sent to a worker process rolls out
        bit for bit what this one does."""
        state = self.__dict__.copy()
        state["_maps"] = OrderedDict()
        state["_plans"] = OrderedDict()
        return state

    # -- hyperparameter-derived quantities ---------------------------------------------
    @property
    def table(self):
        """The cached :class:`~dmpkit.dynamics.ResponseTable` of these hyperparameters."""
        return response_table(self.stiffness, self.damping, self.n_basis, self.alpha_phase)

    @property
    def basis(self) -> GaussianBasis:
        return self.table.basis

    @property
    def is_fitted(self) -> bool:
        return self._weights is not None

    @property
    def n_dims(self) -> int:
        self._require_fitted()
        return self._weights.shape[1]

    @property
    def weights(self) -> np.ndarray:
        self._require_fitted()
        return self._weights

    @weights.setter
    def weights(self, value) -> None:
        self._require_fitted()
        self._weights = weights_like(value, self._weights)

    def _require_fitted(self):
        if self._weights is None:
            raise InvalidInputError("this DMP is not fitted yet: call fit(demonstration) first")

    def hyperparameters(self) -> dict:
        return {
            "n_basis": self.n_basis,
            "formulation": self.formulation,
            "alpha": self.alpha,
            "beta": self.beta,
            "alpha_phase": self.alpha_phase,
            "alpha_goal": self.alpha_goal,
            "method": self.method,
            "regularization": self.regularization,
            "settle_weight": self.settle_weight,
        }

    def __repr__(self) -> str:
        state = f", n_dims={self.n_dims}" if self.is_fitted else ", unfitted"
        return f"DMP(n_basis={self.n_basis}, formulation={self.formulation!r}{state})"

    # -- learning ------------------------------------------------------------------------
    def fit(self, demonstrations) -> DMP:
        """Learn the weights from one demonstration or several.

        Several demonstrations may differ in duration, sampling rate and start/goal; they are
        fitted jointly in normalized time (one set of weights for all).

        With ``method="trajectory"`` (the default) the weights and each demonstration's start
        velocity minimize the mean over the demonstrations of
        ``int_0^1 |y_w(theta) - y_j(theta)|^2 dtheta``, the squared distance between the exact
        rollout from the demonstration's start towards its goal and the demonstration itself,
        integrated over normalized time by a fixed quadrature (see :mod:`dmpkit.fitting`).
        Every demonstration counts the same, whatever its length and sampling rate, the
        result does not depend on the time grid beyond the ``O(h^4)`` error of interpolating
        between samples, and no derivative of the recording is needed (given velocities are
        not used). :attr:`start_velocity` is then the fitted one (the mean over the
        demonstrations). ``"ridge"`` and ``"lwr"`` regress the forcing target computed from
        the demonstration's velocities and accelerations, samples weighted by their share of
        the movement's time (Ijspeert et al. 2013, Eq. 2.9 and 2.14).

        Parameters
        ----------
        demonstrations : Trajectory or sequence of Trajectory
            Each of shape ``(T_j, D)``, the same ``D`` for all.

        Returns
        -------
        self
        """
        demos = as_trajectory_list(demonstrations)
        n_dims = demos[0].n_dims
        for j, d in enumerate(demos):
            if d.n_dims != n_dims:
                raise InvalidInputError(
                    f"demonstrations[{j}] has {d.n_dims} dimensions, demonstrations[0] has {n_dims}"
                )
            seconds(d.duration, f"demonstrations[{j}] duration")
        starts = np.array([d.y[0] for d in demos])  # (J, D)
        goals = np.array([d.y[-1] for d in demos])  # (J, D)
        extent = max(d.extent for d in demos)
        if extent <= 0:
            raise InvalidInputError("the demonstration does not move (all positions are equal)")
        amplitude = goals - starts  # (J, D)
        if self.formulation == "ijspeert":
            self._check_amplitude(amplitude, extent)
        fitted_starts = None  # start velocities (J, D) when the method fits them
        if self.formulation == "final_velocity":
            w = self._fit_final_velocity(demos)
        elif self.method == "trajectory":
            w, fitted_starts = self._fit_trajectory(demos)
        else:
            w = self._fit_forcing(demos, amplitude)
        if self.formulation == "ijspeert":
            w[:, np.all(np.abs(amplitude) <= 1e-12 * extent, axis=0)] = 0.0
        self._weights = w
        if fitted_starts is None:
            fitted_starts = np.array([d.start_velocity for d in demos])
        if len(demos) == 1:  # the common case, without the averaging machinery
            d = demos[0]
            self.start, self.goal = starts[0], goals[0]
            self.start_velocity = fitted_starts[0]
            self.duration, self.dt = d.duration, d.sample_time
        else:
            self.start = starts.mean(axis=0)
            self.goal = goals.mean(axis=0)
            self.start_velocity = fitted_starts.mean(axis=0)
            self.duration = float(np.mean([d.duration for d in demos]))
            self.dt = float(np.mean([d.sample_time for d in demos]))
        self.extent = float(extent)
        if self.formulation == "final_velocity":
            self.goal_velocity = np.mean([d.yd[-1] for d in demos], axis=0)
            self.start_acceleration = np.mean([d.ydd[0] for d in demos], axis=0)
        self._maps.clear()
        self._plans.clear()
        return self

    def _fit_final_velocity(self, demos):
        """Least squares on ``y - g_m`` with ``eps(1) = eps'(1) = 0`` (see final_velocity)."""
        k_b = self.n_basis
        gram, rhs = fitting.final_velocity_normal_equations(self._trajectory_fit(0.0), demos)
        end = self.table.sample(np.array([1.0]))[0, :2, :k_b]  # (2, N): eps(1), eps'(1)
        scale = np.trace(gram) / k_b
        kkt = np.zeros((k_b + 2, k_b + 2))
        kkt[:k_b, :k_b] = gram + self.regularization * scale * np.eye(k_b)
        kkt[:k_b, k_b:] = end.T * scale
        kkt[k_b:, :k_b] = end * scale
        sol = np.linalg.lstsq(kkt, np.vstack([rhs, np.zeros((2, rhs.shape[1]))]), rcond=None)[0]
        return np.ascontiguousarray(sol[:k_b])

    def _check_amplitude(self, amplitude, extent):
        small = np.abs(amplitude) < 1e-2 * extent  # (J, D)
        if np.any(small):
            dims = sorted(set(np.nonzero(small)[1].tolist()))
            warnings.warn(
                f"formulation 'ijspeert' scales the forcing term by g - y0, which is (nearly) "
                f"zero in dimension(s) {dims}: a dimension with g == y0 stays at its start, and "
                f"a small g - y0 amplifies the forcing when the goal changes. Use "
                f"formulation='pastor' for movements that return to their start.",
                DmpkitWarning,
                stacklevel=3,
            )

    def _prior(self, amplitude):
        if self.formulation == "pastor":
            return np.broadcast_to(amplitude.mean(axis=0), (self.n_basis, amplitude.shape[1]))
        return None

    def _trajectory_fit(self, settle_weight=None) -> fitting.TrajectoryFit:
        return fitting.trajectory_fit(
            self.stiffness,
            self.damping,
            self.n_basis,
            self.alpha_phase,
            self.regularization,
            self.settle_weight if settle_weight is None else settle_weight,
        )

    def _fit_trajectory(self, demos):
        """Least squares between the demonstrations and the exact rollout (see fitting):
        weights (N, D) and start velocities (J, D)."""
        if self.formulation == "pastor":
            return fitting.fit_pastor(self._trajectory_fit(), demos, self.stiffness)
        return fitting.fit_ijspeert(self._trajectory_fit(), demos)

    def _fit_forcing(self, demos, amplitude):
        """Regression on the forcing target (Ijspeert 2013 Eq. 2.9; Pastor 2009).

        Samples are weighted by their trapezoidal quadrature weights in normalized time
        (:func:`~dmpkit.fitting.sample_weights`), so that each demonstration counts the same
        and densely sampled stretches do not dominate.
        """
        basis = self.basis
        rows, targets, scales, psis, quads = [], [], [], [], []
        stiffness, damping = self.stiffness, self.damping
        for demo, amp in zip(demos, amplitude, strict=True):
            tau = demo.duration
            theta = (demo.t - demo.t[0]) / tau
            quads.append(fitting.sample_weights(theta))
            x = basis.phase.value(theta)
            g, y0 = demo.y[-1], demo.y[0]
            acc = tau**2 * demo.ydd
            vel = tau * demo.yd
            if self.formulation == "pastor":
                f = (acc + damping * vel) / stiffness - (g - demo.y) + np.outer(x, g - y0)
            else:
                f = acc - (stiffness * (g - demo.y) - damping * vel)
            rows.append(basis.features(x))
            targets.append(f)
            scales.append(np.broadcast_to(amp, f.shape) * x[:, None])
            if self.method == "lwr":
                psis.append(np.exp(-basis.widths * (x[:, None] - basis.centers) ** 2))
        design = np.concatenate(rows)  # (T, N)
        target = np.concatenate(targets)  # (T, D)
        quad = np.concatenate(quads)  # (T,)
        if self.method == "lwr":
            psi = np.concatenate(psis) * quad[:, None]
        if self.formulation == "pastor":
            prior = self._prior(amplitude)
            if self.method == "lwr":
                x_all = design.sum(axis=1)
                return regression.locally_weighted(psi, x_all, target, prior)
            root = np.sqrt(quad)[:, None]
            return regression.ridge(root * design, root * target, self.regularization, prior)
        amp_rows = np.concatenate(
            [
                np.broadcast_to(a, (r.shape[0], a.shape[0]))
                for a, r in zip(amplitude, rows, strict=True)
            ]
        )  # (T, D)
        if self.method == "lwr":
            s = np.concatenate(scales)  # (T, D) = x * (g - y0)
            return regression.locally_weighted(psi, s, target)
        weighted = amp_rows * quad[:, None]  # (T, D)
        gram = np.einsum("tk,tl,td->dkl", design, design, amp_rows * weighted)
        rhs = np.einsum("tk,td->dk", design, weighted * target)
        w = regression.ridge_normal(gram, rhs[:, :, None], self.regularization)[:, :, 0]
        return np.ascontiguousarray(w.T)

    # -- rollout -----------------------------------------------------------------------
    def _coefficients(self, weights, start, start_velocity, goal, duration):
        """Per-dimension coefficients of :func:`~dmpkit.dynamics.linear_map`: (B, N+4, D)."""
        amp = goal - start  # (B, D)
        if self.formulation == "pastor":
            c_basis = self.stiffness * weights  # (B, N, D)
            c_phase = -self.stiffness * amp
        else:
            c_basis = amp[:, None, :] * weights
            c_phase = np.zeros_like(amp)
        b = c_basis.shape[0]
        coef = np.empty((b, self.n_basis + 4, amp.shape[-1]))
        coef[:, : self.n_basis] = c_basis
        coef[:, self.n_basis] = c_phase
        coef[:, self.n_basis + 1] = start - goal
        coef[:, self.n_basis + 2] = duration * start_velocity
        coef[:, self.n_basis + 3] = goal
        return coef

    def time_grid(self, duration=None, dt=None, end_time=None) -> np.ndarray:
        """Uniform grid ``0, dt, 2 dt, ...`` up to ``end_time`` (default: the duration)."""
        self._require_fitted()
        duration = self.duration if duration is None else seconds(duration, "duration")
        dt = self.dt if dt is None else seconds(dt, "dt")
        end = duration if end_time is None else seconds(end_time, "end_time")
        n = int(math.floor(end / dt + 1e-7)) + 1
        if n < 2:
            raise InvalidInputError(f"dt={dt} is longer than the rollout ({end} s)")
        samples(n, f"a rollout of {end:g} s at dt={dt:g}")
        return dt * np.arange(n)

    def _plan(self, t, duration, key):
        """The :class:`~dmpkit.dynamics.ResponsePlan` of a grid (kept for a uniform one)."""
        if key is None:
            return ResponsePlan(self.table, t, duration)
        plans = self._plans
        if key in plans:
            plans.move_to_end(key)
            return plans[key]
        plan = plans[key] = ResponsePlan(self.table, t, duration)
        if len(plans) > _MAP_CACHE_SIZE:
            plans.popitem(last=False)
        return plan

    def _map(self, t, duration, key):
        if key is not None and key in self._maps:
            self._maps.move_to_end(key)
            return self._maps[key]
        lmap = linear_map(self.table, t, duration)
        if key is not None:
            self._maps[key] = lmap
            if len(self._maps) > _MAP_CACHE_SIZE:
                self._maps.popitem(last=False)
        return lmap

    def rollout(
        self,
        start=None,
        goal=None,
        duration: float | None = None,
        dt: float | None = None,
        *,
        start_velocity=None,
        weights=None,
        t=None,
        end_time: float | None = None,
        couplings=None,
        goal_velocity=None,
        start_acceleration=None,
    ) -> Trajectory:
        """Open-loop movement from ``start`` to ``goal`` lasting ``duration``.

        Every argument defaults to the demonstration's value, so ``dmp.rollout()`` of a
        uniformly sampled demonstration has the demonstration's samples. Computed exactly
        (up to the tabulated forcing term) for any ``dt`` and ``duration``; leading batch
        dimensions of ``start``, ``goal``, ``start_velocity`` and ``weights`` broadcast.
        A rollout of at most 32 columns (batch x dimensions) is interpolated from the table
        (:func:`~dmpkit.dynamics.rollout_response`; a uniform grid keeps its interpolation
        plan), a larger batch is one product with the grid's linear map (built once and
        cached). The path depends on the arguments alone: the same arguments give the same
        trajectory bit for bit, whatever was rolled out before, in this process or another
        (the two paths agree to rounding).

        Parameters
        ----------
        start, goal, start_velocity : array_like, shape (..., D), optional
            The default start velocity is the demonstration's, scaled by
            ``demo duration / duration`` so that a slower movement starts slower.
        duration : float, optional
            Movement time ``tau`` in seconds.
        dt : float, optional
            Sample time of the output grid.
        weights : array_like, shape (..., N, D), optional
            Weights to use instead of :attr:`weights` (a batch of them for policy search).
        t : array_like, shape (T,), optional
            Explicit non-negative, increasing output times (instead of ``dt``/``end_time``).
        end_time : float, optional
            Last time of the grid when longer (or shorter) than the duration.
        couplings : sequence of Coupling, optional
            Coupling terms (obstacles, ...). The rollout then runs through
            :class:`~dmpkit.runner.Runner` steps on the output grid (single rollouts only).
        goal_velocity, start_acceleration : array_like, shape (..., D), optional
            ``formulation="final_velocity"`` only: the velocity to arrive with at
            ``t = duration`` and the start acceleration (defaults: the demonstration's).

        Returns
        -------
        Trajectory
            ``t`` of shape (T,), ``y``, ``yd``, ``ydd`` of shape (..., T, D).
        """
        self._require_fitted()
        n_dims = self.n_dims
        duration = self.duration if duration is None else seconds(duration, "duration")
        start = self.start if start is None else as_vector(start, "start", n_dims)
        goal = self.goal if goal is None else as_vector(goal, "goal", n_dims)
        if start_velocity is None:  # keep the demonstration's scaled velocity tau * yd0
            v0 = self.start_velocity * (self.duration / duration)
        else:
            v0 = as_vector(start_velocity, "start_velocity", n_dims)
        if weights is None:
            w = self._weights
        else:
            w = as_array(weights, "weights")
            if w.ndim < 2 or w.shape[-2:] != self._weights.shape:
                raise InvalidInputError(
                    f"weights must have shape (..., {self.n_basis}, {n_dims}), got {w.shape}"
                )
        if t is None:
            grid = self.time_grid(duration, dt, end_time)
            key = ("uniform", grid.size, grid[1], duration)
        else:
            if dt is not None or end_time is not None:
                raise InvalidInputError("give t, or dt/end_time, not both")
            grid = as_array(t, "t", ndim=1)
            if grid.size < 1 or grid[0] < 0 or np.any(np.diff(grid) <= 0):
                raise InvalidInputError("t must be non-negative and strictly increasing")
            key = None
        try:
            batch = np.broadcast_shapes(
                start.shape[:-1], goal.shape[:-1], v0.shape[:-1], w.shape[:-2]
            )
        except ValueError:
            raise InvalidInputError(
                f"batch shapes do not broadcast: start {start.shape}, goal {goal.shape}, "
                f"start_velocity {v0.shape}, weights {w.shape}"
            ) from None
        fv = self.formulation == "final_velocity"
        if not fv and (goal_velocity is not None or start_acceleration is not None):
            raise InvalidInputError(
                "goal_velocity and start_acceleration need formulation='final_velocity'"
            )
        if fv:
            gv = (
                self.goal_velocity
                if goal_velocity is None
                else as_vector(goal_velocity, "goal_velocity", n_dims)
            )
            a0 = (
                self.start_acceleration * (self.duration / duration) ** 2
                if start_acceleration is None
                else as_vector(start_acceleration, "start_acceleration", n_dims)
            )
            if couplings:
                raise InvalidInputError(
                    "couplings are not supported with formulation='final_velocity'"
                )
            return self._final_velocity_rollout(grid, key, duration, w, start, v0, a0, goal, gv)
        if couplings:
            return self._coupled_rollout(grid, batch, start, goal, v0, w, duration, couplings)
        nb = math.prod(batch)
        flat = lambda a, tail: np.broadcast_to(a, batch + tail).reshape((nb,) + tail)  # noqa: E731
        coef = self._coefficients(
            flat(w, w.shape[-2:]),
            flat(start, (n_dims,)),
            flat(v0, (n_dims,)),
            flat(goal, (n_dims,)),
            duration,
        )
        n_t = grid.size
        if nb * n_dims <= _DIRECT_COLUMNS:
            # a few columns: no map (building one costs several rollouts); a uniform grid
            # keeps its plan (interval indices, Hermite weights, transitions), computed by
            # the same code as on the first call: the path depends on the arguments alone,
            # never on the call history, so the same arguments give the same trajectory bit
            # for bit (the map product agrees with this path only to rounding, ~1e-16)
            cols = coef.transpose(1, 0, 2).reshape(self.n_basis + 4, nb * n_dims)
            plan = self._plan(grid, duration, key)
            out = rollout_response(self.table, grid, duration, cols, plan)  # (3, T, B D)
            out = np.moveaxis(out.reshape(3, n_t, nb, n_dims), 2, 0)
        else:
            out = np.matmul(self._map(grid, duration, key), coef)  # (B, 3T, D): one product
        out = out.reshape(batch + (3, n_t, n_dims))
        return Trajectory._trusted(grid, out[..., 0, :, :], out[..., 1, :, :], out[..., 2, :, :])

    def _final_velocity_rollout(self, grid, key, duration, w, start, v0, a0, goal, gv):
        from .final_velocity import final_velocity_map

        key = None if key is None else ("final_velocity",) + key
        if key is not None and key in self._maps:
            lmap = self._maps[key]
        else:
            lmap = final_velocity_map(self.table, grid, duration)
            if key is not None:
                self._maps[key] = lmap
                if len(self._maps) > _MAP_CACHE_SIZE:
                    self._maps.popitem(last=False)
        n_dims = self.n_dims
        try:
            batch = np.broadcast_shapes(
                start.shape[:-1],
                goal.shape[:-1],
                v0.shape[:-1],
                w.shape[:-2],
                gv.shape[:-1],
                a0.shape[:-1],
            )
        except ValueError:
            raise InvalidInputError("batch shapes of the arguments do not broadcast") from None
        nb = math.prod(batch)

        def flat(a, tail):
            return np.broadcast_to(a, batch + tail).reshape((nb,) + tail)

        coef = np.zeros((nb, self.n_basis + 6, n_dims))
        coef[:, : self.n_basis] = flat(w, w.shape[-2:])
        for j, value in enumerate((start, v0, a0, goal, gv)):
            coef[:, self.n_basis + 1 + j] = flat(value, (n_dims,))
        out = np.matmul(lmap, coef).reshape(batch + (3, grid.size, n_dims))
        return Trajectory._trusted(grid, out[..., 0, :, :], out[..., 1, :, :], out[..., 2, :, :])

    def _coupled_rollout(self, grid, batch, start, goal, v0, w, duration, couplings):
        """Step a :class:`~dmpkit.runner.Runner` with ``couplings`` over ``grid``.

        The steps of a uniform grid (``dt * arange(n)``) differ in their last bits; a step that
        agrees with the previous one to rounding (relative 1e-9) reuses its ``dt`` exactly, so
        the runner keeps its step matrices instead of rebuilding them (the positions then
        differ from stepping the raw differences by rounding only).
        """
        if batch:
            raise InvalidInputError("a rollout with couplings takes one start, goal and weights")
        from .runner import Runner

        run = Runner(
            self,
            start=start,
            goal=goal,
            duration=duration,
            start_velocity=v0,
            couplings=couplings,
            weights=w,
        )
        at_zero = grid[0] == 0
        steps = np.diff(grid) if at_zero else np.diff(np.concatenate([[0.0], grid]))
        n = steps.size
        y = np.empty((n + 1, self.n_dims))
        yd = np.empty_like(y)
        ydd = np.empty_like(y)
        s = run.state
        y[0], yd[0], ydd[0] = s.y, s.yd, s.ydd
        step = run.step
        prev = 0.0
        for k, dt in enumerate(steps.tolist(), 1):
            if abs(dt - prev) > 1e-9 * prev:
                prev = dt
            s = step(prev)
            y[k], yd[k], ydd[k] = s.y, s.yd, s.ydd
        if not at_zero:
            y, yd, ydd = y[1:], yd[1:], ydd[1:]
        return Trajectory._trusted(grid, y, yd, ydd)

    def runner(self, start=None, goal=None, duration=None, *, start_velocity=None, **kwargs):
        """A closed-loop :class:`~dmpkit.runner.Runner` starting at ``start``.

        Keyword arguments are passed on to :class:`~dmpkit.runner.Runner` (phase-stopping
        gains and so on).
        """
        from .runner import Runner

        if self.formulation == "final_velocity":
            from .final_velocity import FinalVelocityRunner

            return FinalVelocityRunner(
                self,
                start=start,
                goal=goal,
                duration=duration,
                start_velocity=start_velocity,
                **kwargs,
            )
        return Runner(
            self, start=start, goal=goal, duration=duration, start_velocity=start_velocity, **kwargs
        )

    def forcing(self, phase) -> np.ndarray:
        """The learned function ``f(x) = b(x) @ w`` at phase values ``x``: (..., D)."""
        self._require_fitted()
        return self.basis.features(as_array(phase, "phase")) @ self._weights

    # -- persistence --------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Everything needed to rebuild this DMP, as JSON-compatible values.

        Format ``"dmpkit.dmp"`` (:mod:`dmpkit.modelformat`): ``space``, ``n_dims``,
        ``hyperparameters``, ``weights`` (n_basis, n_dims) and the rollout ``defaults``.
        """
        self._require_fitted()
        defaults = {
            "start": self.start.tolist(),
            "goal": self.goal.tolist(),
            "start_velocity": self.start_velocity.tolist(),
            "duration": self.duration,
            "dt": self.dt,
            "extent": self.extent,
        }
        if self.formulation == "final_velocity":
            defaults["goal_velocity"] = self.goal_velocity.tolist()
            defaults["start_acceleration"] = self.start_acceleration.tolist()
        return mf.envelope(
            self.model_format,
            {
                "space": "euclidean",
                "n_dims": self.n_dims,
                "hyperparameters": file_hyperparameters(self),
                "weights": self.weights.tolist(),
                "defaults": defaults,
            },
        )

    @classmethod
    def from_dict(cls, data: dict) -> DMP:
        """Rebuild a DMP from :meth:`to_dict` output.

        Raises
        ------
        ModelFormatError
            If the dictionary is of another format or version, lacks a field, or holds a
            value of the wrong type, shape or range.
        """
        mf.check_envelope(data, cls.model_format)
        space = mf.field(data, "space", "model")
        if space != "euclidean":
            raise mf.ModelFormatError(f"space {space!r} is not supported by this version")
        n_dims = mf.count(mf.field(data, "n_dims", "model"), "n_dims", 10**6)
        hyper = mf.field(data, "hyperparameters", "model")
        kwargs = {}
        for key, kind in _HYPER.items():
            if key in _HYPER_ADDED and key not in hyper:
                kwargs[key] = _HYPER_ADDED[key]  # a file from before the field existed
                continue
            value = mf.field(hyper, key, "hyperparameters")
            name = f"hyperparameters.{key}"
            if kind == "int":
                kwargs[key] = mf.count(value, name, 100000)
            elif kind == "str":
                kwargs[key] = mf.string(value, name)
            else:
                kwargs[key] = mf.number(value, name, kind)
        dmp = mf.construct(cls, kwargs.pop("n_basis"), **kwargs)
        weights = mf.array(mf.field(data, "weights", "model"), "weights", (dmp.n_basis, n_dims))
        defaults = mf.field(data, "defaults", "model")
        vec = {
            k: mf.array(mf.field(defaults, k, "defaults"), f"defaults.{k}", (n_dims,))
            for k in ("start", "goal", "start_velocity")
        }
        times = {
            k: mf.number(mf.field(defaults, k, "defaults"), f"defaults.{k}", kind)
            for k, kind in (("duration", "time"), ("dt", "time"), ("extent", "pos"))
        }
        if times["dt"] > times["duration"] * 1e6:
            raise mf.ModelFormatError(
                "defaults.dt is implausibly large relative to defaults.duration"
            )
        if dmp.formulation == "final_velocity":
            for k in ("goal_velocity", "start_acceleration"):
                value = mf.array(mf.field(defaults, k, "defaults"), f"defaults.{k}", (n_dims,))
                setattr(dmp, k, value)
        dmp._weights = weights
        dmp.start, dmp.goal, dmp.start_velocity = vec["start"], vec["goal"], vec["start_velocity"]
        dmp.duration, dmp.dt, dmp.extent = times["duration"], times["dt"], times["extent"]
        return dmp

    def save(self, path, *, overwrite: bool = False) -> None:
        """Write the model as JSON. An existing file is kept unless ``overwrite=True``."""
        from .io import save

        save(self, path, overwrite=overwrite)


#: the hyperparameters of a model file and how each is checked (dmpkit.modelformat)
_HYPER = {
    "n_basis": "int",
    "formulation": "str",
    "alpha": "pos",
    "beta": "pos",
    "alpha_phase": "pos",
    "alpha_goal": "pos",
    "method": "str",
    "regularization": "nonneg",
    "settle_weight": "nonneg",
}

#: hyperparameters added after format version 1, and the value that files without them were
#: fitted with
_HYPER_ADDED = {"settle_weight": 0.0}


def file_hyperparameters(model) -> dict:
    """``model.hyperparameters()`` as written to a model file: a hyperparameter added later is
    left out when it has the value files without it mean, so that such a file is saved back
    to the same bytes."""
    hyper = model.hyperparameters()
    for key, value in _HYPER_ADDED.items():
        if key in hyper and hyper[key] == value:
            del hyper[key]
    return hyper


def _check_table_size(dmp) -> None:
    """Refuse hyperparameters whose response table would be enormous, before building it."""
    from .dynamics import estimate_table_bytes

    size = estimate_table_bytes(dmp.stiffness, dmp.damping, dmp.n_basis, dmp.alpha_phase)
    if size > 2 * 2**30:
        raise InvalidInputError(
            f"n_basis={dmp.n_basis}, alpha={dmp.alpha}, alpha_phase={dmp.alpha_phase:.3g} need a "
            f"response table of {size / 2**30:.1f} GiB: use fewer basis functions, a faster "
            f"phase decay or smaller gains"
        )


#: space type -> model class built by ``DMP(space=...)``; filled by the modules above (manifold)
_SPACE_MODELS: dict[type, type] = {}


def register_space_model(*space_types):
    """Class decorator: ``DMP(space=s)`` builds this class when ``s`` is one of ``space_types``.

    This is how ``DMP(space=UnitQuaternion())`` returns a manifold DMP although this module
    never imports :mod:`dmpkit.manifold` (which sits above it and registers itself).
    """

    def decorate(cls):
        for space_type in space_types:
            _SPACE_MODELS[space_type] = cls
        return cls

    return decorate

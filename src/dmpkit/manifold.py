"""DMPs on orientations, rotation matrices, SPD matrices and poses (REFERENCES.md section 4).

``DMP(space=UnitQuaternion())`` (or ``SO3()``, ``SPD(n)``, ``Pose()``) returns a
:class:`ManifoldDMP`, with the same ``fit`` / ``rollout`` / ``runner`` / ``save`` API.

Formulations
------------
``"goal_tangent"`` (default for every space)
    The DMP runs on the tangent coordinates of the point at the goal (rotation vector of
    ``q * conj(g)``; whitened SPD logarithm; position and rotation vector for poses): an ordinary
    Euclidean DMP (``"pastor"`` form) with goal 0. This is the formulation of Koutras & Doulgeri
    2019 for orientations and of Abu-Dakka & Kyrki 2020 for SPD matrices. The exact integrator,
    batch rollouts and every guarantee of the Euclidean DMP carry over; every output is a valid
    point by construction (``Exp`` of a tangent vector), so structure cannot drift; generalizing
    to goals near 180 degrees from the start is well defined (the tangent path is made
    continuous across the angle pi).
``"ude"`` (quaternions and rotation matrices)
    Ude, Nemec, Petric, Morimoto 2014 (ICRA):
    ``tau eta' = alpha (beta Log(g conj(q)) - eta) + f(x)``, ``q(t + dt) = Exp(dt eta / tau) q(t)``
    (``Log`` here is the rotation vector, ``= 2 log`` of the paper), ``eta = tau omega``. Its
    attractor is nonlinear in ``q``, so rollouts integrate it numerically (second-order
    exponential-map midpoint steps of at most 2e-3 normalized time) and the weights are fitted by
    ridge regression on the forcing target; rollouts take batches of weights and
    :class:`~dmpkit.ude.UdeRunner` steps it online (goal filter, phase stopping). See
    :mod:`dmpkit.ude`. It is provided for comparison with the literature.

Velocities: angular velocities and accelerations in the world frame for rotations (so
``omega = J_l(r) dr/dt`` with ``J_l`` the left Jacobian of SO(3)); ``dX/dt`` and ``d^2X/dt^2``
for SPD, exact from the tangent derivatives by the Daleckii-Krein formulas
(:func:`~dmpkit.spaces.expm_symmetric_derivatives`); ``[v, omega]`` for poses.
"""

from __future__ import annotations

import math
import re

import numpy as np

from . import modelformat as mf
from ._checks import as_array, choice, seconds
from .dmp import file_hyperparameters, register_space_model
from .errors import InvalidInputError
from .runner import State
from .spaces import (
    MAX_CONDITION,
    MEASURED_QUATERNION_TOLERANCE,
    MEASURED_ROTATION_TOLERANCE,
    SO3,
    SPD,
    Euclidean,
    ManifoldTrajectory,
    Pose,
    UnitQuaternion,
    _eigh,
    _mandel_gather,
    _matrix_quaternion,
    _quat_matrix_floats,
    _sym_fn,
    angular_rates,
    as_quaternion,
    check_measured_norm,
    expm_symmetric_derivative_inverse,
    expm_symmetric_derivatives,
    left_jacobian,
    make_sign_continuous,
    mandel,
    spd_goal_filter_step,
    spd_sample,
    unmandel,
    validate_measured,
)
from .spaces import quat_log_of_product as _log_of_product
from .trajectory import Trajectory
from .ude import UdeRunner, _exp_times, fit_ude, integrate

__all__ = [
    "ManifoldDMP",
    "ManifoldTrajectory",
    "ManifoldRunner",
    "MANIFOLD_FORMULATIONS",
    "MEASURED_QUATERNION_TOLERANCE",
    "MEASURED_ROTATION_TOLERANCE",
]

MANIFOLD_FORMULATIONS = ("goal_tangent", "ude")

_LOW, _HIGH = 1.0 - MEASURED_QUATERNION_TOLERANCE, 1.0 + MEASURED_QUATERNION_TOLERANCE


def _demo_arrays(demo, space, normalize, name="demonstrations"):
    """(t, points) from a Trajectory (flattened points) or a (t, points) pair; ``name`` names
    the demonstration in errors."""
    if isinstance(demo, Trajectory):
        t, pts = demo.t, demo.y
        pts = pts.reshape(pts.shape[:-1] + space.point_shape) if len(space.point_shape) > 1 else pts
    elif isinstance(demo, tuple | list) and len(demo) == 2:
        t = as_array(demo[0], "t", ndim=1)
        pts = as_array(demo[1], "points")
    else:
        raise InvalidInputError("each demonstration must be a Trajectory or a (t, points) pair")
    if pts.shape[0] != t.shape[0]:
        raise InvalidInputError(f"points have {pts.shape[0]} samples but t has {t.shape[0]}")
    pts = space.validate(pts, f"{name} (points)", normalize=normalize)
    if isinstance(space, UnitQuaternion):
        pts = make_sign_continuous(pts)
    elif isinstance(space, Pose):
        pts = np.concatenate([pts[:, :3], make_sign_continuous(pts[:, 3:])], axis=1)
    return t, pts


@register_space_model(UnitQuaternion, SO3, SPD, Pose)
@mf.register("dmpkit.manifold_dmp")
class ManifoldDMP:
    """A DMP on a :mod:`dmpkit.spaces` space (created by ``DMP(space=...)``).

    Parameters
    ----------
    n_basis : int, default 50
    formulation : {"goal_tangent", "ude"}, default "goal_tangent"
    space : UnitQuaternion, SO3, SPD or Pose
    alpha, beta, alpha_phase, alpha_goal, regularization, settle_weight
        As for :class:`~dmpkit.dmp.DMP` (``settle_weight`` is used by ``"goal_tangent"``).
    """

    def __init__(
        self,
        n_basis=50,
        formulation=None,
        *,
        space,
        alpha=25.0,
        beta=None,
        alpha_phase=None,
        alpha_goal=None,
        regularization=1e-10,
        method=None,
        settle_weight=1e-5,
    ):
        from .dmp import DMP

        if isinstance(space, Euclidean) or not isinstance(space, UnitQuaternion | SO3 | SPD | Pose):
            raise InvalidInputError(
                f"space must be UnitQuaternion, SO3, SPD or Pose, got {space!r}"
            )
        self.space = space
        self.formulation = choice(
            formulation or "goal_tangent", "formulation", MANIFOLD_FORMULATIONS
        )
        if self.formulation == "ude" and not isinstance(space, UnitQuaternion | SO3):
            raise InvalidInputError("formulation 'ude' is defined for UnitQuaternion and SO3 only")
        inner_method = "trajectory" if self.formulation == "goal_tangent" else "ridge"
        if method is not None and method != inner_method:
            raise InvalidInputError(
                f"formulation {self.formulation!r} uses method={inner_method!r}"
            )
        self._inner = DMP(
            n_basis,
            "pastor" if self.formulation == "goal_tangent" else "ijspeert",
            alpha=alpha,
            beta=beta,
            alpha_phase=alpha_phase,
            alpha_goal=alpha_goal,
            method=inner_method,
            regularization=regularization,
            settle_weight=settle_weight,
        )
        self.n_basis = self._inner.n_basis
        self.alpha, self.beta = self._inner.alpha, self._inner.beta
        self.alpha_phase, self.alpha_goal = self._inner.alpha_phase, self._inner.alpha_goal
        self.regularization = self._inner.regularization
        self.settle_weight = self._inner.settle_weight
        self.method = inner_method
        self._fitted = False

    # -- shared with DMP ---------------------------------------------------------------
    @property
    def is_fitted(self) -> bool:
        return self._fitted

    @property
    def n_dims(self) -> int:
        return self.space.n_tangent

    @property
    def weights(self) -> np.ndarray:
        self._require_fitted()
        return self._inner.weights

    @weights.setter
    def weights(self, value) -> None:
        self._require_fitted()
        self._inner.weights = value

    def _require_fitted(self):
        if not self._fitted:
            raise InvalidInputError("this DMP is not fitted yet: call fit(demonstration) first")

    def hyperparameters(self) -> dict:
        h = self._inner.hyperparameters()
        h["formulation"] = self.formulation
        return h

    def __repr__(self) -> str:
        return (
            f"DMP(space={self.space!r}, n_basis={self.n_basis}, formulation={self.formulation!r})"
        )

    # -- learning ------------------------------------------------------------------------
    def fit(self, demonstrations, *, normalize: bool = False) -> ManifoldDMP:
        """Learn from demonstrations of points on the space.

        Parameters
        ----------
        demonstrations : Trajectory, (t, points) pair, or a list of them
            Quaternions (T, 4) ``(w, x, y, z)``, rotation matrices (T, 3, 3) (or (T, 9) in a
            Trajectory), SPD matrices (T, n, n), poses (T, 7) ``(x, y, z, qw, qx, qy, qz)``.
            Quaternion sign flips are removed first.
        normalize : bool
            Project the points onto the space instead of rejecting those off it (see
            :mod:`dmpkit.spaces`): quaternions are normalized, rotation matrices replaced by the
            nearest rotation (polar factor), SPD matrices by their symmetric part. Zero
            quaternions, rank-deficient matrices and reflections are rejected either way.
            Without it, quaternions must be unit within 1e-6 and rotation matrices orthonormal
            within 1e-6 (entries of ``R^T R - I``) with ``det R = +1``.
        """
        if isinstance(demonstrations, list):
            demos = [
                _demo_arrays(d, self.space, normalize, f"demonstrations[{i}]")
                for i, d in enumerate(demonstrations)
            ]
        else:
            demos = [_demo_arrays(demonstrations, self.space, normalize)]
        if not demos:
            raise InvalidInputError("demonstrations is empty")
        tangents = []
        for t, pts in demos:
            goal = pts[-1]
            tangents.append(Trajectory(t, self.space.to_tangent(pts, goal)))
        if self.formulation == "ude":
            fit_ude(self._inner, demos, tangents)
        else:
            self._inner.fit(tangents)
        self.start = demos[0][1][0].copy()
        self.goal = demos[0][1][-1].copy()
        self.duration = float(np.mean([d.duration for d in tangents]))
        self.dt = float(np.mean([d.sample_time for d in tangents]))
        self.extent = float(max(d.extent for d in tangents))
        # the goal-tangent fit fits the start velocity with the weights (see dmpkit.fitting)
        rate = (
            tangents[0].start_velocity if self.formulation == "ude" else self._inner.start_velocity
        )
        self.start_velocity = self._space_velocity(tangents[0].y[0], rate, self.goal)
        self._fitted = True
        return self

    # -- velocity maps ---------------------------------------------------------------------
    def _space_velocity(self, r, rd, goal):
        """Space velocity (angular, dX/dt, [v, omega]) of tangent coordinates ``r`` moving at ``rd``."""
        sp = self.space
        if isinstance(sp, UnitQuaternion | SO3):
            return left_jacobian(r) @ rd
        if isinstance(sp, Pose):
            return np.concatenate([rd[:3], left_jacobian(r[3:]) @ rd[3:]])
        return self._spd_rates(r, rd, np.zeros_like(rd), goal)[0]

    def _tangent_velocity(self, r, v, goal):
        sp = self.space
        if isinstance(sp, UnitQuaternion | SO3):
            return np.linalg.solve(left_jacobian(r), v)
        if isinstance(sp, Pose):
            return np.concatenate([v[:3], np.linalg.solve(left_jacobian(r[3:]), v[3:])])
        inv_half = _sym_fn(goal, lambda lam: 1.0 / np.sqrt(lam))
        n = sp.n
        return mandel(expm_symmetric_derivative_inverse(unmandel(r, n), inv_half @ v @ inv_half))

    def _spd_rates(self, r, rd, rdd, goal):
        """dX/dt and d2X/dt2 of ``X = G^1/2 expm(U) G^1/2``, exactly (Daleckii-Krein)."""
        n = self.space.n
        _, ud, udd = expm_symmetric_derivatives(unmandel(r, n), unmandel(rd, n), unmandel(rdd, n))
        half = _sym_fn(goal, np.sqrt)
        return half @ ud @ half, half @ udd @ half

    def _outputs(self, tangent: Trajectory, goal):
        sp = self.space
        r, rd, rdd = tangent.y, tangent.yd, tangent.ydd
        if isinstance(sp, UnitQuaternion | SO3):
            omega, alpha = angular_rates(r, rd, rdd)
            return sp.from_tangent(r, goal), omega, alpha
        if isinstance(sp, Pose):
            omega, alpha = angular_rates(r[..., 3:], rd[..., 3:], rdd[..., 3:])
            return (
                sp.from_tangent(r, goal),
                np.concatenate([rd[..., :3], omega], -1),
                np.concatenate([rdd[..., :3], alpha], -1),
            )
        # |eigenvalues of log(G^-1/2 X G^-1/2)| <= |Mandel vector|: beyond ~700 exp overflows
        reach = float(np.max(np.linalg.norm(r, axis=-1))) + float(
            np.max(np.abs(np.log(np.linalg.eigvalsh(goal))))
        )
        if reach > 700.0:
            raise InvalidInputError(
                f"this rollout reaches SPD matrices with log-eigenvalues up to {reach:.3g}, beyond "
                "what floating point represents (about 700): check the demonstration (a very "
                "jagged recording gives huge start velocities), the start and the goal"
            )
        xd, xdd = self._spd_rates(r, rd, rdd, goal)
        return sp.from_tangent(r, goal), xd, xdd

    # -- rollout -------------------------------------------------------------------------
    def _velocity(self, value, name):
        """A space velocity of the right shape (symmetric for SPD: a tangent vector)."""
        v = as_array(value, name)
        if v.shape != np.shape(self.start_velocity):
            raise InvalidInputError(
                f"{name} must have shape {np.shape(self.start_velocity)}, got {v.shape}"
            )
        if isinstance(self.space, SPD):
            scale = max(float(np.abs(v).max()), 1e-300)
            if np.abs(v - v.T).max() > 1e-9 * scale:
                raise InvalidInputError(
                    f"{name} must be a symmetric matrix (the rate dX/dt of SPD matrices)"
                )
            v = 0.5 * (v + v.T)
        return v

    def _point(self, value, name, normalize=False):
        """One validated point of the space (``normalize``: project it, see :meth:`fit`)."""
        p = self.space.validate(value, name, normalize=normalize)
        if p.shape != self.space.point_shape:
            raise InvalidInputError(
                f"{name} must be one point of shape {self.space.point_shape}, got {p.shape}"
            )
        return p

    def rollout(
        self,
        start=None,
        goal=None,
        duration=None,
        dt=None,
        *,
        start_velocity=None,
        weights=None,
        t=None,
        end_time=None,
        normalize: bool = False,
    ) -> ManifoldTrajectory:
        """Open-loop movement on the manifold.

        Parameters
        ----------
        start, goal : one point each, optional (defaults: the demonstration's)
            Validated as the demonstration's points (see :meth:`fit`): a rotation matrix must be
            orthonormal within 1e-6 with ``det = +1``, a quaternion unit within 1e-6.
        normalize : bool, default False
            Project ``start`` and ``goal`` onto the space instead (the nearest rotation, the
            normalized quaternion, the symmetric part).
        start_velocity : space velocity, optional
            Angular velocity (3,) for rotations, dX/dt (n, n) for SPD, (6,) for poses. Default:
            the demonstration's, scaled by ``demo duration / duration``.
        duration, dt, t, end_time : as for :meth:`DMP.rollout`
        weights : array_like, shape (..., N, m), optional
            A batch of weights gives a batch of trajectories.

        Returns
        -------
        ManifoldTrajectory
        """
        self._require_fitted()
        start = self.start if start is None else self._point(start, "start", normalize)
        goal = self.goal if goal is None else self._point(goal, "goal", normalize)
        duration = self.duration if duration is None else seconds(duration, "duration")
        if start_velocity is None:
            v0 = self.start_velocity * (self.duration / duration)
        else:
            v0 = self._velocity(start_velocity, "start_velocity")
        r0 = self.space.to_tangent(start, goal)
        rd0 = self._tangent_velocity(r0, v0, goal)
        tgoal = self.space.tangent_goal(goal)
        if self.formulation == "ude":
            grid = (
                self._inner.time_grid(duration, dt, end_time)
                if t is None
                else as_array(t, "t", ndim=1)
            )
            if np.any(np.diff(grid) < 0) or grid[0] < 0:
                raise InvalidInputError("t must be non-decreasing times from 0")
            return self._ude_rollout(grid, start, goal, v0, duration, weights)
        tangent = self._inner.rollout(
            start=r0,
            goal=tgoal,
            duration=duration,
            dt=dt,
            start_velocity=rd0,
            weights=weights,
            t=t,
            end_time=end_time,
        )
        y, yd, ydd = self._outputs(tangent, goal)
        return ManifoldTrajectory(tangent.t, y, yd, ydd, self.space)

    def runner(
        self,
        start=None,
        goal=None,
        duration=None,
        *,
        start_velocity=None,
        normalize: bool = False,
        **kwargs,
    ):
        """A :class:`ManifoldRunner`, or a :class:`~dmpkit.ude.UdeRunner` for ``"ude"``.

        ``start`` and ``goal`` are validated (or, with ``normalize=True``, projected) as in
        :meth:`rollout`; a new goal set on the runner is validated the same way (without
        projection). A measured orientation passed to its ``step`` (``y``, sensor data) is
        normalized when it is valid within 1e-2 and refused beyond, whatever ``normalize``
        says: a quaternion (alone or in a pose) whose norm is within
        :data:`~dmpkit.spaces.MEASURED_QUATERNION_TOLERANCE` of 1 is divided by its norm, a
        rotation matrix with ``max |R^T R - I|`` within
        :data:`~dmpkit.spaces.MEASURED_ROTATION_TOLERANCE` and ``det R > 0`` is projected
        onto the nearest rotation (:func:`~dmpkit.spaces.validate_measured`); other measured
        points (SPD matrices, positions) are validated as starts and goals are.
        """
        self._require_fitted()
        if start is not None:
            start = self._point(start, "start", normalize)
        if goal is not None:
            goal = self._point(goal, "goal", normalize)
        if start_velocity is not None:
            start_velocity = self._velocity(start_velocity, "start_velocity")
        if self.formulation == "ude":
            return UdeRunner(
                self,
                start=start,
                goal=goal,
                duration=duration,
                start_velocity=start_velocity,
                **kwargs,
            )
        return ManifoldRunner(
            self, start=start, goal=goal, duration=duration, start_velocity=start_velocity, **kwargs
        )

    # -- Ude et al. 2014 -----------------------------------------------------------------
    def _ude_rollout(self, grid, start, goal, omega0, duration, weights):
        so3 = isinstance(self.space, SO3)
        w = self._inner.weights
        if weights is not None:
            w = as_array(weights, "weights")
            if w.ndim < 2 or w.shape[-2:] != self._inner.weights.shape:
                raise InvalidInputError(
                    f"weights must have shape (..., {self.n_basis}, 3), got {w.shape}"
                )
        qs, etas, rates = integrate(
            self._inner,
            w,
            as_quaternion(start, so3),
            duration * omega0,
            as_quaternion(goal, so3),
            grid / duration,
        )
        omega, domega = etas / duration, rates / duration**2
        if so3:
            from .spaces import quat_to_rotation

            mats = quat_to_rotation(qs.reshape(-1, 4)).as_matrix().reshape(qs.shape[:-1] + (3, 3))
            return ManifoldTrajectory(grid, mats, omega, domega, self.space)
        return ManifoldTrajectory(grid, qs, omega, domega, self.space)

    # -- persistence --------------------------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-compatible values of format ``"dmpkit.manifold_dmp"`` (:mod:`dmpkit.modelformat`).

        The points (start, goal) in the space's own shape and, for exactness, the tangent
        DMP's start, goal and start velocity.
        """
        self._require_fitted()
        space = {"name": type(self.space).__name__}
        if isinstance(self.space, SPD):
            space["n"] = self.space.n
        return mf.envelope(
            self.model_format,
            {
                "space": space,
                "n_dims": self.n_dims,
                "hyperparameters": file_hyperparameters(self),
                "weights": self.weights.tolist(),
                "defaults": {
                    "start": np.asarray(self.start).tolist(),
                    "goal": np.asarray(self.goal).tolist(),
                    "start_velocity": np.asarray(self.start_velocity).tolist(),
                    "duration": self.duration,
                    "dt": self.dt,
                    "extent": self.extent,
                    "tangent_start": self._inner.start.tolist(),
                    "tangent_goal": self._inner.goal.tolist(),
                    "tangent_start_velocity": self._inner.start_velocity.tolist(),
                },
            },
        )

    @classmethod
    def from_dict(cls, data) -> ManifoldDMP:
        """Rebuild from :meth:`to_dict` output; raises ModelFormatError if malformed."""
        mf.check_envelope(data, cls.model_format)
        space = _space_from_dict(mf.field(data, "space", "model"))
        hyper = mf.field(data, "hyperparameters", "model")
        n_basis = mf.count(
            mf.field(hyper, "n_basis", "hyperparameters"), "hyperparameters.n_basis", 100000
        )
        formulation = mf.string(
            mf.field(hyper, "formulation", "hyperparameters"), "hyperparameters.formulation"
        )
        kwargs = {
            k: mf.number(mf.field(hyper, k, "hyperparameters"), f"hyperparameters.{k}", kind)
            for k, kind in (
                ("alpha", "pos"),
                ("beta", "pos"),
                ("alpha_phase", "pos"),
                ("alpha_goal", "pos"),
                ("regularization", "nonneg"),
            )
        }
        if "settle_weight" in hyper:  # files from before it existed were fitted without it
            kwargs["settle_weight"] = mf.number(
                hyper["settle_weight"], "hyperparameters.settle_weight", "nonneg"
            )
        else:
            kwargs["settle_weight"] = 0.0
        dmp = mf.construct(cls, n_basis, formulation, space=space, **kwargs)
        m = space.n_tangent
        weights = mf.array(mf.field(data, "weights", "model"), "weights", (n_basis, m))
        d = mf.field(data, "defaults", "model")
        points = {}
        for key in ("start", "goal"):
            value = mf.array(mf.field(d, key, "defaults"), f"defaults.{key}", space.point_shape)
            try:
                points[key] = space.validate(value, f"defaults.{key}")
            except InvalidInputError as exc:
                raise mf.ModelFormatError(str(exc)) from None
        vshape = (space.n, space.n) if isinstance(space, SPD) else (6,) if m == 6 else (3,)
        inner = dmp._inner
        inner._weights = weights
        for key in ("start", "goal", "start_velocity"):
            name = f"tangent_{key}"
            setattr(inner, key, mf.array(mf.field(d, name, "defaults"), f"defaults.{name}", (m,)))
        dmp.start, dmp.goal = points["start"], points["goal"]
        dmp.start_velocity = mf.array(
            mf.field(d, "start_velocity", "defaults"), "defaults.start_velocity", vshape
        )
        for key in ("duration", "dt", "extent"):
            kind = "pos" if key == "extent" else "time"
            value = mf.number(mf.field(d, key, "defaults"), f"defaults.{key}", kind)
            setattr(dmp, key, value)
            setattr(inner, key, value)
        dmp._fitted = True
        return dmp

    def save(self, path, *, overwrite: bool = False) -> None:
        from .io import save

        save(self, path, overwrite=overwrite)


def _space_from_dict(data):
    """The space of a model file's ``space`` object (``name``, and ``n`` for SPD)."""
    name = mf.field(data, "name", "space")
    simple = {"UnitQuaternion": UnitQuaternion, "SO3": SO3, "Pose": Pose}
    if isinstance(name, str) and name in simple:
        return simple[name]()
    if name == "SPD":
        n = mf.field(data, "n", "space")
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 64:
            raise mf.ModelFormatError(f"space.n must be an integer in [1, 64], got {n!r}")
        return SPD(n)
    raise mf.ModelFormatError(f"space {name!r} is not supported")


def _rotation_floats(r, rd, rdd, g):
    """Quaternion ``Exp(r) g``, angular velocity ``omega = J_l(r) r'`` and acceleration
    ``omega' = J_l(r) r'' + (d/dt J_l(r)) r'`` of one sample, in plain floats.

    The formulas of :func:`~dmpkit.spaces.angular_rates` (left Jacobian of SO(3) written
    with cross products, ``a = (1 - cos t) / t^2``, ``b = (t - sin t) / t^3``, ``t = |r|``;
    Sola, Deray, Atchuthan 2018) and of :meth:`~dmpkit.spaces.UnitQuaternion.from_tangent`
    (``Exp(r) = (cos(t/2), sin(t/2) r / t)``, the product normalized) for one rotation
    vector: a numpy call costs as much as dozens of float operations, and a control step
    converts one sample.

    Parameters
    ----------
    r, rd, rdd : sequence of 3 floats
        Rotation vector ``r`` (at the goal) and its first two time derivatives.
    g : sequence of 4 floats
        The goal quaternion ``(w, x, y, z)``.

    Returns
    -------
    q : list of 4 floats
        The unit quaternion ``Exp(r) g``.
    omega, omega_dot : list of 3 floats
    """
    rx, ry, rz = r
    vx, vy, vz = rd
    ux, uy, uz = rdd
    t2 = rx * rx + ry * ry + rz * rz
    t = math.sqrt(t2)
    if t < 1e-3:
        a, b = 0.5 - t2 / 24, 1 / 6 - t2 / 120
        da, db = -t / 12, -t / 60
    else:
        c, sn = math.cos(t), math.sin(t)
        omc, tms, t3 = 1 - c, t - sn, t2 * t
        a, b = omc / t2, tms / t3
        da = (t * sn - 2 * omc) / t3
        db = (t * omc - 3 * tms) / (t2 * t2)
    # r x rd, r x (r x rd), r x rdd, r x (r x rdd), rd x (r x rd)
    cx, cy, cz = ry * vz - rz * vy, rz * vx - rx * vz, rx * vy - ry * vx
    ccx, ccy, ccz = ry * cz - rz * cy, rz * cx - rx * cz, rx * cy - ry * cx
    dx, dy, dz = ry * uz - rz * uy, rz * ux - rx * uz, rx * uy - ry * ux
    ddx, ddy, ddz = ry * dz - rz * dy, rz * dx - rx * dz, rx * dy - ry * dx
    ex, ey, ez = vy * cz - vz * cy, vz * cx - vx * cz, vx * cy - vy * cx
    rate = (rx * vx + ry * vy + rz * vz) / t if t > 0 else 0.0  # d|r|/dt
    ra, rb = da * rate, db * rate
    omega = [vx + a * cx + b * ccx, vy + a * cy + b * ccy, vz + a * cz + b * ccz]
    omega_dot = [
        ux + a * dx + b * ddx + ra * cx + rb * ccx + b * ex,
        uy + a * dy + b * ddy + ra * cy + rb * ccy + b * ey,
        uz + a * dz + b * ddz + ra * cz + rb * ccz + b * ez,
    ]
    half = 0.5 * t
    k = math.sin(half) / t if t > 1e-8 else 0.5 - t2 / 48
    pw, px, py, pz = math.cos(half), k * rx, k * ry, k * rz
    gw, gx, gy, gz = g
    qw = pw * gw - px * gx - py * gy - pz * gz
    qx = pw * gx + px * gw + py * gz - pz * gy
    qy = pw * gy - px * gz + py * gw + pz * gx
    qz = pw * gz + px * gy - py * gx + pz * gw
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    return [qw / n, qx / n, qy / n, qz / n], omega, omega_dot


def _jl_inverse_times(r, v):
    """``J_l(r)^-1 v`` for one rotation vector, in plain floats:
    ``v - 1/2 r x v + c r x (r x v)``, ``c = (1 - (t/2) cot(t/2)) / t^2``, ``t = |r|``."""
    rx, ry, rz = r
    vx, vy, vz = v
    t2 = rx * rx + ry * ry + rz * rz
    if t2 < 1e-8:
        c = 1.0 / 12.0 + t2 / 720.0
    else:
        t = math.sqrt(t2)
        c = (1.0 - 0.5 * t / math.tan(0.5 * t)) / t2
    cx, cy, cz = ry * vz - rz * vy, rz * vx - rx * vz, rx * vy - ry * vx
    ccx, ccy, ccz = ry * cz - rz * cy, rz * cx - rx * cz, rx * cy - ry * cx
    return (vx - 0.5 * cx + c * ccx, vy - 0.5 * cy + c * ccy, vz - 0.5 * cz + c * ccz)


class ManifoldRunner:
    """Closed-loop stepping of a goal-tangent :class:`ManifoldDMP`.

    Runs a :class:`~dmpkit.runner.Runner` on the tangent coordinates. Setting ``goal`` starts a
    goal filter on the manifold: the goal moves along the geodesic to the new one,
    ``g_{k+1} = Exp_{g*}(exp(-alpha_g dt / tau) Log_{g*}(g_k))``, and the runner's state is
    re-expressed at the moving goal each step, so the point and its velocity stay continuous.
    Re-expressing changes the start's tangent coordinates, which only enter the forcing through
    the amplitude ``g - y0`` (``K (g - y0) x``): the inner runner keeps its tables and corrects
    the amplitude in its general step (``Runner._reanchor_moving``), and rebuilds them once when
    the filter has converged. Rotation and SPD runners hand the re-anchored state to the inner
    runner as lists of floats (``Runner._reanchor_moving_floats``), which steps it with one
    small product (``Runner._step_moving_lists``; with a measured point, or while the
    displacement of an earlier pull fades, ``Runner._step_measured_lists``) and returns lists
    that go straight to the output map: the general step's states to rounding
    (``tests/test_goal_filter_floats.py``).
    Per step nothing is decomposed that an update can give: the gap ``Log_{g*}(g_k)`` shrinks by
    exactly the decay along the geodesic, so it is kept as the product of the decays times the
    first gap (rotations: a rotation vector; SPD: one eigen-decomposition of the whitened first
    goal, ``g_k = M diag(l^c_k) M^T``), and the inner runner updates its forcing with the
    amplitude change instead of looking it up again. SPD steps use one ``eigh`` of the small
    tangent matrix and plain-float divided differences (:func:`~dmpkit.spaces.spd_sample`);
    a measured SPD matrix that is exactly symmetric and provably well conditioned skips the
    validation's decompositions. Rotation steps (quaternions, rotation matrices, poses) work
    on one sample in plain floats: the output map ``Exp(r) g`` with the angular velocity and
    acceleration (:func:`_rotation_floats`), the measured point's ``Log(q conj(g))``, the goal
    filter's ``Exp``/``Log``/``J_l^-1``, the moving goal kept as floats; a numpy call costs
    as much as dozens of float operations here. All equal the general formulas to rounding
    (``tests/test_manifold_speedpath.py``). With the C kernel (:mod:`dmpkit._rotation_kernel`,
    built by ``setup.py``) a quaternion or pose step is one call: the measured point's
    tangent coordinates or the goal filter's step and re-anchoring, the inner runner's
    nominal, phase-stopping or moving step and the output map (``Runner._step_nominal_kernel``,
    ``Runner._step_measured_lists``, ``Runner._step_goal_kernel``), the same floats as those
    float functions with the products summed in a fixed order
    (``tests/test_rotation_kernel.py``).
    A new quaternion goal is taken on the hemisphere of the current one (``g`` and ``-g`` are
    the same rotation), so the commanded quaternion stays on its hemisphere (no sign flip).
    Passing the measured point to :meth:`step` enables phase stopping as in the core (temporal
    coupling, see :mod:`dmpkit.runner`).
    """

    def __init__(
        self,
        dmp: ManifoldDMP,
        start=None,
        goal=None,
        duration=None,
        *,
        start_velocity=None,
        **kwargs,
    ):
        self.dmp = dmp
        self.space = sp = dmp.space
        self._start = dmp.start if start is None else dmp._point(start, "start")
        self._g = dmp.goal if goal is None else dmp._point(goal, "goal")
        self._g_target = self._g
        self._goal_user = self._g
        self.duration = dmp.duration if duration is None else seconds(duration, "duration")
        v0 = (
            dmp.start_velocity * (dmp.duration / self.duration)
            if start_velocity is None
            else as_array(start_velocity, "start_velocity")
        )
        r0 = sp.to_tangent(self._start, self._g)
        rd0 = dmp._tangent_velocity(r0, v0, self._g)
        self._gq_of = None
        self._rot = isinstance(sp, UnitQuaternion | SO3 | Pose)  # plain-float paths
        self._pose = isinstance(sp, Pose)
        self._so3 = isinstance(sp, SO3)
        self._spd = isinstance(sp, SPD)
        self._spd_of = None  # the goal _spd_goal was computed for
        self._spd_filter = None  # [target, T^1/2 P, log l / 2, max |gap|, decay product]
        self._rot_filter = None  # [target, rotation gap, position gap, position, size, c]
        self._zero = np.zeros(sp.n_tangent)  # the tangent goal (never written to)
        self._decay_dt = self._decay = None  # the goal filter's decay per step, for this dt
        # the last output of rotation spaces as floats (_convert): orientation, velocity, position
        self._q_out = self._yd_out = self._p_out = None
        # the C kernel's rotation mode (Runner._step_nominal_kernel, _step_measured_lists,
        # _step_goal_kernel): 1 quaternions, 2 poses, 0 the other spaces (their float and
        # numpy paths; the inner runner's phase-stopping arithmetic still in C)
        self._kmode = 2 if self._pose else 1 if isinstance(sp, UnitQuaternion) else 0
        if self._rot:
            self._start_q = self._quat_of(self._start)
            self._start_p = self._start[:3].tolist() if self._pose else None
        self._inner = dmp._inner.runner(
            start=r0,
            goal=sp.tangent_goal(self._g),
            duration=self.duration,
            start_velocity=rd0,
            **kwargs,
        )
        self._state = self._convert(self._inner.state)

    @property
    def goal(self):
        return self._goal_user.copy()

    @goal.setter
    def goal(self, value):
        try:
            g = self.dmp._point(value, "goal")
        except InvalidInputError as exc:  # the setter has no normalize=: say what to do
            text = re.sub(
                r"; pass normalize=True to .*",
                "; normalize or project it before assigning it (the goal setter does not "
                "project; dmpkit.spaces.nearest_rotation gives the nearest rotation)",
                str(exc),
            )
            raise InvalidInputError(text) from None
        self._goal_user = g
        if isinstance(self.space, UnitQuaternion) and float(g @ self._goal_point()) < 0:
            g = -g  # the same rotation on the current goal's hemisphere
        elif self._pose and float(g[3:] @ self._goal_point()[3:]) < 0:
            g = np.concatenate([g[:3], -g[3:]])
        self._g_target = g
        if self._rot:
            self._target_q = self._quat_of(g)

    @property
    def t(self) -> float:
        return self._inner.t

    @property
    def done(self) -> bool:
        return self._inner.done and self._g is self._g_target

    @property
    def state(self):
        return self._state

    def _quat_of(self, point):
        """The orientation of a point of a rotation space as a tuple of 4 floats."""
        if self._pose:
            return tuple(point[3:].tolist())
        if self._so3:
            return tuple(as_quaternion(point, True).tolist())
        return tuple(point.tolist())

    def _convert(self, s):
        if self._rot:
            return self._convert_floats(s.t, s.phase, s.y.tolist(), s.yd.tolist(), s.ydd.tolist())
        if self._spd:
            return self._convert_spd(s.t, s.phase, s.y.tolist(), s.yd, s.ydd)
        tan = Trajectory._trusted(np.array([s.t]), s.y[None], s.yd[None], s.ydd[None])
        y, yd, ydd = self.dmp._outputs(tan, self._g)
        return State(s.t, s.phase, y[0], yd[0], ydd[0])

    def _convert_spd(self, t, phase, y, yd, ydd):
        """The SPD output of the tangent sample ``y`` (a list of floats), ``yd, ydd`` (lists or
        arrays): one eigh, divided differences in plain floats (:func:`spd_sample`)."""
        _, half, goal_reach = self._spd_goal
        reach = math.sqrt(sum(v * v for v in y)) + goal_reach
        if reach > 700.0:  # as in ManifoldDMP._outputs
            raise InvalidInputError(
                f"this runner reaches SPD matrices with log-eigenvalues up to {reach:.3g}, "
                "beyond what floating point represents (about 700)"
            )
        x, xd, xdd = spd_sample(half, y, yd, ydd)
        return State(t, phase, x, xd, xdd)

    def _convert_floats(self, t, phase, y, yd, ydd):
        """The output of a rotation space for the tangent sample ``y, yd, ydd`` (lists of
        floats): plain floats (:func:`_rotation_floats`), three arrays made."""
        if self._pose:
            p, v, dv = y[:3], yd[:3], ydd[:3]
            y, yd, ydd = y[3:], yd[3:], ydd[3:]
        q, w, a = _rotation_floats(y, yd, ydd, self._g_quat)
        if self._so3:
            self._q_out = q
            self._yd_out = w
            return State(t, phase, _quat_matrix_floats(q), np.array(w), np.array(a))
        # q or -q, whichever is closer to the last commanded quaternion (same rotation)
        prev = self._q_out
        if (
            prev is not None
            and q[0] * prev[0] + q[1] * prev[1] + q[2] * prev[2] + q[3] * prev[3] < 0
        ):
            q = [-q[0], -q[1], -q[2], -q[3]]
        self._q_out = q
        if self._pose:
            self._p_out = p
            self._yd_out = v = v + w
            return State(t, phase, np.array(p + q), np.array(v), np.array(dv + a))
        self._yd_out = w
        return State(t, phase, np.array(q), np.array(w), np.array(a))

    @property
    def _spd_goal(self):
        """``(G^-1/2, G^1/2, max |log eig G|)`` of the current SPD goal (cached per goal)."""
        if self._spd_of is not self._g:
            inv_half, half, lam = self.space.whitening(self._g)
            self._spd_cache = (inv_half, half, float(np.max(np.abs(np.log(lam)))))
            self._spd_of = self._g
        return self._spd_cache

    @property
    def _spd_goal_condition(self):
        """``exp(max log eig G - min log eig G)`` bounded above by ``exp(2 max |log eig G|)``
        (cached with :attr:`_spd_goal`)."""
        return math.exp(2.0 * self._spd_goal[2])

    def _goal_point(self):
        """The current goal as a point of the space. While the rotation goal filter moves it,
        it is kept as a list of floats (position and quaternion) and made a point here, only
        where one is read."""
        g = self._g
        if type(g) is list:
            g = _quat_matrix_floats(g) if self._so3 else np.array(g)
            self._g = self._gq_of = g
        return g

    @property
    def _g_quat(self):
        """The current goal's orientation as a quaternion list (cached per goal)."""
        if self._gq_of is not self._g:
            self._gq = list(self._quat_of(self._g))
            self._gq_of = self._g
        return self._gq

    def step(self, dt: float, y=None):
        """Advance by ``dt``; ``y`` (a measured point) enables phase stopping."""
        if self._g is not self._g_target:
            if self._kmode:
                state = self._step_goal_kernel(dt, y)
                if state is not None:
                    return state
            self._move_goal(dt)
            if y is None:  # re-anchored in floats: the inner step in floats
                out = self._inner._step_moving_lists(dt)
                if out is not None:
                    convert = self._convert_spd if self._spd else self._convert_floats
                    self._state = state = convert(self._inner.t, out[0], *out[1])
                    return state
        mode = self._kmode  # quaternions and poses: the C kernel's step with the output map
        if y is None:
            inner = self._inner
            if inner._lag is not None:  # sigma not yet forgotten: phase stopping in floats
                if mode:
                    out = inner._step_measured_lists(
                        dt, None, mode, self._g_quat, self._q_out, _LOW, _HIGH
                    )
                    if out is not None:
                        return self._kernel_state(out[1], out, 9)
                out = inner._step_measured_lists(dt, None)
                if out is not None:
                    convert = self._convert_spd if self._spd else self._convert_floats
                    self._state = state = convert(inner.t, out[0], *out[1])
                    return state
            elif mode:
                out = inner._step_nominal_kernel(dt, mode, self._g_quat, self._q_out)
                if out is not None:
                    return self._kernel_state(out[0], out, 1)
            s = inner.step(dt)
        else:
            if mode:  # the measured point's tangent, the step and the output map in one call
                out = self._inner._step_measured_lists(
                    dt, y, mode, self._g_quat, self._q_out, _LOW, _HIGH
                )
                if out is not None:
                    return self._kernel_state(out[1], out, 9)
            r = self._measured_floats(y)
            if r is None:  # validated by the space
                r = self.space.to_tangent(validate_measured(self.space, y), self._goal_point())
            else:  # phase stopping in floats
                out = self._inner._step_measured_lists(dt, r)
                if out is not None:
                    convert = self._convert_spd if self._spd else self._convert_floats
                    self._state = state = convert(self._inner.t, out[0], *out[1])
                    return state
                r = np.array(r)
            s = self._inner.step(dt, y=r)
        self._state = state = self._convert(s)
        return state

    def _step_goal_kernel(self, dt, y):
        """A step of the rotation goal filter in one call of the C kernel
        (``Runner._step_goal_kernel``: :meth:`_move_rotation_goal`, the re-anchoring, the
        inner step, with phase stopping for a measured point ``y`` or while sigma fades, the
        output map), or None (then :meth:`_move_goal` and the inner runner's steps, which
        also validate ``y``): not on the filter's first step for a target, nor on the one
        where it converges (the nominal path resumes at the target)."""
        f = self._rot_filter
        if f is None or f[0] is not self._g_target:
            return None
        c = f[5] * self._goal_decay(dt)
        if f[4] * c < 1e-12:
            return None
        out = self._inner._step_goal_kernel(
            dt,
            c,
            f[1],
            self._target_q,
            self._q_out,
            self._yd_out,
            self._start_q,
            self._p_out,
            self._start_p,
            f[3],
            f[2],
            self._kmode,
            None if self._pose else self._zero,
            0 if y is None and self._inner._lag is None else 1,
            y,
            _LOW,
            _HIGH,
        )
        if out is None:
            return None
        f[5] = c
        # the moving goal as floats, as _move_rotation_goal keeps it
        self._g = self._gq_of = out[3]
        self._gq = out[2]
        return self._kernel_state(out[1], out, 7)

    def _kernel_state(self, phase, out, k):
        """The State of a step of the C kernel (:mod:`dmpkit._rotation_kernel`): ``out[k:]``
        the point, quaternion, position, velocity and acceleration (lists) of
        :meth:`_convert_floats`, kept as it keeps them."""
        self._q_out = out[k + 1]
        self._p_out = out[k + 2]
        self._yd_out = yd = out[k + 3]
        self._state = state = State(
            self._inner.t, phase, np.array(out[k]), np.array(yd), np.array(out[k + 4])
        )
        return state

    def _tangent_of_measured(self, y):
        """Tangent coordinates at the current goal of a measured point (validated): those of
        :meth:`_measured_floats` as an array, or the space's validation and ``to_tangent``."""
        r = self._measured_floats(y)
        if r is not None:
            return np.array(r)
        return self.space.to_tangent(validate_measured(self.space, y), self._goal_point())

    def _measured_floats(self, y):
        """Tangent coordinates at the current goal of a measured point as floats (a sequence),
        or None when the point takes the space's validation (which raises for what it
        rejects).

        A point of a rotation space is checked and mapped in plain floats: a measured
        quaternion (alone or in a pose) must be finite and unit within
        ``MEASURED_QUATERNION_TOLERANCE`` (1e-2: sensor data drifts from unit length) and is
        divided by its norm; a rotation matrix orthonormal within 1e-9 is mapped by
        :func:`~dmpkit.spaces._matrix_quaternion` (one further from orthonormal takes
        :func:`~dmpkit.spaces.validate_measured`, which projects it within 1e-2); then ``Log(q conj(g))``
        (:func:`~dmpkit.spaces.quat_log_of_product`). Lists and arrays are treated alike.
        An SPD matrix takes :meth:`_spd_measured`. Anything else: None.
        """
        if self._rot and type(y) is not np.ndarray and not self._so3:
            try:  # a list or tuple of numbers: the same checks as an array
                raw = np.asarray(y)
                if raw.dtype.kind in "biuf":  # text ("1" would parse) or None: validation
                    y = raw.astype(float)
            except (TypeError, ValueError):
                pass  # the space's validation names the problem
        if self._rot and type(y) is np.ndarray and y.dtype == np.float64:
            shape = y.shape
            if self._pose:
                if shape == (7,):
                    px, py, pz, qw, qx, qy, qz = y.tolist()
                    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
                    # NaN fails both tests; an inf position makes the sum inf or NaN
                    if _LOW < n < _HIGH and math.isfinite(px + py + pz):
                        rx, ry, rz = _log_of_product((qw / n, qx / n, qy / n, qz / n), self._g_quat)
                        return (px, py, pz, rx, ry, rz)
                    check_measured_norm(n, "y (quaternion part)")
            elif self._so3:
                if shape == (3, 3):
                    q = _matrix_quaternion(y.tolist())
                    if q is not None:
                        return _log_of_product(q, self._g_quat)
            elif shape == (4,):
                qw, qx, qy, qz = y.tolist()
                n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
                if _LOW < n < _HIGH:
                    return _log_of_product((qw / n, qx / n, qy / n, qz / n), self._g_quat)
                check_measured_norm(n)
        if self._spd and type(y) is np.ndarray and y.shape == self.space.point_shape:
            r = self._spd_measured(y)
            if r is not None:
                return r.tolist()
        return None

    def _spd_measured(self, y):
        """Tangent coordinates of a measured SPD matrix without :meth:`SPD.validate`'s
        decompositions, or None (then validated the usual way): taken when ``y`` is finite and
        exactly symmetric (its symmetric part, which validation returns, is ``y`` itself) and
        ``cond(G) cond(G^-1/2 Y G^-1/2)``, which bounds ``cond(Y)``, is within
        :data:`~dmpkit.spaces.MAX_CONDITION` with positive whitened eigenvalues (so ``Y`` is
        positive definite and would pass)."""
        if y.dtype != np.float64:
            return None
        rows = y.tolist()
        n = len(rows)
        for i in range(n):
            row = rows[i]
            if not all(map(math.isfinite, row)):
                return None
            for j in range(i):
                if row[j] != rows[j][i]:
                    return None
        inv_half, _, _ = self._spd_goal
        lam, vec = _eigh(inv_half @ y @ inv_half)
        vals = lam.tolist()
        if vals[0] <= 0.0 or vals[-1] / vals[0] * self._spd_goal_condition > MAX_CONDITION:
            return None
        if vals[0] <= 1e-15 * vals[-1]:
            return None
        flat, mult = _mandel_gather(n)
        return ((vec * np.log(lam)) @ vec.T).reshape(n * n)[flat] * mult

    def _goal_decay(self, dt):
        """The goal filter's decay per step, ``exp(-alpha_g dt / tau)`` (once per ``dt``)."""
        if dt != self._decay_dt:
            self._decay = math.exp(-self.dmp.alpha_goal * dt / self.duration)
            self._decay_dt = dt
        return self._decay

    def _move_goal(self, dt):
        decay = self._goal_decay(dt)
        if self._rot:
            self._move_rotation_goal(decay)
            return
        sp = self.space
        target = self._g_target
        if self._spd and self._move_spd_goal(decay):
            return
        gap = sp.to_tangent(self._g, target)
        new_g = sp.from_tangent(decay * gap, target)
        point, velocity = self._state.y, self._state.yd
        if float(np.max(np.abs(gap))) * decay < 1e-12:
            self._reanchor(target, point, velocity)
            return
        r = sp.to_tangent(point, new_g)
        rd = self.dmp._tangent_velocity(r, velocity, new_g)
        self._inner._reanchor_moving(
            r, rd, sp.to_tangent(self._start, new_g), sp.tangent_goal(new_g)
        )
        self._g = new_g

    def _move_spd_goal(self, decay):
        """The SPD goal filter step without per-step decompositions of the gap: with
        ``T^-1/2 G_0 T^-1/2 = P diag(l) P^T`` at the filter's start (``T`` the target),
        ``G_k = T^1/2 expm(c_k log(...)) T^1/2 = M diag(l^c_k) M^T``, ``M = T^1/2 P``,
        ``c_k`` the product of the decays (the geodesic filter of :meth:`_move_goal`, whose gap
        shrinks by exactly ``decay`` a step); then one ``eigh`` whitens ``G_k`` and one batched
        ``eigh`` gives the point's and the start's tangent coordinates, all in
        :func:`~dmpkit.spaces.spd_goal_filter_step`. Returns False when a whitened matrix
        is numerically singular (the general path then raises)."""
        sp, target = self.space, self._g_target
        f = self._spd_filter
        if f is None or f[0] is not target:
            t_inv, t_half, _ = sp.whitening(target)
            lam, vec = np.linalg.eigh(t_inv @ self._g @ t_inv)
            if lam[0] <= 1e-15 * lam[-1]:
                return False
            gap = float(np.max(np.abs(sp.to_tangent(self._g, target))))
            f = self._spd_filter = [target, t_half @ vec, (0.5 * np.log(lam)).tolist(), gap, 1.0]
        _, m, mu_half, gap, c = f
        c *= decay
        f[4] = c
        state = self._state
        if gap * c < 1e-12:  # converged: the nominal path resumes at the target
            self._reanchor(target, state.y, state.yd)
            return True
        lean = spd_goal_filter_step(m, mu_half, c, state.y, self._start, state.yd)
        if lean is None:
            return False
        new_g, inv_half, half, gmax, r, r0, rd = lean
        self._inner._reanchor_moving_floats(r, rd, r0, self._zero)
        self._g = new_g
        self._spd_cache = (inv_half, half, gmax)
        self._spd_of = new_g
        return True

    def _reanchor(self, new_g, point, velocity):
        """Re-express the state at the goal ``new_g`` and rebuild the inner tables (once, when
        the goal filter has converged)."""
        sp = self.space
        r = sp.to_tangent(point, new_g)
        rd = self.dmp._tangent_velocity(r, velocity, new_g)
        self._inner._reanchor(r, rd, sp.to_tangent(self._start, new_g), sp.tangent_goal(new_g))
        self._g = new_g

    def _move_rotation_goal(self, decay):
        """The goal filter step of quaternions, rotation matrices and poses, in plain floats."""
        target = self._g_target
        tq = self._target_q
        f = self._rot_filter
        if f is None or f[0] is not target:  # the filter starts (or has a new target)
            gap = _log_of_product(self._g_quat, tq)  # Log(g conj(g*))
            size = max(map(abs, gap))
            pgap = ptarget = None
            if self._pose:
                pgap = (self._goal_point()[:3] - target[:3]).tolist()
                ptarget = target[:3].tolist()
                size = max(size, max(map(abs, pgap)))
            f = self._rot_filter = [target, gap, pgap, ptarget, size, 1.0]
        # the gap shrinks by exactly ``decay`` along the geodesic: it is c times the first one,
        # c the product of the decays, instead of Log(g conj(g*)) recomputed every step
        _, (gx, gy, gz), pgap, ptarget, size, c = f
        c *= decay
        f[5] = c
        if size * c < 1e-12:  # converged: the nominal path resumes at the target
            self._reanchor(target, self._state.y, self._state.yd)
            return
        qw, qx, qy, qz = _exp_times(c * gx, c * gy, c * gz, tq)
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        nq = [qw / n, qx / n, qy / n, qz / n]
        # the last output as floats (_convert keeps them): its orientation and velocity
        yd = self._yd_out
        r = _log_of_product(self._q_out, nq)  # Log(q conj(g)): the point's tangent coordinates
        rd = _jl_inverse_times(r, yd[3:] if self._pose else yd)
        r0 = _log_of_product(self._start_q, nq)
        if self._pose:
            (tx, ty, tz), (px, py, pz) = ptarget, pgap
            pos = [tx + c * px, ty + c * py, tz + c * pz]
            goal = pos + [0.0, 0.0, 0.0]
            self._inner._reanchor_moving_floats(
                self._p_out + [*r], yd[:3] + [*rd], self._start_p + [*r0], np.array(goal), goal
            )
            new_g = pos + nq
        else:
            # the same zero goal every step: the inner runner keeps its goal row
            self._inner._reanchor_moving_floats(r, rd, r0, self._zero)
            new_g = nq
        # the moving goal stays a list of floats: the steps read only its quaternion (_gq),
        # and _goal_point makes it a point of the space where one is needed
        self._g = new_g
        self._gq = nq
        self._gq_of = new_g

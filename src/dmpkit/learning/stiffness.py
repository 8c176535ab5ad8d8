"""Variable stiffness from the variability of several demonstrations.

Calinon, Sardellitti and Caldwell (2010), "Learning-based control strategy for safe
human-robot interaction exploiting task and robot redundancies", IROS (seed 004): each Gaussian
of the mixture (:class:`~dmpkit.learning.GMR`) gives a stiffness matrix from the inverse of its
spatial covariance, with the eigenvalues clipped::

    K_i = s (Sigma_i)^-1 = U_i D_i U_i^T,     D_i clipped to [K_min, K_max]
    K(t) = sum_i h_i(t) K_i                    (h_i the GMR activations, full matrices)

so the robot is stiff where the demonstrations agree and compliant where they differ.
The normalized time is clipped to the fitted range [0, 1] (as the GMR does): after the
movement, at rest at the goal, ``K`` stays what it was at its end, ``K(min(s, 1))``.
``Sigma_i`` is the component's spatial covariance at a fixed time (the Schur complement
``Sigma_i^yy - Sigma_i^ys Sigma_i^sy / Sigma_i^ss``), which leaves out the spread caused by the
motion along the path during the component's time span. A convex combination of matrices
whose eigenvalues lie in ``[K_min, K_max]`` has its eigenvalues there too, so ``K(t)`` is
within the bounds at every time.

Damping (documented rule): ``D = 2 zeta sqrt(K)`` with the matrix square root by
eigendecomposition, critically damped for unit mass at ``zeta = 1`` (``damping_ratio``).
"""

from __future__ import annotations

import math

import numpy as np

from .. import modelformat as mf
from .._checks import positive
from ..errors import InvalidInputError
from ._files import ModelFile

__all__ = ["StiffnessProfile", "StiffnessRunner", "stiffness_along", "plot_stiffness"]


def _sqrtm_spd(k):
    """Matrix square root of symmetric positive (semi)definite matrices (..., D, D)."""
    vals, vecs = np.linalg.eigh(k)
    return (vecs * np.sqrt(np.clip(vals, 0.0, None))[..., None, :]) @ np.swapaxes(vecs, -1, -2)


@mf.register("dmpkit.learning.stiffness_profile")
class StiffnessProfile(ModelFile):
    """A stiffness profile ``K(s)`` learned from a fitted :class:`~dmpkit.learning.GMR`.

    Parameters
    ----------
    gmr : GMR
        Fitted mixture over (normalized time, position).
    k_min, k_max : float
        Bounds of the eigenvalues of every ``K_i`` (e.g. N/m).
    scale : float, default 1
        ``s`` in ``K_i = s Sigma_i^-1``: converts the inverse covariance (1 / length^2) into a
        stiffness.
    damping_ratio : float, default 1
        ``zeta`` of the damping rule ``D = 2 zeta sqrt(K)``.
    """

    def __init__(self, gmr, k_min: float, k_max: float, *, scale=1.0, damping_ratio=1.0):
        from .gmr import GMR

        if not isinstance(gmr, GMR):
            raise InvalidInputError(f"gmr must be a fitted GMR, got {type(gmr).__name__}")
        gmr._require_fitted()
        self.gmr = gmr
        self.k_min = positive(k_min, "k_min")
        self.k_max = positive(k_max, "k_max")
        if self.k_max < self.k_min:
            raise InvalidInputError(f"k_max ({k_max}) must be at least k_min ({k_min})")
        self.scale = positive(scale, "scale")
        self.damping_ratio = positive(damping_ratio, "damping_ratio", allow_zero=True)
        conditional = gmr.local_models()[2]  # (K, D, D)
        vals, vecs = np.linalg.eigh(conditional)
        vals = np.clip(self.scale / np.clip(vals, 1e-300, None), self.k_min, self.k_max)
        #: the components' stiffness matrices ``K_i`` (K, D, D)
        self.components = (vecs * vals[:, None, :]) @ np.swapaxes(vecs, 1, 2)

    @property
    def duration(self) -> float:
        return self.gmr.duration

    def stiffness(self, phase) -> np.ndarray:
        """``K(s) = sum_i h_i(s) K_i`` at normalized times ``phase`` (Q,): (Q, D, D).

        ``phase`` is clipped to [0, 1] (:meth:`GMR.activations`): past the end of the
        movement the stiffness of its end, so a robot held at the goal does not go soft.
        """
        h = self.gmr.activations(phase)
        return np.einsum("qk,kde->qde", h, self.components)

    def damping(self, stiffness) -> np.ndarray:
        """``D = 2 zeta sqrt(K)`` (matrix square root by eigendecomposition)."""
        return 2.0 * self.damping_ratio * _sqrtm_spd(np.asarray(stiffness, dtype=float))

    def gains(self, phase):
        """``(K, D)`` at normalized times ``phase``: each (Q, D, D)."""
        k = self.stiffness(phase)
        return k, self.damping(k)

    def at_time(self, t, duration: float | None = None):
        """``(K, D)`` at times ``t`` (number or 1-D array) in seconds of a movement lasting
        ``duration`` (default: the demonstrations' mean); ``t / duration`` is clipped to
        [0, 1]."""
        tau = self.duration if duration is None else positive(duration, "duration")
        return self.gains(self.gmr._phase(t, "t", tau))

    @property
    def n_dims(self) -> int:
        return self.gmr.n_dims

    # -- persistence --------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Format ``"dmpkit.learning.stiffness_profile"``: the bounds and the GMR."""
        return mf.envelope(
            self.model_format,
            {
                "k_min": self.k_min,
                "k_max": self.k_max,
                "scale": self.scale,
                "damping_ratio": self.damping_ratio,
                "gmr": self.gmr.to_dict(),
            },
        )

    @classmethod
    def from_dict(cls, data: dict) -> StiffnessProfile:
        from .gmr import GMR

        mf.check_envelope(data, cls.model_format)
        gmr = GMR.from_dict(mf.field(data, "gmr", "model"))
        values = {
            k: mf.number(mf.field(data, k, "model"), k, kind)
            for k, kind in (
                ("k_min", "pos"),
                ("k_max", "pos"),
                ("scale", "pos"),
                ("damping_ratio", "nonneg"),
            )
        }
        return mf.construct(
            cls,
            gmr,
            values["k_min"],
            values["k_max"],
            scale=values["scale"],
            damping_ratio=values["damping_ratio"],
        )


def stiffness_along(profile: StiffnessProfile, trajectory, duration: float | None = None):
    """``(K, D)`` at the times of a rollout (``trajectory.t``), each (T, D, D)."""
    return profile.at_time(trajectory.t - trajectory.t[0], duration)


class StiffnessRunner:
    """Wrap a :class:`dmpkit.Runner`: each step returns ``(state, K, D)``.

    The normalized time of the profile is taken from the runner's phase,
    ``s = min(-ln(x) / alpha_x, 1)``, so phase stopping (a perturbation slowing the phase) also
    holds the stiffness where the movement is, and after the movement (``x`` keeps decaying,
    ``-ln(x) / alpha_x`` grows past 1) the stiffness stays that of its end.

    Parameters
    ----------
    runner : dmpkit.Runner
        A runner of a DMP with the profile's number of dimensions.
    profile : StiffnessProfile

    Raises
    ------
    InvalidInputError
        If ``runner`` is not a Runner (e.g. the arguments swapped), ``profile`` is not a
        StiffnessProfile, or their dimensions differ.
    """

    def __init__(self, runner, profile: StiffnessProfile):
        if isinstance(runner, StiffnessProfile):
            raise InvalidInputError(
                "runner is a StiffnessProfile: the arguments are StiffnessRunner(runner, profile)"
            )
        if not isinstance(profile, StiffnessProfile):
            raise InvalidInputError(
                f"profile must be a StiffnessProfile, got {type(profile).__name__}"
            )
        if not all(hasattr(runner, a) for a in ("step", "state", "dmp")):
            raise InvalidInputError(
                f"runner must be a dmpkit Runner (dmp.runner()), got {type(runner).__name__}"
            )
        if profile.gmr.n_dims != runner.state.y.shape[0]:
            raise InvalidInputError(
                f"profile has {profile.gmr.n_dims} dimensions, the runner {runner.state.y.shape[0]}"
            )
        self.runner = runner
        self.profile = profile
        self._alpha_x = runner.dmp.alpha_phase

    def _gains(self, state):
        s = min(-math.log(max(state.phase, 1e-300)) / self._alpha_x, 1.0)
        k, d = self.profile.gains(np.array([s]))
        return k[0], d[0]

    @property
    def state(self):
        st = self.runner.state
        return (st, *self._gains(st))

    def step(self, dt: float, y=None, **measurements):
        """``runner.step(dt, y, **measurements)`` and the gains at the new phase."""
        st = self.runner.step(dt, y, **measurements)
        return (st, *self._gains(st))


def plot_stiffness(profile: StiffnessProfile, trajectory, *, every: int = 10, size=None, ax=None):
    """Stiffness ellipses along a 2-D path (matplotlib).

    At every ``every``-th sample of ``trajectory`` an ellipse with the eigenvectors of ``K`` as
    axes and semi-axes ``size * lambda_k / K_max`` is drawn: long where the robot is stiff.
    ``size`` defaults to 4 % of the path's extent. Returns the axes.
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    if trajectory.n_dims != 2:
        raise InvalidInputError(f"trajectory must be 2-D, got {trajectory.n_dims} dimensions")
    if ax is None:
        ax = plt.figure(figsize=(6, 5)).add_subplot()
    k, _ = stiffness_along(profile, trajectory)
    size = 0.04 * trajectory.extent if size is None else positive(size, "size")
    vals, vecs = np.linalg.eigh(k)
    for i in range(0, trajectory.t.size, max(1, int(every))):
        angle = math.degrees(math.atan2(vecs[i, 1, 1], vecs[i, 0, 1]))
        width, height = 2 * size * vals[i, 1] / profile.k_max, 2 * size * vals[i, 0] / profile.k_max
        ax.add_patch(
            Ellipse(trajectory.y[i], width, height, angle=angle, alpha=0.35, color="tab:red")
        )
    ax.plot(trajectory.y[:, 0], trajectory.y[:, 1], "k-", lw=1.5, label="GMR mean (DMP)")
    ax.set_aspect("equal")
    return ax

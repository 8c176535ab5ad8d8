"""Gaussian mixture regression (GMR) of several demonstrations, and the DMP learned from it.

A Gaussian mixture model of the joint density of the normalized time ``s = t / duration``
(in [0, 1]) and the position ``y``,

    p(s, y) = sum_i pi_i N([s; y]; mu_i, Sigma_i),

is fitted by expectation-maximization (scikit-learn's ``GaussianMixture``; dmpkit does not
implement EM) on the demonstrations aligned in phase: each demonstration, whatever its
duration and sampling, is resampled at the same normalized times. Gaussian mixture regression
(Calinon et al. 2007, IEEE T-SMC-B 37(2); Calinon et al. 2010, IEEE RAM 17(2)) retrieves
the conditional density of ``y`` given ``s``::

    h_i(s)      = pi_i N(s; mu_i^s, Sigma_i^ss) / sum_j pi_j N(s; mu_j^s, Sigma_j^ss)
    mu_i(s)     = mu_i^y + Sigma_i^ys (Sigma_i^ss)^-1 (s - mu_i^s)
                = mu_1,i s + mu_0,i                               (seed 004, "DMP with GMR")
    Sigma_i^y|s = Sigma_i^yy - Sigma_i^ys (Sigma_i^ss)^-1 Sigma_i^sy
    E[y | s]    = sum_i h_i(s) mu_i(s)
    Cov[y | s]  = sum_i h_i(s) (Sigma_i^y|s + mu_i(s) mu_i(s)^T) - E[y|s] E[y|s]^T

Outside the fitted time range the normalized time is clipped, ``s -> min(max(s, 0), 1)``: a
robot held at its goal after the movement (``t > duration``) keeps the mean, covariance and
stiffness of the end of the movement (the Gaussians' linear models are not extrapolated, and
the widest time Gaussian does not take over). This is the ``min(t / tau, 1)`` of the time
weighting of :mod:`~dmpkit.learning.hsmm`.

``E[y | s]`` is the attractor path ``mu_hat(t) = sum_i h_i(t) [mu_1,i t + mu_0,i]`` of the
"DMP with GMR learning scheme" of seed 004 (Calinon, IIT); :meth:`GMR.fit_dmp` fits a plain
:class:`dmpkit.DMP` to it while the mixture keeps the covariance.
"""

from __future__ import annotations

import numpy as np

from .. import modelformat as mf
from .._checks import as_array, count, positive
from ..errors import InvalidInputError
from ..trajectory import Trajectory, as_trajectory_list
from ._files import ModelFile, check_covariances

__all__ = ["GMR", "align_in_phase"]


def _demo_list(demonstrations, name: str = "demonstrations") -> list[Trajectory]:
    demos = as_trajectory_list(demonstrations, name)
    n_dims = None
    for j, d in enumerate(demos):
        if not np.all(np.isfinite(d.y)) or not np.all(np.isfinite(d.t)):
            raise InvalidInputError(f"{name}[{j}] contains NaN or infinite values")
        if d.duration <= 0:
            raise InvalidInputError(f"{name}[{j}] has zero duration")
        if n_dims is None:
            n_dims = d.n_dims
        elif d.n_dims != n_dims:
            raise InvalidInputError(
                f"{name}[{j}] has {d.n_dims} dimensions, {name}[0] has {n_dims}"
            )
    return demos


def align_in_phase(demonstrations, n_samples: int = 100):
    """Resample demonstrations of any durations and sampling at common normalized times.

    Parameters
    ----------
    demonstrations : Trajectory or sequence of Trajectory
    n_samples : int, default 100
        Number of normalized times ``s = linspace(0, 1, n_samples)``.

    Returns
    -------
    s : ndarray, shape (S,)
    y : ndarray, shape (J, S, D)
        Positions of each demonstration at ``t_j = t_j[0] + s * duration_j`` (linear
        interpolation between samples).
    """
    demos = _demo_list(demonstrations)
    n = count(n_samples, "n_samples", minimum=2)
    s = np.linspace(0.0, 1.0, n)
    out = np.empty((len(demos), n, demos[0].n_dims))
    for j, d in enumerate(demos):
        phase = (d.t - d.t[0]) / d.duration
        for k in range(d.n_dims):
            out[j, :, k] = np.interp(s, phase, d.y[:, k])
    return s, out


def _log_gauss_1d(s, mean, var):
    """log N(s; mean, var) for s (Q,) and components (K,): (Q, K)."""
    diff = s[:, None] - mean[None, :]
    return -0.5 * (diff**2 / var + np.log(2.0 * np.pi * var))


@mf.register("dmpkit.learning.gmr")
class GMR(ModelFile):
    """Gaussian mixture over (normalized time, position) and its regression.

    Parameters
    ----------
    n_components : int, default 6
        Number of Gaussians ``K``.
    n_samples : int, default 100
        Samples per demonstration after alignment in phase (see :func:`align_in_phase`).
    random_state : int, default 0
        Seed of scikit-learn's k-means initialization: a fit is reproducible.
    reg_covar : float, default 1e-6
        Added to the diagonal of every covariance, relative to the variance of the data in each
        dimension (scikit-learn's ``reg_covar`` on standardized data).
    time_init : bool, default True
        Initialize the means by splitting the normalized time into ``K`` equal intervals
        (as Calinon et al. do), else scikit-learn's k-means. Every interval must hold one of
        the ``n_samples`` aligned times, so ``time_init`` needs ``n_components <= n_samples``.

    Raises
    ------
    InvalidInputError
        If ``time_init`` and ``n_components > n_samples`` (an empty time slice has no mean).

    Attributes (after :meth:`fit`)
    ------------------------------
    priors : ndarray, shape (K,)
    means : ndarray, shape (K, 1 + D)
        ``[s, y]`` means.
    covariances : ndarray, shape (K, 1 + D, 1 + D)
    duration : float
        Mean duration of the demonstrations (for :meth:`predict_time`).
    """

    def __init__(
        self,
        n_components: int = 6,
        *,
        n_samples: int = 100,
        random_state: int = 0,
        reg_covar: float = 1e-6,
        time_init: bool = True,
    ):
        self.n_components = count(n_components, "n_components")
        self.n_samples = count(n_samples, "n_samples", minimum=2)
        if isinstance(random_state, bool) or not isinstance(random_state, int | np.integer):
            raise InvalidInputError(f"random_state must be an integer, got {random_state!r}")
        self.random_state = int(random_state)
        self.reg_covar = positive(reg_covar, "reg_covar")
        self.time_init = bool(time_init)
        if self.time_init and self.n_components > self.n_samples:
            raise InvalidInputError(
                f"n_components={self.n_components} is more than n_samples={self.n_samples}: "
                f"time_init splits the {self.n_samples} aligned times into n_components equal "
                f"slices and each needs a sample; use n_components <= {self.n_samples}, a larger "
                f"n_samples, or time_init=False"
            )
        self.priors = self.means = self.covariances = None

    # -- fitting ---------------------------------------------------------------------------
    def fit(self, demonstrations) -> GMR:
        """Fit the mixture by EM (scikit-learn ``GaussianMixture``) on the aligned demos.

        Raises
        ------
        InvalidInputError
            If ``n_components`` exceeds the number of samples, the demonstrations contain NaN,
            or they do not vary at all (every position the same: zero variance).
        """
        from sklearn.mixture import GaussianMixture

        demos = _demo_list(demonstrations)
        s, y = align_in_phase(demos, self.n_samples)
        n_j, n_s, n_d = y.shape
        data = np.concatenate([np.broadcast_to(s[None, :, None], (n_j, n_s, 1)), y], axis=2)
        data = data.reshape(n_j * n_s, 1 + n_d)
        k = self.n_components
        if k > data.shape[0]:
            raise InvalidInputError(
                f"n_components={k} is more than the {data.shape[0]} samples of the demonstrations"
            )
        spread = data[:, 1:].std(axis=0)
        if np.all(spread <= 1e-12 * max(1.0, float(np.abs(data[:, 1:]).max()))):
            raise InvalidInputError(
                "demonstrations have zero variance (every position is the same): nothing to learn"
            )
        # standardize (scale only) so reg_covar is relative and EM is well conditioned
        scale = np.concatenate([[1.0], np.where(spread > 0, spread, 1.0)])
        offset = np.concatenate([[0.0], data[:, 1:].mean(axis=0)])
        z = (data - offset) / scale
        kwargs = {}
        if self.time_init:
            edges = np.linspace(0.0, 1.0, k + 1)
            labels = np.minimum(np.searchsorted(edges, data[:, 0], side="right") - 1, k - 1)
            empty = np.setdiff1d(np.arange(k), labels)
            if empty.size:  # cannot happen for k <= n_samples (checked in __init__)
                raise InvalidInputError(
                    f"n_components={k}: the time slices {empty.tolist()} hold no sample"
                )
            kwargs["means_init"] = np.array([z[labels == i].mean(axis=0) for i in range(k)])
            kwargs["init_params"] = "k-means++"  # only seeds the first responsibilities
        gmm = GaussianMixture(
            k,
            covariance_type="full",
            reg_covar=self.reg_covar,
            random_state=self.random_state,
            max_iter=200,
            tol=1e-4,
            **kwargs,
        ).fit(z)
        self.priors = np.asarray(gmm.weights_, dtype=float)
        self.means = gmm.means_ * scale + offset
        self.covariances = gmm.covariances_ * scale[:, None] * scale[None, :]
        self.duration = float(np.mean([d.duration for d in demos]))
        self.n_demonstrations = n_j
        return self

    @property
    def is_fitted(self) -> bool:
        return self.priors is not None

    @property
    def n_dims(self) -> int:
        self._require_fitted()
        return self.means.shape[1] - 1

    def _require_fitted(self):
        if self.priors is None:
            raise InvalidInputError("this GMR is not fitted yet: call fit(demonstrations) first")

    # -- regression ------------------------------------------------------------------------
    def _phase(self, phase, name="phase", scale=1.0) -> np.ndarray:
        """Normalized times (Q,), clipped to the fitted range [0, 1]."""
        self._require_fitted()
        s = as_array(phase, name)
        if s.ndim > 1:
            raise InvalidInputError(f"{name} must be a number or a 1-D array, got shape {s.shape}")
        return np.clip(np.atleast_1d(s) / scale, 0.0, 1.0)

    def activations(self, phase) -> np.ndarray:
        """``h_i(s)``, the responsibilities of the components for the input: (Q, K).

        ``phase`` outside [0, 1] is clipped to it (the weights at the start or the end of the
        movement, see the module's docstring).
        """
        s = self._phase(phase)
        logp = np.log(self.priors)[None, :] + _log_gauss_1d(
            s, self.means[:, 0], self.covariances[:, 0, 0]
        )
        logp -= logp.max(axis=1, keepdims=True)
        h = np.exp(logp)
        return h / h.sum(axis=1, keepdims=True)

    def local_models(self):
        """The components' linear regressions ``mu_i(s) = mu_1,i s + mu_0,i`` and covariances.

        Returns
        -------
        slope, offset : ndarray, shape (K, D)
            ``mu_1,i = Sigma_i^ys / Sigma_i^ss`` and ``mu_0,i = mu_i^y - mu_1,i mu_i^s``.
        conditional : ndarray, shape (K, D, D)
            ``Sigma_i^y|s`` (Schur complement), the spread of component ``i`` at a fixed time.
        """
        self._require_fitted()
        var_s = self.covariances[:, 0, 0]  # (K,)
        cross = self.covariances[:, 1:, 0]  # (K, D)
        slope = cross / var_s[:, None]
        offset = self.means[:, 1:] - slope * self.means[:, :1]
        conditional = self.covariances[:, 1:, 1:] - cross[:, :, None] * slope[:, None, :]
        return slope, offset, conditional

    def predict(self, phase, return_cov: bool = True):
        """Conditional mean (and covariance) of the position at normalized times ``phase``.

        Vectorized over the query points and the components (no Python loop).

        Parameters
        ----------
        phase : float or array_like, shape (Q,)
            Normalized time ``s = t / duration``. Values outside the fitted range [0, 1] are
            clipped to it: before the start the model's start, after the end its end (a robot
            at rest at the goal keeps the end's mean and covariance; the local linear models
            are never extrapolated).
        return_cov : bool, default True

        Returns
        -------
        mean : ndarray, shape (Q, D)
        cov : ndarray, shape (Q, D, D)
            Only when ``return_cov``.
        """
        s = self._phase(phase)
        h = self.activations(s)  # (Q, K)
        slope, offset, conditional = self.local_models()
        mu = s[:, None, None] * slope[None] + offset[None]  # (Q, K, D)
        mean = np.einsum("qk,qkd->qd", h, mu)
        if not return_cov:
            return mean
        second = np.einsum("qk,kde->qde", h, conditional) + np.einsum("qk,qkd,qke->qde", h, mu, mu)
        cov = second - mean[:, :, None] * mean[:, None, :]
        cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
        return mean, cov

    def predict_time(self, t, duration: float | None = None, return_cov: bool = True):
        """:meth:`predict` at times ``t`` (number or 1-D) in seconds of a movement lasting
        ``duration`` (default: the demonstrations' mean duration).

        ``s = t / duration`` is clipped to [0, 1] as in :meth:`predict`: for ``t > duration``
        the prediction at the end of the movement.
        """
        self._require_fitted()
        tau = self.duration if duration is None else positive(duration, "duration")
        return self.predict(self._phase(t, "t", tau), return_cov=return_cov)

    # -- the DMP -------------------------------------------------------------------------
    def fit_dmp(self, n_basis: int = 50, *, duration: float | None = None, n_samples=None, **dmp):
        """A plain :class:`dmpkit.DMP` fitted to the GMR mean (the attractor path).

        The covariance stays with this mixture (:meth:`predict`, and
        :class:`~dmpkit.learning.StiffnessProfile`). Extra keyword arguments go to ``DMP``.

        Parameters
        ----------
        n_basis : int, default 50
        duration : float, optional
            Duration of the fitted path (default: the demonstrations' mean duration).
        n_samples : int, optional
            Samples of the GMR mean the DMP is fitted to (at least 3; default
            ``4 * self.n_samples``).
        """
        from ..dmp import DMP

        self._require_fitted()
        tau = self.duration if duration is None else positive(duration, "duration")
        n = 4 * self.n_samples if n_samples is None else count(n_samples, "n_samples", minimum=3)
        s = np.linspace(0.0, 1.0, n)
        mean = self.predict(s, return_cov=False)
        return DMP(n_basis, **dmp).fit(Trajectory(s * tau, mean))

    # -- persistence --------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Format ``"dmpkit.learning.gmr"``: hyperparameters, priors, means, covariances."""
        self._require_fitted()
        return mf.envelope(
            self.model_format,
            {
                "n_dims": self.n_dims,
                "hyperparameters": {
                    "n_components": self.n_components,
                    "n_samples": self.n_samples,
                    "random_state": self.random_state,
                    "reg_covar": self.reg_covar,
                    "time_init": self.time_init,
                },
                "priors": self.priors.tolist(),
                "means": self.means.tolist(),
                "covariances": self.covariances.tolist(),
                "duration": self.duration,
                "n_demonstrations": self.n_demonstrations,
            },
        )

    @classmethod
    def from_dict(cls, data: dict) -> GMR:
        """Rebuild from :meth:`to_dict` output (ModelFormatError on a malformed dict).

        Every covariance must be symmetric (relative tolerance 1e-9) and positive definite
        (the regression divides by the time variance and the stiffness and HSMM invert the
        spatial blocks); a ModelFormatError names the entry otherwise.
        """
        mf.check_envelope(data, cls.model_format)
        n_dims = mf.count(mf.field(data, "n_dims", "model"), "n_dims", 10**6)
        hyper = mf.field(data, "hyperparameters", "model")
        k = mf.count(mf.field(hyper, "n_components", "hyperparameters"), "n_components", 10**6)
        time_init = mf.field(hyper, "time_init", "hyperparameters")
        if not isinstance(time_init, bool):
            raise mf.ModelFormatError("hyperparameters.time_init must be true or false")
        seed = mf.field(hyper, "random_state", "hyperparameters")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise mf.ModelFormatError("hyperparameters.random_state must be an integer")
        model = mf.construct(
            cls,
            k,
            n_samples=mf.count(
                mf.field(hyper, "n_samples", "hyperparameters"), "hyperparameters.n_samples", 10**8
            ),
            random_state=seed,
            reg_covar=mf.number(
                mf.field(hyper, "reg_covar", "hyperparameters"), "hyperparameters.reg_covar", "pos"
            ),
            time_init=time_init,
        )
        model.priors = mf.array(mf.field(data, "priors", "model"), "priors", (k,))
        model.means = mf.array(mf.field(data, "means", "model"), "means", (k, 1 + n_dims))
        model.covariances = mf.array(
            mf.field(data, "covariances", "model"), "covariances", (k, 1 + n_dims, 1 + n_dims)
        )
        if np.any(model.priors <= 0) or np.any(model.covariances[:, 0, 0] <= 0):
            raise mf.ModelFormatError("priors and time variances must be positive")
        check_covariances(model.covariances, "covariances", definite=True)
        model.duration = mf.number(mf.field(data, "duration", "model"), "duration", "time")
        model.n_demonstrations = mf.count(
            mf.field(data, "n_demonstrations", "model"), "n_demonstrations", 10**9
        )
        return model

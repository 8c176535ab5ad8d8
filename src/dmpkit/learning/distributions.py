"""Distributions over DMP weights (ProMP-style), batched sampling and via-point conditioning.

One DMP per demonstration is fitted with the same hyperparameters (each in its own normalized
time ``theta = t / tau_j``, so durations do not matter). The parameters
``theta_j = [vec(w_j), (y0_j, g_j)]`` (start and goal optional) give a Gaussian

    theta ~ N(mu, Sigma),   mu = mean_j theta_j,
    Sigma = cov_j theta_j + lambda (tr(cov) / P) I       (``lambda`` = ``ridge``)

(Paraschos et al. 2013, "Probabilistic movement primitives", NIPS; here over DMP weights as in
movement_primitives' DMP-with-distribution and MP_PyTorch).

A dmpkit rollout is affine in these parameters (the transformation system is linear, the
exact discretization of :mod:`dmpkit.dynamics`; the ``"pastor"`` coefficients ``K w``,
``-K (g - y0)``, ``y0 - g``, ``g`` are linear in ``(w, y0, g)``): stacked positions and
velocities at times ``t`` are ``Y = A theta + b``. ``A`` and ``b`` are obtained by one batched
rollout of the ``P`` unit parameter vectors and the zero vector. Hence

    Y ~ N(A mu + b, A Sigma A^T)

and conditioning on via-points ``o = H theta + c`` (rows of ``A`` at the via-point times,
observation noise ``R``, default 0 = pass exactly) is closed form (Gaussian conditioning):

    mu'    = mu + Sigma H^T (H Sigma H^T + R)^-1 (o - H mu - c)
    Sigma' = Sigma - Sigma H^T (H Sigma H^T + R)^-1 H Sigma

Sampling is ``mu + Z L^T`` with ``L L^T = Sigma``: the Cholesky factor, or for a positive
semi-definite ``Sigma`` (``ridge=0`` with fewer demonstrations than parameters) the factor
``U sqrt(Lambda)`` of its eigendecomposition.
"""

from __future__ import annotations

import numpy as np

from .. import modelformat as mf
from .._checks import as_array, positive
from ..errors import InvalidInputError
from ._files import ModelFile, check_covariances
from .gmr import _demo_list

__all__ = ["WeightDistribution"]


def _rng(seed) -> np.random.Generator:
    """``numpy.random.default_rng(seed)``; InvalidInputError naming ``seed`` if it is not one."""
    if isinstance(seed, bool):
        raise InvalidInputError(f"seed must be None, an integer or a Generator, got {seed!r}")
    try:
        return np.random.default_rng(seed)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(
            f"seed must be None, a non-negative integer or a Generator, got {seed!r} ({exc})"
        ) from None


@mf.register("dmpkit.learning.weight_distribution")
class WeightDistribution(ModelFile):
    """Gaussian over the weights (and optionally start and goal) of a DMP.

    Parameters
    ----------
    n_basis : int, default 20
    endpoints : bool, default False
        Include the start and goal in the distribution (needs ``formulation="pastor"``, the
        default, where the rollout is linear in them).
    ridge : float, default 1e-6
        Added to the covariance's diagonal, relative to its mean diagonal (``lambda``).
    **dmp
        Other hyperparameters of :class:`dmpkit.DMP` (the same for every demonstration).

    Attributes (after :meth:`fit`)
    ------------------------------
    dmp : dmpkit.DMP
        The DMP fitted to all demonstrations jointly; its weights are set to the mean.
    mean : ndarray, shape (P,)
    cov : ndarray, shape (P, P)
    """

    def __init__(self, n_basis: int = 20, *, endpoints: bool = False, ridge=1e-6, **dmp):
        from ..dmp import DMP

        try:
            self.template = DMP(n_basis, **dmp)  # validates the hyperparameters
        except TypeError as exc:  # an unknown keyword: name it as this class's argument
            raise InvalidInputError(
                f"WeightDistribution: {exc} (the keyword arguments after ridge are "
                f"dmpkit.DMP hyperparameters)"
            ) from None
        self.endpoints = bool(endpoints)
        if self.endpoints and self.template.formulation != "pastor":
            raise InvalidInputError(
                "endpoints=True needs formulation='pastor' (the rollout is linear in start and "
                "goal only there)"
            )
        self.ridge = positive(ridge, "ridge", allow_zero=True)
        self.mean = self.cov = None
        self._maps: dict = {}

    # -- fitting ---------------------------------------------------------------------------
    def fit(self, demonstrations) -> WeightDistribution:
        """Fit one DMP per demonstration and the Gaussian of their parameters.

        Raises
        ------
        InvalidInputError
            If fewer than 2 demonstrations are given, or the demonstrations are all the same
            (zero variance of the weights).
        """
        from ..dmp import DMP

        demos = _demo_list(demonstrations)
        if len(demos) < 2:
            raise InvalidInputError("demonstrations must hold at least 2 trajectories")
        hyper = self.template.hyperparameters()
        n_basis = hyper.pop("n_basis")
        thetas = []
        for d in demos:
            one = DMP(n_basis, **hyper).fit(d)
            parts = [one.weights.ravel()]
            if self.endpoints:
                parts += [d.y[0], d.y[-1]]
            thetas.append(np.concatenate(parts))
        thetas = np.array(thetas)  # (J, P)
        cov = np.cov(thetas, rowvar=False, ddof=1)
        cov = np.atleast_2d(cov)
        scale = float(np.trace(cov)) / cov.shape[0]
        size = float(np.mean(thetas**2))
        if not scale > 1e-20 * size:
            raise InvalidInputError(
                "demonstrations have zero variance (every demonstration gives the same weights)"
            )
        self.dmp = DMP(n_basis, **hyper).fit(demos)
        self.n_dims = self.dmp.n_dims
        self.mean = thetas.mean(axis=0)
        self.cov = cov + self.ridge * scale * np.eye(cov.shape[0])
        self.dmp.weights = self._split(self.mean)[0]
        self._maps.clear()
        return self

    def _require_fitted(self):
        if self.mean is None:
            raise InvalidInputError("this WeightDistribution is not fitted yet: call fit first")

    @property
    def n_params(self) -> int:
        self._require_fitted()
        return self.mean.shape[0]

    def _split(self, theta):
        """Parameters (..., P) -> weights (..., N, D), start, goal (..., D) or None."""
        n, d = self.template.n_basis, self.n_dims
        w = theta[..., : n * d].reshape(theta.shape[:-1] + (n, d))
        if not self.endpoints:
            return w, None, None
        return w, theta[..., n * d : n * d + d], theta[..., n * d + d :]

    # -- sampling --------------------------------------------------------------------------
    def sample(self, n: int, seed=None) -> np.ndarray:
        """``n`` parameter vectors, one product ``mu + Z L^T`` with ``L L^T = Sigma``: (n, P).

        ``L`` is the Cholesky factor when ``Sigma`` is positive definite. A positive
        semi-definite ``Sigma`` (``ridge=0`` with fewer demonstrations than parameters, or a
        conditioned one) has none; then ``L = U sqrt(max(Lambda, 0))`` from the
        eigendecomposition ``Sigma = U Lambda U^T`` (eigenvalues above ``-1e-9 max|Sigma|``
        count as rounding and are set to 0): the samples have covariance ``Sigma`` and stay in
        its range.

        Parameters
        ----------
        n : int
            Number of samples (at least 1).
        seed : None, int, numpy.random.Generator or SeedSequence, optional
            Passed to ``numpy.random.default_rng``.

        Raises
        ------
        InvalidInputError
            For a bad ``n`` or ``seed``, or a covariance with clearly negative eigenvalues.
        """
        self._require_fitted()
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise InvalidInputError(f"n must be a positive integer, got {n!r}")
        rng = _rng(seed)
        return self.mean + rng.standard_normal((int(n), self.mean.shape[0])) @ self._factor().T

    def _factor(self) -> np.ndarray:
        """``L`` with ``L L^T = Sigma``: Cholesky, else from the eigendecomposition."""
        try:
            return np.linalg.cholesky(self.cov)
        except np.linalg.LinAlgError:
            pass
        sym = 0.5 * (self.cov + self.cov.T)
        vals, vecs = np.linalg.eigh(sym)
        size = float(np.max(np.abs(sym)))
        if vals[0] < -1e-9 * size:
            raise InvalidInputError(
                f"cov is not positive semi-definite (smallest eigenvalue {vals[0]!r}): cannot "
                f"sample from it"
            )
        return vecs * np.sqrt(np.clip(vals, 0.0, None))[None, :]

    def rollout(self, theta=None, *, duration=None, dt=None, t=None):
        """Roll out parameter vectors ``theta`` (..., P) in one batched DMP rollout.

        The default is the mean. Returns a :class:`~dmpkit.Trajectory` of batch shape
        ``theta.shape[:-1]``.
        """
        self._require_fitted()
        theta = self.mean if theta is None else as_array(theta, "theta")
        if theta.shape[-1:] != self.mean.shape:
            raise InvalidInputError(f"theta must have shape (..., {self.mean.size})")
        w, start, goal = self._split(theta)
        return self.dmp.rollout(start=start, goal=goal, weights=w, duration=duration, dt=dt, t=t)

    def sample_rollouts(self, n: int, seed=None, **kwargs):
        """:meth:`sample` then :meth:`rollout` (one batched call): Trajectory of batch (n,)."""
        return self.rollout(self.sample(n, seed), **kwargs)

    # -- the linear map ----------------------------------------------------------------------
    def _duration(self, duration):
        return self.dmp.duration if duration is None else positive(duration, "duration")

    def _times(self, t, duration, name="t"):
        tau = self._duration(duration)
        times = np.atleast_1d(as_array(t, name))
        if times.ndim != 1:
            raise InvalidInputError(f"{name} must be a number or a 1-D array")
        if np.any(times < 0) or np.any(times > tau * (1 + 1e-12)):
            raise InvalidInputError(
                f"{name} must lie within the movement's time [0, {tau}] s, got {times.tolist()}"
            )
        return times, tau

    def affine_map(self, t, duration=None):
        """``A`` (3, T, D, P) and ``b`` (3, T, D): positions, velocities, accelerations.

        ``[y; yd; ydd](t) = A theta + b``, from one batched rollout of the zero vector and the
        ``P`` unit vectors.
        """
        self._require_fitted()
        times, tau = self._times(t, duration)
        order = np.argsort(times)
        uniq, inverse = np.unique(times[order], return_inverse=True)
        key = (uniq.tobytes(), tau)
        if key not in self._maps:
            p = self.mean.shape[0]
            basis = np.vstack([np.zeros(p), np.eye(p)])
            if not self.endpoints:  # the rollout's start and goal are the mean's
                pass
            out = self.rollout(basis, duration=tau, t=uniq)
            arr = np.stack([out.y, out.yd, out.ydd])  # (3, P+1, T, D)
            b = arr[:, 0]
            a = np.moveaxis(arr[:, 1:] - b[:, None], 1, -1)  # (3, T, D, P)
            self._maps = {key: (a, b)}  # keep one
        a, b = self._maps[key]
        back = np.empty_like(order)
        back[order] = np.arange(order.size)
        idx = inverse[back]
        return a[:, idx], b[:, idx]

    def trajectory(self, t=None, *, duration=None, derivative: int = 0, full: bool = False):
        """Mean and per-time covariance of the trajectory at times ``t``.

        ``Y_t ~ N(A_t mu + b_t, A_t Sigma A_t^T)``. The per-time covariances are computed
        without the full covariance of the whole trajectory, whose ``(T D)^2`` entries grow
        fast (5000 times in 3-D: 1.8 GB); it is built only with ``full=True``.

        Parameters
        ----------
        t : float or array_like, shape (T,), optional
            Times in seconds within ``[0, duration]`` (default: the DMP's time grid).
        duration : float, optional
            Movement time (default: the DMP's).
        derivative : {0, 1, 2}
            Positions, velocities or accelerations.
        full : bool, default False
            Also compute the full covariance ``A Sigma A^T`` (T D, T D).

        Returns
        -------
        mean : ndarray, shape (T, D)
        cov : ndarray, shape (T, D, D)
        full_cov : ndarray, shape (T D, T D), or None
            The full covariance when ``full=True``, else None.

        Raises
        ------
        InvalidInputError
            For a ``derivative`` other than 0, 1, 2, times outside the movement, or
            ``full=True`` with more than 10^8 entries (800 MB; ask for fewer times).
        """
        self._require_fitted()
        if isinstance(derivative, bool) or derivative not in (0, 1, 2):
            raise InvalidInputError(
                f"derivative must be 0 (positions), 1 (velocities) or 2 (accelerations), got "
                f"{derivative!r}"
            )
        tau = self._duration(duration)
        if t is None:
            t = self.dmp.time_grid(tau)
        a, b = self.affine_map(t, tau)
        a, b = a[int(derivative)], b[int(derivative)]  # (T, D, P), (T, D)
        mean = a @ self.mean + b
        n_t, n_d = b.shape
        per_time = np.einsum("tdp,tep->tde", a @ self.cov, a)
        per_time = 0.5 * (per_time + np.swapaxes(per_time, 1, 2))
        if not full:
            return mean, per_time, None
        if (n_t * n_d) ** 2 > 10**8:
            raise InvalidInputError(
                f"full=True: the full covariance of {n_t} times x {n_d} dimensions has "
                f"{(n_t * n_d) ** 2:.3g} entries ({8e-9 * (n_t * n_d) ** 2:.3g} GB), more than "
                f"1e8; ask for fewer times t or use the per-time covariance"
            )
        flat = a.reshape(-1, a.shape[-1])
        return mean, per_time, flat @ self.cov @ flat.T

    # -- conditioning -----------------------------------------------------------------------
    def condition(self, t, y=None, yd=None, *, duration=None, noise=0.0) -> WeightDistribution:
        """The distribution conditioned on via-points, in closed form (Gaussian conditioning).

        Parameters
        ----------
        t : float or array_like, shape (V,)
            Via-point times in seconds, within ``[0, duration]``.
        y : array_like, shape (V, D), optional
            Positions at those times (a single via-point may be given as shape (D,), and
            with ``D = 1`` shape (V,)); any other shape is an InvalidInputError, never
            reshaped.
        yd : array_like, shape (V, D), optional
            Velocities at those times (same shapes).
        duration : float, optional
            Movement time (default: the DMP's).
        noise : float, default 0
            Observation variance ``R = noise I``; 0 passes through the via-points exactly.

        Returns
        -------
        WeightDistribution
            A new distribution (this one is unchanged).
        """
        self._require_fitted()
        times, tau = self._times(t, duration)
        if y is None and yd is None:
            raise InvalidInputError("give y and/or yd for the via-points")
        a, b = self.affine_map(times, tau)
        rows, obs = [], []
        for k, (value, name) in enumerate(((y, "y"), (yd, "yd"))):
            if value is None:
                continue
            v = as_array(value, name)
            shape = (times.size, self.n_dims)
            if v.ndim == 1 and (v.shape == (self.n_dims,) and times.size == 1 or self.n_dims == 1):
                v = v.reshape(-1, self.n_dims)  # one via-point, or one value per time in 1-D
            if v.shape != shape:
                raise InvalidInputError(
                    f"{name} must have shape {shape} (one row of {self.n_dims} per via-point), "
                    f"got shape {np.shape(value)}"
                )
            rows.append(a[k].reshape(-1, a.shape[-1]))
            obs.append((v - b[k]).ravel())
        h = np.vstack(rows)
        o = np.concatenate(obs)
        r = positive(noise, "noise", allow_zero=True)
        sh = self.cov @ h.T  # (P, M)
        gram = h @ sh + r * np.eye(h.shape[0])
        gram = 0.5 * (gram + gram.T)
        eig = np.linalg.eigvalsh(gram)
        if not eig[0] > 1e-12 * max(eig[-1], 1e-300):
            raise InvalidInputError(
                f"the movement does not vary (independently) at the via-point times t="
                f"{times.tolist()}: the start is fixed unless endpoints=True (its velocity "
                f"always), and via-points closer than the weights can resolve conflict; use "
                f"other times or noise > 0"
            )
        gain = np.linalg.solve(gram, sh.T).T  # (P, M)
        out = object.__new__(WeightDistribution)
        out.__dict__.update(self.__dict__)
        out._maps = dict(self._maps)
        out.mean = self.mean + gain @ (o - h @ self.mean)
        cov = self.cov - gain @ sh.T
        out.cov = 0.5 * (cov + cov.T)
        # a conditioned covariance is singular along the constrained directions: keep a
        # tiny jitter so that sampling (Cholesky) works
        jitter = 1e-12 * float(np.trace(self.cov)) / self.cov.shape[0]
        out.cov = out.cov + jitter * np.eye(out.cov.shape[0])
        from ..dmp import DMP

        out.dmp = DMP.from_dict(self.dmp.to_dict())
        out.dmp.weights = out._split(out.mean)[0]
        return out

    # -- persistence --------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Format ``"dmpkit.learning.weight_distribution"``: the DMP, mean and covariance."""
        self._require_fitted()
        return mf.envelope(
            self.model_format,
            {
                "endpoints": self.endpoints,
                "ridge": self.ridge,
                "dmp": self.dmp.to_dict(),
                "mean": self.mean.tolist(),
                "cov": self.cov.tolist(),
            },
        )

    @classmethod
    def from_dict(cls, data: dict) -> WeightDistribution:
        """Rebuild from :meth:`to_dict` output (ModelFormatError on a malformed dict).

        ``cov`` must be symmetric (relative tolerance 1e-9) and positive semi-definite (smallest
        eigenvalue at least -1e-9 times the largest entry; ``ridge=0`` with fewer
        demonstrations than parameters gives a singular one); a ModelFormatError names it.
        """
        from ..dmp import DMP

        mf.check_envelope(data, cls.model_format)
        dmp = DMP.from_dict(mf.field(data, "dmp", "model"))
        hyper = dmp.hyperparameters()
        endpoints = mf.field(data, "endpoints", "model")
        if not isinstance(endpoints, bool):
            raise mf.ModelFormatError("endpoints must be true or false")
        ridge = mf.number(mf.field(data, "ridge", "model"), "ridge", "nonneg")
        out = mf.construct(cls, hyper.pop("n_basis"), endpoints=endpoints, ridge=ridge, **hyper)
        p = dmp.n_basis * dmp.n_dims + (2 * dmp.n_dims if endpoints else 0)
        out.mean = mf.array(mf.field(data, "mean", "model"), "mean", (p,))
        out.cov = mf.array(mf.field(data, "cov", "model"), "cov", (p, p))
        check_covariances(out.cov, "cov", definite=False)
        out.dmp, out.n_dims = dmp, dmp.n_dims
        return out

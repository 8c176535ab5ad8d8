"""Black-box policy improvement: PoWER, PI-BB and CMA-ES behind one ask/tell interface.

Every optimizer keeps a search distribution ``N(theta, Sigma)`` over a parameter vector (the
DMP's weights, flattened), draws ``n_samples`` rollouts with :meth:`Optimizer.ask`, and updates
the distribution from their costs (lower is better) with :meth:`Optimizer.tell`:

* :class:`PoWER` (Kober & Peters 2009/2011; seed 004): reward-weighted averaging of the
  exploration, ``theta_n = theta_{n-1} + sum_k r_k (theta_k - theta_{n-1}) / sum_k r_k`` over
  the ``n_best`` best rollouts seen so far (importance sampling: good rollouts of earlier
  updates are reused), with rewards ``r_k = exp(-h (c_k - c_min) / (c_max - c_min))``;
* :class:`PIBB` (Stulp & Sigaud 2012): ``w_k ~ exp(-h (S_k - min S) / (max S - min S))``,
  ``theta_n = sum_k w_k theta_k``, and the covariance decays or is adapted from the weighted
  samples, ``Sigma_n = sum_k w_k (theta_k - theta_{n-1})(theta_k - theta_{n-1})^T``;
* :class:`CMAES` (Hansen 2016): vectorized numpy (default) or the ``cma`` package (the
  ``learning`` extra).

The exploration ``sigma`` decays by ``decay`` per update (``sigma_n = decay^n sigma_0``, never
below ``min_sigma``). Random numbers come from ``numpy.random.default_rng(seed)``, so a search
is reproducible for a seed, and :meth:`Optimizer.state_dict` / :func:`optimizer_from_state`
save and resume it exactly, as JSON.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .._atomic import write_text
from .._checks import as_array, count, positive
from ..errors import InvalidInputError, ModelFormatError

__all__ = ["Optimizer", "PoWER", "PIBB", "CMAES", "optimizer_from_state", "load_optimizer"]

STATE_FORMAT = "dmpkit.search_state"
STATE_VERSION = 1


def _weights_from_costs(costs, h):
    """``exp(-h (c - min c) / (max c - min c))``, normalized to sum 1 (equal if all equal)."""
    lo, hi = costs.min(), costs.max()
    if hi - lo <= 0:
        return np.full(costs.shape, 1.0 / costs.size)
    w = np.exp(-h * (costs - lo) / (hi - lo))
    return w / w.sum()


def _rng_state(rng) -> dict:
    return rng.bit_generator.state


def _rng_from(state) -> np.random.Generator:
    try:
        bg = getattr(np.random, state["bit_generator"])()
        bg.state = state
    except (KeyError, TypeError, AttributeError, ValueError) as exc:
        raise ModelFormatError(f"search state: invalid random generator state ({exc})") from None
    return np.random.Generator(bg)


class Optimizer:
    """Base class: a Gaussian search distribution updated from the costs of its samples.

    Parameters
    ----------
    mean : array_like, shape (P,)
        Initial parameters ``theta_0`` (e.g. ``dmp.weights.ravel()``).
    sigma : float or array_like, shape (P,)
        Initial exploration standard deviation (per parameter, or one for all); must be > 0.
    n_samples : int, default 10
        Rollouts per update.
    decay : float in (0, 1], default 1
        Factor on ``sigma`` after every update.
    min_sigma : float, default 0
        Floor of the decayed ``sigma``.
    seed : int, optional
    h : float, default 10
        Eliteness of the cost-to-weight transform (PoWER, PI-BB).
    """

    method = "base"

    def __init__(self, mean, sigma, n_samples=10, *, decay=1.0, min_sigma=0.0, seed=None, h=10.0):
        self.mean = as_array(mean, "mean", ndim=1).copy()
        if self.mean.size == 0:
            raise InvalidInputError("mean must have at least one parameter")
        sig = as_array(sigma, "sigma", ndim=(0, 1))
        if np.any(sig <= 0):
            raise InvalidInputError(f"sigma (exploration noise) must be positive, got {sigma!r}")
        if sig.ndim == 1 and sig.shape != self.mean.shape:
            raise InvalidInputError(f"sigma must have shape {self.mean.shape}, got {sig.shape}")
        self.sigma0 = np.broadcast_to(sig, self.mean.shape).astype(float).copy()
        self.covariance = np.diag(self.sigma0**2)  # (P, P)
        self._tiny = 1e-300 * np.eye(self.mean.size)
        self.n_samples = count(n_samples, "n_samples", minimum=2)
        self.decay = positive(decay, "decay")
        if self.decay > 1:
            raise InvalidInputError(f"decay must be in (0, 1], got {decay}")
        self.min_sigma = positive(min_sigma, "min_sigma", allow_zero=True)
        self.h = positive(h, "h")
        if seed is None:  # draw one, so that the saved state can always be replayed
            seed = int(np.random.SeedSequence().entropy % 2**63)
        elif isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise InvalidInputError(f"seed must be a non-negative integer, got {seed!r}")
        self.seed = int(seed)
        self._rng = np.random.default_rng(seed)
        self.n_updates = 0
        #: costs of every update's samples, and of the mean when evaluated: the learning curve
        self.history: list[dict] = []

    @property
    def n_params(self) -> int:
        return self.mean.size

    def ask(self) -> np.ndarray:
        """Draw this update's samples ``theta_k ~ N(theta, Sigma)``: shape (n_samples, P)."""
        eps = self._rng.standard_normal((self.n_samples, self.n_params))  # (K, P)
        chol = np.linalg.cholesky(self.covariance + self._tiny)  # tiny: zero variances
        return self.mean + eps @ chol.T

    def tell(self, samples, costs) -> None:
        """Update the distribution from ``samples`` (n_samples, P) and their ``costs``."""
        samples, costs = self._check(samples, costs)
        self._update(samples, costs)
        self.n_updates += 1

    def _tell_checked(self, samples, costs) -> None:
        """:meth:`tell` for samples from :meth:`ask` and costs already checked (optimize)."""
        self._update(samples, costs)
        self.n_updates += 1

    def _check(self, samples, costs):
        samples = as_array(samples, "samples", ndim=2)
        if samples.shape != (self.n_samples, self.n_params):
            raise InvalidInputError(
                f"samples must have shape ({self.n_samples}, {self.n_params}), got {samples.shape}"
            )
        costs = _check_costs(costs, self.n_samples)
        return samples, costs

    def _update(self, samples, costs):  # pragma: no cover - abstract
        raise NotImplementedError

    def _decay_covariance(self):
        """``Sigma <- decay^2 Sigma``, keeping every standard deviation >= min_sigma."""
        self.covariance *= self.decay**2
        if self.min_sigma > 0:
            std = np.sqrt(np.diag(self.covariance))
            low = std < self.min_sigma
            if np.any(low):
                scale = np.where(low, self.min_sigma / np.maximum(std, 1e-300), 1.0)
                self.covariance *= np.outer(scale, scale)

    # -- state -----------------------------------------------------------------------------
    def _params(self) -> dict:
        return {
            "sigma": self.sigma0.tolist(),
            "n_samples": self.n_samples,
            "decay": self.decay,
            "min_sigma": self.min_sigma,
            "seed": self.seed,
            "h": self.h,
        }

    def _extra_state(self) -> dict:
        return {}

    def state_dict(self) -> dict:
        """The whole search state as JSON-compatible values (resume with
        :func:`optimizer_from_state`: the continued search is identical)."""
        return {
            "format": STATE_FORMAT,
            "version": STATE_VERSION,
            "method": self.method,
            "params": self._params(),
            "mean": self.mean.tolist(),
            "covariance": self.covariance.tolist(),
            "n_updates": self.n_updates,
            "rng": _rng_state(self._rng),
            "history": self.history,
            **self._extra_state(),
        }

    def _load_extra(self, state) -> None:
        pass

    def save(self, path, *, overwrite: bool = False) -> None:
        """Write :meth:`state_dict` to ``path`` as JSON (atomically: temporary file, rename).

        An existing file is replaced only with ``overwrite=True``, or when it is an earlier
        checkpoint of this same search (same method, parameters and seed, its history a
        prefix of this one's): then nothing in it is lost. Anything else raises
        :class:`~dmpkit.errors.InvalidInputError` naming the path, and the file is left as
        it was.
        """
        path = Path(path)
        if not overwrite and path.exists() and not self._extends(path):
            raise InvalidInputError(
                f"{str(path)!r} exists and is not an earlier state of this search: pass "
                "overwrite=True to replace it"
            )
        write_text(path, json.dumps(self.state_dict()) + "\n", what="state path")

    def _extends(self, path) -> bool:
        """True if ``path`` holds an earlier state of this search (replacing it loses nothing)."""
        try:
            saved = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            return False
        if not isinstance(saved, dict) or saved.get("format") != STATE_FORMAT:
            return False
        mine = json.loads(json.dumps(self._params()))  # as JSON would give it back
        history = saved.get("history")
        return (
            saved.get("method") == self.method
            and saved.get("params") == mine
            and isinstance(history, list)
            and len(history) <= len(self.history)
            and history == self.history[: len(history)]
        )

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(n_params={self.n_params}, n_samples={self.n_samples}, "
            f"n_updates={self.n_updates})"
        )


def _check_costs(costs, n) -> np.ndarray:
    if costs is None:
        raise InvalidInputError(
            f"cost returned None: a batched cost must return {n} finite numbers (missing return?)"
        )
    try:
        c = np.asarray(costs, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"cost must return numbers: {exc}") from None
    if c.shape != (n,):
        raise InvalidInputError(f"cost must return {n} costs (shape ({n},)), got shape {c.shape}")
    bad = np.nonzero(~np.isfinite(c))[0]
    if bad.size:
        raise InvalidInputError(
            f"cost returned {c[bad[0]]!r} for sample {int(bad[0])}: costs must be finite numbers"
        )
    return c


class PIBB(Optimizer):
    """PI-BB: Policy Improvement with Black-Box optimization (Stulp & Sigaud 2012).

    ``w_k = exp(-h (S_k - min S) / (max S - min S)) / sum``, ``theta_n = sum_k w_k theta_k``.
    ``covariance="decay"``: ``Sigma_n = decay^2 Sigma_{n-1}``; ``"adapt"``: the reward-weighted
    covariance of the exploration, ``Sigma_n = sum_k w_k (theta_k - theta_{n-1})
    (theta_k - theta_{n-1})^T`` (the CMA-ES-like variant of the paper), then decayed, with
    every standard deviation kept at least ``min_sigma``.

    See :class:`Optimizer` for the other parameters.
    """

    method = "pibb"

    def __init__(self, mean, sigma, n_samples=10, *, covariance="decay", **kwargs):
        super().__init__(mean, sigma, n_samples, **kwargs)
        if covariance not in ("decay", "adapt"):
            raise InvalidInputError(f"covariance must be 'decay' or 'adapt', got {covariance!r}")
        self.covariance_update = covariance

    def _params(self):
        return {**super()._params(), "covariance": self.covariance_update}

    def _update(self, samples, costs):
        w = _weights_from_costs(costs, self.h)  # (K,)
        if self.covariance_update == "adapt":
            eps = samples - self.mean  # (K, P)
            self.covariance = (w[:, None] * eps).T @ eps + 1e-14 * np.eye(self.n_params)
        self.mean = w @ samples
        self._decay_covariance()


class PoWER(Optimizer):
    """PoWER: Policy learning by Weighting Exploration with the Returns (Kober & Peters 2009).

    The update of seed 004, ``theta_n = theta_{n-1} + sum_k r_k (theta_k - theta_{n-1}) /
    sum_k r_k``, over the ``n_best`` best rollouts of this and every earlier update
    (importance sampling, Kober & Peters 2011 sec. 3.3): a rollout of an earlier update stays
    in the set while it is among the best. Costs become rewards ``r_k = exp(-h (c_k - c_min) /
    (c_max - c_min))`` over that set, so that the returns are positive and scale-free. The
    exploration decays by ``decay`` per update; ``adapt_covariance=True`` also applies the
    reward-weighted exploration covariance ``Sigma_n = sum_k r_k eps_k eps_k^T / sum_k r_k``.

    Parameters
    ----------
    n_best : int, default ``n_samples``
        Size of the importance-sampled set.

    See :class:`Optimizer` for the other parameters.
    """

    method = "power"

    def __init__(self, mean, sigma, n_samples=10, *, n_best=None, adapt_covariance=False, **kw):
        super().__init__(mean, sigma, n_samples, **kw)
        self.n_best = self.n_samples if n_best is None else count(n_best, "n_best", minimum=1)
        self.adapt_covariance = bool(adapt_covariance)
        self._best = np.empty((0, self.n_params))  # (M, P) remembered rollouts
        self._best_costs = np.empty(0)

    def _params(self):
        return {
            **super()._params(),
            "n_best": self.n_best,
            "adapt_covariance": self.adapt_covariance,
        }

    def _update(self, samples, costs):
        pool = np.vstack([self._best, samples])  # (M + K, P)
        pool_costs = np.concatenate([self._best_costs, costs])
        order = np.argsort(pool_costs, kind="stable")[: self.n_best]
        self._best, self._best_costs = pool[order], pool_costs[order]
        r = _weights_from_costs(self._best_costs, self.h)  # normalized rewards
        eps = self._best - self.mean  # (M, P)
        if self.adapt_covariance:
            self.covariance = (r[:, None] * eps).T @ eps + 1e-14 * np.eye(self.n_params)
        self.mean = self.mean + r @ eps
        self._decay_covariance()

    def _extra_state(self):
        return {"best": self._best.tolist(), "best_costs": self._best_costs.tolist()}

    def _load_extra(self, state):
        best = np.asarray(state.get("best", []), dtype=float).reshape(-1, self.n_params)
        self._best, self._best_costs = best, np.asarray(state.get("best_costs", []), float)


class CMAES(Optimizer):
    """CMA-ES (Hansen & Ostermeier 2001; Hansen 2016, "The CMA Evolution Strategy: A
    Tutorial", arXiv:1604.00772): vectorized numpy by default, or the ``cma`` package.

    Both backends draw their normal samples from this optimizer's seeded generator, so a
    search is reproducible for a seed. ``decay < 1`` imposes a schedule on the step size on
    top of its adaptation (``sigma <- max(decay sigma, min_sigma)`` after every update).

    **Backend "numpy"** (default): the tutorial's (mu/mu_w, lambda)-CMA-ES with rank-one and
    rank-mu covariance updates and cumulative step-size adaptation, written out below with
    ``n = P``, ``lambda = n_samples``, ``mu = lambda // 2`` (or ``mu``):

    * sampling: ``z_k ~ N(0, I)``, ``y_k = B D z_k``, ``x_k = m + sigma y_k``, with
      ``C = B D^2 B^T``;
    * weights: ``w_i = ln((lambda + 1)/2) - ln i`` for ``i <= mu``, normalized to sum 1;
      ``mu_eff = 1 / sum w_i^2``;
    * mean: ``y_w = sum_i w_i y_{i:lambda}`` (best first), ``m <- m + c_m sigma y_w``,
      ``c_m = 1``;
    * step-size path: ``p_s <- (1 - c_s) p_s + sqrt(c_s (2 - c_s) mu_eff) C^{-1/2} y_w``,
      ``sigma <- sigma exp((c_s / d_s) (|p_s| / E|N(0, I)| - 1))``;
    * covariance path: ``p_c <- (1 - c_c) p_c + h_s sqrt(c_c (2 - c_c) mu_eff) y_w``, with
      ``h_s = 1`` if ``|p_s| / sqrt(1 - (1 - c_s)^(2 (g + 1))) < (1.4 + 2/(n + 1))
      E|N(0, I)|``, else 0;
    * covariance: ``C <- (1 + c_1 delta(h_s) - c_1 - c_mu sum w) C + c_1 p_c p_c^T +
      c_mu sum_i w_i y_{i:lambda} y_{i:lambda}^T`` (rank one + rank mu),
      ``delta(h_s) = (1 - h_s) c_c (2 - c_c)``;
    * constants (tutorial, Table 1, ``alpha_cov = 2``): ``c_s = (mu_eff + 2) / (n + mu_eff +
      5)``, ``d_s = 1 + 2 max(0, sqrt((mu_eff - 1)/(n + 1)) - 1) + c_s``, ``c_c = (4 +
      mu_eff/n) / (n + 4 + 2 mu_eff/n)``, ``c_1 = 2 / ((n + 1.3)^2 + mu_eff)``, ``c_mu =
      min(1 - c_1, 2 (1/4 + mu_eff + 1/mu_eff - 2) / ((n + 2)^2 + mu_eff))``,
      ``E|N(0, I)| ~ sqrt(n) (1 - 1/(4n) + 1/(21 n^2))``;
    * ``B, D`` are recomputed (``eigh``) only when ``lambda / ((c_1 + c_mu) n 10)``
      updates have passed since the last decomposition (the tutorial's lazy update).

    It is the default because one update costs a few dozen numpy calls (about 0.1 ms for 20
    parameters), while the ``cma`` package's ``ask``/``tell`` run ~2-3 ms of Python per
    update whatever its options (``docs/policy.md``). cma 4.x differs in two details: ``c_s
    = (mu_eff + 2) / (n + mu_eff + 3)`` and active CMA (negative weights for the worst
    samples, option ``CMA_active``) by default. The state is saved as the arrays above.

    **Backend "cma"**: ``cma.CMAEvolutionStrategy`` with ``popsize = n_samples``, logging
    and display off and the termination criteria disabled; the state is saved as the history
    of samples and costs and resumed by replaying it into a fresh strategy (no cost is
    evaluated again).

    Parameters
    ----------
    sigma : float or array_like, shape (P,)
        Initial step size ``sigma_0``; a vector gives a per-parameter scale: ``sigma_0 =
        max(sigma)``, ``C_0 = diag(sigma / sigma_0)^2`` (numpy) or ``CMA_stds`` (cma).
    backend : {"numpy", "cma"}, default "numpy"
    mu : int, optional
        Parents (best samples) in the recombination, default ``n_samples // 2``; the
        option ``CMA_mu`` means the same.
    options : dict, optional
        Further ``cma`` options (backend "cma"; ``popsize`` is ``n_samples``). The numpy
        backend accepts only ``CMA_mu``.

    See :class:`Optimizer` for the other parameters.
    """

    method = "cmaes"

    def __init__(
        self, mean, sigma, n_samples=10, *, backend="numpy", mu=None, options=None, **kwargs
    ):
        super().__init__(mean, sigma, n_samples, **kwargs)
        if backend not in ("numpy", "cma"):
            raise InvalidInputError(f"backend must be 'numpy' or 'cma', got {backend!r}")
        self.backend = backend
        self.options = dict(options or {})
        if mu is None:
            mu = self.options.get("CMA_mu")
        elif "CMA_mu" in self.options and self.options["CMA_mu"] != mu:
            raise InvalidInputError("give mu or options['CMA_mu'], not both")
        self.mu = self.n_samples // 2 if mu is None else count(mu, "mu", minimum=1)
        if self.mu > self.n_samples:
            raise InvalidInputError(f"mu must be at most n_samples={self.n_samples}, got {mu}")
        self._x0 = self.mean.copy()
        if backend == "cma":
            self._samples_log: list = []
            self._es = self._strategy()
            return
        unknown = sorted(set(self.options) - {"CMA_mu"})
        if unknown:
            raise InvalidInputError(
                f"options {unknown} are cma options: pass backend='cma' to use them"
            )
        self._init_numpy()

    # -- numpy backend ---------------------------------------------------------------------
    def _init_numpy(self):
        n, lam, mu = self.n_params, self.n_samples, self.mu
        w = np.log((lam + 1) / 2) - np.log(np.arange(1, mu + 1))
        if np.any(w <= 0):  # mu > (lambda + 1) / 2: keep the weights positive
            w = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
        self._w = w / w.sum()
        mueff = 1.0 / float(np.sum(self._w**2))  # Python floats: cheaper scalar math
        self._cs = (mueff + 2) / (n + mueff + 5)
        self._ds = 1 + 2 * max(0.0, math.sqrt((mueff - 1) / (n + 1)) - 1) + self._cs
        self._cc = (4 + mueff / n) / (n + 4 + 2 * mueff / n)
        self._c1 = 2 / ((n + 1.3) ** 2 + mueff)
        self._cmu = min(1 - self._c1, 2 * (0.25 + mueff + 1 / mueff - 2) / ((n + 2) ** 2 + mueff))
        self._chin = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n**2))
        self._ps_gain = math.sqrt(self._cs * (2 - self._cs) * mueff)
        self._pc_gain = math.sqrt(self._cc * (2 - self._cc) * mueff)
        self._eigen_gap = lam / ((self._c1 + self._cmu) * n * 10)
        self.step = float(self.sigma0.max())
        d = self.sigma0 / self.step
        self._C = np.diag(d**2)
        self._B, self._D = np.eye(n), d.copy()
        self._invsqrt = (self._B / self._D) @ self._B.T
        self._ps, self._pc = np.zeros(n), np.zeros(n)
        self._eigen_at = 0
        self.covariance = self.step**2 * self._C

    def ask(self):
        if self.backend == "cma":
            return np.asarray(self._es.ask(), dtype=float)
        z = self._rng.standard_normal((self.n_samples, self.n_params))  # (K, P)
        return self.mean + self.step * (z * self._D) @ self._B.T

    def _update_numpy(self, samples, costs):
        order = np.argsort(costs, kind="stable")[: self.mu]
        y = (samples[order] - self.mean) / self.step  # (mu, P), best first
        yw = self._w @ y
        self.mean = self.mean + self.step * yw  # c_m = 1
        # C^{-1/2} y_w = B D^-1 B^T y_w (the matrix kept from the last decomposition)
        self._ps = (1 - self._cs) * self._ps + self._ps_gain * (self._invsqrt @ yw)
        norm = math.sqrt(float(self._ps @ self._ps))
        g = self.n_updates + 1
        hs = (
            norm / math.sqrt(1 - (1 - self._cs) ** (2 * g))
            < (1.4 + 2 / (self.n_params + 1)) * self._chin
        )
        self._pc = (1 - self._cc) * self._pc + (self._pc_gain if hs else 0.0) * yw
        c1, cmu = self._c1, self._cmu
        keep = 1 - c1 - cmu + (0.0 if hs else c1 * self._cc * (2 - self._cc))  # sum w = 1
        self._C = keep * self._C + c1 * np.outer(self._pc, self._pc) + cmu * (y.T * self._w) @ y
        self.step *= math.exp((self._cs / self._ds) * (norm / self._chin - 1))
        if self.decay < 1:
            self.step = max(self.step * self.decay, self.min_sigma)
        if g - self._eigen_at >= self._eigen_gap:
            self._eigen_at = g
            self._C = np.triu(self._C) + np.triu(self._C, 1).T
            d2, self._B = np.linalg.eigh(self._C)
            self._D = np.sqrt(np.maximum(d2, 1e-300))
            self._invsqrt = (self._B / self._D) @ self._B.T
        self.covariance = self.step**2 * self._C

    # -- cma backend -----------------------------------------------------------------------
    def _strategy(self):
        cma = _require_cma()
        sig = self.sigma0
        opts = {
            "popsize": self.n_samples,
            "seed": float("nan"),
            "verbose": -9,
            "verb_disp": 0,
            "verb_log": 0,
            "verb_time": False,
            "tolfun": 0,
            "tolx": 0,
            "tolfunhist": 0,
            "tolstagnation": 10**9,
            "tolflatfitness": 10**9,
            **self.options,
            "CMA_mu": self.mu,
        }
        opts["randn"] = lambda *shape: self._rng.standard_normal(shape)
        if not np.all(sig == sig[0]):
            opts["CMA_stds"] = (sig / sig.max()).tolist()
        return cma.CMAEvolutionStrategy(self.mean, float(sig.max()), opts)

    def _update(self, samples, costs):
        if self.backend == "numpy":
            self._update_numpy(samples, costs)
            return
        # arrays, and no check of the points against cma's archive of injected ones
        self._es.tell(samples, costs, check_points=False)
        if self.decay < 1:  # an imposed schedule on top of the step-size adaptation
            self._es.sigma = max(self._es.sigma * self.decay, self.min_sigma)
        self._samples_log.append(samples.tolist())
        self.mean = np.asarray(self._es.mean, dtype=float).copy()
        self.covariance = float(self._es.sigma) ** 2 * np.asarray(self._es.C, dtype=float)

    @property
    def sigma(self) -> float:
        """The current step size ``sigma`` (the distribution is ``N(m, sigma^2 C)``)."""
        return self.step if self.backend == "numpy" else float(self._es.sigma)

    def _params(self):
        return {
            **super()._params(),
            "backend": self.backend,
            "mu": self.mu,
            "options": self.options,
        }

    def _extra_state(self):
        if self.backend == "cma":
            return {"samples": self._samples_log, "x0": self._x0.tolist()}
        return {
            "step": self.step,
            "C": self._C.tolist(),
            "B": self._B.tolist(),
            "D": self._D.tolist(),
            "ps": self._ps.tolist(),
            "pc": self._pc.tolist(),
            "eigen_at": self._eigen_at,
        }

    def _load_extra(self, state):  # numpy backend (cma is rebuilt by replay)
        n = self.n_params
        self.step = float(state["step"])
        self._C = as_array(state["C"], "C", ndim=2).reshape(n, n)
        self._B = as_array(state["B"], "B", ndim=2).reshape(n, n)
        self._D = as_array(state["D"], "D", ndim=1).reshape(n)
        self._ps = as_array(state["ps"], "ps", ndim=1).reshape(n)
        self._pc = as_array(state["pc"], "pc", ndim=1).reshape(n)
        self._eigen_at = int(state["eigen_at"])
        self._invsqrt = (self._B / self._D) @ self._B.T


def _require_cma():
    try:
        import cma
    except ImportError:
        raise ImportError("CMA-ES needs the cma package: pip install 'dmpkit[learning]'") from None
    return cma


_METHODS = {"power": PoWER, "pibb": PIBB, "cmaes": CMAES}


def optimizer_from_state(state: dict) -> Optimizer:
    """Rebuild an optimizer from :meth:`Optimizer.state_dict` output (ModelFormatError if not
    a search state); asking and telling it continues the saved search exactly."""
    if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
        raise ModelFormatError("not a dmpkit search state (format field)")
    if state.get("version") != STATE_VERSION:
        raise ModelFormatError(f"search state version {state.get('version')!r} is not supported")
    cls = _METHODS.get(state.get("method"))
    if cls is None:
        raise ModelFormatError(f"unknown search method {state.get('method')!r}")
    try:
        params = dict(state["params"])
        sigma = params.pop("sigma")
        if cls is PIBB:
            params["covariance"] = params.pop("covariance")
        if cls is CMAES and params.get("backend", "cma") == "cma":
            params["backend"] = "cma"  # states saved before the numpy backend are cma's
            x0 = state["x0"]
            opt = cls(x0, sigma, **params)
            for samples, entry in zip(state["samples"], state["history"], strict=True):
                asked = opt.ask()
                if not np.array_equal(asked, np.asarray(samples)):
                    raise ModelFormatError("CMA-ES replay diverged from the saved samples")
                opt.tell(asked, entry["costs"])
                opt.history.append(entry)
            return opt
        opt = cls(state["mean"], sigma, **params)
        opt.mean = as_array(state["mean"], "mean", ndim=1)
        opt.covariance = as_array(state["covariance"], "covariance", ndim=2)
        opt.n_updates = int(state["n_updates"])
        opt.history = list(state["history"])
        opt._rng = _rng_from(state["rng"])
        opt._load_extra(state)
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, ModelFormatError):
            raise
        raise ModelFormatError(f"search state is malformed: {exc!r}") from None
    return opt


def load_optimizer(path) -> Optimizer:
    """Read a search state written by :meth:`Optimizer.save`."""
    path = Path(path)
    if not path.is_file():
        what = "is a folder" if path.is_dir() else "does not exist"
        raise InvalidInputError(f"search state {str(path)!r} {what}")
    try:
        state = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFormatError(f"{str(path)!r} is not valid JSON: {exc}") from None
    return optimizer_from_state(state)

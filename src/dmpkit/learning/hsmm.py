"""Hidden semi-Markov model weighting of the attractor path (Calinon, Pistillo, Caldwell 2011).

"Encoding the time and space constraints of a task in explicit-duration hidden Markov model",
IROS 2011 (seed 004). The states are the components of a fitted :class:`~dmpkit.learning.GMR`
(ordered in time), each with a spatial Gaussian ``N(x; mu_i, Sigma_i)`` (the component's
position block) and an explicit duration Gaussian ``p_i(d) = N(d; mu_i^D, (sigma_i^D)^2)`` in
steps of ``dt``, learned from how long each demonstration stays in the state. The forward
variable is computed online, one observation at a time (log domain)::

    alpha_{i,n} = sum_{d=1}^{d_max} [sum_j alpha_{j,n-d} a_{j,i}] p_i(d) prod_{s=n-d+1}^{n} b_i(x_s)
                  (+ pi_i p_i(n) prod_{s=1}^{n} b_i(x_s) for a first segment, n <= d_max)
    b_i(x) = N(x; mu_i, Sigma_i),       h_i(n) = alpha_{i,n} / sum_k alpha_{k,n}

with the left-right transitions ``a_{i,i+1} = 1`` (``a_{K,K} = 1``: the last state absorbs) and
``pi = e_1``. ``h_i`` weights the attractor path ``mu_hat = sum_i h_i mu_i`` of the
mixture-of-attractors system ``x'' = kP (mu_hat - x) - kV x'`` (seed 004). After a
perturbation in space the observations keep the estimate in the state that matches where the
robot is, so the movement resumes from there; a time-based weighting ``h_i(t)`` (the GMR's
activations at ``min(t / tau, 1)``) moves on with the clock and skips the part of the path missed.
"""

from __future__ import annotations

import math

import numpy as np

from .. import modelformat as mf
from .._checks import as_vector, count, positive
from ..errors import InvalidInputError
from ._files import ModelFile
from .gmr import GMR, _demo_list, align_in_phase

__all__ = ["HSMM", "reproduce"]


def _logsumexp(a, axis):
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        return np.squeeze(m, axis) + np.log(np.sum(np.exp(a - m), axis=axis))


@mf.register("dmpkit.learning.hsmm")
class HSMM(ModelFile):
    """Explicit-duration HMM built on a fitted GMR, with an online forward variable.

    Parameters
    ----------
    gmr : GMR
        Fitted mixture; its components, ordered by their mean time, are the states.
    demonstrations : Trajectory or sequence of Trajectory
        The demonstrations (for the state durations), with the GMR's number of dimensions;
        a single Trajectory is one demonstration (the duration spread is then the floor
        ``min_duration_std``).
    dt : float
        Step of the forward variable (the control period), seconds.
    d_max : int, optional
        Longest duration considered, in steps, an integer of at least 1 (default: 3 x the
        longest mean duration).

    Raises
    ------
    InvalidInputError
        If ``gmr`` is not a fitted GMR, ``demonstrations`` are not Trajectories of its
        dimension, or ``dt``, ``d_max``, ``min_duration_std``, ``observation_weight`` are
        invalid; each naming the argument.
    min_duration_std : float, default 0.1
        Lower bound of ``sigma_i^D`` relative to ``mu_i^D`` (few demonstrations).
    observation_weight : float, default 1
        Exponent ``w`` of the observation likelihood, ``b_i(x)^w``. With 1 (the plain forward
        variable) the estimate follows the position closely, but fed with its own lagging
        position it advances slower than the demonstrations (about 2.7x on the test arc);
        smaller values let the duration model drive more (0.1: 1.4x) and react less
        strongly to a perturbation.
    """

    def __init__(
        self,
        gmr,
        demonstrations,
        dt: float,
        *,
        d_max=None,
        min_duration_std=0.1,
        observation_weight=1.0,
    ):
        if not isinstance(gmr, GMR):
            raise InvalidInputError(f"gmr must be a fitted GMR, got {type(gmr).__name__}")
        gmr._require_fitted()
        demonstrations = _demo_list(demonstrations)
        for j, d in enumerate(demonstrations):
            if d.n_dims != gmr.n_dims:
                raise InvalidInputError(
                    f"demonstrations[{j}] has {d.n_dims} dimensions, the GMR {gmr.n_dims}"
                )
        self.gmr = gmr
        self.dt = positive(dt, "dt")
        self.observation_weight = positive(observation_weight, "observation_weight")
        if d_max is not None:
            d_max = count(d_max, "d_max", minimum=1)
        min_duration_std = positive(min_duration_std, "min_duration_std")
        order = np.argsort(gmr.means[:, 0])
        self.means = gmr.means[order, 1:]  # (K, D)
        #: attractor points: the states' spatial means, the last one replaced by the mean goal
        #: (the last state's mean lies before the end of the movement)
        self.targets = self.means.copy()
        self.targets[-1] = np.mean([d.y[-1] for d in demonstrations], axis=0)
        self.covariances = gmr.covariances[order][:, 1:, 1:]
        k = self.n_states = order.size
        # durations: the time each demonstration spends where state i has the largest weight
        s, _ = align_in_phase(demonstrations, 400)
        owner = np.argmax(gmr.activations(s)[:, order], axis=1)
        share = np.bincount(owner, minlength=k) / s.size  # fraction of the movement per state
        taus = np.array([d.duration for d in demonstrations])
        steps = share[None, :] * taus[:, None] / self.dt  # (J, K)
        self.duration_mean = np.maximum(steps.mean(axis=0), 1.0)
        spread = steps.std(axis=0, ddof=1) if len(taus) > 1 else np.zeros(k)
        floor = min_duration_std * self.duration_mean
        self.duration_std = np.maximum(np.maximum(spread, floor), 1.0)
        top = int(math.ceil(3 * self.duration_mean.max()))
        self.d_max = top if d_max is None else d_max
        self._build()

    def _build(self):
        k = self.n_states
        d = np.arange(1, self.d_max + 1)
        z = (d[:, None] - self.duration_mean) / self.duration_std
        logp = -0.5 * z**2
        self._log_pd = logp - _logsumexp(logp, 0)[None, :]  # (d_max, K), normalized
        self._log_a = np.full((k, k), -np.inf)
        self._log_a[np.arange(k - 1), np.arange(1, k)] = 0.0
        self._log_a[k - 1, k - 1] = 0.0
        inv = np.linalg.inv(self.covariances)
        _, logdet = np.linalg.slogdet(self.covariances)
        self._inv, self._log_norm = inv, -0.5 * (logdet + self.means.shape[1] * np.log(2 * np.pi))
        self.reset()

    def reset(self):
        """Start a new movement (no observation yet)."""
        k = self.n_states
        self._n = 0
        start = np.full(k, -np.inf)
        start[0] = 0.0
        # history, most recent last: the log "entering" terms and cumulative log b
        self._enter = [start]  # at m = 0: pi
        self._cum = [np.zeros(k)]
        self.h = np.eye(k)[0]

    def log_observation(self, x) -> np.ndarray:
        """``log b_i(x)``: (K,)."""
        diff = x - self.means
        return self._log_norm - 0.5 * np.einsum("kd,kde,ke->k", diff, self._inv, diff)

    def step(self, x=None) -> np.ndarray:
        """Advance one step of ``dt`` with the observed position ``x`` (None: no observation,
        the duration model alone); returns ``h`` (K,)."""
        if x is None:
            logb = np.zeros(self.n_states)
        else:
            logb = self.observation_weight * self.log_observation(
                _position(x, "x", self.means.shape[1])
            )
        self._n += 1
        cum = self._cum[-1] + logb
        m = len(self._enter)  # entering terms at n-1, ..., n-m  (d = 1 .. m)
        enter = np.array(self._enter[::-1])  # (m, K): d = 1 .. m
        past = np.array(self._cum[::-1])  # (m, K): B_{n-d}
        terms = enter + self._log_pd[:m] + cum[None, :] - past
        log_alpha = _logsumexp(terms, 0)
        total = _logsumexp(log_alpha, 0)
        self.h = np.exp(log_alpha - total)
        # renormalize the whole history by the same constant (keeps the numbers small)
        new_enter = _logsumexp(log_alpha[:, None] + self._log_a, 0) - total
        self._enter = [e - total for e in self._enter] + [new_enter]
        self._cum.append(cum)
        if len(self._enter) > self.d_max:
            self._enter.pop(0)
            self._cum.pop(0)
        return self.h

    @property
    def targets(self) -> np.ndarray:
        """The attractor points ``mu_i`` of :meth:`attractor`, shape (K, D): the states'
        spatial means, the last replaced by the demonstrations' mean goal. Assign a new (K, D)
        array (or change rows in place, e.g. ``hsmm.targets[-1] = new_goal``) to move them;
        :func:`reproduce` checks them again before it starts."""
        return self._targets

    @targets.setter
    def targets(self, value) -> None:
        self._targets = _targets(value, self.means.shape)

    def attractor(self, h=None) -> np.ndarray:
        """``mu_hat = sum_i h_i mu_i`` (D,), with :attr:`targets` as the ``mu_i``."""
        return (self.h if h is None else h) @ self.targets

    @property
    def n_dims(self) -> int:
        return self.gmr.n_dims

    # -- persistence --------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Format ``"dmpkit.learning.hsmm"``: the GMR, ``dt``, durations, targets."""
        return mf.envelope(
            self.model_format,
            {
                "gmr": self.gmr.to_dict(),
                "dt": self.dt,
                "d_max": self.d_max,
                "observation_weight": self.observation_weight,
                "duration_mean": self.duration_mean.tolist(),
                "duration_std": self.duration_std.tolist(),
                "targets": self.targets.tolist(),
            },
        )

    @classmethod
    def from_dict(cls, data: dict) -> HSMM:
        from .gmr import GMR

        mf.check_envelope(data, cls.model_format)
        gmr = GMR.from_dict(mf.field(data, "gmr", "model"))
        self = object.__new__(cls)
        self.gmr = gmr
        self.dt = mf.number(mf.field(data, "dt", "model"), "dt", "time")
        self.d_max = mf.count(mf.field(data, "d_max", "model"), "d_max", 10**6)
        self.observation_weight = mf.number(
            mf.field(data, "observation_weight", "model"), "observation_weight", "pos"
        )
        order = np.argsort(gmr.means[:, 0])
        self.means = gmr.means[order, 1:]
        self.covariances = gmr.covariances[order][:, 1:, 1:]
        k = self.n_states = order.size
        for key in ("duration_mean", "duration_std"):
            value = mf.array(mf.field(data, key, "model"), key, (k,))
            if np.any(value <= 0):
                raise mf.ModelFormatError(f"{key} must be positive")
            setattr(self, key, value)
        self.targets = mf.array(mf.field(data, "targets", "model"), "targets", self.means.shape)
        self._build()
        return self


def reproduce(
    hsmm: HSMM,
    n_steps: int,
    *,
    weighting: str = "hsmm",
    kp: float = 200.0,
    kv: float | None = None,
    hold=None,
    start=None,
):
    """Reproduce with ``x'' = kP (mu_hat - x) - kV x'`` (semi-implicit Euler, step ``dt``).

    Parameters
    ----------
    hsmm : HSMM
    n_steps : int
        Number of steps of ``hsmm.dt`` (at least 1).
    weighting : {"hsmm", "time"}
        ``h_i`` from the online forward variable fed with the positions, or from the GMR's
        time activations ``h_i(t / tau)``.
    kp, kv : float
        Gains (``kv`` default: critical ``2 sqrt(kp)``).
    hold : tuple (step_from, step_to, position), optional
        A spatial perturbation: the position is held at ``position`` (velocity 0) for the
        steps ``step_from <= n < step_to`` (a user holding the robot); integers with
        ``0 <= step_from <= step_to``, ``position`` of length D.
    start : array_like, optional
        Start position (default: the first state's mean).

    Returns
    -------
    x : ndarray, shape (n_steps + 1, D)
    h : ndarray, shape (n_steps + 1, K)

    Raises
    ------
    InvalidInputError
        Naming the argument: ``hsmm`` not an HSMM, ``n_steps`` not a positive integer, a
        malformed ``hold`` or ``start``, bad gains or ``weighting``.
    """
    if not isinstance(hsmm, HSMM):
        raise InvalidInputError(f"hsmm must be an HSMM, got {type(hsmm).__name__}")
    n_steps = count(n_steps, "n_steps", minimum=1)
    n_dims = hsmm.means.shape[1]
    targets = _targets(hsmm.targets, hsmm.means.shape)  # rows may have changed in place
    if hold is not None:
        hold = _hold(hold, n_dims)
    if weighting not in ("hsmm", "time"):
        raise InvalidInputError(f"weighting must be 'hsmm' or 'time', got {weighting!r}")
    kp = positive(kp, "kp")
    kv = 2.0 * math.sqrt(kp) if kv is None else positive(kv, "kv")
    x = hsmm.means[0].copy() if start is None else _position(start, "start", n_dims).copy()
    v = np.zeros(n_dims)
    order = np.argsort(hsmm.gmr.means[:, 0])
    tau = hsmm.gmr.duration
    hsmm.reset()
    xs, hs = [x.copy()], [hsmm.h.copy()]
    for n in range(1, n_steps + 1):
        if weighting == "hsmm":
            h = hsmm.step(x)
        else:
            h = hsmm.gmr.activations(min(n * hsmm.dt / tau, 1.0))[0, order]
        acc = kp * (h @ targets - x) - kv * v
        v = v + hsmm.dt * acc
        x = x + hsmm.dt * v
        if hold is not None and hold[0] <= n < hold[1]:
            x = hold[2].copy()
            v = np.zeros(n_dims)
        xs.append(x.copy())
        hs.append(h.copy())
    return np.array(xs), np.array(hs)


def _targets(value, shape) -> np.ndarray:
    """Attractor points checked: an array of ``shape`` (K, D), finite."""
    try:
        targets = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"targets must be numbers of shape {shape}: {exc}") from None
    if targets.shape != shape:
        raise InvalidInputError(
            f"targets must have shape {shape} (one point per state), got {targets.shape}"
        )
    if not np.all(np.isfinite(targets)):
        raise InvalidInputError("targets must be finite")
    return targets


def _hold(hold, n_dims: int):
    """``hold`` checked: (step_from, step_to, position (D,))."""
    if isinstance(hold, str | bytes) or not hasattr(hold, "__len__") or len(hold) != 3:
        raise InvalidInputError(
            f"hold must be a tuple (step_from, step_to, position), got {hold!r}"
        )
    first = count(hold[0], "hold[0] (step_from)", minimum=0)
    last = count(hold[1], "hold[1] (step_to)", minimum=0)
    if last < first:
        raise InvalidInputError(f"hold: step_to ({last}) must be at least step_from ({first})")
    return first, last, _position(hold[2], "hold[2] (position)", n_dims)


def _position(value, name: str, n_dims: int):
    """One position (D,) (a number when D = 1)."""
    position = as_vector(value, name, n_dims)
    if position.ndim != 1:
        raise InvalidInputError(
            f"{name} must be one position of length {n_dims}, got shape {position.shape}"
        )
    return position

"""Rhythmic (periodic) DMPs, Ijspeert et al. 2013, section 2.2 / REFERENCES.md section 5.

    tau phi' = 1                                   (phi in radians: period = 2 pi tau)
    tau z'   = alpha (beta (g - y) - z) + r f(phi),     tau y' = z
    f(phi)   = sum_i psi_i w_i / sum_i psi_i,           psi_i = exp(h (cos(phi - c_i) - 1))

``g`` is the baseline (centre of the oscillation), ``r`` a relative amplitude (1 reproduces the
demonstration), ``c_i = 2 pi i / N``. In normalized time ``theta = t / tau = phi`` the system is
linear and time-invariant with a ``2 pi``-periodic input, so its periodic steady state is exact:
:class:`PeriodicTable` tabulates the steady-state response to each basis function over one period
(integrated exactly for a cubic input, the periodic initial state from ``(I - Phi(2 pi))^-1``).
A rollout is that steady state plus the closed-form decay of the start's deviation from it.
:class:`RhythmicRunner` steps it online: smooth period, amplitude and baseline changes, and
phase stopping with the measured position.
"""

from __future__ import annotations

import math
import numbers
from functools import lru_cache

import numpy as np

from . import modelformat as mf
from . import regression
from ._checks import (
    as_array,
    as_point,
    as_vector,
    count,
    gain,
    positive,
    samples,
    seconds,
    weights_like,
)
from .couplings import Context, Coupling, check_measurements, measurements_read
from .dynamics import (
    Gains,
    ResponseTable,
    transition,
    zero_state_response,
)
from .errors import InvalidInputError
from .fitting import sample_weights
from .runner import State
from .trajectory import Trajectory, as_trajectory_list

__all__ = ["VonMisesBasis", "PeriodicTable", "RhythmicDMP", "RhythmicRunner", "estimate_period"]

TWO_PI = 2.0 * math.pi


class VonMisesBasis:
    """``N`` normalized von Mises basis functions of the phase ``phi``.

    ``psi_i = exp(h (cos(phi - c_i) - 1))`` with ``c_i = 2 pi i / N`` and
    ``h = ln(2) N^2 / (2 pi^2)`` (neighbours overlap at one half), normalized to sum to one.
    """

    def __init__(self, n_basis: int):
        self.n_basis = count(n_basis, "n_basis", minimum=1)
        self.centers = TWO_PI * np.arange(self.n_basis) / self.n_basis
        self.width = math.log(2.0) * self.n_basis**2 / (2.0 * math.pi**2)

    def _logits(self, phi):
        return self.width * (np.cos(phi[..., None] - self.centers) - 1.0)

    def features(self, phi) -> np.ndarray:
        """Normalized activations, shape (..., N)."""
        logits = self._logits(np.asarray(phi, dtype=float))
        e = np.exp(logits - logits.max(axis=-1, keepdims=True))
        return e / e.sum(axis=-1, keepdims=True)

    def features_and_rate(self, phi):
        """Activations and their derivative with respect to ``phi``: (T, N) each."""
        phi = np.asarray(phi, dtype=float)
        p = self.features(phi)
        dl = -self.width * np.sin(phi[..., None] - self.centers)
        return p, p * (dl - np.sum(p * dl, axis=-1, keepdims=True))


class PeriodicTable(ResponseTable):
    """Periodic steady-state responses of the transformation system to each von Mises basis.

    ``values[j, q, i]`` at ``phi_j`` in [0, 2 pi]: ``q = 0..3`` as in
    :class:`~dmpkit.dynamics.ResponseTable` (e, z, dz, d2z). Sampling wraps the phase.
    """

    def __init__(self, stiffness: float, damping: float, basis: VonMisesBasis):
        self.stiffness = float(stiffness)
        self.damping = float(damping)
        self.basis = basis
        spacing = _periodic_spacing(stiffness, damping, basis.n_basis)
        n = int(math.ceil(TWO_PI / spacing))
        nodes = np.linspace(0.0, TWO_PI, n + 1)
        self.nodes = nodes
        self.steps = np.diff(nodes)
        self.theta_end = TWO_PI
        self.n_columns = basis.n_basis
        u, du = basis.features_and_rate(nodes)
        zero = zero_state_response(self.stiffness, self.damping, nodes, u, du)  # (J, 2, N)
        period = transition(self.stiffness, self.damping, TWO_PI)
        start = np.linalg.solve(np.eye(2) - period, zero[-1])  # periodic initial state (2, N)
        state = zero + transition(self.stiffness, self.damping, nodes) @ start
        self._set_values(state, u, du)
        self.end_state = state[-1]
        self._nodes_list = nodes.tolist()

    def sample(self, theta) -> np.ndarray:
        """Steady-state ``e, z, dz`` at phases ``theta`` (wrapped to [0, 2 pi)): (T, 3, N)."""
        phi = np.mod(np.asarray(theta, dtype=float), TWO_PI)
        return (self.interpolation_matrix(phi) @ self._pairs).reshape(-1, 3, self.n_columns)

    def sample_position(self, theta) -> np.ndarray:
        phi = np.mod(np.asarray(theta, dtype=float), TWO_PI)
        return self.interpolation_matrix(phi) @ self._pairs_pos


def _periodic_spacing(stiffness, damping, n_basis) -> float:
    """Node spacing of the periodic table: 12 nodes per basis, and fine enough for the system."""
    a = np.array([[0.0, 1.0], [-stiffness, -damping]])
    fastest = max(float(np.max(np.abs(np.linalg.eigvals(a)))), 1.0)
    return min(TWO_PI / n_basis / 12.0, 0.06 / fastest)


@lru_cache(maxsize=8)
def periodic_table(stiffness: float, damping: float, n_basis: int) -> PeriodicTable:
    return PeriodicTable(stiffness, damping, VonMisesBasis(n_basis))


def estimate_period(traj: Trajectory, *, min_period: float | None = None) -> float:
    """Period of a periodic recording, from the autocorrelation, refined by least squares.

    The signal (all dimensions, mean removed) is resampled uniformly; the first autocorrelation
    peak after its first zero crossing gives a first estimate, which is refined by minimizing
    ``sum_t |y(t + P) - y(t)|^2`` over ``P`` near it.

    Raises
    ------
    InvalidInputError
        If no repetition is found (for example, less than about 1.5 periods recorded).
    """
    from scipy.optimize import minimize_scalar

    n = max(traj.n_samples, 256)
    t = np.linspace(traj.t[0], traj.t[-1], n)
    y = np.stack([np.interp(t, traj.t, traj.y[:, d]) for d in range(traj.n_dims)], axis=1)
    y = y - y.mean(axis=0)
    dt = t[1] - t[0]
    spec = np.fft.rfft(y, n=2 * n, axis=0)
    acf = np.fft.irfft(np.sum(np.abs(spec) ** 2, axis=1), n=2 * n)[:n]
    acf = acf / (acf[0] * (n - np.arange(n)) / n)  # unbiased, normalized
    usable = int(0.75 * n)  # lags with enough overlap
    neg = np.nonzero(acf[:usable] < 0)[0]
    if neg.size == 0:
        raise InvalidInputError(
            "traj does not repeat: no period found (record at least two periods)"
        )
    start = neg[0]
    if min_period is not None:
        start = max(start, int(min_period / dt))
    if start + 2 >= usable:
        raise InvalidInputError(
            "traj is shorter than about 1.5 periods: cannot estimate the period"
        )
    seg = acf[start:usable]
    peaks = np.nonzero((seg[1:-1] >= seg[:-2]) & (seg[1:-1] >= seg[2:]))[0] + 1
    if peaks.size == 0:
        raise InvalidInputError(
            "traj does not repeat within its length: cannot estimate the period"
        )
    # the first peak nearly as high as the highest (later peaks are its multiples)
    best = seg[peaks].max()
    lag = start + int(peaks[np.argmax(seg[peaks] >= 0.8 * best)])
    if acf[lag] < 0.3:
        raise InvalidInputError(
            f"traj is not periodic enough (autocorrelation peak {acf[lag]:.2f}); give period="
        )
    guess = lag * dt

    def mismatch(period):
        keep = t + period <= t[-1]
        shifted = np.stack([np.interp(t[keep] + period, t, y[:, d]) for d in range(y.shape[1])], 1)
        return float(np.mean(np.sum((shifted - y[keep]) ** 2, axis=1)))

    res = minimize_scalar(
        mismatch,
        bounds=(0.85 * guess, 1.15 * guess),
        method="bounded",
        options={"xatol": 1e-6 * guess},
    )
    return float(res.x)


def _whole_period_mean(traj: Trajectory, period: float) -> np.ndarray:
    """Time average of ``traj`` (linearly interpolated) over its whole periods from its start.

    The trapezoidal integral up to ``t0 + k period``, ``k = floor(duration / period)`` (at
    least the whole recording when it is shorter), the last interval cut by interpolation: a
    sampled ``cos`` over whole periods averages to 0 to rounding (the plain sample mean counts
    the closing sample, which repeats the first, twice).
    """
    t = traj.t - traj.t[0]
    y = traj.y
    full = math.floor(traj.duration / period + 1e-9) * period
    if not full > 0.0 or full >= t[-1] * (1.0 - 1e-12):
        full = float(t[-1])
        ts, ys = t, y
    else:
        n = int(np.searchsorted(t, full, side="right"))  # samples at or before the end
        end = np.array([np.interp(full, t, y[:, d]) for d in range(y.shape[1])])
        ts = np.append(t[:n], full)
        ys = np.vstack([y[:n], end])
    dt = np.diff(ts)[:, None]
    return np.sum(0.5 * dt * (ys[1:] + ys[:-1]), axis=0) / full


def _phase(value, name: str = "phase") -> float:
    """A finite phase in radians, reduced modulo ``2 pi`` (``math.fmod``: exact, the sign and
    any phase in ``(-2 pi, 2 pi)`` kept as given) so that a large phase still advances."""
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "fiu":
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InvalidInputError(f"{name} must be a number (radians), got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v):
        raise InvalidInputError(f"{name} must be finite, got {v}")
    return math.fmod(v, TWO_PI)


@mf.register("dmpkit.rhythmic_dmp")
class RhythmicDMP(Gains):
    """Periodic DMP learned from one or several periodic demonstrations.

    Parameters
    ----------
    n_basis : int, default 50
    alpha : float, default 25
    beta : float, default ``alpha / 4``
    regularization : float, default 1e-10
        Relative ridge strength of the least-squares fit.

    Attributes
    ----------
    weights : ndarray, shape (N, D)
    period : float
        Learned period in seconds (estimated from the data unless given to :meth:`fit`).
    baseline : ndarray, shape (D,)
        Centre of the demonstrated oscillation: the time average of each demonstration over
        its whole periods (the integral of its linear interpolation from the first sample over
        ``floor(duration / period)`` periods, divided by their length; a recording that
        closes a period repeats its first sample, which counts once), averaged over the
        demonstrations.
    """

    def __init__(
        self,
        n_basis: int = 50,
        *,
        alpha: float = 25.0,
        beta: float | None = None,
        regularization: float = 1e-10,
    ):
        self.n_basis = count(n_basis, "n_basis", minimum=1)
        self.alpha = gain(alpha, "alpha")
        self.beta = self.alpha / 4.0 if beta is None else gain(beta, "beta")
        self.regularization = positive(regularization, "regularization", allow_zero=True)
        nodes = TWO_PI / _periodic_spacing(self.stiffness, self.damping, self.n_basis)
        if nodes * self.n_basis * 8 * 20 > 2 * 2**30:
            raise InvalidInputError(
                f"n_basis={self.n_basis} with alpha={self.alpha} needs a periodic table larger "
                "than 2 GiB: use fewer basis functions or smaller gains"
            )
        self._weights = None

    @property
    def table(self) -> PeriodicTable:
        return periodic_table(self.stiffness, self.damping, self.n_basis)

    @property
    def weights(self) -> np.ndarray:
        self._require_fitted()
        return self._weights

    @weights.setter
    def weights(self, value) -> None:
        self._require_fitted()
        self._weights = weights_like(value, self._weights)

    @property
    def n_dims(self) -> int:
        self._require_fitted()
        return self._weights.shape[1]

    def _require_fitted(self):
        if self._weights is None:
            raise InvalidInputError("this RhythmicDMP is not fitted yet: call fit(demonstration)")

    def __repr__(self) -> str:
        fitted = f", period={self.period:.4g}" if self._weights is not None else ", unfitted"
        return f"RhythmicDMP(n_basis={self.n_basis}{fitted})"

    # -- learning ----------------------------------------------------------------------
    def fit(self, demonstrations, period: float | None = None) -> RhythmicDMP:
        """Learn from periodic demonstrations (one period or several, any phase at the start).

        Parameters
        ----------
        demonstrations : Trajectory or list of Trajectory
        period : float, optional
            The period in seconds; estimated per demonstration (:func:`estimate_period`) when
            absent. Every demonstration must last at least one period.
        """
        demos = as_trajectory_list(demonstrations)
        n_dims = demos[0].n_dims
        periods = []
        for j, d in enumerate(demos):
            if d.n_dims != n_dims:
                raise InvalidInputError(
                    f"demonstrations[{j}] has {d.n_dims} dimensions, not {n_dims}"
                )
            if period is None:
                try:
                    p = estimate_period(d)
                except InvalidInputError as exc:  # name the demonstration, not estimate's arg
                    raise InvalidInputError(
                        str(exc).replace("traj", f"demonstrations[{j}]", 1) + "; or pass period="
                    ) from None
            else:
                p = seconds(period, "period")
            if d.duration < p * (1 - 1e-9):
                raise InvalidInputError(
                    f"demonstrations[{j}] lasts {d.duration:.4g} s, shorter than one period ({p:.4g} s)"
                )
            periods.append(p)
        table = self.table
        gram = np.zeros((self.n_basis, self.n_basis))
        rhs = np.zeros((self.n_basis, n_dims))
        baselines = []
        for d, p in zip(demos, periods, strict=True):
            tau = p / TWO_PI
            theta = (d.t - d.t[0]) / tau
            g = _whole_period_mean(d, p)
            design = table.sample_position(theta)  # steady state at the demo's phases
            # samples weighted by their share of time (trapezoidal): every period counts the
            # same, however densely or unevenly it was sampled
            weighted = design * sample_weights(theta)[:, None]
            gram += weighted.T @ design
            rhs += weighted.T @ (d.y - g)
            baselines.append(g)
        self._weights = regression.ridge_normal(gram, rhs, self.regularization)
        self.period = float(np.mean(periods))
        self.baseline = np.mean(baselines, axis=0)
        self.dt = float(np.mean([d.sample_time for d in demos]))
        self.duration = float(np.mean([d.duration for d in demos]))
        self.extent = float(max(d.extent for d in demos))
        return self

    # -- rollout -----------------------------------------------------------------------
    def steady_state(self, phase=0.0, *, amplitude=1.0, baseline=None, period=None, weights=None):
        """Position and velocity on the periodic orbit at ``phase`` (radians, any finite value;
        reduced modulo ``2 pi``): two (D,) arrays."""
        self._require_fitted()
        phase = _phase(phase)
        tau = (self.period if period is None else seconds(period, "period")) / TWO_PI
        g = self.baseline if baseline is None else as_vector(baseline, "baseline", self.n_dims)
        w = self._weights if weights is None else weights
        s = self.table.sample(np.array([phase]))[0]  # (3, N)
        amp = self._amplitude(amplitude)
        ez = s[:2] @ w * amp
        return g + ez[0], ez[1] / tau

    def _amplitude(self, amplitude):
        amp = as_array(amplitude, "amplitude")
        if amp.ndim == 0:
            return float(amp)
        return as_vector(amp, "amplitude", self.n_dims)

    def rollout(
        self,
        duration=None,
        dt=None,
        *,
        period=None,
        amplitude=1.0,
        baseline=None,
        start=None,
        start_velocity=None,
        phase=0.0,
        weights=None,
        couplings=None,
    ) -> Trajectory:
        """Open-loop rhythmic movement, exact for any ``dt``.

        Parameters
        ----------
        duration : float, optional
            Length of the rollout in seconds (default: the demonstration's).
        dt : float, optional
            Sample time (default: the demonstration's).
        period : float, optional
            Period in seconds (default: the learned one).
        amplitude : float or array_like (D,), default 1
            Relative amplitude ``r``.
        baseline : array_like (D,), optional
            Centre of the oscillation ``g``.
        start, start_velocity : array_like (D,), optional
            Initial state; by default the point of the periodic orbit at ``phase`` (no
            transient).
        phase : float, default 0
            Initial phase in radians (any finite value: reduced modulo ``2 pi``).
        weights : array_like (N, D), optional
        couplings : sequence of Coupling, optional
            Coupling terms; the rollout then runs through :class:`RhythmicRunner` steps.

        Returns
        -------
        Trajectory
        """
        self._require_fitted()
        n = self.n_dims
        duration = self.duration if duration is None else seconds(duration, "duration")
        dt = self.dt if dt is None else seconds(dt, "dt")
        period = self.period if period is None else seconds(period, "period")
        tau = period / TWO_PI
        g = self.baseline if baseline is None else as_vector(baseline, "baseline", n)
        w = self._weights if weights is None else as_array(weights, "weights", ndim=2)
        if w.shape != self._weights.shape:
            raise InvalidInputError(f"weights must have shape {self._weights.shape}, got {w.shape}")
        amp = self._amplitude(amplitude)
        phase = _phase(phase)
        orbit_y, orbit_v = self.steady_state(
            phase, amplitude=amp, baseline=g, period=period, weights=w
        )
        y0 = orbit_y if start is None else as_vector(start, "start", n)
        v0 = orbit_v if start_velocity is None else as_vector(start_velocity, "start_velocity", n)
        steps = int(math.floor(duration / dt + 1e-7))
        samples(steps + 1, f"a rollout of {duration:g} s at dt={dt:g}")
        t = dt * np.arange(steps + 1)
        if couplings:
            if weights is not None:
                raise InvalidInputError("a rollout with couplings uses the learned weights")
            run = RhythmicRunner(
                self,
                period=period,
                amplitude=amp,
                baseline=g,
                phase=phase,
                start=y0,
                start_velocity=v0,
                couplings=couplings,
            )
            states = [run.state] + [run.step(dt) for _ in range(steps)]
            return Trajectory._trusted(
                t,
                np.array([s.y for s in states]),
                np.array([s.yd for s in states]),
                np.array([s.ydd for s in states]),
            )
        theta = t / tau
        table = self.table
        ss = table.sample(theta + phase) @ (w * amp)  # (T, 3, D) steady state
        dev = np.stack([y0 - orbit_y, tau * (v0 - orbit_v)])  # (2, D) deviation from the orbit
        phi = transition(self.stiffness, self.damping, theta)  # (T, 2, 2)
        tr = phi @ dev  # (T, 2, D) decaying transient
        e = ss[:, 0] + tr[:, 0]
        z = ss[:, 1] + tr[:, 1]
        dz = ss[:, 2] - self.stiffness * tr[:, 0] - self.damping * tr[:, 1]
        return Trajectory._trusted(t, g + e, z / tau, dz / tau**2)

    def runner(self, **kwargs) -> RhythmicRunner:
        """A :class:`RhythmicRunner`: online period, amplitude and baseline changes (smooth
        ramps), phase stopping with ``step(dt, y=measured)``; keyword arguments as there."""
        return RhythmicRunner(self, **kwargs)

    # -- persistence --------------------------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-compatible values of format ``"dmpkit.rhythmic_dmp"`` (:mod:`dmpkit.modelformat`)."""
        self._require_fitted()
        return mf.envelope(
            self.model_format,
            {
                "n_dims": self.n_dims,
                "hyperparameters": {
                    "n_basis": self.n_basis,
                    "alpha": self.alpha,
                    "beta": self.beta,
                    "regularization": self.regularization,
                },
                "weights": self.weights.tolist(),
                "defaults": {
                    "period": self.period,
                    "baseline": self.baseline.tolist(),
                    "duration": self.duration,
                    "dt": self.dt,
                    "extent": self.extent,
                },
            },
        )

    @classmethod
    def from_dict(cls, data) -> RhythmicDMP:
        """Rebuild from :meth:`to_dict` output; raises ModelFormatError if malformed."""
        mf.check_envelope(data, cls.model_format)
        n_dims = mf.count(mf.field(data, "n_dims", "model"), "n_dims", 10**6)
        hyper = mf.field(data, "hyperparameters", "model")
        n_basis = mf.count(
            mf.field(hyper, "n_basis", "hyperparameters"), "hyperparameters.n_basis", 100000
        )
        kwargs = {
            k: mf.number(mf.field(hyper, k, "hyperparameters"), f"hyperparameters.{k}", kind)
            for k, kind in (("alpha", "pos"), ("beta", "pos"), ("regularization", "nonneg"))
        }
        dmp = mf.construct(cls, n_basis, **kwargs)
        dmp._weights = mf.array(mf.field(data, "weights", "model"), "weights", (n_basis, n_dims))
        d = mf.field(data, "defaults", "model")
        dmp.period = mf.number(mf.field(d, "period", "defaults"), "defaults.period", "time")
        dmp.baseline = mf.array(mf.field(d, "baseline", "defaults"), "defaults.baseline", (n_dims,))
        for key, kind in (("duration", "time"), ("dt", "time"), ("extent", "pos")):
            setattr(dmp, key, mf.number(mf.field(d, key, "defaults"), f"defaults.{key}", kind))
        if dmp.dt > dmp.duration * 1e6:
            raise mf.ModelFormatError(
                "defaults.dt is implausibly large relative to defaults.duration"
            )
        return dmp

    def save(self, path, *, overwrite: bool = False) -> None:
        from .io import save

        save(self, path, overwrite=overwrite)


def _transition2(stiffness: float, damping: float, h: float):
    """``expm(A h)`` for ``A = [[0, 1], [-K, -D]]`` and its zero-order-hold input response
    ``int_0^h expm(A s) ds [0, 1]^T`` in scalar arithmetic (a control step cannot afford numpy
    calls on 2x2 matrices). Same closed form as :func:`~dmpkit.dynamics.transition`."""
    mu = -0.5 * damping
    d2 = 0.25 * damping * damping - stiffness
    if d2 > 0:
        delta = math.sqrt(d2)
        if delta * h > 1.0:
            fast = math.exp(max((mu - delta) * h, -745.0))
            slow = math.exp(max((mu + delta) * h, -745.0))
            c, s = 0.5 * (slow + fast), 0.5 * (slow - fast) / delta
        else:
            decay = math.exp(mu * h)
            c, s = (
                math.cosh(delta * h) * decay,
                (math.sinh(delta * h) / delta if h else 0.0) * decay,
            )
    else:
        decay = math.exp(max(mu * h, -745.0))
        if d2 < 0:
            omega = math.sqrt(-d2)
            c, s = math.cos(omega * h) * decay, math.sin(omega * h) / omega * decay
        else:
            c, s = decay, h * decay
    p00, p01 = c - mu * s, s
    p10, p11 = -stiffness * s, c + (-damping - mu) * s
    phi = np.array([[p00, p01], [p10, p11]])
    # A^-1 (Phi - I) [0, 1]^T, A^-1 = [[-D/K, -1/K], [1, 0]]
    hold = np.array([(-damping * p01 - (p11 - 1.0)) / stiffness, p01])
    return phi, hold


class _Ramp:
    """A parameter that moves to a new target along a quintic (minimum-jerk) ramp.

    From its current value, rate and acceleration ``(p, p', p'')`` at the time ``t0`` of the
    change to ``(target, 0, 0)`` at ``t0 + length``: the fifth-order polynomial that matches
    all six (the construction of the moving goal of Muelling et al. 2013, Eq. 6). A new target
    set during a ramp starts a new ramp from the current ``(p, p', p'')``, so the value, rate and
    acceleration of the parameter stay continuous through any sequence of changes. The value
    may be a scalar or an array; ``p(t) = sum_i c_i s^i``, ``s = (t - t0) / length``.
    """

    __slots__ = ("target", "t0", "length", "coef", "moving")

    _D1 = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    _D2 = np.array([0.0, 0.0, 2.0, 6.0, 12.0, 20.0])
    _I1 = 1.0 / np.arange(1.0, 7.0)

    def __init__(self, value):
        self.target = np.array(value, dtype=float)
        self.moving = False
        self.t0 = 0.0
        self.length = 1.0
        self.coef = None  # (6, ...) polynomial coefficients in s

    def set(self, target, t: float, length: float) -> None:
        target = np.array(target, dtype=float)
        if length <= 0.0:
            self.target, self.moving = target, False
            return
        p, v, a = self.at(t), *self.rates(t)
        c0, c1, c2 = p, v * length, 0.5 * a * length * length
        big_a = target - c0 - c1 - c2  # p(1) = target
        big_b = -c1 - 2.0 * c2  # p'(1) = 0
        big_c = -2.0 * c2  # p''(1) = 0
        c3 = 10.0 * big_a - 4.0 * big_b + 0.5 * big_c
        c4 = -15.0 * big_a + 7.0 * big_b - big_c
        c5 = 6.0 * big_a - 3.0 * big_b + 0.5 * big_c
        self.coef = np.array(np.broadcast_arrays(c0, c1, c2, c3, c4, c5))
        self.target, self.t0, self.length, self.moving = target, t, length, True

    def _powers(self, t):
        s = (t - self.t0) / self.length
        if s >= 1.0:
            return None
        s2 = s * s
        return np.array([1.0, s, s2, s2 * s, s2 * s2, s2 * s2 * s])

    def at(self, t: float):
        """Value at time ``t`` (``t >= t0``)."""
        pw = self._powers(t) if self.moving else None
        return self.target if pw is None else pw @ self.coef

    def rates(self, t: float):
        """Rate and acceleration at time ``t``."""
        pw = self._powers(t) if self.moving else None
        if pw is None:
            return 0.0, 0.0
        d1 = (self._D1[1:] * pw[:5]) @ self.coef[1:] / self.length
        d2 = (self._D2[2:] * pw[:4]) @ self.coef[2:] / self.length**2
        return d1, d2

    def integral(self, ta: float, tb: float):
        """``int_ta^tb p(t) dt`` (exact) for ``t0 <= ta <= tb``."""
        if not self.moving:
            return self.target * (tb - ta)
        end = self.t0 + self.length

        def prim(t):  # antiderivative on the ramp
            s = min(max((t - self.t0) / self.length, 0.0), 1.0)
            s2 = s * s
            pw = np.array([s, s2, s2 * s, s2 * s2, s2 * s2 * s, s2 * s2 * s2]) * self._I1
            return (pw @ self.coef) * self.length

        inside = prim(min(tb, end)) - prim(min(ta, end))
        return inside + self.target * max(tb - max(ta, end), 0.0)

    def done(self, t: float) -> bool:
        """Finish the ramp once ``t`` has passed its end; True while it still moves."""
        if self.moving and t >= self.t0 + self.length:
            self.moving = False
        return self.moving


class RhythmicRunner:
    r"""Step a rhythmic DMP online, with smooth period, amplitude and baseline changes and
    phase stopping.

    The state is ``[y, z]`` with ``z = dy/dphi`` (``= tau dy/dt`` at the nominal speed); in the
    phase as time the transformation system is linear and time-invariant,
    ``dz/dphi = K (g - y) - D z + r f(phi)``, ``dy/dphi = z``, and the nominal step is exact:
    ``X_{k+1} = Phi(dphi) (X_k - r X_ss(phi_k)) + r X_ss(phi_{k+1})``, ``X = [y - g, z]``,
    ``X_ss`` the tabulated unit-amplitude periodic orbit. It agrees with
    :meth:`RhythmicDMP.rollout` to rounding.

    **Online changes.** Ijspeert et al. 2013 (section 2.2, and section 3 on modulating the
    rhythmic system; REFERENCES.md section 5): the frequency ``1/tau``, the amplitude ``r`` and
    the baseline ``g`` of a rhythmic DMP can be changed online without discontinuity. Applied as
    a step, a new ``g`` or ``r`` is a step in the acceleration (``K dg / tau^2``,
    ``dr f / tau^2``: 15-34 times the orbit's largest per-step velocity change at 1 kHz). So
    each parameter moves from its current value, rate and acceleration to the new value along a
    quintic (minimum-jerk) ramp lasting ``T = transition * new period`` (for a period change the
    frequency ``1/tau`` is ramped and the phase advances by its exact integral); during a step
    the amplitude and baseline are held at their values at the middle of the step (second-order
    accurate). A baseline shift ``dg`` then adds at most ``5.8 dg / T^2`` to the acceleration.
    With the default half period (measured at 16 phases of the change on a one-harmonic orbit
    and two two-harmonic ones, at dt = 1 and 10 ms, doubling the amplitude, shifting the
    baseline by 40 % of the amplitude, or changing the period by -30 % or +30 %): the per-step
    velocity change stays within 1.3 times the larger of the old and new orbits' own (measured
    up to 1.27 on the one-harmonic orbit, 1.12 on the two-harmonic ones, 1.00 for a period
    change); when the ramp ends, half a period after the change, the state is within 1.5 % of
    the new orbit (of its amplitude and peak speed; measured up to 1.48 % for the amplitude,
    1.21 % for the baseline, 0 for the period), and within 0.1 % of it 5 % of a period later
    (the lag decays with the transformation system's own time constant, ``2 / alpha`` rad of
    phase). ``transition=0`` applies a change at once.

    **Phase stopping** (Ijspeert et al. 2013, section 3.2; slowing the whole system as the
    temporal coupling ``tau_a = tau (1 + k_c e^T e)`` of Karlsson et al. 2017): when
    :meth:`step` gets the measured position ``y``, with ``e = y_meas - y`` held over the step,
    the phase *and* the transformation system run slower by
    ``s = 1 / (1 + alpha_px |e|^2)``, ``dphi/dt = s / tau`` (so ``z`` stops being driven while
    the robot is held: a pull alone would leave a gap of about ``z / alpha_py`` and let ``z`` wind
    up), and the commanded position is pulled towards the robot in real time,
    ``dy/dt = s z / tau + alpha_py e / tau`` (per step at most the whole error). The squared
    error in ``s`` takes a new larger value at once and wears off with time constant ``tau/3``,
    so a released robot is brought back to speed over a fraction of a period, not in one step.
    A robot that tracks perfectly (``y_meas`` equal to the last command) leaves the movement
    unchanged. At the balance of drift and pull, ``alpha_py |e| = s |z|``: a stiff pull keeps
    the command close but lets the phase creep on (``alpha_py = 25``: 20 % speed), so the
    defaults pair a weak pull with a stiff stop. Measured on a two-harmonic orbit held for 1 s
    at 1 kHz at any of 8 phases: the command stays within 1.6 % of the orbit's extent of the
    robot (1.9 % after 3 s), the phase advancing at most 6 % of its nominal amount, and on
    release the command moves no faster and accelerates no more than on the orbit. The price:
    a robot that lags its command by 0.2 % of the extent already halves the speed; lower
    ``phase_stop_gain`` for such a robot.

    Parameters
    ----------
    dmp : RhythmicDMP
    period : float, optional
        Initial period in seconds (default: the learned one).
    amplitude : float or array_like (D,), default 1
    baseline : array_like (D,), optional
    phase : float, default 0
        Initial phase in radians (any finite value: reduced modulo ``2 pi``, so
        :attr:`phase` starts from the reduced value).
    start, start_velocity : array_like (D,), optional
        Initial position and velocity (default: the orbit at ``phase``).
    couplings : sequence of Coupling, optional
        Their accelerations (in the units of ``dz/dphi``) enter the transformation system;
        their phase rates slow the whole system, as phase stopping does.
    transition : float, default 0.5
        Length of an online change, in periods of the new period (0: applied at once, a step).
    phase_stop_gain : float, optional
        ``alpha_px``; default ``2e5 / extent^2``, ``extent`` the demonstration's times the
        initial amplitude: a tracking error of 0.22 % of the extent halves the speed.
    position_gain : float, default 1
        ``alpha_py``; 0 disables the pull.
    """

    def __init__(
        self,
        dmp: RhythmicDMP,
        *,
        period=None,
        amplitude=1.0,
        baseline=None,
        phase=0.0,
        start=None,
        start_velocity=None,
        couplings=(),
        transition: float = 0.5,
        phase_stop_gain: float | None = None,
        position_gain: float | None = None,
    ):
        from .runner import feedback_gains

        dmp._require_fitted()
        self.dmp = dmp
        n = self._n = dmp.n_dims
        period = dmp.period if period is None else seconds(period, "period")
        self._amp_user = dmp._amplitude(amplitude)
        amp = np.broadcast_to(np.asarray(self._amp_user, dtype=float), (n,)).copy()
        g = dmp.baseline.copy() if baseline is None else as_point(baseline, "baseline", n).copy()
        self._phi = _phase(phase)
        self.transition = positive(transition, "transition", allow_zero=True)
        # the orbit's extent (at least 1 % of the demonstration's, for a vanishing amplitude)
        extent = max(dmp.extent * max(float(np.max(np.abs(self._amp_user))), 0.01), 1e-12)
        self.phase_stop_gain, self.position_gain = feedback_gains(
            extent,
            1.0,
            2e5 / extent**2 if phase_stop_gain is None else phase_stop_gain,
            position_gain,
        )
        self._freq = _Ramp(TWO_PI / period)  # phase rate 1/tau in rad/s
        self._r = _Ramp(amp)
        self._g = _Ramp(g)
        self._ramping = False
        table = dmp.table
        self._table = table
        self._nodes = table._nodes_list
        self._n_int = len(self._nodes) - 1
        self._step0 = table.steps[0]
        pairs = table._pairs.reshape(-1, 4, 3, table.n_columns)
        self._comb = np.ascontiguousarray((pairs @ dmp.weights).reshape(-1, 4, 3 * n))
        self._k, self._d = dmp.stiffness, dmp.damping
        self._kd = np.array([-self._k, -self._d])
        for k, c in enumerate(couplings):
            if not isinstance(c, Coupling):
                raise InvalidInputError(f"couplings[{k}] is a {type(c).__name__}, not a Coupling")
            c.check(n)
        self.couplings = list(couplings)
        tau = period / TWO_PI
        orbit = self._orbit(self._phi)
        y0 = g + amp * orbit[0] if start is None else as_point(start, "start", n).copy()
        z0 = (
            amp * orbit[1]
            if start_velocity is None
            else tau * as_point(start_velocity, "start_velocity", n)
        )
        self._y = y0
        self._x = np.stack([y0 - g, z0])  # [y - g, z]
        self._gcur = self._g.target  # the baseline the state is relative to
        self._o = orbit  # unit-amplitude orbit at the current phase
        self._yd = z0 / tau
        # the model's acceleration at the start (not zero: the rollout's ydd[0])
        x0 = np.stack([y0 - g, z0]) - amp * orbit[:2]
        self._ydd = (self._kd @ x0 + amp * orbit[2]) / tau**2
        self.t = 0.0
        self._dt = None
        self._h = None
        self._err2 = 0.0

    # -- parameters ----------------------------------------------------------------------
    @property
    def period(self) -> float:
        """The period the runner is moving to (seconds); set it to change the frequency."""
        return float(TWO_PI / self._freq.target)

    @period.setter
    def period(self, value) -> None:
        period = seconds(value, "period")
        self._freq.set(TWO_PI / period, self.t, self.transition * period)
        self._ramping = True

    @property
    def amplitude(self):
        """The relative amplitude the runner is moving to (float or (D,) array)."""
        return self._amp_user

    @amplitude.setter
    def amplitude(self, value) -> None:
        self._amp_user = self.dmp._amplitude(value)
        amp = np.broadcast_to(np.asarray(self._amp_user, dtype=float), (self._n,))
        self._r.set(amp, self.t, self.transition * self.period)
        self._ramping = True

    @property
    def baseline(self) -> np.ndarray:
        """The baseline the runner is moving to, shape (D,)."""
        return self._g.target.copy()

    @baseline.setter
    def baseline(self, value) -> None:
        g = as_point(value, "baseline", self._n)
        self._g.set(g, self.t, self.transition * self.period)
        self._ramping = True

    @property
    def current(self) -> dict:
        """The parameters as the system sees them now (they move during a change):
        ``period``, ``amplitude`` (D,), ``baseline`` (D,)."""
        return {
            "period": float(TWO_PI / self._freq.at(self.t)),
            "amplitude": np.array(self._r.at(self.t)),
            "baseline": np.array(self._g.at(self.t)),
        }

    @property
    def phase(self) -> float:
        """Current phase in radians (not wrapped)."""
        return self._phi

    @property
    def state(self):
        return State(self.t, self._phi, self._y.copy(), self._yd.copy(), self._ydd.copy())

    def _orbit(self, phi):
        """Unit-amplitude steady state ``[e, z, dz/dphi]`` at phase ``phi``: (3, D)."""
        phi = phi % TWO_PI
        i = min(int(phi / self._step0), self._n_int - 1)
        h = self._table.steps[i]
        s = (phi - self._nodes[i]) / h
        s2 = s * s
        s3 = s2 * s
        w = np.array([1 - 3 * s2 + 2 * s3, (s - 2 * s2 + s3) * h, 3 * s2 - 2 * s3, (s3 - s2) * h])
        return (w @ self._comb[i]).reshape(3, self._n)

    # -- stepping --------------------------------------------------------------------------
    def step(self, dt: float, y=None, **measurements):
        """Advance by ``dt`` seconds; returns a :class:`~dmpkit.runner.State`.

        Parameters
        ----------
        dt : float
        y : array_like (D,), optional
            Measured position: enables phase stopping and the pull (see the class notes).
        **measurements
            Other measurements for the couplings.
        """
        if dt != self._dt:
            self._dt = seconds(dt, "dt")
        t0 = self.t
        t1 = t0 + dt
        freq, r, g = self._freq, self._r, self._g
        if self._ramping:
            if freq.moving:
                dphi_nom = float(freq.integral(t0, t1))
                w1, wd1 = float(freq.at(t1)), float(freq.rates(t1)[0])
            else:
                w1, wd1 = float(freq.target), 0.0
                dphi_nom = w1 * dt
            tm = t0 + 0.5 * dt
            r_m, g_m = r.at(tm), g.at(tm)
            r1, g1 = r.at(t1), g.at(t1)
            self._ramping = freq.done(t1) | r.done(t1) | g.done(t1)
        else:
            w1, wd1 = float(freq.target), 0.0
            dphi_nom = w1 * dt
            r_m = r1 = r.target
            g_m = g1 = g.target
        y_k, x = self._y, self._x  # x = [y - g, z] with the baseline at the last step's end
        rate = 1.0
        acc = None
        e = None
        if y is not None:
            if not (
                type(y) is np.ndarray
                and y.shape == y_k.shape
                and y.dtype == np.float64
                and all(map(math.isfinite, y.tolist()))
            ):  # the common case costs no conversion
                y = as_point(y, "y", self._n)
            e = y - y_k
        if measurements and not self.couplings:  # read by nothing: a typo, or a missing coupling
            check_measurements(frozenset(), measurements)
        if self.couplings:
            if measurements:
                check_measurements(measurements_read(self.couplings), measurements)
            if y is not None:
                measurements = dict(measurements, y=y)
            ctx = Context(
                t0,
                self._phi,
                y_k,
                self._yd,
                x[1].copy(),
                g_m,
                1.0 / float(freq.at(t0)),
                measurements,
            )
            for c in self.couplings:
                a = c.acceleration(ctx)
                if a is not None:
                    acc = a if acc is None else acc + a
                rate *= c.phase_rate(ctx)
            if not (0.0 <= rate <= 1.0):
                raise InvalidInputError(f"coupling phase rates must lie in [0, 1], got {rate}")
        if self.phase_stop_gain > 0 and (e is not None or self._err2):
            # the squared error that slows the system: at once when it grows, wearing off with
            # time constant tau / 3 when it shrinks (a released robot is not sent off at once)
            held = self._err2 * math.exp(-3.0 * dt * w1)
            err2 = 0.0 if e is None else float(e @ e)
            self._err2 = err2 if err2 > held else (held if held > 1e-300 else 0.0)
            rate /= 1.0 + self.phase_stop_gain * self._err2
        dphi = rate * dphi_nom
        if dphi != self._h:
            self._h = dphi
            self._phi_h, self._hold = _transition2(self._k, self._d, dphi)
        phi1 = self._phi + dphi
        o1 = self._orbit(phi1)  # unit-amplitude orbit; self._o is the one at phi_k
        ramp_g = g_m is not self._gcur
        if ramp_g:  # the step is taken about the baseline at its middle
            x = x.copy()
            x[0] += self._gcur - g_m
        hom = self._phi_h @ (x - r_m * self._o[:2])  # (2, D)
        if acc is not None:
            hom += np.outer(self._hold, acc)
        forced = r_m * o1
        xn = hom + forced[:2]
        if r1 is not r_m:
            forced = r1 * o1
        if ramp_g or r1 is not r_m:  # the deviation from the orbit with the end's parameters
            xn[0] += g_m - g1
            hom = xn - forced[:2]
        # acceleration dz/dphi at the end of the step
        dz = self._kd @ hom + forced[2]
        if acc is not None:
            dz += acc
        speed = rate * w1  # dphi/dt
        z_new = xn[1]
        yd = speed * z_new
        if e is not None and self.position_gain > 0:
            pull = min(self.position_gain * w1 * dt, 1.0)  # fraction of the error closed
            xn[0] += pull * e
            yd += (pull / dt) * e
        y_new = g1 + xn[0]
        self._x, self._o, self._gcur = xn, o1, g1
        self._y = y_new
        self._yd = yd
        self._ydd = speed * speed * dz
        if wd1:
            self._ydd += (rate * wd1) * z_new
        self._phi = phi1
        self.t = t1
        return State(t1, phi1, y_new, yd, self._ydd)

    def __repr__(self) -> str:
        return f"RhythmicRunner(t={self.t:.4g}, phase={self._phi:.4g}, n_dims={self._n})"

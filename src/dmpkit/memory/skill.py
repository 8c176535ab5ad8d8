"""Associative skill memories (Pastor, Kalakrishnan, Righetti, Schaal 2011; Pastor et al. 2013).

An associative skill memory keeps, for one movement primitive, what the sensors read while the
movement ran well: for every signal ``j`` (a force component, a joint torque, a tactile value)
its mean ``mu_j(x)`` and variance ``sigma_j^2(x)`` as functions of the DMP's phase ``x``,
learned from several executions (seed 000, section 3.2; REFERENCES.md section 7). With them

* the expected wrench ``F_des(x) = mu(x)`` feeds :class:`~dmpkit.couplings.ForceFeedback`,
  ``zeta = K1 J^T K2 (F - F_des)`` (a :class:`SkillMemory` *is* an
  :class:`~dmpkit.couplings.ExpectedSignal`, so it can be passed as ``expected=``);
* online, every reading gets a z-score ``z_j = (F_j - mu_j(x)) / sigma_j(x)``, and a failure is
  flagged when ``|z_j|`` stays above a threshold for a few consecutive samples
  (:class:`Monitor`, :class:`AnomalyEvent` with its time and signal).

Both functions are ridge regressions (:func:`dmpkit.regression.ridge`) on the normalized
Gaussian basis of the DMP's forcing term (:class:`dmpkit.basis.GaussianBasis`, without the factor
``x``): ``mu(x) = psi(x) @ W_mu``, then ``sigma^2(x) = psi(x) @ W_var`` fitted to the squared
residuals ``(F - mu(x))^2``. Where the mean fits the data poorly the residuals, and so the band,
grow, which is what keeps nominal executions inside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._checks import as_array, count, positive
from ..couplings import ExpectedSignal
from ..errors import InvalidInputError, ModelFormatError

__all__ = ["SkillMemory", "Monitor", "AnomalyEvent", "FORMAT"]

FORMAT = "dmpkit.skill_memory"
VERSION = 1


@dataclass(frozen=True)
class AnomalyEvent:
    """A detected failure: ``signal`` left its band at time ``t`` (phase ``phase``).

    ``onset`` is the time of the first of the consecutive out-of-band samples that triggered
    it, ``z`` the z-score at ``t``.
    """

    t: float
    signal: str
    z: float
    phase: float
    onset: float


class SkillMemory(ExpectedSignal):
    """Mean and variance of sensor signals over the phase, from several executions.

    Parameters
    ----------
    signals : sequence of str or int
        Names of the signals (columns of the traces), or their number (named ``s0, s1, ...``).
    n_basis : int, default 30
        Basis functions per signal.
    alpha_phase : float, optional
        Decay of the phase ``x = exp(-alpha_phase t / tau)``; use the DMP's
        (``dmp.alpha_phase``) when the phases come from it.
    regularization : float, default 1e-8
        Relative ridge strength of both regressions.
    min_std : float or array_like, shape (S,), optional
        Floor of ``sigma`` (default: ``1e-3`` of each signal's overall standard deviation), so
        that a signal the executions repeated exactly does not give infinite z-scores.
    """

    def __init__(
        self,
        signals,
        n_basis: int = 30,
        alpha_phase: float | None = None,
        *,
        regularization: float = 1e-8,
        min_std=None,
    ):
        super().__init__(count(n_basis, "n_basis"), alpha_phase)
        if isinstance(signals, int) and not isinstance(signals, bool):
            signals = [f"s{j}" for j in range(count(signals, "signals"))]
        names = list(signals)
        if not names or any(not isinstance(s, str) or not s for s in names):
            raise InvalidInputError("signals must be a non-empty list of names (strings)")
        if len(set(names)) != len(names):
            raise InvalidInputError(f"signals must be distinct, got {names}")
        self.signals = tuple(names)
        self.regularization = positive(regularization, "regularization", allow_zero=True)
        self._min_std = None if min_std is None else self._floor(min_std)
        self.min_std = None
        self.n_executions = 0

    def _floor(self, value):
        arr = np.broadcast_to(as_array(value, "min_std"), (len(self.signals),)).copy()
        if np.any(arr <= 0):
            raise InvalidInputError("min_std must be positive")
        return arr

    @property
    def n_signals(self) -> int:
        return len(self.signals)

    @property
    def is_fitted(self) -> bool:
        return self.mean_weights is not None

    def _require_fitted(self):
        if self.mean_weights is None:
            raise InvalidInputError("this SkillMemory is not fitted yet: call fit(...) first")

    # -- learning --------------------------------------------------------------------------
    def fit(self, phases, signals, regularization: float | None = None) -> SkillMemory:
        """Learn the mean and variance from executions.

        Parameters
        ----------
        phases : sequence of array_like, shape (T_j,)
            The phase ``x`` in (0, 1] at each sample of execution ``j`` (for instance
            ``dmp.basis.phase.value(t / tau)``, or the runner's ``state.phase``).
        signals : sequence of array_like, shape (T_j, S)
            The readings, one column per signal.
        regularization : float, optional
            Overrides the constructor's.

        Returns
        -------
        self
        """
        from ..regression import ridge

        if isinstance(phases, np.ndarray) and phases.ndim == 1:
            phases, signals = [phases], [signals]
        phases, signals = list(phases), list(signals)
        if len(phases) != len(signals) or not phases:
            raise InvalidInputError(
                f"phases and signals must be non-empty lists of the same length, got "
                f"{len(phases)} and {len(signals)}"
            )
        xs, fs = [], []
        for j, (p, s) in enumerate(zip(phases, signals, strict=True)):
            x = as_array(p, f"phases[{j}]", ndim=1)
            f = as_array(s, f"signals[{j}]", ndim=(1, 2))
            f = f[:, None] if f.ndim == 1 else f
            if f.shape != (x.size, self.n_signals):
                raise InvalidInputError(
                    f"signals[{j}] must have shape ({x.size}, {self.n_signals}), got {f.shape}"
                )
            if np.any(x <= 0) or np.any(x > 1):
                raise InvalidInputError(f"phases[{j}] must lie in (0, 1]")
            xs.append(x)
            fs.append(f)
        x, f = np.concatenate(xs), np.concatenate(fs)  # (T,), (T, S)
        lam = self.regularization if regularization is None else regularization
        design = self._design(x)  # (T, K)
        self.mean_weights = ridge(design, f, lam)  # (K, S)
        resid = (f - design @ self.mean_weights) ** 2  # (T, S)
        self.var_weights = ridge(design, resid, lam)  # (K, S)
        if self._min_std is None:
            spread = f.std(axis=0)
            self.min_std = np.where(spread > 0, 1e-3 * spread, 1e-12)
        else:
            self.min_std = self._min_std
        self.n_executions = len(xs)
        return self

    # -- expectation -----------------------------------------------------------------------
    def mean(self, phase) -> np.ndarray:
        """Expected readings ``mu(x)``: shape (..., S) for phases of shape (...).

        A phase that is NaN or infinite raises InvalidInputError (it would give NaN, which
        compares False with every threshold), and so does one outside (0, 1], where the
        phase of a DMP never is (the basis would be extrapolated there)."""
        self._require_fitted()
        return self._design(_phase(phase)) @ self.mean_weights

    def std(self, phase) -> np.ndarray:
        """Standard deviation ``sigma(x)`` (at least ``min_std``): shape (..., S)."""
        self._require_fitted()
        var = self._design(_phase(phase)) @ self.var_weights
        return np.maximum(np.sqrt(np.maximum(var, 0.0)), self.min_std)

    def zscore(self, phase, readings) -> np.ndarray:
        """``z = (F - mu(x)) / sigma(x)`` for readings (..., S) at phases (...).

        Phase and readings must be finite (InvalidInputError naming the argument): a NaN
        z-score never exceeds a threshold, so it would silently switch detection off."""
        self._require_fitted()
        phase = _phase(phase)
        f = as_array(readings, "readings")
        if f.shape[-1:] != (self.n_signals,):
            raise InvalidInputError(
                f"readings must have {self.n_signals} columns ({', '.join(self.signals)}), "
                f"got shape {f.shape}"
            )
        design = self._design(phase)
        var = design @ self.var_weights
        sigma = np.maximum(np.sqrt(np.maximum(var, 0.0)), self.min_std)
        return (f - design @ self.mean_weights) / sigma

    def select(self, signals) -> SkillMemory:
        """A memory of only ``signals`` (in that order): the expected wrench for a
        :class:`~dmpkit.couplings.ForceFeedback` when the memory also holds other signals::

            ForceFeedback(k1, k2, expected=memory.select(["fx", "fy", "fz"]))
        """
        self._require_fitted()
        names = [signals] if isinstance(signals, str) else list(signals)
        missing = [s for s in names if s not in self.signals]
        if missing:
            raise InvalidInputError(f"signals {missing} are not in this memory {self.signals}")
        idx = [self.signals.index(s) for s in names]
        out = SkillMemory(names, self.basis.n_basis, self.basis.phase.alpha)
        out.regularization = self.regularization
        out.mean_weights = self.mean_weights[:, idx].copy()
        out.var_weights = self.var_weights[:, idx].copy()
        out.min_std = self.min_std[idx].copy()
        out.n_executions = self.n_executions
        return out

    # -- detection -------------------------------------------------------------------------
    def monitor(self, threshold: float = 5.0, consecutive: int = 3) -> Monitor:
        """An online failure detector on this memory (see :class:`Monitor`)."""
        return Monitor(self, threshold, consecutive)

    def detect(self, t, phase, readings, threshold: float = 5.0, consecutive: int = 3):
        """The first :class:`AnomalyEvent` of a whole recorded trace, or None.

        Vectorized equivalent of feeding every sample to :meth:`monitor`.

        Parameters
        ----------
        t, phase : array_like, shape (T,)
        readings : array_like, shape (T, S)
        """
        t = as_array(t, "t", ndim=1)
        phase = as_array(phase, "phase", ndim=1)
        f = as_array(readings, "readings", ndim=2)
        threshold, consecutive = _detector_args(threshold, consecutive)
        if phase.size != t.size:
            raise InvalidInputError(
                f"phase must have as many samples as t ({t.size}), got {phase.size}"
            )
        if f.shape != (t.size, self.n_signals):
            raise InvalidInputError(
                f"readings must have shape ({t.size}, {self.n_signals}) (one row per sample "
                f"of t, one column per signal), got {f.shape}"
            )
        z = self.zscore(phase, f)  # (T, S)
        out = np.abs(z) > threshold  # (T, S)
        # run length of out-of-band samples ending at each sample, per signal
        idx = np.arange(t.size)[:, None]
        last_in = np.maximum.accumulate(np.where(out, -1, idx), axis=0)  # last in-band index
        run = idx - last_in  # (T, S)
        fired = run >= consecutive
        if not np.any(fired):
            return None
        k = int(np.argmax(np.any(fired, axis=1)))
        cols = np.nonzero(fired[k])[0]
        j = int(cols[np.argmax(np.abs(z[k, cols]))])
        return AnomalyEvent(
            t=float(t[k]),
            signal=self.signals[j],
            z=float(z[k, j]),
            phase=float(phase[k]),
            onset=float(t[k - consecutive + 1]),
        )

    # -- persistence -----------------------------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-compatible dictionary (format ``dmpkit.skill_memory``)."""
        self._require_fitted()
        return {
            "format": FORMAT,
            "version": VERSION,
            "signals": list(self.signals),
            "n_basis": self.basis.n_basis,
            "alpha_phase": self.basis.phase.alpha,
            "regularization": self.regularization,
            "n_executions": self.n_executions,
            "mean_weights": self.mean_weights.tolist(),
            "var_weights": self.var_weights.tolist(),
            "min_std": self.min_std.tolist(),
        }

    @classmethod
    def from_dict(cls, data) -> SkillMemory:
        """Rebuild from :meth:`to_dict` output; ModelFormatError if malformed."""
        if not isinstance(data, dict):
            raise ModelFormatError("a skill memory must be a JSON object")
        if data.get("format") != FORMAT:
            raise ModelFormatError(f"format {data.get('format')!r} is not {FORMAT!r}")
        if data.get("version") != VERSION:
            raise ModelFormatError(f"skill memory version {data.get('version')!r} is not {VERSION}")
        try:
            out = cls(
                data["signals"],
                data["n_basis"],
                data["alpha_phase"],
                regularization=data["regularization"],
            )
            k, s = out.basis.n_basis, out.n_signals
            for key, shape in (
                ("mean_weights", (k, s)),
                ("var_weights", (k, s)),
                ("min_std", (s,)),
            ):
                arr = as_array(data[key], key)
                if arr.shape != shape:
                    raise ModelFormatError(f"{key} must have shape {shape}, got {arr.shape}")
                setattr(out, key, arr)
            if np.any(out.min_std <= 0):
                raise ModelFormatError("min_std must be positive")
            out.n_executions = count(data["n_executions"], "n_executions", minimum=0)
        except KeyError as exc:
            raise ModelFormatError(f"skill memory lacks the field {exc.args[0]!r}") from None
        except (InvalidInputError, TypeError) as exc:
            raise ModelFormatError(f"skill memory: {exc}") from None
        return out

    def __repr__(self) -> str:
        return (
            f"SkillMemory(signals={list(self.signals)}, n_basis={self.basis.n_basis}, "
            f"n_executions={self.n_executions})"
        )


def _detector_args(threshold, consecutive):
    threshold = positive(threshold, "threshold")
    consecutive = count(consecutive, "consecutive", minimum=1)
    return threshold, consecutive


def _finite_number(value) -> bool:
    """True for a finite real scalar (a 0-d or one-element array too)."""
    if isinstance(value, float | int):  # numpy.float64 is a float
        return math.isfinite(value)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return arr.size == 1 and bool(np.isfinite(arr).all())


class Monitor:
    """Online failure detection against a :class:`SkillMemory`.

    Each :meth:`update` takes one sample; a signal whose ``|z|`` exceeds ``threshold`` for
    ``consecutive`` samples in a row raises an :class:`AnomalyEvent` (returned once; later
    ones are appended to :attr:`events`). With readings at 1 kHz and ``consecutive=3`` a failure
    is flagged 2 ms after the first out-of-band sample.

    Parameters
    ----------
    memory : SkillMemory
    threshold : float, default 5
    consecutive : int, default 3
    """

    def __init__(self, memory: SkillMemory, threshold: float = 5.0, consecutive: int = 3):
        memory._require_fitted()
        self.memory = memory
        self.threshold, self.consecutive = _detector_args(threshold, consecutive)
        self.reset()

    def reset(self) -> None:
        """Forget the run lengths and events (for a new execution)."""
        self._run = np.zeros(self.memory.n_signals, dtype=int)
        self._onset = np.zeros(self.memory.n_signals)
        self._alarm = np.zeros(self.memory.n_signals, dtype=bool)
        self.events: list[AnomalyEvent] = []
        self.z = np.zeros(self.memory.n_signals)

    def update(self, t: float, phase: float, readings) -> AnomalyEvent | None:
        """Check one sample; returns a new :class:`AnomalyEvent` or None.

        Parameters
        ----------
        t : float
            Time of the sample (s).
        phase : float
            The DMP's phase at that time.
        readings : array_like, shape (S,)

        ``t``, ``phase`` and ``readings`` must be finite: InvalidInputError names the one that
        is not (a NaN would give NaN z-scores, which never exceed the threshold).
        """
        if not _finite_number(t):
            raise InvalidInputError(f"t must be a finite number, got {t!r}")
        if not _finite_number(phase):
            raise InvalidInputError(f"phase must be a finite number, got {phase!r}")
        z = self.memory.zscore(phase, readings)
        if z.shape != (self.memory.n_signals,):
            raise InvalidInputError(f"readings must have shape ({self.memory.n_signals},)")
        self.z = z
        out = np.abs(z) > self.threshold
        starting = out & (self._run == 0)
        self._onset[starting] = t
        self._run = np.where(out, self._run + 1, 0)
        self._alarm &= out  # a signal back in its band can alarm again later
        new = (self._run >= self.consecutive) & ~self._alarm
        if not np.any(new):
            return None
        self._alarm |= new
        cols = np.nonzero(new)[0]
        j = int(cols[np.argmax(np.abs(z[cols]))])
        event = AnomalyEvent(
            t=float(t),
            signal=self.memory.signals[j],
            z=float(z[j]),
            phase=float(phase),
            onset=float(self._onset[j]),
        )
        self.events.append(event)
        return event

    @property
    def failed(self) -> bool:
        """True once any event was raised since the last :meth:`reset`."""
        return bool(self.events)


def _phase(phase) -> np.ndarray:
    """Phases as an array, finite and in (0, 1] (InvalidInputError naming the first outside)."""
    x = as_array(phase, "phase")
    bad = (x <= 0) | (x > 1)
    if np.any(bad):
        value = float(x[bad].flat[0])
        raise InvalidInputError(f"phase must lie in (0, 1], got {value!r}")
    return x

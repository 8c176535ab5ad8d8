"""Validation at the boundary: turn user input into clean arrays or raise InvalidInputError."""

from __future__ import annotations

import math
import numbers

import numpy as np

from .errors import InvalidInputError

#: largest magnitude of a number dmpkit accepts in an array (positions, weights, ...): the
#: transformation systems scale by gains of up to 1e6 and by times; from 1e300 on, a rollout
#: of the core formulations stays finite (tests/test_io.py), while at 1e305 it overflowed
#: into NaN without a word
MAX_MAGNITUDE = 1e300


def as_array(value, name: str, *, ndim: int | tuple[int, ...] | None = None) -> np.ndarray:
    """Convert ``value`` to a finite float64 array of numbers at most :data:`MAX_MAGNITUDE` in
    magnitude, naming ``name`` in any error."""
    if isinstance(value, str | bytes):
        raise InvalidInputError(f"{name} must be numeric, got a string")
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biuf":
            kind = "complex" if value.dtype.kind == "c" else f"of dtype {value.dtype}"
            raise InvalidInputError(f"{name} must be real numbers, got an array {kind}")
    elif isinstance(value, list | tuple):
        # numpy's float conversion parses strings ("2" -> 2.0): a list holding text is refused
        try:
            raw = np.asarray(value)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"{name} must be numeric: {exc}") from None
        kind = raw.dtype.kind
        if kind in "USa" or (
            kind == "O" and any(isinstance(v, str | bytes) for v in raw.reshape(-1).tolist())
        ):
            raise InvalidInputError(f"{name} must be numbers, got text in {value!r:.80}")
        if kind == "c":
            raise InvalidInputError(f"{name} must be real numbers, got complex numbers")
        if kind == "O" and any(v is None for v in raw.reshape(-1).tolist()):
            raise InvalidInputError(f"{name} must be numbers, got None in {value!r:.80}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be numeric: {exc}") from None
    if ndim is not None:
        allowed = (ndim,) if isinstance(ndim, int) else ndim
        if arr.ndim not in allowed:
            want = " or ".join(str(a) for a in allowed)
            raise InvalidInputError(f"{name} must have {want} dimension(s), got shape {arr.shape}")
    if not np.all(np.abs(arr) <= MAX_MAGNITUDE):  # also False for NaN
        if not np.all(np.isfinite(arr)):
            raise InvalidInputError(f"{name} contains NaN or infinite values")
        big = float(np.max(np.abs(arr)))
        raise InvalidInputError(
            f"{name} holds a number of magnitude {big:.3g}, more than dmpkit accepts "
            f"({MAX_MAGNITUDE:g}; results would overflow)"
        )
    return arr


def as_vector(value, name: str, length: int) -> np.ndarray:
    """A finite vector of ``length`` numbers; a scalar is accepted when ``length == 1``."""
    arr = as_array(value, name)
    if arr.ndim == 0 and length == 1:
        arr = arr.reshape(1)
    if arr.shape[-1:] != (length,):
        raise InvalidInputError(
            f"{name} must have length {length} (one per dimension), got shape {arr.shape}"
        )
    return arr


def as_point(value, name: str, length: int) -> np.ndarray:
    """One point: a finite vector of exactly shape (``length``,) (a scalar when ``length`` is
    1), no batch of them (a runner steps one state)."""
    arr = as_vector(value, name, length)
    if arr.ndim != 1:
        raise InvalidInputError(
            f"{name} must be one point of shape ({length},), got shape {arr.shape}"
        )
    return arr


def real(value, name: str) -> float:
    """A finite real number (not a bool), at most :data:`MAX_MAGNITUDE` in magnitude."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real | np.floating | np.integer):
        raise InvalidInputError(f"{name} must be a number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v) or abs(v) > MAX_MAGNITUDE:
        raise InvalidInputError(f"{name} must be a finite number, got {v}")
    return v


def positive(value, name: str, *, allow_zero: bool = False) -> float:
    """A finite positive (or non-negative) real number."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real | np.floating | np.integer):
        raise InvalidInputError(f"{name} must be a number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v):
        raise InvalidInputError(f"{name} must be finite, got {v}")
    if v < 0 or (v == 0 and not allow_zero):
        word = "non-negative" if allow_zero else "positive"
        raise InvalidInputError(f"{name} must be {word}, got {v}")
    return v


#: largest gain (alpha, beta, alpha_goal) accepted: beyond it the system's time constants are
#: below 1e-6 of the duration and products of gains overflow long before they matter
MAX_GAIN = 1e6


def gain(value, name: str) -> float:
    """A positive gain of at most :data:`MAX_GAIN`."""
    v = positive(value, name)
    if v > MAX_GAIN:
        raise InvalidInputError(f"{name} must be at most {MAX_GAIN:g}, got {v:.3g}")
    return v


#: times dmpkit accepts, in seconds (durations, sample times, periods)
MIN_SECONDS, MAX_SECONDS = 1e-9, 1e9


def seconds(value, name: str) -> float:
    """A time in seconds within [1e-9, 1e9] (beyond that, squares of it overflow or vanish)."""
    v = positive(value, name)
    if not MIN_SECONDS <= v <= MAX_SECONDS:
        raise InvalidInputError(
            f"{name} must lie between {MIN_SECONDS:g} and {MAX_SECONDS:g} s, got {v:g}"
        )
    return v


#: most samples of a time grid dmpkit builds (a rollout, a resampling): 5e7 samples of y, yd
#: and ydd in 3-D are 3.6 GB; longer movements are stepped with a runner, which keeps nothing
MAX_SAMPLES = 50_000_000


def samples(n: int, what: str) -> int:
    """``n`` samples for ``what`` (a sentence naming the arguments that set it), at most
    :data:`MAX_SAMPLES`: a grid that would not fit in memory is an error, not a MemoryError
    (or the machine swapping) deep inside numpy."""
    if n > MAX_SAMPLES:
        raise InvalidInputError(
            f"{what} gives {n:.3g} samples, more than dmpkit builds at once ({MAX_SAMPLES:.0e}): "
            "choose a larger dt or a shorter time, or step a runner"
        )
    return n


def count(value, name: str, *, minimum: int = 1) -> int:
    """An integer of at least ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InvalidInputError(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if v < minimum:
        raise InvalidInputError(f"{name} must be at least {minimum}, got {v}")
    return v


def choice(value, name: str, options: tuple[str, ...]) -> str:
    if value not in options:
        raise InvalidInputError(
            f"{name} must be one of {', '.join(map(repr, options))}, got {value!r}"
        )
    return value


def weights_like(value, current: np.ndarray, name: str = "weights") -> np.ndarray:
    """A finite copy of ``value`` with the shape of ``current`` (for weight setters)."""
    w = as_array(value, name, ndim=2)
    if w.shape != current.shape:
        raise InvalidInputError(f"{name} must have shape {current.shape}, got {w.shape}")
    return w.copy()

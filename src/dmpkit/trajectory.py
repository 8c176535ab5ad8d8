"""Trajectories: sampled positions with their velocities and accelerations.

A :class:`Trajectory` holds times ``t`` of shape ``(T,)`` and positions ``y`` of shape
``(..., T, D)`` (leading batch dimensions first), with velocities ``yd`` and accelerations
``ydd`` of the same shape. Derivatives that are not given are estimated by local polynomial
regression (a Savitzky-Golay filter generalized to non-uniform sample times), see
:func:`differentiate`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ._checks import as_array, count, real, samples, seconds
from .errors import InvalidInputError

__all__ = ["Trajectory", "as_trajectory_list", "differentiate", "local_cubic"]

_START_ROWS: dict = {}  # window -> (uniform offsets, derivative row) for start velocities


def differentiate(t: np.ndarray, y: np.ndarray, window: int = 5, degree: int = 3):
    """Velocity and acceleration of sampled positions by local polynomial regression.

    For every sample ``k`` a polynomial of ``degree`` in ``t - t[k]`` is fitted by least
    squares to the ``window`` samples centred on ``k`` (shifted inwards at both ends), and
    its first and second derivatives at ``t[k]`` are returned. With ``window = degree + 1``
    it interpolates (no smoothing); larger windows average out measurement noise at the cost
    of rounding sharp features. Works on non-uniform time grids.

    Parameters
    ----------
    t : ndarray, shape (T,)
        Strictly increasing sample times.
    y : ndarray, shape (..., T, D)
        Positions.
    window : int
        Number of samples in each local fit, at least ``degree + 1`` and at most ``T``.
    degree : int
        Degree of the local polynomial (2 or more for an acceleration estimate).

    Returns
    -------
    yd, ydd : ndarray, shape (..., T, D)
    """
    n = t.shape[0]
    degree = min(degree, n - 1)
    window = int(min(max(window, degree + 1), n))
    half = window // 2
    start = np.clip(np.arange(n) - half, 0, n - window)  # (T,)
    idx = start[:, None] + np.arange(window)[None, :]  # (T, W)
    scale = (t[-1] - t[0]) / max(n - 1, 1)
    dt = (t[idx] - t[:, None]) / scale  # (T, W) dimensionless offsets
    offset = np.arange(n) - start  # (T,) position of sample k inside its window
    steps = np.diff(t)
    if np.ptp(steps) <= 1e-9 * steps.mean():
        # uniform grid: the local fit depends only on where k sits in its window
        rep = np.unique(offset, return_index=True)[1]  # one sample per distinct offset
        vander = dt[rep, :, None] ** np.arange(degree + 1)  # (W', W, P)
        pinv = np.linalg.pinv(vander)[np.searchsorted(offset[rep], offset)]  # (T, P, W)
    else:
        vander = dt[..., None] ** np.arange(degree + 1)  # (T, W, P)
        pinv = np.linalg.pinv(vander)  # (T, P, W)
    rows = pinv[:, 1:3, :] if degree >= 2 else pinv[:, 1:2, :]  # derivative rows (T, 2, W)
    ywin = np.moveaxis(y, -2, 0)[idx]  # (T, W, ..., D)
    coef = np.einsum("tpw,tw...->tp...", rows, ywin)  # (T, 2, ..., D)
    yd = np.moveaxis(coef[:, 0], 0, -2) / scale
    if degree >= 2:
        ydd = np.moveaxis(coef[:, 1], 0, -2) * (2.0 / scale**2)
    else:
        ydd = np.zeros_like(yd)
    return yd, ydd


def local_cubic(t: np.ndarray, y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Positions at times ``x`` from the cubic through the four samples around each time.

    For ``x`` in ``[t[k], t[k+1]]`` the interpolant is the cubic through ``t[k-1] .. t[k+2]``
    (the window shifted inwards at both ends; a quadratic when ``T == 3``), evaluated in
    Newton form from divided differences. It reproduces cubics exactly, passes through every
    sample, has error ``O(h^4)`` for smooth movements and works on non-uniform time grids.

    Parameters
    ----------
    t : ndarray, shape (T,)
        Strictly increasing sample times, ``T >= 3``.
    y : ndarray, shape (T, D)
        Positions.
    x : ndarray, shape (Q,)
        Query times in ``[t[0], t[-1]]``.

    Returns
    -------
    ndarray, shape (Q, D)
    """
    n = t.shape[0]
    order = min(4, n)
    start = np.searchsorted(t, x, side="right") - order // 2  # first sample of each window
    start = np.minimum(np.maximum(start, 0), n - order)
    level = y.T.copy()  # (D, T): long contiguous rows for the differences below
    diffs = [level]
    for k in range(1, order):
        level = (level[:, 1:] - level[:, :-1]) / (t[k:] - t[:-k])
        diffs.append(level)
    out = diffs[-1].take(start, axis=1)  # (D, Q), Horner on the Newton form
    for k in range(order - 2, -1, -1):
        out *= x - t[start + k]
        out += diffs[k].take(start, axis=1)
    return out.T


class Trajectory:
    """Sampled movement: times, positions, velocities and accelerations.

    Parameters
    ----------
    t : array_like, shape (T,)
        Strictly increasing sample times in seconds, ``T >= 3``.
    y : array_like, shape (T, D) or (T,) or (..., T, D)
        Positions. A 1-D array is one degree of freedom.
    yd, ydd : array_like, optional, same shape as ``y``
        Velocities and accelerations. Estimated with :func:`differentiate` when absent.
    window : int, optional
        Samples per local fit when derivatives are estimated (default 5, or ``T`` for a
        shorter recording: a local cubic, accurate on clean recordings). Raise it (e.g.
        15-31) for noisy recordings. A window given must lie between 4 (a cubic needs 4
        samples) and ``T``: a larger one would fit one cubic to the whole recording.

    Raises
    ------
    InvalidInputError
        On NaN or infinite values, fewer than 3 samples, times not strictly increasing, or
        arrays whose shapes do not match.
    """

    __slots__ = ("t", "y", "_yd", "_ydd", "_window", "_v0")

    def __init__(self, t, y, yd=None, ydd=None, *, window: int | None = None):
        t = as_array(t, "t", ndim=1)
        y = as_array(y, "y")
        if y.ndim == 1:
            y = y[:, None]
        if y.ndim < 2:
            raise InvalidInputError(f"y must have shape (T, D), got shape {y.shape}")
        if t.shape[0] < 3:
            raise InvalidInputError(f"t must hold at least 3 samples, got {t.shape[0]}")
        if y.shape[-2] != t.shape[0]:
            raise InvalidInputError(
                f"y has {y.shape[-2]} samples along axis -2 but t has {t.shape[0]}"
            )
        if y.shape[-1] < 1:
            raise InvalidInputError("y must have at least one dimension (D >= 1)")
        steps = np.diff(t)
        if np.any(steps <= 0):
            k = int(np.argmax(steps <= 0))
            raise InvalidInputError(
                f"t must be strictly increasing; t[{k + 1}] = {t[k + 1]} follows t[{k}] = {t[k]}"
            )
        if window is None:
            self._window = 5
        else:
            window = count(window, "window", minimum=min(4, t.shape[0]))
            if window > t.shape[0]:
                raise InvalidInputError(
                    f"window must be at most the number of samples ({t.shape[0]}), got {window}"
                )
            self._window = window
        self.t, self.y = t, y
        self._yd = None if yd is None else self._same_shape(yd, "yd", y.shape)
        self._ydd = None if ydd is None else self._same_shape(ydd, "ydd", y.shape)
        self._v0 = None

    @property
    def yd(self) -> np.ndarray:
        """Velocities, shape (..., T, D); estimated on first access when not given."""
        if self._yd is None:
            self._derive()
        return self._yd

    @property
    def ydd(self) -> np.ndarray:
        """Accelerations, shape (..., T, D); estimated on first access when not given."""
        if self._ydd is None:
            self._derive()
        return self._ydd

    def _derive(self):
        yd, ydd = differentiate(self.t, self.y, window=self._window)
        if self._yd is None:
            self._yd = yd
        if self._ydd is None:
            self._ydd = ydd

    @property
    def start_velocity(self) -> np.ndarray:
        """Velocity at the first sample, shape (..., D), estimated from the first window only."""
        if self._yd is not None:
            return self._yd[..., 0, :]
        if self._v0 is not None:
            return self._v0
        w = min(max(self._window, 4), self.n_samples)
        dt = self.t[:w] - self.t[0]
        scale = dt[-1]
        offsets = dt / scale
        uniform = _START_ROWS.get(w)
        if uniform is not None and float(np.max(np.abs(offsets - uniform[0]))) <= 1e-12:
            row = uniform[1]
        else:
            vander = offsets[:, None] ** np.arange(min(3, w - 1) + 1)  # (W, P)
            row = np.linalg.pinv(vander)[1]  # (W,) derivative of the local cubic at t[0]
            if uniform is None and np.allclose(offsets, np.linspace(0, 1, w), rtol=0, atol=1e-12):
                _START_ROWS[w] = (np.linspace(0, 1, w), row)
        self._v0 = np.einsum("w,...wd->...d", row, self.y[..., :w, :]) / scale
        return self._v0

    @staticmethod
    def _same_shape(value, name, shape):
        arr = as_array(value, name)
        if arr.ndim == 1 and len(shape) == 2 and shape[1] == 1:
            arr = arr[:, None]
        if arr.shape != shape:
            raise InvalidInputError(f"{name} must have the shape of y {shape}, got {arr.shape}")
        return arr

    @classmethod
    def _trusted(cls, t, y, yd, ydd) -> Trajectory:
        """Build without validation (for arrays dmpkit computed itself)."""
        self = object.__new__(cls)
        self.t, self.y, self._yd, self._ydd, self._window, self._v0 = t, y, yd, ydd, 5, None
        return self

    # -- properties -------------------------------------------------------------------
    @property
    def n_samples(self) -> int:
        return self.t.shape[0]

    @property
    def n_dims(self) -> int:
        return self.y.shape[-1]

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self.y.shape[:-2]

    @property
    def duration(self) -> float:
        """``t[-1] - t[0]`` in seconds."""
        return float(self.t[-1] - self.t[0])

    @property
    def start(self) -> np.ndarray:
        return self.y[..., 0, :]

    @property
    def goal(self) -> np.ndarray:
        """The last position, taken as the goal of a discrete movement."""
        return self.y[..., -1, :]

    @property
    def sample_time(self) -> float:
        """Mean sample interval in seconds."""
        return self.duration / (self.n_samples - 1)

    @property
    def is_uniform(self) -> bool:
        steps = np.diff(self.t)
        return bool(np.ptp(steps) <= 1e-9 * max(abs(float(steps.mean())), 1e-300))

    @property
    def extent(self) -> float:
        """Largest range of the positions over any dimension (the movement's size)."""
        rows = np.ascontiguousarray(np.swapaxes(self.y, -1, -2))  # reductions along rows: fast
        return float(np.max(rows.max(axis=-1) - rows.min(axis=-1)))

    def __len__(self) -> int:
        return self.n_samples

    def __repr__(self) -> str:
        batch = f", batch={self.batch_shape}" if self.batch_shape else ""
        return (
            f"Trajectory(T={self.n_samples}, D={self.n_dims}{batch}, "
            f"t=[{self.t[0]:.4g}, {self.t[-1]:.4g}])"
        )

    def __getitem__(self, index) -> Trajectory:
        """Index the batch dimensions: ``traj[3]`` is the fourth trajectory of a batch."""
        if not self.batch_shape:
            raise InvalidInputError("only a batch of trajectories can be indexed; use slice_time")
        return Trajectory._trusted(self.t, self.y[index], self.yd[index], self.ydd[index])

    # -- operations -------------------------------------------------------------------
    def slice_time(self, start: float | None = None, stop: float | None = None) -> Trajectory:
        """The samples with ``start <= t <= stop``."""
        lo = -np.inf if start is None else float(start)
        hi = np.inf if stop is None else float(stop)
        keep = (self.t >= lo) & (self.t <= hi)
        if keep.sum() < 3:
            raise InvalidInputError(f"slice [{start}, {stop}] keeps fewer than 3 samples")
        return Trajectory._trusted(
            self.t[keep], self.y[..., keep, :], self.yd[..., keep, :], self.ydd[..., keep, :]
        )

    def resample(self, n_samples: int | None = None, *, dt: float | None = None) -> Trajectory:
        """Resample onto a uniform grid with a cubic spline through the positions.

        Give either ``n_samples`` (default: the current number of samples) or a sample time
        ``dt``. Velocities and accelerations are the spline's derivatives. The grid starts at
        ``t[0]``; with ``dt`` it ends at the last multiple of ``dt`` not after ``t[-1]``.
        """
        from scipy.interpolate import CubicSpline

        if n_samples is not None and dt is not None:
            raise InvalidInputError("give n_samples or dt, not both")
        if dt is not None:
            dt = seconds(dt, "dt")
            n = int(np.floor(self.duration / dt + 1e-9)) + 1
            samples(n, f"resampling {self.duration:g} s at dt={dt:g}")
            t_new = self.t[0] + dt * np.arange(n)
        else:
            n = count(self.n_samples if n_samples is None else n_samples, "n_samples", minimum=3)
            samples(n, f"n_samples={n}")
            t_new = np.linspace(self.t[0], self.t[-1], n)
        if t_new.shape[0] < 3:
            raise InvalidInputError(f"dt={dt} leaves fewer than 3 samples")
        spline = CubicSpline(self.t, self.y, axis=-2)
        return Trajectory._trusted(t_new, spline(t_new), spline(t_new, 1), spline(t_new, 2))

    def shifted(self, t0: float = 0.0) -> Trajectory:
        """The same movement with times shifted so that it starts at ``t0`` (a finite number
        of seconds)."""
        t0 = real(t0, "t0")
        return Trajectory._trusted(self.t - self.t[0] + t0, self.y, self.yd, self.ydd)

    def to_array(self) -> np.ndarray:
        """``(T, 1 + 3 D)`` array of columns t, y, yd, ydd (single trajectories only)."""
        if self.batch_shape:
            raise InvalidInputError("to_array needs a single trajectory, not a batch")
        return np.column_stack([self.t, self.y, self.yd, self.ydd])


def as_trajectory_list(demonstrations, name: str = "demonstrations") -> list[Trajectory]:
    """One :class:`Trajectory` or a sequence of them as a non-empty list of single trajectories.

    Raises :class:`InvalidInputError` naming ``name`` (and the index) for anything else: an empty
    list, an item that is not a Trajectory, a batch of trajectories.
    """
    if isinstance(demonstrations, Trajectory):
        demos = [demonstrations]
    elif isinstance(demonstrations, Sequence) and not isinstance(demonstrations, str | bytes):
        demos = list(demonstrations)
    else:
        raise InvalidInputError(
            f"{name} must be a Trajectory or a list of them, got {type(demonstrations).__name__}"
        )
    if not demos:
        raise InvalidInputError(f"{name} is empty")
    for j, d in enumerate(demos):
        if not isinstance(d, Trajectory):
            raise InvalidInputError(f"{name}[{j}] is a {type(d).__name__}, not a Trajectory")
        if d.batch_shape:
            raise InvalidInputError(f"{name}[{j}] is a batch; pass a list of single trajectories")
    return demos

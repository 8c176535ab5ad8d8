"""The studio's server-side computation: model cache, coupled rollout, compact JSON.

Three things keep a drag in the page under the 30 ms round trip (``bench/studio.py``):

* **Model cache.** Models are cached by the SHA-256 of their canonical JSON text
  (:class:`ModelCache`), so a drag does not rebuild the DMP from its dictionary, and the DMP's
  own cache of rollout maps (one per output grid) is reused across the drags of one model on
  one grid. Fits are cached the same way by the hash of their inputs, so asking for the model
  file right after a fit does not refit. The cache is content-addressed: a key names exactly
  one model, so concurrent clients cannot see each other's models, and the server keeps no
  state a client depends on (a miss only costs the rebuild).
* **Coupled rollout by superposition** (:func:`coupled_rollout`). The transformation system
  is linear in its input, so with coupling terms ``c_k`` (obstacles) held over each step,
  exactly as :class:`~dmpkit.runner.Runner` holds them,

      X_k = X_free(t_k) + d_k,      d_{k+1} = Phi(h) d_k + Gamma_0(h) c_k,      d_0 = 0,

  ``X = [y - g, z]`` per dimension, ``h = dt / tau``, ``Phi = expm(A h)``, ``Gamma_0 =
  int_0^h expm(A s) ds [0, 1]^T`` (exact zero-order hold, not an Euler step), ``X_free`` the
  uncoupled exact rollout (:meth:`DMP.rollout`, one vectorized call) and ``c_k`` the coupling
  terms evaluated at ``(y_k, yd_k)``. This is the runner's coupled step to rounding (tested
  against :meth:`DMP.rollout` with ``couplings=``, which steps a runner), but each step is a
  few float operations plus the coupling terms instead of a runner step, and ``Phi``,
  ``Gamma`` are cached per ``(K, D, h)``. The studio's default adds a corrector (exponential
  Heun, second order; see :func:`coupled_rollout`), which brings the path at the page's
  resolution closer to that of a 1 kHz runner.
* **Compact JSON** (:func:`array_json`): positions are sent with :data:`SIGNIFICANT` (6)
  significant digits (``%.6g``: about 1e-6 of the figure's extent, far below a pixel of the
  640 px figure), times with 6 decimals (1 us), no spaces, formatted in one ``%`` operation.
"""

from __future__ import annotations

import functools
import hashlib
import json
import threading
from collections import OrderedDict

import numpy as np

from ..couplings import Context, Coupling
from ..dynamics import polynomial_input_matrices, transition

__all__ = [
    "ModelCache",
    "coupled_rollout",
    "INTEGRATORS",
    "array_json",
    "curve_json",
    "dumps",
    "decimate",
    "key_of",
    "SIGNIFICANT",
]

#: significant digits of the float arrays the server sends (relative to each array's maximum)
SIGNIFICANT = 6


def key_of(obj) -> str:
    """SHA-256 of the canonical JSON text of ``obj`` (sorted keys, no spaces)."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


class ModelCache:
    """A bounded, thread-safe LRU cache ``key -> value`` (values are never mutated by users)."""

    def __init__(self, size: int = 64):
        self.size = size
        self._items: OrderedDict = OrderedDict()
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def get(self, key, make):
        """The value cached under ``key``, or ``make()`` (then cached)."""
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                self.hits += 1
                return self._items[key]
        value = make()  # outside the lock: a slow fit does not block other clients
        with self._lock:
            self.misses += 1
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return value

    def __len__(self) -> int:
        return len(self._items)


@functools.lru_cache(maxsize=256)
def step_matrices(stiffness: float, damping: float, h: float) -> tuple[float, ...]:
    """``Phi(h)`` (row-major, 4 floats), then ``Gamma_0(h)`` and ``Gamma_1(h)`` (2 floats
    each) of ``[e, z]`` in ``z' = -K e - D z + c``: the responses to an input ``c`` held over
    the step (the runner's) and to a ramp ``c = sigma`` (``sigma`` from 0 to 1 over it)."""
    phi = transition(stiffness, damping, h)
    a2 = np.array([[0.0, 1.0], [-stiffness, -damping]])
    _, gam = polynomial_input_matrices(a2, np.array([0.0, 1.0]), h, 1)
    return (*phi.ravel().tolist(), *gam[:, 0].tolist(), *gam[:, 1].tolist())


def superposable(dmp, couplings) -> bool:
    """True when :func:`coupled_rollout` applies: couplings that only add an acceleration
    (no phase slow-down) on the Ijspeert/Pastor transformation system."""
    if dmp.formulation not in ("pastor", "ijspeert"):
        return False
    return all(
        isinstance(c, Coupling) and type(c).phase_rate is Coupling.phase_rate for c in couplings
    )


#: integrators of :func:`coupled_rollout`
INTEGRATORS = ("heun", "runner")


def coupled_rollout(dmp, start, goal, duration, dt, end_time, couplings, integrator="heun"):
    """Rollout with ``couplings`` on the uniform grid ``0, dt, ..., end_time``: ``(t, y)``.

    By superposition on the exact uncoupled rollout (module notes), the coupling terms ``c``
    entering each step

    * ``"runner"``: held over the step at their value at its start (exact zero-order hold):
      the runner's coupled step, equal to ``dmp.rollout(..., couplings=couplings).y`` to
      rounding; its error against a fine grid is first order in ``dt``;
    * ``"heun"`` (default): linear over the step between ``c_k`` and ``c_{k+1}`` evaluated
      at the zero-order-hold prediction of the next state, then re-evaluated at the
      corrected state (exponential Heun, predictor-corrector with exact linear part:
      ``d_{k+1} = Phi d_k + (Gamma_0 - Gamma_1) c_k + Gamma_1 c*_{k+1}``), second order in
      ``dt`` for two coupling evaluations per step. At the studio's grid (dt = duration/100)
      it is typically 3-10x closer to the path of a 1 kHz runner than ``"runner"``
      (docs/studio.md).

    Couplings that slow the phase, or another formulation, fall back to
    ``dmp.rollout(..., couplings=couplings)``.

    Parameters
    ----------
    dmp : DMP
    start, goal : ndarray, shape (D,)
    duration, dt, end_time : float
        Seconds; the grid is :meth:`DMP.time_grid` ``(duration, dt, end_time)``.
    couplings : sequence of Coupling
    integrator : {"heun", "runner"}

    Returns
    -------
    t : ndarray, shape (T,)
    y : ndarray, shape (T, D)
    """
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    if not couplings or not superposable(dmp, couplings):
        out = dmp.rollout(start, goal, duration, dt, end_time=end_time, couplings=couplings or None)
        return out.t, out.y
    free = dmp.rollout(start, goal, duration, dt, end_time=end_time)
    grid = free.t
    h = float(grid[1] - grid[0]) / duration if grid.size > 1 else 0.0
    m = step_matrices(dmp.stiffness, dmp.damping, h)
    goal = np.array(goal, dtype=float)
    inv_tau, couplings = 1.0 / duration, list(couplings)
    ts = grid.tolist()
    phases = np.exp(-dmp.alpha_phase * grid * inv_tau).tolist()
    array, ndarray = np.array, np.ndarray

    def coupling(k, y, yd):  # total coupling acceleration at sample k (list of D floats)
        ctx = Context(ts[k], phases[k], array(y), array(yd), None, goal, duration)
        acc = None
        for c in couplings:
            a = c.acceleration(ctx)
            if a is not None:
                acc = a if acc is None else acc + a
        if acc is None:
            return zeros
        return acc.tolist() if type(acc) is ndarray else np.asarray(acc, dtype=float).tolist()

    yf, vf = free.y.tolist(), free.yd.tolist()
    zeros = [0.0] * free.y.shape[1]
    if free.y.shape[1] == 2:
        out = _loop_2d(yf, vf, inv_tau, coupling, m, integrator == "heun")
    else:
        out = _loop(yf, vf, inv_tau, coupling, m, integrator == "heun")
    return grid, np.array(out)


def _loop(yf, vf, inv_tau, coupling, m, heun):
    """The superposition loop for any number of dimensions (lists of floats)."""
    p00, p01, p10, p11, a0, b0, a1, b1 = m
    c0, d0 = a0 - a1, b0 - b1  # Gamma_0 - Gamma_1: the part of a linear input from c_k
    dims = range(len(yf[0]))
    e = [0.0 for _ in dims]  # deviation of y from the free rollout
    z = [0.0 for _ in dims]  # deviation of z = tau yd
    out = [yf[0]]
    acc = coupling(0, yf[0], vf[0])
    for k in range(len(yf) - 1):
        y1, v1 = yf[k + 1], vf[k + 1]
        pe = [p00 * e[d] + p01 * z[d] for d in dims]  # free propagation of the deviation
        pz = [p10 * e[d] + p11 * z[d] for d in dims]
        e = [pe[d] + a0 * acc[d] for d in dims]  # zero-order hold (the runner's step)
        z = [pz[d] + b0 * acc[d] for d in dims]
        if heun:
            nxt = coupling(
                k + 1, [y1[d] + e[d] for d in dims], [v1[d] + z[d] * inv_tau for d in dims]
            )
            e = [pe[d] + c0 * acc[d] + a1 * nxt[d] for d in dims]
            z = [pz[d] + d0 * acc[d] + b1 * nxt[d] for d in dims]
        out.append([y1[d] + e[d] for d in dims])
        if k + 2 < len(yf):
            acc = coupling(
                k + 1, [y1[d] + e[d] for d in dims], [v1[d] + z[d] * inv_tau for d in dims]
            )
    return out


def _loop_2d(yf, vf, inv_tau, coupling, m, heun):
    """:func:`_loop` unrolled for two dimensions (the page's case)."""
    p00, p01, p10, p11, a0, b0, a1, b1 = m
    c0, d0 = a0 - a1, b0 - b1
    e0 = e1 = z0 = z1 = 0.0
    out = [yf[0]]
    q0, q1 = coupling(0, yf[0], vf[0])
    last = len(yf) - 2
    for k in range(len(yf) - 1):
        (y0, y1), (v0, v1) = yf[k + 1], vf[k + 1]
        pe0, pz0 = p00 * e0 + p01 * z0, p10 * e0 + p11 * z0
        pe1, pz1 = p00 * e1 + p01 * z1, p10 * e1 + p11 * z1
        e0, z0 = pe0 + a0 * q0, pz0 + b0 * q0
        e1, z1 = pe1 + a0 * q1, pz1 + b0 * q1
        if heun:
            n0, n1 = coupling(k + 1, (y0 + e0, y1 + e1), (v0 + z0 * inv_tau, v1 + z1 * inv_tau))
            e0, z0 = pe0 + c0 * q0 + a1 * n0, pz0 + d0 * q0 + b1 * n0
            e1, z1 = pe1 + c0 * q1 + a1 * n1, pz1 + d0 * q1 + b1 * n1
        out.append((y0 + e0, y1 + e1))
        if k < last:
            q0, q1 = coupling(k + 1, (y0 + e0, y1 + e1), (v0 + z0 * inv_tau, v1 + z1 * inv_tau))
    return out


def array_json(a, *, fixed: bool = False) -> str:
    """JSON text of a float array of shape (T,) or (T, D): each number with
    :data:`SIGNIFICANT` significant digits (``%.6g``), or with 6 decimals (``%.6f``,
    ``fixed``: times in seconds, to 1 us). One ``%`` formatting of the whole array (about
    twice as fast as :func:`json.dumps` of a list). Raises ValueError on NaN or infinity."""
    a = np.asarray(a, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ValueError("array contains NaN or infinite values")
    return _format(a.shape, fixed) % tuple(a.ravel().tolist())


@functools.lru_cache(maxsize=64)
def _format(shape, fixed) -> str:
    one = "%.6f" if fixed else f"%.{SIGNIFICANT}g"
    if len(shape) == 1:
        return "[" + ",".join([one] * shape[0]) + "]"
    row = "[" + ",".join([one] * shape[1]) + "]"
    return "[" + ",".join([row] * shape[0]) + "]"


def curve_json(t, y) -> str:
    """``{"t": [...], "y": [[...], ...]}`` with :func:`array_json` (times to 1 us)."""
    return '{"t":' + array_json(t, fixed=True) + ',"y":' + array_json(y) + "}"


def dumps(obj) -> str:
    """Compact, strict JSON text (no spaces); ValueError on NaN or infinity, which
    :func:`json.dumps` would write as ``NaN``/``Infinity`` and a browser's ``JSON.parse``
    refuses."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


def decimate(n: int, points: int) -> np.ndarray:
    """Indices of at most ``points`` evenly spread samples of ``n``, first and last included."""
    if n <= points:
        return np.arange(n)
    return np.unique(np.round(np.linspace(0, n - 1, points)).astype(int))

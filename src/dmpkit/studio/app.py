"""The studio's JSON API and static page (FastAPI).

Endpoints (all bodies JSON objects, every bad input a 4xx with ``{"detail": message}``, one
message naming the field, also for a bad query parameter; a body key an endpoint does not know
is a 422 naming it):

* ``POST /api/fit``: ``{t, y, n_basis, formulation, method, smoothing, samples, points}``
  with raw, irregular samples (``t`` seconds, ``y`` of shape (T, D), D = 1..3) -> the
  smoothed, resampled demonstration and the fitted rollout at ``points`` (default 200, the
  page's resolution) of its samples, the RMS error over them and the model (as
  :func:`dmpkit.save` writes it).
* ``POST /api/rollout``: ``{model, start, goal, duration, dt, obstacles, goal_change,
  integrator}`` -> the rollout (``obstacles``: ``[{kind: "steering"|"potential", center,
  radius}]``, integrated by :func:`dmpkit.studio.compute.coupled_rollout`; ``goal_change``:
  ``{time, goal}`` switches the goal mid-movement through the runner's goal filter). A result
  that is not finite or leaves the box of :data:`BOX_EXTENTS` extents around the demonstration
  and the requested start and goals is a 422 (``the movement diverged ...``).
* ``POST /api/model``: the fit parameters -> the model JSON text (``dmpkit.load`` reads it).
* ``POST /api/export``: ``{t, y}`` -> CSV.
* ``POST /api/save`` ``{name, model, overwrite}``, ``GET /api/open?name=``, ``GET /api/list``:
  model files in the folder the studio was given; names are ``[A-Za-z0-9_-]{1,64}`` and the
  resolved path must lie inside the folder, so nothing is ever written outside it. An existing
  model file is a 409 unless ``"overwrite": true``; an existing file that is not a dmpkit model
  file (its text does not begin with the format marker ``{"format": "dmpkit...."``, or it does
  not load as a model) is never replaced (422 naming it). ``/api/list`` lists the files that begin with the marker of a DMP
  (``"dmpkit.dmp"``), the only ones the studio opens.
* ``GET /api/config``: ``{library: bool}``; with a library (``--library FILE``):
  ``POST /api/library/save`` ``{name, tags, model}``, ``GET /api/library/list?tag=``,
  ``GET /api/library/open?name=&version=`` through :class:`dmpkit.memory.Library`'s public
  ``add``/``list``/``query``/``get``.

Coordinates are bounded by :data:`MAX_COORD`, bodies nested at most :data:`MAX_DEPTH` deep,
booleans must be JSON booleans, replies are strict JSON (never NaN/Infinity), and an
exception no handler answers is logged and sent as a JSON 500 ``{"detail": "internal
error"}`` without closing the connection (docs/studio.md).

Curves go out as compact JSON, positions with 6 significant digits, times to 1 us
(:mod:`dmpkit.studio.compute`). The server keeps no state a client depends on (the page sends
the model back; parsed models and fits are cached by the hash of their content), so
concurrent clients cannot interfere.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import re
import socket
import threading
from pathlib import Path

import numpy as np
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse, Response

from .. import io as dio
from ..couplings import ObstacleAvoidance, PotentialField
from ..dmp import DMP
from ..errors import DmpkitError, InvalidInputError
from ..trajectory import Trajectory
from . import compute

DEFAULT_PORT = 8765
MAX_BODY = 2 * 2**20  # bytes
MAX_SAMPLES = 20_000
MAX_RESAMPLED = 5_000
MAX_BASIS = 200  # keeps the exact integrator's response table small (see dmpkit.study)
MAX_ROLLOUT_STEPS = 20_000
MAX_OBSTACLES = 20
BOX_EXTENTS = 100  # a rollout leaving start/goal +- this many extents is refused as diverged
FIT_KEYS = ("t", "y", "n_basis", "formulation", "method", "smoothing", "samples", "points")
ROLLOUT_KEYS = (
    "model", "start", "goal", "duration", "dt", "end_time", "obstacles", "goal_change",
    "integrator",
)  # fmt: skip
OBSTACLE_KEYS = ("kind", "center", "radius")
GOAL_CHANGE_KEYS = ("time", "goal")
EXPORT_KEYS = ("t", "y")
SAVE_KEYS = ("name", "model", "overwrite")
LIBRARY_SAVE_KEYS = ("name", "tags", "model")
DRAW_POINTS = 200  # samples of the fitted curve a fit sends back (the page's resolution)
STATIC = Path(__file__).resolve().parent / "static"
_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_LABEL = re.compile(r"^[^\x00-\x1f\x7f]{1,64}$")  # library names and tags: no control characters
MAX_TAGS = 16
MODEL_CACHE = 64  # fitted and parsed models kept (content-addressed, see compute.ModelCache)
MAX_DEPTH = 32  # nesting of a body's arrays and objects (a model is 3 deep)
MAX_COORD = 1e100  # |coordinate| bound: squares and sums of squares stay finite
_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')  # a JSON string literal
_NOT_BRACKET = bytes(b for b in range(256) if b not in b"[]{}")
# how every file dmpkit.save writes begins (modelformat.envelope: "format" is the first key)
_MARKER = re.compile(rb'\A\s*\{\s*"format"\s*:\s*"(dmpkit\.[A-Za-z0-9_.]{1,64})"')
_VERSION = re.compile(r"^[0-9]{1,9}$")
log = logging.getLogger("dmpkit.studio")


class BadRequest(Exception):
    def __init__(self, message: str, status: int = 400):
        super().__init__(message)
        self.status = status


def _reject_constant(name):
    raise BadRequest(f"JSON constant {name} (NaN/Infinity) is not allowed")


def _depth(body: bytes) -> int:
    """Deepest nesting of arrays and objects in the JSON text ``body`` (strings skipped): the
    brackets alone, one cumulative sum, so a 2 MB body costs about a millisecond."""
    if b'"' in body:
        body = _STRING.sub(b'""', body)
    brackets = np.frombuffer(body.translate(None, _NOT_BRACKET), dtype=np.uint8)
    if brackets.size == 0:
        return 0
    # "[" 91 and "{" 123 open, "]" 93 and "}" 125 close
    steps = np.where((brackets == 91) | (brackets == 123), 1, -1)
    return int(np.cumsum(steps).max())


def _known_keys(data: dict, known, where: str = "body") -> None:
    """Refuse the keys of ``data`` that are not in ``known`` (422 naming them): a misspelt or
    unsupported option must not be silently ignored."""
    unknown = [k for k in data if k not in known]
    if unknown:
        names = ", ".join(repr(k if len(k) <= 40 else k[:40] + "...") for k in unknown[:5])
        more = f" and {len(unknown) - 5} more" if len(unknown) > 5 else ""
        s = "s" if len(unknown) > 1 else ""
        raise BadRequest(
            f"{where} has unknown key{s} {names}{more} (known: {', '.join(known)})", 422
        )


async def _json_body(request: Request, known) -> dict:
    """The request's JSON object (size, depth and strictness checked); a key not in ``known``
    is a 422 naming it."""
    length = request.headers.get("content-length")
    if length is not None and length.isdigit() and int(length) > MAX_BODY:
        raise BadRequest(f"request body larger than {MAX_BODY} bytes", 413)
    body = b""
    async for chunk in request.stream():
        body += chunk
        if len(body) > MAX_BODY:
            raise BadRequest(f"request body larger than {MAX_BODY} bytes", 413)
    if _depth(body) > MAX_DEPTH:
        raise BadRequest(f"body is nested deeper than {MAX_DEPTH} levels")
    try:
        data = json.loads(body.decode("utf-8"), parse_constant=_reject_constant)
    except BadRequest:
        raise
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BadRequest(f"body is not valid JSON: {exc}") from None
    except (ValueError, RecursionError) as exc:  # an integer of more than 4300 digits, ...
        raise BadRequest(f"body is not valid JSON: {str(exc)[:120]}") from None
    if not isinstance(data, dict):
        raise BadRequest("body must be a JSON object")
    _known_keys(data, known)
    return data


def _short(v) -> str:
    """``v`` for a message: a huge integer as its first digits and length."""
    text = str(v)
    return text if len(text) <= 24 else f"{text[:8]}... ({len(text)} digits)"


def _number(data, key, default=None, *, lo=-math.inf, hi=math.inf, integer=False):
    v = data.get(key, default)
    if v is None:
        raise BadRequest(f"{key} is required")
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise BadRequest(f"{key} must be a number, got {type(v).__name__}")
    # compared exactly: a JSON integer may be far beyond a float (10**400)
    if (isinstance(v, float) and not math.isfinite(v)) or not (lo <= v <= hi):
        raise BadRequest(f"{key} must lie in [{lo:g}, {hi:g}], got {_short(v)}")
    if integer and isinstance(v, float) and not v.is_integer():
        raise BadRequest(f"{key} must be an integer, got {v}")
    return int(v) if integer else float(v)


def _flag(data, key, default=False) -> bool:
    """A JSON boolean (``true``/``false``); a string such as ``"false"`` is refused."""
    v = data.get(key, default)
    if not isinstance(v, bool):
        raise BadRequest(f"{key} must be true or false, got {type(v).__name__} {_short(v)!r}")
    return v


def _array(data, key, shape_text, *, ndim, max_len=MAX_SAMPLES, dims=None):
    v = data.get(key)
    if v is None:
        raise BadRequest(f"{key} is required")
    if isinstance(v, list) and len(v) > max_len:
        raise BadRequest(f"{key} has {len(v)} entries, at most {max_len} are allowed")
    try:
        a = np.asarray(v, dtype=float)
    except OverflowError:  # a JSON integer beyond a float
        raise BadRequest(f"{key} contains numbers beyond +-{MAX_COORD:g}") from None
    except (TypeError, ValueError):
        raise BadRequest(f"{key} must be a numeric array of shape {shape_text}") from None
    if a.ndim != ndim or (ndim == 2 and not (1 <= a.shape[1] <= 3)):
        raise BadRequest(f"{key} must have shape {shape_text}, got {a.shape}")
    if dims is not None and a.shape[-1] != dims:
        raise BadRequest(f"{key} must have {dims} entries per sample, got {a.shape[-1]}")
    if not np.all(np.isfinite(a)):
        raise BadRequest(f"{key} contains NaN or infinite values")
    if a.size and np.abs(a).max() > MAX_COORD:
        raise BadRequest(f"{key} contains numbers beyond +-{MAX_COORD:g}")
    return a


def _choice(data, key, default, options):
    v = data.get(key, default)
    if v not in options:
        raise BadRequest(f"{key} must be one of {list(options)}, got {v!r}")
    return v


def smooth_resample(t, y, samples: int, smoothing: float | None):
    """Irregular, noisy samples -> uniform grid, Gaussian-smoothed, ends kept.

    The samples are sorted by time (repeated timestamps averaged away by keeping the last),
    interpolated linearly onto ``samples`` uniform times, then smoothed with a Gaussian of
    standard deviation ``smoothing`` seconds (automatic: 1.5 x the median raw interval, the
    pointer's sampling jitter) with the grid extended by odd reflection about each end, which keeps the first and
    last raw sample so the movement's start and goal stay where they were drawn.
    """
    order = np.argsort(t, kind="stable")
    t, y = t[order], y[order]
    keep = np.append(np.diff(t) > 0, True)
    t, y = t[keep], y[keep]
    if t.size < 3:
        raise BadRequest("need at least 3 samples with distinct timestamps")
    t = t - t[0]
    duration = float(t[-1])
    if duration <= 0:
        raise BadRequest("the samples span no time")
    grid = np.linspace(0.0, duration, samples)
    u = np.stack([np.interp(grid, t, y[:, d]) for d in range(y.shape[1])], axis=1)
    if smoothing is None:
        smoothing = 1.5 * float(np.median(np.diff(t)))
    h = duration / (samples - 1)
    width = smoothing / h
    if width > 0.3:
        half = int(min(samples - 2, math.ceil(3 * width)))
        k = np.exp(-0.5 * (np.arange(-half, half + 1) / width) ** 2)
        k /= k.sum()
        # odd reflection about each end keeps the drawn start and goal and the local slope
        left = 2 * u[0] - u[half:0:-1]
        right = 2 * u[-1] - u[-2 : -half - 2 : -1]
        padded = np.concatenate([left, u, right])
        u = np.stack([np.convolve(padded[:, d], k, mode="valid") for d in range(u.shape[1])], 1)
    return Trajectory(grid, u), float(smoothing)


def _fit_inputs(data):
    t = _array(data, "t", "(T,)", ndim=1)
    y = _array(data, "y", "(T, D) with D = 1..3", ndim=2)
    if y.shape[0] != t.shape[0]:
        raise BadRequest(f"t has {t.shape[0]} samples but y has {y.shape[0]}")
    n_basis = _number(data, "n_basis", 30, lo=1, hi=MAX_BASIS, integer=True)
    formulation = _choice(data, "formulation", "pastor", ("pastor", "ijspeert"))
    method = _choice(data, "method", "trajectory", ("trajectory", "ridge", "lwr"))
    samples = _number(data, "samples", 200, lo=10, hi=MAX_RESAMPLED, integer=True)
    points = _number(data, "points", DRAW_POINTS, lo=2, hi=MAX_RESAMPLED, integer=True)
    smoothing = data.get("smoothing")
    if smoothing is not None:
        smoothing = _number(data, "smoothing", lo=0, hi=60)
    return t, y, n_basis, formulation, method, samples, points, smoothing


def _fit(data, cache=None):
    """Validate, smooth, resample and fit: ``(dmp, demo, idx, (t, y) of the fitted curve,
    error, smoothing used)``; cached by the hash of the inputs when ``cache`` is given.

    ``idx``: ``points`` (default :data:`DRAW_POINTS`, the page's resolution) of the
    demonstration's samples, evenly spread, first and last included (all of them when there
    are fewer); the fitted curve is the rollout at those times, and ``error`` the RMS distance
    to the demonstration over them. The reply sends the demonstration at the same samples.
    """
    inputs = _fit_inputs(data)
    if cache is None:
        return _fit_compute(*inputs)
    t, y, *params = inputs
    digest = hashlib.sha256(t.tobytes() + y.tobytes() + repr((y.shape, params)).encode())
    return cache.get(("fit", digest.hexdigest()), lambda: _fit_compute(*inputs))


def _fit_compute(t, y, n_basis, formulation, method, samples, points, smoothing):
    demo, used = smooth_resample(t, y, samples, smoothing)
    if demo.extent <= 0:
        raise BadRequest("the demonstration does not move")
    dmp = DMP(n_basis, formulation, method=method).fit(demo)
    idx = compute.decimate(samples, points)
    out = dmp.rollout(t=demo.t[idx])
    err = float(np.sqrt(np.mean(np.sum((out.y - demo.y[idx]) ** 2, axis=1))))
    return dmp, demo, idx, (out.t, out.y), err, used


def _model(data, cache=None):
    """The DMP of ``data["model"]``; cached by the hash of its canonical JSON when ``cache``
    is given (so a drag does not rebuild it, and its rollout maps are reused)."""
    m = data.get("model")
    if not isinstance(m, dict):
        raise BadRequest("model must be a model object (as /api/fit returns)")
    if cache is not None:
        return cache.get(("model", compute.key_of(m)), lambda: _model({"model": m}))
    try:
        model = dio.loads(json.dumps(m), "model")
    except DmpkitError as exc:
        raise BadRequest(f"model: {exc}") from None
    except (OverflowError, ValueError, TypeError) as exc:  # a field beyond a float, ...
        raise BadRequest(f"model: invalid field ({str(exc)[:120]})") from None
    if not isinstance(model, DMP) or model.n_basis > MAX_BASIS:
        raise BadRequest(f"model must be a Euclidean DMP with at most {MAX_BASIS} basis functions")
    return model


def _obstacles(data, n_dims, extent):
    obs = data.get("obstacles", [])
    if not isinstance(obs, list) or len(obs) > MAX_OBSTACLES:
        raise BadRequest(f"obstacles must be a list of at most {MAX_OBSTACLES} objects")
    couplings = []
    for j, o in enumerate(obs):
        if not isinstance(o, dict):
            raise BadRequest(f"obstacles[{j}] must be an object")
        _known_keys(o, OBSTACLE_KEYS, f"obstacles[{j}]")
        kind = _choice(o, "kind", "steering", ("steering", "potential"))
        c = _array(o, "center", f"({n_dims},)", ndim=1, dims=n_dims)
        r = _number(o, "radius", 0.0, lo=0, hi=1e6)
        if kind == "steering":
            couplings.append(ObstacleAvoidance(c, r, gamma=3000, distance_scale=0.1 * extent))
        else:
            couplings.append(PotentialField(c, r, strength=extent**2))
    return couplings


def _rollout(data, cache=None):
    dmp = _model(data, cache)
    n = dmp.n_dims
    start = _array(data, "start", f"({n},)", ndim=1, dims=n) if "start" in data else dmp.start
    goal = _array(data, "goal", f"({n},)", ndim=1, dims=n) if "goal" in data else dmp.goal
    duration = _number(data, "duration", dmp.duration, lo=1e-3, hi=600)
    dt = _number(data, "dt", duration / 100, lo=1e-4, hi=duration)
    end_time = _number(data, "end_time", 2 * duration, lo=duration, hi=10 * duration)
    if end_time / dt > MAX_ROLLOUT_STEPS:
        raise BadRequest(f"end_time / dt is more than {MAX_ROLLOUT_STEPS} steps")
    couplings = _obstacles(data, n, dmp.extent)
    change = data.get("goal_change")
    integrator = _choice(data, "integrator", "heun", compute.INTEGRATORS)
    if change is None:  # exact; with couplings by superposition (see dmpkit.studio.compute)
        ts, ys = compute.coupled_rollout(
            dmp, start, goal, duration, dt, end_time, couplings, integrator
        )
        return _bounded(ts, ys, dmp, (start, goal))
    if not isinstance(change, dict):
        raise BadRequest("goal_change must be an object {time, goal}")
    _known_keys(change, GOAL_CHANGE_KEYS, "goal_change")
    t_change = _number(change, "time", lo=0, hi=end_time)
    new_goal = _array(change, "goal", f"({n},)", ndim=1, dims=n)
    runner = dmp.runner(start, goal, duration, couplings=couplings)
    ts, ys = [0.0], [np.array(start, dtype=float)]
    steps = int(round(end_time / dt))
    changed = False
    for k in range(steps):
        if not changed and k * dt >= t_change:
            runner.goal, changed = new_goal, True
        s = runner.step(dt)
        ts.append(s.t)
        ys.append(s.y)
    return _bounded(np.array(ts), np.array(ys), dmp, (start, goal, new_goal))


def _bounded(t, y, dmp, points):
    """``(t, y)`` if the movement is finite and stays in the box of :data:`BOX_EXTENTS`
    extents around the demonstration (its start and goal) and the requested ``points``
    (start, goals); else a 422 saying it diverged.

    The box is ``[min(P) - m, max(P) + m]`` per dimension, ``P`` the demonstration's start and
    goal and ``points``, ``m = BOX_EXTENTS * max(extent, largest range of P)``: a movement a
    hundred times its own size away from everything it was asked to do is a numerical
    failure (a potential field over the start pushed a rollout of extent 2 to (-29, 833)),
    not an answer to draw.
    """
    if not np.all(np.isfinite(y)):
        raise BadRequest("the movement diverged (NaN or infinite positions)", 422)
    p = np.array([dmp.start, dmp.goal, *points], dtype=float)
    lo, hi = p.min(axis=0), p.max(axis=0)
    scale = max(float(dmp.extent), float(np.max(hi - lo)))
    if scale > 0:
        margin = BOX_EXTENTS * scale
        outside = np.any((y < lo - margin) | (y > hi + margin), axis=1)
        if outside.any():
            k = int(np.argmax(outside))
            far = float(np.max(np.maximum(lo - y[k], y[k] - hi)))
            raise BadRequest(
                f"the movement diverged: at t = {t[k]:.3g} s it is {far:.3g} away from its "
                f"start and goal, more than {BOX_EXTENTS} times the movement's size "
                f"({scale:.3g}); an obstacle over the start or the goal? Move or shrink it",
                422,
            )
    return t, y


_NOT_FINITE = "the fit is not finite (coordinates too large?)"


def _curve(t, y) -> str:
    """``{"t", "y"}`` as compact JSON (6 significant digits, times to 1 us; see compute)."""
    try:
        return compute.curve_json(t, y)
    except ValueError:
        raise BadRequest("the movement diverged (NaN or infinite positions)", 422) from None


def _tags(value) -> list[str]:
    if value is None:
        return []
    if isinstance(value, str):
        value = [v.strip() for v in value.split(",") if v.strip()]
    if not isinstance(value, list) or len(value) > MAX_TAGS:
        raise BadRequest(f"tags must be a list of at most {MAX_TAGS} strings")
    for tag in value:
        if not isinstance(tag, str) or not _LABEL.match(tag):
            raise BadRequest(
                f"tags must be 1-64 printable characters each, got {_short(repr(tag))}"
            )
    return value


def _entry_json(entry) -> dict:
    return {
        "name": entry.name,
        "version": entry.version,
        "kind": getattr(entry, "kind", None),
        "tags": list(getattr(entry, "tags", ())),
        "created": getattr(entry, "created", None),
    }


def _drawable(model, name) -> None:
    """Refuse (422, naming its kind) a model the page cannot draw and roll out."""
    if not isinstance(model, DMP) or model.n_basis > MAX_BASIS:
        raise BadRequest(
            f"{name!r} is a {type(model).__name__}: the studio opens Euclidean DMPs with at "
            f"most {MAX_BASIS} basis functions",
            422,
        )


def _model_format(path: Path) -> str | None:
    """The format name a file begins with (``{"format": "dmpkit.dmp"``, as every file
    :func:`dmpkit.save` writes), or None: not a regular file, unreadable, or anything else (the
    user's own data). Reads the first 256 bytes only; a FIFO or a folder is never opened."""
    try:
        if not path.is_file():
            return None
        with path.open("rb") as f:
            head = f.read(256)
    except OSError:
        return None
    m = _MARKER.match(head)
    return m.group(1).decode() if m else None


def _replaceable(path: Path) -> bool:
    """Whether save may replace ``path``: a file that begins with the format marker
    (:func:`_model_format`) and loads as a dmpkit model (:func:`dmpkit.load`). A file that only
    begins like one (``{"format": "dmpkit.x"} my notes``) is the user's: never replaced."""
    if _model_format(path) is None:
        return False
    try:
        dio.load(path)
    except (DmpkitError, OSError, ValueError):
        return False
    return True


def _validation_message(errors) -> str:
    """FastAPI's list of validation errors -> one message naming the field."""
    if not errors:
        return "invalid request"
    e = errors[0]
    loc = [str(p) for p in e.get("loc", ()) if p not in ("query", "body", "path", "header")]
    text = f"{'.'.join(loc) or 'request'}: {e.get('msg', 'invalid value')}"
    if "input" in e and not isinstance(e["input"], dict | list):
        text += f", got {_short(repr(e['input']))}"
    if len(errors) > 1:
        text += f" (and {len(errors) - 1} more)"
    return text


class _LastResort:
    """ASGI middleware: an exception no handler turned into a reply (a bug, never a bad body,
    which is always a 4xx) is logged with its traceback and answered with a JSON 500
    ``{"detail": "internal error"}``; the connection stays open (uvicorn closes a keep-alive
    connection on an exception that reaches it)."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        started = False

        async def send_(message):
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, receive, send_)
        except Exception:
            log.exception("studio: %s %s failed", scope.get("method"), scope.get("path"))
            if started:  # too late for a reply of our own
                raise
            reply = JSONResponse({"detail": "internal error"}, status_code=500)
            await reply(scope, receive, send)


def create_app(folder=".", *, library=None) -> FastAPI:
    """The studio app.

    Parameters
    ----------
    folder : path, default "." (the current directory)
        Saved model files go into this folder (created if absent), never elsewhere
        (``/api/save``, ``/api/open``, ``/api/list``); a file in it that is not a dmpkit model
        file is never replaced, nor listed. An existing file (or a path through one) is an
        InvalidInputError saying so.
    library : path, optional
        A motion library file (:class:`dmpkit.memory.Library`, created if absent) for
        ``/api/library/save``, ``/api/library/list`` and ``/api/library/open``; the page then
        saves into and opens from it. Without it those endpoints answer 404.
    """
    root = Path(folder).resolve()
    for p in (root, *root.parents):  # "folder" or one above it may be an existing file
        if p.exists():
            if not p.is_dir():
                what = "is a file, not a folder" if p == root else f"is in {str(p)!r}, a file"
                raise InvalidInputError(
                    f"folder {str(folder)!r} {what}: pass a folder for the saved models"
                )
            break
    root.mkdir(parents=True, exist_ok=True)
    lib = None
    if library is not None:
        from ..memory import Library

        lib = Library(library)
    lib_lock = threading.Lock()  # one SQLite connection, used from the thread pool
    cache = compute.ModelCache(MODEL_CACHE)
    app = FastAPI(title="dmpkit studio", docs_url=None, redoc_url=None, openapi_url=None)
    app.state.cache = cache
    app.state.library = lib
    app.add_middleware(_LastResort)

    @app.exception_handler(BadRequest)
    async def _bad(request, exc: BadRequest):
        return JSONResponse({"detail": str(exc)}, status_code=exc.status)

    @app.exception_handler(DmpkitError)
    async def _dmpkit(request, exc: DmpkitError):
        return JSONResponse({"detail": str(exc)}, status_code=422)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request, exc: RequestValidationError):
        # FastAPI's own reply is a list of error objects; ours is one message, as everywhere
        return JSONResponse({"detail": _validation_message(exc.errors())}, status_code=400)

    def path_of(name) -> Path:
        if not isinstance(name, str) or not _NAME.match(name):
            raise BadRequest("name must be 1-64 letters, digits, '_' or '-'")
        p = (root / f"{name}.json").resolve()
        if p.parent != root:
            raise BadRequest("name leaves the studio folder")
        return p

    def need_library():
        if lib is None:
            raise BadRequest("the studio was started without --library FILE", 404)
        return lib

    @app.get("/")
    def index():
        return FileResponse(STATIC / "index.html", media_type="text/html")

    @app.get("/studio.js")
    def script():
        return FileResponse(STATIC / "studio.js", media_type="text/javascript")

    @app.get("/api/config")
    def config():
        return {"library": lib is not None}

    @app.post("/api/fit")
    async def fit(request: Request):
        dmp, demo, idx, (t, y), err, used = _fit(await _json_body(request, FIT_KEYS), cache)
        try:  # strict JSON: a non-finite number would make the page's JSON.parse fail
            rest = compute.dumps({"error": err, "smoothing": used, "model": dmp.to_dict()})
        except ValueError:
            raise BadRequest(_NOT_FINITE, 422) from None
        text = (
            '{"demo":'
            + _curve(demo.t[idx], demo.y[idx])
            + ',"rollout":'
            + _curve(t, y)
            + ","
            + rest[1:]
        )
        return Response(text, media_type="application/json")

    @app.post("/api/rollout")
    async def rollout(request: Request):
        t, y = _rollout(await _json_body(request, ROLLOUT_KEYS), cache)
        return Response(_curve(t, y), media_type="application/json")

    @app.post("/api/model")
    async def model(request: Request):
        dmp = _fit(await _json_body(request, FIT_KEYS), cache)[0]
        try:
            compute.dumps(dmp.to_dict())  # strict JSON check (dio.dumps writes the file text)
        except ValueError:
            raise BadRequest(_NOT_FINITE, 422) from None
        return Response(dio.dumps(dmp), media_type="application/json")

    @app.post("/api/export")
    async def export(request: Request):
        data = await _json_body(request, EXPORT_KEYS)
        t = _array(data, "t", "(T,)", ndim=1)
        y = _array(data, "y", "(T, D) with D = 1..3", ndim=2)
        if y.shape[0] != t.shape[0]:
            raise BadRequest(f"t has {t.shape[0]} samples but y has {y.shape[0]}")
        head = "t," + ",".join(f"y{d}" for d in range(y.shape[1]))
        rows = [head] + [
            ",".join(f"{v:.9g}" for v in (ti, *yi)) for ti, yi in zip(t, y, strict=True)
        ]
        return PlainTextResponse("\n".join(rows) + "\n", media_type="text/csv")

    @app.post("/api/save")
    async def save(request: Request):
        data = await _json_body(request, SAVE_KEYS)
        path = path_of(data.get("name"))
        dmp = _model(data)
        overwrite = _flag(data, "overwrite")
        exists = f'{path.name} exists in the studio folder; send "overwrite": true to replace it'
        # no await from the check to the write: no other request of this event loop runs between
        if path.exists() or path.is_symlink():
            if not _replaceable(path):  # the user's own file: never replaced
                raise BadRequest(
                    f"{path.name} exists in the studio folder and is not a dmpkit model "
                    f"file: it is never replaced; choose another name",
                    422,
                )
            if not overwrite:
                raise BadRequest(exists, 409)
        try:
            dio.save(dmp, path, overwrite=overwrite)
        except InvalidInputError:  # created by someone else since the check above
            raise BadRequest(exists, 409) from None
        return {"saved": path.name}

    @app.get("/api/open")
    def open_(name: str = ""):
        path = path_of(name)
        if not path.is_file():
            raise BadRequest(f"no model named {name!r}", 404)
        try:
            model = dio.load(path)
        except DmpkitError as exc:
            raise BadRequest(f"{name}: {exc}", 422) from None
        _drawable(model, name)
        return model.to_dict()

    @app.get("/api/list")
    def list_():
        # only what /api/open opens: files beginning with the marker of a DMP (cheap: the
        # first bytes), inside the folder (a symlink out of it is skipped)
        return {
            "models": sorted(
                p.stem
                for p in root.glob("*.json")
                if _NAME.match(p.stem)
                and _model_format(p) == "dmpkit.dmp"
                and p.resolve().parent == root
            )
        }

    @app.post("/api/library/save")
    async def library_save(request: Request):
        data = await _json_body(request, LIBRARY_SAVE_KEYS)
        store = need_library()
        name = data.get("name")
        if not isinstance(name, str) or not _LABEL.match(name):
            raise BadRequest("name must be 1-64 printable characters")
        tags = _tags(data.get("tags"))
        dmp = _model(data)
        with lib_lock:
            entry = store.add(name, dmp, tags=tags, source="dmpkit studio")
        return _entry_json(entry)

    @app.get("/api/library/list")
    def library_list(tag: str = ""):
        store = need_library()
        with lib_lock:
            entries = store.query(tag=tag) if tag else store.list()
        return {"entries": [_entry_json(e) for e in entries]}

    @app.get("/api/library/open")
    def library_open(name: str = "", version: str | None = None):
        store = need_library()
        if not _LABEL.match(name):
            raise BadRequest("name must be 1-64 printable characters")
        if version is not None:
            if not _VERSION.match(version) or int(version) < 1:
                raise BadRequest(f"version must be a positive integer, got {_short(repr(version))}")
            version = int(version)
        try:
            with lib_lock:
                model = store.get(name, version)
        except KeyError:
            which = name if version is None else f"{name}@{version}"
            raise BadRequest(f"the library has no entry {which!r}", 404) from None
        _drawable(model, name)
        return model.to_dict()

    return app


def listening_socket() -> socket.socket:
    """A TCP socket for the server, with ``TCP_NODELAY`` (inherited by accepted connections).

    Made with ``proto=IPPROTO_TCP``: asyncio sets ``TCP_NODELAY`` on a connection only when
    its socket says it is TCP, and a socket made with ``proto=0`` left Nagle's algorithm on,
    so a response written as headers + body waited for the client's delayed ACK (40 ms on
    Linux) on every request after the first of a keep-alive connection.
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    # SO_REUSEADDR allows a restart over TIME_WAIT; Linux still refuses a port someone listens on
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def serve(folder=".", *, host: str = "127.0.0.1", port: int = DEFAULT_PORT, library=None) -> None:
    """Run the studio until interrupted; a port in use fails at once with a clear message.

    ``folder`` and ``library`` as in :func:`create_app`.
    """
    import uvicorn

    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise InvalidInputError(f"port must be an integer in 0..65535, got {port!r}")
    app = create_app(folder, library=library)  # a bad library file fails before listening
    sock = listening_socket()
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise OSError(
            f"cannot listen on {host}:{port} ({exc.strerror}): is another studio running? "
            f"Pass --port to use another port"
        ) from None
    sock.listen(128)
    where = f"library {Path(library).resolve()}" if library else f"folder {Path(folder).resolve()}"
    print(f"dmpkit studio on http://{host}:{sock.getsockname()[1]}/ ({where})")
    config = uvicorn.Config(app, log_level="warning")
    uvicorn.Server(config).run(sockets=[sock])

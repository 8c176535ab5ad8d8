"""The model file format: JSON envelope, version, strict field checks and the kind registry.

A model file is one JSON object (no pickle: nothing is executed on load)::

    {"format": "dmpkit.dmp", "version": 1, ...fields of that kind...}

``format`` names the kind of model. Each model class owns its ``to_dict`` / ``from_dict`` and
registers its kind here with :func:`register`; :func:`from_dict` (and so ``dmpkit.load``)
dispatches on ``format``. This module sits at the bottom of the package: it imports only
:mod:`dmpkit.errors`, so every model module can import it and it never imports a model.

Floats are written with ``repr`` precision by :func:`dumps`, so a save/load round trip is
exact and a loaded model saves to the same bytes. The field checks raise
:class:`~dmpkit.errors.ModelFormatError` naming the field and what is wrong with it; a
loader uses them for every value it reads, so a malformed file never yields a model that
produces NaN later.
"""

from __future__ import annotations

import functools
import importlib
import json
import math
import numbers

import numpy as np

from .errors import InvalidInputError, ModelFormatError

__all__ = [
    "VERSION",
    "register",
    "kinds",
    "envelope",
    "check_envelope",
    "from_dict",
    "dumps",
    "loads",
    "field",
    "number",
    "count",
    "string",
    "array",
    "construct",
    "ModelFormatError",
]

VERSION = 1

_KINDS: dict[str, type] = {}


def register(kind: str):
    """Class decorator: files whose ``format`` is ``kind`` are loaded by ``cls.from_dict``.

    The class gets ``model_format = kind`` (for its ``to_dict``). A kind is registered once.
    Its ``from_dict`` is made strict about unknown fields: a field the model does not write
    again (``to_dict``) is one it did not read, a typo or a field of another kind, and is a
    ModelFormatError naming it (:func:`unknown_fields`).
    """

    def decorate(cls):
        if kind in _KINDS and _KINDS[kind] is not cls:
            raise ValueError(f"model format {kind!r} is already registered by {_KINDS[kind]}")
        original = cls.__dict__.get("from_dict")
        if not isinstance(original, classmethod):
            raise TypeError(f"{cls.__name__} has no from_dict classmethod")
        read = original.__func__

        @functools.wraps(read)
        def from_dict(klass, data, *args, **kwargs):
            model = read(klass, data, *args, **kwargs)
            if isinstance(data, dict) and isinstance(model, cls):
                unknown = unknown_fields(data, model.to_dict())
                if unknown:
                    raise ModelFormatError(
                        f"model of format {kind!r} holds the unknown field {unknown[0]!r}"
                        + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else "")
                    )
            return model

        cls.from_dict = classmethod(from_dict)
        _KINDS[kind] = cls
        cls.model_format = kind
        return cls

    return decorate


def unknown_fields(data: dict, written: dict, prefix: str = "") -> list[str]:
    """The keys of ``data`` (recursively through objects) that ``written`` lacks, as dotted
    paths: what a model read from ``data`` but would not write again was not read."""
    found = []
    for key, value in data.items():
        if key not in written:
            found.append(prefix + str(key))
        elif isinstance(value, dict) and isinstance(written[key], dict):
            found += unknown_fields(value, written[key], f"{prefix}{key}.")
    return found


def kinds() -> tuple[str, ...]:
    """The registered model formats, sorted."""
    return tuple(sorted(_KINDS))


def envelope(kind: str, fields: dict) -> dict:
    """``{"format": kind, "version": VERSION, **fields}`` (this key order is the file's)."""
    return {"format": kind, "version": VERSION, **fields}


def check_envelope(data, kind: str) -> None:
    """``data`` must be an object of format ``kind`` and of our version."""
    got = field(data, "format", "model")
    if got != kind:
        raise ModelFormatError(f"model format {got!r} is not {kind!r}")
    version = field(data, "version", "model")
    if isinstance(version, bool) or version != VERSION:
        raise ModelFormatError(
            f"model format version {version!r} is not supported (expected {VERSION})"
        )


# kinds of subpackages register when their package is imported: a file of such a kind imports
# it by name on first need (a registry lookup, not a dependency of this module)
_PLUGIN_PACKAGES = ("dmpkit.learning",)


def from_dict(data):
    """Rebuild a model of any registered kind from its ``to_dict`` output (the kinds of
    ``dmpkit.learning`` are registered on first need)."""
    kind = field(data, "format", "model")
    if isinstance(kind, str) and kind not in _KINDS:
        for package in _PLUGIN_PACKAGES:
            if kind.startswith(package + "."):
                try:
                    importlib.import_module(package)
                except ImportError as exc:  # the package's extra is not installed
                    raise ModelFormatError(f"model format {kind!r} needs {exc}") from None
    cls = _KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        known = ", ".join(repr(k) for k in kinds())
        raise ModelFormatError(f"model format {kind!r} is not one of {known}")
    return cls.from_dict(data)


def dumps(model) -> str:
    """The file text of ``model``: its ``to_dict`` as indented JSON and a final newline."""
    return json.dumps(model.to_dict(), indent=1) + "\n"


def loads(text: str, source: str = "the model"):
    """Parse file text written by :func:`dumps` and rebuild the model (any registered kind)."""
    return from_dict(parse(text, source))


def parse(text: str, source: str = "the model"):
    """The JSON document of a model's text, strictly: no NaN or Infinity, every failure a
    ModelFormatError naming ``source``."""
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise ModelFormatError(f"{source} is not valid JSON: {exc}") from None
    except ValueError as exc:  # an integer of more than 4300 digits (Python's limit)
        raise ModelFormatError(f"{source} holds a number that cannot be read: {exc}") from None
    except RecursionError:
        raise ModelFormatError(f"{source} is nested too deeply") from None


def _reject_constant(name):
    raise ModelFormatError(f"the model holds {name}, which is not a finite number")


# -- strict field checks -----------------------------------------------------------------


def field(data, key: str, where: str):
    """``data[key]``; ``data`` must be an object holding ``key``."""
    if not isinstance(data, dict):
        raise ModelFormatError(f"{where} must be an object, got {type(data).__name__}")
    if key not in data:
        raise ModelFormatError(f"{where} lacks the field {key!r}")
    return data[key]


#: largest magnitude of a number in a model file: the same limit as for arrays passed to dmpkit
#: (``_checks.MAX_MAGNITUDE``), so that a file cannot hold what the API refuses
MAX_MAGNITUDE = 1e300


def number(value, name: str, kind: str = "any") -> float:
    """A finite real (not a bool). ``kind``: ``"pos"``, ``"nonneg"``, ``"time"`` (1e-9..1e9 s)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ModelFormatError(f"{name} must be a number, got {type(value).__name__}")
    try:
        v = float(value)
    except OverflowError:  # a JSON integer beyond the float range (10**400)
        raise ModelFormatError(
            f"{name} must be finite, got an integer too large for a float"
        ) from None
    if not math.isfinite(v):
        raise ModelFormatError(f"{name} must be finite, got {value!r}")
    if abs(v) > MAX_MAGNITUDE:
        raise ModelFormatError(f"{name} must be at most {MAX_MAGNITUDE:g} in magnitude, got {v:g}")
    if kind == "time" and not 1e-9 <= v <= 1e9:
        raise ModelFormatError(f"{name} must lie between 1e-9 and 1e9 s, got {v!r}")
    if kind == "pos" and v <= 0:
        raise ModelFormatError(f"{name} must be positive, got {v}")
    if kind == "nonneg" and v < 0:
        raise ModelFormatError(f"{name} must be non-negative, got {v}")
    return v


def count(value, name: str, high: int) -> int:
    """An integer in ``[1, high]`` (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= high:
        raise ModelFormatError(f"{name} must be an integer in [1, {high}], got {value!r}")
    return value


def string(value, name: str) -> str:
    """A string."""
    if not isinstance(value, str):
        raise ModelFormatError(f"{name} must be a string, got {type(value).__name__}")
    return value


def array(value, name: str, shape: tuple) -> np.ndarray:
    """Nested lists of finite numbers of exactly ``shape`` (each at most
    :data:`MAX_MAGNITUDE` in magnitude), as a float array."""
    if not isinstance(value, list):
        raise ModelFormatError(f"{name} must be a list, got {type(value).__name__}")

    def check(v, depth):
        if depth == len(shape):
            if isinstance(v, bool) or not isinstance(v, numbers.Real):
                raise ModelFormatError(f"{name} holds a non-number: {v!r}")
            return
        if not isinstance(v, list) or len(v) != shape[depth]:
            raise ModelFormatError(f"{name} must have shape {shape}")
        for item in v:
            check(item, depth + 1)

    check(value, 0)
    try:
        arr = np.array(value, dtype=float).reshape(shape)
    except OverflowError:  # a JSON integer beyond the float range
        raise ModelFormatError(f"{name} contains a number too large for a float") from None
    if not np.all(np.isfinite(arr)):
        raise ModelFormatError(f"{name} contains NaN or infinite values")
    if arr.size and float(np.max(np.abs(arr))) > MAX_MAGNITUDE:
        raise ModelFormatError(
            f"{name} holds a number of magnitude {float(np.max(np.abs(arr))):.3g}, more than "
            f"dmpkit accepts ({MAX_MAGNITUDE:g})"
        )
    return arr


def construct(factory, *args, **kwargs):
    """``factory(*args, **kwargs)``, its InvalidInputError reported as a ModelFormatError."""
    try:
        return factory(*args, **kwargs)
    except InvalidInputError as exc:
        raise ModelFormatError(f"invalid hyperparameters: {exc}") from None

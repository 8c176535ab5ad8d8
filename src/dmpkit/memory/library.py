"""A motion library in one SQLite file (seed 000, section 3.1; Pastor et al. 2013).

Learned primitives, of any model kind dmpkit saves, are kept with their metadata (name, tags,
the object or frame they apply to, creation time, source, version) and their associative skill
memories (:class:`~dmpkit.memory.skill.SkillMemory`). The file is an ordinary SQLite database
opened through the standard library's :mod:`sqlite3`:

* write-ahead logging (``journal_mode=WAL``) so that readers never block a writer;
* every change is one ``BEGIN IMMEDIATE`` transaction, with a busy timeout and a bounded number
  of retries when another process holds the write lock, so concurrent writers lose nothing;
  :meth:`Library.add_many` (or :meth:`Library.transaction`) stores many models in one;
* each model is stored as a compact *record* of its ``to_dict()`` document (schema 3): the
  document's structure as compact JSON with every float taken out (``body``), and the floats,
  in the order the body lists them, as one BLOB of little-endian float64 (``arrays``); with
  their SHA-256, so a truncated or hand-edited row is detected on load and reported by name
  (:class:`~dmpkit.errors.ModelFormatError`) while every other entry loads. Floats round-trip
  bit for bit, so :meth:`Library.export` writes exactly the bytes :func:`dmpkit.io.save`
  writes (``json.dumps(model.to_dict(), indent=1)``), which the library never computes on
  :meth:`Library.add`;
* the schema is versioned (table ``schema_version``) and older files are migrated on open by
  the functions in :data:`MIGRATIONS`, in one transaction and after a backup copy of the file
  (``<file>.schema<N>.bak``); a file that is not a dmpkit library (another SQLite database, a
  text file, a newer schema) is refused and left untouched.

Example
-------
>>> lib = Library("motions.db")                                   # doctest: +SKIP
>>> lib.add("reach", dmp, tags=["reach", "table"], object="cup")   # doctest: +SKIP
>>> lib.add_many([("a", dmp_a), ("b", dmp_b, {"tags": ["x"]})])   # doctest: +SKIP
>>> lib.get("reach").rollout(goal=[0.4, 0.1])                     # doctest: +SKIP
>>> [e.name for e in lib.query(tag="table")]                       # doctest: +SKIP
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import itertools
import json
import math
import os
import random
import re
import sqlite3
import struct
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path

from .. import modelformat as mf
from .._atomic import stage_text
from ..errors import DmpkitError, DmpkitWarning, InvalidInputError, ModelFormatError

__all__ = [
    "Library",
    "Entry",
    "LoadReport",
    "LibraryBusyError",
    "APPLICATION",
    "SCHEMA_VERSION",
    "MIGRATIONS",
    "EXPORT_FORMAT",
]

#: value of the ``application`` key in the ``dmpkit_library`` table
APPLICATION = "dmpkit.library"
#: schema this module writes; older files are migrated on open
SCHEMA_VERSION = 3
#: format name of the manifest written by :meth:`Library.export`
EXPORT_FORMAT = "dmpkit.library_export"
#: SQLite's ``PRAGMA application_id`` for dmpkit libraries ("DMPK")
APPLICATION_ID = 0x444D504B

_SQLITE_MAGIC = b"SQLite format 3\x00"


class LibraryBusyError(DmpkitError, TimeoutError):
    """Another process's transaction kept the library file locked for longer than this
    :class:`Library` waits (its ``timeout`` for each of ``retries + 1`` attempts).

    Nothing was written; the message names the file, how long was waited, and what to do
    (let the other writer finish, or open the library with a larger ``timeout=`` or
    ``retries=``; the command line's ``--timeout`` / ``--retries``).
    """


def _busy(exc) -> bool:
    """True if ``exc`` is SQLite's "database is locked" / "busy" (another connection holds
    the lock), the one :class:`sqlite3.OperationalError` that waiting can cure."""
    if not isinstance(exc, sqlite3.OperationalError):
        return False
    msg = str(exc).lower()
    return "locked" in msg or "busy" in msg


#: the two ways a model row is stored (column ``codec``)
RECORD, TEXT = "record", "text"


# -- model <-> stored record: the one place that knows how dmpkit serializes models -----------
#
# A record is the model's ``to_dict()`` document split in two:
#
# * ``body``: compact JSON ``{"dtype": "<f8", "floats": [[path, shape], ...], "doc": doc}``
#   where ``doc`` is the document with ``null`` in place of every float and of every
#   non-empty, rectangular (nested) list of floats, and ``floats`` gives the path of each
#   (keys and list indices from the root) and its shape (``[]`` for a scalar);
# * ``arrays``: those floats, in the order of ``floats`` and C order within each, as
#   little-endian IEEE float64 (``struct`` ``'<d'``).
#
# The body depends only on the document's structure (keys, strings, integers, shapes), never on
# a float value, so all models of one kind and size share one body: it is built once per
# structure and cached with a matcher compiled from the structure, and adding a model costs
# one match of its document, one struct.pack and a SHA-256, instead of formatting every float
# as decimal text (what makes json.dumps slow).
# Float64 bytes round-trip exactly (NaN, infinities and -0.0 included), and integers, strings
# and the key order are kept by the JSON body, so the rebuilt document is equal to the one
# stored and json.dumps of it gives the save-format text byte for byte. A document the record
# cannot describe (a non-string key, an unusual type) is stored as its text (codec "text").
class _Fallback(Exception):
    pass


_FLOAT_ONLY = {float}
_LIST_ONLY = {list}
_BODIES: dict = {}  # structure signature -> body text
_PLANS: dict = {}  # body text -> (decoding plan, number of floats)
_STRUCTS: dict = {}  # n -> struct.Struct("<nd")
_BODY_HASHES: dict = {}  # body text -> SHA-256 state after hashing it


def _float_struct(n: int) -> struct.Struct:
    s = _STRUCTS.get(n)
    if s is None:
        if len(_STRUCTS) >= 256:
            _STRUCTS.clear()
        s = _STRUCTS[n] = struct.Struct(f"<{n}d")
    return s


def _structure(o, values: list):
    """The structure of document ``o`` as a hashable signature; appends its floats to
    ``values`` in document order. Raises _Fallback for what a record cannot describe.

    Signatures: ``"f"`` a float; ``("a", n[, m])`` a row (matrix) of floats; ``("d", key1,
    sig1, key2, sig2, ...)`` an object; ``("l", sig1, ...)`` a list; ``("s", text)``,
    ``("i", n)``, True, False, None. Leaves of objects are handled inline (no call per leaf).
    """
    t = type(o)
    if t is dict:
        items = ["d"]
        for k, v in o.items():
            if type(k) is not str:
                raise _Fallback
            tv = type(v)
            if tv is float:
                values.append(v)
                items += (k, "f")
            elif tv is str:
                items += (k, ("s", v))
            elif tv is int:
                items += (k, ("i", v))
            else:
                items += (k, _structure(v, values))
        return tuple(items)
    if t is list or t is tuple:
        if o:
            kinds = set(map(type, o))
            if kinds == _FLOAT_ONLY:  # a row of floats
                values.extend(o)
                return ("a", len(o))
            if kinds == _LIST_ONLY and len(set(map(len, o))) == 1 and o[0]:  # a matrix?
                flat = _chain(o)
                if set(map(type, flat)) == _FLOAT_ONLY:
                    values.extend(_chain(o))
                    return ("a", len(o), len(o[0]))
        return ("l", *[_structure(v, values) for v in o])
    if t is float:
        values.append(o)
        return "f"
    if t is str:
        return ("s", o)
    if t is int:
        return ("i", o)
    if o is True or o is False or o is None:
        return o
    if isinstance(o, float):  # a subclass (numpy.float64): json writes float.__repr__
        values.append(float(o))
        return "f"
    raise _Fallback


_chain = itertools.chain.from_iterable


def _body_of(sig) -> str:
    """The record body (compact JSON) of a structure signature."""
    floats: list = []

    def skeleton(s, path):
        if s == "f":
            floats.append([path, []])
            return None
        if s is True or s is False or s is None:
            return s
        tag = s[0]
        if tag == "a":
            floats.append([path, list(s[1:])])
            return None
        if tag == "d":
            return {k: skeleton(v, [*path, k]) for k, v in zip(s[1::2], s[2::2], strict=True)}
        if tag == "l":
            return [skeleton(v, [*path, i]) for i, v in enumerate(s[1:])]
        return s[1]  # "s", "i": the value itself

    doc = skeleton(sig, [])
    return json.dumps({"dtype": "<f8", "floats": floats, "doc": doc}, separators=(",", ":"))


def _encode(data) -> tuple[str, str, bytes | None]:
    """``(codec, body, arrays)`` of a ``to_dict()`` document.

    The structures met last are tried first through their compiled matchers
    (:func:`_matcher`); a document of a new structure is walked by :func:`_structure`.
    """
    for k, (match, body, pack) in enumerate(_MATCHERS):
        values: list = []
        if match(data, values):
            if k:
                _MATCHERS.insert(0, _MATCHERS.pop(k))
            return RECORD, body, pack(*values)
    values = []
    try:
        sig = _structure(data, values)
        body = _BODIES.get(sig)
    except _Fallback:
        return TEXT, _text_of(data), None
    if body is None:
        body = _body_of(sig)
        if len(_BODIES) >= 512:
            _BODIES.clear()
        _BODIES[sig] = body
    pack = _float_struct(len(values)).pack
    match = _matcher(sig)
    if match is not None:
        _MATCHERS.insert(0, (match, body, pack))
        del _MATCHERS[8:]
    return RECORD, body, pack(*values)


_MATCHERS: list = []  # (matcher, body, struct pack) of the structures met last, newest first


def _matcher(sig, max_nodes: int = 2000):
    """A function ``match(doc, values) -> bool`` for one structure signature, compiled from it.

    ``match`` returns True, having appended the floats in document order to ``values``,
    exactly when :func:`_structure` would give ``doc`` the signature ``sig`` (it checks every
    key and its order, every string and integer, every type and shape; a float subclass, which
    the walk accepts, makes it return False, and the walk is used). It is straight-line code
    without the walk's per-node dispatch and signature tuples. None for a very large
    structure.
    """
    lines, counter = [], iter(range(10**9))

    def emit(node, var, depth):
        if len(lines) > max_nodes or depth > 200:
            raise _Fallback
        if node == "f":
            lines.append(f"if type({var}) is not float: return False")
            lines.append(f"ap({var})")
            return
        if node is True or node is False or node is None:
            lines.append(f"if {var} is not {node!r}: return False")
            return
        tag = node[0]
        if tag == "s":
            lines.append(f"if type({var}) is not str or {var} != {node[1]!r}: return False")
        elif tag == "i":
            lines.append(f"if type({var}) is not int or {var} != {node[1]!r}: return False")
        elif tag == "a" and len(node) == 2:
            lines.append(
                f"if (type({var}) is not list and type({var}) is not tuple) or len({var}) != "
                f"{node[1]} or set(map(type, {var})) != F: return False"
            )
            lines.append(f"ex({var})")
        elif tag == "a":
            lines.append(
                f"if type({var}) is not list or len({var}) != {node[1]} or "
                f"set(map(type, {var})) != L or set(map(len, {var})) != {{{node[2]}}} or "
                f"set(map(type, ch({var}))) != F: return False"
            )
            lines.append(f"ex(ch({var}))")
        elif tag == "d":
            keys = list(node[1::2])
            lines.append(f"if type({var}) is not dict or list({var}) != {keys!r}: return False")
            for key, child in zip(node[1::2], node[2::2], strict=True):
                sub = f"v{next(counter)}"
                lines.append(f"{sub} = {var}[{key!r}]")
                emit(child, sub, depth + 1)
        else:  # "l"
            n = len(node) - 1
            lines.append(
                f"if (type({var}) is not list and type({var}) is not tuple) or len({var}) != "
                f"{n}: return False"
            )
            for i, child in enumerate(node[1:]):
                sub = f"v{next(counter)}"
                lines.append(f"{sub} = {var}[{i}]")
                emit(child, sub, depth + 1)

    try:
        emit(sig, "doc", 0)
    except _Fallback:
        return None
    source = "def match(doc, values):\n    ap = values.append\n    ex = values.extend\n"
    source += "".join(f"    {line}\n" for line in lines) + "    return True\n"
    scope = {"F": _FLOAT_ONLY, "L": _LIST_ONLY, "ch": _chain}
    exec(compile(source, "<dmpkit.memory.library record matcher>", "exec"), scope)  # noqa: S102
    return scope["match"]


def _text_of(data) -> str:
    try:
        return _dumps(data)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"model.to_dict() is not a JSON document: {exc}") from None


def _plan_of(body: str):
    """``(plan, n_floats)`` to rebuild documents from a record body (cached per body)."""
    hit = _PLANS.get(body)
    if hit is not None:
        return hit
    meta = json.loads(body, parse_constant=_reject_constant)
    if not isinstance(meta, dict) or meta.get("dtype") != "<f8" or "doc" not in meta:
        raise ValueError("record body lacks dtype '<f8' or doc")
    spans, offset = {}, 0
    for item in meta.get("floats"):
        path, shape = item
        if not isinstance(path, list) or not all(
            type(p) is str or (type(p) is int and p >= 0) for p in path
        ):
            raise ValueError(f"bad path {path!r}")
        if not isinstance(shape, list) or len(shape) > 32:
            raise ValueError(f"bad shape {shape!r}")
        n = 1
        for d in shape:
            if type(d) is not int or d < 0:
                raise ValueError(f"bad shape {shape!r}")
            n *= d
        key = tuple(path)
        if key in spans:
            raise ValueError(f"path {path!r} listed twice")
        spans[key] = (offset, tuple(shape))
        offset += n

    used = []

    def compile_(o, path):
        key = tuple(path)
        if key in spans:
            if o is not None:
                raise ValueError(f"path {path!r} holds a value, not null")
            used.append(key)
            off, shape = spans[key]
            return ("f", off) if not shape else ("a", off, shape)
        if type(o) is dict:
            return ("d", [(k, compile_(v, [*path, k])) for k, v in o.items()])
        if type(o) is list:
            return ("l", [compile_(v, [*path, i]) for i, v in enumerate(o)])
        return ("c", o)

    plan = compile_(meta["doc"], [])
    if len(used) != len(spans):
        raise ValueError("a float path is not in the document")
    if len(_PLANS) >= 512:
        _PLANS.clear()
    _PLANS[body] = hit = (plan, offset)
    return hit


def _build(node, values):
    tag = node[0]
    if tag == "d":
        return {k: _build(v, values) for k, v in node[1]}
    if tag == "a":
        return _nested(values, node[1], node[2])
    if tag == "f":
        return values[node[1]]
    if tag == "l":
        return [_build(v, values) for v in node[1]]
    return node[1]


def _nested(values, off, shape):
    if len(shape) == 1:
        return list(values[off : off + shape[0]])
    if len(shape) == 2:
        n, m = shape
        return [list(values[off + i * m : off + (i + 1) * m]) for i in range(n)]
    step = math.prod(shape[1:])
    return [_nested(values, off + i * step, shape[1:]) for i in range(shape[0])]


def _decode_record(body, arrays, where):
    """The ``to_dict()`` document of a record."""
    if not isinstance(body, str):
        raise ModelFormatError(f"{where} holds no model record")
    try:
        plan, n = _plan_of(body)
    except ModelFormatError:
        raise ModelFormatError(f"{where} holds NaN or an infinity in its record body") from None
    except (ValueError, TypeError, KeyError, RecursionError) as exc:
        raise ModelFormatError(f"{where} has a damaged record body: {exc}") from None
    if n == 0 and arrays is None:
        arrays = b""
    if not isinstance(arrays, bytes):
        raise ModelFormatError(f"{where} holds no float BLOB")
    if len(arrays) != 8 * n:
        raise ModelFormatError(
            f"{where} has a damaged float BLOB: {len(arrays)} bytes where its record "
            f"describes {n} float64 ({8 * n} bytes)"
        )
    return _build(plan, _float_struct(n).unpack(arrays))


def _decode_text(text, where):
    if not isinstance(text, str):
        raise ModelFormatError(f"{where} holds no model text")
    return mf.parse(text, where)


_reject_constant = mf._reject_constant


def _from_dict(data, where):
    """The model of a ``to_dict()`` document, of any kind registered in
    :mod:`dmpkit.modelformat` (the learning kinds are registered on first need)."""
    try:
        return mf.from_dict(data)
    except (ModelFormatError, InvalidInputError, TypeError, ValueError, KeyError, IndexError) as e:
        raise ModelFormatError(f"{where}: {e}") from None


def _model_record(model, where="model"):
    """``(codec, body, arrays, sha256)`` to store ``model``."""
    to_dict = getattr(model, "to_dict", None)
    if to_dict is None:
        raise InvalidInputError(
            f"{where} must be a dmpkit model with to_dict(), got {type(model).__name__}"
        )
    codec, body, arrays = _encode(to_dict())
    return codec, body, arrays, _row_digest(codec, body, arrays)


def _row_digest(codec, body, arrays) -> str:
    """SHA-256 of what a row stores: the text (codec text), or body and BLOB (record).

    For a record, the hash state after the body is cached per body (models of one structure
    share it), so only the BLOB is hashed per model."""
    if codec == RECORD:
        h = _BODY_HASHES.get(body)
        if h is None:
            if len(_BODY_HASHES) >= 512:
                _BODY_HASHES.clear()
            h = _BODY_HASHES[body] = hashlib.sha256(body.encode("utf-8"))
        h = h.copy()
        h.update(arrays)
        return h.hexdigest()
    return _digest(body)


def _vector_blob(value) -> bytes | None:
    """A start/goal as flattened little-endian float64 bytes (None stays None)."""
    import numpy as np

    if value is None:
        return None
    try:
        return np.asarray(value, dtype="<f8").tobytes()
    except (TypeError, ValueError):  # not a vector of numbers: no start/goal to query by
        return None


def _vector(blob) -> tuple[float, ...] | None:
    """A stored start/goal BLOB as a tuple (None for anything but whole float64s; rows that
    are not sound, see :func:`_sound`, are recovered from their model before this)."""
    if type(blob) is not bytes or len(blob) % 8:
        return None
    return _float_struct(len(blob) // 8).unpack(blob)


def _finite(blob) -> bool:
    """True for None or a BLOB of whole, finite float64s."""
    if blob is None:
        return True
    values = _vector(blob)
    return values is not None and all(map(math.isfinite, values))


def _warn(message: str) -> None:
    import warnings

    warnings.warn(message, DmpkitWarning, stacklevel=4)


#: the columns :meth:`Library._entries` reads (an Entry's, and the row id)
_ENTRY_COLUMNS = (
    "p.name, p.version, p.kind, p.tag_list, p.object, p.frame, p.created, p.source, p.start, "
    "p.goal, (SELECT group_concat(name, char(31)) FROM skills s WHERE s.primitive = p.id), p.id"
)


def _damaged(rows, s: int, g: int, key: int) -> set:
    """``{row[key]}`` of the ``rows`` whose start (``row[s]``) and goal (``row[g]``) are not
    :func:`_sound` or hold a NaN or an infinity.

    The common answer, none, is found with C-level passes over the columns (types, lengths,
    one vectorized finiteness check of all floats); only if one of them fails is each row
    checked by itself.
    """
    import numpy as np

    starts, goals = list(map(itemgetter(s), rows)), list(map(itemgetter(g), rows))
    try:
        blob = b"".join(starts) + b"".join(goals)  # TypeError: a NULL (or damage)
    except TypeError:
        types = list(map(type, starts))
        if types != list(map(type, goals)) or not set(types) <= _BLOB_OR_NULL:
            blob = None
        else:  # NULL start and goal together: a model without them (GMR, ...)
            starts, goals = list(filter(None, starts)), list(filter(None, goals))
            blob = b"".join(starts) + b"".join(goals)
    if blob is not None:
        lengths = list(map(len, starts))
        if (
            lengths == list(map(len, goals))
            and not any(n % 8 for n in set(lengths))
            and np.isfinite(np.frombuffer(blob, dtype="<f8")).all()
        ):
            return set()
    return {r[key] for r in rows if not (_sound(r[s], r[g]) and _finite(r[s]) and _finite(r[g]))}


_BLOB_OR_NULL = {bytes, type(None)}


def _sound(start, goal) -> bool:
    """Whether a row's start/goal columns are what :meth:`Library.add` writes for every model
    kind dmpkit has: both NULL (a model without them), or two BLOBs of whole float64s of one
    length (start and goal of one model have one dimension). Anything else is damage (the
    columns are not covered by the row's SHA-256) or an unusual kind: the values are then
    taken from the digest-checked model (:meth:`Library._recover_vectors`). A NaN or an
    infinity in a well-formed BLOB is caught where the values are read."""
    if type(start) is bytes and type(goal) is bytes:
        return len(start) == len(goal) and not len(start) % 8
    return start is None and goal is None


# -- the save-format text (for export and model_text; never computed by add) -----------------
def _dumps(data) -> str:
    """Exactly ``json.dumps(data, indent=1)``, several times faster for model dictionaries.

    Python's C encoder works only without ``indent``; with it, encoding runs in pure Python
    through generators and dominates adding a model to the library. The ``indent=1`` layout
    depends only on the document's structure and strings, so it is cached as a ``%``-template
    per structure (all models of one kind and size share one); the numbers go into it in one
    ``%r`` formatting, which writes floats and ints exactly as :mod:`json` does
    (``float.__repr__``, ``int.__repr__``). NaN, infinities and anything unusual go through
    :func:`json.dumps` itself. Tested equal to ``json.dumps(data, indent=1)`` on random
    documents.
    """
    values: list = []
    try:
        sig = _signature(data, values)
    except _Fallback:
        return json.dumps(data, indent=1)
    template = _TEMPLATES.get(sig)
    if template is None:
        template = _layout(sig, 0)
        if len(_TEMPLATES) >= 512:
            _TEMPLATES.clear()
        _TEMPLATES[sig] = template
    return template % tuple(values)


_TEMPLATES: dict = {}
_ESCAPE = json.encoder.encode_basestring_ascii


def _signature(o, values):
    """The structure of ``o`` as a hashable key; appends its numbers to ``values``."""
    t = type(o)
    if t is float:
        if not math.isfinite(o):
            raise _Fallback
        values.append(o)
        return "f"
    if t is dict:
        items = []
        for k, v in o.items():
            if type(k) is not str:
                raise _Fallback
            items.append((k, _signature(v, values)))
        return ("d", *items)
    if t is list or t is tuple:
        if o and set(map(type, o)) == _FLOAT_ONLY:  # a row of numbers
            if not all(map(math.isfinite, o)):
                raise _Fallback
            values.extend(o)
            return ("n", len(o))
        return ("l", *[_signature(v, values) for v in o])
    if t is str:
        return ("s", o)
    if o is True:
        return "T"
    if o is False:
        return "F"
    if o is None:
        return "N"
    if isinstance(o, float):  # a subclass (numpy.float64): json writes float.__repr__
        if not math.isfinite(o):
            raise _Fallback
        values.append(float(o))
        return "f"
    if isinstance(o, int):
        values.append(int(o))
        return "i"
    raise _Fallback


def _layout(sig, level) -> str:
    """The ``indent=1`` text of a structure, with ``%r`` where its numbers go."""
    if sig == "f" or sig == "i":
        return "%r"
    if sig == "T":
        return "true"
    if sig == "F":
        return "false"
    if sig == "N":
        return "null"
    tag = sig[0]
    if tag == "s":
        return _ESCAPE(sig[1]).replace("%", "%%")
    inner = "\n" + " " * (level + 1)
    close = "\n" + " " * level
    if tag == "n":
        return "[" + inner + ("," + inner).join(["%r"] * sig[1]) + close + "]"
    if len(sig) == 1:
        return "{}" if tag == "d" else "[]"
    if tag == "l":
        body = ("," + inner).join(_layout(v, level + 1) for v in sig[1:])
        return "[" + inner + body + close + "]"
    body = ("," + inner).join(
        _ESCAPE(k).replace("%", "%%") + ": " + _layout(v, level + 1) for k, v in sig[1:]
    )
    return "{" + inner + body + close + "}"


# -- schema and migrations -------------------------------------------------------------------
#: schema 1, the first file layout (still read: such files are migrated on open)
_SCHEMA_V1 = """
CREATE TABLE dmpkit_library (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE schema_version (version INTEGER PRIMARY KEY, applied TEXT NOT NULL);
CREATE TABLE primitives (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL,
    version INTEGER NOT NULL,
    kind TEXT NOT NULL,
    object TEXT,
    frame TEXT,
    created TEXT NOT NULL,
    source TEXT,
    start TEXT,
    goal TEXT,
    model TEXT NOT NULL,
    UNIQUE (name, version)
);
CREATE TABLE tags (
    primitive INTEGER NOT NULL REFERENCES primitives(id) ON DELETE CASCADE,
    tag TEXT NOT NULL,
    PRIMARY KEY (tag, primitive)
) WITHOUT ROWID;
"""

#: the primitives table of schema 3 (``{table}``: its name)
_PRIMITIVES_V3 = """
CREATE TABLE {table} (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL,
    version INTEGER NOT NULL,
    kind TEXT NOT NULL,
    object TEXT,
    frame TEXT,
    created TEXT NOT NULL,
    source TEXT,
    start BLOB,
    goal BLOB,
    tag_list TEXT,
    codec TEXT NOT NULL,
    body TEXT NOT NULL,
    arrays BLOB,
    sha256 TEXT NOT NULL,
    UNIQUE (name, version)
)"""

_SKILLS = """
CREATE TABLE skills (
    primitive INTEGER NOT NULL REFERENCES primitives(id) ON DELETE CASCADE,
    name TEXT NOT NULL,
    memory TEXT NOT NULL,
    sha256 TEXT NOT NULL,
    PRIMARY KEY (primitive, name)
)"""

#: what a new file is created with (the same tables a migrated file ends with)
_SCHEMA_V3 = [
    "CREATE TABLE dmpkit_library (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
    "CREATE TABLE schema_version (version INTEGER PRIMARY KEY, applied TEXT NOT NULL)",
    _PRIMITIVES_V3.format(table="primitives"),
    """CREATE TABLE tags (
    primitive INTEGER NOT NULL REFERENCES primitives(id) ON DELETE CASCADE,
    tag TEXT NOT NULL,
    PRIMARY KEY (tag, primitive)
) WITHOUT ROWID""",
    "CREATE INDEX tags_primitive ON tags(primitive)",
    _SKILLS,
]

_COLUMNS = (
    "id, name, version, kind, object, frame, created, source, start, goal, tag_list, codec, "
    "body, arrays, sha256"
)
_INSERT = f"INSERT INTO {{table}} ({_COLUMNS}) VALUES ({', '.join('?' * 15)})"


def _tag_list(tags) -> str | None:
    """The ``tag_list`` column: the sorted tags joined by the unit separator (a copy of the
    ``tags`` table's rows of the entry, which the tag query searches, so that listing needs
    no subquery)."""
    return "\x1f".join(sorted(tags)) if tags else None


def _migrate_1_to_2(conn: sqlite3.Connection) -> None:
    """Schema 2: a SHA-256 of every model text, and the skill memories table."""
    conn.execute("ALTER TABLE primitives ADD COLUMN sha256 TEXT")
    rows = conn.execute("SELECT id, model FROM primitives").fetchall()
    conn.executemany(
        "UPDATE primitives SET sha256 = ? WHERE id = ?", [(_digest(m), i) for i, m in rows]
    )
    conn.execute(_SKILLS)
    conn.execute("CREATE INDEX tags_primitive ON tags(primitive)")


def _migrate_2_to_3(conn: sqlite3.Connection) -> None:
    """Schema 3: models as compact records (body + float64 BLOB), start/goal as float64 BLOBs.

    The table is rebuilt (SQLite's documented procedure: new table, copy, drop, rename; the
    caller has switched foreign keys off so that dropping the old table does not cascade to
    tags and skills, and checks them afterwards). Row ids are kept, so tags and skill memories
    stay attached. A model text becomes a record only if it is exactly the save-format text of
    its document and matches its SHA-256; any other text (damaged, edited, or imported from a
    file laid out by hand) is kept verbatim with its digest (codec ``text``), so nothing is
    lost, a damaged row is still reported by name, and export still writes its bytes.
    """
    conn.execute(_PRIMITIVES_V3.format(table="primitives_v3"))
    old = conn.execute(
        "SELECT id, name, version, kind, object, frame, created, source, start, goal, model, "
        "sha256 FROM primitives"
    ).fetchall()
    tags = {}
    for pid, tag in conn.execute("SELECT primitive, tag FROM tags"):
        tags.setdefault(pid, []).append(tag)
    rows = [_migrated_row(*r, _tag_list(tags.get(r[0]))) for r in old]
    conn.executemany(_INSERT.format(table="primitives_v3"), rows)
    conn.execute("DROP TABLE primitives")
    conn.execute("ALTER TABLE primitives_v3 RENAME TO primitives")


def _migrated_row(
    pid, name, version, kind, obj, frame, created, source, start, goal, text, digest, tag_list
):
    """A schema-2 row as a schema-3 row (see :func:`_migrate_2_to_3`)."""
    if digest is None:
        digest = _digest(text) if isinstance(text, str) else ""
    codec, body, arrays = TEXT, text, None
    if isinstance(text, str) and _digest(text) == digest:
        try:
            data = json.loads(text, parse_constant=_reject_constant)
        except (ValueError, RecursionError, ModelFormatError):
            data = None
        if isinstance(data, dict) and _dumps(data) == text:
            codec, body, arrays = _encode(data)
            if codec == RECORD:
                digest = _row_digest(codec, body, arrays)
            else:
                body = text
    vectors = [_vector_blob(_floats(v)) for v in (start, goal)]
    return (
        pid,
        name,
        version,
        kind,
        obj,
        frame,
        created,
        source,
        *vectors,
        tag_list,
        codec,
        body,
        arrays,
        digest,
    )


#: ``{from_version: function(connection)}``: each brings the schema to ``from_version + 1``
#: inside the opening transaction
MIGRATIONS = {1: _migrate_1_to_2, 2: _migrate_2_to_3}


def _floats(text):
    """A schema-2 start/goal (JSON text); a damaged one reads as absent."""
    if text is None:
        return None
    try:
        values = json.loads(text)
        return tuple(float(v) for v in values)
    except (json.JSONDecodeError, TypeError, ValueError):
        return None


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="microseconds")


@dataclass(frozen=True)
class Entry:
    """Metadata of one stored primitive (the model itself is loaded by :meth:`Library.get`)."""

    name: str
    version: int
    kind: str
    tags: tuple[str, ...] = ()
    object: str | None = None
    frame: str | None = None
    created: str = ""
    source: str | None = None
    start: tuple[float, ...] | None = None
    goal: tuple[float, ...] | None = None
    skills: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        """``name@version``, how errors and the command line name an entry."""
        return f"{self.name}@{self.version}"


_ENTRY_FIELDS = tuple(Entry.__dataclass_fields__)
_new_entry = object.__new__


def _entry(values: tuple) -> Entry:
    """An Entry from its field values in declaration order, without the frozen dataclass's
    per-field ``object.__setattr__`` (listing thousands of entries is dominated by it)."""
    e = _new_entry(Entry)
    e.__dict__.update(zip(_ENTRY_FIELDS, values, strict=True))
    return e


@dataclass
class LoadReport:
    """What :meth:`Library.load_all` read: the models and skill memories, and what failed.

    Attributes
    ----------
    models : dict
        ``{(name, version): model}`` of every entry whose model loaded.
    errors : dict
        ``{(name, version): ModelFormatError}`` of the entries whose model is damaged.
    skills : dict
        ``{(name, version, skill): SkillMemory}`` of every skill memory that loaded.
    skill_errors : dict
        ``{(name, version, skill): ModelFormatError}`` of the damaged skill memories (edited
        outside dmpkit: SHA-256 mismatch, not JSON, not a skill memory). The entry's model is
        in ``models`` all the same, if it is sound.
    vector_errors : dict
        ``{(name, version): ModelFormatError}`` of the entries whose stored start/goal (the
        columns the nearest-neighbour query ranks by) are damaged. Reads take their values
        from the (digest-checked) model instead, so queries and listings are unaffected;
        the message says so, or that the model is damaged too.
    """

    models: dict = field(default_factory=dict)
    errors: dict = field(default_factory=dict)
    skills: dict = field(default_factory=dict)
    skill_errors: dict = field(default_factory=dict)
    vector_errors: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True if nothing is damaged (no entry in any of the error dictionaries)."""
        return not (self.errors or self.skill_errors or self.vector_errors)


def _skill_memory(label, skill, text, digest):
    """The :class:`~dmpkit.memory.skill.SkillMemory` of a stored skill row, checked: its
    SHA-256, its JSON, its fields; ModelFormatError naming it otherwise."""
    from .skill import SkillMemory

    where = f"skill memory {skill!r} of library entry {label}"
    if not isinstance(text, str) or _digest(text) != digest:
        raise ModelFormatError(f"{where} was changed outside dmpkit (SHA-256 mismatch)")
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise ModelFormatError(f"{where} is not valid JSON: {exc}") from None
    try:
        return SkillMemory.from_dict(data)
    except (ModelFormatError, InvalidInputError, TypeError, ValueError) as exc:
        raise ModelFormatError(f"{where}: {exc}") from None


#: control characters (C0, DEL, C1) and the Unicode line and paragraph separators, refused
#: in names and metadata, where they would break the line-per-entry ``dmpkit library list``;
#: and lone surrogates, which are not text (UTF-8 cannot encode them)
_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029\ud800-\udfff]").search


def _text(value, name, *, optional=True, blank=False) -> str | None:
    """``value`` checked as a name or metadata text: a non-empty string of at most 1000
    characters, not only white space (unless ``blank``: what an import or a lookup reads from
    a library of an older dmpkit, which stored such texts), without control characters; None
    if ``optional``. InvalidInputError naming ``name`` otherwise."""
    if type(value) is str and 0 < len(value) <= 1000:
        if not value.isprintable() and _CONTROL(value):  # isprintable: the fast common case
            raise InvalidInputError(
                f"{name} must not contain control characters (newline, tab, ...), got {value!r}"
            )
        if not blank and value.isspace():
            raise InvalidInputError(
                f"{name} must not be blank (only white space), got {value!r}: give a "
                "name that says what it is"
            )
        return value
    if value is None and optional:
        return None
    if not isinstance(value, str) or not value or len(value) > 1000:
        raise InvalidInputError(f"{name} must be a non-empty string of at most 1000 characters")
    return _text(str(value), name, blank=blank)


def _tags(tags, *, blank=False) -> tuple[str, ...]:
    if tags is None:
        return ()
    if isinstance(tags, str):
        tags = [tags]
    out = []
    for tag in tags:
        out.append(_text(tag, "tags", optional=False, blank=blank))
    return tuple(dict.fromkeys(out))


#: largest version SQLite stores (a signed 64-bit INTEGER)
MAX_VERSION = 2**63 - 1


def _version(version) -> int | None:
    if version is None:
        return None
    if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= MAX_VERSION:
        raise InvalidInputError(
            f"version must be a positive integer of at most 2**63 - 1 (SQLite's INTEGER), "
            f"got {version!r}"
        )
    return int(version)


_ADD_KEYS = frozenset(
    ("name", "model", "tags", "object", "frame", "source", "version", "created", "skills")
)


class _Pending:
    """One model ready to insert: its validated metadata and encoded record."""

    __slots__ = (
        "name",
        "kind",
        "object",
        "frame",
        "created",
        "source",
        "start",
        "goal",
        "record",
        "tags",
        "version",
        "skills",
    )

    def __init__(
        self,
        *,
        name,
        model,
        tags=None,
        object=None,
        frame=None,
        source=None,
        version=None,
        created=None,
        skills=None,
        kind=None,
        record=None,
        skill_texts=None,
        stored=False,
    ):
        # stored: the texts come from an export (import_folder), where an older dmpkit may
        # have kept blank ones; they are kept as they are, never refused
        b = stored
        self.name = _text(name, "name", optional=False, blank=b)
        self.record = _model_record(model) if record is None else record
        self.kind = type(model).__name__ if kind is None else _text(kind, "kind", blank=b)
        self.object = _text(object, "object", blank=b)
        self.frame = _text(frame, "frame", blank=b)
        self.source = _text(source, "source", blank=b)
        self.created = _now() if created is None else _text(created, "created", blank=b)
        self.start = _vector_blob(getattr(model, "start", None))
        self.goal = _vector_blob(getattr(model, "goal", None))
        self.tags = _tags(tags, blank=b)
        self.version = _version(version)
        self.skills = _skill_rows(skills) if skill_texts is None else list(skill_texts.items())


class Library:
    """A motion library in one SQLite file.

    Parameters
    ----------
    path : str or Path
        The database file; created (with its folder) if it does not exist, complete (written
        beside it and hard-linked into place, so no process sees it half-made). An existing
        file must be a dmpkit library: anything else, an empty (0-byte) file included, raises
        :class:`ModelFormatError` and is not modified. A library of an older schema is migrated in one transaction, after a copy of
        it is written beside it (``<file>.schema<N>.bak``, see :attr:`backup_path`); if the
        migration fails the file is left as it was and ModelFormatError says why.
    timeout : float, default 30
        Seconds a statement waits for another writer's lock (SQLite's busy timeout).
    retries : int, default 8
        Further attempts, with randomized exponential back-off, when a transaction still finds
        the database busy or locked after ``timeout``; after the last,
        :class:`LibraryBusyError` (nothing is written).
    readonly : bool, default False
        Open without write access (no migration; the file must exist).

    Attributes
    ----------
    backup_path : Path or None
        The copy of the file taken before this opening migrated it (None if it did not).
    """

    def __init__(self, path, *, timeout: float = 30.0, retries: int = 8, readonly=False):
        self.path = Path(path)
        if isinstance(timeout, bool) or not isinstance(timeout, int | float) or timeout < 0:
            raise InvalidInputError(f"timeout must be a non-negative number, got {timeout!r}")
        if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
            raise InvalidInputError(f"retries must be a non-negative integer, got {retries!r}")
        self.timeout, self.retries, self.readonly = float(timeout), retries, bool(readonly)
        self.backup_path: Path | None = None
        self._depth = 0
        self._check_file()
        exists = self.path.exists()
        if readonly and not exists:
            raise InvalidInputError(f"library {str(self.path)!r} does not exist")
        if not exists:
            self._create()
        self._check_library()  # read-only inspection before anything may write
        uri = f"file:{self.path.resolve()}" + ("?mode=ro" if readonly else "")
        self._conn = sqlite3.connect(
            uri, uri=True, timeout=self.timeout, isolation_level=None, check_same_thread=False
        )
        try:
            self._conn.execute("PRAGMA foreign_keys = ON")
            if not readonly:
                self._retry(lambda: self._conn.execute("PRAGMA journal_mode = WAL"))
                self._conn.execute("PRAGMA synchronous = NORMAL")
                # a bulk add_many writes ~1.4 kB a model: a 32 MiB page cache (used only as
                # needed) keeps SQLite from spilling pages mid-transaction (~20 % faster)
                self._conn.execute("PRAGMA cache_size = -32768")
                self._open_schema()
        except BaseException:
            self._conn.close()
            raise

    # -- opening ---------------------------------------------------------------------------
    def _check_file(self):
        if self.path.is_dir():
            raise InvalidInputError(f"library path {str(self.path)!r} is a folder")

    def _create(self):
        """Create the library file complete, or not at all.

        The schema is written to a temporary file beside it, which is then hard-linked to
        ``path`` (atomic, and refused if the path exists meanwhile: another process created
        the library first, and that one is used). So no process ever sees a half-created
        library, and an empty (0-byte) file is never one dmpkit made: such a file is refused
        by :meth:`_check_library`. On a file system without hard links the temporary file
        is renamed to ``path`` if ``path`` is still absent.
        """
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.{random.getrandbits(48):x}.new")
        try:
            conn = sqlite3.connect(tmp, isolation_level=None)
            try:
                conn.execute("PRAGMA journal_mode = WAL")  # kept in the file's header
                conn.execute("BEGIN IMMEDIATE")
                for statement in _SCHEMA_V3:
                    conn.execute(statement)
                conn.execute("INSERT INTO dmpkit_library VALUES ('application', ?)", (APPLICATION,))
                conn.execute("INSERT INTO schema_version VALUES (?, ?)", (SCHEMA_VERSION, _now()))
                conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
                conn.execute("COMMIT")
            finally:
                conn.close()  # the last connection: checkpoints and removes tmp-wal
            try:
                os.link(tmp, self.path)
            except FileExistsError:
                pass  # created by another process meanwhile
            except OSError:  # no hard links here
                if not self.path.exists():
                    os.replace(tmp, self.path)
        finally:
            for leftover in (tmp, Path(f"{tmp}-wal"), Path(f"{tmp}-shm")):
                leftover.unlink(missing_ok=True)

    def _check_library(self):
        """Refuse a file that is not a dmpkit library, without writing to it."""
        name = str(self.path)
        with open(self.path, "rb") as f:
            head = f.read(16)
        if not head:
            raise ModelFormatError(
                f"{name!r} is an empty file, not a dmpkit library; delete it (or pass "
                "another path) to create a library there"
            )
        if head != _SQLITE_MAGIC:
            raise ModelFormatError(f"{name!r} is not a dmpkit library (not an SQLite database)")
        # SQLite's read-only connection to a file in WAL mode creates "-wal" and "-shm" beside
        # it (and, being read-only, cannot remove them on close): those it creates are
        # removed again if the file is refused (see _remove_side_files)
        before = {p for p in self._side_files() if os.path.lexists(p)}
        try:
            version = self._retry(self._inspect)
            if version is None:
                return  # an empty database (or one being created by another process)
            if not isinstance(version, int) or version < 1:
                raise ModelFormatError(f"{name!r} has no valid schema version ({version!r})")
            if version > SCHEMA_VERSION:
                raise ModelFormatError(
                    f"{name!r} has schema version {version}, newer than this dmpkit "
                    f"({SCHEMA_VERSION}): upgrade dmpkit to open it"
                )
            if self.readonly and version != SCHEMA_VERSION:
                raise ModelFormatError(
                    f"{name!r} has schema version {version}; open it writable once to migrate "
                    f"it (Library(path), or `dmpkit library migrate FILE`; a backup copy is "
                    f"kept)"
                )
        except ModelFormatError:
            self._remove_side_files(before)
            raise

    def _side_files(self) -> tuple[str, str]:
        return f"{self.path}-wal", f"{self.path}-shm"

    def _remove_side_files(self, before) -> None:
        """Remove the side files that :meth:`_check_library`'s read-only connection created
        and that hold nothing, when the file is refused.

        A ``-wal`` is removed only if it did not exist before the check (``before``) and is
        empty (0 bytes: no transaction was ever written to it); the ``-shm`` (an index of
        the ``-wal``, never data of its own) only if it did not exist before either and no
        ``-wal`` remains. A side file that existed before belongs to another connection and
        is never touched; nor is a ``-wal`` holding anything.
        """
        wal, shm = self._side_files()
        try:
            if wal not in before and os.path.isfile(wal) and os.path.getsize(wal) == 0:
                os.unlink(wal)
            if shm not in before and os.path.isfile(shm) and not os.path.lexists(wal):
                os.unlink(shm)
        except OSError:  # pragma: no cover (a race or a read-only folder: leave them)
            pass

    def _inspect(self) -> int | None:
        """The schema version of a file that holds a dmpkit library (read-only), None for an
        SQLite file without tables; ModelFormatError for any other file."""
        name = str(self.path)
        conn = sqlite3.connect(
            f"file:{self.path.resolve()}?mode=ro", uri=True, timeout=self.timeout
        )
        try:
            tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master")}
            if not tables:
                return None
            if "dmpkit_library" not in tables or "schema_version" not in tables:
                raise ModelFormatError(
                    f"{name!r} is an SQLite database but not a dmpkit library "
                    "(no dmpkit_library table)"
                )
            app = conn.execute(
                "SELECT value FROM dmpkit_library WHERE key = 'application'"
            ).fetchone()
            if app is None or app[0] != APPLICATION:
                raise ModelFormatError(f"{name!r} is not a dmpkit library (application {app!r})")
            return conn.execute("SELECT max(version) FROM schema_version").fetchone()[0]
        except sqlite3.DatabaseError as exc:
            if _busy(exc):
                raise  # retried by _retry, then LibraryBusyError
            raise ModelFormatError(f"{name!r} is not a readable dmpkit library: {exc}") from None
        finally:
            conn.close()

    def _stored_version(self) -> int | None:
        """The file's schema version (None for a file without tables yet)."""
        conn = self._conn
        if not conn.execute("SELECT 1 FROM sqlite_master WHERE name = 'schema_version'").fetchone():
            return None
        return conn.execute("SELECT max(version) FROM schema_version").fetchone()[0]

    def _open_schema(self):
        version = self._retry(self._stored_version)
        if version is not None and version >= SCHEMA_VERSION:
            return
        # a migration rebuilds the primitives table: with foreign keys on, dropping the old
        # table would delete every tag and skill memory (ON DELETE CASCADE). The pragma is a
        # no-op inside a transaction, so it is set around it; the keys are checked at the end.
        self._conn.execute("PRAGMA foreign_keys = OFF")
        try:
            self._write(self._create_or_migrate)
        finally:
            self._conn.execute("PRAGMA foreign_keys = ON")

    def _create_or_migrate(self, conn):
        version = self._stored_version()  # again, now under the write lock
        if version is None:
            for statement in _SCHEMA_V3:
                conn.execute(statement)
            conn.execute("INSERT INTO dmpkit_library VALUES ('application', ?)", (APPLICATION,))
            conn.execute("INSERT INTO schema_version VALUES (?, ?)", (SCHEMA_VERSION, _now()))
            conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
            return
        if version >= SCHEMA_VERSION:
            return  # another process migrated it meanwhile
        first = version
        if conn.execute("SELECT 1 FROM primitives LIMIT 1").fetchone():
            self.backup_path = self._backup(version)
        try:
            while version < SCHEMA_VERSION:
                MIGRATIONS[version](conn)
                version += 1
                conn.execute("INSERT INTO schema_version VALUES (?, ?)", (version, _now()))
            broken = conn.execute("PRAGMA foreign_key_check").fetchall()
            if broken:
                raise ModelFormatError(f"{len(broken)} rows lost their primitive: {broken[:3]}")
        except sqlite3.OperationalError as exc:
            if _busy(exc):
                raise  # retried by _write
            raise self._migration_failed(first, exc) from exc
        except Exception as exc:
            raise self._migration_failed(first, exc) from exc

    def _migration_failed(self, version, exc) -> ModelFormatError:
        kept = f"; a copy is in {str(self.backup_path)!r}" if self.backup_path else ""
        return ModelFormatError(
            f"{str(self.path)!r}: migrating schema {version} to {SCHEMA_VERSION} failed "
            f"({type(exc).__name__}: {exc}); the file is left at schema {version}{kept}"
        )

    def _backup(self, version) -> Path:
        """Copy the file (as committed; we hold the write lock) to ``<file>.schema<N>.bak``."""
        target, k = Path(f"{self.path}.schema{version}.bak"), 1
        while target.exists():
            k += 1
            target = Path(f"{self.path}.schema{version}.{k}.bak")
        source = sqlite3.connect(
            f"file:{self.path.resolve()}?mode=ro", uri=True, timeout=self.timeout
        )
        try:
            source.execute("VACUUM INTO ?", (str(target),))
        finally:
            source.close()
        return target

    @property
    def schema_version(self) -> int:
        return self._conn.execute("SELECT max(version) FROM schema_version").fetchone()[0]

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> Library:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Library({str(self.path)!r})"

    # -- transactions ----------------------------------------------------------------------
    def _retry(self, fn):
        """Run ``fn`` again (bounded, with jittered back-off) while the database is busy.

        Raises
        ------
        LibraryBusyError
            If it is still busy after ``retries`` further attempts (each waiting up to
            ``timeout`` seconds for the lock); SQLite's own error is its ``__cause__``.
        """
        began = time.monotonic()
        for attempt in range(self.retries + 1):
            try:
                return fn()
            except sqlite3.OperationalError as exc:
                if not _busy(exc):
                    raise
                if attempt == self.retries:
                    raise self._busy_error(exc, time.monotonic() - began) from exc
                time.sleep(min(1.0, 0.01 * 2**attempt) * (0.5 + random.random()))
        raise AssertionError("unreachable")  # pragma: no cover

    def _busy_error(self, exc, waited: float) -> LibraryBusyError:
        attempts = self.retries + 1
        return LibraryBusyError(
            f"library {str(self.path)!r} is locked by another connection's transaction "
            f"({exc}): gave up after waiting {waited:.3g} s ({attempts} attempt"
            f"{'s' if attempts != 1 else ''}, timeout={self.timeout:g} s each, "
            f"retries={self.retries}); nothing was written. Let the other writer finish and "
            "try again, or wait longer: a larger timeout= or retries= (Library(path, "
            "timeout=..., retries=...); command line: --timeout, --retries)"
        )

    def _write(self, fn):
        """Run ``fn(conn)`` in one ``BEGIN IMMEDIATE`` transaction (retried if busy); inside
        :meth:`transaction` it joins the open transaction instead."""
        if self.readonly:
            raise InvalidInputError(f"library {str(self.path)!r} is open read-only")
        if self._depth:
            return fn(self._conn)

        def once():
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                out = fn(self._conn)
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            self._conn.execute("COMMIT")
            return out

        return self._retry(once)

    def transaction(self):
        """Group many changes into one transaction::

            with lib.transaction():
                for name, model in models.items():
                    lib.add(name, model)
                lib.delete("old")

        Changes are committed together at the end, or rolled back on an exception. For
        additions alone :meth:`add_many` is simpler and faster (one statement for all rows).
        """
        return _Transaction(self)

    # -- adding ----------------------------------------------------------------------------
    def add(
        self,
        name: str,
        model,
        *,
        tags=None,
        object: str | None = None,
        frame: str | None = None,
        source: str | None = None,
        version: int | None = None,
        created: str | None = None,
        skills: dict | None = None,
    ) -> Entry:
        """Store ``model`` under ``name``; returns its :class:`Entry`.

        Parameters
        ----------
        name : str
        model : DMP, RhythmicDMP, ManifoldDMP, ...
            Any fitted model with ``to_dict()``.
        tags : sequence of str, optional
        object, frame : str, optional
            What the primitive applies to: the manipulated object, the reference frame.
        source : str, optional
            Where it came from (a demonstration file, a learning run, ...).
        version : int, optional
            Default: one more than the newest stored version of ``name`` (1 for a new name).
            An explicit version that exists raises InvalidInputError.
        created : str, optional
            ISO 8601 time (default: now, UTC).
        skills : dict of str to SkillMemory, optional
            Skill memories stored with the primitive.
        """
        pending = _Pending(
            name=name,
            model=model,
            tags=tags,
            object=object,
            frame=frame,
            source=source,
            version=version,
            created=created,
            skills=skills,
        )
        return self._insert([pending])[0]

    def add_many(self, items) -> list[tuple[str, int]]:
        """Store many models in one transaction; returns their ``(name, version)`` in order.

        Parameters
        ----------
        items : iterable
            Each ``(name, model)``, ``(name, model, options)`` with ``options`` a dict of
            :meth:`add`'s keyword arguments, or a dict with ``name``, ``model`` and those
            arguments. Versions are assigned in order, as by successive :meth:`add` calls;
            ``created`` defaults to one time for the whole batch.

        All are stored, or (on any error, which names the item) none. This is the fast way to
        fill a library: one ``INSERT`` statement for all rows, one commit.
        """
        now, pending = _now(), []
        for j, item in enumerate(items):
            try:
                kwargs = _add_arguments(item)
                if kwargs.get("created") is None:
                    kwargs["created"] = now
                pending.append(_Pending(**kwargs))
            except InvalidInputError as exc:
                raise InvalidInputError(f"items[{j}]: {exc}") from None
        versions = self._write(lambda conn: self._insert_rows(conn, pending))
        return [(p.name, v) for p, v in zip(pending, versions, strict=True)]

    def _insert(self, pending: list[_Pending]) -> list[Entry]:
        """Insert and return the entries (for add and import)."""
        versions = self._write(lambda conn: self._insert_rows(conn, pending))
        return [
            _entry(
                (
                    p.name,
                    v,
                    p.kind,
                    tuple(sorted(p.tags)),
                    p.object,
                    p.frame,
                    p.created,
                    p.source,
                    _vector(p.start),
                    _vector(p.goal),
                    tuple(sorted(s for s, _ in p.skills)),
                )
            )
            for p, v in zip(pending, versions, strict=True)
        ]

    @staticmethod
    def _insert_rows(conn, pending: list[_Pending]) -> list[int]:
        """Insert ``pending`` (inside the caller's transaction); returns their versions.

        Row ids are assigned here (the write lock is held), so that all rows, tags and
        skill memories go in with one ``executemany`` each.
        """
        if not pending:
            return []
        (next_id,) = conn.execute("SELECT coalesce(max(id), 0) + 1 FROM primitives").fetchone()
        newest = _newest_versions(conn, {p.name for p in pending})
        rows, tag_rows, skill_rows, versions, seen = [], [], [], [], set()
        for p in pending:
            v = p.version
            if v is None:
                v = newest.get(p.name, 0) + 1
                if v > MAX_VERSION:
                    raise InvalidInputError(
                        f"library entry {p.name!r} is at version {v - 1}, the largest SQLite "
                        "stores: give a version explicitly"
                    )
            elif (p.name, v) in seen or conn.execute(
                "SELECT 1 FROM primitives WHERE name = ? AND version = ?", (p.name, v)
            ).fetchone():
                raise InvalidInputError(f"library entry {p.name}@{v} exists already")
            seen.add((p.name, v))
            if v > newest.get(p.name, 0):
                newest[p.name] = v
            pid, next_id = next_id, next_id + 1
            rows.append(
                (
                    pid,
                    p.name,
                    v,
                    p.kind,
                    p.object,
                    p.frame,
                    p.created,
                    p.source,
                    p.start,
                    p.goal,
                    _tag_list(p.tags),
                    *p.record,
                )
            )
            tag_rows.extend([(pid, t) for t in p.tags])
            skill_rows.extend([(pid, s, text, _digest(text)) for s, text in p.skills])
            versions.append(v)
        try:
            conn.executemany(_INSERT.format(table="primitives"), rows)
        except sqlite3.IntegrityError as exc:  # pragma: no cover (checked above)
            raise InvalidInputError(f"an entry exists already: {exc}") from None
        if tag_rows:
            conn.executemany("INSERT INTO tags VALUES (?, ?)", tag_rows)
        if skill_rows:
            conn.executemany("INSERT INTO skills VALUES (?, ?, ?, ?)", skill_rows)
        return versions

    def add_skill(self, name: str, memory, *, skill: str = "default", version=None) -> None:
        """Attach (or replace) the skill memory ``skill`` of entry ``name`` (newest version)."""
        ((s, text),) = _skill_rows({skill: memory})

        def put(conn):
            pid = self._row_id(conn, name, version)
            conn.execute(
                "INSERT OR REPLACE INTO skills VALUES (?, ?, ?, ?)", (pid, s, text, _digest(text))
            )

        self._write(put)

    # -- reading ---------------------------------------------------------------------------
    def _row_id(self, conn, name, version):
        version = _version(version)
        if version is None:
            row = conn.execute(
                "SELECT id FROM primitives WHERE name = ? ORDER BY version DESC LIMIT 1", (name,)
            ).fetchone()
        else:
            row = conn.execute(
                "SELECT id FROM primitives WHERE name = ? AND version = ?", (name, version)
            ).fetchone()
        if row is None:
            which = name if version is None else f"{name}@{version}"
            raise KeyError(f"library {str(self.path)!r} has no entry {which!r}")
        return row[0]

    def _stored(self, name, version):
        pid = self._row_id(self._conn, name, version)
        return self._conn.execute(
            "SELECT name, version, codec, body, arrays, sha256 FROM primitives WHERE id = ?",
            (pid,),
        ).fetchone()

    def get(self, name: str, version: int | None = None):
        """The model stored as ``name`` (the newest version unless ``version`` is given).

        Raises
        ------
        KeyError
            If there is no such entry.
        ModelFormatError
            If the stored row is damaged (names the entry).
        """
        return self._decode(*self._stored(name, version))

    def _where(self, name, version) -> str:
        return f"library entry {name}@{version} in {str(self.path)!r}"

    def _document(self, name, version, codec, body, arrays, digest):
        """The checked ``to_dict()`` document of a stored row."""
        where = self._where(name, version)
        if codec == RECORD:
            if not isinstance(body, str) or not isinstance(arrays, bytes | None):
                raise ModelFormatError(f"{where} holds no model record")
            actual = _row_digest(RECORD, body, arrays or b"")
        elif codec == TEXT:
            if not isinstance(body, str):
                raise ModelFormatError(f"{where} holds no model text")
            actual = _digest(body)
        else:
            raise ModelFormatError(f"{where} has an unknown codec {codec!r}")
        if actual != digest:
            raise ModelFormatError(
                f"{where} was changed outside dmpkit (truncated or edited): its SHA-256 "
                "does not match the stored one"
            )
        if codec == RECORD:
            return _decode_record(body, arrays, where)
        return _decode_text(body, where)

    def _decode(self, name, version, codec, body, arrays, digest):
        data = self._document(name, version, codec, body, arrays, digest)
        return _from_dict(data, self._where(name, version))

    def _row_text(self, name, version, codec, body, arrays, digest, *, check=False) -> str:
        data = self._document(name, version, codec, body, arrays, digest)
        if check:  # a valid model, which dmpkit.load will read
            _from_dict(data, self._where(name, version))
        return body if codec == TEXT else _dumps(data)

    def model_text(self, name: str, version: int | None = None) -> str:
        """The JSON text of a stored model, exactly as :func:`dmpkit.io.save` writes it
        (without the final newline); ModelFormatError if the row is damaged."""
        return self._row_text(*self._stored(name, version))

    def entry(self, name: str, version: int | None = None) -> Entry:
        """Metadata of ``name`` (newest version unless ``version`` is given)."""
        pid = self._row_id(self._conn, name, version)
        return self._entries("WHERE p.id = ?", (pid,))[0]

    def skill(self, name: str, skill: str = "default", version: int | None = None):
        """The :class:`~dmpkit.memory.skill.SkillMemory` ``skill`` of entry ``name``;
        ModelFormatError naming it if it was changed outside dmpkit."""
        pid = self._row_id(self._conn, name, version)
        row = self._conn.execute(
            "SELECT p.name, p.version, s.memory, s.sha256 FROM skills s JOIN primitives p "
            "ON p.id = s.primitive WHERE s.primitive = ? AND s.name = ?",
            (pid, skill),
        ).fetchone()
        if row is None:
            raise KeyError(f"library entry {name!r} has no skill memory {skill!r}")
        return _skill_memory(f"{row[0]}@{row[1]}", skill, row[2], row[3])

    def _entries(self, where="", params=(), order="ORDER BY p.name, p.version"):
        sql = f"SELECT {_ENTRY_COLUMNS} FROM primitives p {where} {order}"
        rows = self._conn.execute(sql, params).fetchall()
        vector = _vector
        out = [
            _entry(
                (
                    r[0],
                    r[1],
                    r[2],
                    tuple(r[3].split("\x1f")) if r[3] else (),
                    r[4],
                    r[5],
                    r[6],
                    r[7],
                    vector(r[8]),
                    vector(r[9]),
                    tuple(sorted(r[10].split("\x1f"))) if r[10] else (),
                )
            )
            for r in rows
        ]
        damaged = _damaged(rows, 8, 9, 11)
        if damaged:  # recovered from their models (or, with a warning, what is readable)
            for i, r in enumerate(rows):
                if r[11] in damaged:
                    out[i] = self._entry_of_damaged(r)
        return out

    def _entry_of_damaged(self, r) -> Entry:
        """The entry of an ``_entries`` row whose start/goal columns are not sound."""
        start, goal = self._listed_vectors(r[11], r[8], r[9])
        tags = tuple(r[3].split("\x1f")) if r[3] else ()
        skills = tuple(sorted(r[10].split("\x1f"))) if r[10] else ()
        return _entry((*r[:3], tags, *r[4:8], start, goal, skills))

    def _recover_vectors(self, pid) -> tuple[bytes | None, bytes | None]:
        """The start and goal BLOBs :meth:`add` writes for row ``pid``, from its model
        (digest-checked: ModelFormatError naming the entry if the model is damaged too)."""
        row = self._conn.execute(
            "SELECT name, version, codec, body, arrays, sha256 FROM primitives WHERE id = ?",
            (pid,),
        ).fetchone()
        model = self._decode(*row)
        return (
            _vector_blob(getattr(model, "start", None)),
            _vector_blob(getattr(model, "goal", None)),
        )

    def _label(self, pid) -> str:
        name, version = self._conn.execute(
            "SELECT name, version FROM primitives WHERE id = ?", (pid,)
        ).fetchone()
        return self._where(name, version)

    def _both_damaged(self, pid, exc) -> str:
        """The message of a row whose start/goal and model are both damaged."""
        where = self._label(pid)
        reason = str(exc).removeprefix(where).lstrip(": ")
        return f"{where}: its stored start/goal are damaged, and so is its model ({reason})"

    def _listed_vectors(self, pid, start, goal):
        """The start and goal an entry with damaged columns lists: its model's, or (model
        damaged too) what is readable of the columns, with a DmpkitWarning naming it."""
        try:
            start, goal = self._recover_vectors(pid)
        except ModelFormatError as exc:
            _warn(f"{self._both_damaged(pid, exc)}; listed without them")
            start = start if _finite(start) else None
            goal = goal if _finite(goal) else None
        return _vector(start), _vector(goal)

    def list(self, *, latest: bool = False) -> list[Entry]:
        """Every entry (metadata only), by name and version; ``latest``: newest versions only."""
        if latest:
            return self._entries(
                "WHERE p.version = (SELECT max(version) FROM primitives q WHERE q.name = p.name)"
            )
        return self._entries()

    def __len__(self) -> int:
        return self._conn.execute("SELECT count(*) FROM primitives").fetchone()[0]

    def names(self) -> list[str]:
        return [
            r[0] for r in self._conn.execute("SELECT DISTINCT name FROM primitives ORDER BY name")
        ]

    def query(
        self,
        *,
        tag: str | Sequence[str] | None = None,
        object: str | None = None,
        frame: str | None = None,
        start=None,
        goal=None,
        k: int | None = None,
    ) -> list[Entry]:
        """Entries matching all the given criteria.

        Parameters
        ----------
        tag : str or sequence of str, optional
            Entries carrying every one of these tags (through the index on ``(tag,
            primitive)``).
        object, frame : str, optional
        start, goal : array_like, optional
            Rank by the distance ``sqrt(|s - start|^2 + |g - goal|^2)`` between the entry's
            (flattened) start and goal and the given ones, nearest first (ties by name and
            version); entries whose start/goal have another length, or that have none, are
            left out. If entries match the other criteria but none has the given start's or
            goal's dimension, InvalidInputError says so (a silent empty answer would hide a
            wrong target); if no entry matches them, the answer is empty.
        k : int, optional
            At most ``k`` entries.
        """
        clauses, params = [], []
        for t in _tags(tag, blank=True):  # a lookup: finds what an older dmpkit stored
            clauses.append("p.id IN (SELECT primitive FROM tags WHERE tag = ?)")
            params.append(t)
        for column, value in (("object", object), ("frame", frame)):
            if value is not None:
                clauses.append(f"p.{column} = ?")
                params.append(_text(value, column, blank=True))
        where = "WHERE " + " AND ".join(clauses) if clauses else ""
        if k is not None and (isinstance(k, bool) or not isinstance(k, int) or k < 1):
            raise InvalidInputError(f"k must be a positive integer, got {k!r}")
        if start is None and goal is None:
            entries = self._entries(where, params)
            return entries if k is None else entries[:k]
        return self._nearest(where, params, start, goal, k)

    def _nearest(self, where, params, start, goal, k):
        """Rank by distance in one vectorized pass over the stored float64 start/goal BLOBs;
        only the ``k`` nearest become entries.

        Rows whose start/goal columns are damaged (see :func:`_damaged`) are ranked by their
        model's start/goal (digest-checked); a row whose model is damaged too is left out
        with a DmpkitWarning naming it."""
        import numpy as np

        from .._checks import as_array

        targets = [  # (column of the rows below, target)
            (column, as_array(v, key, ndim=1).ravel())
            for column, key, v in ((1, "start", start), (2, "goal", goal))
            if v is not None
        ]
        rows = self._conn.execute(
            f"SELECT p.id, p.start, p.goal FROM primitives p {where} ORDER BY p.name, p.version",
            params,
        ).fetchall()
        damaged = _damaged(rows, 1, 2, 0)
        if damaged:
            rows = self._ranked_vectors(rows, damaged)
        kept, d2 = self._distances(rows, targets)
        if not kept:
            return []
        order = np.argsort(d2, kind="stable")[:k]
        ids = [kept[i][0] for i in order]
        found = {}
        for i in range(0, len(ids), 500):
            chunk = sorted(ids[i : i + 500])
            marks = ",".join("?" * len(chunk))
            entries = self._entries(f"WHERE p.id IN ({marks})", chunk, order="ORDER BY p.id")
            found.update(zip(chunk, entries, strict=True))
        return [found[i] for i in ids]

    def _ranked_vectors(self, rows, damaged):
        """``rows`` (id, start, goal) with those whose id is in ``damaged`` given their
        model's start and goal, or left out (with a DmpkitWarning) if the model is damaged."""
        out = []
        for row in rows:
            if row[0] in damaged:
                try:
                    row = (row[0], *self._recover_vectors(row[0]))
                except ModelFormatError as exc:
                    _warn(
                        f"{self._both_damaged(row[0], exc)}; left out of the nearest-neighbour "
                        "query"
                    )
                    continue
            out.append(row)
        return out

    @staticmethod
    def _distances(rows, targets):
        """``(rows kept, squared distances)``: the rows whose start/goal have the targets'
        lengths, and ``|s - start|^2 + |g - goal|^2`` of each (InvalidInputError if there are
        rows but none comparable)."""
        import numpy as np

        for column, target in targets:  # same length as the target only
            size = 8 * target.size
            kept = [r for r in rows if type(r[column]) is bytes and len(r[column]) == size]
            if rows and not kept:  # models to rank, but none comparable: a mistake, say so
                key = "start" if column == 1 else "goal"
                sizes = sorted({len(r[column]) // 8 for r in rows if type(r[column]) is bytes})
                have = (
                    f"the {len(rows)} entries it applies to have {key}s of "
                    f"{' or '.join(map(str, sizes))} values"
                    if sizes
                    else f"none of the {len(rows)} entries it applies to has a {key}"
                )
                raise InvalidInputError(
                    f"{key} has {target.size} values, but {have}: no stored model has the "
                    f"{key}'s dimension"
                )
            rows = kept
        d2 = np.zeros(len(rows))
        for column, target in targets:
            values = np.frombuffer(b"".join(r[column] for r in rows), dtype="<f8")
            d2 += np.sum((values.reshape(len(rows), target.size) - target) ** 2, axis=1)
        return rows, d2

    def load_all(self) -> LoadReport:
        """Load every model and skill memory, and check every stored start/goal; what is
        damaged is collected in the report (``errors``, ``skill_errors``,
        ``vector_errors``; see :class:`LoadReport`) instead of raising."""
        report = LoadReport()
        rows = self._conn.execute(
            "SELECT name, version, codec, body, arrays, sha256, id, start, goal FROM primitives "
            "ORDER BY name, version"
        ).fetchall()
        for row in rows:
            key = (row[0], row[1])
            try:
                model = report.models[key] = self._decode(*row[:6])
            except ModelFormatError as exc:
                report.errors[key] = exc
                model = None
            start, goal = row[7], row[8]
            if model is not None:
                expected = tuple(_vector_blob(getattr(model, a, None)) for a in ("start", "goal"))
                if (start, goal) != expected:
                    read = (
                        "reads take them from its model (digest-checked) instead"
                        if not (_sound(start, goal) and _finite(start) and _finite(goal))
                        else "they look well-formed, so queries rank by these stored values"
                    )
                    report.vector_errors[key] = ModelFormatError(
                        f"{self._where(*key)}: its stored start/goal (the columns the "
                        "nearest-neighbour query ranks by) are not its model's (changed "
                        f"outside dmpkit); {read}"
                    )
            elif not (_sound(start, goal) and _finite(start) and _finite(goal)):
                report.vector_errors[key] = ModelFormatError(
                    f"{self._where(*key)}: its stored start/goal are damaged, and so is its "
                    "model: it cannot be ranked by the nearest-neighbour query"
                )
        for name, version, s, text, digest in self._conn.execute(
            "SELECT p.name, p.version, s.name, s.memory, s.sha256 FROM skills s JOIN "
            "primitives p ON p.id = s.primitive ORDER BY p.name, p.version, s.name"
        ):
            key = (name, version, s)
            try:
                report.skills[key] = _skill_memory(f"{name}@{version}", s, text, digest)
            except ModelFormatError as exc:
                report.skill_errors[key] = exc
        return report

    # -- deleting --------------------------------------------------------------------------
    def delete(self, name: str, version: int | None = None) -> int:
        """Delete ``name`` (every version, or only ``version``); returns how many rows went."""
        version = _version(version)

        def remove(conn):
            if version is None:
                cur = conn.execute("DELETE FROM primitives WHERE name = ?", (name,))
            else:
                cur = conn.execute(
                    "DELETE FROM primitives WHERE name = ? AND version = ?", (name, version)
                )
            return cur.rowcount

        n = self._write(remove)
        if n == 0:
            raise KeyError(f"library {str(self.path)!r} has no entry {name!r}")
        return n

    # -- export / import -------------------------------------------------------------------
    def export(self, folder, *, overwrite: bool = False) -> list[Path]:
        """Write every entry to ``folder`` as JSON files; returns the files written.

        Each model goes to ``<name>@<version>.json`` with exactly the bytes
        :func:`dmpkit.io.save` writes (so :func:`dmpkit.load` reads it), each skill memory to
        ``<name>@<version>.skill.<skill>.json``, and the metadata to ``library.json``, which
        lists every file. In file names the name (and skill name) is percent-encoded: every
        UTF-8 byte other than letters, digits and ``-_.`` (``%`` and ``@`` included) as
        ``%XX``, and a leading ``.`` as ``%2E``; so two entries never share a file (of two
        names equal but for case, the second gets ``~`` and a hash of its name, for
        case-insensitive file systems; a long name is shortened the same way).

        Every model is checked first (digest, record, loader): a damaged row raises
        ModelFormatError naming it, and nothing is written.

        Parameters
        ----------
        folder : str or Path
            Created if absent; a path that is a file raises InvalidInputError.
        overwrite : bool, default False
            Without it, a folder holding ``library.json`` or any file the export would write
            is refused (InvalidInputError; nothing is written). With it, those files are
            replaced, and the files that the previous export's ``library.json`` listed and
            this one does not write (entries deleted since) are removed; no other file in the
            folder is touched.
        """
        return self._export(folder, overwrite, "pass overwrite=True")

    def _export(self, folder, overwrite, hint) -> list[Path]:
        """:meth:`export`; ``hint`` says how to ask for overwriting (the CLI's flag)."""
        folder = Path(folder)
        if folder.exists() and not folder.is_dir():
            raise InvalidInputError(f"export folder {str(folder)!r} is a file, not a folder")
        manifest_path = folder / "library.json"
        previous = _previous_export(manifest_path) if manifest_path.exists() else None
        if previous is not None and not overwrite:
            raise InvalidInputError(f"{str(manifest_path)!r} exists; {hint} to replace the export")
        rows = self._conn.execute(
            "SELECT id, name, version, kind, object, frame, created, source, codec, body, "
            "arrays, sha256 FROM primitives ORDER BY name, version"
        ).fetchall()
        tags = {}
        for pid, tag in self._conn.execute("SELECT primitive, tag FROM tags ORDER BY tag"):
            tags.setdefault(pid, []).append(tag)
        skills = {}
        for pid, s, text, digest in self._conn.execute(
            "SELECT primitive, name, memory, sha256 FROM skills ORDER BY name"
        ):
            skills.setdefault(pid, []).append((s, text, digest))
        files = _export_names(rows, skills)
        outputs, entries = [], []  # everything is checked before anything is written
        for pid, name, version, kind, obj, frame, created, source, *stored in rows:
            label = f"{name}@{version}"
            text = self._row_text(name, version, *stored, check=True)
            model_file = files[(pid, None)]
            outputs.append((model_file, text + "\n"))
            skill_files = {}
            for s, s_text, s_digest in skills.get(pid, []):
                _skill_memory(label, s, s_text, s_digest)  # damaged: ModelFormatError
                fname = files[(pid, s)]
                outputs.append((fname, s_text + "\n"))
                skill_files[s] = fname
            entries.append(
                {
                    "name": name,
                    "version": version,
                    "kind": kind,
                    "tags": tags.get(pid, []),
                    "object": obj,
                    "frame": frame,
                    "created": created,
                    "source": source,
                    "file": model_file,
                    "sha256": _digest(text + "\n"),
                    "skills": skill_files,
                }
            )
        manifest = {"format": EXPORT_FORMAT, "version": 1, "entries": entries}
        outputs.append(("library.json", json.dumps(manifest, indent=1) + "\n"))
        if not overwrite:
            present = [f for f, _ in outputs if (folder / f).exists()]
            if present:
                raise InvalidInputError(
                    f"{str(folder)!r} already holds {len(present)} of the files the export "
                    f"would write ({present[0]!r}, ...); {hint} to replace them"
                )
        folder.mkdir(parents=True, exist_ok=True)
        # every file is written in full to a temporary file of its own first; only when all
        # are written are they renamed into place, library.json last, so a failed write
        # (disk full, a kill) leaves the folder as it was and no temporary file behind
        staged = []
        try:
            for fname, text in outputs:
                staged.append((stage_text(folder, fname, text), folder / fname))
        except BaseException:
            for tmp, _ in staged:
                tmp.unlink(missing_ok=True)
            raise
        written = []
        for tmp, path in staged:
            os.replace(tmp, path)
            written.append(path)
        new = {f.casefold() for f, _ in outputs}
        for fname in previous or ():
            path = folder / fname
            if fname.casefold() not in new and path.is_file():
                path.unlink()
        return written

    def import_folder(self, folder, *, replace: bool = False) -> LoadReport:
        """Add the entries of a folder written by :meth:`export` (one transaction).

        Model files are validated by loading them and stored so that a later export writes
        them byte for byte: as a record when the file is the save-format text of its model
        (what :func:`dmpkit.io.save` and :meth:`export` write), verbatim otherwise. An entry
        whose name and version exist already raises InvalidInputError unless
        ``replace=True``. A damaged file raises ModelFormatError naming it, and nothing is
        imported.

        Returns
        -------
        LoadReport
            The imported models by (name, version).
        """
        staged, report = _read_export(folder)
        self._import_staged(staged, replace)
        return report

    def _import_staged(self, staged, replace: bool) -> None:
        with self.transaction():
            if replace:
                self._conn.executemany(
                    "DELETE FROM primitives WHERE name = ? AND version = ?",
                    [(p.name, p.version) for p in staged if p.version is not None],
                )
            self._insert(staged)


def _read_export(folder):
    """``(pending entries, LoadReport)`` of an exported folder, every file validated (see
    :meth:`Library.import_folder`); reads only, so a failure leaves every library as it was."""
    from .skill import SkillMemory

    folder = Path(folder)
    if not folder.exists():
        raise InvalidInputError(f"import folder {str(folder)!r} does not exist")
    if not folder.is_dir():
        raise InvalidInputError(f"import folder {str(folder)!r} is a file, not a folder")
    manifest_path = folder / "library.json"
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InvalidInputError(
            f"{str(folder)!r} has no library.json manifest (not a folder written by "
            "Library.export / `dmpkit library export`)"
        ) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFormatError(f"{str(manifest_path)!r} is not valid JSON: {exc}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != EXPORT_FORMAT:
        raise ModelFormatError(f"{str(manifest_path)!r} is not a dmpkit library export")
    if manifest.get("version") != 1:
        raise ModelFormatError(
            f"{str(manifest_path)!r} has export version {manifest.get('version')!r} (expected 1)"
        )
    entries = manifest.get("entries")
    if not isinstance(entries, list):
        raise ModelFormatError(f"{str(manifest_path)!r} lacks a list of entries")
    report = LoadReport()
    staged = []
    for j, e in enumerate(entries):
        where = f"{str(manifest_path)!r} entry {j}"
        if not isinstance(e, dict):
            raise ModelFormatError(f"{where} is not an object")
        try:
            name = _text(e.get("name"), "name", optional=False, blank=True)
            version = _version(e.get("version"))
            file = _text(e.get("file"), "file", optional=False)
        except InvalidInputError as exc:
            raise ModelFormatError(f"{where}: {exc}") from None
        path = _inside(folder, file, where)
        raw = path.read_bytes()
        if "sha256" in e and hashlib.sha256(raw).hexdigest() != e["sha256"]:
            raise ModelFormatError(f"{str(path)!r} does not match its SHA-256 in the manifest")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ModelFormatError(f"{str(path)!r} is not UTF-8 text") from None
        text = text[:-1] if text.endswith("\n") else text
        data = _decode_text(text, repr(str(path)))
        model = _from_dict(data, repr(str(path)))
        codec, body, arrays = _encode(data) if _dumps(data) == text else (TEXT, text, None)
        if codec == TEXT:
            body = text  # stored byte for byte
        skills = {}
        for s, fname in (e.get("skills") or {}).items():
            spath = _inside(folder, fname, where)
            s_text = spath.read_text(encoding="utf-8")
            s_text = s_text[:-1] if s_text.endswith("\n") else s_text
            try:
                SkillMemory.from_dict(json.loads(s_text))
            except (json.JSONDecodeError, ModelFormatError) as exc:
                raise ModelFormatError(f"{str(spath)!r}: {exc}") from None
            skills[s] = s_text
        try:
            pending = _Pending(
                name=name,
                model=model,
                tags=e.get("tags"),
                object=e.get("object"),
                frame=e.get("frame"),
                source=e.get("source"),
                version=version,
                created=e.get("created") or None,
                kind=e.get("kind") or type(model).__name__,
                record=(codec, body, arrays, _row_digest(codec, body, arrays)),
                skill_texts=skills,
                stored=True,
            )
        except InvalidInputError as exc:
            raise ModelFormatError(f"{where}: {exc}") from None
        staged.append(pending)
        report.models[(name, version)] = model
    return staged, report


def _add_arguments(item) -> dict:
    """:meth:`Library.add_many`'s item as keyword arguments of :class:`_Pending`."""
    t = type(item)
    if (t is tuple or t is list) and 2 <= len(item) <= 3:  # the common case first
        kwargs = {"name": item[0], "model": item[1]}
        if len(item) == 3:
            options = item[2]
            if not isinstance(options, Mapping) or "name" in options or "model" in options:
                raise InvalidInputError("options must be a dict of add()'s keyword arguments")
            kwargs.update(options)
    elif isinstance(item, Mapping):
        kwargs = dict(item)
        missing = [k for k in ("name", "model") if k not in kwargs]
        if missing:
            raise InvalidInputError(f"lacks {' and '.join(missing)}")
    else:
        raise InvalidInputError(
            f"must be (name, model), (name, model, options) or a dict, got {type(item).__name__}"
        )
    if not _ADD_KEYS.issuperset(kwargs):
        unknown = sorted(set(kwargs) - _ADD_KEYS)
        raise InvalidInputError(f"unknown arguments {unknown} (add() takes {sorted(_ADD_KEYS)})")
    return kwargs


def _newest_versions(conn, names) -> dict[str, int]:
    """``{name: newest stored version}`` of those of ``names`` that are stored."""
    names, out = list(names), {}
    for i in range(0, len(names), 500):
        chunk = names[i : i + 500]
        marks = ",".join("?" * len(chunk))
        out.update(
            conn.execute(
                f"SELECT name, max(version) FROM primitives WHERE name IN ({marks}) GROUP BY name",
                chunk,
            )
        )
    return out


class _Transaction:
    def __init__(self, lib: Library):
        self.lib = lib

    def __enter__(self):
        lib = self.lib
        if lib.readonly:
            raise InvalidInputError(f"library {str(lib.path)!r} is open read-only")
        if lib._depth == 0:
            lib._retry(lambda: lib._conn.execute("BEGIN IMMEDIATE"))
        lib._depth += 1
        return lib

    def __exit__(self, exc_type, exc, tb):
        lib = self.lib
        lib._depth -= 1
        if lib._depth == 0:
            lib._conn.execute("ROLLBACK" if exc_type else "COMMIT")
        return False


def _skill_rows(skills) -> list[tuple[str, str]]:
    if not skills:
        return []
    if not isinstance(skills, dict):
        raise InvalidInputError("skills must be a dict of name -> SkillMemory")
    out = []
    for s, memory in skills.items():
        _text(s, "skill name", optional=False)
        to_dict = getattr(memory, "to_dict", None)
        if to_dict is None:
            raise InvalidInputError(f"skills[{s!r}] must be a SkillMemory")
        out.append((s, _dumps(to_dict())))
    return out


_SAFE = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_.")
#: longest file stem export writes (file systems allow 255 bytes a name; the suffixes
#: ``.skill.<skill>.json`` of a skill memory's file are hashed down to fit as well)
_MAX_STEM = 120


def _escape(text: str) -> str:
    """``text`` percent-encoded: every UTF-8 byte outside letters, digits, ``-_.`` as ``%XX``
    (so ``%`` and ``@`` are encoded too), and a leading ``.`` as ``%2E`` (no hidden files).

    Injective: the encoding decodes back to ``text`` (every ``%`` starts a code, the other
    characters stand for themselves), so two different texts never get one file name.
    """
    out = [ch if ch in _SAFE else "".join(f"%{b:02X}" for b in ch.encode("utf-8")) for ch in text]
    if out and out[0] == ".":
        out[0] = "%2E"
    return "".join(out)


def _short(stem: str) -> str:
    """``stem`` if it is at most :data:`_MAX_STEM` characters, else its first characters
    and ``~`` with 32 hex digits of its SHA-256 (``~`` is never part of an escaped name, so a
    shortened stem never equals an unshortened one)."""
    if len(stem) <= _MAX_STEM:
        return stem
    return stem[: _MAX_STEM - 33] + "~" + hashlib.sha256(stem.encode("utf-8")).hexdigest()[:32]


def _file_stem(name: str, version: int) -> str:
    """The export file stem of entry ``name@version``: ``<escaped name>@<version>``.

    The ``@`` is the only unescaped one, and the version is digits, so different entries
    never share a stem, and no model file (``<stem>.json``) equals a skill memory's
    (``<stem>.skill.<escaped skill>.json``) or ``library.json``."""
    return _short(f"{_escape(name)}@{version}")


def _suffix(identity: str) -> str:
    """``~`` and 12 hex digits of the SHA-256 of ``identity`` (what tells apart two files
    whose names are equal but for case)."""
    return "~" + hashlib.sha256(identity.encode("utf-8")).hexdigest()[:12]


def _export_names(rows, skills) -> dict:
    """``{(row id, None or skill): file name}`` for an export, refusing a clash.

    The escaping is injective, but a case-insensitive file system (macOS, Windows) sees
    ``A@1.json`` and ``a@1.json`` as one file: the second of two names equal but for case
    gets ``~`` and a hash of its exact name (:func:`_suffix`). A clash even then (which would
    need a SHA-256 collision) raises InvalidInputError: export never writes one entry's file
    over another's.
    """
    names, taken = {}, {"library.json": "the manifest"}

    def claim(make, identity, what):
        fname = make("")
        if fname.casefold() in taken:
            fname = make(_suffix(identity))
        if fname.casefold() in taken:
            raise InvalidInputError(
                f"export: {what} and {taken[fname.casefold()]} would both be written to "
                f"{fname!r}; rename one of them"
            )
        taken[fname.casefold()] = what
        return fname

    for pid, name, version, *_ in rows:
        label = f"{name}@{version}"
        stem = _file_stem(name, version)
        model_file = claim(lambda x, stem=stem: f"{_short(stem + x)}.json", label, label)
        names[(pid, None)] = model_file
        stem = model_file[: -len(".json")]
        for s, *_ in skills.get(pid, []):
            names[(pid, s)] = claim(
                lambda x, s=s, stem=stem: f"{stem}.skill.{_short(_escape(s) + x)}.json",
                s,
                f"{label} skill {s!r}",
            )
    return names


def _previous_export(manifest_path: Path) -> list[str]:
    """The files an earlier export's manifest lists (plain names inside its folder); a
    ``library.json`` that is not a dmpkit export is refused (never replaced)."""
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InvalidInputError(
            f"{str(manifest_path)!r} is not a dmpkit library export ({exc}); not replacing it"
        ) from None
    if not isinstance(manifest, dict) or manifest.get("format") != EXPORT_FORMAT:
        raise InvalidInputError(
            f"{str(manifest_path)!r} is not a dmpkit library export; not replacing it"
        )
    out = []
    for e in manifest.get("entries") or []:
        if isinstance(e, dict):
            out.append(e.get("file"))
            skills = e.get("skills")
            out.extend(skills.values() if isinstance(skills, dict) else ())
    return [
        f
        for f in out
        if isinstance(f, str)
        and f.endswith(".json")
        and f != "library.json"
        and "/" not in f
        and "\\" not in f
        and f not in (".", "..")
    ]


def _inside(folder: Path, name, where) -> Path:
    if not isinstance(name, str) or "/" in name or "\\" in name or name in ("", ".", ".."):
        raise ModelFormatError(f"{where}: file name {name!r} must be a plain file in the folder")
    path = folder / name
    if not path.is_file():
        raise ModelFormatError(f"{where}: {str(path)!r} does not exist")
    return path

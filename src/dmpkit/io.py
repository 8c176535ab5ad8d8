"""Model files and demonstration files.

Model files are JSON (no pickle, nothing is executed on load) with a format name and version:

.. code-block:: json

    {"format": "dmpkit.dmp", "version": 1, "hyperparameters": {...},
     "weights": [[...], ...], "defaults": {"start": [...], "goal": [...], ...}}

The envelope, the strict field checks and the registry of model kinds are in
:mod:`dmpkit.modelformat`; each model class writes and reads its own fields (``to_dict`` /
``from_dict``), so this module knows no model class. Floats are written with ``repr``
precision, so a save/load round trip is exact.
Demonstrations are read from CSV (a header line is optional; the first column is time), NPY
(a table of rows ``[t, y_1, ..., y_D]``), NPZ (arrays ``t`` and ``y``) or JSON (``{"t": [...],
"y": [[...], ...]}`` or a list of rows).
"""

from __future__ import annotations

import io
import json
import warnings
import zipfile
from pathlib import Path

import numpy as np

from . import modelformat
from ._atomic import write_text
from .errors import InvalidInputError, ModelFormatError
from .modelformat import VERSION, dumps, loads
from .trajectory import Trajectory

__all__ = [
    "VERSION",
    "save",
    "load",
    "read_demonstration",
    "write_trajectory_csv",
]


def save(model, path, *, overwrite: bool = False) -> None:
    """Write ``model`` (anything with ``to_dict``) to ``path`` as JSON.

    An existing file is never replaced unless ``overwrite=True`` (a bool); the file is
    written to a new temporary file beside it first and moved into place, so a crash leaves
    no half-written model and no other file is touched (:mod:`dmpkit._atomic`).
    """
    path = Path(path)
    overwrite = _flag(overwrite, "overwrite")
    if not callable(getattr(model, "to_dict", None)):
        raise InvalidInputError(
            f"model must be a dmpkit model (DMP, RhythmicDMP, a dmpkit.learning model, ...), "
            f"got a {type(model).__name__}"
        )
    if path.exists() and not overwrite:
        raise InvalidInputError(f"path {str(path)!r} exists; pass overwrite=True to replace it")
    write_text(path, dumps(model))


def load(path):
    """Read a model written by :func:`save`, of whatever registered kind it is.

    Raises
    ------
    ModelFormatError
        If the file is not JSON or not a valid dmpkit model.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ModelFormatError(f"{str(path)!r} is not a text (JSON) file") from None
    return loads(text, repr(str(path)))


# -- the per-kind names of before the model classes owned their format (kept for callers) ---
FORMAT = "dmpkit.dmp"
RHYTHMIC_FORMAT = "dmpkit.rhythmic_dmp"
MANIFOLD_FORMAT = "dmpkit.manifold_dmp"
_reject_constant = modelformat._reject_constant


def _to_dict(model) -> dict:
    """``model.to_dict()``."""
    return model.to_dict()


def _loader_of(kind):
    def from_dict(data):
        modelformat.check_envelope(data, kind)
        return modelformat.from_dict(data)

    from_dict.__name__ = from_dict.__qualname__ = {
        FORMAT: "dmp_from_dict",
        RHYTHMIC_FORMAT: "rhythmic_from_dict",
        MANIFOLD_FORMAT: "manifold_from_dict",
    }[kind]
    from_dict.__doc__ = f"Rebuild a model of format {kind!r} (its class's ``from_dict``)."
    return from_dict


dmp_to_dict = rhythmic_to_dict = manifold_to_dict = _to_dict
dmp_from_dict = _loader_of(FORMAT)
rhythmic_from_dict = _loader_of(RHYTHMIC_FORMAT)
manifold_from_dict = _loader_of(MANIFOLD_FORMAT)


def read_demonstration(path, *, columns: int | None = None) -> Trajectory:
    """Read one demonstration: CSV/TXT or NPY (rows ``[t, y_1, ..., y_D]``, first column
    time), NPZ (arrays ``t``, ``y``) or JSON (``{"t": [...], "y": [[...], ...]}`` or a list
    of rows).

    Parameters
    ----------
    path : str or Path
    columns : int, optional
        Use only the first ``columns`` position columns after the time column.
    """
    path = Path(path)
    if not path.exists():
        raise InvalidInputError(f"demonstration file {str(path)!r} does not exist")
    suffix = path.suffix.lower()
    name = repr(str(path))
    if suffix in (".npz", ".npy"):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                data = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise InvalidInputError(f"{name} is not a readable {suffix} file: {exc}") from None
        if suffix == ".npz":
            with data as f:
                if "t" not in f or "y" not in f:
                    raise InvalidInputError(f"{name} must hold arrays 't' and 'y'")
                try:
                    t, y = f["t"], f["y"]
                except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
                    raise InvalidInputError(f"{name}: its arrays cannot be read: {exc}") from None
        else:
            t, y = _rows(data, name)
    elif suffix == ".json":
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InvalidInputError(f"{name} is not JSON: {exc}") from None
        if isinstance(data, dict) and "t" in data and "y" in data:
            t, y = data["t"], data["y"]
        elif isinstance(data, list):
            try:
                rows = np.array(data, dtype=float)
            except (TypeError, ValueError) as exc:
                raise InvalidInputError(f"{name}: rows must be lists of numbers: {exc}") from None
            t, y = _rows(rows, name)
        else:
            raise InvalidInputError(
                f"{name} must be JSON {{'t': [...], 'y': [[...], ...]}} or a list of rows "
                "[t, y_1, ..., y_D]"
            )
    else:
        try:
            text = path.read_text(encoding="utf-8").strip().splitlines()
        except UnicodeDecodeError:
            raise InvalidInputError(
                f"{name} is not a text table (CSV/TXT); NPZ, NPY and JSON files are read by "
                "their suffix"
            ) from None
        if not text:
            raise InvalidInputError(f"{str(path)!r} is empty")
        delim = "," if "," in text[0] else None
        skip = 0
        try:
            [float(v) for v in text[0].replace(",", " ").split()]
        except ValueError:
            skip = 1  # header line
        try:
            with warnings.catch_warnings():  # "input contained no data": reported below
                warnings.simplefilter("ignore", UserWarning)
                arr = np.loadtxt(path, delimiter=delim, skiprows=skip, ndmin=2)
        except ValueError as exc:
            raise InvalidInputError(f"{str(path)!r} is not a numeric table: {exc}") from None
        if arr.size == 0:
            raise InvalidInputError(f"{str(path)!r} holds no numbers (only a header or comments)")
        if arr.shape[1] < 2:
            raise InvalidInputError(
                f"{str(path)!r} needs a time column and at least one position column"
            )
        t, y = arr[:, 0], arr[:, 1:]
    try:
        y = np.asarray(y, dtype=float)
        if columns is not None:
            y = y[:, :columns] if y.ndim == 2 else y
        return Trajectory(t, y)
    except (InvalidInputError, ValueError, TypeError) as exc:  # name the file, not only t/y
        raise InvalidInputError(f"demonstration file {str(path)!r}: {exc}") from None


def _rows(arr, name):
    """Time and positions from a table of rows ``[t, y_1, ..., y_D]``."""
    arr = np.asarray(arr)
    if arr.ndim != 2 or arr.shape[1] < 2:
        raise InvalidInputError(
            f"{name} must be a table of rows [t, y_1, ..., y_D] (a time column and at least "
            f"one position column), got shape {arr.shape}"
        )
    return arr[:, 0], arr[:, 1:]


def write_trajectory_csv(traj: Trajectory, path, *, overwrite: bool = False) -> None:
    """Write ``t, y, yd, ydd`` columns with a header line (atomically, as :func:`save`)."""
    path = Path(path)
    overwrite = _flag(overwrite, "overwrite")
    if path.exists() and not overwrite:
        raise InvalidInputError(f"path {str(path)!r} exists; pass overwrite=True to replace it")
    n = traj.t.shape[0]
    cols = [traj.t[:, None]]
    names = ["t"]
    for prefix, arr in (("y", traj.y), ("yd", traj.yd), ("ydd", traj.ydd)):
        flat = np.asarray(arr).reshape(n, -1)
        cols.append(flat)
        names += [f"{prefix}{i}" for i in range(flat.shape[1])]
    buffer = io.StringIO()
    np.savetxt(
        buffer, np.hstack(cols), delimiter=",", header=",".join(names), comments="", fmt="%.17g"
    )
    write_text(path, buffer.getvalue())


def _flag(value, name: str) -> bool:
    """A bool argument: ``overwrite="no"`` must not mean yes."""
    if not isinstance(value, bool | np.bool_):
        raise InvalidInputError(f"{name} must be True or False, got {value!r}")
    return bool(value)

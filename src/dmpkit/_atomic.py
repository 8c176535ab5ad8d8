"""Writing files so that nothing the user has is lost: complete or not at all.

A file is written in full to a new temporary file beside its target (a unique hidden name,
created exclusively, so no existing file is ever replaced by it), flushed to disk, and renamed
over the target (``os.replace``, atomic on POSIX and Windows). A crash or a failed write
leaves the target as it was and removes the temporary file; a kill between the two steps can
leave a hidden ``.<name>.<pid>.<random>.tmp`` file, never a half-written target.
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import InvalidInputError

__all__ = ["stage_text", "write_text"]


def stage_text(folder: Path, name: str, text: str) -> Path:
    """Write ``text`` (UTF-8, ``\\n`` line ends) to a new temporary file in ``folder`` named
    after ``name``; returns its path (rename it into place with ``os.replace``). The file is
    created with the mode ``open()`` would give (0o666 less the umask) and removed again if the
    write fails."""
    tmp = Path(folder) / f".{name[:40]}.{os.getpid()}.{os.urandom(6).hex()}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def write_text(path, text: str, *, what: str = "path") -> None:
    """Replace or create ``path`` with ``text`` atomically (see the module notes).

    Raises InvalidInputError naming ``what`` (the caller's argument) when ``path`` is a folder
    or its folder does not exist, instead of an OS error about the temporary name.
    """
    path = Path(path)
    if path.is_dir():
        raise InvalidInputError(f"{what} {str(path)!r} is a folder, not a file")
    folder = path.parent
    if not folder.is_dir():
        raise InvalidInputError(f"{what} {str(path)!r}: folder {str(folder)!r} does not exist")
    tmp = stage_text(folder, path.name, text)
    try:
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise

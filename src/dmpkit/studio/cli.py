"""``dmpkit studio [--port] [--folder] [--library FILE]``: start the studio (see :mod:`dmpkit.studio`)."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_parser"]


def _port(text: str) -> int:
    """``--port``: an integer in 1..65535 (argparse reports anything else as a usage error)."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer in 1..65535, got {text!r}") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"must be an integer in 1..65535, got {port}")
    return port


def _folder(text: str) -> str:
    """``--folder``: a folder, existing or to be created; an existing file is a usage error."""
    path = Path(text)
    for p in (path, *path.parents):  # the folder or one above it may be a file
        if p.exists():
            if not p.is_dir():
                if p == path:
                    raise argparse.ArgumentTypeError(f"{text!r} is a file, not a folder")
                raise argparse.ArgumentTypeError(
                    f"{text!r} cannot be a folder: {str(p)!r} is a file"
                )
            break
    return text


def add_parser(subparsers):
    """Add the ``studio`` command to ``subparsers`` (from ``add_subparsers``)."""
    from .app import DEFAULT_PORT

    p = subparsers.add_parser("studio", help="record and learn demonstrations in the browser")
    p.add_argument(
        "--port", type=_port, default=DEFAULT_PORT, help=f"1..65535, default {DEFAULT_PORT}"
    )
    p.add_argument("--host", default="127.0.0.1", help="default 127.0.0.1 (local only)")
    p.add_argument(
        "--folder",
        type=_folder,
        default=".",
        help="folder for saved models, created if absent (default: the current directory); "
        "nothing is written outside it and a file that is not a dmpkit model is never replaced",
    )
    p.add_argument(
        "--library",
        metavar="FILE",
        help="motion library file (dmpkit.memory.Library) to save into and open from",
    )
    p.set_defaults(func=cmd_studio)


def cmd_studio(args) -> int:
    from .app import serve

    serve(args.folder, host=args.host, port=args.port, library=args.library)
    return 0

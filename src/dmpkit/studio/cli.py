"""``dmpkit studio [--port] [--folder] [--library FILE]``: start the studio (see :mod:`dmpkit.studio`)."""

from __future__ import annotations

__all__ = ["add_parser"]


def add_parser(subparsers):
    """Add the ``studio`` command to ``subparsers`` (from ``add_subparsers``)."""
    from .app import DEFAULT_PORT

    p = subparsers.add_parser("studio", help="record and learn demonstrations in the browser")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"default {DEFAULT_PORT}")
    p.add_argument("--host", default="127.0.0.1", help="default 127.0.0.1 (local only)")
    p.add_argument("--folder", default=".", help="folder for saved models (never written outside)")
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

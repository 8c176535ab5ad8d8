"""``dmpkit library add|list|show|check|export|import|migrate``: the motion library from the
command line.

:func:`add_parser` adds the ``library`` command to the ``dmpkit`` parser's sub-parsers; each
sub-command sets ``func`` to a function of the parsed arguments returning an exit code.
"""

from __future__ import annotations

import sys

__all__ = ["add_parser"]


def add_parser(subparsers):
    """Add ``library`` and its sub-commands to ``subparsers`` (from ``add_subparsers``)."""
    lib = subparsers.add_parser("library", help="a motion library in one SQLite file")
    sub = lib.add_subparsers(dest="library_command", required=True)

    a = sub.add_parser("add", help="store a model file in the library")
    a.add_argument("library", help="library file (created if absent)")
    a.add_argument("model", help="model file written by dmpkit (JSON)")
    a.add_argument("--name", help="entry name (default: the model file's stem)")
    a.add_argument("--tags", nargs="+", default=[], help="tags")
    a.add_argument("--object", help="object the primitive applies to")
    a.add_argument("--frame", help="reference frame")
    a.add_argument("--source", help="where it came from (default: the model file)")
    a.add_argument("--version", type=int, help="version (default: the next one)")
    _waiting(a)
    a.set_defaults(func=cmd_add)

    ls = sub.add_parser("list", help="list the entries")
    ls.add_argument("library")
    ls.add_argument("--tag", nargs="+", help="only entries with all these tags")
    ls.add_argument("--latest", action="store_true", help="newest version of each name only")
    ls.set_defaults(func=cmd_list)

    sh = sub.add_parser("show", help="describe one entry")
    sh.add_argument("library")
    sh.add_argument("name")
    sh.add_argument("--version", type=int)
    sh.set_defaults(func=cmd_show)

    ck = sub.add_parser(
        "check", help="load every model and skill memory; list what is damaged (exit code 1)"
    )
    ck.add_argument("library")
    ck.set_defaults(func=cmd_check)

    ex = sub.add_parser("export", help="write every entry to a folder of JSON files")
    ex.add_argument("library")
    ex.add_argument("folder")
    ex.add_argument("--overwrite", action="store_true", help="replace an earlier export")
    ex.set_defaults(func=cmd_export)

    im = sub.add_parser("import", help="add the entries of an exported folder")
    im.add_argument("library")
    im.add_argument("folder")
    im.add_argument("--replace", action="store_true", help="replace entries that exist")
    _waiting(im)
    im.set_defaults(func=cmd_import)

    mg = sub.add_parser(
        "migrate", help="bring a library written by an older dmpkit to this schema (keeps a backup)"
    )
    mg.add_argument("library")
    _waiting(mg)
    mg.set_defaults(func=cmd_migrate)
    return lib


def _waiting(parser):
    """``--timeout`` and ``--retries`` of a command that writes (Library's arguments)."""
    parser.add_argument(
        "--timeout",
        type=float,
        default=30.0,
        help="seconds to wait for another process's write lock, each attempt (default 30)",
    )
    parser.add_argument(
        "--retries",
        type=int,
        default=8,
        help="further attempts when the library is still locked (default 8)",
    )


def _wait(args) -> dict:
    return {"timeout": args.timeout, "retries": args.retries}


def _open(path, **kwargs):
    from .library import Library

    return Library(path, **kwargs)


def _missing(exc) -> int:
    print(f"error: {exc.args[0]}", file=sys.stderr)
    return 2


def cmd_add(args) -> int:
    from pathlib import Path

    from .library import _text

    model = _load_model(args.model)
    # an empty --name is refused like any blank name (not replaced by the file's stem), and
    # before the library is opened, so a refused name creates no library file
    name = _text(
        Path(args.model).stem if args.name is None else args.name, "--name", optional=False
    )
    with _open(args.library, **_wait(args)) as lib:
        e = lib.add(
            name,
            model,
            tags=args.tags,
            object=args.object,
            frame=args.frame,
            source=args.source or str(args.model),
            version=args.version,
        )
    print(f"added {e.label} ({e.kind}) to {args.library}")
    return 0


def _load_model(path):
    """A model file of any kind the library stores, the ``dmpkit.learning`` ones included
    (that subpackage is imported only when the file's format names it)."""
    from pathlib import Path

    from ..errors import ModelFormatError
    from .library import _decode_text, _from_dict

    path = Path(path)
    where = repr(str(path))
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ModelFormatError(f"{where} is not a text (JSON) file") from None
    return _from_dict(_decode_text(text, where), where)


def cmd_list(args) -> int:
    with _open(args.library, readonly=True) as lib:
        entries = lib.query(tag=args.tag) if args.tag else lib.list(latest=args.latest)
        if args.tag and args.latest:
            newest = {e.name: e for e in entries}  # sorted by name, version: the last wins
            entries = list(newest.values())
    for e in entries:
        tags = ",".join(e.tags) or "-"
        print(f"{e.label}\t{e.kind}\ttags={tags}\tobject={e.object or '-'}\tcreated={e.created}")
    print(f"{len(entries)} entr{'y' if len(entries) == 1 else 'ies'}", file=sys.stderr)
    return 0


def cmd_show(args) -> int:
    with _open(args.library, readonly=True) as lib:
        try:
            e = lib.entry(args.name, args.version)
        except KeyError as exc:
            return _missing(exc)
        model = lib.get(e.name, e.version)  # raises ModelFormatError naming a damaged row
    rows = [
        ("entry", e.label),
        ("kind", e.kind),
        ("tags", ", ".join(e.tags) or "-"),
        ("object", e.object or "-"),
        ("frame", e.frame or "-"),
        ("created", e.created),
        ("source", e.source or "-"),
        ("dimensions", getattr(model, "n_dims", "-")),
        ("skill memories", ", ".join(e.skills) or "-"),
    ]
    duration = getattr(model, "duration", None)  # the learning models need not have one
    if isinstance(duration, int | float):
        rows.insert(-1, ("duration", f"{duration:.6g} s"))
    if e.start is not None:
        rows[7:7] = [("start", _vec(e.start)), ("goal", _vec(e.goal))]
    width = max(len(k) for k, _ in rows) + 2
    for key, value in rows:
        print(f"{key + ':':<{width}}{value}")
    return 0


def cmd_check(args) -> int:
    """Print one line per damaged model, skill memory or start/goal column (to stdout), and a
    summary (to stderr); exit code 0 if nothing is damaged, 1 otherwise."""
    import warnings

    with _open(args.library, readonly=True) as lib, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # what the warnings say, the report lists
        report = lib.load_all()
        n = len(lib)
    problems = [
        *(("model", exc) for exc in report.errors.values()),
        *(("skill memory", exc) for exc in report.skill_errors.values()),
        *(("start/goal", exc) for exc in report.vector_errors.values()),
    ]
    for what, exc in problems:
        print(f"damaged {what}: {exc}")
    print(
        f"{args.library}: {n} entr{'y' if n == 1 else 'ies'}, {len(report.models)} models and "
        f"{len(report.skills)} skill memories loaded; {len(report.errors)} damaged models, "
        f"{len(report.skill_errors)} damaged skill memories, {len(report.vector_errors)} "
        "damaged start/goal columns",
        file=sys.stderr,
    )
    return 1 if problems else 0


def _vec(values) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in values) + "]"


def cmd_export(args) -> int:
    with _open(args.library, readonly=True) as lib:
        files = lib._export(args.folder, args.overwrite, "pass --overwrite")
    print(f"wrote {len(files)} files to {args.folder}")
    return 0


def cmd_migrate(args) -> int:
    from pathlib import Path

    from ..errors import InvalidInputError

    if not Path(args.library).is_file():
        raise InvalidInputError(f"library: {args.library!r} does not exist")
    with _open(args.library, **_wait(args)) as lib:  # opening writable migrates
        backup = lib.backup_path
        n = len(lib.list())
    if backup is None:
        print(f"{args.library} is already at the current schema ({n} entries)")
    else:
        print(f"migrated {args.library} ({n} entries); the old file is kept as {backup}")
    return 0


def cmd_import(args) -> int:
    from .library import _read_export

    staged, report = _read_export(args.folder)  # first: a failure creates no library file
    with _open(args.library, **_wait(args)) as lib:
        lib._import_staged(staged, args.replace)
    print(f"imported {len(report.models)} entries into {args.library}")
    return 0

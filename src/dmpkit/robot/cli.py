"""``dmpkit sim SCENE [--gif] [-o DIR]``: run a robot scene and print what it measured.

The lead's ``dmpkit.cli`` calls :func:`add_parser` with its sub-parsers when the ``robot``
extra is installed. Registering the command imports neither pybullet nor Pinocchio; running
a scene does.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["add_parser", "SCENE_NAMES", "cmd_sim"]

#: the scenes ``dmpkit sim`` runs (see :mod:`dmpkit.robot.scenes`)
SCENE_NAMES = (
    "parabola",
    "step",
    "square",
    "reach",
    "pick_place",
    "tray",
    "obstacle",
    "held",
    "force",
    "wholebody",
    "drawing",
)
_TRIALS = {"reach": "n_goals", "pick_place": "n_trials", "tray": "n_trials"}


#: where ``dmpkit sim`` lists, per scene, the files it wrote into an output folder
MANIFEST = ".dmpkit-sim-files.json"


def add_parser(subparsers):
    """Register ``sim`` on an ``argparse`` sub-parsers object; returns the new parser."""
    s = subparsers.add_parser(
        "sim",
        help="run a robot scene in the pybullet simulator (or on the 2-link arm)",
        description="Run one of seed 001's / seed 002's robot scenes and print its figures. "
        "Scenes: " + ", ".join(SCENE_NAMES) + ", or 'all'. Files are written only with -o: "
        f"the scene's PNG (robot_SCENE.png, and the GIF with --gif); the folder keeps a list "
        f"of what dmpkit sim wrote ({MANIFEST}), and a later run of a scene into the same "
        "folder first removes the files that list names for that scene (so no file of an "
        "earlier run, e.g. its GIF, is left to look like this run's); other files are never "
        "touched, and a file named like an output that the list does not name is refused "
        "before the scene runs.",
    )
    s.add_argument("scene", choices=(*SCENE_NAMES, "all"), help="the scene to run")
    s.add_argument(
        "--gif", action="store_true", help="also write an animated GIF of the run (needs -o)"
    )
    s.add_argument(
        "-o",
        "--output",
        default=None,
        help="folder for the PNG (and GIF) of the scene, created if missing and checked "
        "writable before the scene runs (default: no files)",
    )
    s.add_argument(
        "--overwrite",
        action="store_true",
        help="write into an output folder that already holds files: the files an earlier "
        f"dmpkit sim wrote there (as its {MANIFEST} lists them) are replaced, other files "
        "are kept; a file named like an output that dmpkit sim did not write is refused "
        "before the scene runs",
    )
    s.add_argument(
        "--trials",
        type=int,
        default=None,
        help="number of goals (reach) or cube/target pairs (pick_place, tray); default 10; "
        "refused for the other scenes",
    )
    s.add_argument(
        "--seed",
        type=int,
        default=None,
        help="random seed of reach / pick_place / tray; refused for the other scenes",
    )
    s.set_defaults(func=cmd_sim)
    return s


#: the trajectory scenes, which also write a figure of the path (``robot_SCENE_path.png``)
_PATH_FIGURE = ("parabola", "step", "square")


def _outputs(scene: str, gif: bool) -> list[str]:
    """The names of the files a run of ``scene`` writes into the output folder (as
    :mod:`dmpkit.robot.scenes` names them: ``robot_SCENE.png``, ``robot_SCENE_path.png`` for
    the trajectory scenes, ``robot_SCENE.gif`` with ``--gif``)."""
    names = [f"robot_{scene}.png"]
    if scene in _PATH_FIGURE:
        names.append(f"robot_{scene}_path.png")
    if gif:
        names.append(f"robot_{scene}.gif")
    return names


def _is_plain_name(name) -> bool:
    """Whether a file list entry is a plain file name inside the folder (no folder part,
    not ``.``/``..``, not absolute): the only entries ``dmpkit sim`` acts on."""
    return (
        isinstance(name, str)
        and name not in ("", ".", "..")
        and not any(c in name for c in "/\\\0")
        and not os.path.isabs(name)
        and Path(name).name == name
    )


def _is_own_file(path: Path) -> bool:
    """A regular file (not a link, not a folder): what ``dmpkit sim`` writes."""
    return not path.is_symlink() and path.is_file()


def _read_manifest(out: Path) -> dict:
    """The folder's file list, per scene: only the plain file names of files that scene
    writes. Any other entry (``../x``, ``/etc/passwd``, a name the scene never writes) is
    dropped with a note on stderr, so a damaged or hand-edited list can make ``dmpkit sim``
    neither remove nor replace any other file."""
    path = out / MANIFEST
    if not (path.exists() or path.is_symlink()):
        return {}
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        data = None
    if not isinstance(data, dict):
        print(f"note: {path} is not a file list dmpkit sim can read; ignored", file=sys.stderr)
        return {}
    manifest = {}
    for scene, names in data.items():
        if scene not in SCENE_NAMES or not isinstance(names, list):
            print(f"note: {path}: ignored the entry {scene!r} (not a scene)", file=sys.stderr)
            continue
        writes = set(_outputs(scene, gif=True))
        kept = []
        for name in names:
            if not _is_plain_name(name):
                why = "not a file name in this folder"
            elif name not in writes:
                why = f"not a file dmpkit sim {scene} writes"
            else:
                kept.append(name)
                continue
            print(f"note: {path}: ignored {name!r} listed for {scene} ({why})", file=sys.stderr)
        manifest[scene] = kept
    return manifest


def _check_output(out: Path, overwrite: bool, scenes=(), gif: bool = False) -> dict:
    """The output folder checked, made (if missing) and proved writable before anything runs,
    or InvalidInputError saying why (a scene may run for minutes before it writes); returns
    the folder's file list (:func:`_read_manifest`).

    With ``overwrite``, a file named like an output of ``scenes`` is replaced only if the
    file list says ``dmpkit sim`` wrote it for that scene; any other is refused, by name."""
    from ..errors import InvalidInputError

    if out.exists() and not out.is_dir():
        raise InvalidInputError(f"--output {str(out)!r} is a file, not a folder")
    manifest = {}
    if out.is_dir():
        if any(out.iterdir()) and not overwrite:
            raise InvalidInputError(
                f"--output {str(out)!r} is not empty; pass --overwrite to write into it"
            )
        listing = out / MANIFEST
        if listing.is_symlink() or (listing.exists() and not listing.is_file()):
            raise InvalidInputError(
                f"--output {str(out)!r}: {MANIFEST} there is not a plain file; move it or "
                "choose another folder; nothing was run"
            )
        manifest = _read_manifest(out)
        foreign = []
        for scene in scenes:
            for name in _outputs(scene, gif):
                path = out / name
                if not (path.exists() or path.is_symlink()):
                    continue
                if name not in manifest.get(scene, ()) or not _is_own_file(path):
                    foreign.append(name)
        if foreign:
            raise InvalidInputError(
                f"--output {str(out)!r} holds {', '.join(foreign)}, not written by dmpkit sim "
                f"(not in its {MANIFEST}); move them or choose another folder; nothing was run"
            )
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".dmpkit-sim-probe-", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise InvalidInputError(
            f"--output {str(out)!r} cannot be written ({reason}); nothing was run"
        ) from None
    return manifest


def _remove_earlier(out: Path, manifest: dict, scene: str) -> list[Path]:
    """Remove the files an earlier ``dmpkit sim`` run of ``scene`` wrote into ``out`` (as its
    file list names them: plain file names of that scene's outputs, regular files only, see
    :func:`_read_manifest`); returns them."""
    removed = []
    writes = set(_outputs(scene, gif=True))
    for name in manifest.pop(scene, []):
        path = out / name
        if not _is_plain_name(name) or name not in writes or not _is_own_file(path):
            continue
        path.unlink()
        removed.append(path)
    return removed


def _write_manifest(out: Path, manifest: dict) -> None:
    """Write the file list through a new file renamed over the old one (so a link at its
    name is replaced, never followed)."""
    fd, tmp = tempfile.mkstemp(prefix=".dmpkit-sim-files-", dir=out)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
        os.replace(tmp, out / MANIFEST)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def cmd_sim(args) -> int:
    """Run the scene(s) named in ``args`` and print each summary; returns 0."""
    from ..errors import InvalidInputError
    from . import scenes

    if args.trials is not None and args.trials < 1:
        raise InvalidInputError(f"--trials must be at least 1, got {args.trials}")
    names = SCENE_NAMES if args.scene == "all" else (args.scene,)
    used = ", ".join(_TRIALS)
    for flag, value in (("--trials", args.trials), ("--seed", args.seed)):
        if value is not None and args.scene != "all" and args.scene not in _TRIALS:
            raise InvalidInputError(
                f"{flag}: scene {args.scene!r} takes no {flag[2:]} (only {used} do)"
            )
        if value is not None and args.scene == "all":
            print(f"note: {flag} applies to {used} only", file=sys.stderr)
    out = None if args.output is None else Path(args.output)
    if out is None and args.gif:
        raise InvalidInputError("--gif writes a file: give the folder with -o DIR")
    manifest = {}
    if out is not None:
        manifest = _check_output(out, getattr(args, "overwrite", False), names, args.gif)
    for name in names:
        kwargs = {"output_dir": out, "gif": args.gif}
        if name in _TRIALS:
            if args.trials is not None:
                kwargs[_TRIALS[name]] = args.trials
            if args.seed is not None:
                kwargs["rng"] = args.seed
        if out is not None:
            for path in _remove_earlier(out, manifest, name):
                print(f"  removed {path} (written by an earlier dmpkit sim {name})")
            # listed before the scene writes them: a run cut short (Ctrl-C, a closed pipe)
            # leaves files the next --overwrite may replace, not files it takes for the user's
            manifest[name] = _outputs(name, args.gif)
            _write_manifest(out, manifest)
        t0 = time.perf_counter()
        result = scenes.SCENES[name](**kwargs)
        wall = time.perf_counter() - t0
        print(result.summary())
        print(f"  wall time: {wall:.1f} s")
        for path in result.files:
            print(f"  wrote {path}")
        if out is not None:
            manifest[name] = [
                Path(p).name for p in result.files if Path(p).resolve().parent == out.resolve()
            ]
            _write_manifest(out, manifest)
    return 0

"""``dmpkit sim SCENE [--gif] [-o DIR]``: run a robot scene and print what it measured.

The lead's ``dmpkit.cli`` calls :func:`add_parser` with its sub-parsers when the ``robot``
extra is installed. Registering the command imports neither pybullet nor Pinocchio; running
a scene does.
"""

from __future__ import annotations

import json
import os
import sys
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
        "touched.",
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
        help="write into an output folder that already holds files (this command's files "
        "from an earlier run are replaced; other files are kept)",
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


def _check_output(out: Path, overwrite: bool) -> None:
    """The output folder made (if missing) and proved writable before anything runs, or
    InvalidInputError saying why (a scene may run for minutes before it writes)."""
    from ..errors import InvalidInputError

    if out.exists() and not out.is_dir():
        raise InvalidInputError(f"--output {str(out)!r} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise InvalidInputError(
            f"--output {str(out)!r} is not empty; pass --overwrite to write into it"
        )
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".dmpkit-sim-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise InvalidInputError(
            f"--output {str(out)!r} cannot be written ({reason}); nothing was run"
        ) from None


def _read_manifest(out: Path) -> dict:
    try:
        data = json.loads((out / MANIFEST).read_text())
    except (OSError, ValueError):
        return {}
    if not isinstance(data, dict):
        return {}
    return {k: [f for f in v if isinstance(f, str)] for k, v in data.items() if isinstance(v, list)}


def _remove_earlier(out: Path, manifest: dict, scene: str) -> list[Path]:
    """Remove the files an earlier ``dmpkit sim`` run of ``scene`` wrote into ``out`` (as its
    manifest lists them; plain file names inside ``out`` only); returns them."""
    removed = []
    for name in manifest.pop(scene, []):
        path = out / name
        if Path(name).name != name or not path.is_file():
            continue
        path.unlink()
        removed.append(path)
    return removed


def _write_manifest(out: Path, manifest: dict) -> None:
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")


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
        _check_output(out, getattr(args, "overwrite", False))
        manifest = _read_manifest(out)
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

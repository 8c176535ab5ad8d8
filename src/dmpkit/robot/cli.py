"""``dmpkit sim SCENE [--gif] [-o DIR]``: run a robot scene and print what it measured.

The lead's ``dmpkit.cli`` calls :func:`add_parser` with its sub-parsers when the ``robot``
extra is installed. Registering the command imports neither pybullet nor Pinocchio; running
a scene does.
"""

from __future__ import annotations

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


def add_parser(subparsers):
    """Register ``sim`` on an ``argparse`` sub-parsers object; returns the new parser."""
    s = subparsers.add_parser(
        "sim",
        help="run a robot scene in the pybullet simulator (or on the 2-link arm)",
        description="Run one of seed 001's / seed 002's robot scenes and print its figures. "
        "Scenes: " + ", ".join(SCENE_NAMES) + ", or 'all'.",
    )
    s.add_argument("scene", choices=(*SCENE_NAMES, "all"), help="the scene to run")
    s.add_argument("--gif", action="store_true", help="also write an animated GIF of the run")
    s.add_argument(
        "-o",
        "--output",
        default=None,
        help="folder for the PNG (and GIF) of the scene (default: no files)",
    )
    s.add_argument(
        "--overwrite",
        action="store_true",
        help="write into an output folder that already holds files (they may be replaced)",
    )
    s.add_argument(
        "--trials",
        type=int,
        default=None,
        help="number of goals (reach) or cube/target pairs (pick_place, tray); default 10",
    )
    s.add_argument(
        "--seed", type=int, default=None, help="random seed of reach / pick_place / tray"
    )
    s.set_defaults(func=cmd_sim)
    return s


def cmd_sim(args) -> int:
    """Run the scene(s) named in ``args`` and print each summary; returns 0."""
    from ..errors import InvalidInputError
    from . import scenes

    if args.trials is not None and args.trials < 1:
        raise InvalidInputError(f"--trials must be at least 1, got {args.trials}")
    names = SCENE_NAMES if args.scene == "all" else (args.scene,)
    out = None if args.output is None else Path(args.output)
    if out is None and args.gif:
        out = Path("sim-output")
    if out is not None and out.exists():
        if not out.is_dir():
            raise InvalidInputError(f"--output {str(out)!r} is a file, not a folder")
        if any(out.iterdir()) and not getattr(args, "overwrite", False):
            raise InvalidInputError(
                f"--output {str(out)!r} is not empty; pass --overwrite to write into it"
            )
    for name in names:
        kwargs = {"output_dir": out, "gif": args.gif}
        if name in _TRIALS:
            if args.trials is not None:
                kwargs[_TRIALS[name]] = args.trials
            if args.seed is not None:
                kwargs["rng"] = args.seed
        t0 = time.perf_counter()
        result = scenes.SCENES[name](**kwargs)
        wall = time.perf_counter() - t0
        print(result.summary())
        print(f"  wall time: {wall:.1f} s")
        for path in result.files:
            print(f"  wrote {path}")
    return 0

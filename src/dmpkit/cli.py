"""The ``dmpkit`` command line: ``demo``, ``fit``, ``rollout``, ``info`` (and ``sim`` with the
``robot`` extra). It only parses arguments and calls the library; the demo scenes are in
:mod:`dmpkit.scenes`."""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

import numpy as np

from . import __version__
from ._checks import seconds
from .dmp import DMP
from .errors import DmpkitError, InvalidInputError
from .io import load, read_demonstration, write_trajectory_csv
from .rhythmic import RhythmicDMP
from .scenes import DEMO_SHAPES, run_demo
from .spaces import Pose, UnitQuaternion

#: optional subcommands: a module with ``add_parser(subparsers)``, looked up by name
PLUGIN_COMMANDS = ("dmpkit.robot.cli", "dmpkit.memory.cli", "dmpkit.study_cli", "dmpkit.studio.cli")


def _floats(text, option):
    values = []
    for v in text:
        try:
            values.append(float(v))
        except ValueError:
            raise InvalidInputError(f"{option}: {v!r} is not a number") from None
    return values


def _amplitude(text):
    """``--amplitude``: one number for every dimension, or one per dimension."""
    if text is None:
        return 1.0
    values = _floats(text, "--amplitude")
    return values[0] if len(values) == 1 else values


def cmd_demo(args) -> int:
    out = Path(args.output)
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        print(
            f"error: {out} exists and is not empty; pass --overwrite to replace its files",
            file=sys.stderr,
        )
        return 2
    written = run_demo(out, args.shapes, args.n_basis)
    print(written["table"])
    print(
        f"wrote {', '.join(str(p) for p in written['figures'] + written['errors'])} and "
        f"{len(written['models'])} models in {out / 'models'}"
    )
    return 0


def _refuse_existing(path, args) -> None:
    """Stop before any work when the output exists and --overwrite was not given."""
    if Path(path).exists() and not args.overwrite:
        raise InvalidInputError(f"{path} exists; pass --overwrite to replace it")


def cmd_fit(args) -> int:
    _refuse_existing(args.output, args)
    demos = [read_demonstration(p) for p in args.demo]
    if args.space != "euclidean":
        space = Pose() if args.space == "pose" else UnitQuaternion()
        dmp = DMP(n_basis=args.n_basis, space=space).fit(
            [(d.t - d.t[0], d.y) for d in demos], normalize=True
        )
        dmp.save(args.output, overwrite=args.overwrite)
        rep = dmp.rollout(t=demos[0].t - demos[0].t[0])
        q = rep.y[:, -4:]
        qd = demos[0].y[:, -4:] / np.linalg.norm(demos[0].y[:, -4:], axis=1, keepdims=True)
        angle = float(np.max(UnitQuaternion().distance(q, qd)))
        print(
            f"fitted {dmp!r} to {len(demos)} demonstration(s); worst orientation error "
            f"{angle:.2e} rad; wrote {args.output}"
        )
        return 0
    dmp = DMP(n_basis=args.n_basis, formulation=args.formulation, method=args.method).fit(demos)
    dmp.save(args.output, overwrite=args.overwrite)
    rep = dmp.rollout(t=demos[0].t - demos[0].t[0])
    err = np.max(np.abs(rep.y - demos[0].y)) / demos[0].extent
    print(
        f"fitted {dmp!r} to {len(demos)} demonstration(s); reproduction error "
        f"{err:.2e} of the extent; wrote {args.output}"
    )
    return 0


def cmd_rollout(args) -> int:
    _refuse_existing(args.output, args)
    dmp = load(args.model)
    for option in ("duration", "dt", "end_time"):  # named as typed, before the model sees them
        value = getattr(args, option)
        if value is not None:
            seconds(value, "--" + option.replace("_", "-"))
    start = None if args.start is None else _floats(args.start, "--start")
    if isinstance(dmp, RhythmicDMP):
        if args.goal is not None:
            raise InvalidInputError(
                "--goal: a rhythmic model has no goal; --baseline sets the centre of its "
                "oscillation"
            )
        if args.duration is not None and args.end_time is not None:
            raise InvalidInputError(
                "--duration and --end-time: a rhythmic rollout's duration is its length; "
                "give one of them"
            )
        out = dmp.rollout(
            duration=args.end_time if args.duration is None else args.duration,
            dt=args.dt,
            baseline=None if args.baseline is None else _floats(args.baseline, "--baseline"),
            amplitude=_amplitude(args.amplitude),
            start=start,
        )
    else:
        if args.baseline is not None or args.amplitude is not None:
            option = "--baseline" if args.baseline is not None else "--amplitude"
            raise InvalidInputError(f"{option} applies to rhythmic models; this one is discrete")
        out = dmp.rollout(
            start=start,
            goal=None if args.goal is None else _floats(args.goal, "--goal"),
            duration=args.duration,
            dt=args.dt,
            end_time=args.end_time,
        )
    write_trajectory_csv(out, args.output, overwrite=args.overwrite)
    print(f"wrote {out.n_samples} samples to {args.output}")
    return 0


def _info_other(model, path) -> int:
    """``dmpkit info`` of a model that is not a movement primitive (the dmpkit.learning kinds):
    its kind and each field of its file, numbers as they are, arrays by their shape."""
    data = model.to_dict()
    rows = [("model", path), ("kind", type(model).__name__), ("format", data["format"])]
    for key, value in data.items():
        if key in ("format", "version"):
            continue
        if isinstance(value, dict):
            rows += [(f"{key}.{k}", _describe(v)) for k, v in value.items()]
        else:
            rows.append((key, _describe(value)))
    width = max(len(k) for k, _ in rows) + 2
    for key, value in rows:
        print(f"{key + ':':<{width}}{value}")
    return 0


def _describe(value) -> str:
    if isinstance(value, list):
        try:
            return f"array of shape {np.shape(np.asarray(value, dtype=float))}"
        except (ValueError, TypeError):
            return f"list of {len(value)}"
    return str(value)


_PRIMITIVE_FORMATS = ("dmpkit.dmp", "dmpkit.manifold_dmp", "dmpkit.rhythmic_dmp")


def cmd_info(args) -> int:
    dmp = load(args.model)
    if getattr(dmp, "model_format", None) not in _PRIMITIVE_FORMATS:
        return _info_other(dmp, args.model)
    h = (
        dmp.hyperparameters()
        if hasattr(dmp, "hyperparameters")
        else dmp.to_dict()["hyperparameters"]
    )
    space = getattr(dmp, "space", None)
    rows = [("model", args.model), ("kind", type(dmp).__name__ + (f" {space}" if space else ""))]
    rows += [("dimensions", dmp.n_dims)] + list(h.items())
    np.set_printoptions(precision=5, suppress=True)
    if hasattr(dmp, "goal"):
        rows += [("start", np.asarray(dmp.start).ravel()), ("goal", np.asarray(dmp.goal).ravel())]
    else:
        rows += [("period", f"{dmp.period:.6g} s"), ("baseline", dmp.baseline)]
    rows += [
        ("duration", f"{dmp.duration:.6g} s"),
        ("dt", f"{dmp.dt:.6g} s"),
        ("extent", f"{dmp.extent:.6g}"),
    ]
    width = max(len(k) for k, _ in rows) + 2
    for key, value in rows:
        print(f"{key + ':':<{width}}{value}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="dmpkit", description="Dynamic Movement Primitives from demonstrations."
    )
    p.add_argument("--version", action="version", version=f"dmpkit {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser(
        "demo", help="learn LASA shapes, generalize, write figures, models and errors"
    )
    d.add_argument(
        "-o", "--output", default="demo-output", help="output folder (default: demo-output)"
    )
    d.add_argument("--shapes", nargs="+", help=f"LASA shapes (default: {' '.join(DEMO_SHAPES)})")
    d.add_argument("--n-basis", type=int, default=50)
    d.add_argument(
        "--overwrite", action="store_true", help="replace files in a non-empty output folder"
    )
    d.set_defaults(func=cmd_demo)

    f = sub.add_parser(
        "fit", help="learn a DMP from demonstration files (CSV/NPZ/JSON, time first)"
    )
    f.add_argument("demo", nargs="+", help="demonstration file(s)")
    f.add_argument("-o", "--output", required=True, help="model file to write (JSON)")
    f.add_argument("--n-basis", type=int, default=50)
    f.add_argument(
        "--formulation", default="pastor", choices=["pastor", "ijspeert", "final_velocity"]
    )
    f.add_argument("--method", default="trajectory", choices=["trajectory", "ridge", "lwr"])
    f.add_argument(
        "--space",
        default="euclidean",
        choices=["euclidean", "pose", "quaternion"],
        help="pose: columns t, x, y, z, qw, qx, qy, qz; quaternion: t, qw, qx, qy, qz",
    )
    f.add_argument("--overwrite", action="store_true", help="replace an existing model file")
    f.set_defaults(func=cmd_fit)

    r = sub.add_parser("rollout", help="roll a model out to a CSV file (t, y, yd, ydd)")
    r.add_argument("model")
    r.add_argument(
        "--start",
        nargs="+",
        help="start position (one number per dimension; rhythmic models: the initial point, "
        "with the transient onto the orbit)",
    )
    r.add_argument("--goal", nargs="+", help="goal position (one number per dimension)")
    r.add_argument("--duration", type=float, help="movement time in seconds")
    r.add_argument("--dt", type=float, help="sample time in seconds")
    r.add_argument(
        "--end-time",
        type=float,
        help="roll out until this time (default: duration; rhythmic models: the rollout's length)",
    )
    r.add_argument(
        "--baseline", nargs="+", help="rhythmic models: centre of the oscillation (per dimension)"
    )
    r.add_argument(
        "--amplitude", nargs="+", help="rhythmic models: relative amplitude (one, or per dimension)"
    )
    r.add_argument("-o", "--output", required=True, help="CSV file to write")
    r.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    r.set_defaults(func=cmd_rollout)

    i = sub.add_parser("info", help="describe a model file")
    i.add_argument("model")
    i.set_defaults(func=cmd_info)
    _add_plugin_commands(sub)
    return p


def _add_plugin_commands(sub) -> None:
    """Let optional subpackages add subcommands (``dmpkit sim`` from ``dmpkit.robot.cli``,
    ``dmpkit library`` from ``dmpkit.memory.cli``).

    Each module in :data:`PLUGIN_COMMANDS` that imports calls ``add_parser(subparsers)``,
    which registers its subcommand with ``set_defaults(func=...)``. An absent module (or one
    whose extra is not installed) adds nothing: the core never depends on a subpackage.
    """
    for name in PLUGIN_COMMANDS:
        try:
            module = importlib.import_module(name)
        except ImportError:
            continue
        module.add_parser(sub)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (DmpkitError, ImportError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""Pick and place on a simulated Franka Panda by sequencing two DMPs (seed 001).

DMP 1 (approach-grasp) and DMP 2 (lift-carry-place) are learned once from demonstrations
made in code and generalized to random cube and target positions on the table; the gripper's
friction carries the cube (pybullet physics, headless). With ``--tray`` the cubes are put into
the tray (``tray/traybox.urdf``) beside them instead.

Run: python examples/robot_pick_and_place.py [--trials N] [--tray] [--output DIR] [--gif]
"""

import argparse

from dmpkit.robot import scenes

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--trials", type=int, default=1, help="random cube/target pairs (default 1)")
parser.add_argument("--tray", action="store_true", help="put the cubes into the tray")
parser.add_argument("--output", default=None, help="folder for the PNG (and GIF)")
parser.add_argument("--gif", action="store_true")
args, _ = parser.parse_known_args()

if args.tray:
    result = scenes.tray_scene(args.trials, rng=1, output_dir=args.output, gif=args.gif)
    m = result.metrics
    print(f"{m['successes']} of {m['n_trials']} cubes inside the tray, upright, on its floor")
    for k, (off, tilt) in enumerate(zip(m["offsets_m"], m["tilts_deg"], strict=True)):
        print(f"  trial {k}: {1e3 * off:.2f} mm from the tray's centre, tilted {tilt:.3f} deg")
else:
    result = scenes.pick_and_place_scene(args.trials, rng=1, output_dir=args.output, gif=args.gif)
    m = result.metrics
    print(f"{m['successes']} of {m['n_trials']} cubes placed within 1 cm, upright")
    for k, (err, tilt) in enumerate(zip(m["position_errors_m"], m["tilts_deg"], strict=True)):
        print(f"  trial {k}: {1e3 * err:.2f} mm from the target, tilted {tilt:.3f} deg")
for path in result.files:
    print(f"wrote {path}")

"""The issue's physics targets, on the simulated Panda (pybullet, physics at 240 Hz).

Every scene runs closed loop through dmpkit.robot.execute at 120 Hz control, two physics steps
per tick. Pick and place runs REDUCED_TRIALS random cube/target pairs by default (all must
succeed; the issue's 9 of 10 needs DMPKIT_SIM_FULL=1, or ``dmpkit sim pick_place``, which
runs 10); everything else runs at the issue's size.
"""

import math
import os

import numpy as np
import pytest

pytest.importorskip("pinocchio")
pytest.importorskip("pybullet")

from dmpkit.errors import InvalidInputError  # noqa: E402
from dmpkit.robot import scenes  # noqa: E402

FULL = os.environ.get("DMPKIT_SIM_FULL") == "1"
REDUCED_TRIALS = 3


def test_reach_to_ten_new_goal_poses_ends_within_5mm_and_2deg():
    result = scenes.reach_scene(n_goals=10, rng=0)
    m = result.metrics
    assert m["within_5mm_2deg"] == 10, m
    assert m["max_position_error_m"] <= 5e-3
    assert m["max_angle_error_deg"] <= 2.0
    # each goal is a genuinely new pose: spread over the workspace and in orientation
    goals = scenes.random_goal_poses(10, 0)
    assert np.ptp(goals[:, :3], axis=0).min() > 0.1


@pytest.mark.parametrize(
    "n_trials", [10 if FULL else REDUCED_TRIALS], ids=["full" if FULL else "reduced"]
)
def test_pick_and_place_puts_the_cube_at_its_target(n_trials):
    result = scenes.pick_and_place_scene(n_trials=n_trials, rng=1)
    m = result.metrics
    need = 9 if n_trials == 10 else n_trials
    assert m["successes"] >= need, m
    ok = np.array(m["position_errors_m"]) <= 0.01
    assert np.all(np.array(m["tilts_deg"])[ok] <= 10.0)  # upright
    # physics, not teleporting: the cube was carried by friction in the closed hand
    assert m["max_slip_m"] < 0.008
    for info in result.details:
        assert info["held_offset_m"] < 0.005  # it sat between the fingers


def test_sphere_on_the_path_is_avoided_with_clearance_and_the_goal_reached():
    clearance = 0.03
    result = scenes.obstacle_scene(clearance=clearance, baseline=False)
    m = result.metrics
    assert m["clearance_m"] >= clearance, m
    assert m["final_error_m"] <= 5e-3
    # the demonstration runs through the sphere: without the coupling the tip would hit it
    demo_y = np.linspace([0.4, -0.25, 0.2], [0.55, 0.25, 0.2], 200)
    centre = 0.5 * (demo_y[0] + demo_y[-1]) + [0.01, 0.0, 0.0]
    assert np.min(np.linalg.norm(demo_y - centre, axis=1)) < 0.05


@pytest.fixture(scope="module")
def held():
    return scenes.held_scene(hold_at=0.6, hold_for=1.0, baseline=False).metrics


def test_held_arm_makes_the_dmp_wait_and_finish(held):
    # phase stopping on the measured pose: the phase barely moves while the arm is held
    assert held["phase_advance_while_held"] < 0.25 * held["nominal_phase_advance"], held
    assert held["final_error_m"] <= 5e-3
    # the command itself never jumps: no step larger than the free movement's largest
    assert held["largest_command_step_m"] <= 1.5 * held["peak_speed_nominal"] / 120


def test_held_arm_resumes_without_a_jump(held):
    # the commanded pose must stay with the held robot (gap within 2 % of the extent), so
    # that the release does not snap the arm to a runaway command
    assert held["gap_while_held"] <= 0.02, held
    assert held["peak_speed_after_release"] <= 1.5 * held["peak_speed_nominal"], held


def test_force_couplings_yield_against_the_table():
    result = scenes.force_scene(k1=0.3)
    m = result.metrics
    # the goal lies 3 cm inside the table: pressing on it without a coupling costs hundreds of N
    assert m["final_force_plain_N"] > 100.0, m
    # ForceFeedback with the wrist force: the DMP yields to a small steady contact force, the
    # command stays above the table instead of driving into it
    assert m["final_force_feedback_N"] < 0.15 * m["final_force_plain_N"]
    assert m["final_force_feedback_N"] > 1.0  # still in contact: it yields, it does not flee
    assert m["lowest_command_feedback_m"] > m["lowest_command_plain_m"] + 0.02
    # ForceSlowdown: the phase waits while the arm presses
    assert m["phase_end_slowdown"] > 5.0 * m["phase_end_plain"]


def test_seed001_square_wave_is_tracked():
    result = scenes.trajectory_scene("square")
    m = result.metrics
    assert m["fit_error_m"] < 2e-3
    assert m["tracking_max_m"] < 0.01, m
    assert m["final_error_m"] < 5e-3


def test_seed002_drawing_on_a_two_link_arm(tmp_path):
    result = scenes.drawing_scene(output_dir=tmp_path, gif=True)
    m = result.metrics
    assert m["reachable"]
    assert m["tracking_error_m"] < 1e-9  # analytic IK: the tip is on the DMP's path
    assert m["fit_error_m"] < 5e-3  # a pixel-quantized recording (2.5 mm pixels)
    from PIL import Image

    gif = next(p for p in result.files if p.suffix == ".gif")
    with Image.open(gif) as im:
        assert im.n_frames > 20


def test_unknown_trajectory_kind():
    with pytest.raises(InvalidInputError, match="kind"):
        scenes.demo_path("zigzag")


def test_random_goal_poses_point_down():
    goals = scenes.random_goal_poses(50, 3)
    for g in goals:
        # the hand's z axis (third column of R) points down within 25 degrees
        w, x, y, z = g[3:]
        hz = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
        assert math.degrees(math.acos(-hz[2])) <= 25.0 + 1e-6


def test_cli_sim_runs_a_scene_and_writes_its_pictures(tmp_path, capsys):
    import argparse

    from dmpkit.robot.cli import SCENE_NAMES, add_parser

    assert set(SCENE_NAMES) == set(scenes.SCENES)
    parser = argparse.ArgumentParser(prog="dmpkit")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["sim", "drawing", "--gif", "-o", str(tmp_path)])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "tracking_error_m" in out and "robot_drawing.gif" in out
    assert (tmp_path / "robot_drawing.png").exists() and (tmp_path / "robot_drawing.gif").exists()
    with pytest.raises(SystemExit):
        parser.parse_args(["sim", "no_such_scene"])
    with pytest.raises(InvalidInputError, match="trials"):
        args = parser.parse_args(["sim", "reach", "--trials", "0"])
        args.func(args)


def test_cli_sim_never_writes_into_a_folder_with_files_unless_asked(tmp_path):
    import argparse

    from dmpkit.robot.cli import add_parser

    parser = argparse.ArgumentParser(prog="dmpkit")
    add_parser(parser.add_subparsers(dest="command", required=True))
    (tmp_path / "robot_drawing.png").write_bytes(b"the user's own picture")
    args = parser.parse_args(["sim", "drawing", "-o", str(tmp_path)])
    with pytest.raises(InvalidInputError, match="--overwrite"):
        args.func(args)
    assert (tmp_path / "robot_drawing.png").read_bytes() == b"the user's own picture"
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(InvalidInputError, match="is a file"):
        args = parser.parse_args(["sim", "drawing", "-o", str(afile)])
        args.func(args)

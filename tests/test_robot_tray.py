"""Pick and place into the tray of the issue's scene (pybullet, physics at 240 Hz)."""

import numpy as np
import pytest

pytest.importorskip("pinocchio")
pytest.importorskip("pybullet")

from dmpkit.robot import scenes  # noqa: E402


def test_tray_footprint_and_cube_spots_clear_of_the_tray():
    half, floor = scenes.tray_footprint(0.4)
    assert 0.075 < half < 0.085  # the flat floor of a 0.24 m tray
    assert 0.009 < floor < 0.011
    spots = scenes.random_tray_picks(200, 0)
    xy = np.array([a for a, _ in spots])
    gap = np.max(np.abs(xy - scenes.TRAY_XY), axis=1) - 0.3 * scenes.TRAY_SCALE
    assert gap.min() >= 0.12  # every cube starts 12 cm or more from the tray's rim
    assert np.ptp(xy, axis=0).min() > 0.2  # spread over the table


def test_cubes_from_ten_random_spots_end_upright_inside_the_tray():
    """Ten cubes at random spots on the table, each grasped (approach-grasp DMP), lifted over
    the tray's wall and put down in it (lift-carry-place DMP): at least 9 end inside the tray's
    flat floor (the whole cube), upright, resting on the floor."""
    result = scenes.tray_scene(n_trials=10, rng=3)
    m = result.metrics
    assert m["successes"] >= 9, m
    half = m["floor_half_width_m"]
    offsets = np.array(m["offsets_m"])
    ok = (offsets < half - 0.025 * np.sqrt(2)) & (np.array(m["tilts_deg"]) <= 10.0)
    assert ok.sum() >= 9
    assert np.all(np.abs(np.array(m["heights_m"])[ok]) < 5e-3)  # on the floor, not on a wall
    assert m["margin_m"] > 0.0
    # physics: the cube was carried by friction in the closed hand, not teleported
    assert m["max_slip_m"] < 0.008
    for info in result.details:
        assert info["held_offset_m"] < 0.005

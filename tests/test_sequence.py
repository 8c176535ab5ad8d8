import numpy as np
import pytest
from conftest import smooth_demo

import dmpkit as dk
from dmpkit.sequence import Segment, Sequence, pick_and_place

PICK, PLACE = [0.4, 0.2, 0.05], [0.1, -0.3, 0.1]


@pytest.fixture(scope="module", params=["carry", "rest"])
def task(request):
    seq = pick_and_place(PICK, PLACE, scheme=request.param)
    traj, junctions = seq.rollout(0.002, return_junctions=True)
    return seq, traj, junctions


def test_every_sub_goal_is_reached(task):
    seq, traj, junctions = task
    ext = float(np.max(np.ptp(traj.y, axis=0)))
    assert len(junctions) == len(seq.segments) - 1
    for seg, j in zip(seq.segments, junctions, strict=False):
        assert np.linalg.norm(traj.y[j - 1] - seg.goal) < 1e-3 * ext
    assert np.linalg.norm(traj.y[-1] - seq.segments[-1].goal) < 1e-3 * ext


def test_junctions_are_continuous(task):
    seq, traj, junctions = task
    peak_v = np.max(np.abs(traj.yd))
    peak_a = np.max(np.abs(traj.ydd))
    dy = np.max(np.abs(np.diff(traj.y, axis=0)), axis=1)
    for j in junctions:
        assert dy[j - 1] < 1.5 * peak_v * 0.002  # no position jump
        if seq.scheme == "rest":
            assert np.max(np.abs(traj.yd[j - 1])) < 1e-5 * peak_v  # at rest at the junction
        else:
            assert np.max(np.abs(traj.yd[j] - traj.yd[j - 1])) < 0.01 * peak_v
            assert np.max(np.abs(traj.ydd[j] - traj.ydd[j - 1])) <= 0.01 * peak_a


def test_carry_over_is_faster_than_rest_to_rest():
    carry = pick_and_place(PICK, PLACE, scheme="carry").rollout(0.002)
    rest = pick_and_place(PICK, PLACE, scheme="rest").rollout(0.002)
    assert carry.duration < rest.duration


def test_sequence_of_two_demonstrations_and_tuples():
    demo = smooth_demo(300)
    dmp = dk.DMP(30).fit(demo)
    seq = Sequence([(dmp, dmp.goal, 1.0), (dmp, np.zeros(3), 1.0)], "carry")
    out = seq.rollout(0.001)
    assert np.linalg.norm(out.y[-1]) < 1e-3 * demo.extent


def test_sequence_bad_input():
    demo = smooth_demo(100)
    a = dk.DMP(10).fit(demo)
    b = dk.DMP(10).fit(dk.Trajectory(demo.t, demo.y[:, :2]))
    with pytest.raises(dk.InvalidInputError, match="dimensions"):
        Sequence([Segment(a), Segment(b)])
    with pytest.raises(dk.InvalidInputError, match="scheme"):
        Sequence([Segment(a)], scheme="teleport")
    with pytest.raises(dk.InvalidInputError, match="fitted"):
        Sequence([Segment(dk.DMP(10))])
    with pytest.raises(dk.InvalidInputError, match="empty"):
        Sequence([])

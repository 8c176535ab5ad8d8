import numpy as np
import pytest
from conftest import smooth_demo
from hypothesis import given, settings
from hypothesis import strategies as st

import dmpkit as dk
from dmpkit.sequence import Segment, Sequence, pick_and_place

PICK, PLACE = [0.4, 0.2, 0.05], [0.1, -0.3, 0.1]
# the same primitives reused for a task whose sub-goals all differ from their demonstrations'
NEW_PICK, NEW_PLACE = [0.5, -0.1, 0.1], [0.2, 0.4, 0.0]


@pytest.fixture(
    scope="module",
    params=[("carry", False), ("rest", False), ("carry", True), ("rest", True)],
    ids=["carry", "rest", "carry-new-goals", "rest-new-goals"],
)
def task(request):
    scheme, new_goals = request.param
    if new_goals:
        seq = pick_and_place(NEW_PICK, NEW_PLACE, scheme=scheme, demonstrated=(PICK, PLACE))
    else:
        seq = pick_and_place(PICK, PLACE, scheme=scheme)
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


def _closest_approaches(seq, traj, junctions, dt):
    """Per primitive: closest distance to its goal while it runs (and is blended out)."""
    bounds = [0, *junctions, traj.y.shape[0]]
    out = []
    for k, seg in enumerate(seq.segments):
        tail = (
            0
            if k + 1 == len(seq.segments)
            else round(seq.blend * seq.segments[k + 1].duration / dt)
        )
        piece = traj.y[bounds[k] : bounds[k + 1] + tail]
        out.append(float(np.min(np.linalg.norm(piece - seg.goal, axis=1))))
    return np.array(out)


@settings(max_examples=12, deadline=None)
@given(
    st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
    st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
)
def test_carry_passes_new_sub_goals_continuously(pick, place):
    # primitives learned at PICK/PLACE, given other sub-goals: old code handed over at
    # t = duration while still 0.5-3 % of the extent short (closest approach up to 3e-2)
    dt = 0.002
    seq = pick_and_place(pick, place, demonstrated=(PICK, PLACE))
    traj, junctions = seq.rollout(dt, return_junctions=True)
    ext = traj.extent
    assert np.all(_closest_approaches(seq, traj, junctions, dt) < 1e-3 * ext)
    peak_v, peak_a = np.max(np.abs(traj.yd)), np.max(np.abs(traj.ydd))
    dy = np.abs(np.diff(traj.y, axis=0))
    dv = np.abs(np.diff(traj.yd, axis=0))
    da = np.abs(np.diff(traj.ydd, axis=0))
    for j in junctions:
        steps = slice(j - 2, j + 2)  # the steps into, across and out of the junction
        assert np.all(dy[steps] < 1.5 * peak_v * dt)
        assert np.all(dv[steps] < 0.01 * peak_v)
        assert np.all(da[steps] < 0.01 * peak_a)


def test_carry_over_is_faster_than_rest_to_rest():
    carry = pick_and_place(PICK, PLACE, scheme="carry").rollout(0.002)
    rest = pick_and_place(PICK, PLACE, scheme="rest").rollout(0.002)
    assert carry.duration < rest.duration
    # new goals do not lengthen the carry-over: every primitive still hands over at its duration
    moved = pick_and_place(NEW_PICK, NEW_PLACE, demonstrated=(PICK, PLACE)).rollout(0.002)
    assert moved.duration == pytest.approx(carry.duration)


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
    with pytest.raises(dk.InvalidInputError, match="demonstrated"):
        pick_and_place(PICK, PLACE, demonstrated=PICK)


def test_a_sequence_leaves_the_callers_segments_as_given():
    # building a sequence used to write the DMP's goal and duration into the caller's
    # Segment: reused after the DMP was refitted, it kept the stale goal
    t = np.linspace(0.0, 1.0, 200)
    dmp = dk.DMP(20).fit(dk.Trajectory(t, np.c_[t, t**2]))
    seg = dk.Segment(dmp)
    first = dk.Sequence([seg])
    assert seg.goal is None and seg.duration is None
    assert np.allclose(first.segments[0].goal, [1.0, 1.0])
    dmp.fit(dk.Trajectory(2 * t, np.c_[3 * t, -t]))
    end = dk.Sequence([seg]).rollout(0.01).y[-1]
    assert np.allclose(end, [3.0, -1.0], atol=1e-2)

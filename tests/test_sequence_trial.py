"""Sequence defects found by a new-user trial: blend range, rest joining with zero velocity
and acceleration at both ends of every primitive, argument errors."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

import dmpkit as dk
from dmpkit.sequence import Segment, Sequence, pick_and_place

PICK, PLACE = [0.4, 0.2, 0.05], [0.1, -0.3, 0.1]


@pytest.fixture(scope="module")
def dmp():
    t = np.linspace(0, 1.5, 200)
    y = np.stack([np.sin(2 * t), t**2, np.cos(t)], 1)  # starts moving and accelerating
    return dk.DMP(20).fit(dk.Trajectory(t, y))


def test_blend_beyond_one_is_refused(dmp):
    # blend=2 ran the cross-fade past the next junction: a velocity jump of 4.1 in one step
    # and the sub-goal missed by 4.8e-4
    segs = [Segment(dmp), Segment(dmp, goal=[0, 0, 0], duration=1.0)]
    for bad in (2.0, 1.0001):
        with pytest.raises(dk.InvalidInputError, match=r"blend must lie in \(0, 1\]"):
            Sequence(segs, blend=bad)
    segs.append(Segment(dmp, goal=[1, 1, 1], duration=1.0))
    out, junctions = Sequence(segs, blend=1.0).rollout(0.001, return_junctions=True)
    assert np.max(np.abs(np.diff(out.yd, axis=0))) < 0.01 * np.max(np.abs(out.yd))
    assert np.linalg.norm(out.y[junctions[1] - 1]) < 1e-9  # the sub-goal [0, 0, 0] exactly


def test_rest_starts_at_rest_without_an_acceleration_step(dmp):
    # the DMP started at rest began with its forcing term's acceleration, [33.7, 0.81, -0.50]
    seq = Sequence([Segment(dmp), Segment(dmp, goal=[0, 0, 0])], scheme="rest")
    out, junctions = seq.rollout(0.001, return_junctions=True)
    assert np.all(out.yd[0] == 0) and np.all(out.ydd[0] == 0)
    for j in junctions:  # both sides of the junction at rest, exactly
        assert np.all(out.yd[j - 1] == 0) and np.all(out.ydd[j - 1] == 0)
    assert np.all(out.yd[-1] == 0) and np.all(out.ydd[-1] == 0)
    assert np.array_equal(out.y[-1], [0.0, 0.0, 0.0])  # the goal is reached exactly


@settings(max_examples=6, deadline=None)
@given(
    st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
    st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
    st.sampled_from([0.1, 0.3, 1.0]),
)
def test_rest_acceleration_is_continuous(pick, place, blend):
    # old: at a junction the acceleration went from -2.4e-6 to 0.874 in one sample, at 2 ms
    # and 0.5 ms alike; continuous means the largest per-step change shrinks with the step
    seq = pick_and_place(pick, place, scheme="rest", demonstrated=(PICK, PLACE))
    seq.blend = blend
    jumps = []
    for dt in (0.002, 0.0005):
        out, junctions = seq.rollout(dt, return_junctions=True)
        da = np.max(np.abs(np.diff(out.ydd, axis=0)), axis=1)
        jumps.append(da.max() / np.max(np.abs(out.ydd)))
        for j in junctions:
            assert np.all(out.yd[j - 1] == 0) and np.all(out.ydd[j - 1] == 0)
            assert np.array_equal(out.y[j - 1], seq.segments[junctions.index(j)].goal)
    assert jumps[1] < 0.35 * jumps[0]  # about a quarter: no step that stays
    assert jumps[0] < 0.25


def test_rest_path_is_the_primitives_own(dmp):
    # the smooth clock changes the timing, not the path: every commanded point lies on the
    # plain rollout's path
    seq = Sequence([Segment(dmp)], scheme="rest")
    out = seq.rollout(0.001)
    plain = dmp.rollout(start_velocity=np.zeros(3), dt=0.0002, end_time=8 * dmp.duration)
    gap, _ = cKDTree(plain.y).query(out.y)
    assert np.max(gap) < 1e-3 * out.extent
    assert out.duration > dmp.duration


def test_rest_keeps_a_given_start_velocity(dmp):
    out = Sequence([Segment(dmp)], scheme="rest").rollout(0.001, start_velocity=[1.0, 0.0, 0.0])
    assert np.allclose(out.yd[0], [1.0, 0.0, 0.0])


def test_arguments_are_named(dmp):
    with pytest.raises(dk.InvalidInputError, match="dt=100 s is too long.*segments\\[0\\]"):
        Sequence([Segment(dmp)]).rollout(100)
    with pytest.raises(dk.InvalidInputError, match="dt"):
        Sequence([Segment(dmp)], scheme="rest").rollout(1.0)
    for hover in (0, -0.1, float("nan")):
        with pytest.raises(dk.InvalidInputError, match="hover"):
            pick_and_place(PICK, PLACE, hover=hover)

"""Obstacles that hold the start or the goal, or whose surface is near the start.

New-user trial: ``PotentialField([1, 0], 0.1, strength=extent^2)`` around the start of a
2-D movement made the rollout diverge without an error (max |y| 8.7e8 at 1 kHz; 2e14 with
the centre at (1.02, 0) or (0.98, 0.02)): inside the sphere the gap ``p = |y - o| - r`` was
clamped to 1e-9 and the radial term ``lambda |v| / p^2`` reached 1e18 |v|; just outside
(``p = 0.01``) at 100 Hz the held term kicked the movement out to |y| = 22. The field now
continues ``1 / p`` by its tangent below ``p = min_gap`` (see PotentialField).
"""

import math

import numpy as np
import pytest
from conftest import smooth_demo
from hypothesis import example, given, settings
from hypothesis import strategies as st

import dmpkit as dk
from dmpkit import couplings
from dmpkit.couplings import Context, ObstacleAvoidance, PotentialField
from dmpkit.errors import InvalidInputError


def lissajous(dims):
    """The trial's movement: starts at (1, 0[, 0]) with velocity (0, 2[, 0.5]), extent 2."""
    t = np.linspace(0.0, 1.2, 300)
    cols = [np.cos(3 * t), np.sin(2 * t)] + ([0.5 * np.sin(t)] if dims == 3 else [])
    return dk.DMP(n_basis=30).fit(dk.Trajectory(t, np.stack(cols, 1)))


DMPS = {2: lissajous(2), 3: lissajous(3)}
REACH = dk.DMP(30).fit(smooth_demo(500, duration=1.0))  # 3-D, starts at rest


def field(dmp, centre, radius, **kw):
    """The potential field with the strength its docstring recommends (extent^2)."""
    return PotentialField(centre, radius, strength=dmp.extent**2, **kw)


def steering(dmp, centre, radius, **kw):
    """The steering angle with the parameters its docstring recommends."""
    return ObstacleAvoidance(centre, radius, gamma=3000.0, distance_scale=0.1 * dmp.extent, **kw)


def run(dmp, coupling, dt):
    return dmp.rollout(dt=dt, end_time=3 * dmp.duration, couplings=[coupling])


def check_bounded_and_at_goal(dmp, out, centre, radius, excursion=None):
    """Finite, no excursion, out of the sphere after leaving it, and at the goal."""
    ext = dmp.extent
    free = dmp.rollout(dt=out.t[1] - out.t[0], end_time=out.t[-1])
    assert np.all(np.isfinite(out.y)) and np.all(np.isfinite(out.ydd))
    # the potential field leaves the free path by at most the sphere's size and a margin
    # (0.19 of the extent seen, 2-D and 3-D, dt 1 and 10 ms; before the fix 4e8 ... 1e14
    # or, just outside at 10 ms, 11 extents)
    if excursion is None:
        excursion = 2 * radius + 0.25 * ext
    assert np.max(np.linalg.norm(out.y - free.y, axis=-1)) < excursion
    gap = np.linalg.norm(out.y - centre, axis=-1) - radius
    assert gap[-1] > 0.0
    assert np.linalg.norm(out.y[-1] - dmp.goal) < 1e-3 * ext  # 2e-5 of the extent seen


# the trial's three centres (start at the centre, 0.02 inside, 0.028 from it) and others
CENTRES = {
    "start at the centre": [1.0, 0.0],
    "start inside": [1.02, 0.0],
    "start inside, off axis": [0.98, 0.02],
    "start inside, velocity inwards": [1.0, 0.05],
    "start on the surface": [1.1, 0.0],
    "start on the surface ahead": [1.0, 0.1],
    "start just outside": [1.11, 0.0],
    "start just outside ahead": [1.0, 0.11],
}


@pytest.mark.parametrize("dt", [1e-3, 1e-2])
@pytest.mark.parametrize("dims", [2, 3])
@pytest.mark.parametrize("where", list(CENTRES))
def test_sphere_at_the_start_is_left_and_the_goal_reached(where, dims, dt):
    dmp = DMPS[dims]
    centre = np.array(CENTRES[where] + [0.0] * (dims - 2))
    out = run(dmp, field(dmp, centre, 0.1), dt)
    check_bounded_and_at_goal(dmp, out, centre, 0.1)


@pytest.mark.parametrize("dt", [1e-3, 1e-2])
@pytest.mark.parametrize("offset", [0.0, 0.5, 1.0, 1.05])  # of the radius, towards the goal
def test_sphere_at_the_start_of_a_reach_from_rest(offset, dt):
    # the field scales with the speed: at rest it is zero, it acts as the movement starts
    dmp = REACH
    radius = 0.1 * dmp.extent
    way = (dmp.goal - dmp.start) / np.linalg.norm(dmp.goal - dmp.start)
    centre = dmp.start + offset * radius * way
    out = run(dmp, field(dmp, centre, radius), dt)
    check_bounded_and_at_goal(dmp, out, centre, radius)


@pytest.mark.parametrize("dt", [1e-3, 1e-2])
@pytest.mark.parametrize("dims", [2, 3])
@pytest.mark.parametrize("kind", ["potential", "steering"])
def test_moving_sphere_holding_the_start(kind, dims, dt):
    # a sphere that holds the start moves (its velocity given) while the movement leaves it
    dmp = DMPS[dims]
    velocity = np.array([-0.5, 0.5, 0.2][:dims])
    centre = dmp.start + np.array([0.02, 0.0, 0.0][:dims])
    make = field if kind == "potential" else steering
    coupling = make(dmp, centre, 0.1, velocities=velocity)
    # the steering angle's held turn overshoots at 100 Hz (documented): 0.87 of the extent
    # seen; elsewhere 0.07-0.19
    excursion = 2.0 * dmp.extent if kind == "steering" and dt > 5e-3 else 0.2 + 0.25 * dmp.extent
    runner = dmp.runner(couplings=[coupling])
    ys, gaps = [runner.state.y], []
    for _ in range(int(round(3 * dmp.duration / dt))):
        centre = centre + velocity * dt
        ys.append(runner.step(dt).y)
        coupling.obstacles = centre  # where it is at the start of the next step
        gaps.append(np.linalg.norm(ys[-1] - centre) - 0.1)
    ys = np.array(ys)
    free = dmp.rollout(dt=dt, end_time=3 * dmp.duration).y
    assert np.all(np.isfinite(ys))
    assert np.max(np.linalg.norm(ys - free, axis=-1)) < excursion
    assert gaps[-1] > 0.0
    assert np.linalg.norm(ys[-1] - dmp.goal) < 1e-3 * dmp.extent


@pytest.mark.parametrize("dt", [1e-3, 1e-2])
@pytest.mark.parametrize("dims", [2, 3])
def test_steering_angle_with_the_start_inside(dims, dt):
    # documented in ObstacleAvoidance: inside a sphere the turn is the largest (no fade);
    # held over 10 ms steps it overshoots (excursions of 1.42 extents seen here, 0.14 at
    # 1 kHz), but the output stays finite and the goal is reached
    dmp = DMPS[dims]
    excursion = 2.5 * dmp.extent if dt > 5e-3 else 0.2 + 0.25 * dmp.extent
    for where in ("start at the centre", "start inside", "start on the surface"):
        centre = np.array(CENTRES[where] + [0.0] * (dims - 2))
        out = run(dmp, steering(dmp, centre, 0.1), dt)
        check_bounded_and_at_goal(dmp, out, centre, 0.1, excursion)


@pytest.mark.parametrize("dt", [1e-3, 1e-2])
@pytest.mark.parametrize("dims", [2, 3])
@pytest.mark.parametrize("offset", [0.0, 0.03, 0.1])  # goal to centre: inside ... surface
def test_goal_inside_a_sphere_is_not_reached_and_the_output_stays_bounded(offset, dims, dt):
    # documented in PotentialField and ObstacleAvoidance: neither field lets the movement
    # into the sphere to reach the goal; the potential field keeps it circling the sphere,
    # the steering angle brings it nearly to rest at the surface
    dmp = DMPS[dims]
    ext = dmp.extent
    centre = dmp.goal + np.array([offset, 0.0, 0.0][:dims])
    free = dmp.rollout(dt=dt, end_time=3 * dmp.duration).y
    for make in (field, steering):
        out = run(dmp, make(dmp, centre, 0.1), dt)
        assert np.all(np.isfinite(out.y)) and np.all(np.isfinite(out.ydd))
        assert np.max(np.linalg.norm(out.y - free, axis=-1)) < 0.5 * ext  # 0.15 seen
        dist = np.linalg.norm(out.y - centre, axis=-1)
        late = out.t > 2 * dmp.duration
        # seen: potential field 0.11-0.14 of the extent beyond the surface, at speeds of the
        # movement's own; steering angle 0.004-0.02 of the extent, creeping
        assert np.all(dist[late] > 0.1) and np.all(dist[late] < 0.1 + 0.3 * ext)
        assert np.linalg.norm(out.y[-1] - dmp.goal) > 0.01 * ext


@settings(max_examples=40, deadline=None)
@given(
    dims=st.sampled_from([2, 3]),
    dt=st.sampled_from([1e-3, 1e-2]),
    offset=st.lists(st.floats(-1.2, 1.2), min_size=3, max_size=3),
    radius=st.floats(0.0, 0.15),
    moving=st.booleans(),
)
@example(dims=2, dt=1e-3, offset=[0.0, 0.0, 0.0], radius=0.1, moving=False)  # the trial
@example(dims=2, dt=1e-2, offset=[1.0, 0.0, 0.0], radius=0.1, moving=False)  # on surface
def test_field_near_the_start_is_bounded_and_reaches_the_goal(dims, dt, offset, radius, moving):
    # centres within 1.2 radii plus 0.05 (2.5 % of the extent) of the start in every
    # coordinate; with moving=True the sphere is told a velocity (and held where it is)
    dmp = DMPS[dims]
    ext = dmp.extent
    centre = dmp.start + np.array(offset[:dims]) * (radius + 0.05)
    vel = np.array([0.3, -0.3, 0.1][:dims]) if moving else None
    out = run(dmp, field(dmp, centre, radius, velocities=vel), dt)
    free = dmp.rollout(dt=dt, end_time=3 * dmp.duration)
    assert np.all(np.isfinite(out.y)) and np.all(np.isfinite(out.ydd))
    # beyond 2 r, up to 0.25 of the extent seen in 600 random cases of this space (point
    # obstacles told a velocity, 10 ms steps: the held term overshoots); 0.07 at 1 kHz
    assert np.max(np.linalg.norm(out.y - free.y, axis=-1)) < 2 * radius + 0.5 * ext
    assert np.linalg.norm(dmp.goal - centre) > radius  # the goal is outside
    assert np.linalg.norm(out.y[-1] - dmp.goal) < 1e-3 * ext


def bound(strength, radius, gap, beta, speed):
    """The documented bound of one obstacle's term (beta >= 1)."""
    tan_a = radius / math.sqrt(gap * (2 * radius + gap))
    return strength * speed / gap**2 * (1 + 2 * beta * (1 + tan_a))


@settings(max_examples=300, deadline=None)
@given(
    dims=st.sampled_from([2, 3]),
    seed=st.integers(0, 2**32 - 1),
    radius=st.sampled_from([0.0, 0.05, 0.3, 1.0]),
    gap=st.sampled_from([None, 0.01, 0.2]),
    beta=st.sampled_from([1.0, 2.0, 3.0]),
    depth=st.floats(-1.0, 3.0),
)
def test_term_is_bounded_inside_and_near_a_sphere(dims, seed, radius, gap, beta, depth):
    # depth: the gap to the surface in units of min_gap (negative inside)
    rng = np.random.default_rng(seed)
    centre, v = rng.standard_normal((2, dims))
    pf = PotentialField(centre, radius, strength=1.7, beta=beta, min_gap=gap)
    g = pf.min_gap
    e = rng.standard_normal(dims)
    e /= np.linalg.norm(e)
    dist = max(radius + depth * g, 0.0)
    y = centre + dist * e
    ctx = Context(0.0, 1.0, y, v, v, np.zeros(dims), 1.0)
    got = pf.acceleration(ctx)
    assert np.all(np.isfinite(got))
    limit = bound(1.7, radius, g, beta, np.linalg.norm(v))
    assert np.linalg.norm(got) <= limit * (1 + 1e-12)
    many = np.asarray(pf._many(y, v))
    assert np.allclose(many, got, rtol=0, atol=1e-12 * limit)


@pytest.mark.parametrize("dims", [2, 3])
@pytest.mark.parametrize("radius", [0.0, 0.1])
def test_inside_the_band_the_term_pushes_out_along_the_normal(dims, radius):
    # velocity straight at the centre: the term is lambda |v| / g^2 along the outward normal
    pf = PotentialField(np.zeros(dims), radius, strength=2.0, min_gap=0.05)
    normal = np.zeros(dims)
    normal[0] = 1.0
    for dist in (radius + 0.04, radius + 1e-9, radius + 1e-6, 0.5 * radius + 0.01, 0.01):
        v = -3.0 * normal
        ctx = Context(0.0, 1.0, dist * normal, v, v, np.zeros(dims), 1.0)
        got = pf.acceleration(ctx)
        assert np.allclose(got, 2.0 * 3.0 / 0.05**2 * normal, rtol=1e-12, atol=0)


@pytest.mark.parametrize("dims", [2, 3])
def test_term_is_continuous_at_the_band_edge(dims):
    rng = np.random.default_rng(7)
    for _ in range(50):
        centre, v = rng.standard_normal((2, dims))
        radius = float(rng.choice([0.0, 0.2]))
        pf = PotentialField(centre, radius, min_gap=0.1)
        e = rng.standard_normal(dims)
        e /= np.linalg.norm(e)
        terms = []
        for dist in (radius + 0.1 * (1 - 1e-9), radius + 0.1 * (1 + 1e-9)):
            ctx = Context(0.0, 1.0, centre + dist * e, v, v, np.zeros(dims), 1.0)
            terms.append(pf.acceleration(ctx))
        scale = bound(1.0, radius, 0.1, 2.0, np.linalg.norm(v))
        assert np.allclose(terms[0], terms[1], rtol=0, atol=1e-6 * scale)


@pytest.mark.skipif(couplings._kernels is None, reason="dmpkit._kernels not built")
@settings(max_examples=200, deadline=None)
@given(
    dims=st.sampled_from([2, 3]),
    m=st.integers(1, 6),
    seed=st.integers(0, 2**32 - 1),
    gap=st.sampled_from([None, 1e-3, 0.3]),
    beta=st.sampled_from([2.0, 3.0, 1.5, 1.0]),
    moving=st.booleans(),
)
def test_compiled_field_is_the_float_loop_inside_and_near_spheres(dims, m, seed, gap, beta, moving):
    # positions inside, in the band and just beyond it: the C kernel and the float loop give
    # the same floats; the vectorized pass agrees to rounding
    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((m, dims))
    radius = 0.4 * rng.random(m) * (rng.random(m) < 0.8)
    pf = PotentialField(obs, radius, strength=2.0, beta=beta, min_gap=gap)
    g = pf.min_gap
    e = rng.standard_normal(dims)
    y = obs[0] + (radius[0] + rng.uniform(-1.0, 1.5) * g) * e / np.linalg.norm(e)
    yd = rng.standard_normal(dims)
    if moving:
        pf.velocities = rng.standard_normal((m, dims))
    yl, ydl = y.tolist(), yd.tolist()
    got = pf._fast_lists(yl, ydl, 0.7)
    kernels, couplings._kernels = couplings._kernels, None
    try:
        ref = pf._fast_lists(yl, ydl, 0.7)
        if moving:
            many = sum(
                PotentialField(obs[j], radius[j], strength=2.0, beta=beta, min_gap=g)._many(
                    y, 0.7 * (yd - pf.velocities[j])
                )
                for j in range(m)
            )
        else:
            many = pf._many(y, 0.7 * yd)
    finally:
        couplings._kernels = kernels
    assert type(got) is tuple and len(got) == dims
    assert list(got) == list(ref)  # bit for bit
    scale = sum(bound(2.0, r, g, max(beta, 1.0), 10.0) for r in radius)
    if beta >= 1.0:
        assert np.allclose(many, ref, rtol=0, atol=1e-12 * scale)


def test_min_gap_is_checked_and_follows_the_strength():
    pf = PotentialField([0.0, 0.0], 0.1, strength=4.0)
    assert pf.min_gap == pytest.approx(0.1)  # 0.05 sqrt(strength)
    pf.strength = 0.25
    assert pf.min_gap == pytest.approx(0.025)
    pf.min_gap = 0.3
    assert pf.min_gap == 0.3
    pf.min_gap = None
    assert pf.min_gap == pytest.approx(0.025)
    for bad in (0.0, -1.0, math.nan, math.inf, "1"):
        with pytest.raises(InvalidInputError, match="min_gap"):
            PotentialField([0.0, 0.0], 0.1, min_gap=bad)
    # strength 0: no term, whatever the gap
    zero = PotentialField([0.0, 0.0], 0.1, strength=0.0)
    ctx = Context(0.0, 1.0, np.array([0.05, 0.0]), np.array([-1.0, 0.0]), None, None, 1.0)
    assert np.all(zero.acceleration(ctx) == 0.0)


@pytest.mark.parametrize("kind", ["steering", "potential"])
def test_an_obstacle_just_off_a_straight_path_is_avoided(kind):
    """The docstrings' head-on note: aimed exactly at a centre neither term turns the
    movement, but 1e-3 of the extent off the line is enough asymmetry to go around."""
    t = np.linspace(0.0, 1.0, 200)
    s = t * t * t * (10 - 15 * t + 6 * t * t)
    dmp = dk.DMP(20).fit(dk.Trajectory(t, np.stack([s, s], 1)))
    ext = dmp.extent
    normal = np.array([1.0, -1.0]) / np.sqrt(2.0)
    centre = np.array([0.5, 0.5]) + 1e-3 * ext * normal
    radius = 0.1 * ext
    if kind == "steering":
        c = dk.couplings.ObstacleAvoidance(centre, radius, gamma=3000.0, distance_scale=0.1 * ext)
    else:
        c = dk.couplings.PotentialField(centre, radius, strength=ext**2)
    out = dmp.rollout(couplings=[c], dt=1e-3, end_time=3.0)
    closest = float(np.min(np.linalg.norm(out.y - centre, axis=1)))
    assert closest > radius  # outside the sphere (13-20 % of the extent from the centre seen)
    assert np.linalg.norm(out.y[-1] - dmp.goal) < 1e-3 * ext

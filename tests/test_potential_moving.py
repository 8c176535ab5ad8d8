"""PotentialField with moving obstacles (``velocities=``): the field of each obstacle on the
velocity relative to it, the same on the compiled, plain-float and vectorized paths, and a
sphere crossing the path avoided better than when its motion is ignored."""

import numpy as np
import pytest
from conftest import smooth_demo
from hypothesis import given, settings
from hypothesis import strategies as st
from test_coupling_speedpath import EDGES, _state

import dmpkit as dk
from dmpkit import couplings
from dmpkit.couplings import PotentialField


def _moving(seed, dims, m, edge):
    obs, radius, y, yd = _state(seed, dims, max(m, 1), edge)
    vel = np.random.default_rng(seed + 1).standard_normal((max(m, 1), dims))
    if edge == "at rest":
        vel[0] = yd  # no velocity relative to the first obstacle
    return obs[:m], radius[:m], y, yd, vel[:m]


def _field(obs, radius, vel, dims, **kw):
    field = PotentialField(np.zeros(dims), **kw)
    field._obstacles = obs if len(obs) else np.zeros((0, dims))  # no obstacle allowed here
    field.radius = radius
    field.velocities = vel if len(obs) else np.zeros((0, dims))
    return field


@pytest.mark.skipif(couplings._kernels is None, reason="dmpkit._kernels not built")
@settings(max_examples=200, deadline=None)
@given(
    dims=st.sampled_from([2, 3]),
    m=st.integers(0, 40),
    seed=st.integers(0, 2**32 - 1),
    tau=st.sampled_from([1.0, 0.7]),
    beta=st.sampled_from([2.0, 3.0, 1.5, 1.0, 1.25]),
    edge=EDGES,
)
def test_compiled_moving_field_is_the_float_loop_bit_for_bit(dims, m, seed, tau, beta, edge):
    obs, radius, y, yd, vel = _moving(seed, dims, m, edge)
    field = _field(obs, radius, vel, dims, strength=2.0, beta=beta)
    yl, ydl = y.tolist(), yd.tolist()
    # the float loop, obstacle by obstacle on the relative velocity, summed in order
    ref = [0.0] * dims
    for j in range(m):
        rel = [a - b for a, b in zip(ydl, vel[j].tolist(), strict=True)]
        term = field._few(yl, rel, tau, (field._flat[j],))
        ref = [a + b for a, b in zip(ref, term, strict=True)] if j else list(term)
    got = field._fast_lists(yl, ydl, tau)
    assert type(got) is tuple and len(got) == dims
    assert list(got) == ref  # the same floats
    assert list(got) == list(field._moving_few(yl, ydl, tau)) or m == 0


@settings(max_examples=120, deadline=None)
@given(
    dims=st.sampled_from([2, 3]),
    m=st.integers(1, 40),
    seed=st.integers(0, 2**32 - 1),
    tau=st.sampled_from([1.0, 0.7]),
    beta=st.sampled_from([2.0, 3.0, 1.5]),
    edge=st.sampled_from(["none", "none", "inside", "towards", "at rest"]),
)
def test_moving_field_is_the_formula_on_every_path(dims, m, seed, tau, beta, edge):
    # reference: each obstacle's static field (the vectorized formula) on tau (yd - v_j)
    obs, radius, y, yd, vel = _moving(seed, dims, m, edge)
    rel = tau * (yd - vel)
    parts = [
        PotentialField(obs[j], radius[j], strength=1.0, beta=beta)._many(y, rel[j])
        for j in range(m)
    ]
    ref = np.sum(parts, axis=0)
    dist = np.linalg.norm(y - obs, axis=1)
    # (bounded by the band: the term continues 1 / p linearly below p = min_gap)
    cond = np.max(dist / np.maximum(dist - radius, PotentialField(obs[0]).min_gap))
    tol = 1e-12 * cond * (sum(np.abs(p).max() for p in parts) + 1e-300)
    field = PotentialField(obs, radius, strength=1.0, beta=beta, velocities=vel)
    got = {"default": np.asarray(field._fast(y, yd, tau))}
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(couplings, "_kernels", None)
        got["float"] = np.asarray(field._fast(y, yd, tau))
        patch.setattr(couplings, "_FEW", 0)
        got["vectorized"] = np.asarray(field._fast(y, yd, tau))
    for name, value in got.items():
        assert value.shape == (dims,) and np.all(np.isfinite(value)), name
        assert np.allclose(value, ref, rtol=0, atol=tol), name


def test_velocities_are_checked_like_the_steering_terms():
    # old: PotentialField([0.5, 0], 0.1, velocities=[0, 1]) raised TypeError
    field = PotentialField([0.5, 0.0], 0.1, velocities=[0.0, 1.0])
    assert field.velocities.shape == (1, 2)
    with pytest.raises(dk.InvalidInputError, match="velocities must have the obstacles' shape"):
        PotentialField([[0.5, 0.0], [1.0, 0.0]], 0.1, velocities=[[0.0, 1.0]] * 3)
    with pytest.raises(dk.InvalidInputError, match="velocities"):
        PotentialField([0.5, 0.0], 0.1, velocities=[np.nan, 1.0])
    field.obstacles = [[0.5, 0.0], [1.0, 0.0]]  # moved without new velocities
    with pytest.raises(dk.InvalidInputError, match="set both together"):
        field._fast_lists([0.0, 0.0], [1.0, 0.0], 1.0)
    field.velocities = None  # back to obstacles at rest
    assert np.array_equal(
        field._fast_lists([0.0, 0.0], [1.0, 0.0], 1.0),
        PotentialField([[0.5, 0.0], [1.0, 0.0]], 0.1)._fast_lists([0.0, 0.0], [1.0, 0.0], 1.0),
    )
    # an obstacle moving with the movement exerts nothing (no relative velocity)
    same = PotentialField([0.5, 0.0], 0.1, velocities=[1.0, 0.0])
    assert np.array_equal(same._fast(np.zeros(2), np.array([1.0, 0.0]), 1.0), [0.0, 0.0])


def test_runner_with_20_moving_obstacles_is_the_same_on_every_path(monkeypatch):
    demo = smooth_demo()
    dmp = dk.DMP(30).fit(demo)
    ext = dmp.extent
    obs = demo.y[np.linspace(100, 900, 20).astype(int)] + 0.01 * ext

    def run():
        field = PotentialField(
            obs, 0.02 * ext, strength=ext**2, velocities=0.05 * ext * np.ones_like(obs)
        )
        return dmp.runner(couplings=[field]).run(0.002)

    runs = {"compiled": run()} if couplings._kernels is not None else {}
    monkeypatch.setattr(couplings, "_kernels", None)
    runs["float"] = run()
    monkeypatch.setattr(couplings, "_FEW", 0)
    runs["vectorized"] = run()
    for name, out in runs.items():
        assert np.max(np.abs(out.y - runs["float"].y)) < 1e-9 * ext, name
    static = dmp.runner(couplings=[PotentialField(obs, 0.02 * ext, strength=ext**2)]).run(0.002)
    assert np.max(np.abs(runs["float"].y - static.y)) > 1e-4 * ext  # the velocities act


def _crossing(velocity, t_cross, with_velocities, radius=0.1, dt=0.002):
    """A 1-unit reach; a sphere moving at ``velocity`` across the path, on a collision
    course (at the movement's position at ``t_cross``): closest distance to its surface."""
    t = np.linspace(0, 1, 300)
    s = 10 * t**3 - 15 * t**4 + 6 * t**5
    dmp = dk.DMP(30).fit(dk.Trajectory(t, np.c_[s, 0.1 * np.sin(np.pi * s)]))
    vel = np.asarray(velocity, float)
    start = dmp.rollout(dt=dt).y[round(t_cross / dt)] - vel * t_cross
    field = PotentialField(
        start, radius, strength=dmp.extent**2, velocities=vel if with_velocities else None
    )
    run = dmp.runner(couplings=[field])
    clearance = np.inf
    for _ in range(round(2.0 / dt)):
        field.obstacles = start + vel * run.t  # the sphere where it is now
        state = run.step(dt)
        clearance = min(clearance, np.linalg.norm(state.y - start - vel * run.t) - radius)
    assert np.linalg.norm(state.y - dmp.goal) < 1e-3  # and the goal is reached
    return clearance


@pytest.mark.parametrize(
    "velocity, t_cross",
    [([0.0, 4.0], 0.3), ([0.0, -3.0], 0.7), ([-2.0, 0.0], 0.5), ([0.5, 1.0], 0.3)],
)
def test_a_sphere_crossing_the_path_is_avoided_better_with_its_velocity(velocity, t_cross):
    # measured (radius 0.1 on a 1-unit reach, peak speed 1.9): with velocities= 0.066, 0.067,
    # 0.061, 0.137; ignoring the motion 0.013, 0.020, 0.005, 0.045
    with_vel = _crossing(velocity, t_cross, True)
    without = _crossing(velocity, t_cross, False)
    assert with_vel > 0.5 * 0.1  # avoided with half the radius to spare
    assert with_vel > 1.3 * without

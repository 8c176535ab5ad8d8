"""The obstacle couplings' fast evaluation (plain floats up to ``_FEW`` obstacles, vectorized
above) computes the documented formulas: checked against independent vectorized code on
random states, including the edge states the loops special-case, and through a runner."""

import numpy as np
import pytest
from conftest import smooth_demo
from hypothesis import given, settings
from hypothesis import strategies as st

import dmpkit as dk
from dmpkit import couplings, spaces
from dmpkit import runner as runner_module
from dmpkit.couplings import ObstacleAvoidance, PotentialField, steering_term


def _state(seed, dims, m, edge):
    """Obstacles, radii, position and velocity; ``edge`` moves the state onto a special case."""
    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((m, dims))
    radius = 0.4 * rng.random(m) * (rng.random(m) < 0.8)  # some point obstacles
    y, v = rng.standard_normal(dims), rng.standard_normal(dims)
    if edge == "inside":  # inside the first sphere
        radius[0] = 0.5
        y = obs[0] + 0.2 * rng.standard_normal(dims) / np.sqrt(dims)
    elif edge == "towards":  # velocity exactly at the first centre
        v = 2.0 * (obs[0] - y)
    elif edge == "away":  # velocity exactly away from the first centre
        v = y - obs[0]
    elif edge == "at centre":
        y = obs[0].copy()
    elif edge == "at rest":
        v = np.zeros(dims)
    return obs, radius, y, v


EDGES = st.sampled_from(["none", "none", "inside", "towards", "away", "at centre", "at rest"])


@settings(max_examples=150, deadline=None)
@given(
    dims=st.sampled_from([2, 3]),
    m=st.integers(1, 40),
    seed=st.integers(0, 2**32 - 1),
    scale=st.sampled_from([None, 0.5]),
    tau=st.sampled_from([1.0, 0.7]),
    edge=EDGES,
)
def test_steering_fast_path_is_the_formula(dims, m, seed, scale, tau, edge):
    obs, radius, y, yd = _state(seed, dims, m, edge)
    c = ObstacleAvoidance(obs, radius, gamma=3000.0, distance_scale=scale)
    ref = steering_term(y, tau * yd, obs, radius, c.gamma, c.beta, scale)
    got = np.asarray(c._fast(y, yd, tau))
    # each obstacle's term is at most gamma pi |v|: agreement to rounding on that scale
    tol = 1e-12 * c.gamma * max(np.linalg.norm(tau * yd), 1e-300) * m
    assert got.shape == (dims,) and np.all(np.isfinite(got))
    assert np.allclose(got, ref, rtol=0, atol=tol)


def _pf_parts(obs, radius, y, v, **kw):
    """Each obstacle's term on its own, by the vectorized formula (PotentialField._many)."""
    return [PotentialField(obs[j], radius[j], **kw)._many(y, v) for j in range(len(obs))]


@settings(max_examples=150, deadline=None)
@given(
    dims=st.sampled_from([2, 3]),
    m=st.integers(1, 40),
    seed=st.integers(0, 2**32 - 1),
    beta=st.sampled_from([2.0, 2.0, 3.0, 1.5]),
    tau=st.sampled_from([1.0, 0.7]),
    edge=st.sampled_from(["none", "none", "inside", "towards", "at rest"]),
)
def test_potential_field_fast_path_is_the_formula(dims, m, seed, beta, tau, edge):
    obs, radius, y, yd = _state(seed, dims, m, edge)
    c = PotentialField(obs, radius, strength=1.0, beta=beta)
    parts = _pf_parts(obs, radius, y, tau * yd, strength=1.0, beta=beta)
    ref = np.sum(parts, axis=0)
    got = np.asarray(c._fast(y, yd, tau))
    # p = |y - o| - r cancels near a surface: rounding grows by |y - o| / p there
    dist = np.linalg.norm(y - obs, axis=1)
    # (bounded by the band: the term continues 1 / p linearly below p = min_gap)
    cond = np.max(dist / np.maximum(dist - radius, PotentialField(obs[0]).min_gap))
    tol = 1e-12 * cond * (sum(np.abs(p).max() for p in parts) + 1e-300)
    assert got.shape == (dims,) and np.all(np.isfinite(got))
    assert np.allclose(got, ref, rtol=0, atol=tol)


def test_potential_field_skips_exactly_the_spheres_moved_away_from():
    # obstacles behind the motion contribute nothing: the float loop skips them without
    # computing their distance; the result equals the one without them
    v = np.array([1.0, 0.2, 0.0])
    ahead = np.array([[1.0, 0.3, 0.1], [2.0, -0.2, 0.0]])
    behind = np.array([[-1.0, 0.1, 0.0], [-0.5, -0.6, 0.2], [0.0, -1.0, 0.0]])
    y = np.zeros(3)
    r_ahead, r_behind = [0.2, 0.3], [0.1, 0.2, 0.05]
    assert np.all((y - behind) @ v / np.linalg.norm(v) >= r_behind)  # moving away from them
    both = np.asarray(
        PotentialField(np.vstack([ahead, behind]), r_ahead + r_behind)._fast(y, v, 1.0)
    )
    only = np.asarray(PotentialField(ahead, r_ahead)._fast(y, v, 1.0))
    assert np.any(only != 0) and np.array_equal(both, only)


@pytest.mark.parametrize("beta", [1.0, 1.25])
def test_potential_field_many_obstacles_with_low_beta_ignore_spheres_moved_away_from(beta):
    # the vectorized path (more than _FEW obstacles) set cos(psi)^(beta - 1) to 1 (beta = 1)
    # for obstacles behind the motion; the potential is zero there (beta < 1 is refused)
    rng = np.random.default_rng(1)
    obs = rng.standard_normal((couplings._FEW + 8, 2))
    y, v = np.zeros(2), np.array([1.0, 0.3])
    many = PotentialField(obs, 0.1, beta=beta)
    parts = [PotentialField(o, 0.1, beta=beta)._fast(y, v, 1.0) for o in obs]
    with np.errstate(all="raise"):
        got = np.asarray(many._fast(y, v, 1.0))
    assert np.allclose(got, np.sum(parts, axis=0), rtol=1e-12, atol=0)


def _obstacle_runs(kind, moving=False):
    """A coupled rollout among 20 obstacles near the path (moving ones if asked)."""
    demo = smooth_demo()
    dmp = dk.DMP(30).fit(demo)
    ext = dmp.extent
    obs = demo.y[np.linspace(100, 900, 20).astype(int)] + 0.01 * ext

    def make():
        if kind == "steering":
            vel = 0.05 * ext * np.ones_like(obs) if moving else None
            return ObstacleAvoidance(
                obs, 0.02 * ext, gamma=3000.0, distance_scale=0.1 * ext, velocities=vel
            )
        return PotentialField(obs, 0.02 * ext, strength=ext**2)

    return dmp, ext, (lambda: dmp.runner(couplings=[make()]).run(0.002))


@pytest.mark.parametrize(
    "kind, moving", [("steering", False), ("steering", True), ("potential field", False)]
)
def test_runner_with_20_obstacles_is_the_same_on_every_path(kind, moving, monkeypatch):
    # the same coupled rollout with the compiled kernel, the float loop (20 <= _FEW) and the
    # vectorized path
    dmp, ext, run = _obstacle_runs(kind, moving)
    assert couplings._FEW >= 20
    runs = {"compiled": run()} if couplings._kernels is not None else {}
    monkeypatch.setattr(couplings, "_kernels", None)
    runs["float"] = run()
    monkeypatch.setattr(couplings, "_FEW", 0)
    runs["vectorized"] = run()
    for name, out in runs.items():
        assert np.max(np.abs(out.y - runs["float"].y)) < 1e-9 * ext, name
    assert np.max(np.abs(runs["float"].y - dmp.rollout(dt=0.002).y)) > 1e-3 * ext  # it acts


def test_compiled_kernels_are_built():
    # make test installs with a C compiler: the control step must run the compiled terms
    # and the runners' compiled lean steps
    assert couplings._kernels is not None, (
        "dmpkit._kernels was not built (pip install -e . needs a C compiler and Python.h)"
    )
    # and the SPD goal filter step (dmpkit.spaces.spd_goal_filter_step)
    assert spaces._spd_kernel is not None, (
        "dmpkit._spd_kernel was not built (pip install -e . needs a C compiler and Python.h)"
    )
    # and the rotation runners' steps (dmpkit.runner, dmpkit.manifold)
    assert runner_module._rk is not None, (
        "dmpkit._rotation_kernel was not built (pip install -e . needs a C compiler and Python.h)"
    )


@pytest.mark.skipif(couplings._kernels is None, reason="dmpkit._kernels not built")
@settings(max_examples=200, deadline=None)
@given(
    dims=st.sampled_from([2, 3]),
    m=st.integers(0, 40),
    seed=st.integers(0, 2**32 - 1),
    scale=st.sampled_from([None, 0.5]),
    tau=st.sampled_from([1.0, 0.7]),
    beta=st.sampled_from([2.0, 3.0, 1.5, 1.0, 1.25]),
    moving=st.booleans(),
    edge=EDGES,
)
def test_compiled_obstacle_terms_are_the_float_loops(dims, m, seed, scale, tau, beta, moving, edge):
    # the C kernels repeat the float loops operation for operation: the same numbers
    obs, radius, y, yd = _state(seed, dims, max(m, 1), edge)
    obs, radius = obs[:m], radius[:m]
    if m == 0:
        obs = np.zeros((0, dims))
    yl, ydl = y.tolist(), yd.tolist()
    steer = ObstacleAvoidance(np.zeros(dims), gamma=3000.0, beta=beta, distance_scale=scale)
    steer._obstacles = obs  # no obstacle at all is allowed here (the constructor needs one)
    steer.radius = radius
    field = PotentialField(np.zeros(dims), strength=2.0, beta=beta)
    field._obstacles = obs
    field.radius = radius
    if moving and m:
        vel = np.random.default_rng(seed + 1).standard_normal((m, dims))
        steer.velocities = vel
        ref = [0.0] * dims
        for j in range(m):
            rel = [a - b for a, b in zip(ydl, vel[j].tolist(), strict=True)]
            term = steer._few(yl, rel, tau, (steer._flat[j],))
            ref = [a + b for a, b in zip(ref, term, strict=True)] if j else list(term)
    else:
        ref = steer._few(yl, ydl, tau)
    got = steer._fast_lists(yl, ydl, tau)
    assert type(got) is tuple and len(got) == dims
    np.testing.assert_allclose(got, ref, rtol=1e-14, atol=1e-300)
    np.testing.assert_allclose(
        field._fast_lists(yl, ydl, tau), field._few(yl, ydl, tau), rtol=1e-14, atol=1e-300
    )


@pytest.mark.skipif(couplings._kernels is None, reason="dmpkit._kernels not built")
def test_compiled_kernels_refuse_what_the_couplings_never_pass():
    k = couplings._kernels
    rows = np.array([[1.0, 0.0, 0.1]]).tobytes()
    with pytest.raises(ValueError, match="2 or 3"):
        k.steering([0.0] * 4, [1.0] * 4, 1.0, rows, 1.0, 1.0, 0.0)
    with pytest.raises(ValueError, match="whole obstacles"):
        k.potential([0.0, 0.0], [1.0, 0.0], 1.0, rows[:-8], 1.0, 2.0, 0.1)
    with pytest.raises(TypeError):
        k.steering([0.0, "x"], [1.0, 0.0], 1.0, rows, 1.0, 1.0, 0.0)
    with pytest.raises(ValueError, match="one velocity"):
        k.steering([0.0, 0.0], [1.0, 0.0], 1.0, rows, 1.0, 1.0, 0.0, b"")
    # a moving obstacle whose velocities no longer match a new set of obstacles
    c = ObstacleAvoidance([[1.0, 0.0]], velocities=[0.1, 0.0])
    c._obstacles = np.array([[1.0, 0.0], [2.0, 0.0]])
    c.radius = 0.0
    with pytest.raises(dk.InvalidInputError, match="set both together"):
        c._fast_lists([0.0, 0.0], [1.0, 0.0], 1.0)


@settings(max_examples=80, deadline=None)
@given(
    dims=st.sampled_from([2, 3]),
    m=st.integers(1, 40),
    seed=st.integers(0, 2**32 - 1),
    tau=st.sampled_from([1.0, 0.7]),
    edge=EDGES,
)
def test_moving_obstacles_fast_path_is_the_formula(dims, m, seed, tau, edge):
    # the steering angle on the velocity relative to each obstacle, tau (dy/dt - do_j/dt)
    obs, radius, y, yd = _state(seed, dims, m, edge)
    vel = np.random.default_rng(seed + 1).standard_normal((m, dims))
    if edge == "at rest":
        vel[0] = yd  # no relative velocity for the first obstacle
    c = ObstacleAvoidance(obs, radius, gamma=3000.0, distance_scale=0.5, velocities=vel)
    rel = tau * (yd - vel)
    ref = sum(
        steering_term(y, rel[j], obs[j : j + 1], radius[j : j + 1], c.gamma, c.beta, 0.5)
        for j in range(m)
    )
    got = np.asarray(c._fast(y, yd, tau))
    tol = 1e-12 * c.gamma * max(np.linalg.norm(rel, axis=1).max(), 1e-300) * m
    assert got.shape == (dims,) and np.allclose(got, ref, rtol=0, atol=tol)


class _ViaContext(dk.Coupling):
    """Wraps a coupling so the runner has no shortcut: it builds a Context and calls
    ``acceleration`` every step (the path of user-written couplings)."""

    def __init__(self, inner):
        self.inner = inner

    def acceleration(self, ctx):
        return self.inner.acceleration(ctx)


@pytest.mark.parametrize("dims", [2, 3])
def test_runner_shortcut_for_obstacle_couplings_is_the_context_path(dims):
    # the nominal coupled step takes the state as lists once, sums the couplings' float terms
    # into one row and propagates [state; term] with one product; the Context path adds the
    # held term's response separately: both are the same exact step
    demo = dk.Trajectory(smooth_demo().t, smooth_demo(dims=dims).y)
    dmp = dk.DMP(30, formulation="ijspeert").fit(demo)
    # no forcing: both paths are then the exact solution of the same linear system with the
    # term held over each step (with forcing, the general path's first-order hold on u
    # differs from the nominal table's exact forced response by its interpolation error)
    dmp.weights = np.zeros_like(dmp.weights)
    ext = dmp.extent
    one = demo.y[450] + 0.01 * ext
    many = demo.y[np.linspace(100, 900, 20).astype(int)] + 0.01 * ext

    def terms():
        return [
            ObstacleAvoidance(one, 0.05 * ext, gamma=3000.0, distance_scale=0.1 * ext),
            PotentialField(many, 0.02 * ext, strength=ext**2),
            ObstacleAvoidance(many, 0.02 * ext, velocities=np.full(dims, 0.01 * ext)),
        ]

    fast = dmp.runner(couplings=terms())
    slow = dmp.runner(couplings=[_ViaContext(c) for c in terms()])
    assert fast._fast_couplings is not None and slow._fast_couplings is None
    a = fast.run(0.001)
    # the slow runner is fed its own command as the measured position: the general step
    # (other matrices, the term as an input row), zero tracking error, the same movement
    b = [slow.state]
    for _ in range(len(a.t) - 1):
        b.append(slow.step(0.001, y=b[-1].y.copy()))
    b_y = np.array([s.y for s in b])
    b_ydd = np.array([s.ydd for s in b])
    assert np.max(np.abs(a.y - b_y)) < 1e-10 * ext
    assert np.max(np.abs(a.ydd[1:] - b_ydd[1:])) < 1e-8 * np.max(np.abs(b_ydd))
    assert np.max(np.abs(a.y - dmp.rollout(dt=0.001).y)) > 1e-3 * ext  # the terms do act


@pytest.mark.parametrize("beta", [0.5, 0.999])
def test_potential_field_refuses_beta_below_one(beta):
    # below 1, grad cos^beta(psi) ~ cos^(beta - 1)(psi) has no bound as psi -> pi/2: the term
    # reached 5000 at 1e-8 rad from perpendicular; the docstring's bound needs beta >= 1
    with pytest.raises(dk.InvalidInputError, match="beta must be at least 1"):
        PotentialField([0.0, 0.0], 0.1, beta=beta)

"""The lean one-sample paths of the manifold runners equal the reference formulas to rounding
(issue 9 item 3: the runner steps avoid per-step work, not accuracy)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import dmpkit as dk
from dmpkit.spaces import (
    SPD,
    _sym_fn,
    expm_symmetric_derivatives,
    spd_sample,
    unmandel,
)


def _spd(rng, n, cond):
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    lam = np.exp(rng.uniform(-0.5, 0.5, n) * np.log(cond))
    return (q * lam) @ q.T


@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(1, 4),
    seed=st.integers(0, 2**32 - 1),
    log_scale=st.floats(-9.0, 0.7),
    degenerate=st.sampled_from(["none", "equal", "close"]),
)
def test_spd_sample_equals_daleckii_krein(n, seed, log_scale, degenerate):
    """X, dX/dt, d2X/dt2 of one sample equal SPD.from_tangent and expm_symmetric_derivatives
    (the vectorized rollout path) to rounding, also for coincident and nearly coincident
    eigenvalues of U (the series branch of the second divided differences)."""
    rng = np.random.default_rng(seed)
    m = n * (n + 1) // 2
    r = rng.normal(size=m) * 10**log_scale
    rd, rdd = rng.normal(size=(2, m))
    if degenerate == "equal":
        r[n:] = 0.0
        r[:n] = r[0]
    elif degenerate == "close" and n > 1:
        r[n:] = 0.0
        r[1] = r[0] + 1e-7 * (1 + abs(r[0]))
    goal = _spd(rng, n, 100.0)
    half = _sym_fn(goal, np.sqrt)
    x, xd, xdd = spd_sample(half, r, rd, rdd)
    _, ud, udd = expm_symmetric_derivatives(unmandel(r, n), unmandel(rd, n), unmandel(rdd, n))
    ref = (SPD(n).from_tangent(r, goal), half @ ud @ half, half @ udd @ half)
    for got, want in zip((x, xd, xdd), ref, strict=True):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * np.abs(want).max())
    np.testing.assert_array_equal(x, x.T)


def _spd_dmp():
    t = np.linspace(0.0, 2.0, 400)
    s = t / 2.0
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    a = np.diag([1.0, 2.0, 0.5])
    b = np.array([[3.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 2.0]])
    sp = SPD(3)
    pts = np.array([sp.exp(a, v * sp.log(a, b)) for v in mj])
    return dk.DMP(20, space=sp).fit((t, pts))


def test_spd_runner_matches_rollout():
    """The SPD runner (one-sample path) reproduces the rollout (vectorized path) to rounding:
    points, dX/dt and d2X/dt2 on the whole grid."""
    dmp = _spd_dmp()
    dt = 0.004
    roll = dmp.rollout(dt=dt)
    run = dmp.runner()
    states = [run.state] + [run.step(dt) for _ in range(len(roll.t) - 1)]
    for got, want in (
        (np.array([s.y for s in states]), roll.y),
        (np.array([s.yd for s in states]), roll.yd),
        (np.array([s.ydd for s in states]), roll.ydd),
    ):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * np.abs(want).max())

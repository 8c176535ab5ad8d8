import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import dmpkit as dk
from dmpkit.learning import WeightDistribution


def _demos(n=8, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, 150)
    demos = []
    for j in range(n):
        a = rng.normal(size=2) * 0.2
        y = np.stack([t + a[0] * np.sin(np.pi * t), t**2 + a[1] * np.sin(2 * np.pi * t)], 1)
        y = y + rng.normal(size=2) * 0.05  # starts (and goals) differ a little
        demos.append(dk.Trajectory(t * (1.0 + 0.1 * j), y))
    return demos


@pytest.fixture(scope="module", params=[False, True], ids=["weights", "with-endpoints"])
def dist(request):
    return WeightDistribution(10, endpoints=request.param).fit(_demos())


def test_samples_converge_to_the_model_mean_and_covariance(dist):
    n = 100_000
    samples = dist.sample(n, seed=1)
    # whiten with the model: N(0, I) if the sampler is right
    chol = np.linalg.cholesky(dist.cov)
    z = np.linalg.solve(chol, (samples - dist.mean).T).T
    p = z.shape[1]
    # mean: each coordinate ~ N(0, 1/n); covariance entries have sd sqrt(1/n) (sqrt(2/n) diag)
    assert np.max(np.abs(z.mean(axis=0))) < 5.0 / np.sqrt(n)
    assert np.max(np.abs(np.cov(z, rowvar=False) - np.eye(p))) < 6.0 * np.sqrt(2.0 / n)
    # a wrong covariance (10 % too wide) is detected by the same test
    wide = np.linalg.solve(chol, (1.1 * (samples - dist.mean)).T).T
    assert np.max(np.abs(np.cov(wide, rowvar=False) - np.eye(p))) > 6.0 * np.sqrt(2.0 / n)


def test_trajectory_distribution_matches_the_rollouts_of_samples(dist):
    rollouts = dist.sample_rollouts(10_000, seed=2)  # one batched call
    assert rollouts.y.shape == (10_000, dist.dmp.time_grid().size, 2)
    mean, cov, full = dist.trajectory(full=True)
    assert full.shape == (mean.size, mean.size)
    err = rollouts.y - mean
    emp = np.einsum("btd,bte->tde", err, err) / (err.shape[0] - 1)
    scale = np.sqrt(np.einsum("tdd->td", cov))  # (T, D)
    assert np.max(np.abs(err.mean(axis=0)) / np.maximum(scale, 1e-9)) < 0.06
    assert np.max(np.abs(emp - cov)) < 0.05 * np.max(cov)


def test_conditioned_trajectory_passes_through_the_via_points(dist):
    tau = dist.dmp.duration
    t_via = np.array([0.3 * tau, 0.6 * tau])
    y_via = np.array([[0.5, -0.2], [0.9, 0.6]])
    cond = dist.condition(t_via, y_via)
    out = cond.rollout(t=t_via)
    assert np.max(np.abs(out.y - y_via)) < 1e-6
    mean, cov, _ = cond.trajectory(t=t_via)
    assert np.allclose(mean, y_via, atol=1e-6)
    assert np.max(cov) < 1e-8 * np.max(dist.trajectory(t=t_via)[1])
    # the distribution still varies away from the via-points, and its samples pass too
    assert np.max(cond.trajectory(t=[0.45 * tau])[1]) > 0
    samples = cond.sample_rollouts(200, seed=3, t=t_via)
    assert np.max(np.abs(samples.y - y_via)) < 1e-4
    # and with a velocity
    both = dist.condition(0.5 * tau, [[0.7, 0.2]], yd=[[1.0, 0.0]])
    out = both.rollout(t=[0.5 * tau])
    assert np.max(np.abs(out.y[0] - [0.7, 0.2])) < 1e-6
    assert np.max(np.abs(out.yd[0] - [1.0, 0.0])) < 1e-6


def test_save_and_load(tmp_path, dist):
    dk.save(dist, tmp_path / "d.json")
    back = dk.load(tmp_path / "d.json")
    assert isinstance(back, WeightDistribution)
    assert np.array_equal(back.cov, dist.cov)
    assert np.allclose(back.rollout().y, dist.rollout().y)


def test_bad_input_names_it(dist):
    tau = dist.dmp.duration
    with pytest.raises(dk.InvalidInputError, match="within the movement's time"):
        dist.condition(1.5 * tau, [[0.0, 0.0]])
    with pytest.raises(dk.InvalidInputError, match="t contains NaN"):
        dist.condition(np.nan, [[0.0, 0.0]])
    with pytest.raises(dk.InvalidInputError, match="y contains NaN"):
        dist.condition(0.5, [[np.nan, 0.0]])
    with pytest.raises(dk.InvalidInputError, match="y must have shape"):
        dist.condition([0.2, 0.5], [[0.0, 0.0]])
    same = [dk.Trajectory(np.linspace(0, 1, 50), np.outer(np.linspace(0, 1, 50), [1, 2]))] * 3
    with pytest.raises(dk.InvalidInputError, match="zero variance"):
        WeightDistribution(5).fit(same)
    with pytest.raises(dk.InvalidInputError, match="at least 2"):
        WeightDistribution(5).fit(same[:1])


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    frac=st.one_of(st.just(0.0), st.floats(0.05, 1.0)),
    point=st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)),
    speed=st.one_of(st.none(), st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))),
)
def test_any_via_point_inside_the_movement_is_passed(dist, frac, point, speed):
    t_via = frac * dist.dmp.duration
    yd = None if speed is None else [speed]
    if frac == 0.0 and not dist.endpoints or frac == 0.0 and speed is not None:
        # the start is fixed unless endpoints=True, its velocity always: not free to move
        with pytest.raises(dk.InvalidInputError, match="does not vary"):
            dist.condition(t_via, [point], yd=yd)
        return
    cond = dist.condition(t_via, [point], yd=yd)
    out = cond.rollout(t=[t_via])
    scale = max(1.0, np.max(np.abs(point)))
    assert np.max(np.abs(out.y[0] - point)) < 1e-6 * scale
    if speed is not None:
        assert np.max(np.abs(out.yd[0] - speed)) < 1e-6 * max(1.0, np.max(np.abs(speed)))


def test_sampling_a_singular_covariance_works_and_keeps_its_statistics():
    """ridge=0 with 8 demonstrations of 20 weights: rank 7, no Cholesky factor."""
    dist = WeightDistribution(10, ridge=0).fit(_demos())
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(dist.cov)
    n = 40_000
    samples = dist.sample(n, seed=0)
    assert samples.shape == (n, 20) and np.all(np.isfinite(samples))
    # the samples stay in the range of the covariance (the demonstrations' span) ...
    vals, vecs = np.linalg.eigh(dist.cov)
    null = vecs[:, vals < 1e-9 * vals[-1]]
    assert null.shape[1] >= 20 - 7
    assert np.max(np.abs((samples - dist.mean) @ null)) < 1e-6 * np.sqrt(vals[-1])
    # ... and have its covariance (entries' sd ~ sqrt(2/n) of the scale)
    emp = np.cov(samples, rowvar=False)
    assert np.max(np.abs(emp - dist.cov)) < 6.0 * np.sqrt(2.0 / n) * vals[-1]
    assert dist.sample_rollouts(3, seed=0).y.shape[0] == 3
    # a covariance that is not positive semi-definite is named, not a LinAlgError
    bad = WeightDistribution(10, ridge=0).fit(_demos())
    bad.cov = bad.cov - 0.1 * vals[-1] * np.eye(20)
    with pytest.raises(dk.InvalidInputError, match="cov is not positive semi-definite"):
        bad.sample(2, seed=0)


def test_the_sampler_of_a_definite_covariance_is_unchanged(dist):
    """Cholesky first: the samples of a seed are those of mu + Z L^T, L = cholesky(Sigma)."""
    z = np.random.default_rng(4).standard_normal((5, dist.mean.size))
    expected = dist.mean + z @ np.linalg.cholesky(dist.cov).T
    assert np.array_equal(dist.sample(5, seed=4), expected)


def test_via_point_shapes_are_checked_before_any_reshape(dist):
    tau = dist.dmp.duration
    with pytest.raises(
        dk.InvalidInputError, match=r"y must have shape \(1, 2\).*got shape \(1, 3\)"
    ):
        dist.condition(t=[0.6 * tau], y=[[1, 2, 3]])
    with pytest.raises(dk.InvalidInputError, match=r"y must have shape \(2, 2\).*got shape \(4,\)"):
        dist.condition(t=[0.5 * tau, tau], y=[1, 2, 3, 4])
    with pytest.raises(dk.InvalidInputError, match=r"yd must have shape \(2, 2\)"):
        dist.condition(t=[0.5 * tau, tau], y=[[0, 0], [1, 1]], yd=[[1, 2, 3, 4]])
    # a single via-point as a plain position is accepted and means the same
    a = dist.condition(t=[0.6 * tau], y=[0.4, 0.5])
    b = dist.condition(t=[0.6 * tau], y=[[0.4, 0.5]])
    assert np.array_equal(a.mean, b.mean)


def test_trajectory_arguments_and_memory(dist):
    with pytest.raises(dk.InvalidInputError, match="derivative must be 0"):
        dist.trajectory(derivative=-1)
    with pytest.raises(dk.InvalidInputError, match="derivative must be 0"):
        dist.trajectory(derivative=3)
    with pytest.raises(dk.InvalidInputError, match="derivative must be 0"):
        dist.trajectory(derivative=True)
    t = np.linspace(0, dist.dmp.duration, 40)
    for k in (0, 1, 2):
        mean, cov, none = dist.trajectory(t, derivative=k)
        assert none is None  # the (T D)^2 covariance only when asked for
        m_full, c_full, full = dist.trajectory(t, derivative=k, full=True)
        blocks = full.reshape(40, 2, 40, 2)[np.arange(40), :, np.arange(40), :]
        assert np.array_equal(mean, m_full)
        assert np.allclose(cov, blocks, rtol=1e-10, atol=1e-12 * np.max(np.abs(blocks)))
    mean_y, _, _ = dist.trajectory(t)
    assert np.allclose(dist.trajectory(t, derivative=1)[0], dist.rollout(t=t).yd)
    assert np.allclose(mean_y, dist.rollout(t=t).y)
    # 5000 times x 2 dimensions: the full covariance would be 800 MB: a clear error
    many = np.linspace(0, dist.dmp.duration, 5001)
    assert dist.trajectory(many)[1].shape == (5001, 2, 2)
    with pytest.raises(dk.InvalidInputError, match="full=True.*entries"):
        dist.trajectory(many, full=True)


def test_seed_and_hyperparameter_errors_name_the_argument(dist):
    for seed in ("a", 1.5, -3, True):
        with pytest.raises(dk.InvalidInputError, match="seed must be"):
            dist.sample(3, seed=seed)
    assert np.array_equal(dist.sample(3, seed=np.random.default_rng(7)), dist.sample(3, seed=7))
    with pytest.raises(dk.InvalidInputError, match="nbasis"):
        WeightDistribution(10, nbasis=3)


def _weights_file():
    import json
    from pathlib import Path

    return json.loads((Path(__file__).parent / "data/models/learning_weights.json").read_text())


def test_loader_rejects_covariances_that_are_not_symmetric_positive_semidefinite():
    import dmpkit.modelformat as mf

    assert isinstance(mf.from_dict(_weights_file()), WeightDistribution)
    data = _weights_file()
    data["cov"][0][0] = -1.0
    with pytest.raises(dk.ModelFormatError, match=r"cov .*\[0\]\[0\] = -1.0"):
        mf.from_dict(data)
    data = _weights_file()
    data["cov"][0][1] += 1.0
    with pytest.raises(dk.ModelFormatError, match=r"cov is not symmetric: entry \[0\]\[1\]"):
        mf.from_dict(data)
    data = _weights_file()  # positive diagonal, a negative eigenvalue
    c = np.array(data["cov"])
    c[0, 1] = c[1, 0] = 2.0 * np.sqrt(c[0, 0] * c[1, 1])
    data["cov"] = c.tolist()
    with pytest.raises(dk.ModelFormatError, match="cov is not positive semi-definite"):
        mf.from_dict(data)
    # a singular (ridge=0) covariance is a valid one and round-trips
    sing = WeightDistribution(10, ridge=0).fit(_demos())
    back = mf.from_dict(sing.to_dict())
    assert np.array_equal(back.cov, sing.cov)

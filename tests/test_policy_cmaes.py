"""CMA-ES: the vectorized numpy backend (default) against the ``cma`` package.

The numpy backend is Hansen's tutorial (2016) CMA-ES; cma 4.x adds active CMA by default
(compared here with ``CMA_active=False``) and uses a slightly different ``c_s``. The
comparisons are in distribution: averages over seeds of the search mean's log-cost and of
the step size, on a convex quadratic.
"""

import numpy as np
import pytest

from dmpkit.errors import InvalidInputError
from dmpkit.learning import CMAES, ViaPoint, load_optimizer, optimize

N = 8
SCALES = 10 ** np.linspace(0, 2, N)  # condition number 100


def quadratic(x):
    return np.sum(SCALES * np.asarray(x) ** 2, axis=-1)


def curves(backend, seeds, n_updates, **kw):
    """log10 f(mean) and log10 sigma per update, (seeds, updates) each."""
    lf, ls = np.empty((len(seeds), n_updates)), np.empty((len(seeds), n_updates))
    for i, seed in enumerate(seeds):
        opt = CMAES(np.ones(N), 0.5, 10, seed=seed, backend=backend, **kw)
        for g in range(n_updates):
            x = opt.ask()
            opt.tell(x, quadratic(x))
            lf[i, g], ls[i, g] = np.log10(quadratic(opt.mean)), np.log10(opt.sigma)
    return lf, ls


def test_numpy_backend_follows_cma_in_distribution():
    pytest.importorskip("cma")
    seeds, n_up = range(16), 50
    lf_np, ls_np = curves("numpy", seeds, n_up)
    lf_cma, ls_cma = curves("cma", seeds, n_up, options={"CMA_active": False})
    at = [9, 19, 29, 39, 49]
    # the search mean descends at the same rate: within 0.3 decades (about 3 standard errors
    # of the difference of the two averages) at every checkpoint, over 3+ decades of descent
    assert lf_np.mean(0)[0] - lf_np.mean(0)[-1] > 2.0
    np.testing.assert_allclose(lf_np.mean(0)[at], lf_cma.mean(0)[at], atol=0.3)
    np.testing.assert_allclose(ls_np.mean(0)[at], ls_cma.mean(0)[at], atol=0.15)


def test_first_update_equals_cma():
    """Same samples and costs from the same start: the same new mean (the weighted
    recombination of the mu best), evolution path and covariance update, nearly the same
    step size."""
    pytest.importorskip("cma")
    a = CMAES(np.ones(N), 0.5, 10, seed=3)
    b = CMAES(np.ones(N), 0.5, 10, seed=3, backend="cma", options={"CMA_active": False})
    x = a.ask()
    b.ask()  # cma post-processes its normal draws slightly: tell both the same points
    a.tell(x, quadratic(x))
    b.tell(x, quadratic(x))
    np.testing.assert_allclose(a.mean, b.mean, rtol=1e-12)
    assert abs(np.log(a.sigma / b.sigma)) < 0.05  # c_s differs a little (see module doc)
    np.testing.assert_allclose(a._pc, b._es.pc, rtol=1e-12, atol=1e-14)  # evolution path
    # the rank-one + rank-mu change of C agrees with cma's to 0.1 % of its size
    change_np, change_cma = a._C - np.eye(N), np.asarray(b._es.C) - np.eye(N)
    assert np.abs(change_np).max() > 0.05
    assert np.abs(change_np - change_cma).max() < 1e-3 * np.abs(change_cma).max()


def test_samples_have_the_distribution_covariance():
    opt = CMAES(np.zeros(4), 0.3, 10, seed=0)
    for _ in range(30):  # an anisotropic C
        x = opt.ask()
        opt.tell(x, np.sum(x**2 * [1, 10, 100, 1000], 1))
    cov = opt.covariance
    assert np.linalg.cond(cov) > 5
    draws = np.vstack([opt.ask() for _ in range(3000)])  # 30000 samples, state unchanged
    # whitened by the distribution's covariance: identity within sampling error
    white = np.linalg.solve(np.linalg.cholesky(cov), (draws - opt.mean).T).T
    np.testing.assert_allclose(white.mean(0), 0, atol=0.03)
    np.testing.assert_allclose(np.cov(white.T), np.eye(4), atol=0.04)


@pytest.mark.parametrize("backend", ["numpy", "cma"])
def test_both_backends_solve_the_via_point_task(backend):
    if backend == "cma":
        pytest.importorskip("cma")
    task = ViaPoint()
    opt = CMAES(task.initial, 1.0, 10, decay=0.9, mu=2, seed=5, backend=backend)
    result = optimize(opt, task.costs, 100, batched=True)
    assert task.distance(result.mean) < 1e-3
    again = optimize(
        CMAES(task.initial, 1.0, 10, decay=0.9, mu=2, seed=5, backend=backend),
        task.costs,
        100,
        batched=True,
    )
    np.testing.assert_array_equal(again.mean, result.mean)


def test_numpy_state_resumes_exactly(tmp_path):
    task = ViaPoint()
    make = lambda: CMAES(task.initial, 1.0, 10, decay=0.9, seed=2)  # noqa: E731
    full = optimize(make(), task.costs, 24, batched=True)
    path = tmp_path / "s.json"
    optimize(make(), task.costs, 11, batched=True, state_path=path)  # 11: mid eigen-interval
    rest = optimize(load_optimizer(path), task.costs, 13, batched=True)
    np.testing.assert_array_equal(rest.mean, full.mean)
    np.testing.assert_array_equal(rest.optimizer.covariance, full.optimizer.covariance)


def test_bad_cmaes_input():
    with pytest.raises(InvalidInputError, match="backend"):
        CMAES(np.zeros(3), 1.0, backend="torch")
    with pytest.raises(InvalidInputError, match="CMA_active"):
        CMAES(np.zeros(3), 1.0, options={"CMA_active": False})  # a cma option, numpy backend
    with pytest.raises(InvalidInputError, match="mu"):
        CMAES(np.zeros(3), 1.0, 10, mu=11)

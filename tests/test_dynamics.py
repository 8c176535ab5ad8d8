import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from dmpkit.dynamics import polynomial_input_matrices, response_table, transition


@pytest.mark.parametrize(("k", "d"), [(156.25, 25.0), (100.0, 5.0), (10.0, 30.0)])
def test_transition_matches_matrix_exponential(k, d):
    a = np.array([[0.0, 1.0], [-k, -d]])
    theta = np.array([0.0, 1e-9, 0.013, 0.5, 3.0])
    phi = transition(k, d, theta)
    for th, p in zip(theta, phi, strict=True):
        assert np.allclose(p, scipy.linalg.expm(a * th), rtol=1e-12, atol=1e-14)
    assert np.all(np.isfinite(transition(k, d, np.array([1e6]))))


def test_polynomial_input_matrices_integrate_a_ramp_exactly():
    a = np.array([[0.0, 1.0], [-4.0, -1.0]])
    b = np.array([0.0, 1.0])
    h = 0.3
    phi, gamma = polynomial_input_matrices(a, b, h, 3)
    for p in range(4):
        sol = solve_ivp(
            lambda th, s, p=p: a @ s + b * (th / h) ** p, (0, h), [0.0, 0.0], rtol=1e-12, atol=1e-14
        )
        assert np.allclose(gamma[:, p], sol.y[:, -1], atol=1e-11)
    assert np.allclose(phi, scipy.linalg.expm(a * h))


@pytest.mark.parametrize("column", [0, 17, 49, 50])
def test_response_table_matches_a_tight_ode_solution(column):
    k, d = 156.25, 25.0
    tab = response_table(k, d, 50, -np.log(0.01))
    alpha = tab.basis.phase.alpha

    def rhs(th, s):
        x = np.exp(-alpha * th)
        u = x if column == 50 else tab.basis.features(x)[column]
        return [s[1], -k * s[0] - d * s[1] + u]

    theta = np.linspace(0, 10, 401)
    sol = solve_ivp(
        rhs, (0, 10), [0, 0], t_eval=theta, rtol=1e-12, atol=1e-16, method="DOP853", max_step=2e-3
    )
    got = tab.sample(theta)
    for q in (0, 1):
        scale = np.max(np.abs(sol.y[q]))
        assert np.max(np.abs(got[:, q, column] - sol.y[q])) < 2e-6 * scale

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np
import scipy.linalg

from flexjax import lip


def test_exact_discretisation_matches_matrix_exponential():
    omega, T = np.sqrt(9.81), 0.1
    # augmented continuous system [c, c_dot, p]: c_ddot = omega^2 (c - p), p constant
    Ac = np.array([[0, 1, 0], [omega**2, 0, -omega**2], [0, 0, 0]])
    E = scipy.linalg.expm(Ac * T)
    A, B = lip.discretise(omega, T, "exact")
    np.testing.assert_allclose(A, E[:2, :2], atol=1e-13)
    np.testing.assert_allclose(B, E[:2, 2], atol=1e-13)


def test_paper_taylor_form_is_a_truncation_of_the_exact_one():
    # eq. (3): position row second order, velocity row first order in omega T
    omega = np.sqrt(9.81)
    for T in (0.01, 0.005):
        A, B = lip.discretise(omega, T, "exact")
        At, Bt = lip.discretise(omega, T, "taylor")
        assert np.max(np.abs(A[0] - At[0])) < (omega * T) ** 3
        assert abs(B[0] - Bt[0]) < (omega * T) ** 3
        assert np.max(np.abs(A[1] - At[1])) < omega * (omega * T) ** 2
        assert abs(B[1] - Bt[1]) < omega * (omega * T) ** 2
        assert np.max(np.abs(A - At)) > 0


def test_condensed_prediction_matches_rollout():
    rng = np.random.default_rng(0)
    omega, T, N = np.sqrt(9.81), 0.05, 12
    pred = lip.prediction(omega, T, N)
    x0 = rng.normal(size=2)
    p = rng.normal(size=N)
    A, B = lip.discretise(omega, T)
    x = x0.copy()
    cs, vs = [], []
    for j in range(N):
        x = A @ x + B * p[j]
        cs.append(x[0]); vs.append(x[1])
    np.testing.assert_allclose(pred["Pc"] @ x0 + pred["Qc"] @ p, cs, atol=1e-12)
    np.testing.assert_allclose(pred["Pv"] @ x0 + pred["Qv"] @ p, vs, atol=1e-12)
    np.testing.assert_allclose(pred["L"] @ np.ones(N), np.arange(1, N + 1))

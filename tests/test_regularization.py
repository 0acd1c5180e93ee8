"""Tikhonov steps, the L-curve corner and GCV against closed forms and a classic ill-posed problem."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import hilbert

from hysid.regularization import SVDProblem, choose_lambda, gcv_lambda, lcurve_corner


def test_tikhonov_step_is_the_normal_equations_solution():
    rng = np.random.default_rng(0)
    J, r = rng.normal(size=(40, 6)), rng.normal(size=40)
    svd = SVDProblem.from_matrix(J, r)
    for lam in (0.0, 0.3, 5.0):
        closed = np.linalg.solve(J.T @ J + lam ** 2 * np.eye(6), J.T @ r)
        assert np.allclose(svd.step(lam), closed, rtol=1e-10, atol=1e-12)
    rho, eta = svd.norms(np.array([0.3]))
    d = svd.step(0.3)
    assert np.isclose(rho[0], np.linalg.norm(J @ d - r)) and np.isclose(eta[0], np.linalg.norm(d))


def _ill_posed(noise: float, seed: int):
    """An overdetermined Hilbert-matrix problem (40 x 12, condition ~1e12, as an identification's
    sensitivity matrix: many more samples than parameters), smooth true solution, noisy data."""
    rng = np.random.default_rng(seed)
    A = hilbert(40)[:, :12]
    x = np.sin(np.linspace(0, np.pi, 12))
    b = A @ x
    return A, b + noise * np.linalg.norm(b) / np.sqrt(b.size) * rng.standard_normal(b.size), x


def _choice_errors(rule: str) -> list[tuple[float, float]]:
    out = []
    for seed in range(5):
        A, b, x = _ill_posed(1e-4, seed)
        svd = SVDProblem.from_matrix(A, b)
        lams = svd.lambda_grid(400)
        best = min(np.linalg.norm(svd.step(lam) - x) for lam in lams)
        lam, _ = lcurve_corner(svd, lams) if rule == "lcurve" else gcv_lambda(svd, b.size, lams)
        out.append((float(np.linalg.norm(svd.step(lam) - x)), float(best)))
        assert np.linalg.norm(svd.step(0.0) - x) > 1e6 * best  # the problem really needs regularizing
    return out


def test_lcurve_corner_is_near_the_best_lambda():
    """On noisy ill-posed data the corner's error is within 2x of the best lambda's, every seed."""
    for err, best in _choice_errors("lcurve"):
        assert err <= 2 * best


def test_gcv_is_the_closed_form_minimum():
    """GCV(lambda) = |(I - H) b|^2 / trace(I - H)^2 with the influence matrix H built explicitly."""
    A, b, _ = _ill_posed(1e-4, 0)
    svd = SVDProblem.from_matrix(A, b)
    lams = svd.lambda_grid(60)
    lam, curve = gcv_lambda(svd, b.size, lams)
    explicit = []
    m, n = A.shape
    for lam_j in lams:
        # the influence matrix H = A (A^T A + lam^2 I)^-1 A^T from the stacked least-squares problem
        # [A; lam I] X = [I; 0], solved by QR (lstsq): stable where the normal equations are singular
        X = np.linalg.lstsq(np.vstack([A, lam_j * np.eye(n)]), np.vstack([np.eye(m), np.zeros((n, m))]),
                            rcond=None)[0]
        H = A @ X
        explicit.append(np.linalg.norm(b - H @ b) ** 2 / (m - np.trace(H)) ** 2)
    explicit = np.array(explicit)
    assert np.allclose(curve["gcv"], explicit, rtol=1e-5)
    # the chosen lambda is the minimum of the GCV function built explicitly, not of the code's own curve
    assert lam == lams[int(np.argmin(explicit))]


def test_fixed_rule_and_errors():
    svd = SVDProblem.from_matrix(np.eye(3), np.ones(3))
    assert choose_lambda(svd, "fixed", 3, 0.5)[0] == 0.5
    with pytest.raises(ValueError, match="fixed lambda"):
        choose_lambda(svd, "fixed", 3, None)
    with pytest.raises(ValueError, match="lambda rule"):
        choose_lambda(svd, "magic", 3)

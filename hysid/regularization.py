"""Damped least squares by SVD: Tikhonov steps, the L-curve corner, GCV."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RULES = ("lcurve", "gcv", "fixed")


@dataclass
class SVDProblem:
    """min |J d - r|^2 + lambda^2 |d|^2 through the thin SVD J = U diag(s) V^T, factored once."""

    U: np.ndarray
    s: np.ndarray
    Vt: np.ndarray
    beta: np.ndarray  # U^T r
    r_norm2: float  # |r|^2, for the part of r outside the range of J

    @classmethod
    def from_matrix(cls, J: np.ndarray, r: np.ndarray) -> SVDProblem:
        U, s, Vt = np.linalg.svd(J, full_matrices=False)
        return cls(U, s, Vt, U.T @ r, float(r @ r))

    def filter(self, lam: float | np.ndarray) -> np.ndarray:
        """Tikhonov filter factors s^2 / (s^2 + lambda^2) (rows: lambdas)."""
        lam2 = np.asarray(lam, float)[..., None] ** 2
        s2 = self.s ** 2
        return s2 / (s2 + lam2)

    def step(self, lam: float) -> np.ndarray:
        """The regularized step d(lambda) for the factored right-hand side r."""
        return self._solve(self.beta, lam)

    def solve(self, rhs: np.ndarray, lam: float) -> np.ndarray:
        """argmin |J d - rhs|^2 + lambda^2 |d|^2 for another right-hand side, same factors."""
        return self._solve(self.U.T @ rhs, lam)

    def _solve(self, beta: np.ndarray, lam: float) -> np.ndarray:
        f = self.filter(lam)
        with np.errstate(divide="ignore", invalid="ignore"):
            coef = np.where(self.s > 0, f * beta / self.s, 0.0)
        return self.Vt.T @ coef

    def norms(self, lams: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residual norms |J d - r| and solution norms |d| along `lams` (the L-curve)."""
        f = self.filter(lams)
        outside = max(self.r_norm2 - float(self.beta @ self.beta), 0.0)
        rho2 = (((1 - f) * self.beta) ** 2).sum(axis=1) + outside
        with np.errstate(divide="ignore", invalid="ignore"):
            eta2 = ((np.where(self.s > 0, f * self.beta / self.s, 0.0)) ** 2).sum(axis=1)
        return np.sqrt(rho2), np.sqrt(eta2)

    def lambda_grid(self, points: int = 200) -> np.ndarray:
        """Log-spaced lambdas spanning the singular values."""
        s = self.s[self.s > 0]
        if s.size == 0:
            return np.array([1.0])
        lo = max(s[-1] * 1e-3, s[0] * 1e-12)
        return np.geomspace(s[0] * 10, lo, points)


def lcurve_corner(problem: SVDProblem, lams: np.ndarray | None = None) -> tuple[float, dict]:
    """lambda at the L-curve corner: maximum curvature of (log |J d - r|, log |d|) over a lambda grid.

    Returns the corner and the curve (lambdas, residual norms, solution norms, curvature).
    """
    lams = problem.lambda_grid() if lams is None else lams
    rho, eta = problem.norms(lams)
    tiny = np.finfo(float).tiny
    x, y, t = np.log(np.maximum(rho, tiny)), np.log(np.maximum(eta, tiny)), np.log(lams)
    dx, dy = np.gradient(x, t), np.gradient(y, t)
    ddx, ddy = np.gradient(dx, t), np.gradient(dy, t)
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = (dx * ddy - ddx * dy) / (dx ** 2 + dy ** 2) ** 1.5
    kappa = np.where(np.isfinite(kappa), kappa, -np.inf)
    # the corner is the point of largest (positive) curvature; an L-curve without one (a
    # well-posed step) gets the smallest lambda of the grid, i.e. almost no damping
    j = int(np.argmax(kappa)) if np.max(kappa) > 0 else len(lams) - 1
    return float(lams[j]), {"lambda": lams, "residual_norm": rho, "solution_norm": eta, "curvature": kappa}


def gcv_lambda(problem: SVDProblem, m: int, lams: np.ndarray | None = None) -> tuple[float, dict]:
    """lambda minimizing generalized cross-validation |J d - r|^2 / (m - trace(influence))^2."""
    lams = problem.lambda_grid() if lams is None else lams
    rho, eta = problem.norms(lams)
    dof = m - problem.filter(lams).sum(axis=1)
    g = rho ** 2 / np.maximum(dof, 1e-300) ** 2
    j = int(np.argmin(g))
    return float(lams[j]), {"lambda": lams, "residual_norm": rho, "solution_norm": eta, "gcv": g}


def choose_lambda(problem: SVDProblem, rule: str, m: int, fixed: float | None = None) -> tuple[float, dict]:
    """lambda by `rule` ("lcurve", "gcv" or "fixed") with the curve data behind the choice."""
    if rule == "lcurve":
        return lcurve_corner(problem)
    if rule == "gcv":
        return gcv_lambda(problem, m)
    if rule == "fixed":
        if fixed is None or not fixed >= 0:
            raise ValueError("the fixed lambda rule needs a lambda >= 0")
        lams = problem.lambda_grid()
        rho, eta = problem.norms(lams)
        return float(fixed), {"lambda": lams, "residual_norm": rho, "solution_norm": eta}
    raise ValueError(f"lambda rule must be one of {RULES}, not {rule!r}")

"""The Laplace (Gaussian) posterior at the end of a fit: covariance (S^T Sigma^-1 S + P0^-1)^-1 with the
noise of each channel as given or re-estimated with the degrees of freedom the fit used, data shares,
singular values; and its sandwich where the residual of a channel is correlated (hysid.noise)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hysid.loop import Solution
from hysid.noise import colour, whiten_ar
from hysid.objective import Objective
from hysid.problem import Problem


@dataclass(frozen=True)
class Laplace:
    """The Gaussian posterior of a solution: values, covariance and std in the parameters' units, the data
    share of each parameter, the noise std of each group, the data's singular values."""

    values: np.ndarray
    covariance: np.ndarray
    std: np.ndarray
    data_share: np.ndarray
    sigma: np.ndarray
    singular_values: np.ndarray
    cost: float
    p_eff: float  # the data's share of the parameters, summed: the degrees of freedom the fit used


def posterior_cov(objective: Objective, J: np.ndarray) -> np.ndarray:
    """Posterior covariance of the scaled parameters (J^T J)^-1 of the weighted rows J (prior rows included)."""
    _, s, Vt = np.linalg.svd(J, full_matrices=False)
    floor = s[0] * 1e-14 if s.size and s[0] > 0 else 1.0
    cov = (Vt.T / np.maximum(s, floor) ** 2) @ Vt
    return (cov + cov.T) / 2


def data_share(objective: Objective, cov: np.ndarray) -> np.ndarray:
    """1 - posterior variance / prior variance per parameter (1 where the prior is flat)."""
    return np.where(np.isfinite(objective.prior_var), 1 - np.diag(cov) / objective.prior_var, 1.0)


def laplace(problem: Problem, solution: Solution) -> Laplace:
    """The Gaussian posterior at the solution (its sensitivities must be current)."""
    objective, state = solution.objective, solution.state
    pt = state.point
    scale = problem.scale
    cov = posterior_cov(objective, objective.jacobian(state.S, pt))
    p_eff = float(np.clip(data_share(objective, cov), 0, 1).sum())
    sigma = pt.sigma
    if not objective.known.all():  # given noise levels stand; estimated ones are
        # re-estimated with the degrees of freedom the fit used (the data's share of the parameters,
        # spread over the channels by their samples)
        dof = np.maximum(objective.n - p_eff * objective.n / objective.data.size, 1.0)
        sigma = objective.sigma(pt.ssr, dof)
        cov = posterior_cov(objective, objective.jacobian(state.S, pt, sigma))
    sv = np.linalg.svd(objective.weigh(state.S, pt, sigma), compute_uv=False)  # the data's alone
    cov_nat = cov * np.outer(scale, scale)
    return Laplace(pt.theta * scale, cov_nat, np.sqrt(np.diag(cov_nat)), data_share(objective, cov), sigma, sv,
                   pt.objective, p_eff)


def sandwich(problem: Problem, solution: Solution, gaussian: Laplace, phi: list[np.ndarray]) -> Laplace:
    """The posterior of a fit whose residual in group g is AR noise with coefficients phi[g]: the data's
    information H = A B^-1 A, A = J^T J the weighted data's Hessian and B = sum_g J_g^T Sigma_g J_g / sigma_g^2
    the covariance of its score under that noise (A again for a white channel), combined with the prior's,
    (H + P0^-1)^-1 in scaled parameters. Without a prior it is the sandwich A^-1 B A^-1 of a fit with correlated
    errors (White 1982); with one it stays a posterior, never wider than the prior (the curvature-adjusted
    likelihood of Chandler & Bate 2007)."""
    objective, state = solution.objective, solution.state
    pt = state.point
    scale = problem.scale
    J = objective.weigh(state.S, pt, gaussian.sigma)
    A = J.T @ J
    B = np.zeros_like(A)
    for g, idx in enumerate(objective.rows):
        Jg = J[idx]
        if phi[g].size == 0:
            B += Jg.T @ Jg
            continue
        w = whiten_ar(pt.resid[idx], phi[g])
        U = colour(Jg, phi[g])
        B += float(w @ w) / w.size / gaussian.sigma[g] ** 2 * (U.T @ U)
    w, V = np.linalg.eigh((B + B.T) / 2)
    keep = w > 1e-14 * max(float(w.max()), 1e-300)
    H = A @ ((V[:, keep] / w[keep]) @ V[:, keep].T) @ A
    H = (H + H.T) / 2 + objective.R.T @ objective.R
    w, V = np.linalg.eigh(H)
    floor = max(float(w.max()), 1e-300) * 1e-14
    cov = (V / np.maximum(w, floor)) @ V.T
    cov = (cov + cov.T) / 2
    cov_nat = cov * np.outer(scale, scale)
    return Laplace(gaussian.values, cov_nat, np.sqrt(np.diag(cov_nat)), data_share(objective, cov), gaussian.sigma,
                   gaussian.singular_values, gaussian.cost, gaussian.p_eff)

"""The negative log posterior of a problem in scaled parameters: each channel's weighted misfit, its noise
known or marginalized, plus the prior's quadratic form."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hysid.options import Options
from hysid.problem import Problem
from hysid.sensitivity import Responses, stack


@dataclass
class Point:
    """Where the iteration stands: parameters, computed responses, noise levels, residual, objective."""

    theta: np.ndarray  # scaled parameters
    y: Responses
    sigma: np.ndarray  # noise std of each (record, channel) group at this point
    resid: np.ndarray  # measured - computed, stacked rows (unweighted)
    r: np.ndarray  # weighted data rows, then prior rows
    objective: float
    chi2: float
    ssr: np.ndarray  # each group's residual sum of squares


class Objective:
    """The negative log posterior of a problem: weighted data misfit (each channel's noise known or
    marginalized under a Jeffreys prior) plus the prior's quadratic form, in scaled parameters."""

    def __init__(self, problem: Problem, opts: Options) -> None:
        self.data = stack([e.data() for e in problem.experiments])
        rows, given, floor = [], [], []
        offset = 0
        for e in problem.experiments:
            n, nc = e.samples, len(e.channels)
            for c, name in enumerate(e.channels):
                rows.append(offset + c + nc * np.arange(n))
                s = e.noise[name]
                given.append(np.nan if s is None else s)
                floor.append(opts.noise_floor * float(np.sqrt(np.mean(e.measured[name] ** 2))))
            offset += n * nc
        self.group = np.empty(offset, int)
        for g, idx in enumerate(rows):
            self.group[idx] = g
        self.rows = rows  # row indices of each group, in sample order
        self.n = np.array([idx.size for idx in rows], float)
        self.given = np.array(given)
        self.known = np.isfinite(self.given)
        self.floor2 = np.array(floor) ** 2
        scale = problem.scale
        p = scale.size
        if problem.prior is None:
            self.R = np.zeros((0, p))
            self.theta0 = np.zeros(p)
            self.prior_var = np.full(p, np.inf)
        else:
            lam = problem.prior.precision(scale)
            finite = np.isfinite(np.diag(problem.prior.cov))
            L = np.linalg.cholesky(lam[np.ix_(finite, finite)]) if finite.any() else np.zeros((0, 0))
            self.R = np.zeros((int(finite.sum()), p))
            self.R[:, finite] = L.T  # R^T R = the prior precision
            self.theta0 = problem.prior.mean / scale
            self.prior_var = np.diag(problem.prior.cov) / scale ** 2

    def sigma(self, ssr: np.ndarray, dof: np.ndarray | None = None) -> np.ndarray:
        """Noise std per group: the given one, else the marginal posterior's (ssr + n floor^2) / dof."""
        d = self.n if dof is None else dof
        return np.where(self.known, self.given, np.sqrt((ssr + self.n * self.floor2) / d))

    def point(self, theta: np.ndarray, y: Responses) -> Point:
        """The objective and its residual rows at scaled parameters theta with responses y."""
        resid = self.data - stack(y)
        ssr = np.bincount(self.group, resid ** 2, minlength=self.n.size)
        sigma = self.sigma(ssr)
        r_data = resid / sigma[self.group]
        r_prior = self.R @ (self.theta0 - theta)
        # known noise: chi-square / 2; unknown: its variance marginalized (Jeffreys) gives n/2 log(ssr)
        data_term = np.where(self.known, ssr / (2 * np.where(self.known, self.given, 1.0) ** 2),
                             self.n / 2 * np.log(ssr + self.n * self.floor2))
        objective = float(data_term.sum() + 0.5 * r_prior @ r_prior)
        return Point(theta, y, sigma, resid, np.concatenate([r_data, r_prior]), objective, float(r_data @ r_data), ssr)

    def weigh(self, x: np.ndarray, pt: Point, sigma: np.ndarray | None = None) -> np.ndarray:
        """The weighted data rows of a vector (a response difference) or a matrix (sensitivities) of raw rows."""
        s = pt.sigma if sigma is None else sigma
        # a vector by the reciprocal, a matrix by division: the arithmetic the loop has always used
        return x / s[self.group][:, None] if x.ndim == 2 else x * (1.0 / s[self.group])

    def jacobian(self, S: np.ndarray, pt: Point, sigma: np.ndarray | None = None) -> np.ndarray:
        """The weighted data sensitivities of a point, with the prior's rows below."""
        return np.vstack([self.weigh(S, pt, sigma), self.R])

    def relative_residual(self, pt: Point) -> float:
        """|residual| / |data|."""
        return float(np.linalg.norm(pt.resid) / max(np.linalg.norm(self.data), 1e-300))

    def explained(self, pt: Point) -> list[float]:
        """The share of each group's sum of squares that the fit explains."""
        return [1 - float(pt.resid[idx] @ pt.resid[idx]) / max(float(self.data[idx] @ self.data[idx]), 1e-300)
                for idx in self.rows]

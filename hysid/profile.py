"""Marginal posteriors of parameters whose Gaussian (Laplace) approximation fails, by profiling.

The Bouc-Wen exponent n of a barely yielding isolator is the case in hand: noise can make a record
look a little nonlinear (n near 1, where the response depends strongly on n) but never "more linear
than linear" (for n >= 2 the response hardly changes with n), so its posterior is a narrow peak with
a long flat tail toward large n. The Laplace std measures the peak only: after one record
n = 1.25 +- 0.14 with the truth at 2, where the objective is only 2.0 higher.

For such a parameter j the objective is profiled: at each value v on a grid the other parameters are
refitted with theta_j = v held (their prior conditioned on it), and the marginal posterior is
p(v) ~ exp(-F(v)) |C_others(v)|^(1/2) (Laplace in the others, exact in theta_j). Its std and central
95 % interval replace the Gaussian ones.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.interpolate import PchipInterpolator

from hysid.laplace import Laplace, laplace
from hysid.loop import Fit
from hysid.options import Options
from hysid.problem import Prior, Problem
from hysid.sensitivity import ResponseModel

#: a profile rise within this factor of the Gaussian's t^2/2 at t = +-2 std keeps the Laplace answer
GAUSSIAN_RISE = (0.75, 1.35)
#: the grid extends until the profile has risen this much on each side (or a bound, or MAX_STEPS std)
RISE, MAX_STEPS = 8.0, 14


def conditional_prior(prior: Prior | None, j: int, value: float) -> tuple[Prior | None, float]:
    """The prior of the other parameters given parameter j = value, and -log of j's own marginal prior
    density there (up to a constant): the Gaussian chain rule p(theta) = p(theta_j) p(others | theta_j)."""
    if prior is None:
        return None, 0.0
    keep = [i for i in range(len(prior.names)) if i != j]
    names = [prior.names[i] for i in keep]
    var_j = prior.cov[j, j]
    if not math.isfinite(var_j):  # no information on j: the others' prior as it is
        return Prior(names, prior.mean[keep], prior.cov[np.ix_(keep, keep)]), 0.0
    c_oj = prior.cov[keep, j]
    mean = prior.mean[keep] + c_oj / var_j * (value - prior.mean[j])
    cov = prior.cov[np.ix_(keep, keep)] - np.outer(c_oj, c_oj) / var_j
    finite = np.isfinite(np.diag(prior.cov[np.ix_(keep, keep)]))
    cov = np.where(np.outer(finite, finite), cov, prior.cov[np.ix_(keep, keep)])  # flat ones stay flat
    return Prior(names, mean, (cov + cov.T) / 2), 0.5 * (value - prior.mean[j]) ** 2 / var_j


def profile(problem: Problem, result: Laplace, j: int, opts: Options, model: ResponseModel,
            temper: float = 1.0) -> dict | None:
    """The marginal posterior of parameter j by profiling, or None when the Gaussian one holds (its
    profile at +-2 std rises as t^2/2 does, within GAUSSIAN_RISE). `opts` and `model` are the fit's;
    `temper` scales the profile's rise (the objective of correlated errors is sharper than their
    likelihood: the noise model's variance ratio)."""
    name = problem.identify[j]
    mu, sd = float(result.values[j]), float(result.std[j])
    lo, hi = problem.bounds[name]
    if not (math.isfinite(sd) and sd > 0):
        return None
    others = [n for n in problem.identify if n != name]
    base_values = dict(zip(problem.identify, map(float, result.values)))
    sub_opts = replace(opts, continuation=0.0, restarts=0, profile=(), progress=False)
    fits: dict[float, tuple[float, float, np.ndarray]] = {}

    def at(v: float, start: np.ndarray) -> tuple[float, float, np.ndarray]:
        building = problem.building.with_values(dict(base_values, **{name: v}))
        sub_prior, own = conditional_prior(problem.prior, j, v)
        sub = Problem(building, problem.experiments, others, {n: problem.bounds[n] for n in others}, sub_prior)
        fitter = Fit.for_problem(sub, sub_opts, model)
        fit = laplace(sub, fitter.solve(np.clip(start / sub.scale, fitter.lo, fitter.hi)))
        sign, logdet = np.linalg.slogdet(fit.covariance)  # in the parameters' own units, as at the estimate
        cost = fit.cost + own if temper == 1.0 else f0 + temper * (fit.cost + own - f0)
        fits[v] = (cost, 0.5 * logdet if sign > 0 else -np.inf, fit.values)
        return fits[v]

    start0 = np.array([base_values[n] for n in others])
    f0 = result.cost
    # the cheap check first: does the profile rise at +-2 std as a Gaussian's does?
    rises = []
    for t in (-2.0, 2.0):
        v = mu + t * sd
        if lo <= v <= hi:
            rises.append((at(v, start0)[0] - f0) / 2.0)
    if rises and all(GAUSSIAN_RISE[0] <= r <= GAUSSIAN_RISE[1] for r in rises):
        return None
    fits[mu] = (f0, _own_logdet(problem, result, j), result.values[[i for i in range(result.values.size) if i != j]])
    for direction in (-1.0, 1.0):
        start, step = start0, 1
        while step <= MAX_STEPS:
            v = mu + direction * step * sd
            if not lo <= v <= hi:
                v = lo if direction < 0 else hi
                if math.isfinite(v) and v not in fits:
                    at(v, start)
                break
            f, _, values = fits[v] if v in fits else at(v, start)
            start = values
            if f - f0 > RISE:
                break
            step += 1 if step < 3 else 2
    grid = np.array(sorted(fits))
    logp = np.array([-(fits[v][0] - f0) + fits[v][1] for v in grid])
    logp = np.where(np.isfinite(logp), logp, -1e3)
    fine = np.linspace(grid[0], grid[-1], 400)
    dens = np.exp(PchipInterpolator(grid, logp - logp.max())(fine))
    cdf = np.concatenate([[0.0], np.cumsum((dens[1:] + dens[:-1]) / 2 * np.diff(fine))])
    total = cdf[-1]
    mean = float(np.trapezoid(dens * fine, fine) / total)
    std = float(math.sqrt(max(np.trapezoid(dens * (fine - mean) ** 2, fine) / total, 0.0)))
    q = np.interp([0.025, 0.975], cdf / total, fine)
    return {"grid": grid.tolist(), "objective": [fits[v][0] for v in grid], "mean": mean, "std": std,
            "interval": [float(q[0]), float(q[1])], "laplace_std": sd,
            "rise_at_2std": rises}


def _own_logdet(problem: Problem, result: Laplace, j: int) -> float:
    """Half the log-determinant of the others' conditional covariance at the estimate (the Laplace term)."""
    keep = [i for i in range(result.values.size) if i != j]
    C = result.covariance
    cond = C[np.ix_(keep, keep)] - np.outer(C[keep, j], C[keep, j]) / C[j, j]
    sign, logdet = np.linalg.slogdet(cond)
    return 0.5 * logdet if sign > 0 else -np.inf

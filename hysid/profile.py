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

The grid's refits share what they can. Each starts from the better (lower objective, one run each, run
together) of: the path of the refits so far (linear between the two nearest grid values, extrapolated
from the two outermost on its side, and at first the Laplace posterior's regression of the others on
theta_j, which is the refit of a quadratic objective), and an earlier fit's refits (a `Memory`: a monitored
structure's latest profile), shifted to pass through this fit's estimate. A refit stops where the undamped
step promises less than REFIT_CHI2, after REFIT_STALL steps that together gained less, or after
REFIT_ITERATIONS. Where the fit's covariance is the noise model's sandwich, the others' volume at the
estimate comes from a refit there too, as everywhere else on the grid.

Inside `remembering` (hysid.sequential's fits) two rules decide whether the profile runs: a parameter that
the data so far determine (its Laplace data share against the structure's initial prior at least
Options.profile_share's upper end) keeps the Gaussian; and where an earlier fit of the same prior and
records but the newest was profiled (or found Gaussian), and this fit's Gaussian marginal lies within
REUSE_SHIFT and REUSE_SPREAD of that fit's, the earlier outcome stands, shifted and scaled to it (the
newest record has not moved the marginal).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.interpolate import PchipInterpolator

from hysid.laplace import Laplace, laplace
from hysid.loop import Fit, State
from hysid.objective import Point
from hysid.options import Options
from hysid.problem import Prior, Problem
from hysid.result import Stop
from hysid.sensitivity import ResponseModel

#: a profile rise within this factor of the Gaussian's t^2/2 at t = +-2 std keeps the Laplace answer
GAUSSIAN_RISE = (0.75, 1.35)
#: the grid extends until the profile has risen this much on each side (or a bound, or MAX_STEPS std)
RISE, MAX_STEPS = 8.0, 14
#: a refit has converged where the undamped step promises a chi-square decrease below this: its objective within
#: 0.05 of the conditional minimum (5 % of the marginal density there); the fit's own 0.01 costs a second set of
#: sensitivities per grid value for a gain that the interpolation between grid values does not keep
REFIT_CHI2 = 0.1
#: ... or where its last this many steps together lowered chi-square by less than REFIT_CHI2 (a crawl along a kink
#: of the objective, n near its bound 1, where the fit's own window of 5 steps took up to 14 iterations)
REFIT_STALL = 3
#: ... or after this many iterations: from starts this close a refit that has not converged by then crawls along a kink
#: (steps of a raised lambda lowering nothing: the coupled building's refits near n = 1 took up to 14 iterations)
REFIT_ITERATIONS = 4
#: an earlier profile stands for a fit whose Gaussian mean of the parameter lies within this many of the earlier
#: fit's Laplace std of it ...
REUSE_SHIFT = 0.25
#: ... whose Laplace std is within this fraction of the earlier one's, and whose temper is within it too
REUSE_SPREAD = 0.1


@dataclass
class Memory:
    """What a fit's profiles start from and leave behind, by parameter name (hysid.sequential keeps it with a
    structure's posterior): `remembered`, earlier fits' profiles (each as `_entry` makes it), their refits the
    starts of this fit's; `standing`, those of a fit with this one's prior and records but the newest, whose outcome
    may stand for this fit's; `initial`, each parameter's variance in the structure's initial prior (a parameter
    the data so far determine, its data share against it at least Options.profile_share's upper end, is not
    profiled); `found`, what this fit's profiles did."""

    remembered: Mapping[str, dict] = field(default_factory=dict)
    standing: Mapping[str, dict] = field(default_factory=dict)
    initial: Mapping[str, float] = field(default_factory=dict)
    found: dict[str, dict] = field(default_factory=dict)


#: the memory of the fit under way: identify's interface, which every caller shares, stays as it is, and only a
#: fit that is given one (hysid.sequential's block fit) starts from it
_memory: ContextVar[Memory | None] = ContextVar("hysid_profile_memory", default=None)


@contextmanager
def remembering(memory: Memory) -> Iterator[Memory]:
    """Profiles run inside this context start from `memory` and write what they found into it."""
    token = _memory.set(memory)
    try:
        yield memory
    finally:
        _memory.reset(token)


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
    likelihood: the noise model's variance ratio). Inside `remembering`, starts from and writes to its memory."""
    name = problem.identify[j]
    mu, sd = float(result.values[j]), float(result.std[j])
    lo, hi = problem.bounds[name]
    if not (math.isfinite(sd) and sd > 0):
        return None
    memory = _memory.get()
    others = [n for n in problem.identify if n != name]
    if memory is not None:
        var0 = memory.initial.get(name, math.inf)
        if math.isfinite(var0) and 1 - sd ** 2 / var0 >= opts.profile_share[1]:
            # every record so far together places the parameter: the Gaussian peak is its posterior
            memory.found[name] = {"outcome": "determined", "mu": mu, "laplace_std": sd, "runs": 0,
                                  "share": 1 - sd ** 2 / var0}
            return None
        if name in memory.standing and _stands(memory.standing[name], mu, sd, temper):
            kept = memory.standing[name]
            memory.found[name] = {"outcome": "reused", "mu": mu, "laplace_std": sd, "runs": 0, "from": kept}
            return _carried(kept, mu, sd, lo, hi)
    past = None if memory is None else memory.found.get(name) or memory.remembered.get(name)
    if past is not None and past.get("others_names") != others:
        past = None  # no refits, or another parameter set's: no start
    base_values = dict(zip(problem.identify, map(float, result.values)))
    sub_opts = replace(opts, continuation=0.0, restarts=0, profile=(), progress=False,
                       chi2_tol=max(opts.chi2_tol, REFIT_CHI2), stall_window=min(opts.stall_window, REFIT_STALL),
                       stall_chi2=max(opts.stall_chi2, REFIT_CHI2),
                       max_iterations=min(opts.max_iterations, REFIT_ITERATIONS))
    keep = [i for i in range(result.values.size) if i != j]
    start0 = result.values[keep]
    C = result.covariance
    # the others' regression on theta_j under the Laplace posterior: the refit where the objective is quadratic
    slope = C[keep, j] / C[j, j] if C[j, j] > 0 else np.zeros(len(keep))
    fits: dict[float, tuple[float, float, np.ndarray]] = {}
    path: dict[float, np.ndarray] = {mu: start0}  # the others' values at each grid value refitted so far
    runs_before, refits = model.simulations, [0]  # (a list: the refits below count in it)

    def along(v: float) -> np.ndarray:
        """The others at v as the refits so far predict them: between the nearest two, or beyond the outermost
        two on v's side of the estimate (the Laplace regression while there is none but the estimate)."""
        below, above = [u for u in sorted(path) if u < v], [u for u in sorted(path) if u > v]
        if below and above:
            a, b = below[-1], above[0]
        else:
            side = below if below else above
            side = [u for u in side if (u - mu) * (v - mu) > 0]
            if not side:
                return start0 + slope * (v - mu)
            outer = sorted(side, key=lambda u: abs(u - mu))[-2:]
            a, b = (mu, outer[0]) if len(outer) == 1 else (outer[0], outer[1])
        return path[a] + (path[b] - path[a]) * (v - a) / (b - a)

    def remembered(v: float) -> np.ndarray | None:
        """The earlier fit's refits at v, shifted to pass through this fit's estimate."""
        if past is None:
            return None
        grid, values = np.asarray(past["grid"], float), np.asarray(past["others"], float)
        at_v = np.array([np.interp(v, grid, values[:, i]) for i in range(values.shape[1])])
        at_mu = np.array([np.interp(mu, grid, values[:, i]) for i in range(values.shape[1])])
        return at_v + (start0 - at_mu)

    def at(v: float) -> tuple[float, float, np.ndarray]:
        building = problem.building.with_values(dict(base_values, **{name: v}))
        sub_prior, own = conditional_prior(problem.prior, j, v)
        sub = Problem(building, problem.experiments, others, {n: problem.bounds[n] for n in others}, sub_prior)
        fitter = Fit.for_problem(sub, sub_opts, model)
        state = _best_start(fitter, [s for s in (along(v), remembered(v)) if s is not None], sub.scale)
        solution = fitter.iterate(state.point.theta, state=state)
        if solution.termination.stop != Stop.AGREES:
            fitter.ensure_sensitivities(solution.state)  # the covariance needs them at the refit (as Fit.solve)
        fit = laplace(sub, solution)
        sign, logdet = np.linalg.slogdet(fit.covariance)  # in the parameters' own units, as at the estimate
        cost = fit.cost + own if temper == 1.0 else f0 + temper * (fit.cost + own - f0)
        fits[v] = (cost, 0.5 * logdet if sign > 0 else -np.inf, fit.values)
        path[v] = fit.values
        refits[0] += 1
        return fits[v]

    f0 = result.cost
    # the cheap check first: does the profile rise at +-2 std as a Gaussian's does?
    rises = []
    for t in (-2.0, 2.0):
        v = mu + t * sd
        if lo <= v <= hi:
            rises.append((at(v)[0] - f0) / 2.0)
    if rises and all(GAUSSIAN_RISE[0] <= r <= GAUSSIAN_RISE[1] for r in rises):
        if memory is not None:
            memory.found[name] = _entry(others, path, mu, sd, temper, None, refits[0], model.simulations - runs_before)
        return None
    if temper == 1.0:
        fits[mu] = (f0, _own_logdet(problem, result, j), start0)
    else:
        # the fit's covariance is the noise model's sandwich, the refits' that of the white objective: the others'
        # volume at the estimate comes from a refit there as well (the sandwich's, 3-6 higher in log p than its
        # neighbours', made a spike at the estimate: profiled std 0.05-0.14 against a Laplace 0.2-0.4 on the
        # coupled building's records)
        at(mu)
    for direction in (-1.0, 1.0):
        step = 1
        while step <= MAX_STEPS:
            v = mu + direction * step * sd
            if not lo <= v <= hi:
                v = lo if direction < 0 else hi
                if math.isfinite(v) and v not in fits:
                    at(v)
                break
            f = fits[v][0] if v in fits else at(v)[0]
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
    out = {"grid": grid.tolist(), "objective": [fits[v][0] for v in grid], "mean": mean, "std": std,
           "interval": [float(q[0]), float(q[1])], "laplace_std": sd, "rise_at_2std": rises,
           "refits": refits[0], "runs": model.simulations - runs_before}
    if memory is not None:
        memory.found[name] = _entry(others, path, mu, sd, temper, out, refits[0], out["runs"])
    return out


def _best_start(fitter: Fit, starts: list[np.ndarray], scale: np.ndarray) -> State:
    """The loop's state at the start (values) of lowest objective, the candidates run together (where the FMU
    refuses every one, the first's SimulationError, as Fit.iterate raises it)."""
    thetas = [np.clip(s / scale, fitter.lo, fitter.hi) for s in starts]
    runs = fitter.model.simulate_many([t * scale for t in thetas])
    points: list[Point] = [fitter.objective.point(t, y) for t, y in zip(thetas, runs) if not isinstance(y, str)]
    best = min(points, key=lambda p: p.objective) if points else fitter.point(thetas[0])
    state = State(best)
    # as Fit.iterate starts: forward differences far from a solution, central ones once its steps are small
    state.method = "forward" if fitter.opts.differences == "auto" else fitter.opts.differences
    return state


def _entry(others: list[str], path: dict[float, np.ndarray], mu: float, sd: float, temper: float,
           marginal: dict | None, refits: int, runs: int) -> dict:
    """What a profile leaves in a Memory (JSON-ready): its refits (each grid value and the others' values there),
    the Gaussian marginal it was run from, and its outcome: "gaussian" (the Gaussian held at +-2 std, `marginal`
    None) or "profiled" (the marginal's mean, std, interval, grid and objective)."""
    grid = sorted(path)
    return {"outcome": "gaussian" if marginal is None else "profiled", "others_names": list(others),
            "grid": grid, "others": [[float(x) for x in path[v]] for v in grid], "mu": mu, "laplace_std": sd,
            "temper": float(temper), "refits": int(refits), "runs": int(runs),
            "marginal": None if marginal is None else {k: marginal[k] for k in ("mean", "std", "interval", "grid",
                                                                                "objective", "rise_at_2std")}}


def _stands(kept: dict, mu: float, sd: float, temper: float) -> bool:
    """Whether an earlier profile's outcome describes a fit of Gaussian marginal mu +- sd (see REUSE_SHIFT)."""
    sd0 = float(kept["laplace_std"])
    return (abs(mu - float(kept["mu"])) <= REUSE_SHIFT * sd0 and abs(sd / sd0 - 1) <= REUSE_SPREAD and
            abs(temper / float(kept.get("temper", 1.0)) - 1) <= REUSE_SPREAD)


def _carried(kept: dict, mu: float, sd: float, lo: float, hi: float) -> dict | None:
    """An earlier profile's outcome for a fit of Gaussian marginal mu +- sd: shifted by the change of the estimate,
    scaled by that of the Laplace std (None where the Gaussian held)."""
    outcome = kept["marginal"]
    if outcome is None:
        return None
    mu0, ratio = float(kept["mu"]), sd / float(kept["laplace_std"])

    def moved(v: float) -> float:
        return float(min(max(mu + (v - mu0) * ratio, lo), hi))
    return {"grid": [moved(v) for v in outcome["grid"]], "objective": list(outcome["objective"]),
            "mean": moved(outcome["mean"]), "std": float(outcome["std"]) * ratio,
            "interval": [moved(v) for v in outcome["interval"]], "laplace_std": sd,
            "rise_at_2std": list(outcome["rise_at_2std"]), "refits": 0, "runs": 0,
            "reused": {"mu": mu0, "laplace_std": float(kept["laplace_std"]), "records": kept.get("records")}}


def _own_logdet(problem: Problem, result: Laplace, j: int) -> float:
    """Half the log-determinant of the others' conditional covariance at the estimate (the Laplace term)."""
    keep = [i for i in range(result.values.size) if i != j]
    C = result.covariance
    cond = C[np.ix_(keep, keep)] - np.outer(C[keep, j], C[keep, j]) / C[j, j]
    sign, logdet = np.linalg.slogdet(cond)
    return 0.5 * logdet if sign > 0 else -np.inf

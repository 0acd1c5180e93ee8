"""The response-sensitivity identification loop (Han & Zhang 2018, done robustly) and its result."""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from hysid.problem import Problem
from hysid.regularization import SVDProblem, choose_lambda
from hysid.sensitivity import ResponseModel
from hysid.simulator import SimulationError


@dataclass
class Options:
    """How to identify; every number that steers the loop, with its default.

    Stopping: converged when the undamped (Gauss-Newton) linear model predicts a chi-square
    decrease below `chi2_tol`, chi-square measured with the noise variance estimated from the
    residual (a decrease that small cannot be told from noise); or when the last `stall_window`
    steps together lowered chi-square by less than `stall_chi2` (the iteration drifts along a
    direction the data do not determine; those parameters are flagged); or when an accepted step
    changes no scaled parameter by more than `xtol`,
    or lowers the cost by less than `ftol` of it; or when no step lowers the cost (lambda raised
    `max_retries` times) and either the residual is orthogonal to every sensitivity column within
    `gtol` (max_j |J_j . r| / (|J_j| |r|), MINPACK's measure) or its RMS is below `floor` times the
    weighted data's (noise-free data fitted to round-off). Not converged after `max_iterations`.
    """

    lambda_rule: str = "lcurve"  # "lcurve", "gcv" or "fixed"
    lambda_value: float | None = None  # for "fixed"
    differences: str = "auto"  # "forward", "central", or "auto": forward until steps fall below auto_switch
    auto_switch: float = 1e-2  # largest scaled step below which "auto" turns to central differences
    fd_step: float | None = None  # relative step of the scaled parameters (default by `differences`)
    max_iterations: int = 50
    xtol: float = 1e-10
    ftol: float = 1e-10
    gtol: float = 1e-6
    chi2_tol: float = 1e-2  # converged when even the undamped step would lower chi-square by less
    floor: float = 1e-9  # a weighted residual this small relative to the weighted data is the model's round-off
    stall_window: int = 5  # ... or when the last this many steps together lowered it by less than
    stall_chi2: float = 0.05  # this: a drift along parameters the data do not determine
    max_retries: int = 16  # lambda x 4 per retry
    adapt_lambda: bool = True  # damp less than the rule where the gain ratio allows (see identify)
    max_step: float = 1.0  # largest change of a scaled parameter in one iteration, relative to max(|theta|, 1)
    geodesic: bool = True  # second-order (geodesic acceleration) correction of each step, one more run
    geodesic_ratio: float = 0.75  # a step whose correction exceeds this fraction of it is refused
    geodesic_min_step: float = 1e-3  # smaller steps are in the quadratic regime: no correction
    undetermined_rse: float = 0.10  # flag parameters whose relative standard error exceeds this
    workers: int = 1
    hmax: float | None = None
    progress: bool = False


@dataclass
class Iteration:
    """One iteration: cost before and after, lambda of the rule and lambda used, largest scaled step, retries."""

    iteration: int
    cost: float
    new_cost: float
    lam_rule: float
    lam: float
    step: float
    retries: int
    active_bounds: list[str]
    predicted_chi2: float  # chi-square decrease the undamped linear model promises at this iteration
    lcurve: dict = field(repr=False)


@dataclass
class IdentificationResult:
    """Identified values with their standard errors and the diagnostics needed to trust them."""

    names: list[str]
    values: np.ndarray
    initial: np.ndarray
    std: np.ndarray
    correlation: np.ndarray
    singular_values: np.ndarray
    undetermined: list[str]
    converged: bool
    reason: str
    iterations: int
    simulations: int
    wall_time: float
    cost: float
    channels: list[str]
    noise_estimate: dict[str, float]
    fitted: np.ndarray = field(repr=False)
    history: list[Iteration] = field(repr=False)

    @property
    def parameters(self) -> dict[str, float]:
        """Identified values by FMU name."""
        return dict(zip(self.names, map(float, self.values)))

    def interval(self, name: str, z: float = 1.959964) -> tuple[float, float]:
        """Confidence interval of a parameter (95 % by default) from its standard error."""
        j = self.names.index(name)
        return float(self.values[j] - z * self.std[j]), float(self.values[j] + z * self.std[j])

    def to_dict(self) -> dict:
        """JSON-ready summary: parameters, std, converged, iterations, simulations and diagnostics."""
        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None
        return {
            "parameters": {n: float(v) for n, v in zip(self.names, self.values)},
            "std": {n: num(s) for n, s in zip(self.names, self.std)},
            "initial": {n: float(v) for n, v in zip(self.names, self.initial)},
            "converged": self.converged,
            "reason": self.reason,
            "iterations": self.iterations,
            "simulations": self.simulations,
            "wall_time": self.wall_time,
            "cost": self.cost,
            "undetermined": self.undetermined,
            "singular_values": [float(s) for s in self.singular_values],
            "correlation": [[num(c) for c in row] for row in self.correlation],
            "noise_estimate": self.noise_estimate,
            "history": [{k: v for k, v in asdict(h).items() if k != "lcurve"} for h in self.history],
        }


def _per_row(channel_values: np.ndarray, samples: int) -> np.ndarray:
    """A per-channel factor as a column over the flattened (sample, channel) rows of S and r."""
    return np.tile(channel_values, samples)[:, None]


def _cost(r: np.ndarray) -> float:
    return 0.5 * float(r @ r)


def identify(problem: Problem, options: Options | None = None, model: ResponseModel | None = None,
             start: np.ndarray | None = None) -> IdentificationResult:
    """Identify problem.identify from problem.measured by iterated damped least squares.

    Each iteration: residual r = W (measured - computed), sensitivities S by finite differences,
    step d = argmin |W S d - r|^2 + lambda^2 |d|^2 in scaled parameters (SVD), lambda by the rule;
    a step that does not lower the cost is not taken (lambda x 4, retry); bounds by projection
    with an active set; no scaled parameter theta moves more than `max_step` * max(|theta|, 1) in one
    iteration (the whole step is shortened).

    With `adapt_lambda` the lambda used is min(rule's lambda, remembered lambda), the memory kept
    as in Levenberg-Marquardt: the lambda used / 4 after a step whose cost reduction matches the
    linear prediction (gain ratio > 0.75), x 2 after a poor one (< 0.25). The L-curve corner is a
    noise-level argument; near the solution of a well-fitting model it over-damps the weakly
    determined directions and the iteration crawls. A step that needed retries (a raised lambda)
    never counts as convergence: a tiny step is then evidence of damping, not of a minimum. Damping the step (not the
    parameters) leaves the solution unbiased: the iteration stops only where S^T r = 0.

    With `geodesic` each step d gets the geodesic-acceleration correction of Transtrum & Sethna
    (2012), a = -(J^T J + lambda^2)^-1 J^T F_dd from one more run at theta + 0.1 d: weakly
    determined Bouc-Wen parameters make the cost a long curved valley, which plain damped
    Gauss-Newton steps crawl along.

    Standard errors come from the unregularized covariance at the solution,
    with each channel's noise variance estimated from its residual. `start` overrides the initial
    values; `model` reuses an open ResponseModel (and its workers).
    """
    opts = options or Options()
    t_start = time.perf_counter()
    own_model = model is None
    if model is None:
        model = ResponseModel(problem.building, problem.record, problem.channels, problem.identify,
                              workers=opts.workers, hmax=opts.hmax)
    sims_before = model.simulations
    try:
        # the matrices are small (samples x parameters): threaded BLAS gains nothing here, and its
        # idle threads spin on the cores the sensitivity workers need (seen: 0.65 s -> 0.45 s)
        with threadpool_limits(limits=1, user_api="blas"):
            return _loop(problem, opts, model, start, t_start, sims_before)
    finally:
        if own_model:
            model.close()


def _loop(problem: Problem, opts: Options, model: ResponseModel, start: np.ndarray | None, t_start: float,
          sims_before: int) -> IdentificationResult:
    scale = problem.scale
    lo, hi = problem.scaled_bounds()
    names = problem.identify
    data = problem.data()
    w = problem.weights()
    x0 = problem.initial_values() if start is None else np.asarray(start, float)
    theta = np.clip(x0 / scale, lo, hi)

    def residual(y: np.ndarray) -> np.ndarray:
        return ((data - y) * w).ravel()

    y = model.simulate(theta * scale)
    r = residual(y)
    cost = _cost(r)
    history: list[Iteration] = []
    converged, reason = False, f"iteration limit ({opts.max_iterations}) reached"
    bar = None
    if opts.progress:
        from tqdm import tqdm
        bar = tqdm(total=opts.max_iterations, desc="identify", unit="it", leave=False)
    weights_rows = _per_row(w, data.shape[0])
    iteration = 0
    J = None
    lam_memory = math.inf
    # forward differences are accurate enough far from the solution; near it the weakest directions
    # (singular values ~1e-6 of the largest for the paper's isolator) need central ones
    method = "forward" if opts.differences == "auto" else opts.differences
    for iteration in range(1, opts.max_iterations + 1):
        J = model.sensitivities(theta * scale, y, scale, lo, hi, method, opts.fd_step) * weights_rows
        dof = max(r.size - theta.size, 1)
        chi2_gain = _gauss_newton_decrease(J, r, theta, lo, hi) * dof / max(cost, 1e-300)
        if chi2_gain < opts.chi2_tol:
            converged, reason = True, f"predicted chi-square decrease below chi2_tol ({opts.chi2_tol:g})"
            break
        step, lam_rule, lam, curve, retries, new, gain = _damped_step(J, r, y, w, theta, lo, hi, cost, opts,
                                                                      model, scale, residual, lam_memory)
        if opts.adapt_lambda:
            lam_memory = lam / 4 if gain > 0.75 else lam * 2 if gain < 0.25 else lam
        if new is None and method == "forward" and opts.differences == "auto":
            method = "central"  # a failed search with forward differences: retry with better ones
            history.append(Iteration(iteration, cost, cost, lam_rule, lam, 0.0, retries, [], chi2_gain, curve))
            continue
        if new is None:
            norms = np.linalg.norm(J, axis=0) * max(float(np.linalg.norm(r)), 1e-300)
            grad = float(np.max(np.abs(J.T @ r) / np.maximum(norms, 1e-300)))
            relative = float(np.linalg.norm(r) / np.linalg.norm(data * w))
            converged = grad <= opts.gtol or relative <= opts.floor
            if grad <= opts.gtol:
                reason = f"no step lowers the cost at a stationary point (gradient measure {grad:.1e})"
            elif relative <= opts.floor:
                reason = f"no step lowers the cost: residual at round-off ({relative:.1e} of the data)"
            else:
                reason = (f"no step lowers the cost (lambda raised {opts.max_retries} times), "
                          f"gradient measure {grad:.1e} above gtol")
            history.append(Iteration(iteration, cost, cost, lam_rule, lam, 0.0, retries, [], chi2_gain, curve))
            break
        theta_new, y_new, r_new, cost_new = new
        active = [n for n, t, a, b in zip(names, theta_new, lo, hi) if t <= a or t >= b]
        history.append(Iteration(iteration, cost, cost_new, lam_rule, lam, float(np.max(np.abs(theta_new - theta))),
                                 retries, active, chi2_gain, curve))
        moved = float(np.max(np.abs(theta_new - theta)))
        drop = cost - cost_new
        if opts.differences == "auto" and moved < opts.auto_switch:
            method = "central"
        theta, y, r, cost = theta_new, y_new, r_new, cost_new
        if bar is not None:
            bar.update(1)
            bar.set_postfix(cost=f"{cost:.3e}", lam=f"{lam:.1e}")
        if retries:
            continue  # a step shortened by raising lambda says nothing about convergence
        if moved <= opts.xtol:
            converged, reason = True, f"step below xtol ({opts.xtol:g})"
            break
        window = history[-opts.stall_window:]
        if len(window) == opts.stall_window and all(h.step > 0 and h.retries == 0 for h in window):
            fallen = (window[0].cost - window[-1].new_cost) * dof / max(cost, 1e-300)
            if fallen < opts.stall_chi2:
                converged = True
                reason = (f"chi-square fell by {fallen:.2g} over the last {opts.stall_window} steps: "
                          "drifting along parameters the data do not determine")
                break
        if drop <= opts.ftol * cost:
            converged, reason = True, f"cost reduction below ftol ({opts.ftol:g})"
            break
    if bar is not None:
        bar.close()
    values = theta * scale
    # the covariance needs the sensitivities at the solution: those of the last iteration serve
    # when its step was negligible, else they are computed anew
    if history and history[-1].step <= 1e-6 and J is not None:
        S = J / weights_rows
    else:
        S = model.sensitivities(values, y, scale, lo, hi, method, opts.fd_step)
    std, corr, sv, noise = _uncertainty(S, data - y, scale, w, problem.channels)
    rse = np.where(values != 0, std / np.abs(np.where(values != 0, values, 1.0)), std)
    undetermined = [n for n, e in zip(names, rse) if not e <= opts.undetermined_rse]
    return IdentificationResult(
        names=list(names), values=values, initial=x0, std=std, correlation=corr, singular_values=sv,
        undetermined=undetermined, converged=converged, reason=reason, iterations=iteration,
        simulations=model.simulations - sims_before, wall_time=time.perf_counter() - t_start, cost=cost,
        channels=problem.channels, noise_estimate=noise, fitted=y, history=history)


def _damped_step(J, r, y, w, theta, lo, hi, cost, opts, model, scale, residual, lam_memory):
    """A step that lowers the cost: lambda from the rule (or the smaller remembered one), raised until one does.

    Returns (step, rule's lambda, lambda used, curve data, retries, accepted point or None, gain ratio).
    """
    p = theta.size
    free = np.ones(p, bool)
    # active set: a parameter on a bound that the step pushes outward is held there
    for _ in range(p):
        svd = SVDProblem.from_matrix(J[:, free], r)
        lam_rule, curve = choose_lambda(svd, opts.lambda_rule, r.size, opts.lambda_value)
        lam = min(lam_rule, lam_memory) if opts.adapt_lambda else lam_rule
        d = np.zeros(p)
        d[free] = svd.step(lam)
        out = free & (((theta <= lo) & (d < 0)) | ((theta >= hi) & (d > 0)))
        if not out.any():
            break
        free &= ~out
    if not free.any():
        return np.zeros(p), lam_rule, lam, curve, 0, None, 0.0
    s_max = float(svd.s[0]) if svd.s.size else 1.0
    for retry in range(opts.max_retries + 1):
        d = np.zeros(p)
        d[free] = svd.step(lam)
        biggest = float(np.max(np.abs(d) / np.maximum(np.abs(theta), 1.0)))
        if biggest > opts.max_step:
            d *= opts.max_step / biggest
        y_new = None
        if opts.geodesic and biggest > opts.geodesic_min_step:
            d, ok = _geodesic(d, svd, free, J, y, w, theta, lo, hi, lam, opts, model, scale)
            if not ok:
                lam = max(4.0 * lam, 1e-6 * s_max)
                continue
        theta_new = np.clip(theta + d, lo, hi)
        try:
            y_new = model.simulate(theta_new * scale)
        except SimulationError:
            y_new = None  # an unstable parameter set: rejected like a step that raises the cost
        if y_new is not None:
            r_new = residual(y_new)
            cost_new = _cost(r_new)
            if np.isfinite(cost_new) and cost_new < cost:
                predicted = cost - _cost(r - J @ (theta_new - theta))
                gain = (cost - cost_new) / predicted if predicted > 0 else 0.0
                return d, lam_rule, lam, curve, retry, (theta_new, y_new, r_new, cost_new), gain
        lam = max(4.0 * lam, 1e-6 * s_max)
    return d, lam_rule, lam, curve, opts.max_retries, None, 0.0


def _gauss_newton_decrease(J, r, theta, lo, hi) -> float:
    """Cost decrease the undamped linear model promises: the part of r in the range of the free columns."""
    free = ~(((theta <= lo) & (J.T @ r < 0)) | ((theta >= hi) & (J.T @ r > 0)))
    if not free.any():
        return 0.0
    U, s, _ = np.linalg.svd(J[:, free], full_matrices=False)
    keep = s > s[0] * 1e-12 if s.size else s > 0
    beta = U[:, keep].T @ r
    return 0.5 * float(beta @ beta)


def _geodesic(d, svd, free, J, y, w, theta, lo, hi, lam, opts, model, scale, h=0.1):
    """The step corrected by half its geodesic acceleration, and whether the correction is small enough."""
    probe = np.clip(theta + h * d, lo, hi)
    try:
        y_h = model.simulate(probe * scale)
    except SimulationError:
        return d, False
    # second directional derivative of the weighted model response along d
    f_dd = (2.0 / h) * (((y_h - y) * w).ravel() / h - J @ ((probe - theta) / h))
    a = np.zeros_like(d)
    a[free] = svd.solve(-f_dd, lam)
    size = float(np.linalg.norm(d))
    if size == 0 or 2.0 * np.linalg.norm(a) > opts.geodesic_ratio * size:
        return d, False
    return d + 0.5 * a, True


def _uncertainty(S: np.ndarray, residual: np.ndarray, scale: np.ndarray, w: np.ndarray, channels: list[str]):
    """Standard errors and correlations from the unregularized covariance, and the singular values
    of the weighted scaled sensitivity matrix; each channel's noise variance from its residual."""
    n, nc = residual.shape
    p = S.shape[1]
    dof = max(n - p / nc, 1.0)
    sigma = np.sqrt((residual ** 2).sum(axis=0) / dof)
    # weights relative to the quietest channel keep the SVD in range when the fit is exact
    # (sigma at round-off); the covariance is scaled back by that channel's variance
    ref = max(float(sigma.min()), 1e-300)
    Jw = S * _per_row(ref / np.maximum(sigma, 1e-300), n)
    U, s, Vt = np.linalg.svd(Jw, full_matrices=False)
    floor = s[0] * 1e-14 if s.size and s[0] > 0 else 1.0
    inv = 1.0 / np.maximum(s, floor) ** 2
    cov = (Vt.T * inv) @ Vt * ref ** 2
    std_scaled = np.sqrt(np.diag(cov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std_scaled, std_scaled)
    sv = np.linalg.svd(S * _per_row(w, n), compute_uv=False)
    return std_scaled * scale, corr, sv, dict(zip(channels, map(float, sigma)))


def multistart(problem: Problem, starts: int, spread: float, rng: np.random.Generator,
               options: Options | None = None) -> tuple[IdentificationResult, list[IdentificationResult]]:
    """Identify from `starts` random initial guesses up to `spread` (relative) off the building's values;
    returns the lowest-cost result and all of them."""
    opts = options or Options()
    lo, hi = problem.scaled_bounds()
    x0 = problem.initial_values()
    results = []
    with ResponseModel(problem.building, problem.record, problem.channels, problem.identify,
                       workers=opts.workers, hmax=opts.hmax) as model:
        for _ in range(starts):
            theta = np.clip(x0 / problem.scale * (1 + rng.uniform(-spread, spread, x0.size)), lo, hi)
            results.append(identify(problem, opts, model, start=theta * problem.scale))
    best = min(results, key=lambda res: res.cost)
    return best, results

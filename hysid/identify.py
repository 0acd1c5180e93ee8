"""The response-sensitivity identification loop (Han & Zhang 2018, done robustly, with a prior) and its result."""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np
from scipy.stats import chi2 as chi2_dist
from scipy.stats import truncnorm
from threadpoolctl import threadpool_limits

from hysid.problem import Problem
from hysid.regularization import RULES, SVDProblem, choose_lambda
from hysid.sensitivity import ResponseModel, Responses, stack
from hysid.simulator import SimulationError

DIFFERENCES = ("auto", "forward", "central")
#: the warm-up fits of the continuation stop after this many iterations, or at this predicted chi-square gain
WARMUP_ITERATIONS = 10
WARMUP_CHI2 = 1.0


@dataclass
class Options:
    """How to identify; every number that steers the loop, with its default.

    Stopping, all in chi-square units (the weighted data residual's squared norm, the noise variance
    being 1): converged when the undamped (Gauss-Newton) linear model of the posterior objective
    predicts a decrease below `chi2_tol` (a decrease that small cannot be told from noise); or when the
    last `stall_window` steps together lowered it by less than `stall_chi2`; or when an accepted step
    changes no scaled parameter by more than `xtol`, or lowers it by less than `ftol`; or when no step
    lowers it (lambda raised `max_retries` times) and either the residual is orthogonal to every
    sensitivity column within `gtol` (max_j |J_j . r| / (|J_j| |r|), MINPACK's measure) or its RMS is
    below `floor` times the data's (noise-free data fitted to round-off). Not converged after
    `max_iterations`, or when the fit fails the residual test after `restarts` restarts.
    """

    lambda_rule: str = "lcurve"  # "lcurve", "gcv" or "fixed"
    lambda_value: float | None = None  # for "fixed"
    differences: str = "auto"  # "forward", "central", or "auto": forward until steps fall below auto_switch
    auto_switch: float = 1e-2  # largest scaled step below which "auto" turns to central differences
    fd_step: float | None = None  # relative step of the scaled parameters (default by `differences`)
    max_iterations: int = 50
    xtol: float = 1e-10
    ftol: float = 1e-8  # chi-square units
    gtol: float = 1e-6
    chi2_tol: float = 1e-2  # converged when even the undamped step would lower chi-square by less
    floor: float = 1e-9  # a residual this small relative to the data is the model's round-off
    stall_window: int = 5  # ... or when the last this many steps together lowered it by less than
    stall_chi2: float = 0.05  # this
    max_retries: int = 16  # lambda x 4 per retry
    adapt_lambda: bool = True  # damp less than the rule where the gain ratio allows (see identify)
    max_step: float = 1.0  # largest change of a scaled parameter in one iteration, relative to max(|theta|, 1)
    geodesic: bool = True  # second-order (geodesic acceleration) correction of each step, one more run
    geodesic_ratio: float = 0.75  # a step whose correction exceeds this fraction of it is refused
    geodesic_min_step: float = 1e-3  # smaller steps are in the quadratic regime: no correction
    undetermined_rse: float = 0.10  # without a prior: flag parameters whose relative standard error exceeds this
    prior_dominated: float = 0.5  # flag parameters whose data share is below this
    noise_floor: float = 1e-12  # an estimated noise std never falls below this fraction of its channel's RMS
    fit_alpha: float = 1e-3  # the residual test refuses a correct fit this often (then a restart follows)
    exact_fit: float = 1e-5  # a residual below this fraction of the data is an exact fit: no residual test
    continuation: float = 1.0  # first window [s] of the warm-up fits on the records' first seconds (0: none)
    restarts: int = 3  # fits that fail the residual test are restarted from this many draws of the prior
    restart_spread: float = 0.3  # without a prior, restarts are drawn this far (relative, uniform) off the start
    profile: tuple[str, ...] = ("n",)  # kinds whose marginal is profiled where the Gaussian fails (hysid.profile)
    profile_share: tuple[float, float] = (0.05, 0.995)  # ... when their data share lies in between
    seed: int = 0  # of the restart draws
    workers: int = 1
    hmax: float | None = None
    input: str | None = None  # the simulator's input reconstruction (None: the simulator's default)
    progress: bool = False

    def __post_init__(self) -> None:
        if self.lambda_rule not in RULES:
            raise ValueError(f"lambda_rule must be one of {RULES}, not {self.lambda_rule!r}")
        if self.lambda_rule == "fixed" and (self.lambda_value is None or not self.lambda_value >= 0):
            raise ValueError("lambda_rule 'fixed' needs lambda_value >= 0")
        if self.differences not in DIFFERENCES:
            raise ValueError(f"differences must be one of {DIFFERENCES}, not {self.differences!r}")
        for name in ("max_iterations", "stall_window", "workers"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"{name} must be an integer >= 1, not {getattr(self, name)!r}")
        for name in ("max_retries", "restarts"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be an integer >= 0, not {getattr(self, name)!r}")
        if not (math.isfinite(self.continuation) and self.continuation >= 0):
            raise ValueError(f"continuation must be a number of seconds >= 0, not {self.continuation!r}")
        for name in ("auto_switch", "xtol", "ftol", "gtol", "chi2_tol", "floor", "stall_chi2", "max_step",
                     "geodesic_ratio", "geodesic_min_step", "undetermined_rse", "noise_floor", "exact_fit",
                     "restart_spread"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, not {v!r}")
        if not 0 < self.fit_alpha < 1:
            raise ValueError(f"fit_alpha must lie in (0, 1), not {self.fit_alpha!r}")
        lo, hi = self.profile_share
        if not 0 <= lo < hi <= 1:
            raise ValueError(f"profile_share must be (low, high) with 0 <= low < high <= 1, not {self.profile_share!r}")
        if not 0 <= self.prior_dominated <= 1:
            raise ValueError(f"prior_dominated must lie in [0, 1], not {self.prior_dominated!r}")
        if self.fd_step is not None and not (math.isfinite(self.fd_step) and self.fd_step > 0):
            raise ValueError(f"fd_step must be a positive number, not {self.fd_step!r}")
        if self.hmax is not None and not (math.isfinite(self.hmax) and self.hmax > 0):
            raise ValueError(f"hmax must be a positive number, not {self.hmax!r}")


@dataclass
class Iteration:
    """One iteration: objective before and after, lambda of the rule and lambda used, largest scaled step, retries."""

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
    """Identified values (the MAP, or the maximum-likelihood fit without a prior) with their posterior
    standard deviations and the diagnostics needed to trust them."""

    names: list[str]
    values: np.ndarray
    initial: np.ndarray
    std: np.ndarray
    correlation: np.ndarray
    covariance: np.ndarray  # posterior covariance in the parameters' units
    prior_std: np.ndarray  # inf where there is no prior information
    data_share: np.ndarray  # 1 - posterior variance / prior variance (1 without a prior)
    singular_values: np.ndarray
    undetermined: list[str]
    prior_dominated: list[str]
    converged: bool
    reason: str
    iterations: int
    simulations: int
    wall_time: float
    cost: float  # the objective: negative log posterior up to a constant
    chi2: float  # the weighted data residual's squared norm
    channels: list[list[str]]
    noise_estimate: list[dict[str, float]]
    fit_test: dict
    restarts: int
    fitted: Responses = field(repr=False)
    history: list[Iteration] = field(repr=False)
    at_bounds: list[str] = field(default_factory=list)
    bounds: list[tuple[float, float]] = field(default_factory=list)  # of each parameter, for the intervals
    profiles: dict[str, dict] = field(default_factory=dict)  # marginals profiled where the Gaussian fails

    @property
    def parameters(self) -> dict[str, float]:
        """Identified values by FMU name."""
        return dict(zip(self.names, map(float, self.values)))

    @property
    def flags(self) -> dict[str, list[str]]:
        """Per parameter: "prior-dominated" (data share below the threshold), "undetermined" (no prior and a
        relative std above the threshold), "at-bound"."""
        out: dict[str, list[str]] = {}
        for n in self.names:
            f = [label for label, group in (("prior-dominated", self.prior_dominated),
                                            ("undetermined", self.undetermined), ("at-bound", self.at_bounds))
                 if n in group]
            out[n] = f
        return out

    def interval(self, name: str, level: float = 0.95) -> tuple[float, float]:
        """Central credible interval of a parameter (95 % by default): the Gaussian posterior restricted to
        the parameter's bounds (a truncated normal), so that an estimate near a bound such as n >= 1 gets
        the skewed interval it has, not a symmetric one reaching past the bound."""
        j = self.names.index(name)
        if name in self.profiles and level == 0.95:
            return tuple(self.profiles[name]["interval"])
        mu, sd = float(self.values[j]), float(self.std[j])
        lo, hi = self.bounds[j] if self.bounds else (-math.inf, math.inf)
        if not (math.isfinite(sd) and sd > 0):
            return (mu, mu) if sd == 0 else (lo, hi)
        q = (1 - level) / 2
        a, b = (lo - mu) / sd, (hi - mu) / sd
        low, high = truncnorm.ppf([q, 1 - q], a, b, loc=mu, scale=sd)
        return float(low), float(high)

    def to_dict(self) -> dict:
        """JSON-ready summary: parameters, std, data share, flags, converged, and the diagnostics."""
        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None
        return {
            "parameters": {n: float(v) for n, v in zip(self.names, self.values)},
            "std": {n: num(s) for n, s in zip(self.names, self.std)},
            "interval": {n: [num(v) for v in self.interval(n)] for n in self.names},
            "prior_std": {n: num(s) for n, s in zip(self.names, self.prior_std)},
            "data_share": {n: float(s) for n, s in zip(self.names, self.data_share)},
            "flags": self.flags,
            "initial": {n: float(v) for n, v in zip(self.names, self.initial)},
            "converged": self.converged,
            "reason": self.reason,
            "iterations": self.iterations,
            "simulations": self.simulations,
            "wall_time": self.wall_time,
            "cost": self.cost,
            "chi2": self.chi2,
            "undetermined": self.undetermined,
            "prior_dominated": self.prior_dominated,
            "singular_values": [float(s) for s in self.singular_values],
            "correlation": [[num(c) for c in row] for row in self.correlation],
            "covariance": [[num(c) for c in row] for row in self.covariance],
            "noise_estimate": self.noise_estimate,
            "fit_test": self.fit_test,
            "restarts": self.restarts,
            "profiles": self.profiles,
            "history": [{k: v for k, v in asdict(h).items() if k != "lcurve"} for h in self.history],
        }


# ---------------------------------------------------------------------------------------------- objective
@dataclass
class _Point:
    """Where the iteration stands: parameters, computed responses, noise levels, residual, objective."""

    theta: np.ndarray  # scaled parameters
    y: Responses
    sigma: np.ndarray  # noise std of each (record, channel) group at this point
    resid: np.ndarray  # measured - computed, stacked rows (unweighted)
    r: np.ndarray  # weighted data rows, then prior rows
    objective: float
    chi2: float


class _Objective:
    """The negative log posterior of a problem: weighted data misfit (each channel's noise known or
    marginalized) plus the prior's quadratic form, in scaled parameters."""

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

    def point(self, theta: np.ndarray, y: Responses) -> _Point:
        resid = self.data - stack(y)
        ssr = np.bincount(self.group, resid ** 2, minlength=self.n.size)
        sigma = self.sigma(ssr)
        r_data = resid / sigma[self.group]
        r_prior = self.R @ (self.theta0 - theta)
        # known noise: chi-square / 2; unknown: its variance marginalized (Jeffreys) gives n/2 log(ssr)
        data_term = np.where(self.known, ssr / (2 * np.where(self.known, self.given, 1.0) ** 2),
                             self.n / 2 * np.log(ssr + self.n * self.floor2))
        objective = float(data_term.sum() + 0.5 * r_prior @ r_prior)
        return _Point(theta, y, sigma, resid, np.concatenate([r_data, r_prior]), objective, float(r_data @ r_data))

    def jacobian(self, S: np.ndarray, pt: _Point) -> np.ndarray:
        """The weighted data sensitivities of a point, with the prior's rows below."""
        return np.vstack([S / pt.sigma[self.group][:, None], self.R])

    def relative_residual(self, pt: _Point) -> float:
        return float(np.linalg.norm(pt.resid) / max(np.linalg.norm(self.data), 1e-300))


@dataclass
class _State:
    """The iteration's state: the current point, its sensitivities and whether they are current."""

    point: _Point
    S: np.ndarray | None = None  # unweighted d y / d theta at `point`
    J: np.ndarray | None = None  # weighted, with the prior rows
    current: bool = False
    method: str = "forward"
    lam_memory: float = math.inf

    def move(self, point: _Point) -> None:
        self.point, self.current = point, False


@dataclass
class Step:
    """The outcome of one damped step: the step, the lambdas, the L-curve, retries, and the accepted
    point (None when no step lowered the objective)."""

    d: np.ndarray
    lam_rule: float
    lam: float
    curve: dict
    retries: int
    accepted: _Point | None
    gain: float


# ---------------------------------------------------------------------------------------------- loop
def identify(problem: Problem, options: Options | None = None, model: ResponseModel | None = None,
             start: np.ndarray | None = None) -> IdentificationResult:
    """Identify problem.identify from the measured records by iterated damped least squares.

    The estimate is the MAP: it minimizes |W (measured - computed)|^2 + |R (theta - theta0)|^2 with
    R^T R the prior precision (no prior term without a prior: then it is the maximum-likelihood fit);
    a channel whose noise level is not given has its variance estimated with the parameters
    (marginalized under a Jeffreys prior: the data term becomes n/2 log of its residual sum of squares).

    Each iteration: residual r, sensitivities S by finite differences, step
    d = argmin |J d - r|^2 + lambda^2 |d|^2 in scaled parameters (SVD) with the prior's rows in J and
    r, lambda by the rule (the paper's L-curve by default); a step that does not lower the objective is
    not taken (lambda x 4, retry); bounds by projection with an active set; no scaled parameter theta
    moves more than `max_step` * max(|theta|, 1) in one iteration (the whole step is shortened).

    With `adapt_lambda` the lambda used is min(rule's lambda, remembered lambda), the memory kept
    as in Levenberg-Marquardt: the lambda used / 4 after a step whose decrease matches the linear
    prediction (gain ratio > 0.75), x 2 after a poor one (< 0.25). The L-curve corner is a
    noise-level argument; near the solution of a well-fitting model it over-damps the weakly
    determined directions and the iteration crawls. A step that needed retries (a raised lambda)
    never counts as convergence. Damping the step (not the parameters) leaves the estimate where the
    objective is stationary.

    With `geodesic` each step d gets the geodesic-acceleration correction of Transtrum & Sethna
    (2012), a = -(J^T J + lambda^2)^-1 J^T F_dd from one more run at theta + 0.1 d.

    A fit whose residual the noise cannot explain (a local minimum, or a model that does not describe
    the data: the residual test) is restarted from draws of the prior (`restarts`); the lowest
    objective is kept. The covariance is the posterior's, (S^T Sigma^-1 S + P0^-1)^-1 at the estimate
    (Laplace), with the noise of each channel as given or estimated. `start` overrides the initial
    values (the prior stays centred where the problem says); `model` reuses an open ResponseModel (and
    its threads) built for this problem.
    """
    opts = options or Options()
    t_start = time.perf_counter()
    own_model = model is None
    if model is None:
        model = ResponseModel(problem, workers=opts.workers, hmax=opts.hmax, input=opts.input)
    else:
        model.check(problem)
    sims_before = model.simulations
    try:
        # the matrices are small (samples x parameters): threaded BLAS gains nothing here, and its
        # idle threads spin on the cores the FMU threads need
        with threadpool_limits(limits=1, user_api="blas"):
            objective = _Objective(problem, opts)
            lo, hi = problem.scaled_bounds()
            x0 = problem.initial_values() if start is None else np.asarray(start, float)
            result = _continued(problem, objective, opts, model, np.clip(x0 / problem.scale, lo, hi))
            rng = np.random.default_rng(opts.seed)
            restarts = 0
            while not result.fit_test["passed"] and restarts < opts.restarts:
                restarts += 1
                theta = _draw_start(problem, objective, opts, rng, lo, hi)
                again = _continued(problem, objective, opts, model, theta)
                if again.cost < result.cost:
                    result = again
            result.restarts = restarts
            result.initial = x0
            if not result.fit_test["passed"]:
                test = result.fit_test
                result.converged = False
                result.reason = (f"the residual is not what the noise explains ({test['test']}: "
                                 f"{test['statistic']:.3g} > {test['threshold']:.3g}) after {restarts} restarts: a "
                                 f"local minimum, or a model that does not describe the data; the optimizer's stop: "
                                 f"{result.reason}")
            if opts.profile and result.fit_test["passed"]:
                _profiled(problem, result, opts, model)
            result.simulations = model.simulations - sims_before
            result.wall_time = time.perf_counter() - t_start
            return result
    finally:
        if own_model:
            model.close()


def _profiled(problem: Problem, result: IdentificationResult, opts: Options, model: ResponseModel) -> None:
    """Replace the Gaussian std and interval of the parameters of the kinds in opts.profile by their
    profiled marginal's, where the profile shows the Gaussian one fails (hysid.profile)."""
    from hysid.profile import profile
    lo, hi = opts.profile_share
    for j, name in enumerate(result.names):
        if name.split("[")[0] not in opts.profile or not lo < result.data_share[j] < hi:
            continue
        found = profile(problem, result, j, opts, model)
        if found is None:
            continue
        ratio = found["std"] / result.std[j]
        result.covariance[j, :] *= ratio
        result.covariance[:, j] *= ratio
        result.std[j] = found["std"]
        prior_var = result.prior_std[j] ** 2
        if math.isfinite(prior_var):
            result.data_share[j] = 1 - found["std"] ** 2 / prior_var
            if result.data_share[j] < opts.prior_dominated and name not in result.prior_dominated:
                result.prior_dominated.append(name)
        result.profiles[name] = found


def _windows(problem: Problem, opts: Options) -> list[float]:
    """Durations of the warm-up fits: from `continuation` seconds, doubling, below 3/4 of the longest record."""
    longest = max(e.record.duration for e in problem.experiments)
    out, w = [], opts.continuation
    while 0 < w < 0.75 * longest:
        out.append(w)
        w *= 2
    return out


def _continued(problem: Problem, objective: _Objective, opts: Options, model: ResponseModel,
               theta: np.ndarray) -> IdentificationResult:
    """The fit from `theta`, reached through fits of the records' first seconds, each window twice the last.

    A response fitted over a long record has many local minima: a frequency a little off puts the
    computed response out of phase after a few cycles. Over the first second or two the basin of the
    right answer is wide; each fit warm-starts the next, longer one.
    """
    lo, hi = problem.scaled_bounds()
    # a warm start needs no tight fit: a few iterations, and none past an exact fit
    loose = replace(opts, max_iterations=min(opts.max_iterations, WARMUP_ITERATIONS),
                    chi2_tol=max(opts.chi2_tol, WARMUP_CHI2))
    for duration in _windows(problem, opts):
        sub = problem.window(duration)
        warm = _iterate(sub, _Objective(sub, opts), loose, model.view(sub), theta, warmup=True)[0]
        theta = np.clip(warm.point.theta * sub.scale / problem.scale, lo, hi)  # via the values: sub's scale
    return _solve(problem, objective, opts, model, theta)


def _draw_start(problem: Problem, objective: _Objective, opts: Options, rng: np.random.Generator,
                lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """A restart: the prior drawn inside the bounds (or a uniform spread where there is no prior)."""
    p = lo.size
    has = np.isfinite(objective.prior_var)
    cov = np.zeros((p, p))
    if problem.prior is not None and has.any():
        cov[np.ix_(has, has)] = problem.prior.cov[np.ix_(has, has)] / np.outer(problem.scale[has], problem.scale[has])
    base = np.where(has, objective.theta0, problem.initial_values() / problem.scale)
    theta = base
    for _ in range(100):
        theta = base.copy()
        if has.any():
            theta[has] = rng.multivariate_normal(base[has], cov[np.ix_(has, has)])
        theta[~has] = base[~has] * (1 + rng.uniform(-opts.restart_spread, opts.restart_spread, int((~has).sum())))
        if np.all((theta >= lo) & (theta <= hi)):
            return theta
    return np.clip(theta, lo, hi)


def _solve(problem: Problem, objective: _Objective, opts: Options, model: ResponseModel,
           theta: np.ndarray) -> IdentificationResult:
    """One run of the loop from scaled parameters `theta`, and its result."""
    state, converged, reason, iteration, history = _iterate(problem, objective, opts, model, theta)
    # the covariance needs the sensitivities at the estimate: those of the last iteration when current
    lo, hi = problem.scaled_bounds()
    _ensure_sensitivities(state, objective, model, problem.scale, lo, hi, opts)
    return _result(problem, objective, state, opts, converged, reason, iteration, history)


def _iterate(problem: Problem, objective: _Objective, opts: Options, model: ResponseModel, theta: np.ndarray,
             warmup: bool = False) -> tuple[_State, bool, str, int, list[Iteration]]:
    """The loop from scaled parameters `theta` (a `warmup` also stops at an exact fit): the last state,
    converged, the reason, iterations, history."""
    scale = problem.scale
    lo, hi = problem.scaled_bounds()
    names = problem.identify
    history: list[Iteration] = []
    converged, reason = False, f"iteration limit ({opts.max_iterations}) reached"
    try:
        state = _State(objective.point(theta, model.simulate(theta * scale)))
    except SimulationError as exc:
        raise SimulationError(f"the FMU refuses the initial values: {exc}") from None
    # forward differences are accurate enough far from the solution; near it the weakest directions
    # (singular values ~1e-6 of the largest for the paper's isolator) need central ones
    state.method = "forward" if opts.differences == "auto" else opts.differences
    bar = None
    if opts.progress:
        from tqdm import tqdm
        bar = tqdm(total=opts.max_iterations, desc="identify", unit="it", leave=False)
    iteration = 0
    for iteration in range(1, opts.max_iterations + 1):
        pt = state.point
        if warmup and objective.relative_residual(pt) <= opts.exact_fit:
            converged, reason = True, "warm-up fit exact"
            break
        _ensure_sensitivities(state, objective, model, scale, lo, hi, opts)
        chi2_gain = 2 * _gauss_newton_decrease(state.J, pt.r, pt.theta, lo, hi)
        if chi2_gain < opts.chi2_tol:
            converged, reason = True, f"predicted chi-square decrease below chi2_tol ({opts.chi2_tol:g})"
            break
        step = _damped_step(state, objective, opts, model, scale, lo, hi)
        if opts.adapt_lambda:
            state.lam_memory = step.lam / 4 if step.gain > 0.75 else step.lam * 2 if step.gain < 0.25 else step.lam
        if step.accepted is None:
            history.append(Iteration(iteration, pt.objective, pt.objective, step.lam_rule, step.lam, 0.0,
                                     step.retries, [], chi2_gain, step.curve))
            if state.method == "forward" and opts.differences == "auto":
                state.method, state.current = "central", False  # a failed search: retry with better differences
                continue
            converged, reason = _stationary(state, objective, opts, lo, hi)
            break
        new = step.accepted
        moved = float(np.max(np.abs(new.theta - pt.theta)))
        active = [n for n, t, a, b in zip(names, new.theta, lo, hi) if t <= a or t >= b]
        history.append(Iteration(iteration, pt.objective, new.objective, step.lam_rule, step.lam, moved,
                                 step.retries, active, chi2_gain, step.curve))
        if opts.differences == "auto" and moved < opts.auto_switch:
            state.method = "central"
        state.move(new)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(objective=f"{new.objective:.6g}", lam=f"{step.lam:.1e}")
        stop = _stopped(history, moved, step.retries, opts)
        if stop is not None:
            converged, reason = stop
            break
    if bar is not None:
        bar.close()
    return state, converged, reason, iteration, history


def _ensure_sensitivities(state: _State, objective: _Objective, model: ResponseModel, scale: np.ndarray,
                          lo: np.ndarray, hi: np.ndarray, opts: Options) -> None:
    if state.current:
        return
    pt = state.point
    state.S = model.sensitivities(pt.theta * scale, pt.y, scale, lo, hi, state.method, opts.fd_step)
    state.J = objective.jacobian(state.S, pt)
    state.current = True


def _stopped(history: list[Iteration], moved: float, retries: int, opts: Options) -> tuple[bool, str] | None:
    """Whether an accepted step ends the iteration: (converged, reason), or None to go on."""
    if retries:
        return None  # a step shortened by raising lambda says nothing about convergence
    if moved <= opts.xtol:
        return True, f"step below xtol ({opts.xtol:g})"
    window = history[-opts.stall_window:]
    if len(window) == opts.stall_window and all(h.step > 0 and h.retries == 0 for h in window):
        fallen = 2 * (window[0].cost - window[-1].new_cost)
        if fallen < opts.stall_chi2:
            return True, (f"chi-square fell by {fallen:.2g} over the last {opts.stall_window} steps: no "
                          "further progress")
    h = history[-1]
    if 2 * (h.cost - h.new_cost) <= opts.ftol:
        return True, f"chi-square decrease below ftol ({opts.ftol:g})"
    return None


def _stationary(state: _State, objective: _Objective, opts: Options, lo: np.ndarray,
                hi: np.ndarray) -> tuple[bool, str]:
    """No step lowers the objective: converged at a (bound-constrained) stationary point or at round-off,
    or stuck."""
    J, r, theta = state.J, state.point.r, state.point.theta
    g = J.T @ r  # the descent direction: a bound that it points out of holds its parameter (KKT)
    g = np.where(_outward(theta, lo, hi, g), 0.0, g)
    norms = np.linalg.norm(J, axis=0) * max(float(np.linalg.norm(r)), 1e-300)
    grad = float(np.max(np.abs(g) / np.maximum(norms, 1e-300)))
    relative = objective.relative_residual(state.point)
    if grad <= opts.gtol:
        return True, f"no step lowers the objective at a stationary point (gradient measure {grad:.1e})"
    if relative <= opts.floor:
        return True, f"no step lowers the objective: residual at round-off ({relative:.1e} of the data)"
    return False, (f"no step lowers the objective (lambda raised {opts.max_retries} times), gradient measure "
                   f"{grad:.1e} above gtol")


def _damped_step(state: _State, objective: _Objective, opts: Options, model: ResponseModel, scale: np.ndarray,
                 lo: np.ndarray, hi: np.ndarray) -> Step:
    """A step that lowers the objective: lambda from the rule (or the smaller remembered one), raised until one does."""
    J, pt = state.J, state.point
    r, theta = pt.r, pt.theta
    p = theta.size
    free = np.ones(p, bool)
    svd, lam_rule, lam, curve = None, 0.0, 0.0, {}
    # active set: a parameter on a bound that the step pushes outward is held there
    for _ in range(p):
        svd = SVDProblem.from_matrix(J[:, free], r)
        lam_rule, curve = choose_lambda(svd, opts.lambda_rule, r.size, opts.lambda_value)
        lam = min(lam_rule, state.lam_memory) if opts.adapt_lambda else lam_rule
        d = np.zeros(p)
        d[free] = svd.step(lam)
        out = free & _outward(theta, lo, hi, d)
        if not out.any():
            break
        free &= ~out
        if not free.any():
            return Step(np.zeros(p), lam_rule, lam, curve, 0, None, 0.0)  # every parameter held at a bound
    # a retry raises lambda four-fold, from at least the smallest singular value: below it lambda damps nothing
    s_low = float(svd.s[-1]) if svd.s.size and svd.s[-1] > 0 else 1.0
    d = np.zeros(p)
    for retry in range(opts.max_retries + 1):
        d = np.zeros(p)
        d[free] = svd.step(lam)
        biggest = float(np.max(np.abs(d) / np.maximum(np.abs(theta), 1.0)))
        if biggest > opts.max_step:
            d *= opts.max_step / biggest
        if opts.geodesic and biggest > opts.geodesic_min_step:
            d, ok = _geodesic(d, svd, free, state, objective, lam, opts, model, scale, lo, hi)
            if not ok:
                lam = max(4.0 * lam, s_low)
                continue
        theta_new = np.clip(theta + d, lo, hi)
        try:
            new = objective.point(theta_new, model.simulate(theta_new * scale))
        except SimulationError:
            new = None  # an unstable parameter set: rejected like a step that raises the objective
        if new is not None and np.isfinite(new.objective) and new.objective < pt.objective:
            rest = r - J @ (theta_new - theta)
            predicted = 0.5 * float(r @ r - rest @ rest)
            gain = (pt.objective - new.objective) / predicted if predicted > 0 else 0.0
            return Step(d, lam_rule, lam, curve, retry, new, gain)
        lam = max(4.0 * lam, s_low)
    return Step(d, lam_rule, lam, curve, opts.max_retries, None, 0.0)


def _outward(theta: np.ndarray, lo: np.ndarray, hi: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Which parameters sit on a bound that the direction `v` points out of (they are held there)."""
    return ((theta <= lo) & (v < 0)) | ((theta >= hi) & (v > 0))


def _gauss_newton_decrease(J: np.ndarray, r: np.ndarray, theta: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Decrease the undamped linear model promises: the part of r in the range of the free columns."""
    g = J.T @ r
    free = ~_outward(theta, lo, hi, g)
    if not free.any():
        return 0.0
    U, s, _ = np.linalg.svd(J[:, free], full_matrices=False)
    keep = s > s[0] * 1e-12 if s.size else s > 0
    beta = U[:, keep].T @ r
    return 0.5 * float(beta @ beta)


def _geodesic(d, svd, free, state: _State, objective: _Objective, lam, opts, model, scale, lo, hi, h=0.1):
    """The step corrected by half its geodesic acceleration, and whether the correction is small enough."""
    pt = state.point
    probe = np.clip(pt.theta + h * d, lo, hi)
    try:
        y_h = model.simulate(probe * scale)
    except SimulationError:
        return d, False
    # second directional derivative of the weighted model response along d (the prior's rows are linear)
    n_data = objective.data.size
    w = 1.0 / pt.sigma[objective.group]
    f_dd = np.zeros(pt.r.size)
    f_dd[:n_data] = (2.0 / h) * ((stack(y_h) - stack(pt.y)) * w / h - state.J[:n_data] @ ((probe - pt.theta) / h))
    a = np.zeros_like(d)
    a[free] = svd.solve(-f_dd, lam)
    size = float(np.linalg.norm(d))
    if size == 0 or 2.0 * np.linalg.norm(a) > opts.geodesic_ratio * size:
        return d, False
    return d + 0.5 * a, True


# ---------------------------------------------------------------------------------------------- result
def _posterior(objective: _Objective, S: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Posterior covariance of the scaled parameters (J^T J + R^T R)^-1."""
    A = np.vstack([S / sigma[objective.group][:, None], objective.R])
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    floor = s[0] * 1e-14 if s.size and s[0] > 0 else 1.0
    cov = (Vt.T / np.maximum(s, floor) ** 2) @ Vt
    return (cov + cov.T) / 2


def _data_share(objective: _Objective, cov: np.ndarray) -> np.ndarray:
    """1 - posterior variance / prior variance per parameter (1 where the prior is flat)."""
    return np.where(np.isfinite(objective.prior_var), 1 - np.diag(cov) / objective.prior_var, 1.0)


def _fit_test(objective: _Objective, pt: _Point, p_eff: float, opts: Options) -> dict:
    """Is the residual what the noise explains?

    Unknown noise levels: each channel's residual must be white; under white noise n rho1^2 of its
    lag-one autocorrelation is chi-square(1), so the sum over channels is tested. Known levels: the
    chi-square of the fit against its degrees of freedom as well. A misfit left by a local minimum (or
    by a model that does not describe the data) is a smooth signal: rho1 near 1.
    """
    relative = objective.relative_residual(pt)
    # the share of each channel's sum of squares that the fit explains, averaged: near 0 for data the
    # model does not describe at all (noise in place of a response), whatever the test says
    explained = float(np.mean([1 - float(pt.resid[idx] @ pt.resid[idx]) / max(float(objective.data[idx] @
                                                                                  objective.data[idx]), 1e-300)
                               for idx in objective.rows]))
    if relative <= opts.exact_fit:
        return {"test": "exact fit", "passed": True, "statistic": relative, "threshold": opts.exact_fit,
                "explained": explained}
    q = 0.0
    for idx in objective.rows:
        e = pt.resid[idx]
        denom = float(e @ e)
        rho = float(e[1:] @ e[:-1]) / denom if denom > 0 else 0.0
        q += idx.size * rho ** 2
    dof = len(objective.rows)
    threshold = float(chi2_dist.ppf(1 - opts.fit_alpha, dof))
    out = {"test": "residual whiteness (sum of n rho1^2)", "statistic": q, "threshold": threshold, "dof": dof,
           "passed": q <= threshold, "explained": explained}
    if objective.known.any():
        rows = np.concatenate([objective.rows[g] for g in np.flatnonzero(objective.known)])
        chi2 = float(np.sum((pt.resid[rows] / pt.sigma[objective.group[rows]]) ** 2))
        nu = max(rows.size - p_eff * rows.size / objective.data.size, 1.0)
        limit = float(chi2_dist.ppf(1 - opts.fit_alpha, nu))
        out.update(chi2=chi2, chi2_dof=nu, chi2_threshold=limit)
        if chi2 > limit:
            out.update(test="chi-square of the channels with a given noise level", statistic=chi2, threshold=limit,
                       passed=False)
    return out


def _result(problem: Problem, objective: _Objective, state: _State, opts: Options, converged: bool, reason: str,
            iteration: int, history: list[Iteration]) -> IdentificationResult:
    pt = state.point
    scale = problem.scale
    names = problem.identify
    lo, hi = problem.scaled_bounds()
    cov = _posterior(objective, state.S, pt.sigma)
    p_eff = float(np.clip(_data_share(objective, cov), 0, 1).sum())
    sigma = pt.sigma
    if not objective.known.all():  # given noise levels stand; estimated ones are
        # re-estimated with the degrees of freedom the fit used (the data's share of the parameters,
        # spread over the channels by their samples)
        ssr = np.bincount(objective.group, pt.resid ** 2, minlength=objective.n.size)
        dof = np.maximum(objective.n - p_eff * objective.n / objective.data.size, 1.0)
        sigma = objective.sigma(ssr, dof)
        cov = _posterior(objective, state.S, sigma)
    share = _data_share(objective, cov)
    sv = np.linalg.svd(state.S / sigma[objective.group][:, None], compute_uv=False)  # the data's alone
    cov_nat = cov * np.outer(scale, scale)
    std = np.sqrt(np.diag(cov_nat))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov_nat / np.outer(std, std)
    values = pt.theta * scale
    rse = np.where(values != 0, std / np.abs(np.where(values != 0, values, 1.0)), std)
    # without a prior a weak direction shows as a large relative std; with one, as a small data share
    undetermined = [n for n, e in zip(names, rse) if not e <= opts.undetermined_rse] if problem.prior is None else []
    prior_dominated = [n for n, s in zip(names, share) if s < opts.prior_dominated]
    at_bounds = [n for n, t, a, b in zip(names, pt.theta, lo, hi) if t <= a or t >= b]
    noise: list[dict[str, float]] = []
    g = 0
    for e in problem.experiments:
        noise.append({c: float(sigma[g + j]) for j, c in enumerate(e.channels)})
        g += len(e.channels)
    prior_std = np.sqrt(objective.prior_var) * scale
    return IdentificationResult(
        names=list(names), values=values, initial=pt.theta * scale, std=std, correlation=corr, covariance=cov_nat,
        prior_std=prior_std, data_share=share, singular_values=sv, undetermined=undetermined,
        prior_dominated=prior_dominated, converged=converged, reason=reason, iterations=iteration, simulations=0,
        wall_time=0.0, cost=pt.objective, chi2=pt.chi2, channels=[e.channels for e in problem.experiments],
        noise_estimate=noise, fit_test=_fit_test(objective, pt, p_eff, opts), restarts=0, fitted=pt.y,
        history=history, at_bounds=at_bounds, bounds=[problem.bounds[n] for n in names])


def multistart(problem: Problem, starts: int, spread: float, rng: np.random.Generator,
               options: Options | None = None) -> tuple[IdentificationResult, list[IdentificationResult]]:
    """Identify from `starts` random initial guesses up to `spread` (relative) off the building's values;
    returns the lowest-objective result and all of them."""
    opts = options or Options()
    lo, hi = problem.scaled_bounds()
    x0 = problem.initial_values()
    results = []
    with ResponseModel(problem, workers=opts.workers, hmax=opts.hmax, input=opts.input) as model:
        for _ in range(starts):
            theta = np.clip(x0 / problem.scale * (1 + rng.uniform(-spread, spread, x0.size)), lo, hi)
            results.append(identify(problem, opts, model, start=theta * problem.scale))
    best = min(results, key=lambda res: res.cost)
    return best, results

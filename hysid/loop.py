"""The damped least-squares iteration of the response-sensitivity method (Han & Zhang 2018), done robustly:
Tikhonov steps with lambda by the L-curve, Levenberg-Marquardt memory, geodesic acceleration, bounds by an
active set, stopping rules in chi-square terms, continuation over the records' first seconds."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from hysid.objective import Objective, Point
from hysid.options import Options
from hysid.problem import Problem
from hysid.regularization import SVDProblem, choose_lambda
from hysid.result import Iteration, Stop, Termination
from hysid.screening import autocorrelation_overlap
from hysid.sensitivity import ResponseModel, stack
from hysid.simulator import SimulationError

#: the warm-up fits of the continuation stop after this many iterations, or at this predicted chi-square gain
WARMUP_ITERATIONS = 10
WARMUP_CHI2 = 1.0


@dataclass
class State:
    """The iteration's state: the current point, its sensitivities and whether they are current."""

    point: Point
    S: np.ndarray | None = None  # unweighted d y / d theta at `point`
    J: np.ndarray | None = None  # weighted, with the prior rows
    current: bool = False
    method: str = "forward"
    lam_memory: float = math.inf

    def move(self, point: Point) -> None:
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
    accepted: Point | None
    gain: float


@dataclass
class Target:
    """An earlier start's best fit: a restart that comes within `cost` of its objective and `std` posterior
    std of its parameters has reached the same minimum, and stops there."""

    objective: float
    theta: np.ndarray  # scaled
    std: np.ndarray  # scaled posterior std
    cost: float
    spread: float

    def reached(self, pt: Point) -> bool:
        return (abs(pt.objective - self.objective) <= self.cost and
                bool(np.all(np.abs(pt.theta - self.theta) <= self.spread * self.std)))


@dataclass
class Solution:
    """Where a run of the loop ended: the state (with the sensitivities at the end point), why it stopped,
    the iterations and their history, and the objective it minimized."""

    state: State
    termination: Termination
    iterations: int
    history: list[Iteration] = field(repr=False)
    objective: Objective

    @property
    def point(self) -> Point:
        return self.state.point


class Fit:
    """One problem being fitted: its objective, options and response model, with the scaled bounds; the
    loop's functions are its methods, so that what they share is said once."""

    def __init__(self, problem: Problem, objective: Objective, opts: Options, model: ResponseModel) -> None:
        self.problem, self.objective, self.opts, self.model = problem, objective, opts, model
        self.scale = problem.scale
        self.lo, self.hi = problem.scaled_bounds()

    @classmethod
    def for_problem(cls, problem: Problem, opts: Options, model: ResponseModel) -> Fit:
        """The fit of `problem` with its own objective, on a view of `model` (its FMU instances and threads)."""
        return cls(problem, Objective(problem, opts), opts, model.view(problem))

    def draw_start(self, rng: np.random.Generator) -> np.ndarray:
        """A restart in scaled parameters: the prior drawn inside the bounds (a uniform spread of
        opts.restart_spread around the start where a parameter has no prior)."""
        problem, objective = self.problem, self.objective
        p = self.lo.size
        has = np.isfinite(objective.prior_var)
        cov = np.zeros((p, p))
        if problem.prior is not None and has.any():
            cov[np.ix_(has, has)] = problem.prior.cov[np.ix_(has, has)] / np.outer(self.scale[has], self.scale[has])
        base = np.where(has, objective.theta0, problem.initial_values() / self.scale)
        theta = base
        spread = self.opts.restart_spread
        for _ in range(100):
            theta = base.copy()
            if has.any():
                theta[has] = rng.multivariate_normal(base[has], cov[np.ix_(has, has)])
            theta[~has] = base[~has] * (1 + rng.uniform(-spread, spread, int((~has).sum())))
            if np.all((theta >= self.lo) & (theta <= self.hi)):
                return theta
        return np.clip(theta, self.lo, self.hi)

    def collapsed(self, theta: np.ndarray) -> list[str]:
        """The stiffnesses on their exclusive lower bound at scaled parameters theta: a story without stiffness,
        which no structure that stands is (a start drawn far off can end there: 1 in 100 of the Bayesian Monte
        Carlo's at 5 % noise)."""
        return [n for n, t, a in zip(self.problem.identify, theta, self.lo) if n.split("[")[0] == "k" and t <= a]

    def point(self, theta: np.ndarray) -> Point:
        """The objective at scaled parameters theta (SimulationError where the FMU refuses them)."""
        return self.objective.point(theta, self.model.simulate(theta * self.scale))

    def ensure_sensitivities(self, state: State) -> None:
        """Make the state's sensitivities current (finite differences through the FMU)."""
        if state.current:
            return
        pt = state.point
        state.S = self.model.sensitivities(pt.theta * self.scale, pt.y, state.method, self.opts.fd_step)
        state.J = self.objective.jacobian(state.S, pt)
        state.current = True

    # ------------------------------------------------------------------------------------------ the loop
    def iterate(self, theta: np.ndarray, warmup: bool = False, target: Target | None = None,
                state: State | None = None) -> Solution:
        """The loop from scaled parameters `theta` (or from a `state` whose sensitivities may be reused); a
        `warmup` also stops at an exact fit, a restart with a `target` where it reaches it."""
        opts, objective = self.opts, self.objective
        names = self.problem.identify
        history: list[Iteration] = []
        termination = Termination(Stop.ITERATION_LIMIT, {"max_iterations": opts.max_iterations})
        if state is None:
            try:
                state = State(self.point(theta))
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
                termination = Termination(Stop.WARMUP_EXACT)
                break
            self.ensure_sensitivities(state)
            decrease, change = gauss_newton(state.J, pt.r, pt.theta, self.lo, self.hi)
            chi2_gain = 2 * decrease
            # the stall's tolerance is in white samples: a residual that is not white holds fewer (overlap >= 1). The
            # predicted gain's is not scaled: in a curved valley (Painter Street's Bouc-Wen fits) the linear model
            # promises less than the steps then deliver, and scaled it stopped fits 1-1.4 % of the signal short; a
            # warm-up's is no question of chance but of a basin reached, as loose as it is on purpose
            overlap = self.sample_overlap(state, change) if opts.effective_samples and not warmup else 1.0
            if chi2_gain < opts.chi2_tol:
                termination = Termination(Stop.PREDICTED, {"chi2_tol": opts.chi2_tol, "overlap": overlap})
                break
            step = self.damped_step(state)
            if opts.adapt_lambda:
                state.lam_memory = step.lam / 4 if step.gain > 0.75 else step.lam * 2 if step.gain < 0.25 else step.lam
            if step.accepted is None:
                history.append(Iteration(iteration, pt.objective, pt.objective, step.lam_rule, step.lam, 0.0,
                                         step.retries, [], chi2_gain, step.curve))
                if state.method == "forward" and opts.differences == "auto":
                    state.method, state.current = "central", False  # a failed search: retry with better differences
                    continue
                termination = self.stationary(state)
                break
            new = step.accepted
            moved = float(np.max(np.abs(new.theta - pt.theta)))
            active = [n for n, t, a, b in zip(names, new.theta, self.lo, self.hi) if t <= a or t >= b]
            history.append(Iteration(iteration, pt.objective, new.objective, step.lam_rule, step.lam, moved,
                                     step.retries, active, chi2_gain, step.curve))
            if opts.differences == "auto" and moved < opts.auto_switch:
                state.method = "central"
            state.move(new)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(objective=f"{new.objective:.6g}", lam=f"{step.lam:.1e}")
            if target is not None and target.reached(new):
                termination = Termination(Stop.AGREES, {"delta": new.objective - target.objective})
                break
            stop = stopped(history, moved, step.retries, opts, overlap)
            if stop is not None:
                termination = stop
                break
        if bar is not None:
            bar.close()
        return Solution(state, termination, iteration, history, objective)

    def solve(self, theta: np.ndarray, target: Target | None = None) -> Solution:
        """One run of the loop from scaled parameters `theta`, with the sensitivities at its end point."""
        solution = self.iterate(theta, target=target)
        # the covariance needs the sensitivities at the estimate: those of the last iteration when current (a
        # restart that reached an earlier start's fit is not used for its own)
        if solution.termination.stop != Stop.AGREES:
            self.ensure_sensitivities(solution.state)
        return solution

    def continued(self, theta: np.ndarray, target: Target | None = None) -> Solution:
        """The fit from `theta`, reached through fits of the records' first seconds, each window twice the last.

        A response fitted over a long record has many local minima: a frequency a little off puts the
        computed response out of phase after a few cycles. Over the first second or two the basin of the
        right answer is wide; each fit warm-starts the next, longer one.
        """
        opts, problem = self.opts, self.problem
        # a warm start needs no tight fit: a few iterations, and none past an exact fit
        loose = replace(opts, max_iterations=min(opts.max_iterations, WARMUP_ITERATIONS),
                        chi2_tol=max(opts.chi2_tol, WARMUP_CHI2))
        for duration in windows(problem, opts):
            sub = problem.window(duration)
            warm = Fit.for_problem(sub, loose, self.model).iterate(theta, warmup=True)
            theta = np.clip(warm.point.theta * sub.scale / problem.scale, self.lo, self.hi)  # via the values
        return self.solve(theta, target)

    def sample_overlap(self, state: State, full: np.ndarray | None = None) -> float:
        """How many of the residual's samples make one independent one for the gain the Gauss-Newton step promises:
        each channel's Bartlett factor (screening.autocorrelation_overlap) of that step's change of its response
        with its residual, weighted by its share of the change; 1 for a white residual. The stopping tolerances
        are chi-square gains that chance gives between white samples; a residual that is not white (a deck ringing
        at its frequency, which the model does not describe) makes a chance gain that many times larger, and a fit
        crawling along a valley by such gains has converged as far as the data tell (Rio Dell 2014: 0.01-0.1 per
        iteration over 50, the Bouc-Wen beta and gamma on their way to +-1e8). `full`: that change of every row, where
        the caller has it (gauss_newton)."""
        pt, objective = state.point, self.objective
        n_data = pt.r.size - objective.R.shape[0]
        if full is None:
            full = gauss_newton(state.J, pt.r, pt.theta, self.lo, self.hi)[1]
        change = full[:n_data]
        # the residual the step leaves: the part it is about to fit has the change's own autocorrelation, and would
        # make a white residual far from its minimum read as coloured
        rest = pt.r[:n_data] - change
        shares = [float(change[idx] @ change[idx]) for idx in objective.rows]
        factors = [autocorrelation_overlap(change[idx], rest[idx]) if w > 0 else 1.0
                   for idx, w in zip(objective.rows, shares)]
        # the prior's rows are no samples of a series: their share of the change counts once each
        prior = float(full[n_data:] @ full[n_data:])
        total = sum(shares) + prior
        return float((np.dot(shares, factors) + prior) / total) if total > 0 else 1.0

    # ------------------------------------------------------------------------------------------ one step
    def stationary(self, state: State) -> Termination:
        """No step lowers the objective: converged at a (bound-constrained) stationary point or at round-off,
        or stuck."""
        opts = self.opts
        J, r, theta = state.J, state.point.r, state.point.theta
        g = J.T @ r  # the descent direction: a bound that it points out of holds its parameter (KKT)
        g = np.where(outward(theta, self.lo, self.hi, g), 0.0, g)
        norms = np.linalg.norm(J, axis=0) * max(float(np.linalg.norm(r)), 1e-300)
        grad = float(np.max(np.abs(g) / np.maximum(norms, 1e-300)))
        relative = self.objective.relative_residual(state.point)
        if grad <= opts.gtol:
            return Termination(Stop.STATIONARY, {"grad": grad})
        if relative <= opts.floor:
            return Termination(Stop.ROUND_OFF, {"relative": relative})
        return Termination(Stop.STUCK, {"retries": opts.max_retries, "grad": grad})

    def damped_step(self, state: State) -> Step:
        """A step that lowers the objective: lambda from the rule (or the smaller remembered one), raised until one
        does."""
        opts, lo, hi = self.opts, self.lo, self.hi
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
            out = free & outward(theta, lo, hi, d)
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
                d, ok = self.geodesic(d, svd, free, state, lam)
                if not ok:
                    lam = max(4.0 * lam, s_low)
                    continue
            theta_new = np.clip(theta + d, lo, hi)
            try:
                new = self.point(theta_new)
            except SimulationError:
                new = None  # an unstable parameter set: rejected like a step that raises the objective
            if new is not None and np.isfinite(new.objective) and new.objective < pt.objective:
                rest = r - J @ (theta_new - theta)
                predicted = 0.5 * float(r @ r - rest @ rest)
                gain = (pt.objective - new.objective) / predicted if predicted > 0 else 0.0
                return Step(d, lam_rule, lam, curve, retry, new, gain)
            lam = max(4.0 * lam, s_low)
        return Step(d, lam_rule, lam, curve, opts.max_retries, None, 0.0)

    def geodesic(self, d: np.ndarray, svd: SVDProblem, free: np.ndarray, state: State, lam: float,
                 h: float = 0.1) -> tuple[np.ndarray, bool]:
        """The step corrected by half its geodesic acceleration, and whether the correction is small enough."""
        pt = state.point
        probe = np.clip(pt.theta + h * d, self.lo, self.hi)
        try:
            y_h = self.model.simulate(probe * self.scale)
        except SimulationError:
            return d, False
        # second directional derivative of the weighted model response along d (the prior's rows are linear)
        n_data = pt.r.size - self.objective.R.shape[0]
        f_dd = np.zeros(pt.r.size)
        f_dd[:n_data] = (2.0 / h) * (self.objective.weigh(stack(y_h) - stack(pt.y), pt) / h -
                                     state.J[:n_data] @ ((probe - pt.theta) / h))
        a = np.zeros_like(d)
        a[free] = svd.solve(-f_dd, lam)
        size = float(np.linalg.norm(d))
        if size == 0 or 2.0 * np.linalg.norm(a) > self.opts.geodesic_ratio * size:
            return d, False
        return d + 0.5 * a, True


def stopped(history: list[Iteration], moved: float, retries: int, opts: Options,
            overlap: float = 1.0) -> Termination | None:
    """Whether an accepted step ends the iteration (its Termination), or None to go on; `overlap`: the residual's
    samples per independent one (Fit.sample_overlap), by which a fall in chi-square is that much less telling."""
    window = history[-opts.stall_window:]
    if len(window) == opts.stall_window and all(h.step > 0 for h in window):
        fallen = 2 * (window[0].cost - window[-1].new_cost) / overlap
        # steps that needed a raised lambda count only when every one of them did: a crawl along a kink of
        # the objective (n at its bound 1, where |z|^(n-1) is not differentiable) promises a decrease that
        # no step delivers; undamped steps that no longer lower it have converged
        if fallen < opts.stall_chi2 and (all(h.retries == 0 for h in window) or all(h.retries for h in window)):
            return Termination(Stop.STALL, {"fallen": fallen, "window": opts.stall_window, "overlap": overlap})
    if retries:
        return None  # a step shortened by raising lambda says nothing about convergence
    if moved <= opts.xtol:
        return Termination(Stop.XTOL, {"xtol": opts.xtol})
    h = history[-1]
    if 2 * (h.cost - h.new_cost) <= opts.ftol:
        return Termination(Stop.FTOL, {"ftol": opts.ftol})
    return None


def outward(theta: np.ndarray, lo: np.ndarray, hi: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Which parameters sit on a bound that the direction `v` points out of (they are held there)."""
    return ((theta <= lo) & (v < 0)) | ((theta >= hi) & (v > 0))


def gauss_newton(J: np.ndarray, r: np.ndarray, theta: np.ndarray, lo: np.ndarray, hi: np.ndarray
                 ) -> tuple[float, np.ndarray]:
    """What the undamped linear model promises: the decrease (the part of r in the range of the columns free to move,
    none held at a bound by the descent) and the change of the weighted rows (r's projection on that range)."""
    free = ~outward(theta, lo, hi, J.T @ r)
    if not free.any():
        return 0.0, np.zeros_like(r)
    U, s, _ = np.linalg.svd(J[:, free], full_matrices=False)
    keep = s > s[0] * 1e-12 if s.size else s > 0
    beta = U[:, keep].T @ r
    return 0.5 * float(beta @ beta), U[:, keep] @ beta


def windows(problem: Problem, opts: Options) -> list[float]:
    """Durations of the warm-up fits: from `continuation` seconds, doubling, below 3/4 of the longest record."""
    longest = max(e.record.duration for e in problem.experiments)
    out, w = [], opts.continuation
    while 0 < w < 0.75 * longest:
        out.append(w)
        w *= 2
    return out

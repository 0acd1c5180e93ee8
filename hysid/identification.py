"""Identification: the fit (hysid.loop) from the initial guess, restarts that tell a local minimum from
model error, the noise model, the profiled marginals, and the result, built once."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from scipy.stats import chi2 as chi2_dist

from hysid import screening
from hysid.blas import single_threaded_blas
from hysid.faults import comparison_faults
from hysid.laplace import Laplace, laplace, sandwich
from hysid.loop import Fit, Solution, Target
from hysid.noise import describe, fit_noise_model
from hysid.objective import Objective, Point
from hysid.options import Options
from hysid.problem import Problem, check_length
from hysid.profile import profile
from hysid.provenance import provenance
from hysid.residuals import analyse, lag_count
from hysid.result import FitTest, IdentificationResult, Iteration, ModelError, Status, Stop
from hysid.sensitivity import ResponseModel

#: what a failed shifted-input null shows of the data, and its likely causes (the refusal's last words)
NOT_SHOWN = ("the channels are not shown to be this structure's response to this input (noise, another event's record, "
             "or a response this model cannot describe)")

__all__ = ["IdentificationResult", "Iteration", "Options", "Status", "identify", "multistart"]


#: a fit explains what the caller's global search of the linear story did (identify's `linear_search`) within this
#: share of the records (the FMU's fit refines the closed form's least squares in other weights)
SEARCHED = 0.005


def identify(problem: Problem, options: Options | None = None, model: ResponseModel | None = None,
             start: np.ndarray | None = None, null: Callable[[], dict | None] | None = None,
             null_start: Callable[[Problem], np.ndarray | None] | None = None,
             linear_search: float | None = None) -> IdentificationResult:
    """Identify problem.identify from the measured records by iterated damped least squares.

    The estimate is the MAP: it minimizes |W (measured - computed)|^2 + |R (theta - theta0)|^2 with
    R^T R the prior precision (no prior term without a prior: then it is the maximum-likelihood fit);
    a channel whose noise level is not given has its variance estimated with the parameters
    (marginalized under a Jeffreys prior: the data term becomes n/2 log of its residual sum of squares).

    Each iteration (hysid.loop): residual r, sensitivities S by finite differences, step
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

    The residual analysis (hysid.residuals: whiteness, independence of the input, the channels against one
    another; Holm at `fit_alpha`) gives the status: the residual is the noise (CONVERGED), coloured noise
    independent of the input (COLOURED_NOISE), or a function of the input, which is a local minimum or the
    best fit of a model that does not describe the data: restarts from draws of the prior tell them apart.
    When two starts reach the same objective the best fit is found (Status.BEST_FIT, converged); when they
    disagree a local minimum is suspected (Status.LOCAL_MINIMUM). With the "ar" noise model the estimate of a
    fit whose residual is not white stays where it is and its covariance becomes the sandwich of an AR(p)
    noise model per channel (hysid.noise). The covariance is the posterior's, (S^T Sigma^-1 S + P0^-1)^-1 at
    the estimate (Laplace), with the (whitened) noise of each channel as given or estimated.

    With `screen` (the default) the data are checked around the fit (hysid.screening): a faulty channel is
    left out and named, data that the input cannot have produced get Status.INCONSISTENT with what was found,
    and the result's `screening` says it all. `start` overrides the initial values (the prior stays centred
    where the problem says); `model` lends its FMU instances and threads (the fit runs on a view of it for
    this problem). `null`, where given, is asked for another model's shifted-input null test of the same data
    (hysid.start: the linear story's) when this fit's skill calls for one: one that passes stands for it (the data
    are the input's response, whichever model says so); otherwise this fit's own runs; each at half the level.
    `null_start`, where given, makes the own null's start from its shifted problem, as `start` was made for this
    one (hysid.start: the closed form's global search on the shifted input), so that the null is searched as well
    as the fit. `linear_search`, where given, is the share of the records that the caller's global search of the
    linear story explained (hysid.start: the closed form's): a fit that explains less than the ground's motion at its
    best gain but at least that is not sent to start elsewhere.
    """
    opts = options or Options()
    if not opts.screen:
        return replace(_fit(problem, opts, model, start), provenance=provenance(problem, opts))
    check_length(problem)
    t_start = time.perf_counter()
    own_model = model is None
    model = ResponseModel.for_options(problem, opts) if own_model else model.view(problem)
    sims_before = model.simulations
    inner = replace(opts, screen=False)

    def refuse(screen: screening.Screening) -> IdentificationResult:
        out = screening.refused_result(problem, screen, model.simulations - sims_before, time.perf_counter() - t_start)
        return replace(out, provenance=provenance(problem, opts))
    try:
        screen = screening.before(problem, opts, model)
        if screen.refused is not None:
            return refuse(screen)
        fit = screening.without(problem, screen.dropped)
        result = _fit(fit, inner, model, start)
        if result.converged and (result.fit_test.verdict == "model error" or screening.outlier_channel(result)):
            result, fit, screen = _diagnosed(problem, fit, result, screen, inner, model)
        skill = screening.pooled_skill(fit, result)
        explained = result.model_error.explained
        if screen.refused is None and (result.converged or result.status == Status.LOCAL_MINIMUM) and \
                skill < screening.SKILL_NULL and (skill >= 0 or explained >= -screening.NO_RESPONSE):
            # first whether the input explains the data at all: noise for a response, or another event's, fits a
            # shifted input as well, and is refused as such rather than sent to look for a better start (a local
            # minimum too: starts that disagree on a fit of noise are no reason to start elsewhere). A fit worse
            # than no response at all is a poor start's, and says nothing of the data: it is sent to start elsewhere
            screen = _borrowed_or_own_null(fit, result, screen, inner, model, null, null_start)
        # the shifted-input null, where it ran and the input beat it, says the data are this input's response: the
        # relation tests' hints do not overrule it
        unrelated = screening.unrelated_majority(fit, screen) if result.converged and skill < 0 and \
            (screen.null is None or not screen.null["passed"]) else None
        if screen.refused is None and unrelated is not None:
            # worse than the ground's motion, and most channels related to the input by no test: not a response
            k, names = unrelated
            where = f"record {k + 1}: " if len(fit.experiments) > 1 else ""
            screen = replace(screen, refused=(
                f"{where}{', '.join(names)} ({len(names)} of {len(fit.experiments[k].channels)} channels) are "
                f"related to the input by no test, and the fit explains less than the ground's motion would (skill "
                f"{skill:.2f}): they are not this ground motion's response (noise, dead sensors, or another event's "
                "record)"))
        if screen.refused is None and result.converged and skill < 0:
            channel, gain = screening.rigid_channel(fit, result)
            if linear_search is not None and explained >= linear_search - SEARCHED and \
                    (screen.null is None or screen.null["passed"]):
                # the caller's global search of the linear story (the data start's closed form: grid or modes, then
                # least squares) explains no more: no start of it finds that gain, and the fit stands as it ended
                # (where the input was shown to explain the records: a fit of noise is no fit to stand)
                screen = replace(screen, notes=screen.notes + [
                    f"the fit explains less than the ground's motion at its best gain (skill {skill:.2f}: {channel} "
                    f"follows it at {gain:.2f} times), and as much as the linear story's global search in closed form "
                    f"({100 * linear_search:.1f} %): the floors follow more than this input (a structure driven at "
                    "several supports), or a channel's gain or the ground channel is wrong"])
            else:
                # worse than the floors following the ground, which a stiff enough structure does: not the best fit
                screen = replace(screen, notes=screen.notes + [
                    f"the fit explains less than the rigid-body prediction (skill {skill:.2f}: the ground's motion, at "
                    f"its best gain, explains more; {channel} follows it at {gain:.2f} times): a better fit may "
                    "exist, start elsewhere; or the floors follow more than this input (a structure driven at several "
                    "supports)"])
                result = replace(result, status=Status.LOCAL_MINIMUM)
        if screen.refused is not None:
            return refuse(screen)
        screen = replace(screen, skill=screening.skills(fit, result))
        return replace(result, screening=screen, simulations=model.simulations - sims_before,
                       wall_time=time.perf_counter() - t_start, provenance=provenance(problem, opts))
    finally:
        if own_model:
            model.close()


def _diagnosed(problem: Problem, fit: Problem, result: IdentificationResult, screen: screening.Screening,
               opts: Options, model: ResponseModel
               ) -> tuple[IdentificationResult, Problem, screening.Screening]:
    """A fit whose residual depends on the input, checked channel by channel: suspects (polarity, exchange, gain,
    clock) left out and the rest refitted, each confirmed against that refit's prediction of it."""
    found = screening.suspects(problem, fit, result, screen.coherence)
    # a suspect's record index is the fit's, which is the problem's (the same records)
    clock = screening.shared_clock(fit, found, "the fit")
    if clock is not None:
        k, why = clock
        return result, fit, replace(screen, faults=screen.faults + [(r, f) for r, f in found
                                                                    if r == k and f.kind == "clock"], refused=why)
    if not found:
        return result, fit, screen
    dropped = screen.dropped + [(k, f.channel) for k, f in found]
    reduced = screening.without(problem, dropped)
    if any(not e.channels for e in reduced.experiments):
        return result, fit, screen
    refit = _fit(reduced, opts, model, result.values)
    predicted = screening.predicted_channels(problem, refit.values, model)
    confirmed = []
    for k, f in found:
        e = problem.experiments[k]
        if f.kind == "incoherent":  # still nothing of it explained by the fit of the others
            still = screening.skill({f.channel: e.measured[f.channel]}, {f.channel: predicted[k][f.channel]},
                                    e.record.ag)[f.channel] <= screening.NO_SKILL
            confirmed += [(k, f)] if still else []
            continue
        again = comparison_faults({f.channel: e.measured[f.channel]}, {f.channel: predicted[k][f.channel]},
                                  e.record.dt) if f.kind != "swapped" else [f]
        confirmed += [(k, g) for g in again if g.kind in screening.COMPARISON_DROPS]
    if not confirmed:
        return result, fit, screen
    keep = {(k, g.channel) for k, g in confirmed}
    if keep != {(k, f.channel) for k, f in found}:
        reduced = screening.without(problem, screen.dropped + sorted(keep))
        refit = _fit(reduced, opts, model, result.values)
    return refit, reduced, replace(screen, faults=screen.faults + confirmed,
                                   dropped=list(dict.fromkeys(screen.dropped + sorted(keep))))


def _borrowed_or_own_null(fit: Problem, result: IdentificationResult, screen: screening.Screening, opts: Options,
                          model: ResponseModel, null: Callable[[], dict | None] | None,
                          null_start: Callable[[Problem], np.ndarray | None] | None = None) -> screening.Screening:
    """The shifted-input null of a fit whose skill is low: another model's of the same data (`null`) where it passes,
    else the fit's own. Two tests that may each let data through are each held to half the level, so that data
    unrelated to the input pass either at most at screen_alpha."""
    if null is None:
        return _null(fit, result, screen, opts, model, null_start)
    half = replace(opts, screen_alpha=opts.screen_alpha / 2)
    borrowed = null()
    if borrowed is not None:
        limit = screening.null_threshold(borrowed["dof"], half.screen_alpha)
        if borrowed["statistic"] > limit:
            # another model's null that these data passed says they are the input's response (a question of the data)
            return replace(screen, null=dict(borrowed, threshold=limit, passed=True, level=half.screen_alpha))
        # one they failed is not taken for this model's, unless it bounds it (_nested_bound): below the threshold,
        # this model's own null fails too (a phase-randomised deck record's hysteretic null on the shifted input
        # crawled for 228 s to say so)
        bound = _nested_bound(fit, result, borrowed)
        limit = screening.null_threshold(len(fit.identify), half.screen_alpha)
        if bound is not None and bound <= limit:
            return replace(screen, null=dict(borrowed, bound=bound, threshold=limit, passed=False,
                                             level=half.screen_alpha), refused=(
                f"the input explains the data no better than the same input shifted by half the record, by the "
                f"{borrowed.get('model', 'nested')} model's null: its 2 log likelihood ratio "
                f"{borrowed['statistic']:.3g} in the records' effective samples, and this fit's at most {bound:.3g}, "
                f"below {limit:.3g}; the fit explains {100 * result.model_error.explained:.2g} % of the signal: "
                f"no more than chance makes of data like these, and {NOT_SHOWN}"))
    # one they failed is not taken for this model's: its own decides a refusal
    return _null(fit, result, screen, half, model, null_start, other_failed=borrowed is not None)


def _nested_bound(fit: Problem, result: IdentificationResult, other: dict) -> float | None:
    """A bound on this fit's shifted-input null statistic from another model's null of the same channels (`other`,
    null_test's dict) where that model is nested in this one: every Bouc-Wen story at alpha 1 is linear (the rest of
    its values then act on nothing), so this model's best shifted fit costs at most the other's shifted fit there,
    data and prior (its prior's part at that point, the slack), and its data cost is at most that. The ratio is then
    at most the other's plus twice the data cost this fit gained over the other's fit, plus twice the slack, and in
    effective samples at most that over this fit's least overlap. None where the channels differ, or the point is
    outside this fit's bounds (an alpha bounded below 1: not nested)."""
    if other.get("channels") != [list(e.channels) for e in fit.experiments] or "null_values" not in other:
        return None
    prior = fit.prior
    point = np.array(result.values, float)
    for i, name in enumerate(fit.identify):
        if name in other["null_values"]:
            point[i] = other["null_values"][name]
        elif name.startswith("alpha["):
            point[i] = 1.0
        elif prior is not None and math.isfinite(prior.cov[i, i]):
            point[i] = prior.mean[i]
        lo, hi = fit.bounds[name]
        if not lo <= point[i] <= hi:
            return None
    slack = screening.prior_part(fit, point)
    return (other["likelihood_ratio"] + 2.0 * (other["data_cost"] - screening.data_cost(fit, result)) + 2.0 * slack) / \
        min(screening.channel_overlaps(fit, result), default=1.0)


def _null(fit: Problem, result: IdentificationResult, screen: screening.Screening, opts: Options,
          model: ResponseModel, null_start: Callable[[Problem], np.ndarray | None] | None = None,
          other_failed: bool = False) -> screening.Screening:
    """For a fit whose skill is low, the same fit with the input shifted by half the record: an input that explains
    the data no better than the shifted one is refused (data inconsistent with it). A local minimum (starts that
    disagree), or a fit at the limit of no response, that explains no more is not enough to refuse the data alone,
    since a better minimum may exist: it says so beside its status, unless another model's null failed on the same
    data too (`other_failed`)."""
    # the same search as the fit's (its restarts too, and its start made the same way where it was made from the
    # data): a null fitted with less effort would lose by that alone
    shifted = screening.shifted(fit)
    null = _fit(shifted, replace(opts, profile=()), model, None if null_start is None else null_start(shifted))
    test = screening.null_test(fit, result, null, len(fit.identify), opts.screen_alpha)
    if test["passed"]:
        return replace(screen, null=test)
    if (result.status == Status.LOCAL_MINIMUM or result.model_error.explained < 0) and not other_failed:
        # Ferndale's 2022 deck from the transfer function's start: 7.3 % explained, 11.3 against 22.5, and the fit
        # from its masses explains 32 % (71 against 13.8)
        return replace(screen, null=test, notes=screen.notes + [
            f"the fit explains no more than the same input shifted by half the record would by chance (2 log "
            f"likelihood ratio {test['statistic']:.3g} in the records' effective samples, below "
            f"{test['threshold']:.3g}; the fit explains {100 * test['explained']:.2g} % of the signal): the starts "
            "disagree, and a better minimum may exist; or the channels are not this structure's response to this "
            "input (noise, another event's record)"])
    return replace(screen, null=test, refused=(
        f"the input explains the data no better than the same input shifted by half the record (2 log likelihood "
        f"ratio {test['statistic']:.3g} in the records' effective samples, below {test['threshold']:.3g}; "
        f"{test['likelihood_ratio']:.3g} over every sample, whose autocorrelation makes {test['overlap']:.3g} of "
        f"them one; the fit explains "
        f"{100 * test['explained']:.2g} % of the signal, the shifted one {100 * test['explained_null']:.2g} %): the "
        f"fit is no more than chance makes of data like these, and {NOT_SHOWN}"))


def _fit(problem: Problem, opts: Options, model: ResponseModel | None, start: np.ndarray | None
         ) -> IdentificationResult:
    """The fit itself, on the channels given (identify without the data checks)."""
    t_start = time.perf_counter()
    own_model = model is None
    model = ResponseModel.for_options(problem, opts) if own_model else \
        model.view(problem)
    sims_before = model.simulations
    try:
        # the matrices are small (samples x parameters): threaded BLAS gains nothing here, and its
        # idle threads spin on the cores the FMU threads need
        with single_threaded_blas():
            x0 = problem.initial_values() if start is None else np.asarray(start, float)
            fit = Fit.for_problem(problem, opts, model)
            found = _search(fit, np.clip(x0 / problem.scale, fit.lo, fit.hi))
            if found.status in (Status.BEST_FIT, Status.COLOURED_NOISE) and opts.noise_model == "ar":
                found = _with_noise_model(fit, found)
            gaussian = found.gaussian
            profiles: dict[str, dict] = {}
            if opts.profile and found.status in (Status.CONVERGED, Status.BEST_FIT):
                # a profile of the white-noise objective is as narrow as its curvature: where the noise model
                # widened a parameter's variance, the profile's rise is scaled down by the same factor
                # (the magnitude adjustment of Chandler & Bate 2007)
                temper = np.ones(len(problem.identify)) if found.white is None else \
                    np.diag(found.white.covariance) / np.diag(gaussian.covariance)
                gaussian, profiles = _profiled(problem, gaussian, opts, model, temper)
            return _result(problem, found, gaussian, profiles, x0, opts, model.simulations - sims_before,
                           time.perf_counter() - t_start)
    finally:
        if own_model:
            model.close()


@dataclass(frozen=True)
class _Found:
    """The search's outcome: the best solution, its Gaussian posterior and residual test, the status, and the
    AR coefficients of each group's noise model (None: every channel white)."""

    solution: Solution
    gaussian: Laplace
    test: FitTest
    status: Status
    restarts: int
    phi: list[np.ndarray] | None = None
    white: Laplace | None = None  # the white-noise posterior where the noise model's sandwich replaced it


def _search(fit: Fit, theta: np.ndarray) -> _Found:
    """The fit from theta; where its residual is more than white noise, restarts from prior draws until two
    starts agree on the best fit (at most opts.restarts)."""
    opts, problem, objective = fit.opts, fit.problem, fit.objective
    best = fit.continued(theta)
    gauss = laplace(problem, best)
    test = fit_test(problem, objective, best.point, gauss.p_eff, opts)
    rng = np.random.default_rng(opts.seed)
    restarts, confirmed = 0, False
    # a residual that depends on the input is a local minimum or the model's error: restarts tell them apart (coloured
    # noise independent of the input needs none: no other start explains noise)
    while test.verdict == "model error" and not confirmed and restarts < opts.restarts:
        restarts += 1
        # agreement in the residual's independent samples, as the stopping rules count them: a coloured residual's
        # chance differences in the objective are that many times larger, and its parameters' std sqrt of it
        overlap = fit.sample_overlap(best.state) if opts.effective_samples else 1.0
        target = Target(best.point.objective, best.point.theta, np.sqrt(np.diag(gauss.covariance)) / problem.scale,
                        opts.agree_cost * overlap, opts.agree_std * math.sqrt(overlap))
        again = fit.continued(fit.draw_start(rng), target)
        if again.termination.stop == Stop.AGREES:
            # a second start reached the best fit: it is the best the model gives, unless a story's stiffness
            # went to its bound of zero there (then the two found the same wrong basin: look on)
            confirmed = not fit.collapsed(best.point.theta)
            continue
        g = laplace(problem, again)
        t = fit_test(problem, objective, again.point, g.p_eff, opts)
        if t.verdict != "model error" or again.point.objective < best.point.objective:
            best, gauss, test = again, g, t  # the earlier fit was a local minimum
    if not best.termination.converged:
        status = Status.STUCK if best.termination.stop == Stop.STUCK else Status.ITERATION_LIMIT
    elif test.passed:
        status = Status.CONVERGED
    elif test.verdict == "coloured noise":
        status = Status.COLOURED_NOISE
    else:
        # one start cannot disagree with itself: without restarts (opts.restarts = 0, where the start is what
        # earlier records established) a converged fit is the best fit, unconfirmed (restarts 0)
        status = Status.BEST_FIT if confirmed or opts.restarts == 0 else Status.LOCAL_MINIMUM
    return _Found(best, gauss, test, status, restarts)


def _with_noise_model(fit: Fit, found: _Found) -> _Found:
    """The best fit's posterior with an AR(p) noise model on each channel whose residual BIC finds coloured
    (hysid.noise: the estimate stays, its covariance is the sandwich of correlated errors)."""
    objective = fit.objective
    resid = found.solution.point.resid
    phi = [np.zeros(0) if known else fit_noise_model(resid[idx], fit.opts.ar_max_order)
           for idx, known in zip(objective.rows, objective.known)]
    if not any(c.size for c in phi):
        return found
    return replace(found, gaussian=sandwich(fit.problem, found.solution, found.gaussian, phi), phi=phi,
                   white=found.gaussian)


def _profiled(problem: Problem, gaussian: Laplace, opts: Options, model: ResponseModel,
              temper: np.ndarray) -> tuple[Laplace, dict[str, dict]]:
    """The posterior with the std and interval of the parameters of the kinds in opts.profile replaced by their
    profiled marginal's, where the profile shows the Gaussian one fails (hysid.profile); `temper` scales each
    parameter's profile (1: the objective's own)."""
    lo, hi = opts.profile_share
    cov, std, share = gaussian.covariance.copy(), gaussian.std.copy(), gaussian.data_share.copy()
    profiles = {}
    for j, name in enumerate(problem.identify):
        if name.split("[")[0] not in opts.profile or not lo < gaussian.data_share[j] < hi:
            continue
        found = profile(problem, gaussian, j, opts, model, float(temper[j]))
        if found is None:
            continue
        ratio = found["std"] / std[j]
        cov[j, :] *= ratio
        cov[:, j] *= ratio
        std[j] = found["std"]
        prior_var = (problem.prior.std[j] if problem.prior is not None else math.inf) ** 2
        if math.isfinite(prior_var):
            share[j] = 1 - found["std"] ** 2 / prior_var
        profiles[name] = found
    if not profiles:
        return gaussian, profiles
    return Laplace(gaussian.values, cov, std, share, gaussian.sigma, gaussian.singular_values, gaussian.cost,
                   gaussian.p_eff), profiles


def memory(problem: Problem) -> float:
    """3 / (zeta_1 omega_1) [s] of the start's linear model at rest: how long the first mode remembers the input
    (the residual analysis's lags)."""
    from scipy.linalg import eigvals

    from hysid.departures import damping_matrix, stiffness_matrix
    b = problem.building
    n = b.levels
    minv = np.diag(1.0 / b.m)
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-minv @ stiffness_matrix(b), -minv @ damping_matrix(b)]])
    lam = eigvals(a)
    lam = lam[np.abs(lam.imag) > 0] if np.any(np.abs(lam.imag) > 0) else lam
    first = lam[np.argmin(np.abs(lam))]  # the lowest mode
    decay = -float(first.real)
    return 3.0 / decay if decay > 0 else math.inf


def fit_test(problem: Problem, objective: Objective, pt: Point, p_eff: float, opts: Options,
             phi: list[np.ndarray] | None = None) -> FitTest:
    """Is the residual the noise? The residual analysis of hysid.residuals (whiteness and independence of the
    input per channel, Holm at opts.fit_alpha across the record set's tests); with known noise levels the
    chi-square of the fit against its degrees of freedom as well. `phi` the noise model to prewhiten with (None:
    an AR model fitted per channel)."""
    relative = objective.relative_residual(pt)
    # the share of each channel's sum of squares that the fit explains, averaged: near 0 for data the
    # model does not describe at all (noise in place of a response), whatever the test says
    explained = float(np.mean(objective.explained(pt)))
    if relative <= opts.exact_fit:
        return FitTest("exact fit", relative, opts.exact_fit, True, explained)
    keep = memory(problem)
    series, lags, g = [], [], 0
    for k, e in enumerate(problem.experiments):
        lag = lag_count(e.samples, e.record.dt, keep)
        for c in e.channels:
            series.append((k, c, pt.resid[objective.rows[g]], e.record.ag, objective.data[objective.rows[g]]))
            lags.append(lag)
            g += 1
    analysis = analyse(series, lags, opts.fit_alpha, phi)
    statistic = sum(t.statistic[0] for t in analysis.channels)
    dof = sum(t.dof[0] for t in analysis.channels)
    test = FitTest("residual analysis (whiteness, independence of the input; Holm)", statistic,
                   float(chi2_dist.ppf(1 - opts.fit_alpha, dof)), analysis.passed, explained, dof,
                   residuals=analysis)
    if objective.known.any():
        rows = np.concatenate([objective.rows[g] for g in np.flatnonzero(objective.known)])
        chi2 = float(np.sum((pt.resid[rows] / pt.sigma[objective.group[rows]]) ** 2))
        nu = max(rows.size - p_eff * rows.size / objective.data.size, 1.0)
        limit = float(chi2_dist.ppf(1 - opts.fit_alpha, nu))
        if chi2 > limit:
            return FitTest("chi-square of the channels with a given noise level", chi2, limit, False, explained, dof,
                           chi2, nu, limit, residuals=analysis)
        return replace(test, chi2=chi2, chi2_dof=nu, chi2_threshold=limit)
    return test


def model_error(problem: Problem, objective: Objective, pt: Point, test: FitTest,
                phi: list[np.ndarray] | None = None) -> ModelError:
    """What the residual of each channel says (hysid.noise.describe): explained share, correlation time,
    dominant frequency, AR order; and the residual analysis's verdict."""
    channels, g = [], 0
    for k, e in enumerate(problem.experiments):
        for c in e.channels:
            idx = objective.rows[g]
            channels.append(describe(pt.resid[idx], objective.data[idx], e.record.dt, k, c,
                                     0 if phi is None else int(phi[g].size)))
            g += 1
    return ModelError(test.passed, channels, test.verdict,
                      test.residuals.summary() if test.residuals is not None else "")


def _result(problem: Problem, found: _Found, gauss: Laplace, profiles: dict, x0: np.ndarray, opts: Options,
            simulations: int, wall_time: float) -> IdentificationResult:
    solution = found.solution
    objective, pt = solution.objective, solution.point
    names = problem.identify
    lo, hi = problem.scaled_bounds()
    std = gauss.std
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = gauss.covariance / np.outer(std, std)
    values = gauss.values
    rse = np.where(values != 0, std / np.abs(np.where(values != 0, values, 1.0)), std)
    # without a prior a weak direction shows as a large relative std; with one, as a small data share (a parameter
    # without prior information in a partial prior, such as a start from the data's, is judged as without one)
    free = np.isinf(objective.prior_var)
    undetermined = [n for n, e, f in zip(names, rse, free) if f and not e <= opts.undetermined_rse]
    prior_dominated = [n for n, s in zip(names, gauss.data_share) if s < opts.prior_dominated]
    at_bounds = [n for n, t, a, b in zip(names, pt.theta, lo, hi) if t <= a or t >= b]
    # a value on its bound (beta or alpha at 0) is a value, its std one-sided: not a std that exceeds the value
    far, uncertain = [], [n for n, v, s in zip(names, values, std) if s > abs(v) and n not in at_bounds]
    if problem.prior is not None:
        for n, v, m, s in zip(names, values, problem.prior.mean, problem.prior.std):
            if math.isfinite(s) and m != 0 and (v == 0 or v / m <= 0 or abs(math.log10(v / m)) >= 1):
                far.append(n)
    noise, noise_model = [], []
    g = 0
    for e in problem.experiments:
        noise.append({c: float(gauss.sigma[g + j]) for j, c in enumerate(e.channels)})
        noise_model.append({c: {"order": 0 if found.phi is None else int(found.phi[g + j].size),
                                "phi": [] if found.phi is None else [float(v) for v in found.phi[g + j]]}
                            for j, c in enumerate(e.channels)})
        g += len(e.channels)
    prior_std = np.sqrt(objective.prior_var) * problem.scale
    return IdentificationResult(
        names=list(names), values=values, initial=x0, std=std, correlation=corr, covariance=gauss.covariance,
        prior_std=prior_std, data_share=gauss.data_share, singular_values=gauss.singular_values,
        undetermined=undetermined, prior_dominated=prior_dominated, status=found.status,
        termination=solution.termination, iterations=solution.iterations, simulations=simulations,
        wall_time=wall_time, cost=pt.objective, chi2=pt.chi2, channels=[e.channels for e in problem.experiments],
        noise_estimate=noise, fit_test=found.test,
        model_error=model_error(problem, objective, pt, found.test, found.phi), restarts=found.restarts,
        fitted=pt.y, history=solution.history, at_bounds=at_bounds,
        bounds=[problem.bounds[n] for n in names], profiles=profiles, noise_model=noise_model, far_from_prior=far,
        uncertain=uncertain)


def multistart(problem: Problem, starts: int, spread: float, rng: np.random.Generator,
               options: Options | None = None) -> tuple[IdentificationResult, list[IdentificationResult]]:
    """Identify from `starts` random initial guesses up to `spread` (relative) off the building's values;
    returns the lowest-objective result and all of them."""
    opts = options or Options()
    lo, hi = problem.scaled_bounds()
    x0 = problem.initial_values()
    results = []
    with ResponseModel.for_options(problem, opts) as model:
        for _ in range(starts):
            theta = np.clip(x0 / problem.scale * (1 + rng.uniform(-spread, spread, x0.size)), lo, hi)
            results.append(identify(problem, opts, model, start=theta * problem.scale))
    best = min(results, key=lambda res: res.cost)
    return best, results

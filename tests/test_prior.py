"""The prior, several records and sequential updating, against closed forms and statistical bounds."""

from __future__ import annotations

import numpy as np
import pytest

from hysid import Building, GroundMotion, Simulator
from hysid.demo import initial_guess
from hysid.identification import Options, Status, identify
from hysid.problem import PAPER_PARAMETERS, Prior, Problem, ProblemError, parse_prior
from hysid.sensitivity import ResponseModel, stack
from hysid.sequential import (
    CUSUM_KAPPA,
    FoldStep,
    MonitorSettings,
    Posterior,
    cusum_threshold,
    fold,
    innovations,
    siegmund_arl,
)
from hysid.synthetic import kanai_tajimi

CHANNELS = [f"a[{i}]" for i in range(1, 6)]
NAMES = ["k[1]", "k[2]", "c[1]"]


class LinearModel:
    """y = H theta (theta the identified values), per record: a model whose posterior is known in closed form."""

    def __init__(self, H: list[np.ndarray], channels: list[int]):
        self.H, self.nc, self.simulations = H, channels, 0

    def view(self, problem):
        self.problem = problem
        return self

    def simulate(self, values):
        self.simulations += len(self.H)
        return [(H @ values).reshape(-1, nc) for H, nc in zip(self.H, self.nc)]

    def sensitivities(self, values, base, method="forward", rel_step=None, *, scale=None, bounds=None):
        scale = self.problem.scale if scale is None else scale
        return np.vstack(self.H) * scale  # exact: d y / d (value / scale)


def linear_problem(rng, samples=(60,), noise=0.3, prior_std=(4e3, 5e3, 20.0)):
    """Records of two channels whose values are H theta_true + noise, with a prior off the truth."""
    truth = np.array([2.0e5, 2.4e5, 50.0])
    H, records, measured = [], [], []
    for n in samples:
        Hk = rng.normal(size=(2 * n, 3)) / np.array([1e4, 1e4, 10.0])
        H.append(Hk)
        y = Hk @ truth + noise * rng.standard_normal(2 * n)
        records.append(GroundMotion(rng.normal(size=n), 0.02))
        measured.append({"a[1]": y[0::2], "a[2]": y[1::2]})
    mean = truth + np.array(prior_std) * rng.standard_normal(3)
    building = Building.paper().with_values(dict(zip(NAMES, mean)))
    prior = Prior.independent(NAMES, mean, prior_std)
    problem = Problem.create(building, records, measured, NAMES, noise={"a[1]": noise, "a[2]": noise}, prior=prior)
    return problem, H, mean, np.diag(np.array(prior_std) ** 2), noise


def closed_form(H, y, sigma, mean, P):
    """The Gaussian posterior of y = H theta + N(0, sigma^2) with prior N(mean, P)."""
    A = H.T @ H / sigma ** 2 + np.linalg.inv(P)
    cov = np.linalg.inv(A)
    return cov @ (H.T @ y / sigma ** 2 + np.linalg.inv(P) @ mean), cov


# tight stopping: on a linear model the loop can reach the closed form to round-off
# screen=False: these data are a linear regression on random regressors, not a structure's response to its input
LINEAR = Options(continuation=0.0, geodesic=False, chi2_tol=1e-16, ftol=1e-16, screen=False)
#: the fold's settings where no parameter is watched: the posterior alone is tested
UNWATCHED = MonitorSettings(monitor=(), block=1)


def test_map_equals_the_closed_form_on_a_linear_problem():
    problem, H, mean, P, sigma = linear_problem(np.random.default_rng(4))
    y = stack([e.data() for e in problem.experiments])
    expected, cov = closed_form(H[0], y, sigma, mean, P)
    res = identify(problem, LINEAR, LinearModel(H, [2]))
    assert res.converged, res.reason
    assert np.allclose(res.values, expected, rtol=1e-9)
    assert np.allclose(res.covariance, cov, rtol=1e-8)
    share = 1 - np.diag(cov) / np.diag(P)
    assert np.allclose(res.data_share, share, atol=1e-9)
    # the prior pulls: without it the answer is the least-squares one, which differs
    ml = np.linalg.lstsq(H[0], y, rcond=None)[0]
    assert np.max(np.abs(ml - expected) / np.sqrt(np.diag(cov))) > 0.01


def test_two_records_stacked_equal_the_closed_form_and_two_sequential_updates():
    """Several records, one parameter set: stacked, the MAP is the closed form of both; folded one at a time
    (the posterior after the first is the prior of the second, no forgetting), the same (Kalman)."""
    problem, H, mean, P, sigma = linear_problem(np.random.default_rng(5), samples=(40, 70))
    y = stack([e.data() for e in problem.experiments])
    expected, cov = closed_form(np.vstack(H), y, sigma, mean, P)
    both = identify(problem, LINEAR, LinearModel(H, [2, 2]))
    assert np.allclose(both.values, expected, rtol=1e-9) and np.allclose(both.covariance, cov, rtol=1e-8)
    first = Problem(problem.building, problem.experiments[:1], NAMES, problem.bounds, problem.prior)
    r1 = identify(first, LINEAR, LinearModel(H[:1], [2]))
    post, _ = fold(None, FoldStep("r1", r1, problem.prior), UNWATCHED)
    prior2 = post.prior(forgetting=0.0)
    second = Problem(problem.building.with_values(dict(zip(NAMES, prior2.mean))), problem.experiments[1:], NAMES,
                     problem.bounds, prior2)
    r2 = identify(second, LINEAR, LinearModel(H[1:], [2]))
    assert np.allclose(r2.values, expected, rtol=1e-8) and np.allclose(r2.covariance, cov, rtol=1e-7)


def test_innovations_are_standard_normal_on_a_linear_model():
    """Under no change, each record's standardized shift of the estimate is N(0, 1): mean and variance
    inside their 99.9 % bands over 300 records folded one at a time (no forgetting: with it, and a truth
    that stays put, the shifts are smaller than the filter allows for, and the test only more cautious)."""
    rng = np.random.default_rng(6)
    problem, H, mean, P, sigma = linear_problem(rng, samples=(30,))
    truth = np.array([2.0e5, 2.4e5, 50.0])
    post, prior, us = None, problem.prior, []
    for j in range(300):
        Hk = rng.normal(size=(60, 3)) / np.array([1e4, 1e4, 10.0])
        y = Hk @ truth + sigma * rng.standard_normal(60)
        exp = problem.experiments[0]
        rec = Problem.create(problem.building.with_values(dict(zip(NAMES, prior.mean))), exp.record,
                             {"a[1]": y[0::2], "a[2]": y[1::2]}, NAMES, noise={"a[1]": sigma, "a[2]": sigma},
                             prior=prior)
        res = identify(rec, LINEAR, LinearModel([Hk], [2]))
        us.append([innovations(prior, res.values, res.covariance, res.names)[n] for n in NAMES])
        post, _ = fold(post, FoldStep(f"r{j}", res, prior), UNWATCHED)
        prior = post.prior(forgetting=0.0)
    u = np.array(us)
    assert np.all(np.abs(u.mean(axis=0)) < 3.3 / np.sqrt(len(u)))
    assert np.all(np.abs(u.var(axis=0) - 1) < 3.3 * np.sqrt(2 / len(u)))


def test_cusum_false_alarms_match_the_stated_rate():
    """The threshold from the stated rate: simulated in-control CUSUMs (kappa 1.25) over 5 parameters raise
    alarms at that rate within the accuracy of Siegmund's approximation (a factor of 1.5 either way)."""
    rate, m = 0.01, 5
    h = cusum_threshold(rate, m)
    assert siegmund_arl(CUSUM_KAPPA, h) == pytest.approx(m / rate, rel=1e-6)
    rng = np.random.default_rng(7)
    n = 200_000
    u = rng.standard_normal((n, m))
    s = np.zeros(m)
    alarms = 0
    for row in u:
        s = np.maximum(0.0, s - row - CUSUM_KAPPA)
        hit = s > h
        if hit.any():
            alarms += 1
            s[hit] = 0.0
    assert rate / 1.5 < alarms / n < rate * 1.5
    # and a shift of 2.5 std per record is found in about two records
    assert siegmund_arl(CUSUM_KAPPA, h, shift=2.5) < 3


def test_a_parameter_without_sensitivity_returns_its_prior(record):
    """beta[2] of a linear story (alpha[2] = 1) does not touch the response: its estimate is its prior
    mean, its std the prior's, its data share 0, and it is flagged."""
    truth = Building.paper()
    with Simulator(5, outputs=CHANNELS) as sim:
        r = sim.run(truth, record)
    guess = truth.with_values({"k[1]": 210e3, "beta[2]": 0.8})
    problem = Problem.create(guess, record, {c: r[c] for c in CHANNELS}, ["k[1]", "beta[2]"],
                             prior="k[1]=0.3,beta[2]=+-0.2")
    res = identify(problem)
    assert res.converged, res.reason
    assert res.parameters["beta[2]"] == 0.8
    assert res.std[1] == pytest.approx(0.2, rel=1e-9) and res.data_share[1] == pytest.approx(0.0, abs=1e-9)
    assert res.flags["beta[2]"] == ["prior-dominated"] and res.flags["k[1]"] == []
    assert res.parameters["k[1]"] == pytest.approx(200e3, rel=1e-6)


def test_noise_free_two_records_give_back_all_14(record):
    """Two records of one building, each its own ground motion, length and measured channels: the 14
    parameters of the paper's case back to 1e-6 from a guess up to 30 % off, with the default prior."""
    truth = Building.paper()
    second = kanai_tajimi(3.0, 0.01, np.random.default_rng(8))
    with Simulator(5, outputs=CHANNELS) as sim:
        r1, r2 = sim.run(truth, record), sim.run(truth, second)
    measured = [{c: r1[c] for c in CHANNELS}, {c: r2[c] for c in ("a[1]", "a[3]", "a[5]")}]
    guess = initial_guess(truth, np.random.default_rng(9))
    problem = Problem.create(guess, [record, second], measured, PAPER_PARAMETERS, prior=0.3)
    res = identify(problem, Options(workers=2))
    assert res.converged, res.reason
    true = np.array([truth.parameters()[n] for n in PAPER_PARAMETERS])
    assert np.max(np.abs(res.values / true - 1)) <= 1e-6
    assert [len(c) for c in res.channels] == [5, 3] and len(res.fitted) == 2
    assert res.fitted[1].shape == (second.ag.size, 3)


def test_a_response_model_serves_another_problem_with_its_own_values(record):
    """A model lends its FMU instances: identify runs a view for the problem it is given, so that a problem
    with other values of the parameters it does not identify is computed with those values (the model holds
    its Problem; nothing can disagree), and one that measures channels the FMUs do not collect is refused."""
    truth = Building.paper()
    with Simulator(5, outputs=["a[1]", "a[2]"]) as sim:
        r = sim.run(truth.with_values({"c[3]": 120.0}), record)
    measured = {"a[1]": r["a[1]"]}
    model_problem = Problem.create(truth, record, measured, ["k[1]"])
    other = Problem.create(truth.with_values({"c[3]": 120.0, "k[1]": 2.1e5}), record, measured, ["k[1]"])
    with ResponseModel(model_problem) as model:
        assert identify(other, model=model).parameters["k[1]"] == pytest.approx(200e3, rel=1e-6)
        with pytest.raises(ValueError, match="cannot serve"):
            identify(Problem.create(truth, record, {"a[2]": r["a[2]"]}, ["k[2]"]), model=model)


def test_every_parameter_held_at_a_bound_ends_cleanly(record):
    """The truth (alpha = 0.2) lies above the bounds, so the only parameter is held at its upper bound: the
    loop ends there (no IndexError), and says that this model cannot explain the data."""
    truth = Building.paper()
    with Simulator(5, outputs=CHANNELS) as sim:
        r = sim.run(truth, record)
    guess = truth.with_values({"alpha[1]": 0.1})
    problem = Problem.create(guess, record, {c: r[c] for c in CHANNELS}, ["alpha[1]"], bounds={"alpha[1]": (0, 0.1)})
    res = identify(problem, Options(continuation=0.0, restarts=1))
    # (the default noise model makes a noise-free misfit's std its sandwich: wide enough to read undetermined too)
    assert res.parameters["alpha[1]"] == 0.1 and "at-bound" in res.flags["alpha[1]"]
    # a second start ends at the same bound: the best fit this bounded model gives, and it says it falls short
    assert res.status == Status.BEST_FIT and res.converged and not res.model_error.describes_data
    assert res.restarts == 1 and np.isfinite(res.std[0])


@pytest.mark.parametrize("kwargs, message", [
    (dict(lambda_rule="lcruve"), "lambda_rule"),
    (dict(lambda_rule="fixed"), "lambda_value"),
    (dict(differences="centered"), "differences"),
    (dict(max_iterations=0), "max_iterations"),
    (dict(chi2_tol=-1.0), "chi2_tol"),
    (dict(fit_alpha=2.0), "fit_alpha"),
    (dict(restarts=-1), "restarts"),
])
def test_options_are_checked_when_made(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Options(**kwargs)


@pytest.mark.parametrize("spec, message", [
    ("k[1]=-0.3", "positive"),
    ("k[1]=abc", "relative std"),
    ("q[1]=0.3", "not identified"),
    ({"k[1]": 0.3, "c[9]": 0.1}, "not identified"),
    ("k[1]=+-0", "absolute std must be a positive"),
    (True, "got bool"),
    ([0.3], "expected none"),
])
def test_bad_priors_are_refused_with_reason(spec, message):
    with pytest.raises(ProblemError, match=message):
        parse_prior(spec, ["k[1]", "gamma[1]"], np.array([2e5, 0.5]))


def test_prior_forms():
    names, values = ["k[1]", "gamma[1]"], np.array([2e5, 0.0])
    assert parse_prior("none", names, values) is None and parse_prior(None, names, values) is None
    p = parse_prior("k[1]=30%,gamma[1]=+-0.1", names, values)
    assert np.allclose(p.std, [6e4, 0.1]) and np.array_equal(p.mean, values)
    p = parse_prior({"k[1]": 0.5}, names, values)
    assert p.std[0] == 1e5 and np.isinf(p.std[1])
    with pytest.raises(ProblemError, match="value is 0"):
        parse_prior(0.3, names, values)  # a relative std of gamma = 0 means nothing


def test_posterior_round_trip_and_forgetting_cap():
    post = Posterior(["k[1]", "c[1]"], np.array([2e5, 50.0]), np.diag([1e6, 4.0]), ["a", "b"],
                     {"k[1]": {"S": 1.5, "since": "b", "before": 2e5, "before_std": 1e3}})
    back = Posterior.from_dict(post.to_dict())
    assert back.to_dict() == post.to_dict()
    cap = Prior.independent(["k[1]", "c[1]"], [2e5, 50.0], [6e4, 2.0])
    prior = post.prior(forgetting=0.01, cap=cap)
    assert prior.cov[0, 0] == pytest.approx(1e6 + (0.01 * 2e5) ** 2)  # the random walk
    assert prior.cov[1, 1] == pytest.approx(4.0)  # 4 + 0.5^2 would exceed the structure's initial prior
    post.base_mean, post.base_cov, post.reopen = post.mean, post.cov, ["k[1]"]
    base = post.base_prior(0.01, cap, records=2)
    assert base.cov[0, 0] == pytest.approx(6e4 ** 2)  # an alarm re-opens the parameter
    assert base.cov[1, 1] == pytest.approx(4.0) and base.cov[0, 1] == 0


def test_a_block_of_records_is_fitted_stacked(record):
    """Within a block the monitor's estimate after each record is the stacked fit of all records so far
    with the initial prior (same data, same prior: equal within the stopping tolerance, 0.1 std); the
    block then becomes the base and the next record is fitted against it."""
    from hysid.sequential import Monitor, MonitorSettings
    truth = Building.paper()
    rng = np.random.default_rng(10)
    names = ["k[1]", "k[2]", "c[1]", "c[2]"]
    prior0 = parse_prior(0.3, names, np.array([truth.parameters()[n] for n in names]))
    records, measured = [], []
    with Simulator(5, outputs=CHANNELS) as sim:
        for _ in range(3):
            rec = kanai_tajimi(2.0, 0.02, rng)
            r = sim.run(truth, rec)
            records.append(rec)
            measured.append({c: r[c] + 0.05 * np.sqrt(np.mean(r[c] ** 2)) * rng.standard_normal(r[c].size)
                             for c in CHANNELS})
        monitor = Monitor(truth, names, MonitorSettings(prior=prior0, forgetting=0.0, alert_rate=1e-12, block=2),
                          simulator=sim)
        for j in range(3):
            up = monitor.add(f"r{j}", records[j], measured[j])
            assert len(up.result.channels) == (j % 2) + 1  # records 1-2 a block, record 3 on the new base
            if j < 2:
                stacked = identify(Problem.create(truth, records[:j + 1], measured[:j + 1], names, prior=prior0))
                assert np.all(np.abs(up.result.values - stacked.values) <= 0.1 * stacked.std)
                assert np.allclose(up.result.std, stacked.std, rtol=0.02)
    assert monitor.posterior.block == ["r2"] and monitor.posterior.records == ["r0", "r1", "r2"]
    assert np.array_equal(monitor.posterior.base_mean, up.prior.mean)


def test_the_paper_isolators_bouc_wen_parameters_are_not_in_the_data_and_the_prior_says_so():
    """The README's account of the default prior: without it the paper's beta and gamma are undetermined
    (relative std far above 10 %, wherever the loop stops along their flat valley); with it the fit converges
    and they are prior-dominated, data share < 0.05."""
    from hysid import el_centro
    from hysid.problem import DEFAULT_PRIOR, add_noise

    rng = np.random.default_rng(1)
    truth, record = Building.paper(), el_centro(4.0)
    with Simulator(5, outputs=CHANNELS) as sim:
        clean = sim.run(truth, record)
    guess = initial_guess(truth, rng)
    data = add_noise({c: clean[c] for c in CHANNELS}, 0.05, rng)
    bouc_wen = ["beta[1]", "gamma[1]"]
    fits = {}
    with ResponseModel(Problem.create(guess, record, data, PAPER_PARAMETERS), workers=2) as model:
        for prior in (None, DEFAULT_PRIOR):
            problem = Problem.create(guess, record, data, PAPER_PARAMETERS, prior=prior)
            fits[prior] = (problem, identify(problem, Options(max_iterations=20, restarts=0), model))
    problem, ml = fits[None]
    with np.errstate(divide="ignore"):  # alpha[1] ends on its bound 0
        relative = dict(zip(ml.names, ml.std / np.abs(ml.values)))
    assert all(relative[n] > 0.1 for n in bouc_wen) and set(bouc_wen) <= set(ml.undetermined), relative
    # the objective is nearly flat along beta and gamma: wherever the loop stops on it (the step control's
    # smoother response lets it converge near the truth, RK4's crawled to beta ~ 700), the std says the data
    # do not place them
    assert all(relative[f"k[{i}]"] < 0.01 for i in range(1, 6)), relative  # the stiffnesses are in the data
    problem, map_ = fits[DEFAULT_PRIOR]
    share = dict(zip(map_.names, map_.data_share))
    assert map_.converged, map_.reason
    assert all(share[n] < 0.05 for n in bouc_wen) and set(bouc_wen) <= set(map_.prior_dominated), share
    assert all(share[f"k[{i}]"] > 0.99 for i in range(1, 6)), share


def test_a_fit_started_where_a_damper_collapsed_to_zero_converges(record):
    """A monitor's posterior can hold a damper at its bound (c[1] 5e-17 N s/m) and the next record's fit starts there:
    the parameter's scale is then its prior std, not the start's value (which stretched it by 1e18 and stalled the
    fit at its first step: lambda raised 16 times). Noise-free, the 14 come back to 1e-6 as from the design values."""
    truth = Building.paper()
    with Simulator(5, outputs=CHANNELS) as sim:
        r = sim.run(truth, record)
    measured = {c: r[c] for c in CHANNELS}
    prior = Problem.create(truth, record, measured, PAPER_PARAMETERS, prior=0.3).prior
    start = truth.with_values({"c[1]": 5e-17, "c[2]": 5e-4, "k[2]": 230e3})
    problem = Problem.create(start, record, measured, PAPER_PARAMETERS, prior=prior)
    assert problem.scale[PAPER_PARAMETERS.index("c[1]")] == pytest.approx(0.3 * truth.c[0])
    res = identify(problem, Options(workers=2, continuation=0.0, restarts=0))
    assert res.converged, res.reason
    true = np.array([truth.parameters()[n] for n in PAPER_PARAMETERS])
    assert np.max(np.abs(res.values / true - 1)) <= 1e-6, res.values / true - 1

"""The monitor's covariates: the regression its predictions rest on, against an independent weighted least squares,
and the state it keeps (evidence rows, CUSUM) through the service's JSON."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from hysid import Building, GroundMotion
from hysid.problem import Prior
from hysid.sequential import (
    SLOPE_PRIOR_LOG,
    TAU_PGA_POWER,
    CusumState,
    EvidenceRow,
    Observation,
    Posterior,
    amplitude_prediction,
    covariate_effect,
    covariate_regression,
    exchange_prior,
    in_control,
    record_covariates,
    record_evidence,
)


def rows(rng: np.random.Generator, slope: float, k: int = 24, tau: float = 300.0, sd: float = 400.0) -> list:
    """Evidence rows of a stiffness whose records' own estimates fall with log PGA by `slope` N/m per unit."""
    x = rng.uniform(math.log(0.05 * 9.81), math.log(0.5 * 9.81), k)
    y = 240e3 + slope * (x - x.mean()) + tau * rng.standard_normal(k) + sd * rng.standard_normal(k)
    return [EvidenceRow(f"r{i}", float(v), sd ** 2, False, False, {"log_pga": float(c), "temperature": float(t)})
            for i, (v, c, t) in enumerate(zip(y, x, rng.normal(10.0, 5.0, k)))]


def test_a_dependence_on_amplitude_is_found_and_predicted_as_weighted_least_squares_would():
    """A stiffness 5 % lower per unit of log PGA: the regression takes log PGA (not the unrelated temperature), and
    its prediction at a new record's PGA is the closed-form weighted least squares line's (tau^2 its own), within the
    slope prior's pull."""
    rng = np.random.default_rng(3)
    evidence = rows(rng, -12e3)
    x_new = {"log_pga": math.log(0.4 * 9.81), "temperature": 12.0}
    reg = covariate_regression(evidence, x_new)
    assert reg is not None and reg.names == ("log_pga",)
    X = np.column_stack([np.ones(len(evidence)), [r.covariates["log_pga"] for r in evidence]])
    w = 1 / (np.array([r.variance for r in evidence]) + reg.tau2)
    beta = np.linalg.solve(X.T @ (w[:, None] * X), X.T @ (w * np.array([r.value for r in evidence])))
    wls = beta[0] + beta[1] * x_new["log_pga"]
    p = reg.predict(x_new, variance=400.0 ** 2)
    assert abs(p.mean - wls) < 0.1 * p.std_mean + 1.0, (p.mean, wls)
    assert reg.slopes["log_pga"] == pytest.approx(beta[1], rel=0.05)


def test_without_a_dependence_no_covariate_enters():
    """Records whose estimates do not move with anything: no regression (the monitor keeps its random-effects
    prediction, today's numbers), in at least 17 of 20 sequences (BIC's margin; the measured share is printed)."""
    taken = sum(covariate_regression(rows(np.random.default_rng(s), 0.0), {"log_pga": 1.0, "temperature": 10.0})
                is not None for s in range(20))
    assert taken <= 3, taken


def test_state_round_trips_through_json_and_old_rows_load():
    """Evidence rows and CUSUM states survive the service's JSON; rows stored as lists (earlier posteriors) load,
    and the in-control evidence leaves out a CUSUM run under way."""
    post = Posterior(["k[1]"], np.array([1.0]), np.eye(1), evidence={"k[1]": [["a", 1.0, 0.1, True], ["b", 1.1, 0.1,
                     False, True], EvidenceRow("c", 0.9, 0.1, False, False, {"log_pga": 0.3})]},
                     cusum={"k[1]": {"S": 0.5, "since": "b", "before": 1.0, "before_std": 0.1}})
    back = Posterior.from_dict(json.loads(json.dumps(post.to_dict(), allow_nan=False)))
    assert back.evidence == post.evidence and back.cusum == post.cusum
    assert back.evidence["k[1]"][0] == EvidenceRow("a", 1.0, 0.1, True, True)
    assert isinstance(back.cusum["k[1]"], CusumState) and back.cusum["k[1]"].since == "b"
    # the run began with record b: only record a is in control, too few to learn from
    assert in_control(back.evidence, back.cusum, lag=0) == {}
    assert list(in_control(back.evidence, {}, lag=0)) == ["k[1]"]


def test_a_record_carries_its_input_covariates_and_its_box_s():
    """log PGA is the record's own; log Sa at the building's first period is that of a 5 % damped oscillator, which
    at rest in a long harmonic input at that period responds by 1 / (2 zeta) times the input's amplitude."""
    b = Building.paper()
    from hysid.departures import natural_frequencies
    omega = float(natural_frequencies(b)[0][0])
    t = np.arange(0, 120, 0.005)
    ag = 0.5 * np.sin(omega * t)
    x = record_covariates(Observation("r", GroundMotion(ag, 0.005), {}, {"temperature": 4.0}), b)
    assert x["log_pga"] == pytest.approx(math.log(0.5), abs=1e-4)
    assert x["log_sa"] == pytest.approx(math.log(0.5 / (2 * 0.05)), abs=0.01)
    assert x["temperature"] == 4.0


def test_the_amplitude_guard_predicts_by_the_ridge_regression_on_the_amplitude_computed_from_its_definition():
    """A record's prediction from 12 records: the line of the weighted least squares with the slope's prior N(0,
    (SLOPE_PRIOR_LOG x 240 kN/m)^2) as a ridge, its variance Knapp-Hartung's q (X^T W X + R)^-1 at the record plus tau^2
    and the record's own; the t of dof k - tr((X^T W X + R)^-1 X^T W X); log PGA alone carried by these rows. The
    records' spread tau^2 s_j grows with their PGA: s_j = (PGA_j / their geometric mean)^TAU_PGA_POWER, W = 1 / (v +
    tau^2 s)."""
    rng = np.random.default_rng(8)
    evidence = [replace(r, covariates={"log_pga": r.covariates["log_pga"]}) for r in rows(rng, -12e3, k=12)]
    x, var = {"log_pga": 1.5}, 400.0 ** 2
    p, reg = amplitude_prediction(evidence, evidence, x, var, 240e3, 100.0 ** 2)
    assert reg is not None and reg.names == ("log_pga",)
    xs = np.array([r.covariates["log_pga"] for r in evidence])
    y, v = np.array([r.value for r in evidence]), np.array([r.variance for r in evidence])
    spread = np.exp(TAU_PGA_POWER * (xs - xs.mean()))
    w = 1 / (v + reg.tau2 * spread)
    X = np.column_stack([np.ones_like(xs), xs - xs.mean()])
    scale = abs(float(np.average(y, weights=1 / v)))
    A = X.T @ (w[:, None] * X) + np.diag([0.0, 1 / (SLOPE_PRIOR_LOG * scale) ** 2])
    b = np.linalg.solve(A, X.T @ (w * y))
    dof = len(y) - np.trace(np.linalg.solve(A, X.T @ (w[:, None] * X)))
    q = max(1.0, float(np.sum(w * (y - X @ b) ** 2) / dof))
    g = np.array([1.0, 1.5 - xs.mean()])
    assert p.mean == pytest.approx(float(g @ b), rel=1e-9)
    at = math.exp(TAU_PGA_POWER * (1.5 - xs.mean()))
    assert reg.tau2 > 0 and at > 1.5
    assert p.predictive_std ** 2 == pytest.approx(q * g @ np.linalg.inv(A) @ g + reg.tau2 * at + var, rel=1e-6)
    assert p.dof == pytest.approx(dof, rel=1e-9)


def test_before_the_records_can_carry_a_regression_the_guard_reads_mu_widened_by_the_slope_prior():
    """Two records leave the regression no degree of freedom: the prediction is mu's posterior, its variance widened
    by the slope prior's spread at the record's distance from the records (their precision-weighted mean of the
    covariate that moves most), a normal; a record at the records' own amplitude is read as the Kalman innovation."""
    two = [EvidenceRow("a", 240e3, 300.0 ** 2, True, True, {"log_pga": -1.0, "log_sa": 0.0}),
           EvidenceRow("b", 239e3, 600.0 ** 2, True, True, {"log_pga": -2.0, "log_sa": 0.5})]
    mu, mu_var, var = 239.8e3, 250.0 ** 2, 500.0 ** 2
    p, reg = amplitude_prediction(two, two, {"log_pga": 0.5, "log_sa": 1.0}, var, mu, mu_var)
    assert reg is None and p.mean == mu and math.isinf(p.dof)
    w = np.array([1 / 300.0 ** 2, 1 / 600.0 ** 2])
    d_pga, d_sa = 0.5 - np.average([-1.0, -2.0], weights=w), 1.0 - np.average([0.0, 0.5], weights=w)
    spread = (SLOPE_PRIOR_LOG * mu * max(abs(d_pga), abs(d_sa))) ** 2
    assert p.predictive_std ** 2 == pytest.approx(mu_var + spread + var, rel=1e-12)
    centre = {"log_pga": float(np.average([-1.0, -2.0], weights=w)), "log_sa": float(np.average([0.0, 0.5], weights=w))}
    p0, _ = amplitude_prediction(two, two, centre, var, mu, mu_var)
    assert p0.predictive_std ** 2 == pytest.approx(mu_var + var, rel=1e-12)
    # the record-to-record variability T at the record's PGA: T, a constant-spread estimate, stands for the records'
    # mean factor (PGA / their geometric mean)^TAU_PGA_POWER, and the record takes its own factor against that mean
    T = 400.0 ** 2
    pt, _ = amplitude_prediction(two, two, {"log_pga": 0.5, "log_sa": 1.0}, var, mu, mu_var, T)
    mean_factor = (math.exp(TAU_PGA_POWER * 0.5) + math.exp(-TAU_PGA_POWER * 0.5)) / 2  # ln PGA -1 and -2 about -1.5
    assert pt.predictive_std ** 2 == pytest.approx(mu_var + spread + T * math.exp(TAU_PGA_POWER * 2.0) / mean_factor
                                                   + var, rel=1e-12)


def test_the_guard_takes_a_strong_record_s_softer_stiffness_for_amplitude_and_a_loss_at_a_seen_amplitude_for_one():
    """Records whose stiffness falls 5 % per e-fold of PGA (tau 300 N/m, own std 400 N/m): a record at the strongest
    amplitude seen, on the line, is within chance (|u| < 2) though 6 % below the records' mean stiffness; a record 3 %
    below the line at an amplitude the records span is a loss (u < -4)."""
    rng = np.random.default_rng(5)
    evidence = [replace(r, covariates={"log_pga": r.covariates["log_pga"]}) for r in rows(rng, -12e3, k=12)]
    xs = np.array([r.covariates["log_pga"] for r in evidence])
    top, middle = float(xs.max()), float(np.median(xs))
    mean = float(np.mean([r.value for r in evidence]))
    line = 240e3 - 12e3 * (np.array([top, middle]) - xs.mean())
    strong, _ = amplitude_prediction(evidence, evidence, {"log_pga": top}, 400.0 ** 2, mean, 150.0 ** 2)
    assert abs(strong.normal_score(line[0])) < 2.0
    loss, _ = amplitude_prediction(evidence, evidence, {"log_pga": middle}, 400.0 ** 2, mean, 150.0 ** 2)
    assert loss.normal_score(0.97 * line[1]) < -4.0


def test_a_stacked_record_s_own_estimate_is_the_fit_divided_by_its_prior_and_the_other_records():
    """Linear Gaussian records of two parameters: record 1's fit under the prior inflated for one record of forgetting,
    its prior exchanged for the block's (inflated for two: exchange_prior), is record 1's fit under the block's prior,
    computed directly; the block fit of records 1 and 2 divided by it is record 2's own estimate. mu's posterior
    inflated after record 1, the reading before, takes record 2's own variance low (the forgetting added after record
    1's data, not before)."""
    rng = np.random.default_rng(2)
    names = ["k[1]", "k[2]"]
    m0, p0 = np.array([200e3, 240e3]), np.diag([3000.0, 4000.0]) ** 2
    walk = np.diag([800.0, 960.0]) ** 2  # one record's forgetting
    g = [rng.normal(size=(6, 2)) for _ in range(2)]
    r = 500.0 ** 2
    y = [gi @ np.array([201e3, 238e3]) + 500.0 * rng.normal(size=6) for gi in g]

    def posterior(prior_mean, prior_cov, k):  # records 0..k-1 on the prior
        info, eta = np.linalg.inv(prior_cov), np.linalg.inv(prior_cov) @ prior_mean
        for gi, yi in zip(g[:k], y[:k]):
            info, eta = info + gi.T @ gi / r, eta + gi.T @ yi / r
        cov = np.linalg.inv(info)
        return cov @ eta, cov
    first = posterior(m0, p0 + walk, 1)
    block = posterior(m0, p0 + 2 * walk, 2)
    before = exchange_prior(first, Prior(names, m0, p0 + walk), Prior(names, m0, p0 + 2 * walk))
    direct = posterior(m0, p0 + 2 * walk, 1)
    assert before is not None
    np.testing.assert_allclose(before[0], direct[0], rtol=1e-9)
    np.testing.assert_allclose(before[1], direct[1], rtol=1e-7)
    own = record_evidence(before[0], before[1], block[0], block[1])
    inflated = record_evidence(first[0], first[1] + walk, block[0], block[1])
    assert own and all(inflated[j][1] < 0.9 * own[j][1] for j in own), (own, inflated)
    assert exchange_prior(first, Prior(names, m0, np.diag([np.inf, 1.0])), Prior(names, m0, p0)) is None


def test_a_strong_record_of_a_structure_that_softens_with_its_drift_is_no_loss_with_the_guard():
    """bench/amplitude.py's structure (stories 2-5 soften with their drift: Bouc-Wen n = 1, alpha 0.5, beta = gamma =
    2 /m) monitored with the paper's linear model, its seed 0's first 7 records (0.05-0.41 g): by the stacked fits'
    Kalman shifts the 0.41 g record after weaker ones raises k[2] and k[4] (innovations -6.9 and -5.2); with the
    amplitude guard no record alarms, and that record's innovations stay within chance."""
    from hysid.departures import measured
    from hysid.problem import PAPER_PARAMETERS
    from hysid.sequential import Monitor, MonitorSettings
    from hysid.synthetic import kanai_tajimi
    b = Building.paper()
    alpha, beta, gamma, n = b.alpha.copy(), b.beta.copy(), b.gamma.copy(), b.n.copy()
    alpha[1:], beta[1:], gamma[1:], n[1:] = 0.5, 2.0, 2.0, 1.0
    soft = replace(b, alpha=alpha, beta=beta, gamma=gamma, n=n)
    rng = np.random.default_rng(0)
    pgas = np.exp(rng.uniform(math.log(0.05), math.log(0.5), 20))[:7]
    records = [kanai_tajimi(4.0, 0.02, rng, pga_g=float(p), name=f"r{i}") for i, p in enumerate(pgas, 1)]
    data = [measured("white-noise", soft, r, seed=i, noise=0.05) for i, r in enumerate(records, 1)]
    alarms = {}
    for guard in (False, True):
        monitor = Monitor(b, list(PAPER_PARAMETERS), MonitorSettings(amplitude_guard=guard))
        ups = [monitor.add(f"r{i}", r, d) for i, (r, d) in enumerate(zip(records, data), 1)]
        alarms[guard] = [(f"r{i}", a.parameter) for i, u in enumerate(ups, 1) for a in u.alarms]
        strong = ups[5].predictions
    assert alarms[False] == [("r6", "k[2]"), ("r6", "k[4]")], alarms
    assert alarms[True] == [], alarms
    assert max(abs(strong[k]["innovation"]) for k in ("k[2]", "k[4]")) < 3.0, strong


def test_records_stored_without_a_covariate_leave_the_regression_to_the_records_with_it():
    """Records stored before the amplitude was measured (no covariates) are left out of the guard's regression: the
    prediction is the one of the records that carry it, not a regression turned off for every record after."""
    rng = np.random.default_rng(8)
    measured = [replace(r, covariates={"log_pga": r.covariates["log_pga"]}) for r in rows(rng, -12e3, k=12)]
    old = [EvidenceRow(f"old{i}", 250e3, 400.0 ** 2, True, True, {}) for i in range(5)]
    x, var = {"log_pga": 1.5}, 400.0 ** 2
    alone, reg_alone = amplitude_prediction(measured, measured, x, var, 240e3, 100.0 ** 2)
    mixed, reg = amplitude_prediction(old + measured, old + measured, x, var, 240e3, 100.0 ** 2)
    assert reg is not None and reg.names == ("log_pga",) and reg.records == 12
    assert (mixed.mean, mixed.predictive_std, mixed.dof) == (alone.mean, alone.predictive_std, alone.dof)
    assert reg.spread == {"covariate": "log_pga", "centre": pytest.approx(float(np.mean(
        [r.covariates["log_pga"] for r in measured]))), "power": TAU_PGA_POWER}
    # none of the records before carries it: mu's posterior, as without covariates
    p, none = amplitude_prediction(old, old, x, var, 240e3, 100.0 ** 2)
    assert none is None and p.mean == 240e3 and p.predictive_std ** 2 == pytest.approx(100.0 ** 2 + var)
    # two that carry it among many that do not, one of them in control: the fallback, its centre and spread from the
    # two (every record of the parameter, as mu's posterior and T rest on them) alone
    few = measured[:2]
    p2, reg2 = amplitude_prediction(old + few[:1], old + few, x, var, 240e3, 100.0 ** 2, 300.0 ** 2)
    ls = [r.covariates["log_pga"] for r in few]
    w = np.array([1 / r.variance for r in few])
    shift = (SLOPE_PRIOR_LOG * 240e3 * (1.5 - np.average(ls, weights=w))) ** 2
    factors = np.exp(TAU_PGA_POWER * (np.array(ls) - np.mean(ls)))
    T_at = 300.0 ** 2 * math.exp(TAU_PGA_POWER * (1.5 - np.mean(ls))) / factors.mean()
    assert reg2 is None and p2.predictive_std ** 2 == pytest.approx(100.0 ** 2 + shift + T_at + var, rel=1e-12)
    # rows that carry one covariate each (no row both): the first that a row carries, no failure
    split = [replace(r, covariates={"log_sa": 0.1 * i}) for i, r in enumerate(measured[:6])] + measured[6:]
    p3, reg3 = amplitude_prediction(split, split, {"log_pga": 1.5, "log_sa": 0.2}, var, 240e3, 100.0 ** 2)
    assert reg3 is not None and reg3.names == ("log_pga",) and reg3.records == 6 and math.isfinite(p3.mean)


def test_an_estimate_without_a_positive_finite_variance_is_no_evidence():
    """A record's own estimate of variance 0 (a parameter at its bound) or NaN would swamp or spoil every weighted
    mean of the evidence: it is not added; the record's other parameters are."""
    from hysid.identification import Status
    from hysid.sequential import _add_evidence

    class Fit:
        status = Status.CONVERGED

    post = Posterior(["k[1]", "k[2]", "k[3]"], np.zeros(3), np.eye(3))
    _add_evidence(post, {"k[1]": (1.0, 0.0), "k[2]": (2.0, 0.5), "k[3]": (math.nan, 1.0)}, "r1", Fit(),
                  {"log_pga": 0.1})
    assert set(post.evidence) == {"k[2]"} and post.evidence["k[2]"][0].variance == 0.5


def test_evidence_that_one_record_swamps_is_still_folded():
    """One record's variance 1e-30 of the others' (a parameter the data box's record pins to round-off): the
    selection's moment start has no spread to use, and the prediction falls back to the random-effects one rather than
    raising (a raise would leave the record unfolded)."""
    rng = np.random.default_rng(4)
    evidence = rows(rng, -12e3, k=14)
    evidence[3] = replace(evidence[3], variance=evidence[3].variance * 1e-30)
    covariate_regression(evidence, {"log_pga": 1.0, "temperature": 10.0})  # no exception
    effect = covariate_effect(evidence, evidence, {"log_pga": 1.0, "temperature": 10.0}, 240e3)
    assert math.isfinite(effect.variance) and math.isfinite(effect.shift)


def test_a_box_s_covariate_that_is_not_a_finite_number_is_refused_naming_it_and_a_still_ground_has_none():
    """A NaN or a reserved name from the data box is a ValueError naming the record and the covariate (the monitor
    reports it and does not fold the record); a ground that does not move gives no input-side covariate, only the
    box's (the record's own checks say what is wrong with it)."""
    b = Building.paper()
    moving = GroundMotion(np.sin(np.linspace(0, 20, 400)), 0.01)
    with pytest.raises(ValueError, match=r"record r1: covariate 'temperature' must be a finite number"):
        record_covariates(Observation("r1", moving, {}, {"temperature": float("nan")}), b)
    with pytest.raises(ValueError, match=r"record r1: covariate 'log_sa' is computed"):
        record_covariates(Observation("r1", moving, {}, {"log_sa": 1.0}), b)
    still = GroundMotion(np.zeros(400), 0.01)
    assert record_covariates(Observation("r1", still, {}, {"temperature": 3.0}), b) == {"temperature": 3.0}
    assert record_covariates(Observation("r1", moving, {}, {"t": 1}), b, input_side=False) == {"t": 1.0}

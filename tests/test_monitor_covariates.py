"""The monitor's covariates: the regression its predictions rest on, against an independent weighted least squares,
and the state it keeps (evidence rows, CUSUM) through the service's JSON."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from hysid import Building, GroundMotion
from hysid.sequential import (
    SLOPE_PRIOR,
    SLOPE_PRIOR_LOG,
    CovariateEffect,
    CusumState,
    EvidenceRow,
    Observation,
    Posterior,
    covariate_effect,
    covariate_regression,
    in_control,
    record_covariates,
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


def test_the_covariate_effect_is_the_slopes_posterior_at_the_record_s_distance_from_the_records():
    """Not selected, a covariate still carries its slope's spread: before three records its prior's (SLOPE_PRIOR_LOG
    of the parameter per unit of log amplitude) at the record's distance from the records' mean; then the ridge
    posterior's, q (X^T W X + diag(0, 1/s0^2))^-1 with Knapp-Hartung's q, computed here from its definition; nothing
    for a covariate that neither the records nor the record move."""
    rng = np.random.default_rng(8)
    evidence = rows(rng, 0.0, k=12)
    x = {"log_pga": 1.5, "temperature": 10.0}
    scale = 240e3
    early = covariate_effect(evidence[:2], evidence[:2], x, scale)
    dx = 1.5 - np.mean([r.covariates["log_pga"] for r in evidence[:2]])
    temps = [r.covariates["temperature"] for r in evidence[:2]]
    dt = 10.0 - np.mean(temps)
    assert early.regression is None and early.shift == 0.0
    # the one that moves most: log PGA at its prior, or the temperature at SLOPE_PRIOR per std of the records'
    assert early.variance == pytest.approx(max((SLOPE_PRIOR_LOG * scale * dx) ** 2,
                                               (SLOPE_PRIOR * scale / np.std(temps) * dt) ** 2))
    only_pga = [EvidenceRow(r.record, r.value, r.variance, r.white, r.free, {"log_pga": r.covariates["log_pga"]})
                for r in evidence]
    effect = covariate_effect(only_pga, only_pga, {"log_pga": 1.5}, scale)
    assert effect.regression is None
    xs = np.array([r.covariates["log_pga"] for r in only_pga])
    y, v = np.array([r.value for r in only_pga]), np.array([r.variance for r in only_pga])
    from hysid.covariates import fit
    tau2 = fit(y, v, xs[:, None], SLOPE_PRIOR_LOG * scale, ["log_pga"]).tau2
    w = 1 / (v + tau2)
    X = np.column_stack([np.ones_like(xs), xs - xs.mean()])
    ridge = np.diag([0.0, 1 / (SLOPE_PRIOR_LOG * scale) ** 2])
    A = X.T @ (w[:, None] * X) + ridge
    b = np.linalg.solve(A, X.T @ (w * y))
    r = y - X @ b
    dof = len(y) - np.trace(np.linalg.solve(A, X.T @ (w[:, None] * X)))
    q = max(1.0, float(np.sum(w * r ** 2) / dof))
    expected = q * np.linalg.inv(A)[1, 1] * (1.5 - xs.mean()) ** 2
    assert effect.variance == pytest.approx(expected, rel=0.05), (effect.variance, expected)
    still = [EvidenceRow(r.record, r.value, r.variance, r.white, r.free, {"log_pga": 1.0}) for r in evidence]
    assert covariate_effect(still, still, {"log_pga": 1.0}, scale) == CovariateEffect()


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

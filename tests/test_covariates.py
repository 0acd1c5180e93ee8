"""hysid.covariates against what it must equal: the monitor's DerSimonian-Laird mean and tau^2 with no covariate,
the moment estimator's and weighted least squares' closed forms, the coverage of its intervals in simulation
(fixed seeds), the rates at which selection takes a covariate, and the oscillator's closed forms and an
independent integration."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import integrate, optimize, signal, stats

from hysid import covariates as cv
from hysid.sequential import _heterogeneity

# the simulations' model: a record's parameter varies by tau^2 = 1 about a + b x, its estimate's own variance
# is uniform on [0.5, 2], the covariate uniform on [-1, 1] (range 2)
A, TAU2, V_LOW, V_HIGH = 2.0, 1.0, 0.5, 2.0
#: the std of a record's own estimate about the regression, tau^2 plus the mean own variance
RESIDUAL_STD = math.sqrt(TAU2 + (V_LOW + V_HIGH) / 2)


def _records(rng: np.random.Generator, k: int, slope: float, candidates: int = 1):
    v = rng.uniform(V_LOW, V_HIGH, k)
    x = rng.uniform(-1.0, 1.0, (k, candidates))
    y = A + slope * x[:, 0] + rng.normal(0.0, math.sqrt(TAU2), k) + rng.normal(0.0, np.sqrt(v))
    return y, v, x


def _dersimonian_laird(y: np.ndarray, v: np.ndarray) -> tuple[float, float]:
    """tau^2 and the random-effects mean as DerSimonian & Laird (1986) wrote them."""
    w = 1 / v
    fixed = np.sum(w * y) / np.sum(w)
    q = np.sum(w * (y - fixed) ** 2)
    tau2 = max(0.0, (q - (y.size - 1)) / (np.sum(w) - np.sum(w ** 2) / np.sum(w)))
    ws = 1 / (v + tau2)
    return tau2, float(np.sum(ws * y) / np.sum(ws))


# ---------------------------------------------------------------------------------------------- p = 0
@pytest.mark.parametrize("spread", [0.0, 0.3, 3.0])
def test_no_covariate_is_the_monitors_dersimonian_laird(spread):
    rng = np.random.default_rng(11)
    v = rng.uniform(0.2, 1.5, 15)
    y = 5.0 + rng.normal(0, spread, 15) + rng.normal(0, np.sqrt(v))
    reg = cv.fit(y, v)
    tau2, mean = _dersimonian_laird(y, v)
    q, f = _heterogeneity(y, v)  # the monitor's own
    assert reg.tau2 == pytest.approx(max(0.0, q / f), rel=1e-12, abs=1e-14)
    assert reg.tau2 == pytest.approx(tau2, rel=1e-12, abs=1e-14)
    assert reg.intercept == pytest.approx(mean, rel=1e-12)
    assert reg.predict().mean == pytest.approx(mean, rel=1e-12)
    assert reg.dof == pytest.approx(14, abs=1e-12) and reg.names == ()
    # Knapp-Hartung: the variance of the mean 1 / sum w, scaled by q = max(1, sum w r^2 / (k - 1))
    w = 1 / (v + tau2)
    kh = max(1.0, np.sum(w * (y - mean) ** 2) / 14)
    assert reg.covariance[0, 0] == pytest.approx(kh / np.sum(w), rel=1e-10)
    if spread == 0.0:
        assert reg.tau2 == 0.0  # these records scatter no more than their own variances say


# ---------------------------------------------------------------------------------------------- closed forms
def test_moment_estimate_and_knapp_hartung_covariance_match_their_closed_forms():
    rng = np.random.default_rng(12)
    k, p = 14, 2
    v = rng.uniform(0.3, 1.2, k)
    x = rng.normal(size=(k, p)) * [1.0, 3.0] + [0.5, -2.0]
    y = 1.0 + x @ [0.7, -0.2] + rng.normal(0, 0.8, k) + rng.normal(0, np.sqrt(v))
    reg = cv.fit(y, v, x, names=["a", "b"])
    design = np.column_stack([np.ones(k), x - x.mean(axis=0)])
    w = np.diag(1 / v)
    proj = w - w @ design @ np.linalg.inv(design.T @ w @ design) @ design.T @ w
    tau2 = max(0.0, (y @ proj @ y - (k - p - 1)) / np.trace(proj))
    assert tau2 > 0.1  # the case where the formula matters
    assert reg.tau2 == pytest.approx(tau2, rel=1e-10)
    ws = np.diag(1 / (v + tau2))
    inverse = np.linalg.inv(design.T @ ws @ design)
    coef = inverse @ design.T @ ws @ y
    r = y - design @ coef
    q = max(1.0, r @ ws @ r / (k - p - 1))
    np.testing.assert_allclose(reg.coefficients, coef, rtol=1e-10)
    np.testing.assert_allclose(reg.covariance, q * inverse, rtol=1e-10)
    np.testing.assert_allclose(reg.centre, x.mean(axis=0), rtol=1e-14)
    assert reg.scale == pytest.approx(q) and reg.dof == pytest.approx(k - p - 1)
    # a prediction at the centre is the intercept with its own variance; elsewhere the slopes move it
    at = reg.predict({"a": 0.5, "b": -2.0, "ignored": 1.0}, variance=0.4)
    g = np.concatenate([[1.0], np.array([0.5, -2.0]) - x.mean(axis=0)])
    assert at.mean == pytest.approx(g @ coef, rel=1e-10)
    assert at.std_mean == pytest.approx(math.sqrt(g @ (q * inverse) @ g), rel=1e-10)
    assert at.predictive_std == pytest.approx(math.sqrt(g @ (q * inverse) @ g + tau2 + 0.4), rel=1e-10)


def test_without_variability_the_coefficients_are_weighted_least_squares():
    rng = np.random.default_rng(13)
    k = 10
    x = np.linspace(-2.0, 3.0, k)
    v = rng.uniform(0.5, 2.0, k)
    # deviations from the line well inside their own std: Q is below its expectation, tau^2 = 0
    y = 1.5 + 0.8 * x + 0.3 * rng.normal(size=k) * np.sqrt(v)
    reg = cv.fit(y, v, x, names=["x"])
    assert reg.tau2 == 0.0
    w = 1 / v
    xm, ym = np.sum(w * x) / np.sum(w), np.sum(w * y) / np.sum(w)
    sxx = np.sum(w * (x - xm) ** 2)
    slope = np.sum(w * (x - xm) * (y - ym)) / sxx
    assert reg.slopes["x"] == pytest.approx(slope, rel=1e-12)
    # the intercept is the line at the covariate's plain mean, where fit centres it
    assert reg.intercept == pytest.approx(ym + slope * (x.mean() - xm), rel=1e-12)
    assert reg.scale == 1.0  # Knapp-Hartung's q, truncated at 1
    assert reg.covariance[1, 1] == pytest.approx(1 / sxx, rel=1e-12)
    assert reg.predict([4.0]).mean == pytest.approx(ym + slope * (4.0 - xm), rel=1e-12)


def test_log_likelihood_is_the_profile_maximum():
    rng = np.random.default_rng(14)
    y, v, x = _records(rng, 12, 1.0)
    reg = cv.fit(y, v, x)
    design = np.column_stack([np.ones(12), x - x.mean()])

    def minus(t):
        w = 1 / (v + t)
        coef = np.linalg.solve(design.T @ (w[:, None] * design), design.T @ (w * y))
        r = y - design @ coef
        return 0.5 * (12 * math.log(2 * math.pi) + np.sum(np.log(v + t)) + np.sum(w * r * r))

    best = optimize.minimize_scalar(minus, bounds=(0.0, 50.0), method="bounded", options={"xatol": 1e-12})
    assert best.x > 0.05
    assert reg.log_likelihood == pytest.approx(-best.fun, abs=1e-9)
    assert reg.bic == pytest.approx(2 * best.fun + 3 * math.log(12), abs=1e-8)


def test_a_spread_growing_with_a_records_factor_is_the_likelihood_s_and_the_moments_own():
    """With each record's random effect N(0, tau^2 s_j): the log-likelihood is the profile maximum of that model
    (scipy's bounded search), and tau^2 the moment equation's root, E Q = k - edf0 + tau^2 sum v_i P_ij^2 s_j, which
    the tau^2 = 0 fit's Q equals where tau^2 is positive."""
    rng = np.random.default_rng(15)
    v, x, s = rng.uniform(0.5, 2.0, 14), rng.uniform(-1, 1, 14), np.exp(rng.uniform(-1.2, 1.2, 14))
    y = 2.0 + 1.5 * x + rng.normal(0.0, np.sqrt(2.0 * s)) + rng.normal(0.0, np.sqrt(v))
    reg = cv.fit(y, v, x, tau_scale=s)
    design = np.column_stack([np.ones(14), x - x.mean()])

    def minus(t):
        w = 1 / (v + t * s)
        coef = np.linalg.solve(design.T @ (w[:, None] * design), design.T @ (w * y))
        r = y - design @ coef
        return 0.5 * (14 * math.log(2 * math.pi) + np.sum(np.log(v + t * s)) + np.sum(w * r * r))

    best = optimize.minimize_scalar(minus, bounds=(0.0, 50.0), method="bounded", options={"xatol": 1e-12})
    assert reg.log_likelihood == pytest.approx(-best.fun, abs=1e-9)
    w0 = 1 / v
    hat = design @ np.linalg.solve(design.T @ (w0[:, None] * design), design.T * w0)
    q = float(np.sum(w0 * (y - hat @ y) ** 2))
    proj = w0[:, None] * (np.eye(14) - hat)
    assert reg.tau2 > 0
    assert q == pytest.approx(14 - 2 + reg.tau2 * float(np.sum(v[:, None] * proj ** 2 * s[None, :])), rel=1e-10)
    with pytest.raises(ValueError, match=r"tau_scale at rows \[2\]"):
        cv.fit(y, v, x, tau_scale=np.where(np.arange(14) == 2, 0.0, 1.0))
    with pytest.raises(ValueError, match="one factor for each of the 14"):
        cv.fit(y, v, x, tau_scale=np.ones(3))


@pytest.mark.parametrize("c", [1.0, 0.01, 37.0])
def test_factors_are_relative_a_common_one_rescales_tau2_and_changes_no_prediction(c):
    """The factors fix tau^2's unit only: all of them times c give tau^2 / c, the same coefficients, covariance,
    dof and likelihood, and the same prediction at a record of factor c s; factors of 1 are no factors."""
    rng = np.random.default_rng(16)
    v, x, s = rng.uniform(0.5, 2.0, 15), rng.uniform(-1, 1, 15), np.exp(rng.uniform(-1.0, 1.0, 15))
    y = 2.0 - x + rng.normal(0.0, np.sqrt(1.5 * s)) + rng.normal(0.0, np.sqrt(v))
    base, scaled = cv.fit(y, v, x, 2.0, tau_scale=s), cv.fit(y, v, x, 2.0, tau_scale=c * s)
    assert base.tau2 > 0 and scaled.tau2 == pytest.approx(base.tau2 / c, rel=1e-9)
    for a, b in ((base.coefficients, scaled.coefficients), (base.covariance, scaled.covariance)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    assert (scaled.dof, scaled.log_likelihood) == (pytest.approx(base.dof), pytest.approx(base.log_likelihood))
    assert scaled.predict([0.7], 0.8, c * 2.5).predictive_std == pytest.approx(
        base.predict([0.7], 0.8, 2.5).predictive_std, rel=1e-9)
    plain, ones = cv.fit(y, v, x, 2.0), cv.fit(y, v, x, 2.0, tau_scale=np.ones(15))
    assert (plain.tau2, plain.log_likelihood) == (ones.tau2, ones.log_likelihood)


# ---------------------------------------------------------------------------------------------- simulation
def test_the_moment_estimate_of_a_spread_with_factors_is_unbiased_under_a_slope_prior():
    """Records of fixed covariates, variances and factors s_j (e^-1.2 to e^1.2), their slope drawn from its prior and
    each random effect N(0, tau^2 s_j): over 3000 replicates the estimate of tau^2 = 4 averages 4 (it is truncated at
    0 in 0.2 % of them; measured 4.03 +- 0.05). With the factor on the wrong index of the moment equation, or none,
    it would not (the constant model's estimates average 6.3, the spread at the factors' mean)."""
    rng = np.random.default_rng(31)
    k, tau2, prior, replicates = 12, 4.0, 1.5, 3000
    v, x, s = rng.uniform(0.5, 2.0, k), rng.uniform(-1.0, 1.0, k), np.exp(rng.uniform(-1.2, 1.2, k))
    estimates = np.array([cv.fit(2.0 + rng.normal(0.0, prior) * x + rng.normal(0.0, np.sqrt(tau2 * s))
                                 + rng.normal(0.0, np.sqrt(v)), v, x, prior, tau_scale=s).tau2
                          for _ in range(replicates)])
    assert abs(estimates.mean() - tau2) < 4 * estimates.std() / math.sqrt(replicates)


def test_predictive_interval_covers_at_95_where_the_spread_grows_with_a_records_factor():
    """Records whose random effect's variance is tau^2 s_j, s_j = e^x_j (2.7 times as large at the top of the
    covariate's range as at its middle, as PGA's ratio at 0.5 g to the geometric mean of 0.05-0.5 g is 3.2): given
    the factors, the 95 % predictive interval of a record at the top holds its own estimate at 95 %; the same fit with
    a constant tau^2 covers less there. Measured over 3000 replicates: 94.2 % against 88.6 %; with s_j = e^(2 x_j),
    92.8 % against 78.2 % (tau^2's own uncertainty, which the t does not carry, weighs more where it dominates)."""
    rng = np.random.default_rng(23)
    replicates, covered, constant = 2000, 0, 0
    for _ in range(replicates):
        v, x = rng.uniform(V_LOW, V_HIGH, 21), rng.uniform(-1.0, 1.0, 21)
        x[-1] = 1.0
        s = np.exp(x)
        y = A + 2.0 * x + rng.normal(0.0, np.sqrt(TAU2 * s)) + rng.normal(0.0, np.sqrt(v))
        lo, hi = cv.fit(y[:-1], v[:-1], x[:-1], tau_scale=s[:-1]).predict([1.0], v[-1], s[-1]).interval(0.95)
        covered += lo <= y[-1] <= hi
        lo, hi = cv.fit(y[:-1], v[:-1], x[:-1]).predict([1.0], v[-1]).interval(0.95)
        constant += lo <= y[-1] <= hi
    # the binomial std of a 95 % rate over 2000 replicates is 0.5 %
    assert 0.93 <= covered / replicates <= 0.97
    assert constant / replicates < 0.91
@pytest.mark.parametrize("slope,seed", [(0.0, 21), (2.0, 22)])
def test_predictive_interval_of_a_new_records_estimate_covers_at_95(slope, seed):
    rng = np.random.default_rng(seed)
    replicates, covered, low = 2000, 0, 0
    for _ in range(replicates):
        y, v, x = _records(rng, 20, slope)
        reg = cv.fit(y, v, x)
        y_new, v_new, x_new = _records(rng, 1, slope)
        pred = reg.predict(x_new[0], variance=v_new[0])
        lo, hi = pred.interval(0.95)
        covered += lo <= y_new[0] <= hi
        low += pred.normal_score(y_new[0]) < -1.6449  # the CUSUM's innovation: N(0, 1), 5 % below -1.645
    # 2000 replicates: the binomial std of a 95 % rate is 0.5 %; measured 95.05 % (no slope), 94.75 % (slope 2),
    # and 4.7 %, 4.95 % of normal scores below -1.645
    assert 0.93 <= covered / replicates <= 0.97
    assert 0.03 <= low / replicates <= 0.07


T975_6 = stats.t.ppf(0.975, 6)


def test_knapp_hartung_slope_interval_covers_where_the_z_interval_does_not():
    rng = np.random.default_rng(23)
    replicates, kh, untruncated, z = 2000, 0, 0, 0
    for _ in range(replicates):
        y, v, x = _records(rng, 8, 1.0)
        reg = cv.fit(y, v, x)
        assert reg.dof == pytest.approx(6.0)  # k - p - 1
        b, se, t975 = reg.coefficients[1], math.sqrt(reg.covariance[1, 1]), T975_6
        kh += abs(b - 1.0) <= t975 * se
        # the model's own std (q taken out), with Knapp & Hartung's q untruncated, or the normal quantile
        own = se / math.sqrt(reg.scale)
        w = 1 / (v + reg.tau2)
        r = y - reg.coefficients[0] - b * (x[:, 0] - x[:, 0].mean())
        untruncated += abs(b - 1.0) <= t975 * own * math.sqrt(np.sum(w * r * r) / reg.dof)
        z += abs(b - 1.0) <= 1.959964 * own
    # measured: 96.45 % (q truncated at 1 makes it a little conservative), 94.65 % untruncated, against the z
    # interval's 91.75 %: with 8 records tau^2 is too uncertain for the normal quantile
    assert 0.935 <= kh / replicates <= 0.975
    assert 0.935 <= untruncated / replicates <= 0.965
    assert z / replicates < 0.935


def _selected(seed: int, replicates: int, k: int, slope: float, candidates: int, criterion: str = "ebic") -> float:
    rng = np.random.default_rng(seed)
    hits = 0
    for _ in range(replicates):
        y, v, x = _records(rng, k, slope, candidates)
        reg = cv.select(y, v, {f"c{i}": x[:, i] for i in range(candidates)}, criterion=criterion)
        hits += ("c0" in reg.names) if slope else bool(reg.names)
    return hits / replicates


def test_selection_rarely_takes_a_covariate_the_estimates_do_not_depend_on():
    # measured here: 5.2 % with two candidates, 6.3 % with four, at 20 records; 10.7 % with two at 10 records
    assert _selected(31, 500, 20, 0.0, 2) <= 0.08
    four = _selected(32, 300, 20, 0.0, 4)
    assert four <= 0.08
    assert _selected(33, 300, 10, 0.0, 2) <= 0.14
    # plain BIC's false selections grow with the candidates (measured 25.7 % with four): EBIC's do not
    assert _selected(32, 300, 20, 0.0, 4, "bic") > four + 0.03


def test_selection_finds_a_strong_dependence():
    # 3 residual std across the covariate's range of 2: measured 94.0 % of 20 records
    assert _selected(34, 300, 20, 1.5 * RESIDUAL_STD, 1) >= 0.9
    # and below RECORDS_PER_COEFFICIENT records per coefficient, none is taken whatever the dependence
    assert _selected(35, 50, 9, 3 * RESIDUAL_STD, 1) == 0.0


def test_selection_returns_the_fit_of_the_chosen_covariates():
    rng = np.random.default_rng(36)
    y, v, x = _records(rng, 25, 3.0, 3)
    candidates = {"pga": x[:, 0], "temperature": x[:, 1], "flat": np.full(25, 7.0)}
    reg = cv.select(y, v, candidates, slope_prior_std={"pga": 10.0, "temperature": 10.0, "flat": 1.0})
    assert reg.names == ("pga",)
    direct = cv.fit(y, v, x[:, :1], slope_prior_std=10.0, names=["pga"])
    np.testing.assert_allclose(reg.coefficients, direct.coefficients, rtol=1e-14)
    assert reg.slope_prior_std == (10.0,)


# ---------------------------------------------------------------------------------------------- prior
def test_a_tight_slope_prior_keeps_the_monitors_weighted_mean():
    y, v = np.array([1.0, 4.0, 2.5]), np.array([0.5, 1.0, 0.8])
    x = np.array([-3.0, 1.0, 2.0])  # a strong apparent dependence, from 3 records
    reg = cv.fit(y, v, x, slope_prior_std=1e-8)
    tau2, mean = _dersimonian_laird(y, v)
    assert abs(reg.slopes["x0"]) < 1e-12
    assert reg.tau2 == pytest.approx(tau2, rel=1e-9)
    assert reg.intercept == pytest.approx(mean, rel=1e-9)
    assert reg.dof == pytest.approx(2.0, abs=1e-9)  # the slope is the prior's: no degree of freedom spent
    # a prior too wide to matter is no prior
    wide, none = cv.fit(y, v, x, slope_prior_std=1e8), cv.fit(y, v, x)
    np.testing.assert_allclose(wide.coefficients, none.coefficients, rtol=1e-9)
    assert wide.tau2 == pytest.approx(none.tau2, rel=1e-8, abs=1e-12)
    assert wide.dof == pytest.approx(1.0, abs=1e-9)


def test_with_two_records_a_prior_still_gives_a_fit():
    reg = cv.fit([1.0, 2.0], [0.3, 0.3], [[0.0], [1.0]], slope_prior_std=0.5)
    # the slope's prior leaves it a share of a coefficient: between the 0 and 1 dof of 2 records
    assert 0 < reg.slopes["x0"] < 1.0 and 0.0 < reg.dof < 1.0
    json.dumps(reg.to_dict(), allow_nan=False)


# ---------------------------------------------------------------------------------------------- outputs
def test_to_dict_is_json_and_round_trips():
    rng = np.random.default_rng(41)
    y, v, x = _records(rng, 12, 1.0, 2)
    reg = cv.fit(y, v, x, slope_prior_std=[2.0, np.inf], names=["log_pga", "log_sa"])
    data = json.loads(json.dumps(reg.to_dict(), allow_nan=False))
    assert data["slope_prior_std"] == [2.0, None]
    back = cv.Regression.from_dict(data)
    assert back.predict([0.3, -0.2], 0.5) == reg.predict([0.3, -0.2], 0.5)
    assert back.bic == reg.bic and back.names == reg.names


def test_normal_score_is_the_t_quantile_mapped_to_the_normal():
    pred = cv.Prediction(mean=1.0, std_mean=0.2, predictive_std=2.0, dof=3.0)
    for y in (-5.0, 0.0, 1.0, 2.5, 9.0):
        assert pred.normal_score(y) == pytest.approx(stats.norm.ppf(stats.t.cdf((y - 1.0) / 2.0, 3.0)), abs=1e-10)
    assert pred.interval(0.9) == pytest.approx((1.0 - 2.0 * stats.t.ppf(0.95, 3), 1.0 + 2.0 * stats.t.ppf(0.95, 3)))
    far = pred.normal_score(1e6)  # a far outlier: large and finite, below its z (the t's tail is heavier)
    assert math.isfinite(far) and 5 < far < 5e5 and pred.normal_score(-1e6) == pytest.approx(-far)
    assert cv.Prediction(0.0, 0.0, 1.0, 1e9).normal_score(1.3) == pytest.approx(1.3, abs=1e-8)


def test_a_published_predictions_interval_is_its_t_or_its_normal():
    # the report's bars and the benches read the published row: a t of its dof, a normal where dof is None
    t3 = stats.t.ppf(0.975, 3)
    assert cv.published_interval({"value": 10.0, "std": 2.0, "dof": 3.0}) == pytest.approx((10 - 2 * t3, 10 + 2 * t3))
    assert cv.published_interval({"value": 10.0, "std": 2.0, "dof": None}, 0.9) == pytest.approx(
        (10 - 2 * stats.norm.ppf(0.95), 10 + 2 * stats.norm.ppf(0.95)))


# ---------------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("args,match", [
    (([1.0, 2.0, 3.0], [1.0, 1.0]), "differ in length"),
    (([1.0, 2.0, 3.0], [1.0, 0.0, 1.0]), r"variances at rows \[1\]"),
    (([1.0, 2.0, 3.0], [1.0, -1.0, 1.0]), "positive"),
    (([1.0, np.nan, 3.0], [1.0, 1.0, 1.0]), r"values at rows \[1\] are not finite"),
    (([1.0, 2.0, 3.0], [1.0, np.inf, 1.0]), "variances"),
    (([1.0], [1.0]), "at least 2 records"),
    (([1.0, 2.0, 3.0], [1.0, 1.0, 1.0], [[1.0], [2.0]]), "3 rows"),
    (([1.0, 2.0, 3.0], [1.0, 1.0, 1.0], [1.0, np.nan, 2.0]), "not finite at"),
    (([1.0, 2.0, 3.0], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0]), "do not vary"),
    (([1.0, 2.0], [1.0, 1.0], [1.0, 2.0]), "without a slope prior"),
    (([1.0, 2.0, 3.0, 4.0], [1.0] * 4, [[1, 2], [2, 4], [3, 6], [4, 8]]), "collinear"),
    (([1.0, 2.0, 3.0], [1.0, 1.0, 1.0], [1.0, 2.0, 4.0], 0.0), "slope prior stds must be positive"),
    (([1.0, 2.0, 3.0], [1.0, 1.0, 1.0], [1.0, 2.0, 4.0], [1.0, 2.0]), "one std or 1"),
])
def test_bad_input_is_refused_naming_the_problem(args, match):
    with pytest.raises(ValueError, match=match):
        cv.fit(*args)


def test_bad_selection_and_prediction_input_is_refused():
    y, v = np.arange(12.0), np.ones(12)
    with pytest.raises(ValueError, match="candidate 'pga' must have one value per record"):
        cv.select(y, v, {"pga": np.ones(11)})
    with pytest.raises(ValueError, match="candidate 'pga' is not finite at rows"):
        cv.select(y, v, {"pga": np.r_[np.nan, np.ones(11)]})
    with pytest.raises(ValueError, match="criterion"):
        cv.select(y, v, {}, criterion="cp")
    with pytest.raises(ValueError, match=r"no std for candidates \['t'\]"):
        cv.select(y, v, {"pga": np.arange(12.0), "t": np.ones(12)}, slope_prior_std={"pga": 1.0})
    reg = cv.fit(y, v, np.arange(12.0) ** 2, names=["log_sa"])
    with pytest.raises(ValueError, match=r"covariates \['log_sa'\] of the regression are not given"):
        reg.predict({"log_pga": 1.0})
    with pytest.raises(ValueError, match="1 covariates"):
        reg.predict([1.0, 2.0])
    with pytest.raises(ValueError, match="own variance"):
        reg.predict([1.0], variance=-1.0)
    with pytest.raises(ValueError, match="level"):
        reg.predict([1.0]).interval(1.5)


# ---------------------------------------------------------------------------------------------- input side
def test_spectral_acceleration_of_a_response_known_in_closed_form():
    # the ground motion under which the oscillator's relative displacement is u(t) = U t^2 e^-t (at rest at
    # t = 0): ag = -(u'' + 2 zeta w u' + w^2 u); max |u| = 4 U e^-2, at t = 2
    dt, period, zeta, big_u = 0.001, 0.5, 0.05, 0.01
    t = np.arange(0.0, 20.0, dt)
    w = 2 * math.pi / period
    e = np.exp(-t)
    ag = -big_u * ((2 - 4 * t + t * t) * e + 2 * zeta * w * (2 * t - t * t) * e + w * w * t * t * e)
    out = cv.input_covariates(ag, dt, period, zeta)
    assert out["log_pga"] == pytest.approx(math.log(np.max(np.abs(ag))), rel=1e-14)
    # the sampled input is linear between samples, not the smooth one: an O(dt^2) difference
    assert math.exp(out["log_sa"]) == pytest.approx(w * w * 4 * big_u * math.exp(-2), rel=1e-6)
    np.testing.assert_allclose(cv.sdof_displacement(ag, dt, period, zeta), big_u * t * t * e, atol=2e-6 * big_u)


@pytest.mark.parametrize("ratio", [0.5, 0.95, 1.0, 1.6])
def test_steady_state_amplitude_under_harmonic_ground_motion(ratio):
    # ag = A sin(W t): the steady-state pseudo-acceleration amplitude w^2 |u| is A / sqrt((1 - r^2)^2 + (2 z r)^2)
    dt, period, zeta, amp = 0.001, 1.0, 0.05, 0.7
    t = np.arange(0.0, 100.0, dt)
    w = 2 * math.pi / period
    u = cv.sdof_displacement(amp * np.sin(ratio * w * t), dt, period, zeta)
    late = t > 70.0  # the transient has decayed by e^-(zeta w 70) < 1e-9
    expected = amp / math.sqrt((1 - ratio ** 2) ** 2 + (2 * zeta * ratio) ** 2)
    # the peak falls between samples (at most (W dt)^2 / 8 = 1.3e-5 low) and the input is linear between them
    assert w * w * np.max(np.abs(u[late])) == pytest.approx(expected, rel=3e-5)


def test_exact_for_piecewise_linear_input_against_an_integration():
    rng = np.random.default_rng(51)
    dt, period, zeta = 0.02, 0.3, 0.05  # coarse: dt is 1/15 of the period
    ag = rng.normal(size=120)
    w = 2 * math.pi / period
    state, u = [0.0, 0.0], [0.0]
    def rhs(s, x, a0, slope):
        return [x[1], -(a0 + slope * s) - 2 * zeta * w * x[1] - w * w * x[0]]

    for n in range(ag.size - 1):
        # within a sample interval the input is linear: the integrator sees a smooth problem
        sol = integrate.solve_ivp(rhs, (0.0, dt), state, method="DOP853", rtol=1e-12, atol=1e-14,
                                  args=(ag[n], (ag[n + 1] - ag[n]) / dt))
        state = sol.y[:, -1]
        u.append(state[0])
    ours = cv.sdof_displacement(ag, dt, period, zeta)
    np.testing.assert_allclose(ours, u, atol=1e-10 * np.max(np.abs(u)))
    # scipy's first-order hold (its state is shifted by the input: equal where the record starts at zero)
    ag[0] = 0.0
    system = signal.cont2discrete((np.array([[0, 1], [-w * w, -2 * zeta * w]]), np.array([[0], [-1]]),
                                   np.array([[1, 0]]), np.zeros((1, 1))), dt, method="foh")
    _, foh, _ = signal.dlsim(system, ag)
    np.testing.assert_allclose(cv.sdof_displacement(ag, dt, period, zeta), foh[:, 0], atol=1e-12)


@pytest.mark.parametrize("kwargs,match", [
    ({"period": 0.0}, "period must be positive"),
    ({"period": -1.0}, "period must be positive"),
    ({"dt": 0.0}, "dt must be positive"),
    ({"dt": np.nan}, "dt must be positive"),
    ({"damping": 1.0}, r"damping must be in \[0, 1\)"),
    ({"ag": np.zeros(100)}, "zero at every sample"),
    ({"ag": np.r_[1.0, np.nan, 2.0]}, "1 non-finite samples"),
    ({"ag": np.ones((3, 2))}, "1-D array"),
    ({"ag": np.ones(1)}, "at least 2 samples"),
])
def test_bad_records_are_refused_naming_the_problem(kwargs, match):
    args = {"ag": np.sin(np.arange(100) * 0.1), "dt": 0.01, "period": 0.5} | kwargs
    with pytest.raises(ValueError, match=match):
        cv.input_covariates(**args)

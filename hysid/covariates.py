"""Covariates of the record-to-record variability: a random-effects meta-regression of records' own estimates.

The monitor's evidence of one parameter is each record's own estimate y_j with its known variance v_j. Without
covariates they are y_j = mu + eta_j + e_j, eta_j ~ N(0, tau^2) (DerSimonian-Laird), e_j ~ N(0, v_j). A real
structure is stiffer in weak shaking than in strong (and in the cold than in the heat), so part of eta_j
follows the record's input: here y_j = a + b^T (x_j - c) + eta_j + e_j, with x_j covariates measured on the
input side (`input_covariates`: log peak ground acceleration, log spectral acceleration at the baseline
period; or what a data box sends, such as a temperature) and c their mean over the records.

- tau^2 is a method-of-moments estimate, DerSimonian-Laird generalised to meta-regression (Raudenbush 2009):
  closed form, cheap, and with no covariate exactly the monitor's DerSimonian-Laird estimate.
- a, b by weighted least squares with weights 1 / (v_j + tau^2), with an optional Gaussian prior N(0, s^2)
  on each slope (never on the intercept) as a ridge: with few records, or no dependence, the slopes stay
  near 0 and a is the monitor's weighted mean.
- a known factor per record (`tau_scale`) makes the spread heteroscedastic, eta_j ~ N(0, tau^2 s_j): the moment
  equation and the likelihood take it, and a prediction takes the new record's factor.
- their covariance is Knapp & Hartung's (2003), scaled by q = max(1, sum w_j r_j^2 / dof), and intervals
  take t quantiles with dof = k - p - 1 (k records, p covariates; k minus the effective number of
  coefficients under a slope prior).
- `select` lets a covariate in, forward, only where it lowers the extended BIC (Chen & Chen 2008) by
  SELECT_MARGIN, and only from RECORDS_PER_COEFFICIENT records per coefficient on.

Measured (the model of tests/test_covariates.py: tau^2 = 1, v_j uniform on [0.5, 2], x_j on [-1, 1]; fixed
seeds): the 95 % predictive interval of a new record's own estimate covered it in 95.1 % (no slope) and
95.0 % (slope 2) of 10000 replicates of 20 records, 96.7 % of 8 records; the Knapp-Hartung 95 % interval of
the slope covered it in 96.8 % of 10000 replicates of 8 records (94.8 % without the truncation of q at 1),
the plain z interval in 92.4 %. With no dependence, `select` took a covariate in 5.7, 5.6 and 5.5 % of 3000
replicates of 20 records among 1, 2 and 4 candidates (plain BIC: 5.7, 12.2 and 22.1 %), and in 10.0, 9.8
and 8.7 % of 10 records; with a slope of 3 residual std across the covariate's range it took it in 94.4 %
of 20 records (90.4 % among 2 candidates), 76.7 % of 10.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import linalg, signal, special

#: a model with p covariates is considered by `select` only from this many records per coefficient on
#: (k >= 5 (p + 1): 10 records for the first covariate, 15 for the second): with fewer, the likelihood ratio
#: is well above its chi^2 law (tau^2's ML estimate shrinks with the residual dof) and a chance pattern
#: passes for a dependence more often (measured, one candidate: 12 % at 8 records, 10 % at 10, 5.7 % at 20)
RECORDS_PER_COEFFICIENT = 5
#: a covariate enters only where it lowers the criterion by at least this much: at 20 records, one
#: candidate, a likelihood ratio above ln 20 + 1 = 4.0 (a chi^2_1 tail of 4.6 %; measured 5.7 %)
SELECT_MARGIN = 1.0
#: a design whose scaled normal matrix is this ill-conditioned is taken as singular (covariates collinear)
SINGULAR = 1e10


# ---------------------------------------------------------------------------------------------- input side
def sdof_displacement(ag: np.ndarray, dt: float, period: float, damping: float = 0.05) -> np.ndarray:
    """Relative displacement at the samples of a linear oscillator at rest under ground acceleration ag,
    exact for ag linear between samples (Nigam & Jennings 1969, as a first-order-hold discretization)."""
    ag = _record(ag)
    dt, period, damping = _positive(dt, "dt"), _positive(period, "period"), float(damping)
    if not (math.isfinite(damping) and 0.0 <= damping < 1.0):
        raise ValueError(f"damping must be in [0, 1) (a ratio of critical), got {damping!r}")
    num0, num1, den = _oscillator(dt, period, damping)
    ahead = np.append(ag[1:], 0.0)  # the last sample's value ahead reaches no output sample
    return signal.lfilter(num0, den, ag) + signal.lfilter(num1, den, ahead)


@lru_cache(maxsize=32)
def _oscillator(dt: float, period: float, damping: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """sdof_displacement's two filters, of ag and of ag one sample ahead, and their denominator (once per dt, period
    and damping: a monitored structure's records share them, and expm of the 4 x 4 step costs 0.6 ms)."""
    w = 2.0 * math.pi / period
    # u'' + 2 zeta w u' + w^2 u = -ag with ag(t) = ag_n + s (t - t_n), s the sample's slope: the augmented
    # state [u, u', ag, s] is linear and time invariant, so one matrix exponential gives the exact step
    m = np.zeros((4, 4))
    m[0, 1], m[1, 0], m[1, 1], m[1, 2], m[2, 3] = 1.0, -w * w, -2.0 * damping * w, -1.0, 1.0
    e = linalg.expm(m * dt)
    phi, g0, g1 = e[:2, :2], e[:2, 2], e[:2, 3]
    # x_{n+1} = phi x_n + b0 ag_n + b1 ag_{n+1}; from rest, u is the sum of two strictly proper filters of ag
    # and of ag one sample ahead, whose zero initial state is the oscillator's rest (a filter, not a loop)
    b0, b1 = g0 - g1 / dt, g1 / dt
    c = np.array([[1.0, 0.0]])
    num0, den = signal.ss2tf(phi, b0[:, None], c, np.zeros((1, 1)))
    num1, _ = signal.ss2tf(phi, b1[:, None], c, np.zeros((1, 1)))
    return num0[0], num1[0], den


def input_covariates(ag: np.ndarray, dt: float, period: float, damping: float = 0.05) -> dict[str, float]:
    """A record's input-side covariates: ln of its peak ground acceleration and ln of its pseudo-spectral
    acceleration w^2 max|u| at `period` and `damping` (over the record's duration, in ag's units)."""
    ag = _record(ag)
    pga = float(np.max(np.abs(ag)))
    if pga == 0.0:
        raise ValueError("the ground acceleration is zero at every sample: no covariate of its shaking")
    u = sdof_displacement(ag, dt, period, damping)
    sa = (2.0 * math.pi / float(period)) ** 2 * float(np.max(np.abs(u)))
    if not sa > 0.0:
        raise ValueError(f"the oscillator at period {period} s does not move under this record")
    return {"log_pga": math.log(pga), "log_sa": math.log(sa)}


def _record(ag: np.ndarray) -> np.ndarray:
    a = np.asarray(ag, dtype=float)
    if a.ndim != 1 or a.size < 2:
        raise ValueError(f"the ground acceleration must be a 1-D array of at least 2 samples, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"the ground acceleration has {int(np.sum(~np.isfinite(a)))} non-finite samples")
    return a


def _positive(value: float, name: str) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return v


# ---------------------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class Prediction:
    """What the regression says of a record at given covariates: its mean, the std of that mean, the
    predictive std of the record's own estimate, and the t degrees of freedom they carry."""

    mean: float
    std_mean: float
    predictive_std: float
    dof: float

    def interval(self, level: float = 0.95) -> tuple[float, float]:
        """The central predictive interval of the record's own estimate at `level`, by the t quantile."""
        if not 0.0 < level < 1.0:
            raise ValueError(f"level must be in (0, 1), got {level!r}")
        half = float(special.stdtrit(self.dof, 0.5 + level / 2.0)) * self.predictive_std
        return self.mean - half, self.mean + half

    def normal_score(self, y: float) -> float:
        """Phi^-1(F_t((y - mean) / predictive_std; dof)): y's innovation as a N(0, 1) variate, for a CUSUM
        that assumes normal increments even where the t has few degrees of freedom."""
        z = (float(y) - self.mean) / self.predictive_std
        if not math.isfinite(z):
            raise ValueError(f"the estimate {y!r} is not finite")
        # through the nearer tail's probability, which keeps its precision where F_t itself rounds to 1
        tail = float(special.stdtr(self.dof, -abs(z)))
        s = -float(special.ndtri(tail)) if tail > 0 else math.inf
        # where that tail underflows, the t's normal score is below |z| (its tails are the heavier)
        return math.copysign(min(s, abs(z)), z)


@dataclass(frozen=True, eq=False)
class Regression:
    """A random-effects meta-regression of one parameter's own estimates on covariates, as `fit` made it."""

    names: tuple[str, ...]
    centre: np.ndarray  # the covariates' mean over the records: the intercept is the mean there
    coefficients: np.ndarray  # intercept, then one slope per name (the parameter's units per covariate unit)
    covariance: np.ndarray  # of the coefficients, Knapp-Hartung scaled
    tau2: float  # the variance of a record's parameter about the regression, beyond its estimate's own (x tau_scale)
    dof: float  # of the t intervals: k - p - 1, or k less the effective coefficients under a slope prior
    records: int
    scale: float  # Knapp & Hartung's q (>= 1) that `covariance` carries
    log_likelihood: float  # maximised over tau^2 and the coefficients, without the slope prior: what BIC compares
    slope_prior_std: tuple[float | None, ...]  # one per slope; None: no prior
    spread: Mapping | None = None  # what the records' factors of tau^2 were (the caller's description); None: all 1

    @property
    def intercept(self) -> float:
        """The mean at the covariates' centre."""
        return float(self.coefficients[0])

    @property
    def slopes(self) -> dict[str, float]:
        """Each covariate's slope, by name."""
        return {n: float(b) for n, b in zip(self.names, self.coefficients[1:])}

    @property
    def bic(self) -> float:
        """Schwarz's criterion of the random-effects model (p slopes, the intercept, tau^2)."""
        return -2.0 * self.log_likelihood + (len(self.names) + 2) * math.log(self.records)

    @property
    def aic(self) -> float:
        """Akaike's criterion of the random-effects model (p slopes, the intercept, tau^2)."""
        return -2.0 * self.log_likelihood + 2.0 * (len(self.names) + 2)

    def predict(self, x: Mapping[str, float] | np.ndarray | Sequence[float] | None = None,
                variance: float = 0.0, tau_scale: float = 1.0) -> Prediction:
        """The prediction at covariates x (by name, extra names ignored; or in `names` order) of a record's
        parameter, or with `variance` > 0 of that record's own estimate of it (its own variance v); `tau_scale`:
        the record's factor of tau^2, where the fit was given the records' (fit's tau_scale)."""
        p = len(self.names)
        if isinstance(x, Mapping):
            missing = [n for n in self.names if n not in x]
            if missing:
                raise ValueError(f"covariates {missing} of the regression are not given")
            xv = np.array([float(x[n]) for n in self.names])
        else:
            xv = np.zeros(0) if x is None else np.atleast_1d(np.asarray(x, dtype=float))
            if xv.shape != (p,):
                raise ValueError(f"the regression has {p} covariates {list(self.names)}, got shape {xv.shape}")
        if not np.all(np.isfinite(xv)):
            raise ValueError(f"covariates {dict(zip(self.names, xv.tolist()))} are not all finite")
        v = float(variance)
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"the record's own variance must be >= 0 and finite, got {variance!r}")
        if not (math.isfinite(tau_scale) and tau_scale > 0):
            raise ValueError(f"the record's factor of tau^2 must be > 0 and finite, got {tau_scale!r}")
        g = np.concatenate([[1.0], xv - self.centre])
        var_mean = float(g @ self.covariance @ g)
        return Prediction(float(g @ self.coefficients), math.sqrt(var_mean),
                          math.sqrt(var_mean + self.tau2 * tau_scale + v), self.dof)

    def to_dict(self) -> dict:
        """JSON-ready (plain floats, lists and None; no NaN or inf)."""
        return {"names": list(self.names), "centre": self.centre.tolist(),
                "coefficients": self.coefficients.tolist(), "covariance": self.covariance.tolist(),
                "tau2": self.tau2, "dof": self.dof, "records": self.records, "scale": self.scale,
                "log_likelihood": self.log_likelihood, "slope_prior_std": list(self.slope_prior_std),
                "spread": None if self.spread is None else dict(self.spread)}

    @classmethod
    def from_dict(cls, data: Mapping) -> Regression:
        """The regression that to_dict wrote."""
        return cls(tuple(data["names"]), _frozen(data["centre"]), _frozen(data["coefficients"]),
                   _frozen(data["covariance"]), float(data["tau2"]), float(data["dof"]), int(data["records"]),
                   float(data["scale"]), float(data["log_likelihood"]),
                   tuple(None if s is None else float(s) for s in data["slope_prior_std"]), data.get("spread"))


def published_interval(prediction: Mapping, level: float = 0.95) -> tuple[float, float]:
    """The central predictive interval at `level` of a prediction as an estimate publishes it (value, std and dof:
    a t of that many degrees of freedom, a normal where dof is None)."""
    dof = prediction.get("dof")
    return Prediction(float(prediction["value"]), math.nan, float(prediction["std"]),
                      math.inf if dof is None else float(dof)).interval(level)


def _frozen(a) -> np.ndarray:
    out = np.array(a, dtype=float)
    out.flags.writeable = False
    return out


# ---------------------------------------------------------------------------------------------- fit
def fit(values: np.ndarray, variances: np.ndarray, covariates: np.ndarray | None = None,
        slope_prior_std: np.ndarray | float | None = None, names: Sequence[str] | None = None,
        tau_scale: np.ndarray | None = None) -> Regression:
    """The random-effects meta-regression of estimates `values` (known `variances`) on `covariates` (k x p,
    centred here on their mean; named by `names`, else x0, x1, ...), with a N(0, s^2) prior on each slope
    (`slope_prior_std`: one std for all or one per covariate; None, or inf: none); `tau_scale`, one known factor
    per record, makes the records' spread heteroscedastic: record j's random effect N(0, tau^2 s_j) (None: s_j = 1).

    tau^2 is a method-of-moments estimate, not REML: closed form (no iteration), and with p = 0 exactly the
    monitor's DerSimonian-Laird estimate. With the tau^2 = 0 weights w0 = 1 / v, the data rows' residual
    statistic Q = sum w0 r^2 of the (ridge) fit has E Q = (k - edf0) + tau^2 sum_ij v_i P_ij^2, P = W0 (I - H),
    H the hat matrix, edf0 its trace (exact where the slopes follow their prior): without a prior that is
    (k - p - 1) + tau^2 tr(W - W X (X^T W X)^-1 X^T W), so tau^2 = max(0, (Q - (k - edf0)) / sum v P^2)
    (sum_ij v_i P_ij^2 s_j with the records' factors s)).
    The covariance is Knapp-Hartung's, q (X^T W X + prior)^-1 with q = max(1, sum w r^2 / dof), dof = k - edf
    (k - p - 1 without a prior): truncated at 1 so that the interval is never narrower than the model's own,
    which the untruncated q makes it wherever the records scatter less than expected by chance (Knapp &
    Hartung 2003; Roever, Knapp & Friede 2015). The price is a little conservatism with few records: the
    slope's 95 % interval covered in 96.8 % of replicates of 8 records (94.8 % untruncated), 95.5 % of 20."""
    y, v = _evidence(values, variances)
    k = y.size
    x = _covariates(covariates, k)
    spread = _tau_scale(tau_scale, k)
    p = x.shape[1]
    names = tuple(f"x{i}" for i in range(p)) if names is None else tuple(str(n) for n in names)
    if len(names) != p or len(set(names)) != p:
        raise ValueError(f"names {list(names)} must be {p} distinct names, one per covariate column")
    prior = _prior(slope_prior_std, p)
    centre = x.mean(axis=0)
    design = np.column_stack([np.ones(k), x - centre])
    ridge = np.concatenate([[0.0], [0.0 if s is None else 1.0 / s ** 2 for s in prior]])
    _check_design(design, ridge, names)
    if p and np.all(ridge[1:] == 0) and k < p + 2:
        raise ValueError(f"{k} records cannot determine {p} slopes, an intercept and tau^2 without a slope prior")

    # tau^2 by moments: the statistic Q of the tau^2 = 0 fit about its expectation
    w0 = 1.0 / v
    hat = _hat(design, w0, ridge)
    r0 = y - hat @ y
    proj = w0[:, None] * (np.eye(k) - hat)  # W0 (I - H): symmetric
    factor = float(np.sum(v[:, None] * proj ** 2 * spread[None, :]))
    excess = float(np.sum(w0 * r0 ** 2)) - (k - float(np.trace(hat)))
    tau2 = max(0.0, excess / factor) if factor > 0 else 0.0

    w = 1.0 / (v + tau2 * spread)
    inverse = np.linalg.inv((design.T * w) @ design + np.diag(ridge))
    coef = inverse @ (design.T @ (w * y))
    # the hat matrix's trace, tr((X^T W X + R)^-1 X^T W X) = p + 1 - tr((X^T W X + R)^-1 R): no k x k matrix
    dof = k - (p + 1 - float(np.sum(np.diag(inverse) * ridge)))
    if not dof > 1e-9:
        raise ValueError(f"{k} records leave no degree of freedom for {p} covariates")
    residual = y - design @ coef
    scale = max(1.0, float(np.sum(w * residual ** 2)) / dof)
    return Regression(names, _frozen(centre), _frozen(coef), _frozen(scale * (inverse + inverse.T) / 2), tau2,
                      dof, k, scale, _profile_loglik(y, v, design, tau2 * dof / k, spread)[0], prior)


def _hat(design: np.ndarray, w: np.ndarray, ridge: np.ndarray) -> np.ndarray:
    """The hat matrix X (X^T W X + R)^-1 X^T W of the data rows."""
    return design @ np.linalg.solve((design.T * w) @ design + np.diag(ridge), design.T * w)


def _check_design(design: np.ndarray, ridge: np.ndarray, names: tuple[str, ...]) -> None:
    # only the slopes without a prior can make the normal matrix singular (a prior is a ridge on its slope)
    free = [i for i in range(1, design.shape[1]) if ridge[i] == 0]
    if not free:
        return
    cols = design[:, free]
    spread = np.sqrt(np.mean(cols ** 2, axis=0))
    flat = [names[i - 1] for i, s in zip(free, spread) if not s > 0]
    if flat:
        raise ValueError(f"covariates {flat} do not vary across the records (and have no slope prior)")
    z = cols / spread
    if len(free) > 1 and np.linalg.cond(z.T @ z) > SINGULAR:
        raise ValueError(f"covariates {[names[i - 1] for i in free]} are collinear (and have no slope prior)")


def _profile_loglik(y: np.ndarray, v: np.ndarray, design: np.ndarray, start: float = 0.0,
                    spread: np.ndarray | None = None) -> tuple[float, float]:
    """The random-effects model's log-likelihood maximised over tau^2 >= 0 and the coefficients (no prior),
    and that tau^2: Newton's method on tau^2 (Fisher scoring where the curvature is not negative) with step
    halving, from `start`: three or four steps from a start near it. `spread`: each record's factor of tau^2."""
    k = y.size
    constant = k * math.log(2 * math.pi)
    s = np.ones(k) if spread is None else spread

    def evaluate(t: float) -> tuple[float, float, float]:
        w = 1.0 / (v + t * s)
        u = s * w  # each record's derivative of its variance in tau^2, over that variance
        xw = design.T * w
        normal = xw @ design
        try:
            inverse = np.linalg.inv(normal)
        except np.linalg.LinAlgError:
            # a rank-deficient design (a constant covariate, allowed under a prior) adds nothing to the fit
            inverse = np.linalg.pinv(normal, hermitian=True)
        r = y - design @ (inverse @ (xw @ y))
        wr2 = w * r * r
        value = -0.5 * (constant - float(np.log(w).sum()) + float(wr2.sum()))
        # the derivatives in tau^2 of the likelihood with the coefficients at their optimum (the envelope
        # theorem for the first; the second adds how the optimum moves with tau^2)
        fisher = 0.5 * float(u @ u)
        score = 0.5 * float(u @ wr2) - 0.5 * float(u.sum())
        g = xw @ (u * r)
        curvature = fisher - float(u @ (u * wr2)) + float(g @ inverse @ g)
        return value, score, curvature if curvature < 0 else -fisher

    t = max(0.0, float(start))
    value, score, curvature = evaluate(t)
    for _ in range(100):
        new = max(0.0, t - score / curvature)
        while True:
            trial = evaluate(new)
            if trial[0] >= value - 1e-12 or abs(new - t) <= 1e-14 * (1 + t):
                break
            new = t + (new - t) / 2
        # Newton: the step just taken leaves an error of the order of its square, and the likelihood, flat at
        # its maximum, one of the order of that error's square
        done = abs(new - t) <= 1e-3 * (1.0 + t)
        t, (value, score, curvature) = new, trial
        if done:
            break
    return value, t


def dersimonian_laird(y: np.ndarray, v: np.ndarray) -> tuple[float, float]:
    """Cochran's Q of estimates y with known variances v about their weighted mean, less its expectation k - 1
    without variability, and the factor of a variance tau^2 in E Q, sum w - sum w^2 / sum w (DerSimonian & Laird
    1986), w = 1 / v: the moment estimate of tau^2 with no covariate is their ratio (the monitor's variability)."""
    w = 1.0 / v
    mean = float(np.sum(w * y) / np.sum(w))
    return float(np.sum(w * (y - mean) ** 2)) - (y.size - 1), float(np.sum(w) - np.sum(w ** 2) / np.sum(w))


def _evidence(values: np.ndarray, variances: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    y, v = np.asarray(values, dtype=float), np.asarray(variances, dtype=float)
    if y.ndim != 1 or v.ndim != 1:
        raise ValueError(f"values and variances must be 1-D, got shapes {y.shape} and {v.shape}")
    if y.size != v.size:
        raise ValueError(f"values and variances differ in length: {y.size} values, {v.size} variances")
    if y.size < 2:
        raise ValueError(f"at least 2 records are needed to tell their variability, got {y.size}")
    if not np.all(np.isfinite(y)):
        raise ValueError(f"values at rows {np.flatnonzero(~np.isfinite(y)).tolist()} are not finite")
    if not np.all(np.isfinite(v) & (v > 0)):
        raise ValueError(f"variances at rows {np.flatnonzero(~(np.isfinite(v) & (v > 0))).tolist()} are not "
                         "positive and finite")
    return y, v


def _tau_scale(tau_scale: np.ndarray | None, k: int) -> np.ndarray:
    """The records' factors of tau^2 as an array, checked: k positive finite numbers (None: all 1)."""
    if tau_scale is None:
        return np.ones(k)
    s = np.asarray(tau_scale, dtype=float)
    if s.shape != (k,):
        raise ValueError(f"tau_scale has shape {s.shape}, not one factor for each of the {k} records")
    bad = np.flatnonzero(~(np.isfinite(s) & (s > 0)))
    if bad.size:
        raise ValueError(f"tau_scale at rows {bad.tolist()} is not a positive finite number")
    return s


def _covariates(covariates: np.ndarray | None, k: int) -> np.ndarray:
    if covariates is None:
        return np.zeros((k, 0))
    x = np.asarray(covariates, dtype=float)
    if x.ndim == 1:
        x = x[:, None]  # one covariate
    if x.ndim != 2 or x.shape[0] != k:
        raise ValueError(f"covariates must be {k} rows (one per record) by p columns, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        rows, cols = np.nonzero(~np.isfinite(x))
        raise ValueError(f"covariates are not finite at (row, column) {list(zip(rows.tolist(), cols.tolist()))}")
    return x


def _prior(slope_prior_std: np.ndarray | float | None, p: int) -> tuple[float | None, ...]:
    if slope_prior_std is None:
        return (None,) * p
    s = np.broadcast_to(np.asarray(slope_prior_std, dtype=float), (p,)) if np.ndim(slope_prior_std) == 0 \
        else np.asarray(slope_prior_std, dtype=float)
    if s.shape != (p,):
        raise ValueError(f"slope_prior_std must be one std or {p} (one per covariate), got shape {s.shape}")
    if np.any(np.isnan(s) | (s <= 0)):
        raise ValueError(f"slope prior stds must be positive (inf: no prior), got {s.tolist()}")
    return tuple(None if math.isinf(x) else float(x) for x in s)


# ---------------------------------------------------------------------------------------------- selection
def select(values: np.ndarray, variances: np.ndarray, candidates: Mapping[str, np.ndarray],
           slope_prior_std: Mapping[str, float] | np.ndarray | float | None = None, criterion: str = "ebic",
           margin: float = SELECT_MARGIN) -> Regression:
    """The regression on the candidate covariates that forward selection keeps, fitted with their priors
    (a Mapping by name, one std for all, or one per candidate in order; None or inf: none).

    The criterion is that of the random-effects model's likelihood maximised over tau^2 (profiled, by ML) and
    the coefficients: "ebic", the extended BIC of Chen & Chen (2008, gamma = 1), BIC plus 2 ln C(m, p) for p
    of the m candidates, whose false selections do not grow with the candidates as plain "bic"'s do; or
    "bic", "aic". The slope prior plays no part in the choice, only in the fit returned. A covariate enters
    where it lowers the criterion most, by at least `margin`, and only while the records number at least
    RECORDS_PER_COEFFICIENT per coefficient (k >= 5 (p + 1) for p covariates). Deterministic: ties go to the
    candidate first in `candidates`; a candidate constant over the records is never taken. Cost: one
    likelihood profile (three or four Newton steps) per candidate and step: about a millisecond for 20 records
    and two candidates."""
    if criterion not in ("bic", "ebic", "aic"):
        raise ValueError(f"criterion must be 'bic', 'ebic' or 'aic', got {criterion!r}")
    y, v = _evidence(values, variances)
    k = y.size
    names = [str(n) for n in candidates]
    columns = {}
    for n in names:
        c = np.asarray(candidates[n], dtype=float)
        if c.shape != (k,):
            raise ValueError(f"candidate {n!r} must have one value per record ({k}), got shape {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError(f"candidate {n!r} is not finite at rows {np.flatnonzero(~np.isfinite(c)).tolist()}")
        columns[n] = c
    if isinstance(slope_prior_std, Mapping):
        missing = [n for n in names if n not in slope_prior_std]
        if missing:
            raise ValueError(f"slope_prior_std gives no std for candidates {missing}")
        priors = {n: math.inf if slope_prior_std[n] is None else float(slope_prior_std[n]) for n in names}
    else:
        std = _prior(slope_prior_std, len(names))
        priors = {n: math.inf if s is None else s for n, s in zip(names, std)}

    varying = [n for n in names if np.ptp(columns[n]) > 0]

    def score(chosen: list[str], start: float) -> tuple[float, float]:
        design = np.column_stack([np.ones(k)] + [columns[n] - columns[n].mean() for n in chosen])
        loglik, tau2 = _profile_loglik(y, v, design, start)
        p = len(chosen)
        if criterion == "aic":
            return -2.0 * loglik + 2.0 * (p + 2), tau2
        value = -2.0 * loglik + math.log(k) * (p + 2)
        # the extended BIC's charge for the number of models of p covariates among the candidates
        return (value + 2.0 * math.log(math.comb(len(varying), p)) if criterion == "ebic" else value), tau2

    chosen: list[str] = []
    # Newton starts from the moment estimate times dof / k, then from the last model's ML estimate
    excess, factor = dersimonian_laird(y, v)
    # factor is 0 where one record's weight swamps the others' to round-off: no spread to start from
    best, start = score(chosen, max(0.0, excess / factor) * (k - 1) / k if factor > 0 else 0.0)
    while k >= RECORDS_PER_COEFFICIENT * (len(chosen) + 2):
        trials = [(score(chosen + [n], start), i, n) for i, n in enumerate(varying) if n not in chosen]
        if not trials:
            break
        (value, tau2), _, name = min(trials, key=lambda trial: (trial[0][0], trial[1]))  # ties: the first
        if value > best - margin:
            break
        chosen.append(name)
        best, start = value, tau2
    x = np.column_stack([columns[n] for n in chosen]) if chosen else None
    return fit(y, v, x, np.array([priors[n] for n in chosen]) if chosen else None, names=chosen)

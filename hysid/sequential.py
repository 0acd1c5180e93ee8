"""Records of one structure folded one at a time: the posterior after a record, inflated by a forgetting
term, is the prior of the next; a one-sided CUSUM of the stiffness innovations finds a softening story.

Under no change, and for a model linear in its parameters, the shift of the posterior mean that a
record causes, delta = mean_after - mean_before, is Gaussian with covariance P_before - P_after (the
Kalman filter's identity K S K^T = P - P'); u_j = delta_j / sqrt((P_before - P_after)_jj) is then a
standard normal innovation per parameter. A persistent loss of stiffness makes u negative, record
after record; Page's (1954) CUSUM S = max(0, S - u - kappa) raises an alarm when S exceeds h, with h
set from the false-alarm rate asked for (Siegmund's approximation of the in-control run length).

Model error. Where the model does not describe the data exactly, the parameters that fit a record best
depend on its excitation: record j's parameters are theta_j = mu + eta_j, eta_j ~ N(0, T) (hierarchical
model updating: Behmanesh, Moaveni, Lombaert & Papadimitriou 2015, Mech. Syst. Signal Process. 64-65).
The posterior kept is that of mu. Each such record is also fitted alone against the structure's initial
prior (a few iterations from the block's estimate): its own estimate and variance of each parameter it
determines are the evidence of T, T_j = tau^2 c_j with tau^2 one DerSimonian-Laird moment estimate per
parameter kind; a fit's information about mu is the fit's deflated by T (its observation of mu has
variance C + T/records), and a record's innovation is its own estimate's distance from the posterior's
prediction, in units of the predictive std. With T = 0 (every record's residual white: data the model
describes) the posterior and the test are the fits', as without the hierarchy.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from hysid import screening
from hysid.building import Building
from hysid.noise import DEFAULT_NOISE_MODEL
from hysid.options import Options
from hysid.problem import DEFAULT_PRIOR, Prior, Problem, parse_prior
from hysid.records import GroundMotion
from hysid.result import IdentificationResult, Status
from hysid.sensitivity import ResponseModel
from hysid.simulator import Simulator

if TYPE_CHECKING:
    from hysid.covariates import Prediction, Regression
    from hysid.profile import Memory


def identify(problem: Problem, options: Options | None = None, model: ResponseModel | None = None,
             start: np.ndarray | None = None) -> IdentificationResult:
    """hysid.identification.identify, imported when a record is first fitted: the service's main process reads
    settings and posteriors from here and never fits (a module attribute, so a test can replace it)."""
    from hysid.identification import identify as fit
    return fit(problem, options, model, start)


#: the CUSUM's reference value: tuned to detect a shift of 2 kappa = 2.5 standard deviations per record
CUSUM_KAPPA = 1.25
#: a record must carry at least this share of a parameter's prior variance for its innovation to be tested
MIN_GAIN = 1e-3
#: records fitted together before their information is summarized as a Gaussian: one record's posterior
#: of a weakly determined Bouc-Wen parameter can be far from Gaussian (a narrow peak and a long tail),
#: that of a few stacked records much less so (docs/performance.md, the sequential study)
BLOCK = 4
#: the record-to-record variability is estimated from the evidence of the latest this many records
EVIDENCE = 30
#: the record-to-record variability is learnt from the evidence of all but the latest this many records (the
#: record being tested among them): a change must show in the change test before it can pass for variability
LAG = 4
#: a parameter's own estimate of its variability counts as its records against this many of its kind's pooled one
SHRINK = 4
#: where the model does not describe the data, a parameter's change test waits for this many records of
#: evidence, so that its variability is learnt from at least three records
LEARN = LAG + 3
#: a record whose own estimate of a parameter lies further than this from the posterior's prediction (in
#: predictive std, over the parameters it determines) is not fitted with its block: a change is suspected
CONSISTENT_Z = 8.0
#: a block's records whose own estimates disagree with one another beyond their variances and the record-to-record
#: variability at this p-value (block_consistency) do not share one parameter set: under model error, records of
#: different amplitude stacked in one fit trade the parameters only some of them inform (a weak record's k against a
#: strong one's Bouc-Wen values): once the variability is learnt, the record is fitted alone against the posterior
BLOCK_P = 1e-3
#: a direction of a record's own estimate (its correlation matrix's eigenvalue relative to the largest) below this
#: carries no weight in block_consistency and counts no dof
RANK_FLOOR = 1e-8
#: a parameter whose data share in a record's fit alone is at most this, the record does not inform (hysid.sequential.
#: jeffrey: a weak record's 0.00 of the isolator's Bouc-Wen parameters; a strong record's fit moves beta 11 prior std
#: at a share of 0.05, which the 0.5 of a determined parameter would leave out)
INFORMS = 0.01
#: eigenvalues of a covariance's correlation matrix are kept at or above this (it stays positive definite)
SPD_FLOOR = 1e-10
#: white records' own estimates of a watched parameter that disagree beyond their variances at this p-value (Cochran's
#: Q over the in-control records, at least HETEROGENEITY_RECORDS of them) end the white regime: the model fits each
#: record to its noise but no one parameter set fits them all (a stiffness that moves with the shaking)
HETEROGENEITY_P = 1e-4
HETEROGENEITY_RECORDS = 6
#: the amplitude guard tests a parameter by the regression of its records on their amplitude once it leaves this many
#: degrees of freedom (three records give about one; a t of fewer has no finite mean, and of at most 2 no finite
#: variance: the published std is then the t's scale, its interval the t's); before, by mu widened by the slope prior
PREDICTION_DOF = 1.0
#: the covariates computed from every record's input (hysid.covariates.input_covariates): a data box may not send them
INPUT_COVARIATES = ("log_pga", "log_sa")
#: the prior std of a parameter's slope on an input-side covariate (the log of an amplitude): this share of the
#: parameter's value per unit (an e-fold of amplitude). Measured structures soften by tens of % from weak to strong
#: shaking (Painter Street's deck: k about 20 % lower per e-fold of PGA); with 2 % the prior held five events' slope
#: at zero (leave-one-event-out: bench/real_records.py --loo)
SLOPE_PRIOR_LOG = 0.1
#: on a covariate the data box sends (on the box's own scale): this share of the parameter's value per std of the
#: covariate over the records
SLOPE_PRIOR = 0.1
#: the amplitude guard's record-to-record variance about its regression grows as PGA to this power (relative to the
#: records' geometric mean): a structure's softening differs between records of one amplitude (their frequency
#: content, their duration) in proportion to its size, which grows with the amplitude. 1 lies between a constant
#: spread (0) and one proportional to the amplitude (2); on bench/amplitude.py's structure, whose records' own
#: stiffnesses scatter about 3 times as much at 0.3-0.5 g as at 0.05-0.1 g, 0, 1, 1.5 and 2 gave 7, 4, 3 and 3 false
#: alarms in 600 records, on Painter Street's five predicted events widths of 953, 793 and (2) 756 with 5, 5, 4 inside
TAU_PGA_POWER = 1.0


def siegmund_arl(kappa: float, h: float, shift: float = 0.0) -> float:
    """Average run length of a one-sided CUSUM of N(shift, 1) increments (Siegmund 1985's approximation)."""
    delta = shift - kappa
    b = h + 1.166
    if abs(delta) < 1e-9:
        return b * b
    return (math.exp(-2 * delta * b) + 2 * delta * b - 1) / (2 * delta * delta)


def cusum_threshold(rate: float, monitored: int, kappa: float = CUSUM_KAPPA) -> float:
    """The alarm threshold h that makes false alarms (over `monitored` parameters) at most `rate` per record."""
    if not 0 < rate < 1:
        raise ValueError(f"a false-alarm rate must lie in (0, 1), got {rate}")
    target = max(monitored, 1) / rate  # in-control run length each parameter's CUSUM needs
    lo, hi = 0.0, 50.0
    for _ in range(100):  # the run length grows monotonically with h
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if siegmund_arl(kappa, mid) < target else (lo, mid)
    return hi


@dataclass(frozen=True)
class MonitorSettings:
    """How a structure is followed record by record: one object for `update`, `Monitor` and the service's
    structure config.

    `prior`: the structure's initial prior, anything hysid.problem.parse_prior takes (centred on the
    building's values); `forgetting`: relative std of a random walk per record of every parameter;
    `alert_rate`: false alarms per record of the change test, over the monitored parameters; `block`:
    records fitted together; `noise_model` and `input` as in Options; `bounds` and `noise` (given noise
    levels) as in Problem.create; `monitor`: the parameter kinds whose losses are watched; `variability`:
    estimate the record-to-record variability where the model does not describe the data; `covariates`: regress
    the records' own estimates on their covariates where the evidence asks for it (theta_j = mu + B x_j + eta_j);
    `amplitude_guard`: test each record's own estimates against the regression of the records before it on
    their amplitude (amplitude_predictions: a strong record's softer stiffness is not taken for a loss while the
    records do not know the slope; off: the stacked fits' Kalman shifts against mu, as before: docs/method.md);
    `options`: the rest of the identification's options (its noise_model and input are these settings').
    """

    prior: object = DEFAULT_PRIOR
    forgetting: float = 0.001
    alert_rate: float = 0.001
    block: int = BLOCK
    noise_model: str = DEFAULT_NOISE_MODEL
    input: str | None = "cubic"
    bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    noise: Mapping[str, float] = field(default_factory=dict)
    monitor: tuple[str, ...] = ("k",)
    variability: bool = True
    covariates: bool = True
    amplitude_guard: bool = True
    options: Options = field(default_factory=Options)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.forgetting) and self.forgetting >= 0):
            raise ValueError(f"forgetting must be a number >= 0, got {self.forgetting}")
        if not 0 < self.alert_rate < 1:
            raise ValueError(f"alert_rate must lie in (0, 1), got {self.alert_rate}")
        if not (isinstance(self.block, int) and self.block >= 1):
            raise ValueError(f"block must be an integer >= 1, got {self.block!r}")
        self.fit_options()  # checks noise_model and input

    def fit_options(self) -> Options:
        """The identification's options: `options` with these settings' noise model and input."""
        return replace(self.options, noise_model=self.noise_model, input=self.input)

    def initial_prior(self, building: Building, names: list[str]) -> Prior | None:
        """The structure's prior before any record: centred on the building's values."""
        return parse_prior(self.prior, names, np.array([building.parameters()[n] for n in names]))

    def threshold(self, names: list[str]) -> float:
        """The CUSUM's alarm threshold for the monitored parameters among `names`."""
        return cusum_threshold(self.alert_rate, sum(n.split("[")[0] in self.monitor for n in names))


@dataclass(frozen=True)
class Observation:
    """One record of a structure: its id, the ground motion, the measured channels at its samples, and the
    covariates its data box sent with it (temperature and the like: name -> value, on the box's own scale)."""

    record_id: str
    record: GroundMotion
    measured: Mapping[str, np.ndarray]
    covariates: Mapping[str, float] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------- state
@dataclass(frozen=True)
class EvidenceRow:
    """One record's own estimate of one parameter and its variance: the evidence of the record-to-record
    variability, with what the record's residual was and the record's covariates."""

    record: str
    value: float
    variance: float
    white: bool  # the record's residual was white: the model describes the record
    free: bool  # its residual was independent of the input (white, or coloured noise)
    covariates: Mapping[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready (the service stores posteriors as JSON)."""
        return {"record": self.record, "value": self.value, "variance": self.variance, "white": self.white,
                "free": self.free, "covariates": dict(self.covariates)}

    @classmethod
    def of(cls, data: EvidenceRow | Mapping | Sequence) -> EvidenceRow:
        """A row from to_dict, or from the list [record, value, variance, white(, free)] that posteriors stored
        before this type (a row without `free` was white or not, and independent of the input when white)."""
        if isinstance(data, EvidenceRow):
            return data
        if isinstance(data, Mapping):
            return cls(str(data["record"]), float(data["value"]), float(data["variance"]), bool(data["white"]),
                       bool(data["free"]), {k: float(v) for k, v in (data.get("covariates") or {}).items()})
        white = bool(data[3])
        return cls(str(data[0]), float(data[1]), float(data[2]), white, bool(data[4]) if len(data) > 4 else white)


@dataclass
class CusumState:
    """One watched parameter's CUSUM: the statistic S, and while a run is under way (S > 0) the record it began
    with and the parameter's value and std then (an alarm's "before")."""

    S: float = 0.0
    since: str | None = None
    before: float | None = None
    before_std: float | None = None

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {"S": self.S, "since": self.since, "before": self.before, "before_std": self.before_std}

    @classmethod
    def of(cls, data: CusumState | Mapping) -> CusumState:
        """A state from to_dict (or a copy of one)."""
        if isinstance(data, CusumState):
            return replace(data)
        return cls(float(data.get("S", 0.0)), data.get("since"), data.get("before"), data.get("before_std"))


# ---------------------------------------------------------------------------------------------- Gaussians
def spd(cov: np.ndarray) -> np.ndarray:
    """The covariance made symmetric positive definite: its correlation matrix's eigenvalues raised to at least
    SPD_FLOOR (a Laplace covariance of nearly undetermined directions can lose definiteness to round-off)."""
    cov = (cov + cov.T) / 2
    d = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    corr = cov / np.outer(d, d)
    w, V = np.linalg.eigh(corr)
    if w.min() >= SPD_FLOOR:
        return cov
    corr = (V * np.maximum(w, SPD_FLOOR)) @ V.T
    return ((corr + corr.T) / 2) * np.outer(d, d)


def deflated(result_mean: np.ndarray, result_cov: np.ndarray, prior: Prior, variability: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """The posterior of mu from a fit (result_mean, result_cov with `prior`) whose observation of each parameter
    carries the record-to-record variance `variability` on top of its own.

    Parameter by parameter, the fit is the Kalman update of the prior N(m0, P0) by an observation of variance
    C: m1 = m0 + g (y - m0), P1 = P0 - G with G = g P0. With C + D in place of C the shift and the gain
    shrink by f = 1 / (1 + D G / P0^2): m' = m0 + f (m1 - m0), P' = P0 - f G; the correlations stay the
    fit's (the record-to-record variability is estimated per parameter, not as a covariance; added to the
    whole covariance as a diagonal it would let a shear building's tightly coupled stiffness and isolator
    parameters re-balance against the prior, moving the stiffnesses away from every record's estimate).
    D = 0 gives the fit back.
    """
    mean, std = result_mean.copy(), np.sqrt(np.diag(result_cov))
    var0 = np.diag(prior.cov)
    for j, d in enumerate(variability):
        gain = var0[j] - std[j] ** 2
        if d > 0 and math.isfinite(var0[j]) and gain > 0:
            f = 1.0 / (1.0 + d * gain / var0[j] ** 2)
            mean[j] = prior.mean[j] + f * (result_mean[j] - prior.mean[j])
            std[j] = math.sqrt(var0[j] - f * gain)
    d0 = np.sqrt(np.diag(result_cov))
    corr = result_cov / np.outer(d0, d0)
    return mean, spd(corr * np.outer(std, std))


def bounded_step(start: np.ndarray, step: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """A step from values within bounds, each component that would cross its bound taken 0.9 of the way to it (a
    damper's lower bound 0 and a stiffness's are exclusive; n's lower bound 1 is no building below it)."""
    room = np.where(step < 0, lower - start, upper - start)
    return np.where(np.abs(step) > np.abs(room), 0.9 * room, step)


def jeffrey(before_mean: np.ndarray, before_cov: np.ndarray, mean: np.ndarray, cov: np.ndarray,
            informed: Sequence[int], bounds: tuple[np.ndarray, np.ndarray] | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
    """The posterior when a record informs only the parameters `informed` (indices): their joint marginal from the
    fit (`mean`, `cov`), the others following it through the posterior before the record (Jeffrey's rule: the
    conditional of the rest given the informed ones stays the one before).

    Under model error a stacked fit's parameters that a record does not inform still move: its misfit is traded
    against them (a weak record's against the isolator's Bouc-Wen parameters, which only a strong one informs: gamma
    1.7 std). What the record says of them is what the correlations carry of its informed parameters' change, and no
    more. Where that step would take one of the rest out of `bounds` (lower, upper), it goes 0.9 of the way to its
    bound (a damper's lower bound 0 is exclusive)."""
    n = before_mean.size
    d = np.asarray(informed, int)
    u = np.setdiff1d(np.arange(n), d)
    if u.size == 0:
        return mean, cov
    new_mean, new_cov = before_mean.copy(), np.zeros((n, n))
    q = cov[np.ix_(d, d)]
    if d.size:
        s = np.sqrt(np.diag(before_cov)[d])
        # the regression of the rest on the informed, solved in correlation (stiffnesses and exponents differ 1e12)
        gain = np.linalg.solve(before_cov[np.ix_(d, d)] / np.outer(s, s), before_cov[np.ix_(d, u)] / s[:, None]).T / s
        new_mean[d] = mean[d]
        step = gain @ (mean[d] - before_mean[d])
        if bounds is not None:
            step = bounded_step(before_mean[u], step, bounds[0][u], bounds[1][u])
        new_mean[u] = before_mean[u] + step
        new_cov[np.ix_(d, d)] = q
        new_cov[np.ix_(u, d)] = gain @ q
        new_cov[np.ix_(d, u)] = (gain @ q).T
        new_cov[np.ix_(u, u)] = before_cov[np.ix_(u, u)] - gain @ before_cov[np.ix_(d, u)] + gain @ q @ gain.T
    else:
        new_cov = before_cov.copy()
    return new_mean, spd((new_cov + new_cov.T) / 2)


# ---------------------------------------------------------------------------------------------- posterior
@dataclass
class Posterior:
    """A structure's state of knowledge: mean and covariance of the identified parameters (of mu, their value
    across records) after every record so far, the records folded in, the base (the posterior before the
    current block of records, which are fitted again, stacked, with each new one), the block's latest fit,
    the change statistics, and the evidence of the record-to-record variability."""

    names: list[str]
    mean: np.ndarray
    cov: np.ndarray
    records: list[str] = field(default_factory=list)
    cusum: dict[str, CusumState] = field(default_factory=dict)  # per watched parameter, see fold
    reopen: list[str] = field(default_factory=list)  # parameters that changed: the next base forgets them
    base_mean: np.ndarray | None = None  # None: the structure's initial prior
    base_cov: np.ndarray | None = None
    block: list[str] = field(default_factory=list)  # records since the base, fitted with the next one
    fit_mean: np.ndarray | None = None  # the block's latest stacked fit (None: the same as mean, cov)
    fit_cov: np.ndarray | None = None
    evidence: dict[str, list[EvidenceRow]] = field(default_factory=dict)  # name -> its records' own estimates
    variability: dict[str, float] = field(default_factory=dict)  # name -> T, the record-to-record variance
    dropped: dict[str, list[str]] = field(default_factory=dict)  # record -> channels left out of its fits
    faulty: dict[str, dict] = field(default_factory=dict)  # channel -> {"since": record, "fault": kind}: left out
    channels: list[str] | None = None  # the channels the latest folded record was fitted with
    # a structure given by its masses alone: the record its model was drawn from and that model, {"record",
    # "building"} (Building.to_dict: the start of every record's fit, the values of what is not identified)
    start: dict | None = None
    # parameter -> its latest profile's refits and outcome, with the records of that fit (hysid.profile.Memory): the
    # starts of the next fit's profile, and its outcome while the block's next fit stacks one record more
    profiles: dict[str, dict] = field(default_factory=dict)
    # parameter -> the regression of its records' own estimates on their covariates (hysid.covariates.Regression
    # .to_dict), where the evidence asks for one: what the latest record's prediction rested on
    regressions: dict[str, dict] = field(default_factory=dict)
    # where white records disagreed beyond their noise (heterogeneity_found): the record, the parameter, Cochran's Q,
    # its dof and p-value; from then on model error is the rule (None: not found)
    heterogeneous: dict | None = None
    # record -> its own estimate, jointly, of the parameters it determines ({"names", "mean", "cov"}; model error: the
    # record alone against the initial prior), for the records of the block that have one: block_consistency's rows
    block_own: dict[str, dict] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.mean = np.asarray(self.mean, float)
        self.cov = np.asarray(self.cov, float)
        self.cusum = {k: CusumState.of(v) for k, v in self.cusum.items()}
        self.evidence = {k: [EvidenceRow.of(r) for r in rows] for k, rows in self.evidence.items()}
        for name in ("base_mean", "base_cov", "fit_mean", "fit_cov"):
            if getattr(self, name) is not None:
                setattr(self, name, np.asarray(getattr(self, name), float))

    @property
    def std(self) -> np.ndarray:
        """Posterior standard deviations."""
        return np.sqrt(np.diag(self.cov))

    def variability_vector(self) -> np.ndarray:
        """T of every parameter, in the order of names (0 where none is estimated)."""
        return np.array([self.variability.get(n, 0.0) for n in self.names])

    def to_dict(self) -> dict:
        """JSON-ready (for the service's database)."""
        def arr(a):
            return None if a is None else a.tolist()
        return {"names": self.names, "mean": self.mean.tolist(), "cov": self.cov.tolist(), "records": self.records,
                "cusum": {k: v.to_dict() for k, v in self.cusum.items()}, "reopen": self.reopen, "block": self.block,
                "base_mean": arr(self.base_mean), "base_cov": arr(self.base_cov), "fit_mean": arr(self.fit_mean),
                "fit_cov": arr(self.fit_cov),
                "evidence": {k: [r.to_dict() for r in v] for k, v in self.evidence.items()},
                "variability": self.variability, "dropped": self.dropped, "faulty": self.faulty,
                "channels": self.channels, "start": self.start, "profiles": self.profiles,
                "regressions": self.regressions, "heterogeneous": self.heterogeneous, "block_own": self.block_own}

    @classmethod
    def from_dict(cls, data: dict) -> Posterior:
        """Back from to_dict (posteriors stored before the variability fields load with none)."""
        def arr(key):
            return None if data.get(key) is None else np.array(data[key], float)
        return cls(list(data["names"]), np.array(data["mean"], float), np.array(data["cov"], float),
                   list(data.get("records", [])), dict(data.get("cusum", {})), list(data.get("reopen", [])),
                   arr("base_mean"), arr("base_cov"), list(data.get("block", [])), arr("fit_mean"), arr("fit_cov"),
                   {k: list(v) for k, v in data.get("evidence", {}).items()},
                   dict(data.get("variability", {})), {k: list(v) for k, v in data.get("dropped", {}).items()},
                   {k: dict(v) for k, v in data.get("faulty", {}).items()}, data.get("channels"), data.get("start"),
                   {k: dict(v) for k, v in (data.get("profiles") or {}).items()},
                   {k: dict(v) for k, v in (data.get("regressions") or {}).items()}, data.get("heterogeneous"),
                   {k: dict(v) for k, v in (data.get("block_own") or {}).items()})

    def prior(self, forgetting: float = 0.0, cap: Prior | None = None) -> Prior:
        """The prior of the next record on its own: this posterior with each variance raised by
        (forgetting x |mean|)^2 (a random walk of relative std `forgetting` per record, so that real change
        can be followed), no variance above the `cap` prior's (the information the structure started with).
        It is what each record's innovation is measured against."""
        return _inflated(self.names, self.mean, self.cov, forgetting, 1, cap, [])

    def base_prior(self, forgetting: float, cap: Prior, records: int) -> Prior:
        """The prior of the next fit (the block's records and the new one, `records` in all): the base raised
        by the random walk of `records` records, capped by the initial prior `cap`. Parameters in `reopen` (an
        alarm was raised on them) take the cap's variance, uncorrelated: the next record sets them afresh."""
        if self.base_mean is None:
            return cap
        return _inflated(self.names, self.base_mean, self.base_cov, forgetting, records, cap, self.reopen)

    def predictive_std(self) -> dict[str, float]:
        """The std of the next record's own estimate of each parameter about the posterior mean: the posterior's,
        the record-to-record variability and a record's own (the evidence's median), combined."""
        out = {}
        for j, n in enumerate(self.names):
            own = [e.variance for e in self.evidence.get(n, [])]
            out[n] = float(math.sqrt(self.cov[j, j] + self.variability.get(n, 0.0) + (float(np.median(own)) if own
                                                                                       else 0.0)))
        return out


def _inflated(names: list[str], mean: np.ndarray, cov: np.ndarray, forgetting: float, records: int,
              cap: Prior | None, reopen: list[str]) -> Prior:
    if not (math.isfinite(forgetting) and forgetting >= 0):
        raise ValueError(f"forgetting must be a number >= 0, got {forgetting}")
    cov = cov + np.diag(records * (forgetting * np.abs(mean)) ** 2)
    if cap is not None and reopen:
        j = [names.index(n) for n in reopen]
        keep = np.diag(cov)[j].copy()
        cov[j, :] = 0.0
        cov[:, j] = 0.0
        cov[j, j] = np.maximum(np.diag(cap.cov)[j], keep)
    if cap is not None:
        limit = np.diag(cap.cov)
        var = np.diag(cov)
        shrink = np.sqrt(np.where(var > limit, limit / var, 1.0))
        cov = cov * np.outer(shrink, shrink)
    finite = np.isfinite(np.diag(cov))
    if finite.all():
        cov = spd(cov)
    return Prior(list(names), mean.copy(), (cov + cov.T) / 2)


# ---------------------------------------------------------------------------------------------- evidence
def record_evidence(before_mean: np.ndarray, before_cov: np.ndarray, after_mean: np.ndarray,
                    after_cov: np.ndarray) -> dict[int, tuple[float, float]]:
    """Each parameter's estimate from one record alone and its variance: the marginal of the fit after the
    record divided by the one before (scalar Gaussian division), for the parameters the record informs."""
    out = {}
    for j in range(before_mean.size):
        vb, va = float(before_cov[j, j]), float(after_cov[j, j])
        if not (math.isfinite(vb) and va < vb * (1 - MIN_GAIN) and va > 0):
            continue
        gain = (vb - va) / vb
        out[j] = (float(before_mean[j] + (after_mean[j] - before_mean[j]) / gain), vb * va / (vb - va))
    return out


def _heterogeneity(values: np.ndarray, variances: np.ndarray) -> tuple[float, float]:
    """Cochran's Q less n - 1 and the factor of a variance T in E Q (hysid.covariates.dersimonian_laird)."""
    from hysid.covariates import dersimonian_laird  # imported where used, as the module's other covariates' code
    return dersimonian_laird(values, variances)


def in_control(evidence: Mapping[str, Sequence[EvidenceRow]], cusum: Mapping[str, CusumState] | None = None,
               lag: int = LAG, every: bool = False) -> dict[str, list[EvidenceRow]]:
    """The evidence that the record-to-record variability (and what explains it) is learnt from: of each parameter
    with at least two such records, some of them not independent of the input (model error; `every`: also where all
    were, once white records disagreed beyond their noise), all but the latest `lag` records and those of a CUSUM run
    under way (S > 0, since the record it began with), so that a change of the structure is not taken for
    variability, which would hide it."""
    used: dict[str, list[EvidenceRow]] = {}
    for name, rows in evidence.items():
        rows = [EvidenceRow.of(r) for r in rows]
        rows = rows[:-lag] if lag else rows
        run, ids = CusumState.of((cusum or {}).get(name) or {}), [r.record for r in rows]
        if run.S > 0 and run.since in ids:
            rows = rows[:ids.index(run.since)]
        if len(rows) >= 2 and (every or not all(r.free for r in rows)):
            used[name] = rows
    return used


def heterogeneity_found(evidence: Mapping[str, Sequence[EvidenceRow]], cusum: Mapping[str, CusumState] | None,
                        monitor: Sequence[str]) -> dict | None:
    """The first watched parameter whose in-control records' own estimates disagree beyond their variances (Cochran's
    Q about their weighted mean, chi-square with k - 1 dof, below HETEROGENEITY_P over at least HETEROGENEITY_RECORDS
    records, and still without its most outlying record), with the test; None where none does. The latest LAG records
    and an open CUSUM run are left out as they are of the variability: a change of the structure shows in the change
    test first."""
    from scipy import stats

    def test(values: np.ndarray, variances: np.ndarray) -> tuple[float, int, float]:
        excess, _ = _heterogeneity(values, variances)
        q, dof = excess + values.size - 1, values.size - 1
        return q, dof, float(stats.chi2.sf(q, dof))
    for name, rows in sorted(in_control(evidence, cusum, every=True).items()):
        if name.split("[")[0] not in monitor or len(rows) < HETEROGENEITY_RECORDS:
            continue
        values, variances = _values(rows)
        q, dof, p = test(values, variances)
        if p >= HETEROGENEITY_P:
            continue
        # one outlying record is that record's (a white record's own estimate, the division of two nonlinear fits,
        # can be: 210.6 +- 2.2 against 200.0 +- 0.4 kN/m on the model's own data): without it they must still disagree
        w = 1 / variances
        worst = int(np.argmax(w * (values - np.sum(w * values) / np.sum(w)) ** 2))
        keep = np.arange(values.size) != worst
        if test(values[keep], variances[keep])[2] < HETEROGENEITY_P:
            return {"record": rows[-1].record, "parameter": name, "q": q, "dof": dof, "p": p}
    return None


def _values(rows: Sequence[EvidenceRow]) -> tuple[np.ndarray, np.ndarray]:
    """The rows' own estimates and their variances."""
    return np.array([r.value for r in rows]), np.array([r.variance for r in rows])


def estimate_variability(evidence: Mapping[str, Sequence[EvidenceRow]], cusum: Mapping[str, CusumState] | None = None,
                         lag: int = LAG, every: bool = False) -> dict[str, float]:
    """T of each parameter from its evidence: zero where every record's residual was white (the model describes
    the data), else the parameter's own DerSimonian-Laird estimate (DerSimonian & Laird 1986) from its k
    records shrunk toward its kind's, (k T_own + SHRINK tau^2 c_j) / (k + SHRINK): tau^2 one moment estimate
    pooled over the parameters of the kind (the five stiffnesses of a shear building), c_j the parameter's
    median single-record variance (a variance from the few records of one parameter alone would be too rough
    to test against). The evidence is in_control's (`every` as there)."""
    used = in_control(evidence, cusum, lag, every)
    out = {}
    for kind in sorted({n.split("[")[0] for n in used}):
        names = [n for n in used if n.split("[")[0] == kind]
        excess, factor, typical = 0.0, 0.0, {}
        for n in names:
            q, f = _heterogeneity(*_values(used[n]))
            typical[n] = float(np.median(_values(used[n])[1]))
            excess += q
            factor += f * typical[n]
        tau2 = max(0.0, excess / factor) if factor > 0 else 0.0
        for n in names:
            # each parameter's own estimate, shrunk toward the kind's by the records it rests on: the model
            # error of one story need not be another's, but a few records cannot tell them apart
            q, f = _heterogeneity(*_values(used[n]))
            own, k = max(0.0, q / f) if f > 0 else 0.0, len(used[n])
            t = (k * own + SHRINK * tau2 * typical[n]) / (k + SHRINK)
            if t > 0:
                out[n] = t
    return out


# ---------------------------------------------------------------------------------------------- change test
def innovations(prior: Prior | None, mean: np.ndarray, cov: np.ndarray, names: list[str]) -> dict[str, float]:
    """Standardized shift of each parameter's estimate that a record caused: N(0, 1) under no change.

    Parameters the record barely informs (posterior variance within MIN_GAIN of the prior's) are left out,
    and all of them when there was no prior (the first record of a maximum-likelihood structure).
    """
    out: dict[str, float] = {}
    if prior is None:
        return out
    var_before = np.diag(prior.cov)
    var_after = np.diag(cov)
    for j, name in enumerate(names):
        gain = var_before[j] - var_after[j]
        if math.isfinite(var_before[j]) and gain > MIN_GAIN * var_before[j]:
            out[name] = float((mean[j] - prior.mean[j]) / math.sqrt(gain))
    return out


def differences(before: Prior, mean: np.ndarray, cov: np.ndarray, names: list[str],
                variability: np.ndarray | None = None) -> dict[str, float]:
    """(after - before) / sqrt(var_before + var_after + T) of each parameter: N(0, 1) under no change for two
    estimates from separate information (T: the record-to-record variability)."""
    var = np.diag(before.cov) + np.diag(cov) + (0.0 if variability is None else variability)
    return {n: float((mean[j] - before.mean[j]) / math.sqrt(var[j]))
            for j, n in enumerate(names) if math.isfinite(var[j]) and var[j] > 0}


def fit_shifts(prior: Prior, mean: np.ndarray, cov: np.ndarray, names: list[str], variability: np.ndarray | None,
               conflict: bool) -> dict[str, float]:
    """The standardized shifts a fit makes of mu's posterior `prior`: for a conflict (a record fitted afresh) the
    difference of the two estimates (differences), else the Kalman innovations (innovations)."""
    return differences(prior, mean, cov, names, variability) if conflict else innovations(prior, mean, cov, names)


@dataclass
class ChangeAlarm:
    """A parameter whose CUSUM crossed its threshold: what it was and is, the statistic, the records."""

    parameter: str
    before: float
    before_std: float
    after: float
    after_std: float
    statistic: float
    threshold: float
    records: list[str]

    def to_dict(self) -> dict:
        """JSON-ready, with 95 % intervals."""
        z = 1.959964
        return {"kind": "change", "parameter": self.parameter, "before": self.before, "before_interval":
                [self.before - z * self.before_std, self.before + z * self.before_std], "after": self.after,
                "after_interval": [self.after - z * self.after_std, self.after + z * self.after_std],
                "change": (self.after - self.before) / self.before if self.before else None,
                "statistic": self.statistic, "threshold": self.threshold, "test": "one-sided CUSUM of the "
                f"standardized innovations (kappa {CUSUM_KAPPA:g})", "records": self.records}


@dataclass(frozen=True)
class FoldStep:
    """What a record's accepted fit hands to fold: the record, the fit, the prior its innovations are measured
    against (the previous posterior, inflated), the posterior of mu after it (`mean`, `cov`; None: the fit's, no
    record-to-record variability), whether it was a conflict (a record that `prior` could not explain, fitted
    afresh: tested by the difference of the two estimates in units of their combined std, and the new base), the
    watched parameters not tested yet (`learning`), and the standardized innovations where they are not the fit's
    own shifts (`shifts`: the record's own estimates against the prediction, under model error)."""

    record_id: str
    result: IdentificationResult
    prior: Prior
    mean: np.ndarray | None = None
    cov: np.ndarray | None = None
    conflict: bool = False
    learning: Sequence[str] = ()
    shifts: Mapping[str, float] | None = None


def fold(posterior: Posterior | None, step: FoldStep, settings: MonitorSettings, threshold: float | None = None
         ) -> tuple[Posterior, list[ChangeAlarm]]:
    """The posterior after a record and the alarms its innovations raise.

    The block's fit is kept while its block is open, for the next record's evidence. The parameter kinds of
    settings.monitor are watched, at the threshold of settings.threshold (or `threshold`): each keeps its CUSUM
    (CusumState); an alarm reports the value when its run began as "before" and this record's estimate as
    "after". Records are fitted in blocks of settings.block: when the block is full, an alarm is raised, or the
    record is a conflict, the posterior becomes the base.
    """
    result, prior, record_id = step.result, step.prior, step.record_id
    mean = result.values if step.mean is None else step.mean
    cov = result.covariance if step.cov is None else step.cov
    threshold = settings.threshold(result.names) if threshold is None else threshold
    cusum = {k: CusumState.of(v) for k, v in (posterior.cusum if posterior else {}).items()}
    records = (list(posterior.records) if posterior else []) + [record_id]
    alarms = []
    variability = posterior.variability_vector() if posterior else None
    shifts = fit_shifts(prior, mean, cov, result.names, variability, step.conflict) if step.shifts is None \
        else step.shifts
    for name, u in shifts.items():
        if name.split("[")[0] not in settings.monitor or name in step.learning:
            continue
        j, jp = result.names.index(name), prior.names.index(name)
        state = cusum.get(name) or CusumState()
        if state.S == 0.0:  # a new run: remember where it starts from
            state = CusumState(0.0, record_id, float(prior.mean[jp]), float(math.sqrt(prior.cov[jp, jp])))
        state.S = max(0.0, state.S - u - CUSUM_KAPPA)
        if state.S > threshold:
            alarms.append(ChangeAlarm(name, state.before, state.before_std, float(mean[j]),
                                      float(math.sqrt(cov[j, j])), state.S, threshold,
                                      records[records.index(state.since):]))
            state = CusumState()  # the posterior follows the new value: watch afresh from here
        cusum[name] = state
    pending = (list(posterior.block) if posterior else []) + [record_id]
    base_mean = posterior.base_mean if posterior else None
    base_cov = posterior.base_cov if posterior else None
    reopen = list(posterior.reopen) if posterior else []
    fit_mean, fit_cov = result.values.copy(), result.covariance.copy()
    if len(pending) >= settings.block or alarms or step.conflict:
        base_mean, base_cov, pending, reopen = mean.copy(), cov.copy(), [], []
        fit_mean = fit_cov = None
    reopen += [a.parameter for a in alarms if a.parameter not in reopen]
    evidence = {k: list(v) for k, v in (posterior.evidence if posterior else {}).items()}
    for a in alarms:  # the structure changed: what its records said before no longer describes it
        evidence.pop(a.parameter, None)
    kept = {r: v for r, v in (posterior.dropped if posterior else {}).items() if r in pending}
    own = {r: v for r, v in (posterior.block_own if posterior else {}).items() if r in pending}
    return Posterior(list(result.names), mean.copy(), cov.copy(), records, cusum, reopen, base_mean, base_cov,
                     pending, fit_mean, fit_cov, evidence, dict(posterior.variability) if posterior else {}, kept,
                     dict(posterior.faulty) if posterior else {}, posterior.channels if posterior else None,
                     posterior.start if posterior else None, dict(posterior.profiles) if posterior else {},
                     {k: v for k, v in (posterior.regressions if posterior else {}).items() if k in evidence},
                     posterior.heterogeneous if posterior else None, own), alarms


@dataclass
class Update:
    """What one record did: the fit, the prior it was fitted with, the new posterior, the alarms, and each
    parameter's share of information from all the data so far against the structure's initial prior."""

    result: IdentificationResult | None
    prior: Prior | None
    posterior: Posterior | None
    alarms: list[ChangeAlarm]
    data_share: dict[str, float]
    prior_dominated: list[str]
    fitted: list[str] = field(default_factory=list)  # the records the fit used (the block's and this one)
    folded: bool = True  # False: no parameter set explained the record, or it failed; the posterior is unchanged
    conflict: bool = False  # the record disagreed with the posterior and was fitted afresh (a large change)
    variability: dict[str, float] = field(default_factory=dict)  # record-to-record std of each parameter
    predictive_std: dict[str, float] = field(default_factory=dict)  # of the next record's own estimate
    learning: list[str] = field(default_factory=list)  # watched parameters whose change test waits for evidence
    error: str | None = None  # why the record was not folded, where it failed
    screening: dict | None = None  # the record's data checks (hysid.screening.Screening.to_dict)
    sensor_alerts: list[dict] = field(default_factory=list)  # a sensor fault or its recovery, by channel
    restarted: str | None = None  # why the change test started afresh at this record (a new channel configuration)
    # per parameter of a profiled kind (Options.profile): whether its profile ran in the folded fit, and where
    # (the records of that fit, the grid's span, its refits and FMU runs), or why not (_profile_report)
    profile: dict[str, dict] = field(default_factory=dict)
    # per watched parameter the record's own estimate: the prediction before it, given the record's covariates
    # (value, predictive std of the record's own estimate, the t's dof, what it rests on), the record's own estimate
    # and std, and its innovation (a N(0, 1) score)
    predictions: dict[str, dict] = field(default_factory=dict)
    covariates: dict[str, float] = field(default_factory=dict)  # the record's: computed from its input, and the box's
    # the block's records' own estimates against one another (block_consistency: records, chi2, dof, p, passed); where
    # it failed once the record's parameters were learnt, the block ended and the record was fitted alone. None: not
    # tested (a white record, a block of one, or a record that failed with its block otherwise)
    block_test: dict | None = None


def record_covariates(observation: Observation, building: Building, input_side: bool = True) -> dict[str, float]:
    """A record's covariates: the input-side ones (log PGA, log of the 5 %-damped spectral acceleration at the
    building's first period at rest: hysid.covariates.input_covariates; none where the record cannot give them, such
    as a ground that does not move, which the record's checks report) and those its data box sent (finite numbers,
    other names than the input side's: a ValueError names the one that is not)."""
    from hysid.covariates import input_covariates
    from hysid.departures import natural_frequencies
    box = {}
    for name, value in observation.covariates.items():
        if name in INPUT_COVARIATES:
            raise ValueError(f"record {observation.record_id}: covariate {name!r} is computed from the record's input, "
                             "not sent with it")
        try:
            box[name] = float(value)
        except (TypeError, ValueError):
            box[name] = math.nan
        if not math.isfinite(box[name]):
            raise ValueError(f"record {observation.record_id}: covariate {name!r} must be a finite number, got "
                             f"{value!r}")
    if not input_side:
        return box
    try:
        omega, _ = natural_frequencies(building)
        out = input_covariates(observation.record.ag, observation.record.dt, 2 * math.pi / float(omega[0]))
    except ValueError:
        out = {}
    return {**out, **box}


def slope_prior(name: str, rows: Sequence[EvidenceRow], scale: float) -> float | None:
    """The prior std of a parameter's slope (parameter units per covariate unit) on covariate `name`, for a parameter
    of size `scale`: SLOPE_PRIOR_LOG x scale on an input-side covariate, SLOPE_PRIOR x scale per std of a box's over
    `rows` (None where the box's does not vary over them)."""
    if name in INPUT_COVARIATES:
        return SLOPE_PRIOR_LOG * scale
    spread = float(np.std([r.covariates[name] for r in rows])) if rows else 0.0
    return SLOPE_PRIOR * scale / spread if spread > 0 else None


def covariate_regression(rows: Sequence[EvidenceRow], x: Mapping[str, float], scale: float | None = None
                         ) -> Regression | None:
    """The regression of a parameter's in-control evidence on the covariates that every row and the record `x` carry,
    where the evidence asks for one (hysid.covariates.select's BIC; slopes with slope_prior's, centred at zero, so
    that a structure without the dependence keeps its random-effects mean); None where none enters."""
    from hysid.covariates import select
    if len(rows) < 2:
        return None
    values, variances = _values(rows)
    scale = abs(float(np.average(values, weights=1 / variances))) if scale is None else scale
    priors = {c: slope_prior(c, rows, scale) for c in x if all(c in r.covariates for r in rows)}
    priors = {c: p for c, p in priors.items() if p is not None and p > 0}
    if not priors:
        return None
    try:
        reg = select(values, variances, {c: np.array([r.covariates[c] for r in rows]) for c in priors}, priors)
    except (ValueError, np.linalg.LinAlgError):
        # evidence the regression cannot use (collinear covariates, one record's weight swamping the rest): the
        # prediction stays the random-effects one, as without covariates; the record is still folded
        return None
    return reg if reg.names else None


@dataclass(frozen=True)
class CovariateEffect:
    """What a record's covariates say of a parameter beside mu's posterior: the shift (the selected covariates' slopes
    times the record's distance from the records' centre), its variance (the selected slopes' covariance), and the
    regression selected (None: none)."""

    shift: float = 0.0
    variance: float = 0.0
    regression: Regression | None = None


def covariate_effect(every: Sequence[EvidenceRow], rows: Sequence[EvidenceRow], x: Mapping[str, float],
                     scale: float) -> CovariateEffect:
    """The effect of the record's covariates `x` on a parameter of size `scale`, against its records so far (`every`,
    whose covariates' mean is the centre mu's posterior stands at), by the regression selected from its in-control
    ones (`rows`; covariate_regression); none where none is selected."""
    names = [c for c in x if every and all(c in r.covariates for r in every)]
    if not names:
        return CovariateEffect()
    reg = covariate_regression(rows, {c: x[c] for c in names}, scale)
    if reg is None:
        return CovariateEffect()
    g = np.array([float(x[c]) - _centre(every, c) for c in reg.names])
    return CovariateEffect(float(reg.coefficients[1:] @ g), float(g @ reg.covariance[1:, 1:] @ g), reg)


def _centre(every: Sequence[EvidenceRow], name: str) -> float:
    """The records' mean of covariate `name`, weighted by their precision as mu's posterior weighs them: the centre a
    record's distance in that covariate is taken from."""
    return float(np.average([r.covariates[name] for r in every], weights=1.0 / np.array([r.variance for r in every])))


def exchange_prior(fit: tuple[np.ndarray, np.ndarray], old: Prior, new: Prior) -> tuple[np.ndarray, np.ndarray] | None:
    """A Gaussian fit made with prior `old`, as it would be with prior `new` (information form: the old prior's
    information out, the new one's in); None where it cannot be formed (a prior without a finite variance, a result
    that is not positive definite)."""
    covs = (fit[1], old.cov, new.cov)
    if not all(np.all(np.isfinite(c)) for c in covs):
        return None
    try:
        info = [np.linalg.inv(c) for c in covs]
        cov = np.linalg.inv(info[0] - info[1] + info[2])
    except np.linalg.LinAlgError:
        return None
    cov = (cov + cov.T) / 2
    if not np.all(np.linalg.eigvalsh(cov) > 0):
        return None
    return cov @ (info[0] @ fit[0] - info[1] @ old.mean + info[2] @ new.mean), cov


def record_evidence_by_name(names: list[str], before: tuple[np.ndarray, np.ndarray],
                            result: IdentificationResult) -> dict[str, tuple[float, float]]:
    """The record's own estimate and variance of each parameter it informs (see record_evidence), by name."""
    own = record_evidence(before[0], before[1], result.values, result.covariance)
    return {names[j]: v for j, v in own.items()}


def _add_evidence(posterior: Posterior, own: dict[str, tuple[float, float]], record_id: str,
                  result: IdentificationResult, covariates: Mapping[str, float] | None = None) -> None:
    """Append a record's own estimates to the evidence (the latest EVIDENCE records of each parameter), with whether
    its residual was white and whether it was independent of the input (coloured noise is), and its covariates."""
    white = result.status == Status.CONVERGED
    free = result.status in (Status.CONVERGED, Status.COLOURED_NOISE)
    for name, (value, var) in own.items():
        if not (math.isfinite(value) and math.isfinite(var) and var > 0):
            # no fit knows a parameter exactly: a zero variance (a parameter at its bound, a singular covariance)
            # would swamp every weighted mean of the evidence, and a NaN spoil them
            continue
        rows = posterior.evidence.setdefault(name, [])
        rows.append(EvidenceRow(record_id, float(value), float(var), white, free, dict(covariates or {})))
        del rows[:-EVIDENCE]


def _consistent(own: dict[str, tuple[float, float]], posterior: Posterior | None, variability: np.ndarray) -> bool:
    """Whether the record's own estimates lie within CONSISTENT_Z predictive std of the posterior's mean."""
    if posterior is None:
        return True
    for name, (value, var) in own.items():
        j = posterior.names.index(name)
        if abs(value - posterior.mean[j]) > CONSISTENT_Z * math.sqrt(posterior.cov[j, j] + variability[j] + var):
            return False
    return True


def joint_own(names: Sequence[str], fit: IdentificationResult, keep: Sequence[int]) -> dict:
    """A record's own estimate, jointly, of the parameters `keep` (indices into `names`) from a fit of it alone."""
    j = list(keep)
    return {"names": [names[i] for i in j], "mean": fit.values[j].tolist(),
            "cov": fit.covariance[np.ix_(j, j)].tolist()}


def _scaled_pinv(a: np.ndarray) -> tuple[np.ndarray, int]:
    """The pseudo-inverse of a symmetric positive semi-definite matrix, taken in correlation (a stiffness's variance is
    1e12 times a Bouc-Wen exponent's), directions below RANK_FLOOR of its largest eigenvalue dropped, and its rank."""
    if a.size == 0:
        return a, 0
    s = np.sqrt(np.diag(a))
    w, u = np.linalg.eigh(a / np.outer(s, s))
    keep = w > RANK_FLOOR * w.max()
    return (u[:, keep] / w[keep]) @ u[:, keep].T / np.outer(s, s), int(keep.sum())


def _information(rows: Iterable[Mapping], names: Sequence[str], variability: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, list, int]:
    """What records' own estimates (joint_own's rows) say together, each weighted by the inverse of its covariance
    plus the variability (_scaled_pinv: a direction below its floor carries no weight and counts no rank): the summed
    information and information-weighted means, each row's (indices, mean, weight), and the rows' ranks summed."""
    n = len(names)
    info, vec, parts, count = np.zeros((n, n)), np.zeros(n), [], 0
    for e in rows:
        idx = [names.index(x) for x in e["names"]]
        if not idx:
            continue
        y = np.asarray(e["mean"], float)
        weight, rank = _scaled_pinv(np.asarray(e["cov"], float) + np.diag(variability[idx]))
        info[np.ix_(idx, idx)] += weight
        vec[idx] += weight @ y
        parts.append((idx, y, weight))
        count += rank
    return info, vec, parts, count


def _homogeneity(rows: Sequence[Mapping], names: Sequence[str], variability: np.ndarray) -> tuple[float, int]:
    """Q and dof of records' own estimates (joint_own's rows) about their generalized least squares combination, each
    weighted by the inverse of its covariance plus the variability: sum_j d_j' (C_j + T_j)^-1 d_j, dof the rows'
    ranks less the combination's (_scaled_pinv: a record's determined parameters can be nearly collinear, and a
    direction below its floor carries no weight and counts no dof)."""
    info, vec, parts, count = _information(rows, names, variability)
    held = np.flatnonzero(np.diag(info) > 0)
    inverse, rank = _scaled_pinv(info[np.ix_(held, held)])
    mu = np.zeros(len(names))
    mu[held] = inverse @ vec[held]
    q = sum(float((y - mu[idx]) @ weight @ (y - mu[idx])) for idx, y, weight in parts)
    return q, count - rank


def block_consistency(own: Mapping[str, Mapping], names: Sequence[str], variability: np.ndarray) -> dict | None:
    """The chi-square test of a block's records' own estimates: whether they share one parameter set.

    `own`: record -> its own estimate, jointly, of the parameters it determines ({"names", "mean", "cov"}: joint_own);
    Q = sum_j d_j' (C_j + T_j)^-1 d_j about the records' generalized least squares combination, T_j the
    record-to-record variability (`variability`, diagonal, in the order of `names`), its dof the records' parameters
    less the block's (the multivariate Cochran Q; chi-square for Gaussian estimates, tested). About the combination,
    not the block's fit: the fit's prior pulls its values, and Q about them would be nearer chi-square with the
    records' parameters as its dof. A block that fails it ends, at whichever record it fails: two earlier records that
    disagree make a stacked fit of a trade, and the next record is fitted alone whether or not it agrees. A marginal
    may rightly lie outside every record's own interval (the records' correlations place it there); a joint
    inconsistency may not. None: fewer than two records, no dof, or no finite Q."""
    from scipy import stats  # a monitor that never tests a block does not import scipy.stats

    rows = {r: e for r, e in own.items() if e["names"]}
    if len(rows) < 2:
        return None
    q, dof = _homogeneity(list(rows.values()), names, variability)
    if dof < 1 or not math.isfinite(q):
        return None
    p = float(stats.chi2.sf(q, dof))
    return {"records": list(rows), "chi2": q, "dof": dof, "p": p, "passed": p >= BLOCK_P}


def _likelihoods(own: Mapping[str, Mapping], initial: Prior | None) -> dict[str, dict]:
    """The records' own estimates with the initial prior's information taken out (each is a fit of its record alone
    against it, which a combination with the block's prior would otherwise count once per record): precision less
    the prior's marginal precision on the row's parameters, directions it leaves without information (in correlation,
    below RANK_FLOOR of the largest) kept at that floor, so that they weigh next to nothing."""
    out = {}
    for r, e in own.items():
        if not e["names"]:
            continue
        y, c = np.asarray(e["mean"], float), np.asarray(e["cov"], float)
        if initial is not None:
            order = [initial.names.index(x) for x in e["names"]]
            pc, finite = initial.cov[np.ix_(order, order)], np.isfinite(np.diag(initial.cov)[order])
            if finite.any():
                w, _ = _scaled_pinv(c)
                w0 = np.zeros_like(w)
                w0[np.ix_(finite, finite)] = np.linalg.inv(pc[np.ix_(finite, finite)])
                s = np.sqrt(np.diag(c))
                lam, u = np.linalg.eigh((w - w0) * np.outer(s, s))  # in correlation: scales 1e12 apart
                lam = np.maximum(lam, RANK_FLOOR * max(float(lam.max()), 1e-300))
                c = (u / lam) @ u.T * np.outer(s, s)
                y = c @ (w @ y - w0 @ initial.mean[order])
        out[r] = {"names": list(e["names"]), "mean": y.tolist(), "cov": ((c + c.T) / 2).tolist()}
    return out


def _combination(rows: Mapping[str, Mapping], names: Sequence[str], variability: np.ndarray,
                 prior: Prior | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The generalized least squares combination of rows (joint_own's form) each with its covariance plus the
    variability, with `prior` where given (its marginal on the parameters the rows determine: one without prior
    information adds nothing): mean and covariance (meaningful on `held`, the parameters the rows determine), held,
    and the covariance of the rows' combination without the prior (their own information's inverse)."""
    n = len(names)
    info, vec, _, _ = _information(rows.values(), names, variability)
    held = np.flatnonzero(np.diag(info) > 0)
    mean, cov, spread = np.zeros(n), np.zeros((n, n)), np.zeros((n, n))
    if not held.size:
        return mean, cov, held, spread
    spread[np.ix_(held, held)] = _scaled_pinv(info[np.ix_(held, held)])[0]
    if prior is not None:
        order = [prior.names.index(names[j]) for j in held]
        pc, pm = prior.cov[np.ix_(order, order)], prior.mean[order]
        finite = np.isfinite(np.diag(pc))
        if finite.any():
            f = held[finite]
            w0, _ = _scaled_pinv(pc[np.ix_(finite, finite)])
            info[np.ix_(f, f)] += w0
            vec[f] += w0 @ pm[finite]
    inverse, _ = _scaled_pinv(info[np.ix_(held, held)])
    mean[held] = inverse @ vec[held]
    cov[np.ix_(held, held)] = inverse
    return mean, cov, held, spread


def block_posterior(own: Mapping[str, Mapping], names: Sequence[str], prior: Prior | None,
                    stacked: np.ndarray | None = None, initial: Prior | None = None) -> dict | None:
    """Where a block's records do not share one parameter set before the variability is learnt: the variability they
    show, whether the stacked fit's values lie within their joint spread, and their random-effects combination with
    the block's prior.

    The records' own estimates are fits of each alone against the `initial` prior: its information is taken out of
    each first (_likelihoods), so that the block's `prior` counts once. T_j = s t_j, t_j parameter j's
    DerSimonian-Laird estimate from the records that determine it (else their median own variance, for the
    parameters that two records determine), s solving Q(T) = dof about the combination (the Paule-Mandel moment
    estimator, Paule & Mandel 1982, multivariate in the scale alone): rough from two to four records, but the
    block's own, and used for its posterior alone (the monitor still learns the variability from its evidence as
    before). The stacked fit's values (`stacked`) beyond the 1 - BLOCK_P region of the records' own combination
    (combination_distance: in the directions the records inform) lie outside their joint spread (records of
    different amplitude stacked trade the parameters only some of them inform); the combination with the block's
    prior is then the records' random-effects posterior of mu. Returns `variability` (T as std per parameter), `dof`
    (of Q), `stacked` (`distance`, `dof`, `p`, `passed`), and where the stacked values fail (or none are given)
    `mean` and `cov` of the combination with the prior (in the order of `names`; meaningful on `held`, the
    parameters the records determine), `held`, and `spread` for combination_distance. None where the
    records agree (Q at or below its dof), fewer than two determine anything, or no scale makes Q its dof."""
    from scipy import optimize, stats

    rows = _likelihoods(own, initial)
    if len(rows) < 2:
        return None
    n = len(names)
    q0, dof = _homogeneity(list(rows.values()), names, np.zeros(n))
    if dof < 1 or not math.isfinite(q0) or q0 <= dof:
        return None
    shown, median = np.zeros(n), np.zeros(n)
    for j, name in enumerate(names):
        pairs = [(float(e["mean"][i]), float(np.asarray(e["cov"], float)[i, i]))
                 for e in rows.values() for i, x in enumerate(e["names"]) if x == name]
        if len(pairs) >= 2:
            values, variances = map(np.array, zip(*pairs))
            q, f = _heterogeneity(values, variances)
            shown[j], median[j] = max(0.0, q / f) if f > 0 else 0.0, float(np.median(variances))

    def excess(log_s: float, base: np.ndarray) -> float:
        return _homogeneity(list(rows.values()), names, math.exp(log_s) * base)[0] - dof
    T = None
    # what the records show of each parameter first; where the disagreement lies among parameters that show none
    # (their Q falls short of its dof at any scale), the median own variances of those two or more records determine
    for base in ([shown] if shown.any() else []) + [median]:
        if not base.any() or excess(100.0, base) > 0:
            continue
        lo = 0.0
        while excess(lo, base) < 0 and lo > -200.0:
            lo -= 5.0
        T = math.exp(optimize.brentq(excess, lo, 100.0, args=(base,), xtol=1e-6)) * base
        break
    if T is None:
        return None
    # the combination with the block's prior, as the stacked fit has it too, measured in the records' own information
    # (the covariance of their combination without it): directions no record informs, which the stacked fit's prior
    # and whole data may set, weigh nothing
    mean, cov, held, spread = _combination(rows, names, T, prior)
    out: dict = {"variability": {names[j]: math.sqrt(T[j]) for j in held}, "dof": dof}
    if stacked is not None:
        d, rank = combination_distance(mean, spread, held, np.asarray(stacked, float))
        p = float(stats.chi2.sf(d, rank))
        out["stacked"] = {"distance": d, "dof": rank, "p": p, "passed": p >= BLOCK_P}
        if p >= BLOCK_P:
            return out
    return dict(out, mean=mean, cov=cov, held=held.tolist(), spread=spread)


def combination_distance(mean: np.ndarray, cov: np.ndarray, held: Sequence[int], values: np.ndarray
                         ) -> tuple[float, int]:
    """The squared Mahalanobis distance of `values` from a block's combination (block_posterior's `mean`) in the
    records' own information (`spread`, the covariance of their combination without the prior) over the parameters
    it holds, and its rank: chi-square on that rank for the records' common value where the prior is weak beside
    them (beyond its 1 - BLOCK_P region values lie outside the records' joint spread)."""
    h = np.asarray(held, int)
    weight, rank = _scaled_pinv(cov[np.ix_(h, h)])
    d = values[h] - mean[h]
    return float(d @ weight @ d), rank


def explained_by_record(result: IdentificationResult) -> dict[int, float]:
    """The share of each record's signal a fit explains, its channels pooled (1 - sum of the residuals' squares over
    the data's; below 0: its prediction is further from the record than no response at all; channels without their
    sum of squares, from a result made before it was kept, count equally)."""
    residual: dict[int, float] = {}
    signal: dict[int, float] = {}
    for c in result.model_error.channels if result.model_error is not None else []:
        w = c.signal if c.signal > 0 else 1.0
        residual[c.record] = residual.get(c.record, 0.0) + (1.0 - c.explained) * w
        signal[c.record] = signal.get(c.record, 0.0) + w
    return {k: 1.0 - residual[k] / signal[k] for k in residual}


def explains_nothing(result: IdentificationResult) -> bool:
    """Whether a fit explains less than nothing of one of its records (explained_by_record below 0)."""
    return min(explained_by_record(result).values(), default=1.0) < 0.0


def _white_regime(posterior: Posterior | None) -> bool:
    """Whether every record so far was described to its noise (white residuals): a record that is not then
    suspects a change (the model described the structure until now); else model error is the rule. Coloured
    noise counts with model error here: on a short record the tests of dependence on the input can miss a model's
    error that whiteness sees (2 s records of a coupled building read coloured noise, and the first that read
    model error was then taken for a change: a false alarm). White records that disagree beyond their noise
    (Posterior.heterogeneous) end it too."""
    rows = [r for v in (posterior.evidence.values() if posterior else []) for r in v]
    return bool(rows) and all(r.white for r in rows) and posterior.heterogeneous is None


@dataclass
class Attempt:
    """One fit of a record on one of update's paths: the fit and its profiles' memory, the prior it was fitted with,
    the fit before the record (whose division by it gives the record's own estimates; None: no prior), the records it
    stacks, the record's own estimates (name -> value, variance) and whether it was fitted afresh (a conflict)."""

    result: IdentificationResult
    memory: Memory
    prior: Prior | None
    before: tuple[np.ndarray, np.ndarray] | None
    fitted: list[str]
    own: dict[str, tuple[float, float]]
    joint: dict | None = None  # the record's own estimate jointly (joint_own), where it comes from a fit of it alone
    # the parameters that fit of it alone informs at all (data share above INFORMS), where there is one: jeffrey's
    informs: list[str] | None = None
    # the fit of the record alone against the initial prior that gave `own`, where one did (None: white, or none)
    alone: IdentificationResult | None = None
    conflict: bool = False


@dataclass
class _Case:
    """One record against a structure's state: what update's paths share (the priors, the starting building, the
    block's records, the fit's options, the FMU instances and the profiles to start from)."""

    names: list[str]
    settings: MonitorSettings
    work: Posterior | None  # a copy of the structure's posterior, never the caller's
    current: Observation  # the record, without the channels its checks left out
    earlier: list[Observation]  # the block's records, likewise
    start: Building
    initial_prior: Prior | None
    prior: Prior | None  # the block's: the base inflated over the block's records and this one
    against: Prior | None  # the record's own: the posterior inflated by one record
    opts: Options
    covariates: dict[str, float]  # the record's (record_covariates)
    model: ResponseModel | None = None
    tested: dict | None = None  # the block's consistency test of the record's block attempt (block_consistency)

    @classmethod
    def of(cls, building: Building, names: list[str], settings: MonitorSettings, posterior: Posterior | None,
           observation: Observation, earlier: Sequence[Observation]) -> _Case:
        """The case of a record: its priors, and the starting building (the first record starts at the building,
        the initial guesses on which a config's prior is centred, later ones at the posterior)."""
        pending = list(posterior.block) if posterior else []
        if len(earlier) != len(pending):
            raise ValueError(f"the block holds {len(pending)} records ({pending}); {len(earlier)} given")
        initial = settings.initial_prior(building, names)
        prior = initial if posterior is None else posterior.base_prior(settings.forgetting, initial, len(pending) + 1)
        against = initial if posterior is None else posterior.prior(settings.forgetting, initial)
        start = building if posterior is None else building.with_values(dict(zip(names, map(float, against.mean))))
        work = Posterior.from_dict(posterior.to_dict()) if posterior is not None else None
        earlier = [_without(o, posterior.dropped.get(o.record_id, []) if posterior else []) for o in earlier]
        # the record is checked once, in update, not in every fit
        return cls(names, settings, work, observation, earlier, start, initial, prior, against,
                   replace(settings.fit_options(), screen=False),
                   record_covariates(observation, building, input_side=settings.covariates))

    @property
    def white(self) -> bool:
        """Whether every record so far was described to its noise (_white_regime)."""
        return _white_regime(self.work)

    @property
    def variability(self) -> np.ndarray:
        """T of every parameter before this record."""
        return self.work.variability_vector() if self.work is not None else np.zeros(len(self.names))

    def problem(self, prior: Prior | None, stacked: bool = True) -> Problem:
        """The block's records and this one (`stacked`), or this one alone, with `prior`."""
        obs = [*self.earlier, self.current] if stacked else [self.current]
        return Problem.create(self.start, [o.record for o in obs], [o.measured for o in obs], self.names,
                              self.settings.bounds, _noise_of(self.settings.noise, obs), prior=prior)

    def accepted(self, res: IdentificationResult) -> bool:
        """Whether a fit explains the record: converged, to its noise while the structure's records were, and more of
        each of its records than no response at all (a fit worse than that is no fit of it, whatever its status)."""
        if not res.converged or explains_nothing(res):
            return False
        return res.fit_test.passed if self.white else True

    def fit(self, p: Problem, o: Options, block_fit: bool = False) -> tuple[IdentificationResult, Memory]:
        """The fit of `p` with its profiles started from the structure's latest ones (the block's stacked fit may
        keep their outcome where they stand for it: hysid.profile.Memory)."""
        from hysid.profile import Memory, remembering  # the service's main process never fits: imported where one is
        remembered = self.work.profiles if self.work is not None else {}
        pending = set(self.work.block) if self.work is not None else set()
        # an earlier fit of this block (its records all in the block: the same prior) may lend its profile's outcome
        standing = {n: e for n, e in remembered.items() if e.get("records") and set(e["records"]) <= pending}
        initial_var = {} if self.initial_prior is None else \
            dict(zip(self.initial_prior.names, np.diag(self.initial_prior.cov)))
        memory = Memory(remembered, standing if block_fit else {}, initial_var)
        with remembering(memory):
            return identify(p, o, self.model), memory

    def own_estimates(self, res: IdentificationResult, before: tuple[np.ndarray, np.ndarray] | None,
                      alone_fit: IdentificationResult | None = None
                      ) -> tuple[dict[str, tuple[float, float]], dict | None, list[str] | None,
                                 IdentificationResult | None]:
        """The record's own estimate and variance of each parameter: the fit divided by the one before it (`before`)
        where the record is white; else from a fit of the record alone against the initial prior (`alone_fit`, or
        one started at the fit's estimate: a few iterations), of the parameters it determines, with their joint
        estimate (joint_own), the parameters it informs at all (both None where the record is white; all three
        empty where that fit alone did not converge) and that fit (None where the record is white)."""
        if not res.converged:
            return {}, None, None, None
        if res.status == Status.CONVERGED or self.initial_prior is None:
            return ({} if before is None else record_evidence_by_name(self.names, before, res)), None, None, None
        if alone_fit is None:
            quick = replace(self.opts, continuation=0.0, restarts=0, profile=())
            alone_fit = identify(self.problem(self.initial_prior, stacked=False), quick, self.model, start=res.values)
        if not alone_fit.converged:
            # a fit alone that stopped short (the iteration limit, stuck) estimates nothing of the record's own: no
            # evidence of the variability, no row of the block test, and the stacked fit's values stand for it
            return {}, None, None, None
        keep = [j for j, d in enumerate(alone_fit.data_share) if d >= 0.5]
        return ({self.names[j]: (float(alone_fit.values[j]), float(alone_fit.std[j]) ** 2) for j in keep},
                joint_own(self.names, alone_fit, keep),
                [n for n, d in zip(self.names, alone_fit.data_share) if d > INFORMS], alone_fit)

    def local(self) -> Options:
        """The options of a fit against the posterior: with one, the fit starts where the earlier records put the
        structure, in the basin of the right answer which the warm-up fits on the first seconds are there to find (a
        quarter of a record's runs), and a local minimum would show as a record far from the prediction (the
        consistency test): neither continuation nor restarts; afresh fits have both."""
        return self.opts if self.work is None else replace(self.opts, restarts=0, continuation=0.0)

    def learnt(self, own: Mapping[str, tuple[float, float]]) -> bool:
        """Whether every parameter the record determines has the evidence its change test waits for."""
        return self.work is not None and all(len(self.work.evidence.get(n, [])) >= LEARN for n in own)

    def block_attempt(self) -> Attempt:
        """The record stacked with its block's, against the block's prior, from the block's latest fit."""
        pending = list(self.work.block) if self.work is not None else []
        w = self.work
        before = None if self.prior is None else (w.fit_mean, w.fit_cov) if pending and w.fit_mean is not None \
            else (w.mean, w.cov) if pending else (self.prior.mean, self.prior.cov)
        result, memory = self.fit(self.problem(self.prior), self.local(), block_fit=True)
        return Attempt(result, memory, self.prior, before, pending + [self.current.record_id],
                       *self.own_estimates(result, before, result if self.work is None else None))

    def information_before(self, a: Attempt) -> tuple[np.ndarray, np.ndarray] | None:
        """What the attempt's fit knew before the record: its prior and the other records it stacks (the block's
        previous fit, whose prior held one record less of the forgetting, with that prior exchanged for the fit's
        own), so that the fit divided by it is the record's own estimate; None where it cannot be formed."""
        if a.before is None or a.prior is None or len(a.fitted) == 1 or self.work is None:
            return a.before
        earlier = self.work.base_prior(self.settings.forgetting, self.initial_prior, len(a.fitted) - 1)
        return exchange_prior(a.before, earlier, a.prior)

    def block_test(self, a: Attempt) -> dict | None:
        """The block's records' own estimates against one another (block_consistency): the earlier records' as they
        were folded, the record's from its attempt."""
        if self.work is None or a.joint is None or not self.work.block_own:
            return None
        # block_own holds the block's records only (fold keeps those pending, end_block clears it); each is a fit of
        # its record alone against the initial prior, which pulls every one toward its mean: taken out first
        # (_likelihoods), as block_posterior does, or records that disagree would read as agreeing
        return block_consistency(_likelihoods({**self.work.block_own, self.current.record_id: a.joint},
                                              self.initial_prior), self.names, self.variability)

    def block_suspect(self, a: Attempt) -> bool:
        """Whether the record and its block do not share one parameter set: while the structure's records were white,
        its residual is not; under model error, the fit is not accepted (it did not converge, or it explains less than
        nothing of one of the block's records: Painter Street's 2016 and 2022 events, -68 % of 2022's deck, Q 3812 on
        5 dof), its own estimates lie far from the prediction, or the block test fails once the variability is
        learnt."""
        if self.work is None:
            return False
        if self.white:
            return not a.result.fit_test.passed or explains_nothing(a.result)
        # tested and reported always; acted on once the variability it reads is learnt: before, records that disagree
        # may only vary (T = 0 is not yet measured), and a record alone reads model error less often than stacked (2 s
        # records of a coupled building then learnt no variability at all, and alarmed on three stiffnesses at once)
        self.tested = self.block_test(a)
        if not self.accepted(a.result) or (self.learnt(a.own) and not _consistent(a.own, self.work, self.variability)):
            return True
        return self.tested is not None and not self.tested["passed"] and bool(a.own) and self.learnt(a.own)

    def end_block(self) -> None:
        """The block ends at the latest estimate: the record is fitted on its own, so that its innovation shows what
        it says (stacked, its misfit would be taken for noise)."""
        w = self.work
        w.base_mean, w.base_cov, w.block, w.reopen, w.block_own = w.mean, w.cov, [], [], {}
        w.fit_mean = w.fit_cov = None

    def alone_attempt(self) -> Attempt:
        """The record alone against its own prior (the posterior inflated by one record)."""
        before = (self.against.mean, self.against.cov)
        result, memory = self.fit(self.problem(self.against, stacked=False), self.local())
        return Attempt(result, memory, self.against, before, [self.current.record_id],
                       *self.own_estimates(result, before))

    def alone_suspect(self, a: Attempt, learnt: bool) -> bool:
        """Whether the record alone is still not explained: alone against a narrow posterior, a large change is taken
        part way and the other parameters bend to fit the rest; its own estimates far from the prediction send it to
        the afresh fit, which attributes."""
        # once learnt, the record's own estimates are read against the variability (_consistent); before, whether the
        # posterior can hold the record at all (data_conflict)
        return not self.accepted(a.result) or ((self.white or learnt) and
                                               not _consistent(a.own, self.work, self.variability)) or \
            (not learnt and self.data_conflict(a))

    def data_conflict(self, a: Attempt) -> bool:
        """Whether the record's data reject the fit against the posterior (alone_attempt) for its own fit against the
        initial prior: 2 log likelihood ratio of the two fits' data parts, in the record's effective samples
        (screening.effective_ratio), beyond chi-square on the parameters' number at CONSISTENT_Z's level. It stands
        in for the consistency test while the variability is not learnt (alone_suspect): it asks whether a posterior
        that narrow can hold this record at all, not how far a record may stray (Painter Street's 2022 deck after
        2016's posterior from the masses alone: held at k[1] 845 against 2016's 798 it explains 30 %, its own fit
        84 %)."""
        if a.alone is None or a.alone is a.result or self.initial_prior is None:
            return False
        from scipy.stats import chi2, norm
        lr, factor = screening.effective_ratio(self.problem(self.initial_prior, stacked=False), a.alone,
                                               self.problem(self.against, stacked=False), a.result)
        return lr / factor > float(chi2.isf(2 * norm.sf(CONSISTENT_Z), len(self.names)))

    def afresh_attempt(self) -> Attempt:
        """The record alone from the initial prior, with continuation and restarts: where it fits, a change."""
        result, memory = self.fit(self.problem(self.initial_prior, stacked=False), self.opts)
        before = None if self.initial_prior is None else (self.initial_prior.mean, self.initial_prior.cov)
        return Attempt(result, memory, self.initial_prior, before, [self.current.record_id],
                       *self.own_estimates(result, before, result), conflict=True)


def update(building: Building, names: list[str], settings: MonitorSettings, posterior: Posterior | None,
           observation: Observation, earlier: Sequence[Observation] = (), simulator: Simulator | None = None
           ) -> Update:
    """Fold one record into a structure's posterior and test for change.

    The record is fitted stacked with the records of the current block (`earlier`, the observations of
    posterior.block, in order), with the base posterior inflated by the forgetting as the prior (the initial
    prior for the first block), starting at the latest estimate (at the building's values for the first record).
    Its own estimate of each parameter (the fit divided by the one before it) is evidence of the record-to-record
    variability T; the posterior of mu is the base times the block's information deflated by T.

    A record that does not fit with its block (while the structure's records were white: its residual is
    not; under model error: the fit does not converge, or its own estimate lies more than CONSISTENT_Z
    predictive std from the posterior's mean) ends the block at the latest estimate and is fitted alone
    against it; when that fails too, it is fitted afresh from the initial prior, and if that fits it is a
    change (a conflict: tested by difference against the posterior, it becomes the base). A record that no
    fit explains is not folded in (Update.folded is False). `building` holds the values of the parameters
    that are not identified.
    """
    case = _Case.of(building, names, settings, posterior, observation, earlier)
    work = case.work
    # one set of FMU instances for every fit below: the single-record fits run on views of it
    with ResponseModel.for_options(case.problem(case.prior), case.opts, simulator) as model:
        case.model = model
        # the record's own checks (hysid.screening), against the structure's prediction once there is one: no channel
        # of this record was fitted to it, so a gain, a sign, an exchange or a clock shows as it is
        checked = case.problem(case.against, stacked=False)
        screen = screening.before(checked, case.opts, model.view(checked),
                                  screening.COMPARISON_DROPS if work is not None else screening.AGAINST_START)
        if screen.refused is not None:
            # the record's one cause (every channel in cm/s2, its clock, no channel left) is its refusal: no channel's
            # sensor alert, and the channels' state stays with the posterior (alerts for a refused record's five
            # channels were never followed by their recovery, the posterior not folding it: a report kept five faulty
            # channels)
            refused = screening.refused_result(checked, screen, screen.simulations, 0.0)
            return Update(refused, case.against, posterior, [], {}, [], [observation.record_id], folded=False,
                          error=f"not folded: {refused.reason}", screening=screen.to_dict(), sensor_alerts=[])
        sensors = _sensor_alerts(observation.record_id, screen, work)
        if screen.dropped:
            case.current = _without(observation, [c for _, c in screen.dropped])
        restarted = None
        if work is not None and work.channels is not None and sorted(case.current.measured) != sorted(work.channels):
            # a channel left out (or back) moves what model error leaves in the estimates: the change test starts
            # afresh on this configuration instead of reading the step as the structure's
            restarted = (f"the channels changed from {', '.join(sorted(work.channels))} to "
                         f"{', '.join(sorted(case.current.measured))}: the change test starts afresh")
            work.cusum = {}
        attempt = case.block_attempt()
        learnt = case.learnt(attempt.own)
        suspect = case.block_suspect(attempt)
        if suspect and case.earlier:
            case.end_block()
            attempt = case.alone_attempt()
            suspect = case.alone_suspect(attempt, learnt)
        if suspect:
            # still not explained: the structure may have changed by more than the random walk allows (an
            # earthquake's damage); fitted afresh from the initial prior, a record that then fits is a change
            fresh = case.afresh_attempt()
            if case.accepted(fresh.result):
                attempt = fresh
    return _folded(case, posterior, attempt, screen, sensors, restarted)


def _folded(case: _Case, posterior: Posterior | None, attempt: Attempt, screen: screening.Screening,
            sensors: list[dict], restarted: str | None) -> Update:
    """The record's one fold step: its accepted attempt folded into the posterior (or, where no attempt explains the
    record, the posterior as it was), with the record's evidence, change test and report."""
    names, settings, work, initial_prior, against = case.names, case.settings, case.work, case.initial_prior, \
        case.against
    result, prior, fitted, own, record_id = attempt.result, attempt.prior, attempt.fitted, attempt.own, \
        case.current.record_id
    var0 = np.full(len(names), np.inf) if initial_prior is None else np.diag(initial_prior.cov)

    def shares(cov: np.ndarray) -> tuple[dict[str, float], list[str]]:
        share = np.where(np.isfinite(var0), 1 - np.diag(cov) / var0, 1.0)
        return dict(zip(names, map(float, share))), [n for n, s in zip(names, share) if s < case.opts.prior_dominated]
    report = _profile_report(result, attempt.memory.found, case.opts, fitted)
    if not (case.accepted(result) if work is not None else result.converged):
        # no parameter set explains this record: it is reported (its screening names its channels' faults), and the
        # posterior stays as it was, its channels' state with it: their alerts come with a record that is folded
        return Update(result, prior, posterior, [], *shares(result.covariance), fitted, folded=False,
                      error=f"not folded: {_why_not(result, fitted)}", screening=screen.to_dict(),
                      sensor_alerts=[], profile=report)
    mean, cov, learning, shifts, predictions = result.values, spd(result.covariance), [], None, {}
    lower, upper = np.array(result.bounds, float).T  # the fit's bounds, in the order of names
    if work is not None:
        # model error, or white records that disagree beyond their noise: each record's own estimates are tested
        # against their prediction (what the covariates and the record-to-record variability do not explain)
        across = work.heterogeneous is not None
        # the amplitude guard: every record's own estimates against the regression of the records before it on their
        # amplitude (amplitude_predictions), a strong record's softer stories not taken for a loss
        guarded = settings.covariates and settings.amplitude_guard
        white_record = result.status == Status.CONVERGED and not across and not guarded
        if guarded:
            # a white record's own estimate as its fit's information says; a conflict's (its fit afresh) and a record's
            # under model error (its fit alone: own_estimates) as the attempt made them
            if not attempt.conflict and result.status == Status.CONVERGED:
                # the fit divided by what it knew before the record: its prior and the block's other records (mu's
                # posterior inflated is not that: its forgetting comes after their data, and T deflates it); a
                # parameter the record does not narrow against that (or where it cannot be formed): the attempt's
                before = case.information_before(attempt)
                if before is not None:
                    own = {**own, **record_evidence_by_name(names, before, result)}
            predictions, regressions = amplitude_predictions(case, own)
        else:
            # a white record is tested as without covariates: its prediction is published so
            predictions, regressions = _predictions(case, own, with_covariates=settings.covariates and not white_record)
        if not white_record:
            shifts = {n: p["innovation"] for n, p in predictions.items()}
        work.regressions = regressions
        _add_evidence(work, own, record_id, result, case.covariates)
        if work.heterogeneous is None and case.white and settings.variability:
            work.heterogeneous = heterogeneity_found(work.evidence, work.cusum, settings.monitor)
        if settings.variability:
            work.variability = estimate_variability(work.evidence, work.cusum, every=work.heterogeneous is not None)
            T = work.variability_vector()
            if T.any() and prior is not None:
                # the fit's information about mu: deflated by T over the records it stacks
                mean, cov = deflated(result.values, result.covariance, prior, T / len(fitted))
            if result.status != Status.CONVERGED or across:
                learning = [n for n in names if n.split("[")[0] in settings.monitor and
                            len(work.evidence.get(n, [])) < LEARN]
        if attempt.informs is not None and not attempt.conflict:
            # the record moves what it informs; the rest follows through the posterior's correlations (jeffrey)
            mean, cov = jeffrey(against.mean, against.cov, mean, cov, [names.index(n) for n in attempt.informs],
                                (lower, upper))
        if white_record:
            # the fit's own shifts of mu's posterior (a conflict's: its difference from the posterior): what fold
            # tests, published as the innovation
            shifts = fit_shifts(against, mean, cov, names, work.variability_vector(), attempt.conflict)
            for n, u in shifts.items():
                if n in predictions:
                    predictions[n]["innovation"] = u
    tested = case.tested
    if tested is not None and not tested["passed"] and len(fitted) > 1 and attempt.joint is not None:
        # the block stayed stacked though its records disagree (the variability is not learnt yet): where its values lie
        # outside the records' joint spread even with the variability they show, what the records determine is their
        # random-effects combination with the block's prior, and the rest follows by Jeffrey's rule
        combined = block_posterior({**work.block_own, record_id: attempt.joint}, names, prior, mean,
                                   case.initial_prior)
        if combined is not None:
            shown = {k: combined[k] for k in ("variability", "dof", "stacked")}
            if "mean" in combined:  # the stacked values lie outside the records' joint spread: the combination
                held = combined["held"]
                # within the bounds too (n's lower bound 1: a combination at 0.992 is no building): a value beyond one
                # goes 0.9 of the way to it from the stacked value, as jeffrey moves the rest
                target = combined["mean"].copy()
                target[held] = mean[held] + bounded_step(mean[held], target[held] - mean[held], lower[held],
                                                         upper[held])
                mean, cov = jeffrey(mean, cov, target, combined["cov"], held, (lower, upper))
                cov = spd(cov)  # jeffrey returns the combination's own where it holds every parameter
                d, _ = combination_distance(combined["mean"], combined["spread"], held, mean)
                shown["posterior"] = {"distance": d}  # nonzero where a bound held a value back
            case.tested = dict(tested, variability_shown=shown)
    # whatever formed it, a posterior is a building the next record starts from: one value beyond a bound (n below 1)
    # made every later record of a sequence fail to fold; from the fit's values, a step past one goes 0.9 of the way
    mean = result.values + bounded_step(result.values, mean - result.values, lower, upper)
    new, alarms = fold(work, FoldStep(record_id, result, against, mean, cov, attempt.conflict, learning, shifts),
                       settings)
    if work is None:  # the first record's own estimates
        _add_evidence(new, own, record_id, result, case.covariates)
    if screen.dropped:
        new.dropped[record_id] = [c for _, c in screen.dropped]
    new.faulty = {f.channel: {"since": (work.faulty.get(f.channel, {}).get("since") if work else None)
                              or record_id, "fault": f.kind}
                  for _, f in screen.faults if (0, f.channel) in screen.dropped}
    new.channels = sorted(case.current.measured)
    if attempt.joint is not None and record_id in new.block:
        new.block_own[record_id] = attempt.joint
    new.profiles = _kept_profiles(work.profiles if work is not None else {}, attempt.memory.found, fitted)
    return Update(result, prior, new, alarms, *shares(new.cov), fitted, conflict=attempt.conflict,
                  variability={n: math.sqrt(t) for n, t in new.variability.items()},
                  predictive_std=new.predictive_std(), learning=learning, screening=screen.to_dict(),
                  sensor_alerts=sensors, restarted=restarted, profile=report, predictions=predictions,
                  covariates=dict(case.covariates), block_test=case.tested)


def _why_not(result: IdentificationResult, fitted: Sequence[str]) -> str:
    """Why a fit was not accepted: the record it explains less than nothing of, where it converged; else its reason."""
    worse = {k: v for k, v in explained_by_record(result).items() if v < 0.0}
    if not result.converged or not worse:
        return result.reason
    k = min(worse, key=worse.get)
    name = fitted[k] if k < len(fitted) else f"record {k + 1}"
    return (f"the fit explains less than nothing of {name} ({100 * worse[k]:.0f} %: its prediction is further from the "
            f"record than no response at all), whatever its status ({result.status.name.lower()})")


def _predictions(case: _Case, own: Mapping[str, tuple[float, float]], with_covariates: bool = True
                 ) -> tuple[dict[str, dict], dict[str, dict]]:
    """Each parameter's prediction of the record's own estimate before it, and the regressions they rest on.

    mu's posterior before the record shifted by the record's covariates (covariate_effect: the selected regression's),
    with the variance of that shift, the record-to-record variability that the covariates do not explain (the
    regression's tau^2 where one was selected, else T) and the record's own variance; where a regression was selected,
    a t with its Knapp-Hartung dof (the innovation its normal score), else a normal. Without `with_covariates`, as
    without covariates. Parameters whose prior is infinite have none."""
    from hysid.covariates import Prediction
    work, against, names, x = case.work, case.against, case.names, case.covariates
    # the evidence the regression learns from: that of the variability
    used = in_control(work.evidence, work.cusum, every=work.heterogeneous is not None)
    out, regressions = {}, {}
    for n, (value, var) in own.items():
        j = names.index(n)
        if not math.isfinite(against.cov[j, j]):
            continue
        mean = float(against.mean[j])
        effect = covariate_effect(work.evidence.get(n, []), used.get(n, []), x, abs(mean)) if with_covariates \
            else CovariateEffect()
        reg = effect.regression
        spread = reg.tau2 if reg is not None else work.variability.get(n, 0.0)
        std = math.sqrt(against.cov[j, j] + effect.variance + spread + var)
        p = Prediction(mean + effect.shift, math.sqrt(against.cov[j, j] + effect.variance), std,
                       reg.dof if reg is not None else math.inf)
        out[n] = _published(p, reg, x, len(used.get(n, [])), value, var)
        if reg is not None:
            regressions[n] = reg.to_dict()
    return out, regressions


def _published(p: Prediction, reg: Regression | None, x: Mapping[str, float], records: int, value: float,
               variance: float) -> dict:
    """A record's prediction as the estimate publishes it, beside its own estimate (`value`, `variance`) and its
    innovation: the t's normal score where a regression stands, else the normal's."""
    return {"value": p.mean, "std": p.predictive_std, "dof": p.dof if reg is not None else None,
            "covariates": {c: x[c] for c in (reg.names if reg is not None else ())},
            "slopes": reg.slopes if reg is not None else {}, "records": records,
            "innovation": p.normal_score(value) if reg is not None else (value - p.mean) / p.predictive_std,
            "own": float(value), "own_std": math.sqrt(variance)}


def amplitude_spread(rows: Sequence[EvidenceRow], x: Mapping[str, float]
                     ) -> tuple[np.ndarray | None, float, float | None]:
    """The factors of the record-to-record variance of `rows` and of a record of covariates `x` (PGA^TAU_PGA_POWER,
    relative to the rows' geometric mean PGA), and that mean's log; (None, 1, None) where the record or a row has no
    PGA."""
    if not rows or "log_pga" not in x or not all("log_pga" in r.covariates for r in rows):
        return None, 1.0, None
    log_pga = np.array([r.covariates["log_pga"] for r in rows])
    centre = float(log_pga.mean())
    return (np.exp(TAU_PGA_POWER * (log_pga - centre)), math.exp(TAU_PGA_POWER * (float(x["log_pga"]) - centre)),
            centre)


def _carried(every: Sequence[EvidenceRow], x: Mapping[str, float]) -> list[str]:
    """The input-side covariates the guard regresses on: those the record carries that some record before it carries
    together (records stored before a covariate was measured have none), else the first that one of them carries."""
    wanted = [c for c in INPUT_COVARIATES if c in x]
    for names in (wanted, *([c] for c in wanted)):
        if names and any(all(c in r.covariates for c in names) for r in every):
            return names
    return []


def amplitude_prediction(rows: Sequence[EvidenceRow], every: Sequence[EvidenceRow], x: Mapping[str, float],
                         variance: float, mu: float, mu_variance: float, variability: float = 0.0
                         ) -> tuple[Prediction, Regression | None]:
    """The amplitude guard's prediction of one parameter's own estimate (of `variance`) at a record of covariates `x`,
    and the regression it rests on: the random-effects regression (hysid.covariates.fit) of the parameter's in-control
    records `rows` on their input-side covariates (log PGA, log Sa: the amplitude), each slope with its prior N(0,
    SLOPE_PRIOR_LOG x the parameter) whatever the evidence says, so that a structure without the dependence learns a
    slope near zero; a t of Knapp-Hartung's dof; the records' spread about it grows with their PGA (amplitude_spread).
    Where the records cannot carry that regression yet (it would leave less than PREDICTION_DOF), mu's posterior
    (`mu`, `mu_variance`) and the record-to-record variability (`variability`, at the record's PGA) with the slope
    prior's spread at the record's distance from the parameter's records (`every`, weighted by their precision as mu's
    posterior weighs them; the covariate that moves most), a normal (dof inf): the Kalman innovation's own reading,
    widened by what the amplitude may do."""
    from hysid.covariates import Prediction, fit
    # records without a covariate (stored before it was measured) are left out of the regression and of the centre,
    # rather than the covariate from every record after
    names = _carried(every, x)
    rows, every = ([r for r in group if all(c in r.covariates for c in names)] for group in (rows, every))
    if rows and names:
        values, variances = _values(rows)
        scale = abs(float(np.average(values, weights=1 / variances)))
        factors, at, centre = amplitude_spread(rows, x)
        try:
            reg = fit(values, variances, np.array([[r.covariates[c] for c in names] for r in rows]),
                      np.array([slope_prior(c, rows, scale) for c in names]), names, tau_scale=factors)
        except ValueError:  # records the regression cannot use (one swamping the others): the prior's reading
            reg = None
        if reg is not None and centre is not None:
            # tau2 is the spread at the records' geometric mean PGA: the stored regression says so, and how it grows
            reg = replace(reg, spread={"covariate": "log_pga", "centre": centre, "power": TAU_PGA_POWER})
        if reg is not None and reg.dof >= PREDICTION_DOF:
            return reg.predict({c: x[c] for c in names}, variance, at), reg
    spread = max(((SLOPE_PRIOR_LOG * abs(mu) * (float(x[c]) - _centre(every, c))) ** 2 for c in names), default=0.0)
    # T is a constant-spread estimate over the records: it stands for their mean factor, and the record gets its own
    factors, at, _ = amplitude_spread(every, x)
    spread += variability * (at / float(np.mean(factors)) if factors is not None else 1.0)
    return Prediction(mu, math.sqrt(mu_variance + spread), math.sqrt(mu_variance + spread + variance), math.inf), None


def amplitude_predictions(case: _Case, own: Mapping[str, tuple[float, float]]) -> tuple[dict[str, dict], dict]:
    """The amplitude guard's prediction of a record's own estimate of each watched parameter (amplitude_prediction
    from its in-control records before it: since its last alarm and before an open CUSUM run, the latest included),
    with its innovation (the prediction's normal score), and the regressions they rest on."""
    work, against, x = case.work, case.against, case.covariates
    used = in_control(work.evidence, work.cusum, lag=0, every=True)
    out, regressions = {}, {}
    for n, (value, var) in own.items():
        j = case.names.index(n)
        if n.split("[")[0] not in case.settings.monitor or not math.isfinite(against.cov[j, j]):
            continue
        every = work.evidence.get(n, [])
        p, reg = amplitude_prediction(used.get(n, []), every, x, var, float(against.mean[j]), float(against.cov[j, j]),
                                      work.variability.get(n, 0.0))
        out[n] = _published(p, reg, x, len(used.get(n, [])), value, var)
        if reg is not None:
            regressions[n] = reg.to_dict()
    return out, regressions


def _kept_profiles(remembered: Mapping[str, dict], found: Mapping[str, dict], fitted: list[str]) -> dict[str, dict]:
    """What the posterior keeps of the profiles (hysid.profile.Memory): each parameter's latest refits and outcome,
    with the records of its fit; one that kept an earlier fit's outcome, or did not profile, keeps that fit's."""
    out = dict(remembered)
    for name, entry in found.items():
        if entry["outcome"] in ("profiled", "gaussian"):
            try:  # the service stores posteriors as JSON, where PostgreSQL refuses NaN and infinity
                json.dumps(entry, allow_nan=False)
            except ValueError:
                continue
            out[name] = dict(entry, records=list(fitted))
    return out


def _profile_report(result: IdentificationResult, found: Mapping[str, dict], opts: Options, fitted: list[str]
                   ) -> dict[str, dict]:
    """Per parameter of a profiled kind: whether the folded fit's profile ran and where (`ran`; `outcome` profiled,
    gaussian (its +-2 std check found the Gaussian), reused (an earlier fit's of this block stands), determined
    (the records so far place it) or not needed (the fit's data share outside Options.profile_share, or no
    converged fit); the fit's records, the grid's span, its refits and FMU runs)."""
    out: dict[str, dict] = {}
    lo, hi = opts.profile_share
    for j, name in enumerate(result.names):
        if name.split("[")[0] not in opts.profile:
            continue
        entry = found.get(name)
        row: dict = {"records": list(fitted), "ran": False, "runs": 0}
        if entry is not None and entry["outcome"] == "reused":
            row.update(outcome="reused", source=entry["from"].get("records"),
                       why="the Gaussian marginal is within the tolerance of an earlier fit of this block's")
        elif entry is not None and entry["outcome"] == "determined":
            row.update(outcome="determined", why=f"data share {entry['share']:.3f} against the initial prior")
        elif entry is not None and entry["outcome"] in ("profiled", "gaussian"):
            row.update(outcome=entry["outcome"], ran=True, grid=[min(entry["grid"]), max(entry["grid"])],
                       refits=int(entry["refits"]), runs=int(entry["runs"]))
        elif result.status not in (Status.CONVERGED, Status.BEST_FIT):
            row.update(outcome="not needed", why=f"status {result.status.name.lower()}: no profile")
        else:
            row.update(outcome="not needed", why=f"data share {float(result.data_share[j]):.3f} outside "
                                                   f"({lo:g}, {hi:g})")
        out[name] = row
    return out


def _without(o: Observation, channels: Sequence[str]) -> Observation:
    """An observation with some channels left out."""
    if not channels:
        return o
    return Observation(o.record_id, o.record, {c: v for c, v in o.measured.items() if c not in channels},
                       o.covariates)


def _noise_of(noise: Mapping[str, float], obs: Sequence[Observation]) -> dict[str, float] | None:
    """The given noise levels of the channels that some observation still has."""
    have = {c for o in obs for c in o.measured}
    return {c: v for c, v in noise.items() if c in have} or None


def _sensor_alerts(record_id: str, screen: screening.Screening, posterior: Posterior | None) -> list[dict]:
    """A sensor alert for each channel found faulty that was not (or not so) before, and one for each channel that
    was faulty and is no longer: a sensor's fault has its own alert, never a stiffness alert."""
    before = posterior.faulty if posterior else {}
    now = {f.channel: f for _, f in screen.faults}
    out = [{"kind": "sensor", "record": record_id, "channel": c, "fault": f.kind, "detail": f.detail,
            "value": f.value, "other": f.other, "left_out": any(ch == c for _, ch in screen.dropped)}
           for c, f in now.items() if before.get(c, {}).get("fault") != f.kind]
    out += [{"kind": "sensor-recovered", "record": record_id, "channel": c, "fault": st.get("fault"),
             "since": st.get("since"), "detail": f"{c} passes its checks again (faulty since record {st.get('since')}, "
             f"{st.get('fault')}): it is fitted again"} for c, st in before.items() if c not in now]
    return out


class Monitor:
    """A structure watched record by record in memory (the service keeps the same state in its database)."""

    def __init__(self, building: Building, names: list[str], settings: MonitorSettings | None = None,
                 simulator: Simulator | None = None) -> None:
        self.building, self.names, self.simulator = building, names, simulator
        self.settings = settings or MonitorSettings()
        self.posterior: Posterior | None = None
        self._data: dict[str, Observation] = {}

    def add(self, record_id: str, record: GroundMotion, measured: Mapping[str, np.ndarray],
            covariates: Mapping[str, float] | None = None) -> Update:
        """Fold one record in (with the covariates its data box sent); a record whose fit or fold fails is reported
        (Update.error) and not folded, and the posterior goes on as it was."""
        observation = Observation(record_id, record, measured, dict(covariates or {}))
        earlier = [self._data[r] for r in (self.posterior.block if self.posterior else [])]
        try:
            up = update(self.building, self.names, self.settings, self.posterior, observation, earlier,
                        self.simulator)
        except Exception as exc:  # a record that breaks its fit must not break the structure's history
            return Update(None, None, self.posterior, [], {}, [], [record_id], folded=False,
                          error=f"{type(exc).__name__}: {exc}")
        if up.folded:
            self.posterior = up.posterior
            self._data = {r: (observation if r == record_id else self._data[r]) for r in up.posterior.block}
        return up

"""Records of one structure folded one at a time: the posterior after a record, inflated by a forgetting
term, is the prior of the next; a one-sided CUSUM of the stiffness innovations finds a softening story.

Under no change, and for a model linear in its parameters, the shift of the posterior mean that a
record causes, delta = mean_after - mean_before, is Gaussian with covariance P_before - P_after (the
Kalman filter's identity K S K^T = P - P'); u_j = delta_j / sqrt((P_before - P_after)_jj) is then a
standard normal innovation per parameter. A persistent loss of stiffness makes u negative, record
after record; Page's (1954) CUSUM S = max(0, S - u - kappa) raises an alarm when S exceeds h, with h
set from the false-alarm rate asked for (Siegmund's approximation of the in-control run length).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hysid.building import Building
from hysid.identify import IdentificationResult, Options, identify
from hysid.problem import Prior, Problem
from hysid.records import GroundMotion
from hysid.sensitivity import ResponseModel
from hysid.simulator import Simulator

#: the CUSUM's reference value: tuned to detect a shift of 2 kappa = 2.5 standard deviations per record
CUSUM_KAPPA = 1.25
#: a record must carry at least this share of a parameter's prior variance for its innovation to be tested
MIN_GAIN = 1e-3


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


@dataclass
class Posterior:
    """A structure's state of knowledge: mean and covariance of the identified parameters, the records
    folded in, and the change statistics."""

    names: list[str]
    mean: np.ndarray
    cov: np.ndarray
    records: list[str] = field(default_factory=list)
    cusum: dict[str, dict] = field(default_factory=dict)  # per watched parameter, see fold
    reopen: list[str] = field(default_factory=list)  # parameters that changed: the next prior forgets them

    def __post_init__(self) -> None:
        self.mean = np.asarray(self.mean, float)
        self.cov = np.asarray(self.cov, float)

    @property
    def std(self) -> np.ndarray:
        """Posterior standard deviations."""
        return np.sqrt(np.diag(self.cov))

    def to_dict(self) -> dict:
        """JSON-ready (for the service's database)."""
        return {"names": self.names, "mean": self.mean.tolist(), "cov": self.cov.tolist(), "records": self.records,
                "cusum": self.cusum, "reopen": self.reopen}

    @classmethod
    def from_dict(cls, data: dict) -> Posterior:
        """Back from to_dict."""
        return cls(list(data["names"]), np.array(data["mean"], float), np.array(data["cov"], float),
                   list(data.get("records", [])), dict(data.get("cusum", {})), list(data.get("reopen", [])))

    def prior(self, forgetting: float = 0.0, cap: Prior | None = None) -> Prior:
        """The prior of the next record: this posterior with each variance raised by (forgetting x |mean|)^2
        (a random walk of relative std `forgetting` per record, so that real change can be followed),
        no variance above the `cap` prior's (the information a structure started with). Parameters in `reopen`
        (an alarm was raised on them) take the cap's variance, uncorrelated: the next record sets them afresh."""
        if not (math.isfinite(forgetting) and forgetting >= 0):
            raise ValueError(f"forgetting must be a number >= 0, got {forgetting}")
        cov = self.cov + np.diag((forgetting * np.abs(self.mean)) ** 2)
        if cap is not None and self.reopen:
            # a parameter that changed starts afresh from the initial prior's variance, uncorrelated
            j = [self.names.index(n) for n in self.reopen]
            keep = np.diag(cov)[j].copy()
            cov[j, :] = 0.0
            cov[:, j] = 0.0
            cov[j, j] = np.maximum(np.diag(cap.cov)[j], keep)
        if cap is not None:
            limit = np.diag(cap.cov)
            var = np.diag(cov)
            shrink = np.sqrt(np.where(var > limit, limit / var, 1.0))
            cov = cov * np.outer(shrink, shrink)
        return Prior(list(self.names), self.mean.copy(), (cov + cov.T) / 2)


def innovations(prior: Prior, result: IdentificationResult) -> dict[str, float]:
    """Standardized shift of each parameter's estimate that a record caused: N(0, 1) under no change.

    Parameters the record barely informs (posterior variance within MIN_GAIN of the prior's) are left out.
    """
    out = {}
    var_before = np.diag(prior.cov)
    var_after = np.diag(result.covariance)
    for j, name in enumerate(result.names):
        gain = var_before[j] - var_after[j]
        if math.isfinite(var_before[j]) and gain > MIN_GAIN * var_before[j]:
            out[name] = float((result.values[j] - prior.mean[j]) / math.sqrt(gain))
    return out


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
        return {"parameter": self.parameter, "before": self.before, "before_interval":
                [self.before - z * self.before_std, self.before + z * self.before_std], "after": self.after,
                "after_interval": [self.after - z * self.after_std, self.after + z * self.after_std],
                "change": (self.after - self.before) / self.before if self.before else None,
                "statistic": self.statistic, "threshold": self.threshold, "test": "one-sided CUSUM of the "
                f"standardized innovations (kappa {CUSUM_KAPPA:g})", "records": self.records}


def fold(posterior: Posterior | None, prior: Prior, result: IdentificationResult, record_id: str,
         threshold: float, monitor: tuple[str, ...] = ("k",)) -> tuple[Posterior, list[ChangeAlarm]]:
    """The posterior after a record fitted with `prior`, and the alarms its innovations raise.

    `monitor` names the parameter kinds whose losses are watched (story stiffness by default). Each
    watched parameter keeps its CUSUM S, the record its current run began with and its value and std
    then; an alarm reports that value as "before" and this record's estimate as "after".
    """
    cusum = {k: dict(v) for k, v in (posterior.cusum if posterior else {}).items()}
    records = (list(posterior.records) if posterior else []) + [record_id]
    alarms = []
    for name, u in innovations(prior, result).items():
        if name.split("[")[0] not in monitor:
            continue
        j, jp = result.names.index(name), prior.names.index(name)
        state = cusum.get(name) or {"S": 0.0}
        if state["S"] == 0.0:  # a new run: remember where it starts from
            state.update(since=record_id, before=float(prior.mean[jp]), before_std=float(math.sqrt(prior.cov[jp, jp])))
        state["S"] = max(0.0, state["S"] - u - CUSUM_KAPPA)
        if state["S"] > threshold:
            alarms.append(ChangeAlarm(name, state["before"], state["before_std"], float(result.values[j]),
                                      float(result.std[j]), state["S"], threshold,
                                      records[records.index(state["since"]):]))
            state = {"S": 0.0}  # the posterior follows the new value: watch afresh from here
        cusum[name] = state
    return Posterior(list(result.names), result.values.copy(), result.covariance.copy(), records, cusum,
                     [a.parameter for a in alarms]), alarms


@dataclass
class Update:
    """What one record did: the fit, the prior it was fitted with, the new posterior, the alarms, and each
    parameter's share of information from all the data so far against the structure's initial prior."""

    result: IdentificationResult
    prior: Prior
    posterior: Posterior
    alarms: list[ChangeAlarm]
    data_share: dict[str, float]
    prior_dominated: list[str]


def update(building: Building, names: list[str], initial_prior: Prior, posterior: Posterior | None,
           record: GroundMotion, measured: dict[str, np.ndarray], record_id: str, forgetting: float,
           threshold: float, bounds: dict | None = None, noise: dict | None = None, options: Options | None = None,
           simulator: Simulator | None = None) -> Update:
    """Fit one record with the current posterior (inflated by `forgetting`, or `initial_prior` for the first
    record) as its prior, starting at the prior mean; fold it into the posterior and test for change.

    `building` holds the values of the parameters that are not identified; `threshold` is the CUSUM's
    (see cusum_threshold).
    """
    prior = initial_prior if posterior is None else posterior.prior(forgetting, initial_prior)
    start = building.with_values(dict(zip(names, map(float, prior.mean))))
    problem = Problem.create(start, record, measured, names, bounds, noise, prior=prior)
    opts = options or Options()
    with ResponseModel(problem, workers=opts.workers, hmax=opts.hmax, simulator=simulator, input=opts.input) as model:
        result = identify(problem, opts, model)
    new, alarms = fold(posterior, prior, result, record_id, threshold)
    var0 = np.diag(initial_prior.cov)
    share = np.where(np.isfinite(var0), 1 - np.diag(result.covariance) / var0, 1.0)
    limit = opts.prior_dominated
    return Update(result, prior, new, alarms, dict(zip(names, map(float, share))),
                  [n for n, s in zip(names, share) if s < limit])

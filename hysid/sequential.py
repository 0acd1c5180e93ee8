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
from dataclasses import dataclass, field, replace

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
    """A structure's state of knowledge: mean and covariance of the identified parameters after every
    record so far, the records folded in, the base (the posterior before the current block of records,
    which are fitted again, stacked, with each new one) and the change statistics."""

    names: list[str]
    mean: np.ndarray
    cov: np.ndarray
    records: list[str] = field(default_factory=list)
    cusum: dict[str, dict] = field(default_factory=dict)  # per watched parameter, see fold
    reopen: list[str] = field(default_factory=list)  # parameters that changed: the next base forgets them
    base_mean: np.ndarray | None = None  # None: the structure's initial prior
    base_cov: np.ndarray | None = None
    block: list[str] = field(default_factory=list)  # records since the base, fitted with the next one

    def __post_init__(self) -> None:
        self.mean = np.asarray(self.mean, float)
        self.cov = np.asarray(self.cov, float)
        if self.base_mean is not None:
            self.base_mean = np.asarray(self.base_mean, float)
            self.base_cov = np.asarray(self.base_cov, float)

    @property
    def std(self) -> np.ndarray:
        """Posterior standard deviations."""
        return np.sqrt(np.diag(self.cov))

    def to_dict(self) -> dict:
        """JSON-ready (for the service's database)."""
        return {"names": self.names, "mean": self.mean.tolist(), "cov": self.cov.tolist(), "records": self.records,
                "cusum": self.cusum, "reopen": self.reopen, "block": self.block,
                "base_mean": None if self.base_mean is None else self.base_mean.tolist(),
                "base_cov": None if self.base_cov is None else self.base_cov.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> Posterior:
        """Back from to_dict."""
        base = data.get("base_mean")
        return cls(list(data["names"]), np.array(data["mean"], float), np.array(data["cov"], float),
                   list(data.get("records", [])), dict(data.get("cusum", {})), list(data.get("reopen", [])),
                   None if base is None else np.array(base, float),
                   None if base is None else np.array(data["base_cov"], float), list(data.get("block", [])))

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
    return Prior(list(names), mean.copy(), (cov + cov.T) / 2)


def innovations(prior: Prior | None, result: IdentificationResult) -> dict[str, float]:
    """Standardized shift of each parameter's estimate that a record caused: N(0, 1) under no change.

    Parameters the record barely informs (posterior variance within MIN_GAIN of the prior's) are left out,
    and all of them when there was no prior (the first record of a maximum-likelihood structure).
    """
    out: dict[str, float] = {}
    if prior is None:
        return out
    var_before = np.diag(prior.cov)
    var_after = np.diag(result.covariance)
    for j, name in enumerate(result.names):
        gain = var_before[j] - var_after[j]
        if math.isfinite(var_before[j]) and gain > MIN_GAIN * var_before[j]:
            out[name] = float((result.values[j] - prior.mean[j]) / math.sqrt(gain))
    return out


def differences(before: Prior, result: IdentificationResult) -> dict[str, float]:
    """(after - before) / sqrt(var_before + var_after) of each parameter: N(0, 1) under no change for two
    estimates from separate information."""
    var = np.diag(before.cov) + np.diag(result.covariance)
    return {n: float((result.values[j] - before.mean[j]) / math.sqrt(var[j]))
            for j, n in enumerate(result.names) if math.isfinite(var[j]) and var[j] > 0}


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
         threshold: float, monitor: tuple[str, ...] = ("k",), block: int = 1,
         conflict: bool = False) -> tuple[Posterior, list[ChangeAlarm]]:
    """The posterior after a record, from its fit `result`, and the alarms its innovations against `prior`
    (the previous posterior, inflated) raise.

    `monitor` names the parameter kinds whose losses are watched (story stiffness by default). Each
    watched parameter keeps its CUSUM S, the record its current run began with and its value and std
    then; an alarm reports that value as "before" and this record's estimate as "after". Records are
    fitted in blocks of `block`: when the block is full, or an alarm is raised, the fit becomes the base.
    A `conflict` fit (a record that `prior` could not explain, fitted afresh) is tested by the difference
    of the two estimates in units of their combined std, and becomes the base.
    """
    cusum = {k: dict(v) for k, v in (posterior.cusum if posterior else {}).items()}
    records = (list(posterior.records) if posterior else []) + [record_id]
    alarms = []
    shifts = differences(prior, result) if conflict else innovations(prior, result)
    for name, u in shifts.items():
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
    pending = (list(posterior.block) if posterior else []) + [record_id]
    base_mean = posterior.base_mean if posterior else None
    base_cov = posterior.base_cov if posterior else None
    reopen = list(posterior.reopen) if posterior else []
    if len(pending) >= block or alarms or conflict:
        base_mean, base_cov, pending, reopen = result.values.copy(), result.covariance.copy(), [], []
    reopen += [a.parameter for a in alarms if a.parameter not in reopen]
    return Posterior(list(result.names), result.values.copy(), result.covariance.copy(), records, cusum, reopen,
                     base_mean, base_cov, pending), alarms


#: records fitted together before their information is summarized as a Gaussian: one record's posterior
#: of a weakly determined Bouc-Wen parameter can be far from Gaussian (a narrow peak and a long tail),
#: that of a few stacked records much less so (docs/performance.md, the sequential study)
BLOCK = 4


@dataclass
class Update:
    """What one record did: the fit, the prior it was fitted with, the new posterior, the alarms, and each
    parameter's share of information from all the data so far against the structure's initial prior."""

    result: IdentificationResult
    prior: Prior | None
    posterior: Posterior | None
    alarms: list[ChangeAlarm]
    data_share: dict[str, float]
    prior_dominated: list[str]
    fitted: list[str] = field(default_factory=list)  # the records the fit used (the block's and this one)
    folded: bool = True  # False: no parameter set explained the record; the posterior is unchanged
    conflict: bool = False  # the record disagreed with the posterior and was fitted afresh (a large change)


def update(building: Building, names: list[str], initial_prior: Prior | None, posterior: Posterior | None,
           record: GroundMotion, measured: dict[str, np.ndarray], record_id: str, forgetting: float,
           threshold: float, bounds: dict | None = None, noise: dict | None = None, options: Options | None = None,
           simulator: Simulator | None = None, earlier: list[tuple[GroundMotion, dict]] = (),
           block: int = BLOCK) -> Update:
    """Fold one record into a structure's posterior and test for change.

    The record is fitted stacked with the records of the current block (`earlier`, the data of
    posterior.block, in order), with the base posterior inflated by `forgetting` as the prior (the
    initial prior for the first block), starting at the latest estimate. When the stacked fit fails the
    residual test, the block ends at the latest estimate and the record is fitted alone against it; when
    that fails too, it is fitted afresh from the initial prior, and if it then fits it is a change (a
    conflict: its estimate is tested against the posterior's and becomes the base); a record that no
    fit explains is not folded in (Update.folded is False).
    `building` holds the values of the parameters that are not identified; `threshold` is the CUSUM's
    (see cusum_threshold). Without an initial prior (maximum likelihood) the first fit has none, and the
    posteriors that follow are the fits'.
    """
    pending = list(posterior.block) if posterior else []
    if len(earlier) != len(pending):
        raise ValueError(f"the block holds {len(pending)} records ({pending}); {len(earlier)} given")
    prior = initial_prior if posterior is None else posterior.base_prior(forgetting, initial_prior, len(pending) + 1)
    against = initial_prior if posterior is None else posterior.prior(forgetting, initial_prior)
    start = building if against is None else building.with_values(dict(zip(names, map(float, against.mean))))
    recs = [r for r, _ in earlier] + [record]
    meas = [m for _, m in earlier] + [measured]
    problem = Problem.create(start, recs, meas, names, bounds, noise, prior=prior)
    opts = options or Options()
    # one set of FMU instances for every fit below: the single-record fits run on views of it
    with ResponseModel(problem, workers=opts.workers, hmax=opts.hmax, simulator=simulator, input=opts.input) as model:
        result = identify(problem, opts, model)
        fitted = pending + [record_id]
        if earlier and not result.fit_test.passed:
            # the new record and the block's do not share one parameter set (a change, or a record the model
            # cannot explain): the block ends at the latest estimate and the record is fitted on its own, so
            # that its innovation shows what it says (stacked, its misfit would be taken for noise)
            posterior = replace(posterior, base_mean=posterior.mean, base_cov=posterior.cov, block=[], reopen=[])
            prior = against
            alone = Problem.create(start, [record], [measured], names, bounds, noise, prior=prior)
            result = identify(alone, opts, model.view(alone))
            fitted = [record_id]
        conflict = False
        if posterior is not None and not result.fit_test.passed:
            # still not explained: the structure may have changed by more than the random walk allows (an
            # earthquake's damage); fitted afresh from the initial prior, a record that then fits is a change
            afresh = Problem.create(start, [record], [measured], names, bounds, noise, prior=initial_prior)
            fresh = identify(afresh, opts, model.view(afresh))
            if fresh.fit_test.passed:
                result, prior, conflict, fitted = fresh, initial_prior, True, [record_id]
    var0 = np.full(len(names), np.inf) if initial_prior is None else np.diag(initial_prior.cov)
    share = np.where(np.isfinite(var0), 1 - np.diag(result.covariance) / var0, 1.0)
    dominated = [n for n, s in zip(names, share) if s < opts.prior_dominated]
    if not result.fit_test.passed:
        # no parameter set explains this record: it is reported, and the posterior stays as it was
        return Update(result, prior, posterior, [], dict(zip(names, map(float, share))), dominated, fitted,
                      folded=False)
    new, alarms = fold(posterior, against, result, record_id, threshold, block=block, conflict=conflict)
    return Update(result, prior, new, alarms, dict(zip(names, map(float, share))), dominated, fitted,
                  conflict=conflict)


class Monitor:
    """A structure watched record by record in memory (the service keeps the same state in its database)."""

    def __init__(self, building: Building, names: list[str], initial_prior: Prior, forgetting: float,
                 threshold: float, bounds: dict | None = None, noise: dict | None = None,
                 options: Options | None = None, simulator: Simulator | None = None, block: int = BLOCK) -> None:
        self.building, self.names, self.initial_prior = building, names, initial_prior
        self.forgetting, self.threshold, self.block = forgetting, threshold, block
        self.bounds, self.noise, self.options, self.simulator = bounds, noise, options, simulator
        self.posterior: Posterior | None = None
        self._data: dict[str, tuple[GroundMotion, dict]] = {}

    def add(self, record_id: str, record: GroundMotion, measured: dict[str, np.ndarray]) -> Update:
        """Fold one record in."""
        earlier = [self._data[r] for r in (self.posterior.block if self.posterior else [])]
        up = update(self.building, self.names, self.initial_prior, self.posterior, record, measured, record_id,
                    self.forgetting, self.threshold, self.bounds, self.noise, self.options, self.simulator,
                    earlier, self.block)
        self.posterior = up.posterior
        if up.posterior is not None:
            self._data = {r: ((record, measured) if r == record_id else self._data[r]) for r in up.posterior.block}
        return up

"""The result of an identification: values, posterior uncertainty, a status with its message, the
residual test and what the residual says about the model.

As in SciPy's least_squares (`status` and its message table), the outcome is a code: `Status` says what
the fit is worth to an engineer, `Stop` why the optimizer stopped; the messages are tables, so that
code and tests read the code, never a sentence.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from enum import Enum, IntEnum
from typing import TYPE_CHECKING

import numpy as np

from hysid.noise import ChannelResidual
from hysid.residuals import ResidualAnalysis

if TYPE_CHECKING:
    from hysid.screening import Screening


class Status(IntEnum):
    """What the fit is worth: converged (CONVERGED, COLOURED_NOISE, BEST_FIT) or not (the others).

    The residual analysis (hysid.residuals) tells the converged ones apart: the residual is the noise
    (CONVERGED); it is coloured noise independent of the input (COLOURED_NOISE: the noise model's std
    holds); it is a function of the input (BEST_FIT: model error, the std is conditional on the model).
    INCONSISTENT: the data cannot be this structure's response to this input (the data checks,
    hysid.screening), whatever a fit would give."""

    STUCK = -1
    ITERATION_LIMIT = 0
    CONVERGED = 1
    BEST_FIT = 2
    LOCAL_MINIMUM = 3
    COLOURED_NOISE = 4
    INCONSISTENT = 5


STATUS_MESSAGES = {
    Status.STUCK: "no step lowers the objective, away from a stationary point",
    Status.ITERATION_LIMIT: "the iteration limit was reached",
    Status.CONVERGED: "converged; the residual is what the noise explains",
    Status.COLOURED_NOISE: "converged; the residual is coloured noise independent of the input: the noise model's "
                           "std holds",
    Status.BEST_FIT: "converged to the best fit the model can give (the starts agree, or none was asked for), but the "
                     "residual depends on the input: model error, and the std is conditional on the model",
    Status.LOCAL_MINIMUM: "the residual depends on the input and the starts disagree on the best fit: a local "
                          "minimum is suspected",
    Status.INCONSISTENT: "the data cannot be this structure's response to this input",
}
CONVERGED_STATUSES = (Status.CONVERGED, Status.COLOURED_NOISE, Status.BEST_FIT)
#: the command line's exit code of each status (docs/usage.md); 2 is bad input
EXIT_CODES = {Status.CONVERGED: 0, Status.COLOURED_NOISE: 0, Status.BEST_FIT: 3, Status.INCONSISTENT: 4,
              Status.LOCAL_MINIMUM: 1, Status.ITERATION_LIMIT: 1, Status.STUCK: 1}
#: each status as a reader takes it, in a line: whether it converged, and to what
STATUS_LABELS = {Status.CONVERGED: "converged", Status.COLOURED_NOISE: "converged (coloured noise)",
                 Status.BEST_FIT: "best fit (model error: its std is conditional on the model)",
                 Status.LOCAL_MINIMUM: "not converged (a local minimum is suspected)",
                 Status.ITERATION_LIMIT: "not converged (the iteration limit)",
                 Status.STUCK: "not converged (stuck)", Status.INCONSISTENT: "inconsistent data (no fit)"}


def status_label(name: str | None, converged: bool | None = None) -> str:
    """A status by its name (Status.name, any case) as a reader takes it (STATUS_LABELS); an estimate stored before
    statuses had names is read by its `converged` flag."""
    if name is not None and name.upper() in Status.__members__:
        return STATUS_LABELS[Status[name.upper()]]
    return "converged" if converged else "not converged"


class Stop(Enum):
    """Why the optimizer stopped (its message takes the numbers of `Termination.detail`)."""

    ITERATION_LIMIT = "iteration limit ({max_iterations}) reached"
    PREDICTED = ("predicted chi-square decrease below chi2_tol ({chi2_tol:g}; the residual's samples per independent "
                 "one: {overlap:.2g})")
    XTOL = "step below xtol ({xtol:g})"
    STALL = ("chi-square fell by {fallen:.2g} per independent sample (the residual's samples per one: {overlap:.2g}) "
             "over the last {window} steps: no further progress")
    FTOL = "chi-square decrease below ftol ({ftol:g})"
    STATIONARY = "no step lowers the objective at a stationary point (gradient measure {grad:.1e})"
    ROUND_OFF = "no step lowers the objective: residual at round-off ({relative:.1e} of the data)"
    STUCK = ("no step lowers the objective (lambda raised {retries} times), gradient measure {grad:.1e} above "
             "gtol")
    WARMUP_EXACT = "warm-up fit exact"
    AGREES = "reached the best fit of an earlier start (objective within {delta:.2g})"
    REFUSED = "no fit: {why}"


@dataclass(frozen=True)
class Termination:
    """The optimizer's stop and the numbers its message names."""

    stop: Stop
    detail: dict = field(default_factory=dict)

    @property
    def converged(self) -> bool:
        """Whether the stop is a convergence (not the iteration limit, not stuck)."""
        return self.stop not in (Stop.ITERATION_LIMIT, Stop.STUCK, Stop.REFUSED)

    @property
    def message(self) -> str:
        return self.stop.value.format(**self.detail)


@dataclass(frozen=True)
class FitTest:
    """Is the residual what the noise explains? The test, its statistic against the threshold, and the share
    of the data the fit explains; the chi-square of the channels with a given noise level when there are any. For the
    residual analysis `passed` is its tests' verdict (Holm over the channels' tests); its statistic, the channels'
    whiteness statistics summed against that sum's chi-square quantile, is a summary that does not decide."""

    test: str
    statistic: float
    threshold: float
    passed: bool
    explained: float
    dof: int | None = None
    chi2: float | None = None
    chi2_dof: float | None = None
    chi2_threshold: float | None = None
    residuals: ResidualAnalysis | None = None  # the tests per channel (hysid.residuals)

    @property
    def verdict(self) -> str:
        """ "noise", "coloured noise" or "model error" (the residual analysis's; the chi-square's where it failed)."""
        if self.residuals is None:
            return "noise" if self.passed else "model error"
        if self.chi2 is not None and self.chi2_threshold is not None and self.chi2 > self.chi2_threshold:
            return "model error"
        return self.residuals.verdict

    def to_dict(self) -> dict:
        """JSON-ready (fields that do not apply are left out)."""
        out = {k: v for k, v in asdict(self).items() if v is not None and k != "residuals"}
        if self.residuals is not None:
            out["verdict"] = self.verdict
            out["residuals"] = self.residuals.to_dict()
        return out


@dataclass(frozen=True)
class ModelError:
    """What the residual says about the model: per channel the share of the signal explained, the residual's
    correlation time and dominant frequency, its AR order; `describes_data` when the residual is the noise, and the
    residual analysis's verdict ("noise", "coloured noise", "model error") with its one line."""

    describes_data: bool
    channels: list[ChannelResidual]
    verdict: str = ""
    analysis: str = ""  # hysid.residuals.ResidualAnalysis.summary()

    @property
    def explained(self) -> float:
        """The share of the signal explained, the channels' mean (0 without channels)."""
        return float(np.mean([c.explained for c in self.channels])) if self.channels else 0.0

    def summary(self) -> str:
        """One line for a user: how far the model falls short, in the figures that show it."""
        if self.describes_data:
            return "the residual is white and independent of the input: the model describes the data to the noise"
        span = [c.explained for c in self.channels]
        lo, hi = (percent(min(span)), percent(max(span))) if span else ("", "")
        share = "" if not span else f"it explains {lo} % of the signal; " if len(span) == 1 else \
            f"it explains {lo}-{hi} % of the signal per channel; "
        if self.verdict == "coloured noise":
            return f"{share}{self.analysis}"
        worst = min(self.channels, key=lambda c: c.explained) if self.channels else None
        where = "" if worst is None else (
            f"; the residual is correlated over {max(c.correlation_time for c in self.channels):.3g} s (white: half "
            f"a sample) and peaks at {worst.dominant_frequency:.3g} Hz in {worst.channel}")
        return f"the model does not describe the data fully: {share}{self.analysis or 'model error'}{where}"

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {"describes_data": self.describes_data, "verdict": self.verdict, "summary": self.summary(),
                "channels": [c.to_dict() for c in self.channels]}


def credible_interval(mu: float, sd: float, bounds: tuple[float, float], level: float = 0.95) -> tuple[float, float]:
    """The central interval of N(mu, sd^2) restricted to `bounds` (a truncated normal)."""
    lo, hi = bounds
    if not (math.isfinite(sd) and sd > 0):
        return (mu, mu) if sd == 0 else (lo, hi)
    q = (1 - level) / 2
    from scipy.stats import truncnorm  # here: a service's main process, which only reads results, pays no scipy

    low, high = truncnorm.ppf([q, 1 - q], (lo - mu) / sd, (hi - mu) / sd, loc=mu, scale=sd)
    return float(low), float(high)


def percent(share: float) -> str:
    """A share in per cent with the digits that tell it from 100 (0.9999999 -> "99.99999")."""
    if not share < 1:
        return "100"
    digits = max(1, math.ceil(-math.log10(1 - share)) - 1)
    return f"{100 * share:.{digits}f}"


def plural(n: int, word: str) -> str:
    """A count and its noun, the noun in the plural but for one: "1 record", "3 records"."""
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


@dataclass
class Iteration:
    """One iteration: objective before and after, lambda of the rule and lambda used, largest scaled step, retries."""

    iteration: int
    cost: float
    new_cost: float
    lam_rule: float
    lam: float
    step: float
    retries: int
    active_bounds: list[str]
    predicted_chi2: float  # chi-square decrease the undamped linear model promises at this iteration
    lcurve: dict = field(repr=False)


@dataclass(frozen=True)
class IdentificationResult:
    """Identified values (the MAP, or the maximum-likelihood fit without a prior) with their posterior
    standard deviations and the diagnostics needed to trust them."""

    names: list[str]
    values: np.ndarray
    initial: np.ndarray
    std: np.ndarray
    correlation: np.ndarray
    covariance: np.ndarray  # posterior covariance in the parameters' units
    prior_std: np.ndarray  # inf where there is no prior information
    data_share: np.ndarray  # 1 - posterior variance / prior variance (1 without a prior)
    singular_values: np.ndarray
    undetermined: list[str]
    prior_dominated: list[str]
    status: Status
    termination: Termination
    iterations: int
    simulations: int
    wall_time: float
    cost: float  # the objective: negative log posterior up to a constant
    chi2: float  # the weighted data residual's squared norm
    channels: list[list[str]]
    noise_estimate: list[dict[str, float]]
    fit_test: FitTest
    model_error: ModelError
    restarts: int
    fitted: list[np.ndarray] = field(repr=False)
    history: list[Iteration] = field(repr=False)
    at_bounds: list[str] = field(default_factory=list)
    bounds: list[tuple[float, float]] = field(default_factory=list)  # of each parameter, for the intervals
    profiles: dict[str, dict] = field(default_factory=dict)  # marginals profiled where the Gaussian fails
    noise_model: list[dict[str, dict]] = field(default_factory=list)  # per record and channel: AR order and phi
    screening: Screening | None = None  # the data checks around the fit (hysid.screening)
    far_from_prior: list[str] = field(default_factory=list)  # an order of magnitude or more from the prior's mean
    uncertain: list[str] = field(default_factory=list)  # a posterior std larger than the value
    provenance: dict = field(default_factory=dict)  # what makes the result reproducible (hysid.provenance)
    start: dict = field(default_factory=dict)  # where the start came from when drawn from the records (hysid.start)

    @property
    def converged(self) -> bool:
        """Whether the status is a converged one (CONVERGED or BEST_FIT)."""
        return self.status in CONVERGED_STATUSES

    @property
    def reason(self) -> str:
        """The status's message with what shows it, and the optimizer's stop, from the tables."""
        t = self.fit_test
        if self.status == Status.INCONSISTENT:
            return f"{STATUS_MESSAGES[self.status]}: {self.termination.message}"
        if self.status in (Status.ITERATION_LIMIT, Status.STUCK):
            return f"{STATUS_MESSAGES[self.status]}: {self.termination.message}"
        if self.status == Status.CONVERGED:
            return f"{STATUS_MESSAGES[self.status]}; the optimizer's stop: {self.termination.message}"
        analysis = t.residuals.summary() if t.residuals is not None else \
            f"{t.test}: {t.statistic:.3g} > {t.threshold:.3g}"
        return (f"{STATUS_MESSAGES[self.status]} ({analysis}; {self.restarts} restarts); the optimizer's stop: "
                f"{self.termination.message}")

    @property
    def parameters(self) -> dict[str, float]:
        """Identified values by FMU name."""
        return dict(zip(self.names, map(float, self.values)))

    @property
    def flags(self) -> dict[str, list[str]]:
        """Per parameter: "prior-dominated" (data share below the threshold), "undetermined" (no prior and a
        relative std above the threshold), "at-bound", "far-from-prior" (an order of magnitude or more from the
        prior's mean), "std-exceeds-value"."""
        out: dict[str, list[str]] = {}
        for n in self.names:
            out[n] = [label for label, group in (("prior-dominated", self.prior_dominated),
                                                 ("undetermined", self.undetermined), ("at-bound", self.at_bounds),
                                                 ("far-from-prior", self.far_from_prior),
                                                 ("std-exceeds-value", self.uncertain))
                      if n in group]
        return out

    @property
    def collapsed(self) -> list[str]:
        """Parameters an engineer must not take as found, whatever their data share: driven to a bound, an order of
        magnitude or more from the prior, or with a std larger than the value."""
        # a stiffness or damping at its lower bound of zero: no structure that stands; alpha or n at a bound is a
        # value (a linear story, a sharp yield)
        zero = [n for n, (lo, _) in zip(self.names, self.bounds or [(None, None)] * len(self.names))
                if n in self.at_bounds and n.split("[")[0] in ("k", "c") and lo is not None and
                self.values[self.names.index(n)] <= lo]
        return [n for n in self.names if n in zero or n in self.far_from_prior or n in self.uncertain]

    def interval(self, name: str, level: float = 0.95) -> tuple[float, float]:
        """Central credible interval of a parameter (95 % by default): the Gaussian posterior restricted to
        the parameter's bounds (a truncated normal), so that an estimate near a bound such as n >= 1 gets
        the skewed interval it has, not a symmetric one reaching past the bound."""
        j = self.names.index(name)
        if name in self.profiles and level == 0.95:
            return tuple(self.profiles[name]["interval"])
        return credible_interval(float(self.values[j]), float(self.std[j]),
                                 self.bounds[j] if self.bounds else (-math.inf, math.inf), level)

    def to_dict(self) -> dict:
        """JSON-ready summary: parameters, std, data share, flags, status, and the diagnostics."""
        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None
        return {
            "parameters": {n: float(v) for n, v in zip(self.names, self.values)},
            "std": {n: num(s) for n, s in zip(self.names, self.std)},
            "interval": {n: [num(v) for v in self.interval(n)] for n in self.names},
            "prior_std": {n: num(s) for n, s in zip(self.names, self.prior_std)},
            "data_share": {n: float(s) for n, s in zip(self.names, self.data_share)},
            "flags": self.flags,
            "initial": {n: float(v) for n, v in zip(self.names, self.initial)},
            "converged": self.converged,
            "status": int(self.status),
            "status_name": self.status.name.lower(),
            "reason": self.reason,
            "iterations": self.iterations,
            "simulations": self.simulations,
            "wall_time": self.wall_time,
            "cost": self.cost,
            "chi2": self.chi2,
            "undetermined": self.undetermined,
            "prior_dominated": self.prior_dominated,
            "singular_values": [float(s) for s in self.singular_values],
            "correlation": [[num(c) for c in row] for row in self.correlation],
            "covariance": [[num(c) for c in row] for row in self.covariance],
            "noise_estimate": self.noise_estimate,
            "noise_model": self.noise_model,
            "fit_test": self.fit_test.to_dict(),
            "model_error": self.model_error.to_dict(),
            "restarts": self.restarts,
            "profiles": self.profiles,
            "history": [{k: v for k, v in asdict(h).items() if k != "lcurve"} for h in self.history],
            "screening": None if self.screening is None else self.screening.to_dict(),
            "collapsed": self.collapsed,
            "provenance": self.provenance,
            "start": self.start,
        }

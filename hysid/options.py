"""Options of the identification: every number that steers the loop, with its default."""

from __future__ import annotations

import math
from dataclasses import dataclass

from hysid.noise import DEFAULT_NOISE_MODEL, MAX_ORDER, NOISE_MODELS
from hysid.regularization import RULES

#: how the loop's sensitivities are computed: "exact" (the FMU integrates them with the state), or finite
#: differences "forward", "central", or "auto" (forward until the steps fall below auto_switch, then central)
DIFFERENCES = ("exact", "auto", "forward", "central")


@dataclass
class Options:
    """How to identify; every number that steers the loop, with its default.

    Stopping, all in chi-square units (the weighted data residual's squared norm, the noise variance
    being 1): converged when the undamped (Gauss-Newton) linear model of the posterior objective
    predicts a decrease below `chi2_tol` (a decrease that small cannot be told from noise); or when the
    last `stall_window` steps together lowered it by less than `stall_chi2`; or when an accepted step
    changes no scaled parameter by more than `xtol`, or lowers it by less than `ftol`; or when no step
    lowers it (lambda raised `max_retries` times) and either the residual is orthogonal to every
    sensitivity column within `gtol` (max_j |J_j . r| / (|J_j| |r|), MINPACK's measure) or its RMS is
    below `floor` times the data's (noise-free data fitted to round-off). With `effective_samples` the stall's
    tolerance, and the restarts' agreement, count in the residual's independent samples (a residual that is not white
    holds fewer: Fit.sample_overlap).

    A fit whose residual is more than white noise (the residual test) is either a local minimum or the
    best fit of a model that does not describe the data exactly. Restarts from draws of the prior tell
    them apart: two starts that reach the same objective (within `agree_cost`, every parameter within
    `agree_std` posterior std) have found the best fit; at most `restarts` of them. With
    `noise_model` "ar" a fit whose residual is not white keeps its estimate, and its covariance is that of
    an AR noise model per channel (order by BIC, at most `ar_max_order`; the sandwich of hysid.noise).
    With `screen` the data are checked before and after the fit (hysid.screening), at level `screen_alpha`.
    """

    lambda_rule: str = "lcurve"  # "lcurve", "gcv" or "fixed"
    lambda_value: float | None = None  # for "fixed"
    differences: str = "exact"  # the sensitivities: "exact", "forward", "central" or "auto" (DIFFERENCES)
    auto_switch: float = 1e-2  # largest scaled step below which "auto" turns to central differences
    fd_step: float | None = None  # relative step of the scaled parameters (default by `differences`)
    max_iterations: int = 50
    xtol: float = 1e-10
    ftol: float = 1e-8  # chi-square units
    gtol: float = 1e-6
    chi2_tol: float = 1e-2  # converged when even the undamped step would lower chi-square by less
    floor: float = 1e-9  # a residual this small relative to the data is the model's round-off
    stall_window: int = 5  # ... or when the last this many steps together lowered it by less than
    stall_chi2: float = 0.05  # this
    effective_samples: bool = True  # the stall and the agreement in the residual's independent samples
    max_retries: int = 16  # lambda x 4 per retry
    adapt_lambda: bool = True  # damp less than the rule where the gain ratio allows (see identify)
    max_step: float = 1.0  # largest change of a scaled parameter in one iteration, relative to max(|theta|, 1)
    geodesic: bool = True  # second-order (geodesic acceleration) correction of each step, one more run
    geodesic_ratio: float = 0.75  # a step whose correction exceeds this fraction of it is refused
    geodesic_min_step: float = 1e-3  # smaller steps are in the quadratic regime: no correction
    undetermined_rse: float = 0.10  # without a prior: flag parameters whose relative standard error exceeds this
    prior_dominated: float = 0.5  # flag parameters whose data share is below this
    noise_floor: float = 1e-12  # an estimated noise std never falls below this fraction of its channel's RMS
    fit_alpha: float = 1e-3  # the residual analysis calls a correct model's residual more than noise this often
    exact_fit: float = 1e-5  # a residual below this fraction of the data is an exact fit: no residual test
    continuation: float = 1.0  # first window [s] of the warm-up fits on the records' first seconds (0: none)
    restarts: int = 3  # at most this many restarts from draws of the prior, to tell a local minimum from model error
    agree_cost: float = 1.0  # two fits agree when their objectives differ by less than this ...
    agree_std: float = 1.0  # ... and no parameter by more than this many posterior std
    noise_model: str = DEFAULT_NOISE_MODEL  # "white", or "ar": an AR(p) noise model per channel where it is not white
    ar_max_order: int = MAX_ORDER  # the highest AR order the noise model's order selection tries
    restart_spread: float = 0.3  # without a prior, restarts are drawn this far (relative, uniform) off the start
    profile: tuple[str, ...] = ("n",)  # kinds whose marginal is profiled where the Gaussian fails (hysid.profile)
    profile_share: tuple[float, float] = (0.05, 0.995)  # ... when their data share lies in between
    screen: bool = True  # the data checks around the fit (hysid.screening)
    screen_alpha: float = 1e-3  # their level: data that the input produced are refused this often
    seed: int = 0  # of the restart draws
    workers: int = 1
    hmax: float | None = None
    max_steps: int | None = None  # the FMU's work limit per simulation (None: its own, maxSteps)
    input: str | None = None  # the simulator's input reconstruction (None: the simulator's default)
    progress: bool = False

    def __post_init__(self) -> None:
        if self.lambda_rule not in RULES:
            raise ValueError(f"lambda_rule must be one of {RULES}, not {self.lambda_rule!r}")
        if self.lambda_rule == "fixed" and (self.lambda_value is None or not self.lambda_value >= 0):
            raise ValueError("lambda_rule 'fixed' needs lambda_value >= 0")
        if self.noise_model not in NOISE_MODELS:
            raise ValueError(f"noise_model must be one of {NOISE_MODELS}, not {self.noise_model!r}")
        if self.differences not in DIFFERENCES:
            raise ValueError(f"sensitivities (differences) must be one of {DIFFERENCES}, not {self.differences!r}")
        for name in ("max_iterations", "stall_window", "workers"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"{name} must be an integer >= 1, not {getattr(self, name)!r}")
        for name in ("max_retries", "restarts", "ar_max_order"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be an integer >= 0, not {getattr(self, name)!r}")
        if not (math.isfinite(self.continuation) and self.continuation >= 0):
            raise ValueError(f"continuation must be a number of seconds >= 0, not {self.continuation!r}")
        for name in ("auto_switch", "xtol", "ftol", "gtol", "chi2_tol", "floor", "stall_chi2", "max_step",
                     "geodesic_ratio", "geodesic_min_step", "undetermined_rse", "noise_floor", "exact_fit",
                     "restart_spread", "agree_cost", "agree_std"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, not {v!r}")
        for name in ("fit_alpha", "screen_alpha"):
            if not 0 < getattr(self, name) < 1:
                raise ValueError(f"{name} must lie in (0, 1), not {getattr(self, name)!r}")
        lo, hi = self.profile_share
        if not 0 <= lo < hi <= 1:
            raise ValueError(f"profile_share must be (low, high) with 0 <= low < high <= 1, not {self.profile_share!r}")
        if not 0 <= self.prior_dominated <= 1:
            raise ValueError(f"prior_dominated must lie in [0, 1], not {self.prior_dominated!r}")
        if self.fd_step is not None and not (math.isfinite(self.fd_step) and self.fd_step > 0):
            raise ValueError(f"fd_step must be a positive number, not {self.fd_step!r}")
        if self.max_steps is not None and not (isinstance(self.max_steps, int) and self.max_steps >= 1):
            raise ValueError(f"max_steps must be an integer >= 1, not {self.max_steps!r}")
        if self.hmax is not None and not (math.isfinite(self.hmax) and self.hmax > 0):
            raise ValueError(f"hmax must be a positive number, not {self.hmax!r}")

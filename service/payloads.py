"""What a config and a record mean, checked after the schema: the building, the names, bounds and
noise as an identification would check them, and the work a record asks for against the limits."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import cache

import numpy as np

from hysid.building import OUTPUT_ARRAYS, Building, BuildingError, Masses, parse_name
from hysid.noise import DEFAULT_NOISE_MODEL
from hysid.options import Options
from hysid.problem import DEFAULT_PRIOR, MIN_SAMPLES, Prior, Problem, ProblemError, parse_prior
from hysid.records import GroundMotion, RecordError
from hysid.sequential import BLOCK, MonitorSettings
from hysid_service.schema import SCHEMA_VERSION, Limits, SchemaError, check_covariates, limit_error, validate

#: the service's defaults for following a structure record by record (README, "The zenoh service"): a
#: random walk of 0.1 % per record, and a stiffness-loss test that errs once in 1000 records
FORGETTING = 0.001
ALERT_RATE = 0.001


@cache
def default_hmax() -> float:
    """The FMU's largest internal step [s] (DEFAULT_HMAX of fmu/config.h): sets a record's least steps."""
    from hysid.fmuconfig import config_number
    return config_number("DEFAULT_HMAX")


#: the parameter arrays a config of masses alone may bound: those a start drawn from the records identifies
DRAWN_ARRAYS = ("k", "c", "alpha", "beta", "gamma", "n")


@dataclass
class Config:
    """A structure's registration: building (initial guesses, or the masses alone: the model drawn from the first
    record), what to identify (empty with masses alone: chosen at the first record) from which channels."""

    building: Building | Masses
    identify: list[str]
    measured: list[str]
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    noise: dict[str, float] = field(default_factory=dict)
    lambda_rule: str = "lcurve"
    prior: object = DEFAULT_PRIOR  # as given: see hysid.problem.parse_prior
    forgetting: float = FORGETTING
    alert_rate: float = ALERT_RATE
    block: int = BLOCK
    input: str = "cubic"
    noise_model: str = DEFAULT_NOISE_MODEL
    amplitude_guard: bool = True

    @property
    def from_records(self) -> bool:
        """Whether the config gives the masses alone: the model and its prior are drawn from the first record."""
        return isinstance(self.building, Masses)

    @property
    def settings(self) -> MonitorSettings:
        """How the structure is followed record by record (hysid.sequential.MonitorSettings)."""
        return MonitorSettings(prior=self.prior, forgetting=self.forgetting, alert_rate=self.alert_rate,
                               block=self.block, noise_model=self.noise_model, input=self.input, bounds=self.bounds,
                               noise=self.noise, amplitude_guard=self.amplitude_guard,
                               options=Options(lambda_rule=self.lambda_rule))

    def to_json(self) -> dict:
        """The config as stored and served (an infinite bound is null; no prior with masses alone: it is drawn)."""
        building = {"m": self.building.m.tolist()} if self.from_records else self.building.to_dict()
        out = {"schema": SCHEMA_VERSION, "building": building, "identify": self.identify, "measured": self.measured,
               "bounds": {k: [v if math.isfinite(v) else None for v in b] for k, b in self.bounds.items()},
               "noise": self.noise, "lambda": self.lambda_rule, "prior": self.prior, "forgetting": self.forgetting,
               "alert_rate": self.alert_rate, "block": self.block, "input": self.input,
               "noise_model": self.noise_model, "amplitude_guard": self.amplitude_guard}
        if self.from_records:
            del out["prior"]
        return out

    def initial_prior(self) -> Prior | None:
        """The structure's prior before any record: centred on the building's values (None with masses alone:
        hysid.start.data_prior of the parameters the first record chooses)."""
        if self.from_records:
            return None
        values = np.array([self.building.parameters()[n] for n in self.identify])
        return parse_prior(self.prior, self.identify, values)

    def model_key(self) -> str:
        """What a posterior depends on (building, names, bounds, prior): a config that changes it starts the
        structure's history afresh; forgetting, alert rate, block, input, noise model and amplitude guard do not."""
        j = self.to_json()
        return json.dumps({k: j.get(k) for k in ("building", "identify", "measured", "bounds", "noise", "prior")},
                          sort_keys=True)


def parse_config(data, limits: Limits) -> Config:
    """Check a config fully: the schema, then the building, names, bounds and noise as an identification
    would, with a dummy record of the right shape."""
    validate(data, "config")
    b = data["building"]
    levels = len(b["m"])
    if levels > limits.max_levels:
        raise limit_error(f"config: a building of {levels} levels", "max_levels", limits.max_levels)
    if len(data["measured"]) > limits.max_channels:
        raise limit_error(f"config: {len(data['measured'])} measured channels", "max_channels", limits.max_channels)
    masses = set(b) == {"m"}
    try:
        building = Masses(np.asarray(b["m"], float)) if masses else Building.from_dict(b)
        stand_in = _stand_in(building) if masses else building  # the masses checked as the model checks them
    except BuildingError as exc:
        raise SchemaError(f"config: building: {exc}") from None
    # null is an unbounded side: JSON has no infinity
    bounds = {k: (-math.inf if lo is None else float(lo), math.inf if hi is None else float(hi))
              for k, (lo, hi) in (data.get("bounds") or {}).items()}
    noise = {k: float(v) for k, v in (data.get("noise") or {}).items()}
    cfg = Config(building, list(data.get("identify") or []), list(data["measured"]), bounds, noise,
                 data.get("lambda", "lcurve"), None if masses else data.get("prior", DEFAULT_PRIOR),
                 float(data.get("forgetting", FORGETTING)), float(data.get("alert_rate", ALERT_RATE)),
                 int(data.get("block", BLOCK)), data.get("input", "cubic"),
                 data.get("noise_model", DEFAULT_NOISE_MODEL), bool(data.get("amplitude_guard", True)))
    dummy = GroundMotion(np.zeros(MIN_SAMPLES), 0.01)  # a record of the fewest samples a fit takes
    try:
        for name in cfg.measured:
            parse_name(name, building.levels, OUTPUT_ARRAYS)
        if masses:
            _check_from_records(data, cfg)
        # the channels and noise levels (and for a full building the names, bounds and prior) as an identification
        # checks them; with masses alone the parameters are chosen at the first record
        Problem.create(stand_in, dummy, {c: np.ones(MIN_SAMPLES) for c in cfg.measured},
                       ["k[1]"] if masses else cfg.identify, None if masses else cfg.bounds, cfg.noise or None,
                       prior=None if masses else cfg.prior)
    except (BuildingError, ProblemError) as exc:
        raise SchemaError(f"config: {exc}") from None
    return cfg


def model_building(config: dict, estimate: dict | None) -> Building:
    """The building whose values a structure's estimates are: the config's (`config` as to_json gives it), or with
    masses alone the one drawn from the first record, which every estimate's `start` carries; BuildingError before
    the first estimate of masses alone."""
    if set(config["building"]) != {"m"}:
        return Building.from_dict(config["building"])
    drawn = ((estimate or {}).get("start") or {}).get("building")
    if drawn is None:
        raise BuildingError("the structure's config gives the masses alone: its model is drawn from its first "
                            "record, and no estimate has one yet")
    return Building.from_dict(drawn)


def _stand_in(masses: Masses) -> Building:
    """A linear building of these masses, for the checks that need a whole one (the model refuses bad masses)."""
    ones = np.ones(masses.levels)
    return Building(m=masses.m, k=ones, c=ones, alpha=ones, beta=0 * ones, gamma=0 * ones, n=ones)


def _check_from_records(data: dict, cfg: Config) -> None:
    """What a config of masses alone may say: the start drawn from the records needs absolute accelerations
    a[i] and chooses the parameters and the prior itself; bounds name parameters it may choose."""
    if cfg.identify:
        raise SchemaError("config.building: the masses alone draw the model from the records, which choose the "
                          "parameters: leave identify out (or empty), or give every parameter array")
    if "prior" in data:
        raise SchemaError("config.prior: the masses alone draw the start from the records, whose prior is fixed "
                          "(none on k, c, beta, gamma; alpha 0.5 +- 0.3, n 2 +- 1): leave prior out, or give every "
                          "parameter array")
    others = [c for c in cfg.measured if not c.startswith("a[")]
    if others:
        raise SchemaError(f"config.measured: the masses alone draw the model from absolute accelerations a[i] "
                          f"only, not {others}")
    for name, (lo, hi) in cfg.bounds.items():
        parse_name(name, cfg.building.levels, DRAWN_ARRAYS)
        if not lo < hi:
            raise SchemaError(f"config.bounds: {name} needs lower < upper, got [{lo:g}, {hi:g}]")


@dataclass
class Record:
    """A validated record: ground acceleration and measured channels at the same samples, and the covariates its
    data box sent with it (name -> value, in the box's units; empty when it sent none)."""

    record_id: str
    dt: float
    t0: float
    ag: np.ndarray
    channels: dict[str, np.ndarray]
    covariates: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict:
        """The record as stored and served; `covariates` only when there are some, so that a record without them
        is stored (and its content hash, which tells a re-send from a conflict, made) as before they existed."""
        out = {"schema": SCHEMA_VERSION, "record_id": self.record_id, "dt": self.dt, "t0": self.t0,
               "ag": self.ag.tolist(), "channels": {k: v.tolist() for k, v in self.channels.items()}}
        if self.covariates:
            out["covariates"] = dict(self.covariates)
        return out

    def ground_motion(self) -> GroundMotion:
        return GroundMotion(self.ag, self.dt, self.record_id, self.t0)


def simulation_steps(samples: int, dt: float, hmax: float | None = None) -> int:
    """The least internal steps of one simulation of a record: the FMU's step control takes at least
    ceil(dt / hmax) in each sample interval (more where the tolerance or a stiff story asks, up to the
    FMU's own maxSteps, which refuses the simulation beyond)."""
    return (samples - 1) * math.ceil(dt / (hmax or default_hmax()) - 1e-9)


def _finite(values: list, what: str, limits: Limits) -> np.ndarray:
    if len(values) > limits.max_samples:
        raise limit_error(f"{what} has {len(values)} samples", "max_samples", limits.max_samples)
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):  # 1e400 is valid JSON and becomes inf
        raise SchemaError(f"{what} holds a non-finite number")
    return arr


def parse_record(data, config: Config, limits: Limits, validated: bool = False) -> Record:
    """Check a record: the schema (unless `validated`), the structure's channels, its covariates
    (schema.check_covariates, at most limits.max_covariates), and the work it asks."""
    if not validated:
        validate(data, "record")
    rid, dt, t0 = data["record_id"], float(data["dt"]), float(data.get("t0", 0.0))
    if not (math.isfinite(dt) and math.isfinite(t0)):
        raise SchemaError(f"record {rid}: dt and t0 must be finite numbers")
    if len(data["channels"]) > limits.max_channels:
        raise limit_error(f"record {rid}: {len(data['channels'])} channels", "max_channels", limits.max_channels)
    ag = _finite(data["ag"], f"record {rid}: ag", limits)
    if ag.size < MIN_SAMPLES:  # refused now, not stored and then failed by its fit
        raise SchemaError(f"record {rid}: {ag.size} samples; a record is identified from at least {MIN_SAMPLES}")
    duration = (ag.size - 1) * dt
    if duration > limits.max_duration:
        raise limit_error(f"record {rid}: {duration:g} s of record ({ag.size} samples every {dt:g} s)",
                          "max_duration", limits.max_duration)
    steps = simulation_steps(ag.size, dt)
    if steps > limits.max_steps:
        raise limit_error(f"record {rid}: at least {steps} internal steps per simulation ({ag.size - 1} "
                          f"intervals of {dt:g} s in steps of at most hmax = {default_hmax():g} s)", "max_steps",
                          limits.max_steps)
    # a record stored before covariates existed has none
    covariates = check_covariates(data.get("covariates", {}), f"record {rid}", limits.max_covariates)
    channels = {}
    for name, values in data["channels"].items():
        if name not in config.measured:
            raise SchemaError(f"record {rid}: channel {name!r} is not among the structure's measured "
                              f"channels {config.measured}")
        arr = _finite(values, f"record {rid}: channel {name}", limits)
        if arr.size != ag.size:
            raise SchemaError(f"record {rid}: channel {name} has {arr.size} samples, ag has {ag.size}")
        channels[name] = arr
    missing = [c for c in config.measured if c not in channels]
    if missing:
        raise SchemaError(f"record {rid}: channels {missing} are missing")
    try:
        GroundMotion(ag, dt, rid, t0)
    except RecordError as exc:
        raise SchemaError(f"record {rid}: {exc}") from None
    return Record(rid, dt, t0, ag, channels, covariates)

"""What a config and a record mean, checked after the schema: the building, the names, bounds and
noise as an identification would check them, and the work a record asks for against the limits."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import cache

import numpy as np

from hysid.building import OUTPUT_ARRAYS, Building, BuildingError, parse_name
from hysid.noise import DEFAULT_NOISE_MODEL
from hysid.options import Options
from hysid.problem import DEFAULT_PRIOR, Prior, Problem, ProblemError, parse_prior
from hysid.records import GroundMotion, RecordError
from hysid.sequential import BLOCK, MonitorSettings
from hysid_service.schema import SCHEMA_VERSION, Limits, SchemaError, limit_error, validate

#: the service's defaults for following a structure record by record (README, "The zenoh service"): a
#: random walk of 0.1 % per record, and a stiffness-loss test that errs once in 1000 records
FORGETTING = 0.001
ALERT_RATE = 0.001


@cache
def default_hmax() -> float:
    """The FMU's largest internal RK4 step [s] (DEFAULT_HMAX of fmu/config.h): sets a record's steps."""
    from hysid.fmuconfig import config_number
    return config_number("DEFAULT_HMAX")


@dataclass
class Config:
    """A structure's registration: building (initial guesses), what to identify from which channels."""

    building: Building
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

    @property
    def settings(self) -> MonitorSettings:
        """How the structure is followed record by record (hysid.sequential.MonitorSettings)."""
        return MonitorSettings(prior=self.prior, forgetting=self.forgetting, alert_rate=self.alert_rate,
                               block=self.block, noise_model=self.noise_model, input=self.input, bounds=self.bounds,
                               noise=self.noise, options=Options(lambda_rule=self.lambda_rule))

    def to_json(self) -> dict:
        """The config as stored and served (an infinite bound is null)."""
        return {"schema": SCHEMA_VERSION, "building": self.building.to_dict(), "identify": self.identify,
                "measured": self.measured,
                "bounds": {k: [v if math.isfinite(v) else None for v in b] for k, b in self.bounds.items()},
                "noise": self.noise, "lambda": self.lambda_rule, "prior": self.prior, "forgetting": self.forgetting,
                "alert_rate": self.alert_rate, "block": self.block, "input": self.input,
                "noise_model": self.noise_model}

    def initial_prior(self) -> Prior | None:
        """The structure's prior before any record: centred on the building's values."""
        values = np.array([self.building.parameters()[n] for n in self.identify])
        return parse_prior(self.prior, self.identify, values)

    def model_key(self) -> str:
        """What a posterior depends on (building, names, bounds, prior): a config that changes it starts
        the structure's history afresh; forgetting, alert rate, block, input and noise model do not."""
        j = self.to_json()
        return json.dumps({k: j[k] for k in ("building", "identify", "measured", "bounds", "noise", "prior")},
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
    try:
        building = Building.from_dict(b)
    except BuildingError as exc:
        raise SchemaError(f"config: building: {exc}") from None
    # null is an unbounded side: JSON has no infinity
    bounds = {k: (-math.inf if lo is None else float(lo), math.inf if hi is None else float(hi))
              for k, (lo, hi) in (data.get("bounds") or {}).items()}
    noise = {k: float(v) for k, v in (data.get("noise") or {}).items()}
    cfg = Config(building, list(data["identify"]), list(data["measured"]), bounds, noise,
                 data.get("lambda", "lcurve"), data.get("prior", DEFAULT_PRIOR),
                 float(data.get("forgetting", FORGETTING)), float(data.get("alert_rate", ALERT_RATE)),
                 int(data.get("block", BLOCK)), data.get("input", "cubic"),
                 data.get("noise_model", DEFAULT_NOISE_MODEL))
    dummy = GroundMotion(np.zeros(3), 0.01)
    try:
        for name in cfg.measured:
            parse_name(name, building.levels, OUTPUT_ARRAYS)
        Problem.create(building, dummy, {c: np.ones(3) for c in cfg.measured}, cfg.identify, cfg.bounds,
                       cfg.noise or None, prior=cfg.prior)
    except (BuildingError, ProblemError) as exc:
        raise SchemaError(f"config: {exc}") from None
    return cfg


@dataclass
class Record:
    """A validated record: ground acceleration and measured channels at the same samples."""

    record_id: str
    dt: float
    t0: float
    ag: np.ndarray
    channels: dict[str, np.ndarray]

    def to_json(self) -> dict:
        return {"schema": SCHEMA_VERSION, "record_id": self.record_id, "dt": self.dt, "t0": self.t0,
                "ag": self.ag.tolist(), "channels": {k: v.tolist() for k, v in self.channels.items()}}

    def ground_motion(self) -> GroundMotion:
        return GroundMotion(self.ag, self.dt, self.record_id, self.t0)


def simulation_steps(samples: int, dt: float, hmax: float | None = None) -> int:
    """RK4 steps of one simulation of a record: each sample interval in equal substeps of at most hmax."""
    return (samples - 1) * math.ceil(dt / (hmax or default_hmax()) - 1e-9)


def _finite(values: list, what: str, limits: Limits) -> np.ndarray:
    if len(values) > limits.max_samples:
        raise limit_error(f"{what} has {len(values)} samples", "max_samples", limits.max_samples)
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):  # 1e400 is valid JSON and becomes inf
        raise SchemaError(f"{what} holds a non-finite number")
    return arr


def parse_record(data, config: Config, limits: Limits, validated: bool = False) -> Record:
    """Check a record: the schema (unless `validated`), the structure's channels, and the work it asks."""
    if not validated:
        validate(data, "record")
    rid, dt, t0 = data["record_id"], float(data["dt"]), float(data.get("t0", 0.0))
    if not (math.isfinite(dt) and math.isfinite(t0)):
        raise SchemaError(f"record {rid}: dt and t0 must be finite numbers")
    if len(data["channels"]) > limits.max_channels:
        raise limit_error(f"record {rid}: {len(data['channels'])} channels", "max_channels", limits.max_channels)
    ag = _finite(data["ag"], f"record {rid}: ag", limits)
    duration = (ag.size - 1) * dt
    if duration > limits.max_duration:
        raise limit_error(f"record {rid}: {duration:g} s of record ({ag.size} samples every {dt:g} s)",
                          "max_duration", limits.max_duration)
    steps = simulation_steps(ag.size, dt)
    if steps > limits.max_steps:
        raise limit_error(f"record {rid}: {steps} RK4 steps per simulation ({ag.size - 1} intervals of {dt:g} s "
                          f"in substeps of at most hmax = {default_hmax():g} s)", "max_steps", limits.max_steps)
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
    return Record(rid, dt, t0, ag, channels)

"""Wire protocol: key space, JSON payloads, schema version, limits; every check names what is wrong."""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field

import numpy as np

from hysid.building import OUTPUT_ARRAYS, Building, BuildingError, parse_name
from hysid.problem import Problem, ProblemError
from hysid.records import GroundMotion, RecordError

SCHEMA_VERSION = 1
PREFIX = "hysid"
#: a structure name is one key chunk: no '/', '*', '$', '?', '#', and not starting with '_' or '@'
STRUCTURE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
ALIVE = f"{PREFIX}/_alive"  # liveliness tokens of running services: hysid/_alive/<instance>

#: JSON Schema (draft 2020-12) of the payloads, published in the README
JSON_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "https://hysid.invalid/schema/1",
    "$defs": {
        "samples": {"type": "array", "items": {"type": "number"}, "minItems": 2},
        "config": {
            "type": "object",
            "required": ["building", "identify", "measured"],
            "properties": {
                "schema": {"const": SCHEMA_VERSION},
                "building": {"type": "object", "description": "FMU parameter arrays m, k, c, alpha, beta, "
                             "gamma, n (and optional A): the initial guesses"},
                "identify": {"type": "array", "items": {"type": "string"}, "minItems": 1},
                "measured": {"type": "array", "items": {"type": "string"}, "minItems": 1},
                "bounds": {"type": "object", "additionalProperties": {"type": "array", "minItems": 2,
                                                                        "maxItems": 2}},
                "noise": {"type": "object", "additionalProperties": {"type": "number"}},
                "lambda": {"enum": ["lcurve", "gcv"]},
                "alert_drop": {"type": "number", "exclusiveMinimum": 0, "exclusiveMaximum": 1,
                               "description": "alert when a story stiffness falls by more than this fraction "
                                              "of its first estimate, outside the 95 % interval (default 0.1)"},
            },
            "additionalProperties": False,
        },
        "record": {
            "type": "object",
            "required": ["record_id", "dt", "ag", "channels"],
            "properties": {
                "schema": {"const": SCHEMA_VERSION},
                "record_id": {"type": "string", "minLength": 1, "maxLength": 128},
                "dt": {"type": "number", "exclusiveMinimum": 0},
                "t0": {"type": "number"},
                "ag": {"$ref": "#/$defs/samples", "description": "ground acceleration [m/s2]"},
                "channels": {"type": "object", "additionalProperties": {"$ref": "#/$defs/samples"}},
            },
            "additionalProperties": False,
        },
        "chunk": {
            "type": "object",
            "required": ["record_id", "index", "count", "dt", "ag", "channels"],
            "properties": {
                "schema": {"const": SCHEMA_VERSION},
                "record_id": {"type": "string"},
                "index": {"type": "integer", "minimum": 0},
                "count": {"type": "integer", "minimum": 1},
                "dt": {"type": "number", "exclusiveMinimum": 0},
                "t0": {"type": "number"},
                "ag": {"type": "array", "items": {"type": "number"}},
                "channels": {"type": "object"},
            },
        },
    },
}


class SchemaError(ValueError):
    """A payload the service refuses; the message says why."""


@dataclass(frozen=True)
class Limits:
    """What the service accepts; each refusal names the limit and its value."""

    max_payload: int = 8 * 1024 * 1024  # bytes
    max_samples: int = 200_000  # per channel of a record
    max_channels: int = 64
    max_structures: int = 1000
    max_chunks: int = 10_000  # per streamed record
    rate_limit: float = 0.0  # records per second per client (0: no limit); burst of twice that


def key(structure: str, *parts: str) -> str:
    """hysid/<structure>/<parts...>"""
    return "/".join([PREFIX, structure, *parts])


def structure_of(key_expr: str) -> str:
    """The structure named by hysid/<structure>/..., or SchemaError."""
    parts = str(key_expr).split("/")
    if len(parts) < 3 or parts[0] != PREFIX or not STRUCTURE.match(parts[1]):
        raise SchemaError(f"key {key_expr!r} does not name a structure (hysid/<structure>/...; a name is "
                          "letters, digits, '_', '.', '-', starting with a letter or digit)")
    return parts[1]


def _reject_constant(name: str) -> float:
    raise SchemaError(f"{name} is not a number JSON allows; send finite numbers")


def parse_json(payload: bytes | None, limits: Limits, what: str) -> dict:
    """Decode a JSON object, refusing empty, oversized, non-UTF-8, NaN/Infinity and wrong schema versions."""
    if payload is None or len(payload) == 0:
        raise SchemaError(f"{what}: empty payload; a JSON object is expected")
    if len(payload) > limits.max_payload:
        raise SchemaError(f"{what}: payload of {len(payload)} bytes exceeds the limit max_payload = "
                          f"{limits.max_payload} bytes")
    try:
        data = json.loads(payload.decode("utf-8"), parse_constant=_reject_constant)
    except UnicodeDecodeError:
        raise SchemaError(f"{what}: payload is not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise SchemaError(f"{what}: not JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    if not isinstance(data, dict):
        raise SchemaError(f"{what}: a JSON object is expected, got {type(data).__name__}")
    version = data.get("schema", SCHEMA_VERSION)
    if version != SCHEMA_VERSION:
        raise SchemaError(f"{what}: schema version {version!r} is not supported; this service speaks "
                          f"version {SCHEMA_VERSION}")
    return data


def _numbers(values, what: str, limits: Limits) -> np.ndarray:
    if not isinstance(values, list):
        raise SchemaError(f"{what} must be an array of numbers")
    if len(values) > limits.max_samples:
        raise SchemaError(f"{what} has {len(values)} samples, above the limit max_samples = {limits.max_samples}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise SchemaError(f"{what} must hold only numbers")
    arr = np.array(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise SchemaError(f"{what} holds a non-finite number")
    return arr


@dataclass
class Config:
    """A structure's registration: building (initial guesses), what to identify from which channels."""

    building: Building
    identify: list[str]
    measured: list[str]
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    noise: dict[str, float] = field(default_factory=dict)
    lambda_rule: str = "lcurve"
    alert_drop: float = 0.1

    def to_json(self) -> dict:
        return {"schema": SCHEMA_VERSION, "building": self.building.to_dict(), "identify": self.identify,
                "measured": self.measured, "bounds": {k: list(v) for k, v in self.bounds.items()},
                "noise": self.noise, "lambda": self.lambda_rule, "alert_drop": self.alert_drop}


CONFIG_KEYS = set(JSON_SCHEMA["$defs"]["config"]["properties"])
RECORD_KEYS = set(JSON_SCHEMA["$defs"]["record"]["properties"])


def parse_config(data: dict, limits: Limits) -> Config:
    """Check a config object fully (the building, names, bounds and noise as an identification would)."""
    unknown = set(data) - CONFIG_KEYS
    if unknown:
        raise SchemaError(f"config: unknown fields {sorted(unknown)}; allowed {sorted(CONFIG_KEYS)}")
    for name in ("building", "identify", "measured"):
        if name not in data:
            raise SchemaError(f"config: missing field {name!r}")
    if not isinstance(data["building"], dict):
        raise SchemaError("config: 'building' must be an object of parameter arrays")
    try:
        building = Building.from_dict(data["building"])
    except BuildingError as exc:
        raise SchemaError(f"config: building: {exc}") from None
    for name in ("identify", "measured"):
        if not isinstance(data[name], list) or not data[name] or not all(isinstance(v, str) for v in data[name]):
            raise SchemaError(f"config: {name!r} must be a non-empty array of FMU names")
    if len(data["measured"]) > limits.max_channels:
        raise SchemaError(f"config: {len(data['measured'])} measured channels, above the limit max_channels = "
                          f"{limits.max_channels}")
    bounds = data.get("bounds", {}) or {}
    noise = data.get("noise", {}) or {}
    if not isinstance(bounds, dict) or not all(isinstance(v, list) and len(v) == 2 for v in bounds.values()):
        raise SchemaError("config: 'bounds' must map names to [lower, upper]")
    if not isinstance(noise, dict):
        raise SchemaError("config: 'noise' must map channel names to standard deviations")
    rule = data.get("lambda", "lcurve")
    if rule not in ("lcurve", "gcv"):
        raise SchemaError(f"config: 'lambda' must be 'lcurve' or 'gcv', not {rule!r}")
    drop = data.get("alert_drop", 0.1)
    if not isinstance(drop, (int, float)) or not 0 < drop < 1:
        raise SchemaError(f"config: 'alert_drop' must be a fraction between 0 and 1, not {drop!r}")
    cfg = Config(building, list(data["identify"]), list(data["measured"]),
                 {k: (float(a), float(b)) for k, (a, b) in bounds.items()},
                 {k: float(v) for k, v in noise.items()}, rule, float(drop))
    # the same checks an identification will make, now, with a dummy record of the right shape
    dummy = GroundMotion(np.zeros(3), 0.01)
    try:
        for name in cfg.measured:
            parse_name(name, building.levels, OUTPUT_ARRAYS)
        Problem.create(building, dummy, {c: np.ones(3) for c in cfg.measured}, cfg.identify, cfg.bounds,
                       cfg.noise or None)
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


def parse_record(data: dict, config: Config, limits: Limits) -> Record:
    """Check a record against the schema and the structure's config."""
    unknown = set(data) - RECORD_KEYS
    if unknown:
        raise SchemaError(f"record: unknown fields {sorted(unknown)}; allowed {sorted(RECORD_KEYS)}")
    for name in ("record_id", "dt", "ag", "channels"):
        if name not in data:
            raise SchemaError(f"record: missing field {name!r}")
    rid = data["record_id"]
    if not isinstance(rid, str) or not 0 < len(rid) <= 128:
        raise SchemaError("record: 'record_id' must be a string of 1 to 128 characters")
    dt, t0 = data["dt"], data.get("t0", 0.0)
    if not isinstance(dt, (int, float)) or isinstance(dt, bool) or not (math.isfinite(dt) and dt > 0):
        raise SchemaError(f"record {rid}: dt = {dt!r} must be a positive number of seconds")
    if not isinstance(t0, (int, float)) or not math.isfinite(t0):
        raise SchemaError(f"record {rid}: t0 must be a finite number")
    ag = _numbers(data["ag"], f"record {rid}: ag", limits)
    if not isinstance(data["channels"], dict):
        raise SchemaError(f"record {rid}: 'channels' must map channel names to arrays")
    if len(data["channels"]) > limits.max_channels:
        raise SchemaError(f"record {rid}: {len(data['channels'])} channels, above the limit max_channels = "
                          f"{limits.max_channels}")
    channels = {}
    for name, values in data["channels"].items():
        if name not in config.measured:
            raise SchemaError(f"record {rid}: channel {name!r} is not among the structure's measured "
                              f"channels {config.measured}")
        arr = _numbers(values, f"record {rid}: channel {name}", limits)
        if arr.size != ag.size:
            raise SchemaError(f"record {rid}: channel {name} has {arr.size} samples, ag has {ag.size}")
        channels[name] = arr
    missing = [c for c in config.measured if c not in channels]
    if missing:
        raise SchemaError(f"record {rid}: channels {missing} are missing")
    try:
        GroundMotion(ag, float(dt), rid, float(t0))
    except RecordError as exc:
        raise SchemaError(f"record {rid}: {exc}") from None
    return Record(rid, float(dt), float(t0), ag, channels)


def dumps(obj) -> bytes:
    """JSON bytes for the wire (non-finite numbers become null)."""
    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, np.ndarray):
            return clean(x.tolist())
        if isinstance(x, np.floating):
            return clean(float(x))
        if isinstance(x, np.integer):
            return int(x)
        return x
    return json.dumps(clean(obj), separators=(",", ":")).encode()

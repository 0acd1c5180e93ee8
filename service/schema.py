"""Wire protocol: key space, the published JSON Schema and its validation, error codes, limits, zenoh
configs. A data box needs only this module (and zenoh): no identification code, no fmpy."""

from __future__ import annotations

import json
import math
import numbers
import re
from dataclasses import asdict, dataclass, field

import fastjsonschema
import numpy as np
import zenoh

SCHEMA_VERSION = 1
PREFIX = "hysid"
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
#: a structure name is one key chunk: no '/', '*', '$', '?', '#', and not starting with '_' or '@'
STRUCTURE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
ALIVE = f"{PREFIX}/_alive"  # liveliness tokens of running services: hysid/_alive/<instance>
STORES = f"{PREFIX}/_store"  # liveliness tokens of the instances' store: hysid/_store/<store id>/<instance>
STRUCTURES = f"{PREFIX}/_structures"  # query: the structures the store holds (one instance answers)
#: a covariate's name (a record's `covariates`): a lower-case letter, then lower-case letters, digits and '_', at most
#: 32 characters in all
COVARIATE = re.compile(r"^[a-z][a-z0-9_]{0,31}$")
#: the input's covariates the monitor computes from the record itself (its peak ground acceleration, its spectral
#: acceleration): a data box may not send them
COMPUTED_COVARIATES = ("log_pga", "log_sa")

#: error codes of error replies; True where a client should retry later (the record was not stored)
CODES = {
    "bad_request": False,  # the payload is not valid (schema or meaning); the message says what
    "not_found": False,  # unknown structure, no estimate yet
    "limit": False,  # a size or work limit; `limit` names it and its value
    "conflict": False,  # a record id already stored with other data
    "rate_limit": True,  # too many records per second from this client
    "queue_full": True,  # the identification queue is full
    "busy": True,  # the service is shutting down, or the export builders are all busy
    "storage": True,  # the database refused the write (locked, full)
    "internal": False,  # a bug: the message and the service's log say more
}
RETRYABLE = {code for code, retry in CODES.items() if retry}

_samples = {"type": "array", "items": {"type": "number"}, "minItems": 2}
_number_array = {"type": "array", "items": {"type": "number"}, "minItems": 1}
_name_list = {"type": "array", "items": {"type": "string", "minLength": 1, "maxLength": 32}, "minItems": 1}
_covariates = {"type": "object",
               "description": "values the data box sends with the record (a temperature, a humidity, ...), in its own "
                              "units: name -> finite number, regressed on by the monitor; at most max_covariates of "
                              "them (a limit of the service, 16 by default); log_pga and log_sa are computed from the "
                              "record and may not be sent",
               "propertyNames": {"pattern": COVARIATE.pattern, "not": {"enum": list(COMPUTED_COVARIATES)}},
               "additionalProperties": {"type": "number"}}

#: JSON Schema (draft 7) of every payload; published as docs/schema.json and checked at run time
JSON_SCHEMA = {
    "$schema": "http://json-schema.org/draft-07/schema#",
    "$id": "https://hysid.invalid/schema/1",
    "$defs": {
        "samples": _samples,
        "covariates": _covariates,
        "config": {
            "type": "object",
            "required": ["building", "measured"],
            "properties": {
                "schema": {"const": SCHEMA_VERSION},
                "building": {
                    "type": "object", "description": "FMU parameter arrays, one value per level: the initial guesses; "
                                                     "or the masses alone, {\"m\": [kg, ...]}: the model is then "
                                                     "drawn from the structure's first record",
                    "required": ["m"],
                    "properties": {a: _number_array for a in ("m", "k", "c", "alpha", "beta", "gamma", "n", "A")},
                    "additionalProperties": False,
                    # every array but A, or m alone (a JSON Schema condition, so that a building that lacks an
                    # array is refused naming the arrays it lacks)
                    "if": {"maxProperties": 1}, "else": {"required": ["k", "c", "alpha", "beta", "gamma", "n"]},
                },
                "identify": dict(_name_list, minItems=0,
                                 description="parameters by FMU name; omitted or empty with a building of masses "
                                             "alone: chosen at the structure's first record"),
                "measured": _name_list,
                "bounds": {"type": "object", "description": "[lower, upper]; null for an unbounded side",
                           "additionalProperties": {"type": "array", "items": {"type": ["number", "null"]},
                                                    "minItems": 2, "maxItems": 2}},
                "noise": {"type": "object", "description": "noise standard deviation of a channel, in its units",
                          "additionalProperties": {"type": "number", "exclusiveMinimum": 0}},
                "lambda": {"enum": ["lcurve", "gcv"]},
                "prior": {"description": "Gaussian prior centred on the building's values: a relative std for "
                                         "every identified parameter (default 0.3), \"none\", the text "
                                         "\"k[1]=0.3,alpha[1]=+-0.05\" (+-: absolute), or an object name -> "
                                         "relative std (number, or \"30%\") or absolute (\"+-0.05\")",
                          "anyOf": [{"type": "number", "exclusiveMinimum": 0},
                                    {"type": "string", "minLength": 1, "maxLength": 4096},
                                    {"type": "object", "additionalProperties": {
                                        "anyOf": [{"type": "number", "exclusiveMinimum": 0},
                                                  {"type": "string", "minLength": 1, "maxLength": 64}]}}]},
                "amplitude_guard": {"type": "boolean",
                                    "description": "test each record's own estimates against the regression "
                                                   "of the records before it on their amplitude (default true: "
                                                   "docs/method.md)"},
                "forgetting": {"type": "number", "minimum": 0, "maximum": 1,
                               "description": "relative std of a random walk per record of every parameter, so "
                                              "that real change can be followed (default 0.001)"},
                "alert_rate": {"type": "number", "exclusiveMinimum": 0, "maximum": 0.5,
                               "description": "false alarms per record of the stiffness-loss test, over all "
                                              "stories (default 0.001)"},
                "block": {"type": "integer", "minimum": 1, "maximum": 16,
                          "description": "records fitted together before their information is summarized as "
                                         "a Gaussian posterior (default 4)"},
                "input": {"enum": ["cubic", "linear"],
                          "description": "ground acceleration between samples (default cubic)"},
                "noise_model": {"enum": ["white", "ar"],
                                "description": "noise of the channels whose level is not given: white, or ar "
                                               "(an AR(p) model per channel where a fit's residual is not white; "
                                               "default ar)"},
                "alert_drop": {"type": "number", "exclusiveMinimum": 0, "exclusiveMaximum": 1,
                               "description": "no longer used (alerts come from the CUSUM test, see alert_rate); "
                                              "accepted so that configs of earlier versions still load"},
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
                "covariates": {"$ref": "#/$defs/covariates"},
            },
            "additionalProperties": False,
        },
        "chunk": {
            "type": "object",
            "required": ["record_id", "index", "count", "dt", "ag", "channels"],
            "properties": {
                "schema": {"const": SCHEMA_VERSION},
                "record_id": {"type": "string", "minLength": 1, "maxLength": 128},
                "index": {"type": "integer", "minimum": 0},
                "count": {"type": "integer", "minimum": 1},
                "dt": {"type": "number", "exclusiveMinimum": 0},
                "t0": {"type": "number"},
                "ag": {"type": "array", "items": {"type": "number"}, "minItems": 1},
                "channels": {"type": "object", "additionalProperties": {"type": "array", "items": {"type": "number"}}},
                "covariates": {"$ref": "#/$defs/covariates",
                               "description": "the record's covariates, sent with its first chunk (index 0); a later "
                                              "chunk may leave them out or repeat them, not change them"},
            },
            "additionalProperties": False,
        },
        "modal": {
            "type": "object", "description": "published on hysid/<s>/modal for each record stored, before its fit: "
                                             "the record's linear modal estimate from its ground and its absolute "
                                             "accelerations a[i] (hysid.modal), or null and the reason",
            "required": ["structure", "record_id", "modal", "reason"],
            "properties": {
                "structure": {"type": "string"}, "record_id": {"type": "string"},
                "modal": {"anyOf": [{"type": "null"}, {
                    "type": "object", "required": ["modes", "channels", "windows", "notes"],
                    "properties": {
                        "modes": {"type": "array", "description": "ascending frequency; empty where no mode is "
                                                                  "stable (the notes say why)",
                                  "items": {"type": "object", "required": ["frequency", "damping", "shape"],
                                            "properties": {"frequency": {"type": "number", "description": "Hz"},
                                                           "damping": {"type": "number", "description": "ratio"},
                                                           "shape": {"type": "object", "additionalProperties":
                                                                     {"type": "number"}}}}},
                        "channels": {"type": "array", "items": {"type": "string"}},
                        "windows": {"type": "array", "description": "the first mode in moving windows: start, end "
                                                                    "[s], frequency [Hz], amplitude (the window's "
                                                                    "peak |ag|, m/s2)", "items": {"type": "object"}},
                        "notes": {"type": "array", "items": {"type": "string"}},
                        "left_out": {"type": "object", "description": "the channels the channel checks left out, "
                                                                      "each with why (hysid.modal.channels_left_out)",
                                     "additionalProperties": {"type": "string"}},
                        "clock": {"type": ["string", "null"], "description": "every channel at one lag from the "
                                                                          "ground: the record's clock, likely "
                                                                          "(hysid.modal.record_clock)"}}}]},
                "reason": {"type": ["string", "null"], "description": "why there is no modal estimate"},
                "delay": {"type": "number", "description": "seconds from the record's commit to this publication"},
            },
        },
        "ack": {
            "type": "object", "required": ["ok", "record_id", "status"],
            "properties": {"ok": {"const": True}, "record_id": {"type": "string"},
                           "status": {"enum": ["stored", "duplicate"]}},
        },
        "receipt": {
            "type": "object", "description": "published on hysid/<s>/receipt/<box> when a streamed record is "
                                             "committed (status stored or duplicate) or refused (an error and code)",
            "required": ["record_id", "status"],
            "properties": {"record_id": {"type": "string"}, "status": {"enum": ["stored", "duplicate", "refused"]},
                           "error": {"type": "string"}, "code": {"enum": sorted(CODES)}},
        },
        "error": {
            "type": "object", "required": ["error", "code"],
            "properties": {"error": {"type": "string"}, "code": {"enum": sorted(CODES)},
                           "limit": {"type": "object", "required": ["name", "value"],
                                     "properties": {"name": {"type": "string"}, "value": {"type": "number"}}}},
        },
    },
}


class SchemaError(ValueError):
    """A payload or request the service refuses: the message says why, `code` is one of CODES and
    `limit` names the limit and its value where one was reached."""

    def __init__(self, message: str, code: str = "bad_request", limit: tuple[str, float] | None = None) -> None:
        super().__init__(message)
        assert code in CODES, code
        self.code, self.limit = code, limit

    def reply(self) -> dict:
        """The error reply's payload."""
        out = {"error": str(self), "code": self.code}
        if self.limit:
            out["limit"] = {"name": self.limit[0], "value": self.limit[1]}
        return out


def limit_error(message: str, name: str, value: float) -> SchemaError:
    """A refusal at a limit: the message ends by naming it and its value."""
    return SchemaError(f"{message}, above the limit {name} = {value:g}", "limit", (name, value))


def _where(data: dict, what: str) -> str:
    """How a refusal names a record or a chunk: "record r1", "chunk 3 of record r1"."""
    rid = data.get("record_id")
    if what == "chunk":
        return f"chunk {data.get('index')} of record {rid}"
    return f"record {rid}"


def check_covariates(covariates, where: str, limit: int | None = None) -> dict[str, float]:
    """A record's covariates checked, as floats: an object of at most `limit` (the service's max_covariates) names
    matching COVARIATE, none of COMPUTED_COVARIATES, each a finite number; else SchemaError naming `where` (the
    record), the covariate and the problem. What the schema says, with the reason; a box may call it before sending
    (without the limit, which is the service's)."""
    if not isinstance(covariates, dict):
        raise SchemaError(f"{where}: covariates must be an object of name -> number, got {type(covariates).__name__}")
    if limit is not None and len(covariates) > limit:
        raise limit_error(f"{where}: {len(covariates)} covariates", "max_covariates", limit)
    out = {}
    for name, value in covariates.items():
        if name in COMPUTED_COVARIATES:
            raise SchemaError(f"{where}: covariate {name!r} is computed from the record by the monitor: leave it out "
                              f"(the covariates {', '.join(COMPUTED_COVARIATES)} are never sent)")
        if not isinstance(name, str) or not COVARIATE.fullmatch(name):
            raise SchemaError(f"{where}: covariate name {name!r} is not a short identifier (a lower-case letter, then "
                              "lower-case letters, digits or '_', at most 32 characters)")
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise SchemaError(f"{where}: covariate {name} must be a number, got {json.dumps(value, default=repr)[:40]}")
        try:
            number = float(value)
        except OverflowError:  # an integer beyond any float
            number = math.inf
        if not math.isfinite(number):  # 1e400 is valid JSON and becomes inf
            raise SchemaError(f"{where}: covariate {name} is not a finite number ({value!r:.40})")
        out[name] = number
    return out


@dataclass(frozen=True)
class Limits:
    """What the service accepts (`hysid serve` options); each refusal names the limit and its value."""

    # each limit's help is its `hysid serve` option's (--max-payload, ...): one source for both
    max_payload: int = field(default=8 * 1024 * 1024, metadata={"help": "largest payload in bytes"})
    max_samples: int = field(default=200_000, metadata={"help": "most samples per channel of a record"})
    max_channels: int = field(default=64, metadata={"help": "most channels of a record"})
    max_structures: int = field(default=1000, metadata={"help": "most structures served"})
    max_levels: int = field(default=50, metadata={  # every new number of levels compiles an FMU
        "help": "most levels of a structure's building"})
    max_duration: float = field(default=1000.0, metadata={"help": "longest record in seconds"})
    max_steps: int = field(default=4_000_000, metadata={
        "help": "most internal steps of one simulation of a record: refused at ingest when its samples x "
                "steps of at most hmax pass it"})
    max_chunks: int = field(default=10_000, metadata={"help": "most chunks of a streamed record"})
    max_covariates: int = field(default=16, metadata={"help": "most covariates of a record (temperature and the like)"})
    max_streams: int = field(default=16, metadata={
        "help": "most streamed records of one structure incomplete at a time"})
    rate_limit: float = field(default=0.0, metadata={
        "help": "records per second per structure, bursts of twice that; 0: no limit"})
    job_timeout: float = field(default=600.0, metadata={
        "help": "wall-clock seconds one identification may take before it is cancelled"})
    max_attempts: int = field(default=3, metadata={
        "help": "most claims of one record: a record whose instances or workers all died or lost their lease "
                "while folding it is failed after this many"})
    modal_queue: int = field(default=16, metadata={  # a record's modal estimate costs about 0.03 s (4 s, 5 channels)
        "help": "most records waiting for their modal estimate's publication on hysid/<s>/modal; past it a record's "
                "is dropped (logged and counted; its estimate still carries it); 0: none published"})
    max_listing: int = field(default=1000, metadata={
        "help": "most entries of a records or estimates reply, of the alerts in a status reply and of "
                "hysid/_structures, the latest"})

    def to_json(self) -> dict:
        return asdict(self)


def key(structure: str, *parts: str) -> str:
    """hysid/<structure>/<parts...>"""
    return "/".join([PREFIX, structure, *parts])


def structure_of(key_expr) -> str:
    """The structure named by hysid/<structure>/..., or SchemaError."""
    parts = str(key_expr).split("/")
    if len(parts) < 3 or parts[0] != PREFIX or not STRUCTURE.match(parts[1]):
        raise SchemaError(f"key {key_expr!r} does not name a structure (hysid/<structure>/...; a name is "
                          "letters, digits, '_', '.', '-', starting with a letter or digit)")
    return parts[1]


def _reject_constant(name: str) -> float:
    raise SchemaError(f"{name} is not a number JSON allows; send finite numbers")


_validators = {name: fastjsonschema.compile({"$defs": JSON_SCHEMA["$defs"], "$ref": f"#/$defs/{name}"})
               for name in ("config", "record", "chunk")}


def validate(data, what: str) -> dict:
    """Check `data` against the published schema of `what` (config, record, chunk): SchemaError
    naming the first field that does not conform."""
    try:
        _validators[what](data)
    except fastjsonschema.JsonSchemaValueException as exc:
        if what in ("record", "chunk") and (exc.name or "").startswith("data.covariates"):
            try:  # the reason, naming the record and the covariate
                check_covariates(data["covariates"], _where(data, what))
            except SchemaError as friendly:
                raise friendly from None
        where = exc.name.replace("data", what, 1) if exc.name else what
        raise SchemaError(f"{where}: {exc.message.replace(exc.name or 'data', '', 1).strip()}") from None
    return data


def parse_json(payload: bytes | None, limits: Limits, what: str) -> dict:
    """Decode a JSON object and validate it against the schema of `what`, refusing empty, oversized,
    non-UTF-8, NaN/Infinity and wrong schema versions."""
    if payload is None or len(payload) == 0:
        raise SchemaError(f"{what}: empty payload; a JSON object is expected")
    if len(payload) > limits.max_payload:
        raise limit_error(f"{what}: payload of {len(payload)} bytes", "max_payload", limits.max_payload)
    try:
        data = json.loads(payload.decode("utf-8"), parse_constant=_reject_constant)
    except UnicodeDecodeError:
        raise SchemaError(f"{what}: payload is not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise SchemaError(f"{what}: not JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    except RecursionError:
        raise SchemaError(f"{what}: JSON nested too deeply") from None
    if not isinstance(data, dict):
        raise SchemaError(f"{what}: a JSON object is expected, got {type(data).__name__}")
    version = data.get("schema", SCHEMA_VERSION)
    if version != SCHEMA_VERSION:
        raise SchemaError(f"{what}: schema version {version!r} is not supported; this service speaks "
                          f"version {SCHEMA_VERSION}")
    return validate(data, what)


def dumps(obj) -> bytes:
    """JSON bytes for the wire (non-finite numbers become null)."""
    try:  # plain finite data (every record a box sends): the encoder alone, without a walk of every number
        return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    except (ValueError, TypeError):  # a non-finite number, or numpy's: cleaned first
        pass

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


def zenoh_config(config_file: str | None = None, listen: list[str] | None = None,
                 connect: list[str] | None = None, mode: str | None = None) -> zenoh.Config:
    """A zenoh config: the user's JSON5 file if given, with endpoints and mode overridden when given;
    multicast scouting off unless the file turns it on."""
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    if not config_file:
        conf.insert_json5("scouting/multicast/enabled", "false")
    if mode:
        conf.insert_json5("mode", json.dumps(mode))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    return conf

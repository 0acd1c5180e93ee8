"""The FMU's fmu/config.h read from Python: its one source of identity, log categories, value
references, parameter arrays and their domains, and default numbers."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from functools import cache
from pathlib import Path


def c_sources() -> Path:
    """The folder holding the C model: installed as hysid/_csrc, or fmu/ in a checkout."""
    for candidate in (Path(__file__).parent / "_csrc", Path(__file__).parents[1] / "fmu"):
        if (candidate / "model.c").is_file():
            return candidate
    raise FileNotFoundError("the C sources of the FMU (model.c) are not installed with hysid")


def config_h() -> Path:
    """fmu/config.h."""
    return c_sources() / "config.h"


def value_references() -> dict[str, int]:
    """The value references of config.h by the name after VR_ (TIME, AG, ..., M, K, ...): its VR_*
    defines and the bases of the PARAMETER_ARRAYS rows, the one place value references are fixed."""
    found = re.findall(r"^#define\s+VR_(\w+)\s+(\d+)\s*$", config_h().read_text(), flags=re.M)
    return {name: int(value) for name, value in found} | {r.constant: r.vr for r in _parameter_rows()}


def sensitivity_columns(levels: int) -> int:
    """How many sensitivity columns one simulation of an FMU of `levels` levels integrates (config.h's NSENS)."""
    return min(8 * levels, int(config_number("SENSITIVITY_COLUMNS")))


#: the outputs whose sensitivities the FMU gives, and the VR_* base of each
SENSITIVITY_OUTPUTS = {"a": "DA", "x": "DX", "v": "DV", "z": "DZ", "fs": "DFS"}


def sensitivity_name(output: str, column: int) -> str:
    """The FMU's variable of the sensitivity of output `output` ("a[2]") in column `column` (1-based): "dadp[2,1]"."""
    array, index = output.rstrip("]").split("[")
    return f"d{array}dp[{index},{column}]"


@cache  # read on every sensitivity run's bookkeeping: config.h is the installed FMU's and does not change
def config_number(name: str) -> float:
    """The number #defined as `name` in config.h (DEFAULT_HMAX, NOMINAL_X, ...)."""
    match = re.search(rf"^#define\s+{name}\s+([0-9.eE+-]+)", config_h().read_text(), flags=re.M)
    if not match:
        raise RuntimeError(f"{config_h()}: {name} not found")
    return float(match.group(1))


def _macro(name: str, text: str) -> str:
    """The body of a multi-line #define `name`(...) with its continuation lines joined."""
    match = re.search(rf"^#define\s+{name}\b(.*?)(?<!\\)\n", text, flags=re.M | re.S)
    if not match:
        raise RuntimeError(f"config.h: macro {name} not found")
    return match.group(1).replace("\\\n", " ")


def _number(text: str) -> float:
    text = text.strip()
    if text in ("INFINITY", "-INFINITY"):
        return math.inf if text[0] != "-" else -math.inf
    return float(text)


@cache
def model_identifier() -> str:
    """MODEL_IDENTIFIER of config.h: the FMU's model identifier and binary name."""
    match = re.search(r"^#define\s+MODEL_IDENTIFIER\s+(\w+)\s*$", config_h().read_text(), flags=re.M)
    if not match:
        raise RuntimeError("config.h: MODEL_IDENTIFIER not found")
    return match.group(1)


@cache
def log_categories() -> tuple[str, ...]:
    """The log category names of config.h's LOG_CATEGORIES, in order."""
    return tuple(re.findall(r'X\(\s*\w+\s*,\s*"(\w+)"\s*\)', _macro("LOG_CATEGORIES", config_h().read_text())))


@dataclass(frozen=True)
class Domain:
    """Where the model accepts a parameter array's values, and identification's default bounds."""

    quantity: str
    lower: float
    lower_open: bool
    upper: float
    rule: str
    bound_lower: float
    bound_lower_open: bool


@dataclass(frozen=True)
class _Row:
    """One row of config.h's PARAMETER_ARRAYS."""

    name: str
    constant: str
    vr: int
    domain: Domain


_PARAMETER_ROW = re.compile(r'X\(\s*(\w+)\s*,\s*(\w+)\s*,\s*(\d+)\s*,\s*"([^"]*)"\s*,\s*([^,]+),\s*(\d)\s*,\s*([^,]+),'
                            r'\s*"([^"]*)"\s*,\s*([^,]+),\s*(\d)\s*\)')


@cache
def _parameter_rows() -> tuple[_Row, ...]:
    rows = _PARAMETER_ROW.findall(_macro("PARAMETER_ARRAYS", config_h().read_text()))
    if not rows:
        raise RuntimeError("config.h: no rows in PARAMETER_ARRAYS")
    return tuple(_Row(name, constant, int(vr), Domain(quantity, _number(lo), lo_open == "1", _number(hi), rule,
                                                     _number(blo), blo_open == "1"))
                 for name, constant, vr, quantity, lo, lo_open, hi, rule, blo, blo_open in rows)


def parameter_arrays() -> tuple[str, ...]:
    """The parameter arrays of config.h's PARAMETER_ARRAYS, in value-reference order."""
    return tuple(r.name for r in _parameter_rows())


@cache
def parameter_domains() -> dict[str, Domain]:
    """The domains of config.h's PARAMETER_ARRAYS by parameter array: what model.c checks."""
    return {r.name: r.domain for r in _parameter_rows()}


def default_bounds() -> dict[str, tuple[float, float]]:
    """Identification's default bounds by parameter array (from the domain table)."""
    return {name: (d.bound_lower, d.upper) for name, d in parameter_domains().items()}


def strict_lower_bounds() -> tuple[str, ...]:
    """The parameter arrays whose default lower bound is exclusive."""
    return tuple(name for name, d in parameter_domains().items() if d.bound_lower_open)

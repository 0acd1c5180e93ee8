"""hysid: identify the linear and Bouc-Wen parameters of base-isolated shear buildings through an FMU."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

# The package's API, each name imported from its module on first use (PEP 562): `import hysid.building` or a
# data box's command line then does not pay for scipy and fmpy, which the fitting API needs.
_EXPORTS = {
    "Building": "hysid.building", "BuildingError": "hysid.building", "load_building": "hysid.building",
    "Masses": "hysid.building", "identify_modes": "hysid.modal", "identify_from_data": "hysid.start",
    "identify": "hysid.identification", "multistart": "hysid.identification",
    "Options": "hysid.options",
    "Prior": "hysid.problem", "Problem": "hysid.problem", "ProblemError": "hysid.problem",
    "parse_prior": "hysid.problem",
    "GroundMotion": "hysid.records", "RecordError": "hysid.records", "el_centro": "hysid.records",
    "load_record": "hysid.records", "read_at2": "hysid.records", "read_csv": "hysid.records",
    "IdentificationResult": "hysid.result", "Status": "hysid.result",
    "Response": "hysid.simulator", "SimulationError": "hysid.simulator", "Simulator": "hysid.simulator",
}
__all__ = [
    "Building", "BuildingError", "GroundMotion", "IdentificationResult", "Options", "Prior", "Problem", "ProblemError",
    "RecordError", "Response", "SimulationError", "Simulator", "Status", "el_centro", "identify", "load_building",
    "load_record", "multistart", "parse_prior", "read_at2", "read_csv", "Masses", "identify_modes",
    "identify_from_data",
]
assert sorted(__all__) == sorted(_EXPORTS)  # one list of names: the two must not drift apart

if TYPE_CHECKING:  # for type checkers and readers: the same names, eagerly
    from hysid.building import Building, BuildingError, Masses, load_building
    from hysid.identification import identify, multistart
    from hysid.modal import identify_modes
    from hysid.options import Options
    from hysid.problem import Prior, Problem, ProblemError, parse_prior
    from hysid.records import GroundMotion, RecordError, el_centro, load_record, read_at2, read_csv
    from hysid.result import IdentificationResult, Status
    from hysid.simulator import Response, SimulationError, Simulator
    from hysid.start import identify_from_data


def __getattr__(name: str) -> object:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'hysid' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # once: later lookups do not come here
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))

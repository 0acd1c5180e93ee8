"""hysid: identify the linear and Bouc-Wen parameters of base-isolated shear buildings through an FMU."""

__version__ = "0.1.0"

from hysid.building import Building, BuildingError, load_building  # noqa: E402
from hysid.identification import identify, multistart  # noqa: E402
from hysid.options import Options  # noqa: E402
from hysid.problem import Prior, Problem, ProblemError, parse_prior  # noqa: E402
from hysid.records import GroundMotion, RecordError, el_centro, load_record, read_at2, read_csv  # noqa: E402
from hysid.result import IdentificationResult, Status  # noqa: E402
from hysid.simulator import Response, SimulationError, Simulator  # noqa: E402

__all__ = [
    "Building", "BuildingError", "GroundMotion", "IdentificationResult", "Options", "Prior", "Problem", "ProblemError",
    "RecordError", "Response", "SimulationError", "Simulator", "Status", "el_centro", "identify", "load_building",
    "load_record", "multistart", "parse_prior", "read_at2", "read_csv",
]

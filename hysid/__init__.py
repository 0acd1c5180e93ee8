"""hysid: identify the linear and Bouc-Wen parameters of base-isolated shear buildings through an FMU."""

__version__ = "0.1.0"

from hysid.building import Building, BuildingError  # noqa: E402
from hysid.records import GroundMotion, RecordError, el_centro, load_record, read_at2, read_csv  # noqa: E402
from hysid.simulator import Response, SimulationError, Simulator  # noqa: E402

__all__ = [
    "Building", "BuildingError", "GroundMotion", "RecordError", "Response", "SimulationError", "Simulator",
    "el_centro", "load_record", "read_at2", "read_csv",
]

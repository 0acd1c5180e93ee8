"""Measured and simulated responses: CSV files with the header `t,ag,<output names>` (ag in m/s2), and event
folders of strong-motion (V2) files read through a station file."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from hysid.records import GroundMotion, RecordError, read_csv_columns, uniform_step
from hysid.simulator import Response
from hysid.station import read_event_input


def write_response_csv(response: Response, path: str | Path) -> Path:
    """Write `t,ag,<outputs>` with full double precision."""
    data = np.column_stack([response.t, response.ag, response.values])
    header = ",".join(["t", "ag", *response.names])
    np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.17g")
    return Path(path)


def read_measurements(path: str | Path) -> tuple[GroundMotion, dict[str, np.ndarray]]:
    """Read `t,ag,<measured output names>` (ag in m/s2) into a record and measured channels."""
    cols = read_csv_columns(path)
    names = list(cols)
    if names[:2] != ["t", "ag"]:
        raise RecordError(f"{path}: the header must start with t,ag then the measured outputs, found {names}")
    if len(names) < 3:
        raise RecordError(f"{path}: no measured channel after t,ag")
    record = GroundMotion(cols["ag"], uniform_step(cols["t"], path), Path(path).stem, float(cols["t"][0]))
    return record, {n: cols[n] for n in names[2:]}


def load_measured(spec: str | Path, station: str | Path | None = None,
                  note: Callable[[str], None] | None = None) -> tuple[GroundMotion, dict[str, np.ndarray]]:
    """A measured record: a CSV `t,ag,<outputs>` (ag in m/s2), or an event folder of V2 files read through the
    `station` file (its ground channel as ag, its outputs a[i]; `note` hears what was done to the data, such as
    channels cut to one length)."""
    if station is None and not Path(spec).is_dir():
        if Path(spec).suffix.lower() == ".v2":
            raise RecordError(f"{spec}: a V2 file holds one channel; measured data are an event folder of V2 files "
                              "with a station file that names the ground and output channels")
        return read_measurements(spec)
    event = read_event_input(spec, station, True, note)
    return event.record, event.measured

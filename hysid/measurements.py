"""Measured and simulated responses as CSV files with the header `t,ag,<output names>` (ag in m/s2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hysid.records import GroundMotion, RecordError, read_csv_columns, uniform_step
from hysid.simulator import Response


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

"""What makes a result reproducible: the data's hash, hysid's and the FMU's versions, the settings and the prior."""

from __future__ import annotations

import hashlib
import sys
from dataclasses import asdict
from functools import cache, lru_cache
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from hysid.options import Options
    from hysid.problem import Problem


def data_hash(problem: Problem) -> str:
    """SHA-256 of the records as fitted: each record's dt, t0 and ground samples, its channels' names and samples."""
    h = hashlib.sha256()
    for e in problem.experiments:
        r = e.record
        h.update(np.asarray([r.dt, r.t0], "<f8").tobytes())
        h.update(np.ascontiguousarray(r.ag, "<f8").tobytes())
        for c in e.channels:
            h.update(c.encode())
            h.update(np.ascontiguousarray(e.measured[c], "<f8").tobytes())
    return h.hexdigest()


@lru_cache(maxsize=1)
def fmu_version() -> str:
    """SHA-256 (16 hex digits) of the FMU's C sources shipped with hysid: the model's version."""
    from hysid.fmubuild import c_sources
    h = hashlib.sha256()
    for path in sorted(c_sources().glob("*.[ch]")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


@cache
def package_version(name: str) -> str | None:
    """The installed version of a distribution (None where it is not installed): read once per process."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version(name)
    except PackageNotFoundError:
        return None


def provenance(problem: Problem, opts: Options) -> dict:
    """The result's provenance: data hash, versions (hysid, the FMU's sources, fmpy, numpy, Python), the settings,
    the prior, the start and the bounds."""
    from hysid import __version__

    settings = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(opts).items()}
    return {"data_sha256": data_hash(problem), "hysid": __version__, "fmu_sources_sha256": fmu_version(),
            "fmpy": package_version("fmpy"), "numpy": np.__version__, "python": sys.version.split()[0],
            "options": settings, "prior": None if problem.prior is None else problem.prior.to_dict(),
            "start": {n: float(v) for n, v in zip(problem.identify, problem.initial_values())},
            "bounds": {n: [float(v) if np.isfinite(v) else None for v in b] for n, b in problem.bounds.items()},
            "channels": [e.channels for e in problem.experiments]}

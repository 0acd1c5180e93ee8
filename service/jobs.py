"""Identification jobs, run in the service's worker processes (one FMU per building size, kept)."""

from __future__ import annotations

import time

from hysid.identify import Options, identify
from hysid.problem import Problem
from hysid.sensitivity import ResponseModel
from hysid.simulator import Simulator
from hysid_service.schema import Limits, parse_config, parse_record

_simulators: dict[tuple[int, tuple[str, ...]], Simulator] = {}


def _simulator(levels: int, channels: list[str]) -> Simulator:
    key = (levels, tuple(channels))
    if key not in _simulators:
        _simulators[key] = Simulator(levels, outputs=channels)
    return _simulators[key]


def run_identification(config: dict, record: dict, start: dict[str, float] | None) -> dict:
    """Identify one record; the estimate as the JSON-ready dict the service publishes.

    `start` (the previous estimate's values) warm-starts the iteration.
    """
    t0 = time.perf_counter()
    cfg = parse_config(config, Limits())
    rec = parse_record(record, cfg, Limits())
    building = cfg.building.with_values(start) if start else cfg.building
    problem = Problem.create(building, rec.ground_motion(), rec.channels, cfg.identify, cfg.bounds,
                             cfg.noise or None)
    sim = _simulator(building.levels, problem.channels)
    with ResponseModel(problem, simulator=sim) as model:
        result = identify(problem, Options(lambda_rule=cfg.lambda_rule), model)
    out = result.to_dict()
    out.pop("history")
    out.pop("correlation")
    out["record_ids"] = [rec.record_id]
    out["warm_start"] = bool(start)
    out["timing"] = {"identify_s": result.wall_time, "job_s": time.perf_counter() - t0}
    return out

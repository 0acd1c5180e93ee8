"""Identification jobs: a function of (config, record, state) -> estimate, run in the worker processes."""

from __future__ import annotations

import time
from collections import OrderedDict

from hysid.identify import Options, identify
from hysid.problem import Problem
from hysid.sensitivity import ResponseModel
from hysid.simulator import Simulator
from hysid_service.payloads import Config, Record

#: FMUs kept loaded per (levels, channels); the least recently used beyond this many is closed
SIMULATORS_KEPT = 4
_simulators: OrderedDict[tuple[int, tuple[str, ...]], Simulator] = OrderedDict()


def simulator(levels: int, channels: list[str]) -> Simulator:
    """A loaded FMU for this size and these outputs, reused across jobs (a bounded LRU cache)."""
    key = (levels, tuple(channels))
    if key in _simulators:
        _simulators.move_to_end(key)
        return _simulators[key]
    while len(_simulators) >= SIMULATORS_KEPT:
        _, old = _simulators.popitem(last=False)
        old.close()
    sim = _simulators[key] = Simulator(levels, outputs=channels)
    return sim


def run_identification(config: Config, record: Record, state: dict | None) -> dict:
    """Identify one record of a structure; the estimate as the JSON-ready dict the service publishes.

    `state` is what the structure's earlier records left (today: the latest estimate, `{"id",
    "parameters", "converged"}`); the values of a converged one warm-start the iteration.
    """
    t0 = time.perf_counter()
    start = state["parameters"] if state and state.get("converged") else None
    building = config.building.with_values(start) if start else config.building
    problem = Problem.create(building, record.ground_motion(), record.channels, config.identify, config.bounds,
                             config.noise or None)
    sim = simulator(building.levels, problem.channels)
    with ResponseModel(problem, simulator=sim) as model:
        result = identify(problem, Options(lambda_rule=config.lambda_rule), model)
    out = result.to_dict()
    out.pop("history")
    out.pop("correlation")
    out["record_ids"] = [record.record_id]
    out["warm_start"] = bool(start)
    out["previous_estimate"] = state["id"] if state else None
    out["timing"] = {"identify_s": result.wall_time, "job_s": time.perf_counter() - t0}
    return out

"""Identification jobs: a Job (a structure's config, its next record, what its earlier records left) in,
a JobResult (the estimate and the new posterior, or the reason there is none) out; run in the worker
processes, so both cross the process boundary (pickled)."""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, replace

from hysid.estimate import Estimate
from hysid.sequential import Observation, Posterior, update
from hysid.simulator import Simulator
from hysid_service.payloads import Config, Record

#: FMUs kept loaded per (levels, channels); the least recently used beyond this many is closed
SIMULATORS_KEPT = 4
_simulators: OrderedDict[tuple[int, tuple[str, ...]], Simulator] = OrderedDict()


@dataclass
class Job:
    """One record of a structure to fold: the config, the record, the structure's posterior
    (Posterior.to_dict, None before its first record), the records of the posterior's block (fitted
    again with this one), and the id of the structure's latest estimate."""

    structure: str
    config: Config
    record: Record
    posterior: dict | None
    earlier: list[Record]
    previous_estimate: int | None
    max_steps: int | None = None  # the service's limit on one simulation's internal steps


@dataclass
class JobResult:
    """A job's outcome: the estimate and the posterior to store (None when the record was not folded in),
    or the reason the job failed."""

    estimate: Estimate | None = None
    posterior: dict | None = None
    error: str | None = None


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


def run_identification(job: Job) -> JobResult:
    """Fold one record of a structure into its posterior (hysid.sequential.update): the record is fitted
    with the current posterior (inflated by the config's forgetting) as its prior, stacked with the
    records of the current block."""
    t0 = time.perf_counter()
    config, record = job.config, job.record
    posterior = Posterior.from_dict(job.posterior) if job.posterior else None
    if posterior is not None and posterior.names != config.identify:
        posterior = None  # a posterior of other parameters (an older config): start afresh
    earlier = [Observation(r.record_id, r.ground_motion(), r.channels) for r in job.earlier] if posterior else []
    # the service's step limit bounds each simulation of the job too, not only the record's admission
    settings = replace(config.settings, options=replace(config.settings.options, max_steps=job.max_steps))
    threshold = settings.threshold(config.identify)
    sim = simulator(config.building.levels, config.measured)
    observation = Observation(record.record_id, record.ground_motion(), record.channels)
    up = update(config.building, config.identify, settings, posterior, observation, earlier, sim)
    if up.result is None:
        return JobResult(error=up.error)
    timing = {"identify_s": up.result.wall_time, "job_s": time.perf_counter() - t0}
    estimate = Estimate.from_update(up, threshold, config.alert_rate, job.previous_estimate, timing)
    return JobResult(estimate, up.posterior.to_dict() if up.posterior and up.folded else None)

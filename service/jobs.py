"""The worker processes' jobs: a Job (a structure's config, its next record, what its earlier records left) in,
a JobResult (the estimate and the new posterior, or the reason there is none) out; or a ModalJob (a record) in,
its modal estimate out. Run in the worker processes (run_job), so they cross the process boundary (pickled)."""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import dataclass, replace

from hysid.building import Building
from hysid.estimate import Estimate
from hysid.modal import ModalError, accelerations, identify_modes
from hysid.sequential import MonitorSettings, Observation, Posterior, update
from hysid.simulator import Simulator
from hysid.start import data_prior, identify_from_data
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
    # the record's modal estimate and why there is none, as the modal worker published it (None: made here)
    modal: tuple[dict | None, str | None] | None = None


@dataclass
class JobResult:
    """A job's outcome: the estimate and the posterior to store (None when the record was not folded in),
    or the reason the job failed."""

    estimate: Estimate | None = None
    posterior: dict | None = None
    error: str | None = None


@dataclass
class ModalJob:
    """A record whose modal estimate is to be published (hysid_service.modal)."""

    record: Record


def record_modal(record: Record) -> tuple[dict | None, str | None]:
    """The record's modal estimate from its ground and its absolute accelerations a[i] (ModalEstimate.to_dict),
    or None and why there is none."""
    channels = accelerations(record.channels)
    if not channels:
        return None, (f"no absolute acceleration a[i] among the record's channels "
                      f"({', '.join(sorted(record.channels))}): no modal estimate")
    try:
        return identify_modes(record.ag, channels, record.dt).to_dict(), None
    except ModalError as exc:
        return None, f"no modal estimate: {exc}"


def observation_of(record: Record) -> Observation:
    """A stored record as the monitor folds it (hysid.sequential.Observation): its ground motion, its channels and
    the covariates its data box sent with it."""
    return Observation(record.record_id, record.ground_motion(), record.channels, dict(record.covariates))


def run_job(job: Job | ModalJob) -> JobResult | tuple[dict | None, str | None]:
    """What a worker process does with a job: fold the record (run_identification), or its modal estimate."""
    return record_modal(job.record) if isinstance(job, ModalJob) else run_identification(job)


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


#: what a structure of masses alone remembers in its posterior of the start drawn from its first record
KEPT = ("source", "record", "building", "bounds")


@dataclass
class StructureModel:
    """What a record is folded with: the building (the first fit's start and the values not identified), the
    parameters, the settings (their prior and bounds), and with masses alone where the model came from."""

    building: Building
    names: list[str]
    settings: MonitorSettings
    start: dict | None = None  # the estimate's `start`: the data start (drawn now) or what the posterior kept of it
    modal: dict | None = None  # the record's modal estimate, where drawing the start made it


def structure_model(config: Config, posterior: Posterior | None, observation: Observation,
                    max_steps: int | None = None) -> StructureModel:
    """The config's building and parameters; with masses alone the model the structure's first record chose (kept in
    its posterior), or, with no posterior yet, the one the library's fit from the masses alone chooses on this record
    (hysid.start.identify_from_data: the hysteretic start where it converges and explains more, else the linear; a
    Bouc-Wen story that stands is kept even where this record does not show it beyond chance, since the model is
    fixed for the structure's later, perhaps stronger, records),
    the parameters that fit identified (hysid.start.fitted_parameters of its start: its bounds name them) and the prior
    it allows (hysid.start.data_prior)."""
    if not config.from_records:
        return StructureModel(config.building, config.identify, config.settings)
    modal = None
    if posterior is not None and posterior.start is not None:
        start = dict(posterior.start)
        building = Building.from_dict(start["building"])
        bounds = {n: (-math.inf if lo is None else lo, math.inf if hi is None else hi)
                  for n, (lo, hi) in start["bounds"].items()}
    else:
        # the record is fitted here to choose the model, as `hysid identify` does, and update() folds it from that
        # fit (it then converges at once): the service has no model choice of its own
        opts = replace(config.settings.fit_options(), max_steps=max_steps)
        result, problem = identify_from_data(config.building, [observation.record], [observation.measured], opts,
                                             config.bounds, config.noise or None, keep_hysteresis=True)
        building = problem.building_with(result.values)
        bounds = problem.bounds  # the data start's (beta's floor is a share of the start's, not of the fit's)
        modal = result.start["modal"][0]  # the estimate's own `modal`: not repeated in its start
        start = dict({k: v for k, v in result.start.items() if k != "modal"}, record=observation.record_id,
                     building=building.to_dict(),
                     bounds={n: [v if math.isfinite(v) else None for v in b] for n, b in bounds.items()})
    # the parameters the start's fit identified (its bounds name each), not those its values would choose: a hysteretic
    # fit that ends with alpha at 1 leaves a story that reads as linear, whose Bouc-Wen bounds then named parameters
    # that were not identified, and every record of the structure failed (Painter Street's 1992 main shock)
    names = list(bounds)  # the problem's bounds, one per identified parameter, in its order
    # the start fits the whole record already: no warm-up fits on its first seconds (hysid.start.identify_from_data)
    settings = replace(config.settings, prior=data_prior(names), bounds=dict(bounds),
                       options=replace(config.settings.options, continuation=0.0))
    return StructureModel(building, names, settings, start, modal)


def run_identification(job: Job) -> JobResult:
    """Fold one record of a structure into its posterior (hysid.sequential.update): the record is fitted
    with the current posterior (inflated by the config's forgetting) as its prior, stacked with the
    records of the current block; the estimate carries the record's modal estimate."""
    t0 = time.perf_counter()
    config, record = job.config, job.record
    posterior = Posterior.from_dict(job.posterior) if job.posterior else None
    observation = observation_of(record)
    model = structure_model(config, posterior, observation, job.max_steps)
    if posterior is not None and posterior.names != model.names:
        posterior = None  # a posterior of other parameters (an older config): start afresh
    earlier = [observation_of(r) for r in job.earlier] if posterior else []
    # the service's step limit bounds each simulation of the job too, not only the record's admission
    settings = replace(model.settings, options=replace(model.settings.options, max_steps=job.max_steps))
    threshold = settings.threshold(model.names)
    sim = simulator(model.building.levels, config.measured)
    up = update(model.building, model.names, settings, posterior, observation, earlier, sim)
    if up.result is None:
        return JobResult(error=up.error)
    t1 = time.perf_counter()
    modal = model.modal if model.modal is not None else job.modal[0] if job.modal is not None else \
        record_modal(record)[0]
    timing = {"identify_s": up.result.wall_time, "modal_s": time.perf_counter() - t1, "job_s": time.perf_counter() - t0}
    if model.start is not None and up.posterior is not None and up.folded:
        up.posterior.start = {k: model.start[k] for k in KEPT}  # every later record is folded with this model
    estimate = replace(Estimate.from_update(up, threshold, config.alert_rate, job.previous_estimate, timing),
                       modal=modal, start=model.start)
    return JobResult(estimate, up.posterior.to_dict() if up.posterior and up.folded else None)

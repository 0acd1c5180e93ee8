"""Identification jobs: a function of (config, record, state) -> estimate, run in the worker processes."""

from __future__ import annotations

import time
from collections import OrderedDict

from hysid.sequential import Observation, Posterior, update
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
    """Fold one record of a structure into its posterior; the estimate as the JSON-ready dict the service
    publishes, with the new posterior (`posterior`, stored by the service, not published) and the alarms.

    `state` is what the structure's earlier records left: `{"posterior": Posterior.to_dict() or None,
    "earlier": [Record of the posterior's block], "estimate": id of the latest estimate or None}`.
    The record is fitted with the current posterior (inflated by the config's forgetting) as its prior,
    stacked with the records of the current block (hysid.sequential.update).
    """
    t0 = time.perf_counter()
    state = state or {}
    posterior = Posterior.from_dict(state["posterior"]) if state.get("posterior") else None
    if posterior is not None and posterior.names != config.identify:
        posterior = None  # a posterior of other parameters (an older config): start afresh
    earlier = [Observation(r.record_id, r.ground_motion(), r.channels) for r in state.get("earlier", [])] \
        if posterior else []
    settings = config.settings
    threshold = settings.threshold(config.identify)
    sim = simulator(config.building.levels, config.measured)
    observation = Observation(record.record_id, record.ground_motion(), record.channels)
    up = update(config.building, config.identify, settings, posterior, observation, earlier, sim)
    if up.result is None:
        raise RuntimeError(up.error)
    result = up.result
    out = result.to_dict()
    for bulky in ("history", "covariance"):
        out.pop(bulky)
    # the data share and the flags against the structure's initial prior: what all its records told
    out["data_share"] = up.data_share
    out["prior_dominated"] = up.prior_dominated
    out["flags"] = {n: [f for f in flags if f != "prior-dominated"] + (["prior-dominated"] if n in up.prior_dominated
                                                                       else [])
                    for n, flags in out["flags"].items()}
    out["record_ids"] = up.fitted
    out["folded"], out["conflict"] = up.folded, up.conflict
    post = up.posterior
    out["records_folded"] = len(post.records) if post else 0
    out["first_record"] = post.records[0] if post else None
    out["alerts"] = [a.to_dict() for a in up.alarms]
    out["cusum"] = {n: st["S"] for n, st in post.cusum.items()} if post else {}
    out["alert_threshold"] = threshold
    out["alert_rate"] = config.alert_rate
    out["variability"] = up.variability
    out["predictive_std"] = up.predictive_std
    out["learning"] = up.learning
    out["posterior"] = post.to_dict() if post and up.folded else None
    out["previous_estimate"] = state.get("estimate")
    out["timing"] = {"identify_s": result.wall_time, "job_s": time.perf_counter() - t0}
    return out

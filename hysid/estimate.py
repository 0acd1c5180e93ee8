"""One estimate of a structure's parameters, as it is published and stored: the fit of a record folded
into the structure's posterior (hysid.sequential.Update) with what the monitoring adds (the records
folded, the change test, the service's ids). One shape for the service, its report and the CLI."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from hysid.result import credible_interval

if TYPE_CHECKING:
    from hysid.result import IdentificationResult
    from hysid.sequential import Update

#: the fit's summary (IdentificationResult.to_dict) that an estimate carries; the rest (the iteration
#: history, the covariance: the posterior holds it) stays out of the published payload
FIT_FIELDS = ("parameters", "std", "interval", "prior_std", "data_share", "flags", "initial", "converged", "reason",
              "iterations", "simulations", "wall_time", "cost", "chi2", "undetermined", "prior_dominated",
              "singular_values", "correlation", "noise_estimate", "fit_test", "restarts", "profiles")
#: fields of the fit's summary that estimates stored by earlier versions lack
FIT_LATER = ("status", "status_name", "noise_model", "model_error", "screening", "collapsed", "provenance")


@dataclass
class Estimate:
    """What one record told about a structure: the parameters by FMU name with their posterior std, 95 %
    interval, prior std and data share (against the structure's initial prior), the fit's diagnostics,
    the records it used and the change test's state. JSON field names are the documented interface
    (README, key space; docs/schema.json)."""

    parameters: dict[str, float]
    std: dict[str, float | None]
    interval: dict[str, list[float | None]]
    prior_std: dict[str, float | None]
    data_share: dict[str, float]
    flags: dict[str, list[str]]
    initial: dict[str, float]
    converged: bool
    reason: str
    iterations: int
    simulations: int
    wall_time: float
    cost: float
    chi2: float | None
    undetermined: list[str]
    prior_dominated: list[str]
    singular_values: list[float]
    correlation: list[list[float | None]]
    noise_estimate: list[dict[str, float]] | dict | None
    fit_test: dict[str, Any] | None
    restarts: Any
    profiles: dict[str, Any] | None
    status: int | None = None  # the fit's hysid.result.Status code, and its name
    status_name: str | None = None
    noise_model: Any = None
    model_error: dict[str, Any] | None = None  # what the residual says about the model (hysid.result.ModelError)
    screening: dict[str, Any] | None = None  # the data checks: faults, channels left out (hysid.screening)
    collapsed: list[str] = field(default_factory=list)  # parameters not to be taken as found (IdentificationResult)
    provenance: dict[str, Any] = field(default_factory=dict)  # data hash, versions, settings, prior
    record_ids: list[str] = field(default_factory=list)  # the records the fit used: the block's, the new one last
    folded: bool = True  # False: no parameter set explained the record; the posterior was left as it was
    not_folded: str | None = None  # why not (Update.error): the fit's status alone is no verdict on the record then
    conflict: bool = False  # the record disagreed with the posterior and was fitted afresh
    records_folded: int = 0
    first_record: str | None = None
    alerts: list[dict] = field(default_factory=list)
    cusum: dict[str, float] = field(default_factory=dict)  # each stiffness's CUSUM statistic
    alert_threshold: float | None = None
    alert_rate: float | None = None
    variability: dict[str, float] = field(default_factory=dict)  # record-to-record std of each parameter
    predictive_std: dict[str, float] = field(default_factory=dict)  # of the next record's own estimate
    learning: list[str] = field(default_factory=list)  # watched parameters whose change test waits for evidence
    # per profiled parameter: whether the block fit's profile ran, and where (hysid.sequential.Update.profile)
    profile: dict[str, dict] = field(default_factory=dict)
    # per watched parameter the record's prediction before it, given its covariates, beside its own estimate and the
    # innovation (hysid.sequential.Update.predictions); the record's covariates
    predictions: dict[str, dict] = field(default_factory=dict)
    covariates: dict[str, float] = field(default_factory=dict)
    restarted: str | None = None  # why the change test started afresh at this record
    # the block's records' own estimates against one another (hysid.sequential.Update.block_test); where it failed
    # once the variability was learnt, the record was fitted alone
    block_test: dict[str, Any] | None = None
    modal: dict[str, Any] | None = None  # the record's linear modal estimate (hysid.modal.ModalEstimate.to_dict)
    start: dict[str, Any] | None = None  # where the model came from when it was drawn from the records (hysid.start)
    fit_parameters: dict[str, float] | None = None  # where the values are mu's posterior: this record's fit
    fit_std: dict[str, float | None] | None = None
    previous_estimate: int | None = None  # the id of the structure's estimate before this one
    timing: dict[str, float] = field(default_factory=dict)
    structure: str | None = None  # set by the service: the structure, the estimate's id, its commit time
    id: int | None = None
    created: float | None = None

    @classmethod
    def from_update(cls, up: Update, threshold: float | None = None, alert_rate: float | None = None,
                    previous_estimate: int | None = None, timing: dict[str, float] | None = None) -> Estimate:
        """The estimate of one record folded in: the fit's summary, its data share and flags against the
        structure's initial prior (what all its records told), the posterior's records and CUSUMs."""
        fit = up.result.to_dict()
        summary = {k: fit[k] for k in FIT_FIELDS + FIT_LATER if k in fit}
        summary["screening"] = up.screening  # the record's own checks (the fits themselves run without)
        summary["data_share"], summary["prior_dominated"] = up.data_share, up.prior_dominated
        summary["flags"] = {n: [f for f in flags if f != "prior-dominated"] +
                            (["prior-dominated"] if n in up.prior_dominated else [])
                            for n, flags in fit["flags"].items()}
        post = up.posterior
        if post is not None and (up.variability or not np.array_equal(post.mean, up.result.values)):
            # the structure's values are the posterior's of mu where it is not this record's fit (the records disagree
            # beyond their noise; under model error a record moves only what it informs, and a block whose records
            # disagree is their combination): the fit stays as fit_parameters and fit_std
            summary["fit_parameters"], summary["fit_std"] = summary["parameters"], summary["std"]
            std = [math.sqrt(v) for v in post.cov.diagonal()]
            summary["parameters"] = dict(zip(post.names, map(float, post.mean)))
            summary["std"] = dict(zip(post.names, std))
            summary["interval"] = {n: list(credible_interval(float(m), s, b)) for n, m, s, b in
                                   zip(post.names, post.mean, std, up.result.bounds)}
        return cls(**summary, record_ids=up.fitted, folded=up.folded, conflict=up.conflict,
                   not_folded=None if up.folded else up.error,
                   records_folded=len(post.records) if post else 0, first_record=post.records[0] if post else None,
                   alerts=[a.to_dict() for a in up.alarms] + list(up.sensor_alerts), restarted=up.restarted,
                   block_test=up.block_test,
                   cusum={n: st.S for n, st in post.cusum.items()} if post else {}, alert_threshold=threshold,
                   alert_rate=alert_rate, variability=up.variability, predictive_std=up.predictive_std,
                   learning=up.learning, profile=up.profile, predictions=up.predictions, covariates=up.covariates,
                   previous_estimate=previous_estimate, timing=dict(timing or {}))

    @classmethod
    def from_result(cls, result: IdentificationResult) -> Estimate:
        """The estimate of one identification on its own (hysid identify): the fit's summary, no monitoring."""
        fit = result.to_dict()
        return cls(**{k: fit[k] for k in FIT_FIELDS + FIT_LATER if k in fit})

    def committed(self, structure: str, estimate_id: int | None, created: float | None) -> Estimate:
        """The same estimate as stored: with its structure, id and commit time."""
        return replace(self, structure=structure, id=estimate_id, created=created)

    def to_json(self) -> dict:
        """The published payload (a JSON object; the service's ids are left out until they are set)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        for name in ("structure", "id", "created"):
            if out[name] is None:
                del out[name]
        return out

    @classmethod
    def from_json(cls, data: dict) -> Estimate:
        """An estimate from its payload; fields unknown here (a newer service's) are left out. ValueError
        naming the fields that are missing."""
        known = {f.name for f in fields(cls)}
        required = [f.name for f in fields(cls) if f.name in FIT_FIELDS]
        missing = [n for n in required if n not in data]
        if missing:
            raise ValueError(f"an estimate needs the fields {missing}")
        return cls(**{k: v for k, v in data.items() if k in known})

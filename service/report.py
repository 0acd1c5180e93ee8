"""`hysid report`: a structure's history as one self-contained HTML page (figures embedded as PNG data)
and the figures as PNG files, from the service's documented queries only; the fitted response and the
hysteresis loops of the latest record are simulated here, with the FMU, from the estimates' parameters."""

from __future__ import annotations

import datetime as dt
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hysid.estimate import Estimate
from hysid_service.client import Client, ServiceError
from hysid_service.report_html import render, render_index, utc
from hysid_service.schema import STRUCTURE, STRUCTURES, key

#: the figures of a structure's page (PNG files of these names), in page order
FIGURES = ("sequence", "modal", "cusum", "predictions", "fit", "hysteresis")
_DURATION = re.compile(r"^(\d+(?:\.\d+)?)\s*([smhdw])$")
_SECONDS = {"s": 1, "m": 60, "h": 3600, "d": 86400, "w": 7 * 86400}


def parse_when(text: str | None, now: float | None = None) -> float | None:
    """--since/--until: seconds since the epoch, an ISO 8601 date or time (UTC unless it names an offset),
    or a span back from now ("90m", "24h", "7d", "2w"); ValueError naming the forms otherwise."""
    if text is None or not text.strip():
        return None
    text = text.strip()
    m = _DURATION.match(text)
    if m:
        return (time.time() if now is None else now) - float(m.group(1)) * _SECONDS[m.group(2)]
    try:
        return float(text)
    except ValueError:
        pass
    try:
        when = dt.datetime.fromisoformat(text)
    except ValueError:
        raise ValueError(f"{text!r} is not a time: give seconds since the epoch, an ISO 8601 date or time "
                         "(2024-05-01, 2024-05-01T12:00, UTC unless an offset is given) or a span back from now "
                         "(90m, 24h, 7d, 2w)") from None
    return (when if when.tzinfo else when.replace(tzinfo=dt.UTC)).timestamp()


# ------------------------------------------------------------------------------------------------ the data
@dataclass
class Snapshot:
    """What the service says about one structure: its config, the estimates of the window (oldest first),
    its records, its status, and the data of the latest estimate's new record."""

    structure: str
    config: dict
    estimates: list[Estimate]
    estimates_truncated: bool
    records: list[dict]
    records_truncated: bool
    status: dict
    record: dict | None
    endpoint: str
    since: float | None = None
    until: float | None = None
    generated: float = field(default_factory=time.time)

    @property
    def alerts(self) -> list[dict]:
        """The structure's alerts of every kind (the latest --max-listing of them, oldest first)."""
        return self.status.get("alerts") or []

    @property
    def change_alerts(self) -> list[dict]:
        """The alerts of the stiffness-change test, oldest first."""
        return change_alerts(self.alerts)

    @property
    def sensor_alerts(self) -> list[dict]:
        """The sensor faults and recoveries, oldest first."""
        return sensor_alerts(self.alerts)

    @property
    def faulty(self) -> dict[str, dict]:
        """The channels faulty now: channel -> its latest sensor alert (no recovery after it)."""
        return faulty_channels(self.alerts)


def alert_kind(alert: dict) -> str:
    """An alert's kind: "change" (a story stiffness's change test; alerts stored by earlier versions carry no
    kind), "sensor" (a sensor fault found in a record) or "sensor-recovered" (a faulty channel passes again)."""
    return alert.get("kind") or "change"


def change_alerts(alerts: list[dict]) -> list[dict]:
    """The change alerts of `alerts`, in their order."""
    return [a for a in alerts if alert_kind(a) == "change"]


def sensor_alerts(alerts: list[dict]) -> list[dict]:
    """The sensor faults and recoveries of `alerts`, in their order."""
    return [a for a in alerts if alert_kind(a) in ("sensor", "sensor-recovered")]


def faulty_channels(alerts: list[dict]) -> dict[str, dict]:
    """Of `alerts` (oldest first), each channel whose latest sensor alert is a fault that no recovery followed:
    channel -> that alert, in the order the faults were raised."""
    faulty: dict[str, dict] = {}
    for a in alerts:
        kind, channel = alert_kind(a), a.get("channel")
        if kind in ("sensor", "sensor-recovered"):
            faulty.pop(channel, None)
            if kind == "sensor":
                faulty[channel] = a
    return faulty


def gather(client: Client, structure: str, since: float | None = None, until: float | None = None) -> Snapshot:
    """Ask the service for everything a page shows; ServiceError as the service refuses (unknown structure...)."""
    config = client.request(key(structure, "config"))
    window = ";".join(f"{name}={value!r}" for name, value in (("since", since), ("until", until)) if value is not None)
    listing = client.request(key(structure, "estimates") + (f"?{window}" if window else ""))
    records = client.request(key(structure, "records"))
    status = client.request(key(structure, "status"))
    estimates = [Estimate.from_json(e) for e in listing["estimates"]]
    record = None
    if estimates:
        rid = estimates[-1].record_ids[-1]
        # ';' separates selector parameters: such an id cannot be asked for by name (the latest identified
        # record is asked for instead, and kept only if it is the one)
        selector = key(structure, "record") + ("" if ";" in rid else f"?id={rid}")
        try:
            record = client.request(selector)
        except ServiceError as exc:
            if exc.code != "not_found":
                raise
        if record is not None and record.get("record_id") != rid:
            record = None
    return Snapshot(structure, config, estimates, bool(listing.get("truncated")), records["records"],
                    bool(records.get("truncated")), status, record, client.endpoint, since, until)


def structures(client: Client) -> tuple[list[str], bool]:
    """The structures every reachable service instance serves (hysid/_structures, all replies merged), and
    whether any instance's listing was truncated; ServiceError when none answers."""
    names, truncated = set(), False
    for ok, data in client.replies(STRUCTURES):
        answer = client.answer(STRUCTURES, ok, data)
        names.update(answer["structures"])
        truncated = truncated or bool(answer.get("truncated"))
    return sorted(names), truncated


# ----------------------------------------------------------------------------------------- the figures
class Simulators:
    """FMUs loaded once per (levels, input) for a run of reports, closed together."""

    def __init__(self) -> None:
        self._sims: dict = {}

    def get(self, levels: int, input: str):
        from hysid.simulator import Simulator
        if (levels, input) not in self._sims:
            self._sims[levels, input] = Simulator(levels, input=input)
        return self._sims[levels, input]

    def close(self) -> None:
        for sim in self._sims.values():
            sim.close()
        self._sims.clear()

    def __enter__(self) -> Simulators:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class RecordFit:
    """The latest record against the latest estimate's model: per channel the RMS of the measured signal,
    of the residual, and the service's noise estimate for that record."""

    record_id: str
    channels: list[str]
    rms_measured: dict[str, float]
    rms_residual: dict[str, float]
    noise: dict[str, float]


def x_values(snap: Snapshot, by: str) -> tuple[np.ndarray, str]:
    """Each estimate's place on the x axis: its time (epoch s), or the number of its new record in the
    structure's arrival order (1 = the first record stored)."""
    if by == "time":
        return np.array([e.created for e in snap.estimates], float), "time (UTC)"
    total = sum((snap.status.get("records") or {}).values())
    offset = total - len(snap.records)  # records older than the listing
    number = {r["record_id"]: offset + i + 1 for i, r in enumerate(snap.records)}
    return np.array([number.get(e.record_ids[-1], np.nan) for e in snap.estimates], float), \
        "record (arrival order)"


def record_x(snap: Snapshot, by: str) -> tuple[np.ndarray, str]:
    """Each estimate's new record on the x axis: the time it was received (epoch s; the estimate's own where the
    listing lacks the record), or its number in arrival order."""
    if by != "time":
        return x_values(snap, by)
    received = {r["record_id"]: r.get("received") for r in snap.records}
    return np.array([received.get(e.record_ids[-1]) or e.created for e in snap.estimates], float), \
        "record received (UTC)"


def _alerts_on_axis(snap: Snapshot, x: np.ndarray) -> list[dict]:
    where = {e.id: xi for e, xi in zip(snap.estimates, x)}
    return [dict(a, x=where[a["estimate_id"]]) for a in snap.change_alerts if a.get("estimate_id") in where]


def write_figures(snap: Snapshot, out: Path, by: str, sims: Simulators) -> tuple[dict[str, Path], RecordFit | None]:
    """The page's figures as PNG files in `out` (those the data allow), and the latest record's fit."""
    from hysid.building import BuildingError
    from hysid.figures import plot_cusum, plot_fit, plot_hysteresis, plot_modal, plot_predictions, plot_sequence
    from hysid.records import GroundMotion
    from hysid_service.payloads import model_building
    paths: dict[str, Path] = {}
    if not snap.estimates:
        return paths, None
    x, xlabel = x_values(snap, by)
    alerts = _alerts_on_axis(snap, x)
    dates = by == "time"
    payloads = [e.to_json() for e in snap.estimates]  # the figures read estimates as result dicts
    paths["sequence"] = plot_sequence(x, payloads, out / "sequence.png", alerts=alerts, xlabel=xlabel,
                                      dates=dates, title=f"{snap.structure}: estimates +- 2 std (hollow: "
                                                         "prior-dominated; red: alert)")
    if any(e.modal is not None for e in snap.estimates):
        xr, rlabel = record_x(snap, by)
        paths["modal"] = plot_modal(xr, payloads, out / "modal.png", xlabel=rlabel, dates=dates,
                                    title=f"{snap.structure}: each record's lowest stable modal frequency beside the "
                                          "story stiffnesses")
    if any(e.cusum for e in snap.estimates):
        paths["cusum"] = plot_cusum(x, payloads, out / "cusum.png", alerts=alerts, xlabel=xlabel, dates=dates,
                                    title=f"{snap.structure}: stiffness-loss test, CUSUM S of the standardized "
                                          "innovations and its alarm threshold h")
    if any(any(n.startswith("k[") for n in e.predictions or {}) for e in snap.estimates):
        xr, rlabel = record_x(snap, by)
        paths["predictions"] = plot_predictions(xr, payloads, out / "predictions.png", xlabel=rlabel, dates=dates,
                                                title=f"{snap.structure}: each record's own stiffness against the "
                                                      "prediction before it, and the innovation")
    if snap.record is None:
        return paths, None
    latest, first = snap.estimates[-1], snap.estimates[0]
    rec = snap.record
    try:
        building = model_building(snap.config, latest.to_json())
    except BuildingError:  # masses alone and an estimate without its model (of an earlier version): nothing to run
        return paths, None
    motion = GroundMotion(np.asarray(rec["ag"], float), float(rec["dt"]), rec["record_id"], float(rec.get("t0", 0.0)))
    sim = sims.get(building.levels, snap.config.get("input", "cubic"))
    fitted = sim.run(building.with_values(latest.parameters), motion)
    channels = [c for c in snap.config["measured"] if c in rec["channels"]]
    measured = {c: np.asarray(rec["channels"][c], float) for c in channels}
    paths["fit"] = plot_fit(fitted.t, measured, {c: fitted[c] for c in channels}, out / "fit.png",
                            f"record {rec['record_id']}: measured and fitted (estimate {latest.id})")
    noise = (latest.noise_estimate or [{}])[-1]  # the record's own: the last of the records fitted
    fit = RecordFit(rec["record_id"], channels,
                    {c: float(np.sqrt(np.mean(measured[c] ** 2))) for c in channels},
                    {c: float(np.sqrt(np.mean((measured[c] - fitted[c]) ** 2))) for c in channels},
                    {c: noise[c] for c in channels if noise.get(c) is not None})
    if building.nonlinear_stories():
        loops = {}
        try:
            loops[f"first estimate ({first.id}, {utc(first.created)})"] = \
                sim.run(building.with_values(first.parameters), motion)
        except BuildingError:  # a first estimate of an earlier config (other names or levels): the latest alone
            pass
        loops[f"latest estimate ({latest.id}, {utc(latest.created)})"] = fitted
        paths["hysteresis"] = plot_hysteresis(loops, building, out / "hysteresis.png",
                                              f"record {rec['record_id']}: hysteresis")
    return paths, fit


def write_report(snap: Snapshot, out: str | Path, by: str = "time", sims: Simulators | None = None) -> Path:
    """Write `out`/index.html and the figures as PNG; returns the page's path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for name in FIGURES:  # a figure the data no longer allow must not linger from an earlier report
        (out / f"{name}.png").unlink(missing_ok=True)
    own = sims is None
    sims = sims or Simulators()
    try:
        paths, fit = write_figures(snap, out, by, sims)
    finally:
        if own:
            sims.close()
    page = out / "index.html"
    page.write_text(render(snap, paths, fit, by), encoding="utf-8")
    return page


# ------------------------------------------------------------------------------------ the index of many
@dataclass
class Row:
    """One structure on the index page."""

    structure: str
    latest: Estimate | None = None
    changes: dict[str, tuple[float, bool]] = field(default_factory=dict)  # k[i] -> (relative change, significant)
    alerts: list[dict] = field(default_factory=list)  # the change alerts
    counts: dict[str, int] = field(default_factory=dict)
    error: str | None = None
    faulty: dict[str, dict] = field(default_factory=dict)  # channel -> its sensor alert, for the channels faulty now

    @property
    def worst_loss(self) -> float:
        """The largest relative loss of a story stiffness since the first estimate (negative: all stiffer)."""
        return max((-c for c, _ in self.changes.values()), default=0.0)

    def severity(self) -> tuple:
        """Sort key, worst first: with change alerts, then without a report, then with a faulty channel, then by
        the largest stiffness loss (those without an estimate last)."""
        return (not self.alerts, not self.error, not self.faulty, self.latest is None, -self.worst_loss,
                self.structure)


def summarize(snap: Snapshot) -> Row:
    """A structure's index row: its latest estimate, each story stiffness's change since the first estimate
    of the window (significant when the two 95 % intervals do not overlap), its change alerts, its channels
    faulty now and its record counts."""
    row = Row(snap.structure, snap.estimates[-1] if snap.estimates else None, alerts=snap.change_alerts,
              counts=snap.status.get("records") or {}, faulty=snap.faulty)
    if snap.estimates:
        first, last = snap.estimates[0], snap.estimates[-1]
        for n, v in last.parameters.items():
            if n.startswith("k[") and first.parameters.get(n):
                a, b = (first.interval or {}).get(n), (last.interval or {}).get(n)
                apart = bool(a and b and None not in a + b and (b[1] < a[0] or b[0] > a[1]))
                row.changes[n] = ((v - first.parameters[n]) / first.parameters[n], apart)
    return row


def write_all(client: Client, out: str | Path, since: float | None = None, until: float | None = None,
              by: str = "time") -> tuple[Path, list[Row]]:
    """One page per structure the service lists, in `out`/<structure>/, and `out`/index.html."""
    from hysid.building import BuildingError
    from hysid.simulator import SimulationError
    out = Path(out)
    names, truncated = structures(client)
    rows = []
    with Simulators() as sims:
        for name in names:
            if not STRUCTURE.match(name):  # a folder name: never a path from elsewhere
                rows.append(Row(name, error="not a structure name"))
                continue
            try:
                snap = gather(client, name, since, until)
                write_report(snap, out / name, by, sims)
                rows.append(summarize(snap))
            except (ServiceError, BuildingError, SimulationError) as exc:  # one structure's failure hides no other
                rows.append(Row(name, error=str(exc)))
    out.mkdir(parents=True, exist_ok=True)
    page = out / "index.html"
    rows.sort(key=Row.severity)
    page.write_text(render_index(rows, client.endpoint, truncated, time.time()), encoding="utf-8")
    return page, rows

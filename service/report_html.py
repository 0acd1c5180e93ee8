"""The HTML of `hysid report`: a structure's page and the index of many, self-contained (inline style,
figures as PNG data URIs, no script, nothing fetched). Every text from the service is escaped: record ids
and errors come from data boxes."""

from __future__ import annotations

import base64
import datetime as dt
import html
import math
from pathlib import Path
from typing import TYPE_CHECKING

from hysid.building import parameter_unit, per_unit_mass
from hysid.result import plural, status_label

if TYPE_CHECKING:
    from hysid.estimate import Estimate
    from hysid_service.report import RecordFit, Row, Snapshot

STATUSES = ("identified", "failed", "gap", "pending")
CSS = """
body { font: 14px/1.4 system-ui, sans-serif; margin: 1.5em auto; max-width: 1400px; padding: 0 1em; color: #222; }
h1 { font-size: 1.6em; margin-bottom: .2em; }
h2 { font-size: 1.25em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
.meta { color: #555; } table { border-collapse: collapse; margin: .5em 0; }
td, th { border: 1px solid #ccc; padding: .2em .6em; text-align: left; vertical-align: top; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
th { background: #f0f0f0; } img { max-width: 100%; height: auto; display: block; margin: .5em 0; }
.alert { background: #fde2e1; border: 1px solid #d33; padding: .6em 1em; }
.ok { background: #e6f4e6; border: 1px solid #393; padding: .6em 1em; }
.failed, .gap, .worse { color: #b00; } .worse { font-weight: bold; } .pending, .flag { color: #a60; }
"""


def utc(t: float | None) -> str:
    """A time as the pages show it: UTC, to the second."""
    return "" if t is None else dt.datetime.fromtimestamp(t, dt.UTC).strftime("%Y-%m-%d %H:%M:%S")


def _e(x) -> str:
    return html.escape(str(x), quote=True)


def _num(x, fmt: str) -> str:
    return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def _interval(value, bounds) -> str:
    lo, hi = bounds if bounds else (None, None)
    return f"{_num(value, '.6g')} [{_num(lo, '.6g')}, {_num(hi, '.6g')}]"


def _percent(x) -> str:
    return _num(None if x is None else x * 100, "+.2f")


def _table(table_id: str, head: list[str], rows: list[list[str]], numeric: set[int] = frozenset()) -> str:
    """A table with id `table_id`; cells are HTML already, the `numeric` columns right-aligned."""
    th = "".join(f"<th>{_e(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f'<td class="num">{c}</td>' if j in numeric else f"<td>{c}</td>"
                                    for j, c in enumerate(row)) + "</tr>\n" for row in rows)
    return f'<table id="{table_id}"><thead><tr>{th}</tr></thead><tbody>\n{body}</tbody></table>'


def _img(name: str, path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<figure><img id="fig-{name}" src="data:image/png;base64,{data}" alt="{_e(alt)}"></figure>'


def alert_text(a: dict) -> str:
    """One alert in a sentence: before and after with their 95 % intervals, the change, statistic > threshold."""
    return (f"{_e(a.get('parameter'))}: {_interval(a.get('before'), a.get('before_interval'))} &rarr; "
            f"{_interval(a.get('after'), a.get('after_interval'))} ({_percent(a.get('change'))} %), CUSUM "
            f"{_num(a.get('statistic'), '.2f')} &gt; {_num(a.get('threshold'), '.2f')}")


def fault_text(a: dict) -> str:
    """A sensor fault's channel and kind, with the channel it was exchanged with and whether it was left out."""
    other = f" (with {_e(a['other'])})" if a.get("other") else ""
    return f"{_e(a.get('channel'))} {_e(a.get('fault'))}{other}" + \
        (" (left out of the fit)" if a.get("left_out") else "")


def _faulty_text(faulty: dict[str, dict]) -> str:
    """The channels faulty now, each with its fault and the record it was found in."""
    return "; ".join(f"{fault_text(a)} from record {_e(a.get('record'))}" for a in faulty.values())


def _counts(counts: dict) -> str:
    return ", ".join(f"{counts.get(k, 0)} {k}" for k in STATUSES)


def latest_rows(est: Estimate) -> list[list[str]]:
    """The latest estimate's table: parameter, unit, value, std, 95 % interval, prior std, data share, the
    record-to-record std, flags."""
    rows = []
    per_kg = per_unit_mass(((est.start or {}).get("building") or {}).get("m", []))
    for n, v in est.parameters.items():
        lo, hi = (est.interval or {}).get(n) or (None, None)
        flags = (est.flags or {}).get(n) or []
        rows.append([_e(n), _e(parameter_unit(n, per_kg)), _num(v, ".6g"),
                     _num(est.std.get(n), ".3g"), f"[{_num(lo, '.6g')}, {_num(hi, '.6g')}]",
                     _num((est.prior_std or {}).get(n), ".3g"),
                     _num((est.data_share or {}).get(n), ".2f"),
                     _num((est.variability or {}).get(n, 0.0), ".3g"),
                     f'<span class="flag">{_e(", ".join(flags))}</span>' if flags else ""])
    return rows


def _header(snap: Snapshot) -> list[str]:
    window = (f"; estimates from {utc(snap.since)} UTC" if snap.since else "") + \
        (f" until {utc(snap.until)} UTC" if snap.until else "")
    out = [f"<h1>hysid report: {_e(snap.structure)}</h1>",
           f'<p class="meta">generated {utc(snap.generated)} UTC from the service at {_e(snap.endpoint)} (instance '
           f"{_e(snap.status.get('service', '?'))}); records: {_counts(snap.status.get('records') or {})}{window}</p>"]
    alerts = snap.change_alerts
    if alerts:
        out.append(f'<p class="alert" id="alert-state"><b>{len(alerts)} change alert{"s" * (len(alerts) > 1)}</b>; '
                   f"the latest: {alert_text(alerts[-1])}, estimate {_e(alerts[-1].get('estimate_id'))}</p>")
    else:
        out.append('<p class="ok" id="alert-state">No change alert.</p>')
    faulty = snap.faulty
    if faulty:
        out.append(f'<p class="alert" id="sensor-state"><b>{len(faulty)} faulty channel{"s" * (len(faulty) > 1)}'
                   "</b> (a sensor fault, not a change of the structure): "
                   + "; ".join(f"{fault_text(a)} from record {_e(a.get('record'))} (estimate "
                               f"{_e(a.get('estimate_id'))}): {_e(a.get('detail') or '')}" for a in faulty.values())
                   + "</p>")
    if snap.status.get("last_error"):
        out.append(f'<p class="alert">last error: {_e(snap.status["last_error"])}</p>')
    return out


def _latest(snap: Snapshot, paths: dict[str, Path], by: str) -> list[str]:
    if not snap.estimates:
        return ["<p>No estimate yet" + (" in this window" if snap.since or snap.until else "") + ".</p>"]
    est = snap.estimates[-1]
    test = est.fit_test or {}
    # the residual analysis is decided by its tests (Holm over the channels), not by its summed statistic against that
    # sum's quantile, which can read "20.6 against 20.5, passed": its verdict in words; a single test's numbers
    outcome = 'passed' if test.get('passed') else 'failed'
    against = f"{_e(test['verdict'])}, {outcome}" if test.get("verdict") else \
        f"{_num(test.get('statistic'), '.3g')} against {_num(test.get('threshold'), '.3g')}, {outcome}"
    fit_test = (f"; fit test: {_e(test.get('test', ''))}: {against}; the fit explains "
                f"{_num(test.get('explained'), '.3f')} of the signal" if test else "")
    label = _e(status_label(est.status_name, est.converged))
    # a fit whose std holds as it is, plain; a best fit or no fit in bold
    plain = est.status_name in ("converged", "coloured_noise") if est.status_name else est.converged
    converged = label if plain else f"<b>{label}</b>"
    restarted = getattr(est, "restarted", None)
    restarted = f"; the change test started afresh at this record: {_e(restarted)}" if restarted else ""
    # masses alone: the model (its parameters, the start of its fits) was drawn from a record
    drawn = f"; the model was drawn from record {_e(est.start.get('record'))} (the config gives the masses alone)" \
        if est.start else ""
    return ["<h2>Latest estimate</h2>",
            f'<p id="latest-meta">estimate {_e(est.id)}, {utc(est.created)} UTC, after record '
            f'{_e(est.record_ids[-1])} (records fitted together: {_e(", ".join(est.record_ids))}; '
            f'{_e(plural(est.records_folded, "record"))} folded in); {converged} ({_e(est.reason or "")})'
            f"{fit_test}{restarted}{drawn}</p>",
            _table("latest", ["parameter", "unit", "value", "std", "95 % interval", "prior std", "data share",
                              "record-to-record std", "flags"], latest_rows(est), {2, 3, 4, 5, 6, 7}),
            "<p>data share: the share of a parameter's prior variance that the records removed (1: the data "
            "alone; near 0: the value is the prior's); prior-dominated: below the threshold. Record-to-record "
            "std: how far the records' own best fits scatter beyond their noise, learnt from the records where "
            "the model does not describe them fully (0 where it does); the value and std are then those of the "
            "structure across records.</p>",
            f"<h2>Parameters {'over time' if by == 'time' else 'record by record'}</h2>",
            f"<p>{len(snap.estimates)} estimates"
            + (" (the latest the service lists: truncated)" if snap.estimates_truncated else "") + ".</p>",
            _img("sequence", paths["sequence"], "each parameter's estimate with +-2 std")]


def modes_rows(modal: dict) -> list[list[str]]:
    """A record's modes: number, frequency and its spread across orders [Hz], damping and its spread [%], MPC,
    shape at the channels."""
    def percent(x):
        return None if x is None else 100 * x
    return [[str(j), _num(m.get("frequency"), ".4g"), _num(m.get("frequency_std"), ".2g"),
             _num(percent(m.get("damping")), ".3g"), _num(percent(m.get("damping_std")), ".2g"),
             _num(m.get("mpc"), ".2f"), _e(", ".join(f"{c} {v:.2f}" for c, v in (m.get("shape") or {}).items()))]
            for j, m in enumerate(modal.get("modes") or [], 1)]


def _modal(snap: Snapshot, paths: dict[str, Path]) -> list[str]:
    if "modal" not in paths:
        return []
    out = ["<h2>Modal frequency record by record</h2>",
           "<p>Each record's linear modal identification (subspace, from the ground acceleration to the absolute "
           "accelerations, published on hysid/&lt;s&gt;/modal before the record's fit): its lowest stable mode (bars: "
           "the spread across model orders; a grey x: no mode stable in enough orders, or no modal estimate), beside "
           "each story stiffness's estimate +- 2 std. A structure that softens shows both falling; a strong "
           "record's linear frequency is its secant one, below the weak records'. A mode is sought where it completes "
           "5 cycles in the record (above 1.25 Hz in a 4 s record) and shown where the stability rule keeps it "
           "(a strongly yielding isolator's equivalent damping and frequency move with the amplitude): the lowest "
           "stable one may be the structure's second, an isolation layer's first mode needing a longer record.</p>",
           _img("modal", paths["modal"], "each record's lowest stable modal frequency beside the story stiffnesses")]
    est = snap.estimates[-1]
    modal, rid = est.modal, _e(est.record_ids[-1])
    if modal is None:
        out.append(f"<p>Record {rid} has no modal estimate.</p>")
    elif not modal.get("modes"):
        out.append(f"<p>No stable mode in record {rid}: {_e('; '.join(modal.get('notes') or []))}</p>")
    else:
        out.append(f"<p>The modes of record {rid}:</p>")
        out.append(_table("modes", ["mode", "frequency [Hz]", "spread [Hz]", "damping [%]", "spread [%]", "MPC",
                                    "shape"], modes_rows(modal), {1, 2, 3, 4, 5}))
    return out + left_out_lines(modal, rid)


def left_out_lines(modal: dict | None, rid: str) -> list[str]:
    """The modal estimate's channels left out (hysid.modal.channels_left_out), one paragraph each with why; `rid`
    escaped already."""
    return [f"<p>{_e(channel)} left out of record {rid}'s modes: {_e(why)}</p>"
            for channel, why in ((modal or {}).get("left_out") or {}).items()]


def _alerts(snap: Snapshot, paths: dict[str, Path]) -> list[str]:
    out = ["<h2>Change test and alerts</h2>"]
    if "cusum" in paths:
        out.append(_img("cusum", paths["cusum"], "CUSUM statistic of each story stiffness and its threshold"))
    if "predictions" in paths:
        out.append("<p>Each record's own estimate of a story stiffness beside the prediction made before it, given "
                   "the record's covariates (its peak ground acceleration, its spectral acceleration at the "
                   "structure's first period, and what its data box sent), and the innovation the change test "
                   "reads: what the covariates and the record-to-record variability do not explain.</p>")
        out.append(_img("predictions", paths["predictions"], "each record's own stiffness against its prediction "
                        "and the innovation"))
    alerts = snap.change_alerts
    if not alerts:
        return out + ["<p>No change alert.</p>"]
    created = {e.id: e.created for e in snap.estimates}
    rows = [[_e(a.get("estimate_id")), utc(created.get(a.get("estimate_id"))), _e(a.get("parameter")),
             _interval(a.get("before"), a.get("before_interval")), _interval(a.get("after"), a.get("after_interval")),
             _percent(a.get("change")), _num(a.get("statistic"), ".3g"), _num(a.get("threshold"), ".3g"),
             _e(", ".join(a.get("records") or []))] for a in reversed(alerts)]
    out.append(_table("alerts", ["estimate", "time (UTC)", "parameter", "before [95 %]", "after [95 %]", "change %",
                                 "statistic", "threshold", "records"], rows, {5, 6, 7}))
    last = alerts[-1]
    if last.get("test"):
        out.append(f"<p>test: {_e(last['test'])}; false alarms {_e(last.get('false_alarm_rate'))} per record.</p>")
    return out


def sensor_rows(snap: Snapshot) -> list[list[str]]:
    """The sensor faults and recoveries, the latest first: estimate, time, record, channel, fault, detail, left out."""
    created = {e.id: e.created for e in snap.estimates}
    rows = []
    for a in reversed(snap.sensor_alerts):
        if a.get("kind") == "sensor-recovered":
            fault = f"recovered (was {_e(a.get('fault'))} from record {_e(a.get('since'))})"
            left_out = ""
        else:
            fault = f'<span class="failed">{_e(a.get("fault"))}</span>' + \
                (f" (with {_e(a['other'])})" if a.get("other") else "")
            left_out = "yes" if a.get("left_out") else "no"
        rows.append([_e(a.get("estimate_id")), utc(created.get(a.get("estimate_id"))), _e(a.get("record")),
                     _e(a.get("channel")), fault, _e(a.get("detail") or ""), left_out])
    return rows


def _sensors(snap: Snapshot) -> list[str]:
    out = ["<h2>Sensor faults</h2>"]
    if not snap.sensor_alerts:
        return out + ["<p>No sensor fault.</p>"]
    out.append("<p>A record's channel whose data a sensor fault explains (dead, flat, clipped, spikes, gap, offset, "
               "drift, units, gain, sign, clock, swapped, incoherent) is reported here, not as a change of the "
               "structure; left out: the channel was left out of the fit. A recovery: the channel passes its checks "
               "again and is fitted again.</p>")
    out.append(_table("sensor-alerts", ["estimate", "time (UTC)", "record", "channel", "fault", "detail", "left out"],
                      sensor_rows(snap)))
    return out


def _record(snap: Snapshot, paths: dict[str, Path], fit: RecordFit | None) -> list[str]:
    if fit is None:
        return ["<p>The latest estimate's record is not available from the service.</p>"] if snap.estimates else []
    out = [f"<h2>Latest record: {_e(fit.record_id)}</h2>",
           _img("fit", paths["fit"], "measured and fitted accelerations of the latest record"),
           _table("fit", ["channel", "RMS measured", "RMS residual", "noise std (the service's estimate)"],
                  [[_e(c), _num(fit.rms_measured[c], ".4g"), _num(fit.rms_residual[c], ".4g"),
                    _num(fit.noise.get(c), ".4g")] for c in fit.channels], {1, 2, 3})]
    if "hysteresis" in paths:
        out.append(_img("hysteresis", paths["hysteresis"], "hysteresis loops of the latest and the first estimate"))
    return out


def _records(snap: Snapshot) -> list[str]:
    restarted = {e.record_ids[-1]: getattr(e, "restarted", None) for e in snap.estimates if e.record_ids}
    rows = [[_e(r["record_id"]), utc(r.get("received")), f'<span class="{_e(r["status"])}">{_e(r["status"])}</span>',
             _e(r.get("error") or ""),
             f"the change test started afresh: {_e(restarted[r['record_id']])}"
             if restarted.get(r["record_id"]) else ""] for r in snap.records]
    told = f"the latest {len(snap.records)} (truncated)" if snap.records_truncated else str(len(snap.records))
    return ["<h2>Records</h2>", f"<p>{told}, oldest first.</p>",
            _table("records", ["record", "received (UTC)", "status", "error", "note"], rows)]


def render(snap: Snapshot, paths: dict[str, Path], fit: RecordFit | None, by: str = "time") -> str:
    """A structure's page: alert state (and the channels faulty now), the latest estimate's table, the parameters
    over time, the modal frequency record by record, the change test and its alerts, the sensor faults, the latest
    record's fit and hysteresis, the records with their status."""
    parts = _header(snap) + _latest(snap, paths, by) + _modal(snap, paths) + _alerts(snap, paths) + \
        _sensors(snap) + _record(snap, paths, fit) + _records(snap)
    return page(f"hysid report: {snap.structure}", "\n".join(parts))


def render_index(rows: list[Row], endpoint: str, truncated: bool, generated: float) -> str:
    """The index of many structures, one row each, in the order given (worst first)."""
    cells = []
    for r in rows:
        changes = ", ".join(f'<span class="worse">{_e(n)} {c * 100:+.2f} %</span>' if apart else
                            f"{_e(n)} {c * 100:+.2f} %" for n, (c, apart) in r.changes.items())
        if r.error:
            state = f'<span class="failed">no report: {_e(r.error)}</span>'
        elif r.alerts:
            state = f'<span class="worse">{len(r.alerts)} alert{"s" * (len(r.alerts) > 1)} of the change test</span>' \
                    f"; latest: {alert_text(r.alerts[-1])}"
        else:
            state = "no change alert" if r.faulty else "none"
        if r.faulty and not r.error:
            state += f'; <span class="failed">faulty: {_faulty_text(r.faulty)}</span>'
        latest = f"{_e(r.latest.id)}, {utc(r.latest.created)}" if r.latest else "none"
        cells.append([f'<a href="{_e(r.structure)}/index.html">{_e(r.structure)}</a>', latest, _counts(r.counts),
                      changes, state])
    body = (f"<h1>hysid report: {len(rows)} structures</h1>"
            f'<p class="meta">generated {utc(generated)} UTC from the service at {_e(endpoint)}'
            + ("; the service's listing was truncated" if truncated else "")
            + ". Worst first: structures with change alerts, then those without a report, then those with a "
            "faulty channel, then by the largest loss of a story stiffness since the first estimate. Bold: the "
            "first and the latest 95 % intervals do not overlap.</p>"
            + _table("structures", ["structure", "latest estimate (UTC)", "records",
                                    "stiffness change since the first estimate", "alerts"], cells))
    return page(f"hysid report: {len(rows)} structures", body)


def page(title: str, body: str) -> str:
    """A whole HTML document."""
    return (f'<!doctype html>\n<html lang="en"><head><meta charset="utf-8"><title>{_e(title)}</title>'
            f"<style>{CSS}</style></head>\n<body>\n{body}\n</body></html>\n")

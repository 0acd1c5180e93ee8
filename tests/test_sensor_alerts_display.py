"""Sensor alerts beside change alerts, as the report page, its index and `hysid watch` show them: the page
rendered from a snapshot in memory (no service), `hysid watch` against a fake client."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from hysid.estimate import FIT_FIELDS, Estimate

pytest.importorskip("zenoh")  # hysid_service.report imports the client, which needs zenoh
from test_report import Page as ReportPage  # noqa: E402
from test_watch import RacingClient  # noqa: E402

from hysid_service import cli as service_cli  # noqa: E402
from hysid_service.report import Snapshot, _alerts_on_axis, faulty_channels, summarize  # noqa: E402
from hysid_service.report_html import render, render_index  # noqa: E402

T0 = 1_700_000_000.0
PARAMETERS = {"k[1]": 240e3, "k[2]": 240e3}
DETAIL = "a[2] reads 0.5 % of the RMS the model predicts: a dead sensor (or its cable)"
RESTARTED = "the channels changed from a[1], a[2], a[3] to a[1], a[3] (a[2] left out)"


def estimate(eid: int, rid: str, alerts: list[dict] = (), restarted: str | None = None) -> Estimate:
    fit = dict.fromkeys(FIT_FIELDS)
    fit.update(parameters=dict(PARAMETERS), std={n: 1e3 for n in PARAMETERS},
               interval={n: [v - 2e3, v + 2e3] for n, v in PARAMETERS.items()}, prior_std={n: 7e4 for n in PARAMETERS},
               data_share={n: 0.99 for n in PARAMETERS}, flags={n: [] for n in PARAMETERS}, initial={},
               converged=True, reason="converged", undetermined=[], prior_dominated=[])
    return Estimate.from_json(dict(fit, id=eid, created=T0 + 60 * eid, record_ids=[rid], records_folded=eid,
                                   structure="b1", alerts=list(alerts), restarted=restarted))


def change(eid: int) -> dict:
    """A change alert as an earlier version stored it: no kind."""
    return {"parameter": "k[2]", "before": 240e3, "before_interval": [236e3, 244e3], "after": 168e3,
            "after_interval": [164e3, 172e3], "change": -0.3, "statistic": 9.5, "threshold": 5.1,
            "test": "one-sided CUSUM", "records": ["r3"], "structure": "b1", "false_alarm_rate": 0.001,
            "estimate_id": eid}


def dead(eid: int, rid: str, channel: str = "a[2]") -> dict:
    return {"kind": "sensor", "record": rid, "channel": channel, "fault": "dead", "detail": DETAIL, "value": 0.005,
            "other": None, "left_out": True, "structure": "b1", "false_alarm_rate": 0.001, "estimate_id": eid}


def recovered(eid: int, rid: str, since: str, fault: str = "dead", channel: str = "a[2]") -> dict:
    return {"kind": "sensor-recovered", "record": rid, "channel": channel, "fault": fault, "since": since,
            "detail": f"{channel} passes its checks again (faulty since record {since}, {fault}): it is fitted again",
            "structure": "b1", "false_alarm_rate": 0.001, "estimate_id": eid}


def snapshot(alerts: list[dict]) -> Snapshot:
    """Structure b1 after records r1..r3: estimates 1..3, the alerts given (oldest first), each also on its
    estimate; the second estimate's change test started afresh."""
    by_estimate = {e: [a for a in alerts if a["estimate_id"] == e] for e in (1, 2, 3)}
    estimates = [estimate(e, f"r{e}", by_estimate[e], RESTARTED if e == 2 else None) for e in (1, 2, 3)]
    records = [{"record_id": f"r{e}", "received": T0 + 60 * e - 5, "status": "identified", "error": None}
               for e in (1, 2, 3)]
    status = {"records": {"identified": 3}, "alerts": alerts, "service": "test", "latest_estimate": 3}
    return Snapshot("b1", {}, estimates, False, records, False, status, None, "tcp/127.0.0.1:7447", generated=T0)


class Page(ReportPage):
    """The report test's page reader, with rows by header and the page's text."""

    def __init__(self, text: str) -> None:
        self.html = text
        super().__init__(text)

    def rows(self, table: str) -> list[dict[str, str]]:
        head, *body = self.tables[table]
        return [dict(zip(head, r)) for r in body]


def page_of(snap: Snapshot, tmp_path) -> Page:
    figure = tmp_path / "sequence.png"
    figure.write_bytes(b"\x89PNG\r\n\x1a\n")  # embedded as it is: no figure is drawn here
    return Page(render(snap, {"sequence": figure}, None))


# dead then recovered: nothing faulty now; a recovery (of an earlier fault) then a new fault: a[2] faulty now
CASES = {"recovered": [change(3), dead(1, "r1"), recovered(2, "r2", "r1")],
         "faulty": [recovered(1, "r1", "r0", "flat"), dead(2, "r2"), change(3)]}


@pytest.mark.parametrize("case", CASES)
def test_the_page_counts_change_alerts_and_lists_sensor_faults(case, tmp_path):
    alerts = CASES[case]
    page = page_of(snapshot(alerts), tmp_path)
    state = page.texts["alert-state"]
    assert "1 change alert" in state and "1 change alerts" not in state and "k[2]" in state
    (shown,) = page.rows("alerts")  # the change alert alone
    assert shown["parameter"] == "k[2]" and shown["estimate"] == "3" and float(shown["change %"]) == -30.0
    sensors = page.rows("sensor-alerts")
    assert len(sensors) == 2 and [r["channel"] for r in sensors] == ["a[2]", "a[2]"]
    assert list(sensors[0]) == ["estimate", "time (UTC)", "record", "channel", "fault", "detail", "left out"]
    fault, recovery = (sensors[1], sensors[0]) if case == "recovered" else (sensors[0], sensors[1])  # latest first
    assert fault["fault"] == "dead" and fault["left out"] == "yes" and fault["detail"] == DETAIL
    assert fault["time (UTC)"] == "2023-11-14 22:1" + ("4:20" if case == "recovered" else "5:20")
    assert recovery["fault"].startswith("recovered (was ") and recovery["left out"] == ""
    assert "passes its checks again" in recovery["detail"]
    if case == "faulty":
        banner = page.texts["sensor-state"]
        assert "1 faulty channel" in banner and "a[2] dead" in banner and "left out of the fit" in banner
        assert "from record r2" in banner and DETAIL in banner
    else:
        assert "sensor-state" not in page.texts
    # the change test's restart shows beside its record
    notes = {r["record"]: r["note"] for r in page.rows("records")}
    assert notes == {"r1": "", "r2": f"the change test started afresh: {RESTARTED}", "r3": ""}


def test_a_page_without_sensor_alerts_has_no_sensor_table_and_no_banner(tmp_path):
    page = page_of(snapshot([change(3)]), tmp_path)
    assert "sensor-alerts" not in page.tables and "sensor-state" not in page.texts
    assert "<h2>Sensor faults</h2>\n<p>No sensor fault.</p>" in page.html
    assert "1 change alert" in page.texts["alert-state"]
    none = page_of(snapshot([dead(1, "r1")]), tmp_path)
    assert "No change alert." in none.texts["alert-state"] and "alerts" not in none.tables
    assert "a[2] dead" in none.texts["sensor-state"]


def test_the_latest_estimate_says_its_change_test_restarted(tmp_path):
    snap = snapshot([])
    snap.estimates[-1] = estimate(3, "r3", restarted=RESTARTED)
    assert f"the change test started afresh at this record: {RESTARTED}" in page_of(snap, tmp_path).texts["latest-meta"]


def test_only_change_alerts_reach_the_figures():
    snap = snapshot(CASES["faulty"])
    marks = _alerts_on_axis(snap, np.array([1.0, 2.0, 3.0]))
    assert [(a["parameter"], a["x"]) for a in marks] == [("k[2]", 3.0)]


def test_a_channel_is_faulty_until_its_recovery():
    assert list(faulty_channels([dead(1, "r1"), dead(1, "r1", "a[3]")])) == ["a[2]", "a[3]"]
    assert list(faulty_channels([dead(1, "r1"), recovered(2, "r2", "r1"), dead(2, "r2", "a[3]")])) == ["a[3]"]
    flat = dict(dead(3, "r3"), fault="flat")  # the fault changed: the latest is the one
    assert faulty_channels([dead(1, "r1"), flat])["a[2]"]["fault"] == "flat"
    assert faulty_channels([change(1)]) == {}


def test_the_index_counts_change_alerts_and_names_faulty_channels():
    quiet = summarize(snapshot([]))
    quiet.structure = "b0"
    faulty = summarize(snapshot(CASES["faulty"]))
    only_sensor = summarize(snapshot([dead(2, "r2")]))
    only_sensor.structure = "b2"
    assert len(faulty.alerts) == 1 and list(faulty.faulty) == ["a[2]"]
    rows = sorted([quiet, only_sensor, faulty], key=lambda r: r.severity())
    assert [r.structure for r in rows] == ["b1", "b2", "b0"]
    index = Page(render_index(rows, "tcp/127.0.0.1:7447", False, T0))
    states = {r["structure"]: r["alerts"] for r in index.rows("structures")}
    assert states["b1"].startswith("1 alert of the change test; latest: k[2]")
    assert "faulty: a[2] dead (left out of the fit) from record r2" in states["b1"]
    assert states["b2"] == "no change alert; faulty: a[2] dead (left out of the fit) from record r2"
    assert states["b0"] == "none"


def test_show_prints_a_sensor_alert_and_a_recovery(capsys):
    service_cli._show("alert", dead(7, "r11"))
    service_cli._show("alert", recovered(9, "r15", "r11"))
    service_cli._show("alert", dict(dead(9, "r15", "a[1]"), fault="swapped", other="a[3]", left_out=False))
    fault, recovery, swapped = capsys.readouterr().out.splitlines()
    assert fault == f"sensor alert b1 record r11: a[2] dead (left out of the fit): {DETAIL}"
    assert recovery.startswith("sensor recovered b1 record r15: a[2] (was dead from record r11): a[2] passes")
    assert swapped.startswith("sensor alert b1 record r15: a[1] swapped (with a[3]): ")


def test_show_says_why_a_record_was_not_folded(capsys):
    """An estimate of a record that was not folded says so under its first line (its status is the fit's alone)."""
    why = "not folded: the fit explains less than nothing of r3 (-49 %), whatever its status (best_fit)"
    service_cli._show("estimate", {"id": 4, "record_ids": ["r3"], "records_folded": 2, "converged": True,
                                   "parameters": {"k[1]": 1.0}, "std": {"k[1]": 0.1}, "not_folded": why})
    lines = capsys.readouterr().out.splitlines()
    assert lines[1] == f"  the record was {why}"


def test_watch_shows_each_alert_of_an_estimate_once(monkeypatch, capsys):
    """Two sensor alerts and a change alert of one estimate are all shown; each that comes twice, once (keyed by
    the estimate's id and the parameter alone, the second sensor alert would be dropped and estimate 5 shown)."""
    def est(eid: int, rid: str, restarted: str | None = None) -> dict:
        return {"id": eid, "record_ids": [rid], "records_folded": eid, "converged": True,
                "parameters": {"k[1]": 2e5}, "std": {"k[1]": 100.0}, "flags": {}, "restarted": restarted}
    a2, a3, k2 = dead(4, "r4"), dead(4, "r4", "a[3]"), change(4)
    fake = RacingClient(est(3, "r3"), ("estimate", est(4, "r4", RESTARTED)), ("alert", a2), ("alert", a3),
                      ("alert", a2), ("alert", k2), ("alert", a3), ("alert", k2), ("estimate", est(5, "r5")))
    monkeypatch.setattr(service_cli, "_client", lambda args: fake)
    assert service_cli.cmd_watch(argparse.Namespace(structure="b1", count=5)) == 0
    out = capsys.readouterr().out.splitlines()
    heads = [line for line in out if not line.startswith("  ")]
    assert heads[0].startswith("estimate 3 after record r3") and heads[1].startswith("estimate 4 after record r4")
    assert heads[2] == f"sensor alert b1 record r4: a[2] dead (left out of the fit): {DETAIL}"
    assert heads[3] == f"sensor alert b1 record r4: a[3] dead (left out of the fit): {DETAIL}"
    assert heads[4].startswith("ALERT k[2]: 240000 [236000, 244000] -> 168000") and len(heads) == 5, out
    assert f"  the change test started afresh: {RESTARTED}" in out


def test_the_latest_estimate_names_a_best_fit_for_what_it_is(tmp_path):
    """A best fit is converged but under model error (its std conditional on the model): the page says so in words,
    not "converged" (a reviewer's Painter Street best fit read as converged)."""
    snap = snapshot([])
    snap.estimates[-1] = Estimate.from_json(dict(snap.estimates[-1].to_json(), status_name="best_fit", status=2))
    meta = page_of(snap, tmp_path).texts["latest-meta"]
    assert "best fit (model error: its std is conditional on the model)" in meta and "); converged" not in meta
    assert "3 records folded in" in meta

"""Each record's modal estimate on hysid/<s>/modal before its fit, in its estimate and on the report page; a
structure configured with its masses alone, its model drawn from its first record."""

from __future__ import annotations

import logging
import time

import jsonschema
import numpy as np
import pytest

from hysid import Building, Simulator, el_centro
from hysid.departures import natural_frequencies
from hysid.problem import add_noise
from hysid.records import GroundMotion

zenoh = pytest.importorskip("zenoh")
from service_helpers import ServiceProcess, estimates, wait_for  # noqa: E402

from hysid_service.client import Client, ServiceError, record_from_arrays  # noqa: E402
from hysid_service.jobs import KEPT  # noqa: E402
from hysid_service.schema import JSON_SCHEMA  # noqa: E402

pytestmark = pytest.mark.service

CHANNELS = ["a[1]", "a[2]", "a[3]"]
#: linear, its first mode at 2.88 Hz: 29 cycles in a 10 s record, enough for the moving windows to tell that its
#: frequency does not move (a linear start from the records)
TRUTH = Building(m=np.array([1000.0, 800.0, 800.0]), k=np.array([1.0e6, 3.0e6, 3.0e6]),
                 c=np.array([300.0, 600.0, 600.0]), alpha=np.ones(3), beta=np.zeros(3), gamma=np.zeros(3),
                 n=np.full(3, 2.0))
LINEAR = ["k[1]", "k[2]", "k[3]", "c[1]", "c[2]", "c[3]"]


def record(rid: str, seed: int, scale: float = 1.0, outputs: list[str] = CHANNELS) -> dict:
    """The truth's response to 10 s of El Centro (scaled), 5 % noise."""
    base = el_centro(10.0)
    rec = GroundMotion(scale * base.ag, base.dt)
    with Simulator(3, outputs=outputs) as sim:
        r = sim.run(TRUTH, rec)
    return record_from_arrays(rid, rec.dt, rec.ag, add_noise({c: r[c] for c in outputs}, 0.05,
                                                             np.random.default_rng(seed)))


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    svc = ServiceProcess(tmp_path_factory.mktemp("modal") / "db.sqlite").start()
    yield svc
    log = svc.stop()
    assert svc.proc.returncode == 0, log


def test_the_modal_estimate_is_published_for_the_record_and_its_estimate_carries_it(service):
    """The record's first frequency within 2 % of the model's, published on hysid/<s>/modal with its delay after the
    record's commit, and the record's estimate carries the same modal estimate. How soon, and whether before the
    estimate (on a quiet machine always; the modal worker runs at low priority and a record queued behind the fit is
    not waited for): bench/modal_latency.py, not a timed assertion here (two test files run at once)."""
    f1 = natural_frequencies(TRUTH)[0][0] / (2 * np.pi)
    got: list[tuple[str, float, dict]] = []
    with Client(service.endpoint) as c:
        c.configure("lin", {"building": TRUTH.to_dict(), "identify": LINEAR, "measured": CHANNELS})
        # the modal worker's imports take a second or two after the service's start: one record to warm it
        warm: list[dict] = []
        c.watch("lin", lambda kind, p: warm.append(p), kinds=("modal",))
        c.send("lin", record("r0", seed=0))
        wait_for(lambda: warm, timeout=20, every=0.05)
        wait_for(lambda: len(estimates(c, "lin")) == 1, timeout=60)
        c.watch("lin", lambda kind, p: got.append((kind, time.monotonic(), p)), kinds=("modal", "estimate"))
        payload = record("r1", seed=1)
        sent = time.monotonic()
        assert c.send("lin", payload)["status"] == "stored"
        wait_for(lambda: any(k == "estimate" and p["record_ids"][-1] == "r1" for k, _, p in got), timeout=60)
        wait_for(lambda: any(k == "modal" for k, _, _ in got), timeout=30)
        status = c.request("hysid/lin/status")
    (_, at, modal), = [g for g in got if g[0] == "modal"]
    assert 0 <= modal["delay"] < at - sent, (at - sent, modal["delay"])  # counted from the commit, after the send
    assert modal["structure"] == "lin" and modal["record_id"] == "r1" and modal["reason"] is None
    first = modal["modal"]["modes"][0]
    assert first["frequency"] == pytest.approx(f1, rel=0.02) and 0 < first["damping"] < 0.3
    assert modal["modal"]["channels"] == CHANNELS and modal["modal"]["windows"] and modal["modal"]["left_out"] == {}
    jsonschema.validate(modal, {"$defs": JSON_SCHEMA["$defs"], "$ref": "#/$defs/modal"})  # as documented
    est = next(p for k, _, p in got if k == "estimate" and p["record_ids"][-1] == "r1")
    assert est["modal"]["modes"][0]["frequency"] == pytest.approx(first["frequency"], rel=1e-9)
    assert est["start"] is None and "modal_s" in est["timing"]  # a full building: the config's start
    assert status["modal"]["published"] >= 1 and status["modal"]["dropped"] == 0
    assert status["limits"]["modal_queue"] == 16


def test_a_record_without_absolute_accelerations_gets_a_reason_instead(service):
    got: list[dict] = []
    with Client(service.endpoint) as c:
        c.configure("disp", {"building": TRUTH.to_dict(), "identify": ["k[1]"], "measured": ["x[1]", "x[3]"]})
        c.watch("disp", lambda kind, p: got.append(p), kinds=("modal",))
        c.send("disp", record("d1", seed=2, outputs=["x[1]", "x[3]"]))
        wait_for(lambda: got, timeout=10)
    assert got[0]["modal"] is None and "no absolute acceleration a[i]" in got[0]["reason"]
    jsonschema.validate(got[0], {"$defs": JSON_SCHEMA["$defs"], "$ref": "#/$defs/modal"})


def test_a_structure_of_masses_alone_draws_its_model_from_its_first_record(service):
    """Its first estimate says the start came from that record and fits the data; the next record is folded with
    the same model, which the posterior keeps; what such a config may not say is refused, saying why."""
    masses = {"building": {"m": TRUTH.m.tolist()}, "measured": CHANNELS}
    with Client(service.endpoint) as c:
        assert c.configure("mo", masses)["ok"]
        stored = c.request("hysid/mo/config")
        assert stored["building"] == {"m": TRUTH.m.tolist()} and stored["identify"] == [] and "prior" not in stored
        for bad, where in ((dict(masses, identify=["k[1]"]), "config.building"), (dict(masses, prior=0.3),
                           "config.prior"), (dict(masses, measured=["x[1]"]), "config.measured"),
                           ({"building": {"m": [1.0], "k": [1.0]}, "measured": ["a[1]"]}, "must contain")):
            with pytest.raises(ServiceError, match=where):
                c.configure("mo2", bad)
        with pytest.raises(ServiceError, match="no estimate has one yet"):
            c.request("hysid/mo/export/modelica")
        c.send("mo", record("r1", seed=3))
        c.send("mo", record("r2", seed=4, scale=1.5))
        first, second = wait_for(lambda: len(estimates(c, "mo")) == 2 and estimates(c, "mo"), timeout=60)
        posterior = c.request("hysid/mo/posterior")
        (ok, modelica), = c.get("hysid/mo/export/modelica")
    start = first["start"]
    assert start["source"] == "data" and start["record"] == "r1" and start["method"] == "modes"
    assert start["hysteretic"] is None and "does not move with the amplitude" in " ".join(start["notes"])
    assert list(first["parameters"]) == LINEAR and first["status_name"] == "converged"
    for name in ("k[1]", "k[2]", "k[3]"):  # the data determine the stiffnesses: no prior on k
        assert first["parameters"][name] == pytest.approx(TRUTH.parameters()[name], rel=0.03)
        assert first["prior_std"][name] is None and first["data_share"][name] == 1.0
    assert first["fit_test"]["explained"] > 0.99 and first["modal"]["modes"][0]["frequency"] > 0
    # the second record: the same model, the posterior's start
    assert second["start"] == {k: start[k] for k in KEPT} and set(KEPT) >= {"source", "record", "building"}
    assert list(second["parameters"]) == LINEAR and second["records_folded"] == 2
    assert second["parameters"]["k[1]"] == pytest.approx(TRUTH.k[0], rel=0.03)
    assert posterior["names"] == LINEAR and posterior["start"]["record"] == "r1"
    assert ok and f"{{{second['parameters']['k[1]']!r}, " in modelica.decode()  # the model with the estimate


def test_the_report_page_shows_each_record_s_modal_frequency(service, tmp_path):
    from html.parser import HTMLParser

    from hysid_service.report import gather, write_report
    with Client(service.endpoint) as c:
        try:  # the masses-alone structure of the test before; registered here where that test did not run (-k)
            c.request("hysid/mo/config")
        except ServiceError:
            c.configure("mo", {"building": {"m": TRUTH.m.tolist()}, "measured": CHANNELS})
            c.send("mo", record("r1", seed=3))
            c.send("mo", record("r2", seed=4, scale=1.5))
        wait_for(lambda: len(estimates(c, "mo")) == 2, timeout=60)
        snap = gather(c, "mo")
    page = write_report(snap, tmp_path)
    text = page.read_text(encoding="utf-8")
    assert 'id="fig-modal"' in text and (tmp_path / "modal.png").stat().st_size > 10_000
    assert "Modal frequency record by record" in text and "the model was drawn from record r1" in text

    class Cells(HTMLParser):
        def __init__(self):
            super().__init__()
            self.rows, self.inside = [], False

        def handle_starttag(self, tag, attrs):
            self.inside = self.inside or (tag == "table" and ("id", "modes") in attrs)
            if self.inside and tag == "tr":
                self.rows.append([])

        def handle_endtag(self, tag):
            self.inside = self.inside and tag != "table"

        def handle_data(self, data):
            if self.inside and self.rows and data.strip():
                self.rows[-1].append(data.strip())
    cells = Cells()
    cells.feed(text)
    head, first = cells.rows[:2]
    assert head[:2] == ["mode", "frequency [Hz]"]
    latest = snap.estimates[-1].modal["modes"][0]["frequency"]
    assert float(first[1]) == pytest.approx(latest, rel=5e-4)  # printed to 4 digits
    from PIL import Image
    pixels = np.asarray(Image.open(tmp_path / "modal.png").convert("L"), float)
    assert pixels.std() > 15 and (pixels < 200).mean() > 0.01  # drawn on


def test_a_full_modal_queue_drops_counts_and_logs_and_never_waits(caplog):
    """A burst of 1000 records: each hand-over takes microseconds whatever the queue holds, the records past the
    queue are dropped and counted, a few log lines say so, and the thread publishes the ones queued."""
    from hysid_service.jobs import record_modal
    from hysid_service.modal import ModalPublisher
    from hysid_service.payloads import Record
    data = record("r", seed=5)
    one = Record("r", data["dt"], 0.0, np.array(data["ag"]), {c: np.array(v) for c, v in data["channels"].items()})
    published: list[tuple[str, dict]] = []
    modal = ModalPublisher(lambda k, p: published.append((k, p)), size=4, compute=record_modal)
    with caplog.at_level(logging.WARNING, logger="hysid.service"):
        t0 = time.perf_counter()
        for j in range(1000):
            modal.submit(f"s{j}", one)
        burst = time.perf_counter() - t0
        modal.start()
        wait_for(lambda: modal.status()["published"] == 4, timeout=10, every=0.05)
        wait_for(lambda: modal.status()["dropped"] == 996 and "996 dropped in all" in caplog.text, timeout=5)
    modal.close()
    assert burst < 0.1, burst  # 1000 hand-overs, 996 of them dropped
    assert [k for k, _ in published] == [f"hysid/s{j}/modal" for j in range(4)]
    lines = [r for r in caplog.records if "modal estimate(s) not published" in r.getMessage()]
    assert 1 <= len(lines) <= 3 and "limit modal_queue = 4" in lines[0].getMessage()
    assert modal.status() == {"published": 4, "dropped": 996, "failed": 0, "waiting": 0, "limit": 4}


def test_a_yielding_structure_of_masses_alone_gets_its_isolator_from_its_first_record():
    """The job itself (no service): from the masses of the yielding 3-level building, its first record's start is
    the hysteretic one and the fit finds the isolator (alpha, beta, gamma) to 2 %; the second record is folded with
    the model the posterior kept."""
    from hysid_service.jobs import Job, run_identification
    from hysid_service.payloads import parse_config, parse_record
    from hysid_service.schema import Limits
    truth = Building.yielding(3)
    cfg = parse_config({"building": {"m": truth.m.tolist()}, "measured": CHANNELS}, Limits())
    base = el_centro(20.0)
    records = []
    with Simulator(3, outputs=CHANNELS) as sim:
        for j, scale in enumerate((1.0, 1.5)):
            rec = GroundMotion(scale * base.ag, base.dt)
            r = sim.run(truth, rec)
            records.append(parse_record(record_from_arrays(f"y{j}", rec.dt, rec.ag, add_noise(
                {c: r[c] for c in CHANNELS}, 0.05, np.random.default_rng(j))), cfg, Limits()))
    first = run_identification(Job("y", cfg, records[0], None, [], None))
    est = first.estimate
    assert est.start["source"] == "data" and est.start["record"] == "y0" and est.start["hysteretic"] is not None
    assert first.posterior["start"]["building"] == est.start["building"]
    for name in ("k[1]", "k[2]", "alpha[1]", "beta[1]", "gamma[1]"):
        assert est.parameters[name] == pytest.approx(truth.parameters()[name], rel=0.02), name
    assert "n[1]" not in est.parameters and est.fit_test["explained"] > 0.99  # n stays at the start's
    second = run_identification(Job("y", cfg, records[1], first.posterior, [records[0]], 1)).estimate
    assert second.start == {k: est.start[k] for k in KEPT}
    assert list(second.parameters) == list(est.parameters) and second.records_folded == 2


def test_a_structure_of_masses_alone_whose_first_fit_turns_its_story_linear_folds_its_records(tmp_path, monkeypatch):
    """Painter Street's 1992 main shock (the bent's three supports averaged, the deck), masses alone, the data start's
    hysteretic fit held at alpha = 1 as it returns (a story that reads as linear; the fit itself ended there while the
    FMU's column in alpha at alpha = 1 took an unwatched z, and now explains 89.0 % against the linear fit's 88.1 %).
    Its records are still folded, with the parameters that fit identified (it failed before: the model's bounds named
    alpha, beta and gamma, which the linear-looking story's parameters left out; the later records are fitted with the
    same model and parameters). The service keeps a Bouc-Wen story that stands for the structure's later, stronger
    records even where this record does not show it beyond chance."""
    from pathlib import Path

    import hysid_service.jobs as jobs
    from hysid.measurements import load_measured
    from hysid_service.jobs import Job, run_identification

    fitted = jobs.identify_from_data

    def linear_story(*args, **kwargs):
        result, problem = fitted(*args, **kwargs)
        result.values[problem.identify.index("alpha[1]")] = 1.0
        return result, problem

    monkeypatch.setattr(jobs, "identify_from_data", linear_story)
    from hysid_service.payloads import parse_config, parse_record
    from hysid_service.schema import Limits
    data = Path(__file__).resolve().parent / "data" / "cesmd" / "CE89324"
    station = tmp_path / "station.toml"
    station.write_text('[channels]\nag = [3, 17, 20]\n"a[1]" = 7\n')
    cfg = parse_config({"building": {"m": [1.0]}, "measured": ["a[1]"]}, Limits())
    rec, meas = load_measured(data / "1992-04-25_petrolia", station)
    n = int(round(20.0 / rec.dt))  # its first 20 s: the strong motion
    payload = record_from_arrays("main", rec.dt, rec.ag[:n], {c: v[:n] for c, v in meas.items()})
    first = run_identification(Job("ps", cfg, parse_record(payload, cfg, Limits()), None, [], None))
    assert first.error is None and first.estimate.folded, first.error
    est = first.estimate
    assert est.start["building"]["alpha"] == [1.0] and "alpha[1]" in est.parameters, est.parameters
    assert est.start["won"] == "hysteretic" and est.start["hysteresis"]["kept"], est.start
    assert first.posterior["start"]["bounds"].keys() == est.parameters.keys()  # what every later record is fitted with


def test_a_modal_estimate_its_job_made_first_is_published_and_not_made_again():
    """Under load the low-priority modal worker falls behind the identification, whose job then makes the record's
    modal estimate itself (it was made twice per record: a third of the service's CPU): the publisher takes the job's
    (ModalPublisher.made) when it comes to the record, and makes it only for the records it has none of."""
    from hysid_service import jobs
    from hysid_service.modal import ModalPublisher
    from hysid_service.payloads import parse_config, parse_record
    from hysid_service.schema import Limits
    cfg = parse_config({"building": TRUTH.to_dict(), "identify": LINEAR, "measured": CHANNELS}, Limits())
    one, two = (parse_record(record(r, seed=k), cfg, Limits()) for k, r in ((7, "m1"), (8, "m2")))
    made, _ = jobs.record_modal(one)
    calls: list[str] = []

    def compute(rec):
        calls.append(rec.record_id)
        return jobs.record_modal(rec)
    published: list[dict] = []
    modal = ModalPublisher(lambda k, p: published.append(p), size=4, compute=compute)
    modal.made("s", "m1", made)  # the job's, before the publisher reached the record
    modal.submit("s", one)
    modal.submit("s", two)
    modal.start()
    wait_for(lambda: len(published) == 2, timeout=10, every=0.05)
    modal.close()
    assert calls == ["m2"], calls
    assert [p["record_id"] for p in published] == ["m1", "m2"] and published[0]["modal"] == made
    assert modal.status()["published"] == 2


def test_a_job_takes_the_modal_estimate_published_and_does_not_make_it_again(monkeypatch):
    """The modal worker's result, kept by the publisher, goes with the record's job: the estimate's `modal` is the
    one published, and the worker does not compute it a second time (it was a third of the service's CPU)."""
    from hysid_service import jobs
    from hysid_service.modal import ModalPublisher
    from hysid_service.payloads import parse_config, parse_record
    from hysid_service.schema import Limits
    cfg = parse_config({"building": TRUTH.to_dict(), "identify": LINEAR, "measured": CHANNELS}, Limits())
    one = parse_record(record("m1", seed=7), cfg, Limits())
    published: list[dict] = []
    modal = ModalPublisher(lambda k, p: published.append(p), size=4, compute=jobs.record_modal)
    modal.start()
    modal.submit("s", one)
    wait_for(lambda: modal.known("s", "m1") is not None, timeout=10, every=0.05)
    modal.close()
    assert modal.known("s", "other") is None
    kept = modal.known("s", "m1")
    assert kept == (published[0]["modal"], published[0]["reason"]) and kept[0]["modes"]

    def again(record):
        raise AssertionError("the modal estimate made again")

    monkeypatch.setattr(jobs, "record_modal", again)
    est = jobs.run_identification(jobs.Job("s", cfg, one, None, [], None, modal=kept)).estimate
    assert est.modal == kept[0]

"""`hysid report` as a person uses it: a real service with a few records (one a 30 % loss of a story
stiffness, one streamed with a chunk lost, one over the job budget), the command run as a program, the
page opened in headless Chromium and looked at, and its numbers read back against the service's."""

from __future__ import annotations

import base64
import io
import json
import os
import subprocess
import sys
import time
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from hysid import Building, Simulator, el_centro
from hysid.identification import Options, identify
from hysid.problem import Problem, add_noise

zenoh = pytest.importorskip("zenoh")
sys.path.insert(0, str(Path(__file__).resolve().parent))
import browser  # noqa: E402
from service_helpers import ServiceProcess, heavy_record, wait_for  # noqa: E402

from hysid_service.client import Client, ServiceError, record_from_arrays  # noqa: E402
from hysid_service.report import parse_when  # noqa: E402

pytestmark = pytest.mark.service

LEVELS = 3
CHANNELS = [f"a[{i}]" for i in range(1, LEVELS + 1)]
IDENTIFY = ["k[1]", "k[2]", "k[3]", "c[1]", "alpha[1]"]
NASTY = 'r1 <img src=x onerror="alert(1)"> & co'  # a data box chooses record ids: the page must escape them
PAGE_LIMIT = 2 * 1024 * 1024  # the bound on a page


def make_record(rid: str, building: Building, seed: int, duration: float = 2.0) -> dict:
    rec = el_centro(duration)
    with Simulator(LEVELS, outputs=CHANNELS) as sim:
        r = sim.run(building, rec)
    return record_from_arrays(rid, rec.dt, rec.ag, add_noise({c: r[c] for c in CHANNELS}, 0.05,
                                                             np.random.default_rng(seed)))


def config(building: Building) -> dict:
    return {"building": building.to_dict(), "identify": IDENTIFY, "measured": CHANNELS}


def hysid(*args: str, endpoint: str, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hysid.cli", *args, "--connect", endpoint], capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def monitored(tmp_path_factory):
    """A service with structure b1 (two healthy records, one after a 30 % loss of k[2], a gap, a failed
    record), b2 (two healthy records) and b3 (registered, no record yet)."""
    db = tmp_path_factory.mktemp("report") / "db.sqlite"
    svc = ServiceProcess(db, "--gap-timeout", "2", "--job-timeout", "6").start()
    healthy = Building.yielding(LEVELS)
    damaged = healthy.with_values({"k[2]": 0.7 * healthy.k[1]})
    try:
        with Client(svc.endpoint) as c:
            for s in ("b1", "b2", "b3"):
                c.configure(s, config(healthy))
            # another building's genuine response to 16 minutes of shaking as b1's first record (fitted from the
            # initial prior: continuation and restarts; a later record's fit starts at the posterior, in a few
            # seconds): too much work for the 6 s budget, so the record fails (noise for data no longer would: the
            # data checks refuse it at once as no response to its input)
            heavy = heavy_record("heavy", Building.paper(LEVELS), CHANNELS, seed=7)  # not the configured building
            c.send("b1", heavy)
            for rid, b, seed in (("r0", healthy, 1), (NASTY, healthy, 2), ("r2", damaged, 3)):
                c.send("b1", make_record(rid, b, seed))
            for rid, seed in (("q0", 4), ("q1", 5)):
                c.send("b2", make_record(rid, healthy, seed))
            wait_for(lambda: len(c.request("hysid/b1/estimates")["estimates"]) == 3 and
                     len(c.request("hysid/b2/estimates")["estimates"]) == 2)
            # a streamed record that lost a chunk for good: a gap once --gap-timeout passes
            with pytest.raises(ServiceError, match="stream incomplete"):
                c.stream("b1", make_record("lost", healthy, 6), chunk_samples=20, skip={2}, linger=0.5)
            wait_for(lambda: {r["status"] for r in c.request("hysid/b1/records")["records"]} >=
                     {"gap", "failed"}, timeout=120)
        yield svc
    finally:
        log = svc.stop()
        assert svc.proc.returncode == 0, log


@pytest.fixture(scope="module")
def report(monitored, tmp_path_factory) -> tuple[Path, dict]:
    """`hysid report b1` run as a program; the page's folder and the service's answers right after."""
    out = tmp_path_factory.mktemp("page")
    done = hysid("report", "b1", "--out", str(out), endpoint=monitored.endpoint)
    assert done.returncode == 0, done.stderr
    assert f"wrote {out / 'index.html'}" in done.stdout
    with Client(monitored.endpoint) as c:
        answers = {q: c.request(f"hysid/b1/{q}") for q in ("estimate", "estimates", "records", "status")}
    return out, answers


class Page(HTMLParser):
    """The tables (id -> rows of cell texts) and the images (id -> src) of a page."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.tables: dict[str, list[list[str]]] = {}
        self.images: dict[str, str] = {}
        self.texts: dict[str, str] = {}  # text of elements with an id (p, h2...)
        self._table = self._cell = None
        self._open: list[tuple[str, str | None]] = []
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self._table = self.tables.setdefault(a["id"], [])
        elif tag == "tr" and self._table is not None:
            self._table.append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell = []
        elif tag == "img":
            self.images[a["id"]] = a["src"]
        if a.get("id") and tag not in ("table", "img"):
            self.texts[a["id"]] = ""
        self._open.append((tag, a.get("id")))

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._table[-1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._table = None
        while self._open and self._open.pop()[0] != tag:
            pass

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)
        for _, eid in self._open:
            if eid in self.texts:
                self.texts[eid] += data


def rows(page: Page, table: str) -> list[dict[str, str]]:
    head, *body = page.tables[table]
    return [dict(zip(head, r)) for r in body]


def png(data: bytes):
    from PIL import Image
    return np.asarray(Image.open(io.BytesIO(data)).convert("L"), float)


def test_the_page_s_numbers_are_the_service_s(report):
    out, ans = report
    text = (out / "index.html").read_text(encoding="utf-8")
    assert len(text.encode()) < PAGE_LIMIT
    page = Page(text)
    latest = ans["estimate"]
    assert latest["id"] == ans["estimates"]["estimates"][-1]["id"] and latest["record_ids"][-1] == "r2"
    table = rows(page, "latest")
    assert [r["parameter"] for r in table] == IDENTIFY
    for r in table:
        n = r["parameter"]
        assert float(r["value"]) == pytest.approx(latest["parameters"][n], rel=5e-6)  # printed to 6 digits
        assert float(r["std"]) == pytest.approx(latest["std"][n], rel=5e-3)  # to 3
        assert float(r["data share"]) == pytest.approx(latest["data_share"][n], abs=5e-3)
        lo, hi = (float(v) for v in r["95 % interval"].strip("[]").split(","))
        assert (lo, hi) == pytest.approx(tuple(latest["interval"][n]), rel=5e-6)
        assert r["flags"] == ", ".join(latest["flags"][n])
    # the loss shows: the latest k[2] is 30 % below the design, and the alert says so with its test
    assert float(table[1]["value"]) == pytest.approx(0.7 * 240e3, rel=0.02)
    alerts = ans["status"]["alerts"]
    assert [a["parameter"] for a in alerts] == ["k[2]"]
    (shown,) = rows(page, "alerts")
    assert shown["parameter"] == "k[2]" and int(shown["estimate"]) == alerts[0]["estimate_id"] == latest["id"]
    assert float(shown["statistic"]) == pytest.approx(alerts[0]["statistic"], rel=5e-3)
    assert float(shown["threshold"]) == pytest.approx(alerts[0]["threshold"], rel=5e-3)
    assert float(shown["change %"]) == pytest.approx(alerts[0]["change"] * 100, abs=0.005)
    assert "1 change alert" in page.texts["alert-state"] and "k[2]" in page.texts["alert-state"]
    # every record with its status and, for a gap and a failure, the service's reason
    listed = [(r["record"], r["status"], r["error"]) for r in rows(page, "records")]
    assert listed == [(r["record_id"], r["status"], r["error"] or "") for r in ans["records"]["records"]]
    statuses = {r[0]: r[1] for r in listed}
    assert statuses == {"r0": "identified", NASTY: "identified", "r2": "identified", "lost": "gap",
                        "heavy": "failed"}
    reasons = {r[0]: r[2] for r in listed}
    assert "wall-clock budget" in reasons["heavy"] and reasons["lost"]
    assert '<img src=x onerror' not in text and "&lt;img src=x onerror=&quot;alert(1)&quot;&gt;" in text
    # 2 s of a 1.5 Hz building: too few cycles for a modal estimate, which the modal panel says
    assert latest["modal"]["modes"] == [] and "No stable mode in record r2" in text


def test_the_fitted_response_is_the_service_s_model(report):
    """The page simulates the latest record with the latest estimate: its residual is the one the service
    fitted, whose noise estimate is sqrt(SSR / dof) with dof a little under the samples; so each channel's
    residual RMS lies just below the service's noise estimate. With the first estimate's k[2] (30 % off) it
    would be many times larger."""
    out, ans = report
    fit = rows(Page((out / "index.html").read_text(encoding="utf-8")), "fit")
    noise = ans["estimate"]["noise_estimate"][-1]
    assert [r["channel"] for r in fit] == CHANNELS
    for r in fit:
        ratio = float(r["RMS residual"]) / noise[r["channel"]]
        assert 0.97 < ratio <= 1.0005, (r, noise)  # printed to 4 digits
        assert float(r["noise std (the service's estimate)"]) == pytest.approx(noise[r["channel"]], rel=5e-4)
        assert float(r["RMS residual"]) < 0.1 * float(r["RMS measured"])


def test_the_figures_are_embedded_written_and_not_blank(report):
    out, _ = report
    page = Page((out / "index.html").read_text(encoding="utf-8"))
    assert set(page.images) == {f"fig-{n}" for n in ("sequence", "modal", "cusum", "predictions", "fit",
                                                      "hysteresis")}
    for eid, src in page.images.items():
        head, _, data = src.partition(",")
        assert head == "data:image/png;base64"  # embedded: nothing to fetch
        raw = base64.b64decode(data, validate=True)
        assert raw == (out / f"{eid[4:]}.png").read_bytes()  # the same figure as the file beside the page
        pixels = png(raw)
        assert pixels.shape[0] > 200 and pixels.shape[1] > 400
        assert pixels.std() > 15 and (pixels < 200).mean() > 0.01, eid  # drawn on, not a blank canvas


@pytest.mark.browser
def test_chromium_shows_the_figures_and_the_tables(report, tmp_path):
    """Rendered by a real browser: each image decoded at its own size, and every figure and table region
    of the screenshot has ink on it."""
    if browser.CHROMIUM is None:
        if os.environ.get("CI"):  # .ci/run installs it: missing there is a failure, not a skip
            pytest.fail("chromium is not installed (.ci/run installs it with apt-get)")
        pytest.skip("not installed: chromium (apt-get install chromium)")
    out, _ = report
    page = out / "index.html"
    width = 1300
    seen = browser.layout(page, width)
    shot = png(browser.screenshot(page, tmp_path / "shot.png", width, seen["height"]).read_bytes())
    assert shot.shape == (seen["height"], width)
    assert [i["id"] for i in seen["images"]] == ["fig-sequence", "fig-modal", "fig-cusum", "fig-predictions",
                                                 "fig-fit", "fig-hysteresis"]
    assert [t["id"] for t in seen["tables"]] == ["latest", "alerts", "fit", "records"]
    assert {t["id"]: t["rows"] for t in seen["tables"]} == {"latest": 1 + len(IDENTIFY), "alerts": 2,
                                                            "fit": 1 + LEVELS, "records": 6}
    for img in seen["images"]:
        file = png((out / f"{img['id'][4:]}.png").read_bytes())
        assert img["complete"] and (img["naturalHeight"], img["naturalWidth"]) == file.shape, img
        assert (img["h"], img["w"]) == file.shape  # shown at its own size, not squeezed
    for box in seen["images"] + seen["tables"]:
        y, x = int(box["y"]), int(box["x"])
        region = shot[y:y + int(box["h"]), x:x + int(box["w"])]
        assert region.size and region.std() > 10 and (region < 160).mean() > 0.005, box  # ink: lines, text
    below = shot[int(max(b["y"] + b["h"] for b in seen["tables"])) + 5:]
    assert below.size == 0 or below.std() < 1  # nothing drawn past the last table


def test_report_all_writes_one_page_each_and_an_index_worst_first(monitored, tmp_path):
    with Client(monitored.endpoint) as c:
        listing = c.request("hysid/_structures")
        est = {s: c.request(f"hysid/{s}/estimates")["estimates"] for s in ("b1", "b2")}
    assert listing["structures"] == ["b1", "b2", "b3"] and listing["truncated"] is False and listing["service"]
    done = hysid("report", "--all", "--out", str(tmp_path), endpoint=monitored.endpoint)
    assert done.returncode == 0, done.stderr
    index = Page((tmp_path / "index.html").read_text(encoding="utf-8"))
    table = rows(index, "structures")
    assert [r["structure"] for r in table] == ["b1", "b2", "b3"]  # b1 alerted; b3 has no estimate yet
    assert "1 alert" in table[0]["alerts"] and "k[2]" in table[0]["alerts"]
    assert table[1]["alerts"] == table[2]["alerts"] == "none" and table[2]["latest estimate (UTC)"] == "none"
    for row, s in zip(table[:2], ("b1", "b2")):
        first, last = est[s][0]["parameters"], est[s][-1]["parameters"]
        shown = dict(part.rsplit(" ", 2)[:2] for part in row["stiffness change since the first estimate"].split(", "))
        for n in ("k[1]", "k[2]", "k[3]"):
            assert float(shown[n]) == pytest.approx((last[n] - first[n]) / first[n] * 100, abs=0.005)
    for s in ("b1", "b2", "b3"):
        sub = Page((tmp_path / s / "index.html").read_text(encoding="utf-8"))
        assert len(rows(sub, "records")) == {"b1": 5, "b2": 2, "b3": 0}[s]
    assert not (tmp_path / "b3" / "sequence.png").exists()  # no estimate, no history to draw
    assert "No estimate yet" in (tmp_path / "b3" / "index.html").read_text()


def test_a_window_of_estimates(monitored, tmp_path):
    """--since takes the service's estimates from then on: here after the first of b2's two."""
    with Client(monitored.endpoint) as c:
        first, second = c.request("hysid/b2/estimates")["estimates"]
    done = hysid("report", "b2", "--out", str(tmp_path), "--since", repr((first["created"] + second["created"]) / 2),
                 "--by", "record", endpoint=monitored.endpoint)
    assert done.returncode == 0, done.stderr
    assert "1 estimate," in done.stdout
    table = rows(Page((tmp_path / "index.html").read_text(encoding="utf-8")), "latest")
    assert float(table[0]["value"]) == pytest.approx(second["parameters"]["k[1]"], rel=5e-6)


@pytest.mark.parametrize("args, message", [
    (["report", "nobody"], "unknown structure 'nobody'"),
    (["report", "b1", "--since", "last tuesday"], "--since/--until: 'last tuesday' is not a time"),
    (["report"], "name one STRUCTURE, or give --all"),
    (["report", "b1", "--all"], "name one STRUCTURE, or give --all"),
])
def test_report_refusals_say_why(monitored, args, message, tmp_path):
    done = hysid(*args, "--out", str(tmp_path / "x"), endpoint=monitored.endpoint)
    assert done.returncode == 2 and message in done.stderr, done
    assert not (tmp_path / "x" / "index.html").exists()


def test_times_a_report_accepts():
    now = 1_700_000_000.0
    assert parse_when("1699990000", now) == 1699990000.0
    assert parse_when("2023-11-14T22:13:20", now) == now  # UTC unless told
    assert parse_when("2023-11-14T23:13:20+01:00", now) == now
    assert parse_when("2023-11-14", now) == now - (22 * 3600 + 13 * 60 + 20)
    assert parse_when("90m", now) == now - 5400 and parse_when("7d", now) == now - 7 * 86400
    assert parse_when(None) is None and parse_when(" ") is None
    with pytest.raises(ValueError, match="span back from now"):
        parse_when("-3d")


def test_sequence_figure_from_results_or_their_dicts(tmp_path, record):
    """A local run's results make the same figure as their dicts (what the service and a Monitor give)."""
    from hysid.figures import plot_sequence
    truth = Building.yielding(LEVELS)
    results = []
    with Simulator(LEVELS, outputs=CHANNELS) as sim:
        clean = sim.run(truth, record)
        for seed in (1, 2):
            data = add_noise({c: clean[c] for c in CHANNELS}, 0.05, np.random.default_rng(seed))
            problem = Problem.create(truth.with_values({"k[2]": 220e3}), record, data, ["k[1]", "k[2]", "c[1]"],
                                     prior=0.3)
            results.append(identify(problem, Options(workers=1)))
    a = plot_sequence([1, 2], results, tmp_path / "a.png", truth={"k[2]": 240e3})
    b = plot_sequence([1, 2], [r.to_dict() for r in results], tmp_path / "b.png", truth={"k[2]": 240e3})
    assert a.read_bytes() == b.read_bytes()
    pixels = png(a.read_bytes())
    assert pixels.std() > 15
    t = time.time()
    c = plot_sequence([t, t + 3600], results, tmp_path / "c.png", xlabel="time (UTC)", dates=True)
    assert png(c.read_bytes()).std() > 15 and c.read_bytes() != a.read_bytes()
    assert json.loads(json.dumps(results[0].to_dict()))["parameters"]["k[2]"] == pytest.approx(240e3, rel=0.02)


def test_the_modal_panel_names_the_channels_left_out():
    """A record's modal estimate that left a channel out (hysid.modal.channels_left_out) says which and why on the
    page, escaped; none left out, nothing said."""
    from hysid_service.report_html import left_out_lines
    modal = {"modes": [], "left_out": {"a[3]": "a[3] is not related to the input by any test <b>"}}
    (line,) = left_out_lines(modal, "r7")
    assert line == "<p>a[3] left out of record r7's modes: a[3] is not related to the input by any test &lt;b&gt;</p>"
    assert left_out_lines({"modes": []}, "r7") == [] and left_out_lines(None, "r7") == []

"""The zenoh service with real sessions on loopback: the service in its own process, clients here."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from hysid import Building, Simulator, el_centro
from hysid.identification import Options, identify
from hysid.problem import DEFAULT_PRIOR, Problem

zenoh = pytest.importorskip("zenoh")
from service_helpers import (  # noqa: E402
    CHANNELS,
    IDENTIFY,
    ServiceProcess,
    config,
    estimates,
    free_port,
    make_record,
    wait_for,
)

from hysid_service.client import Client, ServiceError, record_from_arrays  # noqa: E402

pytestmark = pytest.mark.service


@pytest.fixture
def service(tmp_path):
    svc = ServiceProcess(tmp_path / "db.sqlite", "--gap-timeout", "2").start()
    yield svc
    log = svc.stop()
    assert svc.proc.returncode == 0, log  # SIGTERM closes every declaration and the session


@pytest.fixture
def service_on(store_url):
    """The service on each backend (SQLite, PostgreSQL): for the tests that prove the store's behaviour."""
    svc = ServiceProcess(store_url, "--gap-timeout", "2").start()
    yield svc
    log = svc.stop()
    assert svc.proc.returncode == 0, log

def test_record_in_estimate_out_equal_to_the_library(service_on):
    truth = Building.yielding()
    record = make_record("r1", truth, seed=1)
    got = []
    with Client(service_on.endpoint) as c:
        c.watch("b1", lambda kind, p: got.append((kind, p)))
        assert c.configure("b1", config(truth))["ok"]
        ack = c.send("b1", record)
        assert ack == {"ok": True, "record_id": "r1", "status": "stored"}
        assert c.send("b1", record)["status"] == "duplicate"  # a re-send is not stored twice
        wait_for(lambda: got)
        latest = c.request("hysid/b1/estimate")
        assert [r["record_id"] for r in c.request("hysid/b1/records")["records"]] == ["r1"]
        assert len(estimates(c, "b1")) == 1
    kind, published = got[0]
    assert kind == "estimate" and published["record_ids"] == ["r1"] and published["id"] == latest["id"]
    # the first record of a structure: the library's fit with the default prior, centred on the config's values
    problem = Problem.create(truth, el_centro(4.0), {k: np.array(v) for k, v in record["channels"].items()},
                             IDENTIFY, prior=DEFAULT_PRIOR)
    ours = identify(problem, Options())
    for name, value in ours.parameters.items():
        assert published["parameters"][name] == pytest.approx(value, rel=1e-9)
        assert published["std"][name] == pytest.approx(ours.std[ours.names.index(name)], rel=1e-6)
        assert published["data_share"][name] == pytest.approx(ours.data_share[ours.names.index(name)], abs=1e-9)
    assert published["converged"] == ours.converged and "timing" in published
    assert published["records_folded"] == 1 and published["flags"] == ours.flags
    assert len(published["correlation"]) == len(IDENTIFY) and published["alerts"] == []


def _bad(c: Client, key: str, payload: bytes, code: str = "bad_request") -> str:
    """The error reply's message, after checking there is one reply, an error, with this code."""
    replies = c.get(key, payload)
    assert len(replies) == 1 and not replies[0][0], replies
    answer = json.loads(replies[0][1])
    assert answer["code"] == code, answer
    return answer["error"]


def test_every_bad_input_gets_an_error_reply_with_a_code_and_the_service_goes_on(service):
    truth = Building.paper()
    good = make_record("ok", truth, seed=2)
    with Client(service.endpoint) as c:
        c.configure("b2", config(truth))
        ingest = "hysid/b2/ingest"
        assert "not JSON" in _bad(c, ingest, b"{not json")
        assert "schema version 7" in _bad(c, ingest, json.dumps(dict(good, schema=7)).encode())
        nan = json.dumps(good).replace(str(good["ag"][3]), "NaN", 1).encode()
        assert "NaN is not a number" in _bad(c, ingest, nan)
        huge = json.dumps(good).replace(str(good["ag"][3]), "1e400", 1).encode()  # valid JSON, inf in Python
        assert "non-finite" in _bad(c, ingest, huge)
        short = dict(good, channels=dict(good["channels"], **{"a[2]": good["channels"]["a[2]"][:-5]}))
        assert "196 samples, ag has 201" in _bad(c, ingest, json.dumps(short).encode())
        assert "record.dt" in _bad(c, ingest, json.dumps(dict(good, dt=0)).encode())
        assert "record.dt" in _bad(c, ingest, json.dumps(dict(good, dt=-0.02)).encode())
        assert "record.dt" in _bad(c, ingest, json.dumps(dict(good, dt="0.02")).encode())
        assert "record.ag" in _bad(c, ingest, json.dumps(dict(good, ag=[True] * 201)).encode())
        big = json.dumps(dict(good, ag=[0.1] * 2_000_000)).encode()
        assert "above the limit max_payload" in _bad(c, ingest, big, "limit")
        assert "unknown structure 'nobody'" in _bad(c, "hysid/nobody/ingest", json.dumps(good).encode(), "not_found")
        odd = dict(good, channels=dict(good["channels"], **{"v[9]": good["ag"]}))
        assert "not among the structure's measured channels" in _bad(c, ingest, json.dumps(odd).encode())
        assert "must contain ['dt']" in _bad(
            c, ingest, json.dumps({k: v for k, v in good.items() if k != "dt"}).encode())
        conf = "hysid/b3/config"
        assert "config.building" in _bad(c, conf, json.dumps(
            {"building": {"m": [1.0]}, "identify": ["k[1]"], "measured": ["a[1]"]}).encode())
        assert "index out of range" in _bad(c, conf, json.dumps(dict(config(truth), measured=["a[9]"])).encode())
        # numbers of the wrong type in bounds and noise: refused by the schema, not a crash in a conversion
        assert "config.bounds.k[1][0]" in _bad(c, conf, json.dumps(dict(config(truth), bounds={"k[1]": ["a", 1]}))
                                                .encode())
        assert "config.noise.a[1]" in _bad(c, conf, json.dumps(dict(config(truth), noise={"a[1]": None})).encode())
        assert "config.noise.a[1]" in _bad(c, conf, json.dumps(dict(config(truth), noise={"a[1]": -1})).encode())
        # a bound's null is an unbounded side, as `hysid configure --bounds "k[1]=1e3:"` sends it
        assert c.configure("b3", dict(config(truth), bounds={"k[1]": [1e3, None]}))["ok"]
        assert c.request("hysid/b3/config")["bounds"] == {"k[1]": [1e3, None]}
        assert c.send("b2", good)["status"] == "stored"  # still serving
        with pytest.raises(ServiceError) as err:
            c.send("b2", dict(good, ag=[0.0] + good["ag"][1:]))
        assert err.value.code == "conflict" and "already stored with different data" in str(err.value)
        records = c.request("hysid/b2/records")["records"]
        assert [r["record_id"] for r in records] == ["ok"]  # nothing refused was stored
    out = service.stop()
    assert "Traceback" not in out and "internal error" not in out, out


def test_kill_9_and_restart_loses_no_acknowledged_record(store_url):
    svc = ServiceProcess(store_url).start()
    acked = []
    with Client(svc.endpoint) as c:
        c.configure("b4", config(Building.paper()))
        for i in range(6):
            acked.append(c.send("b4", make_record(f"r{i}", Building.paper(), seed=i))["record_id"])
    os.kill(svc.proc.pid, signal.SIGKILL)
    svc.proc.wait()
    svc2 = ServiceProcess(store_url).start()
    try:
        with Client(svc2.endpoint) as c:
            stored = [r["record_id"] for r in c.request("hysid/b4/records")["records"]]
            assert sorted(stored) == sorted(acked)
            # and the ones not yet identified when the service died are identified after the restart
            wait_for(lambda: len(estimates(c, "b4")) == len(acked), timeout=180)
            # each folded into the posterior once, in arrival order, which the database kept across the kill
            post = c.request("hysid/b4/posterior")
            est = estimates(c, "b4")
    finally:
        assert svc2.stop() is not None
    assert post["records"] == acked
    assert post["mean"] == [est[-1]["parameters"][n] for n in post["names"]]
    # records accumulate: every story stiffness is known better after six records than after the first
    for n in ("k[1]", "k[2]", "k[3]", "k[4]", "k[5]"):
        assert est[-1]["std"][n] < 0.7 * est[0]["std"][n]


def test_streamed_chunks_recovered_and_gaps_reported(tmp_path):
    """The service misses the chunks a box published before it came up and recovers them from the
    box's advanced-publisher cache; a record with a chunk that never came is a gap, never identified."""
    db = tmp_path / "db.sqlite"
    svc = ServiceProcess(db, "--gap-timeout", "2").start()
    with Client(svc.endpoint) as c:
        c.configure("b5", config(Building.paper()))
    svc.stop()
    record = make_record("streamed", Building.paper(), seed=5)
    (tmp_path / "r.json").write_text(json.dumps(record))
    svc = ServiceProcess(db, "--gap-timeout", "2")
    hub = svc.endpoint.replace("tcp/", "")
    # the box: its own process, a peer listening where the service will connect... the service listens,
    # so the box waits for it, publishes into its cache, and lingers for the late subscriber
    box = subprocess.Popen([sys.executable, "-c", f"""
import json, time
from hysid_service.client import Client
record = json.load(open({str(tmp_path / 'r.json')!r}))
while True:
    try:
        c = Client('tcp/{hub}', timeout=2.0)
        break
    except Exception:
        time.sleep(0.2)
with c:
    print(c.stream('b5', record, chunk_samples=50, linger=8.0), flush=True)
"""], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    time.sleep(0.5)
    svc.start()
    try:
        with Client(svc.endpoint) as c:
            wait_for(lambda: any(r["record_id"] == "streamed" for r in c.request("hysid/b5/records")["records"]),
                     timeout=60)
            gap = dict(record, record_id="holey")
            with pytest.raises(ServiceError, match="stream incomplete: 4 of 5 chunks"):  # the receipt says so
                c.stream("b5", gap, chunk_samples=50, skip={2}, linger=0.5)
            status = wait_for(lambda: (s := c.request("hysid/b5/status"))["gaps"] and s, timeout=30)
            assert status["gaps"][0]["record_id"] == "holey" and "3 of 5 chunks" not in status["gaps"][0]["error"]
            assert "4 of 5 chunks" in status["gaps"][0]["error"]
            wait_for(lambda: len(estimates(c, "b5")) == 1, timeout=90)
            assert [e["record_ids"] for e in estimates(c, "b5")] == [["streamed"]]  # the gap is not identified
        out, _ = box.communicate(timeout=60)
        assert "'status': 'stored'" in out and "'chunks': 5" in out, out  # the box got its receipt
    finally:
        svc.stop()


def test_exported_fmu_and_modelica(service, tmp_path):
    import fmpy
    truth = Building.yielding()
    with Client(service.endpoint) as c:
        c.configure("b6", config(truth))
        c.send("b6", make_record("r1", truth, seed=6))
        wait_for(lambda: estimates(c, "b6"))
        est = c.request("hysid/b6/estimate")
        fmu = c.get("hysid/b6/export/fmu", timeout=60)
        mo = c.get("hysid/b6/export/modelica", timeout=60)
    assert fmu[0][0] and mo[0][0]
    path = tmp_path / "identified.fmu"
    path.write_bytes(fmu[0][1])
    md = fmpy.read_model_description(str(path))
    start = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter" and v.name != "hmax"}
    for name, value in est["parameters"].items():
        assert start[name] == pytest.approx(value, rel=1e-15)
    identified = truth.with_values(est["parameters"])
    rec = el_centro(4.0)
    signal_ = np.array(list(zip(rec.t, rec.ag)), dtype=[("time", float), ("ag", float)])
    res = fmpy.simulate_fmu(str(path), stop_time=rec.duration, output_interval=rec.dt, input=signal_,
                            output=CHANNELS)
    with Simulator(5) as sim:
        ours = sim.run(identified, rec, interpolation="hold")
    for name in CHANNELS:
        assert np.allclose(res[name], ours[name], rtol=0, atol=1e-12 * np.abs(ours[name]).max())
    import pymoca.parser
    tree = pymoca.parser.parse(mo[0][1].decode())
    assert "IsolatedShearBuilding" in tree.classes


def test_queue_full_is_refused_and_says_so(tmp_path):
    svc = ServiceProcess(tmp_path / "db.sqlite", "--queue", "1").start()
    try:
        with Client(svc.endpoint) as c:
            c.configure("b7", config(Building.paper()))
            records = [make_record(f"q{i}", Building.paper(), seed=i) for i in range(4)]  # made first: a burst
            answers = []
            for rec in records:
                try:
                    answers.append(c.send("b7", rec, retries=0)["status"])
                except ServiceError as exc:
                    answers.append(str(exc))
            assert any("queue is full (limit queue_size = 1" in a for a in answers), answers
            stored = {r["record_id"] for r in c.request("hysid/b7/records")["records"]}
            assert stored == {f"q{i}" for i, a in enumerate(answers) if a == "stored"}
    finally:
        svc.stop()


def test_stiffness_drop_raises_an_alert(service):
    """A 30 % loss of k[2] (an earthquake's damage, far beyond the random walk): the record does not fit
    the posterior, fits afresh, and its k[2] differs from the posterior's by far more than both stds."""
    healthy = Building.yielding()
    damaged = healthy.with_values({"k[2]": 0.7 * healthy.k[1]})
    alerts = []
    with Client(service.endpoint) as c:
        c.watch("b8", lambda kind, p: kind == "alert" and alerts.append(p))
        c.configure("b8", config(healthy))
        c.send("b8", make_record("before", healthy, seed=8))
        wait_for(lambda: len(estimates(c, "b8")) == 1)
        c.send("b8", make_record("after", damaged, seed=9))
        wait_for(lambda: alerts)
        status = c.request("hysid/b8/status")
        est = c.request("hysid/b8/estimate")
    a = alerts[0]
    assert [x["parameter"] for x in alerts] == ["k[2]"] and a["change"] == pytest.approx(-0.3, abs=0.01)
    assert a["before_interval"][0] < a["before"] < a["before_interval"][1] and a["after_interval"][1] < a["before"]
    assert a["statistic"] > a["threshold"] > 0 and a["records"] == ["after"] and a["estimate_id"] == est["id"]
    assert "CUSUM" in a["test"] and a["false_alarm_rate"] == 0.001
    assert est["conflict"] is True and est["converged"] and est["parameters"]["k[2]"] == pytest.approx(168e3, rel=0.01)
    assert status["alerts"][0]["parameter"] == "k[2]" and status["alerts"][0]["estimate_id"] == est["id"]
    log = service.stop()  # one line per estimate committed, its alerts counted
    assert re.search(r"b8/before: estimate \d+, converged, \d+ FMU runs, [\d.]+ s\n", log), log
    assert re.search(rf"b8/after: estimate {est['id']}, \w+, \d+ FMU runs, [\d.]+ s, 1 alert\(s\)\n", log), log


def test_published_schema_is_the_code_s_and_describes_the_payloads():
    """docs/schema.json is the service's JSON_SCHEMA; real payloads validate against it with jsonschema
    (a second implementation of the draft beside the service's fastjsonschema), bad ones do not."""
    import jsonschema
    from conftest import REPO

    from hysid_service.schema import JSON_SCHEMA, SchemaError, validate
    assert json.loads((REPO / "docs" / "schema.json").read_text()) == JSON_SCHEMA
    jsonschema.Draft7Validator.check_schema(JSON_SCHEMA)
    defs = JSON_SCHEMA["$defs"]
    record = make_record("r", Building.paper(), seed=0)

    def check(name, payload, valid):
        ref = jsonschema.Draft7Validator({"$defs": defs, "$ref": f"#/$defs/{name}"}).is_valid(payload)
        try:
            validate(payload, name)
            ours = True
        except SchemaError:
            ours = False
        assert ref == ours == valid, (name, payload if len(str(payload)) < 300 else str(payload)[:300])
    check("record", dict(record, schema=1), True)
    check("config", dict(config(Building.paper()), schema=1), True)
    check("config", dict(config(Building.paper()), bounds={"k[1]": [0, None]}), True)
    check("record", dict(record, dt=0), False)
    check("record", dict(record, dt=True), False)
    check("config", dict(config(Building.paper()), schema=2), False)
    check("config", dict(config(Building.paper()), noise={"a[1]": "x"}), False)
    # a building of masses alone (its model drawn from the records), identify left out; not some arrays of many
    check("config", {"building": {"m": [500.0, 500.0]}, "measured": ["a[1]", "a[2]"]}, True)
    check("config", {"building": {"m": [500.0], "k": [1e5]}, "measured": ["a[1]"]}, False)
    check("config", {"building": {"k": [1e5]}, "measured": ["a[1]"]}, False)
    check("chunk", {"record_id": "r", "index": 0, "count": 1, "dt": 0.02, "ag": [1.0], "channels": {"a[1]": [1]}},
          True)
    check("chunk", {"record_id": "r", "index": -1, "count": 1, "dt": 0.02, "ag": [1.0], "channels": {}}, False)


def test_command_line_clients(service, tmp_path):
    """hysid configure, send (simulated and from a CSV), watch, query: as a data box would use them."""
    def hysid(*args, timeout=120):
        return subprocess.run([sys.executable, "-m", "hysid.cli", *args, "--connect", service.endpoint],
                              capture_output=True, text=True, timeout=timeout)
    (tmp_path / "b.toml").write_text(Building.paper().to_toml())
    out = hysid("configure", "cli", "--building", str(tmp_path / "b.toml"), "--identify", "k[1],k[2]")
    assert out.returncode == 0 and json.loads(out.stdout)["ok"], out.stderr
    watcher = subprocess.Popen([sys.executable, "-m", "hysid.cli", "watch", "cli", "--count", "1", "--connect",
                                service.endpoint], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(1.5)
    out = hysid("send", "cli", "--record-id", "sim1")
    assert out.returncode == 0 and json.loads(out.stdout)["status"] == "stored", out.stderr
    printed, _ = watcher.communicate(timeout=120)
    assert "estimate 1 after record sim1" in printed
    assert re.search(r"^  k\[1\] +\d+ \+- \d", printed, re.M), printed  # value +- std per parameter
    from hysid.measurements import write_response_csv
    with Simulator(5, outputs=CHANNELS) as sim:
        write_response_csv(sim.run(Building.paper(), el_centro(4.0)), tmp_path / "m.csv")
    out = hysid("send", "cli", "--record", str(tmp_path / "m.csv"), "--record-id", "csv1")
    assert out.returncode == 0 and json.loads(out.stdout)["record_id"] == "csv1", out.stderr
    out = hysid("send", "cli", "--stream", "--record-id", "st1", "--box", "cli-box", "--chunk", "50")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == {"record_id": "st1", "status": "stored", "chunks": 5}  # the receipt
    out = hysid("query", "hysid/cli/records")
    assert out.returncode == 0
    assert {"sim1", "csv1", "st1"} <= {r["record_id"] for r in json.loads(out.stdout)["records"]}
    out = hysid("query", "hysid/nobody/status")
    assert out.returncode == 2 and "unknown structure" in out.stdout
    out = hysid("send", "nobody", "--record-id", "x")
    assert out.returncode == 2 and "unknown structure" in out.stderr


def test_work_a_record_asks_for_is_bounded_and_the_refusal_names_the_limit(tmp_path):
    """2000 samples every 100 s would be at least 1e7 internal steps per simulation: refused at ingest, as are a
    record over the step limit and a building over the level limit."""
    from hysid_service.payloads import default_hmax
    steps = 1500 * math.ceil(0.02 / default_hmax())  # 30 s at 50 Hz, in internal steps of at most hmax
    limit = steps * 5 // 6
    svc = ServiceProcess(tmp_path / "db.sqlite", "--max-steps", str(limit), "--max-levels", "6").start()
    try:
        with Client(svc.endpoint) as c:
            c.configure("w", config(Building.paper()))
            rec = make_record("r", Building.paper(), seed=1)
            slow = {"record_id": "slow", "dt": 100.0, "ag": [0.1] * 2000,
                    "channels": {ch: [0.1] * 2000 for ch in CHANNELS}}
            replies = c.get("hysid/w/ingest", json.dumps(slow).encode())
            answer = json.loads(replies[0][1])
            assert answer["code"] == "limit" and answer["limit"] == {"name": "max_duration", "value": 1000}
            assert "199900 s of record" in answer["error"]
            refused = rf"at least {steps} internal steps .* above the limit max_steps = {limit}"
            with pytest.raises(ServiceError, match=refused) as e:
                c.send("w", make_record("long", Building.paper(), seed=1, duration=30.0), retries=0)
            assert e.value.code == "limit"
            with pytest.raises(ServiceError, match="a building of 7 levels, above the limit max_levels = 6"):
                c.configure("tall", {"building": Building.paper(7).to_dict(), "identify": ["k[1]"],
                                     "measured": ["a[1]"]})
            assert c.send("w", rec)["status"] == "stored"  # an ordinary record goes through
            assert [r["record_id"] for r in c.request("hysid/w/records")["records"]] == ["r"]
            assert c.request("hysid/w/status")["limits"]["max_steps"] == limit
    finally:
        svc.stop()


def test_records_of_a_structure_are_applied_in_arrival_order_under_two_workers(store_url):
    """Two structures, five records each sent in a burst, two workers: each structure's estimates follow
    its records' arrival order, each started from the estimate before it."""
    svc = ServiceProcess(store_url, "--workers", "2").start()
    try:
        with Client(svc.endpoint) as c:
            for s in ("o1", "o2"):
                c.configure(s, dict(config(Building.paper()), identify=["k[1]", "k[2]"]))
            payloads = [make_record(f"r{i}", Building.paper(), seed=i, duration=2.0) for i in range(5)]
            order = {"o1": [], "o2": []}
            for i, p in enumerate(payloads):
                for s in ("o1", "o2"):
                    rid = f"{s}-{i}"
                    c.send(s, dict(p, record_id=rid))
                    order[s].append(rid)
            for s in ("o1", "o2"):
                wait_for(lambda s=s: len(estimates(c, s)) == 5, timeout=180)
                est = estimates(c, s)
                assert [e["record_ids"][-1] for e in est] == order[s]
                assert [e["previous_estimate"] for e in est] == [None] + [e["id"] for e in est[:-1]]
                # and folded into the structure's posterior in that order
                assert c.request(f"hysid/{s}/posterior")["records"] == order[s]
    finally:
        svc.stop()


def test_workers_use_the_service_s_limits(tmp_path):
    """A service started with --max-channels above the default identifies what it acknowledged (the
    workers once re-checked records against the default limits and failed them)."""
    svc = ServiceProcess(tmp_path / "db.sqlite", "--max-channels", "70").start()
    try:
        truth = Building.paper(13)
        names = [f"{a}[{i}]" for a in ("a", "x", "v", "z", "fs") for i in range(1, 14)]  # 65 channels
        rec = el_centro(2.0)
        with Simulator(13, outputs=names) as sim:
            r = sim.run(truth, rec)
        with Client(svc.endpoint, timeout=30) as c:
            c.configure("wide", {"building": truth.with_values({"k[1]": 1.05 * truth.k[0]}).to_dict(),
                                 "identify": ["k[1]"], "measured": names})
            assert c.send("wide", record_from_arrays("r", rec.dt, rec.ag, {n: r[n] for n in names}))["status"] == \
                "stored"
            est = wait_for(lambda: estimates(c, "wide"), timeout=120)[0]
            assert c.request("hysid/wide/status")["records"] == {"identified": 1}
        assert est["parameters"]["k[1]"] == pytest.approx(truth.k[0], rel=1e-6)
    finally:
        svc.stop()


@pytest.mark.parametrize("command", [["query", "hysid/b1/status"], ["send", "b1", "--record-id", "x"],
                                     ["configure", "b1"], ["watch", "b1", "--count", "1"]])
def test_client_commands_without_a_service_exit_2_with_one_line_naming_the_endpoint(command):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = subprocess.run([sys.executable, "-m", "hysid.cli", *command, "--connect", endpoint, "--timeout", "2"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hysid: error: cannot reach the service at " + endpoint), lines


def test_structures_option_is_gone_and_says_why(tmp_path):
    """--structures (the ownership of issue 9's instances) is refused with the shared store's way instead."""
    out = subprocess.run([sys.executable, "-m", "hysid.cli", "serve", "--db", str(tmp_path / "x.db"), "--structures",
                          "a"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--structures is gone: every instance serves every structure" in out.stderr
    assert not (tmp_path / "x.db").exists()


@pytest.mark.parametrize("lease", ["0", "-1", "inf"])
def test_a_lease_that_is_no_duration_is_refused_naming_it(tmp_path, lease):
    """A claim's lease (and the store's bound on an idle transaction, which is the lease) must be seconds > 0."""
    out = subprocess.run([sys.executable, "-m", "hysid.cli", "serve", "--db", str(tmp_path / "x.db"), "--lease",
                          lease], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and f"--lease {float(lease):g}: a claim's lease must be" in out.stderr, out.stderr
    assert not (tmp_path / "x.db").exists()


def test_a_query_outside_the_key_space_is_refused_at_once_naming_the_key_space():
    out = subprocess.run([sys.executable, "-m", "hysid.cli", "query", "b1", "--connect",
                          f"tcp/127.0.0.1:{free_port()}", "--timeout", "30"],
                         capture_output=True, text=True, timeout=20)  # under the 30 s a reply would be awaited
    assert out.returncode == 2, out
    assert "key 'b1' is not under hysid/" in out.stderr and "hysid/<structure>/status" in out.stderr, out.stderr


def test_a_data_box_loads_no_identification_code():
    """The client depends on the wire protocol only: no fmpy, no hysid library, no jobs."""
    code = ("import sys, hysid_service.client\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('fmpy', 'hysid', 'scipy') or "
            "m in ('hysid_service.jobs', 'hysid_service.server', 'hysid_service.payloads')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out

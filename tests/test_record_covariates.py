"""A record's covariates (temperature and the like) from the data box to the job: the payload's field and its
refusals, records stored before it existed, streams, `hysid send --covariate`, the job's Observations. No network,
no fit."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from service_helpers import streams_rig

from hysid import Building
from hysid.cli import parser
from hysid.sequential import Observation
from hysid_service.client import record_from_arrays
from hysid_service.payloads import Record, parse_config, parse_record
from hysid_service.schema import (
    COMPUTED_COVARIATES,
    JSON_SCHEMA,
    Limits,
    SchemaError,
    check_covariates,
    parse_json,
    validate,
)
from hysid_service.store import digest
from hysid_service.streams import Streams

CONFIG = {"building": Building.paper().to_dict(), "identify": ["k[1]"], "measured": ["a[1]"]}
COVARIATES = {"temperature": 12.5, "humidity": 0.8}


def _record(rid: str = "r1", **extra) -> dict:
    return dict({"record_id": rid, "dt": 0.02, "t0": 0.0, "ag": [0.1, 0.2, 0.1] * 22,
                 "channels": {"a[1]": [0.3, 0.4, 0.2] * 22}},
                **extra)


@pytest.fixture
def cfg():
    return parse_config(CONFIG, Limits())


def _refusal(data, cfg, limits: Limits | None = None) -> SchemaError:
    with pytest.raises(SchemaError) as exc:
        parse_record(data, cfg, limits or Limits())
    return exc.value


# ------------------------------------------------------------------------------------------ the payload
def test_covariates_are_kept_and_round_trip_through_the_stored_record(cfg):
    rec = parse_record(_record(covariates=dict(COVARIATES, count=3)), cfg, Limits())
    assert rec.covariates == {"temperature": 12.5, "humidity": 0.8, "count": 3.0}
    assert all(type(v) is float for v in rec.covariates.values())
    stored = rec.to_json()
    assert stored["covariates"] == rec.covariates
    again = parse_record(json.loads(json.dumps(stored)), cfg, Limits(), validated=True)  # as a job reads it
    assert again.covariates == rec.covariates and again.to_json() == stored
    # the ingest's own path: JSON bytes, the schema, then the meaning
    data = parse_json(json.dumps(_record(covariates=COVARIATES)).encode(), Limits(), "record")
    assert parse_record(data, cfg, Limits(), validated=True).covariates == COVARIATES


def test_a_record_stored_before_covariates_existed_loads_with_none_and_is_stored_as_it_was(cfg):
    old = _record()  # as stored before: no key
    rec = parse_record(old, cfg, Limits(), validated=True)
    assert rec.covariates == {}
    assert "covariates" not in rec.to_json()  # the stored text and its content hash as they were: a re-send of
    assert digest(rec.to_json()) == digest(dict(old, schema=1))  # an old record is a duplicate, not a conflict
    assert Record("r", 0.02, 0.0, np.zeros(2), {}).covariates == {}  # the field's default
    # covariates make another record under the same id (a conflict, not a duplicate), in any order of their names
    with_them = parse_record(_record(covariates=COVARIATES), cfg, Limits()).to_json()
    assert digest(with_them) != digest(rec.to_json())
    reordered = parse_record(_record(covariates=dict(reversed(COVARIATES.items()))), cfg, Limits()).to_json()
    assert digest(reordered) == digest(with_them)


@pytest.mark.parametrize("covariates, words", [
    ({"Temperature": 1.0}, ["record r1", "'Temperature'", "not a short identifier"]),
    ({"1t": 1.0}, ["record r1", "'1t'", "not a short identifier"]),
    ({"t-1": 1.0}, ["record r1", "'t-1'", "not a short identifier"]),
    ({"t" * 33: 1.0}, ["record r1", "t" * 33, "at most 32 characters"]),
    ({"": 1.0}, ["record r1", "''", "not a short identifier"]),
    ({"t\n": 1.0}, ["record r1", "'t\\n'", "not a short identifier"]),
    ({"log_pga": 0.1}, ["record r1", "'log_pga'", "computed from the record"]),
    ({"log_sa": 0.1}, ["record r1", "'log_sa'", "computed from the record"]),
    ({"temperature": "12.5"}, ["record r1", "covariate temperature", "must be a number", '"12.5"']),
    ({"temperature": True}, ["record r1", "covariate temperature", "must be a number", "true"]),
    ({"temperature": None}, ["record r1", "covariate temperature", "must be a number", "null"]),
    ({"temperature": [1.0]}, ["record r1", "covariate temperature", "must be a number"]),
    ({"temperature": math.inf}, ["record r1", "covariate temperature", "not a finite number"]),
    ({"temperature": math.nan}, ["record r1", "covariate temperature", "not a finite number"]),
    ({"temperature": 10 ** 400}, ["record r1", "covariate temperature", "not a finite number"]),
    ([["temperature", 1.0]], ["record r1", "covariates must be an object"]),
])
def test_every_bad_covariate_is_refused_naming_the_record_the_covariate_and_why(cfg, covariates, words):
    exc = _refusal(_record(covariates=covariates), cfg)
    assert exc.code == "bad_request" and all(w in str(exc) for w in words), str(exc)
    # the same refusal on the stored path (validated: the schema skipped) and by the box's own check
    with pytest.raises(SchemaError) as stored:
        parse_record(_record(covariates=covariates), cfg, Limits(), validated=True)
    assert str(stored.value) == str(exc)
    with pytest.raises(SchemaError):
        check_covariates(covariates, "record r1")


def test_non_finite_numbers_in_the_json_text_are_refused(cfg):
    """1e400 is valid JSON (it becomes inf): refused naming the covariate; NaN and Infinity are not JSON at all,
    refused by the parser as in any other field."""
    samples = b"[" + b", ".join([b"0", b"1"] * 32) + b"]"  # 64: a record's fewest (hysid.problem.MIN_SAMPLES)
    data = parse_json(b'{"record_id": "r1", "dt": 0.02, "ag": ' + samples + b', "channels": {"a[1]": ' + samples +
                      b'}, "covariates": {"temperature": 1e400}}', Limits(), "record")
    exc = _refusal(data, cfg)
    assert "record r1: covariate temperature is not a finite number" in str(exc)
    for constant in (b"NaN", b"Infinity", b"-Infinity"):
        with pytest.raises(SchemaError, match="not a number JSON allows"):
            parse_json(b'{"record_id": "r1", "dt": 0.02, "ag": [0, 1], "channels": {}, "covariates": {"t": '
                       + constant + b"}}", Limits(), "record")


def test_too_many_covariates_are_refused_at_the_limit_naming_it(cfg):
    many = {f"c{i}": float(i) for i in range(17)}
    exc = _refusal(_record(covariates=many), cfg)
    assert exc.code == "limit" and exc.limit == ("max_covariates", 16)
    assert str(exc) == "record r1: 17 covariates, above the limit max_covariates = 16"
    assert exc.reply()["limit"] == {"name": "max_covariates", "value": 16}
    assert len(parse_record(_record(covariates=dict(list(many.items())[:16])), cfg, Limits()).covariates) == 16
    exc = _refusal(_record(covariates=COVARIATES), cfg, Limits(max_covariates=1))
    assert "2 covariates, above the limit max_covariates = 1" in str(exc)
    assert parse_record(_record(covariates=COVARIATES), cfg, Limits(max_covariates=2)).covariates == COVARIATES


def test_the_published_schema_says_what_the_checks_say():
    """docs/schema.json (the code's JSON_SCHEMA, checked in tests/test_service.py) describes the field: jsonschema,
    a second implementation of the draft, agrees with the service's validator on good and bad covariates."""
    import jsonschema
    defs = JSON_SCHEMA["$defs"]
    for name in ("record", "chunk"):
        assert defs[name]["properties"]["covariates"]["$ref"] == "#/$defs/covariates"
    assert "covariates" not in defs["record"]["required"] and "covariates" not in defs["chunk"]["required"]
    chunk = {"record_id": "r1", "index": 0, "count": 2, "dt": 0.02, "ag": [0.1], "channels": {"a[1]": [0.3]}}
    cases = [(COVARIATES, True), ({}, True), ({"t" * 32: -1}, True), ({"Temperature": 1.0}, False),
             ({"t" * 33: 1.0}, False), ({"log_pga": 1.0}, False), ({"log_sa": 1.0}, False), ({"t": "1"}, False),
             ({"t": True}, False), ({"t": None}, False), ([1.0], False)]
    for name, base in (("record", _record()), ("chunk", chunk)):
        for covariates, valid in cases:
            payload = dict(base, covariates=covariates)
            ref = jsonschema.Draft7Validator({"$defs": defs, "$ref": f"#/$defs/{name}"}).is_valid(payload)
            try:
                validate(payload, name)
                ours = True
            except SchemaError as exc:
                ours = False
                assert "of record r1" in str(exc) if name == "chunk" else str(exc).startswith("record r1: "), exc
            assert ref == ours == valid, (name, covariates)
    assert set(COMPUTED_COVARIATES) == {"log_pga", "log_sa"}


def test_the_names_refused_are_those_the_monitor_computes_from_the_record():
    """COMPUTED_COVARIATES (the wire protocol's: a box needs no library) names what hysid.covariates computes from the
    record itself: a box may send neither, and one more computed there must be refused here too."""
    covariates = pytest.importorskip("hysid.covariates")
    ag = 0.5 * np.sin(np.arange(200) / 10)
    assert set(covariates.input_covariates(ag, 0.02, 0.5)) == set(COMPUTED_COVARIATES)


def test_the_python_client_builds_the_payload_with_covariates():
    payload = record_from_arrays("r1", 0.02, np.zeros(3), {"a[1]": np.ones(3)}, covariates=COVARIATES)
    assert payload["covariates"] == COVARIATES
    assert "covariates" not in record_from_arrays("r1", 0.02, np.zeros(3), {"a[1]": np.ones(3)})
    assert "covariates" not in record_from_arrays("r1", 0.02, np.zeros(3), {}, covariates={})
    assert record_from_arrays("r1", 0.02, np.zeros(3), {}, covariates={"t": np.float64(2)})["covariates"] == {"t": 2.0}
    with pytest.raises(SchemaError, match="record r1: covariate 'log_sa' is computed from the record"):
        record_from_arrays("r1", 0.02, np.zeros(3), {}, covariates={"log_sa": 1.0})


# ------------------------------------------------------------------------------------------ streams
@pytest.fixture
def streams(tmp_path):
    yield from streams_rig(tmp_path / "db.sqlite", CONFIG)


def _chunks(rid: str, n: int = 3, covariates: dict | None = None, later: dict | None = None) -> list[dict]:
    """A streamed record's chunks, its first with `covariates`, the others with `later` (when given)."""
    out = []
    for i in range(n):
        c = {"record_id": rid, "index": i, "count": n, "dt": 0.02, "ag": [0.1, 0.2] * 11,
             "channels": {"a[1]": [0.3, 0.4] * 11}}  # 3 chunks of 22: a record of at least 64 samples
        extra = covariates if i == 0 else later
        if extra is not None:
            c["covariates"] = extra
        out.append(c)
    return out


def _send(st: Streams, chunks: list[dict], order=None) -> None:
    for i in order or range(len(chunks)):
        st.on_chunk("hysid/b1/stream/box1", json.dumps(chunks[i]).encode())


def _receipts(sent) -> list[dict]:
    return [p for k, p in sent if k == "hysid/b1/receipt/box1"]


def test_a_stream_s_covariates_come_with_its_first_chunk_and_reach_the_assembled_record(streams, cfg):
    st, store, sent = streams
    _send(st, _chunks("s1", covariates=COVARIATES), order=[2, 1, 0])  # the first chunk last: recovered late
    _send(st, _chunks("s2", covariates=COVARIATES, later=COVARIATES))  # repeated on every chunk: the same
    _send(st, _chunks("s3"))  # none
    _send(st, _chunks("s4", later={}))  # none, said on the later chunks
    assert [r["status"] for r in _receipts(sent)] == ["stored"] * 4, sent
    for rid, expected in (("s1", COVARIATES), ("s2", COVARIATES), ("s3", {}), ("s4", {})):
        stored = store.record("b1", rid)
        assert stored.get("covariates", {}) == expected
        rec = parse_record(stored, cfg, Limits(), validated=True)
        assert rec.covariates == expected and rec.ag.size == 66
    assert "covariates" not in store.record("b1", "s3")


def test_a_later_chunk_with_other_covariates_refuses_the_record_naming_the_chunk(streams):
    st, store, sent = streams
    _send(st, _chunks("d1", covariates=COVARIATES, later=None) [:2]
          + [dict(_chunks("d1")[2], covariates={"temperature": 13.0, "humidity": 0.8})])
    _send(st, _chunks("d2", covariates=None, later=None)[:1] + [dict(c, covariates={"temperature": 1.0})
                                                                  for c in _chunks("d2")[1:]])
    receipts = _receipts(sent)
    assert [r["status"] for r in receipts] == ["refused", "refused"], receipts
    assert "chunk 2 of record d1: covariates {'temperature': 13.0, 'humidity': 0.8} differ from those of its " \
           "first chunk" in receipts[0]["error"] and receipts[0]["code"] == "bad_request"
    assert "chunk 1 of record d2" in receipts[1]["error"] and "(none)" in receipts[1]["error"]
    assert {r["record_id"]: r["status"] for r in store.records("b1")} == {"d1": "gap", "d2": "gap"}
    assert store.streams() == []


def test_a_chunk_s_bad_covariates_are_refused_as_it_arrives(streams):
    """Each chunk's covariates are checked as it comes, naming it: what the schema refuses (a name, a value) is said on
    status/events as for any chunk the schema refuses, the limit (known once the chunk is read) also by a receipt."""
    st, store, sent = streams
    st.limits = Limits(max_covariates=1)
    _send(st, _chunks("b1", covariates={"log_pga": 1.0})[:1])
    _send(st, _chunks("b2", covariates=COVARIATES)[:1])
    _send(st, _chunks("b3", covariates={"t": "warm"})[:1])
    big = json.dumps(_chunks("b4", covariates={"t": 0.5})[0]).replace("0.5", "1e400")  # valid JSON, inf in Python
    st.on_chunk("hysid/b1/stream/box1", big.encode())
    events = [p for k, p in sent if k == "hysid/b1/status/events"]
    assert [e["code"] for e in events] == ["bad_request", "limit", "bad_request", "bad_request"]
    assert "chunk 0 of record b1: covariate 'log_pga' is computed from the record" in events[0]["error"]
    assert "chunk 0 of record b2: 2 covariates, above the limit max_covariates = 1" in events[1]["error"]
    assert "chunk 0 of record b3: covariate t must be a number" in events[2]["error"]
    assert "chunk 0 of record b4: covariate t is not a finite number" in events[3]["error"]
    receipts = _receipts(sent)
    assert [(r["record_id"], r["status"], r["code"]) for r in receipts] == [("b2", "refused", "limit"),
                                                                          ("b4", "refused", "bad_request")]
    assert store.streams() == []  # none of them stored


def test_the_client_s_stream_puts_the_covariates_on_the_first_chunk_only():
    from hysid_service.client import Stream

    class Publisher:
        def __init__(self):
            self.chunks = []

        def put(self, payload: bytes) -> None:
            self.chunks.append(json.loads(payload))

    record = record_from_arrays("c1", 0.02, np.zeros(5), {"a[1]": np.ones(5)}, covariates=COVARIATES)
    stream = Stream(None, "b1", record, chunk_samples=2)
    stream._pub = Publisher()
    stream.send(range(stream.count))
    chunks = stream._pub.chunks
    assert len(chunks) == 3 and chunks[0]["covariates"] == COVARIATES
    assert all("covariates" not in c for c in chunks[1:])
    for c in chunks:
        validate(c, "chunk")


# ------------------------------------------------------------------------------------------ hysid send
def _send_args(*extra: str, tmp_path):
    csv = tmp_path / "m.csv"
    csv.write_text("t,ag,a[1]\n0,0.1,0.3\n0.02,0.2,0.4\n0.04,0.1,0.2\n")
    return parser().parse_args(["send", "b1", "--record", str(csv), "--record-id", "r1", *extra])


def test_hysid_send_covariate_builds_the_payload(tmp_path):
    from hysid_service.cli import send_payload
    args = _send_args("--covariate", "temperature=12.5", "--covariate", "humidity = 0.8", "--covariate",
                      "wind_2=-3e1", tmp_path=tmp_path)
    payload = send_payload(args)
    assert payload["covariates"] == {"temperature": 12.5, "humidity": 0.8, "wind_2": -30.0}
    assert list(payload["covariates"]) == ["temperature", "humidity", "wind_2"]  # as given
    validate(dict(payload, schema=1), "record")
    assert "covariates" not in send_payload(_send_args(tmp_path=tmp_path))
    streamed = _send_args("--stream", "--covariate", "temperature=12.5", tmp_path=tmp_path)  # one payload for both
    assert streamed.stream and send_payload(streamed)["covariates"] == {"temperature": 12.5}


@pytest.mark.parametrize("value, message", [
    ("temperature", "'temperature' is not NAME=VALUE"),
    ("=12.5", "'=12.5' is not NAME=VALUE"),
    ("temperature=warm", "'temperature=warm': 'warm' is not a number"),
    ("temperature=", "'temperature=': '' is not a number"),
    ("temperature=nan", "covariate temperature is not a finite number"),
    ("temperature=inf", "covariate temperature is not a finite number"),
    ("log_pga=0.1", "covariate 'log_pga' is computed from the record"),
    ("log_sa=0.1", "covariate 'log_sa' is computed from the record"),
    ("Temperature=1", "covariate name 'Temperature' is not a short identifier"),
])
def test_a_malformed_covariate_is_a_command_line_error_before_anything_is_sent(value, message, capsys, tmp_path,
                                                                               monkeypatch):
    from hysid_service import client
    monkeypatch.setattr(client, "Client", lambda *a, **k: pytest.fail("a client was made"))
    with pytest.raises(SystemExit) as exc:
        _send_args("--covariate", value, tmp_path=tmp_path)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"hysid send: error: argument --covariate: {message}" in err, err


def test_a_covariate_given_twice_is_a_command_line_error(capsys, tmp_path):
    with pytest.raises(SystemExit):
        _send_args("--covariate", "t=1", "--covariate", "t=2", tmp_path=tmp_path)
    assert "argument --covariate: covariate 't' is given twice" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------ the job
def test_the_job_s_observations_carry_the_covariates(cfg, monkeypatch):
    """observation_of makes the Observation of the record and of each of the block's earlier records, covariates
    included (the fit itself is replaced: this checks what update() is handed)."""
    from hysid_service import jobs
    rec = parse_record(_record("r2", covariates=COVARIATES), cfg, Limits())
    earlier = [parse_record(_record("r1", covariates={"temperature": 3.0}), cfg, Limits()),
               parse_record(_record("r0"), cfg, Limits())]
    obs = jobs.observation_of(rec)
    assert isinstance(obs, Observation) and obs.record_id == "r2" and obs.covariates == COVARIATES
    assert obs.record.dt == rec.dt and np.array_equal(obs.record.ag, rec.ag) and obs.measured is rec.channels
    obs.covariates["temperature"] = 0.0
    assert rec.covariates == COVARIATES  # the observation's own copy

    class Posterior:
        names = cfg.identify

        @staticmethod
        def from_dict(d):
            return Posterior()

    handed = {}

    class Update:
        result, error = None, "stopped before the fit"

    def update(building, names, settings, posterior, observation, block, sim):
        handed.update(observation=observation, block=block)
        return Update()

    monkeypatch.setattr(jobs, "Posterior", Posterior)
    monkeypatch.setattr(jobs, "simulator", lambda levels, channels: None)
    monkeypatch.setattr(jobs, "update", update)
    out = jobs.run_identification(jobs.Job("b1", cfg, rec, {"names": cfg.identify}, earlier, None))
    assert out.error == "stopped before the fit"
    assert handed["observation"].covariates == COVARIATES
    assert [(o.record_id, dict(o.covariates)) for o in handed["block"]] == [("r1", {"temperature": 3.0}), ("r0", {})]


# ------------------------------------------------------------------------------------------ over zenoh
@pytest.mark.service
def test_covariates_sent_and_streamed_to_a_running_service_are_stored_with_their_records(tmp_path):
    pytest.importorskip("zenoh")
    from service_helpers import ServiceProcess

    from hysid_service.client import Client, ServiceError
    svc = ServiceProcess(tmp_path / "db.sqlite", "--gap-timeout", "2").start()
    try:
        ag = 0.1 * np.sin(np.arange(80) / 5)
        with Client(svc.endpoint) as c:
            assert c.configure("b1", CONFIG)["ok"]
            sent = record_from_arrays("r1", 0.02, ag, {"a[1]": 2 * ag}, covariates=COVARIATES)
            assert c.send("b1", sent)["status"] == "stored"
            assert c.send("b1", sent)["status"] == "duplicate"
            with pytest.raises(ServiceError) as exc:
                c.send("b1", dict(sent, covariates={"temperature": 13.0}))  # the same id, other covariates
            assert exc.value.code == "conflict"
            with pytest.raises(ServiceError) as exc:
                c.send("b1", dict(sent, record_id="r2", covariates={f"c{i}": 1.0 for i in range(17)}))
            assert exc.value.code == "limit" and "above the limit max_covariates = 16" in str(exc.value)
            with pytest.raises(ServiceError) as exc:
                c.send("b1", dict(sent, record_id="r3", covariates={"log_pga": 1.0}))
            assert exc.value.code == "bad_request" and "record r3: covariate 'log_pga' is computed" in str(exc.value)
            streamed = record_from_arrays("s1", 0.02, ag, {"a[1]": 2 * ag}, covariates={"temperature": -4.0})
            assert c.stream("b1", streamed, box="box1", chunk_samples=20, linger=0.2)["status"] == "stored"
            assert c.request("hysid/b1/record?id=r1")["covariates"] == COVARIATES
            assert c.request("hysid/b1/record?id=s1")["covariates"] == {"temperature": -4.0}
            assert [r["record_id"] for r in c.request("hysid/b1/records")["records"]] == ["r1", "s1"]
    finally:
        log = svc.stop()
    assert svc.proc.returncode == 0, log

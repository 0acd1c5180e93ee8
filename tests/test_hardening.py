"""Hardening: hostile input fuzzed (hypothesis) against every reader and the service's handlers, and
the FMU's C entry points fed bad calls under AddressSanitizer and UBSan."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import fmpy
import numpy as np
import pytest
from conftest import REPO
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hysid import Building, BuildingError, RecordError, read_at2, read_csv
from hysid.cli import main
from hysid_service.payloads import parse_config, parse_record
from hysid_service.schema import Limits, SchemaError, parse_json, validate, zenoh_config
from hysid_service.server import Service

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
json_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                           lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner,
                                                                                       max_size=5), max_leaves=20)
CHANNELS = ["a[1]", "a[5]"]
CONFIG = {"building": Building.paper().to_dict(), "identify": ["k[1]"], "measured": CHANNELS}


def record_like():
    """Records near the valid ones: each field valid, missing, or replaced by junk."""
    n = st.integers(0, 6)
    samples = st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=6)
    return st.fixed_dictionaries({}, optional={
        "schema": st.sampled_from([1, 2, "1", None]),
        "record_id": st.text(max_size=3) | st.integers(),
        "dt": st.floats() | st.integers(-1, 1) | st.text(max_size=2),
        "t0": st.floats() | st.text(max_size=2),
        "ag": samples | json_values,
        "channels": st.dictionaries(st.sampled_from(CHANNELS + ["v[2]", "x"]), samples | json_values, max_size=3)
        | json_values,
        "covariates": st.dictionaries(st.sampled_from(["temperature", "log_pga", "T1", ""]) | st.text(max_size=4),
                                      st.floats() | st.integers() | json_values, max_size=3) | json_values,
        "extra": n,
    })


@FUZZ
@given(record_like())
def test_record_schema_never_crashes(data):
    cfg = parse_config(CONFIG, Limits())
    try:
        rec = parse_record(data, cfg, Limits())
    except SchemaError as exc:
        assert str(exc)
    else:
        assert np.all(np.isfinite(rec.ag)) and rec.dt > 0
        assert all(v.size == rec.ag.size for v in rec.channels.values())
        assert all(math.isfinite(v) for v in rec.covariates.values())


@FUZZ
@given(st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_json_parsing_never_crashes(payload):
    try:
        parse_json(payload, Limits(max_payload=150), "record")
    except SchemaError as exc:
        assert str(exc)


PARAMETER_NAMES = st.sampled_from(["k[1]", "k[2]", "c[1]", "alpha[1]", "beta[1]", "n[1]", "zeta[1]", "k[9]"])
NUMBERS = st.floats(allow_nan=False, allow_infinity=False, width=32) | st.integers(-10 ** 6, 10 ** 6)
REACHED: dict[str, int] = {"accepted": 0, "past the schema": 0}
#: prior forms of issue 8 (relative std for all, per parameter, "none"); refused until the config has one
PRIOR = st.just("none") | NUMBERS | st.dictionaries(PARAMETER_NAMES, NUMBERS, max_size=3)


def mostly(valid, junk=json_values):
    """Valid seven times in eight: most examples must get past the field to test what follows."""
    return st.sampled_from([valid] * 7 + [junk]).flatmap(lambda strategy: strategy)


CONFIGS = st.fixed_dictionaries({
    "building": mostly(st.just(Building.paper().to_dict())),
    "identify": mostly(st.lists(PARAMETER_NAMES, min_size=1, max_size=3)),
    "measured": mostly(st.lists(st.sampled_from(["a[1]", "a[6]", "fs[2]", "q"]), min_size=1, max_size=3)),
}, optional={
    # mostly well-formed, so that the cases reach the meaning checks past the schema and the building
    "bounds": mostly(st.dictionaries(PARAMETER_NAMES, st.lists(st.none() | NUMBERS, min_size=2, max_size=2),
                                     max_size=3), NUMBERS | st.lists(NUMBERS, max_size=3)),
    "noise": mostly(st.dictionaries(st.sampled_from(["a[1]", "a[6]", "fs[2]", "v[1]"]),
                                    st.floats(1e-6, 1e3), max_size=3), st.dictionaries(st.just("a[1]"), NUMBERS)),
    "lambda": mostly(st.sampled_from(["lcurve", "gcv"])), "alert_drop": mostly(st.floats(0.01, 0.99)),
}).flatmap(lambda d: mostly(st.just(d), PRIOR.map(lambda p: dict(d, prior=p))))


@FUZZ
@given(CONFIGS)
def test_config_schema_never_crashes(data):
    try:
        validate(data, "config")
    except SchemaError:
        pass
    else:
        REACHED["past the schema"] += 1
    try:
        cfg = parse_config(data, Limits())
    except SchemaError as exc:
        assert str(exc) and exc.code in ("bad_request", "limit")
    else:
        REACHED["accepted"] += 1
        assert cfg.identify and cfg.measured
        values = cfg.building.parameters()
        for name, (lo, hi) in cfg.bounds.items():  # accepted bounds hold the initial value
            assert name in cfg.identify and lo <= values[name] <= hi
        assert all(v > 0 for v in cfg.noise.values())
        prior = cfg.initial_prior()  # an accepted prior is one the identification can use
        assert prior is None or np.all(prior.std > 0)


def test_config_fuzzing_reached_the_meaning_checks():
    """The fuzzing above was not all stopped by the schema: bounds and noise met Problem.create."""
    assert REACHED["past the schema"] >= 20 and REACHED["accepted"] >= 5, REACHED


@FUZZ
@given(st.text(max_size=300))
def test_csv_reader_never_crashes(tmp_path, text):
    f = tmp_path / "r.csv"
    f.write_text(text)
    try:
        rec = read_csv(f)
    except RecordError as exc:
        assert str(exc)
    else:
        assert np.all(np.isfinite(rec.ag)) and rec.dt > 0


@FUZZ
@given(st.lists(st.text(max_size=60), min_size=0, max_size=8))
def test_at2_reader_never_crashes(tmp_path, lines):
    f = tmp_path / "r.AT2"
    f.write_text("\n".join(lines))
    try:
        rec = read_at2(f)
    except RecordError as exc:
        assert str(exc)
    else:
        assert rec.dt > 0


@FUZZ
@given(st.text(max_size=300) | st.dictionaries(st.sampled_from(["m", "k", "c", "alpha", "beta", "gamma", "n", "A",
                                                                "q"]),
                                                st.lists(st.floats(), max_size=3), max_size=8)
       .map(lambda d: "\n".join(f"{k} = {json.dumps(v)}" for k, v in d.items())))
def test_toml_reader_never_crashes(tmp_path, text):
    f = tmp_path / "b.toml"
    f.write_text(text)
    try:
        b = Building.from_toml(f)
    except BuildingError as exc:
        assert str(exc)
    else:
        b.validate()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(command=st.sampled_from(["simulate", "identify", "fmu", "export", "bogus"]),
       args=st.lists(st.sampled_from(["--building", "--record", "--measured", "--identify", "--duration", "--bounds",
                                      "--noise", "--lambda", "--out", "k[1]", "x", "-1", "0.5", "nan", "--units", "g",
                                      "--levels", "0", "build", "modelica", "--hmax", "a=1:2"]), max_size=6),
       content=st.text(max_size=80))
def test_cli_never_crashes(tmp_path, command, args, content, capsys):
    (tmp_path / "x").write_text(content)
    argv = [command] + [str(tmp_path / "x") if a == "x" else a for a in args]
    try:
        code = main(argv + (["--out", str(tmp_path / "out")] if "--out" not in argv else []))
    except SystemExit as exc:  # argparse's own usage errors
        assert exc.code == 2
    else:
        assert code in (0, 1, 2)
        if code == 2:
            assert "hysid: error:" in capsys.readouterr().err


class FakeQuery:
    """What a zenoh Query offers the handlers, without the network."""

    def __init__(self, key: str, payload: bytes | None) -> None:
        self.key_expr, self._payload, self.replies, self.dropped = key, payload, [], False
        self.parameters = {}

    @property
    def payload(self):
        if self._payload is None:
            return None
        data = self._payload
        return type("Z", (), {"to_bytes": lambda self: data})()

    def reply(self, key, payload, encoding=None):
        self.replies.append(("ok", payload))

    def reply_err(self, payload, encoding=None):
        self.replies.append(("err", payload))

    def drop(self):
        self.dropped = True


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    svc = Service(tmp_path_factory.mktemp("db") / "db.sqlite", zenoh_config(), workers=1)  # not started
    handler = svc.handlers.guard(svc.handlers.config)
    handler(FakeQuery("hysid/f1/config", json.dumps(CONFIG).encode()))
    yield svc
    svc.store.close()
    svc.exports.close()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(record_like().map(lambda d: json.dumps(d).encode()) | st.binary(max_size=100))
def test_refused_input_leaves_the_database_unchanged(service, payload):
    before = service.store.records("f1")
    q = FakeQuery("hysid/f1/ingest", payload)
    service.handlers.guard(service.handlers.ingest)(q)
    assert q.dropped and len(q.replies) == 1
    kind, body = q.replies[0]
    answer = json.loads(body)
    if kind == "err":
        assert answer["error"] and answer["code"] in ("bad_request", "limit", "conflict"), answer
        assert service.store.records("f1") == before
    else:
        assert answer["ok"] and answer["record_id"] in {r["record_id"] for r in service.store.records("f1")}


def test_fmu_entry_points_under_sanitizers(tmp_path):
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler")
    headers = Path(fmpy.__file__).parent / "c-code"
    exe = tmp_path / "abuse"
    build = subprocess.run([cc, "-std=c99", "-g", "-O1", "-Wall", "-Wextra", "-Werror", "-fsanitize=address,undefined",
                            "-fno-sanitize-recover=all", f"-I{REPO / 'fmu'}", f"-I{headers}",
                            str(REPO / "tests" / "fmu_abuse.c"), *(str(REPO / "fmu" / f) for f in
                                                                    ("model.c", "fmi2Functions.c", "fmi3Functions.c")),
                            "-o", str(exe), "-lm"], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert "passed" in run.stdout and int(run.stdout.split()[1]) > 100
    assert "runtime error" not in run.stderr and "Sanitizer" not in run.stderr


def test_a_record_too_short_to_fit_is_refused_at_ingest_with_its_minimum():
    """A record no fit can use is refused when it arrives, with the fewest samples named (a reviewer's 3 samples were
    stored, then failed by the fit with scipy's "Kmax must be greater than 0")."""
    from hysid.problem import MIN_SAMPLES
    cfg = parse_config(CONFIG, Limits())
    short = {"record_id": "r1", "dt": 0.02, "ag": [0.1, 0.2, 0.1], "channels": {c: [0.0, 0.1, 0.0] for c in CHANNELS}}
    with pytest.raises(SchemaError, match=f"r1: 3 samples; a record is identified from at least {MIN_SAMPLES}"):
        parse_record(short, cfg, Limits())
    n = MIN_SAMPLES
    enough = dict(short, ag=[0.1] * n, channels={c: [0.0] * n for c in CHANNELS})
    assert parse_record(enough, cfg, Limits()).ag.size == n

"""Security on loopback with the configuration examples of docs/security/: mutual TLS (certificates
made here with openssl), user/password authentication, and access control whose denials are
checked by their outcome (zenoh drops denied messages silently)."""

from __future__ import annotations

import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from contextlib import closing
from pathlib import Path

import pytest
from conftest import REPO
from service_helpers import config, free_port, make_record

from hysid import Building
from hysid_service.client import Client, ServiceError, Stream

zenoh = pytest.importorskip("zenoh")
EXAMPLES = REPO / "docs" / "security"
pytestmark = [pytest.mark.service,
              pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl makes the test certificates")]


def _example(name: str, tmp: Path, port: int, out: str | None = None, **replace: str) -> Path:
    """docs/security/<name> with the test's paths, port and replacements, written to tmp/<out>."""
    text = (EXAMPLES / name).read_text().replace("/etc/hysid/", f"{tmp}/").replace("7447", str(port))
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    out = tmp / (out or name)
    out.write_text(text)
    return out


def _certificates(d: Path) -> None:
    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True)
    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca-key.pem", "-out", "ca.pem", "-days", "2",
        "-subj", "/CN=hysid test CA")
    for name, cn, san in (("service", "localhost", "DNS:localhost,IP:127.0.0.1"), ("box1", "box1", "DNS:box1"),
                          ("rogue", "rogue", "DNS:rogue")):
        run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}-key.pem", "-out", f"{name}.csr",
            "-subj", f"/CN={cn}")
        (d / f"{name}.ext").write_text(f"subjectAltName={san}\n")
        ca = ("-CA", "ca.pem", "-CAkey", "ca-key.pem") if name != "rogue" else ("-signkey", "rogue-key.pem")
        run("x509", "-req", "-in", f"{name}.csr", *ca, "-CAcreateserial", "-out", f"{name}.pem", "-days", "2",
            "-extfile", f"{name}.ext")


def _serve(db: Path, conf: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hysid.cli", "serve", "--db", str(db), "--zenoh-config", str(conf)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _client(conf: Path, timeout: float = 3.0, wait: float = 60.0) -> Client:
    end = time.time() + wait
    while True:
        try:
            return Client(config_file=str(conf), timeout=timeout)
        except ServiceError:
            if time.time() > end:
                raise
            time.sleep(0.2)


def _wait_up(client: Client, proc: subprocess.Popen) -> None:
    """Until the service's liveliness token shows (it declares it last, once its keys are declared)."""
    for _ in range(100):
        if list(client.session.liveliness().get("hysid/_alive/**", timeout=1.0)):
            return
        time.sleep(0.2)
    raise AssertionError("service not up: " + _stop(proc))


def _stop(proc: subprocess.Popen) -> str:
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=60)
    return out


def test_mutual_tls(tmp_path):
    _certificates(tmp_path)
    port = free_port()
    proc = _serve(tmp_path / "db.sqlite", _example("service-mtls.json5", tmp_path, port))
    try:
        box = _example("box-mtls.json5", tmp_path, port)
        with _client(box) as c:
            _wait_up(c, proc)
            assert c.configure("b1", config(Building.paper()))["ok"]
            assert c.send("b1", make_record("tls", Building.paper(), seed=1))["status"] == "stored"
        # a client with no certificate, and one whose certificate no trusted CA signed, cannot connect
        no_cert = _example("box-mtls.json5", tmp_path, port, "no-cert.json5",
                           **{f'connect_certificate: "{tmp_path}/box1.pem",': "",
                              f'connect_private_key: "{tmp_path}/box1-key.pem",': ""})
        rogue = _example("box-mtls.json5", tmp_path, port, "rogue.json5", **{"box1": "rogue"})
        for conf in (no_cert, rogue):
            with pytest.raises(ServiceError, match="cannot reach the service"):
                Client(config_file=str(conf), timeout=2.0)
        plain = tmp_path / "plain.json5"
        plain.write_text(f'{{mode: "client", connect: {{endpoints: ["tcp/127.0.0.1:{port}"]}}}}')
        with pytest.raises(ServiceError, match="cannot reach the service"):
            Client(config_file=str(plain), timeout=2.0)
    finally:
        _stop(proc)
    with closing(sqlite3.connect(tmp_path / "db.sqlite")) as con:
        assert [r[0] for r in con.execute("SELECT record_id FROM records")] == ["tls"]


def test_user_password_and_access_control(tmp_path):
    port = free_port()
    (tmp_path / "users.txt").write_text("admin:admin-secret\nbox1:box1-secret\nbox2:box2-secret\n")
    db = tmp_path / "db.sqlite"
    proc = _serve(db, _example("service-acl.json5", tmp_path, port))
    try:
        admin_conf = _example("box-usrpwd.json5", tmp_path, port, "admin.json5",
                              **{'"box1"': '"admin"', "box1-secret": "admin-secret"})
        box_conf = _example("box-usrpwd.json5", tmp_path, port)
        wrong = tmp_path / "wrong.json5"
        wrong.write_text(box_conf.read_text().replace("box1-secret", "guess"))
        with _client(admin_conf) as admin:
            _wait_up(admin, proc)
            assert admin.configure("b1", config(Building.paper()))["ok"]
            assert admin.configure("b2", config(Building.paper()))["ok"]
            with _client(box_conf) as box:
                record = make_record("mine", Building.paper(), seed=2)
                assert box.send("b1", record)["status"] == "stored"  # its own structure: allowed
                with pytest.raises(ServiceError, match="no reply"):  # another structure: dropped
                    box.send("b2", dict(record, record_id="theirs"), retries=0)
                with pytest.raises(ServiceError, match="no reply"):  # any config: dropped
                    box.configure("b1", dict(config(Building.paper()), identify=["c[1]"]))
                with pytest.raises(ServiceError, match="no reply"):  # reading others' data: dropped
                    box.request("hysid/b2/records")
                with pytest.raises(ServiceError, match="no reply"):  # even its own estimates
                    box.request("hysid/b1/estimates")
                with pytest.raises(ServiceError, match="no receipt"):  # streaming to another structure
                    box.stream("b2", dict(record, record_id="streamed-theirs"), box="box1", chunk_samples=50,
                               receipt_timeout=3.0)
                assert box.stream("b1", dict(record, record_id="streamed-mine"), box="box1",
                                  chunk_samples=50)["status"] == "stored"
            # the outcome, through the admin and the database: nothing denied got in
            assert [r["record_id"] for r in admin.request("hysid/b1/records")["records"]] == ["mine", "streamed-mine"]
            assert admin.request("hysid/b2/records")["records"] == []
            assert admin.request("hysid/b1/config")["identify"] == config(Building.paper())["identify"]
        with pytest.raises(ServiceError, match="cannot reach the service"):  # a wrong password cannot connect
            Client(config_file=str(wrong), timeout=2.0)
    finally:
        _stop(proc)
    with closing(sqlite3.connect(db)) as con:
        assert sorted(r[0] for r in con.execute("SELECT structure || '/' || record_id FROM records")) == \
            ["b1/mine", "b1/streamed-mine"]


def _record_ids(db: Path) -> list[str]:
    with closing(sqlite3.connect(db)) as con:
        return sorted(r[0] for r in con.execute("SELECT structure || '/' || record_id FROM records"))


def _stream_through_a_restart(db: Path, service_conf: Path, admin_conf: Path, box_conf: Path) -> dict:
    """box1 streams a record of 5 chunks: two reach the service, which is then killed (SIGKILL); the
    third is published while it is down (lost); the service restarts on the same endpoint, the box
    reconnects and sends the last two. The lost chunk comes from the box's cache; the receipt says stored."""
    proc = _serve(db, service_conf)
    try:
        with _client(admin_conf) as admin:
            _wait_up(admin, proc)
            assert admin.configure("b1", config(Building.paper()))["ok"]
        record = make_record("streamed", Building.paper(), seed=3)
        with _client(box_conf, timeout=10.0) as box, Stream(box, "b1", record, box="box1", chunk_samples=50) as st:
            st.send([0, 1])
            deadline = time.time() + 30
            while _chunks(db) < 2 and time.time() < deadline:
                time.sleep(0.1)
            assert _chunks(db) == 2, "the first two chunks never reached the service"
            proc.kill()
            proc.wait()
            st.send([2])  # lost: nobody is there
            proc = _serve(db, service_conf)
            with _client(admin_conf) as admin:
                _wait_up(admin, proc)
            time.sleep(1.0)  # the box's session reconnects
            st.send([3, 4])
            receipt = st.receipt(timeout=30)
        with _client(admin_conf) as admin:
            assert [r["record_id"] for r in admin.request("hysid/b1/records")["records"]] == ["streamed"]
        return receipt
    finally:
        _stop(proc)


def _chunks(db: Path) -> int:
    with closing(sqlite3.connect(db)) as con:
        return con.execute("SELECT COUNT(*) FROM chunks").fetchone()[0]


def test_streaming_under_access_control_recovers_a_lost_chunk(tmp_path):
    port = free_port()
    (tmp_path / "users.txt").write_text("admin:admin-secret\nbox1:box1-secret\n")
    service_conf = _example("service-acl.json5", tmp_path, port)
    admin_conf = _example("box-usrpwd.json5", tmp_path, port, "admin.json5",
                          **{'"box1"': '"admin"', "box1-secret": "admin-secret"})
    receipt = _stream_through_a_restart(tmp_path / "db.sqlite", service_conf, admin_conf,
                                        _example("box-usrpwd.json5", tmp_path, port))
    assert receipt["status"] == "stored" and receipt["chunks"] == 5
    assert _record_ids(tmp_path / "db.sqlite") == ["b1/streamed"] and _chunks(tmp_path / "db.sqlite") == 0


def test_streaming_under_mutual_tls_recovers_a_lost_chunk(tmp_path):
    _certificates(tmp_path)
    port = free_port()
    box = _example("box-mtls.json5", tmp_path, port)
    receipt = _stream_through_a_restart(tmp_path / "db.sqlite", _example("service-mtls.json5", tmp_path, port), box,
                                        box)
    assert receipt["status"] == "stored" and receipt["chunks"] == 5
    assert _record_ids(tmp_path / "db.sqlite") == ["b1/streamed"]

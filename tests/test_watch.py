"""`hysid watch` run after the estimate was published (the README's walk): the latest estimate first, then the
live ones, each once; what it waits for said on stderr; a structure not configured refused (issue 21, point 5)."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import threading
import time

import pytest

from hysid import Building

zenoh = pytest.importorskip("zenoh")
from service_helpers import ServiceProcess, config, estimates, make_record, wait_for  # noqa: E402

from hysid_service import cli as service_cli  # noqa: E402
from hysid_service.client import Client, ServiceError  # noqa: E402


class Watcher:
    """`hysid watch ...` in a subprocess, its stdout and stderr read as they come (never blocking the test)."""

    def __init__(self, endpoint: str, *args: str) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "hysid.cli", "watch", *args, "--connect", endpoint],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.out: list[str] = []
        self.err: list[str] = []
        self._readers = [threading.Thread(target=self._pump, args=(pipe, lines), daemon=True)
                         for pipe, lines in ((self.proc.stdout, self.out), (self.proc.stderr, self.err))]
        for t in self._readers:
            t.start()

    @staticmethod
    def _pump(pipe, lines: list[str]) -> None:
        for line in pipe:
            lines.append(line)

    def stdout(self) -> str:
        return "".join(self.out)

    def stderr(self) -> str:
        return "".join(self.err)

    def stop(self) -> None:
        """End it (by its pid) if it still runs, and reap it."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        for t in self._readers:
            t.join(timeout=5)


@pytest.fixture
def service(tmp_path):
    svc = ServiceProcess(tmp_path / "db.sqlite").start()
    yield svc
    log = svc.stop()
    assert svc.proc.returncode == 0, log


def hysid(endpoint: str, *args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hysid.cli", *args, "--connect", endpoint],
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.service
def test_watch_after_the_estimate_shows_it_and_waits_saying_so(service):
    early = late = None
    try:
        with Client(service.endpoint) as c:
            assert c.configure("w1", config(Building.paper()))["ok"]
            # nothing yet: watch says so on stderr, then prints the estimate when it is published
            early = Watcher(service.endpoint, "w1", "--count", "2")
            wait_for(lambda: "no estimate of w1 yet (no record pending): waiting for its first estimate" in
                     early.stderr(), timeout=20, describe=early.stderr)
            assert early.proc.poll() is None and early.stdout() == ""
            assert c.send("w1", make_record("r1", Building.paper(), seed=1, duration=2.0))["status"] == "stored"
            est = wait_for(lambda: estimates(c, "w1"), timeout=60)[-1]  # published
        line = f"estimate {est['id']} after record r1 "
        # the README's walk: watch --count 1 after the estimate was published prints it and exits at once
        t0 = time.monotonic()
        out = hysid(service.endpoint, "watch", "w1", "--count", "1")
        took = time.monotonic() - t0
        assert out.returncode == 0, out.stderr
        assert out.stdout.startswith(line) and out.stdout.count("estimate ") == 1, out.stdout
        assert re.search(r"^  k\[1\] +\d+ \+- \d", out.stdout, re.M), out.stdout  # value +- std per parameter
        assert "waiting" not in out.stderr, out.stderr
        assert took < 15, took  # the interpreter's start and two queries, no waiting
        # --count 2: the latest, then it says what it waits for
        late = Watcher(service.endpoint, "w1", "--count", "2")
        wait_for(lambda: f"waiting for the next estimate of w1 (latest: estimate {est['id']} of record r1; no "
                         "record pending)" in late.stderr(), timeout=20, describe=late.stderr)
        assert late.stdout().startswith(line) and late.stdout().count("estimate ") == 1, late.stdout()
        # the early watcher got the same estimate live, once, and waits for its second message
        wait_for(lambda: line in early.stdout(), timeout=10, describe=early.stdout)
        time.sleep(0.5)
        assert early.proc.poll() is None and early.stdout().count("estimate ") == 1, early.stdout()
        assert late.proc.poll() is None
    finally:
        for w in (early, late):
            if w is not None:
                w.stop()


@pytest.mark.service
def test_watch_of_a_structure_not_configured_is_refused(service):
    out = hysid(service.endpoint, "watch", "nobody", "--count", "1", "--timeout", "5")
    assert out.returncode == 2 and out.stdout == "", out
    assert out.stderr.strip().splitlines() == [
        f"hysid: error: structure 'nobody' is not configured on the service at {service.endpoint}: configure it "
        "first (hysid configure nobody)"], out.stderr
    out = hysid(service.endpoint, "watch", "no/such", "--count", "1")
    assert out.returncode == 2 and "'no/such' is not a structure name" in out.stderr, out.stderr
    out = hysid(service.endpoint, "watch", "w1", "--count", "0")
    assert out.returncode == 2 and "--count must be at least 1" in out.stderr, out.stderr


class RacingClient:
    """A stand-in for Client whose estimate query answers while the same estimate (and then a newer one, and a
    republished older one) arrives by the subscription: the race that watch dedupes by estimate id."""

    endpoint = "fake"

    def __init__(self, latest: dict, *published: tuple, pending: int = 0) -> None:
        self.latest, self.published, self.pending, self.callback = latest, published, pending, None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass

    def watch(self, structure, callback, kinds=("estimate", "alert")):
        self.callback = callback

        class Sub:
            def undeclare(self) -> None:
                pass
        return [Sub()]

    def request(self, key_expr, payload=None, timeout=None):
        if key_expr.endswith("/status"):
            return {"records": {"identified": 3, "pending": self.pending}, "latest_estimate": self.latest["id"]}
        for kind, p in self.published:  # published while the query is answered
            self.callback(kind, p)
        return self.latest


def estimate(eid: int, rid: str) -> dict:
    return {"id": eid, "record_ids": [rid], "records_folded": eid, "converged": True,
            "parameters": {"k[1]": 2e5}, "std": {"k[1]": 100.0}, "flags": {}}


def test_watch_shows_the_latest_once_when_it_also_arrives_by_the_subscription(monkeypatch, capsys):
    alert = {"parameter": "k[2]", "estimate_id": 4, "before": 1.0, "before_interval": [0.9, 1.1], "after": 0.5,
             "after_interval": [0.4, 0.6], "change": -0.5, "statistic": 9.0, "threshold": 5.0, "records": ["r4"]}
    modal = {"record_id": "r4", "delay": 0.14, "reason": None,
             "modal": {"modes": [{"frequency": 2.881, "damping": 0.021}], "notes": []}}
    fake = RacingClient(estimate(3, "r3"), ("estimate", estimate(3, "r3")), ("estimate", estimate(2, "r2")),
                        ("modal", modal), ("estimate", estimate(4, "r4")), ("estimate", estimate(4, "r4")),
                        ("alert", alert), ("alert", alert), ("estimate", estimate(5, "r5")))
    monkeypatch.setattr(service_cli, "_client", lambda args: fake)
    args = argparse.Namespace(structure="b1", count=4)
    assert service_cli.cmd_watch(args) == 0
    out, err = capsys.readouterr()
    heads = [line for line in out.splitlines() if not line.startswith("  ")]
    assert heads[0] == "estimate 3 after record r3 (3 records folded in): converged"
    # a record's modes are shown as they come, before its estimate, and do not count toward --count
    assert heads[1] == "modes of record r4 (0.14 s after it was stored): 2.88 Hz (2.1 %)"
    assert heads[2] == "estimate 4 after record r4 (4 records folded in): converged"
    assert heads[3].startswith("ALERT k[2]: 1 [0.9, 1.1] -> 0.5 [0.4, 0.6] (-50.00 %), CUSUM 9.00 > 5.00")
    assert heads[4].startswith("estimate 5 after record r5") and len(heads) == 5, out
    assert "waiting for the next estimate of b1 (latest: estimate 3 of record r3; no record pending) ..." in err


def test_watch_count_1_with_a_record_pending_says_the_estimate_is_the_one_before(monkeypatch, capsys):
    monkeypatch.setattr(service_cli, "_client", lambda args: RacingClient(estimate(3, "r3"), pending=1))
    assert service_cli.cmd_watch(argparse.Namespace(structure="b1", count=1)) == 0
    out, err = capsys.readouterr()
    assert out.startswith("estimate 3 after record r3 ") and out.count("estimate ") == 1, out
    assert err == "(b1 has 1 record pending: estimate 3 is the one before; --count 2 waits for the next)\n"


def test_a_service_error_in_watch_exits_2_with_one_line(monkeypatch, capsys):
    class Refusing(RacingClient):
        def request(self, key_expr, payload=None, timeout=None):
            raise ServiceError("no reply on hysid/b1/status from fake within 10 s", "no_reply")
    monkeypatch.setattr(service_cli, "_client", lambda args: Refusing(estimate(1, "r1")))
    run = service_cli._client_command(service_cli.cmd_watch)
    assert run(argparse.Namespace(structure="b1", count=1)) == 2
    assert capsys.readouterr().err == "hysid: error: no reply on hysid/b1/status from fake within 10 s\n"


def test_watch_names_the_status_of_a_best_fit_not_converged(capsys):
    """A best fit (model error) is a converged fit whose std is conditional on the model: watch says which, not
    converged=True (a reviewer read a Painter Street best fit as converged)."""
    service_cli._show("estimate", dict(estimate(6, "e1"), records_folded=1, status_name="best_fit"))
    head = capsys.readouterr().out.splitlines()[0]
    assert head == "estimate 6 after record e1 (1 record folded in): best fit (model error: its std is conditional " \
                   "on the model)"

"""Shared fixtures: a private FMU cache, the FMUs of both FMI versions, the 4 s El Centro record."""

from __future__ import annotations

import fcntl
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


#: every process this test session starts inherits this marker, so that the end of the session can
#: tell its own leftovers from the processes of anyone else on the machine
MARKER = "HYSID_TEST_SESSION"


def pytest_configure(config):
    # build into a private cache so that the tests exercise the build, not a stale copy
    if "HYSID_CACHE" not in os.environ:
        import tempfile
        os.environ["HYSID_CACHE"] = tempfile.mkdtemp(prefix="hysid-test-cache-")
    os.environ[MARKER] = f"{os.getpid()}-{time.time_ns()}"


def leftover_processes() -> dict[int, str]:
    """pid -> command line of every live process that carries this session's marker, but this one."""
    tag = f"{MARKER}={os.environ.get(MARKER)}".encode()
    # this process's own multiprocessing resource tracker lives as long as it does, and then ends
    from multiprocessing import resource_tracker
    own = {os.getpid(), getattr(resource_tracker._resource_tracker, "_pid", None)}
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) in own:
            continue
        try:
            if tag in (entry / "environ").read_bytes().split(b"\0"):
                found[int(entry.name)] = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:  # gone meanwhile, or not ours to read
            continue
    return found


def pytest_sessionfinish(session, exitstatus):
    """Fail the session if a test left a process behind (a service, a worker, a pool): none may
    outlive the test that started it. The leftovers are ended here, by pid."""
    if not Path("/proc").is_dir() or MARKER not in os.environ:
        return
    end = time.monotonic() + 10.0  # processes being shut down get a moment
    left = leftover_processes()
    while left and time.monotonic() < end:
        time.sleep(0.2)
        left = leftover_processes()
    if left:
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        lines = "\n".join(f"  {pid}: {cmd}" for pid, cmd in sorted(left.items()))
        session.config.get_terminal_writer().line(f"\nprocesses left behind by the tests (now killed):\n{lines}",
                                                  red=True)
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


@pytest.fixture(autouse=True)
def _alone_when_soaking(request):
    """Under pytest-xdist's workers, a `soak` test (a service's memory and latency under its own load) runs while no
    other test does: it holds a lock file in the session's FMU cache (shared by the workers) exclusively, every other
    test holds it shared. Beside another worker's fits its service's memory grew 55 MB through a run that stays
    within 40 MB alone."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        yield
        return
    folder = Path(os.environ["HYSID_CACHE"])
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "pytest-soak.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX if request.node.get_closest_marker("soak") else fcntl.LOCK_SH)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


#: the markers of tests that need infrastructure .ci/run installs: in CI such a test may not skip
INFRASTRUCTURE = ("service", "postgres", "wine", "browser")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Under CI a test of some infrastructure that skips fails instead, with the skip's reason: CI installs
    all of it (.ci/run), so a skip there would hide a missing install step."""
    outcome = yield
    report = outcome.get_result()
    marks = [m for m in INFRASTRUCTURE if item.get_closest_marker(m)]
    if os.environ.get("CI") and report.skipped and marks and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = f"CI installs the infrastructure of {', '.join(marks)}, yet the test skipped: {reason}"


@pytest.fixture(scope="session")
def postgres_server():
    """A PostgreSQL server for the session (tests/pg_server.py); skips naming what is missing."""
    from pg_server import MISSING, PostgresServer, binaries
    if binaries() is None:
        pytest.skip(MISSING)
    server = PostgresServer().start()
    yield server
    server.close()


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def store_url(request, tmp_path) -> str:
    """A fresh store of each backend: a SQLite file, or a new database on the session's PostgreSQL server."""
    if request.param == "sqlite":
        return str(tmp_path / "db.sqlite")
    return request.getfixturevalue("postgres_server").database()


@pytest.fixture(scope="session")
def record():
    from hysid import el_centro
    return el_centro(4.0)


@pytest.fixture(scope="session")
def fmus(tmp_path_factory) -> dict[int, Path]:
    """The paper building's FMU for FMI 2 and FMI 3."""
    from hysid.fmubuild import build_fmu
    d = tmp_path_factory.mktemp("fmus")
    return {v: build_fmu(fmi=v, out=d / f"IsolatedShearBuilding_fmi{v}.fmu") for v in (2, 3)}


@pytest.fixture(scope="session")
def sim():
    from hysid import Simulator
    with Simulator(5) as s:
        yield s


def as_params(building) -> dict[str, np.ndarray]:
    """The building as the reference model's parameter dict."""
    return {k: np.asarray(v, float) for k, v in building.to_dict().items()}

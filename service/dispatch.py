"""Worker processes with a wall-clock budget per job (ended and replaced when they overrun or die), and
the heartbeat that keeps the leases of the structures an instance is folding."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from multiprocessing.connection import Connection

from hysid_service.jobs import Job, JobResult, ModalJob
from hysid_service.store import Claim, Store, StoreError
from hysid_service.worker import READY

log = logging.getLogger("hysid.service")


class JobFailed(RuntimeError):
    """A job that ended without an estimate; the message is the record's reason."""


class WorkerProcess:
    """One worker (`python -m hysid_service.worker`, or the modal worker's module) and its two pipes."""

    def __init__(self, module: str = "hysid_service.worker") -> None:
        job_r, job_w = os.pipe()
        res_r, res_w = os.pipe()
        # started from the thread that owns it (a dispatch slot, the modal thread): PR_SET_PDEATHSIG follows it
        self.proc = subprocess.Popen([sys.executable, "-m", module, str(os.getpid()), str(job_r), str(res_w)],
                                     pass_fds=(job_r, res_w), stdin=subprocess.DEVNULL)
        os.close(job_r)
        os.close(res_w)
        self.jobs, self.results = Connection(job_w, readable=False), Connection(res_r, writable=False)

    def wait_ready(self, timeout: float, niceness: int = 0) -> bool:
        """Wait up to `timeout` s for the worker's imports to end (before its first job); then, with `niceness` > 0,
        lower its CPU priority (the modal worker's: it takes what the identification and ingest leave, its imports
        having run at full speed)."""
        try:
            ready = self.results.poll(timeout) and self.results.recv() == READY
        except (EOFError, OSError):
            return False
        if ready and niceness:
            try:
                os.setpriority(os.PRIO_PROCESS, self.proc.pid, niceness)
            except OSError as exc:  # not allowed here: it runs at the service's priority
                log.warning("worker %d keeps the service's priority: %s", self.proc.pid, exc)
        return ready

    def run(self, job: Job | ModalJob, budget: float, cancel: threading.Event) -> JobResult | tuple | None:
        """Send a job and wait for its result: JobFailed with the reason when the worker dies or the budget
        runs out (the worker is then ended); None when `cancel` is set first (the worker is ended too: its
        job is no longer this instance's)."""
        try:
            self.jobs.send(job)
        except OSError:
            raise self._crashed() from None
        end = time.monotonic() + budget
        while True:
            if cancel.is_set():
                self.kill()
                return None
            left = end - time.monotonic()
            if left <= 0:
                self.kill()
                raise JobFailed(f"identification cancelled at its wall-clock budget (limit job_timeout = "
                                f"{budget:g} s); the worker was ended and replaced")
            try:
                if not self.results.poll(min(left, 0.2)):
                    continue
                result = self.results.recv()
            except (EOFError, OSError):
                raise self._crashed() from None
            if result != READY:
                return result

    def _crashed(self) -> JobFailed:
        """The failure of a job whose worker died: its exit status, once it is reaped."""
        return JobFailed(f"the identification worker crashed (exit status {self.proc.wait()}); it was replaced")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self) -> None:
        """End the worker now (SIGKILL: a job in C code would not see a gentler signal) and reap it."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()
        for conn in (self.jobs, self.results):
            try:
                conn.close()
            except OSError:
                pass


class Heartbeat:
    """Renews the leases of the claims this instance holds every lease/3 s; a claim whose renewal fails
    (taken by another instance after this one was paused, or its config changed) has its `lost` event set."""

    def __init__(self, store: Store, lease: float) -> None:
        self.store, self.lease = store, lease
        self._held: dict[int, tuple[Claim, threading.Event]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="hysid-heartbeat", daemon=True)
        self.longest_gap = 0.0  # the longest time between two renewals while claims were held: what a lease must cover

    def start(self) -> None:
        self._thread.start()

    def hold(self, claim: Claim) -> threading.Event:
        """Keep renewing this claim's lease until release(); the event is set if it is lost."""
        lost = threading.Event()
        with self._lock:
            self._held[id(claim)] = (claim, lost)
        return lost

    def release(self, claim: Claim) -> None:
        with self._lock:
            self._held.pop(id(claim), None)

    def cancel_all(self) -> None:
        """Set every held claim's event: the service is stopping, its jobs are abandoned."""
        with self._lock:
            for _, event in self._held.values():
                event.set()

    def _loop(self) -> None:
        last = None
        while not self._stop.wait(self.lease / 3):
            with self._lock:
                held = list(self._held.values())
            if not held:
                last = None
                continue
            try:
                lost = {id(c) for c in self.store.heartbeat([c for c, _ in held], self.lease)}
            except StoreError as exc:  # the database is away: the leases run on; a successor may take them
                log.warning("heartbeat: %s", exc)
                continue
            now = time.monotonic()
            if last is not None:
                self.longest_gap = max(self.longest_gap, now - last)
            last = now
            for claim, event in held:
                if id(claim) in lost:
                    log.warning("lease of %s (epoch %d) lost: its record is no longer this instance's",
                                claim.structure, claim.epoch)
                    event.set()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        log.info("heartbeat: the longest time between two lease renewals was %.2f s (lease %g s)", self.longest_gap,
                 self.lease)

"""Dispatch: one queue per structure applied strictly in arrival order, worker processes with a
wall-clock budget per job, a worker ended and replaced when it overruns or dies."""

from __future__ import annotations

import collections
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection

log = logging.getLogger("hysid.service")


class Scheduler:
    """Records waiting per structure, in arrival order, and the structures ready to run.

    A structure is ready when it has a waiting record and none running: at most one record of a
    structure is in flight, so each is identified with what the previous one left, and a worker
    never waits behind another structure's record while any other structure has work.
    """

    def __init__(self) -> None:
        self._waiting: dict[str, collections.deque[str]] = {}
        self._ready: collections.deque[str] = collections.deque()
        self._running: dict[str, str] = {}
        self._cond = threading.Condition()
        self._size = 0

    def put(self, structure: str, record_id: str) -> None:
        """Queue a record behind the structure's earlier ones."""
        with self._cond:
            q = self._waiting.setdefault(structure, collections.deque())
            q.append(record_id)
            self._size += 1
            if structure not in self._running and len(q) == 1:
                self._ready.append(structure)
                self._cond.notify()

    def take(self, timeout: float) -> tuple[str, str] | None:
        """The next (structure, record_id) to run, or None after `timeout` s with nothing ready."""
        with self._cond:
            if not self._ready and not self._cond.wait_for(lambda: self._ready, timeout):
                return None
            s = self._ready.popleft()
            rid = self._waiting[s].popleft()
            if not self._waiting[s]:
                del self._waiting[s]
            self._size -= 1
            self._running[s] = rid
            return s, rid

    def done(self, structure: str) -> None:
        """The structure's running record is finished (identified, failed or abandoned)."""
        with self._cond:
            self._running.pop(structure, None)
            if structure in self._waiting:
                self._ready.append(structure)
                self._cond.notify()

    def size(self) -> int:
        """Records waiting (not running)."""
        with self._cond:
            return self._size

    def running(self, structure: str) -> str | None:
        with self._cond:
            return self._running.get(structure)


class JobFailed(RuntimeError):
    """A job that ended without an estimate; the message is the record's reason."""


class WorkerProcess:
    """One identification worker (`python -m hysid_service.worker`) and its two pipes."""

    def __init__(self) -> None:
        job_r, job_w = os.pipe()
        res_r, res_w = os.pipe()
        # started from the dispatch thread that owns it: PR_SET_PDEATHSIG follows that thread
        self.proc = subprocess.Popen([sys.executable, "-m", "hysid_service.worker", str(os.getpid()), str(job_r),
                                      str(res_w)], pass_fds=(job_r, res_w), stdin=subprocess.DEVNULL)
        os.close(job_r)
        os.close(res_w)
        self.jobs, self.results = Connection(job_w, readable=False), Connection(res_r, writable=False)

    def run(self, job: tuple, budget: float, stop: threading.Event) -> dict | None:
        """Send a job and wait for its estimate: JobFailed with the reason when the job fails, the worker
        dies, or the budget runs out (the worker is then ended); None when `stop` is set first."""
        try:
            self.jobs.send(job)
        except OSError:
            raise self._crashed() from None
        end = time.monotonic() + budget
        while True:
            if stop.is_set():
                return None
            left = end - time.monotonic()
            if left <= 0:
                self.kill()
                raise JobFailed(f"identification cancelled at its wall-clock budget (limit job_timeout = "
                                f"{budget:g} s); the worker was ended and replaced")
            try:
                if not self.results.poll(min(left, 0.2)):
                    continue
                kind, value = self.results.recv()
            except (EOFError, OSError):
                raise self._crashed() from None
            if kind == "ready":  # the worker's imports are done; its job follows
                continue
            if kind == "ok":
                return value
            raise JobFailed(value)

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


class Dispatcher:
    """`workers` threads, each with its worker process, taking records from the scheduler.

    `load(structure, record_id)` returns the job (config, record, state) or None to skip it;
    `finished(structure, record_id, estimate, error)` is called with the estimate or the reason.
    A job abandoned by close() reports nothing: its record stays pending for the next start.
    """

    def __init__(self, scheduler: Scheduler, workers: int, budget: float,
                 load: Callable[[str, str], tuple | None],
                 finished: Callable[[str, str, dict | None, str | None], None]) -> None:
        self.scheduler, self.budget = scheduler, budget
        self.load, self.finished = load, finished
        self.stop = threading.Event()
        self.workers: list[WorkerProcess | None] = [None] * max(1, workers)
        self._threads = [threading.Thread(target=self._loop, args=(i,), name=f"hysid-dispatch-{i}", daemon=True)
                         for i in range(len(self.workers))]

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def _worker(self, i: int) -> WorkerProcess:
        w = self.workers[i]
        if w is None or not w.alive():
            if w is not None:
                w.kill()
            w = self.workers[i] = WorkerProcess()
        return w

    def _loop(self, i: int) -> None:
        try:
            self._worker(i)  # started ahead of the first job: its imports take a second
            while not self.stop.is_set():
                item = self.scheduler.take(timeout=0.2)
                if item is None:
                    continue
                s, rid = item
                try:
                    self._run(i, s, rid)
                finally:
                    self.scheduler.done(s)
                if not self.stop.is_set():
                    self._worker(i)  # a worker ended or crashed is replaced now, ready for the next job
        finally:
            w = self.workers[i]
            if w is not None:
                w.kill()

    def _run(self, i: int, s: str, rid: str) -> None:
        try:
            job = self.load(s, rid)
        except Exception as exc:  # the record cannot be made a job (e.g. refused by today's limits)
            self.finished(s, rid, None, str(exc))
            return
        if job is None:
            return
        try:
            est = self._worker(i).run(job, self.budget, self.stop)
        except JobFailed as exc:
            self.finished(s, rid, None, str(exc))
            return
        if est is not None:  # None: abandoned at shutdown, the record stays pending
            self.finished(s, rid, est, None)

    def close(self, timeout: float = 3.0) -> None:
        """Abandon running jobs and end every worker."""
        self.stop.set()
        for t in self._threads:
            t.join(timeout)
        for w in self.workers:
            if w is not None:
                w.kill()

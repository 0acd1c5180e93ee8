"""Each record's linear modal estimate (hysid.modal), published on hysid/<s>/modal within a second of its arrival,
before its nonlinear fit: ingest hands the record just committed to a bounded queue and answers at once; one thread
takes the records in turn to a worker process of low CPU priority (hysid_service.jobs.record_modal), started at the
first record (until its imports are done, a second or two, the thread makes them itself) and publishes what it
finds. When the queue is full the record's publication is dropped (logged, counted): its estimate carries the same
modal estimate later (hysid_service.jobs).

A process, not the thread itself: measured with 1000 structures each sent one record by 4 boxes at once (2 cores,
one identification worker), the modal work in the service's own process took the ingest threads' share of its
interpreter: 69-75 acknowledgements/s against 128-130/s without modal estimates; in the worker of low priority
120-125/s (docs/service.md)."""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable

from hysid_service.dispatch import WorkerProcess
from hysid_service.jobs import ModalJob, record_modal
from hysid_service.payloads import Record
from hysid_service.schema import key

log = logging.getLogger("hysid.service")

#: drops are logged at most once in this many seconds, with how many there were: a burst logs a few lines
DROP_LOG_EVERY = 1.0
#: the modal worker's niceness: under load it takes the cores the identification and ingest leave
NICENESS = 10
#: the modal worker's module (its own name beside the identification workers')
WORKER = "hysid_service.modal_worker"
#: seconds one record's modal estimate may take in the worker (about 4 s for 990 s of 5 channels)
BUDGET = 60.0
#: seconds a record's estimate waits, at most, for its modal estimate in the making (0.03-0.2 s for 4-30 s records)
SETTLE = 1.0
#: the latest records' modal estimates kept for their jobs, which then do not make them again (a third of the
#: service's CPU was the modal estimate made twice per record: docs/performance.md)
FOUND_KEPT = 256


class ModalPublisher:
    """The bounded queue of committed records whose modal estimate is to be published, its thread and worker."""

    def __init__(self, put: Callable[[str, dict], None], size: int,
                 compute: Callable[[Record], tuple[dict | None, str | None]] | None = None) -> None:
        """`put(key, payload)` publishes (the service's Publisher.put); `size`: Limits.modal_queue, records waiting
        over every structure (one costs about 0.03 s of CPU for 4 s of 5 channels, 0.14 s for 30 s: a full queue
        of the default 16 is about a second's work); `compute`: make the modal estimates in this process with it,
        no worker (tests)."""
        self.put, self.size, self.compute = put, size, compute
        self._queue: queue.Queue = queue.Queue(max(size, 1))
        self._stop = threading.Event()
        self._lock = threading.Condition()  # the counts, and the record whose modal estimate is being made
        self._making: tuple[str, str] | None = None
        self.counts = {"published": 0, "dropped": 0, "failed": 0}
        self._found: OrderedDict[tuple[str, str], tuple[dict | None, str | None]] = OrderedDict()
        self._unlogged, self._logged = 0, -DROP_LOG_EVERY
        self._thread = threading.Thread(target=self._run, name="hysid-modal", daemon=True) if size > 0 else None

    def start(self) -> None:
        """Start the thread, which starts its worker (none with a queue of size 0: modal estimates are then off)."""
        if self._thread is not None:
            self._thread.start()

    def submit(self, structure: str, record: Record) -> None:
        """Queue a record just committed, never waiting: dropped (logged, counted) when the queue is full."""
        if self._thread is None:
            return
        try:
            self._queue.put_nowait((structure, record, time.monotonic()))
        except queue.Full:
            with self._lock:
                self.counts["dropped"] += 1
                self._unlogged += 1
            self._log_drops()

    def settle(self, structure: str, record_id: str, timeout: float = SETTLE) -> None:
        """Wait, at most `timeout` s, while this record's modal estimate is being made, so that it is published before
        the record's estimate (only the one in the making is waited for: a record still queued behind others is
        not, so that a burst never holds the identification)."""
        with self._lock:
            self._lock.wait_for(lambda: self._making != (structure, record_id), timeout)

    def made(self, structure: str, record_id: str, modal: dict) -> None:
        """A record's modal estimate that its identification job made (the publisher had not reached it: under load
        its low-priority worker falls behind): published from here when its turn comes, not made a second time."""
        with self._lock:
            self._found.setdefault((structure, record_id), (modal, None))
            while len(self._found) > FOUND_KEPT:
                self._found.popitem(last=False)

    def known(self, structure: str, record_id: str) -> tuple[dict | None, str | None] | None:
        """The record's modal estimate and the reason there is none, as published, or None when it was not made here
        (dropped from a full queue, still queued, failed, or made by another instance)."""
        with self._lock:
            return self._found.get((structure, record_id))

    def status(self) -> dict:
        """What the status reply says of this instance's modal publications."""
        with self._lock:
            return dict(self.counts, waiting=self._queue.qsize(), limit=self.size)

    def _log_drops(self, now: bool = False) -> None:
        """One line for the drops since the last (at most once in DROP_LOG_EVERY s unless `now`)."""
        with self._lock:
            if not self._unlogged or (not now and time.monotonic() - self._logged < DROP_LOG_EVERY):
                return
            count, self._unlogged, self._logged = self._unlogged, 0, time.monotonic()
            total = self.counts["dropped"]
        log.warning("%d modal estimate(s) not published: the queue was full (limit modal_queue = %d); %d dropped in "
                    "all (each record's estimate still carries its modal estimate)", count, self.size, total)

    def _run(self) -> None:
        # the worker is this thread's (PR_SET_PDEATHSIG follows the thread that starts it), started at the first
        # record (a service that gets none, or not yet, pays nothing for its imports); until they are done (a second
        # or two) the records' modal estimates are made here
        worker = None
        ready = False
        try:
            while not self._stop.is_set():
                try:
                    item = self._queue.get(timeout=0.5)
                except queue.Empty:
                    self._log_drops(now=True)  # the burst is over: its last drops are said
                    continue
                if item is None:  # close()
                    break
                structure, record, queued = item
                with self._lock:
                    self._making = (structure, record.record_id)
                    done = self._found.get((structure, record.record_id))
                try:
                    if done is not None:  # its job made it already (made): published from here, not made again
                        found = done
                    else:
                        if worker is None and not self.compute:
                            worker = WorkerProcess(WORKER)
                        elif worker is not None and not worker.alive():  # ended by a crash or its budget: replaced
                            worker.kill()
                            worker, ready = WorkerProcess(WORKER), False
                        # its imports at full priority, its work then at low priority
                        ready = ready or (worker is not None and worker.wait_ready(0, NICENESS))
                        found = worker.run(ModalJob(record), BUDGET, self._stop) if ready else \
                            (self.compute or record_modal)(record)
                except Exception as exc:  # a worker that dies or overruns (JobFailed), or a bug: the thread goes on
                    log.warning("modal estimate of %s/%s failed: %s", structure, record.record_id, exc)
                    found = exc
                if found is None:  # the service is stopping
                    break
                failed = isinstance(found, Exception)
                if not failed:
                    modal, reason = found
                    self.put(key(structure, "modal"), {"structure": structure, "record_id": record.record_id,
                                                       "modal": modal, "reason": reason,
                                                       "delay": time.monotonic() - queued})
                with self._lock:
                    self.counts["failed" if failed else "published"] += 1
                    if not failed:
                        self._found[(structure, record.record_id)] = found
                        while len(self._found) > FOUND_KEPT:
                            self._found.popitem(last=False)
                    self._making = None
                    self._lock.notify_all()
        finally:
            with self._lock:
                self._making = None
                self._lock.notify_all()
            if worker is not None:
                worker.kill()

    def close(self, timeout: float = 2.0) -> None:
        """Stop the thread and its worker (records still queued are not published: their estimates carry their
        modes)."""
        self._stop.set()
        try:
            self._queue.put_nowait(None)  # wakes the thread waiting for a record (a full queue: it is at work)
        except queue.Full:
            pass
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(timeout)

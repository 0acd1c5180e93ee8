"""`hysid serve`: the zenoh identification service, one of any number of identical instances of a store.

zenoh callbacks only validate, store and answer (handlers, streams); a record's way from ingest to the
published estimate is hysid_service.pipeline; identification runs in worker processes (dispatch, jobs).
Every instance declares its queryables complete, so that exactly one answers each query.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
import uuid
from pathlib import Path

import zenoh
import zenoh.ext

from hysid_service.configs import Configs
from hysid_service.db import redacted
from hysid_service.exports import Exports
from hysid_service.handlers import Handlers
from hysid_service.ownership import join
from hysid_service.pipeline import Pipeline, Publisher
from hysid_service.schema import ALIVE, DEFAULT_LISTEN, PREFIX, STRUCTURES, Limits, key, zenoh_config
from hysid_service.store import LEASE, open_store
from hysid_service.streams import Streams

log = logging.getLogger("hysid.service")


class Service:
    """The identification service over one zenoh session and one store; a context manager (entering opens
    the session and starts the workers, leaving ends them)."""

    def __init__(self, db: str | Path, conf: zenoh.Config, workers: int = 1, queue_size: int = 64,
                 limits: Limits | None = None, gap_timeout: float = 10.0, lease: float = LEASE):
        self.store = open_store(db, lease)
        self.limits = limits or Limits()
        self.conf = conf
        self.instance = uuid.uuid4().hex[:12]
        self.configs = Configs(self.store, self.limits)
        self.publisher = Publisher()
        self.pipeline = Pipeline(self.store, self.configs, self.limits, self.publisher, self.instance, workers,
                                 queue_size, lease)
        self.streams = Streams(self.store, self.configs, self.limits, self.pipeline, self.publisher, gap_timeout)
        self.exports = Exports()
        self.handlers = Handlers(self)
        self.stop = threading.Event()
        self.session: zenoh.Session | None = None
        self._declared: list = []
        self._streams: dict[str, object] = {}  # structure -> its stream subscriber
        self._lock = threading.Lock()
        self._janitor: threading.Thread | None = None

    # ---------------------------------------------------------------- lifecycle
    def __enter__(self) -> Service:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> None:
        """Open the session, check the network's store, declare every key, start the workers."""
        self.session = s = zenoh.open(self.conf)
        try:
            self._declared += join(s, self.store.id, self.instance)
        except BaseException:
            s.close()
            self.session = None
            self.store.close()
            raise
        self.publisher.session = s
        for suffix, callback in self.handlers.table().items():
            self._declared.append(s.declare_queryable(key("*", suffix), callback, complete=True))
        self._declared.append(s.declare_queryable(STRUCTURES, self.handlers.guard(self.handlers.structures),
                                                  complete=True))
        self.subscribe_streams()
        self.pipeline.start()
        self._janitor = threading.Thread(target=self._janitor_loop, name="hysid-janitor", daemon=True)
        self._janitor.start()
        self._declared.append(s.liveliness().declare_token(f"{ALIVE}/{self.instance}"))  # last: we are up
        log.info("hysid service %s up: store %s, %d structures, %d records waiting", self.instance, self.store.id,
                 len(self._streams), self.store.backlog())

    def close(self) -> None:
        """End the workers (a running job is abandoned: its record waits for the next claim), then undeclare
        everything and close the session and the store."""
        self.stop.set()
        self.pipeline.close()
        if self._janitor is not None:
            self._janitor.join(timeout=5)
        self.exports.close()
        self.publisher.session = None
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except Exception:  # already gone with the session: nothing to release
                pass
        self._declared.clear()
        self.handlers.close()  # no query comes now: the ingests under way finish before the store closes
        if self.session is not None:
            self.session.close()
            self.session = None
        self.store.close()

    def _janitor_loop(self) -> None:
        """Every second: complete or end streamed records, subscribe to structures registered elsewhere."""
        while not self.stop.wait(1.0):
            try:
                self.streams.sweep()
                self.subscribe_streams()
            except Exception:  # the janitor must go on; the log says what went wrong
                log.exception("janitor")

    def subscribe_streams(self) -> None:
        """Subscribe to the streams of every structure of the store not yet subscribed to."""
        for name in self.store.structures():
            self.subscribe_stream(name)

    def subscribe_stream(self, structure: str) -> None:
        """Declare the advanced subscriber of hysid/<structure>/stream/** (once): one per structure, so
        that an access control rule can let a box see only its own structure's subscription."""
        with self._lock:
            if structure in self._streams or self.session is None or self.stop.is_set():
                return
            sub = zenoh.ext.declare_advanced_subscriber(
                self.session, key(structure, "stream", "**"),
                lambda sample: self.streams.on_chunk(sample.key_expr, sample.payload.to_bytes()),
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
                recovery=zenoh.ext.RecoveryConfig(heartbeat=True), subscriber_detection=True)
            self._streams[structure] = sub
            self._declared.append(sub.sample_miss_listener(self._on_miss))
            self._declared.append(sub)

    def _on_miss(self, miss) -> None:
        log.warning("missed %d chunks from %s (recovery from the publisher's cache follows)", miss.nb, miss.source)


def serve(db: str, listen: str | None, config_file: str | None, workers: int, queue_size: int,
          limits: Limits | None = None, gap_timeout: float = 10.0, lease: float = LEASE) -> int:
    """Run until SIGINT or SIGTERM; exits within a few seconds of either, even while a job runs."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    zenoh.init_log_from_env_or("error")  # RUST_LOG shows zenoh's own log (e.g. access control decisions)
    conf = zenoh_config(config_file, listen=[listen] if listen else ([DEFAULT_LISTEN] if not config_file else None),
                        mode=None if config_file else "peer")
    # a flag, not an Event: the handler runs on the main thread between two bytecodes, possibly inside
    # Event.wait while it holds the Event's lock, and Event.set would then wait for that lock forever (seen:
    # an instance that never ended on SIGTERM at the end of a burst)
    signalled: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: signalled.append(signum))
    with Service(db, conf, workers=workers, queue_size=queue_size, limits=limits, gap_timeout=gap_timeout,
                 lease=lease) as service:
        print(f"hysid service {service.instance} serving {PREFIX}/** (db {redacted(db)}, store {service.store.id})",
              flush=True)
        # a timed sleep: a signal that lands on one of zenoh's threads only sets a flag, which the main
        # thread acts on when it next runs Python code; an untimed wait would never return
        while not signalled:
            time.sleep(0.2)
    return 0

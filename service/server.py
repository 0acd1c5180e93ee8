"""`hysid serve`: the zenoh identification service.

zenoh callbacks only validate, store and enqueue (handlers, admission, streams); identification runs
in worker processes, one structure's records at a time in arrival order (dispatch); estimates are
committed, then published, alerted and served (alerts, exports); nothing acknowledged is lost.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import uuid
from pathlib import Path

import zenoh
import zenoh.ext

from hysid_service.admission import Admission
from hysid_service.alerts import alert_payloads
from hysid_service.dispatch import Dispatcher, Scheduler
from hysid_service.exports import Exports
from hysid_service.handlers import JSON, Handlers
from hysid_service.ownership import claim
from hysid_service.payloads import Config, parse_config, parse_record
from hysid_service.schema import ALIVE, DEFAULT_LISTEN, PREFIX, STRUCTURES, Limits, dumps, key, zenoh_config
from hysid_service.store import Store, StoreError
from hysid_service.streams import Streams

log = logging.getLogger("hysid.service")


class Service:
    """The identification service over one zenoh session and one database; a context manager
    (entering opens the session and starts the workers, leaving ends them)."""

    def __init__(self, db: str | Path, conf: zenoh.Config, workers: int = 1, queue_size: int = 64,
                 limits: Limits | None = None, structures: list[str] | None = None, gap_timeout: float = 10.0):
        self.store = Store(db)
        self.limits = limits or Limits()
        self.conf = conf
        self.only = structures
        self.instance = uuid.uuid4().hex[:12]
        self.configs: dict[str, Config] = {}
        for name in self.store.structures():
            if structures is None or name in structures:
                self.configs[name] = parse_config(self.store.config(name), self.limits)
        self.config_lock = threading.Lock()
        self.last_error: dict[str, str] = {}
        self.scheduler = Scheduler()
        self.admission = Admission(self.store, self.scheduler, self.limits, queue_size)
        self.streams = Streams(self.store, self.configs, self.limits, self.admission, self.publish, gap_timeout)
        self.dispatcher = Dispatcher(self.scheduler, workers, self.limits.job_timeout, self._job, self._finished)
        self.exports = Exports()
        self.handlers = Handlers(self)
        self.stop = threading.Event()
        self.session: zenoh.Session | None = None
        self._declared: list = []
        self._streams: dict[str, object] = {}  # structure -> its stream subscriber
        self._janitor: threading.Thread | None = None

    # ---------------------------------------------------------------- lifecycle
    def __enter__(self) -> Service:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> None:
        """Open the session, claim the structures, declare every key, queue what is pending, start workers."""
        self.session = s = zenoh.open(self.conf)
        try:
            self._declared += claim(s, self.only, self.instance)
        except BaseException:
            s.close()
            self.session = None
            self.store.close()
            raise
        for name in self.only or ["*"]:
            for suffix, callback in self.handlers.table().items():
                self._declared.append(s.declare_queryable(key(name, suffix), callback))
        self._declared.append(s.declare_queryable(STRUCTURES, self.handlers.guard(self.handlers.structures)))
        for name in self.only or sorted(self.configs):
            self.subscribe_stream(name)
        for st, rid in self.store.pending(self.only):
            self.scheduler.put(st, rid)
        self.dispatcher.start()
        self._janitor = threading.Thread(target=self.streams.janitor, args=(self.stop,), name="hysid-janitor",
                                         daemon=True)
        self._janitor.start()
        self._declared.append(s.liveliness().declare_token(f"{ALIVE}/{self.instance}"))  # last: we are up
        log.info("hysid service %s up: %d structures, %d pending records", self.instance, len(self.configs),
                 self.scheduler.size())

    def close(self) -> None:
        """End the workers (a running job is abandoned: its record stays pending), then undeclare
        everything and close the session and the database."""
        self.stop.set()
        self.dispatcher.close()
        if self._janitor is not None:
            self._janitor.join(timeout=5)
        self.exports.close()
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except Exception:  # already gone with the session: nothing to release
                pass
        self._declared.clear()
        if self.session is not None:
            self.session.close()
            self.session = None
        self.store.close()

    def subscribe_stream(self, structure: str) -> None:
        """Declare the advanced subscriber of hysid/<structure>/stream/** (once): one per structure, so
        that an access control rule can let a box see only its own structure's subscription."""
        with self.config_lock:
            if structure in self._streams or self.session is None:
                return
            sub = zenoh.ext.declare_advanced_subscriber(
                self.session, key(structure, "stream", "**"),
                lambda sample: self.streams.on_chunk(sample.key_expr, sample.payload.to_bytes()),
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
                recovery=zenoh.ext.RecoveryConfig(heartbeat=True), subscriber_detection=True)
            self._streams[structure] = sub
            self._declared.append(sub.sample_miss_listener(self._on_miss))
            self._declared.append(sub)

    # ---------------------------------------------------------------- publications
    def publish(self, key_expr: str, payload: dict) -> None:
        """Put a JSON payload; a publication that fails is logged, never raised (what it reports is
        already committed)."""
        session = self.session
        if session is None:
            return
        try:
            session.put(key_expr, dumps(payload), encoding=JSON, congestion_control=zenoh.CongestionControl.BLOCK)
        except Exception as exc:
            log.warning("publication on %s failed: %s", key_expr, exc)

    def _on_miss(self, miss) -> None:
        log.warning("missed %d chunks from %s (recovery from the publisher's cache follows)", miss.nb, miss.source)

    # ---------------------------------------------------------------- jobs (dispatch threads)
    def _job(self, s: str, rid: str) -> tuple | None:
        """(config, record, state) of a queued record; state is the structure's posterior and the records of
        its current block (fitted again with this one), and the latest estimate's id."""
        data, cfg = self.store.record(s, rid), self.configs.get(s)
        if data is None or cfg is None:
            return None
        posterior = self.store.posterior(s)
        earlier = []
        for other in (posterior or {}).get("block", []):
            stored = self.store.record(s, other)
            if stored is None:
                raise RuntimeError(f"record {other} of the posterior's block is not in the database")
            earlier.append(parse_record(stored, cfg, self.limits, validated=True))
        latest = self.store.latest_estimate(s)
        state = {"posterior": posterior, "earlier": earlier, "estimate": latest["id"] if latest else None}
        return cfg, parse_record(data, cfg, self.limits, validated=True), state

    def _finished(self, s: str, rid: str, est: dict | None, error: str | None) -> None:
        """Commit an estimate (the record is then identified, whatever follows), or fail the record."""
        if est is not None and not all(math.isfinite(v) for v in est["parameters"].values()):
            est, error = None, "identification returned non-finite values; rejected"
        if est is None:
            log.warning("identification of %s/%s failed: %s", s, rid, error)
            try:
                self.store.fail(s, rid, error or "failed")
            except StoreError as exc:
                log.warning("could not mark %s/%s failed: %s", s, rid, exc)
            self.last_error[s] = f"record {rid}: {error}"  # after the record: status shows both or neither
            return
        est["structure"] = s
        posterior = est.pop("posterior", None)
        try:
            alerts = alert_payloads(s, est)
            problem = None
        except Exception as exc:  # the estimate is still committed: an alert that fails is reported
            alerts, problem = [], f"record {rid}: alert check failed: {exc}"
            log.warning("alert check of %s/%s failed: %s", s, rid, exc)
        try:
            # estimate, record status, posterior and alerts in one transaction: all of them or none
            eid, created = self.store.add_estimate(s, [rid], est, posterior, alerts)
        except StoreError as exc:  # not committed: the record stays pending, identified after a restart
            self.last_error[s] = f"record {rid}: estimate not stored: {exc}"
            log.warning("estimate of %s/%s not stored: %s", s, rid, exc)
            return
        if problem:
            self.last_error[s] = problem
        else:
            self.last_error.pop(s, None)
        est = dict(est, id=eid, created=created)
        self.publish(key(s, "estimate"), est)
        for alert in alerts:
            self.publish(key(s, "alert"), dict(alert, estimate_id=eid))


def serve(db: str, listen: str | None, config_file: str | None, workers: int, queue_size: int,
          structures: list[str] | None = None, limits: Limits | None = None, gap_timeout: float = 10.0) -> int:
    """Run until SIGINT or SIGTERM; exits within a few seconds of either, even while a job runs."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    zenoh.init_log_from_env_or("error")  # RUST_LOG shows zenoh's own log (e.g. access control decisions)
    conf = zenoh_config(config_file, listen=[listen] if listen else ([DEFAULT_LISTEN] if not config_file else None),
                        mode=None if config_file else "peer")
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    with Service(db, conf, workers=workers, queue_size=queue_size, limits=limits, structures=structures,
                 gap_timeout=gap_timeout) as service:
        print(f"hysid service {service.instance} serving {PREFIX}/** (db {db})", flush=True)
        # a timed wait: a signal that lands on one of zenoh's threads only sets a flag, which the main
        # thread acts on when it next runs Python code; an untimed wait would never return
        while not done.wait(0.2):
            pass
    return 0

"""`hysid serve`: the zenoh identification service.

zenoh callbacks only validate, store and enqueue; identification runs in a bounded pool of worker
processes; estimates are published, stored and served; nothing acknowledged is lost.
"""

from __future__ import annotations

import json
import logging
import math
import multiprocessing
import queue
import signal
import threading
import time
import uuid
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np
import zenoh
import zenoh.ext

from hysid_service.jobs import run_identification
from hysid_service.schema import (
    ALIVE,
    PREFIX,
    Config,
    Limits,
    SchemaError,
    dumps,
    key,
    parse_config,
    parse_json,
    parse_record,
    structure_of,
)
from hysid_service.store import Store, StoreError

log = logging.getLogger("hysid.service")
JSON = zenoh.Encoding.APPLICATION_JSON
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
DEFERRED = object()  # a handler's answer when it hands the query to another thread


def zenoh_config(config_file: str | None = None, listen: list[str] | None = None,
                 connect: list[str] | None = None, mode: str | None = None) -> zenoh.Config:
    """A zenoh config: the user's JSON5 file if given, with endpoints and mode overridden when given;
    multicast scouting off unless the file turns it on."""
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    if not config_file:
        conf.insert_json5("scouting/multicast/enabled", "false")
    if mode:
        conf.insert_json5("mode", json.dumps(mode))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    return conf


class Service:
    """The identification service over one zenoh session and one database."""

    def __init__(self, db: str | Path, conf: zenoh.Config, workers: int = 1, queue_size: int = 64,
                 limits: Limits | None = None, structures: list[str] | None = None, gap_timeout: float = 10.0):
        self.store = Store(db)
        self.limits = limits or Limits()
        self.conf = conf
        self.workers = max(1, workers)
        self.queue_size = queue_size
        self.only = structures
        self.gap_timeout = gap_timeout
        self.configs: dict[str, Config] = {}
        for name in self.store.structures():
            self.configs[name] = parse_config(self.store.config(name), self.limits)
        self.jobs: queue.Queue = queue.Queue()
        self.buckets: dict[str, list[float]] = {}  # client -> [tokens, last refill time]
        self.admit = threading.Lock()
        self.structure_locks: dict[str, threading.Lock] = {}
        self.last_error: dict[str, str] = {}
        self.running: dict[str, str] = {}
        self.stop = threading.Event()
        self.exports = ThreadPoolExecutor(2, thread_name_prefix="hysid-export")
        self._export_cache: dict[tuple[str, str], tuple[int, bytes]] = {}  # (structure, kind) -> latest
        self._pool = self._new_pool()
        self.instance = uuid.uuid4().hex[:12]
        self.session: zenoh.Session | None = None
        self._declared: list = []
        self._threads: list[threading.Thread] = []

    # ---------------------------------------------------------------- lifecycle
    def _new_pool(self) -> ProcessPoolExecutor:
        # spawn: a fork would copy the zenoh session's threads into the child
        return ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"))

    def start(self) -> None:
        """Open the session, declare every key, re-queue what was stored but not identified."""
        self.session = zenoh.open(self.conf)
        s = self.session
        scope = self.only or ["*"]
        handlers = {"config": self._on_config, "ingest": self._on_ingest, "estimate": self._on_estimate,
                    "estimates": self._on_estimates, "records": self._on_records, "status": self._on_status,
                    "export/fmu": self._on_export, "export/modelica": self._on_export}
        for name in scope:
            for suffix, handler in handlers.items():
                self._declared.append(s.declare_queryable(key(name, suffix), self._guard(handler)))
            sub = zenoh.ext.declare_advanced_subscriber(
                s, key(name, "stream", "**"), self._on_chunk,
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
                recovery=zenoh.ext.RecoveryConfig(heartbeat=True), subscriber_detection=True)
            self._declared.append(sub.sample_miss_listener(self._on_miss))
            self._declared.append(sub)
        self._declared.append(s.liveliness().declare_token(f"{ALIVE}/{self.instance}"))
        for st, rid in self.store.pending():
            self.jobs.put((st, rid))
        for i in range(self.workers):
            t = threading.Thread(target=self._dispatch, name=f"hysid-dispatch-{i}", daemon=True)
            t.start()
            self._threads.append(t)
        t = threading.Thread(target=self._janitor, name="hysid-janitor", daemon=True)
        t.start()
        self._threads.append(t)
        log.info("hysid service %s up: %d structures, %d pending records", self.instance, len(self.configs),
                 self.jobs.qsize())

    def close(self) -> None:
        """Undeclare everything, close the session, stop the threads and workers."""
        self.stop.set()
        for t in self._threads:
            t.join(timeout=30)
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except Exception:  # already gone with the session: nothing to release
                pass
        self._declared.clear()
        if self.session is not None:
            self.session.close()
            self.session = None
        self.exports.shutdown(wait=True)
        self._pool.shutdown(wait=True, cancel_futures=True)
        self.store.close()

    # ---------------------------------------------------------------- replies
    def _guard(self, handler):
        def serve(query: zenoh.Query) -> None:
            deferred = False
            try:
                reply = handler(query)
                if reply is DEFERRED:
                    deferred = True  # another thread replies and releases the query
                    return
                payload, encoding = reply if isinstance(reply, tuple) else (dumps(reply), JSON)
                query.reply(query.key_expr, payload, encoding=encoding)
            except (SchemaError, StoreError) as exc:
                query.reply_err(dumps({"error": str(exc)}), encoding=JSON)
            except Exception as exc:  # a bug must not take the service down: say so and go on
                log.exception("internal error serving %s", query.key_expr)
                query.reply_err(dumps({"error": f"internal error: {exc}"}), encoding=JSON)
            finally:
                if not deferred:
                    query.drop()  # released at once: the querier need not wait out its timeout
        return serve

    def _known(self, query) -> tuple[str, Config]:
        s = structure_of(query.key_expr)
        cfg = self.configs.get(s)
        if cfg is None:
            raise SchemaError(f"unknown structure {s!r}: register it first with a query on {key(s, 'config')}")
        return s, cfg

    # ---------------------------------------------------------------- handlers (zenoh threads)
    def _on_config(self, query):
        s = structure_of(query.key_expr)
        if query.payload is None:
            if s not in self.configs:
                raise SchemaError(f"unknown structure {s!r}")
            return self.configs[s].to_json()
        cfg = parse_config(parse_json(query.payload.to_bytes(), self.limits, "config"), self.limits)
        if s not in self.configs and len(self.configs) >= self.limits.max_structures:
            raise SchemaError(f"limit max_structures = {self.limits.max_structures} reached; {s!r} not registered")
        self.store.put_config(s, cfg.to_json())
        self.configs[s] = cfg
        return {"ok": True, "structure": s}

    def _client_of(self, query, structure: str) -> str:
        """Who sent a query: the querier's zenoh id when it says, else the structure (a data box writes
        only its own structure's keys, see the ACL example)."""
        info = getattr(query, "source_info", None)
        if info is not None:
            try:
                return str(info.source_id.zid)
            except AttributeError:
                pass
        return f"structure:{structure}"

    def _rate_limited(self, client: str) -> bool:
        rate = self.limits.rate_limit
        if rate <= 0:
            return False
        now = time.monotonic()
        with self.admit:
            tokens, last = self.buckets.get(client, [2 * rate, now])
            tokens = min(2 * rate, tokens + (now - last) * rate)
            if tokens < 1.0:
                self.buckets[client] = [tokens, now]
                return True
            self.buckets[client] = [tokens - 1.0, now]
        return False

    def _on_ingest(self, query):
        s, cfg = self._known(query)
        if self._rate_limited(self._client_of(query, s)):
            raise SchemaError(f"rate limit: at most {self.limits.rate_limit:g} records per second per client "
                              f"(limit rate_limit = {self.limits.rate_limit:g}); the record was not stored, send "
                              "it again later")
        data = parse_json(query.payload.to_bytes() if query.payload else None, self.limits, "record")
        rec = parse_record(data, cfg, self.limits)
        return self._accept(s, rec)

    def _accept(self, s: str, rec) -> dict:
        with self.admit:
            if self.jobs.qsize() >= self.queue_size:
                raise SchemaError(f"identification queue is full (limit queue_size = {self.queue_size} jobs); "
                                  "the record was not stored, send it again later")
            status = self.store.add_record(s, rec.to_json())  # committed before the reply
            if status == "stored":
                self.jobs.put((s, rec.record_id))
        return {"ok": True, "record_id": rec.record_id, "status": status}

    def _on_estimate(self, query):
        s, _ = self._known(query)
        est = self.store.latest_estimate(s)
        if est is None:
            raise SchemaError(f"no estimate yet for {s!r}")
        return est

    def _on_estimates(self, query):
        s, _ = self._known(query)
        p = query.parameters
        try:
            since = float(p.get("since")) if p.get("since") else None
            until = float(p.get("until")) if p.get("until") else None
        except ValueError:
            raise SchemaError("estimates: since and until are seconds since the epoch") from None
        return {"structure": s, "estimates": self.store.estimates(s, since, until)}

    def _on_records(self, query):
        s, _ = self._known(query)
        return {"structure": s, "records": self.store.records(s)}

    def _on_status(self, query):
        s, _ = self._known(query)
        recs = self.store.records(s)
        counts: dict[str, int] = {}
        for r in recs:
            counts[r["status"]] = counts.get(r["status"], 0) + 1
        latest = self.store.latest_estimate(s)
        return {"structure": s, "service": self.instance, "records": counts, "queue": self.jobs.qsize(),
                "running": self.running.get(s), "latest_estimate": latest["id"] if latest else None,
                "latest_converged": latest["converged"] if latest else None,
                "latest_reason": latest["reason"] if latest else None,
                "last_error": self.last_error.get(s),
                "gaps": [{"record_id": r["record_id"], "error": r["error"]} for r in recs if r["status"] == "gap"],
                "alerts": self.store.alerts(s)}

    def _on_export(self, query):
        s, cfg = self._known(query)
        kind = str(query.key_expr).rsplit("/", 1)[-1]
        est = self.store.latest_estimate(s)
        building = cfg.building.with_values(est["parameters"]) if est else cfg.building
        tag = (s, est["id"] if est else 0, kind)
        # building an FMU compiles C for about a second: off the zenoh thread, the query goes along
        self.exports.submit(self._export, query, building, tag)
        return DEFERRED

    def _export(self, query, building, tag) -> None:
        structure, eid, kind = tag
        try:
            cached = self._export_cache.get((structure, kind))
            if cached is None or cached[0] != eid:  # only the latest estimate's export is kept
                if kind == "fmu":
                    import tempfile

                    from hysid.fmubuild import build_fmu
                    with tempfile.TemporaryDirectory() as d:
                        data = build_fmu(building, 2, Path(d) / "x.fmu").read_bytes()
                else:
                    from hysid.modelica import modelica_source
                    data = modelica_source(building).encode()
                cached = self._export_cache[(structure, kind)] = (eid, data)
            enc = zenoh.Encoding("application/octet-stream") if kind == "fmu" else zenoh.Encoding.TEXT_PLAIN
            query.reply(query.key_expr, cached[1], encoding=enc)
        except Exception as exc:
            log.exception("export failed")
            query.reply_err(dumps({"error": f"export failed: {exc}"}), encoding=JSON)
        finally:
            query.drop()

    # ---------------------------------------------------------------- streamed records
    def _on_chunk(self, sample: zenoh.Sample) -> None:
        try:
            s = structure_of(sample.key_expr)
            if s not in self.configs:
                raise SchemaError(f"unknown structure {s!r}")
            data = parse_json(sample.payload.to_bytes(), self.limits, "chunk")
            rid, index, count = data.get("record_id"), data.get("index"), data.get("count")
            if not isinstance(rid, str) or not isinstance(index, int) or not isinstance(count, int) or \
                    not 0 <= index < count <= self.limits.max_chunks:
                raise SchemaError(f"chunk: need record_id, and 0 <= index < count <= {self.limits.max_chunks}")
            self.store.add_chunk(s, rid, index, count, data)
            chunks = self.store.chunks(s, rid)
            if len(chunks) == count:
                self._assemble(s, rid, chunks)
        except (SchemaError, StoreError) as exc:
            log.warning("chunk on %s refused: %s", sample.key_expr, exc)
            self._event(sample.key_expr, {"error": str(exc)})

    def _assemble(self, s: str, rid: str, chunks: list[dict]) -> None:
        first = chunks[0]
        names = list(first["channels"])
        record = {"record_id": rid, "dt": first["dt"], "t0": first.get("t0", 0.0),
                  "ag": [v for c in chunks for v in c["ag"]],
                  "channels": {n: [v for c in chunks for v in c["channels"].get(n, [])] for n in names}}
        try:
            self._accept(s, parse_record(record, self.configs[s], self.limits))
            self.store.drop_chunks(s, rid)
        except SchemaError as exc:
            if "queue is full" in str(exc):
                return  # chunks stay stored; the janitor tries again
            self.store.add_gap(s, rid, f"assembled record refused: {exc}")
            self.store.drop_chunks(s, rid)

    def _on_miss(self, miss) -> None:
        log.warning("missed %d chunks from %s (recovery from the publisher's cache follows)", miss.nb,
                    miss.source)

    def _event(self, key_expr, payload: dict) -> None:
        try:
            s = structure_of(key_expr)
            self.session.put(key(s, "status", "events"), dumps(payload), encoding=JSON)
        except Exception:  # an event that cannot be sent must not stop ingest
            pass

    # ---------------------------------------------------------------- worker side (service threads)
    def _janitor(self) -> None:
        while not self.stop.wait(1.0):
            now = time.time()
            try:
                for s, rid, got, count, last in self.store.open_streams():
                    if got == count:
                        self._assemble(s, rid, self.store.chunks(s, rid))
                    elif now - last > self.gap_timeout:
                        err = f"stream incomplete: {got} of {count} chunks after {self.gap_timeout:g} s"
                        self.store.add_gap(s, rid, err)
                        self.store.drop_chunks(s, rid)
                        self._event(key(s, "x"), {"record_id": rid, "gap": err})
            except StoreError as exc:
                log.warning("janitor: %s", exc)

    def _dispatch(self) -> None:
        while not self.stop.is_set():
            try:
                s, rid = self.jobs.get(timeout=0.2)
            except queue.Empty:
                continue
            lock = self.structure_locks.setdefault(s, threading.Lock())
            with lock:  # one structure's records in order: each warm-starts from the last estimate
                self._identify(s, rid)

    def _identify(self, s: str, rid: str) -> None:
        record = self.store.record(s, rid)
        cfg = self.configs.get(s)
        if record is None or cfg is None:
            return
        latest = self.store.latest_estimate(s)
        start = latest["parameters"] if latest and latest.get("converged") else None
        self.running[s] = rid
        try:
            try:
                est = self._pool.submit(run_identification, cfg.to_json(), record, start).result()
            except BrokenProcessPool:
                self._pool = self._new_pool()  # a worker died: replace the pool, report, go on
                raise RuntimeError("the identification worker crashed; it was replaced") from None
            if not all(math.isfinite(v) for v in est["parameters"].values()):
                raise RuntimeError("identification returned non-finite values; rejected")
            est["structure"] = s
            eid, created = self.store.add_estimate(s, [rid], est)
            self.store.set_status(s, rid, "identified")
            est = dict(est, id=eid, created=created)
            self.session.put(key(s, "estimate"), dumps(est), encoding=JSON,
                             congestion_control=zenoh.CongestionControl.BLOCK)
            self._check_alert(s, est)
            self.last_error.pop(s, None)
        except Exception as exc:
            self.last_error[s] = f"record {rid}: {exc}"
            log.warning("identification of %s/%s failed: %s", s, rid, exc)
            try:
                self.store.set_status(s, rid, "failed", str(exc))
            except StoreError:
                pass
        finally:
            self.running.pop(s, None)

    def _check_alert(self, s: str, est: dict) -> None:
        first = self.store.first_estimate(s)
        cfg = self.configs[s]
        if first is None or first["id"] == est["id"]:
            return
        for name, value in est["parameters"].items():
            if not name.startswith("k[") or name not in first["parameters"]:
                continue
            ref, sd0, sd1 = first["parameters"][name], first["std"].get(name) or 0.0, est["std"].get(name) or 0.0
            drop = (ref - value) / ref
            if drop > cfg.alert_drop and ref - value > 1.96 * float(np.hypot(sd0, sd1)):
                alert = {"structure": s, "parameter": name, "reference": ref, "value": value, "drop": drop,
                         "threshold": cfg.alert_drop, "estimate_id": est["id"], "record_ids": est["record_ids"]}
                self.store.add_alert(s, alert)
                self.session.put(key(s, "alert"), dumps(alert), encoding=JSON,
                                 congestion_control=zenoh.CongestionControl.BLOCK)


def serve(db: str, listen: str | None, config_file: str | None, workers: int, queue_size: int,
          structures: list[str] | None = None, limits: Limits | None = None, gap_timeout: float = 10.0) -> int:
    """Run until SIGINT or SIGTERM."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    conf = zenoh_config(config_file, listen=[listen] if listen else ([DEFAULT_LISTEN] if not config_file else None),
                        mode=None if config_file else "peer")
    service = Service(db, conf, workers=workers, queue_size=queue_size, limits=limits, structures=structures,
                      gap_timeout=gap_timeout)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    service.start()
    print(f"hysid service {service.instance} serving {PREFIX}/** (db {db})", flush=True)
    try:
        done.wait()
    finally:
        service.close()
    return 0

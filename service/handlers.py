"""The service's queryables: each answers a query with JSON, or an error reply that carries a code."""

from __future__ import annotations

import logging
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING

import zenoh

from hysid.building import BuildingError
from hysid_service.exports import KINDS
from hysid_service.payloads import Config, model_building, parse_config
from hysid_service.schema import SchemaError, dumps, parse_json, structure_of
from hysid_service.store import StoreError

if TYPE_CHECKING:
    from hysid_service.server import Service

log = logging.getLogger("hysid.service")
JSON = zenoh.Encoding.APPLICATION_JSON
DEFERRED = object()  # a handler's answer when another thread replies and releases the query
#: ingest queries handled at once: zenoh runs one queryable's callbacks one after another, and an ingest
#: waits for its commit (a disk flush) most of its time; the ingests waiting meanwhile are committed together
#: (hysid_service.groupcommit), at most this many in a batch: 16 or 32 threads were no faster under a burst,
#: their parsing took the GIL from the committing thread (docs/performance.md)
INGEST_THREADS = 8
#: ingest queries waiting for those threads; past it an ingest is refused as busy (retried by clients)
INGEST_PENDING = 256


class Handlers:
    """Query handlers of one service; `guard(handler)` makes one a zenoh callback."""

    def __init__(self, service: Service) -> None:
        self.svc = service
        self._ingest = ThreadPoolExecutor(INGEST_THREADS, thread_name_prefix="hysid-ingest")
        self._pending = threading.BoundedSemaphore(INGEST_PENDING)

    def table(self) -> dict:
        """key suffix -> zenoh callback."""
        h = {"config": self.config, "estimate": self.estimate, "estimates": self.estimates,
             "records": self.records, "record": self.record, "posterior": self.posterior, "status": self.status,
             "export/fmu": self.export,
             "export/modelica": self.export}
        table = {suffix: self.guard(fn) for suffix, fn in h.items()}
        table["ingest"] = self.concurrently(self.guard(self.ingest))
        return table

    def concurrently(self, callback):
        """A callback that runs `callback` on the ingest threads, so that a query's commit does not hold the
        next query; refused as busy when INGEST_PENDING queries wait."""
        def run(query: zenoh.Query) -> None:
            if not self._pending.acquire(blocking=False):
                self._busy(query, f"{INGEST_PENDING} ingest queries are waiting on this instance; send it again later")
                return
            try:
                self._ingest.submit(self._run, callback, query)
            except RuntimeError:  # shut down
                self._pending.release()
                self._busy(query, "the service is shutting down")
        return run

    def _run(self, callback, query) -> None:
        try:
            callback(query)
        finally:
            self._pending.release()

    @staticmethod
    def _busy(query, message: str) -> None:
        try:
            query.reply_err(dumps({"error": message, "code": "busy"}), encoding=JSON)
        finally:
            query.drop()

    def close(self) -> None:
        """Finish the ingest queries under way (each is committed and answered, or refused)."""
        self._ingest.shutdown(wait=True)

    def guard(self, handler):
        """A callback that replies with the handler's answer, or an error reply {"error", "code"}."""
        def serve(query: zenoh.Query) -> None:
            deferred = False
            try:
                answer = handler(query)
                if answer is DEFERRED:
                    deferred = True
                    return
                payload, encoding = answer if isinstance(answer, tuple) else (dumps(answer), JSON)
                query.reply(query.key_expr, payload, encoding=encoding)
            except SchemaError as exc:
                query.reply_err(dumps(exc.reply()), encoding=JSON)
            except StoreError as exc:
                query.reply_err(dumps({"error": str(exc), "code": exc.code}), encoding=JSON)
            except Exception as exc:  # a bug must not take the service down: say so and go on
                log.exception("internal error serving %s", query.key_expr)
                query.reply_err(dumps({"error": f"internal error: {exc}", "code": "internal"}), encoding=JSON)
            finally:
                if not deferred:
                    query.drop()  # released at once: the querier need not wait out its timeout
        return serve

    def _known(self, query) -> tuple[str, Config]:
        s = structure_of(query.key_expr)
        return s, self.svc.configs.known(s)

    def structures(self, query):
        """The structures of the store (registered on any instance), sorted, the first --max-listing of them."""
        n = self.svc.limits.max_listing
        names = self.svc.store.structures()
        return {"service": self.svc.instance, "structures": names[:n], "truncated": len(names) > n}

    def config(self, query):
        s = structure_of(query.key_expr)
        svc = self.svc
        if query.payload is None:
            cfg = svc.configs.get(s)
            if cfg is None:
                raise SchemaError(f"unknown structure {s!r}", "not_found")
            return cfg.to_json()
        svc.configs.put(s, parse_config(parse_json(query.payload.to_bytes(), svc.limits, "config"), svc.limits))
        svc.subscribe_stream(s)
        return {"ok": True, "structure": s}

    def ingest(self, query):
        """A record in: hysid_service.pipeline, step 1."""
        return self.svc.pipeline.ingest(structure_of(query.key_expr), query.payload.to_bytes() if query.payload
                                        else None)

    def estimate(self, query):
        s, _ = self._known(query)
        est = self.svc.store.latest_estimate(s)
        if est is None:
            raise SchemaError(f"no estimate yet for {s!r}", "not_found")
        return est

    def estimates(self, query):
        s, _ = self._known(query)
        p = query.parameters
        try:
            since = float(p.get("since")) if p.get("since") else None
            until = float(p.get("until")) if p.get("until") else None
        except ValueError:
            raise SchemaError("estimates: since and until are seconds since the epoch") from None
        n = self.svc.limits.max_listing
        est = self.svc.store.estimates(s, since, until, n + 1)
        return {"structure": s, "estimates": est[-n:], "truncated": len(est) > n}

    def records(self, query):
        s, _ = self._known(query)
        n = self.svc.limits.max_listing
        recs = self.svc.store.records(s, n + 1)
        return {"structure": s, "records": recs[-n:], "truncated": len(recs) > n}

    def record(self, query):
        """One stored record's data: parameter id (default: the latest record identified)."""
        s, _ = self._known(query)
        rid = query.parameters.get("id")
        if not rid:
            latest = self.svc.store.records(s, 1, status="identified")
            if not latest:
                raise SchemaError(f"no identified record yet for {s!r}", "not_found")
            rid = latest[-1]["record_id"]
        data = self.svc.store.record(s, rid)
        if data is None:
            raise SchemaError(f"no record {rid!r} of {s!r}", "not_found")
        return dict(data, record_id=rid)

    def posterior(self, query):
        """The structure's posterior: mean, covariance, the records folded in, the block, the change statistics."""
        s, _ = self._known(query)
        post = self.svc.store.posterior(s)
        if post is None:
            raise SchemaError(f"no posterior yet for {s!r}: no record identified", "not_found")
        return dict(post, structure=s)

    def status(self, query):
        s, _ = self._known(query)
        svc = self.svc
        n = svc.limits.max_listing
        latest = svc.store.latest_estimate(s)
        running = svc.store.running(s) or (None, None)
        return {"structure": s, "service": svc.instance, "records": svc.store.counts(s), "queue": svc.store.backlog(),
                "running": running[0], "running_on": running[1], "latest_estimate": latest["id"] if latest else None,
                "latest_converged": latest["converged"] if latest else None,
                "latest_reason": latest["reason"] if latest else None,
                "last_error": svc.store.last_error(s), "limits": svc.limits.to_json(),
                "gaps": [{"record_id": r["record_id"], "error": r["error"]}
                         for r in svc.store.records(s, n, status="gap")],
                "alerts": svc.store.alerts(s, n), "posterior": self._posterior_summary(s),
                "modal": svc.pipeline.modal.status()}

    def _posterior_summary(self, s: str) -> dict | None:
        post = self.svc.store.posterior(s)
        if post is None:
            return None
        return {"records_folded": len(post["records"]), "block": post["block"],
                "cusum": {n: st["S"] for n, st in post["cusum"].items()}}

    def export(self, query):
        s, cfg = self._known(query)
        kind = str(query.key_expr).rsplit("/", 1)[-1]
        assert kind in KINDS, kind
        est = self.svc.store.latest_estimate(s)
        try:
            building = model_building(cfg.to_json(), est)
        except BuildingError as exc:  # masses alone and no estimate yet: no model to export
            raise SchemaError(f"no model of {s!r} to export yet: {exc}", "not_found") from None
        building = building.with_values(est["parameters"]) if est else building
        enc = zenoh.Encoding("application/octet-stream") if kind == "fmu" else zenoh.Encoding.TEXT_PLAIN

        def reply(data: bytes) -> None:
            try:
                query.reply(query.key_expr, data, encoding=enc)
            finally:
                query.drop()

        def fail(exc: Exception) -> None:
            try:
                query.reply_err(dumps({"error": f"export failed: {exc}", "code": "internal"}), encoding=JSON)
            finally:
                query.drop()

        # building an FMU compiles C for about a second: off the zenoh thread, the query goes along
        self.svc.exports.submit(s, kind, est["id"] if est else 0, building, reply, fail)
        return DEFERRED

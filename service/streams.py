"""Streamed records: chunks stored as they come under an idempotent key (every instance receives them and
any one can complete the record), a record assembled and admitted when all are in, gaps reported, and a
receipt published to the box for every record it streamed (stored, or why not) by the instance that
completed or ended it."""

from __future__ import annotations

import logging
import threading

from hysid_service.configs import Configs
from hysid_service.payloads import parse_record
from hysid_service.pipeline import Pipeline, Publisher
from hysid_service.schema import (
    RETRYABLE,
    Limits,
    SchemaError,
    check_covariates,
    key,
    limit_error,
    parse_json,
    structure_of,
)
from hysid_service.store import Store, StoreError, StreamState

log = logging.getLogger("hysid.service")


def stream_covariates(rid: str, chunks: list[dict]) -> dict:
    """A streamed record's covariates: its first chunk's (none when it has none). A later chunk may leave them out
    or repeat them; one that carries others refuses the record, naming it."""
    covariates = chunks[0].get("covariates", {})
    for c in chunks[1:]:
        if c.get("covariates") and c["covariates"] != covariates:  # an empty object is the same as leaving them out
            raise SchemaError(f"chunk {c['index']} of record {rid}: covariates {c['covariates']} differ from those "
                              f"of its first chunk ({covariates or 'none'}); a stream's covariates come with its first "
                              "chunk and may not change")
    return covariates


class Streams:
    """Chunk handling on the zenoh threads, and the janitor that completes or gives up on records."""

    def __init__(self, store: Store, configs: Configs, limits: Limits, pipeline: Pipeline, publisher: Publisher,
                 gap_timeout: float, admit_timeout: float = 300.0) -> None:
        self.store, self.configs, self.limits, self.pipeline = store, configs, limits, pipeline
        self.publisher, self.gap_timeout, self.admit_timeout = publisher, gap_timeout, admit_timeout
        self._deferred: set[tuple[str, str]] = set()  # complete records not admitted yet (logged once)
        self._lock = threading.Lock()

    def _receipt(self, s: str, box: str, rid: str, status: str, exc: Exception | None = None) -> None:
        body = {"record_id": rid, "status": status}
        if exc is not None:
            body.update(error=str(exc), code=getattr(exc, "code", "internal"))
        self.publisher.put(key(s, "receipt", box), body)

    def on_chunk(self, key_expr: str, payload: bytes) -> None:
        """Store one chunk (a sample on hysid/<s>/stream/<box>); assemble the record when it completes."""
        box, rid, s = "box", None, None
        try:
            s = structure_of(key_expr)
            box = str(key_expr).split("/")[3] if str(key_expr).count("/") >= 3 else "box"
            if self.configs.get(s) is None:
                raise SchemaError(f"unknown structure {s!r}", "not_found")
            data = parse_json(payload, self.limits, "chunk")
            rid, index, count = data["record_id"], data["index"], data["count"]
            if count > self.limits.max_chunks:
                raise limit_error(f"chunk of record {rid}: {count} chunks", "max_chunks", self.limits.max_chunks)
            if index >= count:
                raise SchemaError(f"chunk of record {rid}: index {index} is not below count {count}")
            # checked as it comes (names, values, max_covariates); that they agree with the first chunk's, at assembly
            check_covariates(data.get("covariates", {}), f"chunk {index} of record {rid}", self.limits.max_covariates)
            state = self._state(s, rid)
            if state is None:
                streams = len(self.store.streams(s))
                if streams >= self.limits.max_streams:
                    raise limit_error(f"chunk of record {rid}: {streams} streamed records of {s!r} incomplete",
                                      "max_streams", self.limits.max_streams)
            elif state.count != count:
                raise SchemaError(f"chunk of record {rid}: count {count}, earlier chunks said {state.count}")
            elif index in self.store.chunk_indices(s, rid):
                return  # a chunk recovered twice, or stored by another instance
            total = (state.samples if state else 0) + len(data["ag"])
            if total > self.limits.max_samples:
                raise limit_error(f"record {rid}: {total} samples streamed", "max_samples", self.limits.max_samples)
            if self.store.add_chunk(s, rid, index, count, dict(data, box=box), len(data["ag"]), box):
                state = self._state(s, rid)
                if state is not None and state.complete:
                    self._assemble(state, self.store.now())
        except (SchemaError, StoreError) as exc:
            log.warning("chunk on %s refused: %s", key_expr, exc)
            if s is not None:
                self.publisher.put(key(s, "status", "events"), {"error": str(exc), "code": exc.code})
                if rid is not None:
                    self._receipt(s, box, rid, "refused", exc)

    def _state(self, s: str, rid: str) -> StreamState | None:
        found = self.store.streams(s, rid)
        return found[0] if found else None

    def _assemble(self, st: StreamState, now: float) -> None:
        """Admit a complete record, taking its chunks. A refusal to retry leaves the chunks for the janitor
        until admit_timeout s after the last chunk; any other refusal ends the stream as a gap, with a
        receipt that says why. Nothing when another instance took the chunks first."""
        s, rid = st.structure, st.record_id
        try:
            chunks = self.store.chunks(s, rid)
            if len(chunks) < st.count:
                return  # completed or ended by another instance meanwhile
            first = chunks[0]
            names = list(first["channels"])
            data = {"record_id": rid, "dt": first["dt"], "t0": first.get("t0", 0.0),
                    "ag": [v for c in chunks for v in c["ag"]],
                    "channels": {n: [v for c in chunks for v in c["channels"].get(n, [])] for n in names}}
            covariates = stream_covariates(rid, chunks)
            if covariates:
                data["covariates"] = covariates
            self.pipeline.rate.take(s)
            ack = self.pipeline.admit(s, parse_record(data, self.configs.known(s), self.limits), chunks=len(chunks))
        except (SchemaError, StoreError) as exc:
            if exc.code in RETRYABLE and now - st.last < self.admit_timeout:
                with self._lock:
                    if (s, rid) not in self._deferred:
                        log.warning("streamed record %s/%s complete but not admitted yet: %s", s, rid, exc)
                        self._deferred.add((s, rid))
                return
            self._give_up(st, f"assembled record refused: {exc}", exc)
            return
        with self._lock:
            self._deferred.discard((s, rid))
        if ack["status"] != "taken":
            self._receipt(s, st.box, rid, ack["status"])

    def _give_up(self, st: StreamState, reason: str, exc: Exception, refused: bool = True) -> None:
        """End the stream as a gap (if no other instance ended or completed it first) and say so. An
        incomplete stream (`refused` False) of a record already stored ends quietly: its chunks were late
        copies (recovered, or received by another instance) of a stream that completed."""
        s, rid = st.structure, st.record_id
        with self._lock:
            self._deferred.discard((s, rid))
        ended = self.store.end_stream(s, rid, reason)
        if ended is None or (ended == "stored" and not refused):
            return
        log.warning("streamed record %s/%s: %s", s, rid, reason)
        self.publisher.put(key(s, "status", "events"), {"record_id": rid, "gap": reason})
        self._receipt(s, st.box, rid, "refused", exc)

    def sweep(self) -> None:
        """Retry complete records not yet admitted; end as gaps the ones silent for gap_timeout s."""
        now = self.store.now()
        for st in self.store.streams():
            if st.complete:
                self._assemble(st, now)
            elif now - st.last > self.gap_timeout:
                reason = f"stream incomplete: {st.stored} of {st.count} chunks after {self.gap_timeout:g} s"
                self._give_up(st, reason, SchemaError(reason), refused=False)

    def janitor(self, stop: threading.Event, every: float = 1.0) -> None:
        """Sweep every `every` s until `stop`."""
        while not stop.wait(every):
            try:
                self.sweep()
            except Exception:  # the janitor must go on; the log says what went wrong
                log.exception("janitor")

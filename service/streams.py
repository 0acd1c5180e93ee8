"""Streamed records: chunks stored as they come, a record assembled and admitted when all are in, gaps
reported, and a receipt published to the box for every record it streamed (stored, or why not)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from hysid_service.admission import Admission
from hysid_service.payloads import Config, parse_record
from hysid_service.schema import RETRYABLE, Limits, SchemaError, key, limit_error, parse_json, structure_of
from hysid_service.store import Store, StoreError

log = logging.getLogger("hysid.service")


@dataclass
class OpenStream:
    """What is known of a record whose chunks are arriving."""

    count: int
    box: str
    last: float
    chunks: set[int] = field(default_factory=set)  # the indices received
    samples: int = 0  # in those chunks, counted against max_samples
    deferred: str | None = None  # why a complete record could not be admitted yet
    complete_since: float | None = None


class Streams:
    """Chunk handling on the zenoh threads and the janitor that completes or gives up on records."""

    def __init__(self, store: Store, configs: dict[str, Config], limits: Limits, admission: Admission,
                 publish: Callable[[str, dict], None], gap_timeout: float, admit_timeout: float = 300.0) -> None:
        self.store, self.configs, self.limits, self.admission = store, configs, limits, admission
        self.publish, self.gap_timeout, self.admit_timeout = publish, gap_timeout, admit_timeout
        self._open: dict[tuple[str, str], OpenStream] = {}
        self._lock = threading.Lock()
        for s, rid, count, last, box in store.open_streams():
            st = self._open[(s, rid)] = OpenStream(count, box or "box", last)
            for c in store.chunks(s, rid):
                st.chunks.add(c["index"])
                st.samples += len(c["ag"])

    def _receipt(self, s: str, box: str, rid: str, status: str, exc: Exception | None = None) -> None:
        body = {"record_id": rid, "status": status}
        if exc is not None:
            body.update(error=str(exc), code=getattr(exc, "code", "internal"))
        self.publish(key(s, "receipt", box), body)

    def on_chunk(self, key_expr: str, payload: bytes) -> None:
        """Store one chunk (a sample on hysid/<s>/stream/<box>); assemble the record when it completes."""
        box, rid, s = "box", None, None
        try:
            s = structure_of(key_expr)
            box = str(key_expr).split("/")[3] if str(key_expr).count("/") >= 3 else "box"
            if s not in self.configs:
                raise SchemaError(f"unknown structure {s!r}", "not_found")
            data = parse_json(payload, self.limits, "chunk")
            rid, index, count = data["record_id"], data["index"], data["count"]
            if count > self.limits.max_chunks:
                raise limit_error(f"chunk of record {rid}: {count} chunks", "max_chunks", self.limits.max_chunks)
            if index >= count:
                raise SchemaError(f"chunk of record {rid}: index {index} is not below count {count}")
            with self._lock:
                st = self._open.get((s, rid))
                if st is None:
                    streams = sum(1 for (t, _) in self._open if t == s)
                    if streams >= self.limits.max_streams:
                        raise limit_error(f"chunk of record {rid}: {streams} streamed records of {s!r} incomplete",
                                          "max_streams", self.limits.max_streams)
                    st = OpenStream(count, box, time.time())
                if st.count != count:
                    raise SchemaError(f"chunk of record {rid}: count {count}, earlier chunks said {st.count}")
                if index in st.chunks:
                    return  # a chunk recovered twice
                total = st.samples + len(data["ag"])
                if total > self.limits.max_samples:
                    raise limit_error(f"record {rid}: {total} samples streamed", "max_samples",
                                      self.limits.max_samples)
                self.store.add_chunk(s, rid, index, count, dict(data, box=box))
                self._open[(s, rid)] = st
                st.chunks.add(index)
                st.samples, st.last = total, time.time()
                if len(st.chunks) == count:
                    self._assemble(s, rid, st)
        except (SchemaError, StoreError) as exc:
            log.warning("chunk on %s refused: %s", key_expr, exc)
            if s is not None:
                self.publish(key(s, "status", "events"), {"error": str(exc), "code": exc.code})
                if rid is not None:
                    self._receipt(s, box, rid, "refused", exc)

    def _assemble(self, s: str, rid: str, st: OpenStream) -> None:
        """Admit a complete record (lock held). A refusal to retry leaves the chunks for the janitor until
        admit_timeout; any other refusal ends the stream as a gap, with a receipt that says why."""
        try:
            chunks = self.store.chunks(s, rid)
            first = chunks[0]
            names = list(first["channels"])
            data = {"record_id": rid, "dt": first["dt"], "t0": first.get("t0", 0.0),
                    "ag": [v for c in chunks for v in c["ag"]],
                    "channels": {n: [v for c in chunks for v in c["channels"].get(n, [])] for n in names}}
            self.admission.rate_limited(s)
            ack = self.admission.accept(s, parse_record(data, self.configs[s], self.limits))
        except (SchemaError, StoreError) as exc:
            now = time.time()
            st.complete_since = st.complete_since or now
            if exc.code in RETRYABLE and now - st.complete_since < self.admit_timeout:
                if st.deferred is None:
                    log.warning("streamed record %s/%s complete but not admitted yet: %s", s, rid, exc)
                st.deferred = str(exc)
                return
            self._give_up(s, rid, st, f"assembled record refused: {exc}", exc)
            return
        self._drop(s, rid)
        self._receipt(s, st.box, rid, ack["status"])

    def _drop(self, s: str, rid: str) -> None:
        try:
            self.store.drop_chunks(s, rid)
        finally:  # forgotten here even if the database refused: the janitor must not retry forever
            self._open.pop((s, rid), None)

    def _give_up(self, s: str, rid: str, st: OpenStream, reason: str, exc: Exception) -> None:
        log.warning("streamed record %s/%s: %s", s, rid, reason)
        try:
            self.store.add_gap(s, rid, reason)
        except StoreError as err:
            log.warning("gap of %s/%s not stored: %s", s, rid, err)
        try:
            self._drop(s, rid)
        except StoreError as err:
            log.warning("chunks of %s/%s not dropped: %s", s, rid, err)
        self.publish(key(s, "status", "events"), {"record_id": rid, "gap": reason})
        self._receipt(s, st.box, rid, "refused", exc)

    def sweep(self) -> None:
        """Retry complete records not yet admitted; end as gaps the ones silent for gap_timeout s."""
        now = time.time()
        with self._lock:
            for (s, rid), st in list(self._open.items()):
                if len(st.chunks) == st.count:
                    self._assemble(s, rid, st)
                elif now - st.last > self.gap_timeout:
                    reason = f"stream incomplete: {len(st.chunks)} of {st.count} chunks after {self.gap_timeout:g} s"
                    self._give_up(s, rid, st, reason, SchemaError(reason))

    def janitor(self, stop: threading.Event) -> None:
        """Sweep every second until `stop`."""
        while not stop.wait(1.0):
            try:
                self.sweep()
            except Exception:  # the janitor must go on; the log says what went wrong
                log.exception("janitor")

"""Admission of records: the per-structure rate limit and the queue bound, then the durable store and
the structure's queue, under one lock so that what was acknowledged is exactly what was queued."""

from __future__ import annotations

import threading
import time

from hysid_service.dispatch import Scheduler
from hysid_service.payloads import Record
from hysid_service.schema import Limits, SchemaError
from hysid_service.store import Store


class Admission:
    """Accepts records into the store and the scheduler, or refuses them with a code."""

    def __init__(self, store: Store, scheduler: Scheduler, limits: Limits, queue_size: int) -> None:
        self.store, self.scheduler, self.limits, self.queue_size = store, scheduler, limits, queue_size
        # token buckets per structure: zenoh 1.10 queries carry no identity of their sender, and with
        # the ACL examples only one box may write a structure's keys, so a structure is a box
        self._buckets: dict[str, tuple[float, float]] = {}
        self._lock = threading.Lock()

    def rate_limited(self, structure: str) -> None:
        """SchemaError(rate_limit) when the structure sent more than its share; else take a token."""
        rate = self.limits.rate_limit
        if rate <= 0:
            return
        now = time.monotonic()
        with self._lock:
            tokens, last = self._buckets.get(structure, (2 * rate, now))
            tokens = min(2 * rate, tokens + (now - last) * rate)
            if tokens < 1.0:
                self._buckets[structure] = (tokens, now)
                raise SchemaError(f"rate limit: at most {rate:g} records per second per structure (limit rate_limit "
                                  f"= {rate:g}); the record was not stored, send it again later", "rate_limit",
                                  ("rate_limit", rate))
            self._buckets[structure] = (tokens - 1.0, now)

    def accept(self, structure: str, record: Record) -> dict:
        """Commit the record and queue it; the acknowledgement. Refused when the queue is full."""
        with self._lock:
            if self.scheduler.size() >= self.queue_size:
                raise SchemaError(f"identification queue is full (limit queue_size = {self.queue_size} jobs); the "
                                  "record was not stored, send it again later", "queue_full",
                                  ("queue_size", self.queue_size))
            status = self.store.add_record(structure, record.to_json())  # committed before the reply
            if status == "stored":
                self.scheduler.put(structure, record.record_id)
        return {"ok": True, "record_id": record.record_id, "status": status}

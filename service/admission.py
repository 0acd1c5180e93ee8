"""The per-structure rate limit of records (a token bucket per structure, on this instance)."""

from __future__ import annotations

import threading
import time

from hysid_service.schema import Limits, SchemaError


class RateLimiter:
    """Token buckets per structure: zenoh 1.10 queries carry no identity of their sender, and with the ACL
    examples only one box may write a structure's keys, so a structure is a box. Each instance keeps its
    own buckets: behind a router a structure's queries reach one instance at a time."""

    def __init__(self, limits: Limits) -> None:
        self.limits = limits
        self._buckets: dict[str, tuple[float, float]] = {}
        self._lock = threading.Lock()

    def take(self, structure: str) -> None:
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

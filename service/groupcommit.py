"""Group commit: the ingests that wait while a transaction commits go together in the next one.

Measured under a burst (docs/performance.md, "The burst"): an ingest committed alone spent ~10 round trips to
the database and one disk flush, and a round trip cost 10-30 ms once the router, the ingest threads, the
workers and PostgreSQL shared two cores; batched, a record costs a share of 3 round trips and one flush.
No thread of its own: a caller whose item waits while fewer than `parallel` batches commit takes the waiting
items (its own among them, oldest first) and commits them, so a lone ingest is committed at once."""

from __future__ import annotations

import copy
import threading
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")
R = TypeVar("R")


class _Slot(Generic[T]):
    """One item waiting for its batch, and then its outcome."""

    __slots__ = ("item", "size", "done", "outcome")

    def __init__(self, item: T, size: int) -> None:
        self.item, self.size, self.done, self.outcome = item, size, False, None


class GroupCommit(Generic[T, R]):
    """Items committed in batches by `commit(items) -> outcomes` (one per item: a result, or the exception that
    refuses that item); an exception of `commit` itself refuses every item of its batch."""

    def __init__(self, commit: Callable[[list[T]], list[R | Exception]], max_items: int = 64,
                 max_bytes: int = 16 << 20, parallel: int = 2) -> None:
        """A batch holds at most `max_items` and `max_bytes` (one item at least); `parallel` batches commit at once."""
        self.commit, self.max_items, self.max_bytes, self.parallel = commit, max_items, max_bytes, parallel
        self._cond = threading.Condition()
        self._waiting: list[_Slot[T]] = []
        self._running = 0
        self.batches = 0  # batches committed, for the tests and the log

    def submit(self, item: T, size: int = 0) -> R:
        """Commit `item` in a batch; its outcome, or the exception that refused it (or its whole batch)."""
        slot = _Slot(item, size)
        with self._cond:
            self._waiting.append(slot)
            while not slot.done:
                if self._running >= self.parallel:
                    self._cond.wait()
                    continue
                batch = self._take()
                self._running += 1
                self._cond.release()
                try:
                    outcomes = self._run(batch)
                finally:
                    self._cond.acquire()
                    self._running -= 1
                for s, o in zip(batch, outcomes):
                    s.outcome, s.done = o, True
                self.batches += 1
                self._cond.notify_all()
        if isinstance(slot.outcome, BaseException):
            raise slot.outcome
        return slot.outcome

    def _take(self) -> list[_Slot[T]]:
        """The oldest waiting items that fit in one batch (under the lock)."""
        n, total = 0, 0
        for s in self._waiting:
            if n and (n >= self.max_items or total + s.size > self.max_bytes):
                break
            n, total = n + 1, total + s.size
        batch, self._waiting[:n] = self._waiting[:n], []
        return batch

    def _run(self, batch: list[_Slot[T]]) -> list[R | BaseException]:
        try:
            outcomes = self.commit([s.item for s in batch])
            if len(outcomes) != len(batch):  # a bug; raised in every waiting thread, never left unanswered
                raise RuntimeError(f"group commit: {len(outcomes)} outcomes for {len(batch)} items")
        except Exception as exc:  # nothing of the batch was kept: each of its items is refused so
            return [exc] + [copy.copy(exc) for _ in batch[1:]]  # a copy each: raised in as many threads
        return outcomes

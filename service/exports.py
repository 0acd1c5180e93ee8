"""Exports of a structure's identified model (FMU, Modelica), built off the zenoh threads and kept
for the latest estimate only."""

from __future__ import annotations

import logging
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from hysid.building import Building
from hysid_service.schema import SchemaError

log = logging.getLogger("hysid.service")
KINDS = ("fmu", "modelica")


class Exports:
    """Builds exports on `threads` threads, at most `pending` at a time (more are refused as busy)."""

    def __init__(self, threads: int = 2, pending: int = 8) -> None:
        self._pool = ThreadPoolExecutor(threads, thread_name_prefix="hysid-export")
        self._cache: dict[tuple[str, str], tuple[int, bytes]] = {}  # (structure, kind) -> (estimate id, bytes)
        self._slots = threading.BoundedSemaphore(pending)
        self._lock = threading.Lock()

    def submit(self, structure: str, kind: str, estimate_id: int, building: Building, reply, fail) -> None:
        """Build (or take from the cache) and call reply(bytes), or fail(exc) if the build fails."""
        if not self._slots.acquire(blocking=False):
            raise SchemaError("every export builder is busy; ask again later", "busy")
        try:
            self._pool.submit(self._run, structure, kind, estimate_id, building, reply, fail)
        except RuntimeError:  # shut down
            self._slots.release()
            raise SchemaError("the service is shutting down", "busy") from None

    def _run(self, structure, kind, estimate_id, building, reply, fail) -> None:
        try:
            with self._lock:
                cached = self._cache.get((structure, kind))
            if cached is None or cached[0] != estimate_id:
                data = build(kind, building)
                with self._lock:
                    cached = self._cache[(structure, kind)] = (estimate_id, data)
            reply(cached[1])
        except Exception as exc:
            log.exception("export failed")
            fail(exc)
        finally:
            self._slots.release()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def build(kind: str, building: Building) -> bytes:
    """The FMU (FMI 2, with sources and binary) or the Modelica package of a building."""
    if kind == "fmu":
        from hysid.fmubuild import build_fmu
        with tempfile.TemporaryDirectory() as d:
            return build_fmu(building, 2, Path(d) / "x.fmu").read_bytes()
    from hysid.modelica import modelica_source
    return modelica_source(building).encode()

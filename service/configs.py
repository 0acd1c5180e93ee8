"""The structures' configs as the store holds them (any instance may register or change one), each
parsed once per version."""

from __future__ import annotations

import threading

from hysid_service.payloads import Config, parse_config
from hysid_service.schema import Limits, SchemaError, key, limit_error
from hysid_service.store import Store


class Configs:
    """Parsed configs of the store's structures, read through to the store on every look-up (one indexed
    row), parsed again only when the stored version changed."""

    def __init__(self, store: Store, limits: Limits) -> None:
        self.store, self.limits = store, limits
        self._parsed: dict[str, tuple[int, Config]] = {}
        self._lock = threading.Lock()

    def get(self, name: str) -> Config | None:
        """The structure's config, None for a structure no instance registered."""
        stored = self.store.config(name)
        if stored is None:
            return None
        return self.parsed(name, *stored)

    def parsed(self, name: str, data: dict, version: int) -> Config:
        """The config of this stored version, parsed (with the service's limits) once."""
        with self._lock:
            cached = self._parsed.get(name)
            if cached and cached[0] == version:
                return cached[1]
        cfg = parse_config(data, self.limits)
        with self._lock:
            self._parsed[name] = (version, cfg)
        return cfg

    def put(self, name: str, cfg: Config) -> None:
        """Register or change a structure's config (refused past max_structures); a config that changes the
        model (building, names, bounds, noise, prior) starts the structure's posterior afresh."""
        old = self.get(name)
        if old is None:
            count = len(self.store.structures())
            if count >= self.limits.max_structures:
                raise limit_error(f"{count} structures registered; {name!r} not registered", "max_structures",
                                  self.limits.max_structures)
        version = self.store.put_config(name, cfg.to_json(), reset_posterior=old is not None and
                                        old.model_key() != cfg.model_key())
        with self._lock:  # this instance's first ingest of the structure needs no look-up (a burst's every one)
            self._parsed[name] = (version, cfg)

    def known(self, name: str) -> Config:
        """The structure's config, or SchemaError(not_found) saying how to register it."""
        return self.versioned(name)[0]

    def versioned(self, name: str, cached: bool = False) -> tuple[Config, int]:
        """The structure's config and its version, or SchemaError(not_found); with `cached`, the one parsed last
        without asking the store (an ingest's commit then checks the version, hysid_service.store.Ingest)."""
        with self._lock:
            hit = self._parsed.get(name) if cached else None
        if hit is not None:
            return hit[1], hit[0]
        stored = self.store.config(name)
        if stored is None:
            raise SchemaError(f"unknown structure {name!r}: register it first with a query on {key(name, 'config')}",
                              "not_found")
        return self.parsed(name, *stored), stored[1]

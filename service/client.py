"""A data box's side of the service: register, send records (acknowledged, retried on codes), stream
with an end-to-end receipt, watch, query. Depends on the wire protocol (schema) only."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Mapping

import numpy as np
import zenoh
import zenoh.ext

from hysid_service.schema import DEFAULT_LISTEN, RETRYABLE, SCHEMA_VERSION, check_covariates, dumps, key, zenoh_config

JSON = zenoh.Encoding.APPLICATION_JSON


class ServiceError(RuntimeError):
    """The service answered with an error, never answered, or cannot be reached. `code` is the
    reply's code (schema.CODES), or "no_reply" or "unreachable"."""

    def __init__(self, message: str, code: str | None = None) -> None:
        super().__init__(message)
        self.code = code

    @property
    def retryable(self) -> bool:
        """Whether sending the same thing again later may succeed."""
        return self.code in RETRYABLE or self.code == "no_reply"


class Client:
    """A zenoh session in client mode connected to the service's endpoint (or configured by a JSON5 file)."""

    def __init__(self, connect: str = DEFAULT_LISTEN, config_file: str | None = None, timeout: float = 10.0):
        self.endpoint = config_file or connect
        conf = zenoh_config(config_file, connect=None if config_file else [connect],
                            mode=None if config_file else "client")
        try:
            self.session = zenoh.open(conf)
        except zenoh.ZError as exc:
            where = f"the endpoints of {config_file}" if config_file else connect
            raise ServiceError(f"cannot reach the service at {where}: {str(exc).splitlines()[0]}",
                               "unreachable") from None
        self.timeout = timeout

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.session.close()

    def get(self, key_expr: str, payload: bytes | None = None,
            timeout: float | None = None) -> list[tuple[bool, bytes]]:
        """All replies to a query: (ok, payload bytes)."""
        replies = self.session.get(key_expr, payload=payload, encoding=JSON if payload is not None else None,
                                   timeout=timeout or self.timeout)
        out = []
        for r in replies:
            if r.ok is not None:
                out.append((True, r.ok.payload.to_bytes()))
            else:
                out.append((False, r.err.payload.to_bytes()))
        return out

    def replies(self, key_expr: str, payload: bytes | None = None, timeout: float | None = None) -> list:
        """All replies to a query, as `get`; ServiceError (code no_reply) when there is none."""
        replies = self.get(key_expr, payload, timeout)
        if not replies:
            raise ServiceError(f"no reply on {key_expr} from {self.endpoint} within {timeout or self.timeout:g} s",
                               "no_reply")
        return replies

    @staticmethod
    def answer(key_expr: str, ok: bool, data: bytes) -> dict:
        """One reply's JSON answer; ServiceError with the service's reason and code when it is an error reply."""
        try:
            answer = json.loads(data)
        except ValueError:
            if not ok:  # zenoh's own error (e.g. the answering instance went away mid-query): ask again
                raise ServiceError(f"no answer on {key_expr}: the network replied "
                                   f"{data[:200].decode(errors='replace')!r}", "no_reply") from None
            raise ServiceError(f"reply on {key_expr} is not JSON", "internal") from None
        if not ok:
            raise ServiceError(answer.get("error", str(answer)), answer.get("code"))
        return answer

    def request(self, key_expr: str, payload: dict | bytes | None = None, timeout: float | None = None) -> dict:
        """One JSON answer; ServiceError with the service's reason and code on an error reply or no reply."""
        body = dumps(payload) if isinstance(payload, dict) else payload
        return self.answer(key_expr, *self.replies(key_expr, body, timeout)[0])

    def configure(self, structure: str, config: dict) -> dict:
        """Register or update a structure."""
        return self.request(key(structure, "config"), dict(config, schema=SCHEMA_VERSION))

    def send(self, structure: str, record: dict, retries: int = 5, backoff: float = 0.5) -> dict:
        """Send a record and wait for its acknowledgement (stored durably); retry, with exponential backoff,
        when there is no reply or the reply's code says to (queue full, rate limit, storage, busy).
        Re-sending is safe: the record id makes it idempotent."""
        body = dumps(dict(record, schema=SCHEMA_VERSION))
        for attempt in range(retries + 1):
            try:
                return self.request(key(structure, "ingest"), body)
            except ServiceError as exc:
                if not exc.retryable:
                    raise
                if attempt == retries:  # no sleep after the last try
                    raise ServiceError(f"record {record.get('record_id')!r} not acknowledged after {retries + 1} "
                                       f"tries: {exc}", exc.code) from None
            time.sleep(backoff * 2 ** attempt)
        raise AssertionError("unreachable")

    def stream(self, structure: str, record: dict, box: str = "box", chunk_samples: int = 100,
               skip: set[int] | None = None, linger: float = 1.0, receipt_timeout: float | None = None) -> dict:
        """Publish a record as chunks and wait for the service's receipt (see Stream): returns it when
        the record is stored (or a duplicate), raises ServiceError when it was refused or no receipt came.
        `skip` leaves chunks out, as a box that lost them would."""
        with Stream(self, structure, record, box, chunk_samples) as st:
            st.send(i for i in range(st.count) if not (skip and i in skip))
            return st.receipt(receipt_timeout if receipt_timeout is not None else self.timeout, linger)

    def watch(self, structure: str, callback: Callable[[str, dict], None],
              kinds: tuple[str, ...] = ("estimate", "alert")):
        """Call callback(kind, payload) for every publication of these kinds for `structure` (estimate, alert,
        modal: each record's modal estimate); returns the subscribers (undeclare them, or close the client, to
        stop)."""
        subs = []
        for kind in kinds:
            def handler(sample, kind=kind):
                callback(kind, json.loads(sample.payload.to_bytes()))
            subs.append(self.session.declare_subscriber(key(structure, kind), handler))
        return subs


class Stream:
    """A record streamed as chunks on hysid/<structure>/stream/<box> from an advanced publisher (a cache
    of every chunk, sample-miss detection, so that a subscriber recovers what it missed), and the
    service's receipt on hysid/<structure>/receipt/<box>, subscribed to before the first chunk. Every chunk carries
    the record's dt and t0, its first (index 0) also the record's covariates."""

    def __init__(self, client: Client, structure: str, record: dict, box: str = "box", chunk_samples: int = 100):
        self.client, self.structure, self.record, self.box = client, structure, record, box
        self.starts = list(range(0, len(record["ag"]), chunk_samples))
        self.chunk_samples, self.count = chunk_samples, len(self.starts)
        self._got: dict = {}
        self._arrived = threading.Event()
        self._sub = self._pub = None
        self._t0 = time.monotonic()

    def __enter__(self) -> Stream:
        session, rid = self.client.session, self.record["record_id"]

        def on_receipt(sample) -> None:
            try:
                body = json.loads(sample.payload.to_bytes())
            except ValueError:
                return
            if isinstance(body, dict) and body.get("record_id") == rid:
                self._got.update(body)
                self._arrived.set()

        self._sub = session.declare_subscriber(key(self.structure, "receipt", self.box), on_receipt)
        self._pub = zenoh.ext.declare_advanced_publisher(
            session, key(self.structure, "stream", self.box), encoding=JSON,
            cache=zenoh.ext.CacheConfig(max_samples=self.count),
            sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=0.5), publisher_detection=True)
        return self

    def __exit__(self, *exc) -> None:
        self._pub.undeclare()
        self._sub.undeclare()

    def send(self, indices) -> None:
        """Publish the chunks with these indices (each goes into the publisher's cache too)."""
        r = self.record
        for i in indices:
            a, n = self.starts[i], self.chunk_samples
            chunk = {"schema": SCHEMA_VERSION, "record_id": r["record_id"], "index": i, "count": self.count,
                     "dt": r["dt"], "t0": r.get("t0", 0.0), "ag": list(r["ag"][a:a + n]),
                     "channels": {k: list(v[a:a + n]) for k, v in r["channels"].items()}}
            if i == 0 and r.get("covariates"):  # the record's covariates come with its first chunk
                chunk["covariates"] = dict(r["covariates"])
            self._pub.put(dumps(chunk))

    def receipt(self, timeout: float, linger: float = 1.0) -> dict:
        """Wait up to `timeout` s for the receipt, keeping the cache up at least `linger` s from the
        start; the receipt, or ServiceError (refused, or none came)."""
        self._arrived.wait(timeout)
        time.sleep(max(0.0, linger - (time.monotonic() - self._t0)))  # late subscribers recover from the cache
        got, rid = dict(self._got), self.record["record_id"]
        if not got:
            raise ServiceError(f"no receipt for streamed record {rid!r} ({self.count} chunks) on "
                               f"{key(self.structure, 'receipt', self.box)} from {self.client.endpoint}",
                               "no_reply")
        if got["status"] == "refused":
            raise ServiceError(got.get("error", "refused"), got.get("code"))
        return dict(got, chunks=self.count)


def record_from_arrays(record_id: str, dt: float, ag, channels: dict, t0: float = 0.0,
                       covariates: Mapping[str, float] | None = None) -> dict:
    """A record payload from numpy arrays, with the covariates the box measured with it (name -> value in its own
    units, e.g. {"temperature": 12.5}; checked here as the service checks them, but for its max_covariates:
    SchemaError)."""
    out = {"record_id": record_id, "dt": float(dt), "t0": float(t0), "ag": np.asarray(ag, float).tolist(),
           "channels": {k: np.asarray(v, float).tolist() for k, v in channels.items()}}
    if covariates:
        out["covariates"] = check_covariates(dict(covariates), f"record {record_id}")
    return out

"""A record's path through the service, top to bottom.

1. In: the ingest query's callback (or a streamed record once its chunks are in, hysid_service.streams)
   validates the record, applies the rate limit, and commits it with its structure's next sequence number
   (arrival order) unless the backlog is full, in one transaction with the other ingests waiting meanwhile
   (hysid_service.groupcommit); the reply acknowledges what is committed.
   Ingest never waits for identification: the backlog lives in the database. A record committed is handed
   to the modal queue (hysid_service.modal), whose thread publishes its linear modal estimate.
2. Claim: each worker slot (a thread and its worker process) claims, in the database, the structure whose
   next unfolded record is the oldest among those no one holds; the claim leases it (an epoch, renewed by
   the heartbeat) and first publishes whatever estimates a dead instance committed and never published.
3. Job: the record, the structure's config and posterior, and the records of the posterior's block,
   as a typed Job to the worker process (hysid_service.jobs), which returns a typed JobResult.
4. Commit: the estimate, the record's status, the posterior and the alerts in one transaction that
   succeeds only while the claim is still the structure's (fencing).
5. Publish: the estimate and its alerts on zenoh, then marked published and the lease released.
"""

from __future__ import annotations

import logging
import math
import threading
import time

import zenoh

from hysid.estimate import Estimate
from hysid_service.admission import RateLimiter
from hysid_service.alerts import alert_payloads
from hysid_service.configs import Configs
from hysid_service.dispatch import Heartbeat, JobFailed, WorkerProcess
from hysid_service.groupcommit import GroupCommit
from hysid_service.jobs import Job, JobResult
from hysid_service.modal import ModalPublisher
from hysid_service.payloads import Record, parse_record
from hysid_service.schema import Limits, SchemaError, dumps, key, parse_json
from hysid_service.store import LEASE, Claim, Fenced, Ingest, Store, StoreError, encode

log = logging.getLogger("hysid.service")
JSON = zenoh.Encoding.APPLICATION_JSON
#: seconds a free worker waits for a NOTIFY before it looks for work again (a dead instance's expired
#: lease notifies no one)
POLL = 0.5
#: ingests committed in one transaction at most, and their payloads' bytes (one record at least)
BATCH_RECORDS = 64
BATCH_BYTES = 16 << 20
#: ingest transactions committing at once: while one waits for its disk flush the next is sent
BATCHES = 2
#: times a record is checked again against its structure's config that changed before its commit
STALE_TRIES = 3


class Publisher:
    """Puts JSON payloads on the service's zenoh session. A publication that fails is logged, never raised:
    what it reports is already committed (and a successor publishes an estimate never marked published)."""

    def __init__(self) -> None:
        self.session: zenoh.Session | None = None

    def put(self, key_expr: str, payload: dict) -> None:
        session = self.session
        if session is None:
            return
        try:
            session.put(key_expr, dumps(payload), encoding=JSON, congestion_control=zenoh.CongestionControl.BLOCK)
        except Exception as exc:
            log.warning("publication on %s failed: %s", key_expr, exc)


class Pipeline:
    """Records in (admit), and `workers` slots folding them out of the store, oldest first."""

    def __init__(self, store: Store, configs: Configs, limits: Limits, publisher: Publisher, instance: str,
                 workers: int = 1, queue_size: int = 64, lease: float = LEASE, poll: float = POLL) -> None:
        self.store, self.configs, self.limits, self.publisher = store, configs, limits, publisher
        self.instance, self.queue_size, self.lease, self.poll = instance, queue_size, lease, poll
        self.rate = RateLimiter(limits)
        self.commits: GroupCommit[Ingest, tuple[str, int]] = GroupCommit(
            lambda batch: store.ingest_batch(batch, queue_size), BATCH_RECORDS, BATCH_BYTES, BATCHES)
        self.modal = ModalPublisher(publisher.put, limits.modal_queue)
        self.heartbeat = Heartbeat(store, lease)
        self.stop = threading.Event()
        self.workers: list[WorkerProcess | None] = [None] * max(1, workers)
        self._threads = [threading.Thread(target=self._slot, args=(i,), name=f"hysid-dispatch-{i}", daemon=True)
                         for i in range(len(self.workers))]

    # ------------------------------------------------------------------------------------------ 1. in
    def ingest(self, structure: str, payload: bytes | None) -> dict:
        """The ingest query's answer: the record checked (config, rate, schema, meaning) and committed with the
        other ingests waiting meanwhile (group commit); acknowledged once its transaction is committed. The
        config is the one parsed last, and the commit checks it is still the store's version: a record checked
        against an older one (changed on any instance since) is checked again against the new one."""
        cfg, version = self.configs.versioned(structure, cached=True)
        self.rate.take(structure)
        data = parse_json(payload, self.limits, "record")
        for _ in range(STALE_TRIES):
            record = parse_record(data, cfg, self.limits, validated=True)
            stored = record.to_json()
            status, _ = self.commits.submit(Ingest(structure, stored, version, encode(stored)), len(payload or b""))
            if status != "stale":
                return self._acknowledge(structure, record, status)
            cfg, version = self.configs.versioned(structure)
        raise StoreError(f"the config of {structure!r} changed {STALE_TRIES} times while its record was being "
                         "stored; nothing was stored, send it again")

    def admit(self, structure: str, record: Record, chunks: int | None = None) -> dict:
        """Commit the record with its structure's next sequence number (with `chunks`: taking its streamed
        chunks); the acknowledgement. Refused (queue_full) while `queue_size` records wait, over every
        structure and every instance; status "taken" when another instance assembled the stream first."""
        status, _ = self.store.ingest(structure, record.to_json(), self.queue_size, chunks)
        return self._acknowledge(structure, record, status)

    def _acknowledge(self, structure: str, record: Record, status: str) -> dict:
        """The answer for a record the store took (stored, duplicate, taken) or refused as the queue was full."""
        if status == "full":
            raise SchemaError(f"identification queue is full (limit queue_size = {self.queue_size} jobs); the record "
                              "was not stored, send it again later", "queue_full", ("queue_size", self.queue_size))
        if status == "stored":
            self.modal.submit(structure, record)
        return {"ok": True, "record_id": record.record_id, "status": status}

    # ------------------------------------------------------------------------------------------ 2. claim
    def start(self) -> None:
        self.heartbeat.start()
        self.modal.start()
        for t in self._threads:
            t.start()

    def _slot(self, i: int) -> None:
        """One worker slot: claim, serve, repeat until the service stops."""
        try:
            self._worker(i)  # started ahead of the first job: its imports take a second
            while not self.stop.is_set():
                try:
                    claim = self.store.claim(self.instance, self.lease, self.limits.max_attempts)
                except StoreError as exc:  # the database is away: try again shortly
                    log.warning("claim: %s", exc)
                    self.stop.wait(1.0)
                    continue
                if claim is None:
                    self.store.wait_for_work(self.poll)
                    continue
                try:
                    self.serve(i, claim)
                except Exception:  # a bug must not end the slot: the lease runs out, the record is claimed again
                    log.exception("folding %s/%s", claim.structure, claim.record_id)
                if not self.stop.is_set():
                    self._worker(i)  # a worker ended or crashed is replaced now, ready for the next job
        finally:
            w = self.workers[i]
            if w is not None:
                w.kill()

    def _worker(self, i: int) -> WorkerProcess:
        w = self.workers[i]
        if w is None or not w.alive():
            if w is not None:
                w.kill()
            w = self.workers[i] = WorkerProcess()
        return w

    def serve(self, i: int, claim: Claim) -> None:
        """Publish what a dead instance left, fold the claimed record, release the lease."""
        lost = self.heartbeat.hold(claim)
        try:
            published = [self.publish(Estimate.from_json(est)) for est in claim.unpublished]
            if claim.gave_up:
                log.warning("record of %s failed: %s", claim.structure, claim.gave_up)
            if claim.record_id is not None:
                done = self.fold(i, claim, lost)
                if done is None:  # abandoned: lease lost, or shutting down
                    return
                published += done
            self.store.published(claim, published)
        except Fenced as exc:
            log.warning("%s", exc)
        except StoreError as exc:  # not committed: the lease runs out and the record is folded again
            log.warning("%s/%s: %s", claim.structure, claim.record_id, exc)
        finally:
            self.heartbeat.release(claim)

    # ------------------------------------------------------------------------------------------ 3. job
    def job(self, claim: Claim) -> Job:
        """What the worker needs for the claimed record, from the store (SchemaError when today's limits
        refuse the record or the config)."""
        s = claim.structure
        cfg = self.configs.parsed(s, claim.config, claim.config_version)
        posterior = self.store.posterior(s)
        earlier = []
        for other in (posterior or {}).get("block", []):
            stored = self.store.record(s, other)
            if stored is None:
                raise RuntimeError(f"record {other} of the posterior's block is not in the database")
            earlier.append(parse_record(stored, cfg, self.limits, validated=True))
        latest = self.store.latest_estimate(s)
        record = parse_record(self.store.record(s, claim.record_id), cfg, self.limits, validated=True)
        # the record's modal estimate, where the modal worker has made it already, goes with the job (not waited for:
        # that worker runs at low priority, and under load the identification would wait on it)
        return Job(s, cfg, record, posterior, earlier, latest["id"] if latest else None, self.limits.max_steps,
                   self.modal.known(s, claim.record_id))

    def fold(self, i: int, claim: Claim, lost: threading.Event) -> list[int] | None:
        """Run the claimed record's job on worker i; the ids of the estimates committed ([] when the record
        failed), None when the job was abandoned (the claim lost, or the service stopping)."""
        try:
            result = self._worker(i).run(self.job(claim), self.limits.job_timeout, lost)
        except (JobFailed, SchemaError, RuntimeError) as exc:
            # a worker ended by close() before this thread saw the claim cancelled is no failure of the record
            result = None if lost.is_set() else JobResult(error=str(exc))
        if result is None:
            if self.stop.is_set():
                self.store.release(claim)  # the record waits for the next start, its attempt not counted
            return None
        return self.finish(claim, result)

    # ------------------------------------------------------------------------------------------ 4. commit
    def finish(self, claim: Claim, result: JobResult) -> list[int]:
        """Commit the job's estimate (the record is then identified, whatever follows) and publish it, or
        fail the record with the reason; the ids of the estimates committed."""
        s, rid, est = claim.structure, claim.record_id, result.estimate
        error = result.error
        if est is not None and not all(math.isfinite(v) for v in est.parameters.values()):
            est, error = None, "identification returned non-finite values; rejected"
        if est is None:
            log.warning("identification of %s/%s failed: %s", s, rid, error)
            self.store.fail(claim, error or "failed")
            return []
        try:
            alerts, problem = alert_payloads(s, est), None
        except Exception as exc:  # the estimate is still committed: an alert that fails is reported
            alerts, problem = [], f"record {rid}: alert check failed: {exc}"
            log.warning("alert check of %s/%s failed: %s", s, rid, exc)
        est = est.committed(s, None, None)  # stored with its structure, as published
        eid, created = self._commit(claim, est, result.posterior, alerts, problem)
        # one line per record, so that an operator watching the log sees the service work
        log.info("%s/%s: estimate %d, %s, %d FMU runs, %.2f s%s", s, rid, eid, est.status_name or
                 ("converged" if est.converged else "not converged"), est.simulations, est.wall_time,
                 (f", {len(alerts)} alert(s)" if alerts else "") + (f", {est.not_folded}" if est.not_folded else ""))
        if est.modal is not None:
            # the job made the record's modal estimate where the modal worker had not (it falls behind under load):
            # that worker publishes this one when it comes to the record, instead of making it a second time
            self.modal.made(s, rid, est.modal)
        self.modal.settle(s, rid)  # the record's modal estimate, in the making, goes out first
        return [self.publish(est.committed(s, eid, created), alerts)]

    def _commit(self, claim: Claim, est: Estimate, posterior: dict | None, alerts: list[dict],
                problem: str | None) -> tuple[int, float]:
        """store.commit, tried again while the database is away (a restart) and the claim may still hold:
        fencing makes a second try safe."""
        end = time.monotonic() + self.lease
        while True:
            try:
                return self.store.commit(claim, est.to_json(), posterior, alerts, problem)
            except StoreError:
                if time.monotonic() > end or self.stop.is_set():
                    raise
                time.sleep(0.5)

    # ------------------------------------------------------------------------------------------ 5. publish
    def publish(self, est: Estimate, alerts: list[dict] | None = None) -> int:
        """Publish a committed estimate and its alerts (made from it when not given); its id."""
        if alerts is None:
            try:
                alerts = alert_payloads(est.structure, est)
            except Exception as exc:  # as at the commit: the estimate goes out, the failure is logged
                log.warning("alert check of %s estimate %s failed: %s", est.structure, est.id, exc)
                alerts = []
        self.publisher.put(key(est.structure, "estimate"), est.to_json())
        for alert in alerts:
            self.publisher.put(key(est.structure, "alert"), dict(alert, estimate_id=est.id))
        return est.id

    def close(self, timeout: float = 3.0) -> None:
        """Abandon running jobs (their records wait for the next claim) and end every worker."""
        self.stop.set()
        self.heartbeat.cancel_all()
        self.modal.close()
        for t in self._threads:
            t.join(timeout)
        for w in self.workers:
            if w is not None:
                w.kill()
        self.heartbeat.close()

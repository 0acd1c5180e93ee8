"""An identification worker process: `python -m hysid_service.worker PARENT_PID JOB_FD RESULT_FD`.

It reads jobs from one pipe and writes their results to the other (hysid_service.jobs). It ends with its
service however the service ends: the kernel sends it SIGKILL when the service's thread that started it
exits (PR_SET_PDEATHSIG), and it exits when its parent changes or its job pipe closes.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
from multiprocessing.connection import Connection

PR_SET_PDEATHSIG = 1
READY = "ready"  # the worker's first message: its imports are done


def die_with_parent(parent: int) -> None:
    """SIGKILL when the parent goes (Linux), and a watch on the parent for where prctl is missing."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # the parent went before prctl took effect
        os._exit(1)

    def watch() -> None:
        while True:
            threading.Event().wait(0.5)
            if os.getppid() != parent:
                os._exit(1)
    threading.Thread(target=watch, daemon=True, name="hysid-parent-watch").start()


def main(argv: list[str], identifies: bool = True) -> int:
    """The worker's loop; `identifies`: it folds records (its fitting code imported ahead, so that it is ready
    warm), else it makes modal estimates only (hysid_service.modal_worker)."""
    parent, job_fd, result_fd = (int(a) for a in argv[:3])
    die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the service, which ends its workers
    if identifies:
        import hysid.identification  # noqa: F401  (sequential imports it at the first fit: a worker is ready warm)
    from hysid.blas import hold_single_threaded_blas
    hold_single_threaded_blas()  # its fits and modal estimates are small matrices, one record at a time
    from hysid_service.jobs import JobResult, run_job  # after the watch: imports take a second
    jobs, results = Connection(job_fd, writable=False), Connection(result_fd, readable=False)
    results.send(READY)
    while True:
        try:
            job = jobs.recv()
        except (EOFError, OSError):
            return 0
        try:
            results.send(run_job(job))
        except Exception as exc:  # the job's failure is its record's, reported; the worker goes on
            results.send(JobResult(error=f"{type(exc).__name__}: {exc}"))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""The modal worker process: `python -m hysid_service.modal_worker PARENT_PID JOB_FD RESULT_FD`, the worker's loop
(hysid_service.worker) without the fitting code, under its own name: ps, and an operator, tell it from the
identification workers."""

from __future__ import annotations

import sys

from hysid_service.worker import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:], identifies=False))

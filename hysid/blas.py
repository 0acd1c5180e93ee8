"""BLAS held to one thread around hysid's small matrices (samples x parameters, a few hundred columns at most):
threaded BLAS gains nothing on them, and its idle threads spin on the cores the FMU threads need."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager
from functools import cache, wraps
from typing import TypeVar

from threadpoolctl import ThreadpoolController


@cache
def _controller() -> ThreadpoolController:
    # one scan of the loaded libraries per process: threadpool_limits scans them on every call (3 ms, once per
    # fit: 2 % of a monitored record's CPU). scipy's own OpenBLAS is loaded first, so that the scan finds it
    import scipy.linalg  # noqa: F401
    return ThreadpoolController()


def single_threaded_blas() -> AbstractContextManager:
    """A context in which every BLAS that numpy and scipy load runs on one thread."""
    return _controller().limit(limits=1, user_api="blas")


T = TypeVar("T")


def single_threaded(fn: Callable[..., T]) -> Callable[..., T]:
    """fn run in single_threaded_blas (the controller is made at the first call, not at import)."""
    @wraps(fn)
    def call(*args, **kwargs) -> T:
        with single_threaded_blas():
            return fn(*args, **kwargs)
    return call


def hold_single_threaded_blas() -> None:
    """BLAS on one thread for the rest of the process: a worker whose every matrix is small (an identification
    worker). A BLAS call outside single_threaded_blas wakes threaded BLAS's threads, which then spin: scipy's expm of
    a 4 x 4 matrix was followed by 100 ms of the process's CPU time in the 200 ms after it (hysid.covariates)."""
    _controller().limit(limits=1, user_api="blas")

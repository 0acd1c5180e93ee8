"""scipy's least squares on a function that gives its residual and Jacobian together (and anything else the caller
wants from the same evaluation): scipy asks for the two at one point apart, and each point is evaluated once."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy import optimize


def least_squares(evaluate: Callable[[np.ndarray], tuple], x0: np.ndarray, bounds: tuple[np.ndarray, np.ndarray],
                  max_nfev: int) -> tuple[optimize.OptimizeResult, tuple]:
    """The trust-region fit of `evaluate(x) -> (residual, jacobian, ...)` from x0 within bounds, and the evaluation
    at its solution."""
    cache: dict[bytes, tuple] = {}

    def at(x: np.ndarray) -> tuple:
        key = np.asarray(x, float).tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = evaluate(x)
        return cache[key]

    fit = optimize.least_squares(lambda x: at(x)[0], x0, jac=lambda x: at(x)[1], bounds=bounds, method="trf",
                                 x_scale=1.0, max_nfev=max_nfev)
    return fit, at(fit.x)

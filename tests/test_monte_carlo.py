"""The Bayesian Monte Carlo study and the sequential study (bench/) as slow tests: `pytest -m slow`."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))


@pytest.mark.slow
def test_monte_carlo_honesty():
    """100 seeds per noise level: the 95 % band of a calibrated parameter's RMS z over 100 seeds is about
    0.86-1.14, well inside the 0.8-1.25 asked (over 30 seeds it is 0.74-1.25: one parameter in 14 falls
    outside by chance more often than not)."""
    from monte_carlo import run
    assert run(seeds=100, noises=[0.05, 0.10], workers=2)


@pytest.mark.slow
def test_sequential_study():
    from sequential import part_a, part_b, part_c

    from hysid.identification import Options
    opts = Options(workers=2)
    assert part_a(10, 20, opts) and part_b(5, opts) and part_c(200, opts)

"""The Monte Carlo study (bench/monte_carlo.py) as a slow test: `pytest -m slow`."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))


@pytest.mark.slow
def test_monte_carlo_honesty():
    from monte_carlo import run
    assert run(seeds=30, starts=20, workers=2)

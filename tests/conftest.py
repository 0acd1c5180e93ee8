"""Shared fixtures: a private FMU cache, the FMUs of both FMI versions, the 4 s El Centro record."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


def pytest_configure(config):
    # build into a private cache so that the tests exercise the build, not a stale copy
    if "HYSID_CACHE" not in os.environ:
        import tempfile
        os.environ["HYSID_CACHE"] = tempfile.mkdtemp(prefix="hysid-test-cache-")


@pytest.fixture(scope="session")
def record():
    from hysid import el_centro
    return el_centro(4.0)


@pytest.fixture(scope="session")
def fmus(tmp_path_factory) -> dict[int, Path]:
    """The paper building's FMU for FMI 2 and FMI 3."""
    from hysid.fmubuild import build_fmu
    d = tmp_path_factory.mktemp("fmus")
    return {v: build_fmu(fmi=v, out=d / f"IsolatedShearBuilding_fmi{v}.fmu") for v in (2, 3)}


@pytest.fixture(scope="session")
def sim():
    from hysid import Simulator
    with Simulator(5) as s:
        yield s


def as_params(building) -> dict[str, np.ndarray]:
    """The building as the reference model's parameter dict."""
    return {k: np.asarray(v, float) for k, v in building.to_dict().items()}

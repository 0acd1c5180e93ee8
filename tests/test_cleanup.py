"""What the service's workers keep and leave: no unzipped FMU left by a refused Simulator, a bounded
cache of loaded FMUs per worker."""

from __future__ import annotations

import tempfile

import pytest

from hysid import Simulator
from hysid.building import BuildingError
from hysid.fmubuild import cached_fmu


@pytest.mark.parametrize("levels, outputs", [(5, None), (3, ["a[1]", "q[2]"])])
def test_refused_simulator_leaves_no_unzipped_fmu(tmp_path, monkeypatch, levels, outputs):
    """An FMU of the wrong size, or an unknown output, is refused after the unzip: the unzipped copy goes."""
    fmu = cached_fmu(3, 2)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where fmpy.extract unzips
    with pytest.raises(BuildingError):
        Simulator(levels, fmu=fmu, outputs=outputs)
    assert list(tmp_path.iterdir()) == []
    with Simulator(3, fmu=fmu) as sim:  # the same place is used and cleaned when it works
        assert len(list(tmp_path.iterdir())) == 1 and sim.levels == 3
    assert list(tmp_path.iterdir()) == []


def test_worker_keeps_a_bounded_number_of_loaded_fmus(tmp_path, monkeypatch):
    from hysid_service import jobs
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.setattr(jobs, "_simulators", type(jobs._simulators)())
    kept = jobs.SIMULATORS_KEPT
    sims = [jobs.simulator(3, [f"a[{i % 3 + 1}]", f"x[{i // 3 + 1}]"]) for i in range(kept + 3)]
    assert len(jobs._simulators) == kept and len(list(tmp_path.iterdir())) == kept
    assert all(s.fmu is None for s in sims[:3]) and all(s.fmu is not None for s in sims[3:])
    assert jobs.simulator(3, ["a[1]", "x[2]"]) is sims[3]  # reused, not loaded again
    for s in sims:
        s.close()

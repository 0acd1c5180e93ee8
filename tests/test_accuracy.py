"""The FMU against an independent DOP853 integration of the same equations (rtol 1e-10)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import as_params
from reference import reference_response, relative_rms

from hysid import Building, Simulator


def _n1_yielding() -> Building:
    b = Building.yielding()
    b.n[0] = 1.0
    b.beta[0] = b.gamma[0] = 50.0  # yield displacement A/(beta+gamma) = 1 cm, as for n = 2
    return b


def _three_levels_two_nonlinear() -> Building:
    b = Building.paper(3)
    b.alpha[1], b.beta[1], b.gamma[1] = 0.5, 3000.0, 1000.0
    b.beta[0] = b.gamma[0] = 5000.0
    return b


CASES = {
    "paper": Building.paper,
    "yielding": Building.yielding,
    "yielding, n = 1": _n1_yielding,
    "3 levels, two Bouc-Wen stories": _three_levels_two_nonlinear,
    "8 levels": lambda: Building.yielding(8),
}


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("fmi", [2, 3])
def test_cosimulation_matches_reference(case, fmi, record):
    building = CASES[case]()
    ref = reference_response(as_params(building), record.ag, record.dt)
    with Simulator(building.levels, fmi) as sim:
        r = sim.run(building, record)
    for i in range(building.levels):
        err = relative_rms(r[f"a[{i + 1}]"], ref["a"][:, i])
        assert err <= 1e-6, f"a[{i + 1}]: relative RMS error {err:.2e}"
    # the states and the restoring force too, for a story that yields
    assert relative_rms(r["z[1]"], ref["z"][:, 0]) <= 1e-6
    assert relative_rms(r["fs[1]"], ref["fs"][:, 0]) <= 1e-6
    assert relative_rms(r[f"x[{building.levels}]"], ref["x"][:, -1]) <= 1e-6


def test_hold_input_is_not_the_model(sim, record):
    """Holding ag over each step is a different (wrong) input: the error it makes is large."""
    b = Building.paper()
    ref = reference_response(as_params(b), record.ag, record.dt)
    held = sim.run(b, record, interpolation="hold")
    err = min(relative_rms(held[f"a[{i + 1}]"], ref["a"][:, i]) for i in range(5))
    assert err > 0.05


def test_accuracy_converges_with_hmax(sim, record):
    """RK4 error falls as the internal step shrinks: with the n = 1 kinks at every velocity reversal
    the order is about 2 over 2e-3 .. 1.25e-4 s, erratic from one halving to the next."""
    b = _n1_yielding()
    ref = reference_response(as_params(b), record.ag, record.dt)
    errs = [relative_rms(sim.run(b, record, hmax=h)["a[1]"], ref["a"][:, 0]) for h in (2e-3, 1.25e-4)]
    order = np.log(errs[0] / errs[1]) / np.log(16.0)
    assert order >= 1.5, f"observed order {order:.2f}"


def test_outputs_at_samples_only_depend_on_state(sim, record):
    """a[i] = (f[i+1] - f[i]) / m[i]: independent of ag, so the first sample reads zero at rest."""
    r = sim.run(Building.paper(), record)
    assert np.all(r.values[0] == 0.0)
    assert record.ag[0] != 0.0

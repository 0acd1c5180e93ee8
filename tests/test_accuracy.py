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


def test_fourth_order_at_the_kinks(sim, record):
    """With the steps split where a drift rate or z changes sign, RK4 keeps its fourth order on the
    n = 1 isolator, whose law kinks at every velocity reversal (about 16x per halving of hmax); the
    reference restarts at the same kinks, so that its own error (~1e-11) is far below."""
    b = _n1_yielding()
    ref = reference_response(as_params(b), record.ag, record.dt, rtol=1e-12, atol=1e-15, kinks=True)
    errs = [relative_rms(sim.run(b, record, hmax=h)["a[1]"], ref["a"][:, 0]) for h in (5e-3, 2.5e-3, 1.25e-3)]
    for coarse, fine in zip(errs, errs[1:]):
        assert 13 < coarse / fine < 19, f"errors {errs}: not fourth order"
    assert errs[-1] < 1e-6


def test_outputs_at_samples_only_depend_on_state(sim, record):
    """a[i] = (f[i+1] - f[i]) / m[i]: independent of ag, so the first sample reads zero at rest."""
    r = sim.run(Building.paper(), record)
    assert np.all(r.values[0] == 0.0)
    assert record.ag[0] != 0.0

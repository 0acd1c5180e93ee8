"""The FMU against an independent DOP853 integration of the same equations: the buildings tuned before,
the accuracy grid of co-simulation's step control (tests/accuracy_grid.py: its share QUICK here, the
whole grid as a slow test), and how the error follows the tolerance."""

from __future__ import annotations

import numpy as np
import pytest
from accuracy_grid import CASES, QUICK, error, reference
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


BUILDINGS = {
    "paper": Building.paper,
    "yielding": Building.yielding,
    "yielding, n = 1": _n1_yielding,
    "3 levels, two Bouc-Wen stories": _three_levels_two_nonlinear,
    "8 levels": lambda: Building.yielding(8),
}


# FMI 3's co-simulation steps through the same C as FMI 2's (fmu/): every case on FMI 2, two on FMI 3
@pytest.mark.parametrize("fmi, case", [(2, c) for c in BUILDINGS] + [(3, "yielding, n = 1"), (3, "8 levels")])
def test_cosimulation_matches_reference(case, fmi, record):
    building = BUILDINGS[case]()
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


def _grid_case(case) -> None:
    acc = [f"a[{i + 1}]" for i in range(case.levels)]
    with Simulator(case.levels, outputs=acc) as sim:
        values = sim.run(case.building(), case.ground_motion()).values
    err = error(values, reference(case))
    assert err <= 1e-6, f"{case.name}: relative RMS error {err:.2e} at the default settings"


@pytest.mark.parametrize("case", QUICK, ids=lambda c: c.name)
def test_accuracy_grid_share(case):
    """The default settings hold 1e-6 on the grid's share for the default suite: a yielding n = 1
    isolator, beta + gamma = 1e4 with gamma < 0 at 1.5 g, n = 1.5 under a multisine, 8 levels."""
    _grid_case(case)


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_accuracy_grid(case):
    """Every case of the grid (tests/accuracy_grid.py) within 1e-6 at the default settings."""
    _grid_case(case)


def test_hold_input_is_not_the_model(sim, record):
    """Holding ag over each step is a different (wrong) input: the error it makes is large."""
    b = Building.paper()
    ref = reference_response(as_params(b), record.ag, record.dt)
    held = sim.run(b, record, interpolation="hold")
    err = min(relative_rms(held[f"a[{i + 1}]"], ref["a"][:, i]) for i in range(5))
    assert err > 0.05


def _hard_yielding(record):
    """A hard-yielding n = 1.5 isolator (alpha 0.02, beta = gamma = 5000 m^-1.5) under El Centro at 1.5 g:
    the stiffness of its law, 1.5 (beta + gamma) |z|^0.5 |d'|, holds the explicit step."""
    b = Building.paper()
    b.alpha[0], b.beta[0], b.gamma[0], b.n[0] = 0.02, 5000.0, 5000.0, 1.5
    return b, record.scaled(1.5 * 9.80665 / np.abs(record.ag).max())


def test_error_follows_the_tolerance(sim, record):
    """The error falls with the tolerance (by more than 10x per factor 100), to below 1e-9 at 1e-10,
    with more internal steps; the reference restarts at the kinks, so that its own error (~1e-11) is
    far below."""
    b, strong = _hard_yielding(record)
    ref = reference_response(as_params(b), strong.ag, strong.dt, rtol=1e-12, atol=1e-15, kinks=True)
    errors, steps = [], []
    for tolerance in (1e-4, 1e-6, 1e-8, 1e-10):
        r = sim.run(b, strong, tolerance=tolerance)
        errors.append(max(relative_rms(r[f"a[{i + 1}]"], ref["a"][:, i]) for i in range(5)))
        steps.append(sim.internal_steps)
    assert all(coarse > 10 * fine for coarse, fine in zip(errors, errors[1:])), errors
    assert errors[-1] < 1e-9, errors
    assert steps == sorted(steps) and steps[0] < steps[-1], steps


def _all_n1(record):
    """Building.yielding() with every n = 1: the isolator yields at 0.1 mm (beta = gamma = 5000 m^-1)."""
    b = Building.yielding()
    b.n[:] = 1.0
    return b, record


def _explicit_steps(b: Building, record) -> float:
    """The internal steps that explicit stepping's stability alone needs along the reference solution: the
    integral of the law's stiffness |d z' / d z| = n |beta s sigma + gamma| |d'| |z|^(n-1) (its largest story)
    over DOP853's stable h lambda (5.5, fmu/integrator.c), read at the record's samples."""
    p = as_params(b)
    ref = reference_response(p, record.ag, record.dt, rtol=1e-12, atol=1e-15, kinks=True)
    rate = np.diff(np.c_[np.zeros(len(ref["v"])), ref["v"]], axis=1)
    z = ref["z"]
    stiffness = p["n"] * np.abs(p["beta"] * np.sign(rate) * np.sign(z) + p["gamma"]) * np.abs(rate) \
        * np.abs(z) ** (p["n"] - 1)
    return float(np.trapezoid(stiffness.max(axis=1), dx=record.dt) / 5.5)


def test_the_laws_stiffness_does_not_hold_the_step(sim, record):
    """The stiffness of a yielding Bouc-Wen law no longer holds the step: its z is taken in the coordinates of
    its linear part where it runs near its saturation (rk_step), and on the isolator with every n = 1 the steps
    are fewer than explicit stepping's stability alone needs (437 against 671; 878 before), within 1e-6; the
    paper's nearly linear building takes about one internal step per 0.02 s sample."""
    sim.run(Building.paper(), record)
    smooth = sim.internal_steps
    assert record.ag.size - 1 <= smooth < 1.5 * (record.ag.size - 1), smooth
    b, motion = _all_n1(record)
    r = sim.run(b, motion)
    steps = sim.internal_steps
    ref = reference_response(as_params(b), motion.ag, motion.dt, rtol=1e-12, atol=1e-15, kinks=True)
    assert max(relative_rms(r[f"a[{i + 1}]"], ref["a"][:, i]) for i in range(5)) <= 1e-6
    assert steps < _explicit_steps(b, motion), (steps, _explicit_steps(b, motion))


def test_response_is_smooth_in_n_at_1(sim, record):
    """n = 1 gets no method of its own: on the stiff n = 1 isolator (beta = gamma = 5000 m^-1) forward
    differences in n at n = 1 at 1e-7, 1e-6 and 1e-5 agree with one another (a jump at n = 1 of the
    response, even at 1e-9 of it, would part them by its size over the step)."""
    b = Building.yielding()
    b.n[0] = 1.0
    base = sim.run(b, record).values
    slopes = [(sim.run(b.with_values({"n[1]": 1.0 + h}), record).values - base) / h for h in (1e-7, 1e-6, 1e-5)]
    for coarse, fine in zip(slopes, slopes[1:]):
        assert np.linalg.norm(coarse - fine) <= 1e-4 * np.linalg.norm(fine)


def test_outputs_at_samples_only_depend_on_state(sim, record):
    """a[i] = (f[i+1] - f[i]) / m[i]: independent of ag, so the first sample reads zero at rest."""
    r = sim.run(Building.paper(), record)
    assert np.all(r.values[0] == 0.0)
    assert record.ag[0] != 0.0

"""Importer-side helpers for the tests: run an FMU as Model Exchange with fmpy's CVode, ag(t) a cubic
spline through the samples (scipy's, not-a-knot: hysid's default) or linear."""

from __future__ import annotations

import fmpy
import numpy as np
from fmpy.fmi2 import FMU2Model
from fmpy.fmi3 import FMU3Model
from fmpy.sundials import CVodeSolver
from scipy.interpolate import CubicSpline


class _NoInput:
    """fmpy's CVode applies inputs only in its root function; ours are set with the time instead."""

    def apply(self, t, **kwargs):
        pass


def simulate_me(path, building, record, outputs, rtol=1e-10, input="cubic"):
    """Integrate the FMU as Model Exchange with fmpy's CVode; ag(t) set with the time, by `input`."""
    unzipdir = fmpy.extract(str(path))
    md = fmpy.read_model_description(unzipdir)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmi3 = md.fmiVersion.startswith("3")
    fmu = (FMU3Model if fmi3 else FMU2Model)(guid=md.guid, modelIdentifier=md.modelExchange.modelIdentifier,
                                              unzipDirectory=unzipdir)
    fmu.instantiate()
    params = building.parameters()
    refs = [vr[n] for n in params]
    if fmi3:
        fmu.enterInitializationMode(startTime=record.t0)
        fmu.setFloat64(refs, list(params.values()))
        fmu.exitInitializationMode()
        fmu.updateDiscreteStates()
        set_real, get_real, get_dx = fmu.setFloat64, fmu.getFloat64, fmu.getContinuousStateDerivatives
    else:
        fmu.setupExperiment(startTime=record.t0)
        fmu.enterInitializationMode()
        fmu.setReal(refs, list(params.values()))
        fmu.exitInitializationMode()
        fmu.newDiscreteStates()
        set_real, get_real, get_dx = fmu.setReal, fmu.getReal, fmu.getDerivatives
    fmu.enterContinuousTimeMode()
    t_rec, ag = record.t, record.ag
    spline = CubicSpline(t_rec, ag, bc_type="not-a-knot")

    def set_time(t):
        fmu.setTime(t)
        set_real([vr["ag"]], [float(spline(t) if input == "cubic" else np.interp(t, t_rec, ag))])

    solver = CVodeSolver(nx=3 * building.levels, nz=0, get_x=fmu.getContinuousStates,
                         set_x=fmu.setContinuousStates, get_dx=get_dx, get_z=fmu.getEventIndicators,
                         get_nominals=fmu.getNominalsOfContinuousStates, set_time=set_time, input=_NoInput(),
                         startTime=record.t0, maxStep=record.dt, relativeTolerance=rtol, maxNumSteps=100000)
    out_refs = [vr[o] for o in outputs]
    rows = [get_real(out_refs)]
    for k in range(t_rec.size - 1):
        _, _, t = solver.step(t_rec[k], t_rec[k + 1])
        set_time(t)
        rows.append(get_real(out_refs))
    fmu.terminate()
    fmu.freeInstance()
    return np.array(rows)

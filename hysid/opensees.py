"""The building simulated by a finite-element engine, OpenSees (openseespy): the same shear building as a
stick of nodes joined by zeroLength story elements, integrated by OpenSees' own Newmark scheme, for data
that hysid's model did not make.

DESIGN.md's Bouc-Wen story and OpenSees' `uniaxialMaterial BoucWen` (Haukaas & Der Kiureghian, its
SRC/material/uniaxial/BoucWenMaterial.cpp) are the same law with the same names:

    OpenSees  f = alpha*ko*u + (1 - alpha)*ko*z
              z' = u' * (Ao - |z|^n * (gamma + beta*sgn(u'*z)))
                 = Ao*u' - beta*|u'|*|z|^(n-1)*z - gamma*u'*|z|^n          (DESIGN.md's law)

so alpha -> alpha, k -> ko, n -> n, beta -> beta, gamma -> gamma, A -> Ao, and deltaA = deltaNu =
deltaEta = 0 (no degradation); z has units of length in both. Mind the argument order, which puts gamma
before beta: `BoucWen tag alpha ko n gamma beta Ao deltaA deltaNu deltaEta tol maxIter`. What differs is
the integration: OpenSees solves z over each step by backward Euler in the drift increment (Newton on
z_(j+1) - z_j = Phi(z_(j+1)) * du), first order in the step, while the FMU integrates z with the state.
A linear story (alpha = 1) is an `Elastic` material. The damper c of every story is `Viscous c 1` in
parallel (`Parallel`) with its spring, in one zeroLength element per story.
"""

from __future__ import annotations

import math
import threading

import numpy as np
from scipy.interpolate import CubicSpline

from hysid.building import Building
from hysid.records import GroundMotion

#: Newmark's average acceleration (trapezoidal) rule: unconditionally stable, second order, no numerical
#: damping; its period error (omega*h)^2/12 is what remains on a linear building
NEWMARK_GAMMA, NEWMARK_BETA = 0.5, 0.25
#: the most analysis steps one run may take (each costs a few tens of microseconds)
MAX_STEPS = 2_000_000
#: openseespy is one model per process: one run at a time
_LOCK = threading.Lock()


class OpenSeesError(RuntimeError):
    """OpenSees is missing or refused the model or a step; the message says which."""


def unavailable() -> str | None:
    """Why openseespy cannot be used here (its import's error), or None when it can."""
    try:
        import openseespy.opensees  # noqa: F401
    except (ImportError, RuntimeError) as exc:  # openseespy raises RuntimeError when its libraries are missing
        cause = f" ({exc.__cause__})" if exc.__cause__ else ""
        return (f"openseespy cannot be imported: {exc}{cause}; pip install openseespy "
                "(on Debian it needs apt-get install libblas3 liblapack3)")
    return None


def _opensees():
    reason = unavailable()
    if reason:
        raise OpenSeesError(reason)
    import openseespy.opensees as ops
    return ops


def ground_at(record: GroundMotion, times: np.ndarray, input: str) -> np.ndarray:
    """ag at `times` (from the record's start) as the FMU reconstructs it: the not-a-knot cubic spline
    through the samples ("cubic") or straight lines ("linear")."""
    t = record.dt * np.arange(record.ag.size)
    if input == "cubic":
        return CubicSpline(t, record.ag, bc_type="not-a-knot")(times)
    if input == "linear":
        return np.interp(times, t, record.ag)
    raise ValueError(f"input must be 'cubic' or 'linear', not {input!r}")


def substeps(record: GroundMotion, step: float) -> int:
    """Analysis steps per sample interval: the fewest that make each no longer than `step`."""
    if not (math.isfinite(step) and step > 0):
        raise ValueError(f"the analysis step must be a positive number of seconds, not {step}")
    count = max(1, math.ceil(record.dt / step * (1 - 1e-12)))
    if count * (record.ag.size - 1) > MAX_STEPS:
        raise ValueError(f"{count * (record.ag.size - 1)} analysis steps asked; at most {MAX_STEPS} are allowed")
    return count


def _build(ops, building: Building, tolerance: float) -> None:
    """The stick: node 0 the ground (fixed), node i level i with its mass, element i story i."""
    ops.wipe()
    ops.model("basic", "-ndm", 1, "-ndf", 1)
    ops.node(0, 0.0)
    ops.fix(0, 1)
    for i in range(building.levels):
        ops.node(i + 1, 0.0)
        ops.mass(i + 1, float(building.m[i]))
        spring, damper, story = 3 * i + 1, 3 * i + 2, 3 * i + 3
        if building.alpha[i] < 1.0:
            ops.uniaxialMaterial("BoucWen", spring, float(building.alpha[i]), float(building.k[i]),
                                 float(building.n[i]), float(building.gamma[i]), float(building.beta[i]),
                                 float(building.A[i]), 0.0, 0.0, 0.0, tolerance, 100)
        else:
            ops.uniaxialMaterial("Elastic", spring, float(building.k[i]))
        ops.uniaxialMaterial("Viscous", damper, float(building.c[i]), 1.0)
        ops.uniaxialMaterial("Parallel", story, spring, damper)
        ops.element("zeroLength", i + 1, i, i + 1, "-mat", story, "-dir", 1)


def opensees_response(building: Building, record: GroundMotion, step: float = 1e-3, input: str = "cubic",
                      tolerance: float = 1e-12) -> dict[str, np.ndarray]:
    """Absolute floor accelerations {"a[1]": ..., ...} at the record's samples, computed by OpenSees.

    Newmark average acceleration at a step of at most `step` seconds (an equal number of steps per
    sample interval); `UniformExcitation` with ag given at every analysis step as the FMU reconstructs it
    (`input`, see ground_at), so that the engines differ only in how they integrate; Newton iterations to
    a displacement increment of `tolerance` m (and the Bouc-Wen material's own z iteration likewise). The
    levels start at rest with the relative acceleration -ag(0) that rest implies. The absolute
    acceleration is OpenSees' relative nodal acceleration plus ag. Raises OpenSeesError when openseespy
    is missing or a step does not converge.
    """
    per_interval = substeps(record, step)
    h = record.dt / per_interval
    ag = ground_at(record, h * np.arange((record.ag.size - 1) * per_interval + 1), input)
    ops = _opensees()
    levels = range(1, building.levels + 1)
    out = np.empty((record.ag.size, building.levels))
    with _LOCK:
        try:
            _build(ops, building, tolerance)
            # one value past the end: the last step's time, summed step by step, may land a hair beyond the
            # last value, where a Path series gives 0
            ops.timeSeries("Path", 1, "-dt", h, "-values", *ag.tolist(), float(ag[-1]))
            ops.pattern("UniformExcitation", 1, 1, "-accel", 1)
            for i in levels:
                ops.setNodeAccel(i, 1, -float(ag[0]), "-commit")
            ops.constraints("Plain")
            ops.numberer("Plain")
            ops.system("FullGeneral")
            ops.test("NormDispIncr", tolerance, 100)
            ops.algorithm("Newton")
            ops.integrator("Newmark", NEWMARK_GAMMA, NEWMARK_BETA)
            ops.analysis("Transient")
            out[0] = 0.0  # at rest: no story force, so no absolute acceleration
            for j in range(1, ag.size):
                if ops.analyze(1, h) != 0:
                    raise OpenSeesError(f"OpenSees did not converge at t = {j * h:g} s of "
                                        f"{record.name or 'the record'} (step {h:g} s)")
                if j % per_interval == 0:
                    out[j // per_interval] = [ops.nodeAccel(i, 1) + ag[j] for i in levels]
        finally:
            ops.wipe()
    return {f"a[{i}]": out[:, i - 1].copy() for i in levels}

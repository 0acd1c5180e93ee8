"""The Modelica twin: parses and flattens with pymoca, loads in rumoca, and pymoca's CasADi translation
integrated by CasADi reproduces the FMU."""

from __future__ import annotations

import numpy as np
import pytest
from reference import relative_rms
from scipy.interpolate import CubicSpline

from hysid import Building
from hysid.modelica import modelica_source

MODEL = "IsolatedShearBuilding.Building"


@pytest.fixture(scope="module")
def source() -> str:
    return modelica_source(Building.yielding())


def test_pymoca_parses_and_flattens(source):
    import pymoca.ast
    import pymoca.parser
    import pymoca.tree
    tree = pymoca.parser.parse(source)
    flat = pymoca.tree.flatten(tree, pymoca.ast.ComponentRef.from_string(MODEL))
    names = set(flat.classes[MODEL].symbols)
    for name in ("x", "v", "z", "a", "fs", "ag", "k", "alpha", "beta", "gamma", "n"):
        assert name in names


def test_rumoca_loads_without_unresolved_references(source):
    import rumoca
    assert rumoca.validate_source(source, model=MODEL) == []
    model = rumoca.Session().loads(source, model=MODEL)
    assert {"x", "v", "z"} <= set(model.states.names if hasattr(model.states, "names") else
                                  [str(s) for s in model.states])
    # the check can fail: compiling a reference to nothing is refused
    broken = source.replace("f[1] = c[1]*dd[1] + fs[1];", "f[1] = c[1]*dd[1] + fs[1] + nowhere;")
    with pytest.raises(rumoca.CompileError, match="unresolved"):
        rumoca.Session().loads(broken, model=MODEL)


def test_casadi_translation_reproduces_the_fmu(source, sim, record):
    import casadi as ca
    import pymoca.parser
    from pymoca.backends.casadi.generator import generate

    model = generate(pymoca.parser.parse(source), MODEL)
    X = ca.vertcat(*[s.symbol for s in model.states])
    DX = ca.vertcat(*[s.symbol for s in model.der_states])
    Z = ca.vertcat(*[s.symbol for s in model.alg_states])
    ag = ca.vertcat(*[s.symbol for s in model.inputs])
    residual = ca.vertcat(*model.equations)
    # parameters: their values from the source (some refer to others, hence the repeats)
    symbols = [p.symbol for p in model.parameters]
    values = [p.value if isinstance(p.value, ca.MX) else ca.MX(ca.DM(p.value)) for p in model.parameters]
    for _ in range(3):
        residual = ca.substitute([residual], symbols, values)[0]
    # ag over one sample interval: the cubic p0 + p1*t + p2*t^2 + p3*t^3 of scipy's not-a-knot spline
    # through the samples, the reconstruction the FMU is driven with by default
    t, p = ca.MX.sym("t"), ca.MX.sym("p", 4)
    residual = ca.substitute(residual, ag, p[0] + t * (p[1] + t * (p[2] + t * p[3])))
    # the DAE is index 1 and linear in the derivatives: solve it for them and the algebraic variables
    W = ca.vertcat(DX, Z)
    solve = ca.rootfinder("solve", "newton", {"x": W, "p": ca.vertcat(X, p, t), "g": residual},
                          {"abstol": 1e-7, "abstolStep": 1e-14, "max_iter": 50})
    w = solve(ca.DM.zeros(W.numel()), ca.vertcat(X, p, t))
    step = ca.integrator("step", "cvodes", {"x": X, "p": p, "t": t, "ode": w[:DX.numel()]}, 0.0, record.dt,
                         {"abstol": 1e-12, "reltol": 1e-10})
    names = [str(s.symbol) for s in model.alg_states]
    offset = DX.numel() + sum(s.symbol.numel() for s in model.alg_states[:names.index("a")])
    accel = ca.Function("accel", [X, p, t], [w[offset:offset + 5]])
    x = np.zeros(X.numel())
    rows = [np.zeros(5)]
    spline = CubicSpline(record.t, record.ag, bc_type="not-a-knot")
    for k in range(record.ag.size - 1):
        pk = spline.c[::-1, k]
        x = np.array(step(x0=x, p=pk)["xf"]).ravel()
        rows.append(np.array(accel(x, pk, record.dt)).ravel())
    a = np.array(rows)
    fmu = sim.run(Building.yielding(), record)
    for i in range(5):
        err = relative_rms(a[:, i], fmu[f"a[{i + 1}]"])
        assert err <= 1e-6, f"a[{i + 1}]: {err:.2e}"
    assert np.abs(a).max() > 1.0


def test_excitation_follows_the_runners_input(record):
    """With a record, the package holds Excitation (ag between samples as the runner gives it to the
    FMU) and Simulation (the building under it): both tools load it, and Excitation's cubic is
    scipy's not-a-knot spline through the samples."""
    import re

    import pymoca.ast
    import pymoca.parser
    import pymoca.tree
    import rumoca
    short = record.truncated(0.5)
    source = modelica_source(Building.yielding(), record=short)
    assert rumoca.validate_source(source, model="IsolatedShearBuilding.Simulation") == []
    flat = pymoca.tree.flatten(pymoca.parser.parse(source),
                               pymoca.ast.ComponentRef.from_string("IsolatedShearBuilding.Simulation"))
    assert "excitation.ag" in flat.classes["IsolatedShearBuilding.Simulation"].symbols
    table = source[source.index("parameter Real c[n, 4] = {"):source.index('"per interval')]
    c = np.array([[float(v) for v in row.split(",")] for row in re.findall(r"\{([^{}]+)\}", table)])
    spline = CubicSpline(short.t, short.ag, bc_type="not-a-knot")
    tau = 0.37 * short.dt
    modelica = c[:, 0] + tau * (c[:, 1] + tau * (c[:, 2] / 2 + tau * c[:, 3] / 6))
    assert np.allclose(modelica, spline(short.t[:-1] + tau), rtol=0, atol=1e-12 * np.abs(short.ag).max())
    linear = modelica_source(Building.yielding(), record=short, input="linear")
    assert "(linear)" in linear and "(cubic)" in source

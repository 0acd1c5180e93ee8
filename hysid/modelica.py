"""The Modelica twin of the FMU: a self-contained package with a Bouc-Wen story model and the building."""

from __future__ import annotations

from hysid.building import PARAMETER_ARRAYS, PARAMETER_DESCRIPTIONS, PARAMETER_UNITS, Building
from hysid.records import GroundMotion
from hysid.simulator import input_derivatives

PACKAGE = "IsolatedShearBuilding"
STORY_PARAMETERS = ("k", "c", "alpha", "beta", "gamma", "n", "A")


def story_equations(d: str, dd: str, z: str, f: str, fs: str, p: dict[str, str]) -> list[str]:
    """The three equations of a Bouc-Wen story (the same text serves the story model and the building)."""
    return [
        f"der({z}) = {p['A']}*{dd} - {p['beta']}*abs({dd})*abs({z})^({p['n']} - 1)*{z}"
        f" - {p['gamma']}*{dd}*abs({z})^{p['n']};",
        f"{fs} = {p['alpha']}*{p['k']}*{d} + (1 - {p['alpha']})*{p['k']}*{z};",
        f"{f} = {p['c']}*{dd} + {fs};",
    ]


def _story_model() -> list[str]:
    lines = ['  model BoucWenStory "One story: viscous damper in parallel with a Bouc-Wen spring"',
             '    parameter Real k(unit="N/m") = 200e3 "initial stiffness";',
             '    parameter Real c(unit="N.s/m") = 50 "viscous damping";',
             '    parameter Real alpha = 0.2 "post- to pre-yield stiffness ratio (1 = linear)";',
             '    parameter Real beta = 0.5 "Bouc-Wen beta [m^-n]";',
             '    parameter Real gamma = 0.5 "Bouc-Wen gamma [m^-n]";',
             '    parameter Real n = 2 "Bouc-Wen exponent";',
             '    parameter Real A = 1 "Bouc-Wen A";',
             '    input Real d(unit="m") "drift: displacement of the level above minus the level below";',
             '    input Real dd(unit="m/s") "drift rate";',
             '    Real z(unit="m", start=0, fixed=true) "hysteretic displacement";',
             '    output Real fs(unit="N") "restoring force without the viscous part";',
             '    output Real f(unit="N") "story force";',
             "  equation"]
    lines += ["    " + e for e in story_equations("d", "dd", "z", "f", "fs", {p: p for p in STORY_PARAMETERS})]
    return lines + ["  end BoucWenStory;"]


def _array(values) -> str:
    return "{" + ", ".join(repr(float(v)) for v in values) + "}"


def _excitation(record: GroundMotion, input: str) -> list[str]:
    """Model Excitation: the record's ag between samples as the runner gives it to the FMU."""
    d = input_derivatives(record, input)
    rows = ",\n      ".join(_array((a, *dk)) for a, dk in zip(record.ag, d))
    return [f'  model Excitation "{record.name or "record"}: ag between samples as hysid reconstructs it ({input})"',
            f'    parameter Real t0(unit="s") = {float(record.t0)!r} "time of the first sample";',
            f'    parameter Real dt(unit="s") = {float(record.dt)!r} "sample interval";',
            f"    parameter Integer n = {record.ag.size - 1} \"number of intervals\";",
            '    parameter Real c[n, 4] = {' + rows + '}',
            '      "per interval: ag and its derivatives of orders 1 to 3 at its start";',
            '    output Real ag(unit="m/s2") "ground acceleration";',
            "  protected",
            '    Integer k "the interval time is in";',
            '    Real tau(unit="s") "time since its start";',
            "  equation",
            "    k = min(max(integer((time - t0)/dt), 0), n - 1) + 1;",
            "    tau = time - t0 - (k - 1)*dt;",
            "    ag = c[k, 1] + tau*(c[k, 2] + tau*(c[k, 3]/2 + tau*c[k, 4]/6));",
            "  end Excitation;",
            '  model Simulation "The building under the record"',
            "    Building building;",
            "    Excitation excitation;",
            "  equation",
            "    building.ag = excitation.ag;",
            f"  annotation(experiment(StartTime={float(record.t0)!r}, StopTime={float(record.t0 + record.duration)!r},"
            f" Interval={float(record.dt)!r}));",
            "  end Simulation;"]


def modelica_source(building: Building, stop_time: float = 4.0, interval: float = 0.02,
                    record: GroundMotion | None = None, input: str = "cubic") -> str:
    """Modelica source of package IsolatedShearBuilding for `building` (same equations as the FMU).

    Model `Building` has the FMU's variable names (parameters m[i] .. A[i], input ag, outputs
    a[i], x[i], v[i], z[i], fs[i]); its stories are written out per level, which every Modelica
    tool, pymoca's CasADi backend included, translates alike. With a `record`, the package also
    holds `Excitation` (the record's ag between samples as hysid's runner gives it to the FMU:
    `input` "cubic", the not-a-knot spline, or "linear") and `Simulation` (the building under it).
    """
    N = building.levels
    lines = [f'package {PACKAGE} "Base-isolated shear building with Bouc-Wen stories, written by hysid"']
    lines += _story_model()
    lines += ['  model Building "Shear building; level 1 is the isolation layer, x relative to the ground"',
              f'    parameter Integer N = {N} "number of levels";']
    for name in PARAMETER_ARRAYS:
        unit = PARAMETER_UNITS[name]
        attr = f'(each unit="{unit}")' if unit not in ("1", "m^-n") else ""
        lines.append(f"    parameter Real {name}[N]{attr} = {_array(getattr(building, name))} "
                     f'"{PARAMETER_DESCRIPTIONS[name].replace(" i", "")}";')
    lines += [
        '    input Real ag(unit="m/s2") "ground acceleration";',
        '    output Real x[N](each unit="m", each start=0, each fixed=true) "displacement relative to the ground";',
        '    output Real v[N](each unit="m/s", each start=0, each fixed=true) "velocity relative to the ground";',
        '    output Real z[N](each unit="m", each start=0, each fixed=true) "hysteretic displacement of each story";',
        '    output Real a[N](each unit="m/s2") "absolute acceleration";',
        '    output Real fs[N](each unit="N") "restoring force of each story without the viscous part";',
        '    Real f[N](each unit="N") "story force";',
        '    Real d[N](each unit="m") "story drift";',
        '    Real dd[N](each unit="m/s") "story drift rate";',
        "  equation",
    ]
    for j in range(1, N + 1):
        below = f" - x[{j - 1}]" if j > 1 else ""
        below_v = f" - v[{j - 1}]" if j > 1 else ""
        above = f" + f[{j + 1}]" if j < N else ""
        p = {name: f"{name}[{j}]" for name in STORY_PARAMETERS}
        lines += [f"    // story {j}", f"    d[{j}] = x[{j}]{below};", f"    dd[{j}] = v[{j}]{below_v};"]
        lines += ["    " + e for e in story_equations(f"d[{j}]", f"dd[{j}]", f"z[{j}]", f"f[{j}]", f"fs[{j}]", p)]
        lines += [f"    der(x[{j}]) = v[{j}];",
                  f"    m[{j}]*der(v[{j}]) = -f[{j}]{above} - m[{j}]*ag;",
                  # the accelerometer reading, from the forces: like the FMU's a[i], it does not depend on ag
                  f"    m[{j}]*a[{j}] = -f[{j}]{above};"]
    lines += [f"  annotation(experiment(StartTime=0, StopTime={stop_time!r}, Interval={interval!r}));",
              "  end Building;"]
    if record is not None:
        lines += _excitation(record, input)
    lines.append(f"end {PACKAGE};")
    return "\n".join(lines) + "\n"

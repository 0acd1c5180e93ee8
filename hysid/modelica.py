"""The Modelica twin of the FMU: a self-contained package with a Bouc-Wen story model and the building."""

from __future__ import annotations

from hysid.building import PARAMETER_ARRAYS, PARAMETER_DESCRIPTIONS, PARAMETER_UNITS, Building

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


def modelica_source(building: Building, stop_time: float = 4.0, interval: float = 0.02) -> str:
    """Modelica source of package IsolatedShearBuilding for `building` (same equations as the FMU).

    Model `Building` has the FMU's variable names (parameters m[i] .. A[i], input ag, outputs
    a[i], x[i], v[i], z[i], fs[i]); its stories are written out per level, which every Modelica
    tool, pymoca's CasADi backend included, translates alike.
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
              "  end Building;", f"end {PACKAGE};"]
    return "\n".join(lines) + "\n"

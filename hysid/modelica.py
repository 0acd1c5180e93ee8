"""The Modelica twin of the FMU: a self-contained package with a Bouc-Wen story model and the building."""

from __future__ import annotations

from hysid.building import PARAMETER_ARRAYS, PARAMETER_DESCRIPTIONS, PARAMETER_UNITS, Building

PACKAGE = "IsolatedShearBuilding"

_STORY = '''  model BoucWenStory "Story joining two levels: viscous damper in parallel with a Bouc-Wen spring"
    parameter Real k(unit="N/m") "initial stiffness";
    parameter Real c(unit="N.s/m") "viscous damping";
    parameter Real alpha "post- to pre-yield stiffness ratio (1 = linear)";
    parameter Real beta "Bouc-Wen beta [m^-n]";
    parameter Real gamma "Bouc-Wen gamma [m^-n]";
    parameter Real n "Bouc-Wen exponent";
    parameter Real A = 1 "Bouc-Wen A";
    input Real d(unit="m") "story drift x_i - x_(i-1)";
    input Real dd(unit="m/s") "drift rate";
    Real z(unit="m", start=0, fixed=true) "hysteretic displacement";
    output Real fs(unit="N") "restoring force without the viscous part";
    output Real f(unit="N") "story force";
  equation
    der(z) = A*dd - beta*abs(dd)*abs(z)^(n - 1)*z - gamma*dd*abs(z)^n;
    fs = alpha*k*d + (1 - alpha)*k*z;
    f = c*dd + fs;
  end BoucWenStory;
'''


def _array(values) -> str:
    return "{" + ", ".join(repr(float(v)) for v in values) + "}"


def modelica_source(building: Building, stop_time: float = 4.0, interval: float = 0.02) -> str:
    """Modelica source of package IsolatedShearBuilding for `building` (same equations as the FMU)."""
    N = building.levels
    lines = [f'package {PACKAGE} "Base-isolated shear building with Bouc-Wen stories, written by hysid"',
             _STORY,
             '  model Building "Shear building; level 1 is the isolation layer, x relative to the ground"',
             f"    parameter Integer N = {N} \"number of levels\";"]
    for name in PARAMETER_ARRAYS:
        unit = PARAMETER_UNITS[name]
        attr = f'(each unit="{unit}")' if unit not in ("1", "m^-n") else ""
        lines.append(f'    parameter Real {name}[N]{attr} = {_array(getattr(building, name))} '
                     f'"{PARAMETER_DESCRIPTIONS[name].replace(" i", "")}";')
    lines += [
        '    input Real ag(unit="m/s2") "ground acceleration";',
        '    Real x[N](each unit="m", each start=0, each fixed=true) "displacement relative to the ground";',
        '    Real v[N](each unit="m/s", each start=0, each fixed=true) "velocity relative to the ground";',
        '    output Real a[N](each unit="m/s2") "absolute acceleration";',
        '    output Real z[N](each unit="m") "hysteretic displacement of each story";',
        '    output Real fs[N](each unit="N") "restoring force of each story without the viscous part";',
    ]
    for i in range(N):
        mods = ", ".join(f"{p}={p}[{i + 1}]" for p in ("k", "c", "alpha", "beta", "gamma", "n", "A"))
        lines.append(f'    BoucWenStory story{i + 1}({mods}) "story {i + 1}";')
    lines.append("  equation")
    for i in range(N):
        j = i + 1
        if j == 1:
            lines += ["    story1.d = x[1];", "    story1.dd = v[1];"]
        else:
            lines += [f"    story{j}.d = x[{j}] - x[{j - 1}];", f"    story{j}.dd = v[{j}] - v[{j - 1}];"]
    for i in range(N):
        j = i + 1
        above = f" + story{j + 1}.f" if j < N else ""
        lines += [f"    der(x[{j}]) = v[{j}];",
                  f"    m[{j}]*der(v[{j}]) = -story{j}.f{above} - m[{j}]*ag;",
                  # the accelerometer reading, written from the forces so that it does not depend on ag
                  f"    m[{j}]*a[{j}] = -story{j}.f{above};",
                  f"    z[{j}] = story{j}.z;",
                  f"    fs[{j}] = story{j}.fs;"]
    lines += [f'    annotation(experiment(StartTime=0, StopTime={stop_time!r}, Interval={interval!r}));',
              "  end Building;"]
    lines.append(f"end {PACKAGE};")
    return "\n".join(lines) + "\n"

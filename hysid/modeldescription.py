"""The FMU's modelDescription.xml (FMI 2.0 and 3.0) and buildDescription.xml, generated for N levels."""

from __future__ import annotations

from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

from hysid import __version__
from hysid.building import (
    OUTPUT_DESCRIPTIONS,
    OUTPUT_UNITS,
    PARAMETER_ARRAYS,
    PARAMETER_DESCRIPTIONS,
    PARAMETER_UNITS,
    Building,
)
from hysid.fmuconfig import (
    SENSITIVITY_OUTPUTS,
    config_number,
    log_categories,
    model_identifier,
    sensitivity_columns,
    sensitivity_name,
    value_references,
)

MODEL_IDENTIFIER = model_identifier()
LOG_CATEGORIES = log_categories()
#: the C files compiled into the FMU's binary for each FMI version
SOURCE_FILES = {v: ("model.c", "integrator.c", "instance.c", f"fmi{v}Functions.c") for v in (2, 3)}
#: the headers of fmu/ that the sources include
HEADER_FILES = ("config.h", "model.h", "integrator.h", "instance.h")

# SI base-unit exponents of the units the model uses
UNITS = {
    "kg": {"kg": 1}, "N/m": {"kg": 1, "s": -2}, "N.s/m": {"kg": 1, "s": -1}, "m": {"m": 1},
    "m/s": {"m": 1, "s": -1}, "m/s2": {"m": 1, "s": -2}, "m/s3": {"m": 1, "s": -3},
    "m/s4": {"m": 1, "s": -4}, "m/s5": {"m": 1, "s": -5},
    "N": {"kg": 1, "m": 1, "s": -2}, "s": {"s": 1},
}


def instantiation_token(levels: int) -> str:
    """The GUID / instantiation token of the FMU with `levels` levels (also written into levels.h)."""
    return f"{{5b3e7c1a-4f2d-4c8e-9a61-{levels:012d}}}"


@dataclass
class Variable:
    """One scalar variable of the model."""

    name: str
    vr: int
    causality: str
    variability: str
    description: str
    unit: str | None = None
    start: float | None = None
    initial: str | None = None
    derivative_of: Variable | None = None
    depends_on: tuple[Variable, ...] | None = None
    nominal: float | None = None


def model_variables(building: Building, vr: dict[str, int], numbers: dict[str, float], fmi: int) -> list[Variable]:
    """All variables in modelDescription order, with the dependencies of outputs and derivatives.

    `numbers` holds DEFAULT_TOLERANCE, DEFAULT_HMAX, DEFAULT_MAX_STEPS, NOMINAL_X and NOMINAL_V of fmu/config.h.
    """
    N = building.levels
    hmax = numbers["DEFAULT_HMAX"]
    time = Variable("time", vr["TIME"], "independent", "continuous", "simulation time", "s")
    ag = Variable("ag", vr["AG"], "input", "continuous", "ground acceleration", "m/s2", 0.0)
    out: list[Variable] = [time, ag]
    if fmi == 3:
        # FMI 3 has no input derivatives: those of ag at the communication point are inputs of their own
        for name, key, order, unit in (("dag", "DAG", "first", "m/s3"), ("d2ag", "D2AG", "second", "m/s4"),
                                       ("d3ag", "D3AG", "third", "m/s5")):
            out.append(Variable(name, vr[key], "input", "continuous",
                                f"{order} derivative of ag at the communication point: over the next step ag is"
                                " the Taylor polynomial of ag, dag, d2ag, d3ag (co-simulation); set after ag,"
                                " which resets them to 0", unit, 0.0))
    out += [Variable("tolerance", vr["TOLERANCE"], "parameter", "fixed",
                     "co-simulation's step control: the relative error aimed at per internal step (each state"
                     " against the largest magnitude it has reached)", None, numbers["DEFAULT_TOLERANCE"], "exact"),
            Variable("hmax", vr["HMAX"], "parameter", "fixed", "largest internal step of co-simulation", "s", hmax,
                     "exact"),
            Variable("maxSteps", vr["MAX_STEPS"], "parameter", "fixed",
                     "most internal steps of co-simulation from initialization on: a simulation that needs more is"
                     " refused", None, numbers["DEFAULT_MAX_STEPS"], "exact"),
            Variable("steps", vr["STEPS"], "local", "discrete",
                     "internal steps co-simulation has taken since initialization", None, 0.0, "exact")]
    columns = sensitivity_columns(N)
    for j in range(columns):
        out.append(Variable(f"sensitivityParameter[{j + 1}]", vr["SENSITIVITY"] + j, "parameter", "fixed",
                            f"the value reference of the parameter (m[i] .. A[i]) that column {j + 1} of the"
                            " sensitivities d<output>dp[i,j] is the derivative by; 0: column off (co-simulation"
                            " integrates the columns asked for with the state)", None, 0.0, "exact"))
    for name in PARAMETER_ARRAYS:
        unit = PARAMETER_UNITS[name]
        for i, value in enumerate(getattr(building, name)):
            out.append(Variable(f"{name}[{i + 1}]", vr[name.upper()] + i, "parameter", "fixed",
                                PARAMETER_DESCRIPTIONS[name].replace(" i", f" {i + 1}"),
                                unit if unit not in ("1", "m^-n") else None, float(value), "exact"))
    states: dict[str, list[Variable]] = {}
    for name in ("x", "v", "z"):
        states[name] = [Variable(f"{name}[{i + 1}]", vr[name.upper()] + i, "output", "continuous",
                                 OUTPUT_DESCRIPTIONS[name].replace(" i", f" {i + 1}"), OUTPUT_UNITS[name], 0.0,
                                 "exact", nominal=numbers["NOMINAL_V" if name == "v" else "NOMINAL_X"])
                        for i in range(N)]
    x, v, z = states["x"], states["v"], states["z"]

    def near(arr: list[Variable], lo: int, hi: int) -> list[Variable]:
        return [arr[j] for j in range(max(lo, 0), min(hi, N - 1) + 1)]

    acc = [Variable(f"a[{i + 1}]", vr["ACC"] + i, "output", "continuous",
                    OUTPUT_DESCRIPTIONS["a"].replace(" i", f" {i + 1}"), "m/s2",
                    depends_on=tuple(near(x, i - 1, i + 1) + near(v, i - 1, i + 1) + near(z, i, i + 1)))
           for i in range(N)]
    fs = [Variable(f"fs[{i + 1}]", vr["FS"] + i, "output", "continuous",
                   OUTPUT_DESCRIPTIONS["fs"].replace(" i", f" {i + 1}"), "N",
                   depends_on=tuple(near(x, i - 1, i) + [z[i]])) for i in range(N)]
    for i in range(N):
        x[i].depends_on = (x[i],)
        v[i].depends_on = (v[i],)
        z[i].depends_on = (z[i],)
    out += acc + x + v + z + fs
    der = []
    for i in range(N):
        der.append(Variable(f"der(x[{i + 1}])", vr["DER_X"] + i, "local", "continuous",
                            f"velocity of level {i + 1}", "m/s", derivative_of=x[i], depends_on=(v[i],)))
    for i in range(N):
        der.append(Variable(f"der(v[{i + 1}])", vr["DER_V"] + i, "local", "continuous",
                            f"relative acceleration of level {i + 1}", "m/s2", derivative_of=v[i],
                            depends_on=tuple([ag] + near(x, i - 1, i + 1) + near(v, i - 1, i + 1)
                                             + near(z, i, i + 1))))
    for i in range(N):
        der.append(Variable(f"der(z[{i + 1}])", vr["DER_Z"] + i, "local", "continuous",
                            f"rate of the hysteretic displacement of story {i + 1}", "m/s", derivative_of=z[i],
                            depends_on=tuple(near(v, i - 1, i) + [z[i]])))
    sens = [Variable(sensitivity_name(f"{array}[{i + 1}]", j + 1), vr[base] + 1000 * i + j, "local", "continuous",
                     f"d {array}[{i + 1}] / d (the parameter whose value reference is sensitivityParameter[{j + 1}]),"
                     " co-simulation only", depends_on=())
            for array, base in SENSITIVITY_OUTPUTS.items() for i in range(N) for j in range(columns)]
    return out + der + sens


def _units_xml(variables: list[Variable]) -> list[str]:
    used = sorted({v.unit for v in variables if v.unit})
    lines = ["  <UnitDefinitions>"]
    for unit in used:
        exps = " ".join(f'{k}="{e}"' for k, e in UNITS[unit].items())
        lines.append(f'    <Unit name="{unit}"><BaseUnit {exps}/></Unit>')
    lines.append("  </UnitDefinitions>")
    return lines


def _header(fmi: int, building: Building) -> list[str]:
    token_attr = "guid" if fmi == 2 else "instantiationToken"
    return [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="{fmi}.0" modelName="{MODEL_IDENTIFIER}"',
        f'  {token_attr}="{instantiation_token(building.levels)}"',
        f'  description="Base-isolated shear building of {building.levels} levels with Bouc-Wen stories'
        ' (level 1 = isolation layer); hysid"',
        f'  generationTool="hysid {__version__}" variableNamingConvention="structured"'
        + (' numberOfEventIndicators="0">' if fmi == 2 else ">"),
    ]


def _attrs(v: Variable) -> str:
    parts = [f"name={quoteattr(v.name)}", f'valueReference="{v.vr}"', f"description={quoteattr(v.description)}",
             f'causality="{v.causality}"', f'variability="{v.variability}"']
    if v.initial:
        parts.append(f'initial="{v.initial}"')
    return " ".join(parts)


def model_description(building: Building, fmi: int, stop_time: float = 4.0, step: float = 0.02) -> str:
    """The modelDescription.xml text for FMI `fmi` (2 or 3) with the building's values as start values."""
    if fmi not in (2, 3):
        raise ValueError(f"FMI version must be 2 or 3, not {fmi}")
    numbers = {name: config_number(name) for name in ("DEFAULT_TOLERANCE", "DEFAULT_HMAX", "DEFAULT_MAX_STEPS",
                                                      "NOMINAL_X", "NOMINAL_V")}
    variables = model_variables(building, value_references(), numbers, fmi)
    index = {v.vr: i + 1 for i, v in enumerate(variables)}  # FMI 2 refers to variables by 1-based index
    lines = _header(fmi, building)
    caps = 'canGetAndSetFMUstate="true" canSerializeFMUstate="true"' if fmi == 2 else \
        'canGetAndSetFMUState="true" canSerializeFMUState="true"'
    if fmi == 2:
        files = "".join(f'<File name="{f}"/>' for f in SOURCE_FILES[2])
        lines += [
            f'  <ModelExchange modelIdentifier="{MODEL_IDENTIFIER}" {caps}'
            ' completedIntegratorStepNotNeeded="true">',
            f"    <SourceFiles>{files}</SourceFiles>", "  </ModelExchange>",
            f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" {caps}'
            ' canHandleVariableCommunicationStepSize="true" canInterpolateInputs="true"'
            ' maxOutputDerivativeOrder="0">',
            f"    <SourceFiles>{files}</SourceFiles>", "  </CoSimulation>",
        ]
    else:
        lines += [
            f'  <ModelExchange modelIdentifier="{MODEL_IDENTIFIER}" {caps}'
            ' needsCompletedIntegratorStep="false"/>',
            f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" {caps}'
            ' canHandleVariableCommunicationStepSize="true" hasEventMode="false"/>',
        ]
    lines += _units_xml(variables)
    lines.append("  <LogCategories>")
    lines += [f'    <Category name="{c}"/>' for c in LOG_CATEGORIES]
    lines.append("  </LogCategories>")
    lines.append(f'  <DefaultExperiment startTime="0" stopTime="{stop_time!r}" stepSize="{step!r}"/>')
    lines.append("  <ModelVariables>")
    for v in variables:
        attrs = _attrs(v)
        if fmi == 2:
            inner = []
            if v.unit:
                inner.append(f'unit="{v.unit}"')
            if v.start is not None:
                inner.append(f'start="{v.start!r}"')
            if v.nominal is not None:
                inner.append(f'nominal="{v.nominal!r}"')
            if v.derivative_of is not None:
                inner.append(f'derivative="{index[v.derivative_of.vr]}"')
            lines.append(f"    <ScalarVariable {attrs}><Real {' '.join(inner)}/></ScalarVariable>")
        else:
            extra = []
            if v.unit:
                extra.append(f'unit="{v.unit}"')
            if v.start is not None:
                extra.append(f'start="{v.start!r}"')
            if v.nominal is not None:
                extra.append(f'nominal="{v.nominal!r}"')
            if v.derivative_of is not None:
                extra.append(f'derivative="{v.derivative_of.vr}"')
            lines.append(f"    <Float64 {attrs} {' '.join(extra)}/>")
    lines.append("  </ModelVariables>")
    lines += _model_structure(variables, fmi, index)
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"


def _model_structure(variables: list[Variable], fmi: int, index: dict[int, int]) -> list[str]:
    outputs = [v for v in variables if v.causality == "output"]
    derivatives = [v for v in variables if v.derivative_of is not None]
    # at initialization everything not given exactly is computed: outputs a, fs and the derivatives
    # (not the sensitivities: locals that are neither states nor their derivatives)
    initial = [v for v in variables
               if (v.causality == "output" or v.derivative_of is not None) and v.initial != "exact"]

    def deps(v: Variable) -> str:
        refs = [index[d.vr] for d in v.depends_on] if fmi == 2 else [d.vr for d in v.depends_on]
        return " ".join(str(r) for r in sorted(refs))

    lines = ["  <ModelStructure>"]
    if fmi == 2:
        lines.append("    <Outputs>")
        lines += [f'      <Unknown index="{index[v.vr]}" dependencies="{deps(v)}"/>' for v in outputs]
        lines += ["    </Outputs>", "    <Derivatives>"]
        lines += [f'      <Unknown index="{index[v.vr]}" dependencies="{deps(v)}"/>' for v in derivatives]
        lines += ["    </Derivatives>", "    <InitialUnknowns>"]
        lines += [f'      <Unknown index="{index[v.vr]}"/>' for v in sorted(initial, key=lambda v: index[v.vr])]
        lines.append("    </InitialUnknowns>")
    else:
        lines += [f'    <Output valueReference="{v.vr}" dependencies="{deps(v)}"/>' for v in outputs]
        lines += [f'    <ContinuousStateDerivative valueReference="{v.vr}" dependencies="{deps(v)}"/>'
                  for v in derivatives]
        lines += [f'    <InitialUnknown valueReference="{v.vr}"/>' for v in initial]
    lines.append("  </ModelStructure>")
    return lines


def build_description() -> str:
    """FMI 3 buildDescription.xml: how to compile the sources in the FMU."""
    files = "\n".join(f'      <SourceFile name="{f}"/>' for f in SOURCE_FILES[3])
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n<fmiBuildDescription fmiVersion="3.0">\n'
        f'  <BuildConfiguration modelIdentifier="{MODEL_IDENTIFIER}">\n'
        f'    <SourceFileSet language="C99">\n{files}\n    </SourceFileSet>\n'
        "  </BuildConfiguration>\n</fmiBuildDescription>\n"
    )

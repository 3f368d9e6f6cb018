"""FMI 3.0 renderings of the variable table: ``modelDescription.xml`` and ``sources/buildDescription.xml``.

The FMI 3.0 FMU holds Model Exchange and Co-Simulation in one binary built
from the same generic core as the FMI 2.0 FMU. Differences to FMI 2.0 that
show here:

* FMI 3.0 requires exactly one independent variable: ``time`` gets the value
  reference ``len(table)`` (the first one after the table), so the shared
  variable table and the C lookup table stay as they are; the FMI 3.0 wrapper
  (``c/fmi3_wrapper.c``) answers it.
* ``derivative`` attributes and ``ModelStructure`` dependencies are value
  references, not 1-based indices into ``ModelVariables``.
* The source files are listed in ``sources/buildDescription.xml`` instead of
  ``SourceFiles`` elements.
"""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

from fmu_plant.build import _UNITS, GENERATOR, MODEL_IDENTIFIER
from fmu_plant.model import PlantModel
from fmu_plant.variables import DERIVATIVE, OUTPUT, STATE, Variable, dependencies, xml_attributes

TIME_NAME = "time"
LOG_CATEGORIES = {
    "logStatusError": "errors: illegal arguments, illegal call sequence, failed evaluations",
    "logStatusFatal": "fatal errors (out of memory)",
}


def time_value_reference(table: list[Variable]) -> int:
    """Value reference of the independent variable ``time``: the first one after the table."""
    return len(table)


def _unit_definitions(units: set[str], indent: str) -> list[str]:
    lines = [f"{indent}<UnitDefinitions>"]
    for unit in sorted(units):
        base = " ".join(f'{k}="{e}"' for k, e in _UNITS[unit].items())
        lines.append(f'{indent}  <Unit name="{unit}"><BaseUnit {base}/></Unit>')
    lines.append(f"{indent}</UnitDefinitions>")
    return lines


def _vr_dependencies(deps: dict[str, list[int]], table: list[Variable]) -> dict[str, list[int]]:
    """Convert the 1-based ``ModelVariables`` indices of :func:`dependencies` to value references."""
    by_index = {v.vr + 1: v.vr for v in table}
    return {name: sorted(by_index[i] for i in indices) for name, indices in deps.items()}


def render_model_description_fmi3(model: PlantModel, table: list[Variable], guid: str) -> str:
    """Render the FMI 3.0 ``modelDescription.xml`` (Model Exchange and Co-Simulation)."""
    spec = model.spec
    deps = _vr_dependencies(dependencies(model, table), table)
    vr_of = {v.name: v.vr for v in table}
    time_vr = time_value_reference(table)
    common = (f'modelIdentifier="{MODEL_IDENTIFIER}" needsExecutionTool="false" '
              'canBeInstantiatedOnlyOncePerProcess="false" canGetAndSetFMUState="true" canSerializeFMUState="true" '
              'providesDirectionalDerivatives="true" providesAdjointDerivatives="true" '
              'providesPerElementDependencies="false"')
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="3.0" modelName="{MODEL_IDENTIFIER}" instantiationToken="{guid}"',
        f'  description="{spec.n_arms} tentacle arms x {spec.n_segments} elements ({spec.arm_model})'
        ' holding one object"',
        f'  generationTool="{GENERATOR}" variableNamingConvention="structured">',
        f'  <ModelExchange {common} needsCompletedIntegratorStep="false" providesEvaluateDiscreteStates="false"/>',
        f'  <CoSimulation {common} canHandleVariableCommunicationStepSize="true" maxOutputDerivativeOrder="0"',
        '    providesIntermediateUpdate="false" mightReturnEarlyFromDoStep="false"'
        ' canReturnEarlyAfterIntermediateUpdate="false" hasEventMode="false" providesEvaluateDiscreteStates="false"/>',
    ]
    lines += _unit_definitions({v.unit for v in table} | {"s"}, "  ")
    lines.append("  <LogCategories>")
    for name, description in LOG_CATEGORIES.items():
        lines.append(f'    <Category name="{name}" description={quoteattr(description)}/>')
    lines.append("  </LogCategories>")
    lines.append('  <DefaultExperiment startTime="0" stopTime="15.7" stepSize="0.001"/>')
    lines.append("  <ModelVariables>")
    lines.append(f'    <Float64 name="{TIME_NAME}" valueReference="{time_vr}" description="simulation time"'
                 ' causality="independent" variability="continuous" unit="s"/>')
    for v in table:
        own, typed = xml_attributes(v, str(vr_of[v.derivative_of]) if v.derivative_of else None)
        lines.append(f"    <Float64 {' '.join(own + typed)}/>")
    lines.append("  </ModelVariables>")
    lines.append("  <ModelStructure>")
    for v in table:
        if v.causality == "output":
            lines.append(f'    <Output valueReference="{v.vr}" dependencies="{" ".join(map(str, deps[v.name]))}"/>')
    for v in table:
        if v.derivative_of is not None:
            lines.append(f'    <ContinuousStateDerivative valueReference="{v.vr}"'
                         f' dependencies="{" ".join(map(str, deps[v.name]))}"/>')
    for v in table:
        if v.kind in (STATE, OUTPUT, DERIVATIVE):
            lines.append(f'    <InitialUnknown valueReference="{v.vr}"/>')
    lines.append("  </ModelStructure>")
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"


def render_build_description(sources: list[str], identifier: str = MODEL_IDENTIFIER,
                             what: str = "Model Exchange and Co-Simulation in one shared library") -> str:
    """Render ``sources/buildDescription.xml`` (one C99 source file set, headers in ``sources/``).

    ``identifier`` and ``what`` (the configuration's description) default to the plant FMU's.
    """
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<fmiBuildDescription fmiVersion="3.0">',
        f'  <BuildConfiguration modelIdentifier={quoteattr(identifier)}'
        f' description={quoteattr(what + "; link the C math library (-lm)")}>',
        '    <SourceFileSet language="C99">',
    ]
    lines += [f"      <SourceFile name={quoteattr(s)}/>" for s in sources]
    lines.append('      <IncludeDirectory name="."/>')
    lines.append("    </SourceFileSet>")
    lines.append("  </BuildConfiguration>")
    lines.append("</fmiBuildDescription>")
    return "\n".join(lines) + "\n"

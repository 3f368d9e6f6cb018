"""Package one controller block of a scenario as a Co-Simulation FMU (FMI 2.0 or 3.0).

``build_block_fmu(kind, scenario)`` takes the block's discrete-time model
(:mod:`fmu_plant.block_models`: CasADi functions ``blk_init(p) -> x0`` and
``blk_step(t, x, u, p) -> (y, x_next, status)`` plus its named signals and
parameters), renders ONE variable table into ``modelDescription.xml`` and the
C table ``model_data.c/h`` (value references are positions in the table, so
the two cannot drift), generates the functions to C with CasADi and compiles
them with the generic discrete-time core (``c/discrete/core.c``, with the C it
shares with the plant core: ``c/core_common.c``) and the same generic FMI
wrappers as the plant (``c/fmi2_wrapper.c``, ``c/fmi3_wrapper.c``).
The FMU goes to the build cache, keyed by its content.

Semantics: at a communication point ``t`` the outputs are ``y(t, x, u, p)``
(direct feedthrough, what the Python block's ``step(t, u)`` returns);
``doStep(t, h)`` with ``h = n dt`` (``dt`` the block step, the scenario's
``simulation.step``) takes ``n`` block steps with the inputs held. Any other
``h`` is refused with an error status and a log message.
"""

from __future__ import annotations

import os
import tempfile
import uuid
from importlib import resources
from pathlib import Path
from xml.sax.saxutils import quoteattr

import casadi as ca
import numpy as np

from fmu_plant.block_models import BLOCK_KINDS, BlockModel, BlockModelError, block_model
from fmu_plant.build import (
    _UNITS,
    CORE_COMMON_HEADER,
    CORE_COMMON_SOURCE,
    GENERATOR,
    STRICT_FLAGS,
    _zip_fmu,
    check_warnings,
    fmi_include_dir,
    platform_folder,
    shared_library_suffix,
)
from fmu_plant.cache import cache_root, compile_flags, compile_shared, content_key, entry_valid, record_entry
from fmu_plant.fmi3 import render_build_description
from fmu_plant.variables import (
    INPUT,
    OUTPUT,
    PARAMETER,
    STATE,
    VARIABILITY_CODES,
    Variable,
    render_var_table,
    xml_attributes,
)

__all__ = ["BLOCK_KINDS", "BlockFmuError", "block_variable_table", "build_block_fmu"]

# Units the block signals and parameters use beyond the plant's.
BLOCK_UNITS = {**_UNITS, "1/rad": {"rad": -1}, "s/rad": {"s": 1, "rad": -1},
               "1/(N.m)": {"kg": -1, "m": -2, "s": 2}, "N.s": {"kg": 1, "m": 1, "s": -1}}
WRAPPER_SOURCES = {"2": "fmi2_wrapper.c", "3": "fmi3_wrapper.c"}
SOURCES = ["core.c", CORE_COMMON_SOURCE, "model_functions.c", "model_data.c"]
TIME_NAME = "time"
# C variability codes (core.h): discrete outputs and states behave as calculated ones.
_VARIABILITY = {**VARIABILITY_CODES, "discrete": VARIABILITY_CODES["continuous"]}


#: A block FMU cannot be built for this request (a ``ValueError`` naming the field).
BlockFmuError = BlockModelError


# -- the one variable table ---------------------------------------------------------------


def block_variable_table(model: BlockModel) -> list[Variable]:
    """Ordered variables of ``model``: inputs, outputs, discrete states, parameters (value reference = position)."""
    table: list[Variable] = []

    def add(**kw: object) -> None:
        table.append(Variable(vr=len(table), **kw))  # type: ignore[arg-type]

    for i, name in enumerate(model.inputs):
        add(name=name, kind=INPUT, index=i, causality="input", variability="continuous", initial=None,
            start=model.input_start(name), unit=model.units.get(name, "1"),
            description=f"input {name} of the {model.kind} block")
    for i, name in enumerate(model.outputs):
        add(name=name, kind=OUTPUT, index=i, causality="output", variability="discrete", initial="calculated",
            start=None, unit=model.units.get(name, "1"), description=f"output {name} of the {model.kind} block")
    for i, st in enumerate(model.states):
        add(name=st.name, kind=STATE, index=i, causality="local", variability="discrete", initial="calculated",
            start=None, unit=st.unit, description=st.description)
    for i, prm in enumerate(model.params):
        add(name=prm.name, kind=PARAMETER, index=i, causality="parameter", variability=prm.variability,
            initial="exact", start=prm.start, unit=prm.unit, description=prm.description,
            min=prm.min, max=prm.max)
    names = [v.name for v in table]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise BlockFmuError(f"{model.kind}: expected unique variable names, got duplicates {dup[:5]}")
    return table


def _output_dependencies(model: BlockModel, table: list[Variable]) -> dict[str, list[int]]:
    """Value references of the inputs each output depends on (CasADi Jacobian sparsity of y w.r.t. u)."""
    inputs = [v.vr for v in table if v.kind == INPUT]
    outputs = [v for v in table if v.kind == OUTPUT]
    if not inputs:
        return {v.name: [] for v in outputs}
    dense = np.zeros((len(outputs), len(inputs)), dtype=bool)
    sp = model.step.jac_sparsity(0, 2)
    rows, cols = sp.get_triplet()
    dense[rows, cols] = True
    return {v.name: [inputs[c] for c in np.flatnonzero(dense[v.index])] for v in outputs}


# -- rendering ----------------------------------------------------------------------------


def _fmt(value: float) -> str:
    return repr(float(value))


def _count(n: int) -> int:
    return max(n, 1)  # C arrays need a size >= 1; the padding entries stay 0


def render_block_data(model: BlockModel, table: list[Variable], guid: str, sizes: dict[str, int]) -> tuple[str, str]:
    """``model_data.h`` and ``model_data.c`` from the variable table."""
    h = [
        "/* Generated from the variable table of fmu_plant/block_fmu.py: do not edit. */",
        "#ifndef TENTACLE_MODEL_DATA_H",
        "#define TENTACLE_MODEL_DATA_H",
        f'#define MODEL_GUID "{guid}"',
        "#define MODEL_NX 0 /* no continuous states */",
        f"#define MODEL_NXD {_count(len(model.states))}",
        f"#define MODEL_NU {_count(len(model.inputs))}",
        f"#define MODEL_NP {_count(len(model.params))}",
        f"#define MODEL_NY {_count(len(model.outputs))}",
        f"#define MODEL_NVARS {len(table)}",
        f"#define MODEL_NSTATUS {_count(len(model.status_messages))}",
        f"#define MODEL_DT {_fmt(model.dt)}",
    ]
    for key, value in sizes.items():
        h.append(f"#define MODEL_{key} {max(value, 1)}")
    h.append("#endif")
    c = render_var_table(table, "fmu_plant/block_fmu.py", _VARIABILITY)
    params = model.params or ()
    start = [p.start for p in params] or [0.0]
    low = [_fmt(p.min) if p.min is not None else "-1e308" for p in params] or ["0.0"]
    high = [_fmt(p.max) if p.max is not None else "1e308" for p in params] or ["0.0"]
    input_start = [_fmt(v.start) for v in table if v.kind == INPUT] or ["0.0"]
    c.append("const double MODEL_INPUT_START[MODEL_NU] = {" + ", ".join(input_start) + "};")
    c.append("const double MODEL_PARAM_START[MODEL_NP] = {" + ", ".join(_fmt(s) for s in start) + "};")
    c.append("const double MODEL_PARAM_MIN[MODEL_NP] = {" + ", ".join(low) + "};")
    c.append("const double MODEL_PARAM_MAX[MODEL_NP] = {" + ", ".join(high) + "};")
    messages = list(model.status_messages) or ["(none)"]
    c.append("const char *const MODEL_STATUS_MESSAGES[MODEL_NSTATUS] = {")
    c += ["    " + _c_string(m) + "," for m in messages]
    c.append("};")
    return "\n".join(h) + "\n", "\n".join(c) + "\n"


def _c_string(text: str) -> str:
    if any(ord(ch) < 32 or ord(ch) > 126 for ch in text):
        raise BlockFmuError(f"status message: expected printable ASCII, got {text!r}")
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _unit_definitions(units: set[str], indent: str) -> list[str]:
    lines = [f"{indent}<UnitDefinitions>"]
    for unit in sorted(units):
        if unit not in BLOCK_UNITS:
            raise BlockFmuError(f"unit: expected one of {sorted(BLOCK_UNITS)}, got {unit!r}")
        base = " ".join(f'{k}="{e}"' for k, e in BLOCK_UNITS[unit].items())
        lines.append(f'{indent}  <Unit name="{unit}"><BaseUnit {base}/></Unit>')
    lines.append(f"{indent}</UnitDefinitions>")
    return lines


def _experiment(model: BlockModel) -> str:
    return f'<DefaultExperiment startTime="0" stopTime="{_fmt(model.stop)}" stepSize="{_fmt(model.dt)}"/>'


def render_block_description_fmi2(model: BlockModel, table: list[Variable], guid: str) -> str:
    """FMI 2.0 ``modelDescription.xml`` (Co-Simulation)."""
    deps = _output_dependencies(model, table)
    caps = ('needsExecutionTool="false" canHandleVariableCommunicationStepSize="true" canInterpolateInputs="false" '
            'maxOutputDerivativeOrder="0" canRunAsynchronuously="false" canBeInstantiatedOnlyOncePerProcess="false" '
            'canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="true" canSerializeFMUstate="true" '
            'providesDirectionalDerivative="false"')
    src = "".join(f'<File name="{s}"/>' for s in [*SOURCES, WRAPPER_SOURCES["2"]])
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="2.0" modelName="{model.identifier}" guid="{guid}"',
        f"  description={quoteattr(model.description)}",
        f'  generationTool="{GENERATOR}" variableNamingConvention="structured" numberOfEventIndicators="0">',
        f'  <CoSimulation modelIdentifier="{model.identifier}" {caps}>',
        f"    <SourceFiles>{src}</SourceFiles>",
        "  </CoSimulation>",
    ]
    lines += _unit_definitions({v.unit for v in table}, "  ")
    lines.append("  " + _experiment(model))
    lines.append("  <ModelVariables>")
    for v in table:
        own, typed = xml_attributes(v, None)
        lines.append(f"    <ScalarVariable {' '.join(own)}><Real {' '.join(typed)}/></ScalarVariable>")
    lines.append("  </ModelVariables>")
    lines.append("  <ModelStructure>")
    if model.outputs:
        unknowns = [f'      <Unknown index="{v.vr + 1}" dependencies="{" ".join(str(vr + 1) for vr in deps[v.name])}"/>'
                    for v in table if v.kind == OUTPUT]
        lines += ["    <Outputs>", *unknowns, "    </Outputs>", "    <InitialUnknowns>", *unknowns,
                  "    </InitialUnknowns>"]
    lines.append("  </ModelStructure>")
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"


def render_block_description_fmi3(model: BlockModel, table: list[Variable], guid: str) -> str:
    """FMI 3.0 ``modelDescription.xml`` (Co-Simulation); ``time`` has the value reference ``len(table)``."""
    from fmu_plant.fmi3 import LOG_CATEGORIES

    deps = _output_dependencies(model, table)
    caps = (f'modelIdentifier="{model.identifier}" needsExecutionTool="false" '
            'canBeInstantiatedOnlyOncePerProcess="false" canGetAndSetFMUState="true" canSerializeFMUState="true" '
            'providesDirectionalDerivatives="false" providesAdjointDerivatives="false" '
            'providesPerElementDependencies="false" canHandleVariableCommunicationStepSize="true" '
            'maxOutputDerivativeOrder="0" providesIntermediateUpdate="false" mightReturnEarlyFromDoStep="false" '
            'canReturnEarlyAfterIntermediateUpdate="false" hasEventMode="false" providesEvaluateDiscreteStates="false"')
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="3.0" modelName="{model.identifier}" instantiationToken="{guid}"',
        f"  description={quoteattr(model.description)}",
        f'  generationTool="{GENERATOR}" variableNamingConvention="structured">',
        f"  <CoSimulation {caps}/>",
    ]
    lines += _unit_definitions({v.unit for v in table} | {"s"}, "  ")
    lines.append("  <LogCategories>")
    for name, description in LOG_CATEGORIES.items():
        lines.append(f'    <Category name="{name}" description={quoteattr(description)}/>')
    lines.append("  </LogCategories>")
    lines.append("  " + _experiment(model))
    lines.append("  <ModelVariables>")
    lines.append(f'    <Float64 name="{TIME_NAME}" valueReference="{len(table)}" description="simulation time"'
                 ' causality="independent" variability="continuous" unit="s"/>')
    for v in table:
        own, typed = xml_attributes(v, None)
        lines.append(f"    <Float64 {' '.join(own + typed)}/>")
    lines.append("  </ModelVariables>")
    lines.append("  <ModelStructure>")
    for v in table:
        if v.kind == OUTPUT:
            lines.append(f'    <Output valueReference="{v.vr}" dependencies="{" ".join(map(str, deps[v.name]))}"/>')
    for v in table:
        if v.kind == OUTPUT:
            lines.append(f'    <InitialUnknown valueReference="{v.vr}"'
                         f' dependencies="{" ".join(map(str, deps[v.name]))}"/>')
    lines.append("  </ModelStructure>")
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"


# -- code generation and build --------------------------------------------------------------


def generate_block_functions(model: BlockModel, directory: Path) -> dict[str, int]:
    """Generate ``model_functions.c/h`` (``blk_init``, ``blk_step``) into ``directory``; return work sizes."""
    functions = [model.init, model.step]
    cg = ca.CodeGenerator("model_functions.c", {"with_header": True, "casadi_int": "long long int"})
    for f in functions:
        cg.add(f)
    cg.generate(str(directory) + os.sep)
    return {
        "SZ_ARG": max(max(f.sz_arg() for f in functions), 4),
        "SZ_RES": max(max(f.sz_res() for f in functions), 3),
        "SZ_IW": max(f.sz_iw() for f in functions),
        "SZ_W": max(f.sz_w() for f in functions),
    }


def _c_source(*parts: str) -> str:
    return resources.files("fmu_plant").joinpath("c", *parts).read_text()


def _check_fmi_version(fmi_version: object) -> str:
    if isinstance(fmi_version, bool) or str(fmi_version) not in WRAPPER_SOURCES:
        raise BlockFmuError(f"fmi_version: expected 2 or 3, got {fmi_version!r}")
    return str(fmi_version)


def build_block_fmu(kind: str, scenario: object, fmi_version: int = 2, force: bool = False) -> Path:
    """Build (or fetch from the cache) the Co-Simulation FMU of one controller block of ``scenario``.

    Parameters
    ----------
    kind : {"trajectory", "force", "controller", "load"}
        Which block: the reference generator (IK), the force distribution, the
        controller (fuzzy DSMC or conventional) or the load estimator.
    scenario : cosim.scenario.Scenario
        The scenario whose block configuration (``block_configs``) the FMU holds
        as its parameters' start values.
    fmi_version : {2, 3}
        FMI version.
    force : bool
        Rebuild even when the cache holds an identical FMU.

    Returns
    -------
    pathlib.Path
        The FMU in the build cache (``<cache>/fmu/tentacle_<kind>-fmi<v>-<key>.fmu``).

    Raises
    ------
    BlockFmuError
        (a ``ValueError``) for an unknown ``kind``, a block the scenario does not
        have (``load`` without ``[load_estimation] enabled``) or a controller the
        FMU cannot hold (a user class, the model-based controller).
    """
    version = _check_fmi_version(fmi_version)
    if not isinstance(force, bool):
        raise TypeError(f"force: expected a bool, got {force!r}")
    model = block_model(kind, scenario)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        sizes = generate_block_functions(model, tmp)
        generated = (tmp / "model_functions.c").read_text()
        sources_c = {"core.c": _c_source("discrete", "core.c"), "core.h": _c_source("discrete", "core.h"),
                     **{name: _c_source(name) for name in (CORE_COMMON_SOURCE, CORE_COMMON_HEADER)},
                     WRAPPER_SOURCES[version]: _c_source(WRAPPER_SOURCES[version])}
        renderer = [resources.files("fmu_plant").joinpath(n).read_text()
                    for n in ("block_fmu.py", "block_models.py", "variables.py", "fmi3.py")]
        key = content_key([version, model.identifier, generated, *sources_c.values(), *renderer,
                           platform_folder(version), "block-v1", *compile_flags(hidden=True), *STRICT_FLAGS])
        table = block_variable_table(model)
        guid = "{" + str(uuid.UUID(key.ljust(32, "0")[:32])) + "}"
        data_h, data_c = render_block_data(model, table, guid, sizes)
        if version == "2":
            md = render_block_description_fmi2(model, table, guid)
        else:
            md = render_block_description_fmi3(model, table, guid)
        key = content_key([key, data_h, data_c, md])
        cached_path = cache_root() / "fmu" / f"{model.identifier}-fmi{version}-{key}.fmu"
        if force or not entry_valid(cached_path):
            (tmp / "model_data.h").write_text(data_h)
            (tmp / "model_data.c").write_text(data_c)
            for name, text in sources_c.items():
                (tmp / name).write_text(text)
            sources = [*SOURCES, WRAPPER_SOURCES[version]]
            if version == "3":
                (tmp / "buildDescription.xml").write_text(
                    render_build_description(sources, model.identifier, "Co-Simulation shared library"))
            lib = tmp / (model.identifier + shared_library_suffix())
            include_dirs = [tmp, fmi_include_dir(version)]
            check_warnings([tmp / s for s in sources if s != "model_functions.c"], include_dirs)
            compile_shared([tmp / s for s in sources], lib, include_dirs, hidden=True)
            _zip_fmu(cached_path, md, lib, tmp, sources, version)
            record_entry(cached_path)
    return cached_path

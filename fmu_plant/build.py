"""Generate, compile and package the plant FMU (cached by content).

``build_fmu(spec, fmi_version)`` renders one variable table into
``modelDescription.xml`` and ``model_data.c/h``, generates the model functions
to C with CasADi, compiles them with the generic core and FMI wrapper of
``fmu_plant/c`` and zips everything (binaries and sources) into an FMU in the
build cache. A second call with the same content returns the cached FMU.
"""

from __future__ import annotations

import logging
import os
import platform
import subprocess
import sys
import tempfile
import time
import uuid
import zipfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import casadi as ca

from fmu_plant.cache import (
    BuildError,
    cache_root,
    compile_flags,
    compile_shared,
    compiler,
    content_key,
    copy_out,
    entry_valid,
    load_json_entry,
    record_entry,
    store_json_entry,
)
from fmu_plant.model import ModelSpec, PlantModel
from fmu_plant.variables import (
    DERIVATIVE,
    OUTPUT,
    STATE,
    Variable,
    dependencies,
    render_var_table,
    variable_table,
    xml_attributes,
)

_log = logging.getLogger("tentacle_cosim.build")  # status lines (see cosim.progress)

MODEL_IDENTIFIER = "TentaclePlant"
GENERATOR = "tentacle-cosim 0.1.0"
INIT_TOLERANCE_M = 1e-9
FMI_VERSIONS = ("2", "3")
# The C the plant core and the block core share (c/core_common.c/.h), compiled and shipped with either.
CORE_COMMON_SOURCE = "core_common.c"
CORE_COMMON_HEADER = "core_common.h"
WRAPPER_SOURCES = {"2": ["core.c", CORE_COMMON_SOURCE, "fmi2_wrapper.c"],
                   "3": ["core.c", CORE_COMMON_SOURCE, "fmi3_wrapper.c"]}
GENERATED_SOURCES = ["model_functions.c", "model_data.c"]
HEADERS = ["core.h", CORE_COMMON_HEADER]  # of the plant and of the block FMUs (_zip_fmu)
# Our own C (the wrapper, the core and the rendered model data) must compile
# without a warning; the CasADi-generated model_functions.c keeps its own flags.
STRICT_FLAGS = ("-Wall", "-Wextra", "-Werror")
GENERATED_HEADERS = ["model_functions.h", "model_data.h"]


@dataclass(frozen=True)
class BuiltFmu:
    """A built FMU: its path, the model it holds and whether it came from the cache."""

    path: Path
    spec: ModelSpec
    fmi_version: str
    cached: bool
    build_seconds: float


def platform_folder(fmi_version: str) -> str:
    machine = platform.machine().lower()
    system = sys.platform
    if fmi_version == "2":
        bits = "64" if sys.maxsize > 2**32 else "32"
        name = {"linux": "linux", "darwin": "darwin", "win32": "win"}.get(system, system)
        return f"{name}{bits}"
    arch = {"amd64": "x86_64", "arm64": "aarch64"}.get(machine, machine)
    name = {"linux": "linux", "darwin": "darwin", "win32": "windows"}.get(system, system)
    return f"{arch}-{name}"


def shared_library_suffix() -> str:
    return {"darwin": ".dylib", "win32": ".dll"}.get(sys.platform, ".so")


def fmi_include_dir(fmi_version: str) -> Path:
    """FMI headers shipped by fmpy (``fmpy/c-code``)."""
    import fmpy

    path = Path(fmpy.__file__).parent / "c-code"
    header = path / ("fmi2Functions.h" if fmi_version == "2" else "fmi3Functions.h")
    if not header.exists():
        raise BuildError(f"FMI {fmi_version} headers not found: expected {header} (from fmpy)")
    return path


# -- rendering ----------------------------------------------------------------

def _fmt(value: float) -> str:
    return repr(float(value))


def render_model_data(model: PlantModel, table: list[Variable], guid: str, sizes: dict[str, int]) -> tuple[str, str]:
    """Render ``model_data.h`` and ``model_data.c`` from the variable table."""
    spec = model.spec
    jac_rows = spec.n_x + len(model.output_names)
    jac_cols = spec.n_x + spec.n_q
    h = [
        "/* Generated from the variable table of fmu_plant/variables.py: do not edit. */",
        "#ifndef TENTACLE_MODEL_DATA_H",
        "#define TENTACLE_MODEL_DATA_H",
        f'#define MODEL_GUID "{guid}"',
        f"#define MODEL_NX {spec.n_x}",
        f"#define MODEL_NU {spec.n_q}",
        f"#define MODEL_NP {len(model.params)}",
        f"#define MODEL_NY {len(model.output_names)}",
        f"#define MODEL_NVARS {len(table)}",
        f"#define MODEL_JAC_ROWS {jac_rows}",
        f"#define MODEL_JAC_COLS {jac_cols}",
        f"#define MODEL_INIT_TOLERANCE {INIT_TOLERANCE_M!r}",
        f"#define MODEL_P_SOLVER_H {model.param_index['solver.h']}",
        f"#define MODEL_P_SOLVER_METHOD {model.param_index['solver.method']}",
    ]
    for key, value in sizes.items():
        h.append(f"#define MODEL_{key} {max(value, 1)}")
    h.append("#endif")
    c = render_var_table(table, "fmu_plant/variables.py")
    inf = "1e308"
    c.append("const double MODEL_PARAM_START[MODEL_NP] = {" + ", ".join(_fmt(p.start) for p in model.params) + "};")
    c.append("const double MODEL_PARAM_MIN[MODEL_NP] = {"
             + ", ".join(_fmt(p.min) if p.min is not None else "-" + inf for p in model.params) + "};")
    c.append("const double MODEL_PARAM_MAX[MODEL_NP] = {"
             + ", ".join(_fmt(p.max) if p.max is not None else inf for p in model.params) + "};")
    return "\n".join(h) + "\n", "\n".join(c) + "\n"


_UNITS = {
    "m": {"m": 1}, "m/s": {"m": 1, "s": -1}, "m/s2": {"m": 1, "s": -2},
    "rad": {"rad": 1}, "rad/s": {"rad": 1, "s": -1}, "rad/s2": {"rad": 1, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2}, "N.m": {"kg": 1, "m": 2, "s": -2},
    "J": {"kg": 1, "m": 2, "s": -2}, "kg": {"kg": 1}, "kg.m2": {"kg": 1, "m": 2},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1}, "s": {"s": 1}, "1/s": {"s": -1}, "1": {},
}


def _unit_definitions(table: list[Variable], indent: str) -> list[str]:
    used = sorted({v.unit for v in table})
    lines = [f"{indent}<UnitDefinitions>"]
    for unit in used:
        base = " ".join(f'{k}="{e}"' for k, e in _UNITS[unit].items())
        lines.append(f'{indent}  <Unit name="{unit}"><BaseUnit {base}/></Unit>')
    lines.append(f"{indent}</UnitDefinitions>")
    return lines


def render_model_description_fmi2(model: PlantModel, table: list[Variable], guid: str, sources: list[str]) -> str:
    spec = model.spec
    deps = dependencies(model, table)
    index = {v.name: v.vr + 1 for v in table}
    caps = ('needsExecutionTool="false" canGetAndSetFMUstate="true" canSerializeFMUstate="true" '
            'providesDirectionalDerivative="true" canNotUseMemoryManagementFunctions="true"')
    src = "".join(f'<File name="{s}"/>' for s in sources)
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="2.0" modelName="{MODEL_IDENTIFIER}" guid="{guid}"',
        f'  description="{spec.n_arms} tentacle arms x {spec.n_segments} elements ({spec.arm_model}),'
        ' holding one object"',
        f'  generationTool="{GENERATOR}" variableNamingConvention="structured" numberOfEventIndicators="0">',
        f'  <ModelExchange modelIdentifier="{MODEL_IDENTIFIER}" {caps} completedIntegratorStepNotNeeded="true">',
        f"    <SourceFiles>{src}</SourceFiles>",
        "  </ModelExchange>",
        f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" {caps} canHandleVariableCommunicationStepSize="true"'
        ' canInterpolateInputs="false" maxOutputDerivativeOrder="0" canRunAsynchronuously="false">',
        f"    <SourceFiles>{src}</SourceFiles>",
        "  </CoSimulation>",
    ]
    lines += _unit_definitions(table, "  ")
    lines.append('  <DefaultExperiment startTime="0" stopTime="15.7" stepSize="0.001"/>')
    lines.append("  <ModelVariables>")
    for v in table:
        own, typed = xml_attributes(v, str(index[v.derivative_of]) if v.derivative_of else None)
        lines.append(f"    <ScalarVariable {' '.join(own)}><Real {' '.join(typed)}/></ScalarVariable>")
    lines.append("  </ModelVariables>")
    lines.append("  <ModelStructure>")
    lines.append("    <Outputs>")
    for v in table:
        if v.causality == "output":
            lines.append(f'      <Unknown index="{v.vr + 1}" dependencies="{" ".join(map(str, deps[v.name]))}"/>')
    lines.append("    </Outputs>")
    lines.append("    <Derivatives>")
    for v in table:
        if v.derivative_of is not None:
            lines.append(f'      <Unknown index="{v.vr + 1}" dependencies="{" ".join(map(str, deps[v.name]))}"/>')
    lines.append("    </Derivatives>")
    lines.append("    <InitialUnknowns>")
    for v in table:
        if v.kind in (STATE, OUTPUT, DERIVATIVE):
            lines.append(f'      <Unknown index="{v.vr + 1}"/>')
    lines.append("    </InitialUnknowns>")
    lines.append("  </ModelStructure>")
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"


# -- code generation ----------------------------------------------------------

def generate_model_functions(model: PlantModel, directory: Path) -> dict[str, int]:
    """Generate ``model_functions.c/h`` (CasADi) into ``directory``; return work sizes."""
    functions = [model.initial_state, model.rhs, model.outputs, model.forward, model.rk4_step, model.radau_step]
    cg = ca.CodeGenerator("model_functions.c", {"with_header": True, "casadi_int": "long long int"})
    for f in functions:
        cg.add(f)
    cg.generate(str(directory) + os.sep)
    return {
        "SZ_ARG": max(f.sz_arg() for f in functions),
        "SZ_RES": max(f.sz_res() for f in functions),
        "SZ_IW": max(f.sz_iw() for f in functions),
        "SZ_W": max(f.sz_w() for f in functions),
    }


def _c_source(name: str) -> str:
    return resources.files("fmu_plant").joinpath("c", name).read_text()


def check_warnings(sources: list[Path], include_dirs: list[Path]) -> None:
    """Compile ``sources`` with ``STRICT_FLAGS`` (syntax only); raise BuildError on any warning."""
    cmd = [compiler(), "-std=c99", "-fsyntax-only", *STRICT_FLAGS, *(f"-I{d}" for d in include_dirs)]
    for source in sources:
        proc = subprocess.run([*cmd, str(source)], capture_output=True, text=True)
        if proc.returncode != 0:
            raise BuildError(f"{source.name} does not compile cleanly with {' '.join(STRICT_FLAGS)}:\n{proc.stderr}")


def build_fmu(
    spec: ModelSpec,
    fmi_version: str = "2",
    output: Path | None = None,
    *,
    force: bool = False,
    extra_flags: tuple[str, ...] = (),
) -> BuiltFmu:
    """Build (or fetch from the cache) the plant FMU for ``spec``.

    Parameters
    ----------
    spec : ModelSpec
        Structural model choices.
    fmi_version : {"2", "3"}
        FMI version of the FMU.
    output : Path, optional
        Where to copy the FMU; the cached file is returned when omitted.
    force : bool
        Rebuild even when the cache holds an identical FMU.
    extra_flags : tuple of str
        Further compiler flags for the FMU binary (sanitizers, coverage); part of the cache key.
    """
    if isinstance(extra_flags, str) or not all(isinstance(f, str) for f in extra_flags):
        raise TypeError(f"extra_flags: expected a tuple of strings, got {extra_flags!r}")
    if fmi_version not in FMI_VERSIONS:
        raise ValueError(f"fmi_version: expected one of {FMI_VERSIONS}, got {fmi_version!r}")
    if output is not None and Path(output).is_dir():
        raise ValueError(f"output: expected a file path for the FMU, got the directory {str(output)!r}")
    if fmi_version == "3" and not resources.files("fmu_plant").joinpath("c", "fmi3_wrapper.c").is_file():
        raise BuildError("FMI 3.0 export is not available yet in this version")
    started = time.perf_counter()
    recipe = cache_root() / "fmu" / f"recipe-{recipe_key(spec, fmi_version, extra_flags)}.json"
    if not force:
        cached_path = _cached_by_recipe(recipe)
        if cached_path is not None:
            if output is not None:
                output = copy_out(cached_path, output)
            return BuiltFmu(output or cached_path, spec, fmi_version, True, time.perf_counter() - started)
    model = PlantModel(spec)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        _log.info("plant FMU: generating the model's C with CasADi ...")
        sizes = generate_model_functions(model, tmp)
        generated = (tmp / "model_functions.c").read_text()
        wrapper = {name: _c_source(name) for name in WRAPPER_SOURCES[fmi_version] + HEADERS}
        # The XML renderers are part of the content: a change there must give a new cache entry.
        renderer = [resources.files("fmu_plant").joinpath(name).read_text()
                    for name in ("build.py", "variables.py", "fmi3.py")]
        key = content_key([fmi_version, repr(spec), generated, *wrapper.values(), *renderer,
                           platform_folder(fmi_version), "build-v2",
                           *compile_flags(hidden=True, extra_flags=extra_flags), *STRICT_FLAGS])
        guid = "{" + str(uuid.UUID(key.ljust(32, "0")[:32])) + "}"
        table = variable_table(model)
        data_h, data_c = render_model_data(model, table, guid, sizes)
        key = content_key([key, data_h, data_c])
        fmu_name = f"{MODEL_IDENTIFIER}-fmi{fmi_version}-{spec.arm_model}-{spec.n_arms}x{spec.n_segments}-{key}.fmu"
        cached_path = cache_root() / "fmu" / fmu_name
        cached = not force and entry_valid(cached_path)  # a corrupt entry is reported, removed and rebuilt
        if not cached:
            (tmp / "model_data.h").write_text(data_h)
            (tmp / "model_data.c").write_text(data_c)
            for name, text in wrapper.items():
                (tmp / name).write_text(text)
            sources = GENERATED_SOURCES + WRAPPER_SOURCES[fmi_version]
            if fmi_version == "2":
                md = render_model_description_fmi2(model, table, guid, sources)
            else:
                from fmu_plant.fmi3 import render_build_description, render_model_description_fmi3

                md = render_model_description_fmi3(model, table, guid)
                (tmp / "buildDescription.xml").write_text(render_build_description(sources))
            lib = tmp / (MODEL_IDENTIFIER + shared_library_suffix())
            include_dirs = [tmp, fmi_include_dir(fmi_version)]
            check_warnings([tmp / s for s in sources if s != "model_functions.c"], include_dirs)
            compile_shared([tmp / s for s in sources], lib, include_dirs, hidden=True, extra_flags=extra_flags)
            _zip_fmu(cached_path, md, lib, tmp, sources, fmi_version)
            record_entry(cached_path)
            _log.info("plant FMU: packaged %s in %.1f s", cached_path.name, time.perf_counter() - started)
    store_json_entry(recipe, {"fmu": cached_path.name})
    if output is not None:
        output = copy_out(cached_path, output)
    return BuiltFmu(output or cached_path, spec, fmi_version, cached, time.perf_counter() - started)


def recipe_key(spec: ModelSpec, fmi_version: str, extra_flags: tuple[str, ...] = ()) -> str:
    """A key of everything the plant FMU of ``spec`` is made from, computed without building the model.

    Every file of the ``fmu_plant`` package (the model, its variable table, the
    renderers, the C core and wrappers), the build settings and the versions of
    CasADi (its code generator), NumPy and fmpy (the FMI headers). It names a
    small entry ``fmu/recipe-KEY.json`` that points to the FMU built from it,
    so that a cache hit skips the model's construction and code generation
    (which the FMU's own content key needs).
    """
    import fmpy
    import numpy

    parts = ["plant-recipe-v1", fmi_version, repr(spec), platform_folder(fmi_version),
             *compile_flags(hidden=True, extra_flags=extra_flags), *STRICT_FLAGS, ca.__version__,
             numpy.__version__, fmpy.__version__]
    return content_key(parts + package_files(Path(__file__).resolve().parent))


def package_files(package: Path) -> list[str | bytes]:
    """Name and content of every file under ``package`` (sorted; no ``__pycache__``), for a cache key."""
    parts: list[str | bytes] = []
    for path in sorted(p for p in package.rglob("*") if p.is_file() and "__pycache__" not in p.parts):
        parts += [path.relative_to(package).as_posix(), path.read_bytes()]
    return parts


def _cached_by_recipe(recipe: Path) -> Path | None:
    """The cached FMU the entry ``recipe`` points to, when both are intact; None otherwise."""
    stored = load_json_entry(recipe)
    name = stored.get("fmu") if isinstance(stored, dict) else None
    if not isinstance(name, str) or Path(name).name != name or not name.endswith(".fmu"):
        return None
    path = cache_root() / "fmu" / name
    return path if entry_valid(path) else None


def _zip_fmu(path: Path, model_description: str, lib: Path, src_dir: Path, sources: list[str],
             fmi_version: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".fmu", dir=path.parent)
    os.close(fd)
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", model_description)
            z.write(lib, f"binaries/{platform_folder(fmi_version)}/{lib.name}")
            for name in sources + HEADERS + GENERATED_HEADERS:
                z.write(src_dir / name, f"sources/{name}")
            if fmi_version == "3":
                z.write(src_dir / "buildDescription.xml", "sources/buildDescription.xml")
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise

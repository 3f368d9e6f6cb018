"""SSP 1.0 archives: the system model, the writer and the schema check.

An SSP (System Structure and Parameterization, Modelica Association, 1.0) is a
zip archive holding ``SystemStructure.ssd`` (the components, their connectors,
the connections, parameter bindings and the default experiment) and resources
(FMUs, parameter value files ``.ssv``). What we write:

* one flat ``ssd:System``; each component an FMU under ``resources/<name>.fmu``
  with its connectors (every output, the connected inputs) typed as in the FMU;
* one ``ssd:Connection`` per connection of the master's wiring;
* per component a ``ssd:ParameterBinding`` to ``resources/<name>.ssv`` (FMU
  variable names: SSP's rule for component bindings);
* ``ssd:DefaultExperiment`` with ``startTime`` and ``stopTime``. SSP 1.0 has no
  field for a communication step, so the step and the ordering are in an
  annotation of type :data:`ANNOTATION_TYPE` (neither fmpy's ``simulate_ssp``
  nor fmu-manipulation-toolbox 2.0 reads a step from the SSD: both take it as
  an argument);
* optional extra resources (``resources/tentacle-cosim/...``: the scenario as run).

The archive is written to a temporary file beside the target and renamed, and
checked against the SSP 1.0 schemas that fmpy ships before the rename.
"""

from __future__ import annotations

import functools
import os
import tempfile
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lxml import etree

from cosim.master import Connection

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
TC_NS = "urn:tentacle-cosim:ssp-experiment:1"
ANNOTATION_TYPE = "org.tentacle-cosim.experiment"
FMU_TYPE = "application/x-fmu-sharedlibrary"
SSD_NAME = "SystemStructure.ssd"
NSMAP = {"ssd": SSD_NS, "ssc": SSC_NS, "ssv": SSV_NS}

#: SSP connector / parameter types we write and read, by FMI type name (FMI 2 and FMI 3 names).
VALUE_TYPES = {"Real": "Real", "Float64": "Real", "Float32": "Real", "Integer": "Integer", "Int32": "Integer",
               "Boolean": "Boolean"}


class SspError(ValueError):
    """An SSP archive, or a system to be written as one, is not acceptable."""


@dataclass(frozen=True)
class Connector:
    """A connector of a component: an FMU variable exposed in the SSD."""

    name: str
    kind: str  # "input", "output", "parameter"
    type: str = "Real"  # "Real", "Integer", "Boolean"


@dataclass
class Component:
    """An FMU component of the system.

    ``fmu`` is the local file (written into the archive as ``source``, or
    extracted from it by the reader); ``parameters`` are bound values by FMU
    variable name.
    """

    name: str
    fmu: Path
    source: str
    connectors: list[Connector] = field(default_factory=list)
    parameters: dict[str, float | int | bool] = field(default_factory=dict)
    description: Any = field(default=None, repr=False, compare=False)  # the FMU's model description (reader)

    @functools.cached_property
    def variables(self) -> dict[str, Any]:
        """The FMU's variables by name (from :attr:`description`)."""
        return {v.name: v for v in self.description.modelVariables} if self.description is not None else {}


@dataclass(frozen=True)
class Experiment:
    """The default experiment: times (s), the communication step and the ordering when known."""

    start: float = 0.0
    stop: float | None = None
    step: float | None = None
    ordering: str | None = None


@dataclass
class System:
    """A flat system of FMU components wired by connections ``component.connector``."""

    name: str
    components: list[Component]
    connections: list[Connection]
    experiment: Experiment = field(default_factory=Experiment)
    extra_files: dict[str, bytes] = field(default_factory=dict)  # archive path -> content

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(name)


def split_path(path: str) -> tuple[str, str]:
    """``"plant.arm1.q[5]"`` -> ``("plant", "arm1.q[5]")`` (component names hold no dot)."""
    element, _, connector = path.partition(".")
    return element, connector


def schema_dir() -> Path:
    """The SSP 1.0 XML schemas shipped with fmpy."""
    import fmpy

    return Path(fmpy.__file__).parent / "ssp" / "schema"


_SCHEMAS: dict[str, etree.XMLSchema] = {}


def schema(name: str) -> etree.XMLSchema:
    """``SystemStructureDescription.xsd`` or ``SystemStructureParameterValues.xsd``, parsed once."""
    if name not in _SCHEMAS:
        _SCHEMAS[name] = etree.XMLSchema(file=str(schema_dir() / name))
    return _SCHEMAS[name]


def validate_xml(root: etree._Element, schema_name: str, where: str) -> None:
    """Raise :class:`SspError` listing the schema violations of ``root`` (``where`` names the file)."""
    xsd = schema(schema_name)
    if not xsd.validate(root):
        problems = [f"line {e.line}: {e.message}" for e in xsd.error_log][:5]
        raise SspError(f"{where}: expected a document valid against the SSP 1.0 schema {schema_name}, got: "
                       + "; ".join(problems))


def validate_archive(path: Path) -> None:
    """Check ``SystemStructure.ssd`` and every ``.ssv`` of the archive at ``path`` against the SSP 1.0 schemas."""
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        if SSD_NAME not in names:
            raise SspError(f"{path}: expected {SSD_NAME} in the archive, found {', '.join(names[:8]) or 'nothing'}")
        validate_xml(_parse(zf.read(SSD_NAME), SSD_NAME), "SystemStructureDescription.xsd", f"{path}:{SSD_NAME}")
        for name in names:
            if name.endswith(".ssv"):
                validate_xml(_parse(zf.read(name), name), "SystemStructureParameterValues.xsd", f"{path}:{name}")


def _parse(data: bytes, where: str) -> etree._Element:
    try:
        return etree.fromstring(data, parser=etree.XMLParser(resolve_entities=False, no_network=True))
    except etree.XMLSyntaxError as exc:
        raise SspError(f"{where}: expected well-formed XML, got {exc}") from None


# -- writing ------------------------------------------------------------------------------------------------
def _q(ns: str, tag: str) -> str:
    return f"{{{ns}}}{tag}"


def _value_text(value: float | int | bool, type_: str) -> str:
    if type_ == "Boolean":
        return "true" if value else "false"
    if type_ == "Integer":
        return str(int(value))
    return repr(float(value))  # shortest text that reads back to the same double


def value_type(value: float | int | bool) -> str:
    """The SSP type of a parameter value: Boolean for a bool, Integer for an int, Real otherwise."""
    if isinstance(value, bool):
        return "Boolean"
    return "Integer" if isinstance(value, int) else "Real"


def ssv_document(name: str, parameters: Mapping[str, float | int | bool]) -> bytes:
    """An ``ssv:ParameterSet`` of ``parameters`` (typed by :func:`value_type`)."""
    root = etree.Element(_q(SSV_NS, "ParameterSet"), nsmap={"ssv": SSV_NS}, version="1.0", name=name)
    params = etree.SubElement(root, _q(SSV_NS, "Parameters"))
    for pname, value in parameters.items():
        p = etree.SubElement(params, _q(SSV_NS, "Parameter"), name=pname)
        type_ = value_type(value)
        etree.SubElement(p, _q(SSV_NS, type_), value=_value_text(value, type_))
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def ssd_document(system: System, generation_tool: str) -> bytes:
    """``SystemStructure.ssd`` of ``system`` (parameter values in ``resources/<component>.ssv``)."""
    root = etree.Element(_q(SSD_NS, "SystemStructureDescription"), nsmap=NSMAP, version="1.0",
                         name=system.name, generationTool=generation_tool)
    sys_el = etree.SubElement(root, _q(SSD_NS, "System"), name=system.name)
    elements = etree.SubElement(sys_el, _q(SSD_NS, "Elements"))
    for comp in system.components:
        c = etree.SubElement(elements, _q(SSD_NS, "Component"), name=comp.name, type=FMU_TYPE, source=comp.source)
        if comp.connectors:
            conns = etree.SubElement(c, _q(SSD_NS, "Connectors"))
            for con in comp.connectors:
                e = etree.SubElement(conns, _q(SSD_NS, "Connector"), name=con.name, kind=con.kind)
                etree.SubElement(e, _q(SSC_NS, con.type))
        if comp.parameters:
            bindings = etree.SubElement(c, _q(SSD_NS, "ParameterBindings"))
            etree.SubElement(bindings, _q(SSD_NS, "ParameterBinding"), source=ssv_path(comp.name))
    if system.connections:
        conns = etree.SubElement(sys_el, _q(SSD_NS, "Connections"))
        for conn in system.connections:
            se, sc = split_path(conn.source)
            ee, ec = split_path(conn.target)
            etree.SubElement(conns, _q(SSD_NS, "Connection"), startElement=se, startConnector=sc,
                             endElement=ee, endConnector=ec)
    exp = system.experiment
    attrs = {"startTime": repr(float(exp.start))}
    if exp.stop is not None:
        attrs["stopTime"] = repr(float(exp.stop))
    de = etree.SubElement(root, _q(SSD_NS, "DefaultExperiment"), **attrs)
    if exp.step is not None or exp.ordering is not None:
        anns = etree.SubElement(de, _q(SSD_NS, "Annotations"))
        ann = etree.SubElement(anns, _q(SSC_NS, "Annotation"), type=ANNOTATION_TYPE)
        tc = {k: v for k, v in (("stepSize", None if exp.step is None else repr(float(exp.step))),
                                ("ordering", exp.ordering)) if v is not None}
        etree.SubElement(ann, _q(TC_NS, "Experiment"), nsmap={"tc": TC_NS}, **tc)
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def ssv_path(component: str) -> str:
    return f"resources/{component}.ssv"


def _check_system(system: System) -> None:
    names = [c.name for c in system.components]
    for n in names:
        if not n or "." in n:
            raise SspError(f"component name: expected a non-empty name without '.', got {n!r}")
    if len(set(names)) != len(names):
        raise SspError(f"component names: expected unique names, got {names}")
    for c in system.components:
        if not Path(c.fmu).is_file():
            raise SspError(f"component {c.name!r}: expected an FMU file, got {str(c.fmu)!r} (no such file)")
    for conn in system.connections:
        for path, kind in ((conn.source, "output"), (conn.target, "input")):
            element, connector = split_path(path)
            if element not in names:
                raise SspError(f"connection {conn.source} -> {conn.target}: expected a component name, "
                               f"got {element!r} (components: {', '.join(names)})")
            declared = {x.name: x.kind for x in system.component(element).connectors}
            if declared.get(connector) != kind:
                raise SspError(f"connection {conn.source} -> {conn.target}: expected an {kind} connector of "
                               f"{element!r}, got {connector!r}")


def write_ssp(system: System, path: Path, generation_tool: str = "tentacle-cosim") -> Path:
    """Write ``system`` as an SSP archive at ``path`` (atomically: temporary file, check, rename)."""
    _check_system(system)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.writestr(SSD_NAME, ssd_document(system, generation_tool))
            for comp in system.components:
                zf.write(comp.fmu, comp.source)
                if comp.parameters:
                    zf.writestr(ssv_path(comp.name), ssv_document(comp.name, comp.parameters))
            for name, data in system.extra_files.items():
                zf.writestr(name, data)
        validate_archive(Path(tmp))
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def fmu_connectors(description: object, inputs: Sequence[str] | None = None) -> list[Connector]:
    """Connectors of an FMU: every output and the ``inputs`` given (all inputs when None), in FMU order."""
    chosen = set(inputs) if inputs is not None else None
    out = []
    for v in description.modelVariables:
        if v.type not in VALUE_TYPES:
            continue
        if v.causality == "output" or (v.causality == "input" and (chosen is None or v.name in chosen)):
            out.append(Connector(v.name, v.causality, VALUE_TYPES[v.type]))
    return out

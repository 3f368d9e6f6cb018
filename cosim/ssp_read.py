"""Reading an SSP 1.0 archive (ours or another tool's) into a :class:`cosim.ssp_format.System`.

Checked at the boundary, each error naming the element: the archive and its
``SystemStructure.ssd`` (schema-valid SSP 1.0), every component's FMU resource,
every connector against its FMU's variables (name and causality), every
connection's ends (a known component, a declared connector of the right kind,
no input driven twice), every bound parameter against the FMU (a variable whose
start value may be set). Parameter values come from ``ssv`` files or inline
``ssd:ParameterValues``, with SSP's precedence (later bindings win, a system's
bindings win over a component's; ``prefix`` honoured).

What a flat fixed-step master cannot run is refused with a message: nested
systems, system-level connectors, signal dictionaries, parameter mappings and
connection transformations.
"""

from __future__ import annotations

import zipfile
from difflib import get_close_matches
from pathlib import Path, PurePosixPath

from lxml import etree

from cosim.master import Connection
from cosim.ssp_format import (
    ANNOTATION_TYPE,
    FMU_TYPE,
    SSC_NS,
    SSD_NAME,
    SSD_NS,
    SSV_NS,
    TC_NS,
    VALUE_TYPES,
    Component,
    Connector,
    Experiment,
    SspError,
    System,
    _parse,
    validate_xml,
)

_NS = {"ssd": SSD_NS, "ssc": SSC_NS, "ssv": SSV_NS}


def _near(name: str, candidates: list[str]) -> str:
    close = get_close_matches(name, candidates, n=3, cutoff=0.6)
    return f"; nearest: {', '.join(close)}" if close else ""


def _describe(el: etree._Element) -> str:
    """``<ssd:Connection startElement="a" ...> (line 12)``: how an error names an element."""
    tag = etree.QName(el).localname
    attrs = " ".join(f'{k}="{v}"' for k, v in el.attrib.items())
    return f"<{tag}{' ' + attrs if attrs else ''}> (line {el.sourceline})"


def _resolve(source: str, where: str) -> str:
    """An archive member name for a relative URI ``source`` (relative to the SSD at the root)."""
    if "://" in source or source.startswith("/"):
        raise SspError(f"{where}: expected a source inside the archive (a relative path), got {source!r}")
    parts = []
    for part in PurePosixPath(source).parts:
        if part == "..":
            if not parts:
                raise SspError(f"{where}: expected a source inside the archive, got {source!r}")
            parts.pop()
        elif part != ".":
            parts.append(part)
    return "/".join(parts)


def _parameter_set(root: etree._Element, where: str) -> dict[str, float | int | bool | str]:
    values: dict[str, float | int | bool | str] = {}
    for p in root.findall("ssv:Parameters/ssv:Parameter", _NS):
        name = p.get("name")
        typed = [c for c in p if isinstance(c.tag, str) and etree.QName(c).namespace == SSV_NS]
        if not typed:
            raise SspError(f"{where}: parameter {name!r}: expected a typed value (ssv:Real...)")
        kind, text = etree.QName(typed[0]).localname, typed[0].get("value")
        try:
            if kind == "Real":
                values[name] = float(text)
            elif kind == "Integer":
                values[name] = int(text)
            elif kind == "Boolean":
                values[name] = text.strip() in ("true", "1")
            else:
                raise SspError(f"{where}: parameter {name!r}: expected a Real, Integer or Boolean value, "
                               f"got ssv:{kind}")
        except (TypeError, ValueError):
            raise SspError(f"{where}: parameter {name!r}: expected a {kind} value, got {text!r}") from None
    return values


class _Reader:
    def __init__(self, path: Path, workdir: Path) -> None:
        self.path, self.workdir = path, workdir
        if not path.is_file():
            raise FileNotFoundError(f"SSP: expected an existing .ssp file, got {str(path)!r}")
        try:
            self.zf = zipfile.ZipFile(path)
        except zipfile.BadZipFile:
            raise SspError(f"{path}: expected an SSP archive (a zip file), got something else") from None
        self.members = set(self.zf.namelist())

    def read(self) -> System:
        with self.zf:
            if SSD_NAME not in self.members:
                raise SspError(f"{self.path}: expected {SSD_NAME} at the root of the archive, found "
                               f"{', '.join(sorted(self.members)[:8]) or 'an empty archive'}")
            root = _parse(self.zf.read(SSD_NAME), f"{self.path}:{SSD_NAME}")
            self.where = f"{self.path.name}:{SSD_NAME}"
            validate_xml(root, "SystemStructureDescription.xsd", self.where)
            sys_el = root.find("ssd:System", _NS)
            self._refuse(sys_el)
            components = [self._component(c) for c in sys_el.findall("ssd:Elements/ssd:Component", _NS)]
            if not components:
                raise SspError(f"{self.where}: {_describe(sys_el)}: expected at least one ssd:Component")
            by_name = {c.name: c for c in components}
            if len(by_name) != len(components):
                raise SspError(f"{self.where}: component names: expected unique names, got "
                               f"{[c.name for c in components]}")
            for name, values in self._bindings(sys_el, system=True).items():
                comp_name, _, var = name.partition(".")
                if comp_name not in by_name or not var:
                    raise SspError(f"{self.where}: {_describe(sys_el)}: parameter {name!r}: expected "
                                   f"'component.variable' with a known component{_near(comp_name, list(by_name))}")
                self._check_parameter(by_name[comp_name], var, f"system binding, parameter {name!r}")
                by_name[comp_name].parameters[var] = values
            connections = self._connections(sys_el, by_name)
            extra = {n: self.zf.read(n) for n in self.members if n.startswith("resources/tentacle-cosim/")}
            return System(sys_el.get("name"), components, connections, self._experiment(root), extra)

    def _refuse(self, sys_el: etree._Element) -> None:
        for path, what in (("ssd:Elements/ssd:System", "nested systems"),
                           ("ssd:Elements/ssd:SignalDictionaryReference", "signal dictionary references"),
                           ("ssd:Connectors/ssd:Connector", "system connectors (inputs/outputs of the system)"),
                           ("ssd:SignalDictionaries", "signal dictionaries")):
            el = sys_el.find(path, _NS)
            if el is not None:
                raise SspError(f"{self.where}: {_describe(el)}: {what} are not supported; expected a flat system "
                               "of FMU components connected to each other")

    # -- components --------------------------------------------------------------------------------------
    def _component(self, el: etree._Element) -> Component:
        from cosim.fmu_block import read_description

        name, source = el.get("name"), el.get("source")
        what = f"{self.where}: {_describe(el)}"
        if "." in name:
            raise SspError(f"{what}: expected a component name without '.', got {name!r}")
        if el.get("type", FMU_TYPE) != FMU_TYPE:
            raise SspError(f"{what}: expected type {FMU_TYPE!r} (an FMU), got {el.get('type')!r}")
        member = _resolve(source, what)
        if member not in self.members:
            fmus = sorted(m for m in self.members if m.endswith(".fmu"))
            raise SspError(f"{what}: source {source!r}: expected an FMU in the archive, found none"
                           f"{_near(member, fmus) or ' (archive FMUs: ' + (', '.join(fmus) or 'none') + ')'}")
        target = self.workdir / f"{name}.fmu"
        target.write_bytes(self.zf.read(member))
        try:
            md = read_description(target)
        except (OSError, ValueError) as exc:
            raise SspError(f"{what}: source {source!r}: {exc}") from None
        if md.coSimulation is None:
            raise SspError(f"{what}: source {source!r}: expected a Co-Simulation FMU")
        comp = Component(name, target, source, description=md)
        for c in el.findall("ssd:Connectors/ssd:Connector", _NS):
            comp.connectors.append(self._connector(comp, c))
        for pname, value in self._bindings(el, system=False).items():
            self._check_parameter(comp, pname, f"parameter {pname!r}")
            comp.parameters[pname] = value
        return comp

    def _connector(self, comp: Component, el: etree._Element) -> Connector:
        name, kind = el.get("name"), el.get("kind")
        what = f"{self.where}: component {comp.name!r}: {_describe(el)}"
        var = comp.variables.get(name)
        if var is None:
            raise SspError(f"{what}: expected a variable of {comp.source}, got {name!r}"
                           f"{_near(name, list(comp.variables))}")
        expected = {"input": ("input",), "output": ("output",), "parameter": ("parameter", "input"),
                    "calculatedParameter": ("calculatedParameter",)}.get(kind, ())
        if var.causality not in expected:
            raise SspError(f"{what}: kind {kind!r} expects FMU causality {' or '.join(expected) or '?'}, "
                           f"got {var.causality!r}")
        if var.type not in VALUE_TYPES:
            raise SspError(f"{what}: expected a Real, Integer or Boolean variable, got {var.type}")
        return Connector(name, kind, VALUE_TYPES[var.type])

    def _check_parameter(self, comp: Component, name: str, what: str) -> None:
        var = comp.variables.get(name)
        where = f"{self.where}: component {comp.name!r}: {what}"
        settable = [n for n, v in comp.variables.items() if v.causality == "parameter"]
        if var is None:
            raise SspError(f"{where}: expected a parameter of {comp.source}, got an unknown name"
                           f"{_near(name, settable)}")
        if var.causality != "parameter" or var.variability == "constant":
            raise SspError(f"{where}: expected a parameter (a start value the master may set), got a "
                           f"{var.variability} {var.causality} variable")
        if var.type not in VALUE_TYPES:
            raise SspError(f"{where}: expected a Real, Integer or Boolean parameter, got {var.type}")

    # -- parameter bindings ------------------------------------------------------------------------------
    def _bindings(self, el: etree._Element, system: bool) -> dict[str, float | int | bool]:
        values: dict[str, float | int | bool] = {}
        for b in el.findall("ssd:ParameterBindings/ssd:ParameterBinding", _NS):
            what = f"{self.where}: {_describe(b)}"
            if b.find("ssd:ParameterMapping", _NS) is not None:
                raise SspError(f"{what}: parameter mappings are not supported; expected the FMU variable names")
            if b.get("type", "application/x-ssp-parameter-set") != "application/x-ssp-parameter-set":
                raise SspError(f"{what}: expected type 'application/x-ssp-parameter-set', got {b.get('type')!r}")
            if b.get("sourceBase", "SSD") != "SSD":
                raise SspError(f"{what}: sourceBase='component' is not supported; expected an SSV in the archive")
            source = b.get("source")
            if source is not None:
                member = _resolve(source, what)
                if member not in self.members:
                    raise SspError(f"{what}: expected the parameter file {source!r} in the archive, found none")
                root = _parse(self.zf.read(member), f"{self.path.name}:{member}")
                validate_xml(root, "SystemStructureParameterValues.xsd", f"{self.path.name}:{member}")
                sets = [root]
            else:
                sets = b.findall("ssd:ParameterValues/ssv:ParameterSet", _NS)
                if not sets:
                    raise SspError(f"{what}: expected a source or inline ssd:ParameterValues/ssv:ParameterSet")
            prefix = b.get("prefix", "")
            for s in sets:
                for name, value in _parameter_set(s, what).items():
                    values[prefix + name] = value
        return values

    # -- connections -------------------------------------------------------------------------------------
    def _connections(self, sys_el: etree._Element, by_name: dict[str, Component]) -> list[Connection]:
        out, driven = [], {}
        for c in sys_el.findall("ssd:Connections/ssd:Connection", _NS):
            what = f"{self.where}: {_describe(c)}"
            if len(c):
                child = etree.QName(c[0]).localname if isinstance(c[0].tag, str) else "?"
                if child not in ("ConnectionGeometry", "Annotations"):
                    raise SspError(f"{what}: connection transformations ({child}) are not supported")
            ends = []
            for end, kind in (("start", "output"), ("end", "input")):
                element, connector = c.get(f"{end}Element"), c.get(f"{end}Connector")
                if element is None:
                    raise SspError(f"{what}: expected {end}Element naming a component (system connectors are "
                                   "not supported)")
                if element not in by_name:
                    raise SspError(f"{what}: {end}Element: expected a component, got {element!r}"
                                   f"{_near(element, list(by_name)) or ' (components: ' + ', '.join(by_name) + ')'}")
                kinds = {x.name: x.kind for x in by_name[element].connectors}
                if connector not in kinds:
                    raise SspError(f"{what}: {end}Connector: expected a connector of component {element!r}, got "
                                   f"{connector!r}{_near(connector, list(kinds))}")
                if kinds[connector] != kind:
                    raise SspError(f"{what}: {end}Connector: expected an {kind} connector, got {connector!r} of "
                                   f"kind {kinds[connector]!r}")
                ends.append(f"{element}.{connector}")
            if ends[1] in driven:
                raise SspError(f"{what}: {ends[1]} is driven twice (also by {driven[ends[1]]}); expected one source")
            driven[ends[1]] = ends[0]
            out.append(Connection(*ends))
        return out

    # -- experiment --------------------------------------------------------------------------------------
    def _experiment(self, root: etree._Element) -> Experiment:
        de = root.find("ssd:DefaultExperiment", _NS)
        if de is None:
            return Experiment()
        start = float(de.get("startTime", 0.0))
        stop = float(de.get("stopTime")) if de.get("stopTime") is not None else None
        step = ordering = None
        for ann in de.findall("ssd:Annotations/ssc:Annotation", _NS):
            if ann.get("type") == ANNOTATION_TYPE:
                tc = ann.find(f"{{{TC_NS}}}Experiment")
                if tc is not None:
                    step = float(tc.get("stepSize")) if tc.get("stepSize") else None
                    ordering = tc.get("ordering")
        return Experiment(start, stop, step, ordering)


def read_ssp(path: str | Path, workdir: str | Path) -> System:
    """Read the SSP at ``path``; its FMUs are extracted into ``workdir`` (``<component>.fmu``).

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    SspError
        The archive, the SSD, a resource, a connector, a connection or a parameter is not acceptable;
        the message names the element (tag, attributes, line).
    """
    return _Reader(Path(path), Path(workdir)).read()


def fmpy_parameter_set(system: System) -> object:
    """The system's bound parameters as an fmpy ``ParameterSet`` (names ``component.variable``).

    fmpy's ``simulate_ssp`` does not read the SSD's parameter bindings: it applies
    only the ``parameter_set`` argument, matching names by the component prefix.
    """
    from fmpy.ssp.ssd import Parameter, ParameterSet

    params = []
    for comp in system.components:
        for name, value in comp.parameters.items():
            params.append(Parameter(name=f"{comp.name}.{name}", type="Real", value=value))
    return ParameterSet(name=system.name, parameters=params)

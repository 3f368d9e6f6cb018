"""SSP 1.0: writing (schema-valid), reading (errors naming the element), running with our master, importers.

The system of these tests is two plant FMUs coupled both ways (``plant`` and ``twin``: a few torques of each
driven by object rates and angles of the other), with a bound parameter on each. It needs no block FMU and
still has what the importer comparison needs: two FMUs exchanging values every step in a loop.
The closed loop of the paper scenario (block FMUs) is tested in ``test_ssp_closed_loop.py``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from lxml import etree

from cosim.master import Connection
from cosim.ssp_format import (
    Component,
    Experiment,
    SspError,
    System,
    fmu_connectors,
    schema_dir,
    split_path,
    write_ssp,
)
from cosim.ssp_read import read_ssp
from cosim.ssp_run import assemble_ssp, run_ssp_assembly

STEP, STOP = 1e-3, 2.0
COUPLING = [("plant.object.dx", "twin.arm1.T[1]"), ("twin.object.dz", "plant.arm2.T[1]"),
            ("plant.object.phi", "twin.arm2.T[4]"), ("twin.object.dphi", "plant.arm1.T[6]")]
PARAMS = {"plant": {"object.m": 1.2}, "twin": {"g": 9.0}}
ROOT = Path(__file__).resolve().parents[1]


def twin_system(fmu: Path) -> System:
    md = read_model_description(str(fmu))
    conns = [Connection(a, b) for a, b in COUPLING]
    comps = []
    for name in ("plant", "twin"):
        inputs = [split_path(c.target)[1] for c in conns if split_path(c.target)[0] == name]
        comps.append(Component(name, fmu, f"resources/{name}.fmu", fmu_connectors(md, inputs), dict(PARAMS[name])))
    return System("twins", comps, conns, Experiment(0.0, STOP, STEP, "parallel"))


@pytest.fixture(scope="module")
def twin_ssp(plant_fmu, tmp_path_factory) -> Path:
    return write_ssp(twin_system(plant_fmu()), tmp_path_factory.mktemp("ssp") / "twins.ssp")


def rewrite(src: Path, dst: Path, member: str, edit) -> Path:
    """A copy of the archive ``src`` with ``member`` edited (``edit(text) -> text``; ``edit=None`` drops it)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == member:
                if edit is None:
                    continue
                data = edit(data.decode()).encode()
            zout.writestr(info.filename, data)
    return dst


# -- writing ----------------------------------------------------------------------------------------------------
def test_archive_validates_against_the_ssp_schemas(twin_ssp):
    """SystemStructure.ssd and the .ssv files against fmpy's SSP 1.0 XSDs, with two validators."""
    import xmlschema

    with zipfile.ZipFile(twin_ssp) as zf:
        names = zf.namelist()
        assert {"SystemStructure.ssd", "resources/plant.fmu", "resources/twin.fmu", "resources/plant.ssv",
                "resources/twin.ssv"} <= set(names)
        files = [("SystemStructure.ssd", "SystemStructureDescription.xsd"),
                 ("resources/plant.ssv", "SystemStructureParameterValues.xsd"),
                 ("resources/twin.ssv", "SystemStructureParameterValues.xsd")]
        for member, xsd in files:
            data = zf.read(member)
            schema = etree.XMLSchema(file=str(schema_dir() / xsd))
            assert schema.validate(etree.fromstring(data)), schema.error_log
            xmlschema.XMLSchema(str(schema_dir() / xsd)).validate(data.decode())
        ssd = etree.fromstring(zf.read("SystemStructure.ssd"))
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription"}
    conns = [(f"{c.get('startElement')}.{c.get('startConnector')}", f"{c.get('endElement')}.{c.get('endConnector')}")
             for c in ssd.findall("ssd:System/ssd:Connections/ssd:Connection", ns)]
    assert conns == COUPLING
    exp = ssd.find("ssd:DefaultExperiment", ns)
    assert float(exp.get("startTime")) == 0.0 and float(exp.get("stopTime")) == STOP


def test_write_refuses_a_connection_to_an_unknown_connector(plant_fmu, tmp_path):
    system = twin_system(plant_fmu())
    system.connections.append(Connection("plant.object.x", "twin.arm1.T[2]"))  # T[2] not declared
    with pytest.raises(SspError, match=r"expected an input connector of 'twin', got 'arm1.T\[2\]'"):
        write_ssp(system, tmp_path / "bad.ssp")
    assert list(tmp_path.iterdir()) == []  # nothing half-written


# -- reading ----------------------------------------------------------------------------------------------------
def test_read_gives_back_what_was_written(twin_ssp, tmp_path):
    system = read_ssp(twin_ssp, tmp_path)
    assert [c.name for c in system.components] == ["plant", "twin"]
    assert [(c.source, c.target) for c in system.connections] == COUPLING
    assert {c.name: c.parameters for c in system.components} == PARAMS
    assert system.experiment == Experiment(0.0, STOP, STEP, "parallel")
    assert all(c.fmu.is_file() and c.fmu.parent == tmp_path for c in system.components)


@pytest.mark.parametrize(("member", "old", "new", "message"), [
    ("SystemStructure.ssd", 'source="resources/twin.fmu"', 'source="resources/twim.fmu"',
     r"<Component name=\"twin\".*\(line \d+\): source 'resources/twim.fmu': expected an FMU in the archive, "
     r"found none; nearest: resources/twin.fmu"),
    ("SystemStructure.ssd", 'startElement="twin" startConnector="object.dz"',
     'startElement="twine" startConnector="object.dz"',
     r"<Connection startElement=\"twine\".*\(line \d+\): startElement: expected a component, got 'twine'; "
     r"nearest: twin"),
    ("SystemStructure.ssd", 'startConnector="object.dphi"', 'startConnector="object.dphy"',
     r"<Connection .*startConnector=\"object.dphy\".*: startConnector: expected a connector of component 'twin', "
     r"got 'object.dphy'; nearest: object.dphi"),
    ("resources/twin.ssv", 'name="g"', 'name="gravity"',
     r"component 'twin': parameter 'gravity': expected a parameter of resources/twin.fmu, got an unknown name"),
    ("SystemStructure.ssd", 'endConnector="arm2.T[1]"', 'endConnector="arm2.q[1]"',
     r"<Connection .*endConnector=\"arm2.q\[1\]\".*: endConnector: expected an input connector, got 'arm2.q\[1\]' "
     r"of kind 'output'"),
])
def test_hand_broken_ssp_gets_an_error_naming_the_element(twin_ssp, tmp_path, member, old, new, message):
    def edit(text: str) -> str:
        assert old in text
        return text.replace(old, new, 1)

    broken = rewrite(twin_ssp, tmp_path / "broken.ssp", member, edit)
    (tmp_path / "x").mkdir()
    with pytest.raises(SspError, match=message):
        read_ssp(broken, tmp_path / "x")


def test_missing_fmu_file_and_schema_violation_are_named(twin_ssp, tmp_path):
    (tmp_path / "x").mkdir()
    no_fmu = rewrite(twin_ssp, tmp_path / "no_fmu.ssp", "resources/plant.fmu", None)
    with pytest.raises(SspError, match=r"<Component name=\"plant\".*source 'resources/plant.fmu': expected an FMU"):
        read_ssp(no_fmu, tmp_path / "x")
    invalid = rewrite(twin_ssp, tmp_path / "invalid.ssp", "SystemStructure.ssd",
                      lambda text: text.replace('kind="input"', 'kind="entrance"', 1))
    with pytest.raises(SspError, match=r"SystemStructure.ssd: expected a document valid against the SSP 1.0 schema "
                                       r"SystemStructureDescription.xsd, got: line \d+: .*'entrance'"):
        read_ssp(invalid, tmp_path / "x")
    twice = rewrite(twin_ssp, tmp_path / "twice.ssp", "SystemStructure.ssd",
                    lambda text: text.replace('startConnector="object.phi"', 'startConnector="object.x"', 1)
                    .replace('endConnector="arm2.T[4]"', 'endConnector="arm1.T[1]"', 1))
    with pytest.raises(SspError, match=r"twin.arm1.T\[1\] is driven twice \(also by plant.object.dx\)"):
        read_ssp(twice, tmp_path / "x")


def test_inline_parameter_values_and_system_bindings(twin_ssp, tmp_path):
    """Inline ssd:ParameterValues on a component, and a system-level binding (component.variable) over it."""
    inline = ('<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
              '<ssv:ParameterSet version="1.0" name="p"><ssv:Parameters>'
              '<ssv:Parameter name="{name}"><ssv:Real value="{value}"/></ssv:Parameter>'
              '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding>'
              '</ssd:ParameterBindings>')

    def edit(text: str) -> str:
        text = text.replace('<ssd:ParameterBinding source="resources/twin.ssv"/>',
                            '<ssd:ParameterBinding source="resources/twin.ssv"/>'
                            '<ssd:ParameterBinding><ssd:ParameterValues><ssv:ParameterSet version="1.0" name="q">'
                            '<ssv:Parameters><ssv:Parameter name="object.m"><ssv:Real value="0.9"/></ssv:Parameter>'
                            '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding>', 1)
        return text

    edited = rewrite(twin_ssp, tmp_path / "inline.ssp", "SystemStructure.ssd", edit)
    (tmp_path / "x").mkdir()
    system = read_ssp(edited, tmp_path / "x")
    assert system.component("twin").parameters == {"g": 9.0, "object.m": 0.9}
    system_level = rewrite(edited, tmp_path / "system.ssp", "SystemStructure.ssd",
                           lambda text: text.replace("<ssd:Elements>", inline.format(name="twin.object.m", value=1.1)
                                                     + "<ssd:Elements>", 1))
    (tmp_path / "y").mkdir()
    assert read_ssp(system_level, tmp_path / "y").component("twin").parameters == {"g": 9.0, "object.m": 1.1}
    unknown = rewrite(edited, tmp_path / "unknown.ssp", "SystemStructure.ssd",
                      lambda text: text.replace("<ssd:Elements>", inline.format(name="twins.g", value=1.0)
                                                + "<ssd:Elements>", 1))
    (tmp_path / "z").mkdir()
    with pytest.raises(SspError, match=r"<System name=\"twins\".*parameter 'twins.g': expected 'component.variable' "
                                       r"with a known component; nearest: twin"):
        read_ssp(unknown, tmp_path / "z")


# -- running ----------------------------------------------------------------------------------------------------
def _run(ssp: Path, tmp_path: Path, ordering: str, parameters: bool = True):
    work = Path(tempfile.mkdtemp(dir=tmp_path))
    system = read_ssp(ssp, work)
    if not parameters:
        for c in system.components:
            c.parameters = {}
    result = run_ssp_assembly(assemble_ssp(system, ordering=ordering))
    assert result.completed, result.message
    return result


def test_parameters_reach_the_fmus(twin_ssp, tmp_path):
    with_params = _run(twin_ssp, tmp_path, "gauss-seidel")
    without = _run(twin_ssp, tmp_path, "gauss-seidel", parameters=False)
    assert with_params.names == without.names
    assert np.abs(with_params.data - without.data).max() > 1e-3


def test_orderings_differ_as_documented(twin_ssp, tmp_path):
    """gauss-seidel and jacobi read the twin like a Python block; parallel reads it after its step."""
    runs = {}
    for o in ("gauss-seidel", "jacobi", "parallel"):
        runs[o] = _run(twin_ssp, tmp_path, o)
    q = "plant.arm1.q[6]"
    for a, b in (("gauss-seidel", "jacobi"), ("jacobi", "parallel")):
        assert not np.array_equal(runs[a].column(q), runs[b].column(q))
    # Every ordering starts from the same initial outputs: row 0 of the plant is the same.
    assert np.array_equal(runs["jacobi"].data[0, :45], runs["parallel"].data[0, :45])


@pytest.mark.slow
def test_master_parallel_matches_the_container_and_fmpy_tracks_it(twin_ssp):
    """Our master (parallel) and fmu-manipulation-toolbox's container of the same .ssp: the same trajectory.

    Measured: bit for bit (both call doStep(t0 + k h, h) on the same FMUs with the same inputs). fmpy's
    simulate_ssp differs by its zero start values (the first step's inputs) and its accumulated time; on
    this system those change the outputs by ~2e-12 (the coupled values are zero or ~1e-2 at the start).
    """
    pytest.importorskip("fmu_manipulation_toolbox.assembly")
    from cosim.ssp_compare import aligned, container_table, fmpy_table, master_table

    master, system = master_table(twin_ssp, "parallel")
    container = container_table(twin_ssp, system, STEP, STOP)
    fmpy_res = fmpy_table(twin_ssp, system, STEP, STOP)
    names = [n for n in container if n != "time"]
    assert len(names) == 2 * 44
    ours, theirs = aligned(master, container, names)
    assert len(ours) == int(round(STOP / STEP)) + 1
    scale = 1 + np.abs(theirs).max(axis=0)
    assert np.max(np.abs(ours - theirs) / scale) <= 1e-9
    f, c = aligned(fmpy_res, container, names)
    assert np.max(np.abs(f - c) / scale) <= 1e-9


def test_cli_runs_an_ssp(twin_ssp, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(twin_ssp), "--out", str(out), "-q",
                           "--stop", "0.2"], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and summary["ordering"] == "parallel" and summary["steps"] == 200
    assert summary["components"] == ["plant", "twin"] and summary["figures"] is False
    header = (out / "results.csv").read_text().splitlines()[0]
    assert header.startswith('"time","plant.arm1.q[1]"') and '"twin.object.dphi"' in header
    bad = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(twin_ssp), "--set", "a.b=1", "--out",
                          str(tmp_path / "bad")], capture_output=True, text=True, cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert bad.returncode == 2 and "--set: only for a scenario" in bad.stderr


FOREIGN_SSD = """<?xml version="1.0" encoding="UTF-8"?>
<SystemStructureDescription xmlns="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:v="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="Other">
  <System name="Root">
    <Elements>
      <Component name="a" source="./models/../models/p.fmu">
        <Connectors>
          <Connector name="object.dx" kind="output"/>
          <Connector name="arm2.T[1]" kind="input"/>
        </Connectors>
        <ParameterBindings>
          <ParameterBinding prefix="object.">
            <ParameterValues><v:ParameterSet version="1.0" name="a"><v:Parameters>
              <v:Parameter name="m"><v:Real value="1.3"/></v:Parameter>
            </v:Parameters></v:ParameterSet></ParameterValues>
          </ParameterBinding>
        </ParameterBindings>
      </Component>
      <Component name="b" source="models/p.fmu">
        <Connectors>
          <Connector name="arm1.T[1]" kind="input"/>
          <Connector name="object.dz" kind="output"/>
        </Connectors>
      </Component>
    </Elements>
    <Connections>
      <Connection startElement="a" startConnector="object.dx" endElement="b" endConnector="arm1.T[1]"/>
      <Connection startElement="b" startConnector="object.dz" endElement="a" endConnector="arm2.T[1]"/>
    </Connections>
  </System>
  <DefaultExperiment startTime="0.0" stopTime="0.1"/>
</SystemStructureDescription>
"""


def test_another_tools_ssp_runs(plant_fmu, tmp_path):
    """Default namespace, untyped connectors, one FMU shared by two components, an inline binding with a prefix,
    no step in the SSP: read, refused without a step, run with one."""
    ssp = tmp_path / "other.ssp"
    with zipfile.ZipFile(ssp, "w") as zf:
        zf.writestr("SystemStructure.ssd", FOREIGN_SSD)
        zf.write(plant_fmu(), "models/p.fmu")
    (tmp_path / "x").mkdir()
    system = read_ssp(ssp, tmp_path / "x")
    assert system.component("a").parameters == {"object.m": 1.3}
    assert system.experiment == Experiment(0.0, 0.1, None, None)
    with pytest.raises(SspError, match="the SSP names no communication step.*expected --step"):
        assemble_ssp(system)
    result = run_ssp_assembly(assemble_ssp(system, step=1e-3))
    assert result.completed and result.steps == 100
    assert result.names[0] == "a.object.dx" and "b.object.dz" in result.names


def test_export_refuses_what_ssp_cannot_hold(tmp_path):
    from cosim.scenario import load
    from cosim.ssp_export import export_ssp

    with pytest.raises(SspError, match=r"simulation.controller_every: expected 1 for an SSP export .*got 2"):
        export_ssp(load("paper", {"simulation": {"controller_every": 2}}), tmp_path / "x.ssp")
    with pytest.raises(SspError, match=r"--fmi: expected '2' or '3', got '4'"):
        export_ssp(load("paper"), tmp_path / "x.ssp", fmi="4")
    assert list(tmp_path.iterdir()) == []


def test_ssp_run_refuses_a_record_too_large(twin_ssp, tmp_path):
    from cosim.ssp_run import run_ssp_file

    with pytest.raises(SspError, match=r"--stop: a run of 1e\+06 s at step 0.001 s records .* GiB"):
        run_ssp_file(twin_ssp, tmp_path / "out", stop=1e6, show_progress=False)
    assert not (tmp_path / "out").exists()

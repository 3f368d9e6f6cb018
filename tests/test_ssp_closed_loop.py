"""The paper scenario's closed loop exported as an SSP (plant + block FMUs) and run back by three importers.

Figures (benchmarks/bench_ssp_importers.py prints them): over 2 s, the Python blocks (gauss-seidel) and our
master running the .ssp with ``--ordering gauss-seidel`` agree bit for bit; our master with ``parallel`` (the
importers' scheme, with the container's initialization pass) equals fmu-manipulation-toolbox's container bit for
bit; fmpy's ``simulate_ssp`` (all connections start at 0: the controller's first
output is computed from zero angles) differs by 14.7 N in the contact forces after the first step, and its object
position stays within 0.51 mm of the container's (RMS 0.26 mm over 2 s, 0.13 mm over cycle 1).
"""

from __future__ import annotations

import logging
import zipfile

import numpy as np
import pytest

from cosim.assembly import assemble, block_configs
from cosim.scenario import load
from cosim.ssp_format import validate_archive

pytest.importorskip("fmu_plant.block_fmu")
STOP = 2.0


@pytest.fixture(scope="module")
def paper_ssp(tmp_path_factory):
    from cosim.ssp_export import export_ssp

    return export_ssp(load("paper"), tmp_path_factory.mktemp("paper") / "paper.ssp", fmi="2")


@pytest.mark.slow
def test_export_holds_the_masters_wiring_and_validates(paper_ssp, tmp_path):
    from cosim.ssp_read import read_ssp

    validate_archive(paper_ssp)
    scn = load("paper")
    asm = assemble(scn, configs=block_configs(scn))
    system = read_ssp(paper_ssp, tmp_path)
    assert [c.name for c in system.components] == ["plant", *asm.master.blocks]
    assert [(c.source, c.target) for c in system.connections] == [(c.source, c.target)
                                                                   for c in asm.master.connections]
    assert system.component("plant").parameters == asm.master.plant.parameters
    assert system.experiment.stop == pytest.approx(scn.data["simulation"]["stop"])
    assert system.experiment.step == scn.data["simulation"]["step"]
    with zipfile.ZipFile(paper_ssp) as zf:
        assert "resources/tentacle-cosim/scenario.toml" in zf.namelist()


@pytest.mark.slow
@pytest.mark.parametrize("ordering", ["gauss-seidel", "jacobi"])
def test_ssp_run_equals_the_python_blocks(paper_ssp, ordering, tmp_path):
    """The block FMUs read like Python blocks (set, get, step): the master's orderings give the Python runs.

    With ``jacobi`` the delayed connections start from the FMUs' outputs after initialization (computed from
    their inputs' start values), the Python blocks' from ``initial_outputs()`` (zeros): given the FMUs' start
    outputs, the Python run is the same.
    """
    from cosim.ssp_compare import aligned, master_table
    from cosim.ssp_read import read_ssp
    from cosim.ssp_run import assemble_ssp

    scn = load("paper", {"simulation": {"ordering": ordering}})
    master = assemble(scn, configs=block_configs(scn)).master
    if ordering == "jacobi":
        asm = assemble_ssp(read_ssp(paper_ssp, tmp_path), ordering="jacobi")
        for stepper in asm.steppers:
            stepper.reset()
            start = stepper.initial_outputs()
            master.blocks[stepper.name].initial_outputs = lambda start=start: start
        asm.close()
    res = master.run(STOP)
    py = {"time": res.data[:, 0], **{n: res.data[:, 1 + i] for i, n in enumerate(res.names)}}
    ours, _ = master_table(paper_ssp, ordering, stop=STOP)
    names = [n for n in py if n != "time"]
    assert set(names) <= set(ours)
    a, b = aligned(py, ours, names)
    assert len(a) == int(round(STOP / scn.data["simulation"]["step"])) + 1
    assert np.max(np.abs(a - b) / (1 + np.abs(a).max(axis=0))) <= 1e-12


@pytest.mark.slow
def test_importers_master_parallel_equals_the_container_fmpy_tracks(paper_ssp):
    pytest.importorskip("fmu_manipulation_toolbox.assembly")
    from cosim.ssp_compare import aligned, container_table, fmpy_table, master_table

    logging.getLogger("fmu_manipulation_toolbox").setLevel(logging.CRITICAL)
    ours, system = master_table(paper_ssp, "parallel", stop=STOP)
    step = system.experiment.step
    cont = container_table(paper_ssp, system, step, STOP)
    names = [n for n in cont if n != "time"]
    a, c = aligned(ours, cont, names)
    scale = 1 + np.abs(c).max(axis=0)
    assert len(a) == int(round(STOP / step)) + 1
    assert np.max(np.abs(a - c) / scale) <= 1e-9
    f, c2 = aligned(fmpy_table(paper_ssp, system, step, STOP), cont, names)
    ix, iz = names.index("plant.object.x"), names.index("plant.object.z")
    dpos = np.hypot(f[:, ix] - c2[:, ix], f[:, iz] - c2[:, iz])
    assert np.sqrt(np.mean(dpos ** 2)) <= 1e-3
    assert np.max(np.abs(f[0] - c2[0])) > 1.0  # the zero start values: visible after the first step


@pytest.mark.slow
def test_cli_export_and_run_back(paper_ssp, tmp_path):
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    out_ssp = tmp_path / "p.ssp"
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "export-ssp", "paper", "-o", str(out_ssp)],
                          capture_output=True, text=True, env=env, cwd=root)
    assert proc.returncode == 0, proc.stderr
    validate_archive(out_ssp)
    run = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(out_ssp), "--stop", "0.3", "-q",
                          "--out", str(tmp_path / "r")], capture_output=True, text=True, env=env, cwd=root)
    assert run.returncode == 0, run.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["ordering"] == "gauss-seidel" and summary["completed"] and summary["steps"] == 300
    assert summary["max_constraint_drift_m"] < 1e-9 and summary["meta"]["controller"] == "dsmc"
    assert summary["figures"] and any((tmp_path / "r" / "figures").glob("*.png"))


@pytest.mark.slow
def test_fmi3_export_runs_back_like_the_python_blocks(tmp_path):
    """``--fmi 3``: FMI 3.0 plant and block FMUs; our master runs them (fmpy's simulate_ssp runs FMI 2 only)."""
    from cosim.ssp_compare import aligned, master_table
    from cosim.ssp_export import export_ssp

    scn = load("paper")
    ssp = export_ssp(scn, tmp_path / "paper3.ssp", fmi="3")
    ours, system = master_table(ssp, "gauss-seidel", stop=0.5)
    assert {c.description.fmiVersion for c in system.components} == {"3.0"}  # read by read_ssp
    res = assemble(scn, configs=block_configs(scn)).master.run(0.5)
    py = {"time": res.data[:, 0], **{n: res.data[:, 1 + i] for i, n in enumerate(res.names)}}
    names = [n for n in py if n != "time"]
    a, b = aligned(py, ours, names)
    assert np.max(np.abs(a - b) / (1 + np.abs(a).max(axis=0))) <= 1e-12


@pytest.mark.slow
def test_estimated_load_loop_gauss_seidel_and_container(tmp_path):
    """paper-estimated (the load estimator in the loop, an algebraic feed of the force FMU's mass input).

    fmpy's simulate_ssp cannot run this one: its connections start at 0, so the force FMU's first step gets
    a mass of 0 kg and refuses it (fmi2DoStep returns an error); the container starts from the sources' outputs.
    """
    pytest.importorskip("fmu_manipulation_toolbox.assembly")
    from cosim.ssp_compare import aligned, container_table, master_table
    from cosim.ssp_export import export_ssp

    logging.getLogger("fmu_manipulation_toolbox").setLevel(logging.CRITICAL)
    scn = load("paper-estimated")
    ssp = export_ssp(scn, tmp_path / "est.ssp", fmi="2")
    stop = 0.5
    res = assemble(scn, configs=block_configs(scn)).master.run(stop)
    assert any(n.startswith("load.") for n in res.names)
    py = {"time": res.data[:, 0], **{n: res.data[:, 1 + i] for i, n in enumerate(res.names)}}
    gs, system = master_table(ssp, "gauss-seidel", stop=stop)
    names = [n for n in py if n != "time"]
    a, b = aligned(py, gs, names)
    assert np.max(np.abs(a - b) / (1 + np.abs(a).max(axis=0))) <= 1e-12
    ours, _ = master_table(ssp, "parallel", stop=stop)
    cont = container_table(ssp, system, system.experiment.step, stop)
    names = [n for n in cont if n != "time"]
    a, c = aligned(ours, cont, names)
    assert np.max(np.abs(a - c) / (1 + np.abs(c).max(axis=0))) <= 1e-9

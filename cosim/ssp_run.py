"""Run an SSP 1.0 archive with our master: ``tentacle-cosim run FILE.ssp``.

Every component is an FMU. The component named ``plant`` (else the first one)
is the master's plant (:class:`~cosim.fmu_block.FmuBlock`: its outputs read at
``t_k``, then a step over ``[t_k, t_k + h]`` with its inputs held); every other
component is a :class:`~cosim.fmu_block.FmuStepBlock` (inputs set, one step,
the outputs after it). The SSD's connections are the master's connections, the
bound parameters are the FMUs' start values.

Orderings (``--ordering``, else the SSP's tentacle-cosim annotation, else ``parallel``)
--------------------------------------------------------------------------------------
``gauss-seidel`` and ``jacobi``: the master's orderings, the non-plant
components read like Python blocks (:class:`FmuStepBlock` ``read="before"``:
inputs set at ``t_k``, outputs read, then the step). With our block FMUs these
are the runs of the Python blocks with the same ordering (bit for bit; with
``jacobi`` the delayed connections start from the FMUs' outputs after
initialization, where the Python blocks start from ``initial_outputs()``).
``parallel``: the FMI importers' scheme (fmu-manipulation-toolbox's container in
its default "parallel" mode; fmpy's ``simulate_ssp`` but for its zero start
values): every component reads what its sources output after their last step
(at ``t_0``: after initialization), then all step; the outputs are read after
the step (``read="after"``). The master runs it as ``jacobi`` with those
components: for a direct-feedthrough block this is one step of delay more
than ``jacobi``, with its state one step further. In the recorded table a
non-plant component's row ``k`` then holds its outputs after the step from
``t_k``.

An SSP we exported carries the scenario as run (``resources/tentacle-cosim/``):
the run is then summarised as ``tentacle-cosim run SCENARIO`` does (metrics in
``summary.json``, figures); any other SSP gets ``results.csv`` and a
``summary.json`` of the run itself.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cosim.fmu_block import FmuBlock, FmuStepBlock
from cosim.master import Master, RunResult
from cosim.ssp_format import SspError, System

PLANT = "plant"
SCENARIO_MEMBER = "resources/tentacle-cosim/scenario.toml"
META_MEMBER = "resources/tentacle-cosim/meta.json"
#: Orderings of an SSP run: the master's two, and the importers' parallel scheme.
SSP_ORDERINGS = ("gauss-seidel", "jacobi", "parallel")


@dataclass
class SspAssembly:
    """The master built from an SSP, the components it steps besides the plant, and the run's times."""

    master: Master
    steppers: list[FmuStepBlock]
    start: float
    stop: float
    ordering: str

    def close(self) -> None:
        for s in self.steppers:
            s.close()
        self.master.plant.close()


def _real_only(system: System) -> None:
    for comp in system.components:
        for name, value in comp.parameters.items():
            if not isinstance(value, float):
                raise SspError(f"component {comp.name!r}: parameter {name!r}: expected a Real value (the master "
                               f"sets Real start values only), got {type(value).__name__} {value!r}")
    for conn in system.connections:
        for path in (conn.source, conn.target):
            element, connector = path.split(".", 1)
            con = next(c for c in system.component(element).connectors if c.name == connector)
            if con.type != "Real":
                raise SspError(f"connection {conn.source} -> {conn.target}: expected Real connectors (the master "
                               f"exchanges Real values), got {con.type} {path}")


def assemble_ssp(system: System, step: float | None = None, stop: float | None = None,
                 ordering: str | None = None) -> SspAssembly:
    """The master for ``system``; ``step``, ``stop`` and ``ordering`` override the SSP's default experiment."""
    exp = system.experiment
    step = step if step is not None else exp.step
    stop = stop if stop is not None else exp.stop
    ordering = ordering or exp.ordering or "parallel"
    if step is None:
        raise SspError("step: the SSP names no communication step (SSP 1.0 has no field for it); expected --step")
    if stop is None:
        raise SspError("stop: the SSP's DefaultExperiment has no stopTime; expected --stop")
    if ordering not in SSP_ORDERINGS:
        raise SspError(f"ordering: expected one of {SSP_ORDERINGS}, got {ordering!r}")
    _real_only(system)
    connected = {c.target for c in system.connections}
    plant_name = PLANT if any(c.name == PLANT for c in system.components) else system.components[0].name
    fmus = {}
    for comp in system.components:
        inputs = [c.name for c in comp.connectors if c.kind == "input" and f"{comp.name}.{c.name}" in connected]
        outputs = [c.name for c in comp.connectors if c.kind == "output" and c.type == "Real"]
        cls = _PrimedPlant if comp.name == plant_name and ordering == "parallel" else FmuBlock
        fmus[comp.name] = cls(comp.fmu, name=comp.name, inputs=inputs, outputs=outputs, parameters=comp.parameters)
    read = "after" if ordering == "parallel" else "before"
    steppers = [FmuStepBlock(f, step, exp.start, read) for n, f in fmus.items() if n != plant_name]
    master = Master(fmus[plant_name], {s.name: s for s in steppers}, system.connections, step,
                    "jacobi" if ordering == "parallel" else ordering)
    return SspAssembly(master, steppers, exp.start, stop, ordering)


class _PrimedPlant(FmuBlock):
    """The plant FMU with its inputs set right after initialization (the container's start, ``parallel``)."""

    start_inputs: np.ndarray | None = None

    def initialize(self, start_time: float = 0.0) -> None:
        super().initialize(start_time)
        if self.start_inputs is not None:
            self.set_inputs(self.start_inputs)


def _initialization_pass(asm: SspAssembly) -> None:
    """The container's start (``parallel``): each component initialized with its inputs set from its sources.

    The plant first (its outputs after initialization), then the other components in
    dependency order, each with its inputs set from the initial outputs of its sources
    (0 for a source later in the order) before its outputs are read, and the plant's
    inputs set from theirs before the master reads its outputs at the start: what
    fmu-manipulation-toolbox's container does when it leaves initialization (measured: the
    master's run then equals the container's bit for bit, the start included).
    """
    m = asm.master
    sources = {c.target: c.source for c in m.connections}
    plant = m.plant
    plant.start_inputs = None
    plant.initialize(asm.start)
    try:
        values = {f"{plant.name}.{n}": v for n, v in zip(plant.outputs, plant.get_outputs(), strict=True)}
    finally:
        plant.close()
    for name in m._order:
        block = m.blocks[name]
        u = np.array([values.get(sources[f"{name}.{i}"], 0.0) for i in block.inputs])
        values.update({f"{name}.{o}": v for o, v in zip(block.outputs, block.prime(u), strict=True)})
    plant.start_inputs = np.array([values.get(sources[f"{plant.name}.{i}"], 0.0) for i in plant.inputs])


def run_ssp_assembly(asm: SspAssembly, check: Any = None, progress: Any = None) -> RunResult:
    """Run ``asm`` from its start to its stop time; every FMU is freed afterwards."""
    try:
        if asm.ordering == "parallel":
            _initialization_pass(asm)
        return asm.master.run(asm.stop, start_time=asm.start, progress=progress, check=check)
    finally:
        asm.close()


def _check_record_size(asm: SspAssembly, n_signals: int) -> None:
    """Refuse a run whose table would exceed :data:`cosim.assembly.MAX_RECORD_BYTES` (a scenario run's limit)."""
    from cosim.assembly import MAX_RECORD_BYTES

    rows = int(round((asm.stop - asm.start) / asm.master.step)) + 1
    size = rows * (1 + n_signals) * 8
    if size > MAX_RECORD_BYTES:
        raise SspError(f"--stop: a run of {asm.stop - asm.start:g} s at step {asm.master.step:g} s records "
                       f"{size / 2**30:.3g} GiB ({rows} rows x {1 + n_signals} columns); expected at most "
                       f"{MAX_RECORD_BYTES / 2**30:g} GiB")


def _finite_check(names: list[str]) -> Any:
    zeros = np.zeros(1 + len(names))

    def check(k: int, row: np.ndarray) -> str | None:
        if not row.dot(zeros) == 0.0:
            bad = [names[i - 1] for i in np.flatnonzero(~np.isfinite(row)) if i > 0]
            return f"non-finite values in {', '.join(bad[:4])}"
        return None

    return check


def _embedded_scenario(system: System, workdir: Path) -> tuple[Any, dict[str, Any]] | None:
    """The scenario and run metadata an SSP we exported carries, or None."""
    if SCENARIO_MEMBER not in system.extra_files or META_MEMBER not in system.extra_files:
        return None
    from cosim.scenario import load

    path = workdir / "scenario.toml"
    path.write_bytes(system.extra_files[SCENARIO_MEMBER])
    return load(path), json.loads(system.extra_files[META_MEMBER])


def run_ssp_file(path: str | Path, out: str | Path, step: float | None = None, stop: float | None = None,
                 ordering: str | None = None, show_progress: bool = True, figures: bool = True,
                 stop_request: Any = None) -> dict[str, Any]:
    """Run the SSP at ``path`` and write ``results.csv``, ``summary.json`` (and figures) into ``out``."""
    from cosim.interrupt import StopRequest
    from cosim.outdir import RunDirectory
    from cosim.progress import Progress
    from cosim.recorder import write_atomic, write_json, write_results_csv
    from cosim.run import divergence_check, metric_spec, save_run
    from cosim.ssp_read import read_ssp

    stop_request = stop_request or StopRequest()
    workdir = Path(tempfile.mkdtemp(prefix="tentacle-ssp-"))
    try:
        system = read_ssp(path, workdir)
        embedded = _embedded_scenario(system, workdir)
        asm = assemble_ssp(system, step, stop, ordering)
        names = asm.master.signal_names()
        _check_record_size(asm, len(names))
        if embedded is not None and {"plant.constraint.residual", "force.force.status"} <= set(names):
            scn, _ = embedded
            diverged = divergence_check(asm.master, float(scn.data["metrics"]["max_drift"]))
        else:
            diverged = _finite_check(names)

        def check(k: int, row: np.ndarray) -> str | None:
            return stop_request.check() or diverged(k, row)

        with RunDirectory(Path(out)) as target:
            work = target.path
            progress = Progress(f"{Path(path).name} run", show_progress)
            result = run_ssp_assembly(asm, check, progress)
            progress.done(result.message)
            extra = {"ssp": str(path), "ordering": asm.ordering, "step_s": asm.master.step,
                     "components": [c.name for c in system.components], "plant_component": asm.master.plant.name,
                     "interrupted": stop_request.signame is not None}
            if embedded is not None:
                scn, meta = embedded
                meta = {**meta, "ordering": asm.ordering, "step_s": asm.master.step}
                if "object.m" in asm.master.plant.parameters:  # the SSP's binding, perhaps edited since the export
                    meta["true_mass_kg"] = float(asm.master.plant.parameters["object.m"])
                summary = save_run(work, result, meta, scn, metric_spec(meta, scn), extra=extra)
            else:
                write_results_csv(work, result.names, result.units, result.data)
                simulated = float(result.data[-1, 0] - result.data[0, 0]) if len(result.data) > 1 else 0.0
                summary = {"completed": result.completed, "message": result.message,
                           "wall_time_s": result.wall_time_s, "simulated_time_s": simulated, "steps": result.steps,
                           "results_rows": len(result.data), **extra}
                write_json(work / "summary.json", summary)
            write_atomic(work / "system.json", json.dumps(
                {"name": system.name, "connections": [[c.source, c.target] for c in system.connections],
                 "parameters": {c.name: c.parameters for c in system.components}}, indent=1))
            summary["figures"] = False
            if figures and embedded is not None and len(result.data) > 1 and stop_request.signame is None:
                from cosim.rendering import render_all

                render_all(work, with_animation=bool(embedded[0].data["output"]["animation"]))
                summary["figures"] = True
            write_json(work / "summary.json", summary)
            target.commit()
        return summary
    finally:
        shutil.rmtree(workdir, ignore_errors=True)

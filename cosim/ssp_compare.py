"""The same SSP run by three importers, on one time grid: our master, fmu-manipulation-toolbox, fmpy.

What each importer does (read in their sources; fmpy 0.3.32 ``fmpy/ssp/simulation.py``,
fmu-manipulation-toolbox 2.0 ``assembly.py`` and its C runtime ``container/container.c``)
---------------------------------------------------------------------------------------
*fmu-manipulation-toolbox container* (``Assembly(file.ssp).make_fmu()``, default "parallel"
mode): after initialization it reads every embedded FMU's outputs into its
connection buffers; each step ``k`` sets every FMU's inputs from the buffers (the
sources' outputs at ``t_k``), calls ``doStep(t0 + k h, h)`` on every FMU, then reads
every FMU's outputs. That is a Jacobi scheme whose connections carry the sources'
outputs after initialization at ``t0``. Its SSP reader takes the components and
connections only: no parameter bindings, no default experiment (the step is an
argument), no outputs exposed (``auto_output`` off). We add the SSP's bound
parameters as the container's start values and every component output as a
container output, through the toolbox's own ``AssemblyNode`` API.

*fmpy* ``simulate_ssp``: the same Jacobi loop (set inputs, ``doStep``, get outputs,
for each component, then copy every connection), but every connector starts at
0.0 (the first step's inputs are zeros, not the sources' initial outputs); it
applies only its ``parameter_set`` argument (not the SSD's bindings), passes
``time`` accumulated by ``time += step`` and records each row at the time the
step *started* with the values after it. FMI 2.0 only.

*our master* (:mod:`cosim.ssp_run`, ``ordering = "parallel"``): the plant component
is read at ``t_k`` and then stepped; the other components are set, stepped and
read (:class:`~cosim.fmu_block.FmuStepBlock`) and read by the others at the next
point: the container's scheme, the same FMI calls in the same order of data.
Its table records a non-plant component's outputs after its step from ``t_k`` in
row ``k``, so these columns are one row ahead of the container's: :func:`master_table`
moves them down a row, row 0 holding the outputs the run started from.

:func:`aligned` puts the three on the container's grid: row ``k`` = outputs at
``t_k`` (a sampled block's output for ``[t_{k-1}, t_k]``).
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from cosim.ssp_format import System


def master_table(ssp: Path, ordering: str = "parallel", stop: float | None = None,
                 step: float | None = None) -> tuple[dict[str, np.ndarray], System]:
    """Our master's run of ``ssp`` as ``{"component.output": values}`` on the container's grid, and the system."""
    from cosim.ssp_read import read_ssp
    from cosim.ssp_run import assemble_ssp, run_ssp_assembly

    work = Path(tempfile.mkdtemp(prefix="tentacle-ssp-master-"))
    try:
        system = read_ssp(ssp, work)
        asm = assemble_ssp(system, step=step, stop=stop, ordering=ordering)
        result = run_ssp_assembly(asm)
        if not result.completed:
            raise RuntimeError(f"master run of {ssp}: {result.message}")
        starts = {s.name: s.start_outputs for s in asm.steppers}
        table = {"time": result.data[:, 0]}
        for i, name in enumerate(result.names):
            col = result.data[:, 1 + i]
            element, signal = name.split(".", 1)
            if ordering == "parallel" and element in starts:  # after the step from t_k: row k + 1
                block = asm.master.blocks[element]
                col = np.concatenate([[starts[element][block.outputs.index(signal)]], col[:-1]])
            table[name] = col
        return table, system
    finally:
        shutil.rmtree(work, ignore_errors=True)


def container_table(ssp: Path, system: System, step: float, stop: float) -> dict[str, np.ndarray]:
    """fmu-manipulation-toolbox's container of ``ssp`` simulated by fmpy (rows at ``k * step``)."""
    from fmpy import simulate_fmu
    from fmu_manipulation_toolbox.assembly import Assembly

    work = Path(tempfile.mkdtemp(prefix="tentacle-ssp-container-"))
    try:
        shutil.copyfile(ssp, work / "system.ssp")
        asm = Assembly("system.ssp", fmu_directory=work, default_step_size=step)
        node = asm.root
        fmu_of = dict(zip([c.name for c in system.components], node.fmu_names_list, strict=True))
        linked = {c.source for c in system.connections}  # the container's own local variables of these names
        wanted = []
        for comp in system.components:
            wanted += [f"{comp.name}.{c.name}" for c in comp.connectors if c.kind == "output"]
            for con in comp.connectors:
                if con.kind == "output" and f"{comp.name}.{con.name}" not in linked:
                    node.add_output(fmu_of[comp.name], con.name, f"{comp.name}.{con.name}")
            for name, value in comp.parameters.items():
                node.add_start_value(fmu_of[comp.name], name, repr(value))
        asm.make_fmu()
        container = work / "system.fmu"
        res = simulate_fmu(str(container), fmi_type="CoSimulation", stop_time=stop, step_size=step,
                           output_interval=step, output=wanted)
        return {name: np.asarray(res[name], dtype=float) for name in res.dtype.names}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def fmpy_table(ssp: Path, system: System, step: float, stop: float) -> dict[str, np.ndarray]:
    """fmpy's ``simulate_ssp`` of ``ssp``, its rows moved to the end of their step (``time`` from ``step``)."""
    from fmpy.ssp.simulation import simulate_ssp

    from cosim.ssp_read import fmpy_parameter_set

    res = simulate_ssp(str(ssp), stop_time=stop, step_size=step, parameter_set=fmpy_parameter_set(system))
    n = len(res)
    table = {"time": (np.arange(n) + 1) * step}
    for name in res.dtype.names[1:]:
        table[name] = np.asarray(res[name], dtype=float)
    return table


def aligned(a: dict[str, np.ndarray], b: dict[str, np.ndarray], names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """The columns ``names`` of ``a`` and ``b`` on their common rows (matched by time, 1e-9 of a step)."""
    ta, tb = a["time"], b["time"]
    step = float(np.median(np.diff(ta)))
    ka, kb = np.rint(ta / step).astype(int), np.rint(tb / step).astype(int)
    common = np.intersect1d(ka, kb)
    ia, ib = np.searchsorted(ka, common), np.searchsorted(kb, common)
    return (np.stack([a[n][ia] for n in names], axis=1), np.stack([b[n][ib] for n in names], axis=1))

"""Helpers shared by the plant tests: reference integration and FMU runs (and the FMU rebuild the block
tests use too)."""

from __future__ import annotations

import shutil
import zipfile
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np
from fmpy import extract

from cosim.fmu_block import FmuBlock
from fmu_plant.model import PlantModel


def close_all(*instances) -> None:
    """Terminate and free fmpy FMU instances (FMI 2 or 3, Co-Simulation or Model Exchange)."""
    for instance in instances:
        instance.terminate()
        instance.freeInstance()


def rebuilt_from_sources(fmu: Path, work: Path) -> Path:
    """``fmu`` with its binary rebuilt by ``fmpy compile`` (CMake) from its ``sources/`` alone, as ``work/rebuilt.fmu``.

    The build follows the FMU's own source list (FMI 2 ``SourceFiles``, FMI 3 ``sources/buildDescription.xml``).
    """
    from fmpy.build import build_platform_binary

    unzip = work / "unzipped"
    extract(str(fmu), unzipdir=str(unzip))
    shutil.rmtree(unzip / "binaries")
    (work / "build").mkdir()
    build_platform_binary(unzip, build_dir=work / "build")
    rebuilt = work / "rebuilt.fmu"
    with zipfile.ZipFile(rebuilt, "w") as z:
        for f in unzip.rglob("*"):
            z.write(f, f.relative_to(unzip).as_posix())
    return rebuilt


def smooth_torque(n_q: int, amplitude: float = 0.05) -> Callable[[float], np.ndarray]:
    """A non-trivial torque: a different sinusoid on every element."""
    phase = np.arange(n_q)
    freq = np.where(np.arange(n_q) < n_q // 2, 2.0, 3.0)

    def torque(t: float) -> np.ndarray:
        return amplitude * np.sin(freq * t + phase)

    return torque


def parameter_vector(model: PlantModel, overrides: dict[str, float] | None = None) -> np.ndarray:
    p = model.default_parameters()
    for name, value in (overrides or {}).items():
        p[model.param_index[name]] = value
    return p


def cvodes_reference(
    model: PlantModel,
    torque: Callable[[float], np.ndarray],
    dt: float,
    n_steps: int,
    overrides: dict[str, float] | None = None,
    tol: float = 1e-13,
) -> np.ndarray:
    """States at every communication point with the torque held over each step (ZOH),
    integrated by CasADi's CVODES at tight tolerances. Shape (n_steps + 1, n_x)."""
    p = parameter_vector(model, overrides)
    x0 = np.array(model.initial_state(p)[0]).ravel()
    xs = ca.MX.sym("x", model.spec.n_x)
    us = ca.MX.sym("u", model.spec.n_q)
    integ = ca.integrator("ref", "cvodes", {"x": xs, "p": us, "ode": model.rhs(xs, us, p)}, 0.0, dt,
                          {"abstol": tol, "reltol": tol, "max_num_steps": 200000})
    out = [x0]
    x = x0
    for k in range(n_steps):
        x = np.array(integ(x0=x, p=torque(k * dt))["xf"]).ravel()
        out.append(x)
    return np.array(out)


def run_fmu(
    path,
    model: PlantModel,
    torque: Callable[[float], np.ndarray],
    dt: float,
    n_steps: int,
    parameters: dict[str, float] | None = None,
    outputs: list[str] | None = None,
) -> np.ndarray:
    """Outputs (default: the states) at every communication point. Shape (n_steps + 1, n_out)."""
    names = outputs or model.state_names()
    with FmuBlock(path, outputs=names, parameters=parameters) as block:
        block.initialize(0.0)
        rows = [block.get_outputs().copy()]
        for k in range(n_steps):
            block.set_inputs(torque(k * dt))
            block.do_step(k * dt, dt)
            rows.append(block.get_outputs().copy())
    return np.array(rows)


def closed_loop_summary(scn, controller: str | None = None) -> dict:
    """Run ``scn`` (without its baseline, writing nothing) and return its summary metrics."""
    from cosim.assembly import assemble, plant_fmu_path
    from cosim.metrics import summarize
    from cosim.run import metric_spec, run_assembly

    kind = controller or scn.data["controller"]["type"]
    asm = assemble(scn, kind, plant_fmu_path(scn))
    res = run_assembly(asm, scn, kind, show_progress=False)
    assert res.completed, res.message
    return summarize(res.names, res.data, metric_spec(asm.meta, scn))

"""Drive a block FMU through fmpy (FMI 2 or 3) and record closed-loop block inputs (tests, benchmarks)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from fmpy import extract, read_model_description


class BlockFmu:
    """A block FMU instantiated through fmpy, with the calls the tests need, by signal name."""

    def __init__(self, path: Path, start_time: float = 0.0, parameters: dict[str, float] | None = None) -> None:
        self.md = read_model_description(str(path))
        self.version = self.md.fmiVersion[0]
        self.unzipped = extract(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.inputs = [v.name for v in self.md.modelVariables if v.causality == "input"]
        self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output"]
        self.messages: list[str] = []
        cs = self.md.coSimulation
        if self.version == "2":
            from fmpy.fmi2 import FMU2Slave

            self.fmu: Any = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipped,
                                      modelIdentifier=cs.modelIdentifier, instanceName=cs.modelIdentifier)
            self.fmu.instantiate(loggingOn=False, callbacks=None)
        else:
            from fmpy.fmi3 import FMU3Slave

            self.fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=self.unzipped,
                                 modelIdentifier=cs.modelIdentifier, instanceName=cs.modelIdentifier)
            self.fmu.instantiate(loggingOn=False)
        self.start_time = start_time
        self.parameters = parameters or {}
        self._in_vrs = [self.vr[n] for n in self.inputs]
        self._out_vrs = [self.vr[n] for n in self.outputs]

    def initialize(self) -> None:
        if self.version == "2":
            self.fmu.setupExperiment(startTime=self.start_time)
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=self.start_time)
        if self.parameters:
            self.set(list(self.parameters), list(self.parameters.values()))
        self.fmu.exitInitializationMode()

    def set(self, names: list[str], values: Any) -> None:
        vrs = [self.vr[n] for n in names]
        if self.version == "2":
            self.fmu.setReal(vrs, list(map(float, values)))
        else:
            self.fmu.setFloat64(vrs, list(map(float, values)))

    def get(self, names: list[str]) -> np.ndarray:
        vrs = [self.vr[n] for n in names]
        return np.array(self.fmu.getReal(vrs) if self.version == "2" else self.fmu.getFloat64(vrs))

    def set_inputs(self, u: Any) -> None:
        if self._in_vrs:
            if self.version == "2":
                self.fmu.setReal(self._in_vrs, list(map(float, u)))
            else:
                self.fmu.setFloat64(self._in_vrs, list(map(float, u)))

    def outputs_now(self) -> np.ndarray:
        if self.version == "2":
            return np.array(self.fmu.getReal(self._out_vrs))
        return np.array(self.fmu.getFloat64(self._out_vrs))

    def do_step(self, t: float, h: float) -> None:
        self.fmu.doStep(t, h)

    def get_state(self) -> Any:
        return self.fmu.getFMUstate() if self.version == "2" else self.fmu.getFMUState()

    def set_state(self, state: Any) -> None:
        if self.version == "2":
            self.fmu.setFMUstate(state)
        else:
            self.fmu.setFMUState(state)

    def serialize(self, state: Any) -> bytes:
        return self.fmu.serializeFMUstate(state) if self.version == "2" else self.fmu.serializeFMUState(state)

    def deserialize(self, data: bytes) -> Any:
        return self.fmu.deSerializeFMUstate(data) if self.version == "2" else self.fmu.deserializeFMUState(data)

    def close(self) -> None:
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()


def run_sequence(fmu: BlockFmu, times: np.ndarray, inputs: np.ndarray, dt: float,
                 advance_last: bool = False) -> np.ndarray:
    """Outputs of ``fmu`` at every ``times[k]`` under ``inputs[k]`` (set inputs, read outputs, doStep).

    The last point is stepped over too with ``advance_last`` (to go on from ``times[-1] + dt``).
    """
    out = np.empty((len(times), len(fmu.outputs)))
    for k, t in enumerate(times):
        fmu.set_inputs(inputs[k])
        out[k] = fmu.outputs_now()
        if advance_last or k + 1 < len(times):
            fmu.do_step(float(t), dt)
    return out


def record_closed_loop(scenario: str, stop: float) -> dict[str, Any]:
    """Run ``scenario`` for ``stop`` s (every step recorded); per block: times, inputs and outputs of the Python block.

    The inputs of a block at step ``k`` are the recorded values of the outputs wired to it (with the
    Gauss-Seidel ordering every source runs before the block at the same step, so its row-``k`` value is
    what the block read).
    """
    from cosim.assembly import assemble
    from cosim.scenario import load

    scn = load(scenario, {"simulation": {"stop": stop}, "output": {"interval": 0.0}})
    if scn.data["simulation"]["ordering"] != "gauss-seidel":
        raise ValueError("record_closed_loop: expected the Gauss-Seidel ordering")
    asm = assemble(scn)
    master = asm.master
    result = master.run(stop)
    if not result.completed:
        raise RuntimeError(result.message)
    times = result.data[:, 0]
    blocks = {}
    source = {c.target: c.source for c in master.connections}
    for name, blk in master.blocks.items():
        u = np.column_stack([result.column(source[f"{name}.{s}"]) for s in blk.inputs]) if blk.inputs else \
            np.zeros((len(times), 0))
        y = np.column_stack([result.column(f"{name}.{s}") for s in blk.outputs])
        blocks[name] = {"inputs": tuple(blk.inputs), "outputs": tuple(blk.outputs), "u": u, "y": y}
    return {"scenario": scn, "times": times, "step": float(scn.data["simulation"]["step"]), "blocks": blocks}

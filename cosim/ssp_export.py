"""``tentacle-cosim export-ssp``: a scenario's closed loop as an SSP 1.0 archive.

One source of truth: the scenario is assembled as for a run (:func:`cosim.assembly.assemble`),
and the archive holds the assembled master's plant and blocks, its connections,
the plant parameters it sets and its step and ordering. Each Python block goes
in as its Co-Simulation FMU (:func:`fmu_plant.block_fmu.build_block_fmu`, same
named signals), its parameter values (the FMU's start values, made from the
scenario) bound like the plant's.
"""

from __future__ import annotations

import json
from pathlib import Path

from cosim.ssp_format import Component, Experiment, SspError, System, fmu_connectors, write_ssp
from cosim.ssp_run import META_MEMBER, SCENARIO_MEMBER

#: The kinds of block a scenario's master holds, by block name (cosim.assembly.s names).
BLOCK_KINDS = ("trajectory", "load", "force", "controller")


def _parameter_starts(description: object) -> dict[str, float | int | bool]:
    """Start values of an FMU's settable parameters (what a block FMU was built with)."""
    out: dict[str, float | int | bool] = {}
    for v in description.modelVariables:
        if v.causality != "parameter" or v.variability == "constant" or v.start is None:
            continue
        if v.type in ("Real", "Float64", "Float32"):
            out[v.name] = float(v.start)
        elif v.type in ("Integer", "Int32"):
            out[v.name] = int(v.start)
        elif v.type == "Boolean":
            out[v.name] = str(v.start).lower() in ("true", "1")
    return out


def export_ssp(scn: object, out: str | Path, fmi: str = "2", force: bool = False) -> Path:
    """Write the closed loop of scenario ``scn`` as an SSP 1.0 archive at ``out``; return its path.

    Raises
    ------
    SspError
        A block with no FMU (a user's controller, or a block kind ``build_block_fmu`` does not offer),
        a multi-rate controller (``simulation.controller_every`` > 1), a block FMU whose signals differ
        from its Python block's.
    """
    from cosim.assembly import assemble, block_configs
    from cosim.fmu_block import read_description
    from fmu_plant.block_fmu import build_block_fmu
    from fmu_plant.build import build_fmu
    from fmu_plant.model import ModelSpec

    if fmi not in ("2", "3"):
        raise SspError(f"--fmi: expected '2' or '3', got {fmi!r}")
    d = scn.data
    if d["simulation"]["controller_every"] != 1:
        raise SspError(f"simulation.controller_every: expected 1 for an SSP export (SSP 1.0 has one "
                       f"communication step), got {d['simulation']['controller_every']}")
    plant = d["plant"]
    if plant["fmu"]:
        fmu = Path(plant["fmu"])
    else:
        fmu = build_fmu(ModelSpec(plant["arms"], plant["segments"], plant["arm_model"]), fmi).path
    asm = assemble(scn, fmu_path=fmu, configs=block_configs(scn))
    master = asm.master
    missing = [n for n in master.blocks if n not in BLOCK_KINDS]
    if missing:
        raise SspError(f"export-ssp: expected an FMU for every block, got none for {', '.join(missing)} "
                       "(a user's controller class has no FMU)")
    connected = {c.target for c in master.connections}

    def component(name: str, path: Path, parameters: dict[str, float | int | bool]) -> Component:
        md = read_description(path)
        inputs = [v.name for v in md.modelVariables if f"{name}.{v.name}" in connected]
        return Component(name, path, f"resources/{name}.fmu", fmu_connectors(md, inputs), dict(parameters))

    components = [component(master.plant.name, fmu, master.plant.parameters)]
    for name, block in master.blocks.items():
        path = Path(build_block_fmu(name, scn, fmi_version=int(fmi), force=force))
        md = read_description(path)
        ins = tuple(v.name for v in md.modelVariables if v.causality == "input")
        outs = tuple(v.name for v in md.modelVariables if v.causality == "output")
        if ins != tuple(block.inputs) or outs != tuple(block.outputs):
            raise SspError(f"block FMU {path.name}: expected the signals of the Python block {name!r} "
                           f"({len(block.inputs)} inputs, {len(block.outputs)} outputs), got {len(ins)} inputs, "
                           f"{len(outs)} outputs" + _first_difference(block, ins, outs))
        components.append(component(name, path, _parameter_starts(md)))
    experiment = Experiment(0.0, float(asm.stop), float(master.step), master.ordering)
    meta = {**asm.meta, "fmu": f"resources/{master.plant.name}.fmu"}
    extra = {SCENARIO_MEMBER: scn.to_toml().encode(), META_MEMBER: json.dumps(meta, indent=1).encode()}
    system = System("tentacle-cosim", components, list(master.connections), experiment, extra)
    return write_ssp(system, Path(out), generation_tool="tentacle-cosim export-ssp")


def _first_difference(block: object, ins: tuple[str, ...], outs: tuple[str, ...]) -> str:
    for kind, mine, theirs in (("input", tuple(block.inputs), ins), ("output", tuple(block.outputs), outs)):
        for a, b in zip(mine, theirs, strict=False):
            if a != b:
                return f"; first differing {kind}: block {a!r}, FMU {b!r}"
    return ""

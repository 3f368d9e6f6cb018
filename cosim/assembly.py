"""Assemble a scenario's loop: its blocks built from their configurations, the plant FMU, the wiring by name.

What :mod:`cosim.run` runs: the validated configurations of the Python blocks
(:func:`block_configs`), the plant's parameters and start angles
(:func:`plant_parameters`), and the master that steps them (:func:`assemble`),
each checked before anything runs.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.block import Block
from cosim.fmu_block import FmuBlock
from cosim.master import Connection, Master
from cosim.scenario import Scenario, ScenarioError

PLANT, TRAJECTORY, LOAD, FORCE, CONTROLLER = "plant", "trajectory", "load", "force", "controller"

@dataclass
class Assembly:
    """Everything a run needs, built from a scenario."""

    master: Master
    meta: dict[str, Any]
    stop: float
    configs: BlockConfigs | None = None  # the blocks' configurations it was built from


def in_section(section: str, fn: Callable[[], Any]) -> Any:
    """Call ``fn``; a ValueError/TypeError becomes a ScenarioError naming ``[section]``."""
    try:
        return fn()
    except (ValueError, TypeError) as exc:
        raise ScenarioError(f"[{section}] {exc}") from exc


def plant_fmu_path(scn: Scenario) -> Path:
    plant = scn.data["plant"]
    if plant["fmu"]:
        return Path(plant["fmu"])
    from fmu_plant.build import build_fmu
    from fmu_plant.model import ModelSpec

    spec = ModelSpec(plant["arms"], plant["segments"], plant["arm_model"])
    return build_fmu(spec, plant["fmi"]).path


def wire_by_name(blocks: dict[str, Any], order: list[str]) -> list[Connection]:
    """Connect every input to the one output of the same name among the other blocks.

    ``order`` is the search order of sources; the first block offering the name wins.
    """
    connections = []
    for target, blk in blocks.items():
        for signal in blk.inputs:
            for source in order:
                if source != target and signal in blocks[source].outputs:
                    connections.append(Connection(f"{source}.{signal}", f"{target}.{signal}"))
                    break
    return connections


@dataclass(frozen=True)
class BlockConfigs:
    """The validated configurations of a scenario's Python blocks, and the plant's start angles."""

    trajectory: Any
    force: Any
    gains: Any
    load: Any  # LoadEstimatorConfig, or None when [load_estimation] is disabled
    plant_q0: np.ndarray  # (n_arms, n_segments): the arms' start angles (rad); the trajectory's q0 is q_d(0)
    arm: Any = None  # ArmModel (the controller's copy of model (1)) when controller.model = "plant"


def start_angles(traj_cfg: Any, start: dict[str, Any]) -> tuple[Any, np.ndarray]:
    """Apply ``[start]``: the trajectory with its ``q_d(0)``, and the plant's start angles.

    ``ik = "periodic"`` puts ``q_d(0)`` on the IK's periodic orbit with the
    arms bent as ``bend`` says (:func:`controllers.layout.periodic_start`);
    ``"table3"`` keeps the paper's Table 3 angles. The plant starts with the
    object at rest ``object_offset`` away from the path's start, the arms
    solved for that pose (:func:`controllers.layout.offset_start`); a zero
    offset starts it on the path, at ``q_d(0)``.
    """
    from dataclasses import replace

    from controllers.layout import offset_start
    from controllers.trajectory import check_reach

    if start["ik"] == "periodic":
        in_section("trajectory", lambda: check_reach(traj_cfg))
        if len(start["bend"]) != traj_cfg.n_arms:
            raise ScenarioError(f"start.bend: expected {traj_cfg.n_arms} values (one per arm), "
                                f"got {start['bend']}")
        q_d0 = in_section("start", lambda: _cached_periodic_start(traj_cfg, tuple(start["bend"])))
        traj_cfg = replace(traj_cfg, q0=tuple(map(tuple, q_d0)))
    offset = start["object_offset"]
    if any(offset):
        return traj_cfg, in_section("start", lambda: offset_start(traj_cfg, traj_cfg.q0_array, offset))
    return traj_cfg, traj_cfg.q0_array


def block_configs(scn: Scenario) -> BlockConfigs:
    """Validate and build the blocks' configurations of ``scn`` (cheap: no code generation).

    The one place that reads ``[trajectory]``, ``[force_distribution]`` and
    ``[controller.gains]`` and ``[load_estimation]`` with the shared values
    (arms, elements, object length, nominal mass) and checks them against each other.
    """
    from controllers.dsmc import DsmcGains, paper_gains
    from controllers.force_distribution import ForceDistributionConfig
    from controllers.load_estimation import LoadEstimatorConfig
    from controllers.trajectory import TrajectoryConfig

    d = scn.data
    k, n = d["plant"]["arms"], d["plant"]["segments"]
    length = d["object"]["length"]
    traj = dict(d["trajectory"])
    if traj.get("bases") == "from-q0":  # the bases that put the start tips on the object at its t = 0 pose
        del traj["bases"]
    traj_cfg = in_section("trajectory", lambda: TrajectoryConfig.from_dict(
        {**traj, "n_arms": k, "n_segments": n, "object_length": length}))
    traj_cfg, plant_q0 = start_angles(traj_cfg, d["start"])
    force_cfg = in_section("force_distribution", lambda: ForceDistributionConfig.from_dict(
        {**d["force_distribution"], "n_contacts": k, "object_length": length}))
    gains = in_section("controller.gains", lambda: DsmcGains.from_dict(
        d["controller"]["gains"], defaults=paper_gains(k, n)))
    if not math.isclose(gains.delta, traj_cfg.delta):
        raise ScenarioError(f"controller.gains.delta: expected the arms' element length {traj_cfg.delta}, "
                            f"got {gains.delta}")
    metrics = d["metrics"]
    if metrics["arm"] > k or metrics["element"] > n:
        raise ScenarioError(f"metrics.arm/element: expected an element of the {k} x {n} arms, "
                            f"got arm {metrics['arm']} element {metrics['element']}")
    load_cfg = None
    estimation = d["load_estimation"]
    if estimation["enabled"]:
        if not estimation["min_mass"] <= force_cfg.mass <= estimation["max_mass"]:
            raise ScenarioError(
                f"load_estimation.min_mass, max_mass: expected a range containing force_distribution.mass = "
                f"{force_cfg.mass} kg (the estimate starts there), got [{estimation['min_mass']}, "
                f"{estimation['max_mass']}]")
        load_cfg = in_section("load_estimation", lambda: LoadEstimatorConfig(
            n_contacts=k, prior_mass=force_cfg.mass, g=force_cfg.g, time_constant=estimation["time_constant"],
            min_mass=estimation["min_mass"], max_mass=estimation["max_mass"]))
    arm_cfg = None
    if d["controller"]["model"] == "plant":
        from controllers.model_based import ArmModel

        arm_cfg = in_section("controller.arm", lambda: ArmModel.from_dict(d["controller"].get("arm", {}), k, n))
    return BlockConfigs(traj_cfg, force_cfg, gains, load_cfg, plant_q0, arm_cfg)


def assemble(scn: Scenario, controller: str | None = None, fmu_path: Path | None = None,
             configs: BlockConfigs | None = None) -> Assembly:
    """Build the plant, the Python blocks and their wiring for ``scn``.

    ``configs`` are ``block_configs(scn)`` when the caller has them already (they are built otherwise).
    """
    from controllers.dsmc import ConventionalController, DsmcController
    from controllers.force_distribution import ForceDistribution
    from controllers.load_estimation import LoadEstimator
    from controllers.trajectory import TrajectoryBlock
    from cosim.user_blocks import is_user_type

    d = scn.data
    sim, plant_cfg = d["simulation"], d["plant"]
    k, n = plant_cfg["arms"], plant_cfg["segments"]
    length = d["object"]["length"]
    kind = controller or d["controller"]["type"]
    if kind not in ("dsmc", "conventional") and not is_user_type(kind):
        raise ScenarioError(f"controller: expected 'dsmc', 'conventional' or 'module:Class', got {kind!r}")

    configs = configs or block_configs(scn)
    traj_cfg, force_cfg, gains = configs.trajectory, configs.force, configs.gains
    metrics = d["metrics"]

    step = float(sim["step"])
    trajectory = in_section("trajectory", lambda: TrajectoryBlock(traj_cfg, dt=step))
    force = ForceDistribution(force_cfg, mass_input=configs.load is not None)
    if is_user_type(kind):
        ctrl = _user_controller(scn, kind, configs, step)
    elif configs.arm is not None:
        from controllers.model_based import ModelBasedConventionalController, ModelBasedDsmcController

        mb_cls = ModelBasedDsmcController if kind == "dsmc" else ModelBasedConventionalController
        ctrl: Block = mb_cls(gains, configs.arm, name=CONTROLLER)
    else:
        ctrl_cls = DsmcController if kind == "dsmc" else ConventionalController
        ctrl = ctrl_cls(gains, name=CONTROLLER)

    bases = _bases(traj_cfg)
    params = plant_parameters(scn, configs)
    path = fmu_path or plant_fmu_path(scn)
    plant = FmuBlock(path, name=PLANT, parameters=params)
    blocks: dict[str, Block] = {TRAJECTORY: trajectory}
    if configs.load is not None:
        blocks[LOAD] = LoadEstimator(configs.load, dt=step)
    blocks.update({FORCE: force, CONTROLLER: ctrl})
    everything = {PLANT: plant, **blocks}
    connections = wire_by_name(everything, list(everything))
    master = Master(plant, blocks, connections, step, sim["ordering"],
                    every={CONTROLLER: sim["controller_every"]})
    j, i = metrics["arm"], metrics["element"]
    meta = {
        "controller": kind, "controller_model": d["controller"]["model"],
        "arm_model": plant_cfg["arm_model"],
        "n_arms": k, "n_segments": n, "delta": float(traj_cfg.delta),
        "object_length": length, "bases": bases.tolist(),
        "period_s": 2 * math.pi / traj_cfg.omega,
        "arm": j, "element": i,
        "sigma": float(gains.sigma[j - 1, i - 1]), "p": float(gains.p[j - 1, i - 1]),
        "v1": float(gains.v1[j - 1, i - 1]), "v2": float(gains.v2[j - 1, i - 1]),
        "G_e": float(gains.G_e[j - 1, i - 1]), "G_de": float(gains.G_de[j - 1, i - 1]),
        "f_max": float(force_cfg.f_max),
        "true_mass_kg": _true_mass(params),
        "nominal_mass_kg": float(force_cfg.mass),
        "load_estimation": configs.load is not None,
        "step_s": step, "fmu": str(path),
    }
    return Assembly(master, meta, float(sim["stop"]), configs)


def _user_controller(scn: Scenario, kind: str, configs: BlockConfigs, step: float) -> Block:
    """The scenario's own controller class (``controller.type = "module:Class"``), named ``controller``."""
    from cosim.user_blocks import ControllerContext, make_controller

    d = scn.data
    gains = configs.gains
    context = ControllerContext(n_arms=d["plant"]["arms"], n_segments=d["plant"]["segments"],
                                delta=float(configs.trajectory.delta),
                                step=step * d["simulation"]["controller_every"],
                                m=np.array(gains.m), c=np.array(gains.c), bases=_bases(configs.trajectory))
    source = Path(scn.source)
    block = make_controller(kind, dict(d["controller"].get("options", {})), context,
                            source.parent if source.is_file() else Path.cwd())
    block.name = CONTROLLER
    return block


def _true_mass(params: dict[str, float]) -> float:
    return float(params.get("object.m", 1.0))


def with_plant_parameters(asm: Assembly, scn: Scenario) -> Assembly:
    """``asm`` made for ``scn``, a scenario that differs from the one it was built for in ``plant.parameters`` only.

    The blocks and their wiring are kept (:meth:`Master.run` resets them at
    the start of every run); the plant takes the new start values at its next
    initialization. The caller vouches that the rest of the scenario is the
    same (a sweep worker keys its loop on it): the blocks' configurations ``asm``
    was built from hold for ``scn`` too (:func:`block_configs` reads no
    ``plant.parameters``), so the start angles are not solved again.
    """
    params = plant_parameters(scn, asm.configs or block_configs(scn))
    asm.master.plant.parameters = params
    return Assembly(asm.master, {**asm.meta, "true_mass_kg": _true_mass(params)}, asm.stop, asm.configs)


def plant_parameters(scn: Scenario, configs: BlockConfigs) -> dict[str, float]:
    """The plant FMU's parameter values for a run of ``scn``, by FMU name.

    The plant gets the geometry the trajectory was planned on (bases, element
    length: one source of truth) and the start angles of ``[start]``, the
    lightweight plant's ``M, C`` equal the controller's model, the distributed plant's
    element masses and damping are the FMU's defaults; both times ``plant.arm_mass_scale``
    and ``plant.arm_damping_scale`` (the true arm against the controller's copy), and
    ``plant.parameters`` goes on top.
    """
    d = scn.data
    traj_cfg, gains = configs.trajectory, configs.gains
    k, n = d["plant"]["arms"], d["plant"]["segments"]
    bases = _bases(traj_cfg)
    q0 = configs.plant_q0
    mass_scale = float(d["plant"].get("arm_mass_scale", 1.0))
    damping_scale = float(d["plant"].get("arm_damping_scale", 1.0))
    params: dict[str, float] = {"object.length": float(d["object"]["length"])}
    fmu_defaults: dict[str, float] = {}
    if d["plant"]["arm_model"] == "distributed" and (mass_scale != 1.0 or damping_scale != 1.0):
        from fmu_plant.model import ModelSpec, parameters

        fmu_defaults = {p.name: p.start for p in parameters(ModelSpec(k, n, "distributed"))}
    for j in range(1, k + 1):
        params[f"arm{j}.base.x"], params[f"arm{j}.base.z"] = map(float, bases[j - 1])
        params[f"arm{j}.delta"] = float(traj_cfg.delta)
        for i in range(1, n + 1):
            params[f"arm{j}.q0[{i}]"] = float(q0[j - 1, i - 1])
            if d["plant"]["arm_model"] == "lightweight":
                params[f"arm{j}.m[{i}]"] = float(gains.m[j - 1, i - 1]) * mass_scale
                params[f"arm{j}.c[{i}]"] = float(gains.c[j - 1, i - 1]) * damping_scale
            elif fmu_defaults:
                params[f"arm{j}.m[{i}]"] = fmu_defaults[f"arm{j}.m[{i}]"] * mass_scale
                params[f"arm{j}.c[{i}]"] = fmu_defaults[f"arm{j}.c[{i}]"] * damping_scale
    params.update({name: float(v) for name, v in d["plant"]["parameters"].items()})
    return params


#: The modules whose code computes the periodic start: a change in any of them makes a new cache entry.
_PERIODIC_START_CODE = ("controllers.layout", "controllers.trajectory", "controllers.trajectory_config",
                        "controllers.kinematics", "controllers.ik", "controllers.compiled", "fmu_plant.cache")


@functools.lru_cache(maxsize=16)
def _cached_periodic_start(traj_cfg: Any, bend: tuple[int, ...]) -> np.ndarray:
    """:func:`controllers.layout.periodic_start` of ``traj_cfg``, once per process and kept in the build cache.

    The entry (``layout/periodic-start-KEY.json``) is keyed by every field of the
    configuration, the bends, the code that computes it and the versions of
    CasADi (IPOPT) and NumPy; an absent, corrupt or malformed entry is computed
    again (and stored again).
    """
    from controllers.layout import periodic_start
    from fmu_plant.cache import cache_root, load_json_entry, store_json_entry

    path = cache_root() / "layout" / f"periodic-start-{periodic_start_key(traj_cfg, bend)}.json"
    stored = load_json_entry(path)
    if stored is not None:
        try:
            q = np.array(stored, dtype=float)
        except (TypeError, ValueError):
            q = None
        if q is not None and q.shape == (traj_cfg.n_arms, traj_cfg.n_segments) and np.all(np.isfinite(q)):
            return q
    q = periodic_start(traj_cfg, bend)
    store_json_entry(path, q.tolist())
    return q


def periodic_start_key(traj_cfg: Any, bend: tuple[int, ...]) -> str:
    """The build-cache key of the periodic start of ``traj_cfg`` with ``bend`` (see :func:`_cached_periodic_start`)."""
    import importlib
    import json

    import casadi

    from fmu_plant.cache import content_key

    code = [Path(importlib.import_module(name).__file__).read_bytes() for name in _PERIODIC_START_CODE]
    config = json.dumps(traj_cfg.to_dict(), sort_keys=True)
    return content_key(["periodic-start-v1", config, json.dumps([int(b) for b in bend]), casadi.__version__,
                        np.__version__, *code])


def _bases(cfg: Any) -> np.ndarray:
    from controllers.trajectory import default_bases

    return default_bases(cfg)


#: The recorded table of one simulation is held in memory (the metrics and figures need all of it):
#: a run whose table would exceed this many bytes is refused before it starts.
MAX_RECORD_BYTES = 1 << 30


def record_bytes(asm: Assembly) -> int:
    """Bytes of the table a run of ``asm`` records: (steps + 1) rows x (1 + signals) float64 columns."""
    rows = int(round(asm.stop / asm.master.step)) + 1
    return rows * (1 + len(asm.master.signal_names())) * 8


def check_record_size(asm: Assembly) -> None:
    """Refuse a run whose recorded table would not fit :data:`MAX_RECORD_BYTES`, naming the limit."""
    size = record_bytes(asm)
    if size > MAX_RECORD_BYTES:
        columns = 1 + len(asm.master.signal_names())
        longest = (MAX_RECORD_BYTES // (8 * columns) - 1) * asm.master.step
        raise ScenarioError(
            f"simulation.stop: a run of {asm.stop:g} s at step {asm.master.step:g} s records "
            f"{size / 2**30:.3g} GiB ({int(round(asm.stop / asm.master.step)) + 1} rows x {columns} columns); "
            f"expected at most {MAX_RECORD_BYTES / 2**30:g} GiB, i.e. simulation.stop <= {longest:.6g} s "
            "at this step")


def check_plant_parameters(params: dict[str, float], fmu: Path, scn: Scenario) -> None:
    """Every plant parameter finite and within the model description's min/max, before anything runs.

    Raises
    ------
    ScenarioError
        Naming the parameter, where its value comes from and the FMU's range.
    """
    from cosim.fmu_block import read_description

    declared = {v.name: v for v in read_description(fmu).modelVariables}
    given = scn.data["plant"]["parameters"]
    problems = []
    for name, value in params.items():
        var = declared.get(name)
        if var is None:
            continue  # unknown names are reported by FmuBlock with the nearest candidates
        lo = float(var.min) if var.min is not None else -math.inf
        hi = float(var.max) if var.max is not None else math.inf
        if not (math.isfinite(value) and lo <= value <= hi):
            where = f"plant.parameters.{name}" if name in given else f"{name} (set from {_parameter_source(name)})"
            problems.append(f"{where}: expected a finite value in [{lo:g}, {hi:g}] (the FMU's range), "
                            f"got {value!r}")
    if problems:
        more = f" (+{len(problems) - 3} more)" if len(problems) > 3 else ""
        raise ScenarioError("; ".join(problems[:3]) + more)


def _parameter_source(name: str) -> str:
    """The scenario key a derived plant parameter comes from (see :func:`plant_parameters`)."""
    leaf = name.split(".")[-1].split("[")[0]
    return {"m": "controller.gains.m", "c": "controller.gains.c", "q0": "trajectory.q0",
            "delta": "trajectory.delta", "x": "trajectory.bases", "z": "trajectory.bases",
            "length": "object.length"}.get(leaf, "the scenario")

"""The discrete-time models of the controller blocks, for their FMUs (:mod:`fmu_plant.block_fmu`).

Each adapter turns one Python block of a scenario into a :class:`BlockModel`:
its named signals and units (the Python block's ``inputs``, ``outputs``,
``units``), its configuration as parameters, its internal state, and two
CasADi functions the FMU's generic discrete-time core calls::

    blk_init(p) -> x0
    blk_step(t, x, u, p) -> (y, x_next, status)

``blk_step`` calls the very CasADi Function the Python block generates to C
(the IK step, the DSMC law, the force distribution's sqpmethod + qrqp solve)
as a sub-function, so the FMU runs the same generated code; the Python-side
logic of a block's step (status checks, the warm start and its retry, the
estimator's update) is written here in CasADi with the same floating-point
operations. ``status`` is 0, or ``k`` for the ``k``-th of ``status_messages``
(the FMU then returns an error with that message).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import casadi as ca

__all__ = ["BLOCK_KINDS", "BlockModel", "BlockModelError", "BlockParam", "BlockState", "block_model"]

BLOCK_KINDS = ("trajectory", "force", "controller", "load")
#: Smallest positive double: the ``min`` of a parameter that must be > 0.
POSITIVE = 5e-324


class BlockModelError(ValueError):
    """A block cannot be modelled for an FMU (unknown kind, absent block, unsupported controller)."""


@dataclass(frozen=True)
class BlockParam:
    """One FMU parameter of a block."""

    name: str
    start: float
    unit: str
    description: str
    variability: str = "tunable"  # "tunable" or "fixed"
    min: float | None = None
    max: float | None = None


@dataclass(frozen=True)
class BlockState:
    """One discrete state of a block (an FMU local variable)."""

    name: str
    unit: str
    description: str


@dataclass(frozen=True)
class BlockModel:
    """Everything the FMU of one block needs."""

    kind: str
    identifier: str
    description: str
    dt: float
    stop: float
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    units: dict[str, str]
    states: tuple[BlockState, ...]
    params: tuple[BlockParam, ...]
    init: ca.Function
    step: ca.Function
    status_messages: tuple[str, ...] = ()
    #: Start values of inputs other than 0 (what the FMU holds until the importer sets them).
    input_starts: dict[str, float] = field(default_factory=dict)

    def input_start(self, name: str) -> float:
        return float(self.input_starts.get(name, 0.0))


def _functions(kind: str, nx: int, nu: int, npar: int, x0: Any, step: Any, p: ca.MX, t: ca.MX, x: ca.MX,
               u: ca.MX) -> tuple[ca.Function, ca.Function]:
    y, x_next, status = step
    init = ca.Function("blk_init", [p], [ca.densify(x0)], ["p"], ["x0"])
    fstep = ca.Function("blk_step", [t, x, u, p], [ca.densify(y), ca.densify(x_next), ca.densify(status)],
                        ["t", "x", "u", "p"], ["y", "x_next", "status"])
    for f in (init, fstep):
        for i in range(f.n_out()):
            if not f.sparsity_out(i).is_dense():
                raise BlockModelError(f"{kind}: expected dense outputs of {f.name()}")
    if fstep.size1_in(1) != nx or fstep.size1_in(2) != nu or fstep.size1_in(3) != npar:
        raise BlockModelError(f"{kind}: inconsistent sizes of blk_step")
    return init, fstep


def _symbols(nx: int, nu: int, npar: int) -> tuple[ca.MX, ca.MX, ca.MX, ca.MX]:
    return ca.MX.sym("t"), ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("p", npar)


def _stop(scn: Any) -> float:
    return float(scn.data["simulation"]["stop"])


def _step(scn: Any) -> float:
    return float(scn.data["simulation"]["step"])


# -- controller (fuzzy DSMC / conventional) -----------------------------------------------------


def controller_model(scn: Any, configs: Any) -> BlockModel:
    """The scenario's controller: the fuzzy DSMC or the conventional law (memoryless)."""
    from controllers.dsmc import _ARRAY_FIELDS, casadi_law, input_names, output_names, signal_units
    from cosim.user_blocks import is_user_type

    d = scn.data
    kind = d["controller"]["type"]
    if is_user_type(kind):
        raise BlockModelError(f"controller.type: expected 'dsmc' or 'conventional' for a block FMU, got the user "
                              f"class {kind!r} (package it as an FMU yourself)")
    gains = configs.gains
    k, n = gains.n_arms, gains.n_segments
    if configs.arm is not None:  # controller.model = "plant": the feed-forward from the controller's model (1)
        from controllers.model_based import casadi_model_based_law

        law = casadi_model_based_law(k, n, with_fuzzy=kind == "dsmc")
    else:
        law = casadi_law(k, n, with_fuzzy=kind == "dsmc")
    inputs, outputs = input_names(k, n), output_names(k, n)
    params: list[BlockParam] = []
    for name, unit, bound in _ARRAY_FIELDS:
        values = getattr(gains, name)
        low = POSITIVE if bound == "positive" else 0.0
        for j in range(k):
            for i in range(n):
                params.append(BlockParam(f"gains.arm{j + 1}.{name}[{i + 1}]", float(values[j, i]), unit,
                                         f"controller gain {name} of element {i + 1} of arm {j + 1}", "tunable", low))
    params.append(BlockParam("gains.delta", float(gains.delta), "m", "element length of the arms (the controller's "
                             "model of D(q))", "fixed", POSITIVE))
    if configs.arm is not None:
        params += _arm_params(configs.arm)
    npar = len(params)
    if npar != law.size1_in(1):
        raise BlockModelError("controller: the parameter table does not match the law's parameter vector")
    t, x, u, p = _symbols(0, len(inputs), npar)
    y = law(u, p)
    init, step = _functions("controller", 0, len(inputs), npar, ca.MX(0, 1), (y, ca.MX(0, 1), ca.DM(0.0)),
                            p, t, x, u)
    label = ("fuzzy DSMC" if kind == "dsmc" else "conventional") + (
        " (model-based: feed-forward from the controller's model (1))" if configs.arm is not None else "")
    return BlockModel("controller", "tentacle_controller",
                      f"{label} controller of {k} tentacle arms x {n} elements (memoryless)", _step(scn), _stop(scn),
                      inputs, outputs, signal_units(k, n), (), tuple(params), init, step)


def _arm_params(arm: Any) -> list[BlockParam]:
    """``ArmModel.parameter_vector`` as parameters: m, c (arm-major), g, omega, zeta, a_max."""
    params: list[BlockParam] = []
    for name, unit, low, text in (("m", "kg", POSITIVE, "element mass"), ("c", "N.m.s/rad", 0.0, "element damping")):
        values = getattr(arm, name)
        for j in range(arm.n_arms):
            for i in range(arm.n_segments):
                params.append(BlockParam(f"arm_model.arm{j + 1}.{name}[{i + 1}]", float(values[j, i]), unit,
                                         f"controller's model (1): {text} of element {i + 1} of arm {j + 1}",
                                         "tunable", low))
    if not math.isfinite(arm.a_max):
        raise BlockModelError(f"controller.arm.a_max: expected a finite bound for a block FMU, got {arm.a_max}")
    params += [
        BlockParam("arm_model.g", arm.g, "m/s2", "controller's model (1): gravitational acceleration", "tunable", 0.0),
        BlockParam("arm_model.omega", arm.omega, "rad/s", "position loop of the acceleration command", "tunable",
                   0.0, 1e4),
        BlockParam("arm_model.zeta", arm.zeta, "1", "damping ratio of the position loop", "tunable", 0.0, 10.0),
        BlockParam("arm_model.a_max", arm.a_max, "rad/s2", "bound of the position loop's command", "tunable",
                   POSITIVE),
    ]
    return params


# -- trajectory (reference generator, closed-loop IK) ----------------------------------------------


def trajectory_model(scn: Any, configs: Any) -> BlockModel:
    """The reference generator: desired object motion, tips and the IK's joint trajectory (state q_d)."""
    from controllers.ik import _SCALARS, ik_functions, output_names, output_units
    from controllers.kinematics import default_bases
    from controllers.trajectory import _check_step

    cfg = configs.trajectory
    dt = _check_step(cfg, _step(scn))
    k, n = cfg.n_arms, cfg.n_segments
    fns = ik_functions(k, n, cfg.substeps)
    h = dt / cfg.substeps
    units = {"x0": "m", "z0": "m", "a": "m", "b": "m", "omega": "rad/s", "t0": "s", "phi": "rad", "delta": "m",
             "kp": "1/s", "damping": "m", "null_gain": "1/s", "posture_gain": "1/s"}
    low = {"a": 0.0, "b": 0.0, "omega": 0.0, "delta": POSITIVE, "kp": 0.0, "damping": 0.0, "null_gain": 0.0,
           "posture_gain": 0.0}
    # the RK4 accuracy bound of _check_step: rate * dt / substeps < 1
    high = {"kp": math.nextafter(1.0 / h, 0.0), "null_gain": math.nextafter(1.0 / h, 0.0),
            "posture_gain": math.nextafter(1.0 / (4.0 * h), 0.0)}
    text = {"x0": "ellipse centre x", "z0": "ellipse centre z", "a": "ellipse semi-axis along x",
            "b": "ellipse semi-axis along z", "omega": "angular rate of the ellipse", "t0": "phase (time shift)",
            "phi": "desired object orientation", "delta": "element length of the arms",
            "kp": "closed-loop IK gain", "damping": "damped-least-squares lambda (0 = pseudo-inverse)",
            "null_gain": "null-space pull towards q0", "posture_gain": "null-space posture (bending) gain"}
    params: list[BlockParam] = []
    for name in _SCALARS[:-1]:  # dt is the block step: MODEL_DT, not a parameter
        params.append(BlockParam(f"trajectory.{name}", float(getattr(cfg, name)), units[name], text[name],
                                 "fixed" if name == "delta" else "tunable", low.get(name), high.get(name)))
    for j, (cx, cz) in enumerate(cfg.contacts_array):
        params.append(BlockParam(f"trajectory.contact{j + 1}.x", float(cx), "m",
                                 f"object-frame point held by arm {j + 1}, x"))
        params.append(BlockParam(f"trajectory.contact{j + 1}.z", float(cz), "m",
                                 f"object-frame point held by arm {j + 1}, z"))
    for j, (bx, bz) in enumerate(default_bases(cfg)):
        params.append(BlockParam(f"trajectory.base{j + 1}.x", float(bx), "m", f"base of arm {j + 1}, x", "fixed"))
        params.append(BlockParam(f"trajectory.base{j + 1}.z", float(bz), "m", f"base of arm {j + 1}, z", "fixed"))
    q0 = cfg.q0_array
    for j in range(k):
        for i in range(n):
            params.append(BlockParam(f"trajectory.arm{j + 1}.q0[{i + 1}]", float(q0[j, i]), "rad",
                                     f"q_d(0) and null-space rest angle of element {i + 1} of arm {j + 1}", "fixed"))
    params.append(BlockParam("trajectory.min_singular_value", float(cfg.min_singular_value), "m",
                             "singularity guard of the plain pseudo-inverse (damping = 0); 0 disables it",
                             "tunable", 0.0))
    n_ik = len(_SCALARS) - 1
    npar = len(params)
    nq = k * n
    outputs = output_names(k, n)
    t, x, u, p = _symbols(nq, 0, npar)
    p_ik = ca.vertcat(p[:n_ik], ca.DM(dt), p[n_ik:npar - 1])
    if p_ik.size1() != fns.ik_step.size1_in(2):
        raise BlockModelError("trajectory: the parameter table does not match trajectory.parameter_vector")
    y, q_next, _sigma, check = fns.ik_step(t, x, p_ik)
    damping, msv = p[_SCALARS.index("damping")], p[npar - 1]
    floor = ca.if_else(damping == 0, msv, 0)  # _sigma_floor
    status = ca.if_else(check[1] >= floor, 0, 1)
    q0_sym = p[n_ik + 4 * k:n_ik + 4 * k + nq]
    init, step = _functions("trajectory", nq, 0, npar, q0_sym, (y, q_next, status), p, t, x, u)
    states = tuple(BlockState(f"trajectory.state.arm{j + 1}.q_d[{i + 1}]", "rad",
                              f"IK integrator state: q_d of element {i + 1} of arm {j + 1} at the current time")
                   for j in range(k) for i in range(n))
    messages = ("an arm's Jacobian is nearly singular: its smallest singular value is below "
                "trajectory.min_singular_value (use trajectory.damping > 0 or change the path)",)
    return BlockModel("trajectory", "tentacle_trajectory",
                      f"reference generator (ellipse, closed-loop IK) of {k} tentacle arms x {n} elements",
                      dt, _stop(scn), (), outputs, output_units(k, n), states, tuple(params), init, step, messages)


# -- dispatch -------------------------------------------------------------------------------------------


def block_model(kind: str, scenario: Any) -> BlockModel:
    """The :class:`BlockModel` of block ``kind`` of ``scenario`` (validated)."""
    from cosim.scenario import Scenario

    if not isinstance(kind, str) or kind not in BLOCK_KINDS:
        raise BlockModelError(f"kind: expected one of {', '.join(BLOCK_KINDS)}, got {kind!r}")
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario: expected a cosim.scenario.Scenario, got {type(scenario).__name__}")
    from cosim.assembly import block_configs

    configs = block_configs(scenario)
    builders = {"controller": controller_model, "trajectory": trajectory_model}
    if kind == "force":
        from fmu_plant.block_force import force_model

        return force_model(scenario, configs)
    if kind == "load":
        if configs.load is None:
            raise BlockModelError("kind: expected a block of the scenario, got 'load' but [load_estimation] enabled "
                                  "= false (the scenario has no load estimator)")
        from fmu_plant.block_force import load_model

        return load_model(scenario, configs)
    return builders[kind](scenario, configs)

"""``tentacle-cosim analyze``: the stability report of a scenario (and of a recorded run).

What it checks, for the scenario's gains (see :mod:`controllers.stability`):

* condition (20), ``K - M sigma + C`` positive definite, for ``K = k_conv I``
  (conventional law) and ``K = diag(v1)``, ``diag(v2)`` (the two ends of the
  DSMC's scheduled gain);
* the switching-line dynamics (A2.2) of every element as python-control LTI
  systems: poles, damping, condition (23) as a margin, the least ``k`` of (23)
  and the slope ``p`` of the new switching line beside the scenario's ``p``;
* root loci over ``k`` and phase portraits with both switching lines;
* the closed-loop linearization of the CasADi plant (the functions behind the
  FMU) with the controller at points of the desired trajectory, for the
  conventional and the DSMC law, at the scenario's friction coefficient and at
  ``analysis.compare_mu``;
* with ``--run DIR``: the Lyapunov function ``V = 1/2 s^T M s`` along the
  recorded run, its decrease and the bound (A1.8).

Outputs: ``report.html`` (self-contained: figures embedded as PNG data URIs,
readable without the tool) and ``stability.json`` (schema in
:func:`analysis_json`), both written atomically. Exit status: 0 if every
counted condition holds, 1 if one fails, 2 on bad input.

Which conditions count: those of the controllers the scenario runs. The
conventional law's (20) at ``k_conv`` counts when ``controller.type =
"conventional"`` or ``controller.compare_conventional`` is true; the DSMC's (20)
at ``v1`` and ``v2`` and (23) at ``v2`` count when ``controller.type = "dsmc"``.
The others are shown, marked as not counted. ``--strict`` also counts the A2.2
poles (left half-plane at the counted gains) and the closed-loop linearization
at the scenario's friction coefficient.

``h`` (the A2.3 coefficient) is ``analysis.h`` if given, else derived from the
scenario's ``p`` with ``k = v2`` (:func:`controllers.conditions.h_for_slope`):
the ``h`` for which ``v2`` gives the line ``de + p e = 0``; then ``p`` at
``v2`` equals the scenario's ``p`` by construction, and (23) at ``v2`` tests
whether that line is attainable.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cosim.assembly import block_configs, in_section
from cosim.recorder import read_results_csv, write_atomic, write_json
from cosim.scenario import Scenario, ScenarioError, load, parse_set

__all__ = [
    "AnalysisError",
    "Analysis",
    "analyze_scenario",
    "analysis_json",
    "render_html",
    "write_report",
    "plant_parameter_vector",
    "register",
]

#: Largest ``|f(x_d) - x_d'|`` (rad/s2, m/s2) for which ``x_d(t)`` counts as a solution of the closed loop.
SOLUTION_TOL = 1e-6
LEVEL_LABELS = {"k_conv": "k_conv", "v1": "v1", "v2": "v2", "least_k": "least k"}
CASE_LABELS = {
    "conventional": "conventional (k = k_conv)",
    "dsmc_lower": "DSMC, fuzzy gain at its sector's low end",
    "dsmc_upper": "DSMC, fuzzy gain at its sector's high end",
}


class AnalysisError(ValueError):
    """The analysis cannot be done with the given inputs (bad run directory, unreachable h)."""


# ---------------------------------------------------------------------------
# Inputs from the scenario
# ---------------------------------------------------------------------------
def _h(scn: Scenario, gains: Any) -> tuple[np.ndarray, str]:
    """The A2.3 coefficients ``(n_arms, n_segments)`` and where they come from."""
    from controllers.conditions import ConditionError, h_for_slope

    shape = (gains.n_arms, gains.n_segments)
    given = scn.data.get("analysis", {}).get("h")
    if given is None:
        try:
            h = h_for_slope(gains.m, gains.c, gains.v2, gains.sigma, gains.p)
        except ConditionError as exc:
            raise ScenarioError(f"analysis.h: cannot derive h from controller.gains.p with k = v2 ({exc}); "
                                "set analysis.h explicitly") from exc
        return np.asarray(h, dtype=float), "derived from p with k = v2: h = (p - sigma)((c + v2) - m (p + sigma))"
    arr = np.asarray(given, dtype=float)
    if arr.ndim == 0 or arr.shape == (gains.n_segments,) or arr.shape == shape:
        return np.broadcast_to(arr, shape).copy(), "analysis.h"
    raise ScenarioError(f"analysis.h: expected a number, {gains.n_segments} values or a {shape[0]} x {shape[1]} "
                        f"array, got shape {arr.shape}")


def plant_parameter_vector(scn: Scenario, model: Any, configs: Any) -> np.ndarray:
    """The plant's parameter vector as :func:`cosim.assembly.assemble` sets it for a run.

    Geometry from the trajectory (bases, element length), start angles from ``[start]``, the
    lightweight plant's ``M, C`` equal to the controller's, then
    ``plant.parameters`` on top (:func:`cosim.assembly.plant_parameters`).

    Parameters
    ----------
    scn : Scenario
        The scenario.
    model : fmu_plant.model.PlantModel
        The plant model of ``plant.arm_model``.
    configs : cosim.assembly.BlockConfigs
        The scenario's block configurations (:func:`cosim.assembly.block_configs`).

    Returns
    -------
    numpy.ndarray
        In the order of ``model.params``.

    Raises
    ------
    ScenarioError
        A ``plant.parameters`` name the model does not have.
    """
    from cosim.assembly import plant_parameters

    params = plant_parameters(scn, configs)
    vec = model.default_parameters()
    for name, value in params.items():
        if name not in model.param_index:
            raise ScenarioError(f"plant.parameters.{name}: expected a parameter of the plant model, "
                                f"e.g. {sorted(model.param_index)[:4]}")
        vec[model.param_index[name]] = value
    return vec


def _controllers_run(scn: Scenario) -> set[str]:
    ctrl = scn.data["controller"]
    if ctrl["type"] == "conventional":
        return {"conventional"}
    return {"dsmc", "conventional"} if ctrl["compare_conventional"] else {"dsmc"}


# ---------------------------------------------------------------------------
# The analysis
# ---------------------------------------------------------------------------
@dataclass
class ClosedLoopCase:
    """One closed-loop sweep: a controller case at one friction coefficient."""

    case: str
    mu: float
    sweep: Any
    scenario_mu: bool
    critical_gain: float | None = None
    max_abs_fx: float = 0.0


@dataclass
class Analysis:
    """Everything the report shows (see :func:`analyze_scenario`).

    ``gains_analysis`` is a :class:`controllers.stability.GainsAnalysis`,
    ``cases`` the closed-loop sweeps, ``lyapunov`` one entry per recorded run
    (the run and its conventional baseline), ``conditions`` the list written to
    ``stability.json`` and ``figures`` the PNGs by key.
    """

    scenario: Scenario
    gains: Any
    h: np.ndarray
    h_source: str
    gains_analysis: Any
    controllers_run: set[str]
    sector: tuple[float, float]
    period: float
    alpha: float
    cases: list[ClosedLoopCase]
    closed_loop_notes: list[str]
    lyapunov: list[dict[str, Any]]
    strict: bool
    figures: dict[str, tuple[str, bytes]] = field(default_factory=dict)
    conditions: list[dict[str, Any]] = field(default_factory=list)

    @property
    def all_conditions_hold(self) -> bool:
        return all(c["holds"] for c in self.conditions if c["counted"])

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [c for c in self.conditions if c["counted"] and not c["holds"]]


def _condition_list(a: Analysis) -> list[dict[str, Any]]:
    run = a.controllers_run
    out: list[dict[str, Any]] = []
    for arm in a.gains_analysis.arms:
        for level, controller in (("k_conv", "conventional"), ("v1", "dsmc"), ("v2", "dsmc")):
            res = arm.condition_20[level]
            out.append({"condition": "(20)", "controller": controller, "level": level, "arm": arm.arm,
                        "element": None, "margin": float(res.margin), "holds": bool(res.margin > 0),
                        "counted": controller in run,
                        "text": f"K - M sigma + C positive definite, K at {level}"})
        for i, el in enumerate(arm.elements, start=1):
            lv = el.levels["v2"]
            out.append({"condition": "(23)", "controller": "dsmc", "level": "v2", "arm": arm.arm, "element": i,
                        "margin": lv.margin_23, "holds": lv.holds_23, "counted": "dsmc" in run,
                        "text": "(c + k)^2 >= 4 m (sigma (-m sigma + c + k) + h) at k = v2"})
            if a.strict:
                for level, controller in (("k_conv", "conventional"), ("v1", "dsmc"), ("v2", "dsmc")):
                    lvl = el.levels[level]
                    out.append({"condition": "A2.2 poles", "controller": controller, "level": level,
                                "arm": arm.arm, "element": i, "margin": -float(np.max(lvl.poles.real)),
                                "holds": lvl.stable, "counted": controller in run,
                                "text": "A2.2 poles in the open left half-plane (margin: -max Re)"})
    if a.strict:
        for case in a.cases:
            if not case.scenario_mu:
                continue
            controller = "conventional" if case.case == "conventional" else "dsmc"
            worst = float(np.max(case.sweep.max_real_motion))
            out.append({"condition": "closed loop", "controller": controller, "level": case.case, "arm": None,
                        "element": None, "margin": -worst, "holds": worst < 0, "counted": controller in run,
                        "text": f"frozen closed-loop motion eigenvalues stable over a cycle (mu = {case.mu:g})"})
    return out


def _closed_loop(scn: Scenario, configs: Any, sector: tuple[float, float]) -> tuple[
        list[ClosedLoopCase], list[str], float]:
    from controllers.force_distribution import ForceDistribution, Status
    from controllers.stability import ClosedLoopLinearizer, critical_gain, dsmc_equivalent_gains, reference_states
    from controllers.trajectory import desired_joint_trajectory
    from fmu_plant.model import ModelSpec, PlantModel

    d = scn.data
    plant = d["plant"]
    gains, traj_cfg, force_base, load_cfg = configs.gains, configs.trajectory, configs.force, configs.load
    model = in_section("plant", lambda: PlantModel(ModelSpec(plant["arms"], plant["segments"], plant["arm_model"])))
    p_vec = plant_parameter_vector(scn, model, configs)
    lin = ClosedLoopLinearizer(model, p_vec, gains, arm=configs.arm)
    analysis = d.get("analysis", {})
    n_points = int(analysis.get("points_per_cycle", 24))
    period = traj_cfg.period if math.isfinite(traj_cfg.period) else 1.0
    times = np.linspace(0.0, period, n_points, endpoint=False)
    traj = in_section("trajectory", lambda: desired_joint_trajectory(traj_cfg, times, backend="casadi"))
    mus = [float(force_base.mu)] + [float(m) for m in analysis.get("compare_mu", [])
                                    if not math.isclose(float(m), force_base.mu)]
    notes: list[str] = []
    if configs.arm is not None:
        notes.append("controller.model = 'plant': the law adds feed-forward from the controller's copy of model (1) "
                     "([controller.arm]: inertia M(q), gravity and velocity terms, position loop omega = "
                     f"{configs.arm.omega:g} rad/s; controllers/model_based.py). The fuzzy DSMC is linearized with "
                     "its equivalent gains on s, normalized like k (M(q) k / m_nom).")
    elif plant["arm_model"] != "lightweight":
        notes.append("The plant is the distributed-mass model (1) while the controller is designed on model (10): "
                     "x_d(t) is not a solution of this closed loop, and the Jacobians are taken there as they are.")
    true_mass = float(plant["parameters"].get("object.m", model.default_parameters()[model.param_index["object.m"]]))
    solve_mass = force_base.mass
    if load_cfg is not None:
        solve_mass = load_cfg.clip(true_mass)
        clipped = "" if solve_mass == true_mass else (
            f" clipped to load_estimation's [min_mass, max_mass]: the true load is {true_mass:g} kg")
        notes.append(f"Load estimation is on: the forces are distributed for {solve_mass:g} kg, the estimator's "
                     f"fixed point{clipped}. Near it the estimator's error is driven by the arms' motion only "
                     "through its quadrature error (sum F = m (a + g) holds along any motion) and feeds the arms one "
                     "way, so its filter modes, at -1/time_constant = "
                     f"{-1.0 / load_cfg.time_constant:.3g} 1/s, separate from those below.")
    elif not math.isclose(true_mass, force_base.mass):
        notes.append(f"The true load ({true_mass:g} kg) differs from the controller's nominal mass "
                     f"({force_base.mass:g} kg): x_d(t) is not a solution of the closed loop; the Jacobians are "
                     "taken at x_d(t) all the same.")
    if plant.get("fmu"):
        notes.append(f"plant.fmu = {plant['fmu']!r}: the linearization uses the CasADi model of "
                     f"plant.arm_model = {plant['arm_model']!r}, not that file.")
    residual = max(lin.constraint_residual(x) for x in reference_states(
        traj, np.zeros((n_points, plant["arms"], 2)))[0])
    notes.append(f"Constraint residual of the linearization points x_d(t): max |G| = {residual:.2g} m.")
    dsmc_gains = dsmc_equivalent_gains(gains, sector)
    cases: list[ClosedLoopCase] = []
    for mu in mus:
        cfg = dataclasses.replace(force_base, mu=mu, method="sqp")
        fd = ForceDistribution(cfg)
        forces, bad = [], []
        for i in range(n_points):
            f, status = fd.solve(traj.pose[i, 2], traj.ddpose[i], mass=solve_mass)
            forces.append(f)
            if status != Status.OPTIMAL:
                bad.append(float(times[i]))
        if bad:
            notes.append(f"mu = {mu:g}: the force distribution has no optimal solution at t = "
                         f"{', '.join(f'{t:.2f}' for t in bad[:5])} s; this friction coefficient is skipped.")
            continue
        states, refs, rates = reference_states(traj, np.array(forces))
        for case, k_eff in (("conventional", gains.k_conv), ("dsmc_lower", dsmc_gains["dsmc_lower"]),
                            ("dsmc_upper", dsmc_gains["dsmc_upper"])):
            sweep = lin.sweep(times, states, refs, k_eff, f"{case}_mu{round(mu * 1000)}", rates=rates)
            crit = None
            if case == "conventional":
                crit = critical_gain(lin, states, refs, 1e-2, 200.0, rtol=1e-3)
            cases.append(ClosedLoopCase(case=case, mu=mu, sweep=sweep, scenario_mu=mu == mus[0],
                                        critical_gain=crit, max_abs_fx=float(np.max(np.abs(np.array(forces)[..., 0])))))
    return cases, notes, lin.alpha


def _lyapunov_runs(run_dir: Path, scn: Scenario) -> list[dict[str, Any]]:
    """The Lyapunov check of the run in ``run_dir`` and of its conventional baseline."""
    from controllers.stability import fuzzy_sector, lyapunov_check

    run_dir = Path(run_dir)
    if not (run_dir / "results.csv").is_file():
        raise AnalysisError(f"--run: expected a run directory with results.csv, got {str(run_dir)!r}")
    dirs = [run_dir]
    if (run_dir / "conventional" / "results.csv").is_file():
        dirs.append(run_dir / "conventional")
    runs = []
    for directory in dirs:
        names, data = read_results_csv(directory)
        index = {n: i + 1 for i, n in enumerate(names)}
        summary_path = directory / "summary.json"
        meta = json.loads(summary_path.read_text()).get("meta", {}) if summary_path.is_file() else {}
        run_scn = scn
        for candidate in (directory / "scenario.toml", run_dir / "scenario.toml"):
            if candidate.is_file():
                run_scn = load(candidate)
                break
        gains = block_configs(run_scn).gains
        controller = meta.get("controller") or ("conventional" if directory.name == "conventional" else "dsmc")
        k_f = gains.k_F if controller == "dsmc" else np.zeros_like(gains.k_F)

        def col(name: str, names_index: dict[str, int] = index, where: Path = directory,
                table: np.ndarray = data) -> np.ndarray:
            if name not in names_index:
                raise AnalysisError(f"--run: {where / 'results.csv'} has no column {name!r}")
            return table[:, names_index[name]]

        arms = []
        t = data[:, 0]
        if t.size < 3:
            raise AnalysisError(f"--run: {directory / 'results.csv'} has fewer than 3 samples")
        step = float(meta.get("step_s") or run_scn.data["simulation"]["step"])
        if float(np.max(np.diff(t))) > 1.5 * step:
            # dV/dt by differences and the identity (A1.7) need the rows of every communication step.
            raise AnalysisError(f"--run: expected {directory / 'results.csv'} to hold every communication step "
                                f"({step:g} s), got rows up to {float(np.max(np.diff(t))):g} s apart; run again "
                                "with --set output.interval=0")
        for j in range(1, gains.n_arms + 1):
            n = gains.n_segments
            s = np.column_stack([col(f"controller.arm{j}.s[{i}]") for i in range(1, n + 1)])
            k = np.column_stack([col(f"controller.arm{j}.k[{i}]") for i in range(1, n + 1)])
            u_f = np.column_stack([col(f"controller.arm{j}.uF[{i}]") for i in range(1, n + 1)])
            q = np.column_stack([col(f"plant.arm{j}.q[{i}]") for i in range(1, n + 1)])
            torque = np.column_stack([col(f"controller.arm{j}.T[{i}]") for i in range(1, n + 1)])
            dfx = col(f"plant.arm{j}.F.x") - col(f"force.arm{j}.F_d.x")
            dfz = col(f"plant.arm{j}.F.z") - col(f"force.arm{j}.F_d.z")
            delta_h = gains.delta * (-np.sin(q) * dfx[:, None] + np.cos(q) * dfz[:, None])
            res = lyapunov_check(t, s, k, u_f, delta_h, gains.m[j - 1], gains.c[j - 1], gains.sigma[j - 1],
                                 k_f[j - 1], torque=torque)
            arms.append({"arm": j, "result": res, "summary": res.summary()})
        plant = run_scn.data["plant"]
        exact = plant["arm_model"] == "lightweight" and not any(
            key.startswith("arm") and (".m[" in key or ".c[" in key) for key in plant["parameters"])
        h_step = float(np.median(np.diff(t)))
        k_fast = float(np.max(gains.k_conv if controller != "dsmc" else
                              gains.v2 + fuzzy_sector()[1] * gains.G_de / gains.G_c))
        ratio = float(np.max((gains.c + k_fast) * h_step / gains.m))
        runs.append({"directory": str(directory), "controller": controller, "arms": arms, "fast_step_ratio": ratio,
                     "controller_model": run_scn.data["controller"].get("model", "constant"),
                     "identity_exact": exact, "k_F": float(np.max(k_f)),
                     "true_mass_kg": meta.get("true_mass_kg"), "nominal_mass_kg": meta.get("nominal_mass_kg")})
    return runs


def _per_element_gains(scn: Scenario, configs: Any) -> Any:
    """The model-based law's per-element parameters in the form of model (10) (conditions (20), (23)).

    See :func:`controllers.model_based.equivalent_gains`: inertia ``M_ii(q_d)`` (smallest along
    the path) of the controller's arm copy, its damping, and the gains scaled by ``M_ii / m_nom``.
    """
    from controllers.model_based import equivalent_gains
    from controllers.trajectory import desired_joint_trajectory

    traj_cfg = configs.trajectory
    n_points = int(scn.data.get("analysis", {}).get("points_per_cycle", 24))
    period = traj_cfg.period if math.isfinite(traj_cfg.period) else 1.0
    times = np.linspace(0.0, period, n_points, endpoint=False)
    traj = in_section("trajectory", lambda: desired_joint_trajectory(traj_cfg, times, backend="casadi"))
    return equivalent_gains(configs.gains, configs.arm, traj.q)


def analyze_scenario(scn: Scenario, run_dir: Path | None = None, strict: bool = False,
                     figures: bool = True) -> Analysis:
    """Analyze a scenario (and a recorded run); see the module docstring.

    Parameters
    ----------
    scn : Scenario
        The validated scenario.
    run_dir : Path, optional
        A directory written by ``tentacle-cosim run`` (for the Lyapunov check).
    strict : bool
        Also count the A2.2 poles and the closed-loop linearization.
    figures : bool
        Render the figures (PNG) for the report.

    Returns
    -------
    Analysis

    Raises
    ------
    ScenarioError
        A scenario value the analysis cannot use.
    AnalysisError
        A bad run directory.
    """
    from controllers.stability import analyze_gains, fuzzy_sector

    configs = block_configs(scn)
    gains, traj_cfg = configs.gains, configs.trajectory
    if configs.arm is not None:
        gains = _per_element_gains(scn, configs)
    h, h_source = _h(scn, gains)
    ga = in_section("analysis", lambda: analyze_gains(gains, h))
    sector = fuzzy_sector()
    cases, notes, alpha = _closed_loop(scn, configs, sector)
    if configs.arm is not None:
        m_eff = gains.m
        notes.append("Conditions (20), (23) and the A2.2 element dynamics use the model-based law's per-element "
                     "parameters: m_i = the smallest inertia M_ii(q_d) of the controller's arm copy along the path "
                     f"({float(m_eff.min()):.3g}..{float(m_eff.max()):.3g} kg m^2), its damping c_i, and the gains "
                     f"scaled by m_i / m_nom (m_nom = {float(configs.gains.m.flat[0]):g} kg m^2).")
    lyap = _lyapunov_runs(run_dir, scn) if run_dir is not None else []
    a = Analysis(scenario=scn, gains=gains, h=h, h_source=h_source, gains_analysis=ga,
                 controllers_run=_controllers_run(scn), sector=sector, period=traj_cfg.period, alpha=alpha,
                 cases=cases, closed_loop_notes=notes, lyapunov=lyap, strict=strict)
    a.conditions = _condition_list(a)
    if figures:
        a.figures = _render_figures(a)
    return a


# ---------------------------------------------------------------------------
# stability.json
# ---------------------------------------------------------------------------
def _cplx(values: np.ndarray) -> dict[str, list[float]]:
    arr = np.asarray(values, dtype=complex).ravel()
    return {"re": arr.real.tolist(), "im": arr.imag.tolist()}


def _case_json(c: ClosedLoopCase) -> dict[str, Any]:
    sw = c.sweep
    mr = sw.max_real_motion
    worst = int(np.argmax(mr))
    pts = sw.points
    cons = np.concatenate([pt.constraint_eigenvalues for pt in pts])
    return {
        "case": c.case,
        "label": CASE_LABELS[c.case],
        "mu": c.mu,
        "scenario_mu": c.scenario_mu,
        "k_eff_min": float(np.min(sw.k_eff)),
        "k_eff_max": float(np.max(sw.k_eff)),
        "stable": sw.stable,
        "max_real_motion": float(mr[worst]),
        "time_of_max_s": float(sw.times[worst]),
        "dominant_states": [[name, round(v, 4)] for name, v in pts[worst].dominant_states(4)],
        "max_real_full": float(np.max(sw.max_real_full)),
        "n_motion_modes": int(pts[0].motion_eigenvalues.size),
        "n_constraint_modes": int(pts[0].constraint_eigenvalues.size),
        "constraint_eigenvalues_real_range": [float(cons.real.min()), float(cons.real.max())],
        "baumgarte_residual_max": float(max(pt.baumgarte_residual for pt in pts)),
        "tangent_invariance_residual_max": float(max(pt.invariance_residual for pt in pts)),
        "critical_gain": c.critical_gain,
        "solution_residual_max": sw.solution_residual,
        "on_solution": bool(sw.solution_residual < SOLUTION_TOL),
        "max_abs_F_d_x_N": c.max_abs_fx,
        "times_s": sw.times.tolist(),
        "max_real_motion_per_point": mr.tolist(),
        "motion_eigenvalues_at_worst_point": _cplx(pts[worst].motion_eigenvalues),
    }


def analysis_json(a: Analysis) -> dict[str, Any]:
    """The content of ``stability.json``.

    Top level: ``all_conditions_hold``, ``failed`` (the counted conditions that
    fail), ``conditions`` (every condition with ``margin``, ``holds``,
    ``counted``), ``arms`` (per arm: ``condition_20`` per gain level with the
    eigenvalues of ``K - M sigma + C`` and their minimum ``margin``; per
    element: ``margin_20`` and ``margin_23`` for ``k_conv``, ``v1``, ``v2``,
    ``least_k``; ``poles`` (``{"re": [...], "im": [...]}``), ``natural_frequency``,
    ``damping``, ``stable``; ``least_k``; ``p`` with ``scenario`` beside the
    computed slopes), ``closed_loop`` (per case and friction coefficient) and
    ``lyapunov`` (per run and arm, or ``null``). Non-finite numbers are ``null``.
    """
    ga = a.gains_analysis
    arms = []
    for arm in ga.arms:
        cond20 = {lvl: {"k": np.asarray(getattr(a.gains, lvl)[arm.arm - 1]).tolist(),
                        "eigenvalues": np.asarray(res.eigenvalues).tolist(), "margin": float(res.margin),
                        "holds": bool(res.margin > 0)} for lvl, res in arm.condition_20.items()}
        elements = []
        for i, el in enumerate(arm.elements, start=1):
            lv = el.levels
            elements.append({
                "element": i, "m": el.m, "c": el.c, "sigma": el.sigma, "h": el.h,
                "margin_20": {n: x.margin_20 for n, x in lv.items()},
                "margin_23": {n: x.margin_23 for n, x in lv.items()},
                "holds_20": {n: x.holds_20 for n, x in lv.items()},
                "holds_23": {n: x.holds_23 for n, x in lv.items()},
                "gain": {n: x.k for n, x in lv.items()},
                "poles": {n: _cplx(x.poles) for n, x in lv.items()},
                "natural_frequency": {n: x.natural_frequency.tolist() for n, x in lv.items()},
                "damping": {n: x.damping.tolist() for n, x in lv.items()},
                "stable": {n: x.stable for n, x in lv.items()},
                "least_k": el.least_k,
                "p": {"scenario": el.p_scenario, **{n: x.p for n, x in lv.items()}},
            })
        arms.append({"arm": arm.arm, "condition_20": cond20, "elements": elements})
    lyap = None
    if a.lyapunov:
        lyap = [{"directory": r["directory"], "controller": r["controller"], "identity_exact": r["identity_exact"],
                 "k_F": r["k_F"], "fast_step_ratio": r["fast_step_ratio"], "true_mass_kg": r["true_mass_kg"],
                 "nominal_mass_kg": r["nominal_mass_kg"],
                 "arms": [{"arm": x["arm"], **x["summary"]} for x in r["arms"]]}
                for r in a.lyapunov]
    return {
        "tool": "tentacle-cosim analyze",
        "scenario": a.scenario.source,
        "all_conditions_hold": a.all_conditions_hold,
        "strict": a.strict,
        "failed": a.failed,
        "controllers_run": sorted(a.controllers_run),
        "h_source": a.h_source,
        "fuzzy_sector": list(a.sector),
        "conditions": a.conditions,
        "arms": arms,
        "closed_loop": {
            "points_per_cycle": len(a.cases[0].sweep.points) if a.cases else 0,
            "period_s": a.period,
            "baumgarte_alpha": a.alpha,
            "notes": a.closed_loop_notes,
            "cases": [_case_json(c) for c in a.cases],
        },
        "lyapunov": lyap,
    }


# ---------------------------------------------------------------------------
# Rendering (in cosim.report)
# ---------------------------------------------------------------------------
def _render_figures(a: Analysis) -> dict[str, tuple[str, bytes]]:
    """The report's figures (PNG bytes by key); see :func:`cosim.report.render_figures`."""
    from cosim.report import render_figures

    return render_figures(a)


def render_html(a: Analysis) -> str:
    """The self-contained ``report.html``; see :func:`cosim.report.render_html`."""
    from cosim import report

    return report.render_html(a)


def write_report(a: Analysis, out: Path) -> tuple[Path, Path]:
    """Write ``report.html`` and ``stability.json`` into ``out`` (atomically).

    Parameters
    ----------
    a : Analysis
        From :func:`analyze_scenario`.
    out : Path
        Output directory (created if missing).

    Returns
    -------
    tuple of Path
        ``(report.html, stability.json)``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    html_path, json_path = out / "report.html", out / "stability.json"
    write_json(json_path, analysis_json(a))
    write_atomic(html_path, render_html(a))
    return html_path, json_path


# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------
def _cmd_analyze(args: argparse.Namespace) -> int:
    overrides: dict[str, Any] = parse_set(args.set or [])
    if args.arm_model:
        overrides.setdefault("plant", {})["arm_model"] = args.arm_model
    path = args.scenario
    if path is None and args.run is not None and (Path(args.run) / "scenario.toml").is_file():
        path = Path(args.run) / "scenario.toml"
    scn = load(path, overrides)
    run_dir = Path(args.run) if args.run is not None else None
    if run_dir is not None and not (run_dir / "results.csv").is_file():
        raise AnalysisError(f"--run: expected a run directory with results.csv, got {str(run_dir)!r}")
    a = analyze_scenario(scn, run_dir, strict=args.strict)
    html_path, json_path = write_report(a, Path(args.out))
    if not args.quiet:
        for c in a.failed:
            where = f"arm {c['arm']}" + ("" if c["element"] is None else f" element {c['element']}")
            print(f"FAIL {c['condition']} {c['controller']} {c['level']} {where}: margin {c['margin']:.4g}",
                  file=sys.stderr)
        for c in a.cases:
            if not c.sweep.stable:
                print(f"note: closed loop {c.case} at mu = {c.mu:g} unstable (max Re "
                      f"{float(np.max(c.sweep.max_real_motion)):.3g} 1/s)", file=sys.stderr)
    verdict = "all conditions hold" if a.all_conditions_hold else f"{len(a.failed)} condition(s) fail"
    unstable = [c for c in a.cases if not c.sweep.stable]
    if a.all_conditions_hold and unstable and not a.strict:
        verdict = (f"the paper's conditions hold; the closed-loop linearization finds {len(unstable)} case(s) "
                   "unstable (not counted; --strict counts them)")
    print(f"{verdict}; report in {html_path}, data in {json_path}")
    return 0 if a.all_conditions_hold else 1


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``analyze`` sub-command to ``sub`` (called by :func:`cosim.commands.register`).

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The sub-parsers of ``tentacle-cosim``.
    """
    p = sub.add_parser("analyze", help="stability report: conditions (20), (23), closed-loop linearization",
                       allow_abbrev=False,
                       description="Check conditions (20) and (23) for a scenario and write report.html and "
                                   "stability.json. Exit status: 0 all conditions hold, 1 a condition fails, "
                                   "2 bad input.")
    p.add_argument("scenario", nargs="?", help="built-in scenario name or TOML file (default: the run's "
                                               "scenario.toml with --run, else the built-in paper scenario)")
    p.add_argument("--run", metavar="DIR", help="a directory written by 'tentacle-cosim run': check the Lyapunov "
                                                 "function along it")
    p.add_argument("--out", default="analysis", help="output directory (default: ./analysis)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set controller.gains.v2=8 (repeatable)")
    p.add_argument("--arm-model", choices=["lightweight", "distributed"],
                   help="override plant.arm_model (distributed: the model-based controller, see controller.model)")
    p.add_argument("--strict", action="store_true",
                   help="also count the A2.2 poles and the closed-loop linearization at the scenario's mu")
    p.add_argument("-q", "--quiet", action="store_true", help="print only the verdict line")
    p.set_defaults(func=_cmd_analyze)

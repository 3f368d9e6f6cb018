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
import base64
import dataclasses
import html
import io
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cosim.recorder import read_results_csv, write_atomic, write_json
from cosim.run import block_configs, in_section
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
    """The plant's parameter vector as :func:`cosim.run.assemble` sets it for a run.

    Geometry from the trajectory (bases, element length), start angles from ``[start]``, the
    lightweight plant's ``M, C`` equal to the controller's, then
    ``plant.parameters`` on top (:func:`cosim.run.plant_parameters`).

    Parameters
    ----------
    scn : Scenario
        The scenario.
    model : fmu_plant.model.PlantModel
        The plant model of ``plant.arm_model``.
    configs : cosim.run.BlockConfigs
        The scenario's block configurations (:func:`cosim.run.block_configs`).

    Returns
    -------
    numpy.ndarray
        In the order of ``model.params``.

    Raises
    ------
    ScenarioError
        A ``plant.parameters`` name the model does not have.
    """
    from cosim.run import plant_parameters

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
# Figures
# ---------------------------------------------------------------------------
_LEVEL_STYLE = {"k_conv": ("tab:blue", "o"), "v1": ("tab:green", "s"), "v2": ("tab:red", "^"),
                "least_k": ("tab:purple", "D")}
_CASE_STYLE = {"conventional": "-", "dsmc_lower": "--", "dsmc_upper": ":"}


def _pyplot() -> Any:
    """matplotlib.pyplot with the Agg backend (imported on first use: the CLI starts faster)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig: Any) -> bytes:
    plt = _pyplot()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=96, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _fig_condition20(a: Analysis) -> bytes:
    plt = _pyplot()
    ga = a.gains_analysis
    n_arms, n_seg = a.gains.n_arms, a.gains.n_segments
    fig, axes = plt.subplots(1, n_arms, figsize=(4.6 * n_arms, 3.4), squeeze=False)
    width = 0.26
    for j, ax in enumerate(axes[0]):
        x = np.arange(1, n_seg + 1)
        for off, lvl in zip((-width, 0.0, width), ("k_conv", "v1", "v2"), strict=True):
            vals = ga.margin_20(lvl)[j]
            color = _LEVEL_STYLE[lvl][0]
            bars = ax.bar(x + off, vals, width, color=color, label=f"K = {lvl}")
            for b, v in zip(bars, vals, strict=True):
                if v <= 0:
                    b.set_edgecolor("black")
                    b.set_hatch("//")
        ax.axhline(0, color="black", lw=0.8)
        margins = ", ".join(f"{lvl} {ga.arms[j].condition_20[lvl].margin:.3g}" for lvl in ("k_conv", "v1", "v2"))
        ax.set_title(f"arm {j + 1}: min eigenvalue {margins}", fontsize=8)
        ax.set_xlabel("element i")
        ax.set_ylabel(r"$k_i - m_i\sigma_i + c_i$ [N m s/rad]")
        ax.set_xticks(x)
        ax.grid(alpha=0.3, axis="y")
    axes[0][0].legend(fontsize=7)
    fig.suptitle("Condition (20): eigenvalues of K - M sigma + C (hatched: <= 0, fails)", fontsize=10)
    return _png(fig)


def _fig_condition23(a: Analysis) -> bytes:
    plt = _pyplot()
    ga = a.gains_analysis
    n_arms, n_seg = a.gains.n_arms, a.gains.n_segments
    fig, axes = plt.subplots(1, n_arms, figsize=(4.6 * n_arms, 3.4), squeeze=False)
    for j, ax in enumerate(axes[0]):
        x = np.arange(1, n_seg + 1)
        for lvl in ("k_conv", "v1", "v2"):
            color, marker = _LEVEL_STYLE[lvl]
            ax.plot(x, ga.margin_23(lvl)[j], marker=marker, color=color, lw=1, label=f"k = {lvl}")
        ax.axhline(0, color="black", lw=0.8)
        ax.set_yscale("symlog", linthresh=1e-2)
        ax.set_xlabel("element i")
        ax.set_ylabel("margin of (23)")
        ax.set_xticks(x)
        ax.set_title(f"arm {j + 1}", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(r"Condition (23): $(c+k)^2 - 4m(\sigma(-m\sigma+c+k)+h)$ (>= 0 holds; counted at v2)", fontsize=10)
    return _png(fig)


def _fig_poles(a: Analysis) -> bytes:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 3.8))
    for lvl in ("k_conv", "v1", "v2", "least_k"):
        color, marker = _LEVEL_STYLE[lvl]
        poles = np.concatenate([el.levels[lvl].poles for arm in a.gains_analysis.arms for el in arm.elements])
        ax.scatter(poles.real, poles.imag, color=color, marker=marker, s=28, alpha=0.7,
                   label=f"k = {LEVEL_LABELS[lvl]}", zorder=3)
    ax.axvline(0, color="black", lw=0.8)
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set_xlabel("Re [1/s] (symlog)")
    ax.set_ylabel("Im [1/s]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    ax.set_title("Switching-line dynamics (A2.2): poles of every element (control.damp)", fontsize=10)
    return _png(fig)


def _unique_elements(a: Analysis) -> list[tuple[tuple[float, ...], list[tuple[int, int]]]]:
    groups: dict[tuple[float, ...], list[tuple[int, int]]] = {}
    g = a.gains
    for j in range(g.n_arms):
        for i in range(g.n_segments):
            key = tuple(round(float(v), 12) for v in (g.m[j, i], g.c[j, i], g.sigma[j, i], a.h[j, i], g.k_conv[j, i],
                                                          g.v1[j, i], g.v2[j, i]))
            groups.setdefault(key, []).append((j + 1, i + 1))
    return list(groups.items())


def _which(members: list[tuple[int, int]], total: int) -> str:
    if len(members) == total:
        return "all elements"
    text = ", ".join(f"{i}^{j}" for j, i in members[:6])
    return f"elements {text}{' ...' if len(members) > 6 else ''}"


def _fig_root_locus(a: Analysis) -> bytes:
    plt = _pyplot()
    from controllers.stability import root_locus

    groups = _unique_elements(a)[:4]
    total = a.gains.n_arms * a.gains.n_segments
    fig, axes = plt.subplots(len(groups), 2, figsize=(11, 3.8 * len(groups)), squeeze=False, layout="constrained")
    for row, (_key, members) in enumerate(groups):
        j, i = members[0]
        el = a.gains_analysis.arms[j - 1].elements[i - 1]
        levels = el.levels
        k_max = 1.5 * max(lv.k for lv in levels.values())
        ks = np.unique(np.concatenate([np.linspace(0, k_max, 500), np.geomspace(1e-4, k_max, 500),
                                       [lv.k for lv in levels.values()]]))
        rl = root_locus(el.m, el.c, el.sigma, el.h, ks)
        double = -(el.c + el.least_k) / (2 * el.m)
        for ax, zoom in zip(axes[row], (False, True), strict=True):
            for b in range(rl.loci.shape[1]):
                ax.plot(rl.loci[:, b].real, rl.loci[:, b].imag, color="0.35", lw=1)
            ol = np.roots(np.asarray(rl.open_loop.den[0][0], dtype=float))
            ax.plot(ol.real, ol.imag, "kx", ms=8, label="open-loop poles (k = 0)")
            ax.plot([-el.sigma], [0], "ko", mfc="none", ms=8, label=r"zero $-\sigma$")
            for name, lv in levels.items():
                color, marker = _LEVEL_STYLE[name]
                ax.plot(lv.poles.real, lv.poles.imag, marker, color=color, ms=7, ls="none",
                        label=f"{LEVEL_LABELS[name]} = {lv.k:.4g}")
            ax.axvline(0, color="black", lw=0.8)
            ax.grid(alpha=0.3)
            ax.set_xlabel("Re [1/s]")
            ax.set_ylabel("Im [1/s]")
            if zoom:
                span = max(6 * el.sigma, 1.6 * abs(double), 2 * abs(el.p_scenario))
                ax.set_xlim(-span, 0.15 * span)
                ax.set_title(f"zoom: break-in at least k, double root {double:.4g} 1/s", fontsize=9)
            else:
                ax.set_title(f"root locus over k, {_which(members, total)} (m={el.m:g}, c={el.c:g}, "
                             f"sigma={el.sigma:g}, h={el.h:.4g})", fontsize=9)
        axes[row][0].legend(fontsize=7, loc="best")
    fig.suptitle("Root locus of A2.2 over k: 1 + k (s + sigma) / (m s^2 + c s + c sigma - m sigma^2 + h) = 0",
                 fontsize=10)
    return _png(fig)


def _fig_phase(a: Analysis) -> bytes:
    plt = _pyplot()
    import control as ct

    from controllers.stability import error_dynamics, fuzzy_error_dynamics

    metrics = a.scenario.data["metrics"]
    j, i = min(int(metrics["arm"]), a.gains.n_arms), min(int(metrics["element"]), a.gains.n_segments)
    g, r = a.gains, (j - 1, i - 1)
    el = a.gains_analysis.arms[j - 1].elements[i - 1]
    e_span, de_span = 1.0 / float(g.G_e[r]), 1.0 / float(g.G_de[r])
    systems = [
        (error_dynamics(el.m, el.c, float(g.k_conv[r]), el.sigma, el.h, name="conventional"),
         f"conventional, k = k_conv = {float(g.k_conv[r]):g} (A2.2, linear)"),
        (error_dynamics(el.m, el.c, float(g.v2[r]), el.sigma, el.h, name="dsmc_v2"),
         f"DSMC on the new line, k = v2 = {float(g.v2[r]):g} (A2.2, linear)"),
        (fuzzy_error_dynamics(el.m, el.c, el.sigma, el.h, G_e=float(g.G_e[r]), G_de=float(g.G_de[r]),
                              G_c=float(g.G_c[r]), v1=float(g.v1[r]), v2=float(g.v2[r]), p=float(g.p[r]),
                              name="fuzzy_dsmc"),
         "fuzzy DSMC: Table 1 torque + Table 2 gain (nonlinear)"),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8))
    xs = np.linspace(-e_span, e_span, 3)
    p_line = float(g.p[r])
    for ax, (system, title) in zip(axes, systems, strict=True):
        linear = isinstance(system, ct.StateSpace)
        ct.phase_plane_plot(system, [-e_span, e_span, -de_span, de_span], ax=ax,
                            plot_streamplot={"color": "tab:blue"}, plot_equilpoints=linear,
                            plot_separatrices=False, title=title, suppress_warnings=True)
        for n, x0 in enumerate(([0.8 * e_span, 0.0], [-0.8 * e_span, 0.9 * de_span])):
            resp = ct.input_output_response(system, np.linspace(0.0, 8.0 / max(el.sigma, p_line), 801), 0.0, x0,
                                            solve_ivp_method="LSODA")
            ax.plot(resp.states[0], resp.states[1], color="tab:orange", lw=2.2, zorder=4,
                    label="trajectories (LSODA)" if n == 0 else None)
            ax.plot([x0[0]], [x0[1]], "o", color="tab:orange", ms=6, zorder=5)
        ax.plot(xs, -el.sigma * xs, "k--", lw=1.4, label=rf"$s=\dot e+\sigma e=0$ ($\sigma$={el.sigma:g})")
        ax.plot(xs, -p_line * xs, color="red", ls=":", lw=2.0, label=rf"$s^*=\dot e+p e=0$ (p={p_line:g})")
        ax.set_xlim(-e_span, e_span)
        ax.set_ylim(-de_span, de_span)
        ax.set_xlabel(f"$e_{i}^{j}$ [rad]")
        ax.set_ylabel(rf"$\dot e_{i}^{j}$ [rad/s]")
        ax.title.set_fontsize(9)
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(f"Phase portraits of (e, de) for element {i} of arm {j} on the fuzzy universe "
                 f"|e| <= 1/G_e, |de| <= 1/G_de (control.phase_plane_plot)", fontsize=10)
    return _png(fig)


def _mu_colors(a: Analysis) -> dict[float, str]:
    mus = sorted({c.mu for c in a.cases})
    palette = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray",
               "tab:olive"]
    return {mu: palette[k % len(palette)] for k, mu in enumerate(mus)}


def _fig_closed_loop_real(a: Analysis) -> bytes:
    plt = _pyplot()
    colors = _mu_colors(a)
    fig, ax = plt.subplots(figsize=(9, 4.2))
    for c in a.cases:
        ax.plot(c.sweep.times, c.sweep.max_real_motion, _CASE_STYLE[c.case], marker=".", color=colors[c.mu],
                lw=1.4, label=f"{CASE_LABELS[c.case]}, mu = {c.mu:g}")
    ax.axhline(0, color="black", lw=0.9)
    ax.set_xlabel("time along the desired trajectory t [s] (one cycle)")
    ax.set_ylabel("max Re of the motion eigenvalues [1/s]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    ax.set_title("Closed-loop linearization at x_d(t): least stable motion mode over one cycle "
                 "(> 0: unstable)", fontsize=10)
    return _png(fig)


def _fig_closed_loop_plane(a: Analysis) -> bytes:
    plt = _pyplot()
    colors = _mu_colors(a)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), sharey=False)
    for ax, case in zip(axes, ("conventional", "dsmc_lower", "dsmc_upper"), strict=True):
        for c in (c for c in a.cases if c.case == case):
            motion = np.concatenate([pt.motion_eigenvalues for pt in c.sweep.points])
            cons = np.concatenate([pt.constraint_eigenvalues for pt in c.sweep.points])
            ax.scatter(motion.real, motion.imag, s=9, color=colors[c.mu], alpha=0.6, label=f"motion, mu = {c.mu:g}")
            ax.scatter(cons.real, cons.imag, s=16, marker="x", color="0.5", alpha=0.5,
                       label="constraint (Baumgarte)" if c.mu == min(colors) else None)
        ax.axvline(0, color="black", lw=0.9)
        ax.axvline(-a.alpha, color="0.5", lw=0.8, ls=":")
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xlabel("Re [1/s] (symlog)")
        ax.set_ylabel("Im [1/s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
        ax.set_title(CASE_LABELS[case], fontsize=9)
    fig.suptitle(f"Closed-loop eigenvalues at {len(a.cases[0].sweep.points) if a.cases else 0} points of one "
                 f"cycle; dotted: -alpha = {-a.alpha:g} 1/s", fontsize=10)
    return _png(fig)


def _fig_lyapunov(a: Analysis) -> bytes:
    plt = _pyplot()
    runs = a.lyapunov
    fig, axes = plt.subplots(len(runs), 2, figsize=(12, 3.8 * len(runs)), squeeze=False, layout="constrained")
    for row, run in enumerate(runs):
        ax_v, ax_d = axes[row]
        for arm in run["arms"]:
            res = arm["result"]
            step = max(1, res.t.size // 4000)
            ax_v.semilogy(res.t[::step], np.maximum(res.V[::step], 1e-300), lw=1, label=f"arm {arm['arm']}")
        ax_v.set_title(f"{run['controller']}: V = 1/2 s^T M s", fontsize=9)
        ax_v.set_xlabel("t [s]")
        ax_v.set_ylabel("V")
        ax_v.grid(alpha=0.3, which="both")
        ax_v.legend(fontsize=7)
        res = run["arms"][0]["result"]
        step = max(1, res.t.size // 4000)
        sl = slice(1, None, step)
        ax_d.plot(res.t[sl], res.dV_numeric[sl], lw=1, label="dV/dt (backward differences)")
        ax_d.plot(res.t[sl], res.dV_left[sl], lw=1, ls="--", label="(A1.7) + hold term")
        ax_d.plot(res.t[sl], res.bound_paper[sl], lw=0.8, color="tab:red", alpha=0.7,
                  label="bound (A1.8), ideal u_F")
        ax_d.axhline(0, color="black", lw=0.8)
        scale = float(np.percentile(np.abs(res.dV_numeric[1:]), 50))
        ax_d.set_yscale("symlog", linthresh=max(scale, 1e-12))
        ax_d.set_title(f"{run['controller']}, arm 1: dV/dt (symlog)", fontsize=9)
        ax_d.set_xlabel("t [s]")
        ax_d.grid(alpha=0.3)
        ax_d.legend(fontsize=7)
    fig.suptitle("Lyapunov function along the recorded run", fontsize=10)
    return _png(fig)


def _render_figures(a: Analysis) -> dict[str, tuple[str, bytes]]:
    figs: dict[str, tuple[str, bytes]] = {
        "condition20": ("Condition (20) per element and gain level", _fig_condition20(a)),
        "condition23": ("Condition (23) per element and gain level", _fig_condition23(a)),
        "poles": ("A2.2 poles", _fig_poles(a)),
        "root_locus": ("Root locus over k", _fig_root_locus(a)),
        "phase": ("Phase portraits", _fig_phase(a)),
    }
    if a.cases:
        figs["closed_loop_real"] = ("Closed-loop: least stable motion mode over a cycle", _fig_closed_loop_real(a))
        figs["closed_loop_plane"] = ("Closed-loop eigenvalues in the complex plane", _fig_closed_loop_plane(a))
    if a.lyapunov:
        figs["lyapunov"] = ("Lyapunov function along the run", _fig_lyapunov(a))
    return figs


# ---------------------------------------------------------------------------
# report.html
# ---------------------------------------------------------------------------
_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 1.5em auto; max-width: 1200px;
       color: #222; line-height: 1.4; padding: 0 1em; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; } h2 { border-bottom: 2px solid #ddd; padding-bottom: 0.2em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.85em; }
th, td { border: 1px solid #bbb; padding: 3px 6px; text-align: right; }
th { background: #f0f0f0; } td.l, th.l { text-align: left; }
.pass { background: #d9f2d9; color: #0b5e0b; } .fail { background: #f9d0d0; color: #8a0000; font-weight: bold; }
.info { background: #eef; color: #334; } .na { color: #888; }
.banner { padding: 0.8em 1em; border-radius: 6px; font-size: 1.15em; margin: 0.8em 0; }
.banner.pass { border: 2px solid #2a8a2a; } .banner.fail { border: 2px solid #b00000; }
.note { background: #fffbe6; border-left: 4px solid #e0c000; padding: 0.5em 0.8em; margin: 0.6em 0; }
figure { margin: 1em 0; } figcaption { font-size: 0.85em; color: #555; }
img { max-width: 100%; border: 1px solid #ddd; }
code { background: #f4f4f4; padding: 0 3px; }
"""

# Marks every image as rendered (decoded, naturalWidth > 0) once the page has loaded,
# so a headless browser can verify the figures (data-rendered, and the body's summary).
_SCRIPT = """
window.addEventListener('load', function () {
  var imgs = document.images, ok = 0;
  for (var i = 0; i < imgs.length; i++) {
    var good = imgs[i].complete && imgs[i].naturalWidth > 0;
    imgs[i].setAttribute('data-rendered', good ? 'yes' : 'no');
    if (good) { ok++; }
  }
  document.body.setAttribute('data-images-rendered', ok + '/' + imgs.length);
  document.title = document.title + ' [figures rendered ' + ok + '/' + imgs.length + ']';
});
"""


def _e(text: object) -> str:
    return html.escape(str(text))


def _num(x: float | None, digits: int = 4) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    return f"{x:.{digits}g}"


def _cell(value: float, holds: bool, counted: bool = True, digits: int = 4) -> str:
    if not counted:
        word = "holds" if holds else "fails"
        return f'<td class="info">{_num(value, digits)} {word}<br><small>not counted</small></td>'
    cls, word = ("pass", "PASS") if holds else ("fail", "FAIL")
    return f'<td class="{cls}">{_num(value, digits)} {word}</td>'


def _poles_text(poles: np.ndarray) -> str:
    parts = []
    for z in poles:
        parts.append(f"{z.real:.4g}" if abs(z.imag) < 1e-12 * max(1.0, abs(z)) else f"{z.real:.4g}{z.imag:+.4g}j")
    return ", ".join(parts)


def _figure(a: Analysis, key: str) -> str:
    if key not in a.figures:
        return ""
    caption, png = a.figures[key]
    data = base64.b64encode(png).decode("ascii")
    return (f'<figure><img alt="{_e(caption)}" data-figure="{_e(key)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{_e(caption)}</figcaption></figure>")


def _summary_table(a: Analysis) -> str:
    run = a.controllers_run
    rows = []
    head = ("<tr><th>arm</th><th>el.</th><th>m</th><th>c</th><th>&sigma;</th><th>h</th>"
            "<th>(20) k_conv</th><th>(20) v1</th><th>(20) v2</th><th>(23) v2</th><th>(23) k_conv</th>"
            "<th class='l'>poles at v2 [1/s]</th><th>least k (23)</th><th>p at least k</th><th>p at v2</th>"
            "<th>scenario p</th><th>element</th></tr>")
    for arm in a.gains_analysis.arms:
        for i, el in enumerate(arm.elements, start=1):
            lv = el.levels
            ok = ((lv["k_conv"].holds_20 or "conventional" not in run)
                  and ((lv["v1"].holds_20 and lv["v2"].holds_20 and lv["v2"].holds_23) or "dsmc" not in run))
            verdict = '<td class="pass">PASS</td>' if ok else '<td class="fail">FAIL</td>'
            rows.append(
                f"<tr><td>{arm.arm}</td><td>{i}</td><td>{_num(el.m)}</td><td>{_num(el.c)}</td><td>{_num(el.sigma)}</td>"
                f"<td>{_num(el.h)}</td>"
                + _cell(lv["k_conv"].margin_20, lv["k_conv"].holds_20, "conventional" in run)
                + _cell(lv["v1"].margin_20, lv["v1"].holds_20, "dsmc" in run)
                + _cell(lv["v2"].margin_20, lv["v2"].holds_20, "dsmc" in run)
                + _cell(lv["v2"].margin_23, lv["v2"].holds_23, "dsmc" in run)
                + _cell(lv["k_conv"].margin_23, lv["k_conv"].holds_23, False)
                + f"<td class='l'>{_poles_text(lv['v2'].poles)}</td><td>{_num(el.least_k)}</td>"
                f"<td>{_num(lv['least_k'].p)}</td><td>{_num(lv['v2'].p)}</td><td>{_num(el.p_scenario)}</td>"
                f"{verdict}</tr>")
    return f"<table>{head}{''.join(rows)}</table>"


def _condition20_section(a: Analysis) -> str:
    rows = []
    for c in (c for c in a.conditions if c["condition"] == "(20)"):
        arm = a.gains_analysis.arms[c["arm"] - 1]
        eig = np.asarray(arm.condition_20[c["level"]].eigenvalues)
        rows.append(f"<tr><td>{c['arm']}</td><td class='l'>{_e(c['controller'])}</td><td>{_e(c['level'])}</td>"
                    f"<td class='l'>{', '.join(_num(v) for v in eig)}</td>"
                    + _cell(c["margin"], c["holds"], c["counted"]) + "</tr>")
    return ("<h2 id='c20'>Condition (20): K &minus; M&sigma; + C positive definite</h2>"
            "<p>Theorem 1 needs <code>K - M sigma + C</code> positive definite. With diagonal <code>M, C, sigma</code> "
            "and a diagonal <code>K</code> its eigenvalues are <code>k_i - m_i sigma_i + c_i</code>; the margin is "
            "the smallest. The DSMC schedules <code>k_i</code> between <code>v1</code> and <code>v2</code>; (20) is "
            "linear in K, so both ends cover every scheduled gain.</p>"
            "<table><tr><th>arm</th><th class='l'>controller</th><th>K</th><th class='l'>eigenvalues</th>"
            f"<th>margin (min eigenvalue)</th></tr>{''.join(rows)}</table>" + _figure(a, "condition20"))


def _a22_section(a: Analysis) -> str:
    groups = _unique_elements(a)
    total = a.gains.n_arms * a.gains.n_segments
    blocks = []
    for _key, members in groups[:6]:
        j, i = members[0]
        el = a.gains_analysis.arms[j - 1].elements[i - 1]
        rows = []
        for name, lv in el.levels.items():
            roots = _poles_text(lv.poles)
            zeta = ", ".join(_num(z, 3) for z in lv.damping)
            wn = ", ".join(_num(w, 4) for w in lv.natural_frequency)
            rows.append(f"<tr><td class='l'>{_e(LEVEL_LABELS[name])}</td><td>{_num(lv.k)}</td>"
                        f"<td class='l'>{roots}</td><td>{wn}</td><td>{zeta}</td>"
                        + _cell(lv.margin_23, lv.holds_23, name == "v2" and "dsmc" in a.controllers_run)
                        + f"<td>{_num(lv.p)}</td>"
                        + ("<td class='pass'>stable</td>" if lv.stable else "<td class='fail'>UNSTABLE</td>")
                        + "</tr>")
        blocks.append(
            f"<h3>{_e(_which(members, total))}: m = {_num(el.m)}, c = {_num(el.c)}, &sigma; = {_num(el.sigma)}, "
            f"h = {_num(el.h)}</h3>"
            "<table><tr><th class='l'>gain</th><th>k</th><th class='l'>poles (control.poles)</th><th>&omega;_n</th>"
            "<th>&zeta;</th><th>(23) margin</th><th>p (slow root)</th><th>poles</th></tr>"
            f"{''.join(rows)}</table>"
            f"<p>Least k of (23): <b>{_num(el.least_k)}</b> N m s/rad (the break-in point of the root locus: a double "
            f"root at {_num(-(el.c + el.least_k) / (2 * el.m))} 1/s), giving p = {_num(el.levels['least_k'].p)}; "
            f"the scenario's p = {_num(el.p_scenario)}.</p>")
    if len(groups) > 6:
        blocks.append(f"<p>{len(groups) - 6} more parameter sets: see stability.json.</p>")
    return ("<h2 id='a22'>Switching-line dynamics (A2.2) and condition (23)</h2>"
            "<p>Near the switching line (u_F = 0) each error obeys "
            "<code>m e'' + (c + k) e' + (sigma (c + k) - m sigma^2 + h) e = d</code>, an LTI system in "
            "python-control (<code>control.ss</code>: states e, de; input d, a disturbance torque; outputs e, de, "
            "s). Condition (23) is its discriminant &ge; 0 (real poles: the error moves along a straight line "
            "<code>de = -p e</code>, p the slow root). h: "
            f"{_e(a.h_source)}.</p>" + "".join(blocks) + _figure(a, "condition23") + _figure(a, "poles"))


def _closed_loop_section(a: Analysis) -> str:
    if not a.cases:
        return "<h2 id='cl'>Closed-loop linearization</h2><p>No case could be linearized.</p>" + "".join(
            f"<p class='note'>{_e(n)}</p>" for n in a.closed_loop_notes)
    g_lo, g_hi = a.sector
    rows = []
    for c in a.cases:
        j = _case_json(c)
        stable = ("<td class='pass'>stable</td>" if c.sweep.stable
                  else "<td class='fail'>UNSTABLE</td>")
        dom = ", ".join(f"{n} ({v:.2f})" for n, v in j["dominant_states"][:3])
        k_range = "" if j["k_eff_min"] == j["k_eff_max"] else ".." + _num(j["k_eff_max"])
        crit = "" if c.case != "conventional" else (
            "&gt; 200" if c.critical_gain is None else _num(c.critical_gain, 3))
        on = j["on_solution"]
        sol = (f"<td class='{'pass' if on else 'info'}'>{_num(j['solution_residual_max'], 2)}"
               f"{'' if on else '<br><small>off a solution</small>'}</td>")
        rows.append(f"<tr><td>{_num(c.mu)}{' (scenario)' if c.scenario_mu else ''}</td>"
                    f"<td class='l'>{_e(CASE_LABELS[c.case])}</td>"
                    f"<td>{_num(j['k_eff_min'])}{k_range}</td>"
                    f"<td>{_num(j['max_real_motion'])}</td><td>{_num(j['time_of_max_s'], 3)}</td>{stable}"
                    f"<td>{_num(j['max_real_full'])}</td>{sol}<td class='l'>{_e(dom)}</td><td>{crit}</td></tr>")
    unstable = [c for c in a.cases if not c.sweep.stable]
    finding = ""
    if unstable:
        worst = max(unstable, key=lambda c: float(np.max(c.sweep.max_real_motion)))
        level = "k_conv" if worst.case == "conventional" else "v2"
        cond_margin = min(arm.condition_20[level].margin for arm in a.gains_analysis.arms)
        cond_text = (f"Condition (20) holds for this gain (margin {_num(cond_margin)}), yet the closed chain is "
                     "unstable: " if cond_margin > 0 else f"Condition (20) fails too (margin {_num(cond_margin)}). ")
        trend = ""
        same = sorted((c for c in a.cases if c.case == worst.case), key=lambda c: c.mu)
        if len(same) > 1:
            trend = ("Over the friction coefficients analyzed, " + ", ".join(
                f"mu = {_num(c.mu)}: max Re {_num(float(np.max(c.sweep.max_real_motion)))} 1/s, squeeze up to "
                f"{_num(c.max_abs_fx, 3)} N" for c in same) + ". ")
        finding = (
            "<div class='note'><b>Finding:</b> the frozen-time linearization has motion eigenvalues with a positive "
            f"real part for {len(unstable)} case(s); the worst is {_e(CASE_LABELS[worst.case])} at mu = "
            f"{_num(worst.mu)}: max Re = {_num(float(np.max(worst.sweep.max_real_motion)))} 1/s. " + cond_text
            + "(20) and (23) concern the decoupled per-element error dynamics with the load folded into h, while "
            "the closed chain adds a geometric stiffness. To keep the contact forces in their friction cones the "
            "force distribution squeezes the object along its axis (about m g / (2 mu) per contact); the squeeze "
            "loads the arms in compression and, with a small gain, the chain buckles: the unstable mode is "
            "dominated by the object's rotation and the arms' angles (see the table). " + trend
            + "The last column gives the least uniform gain of the conventional law that keeps every frozen motion "
            "eigenvalue stable over the cycle.</div>")
    off = [c for c in a.cases if not _case_json(c)["on_solution"]]
    if off:
        finding += (
            "<div class='note'><b>Off a solution.</b> For "
            f"{len(off)} case(s) x_d(t) is not a solution of the closed loop (column max |f(x_d) - x_d'|: the plant's "
            "rates at x_d differ from the reference's). The frozen A there carries a spurious Z' (the identity "
            "Z A + Z' = F_alpha Z holds with Z' along f(x_d), not along the motion), so the eigenvalues of the whole "
            "A (column 'max Re (all)') are not to be read; the motion eigenvalues do not involve Z' and vary "
            "continuously from x_d to the nearby actual solution. They are frozen-time values at a nearby point, "
            "not a proof either way.</div>")
    notes = "".join(f"<p class='note'>{_e(n)}</p>" for n in a.closed_loop_notes)
    n_pts = len(a.cases[0].sweep.points)
    c0 = a.cases[0]
    n_mot, n_con = c0.sweep.points[0].motion_eigenvalues.size, c0.sweep.points[0].constraint_eigenvalues.size
    baum = max(_case_json(c)["baumgarte_residual_max"] for c in a.cases)
    inv = max(_case_json(c)["tangent_invariance_residual_max"] for c in a.cases)
    return (
        "<h2 id='cl'>Closed-loop linearization along the desired trajectory</h2>"
        "<p>The plant is the CasADi model behind the FMU (<code>fmu_plant.model.PlantModel.rhs</code>, the function "
        "the FMU's equations and directional derivatives are generated from), closed by the law of Theorem 1 "
        "(<code>controllers.dsmc.casadi_law</code>): <code>x' = f(x, T(x, r(t)) + d)</code>. At "
        f"{n_pts} points x_d(t) of one cycle (desired angles and rates from the IK, object pose from the ellipse, "
        "forces F_d from the force distribution at the nominal mass) <code>A = f_x + f_u T_x</code> and "
        "<code>B = f_u</code> are exact CasADi Jacobians, kept as <code>control.ss</code> systems with named "
        "signals (inputs arm&lt;j&gt;_d[i]: disturbance torques; outputs e, de, s). These are frozen-time "
        "eigenvalues of a slowly time-varying system: indicative, not a proof. The sampled 1 ms loop is not "
        "modelled.</p>"
        f"<p><b>The DSMC law</b> is not differentiable at s = 0: its Table 1 term is positively homogeneous with "
        f"kinks, <code>T_N = -g s_N</code> with g between {_num(g_lo, 3)} and {_num(g_hi, 3)} depending on the "
        "direction (Table 2 gives k = v2 on the line). It acts on s only, so the DSMC is linearized as "
        "<code>-k_eff s + H</code> with <code>k_eff = v2 + g G_de / G_c</code> at both ends of that sector.</p>"
        f"<p><b>Constraint modes.</b> The {a.cases[0].sweep.points[0].system.nstates} states are redundant: "
        f"the tips are bound to the object. The {n_con} constraint errors z = (G, &Phi;v) obey "
        f"<code>z' = F_alpha z</code> exactly (Baumgarte, eigenvalues -alpha = {-a.alpha:g} 1/s, double), whatever "
        f"the controller: checked as <code>Z A + Z' = F_alpha Z</code> to {baum:.1e} (relative). They are "
        f"numerical stabilization, not motion. Writing <code>dx = N xi + Z^+ zeta</code> with N an orthonormal basis "
        "of ker Z (the tangent space of the constraint manifold) carried along without rotation, the linearization "
        "along a solution is exactly block-triangular: <code>zeta' = F_alpha zeta</code>, <code>xi' = N^T A N xi "
        f"+ (coupling) zeta</code>. The {n_mot} motion eigenvalues are those of <code>N^T A N</code> (they do not "
        "depend on the choice of N); the verdict uses them. The frozen A itself also carries the rotation of ker Z "
        f"along the trajectory (<code>Z'</code>; ker Z is invariant under A up to {inv:.1e}), so the eigenvalues "
        "of the whole A (column 'max Re (all)') differ slightly. In the complex-plane figure the grey crosses "
        "are the frozen values of the constraint modes (Z A Z^+; they scatter around -alpha because a double "
        "eigenvalue is sensitive to that term).</p>"
        "<table><tr><th>mu</th><th class='l'>case</th><th>k_eff</th><th>max Re (motion) [1/s]</th><th>at t [s]</th>"
        "<th>verdict</th><th>max Re (all)</th><th>max |f(x_d) - x_d'|</th>"
        "<th class='l'>dominant states of the least stable mode</th>"
        f"<th>critical k (conv. law)</th></tr>{''.join(rows)}</table>"
        + finding + notes + _figure(a, "closed_loop_real") + _figure(a, "closed_loop_plane"))


def _lyapunov_section(a: Analysis) -> str:
    if not a.lyapunov:
        return ("<h2 id='lyap'>Lyapunov function along a run</h2><p class='na'>No run given (use "
                "<code>--run DIR</code> with a directory written by <code>tentacle-cosim run</code>).</p>")
    rows = []
    for run in a.lyapunov:
        for arm in run["arms"]:
            s = arm["summary"]
            resolved = s["identity_rel_rms"] < 0.1
            ident = (f"<td class='{'pass' if resolved else 'info'}'>{_num(s['identity_rel_rms'], 2)} "
                     f"{'resolved' if resolved else 'not resolved'}"
                     f"{'' if run['identity_exact'] else '<br><small>plant is not the model</small>'}</td>")
            rows.append(
                f"<tr><td class='l'>{_e(run['controller'])}</td><td>{arm['arm']}</td><td>{s['samples']}</td>"
                f"<td>{_num(s['V_start'], 3)}</td><td>{_num(s['V_max'], 3)}</td>"
                f"<td>{_num(s['V_mean_second_half'], 3)}</td><td>{_num(s['V_end'], 3)}</td>"
                f"<td>{100 * s['fraction_dV_nonpositive']:.1f} %</td>"
                f"<td>{100 * s['fraction_A17_nonpositive']:.1f} %</td>"
                f"{ident}<td>{_num(s['hold_rel_rms'], 2)}</td><td>{_num(run['fast_step_ratio'], 2)}</td>"
                f"<td>{100 * s['fraction_paper_bound_negative']:.1f} %</td>"
                f"<td>{100 * s['fraction_dV_within_paper_bound']:.1f} %</td>"
                f"<td>{100 * s['fraction_condition_21']:.1f} %</td></tr>")
    dirs = ", ".join(_e(r["directory"]) for r in a.lyapunov)
    caveat = ""
    if any(r.get("controller_model") == "plant" for r in a.lyapunov):
        caveat = ("<p class='na'>The run's controller is model-based (<code>controller.model = \"plant\"</code>): "
                  "V below is the paper's &frac12; s<sup>T</sup> M s with the constant M of model (10), not the "
                  "function &frac12; s<sup>T</sup> M&#770;(q) s of the model-based law, and (A1.7) does not hold "
                  "for it; the columns are shown for comparison only.</p>")
    masses = {(r.get("true_mass_kg"), r.get("nominal_mass_kg")) for r in a.lyapunov}
    mass_text = "; ".join(f"true load {_num(t)} kg, nominal {_num(n)} kg" for t, n in masses if t is not None)
    return (
        "<h2 id='lyap'>Lyapunov function along the recorded run</h2>" + caveat +
        f"<p>Run: {dirs}{' (' + mass_text + ')' if mass_text else ''}. What is checked, at every recorded sample: "
        "V = &frac12; s<sup>T</sup> M s from the recorded s and the controller's M, and dV/dt by backward "
        "differences; the identity (A1.7) <code>-s^T (K - M sigma + C) s - s^T dH + s^T u_F</code> from the "
        "recorded k, u_F, q, the measured contact forces F and the controller's F^M "
        "(<code>dH = D(q)(F - F^M)</code>): the value of dV/dt if the law acted continuously. The run is a sampled "
        "loop (the torque is held for a step, and the recorded F belongs to the torque held before), so the exact "
        "left derivative at a sample is (A1.7) plus the hold term <code>s_k^T (T_{k-1} - T_k)</code>; its "
        "agreement with the backward differences checks the recording and the identity (exact for the lightweight "
        "plant whose M, C are the controller's). It is resolved only when the error dynamics are slow against the "
        "step: the column (c + k_eff) h / m compares the fast root with the recording step h (for the DSMC, "
        "k_eff includes the fuzzy term's boundary-layer gain). Then the bound (A1.8) as written, for the ideal "
        "<code>u_F = -k_F sgn s</code> (where it is negative it proves decrease), and condition (21), "
        "<code>k_F &ge; |dH_i|</code> (the conventional law has no robust term: k_F = 0). Not checked: anything "
        "between samples. V does not go to zero when the load differs from the mass the forces are distributed "
        "for (load estimation off): the fuzzy term's "
        "boundary layer leaves s at a steady offset, V fluctuates there, and about half of the samples then have "
        "dV/dt &gt; 0.</p>"
        "<table><tr><th class='l'>controller</th><th>arm</th><th>samples</th><th>V(0)</th><th>max V</th>"
        "<th>mean V, 2nd half</th><th>V(end)</th><th>dV/dt &le; 0</th><th>(A1.7) &le; 0</th>"
        "<th>identity: rel. RMS of dV/dt - left derivative</th><th>hold term / (A1.7) (RMS)</th>"
        "<th>(c + k_eff) h / m</th><th>(A1.8) ideal &lt; 0</th><th>dV/dt &le; (A1.8) ideal</th>"
        f"<th>(21) holds</th></tr>{''.join(rows)}</table>" + _figure(a, "lyapunov"))


def render_html(a: Analysis) -> str:
    """The self-contained ``report.html``.

    Figures are embedded as base64 PNG data URIs, so the file reads without the
    tool or a network. An inline script marks every ``<img>`` with
    ``data-rendered="yes"`` once decoded (``naturalWidth > 0``) and sets the
    body's ``data-images-rendered="k/n"`` (used by the headless-browser test);
    without scripts the report reads the same.

    Parameters
    ----------
    a : Analysis
        From :func:`analyze_scenario` (with figures).

    Returns
    -------
    str
        The HTML document.
    """
    ok = a.all_conditions_hold
    failed = a.failed
    if ok:
        banner = ("<div class='banner pass'><b>ALL CONDITIONS HOLD</b> &mdash; all "
                  f"{sum(c['counted'] for c in a.conditions)} counted conditions hold "
                  "(see the summary for their margins).</div>")
    else:
        items = "".join(
            f"<li>{_e(c['condition'])} {_e(c['controller'])} at {_e(c['level'])}, arm {c['arm'] or '-'}"
            f"{'' if c['element'] is None else ', element ' + str(c['element'])}: margin {_num(c['margin'])} "
            f"&mdash; {_e(c['text'])}</li>" for c in failed[:30])
        more = f"<li>... {len(failed) - 30} more</li>" if len(failed) > 30 else ""
        banner = (f"<div class='banner fail'><b>CONDITION FAILS</b> &mdash; {len(failed)} counted condition(s) "
                  f"fail:<ul>{items}{more}</ul></div>")
    unstable = [c for c in a.cases if not c.sweep.stable]
    cl_note = ""
    if unstable:
        cl_note = ("<div class='note'>Closed-loop linearization: unstable frozen eigenvalues for "
                   + "; ".join(f"{_e(CASE_LABELS[c.case])}, mu = {_num(c.mu)} (max Re "
                               f"{_num(float(np.max(c.sweep.max_real_motion)))} 1/s)" for c in unstable)
                   + (". Counted (--strict)." if a.strict else ". Not counted in the verdict (use --strict).")
                   + " See <a href='#cl'>the closed-loop section</a>.</div>")
    run = ", ".join(sorted(a.controllers_run))
    d = a.scenario.data
    body = (
        f"<h1>Stability report</h1><p>Scenario: <b>{_e(a.scenario.source)}</b>; plant "
        f"{d['plant']['arms']} &times; {d['plant']['segments']} {_e(d['plant']['arm_model'])}; controller "
        f"{_e(d['controller']['type'])} (conditions counted for: {_e(run)}). Written by "
        "<code>tentacle-cosim analyze</code>; the numbers are in <code>stability.json</code> beside this file.</p>"
        + banner + cl_note
        + "<p>Contents: <a href='#summary'>summary</a> &middot; <a href='#c20'>condition (20)</a> &middot; "
        "<a href='#a22'>switching-line dynamics, condition (23)</a> &middot; <a href='#rl'>root locus</a> &middot; "
        "<a href='#pp'>phase portraits</a> &middot; <a href='#cl'>closed-loop linearization</a> &middot; "
        "<a href='#lyap'>Lyapunov check</a></p>"
        "<h2 id='summary'>Summary per arm and element</h2>"
        "<p>Margins: (20) <code>k - m sigma + c</code> (&gt; 0 holds), (23) the discriminant (&ge; 0 holds). "
        "Green PASS / red FAIL: counted conditions; blue: shown, not counted (a controller the scenario does not "
        "run, or (23) at a gain where the paper does not require it).</p>"
        + _summary_table(a) + _condition20_section(a) + _a22_section(a)
        + "<h2 id='rl'>Root locus over k</h2><p>The A2.2 characteristic polynomial is "
        "<code>m l^2 + c l + (c sigma - m sigma^2 + h) + k (l + sigma)</code>: the negative-feedback root locus "
        "of <code>(s + sigma) / (m s^2 + c s + c sigma - m sigma^2 + h)</code> (control.root_locus_map). "
        "The complex branch breaks in on the real axis at the least k of (23); above it one pole tends to "
        "the zero -sigma, the other to -infinity.</p>" + _figure(a, "root_locus")
        + "<h2 id='pp'>Phase portraits</h2><p>Streamlines of (e, de) near the switching line for the conventional "
        "gain, for the DSMC's gain on the new line (both linear A2.2) and for the fuzzy DSMC itself (Table 1 "
        "torque and Table 2 gain, a control.nlsys; no u_F = 0 simplification). Dashed: s = 0; red dotted: "
        "s* = de + p e = 0; orange: two trajectories (control.input_output_response) from the dots.</p>"
        + _figure(a, "phase")
        + _closed_loop_section(a) + _lyapunov_section(a))
    title = "Stability report: " + ("all conditions hold" if ok else "CONDITION FAILS")
    return ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            f"<title>{_e(title)}</title><style>{_CSS}</style><script>{_SCRIPT}</script></head>"
            f"<body data-all-conditions-hold='{'true' if ok else 'false'}'>{body}</body></html>\n")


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

"""The stability report's ``report.html``, from a :class:`cosim.analyze.Analysis` and its figures.

:mod:`cosim.analyze` computes (the :class:`cosim.analyze.Analysis`) and writes
``stability.json``; :mod:`cosim.report_figures` draws the figures; this module formats
the page. The look of the report changes here without touching the analysis.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import math
from typing import Any

import numpy as np

from cosim.analyze import CASE_LABELS, LEVEL_LABELS, Analysis, _case_json
from cosim.report_figures import figure_makers, render_figures
from cosim.report_figures import unique_elements as _unique_elements
from cosim.report_figures import which_elements as _which

__all__ = ["figure_makers", "render_figures", "render_html"]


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
.banner.warn { background: #fff1d6; color: #6b4500; border: 2px solid #d08a00; }
.banner .strict { font-size: 0.8em; margin-top: 0.4em; color: #333; }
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


def _ranges(numbers: list[int]) -> str:
    """[1, 2, 3, 5] -> '1-3, 5'."""
    out, start, prev = [], None, None
    for n in [*sorted(numbers), None]:
        if start is not None and (n is None or n != prev + 1):
            out.append(str(start) if start == prev else f"{start}-{prev}")
            start = None
        if n is not None and start is None:
            start = n
        prev = n
    return ", ".join(out)


def _members_text(members: list[tuple[int, int]], total: int) -> str:
    by_arm: dict[int, list[int]] = {}
    for j, i in members:
        by_arm.setdefault(j, []).append(i)
    text = "; ".join(f"arm {j}: {_ranges(els)}" for j, els in sorted(by_arm.items()))
    return f"all {total} ({text})" if len(members) == total else f"{len(members)} ({text})"


def _summary_table(a: Analysis) -> str:
    run = a.controllers_run
    rows = []
    total = a.gains.n_arms * a.gains.n_segments
    head = ("<tr><th class='l'>elements (identical parameters)</th><th>m<br>[kg m&sup2;]</th>"
            "<th>c<br>[N m s/rad]</th><th>&sigma;<br>[1/s]</th><th>h<br>[N m/rad]</th>"
            "<th>(20) k_conv<br>[N m s/rad]</th><th>(20) v1<br>[N m s/rad]</th><th>(20) v2<br>[N m s/rad]</th>"
            "<th>(23) v2<br>[(N m s/rad)&sup2;]</th><th>(23) k_conv<br>[(N m s/rad)&sup2;]</th>"
            "<th class='l'>poles at v2<br>[1/s]</th><th>least k (23)<br>[N m s/rad]</th><th>p at least k<br>[1/s]</th>"
            "<th>p at v2<br>[1/s]</th><th>scenario p<br>[1/s]</th><th>verdict</th></tr>")
    for _key, members in _unique_elements(a):
        j, i = members[0]
        el = a.gains_analysis.arms[j - 1].elements[i - 1]
        lv = el.levels
        ok = ((lv["k_conv"].holds_20 or "conventional" not in run)
              and ((lv["v1"].holds_20 and lv["v2"].holds_20 and lv["v2"].holds_23) or "dsmc" not in run))
        verdict = '<td class="pass">PASS</td>' if ok else '<td class="fail">FAIL</td>'
        rows.append(
            f"<tr><td class='l'>{_e(_members_text(members, total))}</td><td>{_num(el.m)}</td><td>{_num(el.c)}</td>"
            f"<td>{_num(el.sigma)}</td><td>{_num(el.h)}</td>"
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


def _unstable_text(cases: list[Any], a: Analysis) -> str:
    """'the conventional baseline (max Re +1.76 1/s at mu = 1; +3.34 1/s at mu = 0.5)' and the DSMC cases."""
    parts = []
    for case in ("conventional", "dsmc_lower", "dsmc_upper"):
        found = [c for c in cases if c.case == case]
        if not found:
            continue
        if case == "conventional":
            name = "the conventional baseline" if "dsmc" in a.controllers_run else "the conventional controller"
        else:
            name = "the DSMC (" + CASE_LABELS[case].split(", ", 1)[1] + ")"
        values = "; ".join(f"{float(np.max(c.sweep.max_real_motion)):+.3g} 1/s at mu = {c.mu:g}" for c in found)
        parts.append(f"{name} (max Re {values})")
    return " and ".join(parts)


def _verdict(a: Analysis) -> tuple[str, str]:
    """The verdict box, and its kind: 'pass', 'warn' (the paper's conditions hold, the closed loop does not) or
    'fail' (a counted condition fails: exit status 1)."""
    from cosim.analyze import _condition_list

    counted = [c for c in a.conditions if c["counted"]]
    paper = [c for c in counted if c["condition"] in ("(20)", "(23)")]
    paper_ok = all(c["holds"] for c in paper)
    unstable = [c for c in a.cases if not c.sweep.stable]
    strict_failures = [c for c in _condition_list(dataclasses.replace(a, strict=True))
                       if c["counted"] and not c["holds"]]
    conditions = (f"the paper's conditions (20) and (23) hold ({len(paper)} counted)" if paper_ok else
                  f"{sum(not c['holds'] for c in paper)} of the paper's {len(paper)} counted conditions (20), (23) "
                  "FAIL")
    if unstable:
        closed = "the closed-loop linearization finds " + _unstable_text(unstable, a) + " UNSTABLE"
    elif a.cases:
        closed = "the closed-loop linearization finds every case stable"
    else:
        closed = "no closed-loop case could be linearized"
    kind = "fail" if not a.all_conditions_hold else ("warn" if unstable else "pass")
    status = 0 if a.all_conditions_hold else 1
    scenario_mu = next((c.mu for c in a.cases if c.scenario_mu), None)
    if a.strict:
        strict = (f"<b>--strict</b> is on: the exit status (here {status}) also counts the A2.2 poles and "
                  f"the closed-loop linearization at the scenario's mu ({_num(scenario_mu)}).")
    else:
        would = ("with it this scenario would fail (exit status 1: " + ", ".join(sorted({
            f"{c['condition']} {c['level']}" for c in strict_failures})) + ")") if strict_failures else (
            "with it this scenario would still pass")
        strict = ("Exit status " + str(status) + ": by default only the paper's conditions count. "
                  "<code>tentacle-cosim analyze --strict</code> also counts the A2.2 poles and the closed-loop "
                  f"linearization at the scenario's friction coefficient; {would}.")
    word = {"pass": "PASS", "warn": "CONDITIONS HOLD, CLOSED LOOP UNSTABLE", "fail": "CONDITION FAILS"}[kind]
    items = ""
    if kind == "fail":
        failed = a.failed
        items = "<ul>" + "".join(
            f"<li>{_e(c['condition'])} {_e(c['controller'])} at {_e(c['level'])}, arm {c['arm'] or '-'}"
            f"{'' if c['element'] is None else ', element ' + str(c['element'])}: margin {_num(c['margin'])} "
            f"&mdash; {_e(c['text'])}</li>" for c in failed[:30]) + (
            f"<li>... {len(failed) - 30} more</li>" if len(failed) > 30 else "") + "</ul>"
    link = " (see <a href='#cl'>the closed-loop section</a>)" if unstable else ""
    html_text = (f"<div class='banner {kind}' data-verdict='{kind}'><b>{word}:</b> {conditions}; {closed}"
                 f"{link}.{items}<div class='strict'>{strict}</div></div>")
    return html_text, kind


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
    verdict, kind = _verdict(a)
    run = ", ".join(sorted(a.controllers_run))
    d = a.scenario.data
    body = (
        f"<h1>Stability report</h1><p>Scenario: <b>{_e(a.scenario.source)}</b>; plant "
        f"{d['plant']['arms']} &times; {d['plant']['segments']} {_e(d['plant']['arm_model'])}; controller "
        f"{_e(d['controller']['type'])} (conditions counted for: {_e(run)}). Written by "
        "<code>tentacle-cosim analyze</code>; the numbers are in <code>stability.json</code> beside this file.</p>"
        + verdict
        + "<p>Contents: <a href='#summary'>summary</a> &middot; <a href='#c20'>condition (20)</a> &middot; "
        "<a href='#a22'>switching-line dynamics, condition (23)</a> &middot; <a href='#rl'>root locus</a> &middot; "
        "<a href='#pp'>phase portraits</a> &middot; <a href='#cl'>closed-loop linearization</a> &middot; "
        "<a href='#lyap'>Lyapunov check</a></p>"
        "<h2 id='summary'>Summary per element (identical elements grouped)</h2>"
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
    title = "Stability report: " + {"pass": "the paper's conditions hold",
                                    "warn": "the paper's conditions hold; closed loop unstable",
                                    "fail": "CONDITION FAILS"}[kind]
    return ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            f"<title>{_e(title)}</title><style>{_CSS}</style><script>{_SCRIPT}</script></head>"
            f"<body data-all-conditions-hold='{'true' if ok else 'false'}' data-verdict='{kind}'>"
            f"{body}</body></html>\n")



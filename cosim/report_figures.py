"""The stability report's figures (matplotlib), drawn from a :class:`cosim.analyze.Analysis`.

:func:`figure_makers` gives each figure as a function returning a matplotlib Figure (what
the tests inspect); :func:`render_figures` renders them to PNG for :mod:`cosim.report`.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from cosim.analyze import CASE_LABELS, LEVEL_LABELS, Analysis

__all__ = ["figure_makers", "render_figures", "unique_elements", "which_elements"]


# ---------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------
_LEVEL_STYLE = {"k_conv": ("tab:blue", "o"), "v1": ("tab:green", "s"), "v2": ("tab:red", "^"),
                "least_k": ("tab:purple", "D")}
_CASE_STYLE = {"conventional": "-", "dsmc_lower": "--", "dsmc_upper": ":"}
#: Marker keywords per gain level: k_conv hollow and larger than v1, so it rings v1 when both gains are equal.
_LEVEL_MARK: dict[str, dict[str, Any]] = {
    "k_conv": {"marker": "o", "mfc": "none", "ms": 11, "mew": 1.6},
    "v1": {"marker": "s", "ms": 5},
    "v2": {"marker": "^", "ms": 7},
    "least_k": {"marker": "D", "ms": 6},
}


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


def _same_gain_note(a: Analysis) -> str:
    """' (k_conv = v1: the ring around the square)' when the two gains are equal everywhere."""
    return " (k_conv = v1: ring around the square)" if np.allclose(a.gains.k_conv, a.gains.v1) else ""


def _complex_ylim(ax: Any, *values: np.ndarray) -> None:
    """Im range from the data; all real: a narrow band around the axis, said in the plot."""
    im = np.concatenate([np.abs(np.asarray(v, dtype=complex).imag).ravel() for v in values])
    re = np.concatenate([np.abs(np.asarray(v, dtype=complex).real).ravel() for v in values])
    top = float(im.max()) if im.size else 0.0
    if top <= 1e-9 * max(float(re.max()) if re.size else 1.0, 1.0):
        ax.set_ylim(-1.0, 1.0)
        ax.text(0.01, 0.04, "all real (Im = 0)", transform=ax.transAxes, fontsize=8, color="0.35")
    else:
        ax.set_ylim(-1.15 * top, 1.15 * top)


def _fig_condition20(a: Analysis) -> Any:
    plt = _pyplot()
    ga = a.gains_analysis
    n_arms, n_seg = a.gains.n_arms, a.gains.n_segments
    fig, axes = plt.subplots(1, n_arms, figsize=(5.2 * n_arms, 3.6), squeeze=False, layout="constrained")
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
    fig.legend(*axes[0][0].get_legend_handles_labels(), loc="outside lower center", ncol=3, fontsize=8)
    fig.suptitle("Condition (20): eigenvalues of K - M sigma + C (hatched: <= 0, fails)", fontsize=10)
    return fig


def _fig_condition23(a: Analysis) -> Any:
    plt = _pyplot()
    ga = a.gains_analysis
    n_arms, n_seg = a.gains.n_arms, a.gains.n_segments
    fig, axes = plt.subplots(1, n_arms, figsize=(5.2 * n_arms, 3.6), squeeze=False, layout="constrained")
    note = _same_gain_note(a)
    for j, ax in enumerate(axes[0]):
        x = np.arange(1, n_seg + 1)
        for lvl in ("k_conv", "v1", "v2"):
            color = _LEVEL_STYLE[lvl][0]
            ax.plot(x, ga.margin_23(lvl)[j], color=color, lw=1, **_LEVEL_MARK[lvl],
                    label=f"k = {lvl}" + (note if lvl == "k_conv" else ""))
        ax.axhline(0, color="black", lw=0.8)
        ax.set_yscale("symlog", linthresh=1e-2)
        ax.set_xlabel("element i")
        ax.set_ylabel("margin of (23)")
        ax.set_xticks(x)
        ax.set_title(f"arm {j + 1}", fontsize=9)
        ax.grid(alpha=0.3)
    fig.legend(*axes[0][0].get_legend_handles_labels(), loc="outside lower center", ncol=3, fontsize=8)
    fig.suptitle(r"Condition (23): $(c+k)^2 - 4m(\sigma(-m\sigma+c+k)+h)$ (>= 0 holds; counted at v2)", fontsize=10)
    return fig


def _fig_poles(a: Analysis) -> Any:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.8), layout="constrained")
    note = _same_gain_note(a)
    every = []
    for lvl in ("k_conv", "v1", "v2", "least_k"):
        color = _LEVEL_STYLE[lvl][0]
        poles = np.concatenate([el.levels[lvl].poles for arm in a.gains_analysis.arms for el in arm.elements])
        every.append(poles)
        ax.plot(poles.real, poles.imag, ls="none", color=color, alpha=0.8, zorder=3, **_LEVEL_MARK[lvl],
                label=f"k = {LEVEL_LABELS[lvl]}" + (note if lvl == "k_conv" else ""))
    _complex_ylim(ax, *every)
    ax.axvline(0, color="black", lw=0.8)
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set_xlabel("Re [1/s] (symlog)")
    ax.set_ylabel("Im [1/s]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    ax.set_title("Switching-line dynamics (A2.2): poles of every element (control.damp)", fontsize=10)
    return fig


def unique_elements(a: Analysis) -> list[tuple[tuple[float, ...], list[tuple[int, int]]]]:
    """Elements with identical (m, c, sigma, h, k_conv, v1, v2): key -> [(arm, element), ...], in order."""
    groups: dict[tuple[float, ...], list[tuple[int, int]]] = {}
    g = a.gains
    for j in range(g.n_arms):
        for i in range(g.n_segments):
            key = tuple(round(float(v), 12) for v in (g.m[j, i], g.c[j, i], g.sigma[j, i], a.h[j, i], g.k_conv[j, i],
                                                          g.v1[j, i], g.v2[j, i]))
            groups.setdefault(key, []).append((j + 1, i + 1))
    return list(groups.items())


def which_elements(members: list[tuple[int, int]], total: int) -> str:
    """'all elements' or 'elements 1^1, 2^1, ...' (element^arm) for a group of :func:`unique_elements`."""
    if len(members) == total:
        return "all elements"
    text = ", ".join(f"{i}^{j}" for j, i in members[:6])
    return f"elements {text}{' ...' if len(members) > 6 else ''}"


def _fig_root_locus(a: Analysis) -> Any:
    plt = _pyplot()
    from controllers.stability import root_locus

    groups = unique_elements(a)[:4]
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
                ax.plot(lv.poles.real, lv.poles.imag, color=_LEVEL_STYLE[name][0], ls="none", zorder=4,
                        **_LEVEL_MARK[name], label=f"{LEVEL_LABELS[name]} = {lv.k:.4g}")
            ax.axvline(0, color="black", lw=0.8)
            ax.grid(alpha=0.3)
            ax.set_xlabel("Re [1/s]")
            ax.set_ylabel("Im [1/s]")
            if zoom:
                span = max(6 * el.sigma, 1.6 * abs(double), 2 * abs(el.p_scenario))
                ax.set_xlim(-span, 0.15 * span)
                ax.set_title(f"zoom: break-in at least k, double root {double:.4g} 1/s", fontsize=9)
            else:
                ax.set_title(f"root locus over k, {which_elements(members, total)} (m={el.m:g}, c={el.c:g}, "
                             f"sigma={el.sigma:g}, h={el.h:.4g})", fontsize=9)
        axes[row][0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.suptitle("Root locus of A2.2 over k: 1 + k (s + sigma) / (m s^2 + c s + c sigma - m sigma^2 + h) = 0",
                 fontsize=10)
    return fig


def _fig_phase(a: Analysis) -> Any:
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
    from matplotlib.ticker import MaxNLocator

    fig, axes = plt.subplots(1, 3, figsize=(15, 5.0), layout="constrained")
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
        ax.xaxis.set_major_locator(MaxNLocator(5))
        ax.title.set_fontsize(9)
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(f"Phase portraits of (e, de) for element {i} of arm {j} on the fuzzy universe "
                 f"|e| <= 1/G_e, |de| <= 1/G_de (control.phase_plane_plot)", fontsize=10)
    return fig


def _mu_colors(a: Analysis) -> dict[float, str]:
    mus = sorted({c.mu for c in a.cases})
    palette = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray",
               "tab:olive"]
    return {mu: palette[k % len(palette)] for k, mu in enumerate(mus)}


def _fig_closed_loop_real(a: Analysis) -> Any:
    plt = _pyplot()
    colors = _mu_colors(a)
    fig, ax = plt.subplots(figsize=(11.5, 4.2), layout="constrained")
    for c in a.cases:
        ax.plot(c.sweep.times, c.sweep.max_real_motion, _CASE_STYLE[c.case], marker=".", color=colors[c.mu],
                lw=1.4, label=f"{CASE_LABELS[c.case]}, mu = {c.mu:g}")
    ax.axhline(0, color="black", lw=0.9)
    ax.set_xlabel("time along the desired trajectory t [s] (one cycle)")
    ax.set_ylabel("max Re of the motion eigenvalues [1/s]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the plot: it covers no curve
    ax.set_title("Closed-loop linearization at x_d(t): least stable motion mode over one cycle "
                 "(> 0: unstable)", fontsize=10)
    return fig


#: Motion eigenvalues per linearization point shown in the zoom of the complex-plane figure (the least stable).
_ZOOM_MODES = 4


def _fig_closed_loop_plane(a: Analysis) -> Any:
    plt = _pyplot()
    colors = _mu_colors(a)
    fig, axes = plt.subplots(2, 3, figsize=(15, 8.2), layout="constrained")
    for col, case in enumerate(("conventional", "dsmc_lower", "dsmc_upper")):
        ax, az = axes[0][col], axes[1][col]
        shown, zoomed = [], []
        for c in (c for c in a.cases if c.case == case):
            motion = np.concatenate([pt.motion_eigenvalues for pt in c.sweep.points])
            cons = np.concatenate([pt.constraint_eigenvalues for pt in c.sweep.points])
            least = np.concatenate([np.asarray(pt.motion_eigenvalues)[np.argsort(-np.asarray(
                pt.motion_eigenvalues).real)[:_ZOOM_MODES]] for pt in c.sweep.points])
            shown += [motion, cons]
            zoomed.append(least)
            ax.scatter(motion.real, motion.imag, s=9, color=colors[c.mu], alpha=0.6, label=f"motion, mu = {c.mu:g}")
            ax.scatter(cons.real, cons.imag, s=16, marker="x", color="0.5", alpha=0.5,
                       label="constraint (Baumgarte)" if c.mu == min(colors) else None)
            az.scatter(least.real, least.imag, s=12, color=colors[c.mu], alpha=0.7, label=f"mu = {c.mu:g}")
        ax.axvline(0, color="black", lw=0.9)
        ax.axvline(-a.alpha, color="0.5", lw=0.8, ls=":")
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xlabel("Re [1/s] (symlog)")
        ax.set_ylabel("Im [1/s]")
        if shown:
            _complex_ylim(ax, *shown)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
        ax.set_title(CASE_LABELS[case], fontsize=9)
        if zoomed:
            z = np.concatenate(zoomed)
            lo, hi = float(z.real.min()), float(max(z.real.max(), 0.0))
            pad = 0.08 * max(hi - lo, 1e-3)
            az.set_xlim(lo - pad, hi + pad)
            _complex_ylim(az, z)
        az.axvline(0, color="black", lw=0.9)
        az.set_xlabel("Re [1/s]")
        az.set_ylabel("Im [1/s]")
        az.grid(alpha=0.3)
        az.legend(fontsize=7, loc="upper left")
        az.set_title(f"zoom: the {_ZOOM_MODES} least stable motion modes at each point", fontsize=9)
    fig.suptitle(f"Closed-loop eigenvalues at {len(a.cases[0].sweep.points) if a.cases else 0} points of one "
                 f"cycle; dotted: -alpha = {-a.alpha:g} 1/s", fontsize=10)
    return fig


def _symlog_ticks(ax: Any, values: np.ndarray, linthresh: float) -> None:
    """At most ~5 decades labelled per sign on a symlog y-axis: every decade crowds the labels together."""
    from matplotlib.ticker import FixedLocator, NullLocator

    finite = np.abs(values[np.isfinite(values)])
    top = float(finite.max()) if finite.size else 1.0
    lo_dec, hi_dec = math.floor(math.log10(linthresh)), math.ceil(math.log10(max(top, linthresh)))
    step = max(1, math.ceil((hi_dec - lo_dec + 1) / 5))
    # no label at +/-linthresh itself: it sits one decade from the 0 label
    decades = [10.0 ** k for k in range(hi_dec, lo_dec, -step) if k >= lo_dec + 1] or [10.0 ** hi_dec]
    ax.yaxis.set_major_locator(FixedLocator(sorted([-d for d in decades] + [0.0] + decades)))
    ax.yaxis.set_minor_locator(NullLocator())


def _fig_lyapunov(a: Analysis) -> Any:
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
        _symlog_ticks(ax_d, np.concatenate([res.dV_numeric[sl], res.dV_left[sl], res.bound_paper[sl]]),
                      max(scale, 1e-12))
        ax_d.set_title(f"{run['controller']}, arm 1: dV/dt (symlog)", fontsize=9)
        ax_d.set_xlabel("t [s]")
        ax_d.grid(alpha=0.3)
        ax_d.legend(fontsize=7)
    fig.suptitle("Lyapunov function along the recorded run", fontsize=10)
    return fig


def figure_makers(a: Analysis) -> dict[str, tuple[str, Callable[[Analysis], Any]]]:
    """The report's figures of ``a``: key -> (caption, function returning a matplotlib Figure)."""
    makers: dict[str, tuple[str, Callable[[Analysis], Any]]] = {
        "condition20": ("Condition (20) per element and gain level", _fig_condition20),
        "condition23": ("Condition (23) per element and gain level", _fig_condition23),
        "poles": ("A2.2 poles", _fig_poles),
        "root_locus": ("Root locus over k", _fig_root_locus),
        "phase": ("Phase portraits", _fig_phase),
    }
    if a.cases:
        makers["closed_loop_real"] = ("Closed-loop: least stable motion mode over a cycle", _fig_closed_loop_real)
        makers["closed_loop_plane"] = ("Closed-loop eigenvalues in the complex plane", _fig_closed_loop_plane)
    if a.lyapunov:
        makers["lyapunov"] = ("Lyapunov function along the run", _fig_lyapunov)
    return makers


def render_figures(a: Analysis) -> dict[str, tuple[str, bytes]]:
    """The report's figures as PNG: key -> (caption, bytes)."""
    return {key: (caption, _png(make(a))) for key, (caption, make) in figure_makers(a).items()}



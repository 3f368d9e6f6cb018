"""Figures of a run (PNG), rendered from saved results (the animation: :mod:`cosim.animation`).

Everything here reads what the recorder wrote (``results.csv``,
``summary.json``), so ``tentacle-cosim plot DIR`` renders the same figures
again without re-running.
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.mathtext import MathTextParser  # noqa: E402

from cosim.metrics import MASS_ESTIMATE  # noqa: E402
from cosim.progress import shown_path, status_logger  # noqa: E402
from cosim.saved_run import Results, followed_element  # noqa: E402

_log = status_logger(__name__)


def _subplots(nrows: int, ncols: int, figsize: tuple[float, float], margins: tuple[float, float, float, float],
              gaps: tuple[float, float] = (0.0, 0.0), **kw: Any) -> tuple[Figure, Any]:
    """``Figure.subplots`` with fixed margins and gaps in inches, in place of a layout engine.

    ``margins`` = (left, right, bottom, top) and ``gaps`` = (between columns, between
    rows) make room for the tick labels, axis labels and titles. Fixed, they cost
    nothing at save time, where the constrained layout doubled the cost of a figure
    (an extra pass that measures every label). The titles sit at a fixed height too:
    matplotlib's automatic title position measures every tick label of the axes at
    each draw to lift a title over top tick labels or an offset text, which these
    axes do not have there (the label tests check it); it cost 16-24 % of a
    figure's CPU time (measured), for byte-identical PNGs.
    """
    fig = agg_figure(figsize)
    with matplotlib.rc_context({"axes.titley": 1.0}):
        axes = fig.subplots(nrows, ncols, **kw)
    (w, h), (left, right, bottom, top), (gap_x, gap_y) = figsize, margins, gaps
    axes_w = (w - left - right - (ncols - 1) * gap_x) / ncols
    axes_h = (h - bottom - top - (nrows - 1) * gap_y) / nrows
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                        wspace=gap_x / axes_w, hspace=gap_y / axes_h)
    return fig, axes


def agg_figure(figsize: tuple[float, float]) -> Figure:
    """A figure of ``figsize`` inches on an Agg canvas, outside pyplot's registry (nothing to close)."""
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


#: The resolution of the PNGs (dots per inch).
PNG_DPI = 110

#: zlib's level for the PNGs: 3 writes them in half the time of Pillow's default 6, 5 % larger (measured).
PNG_COMPRESS_LEVEL = 3

#: The formulas of every figure this process saves, parsed once: a renderer's own parser (one per figure)
#: parses each label again, 5-10 ms each (Figs. 10 and 11 share their seven; Fig. 9 two of them).
_MATHTEXT = MathTextParser("path")  # what RendererAgg makes its own of


def _save(fig: Figure, path: Path) -> Path:
    """Render ``fig`` at :data:`PNG_DPI` into the PNG ``path`` (written atomically); ``path``.

    What ``savefig`` writes, pixel for pixel and with its metadata, but as RGB
    where every pixel is opaque (the figures' white background): the alpha
    channel of 255s cost a quarter of the encoding. Fixed margins (:func:`_subplots`):
    no layout or "tight" pass.
    """
    from PIL import Image, PngImagePlugin

    from cosim.recorder import write_atomic

    fig.set_dpi(PNG_DPI)
    fig.canvas.get_renderer().mathtext_parser = _MATHTEXT  # the renderer draw() takes: same size and dpi
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    image = Image.fromarray(np.ascontiguousarray(rgba[..., :3]) if rgba[..., 3].min() == 255 else rgba)
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", f"Matplotlib version{matplotlib.__version__}, https://matplotlib.org/")
    buffer = io.BytesIO()
    image.save(buffer, format="png", dpi=(PNG_DPI, PNG_DPI), pnginfo=info, compress_level=PNG_COMPRESS_LEVEL)
    write_atomic(path, buffer.getvalue())
    _log.info("wrote %s", shown_path(path))
    return path


#: The start-up window shown apart (s): the contact forces and the gain settle within it, and the t = 0 sample
#: (the plant at rest against a moving reference) would otherwise set the scales of the whole run.
STARTUP_S = 0.1


def _startup(r: Results) -> float:
    """The start-up window of ``r``: :data:`STARTUP_S`, at most half the run."""
    return min(STARTUP_S, 0.5 * float(r.t[-1] - r.t[0])) if r.t.size > 1 else STARTUP_S


def _settled(r: Results) -> float:
    """Start of the 'settled' part: after the reach time (summary.json) and the start-up window."""
    reach = r.summary.get("reach_time_s")
    t_s = max(float(reach) if reach is not None else 0.0, _startup(r))
    return t_s if t_s < r.t[-1] else _startup(r)


def _limits(*arrays: np.ndarray, include: tuple[float, ...] = (), pad: float = 0.06) -> tuple[float, float]:
    """Axis limits from the finite data (and the values in ``include``), padded by ``pad`` of the span."""
    vals = np.concatenate([np.asarray(a, dtype=float).ravel() for a in arrays] + [np.asarray(include, float)])
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        return -1.0, 1.0
    lo, hi = float(vals.min()), float(vals.max())
    span = hi - lo
    if span <= 1e-12 * max(abs(lo), abs(hi), 1e-300):
        span = max(abs(hi), 1e-12) * 0.02
    return lo - pad * span, hi + pad * span


def _plain_ticks(ax: Axes) -> None:
    """No offset ('1e-5+1') on either axis: ticks read as the values."""
    for axis in (ax.xaxis, ax.yaxis):
        fmt = axis.get_major_formatter()
        if isinstance(fmt, matplotlib.ticker.ScalarFormatter):
            fmt.set_useOffset(False)


def gain_figure(r: Results) -> Figure:
    """Fig. 8: the scheduled gain k_i^j: the start-up (where it goes from v1 to v2) and the whole run."""
    j, i = followed_element(r.meta)
    k = r[f"controller.arm{j}.k[{i}]"]
    v1, v2 = r.meta.get("v1"), r.meta.get("v2")
    switch = r.summary.get("gain_switch_time_s")
    window = min(max(STARTUP_S, 4.0 * switch if switch else 0.0), float(r.t[-1]))
    refs = tuple(float(v) for v in (v1, v2) if v is not None)
    fig, (ax0, ax1) = _subplots(1, 2, (10, 3.4), (0.75, 0.15, 0.5, 0.6), (0.8, 0.0), width_ratios=[1, 1.5])
    near = r.t <= window
    ax0.plot(r.t[near] * 1e3, k[near], lw=1.4, drawstyle="steps-post", gid="gain")
    ax1.plot(r.t, k, lw=1.2, gid="gain")
    ax1.axvspan(0.0, window, color="0.85", zorder=0, label=f"left: first {window * 1e3:.0f} ms")
    for ax in (ax0, ax1):
        for v, name, color in ((v1, "v1", "tab:green"), (v2, "v2", "tab:red")):
            if v is not None:
                ax.axhline(float(v), color=color, ls=":", lw=1, label=f"{name} = {float(v):g}")
        ax.set_ylim(*_limits(k, include=refs))
        ax.grid(alpha=0.3)
        ax.set_ylabel(f"$k_{i}^{j}$ [N m s/rad]")
    ax0.set_xlim(0.0, window * 1e3)
    ax0.set_xlabel("time [ms]")
    if switch is not None:
        ax0.axvline(float(switch) * 1e3, color="0.3", lw=0.8, ls="--",
                    label=f"k reaches (v1+v2)/2 at {float(switch) * 1e3:.0f} ms")
    ax0.set_title(f"start-up: first {window * 1e3:.0f} ms", fontsize=10)
    ax0.legend(fontsize=7, loc="lower right")
    ax1.set_xlim(0.0, float(r.t[-1]))
    ax1.set_xlabel("time [s]")
    ax1.set_title("whole run", fontsize=10)
    ax1.legend(fontsize=7, loc="lower right")
    fig.suptitle(f"Fig. 8 - DSMC gain $k_{i}^{j}$ of element {i}, arm {j} (Table 2: v1 off the switching line, "
                 "v2 on it)", fontsize=11)
    return fig


def fig_gain(r: Results, out: Path) -> Path:
    """Fig. 8 as ``fig08_gain_k.png``; see :func:`gain_figure`."""
    return _save(gain_figure(r), out / "fig08_gain_k.png")


def errors_figure(r: Results) -> Figure:
    """Fig. 9: e and de of the followed element, whole run and, on their own scales, after reaching."""
    j, i = followed_element(r.meta)
    e = r[f"controller.arm{j}.e[{i}]"] * 1e3
    de = r[f"controller.arm{j}.de[{i}]"] * 1e3
    t_s = _settled(r)
    late = r.t >= t_s
    fig, axes = _subplots(2, 2, (11, 5.2), (0.8, 0.15, 0.5, 0.6), (0.85, 0.3), sharex="col")
    for row, (y, label, color) in enumerate(((e, f"$e_{i}^{j}$ [mrad]", "tab:blue"),
                                             (de, rf"$\dot e_{i}^{j}$ [mrad/s]", "tab:orange"))):
        ax_all, ax_late = axes[row]
        ax_all.plot(r.t, y, lw=1.0, color=color)
        ax_all.set_ylim(*_limits(y))
        ax_late.plot(r.t[late], y[late], lw=1.0, color=color)
        ax_late.set_ylim(*_limits(y[late], include=(0.0,)))
        ax_late.set_xlim(t_s, float(r.t[-1]))
        for ax in (ax_all, ax_late):
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            ax.axhline(0.0, color="0.3", lw=0.6)
            _plain_ticks(ax)
    axes[0][0].set_title("whole run (reaching phase at full scale)", fontsize=10)
    axes[0][1].set_title(f"t >= {t_s:.3g} s (after reaching): own scale", fontsize=10)
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(f"Fig. 9 - position error and error rate of element {i}, arm {j}", fontsize=11)
    return fig


def fig_errors(r: Results, out: Path) -> Path:
    """Fig. 9 as ``fig09_errors.png``; see :func:`errors_figure`."""
    return _save(errors_figure(r), out / "fig09_errors.png")


def _phase_data(r: Results) -> tuple[np.ndarray, np.ndarray]:
    j, i = followed_element(r.meta)
    return r[f"controller.arm{j}.e[{i}]"] * 1e3, r[f"controller.arm{j}.de[{i}]"] * 1e3


def phase_limits(*runs: Results) -> tuple[tuple[float, float], tuple[float, float]]:
    """Common (e, de) limits [mrad, mrad/s] of the runs: Figs. 10 and 11 at the same scale."""
    data = [_phase_data(r) for r in runs]
    return (_limits(*(e for e, _ in data), include=(0.0,)), _limits(*(de for _, de in data), include=(0.0,)))


#: The zoom of Figs. 10/11 spans at most this many times the spread of the two switching lines.
ZOOM_SPREAD = 6.0


def phase_figure(r: Results, label: str, number: int,
                 limits: tuple[tuple[float, float], tuple[float, float]] | None = None) -> Figure:
    """Figs. 10 and 11: the (e, de) trajectory with both switching lines, and a zoom on them.

    Left: the (e, de) plane at ``limits`` (shared by Figs. 10 and 11 when both runs exist), with
    ``s = de + sigma e = 0`` and ``s* = de + p e = 0``. Right: after reaching, the distance from
    the first line, ``s = de + sigma e`` against ``e``: there the lines are ``s = 0`` and
    ``s = (sigma - p) e``, apart at any scale, and the trajectory shows which one it slides on.
    """
    j, i = followed_element(r.meta)
    e, de = _phase_data(r)
    sigma = float(r.meta.get("sigma", 1.0))
    p = float(r.meta.get("p", 1.03))
    (x_lo, x_hi), (y_lo, y_hi) = limits if limits is not None else phase_limits(r)
    fig, (ax, az) = _subplots(1, 2, (11, 4.8), (0.8, 0.15, 0.5, 0.6), (0.85, 0.0))
    ax.plot(e, de, lw=0.9, label="trajectory")
    ax.plot(e[0], de[0], "o", color="tab:green", label="start")
    xs = np.array([x_lo, x_hi])
    ax.plot(xs, -sigma * xs, "k--", lw=1, gid="sigma_line", label=rf"$s = \dot e + \sigma e = 0$ ($\sigma$={sigma:g})")
    ax.plot(xs, -p * xs, "r:", lw=1.3, gid="p_line", label=rf"$s^* = \dot e + p e = 0$ (p={p:g})")
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(y_lo, y_hi)
    ax.set_xlabel(f"$e_{i}^{j}$ [mrad]")
    ax.set_ylabel(rf"$\dot e_{i}^{j}$ [mrad/s]")
    ax.set_title("phase plane" + (" (same scale as Figs. 10 and 11)" if limits is not None else ""), fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    t_s = _settled(r)
    late = r.t >= t_s
    s = de + sigma * e
    zx = _limits(e[late], include=(0.0,))
    zxs = np.array(zx)
    az.plot(e[late], s[late], lw=0.9, label=f"trajectory, t >= {t_s:.3g} s")
    az.plot(zxs, 0.0 * zxs, "k--", lw=1.2, gid="sigma_line_zoom", label=r"$s = 0$")
    az.plot(zxs, (sigma - p) * zxs, "r:", lw=1.6, gid="p_line_zoom", label=r"$s^* = 0$: $s = (\sigma - p) e$")
    az.set_xlim(*zx)
    y_lo, y_hi = _limits(s[late], (sigma - p) * zxs, include=(0.0,))
    # keep the two lines apart on screen: the range is at most ZOOM_SPREAD times the spread of the lines
    spread = abs(sigma - p) * float(np.max(np.abs(zxs)))
    clipped = spread > 0 and (y_hi > ZOOM_SPREAD * spread or y_lo < -ZOOM_SPREAD * spread)
    if clipped:
        y_lo, y_hi = max(y_lo, -ZOOM_SPREAD * spread), min(y_hi, ZOOM_SPREAD * spread)
    az.set_ylim(y_lo, y_hi)
    az.set_xlabel(f"$e_{i}^{j}$ [mrad]")
    az.set_ylabel(rf"$s = \dot e_{i}^{j} + \sigma e_{i}^{j}$ [mrad/s]")
    az.set_title("zoom after reaching: distance from s = 0" + (" (trajectory clipped)" if clipped else ""),
                 fontsize=10)
    az.grid(alpha=0.3)
    az.legend(fontsize=8, loc="best")
    for a in (ax, az):
        _plain_ticks(a)
    fig.suptitle(f"Fig. {number} - phase plane of element {i}, arm {j}, {label}", fontsize=11)
    return fig


def fig_phase(r: Results, out: Path, label: str, filename: str, number: int,
              limits: tuple[tuple[float, float], tuple[float, float]] | None = None) -> Path:
    """Figs. 10 and 11 as PNG; see :func:`phase_figure`."""
    return _save(phase_figure(r, label, number, limits), out / filename)


def _object_error(r: Results) -> np.ndarray:
    return np.hypot(r["plant.object.x"] - r["trajectory.object.x_d"], r["plant.object.z"] - r["trajectory.object.z_d"])


def object_path_figure(r: Results, baseline: Results | None = None) -> Figure:
    """Fig. 12: desired and actual path of the object centre, and the error, with the conventional baseline."""
    runs = [(r, str(r.meta.get("controller", "run")), "tab:blue", 1.2)]
    if baseline is not None:
        runs.append((baseline, "conventional", "tab:orange", 1.0))
    fig, (ax, ae) = _subplots(1, 2, (11.5, 4.3), (0.75, 0.15, 0.5, 0.6), (0.85, 0.0), width_ratios=[1.1, 1])
    ax.plot(r["trajectory.object.x_d"], r["trajectory.object.z_d"], "k--", lw=1, label="desired")
    for run, name, color, lw in runs:
        ax.plot(run["plant.object.x"], run["plant.object.z"], lw=lw, color=color, gid=f"path_{name}",
                label=f"actual, {name}")
    ax.plot(r["plant.object.x"][0], r["plant.object.z"][0], "o", color="tab:green", label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_title("object centre path", fontsize=10)
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    positives = []
    for run, name, color, lw in runs:
        err = _object_error(run) * 1e3
        ae.plot(run.t, np.maximum(err, 1e-300), lw=lw, color=color, gid=f"error_{name}", label=name)
        later = err[1:]
        positives.append(later[later > 0])
    vals = np.concatenate(positives) if positives else np.array([])
    if vals.size:
        # the t = 0 sample is left out: on the path it is round-off (1e-12 mm) and would add decades of nothing
        ae.set_yscale("log")
        # minor ticks and grid at 2 and 5 of each decade, not at every one of 2..9: over the paper run's 7 decades
        # those were 60 ticks, a fifth of the figure's CPU time (measured), and a band of grey lines
        ae.yaxis.set_minor_locator(matplotlib.ticker.LogLocator(base=10.0, subs=(2.0, 5.0)))
        ae.set_ylim(float(vals.min()) / 2.0, float(vals.max()) * 2.0)
    period = r.meta.get("period_s")
    if period:
        for c in range(1, int(r.t[-1] / period) + 1):
            ae.axvline(c * period, color="gray", lw=0.8, ls=":")
    ae.set_xlim(0.0, float(r.t[-1]))
    ae.set_xlabel("time [s]")
    ae.set_ylabel("object centre error [mm]")
    ae.set_title("tracking error (dotted: cycle ends)", fontsize=10)
    ae.grid(alpha=0.3, which="both")
    ae.legend(fontsize=8, loc="upper right")
    main_name = {"dsmc": "DSMC"}.get(runs[0][1], runs[0][1])
    fig.suptitle("Fig. 12 - object trajectory" + (f", {main_name} and the conventional baseline" if baseline else ""),
                 fontsize=11)
    return fig


def fig_object_path(r: Results, out: Path, baseline: Results | None = None) -> Path:
    """Fig. 12 as ``fig12_object_path.png``; see :func:`object_path_figure`."""
    return _save(object_path_figure(r, baseline), out / "fig12_object_path.png")


def forces_figure(r: Results) -> Figure:
    """Contact forces (actual and distributed): the start-up and, on the scale after it, the whole run."""
    n_arms = int(r.meta.get("n_arms", 2))
    f_max = float(r.meta.get("f_max", 50.0))
    w = _startup(r)
    early, late = r.t <= w, r.t > w
    fig, axes = _subplots(2, 2, (11, 5.6), (0.7, 0.15, 0.85, 0.6), (0.7, 0.3), sharex="col", width_ratios=[1, 2.2])
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red"]
    handles = []
    drawn = False
    for row, c in enumerate(("x", "z")):
        ax_e, ax_l = axes[row]
        series = []
        for j in range(1, n_arms + 1):
            # arm 1 wide and light under a thin arm 2: equal forces (the symmetric squeeze) stay visible
            width, alpha = (3.2, 0.45) if j == 1 else (1.1, 1.0)
            actual = r[f"plant.arm{j}.F.{c}"]
            series.append(actual)
            for ax, sel in ((ax_e, early), (ax_l, slice(None))):
                line, = ax.plot(r.t[sel], actual[sel], lw=width, alpha=alpha, color=colors[(j - 1) % 4],
                                label=f"arm {j} actual")
                if r.has(f"force.arm{j}.F_d.{c}"):
                    dist, = ax.plot(r.t[sel], r[f"force.arm{j}.F_d.{c}"][sel], "--", lw=1, color="k" if j == 1
                                    else "0.45", label=f"arm {j} distributed")
                    if row == 0 and ax is ax_l:
                        handles += [line, dist]
                elif row == 0 and ax is ax_l:
                    handles.append(line)
        ax_l.set_ylim(*_limits(*(x[late] for x in series)))
        ax_e.set_ylim(*_limits(*series))
        if n_arms >= 2:
            gap = float(np.max(np.abs(series[0][late] - series[1][late])))
            span = float(np.ptp(np.concatenate([x[late] for x in series])))
            if gap < 0.05 * max(span, 1e-12):
                ax_l.text(0.99, 0.04, f"arms 1 and 2 within {gap:.2g} N of each other", transform=ax_l.transAxes,
                          fontsize=8, color="0.25", ha="right", bbox={"fc": "white", "ec": "0.8", "pad": 2})
        peak = max(float(np.max(np.abs(x[early]))) for x in series)
        ax_e.set_title(f"start-up, first {w * 1e3:.0f} ms" if row == 0 else "", fontsize=10)
        ax_l.set_title(f"whole run, scale of t > {w * 1e3:.0f} ms (start-up peak {peak:.3g} N at left)"
                       if row == 0 else "", fontsize=10)
        for ax in (ax_e, ax_l):
            ax.set_ylabel(f"$F_{c}$ [N]")
            ax.grid(alpha=0.3)
            lo, hi = ax.get_ylim()
            for sign in (-1, 1):
                if lo < sign * f_max < hi:
                    drawn = True
                    ax.axhline(sign * f_max, color="red", lw=1, ls=":")
    axes[1][0].set_xlabel("time [s]")
    axes[1][1].set_xlabel("time [s]")
    axes[1][0].set_xlim(0.0, w)
    axes[1][1].set_xlim(0.0, float(r.t[-1]))
    where = "red dotted lines" if drawn else "outside every panel's range"
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.0), ncol=len(handles), fontsize=8)
    fig.suptitle(f"contact forces on the object (limits +/-{f_max:g} N: {where})", fontsize=11)
    return fig


def fig_forces(r: Results, out: Path) -> Path:
    """``forces.png``; see :func:`forces_figure`."""
    return _save(forces_figure(r), out / "forces.png")


def mass_estimate_figure(r: Results) -> Figure:
    """The load-mass estimate against the true and the nominal mass, and its deviation in grams."""
    m = r[MASS_ESTIMATE]
    true, nominal = r.meta.get("true_mass_kg"), r.meta.get("nominal_mass_kg")
    ref = float(true) if true is not None else float(np.median(m))
    fig, (ax, ad) = _subplots(2, 1, (8.5, 5), (0.8, 0.15, 0.5, 0.35), (0.0, 0.2), sharex=True, height_ratios=[1.3, 1])
    ax.plot(r.t, m, lw=1.4, label="estimate", gid="estimate")
    if true is not None and nominal is not None and math.isclose(float(true), float(nominal)):
        ax.axhline(float(true), color="k", ls=":", lw=1.2, label=f"true (plant) = nominal = {float(true):g} kg")
    else:
        if true is not None:
            ax.axhline(float(true), color="k", ls=":", lw=1.2, label=f"true (plant) {float(true):g} kg")
        if nominal is not None:
            ax.axhline(float(nominal), color="tab:red", ls="--", lw=1.2, label=f"nominal {float(nominal):g} kg")
    refs = tuple(float(v) for v in (true, nominal) if v is not None)
    lo, hi = _limits(m, include=refs)
    half = max(0.5 * (hi - lo), 0.02 * abs(ref))  # at least +/-2 %: estimator noise is not blown up to full height
    mid = 0.5 * (lo + hi)
    ax.set_ylim(mid - half, mid + half)
    ax.set_ylabel("load mass [kg]")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title("load-mass estimate used by the force distribution", fontsize=11)
    dev = (m - ref) * 1e3
    ad.plot(r.t, dev, lw=1.0, color="tab:blue")
    ad.axhline(0.0, color="k", ls=":", lw=1)
    ad.set_ylim(*_limits(dev, include=(0.0,)))
    ad.set_ylabel("estimate - true [g]" if true is not None else "estimate - median [g]")
    ad.set_xlabel("time [s]")
    ad.set_xlim(0.0, float(r.t[-1]))
    for a in (ax, ad):
        a.grid(alpha=0.3)
        _plain_ticks(a)
    return fig


def fig_mass_estimate(r: Results, out: Path) -> Path:
    """``mass_estimate.png``; see :func:`mass_estimate_figure`."""
    return _save(mass_estimate_figure(r), out / "mass_estimate.png")

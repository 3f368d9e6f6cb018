"""The figure of a sweep, ``sweep.png``: each metric against the first parameter.

Rendered from the files of the output directory alone (``sweep.csv``,
``sweep.json``, ``scenario.toml``); matplotlib is imported when a figure is made.
"""

from __future__ import annotations

import io
import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from cosim.recorder import write_atomic
from cosim.sweep_table import DEFINITION, FIGURE, read_table

#: (metric, title, scale, kind). Kinds: "error"/"ratio" (reference line, log when spread), "force" (f_max line),
#: "drift" (log, against metrics.max_drift), "steps" (a time resolved only to the step), "mass" (true mass line),
#: "machine" (a figure of the computer, not of the physics).
_PANELS = [
    ("rms_error_cycle1_m", "RMS error, 1st cycle [mm]", 1e3, "error"),
    ("rms_error_cycle2_m", "RMS error, 2nd cycle [mm]", 1e3, "error"),
    ("cycle2_over_cycle1", "2nd cycle / 1st cycle", 1.0, "ratio"),
    ("max_abs_force_N", "max |F| [N]", 1.0, "force"),
    ("max_constraint_drift_m", "max constraint drift [m] (log)", 1.0, "drift"),
    ("reach_time_s", "reach time [s]", 1.0, "steps"),
    ("mass_estimate_final_kg", "final load-mass estimate [kg]", 1.0, "mass"),
    ("real_time_factor", "real-time factor (this machine's wall clock)", 1.0, "machine"),
]
#: The reference lines of the error and ratio panels: issue 4's acceptance (1 mm, 10 %).
_ERROR_LINE_MM, _RATIO_LINE = 1.0, 0.1


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _scenario_values(out: Path) -> dict[str, float]:
    """``f_max``, ``max_drift`` and ``step`` from the sweep's ``scenario.toml`` (those present)."""
    path = out / "scenario.toml"
    if not path.is_file():
        return {}
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError:
        return {}
    found = {}
    for name, (section, key) in {"f_max": ("force_distribution", "f_max"), "max_drift": ("metrics", "max_drift"),
                                 "step": ("simulation", "step")}.items():
        value = data.get(section, {}).get(key)
        if _is_number(value):
            found[name] = float(value)
    return found


def _log_ticks(ax: Any) -> None:
    """Label a log axis spanning under two decades at 1, 2, 5 x 10^k (else it may show one or two labels)."""
    import matplotlib.ticker as mticker

    lo, hi = ax.get_ylim()
    if lo > 0 and math.log10(hi / lo) < 2:
        ax.yaxis.set_major_locator(mticker.LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(mticker.FuncFormatter(lambda v, _pos: f"{v:g}"))
        ax.yaxis.set_minor_formatter(mticker.NullFormatter())


def _sweep_title(definition: dict[str, Any], keys: list[str], rows: list[dict[str, Any]]) -> str:
    scenario = str(definition.get("scenario") or "a scenario")
    n_ok = sum(r["status"] == "ok" for r in rows)
    return f"sweep of {scenario} over {', '.join(keys)}: {len(rows)} runs, {n_ok} ok"


def plot_sweep(out: str | Path) -> Path:
    """Render ``sweep.png`` from ``sweep.csv`` and ``sweep.json`` in ``out`` (see :func:`sweep_figure`).

    Parameters
    ----------
    out : str or Path
        A directory written by :func:`cosim.sweep.run_sweep`.

    Returns
    -------
    Path
        The figure.
    """
    import matplotlib.pyplot as plt

    fig = sweep_figure(out)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_atomic(Path(out) / FIGURE, buf.getvalue())
    return Path(out) / FIGURE


def sweep_figure(out: str | Path) -> Any:
    """The figure of ``sweep.png``, from ``sweep.csv`` and ``sweep.json`` in ``out``.

    Each metric against the first parameter; one line per combination of the
    other parameters (up to 8, else one scatter); failed and diverged points as
    marks on the axis. A 1 mm line on the error panels, 10 % on the cycle ratio,
    ``force_distribution.f_max`` on the force panel, the divergence limit
    ``metrics.max_drift`` on the (logarithmic) drift panel, the true mass beside
    the final load-mass estimate when the first key is ``object.m``. Error panels
    go logarithmic when the values and their reference line span more than a
    decade. The reach time is resolved to the step only (points, the step as
    error bars); the real-time factor is a figure of the machine (grey bars).

    Parameters
    ----------
    out : str or Path
        A directory written by :func:`cosim.sweep.run_sweep`.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.transforms import blended_transform_factory

    out = Path(out)
    definition = json.loads((out / DEFINITION).read_text())
    keys: list[str] = definition["keys"]
    units = definition.get("units", {})
    _, rows = read_table(out)
    first, others = keys[0], keys[1:]
    xs = [r[first] for r in rows]
    numeric = all(_is_number(x) for x in xs)
    categories = sorted({str(x) for x in xs}) if not numeric else []

    def xpos(v: Any) -> float:
        return float(v) if numeric else float(categories.index(str(v)))

    scn = _scenario_values(out)
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in others), []).append(r)
    as_lines = len(groups) <= 8 and definition.get("mode") == "grid"
    fig, axes = plt.subplots(2, 4, figsize=(17, 7), layout="constrained", sharex=True)
    all_x = [xpos(x) for x in xs]
    bar_width = 0.6 * (min(np.diff(sorted(set(all_x)))) if len(set(all_x)) > 1 else 1.0)
    for ax, (metric, title, scale, kind) in zip(axes.flat, _PANELS, strict=True):
        for combo, grp in (groups.items() if as_lines else [((), rows)]):
            ok = sorted((r for r in grp if r["status"] == "ok" and r.get(metric) is not None),
                        key=lambda r: xpos(r[first]))
            if not ok:
                continue
            x = [xpos(r[first]) for r in ok]
            y = [r[metric] * scale for r in ok]
            label = (", ".join(f"{k}={v}" for k, v in zip(others, combo, strict=True)) or None) if as_lines else None
            if kind == "machine":
                ax.bar(x, y, width=bar_width / max(1, len(groups) if as_lines else 1), color="0.6", label=label)
            elif kind == "steps":
                ax.errorbar(x, y, yerr=scn.get("step", 0.0), fmt="o", ms=4, capsize=3, label=label)
            elif kind == "drift":
                ax.plot(x, y, "o", ms=4, label=label)
            elif as_lines:
                ax.plot(x, y, "o-", ms=4, label=label)
            else:
                ax.plot(x, y, "o", ms=3, alpha=0.7)
        trans = blended_transform_factory(ax.transData, ax.transAxes)
        for status, color in (("diverged", "tab:orange"), ("failed", "tab:red")):
            bad = [xpos(r[first]) for r in rows if r["status"] == status]
            if bad:
                ax.plot(bad, [0.02] * len(bad), "x", color=color, transform=trans, ms=8, label=status)
        values = [r[metric] * scale for r in rows if r["status"] == "ok" and r.get(metric) is not None]
        if not values:
            note = ("no value: the runs are shorter than the cycle" if "cycle" in metric
                    else "no value: load estimation off" if kind == "mass" else "no value")
            ax.text(0.5, 0.5, note, ha="center", va="center", transform=ax.transAxes, fontsize=8, color="0.4")
            ax.set_yticks([])
        line = {"error": (_ERROR_LINE_MM, "1 mm"), "ratio": (_RATIO_LINE, "10 %")}.get(kind)
        if kind == "drift" and "max_drift" in scn:
            line = (scn["max_drift"], f"divergence limit {scn['max_drift']:g} m")
        if line:
            ax.axhline(line[0], color="k", ls="--", lw=1, label=line[1])
        if kind == "force" and "f_max" in scn:
            ax.axhline(scn["f_max"], color="k", ls="--", lw=1, label=f"f_max = {scn['f_max']:g} N")
        if kind == "mass" and values and first == "object.m" and numeric:
            lo, hi = min(xs), max(xs)
            ax.plot([lo, hi], [lo, hi], "k:", lw=1, label="true mass")
        spread = values + [line[0]] if line else values  # keep the reference line and the values readable
        if values and min(values) > 0 and (kind == "drift" or (kind in ("error", "ratio")
                                                                 and max(spread) > 10 * min(values))):
            ax.set_yscale("log")
            if kind == "drift":
                ax.set_ylim(min(values) / 10, 10 * max(spread))
            _log_ticks(ax)
        elif values and kind not in ("error", "ratio", "drift"):
            ax.ticklabel_format(axis="y", useOffset=False)
        if kind == "steps" and values and "step" in scn:
            ax.text(0.02, 0.97, f"resolved to the step h = {scn['step']:g} s (bars: +/- h)", transform=ax.transAxes,
                    va="top", fontsize=7, color="0.35")
        unit = units.get(first)
        ax.set_xlabel(f"{first} [{unit}]" if unit else first)
        ax.xaxis.set_tick_params(labelbottom=True)
        ax.set_title(title, fontsize=10, color="0.35" if kind == "machine" else "black")
        if not numeric:
            ax.set_xticks(range(len(categories)), categories)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.suptitle(_sweep_title(definition, keys, rows), fontsize=11)
    return fig

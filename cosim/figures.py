"""Figures of a run (PNG) and an animation (GIF), rendered from saved results.

Everything here reads what the recorder wrote (``results.csv``,
``summary.json``), so ``tentacle-cosim plot DIR`` renders the same figures
again without re-running.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import animation  # noqa: E402

from cosim.metrics import MASS_ESTIMATE  # noqa: E402
from cosim.recorder import read_results_csv  # noqa: E402


class Results:
    """A saved run: columns by name, plus the run's metadata from summary.json."""

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self.names, self.data = read_results_csv(self.directory)
        summary_path = self.directory / "summary.json"
        self.summary: dict[str, Any] = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        self.meta: dict[str, Any] = self.summary.get("meta", {})
        self.t = self.data[:, 0]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[:, 1 + self.names.index(name)]

    def has(self, name: str) -> bool:
        return name in self.names


def _save(fig: plt.Figure, path: Path) -> Path:
    from cosim.recorder import write_atomic

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    write_atomic(path, tmp.read_bytes())
    tmp.unlink()
    return path


def _element(meta: dict[str, Any]) -> tuple[int, int]:
    return int(meta.get("arm", 1)), int(meta.get("element", 5))


def fig_gain(r: Results, out: Path) -> Path:
    """Fig. 8: the scheduled gain k_i^j over time."""
    j, i = _element(r.meta)
    fig, ax = plt.subplots(figsize=(7, 3.2))
    ax.plot(r.t, r[f"controller.arm{j}.k[{i}]"], lw=1.2)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"$k_{i}^{j}$ [N m s/rad]")
    ax.set_title(f"Fig. 8 - DSMC gain $k_{i}^{j}$ (v1 = {r.meta.get('v1', '?')}, v2 = {r.meta.get('v2', '?')})")
    ax.grid(alpha=0.3)
    return _save(fig, out / "fig08_gain_k.png")


def fig_errors(r: Results, out: Path) -> Path:
    """Fig. 9: e_i^j and de_i^j over time."""
    j, i = _element(r.meta)
    fig, axes = plt.subplots(2, 1, figsize=(7, 4.8), sharex=True)
    axes[0].plot(r.t, r[f"controller.arm{j}.e[{i}]"] * 1e3, lw=1.0)
    axes[0].set_ylabel(f"$e_{i}^{j}$ [mrad]")
    axes[1].plot(r.t, r[f"controller.arm{j}.de[{i}]"] * 1e3, lw=1.0, color="tab:orange")
    axes[1].set_ylabel(rf"$\dot e_{i}^{j}$ [mrad/s]")
    axes[1].set_xlabel("time [s]")
    axes[0].set_title(f"Fig. 9 - position error and error rate of element {i}, arm {j}")
    for ax in axes:
        ax.grid(alpha=0.3)
    return _save(fig, out / "fig09_errors.png")


def fig_phase(r: Results, out: Path, label: str, filename: str, number: int) -> Path:
    """Figs. 10 and 11: the trajectory in the (e, de) plane with both switching lines."""
    j, i = _element(r.meta)
    e = r[f"controller.arm{j}.e[{i}]"] * 1e3
    de = r[f"controller.arm{j}.de[{i}]"] * 1e3
    sigma = float(r.meta.get("sigma", 1.0))
    p = float(r.meta.get("p", 1.03))
    fig, ax = plt.subplots(figsize=(5.6, 5))
    ax.plot(e, de, lw=0.9, label="trajectory")
    ax.plot(e[0], de[0], "o", color="tab:green", label="start")
    span = max(np.abs(e).max(), 1e-6)
    xs = np.linspace(-span, span, 3)
    ax.plot(xs, -sigma * xs, "k--", lw=1, label=rf"$s = \dot e + \sigma e = 0$ ($\sigma$={sigma:g})")
    ax.plot(xs, -p * xs, "r:", lw=1.3, label=rf"$s^* = \dot e + p e = 0$ (p={p:g})")
    ax.set_xlabel(f"$e_{i}^{j}$ [mrad]")
    ax.set_ylabel(rf"$\dot e_{i}^{j}$ [mrad/s]")
    ax.set_title(f"Fig. {number} - phase plane, {label}")
    ax.grid(alpha=0.3)
    lim = max(np.abs(de).max(), 1e-6) * 1.1
    ax.set_ylim(-lim, lim)
    ax.legend(fontsize=8, loc="best")
    return _save(fig, out / filename)


def fig_object_path(r: Results, out: Path) -> Path:
    """Fig. 12: desired and actual path of the object centre."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    ax = axes[0]
    ax.plot(r["trajectory.object.x_d"], r["trajectory.object.z_d"], "k--", lw=1, label="desired")
    ax.plot(r["plant.object.x"], r["plant.object.z"], lw=1, label="actual")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_title("Fig. 12 - object centre path")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    err = np.hypot(r["plant.object.x"] - r["trajectory.object.x_d"], r["plant.object.z"] - r["trajectory.object.z_d"])
    axes[1].semilogy(r.t, np.maximum(err, 1e-12) * 1e3)
    period = r.meta.get("period_s")
    if period:
        for c in range(1, int(r.t[-1] / period) + 1):
            axes[1].axvline(c * period, color="gray", lw=0.8, ls=":")
    axes[1].set_xlabel("time [s]")
    axes[1].set_ylabel("tracking error [mm]")
    axes[1].set_title("object centre error (dotted: cycle ends)")
    axes[1].grid(alpha=0.3, which="both")
    return _save(fig, out / "fig12_object_path.png")


def fig_forces(r: Results, out: Path) -> Path:
    """Contact forces (actual and distributed) against their limits."""
    n_arms = int(r.meta.get("n_arms", 2))
    f_max = float(r.meta.get("f_max", 50.0))
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for j in range(1, n_arms + 1):
        for ax, c in zip(axes, ("x", "z"), strict=True):
            line, = ax.plot(r.t, r[f"plant.arm{j}.F.{c}"], lw=1, label=f"arm {j} actual")
            if r.has(f"force.arm{j}.F_d.{c}"):
                ax.plot(r.t, r[f"force.arm{j}.F_d.{c}"], "--", lw=1, color=line.get_color(),
                        label=f"arm {j} distributed")
    drawn = False
    for ax, c in zip(axes, ("x", "z"), strict=True):
        ax.set_ylabel(f"$F_{c}$ [N]")
        ax.grid(alpha=0.3)
        if np.abs(ax.get_ylim()).max() > 0.5 * f_max:
            drawn = True
            for s in (-1, 1):
                ax.axhline(s * f_max, color="red", lw=1, ls=":")
        ax.legend(fontsize=7, ncol=2)
    where = "red dotted lines" if drawn else "far outside the plotted range"
    axes[0].set_title(f"contact forces on the object (limits +/-{f_max:g} N: {where})")
    axes[1].set_xlabel("time [s]")
    return _save(fig, out / "forces.png")


def fig_mass_estimate(r: Results, out: Path) -> Path:
    """The load-mass estimate against the true and the nominal mass."""
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.plot(r.t, r[MASS_ESTIMATE], lw=1.2, label="estimate")
    for key, style, label in (("true_mass_kg", "k:", "true (plant)"), ("nominal_mass_kg", "r--", "nominal")):
        if key in r.meta:
            ax.axhline(float(r.meta[key]), color=style[0], ls=style[1:], lw=1, label=f"{label} {r.meta[key]:g} kg")
    ax.set_xscale("symlog", linthresh=0.1)
    ax.set_xlim(0.0, float(r.t[-1]))
    ax.set_xlabel("time [s] (linear below 0.1 s)")
    ax.set_ylabel("load mass [kg]")
    ax.set_title("load-mass estimate used by the force distribution")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return _save(fig, out / "mass_estimate.png")


def _arm_points(r: Results, j: int, k: int) -> np.ndarray:
    n = int(r.meta.get("n_segments", 7))
    delta = float(r.meta.get("delta", 0.06))
    base = np.array(r.meta.get("bases", [[0.0, 0.0]] * 4)[j - 1])
    q = np.array([r[f"plant.arm{j}.q[{i}]"][k] for i in range(1, n + 1)])
    steps = delta * np.stack([np.cos(q), np.sin(q)], axis=1)
    return np.vstack([base, base + np.cumsum(steps, axis=0)])


def animate(r: Results, out: Path, frames: int = 80) -> Path:
    """GIF of the arms and the object."""
    n_arms = int(r.meta.get("n_arms", 2))
    length = float(r.meta.get("object_length", 0.2))
    idx = np.linspace(0, len(r.t) - 1, min(frames, len(r.t))).astype(int)
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    pts = [_arm_points(r, j, 0) for j in range(1, n_arms + 1)]
    allpts = np.vstack(pts + [np.c_[r["plant.object.x"], r["plant.object.z"]]])
    lo, hi = allpts.min(axis=0) - 0.08, allpts.max(axis=0) + 0.08
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.plot(r["trajectory.object.x_d"], r["trajectory.object.z_d"], "k:", lw=0.8)
    arms = [ax.plot([], [], "o-", ms=3, lw=2)[0] for _ in range(n_arms)]
    obj, = ax.plot([], [], "-", color="k", lw=5, solid_capstyle="butt")
    title = ax.set_title("")

    def draw(f: int):
        k = idx[f]
        for j, line in enumerate(arms, start=1):
            p = _arm_points(r, j, k)
            line.set_data(p[:, 0], p[:, 1])
        cx, cz, phi = r["plant.object.x"][k], r["plant.object.z"][k], r["plant.object.phi"][k]
        d = 0.5 * length * np.array([np.cos(phi), np.sin(phi)])
        obj.set_data([cx - d[0], cx + d[0]], [cz - d[1], cz + d[1]])
        title.set_text(f"t = {r.t[k]:.2f} s")
        return [*arms, obj, title]

    anim = animation.FuncAnimation(fig, draw, frames=len(idx), blit=False)
    path = out / "animation.gif"
    tmp = path.with_name(".animation.tmp.gif")
    anim.save(tmp, writer=animation.PillowWriter(fps=12))
    plt.close(fig)
    tmp.replace(path)
    return path


def render_all(directory: Path, with_animation: bool = True) -> list[Path]:
    """Render every figure of the run saved in ``directory`` into ``directory/figures``."""
    directory = Path(directory)
    main = Results(directory)
    out = directory / "figures"
    paths: list[Path] = []
    controller = main.meta.get("controller", "dsmc")
    if main.has(f"controller.arm{_element(main.meta)[0]}.k[{_element(main.meta)[1]}]"):
        paths.append(fig_gain(main, out))
    paths.append(fig_errors(main, out))
    baseline_dir = directory / "conventional"
    if controller == "conventional":
        paths.append(fig_phase(main, out, "conventional controller", "fig10_phase_conventional.png", 10))
    else:
        paths.append(fig_phase(main, out, "DSMC", "fig11_phase_dsmc.png", 11))
        if (baseline_dir / "results.csv").exists():
            base = Results(baseline_dir)
            base.meta = {**main.meta, **base.meta}
            paths.append(fig_phase(base, out, "conventional controller", "fig10_phase_conventional.png", 10))
    paths.append(fig_object_path(main, out))
    paths.append(fig_forces(main, out))
    if main.has(MASS_ESTIMATE):
        paths.append(fig_mass_estimate(main, out))
    if with_animation:
        paths.append(animate(main, directory))
    return paths

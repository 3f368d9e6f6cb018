"""Imported by the figure workers' fork server: one small figure drawn there, so that the workers start warm.

Matplotlib builds much of what a figure needs at its first use in a process:
the mathtext grammar, the font objects (text and mathtext), the tick and legend
machinery, the modules imported on demand (legend, offsetbox, mathtext, Pillow's
PNG and GIF plugins). The first figure of a fresh process cost 0.1-0.15 s of CPU
more than the same figure drawn again (measured). The workers are forked from a
server (:mod:`cosim.fork_context`, :data:`cosim.rendering.SERVER_PRELOAD`) that
imports this module: what it builds is done once there, while the command
simulates, and every worker inherits it.

It uses matplotlib, numpy and Pillow only (the server preloads third-party
modules, see :mod:`cosim.fork_context`), and draws the kinds of artists the
run's figures (:mod:`cosim.figures`) draw; nothing is written.
"""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.mathtext import MathTextParser  # noqa: E402
from PIL import Image  # noqa: E402


def draw_sample_figure() -> None:
    """Draw (in memory) a small figure with the artists of the run's figures, and encode it as PNG and GIF."""
    fig = Figure(figsize=(3.0, 2.0))
    FigureCanvasAgg(fig)
    ax, log_ax = fig.subplots(1, 2)
    t = np.linspace(0.0, 1.0, 50)
    ax.plot(t, np.sin(t), lw=1.0, label="line")
    ax.plot(t[:5], t[:5], "o-", ms=3, drawstyle="steps-post", label="markers")
    ax.plot(0.5, 0.5, "s", ms=9)
    ax.axhline(0.0, ls=":")
    ax.axvline(0.5, ls="--")
    ax.axvspan(0.0, 0.1, color="0.85", zorder=0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(r"$\dot e_{1}^{2}$ [mrad/s] $\sigma$")
    ax.set_title("title", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.text(0.99, 0.04, "note", transform=ax.transAxes, fontsize=8, ha="right",
            bbox={"fc": "white", "ec": "0.8", "pad": 2})
    ax.annotate("base", (0.5, 0.5), xytext=(0, -11), textcoords="offset points", ha="center", va="top", fontsize=8,
                bbox={"fc": "white", "ec": "none", "alpha": 0.8, "pad": 1})
    log_ax.plot(t + 1.0, 10.0 ** (6 * t - 3))
    log_ax.set_yscale("log")
    log_ax.grid(alpha=0.3, which="both")
    fig.legend(fontsize=7, loc="lower center", ncol=2)
    fig.suptitle("suptitle", fontsize=11)
    fig.set_dpi(110)
    fig.canvas.draw()
    rgb = np.ascontiguousarray(np.asarray(fig.canvas.buffer_rgba())[..., :3])
    Image.fromarray(rgb).save(io.BytesIO(), format="png", compress_level=3)
    Image.fromarray(rgb).quantize(colors=16, method=Image.Quantize.MEDIANCUT).save(io.BytesIO(), format="GIF")
    MathTextParser("path").parse(r"$s = \dot e + \sigma e$", 110)


draw_sample_figure()

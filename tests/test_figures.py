"""The figures of a run and of a sweep show what they claim (issue 15).

Short real runs (``simulation.stop`` below a second) and a synthetic sweep table; every check
reads the matplotlib figure itself: axis limits against the data, pixel positions, text bounding
boxes.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from figure_util import assert_labels_inside, assert_no_overlapping_labels  # noqa: E402

from cosim import animation, figures, rendering  # noqa: E402
from cosim.metrics import MASS_ESTIMATE  # noqa: E402


def _run(tmp_path_factory, scenario: str, stop: float, animation: bool, digits: int | None = None) -> Path:
    from cosim.run import run_scenario
    from cosim.scenario import load

    out = tmp_path_factory.mktemp(scenario.replace("-", "_"))
    output = {"animation": animation, **({"digits": digits} if digits else {})}
    scn = load(scenario, {"simulation": {"stop": stop}, "output": output})
    summary = run_scenario(scn, out, show_progress=False, figures=True)
    assert summary["completed"]
    return out


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory) -> Path:
    """The default scenario (object 3 cm off the path, reaching phase), 1 s, with its conventional baseline."""
    return _run(tmp_path_factory, "paper", 1.0, animation=False)


@pytest.fixture(scope="module")
def table3_run(tmp_path_factory) -> Path:
    """Starts on the path: the t = 0 error is round-off (kept by 17 digits), the t = 0 rate a spike."""
    return _run(tmp_path_factory, "paper-table3", 0.6, animation=False, digits=17)


@pytest.fixture(scope="module")
def estimated_run(tmp_path_factory) -> Path:
    return _run(tmp_path_factory, "paper-estimated", 0.4, animation=False)


def _results(directory: Path) -> tuple[figures.Results, figures.Results]:
    main = figures.Results(directory)
    base = figures.Results(directory / "conventional")
    base.meta = {**main.meta, **base.meta}
    return main, base


def test_the_overlap_check_catches_overlapping_labels():
    fig, axes = plt.subplots(1, 2, figsize=(2.5, 2))
    axes[1].set_ylabel("a long y label of the right panel")
    axes[0].set_xticks(np.linspace(0, 1, 12))
    with pytest.raises(AssertionError, match="overlapping labels"):
        assert_no_overlapping_labels(fig)
    plt.close(fig)


def _axes_by_title(fig: plt.Figure, start: str) -> plt.Axes:
    hits = [ax for ax in fig.axes if ax.get_title().startswith(start)]
    assert len(hits) == 1, [ax.get_title() for ax in fig.axes]
    return hits[0]


def _line(ax: plt.Axes, gid: str):
    hits = [ln for ln in ax.get_lines() if ln.get_gid() == gid]
    assert len(hits) == 1, f"no line {gid!r} in {ax.get_title()!r}"
    return hits[0]


# -- the run's figures ---------------------------------------------------------------------------


def test_every_figure_of_the_default_run_is_written(paper_run):
    names = {p.name for p in (paper_run / "figures").iterdir()}
    assert names == {"fig08_gain_k.png", "fig09_errors.png", "fig10_phase_conventional.png",
                     "fig11_phase_dsmc.png", "fig12_object_path.png", "forces.png"}
    gif = animation.animate(figures.Results(paper_run), paper_run, frames=4)
    assert gif.read_bytes()[:6] == b"GIF89a"
    for name in names:
        pixels = plt.imread(paper_run / "figures" / name)
        assert float(np.std(pixels[..., :3])) > 0.05, name
    # `tentacle-cosim plot` re-renders from the saved results alone
    assert len(rendering.render_all(paper_run, with_animation=False)) == 6


def test_a_saved_figure_is_what_savefig_draws_and_its_formulas_are_parsed_once(paper_run, tmp_path):
    import io

    from matplotlib.mathtext import MathTextParser
    from PIL import Image

    main, base = _results(paper_run)
    limits = figures.phase_limits(main, base)
    path = figures.fig_phase(main, tmp_path, "DSMC", "a.png", 11, limits)
    reference = io.BytesIO()
    figures.phase_figure(main, "DSMC", 11, limits).savefig(reference, dpi=figures.PNG_DPI)
    saved, drawn = Image.open(path), Image.open(reference)
    assert saved.info["dpi"] == pytest.approx(drawn.info["dpi"]) and saved.text == drawn.text
    assert np.array_equal(np.asarray(saved.convert("RGBA")), np.asarray(drawn.convert("RGBA")))
    # the same figure again (Fig. 10 has Fig. 11's labels): every formula comes from the process's parses
    misses = MathTextParser._parse_cached.cache_info().misses
    figures.fig_phase(main, tmp_path, "DSMC", "b.png", 11, limits)
    assert MathTextParser._parse_cached.cache_info().misses == misses
    assert Image.open(tmp_path / "b.png").tobytes() == saved.tobytes()


def test_no_figure_of_a_run_has_overlapping_or_clipped_labels(paper_run, estimated_run):
    main, base = _results(paper_run)
    limits = figures.phase_limits(main, base)
    est = figures.Results(estimated_run)
    for fig in (figures.gain_figure(main), figures.errors_figure(main),
                figures.phase_figure(main, "DSMC", 11, limits), figures.phase_figure(base, "conventional", 10, limits),
                figures.object_path_figure(main, base), figures.forces_figure(main),
                figures.mass_estimate_figure(est)):
        assert_no_overlapping_labels(fig)
        assert_labels_inside(fig)
        plt.close(fig)


def test_fig8_shows_the_v1_to_v2_transition_on_its_own_time_axis(paper_run):
    r = figures.Results(paper_run)
    switch = r.summary["gain_switch_time_s"]
    assert switch is not None and 0.0 < switch < 0.1  # the paper scenario's reaching phase at v1
    fig = figures.gain_figure(r)
    zoom = _axes_by_title(fig, "start-up")
    lo, hi = zoom.get_xlim()
    assert zoom.get_xlabel() == "time [ms]" and lo == 0.0 and hi <= 200.0
    # the switch is in the middle part of the zoom, not in its first pixels
    assert 0.05 * hi < switch * 1e3 < 0.8 * hi
    k = _line(zoom, "gain").get_ydata()
    assert k.min() == pytest.approx(r.meta["v1"]) and k.max() == pytest.approx(r.meta["v2"], rel=1e-3)
    plt.close(fig)


def test_fig9_gives_the_settled_error_its_own_scale(table3_run):
    r = figures.Results(table3_run)
    fig = figures.errors_figure(r)
    de = r["controller.arm1.de[5]"] * 1e3
    late_ax = [ax for ax in fig.axes if ax.get_title().startswith("t >=")][0]
    rate_ax = fig.axes[3]  # row 2, column 2: de after reaching
    t_s = late_ax.get_xlim()[0]
    assert t_s > r.t[0]
    late = de[r.t >= t_s]
    lo, hi = rate_ax.get_ylim()
    # limits from the data after the start-up (the t = 0 spike is left out): they hug it
    assert lo <= min(late.min(), 0.0) and hi >= max(late.max(), 0.0)
    assert hi - lo < 1.3 * (max(late.max(), 0.0) - min(late.min(), 0.0))
    assert abs(de[0]) > 10 * (hi - lo)  # the spike that set the scale before is far outside
    plt.close(fig)


def test_figs10_11_share_a_scale_and_separate_the_two_switching_lines(paper_run):
    main, base = _results(paper_run)
    limits = figures.phase_limits(main, base)
    f11 = figures.phase_figure(main, "DSMC", 11, limits)
    f10 = figures.phase_figure(base, "conventional controller", 10, limits)
    left11, left10 = f11.axes[0], f10.axes[0]
    assert left11.get_xlim() == left10.get_xlim() and left11.get_ylim() == left10.get_ylim()
    for fig, run in ((f11, main), (f10, base)):
        de = run["controller.arm1.de[5]"] * 1e3
        ax = fig.axes[0]
        # data-driven, not symmetric: the y-range is that of the two runs (plus 0), padded by 6 %
        lo, hi = ax.get_ylim()
        assert lo <= de.min() and hi >= de.max()
        zoom = _axes_by_title(fig, "zoom")
        fig.canvas.draw()
        gaps = []
        for x in zoom.get_xlim():
            y_sigma = np.interp(x, *_line(zoom, "sigma_line_zoom").get_data())
            y_p = np.interp(x, *_line(zoom, "p_line_zoom").get_data())
            pix = zoom.transData.transform([[x, y_sigma], [x, y_p]])
            gaps.append(abs(pix[0, 1] - pix[1, 1]))
        assert max(gaps) > 20.0, gaps  # pixels apart at the end of the zoom
        # and on the plane at the shared scale the two lines coincide within a few pixels: why the zoom exists
        y_s = np.interp(ax.get_xlim()[1], *_line(ax, "sigma_line").get_data())
        y_p = np.interp(ax.get_xlim()[1], *_line(ax, "p_line").get_data())
        pix = ax.transData.transform([[ax.get_xlim()[1], y_s], [ax.get_xlim()[1], y_p]])
        assert abs(pix[0, 1] - pix[1, 1]) < max(gaps)
        plt.close(fig)


def test_fig12_has_the_conventional_baseline_and_a_log_axis_without_the_t0_value(table3_run):
    main, base = _results(table3_run)
    fig = figures.object_path_figure(main, base)
    path_ax, err_ax = fig.axes[0], fig.axes[1]
    _line(path_ax, "path_conventional")
    conv = _line(err_ax, "error_conventional").get_ydata()
    assert np.allclose(conv, np.maximum(figures._object_error(base) * 1e3, 1e-300))
    err = figures._object_error(main) * 1e3
    assert 0 < err[0] < 1e-9  # on the path at t = 0: round-off
    lo, hi = err_ax.get_ylim()
    assert err_ax.get_yscale() == "log"
    later = np.concatenate([err[1:], conv[1:]])
    assert lo == pytest.approx(later[later > 0].min() / 2) and hi == pytest.approx(later.max() * 2)
    assert np.log10(hi / lo) < np.log10(hi / err[0]) - 4  # the t = 0 value would have added > 4 decades
    plt.close(fig)


def test_forces_scale_excludes_the_startup_and_the_legend_is_given_once(paper_run):
    r = figures.Results(paper_run)
    fig = figures.forces_figure(r)
    w = figures._startup(r)
    late = r.t > w
    assert len(fig.legends) == 1 and all(ax.get_legend() is None for ax in fig.axes)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert len(labels) == len(set(labels)) == 4
    for row, c in enumerate(("x", "z")):
        whole = fig.axes[2 * row + 1]
        lo, hi = whole.get_ylim()
        data = np.concatenate([r[f"plant.arm{j}.F.{c}"][late] for j in (1, 2)])
        assert lo <= data.min() and hi >= data.max() and hi - lo < 1.2 * np.ptp(data)
    peak = np.max(np.abs(r["plant.arm1.F.x"]))
    assert peak > fig.axes[1].get_ylim()[1]  # the start-up peak is off the whole-run scale...
    assert fig.axes[0].get_ylim()[1] >= peak  # ...and on the start-up panel's
    # arm 1 is drawn wide under a thin arm 2: equal F_z stay both visible
    widths = sorted(ln.get_linewidth() for ln in fig.axes[3].get_lines() if "actual" in str(ln.get_label()))
    assert widths[-1] > 2 * widths[0]
    plt.close(fig)


def test_mass_estimate_has_no_offset_axis_and_a_linear_time_axis(estimated_run):
    r = figures.Results(estimated_run)
    assert r.has(MASS_ESTIMATE)
    fig = figures.mass_estimate_figure(r)
    fig.canvas.draw()
    top, dev = fig.axes
    for ax in fig.axes:
        assert ax.get_xscale() == "linear"
        assert ax.yaxis.get_offset_text().get_text() == "" and ax.xaxis.get_offset_text().get_text() == ""
    true = r.meta["true_mass_kg"]
    lo, hi = top.get_ylim()
    assert hi - lo >= 0.04 * true - 1e-12  # noise of 1e-5 kg is not blown up to full height
    refs = [ln.get_label() for ln in top.get_lines() if ln.get_gid() != "estimate"]
    assert refs == [f"true (plant) = nominal = {true:g} kg"]  # one line, not two on top of each other
    assert dev.get_ylabel() == "estimate - true [g]"
    assert np.allclose(dev.get_lines()[0].get_ydata(), (r[MASS_ESTIMATE] - true) * 1e3)
    plt.close(fig)


def test_animation_labels_the_arms_marks_the_bases_and_crops(paper_run):
    r = figures.Results(paper_run)
    fig, _anim = animation.animation_figure(r, frames=10)
    ax = fig.axes[0]
    texts = {t.get_text() for t in ax.texts}
    assert {"arm 1 base", "arm 2 base"} <= texts
    for j, base in enumerate(r.meta["bases"], start=1):
        marker = _line(ax, f"base{j}")
        assert marker.get_xdata()[0] == base[0] and marker.get_ydata()[0] == base[1]
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert {"arm 1", "arm 2", "object"} <= set(labels)
    # the axes box has the data's aspect ratio: no white band left or right of the equal-aspect plot
    fig.canvas.draw()
    box = ax.get_window_extent()
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert box.height / box.width == pytest.approx((y1 - y0) / (x1 - x0), rel=0.02)
    # and the limits hug what moves (a 3 cm margin, plus room for the base labels)
    pts = np.vstack([animation._arm_points(r, j, k) for j in (1, 2) for k in range(0, r.t.size, 50)])
    assert x0 >= pts[:, 0].min() - 0.05 and x1 <= max(pts[:, 0].max(), r["trajectory.object.x_d"].max()) + 0.15
    plt.close(fig)


# -- the sweep's figure --------------------------------------------------------------------------


def test_sweep_figure_reads_at_a_glance(tmp_path):
    from cosim.sweep_figure import sweep_figure
    from cosim.sweep_table import DEFINITION, write_table

    keys = ["object.m"]
    (tmp_path / DEFINITION).write_text(json.dumps({"keys": keys, "mode": "grid", "units": {"object.m": "kg"},
                                                   "scenario": "built-in scenario 'paper'"}))
    (tmp_path / "scenario.toml").write_text("[simulation]\nstep = 0.001\n[metrics]\nmax_drift = 1e-6\n"
                                            "[force_distribution]\nf_max = 50.0\n")
    masses = [0.8, 1.0, 1.2, 1.4]
    rows = [{"run": n, "point": f"p{n}", "object.m": m, "status": "ok", "error": "", "worker": "",
             "rms_error_cycle1_m": 7.4e-3 - 1e-4 * n, "rms_error_cycle2_m": 5e-5 * (n + 1),
             "cycle2_over_cycle1": 0.04 * (n + 1), "max_abs_force_N": 13 + 1.5 * n,
             "max_constraint_drift_m": 6.96e-13 - 1e-15 * n, "reach_time_s": 0.003, "real_time_factor": 20.0 - n}
            for n, m in enumerate(masses)]
    write_table(tmp_path, keys, rows)
    fig = sweep_figure(tmp_path)
    fig.canvas.draw()
    assert fig._suptitle.get_text() == "sweep of built-in scenario 'paper' over object.m: 4 runs, 4 ok"
    drift = _axes_by_title(fig, "max constraint drift")
    assert drift.get_yscale() == "log"
    assert drift.get_ylim()[1] > 1e-6  # the divergence limit is on the plot: 7e-13 reads as negligible
    for ax in fig.axes:
        assert ax.yaxis.get_offset_text().get_text() == "", ax.get_title()
    reach = _axes_by_title(fig, "reach time")
    assert not any(len(ln.get_xdata()) > 1 and ln.get_linestyle() not in ("None", "", " ")
                   for ln in reach.get_lines() if ln.get_gid() is None and "step" not in str(ln.get_label())), \
        "reach time joined by lines like a trend"
    assert any("resolved to the step" in t.get_text() for t in reach.texts)
    machine = _axes_by_title(fig, "real-time factor")
    assert "machine" in machine.get_title() and len(machine.patches) == 4
    for title in ("RMS error, 1st cycle", "RMS error, 2nd cycle"):
        ax = _axes_by_title(fig, title)
        visible = [t for t in ax.get_yticklabels() if t.get_text()
                   and ax.get_ylim()[0] <= t.get_position()[1] <= ax.get_ylim()[1]]
        assert len(visible) >= 3, (title, [t.get_text() for t in visible])
    assert _axes_by_title(fig, "RMS error, 2nd cycle").get_yscale() == "log"  # 0.05..0.2 mm and the 1 mm line
    assert_no_overlapping_labels(fig)
    plt.close(fig)


def test_gif_palette_lookup_is_the_nearest_entry_for_packed_pixels():
    rng = np.random.default_rng(7)
    palette = rng.integers(0, 256, size=(40, 3)).astype(np.uint8)
    rgba = rng.integers(0, 256, size=(30, 50, 4)).astype(np.uint8)
    rgba[:5] = rgba[5:10]  # colours met twice: the second time from the table
    packed = animation._packed(rgba)
    assert packed.shape == (30, 50)
    np.testing.assert_array_equal(animation._unpacked(packed), rgba[..., :3])
    lookup = animation._PaletteLookup(palette)
    got = lookup(packed.ravel())
    pixels = rgba[..., :3].reshape(-1, 3).astype(np.int64)
    dist = ((pixels[:, None, :] - palette[None, :, :].astype(np.int64)) ** 2).sum(axis=2)
    # a tie may go to either entry: the chosen one is at the least distance
    np.testing.assert_array_equal(dist[np.arange(len(got)), got], dist.min(axis=1))
    np.testing.assert_array_equal(lookup(packed.ravel()), got)  # the second call reads the table


def test_gif_frames_decode_to_the_frames_written(tmp_path):
    """write_gif keeps of each frame what changed: decoded (each over the one before), every frame is whole."""
    import io

    from PIL import Image, ImageSequence

    rng = np.random.default_rng(7)
    palette = rng.integers(0, 256, size=(20, 3)).astype(np.uint8)
    frames = [rng.integers(0, 20, size=(24, 32)).astype(np.uint8)]
    for k in range(6):
        frame = frames[-1].copy()
        frame[k:k + 5, 2 * k:2 * k + 7] = rng.integers(0, 20, size=(5, 7))  # a patch moves
        frames.append(frame)
    frames.append(frames[-1].copy())  # a frame like the one before
    frames.append(np.zeros_like(frames[0]))  # every pixel changes
    path = animation.write_gif(tmp_path / "a.gif", palette, frames, fps=10)
    decoded = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(Image.open(io.BytesIO(path.read_bytes())))]

    def distinct(images):  # a GIF may hold a frame equal to the one before as a longer duration of it
        return [f for k, f in enumerate(images) if k == 0 or not np.array_equal(f, images[k - 1])]

    expected = distinct([palette[f] for f in frames])
    got = distinct(decoded)
    assert len(got) == len(expected) == len(frames) - 1
    for g, e in zip(got, expected, strict=True):
        np.testing.assert_array_equal(g, e)
    assert not list(tmp_path.glob(".*"))


@pytest.mark.parametrize("processes", [1, 2])
def test_figures_from_the_workers_are_the_files_drawn_here(paper_run, tmp_path, processes):
    """The CLI's way (the main run's figures begun early, the rest after the baseline) writes the same bytes."""
    import shutil

    here, there = tmp_path / "here", tmp_path / "there"
    for d in (here, there):
        shutil.copytree(paper_run, d, ignore=shutil.ignore_patterns("figures"))
    drawn_here = rendering.render_all(here, with_animation=False)
    worker = rendering.FigureWorker(processes)
    try:
        from cosim.recorder import read_results_csv

        tables = {there: read_results_csv(there)}
        early = rendering.start_ready(there, worker, False, tables)
        assert set(early) == {"gain", "errors", "forces"}  # the main run alone is saved: its own figures
        tables[there / "conventional"] = read_results_csv(there / "conventional")
        later = rendering.start_ready(there, worker, False, tables, early)
        assert set(later) == {"phase_dsmc", "phase_conventional", "object_path"}  # the baseline too: the rest
        drawn_there = rendering.render_all(there, with_animation=False, tables=tables, worker=worker,
                                           early={**early, **later})
    finally:
        worker.close()
    assert [p.name for p in drawn_there] == [p.name for p in drawn_here]
    for a, b in zip(drawn_here, drawn_there, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name
    assert not [p for p in there.rglob(".*")]  # no temporaries left


def test_each_batch_of_figures_starts_with_the_longest(paper_run):
    """Animation, Fig. 12, forces first: the last figure to end on either worker is a short one."""
    from cosim.recorder import read_results_csv

    class Recorder:
        def __init__(self) -> None:
            self.batches: list[list[str]] = []

        def submit(self, directory, names, tables):
            self.batches.append(list(names))
            return [None] * len(names)

    worker = Recorder()
    tables = {paper_run: read_results_csv(paper_run)}
    early = rendering.start_ready(paper_run, worker, True, tables)
    tables[paper_run / "conventional"] = read_results_csv(paper_run / "conventional")
    rendering.start_ready(paper_run, worker, True, tables, early)
    assert worker.batches == [["animation", "forces", "gain", "errors"],
                              ["object_path", "phase_dsmc", "phase_conventional"]]


def test_a_worker_ended_at_once_then_closed_again_returns(paper_run, tmp_path):
    """An interruption ends the worker at once; the caller's later close() must not wait for its futures."""
    import shutil
    import threading

    there = tmp_path / "there"
    shutil.copytree(paper_run, there, ignore=shutil.ignore_patterns("figures"))
    worker = rendering.FigureWorker(1)
    rendering.start_ready(there, worker, True, {})
    worker.close(wait=False)
    closing = threading.Thread(target=worker.close, daemon=True)
    closing.start()
    closing.join(30.0)
    assert not closing.is_alive(), "the second close() waits for futures that never complete"


def test_figure_workers_are_forked_before_the_first_figure_is_asked_for():
    """Forked as soon as their server has imported matplotlib and drawn its figure, not at the first job."""
    worker = rendering.FigureWorker(2)
    if worker._server is None:
        pytest.skip("no fork server on this platform")
    try:
        assert worker._started.wait(60)
        assert len(worker._pool._processes) == 2
        assert "matplotlib.pyplot" not in rendering.SERVER_PRELOAD  # (the warm-up: test_figure_server_warm_up.py)
    finally:
        worker.close()
    assert not worker._dispatcher.is_alive()


def test_a_worker_closed_while_its_server_imports_ends_at_once_and_refuses_figures(paper_run):
    """Closed before its processes exist (an early error of the command), it neither waits for the server's
    imports nor starts a server again; a figure asked for then fails at once."""
    import time

    worker = rendering.FigureWorker(2)
    started = time.monotonic()
    worker.close(wait=False)
    assert time.monotonic() - started < 5.0
    assert not worker._dispatcher.is_alive()
    if worker._server is not None:
        assert worker._server.server_pid is None
    assert all(not p.is_alive() for p in (worker._pool._processes or {}).values())
    with pytest.raises(RuntimeError, match="cannot render forces: it is closed"):
        worker.submit(paper_run, ["forces"], {})


def test_a_broken_pool_fails_the_figure_asked_for_and_refuses_the_next(paper_run):
    """A pool that breaks (a worker process died) is the error of the figure in hand: its future does not wait."""
    from concurrent.futures.process import BrokenProcessPool

    worker = rendering.FigureWorker(1)
    try:
        assert worker._started.wait(60)
        real_submit = worker._pool.submit

        def broken(fn, *args, **kwargs):
            if fn is rendering._render_shared:
                raise BrokenProcessPool("a worker process died")
            return real_submit(fn, *args, **kwargs)

        worker._pool.submit = broken
        (future,) = worker.submit(paper_run, ["forces"], {})
        with pytest.raises(BrokenProcessPool, match="a worker process died"):
            future.result(timeout=30)
        with pytest.raises(RuntimeError, match="cannot render gain: a worker process died"):
            worker.submit(paper_run, ["gain"], {})
    finally:
        worker.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")
def test_figure_workers_end_when_their_parent_is_killed(tmp_path):
    """A CLI killed outright (SIGKILL) leaves no worker drawing into a run directory that is then removed.

    Neither an idle worker nor one busy with a figure (here a long sleep), nor their fork server.
    """
    import os
    import signal
    import subprocess
    import time

    script = tmp_path / "parent.py"
    script.write_text("import sys, time\n"
                      "from concurrent.futures import wait\n"
                      "from cosim.rendering import FigureWorker\n"
                      "if __name__ == '__main__':\n"
                      "    w = FigureWorker(2)\n"
                      "    wait([w._pool.submit(time.sleep, 0.5) for _ in range(2)])  # both processes started\n"
                      "    w._pool.submit(time.sleep, 60)  # one of them busy\n"
                      "    pids = [p.pid for p in w._pool._processes.values()] + [w._server.server_pid]\n"
                      "    print(' '.join(str(p) for p in pids), flush=True)\n"
                      "    time.sleep(60)\n")
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True,
                              cwd=Path(__file__).resolve().parents[1])
    pids = [int(p) for p in parent.stdout.readline().split()]
    assert len(pids) == 3
    time.sleep(0.5)  # the busy worker is in its sleep
    parent.send_signal(signal.SIGKILL)
    parent.wait(10)
    parent.stdout.close()
    end = time.monotonic() + 10

    def alive(pid: int) -> bool:
        try:
            os.kill(pid, 0)
            status = Path(f"/proc/{pid}/status").read_text()
        except (ProcessLookupError, FileNotFoundError):  # also reaped between the two calls
            return False
        return status.find("State:\tZ") < 0  # a zombie is ended

    while any(alive(p) for p in pids) and time.monotonic() < end:
        time.sleep(0.1)
    assert not [p for p in pids if alive(p)], "a figure worker or its server outlived its killed parent"


def test_the_cli_starts_the_figure_workers_first_only_for_a_run_with_figures():
    """cli._early_figure_worker: a guess from argv (the parser decides); every other command starts none."""
    from cosim import cli

    for argv in ([], ["plot", "out"], ["run", "--no-figures"], ["run", "--help"], ["run", "a.SSP"],
                 ["sweep", "run"], ["scenarios"]):
        assert cli._early_figure_worker(argv) is None, argv
    worker = cli._early_figure_worker(["run", "--out", "somewhere", "--quiet"])
    try:
        assert worker is None or isinstance(worker, rendering.FigureWorker)  # None on a one-core machine
    finally:
        if worker is not None:
            worker.close(wait=False)

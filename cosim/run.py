"""Run a scenario: its assembled loop (:mod:`cosim.assembly`) run, recorded, summarized and saved.

Data path: scenario -> plant FMU (built, cached) -> master <-> blocks
(trajectory, force distribution, controller) -> recorder -> figures.
"""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cosim.assembly import (
    FORCE,
    PLANT,
    Assembly,
    BlockConfigs,
    assemble,
    block_configs,
    check_plant_parameters,
    check_record_size,
    plant_fmu_path,
    plant_parameters,
)
from cosim.interrupt import Interrupted, StopRequest
from cosim.master import Master, RunResult
from cosim.metrics import MetricSpec, summarize
from cosim.native_loop import NativeCheck
from cosim.progress import PhaseTimer, Progress, shown_path, status_logger
from cosim.recorder import write_atomic, write_json, write_results_csv
from cosim.scenario import Scenario, ScenarioError

if TYPE_CHECKING:
    from cosim.rendering import FigureWorker

_log = status_logger(__name__)


def divergence_check(master: Master, max_drift: float) -> Callable[[int, np.ndarray], str | None]:
    names = master.signal_names()
    drift_col = 1 + names.index(f"{PLANT}.constraint.residual")
    status_col = 1 + names.index(f"{FORCE}.force.status")

    zeros = np.zeros(1 + len(names))

    def check(k: int, row: np.ndarray) -> str | None:
        # 0 * x is 0 for every finite x and NaN for inf or NaN: one dot product checks the whole row
        if not row.dot(zeros) == 0.0:
            bad = [names[i - 1] for i in np.flatnonzero(~np.isfinite(row)) if i > 0]
            return f"non-finite values in {', '.join(bad[:4])}"
        if row[drift_col] > max_drift:
            return f"constraint drift {row[drift_col]:.3g} m exceeds metrics.max_drift = {max_drift:g} m"
        if row[status_col] != 0.0:
            label = {1.0: "infeasible", 2.0: "failed"}.get(row[status_col], "failed")
            return f"force distribution {label}: the demanded object motion cannot be met within the limits"
        return None

    # Its C part for the native loop: the rows it flags are a superset of those this check stops at.
    check.native = NativeCheck(finite=True, upper=((drift_col, max_drift),), nonzero=(status_col,))
    return check


def run_assembly(asm: Assembly, scn: Scenario, label: str, show_progress: bool = True,
                 stop: StopRequest | None = None) -> RunResult:
    """Run ``asm`` to its stop time; a signal recorded by ``stop`` ends it within a few communication steps.

    At the next one in the master's Python loop, at the end of the chunk (within
    :data:`cosim.native_loop.CHUNK_STEPS`) in its loop in C.
    """
    check_record_size(asm)
    progress = Progress(label, show_progress)
    diverged = divergence_check(asm.master, float(scn.data["metrics"]["max_drift"]))
    check = diverged
    if stop is not None:
        def check(k: int, row: np.ndarray) -> str | None:
            return stop.check() or diverged(k, row)

        check.native = diverged.native  # a stop request is seen at the end of a chunk in the native loop

    # No progress callback when nothing is shown: the loop in C then returns to Python only every chunk.
    result = asm.master.run(asm.stop, progress=progress if progress.enabled else None, check=check)
    if stop is None or stop.signame is None:
        progress.done(result.message)
    else:
        progress.end_line()
    return result


def save_run(out: Path, result: RunResult, meta: dict[str, Any], scn: Scenario, metrics: MetricSpec,
             extra: dict[str, Any] | None = None, timer: PhaseTimer | None = None,
             tables: dict[Path, tuple[list[str], np.ndarray]] | None = None,
             on_summary: Callable[[], None] | None = None) -> dict[str, Any]:
    """Write summary.json, results.csv, results.units.json and scenario.toml into ``out``.

    The metrics are computed from every communication step; ``results.csv`` (and
    the figures drawn from it) holds the rows at ``output.interval``. ``timer``
    gets the phases ``metrics`` and ``csv``; ``tables`` (when given) gets the rows of
    ``results.csv`` under ``out``, for :func:`cosim.rendering.render_all`.
    ``on_summary`` is called once summary.json and ``tables`` hold the run, before
    the CSV is written (the CLI starts drawing the run's figures there).
    """
    timer = timer or PhaseTimer()
    out.mkdir(parents=True, exist_ok=True)
    out_cfg = scn.data["output"]
    rows = output_rows(result.data[:, 0], float(scn.data["simulation"]["step"]), float(out_cfg["interval"]),
                       float(out_cfg["every_step_until"]))
    with timer.phase("metrics"):
        summary: dict[str, Any] = summarize(result.names, result.data, metrics) if len(result.data) > 1 else {}
    simulated = float(result.data[-1, 0] - result.data[0, 0]) if len(result.data) > 1 else 0.0
    summary.update({
        "completed": result.completed,
        "interrupted": False,
        "message": result.message,
        "wall_time_s": result.wall_time_s,
        "simulated_time_s": simulated,
        "real_time_factor": simulated / result.wall_time_s if result.wall_time_s > 0 else None,
        "steps": result.steps,
        "results_rows": int(len(rows)),  # rows of results.csv (output.interval); the metrics use every step
    })
    if extra:
        summary.update(extra)
    summary["meta"] = meta
    write_json(out / "summary.json", summary)
    if tables is not None:
        tables[out] = (list(result.names), result.data[rows])
    if on_summary is not None:
        on_summary()
    with timer.phase("csv"):
        _log.info("writing %s (%d rows x %d columns) ...", shown_path(out / "results.csv"), len(rows),
                  len(result.names) + 1)
        write_results_csv(out, result.names, result.units, result.data[rows], digits=int(out_cfg["digits"]))
        write_atomic(out / "scenario.toml", f"# scenario as run (from {scn.source})\n" + scn.to_toml())
    return summary


def output_rows(t: np.ndarray, step: float, interval: float, every_step_until: float) -> np.ndarray:
    """Indices of the recorded rows (times ``t``) written to ``results.csv``.

    Every row up to ``every_step_until`` (s; the start-up, where the reaching phase
    happens), then every ``interval / step``-th row, and the last one. ``interval = 0``
    keeps every row; ``interval`` is a whole number of steps (:func:`check_output_interval`).
    """
    n_rows = len(t)
    stride = 1 if interval == 0 else max(1, round(interval / step))
    keep = np.zeros(n_rows, dtype=bool)
    keep[::stride] = True
    if n_rows:
        keep |= t <= t[0] + every_step_until + 1e-9 * step
        keep[-1] = True
    return np.flatnonzero(keep)


def check_output_interval(scn: Scenario) -> None:
    """``output.interval`` is 0 or a whole number of communication steps."""
    step, interval = float(scn.data["simulation"]["step"]), float(scn.data["output"]["interval"])
    if interval and abs(interval / step - round(interval / step)) > 1e-9 * max(1.0, interval / step):
        raise ScenarioError(f"output.interval: expected 0 or a multiple of simulation.step = {step:g} s, "
                            f"got {interval:g} s")


def metric_spec(meta: dict[str, Any], scn: Scenario) -> MetricSpec:
    m = scn.data["metrics"]
    return MetricSpec(period_s=meta["period_s"], n_arms=meta["n_arms"], arm=m["arm"], element=m["element"],
                      scale_e=meta["G_e"], scale_de=meta["G_de"], reach_radius=float(m["reach_radius"]),
                      v1=meta["v1"], v2=meta["v2"], n_segments=meta["n_segments"], delta=meta["delta"],
                      bases=tuple(tuple(b) for b in meta["bases"]))


def run_scenario(scn: Scenario, out: Path, controller: str | None = None, show_progress: bool = True,
                 figures: bool = True, stop: StopRequest | None = None,
                 figure_worker: bool | FigureWorker = False) -> dict[str, Any]:
    """Run a scenario (and its conventional baseline when asked) and write everything into ``out``.

    The run is written into a temporary directory beside ``out`` and renamed into
    place when complete (see :mod:`cosim.outdir` for the policy towards an
    existing ``out``). With ``stop`` (installed by the caller), SIGINT/SIGTERM
    ends the simulation within a few communication steps and what was recorded is
    saved with ``"interrupted": true``; a finished DSMC run is kept when the
    baseline is interrupted. Interrupted before the first step, nothing is
    written and :class:`~cosim.interrupt.Interrupted` is raised.

    ``figure_worker=True`` renders the figures in two worker processes
    (:class:`cosim.rendering.FigureWorker`, whose fork server is started before the
    build so that its imports overlap the simulations; the main run's own figures are
    drawn while the baseline runs). Each worker imports the caller's ``__main__``
    again (as with ``spawn``): the CLI asks for them; a script that does should
    guard its entry point with ``if __name__ == "__main__":``. A
    :class:`~cosim.rendering.FigureWorker` given as ``figure_worker`` (started
    earlier by the caller) is used instead, and closed here like one started here.
    """
    stop = stop or StopRequest()  # not installed: never records a signal
    kind = controller or scn.data["controller"]["type"]
    timer = PhaseTimer()
    tables: dict[Path, tuple[list[str], np.ndarray]] = {}  # the rows of results.csv, for the figures
    worker = None if isinstance(figure_worker, bool) else figure_worker  # the caller's
    if worker is not None and not figures:
        worker.close(wait=False)
        worker = None
    elif figures and figure_worker is True:
        from cosim.rendering import FigureWorker

        worker = FigureWorker.start(processes=2)  # their imports overlap the build and the simulations
    try:
        summary = _run_scenario(scn, out, kind, show_progress, figures, stop, timer, tables, worker)
    except BaseException:
        if worker is not None:
            worker.close(wait=False)
        raise
    if worker is not None:
        worker.close()
    return summary


def _run_scenario(scn: Scenario, out: Path, kind: str, show_progress: bool, figures: bool, stop: StopRequest,
                  timer: PhaseTimer, tables: dict[Path, tuple[list[str], np.ndarray]],
                  worker: Any) -> dict[str, Any]:
    from cosim.outdir import RunDirectory

    # On an error the worker is ended first: it writes nothing into the directory RunDirectory then removes.
    with RunDirectory(Path(out)) as target, _ended_on_error(worker):
        work = target.path
        try:
            with stop.immediate(), timer.phase("build"):
                verify_build_cache()
                fmu = plant_fmu_path(scn)
                configs = block_configs(scn)
                check_plant_parameters(plant_parameters(scn, configs), fmu, scn)
                check_output_interval(scn)
                asm = assemble(scn, kind, fmu, configs)
                check_record_size(asm)
        except Interrupted as exc:
            raise Interrupted(exc.signame, f"interrupted before the simulation started; nothing was written "
                                           f"to {out}") from None
        spec = metric_spec(asm.meta, scn)
        label = kind if kind in ("dsmc", "conventional") else "user"  # reach_time_user_s for a user's controller
        name = kind.rpartition(":")[2]  # a user's controller by its class name
        with timer.phase("simulation"):
            result = run_assembly(asm, scn, f"{name} run", show_progress, stop)
        has_data = len(result.data) > 1
        baseline_follows = kind != "conventional" and scn.data["controller"]["compare_conventional"]
        animation = bool(scn.data["output"]["animation"])
        started: dict[str, Any] = {}  # figures the worker draws while this process goes on (name: future)

        def start_figures() -> None:  # once a run is saved: its figures are drawn meanwhile
            if figures and has_data and worker is not None and stop.signame is None and baseline_follows:
                from cosim.rendering import start_ready

                started.update(start_ready(work, worker, animation, tables, started))

        # Saved at once: a finished run is kept whatever happens to the baseline.
        summary = save_run(work, result, asm.meta, scn, spec, timer=timer, tables=tables, on_summary=start_figures)
        summary[f"reach_time_{label}_s"] = summary.get("reach_time_s")
        del result, asm
        what = None  # what a signal cut short, if anything
        if stop.signame is not None:
            what = (f"the {name} run stopped at t = {summary['simulated_time_s']:.3f} s" if not summary["completed"]
                    else f"the {name} run is complete, nothing after it was done")
        elif baseline_follows:
            summary.update(_run_baseline(scn, fmu, configs, spec, work, show_progress, stop, timer, tables,
                                         start_figures))
            baseline = summary["conventional"]
            if baseline is None:
                what = f"the {name} run is complete, the conventional baseline did not start"
            elif baseline["interrupted"]:
                what = (f"the {name} run is complete, the conventional baseline stopped at "
                        f"t = {baseline['simulated_time_s']:.3f} s")
        figures_done = False
        if figures and has_data and what is None:
            from cosim.rendering import render_all

            try:
                with stop.immediate():
                    render_all(work, with_animation=animation, tables=tables, timer=timer, worker=worker,
                               early=started)
                figures_done = True
            except Interrupted:
                _discard_figures(work, worker)
                what = f"the runs are complete, the figures were not rendered ('tentacle-cosim plot {out}' does)"
        elif started:  # not rendered after all: what the worker drew meanwhile goes
            _discard_figures(work, worker)
        summary["interrupted"] = what is not None
        if what is not None:
            summary["interrupted_by"] = stop.signame
            summary["interruption"] = what
        summary["figures"] = figures_done
        summary["timings_s"] = dict(timer.seconds)  # where this command's time went, by phase (wall s)
        write_json(work / "summary.json", summary)
        target.commit()
    return summary


@contextlib.contextmanager
def _ended_on_error(worker: Any) -> Iterator[None]:
    """End ``worker`` at once when the block raises (it may be drawing into a directory about to go)."""
    try:
        yield
    except BaseException:
        if worker is not None:
            worker.close(wait=False)
        raise


def _discard_figures(work: Path, worker: Any) -> None:
    """Remove the figures and the animation from ``work``, after ending ``worker`` (it may be drawing them)."""
    from cosim.outdir import remove_temporaries

    if worker is not None:
        worker.close(wait=False)
    shutil.rmtree(work / "figures", ignore_errors=True)
    (work / "animation.gif").unlink(missing_ok=True)
    remove_temporaries(work)


def _run_baseline(scn: Scenario, fmu: Path, configs: BlockConfigs, spec: MetricSpec, work: Path,
                  show_progress: bool, stop: StopRequest, timer: PhaseTimer,
                  tables: dict[Path, tuple[list[str], np.ndarray]],
                  on_summary: Callable[[], None] | None = None) -> dict[str, Any]:
    """Run and save the conventional baseline into ``work/conventional``; the keys it adds to the summary.

    ``on_summary`` is called as :func:`save_run` calls it, unless the baseline was interrupted.
    """
    try:
        with stop.immediate(), timer.phase("build"):
            base_asm = assemble(scn, "conventional", fmu, configs)
    except Interrupted:
        return {"reach_time_conventional_s": None, "conventional": None}
    with timer.phase("simulation"):
        base_res = run_assembly(base_asm, scn, "conventional run", show_progress, stop)
    interrupted = stop.signame is not None
    baseline = save_run(work / "conventional", base_res, base_asm.meta, scn, spec,
                        extra={"interrupted": interrupted}, timer=timer, tables=tables,
                        on_summary=None if interrupted else on_summary)
    return {"reach_time_conventional_s": baseline.get("reach_time_s"),
            "conventional": {k: v for k, v in baseline.items() if k != "meta"}}


def verify_build_cache() -> None:
    """Check the build cache before it is used: writable, and every compiled entry intact."""
    from fmu_plant.cache import check_writable, verify_entries

    check_writable()
    verify_entries("functions")

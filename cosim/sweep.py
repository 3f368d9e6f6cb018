"""Robustness sweeps over uncertain parameters, run on Dask.

``tentacle-cosim sweep`` runs the closed-loop scenario once per point of a
parameter grid (or of a Monte Carlo sample) and tabulates the metrics of each
run. Dask is the engine: by default an embedded local cluster of one worker
per core, or an existing cluster given by its scheduler address.

Points
------
``--grid KEY=START:STOP:COUNT``
    ``COUNT`` values from ``START`` to ``STOP`` inclusive (``numpy.linspace``);
    integers when ``START`` and ``STOP`` are integers and every value is one.
``--grid KEY=V1,V2,...``
    The listed values, read as TOML values (numbers, ``true``/``false``,
    strings; a bare word is a string).

Several ``--grid`` options give the Cartesian product (the first key varies
slowest). With ``--samples N [--seed S]`` the sweep is a Monte Carlo sample of
``N`` points instead: every key is drawn independently, a range ``LO:HI`` (no
count) uniformly from ``[LO, HI]``, a list uniformly among its values.

A key is a scenario key (``section.key``: ``simulation.stop``,
``controller.gains.v2``, ``force_distribution.mu``, ``plant.parameters.NAME``)
or the name of an FMU parameter of the plant (``object.m``, ``arm1.c[3]``),
which stands for ``plant.parameters.NAME``. Every point is validated before
anything runs or is written: its scenario is built by
:func:`cosim.scenario.load`, FMU parameter names and their ranges are checked
against the plant's model description, and the configurations of the blocks
are built. An error names the ``--grid`` key.

Execution
---------
The plant FMU is built (or taken from the build cache) once, in the client;
its bytes are submitted once to the cluster as a task of their own, so a worker
fetches them once and a lost copy is recomputed from the scheduler's record.
Each worker writes them to one temporary file per content hash and points
``plant.fmu`` at it: workers never build an FMU, and the tunable parameters
change per run without a rebuild. The controller blocks' generated C is taken
from the build cache (``$TENTACLE_COSIM_CACHE`` ...); the client assembles the
first point once before the workers start, so a local cluster finds the cache
warm. Each run executes the scenario's ``controller.type`` only
(``controller.compare_conventional`` is ignored: sweep ``controller.type`` to
compare).

The local cluster's workers (``--local-workers``) are threads of the sweep's
own process when the first point's loop runs in C (``auto``, the default):
that loop releases the GIL, so the threads run their points in parallel. They
are run by Dask's local threaded scheduler (:mod:`cosim.sweep_cluster`): no
process is started and Dask's ``distributed`` is not imported, so the start-up
is assembling the first point's loop in the client (one thread takes that loop
over) and in each other thread (0.2-0.3 s on 2 cores on a loaded host, measured,
against 0.6-0.8 s with ``distributed``'s in-process cluster and 0.7-1.2 s with
processes). What a thread must not share with another is taken one at a
time (:mod:`cosim.sweep_worker`), and the generated solvers keep their memory
per thread (:func:`controllers.compiled.thread_local_statics`). Otherwise, or
with ``--local-workers processes``, the workers are processes forked from a
server process that has imported the toolchain (:mod:`cosim.worker_server`;
``tentacle-cosim sweep --local-workers processes`` starts it before planning,
so its imports overlap the plan), not spawned as new interpreters that each
import it again; where the platform has no fork server, they are spawned. A
process isolates its runs: a run that crashes takes only its worker down.

A run ends as ``ok`` (completed), ``diverged`` (started and stopped early: the
divergence check of ``tentacle-cosim run`` or a plant error during the run) or
``failed`` (could not be built or started, or its worker was lost more often
than the scheduler allows). A point's own error is returned as data and never
stops the others; environmental errors of a worker (``OSError``,
``MemoryError``) are raised so that Dask retries the run (``--retries``) before
it is recorded as failed. A worker that dies mid-run loses its run; the
scheduler reschedules it on the other workers.

Outputs (``--out DIR``)
-----------------------
``sweep.csv``
    One row per point: ``run`` (index in the sweep), ``point`` (content hash of
    the scenario and the point's values), the parameters (named as given), the
    metrics of ``summary.json``, ``status``, ``error`` and ``worker``
    (host:pid). Same conventions as ``results.csv``: quoted names, strings
    quoted, ``.`` decimal separator, SI units, an empty field for a missing
    value. Rewritten atomically after every finished run.
``sweep.units.json``
    The unit of every column (``null``: unknown or not a quantity).
``sweep.json``
    The sweep definition, the scenario hash, the plant FMU(s), the counts.
``scenario.toml``
    The base scenario (with ``--set``) as run.
``sweep.png``
    Each metric against the first parameter (1 mm line on the error panels).
``runs/POINT/`` (``--keep-runs``)
    ``results.csv``, ``summary.json``, ``scenario.toml`` of every run, as
    written by ``tentacle-cosim run`` (figures off).

Re-running with the same ``--out`` skips the points already finished (``ok`` or
``diverged``, matched by scenario hash and parameter values) and runs the rest
(new and ``failed`` points); finished rows of points no longer in the grid are
kept after the others. The scenario hash covers the base scenario with
``--set`` except what a sweep ignores (``controller.compare_conventional``,
``[output]``). A directory holding a sweep of another scenario or over other
keys is refused; a changed plant FMU (a new toolchain) is warned about.

Workers of an existing cluster need tentacle-cosim installed (checked when the
sweep connects) and a C compiler only if their build cache lacks the
controllers' generated C (compiled once per machine, then reused).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cosim import sweep_worker
from cosim.progress import status_logger
from cosim.recorder import write_atomic, write_json
from cosim.scenario import Scenario
from cosim.sweep_cluster import CONNECT_TIMEOUT_S, LOCAL_WORKERS, open_cluster, worker_environment
from cosim.sweep_figure import plot_sweep
from cosim.sweep_plan import MAX_POINTS, Point, SweepError, SweepPlan, plan_sweep
from cosim.sweep_table import (
    DEFINITION,
    FIGURE,
    METRICS,
    RUNS,
    STATUSES,
    TABLE,
    UNITS,
    columns,
    read_table,
    write_table,
)
from cosim.sweep_worker import point_task

_log = status_logger(__name__)

FINISHED = ("ok", "diverged")


# -- the client side ------------------------------------------------------------------------


@dataclass
class SweepReport:
    """How a sweep went: its rows (all points of the sweep) and what this call ran."""

    rows: list[dict[str, Any]]
    ran: int
    skipped: int
    wall_time_s: float
    cluster: str
    counts: dict[str, int]
    out: Path
    startup_s: float = 0.0  # from the start of the call until the cluster was ready
    shutdown_s: float = 0.0  # closing the cluster (its worker processes) after the last run


def _previous(out: Path, plan: SweepPlan) -> dict[str, dict[str, Any]]:
    """Rows of an earlier run of this sweep in ``out``, by point; refuse another sweep's directory."""
    definition = out / DEFINITION
    if definition.is_file():
        try:
            old = json.loads(definition.read_text())
        except json.JSONDecodeError as exc:
            raise SweepError(f"--out {out}: {DEFINITION} is not valid JSON ({exc}); use another --out") from exc
        if old.get("scenario_hash") != plan.scenario_hash or old.get("keys") != plan.keys:
            raise SweepError(f"--out {out}: holds a sweep of another scenario or other keys "
                             f"(keys {old.get('keys')}, scenario hash {old.get('scenario_hash')}); "
                             "use another --out")
        if set(old.get("plants", {})) != set(plan.plants):
            print(f"tentacle-cosim sweep: warning: the plant FMU differs from the one of the finished rows in "
                  f"{out} (the toolchain changed?); they are kept; use another --out to recompute them",
                  file=sys.stderr)
    header, rows = read_table(out)
    if header and header != columns(plan.keys):
        raise SweepError(f"--out {out}: {TABLE} has other columns than this sweep; use another --out")
    return {r["point"]: r for r in rows}


def _warm_up(plan: SweepPlan, point: Point) -> tuple[Scenario, Path, Any]:
    """Assemble ``point`` in the client: the controllers' C is then in the build cache for local workers.

    The loop is built on the copy of the FMU a worker of this machine uses
    (:func:`cosim.sweep_worker.local_scenario`), so a worker thread can take it over
    (:func:`cosim.sweep_worker.offer_loop`). Returns that scenario, that copy and the
    assembly, None when the point cannot be assembled (it fails on its worker too, and
    is recorded there).
    """
    from cosim.assembly import assemble

    scn, path = sweep_worker.local_scenario(point_task(plan, point), plan.plants[point.plant].data)
    try:
        return scn, path, assemble(scn, fmu_path=path)
    except (ValueError, TypeError, RuntimeError):
        return scn, path, None


def _save_kept(out: Path, row: dict[str, Any], scn: Scenario) -> None:
    from cosim.run import metric_spec, save_run

    result, meta = row.pop("_result", None), row.pop("_meta", None)
    if result is None:
        return
    save_run(out / RUNS / row["point"], result, meta, scn, metric_spec(meta, scn),
             extra={"sweep": {"run": row["run"], "status": row["status"]}})


def run_sweep(plan: SweepPlan, out: str | Path, scheduler: str | None = None, workers: int | None = None,
              retries: int = 2, keep_runs: bool = False, show_progress: bool = True, figure: bool = True,
              on_result: Callable[[dict[str, Any]], None] | None = None,
              connect_timeout: float = CONNECT_TIMEOUT_S, local_workers: str = "auto") -> SweepReport:
    """Run the points of ``plan`` not finished yet in ``out`` and write the results there.

    Parameters
    ----------
    plan : SweepPlan
        From :func:`cosim.sweep_plan.plan_sweep`.
    out : str or Path
        Output directory (``sweep.csv``, ``sweep.json``, ``sweep.png``, ...).
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``); default:
        an embedded local cluster.
    workers : int, optional
        Local cluster: number of worker processes (default: the CPU count,
        at most one per point to run). Existing scheduler: wait for this many
        workers before submitting.
    retries : int
        Dask retries of a run whose worker raised an environmental error.
    keep_runs : bool
        Also write every run's results into ``out/runs/POINT/``.
    show_progress : bool
        Progress bar on stderr.
    figure : bool
        Render ``sweep.png``.
    on_result : callable, optional
        Called with each new row (in the client) after it is written.
    connect_timeout : float
        Seconds to wait for the scheduler (and for ``workers`` workers).
    local_workers : {"auto", "threads", "processes"}
        Local cluster: workers as threads of this process (the master's loop in
        C releases the GIL; no process to start), as processes (a
        crash or a leak stays in its worker, which the nanny restarts; the
        Python loop of a block without a native step runs in parallel), or
        ``"auto"``: threads when the first point's loop runs in C.

    Returns
    -------
    SweepReport
    """
    from cosim.progress import Progress

    out = Path(out)
    previous = _previous(out, plan)
    current = {p.point for p in plan.points}
    rows: dict[str, dict[str, Any]] = {}
    pending: list[Point] = []
    for p in plan.points:
        old = previous.get(p.point)
        if old is not None:  # a failed row stays on record until its rerun replaces it
            rows[p.point] = {**old, **p.values, "run": p.run}
        if old is None or old.get("status") not in FINISHED:
            pending.append(p)
    # Rows of this scenario and keys for points outside this sweep (e.g. a smaller grid) are kept.
    extra = [r for pid, r in previous.items() if pid not in current]
    for i, r in enumerate(extra):
        rows[r["point"]] = {**r, "run": len(plan.points) + i}

    if local_workers not in LOCAL_WORKERS:
        raise SweepError(f"local_workers: expected one of {', '.join(LOCAL_WORKERS)}, got {local_workers!r}")
    started = time.perf_counter()
    startup = shutdown = 0.0
    label = "none: every point finished before"
    cluster = None
    if pending:  # the cluster first: a scheduler that cannot be reached writes nothing
        first = pending[0]
        kind = local_workers
        if scheduler:
            _log.info("sweep: connecting to %s (timeout %g s) ...", scheduler, connect_timeout)
            kind = "remote"
        else:  # the build cache warm for the local workers, and whether the loop runs in C, before they start
            scn, path, asm = _warm_up(plan, first)
            if kind == "auto":
                kind = "threads" if asm is not None and asm.master.python_loop_reason() is None else "processes"
            if asm is not None and kind == "threads":  # one of the threads runs it
                sweep_worker.offer_loop(scn, path, asm)
            elif asm is not None:
                asm.master.plant.close()
            del asm
        n_local = min(workers or os.cpu_count() or 1, len(pending)) if not scheduler else workers
        cluster = open_cluster(scheduler, n_local, connect_timeout, kind)
        label = cluster.label
        try:
            # Every worker assembles the loop of the first point now (imports, IK start, compiled C loaded,
            # FMU instantiated): part of the start-up; points that differ in plant parameters only reuse it.
            cluster.prime(point_task(plan, first), plan.plants[first.plant].data)
        except BaseException:
            cluster.close()
            raise
        startup = time.perf_counter() - started

    definition = plan.definition()
    progress = Progress("sweep", show_progress)
    try:
        out.mkdir(parents=True, exist_ok=True)
        write_atomic(out / "scenario.toml", f"# base scenario of the sweep (from {plan.base.source})\n"
                     + plan.base.to_toml())
        write_json(out / UNITS, {"run": None, "point": None, **plan.units, **METRICS,
                                 "status": None, "error": None, "worker": None})
        write_json(out / DEFINITION, {**definition, "status": "running", "cluster": label})
        write_table(out, plan.keys, list(rows.values()))
        if cluster is not None:
            _log.info("sweep: %d of %d points to run on %s", len(pending), len(plan.points), label)
            try:
                _execute(cluster, plan, pending, rows, out, retries, keep_runs, progress, on_result)
            except KeyboardInterrupt:
                write_table(out, plan.keys, list(rows.values()))
                write_json(out / DEFINITION, {**definition, "status": "interrupted", "cluster": label})
                raise
    finally:
        if cluster is not None:
            closing = time.perf_counter()
            cluster.close()
            shutdown = time.perf_counter() - closing
    wall = time.perf_counter() - started
    all_rows = sorted(rows.values(), key=lambda r: r["run"])
    sweep_rows = [rows[p.point] for p in plan.points if p.point in rows]
    counts = {s: sum(r.get("status") == s for r in sweep_rows) for s in STATUSES}
    progress.done(f"{len(pending)} run, {len(plan.points) - len(pending)} finished before; "
                  + ", ".join(f"{v} {k}" for k, v in counts.items()) + f" in {wall:.1f} s")
    write_json(out / DEFINITION, {**definition, "status": "complete", "cluster": label, "ran": len(pending),
                                  "skipped": len(plan.points) - len(pending), "counts": counts,
                                  "wall_time_s": wall, "startup_s": startup, "shutdown_s": shutdown})
    if figure:
        plot_sweep(out)
    return SweepReport(all_rows, len(pending), len(plan.points) - len(pending), wall, label, counts, out,
                       startup, shutdown)


def _execute(cluster: Any, plan: SweepPlan, pending: Sequence[Point], rows: dict[str, dict[str, Any]], out: Path,
             retries: int, keep_runs: bool, progress: Any,
             on_result: Callable[[dict[str, Any]], None] | None) -> None:
    """Run the pending points on ``cluster`` and record each row as it comes (``rows`` is updated in place)."""
    by_point = {p.point: p for p in plan.points}
    done, last_write = 0, 0.0

    def record(p: Point, row: dict[str, Any]) -> None:
        nonlocal done, last_write
        if keep_runs:
            _save_kept(out, row, by_point[p.point].scenario)
        rows[p.point] = row
        done += 1
        now = time.perf_counter()
        # Every row as it comes; a big table at most once a second (and at the end).
        if len(rows) < 2000 or now - last_write >= 1.0 or done == len(pending):
            write_table(out, plan.keys, list(rows.values()))
            last_write = now
        progress.label = f"sweep {done}/{len(pending)}"
        progress(done / len(pending))
        if on_result is not None:
            on_result(row)

    progress(0.0)
    cluster.run(plan, pending, keep_runs, retries, record)


# -- the command -----------------------------------------------------------------------------


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _cmd_sweep(args: argparse.Namespace) -> int:
    if args.scheduler is not None and not args.scheduler.strip():
        raise SweepError("--scheduler: expected an address like tcp://host:8786")
    from cosim.run import verify_build_cache

    if args.scheduler is None and args.local_workers == "processes":
        # the local workers' fork server imports the toolchain while the plan is made
        from cosim import worker_server

        worker_server.start(worker_environment())
    verify_build_cache()  # writable, no corrupt entry: before the plan builds the FMU
    plan = plan_sweep(args.scenario, args.grid or [], args.set or [], args.samples, args.seed,
                      max_points=args.max_points)
    try:
        report = run_sweep(plan, args.out, scheduler=args.scheduler, workers=args.workers, retries=args.retries,
                           keep_runs=args.keep_runs, show_progress=not args.quiet, figure=not args.no_figure,
                           connect_timeout=args.connect_timeout, local_workers=args.local_workers)
    except KeyboardInterrupt:
        print(f"tentacle-cosim sweep: interrupted; finished runs are in {args.out}/{TABLE}", file=sys.stderr)
        return 130
    keys = plan.keys
    shown = [p.point for p in plan.points]
    by_point = {r["point"]: r for r in report.rows}
    head = ["run", *keys, "rms_error_cycle2_m", "max_abs_force_N", "status"]
    lines = [head] + [[_fmt(by_point[pid].get(c)) for c in head] for pid in shown[:50] if pid in by_point]
    widths = [max(len(line[i]) for line in lines) for i in range(len(head))]
    for line in lines:
        print("  ".join(s.rjust(w) for s, w in zip(line, widths, strict=True)))
    if len(shown) > 50:
        print(f"... {len(shown) - 50} more rows in {TABLE}")
    counts = ", ".join(f"{v} {k}" for k, v in report.counts.items())
    print(f"{len(shown)} points: {counts} ({report.ran} run now, {report.skipped} finished before, "
          f"{report.wall_time_s:.1f} s on {report.cluster})")
    print(f"results in {report.out}/ ({TABLE}, {DEFINITION}" + ("" if args.no_figure else f", {FIGURE}") + ")")
    for pid in shown:
        r = by_point.get(pid, {})
        if r.get("status") != "ok":
            print(f"run {r.get('run')} {r.get('status')}: {r.get('error')}", file=sys.stderr)
    return 0 if report.counts["ok"] == len(shown) else 1


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``sweep`` command to the ``tentacle-cosim`` sub-parsers ``sub``."""
    from cosim.cli import int_option, positive_float_option

    s = sub.add_parser(
        "sweep", allow_abbrev=False, formatter_class=argparse.RawDescriptionHelpFormatter,
        help="run a scenario over a parameter grid or Monte Carlo sample, on Dask",
        description="Run the closed-loop scenario for every point of a parameter grid (or a Monte Carlo\n"
                    "sample) on an embedded local Dask cluster, or on an existing one (--scheduler).\n"
                    "Re-running with the same --out skips the finished runs.",
        epilog="examples:\n"
               "  tentacle-cosim sweep --grid object.m=0.8:1.4:13 --out sweep-mass\n"
               "  tentacle-cosim sweep --grid object.m=0.8,1.4 --grid controller.gains.v2=5,10 --out grid\n"
               "  tentacle-cosim sweep --grid object.m=0.8:1.4 --grid force_distribution.mu=0.8:1.2 \\\n"
               "                       --samples 100 --seed 1 --scheduler tcp://host:8786 --out mc\n"
               "exit status: 0 every run ok, 1 some run failed or diverged, 2 a bad option (or the scheduler\n"
               "cannot be reached), 130 interrupted (SIGINT/SIGTERM: finished runs are kept; run the same\n"
               "command again to resume).")
    s.add_argument("scenario", nargs="?", help="built-in scenario name or TOML file (default: paper)")
    s.add_argument("--grid", action="append", metavar="KEY=SPEC", required=True,
                   help="KEY=START:STOP:COUNT (inclusive) or KEY=V1,V2,...; several give the product; "
                        "with --samples a range is KEY=LO:HI. KEY: a scenario key (section.key) or an "
                        "FMU parameter (object.m, arm1.c[3])")
    s.add_argument("--samples", type=int_option("--samples", 1), metavar="N",
                   help="Monte Carlo: N points drawn uniformly (ranges LO:HI, or among the listed values)")
    s.add_argument("--seed", type=int, metavar="S", help="Monte Carlo seed (default 0)")
    s.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://host:8786 "
                   "(default: an embedded local cluster)")
    s.add_argument("--connect-timeout", type=positive_float_option("--connect-timeout"), default=CONNECT_TIMEOUT_S,
                   metavar="SECONDS",
                   help=f"with --scheduler: seconds to wait for the scheduler and the workers (default "
                        f"{CONNECT_TIMEOUT_S:g})")
    s.add_argument("--max-points", type=int_option("--max-points", 1), default=MAX_POINTS, metavar="N",
                   help=f"refuse a sweep of more than N points (default {MAX_POINTS})")
    s.add_argument("--workers", type=int_option("--workers", 1), metavar="N",
                   help="local cluster: workers (default: the CPU count); with --scheduler: wait "
                        "for N workers")
    s.add_argument("--local-workers", choices=LOCAL_WORKERS, default="auto",
                   help="local cluster: workers as threads of this process (the loop in C runs them in "
                        "parallel; no process to start) or as processes (a crashing run takes only its "
                        "worker down; blocks without a native step run in parallel); auto (default): threads "
                        "when the first point's loop runs in C")
    s.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario value for every point, e.g. --set simulation.stop=5 (repeatable)")
    s.add_argument("--out", required=True, help="output directory; re-running with it skips finished runs")
    s.add_argument("--keep-runs", action="store_true", help="also write each run's results into OUT/runs/POINT/")
    s.add_argument("--retries", type=int_option("--retries", 0), default=2,
                   help="Dask retries of a run whose worker hit an environmental error (default 2)")
    s.add_argument("--no-figure", action="store_true", help="skip sweep.png")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bar or status lines")
    s.set_defaults(func=_cmd_sweep)

"""Speed-up of the local Dask sweep against running the same points one after another.

Runs the paper's mass sweep (``object.m`` over 0.8..1.4 kg, full horizon, DSMC
only) twice, in one invocation:

1. sequentially, in this process: the points one after another through the
   code a sweep worker runs (``run_point``: one assembled loop, built before the
   timing as the workers build theirs in the sweep's start-up, kept and reset
   from point to point, run, summarize);
2. with ``tentacle-cosim sweep``, the command a user runs, in a new process
   each time: an embedded local Dask cluster of ``--workers`` workers (default
   2; ``--local-workers``: threads of that process by default, where the loop
   runs in C, or processes forked from a server that imports the toolchain,
   :mod:`cosim.worker_server`), into a temporary directory, without the figure.

It prints both wall times (the sweep's from its ``sweep.json``: from the start
of the sweep, after its plan, to its end) and the speed-up end to end, without
the cluster's start-up (importing Dask's ``distributed``, starting the workers and
assembling the loop in them), and without start-up and shutdown (closing the
workers after the last run); the whole command's wall time (interpreter start, imports, plan,
sweep, table); and the throughput the machine offers to that many concurrent
processes right now (a shared machine offers less than its CPU count), for a
pure-Python loop (``available``) and for sweep points run by plain processes
without Dask (``ceiling``: what the cores give this workload); and the speed-up of
the same points on that many plain threads of this process, from ready loops,
without Dask or any start-up (``threads``: what any scheduler of the local worker
threads can reach at best, the sweep's own switch interval set). It checks that
both sides give the same metrics. The FMU and the controllers' C come from the
build cache (warmed before timing), so neither side compiles.

It also prints the median wall time of one run (the simulation alone) on
each side: a loop slower inside a worker than in this process shows there.

    python benchmarks/bench_sweep.py [--points 8] [--workers 2] [--local-workers auto] [--stop SECONDS]
                                     [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time


def _burn(n: int = 6_000_000) -> float:
    started = time.perf_counter()
    s = 0
    for i in range(n):
        s += i
    return time.perf_counter() - started


def effective_cores(n: int) -> float:
    """CPU throughput of ``n`` concurrent processes relative to one: what a sweep can gain at best here.

    Below ``n`` when the machine is shared (other load, CPU quotas, hyper-threads).
    """
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(n) as pool:
        list(pool.map(_burn, [1000] * n))  # start the processes
        one = pool.submit(_burn).result()
        started = time.perf_counter()
        list(pool.map(_burn, [6_000_000] * n))
        together = time.perf_counter() - started
    return n * one / together


def _points_in_process(task: dict, data: bytes, n: int) -> float:
    """Seconds per point of ``n`` runs of ``task`` from a ready loop, in this process (a pool worker)."""
    from cosim.sweep_worker import prime_worker, run_point

    prime_worker(task, data)
    run_point(task, data)  # the first run after the build
    started = time.perf_counter()
    for _ in range(n):
        run_point(task, data)
    return (time.perf_counter() - started) / n


def workload_ceiling(plan, n: int, runs: int = 2) -> float:
    """Throughput of ``n`` plain processes running sweep points at once against one: the best a sweep gets here.

    The same code as a sweep worker, without Dask; below ``effective_cores`` when the
    points compete for what the cores share (caches, memory bandwidth, a host's
    hyper-threads).
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from cosim.sweep_worker import point_task

    first = plan.points[0]
    args = (point_task(plan, first), plan.plants[first.plant].data, runs)
    with ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn")) as pool:
        list(pool.map(int, range(n)))  # start the processes
        alone = pool.submit(_points_in_process, *args).result()
        together = max(f.result() for f in [pool.submit(_points_in_process, *args) for _ in range(n)])
    return n * alone / together


def sequential(plan) -> tuple[float, list[dict]]:
    """Run the points of ``plan`` one after another in this process, as one worker runs them.

    The same code as a sweep worker (:func:`cosim.sweep_worker.run_point`, which keeps one
    assembled loop and resets it from point to point). The loop is assembled first,
    untimed, as each worker assembles it during the sweep's start-up
    (:func:`cosim.sweep_worker.prime_worker`): both sides are timed from a ready loop.
    """
    from cosim.sweep_worker import point_task, prime_worker, release_worker_loop, run_point

    release_worker_loop()
    first = plan.points[0]
    prime_worker(point_task(plan, first), plan.plants[first.plant].data)
    rows = []
    started = time.perf_counter()
    for p in plan.points:
        row = run_point(point_task(plan, p), plan.plants[p.plant].data)
        if row["status"] != "ok":
            raise RuntimeError(f"run {p.run} did not complete: {row['error']}")
        rows.append(row)
    return time.perf_counter() - started, rows


def plain_threads(plan, workers: int) -> float:
    """Wall seconds of the points of ``plan`` on ``workers`` plain threads of this process, each from a ready loop.

    The code of a sweep's worker threads (:func:`cosim.sweep_worker.run_point`, each thread
    keeping its loop) without Dask and without the start-up: every thread assembles its loop
    and runs one point before the timing. The interpreter's switch interval is the one a local
    sweep sets while its points run.
    """
    import sys
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from cosim.sweep_cluster import SWITCH_INTERVAL_S
    from cosim.sweep_worker import point_task, prime_worker, run_point

    tasks = [(point_task(plan, p), plan.plants[p.plant].data) for p in plan.points]
    barrier = threading.Barrier(workers)

    def prime(_: int) -> None:
        barrier.wait()  # one on each thread
        prime_worker(*tasks[0])
        run_point(*tasks[0])

    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(prime, range(workers)))
        previous = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        try:
            started = time.perf_counter()
            rows = list(pool.map(lambda task: run_point(*task), tasks))
            wall = time.perf_counter() - started
        finally:
            sys.setswitchinterval(previous)
    if any(row["status"] != "ok" for row in rows):
        raise RuntimeError("plain threads: a run did not complete")
    return wall


def cli_sweep(grid: str, sets: list[str], workers: int, local_workers: str) -> tuple[float, dict, list[dict]]:
    """Run ``tentacle-cosim sweep`` in a new process: (its wall seconds, its sweep.json, its rows)."""
    import json
    import subprocess
    import sys

    from cosim.sweep_table import DEFINITION, read_table

    with tempfile.TemporaryDirectory() as tmp:
        command = [sys.executable, "-c", "import sys; from cosim.cli import main; sys.exit(main())", "sweep",
                   "--grid", grid, *[f"--set={s}" for s in sets], "--workers", str(workers),
                   "--local-workers", local_workers, "--out", tmp, "--no-figure", "--quiet"]
        started = time.perf_counter()
        proc = subprocess.run(command, capture_output=True, text=True, check=False, env=_command_env())
        wall = time.perf_counter() - started
        if proc.returncode != 0:
            raise RuntimeError(f"tentacle-cosim sweep exited {proc.returncode}: {proc.stderr.strip()[-2000:]}")
        with open(os.path.join(tmp, DEFINITION)) as f:
            definition = json.load(f)
        return wall, definition, read_table(tmp)[1]


#: The sweep commands' bytecode cache: a user's command finds the toolchain's bytecode cached (__pycache__);
#: with PYTHONDONTWRITEBYTECODE set (containers, some CI images) each would compile its modules again.
_PYCACHE = tempfile.TemporaryDirectory(prefix="bench-sweep-pycache-")


def _command_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = _PYCACHE.name
    return env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=8, help="points of the mass grid (default 8)")
    ap.add_argument("--workers", type=int, default=2, help="workers of the local cluster (default 2)")
    ap.add_argument("--local-workers", choices=("auto", "threads", "processes"), default="auto",
                    help="the sweep's --local-workers (default auto)")
    ap.add_argument("--stop", type=float, default=None, help="simulated time per run (default: the paper's)")
    ap.add_argument("--repeats", type=int, default=3, help="pairs of measurements (default 3; the median is kept)")
    args = ap.parse_args()

    from cosim.assembly import assemble
    from cosim.sweep_plan import plan_sweep
    from cosim.sweep_table import METRICS

    sets = ["controller.compare_conventional=false"] + ([f"simulation.stop={args.stop}"] if args.stop else [])
    grid = f"object.m=0.8:1.4:{args.points}"
    plan = plan_sweep(None, [grid], sets)
    first = plan.points[0]
    assemble(first.scenario, fmu_path=plan.plants[first.plant].path).master.plant.close()  # warm the build cache
    stop = float(first.scenario.data["simulation"]["stop"])
    print(f"mass sweep: {len(plan.points)} points of {stop:.3f} s simulated (1 ms steps), DSMC only; "
          f"{os.cpu_count()} CPUs on this machine, load average {os.getloadavg()[0]:.2f}")
    print(f"  {'':>3} {'available':>9} {'ceiling':>7} {'threads':>7} {'sequential':>10} {'sweep':>6} {'start-up':>8} "
          f"{'runs':>5} "
          f"{'shutdown':>8} {'speed-up':>8} {'w/o s-u':>7} {'w/o both':>8} {'command':>7} {'one run':>7} "
          f"{'(worker)':>8}")
    cli_sweep(grid, sets, args.workers, args.local_workers)  # untimed: fills the commands' bytecode cache
    results = []
    ideal = min(args.workers, os.cpu_count() or 1)
    timing = {"wall_time_s", "real_time_factor"}
    for r in range(args.repeats):
        before = effective_cores(args.workers)
        ceiling = workload_ceiling(plan, args.workers)
        seq_wall, seq_rows = sequential(plan)
        threads = seq_wall / plain_threads(plan, args.workers)
        command_wall, sweep, rows = cli_sweep(grid, sets, args.workers, args.local_workers)
        if sweep["counts"]["ok"] != len(plan.points):
            raise RuntimeError(f"sweep: expected every run ok, got {sweep['counts']}")
        cores = min(before, effective_cores(args.workers))
        wall, startup, shutdown = sweep["wall_time_s"], sweep["startup_s"], sweep["shutdown_s"]
        compute = wall - startup - shutdown
        x = {"e2e": seq_wall / wall, "no_startup": seq_wall / (wall - startup), "no_both": seq_wall / compute,
             "cores": cores, "quiet": cores >= 0.85 * ideal, "ceiling": ceiling, "threads": threads,
             "startup": startup,
             "seq_run": statistics.median(row["wall_time_s"] for row in seq_rows),
             "sweep_run": statistics.median(row["wall_time_s"] for row in rows)}
        results.append(x)
        cluster = sweep["cluster"]
        print(f"  {'#' + str(r + 1):>3} {cores:8.2f}x {ceiling:6.2f}x {threads:6.2f}x {seq_wall:9.2f}s {wall:5.2f}s "
              f"{startup:7.2f}s {compute:4.2f}s {shutdown:7.2f}s {x['e2e']:7.2f}x {x['no_startup']:6.2f}x "
              f"{x['no_both']:7.2f}x {command_wall:6.2f}s {x['seq_run']:6.3f}s {x['sweep_run']:7.3f}s"
              + ("" if x["quiet"] else "  (machine shared: contended)"))
        by_mass = {row["object.m"]: row for row in rows}
        differ = sorted({k for row in seq_rows for k in METRICS if k not in timing
                         and not _same(by_mass[row["object.m"]][k], row[k])})
        if differ:
            raise RuntimeError(f"sweep and sequential runs differ in {', '.join(differ[:5])}")
    for label, kept in (("all pairs", results), ("the uncontended pairs", [x for x in results if x["quiet"]])):
        if not kept or (label != "all pairs" and len(kept) == len(results)):
            continue
        med = {k: statistics.median(x[k] for x in kept) for k in kept[0] if k != "quiet"}
        print(f"  median over {label} ({len(kept)}) on a {cluster}: {med['e2e']:.2f}x end "
              f"to end, {med['no_startup']:.2f}x without the cluster's start-up ({med['startup']:.2f} s), "
              f"{med['no_both']:.2f}x without start-up and shutdown; {med['cores']:.2f}x available, "
              f"{med['ceiling']:.2f}x ceiling of this workload, {med['threads']:.2f}x on plain threads; "
              f"one run {med['seq_run']:.3f} s in this process, "
              f"{med['sweep_run']:.3f} s in a worker")
    print("  (available: the throughput of that many concurrent CPU-bound processes against one, the lower of "
          "the measures just before and after the pair; below the CPU count when the machine is shared.\n"
          "   ceiling: the same for that many plain processes running sweep points (no Dask): what the cores "
          "give this workload, which competes for what they share.\n"
          "   threads: the same points on that many plain threads of this process, from ready loops, no Dask, no "
          "start-up: the most a sweep on local worker threads can reach here.\n"
          "   sweep, start-up, runs, shutdown: from the command's sweep.json; command: the whole command)")


def _same(a: object, b: object) -> bool:
    """Equal metric values, the sweep's read back from its CSV (exact: doubles are written in full)."""
    if a is None or b is None:
        return a is None and b is None
    return float(a) == float(b)


if __name__ == "__main__":  # the local cluster spawns worker processes: guard the entry point
    main()

"""Real-time factor of the closed-loop paper scenario, and where the time goes.

Runs the paper scenario (DSMC, 1 ms communication step, force distribution
every step, the divergence check of ``tentacle-cosim run``) as ``tentacle-cosim
run`` does (the master's loop in C, :mod:`cosim.native_loop`), the same in the
master's Python loop (``Master.loop = "python"``), and with load estimation
(``paper-estimated``, whose estimator has no native step: the Python loop).
Where the time goes, per communication step: in the native loop from the
loop's own clocks (``Master.run(time_parts=True)``, a run of its own: plant
get outputs, each block, recording and the check's C part, plant set inputs +
doStep; the rest is the returns to Python between chunks); in the Python loop
replayed in the same process: the plant (set inputs + doStep + get outputs),
each Python block's step on the inputs it saw in the run, the divergence check,
and the master's own bookkeeping (the rest: the run's time per step minus the
parts). Every measurement is repeated; the
repeats are interleaved (run, run with estimation, parts; again ...) so that
all of them see the same load on a shared machine, and the medians are
printed, as wall time and as this process's CPU time (which other processes
on the machine inflate less).

    python benchmarks/bench_closed_loop.py [--repeats N] [--stop SECONDS] [--profile]

The script uses only interfaces that older versions of the toolchain have too
(``assemble``, ``Master.run``, the blocks' ``step``; the native rows only where
``Master`` has ``loop``), so pointing ``PYTHONPATH`` at an older checkout
measures that one in the same session.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import statistics
import time
from collections.abc import Callable

import numpy as np

from cosim.assembly import assemble, plant_fmu_path
from cosim.run import divergence_check
from cosim.scenario import load


def _timed(fn: Callable[[], object]) -> tuple[float, float, object]:
    """(wall s, CPU s, result) of ``fn()``."""
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - w0, time.process_time() - c0, out


def python_loop_ns() -> float:
    """Nanoseconds per iteration of a plain Python loop of additions: this machine's speed right now.

    Printed beside the figures so that runs on different days (or hosts) of a
    shared machine can be compared: the closed loop is mostly interpreter work.
    """
    started = time.perf_counter()
    s = 0
    for i in range(2_000_000):
        s += i
    return (time.perf_counter() - started) / 2_000_000 * 1e9


def _run(scn, fmu, stop: float, loop: str | None = None, time_parts: bool = False):
    asm = assemble(scn, fmu_path=fmu)
    if loop is not None:
        asm.master.loop = loop
    check = divergence_check(asm.master, float(scn.data["metrics"]["max_drift"]))
    extra = {"time_parts": True} if time_parts else {}
    wall, cpu, res = _timed(lambda: asm.master.run(stop, check=check, **extra))
    if not res.completed:
        raise RuntimeError(f"the benchmark run did not complete: {res.message}")
    return wall, cpu, res, asm.master


def _parts(master, res, n: int, max_drift: float) -> dict[str, tuple[float, float]]:
    """(wall, CPU) per step of each part, replayed on the run's recorded signals."""
    names, data = master.signal_names(), res.data
    column = {c.target: 1 + names.index(c.source) for c in master.connections}
    parts: dict[str, tuple[float, float]] = {}
    plant = master.plant
    plant.initialize(0.0)
    u = data[:, [column[f"{plant.name}.{s}"] for s in plant.inputs]].copy()
    h = master.step

    def plant_loop() -> None:
        for k in range(n):
            plant.set_inputs(u[k])
            plant.do_step(k * h, h)
            plant.get_outputs()

    try:
        wall, cpu, _ = _timed(plant_loop)
    finally:
        plant.close()
    parts["plant: set inputs + doStep + get outputs"] = (wall / n, cpu / n)
    for name in master._order:
        blk = master.blocks[name]
        ub = data[:, [column[f"{name}.{s}"] for s in blk.inputs]].copy()
        blk.reset()

        def block_loop(blk=blk, ub=ub) -> None:
            step = blk.step
            for k in range(n):
                step(k * h, ub[k])

        wall, cpu, _ = _timed(block_loop)
        parts[f"{name}.step"] = (wall / n, cpu / n)
    check = divergence_check(master, max_drift)

    def check_loop() -> None:
        for k in range(n):
            check(k, data[k])

    wall, cpu, _ = _timed(check_loop)
    parts["divergence check"] = (wall / n, cpu / n)
    return parts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5, help="interleaved repeats (default 5; medians printed)")
    ap.add_argument("--stop", type=float, default=None, help="simulated time (default: the paper's two cycles)")
    ap.add_argument("--profile", action="store_true", help="also print the top cProfile entries")
    args = ap.parse_args()
    if args.repeats < 1:
        ap.error(f"--repeats: expected >= 1, got {args.repeats}")

    over = {"controller": {"compare_conventional": False}}
    paper, estimated = load("paper", over), load("paper-estimated", over)
    native = hasattr(assemble(paper).master, "loop")  # an older checkout has the Python loop only
    # label: (scenario, Master.loop)
    cases = {"paper": (paper, None), **({"paper, Python loop": (paper, "python")} if native else {}),
             "paper-estimated": (estimated, None)}
    fmu = plant_fmu_path(paper)
    stop = args.stop or float(paper.data["simulation"]["stop"])
    max_drift = float(paper.data["metrics"]["max_drift"])
    runs: dict[str, list[tuple[float, float]]] = {name: [] for name in cases}
    loops: dict[str, str] = {}
    parts: dict[str, list[tuple[float, float]]] = {}
    native_parts: dict[str, list[float]] = {}
    n_steps = 0
    loop_ns = []
    for _ in range(args.repeats):  # interleaved, so that every measurement sees the same machine load
        loop_ns.append(python_loop_ns())
        for name, (scn, loop) in cases.items():
            wall, cpu, res, master = _run(scn, fmu, stop, loop)
            n_steps = res.steps
            runs[name].append((wall / n_steps, cpu / n_steps))
            loops[name] = getattr(res, "loop", "python")
            if name == "paper, Python loop" or (name == "paper" and not native):
                for label, value in _parts(master, res, min(n_steps, 5000), max_drift).items():
                    parts.setdefault(label, []).append(value)
        if native:
            wall, _, res, _ = _run(paper, fmu, stop, None, time_parts=True)
            for label, seconds in res.part_seconds.items():
                native_parts.setdefault(label, []).append(seconds / res.steps)
            native_parts.setdefault("total", []).append(wall / res.steps)

    def med(values: list[tuple[float, float]], i: int) -> float:
        return statistics.median(v[i] for v in values)

    print(f"closed-loop paper scenario: {stop:.3f} s simulated, {n_steps} steps of 1 ms, force distribution "
          f"every step; {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")
    print(f"  medians of {args.repeats} interleaved repeats; wall time, and this process's CPU time; a plain "
          f"Python loop takes {statistics.median(loop_ns):.0f} ns per iteration here now "
          f"({min(loop_ns):.0f}-{max(loop_ns):.0f})")
    for name in cases:
        wall, cpu = med(runs[name], 0), med(runs[name], 1)
        print(f"  {name:19s} real-time factor {1e-3 / wall:6.1f}x ({wall * 1e6:5.1f} us per communication step), "
              f"CPU: {1e-3 / cpu:6.1f}x ({cpu * 1e6:5.1f} us); {loops[name]} loop")
    if native:
        speedup = [p[0] / n[0] for p, n in zip(runs["paper, Python loop"], runs["paper"], strict=True)]
        print(f"  the native loop is {statistics.median(speedup):.2f}x faster than the Python loop "
              f"(median of the repeats' ratios, {min(speedup):.2f}-{max(speedup):.2f})")
        total = statistics.median(native_parts.pop("total"))
        print(f"  where the time goes in the native loop (paper; its own clocks, a run of {total * 1e6:.1f} us "
              "per step):")
        rest = total
        for label, values in native_parts.items():
            value = statistics.median(values)
            rest -= value
            print(f"    {label:45s} {value * 1e6:6.2f} us  ({100 * value / total:4.1f} %)")
        label = "returns to Python between chunks (the rest)"
        print(f"    {label:45s} {rest * 1e6:6.2f} us  ({100 * rest / total:4.1f} %)")
    python_case = "paper, Python loop" if native else "paper"
    per_step = (med(runs[python_case], 0), med(runs[python_case], 1))
    print(f"  where the time goes in the Python loop ({python_case}; us per communication step, wall / CPU):")
    rest = list(per_step)
    for label, values in parts.items():
        wall, cpu = med(values, 0), med(values, 1)
        rest = [rest[0] - wall, rest[1] - cpu]
        print(f"    {label:45s} {wall * 1e6:6.2f} / {cpu * 1e6:6.2f}  ({100 * wall / per_step[0]:4.1f} %)")
    print(f"    {'master: gathering, recording (the rest)':45s} {rest[0] * 1e6:6.2f} / {rest[1] * 1e6:6.2f}  "
          f"({100 * rest[0] / per_step[0]:4.1f} %)")

    if args.profile:
        prof = cProfile.Profile()
        asm = assemble(paper, fmu_path=fmu)
        prof.enable()
        asm.master.run(min(stop, 5.0))
        prof.disable()
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(12)
        print(out.getvalue())
    np.set_printoptions()


if __name__ == "__main__":
    main()

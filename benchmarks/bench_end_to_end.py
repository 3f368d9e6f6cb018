"""The main command end to end: wall time against its simulations, where the rest goes, and what it writes.

Runs ``tentacle-cosim run --out DIR --quiet`` (the embedded default, the
``paper`` scenario: the DSMC run and its conventional baseline) as a user
does, in a fresh interpreter each time, after one warm-up run that fills the
build cache and a bytecode cache of its own (so no repeat compiles C or
Python). For each repeat it reads the run's ``summary.json``:

* ``wall_time_s`` of the DSMC run and of the baseline: the simulations;
* ``timings_s``: the wall seconds of each phase of the command (build or cache
  hit, simulation, metrics, CSV, figures, animation), measured inside it;

and the start-up (interpreter, imports, argument parsing, exit) is the rest of
the command's wall time. It prints the medians over the repeats, the ratio of
the command's wall time to its simulations', and the size of the output
directory with its largest files. Each repeat is preceded by the same command
with ``--no-figures``: its simulations run alone on the cores (in the full
command the figure workers draw beside the baseline and slow it down), and the
full command's wall time is also given over those.

It also measures the CPU seconds of each command with every process it started
(the figure workers and their fork server are reaped within it, so they count),
and prints the least wall time that CPU allows on this machine's cores: a
command that needs more CPU than its ratio target leaves cannot meet it by
moving work earlier or later.

    python benchmarks/bench_end_to_end.py [--repeats 3] [--scenario NAME]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cosim.rendering import usable_cores

PHASES = ("build", "simulation", "metrics", "csv", "figures")  # figures: with the animation


def _children_cpu() -> float:
    """User + system CPU seconds of this process's ended and reaped children, and of theirs."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_once(out: Path, scenario: str | None, env: dict[str, str], *extra: str) -> tuple[float, float, dict]:
    """Run the command once: (its wall seconds, its CPU seconds with its processes', its summary.json)."""
    cmd = [sys.executable, "-m", "cosim.cli", "run", "--out", str(out), "--quiet", *extra]
    if scenario:
        cmd.insert(4, scenario)
    cpu = _children_cpu()
    started = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - started
    cpu = _children_cpu() - cpu
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr}")
    return wall, cpu, json.loads((out / "summary.json").read_text())


def simulations(summary: dict) -> float:
    """Wall seconds of a command's simulations: its run and, when there is one, the conventional baseline."""
    return summary["wall_time_s"] + (summary.get("conventional") or {}).get("wall_time_s", 0.0)


def output_size(out: Path) -> tuple[int, list[tuple[int, str]]]:
    files = [(p.stat().st_size, str(p.relative_to(out))) for p in out.rglob("*") if p.is_file()]
    return sum(s for s, _ in files), sorted(files, reverse=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scenario", default=None, help="a built-in name or a file (default: the embedded default)")
    args = parser.parse_args()
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[1]), env.get("PYTHONPATH", "")])
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # A user's warm run finds the toolchain's bytecode cached (Python writes __pycache__ at the first
        # import); with PYTHONDONTWRITEBYTECODE set (containers, some CI images) every start compiles our
        # modules again, 0.2-0.3 s of the command here (measured). The commands get a bytecode cache of their
        # own, in the temporary directory, which the warm-up run fills.
        no_bytecode = env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
        run_once(tmp / "warm", args.scenario, env)  # fills the build and bytecode caches: the repeats are warm
        totals, sims, phases, startups, cpus = [], [], {p: [] for p in PHASES}, [], []
        bare_totals, bare_sims, bare_cpus = [], [], []
        for i in range(args.repeats):
            # the same command without figures, just before: its simulations run alone (no figure worker beside)
            wall, cpu, summary = run_once(tmp / f"bare{i}", args.scenario, env, "--no-figures")
            bare_totals.append(wall)
            bare_cpus.append(cpu)
            bare_sims.append(simulations(summary))
            out = tmp / f"run{i}"
            wall, cpu, summary = run_once(out, args.scenario, env)
            sim = simulations(summary)
            timings = summary["timings_s"]
            totals.append(wall)
            cpus.append(cpu)
            sims.append(sim)
            for p in PHASES:
                phases[p].append(timings.get(p, 0.0))
            startups.append(wall - sum(timings.values()))
        size, files = output_size(tmp / "run0")
    med = statistics.median
    print(f"tentacle-cosim run {args.scenario or '(default)'} --quiet, warm cache, median of {args.repeats} "
          f"(all: {', '.join(f'{t:.2f}' for t in totals)} s)")
    if no_bytecode is not None:
        print(f"  (PYTHONDONTWRITEBYTECODE={no_bytecode} here: the commands ran with a bytecode cache of their own, "
              "as a user's do)")
    print(f"  end to end            {med(totals):7.2f} s")
    print(f"  simulations           {med(sims):7.2f} s   (wall_time_s of the runs)")
    print(f"  ratio                 {med([t / s for t, s in zip(totals, sims, strict=True)]):7.2f}   (target <= 3)")
    print(f"  the same without figures (--no-figures, interleaved): {med(bare_totals):.2f} s end to end, simulations "
          f"{med(bare_sims):.2f} s (alone on the cores), ratio "
          f"{med([t / s for t, s in zip(bare_totals, bare_sims, strict=True)]):.2f}; the full command over those: "
          f"{med([t / s for t, s in zip(totals, bare_sims, strict=True)]):.2f}")
    cores = usable_cores()
    floor = [max(c / cores, b) / s for c, b, s in zip(cpus, bare_totals, sims, strict=True)]
    print(f"  CPU (the command and every process it started): {med(cpus):.2f} s, {med(bare_cpus):.2f} s without "
          f"figures, so the figures take {med([c - b for c, b in zip(cpus, bare_cpus, strict=True)]):.2f} s; "
          f"on {cores} cores the full command needs at least {med([c / cores for c in cpus]):.2f} s, and at least "
          f"the command without figures: ratio >= {med(floor):.2f} whatever the order of its work")
    print("  split:")
    print(f"    start-up/imports/exit {med(startups):7.2f} s")
    for p in PHASES:
        print(f"    {p:<21} {med(phases[p]):7.2f} s")
    print(f"  output                {size / 1e6:7.2f} MB   (target <= 10 MB)")
    for s, name in files[:6]:
        print(f"    {name:<36} {s / 1e6:6.2f} MB")


if __name__ == "__main__":
    main()

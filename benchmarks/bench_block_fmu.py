"""Block FMUs vs their Python blocks: compile time and per-step cost (issue 16 item 1).

For each block of the ``paper-estimated`` scenario (all four blocks): the time
to generate and compile its FMU (``build_block_fmu(..., force=True)``, no
cache), and the cost of one communication step over a recorded 2 s closed
loop (2001 steps), best of ``--repeat``:

* Python block: ``block.step(t, u)`` (the compiled backends, as the master calls them);
* FMU via fmpy: ``setReal(inputs)``, ``getReal(outputs)``, ``doStep`` (what a
  Python importer pays: fmpy's ctypes calls included).

Run::

    PYTHONPATH=. python benchmarks/bench_block_fmu.py [--fmi 2] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from block_fmu_util import BlockFmu, record_closed_loop  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmi", type=int, choices=(2, 3), default=2)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--scenario", default="paper-estimated")
    args = parser.parse_args()
    os.environ.setdefault("TENTACLE_COSIM_CACHE", tempfile.mkdtemp(prefix="bench-block-fmu-"))
    from cosim.run import assemble
    from fmu_plant.block_fmu import build_block_fmu

    rec = record_closed_loop(args.scenario, 2.0)
    times, h = rec["times"], rec["step"]
    blocks = assemble(rec["scenario"]).master.blocks
    print(f"scenario {args.scenario}, FMI {args.fmi}, {len(times)} steps of {h * 1e3:g} ms, best of {args.repeat}")
    print(f"{'block':<12}{'compile s':>11}{'python us/step':>16}{'fmu us/step':>13}{'ratio':>8}")
    for kind, ref in rec["blocks"].items():
        started = time.perf_counter()
        path = build_block_fmu(kind, rec["scenario"], args.fmi, force=True)
        compile_s = time.perf_counter() - started
        u = ref["u"]
        blk = blocks[kind]
        best_py = best_fmu = float("inf")
        for _ in range(args.repeat):
            blk.reset()
            rows = [row.copy() for row in u]
            started = time.perf_counter()
            for k, t in enumerate(times):
                blk.step(float(t), rows[k])
            best_py = min(best_py, time.perf_counter() - started)
            fmu = BlockFmu(path)
            fmu.initialize()
            rows_l = [list(map(float, row)) for row in u]
            set_in, get_out, do_step = fmu.set_inputs, fmu.outputs_now, fmu.fmu.doStep
            started = time.perf_counter()
            for k, t in enumerate(times):
                set_in(rows_l[k])
                get_out()
                do_step(float(t), h)
            best_fmu = min(best_fmu, time.perf_counter() - started)
            fmu.close()
        py_us, fmu_us = best_py / len(times) * 1e6, best_fmu / len(times) * 1e6
        print(f"{kind:<12}{compile_s:>11.2f}{py_us:>16.1f}{fmu_us:>13.1f}{fmu_us / py_us:>8.2f}")


if __name__ == "__main__":
    main()

"""Block FMUs vs their Python blocks: compile time and per-step cost (issue 16 item 1).

For each block of the ``paper-estimated`` scenario (all four blocks): the time
to generate and compile its FMU (``build_block_fmu(..., force=True)``, no
cache), and the cost of one communication step over a recorded 2 s closed
loop (2001 steps), best of ``--repeat``:

* Python block: ``block.step(t, u)`` (the compiled backends, as the master calls them);
* FMU via fmpy: ``setReal(inputs)``, ``getReal(outputs)``, ``doStep`` (what a
  Python importer pays: fmpy's ctypes calls included);
* FMU raw: the same three FMI calls straight through ctypes with prebuilt C
  arrays (about the C cost plus ~1 us of ctypes per call).

Run::

    PYTHONPATH=. python benchmarks/bench_block_fmu.py [--fmi 2] [--repeat 3]
"""

from __future__ import annotations

import argparse
import ctypes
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
    from cosim.assembly import assemble
    from fmu_plant.block_fmu import build_block_fmu

    rec = record_closed_loop(args.scenario, 2.0)
    times, h = rec["times"], rec["step"]
    blocks = assemble(rec["scenario"]).master.blocks
    print(f"scenario {args.scenario}, FMI {args.fmi}, {len(times)} steps of {h * 1e3:g} ms, best of {args.repeat}")
    print(f"{'block':<12}{'compile s':>11}{'python us/step':>16}{'fmu(fmpy) us/step':>19}"
          f"{'fmu(raw) us/step':>18}{'raw/python':>12}")
    for kind, ref in rec["blocks"].items():
        started = time.perf_counter()
        path = build_block_fmu(kind, rec["scenario"], args.fmi, force=True)
        compile_s = time.perf_counter() - started
        u = ref["u"]
        blk = blocks[kind]
        best_py = best_fmu = best_raw = float("inf")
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
            best_raw = min(best_raw, _raw_run(path, times, u, h))
        py_us, fmu_us, raw_us = (x / len(times) * 1e6 for x in (best_py, best_fmu, best_raw))
        print(f"{kind:<12}{compile_s:>11.2f}{py_us:>16.1f}{fmu_us:>19.1f}{raw_us:>18.1f}{raw_us / py_us:>12.2f}")


def _raw_run(path: Path, times, u, h: float) -> float:
    """Seconds for the whole sequence through the raw ctypes FMI functions (inputs as prebuilt C arrays)."""
    fmu = BlockFmu(path)
    fmu.initialize()
    f = fmu.fmu._functions
    comp = fmu.fmu.component
    n_in, n_out = len(fmu.inputs), len(fmu.outputs)
    vr_in = (ctypes.c_uint * max(n_in, 1))(*[fmu.vr[n] for n in fmu.inputs])
    vr_out = (ctypes.c_uint * n_out)(*[fmu.vr[n] for n in fmu.outputs])
    rows = [(ctypes.c_double * max(n_in, 1))(*row) for row in u]
    y = (ctypes.c_double * n_out)()
    bad = 0
    if fmu.version == "2":
        set_real, get_real, do_step = f["fmi2SetReal"], f["fmi2GetReal"], f["fmi2DoStep"]
        started = time.perf_counter()
        for k, t in enumerate(times):
            bad |= set_real(comp, vr_in, n_in, rows[k])
            bad |= get_real(comp, vr_out, n_out, y)
            bad |= do_step(comp, float(t), h, 1)
    else:
        set_real, get_real, do_step = f["fmi3SetFloat64"], f["fmi3GetFloat64"], f["fmi3DoStep"]
        flags = [ctypes.c_bool() for _ in range(3)]
        last = ctypes.c_double()
        refs = [ctypes.byref(b) for b in flags] + [ctypes.byref(last)]
        started = time.perf_counter()
        for k, t in enumerate(times):
            bad |= set_real(comp, vr_in, n_in, rows[k], n_in)
            bad |= get_real(comp, vr_out, n_out, y, n_out)
            bad |= do_step(comp, float(t), h, True, *refs)
    elapsed = time.perf_counter() - started
    if bad or abs(last_time(fmu) - (float(times[-1]) + h)) > 1e-9:
        raise RuntimeError("raw run: the FMU did not advance as expected")
    fmu.close()
    return elapsed


def last_time(fmu: BlockFmu) -> float:
    """The FMU's time (FMI 3: the variable ``time``; FMI 2: fmi2GetRealStatus(fmi2LastSuccessfulTime))."""
    if fmu.version == "3":
        return float(fmu.fmu.getFloat64([fmu.vr["time"]])[0])
    from fmpy.fmi2 import fmi2Real

    value = fmi2Real()
    fmu.fmu._functions["fmi2GetRealStatus"](fmu.fmu.component, 2, ctypes.byref(value))
    return float(value.value)


if __name__ == "__main__":
    main()

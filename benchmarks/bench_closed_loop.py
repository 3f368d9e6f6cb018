"""Real-time factor of the closed-loop paper scenario, and where the time goes.

Runs the paper scenario (DSMC, 1 ms communication step, force distribution
every step) and prints the real-time factor (median of repeats), the same with
load estimation off (runs interleaved, so the ratio is fair on a shared machine), then the cost
per communication step of each part, measured in the same process:
the plant (set inputs + doStep + get outputs through fmpy), each Python
block's step, and the master's own bookkeeping (the rest).

    python benchmarks/bench_closed_loop.py [--repeats N] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import statistics
import time

import numpy as np

from cosim.run import assemble, plant_fmu_path
from cosim.scenario import load


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--profile", action="store_true", help="also print the top cProfile entries")
    args = ap.parse_args()

    scn = load(overrides={"controller": {"compare_conventional": False}})
    without = load(overrides={"controller": {"compare_conventional": False}, "load_estimation": {"enabled": False}})
    fmu = plant_fmu_path(scn)
    stop = float(scn.data["simulation"]["stop"])
    walls: list[float] = []
    walls_without: list[float] = []
    for _ in range(args.repeats):  # interleaved, so both see the same machine load
        for scenario, into in ((scn, walls), (without, walls_without)):
            asm = assemble(scenario, fmu_path=fmu)
            t0 = time.perf_counter()
            res = asm.master.run(stop)
            into.append(time.perf_counter() - t0)
            assert res.completed, res.message
    asm = assemble(scn, fmu_path=fmu)
    res = asm.master.run(stop)
    wall, wall_without = statistics.median(walls), statistics.median(walls_without)
    n_steps = res.steps
    print(f"closed-loop paper scenario: {stop:.3f} s simulated, {n_steps} steps of 1 ms")
    print(f"  wall time (median of {args.repeats}): {wall:.3f} s  -> real-time factor {stop / wall:.1f}x "
          f"({wall / n_steps * 1e6:.1f} us per communication step)")
    print(f"  without load estimation: {wall_without:.3f} s -> {stop / wall_without:.1f}x; "
          f"the estimator costs {100 * (wall / wall_without - 1):+.1f} % (interleaved runs)")

    # Cost of each part per communication step, on recorded inputs.
    asm = assemble(scn, fmu_path=fmu)
    m = asm.master
    names = m.signal_names()
    data = res.data
    parts: dict[str, float] = {}
    plant = m.plant
    plant.initialize(0.0)
    torques = data[:, [1 + names.index(f"controller.{s}") for s in plant.inputs]]
    n = min(5000, n_steps)
    t0 = time.perf_counter()
    for k in range(n):
        plant.set_inputs(torques[k])
        plant.do_step(k * 1e-3, 1e-3)
        plant.get_outputs()
    parts["plant: setReal + doStep + getReal (fmpy)"] = (time.perf_counter() - t0) / n
    plant.close()
    for name in m._order:
        blk = m.blocks[name]
        cols = []
        for s in blk.inputs:
            src = next(c.source for c in m.connections if c.target == f"{name}.{s}")
            cols.append(1 + names.index(src))
        u = data[:, cols]
        blk.reset()
        t0 = time.perf_counter()
        for k in range(n):
            blk.step(k * 1e-3, u[k])
        parts[f"{name}.step"] = (time.perf_counter() - t0) / n
    per_step = wall / n_steps
    parts["master: wiring, recording, checks (rest)"] = per_step - sum(parts.values())
    print("  where the time goes (us per communication step):")
    for label, sec in parts.items():
        print(f"    {label:45s} {sec * 1e6:7.2f}  ({100 * sec / per_step:4.1f} %)")

    if args.profile:
        prof = cProfile.Profile()
        asm = assemble(scn, fmu_path=fmu)
        prof.enable()
        asm.master.run(min(stop, 5.0))
        prof.disable()
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(12)
        print(out.getvalue())
    np.set_printoptions()


if __name__ == "__main__":
    main()

"""The paper scenario's SSP run by three importers: our master, fmu-manipulation-toolbox's container, fmpy.

Usage::

    TENTACLE_COSIM_CACHE=/tmp/cache python benchmarks/bench_ssp_importers.py [--scenario paper] [--stop 2] [--cycle]

Exports the scenario (default: the built-in ``paper``) as an SSP (FMI 2.0: fmpy's ``simulate_ssp`` runs FMI 2
only), then prints, for a run of ``--stop`` seconds:

* the Python blocks (``tentacle-cosim run`` wiring, gauss-seidel) against our master running the .ssp
  with ``--ordering gauss-seidel`` (block FMUs read like Python blocks): largest difference;
* our master (``parallel``, the importers' scheme) against the container: largest relative difference;
* fmpy's ``simulate_ssp`` against the container: largest difference, and where;
* the RMS of the object's distance to its desired position (``plant.object.x/z`` against
  ``trajectory.object.x_d/z_d``) over the run for each; with ``--cycle`` also fmpy over the whole first
  cycle (2 pi / omega), the ``rms_error_cycle1_m`` of a normal run.

See :mod:`cosim.ssp_compare` for what each importer does.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from cosim.assembly import assemble, block_configs
from cosim.scenario import load
from cosim.ssp_compare import aligned, container_table, fmpy_table, master_table
from cosim.ssp_export import export_ssp


def tracking_rms(table: dict[str, np.ndarray], rows: slice = slice(None)) -> float:
    err = np.hypot(table["plant.object.x"] - table["trajectory.object.x_d"],
                   table["plant.object.z"] - table["trajectory.object.z_d"])[rows]
    err = err[np.isfinite(err)]
    return float(np.sqrt(np.mean(err ** 2)))


def python_table(scn, stop: float) -> dict[str, np.ndarray]:
    asm = assemble(scn, configs=block_configs(scn))
    res = asm.master.run(stop)
    return {"time": res.data[:, 0], **{n: res.data[:, 1 + i] for i, n in enumerate(res.names)}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop", type=float, default=2.0, help="simulated time (s), default 2")
    parser.add_argument("--cycle", action="store_true", help="also fmpy over the whole first cycle")
    parser.add_argument("--scenario", default="paper", help="a built-in scenario or a TOML file (default paper)")
    args = parser.parse_args()
    logging.getLogger("fmu_manipulation_toolbox").setLevel(logging.CRITICAL)
    scn = load(args.scenario)
    step = float(scn.data["simulation"]["step"])
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        ssp = export_ssp(scn, Path(tmp) / "system.ssp", fmi="2")
        print(f"export-ssp {args.scenario}: {ssp.stat().st_size / 1e3:.0f} kB in {time.perf_counter() - t0:.1f} s")

        py = python_table(scn, args.stop)
        gs, system = master_table(ssp, "gauss-seidel", stop=args.stop)
        names = [n for n in py if n != "time" and n in gs]
        a, b = aligned(py, gs, names)
        print(f"Python blocks vs master(.ssp, gauss-seidel): {len(names)} signals, max |diff| = "
              f"{np.max(np.abs(a - b)):.3g}")

        t0 = time.perf_counter()
        ours, _ = master_table(ssp, "parallel", stop=args.stop)
        t_ours = time.perf_counter() - t0
        t0 = time.perf_counter()
        cont = container_table(ssp, system, step, args.stop)
        t_cont = time.perf_counter() - t0
        names = [n for n in cont if n != "time"]
        a, c = aligned(ours, cont, names)
        scale = 1 + np.abs(c).max(axis=0)
        diff = np.abs(a - c)
        print(f"master(parallel) vs container: {len(names)} signals x {len(a)} rows, max |diff| / (1 + max|y|) "
              f"= {np.max(diff / scale):.3g}, max |diff| = {np.max(diff):.3g}")
        print(f"tracking RMS over {args.stop:g} s: python gs {tracking_rms(py):.4g} m, master gs "
              f"{tracking_rms(gs):.4g} m, master parallel {tracking_rms(ours):.4g} m, container "
              f"{tracking_rms(cont):.4g} m")
        print(f"wall time for {args.stop:g} s: master {t_ours:.2f} s, container (build + fmpy) {t_cont:.2f} s")
        t0 = time.perf_counter()
        try:
            fm = fmpy_table(ssp, system, step, args.stop)
        except Exception as exc:  # noqa: BLE001 - fmpy raises FMICallException and bare Exceptions
            print(f"fmpy simulate_ssp failed: {type(exc).__name__}: {exc}")
            return
        print(f"fmpy simulate_ssp: {time.perf_counter() - t0:.2f} s wall time, tracking RMS {tracking_rms(fm):.4g} m")
        f, c2 = aligned(fm, cont, names)
        d = np.abs(f - c2)
        worst = np.unravel_index(np.argmax(d), d.shape)
        print(f"fmpy vs container: max |diff| = {d.max():.3g} ({names[worst[1]]} at t = {fm['time'][worst[0]]:.3f} s)")
        for t_check in (0.001, 0.01, 0.1, 1.0, args.stop):
            k = int(round(t_check / step)) - 1
            if 0 <= k < len(d):
                print(f"  at t = {t_check:g} s: max |diff| = {d[k].max():.3g}, "
                      f"|diff| object.x, z = {d[k, names.index('plant.object.x')]:.3g}, "
                      f"{d[k, names.index('plant.object.z')]:.3g} m")
        dpos = np.hypot(f[:, names.index("plant.object.x")] - c2[:, names.index("plant.object.x")],
                        f[:, names.index("plant.object.z")] - c2[:, names.index("plant.object.z")])
        print(f"fmpy vs container, object position: RMS difference {np.sqrt(np.mean(dpos ** 2)):.3g} m, "
              f"max {dpos.max():.3g} m over {args.stop:g} s")
        if args.cycle:
            period = 2 * np.pi / float(scn.data["trajectory"]["omega"])
            fm_cycle = fmpy_table(ssp, system, step, period)
            cont_cycle = container_table(ssp, system, step, period)
            inside = fm_cycle["time"] < period - 1e-9
            fc, cc = aligned(fm_cycle, cont_cycle, ["plant.object.x", "plant.object.z"])
            dc = np.hypot(*(fc - cc).T)
            print(f"fmpy vs container over cycle 1: object position RMS difference {np.sqrt(np.mean(dc ** 2)):.3g} m")
            py_cycle = python_table(scn, period)
            print(f"cycle-1 RMS tracking error ({period:.4f} s): fmpy {tracking_rms(fm_cycle, inside):.4g} m, "
                  f"container {tracking_rms(cont_cycle, cont_cycle['time'] < period - 1e-9):.4g} m, "
                  f"Python blocks (gauss-seidel) {tracking_rms(py_cycle, py_cycle['time'] < period - 1e-9):.4g} m")


if __name__ == "__main__":
    main()

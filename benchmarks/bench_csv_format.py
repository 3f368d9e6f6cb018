"""results.csv: the C formatter's own digits against glibc's snprintf, on the tables of the default run.

Runs the main command (``tentacle-cosim run --quiet --no-figures``, the embedded default:
the DSMC run and its conventional baseline) in this process, keeping the tables it gives
``write_results_csv`` (and their digits: 11 in the default scenario), then prints for
each, as medians over interleaved repeats:

* ns per value of ``format_rows`` (its own digits, ``cosim/c/csv_rows.c``) and of
  ``format_rows_snprintf`` (every value through glibc's snprintf: the former formatter),
  the whole table in one call, at the run's digits and at 17;
* the seconds of ``write_results_csv`` for the table with each (the former one put in the
  place of ``format_rows``);

and checks that both write the same bytes, those of the run's file.

    python benchmarks/bench_csv_format.py [--repeats 9]
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import io
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cosim import cli, recorder
from cosim import run as run_module
from fmu_plant.cache import cache_root


class _SnprintfOnly:
    """Stands for the compiled library in :mod:`cosim.recorder`: its ``format_rows`` is glibc's, value by value."""

    def __init__(self, lib: ctypes.CDLL) -> None:
        self.format_rows = lib.format_rows_snprintf


def ns_per_value(function, table: np.ndarray, digits: int, buffer: ctypes.Array) -> float:
    started = time.perf_counter()
    written = function(table.ctypes.data, table.shape[0], table.shape[1], digits, buffer, len(buffer))
    elapsed = time.perf_counter() - started
    assert written > 0
    return elapsed / table.size * 1e9


def write_seconds(out: Path, names: list[str], units: list[str], table: np.ndarray, digits: int) -> float:
    started = time.perf_counter()
    recorder.write_results_csv(out, names, units, table, digits)
    return time.perf_counter() - started


def run_tables(out: Path) -> list[tuple[str, bytes, list[str], list[str], np.ndarray, int]]:
    """The tables the default command writes: (name, the file's bytes, names, units, rows, digits).

    The command runs in this process, its summary to stdout dropped.
    """
    tables = []
    real_write = run_module.write_results_csv

    def keep(directory, names, units, data, digits=17):
        real_write(directory, names, units, data, digits)
        name = "conventional/results.csv" if Path(directory).name == "conventional" else "results.csv"
        tables.append((name, (Path(directory) / "results.csv").read_bytes(), list(names), list(units),
                       np.ascontiguousarray(data), digits))

    run_module.write_results_csv = keep
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            if cli.main(["run", "--out", str(out), "--quiet", "--no-figures"]) != 0:
                sys.exit("the run failed")
    finally:
        run_module.write_results_csv = real_write
    return tables


def bench_table(name: str, original: bytes, names: list[str], units: list[str], table: np.ndarray, digits: int,
                lib: ctypes.CDLL, repeats: int, tmp: Path) -> bool:
    buffer = ctypes.create_string_buffer(recorder.csv_capacity(*table.shape))
    precisions = sorted({digits, 17})
    own = {d: [] for d in precisions}
    libc = {d: [] for d in precisions}
    write_own, write_libc = [], []
    real_library = recorder._csv_library
    snprintf_only = _SnprintfOnly(lib)
    try:
        for i in range(repeats):
            for d in precisions:
                own[d].append(ns_per_value(lib.format_rows, table, d, buffer))
                libc[d].append(ns_per_value(lib.format_rows_snprintf, table, d, buffer))
            recorder._csv_library = real_library
            write_own.append(write_seconds(tmp / f"own{i}", names, units, table, digits))
            recorder._csv_library = lambda root: snprintf_only
            write_libc.append(write_seconds(tmp / f"libc{i}", names, units, table, digits))
    finally:
        recorder._csv_library = real_library
    same = all((tmp / f"{kind}{i}" / "results.csv").read_bytes() == original
               for kind in ("own", "libc") for i in range(repeats))
    med = statistics.median
    print(f"{name}: {table.shape[0]} x {table.shape[1]} values, {digits} digits, "
          f"{len(original) / 1e6:.2f} MB; median of {repeats}")
    for d in precisions:
        print(f"  format_rows, {d:2} digits: own {med(own[d]):6.1f} ns/value, snprintf {med(libc[d]):6.1f} ns/value "
              f"({med(libc[d]) / med(own[d]):.1f}x)")
    print(f"  write_results_csv:      own {med(write_own) * 1e3:6.1f} ms,       "
          f"snprintf {med(write_libc) * 1e3:6.1f} ms       ({med(write_libc) / med(write_own):.1f}x)")
    fallbacks = ctypes.c_int64(0)
    lib.format_rows_counting(table.ctypes.data, table.shape[0], table.shape[1], digits, buffer, len(buffer),
                             ctypes.byref(fallbacks))
    print(f"  written bytes: {'those of the run, with both' if same else 'DIFFERENT'}; values the own formatter "
          f"left to snprintf: {fallbacks.value}")
    return same


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    lib = recorder._csv_library(cache_root())
    if lib is None:
        sys.exit("the C formatter does not build here")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        tables = run_tables(tmp / "run")
        same = True
        for n, table in enumerate(tables):
            out = tmp / f"bench{n}"
            out.mkdir()
            same &= bench_table(*table, lib, args.repeats, out)
    if not same:
        sys.exit(1)


if __name__ == "__main__":
    main()

"""The files of a sweep's output directory and the format of ``sweep.csv``.

The file names, the columns of the table (the parameters, the metrics of
``summary.json`` and their units, ``status``, ``error``, ``worker``), and
reading and writing the table. The conventions are those of ``results.csv``
(see :mod:`cosim.sweep`).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cosim.recorder import write_atomic

#: The files of a sweep's output directory (see :mod:`cosim.sweep`).
TABLE, UNITS, DEFINITION, FIGURE, RUNS = "sweep.csv", "sweep.units.json", "sweep.json", "sweep.png", "runs"
#: The values of the ``status`` column.
STATUSES = ("ok", "diverged", "failed")

#: Metric columns of ``sweep.csv`` (the keys of ``summary.json``) and their units.
METRICS: dict[str, str] = {
    "rms_error_cycle1_m": "m",
    "rms_error_cycle2_m": "m",
    "cycle2_over_cycle1": "1",
    "initial_error_m": "m",
    "max_error_m": "m",
    "max_error_cycle1_m": "m",
    "max_error_cycle2_m": "m",
    "final_error_m": "m",
    "max_abs_force_N": "N",
    "max_abs_desired_force_N": "N",
    "max_constraint_drift_m": "m",
    "reach_time_s": "s",
    "gain_switch_time_s": "s",
    "ik_cycle_repeat_rad": "rad",
    "max_relative_angle_rad": "rad",
    "min_self_clearance_m": "m",
    "min_arm_distance_m": "m",
    "simulated_time_s": "s",
    "wall_time_s": "s",
    "real_time_factor": "1",
    "mass_estimate_final_kg": "kg",
}


def columns(keys: Sequence[str]) -> list[str]:
    """The columns of ``sweep.csv`` for a sweep over ``keys``."""
    return ["run", "point", *keys, *METRICS, "status", "error", "worker"]


def table_cell(v: Any) -> Any:
    """``v`` as ``sweep.csv`` holds it: a plain number or string, ``"true"``/``"false"``, None for a non-finite."""
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_table(out: Path, keys: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> None:
    """Write ``sweep.csv`` atomically (rows in ``run`` order)."""
    buf = io.StringIO()
    writer = csv.writer(buf, quoting=csv.QUOTE_NONNUMERIC, lineterminator="\n")
    cols = columns(keys)
    writer.writerow(cols)
    for row in sorted(rows, key=lambda r: r["run"]):
        writer.writerow([table_cell(row.get(c)) for c in cols])
    write_atomic(Path(out) / TABLE, buf.getvalue())


def _parse_cell(text: str) -> Any:
    if text == "":
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def read_table(out: Path) -> tuple[list[str], list[dict[str, Any]]]:
    """Read ``sweep.csv`` back: (header, rows); ``([], [])`` when there is none.

    ``point``, ``status``, ``error`` and ``worker`` stay strings, ``run`` is an
    integer, the metrics are floats (None when empty).
    """
    path = Path(out) / TABLE
    if not path.is_file():
        return [], []
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, [])
        rows = []
        for fields_ in reader:
            if len(fields_) != len(header):
                continue  # a torn line cannot happen with atomic writes; skip rather than guess
            row: dict[str, Any] = {}
            for name, text in zip(header, fields_, strict=True):
                if name in ("point", "status", "error", "worker"):
                    row[name] = text
                elif name == "run":
                    row[name] = int(text)
                elif name in METRICS:
                    row[name] = float(text) if text else None
                else:
                    row[name] = _parse_cell(text)
            rows.append(row)
    return header, rows

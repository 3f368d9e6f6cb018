"""Atomic writing of run results: CSV table, units sidecar, JSON summaries.

``results.csv`` follows the FMI cross-check conventions: a header row of quoted
variable names, ``time`` first, one row per communication point, ``.`` as the
decimal separator. Units are in the sidecar ``results.units.json``.
"""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def write_atomic(path: Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; results are meant to be shared
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: Path, obj: Any) -> None:
    write_atomic(path, json.dumps(_plain(obj), indent=2, sort_keys=False) + "\n")


def _plain(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


#: Rows formatted at a time by :func:`write_results_csv`: the text of one chunk is what it adds to memory.
CSV_CHUNK_ROWS = 4096


def write_results_csv(directory: Path, names: Sequence[str], units: Sequence[str], data: np.ndarray,
                      digits: int = 17) -> None:
    """Write ``results.csv`` (time first) and ``results.units.json``.

    Numbers have ``digits`` significant digits (``%.{digits}g``; 17 writes every
    double exactly).

    The table is formatted in chunks of :data:`CSV_CHUNK_ROWS` rows straight into a
    temporary file that is renamed into place, so writing adds the text of one chunk
    to memory, not the text of the whole table.
    """
    if isinstance(digits, bool) or not isinstance(digits, int) or not 1 <= digits <= 17:
        raise ValueError(f"digits: expected an integer 1..17, got {digits!r}")
    path = Path(directory) / "results.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.chmod(tmp, 0o666 & ~_umask())
    try:
        with os.fdopen(fd, "w", newline="") as f:
            header = io.StringIO()
            csv.writer(header, quoting=csv.QUOTE_NONNUMERIC, lineterminator="\n").writerow(["time", *names])
            f.write(header.getvalue())
            for start in range(0, len(data), CSV_CHUNK_ROWS):
                np.savetxt(f, data[start:start + CSV_CHUNK_ROWS], delimiter=",", fmt=f"%.{digits}g")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    write_json(Path(directory) / "results.units.json", {"time": "s", **dict(zip(names, units, strict=True))})


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def read_results_csv(directory: Path) -> tuple[list[str], np.ndarray]:
    """Read back ``results.csv``: (names without ``time``, data with time first)."""
    path = Path(directory) / "results.csv"
    if not path.is_file():
        raise FileNotFoundError(f"expected results at {path}, found none")
    with open(path) as f:
        header = next(csv.reader(f))
    if not header or header[0] != "time":
        raise ValueError(f"{path}: expected a header starting with 'time', got {header[:3]}")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return header[1:], data

"""Atomic writing of run results: CSV table, units sidecar, JSON summaries.

``results.csv`` follows the FMI cross-check conventions: a header row of quoted
variable names, ``time`` first, one row per communication point, ``.`` as the
decimal separator. Units are in the sidecar ``results.units.json``.
"""

from __future__ import annotations

import csv
import ctypes
import functools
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
#: Bytes the C formatter reserves per value (``cosim/c/csv_rows.c``: the longest ``%.17g`` and a separator).
_CELL_MAX = 26
#: Bytes of text the C formatter makes at a time (its buffer): at most :data:`CSV_CHUNK_ROWS` rows.
_CSV_CHUNK_BYTES = 4 << 20
_CSV_SOURCE = Path(__file__).with_name("c") / "csv_rows.c"


@functools.cache
def _csv_library(root: Path) -> ctypes.CDLL | None:
    """The compiled row formatter of the build cache at ``root``; None when it cannot be built here."""
    from fmu_plant.cache import BuildError, CacheError, cached_library

    try:
        lib = ctypes.CDLL(str(cached_library("native", "csv_rows", [_CSV_SOURCE], key_parts=["csv-rows-v2"])))
    except (BuildError, CacheError, OSError):
        return None
    table = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64, ctypes.c_int32, ctypes.c_char_p, ctypes.c_int64]
    for function, extra in ((lib.format_rows, []), (lib.format_rows_snprintf, []),
                            (lib.format_rows_counting, [ctypes.POINTER(ctypes.c_int64)])):
        function.restype = ctypes.c_int64
        function.argtypes = table + extra
    lib.csv_power_of_ten.restype = ctypes.c_int32
    lib.csv_power_of_ten.argtypes = [ctypes.c_int32, ctypes.POINTER(ctypes.c_uint64), ctypes.POINTER(ctypes.c_int32)]
    return lib


def format_rows(rows: np.ndarray, digits: int = 17, buffer: ctypes.Array | None = None) -> memoryview | None:
    """The CSV text of ``rows`` (2-D) as ``np.savetxt(fmt=f"%.{digits}g", delimiter=",")`` writes it, in C.

    Byte for byte the same (each value's digits correctly rounded, as Python's formatting
    and C's printf give them; every NaN is ``nan``), many times faster; the call releases
    the GIL. The text is written into ``buffer`` (a ``ctypes`` char array of at least
    :func:`csv_capacity` bytes, made when None) and returned as a view of it. None when
    the formatter is not available (no compiler for the build cache) or the C locale's
    decimal point is not ``.``: the caller formats in Python then.
    """
    from fmu_plant.cache import cache_root

    lib = _csv_library(cache_root())
    rows = np.ascontiguousarray(rows, dtype=np.float64)
    if lib is None or rows.ndim != 2 or rows.shape[1] == 0:
        return None
    n, m = rows.shape
    if buffer is None or len(buffer) < csv_capacity(n, m):
        buffer = ctypes.create_string_buffer(csv_capacity(n, m))
    written = lib.format_rows(rows.ctypes.data, n, m, digits, buffer, len(buffer))
    return memoryview(buffer).cast("B")[:written] if written >= 0 else None


def csv_capacity(rows: int, cols: int) -> int:
    """Bytes :func:`format_rows` needs for a table of ``rows x cols``."""
    return max(rows * cols * _CELL_MAX, 1)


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
            width = data.shape[1] if data.ndim == 2 else 1
            chunk_rows = max(1, min(CSV_CHUNK_ROWS, _CSV_CHUNK_BYTES // (_CELL_MAX * width)))
            two_d = data.ndim == 2
            buffer = ctypes.create_string_buffer(csv_capacity(min(chunk_rows, len(data)), width)) if two_d else None
            for start in range(0, len(data), chunk_rows):
                chunk = data[start:start + chunk_rows]
                text = format_rows(chunk, digits, buffer) if two_d else None
                if text is None:
                    np.savetxt(f, chunk, delimiter=",", fmt=f"%.{digits}g")
                else:
                    f.flush()  # the header, and nothing else, is in the text layer
                    f.buffer.write(text)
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

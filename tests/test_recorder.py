"""``results.csv``: the C row formatter writes what ``numpy.savetxt`` writes, byte for byte."""

from __future__ import annotations

import io

import numpy as np
import pytest

from cosim import recorder
from cosim.recorder import format_rows, read_results_csv, write_results_csv

EDGES = [np.nan, -np.nan, np.inf, -np.inf, 0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308,
         1.7976931348623157e308, -1.7976931348623157e308, 0.1, 1 / 3, 1e16, 123456789012345678.0, 1e-5, 9.5,
         0.5, 2.5, 1e21, 1e-7, 99999999999999999.0]


def _savetxt(rows: np.ndarray, digits: int) -> bytes:
    out = io.BytesIO()
    np.savetxt(out, rows, delimiter=",", fmt=f"%.{digits}g")
    return out.getvalue()


def _values(n: int = 4000) -> np.ndarray:
    """Doubles of every magnitude (random mantissas and exponents), the edge cases, and values near ties."""
    rng = np.random.default_rng(7)
    mantissa = rng.uniform(-1, 1, n)
    exponent = rng.integers(-1074, 1024, n)
    wide = np.ldexp(mantissa, exponent)
    near = np.round(rng.uniform(-1e4, 1e4, n), 3) + rng.choice([-1, 0, 1], n) * 1e-13  # decimal ties, off by ulps
    bits = rng.integers(0, 2**63, n, dtype=np.int64).view(np.float64)  # any bit pattern, NaNs included
    return np.concatenate([EDGES, wide, near, bits])


@pytest.mark.parametrize("digits", [1, 2, 6, 12, 15, 16, 17])
def test_rows_format_as_savetxt_writes_them(digits):
    values = _values()
    rows = values[: len(values) // 7 * 7].reshape(-1, 7)
    text = format_rows(rows, digits)
    assert text is not None, "the C formatter is expected to build here (a C compiler is required)"
    assert bytes(text) == _savetxt(rows, digits)


def test_one_column_and_one_row_tables():
    assert bytes(format_rows(np.array([[1.5], [np.nan]]))) == b"1.5\nnan\n"
    assert bytes(format_rows(np.array([[1.0, -2.0, 0.25]]), 3)) == b"1,-2,0.25\n"
    assert bytes(format_rows(np.empty((0, 3)))) == b""


def test_a_buffer_too_small_is_not_written_past(monkeypatch):
    import ctypes

    small = ctypes.create_string_buffer(10)
    rows = np.ones((2, 3))
    view = format_rows(rows, 17, small)  # too small: a buffer of its own is made
    assert bytes(view) == b"1,1,1\n1,1,1\n" and small.raw == b"\0" * 10


def test_results_csv_is_the_same_with_and_without_the_c_formatter(tmp_path, monkeypatch):
    rows = np.column_stack([np.arange(2400) * 1e-3, _values()[:2400 * 5].reshape(2400, 5)])
    names, units = [f"s{i}" for i in range(5)], ["m"] * 5
    monkeypatch.setattr(recorder, "_CSV_CHUNK_BYTES", 26 * 6 * 700)  # several chunks of 700 rows
    write_results_csv(tmp_path / "c", names, units, rows)
    monkeypatch.setattr(recorder, "format_rows", lambda *a, **k: None)  # no C formatter: savetxt
    write_results_csv(tmp_path / "py", names, units, rows)
    assert (tmp_path / "c" / "results.csv").read_bytes() == (tmp_path / "py" / "results.csv").read_bytes()
    back_names, back = read_results_csv(tmp_path / "c")
    assert back_names == names
    np.testing.assert_array_equal(back, rows)  # 17 digits: every double back exactly (NaNs where NaN)


def test_bad_digits_are_refused(tmp_path):
    with pytest.raises(ValueError, match="digits: expected an integer 1..17, got 18"):
        write_results_csv(tmp_path, ["a"], ["m"], np.zeros((2, 2)), digits=18)
    assert not (tmp_path / "results.csv").exists()

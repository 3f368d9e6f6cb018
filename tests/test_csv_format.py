"""The C formatter of ``results.csv`` (``cosim/c/csv_rows.c``): its own ``%.17g`` against Python's, byte for byte.

Python's ``%``-formatting (its own correctly rounded conversion, not C's printf)
is the reference; glibc's snprintf (``format_rows_snprintf``) is a second one.
"""

from __future__ import annotations

import ctypes
from decimal import Decimal
from fractions import Fraction

import numpy as np
import pytest

from cosim import recorder
from fmu_plant.cache import cache_root

DOUBLE_MAX = 1.7976931348623157e308


@pytest.fixture(scope="module")
def lib() -> ctypes.CDLL:
    built = recorder._csv_library(cache_root())
    assert built is not None, "the C formatter is expected to build here (a C compiler is required)"
    return built


def _c_text(lib: ctypes.CDLL, values: np.ndarray, digits: int = 17, cols: int = 100) -> tuple[list[bytes], int]:
    """The cells format_rows_counting writes for ``values`` (as rows of ``cols``), and how many went to snprintf."""
    values = np.asarray(values, dtype=np.float64)
    pad = -len(values) % cols
    rows = np.ascontiguousarray(np.concatenate([values, np.zeros(pad)]).reshape(-1, cols))
    buffer = ctypes.create_string_buffer(recorder.csv_capacity(*rows.shape))
    fallbacks = ctypes.c_int64(0)
    written = lib.format_rows_counting(rows.ctypes.data, rows.shape[0], cols, digits, buffer, len(buffer),
                                       ctypes.byref(fallbacks))
    assert written >= 0
    cells = buffer.raw[:written].replace(b"\n", b",").split(b",")[:-1]
    return cells[:len(values)], fallbacks.value


def _python_g(v: float, digits: int = 17) -> str:
    """The reference: Python's own correctly rounded ``%.<digits>g`` (not C's printf), NaN as ``nan``."""
    return f"%.{digits}g" % v


def _assert_as_python_formats(lib: ctypes.CDLL, values, digits: int = 17) -> int:
    """Every value written as Python's ``%.<digits>g`` writes it; returns the snprintf fallbacks."""
    values = np.asarray(values, dtype=np.float64)
    cells, fallbacks = _c_text(lib, values, digits)
    wrong = [(v.hex(), got, _python_g(v, digits)) for v, got in zip(values.tolist(), cells, strict=True)
             if got != _python_g(v, digits).encode()]
    assert not wrong, f"{len(wrong)} of {len(values)} differ at {digits} digits, e.g. {wrong[:5]}"
    return fallbacks


def _random_bit_patterns(n: int, seed: int) -> np.ndarray:
    values = np.random.default_rng(seed).integers(0, 2**64, n, dtype=np.uint64, endpoint=False).view(np.float64)
    return values[~np.isnan(values)]


def _simulation_range(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-15, 3, n)


def _halves_at_the_17th_digit() -> list[float]:
    """Doubles exactly halfway between two 17-digit decimals: r / 2^t with 5^(t-1) r an odd 17-digit number x 2.

    (10 D + 5) 10^-t == r / 2^t for 2 D + 1 == 5^(t-1) r.
    """
    rng = np.random.default_rng(3)
    halves = []
    for t in range(3, 24):
        low, high = -(-2 * 10**16 // 5 ** (t - 1)), min(2 * 10**17 // 5 ** (t - 1), 2**53)
        for r in rng.integers(low, high, 40).tolist():
            r |= 1
            if r < high:
                halves.append(r / 2**t)
    return halves


def _decade_roll_ups() -> list[float]:
    """Doubles a hair below a power of ten that round up to it at 17 digits (``1e-79``: ``9.99...95e-80`` and more).

    About one power of ten in 40 has a double within 5e-18 below it.
    """
    ups = []
    for k in range(-307, 309):
        v = float(f"1e{k}")
        for w in (v, float(np.nextafter(v, 0))):
            if Fraction(w) < Fraction(10) ** k and _python_g(w).startswith("1e"):
                ups.append(w)
    return ups


EDGES = [0.0, -0.0, 5e-324, -5e-324, 1e-323, 2.225073858507201e-308, 2.2250738585072014e-308, DOUBLE_MAX,
         -DOUBLE_MAX, np.nextafter(DOUBLE_MAX, 0), 0.1, -0.1, 1 / 3, 2 / 3, 1e16, 1e17, np.nextafter(1e17, 0),
         np.nextafter(1e17, np.inf), 99999999999999999.0, 123456789012345678.0, 1e-4, np.nextafter(1e-4, 0),
         np.nextafter(1e-4, 1), 1e-5, np.nextafter(1e-5, 1), 9.9999999999999995e22, 1e23, 0.5, 1.5, 2.5, 1.0, 2.0,
         10.0, 100.0, 9.5, 2.0**53, 2.0**53 + 2, 2.0**54 + 4, 2.0**63, 2.0**64, 2.0**-1074, 2.0**-1022, 2.0**1023,
         np.inf, -np.inf]


def _powers_of_ten_and_neighbours() -> list[float]:
    values = []
    for k in range(-320, 309):
        v = float(f"1e{k}")
        values += [v, -v, float(np.nextafter(v, 0)), float(np.nextafter(v, np.inf))]
    return values


def test_the_powers_of_ten_are_the_leading_128_bits_of_the_exact_ones(lib):
    t, exponent = (ctypes.c_uint64 * 2)(), ctypes.c_int32()
    for q in range(-307, 341):
        exact = lib.csv_power_of_ten(q, t, ctypes.byref(exponent))
        got = t[0] << 64 | t[1]
        if q >= 0:
            s = (10**q).bit_length() - 128
            want = 10**q >> s if s >= 0 else 10**q << -s
            want_exact = s <= 0 or want << s == 10**q
        else:
            s = -((10**-q).bit_length() + 127)
            want, want_exact = (1 << -s) // 10**-q, False
        assert 2**127 <= want < 2**128
        assert (got, exponent.value, bool(exact)) == (want, s, want_exact), q
        assert bool(exact) == (0 <= q <= 55)  # 5^q < 2^128, as csv_rows.c says
    assert lib.csv_power_of_ten(-308, t, ctypes.byref(exponent)) == -1
    assert lib.csv_power_of_ten(341, t, ctypes.byref(exponent)) == -1


def test_random_bit_patterns_of_every_exponent(lib):
    values = _random_bit_patterns(200_000, seed=11)
    assert len(np.unique(np.frexp(values)[1])) > 2000  # about every binary exponent
    fallbacks = _assert_as_python_formats(lib, values)
    assert fallbacks <= 2  # about one in 2^64 is too close to a half to round here (none expected)


def test_values_in_the_range_of_the_simulations(lib):
    assert _assert_as_python_formats(lib, _simulation_range(100_000, seed=12)) <= 2


def test_edge_cases_powers_of_ten_and_their_neighbours(lib):
    _assert_as_python_formats(lib, EDGES + _powers_of_ten_and_neighbours())
    cells, _ = _c_text(lib, [0.0, -0.0, np.inf, -np.inf, 5e-324, 1e-4, np.nextafter(1e-4, 0), 1e16, 1e17])
    assert cells == [b"0", b"-0", b"inf", b"-inf", b"4.9406564584124654e-324", b"0.0001",
                     b"9.9999999999999991e-05", b"10000000000000000", b"1e+17"]


def test_exact_halves_round_to_even(lib):
    halves = _halves_at_the_17th_digit()
    assert len(halves) > 500
    for v in halves[:50]:  # the generator's claim: 18 significant digits, the last a 5
        digits = Decimal(v).as_tuple().digits
        assert len(digits) == 18 and digits[-1] == 5, v
    assert _assert_as_python_formats(lib, halves + [-v for v in halves]) == 0  # halves have an exact power here
    assert _c_text(lib, [1234567890123456.25, 1234567890123456.75])[0] == [b"1234567890123456.2", b"1234567890123456.8"]


def test_values_that_round_up_into_the_next_decade(lib):
    ups = _decade_roll_ups()
    assert len(ups) >= 10
    _assert_as_python_formats(lib, ups + [-v for v in ups])


def test_nan_of_either_sign_is_nan(lib):
    negative_nan = np.array([0xFFF8000000000001], dtype=np.uint64).view(np.float64)[0]
    assert _c_text(lib, [np.nan, -np.nan, negative_nan, 1.0])[0] == [b"nan", b"nan", b"nan", b"1"]


@pytest.mark.parametrize("digits", range(1, 18))
def test_every_precision(lib, digits):
    values = np.concatenate([_random_bit_patterns(6000, seed=20 + digits), _simulation_range(6000, seed=40 + digits),
                             EDGES, _powers_of_ten_and_neighbours()[::7], _halves_at_the_17th_digit()[::5]])
    _assert_as_python_formats(lib, values, digits)


def test_halves_with_an_inexact_power_go_to_snprintf_and_are_counted(lib):
    # 2^54 + 516 == 18014398509482500: to 14 digits a half, found through 10^-3 (inexact in binary)
    halves = [2.0**54 + 516, 2.0**54 + 1516, -(2.0**54 + 516)]
    assert [int(v) % 1000 for v in halves] == [500, 500, 500]
    assert _assert_as_python_formats(lib, halves, digits=14) == 3
    assert _assert_as_python_formats(lib, halves, digits=17) == 0


def test_snprintf_writes_the_same(lib):
    values = np.concatenate([EDGES, [np.nan, -np.nan], _random_bit_patterns(5000, seed=5), _halves_at_the_17th_digit()])
    rows = np.ascontiguousarray(values[: len(values) // 5 * 5].reshape(-1, 5))
    texts = []
    for function in (lib.format_rows, lib.format_rows_snprintf):
        buffer = ctypes.create_string_buffer(recorder.csv_capacity(*rows.shape))
        written = function(rows.ctypes.data, rows.shape[0], 5, 17, buffer, len(buffer))
        texts.append(buffer.raw[:written])
    assert texts[0] == texts[1]

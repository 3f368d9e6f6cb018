"""The least clearances of a path (controllers.layout.min_clearances) against independent computations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.layout import LayoutError, arm_distance, min_clearances, self_clearance

DELTA = 0.06
BASES = np.array([[0.1, -0.14], [0.3, -0.14]])


def _joints(q: np.ndarray, base: np.ndarray) -> list[tuple[float, float]]:
    pts = [(float(base[0]), float(base[1]))]
    for angle in q:
        x, z = pts[-1]
        pts.append((x + DELTA * math.cos(angle), z + DELTA * math.sin(angle)))
    return pts


def _point_segment(p, a, b) -> float:
    """Distance from p to the segment [a, b], by projection clamped to the segment."""
    ex, ez = b[0] - a[0], b[1] - a[1]
    s = min(1.0, max(0.0, ((p[0] - a[0]) * ex + (p[1] - a[1]) * ez) / (ex * ex + ez * ez)))
    return math.hypot(p[0] - a[0] - s * ex, p[1] - a[1] - s * ez)


def _side(a, b, p) -> float:
    return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])


def _segment_segment(a0, a1, b0, b1) -> float:
    """0 for a proper crossing, else the least distance of an end point from the other segment."""
    if _side(a0, a1, b0) * _side(a0, a1, b1) < 0 and _side(b0, b1, a0) * _side(b0, b1, a1) < 0:
        return 0.0
    return min(_point_segment(a0, b0, b1), _point_segment(a1, b0, b1), _point_segment(b0, a0, a1),
               _point_segment(b1, a0, a1))


def _brute_force(q: np.ndarray, bases: np.ndarray) -> tuple[float, float]:
    """Every pair of elements at every sample, one at a time."""
    clearance = apart = math.inf
    n = q.shape[2]
    for row in q:
        chains = [_joints(row[j], bases[j]) for j in range(len(bases))]
        for c in chains:
            for i in range(n):
                for k in range(i + 2, n):
                    clearance = min(clearance, _segment_segment(c[i], c[i + 1], c[k], c[k + 1]))
        for a in range(len(chains)):
            for b in range(a + 1, len(chains)):
                for i in range(n):
                    for k in range(n):
                        apart = min(apart, _segment_segment(chains[a][i], chains[a][i + 1],
                                                            chains[b][k], chains[b][k + 1]))
    return clearance, apart


def _smooth_path(rng: np.random.Generator, rows: int, n: int = 7) -> np.ndarray:
    """A random walk of a curled arm beside another, (rows, 2, n): the minima fall between bound rows."""
    start = np.stack([np.linspace(0.0, 5.0, n), np.linspace(1.5, 2.5, n)])
    steps = rng.normal(0.0, 0.01, (rows, 2, n)).cumsum(axis=0)
    return start[None] + steps


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_min_clearances_match_a_brute_force_loop(seed):
    rng = np.random.default_rng(seed)
    # A smooth path (the pruning at work) and scattered postures, some folded over or crossing each other.
    q = np.concatenate([_smooth_path(rng, 300), rng.uniform(-1.0, 4.0, (100, 2, 7))])
    clearance, apart = min_clearances(q, BASES, DELTA)
    want_clearance, want_apart = _brute_force(q, BASES)
    assert clearance == pytest.approx(want_clearance, rel=1e-12, abs=1e-15)
    assert apart == pytest.approx(want_apart, rel=1e-12, abs=1e-15)
    # Without the scattered postures (which cross), the minima are those of the smooth path: positive.
    smooth = min_clearances(q[:300], BASES, DELTA)
    assert smooth == pytest.approx(_brute_force(q[:300], BASES), rel=1e-12) and min(smooth) > 0


def test_min_clearances_equal_the_per_sample_functions_exactly():
    rng = np.random.default_rng(7)
    for q in (_smooth_path(rng, 5000), _smooth_path(rng, 777) * 1.3, rng.uniform(-1.0, 4.0, (300, 2, 7))):
        clearance, apart = min_clearances(q, BASES, DELTA)
        assert clearance == min(self_clearance(q[:, j], BASES[j], DELTA).min() for j in range(2))
        assert apart == arm_distance(q[:, 0], BASES[0], q[:, 1], BASES[1], DELTA).min()


def test_min_clearances_find_a_minimum_held_by_one_sample():
    # The arms come close at one sample between the rows of the first bound only.
    q = np.repeat(np.stack([np.linspace(0.0, 5.0, 7), np.linspace(1.5, 2.5, 7)])[None], 1000, axis=0)
    q[613, 1] = np.linspace(1.8, 3.0, 7)  # the arms closer at one sample
    q[614, 0] = np.linspace(0.0, 5.1, 7)  # and the first arm curled tighter at the next
    clearance, apart = min_clearances(q, BASES, DELTA)
    base_clearance, base_apart = _brute_force(q[:1], BASES)
    want_clearance, want_apart = _brute_force(q[610:617], BASES)
    assert 0 < want_apart < base_apart - 0.01 and 0 < want_clearance < base_clearance - 0.001
    assert apart == pytest.approx(want_apart, rel=1e-12)
    assert clearance == pytest.approx(want_clearance, rel=1e-12)


def test_min_clearances_without_pairs_and_bad_shapes():
    q = np.zeros((5, 1, 2))
    assert min_clearances(q, BASES[:1], DELTA) == (math.inf, math.inf)
    with pytest.raises(LayoutError, match=r"expected q of shape \(T >= 1, n_arms, n\)"):
        min_clearances(np.zeros((5, 7)), BASES, DELTA)
    with pytest.raises(LayoutError, match="bases"):
        min_clearances(np.zeros((5, 2, 7)), BASES[:1], DELTA)


@pytest.mark.parametrize("rows", [129, 130, 193])  # the non-finite last row on and off the 64-row stride
def test_posture_metrics_of_a_diverged_run_are_those_of_its_finite_rows(rows):
    """A diverged run ends on a non-finite row: the metrics are those of the postures before it, whatever its index."""
    from cosim.metrics import MetricSpec, posture_metrics

    rng = np.random.default_rng(rows)
    n = 7
    t = np.linspace(0.0, 1.0, rows)
    q = np.stack([np.pi / 2 + 0.3 * np.sin(2 * np.pi * t[:, None] + rng.uniform(0, 1, n)) * np.linspace(0.2, 1, n)
                  for _ in range(2)], axis=1)  # (rows, arms, n)
    names = [f"plant.arm{j}.q[{i}]" for j in (1, 2) for i in range(1, n + 1)]
    data = np.column_stack([t, q.reshape(rows, -1)])
    data[-1, 3] = np.nan
    spec = MetricSpec(period_s=1.0, n_arms=2, arm=1, element=5, scale_e=1.0, scale_de=1.0, reach_radius=0.1,
                      v1=0.5, v2=10.0, n_segments=n, delta=DELTA, bases=tuple(map(tuple, BASES)))
    got = posture_metrics(names, data, spec)
    want = posture_metrics(names, data[:-1], spec)
    assert got == want
    assert all(v is not None and math.isfinite(v) for v in got.values())


def test_the_compiled_minimum_is_the_numpy_one_exactly():
    """controllers/c/clearance.c against the numpy branch and bound it stands in for: the same doubles."""
    from controllers import layout
    from fmu_plant.cache import cache_root

    assert layout._clearance_library(cache_root()) is not None, "expected the C minimum to build here"
    rng = np.random.default_rng(11)
    n = 7
    i, k = (g.ravel() for g in np.indices((n, n)))
    for q in (_smooth_path(rng, 3000), _smooth_path(rng, 129) * 1.7, rng.uniform(-1.0, 4.0, (257, 2, 7)),
              _smooth_path(rng, 1)):
        chains = [layout._joints_xz(q[:, j], BASES[j], DELTA) for j in range(2)]
        apart = k >= i + 2
        for a, b, ii, kk in ((chains[0], chains[0], i[apart], k[apart]), (chains[1], chains[1], i[apart], k[apart]),
                             (chains[0], chains[1], i, k)):
            assert layout._pair_minimum(a, b, ii, kk, DELTA) == layout._min_pair_distance(a, b, ii, kk, DELTA)

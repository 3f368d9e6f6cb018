"""results.csv at an output interval; the metrics of summary.json from every step regardless."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cosim.recorder import read_results_csv
from cosim.run import output_rows, run_scenario
from cosim.scenario import ScenarioError, load

MACHINE = {"wall_time_s", "real_time_factor", "meta", "figures"}


def _summary_and_rows(tmp_path, name: str, output: dict) -> tuple[dict, np.ndarray]:
    scn = load(overrides={"simulation": {"stop": 1.0}, "output": {"animation": False, **output}})
    summary = run_scenario(scn, tmp_path / name, show_progress=False, figures=False)
    _, data = read_results_csv(tmp_path / name)
    return summary, data


def test_metrics_are_those_of_every_step_whatever_the_interval(tmp_path):
    dense, rows_dense = _summary_and_rows(tmp_path, "dense", {"interval": 0.0})
    sparse, rows_sparse = _summary_and_rows(tmp_path, "sparse", {})
    assert sparse["completed"] and dense["completed"]
    numeric = [k for k, v in dense.items() if k not in MACHINE and isinstance(v, float)]
    assert {"rms_error_cycle1_m", "max_abs_force_N", "gain_switch_time_s", "min_arm_distance_m"} & set(numeric)
    for key in numeric:
        assert sparse[key] == pytest.approx(dense[key], rel=1e-12, abs=0), key
    for side in ("dense", "sparse"):
        assert json.loads((tmp_path / side / "summary.json").read_text())["completed"]
    # Every step up to 0.1 s (101 rows), then every 10 ms up to 1 s (90 rows).
    assert len(rows_dense) == 1001 and len(rows_sparse) == 101 + 90
    t = rows_sparse[:, 0]
    np.testing.assert_allclose(np.diff(t[100:]), 0.01, atol=1e-12)
    kept = np.searchsorted(rows_dense[:, 0], t)
    np.testing.assert_array_equal(rows_sparse, rows_dense[kept])


def test_output_rows_keep_the_start_up_the_interval_and_the_last_row():
    t = np.arange(0, 26) * 1e-3
    np.testing.assert_array_equal(output_rows(t, 1e-3, 0.01, 0.0), [0, 10, 20, 25])
    np.testing.assert_array_equal(output_rows(t, 1e-3, 0.01, 0.003), [0, 1, 2, 3, 10, 20, 25])
    np.testing.assert_array_equal(output_rows(t, 1e-3, 0.0, 0.0), np.arange(26))


def test_an_interval_that_is_not_a_whole_number_of_steps_is_refused(tmp_path):
    scn = load(overrides={"simulation": {"stop": 0.1}, "output": {"interval": 0.0105}})
    with pytest.raises(ScenarioError, match=r"output.interval: expected 0 or a multiple of simulation.step"):
        run_scenario(scn, tmp_path / "never", show_progress=False, figures=False)
    assert not (tmp_path / "never").exists()


def test_results_csv_digits_round_the_numbers_and_17_is_exact(tmp_path):
    from cosim.recorder import write_results_csv

    rng = np.random.default_rng(1)
    data = np.c_[np.arange(50) * 1e-3, rng.standard_normal((50, 3)) * 10.0 ** rng.integers(-9, 3, (50, 3))]
    write_results_csv(tmp_path / "exact", ["a", "b", "c"], ["m", "m", "m"], data, digits=17)
    np.testing.assert_array_equal(read_results_csv(tmp_path / "exact")[1], data)
    write_results_csv(tmp_path / "twelve", ["a", "b", "c"], ["m", "m", "m"], data, digits=12)
    back = read_results_csv(tmp_path / "twelve")[1]
    # %.12g keeps 12 significant digits: a relative rounding error of at most 5e-12
    np.testing.assert_array_less(np.abs(back - data), 5e-12 * np.abs(data) + 1e-300)
    with pytest.raises(ValueError, match="digits: expected an integer 1..17, got 18"):
        write_results_csv(tmp_path / "bad", ["a"], ["m"], data[:, :2], digits=18)
    with pytest.raises(ScenarioError, match="output.digits"):
        load(overrides={"output": {"digits": 3}})

"""The paper's experiment in full: built-in scenarios, the layout behind them, the reaching phase."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from controllers.layout import (
    LayoutError,
    arc_guess,
    chain_points,
    offset_start,
    periodic_start,
    posture_report,
    relative_angles,
    search_bases,
    segment_distances,
    self_clearance,
    static_ik,
)
from controllers.trajectory import (
    TrajectoryConfig,
    arm_jacobian,
    bending_gradient,
    desired_joint_trajectory,
    forward_kinematics,
)
from cosim.assembly import block_configs
from cosim.scenario import ScenarioError, builtin_names, load, parse_set

PAPER_BASES = ((0.1, -0.14), (0.3, -0.14))


# -- built-in scenarios and their inheritance ----------------------------------------------


def test_builtins_are_listed_and_paper_is_the_default():
    assert builtin_names()[0] == "paper"
    assert {"paper", "paper-table3", "paper-estimated"} <= set(builtin_names())
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "scenarios"], capture_output=True, text=True)
    assert proc.returncode == 0
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("paper ") and "(default)" in lines[0] and len(lines) == len(builtin_names())
    assert load().data == load("paper").data


def test_paper_is_the_papers_experiment_with_the_papers_law_alone():
    d = load().data
    assert d["trajectory"]["a"] == 0.3 and d["trajectory"]["b"] == 0.1
    assert d["load_estimation"]["enabled"] is False and d["controller"]["compare_conventional"] is True
    assert load("paper-estimated").data["load_estimation"]["enabled"] is True
    t3 = load("paper-table3").data
    assert t3["trajectory"]["a"] == 0.03 and t3["start"]["ik"] == "table3" and not t3["load_estimation"]["enabled"]


def test_a_file_gets_its_bases_values_and_never_a_silent_extension(tmp_path):
    plain = tmp_path / "plain.toml"
    plain.write_text("[simulation]\nstop = 1.0\n")
    scn = load(plain)
    assert scn.data["load_estimation"]["enabled"] is False and scn.data["trajectory"]["a"] == 0.3
    on_t3 = tmp_path / "t3.toml"
    on_t3.write_text('base = "paper-table3"\n[simulation]\nstop = 1.0\n')
    assert load(on_t3).data["trajectory"]["a"] == 0.03
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "papr"\n[simulation]\nstop = 1.0\n')
    with pytest.raises(ScenarioError, match=r"bad.toml.*expected a built-in scenario name.*'papr'"):
        load(bad)


def test_empty_and_binary_files_are_errors_naming_the_file(tmp_path):
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    with pytest.raises(ScenarioError, match=r"empty.toml.*sets nothing"):
        load(empty)
    binary = tmp_path / "blob.toml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe")
    with pytest.raises(ScenarioError, match=r"blob.toml.*binary"):
        load(binary)
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(binary), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "blob.toml" in proc.stderr and not (tmp_path / "o").exists()


@pytest.mark.parametrize("key, fixed_by", [("trajectory.n_arms=3", "plant.arms"),
                                           ("force_distribution.object_length=0.5", "object.length"),
                                           ("trajectory.q0=[[0.0]]", "start.ik")])
def test_keys_other_sections_fix_are_refused(key, fixed_by):
    with pytest.raises(ScenarioError, match=f"set by {fixed_by}"):
        load(overrides=parse_set([key]))


def test_set_takes_fmu_parameter_names_like_sweep_grid():
    assert parse_set(["object.m=1.4"]) == {"plant": {"parameters": {"object.m": 1.4}}}
    assert parse_set(["object.length=0.25"]) == {"object": {"length": 0.25}}
    assert parse_set(["arm1.c[3]=0.1"]) == {"plant": {"parameters": {"arm1.c[3]": 0.1}}}
    assert load(overrides=parse_set(["object.m=1.4"])).data["plant"]["parameters"]["object.m"] == 1.4
    with pytest.raises(ScenarioError, match="simulation.stpo: unknown key"):
        load(overrides=parse_set(["simulation.stpo=2"]))


# -- the layout module: geometry against independent computations ----------------------------


def test_segment_distance_matches_dense_sampling():
    rng = np.random.default_rng(3)
    a0, a1, b0, b1 = (rng.uniform(-1, 1, (400, 2)) for _ in range(4))
    d = segment_distances(a0, a1, b0, b1)
    s = np.linspace(0, 1, 401)
    pa = a0[:, None] + s[None, :, None] * (a1 - a0)[:, None]
    pb = b0[:, None] + s[None, :, None] * (b1 - b0)[:, None]
    brute = np.linalg.norm(pa[:, :, None] - pb[:, None, :], axis=-1).min(axis=(1, 2))
    # Sampling at 1/400 of a segment overestimates the distance by at most half a sample spacing of each segment.
    spacing = (np.linalg.norm(a1 - a0, axis=1) + np.linalg.norm(b1 - b0, axis=1)) / 400
    assert np.all(d <= brute + 1e-12) and np.all(brute - d <= spacing)
    crossing = d == 0
    assert crossing.sum() > 20 and np.all(brute[crossing] <= spacing[crossing])


def test_self_clearance_is_zero_for_a_folded_chain_and_positive_for_an_arc():
    folded = np.array([0.0, 0.0, 2.5, 2.5, 5.0, 5.0, 5.0])  # runs out, back over itself, and out again
    assert self_clearance(folded, np.zeros(2), 0.06) == 0.0
    arc = np.linspace(0.0, 1.5, 7)
    assert self_clearance(arc, np.zeros(2), 0.06) > 0.05


def test_arc_guess_and_static_ik_put_the_tip_on_the_target():
    base, tip = np.array([0.1, -0.14]), np.array([0.0, 0.2])
    for bend in (-1, 1):
        q = arc_guess(base, tip, 7, 0.06, bend)
        assert np.all(np.sign(np.diff(q)) == bend)
        # Equal chords of a circle, symmetric about the base-to-tip chord: exact up to the bisection (1e-15 m).
        assert np.linalg.norm(forward_kinematics(q, base, 0.06) - tip) < 1e-12
        q_opt = static_ik(base, tip, 0.06, q)
        np.testing.assert_allclose(forward_kinematics(q_opt, base, 0.06), tip, atol=1e-10)
        # Optimality, checked independently of IPOPT: grad P = J^T lambda for some multiplier (KKT), and the
        # free-ended elastica is symmetric about the chord's bisector (palindromic relative angles).
        jac = arm_jacobian(q_opt, 0.06)
        grad = bending_gradient(q_opt)
        lam = np.linalg.lstsq(jac.T, grad, rcond=None)[0]
        assert np.linalg.norm(jac.T @ lam - grad) < 1e-8
        rel = np.diff(q_opt)
        np.testing.assert_allclose(rel, rel[::-1], atol=1e-8)
        assert np.all(np.sign(rel) == bend)
    with pytest.raises(LayoutError, match="distance from the base"):
        arc_guess(base, base + [0.5, 0.0], 7, 0.06, 1)


def _paper_trajectory() -> TrajectoryConfig:
    return block_configs(load()).trajectory


def test_periodic_start_repeats_and_offset_start_holds_the_object():
    cfg = _paper_trajectory()
    assert cfg.bases == PAPER_BASES
    period = cfg.period
    times = np.append(np.arange(0.0, 2 * period - 5e-4, 1e-3), 2 * period)
    path = desired_joint_trajectory(cfg, times)
    # q_d(0) is on the periodic orbit: one cycle later the IK is back within the fixed-point tolerance.
    i1 = np.argmin(np.abs(times - period))
    assert np.max(np.abs(path.q[-1] - path.q[0])) < 1e-8
    assert np.max(np.abs(np.interp(period, times, path.q[:, 0, 3]) - path.q[i1, 0, 3])) < 1e-2
    report = posture_report(path.q, path.bases, cfg.delta)
    assert report.max_relative_angle_rad <= math.pi / 3
    assert report.min_self_clearance_m > 0 and report.min_arm_distance_m > 0
    # The start off the path: both tips on the object (its length apart, horizontal), 3 cm above the path start.
    q_start = offset_start(cfg, cfg.q0_array, (0.0, 0.03))
    tips = np.array([forward_kinematics(q_start[j], path.bases[j], cfg.delta) for j in range(2)])
    np.testing.assert_allclose(tips[1] - tips[0], [0.2, 0.0], atol=1e-10)
    np.testing.assert_allclose(tips.mean(axis=0), [cfg.x0, cfg.z0 + cfg.b + 0.03], atol=1e-10)
    # Same bending branch as q_d(0): the relative angles keep their signs.
    assert np.all(np.sign(relative_angles(q_start)) == np.sign(relative_angles(cfg.q0_array)))


def test_periodic_start_needs_the_posture_term():
    cfg = replace(_paper_trajectory(), posture_gain=0.0)
    with pytest.raises(LayoutError, match="posture_gain > 0"):
        periodic_start(cfg, (-1, 1))


@pytest.mark.slow
def test_the_search_around_the_paper_bases_finds_them():
    cfg = replace(_paper_trajectory(), bases=None, q0=None)
    best, candidates = search_bases(cfg, [0.09, 0.1, 0.11], [-0.15, -0.14, -0.13])
    assert best.bases == PAPER_BASES and best.bends == (-1, 1)
    # The other bend pairs cross the arms (or one arm over itself).
    crossing = [c for c in candidates if c.bases == PAPER_BASES and c.bends != (-1, 1)]
    assert all(c.report is not None and c.report.min_arm_distance_m == 0.0 for c in crossing)


def test_chain_points_end_at_the_tip():
    q = np.array([0.3, 0.2, -0.1])
    pts = chain_points(q, np.array([1.0, 2.0]), 0.5)
    np.testing.assert_allclose(pts[-1], forward_kinematics(q, np.array([1.0, 2.0]), 0.5))
    np.testing.assert_allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1), 0.5)


# -- the paper's experiment (acceptance) ---------------------------------------------------


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    """The default run (paper scenario, DSMC and the conventional baseline) through the CLI."""
    out = tmp_path_factory.mktemp("paper") / "results"
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--out", str(out), "-q"],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    return out, json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_paper_run_meets_the_papers_claims(paper_run):
    out, s = paper_run
    assert "a = 0.3" in (out / "scenario.toml").read_text()
    assert s["rms_error_cycle2_m"] <= 1e-3 and s["rms_error_cycle2_m"] <= 0.1 * s["rms_error_cycle1_m"]
    assert s["max_abs_force_N"] <= 50.0
    step = s["meta"]["step_s"]
    assert s["gain_switch_time_s"] is not None and s["gain_switch_time_s"] >= 20 * step
    conv = s["reach_time_conventional_s"]
    assert s["reach_time_dsmc_s"] is not None and (conv is None or s["reach_time_dsmc_s"] < conv)
    assert s["max_relative_angle_rad"] <= math.pi / 3
    assert s["min_self_clearance_m"] > 0 and s["min_arm_distance_m"] > 0
    assert s["ik_cycle_repeat_rad"] <= 1e-3
    assert s["initial_error_m"] == pytest.approx(0.03, abs=1e-9)
    assert s["max_error_cycle2_m"] < s["max_error_cycle1_m"]
    for fig in ("fig08_gain_k.png", "fig10_phase_conventional.png", "fig11_phase_dsmc.png", "fig12_object_path.png"):
        assert (out / "figures" / fig).stat().st_size > 0


def _paper_summary(mass: float, estimation: bool) -> dict:
    from plant_util import closed_loop_summary

    return closed_loop_summary(load("paper", {"plant": {"parameters": {"object.m": mass}},
                                              "controller": {"compare_conventional": False},
                                              "load_estimation": {"enabled": estimation}}))


@pytest.mark.slow
@pytest.mark.parametrize("mass", [0.8, 1.4])
@pytest.mark.parametrize("estimation", [False, True])
def test_paper_run_over_the_mass_range(mass, estimation):
    s = _paper_summary(mass, estimation)
    assert s["rms_error_cycle2_m"] <= 1e-3 and s["max_abs_force_N"] <= 50.0
    if estimation:
        assert s["rms_error_cycle2_m"] <= 0.1 * s["rms_error_cycle1_m"]

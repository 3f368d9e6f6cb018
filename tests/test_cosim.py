"""The co-simulation master, scenario files, the CLI and the paper scenario end to end."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controllers.block import Block
from cosim.assembly import assemble
from cosim.master import Connection, Master, WiringError
from cosim.recorder import read_results_csv
from cosim.scenario import ScenarioError, load, parse_set

ROOT = Path(__file__).resolve().parents[1]


class _Gain(Block):
    name = "gain"

    def __init__(self, n_in: int, n_out: int) -> None:
        self.inputs = tuple(f"u[{i}]" for i in range(1, n_in + 1))
        self.outputs = tuple(f"y[{i}]" for i in range(1, n_out + 1))
        self.units = {}

    def step(self, t, u):
        return np.zeros(len(self.outputs))


# -- wiring --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_assembly():
    # paper-table3 starts on the path: the orderings differ by the one-step delay of a slow motion only.
    scn = load("paper-table3", {"simulation": {"stop": 0.05}, "controller": {"compare_conventional": False}})
    return scn, assemble(scn)


def test_wiring_errors_name_the_nearest_candidates(small_assembly):
    _, asm = small_assembly
    m = asm.master
    conns = list(m.connections)
    bad = [c if c.target != "plant.arm1.T[1]" else Connection("controller.arm1.T[11]", c.target) for c in conns]
    with pytest.raises(WiringError, match=r"expected an output of controller; nearest: arm1\.T\[1\]"):
        Master(m.plant, m.blocks, bad, 1e-3)
    with pytest.raises(WiringError, match="inputs left unconnected: arm1.T"):
        Master(m.plant, m.blocks, [c for c in conns if not c.target.startswith("plant.arm1.T")], 1e-3)
    with pytest.raises(WiringError, match="expected one source"):
        Master(m.plant, m.blocks, [*conns, Connection("controller.arm2.T[1]", "plant.arm1.T[1]")], 1e-3)
    with pytest.raises(WiringError, match="nearest blocks: controller"):
        Master(m.plant, m.blocks, [*conns, Connection("controler.arm2.T[1]", "plant.arm1.T[1]")], 1e-3)
    with pytest.raises(WiringError, match="ordering"):
        Master(m.plant, m.blocks, conns, 1e-3, ordering="seidel")


def test_gauss_seidel_and_jacobi_orderings_agree_to_one_step(small_assembly):
    """Jacobi adds one step of delay on each connection: close to, but not equal to, Gauss-Seidel."""
    scn, asm = small_assembly
    gs = asm.master.run(0.05)
    jac = Master(asm.master.plant, asm.master.blocks, asm.master.connections, asm.master.step, "jacobi").run(0.05)
    assert gs.completed and jac.completed
    x_gs, x_j = gs.column("plant.object.x"), jac.column("plant.object.x")
    assert 0 < np.abs(x_gs - x_j).max() < 1e-4


def test_multirate_controller_holds_its_outputs():
    scn = load(overrides={"simulation": {"stop": 0.02, "controller_every": 4},
                          "controller": {"compare_conventional": False}})
    res = assemble(scn).master.run(0.02)
    torque = res.column("controller.arm1.T[1]")
    assert np.all(torque[0:4] == torque[0]) and torque[4] != torque[3]


def test_load_estimate_holds_under_a_multirate_controller():
    """Torques held over 4 steps make the forces jump every 4th sample; the estimate must not care.

    The held-force rule pairs each step with the force under that step's torques (a trapezoid,
    which straddles the jumps, was off by 7e-4 kg here). 1e-4 kg: see the acceptance test below.
    """
    scn = load("paper-table3", {"simulation": {"stop": 3.0, "controller_every": 4},
                                "plant": {"parameters": {"object.m": 1.4}},
                                "controller": {"compare_conventional": False}, "load_estimation": {"enabled": True}})
    res = assemble(scn).master.run(3.0)
    assert res.completed, res.message
    late = res.data[:, 0] > 1.0
    assert np.abs(res.column("load.object.mass_estimate")[late] - 1.4).max() < 1e-4


class _Stateful(Block):
    name = "stateful"
    inputs = ()
    outputs = ("y[1]", "y[2]")

    def __init__(self, start: list[float]) -> None:
        self.units, self.start, self.value = {}, start, [9.0]

    def reset(self) -> None:
        self.value = list(self.start)

    def initial_outputs(self) -> np.ndarray:
        return np.array(self.value)

    def step(self, t, u):
        return np.array([t, t])[: len(self.value)]


def test_initial_outputs_are_read_after_reset_and_checked(small_assembly):
    scn, asm = small_assembly
    m = asm.master
    # before reset() the block's value has the wrong shape: the run only succeeds if reset() comes first
    good = Master(m.plant, {**m.blocks, "stateful": _Stateful([1.0, 2.0])}, m.connections, m.step, "jacobi")
    assert good.run(0.002).completed
    bad = Master(m.plant, {**m.blocks, "stateful": _Stateful([1.0])}, m.connections, m.step, "jacobi")
    with pytest.raises(WiringError, match=r"stateful\.initial_outputs\(\): expected shape \(2,\), got \(1,\)"):
        bad.run(0.002)


# -- scenario validation -------------------------------------------------------------


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"simulation": {"ordring": "jacobi"}}, r"simulation\.ordring: unknown key \(did you mean 'ordering'\?\)"),
        ({"simulation": {"step": -1.0}}, r"simulation\.step: expected a communication step in \(0, 1\] s"),
        ({"simulation": {"stop": "long"}}, r"simulation\.stop: expected a positive stop time"),
        ({"plant": {"arms": 7}}, r"plant\.arms: expected an integer 1\.\.4, got 7"),
        ({"plant": {"arm_model": "heavy"}}, r"plant\.arm_model: expected 'lightweight' or 'distributed'"),
        ({"plant": {"fmu": "/nonexistent/plant.fmu"}}, r"plant\.fmu: expected an existing \.fmu file"),
        ({"plant": {"parameters": {"object.m": "heavy"}}}, r"plant\.parameters\.object\.m: expected a finite"),
        ({"controller": {"type": "pid"}}, r"controller\.type: expected 'dsmc', 'conventional' or a block class"),
        ({"output": {"animation": 1}}, r"output\.animation: expected true or false"),
        ({"sweep": {}}, r"sweep: unknown section"),
        ({"load_estimation": {"enabled": "yes"}}, r"load_estimation\.enabled: expected true or false"),
        ({"load_estimation": {"time_constant": 0}}, r"load_estimation\.time_constant: expected a filter time"),
        ({"load_estimation": {"max_mas": 2.0}}, r"load_estimation\.max_mas: unknown key \(did you mean 'max_mass'"),
    ],
)
def test_bad_scenarios_get_one_clear_error(overrides, message):
    with pytest.raises(ScenarioError, match=message):
        load(overrides=overrides)


def test_delegated_sections_are_validated_by_their_blocks():
    with pytest.raises(ScenarioError, match=r"\[trajectory\].*omeg"):
        assemble(load(overrides={"trajectory": {"omeg": 1.0}}))
    with pytest.raises(ScenarioError, match=r"\[controller\.gains\].*v2"):
        assemble(load(overrides={"controller": {"gains": {"v2": -1.0}}}))
    with pytest.raises(ScenarioError, match=r"\[force_distribution\].*mu"):
        assemble(load(overrides={"force_distribution": {"mu": 0.0}}))
    with pytest.raises(ScenarioError, match=r"load_estimation\.min_mass, max_mass: .*force_distribution\.mass"):
        assemble(load(overrides={"load_estimation": {"enabled": True, "min_mass": 2.0}}))


def test_load_estimation_switch_adds_or_removes_the_load_block():
    on = assemble(load(overrides={"simulation": {"stop": 0.01}, "load_estimation": {"enabled": True}}))
    off = assemble(load(overrides={"simulation": {"stop": 0.01}, "load_estimation": {"enabled": False}}))
    assert "load" in on.master.blocks and "load" not in off.master.blocks
    assert on.master.blocks["force"].inputs[-1] == "object.mass_estimate"
    assert "object.mass_estimate" not in off.master.blocks["force"].inputs
    assert on.meta["load_estimation"] and not off.meta["load_estimation"]


def test_set_parses_typed_values_and_fmu_names():
    out = parse_set(["plant.parameters.object.m=1.4", "simulation.stop=2", "controller.type=conventional",
                     "output.animation=false"])
    assert out == {"plant": {"parameters": {"object.m": 1.4}}, "simulation": {"stop": 2},
                   "controller": {"type": "conventional"}, "output": {"animation": False}}
    with pytest.raises(ScenarioError, match="expected key=value"):
        parse_set(["simulation.stop"])


def test_scenario_file_round_trips(tmp_path):
    scn = load()
    path = tmp_path / "s.toml"
    path.write_text(scn.to_toml())
    assert load(path).data == scn.data
    bad = tmp_path / "bad.toml"
    bad.write_text("[simulation]\nstep = [\n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load(bad)


def test_bad_cli_input_writes_nothing(tmp_path):
    out = tmp_path / "never"
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--out", str(out), "--set", "plant.arms=9"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "plant.arms: expected an integer 1..4, got 9" in proc.stderr
    assert not out.exists()


# -- the main command ----------------------------------------------------------------


def _readme_main_command() -> list[str]:
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```bash\n# main job[^\n]*\n(.*?)\n```", text, re.S)
    assert block, "README must hold the main-job command block"
    command = block.group(1).strip()
    run = command[command.index("tentacle-cosim run"):]
    return shlex.split(run)


def test_readme_main_command_runs_and_writes_parsable_outputs(tmp_path):
    """The README's main command exactly as written, with a shortened horizon."""
    argv = _readme_main_command() + ["--set", "simulation.stop=1.0"]
    exe = Path(sys.executable).with_name("tentacle-cosim")
    argv[0] = str(exe) if exe.exists() else argv[0]
    proc = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / argv[argv.index("--out") + 1]
    summary = json.loads((out / "summary.json").read_text())
    for key in ["rms_error_cycle1_m", "rms_error_cycle2_m", "max_abs_force_N", "max_constraint_drift_m",
                "reach_time_dsmc_s", "reach_time_conventional_s", "wall_time_s", "simulated_time_s",
                "real_time_factor"]:
        assert key in summary
    assert summary["completed"] and summary["simulated_time_s"] == pytest.approx(1.0)
    names, data = read_results_csv(out)
    assert data.shape == (101 + 90, 1 + len(names)) and data[0, 0] == 0.0  # every step to 0.1 s, then 10 ms
    units = json.loads((out / "results.units.json").read_text())
    assert units["plant.arm1.F.x"] == "N" and units["time"] == "s"
    for fig in ["fig08_gain_k.png", "fig09_errors.png", "fig10_phase_conventional.png", "fig11_phase_dsmc.png",
                "fig12_object_path.png", "forces.png"]:
        assert (out / "figures" / fig).read_bytes()[:4] == b"\x89PNG"
    assert (out / "animation.gif").read_bytes()[:3] == b"GIF"
    assert load(out / "scenario.toml").data["simulation"]["stop"] == 1.0
    # plot renders the figures again from the saved results alone.
    (out / "figures" / "fig09_errors.png").unlink()
    proc = subprocess.run([argv[0], "plot", str(out), "--no-animation"], capture_output=True, text=True)
    assert proc.returncode == 0 and (out / "figures" / "fig09_errors.png").exists()


def test_divergence_stops_with_a_message_and_keeps_the_record(tmp_path):
    scn = load(overrides={"simulation": {"stop": 0.2}, "metrics": {"max_drift": 1e-20},
                          "controller": {"compare_conventional": False}, "output": {"animation": False}})
    from cosim.run import run_scenario

    summary = run_scenario(scn, tmp_path, show_progress=False, figures=False)
    assert not summary["completed"] and "constraint drift" in summary["message"]
    names, data = read_results_csv(tmp_path)
    assert len(data) >= 1


# -- the paper scenario (acceptance) ---------------------------------------------------


def _run(mass: float, controller: str = "dsmc", estimation: bool = True, scenario: str = "paper-table3") -> dict:
    from plant_util import closed_loop_summary

    return closed_loop_summary(load(scenario, {"plant": {"parameters": {"object.m": mass}},
                                               "controller": {"compare_conventional": False},
                                               "load_estimation": {"enabled": estimation}}), controller)


@pytest.mark.slow
@pytest.mark.parametrize("mass", [0.8, 1.0, 1.4])
def test_table3_scenario_dsmc_tracks_within_1mm_over_the_mass_range(mass):
    """paper-table3 with estimation on, the coordinator still tuned for (and starting at) 1 kg."""
    s = _run(mass)
    assert s["rms_error_cycle2_m"] <= 1e-3
    assert s["rms_error_cycle2_m"] <= 0.1 * s["rms_error_cycle1_m"]
    assert s["max_abs_force_N"] <= 50.0
    assert s["max_constraint_drift_m"] <= 1e-8
    # The estimator's bound on the ideal ellipse is (h / 2) m max|a'| / (g - max|a|) < 4e-6 kg; the closed
    # loop's within-step jerk adds to it (up to 4e-5 kg after 1 s). 1e-4 kg is what matters for tracking:
    # the offset scales with the mass error (0.58 mm per 0.4 kg), so 1e-4 kg leaves < 0.2 um.
    assert s["mass_estimate_final_kg"] == pytest.approx(mass, abs=1e-4)


@pytest.mark.slow
def test_without_estimation_the_mass_error_is_a_steady_offset_within_1mm():
    """The paper's law alone on paper-table3: within 1 mm, but the same in both cycles."""
    s = _run(1.4, estimation=False)
    assert s["mass_estimate_final_kg"] is None
    assert s["rms_error_cycle2_m"] <= 1e-3
    assert s["rms_error_cycle2_m"] >= 0.9 * s["rms_error_cycle1_m"]


@pytest.mark.slow
def test_table3_dsmc_reaches_the_origin_before_the_conventional_controller():
    dsmc, conv = _run(1.0), _run(1.0, "conventional")
    assert dsmc["reach_time_s"] is not None
    assert conv["reach_time_s"] is None or dsmc["reach_time_s"] < conv["reach_time_s"]


def test_fmi3_plant_gives_the_same_closed_loop_as_fmi2():
    runs = {}
    for fmi in ("2", "3"):
        scn = load(overrides={"plant": {"fmi": fmi}, "simulation": {"stop": 0.2},
                              "controller": {"compare_conventional": False}})
        runs[fmi] = assemble(scn).master.run(0.2)
    assert runs["2"].completed and runs["3"].completed
    np.testing.assert_array_equal(runs["2"].data, runs["3"].data)


def test_set_keeps_string_keys_strings():
    assert parse_set(["plant.fmi=3"]) == {"plant": {"fmi": "3"}}
    assert load(overrides=parse_set(["plant.fmi=3"])).data["plant"]["fmi"] == "3"

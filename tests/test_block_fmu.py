"""Controller blocks as Co-Simulation FMUs (issue 16 item 1): validity, equivalence, FMU state, bad calls.

The FMUs are built once per session into the test cache (conftest.py). The
reference is the Python block inside a real closed-loop run of the
``paper-estimated`` scenario (all four blocks, the force distribution with
the mass input) and of ``paper`` (the force distribution with its own mass):
every input a block read is recorded, fed to its FMU, and every output is
compared at every step.

Tolerance: the FMU evaluates the same CasADi-generated C (the IK step, the
law, the sqpmethod + qrqp solve as sub-functions of ``blk_step``) compiled by
the same compiler with the same ``-O2``, and the Python-side logic (status
classification, warm start and retry, the estimator update) with the same
floating-point operations in the same order; the outputs are then identical,
and the issue's 1e-12 (relative to max(1, |y|)) bounds any difference.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from block_fmu_util import BlockFmu, record_closed_loop, run_sequence
from fmpy.fmi1 import FMICallException
from plant_util import rebuilt_from_sources

from cosim.scenario import load
from fmu_plant.block_fmu import BlockFmuError, build_block_fmu
from fmu_plant.block_models import BLOCK_KINDS

TOL = 1e-12
STOP = 2.0


def assert_close(y: np.ndarray, expected: np.ndarray) -> None:
    """Every output at every step within TOL relative to max(1, |expected|)."""
    assert y.shape == expected.shape
    err = np.abs(y - expected) / np.maximum(1.0, np.abs(expected))
    where = np.unravel_index(np.argmax(err), err.shape) if err.size else ()
    assert err.max(initial=0.0) <= TOL, f"largest difference {err.max(initial=0.0):.3g} at {where}"


@pytest.fixture(scope="session")
def recordings():
    cache = {}

    def get(scenario: str):
        if scenario not in cache:
            cache[scenario] = record_closed_loop(scenario, STOP)
        return cache[scenario]

    return get


@pytest.fixture(scope="session")
def block_fmus():
    built = {}

    def get(kind: str, scenario: str = "paper-estimated", fmi: int = 2):
        key = (kind, scenario, fmi)
        if key not in built:
            built[key] = build_block_fmu(kind, load(scenario), fmi)
        return built[key]

    return get


CASES = [(kind, "paper-estimated") for kind in BLOCK_KINDS] + [("force", "paper")]


# -- build requests --------------------------------------------------------------------------------


def test_bad_kind_is_a_named_value_error():
    with pytest.raises(ValueError, match="kind: expected one of trajectory, force, controller, load, got 'plan'"):
        build_block_fmu("plan", load("paper"))


def test_absent_load_estimator_is_a_named_value_error():
    with pytest.raises(BlockFmuError, match="load_estimation.*no load estimator"):
        build_block_fmu("load", load("paper"))


def test_bad_fmi_version():
    with pytest.raises(ValueError, match="fmi_version: expected 2 or 3, got 4"):
        build_block_fmu("trajectory", load("paper"), 4)


def test_user_controller_is_refused():
    scn = load("paper", {"controller": {"type": "tests.nothing:Controller"}})
    with pytest.raises(BlockFmuError, match="controller.type: expected 'dsmc' or 'conventional'"):
        build_block_fmu("controller", scn)


# -- validity and equivalence -------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("fmi", [2, 3])
@pytest.mark.parametrize("kind", BLOCK_KINDS)
def test_fmpy_validate(block_fmus, kind, fmi):
    from fmpy import simulate_fmu
    from fmpy.validation import validate_fmu

    path = block_fmus(kind, fmi=fmi)
    assert path.name.startswith(f"tentacle_{kind}-fmi{fmi}-")
    assert validate_fmu(str(path)) == []
    # an importer's plain run with the inputs at their start values (the mass input starts at the nominal mass)
    result = simulate_fmu(str(path), stop_time=0.01)
    assert len(result) == 11 and np.all(np.isfinite(result[list(result.dtype.names)[1]]))


@pytest.mark.slow
@pytest.mark.parametrize("fmi", [2, 3])
@pytest.mark.parametrize(("kind", "scenario"), CASES)
def test_matches_python_block_step_by_step(recordings, block_fmus, kind, scenario, fmi):
    rec = recordings(scenario)
    ref = rec["blocks"][kind]
    fmu = BlockFmu(block_fmus(kind, scenario, fmi))
    try:
        assert tuple(fmu.inputs) == ref["inputs"]
        assert tuple(fmu.outputs) == ref["outputs"]
        fmu.initialize()
        y = run_sequence(fmu, rec["times"], ref["u"], rec["step"])
    finally:
        fmu.close()
    assert y.shape == ref["y"].shape == (round(STOP / rec["step"]) + 1, len(ref["outputs"]))
    err = np.abs(y - ref["y"]) / np.maximum(1.0, np.abs(ref["y"]))
    worst = np.unravel_index(np.argmax(err), err.shape)
    assert err.max() <= TOL, f"{ref['outputs'][worst[1]]} at t = {rec['times'][worst[0]]}: {err.max():.3g}"


def test_recording_exercises_the_blocks(recordings):
    rec = recordings("paper-estimated")
    assert np.ptp(rec["blocks"]["load"]["y"]) > 1e-4  # the estimate moves (2.4e-4 kg here)
    status = rec["blocks"]["force"]["y"][:, -1]
    assert np.all(status == 0)
    assert np.ptp(rec["blocks"]["controller"]["y"][:, 0]) > 0.1  # torques vary


# -- FMU state ---------------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("fmi", [2, 3])
@pytest.mark.parametrize("kind", BLOCK_KINDS)
def test_state_get_set_and_serialize(recordings, block_fmus, kind, fmi):
    rec = recordings("paper-estimated")
    ref = rec["blocks"][kind]
    times, u, h = rec["times"], ref["u"], rec["step"]
    mid = int(round(1.0 / h))
    fmu = BlockFmu(block_fmus(kind, fmi=fmi))
    try:
        fmu.initialize()
        for k in range(mid):
            fmu.set_inputs(u[k])
            fmu.do_step(float(times[k]), h)
        state = fmu.get_state()
        blob = fmu.serialize(state)
        first = run_sequence(fmu, times[mid:], u[mid:], h)
        fmu.set_state(state)
        again = run_sequence(fmu, times[mid:], u[mid:], h)
        restored = fmu.deserialize(blob)
        fmu.set_state(restored)
        third = run_sequence(fmu, times[mid:], u[mid:], h)
    finally:
        fmu.close()
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(first, third)
    assert_close(first, ref["y"][mid:])


# -- bad calls ------------------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("fmi", [2, 3])
def test_bad_calls_return_errors(block_fmus, fmi):
    fmu = BlockFmu(block_fmus("force", fmi=fmi))
    try:
        with pytest.raises(FMICallException):  # doStep before initialization
            fmu.do_step(0.0, 1e-3)
        fmu.initialize()
        with pytest.raises(FMICallException):  # unknown value reference
            (fmu.fmu.getReal if fmi == 2 else fmu.fmu.getFloat64)([10_000])
        with pytest.raises(FMICallException):  # NaN input
            fmu.set(["object.ddx_d"], [float("nan")])
        with pytest.raises(FMICallException):  # not a multiple of dt = 1 ms
            fmu.do_step(0.0, 1.5e-3)
        with pytest.raises(FMICallException):  # a mass of 0 kg
            fmu.set(["object.mass_estimate"], [0.0])
            fmu.outputs_now()
        fmu.set(["object.mass_estimate"], [1.0])
        fmu.do_step(0.0, 2e-3)  # two block steps: still usable after the refused calls
        assert fmu.get(["force.status"])[0] == 0.0
    finally:
        fmu.close()
    traj = BlockFmu(block_fmus("trajectory", fmi=fmi))
    try:
        traj.initialize()
        with pytest.raises(FMICallException):  # a fixed parameter after initialization
            traj.set(["trajectory.delta"], [0.05])
        traj.set(["trajectory.a"], [0.25])  # tunable
        with pytest.raises(FMICallException):
            traj.set(["trajectory.kp"], [1e6])  # beyond the RK4 bound kp dt < 1
        with pytest.raises(FMICallException):
            traj.do_step(0.5, 1e-3)  # not the FMU's time
        traj.do_step(0.0, 1e-3)
        traj.set(["trajectory.min_singular_value"], [10.0])  # every arm is "singular" against a 10 m guard
        with pytest.raises(FMICallException):
            traj.outputs_now()
        with pytest.raises(FMICallException):
            traj.do_step(1e-3, 1e-3)
        traj.set(["trajectory.min_singular_value"], [1e-4])
        traj.do_step(1e-3, 1e-3)  # the refused step changed nothing
    finally:
        traj.close()


@pytest.mark.slow
def test_model_exchange_is_refused(block_fmus):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Model

    path = block_fmus("trajectory")
    md = read_model_description(str(path))
    assert md.modelExchange is None
    me = FMU2Model(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier="tentacle_trajectory",
                   instanceName="me")
    with pytest.raises(Exception, match="nstantiat"):
        me.instantiate()


# -- CLI -------------------------------------------------------------------------------------------------------


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True)


@pytest.mark.slow
def test_cli_build_block_fmu(tmp_path, block_fmus):
    block_fmus("trajectory", fmi=3)  # cached: the CLI takes it from the cache
    out = tmp_path / "traj.fmu"
    proc = _cli("build-fmu", "--block", "trajectory", "paper-estimated", "--fmi", "3", "-o", str(out), "-q")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(str(out))
    assert out.read_bytes() == build_block_fmu("trajectory", load("paper-estimated"), 3).read_bytes()


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("cmake") is None, reason="fmpy's build_platform_binary needs cmake")
@pytest.mark.parametrize("fmi", [2, 3])
def test_fmu_rebuilds_from_its_sources(block_fmus, tmp_path, fmi):
    """``fmpy compile`` (CMake, from SourceFiles or sources/buildDescription.xml) rebuilds the binary from the
    shipped sources alone: the discrete core, the C it shares with the plant core, the wrapper, the model."""
    from fmpy import simulate_fmu

    path = block_fmus("trajectory", fmi=fmi)
    rebuilt = rebuilt_from_sources(path, tmp_path)
    sources = {p.name for p in (tmp_path / "unzipped" / "sources").iterdir()}
    assert {"core.c", "core.h", "core_common.c", "core_common.h"} <= sources
    a, b = simulate_fmu(str(path), stop_time=0.5), simulate_fmu(str(rebuilt), stop_time=0.5)
    assert len(a) == len(b) == 501
    for name in a.dtype.names:
        # Other compiler flags (CMake Release) may reorder floating-point operations.
        np.testing.assert_allclose(b[name], a[name], rtol=0, atol=1e-10, err_msg=name)


@pytest.mark.slow
def test_the_shared_core_is_part_of_the_cache_key(block_fmus, monkeypatch):
    """A change of c/core_common.c gives a new block FMU, which ships the changed file."""
    from fmu_plant import block_fmu

    cached = block_fmus("trajectory")
    original = block_fmu._c_source

    def changed(*parts: str) -> str:
        return original(*parts) + ("/* changed */\n" if parts == ("core_common.c",) else "")

    monkeypatch.setattr(block_fmu, "_c_source", changed)
    path = build_block_fmu("trajectory", load("paper-estimated"), 2)
    assert path != cached
    with zipfile.ZipFile(path) as z:
        assert z.read("sources/core_common.c").decode().endswith("/* changed */\n")


def test_cli_bad_block_and_absent_block():
    proc = _cli("build-fmu", "--block", "plant")
    assert proc.returncode == 2
    assert "invalid choice: 'plant'" in proc.stderr
    proc = _cli("build-fmu", "--block", "load", "paper", "-q")
    assert proc.returncode == 2
    assert "no load estimator" in proc.stderr
    proc = _cli("build-fmu", "paper")
    assert proc.returncode == 2
    assert "SCENARIO (paper): expected only with --block" in proc.stderr


# -- parameters -----------------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("fmi", [2, 3])
def test_tuned_parameters_match_a_python_block_with_that_configuration(recordings, block_fmus, fmi):
    """Parameters set in initialization mode act as the same configuration of the Python block."""
    from dataclasses import replace

    from controllers.dsmc import DsmcController
    from controllers.load_estimation import LoadEstimator
    from controllers.trajectory import TrajectoryBlock
    from cosim.assembly import block_configs

    rec = recordings("paper-estimated")
    configs = block_configs(rec["scenario"])
    times, h = rec["times"], rec["step"]
    g_c = np.array(configs.gains.G_c)
    g_c[0, 4] *= 1.5
    v2 = np.array(configs.gains.v2)
    v2[1, :] = 7.0
    python_blocks = {
        "controller": (DsmcController(configs.gains.replace(G_c=g_c, v2=v2)),
                       {"gains.arm1.G_c[5]": g_c[0, 4], **{f"gains.arm2.v2[{i}]": 7.0 for i in range(1, 8)}}),
        "trajectory": (TrajectoryBlock(replace(configs.trajectory, a=0.25, kp=20.0), dt=h),
                       {"trajectory.a": 0.25, "trajectory.kp": 20.0}),
        "load": (LoadEstimator(replace(configs.load, time_constant=0.02), h), {"load.time_constant": 0.02}),
    }
    for kind, (blk, params) in python_blocks.items():
        u = rec["blocks"][kind]["u"]
        expected = np.array([blk.step(float(t), u[k].copy()).copy() for k, t in enumerate(times)])
        fmu = BlockFmu(block_fmus(kind, fmi=fmi), parameters=params)
        try:
            fmu.initialize()
            y = run_sequence(fmu, times, u, h)
        finally:
            fmu.close()
        assert not np.array_equal(expected, rec["blocks"][kind]["y"]), kind  # the parameters change the outputs
        err = np.abs(y - expected) / np.maximum(1.0, np.abs(expected))
        assert err.max() <= TOL, kind


@pytest.mark.slow
def test_tunable_parameter_changes_between_steps(recordings, block_fmus):
    """A tunable gain set at a communication point acts from that point on (the controller is memoryless)."""
    from controllers.dsmc import DsmcController
    from cosim.assembly import block_configs

    rec = recordings("paper-estimated")
    gains = block_configs(rec["scenario"]).gains
    g_c = gains.G_c * 2.0
    u = rec["blocks"]["controller"]["u"]
    times, h = rec["times"], rec["step"]
    after = DsmcController(gains.replace(G_c=g_c))
    names = [f"gains.arm{j}.G_c[{i}]" for j in (1, 2) for i in range(1, 8)]
    fmu = BlockFmu(block_fmus("controller"))
    try:
        fmu.initialize()
        y = run_sequence(fmu, times[:500], u[:500], h, advance_last=True)
        fmu.set(names, g_c.ravel())
        y2 = run_sequence(fmu, times[500:], u[500:], h)
    finally:
        fmu.close()
    assert_close(y, rec["blocks"]["controller"]["y"][:500])
    expected = np.array([after.step(float(t), u[500 + k].copy()).copy() for k, t in enumerate(times[500:])])
    assert np.max(np.abs(y2 - expected) / np.maximum(1.0, np.abs(expected))) <= TOL


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["dsmc", "conventional"])
def test_model_based_controller_matches_python_block(recordings, controller):
    """controller.model = "plant" (distributed arms): the FMU of the model-based law, driven by recorded inputs."""
    from controllers.model_based import ModelBasedConventionalController, ModelBasedDsmcController
    from cosim.assembly import block_configs

    scn = load("paper", {"plant": {"arm_model": "distributed"}, "controller": {"type": controller}})
    configs = block_configs(scn)
    assert configs.arm is not None
    cls = ModelBasedDsmcController if controller == "dsmc" else ModelBasedConventionalController
    blk = cls(configs.gains, configs.arm)
    rec = recordings("paper-estimated")
    u, times, h = rec["blocks"]["controller"]["u"], rec["times"], rec["step"]
    expected = np.array([blk.step(float(t), u[k].copy()).copy() for k, t in enumerate(times)])
    fmu = BlockFmu(build_block_fmu("controller", scn))
    try:
        assert tuple(fmu.outputs) == blk.outputs
        assert "arm_model.arm2.m[7]" in fmu.vr
        fmu.initialize()
        y = run_sequence(fmu, times, u, h)
    finally:
        fmu.close()
    err = np.abs(y - expected) / np.maximum(1.0, np.abs(expected))
    assert err.max() <= TOL


@pytest.mark.slow
@pytest.mark.parametrize("fmi", [2, 3])
def test_force_fmu_infeasible_demands_and_retry(recordings, block_fmus, fmi):
    """Infeasible demands between feasible ones: the status, the cleared warm start and the cold retry as in Python."""
    from controllers.force_distribution import ForceDistribution
    from cosim.assembly import block_configs

    rec = recordings("paper-estimated")
    u = rec["blocks"]["force"]["u"][:300].copy()
    u[100:110, 2] = 300.0  # ddz_d: m (g + 300) needs more than 2 f_max = 100 N
    u[200:203, 1] = -500.0
    times, h = rec["times"][:300], rec["step"]
    blk = ForceDistribution(block_configs(rec["scenario"]).force, mass_input=True)
    expected = np.array([blk.step(float(t), u[k].copy()).copy() for k, t in enumerate(times)])
    assert set(expected[:, -1]) == {0.0, 1.0}
    fmu = BlockFmu(block_fmus("force", fmi=fmi))
    try:
        fmu.initialize()
        y = run_sequence(fmu, times, u, h)
        assert fmu.get(["force.state.is_warm"])[0] == 1.0
    finally:
        fmu.close()
    err = np.abs(y - expected) / np.maximum(1.0, np.abs(expected))
    assert err.max() <= TOL


@pytest.mark.slow
@pytest.mark.parametrize("fmi", [2, 3])
def test_communication_step_of_several_block_steps(recordings, block_fmus, fmi):
    """doStep(t, 5 dt) takes five block steps: the trajectory (no inputs) then matches the Python block every 5 ms."""
    rec = recordings("paper-estimated")
    ref = rec["blocks"]["trajectory"]["y"]
    times, h = rec["times"], rec["step"]
    fmu = BlockFmu(block_fmus("trajectory", fmi=fmi))
    try:
        fmu.initialize()
        y = run_sequence(fmu, times[::5], np.zeros((len(times[::5]), 0)), 5 * h)
    finally:
        fmu.close()
    assert_close(y, ref[::5])


# -- sanitizer fuzzing --------------------------------------------------------------------------------------------

FUZZ_CASES = [(kind, 2) for kind in BLOCK_KINDS] + [("trajectory", 3), ("force", 3)]


@pytest.mark.slow
@pytest.mark.parametrize(("kind", "fmi"), FUZZ_CASES)
def test_fuzzed_call_sequences_on_sanitizer_builds(block_fmus, tmp_path_factory, kind, fmi):
    """tests/fuzz/fmu_fuzz.c (random call sequences: bad VRs, NaN, bad step sizes, illegal sequences, corrupted
    states) on the block FMU's sources compiled with ASan/UBSan/LSan: no report, crash or hang."""
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent / "fuzz"))
    from sanitize import build_fuzzer, run_fuzzer, sanitizers_available

    work = tmp_path_factory.mktemp(f"fuzz-{kind}-{fmi}")
    if not sanitizers_available(work / "probe"):
        pytest.skip("the C compiler cannot build with -fsanitize=address,undefined")
    exe = build_fuzzer(block_fmus(kind, fmi=fmi), str(fmi), work)
    status, out, summary = run_fuzzer(exe, seed=16, sequences=2000)
    assert summary, out[-4000:]
    assert status == 0 and summary["failures"] == 0, out[-20000:]
    assert summary["sequences"] == 2000 and summary["calls"] > 20_000


@pytest.mark.slow
def test_state_before_initialization_and_a_corrupted_state(block_fmus):
    fmu = BlockFmu(block_fmus("load"), start_time=0.5)
    try:
        fmu.fmu.setupExperiment(startTime=0.5)
        early = fmu.get_state()
        fmu.set_state(early)  # a state of the instantiated phase is a state of this FMU
        fmu.fmu.enterInitializationMode()
        fmu.fmu.exitInitializationMode()
        blob = bytearray(fmu.serialize(fmu.get_state()))
        blob[23] ^= 0xFF  # the sign and exponent byte of the time (offset 16, little-endian)
        with pytest.raises(FMICallException):
            fmu.deserialize(bytes(blob))
        with pytest.raises(FMICallException):
            fmu.deserialize(bytes(blob[:-8]))
        fmu.do_step(0.5, 1e-3)
        assert fmu.get(["load.state.has_prev"])[0] == 1.0
    finally:
        fmu.close()

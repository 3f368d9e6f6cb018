"""The master's loop in C gives what its loop in Python gives, on every path.

Each case runs one assembled scenario twice, ``Master(loop="python")`` and
``loop="native"`` (fresh blocks each), and compares the recorded tables (equal,
not close), the messages and the number of rows: completed runs, runs stopped by
the divergence check, by a block's error, by the plant's error, and a check
whose C part flags rows that its Python part lets pass. ``test_fast_path``
compares both against a reference loop written plainly.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controllers.block import Block
from controllers.dsmc import DsmcController
from cosim import native_loop
from cosim.assembly import CONTROLLER, FORCE, TRAJECTORY, assemble
from cosim.master import Connection, Master, WiringError
from cosim.native_loop import NativeCheck
from cosim.run import divergence_check
from cosim.scenario import load


def _pair(plant_fmu, scenario: str = "paper", over: dict | None = None, stop: float = 0.5, *,
          check: str = "divergence", prepare=None):
    """(python result, native result) of the same run."""
    over = dict(over or {})
    over["controller"] = {**over.get("controller", {}), "compare_conventional": False}
    scn = load(scenario, over)
    fmu = plant_fmu(arm_model=scn.data["plant"]["arm_model"], fmi=scn.data["plant"]["fmi"])
    results = []
    for loop in ("python", "native"):
        master = assemble(scn, fmu_path=fmu).master
        master.loop = loop
        if prepare is not None:
            prepare(master)
        chk = divergence_check(master, float(scn.data["metrics"]["max_drift"])) if check == "divergence" else None
        results.append(master.run(stop, check=chk))
    python, native = results
    assert (python.loop, native.loop) == ("python", "native")
    return python, native


def _same(python, native) -> None:
    assert native.message == python.message
    assert native.completed == python.completed
    assert native.data.shape == python.data.shape
    both_nan = np.isnan(native.data) & np.isnan(python.data)
    differ = np.flatnonzero(np.any((native.data != python.data) & ~both_nan, axis=0))
    assert differ.size == 0, f"columns differ: {[(['time', *python.names])[i] for i in differ[:8]]}"


@pytest.mark.parametrize("case", [("paper", {}), ("paper", {"plant": {"fmi": "3"}}),
                                  ("paper", {"controller": {"type": "conventional"}}),
                                  ("paper-table3", {}), ("paper-estimated", {})])
def test_a_completed_run_is_the_same_bit_for_bit(case, plant_fmu):
    python, native = _pair(plant_fmu, *case, stop=1.0)
    assert python.completed, python.message
    _same(python, native)
    assert np.ptp(native.column("plant.arm1.q[1]")) > 0 and np.ptp(native.column("force.arm1.F_d.z")) > 0


def test_the_distributed_arm_is_the_same_bit_for_bit(plant_fmu):
    python, native = _pair(plant_fmu, "paper", {"plant": {"arm_model": "distributed"}}, stop=0.3)
    assert python.completed, python.message
    _same(python, native)


def test_a_run_the_divergence_check_stops_is_the_same(plant_fmu):
    # 1e-18 m of drift: the check stops the run within its first steps, at a row the C part flags
    python, native = _pair(plant_fmu, over={"metrics": {"max_drift": 1e-18}})
    assert not python.completed and "constraint drift" in python.message
    _same(python, native)


def test_an_infeasible_force_distribution_stops_both_alike(plant_fmu):
    python, native = _pair(plant_fmu, over={"force_distribution": {"f_max": 2.0}})
    assert not python.completed and "force distribution infeasible" in python.message
    _same(python, native)


def test_a_block_error_inside_the_loop_is_the_blocks_own(plant_fmu):
    def strict_trajectory(master: Master) -> None:
        master.blocks[TRAJECTORY]._floor = 0.0565  # above the path's smallest singular value (0.055 m)

    python, native = _pair(plant_fmu, prepare=strict_trajectory, stop=2.0)
    assert not python.completed and "Jacobian nearly singular" in python.message
    _same(python, native)
    assert 0 < len(native.data) < 2001


@pytest.mark.parametrize("contacts", [2, 4])
def test_the_load_estimators_native_step_is_its_python_step(contacts):
    import ctypes

    from controllers.block import SignalError
    from controllers.load_estimation import LoadEstimator, LoadEstimatorConfig

    cfg = LoadEstimatorConfig(n_contacts=contacts)
    python, c = LoadEstimator(cfg, 1e-3), LoadEstimator(cfg, 1e-3)
    native = c.native_step()
    call = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double)(native.function)
    rng = np.random.default_rng(7)
    estimates = set()
    for k in range(3000):
        t = k * 1e-3
        forces = np.tile([0.5, 10.2 / contacts], contacts) + 0.3 * rng.normal(size=2 * contacts)
        u = np.concatenate([0.05 * np.sin([t, 2 * t]) + 1e-4 * rng.normal(size=2), forces])
        expected = python.step(t, u)[0]
        native.inputs[:] = u
        assert call(native.state, t) == 0
        assert native.outputs[0] == expected, k
        estimates.add(expected)
    assert len(estimates) > 1000  # the estimate moved (the comparison is not of a constant)
    native.sync()
    assert (c.estimate, c._phx, c._yz, c._t_prev) == (python.estimate, python._phx, python._yz, python._t_prev)
    ok = [0.0, 0.0] + [0.0, 5.0] * contacts
    for bad_t, bad_u in ((3.0, [np.nan, *ok[1:]]), (2.0, ok)):  # a non-finite input; t going back
        with pytest.raises(SignalError) as from_python:
            python.step(bad_t, np.array(bad_u, dtype=float))
        native.inputs[:] = bad_u
        code = call(native.state, bad_t)
        assert code != 0
        with pytest.raises(SignalError) as from_native:
            native.explain(bad_t, code)
        assert str(from_native.value) == str(from_python.value)


def test_a_plant_error_inside_the_loop_is_the_fmus_own(plant_fmu):
    def poisoned_gains(master: Master) -> None:
        params = master.blocks[CONTROLLER]._fast.input_buffers[1]
        params[0, 0] = np.nan  # a NaN torque reaches the FMU's setReal, which refuses it

    python, native = _pair(plant_fmu, prepare=poisoned_gains, check="none")
    assert not python.completed and "setReal(inputs) returned error" in python.message
    _same(python, native)


def test_rows_the_c_part_flags_and_the_python_check_passes_do_not_stop_the_run(plant_fmu):
    scn = load("paper", {"controller": {"compare_conventional": False}})
    fmu = plant_fmu()
    seen = {}
    results = []
    for loop in ("python", "native"):
        master = assemble(scn, fmu_path=fmu).master
        master.loop = loop
        col = 1 + master.signal_names().index("plant.arm1.q[1]")
        calls = seen[loop] = []

        def check(k: int, row: np.ndarray, calls: list = calls) -> str | None:
            calls.append(k)
            return None

        check.native = NativeCheck(finite=True, upper=((col, -np.inf),))  # flags every row
        results.append(master.run(0.2, check=check))
    _same(*results)
    assert seen["native"] == seen["python"] == list(range(201))


def test_a_python_only_condition_stops_the_native_loop_at_the_end_of_its_chunk(plant_fmu):
    scn = load("paper", {"controller": {"compare_conventional": False}})
    master = assemble(scn, fmu_path=plant_fmu()).master

    def check(k: int, row: np.ndarray) -> str | None:
        return "asked to stop" if k >= 50 else None

    check.native = NativeCheck()
    fractions = []
    result = master.run(1.0, check=check, progress=fractions.append)
    assert result.loop == "native" and not result.completed
    # the chunks end at the progress points, every 10 steps of this 1000-step run
    assert len(result.data) == 51 and result.message.startswith("stopped at t = 0.0500 s: asked to stop")
    assert fractions == [(k + 1) / 1000 for k in range(0, 50, 10)]


@pytest.mark.parametrize(("chunk_steps", "rows"), [(None, 65), (100, 101), (1, 51)])
def test_the_native_loop_returns_to_python_every_chunk_steps(plant_fmu, chunk_steps, rows):
    """Without progress, a Python-only stop lands at the end of the chunk that holds it (32 steps by default)."""
    scn = load("paper", {"controller": {"compare_conventional": False}})
    master = assemble(scn, fmu_path=plant_fmu()).master
    if chunk_steps is not None:
        master.chunk_steps = chunk_steps
    seen = []

    def check(k: int, row: np.ndarray) -> str | None:
        seen.append(k)
        return "asked to stop" if k >= 50 else None

    check.native = NativeCheck()
    result = master.run(1.0, check=check)
    assert result.loop == "native" and len(result.data) == rows
    step = chunk_steps or native_loop.CHUNK_STEPS
    assert seen[-1] == rows - 1 and all(0 < b - a <= step for a, b in zip(seen, seen[1:], strict=False))


@pytest.mark.parametrize("bad", [0, -1, 2.0, True, "32"])
def test_chunk_steps_must_be_a_positive_integer(plant_fmu, bad):
    scn = load("paper", {"controller": {"compare_conventional": False}})
    master = assemble(scn, fmu_path=plant_fmu()).master
    with pytest.raises(WiringError, match=r"chunk_steps: expected an integer >= 1, got"):
        dataclasses.replace(master, chunk_steps=bad)
    master.chunk_steps = bad
    with pytest.raises(WiringError, match=r"chunk_steps: expected an integer >= 1, got"):
        master.run(0.1)


def test_progress_and_part_times_of_a_native_run(plant_fmu):
    scn = load("paper", {"controller": {"compare_conventional": False}})
    master = assemble(scn, fmu_path=plant_fmu()).master
    fractions = []
    result = master.run(0.5, progress=fractions.append, time_parts=True)
    assert result.loop == "native" and result.completed
    assert fractions == sorted(fractions) and len(fractions) == 100 and fractions[-1] == pytest.approx(1.0, abs=0.01)
    parts = result.part_seconds
    assert list(parts) == ["plant: get outputs", TRAJECTORY, FORCE, CONTROLLER, "record + check",
                           "plant: set inputs + doStep"]
    assert all(v > 0 for v in parts.values()) and sum(parts.values()) <= result.wall_time_s


class _Gain(Block):
    """A user's block in Python: no native step."""

    name = "gain"
    inputs = ("u",)
    outputs = ("y",)
    units: dict[str, str] = {}

    def step(self, t: float, u: np.ndarray) -> np.ndarray:
        return 2.0 * u


def test_runs_the_native_loop_cannot_take_run_in_python(plant_fmu):
    scn = load("paper", {"controller": {"compare_conventional": False},
                         "simulation": {"ordering": "jacobi"}})
    master = assemble(scn, fmu_path=plant_fmu()).master
    assert master.run(0.01).loop == "python"
    master.loop = "native"
    with pytest.raises(WiringError, match="ordering 'jacobi'"):
        master.run(0.01)

    scn = load("paper", {"controller": {"compare_conventional": False}})
    base = assemble(scn, fmu_path=plant_fmu()).master
    blocks = {**base.blocks, "gain": _Gain()}
    conns = [*base.connections, Connection("plant.arm1.q[1]", "gain.u")]
    mixed = Master(base.plant, blocks, conns, base.step)
    assert mixed.run(0.01).loop == "python"
    with pytest.raises(WiringError, match="block 'gain' \\(_Gain\\) has no native step of its own"):
        Master(base.plant, blocks, conns, base.step, loop="native").run(0.01)
    with pytest.raises(WiringError, match="loop: expected one of"):
        Master(base.plant, base.blocks, base.connections, base.step, loop="C")


def test_the_master_says_why_a_run_would_take_the_python_loop(plant_fmu):
    """``Master.python_loop_reason``, which a sweep asks before it picks its workers, agrees with the runs."""
    scn = load("paper", {"controller": {"compare_conventional": False}})
    base = assemble(scn, fmu_path=plant_fmu()).master
    assert base.python_loop_reason() is None and base.run(0.01).loop == "native"
    base.loop = "python"
    assert base.python_loop_reason() == "loop 'python'"
    jacobi = dataclasses.replace(base, ordering="jacobi", loop="auto")
    assert "ordering 'jacobi'" in jacobi.python_loop_reason() and jacobi.run(0.01).loop == "python"
    blocks = {**base.blocks, "gain": _Gain()}
    mixed = Master(base.plant, blocks, [*base.connections, Connection("plant.arm1.q[1]", "gain.u")], base.step)
    assert mixed.python_loop_reason() == "block 'gain' (_Gain) has no native step of its own"
    assert mixed.run(0.01).loop == "python"


def test_the_force_distributions_native_step_with_the_mass_as_input_is_its_python_step():
    import ctypes

    from controllers.block import SignalError
    from controllers.force_distribution import ForceDistribution

    python, c = ForceDistribution(mass_input=True), ForceDistribution(mass_input=True)
    native = c.native_step()
    call = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double)(native.function)
    rng = np.random.default_rng(3)
    for k in range(300):
        u = np.array([0.1 * rng.normal(), *rng.normal(size=3), rng.uniform(0.8, 1.4)])
        expected = python.step(k * 1e-3, u).copy()
        native.inputs[:] = u
        assert call(native.state, k * 1e-3) == 0
        assert np.array_equal(native.outputs, expected), k
    for bad in ([np.nan, 0, 0, 0, 1.0], [0, 0, 0, 0, -1.0], [0, 0, 0, 0, np.inf]):
        with pytest.raises(SignalError) as from_python:
            python.step(1.0, np.array(bad))
        native.inputs[:] = bad
        code = call(native.state, 1.0)
        with pytest.raises(SignalError) as from_native:
            native.explain(1.0, code)
        assert str(from_native.value) == str(from_python.value)


class _ClippedDsmc(DsmcController):
    """A user's controller derived from ours that changes ``step``: its inherited native step is not its own."""

    def step(self, t: float, u: np.ndarray) -> np.ndarray:
        y = super().step(t, u).copy()
        y[:self.n_arms * self.n_segments] = np.clip(y[:self.n_arms * self.n_segments], -0.01, 0.01)
        return y


def test_a_subclass_that_overrides_step_runs_in_python(plant_fmu):
    scn = load("paper", {"controller": {"compare_conventional": False}})
    master = assemble(scn, fmu_path=plant_fmu()).master
    base = master.blocks[CONTROLLER]
    clipped = _ClippedDsmc(base.gains, name=CONTROLLER)
    own = Master(master.plant, {**master.blocks, CONTROLLER: clipped}, master.connections, master.step)
    result = own.run(0.05)
    assert result.loop == "python"
    assert np.max(np.abs(result.column("controller.arm1.T[1]"))) <= 0.01
    with pytest.raises(WiringError, match="'controller' \\(_ClippedDsmc\\) has no native step of its own"):
        Master(master.plant, {**master.blocks, CONTROLLER: clipped}, master.connections, master.step,
               loop="native").run(0.05)
    assert native_loop.offered_step(base) is not None  # ours has one


def test_without_the_loops_library_an_auto_run_goes_on_in_python(plant_fmu, monkeypatch, caplog):
    from fmu_plant.cache import BuildError

    def broken() -> None:
        raise BuildError("C compilation failed (test)")

    monkeypatch.setattr(native_loop, "library", broken)
    scn = load("paper", {"controller": {"compare_conventional": False}})
    master = assemble(scn, fmu_path=plant_fmu()).master
    with caplog.at_level("WARNING"):
        result = master.run(0.01)
    assert result.loop == "python" and result.completed
    assert "C compilation failed (test)" in caplog.text
    master.loop = "native"
    with pytest.raises(BuildError, match="C compilation failed"):
        master.run(0.01)

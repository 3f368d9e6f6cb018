"""The FMI 2.0 plant FMU: validity, accuracy against CVODES, physics, and bad calls."""

from __future__ import annotations

import ctypes
import shutil

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model, FMU2Slave
from fmpy.validation import validate_fmu
from plant_util import close_all, cvodes_reference, parameter_vector, rebuilt_from_sources, run_fmu, smooth_torque

from fmu_plant.build import build_fmu
from fmu_plant.model import ModelSpec

ARM_MODELS = ["lightweight", "distributed"]


def _vr(path):
    md = read_model_description(str(path))
    return md, {v.name: v.valueReference for v in md.modelVariables}


@pytest.mark.parametrize("arm_model", ARM_MODELS)
def test_fmpy_validate_finds_no_problem(plant_fmu, arm_model):
    assert validate_fmu(str(plant_fmu(arm_model))) == []


@pytest.mark.parametrize("arm_model", ARM_MODELS)
def test_simulates_as_cs_and_me(plant_fmu, arm_model):
    path = str(plant_fmu(arm_model))
    names = ["arm1.q[1]", "arm2.q[7]", "object.z", "constraint.residual"]
    cs = simulate_fmu(path, fmi_type="CoSimulation", stop_time=0.5, output_interval=1e-2, output=names)
    me = simulate_fmu(path, fmi_type="ModelExchange", stop_time=0.5, output_interval=1e-2, output=names,
                      relative_tolerance=1e-8)
    assert len(cs) == len(me) == 51
    for n in names[:3]:
        # CVode at rtol 1e-8 against RK4 at 0.5 ms: both well below 1e-5 rad.
        np.testing.assert_allclose(cs[n], me[n], atol=1e-5)
    assert np.all(np.isfinite(cs["object.z"]))


@pytest.mark.parametrize("arm_model", ARM_MODELS)
def test_cs_trajectory_matches_cvodes(plant_fmu, plant_model, arm_model):
    """5 s under a torque on every element, RK4 at the default 0.5 ms internal step."""
    model = plant_model(arm_model)
    torque = smooth_torque(model.spec.n_q)
    dt, n = 0.01, 500
    ref = cvodes_reference(model, torque, dt, n)
    fmu = run_fmu(plant_fmu(arm_model), model, torque, dt, n)
    nq = model.spec.n_q
    assert np.ptp(ref[:, :nq], axis=0).max() > 0.05  # the input really moves the arms
    assert np.abs(fmu[:, :nq] - ref[:, :nq]).max() <= 1e-6


def test_rk4_error_shrinks_16x_per_halving(plant_fmu, plant_model):
    """Global error of a 4th-order method scales as h^4: halving h divides it by 16.

    Over 1 s the higher-order terms shift the ratio by a few percent at these h,
    so it must lie in [14, 18.5]; CVODES at 1e-14 is 1e3 times more accurate."""
    model = plant_model("lightweight")
    torque = smooth_torque(model.spec.n_q)
    dt, n = 0.02, 50
    ref = cvodes_reference(model, torque, dt, n, tol=1e-14)
    errors = []
    for h in (4e-3, 2e-3, 1e-3):
        fmu = run_fmu(plant_fmu("lightweight"), model, torque, dt, n, parameters={"solver.h": h})
        errors.append(np.abs(fmu[:, : model.spec.n_q] - ref[:, : model.spec.n_q]).max())
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert all(14.0 <= r <= 18.5 for r in ratios), (errors, ratios)


def test_constraint_drift_below_1e8_over_one_cycle(plant_fmu, plant_model):
    model = plant_model("lightweight")
    torque = smooth_torque(model.spec.n_q, amplitude=0.03)
    res = run_fmu(plant_fmu("lightweight"), model, torque, 1e-3, 15700, outputs=["constraint.residual", "object.x"])
    assert np.ptp(res[:, 1]) > 1e-3
    assert res[:, 0].max() <= 1e-8


@pytest.mark.parametrize("arm_model", ARM_MODELS)
def test_energy_conserved_without_damping_and_torque(plant_fmu, plant_model, arm_model):
    model = plant_model(arm_model)
    no_damping = {p.name: 0.0 for p in model.params if ".c[" in p.name}
    if arm_model == "distributed":
        # The free-falling heavy arms whip at up to ~190 rad/s; RK4's energy error
        # scales as h^4 (8e-5, 5e-6, 4e-7 relative at 250, 100, 50 us).
        no_damping["solver.h"] = 5e-5
    zero = smooth_torque(model.spec.n_q, amplitude=0.0)
    out = run_fmu(plant_fmu(arm_model), model, zero, 0.01, 500, parameters=no_damping,
                  outputs=["energy", "object.z"])
    energy = out[:, 0]
    assert np.ptp(out[:, 1]) > 1e-3  # it moves (falls under gravity)
    assert np.abs(energy - energy[0]).max() <= 1e-6 * abs(energy[0])


@pytest.mark.parametrize("arm_model", ARM_MODELS)
def test_static_equilibrium_vertical_forces_carry_the_weight(plant_fmu, plant_model, arm_model):
    """Torques that hold the system at rest: the contact forces sum to (0, m g)."""
    import casadi as ca

    model = plant_model(arm_model)
    mass = 1.3
    p = parameter_vector(model, {"object.m": mass})
    x0 = np.array(model.initial_state(p)[0]).ravel()
    u = ca.SX.sym("u", model.spec.n_q)
    acc = model.rhs(x0, u, p)[model.spec.n_pos :]
    jac = np.array(ca.Function("j", [u], [ca.jacobian(acc, u)])(np.zeros(model.spec.n_q)))
    bias = np.array(ca.Function("b", [u], [acc])(np.zeros(model.spec.n_q))).ravel()
    torque, *_ = np.linalg.lstsq(jac, -bias, rcond=None)
    assert np.abs(jac @ torque + bias).max() < 1e-9  # rest is reachable
    out = run_fmu(plant_fmu(arm_model), model, lambda t: torque, 0.01, 20, parameters={"object.m": mass},
                  outputs=["arm1.F.x", "arm1.F.z", "arm2.F.x", "arm2.F.z", "object.z"])[1:]
    np.testing.assert_allclose(out[:, 1] + out[:, 3], mass * 9.81, rtol=1e-9)
    np.testing.assert_allclose(out[:, 0] + out[:, 2], 0.0, atol=1e-9)
    assert np.ptp(out[:, 4]) < 1e-9


def test_radau_method_matches_reference(plant_fmu, plant_model):
    model = plant_model("lightweight")
    torque = smooth_torque(model.spec.n_q)
    dt, n = 0.01, 100
    ref = cvodes_reference(model, torque, dt, n)
    fmu = run_fmu(plant_fmu("lightweight"), model, torque, dt, n, parameters={"solver.method": 1.0})
    # Radau IIA(2) is 3rd order; at h = 0.5 ms the global error is ~1e-7 rad.
    assert np.abs(fmu[:, : model.spec.n_q] - ref[:, : model.spec.n_q]).max() <= 1e-6


def test_model_structure_dependencies_are_exact(plant_fmu):
    md, vr = _vr(plant_fmu("lightweight"))
    index = {v.name: i + 1 for i, v in enumerate(md.modelVariables)}
    out = {u.variable.name: u for u in md.outputs}
    tip_deps = {d.name for d in out["arm1.tip.x"].dependencies}
    assert tip_deps == {f"arm1.q[{i}]" for i in range(1, 8)}
    force_deps = {d.name for d in out["arm1.F.x"].dependencies}
    assert "arm2.T[3]" in force_deps and "arm1.dq[1]" in force_deps
    assert index["arm1.q[1]"] == 1
    units = {v.name: v.unit for v in md.modelVariables}
    assert all(units.values()), [n for n, u in units.items() if not u]
    assert units["arm1.F.x"] == "N" and units["arm1.T[1]"] == "N.m"


def test_build_cache_reuses_identical_build():
    spec = ModelSpec()
    first = build_fmu(spec, "2")
    second = build_fmu(spec, "2")
    assert second.cached and second.path == first.path


@pytest.mark.skipif(shutil.which("cmake") is None, reason="fmpy compile needs cmake")
def test_fmu_holds_sources_that_rebuild_it(plant_fmu, plant_model, tmp_path):
    """``fmpy compile`` (CMake) rebuilds the binary from the FMU's sources alone."""
    rebuilt = rebuilt_from_sources(plant_fmu("lightweight"), tmp_path)
    assert (tmp_path / "unzipped" / "sources" / "model_functions.c").exists()
    model = plant_model("lightweight")
    torque = smooth_torque(model.spec.n_q)
    a = run_fmu(plant_fmu("lightweight"), model, torque, 0.01, 50)
    b = run_fmu(rebuilt, model, torque, 0.01, 50)
    # Another compiler invocation (CMake flags) may reorder floating-point operations.
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)


# -- several instances, FMU state, directional derivatives -----------------------


def _slave(path, unzip, name="a"):
    md = read_model_description(str(path))
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=name)
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    return s


def test_instances_share_no_state(plant_fmu, tmp_path):
    path = plant_fmu("lightweight")
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    _, vr = _vr(path)
    probe = [vr["arm1.q[3]"], vr["object.x"]]

    def solo(torque):
        s = _slave(path, unzip)
        for k in range(100):
            s.setReal([vr["arm1.T[2]"]], [torque])
            s.doStep(k * 0.01, 0.01)
        out = s.getReal(probe)
        close_all(s)
        return out

    ref_a, ref_b = solo(0.05), solo(-0.04)
    a, b = _slave(path, unzip, "a"), _slave(path, unzip, "b")
    for k in range(100):
        a.setReal([vr["arm1.T[2]"]], [0.05])
        b.setReal([vr["arm1.T[2]"]], [-0.04])
        a.doStep(k * 0.01, 0.01)
        b.doStep(k * 0.01, 0.01)
    assert a.getReal(probe) == ref_a and b.getReal(probe) == ref_b
    assert ref_a != ref_b
    close_all(a, b)


def test_fmu_state_get_set_and_serialize_round_trip(plant_fmu, tmp_path):
    path = plant_fmu("lightweight")
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    _, vr = _vr(path)
    probe = [vr["arm1.q[1]"], vr["arm2.dq[4]"], vr["object.phi"]]
    s = _slave(path, unzip)
    s.setReal([vr["arm2.T[1]"]], [0.03])
    for k in range(20):
        s.doStep(k * 0.01, 0.01)
    state = s.getFMUstate()
    blob = s.serializeFMUstate(state)

    def continue_run():
        for k in range(20, 40):
            s.doStep(k * 0.01, 0.01)
        return s.getReal(probe)

    first = continue_run()
    s.setFMUstate(state)
    again = continue_run()
    restored = s.deSerializeFMUstate(blob)
    s.setFMUstate(restored)
    third = continue_run()
    assert first == again == third
    s.freeFMUstate(state)
    s.freeFMUstate(restored)
    close_all(s)


def test_directional_derivatives_match_finite_differences(plant_fmu, tmp_path):
    path = plant_fmu("distributed")
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    md, vr = _vr(path)
    unknown = [vr[n] for n in ["arm1.F.x", "arm2.F.z", "der(arm1.dq[2])", "der(object.dphi)"]]
    # With respect to inputs (CS).
    s = _slave(path, unzip)
    s.doStep(0.0, 0.05)
    for name in ["arm1.T[1]", "arm2.T[6]"]:
        dd = np.array(s.getDirectionalDerivative(unknown, [vr[name]], [1.0]))
        h = 1e-6
        s.setReal([vr[name]], [h])
        up = np.array(s.getReal(unknown))
        s.setReal([vr[name]], [-h])
        down = np.array(s.getReal(unknown))
        s.setReal([vr[name]], [0.0])
        fd = (up - down) / (2 * h)
        # The outputs are affine in the torques: central differences are exact up to rounding.
        np.testing.assert_allclose(dd, fd, rtol=1e-6, atol=1e-6)
    close_all(s)
    # With respect to states (ME).
    m = FMU2Model(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.modelExchange.modelIdentifier,
                  instanceName="me")
    m.instantiate()
    m.setupExperiment(startTime=0.0)
    m.enterInitializationMode()
    m.exitInitializationMode()
    m.enterContinuousTimeMode()
    # The continuous states are the first variables, value reference = state index.
    n_x = sum(1 for v in md.modelVariables if v.causality == "output" and v.valueReference < 34
              and not v.name.startswith("arm1.tip"))
    assert n_x == 34
    x0 = np.zeros(n_x)
    m.getContinuousStates(x0.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), n_x)
    states = [v for v in md.modelVariables if v.name in ("arm1.q[3]", "arm2.dq[1]", "object.phi")]
    state_index = {v.name: v.valueReference for v in states}
    for v in states:
        dd = np.array(m.getDirectionalDerivative(unknown, [v.valueReference], [1.0]))
        h = 1e-6
        rows = []
        for sign in (1, -1):
            x = x0.copy()
            x[state_index[v.name]] += sign * h
            m.setContinuousStates(x.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), n_x)
            rows.append(np.array(m.getReal(unknown)))
        fd = (rows[0] - rows[1]) / (2 * h)
        # Central differences: truncation O(h^2 f''') plus rounding O(eps |f| / h).
        np.testing.assert_allclose(dd, fd, rtol=1e-5, atol=1e-4 * (1 + np.abs(fd).max()))
    close_all(m)


# -- bad calls: an error status and a log message, never a crash --------------------


class _Log:
    def __init__(self):
        self.messages = []

    def callbacks(self):
        from fmpy import fmi2

        cb = fmi2.fmi2CallbackFunctions()
        cb.logger = fmi2.fmi2CallbackLoggerTYPE(self._log)
        cb.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmi2.calloc)
        cb.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmi2.free)
        self._cb = cb
        return cb

    def _log(self, env, name, status, category, message):
        self.messages.append(message.decode())


@pytest.fixture()
def raw_slave(plant_fmu, tmp_path):
    path = plant_fmu("lightweight")
    md, vr = _vr(path)
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    log = _Log()
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="bad")
    s.instantiate(callbacks=log.callbacks())
    yield s, vr, log, md, unzip
    s.freeInstance()


def _status(exc_info):
    return exc_info.value.status


def test_illegal_call_sequence_is_rejected(raw_slave):
    s, vr, log, *_ = raw_slave
    with pytest.raises(FMICallException) as err:
        s.doStep(0.0, 0.01)  # before initialization
    assert _status(err) == 3 and "illegal call sequence" in log.messages[-1]
    with pytest.raises(FMICallException):
        s.exitInitializationMode()  # never entered


def test_unknown_value_reference_is_rejected(raw_slave):
    s, vr, log, *_ = raw_slave
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    with pytest.raises(FMICallException):
        s.getReal([99999])
    assert "unknown value reference 99999" in log.messages[-1]
    with pytest.raises(FMICallException):
        s.setInteger([0], [1])
    with pytest.raises(FMICallException):
        s.setReal([vr["object.x"]], [0.3])  # calculated, not settable
    with pytest.raises(FMICallException):
        s.setReal([vr["arm1.base.x"]], [0.0])  # fixed parameter after initialization
    assert "fixed parameter" in log.messages[-1]


def test_bad_step_and_bad_values_are_rejected(raw_slave):
    s, vr, log, *_ = raw_slave
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    for h in (0.0, -0.01, float("nan")):
        with pytest.raises(FMICallException):
            s.doStep(0.0, h)
        assert "positive finite step" in log.messages[-1]
    with pytest.raises(FMICallException):
        s.doStep(1.0, 0.01)  # not the FMU's time
    with pytest.raises(FMICallException):
        s.setReal([vr["arm1.T[1]"]], [float("nan")])
    assert "finite" in log.messages[-1]
    with pytest.raises(FMICallException):
        s.setReal([vr["object.m"]], [-1.0])
    assert "object.m" in log.messages[-1]
    s.doStep(0.0, 0.01)  # still usable after rejected calls
    # Null pointers through the raw C API.
    status = s._functions["fmi2GetReal"](s.component, None, 3, None)
    assert status == 3 and "null pointer" in log.messages[-1]
    assert s._functions["fmi2DoStep"](None, 0.0, 0.01, 1) == 3


def test_unknown_instantiation_token_is_rejected(plant_fmu, tmp_path):
    path = plant_fmu("lightweight")
    md, _ = _vr(path)
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    log = _Log()
    s = FMU2Slave(guid="{00000000-0000-0000-0000-000000000000}", unzipDirectory=unzip,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bad")
    with pytest.raises(Exception, match="instantiate"):
        s.instantiate(callbacks=log.callbacks())
    assert "expected GUID" in log.messages[-1]


def test_inconsistent_start_values_fail_initialization(raw_slave):
    s, vr, log, *_ = raw_slave
    s.setupExperiment(startTime=0.0)
    s.setReal([vr["arm1.base.x"]], [-5.0])  # the arm can no longer reach the object
    with pytest.raises(FMICallException):
        s.enterInitializationMode()
    assert "cannot reach" in log.messages[-1]


def test_reset_returns_to_the_instantiated_state(plant_fmu, tmp_path):
    path = plant_fmu("lightweight")
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    _, vr = _vr(path)
    s = _slave(path, unzip)
    s.setReal([vr["arm1.T[1]"], vr["object.m"]], [0.05, 1.3])
    for k in range(10):
        s.doStep(k * 0.01, 0.01)
    s.reset()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()  # fmi2GetReal is not allowed in the instantiated state (FMI 2.0)
    assert s.getReal([vr["object.m"], vr["arm1.T[1]"]]) == [1.0, 0.0]  # start values again
    s.exitInitializationMode()
    fresh = _slave(path, unzip, "fresh")
    assert s.getReal([vr["arm1.q[1]"], vr["object.x"]]) == fresh.getReal([vr["arm1.q[1]"], vr["object.x"]])
    close_all(s, fresh)


def test_distributed_linear_solvers_agree(monkeypatch):
    """Unrolled SX Cholesky (small n) and CasADi's LDL (large n) give the same dynamics."""
    import fmu_plant.model as fm
    from fmu_plant.model import PlantModel

    spec = ModelSpec(2, 10, "distributed")
    unrolled = PlantModel(spec)
    monkeypatch.setattr(fm, "UNROLL_LIMIT", 5)
    ldl = PlantModel(spec)
    assert (unrolled.linear_solver, ldl.linear_solver) == ("unrolled-cholesky", "ldl")
    rng = np.random.default_rng(3)
    p = unrolled.default_parameters()
    x = np.array(unrolled.initial_state(p)[0]).ravel() + 0.01 * rng.normal(size=spec.n_x)
    u = 0.1 * rng.normal(size=spec.n_q)
    a, b = np.array(unrolled.rhs(x, u, p)), np.array(ldl.rhs(x, u, p))
    # Two factorizations of a matrix with condition ~1e3: agreement to ~1e-13 relative.
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-13 * np.abs(a).max())
    np.testing.assert_allclose(np.array(unrolled.outputs(x, u, p)), np.array(ldl.outputs(x, u, p)), atol=1e-10)
    assert unrolled.jacobian_sparsity == ldl.jacobian_sparsity


@pytest.mark.parametrize("fmi", ["2", "3"])
def test_initialize_again_without_close_restarts_the_instance(plant_fmu, fmi):
    """A second initialize() of an FmuBlock starts over, as a fresh one would, from the library it loaded
    (unpacked once); after close() it unpacks anew. (It once unpacked the FMU over its loaded library and
    crashed the process, so the check runs in a child process.)"""
    import subprocess
    import sys

    code = ("import sys, numpy as np\n"
            "import cosim.fmu_block as fb\n"
            "from cosim.fmu_block import FmuBlock\n"
            "unpacked = []\n"
            "extract = fb.extract\n"
            "fb.extract = lambda *a, **k: (unpacked.append(a), extract(*a, **k))[1]\n"
            "def run(b):\n"
            "    b.initialize(0.0)\n"
            "    u = np.full(len(b.inputs), 0.02)\n"
            "    for i in range(20):\n"
            "        b.set_inputs(u); b.do_step(i * 1e-3, 1e-3)\n"
            "    return b.get_outputs().copy()\n"
            "with FmuBlock(sys.argv[1]) as b:\n"
            "    first = run(b)\n"
            "    library = b._fmu\n"
            "    again = run(b)\n"
            "    assert b._fmu is library and len(unpacked) == 1, unpacked\n"
            "    b.close()\n"
            "    closed = run(b)\n"
            "    assert len(unpacked) == 2, unpacked\n"
            "with FmuBlock(sys.argv[1]) as fresh:\n"
            "    assert np.array_equal(again, run(fresh)) and np.array_equal(first, again)\n"
            "    assert np.array_equal(closed, first)\n"
            "print('same')\n")
    proc = subprocess.run([sys.executable, "-c", code, str(plant_fmu(fmi=fmi))], capture_output=True, text=True,
                          timeout=120, check=False)
    assert proc.returncode == 0 and proc.stdout.strip() == "same", (proc.returncode, proc.stderr[-2000:])

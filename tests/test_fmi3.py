"""The FMI 3.0 plant FMU (Model Exchange and Co-Simulation in one FMU): validity, agreement with the
FMI 2.0 FMU, rebuild from sources, FMU state, derivatives, several instances, and bad calls."""

from __future__ import annotations

import ctypes
import shutil
import zipfile
from xml.etree import ElementTree

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Model, FMU3Slave, fmi3Boolean, fmi3Float64, fmi3ValueReference
from fmpy.validation import validate_fmu
from plant_util import close_all, rebuilt_from_sources, smooth_torque

from fmu_plant.fmi3 import render_build_description, render_model_description_fmi3, time_value_reference
from fmu_plant.model import ModelSpec, PlantModel
from fmu_plant.variables import variable_table

ARM_MODELS = ["lightweight", "distributed"]
ERROR = 3
BAD_TOKEN = "{00000000-0000-0000-0000-000000000000}"


def _md(path):
    md = read_model_description(str(path))
    return md, {v.name: v.valueReference for v in md.modelVariables}


class _Log:
    """A logMessage callback that keeps the messages."""

    def __init__(self):
        self.messages: list[str] = []

    def __call__(self, env, status, category, message):
        self.messages.append(message.decode())

    @property
    def last(self) -> str:
        return self.messages[-1] if self.messages else ""


def _slave(path, unzip, name="a", log=None, initialize=True, **kwargs):
    md = read_model_description(str(path))
    s = FMU3Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=name)
    s.instantiate(logMessage=log or _Log(), **kwargs)
    if initialize:
        s.enterInitializationMode(startTime=0.0)
        s.exitInitializationMode()
    return s


def _model(path, unzip, name="me", log=None):
    md = read_model_description(str(path))
    m = FMU3Model(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.modelExchange.modelIdentifier,
                  instanceName=name)
    m.instantiate(logMessage=log or _Log())
    return m


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


def _input_signal(md, stop_time: float) -> np.ndarray:
    """All torques as an fmpy input table (a different sinusoid on every element)."""
    names = [v.name for v in md.modelVariables if v.causality == "input"]
    t = np.linspace(0.0, stop_time, 201)
    torque = smooth_torque(len(names))
    sig = np.zeros(len(t), dtype=[("time", float)] + [(n, float) for n in names])
    sig["time"] = t
    values = np.array([torque(tk) for tk in t])
    for i, n in enumerate(names):
        sig[n] = values[:, i]
    return sig


# -- model description, validation, sources -------------------------------------------


@pytest.mark.parametrize("arm_model", ARM_MODELS)
def test_fmpy_validate_finds_no_problem(plant_fmu, arm_model):
    assert validate_fmu(str(plant_fmu(arm_model, "3"))) == []


@pytest.mark.parametrize("arm_model", ARM_MODELS)
def test_model_description_is_fmi3_with_both_interfaces(plant_fmu, arm_model):
    path = plant_fmu(arm_model, "3")
    md, vr = _md(path)
    assert md.fmiVersion == "3.0" and md.variableNamingConvention == "structured"
    with zipfile.ZipFile(path) as z:
        root = ElementTree.fromstring(z.read("modelDescription.xml"))
    # Checked on the XML: fmpy 0.3.32 reads the FMI 3 names only partly (it maps canGetAndSetFMUState onto
    # canGetAndSetFMUstate but ignores providesDirectionalDerivatives).
    common = {"modelIdentifier": "TentaclePlant", "needsExecutionTool": "false", "canGetAndSetFMUState": "true",
              "canSerializeFMUState": "true", "providesDirectionalDerivatives": "true",
              "providesAdjointDerivatives": "true"}
    cs_flags = {"canHandleVariableCommunicationStepSize": "true", "providesIntermediateUpdate": "false",
                "hasEventMode": "false", "canReturnEarlyAfterIntermediateUpdate": "false"}
    me, cs = root.find("ModelExchange"), root.find("CoSimulation")
    assert {k: me.get(k) for k in common} == common
    assert {k: cs.get(k) for k in {**common, **cs_flags}} == {**common, **cs_flags}
    assert root.get("instantiationToken") == md.guid
    experiment = md.defaultExperiment  # fmpy keeps these as strings
    assert (float(experiment.startTime), float(experiment.stopTime), float(experiment.stepSize)) == (0, 15.7, 0.001)
    # The independent variable comes after the table, so the FMI 2 value references are unchanged.
    (time,) = [v for v in md.modelVariables if v.causality == "independent"]
    assert time.name == "time" and time.unit == "s" and time.type == "Float64"
    assert time.valueReference == len(md.modelVariables) - 1
    assert all(v.type == "Float64" and v.unit for v in md.modelVariables)
    # derivative attributes are value references of the states.
    assert md.numberOfContinuousStates == 2 * (2 * 7 + 3)
    states = [u.variable.derivative for u in md.derivatives]
    assert [v.valueReference for v in states] == list(range(md.numberOfContinuousStates))
    assert vr["der(arm1.dq[1])"] in [u.variable.valueReference for u in md.derivatives]
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
        xml = z.read("modelDescription.xml").decode()
    assert "binaries/x86_64-linux/TentaclePlant.so" in names
    assert "SourceFiles" not in xml and "sources/buildDescription.xml" in names
    (config,) = md.buildConfigurations
    assert config.modelIdentifier == "TentaclePlant"
    assert all(f"sources/{f}" in names for f in config.sourceFileSets[0].sourceFiles)
    assert "fmi3_wrapper.c" in config.sourceFileSets[0].sourceFiles


def test_dependencies_are_value_references_equal_to_fmi2(plant_fmu):
    """FMI 3 lists dependencies by value reference, FMI 2 by 1-based index: same variables."""
    md3, _ = _md(plant_fmu("lightweight", "3"))
    md2, _ = _md(plant_fmu("lightweight", "2"))

    def deps(unknowns):
        return {u.variable.name: sorted(d.name for d in u.dependencies) for u in unknowns}

    assert deps(md3.outputs) == deps(md2.outputs)
    assert deps(md3.derivatives) == deps(md2.derivatives)
    assert {u.variable.name for u in md3.initialUnknowns} == {u.variable.name for u in md2.initialUnknowns}
    out = {u.variable.name: u for u in md3.outputs}
    assert {d.name for d in out["arm1.tip.x"].dependencies} == {f"arm1.q[{i}]" for i in range(1, 8)}


def test_renderers_without_build():
    model = PlantModel(ModelSpec(n_arms=1, n_segments=2))
    table = variable_table(model)
    xml = render_model_description_fmi3(model, table, "{guid}")
    assert f'name="time" valueReference="{time_value_reference(table)}"' in xml
    assert 'instantiationToken="{guid}"' in xml and 'fmiVersion="3.0"' in xml
    bd = render_build_description(["a.c", "b.c"])
    assert '<SourceFile name="a.c"/>' in bd and '<IncludeDirectory name="."/>' in bd


@pytest.mark.skipif(shutil.which("cmake") is None, reason="fmpy's build_platform_binary needs cmake")
def test_fmu_rebuilds_from_its_sources(plant_fmu, tmp_path):
    """``fmpy compile`` (CMake, driven by sources/buildDescription.xml) rebuilds the binary."""
    path = plant_fmu("lightweight", "3")
    rebuilt = rebuilt_from_sources(path, tmp_path)
    assert (tmp_path / "unzipped" / "binaries" / "x86_64-linux" / "TentaclePlant.so").exists()
    assert validate_fmu(str(rebuilt)) == []
    md, _ = _md(path)
    names = ["arm1.q[2]", "arm2.dq[5]", "object.phi", "arm1.F.z"]
    kw = {"fmi_type": "CoSimulation", "stop_time": 0.5, "output_interval": 0.01, "output": names,
          "input": _input_signal(md, 0.5)}
    a, b = simulate_fmu(str(path), **kw), simulate_fmu(str(rebuilt), **kw)
    for n in names:
        # Other compiler flags (CMake Release) may reorder floating-point operations.
        np.testing.assert_allclose(a[n], b[n], rtol=0, atol=1e-10)


# -- simulation -------------------------------------------------------------------------


@pytest.mark.parametrize("arm_model", ARM_MODELS)
def test_cs_trajectory_equals_fmi2_under_torque(plant_fmu, arm_model):
    path3, path2 = plant_fmu(arm_model, "3"), plant_fmu(arm_model, "2")
    md, _ = _md(path3)
    names = [v.name for v in md.modelVariables if v.causality == "output"]
    kw = {"fmi_type": "CoSimulation", "stop_time": 1.0, "output_interval": 0.01, "output": names,
          "input": _input_signal(md, 1.0)}
    r3, r2 = simulate_fmu(str(path3), **kw), simulate_fmu(str(path2), **kw)
    assert len(r3) == len(r2) == 101
    assert np.ptp(r3["arm1.q[1]"]) > 1e-3  # the torque really moves the arm
    for n in names:
        np.testing.assert_allclose(r3[n], r2[n], rtol=0, atol=1e-12, err_msg=n)


@pytest.mark.parametrize("arm_model", ARM_MODELS)
def test_simulates_as_model_exchange(plant_fmu, arm_model):
    path = str(plant_fmu(arm_model, "3"))
    names = ["arm1.q[1]", "arm2.q[7]", "object.z", "constraint.residual"]
    cs = simulate_fmu(path, fmi_type="CoSimulation", stop_time=0.5, output_interval=1e-2, output=names)
    me = simulate_fmu(path, fmi_type="ModelExchange", stop_time=0.5, output_interval=1e-2, output=names,
                      relative_tolerance=1e-8)
    assert len(cs) == len(me) == 51
    for n in names[:3]:
        # CVode at rtol 1e-8 against RK4 at the internal step: both well below 1e-5.
        np.testing.assert_allclose(cs[n], me[n], atol=1e-5)


def test_raw_model_exchange_calls(plant_fmu, tmp_path):
    path = plant_fmu("lightweight", "3")
    md, vr = _md(path)
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    log = _Log()
    m = _model(path, unzip, log=log)
    time_vr = vr["time"]
    m.enterInitializationMode(startTime=0.25)
    assert m.getFloat64([time_vr]) == [0.25]
    m.exitInitializationMode()
    assert m.updateDiscreteStates() == (False, False, False, False, False, 0.0)
    m.enterContinuousTimeMode()
    nx = m.getNumberOfContinuousStates()
    assert nx == md.numberOfContinuousStates == 34 and m.getNumberOfEventIndicators() == 0
    x, dx, nominal = np.zeros(nx), np.zeros(nx), np.zeros(nx)
    m.getContinuousStates(_ptr(x), nx)
    m.getContinuousStateDerivatives(_ptr(dx), nx)
    m.getNominalsOfContinuousStates(_ptr(nominal), nx)
    assert np.all(nominal == 1.0)
    # The order of the ContinuousStateDerivative elements is the order of the C state vector.
    states = [u.variable.derivative.valueReference for u in md.derivatives]
    derivatives = [u.variable.valueReference for u in md.derivatives]
    assert np.array_equal(x, m.getFloat64(states))
    assert np.array_equal(dx, m.getFloat64(derivatives))
    m.setTime(0.5)
    assert m.getFloat64([time_vr]) == [0.5]
    enter_event, terminate = m.completedIntegratorStep()
    assert not enter_event and not terminate
    bad = x.copy()
    bad[3] = np.nan
    with pytest.raises(FMICallException):
        m.setContinuousStates(_ptr(bad), nx)
    assert "finite" in log.last
    with pytest.raises(FMICallException):
        m.setContinuousStates(_ptr(x), nx - 1)
    with pytest.raises(FMICallException):
        m.getContinuousStateDerivatives(_ptr(dx), nx + 1)
    with pytest.raises(FMICallException):
        m.setFloat64([vr["solver.alpha"]], [10.0])  # tunable: only in Event Mode
    assert "Event Mode" in log.last
    m.enterEventMode()
    m.setFloat64([vr["solver.alpha"]], [10.0])
    flags = [fmi3Boolean() for _ in range(3)]
    last = fmi3Float64()
    status = m._functions["fmi3DoStep"](m.component, 0.5, 0.01, True, *(ctypes.byref(f) for f in flags),
                                        ctypes.byref(last))
    assert status == ERROR and "only for Co-Simulation" in log.last
    close_all(m)


# -- several instances, FMU state, derivatives ----------------------------------------------


def test_instances_share_no_state(plant_fmu, tmp_path):
    path = plant_fmu("lightweight", "3")
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    _, vr = _md(path)
    probe = [vr["arm1.q[3]"], vr["object.x"], vr["time"]]

    def solo(torque):
        s = _slave(path, unzip)
        for k in range(100):
            s.setFloat64([vr["arm1.T[2]"]], [torque])
            s.doStep(k * 0.01, 0.01)
        out = s.getFloat64(probe)
        close_all(s)
        return out

    ref_a, ref_b = solo(0.05), solo(-0.04)
    a, b = _slave(path, unzip, "a"), _slave(path, unzip, "b")
    for k in range(100):
        a.setFloat64([vr["arm1.T[2]"]], [0.05])
        b.setFloat64([vr["arm1.T[2]"]], [-0.04])
        a.doStep(k * 0.01, 0.01)
        b.doStep(k * 0.01, 0.01)
    assert a.getFloat64(probe) == ref_a and b.getFloat64(probe) == ref_b
    assert ref_a != ref_b and ref_a[2] == pytest.approx(1.0)
    close_all(a, b)


def test_fmu_state_get_set_and_serialize_round_trip(plant_fmu, tmp_path):
    path = plant_fmu("lightweight", "3")
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    _, vr = _md(path)
    probe = [vr["arm1.q[1]"], vr["arm2.dq[4]"], vr["object.phi"], vr["arm1.F.x"], vr["time"]]
    log = _Log()
    s = _slave(path, unzip, log=log)
    s.setFloat64([vr["arm2.T[1]"]], [0.03])
    for k in range(20):
        s.doStep(k * 0.01, 0.01)
    state = s.getFMUState()
    blob = s.serializeFMUState(state)

    def continue_run(inst):
        rows = []
        for k in range(20, 40):
            inst.doStep(k * 0.01, 0.01)
            rows.append(inst.getFloat64(probe))
        return rows

    first = continue_run(s)
    s.setFMUState(state)
    again = continue_run(s)
    restored = s.deserializeFMUState(blob)
    s.setFMUState(restored)
    third = continue_run(s)
    assert first == again == third and first[-1][-1] == pytest.approx(0.4)
    # A serialized state restores into another instance too (the input is part of the state).
    other = _slave(path, unzip, "other")
    into_other = other.deserializeFMUState(blob)
    other.setFMUState(into_other)
    assert continue_run(other) == first
    # Garbage is rejected.
    with pytest.raises(FMICallException):
        s.deserializeFMUState(b"\0" * len(blob))
    assert "not a state of this FMU" in log.last
    with pytest.raises(FMICallException):
        s.deserializeFMUState(blob[:-8])
    for st in (state, restored):
        s.freeFMUState(st)
    other.freeFMUState(into_other)
    close_all(s, other)


def test_model_exchange_state_does_not_fit_a_co_simulation_instance(plant_fmu, tmp_path):
    path = plant_fmu("lightweight", "3")
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    m = _model(path, unzip)
    m.enterInitializationMode(startTime=0.0)
    m.exitInitializationMode()
    m.enterContinuousTimeMode()
    me_state = m.getFMUState()
    blob = m.serializeFMUState(me_state)
    m.freeFMUState(me_state)
    log = _Log()
    s = _slave(path, unzip, log=log)
    state = s.deserializeFMUState(blob)
    with pytest.raises(FMICallException):
        s.setFMUState(state)
    assert "another interface type" in log.last
    s.freeFMUState(state)
    close_all(s, m)


def test_failed_step_is_an_error_and_a_saved_state_recovers(plant_fmu, tmp_path):
    path = plant_fmu("lightweight", "3")
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    _, vr = _md(path)
    log = _Log()
    s = _slave(path, unzip, log=log)
    good = s.getFMUState()
    probe = [vr["arm1.q[1]"], vr["time"]]
    s.setFloat64([vr["solver.h"]], [1.0])  # explicit RK4 with 1 s internal steps: blows up
    s.setFloat64([vr[f"arm1.T[{i}]"] for i in range(1, 8)], [50.0] * 7)
    with pytest.raises(FMICallException):
        s.doStep(0.0, 5.0)
    assert "non-finite" in log.last
    flags = [fmi3Boolean() for _ in range(3)]
    last = fmi3Float64(-1.0)
    status = s._functions["fmi3DoStep"](s.component, 0.0, 0.01, True, *(ctypes.byref(f) for f in flags),
                                        ctypes.byref(last))
    assert status == ERROR and "illegal call sequence" in log.last
    assert s.getFloat64([vr["time"]]) == [0.0]  # getters still answer after the failure
    s.setFMUState(good)
    s.doStep(0.0, 0.01)
    assert s.getFloat64(probe)[1] == pytest.approx(0.01)
    s.freeFMUState(good)
    close_all(s)


def test_directional_and_adjoint_derivatives_match_finite_differences(plant_fmu, tmp_path):
    path = plant_fmu("distributed", "3")
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    _, vr = _md(path)
    unknown = [vr[n] for n in ["arm1.F.x", "arm2.F.z", "energy", "der(arm1.dq[2])", "der(object.dphi)"]]
    inputs = ["arm1.T[1]", "arm2.T[6]"]
    log = _Log()
    s = _slave(path, unzip, log=log)
    s.doStep(0.0, 0.05)
    columns = []
    for name in inputs:
        dd = np.array(s.getDirectionalDerivative(unknown, [vr[name]], [1.0]))
        h = 1e-6
        s.setFloat64([vr[name]], [h])
        up = np.array(s.getFloat64(unknown))
        s.setFloat64([vr[name]], [-h])
        down = np.array(s.getFloat64(unknown))
        s.setFloat64([vr[name]], [0.0])
        fd = (up - down) / (2 * h)
        # Forces and accelerations are affine in the torques: central differences exact up to rounding.
        np.testing.assert_allclose(dd, fd, rtol=1e-6, atol=1e-6)
        assert np.abs(dd).max() > 1e-3
        columns.append(dd)
    jac = np.array(columns).T  # d unknown / d input
    weights = np.array([0.3, -1.2, 0.7, 2.0, -0.5])
    adjoint = np.array(s.getAdjointDerivative(unknown, [vr[n] for n in inputs], list(weights), len(inputs)))
    np.testing.assert_allclose(adjoint, jac.T @ weights, rtol=1e-12, atol=1e-12)
    # Mismatched sizes, a non-state known and the time are errors.
    with pytest.raises(FMICallException):
        s.getDirectionalDerivative(unknown, [vr["arm1.T[1]"]], [1.0, 2.0])
    assert "nSeed" in log.last
    with pytest.raises(FMICallException):
        s.getDirectionalDerivative(unknown, [vr["object.m"]], [1.0])
    with pytest.raises(FMICallException):
        s.getDirectionalDerivative([vr["time"]], [vr["arm1.T[1]"]], [1.0])
    close_all(s)


# -- bad calls: an error status and a log message, never a crash -------------------------


@pytest.fixture()
def raw_slave(plant_fmu, tmp_path):
    path = plant_fmu("lightweight", "3")
    md, vr = _md(path)
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    log = _Log()
    s = _slave(path, unzip, "bad", log=log, initialize=False)
    yield s, vr, log
    s.freeInstance()


def _init(s):
    s.enterInitializationMode(startTime=0.0)
    s.exitInitializationMode()


def _raw(s, name, *args):
    return s._functions[name](*args)


def test_illegal_call_sequence_is_rejected(raw_slave):
    s, vr, log = raw_slave
    with pytest.raises(FMICallException) as err:
        s.doStep(0.0, 0.01)  # before initialization
    assert err.value.status == ERROR and "illegal call sequence" in log.last
    with pytest.raises(FMICallException):
        s.exitInitializationMode()  # never entered
    with pytest.raises(FMICallException):
        s.getFloat64([vr["arm1.F.x"]])  # outputs exist from initialization on
    _init(s)
    with pytest.raises(FMICallException):
        s.enterInitializationMode()  # twice
    with pytest.raises(FMICallException):
        s.enterStepMode()  # already in Step Mode (no Event Mode)
    with pytest.raises(FMICallException):
        s.enterEventMode()
    assert "Event Mode is not used" in log.last
    with pytest.raises(FMICallException):
        s.updateDiscreteStates()
    with pytest.raises(FMICallException):
        s.enterConfigurationMode()
    assert "structural parameters" in log.last
    with pytest.raises(FMICallException):
        s.exitConfigurationMode()
    with pytest.raises(FMICallException):
        s.getOutputDerivatives([vr["arm1.F.x"]], [1])
    assert "maxOutputDerivativeOrder" in log.last
    assert s.getOutputDerivatives([], []) == []
    n = ctypes.c_size_t()
    assert _raw(s, "fmi3GetNumberOfContinuousStates", s.component, ctypes.byref(n)) == ERROR
    assert "only for Model Exchange" in log.last
    assert _raw(s, "fmi3GetNumberOfVariableDependencies", s.component, 0, ctypes.byref(n)) == ERROR
    assert _raw(s, "fmi3EvaluateDiscreteStates", s.component) == ERROR
    assert _raw(s, "fmi3ActivateModelPartition", s.component, 0, 0.0) == ERROR
    s.setDebugLogging(True, ["logStatusError"])
    with pytest.raises(FMICallException):
        s.setDebugLogging(True, ["logNoSuchCategory"])
    assert "unknown log category" in log.last
    s.doStep(0.0, 0.01)  # still usable after rejected calls
    s.terminate()
    with pytest.raises(FMICallException):
        s.doStep(0.01, 0.01)  # after terminate
    s.reset()  # back to Instantiated, as new
    _init(s)
    assert s.getFloat64([vr["time"]]) == [0.0]
    s.doStep(0.0, 0.01)


def test_unknown_value_reference_and_other_types_are_rejected(raw_slave):
    s, vr, log = raw_slave
    _init(s)
    with pytest.raises(FMICallException):
        s.getFloat64([99999])
    assert "unknown value reference 99999" in log.last
    with pytest.raises(FMICallException):
        s.setFloat64([vr["arm1.T[1]"], 99999], [0.0, 0.0])
    assert "unknown value reference 99999" in log.last
    for getter in (s.getFloat32, s.getInt8, s.getUInt8, s.getInt16, s.getUInt16, s.getInt32, s.getUInt32,
                   s.getInt64, s.getUInt64, s.getBoolean, s.getString):
        assert getter([]) == []  # nothing asked: fine
        with pytest.raises(FMICallException):
            getter([0])
        assert "unknown value reference 0" in log.last
    for setter, value in ((s.setFloat32, 1.0), (s.setInt32, 1), (s.setUInt64, 1), (s.setBoolean, True),
                          (s.setString, "x")):
        setter([], [])
        with pytest.raises(FMICallException):
            setter([0], [value])
    with pytest.raises(FMICallException):
        s.getBinary([0])
    with pytest.raises(FMICallException):
        s.setBinary([0], [b"\x01"])
    with pytest.raises(FMICallException):
        s.getClock([0])
    assert "no clocks" in log.last
    with pytest.raises(FMICallException):
        s.setFloat64([vr["object.x"]], [0.3])  # calculated, not settable
    with pytest.raises(FMICallException):
        s.setFloat64([vr["arm1.base.x"]], [0.0])  # fixed parameter after initialization
    assert "fixed parameter" in log.last


def test_time_is_read_only(raw_slave):
    s, vr, log = raw_slave
    time_vr = vr["time"]
    _init(s)
    assert s.getFloat64([time_vr]) == [0.0]
    s.doStep(0.0, 0.01)
    assert s.getFloat64([time_vr, vr["arm1.q[1]"]])[0] == 0.01
    with pytest.raises(FMICallException):
        s.setFloat64([time_vr], [1.0])
    assert "independent variable" in log.last


def test_bad_step_and_bad_values_are_rejected(raw_slave):
    s, vr, log = raw_slave
    _init(s)
    for h in (0.0, -0.01, float("nan")):
        with pytest.raises(FMICallException):
            s.doStep(0.0, h)
        assert "positive finite step" in log.last
    with pytest.raises(FMICallException):
        s.doStep(1.0, 0.01)  # not the FMU's time
    with pytest.raises(FMICallException):
        s.setFloat64([vr["arm1.T[1]"]], [float("nan")])
    assert "finite" in log.last
    with pytest.raises(FMICallException):
        s.setFloat64([vr["object.m"]], [-1.0])
    assert "object.m" in log.last
    event, terminate, early, last = s.doStep(0.0, 0.01)  # still usable after rejected calls
    assert (event, terminate, early) == (False, False, False) and last == pytest.approx(0.01)


def test_null_pointers_and_bad_sizes_through_raw_ctypes(raw_slave):
    s, vr, log = raw_slave
    _init(s)
    c = s.component
    vrs = (fmi3ValueReference * 2)(vr["arm1.q[1]"], vr["object.x"])
    values = (ctypes.c_double * 2)()
    assert _raw(s, "fmi3GetFloat64", c, None, 2, None, 2) == ERROR and "null pointer" in log.last
    assert _raw(s, "fmi3SetFloat64", c, vrs, 2, None, 2) == ERROR and "null pointer" in log.last
    assert _raw(s, "fmi3GetFloat64", c, vrs, 2, values, 3) == ERROR and "nValues" in log.last
    assert _raw(s, "fmi3GetFloat64", c, vrs, 2, values, 2) == 0
    assert _raw(s, "fmi3GetFloat64", None, vrs, 2, values, 2) == ERROR
    flag, last = fmi3Boolean(), fmi3Float64()
    assert _raw(s, "fmi3DoStep", c, 0.0, 0.01, True, None, None, None, None) == ERROR
    assert "null pointer" in log.last
    assert _raw(s, "fmi3DoStep", c, 0.0, 0.01, True, ctypes.byref(flag), ctypes.byref(flag), ctypes.byref(flag),
                None) == ERROR
    assert _raw(s, "fmi3DoStep", None, 0.0, 0.01, True, ctypes.byref(flag), ctypes.byref(flag), ctypes.byref(flag),
                ctypes.byref(last)) == ERROR
    assert _raw(s, "fmi3GetFMUState", c, None) == ERROR
    assert _raw(s, "fmi3SetFMUState", c, None) == ERROR
    assert _raw(s, "fmi3SerializedFMUStateSize", c, None, None) == ERROR
    assert _raw(s, "fmi3GetDirectionalDerivative", c, None, 1, None, 1, None, 1, None, 1) == ERROR
    assert _raw(s, "fmi3GetAdjointDerivative", c, None, 1, None, 1, None, 1, None, 1) == ERROR
    assert _raw(s, "fmi3SetDebugLogging", c, True, 1, None) == ERROR
    assert _raw(s, "fmi3Terminate", None) == ERROR
    _raw(s, "fmi3FreeInstance", None)  # ignored
    assert _raw(s, "fmi3DoStep", c, 0.0, 0.01, True, ctypes.byref(flag), ctypes.byref(flag), ctypes.byref(flag),
                ctypes.byref(last)) == 0


def test_unknown_instantiation_token_is_rejected(plant_fmu, tmp_path):
    path = plant_fmu("lightweight", "3")
    md, _ = _md(path)
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    for cls in (FMU3Slave, FMU3Model):
        log = _Log()
        s = cls(guid=BAD_TOKEN, unzipDirectory=unzip, modelIdentifier="TentaclePlant", instanceName="bad")
        with pytest.raises(Exception, match="instantiate"):
            s.instantiate(logMessage=log)
        assert "expected instantiation token" in log.last and md.guid in log.last
        s.freeLibrary()


def test_scheduled_execution_and_intermediate_variables_are_refused(plant_fmu, tmp_path):
    path = plant_fmu("lightweight", "3")
    md, vr = _md(path)
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    from fmpy.fmi3 import FMU3ScheduledExecution

    log = _Log()
    se = FMU3ScheduledExecution(guid=md.guid, unzipDirectory=unzip, modelIdentifier="TentaclePlant",
                                instanceName="se")
    with pytest.raises(Exception, match="instantiate"):
        se.instantiate(logMessage=log)
    se.freeLibrary()
    cs = FMU3Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="TentaclePlant", instanceName="iu")
    with pytest.raises(Exception, match="instantiate"):
        cs.instantiate(logMessage=log, requiredIntermediateVariables=[vr["arm1.F.x"]])
    assert "intermediate" in log.last
    cs.freeLibrary()


def test_event_mode_used_anyway_is_consistent(plant_fmu, tmp_path):
    """hasEventMode is false; an importer that still asks for Event Mode gets an event-free one."""
    path = plant_fmu("lightweight", "3")
    _, vr = _md(path)
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    log = _Log()
    s = _slave(path, unzip, log=log, eventModeUsed=True)
    with pytest.raises(FMICallException):
        s.doStep(0.0, 0.01)  # in Event Mode after initialization
    assert s.updateDiscreteStates() == (False, False, False, False, False, 0.0)
    s.enterStepMode()
    s.doStep(0.0, 0.01)
    s.enterEventMode()
    s.setFloat64([vr["solver.alpha"]], [40.0])
    s.enterStepMode()
    s.doStep(0.01, 0.01)
    assert s.getFloat64([vr["time"]]) == [pytest.approx(0.02)]
    close_all(s)


def test_fmi2_fmu_is_unchanged_by_fmi3_support(plant_fmu, tmp_path):
    """The FMI 2 FMU keeps its own value references and has no time variable."""
    path = plant_fmu("lightweight", "2")
    md, vr = _md(path)
    assert md.fmiVersion == "2.0" and "time" not in vr
    assert [v.valueReference for v in md.modelVariables] == list(range(len(md.modelVariables)))
    md3, vr3 = _md(plant_fmu("lightweight", "3"))
    assert {n: r for n, r in vr3.items() if n != "time"} == vr
    unzip = extract(str(path), unzipdir=str(tmp_path / "u"))
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="TentaclePlant", instanceName="two")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.doStep(0.0, 0.01)
    with pytest.raises(FMICallException):
        s.getReal([vr3["time"]])  # beyond the FMI 2 table
    close_all(s)

"""Plant FMU hardening (issue 12): exported symbols, two FMUs in one process, checked step sizes and
states, the FMI 2 state table, leaks and forbidden calls. Each test failed before its fix."""

from __future__ import annotations

import ctypes
import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model, FMU2Slave
from fmpy.fmi3 import FMU3Model, FMU3Slave

from fmu_plant.build import platform_folder, shared_library_suffix

ROOT = Path(__file__).resolve().parents[1]


def _library(fmu: Path, fmi: str) -> str:
    return f"binaries/{platform_folder(fmi)}/TentaclePlant{shared_library_suffix()}"


# -- 1. only the FMI entry points are exported -----------------------------------------------------

@pytest.mark.skipif(shutil.which("nm") is None, reason="needs binutils' nm")
@pytest.mark.parametrize("fmi", ["2", "3"])
def test_binary_exports_only_fmi_functions(plant_fmu, tmp_path, fmi):
    path = plant_fmu("lightweight", fmi)
    with zipfile.ZipFile(path) as z:
        z.extract(_library(path, fmi), tmp_path)
    out = subprocess.run(["nm", "-D", "--defined-only", str(tmp_path / _library(path, fmi))],
                         capture_output=True, text=True, check=True).stdout
    names = [line.split()[-1] for line in out.splitlines() if line.strip()]
    assert len(names) > 40, names  # the FMI API itself is there
    assert [n for n in names if not n.startswith(f"fmi{fmi}")] == []


# -- 4. two different plant FMUs in one process (RTLD_GLOBAL) --------------------------------------

_TRAJECTORY_SCRIPT = r"""
import ctypes, json, sys, zipfile
from fmpy import simulate_fmu
fmi, lib, out_dir = sys.argv[1], sys.argv[2], sys.argv[3]
fmus = sys.argv[4:]
dirs, handles = [], []
for k, fmu in enumerate(fmus):
    d = f"{out_dir}/u{k}"
    zipfile.ZipFile(fmu).extractall(d)
    handles.append(ctypes.CDLL(f"{d}/{lib}", mode=ctypes.RTLD_GLOBAL))  # as some importers do
    dirs.append(d)
result = []
for d in dirs:
    r = simulate_fmu(d, fmi_type="CoSimulation", stop_time=0.2, output_interval=1e-2,
                     output=["arm1.q[1]", "arm2.q[2]", "object.x", "object.z"])
    result.append([list(map(float, r[n])) for n in r.dtype.names])
print(json.dumps(result))
"""


def _trajectories(fmi: str, fmus: list[Path], tmp_path: Path) -> list[np.ndarray]:
    out_dir = tmp_path / f"run{len(list(tmp_path.iterdir()))}"
    out_dir.mkdir()
    proc = subprocess.run([sys.executable, "-c", _TRAJECTORY_SCRIPT, fmi, _library(fmus[0], fmi), str(out_dir),
                           *map(str, fmus)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return [np.array(t) for t in json.loads(proc.stdout.splitlines()[-1])]


@pytest.mark.slow
@pytest.mark.parametrize("fmi", ["2", "3"])
def test_two_different_plant_fmus_in_one_process(plant_fmu, tmp_path, fmi):
    """2x7 lightweight and 2x3 distributed, loaded RTLD_GLOBAL in both orders: each gives its own trajectory."""
    light = plant_fmu("lightweight", fmi, 2, 7)
    dist = plant_fmu("distributed", fmi, 2, 3)
    alone_light, = _trajectories(fmi, [light], tmp_path)
    alone_dist, = _trajectories(fmi, [dist], tmp_path)
    assert np.abs(alone_light - alone_dist).max() > 1e-6  # the two models really differ
    first_light = _trajectories(fmi, [light, dist], tmp_path)
    first_dist = _trajectories(fmi, [dist, light], tmp_path)
    np.testing.assert_array_equal(first_light[0], alone_light)
    np.testing.assert_array_equal(first_light[1], alone_dist)
    np.testing.assert_array_equal(first_dist[0], alone_dist)
    np.testing.assert_array_equal(first_dist[1], alone_light)


# -- raw instances of either FMI version -----------------------------------------------------------

class Plant:
    """One raw instance of the plant FMU (FMI 2 or 3, Co-Simulation or Model Exchange) and its log."""

    def __init__(self, path: Path, unzip: str, fmi: str, kind: str = "cs", name: str = "a"):
        md = read_model_description(str(path))
        self.fmi, self.kind, self.messages = fmi, kind, []
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.nx = len(md.derivatives)
        ident = (md.coSimulation if kind == "cs" else md.modelExchange).modelIdentifier
        cls = {("2", "cs"): FMU2Slave, ("2", "me"): FMU2Model, ("3", "cs"): FMU3Slave, ("3", "me"): FMU3Model}
        self.fmu = cls[fmi, kind](guid=md.guid, unzipDirectory=unzip, modelIdentifier=ident, instanceName=name)
        if fmi == "2":
            from fmpy import fmi2

            cb = fmi2.fmi2CallbackFunctions()
            cb.logger = fmi2.fmi2CallbackLoggerTYPE(lambda env, n, st, cat, msg: self.messages.append(msg.decode()))
            cb.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmi2.calloc)
            cb.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmi2.free)
            self._keep = cb
            self.fmu.instantiate(callbacks=cb)
        else:
            self.fmu.instantiate(logMessage=lambda env, st, cat, msg: self.messages.append(msg.decode()))

    @property
    def last(self) -> str:
        return self.messages[-1] if self.messages else ""

    def enter_init(self):
        if self.fmi == "2":
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=0.0)

    def init(self):
        self.enter_init()
        self.fmu.exitInitializationMode()
        return self

    def set(self, names, values):
        vrs = [self.vr[n] for n in names]
        return self.fmu.setReal(vrs, values) if self.fmi == "2" else self.fmu.setFloat64(vrs, values)

    def get(self, names):
        vrs = [self.vr[n] for n in names]
        return self.fmu.getReal(vrs) if self.fmi == "2" else self.fmu.getFloat64(vrs)

    def do_step(self, t, h):
        return self.fmu.doStep(t, h)

    def get_state(self):
        return self.fmu.getFMUstate() if self.fmi == "2" else self.fmu.getFMUState()

    def set_state(self, state):
        return self.fmu.setFMUstate(state) if self.fmi == "2" else self.fmu.setFMUState(state)

    def free_state(self, state):
        return self.fmu.freeFMUstate(state) if self.fmi == "2" else self.fmu.freeFMUState(state)

    def serialize(self, state) -> bytes:
        return bytes(self.fmu.serializeFMUstate(state) if self.fmi == "2" else self.fmu.serializeFMUState(state))

    def deserialize(self, blob: bytes):
        return self.fmu.deSerializeFMUstate(blob) if self.fmi == "2" else self.fmu.deserializeFMUState(blob)

    def derivatives(self):
        """Raw fmi2GetDerivatives / fmi3GetContinuousStateDerivatives: (status, values)."""
        buf = (ctypes.c_double * self.nx)()
        name = "fmi2GetDerivatives" if self.fmi == "2" else "fmi3GetContinuousStateDerivatives"
        return self.fmu._functions[name](self.fmu.component, buf, self.nx), list(buf)

    def set_states(self, x):
        buf = (ctypes.c_double * self.nx)(*x)
        return self.fmu._functions[f"fmi{self.fmi}SetContinuousStates"](self.fmu.component, buf, self.nx)

    def time(self) -> float:
        if self.fmi == "3":
            return self.fmu.getFloat64([self.vr["time"]])[0]
        t = ctypes.c_double()
        assert self.fmu._functions["fmi2GetRealStatus"](self.fmu.component, 2, ctypes.byref(t)) == 0
        return t.value

    def close(self):
        self.fmu.freeInstance()


@pytest.fixture()
def plant(plant_fmu, tmp_path):
    """``plant(fmi, kind="cs", arm_model="lightweight", name="a")`` -> a raw instance, freed at the end."""
    made = []

    def make(fmi: str, kind: str = "cs", arm_model: str = "lightweight", name: str = "a") -> Plant:
        path = plant_fmu(arm_model, fmi)
        unzip = tmp_path / f"u{fmi}{arm_model}"
        if not unzip.exists():
            zipfile.ZipFile(path).extractall(unzip)
        made.append(Plant(path, str(unzip), fmi, kind, name))
        return made[-1]

    yield make
    for p in made:
        p.close()


# -- 2. checked step sizes, bounded work per doStep ------------------------------------------------

@pytest.mark.parametrize("fmi", ["2", "3"])
def test_huge_step_is_refused_and_changes_nothing(plant, fmi):
    """doStep(0, 1e16) used to overflow the sub-step count (UB) and return OK after one RK4 step of 1e16 s."""
    p = plant(fmi).init()
    x0 = p.get(["object.x", "arm1.q[1]"])
    for h in (1e16, 1e300):
        with pytest.raises(FMICallException):
            p.do_step(0.0, h)
        assert "internal steps" in p.last and "allowed per call" in p.last
    assert p.get(["object.x", "arm1.q[1]"]) == x0 and p.time() == 0.0
    p.do_step(0.0, 0.01)  # the instance goes on
    assert p.time() == pytest.approx(0.01)


@pytest.mark.parametrize("fmi", ["2", "3"])
def test_step_beyond_the_work_cap_is_refused_with_the_largest_allowed_step(plant, fmi):
    """A doStep does at most 1e6 RK4 or 1e4 Radau IIA internal steps; a longer one is refused before any work."""
    p = plant(fmi).init()
    p.set(["solver.method"], [1.0])
    with pytest.raises(FMICallException):
        p.do_step(0.0, 10.0)  # 2e4 Radau steps of 0.5 ms (about 25 s of work before the cap)
    assert "more than the 10000 allowed per call" in p.last and "at most 5 s" in p.last
    p.set(["solver.method"], [0.0])
    with pytest.raises(FMICallException):
        p.do_step(0.0, 5e4)  # 1e8 RK4 steps (about 200 s)
    assert "more than the 1000000 allowed per call" in p.last and "at most 500 s" in p.last
    assert p.time() == 0.0
    p.do_step(0.0, 0.01)
    assert p.time() == pytest.approx(0.01)


@pytest.mark.parametrize("fmi", ["2", "3"])
def test_parameters_outside_min_max_are_refused_when_set(plant, fmi):
    p = plant(fmi)
    for name, value in (("solver.h", 0.0), ("solver.h", -1.0), ("solver.h", 1e-300), ("solver.h", 2.0),
                        ("solver.method", 2.0), ("object.m", 0.0), ("arm1.contact.s", 1.5)):
        with pytest.raises(FMICallException):
            p.set([name], [value])
        assert f"set {name}: expected a value in" in p.last
    p.init()
    with pytest.raises(FMICallException):
        p.set(["solver.h"], [0.0])  # tunable, still checked after initialization
    p.do_step(0.0, 0.01)


# -- 3. FMU states: every field checked, in both FMI versions --------------------------------------

def _layout(plant_model, arm_model="lightweight"):
    """Byte offsets of CoreState (core.h): magic, size, phase, pad, time, x[nx], u[nu], p[np]."""
    model = plant_model(arm_model)
    nx, nu = model.spec.n_x, model.spec.n_q
    return {"magic": 0, "size": 4, "phase": 8, "time": 16, "x": 24, "u": 24 + 8 * nx, "p": 24 + 8 * (nx + nu),
            "end": 24 + 8 * (nx + nu + len(model.params))}, model.param_index


def _patch(blob: bytes, offset: int, fmt: str, value) -> bytes:
    import struct

    b = bytearray(blob)
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


@pytest.mark.parametrize("fmi", ["2", "3"])
def test_corrupted_serialized_states_are_refused(plant, plant_model, fmi):
    """FMI 2 used to check only magic, size and finite x; both now check phase, time, inputs and parameter ranges."""
    p = plant(fmi).init()
    p.set(["arm1.T[1]"], [0.02])
    p.do_step(0.0, 0.05)
    good = p.get_state()
    blob = p.serialize(good)
    at, pi = _layout(plant_model)
    assert len(blob) == at["end"]
    nan, inf = float("nan"), float("inf")
    bad = {
        "magic": _patch(blob, at["magic"], "I", 0x12345678),
        "size": _patch(blob, at["size"], "I", 8),
        **{f"phase={v}": _patch(blob, at["phase"], "i", v) for v in (0, -1, 3, 256)},
        "time=nan": _patch(blob, at["time"], "d", nan),
        "time=inf": _patch(blob, at["time"], "d", inf),
        "x=nan": _patch(blob, at["x"], "d", nan),
        "u=nan": _patch(blob, at["u"], "d", nan),
        "u=-inf": _patch(blob, at["u"], "d", -inf),
        **{f"solver.h={v}": _patch(blob, at["p"] + 8 * pi["solver.h"], "d", v) for v in (0.0, -1.0, 1e-300, nan)},
        "solver.method=7": _patch(blob, at["p"] + 8 * pi["solver.method"], "d", 7.0),
        "object.m=-1": _patch(blob, at["p"] + 8 * pi["object.m"], "d", -1.0),
    }
    for what, corrupted in bad.items():
        with pytest.raises(FMICallException):
            p.deserialize(corrupted)
        assert "not a state of this FMU" in p.last, what
    restored = p.deserialize(blob)
    p.do_step(0.05, 0.05)
    p.set_state(restored)
    assert p.time() == pytest.approx(0.05)
    p.do_step(0.05, 0.05)
    p.fmu.reset()
    p.init()
    p.do_step(0.0, 0.01)
    for st in (good, restored):
        p.free_state(st)


@pytest.mark.parametrize("fmi", ["2", "3"])
def test_state_functions_work_after_a_failed_exit_initialization(plant, fmi):
    """FMI 2.0 and 3.0 allow get/set FMU state in the error state; FMI 2 used to refuse them."""
    p = plant(fmi)
    p.enter_init()
    good = p.get_state()
    p.set(["arm1.base.x"], [-5.0])  # the arm can no longer reach the object
    with pytest.raises(FMICallException):
        p.fmu.exitInitializationMode()
    assert "cannot reach" in p.last
    failed = p.get_state()
    p.set_state(good)
    p.fmu.exitInitializationMode()
    p.do_step(0.0, 0.01)
    for st in (good, failed):
        p.free_state(st)


@pytest.mark.parametrize("fmi", ["2", "3"])
def test_state_of_one_interface_type_is_refused_by_the_other(plant, fmi):
    """A Co-Simulation state set into a Model Exchange instance made it refuse GetDerivatives (FMI 2)."""
    cs = plant(fmi, "cs", name="cs").init()
    cs.do_step(0.0, 0.01)
    cs_state = cs.get_state()
    cs_blob = cs.serialize(cs_state)
    me = plant(fmi, "me", name="me").init()
    me.fmu.enterContinuousTimeMode()
    me_state = me.get_state()
    me_blob = me.serialize(me_state)
    into_me = me.deserialize(cs_blob)
    with pytest.raises(FMICallException):
        me.set_state(into_me)
    assert "interface type" in me.last
    assert me.derivatives()[0] == 0  # still a working Model Exchange instance
    into_cs = cs.deserialize(me_blob)
    with pytest.raises(FMICallException):
        cs.set_state(into_cs)
    assert "interface type" in cs.last
    cs.do_step(0.01, 0.01)
    for inst, st in ((cs, cs_state), (cs, into_cs), (me, me_state), (me, into_me)):
        inst.free_state(st)


# -- 6. leaks, non-finite outputs, forbidden calls -------------------------------------------------

def _heap_in_use() -> int:
    libc = ctypes.CDLL(None)

    class Mallinfo2(ctypes.Structure):
        _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                   "fsmblks", "uordblks", "fordblks", "keepcost")]

    libc.mallinfo2.restype = Mallinfo2
    info = libc.mallinfo2()
    return info.uordblks + info.hblkhd


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallinfo2")
@pytest.mark.parametrize("fmi", ["2", "3"])
def test_fmu_states_still_held_are_freed_with_the_instance(plant, fmi):
    """Each FMU state not freed before FreeInstance used to leak (864 B for 2x7). Raw calls, so that
    Python allocates next to nothing in the loop."""
    p = plant(fmi)  # keeps the library loaded
    f, guid = p.fmu._functions, p.fmu.guid.encode()
    rounds, per_round = 300, 2

    def one_round():
        if fmi == "2":
            comp = f["fmi2Instantiate"](b"leak", 1, guid, None, ctypes.byref(p._keep), 0, 0)  # 1: fmi2CoSimulation
        else:
            from fmpy.fmi3 import fmi3IntermediateUpdateCallback, fmi3LogMessageCallback

            comp = f["fmi3InstantiateCoSimulation"](b"leak", guid, None, False, False, False, False, None, 0, None,
                                                    fmi3LogMessageCallback(), fmi3IntermediateUpdateCallback())
        assert comp
        for _ in range(per_round):
            assert f[f"fmi{fmi}GetFMU{'s' if fmi == '2' else 'S'}tate"](comp, ctypes.byref(ctypes.c_void_p())) == 0
        f[f"fmi{fmi}FreeInstance"](comp)

    one_round()
    before = _heap_in_use()
    for _ in range(rounds):
        one_round()
    grown = _heap_in_use() - before
    assert grown < rounds * per_round * 864 / 4, f"{grown} bytes still allocated after {rounds} instances"


@pytest.mark.parametrize("fmi", ["2", "3"])
def test_outputs_of_out_of_range_states_are_an_error_not_nan(plant, fmi):
    """After SetContinuousStates(1e308) the outputs used to come back NaN with status OK."""
    p = plant(fmi, "me").init()
    p.fmu.enterContinuousTimeMode()
    assert p.set_states([1e308] * p.nx) == 0  # finite, so accepted
    outputs = ["object.x", "arm1.F.x", "constraint.residual"]
    try:
        values = p.get(outputs)
    except FMICallException:
        assert "not finite" in p.last
    else:
        assert np.all(np.isfinite(values)), values
    assert p.derivatives()[0] == 3 and "not finite" in p.last


def test_fmi2_calls_the_state_table_forbids_are_refused(plant):
    """FMI 2.0: no fmi2GetReal in the instantiated state, no fmi2GetDerivatives in initialization mode,
    no fmi2Set{Integer,Boolean,String} in continuous-time mode."""
    cs = plant("2", "cs", name="cs")
    with pytest.raises(FMICallException):
        cs.get(["object.m"])
    assert "illegal call sequence" in cs.last
    cs.init()
    assert cs.get(["object.m"]) == [1.0]
    me = plant("2", "me", name="me")
    nx = me.nx
    buf = (ctypes.c_double * nx)()
    f = me.fmu._functions
    assert f["fmi2GetNominalsOfContinuousStates"](me.fmu.component, buf, nx) == 0  # allowed when instantiated
    me.enter_init()
    assert f["fmi2GetDerivatives"](me.fmu.component, buf, nx) == 3
    assert f["fmi2GetNominalsOfContinuousStates"](me.fmu.component, buf, nx) == 3
    me.fmu.exitInitializationMode()
    me.fmu.enterContinuousTimeMode()
    for fn in ("fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString"):
        assert f[fn](me.fmu.component, None, 0, None) == 3, fn
        assert "illegal call sequence" in me.last
    assert f["fmi2GetDerivatives"](me.fmu.component, buf, nx) == 0

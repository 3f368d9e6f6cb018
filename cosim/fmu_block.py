"""An FMU as a co-simulation block: the one choke point for every FMI call.

``FmuBlock`` loads an FMI 2.0 or 3.0 Co-Simulation FMU with fmpy, and calls the
FMI functions through fmpy's ctypes bindings with preallocated arrays (fmpy's
convenience wrappers allocate per call). Every status is checked here; an
error raises :class:`FmuError` carrying the FMU's own log messages. The
instance is terminated and freed by :meth:`close` (also on errors, and by the
context manager). The master's loop in C calls the three per-step functions
through the pointers, buffers and checks that :meth:`FmuBlock.native_plant`
hands it, and comes back here for their errors.
"""

from __future__ import annotations

import ctypes
import functools
import shutil
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from difflib import get_close_matches
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
from fmpy import extract, read_model_description

from cosim.native_loop import NativePlant

FMI_OK, FMI_WARNING = 0, 1
_STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]


class FmuError(RuntimeError):
    """An FMI call failed; the message holds the FMU's log."""


class FmuSignalError(ValueError):
    """A variable name does not exist in the FMU (or has the wrong causality)."""


def read_description(path: str | Path) -> Any:
    """The model description of the FMU at ``path``.

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    FmuSignalError
        The file is not a valid FMU (not a zip archive, no or a broken ``modelDescription.xml``).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"FMU: expected an existing .fmu file, got {str(path)!r}")
    stat = path.stat()
    try:
        return _parsed_description(str(path.resolve()), stat.st_ino, stat.st_size, stat.st_mtime_ns, stat.st_ctime_ns)
    except Exception as exc:  # noqa: BLE001 - fmpy raises zipfile, lxml, KeyError and bare Exception errors here
        raise FmuSignalError(f"FMU {path}: not a valid FMU ({type(exc).__name__}: {exc}); expected a zip "
                             "archive holding a modelDescription.xml") from None


@functools.lru_cache(maxsize=8)
def _parsed_description(path: str, inode: int, size: int, mtime_ns: int, ctime_ns: int) -> Any:
    """The parsed ``modelDescription.xml`` of one version of a file (a run reads its plant's three times).

    Keyed by the file's identity and version: a file replaced or rewritten is parsed again (a
    failure is not kept). The callers only read the description.
    """
    return read_model_description(path)


def _suggest(name: str, candidates: Iterable[str]) -> str:
    close = get_close_matches(name, list(candidates), n=3, cutoff=0.6)
    return f"; nearest: {', '.join(close)}" if close else ""


class FmuBlock:
    """Co-Simulation FMU driven through fmpy.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    name : str
        Block name used in signal paths (``plant.arm1.q[5]``).
    inputs, outputs : sequence of str, optional
        The FMU variables exchanged every step (default: all inputs, all outputs).
    parameters : mapping, optional
        Start values set before initialization (``{"object.m": 1.2}``).
    """

    def __init__(
        self,
        path: str | Path,
        name: str = "plant",
        inputs: Sequence[str] | None = None,
        outputs: Sequence[str] | None = None,
        parameters: Mapping[str, float] | None = None,
    ) -> None:
        self.path = Path(path)
        self.name = name
        self.description = read_description(self.path)
        if self.description.coSimulation is None:
            raise FmuSignalError(f"{self.path.name}: expected a Co-Simulation FMU")
        self.fmi_version = self.description.fmiVersion.split(".")[0]
        self.variables = {v.name: v for v in self.description.modelVariables}
        self.units = {v.name: (v.unit or (v.declaredType.unit if v.declaredType else None) or "1")
                      for v in self.description.modelVariables}
        all_inputs = [v.name for v in self.description.modelVariables if v.causality == "input"]
        all_outputs = [v.name for v in self.description.modelVariables if v.causality == "output"]
        self.inputs = tuple(inputs) if inputs is not None else tuple(all_inputs)
        self.outputs = tuple(outputs) if outputs is not None else tuple(all_outputs)
        for n in self.inputs:
            self._check_name(n, "input", all_inputs)
        for n in self.outputs:
            self._check_name(n, "output", all_outputs)
        self.parameters = parameters or {}
        self._log: list[str] = []
        self._unzip = tempfile.mkdtemp(prefix="tentacle-fmu-")
        self._fmu = None
        self._component = None
        self.time = 0.0
        self._in_vr = self._vr_array(self.inputs)
        self._out_vr = self._vr_array(self.outputs)
        self._in_val = np.zeros(len(self.inputs))
        self._out_val = self._own_out_val = np.zeros(len(self.outputs))
        self._in_ptr = self._in_val.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self._out_ptr = self._out_val.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self.dt: float | None = None
        self._n_in, self._n_out = len(self.inputs), len(self.outputs)
        self._unbind_hot_path()

    @property
    def parameters(self) -> dict[str, float]:
        """Start values set before initialization, by FMU parameter name (a copy)."""
        return dict(self._parameters)

    @parameters.setter
    def parameters(self, values: Mapping[str, float]) -> None:
        """Replace the start values; they apply from the next :meth:`initialize` (a new run)."""
        names = [v.name for v in self.description.modelVariables if v.causality == "parameter"]
        values = dict(values)
        for n in values:
            self._check_name(n, "parameter", names)
        self._parameters = values

    def _nvals(self, n: int) -> tuple[int, ...]:
        return (n,) if self.fmi_version == "3" else ()

    # -- set-up -----------------------------------------------------------------
    def _check_name(self, name: str, causality: str, candidates: list[str]) -> None:
        if name not in candidates:
            raise FmuSignalError(
                f"{self.name}: expected an FMU {causality} name, got {name!r}{_suggest(name, candidates)}"
            )

    def _vr_array(self, names: Sequence[str]) -> ctypes.Array:
        vr_type = ctypes.c_uint32
        return (vr_type * max(len(names), 1))(*[self.variables[n].valueReference for n in names])

    def _logger(self, *args: object) -> None:
        message = args[-1]
        if isinstance(message, bytes):
            message = message.decode("utf-8", "replace")
        self._log.append(str(message))

    def _raise(self, function: str, status: int) -> NoReturn:
        label = _STATUS[status] if 0 <= status < len(_STATUS) else "illegal"
        log = "\n  ".join(self._log[-10:])
        raise FmuError(f"{self.name}: {function} returned {label}" + (f":\n  {log}" if log else ""))

    def initialize(self, start_time: float = 0.0) -> None:
        """Instantiate, set the parameters, and initialize at ``start_time``.

        The FMU is unpacked and its library loaded at the first call. A live
        instance (an earlier ``initialize`` without :meth:`close`) is terminated and
        freed first, and the new one comes from the same loaded library: a run after
        a run neither unpacks the FMU nor loads its library again (a sweep's worker
        starts each point so). After :meth:`close`, the next call unpacks anew.
        """
        try:
            if self._fmu is None:
                extract(str(self.path), unzipdir=self._unzip)
                self._fmu = self._load_library()
            else:
                self.free_instance()
            if self.fmi_version == "2":
                self._init_fmi2(start_time)
            else:
                self._init_fmi3(start_time)
        except BaseException:
            self.close()
            raise
        self.time = start_time

    def _load_library(self) -> Any:
        from fmpy import fmi2, fmi3

        md = self.description
        cls = fmi2.FMU2Slave if self.fmi_version == "2" else fmi3.FMU3Slave
        return cls(guid=md.guid, unzipDirectory=self._unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                   instanceName=self.name)

    def _init_fmi2(self, start_time: float) -> None:
        from fmpy import fmi2

        fmu = self._fmu
        callbacks = fmi2.fmi2CallbackFunctions()
        callbacks.logger = fmi2.fmi2CallbackLoggerTYPE(self._fmi2_logger)
        callbacks.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmi2.calloc)
        callbacks.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmi2.free)
        self._callbacks = callbacks
        try:
            fmu.instantiate(callbacks=callbacks)
        except Exception as exc:  # fmpy raises a bare Exception here
            raise FmuError(f"{self.name}: fmi2Instantiate failed: {' '.join(self._log[-5:])}") from exc
        self._component = fmu.component
        f = fmu._functions  # raw ctypes functions: no per-call allocation
        self._set_real = f["fmi2SetReal"]
        self._get_real = f["fmi2GetReal"]
        self._bind_hot_path("fmi2SetReal", "fmi2GetReal", "fmi2DoStep", (1,))  # noSetFMUStatePriorCurrentPoint
        self._call("fmi2SetupExperiment", self._component, 0, 0.0, start_time, 0, 0.0)
        self._set_parameters()
        self._call("fmi2EnterInitializationMode", self._component)
        self._call("fmi2ExitInitializationMode", self._component)

    def _fmi2_logger(self, env: object, instance: bytes, status: int, category: bytes, message: bytes) -> None:
        self._logger(message)

    def _init_fmi3(self, start_time: float) -> None:
        from fmpy import fmi3

        fmu = self._fmu
        self._log_cb = fmi3.fmi3LogMessageCallback(self._fmi3_logger)
        try:
            fmu.instantiate(loggingOn=False, logMessage=self._log_cb)
        except Exception as exc:  # fmpy raises a bare Exception here
            raise FmuError(f"{self.name}: fmi3InstantiateCoSimulation failed: {' '.join(self._log[-5:])}") from exc
        self._component = fmu.component
        f = fmu._functions
        self._set_real = f["fmi3SetFloat64"]
        self._get_real = f["fmi3GetFloat64"]
        self._flags = [ctypes.c_bool() for _ in range(3)]
        self._last_time = ctypes.c_double()
        # noSetFMUStatePriorCurrentPoint, then fmi3DoStep's output arguments, referenced once.
        self._bind_hot_path("fmi3SetFloat64", "fmi3GetFloat64", "fmi3DoStep",
                            (ctypes.c_bool(True), *(ctypes.byref(f) for f in self._flags),
                             ctypes.byref(self._last_time)))
        self._call("fmi3EnterInitializationMode", self._component, False, 0.0, start_time, False, 0.0)
        self._set_parameters()
        self._call("fmi3ExitInitializationMode", self._component)

    def _bind_hot_path(self, set_name: str, get_name: str, step_name: str, step_tail: tuple[object, ...]) -> None:
        """The three per-step calls, with their constant arguments bound once as C values.

        They go through function pointers of their own without ``argtypes``
        (fmpy's keep theirs): ctypes then converts no argument per call (that
        conversion cost about 0.7 us per call, measured on a compiled controller
        function). Every argument is a ctypes value of the C type (the two times
        go through two preallocated ``c_double``).
        """
        dll = self._fmu.dll

        def raw(name: str) -> Callable[..., int]:
            fn = dll[name]  # a new pointer: setting restype here leaves fmpy's untouched
            fn.restype = ctypes.c_int
            return fn

        comp = ctypes.c_void_p(self._component)
        size = ctypes.c_size_t
        v3 = self.fmi_version == "3"  # FMI 3 get/set also take the number of values
        n_in, n_out = (size(self._n_in),), (size(self._n_out),)
        self._put = functools.partial(raw(set_name), comp, self._in_vr, *n_in, self._in_ptr, *(n_in if v3 else ()))
        self._fetch = functools.partial(raw(get_name), comp, self._out_vr, *n_out, self._out_ptr,
                                        *(n_out if v3 else ()))
        self._advance = functools.partial(raw(step_name), comp)
        self._t, self._dt = ctypes.c_double(), ctypes.c_double()
        self._step_tail = step_tail

    def _unbind_hot_path(self) -> None:
        self._put = self._fetch = self._advance = self._not_running

    def _not_running(self, *args: object) -> int:
        raise FmuError(f"{self.name}: expected an initialized FMU (call initialize() first)")

    def _fmi3_logger(self, env: object, status: int, category: bytes, message: bytes) -> None:
        self._logger(message)

    def _call(self, function: str, *args: object) -> None:
        status = self._fmu._functions[function](*args)
        if status > FMI_WARNING:
            self._raise(function, status)

    def _set_parameters(self) -> None:
        if self._parameters:
            self.set(list(self._parameters), list(self._parameters.values()))

    # -- stepping (hot path) ---------------------------------------------------
    @property
    def input_buffer(self) -> np.ndarray:
        """The array :meth:`set_inputs` hands to the FMU: fill it in place and pass it to skip a copy."""
        return self._in_val

    def output_into(self, buffer: np.ndarray | None) -> None:
        """Have :meth:`get_outputs` write into ``buffer`` (and return it); ``None``: the block's own buffer again.

        For a caller that keeps the outputs in an array of its own (the master's
        bus): one copy per step less. Call it before :meth:`initialize`.
        """
        if self._component is not None:
            raise FmuError(f"{self.name}: output_into() expected before initialize()")
        if buffer is None:
            buffer = self._own_out_val
        elif not (isinstance(buffer, np.ndarray) and buffer.dtype == np.float64 and buffer.shape == (self._n_out,)
                  and buffer.flags.c_contiguous and buffer.flags.writeable):
            raise FmuSignalError(f"{self.name}: output_into expected a writeable contiguous float64 array of "
                                 f"shape ({self._n_out},), got {getattr(buffer, 'shape', type(buffer).__name__)}")
        self._out_val = buffer
        self._out_ptr = buffer.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    def set_inputs(self, values: np.ndarray) -> None:
        """Set all wired inputs (ordered as :attr:`inputs`)."""
        if values is not self._in_val:
            self._in_val[:] = values
        status = self._put()
        if status > FMI_WARNING:
            self._raise("setReal(inputs)", status)

    def do_step(self, t: float, dt: float) -> None:
        """Advance the FMU from ``t`` to ``t + dt``."""
        self._t.value, self._dt.value = t, dt  # preallocated C doubles: no objects per step
        status = self._advance(self._t, self._dt, *self._step_tail)
        if status > FMI_WARNING:
            self._raise(f"doStep(t={t:.6g}, h={dt:.6g})", status)
        self.time = t + dt

    def get_outputs(self) -> np.ndarray:
        """All wired outputs (ordered as :attr:`outputs`); a reused buffer."""
        status = self._fetch()
        if status > FMI_WARNING:
            self._raise("getReal(outputs)", status)
        return self._out_val

    def native_plant(self, step: float) -> NativePlant:
        """The three per-step calls for the master's loop in C (:mod:`cosim.native_loop`), step ``step``.

        The C calls the same FMI functions on the same instance, value references and
        input buffer as :meth:`set_inputs`, :meth:`do_step` and :meth:`get_outputs`
        (with ``noSetFMUStatePriorToCurrentPoint``), and checks their status the same
        way; a failure comes back here to raise the same :class:`FmuError`. Valid
        until :meth:`close`.
        """
        if self._component is None:
            raise FmuError(f"{self.name}: expected an initialized FMU (call initialize() first)")
        v2 = self.fmi_version == "2"
        names = ("fmi2GetReal", "fmi2SetReal", "fmi2DoStep") if v2 else ("fmi3GetFloat64", "fmi3SetFloat64",
                                                                           "fmi3DoStep")
        dll = self._fmu.dll
        get_real, set_real, do_step = (ctypes.cast(dll[n], ctypes.c_void_p).value for n in names)
        flags = (0, 0, 0, 0) if v2 else (*(ctypes.addressof(f) for f in self._flags),
                                         ctypes.addressof(self._last_time))

        def explain(call: int, status: int, t: float) -> NoReturn:
            self._raise(("getReal(outputs)", "setReal(inputs)", f"doStep(t={t:.6g}, h={step:.6g})")[call], status)

        def sync(time: float) -> None:
            self.time = time

        return NativePlant(2 if v2 else 3, self._component, get_real, set_real, do_step, self._in_vr, self._in_val,
                           self._out_vr, self._n_out, flags, explain, sync, keep=(self._fmu, dll))

    # -- by name ------------------------------------------------------------------
    def get(self, names: Sequence[str]) -> np.ndarray:
        """Values of any variables by name."""
        for n in names:
            if n not in self.variables:
                raise FmuSignalError(f"{self.name}: expected a variable name, got {n!r}"
                                     f"{_suggest(n, self.variables)}")
        vr = self._vr_array(names)
        out = np.zeros(len(names))
        status = self._get_real(self._component, vr, len(names), out.ctypes.data_as(ctypes.POINTER(ctypes.c_double)),
                                *self._nvals(len(names)))
        if status > FMI_WARNING:
            self._raise(f"getReal({', '.join(names[:3])})", status)
        return out

    def set(self, names: Sequence[str], values: Sequence[float]) -> None:
        """Set any variables by name (parameters, inputs)."""
        for n in names:
            if n not in self.variables:
                raise FmuSignalError(f"{self.name}: expected a variable name, got {n!r}"
                                     f"{_suggest(n, self.variables)}")
        vr = self._vr_array(names)
        vals = np.ascontiguousarray(values, dtype=float)
        status = self._set_real(self._component, vr, len(names), vals.ctypes.data_as(ctypes.POINTER(ctypes.c_double)),
                                *self._nvals(len(names)))
        if status > FMI_WARNING:
            self._raise(f"setReal({', '.join(names[:3])})", status)

    @property
    def log(self) -> list[str]:
        """Messages the FMU logged so far."""
        return list(self._log)

    # -- tear-down ------------------------------------------------------------------
    def free_instance(self) -> None:
        """Terminate (if running) and free the instance, keeping the library loaded; idempotent.

        The next :meth:`initialize` instantiates from that library (the end of a run);
        :meth:`close` also unloads it.
        """
        comp, self._component = self._component, None
        self._unbind_hot_path()  # their arguments name the instance
        if self._fmu is not None and comp is not None:
            term = "fmi2Terminate" if self.fmi_version == "2" else "fmi3Terminate"
            free = "fmi2FreeInstance" if self.fmi_version == "2" else "fmi3FreeInstance"
            self._fmu._functions[term](comp)  # status ignored: we are tearing down
            self._fmu._functions[free](comp)

    def close(self) -> None:
        """Terminate (if running) and free the instance, and unload the library; idempotent."""
        self.free_instance()
        fmu, self._fmu = self._fmu, None
        if fmu is not None:
            try:
                fmu.freeLibrary()
            except OSError:
                pass
        shutil.rmtree(self._unzip, ignore_errors=True)

    def __enter__(self) -> FmuBlock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - safety net
        try:
            self.close()
        except Exception:  # noqa: BLE001 - never raise from a finalizer
            pass


class FmuStepBlock:
    """A Co-Simulation FMU as a master block (beside the plant): ``step`` sets the inputs and does one step.

    ``step(t, u)`` sets ``u`` (the inputs at ``t``) and calls ``doStep(t, dt)``;
    what it returns depends on ``read``:

    ``"before"``: the outputs read after setting the inputs, before the step:
        ``y(t)`` with the inputs at ``t`` (direct feedthrough), what a Python
        block's ``step(t, u)`` returns. Our block FMUs compute exactly that.
    ``"after"``: the outputs after the step (``y(t + dt)`` with the inputs
        held at their values of ``t``): what the FMI importers' parallel
        (Jacobi) schemes pass on at the next communication point.

    :meth:`reset` (called by :meth:`Master.run` before the first step)
    instantiates and initializes the FMU at ``start_time``;
    :meth:`initial_outputs` are its outputs after initialization, what a
    delayed (Jacobi) connection carries at the start. :meth:`close` frees it
    (the caller's job: the master closes only its plant).

    Parameters
    ----------
    fmu : FmuBlock
        The FMU (not initialized); its name, inputs, outputs and units are the block's.
    dt : float
        The communication step (s).
    start_time : float
        Where :meth:`reset` initializes the FMU (s).
    read : {"before", "after"}
        When the outputs are read, relative to the step.
    """

    READS = ("before", "after")

    def __init__(self, fmu: FmuBlock, dt: float, start_time: float = 0.0, read: str = "before") -> None:
        if read not in self.READS:
            raise ValueError(f"read: expected one of {self.READS}, got {read!r}")
        self.fmu, self.dt, self.start_time, self.read = fmu, float(dt), float(start_time), read
        self.name, self.inputs, self.outputs, self.units = fmu.name, fmu.inputs, fmu.outputs, fmu.units
        self._out = np.zeros(len(self.outputs))
        self._primed: np.ndarray | None = None

    @property
    def input_buffer(self) -> np.ndarray:
        return self.fmu.input_buffer

    def prime(self, u: np.ndarray) -> np.ndarray:
        """Initialize now with the inputs ``u`` set, and keep the outputs as :meth:`initial_outputs`.

        The next :meth:`reset` (the master's, at the start of its run) then keeps this instance.
        """
        self.reset()
        self.fmu.set_inputs(u)
        self._primed = self.fmu.get_outputs().copy()
        return self._primed

    def reset(self) -> None:
        if self._primed is not None and self.fmu._component is not None:
            self._initial, self._primed = self._primed, None
            return
        self._initial = self._primed = None
        self.fmu.initialize(self.start_time)  # a new instance, from the library loaded already

    @property
    def start_outputs(self) -> np.ndarray | None:
        """The outputs the last run started from (:meth:`prime`'s), or None when it was not primed."""
        return getattr(self, "_initial", None)

    def initial_outputs(self) -> np.ndarray:
        if getattr(self, "_initial", None) is not None:
            return self._initial.copy()
        return self.fmu.get_outputs().copy()

    def step(self, t: float, u: np.ndarray) -> np.ndarray:
        fmu = self.fmu
        fmu.set_inputs(u)
        if self.read == "after":
            fmu.do_step(t, self.dt)
            return fmu.get_outputs()
        self._out[:] = fmu.get_outputs()  # the FMU's buffer is overwritten by the next get
        fmu.do_step(t, self.dt)
        return self._out

    def close(self) -> None:
        self.fmu.close()

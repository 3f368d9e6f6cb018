"""CasADi Functions generated to C, compiled once, and called through ctypes.

Calling a CasADi ``Function`` from Python costs about 25 us of dispatch. The
controller blocks run every 1 ms communication step, so their hot paths are
generated to C with CasADi, compiled into the build cache and called through
ctypes with preallocated buffers (about 1-2 us per call).

Usage::

    fast = compile_function(f)      # f: casadi.Function with dense inputs
    y0, y1 = fast(x, p)             # numpy arrays in, numpy arrays out

The returned arrays are reused buffers: copy them if you keep them.
"""

from __future__ import annotations

import ctypes
import functools
import logging
import re
import tempfile
from pathlib import Path
from typing import NoReturn

import casadi as ca
import numpy as np

from fmu_plant.cache import cache_root, compile_flags, compile_shared, content_key, entry_valid

_DOUBLE_P = ctypes.POINTER(ctypes.c_double)

# Appended to every generated file: the function called with one pointer to its work arrays.
_CALL_SHIM = """

typedef struct { const casadi_real** arg; casadi_real** res; casadi_int* iw; casadi_real* w; } NAME_context;

CASADI_SYMBOL_EXPORT int NAME_call(const NAME_context* c) { return NAME(c->arg, c->res, c->iw, c->w, 0); }

/* The native step of a block that is this call alone (see controllers.block.NativeStep). */
CASADI_SYMBOL_EXPORT int NAME_step(const NAME_context* c, double t) { (void)t; return NAME_call(c); }
"""


_CODEGEN_OPTIONS = {"with_header": False, "casadi_int": "long long int"}
#: A file-scope variable of the generated C (not a constant, not a function): the memory pool and counters of
#: an embedded solver (``casadi_fN_mem``, ``casadi_fN_mem_counter``, ...), which CasADi checks out and releases
#: on every call without a lock.
_STATIC_DATA = re.compile(r"^static (?!const\b)([^()\n]*;)$", re.MULTILINE)
#: Every product and sum rounded on its own (no fused multiply-add, which compilers for FMA targets contract
#: to by default): the blocks' native C then computes what their Python computes. The libraries export every
#: symbol (ctypes needs them), so without ``-fno-semantic-interposition`` every call of a generated helper
#: (``casadi_fabs``, the solver's ``casadi_qr``, ...) goes through the PLT and none is inlined; with it the same
#: operations run inlined (the paper run's signals bit for bit the same; controller 2.24 -> 1.84, force 3.74 -> 3.27,
#: trajectory 1.67 -> 1.48 us per step, measured).
_FLAGS = ("-ffp-contract=off", "-fno-semantic-interposition")


def function_key(function: ca.Function, native_code: str = "") -> str:
    """The cache key of ``function``'s library: everything its generated C and library are made from.

    CasADi's serialization of the Function (its complete expression graph,
    constants bit for bit, names and sparsity: the Function can be rebuilt from
    it), the CasADi version (the code generator), the code generator's options,
    the call shim, the block's native code and the compiler flags. A hash of
    these instead of the generated C itself: a cache hit needs no code
    generation (3x cheaper).
    """
    return content_key([function.serialize(), ca.__version__, repr(sorted(_CODEGEN_OPTIONS.items())), _CALL_SHIM,
                        native_code, *compile_flags(extra_flags=_FLAGS), _STATIC_DATA.pattern,
                        "compiled-function-v6"])


def thread_local_statics(source: str) -> str:
    """``source`` (generated C) with every file-scope variable thread-local (C11 ``_Thread_local``).

    A generated function with an embedded solver (the force distribution's SQP
    method) keeps the solver's memory in a static pool that every call checks
    out and releases without a lock. Two loops in one process (the threads of a
    local sweep's workers) would then share it, and a call that finds the pool
    taken fails. Thread-local, each thread has its pool: the calls of one thread
    never overlap.
    """
    return _STATIC_DATA.sub(r"static _Thread_local \1", source)


class _Context(ctypes.Structure):
    _fields_ = [("arg", ctypes.c_void_p), ("res", ctypes.c_void_p), ("iw", ctypes.c_void_p), ("w", ctypes.c_void_p)]

    def __init__(self, arg: ctypes.Array, res: ctypes.Array, iw: ctypes.Array, w: ctypes.Array) -> None:
        super().__init__(*(ctypes.cast(a, ctypes.c_void_p) for a in (arg, res, iw, w)))
_log = logging.getLogger("tentacle_cosim.build")  # status lines (see cosim.progress)


class CompiledFunction:
    """A CasADi Function compiled to a shared library and called via ctypes.

    Parameters
    ----------
    function : casadi.Function
        The function to generate. Inputs and outputs are treated as dense
        column-major arrays of their declared shapes.
    native_code : str, optional
        C appended to the generated file, ``NAME`` standing for the function's
        name: a block's native step around the call (``NAME_call(const
        NAME_context*)``), found with :meth:`symbol`.
    """

    def __init__(self, function: ca.Function, native_code: str = "") -> None:
        if not isinstance(function, ca.Function):
            raise TypeError(f"expected a casadi.Function, got {type(function).__name__}")
        self.function = function
        self.name = function.name()
        lib_path = cache_root() / "functions" / f"{self.name}-{function_key(function, native_code)}.so"
        if not entry_valid(lib_path):  # absent, or corrupt (reported and removed): build it
            with tempfile.TemporaryDirectory() as tmp:
                cg = ca.CodeGenerator(f"{self.name}.c", _CODEGEN_OPTIONS)
                cg.add(function)
                source = Path(tmp) / f"{self.name}.c"
                cg.generate(str(Path(tmp)) + "/")
                source.write_text(thread_local_statics(source.read_text())
                                  + (_CALL_SHIM + native_code).replace("NAME", self.name))
                _log.info("%s: generated C with CasADi", self.name)
                compile_shared([source], lib_path, extra_flags=_FLAGS)
        self._lib = ctypes.CDLL(str(lib_path))
        self._fn = getattr(self._lib, self.name)
        self._fn.restype = ctypes.c_int
        n_in, n_out = function.n_in(), function.n_out()
        self._inputs = [np.zeros(function.size_in(i), order="F") for i in range(n_in)]
        self._outputs = [np.zeros(function.size_out(i), order="F") for i in range(n_out)]
        self._in_sparse = [function.sparsity_in(i) for i in range(n_in)]
        self._out_sparse = [function.sparsity_out(i) for i in range(n_out)]
        if not all(s.is_dense() for s in self._in_sparse + self._out_sparse):
            raise ValueError(f"{self.name}: expected dense inputs and outputs")
        self._arg = (_DOUBLE_P * max(function.sz_arg(), 1))()
        self._res = (_DOUBLE_P * max(function.sz_res(), 1))()
        for i, a in enumerate(self._inputs):
            self._arg[i] = a.ctypes.data_as(_DOUBLE_P)
        for i, r in enumerate(self._outputs):
            self._res[i] = r.ctypes.data_as(_DOUBLE_P)
        self._iw = (ctypes.c_longlong * max(function.sz_iw(), 1))()
        self._w = (ctypes.c_double * max(function.sz_w(), 1))()
        self._fn.argtypes = [
            ctypes.POINTER(_DOUBLE_P),
            ctypes.POINTER(_DOUBLE_P),
            ctypes.POINTER(ctypes.c_longlong),
            ctypes.POINTER(ctypes.c_double),
            ctypes.c_int,
        ]
        # The hot path: a pointer of its own without argtypes, the arguments bound once. Every argument is
        # already a C value of the declared type, so ctypes converts nothing per call (0.7 us less, measured).
        # One pointer argument (the shim's context of the four work arrays) costs ctypes less than five:
        # 0.15 instead of 0.32 us per call (measured).
        self._context = _Context(self._arg, self._res, self._iw, self._w)
        raw = self._lib[f"{self.name}_call"]
        raw.restype = ctypes.c_int
        self._invoke = functools.partial(raw, ctypes.byref(self._context))

    def symbol(self, suffix: str) -> int:
        """Address of the library's function ``NAME_<suffix>`` (``step``: the call as a native step)."""
        return ctypes.cast(self._lib[f"{self.name}_{suffix}"], ctypes.c_void_p).value

    @property
    def context_address(self) -> int:
        """Address of the ``NAME_context`` that ``NAME_call`` and ``NAME_step`` take (alive with this object)."""
        return ctypes.addressof(self._context)

    @property
    def input_buffers(self) -> list[np.ndarray]:
        """The preallocated input arrays; fill them and call :meth:`call` for no copies."""
        return self._inputs

    @property
    def output_buffers(self) -> list[np.ndarray]:
        return self._outputs

    def call(self) -> None:
        """Evaluate on the current contents of :attr:`input_buffers`."""
        status = self._invoke()
        if status != 0:
            self.raise_status(status)

    def raise_status(self, status: int) -> NoReturn:
        """Raise the error of a call that returned ``status`` (non-zero)."""
        raise RuntimeError(f"{self.name}: generated code returned status {status}")

    def __call__(self, *args: object) -> tuple[np.ndarray, ...]:
        if len(args) != len(self._inputs):
            raise TypeError(f"{self.name}: expected {len(self._inputs)} arguments, got {len(args)}")
        for buf, value in zip(self._inputs, args, strict=True):
            arr = np.asarray(value, dtype=float)
            if arr.size != buf.size:
                raise ValueError(
                    f"{self.name}: expected an argument of shape {buf.shape}, got {arr.shape}"
                )
            buf[...] = arr.reshape(buf.shape, order="F")
        self.call()
        return tuple(self._outputs)


def compile_function(function: ca.Function, native_code: str = "") -> CompiledFunction:
    """Generate, compile (cached) and load ``function``; see :class:`CompiledFunction`."""
    return CompiledFunction(function, native_code)

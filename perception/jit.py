"""Compiled kernels (numba): one decorator for the whole package.

`kernel(*arg_types)` compiles the function for exactly those argument types when its module is imported
(or loads it from numba's cache in __pycache__: ~1 s for all of them; ~20 s to compile them on a fresh
clone), never later: a kernel called with other array or scalar kinds raises TypeError instead of compiling. Compiling at a random moment of a job would be unsafe:
an exception raised by a signal handler while numba's compiler is inside one of its callbacks is dropped by
Python and leaves the compiler broken (observed with SIGTERM during `precrash record`). So SIGINT and SIGTERM
are held back while a kernel compiles and delivered once it is done, and Python code that calls kernels
does so inside `compiled_calls()`, which signal handlers respect (`precrash_cli.main`).
"""

from __future__ import annotations

import ctypes
import importlib
import importlib.util
import signal
import threading
from collections.abc import Callable

import numba
import numba.core.boxing  # (numba's unboxers registered, to replace one below)
import numba.core.pythonapi
import numba.extending
import numpy as np
from numba import types
from numba.core import cgutils
from numba.core.datamodel import default_manager

#: numba's type of `np.random.Generator` (kernels draw from the caller's generator, as numpy would)
GENERATOR = numba.typeof(np.random.default_rng(0))
F8, I8 = types.float64, types.int64
F8_1D = types.float64[:]
I8_1D, I8_2D, I4_1D, I1_1D = types.int64[:], types.int64[:, :], types.int32[:], types.int8[:]
#: C-contiguous (scratch buffers the kernels reshape or view)
F8_1D_C, F8_2D_C, U1_1D_C, I4_1D_C = types.float64[::1], types.float64[:, ::1], types.uint8[::1], types.int32[::1]
I1_1D_C = types.int8[::1]
F4_1D_C, F4_2D_C, F4_3D_C, F4_2D = types.float32[::1], types.float32[:, ::1], types.float32[:, :, ::1], types.float32[:, :]
#: read-only (a PointCloud's fields; kernels also take writable arrays for them)
F8_1D_RO, I4_1D_RO = (types.Array(types.float64, 1, "A", readonly=True),
                      types.Array(types.int32, 1, "A", readonly=True))


_POINTERS: dict[int, tuple[object, tuple[int, ...]]] = {}


def _bit_generator_pointers(bit_generator) -> tuple[int, ...]:
    """(state address, state, next_uint64, next_uint32, next_double, bit_generator) of a BitGenerator's ctypes
    interface as ints, kept per object (the object with them, so that its id is not reused meanwhile): numba's
    own unboxing casts the three function pointers on every call (~6 us of a kernel call with a generator)."""
    hit = _POINTERS.get(id(bit_generator))
    if hit is not None and hit[0] is bit_generator:
        return hit[1]
    iface = bit_generator.ctypes
    pointers = (iface.state_address, iface.state.value,
                *(ctypes.cast(f, ctypes.c_void_p).value for f in (iface.next_uint64, iface.next_uint32,
                                                                   iface.next_double)),
                iface.bit_generator.value)
    if len(_POINTERS) >= 256:
        _POINTERS.clear()
    _POINTERS[id(bit_generator)] = (bit_generator, pointers)
    return pointers


_POINTER_FIELDS = ("state_address", "state", "fnptr_next_uint64", "fnptr_next_uint32", "fnptr_next_double",
                   "bit_generator")


def _unbox_bit_generator(typ, obj, c):
    """numba's BitGenerator unboxing (the fields of its struct model) from `_bit_generator_pointers`."""
    struct = cgutils.create_struct_proxy(typ)(c.context, c.builder)
    struct.parent = obj
    fn = c.pyapi.unserialize(c.pyapi.serialize_object(_bit_generator_pointers))
    pointers = c.pyapi.call_function_objargs(fn, [obj])
    c.pyapi.decref(fn)
    failed = cgutils.is_null(c.builder, pointers)
    with c.builder.if_then(c.builder.not_(failed)):
        for k, name in enumerate(_POINTER_FIELDS):
            setattr(struct, name, c.unbox(types.uintp, c.pyapi.tuple_getitem(pointers, k)).value)
        c.pyapi.decref(pointers)
    return numba.extending.NativeValue(struct._getvalue(), is_error=failed)


_MODEL_MODULE = "numba.np.random.generator_core"


def _install_bit_generator_unboxer() -> bool:
    """Put `_unbox_bit_generator` in place of numba's BitGenerator unboxer where this numba has the private
    registry and struct layout it was written for (numba 0.68's); another numba keeps its own unboxer:
    the same draws, ~5 us slower per kernel call with a generator. True when installed."""
    registry = getattr(getattr(numba.core.pythonapi, "_unboxers", None), "functions", None)
    key = types.NumPyRandomBitGeneratorType
    if not isinstance(registry, dict) or key not in registry or importlib.util.find_spec(_MODEL_MODULE) is None:
        return False
    importlib.import_module(_MODEL_MODULE)  # registers the BitGenerator's data model
    model = default_manager.lookup(key("bit_generator"))
    if tuple(getattr(model, "_fields", ())) != ("parent",) + _POINTER_FIELDS:
        return False
    registry[key] = _unbox_bit_generator  # (replacing numba's: the registration API refuses a second one)
    return True


BIT_GENERATOR_UNBOXER_INSTALLED = _install_bit_generator_unboxer()


def list_of(*element_types) -> types.Type:
    """The type of a list (made inside a kernel) of tuples of `element_types`."""
    return types.List(types.Tuple(element_types))


_HELD = {signal.SIGINT, signal.SIGTERM}


def kernel(*arg_types, vectorised: bool = False) -> Callable:
    """numba.njit for `arg_types` (numba types), no-GIL, cached on disk, compiled now, with SIGINT and SIGTERM
    held back meanwhile (in the main thread, where Python runs signal handlers: their handlers are swapped
    for one that only records the signal, re-raised once the kernel is compiled).

    A kernel may call others; in an inner loop, a call that passes arrays costs their reference counting,
    more than a small function's work (measured: twice the time of the cell-table loop, with numba's
    inline="always" as well): inner loops call kernels of scalars only, or `helper` functions.

    vectorised=True: numpy's error model (a division by zero gives inf or nan instead of raising). numba's
    default checks every division for zero, and that branch keeps LLVM from vectorising a loop; loops meant to
    vectorise also avoid libm calls (no vector libm here: `radar.kernels` has polynomial ones)."""
    options = dict(cache=True, nogil=True)
    if vectorised:
        options["error_model"] = "numpy"

    def compile_now(fn: Callable) -> Callable:
        if threading.current_thread() is not threading.main_thread():
            return _typed_generators(numba.njit(tuple(arg_types), **options)(fn))
        caught: list[int] = []
        previous = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in _HELD}
        try:
            return _typed_generators(numba.njit(tuple(arg_types), **options)(fn))
        finally:
            for s, handler in previous.items():
                signal.signal(s, signal.SIG_DFL if handler is None else handler)
            for s in dict.fromkeys(caught):
                signal.raise_signal(s)

    return compile_now


def _typed_generators(dispatcher):
    """The dispatcher, typing a `np.random.Generator` argument as GENERATOR at once: numba's native typeof
    does not know the class and falls back to the generic Python `typeof` on every call (~3 us of a
    kernel call's ~7 us with a generator; most of the rest was unboxing its ctypes interface, now
    `_unbox_bit_generator`'s)."""
    generic = dispatcher.typeof_pyval

    def typeof_pyval(val):
        return GENERATOR if type(val) is np.random.Generator else generic(val)

    dispatcher.typeof_pyval = typeof_pyval
    return dispatcher


def helper(fn: Callable | None = None, *, inline_ir: bool = False) -> Callable:
    """A small function that kernels call in their inner loops: compiled into each caller (numba's
    register_jitable), so that the call is inlined; a kernel of its own (a separate compiled library) costs a
    call per use (measured: the signal chain's spreading 1.3x slower). Not callable from Python.

    inline_ir=True (`helper(inline_ir=True)`): numba inlines the function into its callers' IR itself, before
    LLVM sees them. LLVM's own inliner declines larger functions (`radar.kernels.philox4x32`), and a call left in a
    loop keeps the loop from vectorising. Such a helper is an njit dispatcher: called from Python (the tests do,
    to check it alone), it compiles then, which the package's own code never does."""
    if fn is None:
        return lambda f: helper(f, inline_ir=inline_ir)
    if inline_ir:
        return numba.njit(inline="always")(fn)
    return numba.extending.register_jitable(fn)


class _Calls:
    """Depth of `compiled_calls()` blocks in the main thread (the only thread that runs signal handlers), and
    the signals deferred until the outermost block ends."""

    def __init__(self) -> None:
        self.depth = 0
        self.main = threading.main_thread().ident
        self.deferred: list[int] = []

    def __enter__(self) -> None:
        if threading.get_ident() == self.main:
            self.depth += 1

    def reset(self) -> None:
        self.depth, self.deferred = 0, []

    def __exit__(self, *exc: object) -> None:
        if threading.get_ident() == self.main:
            self.depth -= 1
            if self.depth == 0 and self.deferred:
                pending, self.deferred = self.deferred, []
                for signum in pending:  # handled at the next bytecode, outside the block
                    signal.raise_signal(signum)


_CALLS = _Calls()


def compiled_calls() -> _Calls:
    """Context manager around calls of kernels from Python. A signal handler must not raise inside a kernel
    call (numba's dispatcher does not expect an exception set while it unboxes or boxes: observed as
    SystemError and as a crash): a handler that finds `in_compiled_calls()` calls `defer_signal`, and the
    signal is raised again when the outermost block ends."""
    return _CALLS


def in_compiled_calls() -> bool:
    """True while the main thread is inside a `compiled_calls()` block."""
    return _CALLS.depth > 0


def reset_compiled_calls() -> None:
    """Forget any block left open: a signal handler's exception raised between a block's enter and exit
    bookkeeping (Python's default SIGINT handler may) would leave it counted as open for good."""
    _CALLS.reset()


def defer_signal(signum: int) -> None:
    """Raise `signum` again when the main thread's outermost `compiled_calls()` block ends (once per signal)."""
    if signum not in _CALLS.deferred:
        _CALLS.deferred.append(signum)

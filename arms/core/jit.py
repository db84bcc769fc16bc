"""How the laws are compiled: one decorator, one cache, and two pointer helpers.

Every law of the paper is written once, as a plain Python function over scalars and small
arrays, and decorated with :func:`law`.  numba compiles it (``cache=True``); with
``NUMBA_DISABLE_JIT=1`` the same function runs as ordinary Python, which is how the tests check
the compiled source as plain Python too (``tests/test_plain_python.py``).

The compiled code is cached on disk.  numba checks only the source file of each function, not
the files of the functions it calls (nor those of the layouts whose constants it reads), so a
change in ``controllers/hysteresis.py`` would leave a stale cached loop behind.  The cache
therefore lives in a folder named by a hash of every source file of the project's compiled code
and layouts: any edit gives a fresh cache (``$XDG_CACHE_HOME/arms-testbed/numba/<hash>``, or under
``NUMBA_CACHE_DIR`` if the user set it), shared by every process a command starts.

:func:`compiled` is the one place that turns an entry point into what compiled code receives.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
from pathlib import Path

import numpy as np

_ROOT = Path(__file__).resolve().parents[2]
_SOURCES = (_ROOT / "arms", _ROOT / "controllers")
# compiled code, or a layout compiled code reads (a declaration names its columns: ``columns("Lead", ...)``;
# Rerun's ``rr.Scalars.columns(...)`` in the recording is not one)
_MARKERS = (b"@law", b"@entry", b"Layout(", b'columns("')


def hashed_sources() -> list[Path]:
    """The project source files whose text keys numba's cache: those with compiled code or a layout."""
    out = []
    for folder in _SOURCES:
        for path in sorted(folder.rglob("*.py")):
            text = path.read_bytes()
            if any(m in text for m in _MARKERS) or path.name in ("jit.py", "layout.py"):
                out.append(path)
    return out


def _source_hash() -> str:
    """Hash of every project source file with compiled code or a layout of its arrays."""
    h = hashlib.sha1()
    for path in hashed_sources():
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


_ROOT_VAR = "ARMS_NUMBA_CACHE_ROOT"  # the cache root, as this module chose it, for the processes it starts


def _cache_root() -> Path:
    user = os.environ.get("NUMBA_CACHE_DIR")
    inherited = os.environ.get(_ROOT_VAR)
    # a child of a process that chose already (its NUMBA_CACHE_DIR still the folder chosen): the same root
    if inherited and user and Path(user).parent == Path(inherited):
        return Path(inherited)
    if user:
        return Path(user) / "arms-testbed"
    base = os.environ.get("XDG_CACHE_HOME") or (Path.home() / ".cache")
    return Path(base) / "arms-testbed" / "numba"


def _set_cache_dir() -> Path:
    root = _cache_root()
    path = root / _source_hash()
    try:
        path.mkdir(parents=True, exist_ok=True)
        for old in root.iterdir():  # keep the cache of this source and a few recent others
            if old.is_dir() and old != path and old.stat().st_mtime < path.stat().st_mtime - 7 * 86400:
                shutil.rmtree(old, ignore_errors=True)
    except OSError:  # read-only home: numba then compiles without caching
        return path
    # numba reads NUMBA_CACHE_DIR; the processes this one starts (sweep workers, deployed agents, output
    # processes) inherit both variables and so share this cache, rather than taking the resolved folder
    # for a user's NUMBA_CACHE_DIR and nesting a cache of their own inside it
    os.environ["NUMBA_CACHE_DIR"] = str(path)
    os.environ[_ROOT_VAR] = str(root)
    return path


CACHE_DIR = _set_cache_dir()

import numba  # noqa: E402  (after the cache folder is chosen)
from numba import types  # noqa: E402
from numba.core import cgutils  # noqa: E402
from numba.extending import intrinsic, overload  # noqa: E402

numba.config.CACHE_DIR = str(CACHE_DIR)
JIT_DISABLED = bool(numba.config.DISABLE_JIT)

__all__ = [
    "law",
    "entry",
    "compiled",
    "unowned",
    "shaped",
    "JIT_DISABLED",
    "CACHE_DIR",
    "f8_array",
    "i4_array",
    "voidptr",
    "function_at",
    "address_of",
]


def _cacheable(fn) -> bool:
    """numba caches functions defined in a source file (not those of exec'd or interactive code)."""
    path = fn.__code__.co_filename
    return path.endswith(".py") and os.path.isfile(path)


def law(fn=None, **kw):
    """Compile ``fn`` with numba (cached, numpy error model: 1/0 gives inf, not an exception).

    Under ``NUMBA_DISABLE_JIT=1`` the function stays plain Python.
    """

    def wrap(f):
        opts = {"cache": _cacheable(f), "error_model": "numpy"}
        opts.update(kw)
        return numba.njit(**opts)(f)

    return wrap if fn is None else wrap(fn)


def entry(signature):
    """Compile ``fn`` as a C-callable entry point of fixed ``signature`` (a numba ``cfunc``).

    Plants, controllers and network models hand their step functions to the compiled loop this
    way: the loop is compiled once against the signature and calls any of them through a
    function pointer (:mod:`arms.core.abi`).  Under ``NUMBA_DISABLE_JIT=1`` the function stays
    plain Python; :func:`compiled` gives what the loop receives in either case.
    """

    def wrap(fn):
        return fn if JIT_DISABLED else Entry(fn, signature)

    return wrap


class Entry:
    """A function compiled as a ``cfunc`` of fixed signature on first use (not at import).

    ``entry.compiled`` is what the compiled loop receives; calling the object runs the Python
    function (as the loop does under ``NUMBA_DISABLE_JIT=1``).
    """

    def __init__(self, fn, signature):
        self.py_func, self.signature = fn, signature
        self.__name__, self.__doc__, self.__module__ = fn.__name__, fn.__doc__, fn.__module__
        self._compiled = None

    @property
    def compiled(self):
        if self._compiled is None:
            self._compiled = numba.cfunc(self.signature, cache=_cacheable(self.py_func), error_model="numpy")(
                self.py_func
            )
        return self._compiled

    def __call__(self, *args):
        return self.py_func(*args)


def compiled(fn):
    """What compiled code receives for the entry point ``fn``: its ``cfunc`` (compiled on first
    use), or, under ``NUMBA_DISABLE_JIT=1``, the plain function itself.

    ``fn`` is an :func:`entry` (or a plain function, which is returned as it is: a plug-in written
    without :func:`entry` runs only with the JIT off).
    """
    return fn.compiled if isinstance(fn, Entry) else fn


# -- arrays without reference counting, for the inner loops ----------------------------------------
def unowned(a):
    """``a`` as a view that takes no part in numba's reference counting (plain Python: ``a``);
    for a tuple (or named tuple), the same tuple with every array in it so.

    Compiled code counts references to an array's memory with an atomic increment and decrement
    for every view, slice and call that passes it; in the per-sample loops these atomics cost
    more than the arithmetic.  A view whose memory record is null skips them.  The caller must
    keep ``a`` alive while the view is in use, which holds for the arguments of an entry point
    during the call (the loop owns the arrays).  Never return such a view or store it.
    """
    return a


def _unowned_value(context, builder, ty, val):
    """``val`` of type ``ty`` as a new reference whose arrays (also inside tuples) have no memory record."""
    if isinstance(ty, types.Array):
        view = cgutils.create_struct_proxy(ty)(context, builder, value=val)
        view.meminfo = cgutils.get_null_value(view.meminfo.type)
        view.parent = cgutils.get_null_value(view.parent.type)
        return view._getvalue()
    if isinstance(ty, types.BaseTuple):
        out = val
        for k, item in enumerate(ty.types):
            out = builder.insert_value(out, _unowned_value(context, builder, item, builder.extract_value(val, k)), k)
        return out
    context.nrt.incref(builder, ty, val)
    return val


@intrinsic
def _unowned(typingctx, obj):
    def codegen(context, builder, signature, args):
        return _unowned_value(context, builder, signature.args[0], args[0])

    return obj(obj), codegen


@overload(unowned)
def _unowned_overload(a):
    return lambda a: _unowned(a)


# -- raw memory, for engines whose state lives in C structs (MuJoCo's mjData) --------------------
@intrinsic
def voidptr(typingctx, addr):
    """An integer address as ``void*``."""
    sig = types.voidptr(types.int64)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], cgutils.voidptr_t)

    return sig, codegen


def _pointer_cast(item):
    """An intrinsic that reinterprets an integer address as a pointer to ``item`` values."""

    @intrinsic
    def cast(typingctx, addr):
        sig = types.CPointer(item)(types.int64)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(types.CPointer(item)))

        return sig, codegen

    return cast


_f8ptr = _pointer_cast(types.float64)
_i4ptr = _pointer_cast(types.int32)


def shaped(a, shape):
    """The contiguous float64 array ``a`` seen with ``shape`` (no copy; plain Python: ``a.reshape``).

    Compiled, it is a view without reference counting (see :func:`unowned`, same contract) and
    without the checks of ``reshape``, which calls into a C helper: the caller gives a shape whose
    size is ``a.size``.
    """
    return a.reshape(shape)


@overload(shaped, inline="always")
def _shaped_overload(a, shape):
    if isinstance(a, types.Array) and a.dtype == types.float64:
        return lambda a, shape: numba.carray(_f8ptr(a.ctypes.data), shape)
    return None


@numba.njit(cache=True, inline="always")
def f8_array(addr, n):
    """The n float64 values at address ``addr`` as an array (no copy)."""
    return numba.carray(_f8ptr(addr), n)


@numba.njit(cache=True, inline="always")
def i4_array(addr, n):
    """The n int32 values at address ``addr`` as an array (no copy)."""
    return numba.carray(_i4ptr(addr), n)


if JIT_DISABLED:  # the same memory from plain Python, so an engine's entry points run without numba too

    def voidptr(addr):  # noqa: F811
        return int(addr)

    def _at(ctype, addr, n):
        return np.ctypeslib.as_array((ctype * int(n)).from_address(int(addr))) if n else np.zeros(0, ctype)

    def f8_array(addr, n):  # noqa: F811
        return _at(ctypes.c_double, addr, n)

    def i4_array(addr, n):  # noqa: F811
        return _at(ctypes.c_int32, addr, n)


# -- entry points by address, for laws called from Python one sample at a time ---------------------
def address_of(fn):
    """The C address of the compiled entry point ``fn`` (a ``cfunc``), for :func:`function_at`; under
    ``NUMBA_DISABLE_JIT=1``, the plain function itself.

    A law called from Python with a named tuple holding entry points as first-class functions pays
    for their unboxing at every call: numba unpickles each one's signature and asks Python for its
    address (about 15 µs per entry point, measured; a deployment's per-sample calls pay it every
    sample).  A tuple holding their addresses instead unboxes as integers.
    """
    return fn.address if hasattr(fn, "address") else fn


def function_at(signature):
    """A function of compiled code turning an address of :func:`address_of` into the entry point of
    ``signature`` at that address (a first-class function, called through its C wrapper as numba calls
    any ``cfunc``); given an entry point itself, or in plain Python, it returns it unchanged.

    The caller vouches that the address is that of a compiled entry point of ``signature``.
    """
    fntype = types.FunctionType(signature)

    @intrinsic
    def _at(typingctx, addr):
        def codegen(context, builder, sig, args):
            fn = cgutils.create_struct_proxy(fntype)(context, builder)
            fn.c_addr = builder.inttoptr(args[0], cgutils.voidptr_t)
            fn.py_addr = cgutils.get_null_value(cgutils.voidptr_t)  # no Python object behind it
            fn.jit_addr = cgutils.get_null_value(cgutils.voidptr_t)  # so it is called through c_addr
            return fn._getvalue()

        return fntype(types.int64), codegen

    def at(fn):
        return fn

    # not inline="always": inlined into the law's IR, it changed how numba compiled the rest of the law
    # (measured: the inverse after a controller's step called this way gave v off by up to 1e-13, and other
    # Newton branches, against the in-process loop)
    @overload(at)
    def _at_overload(fn):
        if isinstance(fn, types.Integer):
            return lambda fn: _at(fn)
        return lambda fn: fn

    return at

"""What every MuJoCo plant shares: the engine stepped from compiled code, and a base class.

A MuJoCo plant is one model holding every agent (each with one actuated joint: one input and
one output per agent, :mod:`arms.core.abi`).  Its compiled entry points ``measure`` and
``advance`` read and write ``mjData`` through the addresses of its arrays and call MuJoCo's C
function ``mj_step`` directly (numba links it from ``libmujoco``): the closed loop then steps the
engine without Python.  The same entry points are the plant's Python methods (through the
trampolines of :mod:`arms.core.abi`), and under ``NUMBA_DISABLE_JIT=1`` they run as plain Python:
:func:`arms.core.jit.f8_array` and the others read the same memory, and :func:`mj_step_c` calls
``mujoco.mj_step``.  One implementation, three ways to run it.

A plant subclasses :class:`EnginePlant`, declares a :class:`arms.core.layout.Packing` whose
header starts with :data:`ENGINE_HEADER` (the addresses, filled by :meth:`EnginePlant.addresses`),
and gives its ``measure`` and ``advance`` entries; ``docs/extending.md`` has a worked one.
"""

from __future__ import annotations

import ctypes
import glob
import os
import weakref
from contextlib import contextmanager

import llvmlite.binding as llvm
import mujoco
import numba
import numpy as np
from numba import types

from arms.core.abi import call_advance, call_measure, no_rhs
from arms.core.contracts import ENGINE, CompiledPlant
from arms.core.jit import JIT_DISABLED, compiled, i4_array, law
from arms.core.layout import Field

__all__ = ["EnginePlant", "ENGINE_HEADER", "WARNING_NAMES", "N_WARNINGS", "mj_step_c", "engine_warning", "no_clock"]

WARNING_NAMES = {
    int(getattr(mujoco.mjtWarning, n)): n[len("mjWARN_") :].lower()
    for n in dir(mujoco.mjtWarning)
    if n.startswith("mjWARN_")
}
N_WARNINGS = len(WARNING_NAMES)

# the header fields every MuJoCo plant's packing starts with: addresses in the engine's memory
ENGINE_HEADER = (
    Field("model", doc="address of mjModel"),
    Field("data", doc="address of mjData"),
    Field("qpos", doc="address of mjData.qpos"),
    Field("qvel", doc="address of mjData.qvel"),
    Field("ctrl", doc="address of mjData.ctrl"),
    Field("qfrc_applied", doc="address of mjData.qfrc_applied"),
    Field("actuator_force", doc="address of mjData.actuator_force"),
    Field("warning", doc="address of mjData.warning (mjWarningStat: lastinfo, number)"),
)

_LIVE: weakref.WeakValueDictionary = weakref.WeakValueDictionary()  # mjData address -> plant (plain Python)

if JIT_DISABLED:

    def mj_step_c(m, d):
        """``mj_step`` of the plant whose mjData is at address ``d`` (plain Python)."""
        plant = _LIVE[int(d)]
        mujoco.mj_step(plant.model, plant.data)

else:
    _LIB = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*")))
    if _LIB:
        llvm.load_library_permanently(_LIB[0])
    mj_step_c = types.ExternalFunction("mj_step", types.void(types.voidptr, types.voidptr))


@law(inline="always")
def engine_warning(addr):
    """1 + the first MuJoCo warning whose counter is not zero (``addr``: of mjData.warning), or 0."""
    warn = i4_array(addr, 2 * N_WARNINGS)
    for k in range(N_WARNINGS):
        if warn[2 * k + 1] != 0:  # mjWarningStat = {lastinfo, number}
            return k + 1
    return 0


# -- MuJoCo's profiling clock, off ----------------------------------------------------------------
def _zero_clock():
    """A clock for MuJoCo's profiling timers that always reads 0 (timers off, no clock reads)."""
    return 0.0


_NO_CLOCK: list = []


def no_clock():
    """``_zero_clock`` compiled as a C function pointer (once per process), or None without numba."""
    if JIT_DISABLED:
        return None  # a Python callback would cost more than the clock it replaces
    if not _NO_CLOCK:
        fn = numba.cfunc(types.float64(), cache=True)(_zero_clock)
        _NO_CLOCK.append((fn, ctypes.cast(fn.address, ctypes.CFUNCTYPE(ctypes.c_double))))
    return _NO_CLOCK[0][1]


class EnginePlant:
    """A plant of N agents in one MuJoCo model (the :class:`arms.core.contracts.Plant` methods).

    A subclass sets ``measure`` and ``advance`` (entry points), ``order``, and in its ``__init__``,
    after this one, ``self.PP``, ``self.IPP`` (its packing, header from :meth:`addresses`); it
    writes its own :meth:`reset` (qpos, qvel from the state in the paper's coordinates).
    """

    kind = "mujoco"
    order = 2
    measure = None
    advance = None
    warning_names = WARNING_NAMES  # the names of the warning codes ``advance`` returns (1 + index)

    def __init__(self, model: mujoco.MjModel, n_agents: int, *, timers: bool = False):
        self.model, self.data = model, mujoco.MjData(model)
        self.n_agents = int(n_agents)
        self.timers = bool(timers)
        self._warn = self.data.warning.number  # live view of the warning counters
        assert self._warn.strides == (8,) and self._warn.size == N_WARNINGS
        self._applied = np.zeros(self.n_agents)
        self.PS = np.zeros(1)
        self.t = 0.0
        _LIVE[self.data._address] = self

    def addresses(self) -> dict[str, int]:
        """The values of :data:`ENGINE_HEADER` for this plant's model and data."""
        m, d = self.model, self.data
        return {
            "model": m._address,
            "data": d._address,
            "qpos": d.qpos.ctypes.data,
            "qvel": d.qvel.ctypes.data,
            "ctrl": d.ctrl.ctypes.data,
            "qfrc_applied": d.qfrc_applied.ctypes.data,
            "actuator_force": d.actuator_force.ctypes.data,
            "warning": self._warn.ctypes.data - 4,  # the first mjWarningStat, {int lastinfo, int number}
        }

    @contextmanager
    def hold(self):
        """While the loop runs: MuJoCo's timers off unless ``timers`` (``mjcb_time`` is one callback
        per process; the previous one is restored after the run, also on failure)."""
        clock = None if self.timers else no_clock()
        if clock is None:
            yield
            return
        previous = mujoco.get_mjcb_time()
        mujoco.set_mjcb_time(clock)
        try:
            yield
        finally:
            mujoco.set_mjcb_time(previous)

    def compiled(self) -> CompiledPlant:
        """The form the compiled loop takes (the same entry points as the Python methods)."""
        return CompiledPlant(
            ENGINE,
            compiled(no_rhs),
            compiled(type(self).measure),
            compiled(type(self).advance),
            self.PP,
            self.IPP,
            self.PS,
            np.zeros((self.n_agents, self.order)),
            1,
            np.zeros((5, 1, 1)),
        )

    # -- Plant interface (Python), through the same entry points ------------------------------
    def step(self, u: np.ndarray, t: float, dt: float) -> None:
        u = np.ascontiguousarray(u, dtype=float)
        call_advance(compiled(type(self).advance), self.PP, self.IPP, self.PS, u, float(t), float(dt), self._applied)
        self.t = t + dt

    def state(self, out: np.ndarray | None = None) -> np.ndarray:
        """(N, n) state in the paper's coordinates; into ``out`` if given."""
        out = np.empty((self.n_agents, self.order)) if out is None else out
        call_measure(compiled(type(self).measure), self.PP, self.IPP, self.PS, float(self.t), out)
        return out

    def output(self) -> np.ndarray:
        return self.state()[:, 0].copy()

    def applied_input(self) -> np.ndarray:
        return self._applied.copy()

    def warnings(self) -> dict[str, int]:
        """Non-zero MuJoCo warning counters, and ``state_reset`` if the engine reset the state
        (its clock no longer matches the loop's: MuJoCo resets silently on a bad qacc)."""
        out = {}
        if self._warn.any():
            out = {WARNING_NAMES.get(i, str(i)): int(c) for i, c in enumerate(self._warn) if c}
        if abs(self.data.time - self.t) > 1e-9 * max(1.0, abs(self.t)):
            out["state_reset"] = 1
        return out

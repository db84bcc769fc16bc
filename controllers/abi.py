"""The contracts between the closed loop and what plugs into it: signatures and registries.

The compiled loop (:mod:`arms.loop`) is compiled once and calls every plant, controller and
network model through a function pointer of a fixed signature, in the manner of MuJoCo's
flat ``mjModel``/``mjData`` arrays: each plug-in packs its parameters into flat arrays
``P`` (float64) and ``IP`` (int64) and its state into ``S`` (float64), and exposes a few
entry points compiled with :func:`controllers._jit.entry` against the signatures below.
A new plant, controller or network model is then one module and one registry line; nothing
in the loop changes.

Controller (one sample of every agent; arrays over the agent axis, links over the padded
in-neighbour table of the graph, K slots per agent):

- ``broadcast(P, IP, S, meas, sent)``: the message ``sent[j, :]`` agent j sends at this sample;
- ``step(P, IP, S, t, meas, recv, age, w, b, lead, u_d, rec, init) -> code``: from the agent's
  own measurement ``meas[i, 0] = y_i`` (``meas[i, :]`` is the whole measured state x_i in the
  paper's coordinates, for controllers that are not output feedback; the paper's reads column 0
  only), the newest messages it has received on each of its links
  ``recv[i, k, :]`` (their ages ``age[i, k]`` [s]), the current link weights ``w[i, k]`` (a_ij,
  0 while a link is down), pinning weights ``b[i]`` and the leader's message ``lead[i, :] =
  (y0, ẏ0, age)``, compute ``u_d[i]``, update S in place and write the recorded signals of the
  sample into ``rec[i, :]``.  ``init = 1`` only initialises the state at t0.  Returns 0, or
  :func:`failure_code` of the first agent and state signal beyond its bound.

Network model: ``deliver(NP, INP, NS, k, t, sent, lead_sent, recv, age, w, b, lead, stats)``
writes what each receiver has at this sample; ``age``, ``w``, ``b`` and ``lead`` persist between
samples (they start as 0, the graph's a_ij, its b_i and the first messages), so a model writes
only what changes.  The slots of agent i beyond its neighbour count are padding: weight 0, and
their messages are the first ones (a model need not write them; a controller reads only the
slots in use).

Plant: an analytic plant gives ``rhs(PP, t, x, u, dx)`` and the loop integrates it (RK4); an
engine gives ``measure(PP, IPP, PS, t, x)`` and ``advance(PP, IPP, PS, u, t, dt, applied) ->
warning code``.
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any, Generic, TypeVar

from numba import types

from ._jit import law

__all__ = [
    "BROADCAST",
    "STEP",
    "DELIVER",
    "RHS",
    "MEASURE",
    "ADVANCE",
    "Registry",
    "RegistryError",
    "failure_code",
]

_f8, _i8 = types.float64, types.int64
_A1, _A2, _A3 = _f8[::1], _f8[:, ::1], _f8[:, :, ::1]
_I1 = _i8[::1]

BROADCAST = types.void(_A1, _I1, _A1, _A2, _A2)
STEP = _i8(_A1, _I1, _A1, _f8, _A2, _A3, _A2, _A2, _A1, _A2, _A1, _A2, _i8)
DELIVER = types.void(_A1, _I1, _A1, _i8, _f8, _A2, _A1, _A3, _A2, _A2, _A1, _A2, _A1)
RHS = types.void(_A1, _f8, _A2, _A1, _A2)
MEASURE = types.void(_A1, _I1, _A1, _f8, _A2)
ADVANCE = _i8(_A1, _I1, _A1, _A1, _f8, _f8, _A1)

SIGNAL_SLOTS = 64  # failure codes: (agent + 1)·64 + signal index


@law
def failure_code(agent, signal):
    """The code of a value of ``signal`` (an index < 64) of 0-based ``agent`` beyond its bound."""
    return (agent + 1) * SIGNAL_SLOTS + signal


def decode_failure(code: int) -> tuple[int, int]:
    """(0-based agent, signal index) of a failure code."""
    return code // SIGNAL_SLOTS - 1, code % SIGNAL_SLOTS


class RegistryError(ValueError):
    """An unknown or malformed registry name (the command line turns it into exit status 2)."""


T = TypeVar("T")


class Registry(Generic[T]):
    """Names -> plug-ins, like Gymnasium's ``register``/``make``.

    A name is looked up among the registered ones, then among the package entry points of
    ``group`` (``[project.entry-points."arms.controllers"]`` in a plug-in's pyproject), then as a
    dotted path ``package.module:attribute``.
    """

    def __init__(self, what: str, group: str):
        self.what, self.group = what, group
        self._items: dict[str, T] = {}
        self._factories: dict[str, Callable[[], T]] = {}
        self._builtin: list[str] = []

    def register(self, name: str, item: T | None = None, *, lazy: Callable[[], T] | None = None, builtin: bool = False):
        """Register ``item`` under ``name`` (or a zero-argument ``lazy`` factory); usable as a decorator.

        ``builtin`` marks the project's own entries (those the generated docs describe).
        """
        if item is None and lazy is None:
            return lambda obj: self.register(name, obj, builtin=builtin) or obj
        if builtin:
            self._builtin.append(name)
        if lazy is not None:
            self._factories[name] = lazy
        else:
            self._items[name] = item
        return item

    def names(self) -> list[str]:
        return sorted({*self._items, *self._factories})

    def builtin_names(self) -> list[str]:
        """The project's own entries, in the order they were registered."""
        return list(self._builtin)

    def get(self, name: str) -> T:
        if name in self._items:
            return self._items[name]
        if name in self._factories:
            self._items[name] = self._factories.pop(name)()
            return self._items[name]
        for ep in entry_points(group=self.group):
            if ep.name == name:
                self._items[name] = ep.load()
                return self._items[name]
        if ":" in name:
            mod, _, attr = name.partition(":")
            try:
                obj: Any = importlib.import_module(mod)
                for part in attr.split("."):
                    obj = getattr(obj, part)
            except (ImportError, AttributeError) as exc:
                raise RegistryError(f"{self.what} {name!r}: cannot import it ({exc})") from None
            self._items[name] = obj
            return obj
        close = difflib.get_close_matches(name, self.names(), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise RegistryError(
            f"unknown {self.what} {name!r}{hint}: registered are {', '.join(self.names())}, "
            "or give 'package.module:Name'"
        )


@law
def call_step(step, P, IP, S, t, meas, recv, age, w, b, lead, u_d, rec, init):
    """Call a controller's ``step`` once from Python (its compiled form, or plain Python)."""
    return step(P, IP, S, t, meas, recv, age, w, b, lead, u_d, rec, init)


@law
def call_deliver(deliver, NP, INP, NS, k, t, sent, lead_sent, recv, age, w, b, lead, stats):
    """Call a network model's ``deliver`` once from Python."""
    deliver(NP, INP, NS, k, t, sent, lead_sent, recv, age, w, b, lead, stats)


@law
def call_broadcast(broadcast, P, IP, S, meas, sent):
    """Call a controller's ``broadcast`` once from Python."""
    broadcast(P, IP, S, meas, sent)

"""The contracts between the closed loop and what plugs into it: the entry-point signatures.

The compiled loop (:mod:`arms.loop`) is compiled once and calls every plant, controller and
network model through a function pointer of a fixed signature, in the manner of MuJoCo's
flat ``mjModel``/``mjData`` arrays: each plug-in packs its parameters into flat arrays
``P`` (float64) and ``IP`` (int64) and its state into ``S`` (float64), declared by name with a
:class:`arms.core.layout.Packing`, and exposes a few entry points compiled with
:func:`arms.core.jit.entry` against the signatures below.  A new plant, controller or network
model is then one module and one registry line; nothing in the loop changes.

**One input and one output per agent.**  Every follower is a single-input system in the
output-feedback form (9) of the paper: the loop hands each agent one control ``u_d[i]``, takes it
through one Bouc–Wen element to one actuator input ``u[i]``, and each agent's measured output is
``y_i = x[i, 0]`` (the state ``x`` (N, n) in the paper's coordinates).  A plant with several
actuators per agent, or a controller with several outputs, does not fit this loop: the hysteresis,
the inverse, the metrics and the recording are all per (agent, one input).  The limit is kept
because every law of the paper is single-input; lifting it means an input axis through all of them.

Controller (one sample of every agent; arrays over the agent axis, links over the padded
in-neighbour table of the graph, K slots per agent):

- ``broadcast(P, IP, S, meas, sent)``: the message ``sent[j, :]`` agent j sends at this sample;
- ``step(P, IP, S, t, meas, recv, age, w, b, lead, u_d, rec, init) -> code``: from the agent's
  own measurement ``meas[i, 0] = y_i`` (``meas[i, :]`` is the whole measured state x_i in the
  paper's coordinates, for controllers that are not output feedback; the paper's reads column 0
  only), the newest messages it has received on each of its links
  ``recv[i, k, :]`` (their ages ``age[i, k]`` [s]), the current link weights ``w[i, k]`` (a_ij,
  0 while a link is down), pinning weights ``b[i]`` and the leader's message ``lead[i, :]``
  (entries :data:`LEAD`: y0, ẏ0, age), compute ``u_d[i]``, update S in place and write the
  recorded signals of the sample into ``rec[i, :]``.  ``init = 1`` only initialises the state at
  t0.  Returns 0, or :func:`failure_code` of the first agent and state signal beyond its bound.

Network model: ``deliver(NP, INP, NS, k, t, sent, lead_sent, recv, age, w, b, lead, stats)``
writes what each receiver has at this sample; ``age``, ``w``, ``b`` and ``lead`` persist between
samples (they start as 0, the graph's a_ij, its b_i and the first messages), so a model writes
only what changes.  The slots of agent i beyond its neighbour count are padding: weight 0, and
their messages are the first ones (a model need not write them; a controller reads only the
slots in use).

Plant: an analytic plant gives ``rhs(PP, IPP, t, x, u, dx)`` and the loop integrates it (RK4); an
engine gives ``measure(PP, IPP, PS, t, x)`` and ``advance(PP, IPP, PS, u, t, dt, applied) ->
warning code``.
"""

from __future__ import annotations

from numba import types

from .jit import entry, law
from .layout import columns

__all__ = [
    "BROADCAST",
    "STEP",
    "DELIVER",
    "RHS",
    "MEASURE",
    "ADVANCE",
    "LEAD",
    "failure_code",
    "decode_failure",
    "no_rhs",
    "no_measure",
    "no_advance",
]

_f8, _i8 = types.float64, types.int64
_A1, _A2, _A3 = _f8[::1], _f8[:, ::1], _f8[:, :, ::1]
_I1 = _i8[::1]

BROADCAST = types.void(_A1, _I1, _A1, _A2, _A2)
STEP = _i8(_A1, _I1, _A1, _f8, _A2, _A3, _A2, _A2, _A1, _A2, _A1, _A2, _i8)
DELIVER = types.void(_A1, _I1, _A1, _i8, _f8, _A2, _A1, _A3, _A2, _A2, _A1, _A2, _A1)
RHS = types.void(_A1, _I1, _f8, _A2, _A1, _A2)
MEASURE = types.void(_A1, _I1, _A1, _f8, _A2)
ADVANCE = _i8(_A1, _I1, _A1, _A1, _f8, _f8, _A1)

LEAD = columns("Lead", "y0", "y0dot", "age")  # the leader's message as each receiver has it: lead[i, LEAD.y0]
# (what the leader sends, ``lead_sent``, is its first two entries)

SIGNAL_SLOTS = 64  # failure codes: (agent + 1)·64 + signal index


@law
def failure_code(agent, signal):
    """The code of a value of ``signal`` (an index < 64) of 0-based ``agent`` beyond its bound."""
    return (agent + 1) * SIGNAL_SLOTS + signal


def decode_failure(code: int) -> tuple[int, int]:
    """(0-based agent, signal index) of a failure code."""
    return code // SIGNAL_SLOTS - 1, code % SIGNAL_SLOTS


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


@law
def call_measure(measure, PP, IPP, PS, t, x):
    """Call an engine plant's ``measure`` once from Python."""
    measure(PP, IPP, PS, t, x)


@law
def call_advance(advance, PP, IPP, PS, u, t, dt, applied):
    """Call an engine plant's ``advance`` once from Python; returns its warning code."""
    return advance(PP, IPP, PS, u, t, dt, applied)


# the unused entry points of a CompiledPlant (an analytic plant has no measure and advance, an engine no rhs)
@entry(RHS)
def no_rhs(PP, IPP, t, x, u, dx):
    pass


@entry(MEASURE)
def no_measure(PP, IPP, PS, t, x):
    pass


@entry(ADVANCE)
def no_advance(PP, IPP, PS, u, t, dt, applied):
    return 0

"""The compiled sample of one agent in a process of its own, and the plant's side of a sample.

The agent runs the same entry points as the in-process loop (:mod:`arms.loop`): the controller's
``broadcast`` and ``step`` on an agent axis of length one (:meth:`arms.core.layout.Packing.agent`),
then the controller-side inverse (:func:`arms.loop.invert`); the plant process applies the
plant-side Bouc–Wen element (:func:`arms.loop.hysteresis`).  Steps 2–5 of :mod:`arms.loop`, split
where the messages go over the wire.

These laws are called from Python once per sample, so the entry points they receive (the
controller's ``broadcast`` and ``step``, the plant's ``rhs``, ``measure`` and ``advance``) come as
addresses (:func:`arms.core.jit.address_of`, :func:`addressed`): numba's unboxing of a first-class
function costs about 15 µs a call, more than the sample's arithmetic.  Given the entry points
themselves (or in plain Python), they run the same.
"""

from __future__ import annotations

from arms.core.abi import ADVANCE, BROADCAST, LEAD, MEASURE, RHS, STEP
from arms.core.contracts import ANALYTIC
from arms.core.jit import address_of, function_at, law
from arms.core.layout import columns
from arms.loop import hysteresis, invert
from arms.plants.analytic import rk4

__all__ = [
    "ACT",
    "ACT_HEAD",
    "ME",
    "addressed",
    "agent_broadcast",
    "agent_control",
    "plant_apply",
    "plant_measure",
    "plant_step",
]

ME = columns("AgentRow", "row")  # the agent's one row of its arrays (an agent axis of length one)
# an act message's head (then the controller's recorded signals):
ACT = columns("ActMessage", "u_d", "v", "code_controller", "code_inverse", "heard")
ACT_HEAD = len(ACT)  # an act message's head; the recorded signals follow

_broadcast, _step = function_at(BROADCAST), function_at(STEP)
_rhs, _measure, _advance = function_at(RHS), function_at(MEASURE), function_at(ADVANCE)


_SIGNATURES = {"broadcast": BROADCAST, "step": STEP, "rhs": RHS, "measure": MEASURE, "advance": ADVANCE}
_ALIVE: dict = {}  # every entry point handed out by address, by its address: kept for the process's life


def addressed(tup):
    """The named tuple ``tup`` (a :class:`arms.loop.Controller` or a compiled plant) with its entry points
    as their addresses (:func:`arms.core.jit.address_of`), for these laws.  An entry point compiled with
    another signature than its field's (:mod:`arms.core.abi`) is refused, as numba's typing would."""
    out = {}
    for f in tup._fields:
        if f not in _SIGNATURES:
            continue
        fn = getattr(tup, f)
        sig = getattr(fn, "_sig", None)  # a cfunc's signature (plain Python: none)
        if sig is not None and sig != _SIGNATURES[f]:
            raise TypeError(f"{f}: an entry point of signature {sig}, not {_SIGNATURES[f]}")
        out[f] = address_of(fn)
        _ALIVE[out[f] if isinstance(out[f], int) else id(fn)] = fn
    return tup._replace(**out)


@law
def agent_broadcast(ctrl, values, n, pinned, meas, lead, sent):
    """Step 2, the agent's side: its measurement message in (x_i, n values, then the leader's (y0, ẏ0)
    for a pinned agent) and its message at this sample out, into ``sent``."""
    for c in range(n):
        meas[ME.row, c] = values[c]
    if pinned:
        lead[ME.row, LEAD.y0] = values[n]
        lead[ME.row, LEAD.y0dot] = values[n + 1]
    _broadcast(ctrl.broadcast)(ctrl.P, ctrl.IP, ctrl.S, meas, sent)


@law
def agent_control(ctrl, act, k, dt, held_k, cnt, meas, recv, age, w, b, lead, u_d, v, rec, heard, out):
    """Steps 3–4 of one agent at sample k: each held message's age from the sample it was sent in
    (``held_k``), the controller's step on what it has received, then v = H^I(u_d); the act message
    (:data:`ACT`, then the recorded signals) into ``out``.

    Returns the controller's failure code (0 when every value is within bounds; the inverse's is in
    ``out``).
    """
    for s in range(cnt):
        age[ME.row, s] = (k - held_k[s]) * dt
    code_c = _step(ctrl.step)(ctrl.P, ctrl.IP, ctrl.S, k * dt, meas, recv, age, w, b, lead, u_d, rec, 0)
    code_i = invert(act, u_d, v)
    out[ACT.u_d] = u_d[ME.row]
    out[ACT.v] = v[ME.row]
    out[ACT.code_controller] = code_c
    out[ACT.code_inverse] = code_i
    out[ACT.heard] = heard
    for c in range(rec.shape[1]):
        out[ACT_HEAD + c] = rec[ME.row, c]
    return code_c


@law
def plant_measure(plant, t, x, y, msg, noise, noisy, pinned, y0, y0dot):
    """Step 1: the plant's state at t in the paper's coordinates into ``x`` (as
    :func:`arms.loop.run_chunk`), y = x_{·,1}, and each arm's measurement message into ``msg``: x_i with
    the sensor noise on y_i, then the leader's (y0, ẏ0) to a pinned arm (``pinned[i] = 1``), zeros
    to the others."""
    if plant.mode == ANALYTIC:
        x[:, :] = plant.x
    else:
        _measure(plant.measure)(plant.PP, plant.IPP, plant.PS, t, x)
    n = x.shape[1]
    for i in range(x.shape[0]):
        y[i] = x[i, 0]
        for c in range(n):
            msg[i, c] = x[i, c]
        if noisy:
            msg[i, 0] += noise[i]
        msg[i, n + LEAD.y0] = pinned[i] * y0
        msg[i, n + LEAD.y0dot] = pinned[i] * y0dot


@law
def plant_step(plant, act, v, u, theta, alive, applied, t, dt):
    """Steps 5–6 for every arm: u = H(v) (3)–(5), the torque command (zero for an arm whose controller
    is gone, ``alive[i] = 0``), then the plant advanced to t + dt with u held (as
    :func:`arms.loop.run_chunk`).  Returns the engine's warning code (0: none)."""
    hysteresis(act, v, u, theta)
    for i in range(u.size):
        if alive[i] == 0.0:
            u[i] = 0.0
    if plant.mode == ANALYTIC:
        rk4(_rhs(plant.rhs), plant.PP, plant.IPP, t, plant.x, u, dt / plant.substeps, plant.substeps, plant.work)
        for i in range(u.size):
            applied[i] = u[i]
        return 0
    return _advance(plant.advance)(plant.PP, plant.IPP, plant.PS, u, t, dt, applied)


@law
def plant_apply(plant, act, held, held_k, k, alive, n_in, bmax_x, bmax_u, x, u_d, v, rec, u, theta, applied,
                misses, late, t, dt):  # fmt: skip
    """Sample k with each arm's newest control (``held``, sent at sample ``held_k``): its signals into
    their rows, the deadline misses counted (an arm alive whose control of sample k has not come) and
    the samples stepped without every neighbour's message, every value checked against its bound
    (as :func:`arms.loop.sample`), then :func:`plant_step` and u checked.

    Returns 0, -1 when a value is beyond its bound or a process reported a failure (the caller finds
    which, as ``arms run`` would), or the engine's warning code.
    """
    ok = True
    for i in range(held.shape[0]):
        if alive[i] > 0.0:
            if held_k[i] != k:
                misses[i] += 1
            elif held[i, ACT.heard] < n_in[i]:
                late[i] += 1
        u_d[i] = held[i, ACT.u_d]
        v[i] = held[i, ACT.v]
        for c in range(rec.shape[1]):
            rec[i, c] = held[i, ACT_HEAD + c]
        if not (abs(u_d[i]) <= bmax_u and abs(v[i]) <= bmax_u):
            ok = False
        if held[i, ACT.code_controller] != 0.0 or held[i, ACT.code_inverse] != 0.0:
            ok = False
        for c in range(x.shape[1]):
            if not abs(x[i, c]) <= bmax_x:
                ok = False
    if not ok:
        return -1
    warn = plant_step(plant, act, v, u, theta, alive, applied, t, dt)
    for i in range(u.size):
        if not abs(u[i]) <= bmax_u:
            return -1
    return warn

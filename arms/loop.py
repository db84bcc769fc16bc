"""The sampled-data closed loop, compiled: one sample, and one chunk of samples.

Per control sample t_k = k·dt, for all agents at once:

1. measure the state x (paper coordinates); y_i = x_{i,1}, plus sensor noise if set;
2. every agent broadcasts its message; the network model delivers what each receiver gets
   (with an ``[attack]``, false messages before the delivery and denial of service or false data
   on links after it; with ``controller.resilience``, the W-MSR filter then: :mod:`arms.attacks`);
3. the controller steps and gives u_d (:mod:`arms.core.abi`);
4. the controller-side inverse gives v = H^I(u_d) (6)–(7) (or (7) by Euler, or v = u_d/ρ1);
5. the plant-side Bouc–Wen element gives u = H(v) (3)–(5), the actuator torque;
6. the plant advances to t_{k+1} with u held: RK4 of an analytic right-hand side, or the
   engine's own step (MuJoCo's ``mj_step``, called from compiled code).

:func:`sample` is steps 2–5 and the checks, :func:`measured_sample` step 1 and them;
:func:`run_chunk` loops over samples with the plant inside, and a plant written in Python is
stepped between calls of :func:`sample_row` (the same sample) instead.  They are compiled once
for every plant, controller and network model: those arrive as function pointers with their
packed arrays (:class:`Controller`, :class:`Network`, :class:`arms.core.contracts.CompiledPlant`).
A value beyond its bound (or NaN) stops the chunk at that sample with a failure code; the caller
(:mod:`arms.simulate`) turns it into a :class:`arms.simulate.Failure`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from arms.core.abi import LEAD, failure_code
from arms.core.contracts import ANALYTIC
from arms.core.jit import law, unowned
from arms.core.layout import columns
from controllers.hysteresis import INV_EULER, INV_EXACT, INV_NONE, NEWTON_MAX_ITER, bouc_wen_sample, inverse_sample

from .attacks.laws import corrupt_broadcast, deny_or_corrupt_links, wmsr_filter, wmsr_restore
from .plants.analytic import rk4

__all__ = [
    "Controller",
    "Network",
    "Actuator",
    "Work",
    "Chunk",
    "initialise",
    "sample",
    "measured_sample",
    "sample_row",
    "run_chunk",
    "LOOP_SIGNALS",
    "BOUNDS",
    "FLAGS",
    "INV_EXACT",
    "INV_EULER",
    "INV_NONE",
]

# signal indices of the loop's own failure codes; a controller's state signals come after CTRL0
LOOP_SIGNALS = ("u_d", "v", "u", "x", "inverse")
SIG = columns("LoopSignal", *LOOP_SIGNALS)
CTRL0 = 8
BOUNDS = columns("Bounds", "max_abs_state", "max_abs_control", "max_abs_weight")  # Work.bounds, as in [bounds]
FLAGS = columns("Flags", "engine_warning")  # Work.flags: [engine_warning] an engine warning is pending


class Controller(NamedTuple):
    broadcast: Any
    step: Any
    P: np.ndarray
    IP: np.ndarray
    S: np.ndarray


class Network(NamedTuple):
    deliver: Any
    NP: np.ndarray
    INP: np.ndarray
    NS: np.ndarray


class Actuator(NamedTuple):
    """Controller-side inverse (mode, parameters hc) and plant-side Bouc–Wen element (hp);
    each state (θ, v); ud_prev for the Euler inverse."""

    mode: int
    hc: np.ndarray  # (N, 5) the controller's Bouc–Wen parameters per agent (columns controllers.hysteresis.BW)
    hp: np.ndarray  # (N, 5) the plant's
    inv_theta: np.ndarray
    inv_v: np.ndarray
    act_theta: np.ndarray
    act_v: np.ndarray
    ud_prev: np.ndarray


class Work(NamedTuple):
    """Per-sample work arrays and loop flags."""

    meas: np.ndarray  # (N, n) the measured state the controllers see (y_i = meas[i, 0], with sensor noise)
    sent: np.ndarray  # (N, m)
    recv: np.ndarray  # (N, K, m)
    age: np.ndarray  # (N, K)
    w: np.ndarray  # (N, K)
    b: np.ndarray  # (N,)
    lead: np.ndarray  # (N, 3) the leader's message at each receiver (columns arms.core.abi.LEAD)
    lead_sent: np.ndarray  # (2,) what the leader sends: (y0, ẏ0)
    applied: np.ndarray  # (N,)
    flags: np.ndarray  # int64 (FLAGS)
    bounds: np.ndarray  # (BOUNDS)
    att: Any  # the adversary's and the resilient filter's arrays (arms.attacks.laws.Attack)


class Chunk(NamedTuple):
    """The chunk buffers, time first (row j = sample k0 + j)."""

    time: np.ndarray  # (C,)
    y: np.ndarray  # (C, N) true outputs
    y0: np.ndarray  # (C,)
    y0dot: np.ndarray  # (C,)
    x: np.ndarray  # (C, N, n) plant state before the step
    u_d: np.ndarray  # (C, N)
    v: np.ndarray  # (C, N)
    u: np.ndarray  # (C, N) Bouc–Wen output, the torque command
    theta: np.ndarray  # (C, N) plant-side θ
    applied: np.ndarray  # (C, N) torque the plant applied (after its limits)
    rec: np.ndarray  # (C, N, R) the controller's recorded signals
    net: np.ndarray  # (C, S) the network model's statistics
    msg: np.ndarray  # (C, N, m) what each agent broadcast (after an attack's false data)


@law(inline="always")
def invert(a, u_d, v_out):
    """Step 4 for every agent, on the controller's side: v = H^I(u_d) (6)–(7) (or its variants).

    Returns 0, or the failure code of the first agent whose Newton iteration did not converge.
    """
    code = 0
    for i in range(u_d.size):
        th1, v, it = inverse_sample(a.mode, a.hc, i, a.inv_theta[i], a.inv_v[i], u_d[i], a.ud_prev[i])
        if it > NEWTON_MAX_ITER and code == 0:
            code = failure_code(i, SIG.inverse)
        a.inv_theta[i] = th1
        a.inv_v[i] = v
        a.ud_prev[i] = u_d[i]
        v_out[i] = v
    return code


@law(inline="always")
def hysteresis(a, v, u_out, th_out):
    """Step 5 for every agent, on the plant's side: the Bouc–Wen element u = H(v) (3)–(5)."""
    for i in range(v.size):
        th, u = bouc_wen_sample(a.hp, i, a.act_theta[i], a.act_v[i], v[i])
        a.act_theta[i] = th
        a.act_v[i] = v[i]
        u_out[i] = u
        th_out[i] = th


@law(inline="always")
def actuate(a, u_d, v_out, u_out, th_out):
    """Steps 4–5 for every agent: the inverse (:func:`invert`), then the plant-side Bouc–Wen element
    (:func:`hysteresis`).  Returns :func:`invert`'s code."""
    code = invert(a, u_d, v_out)
    hysteresis(a, v_out, u_out, th_out)
    return code


@law(inline="always")
def sample(ctrl, net, act, work, ch, j, k, t):
    """One sample (steps 2–5) on the measured work.meas; writes row j of the chunk.

    Returns 0 or the failure code of the first agent with a value beyond its bound; signals
    are checked agent by agent in the order u_d, v, u, the controller's state, x.
    """
    ctrl.broadcast(ctrl.P, ctrl.IP, ctrl.S, work.meas, work.sent)
    corrupt_broadcast(work.att, work.sent, k, t)  # attacking followers' false messages (off: returns at once)
    ch.msg[j, :, :] = work.sent
    work.lead_sent[LEAD.y0] = ch.y0[j]
    work.lead_sent[LEAD.y0dot] = ch.y0dot[j]
    net.deliver(
        net.NP,
        net.INP,
        net.NS,
        k,
        t,
        work.sent,
        work.lead_sent,
        work.recv,
        work.age,
        work.w,
        work.b,
        work.lead,
        ch.net[j],
    )
    deny_or_corrupt_links(work.att, work.recv, work.age, work.lead, k, t)  # DoS, false data on links
    wmsr_filter(work.att, work.sent, work.recv, work.w)  # controller.resilience = "wmsr"
    u_d = ch.u_d[j]
    code_c = ctrl.step(
        ctrl.P, ctrl.IP, ctrl.S, t, work.meas, work.recv, work.age, work.w, work.b, work.lead, u_d, ch.rec[j], 0
    )
    wmsr_restore(work.att, work.w)  # the links a filter by link dropped for this sample, back
    code_a = actuate(act, u_d, ch.v[j], ch.u[j], ch.theta[j])
    if code_c != 0:
        code_c += CTRL0  # the controller's signal indices follow the loop's
    # the first agent with a value beyond its bound: u_d, v, u, then the controller's, then x
    N = u_d.size
    ctrl_agent = code_c // 64 - 1 if code_c != 0 else N
    bmax_x, bmax_u = work.bounds[BOUNDS.max_abs_state], work.bounds[BOUNDS.max_abs_control]
    x = ch.x[j]
    for i in range(N):
        if i > ctrl_agent:
            break
        if not abs(u_d[i]) <= bmax_u:
            return failure_code(i, SIG.u_d)
        if not abs(ch.v[j, i]) <= bmax_u:
            return failure_code(i, SIG.v)
        if not abs(ch.u[j, i]) <= bmax_u:
            return failure_code(i, SIG.u)
        if code_a != 0 and code_a // 64 - 1 == i:
            return code_a
        if i == ctrl_agent:
            return code_c
        for c in range(x.shape[1]):
            if not abs(x[i, c]) <= bmax_x:
                return failure_code(i, SIG.x)
    return 0


@law
def initialise(ctrl, work, nbr_index, y0, y0dot, width):
    """The controller's state at t0 from the first messages, which reach every receiver."""
    ctrl.broadcast(ctrl.P, ctrl.IP, ctrl.S, work.meas, work.sent)
    N, K = nbr_index.shape
    for i in range(N):
        for s in range(K):
            for c in range(work.sent.shape[1]):
                work.recv[i, s, c] = work.sent[nbr_index[i, s], c]
            work.age[i, s] = 0.0
        work.lead[i, LEAD.y0] = y0
        work.lead[i, LEAD.y0dot] = y0dot
        work.lead[i, LEAD.age] = 0.0
    u_d = np.zeros(N)
    rec = np.zeros((N, max(width, 1)))
    ctrl.step(ctrl.P, ctrl.IP, ctrl.S, 0.0, work.meas, work.recv, work.age, work.w, work.b, work.lead, u_d, rec, 1)


@law(inline="always")
def measured_sample(ctrl, net, act, work, ch, j, k, dt, noise, noisy):
    """Sample k (row j of the chunk) from the plant state in ``ch.x[j]``: step 1, the measurement
    (y_i with sensor noise when ``noisy``), then steps 2–5 (:func:`sample`).  Returns its code."""
    t = k * dt
    x = ch.x[j]
    work.meas[:, :] = x
    for i in range(x.shape[0]):
        ch.y[j, i] = x[i, 0]
        if noisy:
            work.meas[i, 0] = x[i, 0] + noise[j, i]
    ch.time[j] = t
    return sample(ctrl, net, act, work, ch, j, k, t)


@law
def sample_row(ctrl, net, act, work, ch, j, k, dt, noise, noisy):
    """:func:`measured_sample` called from Python (the stepwise loop around a plant written in Python)."""
    return measured_sample(ctrl, net, act, work, ch, j, k, dt, noise, noisy)


@law(nogil=True)
def run_chunk(ctrl, net, act, plant, work, ch, k0, rows, dt, noise, noisy):
    """``rows`` samples from sample k0 with the plant in the loop.

    Returns (rows written, failure code, engine warning): the row of a failing sample is
    written, and the plant is not advanced past it.
    """
    # the caller holds every array for the call: no reference counting in the loop
    ctrl, net, act, plant, work, ch, noise = (
        unowned(ctrl),
        unowned(net),
        unowned(act),
        unowned(plant),
        unowned(work),
        unowned(ch),
        unowned(noise),
    )
    N = work.meas.shape[0]
    for j in range(rows):
        k = k0 + j
        t = k * dt
        if plant.mode == ANALYTIC:
            ch.x[j, :, :] = plant.x
        else:
            plant.measure(plant.PP, plant.IPP, plant.PS, t, ch.x[j])
        code = measured_sample(ctrl, net, act, work, ch, j, k, dt, noise, noisy)
        if code != 0:
            return j + 1, code, 0
        if work.flags[FLAGS.engine_warning] != 0:  # the engine warned on the previous step
            return j + 1, 0, work.flags[FLAGS.engine_warning]
        u = ch.u[j]
        if plant.mode == ANALYTIC:
            rk4(plant.rhs, plant.PP, plant.IPP, t, plant.x, u, dt / plant.substeps, plant.substeps, plant.work)
            for i in range(N):
                ch.applied[j, i] = u[i]
        else:
            work.flags[FLAGS.engine_warning] = plant.advance(plant.PP, plant.IPP, plant.PS, u, t, dt, work.applied)
            for i in range(N):
                ch.applied[j, i] = work.applied[i]
    return rows, 0, 0

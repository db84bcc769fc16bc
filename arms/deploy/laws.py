"""The compiled sample of one agent in a process of its own, and the plant's side of a sample.

The agent runs the same entry points as the in-process loop (:mod:`arms.loop`): the controller's
``broadcast`` and ``step`` on an agent axis of length one (:meth:`arms.core.layout.Packing.agent`),
then the controller-side inverse (:func:`arms.loop.invert`); the plant process applies the
plant-side Bouc–Wen element (:func:`arms.loop.hysteresis`).  Steps 2–5 of :mod:`arms.loop`, split
where the messages go over the wire.
"""

from __future__ import annotations

from arms.core.contracts import ANALYTIC
from arms.core.jit import law
from arms.core.layout import columns
from arms.loop import hysteresis, invert
from arms.plants.analytic import rk4

__all__ = ["ACT", "ME", "agent_broadcast", "agent_control", "plant_measure", "plant_step"]

ME = columns("AgentRow", "row")  # the agent's one row of its arrays (an agent axis of length one)
# an act message's head (then the controller's recorded signals):
ACT = columns("ActMessage", "u_d", "v", "code_controller", "code_inverse", "heard")


@law
def agent_broadcast(ctrl, meas, sent):
    """Step 2, the agent's side: its message at this sample, from its measurement and its state."""
    ctrl.broadcast(ctrl.P, ctrl.IP, ctrl.S, meas, sent)


@law
def agent_control(ctrl, act, t, meas, recv, age, w, b, lead, u_d, v, rec):
    """Steps 3–4 of one agent: the controller's step on what it has received, then v = H^I(u_d).

    Returns (the controller's failure code, the inverse's): 0 when every value is within bounds.
    """
    code_c = ctrl.step(ctrl.P, ctrl.IP, ctrl.S, t, meas, recv, age, w, b, lead, u_d, rec, 0)
    code_i = invert(act, u_d, v)
    return code_c, code_i


@law
def plant_measure(plant, t, x):
    """Step 1: the plant's state at t in the paper's coordinates, into ``x`` (as :func:`arms.loop.run_chunk`)."""
    if plant.mode == ANALYTIC:
        x[:, :] = plant.x
    else:
        plant.measure(plant.PP, plant.IPP, plant.PS, t, x)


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
        rk4(plant.rhs, plant.PP, plant.IPP, t, plant.x, u, dt / plant.substeps, plant.substeps, plant.work)
        for i in range(u.size):
            applied[i] = u[i]
        return 0
    return plant.advance(plant.PP, plant.IPP, plant.PS, u, t, dt, applied)

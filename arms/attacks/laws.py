"""The adversary and the resilient filter, compiled into the loop (:func:`arms.loop.sample`).

Per sample, between the controllers' broadcast and their step:

1. :func:`corrupt_broadcast`: each attacking follower's message is replaced by a false one
   (``attack.kind``, from ``attack.start``); for ``replay`` its own true messages are kept in a
   ring first;
2. the network model delivers;
3. :func:`deny_or_corrupt_links`: during a denial-of-service interval nothing arrives (every
   receiver holds what it last received, the leader's message too, and its age grows); outside
   them, the messages on the attacked links are falsified;
4. :func:`wmsr_filter`: with ``controller.resilience = "wmsr"``, each agent discards up to F
   received values above its own and F below (LeBlanc et al. 2013).  ``resilience_by = "entry"``:
   per message entry, a discarded value replaced by the agent's own (its term a_ij(m_i − m_j) is
   zero, its weight goes to the agent itself); ``"link"``: ranked by the output entry, a discarded
   neighbour's link is down for the sample (weight 0), so it leaves every law, d_i included.  The
   leader's message is trusted and never filtered.

The false messages, with τ = t − start and M = ``attack.magnitude``:

- ``bias``: m + M on every entry;  ``ramp``: m + M·τ on every entry;
- ``noise``: m + M·ξ, ξ ~ N(0, 1) per entry and sample, drawn in blocks of samples by the
  sample index and the run's seed (the same in every process and for every chunk size);
- ``replay``: the attacker's own true message of M seconds earlier (its first one before that);
- ``consistent``: m + M·s(τ) on an entry and m + M·ṡ(τ) on the entry that holds its time
  derivative (the controller's ``message_derivatives``: ŷ and x̂₂ for the paper's), with
  s(τ) = (1 − cos(πτ/T))/2 rising smoothly from 0 to 1 over T = ``attack.ramp_time`` and 1
  after: a false output trajectory whose broadcast derivative is its derivative, so a check of
  one entry against the other does not see it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from arms.core.abi import LEAD
from arms.core.jit import law
from arms.core.layout import columns

__all__ = [
    "Attack",
    "AI",
    "AF",
    "AS",
    "KINDS",
    "corrupt_broadcast",
    "deny_or_corrupt_links",
    "wmsr_filter",
    "wmsr_restore",
]

KINDS = ("none", "bias", "ramp", "noise", "replay", "consistent")
NONE, BIAS, RAMP, NOISE, REPLAY, CONSISTENT = range(len(KINDS))
AI = columns("AttackInt", "kind", "n_agents", "n_links", "lag", "hist", "dos", "wmsr_f", "wmsr_links", "k0")
AF = columns("AttackFloat", "magnitude", "start", "ramp_time", "dos_frequency", "dos_duration", "dt")
AS = columns("AttackStat", "dos_samples", "discarded")
# the entry a filter by link ranks messages by: the first, the agent's output (y_i, or its estimate
# x̂_{i,1}, in every controller kind of the project)
OUT = columns("MessageOutput", "y")
LINK = columns("AttackedLink", "receiver", "slot")  # a row of Attack.links


class Attack(NamedTuple):
    """The adversary's and the filter's arrays (:func:`arms.attacks.build_attack`)."""

    I: np.ndarray  # int64 (AI)
    F: np.ndarray  # (AF)
    agents: np.ndarray  # int64 (A,) the attacking followers, 0-based
    links: np.ndarray  # int64 (L, LINK) attacked links: the receiver, its slot
    is_derivative: np.ndarray  # (m,) 1.0 where the entry is another entry's time derivative
    hist: np.ndarray  # (H, A, m) replay: the attackers' true messages, a ring
    noise: np.ndarray  # (C, A + L, m) noise: this chunk's draws (row k − k0)
    phase: np.ndarray  # (slots,) DoS: the start of each period's interval after the period's start [s]
    hold_recv: np.ndarray  # (N, K, m) DoS: what each receiver last received
    hold_age: np.ndarray  # (N, K)
    hold_lead: np.ndarray  # (N, 3)
    stats: np.ndarray  # (AS)
    w_kept: np.ndarray  # (N, K) wmsr by link: the link weights as delivered, put back after the step


@law(inline="always")
def smooth_step(tau, T):
    """s(τ) = (1 − cos(πτ/T))/2 for 0 ≤ τ < T, 1 after; and ṡ(τ)."""
    if tau >= T:
        return 1.0, 0.0
    w = math.pi / T
    return 0.5 * (1.0 - math.cos(w * tau)), 0.5 * w * math.sin(w * tau)


@law(inline="always")
def false_offset(att, kind, tau, row, col, e):
    """What is added to entry e of a falsified message at τ after the start (row, col: its noise)."""
    M = att.F[AF.magnitude]
    if kind == BIAS:
        return M
    if kind == RAMP:
        return M * tau
    if kind == NOISE:
        return M * att.noise[row, col, e]
    s, sdot = smooth_step(tau, att.F[AF.ramp_time])  # CONSISTENT
    return M * (sdot if att.is_derivative[e] > 0.0 else s)


@law(inline="always")
def corrupt_broadcast(att, sent, k, t):
    """Step 1: the attacking followers' messages in ``sent`` replaced by false ones."""
    kind = att.I[AI.kind]
    A = att.I[AI.n_agents]
    if kind == NONE or A == 0:
        return
    m = sent.shape[1]
    if kind == REPLAY:  # the true messages first, into the ring
        H = att.I[AI.hist]
        slot = k % H
        for a in range(A):
            for e in range(m):
                att.hist[slot, a, e] = sent[att.agents[a], e]
    tau = t - att.F[AF.start]
    if tau < 0.0:
        return
    row = k - att.I[AI.k0]
    for a in range(A):
        i = att.agents[a]
        if kind == REPLAY:
            lag = att.I[AI.lag]
            old = (k - lag) % att.I[AI.hist] if k >= lag else 0
            for e in range(m):
                sent[i, e] = att.hist[old, a, e]
        else:
            for e in range(m):
                sent[i, e] += false_offset(att, kind, tau, row, a, e)


@law(inline="always")
def dos_active(att, t):
    """Whether t falls in a denial-of-service interval: in period p = ⌊t·ν⌋ the interval starts
    phase[p] after p/ν and lasts δ/ν (ν = dos_frequency, δ = dos_duration)."""
    nu = att.F[AF.dos_frequency]
    p = int(math.floor(t * nu))
    if p >= att.phase.size:
        p = att.phase.size - 1
    x = t - p / nu - att.phase[p]
    return 0.0 <= x < att.F[AF.dos_duration] / nu


@law(inline="always")
def deny_or_corrupt_links(att, recv, age, lead, k, t):
    """Step 3: under DoS every receiver holds what it last received (ages grow by dt); otherwise the
    attacked links' messages are falsified, and what arrived is kept as the last received."""
    if att.I[AI.dos] != 0 and dos_active(att, t):
        dt = att.F[AF.dt]
        att.stats[AS.dos_samples] += 1.0
        N, K, m = recv.shape
        for i in range(N):
            for s in range(K):
                att.hold_age[i, s] += dt
                age[i, s] = att.hold_age[i, s]
                for e in range(m):
                    recv[i, s, e] = att.hold_recv[i, s, e]
            att.hold_lead[i, LEAD.age] += dt
            for c in range(lead.shape[1]):
                lead[i, c] = att.hold_lead[i, c]
        return
    kind = att.I[AI.kind]
    L = att.I[AI.n_links]
    tau = t - att.F[AF.start]
    if kind != NONE and L > 0 and tau >= 0.0:
        row = k - att.I[AI.k0]
        A = att.I[AI.n_agents]
        for ln in range(L):
            i, s = att.links[ln, LINK.receiver], att.links[ln, LINK.slot]
            for e in range(recv.shape[2]):
                recv[i, s, e] += false_offset(att, kind, tau, row, A + ln, e)
    if att.I[AI.dos] != 0:
        att.hold_recv[:, :, :] = recv
        att.hold_age[:, :] = age
        att.hold_lead[:, :] = lead


@law(inline="always")
def wmsr_filter(att, sent, recv, w):
    """Step 4, W-MSR with parameter F.  By entry: per agent i and entry e, among the values received
    on links that are up (w > 0), the F largest above m_i,e (all of them if fewer) and the F
    smallest below are replaced by m_i,e.  By link: the links whose output entries are the F largest
    above y_i and the F smallest below are down for this sample (weight 0: every law leaves that
    neighbour out, d_i included); :func:`wmsr_restore` puts the weights back after the step."""
    F = att.I[AI.wmsr_f]
    if F == 0:
        return
    N, K, m = recv.shape
    by_link = att.I[AI.wmsr_links] != 0
    if by_link:
        att.w_kept[:, :] = w
    e0, e1 = (OUT.y, OUT.y + 1) if by_link else (0, m)  # by link: ranked by the output entry alone
    for i in range(N):
        for e in range(e0, e1):
            own = sent[i, e]
            for above in (True, False):
                for _ in range(F):
                    s = _extreme(recv, w, i, e, own, above)
                    if s < 0:
                        break
                    if by_link:
                        w[i, s] = 0.0  # out of every law for this sample
                    else:
                        recv[i, s, e] = own
                    att.stats[AS.discarded] += 1.0


@law(inline="always")
def _extreme(recv, w, i, e, own, above):
    """The slot of agent i's largest received value of entry e above ``own`` (``above``), or its smallest
    below, among links that are up (w > 0); −1 if there is none."""
    best, bv = -1, own
    for s in range(recv.shape[1]):
        v = recv[i, s, e]
        if w[i, s] > 0.0 and ((above and v > bv) or (not above and v < bv)):
            bv = v
            best = s
    return best


@law(inline="always")
def wmsr_restore(att, w):
    """After the step: the link weights the filter by link set to 0 for this sample, back as delivered."""
    if att.I[AI.wmsr_f] != 0 and att.I[AI.wmsr_links] != 0:
        w[:, :] = att.w_kept

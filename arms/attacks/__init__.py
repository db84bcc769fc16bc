"""Adversaries: false data from compromised followers or on links, and denial of service.

A scenario's ``[attack]`` table (:class:`AttackSection`, off by default) says who attacks, how
and from when; :func:`build_attack` packs it for the compiled loop (:mod:`arms.attacks.laws`,
where the false messages and the W-MSR filter of ``controller.resilience`` are defined).  Every
draw is made from the run's seed by sample index, so a run attacked in one process is the same
in another, whatever its chunk size.

Denial of service (De Persis and Tesi 2015): in every period of 1/``dos_frequency`` seconds one
interval of ``dos_duration``/``dos_frequency`` seconds, at a random place in the period (drawn
from the seed), during which no message arrives anywhere: at most ``dos_frequency`` intervals
per second starting, and a ``dos_duration`` fraction of the time denied.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec
import numpy as np

from arms.core.errors import ScenarioError
from arms.core.section import FieldError, Section, doc

from .laws import AF, AI, AS, KINDS, REPLAY, Attack

__all__ = ["AttackSection", "build_attack", "Attack", "KINDS", "AS", "NOISE_BLOCK"]

NOISE_BLOCK = 1024  # samples per block of noise draws (each block from the seed and its index)


class AttackSection(Section, frozen=True):
    """``[attack]``: adversaries, off by default (kind = "none", no DoS)."""

    kind: Annotated[
        Literal["none", "bias", "ramp", "noise", "replay", "consistent"],
        doc(
            "false data: a constant offset, a ramp, noise, a replay of the attacker's own past messages, "
            "or a smooth false trajectory consistent with its own derivative (arms/attacks/laws.py)"
        ),
    ] = "none"
    agents: Annotated[list[int], doc("followers (1..N) that broadcast false messages")] = []
    links: Annotated[
        list[list[int]], doc("follower links [from, to] whose messages are falsified on the way (not replay)")
    ] = []
    magnitude: Annotated[
        float,
        doc("bias, noise std and consistent offset [rad]; ramp rate [rad/s]; replay lag [s]"),
        msgspec.Meta(ge=0),
    ] = 0.0
    start: Annotated[float, doc("time the false data starts", "s"), msgspec.Meta(ge=0)] = 0.0
    ramp_time: Annotated[
        float, doc("consistent: the false offset rises smoothly from 0 to magnitude over this time", "s"),
        msgspec.Meta(gt=0),
    ] = 2.0  # fmt: skip
    dos_frequency: Annotated[
        float, doc("denial of service: intervals per second (0 = none)", "1/s"), msgspec.Meta(ge=0)
    ] = 0.0
    dos_duration: Annotated[
        float, doc("denial of service: fraction of the time denied, in [0, 1)"), msgspec.Meta(ge=0, lt=1)
    ] = 0.0

    def check(self) -> None:
        falsified = bool(self.agents or self.links)
        if self.kind == "none" and falsified:
            raise FieldError(("kind",), "attack.agents or attack.links given with kind = 'none': say the kind")
        if self.kind != "none" and not falsified:
            raise FieldError(("agents",), f"kind = {self.kind!r} needs attack.agents or attack.links")
        if self.kind != "none" and not self.magnitude > 0:
            raise FieldError(("magnitude",), f"kind = {self.kind!r} needs magnitude > 0")
        if self.kind == "replay" and self.links:
            raise FieldError(("links",), "replay is of an attacker's own messages: give attack.agents, not links")
        if any(len(ln) != 2 for ln in self.links):
            raise FieldError(("links",), "expected a list of [from, to] follower pairs")
        if len(set(self.agents)) != len(self.agents):
            raise FieldError(("agents",), "a follower listed twice")
        if (self.dos_frequency > 0) != (self.dos_duration > 0):
            raise FieldError(("dos_frequency",), "denial of service needs both dos_frequency > 0 and dos_duration > 0")

    @property
    def active(self) -> bool:
        return self.kind != "none" or self.dos_frequency > 0

    def attackers(self) -> list[int]:
        """The attacking followers, 0-based."""
        return sorted(a - 1 for a in self.agents)


def build_attack(scn, nbr_index: np.ndarray, weights: np.ndarray, message_size: int, derivatives, chunk_rows: int):
    """The run's :class:`Attack` arrays and the function that draws a chunk's noise before it runs
    (``refill(k0, rows)``, or None).  ``nbr_index`` (N, K): the sender in each receiver's slot."""
    at = scn.attack
    N, K = nbr_index.shape
    m = message_size
    dt, T = scn.simulation.dt, scn.simulation.duration
    for a in at.agents:
        if not 1 <= a <= N:
            raise ScenarioError(f"attack.agents: follower {a} is not in 1..{N}")
    slots = []
    for ln in at.links:
        j, i = int(ln[0]), int(ln[1])
        if not (1 <= j <= N and 1 <= i <= N):
            raise ScenarioError(f"attack.links: [{j}, {i}] is not a link between followers 1..{N}")
        found = [s for s in range(K) if nbr_index[i - 1, s] == j - 1 and weights[i - 1, s] > 0]
        if not found:
            raise ScenarioError(f"attack.links: the graph has no link {j} -> {i}")
        slots.append((i - 1, found[0]))
    kind = KINDS.index(at.kind)
    A, L = len(at.agents), len(slots)
    lag = int(round(at.magnitude / dt)) if kind == REPLAY else 0
    ctrl = scn.controller
    f = int(getattr(ctrl, "resilience_f", 0)) if getattr(ctrl, "resilience", "none") == "wmsr" else 0
    I = np.zeros(len(AI), np.int64)  # noqa: E741
    I[AI.kind], I[AI.n_agents], I[AI.n_links], I[AI.lag] = kind, A, L, lag
    I[AI.hist] = lag + 1
    I[AI.dos] = 1 if at.dos_frequency > 0 else 0
    I[AI.wmsr_f] = f
    I[AI.wmsr_links] = 1 if f and getattr(ctrl, "resilience_by", "entry") == "link" else 0
    F = np.zeros(len(AF))
    F[AF.magnitude], F[AF.start], F[AF.ramp_time] = at.magnitude, at.start, at.ramp_time
    F[AF.dos_frequency], F[AF.dos_duration], F[AF.dt] = at.dos_frequency, at.dos_duration, dt
    deriv = np.zeros(m)
    for d in derivatives:
        if d >= 0:
            deriv[d] = 1.0
    noisy = at.kind == "noise"
    periods = int(math.ceil(T * at.dos_frequency)) + 1 if at.dos_frequency > 0 else 1
    seed = scn.simulation.seed
    phase = np.zeros(periods)
    if at.dos_frequency > 0:  # where in each period its interval starts
        room = (1.0 - at.dos_duration) / at.dos_frequency
        phase = np.random.default_rng([seed, 0xD05]).uniform(0.0, room, periods)
    hold = I[AI.dos] != 0
    att = Attack(
        I,
        F,
        np.array(at.attackers(), np.int64),
        np.array(slots, np.int64).reshape(L, 2),
        deriv,
        np.zeros((lag + 1 if kind == REPLAY else 1, max(A, 1), m)),
        np.zeros((chunk_rows if noisy else 1, max(A + L, 1), m)),
        phase,
        np.zeros((N, K, m) if hold else (1, 1, m)),
        np.zeros((N, K) if hold else (1, 1)),
        np.zeros((N, 3) if hold else (1, 3)),
        np.zeros(len(AS)),
        np.zeros((N, K) if I[AI.wmsr_links] else (1, 1)),
    )
    if not noisy:
        return att, None

    def refill(k0: int, rows: int) -> None:
        """The noise of samples k0 .. k0 + rows − 1: block b of NOISE_BLOCK samples from (seed, b)."""
        att.I[AI.k0] = k0
        b0, b1 = k0 // NOISE_BLOCK, (k0 + rows - 1) // NOISE_BLOCK
        draws = np.concatenate(
            [
                np.random.default_rng([seed, 0xA77AC, b]).standard_normal((NOISE_BLOCK, A + L, m))
                for b in range(b0, b1 + 1)
            ]
        )
        off = k0 - b0 * NOISE_BLOCK
        att.noise[:rows] = draws[off : off + rows]

    return att, refill

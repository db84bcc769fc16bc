"""Two published distributed output-feedback consensus trackers, as baselines for the league.

Both use only y_i, the messages x̂_j of their in-neighbours and (when pinned) the leader's message
(y0, ẏ0), like the paper's scheme, and both run on a local Luenberger observer per agent,

    x̂_i' = A·x̂_i + B·u_{d,i} + l·(y_i − x̂_{i,1}),   A − l·cᵀ Hurwitz (poles all at −ω),

written with the paper's own observer code (:func:`controllers.observer.observer_drive` with zero
networks, exact zero-order hold).  Their neighbourhood tracking error on the estimates is

    ε_{i,k} = Σ_j a_ij (x̂_{j,k} − x̂_{i,k}) + b_i (x_{0,k} − x̂_{i,k}),   k = 1..n,

with x_0 = (y0, ẏ0, ÿ0, 0, ...): ÿ0 is not in the leader's message, so a pinned agent estimates it
by a dirty derivative of the ẏ0 it hears, ÿ0 ≈ (ẏ0 − f)/τ_l with f' = (ẏ0 − f)/τ_l.

- ``coop-observer``: the cooperative tracker of H. Zhang, F. L. Lewis and A. Das, "Optimal design
  for synchronization of cooperative systems: state feedback, observer and output feedback",
  IEEE Trans. Automatic Control 56(8):1948–1952, 2011 — the design with local observers:
  u_i = c·K·ε_i, K = R⁻¹BᵀP with AᵀP + PA + Q − PBR⁻¹BᵀP = 0 (Q = q·I, R = 1; scipy's
  ``solve_continuous_are``), synchronising for c ≥ 1/(2 min Re λ(L + B)) on the linear chain.
  It ignores the nonlinearity and the disturbances (it is the linear design a practitioner tries
  first).
- ``coop-nn``: the neuro-adaptive cooperative tracker of H. Zhang and F. L. Lewis, "Adaptive
  cooperative tracking control of higher-order nonlinear systems with unknown dynamics",
  Automatica 48(7):1432–1439, 2012 (second order: A. Das and F. L. Lewis, Int. J. Robust Nonlinear
  Control 21:1509–1524, 2011): the sliding error r_i = Σ_{k<n} λ_k ε_{i,k} + ε_{i,n} (λ from
  (s + λ)^{n−1}), u_i = c·r_i − Ŵ_iᵀφ(y_i), Ŵ_i' = −F·(φ(y_i)·r_i·(d_i + b_i) + κ·Ŵ_i).  The original
  feeds back measured states; here, to stay output feedback like the paper, the estimates of the
  local observer; the paper's weighting p_i (from (L + B)⁻¹·1, global knowledge) is taken as 1, and
  φ is the paper's Ψ layout on y_i.

The equation numbers of the two papers could not be checked against their print here: the laws are
the standard forms above (also in Lewis, Zhang, Hengster-Movric and Das, *Cooperative Control of
Multi-Agent Systems*, Springer 2014, chapters on the cooperative tracker and on higher-order
neuro-adaptive control).  ``tests/test_league.py`` checks one step of each against a computation
by hand.  Their gains come from ``arms tune`` like the paper's (``tuning_space``).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec
import numpy as np
from scipy.linalg import solve_continuous_are

from arms.core.abi import BROADCAST, LEAD, STEP, failure_code
from arms.core.contracts import BuiltController, ControllerKindBase, ControllerSection
from arms.core.jit import entry, law, shaped
from arms.core.layout import Field, Layout, Packing, columns, item, part
from arms.core.section import Dimension, FieldError, doc

from .observer import observer_drive, observer_update, zoh_matrices
from .rbf import RBFLayout, psi_basis, row_ratio

__all__ = [
    "CoopObserverParams",
    "CoopNNParams",
    "CoopObserver",
    "CoopNN",
    "are_gain",
    "bandwidth_gain",
    "coupling_gain",
    "design_rule_c",
]


def bandwidth_gain(n: int, omega: float) -> np.ndarray:
    """l with every pole of A − l·cᵀ at −ω: the coefficients of (s + ω)^n."""
    return np.array([math.comb(n, k) * omega**k for k in range(1, n + 1)], float)


def are_gain(n: int, q: float) -> np.ndarray:
    """K = R⁻¹BᵀP of the chain of n integrators, AᵀP + PA + q·I − PBBᵀP = 0 (R = 1)."""
    a = np.eye(n, k=1)
    b = np.zeros((n, 1))
    b[-1, 0] = 1.0
    p = solve_continuous_are(a, b, q * np.eye(n), np.eye(1))
    return (b.T @ p).ravel()


def design_rule_c(graph) -> float:
    """The least coupling gain of Zhang, Lewis and Das (2011): c ≥ 1/(2 min Re λ(L + B))."""
    return 1.0 / (2.0 * graph.lemma2_min_real_part())


def coupling_gain(prm, graph) -> float:
    """The c a run uses: ``prm.c``, or with ``c_rule = "design"`` at least ``c_margin`` times the design
    rule's bound for ``graph`` (:func:`design_rule_c`)."""
    if getattr(prm, "c_rule", "given") != "design":
        return float(prm.c)
    if graph is None:
        raise ValueError("controller.c_rule = 'design' needs the run's graph (min Re λ(L + B))")
    return max(float(prm.c), prm.c_margin * design_rule_c(graph))


class _Common(ControllerSection, frozen=True):
    observer_bandwidth: Annotated[float, doc("ω: poles of the local observer at −ω", "1/s"), msgspec.Meta(gt=0)] = 10.0
    lead_tau: Annotated[float, doc("τ_l of the dirty derivative estimating ÿ0 (n >= 3)", "s"), msgspec.Meta(gt=0)] = (
        0.02
    )

    def min_time_constant(self) -> float:
        return self.lead_tau


class CoopObserverParams(_Common, tag="coop-observer"):
    """``kind = "coop-observer"``: u_i = c·K·ε_i on local observers (Zhang, Lewis, Das 2011)."""

    c: Annotated[float, doc("coupling gain c"), msgspec.Meta(gt=0)] = 2.0
    q: Annotated[float, doc("state weight of the Riccati equation, Q = q·I (R = 1)"), msgspec.Meta(gt=0)] = 10.0
    c_rule: Annotated[
        Literal["given", "design"],
        doc(
            "given: c as set; design: c raised to the paper's design rule where c breaks it, "
            "c = max(c, c_margin / (2 min Re λ(L + B))) for the run's graph (design-time knowledge)"
        ),
    ] = "given"
    c_margin: Annotated[float, doc("factor over the design rule's bound (c_rule = 'design')"), msgspec.Meta(ge=1)] = 1.0


class CoopNNParams(_Common, tag="coop-nn"):
    """``kind = "coop-nn"``: u_i = c·r_i − Ŵ_iᵀφ(y_i) on local observers (Zhang, Lewis 2012)."""

    c: Annotated[float, doc("gain c of the sliding error"), msgspec.Meta(gt=0)] = 10.0
    lam: Annotated[float, doc("λ: the sliding surface's poles at −λ"), msgspec.Meta(gt=0)] = 2.0
    F: Annotated[float, doc("NN adaptation gain F = F·I"), msgspec.Meta(ge=0)] = 1.0
    kappa: Annotated[float, doc("κ, the NN leakage"), msgspec.Meta(ge=0)] = 0.1
    psi: Annotated[RBFLayout, doc("layout of φ(y_i)")] = RBFLayout()

    def check(self) -> None:
        if self.psi.nodes < 2:
            raise FieldError(("psi",), "needs >= 2 nodes")


PACKING = Packing(
    "coop",
    doc="The two cooperative baselines (``controllers/baselines.py``); ``linear`` tells them apart.",
    dims=("N", "n", "K", "p"),
    header=(Field("neural", doc="1: coop-nn (− Ŵ_iᵀφ(y_i) and its law); 0: coop-observer"),),
    arrays={
        "P": Layout(
            Field("c", doc="coupling gain c"),
            Field("gain", "n", doc="K of the Riccati design (coop-observer) or (λ_1, ..., λ_{n−1}, 1) (coop-nn)"),
            Field("l_gain", "n", doc="the local observer's gain (poles at −ω)"),
            Field("ad", "n", "n", doc="A_d of the sampled observer"),
            Field("bd", "n", "n", doc="B_d of the sampled observer"),
            Field("lead_tau", doc="τ_l of the dirty derivative of ẏ0 [s]"),
            Field("dt", doc="sample time [s]"),
            Field("F", doc="NN adaptation gain (0 for coop-observer)"),
            Field("kappa", doc="NN leakage (0 for coop-observer)"),
            Field("centres", "p", doc="centres of φ"),
            Field("width2", doc="η² of φ"),
            Field("rbf_kappa", doc="κ of the φ rows (:func:`controllers.rbf.row_ratio`)"),
            Field("max_state", doc="bound on |x̂| (``bounds.max_abs_state``)"),
        ),
        "S": Layout(
            Field("xhat", "N", "n", doc="x̂_i of the local observer"),
            Field("lead_filter", "N", doc="the dirty-derivative filter of ẏ0"),
            Field("W", "N", "p", doc="Ŵ_i (coop-nn)"),
            default=0.0,
        ),
        "rec": Layout(
            Field("eps", "n", doc="ε_{i,k}, the neighbourhood errors"),
            Field("xhat", "n", doc="x̂_i"),
            allocate=False,
        ),
    },
    ints=Layout(Field("counts", "N", doc="link slots in use per agent")),
)
H, PF, SF, RF, IF = PACKING.head, PACKING.at("P"), PACKING.at("S"), PACKING.at("rec"), PACKING.at("IP")
SIG = columns("CoopSignal", "xhat", "W")


@law(inline="always")
def neighbourhood_errors(i, n, cnt, recv, w_i, b_i, x0, xhat_i, eps):
    """ε_{i,k} = Σ_j a_ij (x̂_{j,k} − x̂_{i,k}) + b_i (x_{0,k} − x̂_{i,k}), k = 1..n, into ``eps``; returns d_i + b_i."""
    d = 0.0
    for s in range(cnt):
        d += w_i[s]
    for k in range(n):
        acc = b_i * (x0[k] - xhat_i[k])
        for s in range(cnt):
            acc += w_i[s] * (recv[i, s, k] - xhat_i[k])
        eps[k] = acc
    return d + b_i


@entry(BROADCAST)
def coop_broadcast(P, IP, S, meas, sent):
    """Every agent's message: its estimate x̂_i (n values)."""
    N, n = IP[H.N], IP[H.n]
    xhat = shaped(part(S, IP, SF.xhat), (N, n))
    for i in range(N):
        for k in range(n):
            sent[i, k] = xhat[i, k]


@entry(STEP)
def coop_step(P, IP, S, t, meas, recv, age, w, b, lead, u_d, rec, init):
    """One sample of every agent of ``coop-observer`` (``neural`` = 0) or ``coop-nn`` (``neural`` = 1)."""
    N, n, p, nn_on = IP[H.N], IP[H.n], IP[H.p], IP[H.neural] == 1
    c, gain, lg = item(P, IP, PF.c), part(P, IP, PF.gain), part(P, IP, PF.l_gain)
    ad, bd = shaped(part(P, IP, PF.ad), (n, n)), shaped(part(P, IP, PF.bd), (n, n))
    tl, dt = item(P, IP, PF.lead_tau), item(P, IP, PF.dt)
    fgain, kappa = item(P, IP, PF.F), item(P, IP, PF.kappa)
    centres, width2, krbf = part(P, IP, PF.centres), item(P, IP, PF.width2), item(P, IP, PF.rbf_kappa)
    max_state = item(P, IP, PF.max_state)
    xhat = shaped(part(S, IP, SF.xhat), (N, n))
    lf = part(S, IP, SF.lead_filter)
    W = shaped(part(S, IP, SF.W), (N, p))
    counts = part(IP, IP, IF.counts)
    eps = np.empty(n)
    x0 = np.zeros(n)
    nn = np.zeros(n)
    wv = np.empty(n)
    scratch = np.empty(n)
    phi = np.empty(max(p, 1))
    for i in range(N):
        cnt = counts[i]
        if init:
            lf[i] = lead[i, LEAD.y0dot]
            continue
        x0[0] = lead[i, LEAD.y0]
        if n > 1:
            x0[1] = lead[i, LEAD.y0dot]
        if n > 2:
            x0[2] = (lead[i, LEAD.y0dot] - lf[i]) / tl
        db = neighbourhood_errors(i, n, cnt, recv, w[i], b[i], x0, xhat[i], eps)
        acc = 0.0
        for k in range(n):
            acc += gain[k] * eps[k]
        ud = c * acc  # u_i = c·K·ε_i, or c·r_i
        if nn_on:
            psi_basis(meas[i, 0], centres, width2, krbf, phi)
            wphi = 0.0
            for j in range(p):
                wphi += W[i, j] * phi[j]
            ud -= wphi  # − Ŵ_iᵀφ(y_i)
            for j in range(p):  # Ŵ' = −F(φ·r·(d + b) + κŴ), forward Euler over dt
                W[i, j] -= dt * fgain * (phi[j] * acc * db + kappa * W[i, j])
        u_d[i] = ud
        e_rec, x_rec = part(rec[i], IP, RF.eps), part(rec[i], IP, RF.xhat)
        for k in range(n):
            e_rec[k] = eps[k]
            x_rec[k] = xhat[i, k]
        # the leader filter and the local observer (zero networks)
        lf[i] += (dt / tl) * (lead[i, LEAD.y0dot] - lf[i]) if b[i] > 0.0 else 0.0
        observer_drive(nn, lg, meas[i, 0], ud, wv)
        observer_update(ad, bd, xhat[i], wv, scratch)
        bad = False
        for k in range(n):
            bad |= not abs(xhat[i, k]) <= max_state
        if bad:
            return failure_code(i, SIG.xhat)
    return 0


class _CoopKind(ControllerKindBase):
    state_signals = tuple(SIG._fields)
    estimate = "xhat"

    def message_size(self, order: int) -> int:
        """Each message is the sender's estimate x̂_j: n values."""
        return order

    def message_derivatives(self, order: int) -> tuple[int, ...]:
        """x̂_{j,k}'s derivative is x̂_{j,k+1} (the chain of integrators (9)); the last one's is not sent."""
        return (*range(1, order), -1)

    def signals(self, order: int) -> dict[str, int]:
        return {f.name: f.size({"n": order}) for f in PACKING.layouts["rec"].fields}

    def entries(self):
        return coop_broadcast, coop_step

    def gains(self, prm, n: int) -> np.ndarray:
        raise NotImplementedError

    def build(self, prm, setup) -> BuiltController:
        N, n, dt = setup.n_agents, setup.order, setup.dt
        lg = bandwidth_gain(n, prm.observer_bandwidth)
        ad, bd = zoh_matrices(lg, dt)
        is_nn = isinstance(prm, CoopNNParams)
        psi = prm.psi if is_nn else RBFLayout(nodes=2)
        centres = psi.centres if is_nn else np.zeros(0)
        w2 = float(psi.width**2)
        packed = PACKING.build(
            {"N": N, "n": n, "K": max(int(setup.n_slots), 1), "p": int(psi.nodes) if is_nn else 0},
            source=prm,
            header={"neural": is_nn},
            P={
                "c": coupling_gain(prm, setup.graph),
                "gain": self.gains(prm, n),
                "l_gain": lg,
                "ad": ad,
                "bd": bd,
                "dt": dt,
                "F": prm.F if is_nn else 0.0,
                "kappa": prm.kappa if is_nn else 0.0,
                "centres": centres,
                "width2": w2,
                "rbf_kappa": row_ratio(1.0, centres, w2) if is_nn else 1.0,
                "max_state": setup.bounds.max_abs_state,
            },
            IP={"counts": setup.nbr_count},
        )
        state = packed.views("S")
        if is_nn:
            state["W"][...] = setup.rng.normal(0.0, setup.initial.W_std, size=state["W"].shape)
        else:
            del state["W"]
        setup.initial_estimate(state["xhat"])
        return BuiltController.of(self, packed, state, self.signals(n), message_size=n)


class CoopObserver(_CoopKind):
    """``controller.kind = "coop-observer"`` (Zhang, Lewis, Das 2011)."""

    name = "coop-observer"
    Params = CoopObserverParams

    def gains(self, prm, n):
        return are_gain(n, prm.q)

    def tuning_space(self, order: int, dt: float) -> list:
        return [
            Dimension("c", 0.1, 100.0, meaning="coupling gain"),
            Dimension("q", 0.1, 1e4, meaning="Riccati state weight"),
            Dimension("observer_bandwidth", 1.0, 80.0, meaning="ω"),
            Dimension("lead_tau", max(dt, 1e-3), 0.1, meaning="τ_l"),
        ]


class CoopNN(_CoopKind):
    """``controller.kind = "coop-nn"`` (Zhang, Lewis 2012)."""

    name = "coop-nn"
    Params = CoopNNParams

    def gains(self, prm, n):
        lam = np.array([math.comb(n - 1, k) * prm.lam ** (n - 1 - k) for k in range(n)], float)  # (s + λ)^{n−1}
        return lam  # (λ_1, ..., λ_{n−1}, 1): coefficients from s^0 up to s^{n−1}

    def tuning_space(self, order: int, dt: float) -> list:
        return [
            Dimension("c", 0.1, 200.0, meaning="sliding gain"),
            Dimension("lam", 0.1, 50.0, meaning="λ"),
            Dimension("F", 0.01, 100.0, meaning="NN gain"),
            Dimension("kappa", 0.001, 10.0, meaning="NN leakage"),
            Dimension("observer_bandwidth", 1.0, 80.0, meaning="ω"),
            Dimension("lead_tau", max(dt, 1e-3), 0.1, meaning="τ_l"),
        ]

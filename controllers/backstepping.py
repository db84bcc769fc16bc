"""The distributed observer-based adaptive NN backstepping controller, any order n >= 2.

One call of :func:`step` is one sample of every agent's controller.  Arrays run
over the agent axis (one row per follower); agent i reads only its own output
and state and the messages ``(y_j, x̂_{j,2})`` of its in-neighbours j ∈ N_i,
gathered through the padded neighbour table of the graph, so a non-neighbour's
message never enters agent i's arithmetic.

Equations (numbers as in the paper, see docs/paper-notes.md):

- (16) z_{i,1} = Σ_j a_ij (y_i − y_j) + b_i (y_i − y0),  z_{i,k} = x̂_{i,k} − ᾱ_{i,k−1}
- (23) α_{i,1} and M̂_{i,1}';  (24) Δ̂_{i,1}'
- (26)/(32)/(38) τ_{i,k} ᾱ_{i,k}' + ᾱ_{i,k} = α_{i,k},  ᾱ_{i,k}(0) = α_{i,k}(0)
- (29) α_{i,2}, Ŵ_{i,2}';  (35) α_{i,l}, Ŵ_{i,l}' for l = 3..n−1;  (41) u_{d,i}, Ŵ_{i,n}'
- (12) the observer, with Ŵ_{i,1} handled as chosen in ``w1_law`` (the paper gives no law)

Every continuous law here is linear in its own state with inputs held over the
sample (x' = g·(w − c·x)); ``discretization="zoh"`` integrates each exactly under
that hold, ``"euler"`` uses forward Euler.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .graph import Graph
from .observer import check_hurwitz, observer_matrix, zoh_matrices
from .rbf import RBFLayout, neighbour_basis, scalar_basis

__all__ = ["ControllerParams", "ControllerState", "StepInfo", "initial_state", "step"]

W1_LAWS = ("output_error", "zero", "frozen")
COUPLINGS = ("lyapunov", "paper")
DISCRETIZATIONS = ("zoh", "euler")


@dataclass(frozen=True)
class ControllerParams:
    """Fixed design of the controller (gains, networks, graph, sample time).

    Parameters
    ----------
    graph : Graph
        Communication graph (A, B) of the followers and the leader.
    rho : (n,) ρ_{i,k} > 0, backstepping gains.
    tau : (n−1,) τ_{i,k} > 0 [s], first-order filter constants (26), (32), (38).
    eps : float
        ε > 0 of the tanh smoothing in (23), (24), (29), (35).
    sigma : (n,) σ-modification: σ_{i,1} for M̂_{i,1}, σ_{i,k} for Ŵ_{i,k}, k >= 2.
    gain : (n,) adaptive gains Γ_{i,k} = gain[k]·I: Γ_{i,1} for M̂_{i,1}, Γ_{i,k} for Ŵ_{i,k}.
    eta1, gamma1 : float
        η_{i,1}, γ_{i,1} of the Δ̂_{i,1} law (24).
    l_gain : (n,) observer gain l_i; A − l·cᵀ must be Hurwitz.
    delta0 : (n,) δ_{i,k,0} of Assumption 1 used in (29), (35) for k = 2..n−1
        (entries 0 and n−1 are unused).
    psi, phi : RBFLayout
        Layout of the scalar-input networks Ψ_{i,k}(y_i) and of Φ_{i,1}(ȳ_i).
    dt : float
        Sample time [s].
    w1_law : {"output_error", "zero", "frozen"}
        Ŵ_{i,1} (no law in the paper): σ-modified gradient on the output estimation
        error y_i − x̂_{i,1}; zero; or frozen at its initial value.
    w1_gain, w1_sigma : float
        Gain and leakage of the "output_error" law.
    stepn_coupling : {"lyapunov", "paper"}
        For n = 2 only: the z_{i,1} coefficient in (41), −(d_i + b_i) (consistent
        with (29) and the Lyapunov cross-term) or −1 as printed.
    discretization : {"zoh", "euler"}
    """

    graph: Graph
    rho: tuple
    tau: tuple
    eps: float
    sigma: tuple
    gain: tuple
    eta1: float
    gamma1: float
    l_gain: tuple
    delta0: tuple
    psi: RBFLayout
    phi: RBFLayout
    dt: float
    w1_law: str = "output_error"
    w1_gain: float = 1.0
    w1_sigma: float = 2.0
    stepn_coupling: str = "lyapunov"
    discretization: str = "zoh"
    _derived: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = len(self.rho)
        if n < 2:
            raise ValueError(f"controller order n = len(rho) must be >= 2, got {n}")
        for name, length in (("tau", n - 1), ("sigma", n), ("gain", n), ("l_gain", n), ("delta0", n)):
            if len(getattr(self, name)) != length:
                raise ValueError(f"{name} must have {length} entries for n = {n}, got {len(getattr(self, name))}")
        if self.w1_law not in W1_LAWS:
            raise ValueError(f"w1_law must be one of {W1_LAWS}, got {self.w1_law!r}")
        if self.stepn_coupling not in COUPLINGS:
            raise ValueError(f"stepn_coupling must be one of {COUPLINGS}, got {self.stepn_coupling!r}")
        if self.discretization not in DISCRETIZATIONS:
            raise ValueError(f"discretization must be one of {DISCRETIZATIONS}, got {self.discretization!r}")
        check_hurwitz(np.asarray(self.l_gain))
        g = self.graph
        db = g.degree + g.pinning
        idx, w = g.neighbours
        lg = np.asarray(self.l_gain, float)
        if self.discretization == "zoh":
            ad, bd = zoh_matrices(lg, self.dt)
        else:  # forward Euler of (15): x̂ + dt·(A_i x̂ + w)
            ad, bd = np.eye(n) + self.dt * observer_matrix(lg), self.dt * np.eye(n)
        fac = lambda g, c: _factors(g, c, self.dt, self.discretization)  # noqa: E731
        derived = {
            "db": db,
            "d": g.degree,
            "b": g.pinning,
            "nbr_index": idx,
            "nbr_weight": w,
            "nbr_mask": (w > 0).astype(float),
            "l": np.asarray(self.l_gain, float),
            "Ad_T": ad.T.copy(),
            "Bd_T": bd.T.copy(),
            # one-sample factors (a, c) of every leaky law x' = g·(w − c·x): x ← a·x + c'·w
            "f_M1": fac(self.gain[0], self.sigma[0]),
            "f_D1": fac(self.eta1, self.gamma1),
            "f_W": [fac(self.w1_gain, self.w1_sigma)] + [fac(self.gain[k], self.sigma[k]) for k in range(1, n)],
            "f_abar": [fac(1.0 / t, 1.0) for t in self.tau],
        }
        object.__setattr__(self, "_derived", derived)

    @property
    def order(self) -> int:
        return len(self.rho)

    @property
    def n_agents(self) -> int:
        return self.graph.n_agents


class ControllerState(NamedTuple):
    """Everything the controllers remember between samples (arrays over agents).

    xhat : (N, n) observer state x̂_i.
    W : (N, n, p) network weights Ŵ_{i,k}, k = 1..n (row k−1).
    M1 : (N, p1) weights M̂_{i,1} of Φ_{i,1}.
    Delta1 : (N,) Δ̂_{i,1}.
    abar : (N, n−1) filtered virtual controls ᾱ_{i,k}.
    """

    xhat: np.ndarray
    W: np.ndarray
    M1: np.ndarray
    Delta1: np.ndarray
    abar: np.ndarray


class StepInfo(NamedTuple):
    """Internal signals of one sample, for metrics and recordings."""

    z: np.ndarray  # (N, n) error surfaces z_{i,k}
    alpha: np.ndarray  # (N, n−1) virtual controls α_{i,k}
    abar_dot: np.ndarray  # (N, n−1) ᾱ_{i,k}'
    nn: np.ndarray  # (N, n) Ŵ_{i,k}ᵀΨ(y_i)


def _laws(p: ControllerParams, s: ControllerState, y, msg_y, msg_xhat2, y0, y0dot, init: bool):
    """Evaluate (16), (23), (29), (35), (41) at one sample.  Returns u_d and the parts."""
    dv = p._derived
    n = p.order
    idx, wgt = dv["nbr_index"], dv["nbr_weight"]
    db, b, lg = dv["db"], dv["b"], dv["l"]
    rho, tau, delta0 = p.rho, p.tau, p.delta0
    psi = scalar_basis(y, p.psi)  # Ψ_{i,k}(y_i), shared by k = 1..n
    phi = neighbour_basis(y, msg_y, idx, dv["nbr_mask"], p.phi)  # Φ_{i,1}(ȳ_i)
    nn = np.einsum("ikp,ip->ik", s.W, psi)  # Ŵ_{i,k}ᵀΨ
    xhat = s.xhat
    abar = s.abar.copy()
    z = np.empty((y.size, n))
    alpha = np.empty((y.size, n - 1))
    abar_dot = np.empty((y.size, n - 1))
    obs_err = xhat[:, 0] - y  # x̂_{i,1} − y_i, appears as l·ŷ − l·y

    # (16) local consensus error, from own output and neighbours' messages only
    z[:, 0] = db * y - (wgt * msg_y[idx]).sum(axis=1) - b * y0
    # (23) first virtual control
    th1 = np.tanh(z[:, 0] / p.eps)
    alpha[:, 0] = (
        (-(rho[0] + 0.5 * (1.0 + db)) * z[:, 0] + (wgt * msg_xhat2[idx]).sum(axis=1) + b * y0dot) / db
        - (s.M1 * phi).sum(axis=1)
        - s.Delta1 * th1
    )
    for k in range(1, n):  # k is the 0-based index of z_{i,k+1}
        if init:
            abar[:, k - 1] = alpha[:, k - 1]  # ᾱ(0) = α(0)   (26), (32), (38)
        abar_dot[:, k - 1] = (alpha[:, k - 1] - abar[:, k - 1]) / tau[k - 1]  # (26), (32), (38)
        z[:, k] = xhat[:, k] - abar[:, k - 1]  # (16)
        common = -rho[k] * z[:, k] - nn[:, k] + abar_dot[:, k - 1] + lg[k] * obs_err
        if k == 1 and (k < n - 1 or p.stepn_coupling == "lyapunov"):
            coupling = db * z[:, 0]  # (29), and (41) for n = 2 (Lyapunov-consistent)
        else:
            coupling = z[:, k - 1]  # (35), (41)
        if k < n - 1:  # (29) for k = 1, (35) for k >= 2
            robust = delta0[k] * np.tanh(z[:, k] * delta0[k] / p.eps)
            alpha[:, k] = common - coupling - robust
        else:  # (41)
            u_d = common - coupling
    return u_d, StepInfo(z, alpha, abar_dot, nn), psi, phi, th1, abar


def _factors(gain: float, leak: float, dt: float, method: str) -> tuple[float, float]:
    """(a, c) with x_{k+1} = a·x_k + c·w_k for one sample of x' = gain·(w − leak·x), w held.

    "zoh": a = e^{−gain·leak·dt}, c = (1 − a)/leak (exact); "euler": a = 1 − dt·gain·leak,
    c = dt·gain.  Without leakage (σ = 0) both are a = 1, c = dt·gain.
    """
    if method == "euler" or leak * gain == 0.0:
        return 1.0 - dt * gain * leak, dt * gain
    a = float(np.exp(-gain * leak * dt))
    return a, (1.0 - a) / leak


def _leaky(x, w, f):
    """One sample of a leaky law with factors f = (a, c) from :func:`_factors`."""
    return f[0] * x + f[1] * w


def initial_state(
    p: ControllerParams,
    xhat0: np.ndarray,
    W0: np.ndarray,
    M10: np.ndarray,
    Delta10: np.ndarray,
    y: np.ndarray,
    msg_y: np.ndarray,
    msg_xhat2: np.ndarray,
    y0: float,
    y0dot: float,
) -> ControllerState:
    """State at t0 with the filters initialised as the paper says, ᾱ(0) = α(0).  # (26)"""
    n, N = p.order, p.n_agents
    s = ControllerState(
        np.array(xhat0, float).reshape(N, n),
        np.array(W0, float).reshape(N, n, p.psi.nodes),
        np.array(M10, float).reshape(N, p.phi.nodes),
        np.array(Delta10, float).reshape(N),
        np.zeros((N, n - 1)),
    )
    if p.w1_law == "zero":
        s.W[:, 0, :] = 0.0
    *_, abar = _laws(p, s, y, msg_y, msg_xhat2, y0, y0dot, init=True)
    return s._replace(abar=abar)


def step(
    p: ControllerParams,
    s: ControllerState,
    y: np.ndarray,
    msg_y: np.ndarray,
    msg_xhat2: np.ndarray,
    y0: float,
    y0dot: float,
) -> tuple[ControllerState, np.ndarray, StepInfo]:
    """One sample of every agent's controller.

    Parameters
    ----------
    p : ControllerParams
    s : ControllerState at this sample.
    y : (N,) own measured outputs.
    msg_y, msg_xhat2 : (N,) the message (y_j, x̂_{j,2}) each agent j broadcasts;
        agent i reads only rows j ∈ N_i.
    y0, y0dot : leader output and derivative (used by the pinned agents only).

    Returns
    -------
    new_state, u_d (N,), info
    """
    u_d, info, psi, phi, th1, _ = _laws(p, s, y, msg_y, msg_xhat2, y0, y0dot, init=False)
    dv = p._derived
    db = dv["db"]
    z = info.z
    n = p.order

    # (23) M̂_{i,1}' = Γ_{i,1}[(d_i + b_i) z_{i,1} Φ_{i,1} − σ_{i,1} M̂_{i,1}]
    M1 = _leaky(s.M1, (db * z[:, 0])[:, None] * phi, dv["f_M1"])
    # (24) Δ̂_{i,1}' = η_{i,1}[(d_i + b_i) z_{i,1} tanh(z_{i,1}/ε) − γ_{i,1} Δ̂_{i,1}]
    Delta1 = _leaky(s.Delta1, db * z[:, 0] * th1, dv["f_D1"])
    W = np.empty_like(s.W)
    # (29), (35), (41): Ŵ_{i,k}' = Γ_{i,k}[z_{i,k} Ψ_{i,k} − σ_{i,k} Ŵ_{i,k}]
    for k in range(1, n):
        W[:, k] = _leaky(s.W[:, k], z[:, k, None] * psi, dv["f_W"][k])
    if p.w1_law == "output_error":  # project's choice: gradient on y_i − x̂_{i,1}
        err = y - s.xhat[:, 0]
        W[:, 0] = _leaky(s.W[:, 0], err[:, None] * psi, dv["f_W"][0])
    else:  # "zero" stays zero, "frozen" keeps its initial value
        W[:, 0] = s.W[:, 0]
    # (26), (32), (38) filters: ᾱ' = (α − ᾱ)/τ
    abar = np.empty_like(s.abar)
    for k in range(n - 1):
        abar[:, k] = _leaky(s.abar[:, k], info.alpha[:, k], dv["f_abar"][k])
    # (12)/(15) observer, x̂ ← A_d x̂ + B_d (Ŵᵀψ + l·y + b·u_d)
    w_in = info.nn + np.outer(y, dv["l"])
    w_in[:, -1] += u_d
    xhat = s.xhat @ dv["Ad_T"] + w_in @ dv["Bd_T"]
    return ControllerState(xhat, W, M1, Delta1, abar), u_d, info

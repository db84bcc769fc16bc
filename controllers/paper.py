"""The paper's controller: observer-based distributed adaptive NN backstepping, any order n >= 2.

Registered as ``controller.kind = "paper"``.  One call of :func:`step` is one sample of every
agent's controller.  Agent i reads only its own output and state, the messages it received on
its in-links (``recv[i, k] = (y_j, x̂_{j,2})`` of neighbour j in slot k) and, if pinned, the
leader's (y0, ẏ0): a non-neighbour's message never enters agent i's arithmetic.

Equations (numbers as in the paper, see docs/paper-notes.md):

- (16) z_{i,1} = Σ_j a_ij (y_i − y_j) + b_i (y_i − y0),  z_{i,k} = x̂_{i,k} − ᾱ_{i,k−1}
- (23) α_{i,1} and M̂_{i,1}';  (24) Δ̂_{i,1}'
- (26)/(32)/(38) τ_{i,k} ᾱ_{i,k}' + ᾱ_{i,k} = α_{i,k},  ᾱ_{i,k}(0) = α_{i,k}(0)
- (29) α_{i,2}, Ŵ_{i,2}';  (35) α_{i,l}, Ŵ_{i,l}' for l = 3..n−1;  (41) u_{d,i}, Ŵ_{i,n}'
- (12) the observer, with Ŵ_{i,1} handled as chosen in ``w1_law`` (the paper gives no law)

Every continuous law here is linear in its own state with inputs held over the sample,
x' = γ·(w − σ·x); ``discretization = "zoh"`` integrates each exactly under that hold (x ← a·x +
c·w with a = e^{−γσ·dt}, c = (1 − a)/σ), ``"euler"`` uses forward Euler.  The laws are written
once, as functions of one agent's scalars (compiled by numba, plain Python with
``NUMBA_DISABLE_JIT=1``); :func:`step` applies them to every agent.
"""

from __future__ import annotations

import math
from collections import namedtuple
from typing import Annotated, ClassVar, Literal

import msgspec
import numpy as np

from arms.core.abi import BROADCAST, LEAD, STEP, failure_code
from arms.core.contracts import BuiltController, ControllerKindBase, ControllerSection
from arms.core.jit import entry, law, shaped, unowned
from arms.core.layout import Field, Layout, Packing, columns, item, part
from arms.core.section import Dimension, FieldError, doc

from .observer import check_hurwitz, lyapunov_P, observer_drive, observer_matrix, observer_update, zoh_matrices
from .rbf import RBFLayout, phi_basis, psi_basis, row_ratio

__all__ = ["PaperParams", "PaperController", "PACKING", "step", "broadcast", "rates"]

W1_LAWS = ("output_error", "zero", "frozen")
COUPLINGS = ("lyapunov", "paper")
DISCRETIZATIONS = ("zoh", "euler")
STATE_SIGNALS = ("xhat", "W", "M1", "Delta1")  # failure-code signal indices of this controller


class PaperParams(ControllerSection, tag="paper"):
    """``[controller]`` of ``kind = "paper"``: gains, networks and the choices the paper leaves open.

    Vectors have n entries (the plant's order) unless stated; a scenario that leaves them out
    takes the plant model's defaults (its example's values).
    """

    order_field: ClassVar[str] = "rho"  # its length is the controller's order n

    rho: Annotated[list[float], doc("ρ_{i,k} > 0, backstepping gains")] = []
    tau: Annotated[
        list[float], doc("τ_{i,k} > 0, first-order filter constants (26), (32), (38); n−1 entries", "s")
    ] = []
    eps: Annotated[float, doc("ε of the tanh smoothing in (23), (24), (29), (35)"), msgspec.Meta(gt=0)] = 0.001
    sigma: Annotated[list[float], doc("σ-modification: σ_{i,1} for M̂_{i,1}, σ_{i,k} for Ŵ_{i,k} (>= 0)")] = []
    gain: Annotated[list[float], doc("Γ_{i,k} = gain[k]·I: Γ_{i,1} for M̂_{i,1}, Γ_{i,k} for Ŵ_{i,k} (> 0)")] = []
    eta1: Annotated[float, doc("η_{i,1} of the Δ̂_{i,1} law (24)"), msgspec.Meta(gt=0)] = 1.5
    gamma1: Annotated[float, doc("γ_{i,1} of the Δ̂_{i,1} law (24)"), msgspec.Meta(ge=0)] = 1.2
    l_gain: Annotated[list[float], doc("observer gain l_i; A − l·cᵀ must be Hurwitz")] = []
    delta0: Annotated[list[float], doc("δ_{i,k,0} of Assumption 1, used in (29), (35) for k = 2..n−1 (>= 0)")] = []
    Q_diag: Annotated[list[float], doc("diagonal of Q_i of (13) (> 0)")] = []
    lyapunov_form: Annotated[
        Literal["eq13", "transposed"], doc("solve (13) as printed, or the transposed form the printed P satisfy")
    ] = "eq13"
    w1_law: Annotated[
        Literal["output_error", "zero", "frozen"],
        doc("Ŵ_{i,1} (no law in the paper): gradient on y − x̂_1, zero, or frozen at its initial value"),
    ] = "output_error"
    w1_gain: Annotated[float, doc("gain of the output_error law of Ŵ_{i,1}"), msgspec.Meta(ge=0)] = 1.0
    w1_sigma: Annotated[float, doc("leakage of the output_error law of Ŵ_{i,1}"), msgspec.Meta(ge=0)] = 2.0
    stepn_coupling: Annotated[
        Literal["lyapunov", "paper"],
        doc("n = 2 only: z_{i,1} coefficient in (41), −(d_i + b_i) (Lyapunov-consistent) or −1 as printed"),
    ] = "lyapunov"
    observer_input_limit: Annotated[
        float,
        doc(
            "drive the observer (12) with u_d saturated at ± this value (the torque a limited actuator gives), "
            "not u_d; 0 = off (the paper)",
            "N·m",
        ),
        msgspec.Meta(ge=0),
    ] = 0.0
    neural_networks: Annotated[
        bool,
        doc("the RBF networks Ŵ_{i,k}ᵀΨ and M̂_{i,1}ᵀΦ; false: zero and not adapted (the no-nn ablation)"),
    ] = True
    robust_terms: Annotated[
        bool,
        doc(
            "the robust terms Δ̂_{i,1}tanh(z_{i,1}/ε) of (23) and δ_{i,k,0}tanh(·) of (29), (35); "
            "false: zero and Δ̂_{i,1} not adapted (the no-robust ablation)"
        ),
    ] = True
    state_source: Annotated[
        Literal["observer", "measured"],
        doc(
            "the state the laws and messages use: x̂ of the observer (12) (output feedback), or the plant's "
            "measured x in the paper's coordinates (not output feedback; the measured-velocity ablation)"
        ),
    ] = "observer"
    oracle_pinning: Annotated[
        float,
        doc(
            "every agent hears the leader with this pinning weight instead of the graph's b_i (not distributed: "
            "the oracle; the leader's messages reach every agent through the network model); 0 = off"
        ),
        msgspec.Meta(ge=0),
    ] = 0.0
    discretization: Annotated[Literal["zoh", "euler"], doc("exact zero-order hold or forward Euler of the laws")] = (
        "zoh"
    )
    psi: Annotated[RBFLayout, doc("layout of the scalar-input networks Ψ_{i,k}(y_i)")] = RBFLayout()
    phi: Annotated[RBFLayout, doc("layout of the neighbour network Φ_{i,1}(ȳ_i)")] = RBFLayout()

    def check(self) -> None:
        n = len(self.rho)
        if n < 2:
            raise FieldError(("rho",), f"needs n >= 2 entries, got {n}")
        for name, length in (("tau", n - 1), ("sigma", n), ("gain", n), ("l_gain", n), ("delta0", n), ("Q_diag", n)):
            if len(getattr(self, name)) != length:
                raise FieldError((name,), f"needs {length} entries for n = {n} (len(rho))")
        for name, ok, rule in (
            ("rho", lambda v: v > 0, "entries > 0"),
            ("tau", lambda v: v > 0, "entries > 0"),
            ("sigma", lambda v: v >= 0, "entries >= 0"),
            ("gain", lambda v: v > 0, "entries > 0"),
            ("delta0", lambda v: v >= 0, "entries >= 0"),
            ("Q_diag", lambda v: v > 0, "entries > 0"),
        ):
            if not all(ok(v) for v in getattr(self, name)):
                raise FieldError((name,), f"must have {rule}")
        try:
            check_hurwitz(np.asarray(self.l_gain))
        except ValueError:
            eig = np.linalg.eigvals(observer_matrix(np.asarray(self.l_gain)))
            shown = ", ".join(f"{e.real:+.4g}{e.imag:+.4g}j" for e in eig)
            raise FieldError(("l_gain",), f"A - l c^T is not Hurwitz, eigenvalues {shown}") from None

    @property
    def order(self) -> int:
        return len(self.rho)

    def min_time_constant(self) -> float:
        return min(self.tau)

    def leader_pinning(self, pinning: np.ndarray) -> np.ndarray:
        """The oracle (``oracle_pinning`` > 0) hears the leader at every agent with that weight."""
        return np.full(np.shape(pinning), self.oracle_pinning) if self.oracle_pinning > 0 else pinning


# ---------------------------------------------------------------------------------------------
# The laws, for one agent
# ---------------------------------------------------------------------------------------------
@law(inline="always")
def consensus_error(y, b, y0, w, y_nbr, count):  # (16)
    """z_{i,1} = Σ_j a_ij (y_i − y_j) + b_i (y_i − y0), computed as (d_i + b_i)·y_i − Σ_j a_ij y_j − b_i y0
    from the current link weights w (a_ij) and the outputs y_nbr in the messages; returns (z_{i,1}, d_i + b_i)."""
    s = 0.0
    d = 0.0
    for k in range(count):
        s += w[k] * y_nbr[k]
        d += w[k]
    db = d + b
    return db * y - s - b * y0, db


@law
def virtual_control_1(z1, db, x2_nbr, b, y0dot, m1phi, delta1, th1, rho1):  # (23)
    """α_{i,1} = [−(ρ_{i,1} + (1 + d_i + b_i)/2) z_{i,1} + Σ_j a_ij x̂_{j,2} + b_i ẏ0]/(d_i + b_i)
    − M̂_{i,1}ᵀΦ_{i,1} − Δ̂_{i,1} tanh(z_{i,1}/ε), with x2_nbr = Σ_j a_ij x̂_{j,2}."""
    return (-(rho1 + 0.5 * (1.0 + db)) * z1 + x2_nbr + b * y0dot) / db - m1phi - delta1 * th1


@law
def filter_rate(alpha, abar, tau):  # (26), (32), (38)
    """ᾱ_{i,k}' = (α_{i,k} − ᾱ_{i,k})/τ_{i,k} of the first-order filter."""
    return (alpha - abar) / tau


@law
def _backstep(rho_k, z_k, nn_k, abar_dot, l_k, obs_err):
    """−ρ_{i,k} z_{i,k} − Ŵ_{i,k}ᵀΨ_{i,k} + ᾱ_{i,k−1}' + l_{i,k}(x̂_{i,1} − y_i), common to (29), (35), (41)."""
    return -rho_k * z_k - nn_k + abar_dot + l_k * obs_err


@law
def robust_term(z_k, delta0, eps):
    """δ_{i,k,0} tanh(z_{i,k} δ_{i,k,0}/ε) of (29), (35)."""
    return delta0 * math.tanh(z_k * delta0 / eps)


@law
def virtual_control_2(rho2, z2, z1, db, nn2, abar_dot1, l2, obs_err, delta0, eps):  # (29)
    """α_{i,2} = −ρ_{i,2}z_{i,2} − (d_i + b_i)z_{i,1} − Ŵ_{i,2}ᵀΨ_{i,2} + ᾱ_{i,1}'
    − δ_{i,2,0}tanh(z_{i,2}δ_{i,2,0}/ε) + l_{i,2}x̂_{i,1} − l_{i,2}y_i."""
    return _backstep(rho2, z2, nn2, abar_dot1, l2, obs_err) - db * z1 - robust_term(z2, delta0, eps)


@law
def virtual_control_l(rho_l, z_l, z_prev, nn_l, abar_dot, l_l, obs_err, delta0, eps):  # (35)
    """α_{i,l} = −ρ_{i,l}z_{i,l} − z_{i,l−1} − Ŵ_{i,l}ᵀΨ_{i,l} + ᾱ_{i,l−1}'
    − δ_{i,l,0}tanh(z_{i,l}δ_{i,l,0}/ε) + l_{i,l}x̂_{i,1} − l_{i,l}y_i, l = 3..n−1."""
    return _backstep(rho_l, z_l, nn_l, abar_dot, l_l, obs_err) - z_prev - robust_term(z_l, delta0, eps)


@law
def actual_control(rho_n, z_n, coupling, nn_n, abar_dot, l_n, obs_err):  # (41)
    """u_{d,i} = −ρ_{i,n}z_{i,n} − z_{i,n−1} − Ŵ_{i,n}ᵀΨ_{i,n} + l_{i,n}x̂_{i,1} − l_{i,n}y_i + ᾱ_{i,n−1}'
    (``coupling`` = z_{i,n−1}; for n = 2 the project's default is (d_i + b_i)z_{i,1})."""
    return _backstep(rho_n, z_n, nn_n, abar_dot, l_n, obs_err) - coupling


@law(inline="always")
def observer_input(ud, limit):
    """The input of the observer (12): u_d (limit = 0, the paper), or u_d saturated at ±limit, the
    torque an actuator limited to ±limit delivers (the project's ``observer_input_limit``)."""
    if limit > 0.0:
        return min(max(ud, -limit), limit)
    return ud


@law
def leaky_step(x, a, c, g, basis):
    """One sample of x' = γ·(g·basis − σ·x) with factors (a, c) of :func:`leaky_factors`:
    x ← a·x + (c·g)·basis.  Used by (23), (24), (29), (35), (41), the filters and Ŵ_{i,1}."""
    return a * x + c * g * basis


@law
def leaky_rate(x, gain, leak, g, basis):
    """The continuous-time form of :func:`leaky_step`: x' = γ·(g·basis − σ·x) (for an ODE solver)."""
    return gain * (g * basis - leak * x)


@law(inline="always")
def _leaky_update(x, a, c, g, basis, bound):
    """One sample of a leaky law over a vector, in place (:func:`leaky_step` per entry); returns
    (‖x‖ before the update, whether an entry after it is beyond ``bound`` or NaN)."""
    acc = 0.0
    bad = False
    for j in range(x.size):
        old = x[j]
        acc += old * old
        new = leaky_step(old, a, c, g, basis[j])
        x[j] = new
        bad |= not abs(new) <= bound
    return math.sqrt(acc), bad


@law
def update_Delta1(delta1, dz, th1, a, c):  # (24)
    """Δ̂_{i,1}' = η_{i,1}[(d_i + b_i) z_{i,1} tanh(z_{i,1}/ε) − γ_{i,1} Δ̂_{i,1}], one sample."""
    return leaky_step(delta1, a, c, dz, th1)


def leaky_factors(gain: float, leak: float, dt: float, method: str) -> tuple[float, float]:
    """(a, c) with x_{k+1} = a·x_k + c·w_k for one sample of x' = gain·(w − leak·x), w held.

    "zoh": a = e^{−gain·leak·dt}, c = (1 − a)/leak (exact); "euler": a = 1 − dt·gain·leak,
    c = dt·gain.  Without leakage (σ = 0) both are a = 1, c = dt·gain.
    """
    if method == "euler" or leak * gain == 0.0:
        return 1.0 - dt * gain * leak, dt * gain
    a = float(np.exp(-gain * leak * dt))
    return a, (1.0 - a) / leak


# ---------------------------------------------------------------------------------------------
# Packing: parameters into P (float64) and IP (int64), state into S (float64), by name
# ---------------------------------------------------------------------------------------------
PACKING = Packing(
    "paper",
    doc="The paper's controller and its ablations (``controllers/paper.py``).  A field named like a key of "
    "``[controller]`` holds that key's value.",
    dims=("N", "n", "p", "p1", "K"),
    header=(
        Field("w1_adapts", doc="1: Ŵ_{i,1} follows the output_error law (``w1_law``); 0: it is held"),
        Field("lyapunov", doc="1: the z_{i,1} coefficient of (41) for n = 2 is (d_i + b_i) (``stepn_coupling``)"),
        Field("measured_state", doc="1: the laws and messages use the measured x (``state_source``)"),
        Field("neural_networks", doc="``neural_networks``: 0 holds M̂_{i,1} and every Ŵ_{i,k} at zero"),
        Field("robust_terms", doc="``robust_terms``: 0 holds Δ̂_{i,1} at zero and δ_{i,k,0} = 0"),
    ),
    arrays={
        "P": Layout(
            Field("rho", "n", doc="ρ_{i,k}"),
            Field("tau", "n - 1", doc="τ_{i,k} of the filters [s]"),
            Field("eps", doc="ε"),
            Field("l_gain", "n", doc="observer gain l_i"),
            Field("delta0", "n", doc="δ_{i,k,0} (0 without the robust terms)"),
            Field("gain", "n", doc="Γ_{i,k} (continuous laws, :func:`rates`)"),
            Field("sigma", "n", doc="σ_{i,k} (continuous laws)"),
            Field("eta1", doc="η_{i,1} (continuous laws)"),
            Field("gamma1", doc="γ_{i,1} (continuous laws)"),
            Field("w1_gain", doc="gain of Ŵ_{i,1}'s law (continuous laws)"),
            Field("w1_sigma", doc="leakage of Ŵ_{i,1}'s law (continuous laws)"),
            Field("ad", "n", "n", doc="A_d of the sampled observer"),
            Field("bd", "n", "n", doc="B_d of the sampled observer"),
            Field("a_M1", doc="one sample of M̂_{i,1}' (23): x ← a·x + c·g·basis"),
            Field("c_M1"),
            Field("a_Delta1", doc="one sample of Δ̂_{i,1}' (24)"),
            Field("c_Delta1"),
            Field("a_W", "n", doc="one sample of Ŵ_{i,k}' (k = 1: the project's law; (29), (35), (41))"),
            Field("c_W", "n"),
            Field("a_filter", "n - 1", doc="one sample of the filters (26), (32), (38)"),
            Field("c_filter", "n - 1"),
            Field("psi_centres", "p", doc="centres of Ψ"),
            Field("psi_width2", doc="η² of Ψ"),
            Field("psi_kappa", doc="κ of the Ψ rows (:func:`controllers.rbf.row_ratio`)"),
            Field("phi_centres", "p1", doc="centres of Φ_{i,1}"),
            Field("phi_width2", "N", doc="η² of each agent's Φ_{i,1}"),
            Field("phi_kappa", "N", doc="κ of each agent's Φ_{i,1} row"),
            Field("max_state", doc="bound on |x̂| (``bounds.max_abs_state``)"),
            Field("max_weight", doc="bound on the weights and Δ̂_{i,1} (``bounds.max_abs_weight``)"),
            Field("observer_input_limit", doc="0: the observer is driven by u_d, as in (12)"),
        ),
        "S": Layout(
            Field("xhat", "N", "n", doc="x̂_i of the observer (12)"),
            Field("W", "N", "n", "p", doc="Ŵ_{i,k}"),
            Field("M1", "N", "p1", doc="M̂_{i,1}"),
            Field("Delta1", "N", doc="Δ̂_{i,1}"),
            Field("abar", "N", "n - 1", doc="ᾱ_{i,k}, the filtered virtual controls"),
            # scratch, overwritten at every sample and never read before written
            Field("psi", "p", doc="scratch: Ψ(y_i)"),
            Field("phi", "p1", doc="scratch: Φ_{i,1}(ȳ_i)"),
            Field("nn", "n", doc="scratch: Ŵ_{i,k}ᵀΨ"),
            Field("z", "n", doc="scratch: z_{i,k}"),
            Field("alpha", "n", doc="scratch: α_{i,k}"),
            Field("abar_dot", "n", doc="scratch: ᾱ_{i,k}'"),
            Field("drive", "n", doc="scratch: the observer's drive w"),
            Field("obs", "n", doc="scratch: the observer update's work space"),
            Field("y_nbr", "max(K, 1)", doc="scratch: the neighbours' outputs"),
            default=0.0,
        ),
        "rec": Layout(
            Field("z", "n", doc="z_{i,k} (16)"),
            Field("xhat", "n", doc="x̂_i"),
            Field("W_norm", "n", doc="‖Ŵ_{i,k}‖"),
            Field("Delta1", doc="Δ̂_{i,1}"),
            Field("M1_norm", doc="‖M̂_{i,1}‖"),
            doc="recorded per agent and sample, before the sample's update",
            allocate=False,
        ),
    },
    ints=Layout(Field("counts", "N", doc="link slots in use per agent")),
)
H, PF, SF, RF, IF = PACKING.head, PACKING.at("P"), PACKING.at("S"), PACKING.at("rec"), PACKING.at("IP")
STATE = ("xhat", "W", "M1", "Delta1", "abar")  # the state of S (the rest is scratch)
SIG = columns("PaperSignal", *STATE_SIGNALS)  # failure-code signal indices
MSG = columns("PaperMessage", "y", "xhat2")  # a message: (y_j, x̂_{j,2})

Gains = namedtuple(
    "Gains",
    "rho tau eps l_gain delta0 psi_centres psi_width2 psi_kappa phi_centres phi_width2 phi_kappa",
)
State = namedtuple("State", "xhat W M1 Delta1 abar")
Work = namedtuple("Work", "psi phi nn z alpha abar_dot y_nbr")


@law(inline="always")
def _gains(P, IP):
    """The parameters the laws of one agent read (views of P)."""
    return Gains(
        part(P, IP, PF.rho),
        part(P, IP, PF.tau),
        item(P, IP, PF.eps),
        part(P, IP, PF.l_gain),
        part(P, IP, PF.delta0),
        part(P, IP, PF.psi_centres),
        item(P, IP, PF.psi_width2),
        item(P, IP, PF.psi_kappa),
        part(P, IP, PF.phi_centres),
        part(P, IP, PF.phi_width2),
        part(P, IP, PF.phi_kappa),
    )


@law(inline="always")
def _state(S, IP):
    """The state of every agent (views of S, over the agent axis)."""
    N, n, p, p1 = IP[H.N], IP[H.n], IP[H.p], IP[H.p1]
    return State(
        shaped(part(S, IP, SF.xhat), (N, n)),
        shaped(part(S, IP, SF.W), (N, n, p)),
        shaped(part(S, IP, SF.M1), (N, p1)),
        part(S, IP, SF.Delta1),
        shaped(part(S, IP, SF.abar), (N, n - 1)),
    )


@law(inline="always")
def _work(S, IP):
    """The scratch of one agent's sample (views of S)."""
    return Work(
        part(S, IP, SF.psi),
        part(S, IP, SF.phi),
        part(S, IP, SF.nn),
        part(S, IP, SF.z),
        part(S, IP, SF.alpha),
        part(S, IP, SF.abar_dot),
        part(S, IP, SF.y_nbr),
    )


def signals(n: int) -> dict[str, int]:
    """The recorded signals per agent and sample (layout ``rec``), name -> columns."""
    return {f.name: f.size({"n": n}) for f in PACKING.layouts["rec"].fields}


@entry(BROADCAST)
def broadcast(P, IP, S, meas, sent):
    """Every agent's message (y_i, x̂_{i,2}) at this sample (before any update)."""
    N, n = IP[H.N], IP[H.n]
    measured = IP[H.measured_state] == 1
    xhat = shaped(part(S, IP, SF.xhat), (N, n))
    for i in range(N):
        sent[i, MSG.y] = meas[i, 0]
        sent[i, MSG.xhat2] = meas[i, 1] if measured else xhat[i, 1]


@law(inline="always")
def agent_laws(i, yi, cnt, recv, w_i, b_i, lead_i, pv, xhat_i, W_i, M1_i, D1_i, abar_i, lyapunov, init, work):
    """Agent i at one sample: Ψ, Φ, (16), (23), the filter rates, (29), (35), (41).

    Fills ``work`` (:class:`Work`) and returns (u_d, z_{i,1}, d_i + b_i, tanh(z_{i,1}/ε)).  With
    ``init`` it first sets ᾱ(0) = α(0), filter by filter.

    An agent that hears nobody at this sample (d_i + b_i = 0: every one of its links is down, which
    only a switching topology or link failures can cause) has no (23): it takes z_{i,1} = 0 and
    holds its virtual control, α_{i,1} = ᾱ_{i,1}, so its inner loop keeps the velocity it was last
    asked for and its step-1 adaptive laws only leak, until a link comes back.
    """
    rho, tau, eps, lg, delta0 = pv.rho, pv.tau, pv.eps, pv.l_gain, pv.delta0
    psi, phi, nn, z, alpha, abar_dot, y_nbr = work
    n = xhat_i.size
    for k in range(cnt):
        y_nbr[k] = recv[i, k, MSG.y]
    psi_basis(yi, pv.psi_centres, pv.psi_width2, pv.psi_kappa, psi)  # Ψ(y_i)
    phi_basis(yi, y_nbr, cnt, pv.phi_centres, pv.phi_width2[i], pv.phi_kappa[i], phi)  # Φ_{i,1}(ȳ_i)
    for k in range(n):
        acc = 0.0
        for j in range(psi.size):
            acc += W_i[k, j] * psi[j]
        nn[k] = acc
    z1, db = consensus_error(yi, b_i, lead_i[LEAD.y0], w_i, y_nbr, cnt)
    if db > 0.0:
        sx = 0.0
        for k in range(cnt):
            sx += w_i[k] * recv[i, k, MSG.xhat2]
        th1 = math.tanh(z1 / eps)
        mphi = 0.0
        for j in range(phi.size):
            mphi += M1_i[j] * phi[j]
        alpha[0] = virtual_control_1(z1, db, sx, b_i, lead_i[LEAD.y0dot], mphi, D1_i, th1, rho[0])
    else:  # it hears nobody (every link down): (23) is undefined; it holds its filtered virtual control
        z1, th1 = 0.0, 0.0
        alpha[0] = abar_i[0]
    z[0] = z1
    obs_err = xhat_i[0] - yi
    ud = 0.0
    for k in range(1, n):
        if init:
            abar_i[k - 1] = alpha[k - 1]  # ᾱ(0) = α(0)
        ad_k = filter_rate(alpha[k - 1], abar_i[k - 1], tau[k - 1])
        abar_dot[k - 1] = ad_k
        zk = xhat_i[k] - abar_i[k - 1]  # z_{i,k} of (16)
        z[k] = zk
        if k < n - 1:
            if k == 1:
                alpha[k] = virtual_control_2(rho[k], zk, z1, db, nn[k], ad_k, lg[k], obs_err, delta0[k], eps)
            else:
                alpha[k] = virtual_control_l(rho[k], zk, z[k - 1], nn[k], ad_k, lg[k], obs_err, delta0[k], eps)
        else:
            coupling = db * z1 if (k == 1 and lyapunov) else z[k - 1]
            ud = actual_control(rho[k], zk, coupling, nn[k], ad_k, lg[k], obs_err)
    return ud, z1, db, th1


SAMPLED, RATES = 0, 1  # what _sample does with the laws: one sample of each, or their rates


@law(inline="always")
def adaptive_law(mode, x, dx, a, c, gain, leak, g, basis, bound):
    """One adaptive law x' = gain·(g·basis − leak·x) over a vector: SAMPLED, one sample in place
    (:func:`leaky_step` per entry; returns (‖x‖ before, whether an entry after it is beyond
    ``bound`` or NaN)); RATES, its rate into ``dx`` (returns (0, False))."""
    if mode == SAMPLED:
        return _leaky_update(x, a, c, g, basis, bound)
    for j in range(x.size):
        dx[j] = leaky_rate(x[j], gain, leak, g, basis[j])
    return 0.0, False


@law(inline="always")
def update_M1(mode, m1, dm1, phi, dz, a, c, gain, leak, bound):  # (23)
    """M̂_{i,1}' = Γ_{i,1}[(d_i + b_i) z_{i,1} Φ_{i,1} − σ_{i,1} M̂_{i,1}] (dz = (d_i + b_i) z_{i,1}):
    one sample in place, or its rate (:func:`adaptive_law`)."""
    return adaptive_law(mode, m1, dm1, a, c, gain, leak, dz, phi, bound)


@law(inline="always")
def update_W(mode, w_k, dw_k, psi, drive, a, c, gain, leak, bound):  # (29), (35), (41)
    """Ŵ_{i,k}' = Γ_{i,k}[z_{i,k} Ψ_{i,k} − σ_{i,k} Ŵ_{i,k}] (drive z_{i,k}; for Ŵ_{i,1} the project's
    law drives it by y_i − x̂_{i,1}): one sample in place, or its rate (:func:`adaptive_law`)."""
    return adaptive_law(mode, w_k, dw_k, a, c, gain, leak, drive, psi, bound)


@law(inline="always")
def _sample(mode, P, IP, S, dS, t, meas, recv, w, b, lead, u_d, rec, init):
    """Every agent at one sample: the laws (16)–(41), then each adaptive law, the filters and the
    observer (12) either advanced one sample (``mode = SAMPLED``, the controller's step) or their
    rates written into ``dS`` (``mode = RATES``, the continuous-time laws).  Each law is written
    once, here; the two modes differ only in what is done with it."""
    N, n, p = IP[H.N], IP[H.n], IP[H.p]
    w1_adapts, lyapunov = IP[H.w1_adapts] == 1, IP[H.lyapunov] == 1
    measured = IP[H.measured_state] == 1
    nn_on, robust_on = IP[H.neural_networks] == 1, IP[H.robust_terms] == 1
    counts = part(IP, IP, IF.counts)
    pv = _gains(P, IP)
    lg, gain, sigma = pv.l_gain, part(P, IP, PF.gain), part(P, IP, PF.sigma)
    ad, bd = shaped(part(P, IP, PF.ad), (n, n)), shaped(part(P, IP, PF.bd), (n, n))
    a_W, c_W = part(P, IP, PF.a_W), part(P, IP, PF.c_W)
    a_f, c_f = part(P, IP, PF.a_filter), part(P, IP, PF.c_filter)
    a_M1, c_M1 = item(P, IP, PF.a_M1), item(P, IP, PF.c_M1)
    a_D1, c_D1 = item(P, IP, PF.a_Delta1), item(P, IP, PF.c_Delta1)
    max_state, max_weight = item(P, IP, PF.max_state), item(P, IP, PF.max_weight)
    limit = item(P, IP, PF.observer_input_limit)
    xhat, W, M1, D1, abar = _state(S, IP)
    dxhat, dW, dM1, dD1, dabar = _state(dS, IP)
    work = _work(S, IP)
    psi, phi, nn, z, alpha, abar_dot = work.psi, work.phi, work.nn, work.z, work.alpha, work.abar_dot
    wv, obs = part(S, IP, SF.drive), part(S, IP, SF.obs)
    code = 0
    for i in range(N):
        yi = meas[i, 0]
        xh, Wi = xhat[i], W[i]
        xl = meas[i] if measured else xh  # the state the laws use: x̂ (12), or x measured (an ablation)
        bi = b[i]  # the network's pinning: the oracle's leader_pinning hears the leader at every agent
        ud, z1, db, th1 = agent_laws(
            i, yi, counts[i], recv, w[i], bi, lead[i], pv, xl, Wi, M1[i], D1[i], abar[i], lyapunov, init, work
        )
        if init:
            continue
        u_d[i] = ud
        sampled = mode == SAMPLED
        r = rec[i]  # recorded: the state that computed u_d (the norms are taken inside the updates, before them)
        w_rec = part(r, IP, RF.W_norm)
        if sampled:
            z_rec, x_rec = part(r, IP, RF.z), part(r, IP, RF.xhat)
            for k in range(n):
                z_rec[k] = z[k]
                x_rec[k] = xh[k]
        # the adaptive laws: (23) M̂_{i,1}, (24) Δ̂_{i,1}, then Ŵ_{i,k}
        dz = db * z1
        m_on = 1.0 if nn_on else 0.0
        norm_m1, bad_m1 = update_M1(mode, M1[i], dM1[i], phi, dz, a_M1, c_M1, m_on * gain[0], sigma[0], max_weight)
        if sampled:
            r[IP[RF.Delta1]] = D1[i]
            D1[i] = update_Delta1(D1[i], dz, th1, a_D1, c_D1)
            r[IP[RF.M1_norm]] = norm_m1
        else:
            d_on = 1.0 if robust_on else 0.0
            dD1[i] = leaky_rate(D1[i], d_on * item(P, IP, PF.eta1), item(P, IP, PF.gamma1), dz, th1)  # (24)
        bad_w = False
        for k in range(
            n
        ):  # Ŵ_{i,k}, k >= 2: (29), (35), (41); Ŵ_{i,1}: the project's law (gradient on y_i − x̂_{i,1}), or held
            if k == 0 and not w1_adapts:
                if sampled:
                    acc = 0.0
                    for j in range(p):
                        acc += Wi[0, j] * Wi[0, j]
                        bad_w |= not abs(Wi[0, j]) <= max_weight
                    w_rec[0] = math.sqrt(acc)
                else:
                    for j in range(p):
                        dW[i, 0, j] = 0.0
                continue
            if k == 0:
                drive, g_k, s_k = yi - xh[0], item(P, IP, PF.w1_gain), item(P, IP, PF.w1_sigma)
            else:
                drive, g_k, s_k = z[k], gain[k], sigma[k]
            norm_k, bad_k = update_W(mode, Wi[k], dW[i, k], psi, drive, a_W[k], c_W[k], m_on * g_k, s_k, max_weight)
            if sampled:
                w_rec[k] = norm_k
                bad_w |= bad_k
        for k in range(n - 1):  # filters (26), (32), (38): ᾱ' = (α − ᾱ)/τ
            if sampled:
                abar[i, k] = leaky_step(abar[i, k], a_f[k], c_f[k], alpha[k], 1.0)
            else:
                dabar[i, k] = abar_dot[k]
        # observer (12): x̂ ← A_d x̂ + B_d w, or x̂' = A_i x̂ + w
        observer_drive(nn, lg, yi, observer_input(ud, limit), wv)
        if sampled:
            observer_update(ad, bd, xh, wv, obs)
        else:
            for k in range(n):
                dxhat[i, k] = (xh[k + 1] if k < n - 1 else 0.0) - lg[k] * xh[0] + wv[k]
        if sampled and code == 0:  # "not <=" also catches NaN; the order: x̂, Ŵ, M̂_1, Δ̂_1
            bad_x = False
            for k in range(n):
                bad_x |= not abs(xh[k]) <= max_state
            if bad_x:
                code = failure_code(i, SIG.xhat)
            elif bad_w:
                code = failure_code(i, SIG.W)
            elif bad_m1:
                code = failure_code(i, SIG.M1)
            elif not abs(D1[i]) <= max_weight:
                code = failure_code(i, SIG.Delta1)
    return code


@entry(STEP)
def step(P, IP, S, t, meas, recv, age, w, b, lead, u_d, rec, init):
    """One sample of every agent's controller: (16)–(41), the adaptive laws and the observer (12)."""
    # the loop holds every array for the call: no reference counting inside (see arms.core.jit.unowned)
    P, IP, S, meas, recv, w, b, lead, u_d, rec = unowned((P, IP, S, meas, recv, w, b, lead, u_d, rec))
    return _sample(SAMPLED, P, IP, S, S, t, meas, recv, w, b, lead, u_d, rec, init)


@law
def rates(P, IP, S, meas, recv, w, b, lead, u_d, dS):
    """The continuous-time laws: u_d and dS/dt (the state fields of S's layout) of every agent, for an
    ODE solver (the benchmark's closed loop in ``solve_ivp``).  The same laws as :func:`step`."""
    _sample(RATES, P, IP, S, dS, 0.0, meas, recv, w, b, lead, u_d, u_d.reshape((u_d.size, 1)), 0)


# ---------------------------------------------------------------------------------------------
# The registered controller kind
# ---------------------------------------------------------------------------------------------
class PaperController(ControllerKindBase):
    """``controller.kind = "paper"``: builds P, IP, S for a run (:data:`PACKING`)."""

    name = "paper"
    Params = PaperParams
    defaults_from = "paper"  # the plant model's gains for this kind (its ablations share the paper's)
    state_signals = STATE_SIGNALS
    estimate = "xhat"  # recorded signal holding the estimate of x (observer-error metrics)

    def message_size(self, order: int) -> int:
        return len(MSG)  # (y_j, x̂_{j,2})

    def message_derivatives(self, order: int) -> tuple[int, ...]:
        """y_j's derivative is x̂_{j,2} (x_{j,2} = ẏ_j in the form (9)); x̂_{j,2}'s is not sent."""
        out = [-1] * len(MSG)
        out[MSG.y] = MSG.xhat2
        return tuple(out)

    def signals(self, order: int) -> dict[str, int]:
        return signals(order)

    def tuning_space(self, order: int, dt: float) -> list:
        """The design parameters ``arms tune`` searches, with their ranges (docs/design.md).

        One ρ per step k (the same for every agent), the observer as one bandwidth ω (poles of
        A − l·cᵀ all at −ω, l_k = C(n, k)·ω^k), one τ for every filter (never below dt), and one
        value each of ε, σ (all σ_{i,k}), Γ (all Γ_{i,k}), η_1 and γ_1: the parameters Remark 4
        names.
        """
        dims = [Dimension(f"rho{k}", 1.0, 300.0, meaning=f"ρ_{{i,{k}}}") for k in range(1, order + 1)]
        dims += [
            Dimension("observer_bandwidth", 1.0, 80.0, meaning="ω: observer poles at −ω"),
            Dimension("tau", max(dt, 1e-3), 0.05, meaning="τ_{i,k} of the DSC filters"),
            Dimension("eps", 1e-3, 0.2, meaning="ε of the tanh terms"),
            Dimension("sigma", 0.05, 10.0, meaning="σ_{i,k} leakage"),
            Dimension("gain", 0.1, 20.0, meaning="Γ_{i,k} = gain·I"),
            Dimension("eta1", 0.5, 20.0, meaning="η_{i,1}"),
            Dimension("gamma1", 0.05, 5.0, meaning="γ_{i,1}"),
        ]
        return dims

    def tuning_sets(self, values: dict, order: int) -> list[str]:
        """Scenario overrides (``--set`` strings) for a point of :meth:`tuning_space`."""
        w = float(values["observer_bandwidth"])
        l_gain = [math.comb(order, k) * w**k for k in range(1, order + 1)]  # (s + ω)^n
        rho = [float(values[f"rho{k}"]) for k in range(1, order + 1)]
        fmt = lambda v: "[" + ", ".join(repr(float(x)) for x in v) + "]"  # noqa: E731
        return [
            f"controller.rho={fmt(rho)}",
            f"controller.l_gain={fmt(l_gain)}",
            f"controller.tau={fmt([values['tau']] * (order - 1))}",
            f"controller.eps={float(values['eps'])!r}",
            f"controller.sigma={fmt([values['sigma']] * order)}",
            f"controller.gain={fmt([values['gain']] * order)}",
            f"controller.eta1={float(values['eta1'])!r}",
            f"controller.gamma1={float(values['gamma1'])!r}",
        ]

    def entries(self):
        return broadcast, step

    def build(self, prm: PaperParams, setup) -> BuiltController:
        """Pack ``prm`` for ``setup`` (a :class:`arms.core.contracts.ControllerSetup`) and draw the initial state."""
        N, n, dt = setup.n_agents, prm.order, setup.dt
        if n != setup.order:
            raise FieldError(("rho",), f"has {n} entries but the plant has order n = {setup.order}")
        p, p1 = int(prm.psi.nodes), int(prm.phi.nodes)
        lg = np.asarray(prm.l_gain, float)
        if prm.discretization == "zoh":
            ad, bd = zoh_matrices(lg, dt)
        else:  # forward Euler of (15): x̂ + dt·(A_i x̂ + w)
            ad, bd = np.eye(n) + dt * observer_matrix(lg), dt * np.eye(n)
        method = prm.discretization
        frozen = (1.0, 0.0)  # x ← 1·x + 0: a law switched off keeps its (zero) state
        f_M1 = leaky_factors(prm.gain[0], prm.sigma[0], dt, method) if prm.neural_networks else frozen
        f_D1 = leaky_factors(prm.eta1, prm.gamma1, dt, method) if prm.robust_terms else frozen
        f_W = [leaky_factors(prm.w1_gain, prm.w1_sigma, dt, method)]
        f_W += [leaky_factors(prm.gain[k], prm.sigma[k], dt, method) for k in range(1, n)]
        if not prm.neural_networks:  # the no-nn ablation: M̂_1 and every Ŵ_k zero, not adapted
            f_W = [frozen] * n
        f_filter = [leaky_factors(1.0 / t, 1.0, dt, method) for t in prm.tau]
        counts = np.asarray(setup.nbr_count, np.int64)
        psi_w2 = float(prm.psi.width**2)
        phi_w2 = prm.phi.width2(1.0 + counts)
        packed = PACKING.build(
            {"N": N, "n": n, "p": p, "p1": p1, "K": max(int(setup.n_slots), 1)},
            source=prm,
            header={
                "w1_adapts": prm.w1_law == "output_error",
                "lyapunov": prm.stepn_coupling == "lyapunov",
                "measured_state": prm.state_source == "measured",
            },
            P={
                "delta0": list(prm.delta0) if prm.robust_terms else [0.0] * n,  # the no-robust ablation: δ0 = 0
                "ad": ad,
                "bd": bd,
                "a_M1": f_M1[0],
                "c_M1": f_M1[1],
                "a_Delta1": f_D1[0],
                "c_Delta1": f_D1[1],
                "a_W": [f[0] for f in f_W],
                "c_W": [f[1] for f in f_W],
                "a_filter": [f[0] for f in f_filter],
                "c_filter": [f[1] for f in f_filter],
                "psi_centres": prm.psi.centres,
                "psi_width2": psi_w2,
                "psi_kappa": row_ratio(1.0, prm.psi.centres, psi_w2),
                "phi_centres": prm.phi.centres,
                "phi_width2": phi_w2,
                "phi_kappa": [row_ratio(1.0 + c, prm.phi.centres, w2) for c, w2 in zip(counts, phi_w2, strict=True)],
                "max_state": setup.bounds.max_abs_state,
                "max_weight": setup.bounds.max_abs_weight,
            },
            IP={"counts": counts},
        )
        views = packed.views("S")
        state = {name: views[name] for name in STATE}
        # initial conditions (Sect. 4): Ŵ_i(0), M̂_{i,1}(0) ~ N(0, std²), Δ̂_{i,1}(0) = |N(0, std²)|
        init = setup.initial
        state["W"][...] = setup.rng.normal(0.0, init.W_std, size=(N, n, p))
        state["M1"][...] = setup.rng.normal(0.0, init.M1_std, size=(N, p1))
        state["Delta1"][...] = np.abs(setup.rng.normal(0.0, init.Delta1_std, size=N))
        if prm.w1_law == "zero":
            state["W"][:, 0, :] = 0.0
        if not prm.neural_networks:
            state["W"][...] = 0.0
            state["M1"][...] = 0.0
        if not prm.robust_terms:
            state["Delta1"][...] = 0.0
        setup.initial_estimate(state["xhat"])
        return BuiltController.of(self, packed, state, signals(n), message_size=len(MSG))

    def metrics(self, prm: PaperParams) -> dict:
        """Extra entries of metrics.json: the P of (13) for the run's l and Q."""
        return {"lyapunov_P": lyapunov_P(np.asarray(prm.l_gain), np.diag(prm.Q_diag), prm.lyapunov_form).tolist()}

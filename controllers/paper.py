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
from typing import Annotated, ClassVar, Literal

import msgspec
import numpy as np

from ._jit import entry, law, shaped, unowned
from .abi import BROADCAST, STEP, failure_code
from .built import BuiltController
from .observer import check_hurwitz, observer_drive, observer_matrix, observer_update, zoh_matrices
from .rbf import RBFLayout, phi_basis, psi_basis, row_ratio
from .section import ControllerSection, FieldError, doc

__all__ = ["PaperParams", "PaperController", "step", "broadcast"]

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
            "the oracle; needs network.model = ideal); 0 = off"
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


@law(inline="always")
def update_M1(m1, phi, dz, a, c, bound):  # (23)
    """M̂_{i,1}' = Γ_{i,1}[(d_i + b_i) z_{i,1} Φ_{i,1} − σ_{i,1} M̂_{i,1}], one sample, in place
    (dz = (d_i + b_i) z_{i,1}); returns (‖M̂_{i,1}‖ before, whether an entry is beyond ``bound``)."""
    return _leaky_update(m1, a, c, dz, phi, bound)


@law
def update_Delta1(delta1, dz, th1, a, c):  # (24)
    """Δ̂_{i,1}' = η_{i,1}[(d_i + b_i) z_{i,1} tanh(z_{i,1}/ε) − γ_{i,1} Δ̂_{i,1}], one sample."""
    return leaky_step(delta1, a, c, dz, th1)


@law(inline="always")
def update_W(w_k, psi, z_k, a, c, bound):  # (29), (35), (41)
    """Ŵ_{i,k}' = Γ_{i,k}[z_{i,k} Ψ_{i,k} − σ_{i,k} Ŵ_{i,k}], one sample, in place; returns
    (‖Ŵ_{i,k}‖ before, whether an entry is beyond ``bound``)."""
    return _leaky_update(w_k, a, c, z_k, psi, bound)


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
# Packing: parameters into P (float64) and IP (int64), state into S (float64)
# ---------------------------------------------------------------------------------------------
HEADER = 16  # IP[0:16]: sizes and switches; IP[16:16+N]: neighbour counts


@law(inline="always")
def _p_offsets(N, n, p, p1):
    o_rho = 0
    o_tau = o_rho + n
    o_eps = o_tau + n - 1
    o_l = o_eps + 1
    o_d0 = o_l + n
    o_ad = o_d0 + n
    o_bd = o_ad + n * n
    o_fac = o_bd + n * n
    nf = 2 + n + n - 1
    o_psic = o_fac + 2 * nf
    o_psiw = o_psic + p
    o_phic = o_psiw + 1
    o_phiw = o_phic + p1
    o_bnd = o_phiw + N
    o_kap = o_bnd + 2
    o_olim = o_kap + 1 + N
    o_orc = o_olim + 1
    end = o_orc + 1
    return (
        o_rho,
        o_tau,
        o_eps,
        o_l,
        o_d0,
        o_ad,
        o_bd,
        o_fac,
        o_psic,
        o_psiw,
        o_phic,
        o_phiw,
        o_bnd,
        o_kap,
        o_olim,
        o_orc,
        end,
    )


@law(inline="always")
def _s_offsets(N, n, p, p1):
    o_xhat = 0
    o_w = o_xhat + N * n
    o_m1 = o_w + N * n * p
    o_d1 = o_m1 + N * p1
    o_abar = o_d1 + N
    end = o_abar + N * (n - 1)
    return o_xhat, o_w, o_m1, o_d1, o_abar, end


@law(inline="always")
def _views(P, IP, S):
    N, n, p, p1 = IP[0], IP[1], IP[2], IP[3]
    o = _p_offsets(N, n, p, p1)
    nf = 2 + n + n - 1
    pv = (
        P[o[0] : o[0] + n],  # rho
        P[o[1] : o[1] + n - 1],  # tau
        P[o[2]],  # eps
        P[o[3] : o[3] + n],  # l
        P[o[4] : o[4] + n],  # delta0
        shaped(P[o[5] : o[5] + n * n], (n, n)),  # A_d
        shaped(P[o[6] : o[6] + n * n], (n, n)),  # B_d
        shaped(P[o[7] : o[7] + 2 * nf], (nf, 2)),  # leaky factors
        P[o[8] : o[8] + p],  # psi centres
        P[o[9]],  # psi width²
        P[o[10] : o[10] + p1],  # phi centres
        P[o[11] : o[11] + N],  # phi width² per agent
        P[o[12]],  # bound on x̂
        P[o[12] + 1],  # bound on weights
        P[o[13]],  # κ of the Ψ rows
        P[o[13] + 1 : o[13] + 1 + N],  # κ of each agent's Φ row
        P[o[14]],  # observer_input_limit (0: the observer is driven by u_d, as in (12))
        P[o[15]],  # oracle_pinning (0: the graph's b_i)
    )
    s = _s_offsets(N, n, p, p1)
    sv = (
        shaped(S[s[0] : s[1]], (N, n)),  # x̂
        shaped(S[s[1] : s[2]], (N, n, p)),  # Ŵ
        shaped(S[s[2] : s[3]], (N, p1)),  # M̂_1
        S[s[3] : s[4]],  # Δ̂_1
        shaped(S[s[4] : s[5]], (N, n - 1)),  # ᾱ
    )
    return pv, sv


# recorded per agent and sample: z (n), x̂ (n), ‖Ŵ_k‖ (n), Δ̂_1, ‖M̂_1‖ — before the update
def signals(n: int) -> dict[str, int]:
    return {"z": n, "xhat": n, "W_norm": n, "Delta1": 1, "M1_norm": 1}


@entry(BROADCAST)
def broadcast(P, IP, S, meas, sent):
    """Every agent's message (y_i, x̂_{i,2}) at this sample (before any update)."""
    N, n = IP[0], IP[1]
    measured = IP[7] == 1
    for i in range(N):
        sent[i, 0] = meas[i, 0]
        sent[i, 1] = meas[i, 1] if measured else S[i * n + 1]


@law(inline="always")
def agent_laws(i, yi, cnt, recv, w_i, b_i, lead_i, pv, xhat_i, W_i, M1_i, D1_i, abar_i, lyapunov, init, work):
    """Agent i at one sample: Ψ, Φ, (16), (23), the filter rates, (29), (35), (41).

    Fills ``work`` = (psi, phi, nn, z, alpha, abar_dot, y_nbr) and returns (u_d, z_{i,1}, d_i + b_i,
    tanh(z_{i,1}/ε)).  With ``init`` it first sets ᾱ(0) = α(0), filter by filter.

    An agent that hears nobody at this sample (d_i + b_i = 0: every one of its links is down, which
    only a switching topology or link failures can cause) has no (23): it takes z_{i,1} = 0 and
    holds its virtual control, α_{i,1} = ᾱ_{i,1}, so its inner loop keeps the velocity it was last
    asked for and its step-1 adaptive laws only leak, until a link comes back.
    """
    rho, tau, eps, lg, delta0 = pv[0], pv[1], pv[2], pv[3], pv[4]
    psi_c, psi_w2, phi_c, phi_w2, psi_k, phi_k = pv[8], pv[9], pv[10], pv[11], pv[14], pv[15]
    psi, phi, nn, z, alpha, abar_dot, y_nbr = work
    n = xhat_i.size
    for k in range(cnt):
        y_nbr[k] = recv[i, k, 0]
    psi_basis(yi, psi_c, psi_w2, psi_k, psi)  # Ψ(y_i)
    phi_basis(yi, y_nbr, cnt, phi_c, phi_w2[i], phi_k[i], phi)  # Φ_{i,1}(ȳ_i)
    for k in range(n):
        acc = 0.0
        for j in range(psi.size):
            acc += W_i[k, j] * psi[j]
        nn[k] = acc
    z1, db = consensus_error(yi, b_i, lead_i[0], w_i, y_nbr, cnt)
    if db > 0.0:
        sx = 0.0
        for k in range(cnt):
            sx += w_i[k] * recv[i, k, 1]
        th1 = math.tanh(z1 / eps)
        mphi = 0.0
        for j in range(phi.size):
            mphi += M1_i[j] * phi[j]
        alpha[0] = virtual_control_1(z1, db, sx, b_i, lead_i[1], mphi, D1_i, th1, rho[0])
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


@law
def scratch_size(n, p, p1, K):
    """Length of the scratch tail of S: Ψ, Φ, Ŵᵀ Ψ, z, α, ᾱ', neighbour outputs, observer drive and its work."""
    return p + p1 + 5 * n + max(K, 1) + 2 * n


@law(inline="always")
def _scratch(S, IP):
    """Views of the scratch tail of S (after the state; overwritten at every sample, never read before written)."""
    N, n, p, p1, K = IP[0], IP[1], IP[2], IP[3], IP[4]
    o = _s_offsets(N, n, p, p1)[-1]
    psi = S[o : o + p]
    o += p
    phi = S[o : o + p1]
    o += p1
    nn = S[o : o + n]
    z = S[o + n : o + 2 * n]
    alpha = S[o + 2 * n : o + 3 * n]
    abar_dot = S[o + 3 * n : o + 4 * n]
    wv = S[o + 4 * n : o + 5 * n]
    obs = S[o + 5 * n : o + 6 * n]
    y_nbr = S[o + 6 * n : o + 6 * n + max(K, 1)]
    return (psi, phi, nn, z, alpha, abar_dot, y_nbr), wv, obs


@entry(STEP)
def step(P, IP, S, t, meas, recv, age, w, b, lead, u_d, rec, init):
    """One sample of every agent's controller: (16)–(41), the adaptive laws and the observer (12)."""
    # the loop holds every array for the call: no reference counting inside (see controllers._jit.unowned)
    P, IP, S, meas, recv, w, b, lead, u_d, rec = unowned((P, IP, S, meas, recv, w, b, lead, u_d, rec))
    N, n, p = IP[0], IP[1], IP[2]
    w1_update, lyapunov, measured, oracle = IP[5] == 1, IP[6] == 1, IP[7] == 1, IP[8] == 1
    counts = IP[HEADER : HEADER + N]
    pv, sv = _views(P, IP, S)
    lg, ad, bd, fac, max_state, max_weight = pv[3], pv[5], pv[6], pv[7], pv[12], pv[13]
    xhat, W, M1, D1, abar = sv
    work, wv, obs = _scratch(S, IP)
    psi, phi, nn, z, alpha = work[0], work[1], work[2], work[3], work[4]
    code = 0
    for i in range(N):
        yi = meas[i, 0]
        xh, Wi = xhat[i], W[i]
        xl = meas[i] if measured else xh  # the state the laws use: x̂ (12), or x measured (an ablation)
        bi = pv[17] if oracle else b[i]  # the oracle hears the leader at every agent
        ud, z1, db, th1 = agent_laws(
            i, yi, counts[i], recv, w[i], bi, lead[i], pv, xl, Wi, M1[i], D1[i], abar[i], lyapunov, init, work
        )
        if init:
            continue
        u_d[i] = ud
        # recorded: the state that computed u_d (the norms are taken inside the updates, before them)
        for k in range(n):
            rec[i, k] = z[k]
            rec[i, n + k] = xh[k]
        # adaptive laws, one sample each
        dz = db * z1
        norm_m1, bad_m1 = update_M1(M1[i], phi, dz, fac[0, 0], fac[0, 1], max_weight)
        rec[i, 3 * n] = D1[i]
        D1[i] = update_Delta1(D1[i], dz, th1, fac[1, 0], fac[1, 1])
        rec[i, 3 * n + 1] = norm_m1
        bad_w = False
        for k in range(n):  # Ŵ_{i,k}, k >= 2: update_W; Ŵ_{i,1}: the project's law (gradient on y_i − x̂_{i,1}), or held
            if k == 0 and not w1_update:
                acc = 0.0
                for j in range(p):
                    acc += Wi[0, j] * Wi[0, j]
                    bad_w |= not abs(Wi[0, j]) <= max_weight
                rec[i, 2 * n] = math.sqrt(acc)
            else:
                if k == 0:
                    norm_k, bad_k = _leaky_update(Wi[0], fac[2, 0], fac[2, 1], yi - xh[0], psi, max_weight)
                else:
                    norm_k, bad_k = update_W(Wi[k], psi, z[k], fac[2 + k, 0], fac[2 + k, 1], max_weight)
                rec[i, 2 * n + k] = norm_k
                bad_w |= bad_k
        for k in range(n - 1):  # filters: ᾱ' = (α − ᾱ)/τ
            abar[i, k] = leaky_step(abar[i, k], fac[2 + n + k, 0], fac[2 + n + k, 1], alpha[k], 1.0)
        # observer: x̂ ← A_d x̂ + B_d w
        observer_drive(nn, lg, yi, observer_input(ud, pv[16]), wv)
        observer_update(ad, bd, xh, wv, obs)
        if code == 0:  # "not <=" also catches NaN; the order: x̂, Ŵ, M̂_1, Δ̂_1
            bad_x = False
            for k in range(n):
                bad_x |= not abs(xh[k]) <= max_state
            if bad_x:
                code = failure_code(i, 0)
            elif bad_w:
                code = failure_code(i, 1)
            elif bad_m1:
                code = failure_code(i, 2)
            elif not abs(D1[i]) <= max_weight:
                code = failure_code(i, 3)
    return code


@law
def rates(P, IP, S, rates_table, meas, recv, w, b, lead, u_d, dS):
    """The continuous-time laws: u_d and dS/dt (layout of S) of every agent, for an ODE solver.

    ``rates_table`` (nf, 2) holds (γ, σ) of each law x' = γ·(g·basis − σ·x) in the order of the
    leaky factors.  Used by the benchmark's closed loop in ``solve_ivp``.
    """
    N, n, p, p1 = IP[0], IP[1], IP[2], IP[3]
    w1_update, lyapunov, measured, oracle = IP[5] == 1, IP[6] == 1, IP[7] == 1, IP[8] == 1
    counts = IP[HEADER : HEADER + N]
    pv, sv = _views(P, IP, S)
    lg = pv[3]
    xhat, W, M1, D1, abar = sv
    o = _s_offsets(N, n, p, p1)
    dxhat = dS[o[0] : o[1]].reshape((N, n))
    dW = dS[o[1] : o[2]].reshape((N, n, p))
    dM1 = dS[o[2] : o[3]].reshape((N, p1))
    dD1 = dS[o[3] : o[4]]
    dabar = dS[o[4] : o[5]].reshape((N, n - 1))
    work, wv, _ = _scratch(S, IP)
    psi, phi, nn, z, abar_dot = work[0], work[1], work[2], work[3], work[5]
    for i in range(N):
        yi = meas[i, 0]
        xl = meas[i] if measured else xhat[i]
        bi = pv[17] if oracle else b[i]
        ud, z1, db, th1 = agent_laws(
            i, yi, counts[i], recv, w[i], bi, lead[i], pv, xl, W[i], M1[i], D1[i], abar[i], lyapunov, 0, work
        )
        u_d[i] = ud
        g, sg = rates_table[0, 0], rates_table[0, 1]
        for j in range(p1):  # the laws of update_M1, update_Delta1, update_W in continuous time
            dM1[i, j] = leaky_rate(M1[i, j], g, sg, db * z1, phi[j])
        dD1[i] = leaky_rate(D1[i], rates_table[1, 0], rates_table[1, 1], db * z1, th1)
        for k in range(n):
            drive = (yi - xhat[i, 0]) if k == 0 else z[k]
            g, sg = rates_table[2 + k, 0], rates_table[2 + k, 1]
            for j in range(p):
                dW[i, k, j] = leaky_rate(W[i, k, j], g, sg, drive, psi[j]) if (k > 0 or w1_update) else 0.0
        for k in range(n - 1):
            dabar[i, k] = abar_dot[k]
        observer_drive(nn, lg, yi, observer_input(ud, pv[16]), wv)
        for k in range(n):  # x̂' = A_i x̂ + w
            dxhat[i, k] = (xhat[i, k + 1] if k < n - 1 else 0.0) - lg[k] * xhat[i, 0] + wv[k]


# ---------------------------------------------------------------------------------------------
# The registered controller kind
# ---------------------------------------------------------------------------------------------
class PaperController:
    """``controller.kind = "paper"``: builds P, IP, S for a run (see :mod:`controllers.abi`)."""

    name = "paper"
    Params = PaperParams
    defaults_from = "paper"  # the plant model's gains for this kind (its ablations share the paper's)
    message_size = 2  # (y_j, x̂_{j,2})
    state_signals = STATE_SIGNALS
    estimate = "xhat"  # recorded signal holding the estimate of x (observer-error metrics)

    @staticmethod
    def signals(n: int) -> dict[str, int]:
        return signals(n)

    @staticmethod
    def tuning_space(order: int, dt: float) -> list:
        """The design parameters ``arms tune`` searches, with their ranges (docs/design.md).

        One ρ per step k (the same for every agent), the observer as one bandwidth ω (poles of
        A − l·cᵀ all at −ω, l_k = C(n, k)·ω^k), one τ for every filter (never below dt), and one
        value each of ε, σ (all σ_{i,k}), Γ (all Γ_{i,k}), η_1 and γ_1: the parameters Remark 4
        names.
        """
        from .section import Dimension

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

    @staticmethod
    def tuning_sets(values: dict, order: int) -> list[str]:
        """Scenario overrides (``--set`` strings) for a point of :meth:`tuning_space`."""
        from math import comb

        w = float(values["observer_bandwidth"])
        l_gain = [comb(order, k) * w**k for k in range(1, order + 1)]  # (s + ω)^n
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

    @staticmethod
    def entries():
        return broadcast, step

    def build(self, prm: PaperParams, setup) -> BuiltController:
        """Pack ``prm`` for ``setup`` (a :class:`controllers.ControllerSetup`) and draw the initial state."""
        N, n, dt = setup.n_agents, prm.order, setup.dt
        if n != setup.order:
            raise FieldError(("rho",), f"has {n} entries but the plant has order n = {setup.order}")
        p, p1 = int(prm.psi.nodes), int(prm.phi.nodes)
        lg = np.asarray(prm.l_gain, float)
        if prm.discretization == "zoh":
            ad, bd = zoh_matrices(lg, dt)
        else:  # forward Euler of (15): x̂ + dt·(A_i x̂ + w)
            ad, bd = np.eye(n) + dt * observer_matrix(lg), dt * np.eye(n)
        fac = [leaky_factors(prm.gain[0], prm.sigma[0], dt, prm.discretization)]
        fac.append(leaky_factors(prm.eta1, prm.gamma1, dt, prm.discretization))
        fac.append(leaky_factors(prm.w1_gain, prm.w1_sigma, dt, prm.discretization))
        fac += [leaky_factors(prm.gain[k], prm.sigma[k], dt, prm.discretization) for k in range(1, n)]
        frozen = (1.0, 0.0)  # x ← 1·x + 0: a law switched off keeps its (zero) state
        if not prm.neural_networks:  # the no-nn ablation: M̂_1 and every Ŵ_k zero, not adapted
            fac[0] = frozen
            fac[2 : 2 + n] = [frozen] * n
        if not prm.robust_terms:  # the no-robust ablation: Δ̂_1 zero, not adapted (and δ0 = 0 below)
            fac[1] = frozen
        delta0 = list(prm.delta0) if prm.robust_terms else [0.0] * n
        fac += [leaky_factors(1.0 / t, 1.0, dt, prm.discretization) for t in prm.tau]
        counts = np.asarray(setup.nbr_count, np.int64)
        phi_w2 = prm.phi.width2(1.0 + counts)
        P = np.concatenate(
            [
                prm.rho,
                prm.tau,
                [prm.eps],
                lg,
                delta0,
                ad.ravel(),
                bd.ravel(),
                np.asarray(fac, float).ravel(),
                prm.psi.centres,
                [float(prm.psi.width**2)],
                prm.phi.centres,
                phi_w2,
                [setup.bounds[0], setup.bounds[2]],
                [row_ratio(1.0, prm.psi.centres, float(prm.psi.width**2))],
                [row_ratio(1.0 + c, prm.phi.centres, w2) for c, w2 in zip(counts, phi_w2, strict=True)],
                [prm.observer_input_limit],
                [prm.oracle_pinning],
            ]
        ).astype(float)
        assert P.size == _p_offsets(N, n, p, p1)[-1]
        IP = np.zeros(HEADER + N, np.int64)
        IP[:9] = [
            N,
            n,
            p,
            p1,
            max(int(setup.n_slots), 1),
            int(prm.w1_law == "output_error"),
            int(prm.stepn_coupling == "lyapunov"),
            int(prm.state_source == "measured"),
            int(prm.oracle_pinning > 0),
        ]
        IP[HEADER:] = counts
        S = np.zeros(_s_offsets(N, n, p, p1)[-1] + scratch_size(n, p, p1, int(setup.n_slots)))
        state = self.state_views(S, N, n, p, p1)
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
        if init.xhat == "measured":
            state["xhat"][:, 0] = setup.y_initial
        gains = [(prm.gain[0], prm.sigma[0]), (prm.eta1, prm.gamma1), (prm.w1_gain, prm.w1_sigma)]
        gains += [(prm.gain[k], prm.sigma[k]) for k in range(1, n)] + [(1.0 / t, 1.0) for t in prm.tau]
        return BuiltController(
            self, P, IP, S, state, signals(n), message_size=2, extra={"rates_table": np.asarray(gains, float)}
        )

    @staticmethod
    def state_views(S: np.ndarray, N: int, n: int, p: int, p1: int) -> dict[str, np.ndarray]:
        o = _s_offsets(N, n, p, p1)
        return {
            "xhat": S[o[0] : o[1]].reshape(N, n),
            "W": S[o[1] : o[2]].reshape(N, n, p),
            "M1": S[o[2] : o[3]].reshape(N, p1),
            "Delta1": S[o[3] : o[4]],
            "abar": S[o[4] : o[5]].reshape(N, n - 1),
        }

    @staticmethod
    def metrics(prm: PaperParams) -> dict:
        """Extra entries of metrics.json: the P of (13) for the run's l and Q."""
        from .observer import lyapunov_P

        return {"lyapunov_P": lyapunov_P(np.asarray(prm.l_gain), np.diag(prm.Q_diag), prm.lyapunov_form).tolist()}

"""A compiled (numba) kernel of one closed-loop sample: controller, inverse, hysteresis.

The readable reference is :mod:`controllers.backstepping` (numpy over the agent axis) with
:mod:`controllers.hysteresis`; this module computes the same equations, (16)–(41), (12),
(6)–(7) and (3)–(5), agent by agent inside one compiled function, because at N = 12 the
cost of the numpy version is the ~150 small array calls per sample, not the arithmetic
(see docs/performance.md).  The tests hold the two to 1e-10 on every signal
(``tests/test_kernel.py``).

Scope: the exact discrete inverse with m = 2 (the paper's Bouc–Wen exponent).  Other
configurations run on the numpy reference (``simulation.backend = "auto"``).

State is explicit and updated in place: the caller owns the arrays.  Messages are
broadcast before any agent updates (``msg_x2`` is a copy of x̂_{j,2} taken first), so the
in-place update is the same as the functional one.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .backstepping import ControllerParams, ControllerState
from .hysteresis import BoucWenParams

__all__ = ["KernelLoop", "supported"]

SIGNALS = ("u_d", "v", "u", "xhat", "W", "M1", "Delta1", "x")


def supported(p: ControllerParams, hc: BoucWenParams, hp: BoucWenParams, inverse: str) -> str | None:
    """None if the kernel runs this configuration, else the reason it does not."""
    if inverse != "exact":
        return "controller.inverse is not 'exact'"
    if hc.m != 2.0 or hp.m != 2.0:
        return "the kernel's closed-form Bouc–Wen flow is for m = 2"
    return None


@njit(cache=True, inline="always", error_model="numpy")
def _flow(theta0, dv, a, b):
    """Exact m = 2 flow of θ over an input travel dv (either sign); see hysteresis._flow_up_m2."""  # (4)
    s = -1.0 if dv < 0.0 else 1.0
    th = s * theta0
    mag = abs(dv)
    q = b * max(-th, 0.0)
    dv_star = math.atan(q) / b
    if mag < dv_star:
        tb = math.tan(b * mag)
        val = min((tb - q) / (1.0 + q * tb) / b, 0.0)
    else:
        w = min(max(a * max(th, 0.0), 0.0), 1.0)
        t = math.tanh(a * max(mag - dv_star, 0.0))
        val = (t + w) / (1.0 + w * t) / a
    return s * val


@njit(cache=True, inline="always", error_model="numpy")
def _f(theta, s, beta, chi):
    """f(θ, s) of (5) for m = 2."""  # (5)
    return 1.0 - s * beta * abs(theta) * theta - chi * theta * theta


@njit(cache=True, error_model="numpy")
def _inverse(theta1, v_prev, ud, r1, r2, beta, chi, a, b):
    """Exact discrete inverse (6)–(7), one agent: returns (θ1_new, v)."""  # (6), (7)
    du = ud - (r1 * v_prev + r2 * theta1)
    s = -1.0 if du * (1.0 if r1 > 0 else -1.0) < 0.0 else 1.0
    tol = 1e-15 * (abs(du) + 1.0)
    dv = du / (r1 + r2 * _f(theta1, s, beta, chi))  # Newton's first step from Δv = 0
    th = theta1
    for _ in range(60):
        th = _flow(theta1, dv, a, b)
        resid = r1 * dv + r2 * (th - theta1) - du
        if abs(resid) <= tol:
            break
        dv -= resid / (r1 + r2 * _f(th, s, beta, chi))
    return th, v_prev + dv


@njit(cache=True, error_model="numpy")
def fused_step(
    db,
    b,
    nbr_idx,
    nbr_w,
    nbr_mask,
    phi_w2,
    rho,
    tau,
    lg,
    delta0,
    eps,
    psi_c,
    psi_w2,
    phi_c,
    fac,
    ad,
    bd,
    w1_update,
    lyapunov,
    hc,
    hp,
    xhat,
    W,
    M1,
    D1,
    abar,
    inv_th,
    inv_v,
    act_th,
    act_v,
    y,
    y0,
    y0d,
    bounds,
    msg_x2,
    row,
    x,
    out_z,
    out_ud,
    out_v,
    out_u,
    out_th,
    out_d1,
    out_wn,
    out_m1n,
    out_xhat,
):
    """One sample for all agents; state arrays are updated in place.

    ``out_*`` are the loop's chunk buffers (time first); row ``row`` is written.  ``x`` is
    the plant-state buffer, checked against its bound at the same row.
    Returns 0, or 1 + signal·N + agent for the first value beyond its bound (or NaN),
    with signal indexing :data:`SIGNALS`.
    """
    N, n = xhat.shape
    p = psi_c.size
    p1 = phi_c.size
    K = nbr_idx.shape[1]
    a_c, b_c = math.sqrt(hc[2] + hc[3]), math.sqrt(hc[2] - hc[3])
    a_p, b_p = math.sqrt(hp[2] + hp[3]), math.sqrt(hp[2] - hp[3])
    for i in range(N):  # messages first: every agent broadcasts (y_j, x̂_{j,2})
        msg_x2[i] = xhat[i, 1]
    psi = np.empty(p)
    phi = np.empty(p1)
    nn = np.empty(n)
    z = np.empty(n)
    alpha = np.empty(n)
    wv = np.empty(n)
    xnew = np.empty(n)
    code = 0
    for i in range(N):
        yi = y[i]
        for j in range(p):  # Ψ(y_i)  (1)
            d = yi - psi_c[j]
            psi[j] = math.exp(-d * d / psi_w2)
        for j in range(p1):  # Φ_{i,1}(ȳ_i) with diagonal centres
            d = yi - phi_c[j]
            d2 = d * d
            for k in range(K):
                e = y[nbr_idx[i, k]] - phi_c[j]
                d2 += nbr_mask[i, k] * e * e
            phi[j] = math.exp(-d2 / phi_w2[i])
        for k in range(n):
            acc = 0.0
            for j in range(p):
                acc += W[i, k, j] * psi[j]
            nn[k] = acc
        # (16)
        sy, sx = 0.0, 0.0
        for k in range(K):
            sy += nbr_w[i, k] * y[nbr_idx[i, k]]
            sx += nbr_w[i, k] * msg_x2[nbr_idx[i, k]]
        z1 = db[i] * yi - sy - b[i] * y0
        z[0] = z1
        th1 = math.tanh(z1 / eps)
        mphi = 0.0
        for j in range(p1):
            mphi += M1[i, j] * phi[j]
        # (23)
        alpha[0] = (-(rho[0] + 0.5 * (1.0 + db[i])) * z1 + sx + b[i] * y0d) / db[i] - mphi - D1[i] * th1
        obs_err = xhat[i, 0] - yi
        ud = 0.0
        for k in range(1, n):
            ad_k = (alpha[k - 1] - abar[i, k - 1]) / tau[k - 1]  # (26), (32), (38)
            zk = xhat[i, k] - abar[i, k - 1]  # (16)
            z[k] = zk
            common = -rho[k] * zk - nn[k] + ad_k + lg[k] * obs_err
            if k == 1 and (k < n - 1 or lyapunov):
                coupling = db[i] * z1  # (29); (41) for n = 2
            else:
                coupling = z[k - 1]  # (35), (41)
            if k < n - 1:  # (29), (35)
                alpha[k] = common - coupling - delta0[k] * math.tanh(zk * delta0[k] / eps)
            else:  # (41)
                ud = common - coupling
        # outputs before the update (the state that computed u_d)
        for k in range(n):
            out_z[row, i, k] = z[k]
            out_xhat[row, i, k] = xhat[i, k]
            acc = 0.0
            for j in range(p):
                acc += W[i, k, j] * W[i, k, j]
            out_wn[row, i, k] = math.sqrt(acc)
        acc = 0.0
        for j in range(p1):
            acc += M1[i, j] * M1[i, j]
        out_m1n[row, i] = math.sqrt(acc)
        out_d1[row, i] = D1[i]
        # adaptive laws: x ← a·x + c·w   (23), (24), (29), (35), (41)
        dz = db[i] * z1
        for j in range(p1):
            M1[i, j] = fac[0, 0] * M1[i, j] + fac[0, 1] * dz * phi[j]
        D1[i] = fac[1, 0] * D1[i] + fac[1, 1] * dz * th1
        err = yi - xhat[i, 0]
        for k in range(n):
            if k == 0:
                if not w1_update:
                    continue
                g = err
            else:
                g = z[k]
            for j in range(p):
                W[i, k, j] = fac[2 + k, 0] * W[i, k, j] + fac[2 + k, 1] * g * psi[j]
        for k in range(n - 1):  # filters (26), (32), (38)
            abar[i, k] = fac[2 + n + k, 0] * abar[i, k] + fac[2 + n + k, 1] * alpha[k]
        # observer (12)/(15): x̂ ← A_d x̂ + B_d (Ŵᵀψ + l y + b u_d)
        for k in range(n):
            wv[k] = nn[k] + lg[k] * yi
        wv[n - 1] += ud
        for r in range(n):
            acc = 0.0
            for c in range(n):
                acc += ad[r, c] * xhat[i, c] + bd[r, c] * wv[c]
            xnew[r] = acc
        for r in range(n):
            xhat[i, r] = xnew[r]
        # inverse (6)–(7), then the plant-side Bouc–Wen element (3)–(5)
        th_new, v = _inverse(inv_th[i], inv_v[i], ud, hc[0], hc[1], hc[2], hc[3], a_c, b_c)
        inv_th[i] = th_new
        inv_v[i] = v
        tha = _flow(act_th[i], v - act_v[i], a_p, b_p)
        act_th[i] = tha
        act_v[i] = v
        u = hp[0] * v + hp[1] * tha
        out_ud[row, i] = ud
        out_v[row, i] = v
        out_u[row, i] = u
        out_th[row, i] = tha
        if code == 0:  # bounds; "not <=" also catches NaN
            if not abs(ud) <= bounds[1]:
                code = 1 + 0 * N + i
            elif not abs(v) <= bounds[1]:
                code = 1 + 1 * N + i
            elif not abs(u) <= bounds[1]:
                code = 1 + 2 * N + i
            else:
                for k in range(n):
                    if not abs(xhat[i, k]) <= bounds[0]:
                        code = 1 + 3 * N + i
                for k in range(n):
                    for j in range(p):
                        if code == 0 and not abs(W[i, k, j]) <= bounds[2]:
                            code = 1 + 4 * N + i
                for j in range(p1):
                    if code == 0 and not abs(M1[i, j]) <= bounds[2]:
                        code = 1 + 5 * N + i
                if code == 0 and not abs(D1[i]) <= bounds[2]:
                    code = 1 + 6 * N + i
                for k in range(n):
                    if code == 0 and not abs(x[row, i, k]) <= bounds[0]:
                        code = 1 + 7 * N + i
    return code


class KernelLoop:
    """Holds the kernel's packed parameters and in-place state for one run."""

    def __init__(
        self,
        p: ControllerParams,
        s: ControllerState,
        hc: BoucWenParams,
        hp: BoucWenParams,
        bounds: tuple[float, float, float],
    ):
        dv = p._derived
        n = p.order
        self.N, self.n = p.n_agents, n
        fac = np.array([dv["f_M1"], dv["f_D1"], *dv["f_W"], *dv["f_abar"]], float)
        q = 1.0 + dv["nbr_mask"].sum(axis=1)
        phi_w2 = (p.phi.width**2) * (q if p.phi.scale_width_with_dim else np.ones_like(q))
        self.const = (
            dv["db"].astype(float),
            dv["b"].astype(float),
            np.ascontiguousarray(dv["nbr_index"], dtype=np.int64),
            np.ascontiguousarray(dv["nbr_weight"], float),
            np.ascontiguousarray(dv["nbr_mask"], float),
            phi_w2,
            np.asarray(p.rho, float),
            np.asarray(p.tau, float),
            dv["l"],
            np.asarray(p.delta0, float),
            float(p.eps),
            p.psi.centres,
            float(p.psi.width**2),
            p.phi.centres,
            fac,
            dv["Ad_T"].T.copy(),
            dv["Bd_T"].T.copy(),
            p.w1_law == "output_error",
            p.stepn_coupling == "lyapunov",
            np.array([hc.rho1, hc.rho2, hc.beta, hc.chi, hc.m]),
            np.array([hp.rho1, hp.rho2, hp.beta, hp.chi, hp.m]),
        )
        self.xhat, self.W, self.M1 = s.xhat.copy(), s.W.copy(), s.M1.copy()
        self.D1, self.abar = s.Delta1.copy(), s.abar.copy()
        self.inv_th, self.inv_v = np.zeros(self.N), np.zeros(self.N)
        self.act_th, self.act_v = np.zeros(self.N), np.zeros(self.N)
        self.bounds = np.asarray(bounds, float)
        self.msg = np.empty(self.N)
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load from cache) the kernel on copies, so the first real sample is not slow."""
        N, n = self.N, self.n
        per_state = ("x", "z", "W_norm", "xhat")  # (N, n) per sample; the others (N,)
        outputs = (*per_state, "u_d", "v", "u", "theta", "Delta1", "M1_norm")
        scratch = {k: np.zeros((1, N, n) if k in per_state else (1, N)) for k in outputs}
        saved = [
            a.copy()
            for a in (self.xhat, self.W, self.M1, self.D1, self.abar, self.inv_th, self.inv_v, self.act_th, self.act_v)
        ]
        self.bind(scratch)
        self.step(np.zeros(N), 0.0, 0.0, 0)
        (self.xhat, self.W, self.M1, self.D1, self.abar, self.inv_th, self.inv_v, self.act_th, self.act_v) = saved
        self._args = self._outs = None

    def bind(self, buf: dict) -> None:
        """Fix the chunk buffers the kernel writes into (one tuple, built once)."""
        self._args = (
            *self.const,
            self.xhat,
            self.W,
            self.M1,
            self.D1,
            self.abar,
            self.inv_th,
            self.inv_v,
            self.act_th,
            self.act_v,
        )
        self._outs = (
            buf["x"],
            buf["z"],
            buf["u_d"],
            buf["v"],
            buf["u"],
            buf["theta"],
            buf["Delta1"],
            buf["W_norm"],
            buf["M1_norm"],
            buf["xhat"],
        )

    def step(self, y: np.ndarray, y0: float, y0d: float, j: int) -> int:
        """One sample; writes row j of the bound chunk buffers; returns the failure code."""
        return fused_step(*self._args, y, y0, y0d, self.bounds, self.msg, j, *self._outs)

    def decode(self, code: int) -> tuple[str, int]:
        """(signal, 1-based agent) of a failure code."""
        sig, agent = divmod(code - 1, self.N)
        return SIGNALS[sig], agent + 1

"""Bouc–Wen actuator hysteresis (3)–(5) and its right inverse (6)–(7).

The model is rate independent: the internal state θ depends on the path of the
input v, not on time.  Between two samples the input is taken to move
monotonically from ``v_prev`` to ``v``, so one sample is the exact flow of

    dθ/dv = f(θ, sign(Δv)),   f(θ, s) = 1 − s·β·|θ|^(m−1)·θ − χ·|θ|^m     (5)

over the interval Δv.  For m = 1 and m = 2 this flow has closed forms (linear
and tan/tanh); for other m it is integrated with ``scipy.integrate.solve_ivp``
at tight tolerances (slower, for studies only).

The right inverse is the *exact discrete inverse*: for each sample it returns the
v whose one-step update of the same map gives u = u_d to rounding error (Lemma 1).
The continuous inverse (7) discretised by forward Euler is kept beside it as a
negative control (it drives θ1 past its bound on large steps of u_d).

State is explicit: ``HysteresisState(theta, v)`` arrays over the agent axis.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.integrate import solve_ivp

__all__ = [
    "BoucWenParams",
    "HysteresisState",
    "bouc_wen_f",
    "theta_flow",
    "bouc_wen_output",
    "bouc_wen_step",
    "inverse_step",
    "inverse_step_euler",
    "inverse_rhs",
    "initial_state",
]


@dataclass(frozen=True)
class BoucWenParams:
    """Parameters of u = H(v) = ρ1·v + ρ2·θ (3)–(5).

    Parameters
    ----------
    rho1, rho2 : float
        Linear and hysteretic gains [N·m per unit of v]; same sign (ρ1·ρ2 > 0).
    beta, chi : float
        Shape parameters, β > |χ|.
    m : float
        Smoothness exponent, m >= 1.
    """

    rho1: float = 1.0
    rho2: float = 1.0
    beta: float = 1.0
    chi: float = 0.5
    m: float = 2.0

    def __post_init__(self) -> None:
        for name in ("rho1", "rho2", "beta", "chi", "m"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise ValueError(f"Bouc–Wen {name} must be finite, got {value!r}")
        if not self.beta > abs(self.chi):
            raise ValueError(f"Bouc–Wen needs beta > |chi|, got beta={self.beta}, chi={self.chi}")
        if not self.m >= 1.0:
            raise ValueError(f"Bouc–Wen needs m >= 1, got m={self.m}")
        if not self.rho1 * self.rho2 > 0.0:
            raise ValueError(f"Bouc–Wen needs rho1*rho2 > 0 (same sign), got rho1={self.rho1}, rho2={self.rho2}")

    @property
    def theta_bound(self) -> float:
        """Bound |θ| <= (1/(β+χ))^(1/m) for θ(t0) = 0."""
        return float((1.0 / (self.beta + self.chi)) ** (1.0 / self.m))


class HysteresisState(NamedTuple):
    """Explicit state of one hysteresis element per agent.

    theta : (N,) internal state θ (or θ1 for the inverse).
    v : (N,) last input v (the point the next sample's path starts from).
    """

    theta: np.ndarray
    v: np.ndarray


def initial_state(n_agents: int) -> HysteresisState:
    """θ(t0) = 0 with the actuator at rest, v = 0, before the first sample."""
    return HysteresisState(np.zeros(n_agents), np.zeros(n_agents))


def bouc_wen_f(theta: np.ndarray, s: np.ndarray, p: BoucWenParams) -> np.ndarray:
    """f(θ, v̇) of (5) with s = sign(v̇)."""  # (5)
    a = np.abs(theta)
    return 1.0 - s * p.beta * a ** (p.m - 1.0) * theta - p.chi * a**p.m


def _flow_up_m2(theta0: np.ndarray, dv: np.ndarray, p: BoucWenParams) -> np.ndarray:
    """Exact flow of dθ/dv = f(θ, +1) over dv >= 0 for m = 2.

    θ >= 0: f = 1 − a²θ² (tanh branch, a² = β + χ); θ < 0: f = 1 + b²θ² (tan branch,
    b² = β − χ) until θ reaches 0 after the travel dv* = arctan(b|θ0|)/b, then tanh.
    Both branches use addition formulas, stable near saturation.
    """
    a = np.sqrt(p.beta + p.chi)
    b = np.sqrt(p.beta - p.chi)
    q = b * np.maximum(-theta0, 0.0)  # b|θ0| on the tan branch, 0 otherwise
    dv_star = np.arctan(q) / b
    w = np.clip(a * np.maximum(theta0, 0.0), 0.0, 1.0)  # aθ0 on the tanh branch
    t = np.tanh(a * np.maximum(dv - dv_star, 0.0))
    tanh_val = (t + w) / (1.0 + w * t) / a
    tb = np.tan(b * np.minimum(dv, dv_star))
    tan_val = np.minimum((tb - q) / (1.0 + q * tb) / b, 0.0)
    return np.where(dv < dv_star, tan_val, tanh_val)


def _flow_up_m1(theta0: np.ndarray, dv: np.ndarray, p: BoucWenParams) -> np.ndarray:
    """Exact flow of dθ/dv = f(θ, +1) over dv >= 0 for m = 1 (linear pieces)."""
    a = p.beta + p.chi  # θ >= 0: f = 1 − aθ
    b = p.beta - p.chi  # θ <  0: f = 1 − bθ (> 1)
    out = np.empty_like(theta0)
    pos = theta0 >= 0.0
    out[pos] = 1.0 / a + (theta0[pos] - 1.0 / a) * np.exp(-a * dv[pos])
    neg = ~pos
    th = theta0[neg]
    dv_n = dv[neg]
    dv_star = np.log1p(-b * th) / b
    lin = 1.0 / b + (th - 1.0 / b) * np.exp(-b * np.minimum(dv_n, dv_star))
    up = (1.0 - np.exp(-a * np.maximum(dv_n - dv_star, 0.0))) / a
    out[neg] = np.where(dv_n <= dv_star, np.minimum(lin, 0.0), up)
    return out


def _flow_up_general(theta0: np.ndarray, dv: np.ndarray, p: BoucWenParams) -> np.ndarray:
    """Flow of dθ/dv = f(θ, +1) for any m by solve_ivp (rtol 1e-12)."""
    if theta0.size == 0:
        return theta0.copy()
    # Past the fixed point θ* the flow has converged to rounding: cap the travel.
    lam = p.m * (p.beta + p.chi) ** (1.0 / p.m)
    cap = np.abs(theta0) + p.theta_bound + 60.0 / lam + 60.0
    span = np.minimum(dv, cap)
    ones = np.ones_like(theta0)

    def rhs(s: float, th: np.ndarray) -> np.ndarray:
        return span * bouc_wen_f(th, ones, p)

    sol = solve_ivp(rhs, (0.0, 1.0), theta0, method="DOP853", rtol=1e-12, atol=1e-14)
    if not sol.success:  # pragma: no cover - solve_ivp reports instead of raising
        raise RuntimeError(f"Bouc–Wen flow integration failed: {sol.message}")
    # The exact flow never leaves [-max(|θ0|, θ*), max(|θ0|, θ*)]; remove the
    # integrator's overshoot of that invariant.
    lim = np.maximum(np.abs(theta0), p.theta_bound)
    return np.clip(sol.y[:, -1], -lim, lim)


def theta_flow(theta0: np.ndarray, dv: np.ndarray, p: BoucWenParams) -> np.ndarray:
    """θ after the input travels monotonically by ``dv`` from state ``theta0``.  # (4)

    Uses the odd symmetry f(−θ, −s) = f(θ, s): a decreasing input is the
    increasing flow of the mirrored state.
    """
    theta0 = np.asarray(theta0, dtype=float)
    dv = np.asarray(dv, dtype=float)
    s = np.where(dv < 0.0, -1.0, 1.0)
    th = s * theta0
    mag = np.abs(dv)
    if p.m == 2.0:
        return s * _flow_up_m2(th, mag, p)
    th, mag = np.broadcast_arrays(th, mag)
    flow = _flow_up_m1 if p.m == 1.0 else _flow_up_general
    return s * flow(th.ravel(), mag.ravel(), p).reshape(th.shape)


def bouc_wen_output(v: np.ndarray, theta: np.ndarray, p: BoucWenParams) -> np.ndarray:
    """u = ρ1·v + ρ2·θ (3)."""  # (3)
    return p.rho1 * v + p.rho2 * theta


def bouc_wen_step(p: BoucWenParams, state: HysteresisState, v: np.ndarray) -> tuple[HysteresisState, np.ndarray]:
    """Plant-side actuator: move the input to ``v`` and return (new state, u).  # (3)–(5)"""
    v = np.asarray(v, dtype=float)
    theta = theta_flow(state.theta, v - state.v, p)
    return HysteresisState(theta, v), bouc_wen_output(v, theta, p)


def inverse_step(
    p: BoucWenParams,
    state: HysteresisState,
    u_d: np.ndarray,
    *,
    rtol: float | None = None,
    max_iter: int = 60,
) -> tuple[HysteresisState, np.ndarray]:
    """Exact discrete right inverse v = H^I(u_d) (6)–(7).  # (6), (7)

    Solves, per agent, ρ1·(v_prev + Δv) + ρ2·θ_flow(θ1, Δv) = u_d for Δv.  The
    left side is monotone in Δv (du/dv = ρ1 + ρ2·f > 0 for ρ1, ρ2 > 0) and, along
    the branch sign(Δv), concave towards the root, so Newton's method started at
    Δv = 0 converges monotonically from one side.

    Returns the new inverse state (θ1, v) and v.  With the same ``p`` on the
    plant side, ``bouc_wen_step(p, state, v)`` gives u = u_d to rounding error
    (Lemma 1).
    """
    u_d = np.asarray(u_d, dtype=float)
    if rtol is None:  # closed forms are smooth to rounding; solve_ivp to its tolerance
        rtol = 1e-15 if p.m in (1.0, 2.0) else 1e-12
    theta1, v_prev = state
    du = u_d - bouc_wen_output(v_prev, theta1, p)
    s = np.where(du * np.sign(p.rho1) < 0.0, -1.0, 1.0)
    tol = rtol * (np.abs(du) + 1.0)  # the residual is of the size of Δu, whatever |u_d|
    dv = du / (p.rho1 + p.rho2 * bouc_wen_f(theta1, s, p))  # Newton's first step from Δv = 0
    for _ in range(max_iter):
        th = theta_flow(theta1, dv, p)
        resid = p.rho1 * dv + p.rho2 * (th - theta1) - du
        if np.all(np.abs(resid) <= tol):
            break
        dv = dv - resid / (p.rho1 + p.rho2 * bouc_wen_f(th, s, p))
    else:  # pragma: no cover - the monotone Newton iteration converges in a few steps
        raise RuntimeError("Bouc–Wen inverse did not converge")
    v = v_prev + dv
    return HysteresisState(th, v), v


def inverse_rhs(theta1: np.ndarray, ud_dot: np.ndarray, p: BoucWenParams):
    """Continuous inverse (7): returns (θ1', v') for given u̇_d.  # (7)"""
    s = np.sign(ud_dot / p.rho1)
    f = bouc_wen_f(theta1, s, p)
    denom = p.rho1 + p.rho2 * f
    return ud_dot * f / denom, ud_dot / denom


def inverse_step_euler(
    p: BoucWenParams, state: HysteresisState, u_d: np.ndarray, u_d_prev: np.ndarray
) -> tuple[HysteresisState, np.ndarray]:
    """(7) by forward Euler over one sample (the negative control of NOTES.md).

    Rate independence makes the step dt cancel: Δθ1 = Δu_d·f/(ρ1 + ρ2 f),
    Δv = Δu_d/(ρ1 + ρ2 f), with f evaluated at the start of the sample.
    """
    dtheta, dv = inverse_rhs(state.theta, np.asarray(u_d) - u_d_prev, p)
    v = state.v + dv
    return HysteresisState(state.theta + dtheta, v), v

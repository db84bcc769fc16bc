"""Bouc–Wen actuator hysteresis (3)–(5) and its right inverse (6)–(7).

The model is rate independent: the internal state θ depends on the path of the input v, not
on time.  Between two samples the input is taken to move monotonically from ``v_prev`` to
``v``, so one sample is the exact flow of

    dθ/dv = f(θ, sign(Δv)),   f(θ, s) = 1 − s·β·|θ|^(m−1)·θ − χ·|θ|^m     (5)

over the interval Δv.  For m = 1 and m = 2 this flow has closed forms (exponential pieces;
tan/tanh); for any other m it is integrated by ``scipy.integrate.solve_ivp`` at tight
tolerances, called from the compiled code through numba's object mode: only this stage of the
loop then runs at Python speed.

The right inverse is the *exact discrete inverse*: for each sample it returns the v whose
one-step update of the same map gives u = u_d to rounding error (Lemma 1).  The continuous
inverse (7) discretised by forward Euler is kept beside it as a negative control (it drives θ1
past its bound on large steps of u_d).

Each law is one function of scalars, compiled with numba and run as plain Python with
``NUMBA_DISABLE_JIT=1`` (:mod:`arms.core.jit`); the array functions at the end apply them
agent by agent.  Parameters may differ per agent: :class:`BoucWenParams` holds one value or one
per agent for each of ρ1, ρ2, β, χ, m.
"""

from __future__ import annotations

import math
from typing import Annotated, NamedTuple

import numpy as np
from numba import objmode

from arms.core.jit import law
from arms.core.layout import columns
from arms.core.section import FieldError, Section, doc

__all__ = [
    "BoucWenParams",
    "HysteresisState",
    "NumericalError",
    "bouc_wen_f",
    "theta_flow",
    "bouc_wen_output",
    "bouc_wen_step",
    "inverse_step",
    "inverse_step_euler",
    "inverse_rhs",
    "initial_state",
    "INVERSES",
]

INVERSES = ("exact", "euler", "none")  # the exact discrete inverse, (7) by forward Euler, v = u_d/ρ1
NEWTON_MAX_ITER = 60
PARAM_ORDER = ("rho1", "rho2", "beta", "chi", "m")
BW = columns("BoucWen", *PARAM_ORDER)  # the columns of BoucWenParams.table


class NumericalError(RuntimeError):
    """A numerical method of the hysteresis stage failed (the run stops as diverged)."""


PerAgent = float | list[float]


class BoucWenParams(Section, frozen=True):
    """Parameters of u = H(v) = ρ1·v + ρ2·θ (3)–(5), one value or one per agent each.

    Parameters
    ----------
    rho1, rho2 : float or (N,) array
        Linear and hysteretic gains [N·m per unit of v]; same sign (ρ1·ρ2 > 0).
    beta, chi : float or (N,) array
        Shape parameters, β > |χ|.
    m : float or (N,) array
        Smoothness exponent, m >= 1.
    """

    rho1: Annotated[PerAgent, doc("linear gain ρ1 (one value, or one per agent)", "N·m")] = 1.0
    rho2: Annotated[PerAgent, doc("hysteretic gain ρ2, same sign as ρ1", "N·m")] = 1.0
    beta: Annotated[PerAgent, doc("shape parameter β > |χ|")] = 1.0
    chi: Annotated[PerAgent, doc("shape parameter χ, |χ| < β")] = 0.5
    m: Annotated[PerAgent, doc("smoothness exponent m >= 1 (closed forms for 1 and 2; others by solve_ivp)")] = 2.0

    def __post_init__(self) -> None:
        for name in PARAM_ORDER:
            if not np.all(np.isfinite(np.asarray(getattr(self, name), dtype=float))):
                raise FieldError((name,), "must be a finite number")
        self.check()

    def check(self) -> None:
        r1, r2, b, c, m = (np.asarray(getattr(self, k), float) for k in PARAM_ORDER)
        if not np.all(b > np.abs(c)):
            raise FieldError(("beta", "chi"), "must satisfy beta > |chi|")
        if not np.all(m >= 1.0):
            raise FieldError(("m",), "must satisfy m >= 1")
        if not np.all(r1 * r2 > 0.0):
            raise FieldError(("rho1", "rho2"), "must satisfy rho1*rho2 > 0 (same sign)")

    @property
    def theta_bound(self) -> float | np.ndarray:
        """Bound |θ| <= (1/(β+χ))^(1/m) for θ(t0) = 0."""
        out = (1.0 / (np.asarray(self.beta, float) + self.chi)) ** (1.0 / np.asarray(self.m, float))
        return float(out) if np.ndim(out) == 0 else out

    def table(self, n_agents: int) -> np.ndarray:
        """(N, 5) rows, one per agent, for the compiled loop; the columns are :data:`BW`."""
        cols = []
        for k in PARAM_ORDER:
            v = np.asarray(getattr(self, k), float)
            if v.ndim and v.size != n_agents:
                raise FieldError((k,), f"has {v.size} entries: give one value or one per agent ({n_agents})")
            cols.append(np.broadcast_to(v, (n_agents,)))
        return np.ascontiguousarray(np.stack(cols, axis=1))

    @property
    def uniform_m(self) -> float | None:
        """The exponent m if every agent has the same, else None."""
        m = np.unique(np.asarray(self.m, float))
        return float(m[0]) if m.size == 1 else None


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


# -- the laws, one scalar at a time ----------------------------------------------------------------
@law
def bouc_wen_f(theta, s, beta, chi, m):  # (5)
    """f(θ, v̇) of (5) with s = sign(v̇)."""
    a = abs(theta)
    if m == 2.0:
        return 1.0 - s * beta * a * theta - chi * a * a
    return 1.0 - s * beta * a ** (m - 1.0) * theta - chi * a**m


@law
def bouc_wen_df(theta, s, beta, chi, m):
    """∂f/∂θ of (5): −m|θ|^(m−1)(s·β + χ·sign θ)."""
    a = abs(theta)
    sg = 1.0 if theta >= 0.0 else -1.0
    if m == 2.0:
        return -2.0 * a * (s * beta + chi * sg)
    return -m * a ** (m - 1.0) * (s * beta + chi * sg)


@law
def _tanh_pos(x):
    """tanh(x) for x >= 0 from one expm1 (−e/(2 + e), e = expm1(−2x)): the same accuracy as
    ``math.tanh``, without its branches."""
    e = math.expm1(-2.0 * x)
    return -e / (2.0 + e)


@law
def _flow_up_m2(theta0, dv, beta, chi):
    """Exact flow of dθ/dv = f(θ, +1) over dv >= 0 for m = 2.

    θ >= 0: f = 1 − a²θ² (tanh branch, a² = β + χ); θ < 0: f = 1 + b²θ² (tan branch,
    b² = β − χ) until θ reaches 0 after the travel dv* = arctan(b|θ0|)/b, then tanh.  Both
    branches use addition formulas, stable near saturation.
    """
    a = math.sqrt(beta + chi)
    dv_star = 0.0  # θ0 >= 0: on the tanh branch from the start (no tan branch to travel)
    if theta0 < 0.0:
        b = math.sqrt(beta - chi)
        q = -b * theta0  # b|θ0|
        dv_star = math.atan(q) / b
        if dv < dv_star:
            tb = math.tan(b * dv)
            return min((tb - q) / (1.0 + q * tb) / b, 0.0)
    w = min(max(a * max(theta0, 0.0), 0.0), 1.0)  # aθ0 on the tanh branch
    t = _tanh_pos(a * max(dv - dv_star, 0.0))
    return (t + w) / (1.0 + w * t) / a


@law
def _flow_up_m1(theta0, dv, beta, chi):
    """Exact flow of dθ/dv = f(θ, +1) over dv >= 0 for m = 1 (linear pieces)."""
    a = beta + chi  # θ >= 0: f = 1 − aθ
    b = beta - chi  # θ <  0: f = 1 − bθ (> 1)
    if theta0 >= 0.0:
        return 1.0 / a + (theta0 - 1.0 / a) * math.exp(-a * dv)
    dv_star = math.log1p(-b * theta0) / b
    if dv <= dv_star:
        return min(1.0 / b + (theta0 - 1.0 / b) * math.exp(-b * dv), 0.0)
    return (1.0 - math.exp(-a * (dv - dv_star))) / a


def _flow_up_general(theta0: float, dv: float, beta: float, chi: float, m: float) -> float:
    """Flow of dθ/dv = f(θ, +1) for any m by solve_ivp (DOP853, rtol 1e-13)."""
    from scipy.integrate import solve_ivp

    bound = (1.0 / (beta + chi)) ** (1.0 / m)
    # Past the fixed point θ* the flow has converged to rounding: cap the travel.
    lam = m * (beta + chi) ** (1.0 / m)
    span = min(dv, abs(theta0) + bound + 60.0 / lam + 60.0)

    def rhs(s, th):
        return span * (1.0 - beta * np.abs(th) ** (m - 1.0) * th - chi * np.abs(th) ** m)

    sol = solve_ivp(rhs, (0.0, 1.0), [theta0], method="DOP853", rtol=1e-13, atol=1e-15)
    if not sol.success:  # solve_ivp reports instead of raising
        raise NumericalError(f"Bouc–Wen flow integration failed: {sol.message}")
    # The exact flow never leaves [-max(|θ0|, θ*), max(|θ0|, θ*)]: remove the overshoot.
    lim = max(abs(theta0), bound)
    return float(min(max(sol.y[0, -1], -lim), lim))


@law
def theta_flow(theta0, dv, beta, chi, m):  # (4)
    """θ after the input travels monotonically by ``dv`` from state ``theta0``.

    Uses the odd symmetry f(−θ, −s) = f(θ, s): a decreasing input is the increasing flow of
    the mirrored state.
    """
    s = -1.0 if dv < 0.0 else 1.0
    th = s * theta0
    mag = abs(dv)
    if m == 2.0:
        return s * _flow_up_m2(th, mag, beta, chi)
    if m == 1.0:
        return s * _flow_up_m1(th, mag, beta, chi)
    with objmode(out="float64"):
        out = _flow_up_general(th, mag, beta, chi, m)
    return s * out


@law
def bouc_wen_output(v, theta, rho1, rho2):  # (3)
    """u = ρ1·v + ρ2·θ (3)."""
    return rho1 * v + rho2 * theta


@law
def inverse_newton(theta1, v_prev, u_d, rho1, rho2, beta, chi, m):  # (6), (7)
    """Exact discrete right inverse v = H^I(u_d) of one agent (6)–(7).

    Solves ρ1·(v_prev + Δv) + ρ2·θ_flow(θ1, Δv) = u_d for Δv.  The left side is monotone in Δv
    (du/dv = ρ1 + ρ2·f > 0) and, along the branch sign(Δv), concave towards the root, so Newton's
    method converges monotonically from one side.  The first step, from Δv = 0, is Halley's
    (third order): it may overshoot the root, but Newton's next step on the concave side lands
    short of it again, and converges from there; on average it saves one evaluation of the flow.  The
    residual tolerance is rounding, 1e-15·(|Δu| + 1 + |ρ2|·(1 + |θ1|)), for the closed forms (and an
    iterate whose residual stops falling within 64 times that is at the rounding floor, accepted);
    for solve_ivp it is the accuracy of its flow (residuals stall at ~1e-11: the adaptive integrator's output is not
    smooth below that), 1e-10 + 1e-13·|Δu|.

    Returns (θ1 after the sample, v, iterations); iterations > NEWTON_MAX_ITER means it failed.
    """
    du = u_d - bouc_wen_output(v_prev, theta1, rho1, rho2)
    s = -1.0 if du * (1.0 if rho1 > 0 else -1.0) < 0.0 else 1.0
    if m == 2.0 or m == 1.0:  # rounding: of Δu, and of ρ2·(θ − θ1) (θ of order 1, its ulps times ρ2)
        tol = 1e-15 * (abs(du) + 1.0 + abs(rho2) * (1.0 + abs(theta1)))
    else:
        tol = 1e-10 + 1e-13 * abs(du)
    # the first step from Δv = 0 is Halley's (θ'' = f·∂f/∂θ along the path): one flow fewer on average
    f0 = bouc_wen_f(theta1, s, beta, chi, m)
    d1 = rho1 + rho2 * f0
    d2 = rho2 * f0 * bouc_wen_df(theta1, s, beta, chi, m)
    dv = 2.0 * du * d1 / (2.0 * d1 * d1 + du * d2)
    if not dv * s > 0.0:  # a strong curvature can turn Halley's step to the other branch (or NaN): Newton's
        dv = du / d1
    th = theta1
    last = math.inf
    for it in range(NEWTON_MAX_ITER):
        th = theta_flow(theta1, dv, beta, chi, m)
        resid = rho1 * dv + rho2 * (th - theta1) - du
        if abs(resid) <= tol:
            return th, v_prev + dv, it + 1
        if abs(resid) >= last and abs(resid) <= 64.0 * tol:  # at the rounding floor: no step can do better
            return th, v_prev + dv, it + 1
        last = abs(resid)
        step = resid / (rho1 + rho2 * bouc_wen_f(th, s, beta, chi, m))
        if (dv - step) * s < 0.0:  # never leave the branch sign(Δv) = s: halve towards Δv = 0 instead
            step = 0.5 * dv
        dv -= step
    return th, v_prev + dv, NEWTON_MAX_ITER + 1


@law
def inverse_rhs(theta1, ud_dot, rho1, rho2, beta, chi, m):  # (7)
    """Continuous inverse (7): returns (θ1', v') for given u̇_d."""
    x = ud_dot / rho1
    s = 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)
    f = bouc_wen_f(theta1, s, beta, chi, m)
    denom = rho1 + rho2 * f
    return ud_dot * f / denom, ud_dot / denom


@law
def inverse_euler(theta1, v_prev, u_d, u_d_prev, rho1, rho2, beta, chi, m):
    """(7) by forward Euler over one sample (the negative control of NOTES.md).

    Rate independence makes the step dt cancel: Δθ1 = Δu_d·f/(ρ1 + ρ2 f), Δv = Δu_d/(ρ1 + ρ2 f),
    with f evaluated at the start of the sample.  Returns (θ1, v).
    """
    dtheta, dv = inverse_rhs(theta1, u_d - u_d_prev, rho1, rho2, beta, chi, m)
    return theta1 + dtheta, v_prev + dv


# -- one agent's element, from its row of the table (the loop and the array functions below) -----------
INV_EXACT, INV_EULER, INV_NONE = 0, 1, 2  # the controller-side inverse: exact (6)–(7), (7) by Euler, none


@law(inline="always")
def inverse_sample(mode, table, i, theta1, v_prev, u_d, u_d_prev):
    """Agent i's controller-side inverse over one sample: (θ1, v, Newton iterations) for ``mode``
    INV_EXACT (:func:`inverse_newton`), INV_EULER (:func:`inverse_euler`) or INV_NONE (v = u_d/ρ1)."""
    r1, r2, be, ch, m = table[i, BW.rho1], table[i, BW.rho2], table[i, BW.beta], table[i, BW.chi], table[i, BW.m]
    if mode == INV_EXACT:
        return inverse_newton(theta1, v_prev, u_d, r1, r2, be, ch, m)
    if mode == INV_EULER:
        th, v = inverse_euler(theta1, v_prev, u_d, u_d_prev, r1, r2, be, ch, m)
        return th, v, 0
    return 0.0, u_d / r1, 0


@law(inline="always")
def bouc_wen_sample(table, i, theta, v_prev, v):
    """Agent i's Bouc–Wen element over one sample: (θ, u = H(v)) from θ at v_prev (4), (3)."""
    th = theta_flow(theta, v - v_prev, table[i, BW.beta], table[i, BW.chi], table[i, BW.m])
    return th, bouc_wen_output(v, th, table[i, BW.rho1], table[i, BW.rho2])


# -- the same laws over the agent axis -------------------------------------------------------------
@law
def _bouc_wen_agents(table, theta, v_prev, v, theta_out, u_out):
    for i in range(v.size):
        theta_out[i], u_out[i] = bouc_wen_sample(table, i, theta[i], v_prev[i], v[i])


@law
def _inverse_agents(mode, table, theta1, v_prev, u_d, u_d_prev, theta_out, v_out):
    worst = 0
    for i in range(u_d.size):
        th, v, it = inverse_sample(mode, table, i, theta1[i], v_prev[i], u_d[i], u_d_prev[i])
        theta_out[i] = th
        v_out[i] = v
        worst = max(worst, it)
    return worst


def _f64(x, n: int | None = None) -> np.ndarray:
    a = np.atleast_1d(np.asarray(x, dtype=float))
    return np.ascontiguousarray(np.broadcast_to(a, (n,)) if n is not None else a)


def bouc_wen_step(p: BoucWenParams, state: HysteresisState, v: np.ndarray) -> tuple[HysteresisState, np.ndarray]:
    """Plant-side actuator of every agent: move the input to ``v``; returns (new state, u)."""
    v = _f64(v)
    n = v.size
    theta, u = np.empty(n), np.empty(n)
    _bouc_wen_agents(p.table(n), _f64(state.theta, n), _f64(state.v, n), v, theta, u)
    return HysteresisState(theta, v), u


def inverse_step(p: BoucWenParams, state: HysteresisState, u_d: np.ndarray) -> tuple[HysteresisState, np.ndarray]:
    """Exact discrete right inverse v = H^I(u_d) of every agent; returns (new state, v).

    With the same ``p`` on the plant side, ``bouc_wen_step(p, state, v)`` gives u = u_d to
    rounding error (Lemma 1).
    """
    u_d = _f64(u_d)
    n = u_d.size
    theta, v = np.empty(n), np.empty(n)
    table, th0, v0 = p.table(n), _f64(state.theta, n), _f64(state.v, n)
    if _inverse_agents(INV_EXACT, table, th0, v0, u_d, u_d, theta, v) > NEWTON_MAX_ITER:
        raise NumericalError("Bouc–Wen inverse: Newton's method did not converge")
    return HysteresisState(theta, v), v


def inverse_step_euler(
    p: BoucWenParams, state: HysteresisState, u_d: np.ndarray, u_d_prev: np.ndarray
) -> tuple[HysteresisState, np.ndarray]:
    """(7) by forward Euler for every agent; returns (new state, v)."""
    u_d = _f64(u_d)
    n = u_d.size
    theta, v = np.empty(n), np.empty(n)
    _inverse_agents(INV_EULER, p.table(n), _f64(state.theta, n), _f64(state.v, n), u_d, _f64(u_d_prev, n), theta, v)
    return HysteresisState(theta, v), v

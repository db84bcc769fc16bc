"""Bouc–Wen model (3)–(5) and its right inverse (6)–(7): Lemma 1, the bound, rate independence."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controllers import hysteresis as hy
from controllers.hysteresis import BoucWenParams

PARAMS = [
    BoucWenParams(),  # the paper's
    BoucWenParams(rho1=2.0, rho2=0.5, beta=1.5, chi=-0.7, m=2.0),
    BoucWenParams(rho1=-1.0, rho2=-2.0, beta=1.0, chi=0.5, m=2.0),  # both negative
    BoucWenParams(rho1=1.0, rho2=1.0, beta=1.0, chi=0.5, m=1.0),
    BoucWenParams(rho1=0.7, rho2=1.3, beta=2.0, chi=0.4, m=3.0),  # general m, solve_ivp path
]


def _random_path(rng, steps, n, scale):
    """A random walk with occasional huge jumps (the chattering u_d of the examples)."""
    steps_ = rng.normal(size=(steps, n)) * scale
    jumps = rng.random((steps, n)) < 0.05
    steps_[jumps] *= 1e3
    return np.cumsum(steps_, axis=0)


@pytest.mark.parametrize("p", PARAMS, ids=lambda p: f"m{p.m}-rho{p.rho1}")
def test_lemma1_exact_inverse_on_random_paths(p):
    """Lemma 1: H(H^I(u_d(t))) = u_d(t) for every sample, to <= 1e-9 (relative for huge u_d)."""
    rng = np.random.default_rng(1)
    steps = 60 if p.m not in (1.0, 2.0) else 3000  # general m: solve_ivp per agent and Newton step
    ud = _random_path(rng, steps, 8, 2.0)
    inv, act = hy.initial_state(8), hy.initial_state(8)
    worst = 0.0
    for k in range(steps):
        inv, v = hy.inverse_step(p, inv, ud[k])
        act, u = hy.bouc_wen_step(p, act, v)
        worst = max(worst, float(np.max(np.abs(u - ud[k]) / (1.0 + np.abs(ud[k]) * 1e-6))))
        np.testing.assert_allclose(act.theta, inv.theta, rtol=0, atol=1e-9)
    assert worst <= 1e-9


def test_theta_bound_holds_on_wild_paths():
    """|θ| <= (1/(β+χ))^(1/m) for θ(0) = 0 (0.8165 for the paper's parameters)."""
    for p in PARAMS:
        rng = np.random.default_rng(2)
        v = _random_path(rng, 150 if p.m == 3.0 else 4000, 6, 1.0)
        st = hy.initial_state(6)
        peak = 0.0
        for vk in v:
            st, _ = hy.bouc_wen_step(p, st, vk)
            peak = max(peak, float(np.abs(st.theta).max()))
        assert peak <= p.theta_bound * (1 + 1e-12)
        assert peak >= 0.99 * p.theta_bound  # the wild path does reach saturation
    assert BoucWenParams().theta_bound == pytest.approx(0.8164965809, abs=1e-9)


@pytest.mark.parametrize("m", [1.0, 2.0, 3.0])
def test_flow_matches_ode_in_time(m):
    """The sampled model equals solve_ivp of θ' = v'·f(θ, v') (4) for v(t) = A(t)·sin(t)
    sampled with its turning points on the grid (each sample then moves v monotonically)."""
    p = BoucWenParams(beta=1.2, chi=0.3, m=m)
    t = np.linspace(0.0, 4 * np.pi, 8 * 40 + 1)  # turning points of sin at multiples of π/2

    def v_of(t):
        return 1.5 * np.sin(t)

    def vdot(t):
        return 1.5 * np.cos(t)

    sol = solve_ivp(
        lambda s, th: vdot(s) * hy.bouc_wen_f(float(th[0]), float(np.sign(vdot(s))), p.beta, p.chi, p.m),
        (0, t[-1]),
        [0.0],
        t_eval=t,
        rtol=1e-12,
        atol=1e-14,
        max_step=1e-3,
    )
    st = hy.initial_state(1)
    theta = [0.0]
    for tk in t[1:]:
        st, _ = hy.bouc_wen_step(p, st, np.array([v_of(tk)]))
        theta.append(st.theta[0])
    np.testing.assert_allclose(np.array(theta), sol.y[0], atol=1e-8)


def test_rate_independence():
    """θ depends on the path of v, not on time: a path traversed at any speed, or with
    each monotone segment cut into many samples, gives the same θ."""
    p = BoucWenParams()
    turns = np.array([0.0, 1.5, -0.4, 2.2, -3.0, 0.7, 0.65, 4.0, -1.0])
    coarse = hy.initial_state(1)
    fine = hy.initial_state(1)
    for a, b in zip(turns[:-1], turns[1:], strict=True):
        coarse, _ = hy.bouc_wen_step(p, coarse, np.array([b]))
        # the same segment at a non-uniform speed: 0..1 mapped through s**3
        for s in np.linspace(0.0, 1.0, 200)[1:] ** 3:
            fine, _ = hy.bouc_wen_step(p, fine, np.array([a + (b - a) * s]))
        assert abs(coarse.theta[0] - fine.theta[0]) < 1e-13
    # reversing direction changes θ: the model is not a function of v alone
    st1, _ = hy.bouc_wen_step(p, hy.initial_state(1), np.array([1.0]))
    st2, _ = hy.bouc_wen_step(p, hy.bouc_wen_step(p, hy.initial_state(1), np.array([2.0]))[0], np.array([1.0]))
    assert abs(st1.theta[0] - st2.theta[0]) > 0.05


def test_general_m_path_matches_closed_forms():
    p2 = BoucWenParams(beta=1.3, chi=-0.2, m=2.0)
    p1 = BoucWenParams(beta=1.3, chi=-0.2, m=1.0)
    th0 = np.array([-0.6, -0.2, 0.0, 0.3, 0.7, 0.85])
    dv = np.array([0.05, 1.0, 3.0, 0.2, 2.0, 40.0])
    for p in (p1, p2):
        for t0, d in zip(th0 * p.theta_bound, dv, strict=True):
            closed = hy.theta_flow(t0, d, p.beta, p.chi, p.m)
            general = hy._flow_up_general(t0, d, p.beta, p.chi, p.m)
            assert general == pytest.approx(closed, abs=1e-10)


def test_continuous_inverse_eq7_agrees_with_exact_inverse():
    """(7) integrated finely in time gives the same v as the exact discrete inverse."""
    p = BoucWenParams()
    t = np.linspace(0.0, 5.0, 51)

    def ud(t):
        return 2.0 * np.sin(t) + 0.5 * t

    def uddot(t):
        return 2.0 * np.cos(t) + 0.5

    def rhs(s, z):
        return hy.inverse_rhs(z[0], uddot(s), p.rho1, p.rho2, p.beta, p.chi, p.m)

    sol = solve_ivp(rhs, (0, 5), [0.0, ud(0.0) / p.rho1], t_eval=t, rtol=1e-11, atol=1e-12, max_step=1e-3)
    st = hy.HysteresisState(np.zeros(1), np.array([ud(0.0) / p.rho1]))
    vs = [st.v[0]]
    for tk in t[1:]:
        st, v = hy.inverse_step(p, st, np.array([ud(tk)]))
        vs.append(v[0])
    # ud(t) is monotone on [0, 5]? no: 2cos t + 0.5 changes sign, so the path turns;
    # between samples the exact inverse walks straight, which misses only the tips
    assert np.max(np.abs(np.array(vs) - sol.y[1])) < 5e-3


def test_forward_euler_inverse_fails_identity():
    """Negative control (NOTES.md): forward-Euler (7) does not give H(H^I(u_d)) = u_d."""
    p = BoucWenParams()
    rng = np.random.default_rng(3)
    ud = _random_path(rng, 500, 4, 1.0)
    inv, act = hy.initial_state(4), hy.initial_state(4)
    prev = np.zeros(4)
    worst = 0.0
    for k in range(500):
        inv, v = hy.inverse_step_euler(p, inv, ud[k], prev)
        prev = ud[k]
        act, u = hy.bouc_wen_step(p, act, v)
        worst = max(worst, float(np.nanmax(np.abs(u - ud[k]))))
    assert worst > 1e-2 or not np.isfinite(worst)


@pytest.mark.parametrize(
    "kw, word",
    [
        ({"beta": 0.4, "chi": 0.5}, "beta > |chi|"),
        ({"m": 0.5}, "m >= 1"),
        ({"rho1": 1.0, "rho2": -1.0}, "rho1*rho2"),
        ({"beta": float("nan")}, "finite"),
    ],
)
def test_bad_parameters_rejected(kw, word):
    with pytest.raises(ValueError, match=word.replace("*", r"\*").replace("|", r"\|")):
        BoucWenParams(**kw)


def test_inverse_converges_at_the_rounding_floor_of_a_strong_hysteresis():
    # found by the league (example2-strong-hysteresis, seed 1, t = 5.423 s): with ρ2 = 3 the residual's
    # rounding floor (~1.05e-15) sat above a tolerance that ignored ρ2, and Newton oscillated there
    from controllers.hysteresis import NEWTON_MAX_ITER, bouc_wen_output, inverse_newton, theta_flow

    theta1, v_prev, u_d = -0.7040422538546607, -8.66449676648634, -4.681890778546848
    th, v, it = inverse_newton(theta1, v_prev, u_d, 0.3, 3.0, 1.0, 0.8, 2.0)
    assert it <= NEWTON_MAX_ITER
    assert abs(bouc_wen_output(v, theta_flow(theta1, v - v_prev, 1.0, 0.8, 2.0), 0.3, 3.0) - u_d) < 1e-13
    assert abs(bouc_wen_output(v, th, 0.3, 3.0) - u_d) < 1e-13


def test_a_general_exponent_falls_back_only_in_the_actuator_stage():
    """m = 1.5 has no closed-form flow: the loop stays compiled (its flow goes through solve_ivp from
    inside it) and Lemma 1 still holds to the general path's tolerance."""
    from arms.scenario import load_scenario
    from arms.simulate import simulate

    res = simulate(
        load_scenario("example2", ["simulation.duration=0.05", "hysteresis.m=1.5"]), "mujoco", progress=False
    )
    from arms.core.jit import JIT_DISABLED

    # (as plain Python, under NUMBA_DISABLE_JIT=1, a MuJoCo run is stepwise whatever m)
    assert res.success and res.metrics["backend"] == ("stepwise" if JIT_DISABLED else "compiled")
    assert res.metrics["hysteresis_inverse_max_error"] < 1e-8
    ref = simulate(load_scenario("example2", ["simulation.duration=0.05"]), "mujoco", progress=False)
    # u = H(H^I(u_d)) = u_d whatever m (Lemma 1): the exponent shows in the actuator input v the inverse computes
    assert not np.array_equal(res.signals["v"], ref.signals["v"])

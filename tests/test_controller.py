"""The paper's controller: it is distributed, and its general-n code is the paper's laws written
out by hand for n = 2, 3 and 4 (the (35) branch is only reached for n >= 4)."""

import math

import numpy as np
import pytest
from harness import OneController

from controllers.graph import random_digraph
from controllers.paper import PaperParams, leaky_factors
from controllers.rbf import RBFLayout

PSI = RBFLayout(lo=-3, hi=3, nodes=5, width=2.0, scale_width_with_dim=False)
PHI = RBFLayout(lo=-2, hi=2, nodes=4, width=1.5, scale_width_with_dim=True)
L_GAINS = {2: (5.0, 8.0), 3: (5.0, 8.0, 4.0), 4: (4.0, 6.0, 4.0, 1.0)}


def _params(n, **kw):
    base = dict(
        rho=[12.0, 15.0, 13.0, 9.0][:n],
        tau=[0.01, 0.02, 0.015][: n - 1],
        eps=0.05,
        sigma=[2.0, 1.5, 2.5, 1.0][:n],
        gain=[1.0, 0.7, 1.3, 0.9][:n],
        eta1=1.5,
        gamma1=1.2,
        l_gain=list(L_GAINS[n]),
        delta0=[0.0, 0.3, 0.2, 0.0][:n],
        Q_diag=[1.0] * n,
        psi=PSI,
        phi=PHI,
    )
    base.update(kw)
    return PaperParams(**base)


def _controller(graph, n, dt=1e-3, **kw):
    return OneController("paper", _params(n, **kw), graph, dt, n)


def _randomise(c, rng):
    st = c.state
    st["xhat"][...] = rng.normal(size=st["xhat"].shape)
    st["W"][...] = rng.normal(size=st["W"].shape) * 0.3
    st["M1"][...] = rng.normal(size=st["M1"].shape) * 0.3
    st["Delta1"][...] = np.abs(rng.normal(size=st["Delta1"].shape))
    st["abar"][...] = rng.normal(size=st["abar"].shape)


def _copy(st):
    return {k: v.copy() for k, v in st.items()}


def _gauss(y, lay, width=None):
    w = lay.width if width is None else width
    return np.array([math.exp(-((y - c) ** 2) / w**2) for c in lay.centres])


def _reference(p: PaperParams, graph, s, y, y0, y0d, dt):
    """The paper's laws written out agent by agent, scalar by scalar, for n = 2, 3 and 4.

    Returns u_d and the Euler-updated state, straight from (12), (16), (23), (24), (26), (29),
    (32), (35), (38), (41) of ../shared/SPEC.md; Ŵ_{i,1} by the project's output-error law.
    """
    A, b = graph.adjacency, graph.pinning
    N, n = graph.n_agents, len(p.rho)
    rho, tau, eps, sig, gam, l = p.rho, p.tau, p.eps, p.sigma, p.gain, p.l_gain
    u_d = np.zeros(N)
    new = _copy(s)
    for i in range(N):
        nbrs = [j for j in range(N) if A[i, j] > 0]
        db = sum(A[i, j] for j in nbrs) + b[i]
        z1 = sum(A[i, j] * (y[i] - y[j]) for j in nbrs) + b[i] * (y[i] - y0)  # (16)
        ybar = [y[i]] + [y[j] for j in nbrs]
        wphi = PHI.width * math.sqrt(len(ybar))
        phi = np.array([math.exp(-sum((v - c) ** 2 for v in ybar) / wphi**2) for c in PHI.centres])
        psi = _gauss(y[i], PSI)
        xh = s["xhat"][i]
        Wpsi = [float(s["W"][i, k] @ psi) for k in range(n)]
        a1 = (
            (-(rho[0] + (1 + db) / 2) * z1 + sum(A[i, j] * s["xhat"][j, 1] for j in nbrs) + b[i] * y0d) / db
            - float(s["M1"][i] @ phi)
            - s["Delta1"][i] * math.tanh(z1 / eps)
        )  # (23)
        ab = s["abar"][i]
        ab1dot = (a1 - ab[0]) / tau[0]  # (26)
        z2 = xh[1] - ab[0]  # (16)
        abdots = [ab1dot]
        if n == 2:
            coupling = db if p.stepn_coupling == "lyapunov" else 1.0
            ud = -rho[1] * z2 - coupling * z1 - Wpsi[1] + l[1] * xh[0] - l[1] * y[i] + ab1dot  # (41)
            zs = [z1, z2]
        else:
            d2 = p.delta0[1]
            a2 = (
                -rho[1] * z2 - db * z1 - Wpsi[1] + ab1dot - d2 * math.tanh(z2 * d2 / eps) + l[1] * xh[0] - l[1] * y[i]
            )  # (29)
            ab2dot = (a2 - ab[1]) / tau[1]  # (32)
            abdots.append(ab2dot)
            z3 = xh[2] - ab[1]
            if n == 3:
                ud = -rho[2] * z3 - z2 - Wpsi[2] + l[2] * xh[0] - l[2] * y[i] + ab2dot  # (41)
                zs = [z1, z2, z3]
            else:  # n == 4: (35) for l = 3, then (41)
                d3 = p.delta0[2]
                a3 = (
                    -rho[2] * z3 - z2 - Wpsi[2] + ab2dot - d3 * math.tanh(z3 * d3 / eps) + l[2] * xh[0] - l[2] * y[i]
                )  # (35)
                ab3dot = (a3 - ab[2]) / tau[2]  # (38)
                abdots.append(ab3dot)
                z4 = xh[3] - ab[2]
                ud = -rho[3] * z4 - z3 - Wpsi[3] + l[3] * xh[0] - l[3] * y[i] + ab3dot  # (41)
                zs = [z1, z2, z3, z4]
        u_d[i] = ud
        for k in range(n - 1):
            new["abar"][i, k] = ab[k] + dt * abdots[k]
        new["M1"][i] = s["M1"][i] + dt * gam[0] * (db * z1 * phi - sig[0] * s["M1"][i])  # (23)
        new["Delta1"][i] = s["Delta1"][i] + dt * p.eta1 * (db * z1 * math.tanh(z1 / eps) - p.gamma1 * s["Delta1"][i])
        for k in range(1, n):
            new["W"][i, k] = s["W"][i, k] + dt * gam[k] * (zs[k] * psi - sig[k] * s["W"][i, k])  # (29), (35), (41)
        new["W"][i, 0] = s["W"][i, 0] + dt * p.w1_gain * ((y[i] - xh[0]) * psi - p.w1_sigma * s["W"][i, 0])
        dx = np.zeros(n)  # (12)
        for k in range(n - 1):
            dx[k] = xh[k + 1] + Wpsi[k] + l[k] * (y[i] - xh[0])
        dx[n - 1] = ud + Wpsi[n - 1] + l[n - 1] * (y[i] - xh[0])
        new["xhat"][i] = xh + dt * dx
    return u_d, new


@pytest.mark.parametrize("n, coupling", [(2, "lyapunov"), (2, "paper"), (3, "lyapunov"), (4, "lyapunov")])
def test_general_n_reduces_to_hand_written_laws(n, coupling):
    """(the coupling choice exists for n = 2 only)"""
    rng = np.random.default_rng(10 + n)
    g = random_digraph(9, rng, extra_edge_prob=0.25)
    c = _controller(g, n, discretization="euler", stepn_coupling=coupling)
    _randomise(c, rng)
    before = _copy(c.state)
    y = rng.normal(size=9)
    u_d, _ = c.step(y, 0.7, -0.3)
    prm = _params(n, discretization="euler", stepn_coupling=coupling)
    u_ref, new_ref = _reference(prm, g, before, y, 0.7, -0.3, 1e-3)
    np.testing.assert_allclose(u_d, u_ref, rtol=1e-12, atol=1e-10)
    for name in ("xhat", "W", "M1", "Delta1", "abar"):
        np.testing.assert_allclose(c.state[name], new_ref[name], rtol=1e-12, atol=1e-10, err_msg=name)


def test_coupling_choice_matters_only_where_d_plus_b_is_not_one():
    rng = np.random.default_rng(5)
    g = random_digraph(8, rng, extra_edge_prob=0.3)
    y = rng.normal(size=8)
    cl, cp = _controller(g, 2, stepn_coupling="lyapunov"), _controller(g, 2, stepn_coupling="paper")
    _randomise(cl, np.random.default_rng(1))
    _randomise(cp, np.random.default_rng(1))
    u_l, rec = cl.step(y, 0.2, 0.1)
    u_p, _ = cp.step(y, 0.2, 0.1)
    db = g.degree + g.pinning
    z1 = rec[:, 0]
    np.testing.assert_allclose(u_p - u_l, (db - 1.0) * z1, atol=1e-10)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_controller_is_distributed(n):
    """Perturbing a non-neighbour's output and state leaves agent i's command and state unchanged
    bit for bit; a neighbour's changes it."""
    rng = np.random.default_rng(20 + n)
    N = 14
    g = random_digraph(N, rng, extra_edge_prob=0.1)
    base = _controller(g, n)
    _randomise(base, np.random.default_rng(3))
    start = _copy(base.state)
    y = rng.normal(size=N)
    base_u, _ = base.step(y, 0.4, 0.2)
    base_state = _copy(base.state)
    nbr_sets = g.neighbour_sets()
    checked_non = checked_nbr = 0
    for j in range(N):
        c = _controller(g, n)
        for k, v in start.items():
            c.state[k][...] = v
        y2 = y.copy()
        y2[j] += 0.37
        c.state["xhat"][j] += 1.1
        c.state["W"][j] += 0.5
        c.state["M1"][j] -= 0.4
        c.state["Delta1"][j] += 2.0
        c.state["abar"][j] += 0.3
        u2, _ = c.step(y2, 0.4, 0.2)
        for i in range(N):
            if i == j:
                continue
            if j in nbr_sets[i]:
                assert u2[i] != base_u[i]
                checked_nbr += 1
            else:
                assert u2[i] == base_u[i]  # bit for bit
                for k in base_state:
                    np.testing.assert_array_equal(c.state[k][i], base_state[k][i])
                checked_non += 1
    assert checked_non > 50 and checked_nbr > 5


def test_non_neighbour_nan_does_not_leak():
    rng = np.random.default_rng(7)
    g = random_digraph(10, rng, extra_edge_prob=0.0)
    c = _controller(g, 2)
    _randomise(c, rng)
    y = rng.normal(size=10)
    leaf = [j for j in range(10) if not any(j in ns for ns in g.neighbour_sets())][0]
    y[leaf] = np.nan
    u, _ = c.step(y, 0.0, 0.0)
    assert np.isnan(u[leaf]) and np.isfinite(np.delete(u, leaf)).all()


def test_filters_start_at_the_virtual_control():
    """(26), (32): ᾱ(0) = α(0), so ᾱ'(0) = 0 and the first sample's filter update leaves ᾱ unchanged."""
    rng = np.random.default_rng(8)
    g = random_digraph(6, rng)
    c = _controller(g, 3)
    _randomise(c, rng)
    y = rng.normal(size=6)
    c.step(y, 0.3, 0.1, init=1)
    abar0 = c.state["abar"].copy()
    # with ᾱ = α, one more init evaluation of the same sample leaves ᾱ where it is
    c.step(y, 0.3, 0.1, init=1)
    np.testing.assert_array_equal(c.state["abar"], abar0)
    # and the update of the first sample moves ᾱ by (1 − a)(α − ᾱ) = 0: ᾱ' = 0
    c.step(y, 0.3, 0.1)
    np.testing.assert_allclose(c.state["abar"], abar0, atol=1e-12)


@pytest.mark.parametrize("law", ["zero", "frozen", "output_error"])
def test_w1_laws(law):
    """Ŵ_{i,1}: zero stays zero, frozen keeps its value, output_error takes one step of
    Ŵ' = Γ_w[(y − x̂_1)Ψ(y) − σ_w Ŵ] exactly (zero-order hold)."""
    rng = np.random.default_rng(9)
    g = random_digraph(5, rng)
    c = _controller(g, 2, w1_law=law, w1_gain=0.8, w1_sigma=1.7)
    _randomise(c, rng)
    if law == "zero":
        c.state["W"][:, 0, :] = 0.0
    y = rng.normal(size=5)
    w_before = c.state["W"][:, 0].copy()
    x1 = c.state["xhat"][:, 0].copy()
    c.step(y, 0.0, 0.0)
    if law == "zero":
        np.testing.assert_array_equal(c.state["W"][:, 0], 0.0)
    elif law == "frozen":
        np.testing.assert_array_equal(c.state["W"][:, 0], w_before)
    else:
        a, cc = leaky_factors(0.8, 1.7, 1e-3, "zoh")
        psi = np.array([_gauss(v, PSI) for v in y])
        expected = a * w_before + cc * (y - x1)[:, None] * psi
        np.testing.assert_allclose(c.state["W"][:, 0], expected, rtol=1e-13, atol=1e-15)
        assert np.max(np.abs(expected - w_before)) > 1e-4  # the step is not trivially small


def test_zoh_and_euler_agree_to_first_order():
    """Both discretisations of the same laws differ by O(dt²) per step."""
    rng = np.random.default_rng(11)
    g = random_digraph(6, rng)
    y = rng.normal(size=6)
    diffs = []
    for dt in (1e-3, 5e-4):
        states = []
        for method in ("zoh", "euler"):
            c = _controller(g, 3, dt=dt, discretization=method)
            _randomise(c, np.random.default_rng(2))
            c.step(y, 0.1, 0.0)
            states.append(_copy(c.state))
        diffs.append(max(float(np.max(np.abs(states[0][k] - states[1][k]))) for k in states[0]))
    assert diffs[0] / diffs[1] == pytest.approx(4.0, rel=0.1)


def test_bad_controller_parameters():
    from arms.core.section import FieldError

    with pytest.raises(FieldError, match="tau: needs 2 entries"):
        _params(3, tau=[0.01])
    with pytest.raises(FieldError, match="not Hurwitz"):
        _params(2, l_gain=[-5.0, 8.0])
    with pytest.raises(FieldError, match="rho: must have entries > 0"):
        _params(2, rho=[1.0, -2.0])


@pytest.mark.parametrize("scenario", ["example1", "example2"])
def test_the_continuous_laws_are_the_euler_step_of_the_sampled_ones(scenario):
    # rates() (the right-hand side the benchmark's solve_ivp integrates) and step() are the same
    # laws: with discretization = "euler" one step changes the state by exactly dt·rates, and both
    # give the same u_d
    from arms.core.abi import call_broadcast, call_step
    from arms.scenario import load_scenario
    from arms.simulate import prepare
    from controllers.paper import STATE, rates

    scn = load_scenario(scenario, ["controller.discretization=euler", "simulation.duration=0.01"])
    prep = prepare(scn, "analytic")
    ctrl, net, built = prep.ctrl, prep.network, prep.built
    N, dt = prep.n_agents, scn.simulation.dt
    idx = np.ascontiguousarray(net.nbr_index, np.int64)
    w, b = np.array(net.weights, float), np.array(net.pinning, float)
    rng = np.random.default_rng(4)
    meas = np.ascontiguousarray(prep.plant.state() + rng.normal(0, 0.3, (N, scn.order)))
    sent = np.zeros((N, built.message_size))
    call_broadcast(ctrl.broadcast, ctrl.P, ctrl.IP, ctrl.S, meas, sent)
    recv = np.ascontiguousarray(sent[idx])
    lead = np.zeros((N, 3))
    lead[:, 0], lead[:, 1] = 0.3, -0.2
    packed = built.extra["packed"]

    def state_of(S):  # the state fields of S's layout, by name (not the scratch)
        views = packed.packing.views("S", S, ctrl.IP)
        return np.concatenate([views[name].ravel() for name in STATE])

    S0 = ctrl.S.copy()
    dS, ud_rates = np.zeros_like(S0), np.zeros(N)
    rates(ctrl.P, ctrl.IP, S0.copy(), meas, recv, w, b, lead, ud_rates, dS)
    u_d, rec = np.zeros(N), np.zeros((N, built.width))
    age = np.zeros(idx.shape)
    assert call_step(ctrl.step, ctrl.P, ctrl.IP, ctrl.S, 0.0, meas, recv, age, w, b, lead, u_d, rec, 0) == 0
    np.testing.assert_allclose(u_d, ud_rates, rtol=1e-13, atol=1e-13)
    change = state_of(ctrl.S) - state_of(S0)
    np.testing.assert_allclose(change, dt * state_of(dS), rtol=1e-9, atol=1e-13 * np.abs(state_of(S0)).max())
    assert np.abs(change).max() > 1e-6  # the state did move


@pytest.mark.parametrize("scenario", ["example1", "example2"])
def test_observer_input_limit_changes_only_the_observer_input(scenario):
    # controller.observer_input_limit = L drives the observer (12) with clip(u_d, -L, L): after one
    # step, x̂ differs from the unlimited step by exactly B_d·e_n·(clip(u_d) − u_d), u_d is unchanged,
    # and so is every other state (weights, filters)
    from arms.core.abi import call_broadcast, call_step
    from arms.scenario import load_scenario
    from arms.simulate import prepare

    def one_step(limit):
        scn = load_scenario(scenario, [f"controller.observer_input_limit={limit}", "simulation.duration=0.01"])
        prep = prepare(scn, "analytic")
        ctrl, net, built = prep.ctrl, prep.network, prep.built
        N, n = prep.n_agents, scn.order
        idx = np.ascontiguousarray(net.nbr_index, np.int64)
        w, b = np.array(net.weights, float), np.array(net.pinning, float)
        meas = np.ascontiguousarray(prep.plant.state() + np.random.default_rng(5).normal(0, 1.0, (N, n)))
        sent = np.zeros((N, built.message_size))
        call_broadcast(ctrl.broadcast, ctrl.P, ctrl.IP, ctrl.S, meas, sent)
        recv, lead = np.ascontiguousarray(sent[idx]), np.zeros((N, 3))
        u_d, rec = np.zeros(N), np.zeros((N, built.width))
        assert (
            call_step(ctrl.step, ctrl.P, ctrl.IP, ctrl.S, 0.0, meas, recv, np.zeros(idx.shape), w, b, lead, u_d, rec, 0)
            == 0
        )
        return u_d, {k: v.copy() for k, v in built.state.items()}, scn

    u0, s0, scn = one_step(0.0)
    limit = float(np.median(np.abs(u0)))  # about half the agents are clipped
    u1, s1, _ = one_step(limit)
    np.testing.assert_array_equal(u1, u0)
    for name in ("W", "M1", "Delta1", "abar"):  # Ŵ, M̂_1, Δ̂_1, ᾱ untouched
        np.testing.assert_array_equal(s1[name], s0[name])
    from controllers.observer import zoh_matrices

    _, bd = zoh_matrices(np.asarray(scn.controller.l_gain, float), scn.simulation.dt)
    clipped = np.clip(u0, -limit, limit)
    expected = s0["xhat"] + np.outer(clipped - u0, bd[:, -1])
    np.testing.assert_allclose(s1["xhat"], expected, rtol=1e-12, atol=1e-12)
    assert np.count_nonzero(clipped != u0) >= 3

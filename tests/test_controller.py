"""The distributed controller: it is distributed, and the general-n code is the paper's n = 2, 3 laws."""

import math

import numpy as np
import pytest

from controllers import backstepping as bs
from controllers.graph import Graph, random_digraph
from controllers.rbf import RBFLayout

PSI = RBFLayout(lo=-3, hi=3, nodes=5, width=2.0, scale_width_with_dim=False)
PHI = RBFLayout(lo=-2, hi=2, nodes=4, width=1.5, scale_width_with_dim=True)


def _params(graph, n, **kw):
    base = dict(
        graph=graph,
        rho=(12.0, 15.0, 13.0, 9.0)[:n],
        tau=(0.01, 0.02, 0.015)[: n - 1],
        eps=0.05,
        sigma=(2.0, 1.5, 2.5, 1.0)[:n],
        gain=(1.0, 0.7, 1.3, 0.9)[:n],
        eta1=1.5,
        gamma1=1.2,
        l_gain=(5.0, 8.0, 4.0) if n == 3 else ((5.0, 8.0) if n == 2 else (4.0, 6.0, 4.0, 1.0)),
        delta0=(0.0, 0.3, 0.2, 0.0)[:n],
        psi=PSI,
        phi=PHI,
        dt=1e-3,
    )
    base.update(kw)
    return bs.ControllerParams(**base)


def _random_state(p, rng):
    N, n = p.n_agents, p.order
    return bs.ControllerState(
        rng.normal(size=(N, n)),
        rng.normal(size=(N, n, PSI.nodes)) * 0.3,
        rng.normal(size=(N, PHI.nodes)) * 0.3,
        np.abs(rng.normal(size=N)),
        rng.normal(size=(N, n - 1)),
    )


def _gauss(y, lay, width=None):
    w = lay.width if width is None else width
    return np.array([math.exp(-((y - c) ** 2) / w**2) for c in lay.centres])


def _reference(p, s, y, y0, y0d):
    """The paper's laws written out agent by agent, scalar by scalar, for n = 2 and 3.

    Returns u_d and the Euler-updated state, straight from (12), (16), (23), (24), (26),
    (29), (32), (41) of ../shared/SPEC.md.
    """
    A, b = p.graph.adjacency, p.graph.pinning
    N, n = p.n_agents, p.order
    rho, tau, eps, sig, gam, l = p.rho, p.tau, p.eps, p.sigma, p.gain, p.l_gain
    dt = p.dt
    u_d = np.zeros(N)
    new = [x.copy() for x in s]
    for i in range(N):
        nbrs = [j for j in range(N) if A[i, j] > 0]
        d = sum(A[i, j] for j in nbrs)
        db = d + b[i]
        z1 = sum(A[i, j] * (y[i] - y[j]) for j in nbrs) + b[i] * (y[i] - y0)  # (16)
        ybar = [y[i]] + [y[j] for j in nbrs]
        q = len(ybar)
        wphi = PHI.width * math.sqrt(q)
        phi = np.array([math.exp(-sum((v - c) ** 2 for v in ybar) / wphi**2) for c in PHI.centres])
        psi = _gauss(y[i], PSI)
        xh = s.xhat[i]
        Wpsi = [float(s.W[i, k] @ psi) for k in range(n)]
        a1 = (
            (-(rho[0] + (1 + db) / 2) * z1 + sum(A[i, j] * s.xhat[j, 1] for j in nbrs) + b[i] * y0d) / db
            - float(s.M1[i] @ phi)
            - s.Delta1[i] * math.tanh(z1 / eps)
        )  # (23)
        ab1 = s.abar[i, 0]
        ab1dot = (a1 - ab1) / tau[0]  # (26)
        z2 = xh[1] - ab1  # (16)
        if n == 2:
            coupling = db if p.stepn_coupling == "lyapunov" else 1.0
            ud = -rho[1] * z2 - coupling * z1 - Wpsi[1] + l[1] * xh[0] - l[1] * y[i] + ab1dot  # (41)
            zs = [z1, z2]
        else:
            d2 = p.delta0[1]
            a2 = (
                -rho[1] * z2 - db * z1 - Wpsi[1] + ab1dot - d2 * math.tanh(z2 * d2 / eps) + l[1] * xh[0] - l[1] * y[i]
            )  # (29)
            ab2 = s.abar[i, 1]
            ab2dot = (a2 - ab2) / tau[1]  # (32)
            z3 = xh[2] - ab2
            ud = -rho[2] * z3 - z2 - Wpsi[2] + l[2] * xh[0] - l[2] * y[i] + ab2dot  # (41)
            zs = [z1, z2, z3]
            new[4][i, 1] = ab2 + dt * ab2dot
        u_d[i] = ud
        # Euler updates of every law
        new[2][i] = s.M1[i] + dt * gam[0] * (db * z1 * phi - sig[0] * s.M1[i])  # (23)
        new[3][i] = s.Delta1[i] + dt * p.eta1 * (db * z1 * math.tanh(z1 / eps) - p.gamma1 * s.Delta1[i])  # (24)
        for k in range(1, n):
            new[1][i, k] = s.W[i, k] + dt * gam[k] * (zs[k] * psi - sig[k] * s.W[i, k])  # (29), (41)
        new[1][i, 0] = s.W[i, 0] + dt * p.w1_gain * ((y[i] - xh[0]) * psi - p.w1_sigma * s.W[i, 0])
        new[4][i, 0] = ab1 + dt * ab1dot
        # (12)
        dx = np.zeros(n)
        for k in range(n - 1):
            dx[k] = xh[k + 1] + Wpsi[k] + l[k] * (y[i] - xh[0])
        dx[n - 1] = ud + Wpsi[n - 1] + l[n - 1] * (y[i] - xh[0])
        new[0][i] = xh + dt * dx
    return u_d, bs.ControllerState(*new)


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("coupling", ["lyapunov", "paper"])
def test_general_n_reduces_to_hand_written_laws(n, coupling):
    rng = np.random.default_rng(10 + n)
    g = random_digraph(9, rng, extra_edge_prob=0.25)
    p = _params(g, n, discretization="euler", stepn_coupling=coupling)
    s = _random_state(p, rng)
    y = rng.normal(size=9)
    y0, y0d = 0.7, -0.3
    new, u_d, info = bs.step(p, s, y, y, s.xhat[:, 1], y0, y0d)
    u_ref, new_ref = _reference(p, s, y, y0, y0d)
    np.testing.assert_allclose(u_d, u_ref, rtol=1e-12, atol=1e-10)
    for got, ref in zip(new, new_ref, strict=True):
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-10)


def test_coupling_choice_matters_only_where_d_plus_b_is_not_one():
    rng = np.random.default_rng(5)
    g = random_digraph(8, rng, extra_edge_prob=0.3)
    s = _random_state(_params(g, 2), rng)
    y = rng.normal(size=8)
    _, u_l, info = bs.step(_params(g, 2, stepn_coupling="lyapunov"), s, y, y, s.xhat[:, 1], 0.2, 0.1)
    _, u_p, _ = bs.step(_params(g, 2, stepn_coupling="paper"), s, y, y, s.xhat[:, 1], 0.2, 0.1)
    db = g.degree + g.pinning
    np.testing.assert_allclose(u_p - u_l, (db - 1.0) * info.z[:, 0], atol=1e-10)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_controller_is_distributed(n):
    """Perturbing a non-neighbour's state leaves agent i's command unchanged; a neighbour's does not."""
    rng = np.random.default_rng(20 + n)
    N = 14
    g = random_digraph(N, rng, extra_edge_prob=0.1)
    p = _params(g, n)
    s = _random_state(p, rng)
    y = rng.normal(size=N)
    base_state, base_u, _ = bs.step(p, s, y, y, s.xhat[:, 1], 0.4, 0.2)
    nbr_sets = g.neighbour_sets()
    checked_non, checked_nbr = 0, 0
    for j in range(N):
        # perturb everything agent j has: its output and its whole controller state
        y2 = y.copy()
        y2[j] += 0.37
        s2 = bs.ControllerState(*[x.copy() for x in s])
        s2.xhat[j] += 1.1
        s2.W[j] += 0.5
        s2.M1[j] -= 0.4
        s2.Delta1[j] += 2.0
        s2.abar[j] += 0.3
        new2, u2, _ = bs.step(p, s2, y2, y2, s2.xhat[:, 1], 0.4, 0.2)
        for i in range(N):
            if i == j:
                continue
            if j in nbr_sets[i]:
                assert u2[i] != base_u[i]
                checked_nbr += 1
            else:
                assert u2[i] == base_u[i]  # bit for bit
                for a, b in zip(new2, base_state, strict=True):
                    np.testing.assert_array_equal(a[i], b[i])
                checked_non += 1
    assert checked_non > 50 and checked_nbr > 5


def test_non_neighbour_nan_does_not_leak():
    rng = np.random.default_rng(7)
    g = random_digraph(10, rng, extra_edge_prob=0.0)
    p = _params(g, 2)
    s = _random_state(p, rng)
    y = rng.normal(size=10)
    leaf = [j for j in range(10) if not any(j in ns for ns in g.neighbour_sets())][0]
    y2 = y.copy()
    y2[leaf] = np.nan
    _, u2, _ = bs.step(p, s, y2, y2, s.xhat[:, 1], 0.0, 0.0)
    assert np.isnan(u2[leaf]) and np.isfinite(np.delete(u2, leaf)).all()


def test_filters_start_at_the_virtual_control():
    """(26), (32): ᾱ(0) = α(0), so ᾱ'(0) = 0 at the first sample."""
    rng = np.random.default_rng(8)
    g = random_digraph(6, rng)
    p = _params(g, 3)
    s = _random_state(p, rng)
    y = rng.normal(size=6)
    s0 = bs.initial_state(p, s.xhat, s.W, s.M1, s.Delta1, y, y, s.xhat[:, 1], 0.3, 0.1)
    _, _, info = bs.step(p, s0, y, y, s0.xhat[:, 1], 0.3, 0.1)
    np.testing.assert_allclose(info.abar_dot, 0.0, atol=1e-9)
    np.testing.assert_allclose(s0.abar, info.alpha, atol=1e-12)


@pytest.mark.parametrize("law", ["zero", "frozen", "output_error"])
def test_w1_laws(law):
    rng = np.random.default_rng(9)
    g = random_digraph(5, rng)
    p = _params(g, 2, w1_law=law)
    s = _random_state(p, rng)
    y = rng.normal(size=5)
    s = bs.initial_state(p, s.xhat, s.W, s.M1, s.Delta1, y, y, s.xhat[:, 1], 0.0, 0.0)
    w_init = s.W[:, 0].copy()
    for _ in range(5):
        s, _, _ = bs.step(p, s, y, y, s.xhat[:, 1], 0.0, 0.0)
    if law == "zero":
        np.testing.assert_array_equal(s.W[:, 0], 0.0)
    elif law == "frozen":
        np.testing.assert_array_equal(s.W[:, 0], w_init)
    else:
        assert np.max(np.abs(s.W[:, 0] - w_init)) > 1e-6


def test_zoh_and_euler_agree_to_first_order():
    """Both discretisations of the same laws differ by O(dt²) per step."""
    rng = np.random.default_rng(11)
    g = random_digraph(6, rng)
    s = _random_state(_params(g, 3), rng)
    y = rng.normal(size=6)
    diffs = []
    for dt in (1e-3, 5e-4):
        a, _, _ = bs.step(_params(g, 3, dt=dt, discretization="zoh"), s, y, y, s.xhat[:, 1], 0.1, 0.0)
        b, _, _ = bs.step(_params(g, 3, dt=dt, discretization="euler"), s, y, y, s.xhat[:, 1], 0.1, 0.0)
        diffs.append(max(float(np.max(np.abs(x - z))) for x, z in zip(a, b, strict=True)))
    assert diffs[0] / diffs[1] == pytest.approx(4.0, rel=0.1)


def test_bad_controller_parameters():
    g = Graph(np.zeros((2, 2)), np.array([1.0, 1.0]))
    with pytest.raises(ValueError, match="tau must have 2 entries"):
        _params(g, 3, tau=(0.01,))
    with pytest.raises(ValueError, match="not Hurwitz"):
        _params(g, 2, l_gain=(-5.0, 8.0))
    with pytest.raises(ValueError, match="w1_law"):
        _params(g, 2, w1_law="bogus")

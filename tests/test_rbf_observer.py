"""RBF networks (1), the observer (12)/(15) and its Lyapunov matrix (13)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controllers.graph import random_digraph
from controllers.observer import check_hurwitz, lyapunov_P, observer_matrix, observer_rhs, zoh_matrices
from controllers.rbf import RBFLayout, gaussian_basis, neighbour_basis, scalar_basis


@pytest.mark.parametrize("f", [np.sin, lambda y: y * np.cos(y), np.tanh])
def test_rbf_fits_smooth_function_on_its_domain(f):
    lay = RBFLayout(lo=-3, hi=3, nodes=12, width=2.0)
    y = np.linspace(-3, 3, 301)
    w, *_ = np.linalg.lstsq(scalar_basis(y, lay), f(y), rcond=None)
    y_test = np.linspace(-2.99, 2.99, 577)  # points not used in the fit
    assert np.max(np.abs(scalar_basis(y_test, lay) @ w - f(y_test))) < 1e-3
    # and the fit is a local one: far outside the domain the net decays to zero
    assert np.max(np.abs(scalar_basis(np.array([40.0]), lay))) < 1e-100


@pytest.mark.parametrize("nodes", [2, 3, 12, 40])
def test_scalar_basis_recurrence_matches_the_direct_formula(nodes):
    # Ψ is evaluated by products carried out from the nearest centre (3 exponentials a row);
    # against one exponential per centre it must agree to a few roundings, inside, at the
    # edges and far outside the centres, where values underflow the same way.
    lay = RBFLayout(lo=-3, hi=3, nodes=nodes, width=2.0)
    y = np.concatenate([np.linspace(-12, 12, 2001), [-3.0, 3.0, 0.0, 1e-300]])
    x = (y[:, None] - lay.centres[None, :]) ** 2 / lay.width**2
    direct = np.exp(-x)
    got = scalar_basis(y, lay)
    big = direct > 1e-250
    # exp(−x) itself carries a relative error ~ x·eps, so the bound grows with the exponent
    rel = np.abs(got - direct)[big] / direct[big] / (1.0 + x[big])
    assert rel.max() < (nodes + 2) * 2e-16, rel.max()
    assert np.abs(got - direct).max() < (nodes + 2) * 1e-16
    assert np.all(got[~big] < 1e-240)
    nan = scalar_basis(np.array([np.nan, np.inf]), lay)
    assert np.isnan(nan[0]).all() and (nan[1] == 0).all()


def test_neighbour_basis_equals_general_basis_on_stacked_inputs():
    rng = np.random.default_rng(0)
    g = random_digraph(15, rng, extra_edge_prob=0.3)
    idx, w = g.neighbours
    count = (w > 0).sum(axis=1)
    y = rng.normal(size=15)
    for scale in (False, True):
        lay = RBFLayout(lo=-2, hi=2, nodes=7, width=1.3, scale_width_with_dim=scale)
        phi = neighbour_basis(y, y, idx, count, lay)
        for i, nbrs in enumerate(g.neighbour_sets()):
            ybar = np.concatenate([[y[i]], y[nbrs]])  # ȳ_i = [y_i, y_j, j ∈ N_i]
            q = ybar.size
            centres = np.repeat(lay.centres[:, None], q, axis=1)
            width = lay.width * (np.sqrt(q) if scale else 1.0)
            ref = gaussian_basis(ybar[None, :], centres, np.full(lay.nodes, width))[0]
            np.testing.assert_allclose(phi[i], ref, rtol=1e-13)


@pytest.mark.parametrize("l_gain", [[5.0, 8.0, 4.0], [5.0, 8.0], [3.0, 3.0, 1.0, 0.1]])
def test_lyapunov_P_solves_eq13_and_is_positive_definite(l_gain):
    l_gain = np.array(l_gain)
    a_i = observer_matrix(l_gain)
    P = lyapunov_P(l_gain)
    np.testing.assert_allclose(a_i.T @ P + P @ a_i, -np.eye(l_gain.size), atol=1e-12)
    np.testing.assert_allclose(P, P.T, atol=1e-13)
    assert np.linalg.eigvalsh(P).min() > 0


def test_published_P_solves_the_transposed_equation_not_eq13():
    """The paper's printed P_i satisfy A_i P + P A_iᵀ = −Q, not (13) (docs/paper-notes.md)."""
    pub1 = np.array([[0.1424, 0.2118, 0.1250], [0.2118, 2.0729, 1.1944], [0.1250, 1.1944, 1.8472]])
    pub2 = np.array([[0.1125, 0.0625], [0.0625, 1.2125]])
    for l_gain, pub in (([5.0, 8.0, 4.0], pub1), ([5.0, 8.0], pub2)):
        np.testing.assert_allclose(lyapunov_P(l_gain, form="transposed"), pub, atol=5e-5)
        assert np.max(np.abs(lyapunov_P(l_gain, form="eq13") - pub)) > 0.1
        a_i = observer_matrix(l_gain)
        resid13 = a_i.T @ pub + pub @ a_i + np.eye(len(l_gain))
        assert np.max(np.abs(resid13)) > 0.5  # the printed P does not solve (13)


def test_unstable_observer_gain_rejected_with_eigenvalues():
    with pytest.raises(ValueError, match="not Hurwitz: eigenvalues"):
        check_hurwitz(np.array([-1.0, 2.0]))
    eig = check_hurwitz(np.array([5.0, 8.0, 4.0]))
    np.testing.assert_allclose(np.sort(eig.real), [-2, -2, -1], atol=1e-6)  # (s+1)(s+2)²


def test_observer_zoh_equals_ode_solution_with_held_inputs():
    rng = np.random.default_rng(4)
    l_gain = np.array([5.0, 8.0, 4.0])
    dt = 0.01
    ad, bd = zoh_matrices(l_gain, dt)
    xhat = rng.normal(size=(4, 3))
    nn, u_d, y = rng.normal(size=(4, 3)), rng.normal(size=4) * 100, rng.normal(size=4)
    w = nn + np.outer(y, l_gain)
    w[:, -1] += u_d
    zoh = xhat @ ad.T + w @ bd.T
    for i in range(4):
        sol = solve_ivp(
            lambda t, x: observer_rhs(x[None], nn[i : i + 1], u_d[i : i + 1], y[i : i + 1], l_gain)[0],
            (0, dt),
            xhat[i],
            rtol=1e-12,
            atol=1e-12,
        )
        np.testing.assert_allclose(zoh[i], sol.y[:, -1], rtol=1e-9, atol=1e-10)

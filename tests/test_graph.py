"""Communication graph: Assumption 3 check, Lemma 2, the Fig. 4 reconstruction."""

import numpy as np
import pytest

from arms.paths import asset_dir
from controllers.graph import Graph, GraphError, random_digraph


def _reachable_bruteforce(g: Graph) -> set[int]:
    """Followers reachable from the leader, by repeated boolean matrix products."""
    n = g.n_agents
    reach = g.pinning > 0
    adj = g.adjacency > 0  # adj[i, j]: i receives from j
    for _ in range(n):
        reach = reach | (adj.astype(int) @ reach.astype(int) > 0)
    return {i + 1 for i in np.flatnonzero(reach)}


def test_lemma2_on_random_spanning_digraphs():
    for seed in range(200):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(1, 40))
        g = random_digraph(n, rng, extra_edge_prob=rng.uniform(0, 0.3))
        assert g.unreachable() == []
        g.check_spanning_tree()
        assert g.lemma2_min_real_part() > 0  # Lemma 2
        assert np.all(g.degree + g.pinning > 0)


def test_spanning_tree_check_names_unreachable_agents():
    for seed in range(200):
        rng = np.random.default_rng(1000 + seed)
        n = int(rng.integers(2, 25))
        a = (rng.random((n, n)) < rng.uniform(0.02, 0.3)) * rng.uniform(0.5, 2, (n, n))
        np.fill_diagonal(a, 0)
        b = (rng.random(n) < 0.15) * 4.0
        g = Graph(a, b)
        expected = sorted(set(range(1, n + 1)) - _reachable_bruteforce(g))
        assert g.unreachable() == expected
        if expected:
            with pytest.raises(GraphError, match="cannot reach agent") as exc:
                g.check_spanning_tree()
            assert ", ".join(map(str, expected)) in str(exc.value)
            # without a spanning tree H is singular: the unreachable block has zero row sums
            assert np.min(np.abs(np.linalg.eigvals(g.H))) < 1e-9
        else:
            assert g.lemma2_min_real_part() > 0


def test_fig4_reconstruction():
    g = Graph.from_toml(asset_dir() / "graphs" / "fig4_reconstruction.toml")
    assert g.n_agents == 12
    np.testing.assert_array_equal(g.pinning, [4.0] + [0.0] * 11)  # b_1 = 4, others 0
    g.check_spanning_tree()
    assert g.lemma2_min_real_part() > 0
    np.testing.assert_allclose(g.laplacian.sum(axis=1), 0.0)
    np.testing.assert_allclose(g.H, g.laplacian + np.diag(g.pinning))


def test_neighbour_table_only_points_at_neighbours():
    g = Graph.from_toml(asset_dir() / "graphs" / "fig4_reconstruction.toml")
    idx, w = g.neighbours
    for i in range(g.n_agents):
        for j, wij in zip(idx[i], w[i], strict=True):
            assert (wij > 0 and g.adjacency[i, j] == wij) or (wij == 0 and j == i)
        assert sorted(idx[i][w[i] > 0]) == g.neighbour_sets()[i]


@pytest.mark.parametrize(
    "a, b, word",
    [
        ([[0, 1], [1, 1]], [1, 0], "self-loop"),
        ([[0, -1], [1, 0]], [1, 0], ">= 0"),
        ([[0, np.nan], [1, 0]], [1, 0], "finite"),
        ([[0, 1, 0], [1, 0, 0]], [1, 0], "N×N"),
        ([[0, 1], [1, 0]], [1, 0, 0], "N = 2"),
        ([[0, 1], [1, 0]], [-1, 0], "pinning"),
    ],
)
def test_malformed_graphs_rejected(a, b, word):
    with pytest.raises(GraphError, match=word):
        Graph(np.array(a, float), np.array(b, float))

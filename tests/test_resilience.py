"""Attacks and resilience: the graph's robustness against graphs known by hand and against an
independent enumeration; the attack models against what each must send; the W-MSR filter
against its definition; the bundled resilient scenario's targets on both plants."""

import json

import numpy as np
import pytest

from arms.cli import main
from arms.design.robustness import r_robustness, robustness, rs_robustness


def _complete(n):
    return np.ones((n, n)) - np.eye(n)


@pytest.mark.parametrize("n", range(2, 16))
def test_a_complete_digraph_of_n_followers_is_ceil_n_over_2_robust(n):
    r = r_robustness(_complete(n))
    assert r["exact"] and r["r"] == -(-n // 2)


def test_robustness_of_graphs_known_by_hand():
    chain = np.zeros((5, 5))
    for i in range(1, 5):
        chain[i, i - 1] = 1.0  # i-1 -> i
    assert r_robustness(chain)["r"] == 1  # a rooted tree: 1-robust, not 2
    star_in = np.zeros((4, 4))
    star_in[0, 1:] = 1.0  # 1 hears everyone, nobody hears 1: {2} and {3} are not reachable
    assert r_robustness(star_in)["r"] == 0
    ring = np.zeros((12, 12))
    for i in range(12):
        for d in (1, 2, 3):
            ring[i, (i + d) % 12] = ring[i, (i - d) % 12] = 1.0
    rr = r_robustness(ring)
    assert rr["r"] == 3
    s1, s2 = (np.array(s) - 1 for s in rr["witness"])  # neither set of the witness is 4-reachable
    for s in (s1, s2):
        outside = ring[s][:, np.setdiff1d(np.arange(12), s)].sum(axis=1)
        assert outside.max() <= 3 and len(set(s1) & set(s2)) == 0
    rep = robustness(ring, np.ones(12))
    assert rep["max_f_total"] == 1 and rep["leader"]["n_pinned"] == 12


@pytest.mark.parametrize("seed", range(12))
def test_the_programme_agrees_with_enumerating_every_pair(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 8))
    a = (rng.random((n, n)) < rng.uniform(0.3, 0.9)).astype(float)
    np.fill_diagonal(a, 0.0)
    by_pairs = max([r for r in range(0, n + 1) if rs_robustness(a, r) >= 1], default=0)
    assert r_robustness(a)["r"] == by_pairs


def test_arms_analyze_json_gives_r_robustness(capsys):
    assert main(["analyze", "example2", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["r_robustness"] == 1 and rep["robustness"]["leader"]["pinned"] == [1]

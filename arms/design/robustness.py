"""How many adversaries a graph can take: r-robustness and (r, s)-robustness (LeBlanc et al. 2013).

For a digraph over the followers (the leader left out: it is trusted, and its part is reported
beside, :func:`robustness`), a set S of followers is **r-reachable** if one of its members has at
least r in-neighbours outside S; the digraph is **r-robust** if of every two nonempty disjoint
sets of followers at least one is r-reachable.  It is **(r, s)-robust** if for every such pair
(S1, S2), with X_k the members of S_k that have at least r in-neighbours outside S_k, at least one
of |X_1| = |S1|, |X_2| = |S2|, |X_1| + |X_2| ≥ s holds.  (r, 1)-robust is r-robust.

The robustness r(G), the largest r for which G is r-robust, is a mixed-integer programme
(Usevitch and Panagou, "Determining r- and (r,s)-robustness of digraphs using mixed integer
linear programming", Automatica 2020): with L = D − A the in-degree Laplacian of the unweighted
digraph, indicators b1, b2 ∈ {0, 1}^N of S1 and S2, (L b)_i is |N_i \\ S| for i ∈ S and ≤ 0 outside,
so max_i (L b)_i is how reachable S is, and

    r(G) = min t  s.t.  t ≥ (L b1)_i, t ≥ (L b2)_i (every i),  b1 + b2 ≤ 1,  1ᵀb1 ≥ 1,  1ᵀb2 ≥ 1.

Solved by scipy's HiGHS (:func:`scipy.optimize.milp`): exact up to ``EXACT_N`` followers (and
beyond, when the solver proves optimality within the time limit); otherwise the solver's bounds,
said as bounds.  (r, s) is found by enumerating the 3^N pairs, for N ≤ ``ENUMERATE_N`` only.

What a resilient filter tolerates (LeBlanc et al. 2013, Theorems 1 and 2): W-MSR with parameter F
reaches resilient consensus under an F-total adversary on a (2F + 1)-robust digraph and under an
F-local one on an (F + 1, F + 1)-robust digraph.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy.optimize import Bounds, LinearConstraint, milp

__all__ = ["r_robustness", "rs_robustness", "robustness", "EXACT_N", "ENUMERATE_N"]

EXACT_N = 20  # followers up to which r is said exact (the programme is solved to optimality)
ENUMERATE_N = 12  # followers up to which (r, s) is enumerated (3^N pairs of sets)
TIME_LIMIT_S = 30.0  # of the programme beyond EXACT_N


def _links(adjacency: np.ndarray) -> np.ndarray:
    a = (np.asarray(adjacency, float) > 0).astype(float)
    np.fill_diagonal(a, 0.0)
    return a


def r_robustness(adjacency: np.ndarray, time_limit: float | None = None) -> dict:
    """r(G) of the digraph with ``adjacency[i, j] > 0`` when j is an in-neighbour of i.

    Returns ``{"r": value or None, "exact": bool, "lower": int, "upper": int, "witness": [S1, S2]}``
    (the sets, 1-based, of a pair neither of which is (r + 1)-reachable, when the solver found one).
    """
    a = _links(adjacency)
    n = a.shape[0]
    if n < 2:  # no two nonempty disjoint sets: every r holds vacuously; say 0 (nothing to filter)
        return {"r": 0, "exact": True, "lower": 0, "upper": 0, "witness": None}
    L = np.diag(a.sum(axis=1)) - a
    # variables: b1 (n), b2 (n), t
    nv = 2 * n + 1
    c = np.zeros(nv)
    c[-1] = 1.0
    rows, lo, hi = [], [], []
    for i in range(n):  # t − (L b_k)_i ≥ 0
        for k in range(2):
            r = np.zeros(nv)
            r[k * n : (k + 1) * n] = -L[i]
            r[-1] = 1.0
            rows.append(r), lo.append(0.0), hi.append(np.inf)
    for i in range(n):  # b1_i + b2_i ≤ 1
        r = np.zeros(nv)
        r[i] = r[n + i] = 1.0
        rows.append(r), lo.append(-np.inf), hi.append(1.0)
    for k in range(2):  # each set nonempty
        r = np.zeros(nv)
        r[k * n : (k + 1) * n] = 1.0
        rows.append(r), lo.append(1.0), hi.append(np.inf)
    integrality = np.ones(nv)
    bounds = Bounds(np.zeros(nv), np.r_[np.ones(2 * n), n])
    limit = time_limit if time_limit is not None else (None if n <= EXACT_N else TIME_LIMIT_S)
    res = milp(
        c,
        constraints=LinearConstraint(np.array(rows), lo, hi),
        integrality=integrality,
        bounds=bounds,
        options={"time_limit": limit} if limit else {},
    )
    if res.x is None:
        raise RuntimeError(f"the robustness programme found no feasible point: {res.message}")
    upper = int(round(res.fun))
    proven = res.status == 0
    bound = getattr(res, "mip_dual_bound", None)
    lower = upper if proven else int(math.ceil((bound if bound is not None else 0.0) - 1e-9))
    x = np.round(res.x).astype(int)
    witness = [[int(i) + 1 for i in np.flatnonzero(x[:n])], [int(i) + 1 for i in np.flatnonzero(x[n : 2 * n])]]
    return {"r": upper if proven else None, "exact": proven, "lower": lower, "upper": upper, "witness": witness}


def rs_robustness(adjacency: np.ndarray, r: int) -> int | None:
    """The largest s for which the digraph is (r, s)-robust (0 if not even (r, 1)), by enumerating
    every pair of disjoint nonempty sets; None beyond ``ENUMERATE_N`` followers."""
    a = _links(adjacency)
    n = a.shape[0]
    if n > ENUMERATE_N:
        return None
    if n < 2:
        return n
    best = n  # s ≤ n always
    # every assignment of each follower to S1 (1), S2 (2) or neither (0), in blocks
    labels = np.array(list(itertools.product((0, 1, 2), repeat=n)), dtype=np.int8)
    for start in range(0, labels.shape[0], 200_000):
        lab = labels[start : start + 200_000]
        s1, s2 = lab == 1, lab == 2
        keep = s1.any(axis=1) & s2.any(axis=1)
        s1, s2 = s1[keep], s2[keep]
        if not s1.size:
            continue
        # in-neighbours outside S_k of each member: d_i − |N_i ∩ S_k|
        deg = a.sum(axis=1)
        out1 = deg[None, :] - s1.astype(float) @ a.T
        out2 = deg[None, :] - s2.astype(float) @ a.T
        x1 = s1 & (out1 >= r)
        x2 = s2 & (out2 >= r)
        all1 = (x1 == s1).all(axis=1)
        all2 = (x2 == s2).all(axis=1)
        total = x1.sum(axis=1) + x2.sum(axis=1)
        bad = ~(all1 | all2)
        if bad.any():
            best = min(best, int(total[bad].min()))
    return best


def robustness(adjacency: np.ndarray, pinning: np.ndarray) -> dict:
    """The followers' digraph's r (and (r, s)), the largest F a W-MSR filter tolerates on it, and
    the leader's part (trusted, not filtered): which followers hear it."""
    rr = r_robustness(adjacency)
    r = rr["r"] if rr["exact"] else rr["lower"]
    s = rs_robustness(adjacency, r) if r > 0 else None
    f_local = None
    if adjacency.shape[0] <= ENUMERATE_N:
        f_local = 0
        for f in range(1, adjacency.shape[0]):
            if rs_robustness(adjacency, f + 1) >= f + 1:  # (F + 1, F + 1)-robust
                f_local = f
            else:
                break
    pinned = [int(i) + 1 for i in np.flatnonzero(np.asarray(pinning) > 0)]
    return {
        "r_robustness": rr["r"],
        "r_exact": rr["exact"],
        "r_bounds": [rr["lower"], rr["upper"]],
        "r_witness": rr["witness"],
        "rs_robustness": None if s is None else [r, s],
        "max_f_total": max((r - 1) // 2, 0),  # (2F + 1)-robust
        "max_f_local": f_local,  # (F + 1, F + 1)-robust; None where not enumerated
        "leader": {
            "pinned": pinned,
            "n_pinned": len(pinned),
            "note": "the leader is trusted and not filtered; the robustness is of the followers' digraph alone",
        },
        "method": (
            f"r: mixed-integer programme (HiGHS), exact up to {EXACT_N} followers; (r, s): enumeration, up to "
            f"{ENUMERATE_N} followers"
        ),
    }

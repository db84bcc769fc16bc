"""State observer (12)/(15) and its Lyapunov matrix (13).

    x̂' = A_i·x̂ + w,   w = Ŵᵀ·Ψ(y) + l·y + b·u_d,   A_i = A − l·cᵀ          (12), (15)
    A_iᵀ·P + P·A_i = −Q                                                      (13)

A is the n×n shift matrix, c = e_1, b = e_n.  The observer is linear in x̂ with its drive w
held over a sample, so it is discretised exactly under a zero-order hold:
x̂_{k+1} = A_d·x̂_k + B_d·w_k with A_d = e^{A_i·dt}, B_d = ∫_0^dt e^{A_i·s} ds (both from one
``scipy.linalg.expm``).  :func:`observer_drive` is the law (one agent); the discrete update and
the continuous right-hand side :func:`observer_rhs` both use it.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov

from arms.core.jit import law

__all__ = [
    "shift_matrix",
    "observer_matrix",
    "check_hurwitz",
    "lyapunov_P",
    "zoh_matrices",
    "observer_drive",
    "observer_update",
    "observer_rhs",
]


def shift_matrix(n: int) -> np.ndarray:
    """A of (12): ones on the superdiagonal."""
    return np.eye(n, k=1)


def observer_matrix(l_gain: np.ndarray) -> np.ndarray:
    """A_i = A − l·cᵀ of (12) and (15)."""
    l_gain = np.asarray(l_gain, dtype=float)
    n = l_gain.size
    a = shift_matrix(n)
    a[:, 0] -= l_gain
    return a


def check_hurwitz(l_gain: np.ndarray) -> np.ndarray:
    """Eigenvalues of A − l·cᵀ; raise ValueError (printing them) if not Hurwitz."""
    eig = np.linalg.eigvals(observer_matrix(l_gain))
    if not np.all(eig.real < 0):
        shown = ", ".join(f"{e.real:+.4g}{e.imag:+.4g}j" for e in eig)
        raise ValueError(f"observer gain l={list(np.ravel(l_gain))} gives A - l c^T not Hurwitz: eigenvalues {shown}")
    return eig


def lyapunov_P(l_gain: np.ndarray, Q: np.ndarray | None = None, form: str = "eq13") -> np.ndarray:
    """P of (13) for gain l and Q (default I).

    ``form="eq13"`` solves A_iᵀ·P + P·A_i = −Q as printed in the paper.  ``form="transposed"``
    solves A_i·P + P·A_iᵀ = −Q, the equation the paper's printed P matrices actually satisfy
    (see docs/paper-notes.md).
    """

    a_i = observer_matrix(l_gain)
    n = a_i.shape[0]
    q = np.eye(n) if Q is None else np.asarray(Q, dtype=float)
    if form == "eq13":
        return solve_continuous_lyapunov(a_i.T, -q)  # (13)
    if form == "transposed":
        return solve_continuous_lyapunov(a_i, -q)
    raise ValueError(f"unknown Lyapunov form {form!r}: use 'eq13' or 'transposed'")


def zoh_matrices(l_gain: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(A_d, B_d) of the exact zero-order-hold discretisation of (15)."""

    a_i = observer_matrix(l_gain)
    n = a_i.shape[0]
    big = np.zeros((2 * n, 2 * n))
    big[:n, :n] = a_i
    big[:n, n:] = np.eye(n)
    e = expm(big * dt)
    return e[:n, :n], e[:n, n:]


@law(inline="always")
def observer_drive(nn, l_gain, y, u_d, w):  # (12)
    """The drive w = Ŵᵀ·Ψ(y) + l·y + e_n·u_d of x̂' = A_i·x̂ + w, one agent, into ``w`` (n,)."""
    n = nn.size
    for k in range(n):
        w[k] = nn[k] + l_gain[k] * y
    w[n - 1] += u_d


@law(inline="always")
def observer_update(ad, bd, xhat, w, scratch):
    """x̂ ← A_d·x̂ + B_d·w in place (one agent; ``scratch`` (n,) is work space)."""
    n = xhat.size
    for r in range(n):
        acc = 0.0
        for c in range(n):
            acc += ad[r, c] * xhat[c] + bd[r, c] * w[c]
        scratch[r] = acc
    for r in range(n):
        xhat[r] = scratch[r]


def observer_rhs(xhat: np.ndarray, nn: np.ndarray, u_d: np.ndarray, y: np.ndarray, l_gain: np.ndarray) -> np.ndarray:
    """x̂' = A_i·x̂ + w for every agent: xhat, nn (N, n), u_d, y (N,), l_gain (n,) -> (N, n)."""
    xhat = np.atleast_2d(np.asarray(xhat, float))
    a_i = observer_matrix(l_gain)
    w = np.empty(xhat.shape[1])
    out = np.empty_like(xhat)
    lg = np.asarray(l_gain, float)
    for i in range(xhat.shape[0]):
        observer_drive(np.ascontiguousarray(nn[i], dtype=float), lg, float(y[i]), float(u_d[i]), w)
        out[i] = a_i @ xhat[i] + w
    return out

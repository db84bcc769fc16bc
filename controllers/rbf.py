"""Gaussian RBF networks (1): h(z) = Wᵀ·Ψ(z), Ψ_j(z) = exp(−‖z − μ_j‖² / η_j²).

The paper gives no centres or widths.  The project's choice (docs/paper-notes.md): p centres
evenly spaced on [lo, hi] on every input coordinate ("diagonal" centres μ_j = c_j·1_q), one
width η for all nodes.  For the neighbour network Φ_{i,1}(ȳ_i), ȳ_i = [y_i, y_j for j ∈ N_i],
the input dimension q_i = 1 + |N_i| differs per agent; with diagonal centres the squared
distance is V + q·(c − μ)² (μ and V the mean and spread of the coordinates), a Gaussian in the
centre again, so a whole row of the basis costs two exponentials (:func:`_gaussian_row`).

:func:`psi_basis` and :func:`phi_basis` are the laws (one agent, compiled and plain);
:func:`scalar_basis`, :func:`neighbour_basis` apply them over the agent axis, and
:func:`gaussian_basis` is the general form of (1), kept for checks.
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec
import numpy as np

from arms.core.jit import law
from arms.core.section import FieldError, Section, doc

__all__ = ["RBFLayout", "gaussian_basis", "psi_basis", "phi_basis", "row_ratio", "scalar_basis", "neighbour_basis"]


class RBFLayout(Section, frozen=True):
    """p Gaussian nodes with diagonal centres on [lo, hi] and width η.

    Parameters
    ----------
    lo, hi : float
        Range of the centres (same unit as the network input).
    nodes : int
        Number of nodes p >= 2.
    width : float
        Gaussian width η > 0.
    scale_width_with_dim : bool
        For a q-dimensional input, use η·sqrt(q) so that the basis does not vanish as q grows
        (used for Φ_{i,1}, whose q grows with |N_i|).
    """

    lo: Annotated[float, doc("lowest centre (unit of the input)")] = -3.0
    hi: Annotated[float, doc("highest centre (unit of the input)")] = 3.0
    nodes: Annotated[int, doc("number of nodes p"), msgspec.Meta(ge=2)] = 12
    width: Annotated[float, doc("Gaussian width η"), msgspec.Meta(gt=0)] = 2.0
    scale_width_with_dim: Annotated[bool, doc("width η·sqrt(q) for a q-dimensional input")] = True

    def check(self) -> None:
        if not self.hi > self.lo:
            raise FieldError(("lo", "hi"), "must satisfy lo < hi")
        if int(self.nodes) < 2:
            raise FieldError(("nodes",), "must be >= 2")
        if not self.width > 0:
            raise FieldError(("width",), "must be > 0")

    @property
    def centres(self) -> np.ndarray:
        """(p,) centre coordinates c_j."""
        return np.linspace(self.lo, self.hi, int(self.nodes))

    def width2(self, dims: np.ndarray) -> np.ndarray:
        """η² per agent for inputs of dimension ``dims`` (η²·q if the width scales with q)."""
        dims = np.asarray(dims, float)
        return (self.width**2) * (dims if self.scale_width_with_dim else np.ones_like(dims))


def gaussian_basis(z: np.ndarray, centres: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """Ψ(z) of (1) for general centres: z (N, q), centres (p, q), widths (p,) -> (N, p)."""
    z = np.atleast_2d(z)
    d2 = ((z[:, None, :] - centres[None, :, :]) ** 2).sum(axis=-1)
    return np.exp(-d2 / widths**2)


@law
def row_ratio(q, centres, width2):
    """κ = exp(−2qΔ²/η²) of :func:`_gaussian_row` for evenly spaced centres Δ apart (a constant of
    the layout, the input dimension q and the width: computed once per agent)."""
    p = centres.size
    delta = (centres[p - 1] - centres[0]) / (p - 1)
    return math.exp(-2.0 * q * delta * delta / width2)


@law(inline="always")
def _gaussian_row(mu, q, anchor0, centres, width2, kappa, out):
    """out[j] = exp(−anchor0/width2 − q (c_j − μ)²/width2) for evenly spaced centres c_j.

    The Gaussians of neighbouring centres differ by a factor that itself changes by a constant:
    e_{j+1}/e_j = exp((2q(μ − c_j)Δ − qΔ²)/w²), and that ratio is multiplied by κ = exp(−2qΔ²/w²)
    (:func:`row_ratio`) from one centre to the next; the ratio going down is κ over the ratio
    going up.  So the row takes two exponentials, evaluated at the centre nearest to μ (where the
    value is largest) and carried outwards by products, instead of one per centre; each product
    adds one rounding (≲ p·1e-16 relative).
    """
    p = centres.size
    if not (math.isfinite(mu) and math.isfinite(anchor0)):
        for j in range(p):  # a non-finite input gives the direct formula's NaN / 0 per centre
            out[j] = math.exp(-(anchor0 + q * (centres[j] - mu) ** 2) / width2)
        return
    delta = (centres[p - 1] - centres[0]) / (p - 1)
    jc = int(round((mu - centres[0]) / delta))
    jc = min(max(jc, 0), p - 1)
    d = mu - centres[jc]
    qd2 = q * delta * delta
    e0 = math.exp(-(anchor0 + q * d * d) / width2)
    out[jc] = e0
    r_up = math.exp((2.0 * q * d * delta - qd2) / width2)
    e, r = e0, r_up
    for j in range(jc + 1, p):
        e *= r
        r *= kappa
        out[j] = e
    e, r = e0, kappa / r_up
    for j in range(jc - 1, -1, -1):
        e *= r
        r *= kappa
        out[j] = e


@law(inline="always")
def psi_basis(y, centres, width2, kappa, out):  # (1), (10)
    """Ψ(y_i) for a scalar input, into ``out`` (p,): Ψ_j = exp(−(y_i − c_j)²/η²); κ = row_ratio(1, ...)."""
    _gaussian_row(y, 1.0, 0.0, centres, width2, kappa, out)


@law(inline="always")
def phi_basis(y, y_nbr, count, centres, width2, kappa, out):
    """Φ_{i,1}(ȳ_i), ȳ_i = [y_i, y_nbr[0..count−1]], diagonal centres, into ``out`` (p1,);
    κ = row_ratio(1 + count, ...).

    With the q = 1 + count coordinates of mean μ and V = Σ (v − μ)²,
    ‖ȳ_i − c·1‖² = Σ (v − c)² = V + q (c − μ)²: a Gaussian in c again.
    """
    q = 1.0 + count
    s1 = y
    for k in range(count):
        s1 += y_nbr[k]
    mu = s1 / q
    v = (y - mu) * (y - mu)
    for k in range(count):
        v += (y_nbr[k] - mu) * (y_nbr[k] - mu)
    _gaussian_row(mu, q, v, centres, width2, kappa, out)


def scalar_basis(y: np.ndarray, layout: RBFLayout) -> np.ndarray:
    """Ψ(y_i) for every agent: (N,) -> (N, p)."""
    y = np.asarray(y, float)
    out = np.empty((y.size, int(layout.nodes)))
    c = layout.centres
    w2 = float(layout.width**2)
    kappa = row_ratio(1.0, c, w2)
    for i in range(y.size):
        psi_basis(float(y[i]), c, w2, kappa, out[i])
    return out


def neighbour_basis(
    y: np.ndarray, msg_y: np.ndarray, nbr_index: np.ndarray, nbr_count: np.ndarray, layout: RBFLayout
) -> np.ndarray:
    """Φ_{i,1}(ȳ_i) for every agent: own outputs y (N,), the outputs in the messages msg_y (N,),
    the padded neighbour table (N, K) and the neighbour counts (N,) -> (N, p1)."""
    y = np.asarray(y, float)
    out = np.empty((y.size, int(layout.nodes)))
    w2 = layout.width2(1.0 + np.asarray(nbr_count, float))
    c = layout.centres
    for i in range(y.size):
        nb = np.ascontiguousarray(np.asarray(msg_y, float)[nbr_index[i]])
        kappa = row_ratio(1.0 + nbr_count[i], c, float(w2[i]))
        phi_basis(float(y[i]), nb, int(nbr_count[i]), c, float(w2[i]), kappa, out[i])
    return out

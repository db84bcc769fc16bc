"""Gaussian RBF networks (1): h(z) = Wᵀ·Ψ(z), Ψ_j(z) = exp(−‖z − μ_j‖² / η_j²).

The paper gives no centres or widths.  The project's choice (docs/paper-notes.md): p centres
evenly spaced on [lo, hi] on every input coordinate ("diagonal" centres μ_j = c_j·1_q), one
width η for all nodes.  For the neighbour network Φ_{i,1}(ȳ_i), ȳ_i = [y_i, y_j for j ∈ N_i],
the input dimension q_i = 1 + |N_i| differs per agent; with diagonal centres the squared
distance splits into a sum over the coordinates, computed per agent from its own output and
the outputs in its neighbours' messages.

:func:`psi_basis` and :func:`phi_basis` are the laws (one agent, compiled and plain);
:func:`scalar_basis`, :func:`neighbour_basis` apply them over the agent axis, and
:func:`gaussian_basis` is the general form of (1), kept for checks.
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec
import numpy as np

from ._jit import law
from .section import FieldError, Section, doc

__all__ = ["RBFLayout", "gaussian_basis", "psi_basis", "phi_basis", "scalar_basis", "neighbour_basis"]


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
def psi_basis(y, centres, width2, out):
    """Ψ(y_i) for a scalar input, into ``out`` (p,).  # (1), (10)"""
    for j in range(centres.size):
        d = y - centres[j]
        out[j] = math.exp(-d * d / width2)


@law
def phi_basis(y, y_nbr, count, centres, width2, out):
    """Φ_{i,1}(ȳ_i), ȳ_i = [y_i, y_nbr[0..count−1]], diagonal centres, into ``out`` (p1,).

    ‖ȳ_i − c·1‖² = (y_i − c)² + Σ_k (y_nbr[k] − c)².
    """
    for j in range(centres.size):
        d = y - centres[j]
        d2 = d * d
        for k in range(count):
            e = y_nbr[k] - centres[j]
            d2 += e * e
        out[j] = math.exp(-d2 / width2)


def scalar_basis(y: np.ndarray, layout: RBFLayout) -> np.ndarray:
    """Ψ(y_i) for every agent: (N,) -> (N, p)."""
    y = np.asarray(y, float)
    out = np.empty((y.size, int(layout.nodes)))
    c = layout.centres
    for i in range(y.size):
        psi_basis(float(y[i]), c, float(layout.width**2), out[i])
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
        phi_basis(float(y[i]), nb, int(nbr_count[i]), c, float(w2[i]), out[i])
    return out

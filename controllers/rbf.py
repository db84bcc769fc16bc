"""Gaussian RBF networks (1): h(z) = Wᵀ·Ψ(z), Ψ_j(z) = exp(−‖z − μ_j‖² / η_j²).

Arrays run over the agent axis: ``basis(Z)`` with Z of shape (N, q) returns (N, p).

The paper gives no centres or widths.  The project's choice (docs/paper-notes.md):
p centres evenly spaced on [lo, hi] on every input coordinate ("diagonal"
centres μ_j = c_j·1_q), one width η for all nodes.  For the neighbour network
Φ_{i,1}(ȳ_i), ȳ_i = [y_i, y_j for j ∈ N_i], the input dimension q_i = 1 + |N_i|
differs per agent; with diagonal centres the squared distance splits into sums
that a gather over the neighbour table computes for all agents at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["RBFLayout", "gaussian_basis", "scalar_basis", "neighbour_basis"]


@dataclass(frozen=True)
class RBFLayout:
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
        For a q-dimensional input, use η·sqrt(q) so that the basis does not vanish
        as q grows (used for Φ_{i,1}, whose q grows with |N_i|).
    """

    lo: float = -3.0
    hi: float = 3.0
    nodes: int = 12
    width: float = 2.0
    scale_width_with_dim: bool = True

    def __post_init__(self) -> None:
        if not (np.isfinite(self.lo) and np.isfinite(self.hi) and self.hi > self.lo):
            raise ValueError(f"RBF centre range needs lo < hi, got [{self.lo}, {self.hi}]")
        if int(self.nodes) < 2:
            raise ValueError(f"RBF needs at least 2 nodes, got {self.nodes}")
        if not self.width > 0:
            raise ValueError(f"RBF width must be > 0, got {self.width}")

    @property
    def centres(self) -> np.ndarray:
        """(p,) centre coordinates c_j."""
        return np.linspace(self.lo, self.hi, int(self.nodes))


def gaussian_basis(z: np.ndarray, centres: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """Ψ(z) of (1) for general centres.  # (1)

    Parameters
    ----------
    z : (N, q) inputs.
    centres : (p, q) centres μ_j.
    widths : (p,) widths η_j.

    Returns
    -------
    (N, p) basis values.
    """
    z = np.atleast_2d(z)
    d2 = ((z[:, None, :] - centres[None, :, :]) ** 2).sum(axis=-1)
    return np.exp(-d2 / widths**2)


def scalar_basis(y: np.ndarray, layout: RBFLayout) -> np.ndarray:
    """Ψ(y) for a scalar input per agent: (N,) -> (N, p).  # (1), (10)"""
    c = layout.centres
    return np.exp(-((y[:, None] - c[None, :]) ** 2) / layout.width**2)


def neighbour_basis(
    y: np.ndarray,
    msg_y: np.ndarray,
    nbr_index: np.ndarray,
    nbr_mask: np.ndarray,
    layout: RBFLayout,
) -> np.ndarray:
    """Φ_{i,1}(ȳ_i) with ȳ_i = [y_i, y_j for j ∈ N_i] and diagonal centres.  # (17), (23)

    ‖ȳ_i − c·1‖² = (y_i − c)² + Σ_{j∈N_i} (y_j − c)².

    Parameters
    ----------
    y : (N,) own outputs.
    msg_y : (N,) the outputs in the neighbours' messages (only rows in N_i are read).
    nbr_index, nbr_mask : (N, K) padded neighbour table and its 0/1 mask.
    layout : RBFLayout

    Returns
    -------
    (N, p) basis values.
    """
    c = layout.centres
    yn = msg_y[nbr_index]  # (N, K), gathered from neighbours only
    d2 = (y[:, None] - c[None, :]) ** 2
    d2 = d2 + np.einsum("ik,ikp->ip", nbr_mask, (yn[:, :, None] - c[None, None, :]) ** 2)
    width = layout.width
    if layout.scale_width_with_dim:
        q = 1.0 + nbr_mask.sum(axis=1)
        width2 = (width**2) * q[:, None]
    else:
        width2 = width**2
    return np.exp(-d2 / width2)

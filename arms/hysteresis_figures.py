"""The paper's Figs. 1–3: the Bouc–Wen loop, its inverse, and the identity H(H^I(u_d)) = u_d (Lemma 1)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controllers.hysteresis import BoucWenParams, bouc_wen_step, initial_state, inverse_step

from .figures import legend_beside, log_nonzero, plt, save

__all__ = ["hysteresis_figures"]


def hysteresis_figures(out: Path, p=None, samples: int = 4000) -> list[Path]:
    """Fig. 1 (the loop u vs v), Fig. 2 (the inverse v vs u_d), Fig. 3 (H(H^I(u_d)) = u_d);
    ``p`` a :class:`controllers.hysteresis.BoucWenParams` (default: the paper's)."""
    p = p or BoucWenParams()
    out = Path(out)
    prm = f"ρ1 = {p.rho1}, ρ2 = {p.rho2}, β = {p.beta}, χ = {p.chi}, m = {p.m}"
    t = np.linspace(0.0, 4.0 * np.pi, samples)
    v = (0.5 + 0.25 * t) * np.sin(2.0 * t)  # growing amplitude: nested loops
    st = initial_state(1)
    u = np.empty_like(v)
    for k, vk in enumerate(v):
        st, uk = bouc_wen_step(p, st, np.array([vk]))
        u[k] = uk[0]
    paths = []
    fig, ax = plt.subplots(figsize=(7.0, 4.5))
    ax.plot(v, u, lw=1.0, label="u = H(v)")
    ax.plot(v, p.rho1 * v, "k:", lw=0.8, label="ρ1·v (linear part)")
    ax.set_xlabel("actuator input v")
    ax.set_ylabel("actuator output u = H(v)")
    ax.set_title(f"Fig. 1  Bouc–Wen hysteresis\n{prm}", fontsize=8)
    legend_beside(ax, 2)
    paths.append(save(fig, out / "fig1_hysteresis.png", top=0.9))

    ud = 3.0 * np.sin(t) + 1.5 * np.sin(3.3 * t)
    inv, act = initial_state(1), initial_state(1)
    vv, uu = np.empty_like(ud), np.empty_like(ud)
    for k, x in enumerate(ud):
        inv, vk = inverse_step(p, inv, np.array([x]))
        act, uk = bouc_wen_step(p, act, vk)
        vv[k], uu[k] = vk[0], uk[0]
    fig, ax = plt.subplots(figsize=(7.0, 4.5))
    ax.plot(ud, vv, lw=1.0, label="v = H^I(u_d)")
    ax.plot(ud, ud / p.rho1, "k:", lw=0.8, label="u_d/ρ1 (no hysteresis)")
    ax.set_xlabel("designed control u_d")
    ax.set_ylabel("actuator input v = H^I(u_d)")
    ax.set_title(f"Fig. 2  Right inverse of the Bouc–Wen hysteresis\n{prm}", fontsize=8)
    legend_beside(ax, 2)
    paths.append(save(fig, out / "fig2_inverse.png", top=0.9))

    fig, axes = plt.subplots(2, 1, figsize=(9.0, 5.5), sharex=True)
    axes[0].plot(t, ud, lw=2.5, alpha=0.5, label="u_d")
    axes[0].plot(t, uu, "k--", lw=1.0, label="u = H(H^I(u_d))")
    axes[0].plot(t, vv, lw=0.8, label="v = H^I(u_d)")
    legend_beside(axes[0], 3)
    axes[0].set_ylabel("signal")
    axes[0].set_title(f"Fig. 3  Control signal through the inverse and the hysteresis\n{prm}", fontsize=8)
    err = np.abs(uu - ud)
    log_nonzero(axes[1], t, err, "|H(H^I(u_d)) − u_d|", "samples", ".", ms=2)
    axes[1].set_ylabel("|H(H^I(u_d)) − u_d| (non-zero samples)")
    axes[1].set_xlabel("t (path parameter)")
    paths.append(save(fig, out / "fig3_inverse_identity.png", top=0.92))
    return paths

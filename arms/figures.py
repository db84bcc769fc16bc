"""Figures like the paper's: Figs. 1–3 (hysteresis), 5–7 / 8–10 (a run), and comparisons."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from controllers.hysteresis import BoucWenParams, bouc_wen_step, initial_state, inverse_step  # noqa: E402

__all__ = ["run_figures", "hysteresis_figures", "comparison_figures"]


def _agent_lines(ax, t, data, label_prefix, lw=0.8):
    cmap = plt.get_cmap("tab20")
    for i in range(data.shape[1]):
        ax.plot(t, data[:, i], lw=lw, color=cmap(i % 20), label=f"{label_prefix}{i + 1}")


def run_figures(result, out: Path) -> list[Path]:
    """Outputs and leader (Fig. 5/8), observer errors (Fig. 6/9), controls (Fig. 7/10)."""
    out = Path(out)
    s = result.signals
    t = s["time"]
    if t.size == 0:
        return []
    name = result.scenario.name
    paths = []

    fig, axes = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    _agent_lines(axes[0], t, s["y"], "y")
    axes[0].plot(t, s["y0"], "k--", lw=1.6, label="y0")
    axes[0].set_ylabel("output")
    axes[0].legend(ncol=7, fontsize=7, loc="upper right")
    axes[0].set_title(f"{name} on {result.plant}: follower outputs y_i and leader y0")
    _agent_lines(axes[1], t, s["y"] - s["y0"][:, None], "e")
    axes[1].set_ylabel("y_i − y0")
    axes[1].set_xlabel("t [s]")
    t0, _ = result.metrics["settle_window"]
    lim = 4 * max(result.metrics["max_abs_tracking_error_settled"], 1e-3)
    if np.isfinite(lim):
        axes[1].set_ylim(-lim, lim)
        axes[1].axvspan(t0, t[-1], color="0.9", zorder=0)
        axes[1].text(t0, lim * 0.85, " settled window", fontsize=8)
    fig.tight_layout()
    paths.append(out / "outputs.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    est = result.scenario.controller_kind.estimate
    if est is None:  # a controller without an observer
        return paths + _controls(result, out, name, t, s)
    n = s["x"].shape[2]
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.3 * n + 0.6), sharex=True)
    e = s["x"] - s[est]
    for k in range(n):
        _agent_lines(axes[k], t, e[:, :, k], "e")
        axes[k].set_ylabel(f"e_i,{k + 1}")
    axes[0].set_title(f"{name} on {result.plant}: observer errors e_i = x_i − x̂_i")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    paths.append(out / "observer_errors.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths + _controls(result, out, name, t, s)


def _controls(result, out: Path, name: str, t, s) -> list[Path]:
    paths = []
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    _agent_lines(axes[0], t, s["u"], "u")
    axes[0].set_ylabel("u_i = H(v_i)")
    axes[0].set_yscale("symlog", linthresh=10)
    axes[0].set_title(f"{name} on {result.plant}: control signals (symlog scale)")
    _agent_lines(axes[1], t, s["v"], "v")
    axes[1].set_ylabel("v_i = H^I(u_d,i)")
    axes[1].set_yscale("symlog", linthresh=10)
    axes[1].set_xlabel("t [s]")
    fig.tight_layout()
    paths.append(out / "controls.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def hysteresis_figures(out: Path, p: BoucWenParams | None = None, samples: int = 4000) -> list[Path]:
    """Fig. 1 (the loop u vs v), Fig. 2 (the inverse v vs u_d), Fig. 3 (H(H^I(u_d)) = u_d)."""
    p = p or BoucWenParams()
    out = Path(out)
    t = np.linspace(0.0, 4.0 * np.pi, samples)
    v = (0.5 + 0.25 * t) * np.sin(2.0 * t)  # growing amplitude: nested loops
    st = initial_state(1)
    u = np.empty_like(v)
    for k, vk in enumerate(v):
        st, uk = bouc_wen_step(p, st, np.array([vk]))
        u[k] = uk[0]
    paths = []
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    ax.plot(v, u, lw=1.0)
    ax.plot(v, p.rho1 * v, "k:", lw=0.8, label="ρ1·v")
    ax.set_xlabel("v")
    ax.set_ylabel("u = H(v)")
    ax.set_title(f"Fig. 1  Bouc–Wen hysteresis (ρ1={p.rho1}, ρ2={p.rho2}, β={p.beta}, χ={p.chi}, m={p.m})")
    ax.title.set_fontsize(8)
    ax.legend()
    fig.tight_layout()
    paths.append(out / "fig1_hysteresis.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    ud = 3.0 * np.sin(t) + 1.5 * np.sin(3.3 * t)
    inv, act = initial_state(1), initial_state(1)
    vv, uu = np.empty_like(ud), np.empty_like(ud)
    for k, x in enumerate(ud):
        inv, vk = inverse_step(p, inv, np.array([x]))
        act, uk = bouc_wen_step(p, act, vk)
        vv[k], uu[k] = vk[0], uk[0]
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    ax.plot(ud, vv, lw=1.0)
    ax.set_xlabel("u_d")
    ax.set_ylabel("v = H^I(u_d)")
    ax.set_title("Fig. 2  Right inverse of the Bouc–Wen hysteresis")
    fig.tight_layout()
    paths.append(out / "fig2_inverse.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(2, 1, figsize=(7.5, 5.5), sharex=True)
    axes[0].plot(t, ud, lw=2.5, alpha=0.5, label="u_d")
    axes[0].plot(t, uu, "k--", lw=1.0, label="u = H(H^I(u_d))")
    axes[0].plot(t, vv, lw=0.8, label="v = H^I(u_d)")
    axes[0].legend(fontsize=8)
    axes[0].set_title("Fig. 3  Control signal through the inverse and the hysteresis")
    axes[1].semilogy(t, np.abs(uu - ud) + 1e-18, lw=0.8)
    axes[1].set_ylabel("|H(H^I(u_d)) − u_d|")
    axes[1].set_xlabel("t (path parameter)")
    fig.tight_layout()
    paths.append(out / "fig3_inverse_identity.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def comparison_figures(res_a, res_b, out: Path) -> list[Path]:
    """Overlay tracking error and control of two runs (e.g. analytic vs MuJoCo)."""
    out = Path(out)
    n = min(res_a.time.size, res_b.time.size)
    t = res_a.time[:n]
    paths = []
    fig, axes = plt.subplots(3, 1, figsize=(9, 8.5), sharex=True)
    for res, style, lw in ((res_a, "-", 1.4), (res_b, "--", 0.9)):
        e = res.signals["y"][:n] - res.signals["y0"][:n, None]
        axes[0].plot(t, np.sqrt(np.mean(e**2, axis=1)), style, lw=lw, label=res.plant)
        axes[1].plot(t, res.signals["u"][:n, 0], style, lw=lw, label=f"{res.plant}, agent 1")
    diff = np.abs(res_a.signals["y"][:n] - res_b.signals["y"][:n]).max(axis=1)
    axes[2].semilogy(t, diff + 1e-16, lw=0.9)
    axes[0].set_ylabel("RMS over agents of y_i − y0")
    axes[0].set_yscale("log")
    axes[0].legend()
    axes[0].set_title(f"{res_a.scenario.name}: {res_a.plant} vs {res_b.plant}")
    axes[1].set_ylabel("u_1")
    axes[1].set_yscale("symlog", linthresh=10)
    axes[1].legend()
    axes[2].set_ylabel("max_i |y_i(a) − y_i(b)|")
    axes[2].set_xlabel("t [s]")
    fig.tight_layout()
    paths.append(out / "comparison.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths

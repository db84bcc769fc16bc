"""Figures like the paper's: Figs. 1–3 (hysteresis), 5–7 / 8–10 (a run), and comparisons.

Every axis names its quantity and unit (from the plant model: rad and N·m for the arms; the
numerical MAS of Example 1 is dimensionless), every figure with several curves has a legend,
and long signals are drawn as a min/max envelope of at most a few thousand points per curve
(every extreme kept, so chattering stays visible) rather than every sample.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from controllers.hysteresis import BoucWenParams, bouc_wen_step, initial_state, inverse_step  # noqa: E402

__all__ = ["run_figures", "hysteresis_figures", "comparison_figures", "envelope"]

MAX_POINTS = 3000  # drawn per curve
DPI = 110


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) reduced to at most ``max_points`` rows, keeping each bucket's min and max (y: (K,) or (K, m))."""
    K = t.size
    if K <= max_points:
        return t, y
    buckets = max_points // 2
    edges = np.linspace(0, K, buckets + 1).astype(int)
    y2 = y.reshape(K, -1)
    lo = np.minimum.reduceat(y2, edges[:-1], axis=0)
    hi = np.maximum.reduceat(y2, edges[:-1], axis=0)
    tt = np.repeat(0.5 * (t[edges[:-1]] + t[np.minimum(edges[1:], K) - 1]), 2)
    yy = np.empty((2 * buckets, y2.shape[1]))
    yy[0::2], yy[1::2] = lo, hi
    return tt, yy.reshape(2 * buckets, *y.shape[1:])


def _units(result) -> tuple[str, str, str]:
    """(unit of y, unit of ẏ, unit of u) of the run's plant model, as ' [rad]' or ''."""
    u = result.scenario.plant_model.output_unit
    if not u:
        return "", "", ""
    return f" [{u}]", f" [{u}/s]", " [N·m]"


def _agent_lines(ax, t, data, label_prefix, lw=0.8):
    tt, dd = envelope(t, data)
    cmap = plt.get_cmap("tab20")
    for i in range(data.shape[1]):
        ax.plot(tt, dd[:, i], lw=lw, color=cmap(i % 20), label=f"{label_prefix}{i + 1}")


def _legend(ax, n: int) -> None:
    ax.legend(ncol=min(n, 7), fontsize=7, loc="upper right", framealpha=0.7)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def run_figures(result, out: Path) -> list[Path]:
    """Outputs and leader (Fig. 5/8), observer errors (Fig. 6/9), controls (Fig. 7/10)."""
    out = Path(out)
    s = result.signals
    t = s["time"]
    if t.size == 0:
        return []
    name = result.scenario.label
    uy, udy, uu = _units(result)
    N = s["y"].shape[1]
    paths = []

    fig, axes = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    _agent_lines(axes[0], t, s["y"], "y")
    tt, y0 = envelope(t, s["y0"])
    axes[0].plot(tt, y0, "k--", lw=1.6, label="y0")
    axes[0].set_ylabel(f"output y_i, leader y0{uy}")
    _legend(axes[0], N + 1)
    axes[0].set_title(f"{name} on {result.plant}: follower outputs y_i and leader y0")
    _agent_lines(axes[1], t, s["y"] - s["y0"][:, None], "e")
    axes[1].set_ylabel(f"tracking error y_i − y0{uy}")
    axes[1].set_xlabel("t [s]")
    _legend(axes[1], N)
    t0, _ = result.metrics["settle_window"]
    lim = 4 * max(result.metrics["max_abs_tracking_error_settled"], 1e-3)
    if np.isfinite(lim):
        axes[1].set_ylim(-lim, lim)
        axes[1].axvspan(t0, t[-1], color="0.9", zorder=0)
        axes[1].text(t0, lim * 0.85, " settled window (scale: 4 × its max |error|)", fontsize=8)
    paths.append(_save(fig, out / "outputs.png"))

    est = result.scenario.controller_kind.estimate
    if est is not None:  # a controller with an observer
        n = s["x"].shape[2]
        fig, axes = plt.subplots(n, 1, figsize=(9, 2.3 * n + 0.6), sharex=True)
        e = s["x"] - s[est]
        units = [uy, udy] + [""] * n  # angle and angular velocity of the arms; Example 1 has no units
        for k in range(n):
            _agent_lines(axes[k], t, e[:, :, k], "agent ")
            axes[k].set_ylabel(f"e_i,{k + 1} = x_i,{k + 1} − x̂_i,{k + 1}{units[k]}")
        _legend(axes[0], N)
        axes[0].set_title(f"{name} on {result.plant}: observer errors e_i = x_i − x̂_i")
        axes[-1].set_xlabel("t [s]")
        paths.append(_save(fig, out / "observer_errors.png"))

    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    _agent_lines(axes[0], t, s["u"], "u")
    axes[0].set_ylabel(f"torque u_i = H(v_i){uu}")
    axes[0].set_yscale("symlog", linthresh=10)
    axes[0].set_title(f"{name} on {result.plant}: control signals (symlog scale, linear within ±10)")
    _legend(axes[0], N)
    _agent_lines(axes[1], t, s["v"], "v")
    axes[1].set_ylabel("actuator input v_i = H^I(u_d,i)")
    axes[1].set_yscale("symlog", linthresh=10)
    axes[1].set_xlabel("t [s]")
    _legend(axes[1], N)
    paths.append(_save(fig, out / "controls.png"))
    return paths


def hysteresis_figures(out: Path, p: BoucWenParams | None = None, samples: int = 4000) -> list[Path]:
    """Fig. 1 (the loop u vs v), Fig. 2 (the inverse v vs u_d), Fig. 3 (H(H^I(u_d)) = u_d)."""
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
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    ax.plot(v, u, lw=1.0, label="u = H(v)")
    ax.plot(v, p.rho1 * v, "k:", lw=0.8, label="ρ1·v (linear part)")
    ax.set_xlabel("actuator input v")
    ax.set_ylabel("actuator output u = H(v)")
    ax.set_title(f"Fig. 1  Bouc–Wen hysteresis ({prm})", fontsize=8)
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "fig1_hysteresis.png"))

    ud = 3.0 * np.sin(t) + 1.5 * np.sin(3.3 * t)
    inv, act = initial_state(1), initial_state(1)
    vv, uu = np.empty_like(ud), np.empty_like(ud)
    for k, x in enumerate(ud):
        inv, vk = inverse_step(p, inv, np.array([x]))
        act, uk = bouc_wen_step(p, act, vk)
        vv[k], uu[k] = vk[0], uk[0]
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    ax.plot(ud, vv, lw=1.0, label="v = H^I(u_d)")
    ax.plot(ud, ud / p.rho1, "k:", lw=0.8, label="u_d/ρ1 (no hysteresis)")
    ax.set_xlabel("designed control u_d")
    ax.set_ylabel("actuator input v = H^I(u_d)")
    ax.set_title(f"Fig. 2  Right inverse of the Bouc–Wen hysteresis ({prm})", fontsize=8)
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "fig2_inverse.png"))

    fig, axes = plt.subplots(2, 1, figsize=(7.5, 5.5), sharex=True)
    axes[0].plot(t, ud, lw=2.5, alpha=0.5, label="u_d")
    axes[0].plot(t, uu, "k--", lw=1.0, label="u = H(H^I(u_d))")
    axes[0].plot(t, vv, lw=0.8, label="v = H^I(u_d)")
    axes[0].legend(fontsize=8)
    axes[0].set_ylabel("signal")
    axes[0].set_title(f"Fig. 3  Control signal through the inverse and the hysteresis ({prm})", fontsize=8)
    err = np.abs(uu - ud)
    nz = err > 0
    axes[1].semilogy(t[nz], err[nz], ".", ms=2, label="|H(H^I(u_d)) − u_d| (non-zero samples)")
    axes[1].set_ylabel("|H(H^I(u_d)) − u_d|")
    axes[1].set_xlabel("t (path parameter)")
    axes[1].legend(fontsize=8, loc="upper right")
    axes[1].text(
        0.01,
        0.05,
        f"exactly zero at {int((~nz).sum())} of {err.size} samples (not drawn)",
        transform=axes[1].transAxes,
        fontsize=8,
    )
    paths.append(_save(fig, out / "fig3_inverse_identity.png"))
    return paths


def comparison_figures(res_a, res_b, out: Path) -> list[Path]:
    """Overlay tracking error and control of two runs (the analytic plant and MuJoCo)."""
    out = Path(out)
    n = min(res_a.time.size, res_b.time.size)
    t = res_a.time[:n]
    uy, _, uu = _units(res_a)
    fig, axes = plt.subplots(3, 1, figsize=(9, 8.5), sharex=True)
    for res, style, lw in ((res_a, "-", 1.4), (res_b, "--", 0.9)):
        e = res.signals["y"][:n] - res.signals["y0"][:n, None]
        tt, rms = envelope(t, np.sqrt(np.mean(e**2, axis=1)))
        axes[0].plot(tt, rms, style, lw=lw, label=f"{res.plant} plant")
        tt, u1 = envelope(t, res.signals["u"][:n, 0])
        axes[1].plot(tt, u1, style, lw=lw, label=f"{res.plant} plant, agent 1")
    diff = np.abs(res_a.signals["y"][:n] - res_b.signals["y"][:n]).max(axis=1)
    tt, dd = envelope(t, diff)
    axes[2].semilogy(
        tt, np.maximum(dd, 1e-16), lw=0.9, label=f"max over agents of |y_i({res_a.plant}) − y_i({res_b.plant})|"
    )
    axes[0].set_ylabel(f"RMS over agents of y_i − y0{uy}")
    axes[0].set_yscale("log")
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"{res_a.scenario.label}: {res_a.plant} plant (solid) vs {res_b.plant} plant (dashed)")
    axes[1].set_ylabel(f"torque u_1{uu}")
    axes[1].set_yscale("symlog", linthresh=10)
    axes[1].legend(fontsize=8)
    axes[2].set_ylabel(f"plant difference{uy}")
    axes[2].set_xlabel("t [s]")
    axes[2].legend(fontsize=8)
    return [_save(fig, out / "comparison.png")]

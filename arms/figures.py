"""Figures like the paper's: Figs. 1–3 (hysteresis), 5–7 / 8–10 (a run), and comparisons.

Every axis names its quantity and unit (from the plant model: rad and N·m for the arms; the
numerical MAS of Example 1 is dimensionless), every figure with several curves has a legend,
and long signals are drawn as the min/max envelope the loop takes (:mod:`arms.envelopes`: every
extreme kept, so chattering stays visible) rather than every sample.  Up to
``DETAIL_AGENTS`` agents get a line each; a larger network is drawn as the band between the
lowest and highest agent at each time, its median, and the worst agent (the largest settled
RMS tracking error), so that a 1000-agent figure costs what a 12-agent one does.

The layout is fixed (no ``tight_layout``, which draws every figure twice) and PNGs are written
with light compression: drawing is what a run waits for at its end.
"""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import FuncFormatter, MaxNLocator  # noqa: E402

from .description import RunInfo  # noqa: E402

__all__ = ["RunFigures", "run_figures", "comparison_figures", "save", "log_nonzero", "legend_beside", "agent_style"]

DETAIL_AGENTS = 24  # up to this many agents, one line each; beyond, a band, the median and the worst
DPI = 110
PNG = {"compress_level": 1}  # zlib level: a few hundred kB per figure, written in milliseconds


def _info(result) -> RunInfo:
    """The :class:`arms.description.RunInfo` of a run result (sent along, or made from its scenario)."""
    info = getattr(result, "info", None)
    return info if info is not None else RunInfo.of(result.scenario, result.plant)


def _units(info: RunInfo) -> tuple[str, str, str]:
    """(unit of y, unit of ẏ, unit of u) of the run's plant model, as ' [rad]' or '' (dimensionless)."""
    u, ui = info.output_unit, info.input_unit
    return (f" [{u}]" if u else ""), (f" [{u}/s]" if u else ""), (f" [{ui}]" if ui else "")


# Paul Tol's "muted" qualitative scheme (colour-blind safe, distinct in grey too), then the same
# colours dashed and dotted: no two of up to 27 agents share a colour and a line style
AGENT_COLOURS = ("#CC6677", "#332288", "#DDCC77", "#117733", "#88CCEE", "#882255", "#44AA99", "#999933", "#AA4499")
AGENT_STYLES = ("-", "--", ":")


def agent_style(i: int) -> tuple[str, str]:
    """(colour, line style) of agent i (0-based) in every figure."""
    n = len(AGENT_COLOURS)
    return AGENT_COLOURS[i % n], AGENT_STYLES[(i // n) % len(AGENT_STYLES)]


def _symlog(ax, linthresh: float = 10.0) -> None:
    """A symlog y axis with plain tick labels (the default ones are mathtext, whose parser costs
    a tenth of a second to build in every fresh process)."""
    ax.set_yscale("symlog", linthresh=linthresh)
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))


def log_nonzero(ax, t, y, label: str, what: str, *style, **kw) -> None:
    """``y`` over ``t`` on a log axis: its exact zeros are not drawn (no floor), their count is written."""
    nz = y > 0
    ax.semilogy(t[nz], y[nz], *style, label=label, **kw)
    if not nz.all():
        ax.text(0.01, 0.05, f"exactly zero at {int((~nz).sum())} of {nz.size} {what} (not drawn)",
                transform=ax.transAxes, fontsize=8)  # fmt: skip


LEGEND_WIDTH = 1.5  # [in] the right margin that holds the legends, beside the axes (never over the data)


def legend_beside(ax, n: int) -> None:
    """The axes' legend right of it, in the margin :func:`save` leaves (``n`` entries)."""
    ax.legend(ncol=1 if n <= 14 else 2, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0),
              borderaxespad=0.0, framealpha=0.9, handlelength=2.2)  # fmt: skip


def stopped(metrics: dict) -> bool:
    """The run stopped before its planned end (it diverged or was interrupted)."""
    return metrics.get("status", "completed") not in ("completed", "failed_validation")


def mark_stop(axes, metrics: dict) -> None:
    """A run that did not complete: a line where it stopped, and why, on every axes."""
    if not stopped(metrics):
        return
    status = metrics["status"]
    t = float(metrics.get("simulated_time", 0.0))
    for k, ax in enumerate(axes):
        ax.axvline(t, color="k", lw=1.0, ls="-.", zorder=5)
        if k == 0:
            ax.text(t, 0.98, f"{status} at t = {t:g} s ", transform=ax.get_xaxis_transform(), ha="right",
                    va="top", fontsize=8, color="k", zorder=6,
                    bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1.0})  # fmt: skip


def _layout(fig, top: float = 0.94, left: float = 0.9, bottom: float = 0.55, legends: bool | None = None) -> None:
    """A fixed layout (no ``tight_layout``, which draws the figure twice), few ticks, titles at a fixed
    height; the left and bottom margins in inches (room for the tick labels and the axis label
    whatever the figure's size), the top one a fraction; the right one holds the legends (``legends``:
    whether it must, default whether an axes has one now)."""
    w, h = fig.get_size_inches()
    if legends is None:
        legends = any(ax.get_legend() is not None for ax in fig.axes)
    right = LEGEND_WIDTH if legends else 0.2
    fig.subplots_adjust(left=left / w, right=1.0 - right / w, bottom=bottom / h, top=top, hspace=0.12)
    for ax in fig.axes:
        if ax.get_title():  # placed at a fixed height: matplotlib would measure every tick label for it
            ax.set_title(ax.get_title(), y=1.0, pad=4, fontsize=9)
        # a few ticks (each tick is a handful of artists, the largest share of the drawing)
        for axis in (ax.xaxis, ax.yaxis):
            if axis.get_scale() == "linear":
                axis.set_major_locator(MaxNLocator(6))
        ax.minorticks_off()


def save(fig, path: Path, top: float = 0.94, left: float = 0.9, bottom: float = 0.55) -> Path:
    _layout(fig, top, left, bottom)
    fig.savefig(path, dpi=DPI, pil_kwargs=PNG)
    plt.close(fig)
    return path


class _Panel:
    """One axes of agent curves: a line per agent (detail), or the band, median and worst agent."""

    def __init__(self, ax, prefix: str, n_agents: int, lw: float = 0.8):
        self.ax, self.prefix, self.N = ax, prefix, n_agents
        self.detail = n_agents <= DETAIL_AGENTS
        self.band = None
        if self.detail:
            self.lines = []
            for i in range(n_agents):
                colour, style = agent_style(i)
                self.lines.append(ax.plot([], [], lw=lw, color=colour, ls=style, label=f"{prefix}{i + 1}")[0])
        else:
            self.band_label = f"all {n_agents} agents (min to max)"
            self.band = ax.fill_between(
                [0.0, 1.0], [0.0, 0.0], [0.0, 0.0], color="tab:blue", alpha=0.25, lw=0, label=self.band_label
            )
            self.median = ax.plot([], [], color="tab:blue", lw=lw, label="median over agents")[0]
            self.worst = ax.plot([], [], color="tab:red", lw=lw, label=f"{prefix}? (worst agent)")[0]

    def fill(self, env, name: str, worst: int) -> None:
        """Draw signal ``name`` of the :class:`arms.envelopes.Envelopes` (each bucket's min and max)."""
        if self.detail:
            tt, dd = env.line(name)
            for i, line in enumerate(self.lines):
                line.set_data(tt, dd[:, i])
            return
        lo, hi = env.get(name)
        t = env.time
        self.band.remove()
        self.band = self.ax.fill_between(
            t, lo.min(axis=1), hi.max(axis=1), color="tab:blue", alpha=0.25, lw=0, label=self.band_label
        )
        self.median.set_data(t, np.median(0.5 * (lo + hi), axis=1))
        self.worst.set_data(*env.line(name, agent=worst))
        self.worst.set_label(f"{self.prefix}{worst + 1} (worst agent)")


class RunFigures:
    """The figures of a run: outputs and leader (Fig. 5/8), observer errors (Fig. 6/9), controls
    (Fig. 7/10).

    They are built before the data (axes, labels, legends: the output process does it while the
    loop runs) and are filled and saved at the end (:meth:`fill`, :meth:`save`).  They are not
    drawn beforehand: a draw on placeholder data (fonts, ticks and text layouts made ready) cost
    0.2–0.35 s of CPU beside a 12-arm loop on two cores and saved 0.03 s at the end, so the
    command took 0.02–0.06 s longer with it (16 alternating pairs) and the same at N = 100.
    """

    def __init__(self, info: RunInfo):
        self.N, self.duration = info.n_agents, info.duration
        name, plant = info.label, info.plant
        uy, udy, uu = _units(info)
        N = info.n_agents
        detail = N <= DETAIL_AGENTS
        self.figs: list[tuple[str, object, float]] = []
        # outputs and tracking errors
        fig, axes = plt.subplots(2, 1, figsize=(10.5, 6.5), sharex=True)
        self.y = _Panel(axes[0], "y", N)
        self.y0 = axes[0].plot([], [], "k--", lw=1.6, label="y0")[0]
        axes[0].set_ylabel(f"output y_i, leader y0{uy}")
        axes[0].set_title(f"{name} on {plant}: follower outputs y_i and leader y0")
        self.e = _Panel(axes[1], "e", N)
        axes[1].set_ylabel(f"tracking error y_i − y0{uy}")
        axes[1].set_xlabel("t [s]")
        self.legends = [(axes[0], N + 1 if detail else 4)] + ([] if detail else [(axes[1], 3)])
        self.err_ax = axes[1]
        self.figs.append(("outputs.png", fig, 0.94))
        # observer errors, for a controller with an observer
        self.estimate = info.estimate
        self.obs = []
        if self.estimate is not None:
            n = info.order
            fig, axes = plt.subplots(n, 1, figsize=(10.5, 2.3 * n + 0.6), sharex=True)
            units = [uy, udy] + [""] * n  # angle and angular velocity of the arms; Example 1 has no units
            for k in range(n):
                self.obs.append(_Panel(axes[k], "agent ", N))
                axes[k].set_ylabel(f"e_i,{k + 1} = x_i,{k + 1} − x̂_i,{k + 1}{units[k]}")
            self.legends.append((axes[0], N if detail else 3))
            axes[0].set_title(f"{name} on {plant}: observer errors e_i = x_i − x̂_i (colours as in the legend)")
            axes[-1].set_xlabel("t [s]")
            self.figs.append(("observer_errors.png", fig, 1.0 - 0.35 / (2.3 * n + 0.6)))
        # control signals
        fig, axes = plt.subplots(2, 1, figsize=(10.5, 6), sharex=True)
        self.u = _Panel(axes[0], "u", N)
        axes[0].set_ylabel(f"{info.input_name} u_i = H(v_i){uu}")
        _symlog(axes[0])
        axes[0].set_title(f"{name} on {plant}: control signals (symlog scale, linear within ±10)")
        self.v = _Panel(axes[1], "v", N)
        axes[1].set_ylabel(f"actuator input v_i = H^I(u_d,i){uu}")
        _symlog(axes[1])
        axes[1].set_xlabel("t [s]")
        self.legends += [(axes[0], N if detail else 3)] + ([] if detail else [(axes[1], 3)])
        self.figs.append(("controls.png", fig, 0.94))
        self.detail = detail
        for _, f, top in self.figs:
            f.set_dpi(DPI)  # laid out at the dpi it is saved at
            _layout(f, top, legends=True)  # the legends, added later, go right of the axes
            for ax in f.axes:
                ax.set_xlim(0.0, self.duration)
        if detail:  # one line per agent: the legends are known now
            for ax, n in self.legends:
                legend_beside(ax, n)

    def fill(self, env, metrics: dict) -> bool:
        """Put the run in: its :class:`arms.envelopes.Envelopes` and metrics; False if there is nothing to draw."""
        if env is None or env.reached == 0:
            return False
        t = env.time
        worst = int(metrics.get("worst_agent") or 1) - 1
        window = metrics["settle_window"]
        self.y.fill(env, "y", worst)
        self.y0.set_data(*env.line("y0", agent=0))
        self.e.fill(env, "e", worst)
        for k, panel in enumerate(self.obs):
            panel.fill(env, f"obs{k + 1}", worst)
        self.u.fill(env, "u", worst)
        self.v.fill(env, "v", worst)
        complete = int(env.edges[env.reached]) >= env.K and not stopped(metrics)
        t_end = float(env.K * env.dt) if complete else float(metrics.get("simulated_time") or t[-1])
        for _, fig, _ in self.figs:
            for ax in fig.axes:
                ax.set_xlim(0.0, max(t_end, float(t[0]) + env.dt))
                ax.relim()
                ax.autoscale_view(scalex=False)
        if not self.detail:  # the worst agent's label is known only now
            for ax, n in self.legends:
                legend_beside(ax, n)
        t0, t1 = window
        lim = 4 * max(metrics["max_abs_tracking_error_settled"], 1e-3)
        if np.isfinite(lim):
            ax = self.err_ax
            ax.set_ylim(-lim, lim)
            ax.axvspan(t0, min(t1, t_end), color="0.9", zorder=0)
            ax.text(t0, -lim * 0.9, " settled window (scale: 4 × its max |error|)", fontsize=8, va="bottom")
        for _, fig, _ in self.figs:
            mark_stop(fig.axes, metrics)
        return True

    def save(self, out: Path, *, parallel: bool = False) -> list[Path]:
        """Write the figures into ``out``.  With ``parallel`` (POSIX), all but one are drawn in
        forked copies of this process, at the same time: for a process whose other work is done
        (the output process at the end of a run, when the command's loop no longer needs a core)."""
        out = Path(out)
        jobs = [(out / name, fig) for name, fig, _ in self.figs]
        self.figs = []
        forked = []
        if parallel and hasattr(os, "fork") and len(jobs) > 1:
            for path, fig in jobs[1:]:
                try:
                    pid = os.fork()
                except OSError:
                    break
                if pid == 0:  # the copy: draw one figure, and leave at once (nothing of the parent's to tear down)
                    code = 1
                    try:
                        fig.savefig(path, dpi=DPI, pil_kwargs=PNG)
                        code = 0
                    finally:
                        os._exit(code)
                forked.append((pid, path, fig))
        done = {id(f) for _, _, f in forked}
        for path, fig in jobs:
            if id(fig) not in done:
                fig.savefig(path, dpi=DPI, pil_kwargs=PNG)
        failed = []
        for pid, path, _ in forked:
            _, status = os.waitpid(pid, 0)
            if status != 0:
                failed.append(path.name)
        for _, fig in jobs:
            plt.close(fig)
        if failed:
            raise RuntimeError(f"drawing {', '.join(failed)} failed")
        return [path for path, _ in jobs]

    def close(self) -> None:
        for _, fig, _ in self.figs:
            plt.close(fig)
        self.figs = []


def run_figures(result, out: Path) -> list[Path]:
    """The figures of a run (:class:`RunFigures`) into ``out``."""
    figs = RunFigures(_info(result))
    if not figs.fill(result.envelopes, result.metrics):
        figs.close()
        return []
    return figs.save(out)


def comparison_figures(res_a, res_b, out: Path, difference=None) -> list[Path]:
    """Overlay tracking error and control of two runs (the analytic plant and MuJoCo), and their
    difference: ``difference`` is the envelope of max_i |y_i(a) − y_i(b)| taken at every sample
    (:func:`arms.compare`); without it (no common sample), that panel is empty."""
    out = Path(out)
    info = _info(res_a)
    uy, _, uu = _units(info)
    fig, axes = plt.subplots(3, 1, figsize=(10.5, 8.5), sharex=True)
    for res, style, lw in ((res_a, "-", 1.4), (res_b, "--", 0.9)):
        env = res.envelopes
        if env.reached == 0:
            continue
        axes[0].plot(*env.line("rms_e", agent=0), style, lw=lw, label=res.plant)
        axes[1].plot(*env.line("u", agent=0), style, lw=lw, label=f"{res.plant}, agent 1")
    label = f"max_i |y_i({res_a.plant}) − y_i({res_b.plant})|"
    if difference is not None and difference.reached:
        tt, dd = difference.line("dy", agent=0)
        log_nonzero(axes[2], tt, dd, label, "points", lw=0.9)
    axes[0].set_ylabel(f"RMS over agents of y_i − y0{uy}")
    axes[0].set_yscale("log")
    legend_beside(axes[0], 2)
    axes[0].set_title(f"{info.label}: {res_a.plant} plant (solid) vs {res_b.plant} plant (dashed)")
    axes[1].set_ylabel(f"{info.input_name} u_1{uu}")
    _symlog(axes[1])
    legend_beside(axes[1], 2)
    axes[2].set_ylabel(f"{label}{uy}")
    axes[2].set_xlabel("t [s]")
    for res in (res_a, res_b):
        mark_stop(axes, res.metrics)
    return [save(fig, out / "comparison.png")]

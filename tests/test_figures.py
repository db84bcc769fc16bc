"""Every figure a command writes: no text outside the figure, every axes labelled (with units for the
robot arm), a legend wherever several curves share an axes."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.text import Text  # noqa: E402

from arms import figures, hysteresis_figures  # noqa: E402
from arms.metrics import ColumnEnvelopes  # noqa: E402
from arms.scenario import load_scenario  # noqa: E402
from arms.simulate import simulate  # noqa: E402


@pytest.fixture
def drawn(monkeypatch):
    """The figures closed while the test runs, kept open for inspection."""
    kept = []
    real_close = plt.close

    def keep(fig=None):
        if fig is not None and not isinstance(fig, str):
            kept.append(fig)

    monkeypatch.setattr(plt, "close", keep)
    yield kept
    for f in kept:
        real_close(f)


def problems(fig, units: bool) -> list[str]:
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    W, H = fig.bbox.width, fig.bbox.height
    out = []

    def outside(bb) -> bool:
        return bb is not None and (bb.x0 < -1 or bb.y0 < -1 or bb.x1 > W + 1 or bb.y1 > H + 1)

    ticks = set()  # tick labels: judged through their axis, which knows which ticks are drawn
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            for tick in (*axis.get_major_ticks(), *axis.get_minor_ticks()):
                ticks |= {id(tick.label1), id(tick.label2)}
            if outside(axis.get_tightbbox(r)):
                out.append(f"tick labels or label outside the figure: {axis.get_label_text()!r}")
    for t in fig.findobj(Text):
        if id(t) not in ticks and t.get_visible() and t.get_text().strip() and t.get_figure() is fig:
            if outside(t.get_window_extent(r)):
                out.append(f"outside the figure: {t.get_text()!r}")
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    for lg in legends:  # a legend is never over the data: no drawn point of any curve lies under it
        lb = lg.get_window_extent(r)
        for ax in fig.axes:
            for line in ax.get_lines():
                xy = np.column_stack([line.get_xdata(), line.get_ydata()]).astype(float)
                xy = xy[np.all(np.isfinite(xy), axis=1)]
                if not xy.size:
                    continue
                px = ax.transData.transform(xy)
                under = (px[:, 0] > lb.x0) & (px[:, 0] < lb.x1) & (px[:, 1] > lb.y0) & (px[:, 1] < lb.y1)
                if under.any():
                    out.append(f"a legend over the curve {line.get_label()!r} ({ax.get_ylabel()!r})")
                    break
    for ax in fig.axes:
        if ax.get_label() == "<colorbar>":
            continue
        if not ax.get_ylabel():
            out.append(f"an axes without a y label ({ax.get_title()!r})")
        elif units and "[" not in ax.get_ylabel():
            out.append(f"no unit: {ax.get_ylabel()!r}")
        bottom = ax.get_subplotspec() is None or ax.get_subplotspec().is_last_row()
        if bottom and not ax.get_xlabel() and not ax.get_xticklabels():
            out.append(f"a bottom axes without an x label ({ax.get_ylabel()!r})")
        curves = [a for a in (*ax.get_lines(), *ax.collections) if not a.get_label().startswith("_")]
        if len(curves) > 1 and ax.get_legend() is None:  # then a legend elsewhere in the figure explains its colours
            explained = {_colour(h) for lg in legends for h in lg.legend_handles}
            if not all(_colour(c) in explained for c in curves):
                out.append(f"several curves, no legend for their colours ({ax.get_ylabel()!r})")
    return out


def _colour(artist) -> tuple:
    c = artist.get_color() if hasattr(artist, "get_color") else artist.get_facecolor()
    return tuple(np.round(matplotlib.colors.to_rgba_array(c)[0], 3))


def test_the_hysteresis_figures(drawn, tmp_path):
    hysteresis_figures.hysteresis_figures(tmp_path, samples=400)
    assert len(drawn) == 3
    for fig in drawn:
        assert problems(fig, units=False) == []


@pytest.mark.parametrize("scenario, units", [("example2", True), ("example1", False)])
def test_the_run_and_comparison_figures(drawn, tmp_path, scenario, units):
    scn = load_scenario(scenario, ["simulation.duration=1.0"])
    a = simulate(scn, "analytic", progress=False)
    figures.run_figures(a, tmp_path)
    assert len(drawn) == (3 if scn.controller_kind.estimate else 2)
    if units:
        b = simulate(scn, "mujoco", progress=False)
        figures.comparison_figures(a, b, tmp_path)
        assert len(drawn) == 4
    for fig in drawn:
        assert problems(fig, units) == [], fig.axes[0].get_title()


def test_agents_are_told_apart_and_the_units_are_the_models(drawn, tmp_path):
    """Twelve agents in twelve (colour, line style) pairs of a colour-blind-safe scheme; the input axis
    named and in the unit of the plant model (torque in N·m for the arms, a dimensionless input for
    Example 1)."""
    for scenario, name, unit in (("example2", "torque", "[N·m]"), ("example1", "input", None)):
        drawn.clear()
        res = simulate(load_scenario(scenario, ["simulation.duration=0.5"]), "analytic", progress=False)
        figures.run_figures(res, tmp_path)
        outputs, controls = drawn[0], drawn[-1]
        agents = [ln for ln in outputs.axes[0].get_lines() if ln.get_label().startswith("y") and ln.get_label() != "y0"]
        assert len(agents) == 12
        pairs = {(_colour(ln), ln.get_linestyle()) for ln in agents}
        assert len(pairs) == 12
        safe = {tuple(np.round(matplotlib.colors.to_rgba(c), 3)) for c in figures.AGENT_COLOURS}
        assert {_colour(ln) for ln in agents} <= safe
        label = controls.axes[0].get_ylabel()
        assert label.startswith(name) and "torque" not in label.replace(name, "", 1)
        assert (unit in label) if unit else ("[" not in label)


def test_a_run_that_stopped_is_marked_where_it_stopped(drawn, tmp_path):
    """A diverged run's figures end where it stopped, with a line and its status there."""
    bad = simulate(load_scenario("example2", ["controller.inverse=euler", "simulation.duration=4.0"]), "analytic",
                   progress=False)  # fmt: skip
    assert bad.status == "diverged"
    figures.run_figures(bad, tmp_path)
    t = bad.metrics["simulated_time"]
    for fig in drawn:
        for ax in fig.axes:
            assert ax.get_xlim()[1] == pytest.approx(t, rel=1e-6)
            assert any(np.allclose(ln.get_xdata(), t) and ln.get_linestyle() == "-." for ln in ax.get_lines())
        assert any(f"diverged at t = {t:g} s" in tx.get_text() for tx in fig.axes[0].texts)
        assert problems(fig, units=True) == []


def test_the_comparison_figure_draws_no_floor_for_identical_samples(drawn, tmp_path):
    scn = load_scenario("example2", ["simulation.duration=0.3"])
    a = simulate(scn, "analytic", progress=False)
    gap = ColumnEnvelopes(a.time.size, scn.simulation.dt, None, scn.order)
    gap.update(0, {"dy": np.zeros(a.time.size)})
    figures.comparison_figures(a, a, tmp_path, difference=gap)  # a run against itself: every difference is 0
    (fig,) = drawn
    ax = fig.axes[2]
    assert all(line.get_ydata().size == 0 for line in ax.get_lines())
    assert any("exactly zero" in t.get_text() for t in ax.texts)


def test_the_campaign_figures(drawn, tmp_path):
    from arms.campaigns.table import summarise, summary_figure

    rows = [
        {
            "key": f"k{s}",
            "seed": s,
            "topology": "random:6",
            "success": s != 3,
            "rms_tracking_error_settled": 0.01 * (1 + s),
            "max_abs_torque_settled": 5.0,
            "message": "" if s != 3 else "diverged",
        }
        for s in range(5)
    ]
    s = summarise(rows, [])
    s["output_unit"] = "rad"
    summary_figure(s, rows, [], tmp_path / "summary.png", "t")
    from arms.campaigns.league import figure

    league = {
        "scenario": "example2",
        "output_unit": "rad",
        "controllers": ["paper", "no-nn"],
        "groups": [
            {"plant": "mujoco", "grid": {}, "controller": c, "settled RMS (median)": m, "settled RMS (max)": 2 * m}
            | {"failed": f}
            for c, m, f in (("paper", 0.01, 0), ("no-nn", 0.05, 1))
        ],
    }
    figure(league, tmp_path / "league.png")
    assert len(drawn) == 2
    ax = drawn[1].axes[0]
    assert ax.get_yscale() == "log" and not ax.patches  # dots on a log axis, no bars (lengths mean nothing)
    medians = next(c for c in ax.collections if c.get_label().startswith("median"))
    np.testing.assert_allclose(medians.get_offsets()[:, 1], [0.01, 0.05])
    for fig in drawn:
        assert problems(fig, units=True) == []
    assert np.isfinite(s["rms_tracking_error_settled"]["median"])

"""The league's controllers: each ablation differs from ``paper`` only in what it switches off
(one step from the same state, compared entry by entry), the oracle is the paper with every agent
pinned, and the baselines match steps derived by hand."""

import math

import numpy as np
import pytest

from arms.core.abi import call_broadcast, call_step
from arms.scenario import load_scenario
from arms.simulate import prepare


class Step:
    """A controller of ``scenario`` packed for a run; ``step()`` runs one sample on fixed inputs."""

    def __init__(self, scenario, *sets, seed=3):
        self.scn = load_scenario(scenario, ["simulation.duration=0.01", *sets])
        self.prep = prepare(self.scn, "analytic")
        self.ctrl, self.net, self.built = self.prep.ctrl, self.prep.network, self.prep.built
        N, n = self.prep.n_agents, self.scn.order
        rng = np.random.default_rng(seed)
        self.meas = np.ascontiguousarray(self.prep.plant.state() + rng.normal(0, 0.4, (N, n)))
        self.idx = np.ascontiguousarray(self.net.nbr_index, np.int64)
        self.w = np.array(self.net.weights, float)
        self.b = np.array(self.net.pinning, float)
        self.lead = np.zeros((N, 3))
        self.lead[:, 0], self.lead[:, 1] = 0.3, -0.2

    def step(self, b=None):
        N = self.prep.n_agents
        sent = np.zeros((N, self.built.message_size))
        call_broadcast(self.ctrl.broadcast, self.ctrl.P, self.ctrl.IP, self.ctrl.S, self.meas, sent)
        recv = np.ascontiguousarray(sent[self.idx])
        u_d, rec = np.zeros(N), np.zeros((N, self.built.width))
        bb = self.b if b is None else np.asarray(b, float)
        code = call_step(
            self.ctrl.step, self.ctrl.P, self.ctrl.IP, self.ctrl.S, 0.0, self.meas, recv, np.zeros(self.idx.shape),
            self.w, bb, self.lead, u_d, rec, 0,
        )  # fmt: skip
        assert code == 0
        return u_d, sent

    @property
    def state(self):
        return self.built.state

    def copy_state_from(self, other):
        """Every state view of ``other`` (the filters too: prepare() starts them at α(0) of each one)."""
        for k, v in other.state.items():
            self.state[k][...] = v


SCENARIOS = ["example1", "example2"]


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_no_inverse_is_the_paper_with_inverse_none(scenario):
    a = load_scenario(scenario, ["controller.kind='no-inverse'"])
    b = load_scenario(scenario, ["controller.inverse='none'"])
    assert a.controller.inverse == "none"
    assert {k: v for k, v in a.as_dict()["controller"].items() if k != "kind"} == {
        k: v for k, v in b.as_dict()["controller"].items() if k != "kind"
    }


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_no_nn_differs_only_by_the_networks(scenario):
    paper, abl = Step(scenario), Step(scenario, "controller.kind='no-nn'")
    paper.state["W"][...] = 0.0  # the same state, networks at zero
    paper.state["M1"][...] = 0.0
    abl.copy_state_from(paper)
    u_p, _ = paper.step()
    u_a, _ = abl.step()
    np.testing.assert_array_equal(u_a, u_p)  # zero networks give the same control
    assert np.all(abl.state["W"] == 0) and np.all(abl.state["M1"] == 0)  # not adapted
    assert np.abs(paper.state["W"]).max() > 0 and np.abs(paper.state["M1"]).max() > 0  # the paper's are
    for k in ("xhat", "Delta1", "abar"):
        np.testing.assert_array_equal(abl.state[k], paper.state[k], err_msg=k)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_no_robust_differs_only_by_the_tanh_terms(scenario):
    n = 3 if scenario == "example1" else 2
    zero = "controller.delta0=[" + ", ".join(["0.0"] * n) + "]"
    paper, abl = Step(scenario, zero), Step(scenario, "controller.kind='no-robust'")
    np.testing.assert_array_equal(abl.state["Delta1"], 0.0)
    paper.state["Delta1"][...] = 0.0
    abl.copy_state_from(paper)
    u_p, _ = paper.step()
    u_a, _ = abl.step()
    np.testing.assert_array_equal(u_a, u_p)  # with Δ̂_1 = 0 and δ0 = 0 the paper's laws are the ablation's
    assert np.all(abl.state["Delta1"] == 0) and np.abs(paper.state["Delta1"]).max() > 0
    for k in ("xhat", "W", "M1", "abar"):
        np.testing.assert_array_equal(abl.state[k], paper.state[k], err_msg=k)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_measured_velocity_is_the_paper_with_the_observer_at_the_true_state(scenario):
    paper, abl = Step(scenario), Step(scenario, "controller.kind='measured-velocity'")
    x = paper.meas
    paper.state["xhat"][...] = x  # the paper's laws on an exact estimate
    abl.copy_state_from(paper)
    abl.state["xhat"][...] = 0.7 * x + 0.1  # the ablation's own estimate must not matter to u_d
    u_p, sent_p = paper.step()
    u_a, sent_a = abl.step()
    np.testing.assert_allclose(u_a, u_p, rtol=1e-13, atol=1e-12)
    np.testing.assert_array_equal(sent_a[:, 1], x[:, 1])  # it sends the measured x_2
    for k in ("M1", "Delta1", "abar"):
        np.testing.assert_allclose(abl.state[k], paper.state[k], rtol=1e-12, atol=1e-15, err_msg=k)
    # Ŵ_2.. follow z (the same); Ŵ_1 (the observer's network) follows y − x̂_1 of the observer
    np.testing.assert_allclose(abl.state["W"][:, 1:], paper.state["W"][:, 1:], rtol=1e-12, atol=1e-15)
    # the observer still runs from its own estimate (its error is reported)
    assert not np.allclose(abl.state["xhat"], paper.state["xhat"])


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_oracle_is_the_paper_with_every_agent_pinned(scenario):
    paper, orc = Step(scenario), Step(scenario, "controller.kind='oracle'")
    assert orc.scn.controller.oracle_pinning == 4.0
    orc.copy_state_from(paper)
    u_p, _ = paper.step(b=np.full(paper.prep.n_agents, 4.0))
    u_o, _ = orc.step()
    np.testing.assert_array_equal(u_o, u_p)
    for k in ("xhat", "W", "M1", "Delta1", "abar"):
        np.testing.assert_array_equal(orc.state[k], paper.state[k], err_msg=k)


def test_the_switches_are_off_in_every_bundled_scenario():
    from arms.scenario import bundled_scenarios

    for name in bundled_scenarios():
        c = load_scenario(name).controller
        assert (c.neural_networks, c.robust_terms, c.state_source, c.oracle_pinning, c.inverse) == (
            True, True, "observer", 0.0, "exact",
        ), name  # fmt: skip
        # the observer-input option only where the scenario limits the actuator, and at that limit
        scn = load_scenario(name)
        assert c.observer_input_limit in (0.0, scn.reality.torque_limit), name


def test_are_gain_of_the_double_integrator_in_closed_form():
    from controllers.baselines import are_gain

    for q in (0.5, 10.0, 300.0):  # A = [[0, 1], [0, 0]], Q = q·I, R = 1: K = [√q, √(q + 2√q)]
        np.testing.assert_allclose(are_gain(2, q), [math.sqrt(q), math.sqrt(q + 2 * math.sqrt(q))], rtol=1e-10)


def _two_agents(tmp_path, kind, *sets):
    from controllers.graph import Graph

    g = Graph.from_edges(2, [(1, 2, 1.5)], [2.0, 0.0])  # leader -> 1 (b = 2), 1 -> 2 (a = 1.5)
    path = tmp_path / "two.toml"
    g.to_toml(path)
    return Step("example2", f'graph.file="{path}"', f"controller={{kind='{kind}'}}", *sets)


def _zoh(l_gain, dt):
    from scipy.linalg import expm

    n = len(l_gain)
    a = np.eye(n, k=1)
    a[:, 0] -= l_gain
    big = np.zeros((2 * n, 2 * n))
    big[:n, :n], big[:n, n:] = a, np.eye(n)
    e = expm(big * dt)
    return e[:n, :n], e[:n, n:]


def test_coop_observer_one_step_by_hand(tmp_path):
    st = _two_agents(tmp_path, "coop-observer", "controller.c=3.0", "controller.q=20.0",
                     "controller.observer_bandwidth=6.0")  # fmt: skip
    xh = np.array([[0.1, -0.4], [0.7, 0.2]])
    st.state["xhat"][...] = xh
    u, sent = st.step()
    np.testing.assert_array_equal(sent, xh)  # the message is the estimate
    K = np.array([math.sqrt(20.0), math.sqrt(20.0 + 2 * math.sqrt(20.0))])
    x0 = np.array([0.3, -0.2])  # the leader's (y0, ẏ0)
    eps1 = 2.0 * (x0 - xh[0])
    eps2 = 1.5 * (xh[0] - xh[1])
    np.testing.assert_allclose(u, [3.0 * K @ eps1, 3.0 * K @ eps2], rtol=1e-12)
    l_gain = np.array([12.0, 36.0])  # (s + 6)²
    ad, bd = _zoh(l_gain, st.scn.simulation.dt)
    for i in range(2):
        drive = l_gain * st.meas[i, 0] + np.array([0.0, u[i]])
        np.testing.assert_allclose(st.state["xhat"][i], ad @ xh[i] + bd @ drive, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize(
    ("c", "margin", "used"),
    [(0.1, 1.0, 1.0 / 3.0), (3.0, 1.0, 3.0), (3.0, 12.0, 4.0)],  # H = [[2, 0], [-1.5, 1.5]]: min Re λ = 1.5
)
def test_coop_observer_c_by_its_design_rule(tmp_path, c, margin, used):
    """c_rule = 'design': c = max(c, c_margin / (2 min Re λ(L + B))), the bound of Zhang, Lewis, Das."""
    sets = (f"controller.c={c}", "controller.q=20.0", "controller.c_rule='design'", f"controller.c_margin={margin}")
    st = _two_agents(tmp_path, "coop-observer", *sets)
    xh = np.array([[0.1, -0.4], [0.7, 0.2]])
    st.state["xhat"][...] = xh
    u, _ = st.step()
    K = np.array([math.sqrt(20.0), math.sqrt(20.0 + 2 * math.sqrt(20.0))])
    eps = [2.0 * (np.array([0.3, -0.2]) - xh[0]), 1.5 * (xh[0] - xh[1])]
    np.testing.assert_allclose(u, [used * K @ eps[0], used * K @ eps[1]], rtol=1e-12)


def test_coop_nn_one_step_by_hand(tmp_path):
    from controllers.rbf import RBFLayout

    st = _two_agents(tmp_path, "coop-nn", "controller.c=4.0", "controller.lam=1.5", "controller.F=2.0",
                     "controller.kappa=0.3", "controller.observer_bandwidth=6.0")  # fmt: skip
    xh = np.array([[0.1, -0.4], [0.7, 0.2]])
    st.state["xhat"][...] = xh
    W0 = st.state["W"].copy()
    u, _ = st.step()
    lay = RBFLayout()
    c_j = np.linspace(lay.lo, lay.hi, lay.nodes)
    x0 = np.array([0.3, -0.2])
    eps = [2.0 * (x0 - xh[0]), 1.5 * (xh[0] - xh[1])]
    dpb = [2.0, 1.5]
    dt = st.scn.simulation.dt
    for i in range(2):
        y = st.meas[i, 0]
        phi = np.exp(-((y - c_j) ** 2) / lay.width**2)
        r = 1.5 * eps[i][0] + eps[i][1]
        np.testing.assert_allclose(u[i], 4.0 * r - W0[i] @ phi, rtol=1e-12, atol=1e-12)
        W1 = W0[i] - dt * 2.0 * (phi * r * dpb[i] + 0.3 * W0[i])
        np.testing.assert_allclose(st.state["W"][i], W1, rtol=1e-12, atol=1e-15)


def test_league_paper_row_equals_arms_run(tmp_path):
    """`arms league example2` on both plants: the paper's tracking metrics are `arms run example2`'s
    (to 1e-12), the three outputs are written, and the table resumes (nothing rerun)."""
    import csv
    import json

    from arms.campaigns.engine import SerialEngine
    from arms.campaigns.league import league
    from arms.simulate import simulate

    out = tmp_path / "lg"
    s = league("example2", ["paper", "no-nn"], out=out, engine=SerialEngine(), progress=False)
    for f in ("league.csv", "league.md", "league.png", "league.json"):
        assert (out / f).is_file(), f
    rows = list(csv.DictReader(open(out / "league.csv")))
    assert len(rows) == 4 and s["cases"] == 4
    keys = ("rms_tracking_error_settled", "max_abs_tracking_error_settled", "rms_tracking_error_total",
            "max_abs_control", "max_observer_error_settled", "control_total_variation_per_s")  # fmt: skip
    for plant in ("analytic", "mujoco"):
        ref = simulate(load_scenario("example2"), plant, progress=False).metrics
        (row,) = [r for r in rows if r["plant"] == plant and json.loads(r["grid:controller"]) == "paper"]
        for k in keys:
            assert float(row[k]) == pytest.approx(ref[k], rel=1e-12, abs=0), (plant, k)
        (abl,) = [r for r in rows if r["plant"] == plant and json.loads(r["grid:controller"]) == "no-nn"]
        assert float(abl["rms_tracking_error_settled"]) != float(row["rms_tracking_error_settled"])
    md = (out / "league.md").read_text()
    assert "| paper | 1 | 0 |" in md and "## mujoco" in md and "## analytic" in md

    class Refuse(SerialEngine):
        def run(self, cases, on_row):
            raise AssertionError(f"resumed league reran {len(cases)} cases")

    league("example2", ["paper", "no-nn"], out=out, engine=Refuse(), progress=False)


def test_league_bad_input_exit_2(tmp_path):
    from arms.cli import main

    assert main(["league", "example2", "--controllers", "paper,nope", "--out", str(tmp_path / "a")]) == 2
    assert main(["league", "example2", "--controllers", "paper,paper", "--out", str(tmp_path / "b")]) == 2
    assert (
        main(["league", "example2", "--controllers", "paper", "--plants", "gazebo", "--out", str(tmp_path / "c")]) == 2
    )


def test_league_pairs_every_controller_with_paper_on_the_same_cases(tmp_path):
    """vs_paper against an independent computation from league.csv: the share of the same cases with a
    lower settled RMS and scipy's paired Wilcoxon p-value; the new effort columns and the medians'
    intervals are written; equal pairs give no p-value."""
    import csv
    import json

    from scipy.stats import wilcoxon

    from arms.campaigns.engine import SerialEngine
    from arms.campaigns.league import league, vs_paper

    out = tmp_path / "lg"
    s = league("example2", ["paper", "no-nn"], seeds=range(6), topologies=[12], plants=["analytic"],
               overrides=["simulation.duration=5.0"], out=out, engine=SerialEngine(), progress=False)  # fmt: skip
    rows = list(csv.DictReader(open(out / "league.csv")))
    by = {name: {(r["seed"], r["topology"]): float(r["rms_tracking_error_settled"]) for r in rows
                 if json.loads(r["grid:controller"]) == name} for name in ("paper", "no-nn")}  # fmt: skip
    keys = sorted(by["paper"])
    a, b = np.array([by["no-nn"][k] for k in keys]), np.array([by["paper"][k] for k in keys])
    (g,) = [g for g in s["groups"] if g["controller"] == "no-nn"]
    vp = g["vs_paper"]
    assert vp["n"] == 6 and vp["win_fraction"] == pytest.approx(np.mean(a < b))
    assert vp["p_value"] == pytest.approx(wilcoxon(a, b).pvalue, rel=1e-12)
    assert [h for h in s["groups"] if h["controller"] == "paper"][0]["vs_paper"] is None
    for r in rows:
        assert float(r["control_energy"]) > 0 and float(r["control_total_variation_settled_per_s"]) > 0
    ci = g["settled RMS (median) CI"]
    assert ci[0] <= g["settled RMS (median)"] <= ci[1]
    md = (out / "league.md").read_text()
    assert "Wilcoxon" in md and "## Reading" in md and "`no-nn`" in md.split("## Reading")[1]
    assert json.loads((out / "league.json").read_text())["groups"][1]["vs_paper"]["n"] == 6
    same = {("0", "x"): 0.1, ("1", "x"): 0.2}
    assert vs_paper(same, same) == {"n": 2, "win_fraction": 0.0, "p_value": None, "median_difference": 0.0}


def test_a_grid_over_a_controller_key_runs_each_value(tmp_path):
    """A league grid over controller.inverse: every controller runs with each value (paper with 'none'
    is the no-inverse ablation, step for step); a controller the grid changes nothing for makes two
    identical cases, refused in one line before anything runs."""
    import csv
    import json

    from arms.campaigns.engine import SerialEngine
    from arms.campaigns.league import league
    from arms.scenario import ScenarioError

    grid = [("controller.inverse", ["exact", "none"])]
    over = ["simulation.duration=0.5"]
    lg = lambda ctrls, name: league("example2-strong-hysteresis", ctrls, range(1), over, [None], grid, ["analytic"],  # noqa: E731
                                    out=tmp_path / name, engine=SerialEngine(), progress=False)  # fmt: skip
    lg(["paper", "coop-nn"], "a")
    rows = list(csv.DictReader(open(tmp_path / "a" / "league.csv")))
    by = {(json.loads(r["grid:controller"]), json.loads(r["grid:controller.inverse"])): r for r in rows}
    assert len(by) == 4
    for c in ("paper", "coop-nn"):
        assert by[c, "exact"]["rms_tracking_error_total"] != by[c, "none"]["rms_tracking_error_total"], c
        assert float(by[c, "exact"]["hysteresis_inverse_max_error"]) < 1e-8, c
    with pytest.raises(ScenarioError, match="two cases of this league run the same thing"):
        lg(["no-inverse"], "b")  # its inverse is 'none' whatever the grid says
    league("example2-strong-hysteresis", ["no-inverse"], range(1), over, [None], [], ["analytic"],
           out=tmp_path / "c", engine=SerialEngine(), progress=False)  # fmt: skip
    (abl,) = list(csv.DictReader(open(tmp_path / "c" / "league.csv")))
    for k in ("rms_tracking_error_total", "rms_tracking_error_settled", "max_abs_control"):
        assert abl[k] == by["paper", "none"][k], k

"""arms analyze (the graph's spectrum against numpy, the (45) verdicts on hand-made cases) and
arms tune (a study that resumes after SIGKILL without losing or repeating finished trials)."""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from arms.campaigns import random_topology
from arms.cli import main
from arms.design.analyze import conditions_45, graph_quantities
from controllers.graph import Graph


def test_graph_quantities_of_a_chain_by_hand():
    # leader -> 1 -> 2 -> 3, unit weights: H is lower bidiagonal with ones, every eigenvalue 1
    g = Graph.from_edges(3, [(1, 2, 1.0), (2, 3, 1.0)], [1.0, 0.0, 0.0])
    q = graph_quantities(g)
    assert q["depth"] == [1, 2, 3] and q["max_depth"] == 3
    assert q["in_degree"] == [0, 1, 1] and q["d_plus_b"] == [1.0, 1.0, 1.0]
    assert q["H_min_real_part"] == pytest.approx(1.0, abs=1e-12)
    H = np.array([[1.0, 0, 0], [-1, 1, 0], [0, -1, 1]])
    assert q["H_sigma_min"] == pytest.approx(np.linalg.svd(H, compute_uv=False).min(), rel=1e-12)
    assert q["H_inverse_norm"] == pytest.approx(np.linalg.norm(np.linalg.inv(H), 2), rel=1e-12)
    assert q["assumption3"] == {"held": True, "unreachable": []}


@pytest.mark.parametrize("seed", [0, 7, 42])
def test_spectrum_matches_numpy_on_random_graphs(seed):
    g = random_topology(30, seed)
    q = graph_quantities(g)
    eig = np.linalg.eigvals(g.H)
    got = np.array([complex(re, im) for re, im in q["H_eigenvalues"]])
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(eig), atol=1e-12)
    assert q["H_min_real_part"] == pytest.approx(eig.real.min(), rel=1e-12)
    assert q["H_inverse_norm"] == pytest.approx(np.linalg.norm(np.linalg.inv(g.H), 2), rel=1e-9)
    assert q["max_d_plus_b"] == pytest.approx((g.degree + g.pinning).max())


def test_unreachable_followers_have_no_depth():
    g = Graph.from_edges(3, [(1, 2, 1.0)], [1.0, 0.0, 0.0])  # 3 hears nobody
    q = graph_quantities(g)
    assert q["depth"] == [1, 2, None] and q["assumption3"] == {"held": False, "unreachable": [3]}


def test_conditions_45_verdicts_on_a_hand_made_graph():
    # agent 1 pinned (b = 1); agent 2 hears 1 with weight 2 and 3 with weight 3: d_2 + b_2 = 5;
    # agent 3 hears 1 with weight 0.5: d + b = 0.5, max{., 1} = 1
    a = np.zeros((3, 3))
    a[1, 0], a[1, 2], a[2, 0] = 2.0, 3.0, 0.5
    g = Graph(a, np.array([1.0, 0.0, 0.0]))
    c = conditions_45(g, rho=[2.4, 10.0], tau=[0.5], Q_diag=[9.0, 9.0])
    # ρ̄ = 2ρ − max{d + b, 1}: agent 2 has 4.8 − 5 < 0 in step 1, all others > 0
    np.testing.assert_allclose(c["rho_bar"]["values"], [[3.8, 19.0], [-0.2, 15.0], [3.8, 19.0]])
    assert c["rho_bar"]["held"] is False and c["rho_bar"]["failing_agents"] == [2]
    # 2/τ − max{d + b, 1} = 4 − (1, 5, 1)
    np.testing.assert_allclose(c["tau_bar_known_part"]["values"], [[3.0], [-1.0], [3.0]])
    assert c["tau_bar_known_part"]["failing_agents"] == [2]
    # k_j = Σ a_jl² = (0, 13, 0.25), Σ k_j = 13.25; λ_min(Q̄_i) = 9 − (2 + d_i + b_i + 13.25)/2
    np.testing.assert_allclose(c["Q_bar"]["values"], [9 - 16.25 / 2, 9 - 20.25 / 2, 9 - 15.75 / 2])
    assert c["Q_bar"]["failing_agents"] == [2] and c["Q_bar"]["smallest_Q_that_holds"] == pytest.approx(10.125)
    held = conditions_45(g, rho=[3.0, 10.0], tau=[0.1], Q_diag=[11.0, 11.0])
    assert held["rho_bar"]["held"] and held["tau_bar_known_part"]["held"] and held["Q_bar"]["held"]


def test_arms_analyze_json_keys(capsys):
    assert main(["analyze", "example2", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    g = r["graph"]
    for k in ("n_agents", "depth", "in_degree", "d_plus_b", "H_min_real_part", "H_sigma_min", "H_inverse_norm"):
        assert k in g
    assert g["n_agents"] == 12 and g["assumption3"]["held"]
    assert r["observer"]["hurwitz"] and len(r["observer"]["poles"]) == 2
    assert set(r["conditions_45"]) >= {"rho_bar", "tau_bar_known_part", "Q_bar"}
    assert r["conditions_45"]["rho_bar"]["held"]  # 2·12 − 4 > 0 on Fig. 4
    assert 0 <= r["risk"]["percentiles"]["H_inverse_norm"] <= 100
    assert main(["analyze", "example2", "--set", "controller.rho=[1.0, 18.0]"]) == 0
    assert "NOT held" in capsys.readouterr().out  # 2·1 − 4 < 0


def test_arms_analyze_bad_input_exit_2(capsys):
    assert main(["analyze", "nope"]) == 2
    assert main(["analyze", "example2", "--set", "controller.rho=[1.0]"]) == 2


def test_case_score_orders_diverged_cases_by_when():
    from arms.design.tune import case_score, score

    ok = {"success": True, "rms_tracking_error_settled": 0.02}
    early = {"success": False, "steps": 100}
    late = {"success": False, "steps": 9000}
    assert case_score(ok, 10000) == 0.02
    assert case_score(early, 10000) == pytest.approx(1e3 * 10**0.99)
    assert case_score(late, 10000) == pytest.approx(1e3 * 10**0.1)
    assert case_score(ok, 10000) < case_score(late, 10000) < case_score(early, 10000)
    s = score(
        [ok | {"control_total_variation_per_s": 5.0, "max_abs_applied_torque_settled": 3.0}, late], "worst", 10000
    )
    assert s["diverged"] == 1 and s["tracking"] == pytest.approx(1e3 * 10**0.1)
    assert s["chattering"] == 5.0 and s["peak_torque_settled"] == 3.0


def test_tuning_space_points_are_valid_scenarios():
    from arms.scenario import load_scenario
    from controllers.observer import observer_matrix
    from controllers.paper import PaperController

    kind = PaperController()
    for name, order in (("example1", 3), ("example2", 2)):
        dims = kind.tuning_space(order, 1e-3)
        for corner in ("lo", "hi"):
            values = {d.name: getattr(d, corner) for d in dims}
            scn = load_scenario(name, kind.tuning_sets(values, order))
            poles = np.linalg.eigvals(observer_matrix(np.asarray(scn.controller.l_gain)))
            np.testing.assert_allclose(poles, -values["observer_bandwidth"], rtol=1e-4)  # (s + ω)^n
            assert scn.controller.rho == [values[f"rho{k}"] for k in range(1, order + 1)]
            assert min(scn.controller.tau) >= scn.simulation.dt


def _tune_cmd(out, trials):
    return [
        sys.executable, "-m", "arms.cli", "tune", "example2", "--topology", "random:3", "--train-seeds", "0:2",
        "--trials", str(trials), "--serial", "--no-report", "--no-progress", "--parallel", "1",
        "--set", "simulation.duration=2.0", "--set", "simulation.dt=0.002", "--out", str(out),
    ]  # fmt: skip


def _trials(db):
    with sqlite3.connect(db) as con:
        return con.execute("SELECT number, state FROM trials ORDER BY number").fetchall()


def _has_sets(db, number):
    with sqlite3.connect(db) as con:
        return bool(
            con.execute(
                "SELECT 1 FROM trial_user_attributes a JOIN trials t USING(trial_id) "
                "WHERE t.number = ? AND a.key = 'sets'",
                (number,),
            ).fetchall()
        )


def _values(db):
    with sqlite3.connect(db) as con:
        return con.execute(
            "SELECT t.number, v.objective, v.value FROM trial_values v JOIN trials t USING(trial_id) ORDER BY 1, 2"
        ).fetchall()


def test_tune_resumes_after_sigkill_without_losing_or_repeating(tmp_path):
    out = tmp_path / "study"
    p = subprocess.Popen(_tune_cmd(out, 6), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    db = out / "study.db"
    deadline = time.time() + 240
    while time.time() < deadline:  # wait for two finished trials and a third running
        if db.exists():
            try:
                states = [s for _, s in _trials(db)]
            except sqlite3.OperationalError:
                states = []
            if states.count("COMPLETE") >= 2 and states[-1] == "RUNNING" and _has_sets(db, len(states) - 1):
                break  # a trial running its cases (every parameter suggested)
        assert p.poll() is None, p.stderr.read()
        time.sleep(0.05)
    else:
        pytest.fail("the study did not get going")
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    before = _trials(db)
    done_before = {n for n, s in before if s == "COMPLETE"}
    values_before = [v for v in _values(db) if v[0] in done_before]
    killed = [n for n, s in before if s == "RUNNING"]
    assert killed, before
    r = subprocess.run(_tune_cmd(out, 6), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    after = _trials(db)
    assert sum(s == "COMPLETE" for _, s in after) == 6  # the count asked for, not 6 more
    assert [v for v in _values(db) if v[0] in done_before] == values_before  # finished ones kept as they were
    assert dict(after)[killed[0]] == "FAIL"  # the killed one is failed, and its point was retried
    from optuna import load_study

    study = load_study(study_name="tune", storage=f"sqlite:///{db}")
    retried = [t for t in study.trials if t.user_attrs.get("retry_of") == killed[0]]
    assert len(retried) == 1 and retried[0].params == study.trials[killed[0]].params
    assert (out / "best.toml").is_file() or "no feasible" in r.stdout
    # a different command on the same folder is refused, exit 2
    other = _tune_cmd(out, 6)
    other[other.index("0:2")] = "0:3"
    r = subprocess.run(other, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "another command" in r.stderr


def test_tune_sigint_exit_130_keeps_the_study(tmp_path):
    out = tmp_path / "study"
    p = subprocess.Popen(_tune_cmd(out, 50), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    db = out / "study.db"
    deadline = time.time() + 240
    while time.time() < deadline:
        try:
            if db.exists() and any(s == "COMPLETE" for _, s in _trials(db)):
                break
        except sqlite3.OperationalError:
            pass
        assert p.poll() is None, p.stderr.read()
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=60) == 130
    assert any(s == "COMPLETE" for _, s in _trials(db))


def test_tune_bad_input_exit_2(tmp_path, capsys):
    assert main(["tune", "example2", "--trials", "0", "--out", str(tmp_path / "a"), "--serial"]) == 2
    assert main(["tune", "example2", "--trials", "2", "--topology", "grid:3", "--out", str(tmp_path / "b")]) == 2
    assert main(["tune", "example2", "--trials", "2", "--graph", "/nope.toml", "--out", str(tmp_path / "c")]) == 2


def _threshold_study(out, *extra):
    return [
        "tune", "example2", "--topology", "scenario", "--train-seeds", "0:2", "--trials", "5", "--serial",
        "--no-report", "--no-progress", "--parallel", "1", "--set", "simulation.duration=2.0",
        "--set", "network.trigger=fixed", "--set", "network.trigger_min_interval=0.002",
        "--set", "network.trigger_threshold=0.02", "--no-gains", "--param", "network.trigger_threshold=1e-3:0.1",
        "--objectives", "tracking,messages", "--out", str(out), *extra,
    ]  # fmt: skip


def test_tune_a_trigger_threshold_for_the_fewest_messages_under_an_rms_bound(tmp_path):
    """--param searches a scenario key (the gains left alone); the trial chosen is the feasible one
    sending the fewest messages, and its scores are what a plain run of that setting measures."""
    import optuna

    import arms

    out = tmp_path / "thr"
    assert main(_threshold_study(out, "--choose", "messages", "--max-rms", "0.1")) == 0
    study = optuna.load_study(study_name="tune", storage=f"sqlite:///{out / 'study.db'}")
    done = [t for t in study.trials if t.state.name == "COMPLETE"]
    assert len(done) == 5 and len(study.directions) == 2
    for t in done:
        (key_value,) = t.user_attrs["sets"]  # the threshold and nothing else
        assert key_value == f"network.trigger_threshold={t.params['network.trigger_threshold']!r}"
        assert 1e-3 <= t.params["network.trigger_threshold"] <= 0.1
        assert len(t.user_attrs["constraints"]) == 3  # diverged, torque, tracking over 0.1
    feasible = [t for t in done if t.user_attrs["score"]["tracking"] <= 0.1 and t.user_attrs["score"]["diverged"] == 0]
    assert feasible, [t.user_attrs["score"] for t in done]
    s = json.loads((out / "summary.json").read_text())
    chosen = min(feasible, key=lambda t: t.user_attrs["score"]["messages_per_s"])
    assert s["best"]["trial"] == chosen.number and "least messages" in s["rule"]
    # the chosen setting run plainly (on the scenario's plant, as the study): worst settled RMS and rate
    thr = chosen.params["network.trigger_threshold"]
    runs = [
        arms.run(
            "example2",
            duration=2.0,
            simulation__seed=seed,
            network__trigger="fixed",
            network__trigger_min_interval=0.002,
            network__trigger_threshold=thr,
        )  # fmt: skip
        for seed in (0, 1)
    ]
    score = chosen.user_attrs["score"]
    assert score["tracking"] == pytest.approx(max(r.metrics["rms_tracking_error_settled"] for r in runs), rel=1e-12)
    rate = max(np.mean(r.metrics["network"]["messages_per_agent_per_s"]) for r in runs)
    assert score["messages_per_s"] == pytest.approx(rate, rel=1e-12)
    assert 0 < rate < 1000  # fewer than every sample
    report = (out / "report.md").read_text()
    assert "messages per follower per s" in report and "least messages" in report
    assert f"network.trigger_threshold={thr!r}" in (out / "best.toml").read_text()


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        (["--choose", "chattering"], "must be one of the objectives"),
        (["--objectives", "tracking,speed"], "from tracking, chattering, messages"),
        (["--param", "network.trigger_thresh=1e-3:0.1"], "trigger_threshold"),
        (["--param", "network.trigger_threshold=0.1:1e-3"], "LO < HI"),
        (["--param", "network.trigger_threshold=0:0.1"], "LO > 0 on a log scale"),
        (["--param", "network.trigger_threshold"], "expected KEY=LO:HI"),
        (["--max-rms", "0"], "--max-rms"),
    ],
)
def test_tune_bad_search_exit_2_in_one_line(tmp_path, capsys, extra, says):
    assert main(_threshold_study(tmp_path / "bad", *extra)) == 2
    err = capsys.readouterr().err.strip()
    assert says in err and "\n" not in err, err
    assert not (tmp_path / "bad" / "study.db").exists()


def test_tune_no_gains_needs_a_param(tmp_path, capsys):
    assert main(["tune", "example2", "--trials", "2", "--no-gains", "--serial", "--out", str(tmp_path / "n")]) == 2
    assert "--no-gains needs at least one --param" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("plant", ["analytic", "mujoco"])
def test_example2_random30_on_graphs_it_never_saw(tmp_path, plant):
    """The bundled tuned scenario on 20 random graphs of 30 followers outside its training seeds
    (0..11): every case bounded, settled RMS <= 0.05 rad, settled peak torque <= 20 N·m."""
    from arms.campaigns import sweep

    rows, summary = sweep(
        "example2-random30", range(300, 320), [], [30], [], plant, out=tmp_path / plant, jobs=2, progress=False
    )
    assert summary["failed"] == 0
    assert max(float(r["rms_tracking_error_settled"]) for r in rows) <= 0.05
    assert max(float(r["max_abs_applied_torque_settled"]) for r in rows) <= 20.0


@pytest.mark.slow
def test_example1_random30_on_graphs_it_never_saw(tmp_path):
    """The bundled tuned Example 1 on 20 random graphs of 30 followers outside its training seeds:
    at least 19 bounded (the target: 95 of 100), median settled RMS <= 0.1."""
    from arms.campaigns import sweep

    rows, summary = sweep(
        "example1-random30", range(300, 320), [], [30], [], None, out=tmp_path, jobs=2, progress=False
    )
    assert summary["succeeded"] >= 19
    assert summary["rms_tracking_error_settled"]["median"] <= 0.1


@pytest.mark.slow
def test_example2_random30_limited_under_the_torque_limit(tmp_path):
    """The tuned scenario for a 20 N·m actuator (observer on the saturated torque) on 10 unseen
    graphs on MuJoCo: every case bounded, median settled RMS <= 0.05 rad, worst <= 0.15 rad."""
    from arms.campaigns import sweep

    rows, summary = sweep(
        "example2-random30-limited", range(300, 310), [], [30], [], "mujoco", out=tmp_path, jobs=2, progress=False
    )
    assert summary["failed"] == 0
    assert summary["rms_tracking_error_settled"]["median"] <= 0.05
    assert summary["rms_tracking_error_settled"]["max"] <= 0.15


@pytest.mark.slow
def test_short_tune_end_to_end_on_dask(tmp_path):
    """A short study on the local Dask cluster: best.toml loads and runs, report and figure written."""
    out = tmp_path / "t"
    cmd = [
        "tune", "example2", "--topology", "random:5", "--train-seeds", "0:3", "--test-seeds", "100:103",
        "--trials", "6", "--jobs", "2", "--no-progress", "--max-torque", "20",
        "--set", "simulation.duration=6.0", "--out", str(out),
    ]  # fmt: skip
    assert main(cmd) == 0
    for f in ("study.db", "pareto.png", "report.md", "summary.json"):
        assert (out / f).is_file(), f
    s = json.loads((out / "summary.json").read_text())
    assert s["trials_complete"] == 6
    if s["best"] is not None:
        text = (out / "best.toml").read_text()
        assert text.startswith("# Tuned by: ")
        assert main(["run", str(out / "best.toml"), "--plant", "analytic", "--no-rrd", "--out", str(tmp_path / "r"),
                     "--no-progress"]) == 0  # fmt: skip
        assert "tuned, test seeds" in (out / "report.md").read_text()


def test_the_documented_threshold_study_runs(tmp_path):
    """The `arms tune` block of docs/design.md (the same as docs/event-triggered.md's), shortened:
    2 trials, 1 graph, 2 s, serial; it must parse, run and choose by its rule."""
    import re
    import shlex

    root = Path(__file__).resolve().parents[1]
    blocks = []
    for doc in ("design.md", "event-triggered.md"):
        text = (root / "docs" / doc).read_text()
        (block,) = [b for b in re.findall(r"```\n(.*?)```", text, re.S) if "tune-trigger" in b]
        blocks.append(" ".join(line.strip().rstrip("\\") for line in block.splitlines()).strip())
    assert blocks[0] == blocks[1]
    argv = shlex.split(blocks[0])[1:]
    argv[argv.index("--trials") + 1] = "2"
    argv[argv.index("--train-seeds") + 1] = "0:1"
    argv[argv.index("--out") + 1] = str(tmp_path / "t")
    argv += ["--serial", "--no-report", "--no-progress", "--parallel", "1", "--set", "simulation.duration=2.0"]
    assert main(argv) == 0
    s = json.loads((tmp_path / "t" / "summary.json").read_text())
    assert s["trials_complete"] == 2 and "least messages" in s["rule"] and "RMS ≤ 0.03" in s["rule"]


@pytest.mark.parametrize(
    ("seeds", "says"),
    [
        (["--train-seeds", "0:8", "--test-seeds", "5:20"], "--test-seeds 5:20 overlaps --train-seeds 0:8"),
        (["--train-seeds", "0:8", "--val-seeds", "7:9"], "--val-seeds 7:9 overlaps --train-seeds 0:8"),
        (["--val-seeds", "100:110", "--test-seeds", "105:120"], "--test-seeds 105:120 overlaps --val-seeds"),
    ],
)
def test_tune_refuses_test_or_validation_seeds_it_trains_on(tmp_path, capsys, seeds, says):
    assert main(["tune", "example2", "--trials", "2", "--serial", "--out", str(tmp_path / "o"), *seeds]) == 2
    err = capsys.readouterr().err.strip()
    assert says in err and "\n" not in err, err


def test_tune_chooses_on_validation_cases_with_effort_and_45_counted(tmp_path):
    """A short study with --val-seeds, effort objectives and --require-45: the chosen trial is the front's
    candidate the rule picks on the validation cases (checked from the summary); the peak |u_d|
    objective and the (45) constraint are what a plain run and conditions_45 give."""
    import optuna

    import arms
    from arms.design.analyze import conditions_45

    out = tmp_path / "v"
    cmd = ["tune", "example2", "--topology", "random:6", "--train-seeds", "0:2", "--val-seeds", "10:12",
           "--test-seeds", "20:21", "--trials", "4", "--serial", "--no-progress", "--parallel", "1",
           "--objectives", "tracking,peak_input", "--require-45", "--set", "simulation.duration=2.0",
           "--set", "controller.Q_diag=[100.0, 100.0]", "--out", str(out)]  # fmt: skip
    assert main(cmd) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["seeds"] == "train 0:2, validation 10:12, test 20:21" and "validation seeds 10:12" in s["rule"]
    study = optuna.load_study(study_name="tune", storage=f"sqlite:///{out / 'study.db'}")
    t0 = [t for t in study.trials if t.state.name == "COMPLETE"][0]
    assert t0.user_attrs["constraint_names"] == ["diverged", "torque_over_limit", "graphs_failing_45"]
    scn = arms.load("example2", "controller.Q_diag=[100.0, 100.0]", *t0.user_attrs["sets"])
    from arms.campaigns.cases import random_topology

    failing = 0
    for seed in (0, 1):
        c = conditions_45(random_topology(6, seed), scn.controller.rho, scn.controller.tau, scn.controller.Q_diag)
        failing += not all(c[k]["held"] for k in ("rho_bar", "tau_bar_known_part", "Q_bar"))
    assert t0.user_attrs["constraints"][2] == failing
    runs = [arms.run(scn.replace(f'graph.file="{_graph_file(tmp_path, seed)}"'), duration=2.0, seed=seed)
            for seed in (0, 1)]  # fmt: skip
    assert t0.user_attrs["score"]["peak_input"] == pytest.approx(max(r.metrics["max_abs_control"] for r in runs))
    report = (out / "report.md").read_text()
    assert "Seeds: train 0:2, validation 10:12, test 20:21" in report and "(45) of the chosen gains" in report
    assert s["best"] is not None and s["validation"]
    ok = [r for r in s["validation"] if r["feasible"]]
    pick = min(ok, key=lambda r: (r["validation"]["tracking"], r["validation"]["peak_input"]))
    assert s["best"]["trial"] == pick["trial"] and set(r["trial"] for r in s["validation"]) <= set(s["front"])


def _graph_file(tmp_path, seed):
    from arms.campaigns.cases import random_topology

    path = tmp_path / f"g{seed}.toml"
    random_topology(6, seed).to_toml(path)
    return path

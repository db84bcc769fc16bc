"""Reliability: bad scenarios rejected before anything runs, divergence caught with nothing
lost, bitwise determinism, sweeps that survive failing cases."""

import csv
import hashlib
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import arms.api
import arms.simulate
from arms.cli import main
from arms.paths import asset_dir
from arms.recording import read_recording
from arms.scenario import ScenarioError, json_schema, known_keys, load_scenario, schema_markdown

EX2 = (asset_dir() / "scenarios" / "example2-v1.toml").read_text()


# (what to do, the field the message must name): each is a distinct way to be wrong
BAD = [
    (["--set", "controller.rhoo=[1,2]"], "controller.rho"),
    (["--set", "simulation.dt=0"], "simulation.dt"),
    (["--set", "simulation.dt=-1e-3"], "simulation.dt"),
    (["--set", "controller.tau=[0.0]"], "controller.tau"),
    (["--set", "controller.eps=0"], "controller.eps"),
    (["--set", "controller.eps=-0.1"], "controller.eps"),
    (["--set", "simulation.dt=0.02"], "simulation.dt"),  # larger than the smallest τ
    (["--set", "hysteresis.beta=0.4"], "hysteresis.beta"),  # β <= |χ|
    (["--set", "hysteresis.chi=-1.5"], "hysteresis.chi"),
    (["--set", "hysteresis.m=0.5"], "hysteresis.m"),
    (["--set", "hysteresis.rho2=-1.0"], "hysteresis.rho2"),
    (
        ["--set", "reality.hysteresis_mismatch=true", "--set", "reality.plant_hysteresis.beta=0.1"],
        "reality.plant_hysteresis.beta",
    ),
    (["--set", "controller.l_gain=[-5,8]"], "controller.l_gain"),
    (["--set", "controller.l_gain=[5,-8]"], "controller.l_gain"),
    (["--set", "controller.rho=[12,18,13]"], "controller.rho"),  # length is not n
    (["--set", "controller.sigma=[2]"], "controller.sigma"),
    (["--set", "controller.rho=nan"], "controller.rho"),
    (["--set", "controller.eta1=nan"], "controller.eta1"),
    (["--set", "controller.gamma1=inf"], "controller.gamma1"),
    (["--set", "controller.eps=fast"], "controller.eps"),  # wrong type
    (["--set", "simulation.seed=1.5"], "simulation.seed"),
    (["--set", "controller.w1_law=learned"], "controller.w1_law"),
    (["--set", "plant.model=quadrotor"], "plant.model"),
    (["--set", "simulation.settle_start=30.0"], "simulation.settle_start"),
    (["--set", "controller.psi.width=0"], "controller.psi.width"),
    (["--set", "controller.phi.lo=5.0"], "controller.phi.lo"),
    (["--set", "arm.J=0.001"], "arm.J"),
    (["--set", "reality.sensor_noise_std=-0.1"], "reality.sensor_noise_std"),
    (["--set", "leader.sines=[[1,2]]"], "leader.sines"),
    (["--set", "graph.file=no_such_graph"], "graph.file"),
    ("graph:self-loop", "graph.file"),
    ("graph:negative", "graph.file"),
    ("graph:nan", "graph.file"),
    ("graph:unreachable", "graph.file"),
    ("graph:outside", "graph.file"),
    ("file:syntax", "line 3"),
    ("file:missing", "not found"),
    ("file:unknown-section", "controler.rho"),
]

GRAPHS = {
    "self-loop": "n_agents = 3\npinning = { 1 = 4.0 }\nedges = [[1, 2, 1.0], [2, 3, 1.0], [3, 3, 1.0]]\n",
    "negative": "n_agents = 3\npinning = { 1 = 4.0 }\nedges = [[1, 2, 1.0], [2, 3, -1.0]]\n",
    "nan": "n_agents = 3\npinning = { 1 = 4.0 }\nedges = [[1, 2, 1.0], [2, 3, nan]]\n",
    "unreachable": "n_agents = 4\npinning = { 1 = 4.0 }\nedges = [[1, 2, 1.0], [3, 4, 1.0], [4, 3, 1.0]]\n",
    "outside": "n_agents = 3\npinning = { 1 = 4.0 }\nedges = [[1, 2, 1.0], [2, 7, 1.0]]\n",
}


def _case(case, tmp_path) -> tuple[str, list[str]]:
    """The scenario and the --set overrides of one BAD case (files it needs are written to tmp_path)."""
    scenario, sets = "example2", []
    if isinstance(case, list):
        sets = [case[i + 1] for i in range(0, len(case), 2)]
    elif case.startswith("graph:"):
        g = tmp_path / f"{case.split(':')[1]}.toml"
        g.write_text(GRAPHS[case.split(":")[1]])
        sets = [f'graph.file="{g}"']
    elif case == "file:syntax":
        scenario = str(tmp_path / "bad.toml")
        Path(scenario).write_text('name = "x"\n[controller]\nrho = = [1, 2]\n')
    elif case == "file:missing":
        scenario = str(tmp_path / "missing.toml")
    elif case == "file:unknown-section":
        scenario = str(tmp_path / "typo.toml")
        Path(scenario).write_text(EX2 + "\n[controler]\nrho = [1.0, 2.0]\n")
    return scenario, sets


@pytest.mark.parametrize("case, field", BAD, ids=[f"{i:02d}" for i in range(len(BAD))])
def test_bad_scenarios_exit_2_naming_the_field_before_running(case, field, tmp_path, capsys, monkeypatch):
    def no_run(*a, **k):
        raise AssertionError("a simulation started")

    monkeypatch.setattr(arms.simulate, "simulate", no_run)
    monkeypatch.setattr(arms.api, "simulate", no_run)  # the name the API runs it by
    scenario, sets = _case(case, tmp_path)
    out = tmp_path / "out"
    extra = [arg for s in sets for arg in ("--set", s)]
    assert main(["run", scenario, *extra, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert field in err, err
    assert not out.exists()


def _message(case, tmp_path) -> str:
    scenario, sets = _case(case, tmp_path)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(scenario, sets)
    return str(exc.value)


def _rule(message: str) -> str:
    """A refusal without the values it quotes: "KEY = VALUE: rule" -> "KEY: rule"."""
    return re.sub(r"([\w.\[\]]+) = ('[^']*'|\[[^\]]*\]|[^,:]+)", r"\1", message)


# the cases that test one rule at both of its edges (a bound reached, and crossed)
SAME_RULE_AT_BOTH_EDGES = {
    "simulation.dt: expected float > 0.0",
    "controller.eps: expected float > 0.0",
    "hysteresis.beta, hysteresis.chi: must satisfy beta > |chi|",
}


def test_each_bad_scenario_is_refused_for_its_own_reason(tmp_path):
    """Every case of BAD is caught by a rule of its own (its message without the values quoted), but
    for the rules deliberately tested at both edges."""
    rules = [_rule(_message(case, tmp_path)) for case, _ in BAD]
    repeated = {r for r in rules if rules.count(r) > 1}
    assert repeated == SAME_RULE_AT_BOTH_EDGES
    assert all(rules.count(r) == 2 for r in repeated)


def test_unknown_key_suggests_the_closest():
    from arms.scenario import ScenarioError, load_scenario

    with pytest.raises(ScenarioError, match="did you mean 'simulation.duration'"):
        load_scenario("example2", ["simulation.duraton=3"])


def test_schema_documented():
    """docs/scenarios.md and the JSON Schema are generated from the section types and current;
    every key a scenario may set is documented, and the schema names every section."""
    docs = Path(__file__).resolve().parents[1] / "docs"
    doc = (docs / "scenarios.md").read_text()
    assert schema_markdown() in doc, "docs/scenarios.md is out of date: python scripts/schema_docs.py"
    assert json.loads((docs / "scenario.schema.json").read_text()) == json_schema(), "regenerate the JSON Schema"
    for model in ("robot_arm", "numerical_mas"):
        for key in known_keys(model, "paper"):
            if key not in ("name", "description", "version", "controller.kind"):
                assert f"`{key}`" in doc, key
    props = json_schema()["$defs"]["ScenarioFile"]["properties"]
    assert {"plant", "arm", "controller", "hysteresis", "simulation", "network", "reality"} <= set(props)


@pytest.mark.parametrize("plant", ["mujoco", "analytic"])
def test_forced_divergence_exits_3_and_keeps_everything(plant, tmp_path, capsys):
    out = tmp_path / plant
    # the forward-Euler inverse of (7) is the known-bad variant (NOTES.md): it diverges at ~2 s
    rc = main(
        ["run", "example2", "--plant", plant, "--set", "controller.inverse=euler", "--out", str(out), "--no-progress"]
    )
    assert rc == 3
    err = capsys.readouterr().err
    assert "diverged at t =" in err and "agent" in err and "signal" in err
    m = json.loads((out / "metrics.json").read_text())
    assert m["success"] is False and m["message"] in err
    assert 100 < m["steps"] < 20000
    sig = np.load(out / "signals.npz")
    assert sig["y"].shape[0] == len(range(0, m["steps"], m["store_every"]))
    ents = read_recording(out / "run.rrd")
    assert ents["/arms/01/y"]["rows"] == len(range(0, m["steps"], 10))
    assert "/metrics" in ents


def test_huge_gain_diverges_on_mujoco(tmp_path, capsys):
    assert main(["run", "example2", "--set", "controller.rho=[1e5,1e5]", "--out", str(tmp_path), "--no-progress"]) == 3
    assert "|value| > bound" in capsys.readouterr().err


def test_mujoco_reset_and_nan_control_do_not_pass_unnoticed():
    from arms.plants.mujoco_arms import MujocoArmPlant
    from arms.scene import build_scene

    p = MujocoArmPlant(build_scene(3), 3, J=1.0, angle_disturbance=0.0, torque_disturbance=0.0, frequency=1.0)
    p.reset(np.zeros((3, 2)))
    p.step(np.array([0.0, np.nan, 0.0]), 0.0, 1e-3)
    assert "badctrl" in p.warnings()
    p = MujocoArmPlant(build_scene(3), 3, J=1.0, angle_disturbance=0.0, torque_disturbance=0.0, frequency=1.0)
    p.reset(np.zeros((3, 2)))
    p.step(np.array([0.0, 1e40, 0.0]), 0.0, 1e-3)  # huge but finite
    assert "badctrl" in p.warnings()
    p = MujocoArmPlant(build_scene(3), 3, J=1.0, angle_disturbance=0.0, torque_disturbance=0.0, frequency=1.0)
    p.reset(np.zeros((3, 2)))
    p.step(np.zeros(3), 0.0, 1e-3)
    assert p.warnings() == {}
    p.data.qvel[1] = 1e12  # a huge velocity: MuJoCo warns and resets the state, clock included
    p.step(np.zeros(3), 1e-3, 1e-3)
    w = p.warnings()
    assert "badqvel" in w and "state_reset" in w


def _sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test_bitwise_determinism_in_one_process_and_across_processes(tmp_path):
    args = ["run", "example2", "--duration", "1.5", "--no-rrd", "--no-progress"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    assert main([*args, "--out", str(tmp_path / "b")]) == 0
    for name in ("c", "d"):
        r = subprocess.run(
            [sys.executable, "-m", "arms.cli", *args, "--out", str(tmp_path / name)], capture_output=True, text=True
        )
        assert r.returncode == 0, r.stderr
    hashes = {_sha(tmp_path / n / "signals.npz") for n in "abcd"}
    assert len(hashes) == 1
    other = tmp_path / "e"
    assert main([*args, "--seed", "1", "--out", str(other)]) == 0
    assert _sha(other / "signals.npz") not in hashes  # the seed matters
    m = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert set(m["versions"]) == {"arms", "python", "numpy", "mujoco"}


def _sweep(out, *args, status=0):
    """Run ``arms sweep example2 ARGS --jobs 2 --out OUT``; return the CSV rows and the summary."""
    assert main(["sweep", "example2", *args, "--jobs", "2", "--out", str(out), "--no-progress"]) == status
    with open(out / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    return rows, json.loads((out / "summary.json").read_text())


def test_sweep_20_seeds_random_topologies(tmp_path):
    out = tmp_path / "sweep"
    rows, s = _sweep(out, "--seeds", "0:20", "--topology", "random:12", "--set", "simulation.duration=2")
    assert len(rows) == 20
    assert [int(r["seed"]) for r in rows] == list(range(20))
    assert all(r["topology"] == "random:12" and r["success"] == "True" for r in rows)
    assert len({r["lemma2_min_real_part"] for r in rows}) == 20  # 20 different graphs
    assert all(float(r["lemma2_min_real_part"]) > 0 for r in rows)
    assert s["cases"] == 20 and s["failed"] == 0
    # each case can be rerun alone from its graph file
    assert len(list((out / "graphs").glob("*.toml"))) == 20


def test_sweep_survives_failing_cases(tmp_path):
    rows, s = _sweep(
        tmp_path / "sweep",
        "--seeds",
        "0:3",
        "--set",
        "controller.rho=[1e5,1e5]",
        "--set",
        "simulation.duration=3",
        status=1,  # a case failed
    )
    assert len(rows) == 3 and all(r["success"] == "False" and "diverged" in r["message"] for r in rows)
    assert s["failed"] == 3

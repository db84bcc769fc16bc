"""Every rule docs/scenarios.md lists is checked on load, with one line naming the key.

The test walks the documented list: each bold rule name of the list must have cases here, and
each case here must name a documented rule, so a rule cannot be documented and left unchecked.
"""

import re
from pathlib import Path

import pytest

from arms.cli import main
from arms.scenario import ScenarioError, load_scenario

DOC = Path(__file__).resolve().parents[1] / "docs" / "scenarios.md"

GOOD_GRAPH = "n_agents = 3\npinning = { 1 = 4.0 }\nedges = [[1, 2, 1.0], [2, 3, 1.0]]\n"

# rule -> cases: ("set", scenario, [overrides]) or ("graph", graph file text), and what the line says
RULES = {
    "attack": [
        (("set", "example2", ["attack.kind=bias", "attack.agents=[3]"]), "needs magnitude > 0"),
        (("set", "example2", ["attack.kind=bias", "attack.magnitude=0.5"]), "needs attack.agents or attack.links"),
        (("set", "example2", ["attack.agents=[3]"]), "say the kind"),
        (("set", "example2", ["attack.kind=bias", "attack.magnitude=0.5", "attack.agents=[3, 3]"]), "listed twice"),
        (("set", "example2", ["attack.kind=replay", "attack.magnitude=0.5", "attack.links=[[1, 2]]"]), "not links"),
        (("set", "example2", ["attack.kind=bias", "attack.magnitude=0.5", "attack.links=[[1, 2, 3]]"]), "[from, to]"),
        (("set", "example2", ["attack.dos_frequency=1.0"]), "both dos_frequency"),
        (("set", "example2", ["attack.dos_frequency=1.0", "attack.dos_duration=1.0"]), "attack.dos_duration"),
    ],
    "resilience": [(("set", "example2", ["controller.resilience=wmsr"]), "resilience_f >= 1")],
    "lengths": [(("set", "example2", ["controller.rho=[1.0, 2.0, 3.0]"]), "controller.rho")],
    "sample time": [
        (("set", "example2", ["simulation.dt=0.1"]), "simulation.dt"),
        (("set", "example2", ["simulation.duration=1.0", "simulation.dt=2.0"]), "simulation.dt"),
        (("set", "example2", ["simulation.settle_start=30.0"]), "simulation.settle_start"),
    ],
    "Bouc–Wen": [
        (("set", "example2", ["hysteresis.beta=0.4", "hysteresis.chi=0.5"]), "beta > |chi|"),
        (("set", "example2", ["hysteresis.m=0.5"]), "hysteresis.m"),
        (("set", "example2", ["hysteresis.rho1=-1.0"]), "rho1*rho2 > 0"),
        (
            ("set", "example2", ["reality.hysteresis_mismatch=true", "reality.plant_hysteresis.m=0.5"]),
            "reality.plant_hysteresis.m",
        ),
    ],  # fmt: skip
    "per agent": [
        (("set", "example2", ["hysteresis.rho1=[3.0, 3.0]"]), "hysteresis.rho1"),
        (("set", "example2", ["arm.K=[0.3, 0.3, 0.3]"]), "arm.K"),
    ],
    "Hurwitz": [(("set", "example2", ["controller.l_gain=[-1.0, 2.0]"]), "not Hurwitz")],
    "RBF": [(("set", "example2", ["controller.psi.lo=5.0"]), "lo < hi")],
    "plant kind": [(("set", "example1", ["plant.default=mujoco"]), "plant.default")],
    "inertia": [(("set", "example2", ["arm.J=0.0001"]), "arm.J")],
    "period": [(("set", "example2", ["network.period=0.0015"]), "network.period")],
    "burst loss": [
        (("set", "example2", ["network.loss=0.5", "network.loss_burst=0.5"]), "network.loss_burst"),
        (("set", "example2", ["network.loss=1.0", "network.loss_burst=3.0"]), "network.loss_burst"),
    ],
    "link failures": [(("set", "example2", ["network.link_mtbf=1.0"]), "network.link_mtbf")],
    "graph weights": [
        (("graph", "n_agents = 2\npinning = { 1 = 4.0 }\nedges = [[1, 2, -1.0]]\n"), "must be >= 0"),
        (("graph", "n_agents = 2\npinning = { 1 = 4.0 }\nedges = [[1, 2, nan]]\n"), "finite"),
        (("graph", "n_agents = 2\npinning = { 1 = 4.0 }\nedges = [[1, 2, 1.0], [2, 2, 1.0]]\n"), "self-loop"),
    ],
    "graph file": [
        (("graph", GOOD_GRAPH + "edge = []\n"), "unknown key 'edge'"),
        (("graph", GOOD_GRAPH.replace("n_agents = 3", "n_agents = 0")), "n_agents = 0"),
        (("graph", GOOD_GRAPH.replace("n_agents = 3", "n_agents = 2.5")), "n_agents = 2.5"),
        (("graph", GOOD_GRAPH.replace("n_agents = 3\n", "")), "n_agents = None"),
        (("graph", GOOD_GRAPH.replace("[2, 3, 1.0]", "[2, 5, 1.0]")), "outside 1..3"),
        (("graph", GOOD_GRAPH.replace("[2, 3, 1.0]", "[2, 3, 1.0], [2, 3, 2.0]")), "given twice"),
        (("graph", GOOD_GRAPH.replace("[2, 3, 1.0]", "[2, 3]")), "[from, to, weight]"),
        (("graph", GOOD_GRAPH.replace("[2, 3, 1.0]", '[2, 3, "a"]')), "of numbers"),
        (("graph", GOOD_GRAPH.replace("edges = [[1, 2, 1.0], [2, 3, 1.0]]", 'edges = "1-2"')), "edges ="),
        (("graph", "n_agents = 3\npinning = { 1 = 4.0 }\nedges = [[1, 2, 1.0], [2, 3, 1.0]]\nname = 3\n"), "name"),
    ],
    "pinning": [
        (("graph", GOOD_GRAPH.replace("{ 1 = 4.0 }", "{ 1 = 4.0, 5 = 1.0 }")), "outside 1..3"),
        (("graph", GOOD_GRAPH.replace("{ 1 = 4.0 }", "{ 0 = 1.0 }")), "outside 1..3"),
        (("graph", GOOD_GRAPH.replace("{ 1 = 4.0 }", "{ x = 1.0 }")), "pinning key 'x'"),
        (("graph", GOOD_GRAPH.replace("{ 1 = 4.0 }", "{ 1 = -4.0 }")), "must be >= 0"),
        (("graph", GOOD_GRAPH.replace("{ 1 = 4.0 }", '{ 1 = "four" }')), "expected a number"),
        (("graph", GOOD_GRAPH.replace("{ 1 = 4.0 }", "[1]")), "expected a table"),
    ],
    "spanning tree": [
        (("graph", "n_agents = 3\npinning = { 1 = 4.0 }\nedges = [[1, 2, 1.0]]\n"), "cannot reach agent(s) 3"),
    ],
    "finite": [
        (("set", "example2", ["arm.torque_disturbance=inf"]), "finite"),
        (("set", "example2", ["leader.sines=[[nan, 1.0, 0.0]]"]), "finite"),
    ],
}


def documented_rules() -> list[str]:
    text = DOC.read_text()
    block = text[text.index("Rules beyond each key's own") : text.index("## Graph files")]
    return re.findall(r"^- \*\*(.+?)\*\*:", block, flags=re.M)


def test_every_documented_rule_has_cases_and_every_case_a_documented_rule():
    documented = documented_rules()
    assert len(documented) >= 15
    assert sorted(documented) == sorted(RULES)


CASES = [(rule, case, says) for rule, cases in RULES.items() for case, says in cases]


@pytest.mark.parametrize("rule, case, says", CASES, ids=[f"{r}-{n}" for n, (r, _, _) in enumerate(CASES)])
def test_a_broken_rule_is_one_line(rule, case, says, tmp_path):
    if case[0] == "set":
        _, scenario, sets = case
    else:
        (tmp_path / "g.toml").write_text(case[1])
        scenario, sets = "example2", [f"graph.file={tmp_path / 'g.toml'}"]
    with pytest.raises(ScenarioError) as info:
        scn = load_scenario(scenario, sets)
        scn.graph()
    line = str(info.value)
    assert "\n" not in line and says in line, line
    if case[0] == "graph":  # the graph's rules name the key that named the file
        assert line.startswith("graph.file = "), line


def test_a_good_graph_file_loads_and_the_command_line_says_one_line(tmp_path, capsys):
    (tmp_path / "g.toml").write_text(GOOD_GRAPH)
    scn = load_scenario("example2", [f"graph.file={tmp_path / 'g.toml'}"])
    assert scn.graph().n_agents == 3 and list(scn.graph().pinning) == [4.0, 0.0, 0.0]
    (tmp_path / "bad.toml").write_text(GOOD_GRAPH.replace("{ 1 = 4.0 }", "{ 5 = 1.0 }"))
    rc = main(["run", "example2", "--set", f"graph.file={tmp_path / 'bad.toml'}", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "agent 5 is outside 1..3" in err[0], err

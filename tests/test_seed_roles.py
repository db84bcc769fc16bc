"""Seed roles: no shipped table scores a tuned controller on a graph its study trained or chose on.

The tuned scenarios say their training seeds in the command their header records; the baselines'
default gains say theirs in ``arms.plants.BASELINES_TUNED_ON``; the tables are the runs of
``scripts/league_docs.py`` (docs/league.md) and ``scripts/tuned_league.py`` (docs/league-tuned.md).
"""

from pathlib import Path

import pytest
from harness import load_script

from arms.design.tune import tuned_on
from arms.plants import BASELINES_TUNED_ON
from arms.scenario import resolve

ROOT = Path(__file__).resolve().parents[1]
BASELINES = {"coop-observer", "coop-nn"}


def _seen(scenario: str, controllers, topology: int) -> set[int]:
    """The random:N seeds some study of the table's tuned controllers saw."""
    seen: set[int] = set()
    t = tuned_on(resolve(scenario))
    if t and t["topology"] == topology:
        seen |= set(t["train"]) | set(t["validation"] or ())
    if BASELINES & set(controllers) and BASELINES_TUNED_ON["topology"] == topology:
        seen |= set(BASELINES_TUNED_ON["seeds"])
    return seen


def test_no_league_table_scores_a_tuned_controller_on_its_own_graphs():
    runs = load_script("league_docs").RUNS
    checked = 0
    for name, (_title, scenario, controllers, seeds, topologies, *_rest) in runs.items():
        for topo in topologies:
            if topo is None:  # the scenario's own graph (Fig. 4): no study trained on it
                continue
            both = set(seeds) & _seen(scenario, controllers, topo)
            assert not both, f"{name}: seeds {sorted(both)} of random:{topo} were training seeds"
            checked += 1
    assert checked >= 3


def test_the_tuned_league_keeps_its_roles_apart_and_the_doc_says_them():
    tl = load_script("tuned_league")
    train, val, test = set(tl.TRAIN), set(tl.VAL), set(tl.TEST)
    assert not (train & val) and not (train & test) and not (val & test)
    assert not test & set(BASELINES_TUNED_ON["seeds"]) or tl.N != BASELINES_TUNED_ON["topology"]
    doc = (ROOT / "docs" / "league-tuned.md").read_text()
    for role, r in (("train", tl.TRAIN), ("validation", tl.VAL), ("test", tl.TEST)):
        assert f"**{role}**" in doc and f"{r.start}–{r.stop - 1}" in doc, role


@pytest.mark.parametrize("name", ["example2-random30", "example1-random30", "example2-random30-limited"])
def test_a_tuned_scenario_says_where_it_was_trained(name):
    t = tuned_on(resolve(name))
    assert t is not None and t["topology"] == 30 and t["train"] == range(0, 12)

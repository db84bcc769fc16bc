"""scripts/scope.py: its perturbed arms are what docs/scope.md says, its graphs none a study used."""

import numpy as np
from harness import load_script

from arms.design.tune import tuned_on
from arms.plants import BASELINES_TUNED_ON
from arms.scenario import load_scenario, resolve


def _values(sets: list[str]) -> dict[str, np.ndarray]:
    return {k: np.array(eval(v), float) for k, v in (s.split("=", 1) for s in sets) if v.startswith("[")}  # noqa: S307


def test_a_perturbed_case_draws_each_arm_its_own_factors_within_the_spread():
    sc = load_script("scope")
    scn = load_scenario("example2-random30")
    sets = sc.perturbation(scn, 30, 2003)
    assert "reality.hysteresis_mismatch=true" in sets  # the controller keeps the nominal model
    vals = _values(sets)
    nominal = {
        "arm.J": scn.arm.J,
        "arm.K": scn.arm.K,
        **{f"reality.plant_hysteresis.{k}": getattr(scn.hysteresis, k) for k in ("rho1", "rho2", "beta", "chi")},
    }
    for key, nom in nominal.items():
        ratio = vals[key] / nom
        assert ratio.shape == (30,) and np.all(np.abs(ratio - 1) <= sc.SPREAD), key
        assert ratio.std() > 0.05, key  # each arm its own draw
    np.testing.assert_array_equal(vals["reality.plant_hysteresis.m"], 2.0)
    assert sets == sc.perturbation(scn, 30, 2003)  # seeded by the graph
    assert sets != sc.perturbation(scn, 30, 2004)
    assert sc.perturbation(load_scenario("example1-random30"), 30, 2003) is None  # no arms


def test_a_perturbed_scenario_loads_for_its_graph(tmp_path):
    sc = load_script("scope")
    scn = load_scenario("example2-random30")
    g = sc.random_topology(30, 2003, 3)
    path = tmp_path / "g.toml"
    g.to_toml(path)
    sets = sc.perturbation(scn, 30, 2003)
    p = load_scenario("example2-random30", [f'graph.file="{path}"', *sets])
    np.testing.assert_array_equal(p.plant_hysteresis("mujoco").rho2, _values(sets)["reality.plant_hysteresis.rho2"])
    assert p.plant_hysteresis("mujoco").rho2 is not p.hysteresis.rho2 and p.hysteresis.rho2 == scn.hysteresis.rho2


def test_the_scope_graphs_are_none_a_study_used():
    sc = load_script("scope")
    seen = set(BASELINES_TUNED_ON["seeds"])
    for name in ("example2-random30", "example1-random30"):
        t = tuned_on(resolve(name))
        seen |= set(t["train"]) | set(t["validation"] or ())
    mod = load_script("tuned_league")
    seen |= set(mod.TRAIN) | set(mod.VAL) | set(mod.TEST)
    assert min(seen | {0}) >= 0 and not seen & set(range(sc.SEED0, sc.SEED0 + 100))

"""Published scenarios do not change: each bundled version's file is pinned, and so are its tracking
metrics on every plant (the README's table).  A change of numbers makes a new version
(docs/extending.md); a change of behaviour shows here."""

import hashlib

import pytest

from arms.paths import asset_dir
from arms.scenario import bundled_scenarios, load_scenario, resolve
from arms.simulate import simulate

FILES = {  # sha256 of the published files: a new version is a new file, never an edit
    "scenarios/example1-v1.toml": "604e8f69fb982a7e19247928ce31436d69a05b8d42b5027aeb7ae407a292e6a5",
    "scenarios/example2-v1.toml": "6ea730d9dffeebcd5af89bc76888176261ab4a9c60a7f452ee82c14d31467b93",
    "scenarios/example2-random30-v1.toml": "6311b5c1b9b09e91cf212617b592db4305710844f7598c8c983d1a8aca74a9ec",
    "scenarios/example2-random30-v2.toml": "3641027e819447b02dd463034e81351274f4ae937151d3ecced1ba947f9317e8",
    "scenarios/example2-strong-hysteresis-v1.toml": "11bf30264f1c27ad9e4959ff24d26a7b393693b93d08b9d596754707cc74213c",
    "scenarios/example2-heterogeneous-v1.toml": "08e9f573d5e73c1700d81180ac99cae0245ffa8035d33551c9a773dbd17d8461",
    "scenarios/example1-random30-v1.toml": "4680f57a1803047bb9a16694a7f5e89ac91a9fa8ee6f312b9a08e2bb62efa9e3",
    "scenarios/example2-random30-limited-v1.toml": "11a22da7d07c7b30c2bc5eb145108cf5f415ce03316c2dd71a9e26c0e2ec4dfa",
    "graphs/fig4_reconstruction.toml": "cb8834237edbf7cfd9872bcf6de93fb9dfa2f1814895dcbb83279613c5a1c3ea",
    "scenarios/example2-resilient-v1.toml": "9b4de525e42b9cd242871de868addf69dcdaf4af6027a6aedf4b090fe3f49f83",
    "graphs/ring12_k3.toml": "30cbd58609cef4152603175baf20ae0e023c685094f3e4b85294bf301c9fe258",
}

METRICS = {  # (scenario, plant): the published tracking metrics (seed 0, 20 s)
    ("example1-v1", "analytic"): {
        "rms_tracking_error_settled": 0.04998880981348248,
        "max_abs_tracking_error_settled": 0.11114845863904171,
        "max_abs_control": 39661.421955902115,
    },
    ("example2-v1", "analytic"): {
        "rms_tracking_error_settled": 0.009259459738931271,
        "max_abs_tracking_error_settled": 0.016396953283243754,
        "max_abs_control": 406.5113633855642,
    },
    ("example2-v1", "mujoco"): {
        "rms_tracking_error_settled": 0.00925945772263184,
        "max_abs_tracking_error_settled": 0.016396949269403382,
        "max_abs_control": 406.5113633855642,
    },
    ("example2-random30-v1", "analytic"): {
        "rms_tracking_error_settled": 0.011464028726363625,
        "max_abs_tracking_error_settled": 0.0232755382024461,
        "max_abs_control": 2924.003603436404,
    },
    ("example2-random30-v1", "mujoco"): {
        "rms_tracking_error_settled": 0.01146402697292207,
        "max_abs_tracking_error_settled": 0.02327553458517495,
        "max_abs_control": 2924.003603436404,
    },
    ("example2-random30-v2", "analytic"): {
        "rms_tracking_error_settled": 0.009536574833613858,
        "max_abs_tracking_error_settled": 0.01357684079196142,
        "max_abs_control": 4880.320241715513,
    },
    ("example2-random30-v2", "mujoco"): {
        "rms_tracking_error_settled": 0.00953657447651288,
        "max_abs_tracking_error_settled": 0.01357683927689357,
        "max_abs_control": 4880.320241715513,
    },
    ("example2-strong-hysteresis-v1", "analytic"): {
        "rms_tracking_error_settled": 0.00925945973893093,
        "max_abs_tracking_error_settled": 0.016396953283243088,
        "max_abs_control": 406.5113633855642,
    },
    ("example2-strong-hysteresis-v1", "mujoco"): {
        "rms_tracking_error_settled": 0.009259457722632017,
        "max_abs_tracking_error_settled": 0.016396949269404493,
        "max_abs_control": 406.5113633855642,
    },
    ("example2-heterogeneous-v1", "analytic"): {
        "rms_tracking_error_settled": 0.10208463927161293,
        "max_abs_tracking_error_settled": 0.16169947251520178,
        "max_abs_control": 406.5113633855642,
    },
    ("example2-heterogeneous-v1", "mujoco"): {
        "rms_tracking_error_settled": 0.10208463810926148,
        "max_abs_tracking_error_settled": 0.16169946432859128,
        "max_abs_control": 406.5113633855642,
    },
    ("example1-random30-v1", "analytic"): {
        "rms_tracking_error_settled": 0.03909974663460895,
        "max_abs_tracking_error_settled": 0.11512044319292802,
        "max_abs_control": 53295.75240471858,
    },
    ("example2-resilient-v1", "analytic"): {  # W-MSR's selections amplify the plants' 1e-8 difference
        "rms_tracking_error_settled": 0.0035445171551976478,
        "max_abs_tracking_error_settled": 0.00651129457208266,
        "max_abs_control": 1303.4926835470721,
    },
    ("example2-resilient-v1", "mujoco"): {
        "rms_tracking_error_settled": 0.0035637737071264335,
        "max_abs_tracking_error_settled": 0.0065246281682660445,
        "max_abs_control": 1303.4926313175527,
    },
    ("example2-random30-limited-v1", "mujoco"): {
        "rms_tracking_error_settled": 0.008720666370575909,
        "max_abs_tracking_error_settled": 0.02129029760802264,
        "max_abs_control": 2609.1180790570525,
    },
}


@pytest.mark.parametrize("rel", sorted(FILES))
def test_published_files_are_unchanged(rel):
    digest = hashlib.sha256((asset_dir() / rel).read_bytes()).hexdigest()
    assert digest == FILES[rel], f"{rel} was edited: publish a new version instead (docs/extending.md)"


def test_every_bundled_version_is_pinned():
    versions = {n for n in bundled_scenarios() if "-v" in n}
    assert versions == {s for s, _ in METRICS}
    assert {f"scenarios/{v}.toml" for v in versions} <= set(FILES)


def test_aliases_name_the_newest_version():
    assert resolve("example1").name == "example1-v1.toml" and resolve("example2").name == "example2-v1.toml"
    assert load_scenario("example2").label == load_scenario("example2-v1").label == "example2-v1"


@pytest.mark.parametrize("scenario, plant", sorted(METRICS))
def test_published_metrics(scenario, plant):
    res = simulate(load_scenario(scenario), plant, progress=False)
    assert res.success
    for key, value in METRICS[(scenario, plant)].items():
        # relative 1e-9: floating-point noise across machines, far below any change of the scheme
        assert res.metrics[key] == pytest.approx(value, rel=1e-9), key


def test_every_bundled_file_says_its_own_name_and_version():
    import tomllib

    for p in sorted((asset_dir() / "scenarios").glob("*.toml")):
        data = tomllib.loads(p.read_text())
        assert p.stem == f"{data['name']}-v{data['version']}", p.name


def test_a_new_version_becomes_the_alias_and_the_old_one_still_loads(tmp_path, monkeypatch):
    """Gymnasium's convention: NAME is the newest NAME-vK; every published version still loads as it was."""
    import shutil

    import arms.scenario

    assets = tmp_path / "assets"
    (assets / "scenarios").mkdir(parents=True)
    shutil.copytree(asset_dir() / "graphs", assets / "graphs")
    v1 = (asset_dir() / "scenarios" / "example2-v1.toml").read_text()
    (assets / "scenarios" / "example2-v1.toml").write_text(v1)
    v2 = v1.replace("version = 1 ", "version = 2 ").replace("\neps = 0.001 ", "\neps = 0.05 ", 1)
    assert v2 != v1
    (assets / "scenarios" / "example2-v2.toml").write_text(v2)
    monkeypatch.setattr(arms.scenario, "asset_dir", lambda: assets)
    assert resolve("example2").name == "example2-v2.toml"
    assert {"example2", "example2-v1", "example2-v2"} <= set(bundled_scenarios())
    new, old = load_scenario("example2"), load_scenario("example2-v1")
    assert new.label == "example2-v2" and old.label == "example2-v1"
    assert new.controller.eps == 0.05 and old.controller.eps == load_scenario("example2-v1").controller.eps != 0.05


def test_the_published_plant_difference_of_compare_example2():
    """README: `arms compare example2` — MuJoCo and the analytic twin agree to 1.7e-8 rad."""
    from arms.api import compare

    res = compare("example2", figures=False)
    # the figure is the difference of two integrators at their rounding level: pinned to 1 %, a change of
    # either plant's equation or of the equivalent disturbance torque moves it by orders of magnitude
    assert res["max_abs_output_difference"] == pytest.approx(1.687e-8, rel=1e-2)

"""docs/extending.md runs as written: a plant and a controller registered from outside the loop's
code, a scenario of them through the API and the command line; and plug-ins from outside the
package, by dotted path and by entry point."""

import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from arms.cli import main
from arms.plants import PLANTS
from controllers import CONTROLLERS

DOC = Path(__file__).resolve().parents[1] / "docs" / "extending.md"
ARMS = Path(sys.executable).with_name("arms")  # the console script, as a user runs it


def _blocks(lang: str | None = None) -> list[tuple[str, str]]:
    """(language, code) of every fenced block of the page, in order."""
    found = re.findall(r"```(\w+)\n(.*?)```", DOC.read_text(), flags=re.S)
    return [(la, code) for la, code in found if lang is None or la == lang]


def _file_of(code: str) -> str | None:
    """The file a block is (its first line ``# path``), or None for a session or a shell."""
    first = code.splitlines()[0] if code.strip() else ""
    m = re.fullmatch(r"# ([\w./-]+\.(?:py|toml))", first.strip())
    return m.group(1) if m else None


def _shell_commands() -> list[list[str]]:
    return [line.split()[1:] for la, code in _blocks("sh") for line in code.splitlines() if line.startswith("arms ")]


@pytest.fixture(scope="module")
def namespace(tmp_path_factory):
    """The page followed as written: its files written into a folder, its sessions run there in order."""
    folder = tmp_path_factory.mktemp("extending")
    here = os.getcwd()
    os.chdir(folder)
    sys.path.insert(0, str(folder))
    ns: dict = {"__folder__": folder}
    try:
        for lang, code in _blocks():
            name = _file_of(code)
            if name is not None:
                (folder / name).parent.mkdir(parents=True, exist_ok=True)
                (folder / name).write_text(code)
                init = folder / name.split("/")[0] / "__init__.py"
                if "/" in name and not init.exists():
                    init.write_text("")
            elif lang == "python":
                exec(compile(code, str(DOC), "exec"), ns)  # noqa: S102 - the documentation is the test
    finally:
        os.chdir(here)
        sys.path.remove(str(folder))
    return ns


def test_every_block_is_a_file_a_session_or_a_command():
    blocks = _blocks()
    files = [_file_of(code) for _, code in blocks]
    assert {"mypkg/plants.py", "mypkg/control.py", "mypkg/net.py", "mypkg/carts.py", "di.toml", "carts.toml"} <= {
        f for f in files if f
    }
    assert len(_shell_commands()) >= 2
    for (lang, code), f in zip(blocks, files, strict=True):  # a block the test would not run is a doc bug
        assert f is not None or lang in ("python", "sh") or "entry-points" in code, code[:80]


def test_the_page_commands_run_on_the_command_line(namespace):
    """Each ``arms ...`` line of the page, with the console script, in the page's folder: the plug-ins are
    found by their dotted paths, the run's figures are drawn by the output process."""
    folder = namespace["__folder__"]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    for argv in _shell_commands():
        r = subprocess.run([str(ARMS), *argv, "--no-progress", "--no-rrd"], cwd=folder, env=env,
                           capture_output=True, text=True, timeout=600)  # fmt: skip
        assert r.returncode == 0, (argv, r.stderr)
        out = folder / argv[argv.index("--out") + 1]
        m = json.loads((out / "metrics.json").read_text())
        assert m["success"] and m["status"] == "completed"
        assert (out / "outputs.png").is_file()
        which = dict(a.split("=", 1) for a in argv[argv.index("--set") + 1 :: 2] if "=" in a)
        if "controller.kind" in which:
            assert m["controller"] == which["controller.kind"]
        if "network.model" in which:
            assert m["network"]["model"] == which["network.model"] and m["network"]["delivered_fraction"] == 1.0


@pytest.mark.parametrize(
    "value, says",
    [
        ("os:system", "lacks name, Params"),
        ("mypkg.control:PDParams", "lacks"),
        ("mypkg.nothere:X", "cannot import it"),
        ("mypkg.control:Nothing", "has no attribute"),
    ],
)
def test_a_wrong_dotted_path_is_one_line(namespace, value, says):
    folder = namespace["__folder__"]
    r = subprocess.run([str(ARMS), "run", "di.toml", "--set", f"controller.kind={value}", "--out", "x"],
                       cwd=folder, capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("arms: error: controller.kind") and says in lines[0], r.stderr


def test_the_worked_network_model_runs_and_counts(namespace):
    # time-division access: each link carries a message once per round of N = 12 samples, so the
    # delivered messages per sample are the links whose sender's turn it is, and the newest message
    # on a link is at most N − 1 samples old
    tdma = namespace["tdma"]
    net = tdma.metrics["network"]
    g = tdma.scenario.graph()
    links = int((g.adjacency > 0).sum())
    dt, N = tdma.scenario.simulation.dt, g.n_agents
    assert net["model"] == "tdma" and net["delivered_fraction"] == 1.0
    assert net["max_message_age_s"] == pytest.approx((N - 1) * dt, abs=1e-12)
    assert net["messages_sent"] == pytest.approx(tdma.metrics["steps"] * links / N, rel=0.01)
    assert tdma.metrics["rms_tracking_error_settled"] > 0  # it ran the whole time with a lagging graph


def test_the_worked_mujoco_plant_is_its_analytic_twin(namespace):
    both = namespace["both"]
    mj, an = both["mujoco"], both["analytic"]
    assert an.metrics["plant"] == "analytic" and an.success
    assert mj.metrics["plant"] == "mujoco" and mj.metrics["backend"] == "compiled"  # stepped from compiled code
    assert mj.metrics["engine_warnings"] == {}
    assert both["compared_samples"] == mj.metrics["steps"] == 10000
    assert both["max_abs_output_difference"] < 1e-6  # the same equation: RK4 in MuJoCo and in the twin
    assert mj.metrics["rms_tracking_error_settled"] < 0.05
    plant = namespace["CartPlant"](3, 2.0, 1e-3)  # the Python methods are the same entry points
    x0 = np.array([[0.1, 0.0], [0.0, 0.2], [-0.3, 0.1]])
    plant.reset(x0)
    plant.step(np.array([1.0, 0.0, -1.0]), 0.0, 1e-3)
    dx = np.array([[0.0, 1.0 - 2.0 * 0.1], [0.2, 0.0], [0.1, -1.0 + 2.0 * 0.3]])
    np.testing.assert_allclose(plant.state(), x0 + 1e-3 * dx, atol=2e-6)  # one step of x'' = u − k x
    np.testing.assert_array_equal(plant.applied_input(), [1.0, 0.0, -1.0])


def test_the_worked_examples_run(namespace):
    assert "double_integrator" in PLANTS.names() and "pd_consensus" in CONTROLLERS.names()
    paper, pd = namespace["paper"], namespace["pd"]
    assert paper.metrics["controller"] == "paper" and pd.metrics["controller"] == "mypkg.control:PDConsensus"
    assert paper.metrics["backend"] == "compiled"  # the plug-in's right-hand side runs in the compiled loop
    # both track the leader (the PD law without an observer is the worse of the two here)
    assert paper.metrics["rms_tracking_error_settled"] < 0.05
    assert pd.metrics["rms_tracking_error_settled"] < 0.5
    # the recorded signal of the plug-in controller is its z_{i,1}, which is what (16) says
    # (stored in float32: equal to the rounding of the stored values)
    z = pd["z1"].astype(float)
    y, y0 = pd["y"].astype(float), pd["y0"].astype(float)
    g = pd.scenario.graph()
    expected = y @ np.diag(g.degree + g.pinning).T - y @ g.adjacency.T - np.outer(y0, g.pinning)
    np.testing.assert_allclose(z, expected, rtol=1e-6, atol=1e-6)


def test_the_command_line_runs_the_plug_ins(namespace, tmp_path, capsys):
    toml = namespace["__folder__"] / "di.toml"
    out = tmp_path / "run"
    rc = main(
        [
            "run",
            str(toml),
            "--set",
            "controller.kind=pd_consensus",
            "--set",
            "controller.kp=25.0",
            "--out",
            str(out),
            "--no-progress",
            "--no-rrd",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller"] == "pd_consensus" and m["success"]
    assert "double_integrator" in (out / "scenario.toml").read_text()
    assert main(["run", str(toml), "--set", "controller.kind=pd_consensu", "--out", str(tmp_path / "x")]) == 2
    assert "did you mean 'pd_consensus'" in capsys.readouterr().err


def test_plug_ins_by_their_entry_points(namespace, tmp_path):
    """The page's entry points, declared by an installed distribution: the short names work in a fresh
    process that never imported the package."""
    folder = namespace["__folder__"]
    shutil.copytree(folder / "mypkg", tmp_path / "mypkg")
    points = tomllib.loads(next(code for la, code in _blocks("toml") if "entry-points" in code))
    dist = tmp_path / "mypkg-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mypkg\nVersion: 0.1\n")
    groups = points["project"]["entry-points"]
    (dist / "entry_points.txt").write_text(
        "".join(f"[{g}]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()) + "\n" for g, eps in groups.items())
    )
    (tmp_path / "s.toml").write_text(
        'name = "plug"\n[plant]\nmodel = "double_integrator"\n[double_integrator]\nc = 0.8\n'
        '[controller]\nkind = "pd_consensus"\n[network]\nmodel = "tdma"\n[simulation]\nduration = 2.0\n'
    )
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    r = subprocess.run([str(ARMS), "run", "s.toml", "--out", "o", "--no-rrd", "--no-progress"], cwd=tmp_path,
                       env=env, capture_output=True, text=True, timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["success"] and m["steps"] == 2000 and m["controller"] == "pd_consensus"
    assert m["network"]["model"] == "tdma"


CAMPAIGN = """
import sys
import arms.campaigns as campaigns
import mypkg.control  # registers "pd_consensus" in this process only

if __name__ == "__main__":
    rows, s = campaigns.sweep("di.toml", seeds=range(2), overrides=["controller.kind=pd_consensus",
                              "simulation.duration=1.0"], out="sweep", jobs=1, progress=False)
    print(len(rows), s["succeeded"], s["failed"])
"""


def test_a_campaign_worker_imports_the_module_that_registered_a_plug_in(namespace):
    """A name registered at run time (not a dotted path) reaches a campaign's Dask worker: the worker
    imports the module that registered it; one registered in ``__main__`` is refused in one line."""
    folder = namespace["__folder__"]
    (folder / "campaign.py").write_text(CAMPAIGN)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    r = subprocess.run([sys.executable, "campaign.py"], cwd=folder, env=env, capture_output=True, text=True,
                       timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[-3:] == ["2", "2", "0"], (r.stdout, r.stderr)
    main_reg = CAMPAIGN.replace(
        "import mypkg.control  # registers",
        "from mypkg.control import PDConsensus, CONTROLLERS\nCONTROLLERS.register('pd_main', PDConsensus)  #",
    )
    (folder / "campaign_main.py").write_text(
        main_reg.replace("kind=pd_consensus", "kind=pd_main").replace('"sweep"', '"sweep2"')
    )
    r = subprocess.run([sys.executable, "campaign_main.py"], cwd=folder, env=env, capture_output=True, text=True,
                       timeout=600)  # fmt: skip
    assert r.returncode != 0 and "registered in __main__" in r.stderr.strip().splitlines()[-1], r.stderr

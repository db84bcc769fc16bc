"""docs/extending.md runs as written: a plant and a controller registered from outside the loop's
code, a scenario of them through the API and the command line; and plug-ins from outside the
package, by dotted path and by entry point."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from arms.cli import main
from arms.plants import PLANTS
from controllers import CONTROLLERS

DOC = Path(__file__).resolve().parents[1] / "docs" / "extending.md"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)


@pytest.fixture(scope="module")
def namespace(tmp_path_factory):
    folder = tmp_path_factory.mktemp("extending")
    here = os.getcwd()
    os.chdir(folder)
    ns: dict = {"__folder__": folder}
    try:
        for code in _blocks():
            exec(compile(code, str(DOC), "exec"), ns)  # noqa: S102 - the documentation is the test
    finally:
        os.chdir(here)
    return ns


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
    assert paper.metrics["controller"] == "paper" and pd.metrics["controller"] == "pd_consensus"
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


def _plugin_package(folder: Path) -> None:
    """A package outside the project holding the plant and the controller of the doc."""
    blocks = _blocks()
    pkg = folder / "toyplug"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "plants.py").write_text(blocks[0] + '\nMODEL = PLANTS.get("double_integrator")\n')
    (pkg / "control.py").write_text(blocks[1] + '\nKIND = CONTROLLERS.get("pd_consensus")\n')
    (folder / "s.toml").write_text(
        'name = "plug"\n[plant]\nmodel = "PLANT"\n[double_integrator]\nc = 0.8\n[controller]\nkind = "KIND"\n'
        "[simulation]\nduration = 2.0\n"
    )


@pytest.mark.parametrize("how", ["dotted", "entry point"])
def test_plug_ins_from_outside_the_package(how, tmp_path):
    _plugin_package(tmp_path)
    text = (tmp_path / "s.toml").read_text()
    if how == "dotted":
        text = text.replace('"PLANT"', '"toyplug.plants:MODEL"').replace('"KIND"', '"toyplug.control:KIND"')
    else:
        dist = tmp_path / "toyplug-0.1.dist-info"
        dist.mkdir()
        (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: toyplug\nVersion: 0.1\n")
        (dist / "entry_points.txt").write_text(
            "[arms.plants]\ntoy_di = toyplug.plants:MODEL\n\n[arms.controllers]\ntoy_pd = toyplug.control:KIND\n"
        )
        text = text.replace('"PLANT"', '"toy_di"').replace('"KIND"', '"toy_pd"')
    (tmp_path / "s.toml").write_text(text)
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    r = subprocess.run(
        [sys.executable, "-m", "arms.cli", "run", "s.toml", "--out", "o", "--no-rrd", "--no-progress"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["success"] and m["steps"] == 2000

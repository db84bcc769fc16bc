"""Every failure a user can cause: one line on standard error, never a traceback, and the exit
status the README promises (2 bad input, 3 diverged, 1 a criterion failed, 0 done)."""

import subprocess
import sys
from pathlib import Path

import pytest

from arms.cli import main

EX2 = ["example2", "--duration", "0.3", "--no-progress", "--no-rrd"]

# (argv, expected exit status, words the one line of standard error must contain)
CASES = [
    (["run", "example9"], 2, ["unknown scenario 'example9'", "example2"]),
    (["run", *EX2, "--seed", "-1"], 2, ["simulation.seed = -1", ">= 0"]),
    (["run", *EX2, "--out", "FILE"], 2, ["--out", "is a file"]),
    (["run", *EX2, "--plant", "quantum"], 2, ["plant 'quantum' is not available", "mujoco, analytic"]),
    (["run", *EX2, "--set", "controller.epsilon=0.1"], 2, ["unknown key 'controller.epsilon'", "controller.eps'"]),
    (["run", *EX2, "--set", "controler.eps=0.1"], 2, ["unknown key 'controler.eps'", "controller.eps'"]),
    (["run", *EX2, "--set", "controller.eps"], 2, ["--set 'controller.eps'", "dotted.key=value"]),
    (["run", *EX2, "--duration", "0"], 2, ["simulation.duration = 0", "> 0"]),
    (["run", *EX2, "--set", "graph.file=nope.toml"], 2, ["graph.file = 'nope.toml'", "no such graph file"]),
    (["run", *EX2, "--set", "controller.kind=nope"], 2, ["controller.kind = 'nope'", "unknown controller"]),
    (["run", *EX2, "--set", "controller.inverse=foo"], 2, ["controller.inverse = 'foo'", "one of euler, exact, none"]),
    (["run", *EX2, "--set", "reality.plant_hysteresis.chi=5"], 2, ["beta = 1.0 (default)", "chi = 5", "beta > |chi|"]),
    (["run", *EX2, "--set", "plant.model=pkg.missing:MODEL"], 2, ["plant.model", "cannot import it"]),
    (["run", *EX2, "--set", "network.model=carrier_pigeon"], 2, ["network.model", "unknown network model"]),
    (["run", *EX2, "--set", "hysteresis.rho1=[1.0, 2.0]"], 2, ["hysteresis.rho1", "one per agent (12)"]),
    (["run", *EX2, "--connect", "rerun+http://127.0.0.1:9/proxy"], 2, ["--connect", "no Rerun viewer is listening"]),
    (["run", *EX2, "--connect", "http://nowhere"], 2, ["--connect", "rerun+http://HOST:PORT/proxy"]),
    (["run", "BADTOML"], 2, ["TOML syntax error", "line 1"]),
    (["run", *EX2, "--out", "/proc/arms-cannot-write-here"], 2, ["arms: error:", "/proc/arms-cannot-write-here"]),
    (["compare", "example1", "--duration", "0.3"], 2, ["plant 'mujoco' is not available", "numerical_mas"]),
    (["validate", *EX2, "--set", "validate.max_rms_tracking_error_settled=-1"], 2, ["validate.max_rms", "> 0"]),
    (["sweep", "example2", "--seeds", "5:2", "--out", "o"], 2, ["--seeds '5:2'", "A < B"]),
    (["sweep", "example2", "--seeds", "0:2", "--topology", "star:4", "--out", "o"], 2, ["--topology 'star:4'"]),
    (["sweep", "example2", "--seeds", "0:2", "--jobs", "0", "--out", "o"], 2, ["--jobs 0", ">= 1"]),
    (["view", "missing.rrd"], 2, ["recording 'missing.rrd' not found"]),
    (["view", "NOTRRD"], 2, ["is not a Rerun recording"]),
    (["screenshot", "NOTRRD", "--out", "s.png"], 2, ["is not a Rerun recording"]),
    (["screenshot", "missing.rrd", "--out", "s.png"], 2, ["recording 'missing.rrd' not found"]),
    (["figures", "nope", "--out", "f"], 2, ["invalid choice: 'nope'"]),
    (["run"], 2, ["the following arguments are required: scenario"]),
    (["run", *EX2, "--dt", "abc"], 2, ["argument --dt", "invalid float value"]),
    ([], 2, ["usage: arms"]),
    (
        ["run", *EX2, "--plant", "analytic", "--set", "controller.inverse=euler", "--duration", "4"],
        3,
        ["diverged at t ="],
    ),
    (["validate", *EX2, "--set", "validate.max_rms_tracking_error_settled=1e-9"], 1, []),
    (
        [
            "sweep",
            "example2",
            "--seeds",
            "0:2",
            "--set",
            "controller.rho=[1e5,1e5]",
            "--set",
            "simulation.duration=1",
            "--jobs",
            "1",
            "--out",
            "o",
            "--no-progress",
        ],
        1,
        [],
    ),
]


def _prepare(argv, tmp_path):
    (tmp_path / "FILE").write_text("a file, not a folder\n")
    (tmp_path / "BADTOML").write_text("name = = 'x'\n")
    (tmp_path / "NOTRRD").write_text('{"a": 1}\n')
    return [str(tmp_path / a) if a in ("FILE", "BADTOML", "NOTRRD") else a for a in argv]


@pytest.mark.parametrize("argv, status, words", CASES, ids=[" ".join(c[0][:4]) or "(none)" for c in CASES])
def test_failure_gives_one_line_and_its_exit_status(argv, status, words, tmp_path, capsys):
    argv = _prepare(argv, tmp_path)
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse exits for usage errors
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == status, err
    assert "Traceback" not in err
    if status == 2:
        lines = [ln for ln in err.splitlines() if ln.strip()]
        if argv:  # the usage of a bare `arms` is several lines: that is the help it asks for
            assert len(lines) == 1, err
        for w in words:
            assert w in err, (w, err)
    for w in words:
        assert w in err, (w, err)


def test_no_traceback_from_the_console_script(tmp_path):
    """The installed command, not main(): a bad value and a missing file end in one line, status 2."""
    for argv in (["run", "example2", "--seed", "-1"], ["screenshot", "nope.rrd", "--out", "s.png"]):
        r = subprocess.run([sys.executable, "-m", "arms.cli", *argv], cwd=tmp_path, capture_output=True, text=True)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr


def test_help_describes_every_argument():
    for cmd in ("run", "compare", "validate", "sweep", "view", "screenshot", "figures"):
        r = subprocess.run([sys.executable, "-m", "arms.cli", cmd, "--help"], capture_output=True, text=True)
        assert r.returncode == 0
        # every option line of the help has a description after its name
        opts = [ln for ln in r.stdout.splitlines() if ln.strip().startswith("-")]
        described = [ln for ln in opts if len(ln.strip().split("  ")) > 1]
        names_only = [ln for ln in opts if ln not in described]
        # argparse wraps long option names onto their own line: the description is on the next line
        lines = r.stdout.splitlines()
        for ln in names_only:
            nxt = lines[lines.index(ln) + 1]
            assert nxt.startswith(" " * 10) and nxt.strip(), (cmd, ln)
    r = subprocess.run([sys.executable, "-m", "arms.cli", "--version"], capture_output=True, text=True)
    from arms import __version__

    assert r.returncode == 0 and r.stdout.strip() == f"arms {__version__}"


def test_validate_works_for_every_bundled_scenario_on_its_default_plant(tmp_path, capsys):
    from arms.scenario import bundled_scenarios

    for name in bundled_scenarios():
        out = tmp_path / name
        assert main(["validate", name, "--no-progress", "--no-rrd", "--out", str(out)]) == 0, capsys.readouterr().out
        text = capsys.readouterr().out
        assert "all criteria hold" in text
        if "example1" in name:  # the analytic plant: no engine row, no unit on a dimensionless output
            assert "warnings" not in text and "[rad]" not in text
        assert Path(out / "scenario.toml").is_file()


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    assert main(["run", "example2", "--duration", "0.2", "--no-progress", "--out", str(out / "r")]) == 0
    return out / "r" / "run.rrd"


def _one_line(capsys, *words):
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, (w, err)


def test_view_without_a_display_fails_in_one_line(recording, monkeypatch, capsys):
    for var in ("DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    assert main(["view", str(recording)]) == 2
    _one_line(capsys, "Rerun viewer failed", "arms view --web")


def test_a_bad_bind_address_and_a_busy_port_are_named(recording, capsys):
    import socket

    assert main(["run", *EX2, "--spawn", "--bind", "999.1.1.1"]) == 2
    _one_line(capsys, "--bind '999.1.1.1'")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        assert main(["view", str(recording), "--web", "--web-port", str(busy)]) == 2
        _one_line(capsys, f"--web-port {busy}", "cannot listen")


def test_a_screenshot_into_a_folder_that_is_a_file_fails_before_any_viewer(recording, tmp_path, capsys):
    (tmp_path / "FILE").write_text("x")
    assert main(["screenshot", str(recording), "--out", str(tmp_path / "FILE" / "s.png")]) == 2
    _one_line(capsys, "arms: error:", "FILE")
    (tmp_path / "d.png").mkdir()
    assert main(["screenshot", str(recording), "--out", str(tmp_path / "d.png")]) == 2
    _one_line(capsys, "--out", "cannot write a file there")


def test_files_a_scenario_names_are_relative_to_it_and_defaults_follow_the_plant(tmp_path, monkeypatch, capsys):
    """A short robot-arm scenario beside its graph, run from elsewhere: the graph is found next to the
    scenario, the gains are Example 2's (no Example 1 keys needed); the same path given with --set is
    relative to the current folder."""
    from arms.scenario import load_scenario
    from controllers.graph import Graph

    fig4 = Path(__file__).resolve().parents[1] / "assets" / "graphs" / "fig4_reconstruction.toml"
    g = Graph.from_toml(fig4)
    folder = tmp_path / "scn"
    (folder / "g").mkdir(parents=True)
    Graph(g.adjacency[:3, :3], g.pinning[:3], name="three").to_toml(folder / "g" / "small.toml")
    (folder / "short.toml").write_text(
        'name = "short"\n[plant]\nmodel = "robot_arm"\n[graph]\nfile = "g/small.toml"\n[simulation]\nduration = 0.3\n'
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    scn = load_scenario(str(folder / "short.toml"))
    assert Path(scn.graph_path) == folder / "g" / "small.toml" and scn.graph().n_agents == 3
    ex2 = load_scenario("example2")
    assert list(scn.controller.rho) == list(ex2.controller.rho) and scn.order == 2
    assert main(["run", str(folder / "short.toml"), "--no-progress", "--no-rrd", "--out", str(tmp_path / "o")]) == 0
    capsys.readouterr()
    # on the command line, the same relative path is relative to the current folder: not found here
    argv = ["run", str(folder / "short.toml"), "--set", "graph.file=g/small.toml", "--no-progress", "--no-rrd"]
    assert main([*argv, "--out", str(tmp_path / "o2")]) == 2
    _one_line(capsys, "graph.file", str(elsewhere / "g" / "small.toml"))
    monkeypatch.chdir(folder)  # from the scenario's folder it is found again
    assert main([*argv, "--out", str(tmp_path / "o3")]) == 0


def test_every_argument_of_every_command_is_described():
    """From the parser itself: each positional argument and option of each command has a help text."""
    import argparse

    from arms.cli import build_parser

    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    assert {"run", "compare", "validate", "sweep", "league", "analyze", "tune", "view", "screenshot"} <= set(
        sub.choices
    )
    missing = [
        (name, a.dest)
        for name, p in sub.choices.items()
        for a in p._actions
        if not isinstance(a, argparse._HelpAction) and not (a.help and a.help.strip())
    ]
    assert missing == []

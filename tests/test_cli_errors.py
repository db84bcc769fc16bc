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

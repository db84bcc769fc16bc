"""The output process of run / compare / validate: what it makes, and that it ends with the command."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from harness import alive, descendants, processes

from arms.cli import main
from arms.recording import read_recording


def _outputs_children(pid: int) -> set[int]:
    procs = processes()
    return {p for p in descendants(pid) if "arms.outputs" in procs.get(p, (0, ""))[1]}


def _start(tmp_path: Path, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "arms.cli", "run", "example2", "--out", str(tmp_path / "o"), "--no-progress", *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_child(p: subprocess.Popen, timeout: float = 60.0) -> int:
    deadline = time.time() + timeout
    while time.time() < deadline:
        kids = _outputs_children(p.pid)
        if kids:
            return kids.pop()
        assert p.poll() is None, p.communicate()
        time.sleep(0.05)
    raise AssertionError("no output process appeared")


def test_a_run_writes_its_figures_and_recording_from_the_output_process(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "example2", "--duration", "2", "--out", str(out), "--no-progress"]) == 0
    line = capsys.readouterr().out
    assert "command" in line and "loop" in line
    m = json.loads((out / "metrics.json").read_text())
    # the command's own clock: it includes the loop and is what the user waited for
    assert m["command_wall_time_s"] > m["wall_time_s"] > 0
    assert m["command_real_time_factor"] == m["simulated_time"] / m["command_wall_time_s"]
    for name in ("outputs.png", "observer_errors.png", "controls.png"):
        assert (out / name).stat().st_size > 20_000, name
    ents = read_recording(out / "run.rrd")
    assert ents["/arms/01/y"]["rows"] == 200  # 2 s at dt = 1 ms, every 10th sample
    assert "/metrics" in ents and "/world/arm12/base/link" in ents


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_an_interrupted_run_keeps_what_it_did_and_ends_its_output_process(tmp_path, sig):
    p = _start(tmp_path, "--duration", "200")
    child = _wait_for_child(p)
    deadline = time.time() + 60
    rrd = tmp_path / "o" / "run.rrd"
    # well into the loop: the recording holds logged samples (its static part, the scene and the
    # blueprint, is under 1 MB; the first 20 s of samples add several MB)
    while time.time() < deadline and not (rrd.exists() and rrd.stat().st_size > 1_500_000):
        time.sleep(0.1)
    p.send_signal(sig)
    _, err = p.communicate(timeout=90)
    assert p.returncode == 130, err
    assert "interrupted" in err and "the run up to then is written" in err
    deadline = time.time() + 10
    while alive(child) and time.time() < deadline:
        time.sleep(0.1)
    assert not alive(child)
    # the run up to the interruption: metrics, signals, figures, a complete recording
    out = tmp_path / "o"
    m = json.loads((out / "metrics.json").read_text())
    assert m["success"] is False and m["status"] == "interrupted" and m["failure"] is None
    assert m["interruption"]["cause"] == sig.name and m["interruption"]["time"] == m["simulated_time"]
    assert 0 < m["steps"] < 200_000
    # the settled metrics over what ran: the second half of it (snapped to a bucket of the planned run)
    t0, t1 = m["settle_window"]
    assert t1 == m["simulated_time"] and abs(t0 - t1 / 2) <= 200.0 / 500 + 1e-9
    assert np.isfinite(m["rms_tracking_error_settled"]) and np.isfinite(m["max_abs_tracking_error_settled"])
    assert "the second half of what ran" in m["settle_note"]
    assert f"interrupted at t = {m['simulated_time']:.4f} s" in err
    assert np.load(out / "signals.npz")["y"].shape[0] == len(range(0, m["steps"], 10))
    assert (out / "outputs.png").is_file()
    ents = read_recording(out / "run.rrd")
    assert ents["/arms/01/y"]["rows"] == len(range(0, m["steps"], 10)) and "/metrics" in ents


def test_a_killed_command_leaves_no_output_process(tmp_path):
    # SIGKILL gives the command no chance to end its children: the output process sees the end of
    # its input and ends by itself
    p = _start(tmp_path, "--duration", "60")
    child = _wait_for_child(p)
    time.sleep(1.0)
    os.kill(p.pid, signal.SIGKILL)
    p.communicate(timeout=30)
    deadline = time.time() + 20
    while alive(child) and time.time() < deadline:
        time.sleep(0.1)
    assert not alive(child)


def test_an_output_failure_exits_1_and_keeps_the_run(tmp_path, capsys):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the recording's folder should be\n")
    out = tmp_path / "o"
    code = main(
        ["run", "example2", "--duration", "1", "--out", str(out), "--rrd", str(blocker / "run.rrd"), "--no-progress"]
    )
    assert code == 1
    err = capsys.readouterr().err
    assert "the output process failed" in err
    # the run itself is complete: signals, metrics (with the command's time), scenario
    m = json.loads((out / "metrics.json").read_text())
    assert m["success"] is True and m["steps"] == 1000
    assert np.load(out / "signals.npz")["y"].shape == (100, 12)
    assert (out / "scenario.toml").is_file()


def test_compare_and_validate_draw_through_the_output_process(tmp_path):
    out = tmp_path / "c"
    assert main(["compare", "example2", "--duration", "1", "--out", str(out), "--no-progress"]) == 0
    for kind in ("analytic", "mujoco"):
        assert (out / kind / "outputs.png").is_file()
        assert json.loads((out / kind / "metrics.json").read_text())["command_wall_time_s"] > 0
    assert (out / "comparison.png").stat().st_size > 20_000
    ents = read_recording(out / "run.rrd")
    assert ents["/analytic/arms/01/y"]["rows"] == ents["/mujoco/arms/01/y"]["rows"] == 100
    v = tmp_path / "v"
    assert main(["validate", "example2", "--duration", "10", "--out", str(v), "--no-progress", "--no-rrd"]) == 0
    assert (v / "controls.png").is_file() and not (v / "run.rrd").exists()

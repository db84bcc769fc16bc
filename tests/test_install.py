"""The project installed as a wheel (not editable) runs a bundled scenario: the assets ship, and a
run's folder holds the resolved scenario and the version, which reproduce it."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # ~75 s (a wheel, a fresh venv, every dependency): run on purpose with -m slow
def test_wheel_install_runs_a_bundled_scenario_and_reproduces_it(tmp_path):
    wheels = tmp_path / "wheels"
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    if r.returncode != 0 and "hatchling" in r.stderr:  # no build backend in this environment: build isolated
        r = subprocess.run(
            [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(ROOT)],
            capture_output=True,
            text=True,
            timeout=600,
        )
    assert r.returncode == 0, r.stderr[-2000:]
    (wheel,) = wheels.glob("arms_testbed-*.whl")
    target = tmp_path / "site"
    r = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    work = tmp_path / "work"  # far from the checkout: nothing may come from it
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(target)}
    probe = "import arms, arms.paths; print(arms.__file__); print(arms.paths.asset_dir())"
    r = subprocess.run([sys.executable, "-c", probe], cwd=work, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    mod, assets = r.stdout.split()
    assert mod.startswith(str(target)) and assets.startswith(str(target)), r.stdout
    run = [sys.executable, "-m", "arms.cli", "run"]
    r = subprocess.run(
        [*run, "example2", "--duration", "1", "--out", "a", "--no-progress", "--no-rrd"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    m = json.loads((work / "a" / "metrics.json").read_text())
    assert m["provenance"]["version"] == m["versions"]["arms"] and "commit" not in m["provenance"]  # not a checkout
    text = (work / "a" / "scenario.toml").read_text()
    assert "arms run" in text and "[controller]" in text
    r = subprocess.run(
        [*run, "a/scenario.toml", "--out", "b", "--no-progress", "--no-rrd"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    m2 = json.loads((work / "b" / "metrics.json").read_text())
    for key in ("rms_tracking_error_settled", "max_abs_control", "steps"):
        assert m2[key] == m[key], key


def test_a_checkout_run_records_its_commit_and_whether_it_was_edited(tmp_path):
    """In a git checkout, provenance names HEAD and says whether tracked files differ from it."""
    from arms.api import provenance

    root = Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        pytest.skip("not a git checkout")
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True)
    status = subprocess.run(
        ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True
    )
    if head.returncode != 0 or status.returncode != 0:
        pytest.skip("git is not usable here")
    p = provenance()
    assert p["commit"] == head.stdout.strip() and len(p["commit"]) == 40
    assert p["dirty"] is bool(status.stdout.strip())

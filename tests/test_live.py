"""Rerun's live workflows: a run streams to a running viewer (--connect), to one it starts (--spawn,
which stays open for the user, bound to 127.0.0.1), and `arms view --web` serves the web viewer,
which a real headless browser (Chromium) loads and draws; the server ends with the command."""

import os
import re
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from harness import alive, descendants, rerun_pids

from arms.cli import main

VULKAN = os.path.isdir("/usr/share/vulkan/icd.d") and any(os.scandir("/usr/share/vulkan/icd.d"))
needs_vulkan = pytest.mark.skipif(not VULKAN, reason="no Vulkan driver (mesa-vulkan-drivers) for a viewer")


def _state(url: str):
    from rerun.experimental import ViewerClient

    return ViewerClient.connect(url).get_state()


def _recording_end(state) -> float:
    ends = [tl.end for r in state.recordings for tl in r.timelines if tl.name == "sim_time"]
    return max(ends) * 1e-9 if ends else -1.0


@needs_vulkan
def test_connect_streams_the_run_to_a_running_viewer(tmp_path, capsys):
    from arms.recording import spawn_viewer

    viewer, url = spawn_viewer(detach=False, headless=True)
    try:
        assert _state(url).recordings == []
        rc = main(
            [
                "run",
                "example2",
                "--duration",
                "2",
                "--connect",
                url,
                "--no-rrd",
                "--no-progress",
                "--out",
                str(tmp_path / "o"),
            ]
        )
        assert rc == 0
        assert f"streaming to the viewer at {url}" in capsys.readouterr().out
        assert not (tmp_path / "o" / "run.rrd").exists()  # --no-rrd: the viewer got it from the stream alone
        deadline = time.time() + 20
        while _recording_end(_state(url)) < 1.98 and time.time() < deadline:
            time.sleep(0.2)
        state = _state(url)
        assert _recording_end(state) == pytest.approx(1.99, abs=1e-9)  # the last logged sample (every 10th)
        names = {v.name for v in state.views}
        assert "communication graph (leader → pinned followers)" in names and "arm 12" in names
    finally:
        viewer.stop()
    assert not alive(viewer.pid)


@pytest.fixture
def xvfb():
    if shutil.which("Xvfb") is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb): no screen for a real viewer window")
    display = f":{os.getpid() % 500 + 100}"
    proc = subprocess.Popen(
        ["Xvfb", display, "-screen", "0", "1600x900x24"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    time.sleep(1.0)
    yield display
    os.killpg(proc.pid, signal.SIGTERM)
    proc.wait(timeout=10)


@needs_vulkan
def test_spawn_starts_a_viewer_window_that_stays_open_on_localhost(tmp_path, xvfb):
    env = {**os.environ, "DISPLAY": xvfb}
    before = rerun_pids()
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "arms.cli",
            "run",
            "example2",
            "--duration",
            "2",
            "--spawn",
            "--no-rrd",
            "--no-progress",
            "--out",
            str(tmp_path / "o"),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    m = re.search(r"viewer started \(pid (\d+), stays open\): (rerun\+http://127\.0\.0\.1:(\d+)/proxy)", r.stdout)
    assert m, r.stdout
    pid, url, port = int(m.group(1)), m.group(2), m.group(3)
    try:
        assert alive(pid) and pid in rerun_pids() - before  # the one deliberate exception: it stays
        listening = subprocess.run(["ss", "-ltn"], capture_output=True, text=True).stdout
        assert any(f"127.0.0.1:{port} " in ln for ln in listening.splitlines())
        assert not any(f"0.0.0.0:{port} " in ln for ln in listening.splitlines())
        deadline = time.time() + 20
        while _recording_end(_state(url)) < 1.98 and time.time() < deadline:
            time.sleep(0.2)
        assert _recording_end(_state(url)) == pytest.approx(1.99, abs=1e-9)
    finally:
        os.killpg(pid, signal.SIGTERM)
    deadline = time.time() + 10
    while alive(pid) and time.time() < deadline:
        time.sleep(0.1)
    assert not alive(pid)


def _browser():
    try:
        from playwright.sync_api import sync_playwright  # noqa: F401
    except ImportError:
        pytest.skip("playwright is not installed (pip install '.[test]')")
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("Chromium is not installed (apt-get install chromium)")
    return exe


CHROMIUM_FLAGS = [
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def test_web_viewer_loads_in_a_headless_browser_and_ends_with_the_command(tmp_path):
    exe = _browser()
    from playwright.sync_api import sync_playwright

    out = tmp_path / "run"
    assert main(["run", "example2", "--duration", "3", "--out", str(out), "--no-progress"]) == 0
    before = rerun_pids()
    p = subprocess.Popen(
        [sys.executable, "-m", "arms.cli", "view", str(out / "run.rrd"), "--web"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = p.stdout.readline()
        m = re.match(r"web viewer: (http://127\.0\.0\.1:(\d+)/\?url=\S+)", line)
        assert m, line + p.stderr.read() if p.poll() is not None else line
        url, web_port = m.group(1), m.group(2)
        servers = {pid for pid in descendants(p.pid) if pid in rerun_pids()}
        assert servers
        listening = subprocess.run(["ss", "-ltn"], capture_output=True, text=True).stdout
        assert not any(f"0.0.0.0:{web_port} " in ln for ln in listening.splitlines())
        shot = tmp_path / "web.png"
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=exe, headless=True, args=CHROMIUM_FLAGS)
            page = browser.new_page(viewport={"width": 1600, "height": 900})
            page.goto(url + "&renderer=webgl")  # WebGL on the software rasterizer (its WebGPU crashes)
            time.sleep(25)  # load the wasm app, fetch the recording, draw
            page.screenshot(path=str(shot))
            browser.close()
        import matplotlib.image as mpimg

        img = mpimg.imread(shot)[..., :3]
        h, w = img.shape[:2]
        plots = img[int(0.08 * h) : int(0.75 * h), int(0.42 * w) : int(0.99 * w)]  # the per-arm grid
        assert plots.std() > 0.03, "the plot area is blank"
        assert len(np.unique((plots * 255).astype(int).reshape(-1, 3), axis=0)) > 50
        if os.environ.get("ARMS_DOCS_SCREENSHOT"):
            shutil.copy(shot, os.environ["ARMS_DOCS_SCREENSHOT"])
    finally:
        p.send_signal(signal.SIGTERM)
        p.communicate(timeout=30)
    assert p.returncode == 130
    assert not any(alive(s) for s in servers)
    assert rerun_pids() - before == set()

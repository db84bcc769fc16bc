"""No process outlives the command that started it: the screenshot viewer ends after a good shot,
a failed one and an interruption (SIGINT, SIGTERM), checked by PID; servers bind to 127.0.0.1."""

import os
import signal
import subprocess
import sys
import time

import pytest
from harness import alive, descendants, rerun_pids

from arms.cli import main
from arms.processes import Child


@pytest.fixture(scope="module")
def rrd(tmp_path_factory):
    out = tmp_path_factory.mktemp("proc")
    assert main(["run", "example2", "--duration", "1", "--out", str(out), "--no-progress"]) == 0
    return out / "run.rrd"


def _vulkan():
    return os.path.exists("/usr/share/vulkan/icd.d") and any(os.scandir("/usr/share/vulkan/icd.d"))


def test_child_process_group_ends_with_stop():
    """A child and its own children end together (the group is signalled)."""
    c = Child([sys.executable, "-c", "import subprocess, time; subprocess.Popen(['sleep', '60']); time.sleep(60)"])
    deadline = time.time() + 10
    while not descendants(c.pid) and time.time() < deadline:
        time.sleep(0.05)
    kids = descendants(c.pid)
    assert kids, "the grandchild did not start"
    c.stop()
    assert not alive(c.pid) and not any(alive(k) for k in kids)


@pytest.mark.skipif(not _vulkan(), reason="no Vulkan driver (mesa-vulkan-drivers) for the headless viewer")
def test_screenshot_leaves_no_viewer_running(rrd, tmp_path):
    before = rerun_pids()
    assert main(["screenshot", str(rrd), "--out", str(tmp_path / "a.png")]) == 0
    assert (tmp_path / "a.png").stat().st_size > 10_000
    assert rerun_pids() - before == set()


def test_failed_screenshot_leaves_no_viewer_and_says_why(rrd, tmp_path, capsys):
    """Without a Vulkan driver the viewer fails; its real reason is reported and nothing stays."""
    before = rerun_pids()
    env_icd = os.environ.get("VK_ICD_FILENAMES")
    os.environ["VK_ICD_FILENAMES"] = str(tmp_path / "no-such-driver.json")  # no graphics adapter
    try:
        rc = main(["screenshot", str(rrd), "--out", str(tmp_path / "b.png")])
    finally:
        if env_icd is None:
            os.environ.pop("VK_ICD_FILENAMES")
        else:
            os.environ["VK_ICD_FILENAMES"] = env_icd
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "adapter" in err.lower() or "vulkan" in err.lower(), err
    assert rerun_pids() - before == set()


@pytest.mark.skipif(not _vulkan(), reason="no Vulkan driver (mesa-vulkan-drivers) for the headless viewer")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_interrupted_screenshot_ends_its_viewer(rrd, tmp_path, sig):
    p = subprocess.Popen(
        [sys.executable, "-m", "arms.cli", "screenshot", str(rrd), "--out", str(tmp_path / "c.png")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 60
    viewers: set[int] = set()
    while not viewers and time.time() < deadline:
        viewers = {pid for pid in descendants(p.pid) if pid in rerun_pids()}
        time.sleep(0.1)
    assert viewers, "the viewer did not start"
    p.send_signal(sig)
    _, err = p.communicate(timeout=30)
    assert p.returncode == 130 and "interrupted" in err
    assert not any(alive(v) for v in viewers)


@pytest.mark.skipif(not _vulkan(), reason="no Vulkan driver (mesa-vulkan-drivers) for the headless viewer")
def test_viewer_listens_on_localhost_only():
    from arms.recording import spawn_viewer

    child, url = spawn_viewer(detach=False, headless=True)
    try:
        port = int(url.rsplit(":", 1)[1].split("/")[0])
        listening = subprocess.run(["ss", "-ltnp"], capture_output=True, text=True).stdout
        lines = [ln for ln in listening.splitlines() if f":{port} " in ln]
        assert lines and all("127.0.0.1:" in ln for ln in lines), lines
    finally:
        child.stop()
    assert not alive(child.pid)


def test_the_suite_sees_every_process_it_started():
    """The end-of-suite check (tests/conftest.py) finds a process by the mark it inherits, whatever it runs."""
    import conftest

    p = subprocess.Popen(["sleep", "30"])
    try:
        assert p.pid in conftest._marked()
    finally:
        p.kill()
        p.wait()
    assert p.pid not in conftest._marked()


def test_an_interrupt_waits_for_the_chunk_being_handed_on():
    """SIGINT or SIGTERM inside deferred_interrupts() acts after the block, as its handler would."""
    from arms.simulate import deferred_interrupts

    done = []
    with pytest.raises(KeyboardInterrupt):
        with deferred_interrupts():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # the handler would have run here
            done.append("whole")
    assert done == ["whole"]
    seen = []
    previous = signal.signal(signal.SIGTERM, lambda s, f: seen.append(s))
    try:
        with deferred_interrupts():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
            assert seen == []
        assert seen == [signal.SIGTERM]
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_the_loop_worker_hands_chunks_in_order_and_raises_what_it_raised(monkeypatch):
    """The chunks come back to back from the worker thread, in sample order, sized by chunk_rows();
    an error in the worker (a programming error, not a numerical failure) is raised by simulate, and
    the interpreter's switch interval is restored after the run either way."""
    import sys

    import arms.simulate as sim
    from arms.scenario import load_scenario

    assert sim.chunk_rows(12, 2, 20_000) == (1 << 20) // (8 * 12 * 16)  # 682 rows: one MiB of buffers
    assert sim.chunk_rows(1000, 2, 20_000) == sim.MIN_CHUNK_ROWS
    assert sim.chunk_rows(12, 2, 300) == 300 and sim.chunk_rows(12, 2, 20_000, chunk_steps=50) == 50
    before = sys.getswitchinterval()
    seen = []

    class Sink:
        def update(self, k0, view):
            seen.append((k0, view["time"].size, float(view["time"][0])))

    scn = load_scenario("example2", ["simulation.duration=0.35"])
    res = sim.simulate(scn, "analytic", progress=False, chunk_steps=100, sinks=(Sink(),))
    assert res.success and sys.getswitchinterval() == before
    assert [(k0, rows) for k0, rows, _ in seen] == [(0, 100), (100, 100), (200, 100), (300, 50)]
    assert [t for _, _, t in seen] == pytest.approx([0.0, 0.1, 0.2, 0.3], abs=1e-12)

    calls = []
    original = sim.CompiledBackend.run

    def broken(self, k0, rows, noise):
        calls.append(k0)
        if k0 >= 200:
            raise RuntimeError("a bug in a backend")
        return original(self, k0, rows, noise)

    monkeypatch.setattr(sim.CompiledBackend, "run", broken)
    with pytest.raises(RuntimeError, match="a bug in a backend"):
        sim.simulate(scn, "analytic", progress=False, chunk_steps=100)
    assert calls == [0, 100, 200] and sys.getswitchinterval() == before


def test_a_run_holds_blas_to_one_thread_and_gives_the_threads_back(monkeypatch):
    """During simulate every BLAS library runs on one thread (its spinning threads took the loop's
    core); after it, the limits are what they were."""
    from threadpoolctl import threadpool_info

    import arms.simulate as sim
    from arms.scenario import load_scenario

    def blas_threads():
        return sorted((i["filepath"], i["num_threads"]) for i in threadpool_info() if i["user_api"] == "blas")

    before = blas_threads()
    assert before, "no BLAS library loaded (numpy and scipy bring OpenBLAS)"
    during = []
    original = sim.prepare

    def spy(*args, **kw):
        during.append(blas_threads())
        return original(*args, **kw)

    monkeypatch.setattr(sim, "prepare", spy)
    res = sim.simulate(load_scenario("example2", ["simulation.duration=0.05"]), "analytic", progress=False)
    assert res.success
    assert during and all(n == 1 for _, n in during[0])
    assert blas_threads() == before

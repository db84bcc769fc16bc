"""A run streams: its memory does not depend on its length, and its stored signals go to disk as it
runs, byte for byte what the same rows kept in memory give."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from arms.scenario import load_scenario
from arms.simulate import simulate
from arms.storage import PARTIAL, DiskStore, MemoryStore, save_npz

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from harness import alive, descendants  # noqa: E402
from measure import tree_memory  # noqa: E402


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _chunks(n_rows: int, sizes):
    k = 0
    for size in sizes:
        if k >= n_rows:
            return
        yield k, min(size, n_rows - k)
        k += size


@pytest.mark.parametrize("stride", [1, 3, 10])
def test_both_stores_keep_every_strided_row_across_chunks_and_write_the_same_bytes(stride, tmp_path):
    rng = np.random.default_rng(stride)
    K, N = 1000, 4
    full = {"time": np.arange(K) * 1e-3, "y": rng.normal(size=(K, N)), "x": rng.normal(size=(K, N, 2))}
    mem, disk = MemoryStore(stride, "float32"), DiskStore(tmp_path / "run", stride, "float32")
    buffer = {name: np.empty((97, *a.shape[1:])) for name, a in full.items()}  # reused, as the loop's are
    for k0, rows in _chunks(K, [97, 1, 13, 97, 50] * 50):
        view = {}
        for name, a in full.items():
            buffer[name][:rows] = a[k0 : k0 + rows]
            view[name] = buffer[name][:rows]
        mem.update(k0, view)
        disk.update(k0, view)
    disk.close()
    assert not (tmp_path / "run" / PARTIAL).exists()
    kept = mem.signals(full)
    for name, a in full.items():
        expected = a[::stride].astype(np.float64 if name == "time" else np.float32)
        np.testing.assert_array_equal(kept[name], expected, err_msg=name)
        np.testing.assert_array_equal(disk.signals()[name], expected, err_msg=name)
    save_npz(tmp_path / "memory.npz", kept)
    assert _sha(tmp_path / "memory.npz") == _sha(disk.path)


def test_a_run_to_its_folder_streams_the_signals_and_they_equal_a_run_in_memory(tmp_path):
    scn = load_scenario("example2", ["simulation.duration=3"])
    on_disk = simulate(scn, "mujoco", progress=False, chunk_steps=250, store_dir=tmp_path)
    in_memory = simulate(scn, "mujoco", progress=False, chunk_steps=700)
    assert on_disk.paths["signals"] == tmp_path / "signals.npz"
    assert on_disk.metrics["rms_tracking_error_settled"] == in_memory.metrics["rms_tracking_error_settled"]
    assert list(on_disk.signals) == list(in_memory.signals)
    for name in in_memory.signals:
        np.testing.assert_array_equal(on_disk.signals[name], in_memory.signals[name], err_msg=name)
    save_npz(tmp_path / "again.npz", in_memory.signals)
    assert _sha(tmp_path / "again.npz") == _sha(tmp_path / "signals.npz")


def test_a_run_that_fails_keeps_what_it_stored(tmp_path):
    scn = load_scenario("example2", ["simulation.duration=3", "bounds.max_abs_control=50"])
    res = simulate(scn, "analytic", progress=False, store_dir=tmp_path)
    assert not res.success
    with np.load(tmp_path / "signals.npz") as z:
        stored = z["time"]
    assert stored.size == -(-res.metrics["steps"] // scn.simulation.stride) and stored[-1] <= res.failure.time


def _memory_of_a_long_run(tmp_path, window: float):
    """`arms run example2 --duration 1e6`: its processes' memory every 0.5 s for ``window`` seconds from
    the moment its loop writes its first rows, then Ctrl-C.  Returns (samples (t, bytes, rows on disk),
    exit status, the run's folder)."""
    out = tmp_path / "long"
    exe = Path(sys.executable).with_name("arms")
    cmd = [str(exe), "run", "example2", "--duration", "1e6", "--no-rrd", "--no-progress", "--out", str(out)]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    raw = out / PARTIAL / "y.raw"
    samples = []
    try:
        deadline = time.monotonic() + 300
        while not (raw.exists() and raw.stat().st_size > 0):  # started (the first run may compile)
            assert p.poll() is None, p.stderr.read()
            assert time.monotonic() < deadline, "the run never started"
            time.sleep(0.2)
        t0 = time.monotonic()
        while (t := time.monotonic() - t0) < window:
            assert p.poll() is None, p.stderr.read()
            samples.append((t, tree_memory(p.pid), raw.stat().st_size))
            time.sleep(0.5)
        kids = descendants(p.pid)
        os.kill(p.pid, signal.SIGINT)
        p.wait(timeout=300)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    return samples, p.returncode, out, kids


@pytest.mark.parametrize(
    "window",
    [20.0, pytest.param(60.0, marks=pytest.mark.slow)],  # the first minute on purpose (-m slow), 20 s by default
    ids=["20s", "minute"],
)
def test_a_long_run_holds_flat_memory_and_writes_as_it_goes(window, tmp_path):
    samples, rc, out, kids = _memory_of_a_long_run(tmp_path, window)
    t = np.array([s[0] for s in samples])
    mem = np.array([s[1] for s in samples], float)
    on_disk = np.array([s[2] for s in samples], float)
    start = window / 6  # the first sixth: the run's memory once its loop writes
    base = np.median(mem[t < start])
    later = mem[t >= start]
    print(f"memory: {base / 2**20:.0f} MB at the start, {later.max() / 2**20:.0f} MB at most over {window:g} s; "
          f"{on_disk[-1] / 2**20:.0f} MB of y written")  # fmt: skip
    assert later.max() - base < 64 * 2**20, (base, later.max())  # flat: the run grows on disk, not in memory
    assert mem.max() < 1.5 * 2**30
    assert on_disk[-1] > 2.5 * on_disk[t <= start].max() > 0  # and it was running all along, writing its rows
    # Ctrl-C: the run up to then is written, nothing is left running
    assert rc == 130
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "interrupted" and m["failure"] is None and m["steps"] > 0
    with np.load(out / "signals.npz") as z:
        assert z["y"].shape[0] == -(-m["steps"] // 10) and z["y"].dtype == np.float32
    assert not (out / PARTIAL).exists()
    assert kids and not any(alive(pid) for pid in kids)  # the output process ended with the command

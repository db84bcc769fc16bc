"""Campaigns on Dask: the local cluster and a running `dask scheduler` + `dask worker` pair give the
serial table; a killed sweep keeps its finished rows, leaves no worker and resumes to the same
table; a worker killed under a case fails that case and no other; grids; every port on 127.0.0.1."""

import csv
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from harness import alive, descendants, processes

from arms.campaigns import parse_grid, random_topology
from arms.cli import main
from arms.processes import Child, free_port, port_open
from arms.scenario import ScenarioError

SHORT = ["--set", "simulation.duration=1.5"]
COMPARED = (
    "key",
    "seed",
    "topology",
    "grid:controller.eps",
    "success",
    "message",
    "rms_tracking_error_settled",
    "max_abs_control",
    "steps",
)


def _rows(out: Path) -> list[dict]:
    with open(out / "sweep.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _table(out: Path) -> list[tuple]:
    """The table as values that do not depend on where or when a case ran, sorted by key."""
    return sorted(tuple(r.get(c, "") for c in COMPARED) for r in _rows(out))


def _sweep(out, *extra, status=0):
    argv = [
        "sweep",
        "example2",
        "--seeds",
        "0:4",
        "--topology",
        "random:6",
        *SHORT,
        "--grid",
        "controller.eps=[0.001, 0.05]",
        "--out",
        str(out),
        "--no-progress",
        *extra,
    ]
    assert main(argv) == status


@pytest.fixture(scope="module")
def serial_table(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    _sweep(out, "--serial")
    return _table(out)


def test_serial_campaign_table(serial_table, tmp_path):
    assert len(serial_table) == 8  # 4 seeds × 2 grid points
    assert all(r[4] == "True" for r in serial_table)
    eps = sorted({r[3] for r in serial_table})
    assert eps == ["0.001", "0.05"]


def test_local_dask_cluster_gives_the_serial_table(serial_table, tmp_path):
    out = tmp_path / "local"
    _sweep(out, "--jobs", "2")
    assert _table(out) == serial_table
    for name in ("sweep.parquet", "summary.json", "summary.png", "campaign.json"):
        assert (out / name).is_file(), name
    import pyarrow.parquet as pq

    assert pq.read_table(out / "sweep.parquet").num_rows == 8
    s = json.loads((out / "summary.json").read_text())
    assert s["cases"] == 8 and len(s["groups"]) == 2
    assert {json.dumps(g["grid"]) for g in s["groups"]} == {'{"controller.eps": 0.001}', '{"controller.eps": 0.05}'}
    for g in s["groups"]:
        lo, hi = g["rms_tracking_error_settled"]["median_ci95"]
        assert lo <= g["rms_tracking_error_settled"]["median"] <= hi
    workers = {r["worker"] for r in _rows(out)}
    assert len(workers) == 2  # both workers took cases


def test_running_dask_cluster_by_scheduler_address(serial_table, tmp_path):
    """A real `dask scheduler` and `dask worker` on 127.0.0.1, joined with --scheduler."""
    dask_cli = shutil.which("dask", path=str(Path(sys.executable).parent))
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"}
    local = ["--host", "127.0.0.1", "--dashboard-address", "127.0.0.1:0"]  # every port on this machine only
    sched = Child([dask_cli, "scheduler", *local, "--port", str(port)], env=env)
    worker = None
    try:
        deadline = time.time() + 60
        while not port_open("127.0.0.1", port) and time.time() < deadline:
            time.sleep(0.2)
        worker = Child([dask_cli, "worker", addr, *local, "--nthreads", "1", "--nworkers", "2"], env=env)
        out = tmp_path / "remote"
        _sweep(out, "--scheduler", addr)
        assert _table(out) == serial_table
        listening = subprocess.run(["ss", "-ltnp"], capture_output=True, text=True).stdout.splitlines()
        pids = {sched.pid, worker.pid, *descendants(sched.pid), *descendants(worker.pid)}
        ours = [ln for ln in listening if any(f"pid={p}," in ln for p in pids)]
        assert ours and all("127.0.0.1:" in ln for ln in ours), ours
    finally:
        if worker is not None:
            worker.stop()
        sched.stop()


def _workers_of(pid: int) -> set[int]:
    procs = processes()
    return {p for p in descendants(pid) if "multiprocessing.spawn" in procs.get(p, (0, ""))[1]}


def _start_long_sweep(out: Path, cases: int = 24, duration: float = 6.0):
    argv = [
        sys.executable,
        "-m",
        "arms.cli",
        "sweep",
        "example2",
        "--seeds",
        f"0:{cases}",
        "--set",
        f"simulation.duration={duration}",
        "--jobs",
        "2",
        "--out",
        str(out),
        "--no-progress",
    ]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_rows(out: Path, n: int, proc, timeout: float = 240) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if (out / "sweep.csv").exists() and len(_rows(out)) >= n:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    raise AssertionError("the sweep did not get going")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL])
def test_killed_sweep_keeps_its_rows_leaves_no_worker_and_resumes(sig, tmp_path):
    out = tmp_path / "killed"
    p = _start_long_sweep(out)
    _wait_rows(out, 3, p)
    workers = _workers_of(p.pid)
    assert len(workers) == 2
    t0 = time.time()
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    if sig != signal.SIGKILL:
        assert p.returncode == 130 and "interrupted" in err, err
        assert time.time() - t0 < 15  # stops within a few seconds
    deadline = time.time() + 15
    while any(alive(w) for w in workers) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(alive(w) for w in workers), "a worker survived the command"
    kept = _rows(out)
    assert 3 <= len(kept) < 24 and len({r["key"] for r in kept}) == len(kept)
    # the same command resumes: every case exactly once
    assert (
        main(
            [
                "sweep",
                "example2",
                "--seeds",
                "0:24",
                "--set",
                "simulation.duration=6",
                "--jobs",
                "2",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    rows = _rows(out)
    assert sorted(int(r["seed"]) for r in rows) == list(range(24))
    s = json.loads((out / "summary.json").read_text())
    assert s["resumed_from"] == len(kept) and s["cases"] == 24
    # and equals an uninterrupted campaign, case by case
    ref = tmp_path / "ref"
    assert (
        main(
            [
                "sweep",
                "example2",
                "--seeds",
                "0:24",
                "--set",
                "simulation.duration=6",
                "--serial",
                "--out",
                str(ref),
                "--no-progress",
            ]
        )
        == 0
    )
    cols = ("key", "seed", "success", "rms_tracking_error_settled", "max_abs_control")
    assert sorted(tuple(r[c] for c in cols) for r in rows) == sorted(tuple(r[c] for c in cols) for r in _rows(ref))


def test_a_worker_killed_under_a_case_fails_that_case_only(tmp_path):
    out = tmp_path / "wk"
    # cases of ~2 s, so that the kill lands inside a case, not on the boundary between two (a
    # worker killed just as it is handed its next case fails that one as well, which Dask counts
    # as processing there)
    p = _start_long_sweep(out, cases=8, duration=30.0)
    _wait_rows(out, 1, p)
    time.sleep(0.5)  # both workers are inside a case now
    victim = sorted(_workers_of(p.pid))[0]
    os.kill(victim, signal.SIGKILL)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 1, err  # a case failed; the sweep went on to the end
    rows = _rows(out)
    assert sorted(int(r["seed"]) for r in rows) == list(range(8))
    failed = [r for r in rows if r["success"] != "True"]
    assert len(failed) == 1 and "worker failed" in failed[0]["message"] and "not retried" in failed[0]["message"]


def test_resume_is_keyed_by_the_full_parameters(tmp_path):
    out = tmp_path / "keys"
    base = [
        "sweep",
        "example2",
        "--seeds",
        "0:2",
        "--set",
        "simulation.duration=1",
        "--serial",
        "--out",
        str(out),
        "--no-progress",
    ]
    assert main(base) == 0
    first = {r["key"] for r in _rows(out)}
    assert main(base) == 0  # nothing new: the same cases
    assert len(_rows(out)) == 2
    assert main([*base, "--set", "controller.eps=0.05"]) == 0  # the same seeds, other parameters: new cases
    rows = _rows(out)
    assert len(rows) == 4 and first < {r["key"] for r in rows}
    assert main([*base, "--fresh"]) == 0
    assert {r["key"] for r in _rows(out)} == first


def test_grid_values_are_toml_arrays():
    assert parse_grid(["controller.rho=[[12, 18], [20, 30]]", "controller.eps=[0.01]"]) == [
        ("controller.rho", [[12, 18], [20, 30]]),
        ("controller.eps", [0.01]),
    ]
    for bad in ("controller.eps=0.1", "controller.eps=[]", "controller.eps", "controller.eps=[1,"):
        with pytest.raises(ScenarioError, match="--grid"):
            parse_grid([bad])


def test_the_random_topology_class_is_pinned():
    """The graphs `--topology random:N` draws: their hashes for a few seeds must not drift (results on
    the class, and the tuned scenarios of docs/design.md, depend on it)."""
    pins = {
        (12, 0): "3600486765aff125",
        (12, 7): "d1f33f8f4f67fcee",
        (30, 0): "4e1b1f2bee2fbd72",
        (30, 123): "88dd6cb03a3072fe",
    }
    for (n, seed), digest in pins.items():
        g = random_topology(n, seed)
        blob = np.concatenate([g.adjacency.ravel(), g.pinning]).tobytes()
        assert hashlib.sha256(blob).hexdigest()[:16] == digest, (n, seed)

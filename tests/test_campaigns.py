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


DASK_LOCAL = ["--host", "127.0.0.1", "--dashboard-address", "127.0.0.1:0"]  # every port on this machine only


def _dask_cluster(nthreads: int = 1, nworkers: int = 2, scheduler_config: dict | None = None):
    """A `dask scheduler` (its default configuration, or that with ``scheduler_config``, e.g.
    ``{"WORKER_SATURATION": "inf"}``) and a `dask worker` on 127.0.0.1: (address, scheduler, worker)."""
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    config = {f"DASK_DISTRIBUTED__SCHEDULER__{k}": v for k, v in (scheduler_config or {}).items()}
    sched = Child([_dask_cli(), "scheduler", *DASK_LOCAL, "--port", str(port)], env=_dask_env() | config)
    deadline = time.time() + 60
    while not port_open("127.0.0.1", port) and time.time() < deadline:
        time.sleep(0.2)
    return addr, sched, _dask_worker(addr, nthreads, nworkers)


def _dask_cli() -> str:
    return shutil.which("dask", path=str(Path(sys.executable).parent))


def _dask_env() -> dict:
    """This environment without its Dask settings (the cluster runs on its defaults)."""
    return {k: v for k, v in os.environ.items() if not k.startswith("DASK_")}


def _dask_worker(addr: str, nthreads: int = 1, nworkers: int = 1) -> Child:
    """A `dask worker` process (``nworkers`` workers of ``nthreads`` threads) joining the scheduler at ``addr``."""
    cmd = [_dask_cli(), "worker", addr, *DASK_LOCAL, "--nthreads", str(nthreads), "--nworkers", str(nworkers)]
    return Child(cmd, env=_dask_env())


def _listening(pids: set[int]) -> list[str]:
    lines = subprocess.run(["ss", "-ltnp"], capture_output=True, text=True).stdout.splitlines()
    return [ln for ln in lines if any(f"pid={p}," in ln for p in pids)]


def test_running_dask_cluster_by_scheduler_address(serial_table, tmp_path):
    """A real `dask scheduler` and `dask worker` on 127.0.0.1, joined with --scheduler."""
    addr, sched, worker = _dask_cluster()
    try:
        out = tmp_path / "remote"
        _sweep(out, "--scheduler", addr)
        assert _table(out) == serial_table
        remote = descendants(worker.pid)
        assert {int(r["worker"].rsplit(":", 1)[1]) for r in _rows(out)} <= remote  # the cases ran on its workers
        ours = _listening({sched.pid, worker.pid, *descendants(sched.pid), *remote})
        assert ours and all("127.0.0.1:" in ln for ln in ours), ours
    finally:
        worker.stop()
        sched.stop()


def _per_worker(client) -> int:
    """The most cases the scheduler has processing on one worker now."""
    return max((len(keys) for keys in client.processing().values()), default=0)


def _most_per_worker_until_done(client, proc, every: float) -> int:
    """Sample :func:`_per_worker` every ``every`` seconds until ``proc`` ends: the most seen."""
    seen = 0
    while proc.poll() is None:
        seen = max(seen, _per_worker(client))
        time.sleep(every)
    return seen


def _kill_in_first_case(addr: str, out: Path, cases: int) -> tuple[list[dict], int, tuple]:
    """A sweep of ``cases`` on the cluster at ``addr``; one worker killed the moment it is handed its
    first case, and the scheduler sampled until the sweep ends: (rows, the most cases seen processing
    on one worker, the scheduler's (allowed_failures, worker saturation) afterwards)."""
    from distributed import Client

    with Client(addr, timeout=20) as c:
        c.wait_for_workers(2, timeout=60)
        pids = c.run(os.getpid)
        p = _start_long_sweep(out, cases=cases, duration=50.0, engine=("--scheduler", addr))
        deadline = time.time() + 120
        while not (busy := [w for w, keys in c.processing().items() if keys]) and time.time() < deadline:
            assert p.poll() is None, p.communicate()
            time.sleep(0.01)
        assert busy, "no case reached a worker"
        os.kill(pids[busy[0]], signal.SIGKILL)  # a worker in its first case
        seen = _most_per_worker_until_done(c, p, 0.05)  # the rest of the campaign, through the worker's restart
        _, err = p.communicate(timeout=300)
        assert p.returncode == 1, err
        settings = c.run_on_scheduler(
            lambda dask_scheduler: (dask_scheduler.allowed_failures, dask_scheduler.WORKER_SATURATION)
        )
    return _rows(out), seen, settings


@pytest.mark.parametrize(
    "config, cases",
    [
        ({"WORKER_SATURATION": "inf"}, 12),
        # the other two modes of the engine, each ~25 s: run on purpose with -m slow (the suite's time)
        pytest.param({}, 12, marks=pytest.mark.slow),
        pytest.param({}, 4, marks=pytest.mark.slow),
    ],
    ids=["scheduler-without-queue", "queued", "small-campaign"],
)
def test_a_remote_worker_killed_in_its_first_case_fails_that_case_only(config, cases, tmp_path):
    """A worker killed the moment it is handed its first case, on a scheduler of default configuration
    (allowed-failures 3, worker saturation 1.1) with a campaign it queues and one too small to queue,
    and on one started without queueing: Dask hands small groups to workers two at a time, and without
    queueing a graph's tasks to one worker, so the sweep must keep every case but the running one off
    the workers.  Exactly that case fails, not retried; the scheduler's own values are back afterwards."""
    addr, sched, worker = _dask_cluster(scheduler_config=config)
    try:
        rows, seen, settings = _kill_in_first_case(addr, tmp_path / "rk", cases)
        assert seen == 1
        assert sorted(int(r["seed"]) for r in rows) == list(range(cases))
        failed = [r for r in rows if r["success"] != "True"]
        assert len(failed) == 1 and "not retried" in failed[0]["message"], [(r["seed"], r["message"]) for r in failed]
        assert settings == (3, float(config.get("WORKER_SATURATION", 1.1)))  # distributed's defaults, or the given
    finally:
        worker.stop()
        sched.stop()


LONGER = ["simulation.duration=4"]


@pytest.mark.slow  # ~22 s; the engine's scheduling, run on purpose with -m slow
def test_a_worker_joining_a_campaign_on_a_scheduler_without_queue_gets_its_own_case(tmp_path):
    """On a scheduler started without queueing (worker saturation inf), Dask sends a graph's tasks of
    one group to one worker once the group is larger than twice the threads.  A campaign that starts
    on one worker (its group soon that large) and is joined by a second: when both are free, each gets
    one case, never both cases one of them."""
    from distributed import Client

    addr, sched, first = _dask_cluster(nworkers=1, scheduler_config={"WORKER_SATURATION": "inf"})
    second = None
    try:
        with Client(addr, timeout=20) as c:
            c.wait_for_workers(1, timeout=60)
            out = tmp_path / "joined"
            p = _start_long_sweep(out, cases=16, duration=25.0, engine=("--scheduler", addr))
            # more than 2 × 1 thread's worth of cases submitted: the group is root-ish; ~6 s of cases left
            _wait_rows(out, 3, p)
            second = _dask_worker(addr)
            seen = _most_per_worker_until_done(c, p, 0.02)
            _, err = p.communicate(timeout=300)
            assert p.returncode == 0, err
        rows = _rows(out)
        assert sorted(int(r["seed"]) for r in rows) == list(range(16)) and all(r["success"] == "True" for r in rows)
        assert len({r["worker"] for r in rows}) == 2  # the worker that joined took cases
        assert seen == 1
    finally:
        if second is not None:
            second.stop()
        first.stop()
        sched.stop()


@pytest.mark.slow  # ~15 s; the engine's scheduling, run on purpose with -m slow
def test_a_case_never_waits_on_a_worker_behind_another(tmp_path):
    """A campaign too small for Dask to queue, and one it queues while two more workers join: at every
    sample, at most one case processing per worker (the local cluster's table against the serial one
    is test_local_dask_cluster_gives_the_serial_table)."""
    import threading

    from arms.campaigns import sweep
    from arms.campaigns.engine import DaskEngine

    engine = DaskEngine(jobs=2)
    seen, stop, grow = [], threading.Event(), threading.Event()

    def watch():
        while not stop.is_set():
            now = _per_worker(engine.client)
            seen.append(now)
            if grow.is_set() and now:
                grow.clear()
                engine.cluster.scale(4)  # more threads than half the cases in the cluster
            time.sleep(0.01)

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        rows, _ = sweep("example2", range(4), SHORT[1:], out=tmp_path / "small", engine=engine, progress=False)
        assert sorted(int(r["seed"]) for r in rows) == list(range(4)) and all(r["success"] == "True" for r in rows)
        grow.set()  # 48 cases of ~0.3 s: the workers that join (~2 s to start) come in the middle
        rows, _ = sweep("example2", range(48), LONGER, out=tmp_path / "grows", engine=engine, progress=False)
        assert sorted(int(r["seed"]) for r in rows) == list(range(48)) and all(r["success"] == "True" for r in rows)
        assert len({r["worker"] for r in rows}) == 4  # the workers that joined took cases
    finally:
        stop.set()
        watcher.join()
        engine.close()
    assert max(seen) == 1 and seen.count(1) > 20, (max(seen), len(seen))


def test_every_case_is_in_one_dask_group():
    """Dask queues by task group, the first part of a key: a case whose key is a hex word of letters
    only must still be in the group of the others."""
    from dask.utils import key_split

    from arms.campaigns.engine import task_key

    class C:
        key = "abcdefabcdefabcd"

    assert key_split(task_key(C())) == "case"
    C.key = "0123456789abcdef"
    assert key_split(task_key(C())) == "case"
    assert key_split(f"case-{'abcdefabcdefabcd'}") != "case"  # what a string key did


def test_a_cluster_of_threaded_workers_is_refused(tmp_path, capsys):
    addr, sched, worker = _dask_cluster(nthreads=2, nworkers=1)
    try:
        from distributed import Client

        with Client(addr, timeout=20) as c:
            c.wait_for_workers(1, timeout=60)
        assert main(["sweep", "example2", "--seeds", "0:1", "--scheduler", addr, "--out", str(tmp_path / "t")]) == 2
        err = capsys.readouterr().err
        assert "runs 2 threads" in err and "--nthreads 1" in err
    finally:
        worker.stop()
        sched.stop()


def test_the_local_cluster_listens_on_127_0_0_1_only():
    from arms.campaigns.engine import DaskEngine

    engine = DaskEngine(jobs=2)
    try:
        pids = {os.getpid(), *descendants(os.getpid())}
        ours = _listening(pids)
        assert len(ours) >= 4 and all("127.0.0.1:" in ln for ln in ours), ours  # scheduler, dashboard, workers
        assert len(engine.worker_pids()) == 2
    finally:
        engine.close()


def test_a_plain_client_cannot_submit_to_the_local_cluster():
    """The local cluster speaks TLS with certificates made for it: a plain TCP client, a TLS client
    without certificates and one with certificates of another authority are all refused; the
    campaign's own client runs a task."""
    import subprocess
    import sys

    from arms.campaigns.engine import DaskEngine

    engine = DaskEngine(jobs=1)
    try:
        addr = engine.client.scheduler.address
        assert addr.startswith("tls://127.0.0.1:")
        assert engine.client.submit(sum, [1, 2]).result(timeout=60) == 3
        probe = (
            "import sys\n"
            "from distributed import Client\n"
            "from distributed.security import Security\n"
            "addr, how = sys.argv[1], sys.argv[2]\n"
            "sec = Security.temporary() if how == 'other' else None\n"
            "target = addr.replace('tls://', 'tcp://') if how == 'plain' else addr\n"
            "try:\n"
            "    c = Client(target, timeout=5, security=sec)\n"
            "    print('SUBMITTED', c.submit(sum, [1, 2]).result(timeout=10))\n"
            "except Exception as exc:\n"
            "    print('REFUSED', type(exc).__name__)\n"
        )
        for how in ("plain", "tls-without-certificates", "other"):
            r = subprocess.run([sys.executable, "-c", probe, addr, how], capture_output=True, text=True, timeout=120)
            assert "REFUSED" in r.stdout and "SUBMITTED" not in r.stdout, (how, r.stdout, r.stderr[-500:])
    finally:
        engine.close()


def test_a_grid_over_list_valued_and_scalar_keys_is_their_product(tmp_path):
    out = tmp_path / "grid"
    argv = ["sweep", "example2", "--seeds", "0:2", "--set", "simulation.duration=0.5", "--serial"]
    argv += ["--grid", "controller.rho=[[12, 18], [20, 30]]", "--grid", "controller.eps=[0.001, 0.05]"]
    assert main([*argv, "--out", str(out), "--no-progress"]) == 0
    rows = _rows(out)
    points = {(r["grid:controller.rho"], r["grid:controller.eps"]) for r in rows}
    assert len(rows) == 8 and points == {
        (json.dumps(a), json.dumps(b)) for a in ([12, 18], [20, 30]) for b in (0.001, 0.05)
    }
    s = json.loads((out / "summary.json").read_text())
    assert len(s["groups"]) == 4 and all(g["cases"] == 2 for g in s["groups"])
    assert {tuple(g["grid"]["controller.rho"]) for g in s["groups"]} == {(12, 18), (20, 30)}
    # two seeds per point: a median, but no confidence interval from so few
    g = s["groups"][0]["rms_tracking_error_settled"]
    assert g["median"] > 0 and all(v != v for v in g["median_ci95"])  # NaN


def test_cases_carry_the_files_their_scenario_names_by_value(tmp_path):
    """A switching schedule and its graphs travel inside the case: the run needs none of them on disk,
    and the key follows their contents, not their paths."""
    from arms.campaigns.cases import build_cases
    from controllers.graph import Graph

    fig4 = Path(__file__).resolve().parents[1] / "assets" / "graphs" / "fig4_reconstruction.toml"
    g = Graph.from_toml(fig4)
    folder = tmp_path / "here"
    folder.mkdir()
    a = g.adjacency.copy()
    a[4, 1], a[4, 2] = 0.0, 1.0
    Graph(g.adjacency, g.pinning, name="g").to_toml(folder / "a.toml")
    Graph(a, g.pinning, name="other").to_toml(folder / "b.toml")
    sched = folder / "s.toml"
    sched.write_text('switches = [[0.0, "a.toml"], [0.2, "b.toml"]]\n')
    sets = [f'network.schedule="{sched}"', "simulation.duration=0.4"]
    _, cases = build_cases("example2", range(1), sets, [None], [], "analytic")
    (case,) = cases
    assert set(case.files["network.schedule"]) == {"s.toml", "graph0.toml", "graph1.toml"}
    moved = tmp_path / "moved"
    folder.rename(moved)  # nothing of the schedule is where the scenario said any more
    from arms.campaigns.engine import run_case

    row = run_case(case)
    assert row["success"] and row["steps"] == 400, (row["message"], row["steps"])
    assert not str(case.scenario().network.schedule).startswith(str(folder))
    # the same contents elsewhere: the same key; other contents: another key
    sets2 = [f'network.schedule="{moved / "s.toml"}"', "simulation.duration=0.4"]
    assert build_cases("example2", range(1), sets2, [None], [], "analytic")[1][0].key == case.key
    Graph(a, g.pinning, name="other").to_toml(moved / "a.toml")
    assert build_cases("example2", range(1), sets2, [None], [], "analytic")[1][0].key != case.key


def _workers_of(pid: int) -> set[int]:
    procs = processes()
    return {p for p in descendants(pid) if "multiprocessing.spawn" in procs.get(p, (0, ""))[1]}


def _start_long_sweep(out: Path, cases: int = 24, duration: float = 6.0, engine=("--jobs", "2")):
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
        *engine,
        "--out",
        str(out),
        "--no-progress",
    ]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _sleep_into_the_next_case(out: Path) -> None:
    """After the first row: wait a third of that case's loop time (at least 0.5 s), so that both
    workers, which began their second cases about when the first ended, are well inside them."""
    first = float(_rows(out)[0]["wall_time_s"])
    time.sleep(max(0.5, first / 3.0))


def _wait_rows(out: Path, n: int, proc, timeout: float = 240) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if (out / "sweep.csv").exists() and len(_rows(out)) >= n:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    raise AssertionError("the sweep did not get going")


KILLED_CASES = 12  # 6 s each: a sweep still under way after its third row, and a short resume and reference


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL])
def test_killed_sweep_keeps_its_rows_leaves_no_worker_and_resumes(sig, tmp_path):
    out = tmp_path / "killed"
    p = _start_long_sweep(out, cases=KILLED_CASES)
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
    assert 3 <= len(kept) < KILLED_CASES and len({r["key"] for r in kept}) == len(kept)
    if sig != signal.SIGTERM:  # the resume does not depend on how the command ended: checked once, below
        return
    # the same command resumes: every case exactly once
    assert (
        main(
            [
                "sweep",
                "example2",
                "--seeds",
                f"0:{KILLED_CASES}",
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
    assert sorted(int(r["seed"]) for r in rows) == list(range(KILLED_CASES))
    s = json.loads((out / "summary.json").read_text())
    assert s["resumed_from"] == len(kept) and s["cases"] == KILLED_CASES
    # and equals an uninterrupted campaign, case by case
    ref = tmp_path / "ref"
    assert (
        main(
            [
                "sweep",
                "example2",
                "--seeds",
                f"0:{KILLED_CASES}",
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
    # cases of ~2 s, so that the kill lands inside a case, not between two (a worker killed with no
    # case on it fails none)
    p = _start_long_sweep(out, cases=8, duration=100.0)
    _wait_rows(out, 1, p)
    _sleep_into_the_next_case(out)  # both workers are inside a case now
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


@pytest.mark.parametrize("pinned", [2, 5, 30])
def test_more_pinned_followers_keep_the_graph_and_pin_that_many(pinned):
    """random_topology(n, seed, pinned): the edges of the one-pinned graph, follower 1 still pinned, and
    exactly ``pinned`` followers hearing the leader, each with the leader weight; a bad count refused."""
    one = random_topology(30, 5)
    g = random_topology(30, 5, pinned)
    np.testing.assert_array_equal(g.adjacency, one.adjacency)
    assert g.pinning[0] == 4.0 and np.count_nonzero(g.pinning) == pinned
    assert set(np.unique(g.pinning)) <= {0.0, 4.0}
    assert g.name == f"random30p{pinned}_seed5" and one.name == "random30_seed5"
    assert not np.array_equal(random_topology(30, 6, pinned).pinning, g.pinning) or pinned == 30
    with pytest.raises(ValueError, match="pinned"):
        random_topology(30, 5, 31)


def test_a_programming_error_in_a_case_raises_and_is_not_a_failed_case(monkeypatch):
    """Only the scenario's rules make a refused case; a bug (here a TypeError inside the run) raises
    from run_case (serially), and on Dask becomes a row saying so, never 'diverged'."""
    import arms.campaigns.engine
    from arms.campaigns.cases import build_cases
    from arms.campaigns.engine import run_case

    _, (case,) = build_cases("example2", range(1), ["simulation.duration=0.1"], [None], [], "analytic")

    def broken(*a, **k):
        raise TypeError("a bug")

    monkeypatch.setattr(arms.campaigns.engine, "simulate", broken)
    with pytest.raises(TypeError, match="a bug"):
        run_case(case)
    _, (bad,) = build_cases(
        "example2", range(1), ["simulation.duration=0.1", "controller.eps=0.05"], [None], [], "analytic"
    )
    raw = json.loads(json.dumps(bad.raw))
    raw["controller"]["eps"] = -1.0  # refused by the scenario's rules when the worker builds it
    import dataclasses

    row = run_case(dataclasses.replace(bad, raw=raw))
    assert row["success"] is False and "controller.eps" in row["message"], row["message"]


def test_the_row_of_a_finished_future_says_why_there_is_no_result():
    """Each way a case's future can end: its own row; a worker that died (not retried); the case's code
    raising; the cluster dropping it (cancelled or lost), which must not abort the campaign."""
    from distributed import KilledWorker

    from arms.campaigns.cases import build_cases
    from arms.campaigns.engine import DaskEngine

    _, (case,) = build_cases("example2", range(1), ["simulation.duration=0.1"], [None], [], "analytic")

    class Done:
        def __init__(self, status, result=None, exc=None):
            self.status, self._result, self._exc = status, result, exc

        def result(self):
            return self._result

        def exception(self):
            if self.status != "error":
                raise AssertionError("only an erred future has an exception")
            return self._exc

    own = {"key": case.key, "success": True}
    assert DaskEngine._row(Done("finished", result=own), case) is own
    died = DaskEngine._row(Done("error", exc=KilledWorker("t", "w", 0)), case)
    assert died["success"] is False and "died while running this case (not retried)" in died["message"]
    raised = DaskEngine._row(Done("error", exc=ValueError("bad\nsecond line")), case)
    assert raised["message"] == "case raised: ValueError: bad"
    for status in ("cancelled", "lost"):
        lost = DaskEngine._row(Done(status), case)
        assert lost["success"] is False and lost["message"] == f"case lost: the cluster dropped it ({status})"
        assert lost["key"] == case.key and lost["seed"] == case.seed

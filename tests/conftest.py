"""Shared test set-up: every test in its own folder, and no process left behind by the suite."""

import re

import pytest

_WATCH = re.compile(r"rerun_cli/rerun|arms\.cli|arms\.outputs|bin/arms |dask[- ](scheduler|worker)|distributed\.cli")
_BEFORE: set[int] = set()


def _watched() -> set[int]:
    from harness import processes

    return {pid for pid, (_, cmd) in processes().items() if _WATCH.search(cmd)}


def pytest_sessionstart(session):
    _BEFORE.update(_watched())


def pytest_sessionfinish(session, exitstatus):
    """Fail the run if the suite left a viewer, a worker or an arms command running."""
    import time

    from harness import processes

    deadline = time.time() + 5  # children that are being ended get a moment
    left = _watched() - _BEFORE
    while left and time.time() < deadline:
        time.sleep(0.2)
        left = _watched() - _BEFORE
    if left:
        procs = processes()
        print("\nprocesses left running by the test suite:")
        for pid in sorted(left):
            print(f"  {pid}: {procs.get(pid, (0, '?'))[1][:200]}")
        session.exitstatus = 1


@pytest.fixture(autouse=True)
def _run_in_tmp(tmp_path, monkeypatch):
    """Every test runs in its own folder: MuJoCo writes MUJOCO_LOG.TXT into the working directory
    when it warns, and nothing a test does should land in the checkout."""
    monkeypatch.chdir(tmp_path)

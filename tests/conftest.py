"""Shared test set-up: every test in its own folder, and no process left behind by the suite."""

import os
import uuid

import pytest

# Every process the suite starts inherits this mark (viewers, browsers, Xvfb, Dask schedulers and
# workers, arms commands and their output processes): at the end, any process still carrying it
# was left behind.  Processes of other sessions on the machine do not carry it.
MARK = "ARMS_TEST_SESSION"
_SESSION = uuid.uuid4().hex


def _marked() -> dict[int, str]:
    """{pid: command line} of the live processes carrying this session's mark, this one aside."""
    from harness import processes

    needle = f"{MARK}={_SESSION}".encode()
    out = {}
    for pid, (ppid, cmd) in processes().items():
        if pid == os.getpid():
            continue
        try:
            with open(f"/proc/{pid}/environ", "rb") as fh:
                env = fh.read()
        except OSError:
            continue
        # multiprocessing's resource tracker lives as long as this process, which started it
        if needle in env.split(b"\0") and not (ppid == os.getpid() and "resource_tracker" in cmd):
            out[pid] = cmd
    return out


def pytest_sessionstart(session):
    os.environ[MARK] = _SESSION


def pytest_sessionfinish(session, exitstatus):
    """Fail the run if the suite left any process running (a viewer, a browser, a worker, a command)."""
    import time

    deadline = time.time() + 5  # children that are being ended get a moment
    left = _marked()
    while left and time.time() < deadline:
        time.sleep(0.2)
        left = _marked()
    if left:
        print("\nprocesses left running by the test suite:")
        for pid, cmd in sorted(left.items()):
            print(f"  {pid}: {cmd[:200]}")
        session.exitstatus = 1


@pytest.fixture(autouse=True)
def _run_in_tmp(tmp_path, monkeypatch):
    """Every test runs in its own folder: MuJoCo writes MUJOCO_LOG.TXT into the working directory
    when it warns, and nothing a test does should land in the checkout."""
    monkeypatch.chdir(tmp_path)

"""Processes the testbed starts, and their end: nothing outlives the command that started it.

Every child (a Rerun viewer for a screenshot, the web viewer's server, a local cluster's
workers) starts in a process group of its own and is registered here; it is ended, group and
all, when its ``with`` block closes, when the command ends, fails, or is interrupted (SIGINT or
SIGTERM, see :func:`install_signal_handlers`).  The one exception is a child started with
``detach=True`` — a viewer the user asked for with ``--spawn`` — which stays open for them.
Servers bind to 127.0.0.1 unless the user asks otherwise.
"""

from __future__ import annotations

import atexit
import os
import re
import signal
import socket
import subprocess
import tempfile
import time

__all__ = [
    "Child",
    "Interrupted",
    "ViewerError",
    "install_signal_handlers",
    "free_port",
    "port_open",
    "stop_all",
    "scope",
    "LOCALHOST",
]

LOCALHOST = "127.0.0.1"
_CHILDREN: set[Child] = set()
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


class ViewerError(RuntimeError):
    """A Rerun viewer could not do what was asked (one line: its own reason)."""


class Interrupted(KeyboardInterrupt):
    """SIGTERM (or SIGINT) reached the command: unwind, end the children, exit 130."""


def install_signal_handlers() -> None:
    """Turn SIGTERM into :class:`Interrupted` in the main thread, as SIGINT is KeyboardInterrupt."""

    def handler(signum, frame):
        raise Interrupted(signal.Signals(signum).name)

    signal.signal(signal.SIGTERM, handler)


def _bind(host: str, port: int, refused: str) -> int:
    """The port a socket binds on ``host`` (0: a free one), released at once; else a :class:`ViewerError`
    beginning with ``refused``."""
    try:
        with socket.socket() as s:
            s.bind((host, port))
            return s.getsockname()[1]
    except OSError as exc:
        raise ViewerError(f"{refused} ({exc.strerror or exc})") from None


def free_port(host: str = LOCALHOST) -> int:
    """A port free on ``host`` now (a bad address is a :class:`ViewerError` naming ``--bind``)."""
    return _bind(host, 0, f"--bind {host!r}: cannot listen there")


def check_port_free(host: str, port: int, option: str) -> int:
    """``port`` if nothing listens on it at ``host`` and it can be bound; else a :class:`ViewerError`."""
    return _bind(host, port, f"{option} {port}: cannot listen on {host}:{port}")


def port_open(host: str, port: int, timeout: float = 0.5) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


class Child:
    """A child process in its own process group; its output goes to a log file.

    ``stop()`` ends the whole group: SIGTERM, then SIGKILL after ``grace`` seconds.
    """

    def __init__(
        self,
        cmd: list[str],
        *,
        detach: bool = False,
        env: dict | None = None,
        cwd: str | None = None,
        pipes: bool = False,
    ):
        self.cmd = [str(c) for c in cmd]
        self.detach = detach
        self._log = tempfile.NamedTemporaryFile(prefix="arms-child-", suffix=".log", delete=False)  # noqa: SIM115
        # with ``pipes``, the child's stdin and stdout are pipes to this process (its stderr is the log)
        self.proc = subprocess.Popen(
            self.cmd,
            stdin=subprocess.PIPE if pipes else subprocess.DEVNULL,
            stdout=subprocess.PIPE if pipes else self._log,
            stderr=self._log if pipes else subprocess.STDOUT,
            start_new_session=True,  # its own process group: stop() ends it and its children
            env=env,
            cwd=cwd,
        )
        try:  # the child holds the file open; with no name left, nothing stays behind even after a SIGKILL
            os.unlink(self._log.name)
        except OSError:
            pass
        if not detach:
            _CHILDREN.add(self)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        """Everything the child wrote so far (ANSI colours removed)."""
        try:  # pread: the child shares the file's offset, which a read here must not move
            fd = self._log.fileno()
            return _ANSI.sub("", os.pread(fd, os.fstat(fd).st_size, 0).decode(errors="replace"))
        except (OSError, ValueError):
            return ""

    def reason(self) -> str:
        """The line of the output that says most about a failure (an error line, else the last one)."""
        lines = [ln.strip() for ln in self.output().splitlines() if ln.strip()]
        for pattern in ("No graphics adapter", "panicked", "ERROR", "Error", "error"):
            hits = [ln for ln in lines if pattern in ln]
            if hits:
                return hits[0][:400]
        return lines[-1][:400] if lines else f"exit status {self.proc.returncode}"

    def wait(self, timeout: float | None = None) -> int | None:
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, grace: float = 5.0) -> None:
        """End the child's process group (idempotent)."""
        _CHILDREN.discard(self)
        if self.proc.poll() is None:
            _signal_group(self.proc.pid, signal.SIGTERM)
            deadline = time.monotonic() + grace
            while self.proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)
        _signal_group(self.proc.pid, signal.SIGKILL)  # what is left of the group
        if self.proc.poll() is None:
            self.proc.wait(timeout=grace)
        _wait_group_gone(self.proc.pid, grace)  # SIGKILL is asynchronous: a grandchild may still be dying
        self._log.close()

    def __enter__(self) -> Child:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _signal_group(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)  # the group id is the child's pid (start_new_session)
    except (ProcessLookupError, PermissionError):
        pass


def _wait_group_gone(pgid: int, timeout: float) -> None:
    """Wait until no live (non-zombie) process of group ``pgid`` is left (Linux /proc; else return)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            names = [n for n in os.listdir("/proc") if n.isdigit()]
        except OSError:
            return
        left = False
        for name in names:
            try:
                with open(f"/proc/{name}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if fields[0] != "Z" and int(fields[2]) == pgid:
                left = True
                break
        if not left:
            return
        time.sleep(0.01)


def stop_all(keep: set | frozenset = frozenset()) -> None:
    """End every registered child but those in ``keep`` (on exit, failure or interruption)."""
    for child in list(_CHILDREN - set(keep)):
        child.stop(grace=2.0)


class scope:
    """``with scope():`` ends, on leaving, the children started inside it (and only those)."""

    def __enter__(self) -> scope:
        self._before = frozenset(_CHILDREN)
        return self

    def __exit__(self, *exc) -> None:
        stop_all(keep=self._before)


atexit.register(stop_all)

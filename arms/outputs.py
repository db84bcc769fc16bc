"""The output process: a command's Rerun recording and figures, made beside its loop.

``arms run``, ``compare`` and ``validate`` start this process first thing.  While the command
imports the physics and compiles nothing (the kernels come from the cache) and runs the loop,
the output process imports Rerun and matplotlib, takes the recorded samples chunk by chunk as
they come, and draws the figures once the run's signals are written; the command ends when
both are done.  On two cores the user waits for the loop and its imports, not for the outputs.

Messages go to the child's standard input as pickles: ``("open", recorder arguments)``,
``("begin", root, scenario, graph, plant, network)``, ``("rows", root, samples)``,
``("flush", root)``, ``("end", root, metrics)``, ``("figures", folder, result)``,
``("comparison", folder, a, b)``, ``("close",)``.  The child answers once, at the end, with a
pickle on its standard output: the files it wrote, or the error that stopped it.  It is a
:class:`arms.processes.Child` (own process group, ended with the command on failure or
interruption) and it ends by itself if the command dies (end of its input).

The samples sent are those the recording keeps (every ``recording.every``-th); the selection is
:class:`arms.description.RecordingFeed`, shared with the in-process :class:`arms.recording.RunRecorder`.
"""

from __future__ import annotations

import collections
import os
import pickle
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from .description import RecordingFeed, RunInfo, describe_run
from .processes import Child

__all__ = ["OutputProcess", "OutputError"]


def _trace(who: str, what: str) -> None:
    """With ``ARMS_OUTPUTS_TRACE=FILE``, append a timestamped event (how a command's time is spent
    between its two processes; benchmarks/bench.py reads it)."""
    path = os.environ.get("ARMS_OUTPUTS_TRACE")
    if path:
        with open(path, "a") as fh:
            fh.write(f"{time.time():.4f} {who} {what}\n")


class OutputError(RuntimeError):
    """The output process failed (its reason in one line); the run's own files are written."""


class _RemoteRecorder:
    """The recorder interface of :class:`arms.recording.RunRecorder`, forwarded to the output process."""

    def __init__(self, proc: OutputProcess, path, every: int, offsets: dict | None, detail: int):
        self.proc = proc
        self.path = Path(path) if path is not None else None
        self.feed = RecordingFeed(every)
        self.offsets, self.detail = offsets or {}, detail

    def begin_run(self, root: str, scn, graph, plant_kind: str, network: dict | None = None) -> None:
        desc = describe_run(scn, graph, plant_kind, network, offset=self.offsets.get(root, 0.0), detail=self.detail)
        self.feed.begin(root, desc["ctrl"], desc["links"] is not None, desc["detail"])
        self.proc.send("begin", root, desc)

    def log_chunk(self, root: str, c: dict) -> None:
        part = self.feed.select(root, c)
        if part is not None:
            self.proc.send("rows", root, part)

    def flush(self, root: str) -> None:
        self.proc.send("flush", root)

    def end_run(self, root: str, metrics: dict) -> None:
        self.proc.send("end", root, metrics)

    def close(self) -> None:
        """The recording is complete when the output process closes (:meth:`OutputProcess.close`)."""


class OutputProcess:
    """The output process of one command (see the module's docstring).

    Messages are written by a thread of this process from a queue: the loop's thread never waits
    for the child, unless the child falls ``MAX_QUEUED`` bytes behind (then it waits for room).

    ``OutputProcess.start()`` as early as possible; then :meth:`recorder` for the recording,
    :meth:`figures` and :meth:`comparison` for the figures, and :meth:`close` (or ``with``) to wait
    for it: it returns the files written and raises :class:`OutputError` if the process failed.
    """

    MAX_QUEUED = 512 * 2**20

    def __init__(self):
        self.child = Child([sys.executable, "-m", "arms.outputs"], pipes=True)
        self._failed = False
        self._result: dict | None = None
        self._queue: collections.deque = collections.deque()
        self._queued = 0
        self._cv = threading.Condition()
        self._thread = threading.Thread(target=self._writer, name="arms-outputs", daemon=True)
        self._thread.start()

    @classmethod
    def start(cls) -> OutputProcess:
        return cls()

    def send(self, *msg: Any) -> None:
        """Queue a message; a thread writes it to the child, so the caller never waits for it."""
        if self._failed:
            return
        _trace("main", f"send {msg[0]}")
        data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
        with self._cv:
            while self._queued > self.MAX_QUEUED and not self._failed:  # the child is far behind: wait
                self._cv.wait(0.1)
            self._queue.append(data)
            self._queued += len(data)
            self._cv.notify_all()

    def _writer(self) -> None:
        pipe = self.child.proc.stdin
        while True:
            with self._cv:
                while not self._queue:
                    self._cv.wait()
                data = self._queue.popleft()
            if data is None:
                break
            try:
                pipe.write(data)
                pipe.flush()
            except (BrokenPipeError, OSError, ValueError):  # it died: close() says why
                self._failed = True
            with self._cv:
                self._queued -= len(data)
                self._cv.notify_all()
        try:
            pipe.close()
        except OSError:
            pass

    def recorder(self, path, roots, n_agents: int, **kw) -> _RemoteRecorder:
        """A recorder writing ``path`` (and/or streaming to ``connect``) from the output process."""
        self.send("open", path, roots, n_agents, kw)
        return _RemoteRecorder(self, path, kw.get("every", 10), kw.get("offsets"), kw.get("detail", 24))

    def prepare_figures(self, scn, plant: str) -> None:
        """Lay out and draw once the figures of the run of ``scn`` on ``plant`` about to start."""
        self.send("prepare", RunInfo.of(scn, plant))

    def figures(self, folder, result) -> None:
        """Draw the figures of ``result`` into ``folder`` (from its stored signals)."""
        self.send("figures", str(folder), _light(result))

    def comparison(self, folder, a, b, difference=None) -> None:
        self.send("comparison", str(folder), _light(a), _light(b), difference)

    def close(self, timeout: float = 600.0) -> dict:
        """Wait for the output process to finish; returns ``{"paths": {name: Path}}``."""
        if self._result is not None:
            return self._result
        self.send("close")
        with self._cv:
            self._queue.append(None)  # the writer ends and closes the pipe
            self._cv.notify_all()
        self._thread.join(timeout)
        proc = self.child.proc
        proc.stdin = None  # closed by the writer; communicate() then only reads the answer
        raw = b""
        try:
            raw, _ = proc.communicate(timeout=timeout)
        except (subprocess.TimeoutExpired, OSError, ValueError):
            pass
        finally:
            reason = self.child.reason() if proc.returncode else ""
            self.child.stop()
        try:
            reply = pickle.loads(raw) if raw else None
        except Exception:  # noqa: BLE001 - a truncated reply: the process died while answering
            reply = None
        if not isinstance(reply, dict) or reply.get("error"):
            why = reply.get("error") if isinstance(reply, dict) else (reason or f"exit status {proc.returncode}")
            raise OutputError(f"the output process failed (recording and figures): {why}")
        self._result = reply
        return reply

    def __enter__(self) -> OutputProcess:
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is None:
            self.close()
        else:
            self.abort()

    def abort(self) -> None:
        """End the output process now (on failure or interruption)."""
        self._failed = True
        with self._cv:
            self._queue.clear()
            self._queue.append(None)
            self._cv.notify_all()
        self.child.stop()


class _Light:
    """What the figures need of a run result: its :class:`RunInfo`, metrics and stored signals."""

    def __init__(self, res):
        self.info, self.plant = RunInfo.of(res.scenario, res.plant), res.plant
        self.envelopes = res.envelopes.compact()
        self.signals = {"time": res.signals["time"][:0]}
        self.metrics = {
            k: res.metrics.get(k)
            for k in ("settle_window", "max_abs_tracking_error_settled", "worst_agent", "status", "simulated_time")
        }

    @property
    def time(self):
        return self.signals["time"]


def _light(res) -> _Light:
    return _Light(res)


# -- the child ----------------------------------------------------------------------------------
def _serve(inp, out) -> None:
    import matplotlib  # noqa: F401  (imported while the command starts its loop)

    from .figures import RunFigures, comparison_figures, run_figures

    _trace("child", "ready")
    rec = None
    prepared: dict = {}
    paths: dict[str, str] = {}
    error = None
    try:
        while True:
            try:
                msg = pickle.load(inp)
            except EOFError:  # the command ended (or died) without "close": finish what is there
                break
            op = msg[0]
            _trace("child", op)
            if op == "open":  # Rerun is imported now, after the figures are laid out: while the command's loop runs
                from .recording import RunRecorder

                _, path, roots, n_agents, kw = msg
                rec = RunRecorder(path, roots, n_agents, **kw)
                if path is not None:
                    paths["recording"] = str(path)
            elif op == "begin":
                rec.begin_described(msg[1], msg[2])
            elif op == "rows":
                rec.log_rows(msg[1], msg[2])
            elif op == "flush":
                rec.flush(msg[1])
            elif op == "end":
                rec.end_run(msg[1], msg[2])
            elif op == "prepare":  # laid out now, while the loop runs (not drawn: see RunFigures)
                info = msg[1]
                prepared[info.key] = RunFigures(info)
            elif op == "figures":
                folder, res = Path(msg[1]), msg[2]
                figs = prepared.pop(res.info.key, None)
                if figs is None:
                    written = run_figures(res, folder)
                else:
                    written = figs.save(folder, parallel=True) if figs.fill(res.envelopes, res.metrics) else []
                for p in written:
                    paths[f"{folder.name}/{p.stem}"] = str(p)
            elif op == "comparison":
                for p in comparison_figures(msg[2], msg[3], Path(msg[1]), difference=msg[4]):
                    paths[p.stem] = str(p)
            elif op == "close":
                break
    except Exception as exc:  # noqa: BLE001 - reported to the command, which exits non-zero
        error = f"{type(exc).__name__}: {exc}".splitlines()[0]
    finally:
        if rec is not None:
            try:
                rec.close()
            except Exception as exc:  # noqa: BLE001
                error = error or f"closing the recording: {type(exc).__name__}: {exc}".splitlines()[0]
    _trace("child", "done")
    pickle.dump({"paths": paths, "error": error}, out)
    out.flush()


def _child_main() -> None:
    # the reply goes to the original stdout; anything a library prints goes to the log (stderr)
    reply = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    _serve(sys.stdin.buffer, reply)
    reply.close()
    sys.stderr.flush()
    # the recording is closed and the figures written: skip the interpreter's teardown (Rerun's
    # and matplotlib's take a few tenths of a second the command would wait for)
    os._exit(0)


if __name__ == "__main__":  # pragma: no cover - run as the child of OutputProcess
    _child_main()

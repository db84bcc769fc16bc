"""Running a campaign's cases: in this process, on a local Dask cluster, or on a running one.

- ``serial``: one case after another in this process (debugging, and the reference the tests
  hold the parallel engines to).
- ``local`` (the default): a Dask ``LocalCluster`` of ``jobs`` worker processes, one thread each
  (MuJoCo's and numba's state is per process), every port bound to 127.0.0.1, its connections TLS
  with certificates made for the run (another user's client cannot submit to it), started and ended
  by the command; each worker dies with the command even if the command is killed (SIGKILL)
  (``PR_SET_PDEATHSIG``).
- ``--scheduler ADDRESS``: the cases go to a cluster that is already running (``dask scheduler`` /
  ``dask worker``, or dask-jobqueue on a batch system, docs/campaigns.md).

Workers import the project once and reuse it for every case; a case travels with its resolved
scenario, its graph and the files its scenario names, by value (:mod:`arms.campaigns.cases`).  A
case that raises, or whose worker dies under it, is a failed row with its message; it is never
retried silently (``allowed-failures = 0`` on the local scheduler; on a running one the command
sets it to 0, and the worker saturation to 1, for its campaign and puts the scheduler's values
back at the end).  A running cluster's workers must run one thread each.

No case waits on a worker behind the running one, since it would fail with it if that worker died
(Dask counts every case handed to a worker as processing there).  Dask queues tasks on the scheduler,
handing one to each worker as it frees (worker saturation 1), only for a group of more than twice
the cluster's threads; a smaller group it hands to the workers at once, several per worker, and a
scheduler that does not queue (saturation inf) sends each graph's tasks of one group to one worker.
So (:meth:`DaskEngine.run`), with the running workers' threads read at every submission:

- a campaign of more cases than twice the threads, on a scheduler that queues, keeps
  ``QUEUE_DEPTH`` cases per thread in the cluster, every top-up one graph (the first one makes the
  group large from its first case); every case's key is in the group ``case`` (:func:`task_key`);
- a smaller one, or one on a scheduler that does not queue, keeps one case per thread, one graph
  per case, and sends the next when one ends.

Either way a campaign of 10⁵ cases never holds 10⁵ payloads at once.
"""

from __future__ import annotations

import ctypes
import itertools
import os
import signal
import socket
import sys
import time
from collections.abc import Callable

from arms.core.errors import ScenarioError
from arms.core.registry import RegistryError
from arms.core.section import FieldError
from controllers.graph import GraphError

from ..api import validation_rows
from ..simulate import simulate
from .cases import Case
from .table import METRIC_COLUMNS, NETWORK_COLUMNS

__all__ = ["run_case", "run_cases", "task_key", "Engine", "SerialEngine", "DaskEngine", "make_engine"]


def run_case(case: Case) -> dict:
    """One case (in a worker); never raises for a case's own failure: that is a row."""
    t0 = time.perf_counter()
    row = failed_row(case, "") | {
        "controller": case.raw.get("controller", {}).get("kind", ""),
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }

    try:
        scn = case.scenario()
        g = scn.graph()
        row["n_agents"] = g.n_agents
        row["lemma2_min_real_part"] = g.lemma2_min_real_part()
        res = simulate(scn, case.plant, progress=False)
        for k in METRIC_COLUMNS:
            row[k] = res.metrics.get(k, float("nan"))
        for k in NETWORK_COLUMNS:
            v = res.metrics["network"].get(k.partition(".")[2])
            row[k] = float("nan") if v is None else v
        row["success"] = res.success  # the run completed (did not diverge)
        row["criteria_met"] = all(ok for *_, ok in validation_rows(scn, res))  # and met [validate], as arms validate
        row["message"] = res.message
    except (ScenarioError, RegistryError, GraphError, FieldError) as exc:  # a case the scenario's rules refuse
        # (a numerical failure is the run's own result, not an exception; anything else is a bug: it raises)
        row["message"] = f"{type(exc).__name__}: {exc}".splitlines()[0]
    row["case_wall_s"] = time.perf_counter() - t0
    return row


def failed_row(case: Case, message: str) -> dict:
    return {
        "key": case.key,
        "seed": case.seed,
        "topology": case.topology,
        "plant": case.plant,
        "grid": case.grid,
        "success": False,
        "message": message,
    }


class Engine:
    """``run(cases, on_row)``: every case once; ``on_row(row)`` as each finishes."""

    name = "engine"
    workers = 1

    def run(self, cases: list[Case], on_row: Callable[[dict], None]) -> None:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class SerialEngine(Engine):
    name = "serial"

    def run(self, cases, on_row) -> None:
        for case in cases:
            on_row(run_case(case))


def _die_with_parent() -> None:
    """In a worker process: get SIGKILL when the process that started it dies (Linux)."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the cluster still ends on a normal exit or signal
        pass


def _warm() -> int:
    """In a worker: import the project and load its compiled loop once, before any case."""

    return os.getpid()


def _hide_main() -> dict:
    """Hide the calling script from the worker processes the local cluster starts, until
    :func:`_restore_main`.

    Dask starts them with multiprocessing's ``spawn``, which imports the parent's ``__main__`` script
    in each child (as ``__mp_main__``): a script that runs a campaign at its top level, without an
    ``if __name__ == "__main__":`` guard, would start a campaign in every worker, and Dask would fail
    with "Nanny failed to start".  The workers need nothing of the script (a case travels by value;
    a plug-in's module is imported by name, :attr:`Case.plugins`), so while the engine lives the main
    module has no ``__file__`` and no ``__spec__``, as in an interactive session, whose workers start
    the same way.  Returns what was hidden."""
    main = sys.modules.get("__main__")
    saved = {}
    if main is None:
        return saved
    for name in ("__file__", "__spec__"):
        if name in vars(main):
            saved[name] = vars(main)[name]
    if saved.get("__spec__") is not None or "__file__" in saved:
        main.__spec__ = None
        if "__file__" in saved:
            del main.__file__
    return saved


def _restore_main(saved: dict) -> None:
    main = sys.modules.get("__main__")
    if main is not None:
        for name, value in saved.items():
            setattr(main, name, value)


def task_key(case: Case) -> tuple[str, str]:
    """The Dask key of a case's task.  A tuple: Dask groups tasks by a key's first part, so every case
    is in the group ``case`` (a string key such as ``case-abcdefabcdefabcd`` would be a group of its
    own: Dask's key parser keeps a hex word made of letters only)."""
    return ("case", case.key)


def _running_threads(dask_scheduler=None) -> int:
    """On the scheduler: the threads of its running workers."""
    return sum(ws.nthreads for ws in dask_scheduler.running)


def _scheduler_settings(values: dict, dask_scheduler=None) -> dict:
    """On the scheduler: set ``allowed_failures`` (how often a task may be on a worker that dies before
    it is failed) and ``WORKER_SATURATION`` (tasks per thread sent to a worker); the old values.  A
    scheduler that does not queue (saturation inf) is left so."""
    old = {}
    for name, value in values.items():
        now = getattr(dask_scheduler, name)
        if name == "WORKER_SATURATION" and now == float("inf"):
            continue
        old[name] = now
        setattr(dask_scheduler, name, value)
    return old


class DaskEngine(Engine):
    """A Dask cluster: local (started and ended here) or at ``scheduler`` (already running)."""

    def __init__(self, jobs: int = 2, scheduler: str | None = None):
        import dask
        from distributed import Client, LocalCluster, WorkerPlugin
        from distributed.security import Security

        class DieWithParent(WorkerPlugin):
            name = "arms-die-with-parent"

            def setup(self, worker):
                _die_with_parent()

        self.cluster = None
        self._main = None
        t0 = time.perf_counter()
        if scheduler is None:
            self.name = "local"
            self._main = _hide_main()  # the workers do not run the calling script again (no __main__ guard needed)
            config = {
                "distributed.scheduler.allowed-failures": 0,  # a case that kills its worker is not retried
                "distributed.scheduler.worker-saturation": 1.0,  # one case per worker at a time, none queued on it
                "distributed.worker.daemon": False,
                "distributed.admin.tick.limit": "60s",
            }
            try:
                with dask.config.set(config):
                    self.cluster = LocalCluster(
                        n_workers=jobs,
                        threads_per_worker=1,
                        processes=True,
                        host="127.0.0.1",
                        # TLS with temporary certificates made now (Security.temporary): a client of
                        # another user of the machine, without them, cannot submit work to this cluster
                        security=True,
                        dashboard_address="127.0.0.1:0",  # its HTTP endpoints on a free local port
                        worker_dashboard_address=None,
                        silence_logs=50,
                    )
            except BaseException:
                _restore_main(self._main)
                raise
            self.client = Client(self.cluster)
            self.client.register_plugin(DieWithParent())
        else:
            self.name = "scheduler"
            # Dask's own security configuration (distributed.comm.tls.*, require-encryption; docs/campaigns.md)
            self.client = Client(scheduler, timeout=20, security=Security())
            workers = self.client.scheduler_info(n_workers=-1).get("workers", {})
            threaded = {addr: w.get("nthreads") for addr, w in workers.items() if w.get("nthreads") != 1}
            if threaded:
                self.client.close()
                addr, n = next(iter(threaded.items()))
                raise ScenarioError(
                    f"--scheduler {scheduler}: worker {addr} runs {n} threads; the cases need one thread per "
                    "worker process (dask worker --nthreads 1 --nworkers K)"
                )
            # no retry of a case whose worker died, and no case queued on a worker behind the running one
            # (it would fail with it): the local cluster's settings, for this campaign
            self._restore = self.client.run_on_scheduler(
                _scheduler_settings, {"allowed_failures": 0, "WORKER_SATURATION": 1.0}
            )
        # whether the scheduler queues tasks (a finite worker saturation; one it was started without is left so)
        self.queues = self.cluster is not None or "WORKER_SATURATION" in self._restore
        self.workers = self.slots()  # one thread per worker
        self.client.run(_warm)
        self.start_s = time.perf_counter() - t0

    QUEUE_DEPTH = 4

    def slots(self) -> int:
        """The threads of the scheduler's running workers (paused, closing and retiring ones left out;
        at least one, which waits for a worker if none is left), asked of the scheduler now."""
        return max(1, self.client.run_on_scheduler(_running_threads))

    def run(self, cases, on_row) -> None:
        """Run ``cases`` (a sequence), handing each row to ``on_row`` as it ends; never more than one case
        on a worker at a time (see the module's docstring)."""

        from distributed import as_completed

        if any("__main__" in (c.plugins or ()) for c in cases):
            raise ScenarioError(
                "a plug-in of this campaign is registered in __main__ (this script or notebook): the workers "
                "cannot import it; register it in a module of its own, or run with serial=True (--serial)"
            )
        pending = iter(cases)
        futures = {}
        ac = as_completed()
        # queued on the scheduler: a group of more than twice the threads, from its first batch on
        queued = self.queues and len(cases) > 2 * self.slots() + 1

        def fill() -> None:
            slots = self.slots()  # read at every fill: workers join and leave
            depth = self.QUEUE_DEPTH * slots + 2 if queued else slots
            batch = list(itertools.islice(pending, max(0, depth - len(futures))))
            if queued:  # topped up to more than twice the threads, in one graph: Dask queues the whole group
                new = self.client.map(run_case, batch, key=[task_key(c) for c in batch], pure=False, retries=0)
            else:  # one graph per case: Dask groups a graph's tasks onto one worker when it does not queue
                new = [self.client.submit(run_case, c, key=task_key(c), pure=False, retries=0) for c in batch]
            for fut, case in zip(new, batch, strict=True):
                futures[fut] = case
                ac.add(fut)

        fill()
        try:
            for fut in ac:
                case = futures.pop(fut)
                error = None
                try:  # the next case first (unqueued, its worker is idle until it arrives), but the row kept
                    fill()
                except Exception as exc:  # noqa: BLE001 - the cluster is gone: this row is still written
                    error = exc
                row = self._row(fut, case)
                fut.release()
                on_row(row)
                if error is not None:
                    raise error
        finally:
            for fut in list(futures):
                fut.cancel()

    @staticmethod
    def _row(fut, case: Case) -> dict:
        """The row of a finished future: the case's own, or a failed one saying why there is none."""
        if fut.status == "finished":
            return fut.result()
        if fut.status != "error":  # cancelled or lost by the cluster, not by the case
            return failed_row(case, f"case lost: the cluster dropped it ({fut.status})")
        exc = fut.exception()
        if type(exc).__name__ == "KilledWorker":
            return failed_row(case, "worker failed: its process died while running this case (not retried)")
        # run_case makes a row of every failure of the case itself: this is the case's code
        return failed_row(case, f"case raised: {type(exc).__name__}: {exc}".splitlines()[0])

    def close(self) -> None:
        if self.cluster is None and getattr(self, "_restore", None):
            try:  # the running scheduler's own settings back
                self.client.run_on_scheduler(_scheduler_settings, self._restore)
            except Exception:  # noqa: BLE001 - the cluster may be gone
                pass
            self._restore = None
        try:
            self.client.close(timeout=10)
        except Exception:  # noqa: BLE001 - closing on an interrupt: the cluster close below still runs
            pass
        if self.cluster is not None:
            try:
                self.cluster.close(timeout=10)
            except Exception:  # noqa: BLE001
                pass
            self.cluster = None
        if self._main is not None:
            _restore_main(self._main)
            self._main = None

    def worker_pids(self) -> list[int]:
        return list(self.client.run(os.getpid).values())


def make_engine(jobs: int, scheduler: str | None, serial: bool) -> Engine:
    if serial:
        return SerialEngine()
    return DaskEngine(jobs=jobs, scheduler=scheduler)


def run_cases(
    cases: list[Case],
    on_row: Callable[[dict], None],
    engine: Engine | None = None,
    *,
    jobs: int = 2,
    scheduler: str | None = None,
    serial: bool = False,
) -> tuple[float, float]:
    """Run ``cases`` on ``engine`` (or on one made from ``jobs``, ``scheduler``, ``serial``, and closed
    here, even on an interruption); returns (seconds to start the engine, seconds the cases ran).
    """
    if not cases:
        return 0.0, 0.0
    own = engine is None
    try:
        t0 = time.perf_counter()
        engine = engine or make_engine(jobs, scheduler, serial)
        t1 = time.perf_counter()
        engine.run(cases, on_row)
        return t1 - t0, time.perf_counter() - t1
    finally:
        if own and engine is not None:
            engine.close()

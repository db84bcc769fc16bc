"""A run: prepare it, loop over a backend chunk by chunk, write the chunks, return the result.

- :func:`prepare` builds everything a run needs from a scenario: the plant, the controller
  (packed by its registered kind), the network model, the actuator, the leader's signal, the
  chunk buffers.
- A backend runs a chunk of samples: :class:`CompiledBackend` (:func:`arms.loop.run_chunk`, the
  plant inside compiled code) when the plant has a compiled form, else :class:`StepwiseBackend`
  (compiled samples, the plant's Python ``step`` between them; e.g. a plug-in plant written in
  Python, or any plant under ``NUMBA_DISABLE_JIT=1``).  Each returns ``(done, code, warn)``: how
  many samples it did, the controller's or the actuator's failure code of the last one (0: none)
  and the plant's warnings; the loop decodes them into one :class:`Failure` (or None).
- Each chunk goes to the sinks: the running metrics (every sample), the stored signals
  (:mod:`arms.storage`, every ``simulation.store_every``-th sample, in memory or streamed to the
  run's folder), the recorder, and any sink the caller adds (``compare`` diffs its two plants at
  full rate this way).

Nothing is allocated for the whole run: the leader's signal is computed chunk by chunk, the
metrics and the figures' envelopes are of fixed size, and the stored signals grow only with what
is stored (on disk, with ``store_dir``): a run's memory does not depend on its length.

Only numerical failures (a value beyond its bound or NaN, an engine warning, a numerical method
that fails) end a run as "diverged"; a programming error raises.
"""

from __future__ import annotations

import math
import queue
import signal
import sys
import threading
import time
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from arms.core.abi import decode_failure
from arms.core.contracts import ControllerSetup
from arms.core.errors import ScenarioError
from arms.core.jit import JIT_DISABLED, compiled
from controllers.hysteresis import NumericalError

from .attacks import build_attack
from .attacks.detector import Detector
from .loop import (
    BOUNDS,
    CTRL0,
    FLAGS,
    INV_EULER,
    INV_EXACT,
    INV_NONE,
    LOOP_SIGNALS,
    Actuator,
    Chunk,
    Controller,
    Network,
    Work,
    initialise,
    run_chunk,
    sample_row,
)
from .metrics import LoopEnvelopes, MetricsAccumulator, compute_metrics
from .network.floor import LagFloor
from .progress import CompileNotice, progress_bar
from .scenario import Scenario
from .storage import DiskStore, MemoryStore, save_npz

__all__ = ["RunResult", "Failure", "Interruption", "RunInterrupted", "simulate", "prepare", "make_plant"]

INVERSE_MODES = {"exact": INV_EXACT, "euler": INV_EULER, "none": INV_NONE}


@dataclass(frozen=True)
class Failure:
    """Why a run stopped: at ``time`` [s], ``signal`` of ``agent`` (1-based; None for the plant
    as a whole) had ``value``, for ``reason``."""

    time: float
    signal: str
    agent: int | None
    value: float
    reason: str

    @property
    def message(self) -> str:
        who = f"agent {self.agent}" if self.agent else "plant"
        return f"diverged at t = {self.time:.4f} s: {who}, signal {self.signal} = {self.value:.6g} ({self.reason})"

    def as_dict(self) -> dict:
        return {
            "time": self.time,
            "signal": self.signal,
            "agent": self.agent,
            "value": self.value,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class Interruption:
    """A run stopped from outside (Ctrl-C, SIGTERM) at ``time`` [s] of ``planned`` [s]."""

    time: float
    planned: float
    cause: str = "KeyboardInterrupt"

    @property
    def message(self) -> str:
        return f"interrupted at t = {self.time:.4f} s of {self.planned:g} s ({self.cause})"

    def as_dict(self) -> dict:
        return {"time": self.time, "planned": self.planned, "cause": self.cause}


@dataclass
class RunResult:
    """One run: signals by name (time first, then agents), metrics, success and message.

    ``signals["y"][k, i]`` is agent i+1's output at ``time[k]``; see docs/cli.md for every name.
    ``status`` is ``"completed"``, ``"diverged"`` (``failure`` says where) or ``"interrupted"``
    (``interruption`` says when); the metrics of a run that stopped early are over what ran.
    ``paths`` holds the files written for the run (by :func:`arms.run`), by kind.
    """

    scenario: Scenario
    plant: str
    signals: dict[str, np.ndarray] = field(repr=False)
    metrics: dict = field(repr=False)
    failure: Failure | None = None
    paths: dict[str, Any] = field(default_factory=dict, repr=False)
    envelopes: Any = field(default=None, repr=False)  # arms.envelopes.Envelopes: what the figures draw
    interruption: Interruption | None = None

    @property
    def status(self) -> str:
        """``"completed"``, ``"diverged"`` or ``"interrupted"``."""
        return "interrupted" if self.interruption is not None else "diverged" if self.failure else "completed"

    @property
    def success(self) -> bool:
        """The run reached its planned end without diverging."""
        return self.status == "completed"

    @property
    def message(self) -> str:
        if self.interruption is not None:
            return self.interruption.message
        return "ok" if self.failure is None else self.failure.message

    @property
    def metrics_per_agent(self) -> dict[str, np.ndarray]:
        """Each per-agent metric (``metrics.json``'s ``metrics_per_agent``) as an (N,) array."""
        return {k: np.asarray(v, float) for k, v in self.metrics["metrics_per_agent"].items()}

    def __repr__(self) -> str:
        m = self.metrics
        rms = m.get("rms_tracking_error_settled", float("nan"))
        unit = self.scenario.plant_model.output_unit
        return (
            f"RunResult({self.scenario.label!r} on {self.plant}, {self.status}, {m.get('steps', 0)} steps, "
            f"{m.get('n_agents', '?')} agents, settled RMS {rms:.4g}{' ' + unit if unit else ''}"
            f"{'' if self.status == 'completed' else ': ' + self.message})"
        )

    @property
    def time(self) -> np.ndarray:
        return self.signals["time"]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]

    def save_signals(self, path) -> None:
        """Write ``signals.npz`` byte for byte reproducibly (fixed zip timestamps); a run streamed to
        that file (``simulate(..., store_dir=...)``) has written it already."""
        written = self.paths.get("signals")
        if written is not None and Path(written).resolve() == Path(path).resolve():
            return
        save_npz(path, self.signals)


def make_plant(scn: Scenario, kind: str | None = None):
    """The plant of ``kind`` (default ``plant.default``) for this scenario."""
    kind = scn.check_plant(kind)
    return scn.plant_model.make(kind, scn, scn.graph().n_agents)


# ---------------------------------------------------------------------------------------------
@dataclass
class Prepared:
    """Everything a run needs, built from a scenario (see :func:`prepare`)."""

    scn: Scenario
    kind: str
    plant: Any
    built: Any  # arms.core.contracts.BuiltController
    network: Any  # arms.network.BuiltNetwork
    ctrl: Controller
    net: Network
    act: Actuator
    work: Work
    n_samples: int
    chunk_rows: int
    noise_std: float
    noise_rng: np.random.Generator
    attack_refill: Any = None  # draws a chunk's attack noise before it runs (arms.attacks.build_attack)

    @property
    def n_agents(self) -> int:
        return self.work.meas.shape[0]


CHUNK_BYTES = 1 << 20  # the chunk buffers a sample loop writes into, per buffer (see chunk_rows)
MIN_CHUNK_ROWS = 100


def chunk_rows(n_agents: int, order: int, n_samples: int, chunk_steps: int = 2000) -> int:
    """Samples per chunk: at most ``chunk_steps``, and as many as fit in :data:`CHUNK_BYTES` of chunk
    buffers (about 8·N·(2n + 12) bytes a sample), but at least :data:`MIN_CHUNK_ROWS`.

    A chunk that stays in the processor's cache leaves the physics engine's and the controller's
    data there too (measured at N = 100: 2000 rows, a 26 MB chunk, cost ~6 % more per sample than
    100–500); a chunk of fewer rows than 100 pays its fixed costs (the hand-over to the sinks) too
    often.  The chunking never changes a result: random draws follow the sample index, not the chunk.
    """
    per_row = 8 * max(n_agents, 1) * (2 * order + 12)
    return max(1, min(int(chunk_steps), int(n_samples), max(MIN_CHUNK_ROWS, CHUNK_BYTES // per_row)))


def prepare(scn: Scenario, plant_kind: str | None = None, chunk_steps: int = 2000) -> Prepared:
    """Build the plant, controller, network and actuator of a run of ``scn`` on ``plant_kind``."""
    kind = scn.check_plant(plant_kind)
    graph = scn.graph()
    N, n = graph.n_agents, scn.order
    sim = scn.simulation
    dt, T = sim.dt, sim.duration
    K = int(round(T / dt))

    plant = scn.plant_model.make(kind, scn, N)
    rng = np.random.default_rng(sim.seed)
    x0 = rng.normal(0.0, scn.initial.x_std, size=(N, n))  # x_i(0) ~ N(0, x_std²) (Sect. 4)
    plant.reset(x0, 0.0)
    y_init = plant.output()

    ckind = scn.controller_kind
    rows = chunk_rows(N, n, K, chunk_steps)
    msize = ckind.message_size(n)
    network = scn.build_network(graph, msize, chunk_rows=rows)
    setup = ControllerSetup(
        n_agents=N,
        order=n,
        dt=dt,
        nbr_count=network.nbr_count,
        n_slots=network.nbr_index.shape[1],
        bounds=scn.bounds,
        initial=scn.initial,
        rng=rng,
        y_initial=y_init,
        graph=graph,
    )
    built = ckind.build(scn.controller, setup)
    if built.message_size != msize:
        raise RuntimeError(
            f"controller {ckind.name!r} declared messages of {msize} values but built {built.message_size}"
        )
    bcast, stp = ckind.entries()
    ctrl = Controller(compiled(bcast), compiled(stp), built.P, built.IP, built.S)
    net = Network(compiled(network.deliver), network.NP, network.INP, network.NS)

    hc = scn.hysteresis.table(N)
    hp = scn.plant_hysteresis(kind).table(N)
    act = Actuator(INVERSE_MODES[scn.controller.inverse], hc, hp, *(np.zeros(N) for _ in range(5)))
    Ks, m = network.nbr_index.shape[1], built.message_size
    att, attack_refill = build_attack(
        scn, np.asarray(network.nbr_index), np.asarray(network.weights), m, ckind.message_derivatives(n), rows
    )
    work = Work(
        np.zeros((N, n)),
        np.zeros((N, m)),
        np.zeros((N, Ks, m)),
        np.zeros((N, Ks)),
        np.array(network.weights, float),
        np.array(network.pinning, float),
        np.zeros((N, 3)),
        np.zeros(2),
        np.zeros(N),
        np.zeros(len(FLAGS), np.int64),
        np.array([getattr(scn.bounds, name) for name in BOUNDS._fields]),
        att,
    )
    # the first messages (t0) reach every receiver; the controller initialises on them (ᾱ(0) = α(0))
    plant.state(work.meas)
    y0, y0dot = scn.leader_signal(np.zeros(1))
    initialise(ctrl, work, np.ascontiguousarray(network.nbr_index, np.int64), y0[0], y0dot[0], built.width)
    noise_std = scn.reality.sensor_noise_std if kind == "mujoco" else 0.0
    return Prepared(
        scn,
        kind,
        plant,
        built,
        network,
        ctrl,
        net,
        act,
        work,
        K,
        rows,
        noise_std,
        np.random.default_rng([sim.seed, 1]),
        attack_refill,
    )


# ---------------------------------------------------------------------------------------------
class Chunks:
    """The chunk buffers of a run (one :class:`arms.loop.Chunk`, reused)."""

    def __init__(self, prep: Prepared):
        C, N, n = prep.chunk_rows, prep.n_agents, prep.scn.order
        R, S = prep.built.width, max(1, prep.network.stats_size)
        self.ch = Chunk(
            np.zeros(C),
            np.zeros((C, N)),
            np.zeros(C),
            np.zeros(C),
            np.zeros((C, N, n)),
            np.zeros((C, N)),
            np.zeros((C, N)),
            np.zeros((C, N)),
            np.zeros((C, N)),
            np.zeros((C, N)),
            np.zeros((C, N, R)),
            np.zeros((C, S)),
            np.zeros((C, N, prep.built.message_size)),
        )
        self.signals = prep.built.signals
        self.stats = prep.network.stats
        # the broadcast messages are a signal where an attack or the detector needs them
        self.messages = prep.scn.attack.active or prep.scn.detector.enabled

    def view(self, rows: int) -> dict[str, np.ndarray]:
        """The first ``rows`` rows as named signals (views)."""
        ch = self.ch
        out = {
            "time": ch.time[:rows],
            "y": ch.y[:rows],
            "y0": ch.y0[:rows],
            "y0dot": ch.y0dot[:rows],
            "x": ch.x[:rows],
            "u_d": ch.u_d[:rows],
            "v": ch.v[:rows],
            "u": ch.u[:rows],
            "theta": ch.theta[:rows],
            "applied": ch.applied[:rows],
        }
        if self.messages:
            out["msg"] = ch.msg[:rows]
        col = 0
        for name, shape in self.stats.items():  # the network model's statistics, "net_" + their names
            width = math.prod(shape)
            out[f"net_{name}"] = ch.net[:rows, col : col + width].reshape((rows, *shape))
            col += width
        col = 0
        for name, width in self.signals.items():
            block = ch.rec[:rows, :, col : col + width]
            out[name] = block[:, :, 0] if width == 1 else block
            col += width
        return out


class CompiledBackend:
    """Chunks of samples in :func:`arms.loop.run_chunk`, the plant's compiled form inside."""

    name = "compiled"

    def __init__(self, prep: Prepared, chunks: Chunks):
        self.prep, self.chunks = prep, chunks
        self.plant = prep.plant.compiled()
        self._call = None

    def run(self, k0: int, rows: int, noise: np.ndarray) -> tuple[int, int, int]:
        p = self.prep
        dt = p.scn.simulation.dt
        args = (p.ctrl, p.net, p.act, self.plant, p.work, self.chunks.ch, k0, rows, dt, noise, p.noise_std > 0)
        if self._call is None:  # the first chunk through numba's dispatcher, which types every argument
            done, code, warn = run_chunk(*args)
            self._call = _compiled_for(run_chunk, args)
        else:  # the next ones straight into the compiled function those types chose (~20 µs, not ~200)
            done, code, warn = self._call(*args)
        advanced = done - 1 if (code or warn) else done  # the failing sample's step is not taken
        p.plant.t = (k0 + advanced) * dt  # the plant's Python clock follows the compiled steps
        return done, code, warn


def _compiled_for(dispatcher, args):
    """The compiled entry of ``dispatcher`` for the types of ``args`` (after a call with them).

    Every chunk of a run passes arguments of the same types (the same named tuples of arrays, new
    integers and floats), so the dispatcher's typing of ~60 arrays, done once, holds for all.
    """
    sig = tuple(dispatcher.typeof_pyval(a) for a in args)
    cres = dispatcher.overloads.get(sig)
    return dispatcher if cres is None else cres.entry_point


class CompiledCalls:
    """Compiled laws called from Python one sample at a time (a deployment's processes): each law's
    first call, or :meth:`prepare`, goes through numba's dispatcher, which types its arguments; the
    next ones go straight into the compiled function those types chose (:func:`_compiled_for`)."""

    def __init__(self):
        self._entry: dict = {}

    def prepare(self, fn, *args) -> None:
        """Compile (or load from the cache) ``fn`` for these arguments' types, without calling it."""
        fn.compile(tuple(fn.typeof_pyval(a) for a in args))
        self._entry[fn] = _compiled_for(fn, args)

    def __call__(self, fn, *args):
        entry = self._entry.get(fn)
        if entry is None:
            out = fn(*args)
            self._entry[fn] = _compiled_for(fn, args)
            return out
        return entry(*args)


class StepwiseBackend:
    """Compiled samples with the plant's Python ``step`` between them."""

    name = "stepwise"

    def __init__(self, prep: Prepared, chunks: Chunks):
        self.prep, self.chunks = prep, chunks

    def run(self, k0: int, rows: int, noise: np.ndarray) -> tuple[int, int, int]:
        p, ch = self.prep, self.chunks.ch
        dt = p.scn.simulation.dt
        plant, work = p.plant, p.work
        noisy = p.noise_std > 0
        for j in range(rows):
            k = k0 + j
            t = k * dt
            plant.state(ch.x[j])
            code = sample_row(p.ctrl, p.net, p.act, work, ch, j, k, dt, noise, noisy)
            if code:
                return j + 1, int(code), 0
            w = plant.warnings()
            if w:
                return j + 1, 0, 1 + _warning_index(plant, w)
            plant.step(ch.u[j].copy(), t, dt)
            ch.applied[j] = plant.applied_input()
        return rows, 0, 0


def _warning_index(plant, w: dict) -> int:
    name = next(iter(w))
    return next((i for i, nm in getattr(plant, "warning_names", {}).items() if nm == name), 0)


def choose_backend(prep: Prepared, chunks: Chunks):
    want = prep.scn.simulation.backend
    compiled_ok = (not JIT_DISABLED) and hasattr(prep.plant, "compiled") and prep.plant.compiled() is not None
    if want == "compiled" and not compiled_ok:
        raise ScenarioError("simulation.backend = 'compiled': this plant has no compiled form here")
    if compiled_ok and want != "stepwise":
        return CompiledBackend(prep, chunks)
    return StepwiseBackend(prep, chunks)


# ---------------------------------------------------------------------------------------------
def simulate(
    scn: Scenario,
    plant_kind: str | None = None,
    *,
    progress: bool = True,
    recorder=None,
    root: str = "",
    chunk_steps: int = 2000,
    sinks: tuple = (),
    store_dir: str | Path | None = None,
) -> RunResult:
    """Run the closed loop of ``scn`` on ``plant_kind`` and return a :class:`RunResult`.

    Signals come in chunks of samples.  Each chunk updates the metrics (at full rate), goes to
    ``recorder`` (an :class:`arms.recording.RunRecorder`, under entity root ``root``) and to each
    of ``sinks`` (objects with ``update(k0, view)``, called with the full-rate chunk), and is
    kept, every ``simulation.store_every``-th sample in ``simulation.store_dtype``, for
    ``signals.npz``: in memory, or with ``store_dir`` streamed to that folder as the run goes
    (``store_dir/signals.npz`` at the end, also when the run fails or is interrupted; the result's
    signals are then read from it when asked for).  Nothing is allocated for the whole run.

    The compiled loop runs in a worker thread (it releases the interpreter) on one of two chunk
    buffers while this thread hands the other one to the metrics, the sinks and the recorder: on
    two cores the loop does not wait for its outputs.  BLAS runs on one thread meanwhile
    (:func:`single_threaded_blas`).
    """
    with single_threaded_blas():
        return _simulate(scn, plant_kind, progress, recorder, root, chunk_steps, sinks, store_dir)


@contextmanager
def single_threaded_blas():
    """BLAS (OpenBLAS, MKL, ...) limited to one thread for the block, then as it was (threadpoolctl).

    A run's matrix work is n × n with n ≤ 4 (the observer's discretisation and Lyapunov
    equations) and a few graph-sized vectors: no gain from BLAS threads, but after each call
    OpenBLAS's threads spin for a while (~0.1 s), and on two cores they took the loop's core
    from it (measured, N = 12, 5 s runs: 16.8–17.7 µs a step on one BLAS thread against
    18.1–22.5 µs on two).
    """

    with threadpool_limits(limits=1, user_api="blas"):
        yield


def _simulate(scn, plant_kind, progress, recorder, root, chunk_steps, sinks, store_dir) -> RunResult:
    notice = CompileNotice(progress)  # a word if compiling the loop (numba, the first run) takes a while
    try:
        prep = prepare(scn, plant_kind, chunk_steps)
    except BaseException:
        notice.done()
        raise
    buffers = (Chunks(prep), Chunks(prep))
    backends = [choose_backend(prep, b) for b in buffers]
    N, K = prep.n_agents, prep.n_samples
    dt = scn.simulation.dt
    acc = MetricsAccumulator(scn.settle_window, N, estimate=prep.built.kind.estimate, n_samples=K)
    sim = scn.simulation
    store = (
        DiskStore(Path(store_dir), sim.stride, sim.store_dtype)
        if store_dir is not None
        else MemoryStore(sim.stride, sim.store_dtype)
    )
    floor = LagFloor.of(scn, prep, acc.edges)  # the ideal follower on this run's deliveries, beside the loop
    shapes = buffers[0].view(0)  # every stored signal, with no rows
    if floor is not None:
        shapes["y_floor"] = np.zeros((0, N))
    env = LoopEnvelopes(K, dt, prep.built.kind.estimate, scn.order)
    detector = (
        Detector(scn.detector, prep.built.kind.message_derivatives(scn.order), N, dt) if scn.detector.enabled else None
    )
    sinks = (*sinks, detector) if detector is not None else sinks
    rec_time = rec_setup = 0.0
    if recorder is not None:
        t_rec = time.perf_counter()
        recorder.begin_run(root, scn, scn.graph(), prep.kind, network=prep.network.info)
        rec_setup = time.perf_counter() - t_rec
    failure: Failure | None = None
    bar = None  # started at the first chunk, so that its rate and time left leave the compilation out

    k = 0
    hold = getattr(prep.plant, "hold", None)
    kept = 0  # samples every sink has taken
    interrupted: BaseException | None = None
    interruption: Interruption | None = None
    t_start = time.perf_counter()
    loop = ChunkProducer(prep, buffers, backends)
    try:
        with hold() if hold is not None else nullcontext(), quick_handover():
            loop.start()
            try:
                while (item := loop.next()) is not None:
                    which, k0, done, code, warn, error = item
                    if isinstance(error, NumericalError):  # e.g. the general-m Bouc–Wen flow (solve_ivp) failed
                        failure = Failure(k0 * dt, type(error).__name__, None, float("nan"), str(error))
                    elif code:
                        failure = _code_failure(prep, buffers[which], code, done - 1)
                    elif warn:
                        failure = _warning_failure(prep, warn, (k0 + done - 1) * dt)
                    elif error:  # the engine's warnings, read after the chunk
                        failure = _warning_failure(prep, error, (k0 + done) * dt)
                    k = k0 + done
                    # the loop runs the next chunk meanwhile, into the other buffer
                    with deferred_interrupts():  # every sink takes the whole chunk, or none does
                        if done:
                            view = buffers[which].view(done)
                            if floor is not None:
                                floor.update(k0, view)  # adds view["y_floor"]
                            acc.update(view)
                            store.update(k0, view)
                            env.update(k0, view)
                            for sink in sinks:
                                sink.update(k0, view)
                            if recorder is not None:
                                t_rec = time.perf_counter()
                                recorder.log_chunk(root, view)
                                rec_time += time.perf_counter() - t_rec
                        kept = k
                    if bar is None:
                        notice.done()
                        bar = progress_bar(K, f"{scn.name} on {prep.kind}", enabled=progress, initial=k)
                    bar.update(k)
                    loop.release(which)
                    if failure is not None:
                        break
            finally:
                loop.stop()  # waits for a chunk in progress (compiled code cannot be interrupted)
        if failure is None:
            failure = _final_check(prep, scn.simulation.duration)
    except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM: the run so far becomes the result, then it is raised
        interrupted = exc
        k = kept
        failure = None
        interruption = Interruption(k * dt, K * dt, _cause(exc))
    finally:
        notice.done()
        if bar is not None:
            bar.close()
        if recorder is not None:
            t_rec = time.perf_counter()
            recorder.flush(root)
            rec_time += time.perf_counter() - t_rec
        elapsed = time.perf_counter() - t_start  # the loop's time: signals.npz is written after it
        store.close(shapes)  # signals.npz of what was stored, whatever ended the run
    wall = elapsed - rec_time
    sig = store.signals(shapes)
    metrics = compute_metrics(scn, prep, acc, k, wall, failure, interruption, floor)
    metrics["detector"] = detector.result() if detector is not None else None
    metrics["backend"] = backends[0].name
    metrics["loop_elapsed_s"] = elapsed
    metrics["recording_wall_time_s"] = rec_time + rec_setup
    metrics["recording_setup_s"] = rec_setup
    metrics["store_every"] = store.stride
    res = RunResult(scn, prep.kind, sig, metrics, failure, envelopes=env, interruption=interruption)
    if isinstance(store, DiskStore):
        res.paths["signals"] = store.path
    if recorder is not None:
        recorder.end_run(root, metrics)
    if interrupted is not None:
        raise RunInterrupted(res) from interrupted
    return res


class ChunkProducer:
    """The run's chunks, back to back, in a worker thread; the caller takes each one with :meth:`next`
    and gives its buffer back with :meth:`release`.

    The compiled loop releases the interpreter, so on two cores it runs the next chunk while the
    caller hands the last one to the sinks; between two chunks the worker only fills the next
    one's inputs (the leader's signal, the network's draws, the sensor noise) and calls the
    compiled function.  An item is ``(buffer, k0, done, code, warn, error)``: ``error`` is the
    :class:`NumericalError` a chunk raised, or the engine's warnings read after it; the worker
    stops after a chunk with a failure.  Any other exception in the worker is raised by :meth:`next`.
    """

    def __init__(self, prep: Prepared, buffers: tuple, backends: list):
        self.prep, self.buffers, self.backends = prep, buffers, backends
        self._free: queue.SimpleQueue = queue.SimpleQueue()
        self._full: queue.SimpleQueue = queue.SimpleQueue()
        for b in range(len(buffers)):
            self._free.put(b)
        self._stop = False
        self._thread = threading.Thread(target=self._work, name="arms-loop", daemon=True)
        self._noise_zero = np.zeros((1, prep.n_agents))

    def start(self) -> None:
        self._thread.start()

    def _work(self) -> None:
        prep, K, C = self.prep, self.prep.n_samples, self.prep.chunk_rows
        k = 0
        try:
            while k < K and not self._stop:
                which = self._free.get()
                if which is None:
                    break
                rows = min(C, K - k)
                ch = self.buffers[which].ch
                ch.y0[:rows], ch.y0dot[:rows] = prep.scn.leader_signal((k + np.arange(rows)) * prep.scn.simulation.dt)
                if prep.network.refill is not None:
                    prep.network.refill(k, rows)
                if prep.attack_refill is not None:
                    prep.attack_refill(k, rows)
                noise = (
                    prep.noise_rng.normal(0.0, prep.noise_std, (rows, prep.n_agents))
                    if prep.noise_std > 0
                    else self._noise_zero
                )
                try:
                    done, code, warn = self.backends[which].run(k, rows, noise)
                except NumericalError as exc:
                    self._full.put((which, k, 0, 0, 0, exc))
                    break
                error = None if (code or warn) else (prep.plant.warnings() or None)
                self._full.put((which, k, done, code, warn, error))
                k += done
                if code or warn or error:
                    break
        except BaseException as exc:  # noqa: BLE001  (a programming error: the caller raises it)
            self._full.put(exc)
        finally:
            self._full.put(None)

    def next(self):
        """The next chunk's item, or None at the end (waits; Ctrl-C and SIGTERM are taken meanwhile)."""
        while True:
            try:
                item = self._full.get(timeout=0.25)
            except queue.Empty:
                continue
            if isinstance(item, BaseException):
                raise item
            return item

    def release(self, which: int) -> None:
        self._free.put(which)

    def stop(self) -> None:
        """Stop after the chunk in progress and wait for the worker."""
        self._stop = True
        self._free.put(None)
        if self._thread.ident is not None:  # started
            self._thread.join()


SWITCH_INTERVAL = 2e-4  # [s] the interpreter's thread switch interval during a run (Python's default: 5e-3)


@contextmanager
def quick_handover():
    """A shorter interpreter switch interval for the block (:data:`SWITCH_INTERVAL`), then the old one.

    Between two chunks the loop's worker thread needs the interpreter for a moment; while this
    thread hands a chunk to the sinks, it would otherwise wait up to Python's 5 ms for it.
    """

    before = sys.getswitchinterval()
    if before > SWITCH_INTERVAL:
        sys.setswitchinterval(SWITCH_INTERVAL)
    try:
        yield
    finally:
        sys.setswitchinterval(before)


@contextmanager
def deferred_interrupts():
    """Hold SIGINT and SIGTERM until the block is done, then act on them as their handlers would.

    The loop hands each chunk to the metrics, the stored signals and the recording in this block,
    so an interrupted run's outputs all end at the same sample.  Outside the main thread (a Dask
    worker's) signals are not Python's to catch: the block runs as it is.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in before:
        signal.signal(s, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        for s, h in before.items():
            signal.signal(s, h)
        for signum in caught[:1]:
            handler = before[signum]
            if callable(handler):
                handler(signum, None)  # e.g. KeyboardInterrupt, now that the chunk is whole
            elif handler == signal.SIG_DFL:
                signal.raise_signal(signum)


def _cause(exc: BaseException) -> str:
    """What interrupted a run: the signal's name where :mod:`arms.processes` says it, else the exception's."""
    if exc.args and str(exc.args[0]).startswith("SIG"):  # arms.processes.Interrupted("SIGTERM")
        return str(exc.args[0])
    return "SIGINT" if type(exc) is KeyboardInterrupt else type(exc).__name__


class RunInterrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C or SIGTERM; ``result`` holds it up to the last whole chunk of samples."""

    def __init__(self, result: RunResult):
        super().__init__(result.message)
        self.result = result


def _code_failure(prep: Prepared, chunks: Chunks, code: int, row: int) -> Failure:
    agent, sig = decode_failure(int(code))
    ch = chunks.ch
    bounds = prep.scn.bounds
    t = float(ch.time[row])
    if sig >= CTRL0:
        name = prep.built.kind.state_signals[sig - CTRL0]
        arr = np.ravel(prep.built.state[name][agent])
        bound = bounds.max_abs_state if name == "xhat" else bounds.max_abs_weight
    elif sig == LOOP_SIGNALS.index("inverse"):
        return Failure(
            t, "v", agent + 1, float(ch.v[row, agent]), "the Bouc–Wen inverse's Newton iteration did not converge"
        )
    else:
        name = LOOP_SIGNALS[sig]
        arr = np.ravel({"u_d": ch.u_d, "v": ch.v, "u": ch.u, "x": ch.x}[name][row, agent])
        bound = bounds.max_abs_state if name == "x" else bounds.max_abs_control
    bad = ~(np.abs(arr) <= bound)
    val = float(arr[np.argmax(bad)])
    reason = "non-finite" if not np.isfinite(val) else f"|value| > bound {bound:g}"
    return Failure(t, name, agent + 1, val, reason)


def _warning_failure(prep: Prepared, warn, t: float) -> Failure:
    if isinstance(warn, dict):
        name = next(iter(warn))
        count = float(warn[name])
    else:
        name = getattr(prep.plant, "warning_names", {}).get(int(warn) - 1, str(int(warn) - 1))
        count = float(prep.plant.warnings().get(name, 1))
    return Failure(t, f"mujoco warning {name}", None, count, "physics engine warning")


def _final_check(prep: Prepared, T: float) -> Failure | None:
    w = prep.plant.warnings()
    if w:
        return _warning_failure(prep, w, T)
    if not np.all(np.isfinite(prep.plant.state())):
        return Failure(T, "x", None, float("nan"), "non-finite final state")
    return None

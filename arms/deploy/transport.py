"""The deployment's messages over Zenoh: sessions, keys, and one binary message format.

Every process of a deployment opens one Zenoh session in peer mode (no router), with multicast
scouting off, so it finds only the endpoints it is given: the plant process listens (by default
on ``tcp/127.0.0.1:PORT``) and every agent connects to it; the peers then learn each other's
endpoints from it (Zenoh's gossip) and talk directly.  Keys live under the deployment's own
namespace ``arms/deploy/<deployment>/``, so two deployments on one machine never hear each other:

- ``meas/<i>``, plant → agent i: its measured state x_i (n values; y_i = x_{i,1}, sensor noise
  included), then the leader's (y0, ẏ0) (zeros to an arm that is not pinned);
- ``msg/<j>``, agent j → its out-neighbours: its broadcast message (``m`` values);
- ``act/<i>``, agent i → plant: u_d, v = H^I(u_d), the controller's and the inverse's failure
  codes, how many in-neighbours' messages of the sample it had, its recorded signals;
- ``ctl``, plant → every agent: probe, stop (in the sample field, :data:`CTL`);
- ``ready/<i>``, agent i → plant: how many of its in-neighbours' probes it has heard.

A message is a fixed header (:data:`HEADER`: the deployment's token, the sample k, the sender,
the kind, the send time in ns of the wall clock) and float64 values.  The token is a hash of the
deployment's name and of its resolved scenario: a message on the namespace with another token (a
stale process of an earlier deployment of that name, or of another scenario) is dropped and
counted (:attr:`Bus.foreign`).  A subscription hands each message to a function of the process,
called in Zenoh's own thread as the message comes (no queue and no thread in between); each message
carries the time it was taken from the wire (its receive time).

Zenoh's runtimes (network, transmission, reception, acceptance) are handed over to one
(:data:`RUNTIME`, set as ``ZENOH_RUNTIME`` while the session opens, unless the environment sets
it): thirteen processes on two cores then switch between far fewer threads (benchmarks/deploy.py
measures both).
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import time
from array import array

import numpy as np

from ..scenario import ScenarioError

__all__ = [
    "Bus",
    "Log",
    "HEADER",
    "KIND",
    "RUNTIME",
    "TX_QUEUE",
    "publisher_options",
    "token_of",
    "use_runtime",
    "zenoh_config",
    "DEFAULT_LISTEN",
]

HEADER = struct.Struct("<QqiiQ")  # token, sample k, sender (agent 0-based; -1 the plant), kind, t_send [ns]
KIND = {"meas": 1, "msg": 2, "act": 3, "ctl": 4, "ready": 5}
CTL = {"probe": -1, "start": -2, "stop": -3}  # the sample field of a ctl message
DEFAULT_LISTEN = "tcp/127.0.0.1:0"  # 0: a free port, chosen when the deployment starts
# Zenoh's runtimes handed over to its application runtime (``ZENOH_RUNTIME``, Zenoh's RON syntax);
# "" leaves Zenoh's own (a pool of threads per runtime):
RUNTIME = "(rx: (handover: app), acc: (handover: app), tx: (handover: app), net: (handover: app))"


# The transmission queue of each link, in batches (Zenoh's default is 2, its maximum 16).  An express
# message takes a batch; with the runtimes on one thread, a handler that puts while that thread has
# not yet written the link's queued batches would find it full and, under blocking congestion control,
# wait for itself until Zenoh closes the link (5 s): measured here with the default of 2 (a deployed
# real-time run at rate 0.25 then shows 5-10 s latencies), never with 16.
TX_QUEUE = {"transport/link/tx/queue/size/data": 16}


def use_runtime(runtime: str | None) -> bool:
    """``ZENOH_RUNTIME`` for this process, unless the environment set it; read by Zenoh when it starts
    its runtimes (the first session of the process; :class:`Bus` takes it away again once its session
    is open, and every agent sets its own from the deployment's spec).  True if set here."""
    if runtime and "ZENOH_RUNTIME" not in os.environ:
        os.environ["ZENOH_RUNTIME"] = runtime
        return True
    return False


def publisher_options(*, express: bool = True, drop: bool = False) -> dict:
    """Zenoh's options of a deployment's publisher: reliable; under congestion it blocks (lockstep) or, with
    ``drop``, drops the message (real time); ``express``: sent at once, not batched with the next ones."""
    import zenoh

    cc = zenoh.CongestionControl.DROP if drop else zenoh.CongestionControl.BLOCK
    return {"congestion_control": cc, "express": express, "reliability": zenoh.Reliability.RELIABLE}


def token_of(deployment: str, scenario_toml: str) -> int:
    """The 64-bit token of a deployment: a hash of its name and its resolved scenario."""
    h = hashlib.blake2b(f"{deployment}\n{scenario_toml}".encode(), digest_size=8).digest()
    return int.from_bytes(h, "little")


def zenoh_config(listen: list[str], connect: list[str], extra: dict | None = None):
    """A peer-mode Zenoh configuration: these endpoints, multicast scouting off.

    ``extra`` maps Zenoh configuration paths to JSON values (TLS, access control; docs/deploy.md).
    """
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    for path, value in TX_QUEUE.items():
        c.insert_json5(path, json.dumps(value))
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    for path, value in (extra or {}).items():
        c.insert_json5(path, json.dumps(value))
    return c


class Log:
    """Rows of integers in one growing buffer (a message log): no object per row for Python's garbage
    collector to walk, whose full passes over a long run's rows would pause a real-time process, and
    one C call to add a row."""

    def __init__(self, width: int):
        self.width = width
        self._a = array("q")

    def add(self, *row: int) -> None:
        self._a.extend(row)

    def rows(self) -> np.ndarray:
        """The rows so far, (n, width) int64 (a copy)."""
        if not self._a:
            return np.zeros((0, self.width), np.int64)
        return np.frombuffer(self._a, np.int64).reshape(-1, self.width).copy()


class Bus:
    """One process's Zenoh session: publishers by key, and subscriptions handing their messages to
    functions of the process."""

    def __init__(
        self,
        deployment: str,
        token: int,
        listen: list[str],
        connect: list[str],
        extra: dict | None = None,
        runtime: str | None = RUNTIME,
    ):
        set_here = use_runtime(runtime)
        import zenoh

        self._zenoh = zenoh
        self.prefix = f"arms/deploy/{deployment}"
        self.token = token
        self.foreign = 0  # messages on the namespace from outside the deployment (another token), dropped
        self.malformed = 0
        self.failure: BaseException | None = None  # the first exception a handler raised
        rt = os.environ.get("ZENOH_RUNTIME")
        try:
            self.session = zenoh.open(zenoh_config(listen, connect, extra))
        except BaseException as exc:  # noqa: BLE001 - Zenoh panics (pyo3's PanicException) on a bad runtime
            if type(exc).__name__ != "PanicException":
                raise
            first = str(exc).splitlines()[0][:300]
            raise ScenarioError(f"Zenoh could not start (ZENOH_RUNTIME = {rt!r}): {first}") from None
        finally:  # read by now: the caller's environment is left as it was (its later processes unaffected)
            if set_here:
                os.environ.pop("ZENOH_RUNTIME", None)
        self._pubs: dict[str, object] = {}
        self._subs: list = []

    def key(self, *parts) -> str:
        return "/".join((self.prefix, *(str(p) for p in parts)))

    def publisher(self, *parts, express: bool = True, drop: bool = False):
        """A publisher on ``prefix/parts...`` (reliable; under congestion it blocks, or with ``drop`` drops
        the message; ``express``: sent at once, not batched with the next messages)."""
        key = self.key(*parts)
        pub = self.session.declare_publisher(key, **publisher_options(express=express, drop=drop))
        self._pubs[key, drop] = pub
        return pub

    def send(self, pub, kind: str, k: int, sender: int, values: np.ndarray) -> int:
        """Put one message; returns its send time [ns]."""
        t = time.time_ns()
        head = HEADER.pack(self.token, k, sender, KIND[kind], t)
        pub.put(head + values.tobytes())  # values: a contiguous float64 array
        return t

    def subscribe(self, *parts, on) -> None:
        """Messages on ``prefix/parts...`` go to ``on(kind, k, sender, t_send, t_recv, values)`` (its kind,
        sample, sender, send and receive times [ns], and its values as a read-only float64 view of the
        payload), called in Zenoh's thread as each comes (one message at a time per subscription: ``on``
        must not block).

        An exception ``on`` raises is kept (:attr:`failure`), and the bus hands on nothing after it:
        the process's main thread raises it when it next wakes.
        """
        token, size = self.token, HEADER.size

        def on_sample(sample) -> None:
            t_recv = time.time_ns()
            raw = sample.payload.to_bytes()
            if len(raw) < size or (len(raw) - size) % 8:
                self.malformed += 1
                return
            tok, k, sender, kind, t_send = HEADER.unpack_from(raw)
            if tok != token:
                self.foreign += 1
                return
            if self.failure is not None:
                return
            try:
                on(kind, k, sender, t_send, t_recv, np.frombuffer(raw, np.float64, offset=size))
            except BaseException as exc:  # noqa: BLE001 - raised again in the main thread
                self.failure = exc

        handler = self._zenoh.handlers.Callback(on_sample, indirect=False)  # in Zenoh's thread
        self._subs.append(self.session.declare_subscriber(self.key(*parts), handler))

    def close(self) -> None:
        """Close the session (idempotent): its callback threads end, and the process can exit."""
        if self.session is None:
            return
        session, self.session = self.session, None
        try:
            session.close()
        except Exception:  # noqa: BLE001 - closing at the end, whatever state the session is in
            pass

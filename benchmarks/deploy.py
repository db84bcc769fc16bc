"""The deployment's speed beside its anchors, measured in one run (docs/deploy.md, docs/performance.md).

    python benchmarks/deploy.py [--duration 2] [--repeat N] [--json OUT.json]

1. The in-process loop (``arms run``) on Example 2, analytic: samples per second of its loop.
2. ``arms deploy --mode lockstep``: samples per second, 13 processes over Zenoh, with the
   deployment's Zenoh runtimes on one thread (``arms.deploy.transport.RUNTIME``) and with Zenoh's
   own (a pool of threads per runtime).
3. Bare Zenoh lockstep: the same 13 processes and the same messages per sample (12 measurements,
   each agent's message to its out-neighbours on Fig. 4's graph, 12 controls back), with no
   controller and no plant: the ceiling the middleware itself sets on this machine (both runtimes).
4. A bare Zenoh ping-pong between two processes (64-byte payloads): round trip p50, p99, max.
5. ``arms deploy --mode realtime`` at rates 0.1, 0.25 and 1.0: one-way latency p50/p99, the
   fraction of missed deadlines and the messages lost.

Each figure comes from a process of its own (Zenoh reads its runtime once per process).  Ratios
are of figures measured side by side in this run; the machine's load moves them all.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve()


def _pub_options() -> dict:
    """The deployment's lockstep publishers (reliable, blocking under congestion, sent at once)."""
    from arms.deploy.transport import publisher_options

    return publisher_options()


def _cfg(listen, connect=None):
    from arms.deploy.transport import zenoh_config

    return zenoh_config(listen, connect or [])


def _bare_agent(i: int, nbrs: list[int], endpoint: str) -> None:
    """A bare agent: what a deployed agent's handlers do with its messages (answer the measurement with a
    message, send a control once every in-neighbour's message of the sample has come), in Zenoh's own
    thread as they come, with no computation."""
    import threading

    import zenoh

    s = zenoh.open(_cfg(["tcp/127.0.0.1:0"], [endpoint]))
    pm = s.declare_publisher(f"bare/msg/{i}", **_pub_options())
    pa = s.declare_publisher(f"bare/act/{i}", **_pub_options())
    lock, end = threading.Lock(), threading.Event()
    st = {"k": -10, "got": 0, "early": {}, "heard": set()}

    def on(kind: int, smp) -> None:
        m = smp.payload.to_bytes()
        kk = int.from_bytes(m[:8], "little", signed=True)
        with lock:
            if kind == 0:
                if kk == -3:
                    end.set()
                    return
                pm.put(m)
                if kk < 0:  # a probe: say how many in-neighbours' probes came (their routes are up)
                    heard = len(st["heard"]).to_bytes(8, "little")
                    pa.put(kk.to_bytes(8, "little", signed=True) + heard + bytes(24) + i.to_bytes(8, "little"))
                    return
                st["k"], st["got"] = kk, st["early"].pop(kk, 0)
            else:
                if kk < 0:
                    st["heard"].add(int.from_bytes(m[8:16], "little"))
                    return
                if kk > st["k"]:
                    st["early"][kk] = st["early"].get(kk, 0) + 1
                    return
                st["got"] += kk == st["k"]
            if st["k"] >= 0 and st["got"] == len(nbrs):
                pa.put(st["k"].to_bytes(8, "little", signed=True) + bytes(40))
                st["got"] = -1

    def handler(kind: int):
        return zenoh.handlers.Callback(lambda smp: on(kind, smp), indirect=False)

    s.declare_subscriber(f"bare/meas/{i}", handler(0))
    for j in nbrs:
        s.declare_subscriber(f"bare/msg/{j}", handler(1))
    end.wait()
    s.close()


def bare_lockstep(samples: int = 3000) -> float:
    """Samples per second of a lockstep exchange with Example 2's messages and no computation (the
    agents take this process's ``ZENOH_RUNTIME``)."""
    import zenoh

    import arms
    from arms.processes import free_port

    idx, w = arms.load("example2").graph().neighbours
    N = idx.shape[0]
    nbrs = [[int(idx[i, s]) for s in range(idx.shape[1]) if w[i, s] > 0] for i in range(N)]
    ep = f"tcp/127.0.0.1:{free_port()}"
    s = zenoh.open(_cfg([ep]))
    q: queue.SimpleQueue = queue.SimpleQueue()
    s.declare_subscriber("bare/act/*", lambda smp: q.put(smp.payload.to_bytes()))
    pubs = [s.declare_publisher(f"bare/meas/{i}", **_pub_options()) for i in range(N)]
    procs = [
        subprocess.Popen([sys.executable, str(HERE), "--bare-agent", str(i), json.dumps(nbrs[i]), ep]) for i in range(N)
    ]
    try:
        ready = [0] * N
        deadline = time.monotonic() + 60
        while any(ready[i] < len(nbrs[i]) + 1 for i in range(N)):  # every route up (as the plant's probes)
            if time.monotonic() > deadline:
                raise RuntimeError(f"bare lockstep: agents not ready after 60 s ({ready})")
            for i, p in enumerate(pubs):
                p.put((-1).to_bytes(8, "little", signed=True) + i.to_bytes(8, "little") + bytes(32))
            time.sleep(0.05)
            while True:
                try:
                    m = q.get_nowait()
                except queue.Empty:
                    break
                if int.from_bytes(m[:8], "little", signed=True) == -1:
                    i = int.from_bytes(m[40:48], "little") if len(m) >= 48 else -1
                    ready[i] = max(ready[i], int.from_bytes(m[8:16], "little") + 1)
        t0 = time.perf_counter()
        for k in range(samples):
            for p in pubs:
                p.put(k.to_bytes(8, "little", signed=True) + bytes(40))
            n = 0
            while n < N:
                try:
                    n += int.from_bytes(q.get(timeout=30)[:8], "little", signed=True) == k
                except queue.Empty:
                    raise RuntimeError(f"bare lockstep stalled at sample {k}: {n} of {N} controls came") from None
        rate = samples / (time.perf_counter() - t0)
    finally:
        for p in pubs:
            p.put((-3).to_bytes(8, "little", signed=True))
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        s.close()
    return rate


def _pong(endpoint: str) -> None:
    """The echo, in Zenoh's own thread (as a deployed agent answers its measurement)."""
    import threading

    import zenoh

    s = zenoh.open(_cfg(["tcp/127.0.0.1:0"], [endpoint]))
    pub = s.declare_publisher("bare/pong", **_pub_options())
    end = threading.Event()

    def on(smp) -> None:
        m = smp.payload.to_bytes()
        if m == b"end":
            end.set()
        else:
            pub.put(m)

    s.declare_subscriber("bare/ping", zenoh.handlers.Callback(on, indirect=False))
    end.wait()
    s.close()


def ping_pong(n: int = 3000) -> dict:
    """Round trip of 64-byte messages between two processes: the echo in the peer's Zenoh thread (as an
    agent answers), the reply handed to this process's main thread (as the plant's is woken)."""
    import zenoh

    from arms.processes import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    s = zenoh.open(_cfg([ep]))
    q: queue.SimpleQueue = queue.SimpleQueue()
    s.declare_subscriber("bare/pong", lambda smp: q.put(smp.payload.to_bytes()))
    pub = s.declare_publisher("bare/ping", **_pub_options())
    peer = subprocess.Popen([sys.executable, str(HERE), "--pong", ep])
    try:
        time.sleep(2.0)
        for _ in range(100):
            pub.put(bytes(64))
            q.get(timeout=10)
        rtt = []
        for _ in range(n):
            t0 = time.perf_counter()
            pub.put(bytes(64))
            q.get(timeout=10)
            rtt.append(time.perf_counter() - t0)
    finally:
        pub.put(b"end")
        peer.wait(timeout=10)
        s.close()
    a = np.asarray(rtt)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


RATES = (0.1, 0.25, 1.0)


def _one(what: str, rate: str, runtime: str, duration: float) -> dict:
    """One figure, in this process (``--one``)."""
    from arms.deploy.transport import use_runtime

    use_runtime(runtime)
    if what == "bare":
        return {"samples_per_s": bare_lockstep()}
    if what == "pingpong":
        return ping_pong()
    import arms
    from arms.deploy import DeploySettings, deploy

    scn = arms.load("example2", duration=duration)
    if what == "loop":
        arms.run(scn, "analytic")  # compiled and cached
        res = arms.run(scn, "analytic")
        return {"in_process_loop_samples_per_s": res.metrics["steps"] / res.metrics["loop_elapsed_s"]}
    mode = "lockstep" if what == "lockstep" else "realtime"
    d = deploy(scn, "analytic", DeploySettings(mode=mode, rate=float(rate) or 1.0, runtime=runtime)).metrics
    d = d["deployment"]
    return {
        "samples_per_s": d["samples_per_s"],
        "cpu_s_per_agent_sample": sum(d["cpu_s"]["agents"]) / max(d["samples"] * len(d["cpu_s"]["agents"]), 1),
        "latency_s": d["latency_s"],
        "deadline_miss_fraction": d["deadline_miss_fraction"],
        "lost_messages": d["lost_messages"],
    }


def _child(what: str, rate: float, runtime: str, duration: float) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    cmd = [sys.executable, str(HERE), "--one", what, str(rate), runtime, "--duration", str(duration)]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"{what} at rate {rate}: {r.stderr.strip().splitlines()[-1:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _measure_all(runtime: str, duration: float) -> dict:
    """Every figure once, each in a process of its own, one after the other."""
    out = _child("loop", 0, runtime, duration)
    one = _child("lockstep", 0, runtime, duration)
    own = _child("lockstep", 0, "", duration)
    out["lockstep_samples_per_s"] = one["samples_per_s"]
    out["lockstep_cpu_s_per_agent_sample"] = one["cpu_s_per_agent_sample"]
    out["lockstep_samples_per_s_zenoh_own_runtime"] = own["samples_per_s"]
    out["bare_zenoh_lockstep_samples_per_s"] = _child("bare", 0, runtime, duration)["samples_per_s"]
    out["bare_zenoh_lockstep_samples_per_s_zenoh_own_runtime"] = _child("bare", 0, "", duration)["samples_per_s"]
    out["bare_ping_pong_rtt_s"] = _child("pingpong", 0, runtime, duration)
    for rate in RATES:
        out[f"realtime_{rate}"] = _child("realtime", rate, runtime, duration)
    return out


def _print(out: dict) -> None:
    loop = out["in_process_loop_samples_per_s"]
    print(f"in-process loop            {loop:10.0f} samples/s")
    print(f"deployed, lockstep         {out['lockstep_samples_per_s']:10.0f} samples/s  (13 processes over Zenoh)")
    print(f"  with Zenoh's own runtime {out['lockstep_samples_per_s_zenoh_own_runtime']:10.0f} samples/s")
    bare = out["bare_zenoh_lockstep_samples_per_s"]
    print(f"bare Zenoh lockstep        {bare:10.0f} samples/s  (same messages, no work)")
    print(f"  with Zenoh's own runtime {out['bare_zenoh_lockstep_samples_per_s_zenoh_own_runtime']:10.0f} samples/s")
    print(
        f"  deployed / bare          {out['lockstep_samples_per_s'] / bare:10.2f}"
        f";  in-process / deployed {loop / out['lockstep_samples_per_s']:.0f}"
        f";  CPU per agent and sample {1e6 * out['lockstep_cpu_s_per_agent_sample']:.0f} us"
    )
    pp = out["bare_ping_pong_rtt_s"]
    us = {k: 1e6 * v for k, v in pp.items()}
    print(f"bare ping-pong round trip  p50 {us['p50']:.0f} us, p99 {us['p99']:.0f} us, max {us['max']:.0f} us")
    for rate in RATES:
        r = out[f"realtime_{rate}"]
        lat = r["latency_s"]
        print(
            f"deployed, realtime {rate:<5}   one-way p50 {1e6 * lat['p50']:.0f} us, p99 {1e6 * lat['p99']:.0f} us; "
            f"missed deadlines {100 * r['deadline_miss_fraction']:.2f} %; lost {r['lost_messages']}; "
            f"paced at {r['samples_per_s']:.0f} of {1000 * rate:.0f} samples/s"
        )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=2.0, help="simulated seconds of each run")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    ap.add_argument("--repeat", type=int, default=1, help="measure everything this many times, one set after the other")
    ap.add_argument("--bare-agent", nargs=3, help=argparse.SUPPRESS)
    ap.add_argument("--pong", help=argparse.SUPPRESS)
    ap.add_argument("--one", nargs=3, metavar=("WHAT", "RATE", "RUNTIME"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat must be at least 1, not {args.repeat}")
    if args.bare_agent:
        i, nbrs, ep = args.bare_agent
        _bare_agent(int(i), json.loads(nbrs), ep)
        return 0
    if args.pong:
        _pong(args.pong)
        return 0
    if args.one:
        print(json.dumps(_one(*args.one, duration=args.duration)))
        return 0

    from arms.deploy.transport import RUNTIME

    runs = [_measure_all(RUNTIME, args.duration) for _ in range(args.repeat)]
    for r, out in enumerate(runs):
        if args.repeat > 1:
            print(f"-- run {r + 1} of {args.repeat}")
        _print(out)
    if args.repeat > 1:
        print(f"-- over the {args.repeat} runs (in order)")
        for key, label in (
            ("lockstep_samples_per_s", "lockstep samples/s"),
            ("bare_zenoh_lockstep_samples_per_s", "bare Zenoh lockstep samples/s"),
        ):
            vals = [o[key] for o in runs]
            print(f"{label:34s} " + ", ".join(f"{v:.0f}" for v in vals) + f"; median {np.median(vals):.0f}")
        for rate in RATES:
            vals = [100 * o[f"realtime_{rate}"]["deadline_miss_fraction"] for o in runs]
            shown = ", ".join(f"{v:.2f}" for v in vals)
            print(f"{f'missed at rate {rate} [%]':34s} {shown}; median {np.median(vals):.2f}")
    out = runs[0] if args.repeat == 1 else {"runs": runs}
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

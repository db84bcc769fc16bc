"""Throughput of campaigns: per-case overhead of the Dask engine against the ideal.

    python benchmarks/campaign_bench.py [--cases 200] [--duration 2] [--jobs 2]

Runs CASES short cases (Example 2 on MuJoCo, DURATION s simulated each, one seed each) on a local
Dask cluster of JOBS workers and prints: the cluster's start (apart), the campaign's elapsed time,
cases per second, the ideal (the sum of the cases' own wall times, measured inside the workers,
divided by the workers), the overhead against it, and the core utilisation: the CPU time the
worker processes spent during the campaign (``time.process_time`` read in each worker before and
after) over the campaign's time × workers.  Target: overhead <= 10 % of the ideal for 200 cases
of 2 s on 2 workers.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from arms.campaigns import sweep
from arms.campaigns.engine import DaskEngine


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    t0 = time.perf_counter()
    engine = DaskEngine(jobs=args.jobs)
    start = time.perf_counter() - t0
    try:
        cpu0 = engine.client.run(time.process_time)
        with tempfile.TemporaryDirectory() as tmp:
            t1 = time.perf_counter()
            rows, summary = sweep(
                "example2",
                range(args.cases),
                [f"simulation.duration={args.duration}"],
                out=Path(tmp),
                engine=engine,
                progress=False,
            )
            elapsed = time.perf_counter() - t1
        cpu1 = engine.client.run(time.process_time)
    finally:
        engine.close()
    walls = sum(float(r["case_wall_s"]) for r in rows)
    cpu = sum(cpu1[w] - cpu0[w] for w in cpu1 if w in cpu0)
    ideal = walls / engine.workers
    tm = summary["timings_s"]
    run = tm["run"]
    print(f"local Dask cluster of {engine.workers} workers: start {start:.2f} s (apart)")
    print()
    print(
        f"building the cases {tm['build_cases']:.2f} s, summary and figure {tm['write_summary']:.2f} s (apart); "
        f"the whole command {elapsed:.2f} s"
    )
    print()
    print(
        "| cases | simulated each | running the cases [s] | cases/s | ideal [s] (Σ case walls / workers) | "
        "overhead | core utilisation (worker CPU) | target |"
    )
    print("|---|---|---|---|---|---|---|---|")
    over = run / ideal - 1.0
    print(
        f"| {len(rows)} | {args.duration:g} s | {run:.2f} | {len(rows) / run:.1f} | {ideal:.2f} | "
        f"{100 * over:.1f} % | {100 * cpu / (run * engine.workers):.0f} % | "
        f"≤ 10 %: {'met' if over <= 0.10 else 'NOT met'} |"
    )
    print(
        f"\n{summary['succeeded']} of {summary['cases']} succeeded; "
        f"mean case wall time {walls / len(rows) * 1e3:.0f} ms "
        "(building the scenario and the MuJoCo model, the run, its metrics)"
    )


if __name__ == "__main__":
    main()

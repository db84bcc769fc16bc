"""Write the example trace of assets/traces/: a synthetic Wi-Fi-like channel on the links of the Fig. 4
reconstruction, in the format `network.trace` replays (docs/network-effects.md).

    python scripts/make_trace.py [--out assets/traces/wifi_fig4_example.csv]

Each link's channel is a two-state Gilbert–Elliott process sampled every 50 ms for 10 s: in the
good state packets arrive after a delay drawn from a log-normal law (median 3 ms, a tail to
~20 ms), in the bad state they are lost; mean loss 5 %, mean burst 3 rows.  Made by the project
(seed 2024), not measured: it shows the format, and
tests/test_network.py::test_the_shipped_trace_replays_its_delays_and_losses replays it.
"""

import argparse
import csv
from pathlib import Path

import numpy as np

from controllers.graph import Graph

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=ROOT / "assets" / "traces" / "wifi_fig4_example.csv")
    args = ap.parse_args()
    g = Graph.from_toml(ROOT / "assets" / "graphs" / "fig4_reconstruction.toml")
    links = [(int(j) + 1, int(i) + 1) for i, j in np.argwhere(g.adjacency > 0)]
    links += [(0, int(i) + 1) for i in np.flatnonzero(g.pinning > 0)]
    rng = np.random.default_rng(2024)
    loss, burst = 0.05, 3.0
    p_bg = 1.0 / burst
    p_gb = loss / (burst * (1 - loss))
    with open(args.out, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_send", "from", "to", "delay"])
        for a, b in links:
            bad = False
            for r in range(200):
                bad = (rng.random() >= p_bg) if bad else (rng.random() < p_gb)
                delay = "lost" if bad else f"{min(0.003 * rng.lognormal(0.0, 0.6), 0.05):.4f}"
                w.writerow([f"{0.05 * r:.2f}", a, b, delay])
    print(args.out)


if __name__ == "__main__":
    main()

"""Speed and size of the testbed, measured side by side in one run; writes docs/performance.md.

    python benchmarks/bench.py [--reps 3] [--quick] [--json results.json] [--write docs/performance.md]

The measurements are :mod:`measure`'s (what each part runs is written there); the report, with each
target beside its figure, is :mod:`report`'s, which can also render saved measurements again
(``python benchmarks/report.py results.json``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from measure import measure  # noqa: E402
from report import render  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="shorter runs, the large commands skipped")
    ap.add_argument("--json", type=Path, default=None, help="keep the raw measurements in this file")
    ap.add_argument("--write", type=Path, default=None, help="write the report to this file (docs/performance.md)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="arms-bench-") as tmp:
        results = json.loads(json.dumps(measure(args.reps, args.quick, Path(tmp))))  # the keys as JSON has them
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    text = render(results)
    print(text, end="")
    if args.write is not None:
        args.write.write_text(text)
        print(f"written {args.write}", file=sys.stderr)


if __name__ == "__main__":
    main()

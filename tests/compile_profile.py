"""Summarise an OPENENDED_COMPILE_PROFILE file (see conftest.py): per file and per test, wall
seconds, CPU seconds (the worker's and its subprocesses', which a loaded machine inflates less
than the wall time) and the part spent tracing, lowering and compiling JAX programs.

    OPENENDED_COMPILE_PROFILE=/tmp/prof.jsonl make test
    python tests/compile_profile.py /tmp/prof.jsonl [--top 30] [--sort cpu] [--write-durations]

``--write-durations`` writes each scheduling unit's seconds (see conftest.py) to
tests/durations.json, which orders the units heaviest first under ``--dist loadgroup``.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from conftest import _unit  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file")
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("--sort", choices=("wall", "cpu"), default="wall")
    ap.add_argument("--write-durations", action="store_true")
    args = ap.parse_args()
    rows = [json.loads(line) for line in open(args.file)]
    for r in rows:
        r.setdefault("cpu", 0.0)  # profiles written before the CPU column
    keys = ("wall", "cpu", "trace", "lower", "compile", "compiles")
    per_file: dict[str, dict[str, float]] = collections.defaultdict(lambda: dict.fromkeys(keys, 0))
    for r in rows:
        f = per_file[r["test"].split("::")[0]]
        for k in keys:
            f[k] += r[k]
    head = f"{'wall s':>7} {'cpu s':>7} {'trace':>7} {'lower':>7} {'compile':>7} {'n':>5}  "
    print(head + "file")
    for name, f in sorted(per_file.items(), key=lambda kv: -kv[1][args.sort]):
        print(" ".join(f"{f[k]:>7.1f}" for k in keys[:5]), f"{int(f['compiles']):>5}  {name}")
    total = {k: sum(f[k] for f in per_file.values()) for k in keys}
    print(" ".join(f"{total[k]:>7.1f}" for k in keys[:5]), f"{int(total['compiles']):>5}  TOTAL")
    print(f"\n{head}test (top {args.top})")
    for r in sorted(rows, key=lambda r: -r[args.sort])[: args.top]:
        print(" ".join(f"{r[k]:>7.1f}" for k in keys[:5]), f"{int(r['compiles']):>5}  {r['test']}")
    if args.write_durations:
        units: dict[str, float] = collections.defaultdict(float)
        for r in rows:
            units[_unit(r["test"])] += r["wall"]
        out = Path(__file__).with_name("durations.json")
        ranked = dict(sorted(((k, round(v, 1)) for k, v in units.items()), key=lambda kv: -kv[1]))
        out.write_text(json.dumps(ranked, indent=1) + "\n")
        print(f"wrote {len(ranked)} units to {out}")


if __name__ == "__main__":
    main()

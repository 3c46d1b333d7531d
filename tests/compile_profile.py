"""Summarise an OPENENDED_COMPILE_PROFILE file (see conftest.py): per file and per test, wall
seconds, CPU seconds (the worker's and its subprocesses', which a loaded machine inflates less
than the wall time) and the part spent tracing, lowering and compiling JAX programs.

    OPENENDED_COMPILE_PROFILE=/tmp/prof.jsonl make test
    python tests/compile_profile.py /tmp/prof.jsonl [--top 30] [--sort cpu] [--programs]
        [--write-durations]

``--programs`` lists the jitted functions by the seconds spent building them (tracing,
lowering, compiling), with how many times each was built per worker and in which tests: a name
built several times in one worker is a candidate for one shared fixture or config.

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
    ap.add_argument("--programs", action="store_true")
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
    if args.programs:
        _programs(rows, args.top)
    if args.write_durations:
        units: dict[str, float] = collections.defaultdict(float)
        for r in rows:
            units[_unit(r["test"])] += r["wall"]
        out = Path(__file__).with_name("durations.json")
        ranked = dict(sorted(((k, round(v, 1)) for k, v in units.items()), key=lambda kv: -kv[1]))
        out.write_text(json.dumps(ranked, indent=1) + "\n")
        print(f"wrote {len(ranked)} units to {out}")


def _programs(rows: list[dict], top: int) -> None:
    """Per jitted function's name: seconds, builds, the most builds in one worker, and the
    tests that built it (most seconds first)."""
    total: dict[str, list] = collections.defaultdict(lambda: [0.0, 0])
    per_worker: dict[tuple, int] = collections.Counter()
    tests: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for r in rows:
        for name, (n, secs) in r.get("programs", {}).items():
            total[name][0] += secs
            total[name][1] += n
            per_worker[name, r["worker"]] += n
            tests[name][r["test"].split("::", 1)[-1][:60]] += secs
    print(f"\n{'seconds':>8} {'builds':>6} {'max/w':>5}  program: its tests (top {top})")
    for name, (secs, n) in sorted(total.items(), key=lambda kv: -kv[1][0])[:top]:
        most = max(c for (k, _), c in per_worker.items() if k == name)
        where = ", ".join(t for t, _ in tests[name].most_common(4))
        print(f"{secs:>8.1f} {n:>6} {most:>5}  {name}: {where}")


if __name__ == "__main__":
    main()

"""Shared helpers for the side-by-side benchmarks against the peers (JaxUED, minimax).

The peers need an old JAX (they call ``jax.tree_map``, removed in 0.6), so each runs in its own
virtual environment next to ours: ``.venv-jaxued`` (jaxued 0.0.1) and ``.venv-ued`` (minimax,
PyPI ``ued`` 0.2.0). A benchmark drives a peer by running a Python snippet in that venv with
:func:`run_in_venv`; the snippet prints one line ``BENCH_JSON {...}`` that we parse. No peer code
is copied here: the snippets import the installed packages.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
RESULTS_DIR = REPO / "benchmarks" / "results"
VENVS = {
    "ours": REPO / ".venv",
    "jaxued": REPO / ".venv-jaxued",
    "minimax": REPO / ".venv-ued",
}
JSON_TAG = "BENCH_JSON "


def venv_python(venv: str | Path) -> Path:
    """The interpreter of a venv given by name (``ours``, ``jaxued``, ``minimax``) or path."""
    path = VENVS.get(str(venv), Path(venv))
    py = Path(path) / "bin" / "python"
    if not py.exists():
        raise FileNotFoundError(
            f"no interpreter at {py}: create the venv first (see docs/benchmarks.md)"
        )
    return py


def emit_json(obj: Any) -> None:
    """What a snippet running in a peer venv calls (inlined there) to hand back its result."""
    print(JSON_TAG + json.dumps(obj), flush=True)


def run_in_venv(
    venv: str | Path,
    code: str | None = None,
    *,
    script: str | Path | None = None,
    args: list[str] | None = None,
    timeout: float = 900,
    env: dict[str, str] | None = None,
    echo: bool = False,
) -> dict[str, Any]:
    """Run ``code`` (or ``script`` with ``args``) in a venv; return the last ``BENCH_JSON`` line.

    The child sees ``BENCH_JSON_TAG`` in its environment. Raises ``RuntimeError`` with the tail of
    the child's output when it fails or prints no JSON line.
    """
    if (code is None) == (script is None):
        raise ValueError("give exactly one of code= or script=")
    py = venv_python(venv)
    cleanup = None
    if code is not None:
        fd, tmp = tempfile.mkstemp(suffix=".py", prefix="bench_snippet_")
        with os.fdopen(fd, "w") as f:
            f.write(code)
        script, cleanup = tmp, tmp
    child_env = {**os.environ, "BENCH_JSON_TAG": JSON_TAG, **(env or {})}
    # Never let our venv's packages leak into a peer's interpreter (or vice versa).
    child_env.pop("PYTHONPATH", None)
    child_env.pop("VIRTUAL_ENV", None)
    try:
        proc = subprocess.run(
            [str(py), str(script), *(args or [])],
            capture_output=True,
            text=True,
            timeout=timeout,
            env=child_env,
            cwd=str(REPO),
        )
    finally:
        if cleanup:
            os.unlink(cleanup)
    out = proc.stdout + proc.stderr
    if echo:
        sys.stdout.write(proc.stdout)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith(JSON_TAG)]
    if proc.returncode != 0 or not lines:
        tail = "\n".join(out.splitlines()[-40:])
        raise RuntimeError(f"{py} exited with {proc.returncode} and no result line:\n{tail}")
    return json.loads(lines[-1][len(JSON_TAG) :])


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def package_versions(venv: str | Path, packages: tuple[str, ...] = ("jax", "jaxlib", "flax")):
    code = (
        "import importlib.metadata as m, json, sys\n"
        f"pk = {list(packages)!r}\n"
        "out = {'python': sys.version.split()[0]}\n"
        "for p in pk:\n"
        "    try:\n"
        "        out[p] = m.version(p)\n"
        "    except m.PackageNotFoundError:\n"
        "        out[p] = None\n"
        "print('BENCH_JSON ' + json.dumps(out))\n"
    )
    return run_in_venv(venv, code, timeout=120)


def machine_info(sides: dict[str, tuple[str, ...]] | None = None) -> dict[str, Any]:
    """CPU model, core counts, load, and the package versions of each side's venv.

    ``sides`` maps a venv name to the extra packages to report (jax, jaxlib, flax always).
    """
    sides = sides or {"ours": ()}
    info: dict[str, Any] = {
        "cpu_model": cpu_model(),
        "logical_cores": os.cpu_count(),
        "usable_cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "load_avg_1_5_15": list(os.getloadavg()),
        "platform": platform.platform(),
        "hostname": platform.node(),
        "versions": {},
    }
    for name, extra in sides.items():
        try:
            info["versions"][name] = package_versions(name, ("jax", "jaxlib", "flax", *extra))
        except Exception as e:  # a missing peer venv should not hide the machine description
            info["versions"][name] = {"error": str(e).splitlines()[0]}
    return info


def load_avg() -> list[float]:
    return list(os.getloadavg())


def append_result(name: str, row: dict[str, Any]) -> Path:
    """Append ``row`` (timestamped) to ``benchmarks/results/<name>.json`` atomically.

    The file holds a JSON list; it is rewritten through a temporary file in the same folder and
    ``os.replace``d, so a reader never sees a half-written file.
    """
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    path = RESULTS_DIR / f"{name}.json"
    rows: list[Any] = []
    if path.exists():
        try:
            rows = json.loads(path.read_text())
        except json.JSONDecodeError:
            # Keep a corrupt file aside rather than silently overwriting it.
            os.replace(path, path.with_suffix(f".corrupt.{int(time.time())}.json"))
            rows = []
        if not isinstance(rows, list):
            rows = [rows]
    row = {"timestamp": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **row}
    rows.append(row)
    # Imported here: this module is also loaded in the peers' venvs, which lack openended.
    from openended.atomic import atomic_write_text

    text = json.dumps(rows, indent=2, sort_keys=False, default=json_default) + "\n"
    atomic_write_text(path, text)
    return path


def json_default(o: Any) -> Any:
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:
        pass
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def fmt_rate(x: float | None) -> str:
    if x is None:
        return "-"
    if x >= 1e6:
        return f"{x / 1e6:.2f}M"
    if x >= 1e3:
        return f"{x / 1e3:.2f}k"
    return f"{x:.0f}"


def print_table(headers: list[str], rows: list[list[Any]]) -> None:
    cells = [headers, *[[str(c) for c in r] for r in rows]]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    line = "  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True))
    print(line)
    print("  ".join("-" * w for w in widths))
    for r in cells[1:]:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))


def run_grid(
    root: Path,
    algos: list[str],
    seeds: list[int],
    budget: int,
    train: Any,
    prefix: str = "",
) -> dict[str, list[Path]] | None:
    """Train every (algorithm, seed) as ``ROOT/ALGO-sSEED-<prefix>BUDGET``, skipping complete
    runs (an ``eval.json``) and resuming interrupted ones (a ``config.json``);
    ``train(algo, seed, run, resume)`` runs one through the driver. A folder without a config
    (a run stopped before the driver wrote one) is moved aside, never reused. Returns the run
    folders per algorithm, or None when a run stopped before finishing (Ctrl-C): nothing is
    summarised from a part."""
    runs: dict[str, list[Path]] = {a: [] for a in algos}
    for seed in seeds:
        for algo in algos:
            run = root / f"{algo}-s{seed}-{prefix}{budget}"
            runs[algo].append(run)
            if (run / "eval.json").exists():
                print(f"[skip] {run} is complete", flush=True)
                continue
            resume = (run / "config.json").exists()
            if run.exists() and not resume:
                n = 0
                while run.with_name(f"{run.name}.incomplete-{n}").exists():
                    n += 1
                run.rename(run.with_name(f"{run.name}.incomplete-{n}"))
            t = time.time()
            print(f"[{'resume' if resume else 'start'}] {run}", flush=True)
            train(algo, seed, run, resume)
            if not (run / "eval.json").exists():  # interrupted: the driver kept a checkpoint
                print(f"[stopped] {run}; rerun the same command to resume", flush=True)
                return None
            print(f"[done] {run} in {time.time() - t:.0f}s", flush=True)
    return runs


def aggregate_markdown(
    scores: dict[str, Any], score_name: str, optimality_gap: bool = True
) -> tuple[dict[str, Any], list[dict[str, Any]], list[str]]:
    """rliable's IQM, mean and optimality gap per algorithm and the probability of improvement
    of every pair (as ``evaluate.report`` does), with bootstrap CIs: the aggregates, the pairs
    as JSON rows, and both as markdown tables. ``optimality_gap=False`` drops the gap for a
    score that is not normalised to [0, 1] (a count), where the gap below 1 is meaningless."""
    import itertools

    from openended.evaluate.stats import aggregate_scores, probability_of_improvement

    agg = aggregate_scores(scores)
    stats = ("iqm", "mean", "optimality_gap") if optimality_gap else ("iqm", "mean")
    if not optimality_gap:
        agg = {a: {m: ms[m] for m in stats} for a, ms in agg.items()}
    pairs = list(itertools.combinations(scores, 2))
    poi = probability_of_improvement(scores, pairs) if pairs else {}  # one algorithm: no pairs
    iqm = f"IQM {score_name}".strip()
    head = ["algorithm", iqm, "mean"] + (["optimality gap"] if optimality_gap else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for a, ms in agg.items():
        cells = [
            f"{ms[m]['point']:.3f} [{ms[m]['ci'][0]:.3f}, {ms[m]['ci'][1]:.3f}]" for m in stats
        ]
        lines.append(f"| {a} | " + " | ".join(cells) + " |")
    if pairs:
        lines += ["", "| X | Y | P(X > Y) | 95% CI |", "|---|---|---|---|"]
    for x, y in pairs:
        e = poi[(x, y)]
        lines.append(f"| {x} | {y} | {e['point']:.3f} | [{e['ci'][0]:.3f}, {e['ci'][1]:.3f}] |")
    return agg, [{"x": x, "y": y, **poi[(x, y)]} for x, y in pairs], lines


def t_interval(x) -> tuple[float, float, float]:
    """Mean with a 95% Student-t interval over seeds (NaN bounds for fewer than 2)."""
    import numpy as np
    from scipy import stats

    x = np.asarray(x, float)
    m = float(np.mean(x))
    if len(x) < 2:
        return m, float("nan"), float("nan")
    half = float(stats.t.ppf(0.975, len(x) - 1) * np.std(x, ddof=1) / np.sqrt(len(x)))
    return m, m - half, m + half

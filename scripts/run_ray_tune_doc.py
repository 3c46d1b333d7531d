"""Run every Python block of docs/ray_tune.md, in order, at a tiny budget: 6 iterations instead
of 50, ready every 2 instead of 5, PB2-Mix with 4 trials instead of 8 (a few minutes on 2 cores).

    PYTHONPATH=src python scripts/run_ray_tune_doc.py
"""

from __future__ import annotations

import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "ray_tune.md"
SHRINK = {
    '"training_iteration": 50': '"training_iteration": 6',
    "perturbation_interval=5": "perturbation_interval=2",
    "num_samples=8": "num_samples=4",
}


def main() -> None:
    import ray

    code = "\n".join(re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S))
    for old, new in SHRINK.items():
        if old not in code:
            raise SystemExit(f"{DOC.name} no longer contains {old!r}: update SHRINK")
        code = code.replace(old, new)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        exec(compile(code, str(DOC), "exec"), {"__name__": "__main__"})
    finally:
        ray.shutdown()
    print(f"{DOC.name}: every block ran")


if __name__ == "__main__":
    main()

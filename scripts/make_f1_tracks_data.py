"""Write the package's compact copy of the Formula One centre lines.

Source: a JSON export of the centre lines in facebookresearch/dcd, envs/box2d/racetracks/
formula1.py, commit 72991be (the CarRacing F1 benchmark of Jiang et al. 2021, "Replay-Guided
Adversarial Environment Design", thesis ch. 4). Every ``STRIDE``-th point is kept, rounded to
2 decimals: the env resamples centre lines at gymnasium's tile length (21/6 = 3.5 units) anyway,
and the kept spacing (at most ~2.7 units) stays below it. The script prints the largest
distance from a dropped original point to the kept polyline.

    python scripts/make_f1_tracks_data.py F1_TRACKS.json

``F1_TRACKS.json`` is ``{"source": ..., "tracks": [{"name": ..., "xy": [[x, y], ...], ...}]}``,
one entry per track with its full centre line; the other keys of a track are copied as they are.
"""

from __future__ import annotations

import gzip
import json
import sys
from pathlib import Path

import numpy as np

STRIDE = 4
OUT = Path(__file__).resolve().parents[1] / "src/openended/envs/data/f1_tracks.json.gz"


def _max_deviation(orig: np.ndarray, kept: np.ndarray) -> float:
    """Largest distance from an original point to the closed kept polyline (per segment)."""
    a, b = kept, np.roll(kept, -1, axis=0)
    worst = 0.0
    for i in range(len(a)):
        seg = orig[i * STRIDE : (i + 1) * STRIDE + 1]
        d = b[i] - a[i]
        t = np.clip(((seg - a[i]) @ d) / max(d @ d, 1e-12), 0, 1)
        worst = max(worst, float(np.linalg.norm(seg - (a[i] + t[:, None] * d), axis=1).max()))
    return worst


def main(src: str) -> None:
    ref = json.loads(Path(src).read_text())
    tracks = []
    for t in ref["tracks"]:
        xy = np.asarray(t["xy"], np.float64)
        kept = np.round(xy[::STRIDE], 2)
        print(
            f"{t['name']:12s} {len(xy)} -> {len(kept)} points, max deviation "
            f"{_max_deviation(xy, kept):.3f}"
        )
        tracks.append({**{k: t[k] for k in t if k != "xy"}, "xy": kept.tolist()})
    data = {"source": ref["source"], "stride": STRIDE, "tracks": tracks}
    with gzip.open(OUT, "wt", encoding="utf-8") as f:
        json.dump(data, f, separators=(",", ":"))
    print(f"wrote {OUT} ({OUT.stat().st_size} bytes)")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python scripts/make_f1_tracks_data.py F1_TRACKS.json")
    main(sys.argv[1])

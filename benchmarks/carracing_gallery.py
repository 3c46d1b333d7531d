"""Pictures of the CarRacing levels: the F1 benchmark's 21 tracks, DR and ACCEL-edited tracks,
and a GIF of the scripted centre-line driver on a DR track.

    PYTHONPATH=src nice -n 5 python benchmarks/carracing_gallery.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from openended.envs import carracing as C
from openended.envs import carracing_tracks as T
from openended.envs.maze_render import save_gif

OUT = Path(__file__).resolve().parent / "results" / "carracing"


def main(seed: int = 0) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    names = T.f1_names(include_laguna_seca=True)
    C.save_track_gallery([T.f1_track(n) for n in names], list(names), OUT / "f1_tracks.png")
    rng = np.random.default_rng(seed)
    dr = [T.sample_dr(rng) for _ in range(7)]
    edited = [T.edit_track(rng, t, num_edits=5) for t in dr]
    C.save_track_gallery(
        dr + edited,
        [f"DR {i}" for i in range(7)] + [f"DR {i} + 5 edits" for i in range(7)],
        OUT / "dr_and_edited_tracks.png",
    )
    env = C.make_env(dr[0])
    frames, ret = C.episode_frames(
        env, lambda e, _: C.centre_line_controller(e, 4, 50.0), 600, every=8
    )
    save_gif(frames, OUT / "scripted_episode.gif", fps=12)
    print(f"wrote {OUT}; scripted driver return {ret:.1f} on DR track 0")


if __name__ == "__main__":
    main()

"""Zero-shot PAIRED, minimax and ACCEL's ablations next to DR, Robust PLR and ACCEL, at an equal
env-step budget (thesis tables B.1 and B.4), through the same resumable driver as
``bench_zero_shot.py`` (a run with ``eval.json`` is skipped, one with checkpoints resumes).

    .venv/bin/python benchmarks/bench_ued_breadth.py --total-steps 200000 --seeds 0 1 \\
        --eval-episodes 20

Configs: the peers' maze config of ``bench_zero_shot.py`` for every method.
- dr, robust-plr, accel: as in ``bench_zero_shot.py`` (ACCEL from empty rooms), except the
  buffer: 1000 levels, replay once 10% full (see SMALL_BUFFER below).
- paired: teacher LSTM 256 placing goal, agent, then up to 60 walls; antagonist return = best
  completed episode; teacher entropy 0 (dcd). Both students' steps count, so at an equal
  env-step budget the protagonist gets half the PPO updates of DR.
- minimax: the same teacher paid minus the student's mean return.
- Table B.4's ablations, all with the DR generator and replay rate 0.9 (B.4: "sampling levels from
  the DR distribution 10% of the time"): accel-dr (random edits of the 4 easy levels),
  accel-batch (edit the whole replay batch), accel-learned (a learned editor paid the children's
  positive value loss), accel-none (as many fresh DR levels instead of edits).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_zero_shot import ALGOS as BASE  # noqa: E402
from bench_zero_shot import main  # noqa: E402
from openended.ued.config import TrainConfig, UEDConfig  # noqa: E402

# At this small budget the peers' buffer (4000 levels, replay once half full) would spend the
# whole run filling it, and Robust PLR and ACCEL would take no PPO update at all; every buffer
# method here uses 1000 levels and replays once 10% full (as `openended demo` does).
SMALL_BUFFER = {"buffer_size": 1000, "min_fill": 0.1}


def _ued(**kw: object) -> UEDConfig:
    return UEDConfig(**{**SMALL_BUFFER, **kw})


ALGOS: dict[str, TrainConfig] = {
    "dr": BASE["dr"],
    "robust-plr": TrainConfig(algo="robust-plr", ued=_ued(replay_prob=0.5)),
    "accel": TrainConfig(algo="accel", ued=_ued(replay_prob=0.8, generator="empty")),
    "paired": TrainConfig(algo="paired"),
    "minimax": TrainConfig(algo="minimax"),
    "accel-dr": TrainConfig(algo="accel", ued=_ued(replay_prob=0.9, generator="dr")),
    "accel-batch": TrainConfig(
        algo="accel", ued=_ued(replay_prob=0.9, generator="dr", edit_criterion="batch")
    ),
    "accel-learned": TrainConfig(
        algo="accel", ued=_ued(replay_prob=0.9, generator="dr", editor="learned")
    ),
    "accel-none": TrainConfig(
        algo="accel", ued=_ued(replay_prob=0.9, generator="dr", editor="none")
    ),
}

if __name__ == "__main__":
    sys.exit(main(ALGOS, "benchmarks/results/ued_breadth", __doc__))

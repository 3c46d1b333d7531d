"""DR vs PLR vs Robust PLR on CarRacing Bezier tracks, zero-shot on the F1 benchmark (thesis
figs. 4.2-4.3), at an equal agent-step budget, with bootstrap CIs across seeds.

    PYTHONPATH=src nice -n 5 .venv/bin/python benchmarks/bench_carracing_ued.py \\
        --total-steps 20000 --seeds 0 1 2

Each (algorithm, seed) is a run directory ``ROOT/ALGO-sSEED-STEPS``; one with ``eval.json`` is
complete and skipped, so the comparison is built over sittings (rerun the same command). An
interrupted run resumes from its last checkpoint (every ``--checkpoint-every`` updates; rollouts
restart at each update, so nothing is lost but the unfinished rollout). Checkpoints are not
kept in git; ``config.json``, ``metrics.jsonl``, ``eval.json`` and the plots are.

Scaled to the budget: everything is dcd's (``CarRacingConfig``'s defaults) except the number of
environments (``--num-envs``, dcd 16: the rollout of one update is ``num_envs x 125`` agent
steps) and the buffer, ``8000 x budget / 5.5M`` levels (at least 16), so that the buffer is half
full (replay starts) after the same fraction of training as in dcd's 5.5M-step runs.
Zero-shot curves on CarRacing, Italy, Singapore and Germany (dcd's test tracks, fig. 4.3) every
``--curve-every`` updates; the final table on gymnasium's tracks and the 20 F1 tracks. Scores
for the aggregates: the lap fraction per F1 track. Writes ``ROOT/comparison.json`` and
``ROOT/comparison.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from common import aggregate_markdown, run_grid
from openended.atomic import atomic_write_text
from openended.envs.carracing import STOCK
from openended.ued.carracing_train import CarRacingConfig, CarRacingUEDConfig, train_carracing

ALGOS = ("dr", "plr", "robust-plr")
DCD_STEPS, DCD_BUFFER = 5_500_000, 8000


def config(algo: str, seed: int, args: argparse.Namespace) -> CarRacingConfig:
    buffer = args.buffer_size or max(16, round(DCD_BUFFER * args.total_steps / DCD_STEPS))
    return CarRacingConfig(
        algo=algo,
        seed=seed,
        total_steps=args.total_steps,
        num_envs=args.num_envs,
        eval_episodes=args.eval_episodes,
        eval_max_frames=args.eval_max_frames,
        curve_every=args.curve_every,
        checkpoint_every=args.checkpoint_every,
        render_every_frame=not args.render_last_frame,
        ued=CarRacingUEDConfig(buffer_size=buffer),
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--root", type=Path, default=Path("benchmarks/results/carracing_ued"))
    ap.add_argument("--total-steps", type=int, default=20_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    ap.add_argument("--num-envs", type=int, default=4)
    ap.add_argument(
        "--buffer-size",
        type=int,
        default=0,
        help="level buffer size (default 0: 8000 x total-steps / 5.5M, at least 16). Set it to "
        "hold the buffer of another budget's runs fixed, e.g. for Robust PLR at a larger "
        "budget with as many PPO updates as DR's (use its own --root).",
    )
    ap.add_argument("--eval-episodes", type=int, default=1)
    ap.add_argument("--eval-max-frames", type=int, default=0)
    ap.add_argument("--curve-every", type=int, default=10)
    ap.add_argument("--checkpoint-every", type=int, default=2)
    ap.add_argument(
        "--render-last-frame",
        action="store_true",
        help="render only the last frame of each action repeat (~7x cheaper env steps; "
        "dcd renders all 8). Runs with and without it are different runs: use one per root.",
    )
    ap.add_argument("--no-summary", action="store_true", help="train only (no comparison)")
    args = ap.parse_args()

    def train(algo: str, seed: int, run: Path, resume: bool) -> None:
        train_carracing(config(algo, seed, args), run, progress=False, resume=resume)

    runs = run_grid(args.root, args.algos, args.seeds, args.total_steps, train)
    if runs is None:
        return 130
    if args.no_summary:
        return 0

    tracks = None
    laps: dict[str, np.ndarray] = {}
    rets: dict[str, np.ndarray] = {}
    for algo, dirs in runs.items():
        ev = [json.loads((d / "eval.json").read_text())["levels"] for d in dirs]
        tracks = tracks or [t for t in ev[0] if t != STOCK]
        laps[algo] = np.asarray([[e[t]["lap_fraction"] for t in tracks] for e in ev])
        rets[algo] = np.asarray([[e[t]["return_mean"] for t in [STOCK, *tracks]] for e in ev])
    agg, poi_rows, table = aggregate_markdown(laps, "lap fraction")
    out = {
        "tracks": [STOCK, *tracks],
        "budget_agent_steps": args.total_steps,
        "fraction_of_thesis_steps": args.total_steps / 5_000_000,
        "seeds": args.seeds,
        "score": "lap fraction per F1 track",
        "lap_fraction": {a: v.tolist() for a, v in laps.items()},
        "returns": {a: v.tolist() for a, v in rets.items()},
        "aggregate": agg,
        "probability_of_improvement": poi_rows,
    }
    atomic_write_text(args.root / "comparison.json", json.dumps(out, indent=1))
    lines = [
        f"# CarRacing F1: {', '.join(runs)} at {args.total_steps} agent steps, seeds {args.seeds}",
        "",
    ]
    lines += table
    lines += ["", "Mean return per track (over seeds):", ""]
    lines += ["| track | " + " | ".join(runs) + " |", "|---|" + "---|" * len(runs)]
    for j, t in enumerate([STOCK, *tracks]):
        lines.append(f"| {t} | " + " | ".join(f"{rets[a][:, j].mean():.1f}" for a in runs) + " |")
    atomic_write_text(args.root / "comparison.md", "\n".join(lines) + "\n")
    plot_curves(runs, args.root / "zero_shot_curves.png")
    print("\n".join(lines))
    return 0


def plot_curves(runs: dict[str, list[Path]], out_png: Path) -> None:
    """Fig. 4.3's panels: zero-shot return on CarRacing and three F1 tracks against agent
    steps, mean and standard error over seeds (runs whose curves have the same x)."""
    from openended.evaluate.plots import new_figure, read_metrics, save_figure
    from openended.ued.carracing_train import FIG_TRACKS

    fig = new_figure(4 * len(FIG_TRACKS), 3.2)
    axes = fig.subplots(1, len(FIG_TRACKS))
    for ax, track in zip(axes, FIG_TRACKS):
        key = f"zeroshot/{track}/return"
        for algo, dirs in runs.items():
            curves = []
            for d in dirs:
                m = read_metrics(d / "metrics.jsonl")
                if key in m:
                    ok = np.isfinite(m[key])
                    curves.append((m["env_steps"][ok], m[key][ok]))
            if not curves or len({len(x) for x, _ in curves}) != 1:
                continue
            x, ys = curves[0][0], np.stack([y for _, y in curves])
            mean, se = ys.mean(0), ys.std(0) / np.sqrt(len(ys))
            ax.plot(x, mean, label=algo)
            ax.fill_between(x, mean - se, mean + se, alpha=0.25)
        ax.set_title(track)
        ax.set_xlabel("agent steps")
    axes[0].set_ylabel("zero-shot return")
    axes[0].legend(fontsize=8)
    save_figure(fig, out_png)


if __name__ == "__main__":
    sys.exit(main())

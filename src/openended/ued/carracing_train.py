"""DR, PLR, Robust PLR and ACCEL on CarRacing tracks, with dcd's pixel PPO student.

The thesis' CarRacing experiment (lines 812-830, figs. 4.2-4.3; Jiang et al. 2021, "Replay-
Guided Adversarial Environment Design"). Box2D and pygame run on the host, in gymnasium's
``AsyncVectorEnv`` (one process per environment, so both cores step cars); the policy and the
PPO update are jitted. The level buffer is the shared one (:mod:`openended.ued.buffer`) holding
control-point tracks as 25-float vectors (:meth:`BezierTrack.to_vector`).

The student and its settings are dcd's for this domain (facebookresearch/dcd,
``models/car_racing_models.py``, ``envs/wrappers/car_racing_wrappers.py`` and
``train_scripts/grid_configs/car_racing/cr_*.json``):

- each action is repeated for 8 frames; the observation stacks the last 4 RGB frames
  (96x96x12), scaled to [-1, 1) by x/128 - 1;
- reward shaping in training: +100 when the episode ends (which cancels the -100 for leaving
  the playfield), -0.05 per frame on grass (mean green > 185), and the episode ends when the
  mean reward of the last 100 frames drops to -0.1; returns are normalised by the running
  standard deviation of the discounted return (``normalize_returns``);
- a CNN of six ReLU convolutions (8, 16, 32, 64 channels with stride 2, then 128 and 256 with
  stride 1; kernels 4, 3, 3, 3, 3, 3) to a 256-vector, a 100-unit ReLU actor head giving a Beta
  distribution per action dimension (alpha, beta = 1 + softplus) over [0, 1], mapped to
  [-1, 1] x [0, 1] x [0, 1], and a separate 100-unit critic head;
- PPO: 16 environments x 125 steps per update, 8 epochs of 4 minibatches, lr 3e-4, gamma 0.99,
  GAE lambda 0.9, clip 0.2, no value clipping, no entropy bonus, gradient norm 0.5;
- PLR: positive value loss, proportional ("power") prioritisation with temperature 1,
  staleness 0.7, replay probability 0.5 once the buffer of 8000 is half full.

By default (``ued.curation="per-rollout"``) the curriculum acts per rollout, as dcd's does
(``"per-episode"``, the walker's, is the other option: :mod:`openended.ued.host_curator`): each
rollout is one replay decision; all environments then play either fresh generator levels (DR
tracks, 12 points) or levels sampled from the buffer for ``num_steps`` agent steps (125 x 8
frames = one 1000-frame episode), restarting the same level if an episode ends early. Each level
is scored by the mean of ``max(GAE, 0)`` over its rollout (eq. 4.1) and curated.

- **dr**: every rollout is fresh and trained on.
- **plr**: fresh and replay rollouts are both trained on.
- **robust-plr**: fresh rollouts are only scored (stop-gradient, Algorithm 5).
- **accel**: Robust PLR whose replay rollouts are followed by a scored, untrained rollout on
  their levels after ``num_edits`` editor steps each (:func:`edit_track`).

Episodes that reach their time limit are treated as terminal (dcd bootstraps them). Evaluation is
zero-shot: gymnasium's own random tracks ("CarRacing") and every F1 track, ``eval_episodes``
each, the Beta mean as action, no shaping: the mean gymnasium return and the mean fraction of
the lap's tiles visited.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from openended import driver
from openended.checks import check_integers
from openended.envs import carracing_tracks as T
from openended.envs.carracing import OBS_SHAPE, STOCK
from openended.rl.beta import (  # noqa: F401 (CNN_LAYERS, beta_*: re-exported)
    CNN_LAYERS,
    BetaCNN,
    act,
    beta_entropy,
    beta_log_prob,
    beta_ppo_loss,
)
from openended.rl.gae import gae
from openended.rl.normalise import RunningNorm
from openended.rl.ppo import PPOConfig
from openended.ued.curriculum import EDIT, NEW, REPLAY, Curriculum
from openended.ued.domain import HostDomain
from openended.ued.host_curator import HostCurator, HostCurriculumConfig
from openended.ued.host_ued import (
    HostLearner,
    HostRunConfig,
    HostUEDJob,
    check_host_config,
    host_config,
    host_run_spec,
)
from openended.ued.pictures import write_host_pictures
from openended.ued.published import PUBLISHED_PPO, ppo_config
from openended.ued.scores import positive_value_loss

CARRACING_ALGOS = ("dr", "plr", "robust-plr", "accel")
FIG_TRACKS = ("CarRacing", "Italy", "Singapore", "Germany")  # dcd's test_env_names (fig. 4.3)
ACTION_DIM = 3
ACTION_LOW = np.array([-1.0, 0.0, 0.0], np.float32)
ACTION_HIGH = np.array([1.0, 1.0, 1.0], np.float32)


@dataclass(frozen=True)
class CarRacingUEDConfig(HostCurriculumConfig):
    """The curriculum's settings (``--ued.*``); defaults are dcd's ``cr_robust_plr.json``."""

    buffer_size: int = 8000
    min_fill: float = 0.5
    temperature: float = 1.0
    staleness_coef: float = 0.7
    prioritization: Literal["rank", "proportional"] = "proportional"
    curation: Literal["per-episode", "per-rollout"] = "per-rollout"
    num_points: int = 12
    """Control points of a DR track."""


DCD_PPO = PUBLISHED_PPO["dcd-carracing"]


# dcd's CarRacing runs: its rollout (16 workers x 125 steps), 5M agent steps (its 5M-step
# results), 100-unit actor and critic heads and 5 test episodes per track
@host_config(
    total_steps=5_000_000,
    num_envs=DCD_PPO.num_envs,
    num_steps=DCD_PPO.num_steps,
    hidden=100,
    eval_episodes=5,
)
class CarRacingConfig(HostRunConfig):
    """A CarRacing run (``openended train --env carracing``); ``total_steps`` counts agent
    steps (each ``action_repeat`` frames), as dcd counts them."""

    algo: Literal["dr", "plr", "robust-plr", "accel"] = "robust-plr"
    env: Literal["carracing"] = "carracing"
    action_repeat: int = 8
    frame_stack: int = 4
    render_every_frame: bool = True
    """dcd renders all 8 frames of a repeat (its grass penalty reads each); False renders only
    the last, ~7x faster (see openended.envs.carracing.make_dcd_env)."""
    eval_tracks: tuple[str, ...] = ()
    """Zero-shot tracks ("CarRacing" and F1 names; empty: CarRacing and the 20 F1 tracks)."""
    eval_max_frames: int = 0
    """Cut evaluation episodes at this many frames (0: each track's own episode length)."""
    curve_every: int = 0
    """PPO updates between zero-shot checks on ``FIG_TRACKS`` (fig. 4.3's curves; 0: none)."""
    curve_episodes: int = 1
    ued: CarRacingUEDConfig = field(default_factory=CarRacingUEDConfig)
    ppo: PPOConfig = field(default_factory=lambda: ppo_config("dcd-carracing"))

    def validate(self) -> CarRacingConfig:
        ued = self.ued
        counts = (
            ("action_repeat", self.action_repeat),
            ("frame_stack", self.frame_stack),
            ("curve_episodes", self.curve_episodes),
        )
        check_host_config(self, "carracing", CARRACING_ALGOS, counts)
        check_integers(
            (("eval_max_frames", self.eval_max_frames), ("curve_every", self.curve_every)), 0
        )
        if self.frame_stack != 4:
            raise ValueError(f"frame_stack={self.frame_stack} is invalid: the CNN takes 4 frames")
        if not T.MIN_POINTS <= ued.num_points <= T.MAX_POINTS:
            raise ValueError(
                f"ued.num_points={ued.num_points} is invalid: allowed "
                f"{T.MIN_POINTS}..{T.MAX_POINTS}"
            )
        allowed = (STOCK, *T.f1_names(True))
        unknown = [n for n in self.eval_tracks if n not in allowed]
        if unknown:
            raise ValueError(f"eval_tracks={unknown} is invalid: allowed {', '.join(allowed)}")
        return self


def make_vector_env(cfg: CarRacingConfig) -> Any:
    from functools import partial

    import gymnasium as gym
    from gymnasium.vector import AutoresetMode

    from openended.envs.carracing import make_dcd_env

    # Workers import only openended.envs.carracing (no JAX): spawn starts them fast and safely.
    fns = [
        partial(make_dcd_env, i, cfg.action_repeat, cfg.frame_stack, cfg.render_every_frame)
        for i in range(cfg.num_envs)
    ]
    return gym.vector.AsyncVectorEnv(
        fns, autoreset_mode=AutoresetMode.DISABLED, context="spawn", shared_memory=True
    )


def to_env_action(u: np.ndarray) -> np.ndarray:
    return (u * (ACTION_HIGH - ACTION_LOW) + ACTION_LOW).astype(np.float32)


# -- the curriculum and the learner ---------------------------------------------------------

KIND_NAMES = {NEW: "fresh", REPLAY: "replay", EDIT: "edit"}
KINDS_BY_NAME = {v: k for k, v in KIND_NAMES.items()}


class CarRacingDomain(HostDomain):
    """CarRacing tracks as a host-side domain: Bezier tracks of up to ``MAX_POINTS`` control
    points as 25-float vectors (:meth:`BezierTrack.to_vector`), DR with ``num_points`` points,
    ACCEL's move / add / remove editor, a track's bird's-eye picture, and an episode on a
    held-out track in dcd's wrapper (``action_repeat`` frames an action, ``frame_stack``
    stacked)."""

    name = "carracing"
    vector_size = 1 + 2 * T.MAX_POINTS

    def __init__(self, num_points: int = 12, action_repeat: int = 8, frame_stack: int = 4):
        self.num_points = num_points
        self.action_repeat, self.frame_stack = action_repeat, frame_stack

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return T.sample_dr(rng, self.num_points).to_vector()

    def mutate(self, rng: np.random.Generator, level: np.ndarray, num_edits: int) -> np.ndarray:
        return T.edit_track(rng, T.BezierTrack.from_vector(level), num_edits).to_vector()

    def render(self, level: np.ndarray, tile: int = 8) -> np.ndarray:
        from openended.envs.carracing import render_track

        return render_track(T.BezierTrack.from_vector(np.asarray(level)), tile)

    def episode_frames(
        self, policy: Any, level: str, seed: int, max_frames: int
    ) -> tuple[list[np.ndarray], float]:
        """One GIF frame per agent step (the newest stacked observation, upscaled 2x); the
        policy's output in [0, 1]^3 is mapped to the car's actions (:func:`to_env_action`)."""
        from openended.envs.carracing import make_dcd_env

        env = make_dcd_env(0, self.action_repeat, self.frame_stack, render_every_frame=False)
        obs, _ = env.reset(
            seed=seed, options={"levels": {0: level}, "eval": True, "max_frames": max_frames}
        )
        frames, done = [], False
        while not done:
            obs, _, done, _, _ = env.step(to_env_action(policy(obs)))
            frames.append(np.repeat(np.repeat(obs[..., -3:], 2, axis=0), 2, axis=1))
        env.close()
        return frames, 50 / self.action_repeat


class CarRacingUED(HostLearner):
    def __init__(self, cfg: CarRacingConfig, envs: Any | None = None):
        self.cfg = cfg.validate()
        obs = jnp.zeros((1, *OBS_SHAPE), jnp.uint8)
        self._init_student(cfg, BetaCNN(cfg.hidden), obs, act, beta_ppo_loss)
        self.ret_norm = RunningNorm(1)  # running variance of the discounted return
        self.disc_return = np.zeros(cfg.num_envs)
        self.curriculum = Curriculum.from_config(cfg.algo, cfg.ued)
        self.curator = HostCurator(
            CarRacingDomain(cfg.ued.num_points, cfg.action_repeat, cfg.frame_stack),
            self.curriculum,
            cfg.ued.buffer_size,
            self.rng,
            cfg.ued.num_edits,
        )
        self.envs = envs if envs is not None else make_vector_env(cfg)
        # per-episode curation: each environment's last level if it was replayed (ACCEL edits
        # it next), and the (level, slot, kind) drawn for it when an episode ended on the
        # rollout's last step (to be played first in the next rollout)
        self.env_parents: list[np.ndarray | None] = [None] * cfg.num_envs
        self.env_next: list[tuple[np.ndarray, int, int] | None] = [None] * cfg.num_envs

    def close(self) -> None:
        self.envs.close()

    # -- curriculum ---------------------------------------------------------------------

    def next_level(self, i: int) -> tuple[np.ndarray, int, int]:
        """Per-episode curation: ``(level, buffer slot or -1, kind)`` of environment ``i``'s
        next episode (under ACCEL, after a replayed level's episode its edit)."""
        parents, self.env_parents[i] = self.env_parents[i], None
        parents = None if parents is None else parents[None]
        levels, slots, kind = self.curator.propose(1, self._next_key, parents)
        return levels[0], int(slots[0]), kind

    def _next_levels(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The levels, buffer slots and kinds every environment starts a rollout on."""
        n = self.cfg.num_envs
        if self.cfg.ued.curation == "per-rollout":
            levels, slots, kind = self.curator.propose_rollout(n, self._next_key)
            return levels, np.asarray(slots), np.full(n, kind)
        picks = [self.env_next[i] or self.next_level(i) for i in range(n)]
        self.env_next = [None] * n
        return (
            np.stack([p[0] for p in picks]),
            np.array([p[1] for p in picks]),
            np.array([p[2] for p in picks]),
        )

    # -- one rollout and (maybe) an update ------------------------------------------------

    def iterate(self) -> dict[str, float]:
        """One rollout and, unless the no-gradient rule says otherwise, its PPO update.

        Per rollout, an episode ending early restarts the same level, and each level is scored
        over its environment's whole rollout; per episode, an ended episode's environment
        takes the curator's next level, and each episode (the last ones cut at the rollout's
        end) is scored over its own steps."""
        cfg = self.cfg
        n, t_max = cfg.num_envs, cfg.num_steps
        per_episode = cfg.ued.curation == "per-episode"
        levels, slots, kinds = self._next_levels()
        train = per_episode or self.curriculum.trains(int(kinds[0]))
        t0 = time.perf_counter()
        obs, _ = self.envs.reset(
            seed=[int(s) for s in self.rng.integers(2**31, size=n)],
            options={"levels": {i: levels[i] for i in range(n)}, "eval": False, "max_frames": 0},
        )
        obs_buf = np.zeros((t_max, n, *OBS_SHAPE), np.uint8)
        act_buf = np.zeros((t_max, n, ACTION_DIM), np.float32)
        logp_buf, val_buf, rew_buf = (np.zeros((t_max, n), np.float32) for _ in range(3))
        done_buf = np.zeros((t_max, n), bool)
        ep_returns, ep_laps = [], []
        # per episode: (env, first step, last step, level, buffer slot, kind) of each episode
        episodes: list[tuple[int, int, int, np.ndarray, int, int]] = []
        first = np.zeros(n, int)
        for t in range(t_max):
            u, logp, v = self._policy(obs)
            obs_buf[t], act_buf[t], logp_buf[t], val_buf[t] = obs, u, logp, v
            obs, r, term, _, info = self.envs.step(to_env_action(u))
            self.disc_return = self.disc_return * cfg.ppo.gamma + r
            self.ret_norm.update(self.disc_return[:, None])
            rew_buf[t] = np.clip(r / np.sqrt(self.ret_norm.var[0] + 1e-8), -10, 10)
            done_buf[t] = term
            if term.any():
                ep_returns += list(info["raw_return"][term])
                ep_laps += list(info["lap_fraction"][term])
                self.disc_return[term] = 0.0
                options: dict[str, Any] = {"reset_mask": term}
                if per_episode:  # the ended environments' next levels
                    for i in np.flatnonzero(term):
                        episodes.append((i, first[i], t, levels[i].copy(), slots[i], kinds[i]))
                        self._end_episode(i, slots[i], levels[i])
                        levels[i], slots[i], kinds[i] = self.next_level(i)
                        first[i] = t + 1
                    options["levels"] = {int(i): levels[i] for i in np.flatnonzero(term)}
                # else the same level again from its start (dcd's envs restart their level)
                obs_new, _ = self.envs.reset(options=options)
                obs[term] = obs_new[term]
        _, _, last_v = self._policy(obs)
        adv, targets = gae(rew_buf, val_buf, done_buf, last_v, cfg.ppo.gamma, cfg.ppo.gae_lambda)
        if per_episode:
            for i in range(n):
                if first[i] < t_max:  # an episode in flight, cut at the rollout's end
                    episodes.append((i, first[i], t_max - 1, levels[i], slots[i], kinds[i]))
                    self._end_episode(i, slots[i], levels[i])
                else:  # its next level was drawn as its episode ended on the last step
                    self.env_next[i] = (levels[i].copy(), int(slots[i]), int(kinds[i]))
            pos = np.maximum(np.asarray(adv), 0.0)
            scores = np.array([pos[a : b + 1, i].mean() for i, a, b, *_ in episodes])
            done_levels = np.stack([e[3] for e in episodes])
            self.curator.curate(done_levels, np.array([e[4] for e in episodes]), scores)
            shares = np.bincount([e[5] for e in episodes], minlength=3) / len(episodes)
        else:
            scores = np.asarray(positive_value_loss(adv))
            self.curator.curate_rollout(levels, slots, int(kinds[0]), scores)
            shares = np.eye(3)[int(kinds[0])]
        rollout_s = time.perf_counter() - t0
        row: dict[str, float] = {}
        if train:
            adv, targets = np.asarray(adv), np.asarray(targets)
            row.update(self._train(obs_buf, act_buf, logp_buf, val_buf, adv, targets))
        self.env_steps += t_max * n
        self.updates += 1
        if ep_returns:
            row["train/return"] = float(np.mean(ep_returns))
            row["train/lap_fraction"] = float(np.mean(ep_laps))
            row["train/episodes"] = len(ep_returns)
        row.update(
            {
                "train/score": float(scores.mean()),
                "train/trained": float(train),
                **{f"rollout/{KIND_NAMES[k]}": float(f) for k, f in enumerate(shares) if f},
                "rollout_s": rollout_s,
                "steps_per_s": t_max * n / (time.perf_counter() - t0),
                "buffer/size": int(self.buffer.size),
            }
        )
        return row

    def _end_episode(self, i: int, slot: int, level: np.ndarray) -> None:
        """Per episode: a replayed level's environment edits it next (ACCEL)."""
        self.env_parents[i] = np.array(level) if slot >= 0 else None  # a copy: rows get reused

    # -- evaluation -----------------------------------------------------------------------

    def evaluate(
        self, names: list[str] | None = None, episodes: int | None = None
    ) -> dict[str, dict[str, float]]:
        """Zero-shot mean return and lap fraction per track, episodes spread over the envs."""
        cfg = self.cfg
        names = names or list(cfg.eval_tracks) or [STOCK, *T.f1_names()]
        episodes = episodes or cfg.eval_episodes
        jobs = [(name, e) for name in names for e in range(episodes)]
        results: dict[str, list[tuple[float, float]]] = {name: [] for name in names}
        rng = np.random.default_rng(cfg.seed + 10_000_019)
        n = cfg.num_envs
        for start in range(0, len(jobs), n):
            batch = jobs[start : start + n]
            # Spare envs replay the batch's first job and are ignored.
            names_now = [batch[min(i, len(batch) - 1)][0] for i in range(n)]
            limit = cfg.eval_max_frames or 0
            obs, _ = self.envs.reset(
                seed=[int(s) for s in rng.integers(2**31, size=n)],
                options={"levels": dict(enumerate(names_now)), "eval": True, "max_frames": limit},
            )
            live = np.ones(n, bool)
            live[len(batch) :] = False
            out = np.zeros((n, 2))
            while live.any():
                u, _, _ = jax.device_get(
                    self._act_det(self.state.params, obs, jax.random.PRNGKey(0))
                )
                obs, _, term, _, info = self.envs.step(to_env_action(u))
                for i in np.nonzero(live & term)[0]:
                    out[i] = info["raw_return"][i], info["lap_fraction"][i]
                    live[i] = False
            for i, (name, _) in enumerate(batch):
                results[name].append(tuple(out[i]))
        return {
            name: {
                "return_mean": float(np.mean([r for r, _ in v])),
                "lap_fraction": float(np.mean([f for _, f in v])),
                "solved_rate": float(np.mean([f >= 0.95 for _, f in v])),
                "episodes": len(v),
            }
            for name, v in results.items()
        }

    # -- checkpoints ----------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        return {
            **self._base_state_dict(),
            "ret_norm": (self.ret_norm.mean, self.ret_norm.var, self.ret_norm.count),
            "disc_return": self.disc_return,
            "pending_edits": self.curator.pending,
            "env_parents": self.env_parents,
            "env_next": self.env_next,
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """Exact restore of the student, buffer, normaliser and random streams; rollouts start
        afresh at each update, so no Box2D state is lost."""
        self._load_base_state(d, "carracing")
        self.ret_norm.mean, self.ret_norm.var, self.ret_norm.count = d["ret_norm"]
        self.disc_return = np.asarray(d["disc_return"])
        self.curator.pending = d["pending_edits"]
        none = [None] * self.cfg.num_envs
        self.env_parents = list(d.get("env_parents", none))
        self.env_next = [None if x is None else tuple(x) for x in d.get("env_next", none)]


class CarRacingJob(HostUEDJob):
    """``openended carracing``: one chunk is one rollout and (unless stop-gradient) its PPO
    update; zero-shot curves on fig. 4.3's tracks every ``curve_every`` updates."""

    spec = host_run_spec("carracing", "agent steps")
    trainer_cls = CarRacingUED

    def advance(self, tr: CarRacingUED, limit: int):
        row = tr.iterate()
        row.update({"iteration": tr.updates, "env_steps": tr.env_steps})
        if self.cfg.curve_every and tr.updates % self.cfg.curve_every == 0:
            for name, r in tr.evaluate(list(FIG_TRACKS), self.cfg.curve_episodes).items():
                row[f"zeroshot/{name}/return"] = r["return_mean"]
                row[f"zeroshot/{name}/lap_fraction"] = r["lap_fraction"]
        return tr, row

    postfix_digits = (1, 0)
    score_name = "lap fraction"

    def finish(self, run_dir: Path, tr: CarRacingUED) -> dict[str, Any]:
        from openended.evaluate.stats import summarize_run_eval

        levels = tr.evaluate()
        result = {"env_steps": tr.env_steps, "levels": levels}
        result["aggregate"] = summarize_run_eval(levels, score="lap_fraction")
        write_carracing_plots(run_dir, tr, levels)
        gif_frames = min(400, self.cfg.eval_max_frames or 400)
        domain, policy = tr.curator.domain, tr.act_deterministic
        write_host_pictures(run_dir, domain, tr.buffer, policy, STOCK, tr.cfg.seed, gif_frames)
        tr.close()
        return result


def write_carracing_plots(run_dir: Path, tr: CarRacingUED, levels: dict[str, dict]) -> None:
    """Training curves and the evaluated F1 tracks drawn with their tiles coloured by the lap
    fraction the agent reached (fig. 4.2's tracks, coloured by result)."""
    from openended.evaluate.plots import plot_training_curves, read_metrics

    plots = run_dir / "plots"
    plots.mkdir(exist_ok=True)
    plot_training_curves(read_metrics(run_dir / "metrics.jsonl"), plots / "training.png")
    f1 = [n for n in levels if n != STOCK]
    if f1:
        plot_f1_results(f1, [levels[n]["lap_fraction"] for n in f1], plots / "f1_tracks.png")


def plot_f1_results(names: list[str], fractions: list[float], path: Path) -> None:
    """Each F1 track with the first ``fraction`` of its tiles blue (reached) and the rest grey."""
    from openended.envs.carracing import ROAD, VISITED, render_track
    from openended.envs.maze_render import save_level_gallery

    lap = dict(zip(names, fractions))

    def render(track: T.Track, tile: int) -> np.ndarray:
        # The car drives along increasing tile index from tile 0, so the visited fraction is
        # drawn as the first tiles (tiles skipped by cutting a corner are not told apart).
        n_tiles = len(track.centre_line())
        reach = int(round(lap[track.name] * n_tiles))
        return render_track(track, tile, [VISITED] * reach + [ROAD] * (n_tiles - reach))

    titles = [f"{n}: {f:.0%}" for n, f in zip(names, fractions)]
    save_level_gallery(
        [T.f1_track(n) for n in names], titles, path, ncols=7, tile=12, render=render
    )


def train_carracing(
    cfg: CarRacingConfig, out: str | Path, progress: bool = False, resume: bool = False
) -> Path:
    """A CarRacing run directory through the run driver (``resume=True`` continues it)."""
    return driver.run(CarRacingJob(cfg), out, resume, progress).run_dir

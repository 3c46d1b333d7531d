"""Typed configuration for training runs. Every field is settable from the CLI (tyro)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from openended.rl.ppo import PPOConfig

ALGOS = ("dr", "plr", "robust-plr", "accel", "paired", "minimax")
TEACHER_ALGOS = ("paired", "minimax")
ENVS = ("maze", "lava")
SCORES = ("pvl", "maxmc", "regret")
GENERATORS = ("dr", "empty")
EDIT_CRITERIA = ("easy", "batch")
EDITORS = ("random", "learned", "none")
PRIORITIZATIONS = ("rank", "proportional")
NETWORKS = ("lstm", "mlp")
LSTM_CELLS = ("hoisted-vjp", "hoisted", "fused", "flax", "flax-optimized")


@dataclass(frozen=True)
class UEDConfig:
    """Curriculum settings (thesis table B.7; staleness as in JaxUED)."""

    replay_prob: float = 0.8
    """Probability of a replay step once the buffer is filled past ``min_fill``."""
    buffer_size: int = 4000
    score: Literal["pvl", "maxmc", "regret"] = "pvl"
    """pvl: positive value loss (eq. 4.1); maxmc; regret: exact optimal return minus return."""
    prioritization: Literal["rank", "proportional"] = "rank"
    temperature: float = 0.3
    staleness_coef: float = 0.3
    min_fill: float = 0.5
    """Replay only once this fraction of the buffer is filled."""
    generator: Literal["dr", "empty"] = "dr"
    """Level generator for new levels: dr (uniform number of walls in [0, max_walls]) or empty."""
    max_walls: int = 60
    """DR's most obstacles: walls (maze) or lava tiles (lava); PAIRED's teacher's wall budget."""
    num_edits: int = 5
    edit_criterion: Literal["easy", "batch"] = "easy"
    """easy: edit the replayed levels with the highest return minus score; batch: edit them all."""
    num_edit_parents: int = 4
    """Under "easy", how many of the replayed levels are edited (each gets several children)."""
    editor: Literal["random", "learned", "none"] = "random"
    """ACCEL's editor (table B.4): random edits; a learned editor (a PPO policy paid the child's
    score); or none, i.e. fresh generator levels in place of the edited ones."""
    editor_hidden: int = 64
    editor_ent_coef: float = 0.01


@dataclass(frozen=True)
class PAIREDConfig:
    """The level-building teacher of PAIRED and the minimax adversary (thesis B.3.2, dcd).

    The teacher places ``ued.max_walls`` walls plus the goal and the agent, one cell a step;
    it is an LSTM PPO agent trained with ``ppo`` except for the fields below.
    """

    placement: Literal["first", "last"] = "first"
    """first: goal, agent, then walls (PAIRED, dcd); last: walls, then goal and agent (B.3.2)."""
    antagonist: Literal["max", "mean"] = "max"
    """PAIRED's antagonist return: best (dcd) or mean of its completed episodes."""
    teacher_hidden: int = 256
    teacher_ent_coef: float = 0.0
    noise_dim: int = 16
    """Size of the random vector the teacher sees, so one policy proposes varied levels."""


@dataclass(frozen=True)
class TrainConfig:
    """One training run: an algorithm, an environment and a budget."""

    algo: Literal["dr", "plr", "robust-plr", "accel", "paired", "minimax"] = "accel"
    env: Literal["maze", "lava"] = "maze"
    """maze: the partially observable maze; lava: MiniHack-style lava grids (8 moves)."""
    total_steps: int = 10_000_000
    """Environment steps, counting every rollout (training, exploratory and editing)."""
    seed: int = 0
    num_envs: int = 32
    num_steps: int = 256
    maze_size: int = 13
    """Side of the level's interior (mazes and lava grids alike)."""
    max_episode_steps: int = 250
    network: Literal["lstm", "mlp"] = "lstm"
    hidden_size: int = 256
    lstm_cell: Literal["hoisted-vjp", "hoisted", "fused", "flax", "flax-optimized"] = "hoisted"
    log_every: int = 10
    """Training steps per jitted chunk; one metrics line per chunk."""
    checkpoint_every: int = 10
    """Chunks between checkpoints."""
    eval_episodes: int = 10
    """Zero-shot episodes per suite level at the end of the run."""
    eval_suite: tuple[str, ...] = ()
    """Suite levels to evaluate on (empty: the default suite)."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    ued: UEDConfig = field(default_factory=UEDConfig)
    paired: PAIREDConfig = field(default_factory=PAIREDConfig)

    @property
    def steps_per_iteration(self) -> int:
        """Student env steps per training step: PAIRED's antagonist plays as much as the
        protagonist, so it counts twice; the teacher's design steps are not env steps."""
        students = 2 if self.algo == "paired" else 1
        return students * self.num_envs * self.num_steps

    @property
    def num_iterations(self) -> int:
        return -(-self.total_steps // self.steps_per_iteration)

    def validate(self) -> TrainConfig:
        def bad(name: str, value: Any, allowed: str) -> ValueError:
            return ValueError(f"{name}={value!r} is invalid: allowed {allowed}")

        choices = [
            ("algo", self.algo, ALGOS),
            ("env", self.env, ENVS),
            ("paired.placement", self.paired.placement, ("first", "last")),
            ("paired.antagonist", self.paired.antagonist, ("max", "mean")),
            ("network", self.network, NETWORKS),
            ("lstm_cell", self.lstm_cell, LSTM_CELLS),
            ("ued.score", self.ued.score, SCORES),
            ("ued.generator", self.ued.generator, GENERATORS),
            ("ued.edit_criterion", self.ued.edit_criterion, EDIT_CRITERIA),
            ("ued.editor", self.ued.editor, EDITORS),
            ("ued.prioritization", self.ued.prioritization, PRIORITIZATIONS),
        ]
        for name, value, allowed in choices:
            if value not in allowed:
                raise bad(name, value, " | ".join(allowed))
        ints = [
            ("total_steps", self.total_steps, 1),
            ("num_envs", self.num_envs, 1),
            ("num_steps", self.num_steps, 1),
            ("maze_size", self.maze_size, 3),
            ("max_episode_steps", self.max_episode_steps, 1),
            ("hidden_size", self.hidden_size, 1),
            ("log_every", self.log_every, 1),
            ("checkpoint_every", self.checkpoint_every, 1),
            ("eval_episodes", self.eval_episodes, 1),
            ("ued.buffer_size", self.ued.buffer_size, 1),
            ("ued.num_edits", self.ued.num_edits, 1),
            ("ued.num_edit_parents", self.ued.num_edit_parents, 1),
            ("paired.teacher_hidden", self.paired.teacher_hidden, 1),
            ("ued.editor_hidden", self.ued.editor_hidden, 1),
            ("paired.noise_dim", self.paired.noise_dim, 0),
        ]
        for name, value, low in ints:
            if not isinstance(value, int) or value < low:
                raise bad(name, value, f"an integer >= {low}")
        max_walls = self.maze_size**2 - 2
        if not 0 <= self.ued.max_walls <= max_walls:
            raise bad(
                "ued.max_walls",
                self.ued.max_walls,
                f"0..{max_walls} for maze_size {self.maze_size}",
            )
        for name, value in [
            ("ued.replay_prob", self.ued.replay_prob),
            ("ued.staleness_coef", self.ued.staleness_coef),
            ("ued.min_fill", self.ued.min_fill),
        ]:
            if not 0.0 <= value <= 1.0:
                raise bad(name, value, "a number in [0, 1]")
        if not self.ued.editor_ent_coef >= 0:
            raise bad("ued.editor_ent_coef", self.ued.editor_ent_coef, "a number >= 0")
        if not self.paired.teacher_ent_coef >= 0:
            raise bad("paired.teacher_ent_coef", self.paired.teacher_ent_coef, "a number >= 0")
        if not self.ued.temperature > 0:
            raise bad("ued.temperature", self.ued.temperature, "a number > 0")
        if self.ued.num_edit_parents > self.num_envs:
            raise bad(
                "ued.num_edit_parents",
                self.ued.num_edit_parents,
                f"at most num_envs={self.num_envs}",
            )
        if self.algo not in ("dr", *TEACHER_ALGOS) and self.ued.buffer_size < self.num_envs:
            raise bad("ued.buffer_size", self.ued.buffer_size, f">= num_envs={self.num_envs}")
        if self.env != "maze" and self.algo in TEACHER_ALGOS:
            raise bad("algo", self.algo, f"dr | plr | robust-plr | accel on env {self.env!r}")
        if self.env == "lava":
            from openended.envs.lava import LAVA_SUITE as SUITE

            ALIASES: dict[str, str] = {}
        else:
            from openended.envs.maze_suite import ALIASES, SUITE

        unknown = [n for n in self.eval_suite if n not in SUITE and n not in ALIASES]
        if unknown:
            raise bad("eval_suite", unknown, f"names from {sorted(SUITE)}")
        self.ppo.validate(self.num_envs)
        return self


def config_to_dict(cfg: Any) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def config_from_dict(d: dict[str, Any]) -> TrainConfig:
    """Rebuild a config from ``config.json``; unknown keys are an error that names them."""
    d = dict(d)
    sub = {"ppo": PPOConfig, "ued": UEDConfig, "paired": PAIREDConfig}
    kwargs: dict[str, Any] = {}
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"unknown config keys {sorted(unknown)}; known: {sorted(known)}")
    for k, v in d.items():
        if k in sub:
            fields = {f.name for f in dataclasses.fields(sub[k])}
            extra = set(v) - fields
            if extra:
                raise ValueError(
                    f"unknown config keys {sorted(extra)} in {k!r}; known: {sorted(fields)}"
                )
            kwargs[k] = sub[k](**v)
        elif k == "eval_suite":
            kwargs[k] = tuple(v)
        else:
            kwargs[k] = v
    return TrainConfig(**kwargs)

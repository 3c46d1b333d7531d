"""Typed configuration for training runs. Every field is settable from the CLI (tyro)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from openended.rl.ppo import PPOConfig
from openended.ued.published import preset_fields

ALGOS = ("dr", "plr", "robust-plr", "accel", "paired", "minimax")
TEACHER_ALGOS = ("paired", "minimax")
ENVS = ("maze", "lava")
"""The built-in jittable domains; :func:`openended.ued.domain.register_domain` adds more."""
SCORES = ("pvl", "maxmc", "regret")
GENERATORS = ("dr", "empty", "fixed")
EDIT_CRITERIA = ("easy", "batch")
EDITORS = ("random", "learned", "none")
PRIORITIZATIONS = ("rank", "proportional")
NETWORKS = ("lstm", "mlp")
LSTM_CELLS = ("hoisted-vjp", "hoisted", "fused", "flax", "flax-optimized")
MAZE_ACTIONS = (3, 7)  # ours (turn left, turn right, forward); MiniGrid's full set
DEFAULT_TOTAL_STEPS = 10_000_000


@dataclass(frozen=True)
class UEDConfig:
    """Curriculum settings: the values table B.7 shares across algorithms (the presets in
    :data:`PRESETS` set the per-algorithm ones)."""

    replay_prob: float = 0.8
    """Probability of a replay step once the buffer is filled past ``min_fill`` (B.7: ACCEL
    0.8, Robust PLR 0.5)."""
    buffer_size: int = 4000
    score: Literal["pvl", "maxmc", "regret"] = "pvl"
    """pvl: positive value loss (eq. 4.1); maxmc; regret: exact optimal return minus return."""
    prioritization: Literal["rank", "proportional"] = "rank"
    temperature: float = 0.3
    staleness_coef: float = 0.5
    min_fill: float = 0.5
    """Replay only once this fraction of the buffer is filled."""
    refresh_duplicates: bool = True
    """A new or edited level identical to a buffered one refreshes that slot's score and
    staleness (dcd, JaxUED) instead of being dropped."""
    generator: Literal["dr", "empty", "fixed"] = "dr"
    """New levels: dr (a uniform number of walls in [0, max_walls], placed without replacement),
    empty (ACCEL's empty rooms), or fixed (max_walls cells drawn with replacement: JaxUED's and
    minimax's generator; mazes only)."""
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
    env: str = "maze"
    """A registered domain (:mod:`openended.ued.domain`): maze, the partially observable maze;
    lava, MiniHack-style lava grids (8 moves); or one added with ``register_domain``."""
    total_steps: int | None = None
    """Budget in environment steps, counting every rollout (training, exploratory, editing);
    10M when neither budget is given."""
    total_updates: int | None = None
    """Budget in student PPO updates, as the thesis compares methods (20k in table B.6); the run
    stops at exactly this many. Give this or ``total_steps``, not both."""
    preset: Literal["thesis", "jaxued", "minimax", "custom"] = "custom"
    """The published configuration the defaults came from (see :data:`PRESETS`): ``openended
    train`` applies ``--preset`` (default thesis) before every other flag; in Python use
    :meth:`TrainConfig.from_preset`. custom: the dataclass defaults (table B.7's shared values)."""
    seed: int = 0
    seeds: tuple[int, ...] = ()
    """Train these seeds in one jitted program (``--seeds 0 1 2``): the whole train state gets a
    leading seed axis, and ``--out`` holds one run directory per seed (``seed-0/``, ...) plus a
    ``summary/`` of them (:mod:`openended.ued.seed_group`). Empty: one run of ``seed``."""
    num_envs: int = 32
    num_steps: int = 256
    maze_size: int = 13
    """Side of the level's interior (mazes and lava grids alike)."""
    max_episode_steps: int = 250
    maze_actions: int = 3
    """The maze student's actions: 3 (turn left, turn right, forward) or 7, MiniGrid's set as
    JaxUED, minimax and dcd give it (pickup, drop, toggle and done as well, which do nothing in
    a maze but take a step: a uniform policy moves forward 1/7 of the time, not 1/3). The
    thesis, jaxued and minimax presets set 7 (the authors' code, which produced the thesis'
    maze numbers, has 7; the thesis names no action set); 3 here, so a config.json written
    before this field existed loads as it trained. Mazes only (3 on any other env)."""
    network: Literal["lstm", "mlp"] = "lstm"
    hidden_size: int = 256
    lstm_cell: Literal["hoisted-vjp", "hoisted", "fused", "flax", "flax-optimized"] = "hoisted"
    shard_envs: bool = True
    """With several local devices, split the environment batch across them (data parallel;
    gradients all-reduced). No effect on one device."""
    log_every: int = 10
    """Training steps per jitted chunk; one metrics line per chunk."""
    checkpoint_every: int = 10
    """Chunks between checkpoints."""
    eval_episodes: int = 10
    """Zero-shot episodes per suite level at the end of the run."""
    eval_suite: tuple[str, ...] = ()
    """Suite levels to evaluate on (empty: the default suite)."""
    curve_every: int = 100
    """Learning curves: zero-shot solved rate on the eval suite every this many PPO updates (and
    at update 0 and at the end), ``curve_episodes`` episodes per level; 0 turns them off."""
    curve_episodes: int = 4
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
    def budget_field(self) -> str:
        return "total_updates" if self.total_updates is not None else "total_steps"

    @property
    def env_step_budget(self) -> int:
        return DEFAULT_TOTAL_STEPS if self.total_steps is None else self.total_steps

    @property
    def num_iterations(self) -> int:
        """Training steps of an env-step budget (an update budget has no fixed number)."""
        return -(-self.env_step_budget // self.steps_per_iteration)

    @classmethod
    def from_preset(cls, preset: str = "thesis", **fields: Any) -> TrainConfig:
        """A config with ``preset``'s values for ``fields["algo"]`` (default accel) on
        ``fields["env"]`` (default maze), then ``fields`` on top (nested as
        ``ppo=PPOConfig(...)`` or ``ppo__lr=3e-4``)."""
        algo, env = fields.get("algo", cls.algo), fields.get("env", cls.env)
        return replace_fields(apply_preset(cls(algo=algo, env=env), preset), **fields)

    def validate(self, check_env: bool = True) -> TrainConfig:
        """Every field's allowed values, or a ValueError naming the field, the value and what is
        allowed. ``check_env=False`` leaves out what depends on the domain (a domain passed as an
        instance is checked by the trainer)."""

        def bad(name: str, value: Any, allowed: str) -> ValueError:
            return ValueError(f"{name}={value!r} is invalid: allowed {allowed}")

        choices = [
            ("algo", self.algo, ALGOS),
            ("paired.placement", self.paired.placement, ("first", "last")),
            ("paired.antagonist", self.paired.antagonist, ("max", "mean")),
            ("network", self.network, NETWORKS),
            ("lstm_cell", self.lstm_cell, LSTM_CELLS),
            ("ued.score", self.ued.score, SCORES),
            ("ued.generator", self.ued.generator, GENERATORS),
            ("ued.edit_criterion", self.ued.edit_criterion, EDIT_CRITERIA),
            ("ued.editor", self.ued.editor, EDITORS),
            ("ued.prioritization", self.ued.prioritization, PRIORITIZATIONS),
            ("preset", self.preset, (*PRESETS, "custom")),
        ]
        for name, value, allowed in choices:
            if value not in allowed:
                raise bad(name, value, " | ".join(allowed))
        if self.seeds:
            bad_seeds = [s for s in self.seeds if not isinstance(s, int) or s < 0]
            if bad_seeds or len(set(self.seeds)) != len(self.seeds):
                raise bad("seeds", list(self.seeds), "distinct integers >= 0")
            if self.seed not in (0, self.seeds[0]):
                raise ValueError(
                    f"seed={self.seed} and seeds={list(self.seeds)} are both given: a group "
                    "trains the seeds of --seeds (give one of them)"
                )
        if self.total_steps is not None and self.total_updates is not None:
            raise ValueError(
                f"total_steps={self.total_steps} and total_updates={self.total_updates} are both "
                "given: the budget is one of them (env steps or PPO updates)"
            )
        ints = [
            ("total_steps", self.env_step_budget, 1),
            ("total_updates", 1 if self.total_updates is None else self.total_updates, 1),
            ("curve_every", self.curve_every, 0),
            ("curve_episodes", self.curve_episodes, 1),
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
        if self.maze_actions not in MAZE_ACTIONS:
            raise bad("maze_actions", self.maze_actions, " | ".join(map(str, MAZE_ACTIONS)))
        if self.env != "maze" and self.maze_actions != MAZE_ACTIONS[0]:
            raise bad("maze_actions", self.maze_actions, f"3 on env {self.env!r} (mazes only)")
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
        if check_env:
            from openended.ued.domain import domain_factory

            factory = domain_factory(self.env)
            generators = getattr(factory, "generators", GENERATORS)
            if self.ued.generator not in generators:
                allowed = f"{' | '.join(generators)} on env {self.env!r}"
                raise bad("ued.generator", self.ued.generator, allowed)
            suite = getattr(factory, "heldout", None)
            if suite is not None:
                known = {*suite.levels, *suite.aliases}
                unknown = [n for n in self.eval_suite if n not in known]
                if unknown:
                    raise bad("eval_suite", unknown, f"names from {sorted(suite.levels)}")
        if self.ppo.bptt_chunk and self.num_steps % self.ppo.bptt_chunk:
            raise bad(
                "ppo.bptt_chunk",
                self.ppo.bptt_chunk,
                f"0 or a divisor of num_steps={self.num_steps}",
            )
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
        elif k in ("eval_suite", "seeds"):
            kwargs[k] = tuple(v)
        else:
            kwargs[k] = v
    return TrainConfig(**kwargs)


# -- presets: published configurations, per algorithm -------------------------------------------
#
# Each preset maps an algorithm to the fields it sets ("ppo__lr" is ``ppo.lr``); "*" applies to
# every algorithm the preset defines, the algorithm's own entry on top. Sources:
# - thesis: table B.7 (MiniGrid column; line ~2355 of the thesis text). Robust PLR's replay rate
#   0.5 and ACCEL's 0.8; ACCEL starts from empty rooms (the thesis' main maze result); the table
#   lists no separate PLR column, so PLR takes Robust PLR's values. DR places U{0..60} walls.
#   The student has MiniGrid's 7 actions (maze_actions=7): the table and the text name no action
#   set, the text's maze is "based on MiniGrid", and the authors' code that produced the
#   published maze numbers (dcd; minimax for its JAX reimplementation) gives the student
#   MiniGrid's action space, pickup / drop / toggle / done doing nothing in a maze. The 3-action
#   student (turn left, turn right, forward) stays available as maze_actions=3, and is what runs
#   made before 2026-12-24 trained with (their config.json loads as 3).
# - jaxued: the defaults of JaxUED's examples/maze_plr.py (and maze_dr.py): GAE 0.98, entropy
#   1e-3, MaxMC, staleness 0.3, lr annealed per update over 30k updates, 25 walls drawn with
#   replacement, ACCEL edits the whole replayed batch with 5 edits, MiniGrid's 7 actions (its
#   maze's action space: 4 of them do nothing). Its PLR and ACCEL are robust (no gradient on new
#   or edited levels: exploratory_grad_updates defaults to off), so its maze_plr.py is our
#   robust-plr.
# - minimax: facebookresearch/minimax src/minimax/config/configs/maze/{dr,plr,accel}.json: DR at
#   lr 1e-4 and discount 0.995; PLR/ACCEL at lr 3e-4, discount 0.999, entropy 0, MaxMC (both
#   robust: no gradient on new levels); 60 walls drawn with replacement (ACCEL: 0, empty rooms,
#   and 20 edits of the whole batch); MiniGrid's 7 actions (its maze's action_set).
# maze_actions is a maze field (MAZE_ONLY): on any other env a preset leaves it at 3.
_PPO_B7 = preset_fields("thesis-b7")  # ppo__* and the rollout shape (ued/published.py)
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "thesis": {
        "*": dict(
            **_PPO_B7,
            ued__buffer_size=4000,
            ued__score="pvl",
            ued__prioritization="rank",
            ued__temperature=0.3,
            ued__staleness_coef=0.5,
            ued__generator="dr",
            ued__max_walls=60,
            ued__editor="random",
            ued__edit_criterion="easy",
            ued__num_edits=5,
            maze_actions=7,
        ),
        "dr": {},
        "plr": dict(ued__replay_prob=0.5),
        "robust-plr": dict(ued__replay_prob=0.5),
        "accel": dict(ued__replay_prob=0.8, ued__generator="empty"),
        "paired": {},
        "minimax": {},
    },
    "jaxued": {
        "*": {
            **_PPO_B7,
            "ppo__anneal_lr": True,
            "ppo__anneal_updates": 30_000,
            "ppo__gae_lambda": 0.98,
            "ppo__ent_coef": 1e-3,
            "ued__buffer_size": 4000,
            "ued__score": "maxmc",
            "ued__prioritization": "rank",
            "ued__temperature": 0.3,
            "ued__staleness_coef": 0.3,
            "ued__min_fill": 0.5,
            "ued__replay_prob": 0.8,
            "ued__generator": "fixed",
            "ued__max_walls": 25,
            "maze_actions": 7,
        },
        "dr": {},
        "plr": {},
        "robust-plr": {},
        "accel": dict(ued__editor="random", ued__edit_criterion="batch", ued__num_edits=5),
    },
    "minimax": {
        "*": {
            **_PPO_B7,
            "ppo__gae_lambda": 0.98,
            "ued__buffer_size": 4000,
            "ued__score": "maxmc",
            "ued__prioritization": "rank",
            "ued__temperature": 0.3,
            "ued__min_fill": 0.5,
            "ued__generator": "fixed",
            "ued__max_walls": 60,
            "maze_actions": 7,
        },
        "dr": dict(ppo__ent_coef=1e-3),
        "plr": dict(ppo__lr=3e-4, ppo__gamma=0.999, ued__replay_prob=0.5, ued__staleness_coef=0.3),
        "robust-plr": dict(
            ppo__lr=3e-4, ppo__gamma=0.999, ued__replay_prob=0.5, ued__staleness_coef=0.3
        ),
        "accel": {
            "ppo__lr": 3e-4,
            "ppo__gamma": 0.999,
            "ued__replay_prob": 0.8,
            "ued__staleness_coef": 0.5,
            "ued__max_walls": 0,
            "ued__editor": "random",
            "ued__edit_criterion": "batch",
            "ued__num_edits": 20,
        },
    },
}


def preset_values(preset: str, algo: str) -> dict[str, Any]:
    """The fields ``preset`` sets for ``algo`` (dotted names), or a clear error."""
    if preset not in PRESETS:
        raise ValueError(f"preset={preset!r} is invalid: allowed {' | '.join(PRESETS)} | custom")
    table = PRESETS[preset]
    if algo not in table:
        algos = " | ".join(a for a in table if a != "*")
        raise ValueError(f"preset {preset!r} has no values for algo={algo!r}: it defines {algos}")
    values = {**table["*"], **table[algo]}
    return {k.replace("__", "."): v for k, v in values.items()}


# Preset fields that only the maze has: another env keeps their dataclass default (validate()
# refuses anything else there), so one preset serves lava, MiniGrid and a user's domain too.
MAZE_ONLY = ("maze_actions",)


def apply_preset(cfg: TrainConfig, preset: str) -> TrainConfig:
    """``cfg`` with ``preset``'s values for ``cfg.algo`` (the :data:`MAZE_ONLY` ones only when
    ``cfg.env`` is the maze) and ``preset`` recorded."""
    if preset == "custom":
        return dataclasses.replace(cfg, preset="custom")
    values = preset_values(preset, cfg.algo)
    if cfg.env != "maze":
        values = {k: v for k, v in values.items() if k not in MAZE_ONLY}
    return replace_fields(
        cfg, preset=preset, **{k.replace(".", "__"): v for k, v in values.items()}
    )


def preset_table() -> str:
    """Every preset's values per algorithm, for ``--help``."""

    def item(k: str, v: Any) -> str:
        return f"{k.replace('__', '.')}={v}" + (" (maze only)" if k in MAZE_ONLY else "")

    lines = []
    for name, table in PRESETS.items():
        lines.append(f"\n{name}:")
        lines.append("  all: " + ", ".join(item(k, v) for k, v in table["*"].items()))
        for algo, values in table.items():
            if algo != "*" and values:
                lines.append(f"  {algo}: " + ", ".join(item(k, v) for k, v in values.items()))
    return "\n".join(lines)


def replace_fields(cfg: Any, **kw: Any) -> Any:
    """``dataclasses.replace`` that also accepts ``ppo__lr=...`` style nested keys."""
    top: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for k, v in kw.items():
        if "__" in k:
            a, b = k.split("__", 1)
            nested.setdefault(a, {})[b] = v
        else:
            top[k] = v
    for a, sub in nested.items():
        top[a] = dataclasses.replace(top.get(a, getattr(cfg, a)), **sub)
    return dataclasses.replace(cfg, **top)

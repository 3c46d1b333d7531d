"""DvD-TD3 (thesis sec. 5.3.4, lemma 7): M TD3 actors sharing one replay buffer, their actor
loss augmented with the log det diversity of their behavioural embeddings on the batch states.

Every environment step each of the M actors acts in its own copy of the environment (the data
budget is split between the policies) and all transitions go to one shared buffer. Each agent
keeps its own twin critic, trained by TD3 on batches from the shared buffer. The actors are
updated jointly (every `policy_delay` critic steps):

    L(actor_1..M) = sum_m -E_batch Q_m(s, pi_m(s)) - lam * log det K(phi(pi_1), ..., phi(pi_M)),

where phi(pi_m) are the actions of pi_m on the first `num_embed_states` states of the batch and
K the RBF kernel of DvD-ES; the gradient of log det K flows through autodiff (lemma 7). With
lam = 0 this is M independent TD3 agents with a shared buffer, the baseline.

The task is the deceptive point maze with a dense reward, -distance to the goal per step
(terminal, reward 0 from then on, once the goal is reached): greedy value learning is drawn into
the cup under the wall.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from openended.diversity import dvd
from openended.envs import point_maze as pm
from openended.rl import replay
from openended.rl.td3 import TD3, TD3Config, TD3State, Transition


@dataclass(frozen=True)
class DvDTD3Config:
    num_agents: int = 5
    lam: float = 0.5
    """Weight of the log det diversity term; 0 gives plain TD3 with the same actors."""
    num_embed_states: int = 20
    length_scale: float = 1.0
    embed_zscore: bool = True
    total_steps: int = 20_000
    """Environment steps per agent."""
    warmup_steps: int = 1_000
    buffer_size: int = 100_000
    start_noise: float = 0.05
    td3: TD3Config = dataclasses.field(
        default_factory=lambda: TD3Config(hidden=(64, 64), batch_size=128)
    )
    seed: int = 0

    def __post_init__(self) -> None:
        if self.num_agents < 1 or self.num_embed_states < 1:
            raise ValueError("num_agents and num_embed_states must be >= 1")
        if self.lam < 0:
            raise ValueError(f"lam must be >= 0, got {self.lam}")
        if self.lam > 0 and self.num_agents < 2:
            raise ValueError("diversity needs num_agents >= 2")
        if self.num_embed_states > self.td3.batch_size:
            raise ValueError(
                f"num_embed_states ({self.num_embed_states}) must be <= batch_size "
                f"({self.td3.batch_size}): the embedding states come from the batch"
            )


@struct.dataclass
class DvDTD3State:
    agents: TD3State  # leaves stacked over agents
    env: pm.PointState  # [M]
    buffer: replay.ReplayBuffer
    key: jax.Array
    ep_return: jax.Array  # [M] running
    last_return: jax.Array  # [M] of the last finished episode
    reached: jax.Array  # [M] ever reached the goal while training
    step: jax.Array


def dense_reward(env: pm.PointMaze, state: pm.PointState) -> jax.Array:
    return jnp.where(state.done, 0.0, -jnp.linalg.norm(state.pos - env.goal))


class DvDTD3:
    def __init__(self, cfg: DvDTD3Config, env: pm.PointMaze | None = None):
        self.cfg = cfg
        self.env = env or pm.PointMaze()
        self.td3 = TD3(cfg.td3, self.env.obs_dim, self.env.action_dim)
        self.run = jax.jit(self._run, static_argnums=1)
        self.evaluate = jax.jit(self._evaluate)

    def _reset_env(self, key: jax.Array) -> pm.PointState:
        s = pm.reset(self.env)
        return s._replace(pos=s.pos + self.cfg.start_noise * jax.random.normal(key, (2,)))

    def init(self, key: jax.Array) -> DvDTD3State:
        m = self.cfg.num_agents
        k_agents, k_env, key = jax.random.split(key, 3)
        agents = jax.vmap(self.td3.init)(jax.random.split(k_agents, m))
        example = Transition(
            obs=jnp.zeros(2),
            action=jnp.zeros(2),
            reward=jnp.float32(0),
            next_obs=jnp.zeros(2),
            done=jnp.float32(0),
        )
        return DvDTD3State(
            agents=agents,
            env=jax.vmap(self._reset_env)(jax.random.split(k_env, m)),
            buffer=replay.replay_init(example, self.cfg.buffer_size),
            key=key,
            ep_return=jnp.zeros(m),
            last_return=jnp.full(m, jnp.nan),
            reached=jnp.zeros(m, bool),
            step=jnp.int32(0),
        )

    def embeddings(self, actors: Any, states: jax.Array) -> jax.Array:
        return dvd.embed(self.td3.act, actors, states)

    def log_diversity(self, emb: jax.Array) -> jax.Array:
        scale = self.cfg.length_scale * jnp.sqrt(emb.shape[-1])
        return dvd.log_diversity(emb, scale, self.cfg.embed_zscore)

    def _update(self, agents: TD3State, batch: Transition, key: jax.Array):
        cfg = self.cfg
        keys = jax.random.split(key, cfg.num_agents)
        agents, c_loss = jax.vmap(self.td3.critic_update, in_axes=(0, None, 0))(agents, batch, keys)
        embed_states = batch.obs[: cfg.num_embed_states]

        def joint_loss(actors):
            q = jax.vmap(lambda a, c: self.td3.q_value(c, a, batch.obs).mean())(
                actors, agents.critic
            )
            div = self.log_diversity(self.embeddings(actors, embed_states)) if cfg.lam else 0.0
            return -q.sum() - cfg.lam * div, div

        def do_actor(agents):
            (loss, div), g = jax.value_and_grad(joint_loss, has_aux=True)(agents.actor)
            agents = jax.vmap(self.td3.apply_actor_grad)(agents, g)
            return jax.vmap(self.td3.soft_update)(agents), jnp.float32(div)

        agents, div = jax.lax.cond(
            agents.updates[0] % cfg.td3.policy_delay == 0,
            do_actor,
            lambda a: (a, jnp.float32(jnp.nan)),
            agents,
        )
        return agents, {"critic_loss": c_loss.mean(), "log_div_batch": div}

    def _env_step(self, s: DvDTD3State, _):
        cfg = self.cfg
        key, k_act, k_rand, k_batch, k_upd, k_reset = jax.random.split(s.key, 6)
        m = cfg.num_agents
        obs = s.env.pos
        explore = jax.vmap(self.td3.explore)(jax.random.split(k_act, m), s.agents.actor, obs)
        rand = jax.random.uniform(k_rand, (m, 2), minval=-1.0, maxval=1.0)
        action = jnp.where(s.step < cfg.warmup_steps, rand, explore)
        nxt = jax.vmap(lambda st, a: pm.step(self.env, st, a))(s.env, action)
        reward = jax.vmap(lambda st: dense_reward(self.env, st))(s.env)
        reward = jnp.where(nxt.done & ~s.env.done, 0.0, reward)
        trans = Transition(
            obs=obs,
            action=action,
            reward=reward,
            next_obs=nxt.pos,
            done=nxt.done.astype(jnp.float32),
        )
        buffer = replay.replay_add(s.buffer, trans)
        ep_end = nxt.done | (nxt.t >= self.env.horizon)
        ep_return = s.ep_return + reward
        last_return = jnp.where(ep_end, ep_return, s.last_return)
        fresh = jax.vmap(self._reset_env)(jax.random.split(k_reset, m))
        env = jax.tree.map(
            lambda f, n: jnp.where(ep_end.reshape(-1, *([1] * (n.ndim - 1))), f, n), fresh, nxt
        )

        def learn(agents):
            batch = replay.replay_sample(k_batch, buffer, cfg.td3.batch_size)
            return self._update(agents, batch, k_upd)

        def skip(agents):
            return agents, {
                "critic_loss": jnp.float32(jnp.nan),
                "log_div_batch": jnp.float32(jnp.nan),
            }

        agents, metrics = jax.lax.cond(s.step >= cfg.warmup_steps, learn, skip, s.agents)
        new = DvDTD3State(
            agents=agents,
            env=env,
            buffer=buffer,
            key=key,
            ep_return=jnp.where(ep_end, 0.0, ep_return),
            last_return=last_return,
            reached=s.reached | nxt.done,
            step=s.step + 1,
        )
        return new, {**metrics, "train_return": jnp.nanmean(last_return)}

    def _run(self, state: DvDTD3State, steps: int):
        return jax.lax.scan(self._env_step, state, None, length=steps)

    def _evaluate(self, state: DvDTD3State, probe_states: jax.Array) -> dict[str, jax.Array]:
        """Deterministic episode per actor: return (sum of dense rewards), goal, diversity."""

        def episode(actor):
            def body(st, _):
                nxt = pm.step(self.env, st, self.td3.act(actor, st.pos))
                return nxt, (dense_reward(self.env, st) * (~(nxt.done & ~st.done)), nxt.pos)

            s0 = pm.reset(self.env)
            final, (rew, pos) = jax.lax.scan(body, s0, None, length=self.env.horizon)
            return rew.sum(), final.done, jnp.concatenate([s0.pos[None], pos])

        ret, reached, pos = jax.vmap(episode)(state.agents.actor)
        emb = self.embeddings(state.agents.actor, probe_states)
        scale = self.cfg.length_scale * jnp.sqrt(emb.shape[-1])
        return {
            "returns": ret,
            "return_mean": ret.mean(),
            "return_max": ret.max(),
            "reached_any": reached.any(),
            "reached_frac": reached.mean(),
            "diversity": dvd.diversity(emb, scale, self.cfg.embed_zscore),
            "positions": pos,
        }


def probe_states(key: jax.Array, n: int = 20) -> jax.Array:
    """Fixed states, uniform over the arena, on which the populations' diversity is compared."""
    return jax.random.uniform(key, (n, 2), minval=-1.0, maxval=1.0)

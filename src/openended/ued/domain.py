"""The public ``Domain`` protocol: what a curriculum needs to know about a family of levels.

A *domain* is an underspecified environment plus the ways to make its levels. The curricula of
chapter 4 (DR, PLR, Robust PLR, ACCEL) are written against it, so they run unchanged on any
domain that implements it, including one a user writes in a single file
(``examples/custom_domain.py``)::

    from openended.ued.domain import Domain, HeldOutSuite, register_domain

    class MyGrid(Domain):
        name = "mygrid"
        ...

    register_domain("mygrid", MyGrid)          # then TrainConfig(env="mygrid") works
    UEDTrainer(cfg, domain=MyGrid(cfg))        # or pass an instance, unregistered

A domain has two kinds of members:

- **required**: ``env`` and ``env_params`` (a gymnax-style environment: ``reset_to_level(key,
  level, params) -> (obs, state)`` and ``step(key, state, action, params) -> (obs, state,
  reward, done, info)``, every method jittable, ``info["solved"]`` a bool), ``encoder`` and
  ``num_actions`` (the student's :class:`~openended.rl.networks.ActorCritic` encoder: ``maze``,
  ``grid`` or ``flat``), and ``sample(key, n)``, the domain-randomisation generator.
- **optional**, each with what is lost without it: ``mutate(key, levels, num_edits)``, ACCEL's
  random editor (without it: no ACCEL with ``ued.editor="random"``); ``measures(levels)``, the
  per-level numbers the buffer stores (without them: no ``complexity/*`` metrics; without the
  ``optimal_return`` measure no ``ued.score="regret"``); ``heldout``, the zero-shot suite (without
  it: no evaluation, no learning curves); ``render(level, tile)``, an RGB picture of a level
  (without it: no buffer gallery).

A domain declares an optional member by defining it and nothing else: the library asks
``domain.provides("mutate")`` (likewise ``"render"``), which is True where the class overrides
the base's refusal: a run that needs a missing member (ACCEL's editor) is refused before
it starts, and one that only draws with it (the gallery) goes without.

A domain whose environment is a Python simulator (Box2D: CarRacing, BipedalWalker) cannot run
inside a jitted step: it subclasses :class:`HostDomain` instead, whose levels are numpy vectors
and whose generator and editor take a numpy ``Generator``; the host curator
(:mod:`openended.ued.host_curator`) runs the same curriculum over it. Its optional ``render``
(a level's picture: the buffer gallery) and ``episode_frames`` (the student on a held-out level:
the episode GIF) are drawn by the same code as the jitted domains' (:mod:`openended.ued.pictures`);
``provides`` answers for them the same way.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from openended.ued.heldout import (  # noqa: F401 (HeldOutEntry, HeldOutLevel: the protocol's)
    HeldOutEntry,
    HeldOutLevel,
    HeldOutSuite,
    evaluate_heldout,
    heldout_solved_rates,
)

SHORTEST_PATH = "shortest_path"
"""The measure holding a level's shortest path length (-1: unsolvable)."""
OPTIMAL_RETURN = "optimal_return"
"""The measure holding a level's exact optimal return (needed by ``ued.score="regret"``)."""


class _OptionalMembers:
    """``provides(member)``, shared by both bases: a domain declares an optional member by
    defining it; the library asks ``provides`` instead of calling it and catching the refusal."""

    optional: ClassVar[tuple[str, ...]] = ()
    """The members a subclass may leave out (each base's refusal stands in for them)."""

    @classmethod
    def provides(cls, member: str) -> bool:
        """Whether the domain defines the optional ``member`` rather than inheriting the base
        class's refusal (a domain that decides per instance overrides this)."""
        if member not in cls.optional:
            raise ValueError(f"member={member!r} is invalid: allowed {' | '.join(cls.optional)}")
        # The base whose refusal it is: the first class, from the root, that defines it.
        base = next(b for b in reversed(cls.__mro__) if member in vars(b))
        return getattr(cls, member) is not getattr(base, member)


class Domain(_OptionalMembers):
    """Base class of a jittable domain; subclasses set the required members (see the module
    docstring) and override the optional ones they have. The constructor takes the run's
    :class:`~openended.ued.config.TrainConfig`, so a domain can read ``maze_size``,
    ``max_episode_steps``, ``ued.max_walls`` or ``ued.generator``."""

    name: ClassVar[str] = "domain"
    host_side: ClassVar[bool] = False
    """True for a domain backed by a Python simulator (see :class:`HostDomain`)."""
    encoder: ClassVar[str] = "flat"
    num_actions: ClassVar[int] = 0
    measure_names: ClassVar[tuple[str, ...]] = ()
    """The keys :meth:`measures` returns, each stored per level in the buffer."""
    generators: ClassVar[tuple[str, ...]] = ("dr", "empty")
    """The values of ``ued.generator`` the domain's :meth:`sample` understands."""
    heldout: ClassVar[HeldOutSuite | None] = None
    env: Any = None
    env_params: Any = None
    optional: ClassVar[tuple[str, ...]] = ("mutate", "render")

    def __init__(self, cfg: Any):
        self.cfg = cfg

    # -- required ---------------------------------------------------------------------------

    def sample(self, key: jax.Array, n: int) -> Any:
        """``n`` levels from the generator (DR), batched along a leading axis; jittable."""
        raise NotImplementedError(f"domain {self.name!r} must define sample(key, n)")

    # -- optional ---------------------------------------------------------------------------

    def mutate(self, key: jax.Array, levels: Any, num_edits: int) -> Any:
        """ACCEL's editor: each of the batched ``levels`` after ``num_edits`` random edits."""
        raise NotImplementedError(
            f"domain {self.name!r} has no mutate(key, levels, num_edits): ACCEL needs one "
            "(or ued.editor='none')"
        )

    def measures(self, levels: Any) -> dict[str, jax.Array]:
        """Per-level numbers (``f32[n]`` each, keys :attr:`measure_names`) the buffer stores and
        the metrics average; ``shortest_path`` and ``optimal_return`` have fixed meanings."""
        return {}

    def render(self, level: Any, tile: int = 16) -> np.ndarray:
        """An RGB ``uint8[H, W, 3]`` picture of one (unbatched) level, for the gallery."""
        raise NotImplementedError(f"domain {self.name!r} has no render(level, tile)")

    def empty_levels(self, n: int) -> Any:
        """``n`` placeholder levels with the generator's shapes and dtypes (all zeros)."""
        shapes = jax.eval_shape(lambda k: self.sample(k, n), jax.random.PRNGKey(0))
        return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

    @property
    def counts(self) -> tuple[str, ...]:
        """The measures other than shortest path and optimal return (obstacle counts, ...)."""
        return tuple(k for k in self.measure_names if k not in (SHORTEST_PATH, OPTIMAL_RETURN))

    # -- evaluation (generic over :attr:`heldout`) ------------------------------------------

    def evaluate(self, net: Any, params: Any, key: jax.Array, names: Any, episodes: int) -> dict:
        """Zero-shot solved rate, return and length per held-out level."""
        return evaluate_heldout(self._suite(), net, params, key, names, episodes)

    def curve(self, net: Any, params: Any, key: jax.Array, names: Any, episodes: int) -> dict:
        """Solved rate per held-out level, batched by horizon (the learning curves)."""
        return heldout_solved_rates(self._suite(), net, params, key, names, episodes)

    def _suite(self) -> HeldOutSuite:
        if self.heldout is None:
            raise ValueError(f"domain {self.name!r} has no held-out suite to evaluate on")
        return self.heldout


class HostDomain(_OptionalMembers):
    """A family of levels whose environment runs on the host (a Python simulator such as
    Box2D), so it cannot step inside a jitted function. Levels are numpy vectors of
    ``vector_size`` floats (what the shared level buffer stores); the generator and the editor
    draw from a numpy ``Generator``. The trainer owns the simulators; the host curator
    (:class:`openended.ued.host_curator.HostCurator`) decides which level each one plays."""

    name: ClassVar[str] = "host"
    host_side: ClassVar[bool] = True
    vector_size: ClassVar[int] = 0
    optional: ClassVar[tuple[str, ...]] = ("mutate", "render", "episode_frames")

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """One level from the generator, as its vector."""
        raise NotImplementedError(f"host domain {self.name!r} must define sample(rng)")

    def sample_start(self, rng: np.random.Generator) -> np.ndarray:
        """ACCEL's starting levels (default: the generator's)."""
        return self.sample(rng)

    def mutate(self, rng: np.random.Generator, level: np.ndarray, num_edits: int) -> np.ndarray:
        """One level after ``num_edits`` random edits (ACCEL)."""
        raise NotImplementedError(f"host domain {self.name!r} has no mutate(rng, level, n)")

    # -- optional: pictures (:mod:`openended.ued.pictures`) ---------------------------------

    def render(self, level: np.ndarray, tile: int = 8) -> np.ndarray:
        """An RGB ``uint8[H, W, 3]`` picture of one level vector (without it: no buffer
        gallery)."""
        raise NotImplementedError(f"host domain {self.name!r} has no render(level, tile)")

    def episode_frames(
        self,
        policy: Callable[[np.ndarray], np.ndarray],
        level: str,
        seed: int,
        max_frames: int,
    ) -> tuple[list[np.ndarray], float]:
        """``(frames, fps)``: the student (``policy(obs) -> action``) playing the held-out
        ``level`` for up to ``max_frames`` simulator frames (without it: no episode GIF)."""
        raise NotImplementedError(f"host domain {self.name!r} records no episodes")


# -- the registry -----------------------------------------------------------------------------

DomainFactory = Callable[[Any], Domain]

_REGISTRY: dict[str, DomainFactory | str] = {
    "maze": "openended.ued.domains:MazeDomain",
    "lava": "openended.ued.domains:LavaDomain",
    "minigrid-fourrooms": "openended.ued.minigrid_domain:FourRoomsDomain",
    "minigrid-multiroom": "openended.ued.minigrid_domain:MultiRoomDomain",
}
HOST_DOMAINS: dict[str, str] = {
    "carracing": "openended.ued.carracing_train:CarRacingDomain",
    "bipedalwalker": "openended.ued.walker_train:WalkerDomain",
}
"""The host-side domains of chapter 4, each trained by its own host loop (``openended train
--env carracing|bipedalwalker``); the names are not jittable domains."""


def _load(ref: DomainFactory | str) -> DomainFactory:
    if isinstance(ref, str):
        module, attr = ref.split(":")
        return getattr(importlib.import_module(module), attr)
    return ref


def register_domain(name: str, factory: DomainFactory, replace: bool = False) -> None:
    """Make ``TrainConfig(env=name)`` build ``factory(cfg)`` (a :class:`Domain` subclass or any
    callable returning one). Registering a taken name is refused unless ``replace``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"domain name={name!r} is invalid: allowed a non-empty string")
    if name in HOST_DOMAINS:
        raise ValueError(f"domain name {name!r} is taken by a host-side domain")
    if name in _REGISTRY and not replace:
        raise ValueError(f"domain {name!r} is already registered; pass replace=True to replace it")
    if not callable(factory):
        raise ValueError(f"domain factory for {name!r} is {factory!r}: allowed a callable")
    _REGISTRY[name] = factory


def domain_names() -> tuple[str, ...]:
    """The registered jittable domains (what ``TrainConfig.env`` accepts)."""
    return tuple(_REGISTRY)


def domain_factory(name: str) -> DomainFactory:
    """The factory registered as ``name``, or a ValueError naming the allowed ones."""
    if name not in _REGISTRY:
        host = name in HOST_DOMAINS
        extra = f" (host-side {name!r}: openended train --env {name})" if host else ""
        raise ValueError(f"env={name!r} is invalid: allowed {' | '.join(_REGISTRY)}{extra}")
    return _load(_REGISTRY[name])


def make_domain(cfg: Any) -> Domain:
    """The domain ``cfg.env`` names, built for ``cfg``."""
    domain = domain_factory(cfg.env)(cfg)
    if getattr(domain, "host_side", False):
        raise ValueError(f"env={cfg.env!r} is host-side; the jitted trainer needs a Domain")
    return domain

"""The binary-tree MDP of thesis fig. 5.4 and the 2-D loss surface of fig. 5.3.

Tree: the agent starts at the root and picks left or right at each of `depth` levels; the leaf
it reaches pays -1 or +10. The policy is tabular, one logit per internal node (heap order: node
i has children 2i+1 (left) and 2i+2 (right)), p(left | node) = sigmoid(theta_node). The loss is
minus the expected return, sum over leaves of P(reach leaf) * reward, exactly as the thesis.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

NEG_REWARD, POS_REWARD = -1.0, 10.0


def n_nodes(depth: int) -> int:
    return 2**depth - 1


def random_tree(rng: np.random.Generator, depth: int, p_positive: float = 0.5) -> np.ndarray:
    """Leaf rewards [2^depth] in {-1, 10}, each +10 with probability p_positive (at least one)."""
    if depth < 1:
        raise ValueError(f"tree depth must be >= 1, got {depth}")
    if not 0.0 < p_positive <= 1.0:
        raise ValueError(f"p_positive must be in (0, 1], got {p_positive}")
    pos = rng.random(2**depth) < p_positive
    if not pos.any():
        pos[rng.integers(2**depth)] = True
    return np.where(pos, POS_REWARD, NEG_REWARD).astype(np.float32)


def leaf_probs(theta: jax.Array, depth: int) -> jax.Array:
    """P(reach each leaf) [2^depth] under the sigmoid policy, leaves left to right."""
    probs = jnp.ones((1,), theta.dtype)
    for level in range(depth):
        p_left = jax.nn.sigmoid(theta[2**level - 1 : 2 ** (level + 1) - 1])
        probs = jnp.stack([probs * p_left, probs * (1.0 - p_left)], axis=-1).reshape(-1)
    return probs


def expected_return(theta: jax.Array, rewards: jax.Array) -> jax.Array:
    depth = int(np.log2(rewards.shape[0]))
    return leaf_probs(theta, depth) @ rewards


def tree_loss_fn(theta: jax.Array, rewards: jax.Array) -> jax.Array:
    """L(theta; rewards) = -E[return]: pass the rewards as an argument to share compilations."""
    return -expected_return(theta, rewards)


def tree_loss(rewards: jax.Array):
    """The loss L(theta) = -E[return] of a tree, as a function of the flat logits."""
    rewards = jnp.asarray(rewards, jnp.float32)
    return lambda theta: -expected_return(theta, rewards)


def policy_entropy(theta: jax.Array) -> jax.Array:
    """Sum over nodes of the entropy of pi(. | node) (the thesis' H(pi_theta(a)))."""
    log_p = jax.nn.log_sigmoid(theta)
    log_q = jax.nn.log_sigmoid(-theta)
    return -jnp.sum(jnp.exp(log_p) * log_p + jnp.exp(log_q) * log_q)


def reached_leaf(theta: jax.Array, depth: int) -> jax.Array:
    """The most probable leaf of a policy. For logging only: a diffuse policy's most probable
    leaf can have probability 0.02, so this is not what counts as finding it (see
    `positive_leaves_found`)."""
    return jnp.argmax(leaf_probs(theta, depth))


FOUND_THRESHOLD = 0.5
"""A leaf counts as found by a policy that reaches it with at least this probability."""


def _check_threshold(threshold: float) -> None:
    # Above 0.5 at most one leaf per policy can pass; below it a policy could "find" several
    # leaves at once without solving the task, which is the lenient reading this replaces.
    if not 0.5 <= threshold <= 1.0:
        raise ValueError(
            f"the found-leaf threshold must be in [0.5, 1] (a policy reaching a leaf with "
            f"at least that probability solves the task), got {threshold}"
        )


def leaves_found(thetas, depth: int, threshold: float = FOUND_THRESHOLD) -> np.ndarray:
    """Per policy, the leaf it reaches with probability >= `threshold`, or -1 if none.

    `thetas` is [n, 2^depth - 1] (or one policy). With threshold >= 0.5 at most one leaf can
    pass, so each policy finds at most one leaf: a solution is a policy that solves the task."""
    _check_threshold(threshold)
    thetas = jnp.asarray(np.asarray(thetas, np.float32).reshape(-1, n_nodes(depth)))
    if thetas.shape[0] == 0:
        return np.zeros((0,), np.int64)
    probs = jax.vmap(lambda t: leaf_probs(t, depth))(thetas)
    best = np.asarray(jnp.argmax(probs, axis=1))
    top = np.asarray(jnp.max(probs, axis=1))
    return np.where(top >= threshold, best, -1).astype(np.int64)


def positive_leaves_found(
    thetas, rewards: np.ndarray, threshold: float = FOUND_THRESHOLD
) -> tuple[int, int]:
    """(distinct positive leaves some policy in `thetas` reaches with probability at least
    `threshold`, positive leaves in the tree)."""
    depth = int(np.log2(rewards.shape[0]))
    leaves = leaves_found(thetas, depth, threshold)
    found = {int(i) for i in leaves if i >= 0 and rewards[int(i)] > 0}
    return len(found), int((rewards > 0).sum())


# -- fig. 5.3 ------------------------------------------------------------------------------

SURFACE_COUPLING = 1.0


def surface_loss(theta: jax.Array) -> jax.Array:
    """A 2-D surface like fig. 5.3: a maximum at the origin with Hessian diag(-4, -1).

    L = x^4 - 2 x^2 - y^2 / 2 + y^4 / 100 + x^2 y^2. The steep direction x leads to the local
    minima (+-1, 0) with L = -1; the shallow direction y leads to the global minima (0, +-5) with
    L = -6.25. Gradient descent from near the origin follows the steep direction and stops at the
    local minima; Ridge Rider's four rides (both eigenvectors, both signs) find all four.
    """
    x, y = theta[0], theta[1]
    return x**4 - 2 * x**2 - 0.5 * y**2 + 0.01 * y**4 + SURFACE_COUPLING * x**2 * y**2


SURFACE_LOCAL_MINIMA = np.array([[1.0, 0.0], [-1.0, 0.0]], np.float32)
SURFACE_GLOBAL_MINIMA = np.array([[0.0, 5.0], [0.0, -5.0]], np.float32)

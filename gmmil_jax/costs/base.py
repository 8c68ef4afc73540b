"""The reward-slot interface and the true-reward learners (used to train experts)."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class CostLearner:
    """Three pure functions, like optax's ``GradientTransformation``:

    - ``init(key, expert_data, first_batch) -> state``: ``expert_data`` is a
      ``data.ExpertData`` (or None), ``first_batch`` a ``Transition`` from the initial
      policy (GMMIL's σ₁ is measured on it).
    - ``reward(state, batch, weights=None) -> (rewards [T, B], metrics)``: the reward
      TRPO maximises. ``weights [T, B]`` are the importance weights π_θ/π_0 of the
      k-th update on one batch (None or ones on the first).
    - ``update(state, batch) -> (state, metrics)``: after the policy step(s).

    ``metrics`` are dicts of scalars, logged every iteration.
    """

    init: Callable[..., Any]
    reward: Callable[..., tuple[jax.Array, dict[str, jax.Array]]]
    update: Callable[[Any, Any], tuple[Any, dict[str, jax.Array]]]
    name: str = "cost"


def true_reward() -> CostLearner:
    """The task reward itself (no imitation): ``reward = batch.reward``."""

    def init(key, expert_data, first_batch):
        del key, expert_data, first_batch
        return jnp.zeros((), jnp.float32)

    def reward(state, batch, weights=None):
        del state, weights
        return batch.reward, {}

    def update(state, batch):
        del batch
        return state, {}

    return CostLearner(init, reward, update, name="true-reward")


def shaped_true_reward(potential: Callable[[jax.Array], jax.Array], gamma: float) -> CostLearner:
    """Task reward plus potential-based shaping (Ng, Harada & Russell 1999).

    r'(s, a, s') = r + γ (1 − terminated) Φ(s') − Φ(s), with Φ(terminal) = 0. The shaping
    telescopes along an episode, so the optimal policy of the true reward is unchanged;
    it only makes a sparse reward (MountainCar's) dense enough for TRPO from scratch.
    ``s'`` is the observation reached before any auto-reset (``batch.next_obs``).
    """

    def reward(state, batch, weights=None):
        del state, weights
        nxt = (1.0 - batch.terminated) * potential(batch.next_obs)
        return batch.reward + gamma * nxt - potential(batch.obs), {}

    return dataclasses.replace(true_reward(), reward=reward, name="true-reward+shaping")

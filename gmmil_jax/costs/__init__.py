"""Cost learners: the one pluggable reward slot of the trainer.

Every learner is a ``CostLearner`` of three pure functions (like optax's
``GradientTransformation``); the trainer calls them without knowing which one runs:

- ``init(key, expert_data, first_batch) -> state``
- ``reward(state, batch) -> rewards [T, B]``   (the reward TRPO maximises)
- ``update(state, batch) -> (state, metrics)``  (after the policy step)

``batch`` is a ``gmmil_jax.rollout.Transition`` of time-major ``[T, B, ...]`` arrays.
``true_reward()`` passes the task's own reward through: it trains experts.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp

__all__ = ["CostLearner", "true_reward", "make"]


@dataclasses.dataclass(frozen=True)
class CostLearner:
    """The reward slot: ``init``, ``reward``, ``update`` (see the module docstring)."""

    init: Callable[[jax.Array, Any, Any], Any]
    reward: Callable[[Any, Any], jax.Array]
    update: Callable[[Any, Any], tuple[Any, dict[str, jax.Array]]]
    name: str = "cost"
    uses_expert_data: bool = True


def true_reward() -> CostLearner:
    """The task reward itself (no imitation): ``reward = batch.reward``."""

    def init(key, expert_data, first_batch):
        del key, expert_data, first_batch
        return jnp.zeros((), jnp.float32)

    def reward(state, batch):
        del state
        return batch.reward

    def update(state, batch):
        del batch
        return state, {}

    return CostLearner(init, reward, update, name="true-reward", uses_expert_data=False)


def make(algo: str, **kwargs: Any) -> CostLearner:
    """The cost learner called ``algo``."""
    factories = {"true-reward": true_reward}
    if algo not in factories:
        raise ValueError(f"unknown algorithm '{algo}'; known: {', '.join(sorted(factories))}")
    return factories[algo](**kwargs)

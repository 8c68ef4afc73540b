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

__all__ = ["CostLearner", "true_reward", "shaped_true_reward", "from_config", "ALGORITHMS"]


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


def shaped_true_reward(potential: Callable[[jax.Array], jax.Array], gamma: float) -> CostLearner:
    """Task reward plus potential-based shaping (Ng, Harada & Russell 1999).

    r'(s, a, s') = r + γ (1 − terminated) Φ(s') − Φ(s), with Φ(terminal) = 0. The shaping
    telescopes along an episode, so the optimal policy of the true reward is unchanged;
    it only makes a sparse reward (MountainCar's) dense enough for TRPO from scratch.
    ``s'`` is the observation reached before any auto-reset (``batch.next_obs``).
    """
    base = true_reward()

    def reward(state, batch):
        del state
        nxt = (1.0 - batch.terminated) * potential(batch.next_obs)
        return batch.reward + gamma * nxt - potential(batch.obs)

    return dataclasses.replace(base, reward=reward, name="true-reward+shaping")


ALGORITHMS = ("true-reward",)


def from_config(config: Any) -> CostLearner:
    """The cost learner a ``TrainConfig`` names (``config.algo``, ``config.shaping``)."""
    if config.algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm '{config.algo}'; known: {', '.join(ALGORITHMS)}")
    if config.shaping is not None:
        from gmmil_jax.envs.classic import POTENTIALS

        if config.shaping not in POTENTIALS:
            raise ValueError(
                f"unknown shaping '{config.shaping}'; known: {', '.join(sorted(POTENTIALS))}"
            )
        return shaped_true_reward(POTENTIALS[config.shaping], config.gamma)
    return true_reward()

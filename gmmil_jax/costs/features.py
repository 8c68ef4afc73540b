"""State-action features shared by the cost learners, and the reward-sign rule.

x = standardise([s, a]) with the expert's mean and std, where discrete actions are
one-hot (hyperparameters.md: "Features x = standardised [s, a] … Discrete actions are
one-hot"). The same standardisation is applied to policy and expert samples.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gmmil_jax.envs.base import TaskSpec
from gmmil_jax.networks import ObsStats


def raw_features(spec: TaskSpec, obs: jax.Array, actions: jax.Array) -> jax.Array:
    """[s, a] ``[..., obs_dim + act_dim]``; a discrete action becomes its one-hot vector."""
    if spec.discrete:
        a = jax.nn.one_hot(actions, spec.action_dim, dtype=obs.dtype)
    else:
        a = actions.astype(obs.dtype)
    return jnp.concatenate([obs, a], axis=-1)


def weighted_stats(x: jax.Array, weights: jax.Array, min_std: float = 1e-3) -> ObsStats:
    """Mean and std of rows ``x [M, D]`` weighted by ``weights [M]``.

    A feature that is constant in the expert data gets std 1 rather than a tiny one, so
    policy samples that differ there are not blown up.
    """
    w = weights / jnp.sum(weights)
    mean = w @ x
    std = jnp.sqrt(w @ (x - mean) ** 2)
    return ObsStats(mean, jnp.where(std < min_std, 1.0, std))


def shift_offset(reward: jax.Array, ends_on: str) -> jax.Array:
    """The constant ``sign_shift`` adds to a batch's rewards ``[...]``: −min r on tasks that
    end on failure, −max r on tasks that end on success, 0 on tasks that never end early.
    (Also the offset at which pairs outside the batch would be paid, e.g. a probe's.)"""
    if ends_on == "failure":
        return -jnp.min(reward)
    if ends_on == "success":
        return -jnp.max(reward)
    return jnp.zeros((), reward.dtype)


def sign_shift(reward: jax.Array, ends_on: str) -> jax.Array:
    """Shift a learned reward by its batch extreme so that ending an episode early is not
    attractive where the expert would not end it (hyperparameters.md, tasks.md):

    ≥ 0 on tasks that end on failure (r − min r), ≤ 0 on tasks that end on success
    (r − max r), unchanged on tasks that never end early.
    """
    shifted = reward + shift_offset(reward, ends_on)
    # The clamp makes the sign exact: XLA may recompute r for the min and the
    # subtraction with an ulp of difference.
    if ends_on == "failure":
        return jnp.maximum(shifted, 0.0)
    if ends_on == "success":
        return jnp.minimum(shifted, 0.0)
    return reward

"""FEM and GTAL: linear costs on fixed features (Abbeel & Ng 2004; Syed & Schapire 2007),
in the gradient-based form of Ho, Gupta & Ermon (2016).

Features φ(s, a) = [x, (0.01·x)², 1] with x = standardise([s, a]) (discrete actions
one-hot; hyperparameters.md). With μ_E the expert's mean feature and μ_π the policy
batch's, the cost class decides the reward weights:

- FEM (ℓ2 ball):  w = (μ_E − μ_π) / ‖μ_E − μ_π‖,   r = φ·w
- GTAL (simplex over [φ, −φ]): all weight on i* = argmax_i (μ_E − μ_π)_i, r = φ̃_{i*}

Both rewards are shifted by a running extreme so they stay ≥ 0 on tasks that end on
failure and ≤ 0 on tasks that end on success (the running minimum / maximum of r).
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from gmmil_jax.costs.base import CostLearner
from gmmil_jax.costs.features import raw_features, weighted_stats
from gmmil_jax.envs.base import TaskSpec
from gmmil_jax.networks import ObsStats, standardize


@flax.struct.dataclass
class LinearState:
    feature_stats: ObsStats
    expert_mean: jax.Array
    """μ_E ``[F]`` (F doubled for GTAL)."""
    shift: jax.Array
    """Running minimum (failure tasks) or maximum (success tasks) of the raw reward."""


def linear_features(
    spec: TaskSpec, stats: ObsStats, obs: jax.Array, actions: jax.Array, doubled: bool
):
    """φ ``[N, F]`` = [x, (0.01 x)², 1]; GTAL's doubled class uses [φ, −φ]."""
    raw = raw_features(spec, obs, actions)
    x = standardize(raw.reshape(-1, raw.shape[-1]), stats)
    phi = jnp.concatenate([x, (0.01 * x) ** 2, jnp.ones_like(x[:, :1])], axis=-1)
    return jnp.concatenate([phi, -phi], axis=-1) if doubled else phi


def make_linear(spec: TaskSpec, kind: str) -> CostLearner:
    if kind not in ("fem", "gtal"):
        raise ValueError(f"unknown linear cost class '{kind}'")
    doubled = kind == "gtal"

    def init(key, expert, first_batch):
        del key, first_batch
        raw = raw_features(spec, expert.obs, expert.actions)
        stats = weighted_stats(raw, expert.weights)
        phi = linear_features(spec, stats, expert.obs, expert.actions, doubled)
        mu_e = (expert.weights / jnp.sum(expert.weights)) @ phi
        start = jnp.float32(jnp.inf if spec.ends_on == "failure" else -jnp.inf)
        return LinearState(stats, mu_e, start)

    def raw_reward(state, batch):
        phi = linear_features(spec, state.feature_stats, batch.obs, batch.action, doubled)
        gap = state.expert_mean - jnp.mean(phi, axis=0)
        if doubled:
            w = jax.nn.one_hot(jnp.argmax(gap), gap.shape[0], dtype=phi.dtype)
        else:
            w = gap / jnp.maximum(jnp.linalg.norm(gap), 1e-12)
        return (phi @ w).reshape(batch.reward.shape), jnp.linalg.norm(gap)

    def running_shift(state, r):
        if spec.ends_on == "failure":
            return jnp.minimum(state.shift, jnp.min(r))
        if spec.ends_on == "success":
            return jnp.maximum(state.shift, jnp.max(r))
        return jnp.float32(0.0)

    def reward(state, batch, weights=None):
        del weights
        r, gap = raw_reward(state, batch)
        shifted = r - running_shift(state, r)
        if spec.ends_on == "failure":
            shifted = jnp.maximum(shifted, 0.0)
        elif spec.ends_on == "success":
            shifted = jnp.minimum(shifted, 0.0)
        return shifted, dict(feature_gap=gap)

    def update(state, batch):
        r, _ = raw_reward(state, batch)
        return state.replace(shift=running_shift(state, r)), {}

    return CostLearner(init, reward, update, name=kind)

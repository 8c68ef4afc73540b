"""FEM and GTAL: linear costs on fixed features (Abbeel & Ng 2004; Syed & Schapire 2007),
in the gradient-based form of Ho, Gupta & Ermon (2016), with the cost class of GAIL's
released code (``LinearReward``).

Features φ(s, a) ``[F]`` (``linear_features``):

- discrete actions, ``features="blocked"`` (the released class): x = standardise(s) with
  the expert's observation statistics, f(s) = [x, (0.01·x)²], placed in the block of the
  taken action, φ = [0, …, f(s), …, 0, 1] (F = 2·obs_dim·A + 1): a separate linear
  function of s per action, able to express state-action interactions;
- discrete actions, ``features="additive"`` (this package's class before): x =
  standardise([s, onehot(a)]), φ = [x, (0.01·x)², 1]; a reward additive in s and a;
- continuous actions (both): x = standardise([s, a]), φ = [x, (0.01·x)², 1].

GTAL's simplex class doubles them, φ̃ = [φ, −φ]. With μ_E the expert's mean feature and
μ_π that of a policy batch, the weights that reward batch i are fitted on batch i − 1
(random before the first fit, as released):

- FEM (ℓ2 ball): w = (μ_E − μ_π) / (‖μ_E − μ_π‖ + 1e-8); initially a random unit vector;
- GTAL (simplex): w = e_{i*}, i* = argmax_i (μ_E − μ_π)_i; initially a random i*;

and r = φ·w / F. The shift is a running bound b that starts at 0 and takes in every
reward computed: b ← min(b, min r) on tasks that end on failure, so r − b ≥ 0;
b ← max(b, max r) on tasks that end on success, r − b ≤ 0; no shift on tasks that never
end early. As released, the bound takes in the batch's rewards under the old weights
(the policy step) and under the new ones (their value fit).
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from gmmil_jax.config import LinearConfig
from gmmil_jax.costs.base import CostLearner
from gmmil_jax.costs.features import raw_features, weighted_stats
from gmmil_jax.envs.base import TaskSpec
from gmmil_jax.networks import ObsStats, standardize


@flax.struct.dataclass
class LinearState:
    feature_stats: ObsStats
    """Standardisation of s (blocked) or of [s, a]: the expert's mean and std."""
    expert_mean: jax.Array
    """μ_E ``[F]`` (F doubled for GTAL)."""
    weights: jax.Array
    """w ``[F]`` that rewards the next batch: fitted on the last one (random at first)."""
    shift: jax.Array
    """Running bound b (starts at 0): minimum (failure tasks) or maximum (success tasks) of every reward so far."""


def _blocked(spec: TaskSpec, features: str) -> bool:
    return spec.discrete and features == "blocked"


def feature_stats(spec: TaskSpec, obs, actions, weights, features: str = "blocked") -> ObsStats:
    """The expert's standardisation: of s for blocked features, of [s, a] otherwise."""
    if _blocked(spec, features):
        return weighted_stats(obs.reshape(-1, spec.obs_dim), weights)
    return weighted_stats(raw_features(spec, obs, actions), weights)


def linear_features(
    spec: TaskSpec,
    stats: ObsStats,
    obs: jax.Array,
    actions: jax.Array,
    doubled: bool,
    features: str = "blocked",
) -> jax.Array:
    """φ ``[N, F]`` of pairs ``obs [..., obs_dim]``, ``actions [...]`` (module docstring);
    GTAL's doubled class is [φ, −φ]."""
    if _blocked(spec, features):
        x = standardize(obs.reshape(-1, spec.obs_dim), stats)
        f = jnp.concatenate([x, (0.01 * x) ** 2], axis=-1)  # [N, 2·obs_dim]
        onehot = jax.nn.one_hot(actions.reshape(-1), spec.action_dim, dtype=x.dtype)
        blocks = (onehot[:, :, None] * f[:, None, :]).reshape(x.shape[0], -1)
        phi = jnp.concatenate([blocks, jnp.ones_like(x[:, :1])], axis=-1)
    else:
        raw = raw_features(spec, obs, actions)
        x = standardize(raw.reshape(-1, raw.shape[-1]), stats)
        phi = jnp.concatenate([x, (0.01 * x) ** 2, jnp.ones_like(x[:, :1])], axis=-1)
    return jnp.concatenate([phi, -phi], axis=-1) if doubled else phi


def fit_weights(gap: jax.Array, simplex: bool) -> jax.Array:
    """w from the gap μ_E − μ_π ``[F]``: e_{argmax gap} (simplex) or gap / (‖gap‖ + 1e-8)."""
    if simplex:
        return jax.nn.one_hot(jnp.argmax(gap), gap.shape[0], dtype=gap.dtype)
    return gap / (jnp.linalg.norm(gap) + 1e-8)


def make_linear(spec: TaskSpec, kind: str, config: LinearConfig = LinearConfig()) -> CostLearner:
    """FEM (``kind="fem"``) or GTAL (``"gtal"``) with ``config.features`` (module docstring)."""
    if kind not in ("fem", "gtal"):
        raise ValueError(f"unknown linear cost class '{kind}'")
    if config.features not in ("blocked", "additive"):
        raise ValueError(f"unknown linear features '{config.features}'")
    simplex = kind == "gtal"

    def phi_of(stats, obs, actions):
        return linear_features(spec, stats, obs, actions, simplex, config.features)

    def init(key, expert, first_batch):
        del first_batch
        stats = feature_stats(spec, expert.obs, expert.actions, expert.weights, config.features)
        phi = phi_of(stats, expert.obs, expert.actions)
        mu_e = (expert.weights / jnp.sum(expert.weights)) @ phi
        dim = mu_e.shape[0]
        if simplex:
            w = jax.nn.one_hot(jax.random.randint(key, (), 0, dim), dim, dtype=mu_e.dtype)
        else:
            w = jax.random.normal(key, (dim,), mu_e.dtype)
            w = w / (jnp.linalg.norm(w) + 1e-8)
        return LinearState(stats, mu_e, w, jnp.float32(0.0))

    def bound(b, r):
        if spec.ends_on == "failure":
            return jnp.minimum(b, jnp.min(r))
        if spec.ends_on == "success":
            return jnp.maximum(b, jnp.max(r))
        return b

    def reward(state, batch, weights=None):
        del weights
        phi = phi_of(state.feature_stats, batch.obs, batch.action)
        r = phi @ state.weights / phi.shape[1]
        shifted = r - bound(state.shift, r)
        # The clamp makes the sign exact (r may be recomputed with an ulp of difference).
        if spec.ends_on == "failure":
            shifted = jnp.maximum(shifted, 0.0)
        elif spec.ends_on == "success":
            shifted = jnp.minimum(shifted, 0.0)
        return shifted.reshape(batch.reward.shape), {}

    def update(state, batch):
        phi = phi_of(state.feature_stats, batch.obs, batch.action)
        gap = state.expert_mean - jnp.mean(phi, axis=0)
        w = fit_weights(gap, simplex)
        b = bound(state.shift, phi @ state.weights / phi.shape[1])  # the policy step's rewards
        b = bound(b, phi @ w / phi.shape[1])  # and the value fit's, under the new weights
        gap_metric = jnp.max(gap) if simplex else jnp.linalg.norm(gap)
        return state.replace(weights=w, shift=b), dict(feature_gap=gap_metric)

    return CostLearner(init, reward, update, name=kind)

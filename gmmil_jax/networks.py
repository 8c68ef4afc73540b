"""Policy and value networks, and the two action distributions.

Networks are Flax linen MLPs behind a small ``init``/``apply`` pair; everything a
network does not own (observation statistics, optimiser state, hyper-parameters) lives
outside the module.

Distributions are stateless frozen dataclasses whose methods map *distribution
parameters* (arrays) to samples, log-probabilities, entropies and KL divergences:

- ``Categorical``: parameters are logits ``[..., A]``; actions int32 ``[...]``.
- ``DiagGaussian``: parameters are ``(mean, log_std)``, each ``[..., D]``; actions
  float32 ``[..., D]``. The log-std is a free parameter vector, independent of the
  state (GAIL/TRPO convention, initialised to 0).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Sequence

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp

Params = Any
LOG_2PI = math.log(2.0 * math.pi)


# ----------------------------------------------------------------------------- distributions


@dataclasses.dataclass(frozen=True)
class Categorical:
    """Softmax distribution over ``num_actions`` discrete actions."""

    num_actions: int

    def sample(self, key: jax.Array, logits: jax.Array) -> jax.Array:
        """Draw actions ``[...]`` (int32) from ``logits [..., A]``."""
        return jax.random.categorical(key, logits).astype(jnp.int32)

    def mode(self, logits: jax.Array) -> jax.Array:
        """Most likely action ``[...]`` (int32)."""
        return jnp.argmax(logits, axis=-1).astype(jnp.int32)

    def log_prob(self, logits: jax.Array, actions: jax.Array) -> jax.Array:
        """log π(a) = logits[a] − logsumexp(logits), shape ``[...]``."""
        logp = jax.nn.log_softmax(logits)
        return jnp.take_along_axis(logp, actions[..., None].astype(jnp.int32), axis=-1)[..., 0]

    def entropy(self, logits: jax.Array) -> jax.Array:
        """H = −Σ_a p(a) log p(a), shape ``[...]``."""
        logp = jax.nn.log_softmax(logits)
        return -jnp.sum(jnp.exp(logp) * logp, axis=-1)

    def kl(self, logits_p: jax.Array, logits_q: jax.Array) -> jax.Array:
        """KL(p ‖ q) = Σ_a p(a) (log p(a) − log q(a)), shape ``[...]``."""
        logp = jax.nn.log_softmax(logits_p)
        logq = jax.nn.log_softmax(logits_q)
        return jnp.sum(jnp.exp(logp) * (logp - logq), axis=-1)

    def uniform_params(self, batch_shape: tuple[int, ...]) -> jax.Array:
        """Logits of the uniformly random policy (used for the random baseline)."""
        return jnp.zeros(batch_shape + (self.num_actions,), jnp.float32)


@dataclasses.dataclass(frozen=True)
class DiagGaussian:
    """Gaussian with diagonal covariance; parameters ``(mean, log_std)``."""

    action_dim: int

    def sample(self, key: jax.Array, params: tuple[jax.Array, jax.Array]) -> jax.Array:
        """a = mean + exp(log_std)·ε, ε ~ N(0, I); shape ``[..., D]``."""
        mean, log_std = params
        return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)

    def mode(self, params: tuple[jax.Array, jax.Array]) -> jax.Array:
        """The mean, ``[..., D]``."""
        return params[0]

    def log_prob(self, params: tuple[jax.Array, jax.Array], actions: jax.Array) -> jax.Array:
        """log N(a; μ, σ²) = −½ Σ_d [((a−μ)/σ)² + 2 log σ + log 2π], shape ``[...]``."""
        mean, log_std = params
        z = (actions - mean) * jnp.exp(-log_std)
        return -0.5 * jnp.sum(z**2 + 2.0 * log_std + LOG_2PI, axis=-1)

    def entropy(self, params: tuple[jax.Array, jax.Array]) -> jax.Array:
        """H = Σ_d (log σ + ½ log 2πe), shape ``[...]``."""
        mean, log_std = params
        return jnp.sum(log_std + 0.5 * (LOG_2PI + 1.0), axis=-1) + jnp.zeros(mean.shape[:-1])

    def kl(self, p: tuple[jax.Array, jax.Array], q: tuple[jax.Array, jax.Array]) -> jax.Array:
        """KL(p ‖ q) = Σ_d [log σ_q/σ_p + (σ_p² + (μ_p−μ_q)²)/(2σ_q²) − ½], shape ``[...]``."""
        (mp, lp), (mq, lq) = p, q
        return jnp.sum(
            lq - lp + (jnp.exp(2 * lp) + (mp - mq) ** 2) / (2.0 * jnp.exp(2 * lq)) - 0.5, axis=-1
        )

    def uniform_params(self, batch_shape: tuple[int, ...]) -> tuple[jax.Array, jax.Array]:
        """Not defined for a Gaussian: the random baseline samples uniformly in the box."""
        raise NotImplementedError("the random policy of a continuous task samples the action box")


Distribution = Categorical | DiagGaussian


# ----------------------------------------------------------------------------- modules


class MLP(nn.Module):
    """``hidden`` tanh layers then a linear layer of ``out_dim`` units."""

    hidden: Sequence[int]
    out_dim: int
    activation: Callable[[jax.Array], jax.Array] = nn.tanh
    out_scale: float = 1.0

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = self.activation(nn.Dense(width)(x))
        # A small last layer makes the initial policy close to uniform / the mean close to 0.
        init = nn.initializers.variance_scaling(self.out_scale**2, "fan_in", "truncated_normal")
        return nn.Dense(self.out_dim, kernel_init=init)(x)


class GaussianHead(nn.Module):
    """Mean from an MLP, state-independent log-std parameter (initial value ``init_log_std``)."""

    hidden: Sequence[int]
    action_dim: int
    init_log_std: float = 0.0

    @nn.compact
    def __call__(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        mean = MLP(self.hidden, self.action_dim, out_scale=0.01)(x)
        log_std = self.param(
            "log_std", nn.initializers.constant(self.init_log_std), (self.action_dim,)
        )
        return mean, jnp.broadcast_to(log_std, mean.shape)


# ----------------------------------------------------------------------------- factories


@flax.struct.dataclass
class ObsStats:
    """Observation standardisation ``(obs − mean) / std``; ``mean, std: [obs_dim]``."""

    mean: jax.Array
    std: jax.Array

    @classmethod
    def identity(cls, obs_dim: int) -> "ObsStats":
        return cls(jnp.zeros(obs_dim, jnp.float32), jnp.ones(obs_dim, jnp.float32))

    @classmethod
    def from_data(cls, x: jax.Array, min_std: float = 1e-6) -> "ObsStats":
        """Mean and std over all leading axes of ``x [..., obs_dim]``."""
        x = jnp.reshape(x, (-1, x.shape[-1]))
        return cls(jnp.mean(x, 0), jnp.maximum(jnp.std(x, 0), min_std))


@flax.struct.dataclass
class RunningMoments:
    """Running mean and variance of observations, merged batch by batch (Chan et al.).

    ``count`` is a float32 scalar; ``mean, var: [obs_dim]``. ``update(x [..., obs_dim])``
    merges a batch: with n = count, m = batch size, δ = mean_b − mean,
    mean' = mean + δ·m/(n+m), var' = (n·var + m·var_b + δ²·n·m/(n+m)) / (n+m).
    """

    count: jax.Array
    mean: jax.Array
    var: jax.Array

    @classmethod
    def empty(cls, obs_dim: int) -> "RunningMoments":
        return cls(
            jnp.float32(0.0), jnp.zeros(obs_dim, jnp.float32), jnp.ones(obs_dim, jnp.float32)
        )

    def update(self, x: jax.Array) -> "RunningMoments":
        x = jnp.reshape(x, (-1, x.shape[-1]))
        m = jnp.float32(x.shape[0])
        mean_b, var_b = jnp.mean(x, 0), jnp.var(x, 0)
        n = self.count
        total = n + m
        delta = mean_b - self.mean
        mean = self.mean + delta * m / total
        var = (n * self.var + m * var_b + delta**2 * n * m / total) / total
        return RunningMoments(total, mean, var)

    def stats(self, min_std: float = 1e-6) -> ObsStats:
        return ObsStats(self.mean, jnp.maximum(jnp.sqrt(self.var), min_std))


def standardize(obs: jax.Array, stats: ObsStats) -> jax.Array:
    """(obs − mean) / std, broadcast over leading axes of ``obs [..., obs_dim]``."""
    return (obs - stats.mean) / stats.std


@dataclasses.dataclass(frozen=True)
class PolicyNetwork:
    """A policy as pure functions: ``init(key) -> params``, ``apply(params, stats, obs)``.

    ``apply`` maps observations ``[..., obs_dim]`` to distribution parameters, which the
    ``dist`` methods consume. Observations are standardised with ``stats`` first.
    """

    module: nn.Module
    dist: Distribution
    obs_dim: int

    def init(self, key: jax.Array) -> Params:
        return self.module.init(key, jnp.zeros((1, self.obs_dim), jnp.float32))

    def apply(self, params: Params, stats: ObsStats, obs: jax.Array):
        return self.module.apply(params, standardize(obs, stats))


@dataclasses.dataclass(frozen=True)
class ValueNetwork:
    """``V(s)``: ``init(key) -> params``, ``apply(params, stats, obs [..., obs_dim]) -> [...]``.

    The network outputs the value in *normalised* units; the trainer keeps the target
    scale (see ``trpo.ValueState``).
    """

    module: nn.Module
    obs_dim: int

    def init(self, key: jax.Array) -> Params:
        return self.module.init(key, jnp.zeros((1, self.obs_dim), jnp.float32))

    def apply(self, params: Params, stats: ObsStats, obs: jax.Array) -> jax.Array:
        return self.module.apply(params, standardize(obs, stats))[..., 0]


def make_policy(
    obs_dim: int, action_dim: int, discrete: bool, hidden: Sequence[int] = (100, 100)
) -> PolicyNetwork:
    """Categorical softmax policy (discrete) or Gaussian with free log-std (continuous)."""
    hidden = tuple(hidden)
    if discrete:
        return PolicyNetwork(
            MLP(hidden, action_dim, out_scale=0.01), Categorical(action_dim), obs_dim
        )
    return PolicyNetwork(GaussianHead(hidden, action_dim), DiagGaussian(action_dim), obs_dim)


def make_value(obs_dim: int, hidden: Sequence[int] = (100, 100)) -> ValueNetwork:
    """Value MLP with a scalar output."""
    return ValueNetwork(MLP(tuple(hidden), 1), obs_dim)

"""GAIL's cost: a discriminator D(s, a) trained to tell expert pairs from policy pairs.

D = σ(ℓ(x)) is the probability that x = standardise([s, a]) comes from the expert; ℓ is
a tanh MLP (100-100). Each iteration takes ``steps`` Adam steps on the balanced logistic
loss, with the expert side resampled to the policy batch size so the classes weigh the
same (Ho & Ermon 2016):

    L(ℓ) = ½ mean_π softplus(ℓ(x)) + ½ mean_E softplus(−ℓ(y))

The reward is −log(1 − D) = softplus(ℓ) ≥ 0 on tasks that end on failure (or never), and
log D = −softplus(−ℓ) ≤ 0 on tasks that end on success. The entropy bonus λ is the
trainer's ``trpo.entropy_coef``.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import optax

from gmmil_jax.config import GAILConfig
from gmmil_jax.costs.base import CostLearner
from gmmil_jax.costs.features import raw_features, weighted_stats
from gmmil_jax.envs.base import TaskSpec
from gmmil_jax.networks import MLP, ObsStats, standardize


@flax.struct.dataclass
class GAILState:
    params: dict
    opt_state: optax.OptState
    feature_stats: ObsStats
    expert_x: jax.Array
    """[M, D] standardised expert features."""
    expert_w: jax.Array
    """[M] sampling weights (0 for padding)."""
    key: jax.Array


def discriminator_loss(logit_fn, params, policy_x, expert_x):
    """Balanced logistic loss: ½ mean softplus(ℓ(x_π)) + ½ mean softplus(−ℓ(x_E))."""
    return 0.5 * jnp.mean(jax.nn.softplus(logit_fn(params, policy_x))) + 0.5 * jnp.mean(
        jax.nn.softplus(-logit_fn(params, expert_x))
    )


def make_gail(spec: TaskSpec, config: GAILConfig) -> CostLearner:
    net = MLP(tuple(config.hidden), 1)
    opt = optax.adam(config.lr)

    def logits(params, x):
        return net.apply(params, x)[..., 0]

    def features(stats, obs, actions):
        x = raw_features(spec, obs, actions)
        return standardize(x.reshape(-1, x.shape[-1]), stats)

    def init(key, expert, first_batch):
        del first_batch
        k_net, key = jax.random.split(key)
        raw = raw_features(spec, expert.obs, expert.actions)
        stats = weighted_stats(raw, expert.weights)
        params = net.init(k_net, jnp.zeros((1, raw.shape[-1]), jnp.float32))
        return GAILState(
            params, opt.init(params), stats, standardize(raw, stats), expert.weights, key
        )

    def reward(state, batch, weights=None):
        del weights
        ell = logits(state.params, features(state.feature_stats, batch.obs, batch.action))
        r = -jax.nn.softplus(-ell) if spec.ends_on == "success" else jax.nn.softplus(ell)
        return r.reshape(batch.reward.shape), {}

    def update(state, batch):
        x = features(state.feature_stats, batch.obs, batch.action)
        key, k = jax.random.split(state.key)
        p = state.expert_w / jnp.sum(state.expert_w)
        idx = jax.random.choice(k, state.expert_x.shape[0], (x.shape[0],), p=p)
        y = state.expert_x[idx]
        loss_fn = lambda prm: discriminator_loss(logits, prm, x, y)  # noqa: E731

        def step(carry, _):
            prm, s = carry
            loss, grads = jax.value_and_grad(loss_fn)(prm)
            updates, s = opt.update(grads, s, prm)
            return (optax.apply_updates(prm, updates), s), loss

        (params, opt_state), losses = jax.lax.scan(
            step, (state.params, state.opt_state), None, config.steps
        )
        acc = 0.5 * jnp.mean(logits(params, x) < 0) + 0.5 * jnp.mean(logits(params, y) > 0)
        new = state.replace(params=params, opt_state=opt_state, key=key)
        return new, dict(disc_loss=losses[0], disc_accuracy=acc)

    return CostLearner(init, reward, update, name="gail")

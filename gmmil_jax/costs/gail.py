"""GAIL's cost: a discriminator D(s, a) trained to tell expert pairs from policy pairs,
with the details of GAIL's released code (``TransitionClassifier``) as defaults.

D = σ(ℓ) is the probability that a pair comes from the expert; ℓ is a tanh MLP (100-100)
on standardised inputs:

- continuous actions: ℓ = MLP(standardise([s, a]));
- discrete actions, ``discrete_head="per-action"`` (released): the MLP maps
  standardise(s) to one logit per action and ℓ is the taken action's;
  ``"one-hot"``: ℓ = MLP(standardise([s, onehot(a)])), one output.

The output layer starts at zero (``zero_init_output``), so D = ½ everywhere at first. The
standardisation (``input_norm="running"``) keeps running moments that start from the
expert data and take in, at every update, the policy batch and the expert sample it is
compared with; mean μ and std σ = sqrt(E[x²] − μ²) give (x − μ) / (σ + 1e-6), as the
released ``Standardizer``. ``"fixed"`` keeps the expert data's statistics.

Each iteration (after the policy step) updates the moments, then takes ``steps`` Adam
steps on the balanced logistic loss with an entropy regulariser of weight β =
``entropy_reg``, the expert side resampled to the policy batch size (Ho & Ermon 2016):

    L(ℓ) = ½ mean_π [softplus(ℓ(x)) − β H(ℓ(x))] + ½ mean_E [softplus(−ℓ(y)) − β H(ℓ(y))],
    H(ℓ) = softplus(ℓ) − σ(ℓ)·ℓ   (the entropy of Bernoulli(σ(ℓ)))

(the released loss is twice this; Adam's steps do not depend on that factor). The reward
is −log(1 − D) = softplus(ℓ) ≥ 0 on tasks that end on failure (or never), and
log D = −softplus(−ℓ) ≤ 0 on tasks that end on success. The policy entropy bonus λ is
the trainer's ``trpo.entropy_coef`` (−λ log π(a|s) added to the reward, see TRPOConfig).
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
from gmmil_jax.networks import MLP, ObsStats, RunningMoments, standardize

STD_EPS = 1e-6
"""Added to the running std before dividing (the released Standardizer's eps)."""


@flax.struct.dataclass
class GAILState:
    params: dict
    opt_state: optax.OptState
    moments: RunningMoments
    """Running input moments (``input_norm="running"``; start: the expert data's)."""
    fixed_stats: ObsStats
    """The expert data's standardisation (``input_norm="fixed"``)."""
    expert_raw: jax.Array
    """[M, D] expert inputs before standardisation."""
    expert_actions: jax.Array
    """[M] or [M, act_dim] expert actions (to pick the per-action logit)."""
    expert_w: jax.Array
    """[M] sampling weights (0 for padding)."""
    key: jax.Array


def bernoulli_entropy(logits: jax.Array) -> jax.Array:
    """Entropy of Bernoulli(σ(ℓ)): softplus(ℓ) − σ(ℓ)·ℓ (nats)."""
    return jax.nn.softplus(logits) - jax.nn.sigmoid(logits) * logits


def discriminator_loss(logit_fn, params, policy_x, expert_x, entropy_reg: float = 0.0):
    """½ mean_π [softplus(ℓ) − β H] + ½ mean_E [softplus(−ℓ) − β H] (module docstring).

    ``logit_fn(params, x)`` maps inputs to logits; x may be a tuple (inputs, actions)."""
    lp, le = logit_fn(params, policy_x), logit_fn(params, expert_x)
    pol = jax.nn.softplus(lp) - entropy_reg * bernoulli_entropy(lp)
    exp = jax.nn.softplus(-le) - entropy_reg * bernoulli_entropy(le)
    return 0.5 * jnp.mean(pol) + 0.5 * jnp.mean(exp)


def weighted_moments(x: jax.Array, weights: jax.Array) -> RunningMoments:
    """Moments of rows ``x [M, D]`` weighted by ``weights [M]``, counted as Σ weights rows."""
    w = weights / jnp.sum(weights)
    mean = w @ x
    return RunningMoments(jnp.sum(weights).astype(jnp.float32), mean, w @ (x - mean) ** 2)


def running_stats(moments: RunningMoments) -> ObsStats:
    """(x − μ) / (σ + 1e-6) as an ``ObsStats``."""
    return ObsStats(moments.mean, jnp.sqrt(jnp.maximum(moments.var, 0.0)) + STD_EPS)


def make_gail(spec: TaskSpec, config: GAILConfig) -> CostLearner:
    per_action = spec.discrete and config.discrete_head == "per-action"
    if config.discrete_head not in ("per-action", "one-hot"):
        raise ValueError(f"unknown discrete_head '{config.discrete_head}'")
    if config.input_norm not in ("running", "fixed"):
        raise ValueError(f"unknown input_norm '{config.input_norm}'")
    net = MLP(tuple(config.hidden), spec.action_dim if per_action else 1)
    opt = optax.adam(config.lr)

    def inputs(obs, actions):
        """Raw discriminator inputs ``[N, D]``: s (per-action head), else [s, a]."""
        if per_action:
            return obs.reshape(-1, spec.obs_dim)
        x = raw_features(spec, obs, actions)
        return x.reshape(-1, x.shape[-1])

    def flat_actions(actions):
        return actions.reshape(-1) if spec.discrete else actions.reshape(-1, spec.action_dim)

    def logits(params, xa):
        x, a = xa
        out = net.apply(params, x)
        if per_action:
            return jnp.take_along_axis(out, a[:, None].astype(jnp.int32), axis=-1)[:, 0]
        return out[..., 0]

    def stats(state):
        return running_stats(state.moments) if config.input_norm == "running" else state.fixed_stats

    def init(key, expert, first_batch):
        del first_batch
        k_net, key = jax.random.split(key)
        raw = inputs(expert.obs, expert.actions)
        params = net.init(k_net, jnp.zeros((1, raw.shape[-1]), jnp.float32))
        if config.zero_init_output:
            layers = dict(params["params"])
            last = max(layers, key=lambda name: int(name.split("_")[-1]))
            layers[last] = jax.tree.map(jnp.zeros_like, layers[last])
            params = {**params, "params": layers}
        return GAILState(
            params=params,
            opt_state=opt.init(params),
            moments=weighted_moments(raw, expert.weights),
            fixed_stats=weighted_stats(raw, expert.weights),
            expert_raw=raw,
            expert_actions=flat_actions(expert.actions),
            expert_w=expert.weights,
            key=key,
        )

    def reward(state, batch, weights=None):
        del weights
        x = standardize(inputs(batch.obs, batch.action), stats(state))
        ell = logits(state.params, (x, flat_actions(batch.action)))
        r = -jax.nn.softplus(-ell) if spec.ends_on == "success" else jax.nn.softplus(ell)
        return r.reshape(batch.reward.shape), {}

    def update(state, batch):
        x_raw, a = inputs(batch.obs, batch.action), flat_actions(batch.action)
        key, k = jax.random.split(state.key)
        p = state.expert_w / jnp.sum(state.expert_w)
        idx = jax.random.choice(k, state.expert_raw.shape[0], (x_raw.shape[0],), p=p)
        y_raw, b = state.expert_raw[idx], state.expert_actions[idx]
        if config.input_norm == "running":  # before the Adam steps, as released
            state = state.replace(moments=state.moments.update(jnp.concatenate([x_raw, y_raw])))
        st = stats(state)
        x, y = (standardize(x_raw, st), a), (standardize(y_raw, st), b)
        def loss_fn(prm):
            return discriminator_loss(logits, prm, x, y, config.entropy_reg)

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

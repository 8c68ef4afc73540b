"""Behavioural cloning: maximum likelihood of the expert's actions, compiled and vmapped.

    θ* = argmin_θ − mean_{(s,a) ∈ train} log π_θ(a | s)

The schedule of GAIL's released code (``BehavioralCloningOptimizer``, ``im_pipeline``):
Adam (lr 1e-3), minibatches of 128 pairs drawn with replacement, a random split of the
expert pairs with ⌊0.7·M⌋ for training and the rest for validation; 1,000 steps on the
classic tasks and 20,000 on MuJoCo (``BCConfig``, the presets), the validation accuracy
checked every 100 / 1,000 steps. The snapshot with the best validation accuracy is kept
(``validation_accuracy``): minus the negative log-likelihood for discrete actions, minus
the squared error of the policy's mean, Σ_d (μ_d(s) − a_d)² averaged over pairs, for
continuous ones. It is evaluated on its mode and on samples (``evaluate_one``).
Observations are standardised with the expert's statistics. The policy network is the
same as the TRPO learners'.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import optax

from gmmil_jax import envs
from gmmil_jax.config import TrainConfig
from gmmil_jax.costs.features import weighted_stats
from gmmil_jax.data import ExpertData
from gmmil_jax.networks import ObsStats, PolicyNetwork, make_policy
from gmmil_jax.rollout import evaluate, policy_act_fn


@flax.struct.dataclass
class BCResult:
    params: dict
    """The kept snapshot (best validation accuracy)."""
    obs_stats: ObsStats
    best_val_accuracy: jax.Array
    best_step: jax.Array
    """Adam steps taken by the kept snapshot."""
    val_accuracies: jax.Array
    """[steps // eval_every] validation accuracy after each interval."""
    val_losses: jax.Array
    """[steps // eval_every] validation negative log-likelihood after each interval."""


def validation_accuracy(
    policy: PolicyNetwork, params, stats: ObsStats, obs, actions, weights, discrete: bool
) -> jax.Array:
    """The released BC's selection score on the weighted pairs (higher is better):
    −mean NLL for discrete actions, −mean_i Σ_d (μ_d(s_i) − a_{i,d})² for continuous ones.

    Shapes: ``obs [M, obs_dim]``, ``actions [M] or [M, act_dim]``, ``weights [M]``."""
    dist_params = policy.apply(params, stats, obs)
    w = weights / jnp.maximum(jnp.sum(weights), 1e-12)
    if discrete:
        return jnp.sum(w * policy.dist.log_prob(dist_params, actions))
    return -jnp.sum(w * jnp.sum((dist_params[0] - actions) ** 2, axis=-1))


def split_train_validation(key, weights: jax.Array, train_fraction: float):
    """Weights of the training and validation pairs: a random ⌊fraction·M⌋ of the M real
    rows (weight > 0) train, the others validate (padding stays 0 in both). A side left
    empty by a tiny set takes all real rows."""
    real = weights > 0
    u = jnp.where(real, jax.random.uniform(key, weights.shape), 2.0)  # padding ranks last
    rank = jnp.argsort(jnp.argsort(u))
    num_train = jnp.floor(train_fraction * jnp.sum(real)).astype(jnp.int32)
    is_train = rank < num_train
    w_train, w_val = weights * is_train, weights * (real & ~is_train)
    w_train = jnp.where(jnp.sum(w_train) > 0, w_train, weights)
    w_val = jnp.where(jnp.sum(w_val) > 0, w_val, weights)
    return w_train, w_val


def make_bc(config: TrainConfig):
    """``train_one(key, expert) -> BCResult`` and ``evaluate_one(result, key) ->
    (sampled returns [E], mode returns [E])``."""
    spec = envs.spec(config.env)
    policy = make_policy(spec.obs_dim, spec.action_dim, spec.discrete, config.policy_hidden)
    bc = config.bc
    opt = optax.adam(bc.lr)
    intervals = max(1, bc.steps // bc.eval_every)
    eval_env = envs.make(
        config.env, num_envs=config.eval_episodes, physics=config.physics, backend=config.backend
    )

    def nll(params, stats, obs, actions, w):
        logp = policy.dist.log_prob(policy.apply(params, stats, obs), actions)
        return -jnp.sum(w * logp) / jnp.maximum(jnp.sum(w), 1.0)

    def train_one(key: jax.Array, expert: ExpertData) -> BCResult:
        k_init, k_split, k_steps = jax.random.split(key, 3)
        stats = weighted_stats(expert.obs, expert.weights)
        w_train, w_val = split_train_validation(k_split, expert.weights, bc.train_fraction)
        params = policy.init(k_init)
        p_train = w_train / jnp.sum(w_train)

        def sgd_step(carry, k):
            prm, s = carry
            idx = jax.random.choice(k, expert.weights.shape[0], (bc.batch_size,), p=p_train)
            ones = jnp.ones(bc.batch_size)
            grads = jax.grad(nll)(prm, stats, expert.obs[idx], expert.actions[idx], ones)
            updates, s = opt.update(grads, s, prm)
            return (optax.apply_updates(prm, updates), s), None

        def interval(carry, inp):
            prm, s, best, best_acc, best_step = carry
            k, i = inp
            (prm, s), _ = jax.lax.scan(sgd_step, (prm, s), jax.random.split(k, bc.eval_every))
            acc = validation_accuracy(
                policy, prm, stats, expert.obs, expert.actions, w_val, spec.discrete
            )
            loss = nll(prm, stats, expert.obs, expert.actions, w_val)
            better = acc > best_acc  # the first of equal scores, as argmax
            best = jax.tree.map(lambda a, b: jnp.where(better, a, b), prm, best)
            step = (i + 1) * bc.eval_every
            best_acc = jnp.where(better, acc, best_acc)
            best_step = jnp.where(better, step, best_step)
            return (prm, s, best, best_acc, best_step), (acc, loss)

        init = (params, opt.init(params), params, jnp.float32(-jnp.inf), jnp.int32(0))
        (_, _, best, best_acc, best_step), (accs, losses) = jax.lax.scan(
            interval, init, (jax.random.split(k_steps, intervals), jnp.arange(intervals))
        )
        return BCResult(best, stats, best_acc, best_step, accs, losses)

    def evaluate_one(result: BCResult, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        sampled = policy_act_fn(policy, result.params, result.obs_stats, False)
        mode = policy_act_fn(policy, result.params, result.obs_stats, True)
        return evaluate(eval_env, sampled, key)[0], evaluate(eval_env, mode, key)[0]

    return policy, train_one, evaluate_one


def train_bc(config: TrainConfig, expert: ExpertData | None = None, log=print) -> dict:
    """Host side of BC: fit all seeds (vmapped), evaluate, write the run folder."""
    import json
    import time

    import numpy as np

    from gmmil_jax import experts
    from gmmil_jax.config import to_dict
    from gmmil_jax.runs import environment_info, eval_summary, new_run_dir
    from gmmil_jax.trainer import seed_keys

    expert = expert if expert is not None else experts.expert_data_for(config)
    path = new_run_dir(config)
    (path / "config.json").write_text(
        json.dumps(dict(config=to_dict(config), environment=environment_info()), indent=2)
    )
    _, train_one, evaluate_one = make_bc(config)
    keys = seed_keys(config)
    t0 = time.perf_counter()
    result = jax.jit(jax.vmap(train_one))(keys, expert)
    jax.block_until_ready(result)
    fit_s = time.perf_counter() - t0
    returns, returns_mode = (
        np.asarray(r)
        for r in jax.jit(jax.vmap(evaluate_one))(
            result, jax.vmap(lambda k: jax.random.fold_in(k, 7))(keys)
        )
    )
    summary = dict(
        run=str(path),
        algo="bc",
        physics=config.physics,
        best_val_accuracy=[float(x) for x in np.asarray(result.best_val_accuracy)],
        best_step=[int(x) for x in np.asarray(result.best_step)],
        **eval_summary(config.env, returns, returns_mode),
        fit_s=fit_s,
        **environment_info(),
    )
    (path / "summary.json").write_text(json.dumps(summary, indent=2))
    line = (
        f"[{config.env} bc] {config.bc.steps} steps  fit {fit_s:.1f} s  true return "
        f"{returns_mode.mean():.1f} (mode), {returns.mean():.1f} (sampled)"
    )
    if summary["normalized_score"]:
        line += (
            f"  score {np.mean(summary['normalized_score_deterministic']):.2f} (mode), "
            f"{np.mean(summary['normalized_score']):.2f} (sampled)"
        )
    log(line)
    return summary

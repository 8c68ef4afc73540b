"""Behavioural cloning (gmmil_jax.bc) against GAIL's released ``BehavioralCloningOptimizer``
and ``im_pipeline`` phase 2, written here in float64 NumPy from their definitions:

* the split: a random permutation, the first int(0.7·M) pairs train, the rest validate;
* the selection score ``valacc``: −(validation NLL) for discrete actions, minus the mean
  over pairs of Σ_d (μ_d(s) − a_d)² of the policy's mean for continuous ones;
* the snapshot kept: argmax of ``valacc`` over the evaluations, every 100 steps of 1,000
  on the classic tasks, every 1,000 of 20,000 on MuJoCo; it is scored on its mode.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gmmil_jax import envs
from gmmil_jax.bc import make_bc, split_train_validation, validation_accuracy
from gmmil_jax.config import preset
from gmmil_jax.data import ExpertData
from gmmil_jax.networks import ObsStats, make_policy


def np_forward(layers, x):
    """tanh MLP (flax ``Dense_i`` layers, the last one linear) in float64."""
    names = sorted(layers, key=lambda s: int(s.split("_")[1]))
    h = np.asarray(x, np.float64)
    for i, name in enumerate(names):
        h = h @ np.asarray(layers[name]["kernel"], np.float64) + np.asarray(
            layers[name]["bias"], np.float64
        )
        if i < len(names) - 1:
            h = np.tanh(h)
    return h


def np_valacc(params, mean, std, obs, actions, discrete):
    """The released ``valacc`` of a policy on validation pairs."""
    x = (np.asarray(obs, np.float64) - mean) / std
    if discrete:
        logits = np_forward(params["params"], x)
        top = logits.max(1, keepdims=True)
        logp = logits - top - np.log(np.exp(logits - top).sum(1, keepdims=True))
        return float(np.mean(logp[np.arange(len(x)), np.asarray(actions)]))  # −val_loss
    mu = np_forward(params["params"]["MLP_0"], x)
    return float(-np.mean(np.sum((mu - np.asarray(actions, np.float64)) ** 2, axis=1)))


@pytest.mark.parametrize("discrete", [True, False], ids=["discrete", "continuous"])
def test_validation_accuracy_matches_the_released_definition(discrete):
    rng = np.random.default_rng(0)
    obs_dim, act_dim, m = 5, (3 if discrete else 2), 40
    policy = make_policy(obs_dim, act_dim, discrete, (8, 8))
    params = policy.init(jax.random.PRNGKey(1))
    params = jax.tree.map(
        lambda p: p + 0.3 * jax.random.normal(jax.random.PRNGKey(2), p.shape), params
    )
    obs = rng.normal(size=(m, obs_dim))
    actions = rng.integers(0, act_dim, m) if discrete else rng.normal(size=(m, act_dim))
    mean, std = obs.mean(0), obs.std(0)
    w = np.concatenate([np.ones(30), np.zeros(10)])  # the last 10 rows are not validation
    got = validation_accuracy(
        policy,
        params,
        ObsStats(jnp.asarray(mean, jnp.float32), jnp.asarray(std, jnp.float32)),
        jnp.asarray(obs, jnp.float32),
        jnp.asarray(actions, jnp.int32 if discrete else jnp.float32),
        jnp.asarray(w, jnp.float32),
        discrete,
    )
    ref = np_valacc(params, mean, std, obs[:30], actions[:30], discrete)
    assert abs(float(got) - ref) <= 1e-4 * max(1.0, abs(ref))


def test_split_takes_int_of_seventy_percent_of_the_real_pairs():
    w = jnp.asarray([1.0] * 23 + [0.0] * 5)
    w_train, w_val = split_train_validation(jax.random.PRNGKey(3), w, 0.7)
    w_train, w_val = np.asarray(w_train), np.asarray(w_val)
    assert (w_train > 0).sum() == int(0.7 * 23)  # 16, as the released permutation split
    assert (w_val > 0).sum() == 23 - 16
    assert not ((w_train > 0) & (w_val > 0)).any()
    assert (w_train[23:] == 0).all() and (w_val[23:] == 0).all()  # padding in neither


def test_bc_schedule_is_the_released_one():
    for task in ("cartpole", "acrobot", "mountaincar"):
        bc = preset(task, algo="bc").bc
        assert (bc.steps, bc.eval_every) == (1000, 100)
    for task in ("hopper", "halfcheetah", "humanoid"):
        bc = preset(task, algo="bc").bc
        assert (bc.steps, bc.eval_every) == (20000, 1000)


def _synthetic_expert(spec, m, seed):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(m, spec.obs_dim))
    if spec.discrete:
        actions = jnp.asarray((obs[:, 0] > 0).astype(np.int32))
    else:
        actions = jnp.asarray(np.tanh(obs[:, : spec.action_dim]) * 0.5, jnp.float32)
    return ExpertData(
        obs=jnp.asarray(obs, jnp.float32), actions=actions, weights=jnp.ones(m, jnp.float32)
    ), obs, np.asarray(actions)


@pytest.mark.parametrize("task", ["cartpole", "hopper"])
def test_bc_keeps_the_snapshot_of_best_validation_accuracy(task):
    """The kept parameters score max_k valacc_k on the validation pairs (recomputed in
    NumPy), and best_step is that evaluation's step count."""
    config = preset(
        task, algo="bc", policy_hidden=(16,), eval_episodes=2, bc={"steps": 60, "eval_every": 10}
    )
    spec = envs.spec(task)
    expert, obs, actions = _synthetic_expert(spec, 50, 5)
    _, train_one, _ = make_bc(config)
    key = jax.random.PRNGKey(4)
    result = jax.jit(train_one)(key, expert)
    accs = np.asarray(result.val_accuracies)
    assert accs.shape == (6,)
    k = int(np.argmax(accs))
    assert float(result.best_val_accuracy) == accs[k]
    assert int(result.best_step) == (k + 1) * 10
    # the validation pairs of the same split (train_one's second key)
    _, w_val = split_train_validation(jax.random.split(key, 3)[1], expert.weights, 0.7)
    val = np.asarray(w_val) > 0
    mean, std = obs.mean(0), obs.std(0)
    ref = np_valacc(result.params, mean, std, obs[val], actions[val], spec.discrete)
    assert abs(ref - accs[k]) <= 1e-4 * max(1.0, abs(ref))
    assert len(set(np.round(accs, 6))) > 1  # the snapshots differ: the choice matters

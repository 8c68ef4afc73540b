"""Cost learners (gmmil_jax.costs): GMMIL (and its importance-weighted form), GAIL, FEM, GTAL.

Each learner is driven through its ``init / reward / update`` interface on small
``Transition``s built by hand (``[T, B, ...]``) and ``ExpertData`` with padding rows,
and checked against a float64 NumPy implementation of the formula in its module
docstring, written here from those formulas:

* features x = standardise([s, onehot(a)]) with the expert's weighted mean and std;
* GMMIL: σ₁, σ₂ by the median heuristic, c = f / MMD, reward −c shifted by its batch
  extreme (≥ 0 on cartpole, which ends on failure; ≤ 0 on acrobot, which ends on success);
* GAIL, as released (``TransitionClassifier``, ``nn.Standardizer``): running input
  moments, one logit per action, the entropy-regularised loss, D = ½ at first; and the
  old options (one-hot input, fixed statistics): reward softplus(ℓ) / log D, the
  balanced loss on N resampled expert rows;
* FEM / GTAL, as released (``LinearReward`` driven by ``ImitationOptimizer.step``):
  action-blocked features, the weights of the previous batch, a bound that starts at 0;
  and the old additive class.

Behaviour: GMMIL's MMD² falls while the trainer imitates cartpole's shipped expert, and
GMMIL-IS passes importance weights that are 1 at the first of its five updates and not
later; GAIL's loss falls and its accuracy rises on a fixed pair of batches.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gmmil_jax import envs, kernels
from gmmil_jax.config import GAILConfig, GMMILConfig, LinearConfig, preset
from gmmil_jax.costs.gail import make_gail
from gmmil_jax.costs.features import shift_offset, sign_shift
from gmmil_jax.costs.gmmil import make_gmmil, witness
from gmmil_jax.costs.linear import linear_features, make_linear
from gmmil_jax.data import ExpertData
from gmmil_jax.experts import expert_data_for
from gmmil_jax.rollout import Transition
from gmmil_jax.trainer import Trainer, seed_keys

CARTPOLE = envs.spec("cartpole")  # ends on failure
ACROBOT = envs.spec("acrobot")  # ends on success
T, B = 6, 5  # policy batch: N = 30 pairs
RTOL = 1e-4


def rel_err(got, ref) -> float:
    got, ref = np.asarray(got, np.float64), np.asarray(ref, np.float64)
    return float(np.max(np.abs(got - ref)) / max(np.max(np.abs(ref)), 1e-300))


# ----------------------------------------------------------------------------- hand-made data


def make_batch(obs: np.ndarray, action: np.ndarray) -> Transition:
    """A ``Transition`` ``[T, B, ...]`` with the given obs and actions (rewards etc. zero)."""
    t, b = action.shape
    zeros = jnp.zeros((t, b), jnp.float32)
    return Transition(
        obs=jnp.asarray(obs, jnp.float32),
        action=jnp.asarray(action, jnp.int32),
        reward=zeros,
        terminated=zeros,
        truncated=zeros,
        done=zeros,
        next_obs=jnp.asarray(obs, jnp.float32),
        log_prob=zeros,
        episode_return=zeros,
        episode_length=zeros,
    )


def random_batch(spec, seed: int, shift: float = 0.5, scale: float = 1.3) -> Transition:
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(T, B, spec.obs_dim)) * scale + shift
    return make_batch(obs, rng.integers(0, spec.action_dim, size=(T, B)))


def random_expert(spec, seed: int, m: int = 23, pad: int = 4, interleave: bool = False):
    """``m`` real expert pairs and ``pad`` rows of garbage with weight 0 (M = 27 rows by
    default: most tests share that shape, so each jitted learner compiles once).

    Returns (ExpertData, real obs [m, obs_dim], real actions [m]) in the order they are stored."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(m, spec.obs_dim))
    act = rng.integers(0, spec.action_dim, size=m)
    all_obs = np.concatenate([obs, rng.normal(size=(pad, spec.obs_dim)) * 40.0 + 25.0])
    all_act = np.concatenate([act, rng.integers(0, spec.action_dim, size=pad)])
    w = np.concatenate([np.ones(m), np.zeros(pad)])
    if interleave:
        perm = rng.permutation(m + pad)
        all_obs, all_act, w = all_obs[perm], all_act[perm], w[perm]
        obs, act = all_obs[w > 0], all_act[w > 0]
    expert = ExpertData(
        obs=jnp.asarray(all_obs, jnp.float32),
        actions=jnp.asarray(all_act, jnp.int32),
        weights=jnp.asarray(w, jnp.float32),
    )
    return expert, obs, act


# ----------------------------------------------------------------------------- NumPy references


def np_raw(spec, obs, act):
    obs = np.asarray(obs, np.float64).reshape(-1, spec.obs_dim)
    return np.concatenate([obs, np.eye(spec.action_dim)[np.asarray(act).reshape(-1)]], axis=1)


def np_stats(raw):
    """Expert mean and std (a std below 1e-3 becomes 1), over the real rows only."""
    mean, std = raw.mean(0), raw.std(0)
    return mean, np.where(std < 1e-3, 1.0, std)


def np_kernel(a, b, bw):
    d = np.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1)
    return sum(np.exp(-d / s) for s in bw)


def np_gmmil_cost(x, y, bw, w=None):
    """c(z) at z = x_i: f / sqrt(MMD²) with the importance weights w (module docstring)."""
    n, m = len(x), len(y)
    w = np.ones(n) if w is None else np.asarray(w, np.float64).reshape(-1)
    kxx, kxy, kyy = np_kernel(x, x, bw), np_kernel(x, y, bw), np_kernel(y, y, bw)
    f = kxx @ w / n - kxy.sum(1) / m
    mmd2 = w @ kxx @ w / n**2 + kyy.sum() / m**2 - 2 * (w @ kxy).sum() / (n * m)
    return f / np.sqrt(mmd2), mmd2


def np_features(spec, expert_obs, expert_act, obs, act):
    """Standardised expert features y [M, D] and policy features x [N, D]."""
    mean, std = np_stats(np_raw(spec, expert_obs, expert_act))
    y = (np_raw(spec, expert_obs, expert_act) - mean) / std
    return y, (np_raw(spec, obs, act) - mean) / std


def median_pairs(a, b=None):
    if b is None:
        d = np.sum((a[:, None] - a[None]) ** 2, -1)
        return np.median(d[np.triu_indices(len(a), 1)])
    return np.median(np.sum((a[:, None] - b[None]) ** 2, -1))


def authors_sigma2(y):
    """σ₂ as the GMMIL authors' ``_get_median_bandwidth``: the median of the whole M × M
    matrix YY + YYᵀ − 2 Y Yᵀ, its M zeros on the diagonal included."""
    yy = np.sum(y * y, axis=1)
    d = yy[:, None] + yy[None, :] - 2 * y @ y.T
    np.fill_diagonal(d, 0.0)
    return np.median(d.reshape(-1))


# ----------------------------------------------------------------------------- GMMIL


def jitted(learner):
    return (jax.jit(learner.init), jax.jit(learner.reward), jax.jit(learner.update))


@pytest.fixture(scope="module")
def gmmil():
    """Jitted init/reward of GMMIL for cartpole, acrobot and an unshifted ('never') cartpole."""
    never = dataclasses.replace(CARTPOLE, ends_on="never")
    learners = {"cartpole": CARTPOLE, "acrobot": ACROBOT, "cartpole-never": never}
    return {name: jitted(make_gmmil(spec, GMMILConfig())) for name, spec in learners.items()}


KEY = jax.random.PRNGKey(0)


def test_gmmil_init_sets_median_heuristic_bandwidths(gmmil):
    init, _, _ = gmmil["cartpole"]
    expert, e_obs, e_act = random_expert(CARTPOLE, 0, interleave=True)
    first = random_batch(CARTPOLE, 1)
    state = init(KEY, expert, first)
    y, x0 = np_features(CARTPOLE, e_obs, e_act, first.obs, first.action)
    assert rel_err(state.bandwidths[0], median_pairs(y, x0)) <= RTOL  # σ₁: expert vs first batch
    # σ₂: within the expert set, all M² ordered pairs with the zero self-distances (authors)
    assert rel_err(state.bandwidths[1], authors_sigma2(y)) <= RTOL
    assert authors_sigma2(y) < median_pairs(y)  # the zeros pull it down: the option matters
    distinct = jax.jit(make_gmmil(CARTPOLE, GMMILConfig(sigma2_pairs="distinct")).init)
    assert rel_err(distinct(KEY, expert, first).bandwidths[1], median_pairs(y)) <= RTOL
    real = np.asarray(expert.weights) > 0
    assert rel_err(np.asarray(state.expert_x)[real], y) <= RTOL
    bw = np.asarray(state.bandwidths, np.float64)
    assert rel_err(state.sum_yy, np_kernel(y, y, bw).sum()) <= RTOL


def _gmmil_case(gmmil, name, spec, weights=None, seed=0):
    init, reward, _ = gmmil[name]
    expert, e_obs, e_act = random_expert(spec, seed)
    first, batch = random_batch(spec, seed + 1), random_batch(spec, seed + 2, shift=0.2)
    state = init(KEY, expert, first)
    w = None if weights is None else jnp.asarray(weights, jnp.float32)
    r, metrics = reward(state, batch, w)
    y, x = np_features(spec, e_obs, e_act, batch.obs, batch.action)
    cost, mmd2 = np_gmmil_cost(x, y, np.asarray(state.bandwidths, np.float64), weights)
    return np.asarray(r), metrics, cost, mmd2, state, x, y


def test_gmmil_unshifted_reward_is_minus_witness_over_mmd(gmmil):
    never = dataclasses.replace(CARTPOLE, ends_on="never")
    r, metrics, cost, mmd2, *_ = _gmmil_case(gmmil, "cartpole-never", never)
    assert r.shape == (T, B)
    assert rel_err(r.reshape(-1), -cost) <= RTOL
    assert rel_err(metrics["mmd2"], mmd2) <= RTOL
    # importance weights (GMMIL-IS's c*): the reweighted witness over the reweighted MMD
    w = np.random.default_rng(9).uniform(0.5, 1.8, size=(T, B))
    r, metrics, cost, mmd2, *_ = _gmmil_case(gmmil, "cartpole-never", never, weights=w)
    assert rel_err(r.reshape(-1), -cost) <= RTOL
    assert rel_err(metrics["mmd2"], mmd2) <= RTOL


def test_gmmil_reward_sign_follows_how_the_task_ends(gmmil):
    """The shift makes the batch extreme 0. Compiled, XLA evaluates −c once for the min and
    once for the subtraction, in different fusions, so the extreme pair comes out as ±1 ulp
    (measured −3.7e-9 on cartpole) rather than exactly 0: hence the 1e-6 margin."""
    eps = 1e-6
    r, _, cost, _, *_ = _gmmil_case(gmmil, "cartpole", CARTPOLE)
    scale = np.abs(cost).max()
    assert abs(r.min()) <= eps * scale  # ends on failure: −c − min(−c) ≥ 0
    np.testing.assert_allclose(r.reshape(-1), cost.max() - cost, atol=RTOL * scale)
    r, _, cost, _, *_ = _gmmil_case(gmmil, "acrobot", ACROBOT)
    scale = np.abs(cost).max()
    assert abs(r.max()) <= eps * scale  # ends on success: −c − max(−c) ≤ 0
    np.testing.assert_allclose(r.reshape(-1), cost.min() - cost, atol=RTOL * scale)


def test_gmmil_witness_at_other_pairs_matches_numpy_and_the_reward_at_the_batch(gmmil):
    """``witness`` (the probe's): c at pairs outside the batch against the NumPy witness of
    the same batch, and at the batch itself the reward TRPO gets, shift included."""
    r, metrics, cost, mmd2, state, x, y = _gmmil_case(gmmil, "cartpole", CARTPOLE)
    z = np.random.default_rng(11).normal(size=(37, x.shape[1]))
    c_z, c_x, got_mmd2 = jax.jit(witness)(
        state, jnp.asarray(x, jnp.float32), jnp.asarray(z, jnp.float32)
    )
    bw = np.asarray(state.bandwidths, np.float64)
    f_z = np_kernel(z, x, bw).mean(1) - np_kernel(z, y, bw).mean(1)
    assert rel_err(c_z, f_z / np.sqrt(mmd2)) <= RTOL
    assert rel_err(c_x, cost) <= RTOL
    assert rel_err(got_mmd2, mmd2) <= RTOL
    shifted = -np.asarray(c_x) + np.asarray(shift_offset(-c_x, CARTPOLE.ends_on))
    np.testing.assert_allclose(shifted, r.reshape(-1), atol=RTOL * np.abs(cost).max())


def test_shift_offset_is_what_sign_shift_adds():
    r = jnp.asarray([-2.0, 0.5, 3.0])
    assert float(shift_offset(r, "failure")) == 2.0  # the batch minimum goes to 0
    assert float(shift_offset(r, "success")) == -3.0  # the batch maximum goes to 0
    assert float(shift_offset(r, "never")) == 0.0
    for ends_on in ("failure", "success", "never"):
        np.testing.assert_allclose(sign_shift(r, ends_on), r + shift_offset(r, ends_on))


def test_gmmil_mmd2_metric_is_biased_mmd2_of_standardised_features(gmmil):
    _, metrics, _, _, state, x, y = _gmmil_case(gmmil, "cartpole", CARTPOLE)
    ref = kernels.mmd2(jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32), state.bandwidths)
    assert rel_err(metrics["mmd2"], ref) <= RTOL
    assert float(metrics["sigma1"]) == float(state.bandwidths[0])
    assert float(metrics["sigma2"]) == float(state.bandwidths[1])


def test_gmmil_unit_importance_weights_equal_no_weights(gmmil):
    init, reward, _ = gmmil["cartpole"]
    expert, _, _ = random_expert(CARTPOLE, 3)
    state = init(KEY, expert, random_batch(CARTPOLE, 4))
    batch = random_batch(CARTPOLE, 5)
    r0, m0 = reward(state, batch)
    r1, m1 = reward(state, batch, jnp.ones((T, B), jnp.float32))
    np.testing.assert_allclose(r1, r0, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(m1["mmd2"], m0["mmd2"], rtol=1e-6)


def test_gmmil_padded_expert_rows_change_nothing(gmmil):
    init, reward, _ = gmmil["cartpole"]
    plain, _, _ = random_expert(CARTPOLE, 6, pad=0)
    padded, _, _ = random_expert(CARTPOLE, 6, interleave=True)  # same real rows
    first, batch = random_batch(CARTPOLE, 7), random_batch(CARTPOLE, 8)
    s0, s1 = init(KEY, plain, first), init(KEY, padded, first)
    np.testing.assert_allclose(s1.bandwidths, s0.bandwidths, rtol=1e-6)
    np.testing.assert_allclose(s1.sum_yy, s0.sum_yy, rtol=1e-5)
    np.testing.assert_allclose(s1.feature_stats.mean, s0.feature_stats.mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(s1.feature_stats.std, s0.feature_stats.std, rtol=1e-5)
    (r0, m0), (r1, m1) = reward(s0, batch), reward(s1, batch)
    np.testing.assert_allclose(r1, r0, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(m1["mmd2"], m0["mmd2"], rtol=1e-5)


def test_gmmil_bandwidth_refresh_every_k_updates():
    cfg = GMMILConfig(bandwidth_update_every=2)
    init, _, update = jitted(make_gmmil(CARTPOLE, cfg))
    expert, e_obs, e_act = random_expert(CARTPOLE, 10)
    state = init(KEY, expert, random_batch(CARTPOLE, 11))
    b1, b2 = random_batch(CARTPOLE, 12, shift=1.0), random_batch(CARTPOLE, 13, shift=-1.0)
    s1, _ = update(state, b1)
    np.testing.assert_array_equal(s1.bandwidths, state.bandwidths)  # iteration 1: kept
    s2, _ = update(s1, b2)  # iteration 2: σ₁ from the latest batch; σ₂ kept, Σk(y, y') redone
    y, x2 = np_features(CARTPOLE, e_obs, e_act, b2.obs, b2.action)
    assert rel_err(s2.bandwidths[0], median_pairs(y, x2)) <= RTOL
    assert float(s2.bandwidths[1]) == float(state.bandwidths[1])
    bw = np.asarray(s2.bandwidths, np.float64)
    assert rel_err(s2.sum_yy, np_kernel(y, y, bw).sum()) <= RTOL


# ----------------------------------------------------------------------------- GMMIL in the trainer


def _stack_chunks(metrics, name):
    return np.concatenate([np.asarray(m[name]) for m in metrics], axis=1)


def imitation_config(algo: str, **changes):
    """Two seeds imitating the shipped cartpole expert (10 demos, every 10th pair: M = 200)
    with 8 × 200 steps a batch. Both trainer tests share these sizes, so the second one's
    ``init`` program (rollout + cost init) comes from the compilation cache."""
    return preset(
        "cartpole",
        algo=algo,
        num_trajs=10,
        num_envs=8,
        rollout_length=200,
        eval_episodes=4,
        num_seeds=2,
        policy_hidden=(32,),
        value_hidden=(32,),
        **changes,
    )


def test_gmmil_mmd2_falls_while_imitating_cartpole():
    """30 iterations. Measured (seeds 0, 1): MMD² ≈ 0.08 and 0.10 over the first three
    iterations (near-random policy), 0.030 and 0.030 over the last five (returns near 200)."""
    config = imitation_config("gmmil", iterations=30, chunk_size=10)
    trainer = Trainer(config)
    state = trainer.init(seed_keys(config), expert_data_for(config))
    metrics = []
    for _ in range(3):
        state, m = trainer.chunk(state)
        metrics.append(jax.tree.map(np.asarray, m))
    mmd2 = _stack_chunks(metrics, "mmd2")  # [seeds, iterations]
    assert mmd2.shape == (2, 30) and np.isfinite(mmd2).all()
    first, last = mmd2[:, :3].mean(), mmd2[:, -5:].mean()
    assert last < 0.6 * first, (first, last)
    assert (mmd2[:, -5:].mean(axis=1) < mmd2[:, :3].mean(axis=1)).all()
    assert np.nanmean(_stack_chunks(metrics, "train_return")[:, -5:]) > 150  # and it imitates


def test_gmmil_is_weights_are_one_at_the_first_update_only():
    """GMMIL-IS: 5 TRPO updates per batch. The trainer logs the importance weights of the
    first update; a spy around the cost records those the cost receives at the last one
    (cost metrics other than ``mmd2`` are logged from the last update)."""
    config = imitation_config("gmmil-is", iterations=1, chunk_size=1)
    assert config.updates_per_batch == 5
    inner = make_gmmil(CARTPOLE, config.gmmil)

    def reward(state, batch, weights=None):
        r, m = inner.reward(state, batch, weights)
        return r, dict(m, spy_w_max=jnp.max(weights), spy_w_min=jnp.min(weights))

    trainer = Trainer(config, cost=dataclasses.replace(inner, reward=reward))
    state = trainer.init(seed_keys(config), expert_data_for(config))
    _, m = trainer.chunk(state)
    m = jax.tree.map(np.asarray, m)
    assert m["is_weight_max"].shape == (2, 1)  # [seeds, iterations]
    np.testing.assert_allclose(m["is_weight_max"], 1.0, atol=1e-4)
    np.testing.assert_allclose(m["is_weight_min"], 1.0, atol=1e-4)
    assert (m["accepted"] > 0).all()  # the policy did move between updates
    spread = np.maximum(m["spy_w_max"] - 1.0, 1.0 - m["spy_w_min"])
    assert (spread > 1e-2).all(), m


# ----------------------------------------------------------------------------- GAIL


def np_mlp(params, x):
    """The discriminator MLP (tanh hidden layers, linear output) in float64 NumPy: ``[N, out]``."""
    layers = params["params"]
    names = sorted(layers, key=lambda s: int(s.split("_")[1]))
    h = np.asarray(x, np.float64)
    for i, name in enumerate(names):
        kernel, bias = (np.asarray(layers[name][k], np.float64) for k in ("kernel", "bias"))
        h = h @ kernel + bias
        if i < len(names) - 1:
            h = np.tanh(h)
    return h


def np_logits(params, x):
    return np_mlp(params, x)[:, 0]


def softplus(a):
    return np.logaddexp(0.0, a)


class NpStandardizer:
    """GAIL's released ``nn.Standardizer``: count, mean and mean square merged by
    a = count / (count + n); std = sqrt(max(meansq − mean², 0)); (x − mean) / (std + 1e-6)."""

    def __init__(self, dim):
        self.count, self.mean, self.meansq = 0.0, np.zeros(dim), np.ones(dim)

    def update(self, x):
        x = np.asarray(x, np.float64)
        a = self.count / (self.count + len(x))
        self.mean = a * self.mean + (1 - a) * x.mean(0)
        self.meansq = a * self.meansq + (1 - a) * (x**2).mean(0)
        self.count += len(x)

    def standardize(self, x):
        std = np.sqrt(np.maximum(self.meansq - self.mean**2, 0.0))
        return (np.asarray(x, np.float64) - self.mean) / (std + 1e-6)


def np_bernoulli_entropy(ell):
    p = 1 / (1 + np.exp(-ell))
    return -(p * np.log(p) + (1 - p) * np.log(1 - p))


def np_released_gail_loss(scores_pi, scores_ex, ent_reg):
    """``TransitionClassifier``'s loss: Σ (CE(score, label) − β·H(score))·weight with
    labels 0 (policy) / 1 (expert) and weights 1/B on each side; ours is half of it."""
    ce_pi = softplus(scores_pi)  # −log(1 − σ(s)), label 0
    ce_ex = softplus(-scores_ex)  # −log σ(s), label 1
    return np.mean(ce_pi - ent_reg * np_bernoulli_entropy(scores_pi)) + np.mean(
        ce_ex - ent_reg * np_bernoulli_entropy(scores_ex)
    )


GAIL_CFG = GAILConfig(lr=0.01, hidden=(32, 32))  # the released defaults, a smaller net
GAIL_OURS = dataclasses.replace(  # this package's discriminator before issue 15
    GAIL_CFG, entropy_reg=0.0, input_norm="fixed", zero_init_output=False, discrete_head="one-hot"
)


@pytest.fixture(scope="module")
def gail():
    """Jitted GAIL for cartpole and acrobot, released defaults and the old options."""
    return {
        (spec.name, kind): jitted(make_gail(spec, cfg))
        for spec in (CARTPOLE, ACROBOT)
        for kind, cfg in (("released", GAIL_CFG), ("ours", GAIL_OURS))
    }


def one_pair_expert(spec, obs, action, pad=26):
    """One real expert pair (every resampled row is that pair) and padding rows."""
    rng = np.random.default_rng(3)
    all_obs = np.concatenate([np.asarray(obs)[None], rng.normal(size=(pad, spec.obs_dim)) * 50])
    return ExpertData(
        obs=jnp.asarray(all_obs, jnp.float32),
        actions=jnp.asarray([action] + [1] * pad, jnp.int32),
        weights=jnp.asarray([1.0] + [0.0] * pad, jnp.float32),
    )


@pytest.mark.parametrize("spec", [CARTPOLE, ACROBOT], ids=lambda s: s.name)
def test_gail_released_discriminator_matches_numpy(gail, spec):
    """Released GAIL on discrete actions: D = ½ at first (zero output layer), running input
    moments from the expert data plus every update's policy batch and expert sample,
    one logit per action on the standardised observation, the entropy-regularised loss."""
    init, reward, update = gail[(spec.name, "released")]
    rng = np.random.default_rng(70)
    # the expert's (real) rows are copies of one pair, so the resampled rows are known
    e_obs = rng.normal(size=spec.obs_dim)
    expert = one_pair_expert(spec, e_obs, 1)
    state = init(KEY, expert, random_batch(spec, 71))
    r0, _ = reward(state, random_batch(spec, 72))
    ref0 = np.log(2.0) if spec.ends_on == "failure" else -np.log(2.0)
    np.testing.assert_allclose(np.asarray(r0), ref0, rtol=1e-6)  # softplus(0) / log σ(0)

    norm = NpStandardizer(spec.obs_dim)
    norm.update(e_obs[None])  # pre-standardised with the expert data (released 'expertdata')
    for seed in (73, 74):
        batch = random_batch(spec, seed, shift=0.7)
        obs = np.asarray(batch.obs, np.float64).reshape(-1, spec.obs_dim)
        act = np.asarray(batch.action).reshape(-1)
        n = len(obs)
        params_before = state.params
        state, m = update(state, batch)
        norm.update(np.concatenate([obs, np.repeat(e_obs[None], n, 0)]))  # before the steps
        x, y = norm.standardize(obs), norm.standardize(np.repeat(e_obs[None], n, 0))
        s_pi = np_mlp(params_before, x)[np.arange(n), act]  # the taken action's logit
        s_ex = np_mlp(params_before, y)[:, 1]
        loss = np_released_gail_loss(s_pi, s_ex, 1e-3)
        assert abs(float(m["disc_loss"]) - 0.5 * loss) <= 1e-5 * max(1.0, abs(loss))
        r, _ = reward(state, batch)
        ell = np_mlp(state.params, x)[np.arange(n), act]
        ref = softplus(ell) if spec.ends_on == "failure" else -softplus(-ell)
        assert rel_err(np.asarray(r).reshape(-1), ref) <= RTOL


def test_gail_entropy_regulariser_changes_the_loss_by_its_weight(gail):
    """The regulariser enters as −β·mean H on both sides (β = 1e-3 by default)."""
    init, _, update = gail[("cartpole", "released")]
    expert = one_pair_expert(CARTPOLE, np.zeros(4), 0)
    batch = random_batch(CARTPOLE, 80)
    state = init(KEY, expert, batch)
    _, m = update(state, batch)  # logits are 0 at first: H = log 2 on both sides
    assert abs(float(m["disc_loss"]) - 0.5 * (2 * np.log(2) - 1e-3 * 2 * np.log(2))) < 1e-6


def test_gail_discriminator_loss_falls_and_accuracy_rises(gail):
    for kind in ("released", "ours"):
        init, _, update = gail[("cartpole", kind)]
        expert, _, _ = random_expert(CARTPOLE, 20)
        batch = random_batch(CARTPOLE, 21, shift=1.0)  # separable from the expert's N(0, 1)
        state = init(KEY, expert, batch)
        losses, accs = [], []
        for _ in range(30):
            state, m = update(state, batch)
            losses.append(float(m["disc_loss"]))
            accs.append(float(m["disc_accuracy"]))
        assert abs(losses[0] - np.log(2)) < 0.1  # starts near chance
        assert np.mean(losses[-5:]) < np.mean(losses[:3]) - 0.1, (kind, losses)
        assert np.mean(accs[-5:]) > np.mean(accs[:3]), (kind, accs)
        assert np.mean(accs[-5:]) > 0.8, (kind, accs)


def test_gail_one_hot_option_reward_is_softplus_logit_or_log_d(gail):
    """The old discriminator (``discrete_head='one-hot'``, fixed statistics) stays available."""
    for spec in (CARTPOLE, ACROBOT):
        init, reward, update = gail[(spec.name, "ours")]
        expert, e_obs, e_act = random_expert(spec, 30)
        batch = random_batch(spec, 31)
        state = init(KEY, expert, batch)
        state, _ = update(state, batch)  # off the initial parameters too
        r, _ = reward(state, batch)
        assert r.shape == (T, B)
        r = np.asarray(r).reshape(-1)
        _, x = np_features(spec, e_obs, e_act, batch.obs, batch.action)
        ell = np_logits(state.params, x)
        if spec.ends_on == "failure":  # −log(1 − D) = softplus(ℓ) ≥ 0
            assert rel_err(r, softplus(ell)) <= RTOL
            assert (r >= 0).all()
        else:  # ends on success: log D = log σ(ℓ) = −softplus(−ℓ) ≤ 0
            assert rel_err(r, np.log(1 / (1 + np.exp(-ell)))) <= RTOL
            assert (r <= 0).all()


def test_gail_resamples_as_many_expert_rows_as_policy_rows(gail):
    """Two real expert rows A, B (far apart) plus padding. The expert half of the loss is
    then ½ (f s_A + (1 − f) s_B), s = softplus(−ℓ): solving the logged loss for the share f
    of A must give a multiple of 1/N (N = 30 rows drawn, as many as the policy batch; M = 27
    rows or the 2 real ones would give other fractions), never a padding row, and f ≈ ½ on
    average (the two real rows weigh the same). (The old options: fixed statistics, no
    entropy term, so that the loss is linear in f.)"""
    init, _, update = gail[("cartpole", "ours")]
    obs = np.array([[2.0, 1.0, -1.0, 0.5], [-2.0, -1.0, 1.0, -0.5]])
    garbage = np.full((25, 4), 77.0)  # 27 rows in all, as elsewhere
    expert = ExpertData(
        obs=jnp.asarray(np.concatenate([obs, garbage]), jnp.float32),
        actions=jnp.asarray([0, 1] + [1] * 25, jnp.int32),
        weights=jnp.asarray([1, 1] + [0] * 25, jnp.float32),
    )
    batch = random_batch(CARTPOLE, 40)
    n = T * B
    state = init(KEY, expert, batch)
    y_ab, x = np_features(CARTPOLE, obs, np.array([0, 1]), batch.obs, batch.action)
    shares = []
    for _ in range(12):
        s_a, s_b = softplus(-np_logits(state.params, y_ab))
        policy_half = 0.5 * softplus(np_logits(state.params, x)).mean()
        assert abs(s_a - s_b) > 1e-2  # A and B are told apart by the loss
        state, m = update(state, batch)
        f = (2 * (float(m["disc_loss"]) - policy_half) - s_b) / (s_a - s_b)
        assert abs(f * n - round(f * n)) < 0.02, f * n
        assert -1e-3 <= f <= 1 + 1e-3
        shares.append(f)
    assert len({round(f * n) for f in shares}) > 1  # drawn afresh, not each real row once
    assert abs(np.mean(shares) - 0.5) < 4 * 0.5 / np.sqrt(n * len(shares))


# ----------------------------------------------------------------------------- FEM and GTAL


class NpLinearReward:
    """GAIL's released ``LinearReward`` for discrete actions (no time features), in float64
    NumPy, written from its definition: observations standardised with the expert's
    statistics; features [x, (0.01 x)²] in the block of the taken action, then one
    constant column; the simplex class doubled to [φ, −φ]; ``fit`` sets w = (μ_E − μ_π) /
    (‖·‖ + 1e-8) or w_idx = argmin(μ_π − μ_E); ``compute_reward`` is φ·w / F minus a
    running bound that starts at 0 (max for tasks cut off on success, min otherwise)."""

    def __init__(self, mean, std, n_actions, e_obs, e_act, simplex, favor_zero, w0):
        self.mean, self.std, self.n_actions = mean, std, n_actions
        self.simplex, self.favor_zero = simplex, favor_zero
        self.expert_feat = self.featurize(e_obs, e_act).mean(0)
        self.w = np.asarray(w0, np.float64)  # the random start, taken from the learner
        self.bound = 0.0

    def featurize(self, obs, act):
        x = (np.asarray(obs, np.float64).reshape(len(act), -1) - self.mean) / self.std
        f = np.concatenate([x, (0.01 * x) ** 2], axis=1)
        k = f.shape[1]
        blocked = np.zeros((len(x), k * self.n_actions))
        for a in range(self.n_actions):
            rows = np.flatnonzero(act == a)
            blocked[rows, a * k : (a + 1) * k] = f[rows]
        feat = np.concatenate([blocked, np.ones((len(x), 1))], axis=1)
        return np.concatenate([feat, -feat], axis=1) if self.simplex else feat

    def fit(self, obs, act):
        curr = self.featurize(obs, act).mean(0)
        if self.simplex:
            self.w = np.eye(len(curr))[np.argmin(curr - self.expert_feat)]
        else:
            self.w = (self.expert_feat - curr) / (np.linalg.norm(self.expert_feat - curr) + 1e-8)

    def compute_reward(self, obs, act):
        feat = self.featurize(obs, act)
        r = feat @ self.w / feat.shape[1]
        if self.favor_zero:
            self.bound = max(self.bound, r.max())
        else:
            self.bound = min(self.bound, r.min())
        return r - self.bound


def np_obs_stats(obs):
    mean, std = obs.mean(0), obs.std(0)
    return mean, np.where(std < 1e-3, 1.0, std)


def np_additive_phi(spec, mean, std, obs, act, doubled):
    """The old additive class: φ = [x, (0.01x)², 1] of x = standardise([s, onehot(a)])."""
    x = (np_raw(spec, obs, act) - mean) / std
    phi = np.concatenate([x, (0.01 * x) ** 2, np.ones((len(x), 1))], axis=1)
    return np.concatenate([phi, -phi], axis=1) if doubled else phi


@functools.cache
def linear_learner(spec, kind, features="blocked"):
    return jitted(make_linear(spec, kind, LinearConfig(features=features)))


@pytest.mark.parametrize("kind", ["fem", "gtal"])
def test_linear_features_are_action_blocked(kind):
    """φ(s, a) holds [x, (0.01x)²] in block a, zeros in the other blocks, then 1."""
    spec = ACROBOT  # 3 actions
    expert, e_obs, e_act = random_expert(spec, 55, interleave=True)
    batch = random_batch(spec, 56, shift=0.4)
    state = linear_learner(spec, kind)[0](KEY, expert, batch)
    mean, std = np_obs_stats(e_obs)
    ref = NpLinearReward(mean, std, 3, e_obs, e_act, kind == "gtal", True, state.weights)
    act = np.asarray(batch.action).reshape(-1)
    phi = linear_features(
        spec, state.feature_stats, batch.obs, batch.action, kind == "gtal", "blocked"
    )
    assert phi.shape == (T * B, (2 * spec.obs_dim * 3 + 1) * (2 if kind == "gtal" else 1))
    assert rel_err(phi, ref.featurize(batch.obs, act)) <= RTOL
    assert rel_err(state.expert_mean, ref.expert_feat) <= RTOL
    # same state, other action: the block moves, so the reward can depend on (s, a) jointly
    other = (act + 1) % 3
    phi2 = linear_features(spec, state.feature_stats, batch.obs, jnp.asarray(other), False)
    assert rel_err(phi2, ref.featurize(batch.obs, other)[:, : phi2.shape[1]]) <= RTOL


@pytest.mark.parametrize("kind", ["fem", "gtal"])
@pytest.mark.parametrize("spec", [CARTPOLE, ACROBOT], ids=lambda s: s.name)
def test_linear_reward_uses_the_weights_of_the_previous_batch(kind, spec):
    """Against the released ``LinearReward`` driven as ``ImitationOptimizer.step`` drives it:
    compute_reward(batch i) with the weights fitted on batch i − 1 (random at first), then
    fit(batch i), then compute_reward(batch i) again (the value fit) — the bound takes in
    both. Our learner: reward(state, batch i), then update(state, batch i)."""
    init, reward, update = linear_learner(spec, kind)
    expert, e_obs, e_act = random_expert(spec, 50, interleave=True)
    batches = [
        random_batch(spec, 51, shift=0.8),
        random_batch(spec, 52, shift=-0.3, scale=2.0),
        random_batch(spec, 53, shift=0.1, scale=0.7),
    ]
    state = init(KEY, expert, batches[0])
    w0 = np.asarray(state.weights, np.float64)
    if kind == "gtal":  # a random coordinate at first
        assert w0.sum() == 1.0 and np.count_nonzero(w0) == 1
    else:  # a random unit vector
        assert abs(np.linalg.norm(w0) - 1.0) < 1e-5
    mean, std = np_obs_stats(e_obs)
    favor_zero = spec.ends_on == "success"
    ref = NpLinearReward(mean, std, spec.action_dim, e_obs, e_act, kind == "gtal", favor_zero, w0)
    assert float(state.shift) == 0.0  # the released bound starts at 0, not at ±inf
    for batch in batches:
        act = np.asarray(batch.action).reshape(-1)
        r, _ = reward(state, batch)
        r_ref = ref.compute_reward(batch.obs, act)
        scale = np.abs(r_ref).max()
        np.testing.assert_allclose(np.asarray(r).reshape(-1), r_ref, atol=1e-5 * scale)
        assert (np.asarray(r) <= 0).all() if favor_zero else (np.asarray(r) >= 0).all()
        state, _ = update(state, batch)
        ref.fit(batch.obs, act)
        ref.compute_reward(batch.obs, act)  # the value fit's call
        np.testing.assert_allclose(state.weights, ref.w, atol=1e-5)
        assert abs(float(state.shift) - ref.bound) <= 1e-5 * max(scale, abs(ref.bound))


def test_linear_additive_option_keeps_the_old_class():
    """``features='additive'``: φ = [x, (0.01x)², 1] of standardise([s, onehot(a)])."""
    init, reward, update = linear_learner(CARTPOLE, "fem", "additive")
    expert, e_obs, e_act = random_expert(CARTPOLE, 60)
    b1, b2 = random_batch(CARTPOLE, 61, shift=1.5), random_batch(CARTPOLE, 62)
    state = init(KEY, expert, b1)
    mean, std = np_stats(np_raw(CARTPOLE, e_obs, e_act))
    mu_e = np_additive_phi(CARTPOLE, mean, std, e_obs, e_act, False).mean(0)
    assert rel_err(state.expert_mean, mu_e) <= RTOL
    state, _ = update(state, b1)
    gap = mu_e - np_additive_phi(CARTPOLE, mean, std, b1.obs, b1.action, False).mean(0)
    assert rel_err(state.weights, gap / np.linalg.norm(gap)) <= RTOL
    r, _ = reward(state, b2)
    phi2 = np_additive_phi(CARTPOLE, mean, std, b2.obs, b2.action, False)
    raw = phi2 @ (gap / np.linalg.norm(gap)) / phi2.shape[1]
    # shifted by the running bound, so differences between pairs are those of φ·w / F
    d = np.asarray(r).reshape(-1) - raw
    assert np.ptp(d) < 1e-4 * np.abs(raw).max()


def test_gmmil_reward_traces_at_the_mujoco_batch_of_50000_pairs():
    # The protocol's MuJoCo batch: 1,000 copies × 50 steps. n² = 2.5e9 as a Python int
    # cast to int32 raised OverflowError while tracing the reward (found profiling hopper).
    learner = make_gmmil(CARTPOLE, GMMILConfig())
    expert, _, _ = random_expert(CARTPOLE, 0)
    first = jax.eval_shape(lambda: random_batch(CARTPOLE, 1))
    big = jax.ShapeDtypeStruct((50, 1000), jnp.int32)
    obs = jax.ShapeDtypeStruct((50, 1000, CARTPOLE.obs_dim), jnp.float32)
    batch = first.replace(
        obs=obs, next_obs=obs, action=big,
        **{k: jax.ShapeDtypeStruct((50, 1000), jnp.float32) for k in (
            "reward", "terminated", "truncated", "done", "log_prob", "episode_return",
            "episode_length")},
    )
    state = jax.eval_shape(learner.init, KEY, expert, batch)
    r, metrics = jax.eval_shape(learner.reward, state, batch, None)
    assert r.shape == (50, 1000) and metrics["mmd2"].dtype == jnp.float32

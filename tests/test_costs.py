"""Cost learners (gmmil_jax.costs): GMMIL (and its importance-weighted form), GAIL, FEM, GTAL.

Each learner is driven through its ``init / reward / update`` interface on small
``Transition``s built by hand (``[T, B, ...]``) and ``ExpertData`` with padding rows,
and checked against a float64 NumPy implementation of the formula in its module
docstring, written here from those formulas:

* features x = standardise([s, onehot(a)]) with the expert's weighted mean and std;
* GMMIL: σ₁, σ₂ by the median heuristic, c = f / MMD, reward −c shifted by its batch
  extreme (≥ 0 on cartpole, which ends on failure; ≤ 0 on acrobot, which ends on success);
* GAIL: logits of the discriminator MLP evaluated in NumPy, reward softplus(ℓ) / log D,
  the balanced loss on N resampled expert rows;
* FEM / GTAL: φ = [x, (0.01x)², 1], w from μ_E − μ_π, a running extreme as the shift.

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
from gmmil_jax.config import GAILConfig, GMMILConfig, preset
from gmmil_jax.costs.gail import make_gail
from gmmil_jax.costs.gmmil import make_gmmil
from gmmil_jax.costs.linear import make_linear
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
    assert rel_err(state.bandwidths[1], median_pairs(y)) <= RTOL  # σ₂: within the expert set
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


def np_logits(params, x):
    """The discriminator MLP (tanh hidden layers, linear output) in float64 NumPy."""
    layers = params["params"]
    names = sorted(layers, key=lambda s: int(s.split("_")[1]))
    h = np.asarray(x, np.float64)
    for i, name in enumerate(names):
        kernel, bias = (np.asarray(layers[name][k], np.float64) for k in ("kernel", "bias"))
        h = h @ kernel + bias
        if i < len(names) - 1:
            h = np.tanh(h)
    return h[:, 0]


def softplus(a):
    return np.logaddexp(0.0, a)


GAIL_CFG = GAILConfig(lr=0.01, hidden=(32, 32))


@pytest.fixture(scope="module")
def gail():
    """Jitted GAIL for cartpole, and acrobot's init and reward (its update is the same code)."""
    cartpole, acrobot = make_gail(CARTPOLE, GAIL_CFG), make_gail(ACROBOT, GAIL_CFG)
    return dict(
        cartpole=jitted(cartpole), acrobot=(jax.jit(acrobot.init), jax.jit(acrobot.reward), None)
    )


def test_gail_discriminator_loss_falls_and_accuracy_rises(gail):
    init, _, update = gail["cartpole"]
    expert, _, _ = random_expert(CARTPOLE, 20)
    batch = random_batch(CARTPOLE, 21, shift=1.0)  # separable from the expert's N(0, 1)
    state = init(KEY, expert, batch)
    losses, accs = [], []
    for _ in range(30):
        state, m = update(state, batch)
        losses.append(float(m["disc_loss"]))
        accs.append(float(m["disc_accuracy"]))
    assert abs(losses[0] - np.log(2)) < 0.1  # starts near chance
    assert np.mean(losses[-5:]) < np.mean(losses[:3]) - 0.1, losses
    assert np.mean(accs[-5:]) > np.mean(accs[:3]), accs
    assert np.mean(accs[-5:]) > 0.8, accs


def test_gail_reward_is_softplus_logit_or_log_d(gail):
    for spec in (CARTPOLE, ACROBOT):
        init, reward, update = gail[spec.name]
        expert, e_obs, e_act = random_expert(spec, 30)
        batch = random_batch(spec, 31)
        state = init(KEY, expert, batch)
        if update is not None:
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
    average (the two real rows weigh the same)."""
    init, _, update = gail["cartpole"]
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


def np_linear_phi(spec, mean, std, obs, act, doubled):
    x = (np_raw(spec, obs, act) - mean) / std
    phi = np.concatenate([x, (0.01 * x) ** 2, np.ones((len(x), 1))], axis=1)
    return np.concatenate([phi, -phi], axis=1) if doubled else phi


def np_linear_raw_reward(spec, e_obs, e_act, batch, kind):
    doubled = kind == "gtal"
    mean, std = np_stats(np_raw(spec, e_obs, e_act))
    mu_e = np_linear_phi(spec, mean, std, e_obs, e_act, doubled).mean(0)
    phi = np_linear_phi(spec, mean, std, batch.obs, batch.action, doubled)
    gap = mu_e - phi.mean(0)
    if doubled:
        return phi[:, np.argmax(gap)], gap
    return phi @ (gap / np.linalg.norm(gap)), gap


@functools.cache
def linear_learner(spec, kind):
    return jitted(make_linear(spec, kind))


@pytest.mark.parametrize("kind", ["fem", "gtal"])
@pytest.mark.parametrize("spec", [CARTPOLE, ACROBOT], ids=lambda s: s.name)
def test_linear_reward_matches_numpy_with_running_shift(kind, spec):
    init, reward, update = linear_learner(spec, kind)
    expert, e_obs, e_act = random_expert(spec, 50, interleave=True)
    b1, b2 = random_batch(spec, 51, shift=0.8), random_batch(spec, 52, shift=-0.3, scale=2.0)
    state = init(KEY, expert, b1)
    failure = spec.ends_on == "failure"
    extreme = np.min if failure else np.max

    r1_raw, gap1 = np_linear_raw_reward(spec, e_obs, e_act, b1, kind)
    r1, m1 = reward(state, b1)
    # the running extreme starts at ±inf, so the first batch is shifted by its own extreme
    assert rel_err(np.asarray(r1).reshape(-1), r1_raw - extreme(r1_raw)) <= RTOL
    assert rel_err(m1["feature_gap"], np.linalg.norm(gap1)) <= RTOL
    state, _ = update(state, b1)
    assert rel_err(state.shift, extreme(r1_raw)) <= RTOL

    r2_raw, _ = np_linear_raw_reward(spec, e_obs, e_act, b2, kind)
    r2, _ = reward(state, b2)
    shift = extreme([extreme(r1_raw), extreme(r2_raw)])
    scale = np.abs(r2_raw).max()
    np.testing.assert_allclose(np.asarray(r2).reshape(-1), r2_raw - shift, atol=RTOL * scale)
    # the sign constraint (up to the ulp of recomputing r for the extreme, see GMMIL's test)
    for r in (np.asarray(r1), np.asarray(r2)):
        assert (r >= -1e-6 * scale).all() if failure else (r <= 1e-6 * scale).all()


def test_gtal_puts_all_weight_on_the_largest_gap_coordinate():
    init, reward, _ = linear_learner(CARTPOLE, "gtal")
    expert, e_obs, e_act = random_expert(CARTPOLE, 60)
    batch = random_batch(CARTPOLE, 61, shift=1.5)
    state = init(KEY, expert, batch)
    assert state.expert_mean.shape == (2 * (2 * 6 + 1),)  # [φ, −φ], φ = [x, (0.01x)², 1]
    r, _ = reward(state, batch)
    _, gap = np_linear_raw_reward(CARTPOLE, e_obs, e_act, batch, "gtal")
    i = int(np.argmax(gap))
    mean, std = np_stats(np_raw(CARTPOLE, e_obs, e_act))
    coord = np_linear_phi(CARTPOLE, mean, std, batch.obs, batch.action, True)[:, i]
    # r is that one coordinate, shifted: differences between pairs are those of φ̃_{i*}
    d = np.asarray(r).reshape(-1) - coord
    assert np.ptp(d) < 1e-4 * np.abs(coord).max()

"""Distributions and network factories (gmmil_jax.networks) against NumPy/SciPy references.

References are float64 NumPy closed forms (or ``scipy.stats.norm``); the package computes
in float32, so tolerances are a few float32 roundings of O(1) quantities (``rtol=1e-5``,
``atol=1e-5``). Sampling checks use N = 20,000 draws and a 5-sigma band on each statistic.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from gmmil_jax.networks import (
    Categorical,
    DiagGaussian,
    GaussianHead,
    ObsStats,
    make_policy,
    make_value,
    standardize,
)

RNG_SEED = 0
N_SAMPLES = 20_000


def _np_log_softmax(logits: np.ndarray) -> np.ndarray:
    logits = np.asarray(logits, np.float64)
    m = logits.max(-1, keepdims=True)
    return logits - m - np.log(np.exp(logits - m).sum(-1, keepdims=True))


def _np_gauss_kl(mp, lp, mq, lq) -> np.ndarray:
    """KL(N(mp, e^{2lp}) ‖ N(mq, e^{2lq})) summed over the last axis, float64."""
    mp, lp, mq, lq = (np.asarray(x, np.float64) for x in (mp, lp, mq, lq))
    vp, vq = np.exp(2 * lp), np.exp(2 * lq)
    return np.sum(0.5 * (np.log(vq / vp) + (vp + (mp - mq) ** 2) / vq - 1.0), axis=-1)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(RNG_SEED)


# ----------------------------------------------------------------------------- Categorical


def test_categorical_log_prob_entropy_kl_match_numpy(rng):
    logits_p = rng.normal(scale=2.0, size=(7, 5)).astype(np.float32)
    logits_q = rng.normal(scale=2.0, size=(7, 5)).astype(np.float32)
    actions = rng.integers(0, 5, size=7)
    dist = Categorical(5)

    logp = _np_log_softmax(logits_p)
    logq = _np_log_softmax(logits_q)
    p = np.exp(logp)
    want_logprob = logp[np.arange(7), actions]
    want_entropy = -np.sum(p * logp, -1)
    want_kl = np.sum(p * (logp - logq), -1)

    got_logprob = dist.log_prob(jnp.asarray(logits_p), jnp.asarray(actions, jnp.int32))
    assert got_logprob.shape == (7,)
    np.testing.assert_allclose(got_logprob, want_logprob, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(
        dist.entropy(jnp.asarray(logits_p)), want_entropy, rtol=1e-5, atol=1e-5
    )
    np.testing.assert_allclose(
        dist.kl(jnp.asarray(logits_p), jnp.asarray(logits_q)), want_kl, rtol=1e-5, atol=1e-5
    )
    # The argument order matters: KL is not symmetric on these logits.
    assert not np.allclose(want_kl, np.sum(np.exp(logq) * (logq - logp), -1), rtol=1e-2)
    np.testing.assert_array_equal(dist.mode(jnp.asarray(logits_p)), logits_p.argmax(-1))


def test_categorical_kl_self_is_zero_and_kl_nonnegative(rng):
    dist = Categorical(5)
    p = jnp.asarray(rng.normal(scale=3.0, size=(50, 5)), jnp.float32)
    q = jnp.asarray(rng.normal(scale=3.0, size=(50, 5)), jnp.float32)
    np.testing.assert_allclose(dist.kl(p, p), 0.0, atol=1e-6)
    assert np.all(np.asarray(dist.kl(p, q)) >= -1e-6)
    assert np.all(np.asarray(dist.kl(p, q)) > 1e-4)  # distinct logits: strictly positive
    # KL is invariant to a constant shift of either logit vector (softmax normalisation).
    np.testing.assert_allclose(dist.kl(p + 3.0, q - 2.0), dist.kl(p, q), rtol=1e-4, atol=1e-5)


def test_categorical_sample_frequencies_match_probabilities(rng):
    dist = Categorical(5)
    logits = rng.normal(size=5).astype(np.float32)
    probs = np.exp(_np_log_softmax(logits))
    samples = dist.sample(jax.random.key(1), jnp.broadcast_to(jnp.asarray(logits), (N_SAMPLES, 5)))
    samples = np.asarray(samples)
    assert samples.shape == (N_SAMPLES,) and samples.dtype == np.int32
    assert samples.min() >= 0 and samples.max() < 5
    freq = np.bincount(samples, minlength=5) / N_SAMPLES
    band = 5.0 * np.sqrt(probs * (1 - probs) / N_SAMPLES)
    assert np.all(np.abs(freq - probs) < band), (freq, probs)


def test_categorical_uniform_params():
    logits = Categorical(4).uniform_params((2, 3))
    assert logits.shape == (2, 3, 4)
    np.testing.assert_allclose(jax.nn.softmax(logits), 0.25)


# ----------------------------------------------------------------------------- DiagGaussian


def test_diag_gaussian_log_prob_matches_scipy(rng):
    mean = rng.normal(size=(7, 5)).astype(np.float32)
    log_std = rng.uniform(-1.0, 1.0, size=(7, 5)).astype(np.float32)
    actions = rng.normal(scale=2.0, size=(7, 5)).astype(np.float32)
    want = scipy.stats.norm.logpdf(
        actions.astype(np.float64), mean.astype(np.float64), np.exp(log_std.astype(np.float64))
    ).sum(-1)
    got = DiagGaussian(5).log_prob((jnp.asarray(mean), jnp.asarray(log_std)), jnp.asarray(actions))
    assert got.shape == (7,)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)


def test_diag_gaussian_entropy_and_kl_closed_forms(rng):
    dist = DiagGaussian(5)
    mp, mq = (rng.normal(size=(7, 5)).astype(np.float32) for _ in range(2))
    lp, lq = (rng.uniform(-1.0, 1.0, size=(7, 5)).astype(np.float32) for _ in range(2))
    p = (jnp.asarray(mp), jnp.asarray(lp))
    q = (jnp.asarray(mq), jnp.asarray(lq))

    want_entropy = scipy.stats.norm.entropy(scale=np.exp(lp.astype(np.float64))).sum(-1)
    got_entropy = dist.entropy(p)
    assert got_entropy.shape == (7,)
    np.testing.assert_allclose(got_entropy, want_entropy, rtol=1e-5, atol=1e-5)

    got_kl = dist.kl(p, q)
    assert got_kl.shape == (7,)
    np.testing.assert_allclose(got_kl, _np_gauss_kl(mp, lp, mq, lq), rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(dist.mode(p), mp)


def test_diag_gaussian_entropy_broadcasts_over_batch():
    # A state-independent log-std of shape [D] with a batched mean: entropy is per sample.
    dist = DiagGaussian(3)
    log_std = jnp.array([0.1, -0.2, 0.3])
    ent = dist.entropy((jnp.zeros((4, 3)), log_std))
    assert ent.shape == (4,)
    np.testing.assert_allclose(
        ent, np.sum(np.asarray(log_std) + 0.5 * np.log(2 * np.pi * np.e)), rtol=1e-6
    )


def test_diag_gaussian_kl_self_is_zero_and_kl_nonnegative(rng):
    dist = DiagGaussian(4)
    p = (
        jnp.asarray(rng.normal(size=(50, 4)), jnp.float32),
        jnp.asarray(rng.uniform(-1, 1, (50, 4)), jnp.float32),
    )
    q = (
        jnp.asarray(rng.normal(size=(50, 4)), jnp.float32),
        jnp.asarray(rng.uniform(-1, 1, (50, 4)), jnp.float32),
    )
    np.testing.assert_allclose(dist.kl(p, p), 0.0, atol=1e-6)
    kl = np.asarray(dist.kl(p, q))
    assert np.all(kl >= -1e-6) and np.all(kl > 1e-4)
    # Same means, different widths: only the variance terms contribute (and stay ≥ 0).
    kl_std = np.asarray(dist.kl(p, (p[0], q[1])))
    np.testing.assert_allclose(kl_std, _np_gauss_kl(p[0], p[1], p[0], q[1]), rtol=1e-5, atol=1e-6)


def test_diag_gaussian_sample_moments():
    dist = DiagGaussian(3)
    mean = jnp.array([1.0, -2.0, 0.5])
    log_std = jnp.array([0.0, np.log(0.3), np.log(2.0)], jnp.float32)
    params = (jnp.broadcast_to(mean, (N_SAMPLES, 3)), jnp.broadcast_to(log_std, (N_SAMPLES, 3)))
    x = np.asarray(dist.sample(jax.random.key(2), params), np.float64)
    assert x.shape == (N_SAMPLES, 3)
    std = np.exp(np.asarray(log_std, np.float64))
    # Standard errors: std/√N for the mean, ≈ std/√(2N) for the sample std.
    assert np.all(np.abs(x.mean(0) - np.asarray(mean)) < 5 * std / np.sqrt(N_SAMPLES))
    assert np.all(np.abs(x.std(0) - std) < 5 * std / np.sqrt(2 * N_SAMPLES))
    # Independent coordinates.
    corr = np.corrcoef(x.T)[np.triu_indices(3, 1)]
    assert np.all(np.abs(corr) < 5 / np.sqrt(N_SAMPLES))


def test_diag_gaussian_uniform_params_not_defined():
    with pytest.raises(NotImplementedError):
        DiagGaussian(2).uniform_params((3,))


# ----------------------------------------------------------------------------- factories


def test_discrete_policy_shapes_and_near_uniform_init(rng):
    policy = make_policy(obs_dim=4, action_dim=3, discrete=True, hidden=(16, 16))
    assert isinstance(policy.dist, Categorical) and policy.dist.num_actions == 3
    params = jax.jit(policy.init)(jax.random.key(0))
    stats = ObsStats.identity(4)
    obs = jnp.asarray(rng.normal(scale=3.0, size=(2, 6, 4)), jnp.float32)
    logits = jax.jit(policy.apply)(params, stats, obs)
    assert logits.shape == (2, 6, 3)
    # Small last layer (scale 0.01): the initial policy is uniform to within ~1%; a
    # unit-scale last layer would give logits of O(1) and probabilities far from 1/3.
    probs = np.asarray(jax.nn.softmax(logits))
    assert np.max(np.abs(probs - 1.0 / 3.0)) < 0.02
    # ... but not exactly uniform: the output depends on the observation.
    assert np.ptp(np.asarray(logits)[..., 0]) > 0


def test_continuous_policy_shapes_and_state_independent_log_std(rng):
    policy = make_policy(obs_dim=4, action_dim=2, discrete=False, hidden=(16,))
    assert isinstance(policy.dist, DiagGaussian) and policy.dist.action_dim == 2
    params = jax.jit(policy.init)(jax.random.key(0))
    stats = ObsStats.identity(4)
    obs = jnp.asarray(rng.normal(scale=3.0, size=(6, 4)), jnp.float32)
    apply = jax.jit(policy.apply)
    mean, log_std = apply(params, stats, obs)
    assert mean.shape == (6, 2) and log_std.shape == (6, 2)
    np.testing.assert_array_equal(log_std, 0.0)
    assert np.max(np.abs(np.asarray(mean))) < 0.05  # small last layer: mean ≈ 0

    # Set the free log-std parameter to arbitrary values: every row reports exactly it,
    # whatever the observation.
    new_log_std = jnp.array([0.3, -0.7], jnp.float32)
    inner = dict(params["params"])
    assert inner["log_std"].shape == (2,)
    inner["log_std"] = new_log_std
    params2 = {**params, "params": inner}
    _, log_std2 = apply(params2, stats, obs)
    _, log_std3 = apply(params2, stats, obs[::-1] * 5.0 + 1.0)
    np.testing.assert_array_equal(log_std2, np.broadcast_to(new_log_std, (6, 2)))
    np.testing.assert_array_equal(log_std3, log_std2)


def test_gaussian_head_init_log_std():
    head = GaussianHead(hidden=(4,), action_dim=3, init_log_std=-0.5)
    _, log_std = jax.jit(lambda k, x: head.apply(head.init(k, x), x))(
        jax.random.key(0), jnp.ones((5, 2))
    )
    np.testing.assert_allclose(log_std, -0.5)


def test_policy_apply_standardizes_observations(rng):
    policy = make_policy(obs_dim=3, action_dim=4, discrete=True, hidden=(8,))
    params = jax.jit(policy.init)(jax.random.key(3))
    # Scale up the last layer so the logits are sensitive to the input.
    params = jax.tree.map(lambda x: np.asarray(x) * 50.0, params)
    apply = jax.jit(policy.apply)
    obs = rng.normal(loc=10.0, scale=4.0, size=(9, 3)).astype(np.float32)
    stats = ObsStats(jnp.array([10.0, 9.0, 11.0]), jnp.array([4.0, 2.0, 8.0]))
    manual = (obs.astype(np.float64) - np.asarray(stats.mean)) / np.asarray(stats.std)
    got = apply(params, stats, jnp.asarray(obs))
    want = apply(params, ObsStats.identity(3), jnp.asarray(manual, jnp.float32))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    # Without the stats the answer differs (so the check above is not vacuous).
    assert not np.allclose(apply(params, ObsStats.identity(3), jnp.asarray(obs)), want, atol=1e-3)


def test_value_output_shape(rng):
    value = make_value(obs_dim=3, hidden=(8, 8))
    params = jax.jit(value.init)(jax.random.key(0))
    stats = ObsStats.identity(3)
    apply = jax.jit(value.apply)
    out = apply(params, stats, jnp.asarray(rng.normal(size=(11, 3)), jnp.float32))
    assert out.shape == (11,)
    out_tb = apply(params, stats, jnp.asarray(rng.normal(size=(5, 4, 3)), jnp.float32))
    assert out_tb.shape == (5, 4)
    assert np.ptp(np.asarray(out)) > 0


def test_obs_stats_from_data_and_standardize_match_numpy(rng):
    x = rng.normal(loc=[1.0, -5.0, 100.0], scale=[0.5, 3.0, 20.0], size=(4, 6, 3))
    x[..., 2] = 7.0  # a constant feature: std clipped to min_std
    x = x.astype(np.float32)
    stats = ObsStats.from_data(jnp.asarray(x), min_std=1e-3)
    flat = x.reshape(-1, 3).astype(np.float64)
    want_mean = flat.mean(0)
    want_std = np.maximum(flat.std(0), 1e-3)  # population std (ddof=0)
    np.testing.assert_allclose(stats.mean, want_mean, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(stats.std, want_std, rtol=1e-5, atol=1e-6)
    assert np.asarray(stats.std)[2] == pytest.approx(1e-3)

    z = standardize(jnp.asarray(x), stats)
    assert z.shape == x.shape
    np.testing.assert_allclose(z, (x - want_mean) / want_std, rtol=1e-4, atol=1e-4)
    zf = np.asarray(z).reshape(-1, 3)
    np.testing.assert_allclose(zf[:, :2].mean(0), 0.0, atol=1e-5)
    np.testing.assert_allclose(zf[:, :2].std(0), 1.0, rtol=1e-5)

    ident = ObsStats.identity(3)
    np.testing.assert_array_equal(standardize(jnp.asarray(x), ident), x)

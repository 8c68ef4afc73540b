"""TRPO pieces (gmmil_jax.trpo) against independent references.

* ``gae``: a plain Python double loop over B and T, and three cases worked by hand.
* ``conjugate_gradient``: ``jnp.linalg.solve`` on a well-conditioned SPD system, the
  closed form of one CG step, and the monotone decrease of the A-norm of the error.
* ``fisher_vector_product``: ``jax.hessian`` of the mean KL, and the exact Fisher matrix
  E_s E_{a~π}[∇log π ∇log π^T] (categorical), resp. J_μ^T Σ^{-1} J_μ + 2 J_σ^T J_σ
  (diagonal Gaussian), accumulated in float64 NumPy.
* ``backtracking_line_search``: 1-D objectives whose accepted fraction is known.
* ``trpo_step``: KL and surrogate recomputed in float64 NumPy from the old/new params.
* ``fit_value``: loss on a toy regression, and PopArt's output preservation.

Everything runs in float32 (the package's dtype); tolerances are stated where used.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from gmmil_jax.config import TRPOConfig, ValueConfig
from gmmil_jax.networks import Categorical, ObsStats, make_policy, make_value
from gmmil_jax.trpo import (
    ValueState,
    _rescale_output_layer,
    backtracking_line_search,
    conjugate_gradient,
    fisher_vector_product,
    fit_value,
    gae,
    init_value_state,
    trpo_step,
    value_predict,
)


def _np_log_softmax(logits) -> np.ndarray:
    logits = np.asarray(logits, np.float64)
    m = logits.max(-1, keepdims=True)
    return logits - m - np.log(np.exp(logits - m).sum(-1, keepdims=True))


# ----------------------------------------------------------------------------- gae


def _gae_loops(rewards, values, next_values, terminated, done, gamma, lam):
    """Reference GAE: explicit loops over envs and (backwards) time, float64."""
    T, B = rewards.shape
    adv = np.zeros((T, B))
    for b in range(B):
        next_adv = 0.0
        for t in reversed(range(T)):
            delta = (
                rewards[t, b]
                + gamma * (1.0 - float(terminated[t, b])) * next_values[t, b]
                - values[t, b]
            )
            next_adv = delta + gamma * lam * (1.0 - float(done[t, b])) * next_adv
            adv[t, b] = next_adv
    return adv, adv + values


def test_gae_matches_python_loops():
    rng = np.random.default_rng(0)
    T, B = 12, 4
    rewards = rng.normal(size=(T, B)).astype(np.float32)
    values = rng.normal(size=(T, B)).astype(np.float32)
    # Bootstrap values far from the others, so bootstrapping (or not) is visible.
    next_values = (10.0 + rng.normal(size=(T, B))).astype(np.float32)
    terminated = np.zeros((T, B), bool)
    truncated = np.zeros((T, B), bool)
    terminated[3, 0] = terminated[8, 1] = True  # episodes that terminate
    truncated[5, 0] = truncated[2, 2] = True  # time-limit truncations: bootstrap
    terminated[6, 3] = truncated[9, 3] = True
    # Env 1's last step is the rollout end (not done): it bootstraps from next_values[-1].
    done = terminated | truncated
    gamma, lam = 0.99, 0.95

    want_adv, want_tgt = _gae_loops(rewards, values, next_values, terminated, done, gamma, lam)
    adv, tgt = gae(
        jnp.asarray(rewards),
        jnp.asarray(values),
        jnp.asarray(next_values),
        jnp.asarray(terminated),
        jnp.asarray(done),
        gamma,
        lam,
    )
    assert adv.shape == (T, B) and tgt.shape == (T, B)
    np.testing.assert_allclose(adv, want_adv, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(tgt, want_tgt, rtol=1e-5, atol=1e-4)

    # Sanity of the reference itself on the flagged steps: a truncation bootstraps,
    # a termination does not, and both cut the recursion.
    np.testing.assert_allclose(
        want_adv[5, 0], rewards[5, 0] + gamma * next_values[5, 0] - values[5, 0], rtol=1e-6
    )
    np.testing.assert_allclose(want_adv[3, 0], rewards[3, 0] - values[3, 0], rtol=1e-6)


@pytest.mark.parametrize(
    "terminated, done, want_adv",
    [
        # t=1 terminates: δ1 = 2 − 1 = 1, A1 = 1; δ2 = 3 + .9·4 − 1.5 = 5.1 (rollout end);
        # δ0 = 1 + .9·1 − .5 = 1.4, A0 = 1.4 + .9·.8·1 = 2.12.
        ([0, 1, 0], [0, 1, 0], [2.12, 1.0, 5.1]),
        # t=1 truncated: δ1 = 2 + .9·2 − 1 = 2.8, A1 = 2.8; A0 = 1.4 + .72·2.8 = 3.416.
        ([0, 0, 0], [0, 1, 0], [3.416, 2.8, 5.1]),
        # No episode end: A1 = 2.8 + .72·5.1 = 6.472; A0 = 1.4 + .72·6.472 = 6.05984.
        ([0, 0, 0], [0, 0, 0], [6.05984, 6.472, 5.1]),
    ],
)
def test_gae_hand_computed(terminated, done, want_adv):
    rewards = jnp.array([[1.0], [2.0], [3.0]])
    values = jnp.array([[0.5], [1.0], [1.5]])
    next_values = jnp.array([[1.0], [2.0], [4.0]])
    adv, tgt = gae(
        rewards,
        values,
        next_values,
        jnp.array(terminated, bool)[:, None],
        jnp.array(done, bool)[:, None],
        gamma=0.9,
        lam=0.8,
    )
    np.testing.assert_allclose(adv[:, 0], want_adv, rtol=1e-6)
    np.testing.assert_allclose(tgt[:, 0], np.array(want_adv) + [0.5, 1.0, 1.5], rtol=1e-6)


# ----------------------------------------------------------------------------- CG


def _spd(n: int, seed: int, lo: float = 1.0, hi: float = 10.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (q * rng.uniform(lo, hi, size=n)) @ q.T


def test_conjugate_gradient_solves_spd_system():
    n = 20
    a = _spd(n, 0)
    b = np.random.default_rng(1).normal(size=n)
    a32, b32 = jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32)
    x = conjugate_gradient(lambda v: a32 @ v, b32, iters=n)
    want = jnp.linalg.solve(a32, b32)
    # cond(A) ≤ 10: float32 CG converges to a few float32 roundings.
    np.testing.assert_allclose(x, want, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-4, atol=1e-4)
    # More iterations than needed: the tolerance freezes x (no NaN from 0/0).
    x_many = conjugate_gradient(lambda v: a32 @ v, b32, iters=5 * n)
    assert np.all(np.isfinite(np.asarray(x_many)))
    np.testing.assert_allclose(x_many, want, rtol=1e-4, atol=1e-4)


def test_conjugate_gradient_one_step_closed_form():
    # From x0 = 0 the first CG iterate is the exact line minimiser along b: (bᵀb / bᵀAb) b.
    a = _spd(6, 2)
    b = np.random.default_rng(3).normal(size=6)
    x1 = conjugate_gradient(
        lambda v: jnp.asarray(a, jnp.float32) @ v, jnp.asarray(b, jnp.float32), 1
    )
    np.testing.assert_allclose(x1, (b @ b) / (b @ a @ b) * b, rtol=1e-5, atol=1e-6)


def test_conjugate_gradient_error_decreases():
    n = 20
    a = _spd(n, 4, lo=1.0, hi=100.0)
    b = np.random.default_rng(5).normal(size=n)
    a32, b32 = jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32)
    x_star = np.linalg.solve(a, b)
    # A traced iteration count turns the fori_loop into a while_loop: one compilation.
    solve = jax.jit(lambda k: conjugate_gradient(lambda v: a32 @ v, b32, iters=k))
    residuals, a_errors = [], []
    for k in range(1, 13):
        x = np.asarray(solve(k), np.float64)
        residuals.append(np.linalg.norm(a @ x - b))
        e = x - x_star
        a_errors.append(np.sqrt(e @ a @ e))
    assert residuals[9] < 0.5 * residuals[1]  # after 10 vs after 2 iterations
    # The A-norm of the error is non-increasing along CG iterates (Nocedal & Wright Thm 5.2).
    a_errors = np.array(a_errors)
    assert np.all(a_errors[1:] <= a_errors[:-1] * (1 + 1e-4) + 1e-5), a_errors
    assert a_errors[-1] < 0.1 * a_errors[0]


def test_conjugate_gradient_zero_rhs():
    x = conjugate_gradient(lambda v: 3.0 * v, jnp.zeros(5), iters=10)
    np.testing.assert_array_equal(x, 0.0)


# ----------------------------------------------------------------------------- FVP / Fisher


@functools.cache
def _tiny_problem(discrete: bool):
    """Tiny policy with perturbed params (non-uniform π), a batch of 8 observations, the
    mean-KL function around those params and its Hessian (computed once per policy kind).
    """
    if discrete:
        policy = make_policy(obs_dim=3, action_dim=4, discrete=True, hidden=(5,))
    else:
        policy = make_policy(obs_dim=3, action_dim=2, discrete=False, hidden=(5,))
    key_init, key_noise, key_obs = jax.random.split(jax.random.key(0), 3)
    params = jax.jit(policy.init)(key_init)
    flat, unravel = ravel_pytree(params)
    flat = flat + 0.5 * jax.random.normal(key_noise, flat.shape)
    obs = jax.random.normal(key_obs, (8, 3))
    stats = ObsStats.identity(3)
    outputs = jax.jit(lambda f: policy.apply(unravel(f), stats, obs))
    old = jax.lax.stop_gradient(outputs(flat))

    def kl_fn(f):
        return jnp.mean(policy.dist.kl(old, outputs(f)))

    hess = np.asarray(jax.jit(jax.hessian(kl_fn))(flat), np.float64)
    fvp = jax.jit(lambda v, damping: fisher_vector_product(kl_fn, flat, v, damping))
    return flat, obs, outputs, hess, fvp


@pytest.mark.parametrize("discrete", [True, False], ids=["categorical", "gaussian"])
def test_fisher_vector_product_matches_hessian(discrete):
    flat, _, _, hess, fvp = _tiny_problem(discrete)
    damping = 0.1
    for i in range(3):
        v = jax.random.normal(jax.random.key(10 + i), flat.shape)
        got = np.asarray(fvp(v, damping), np.float64)
        want = hess @ np.asarray(v, np.float64) + damping * np.asarray(v, np.float64)
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4 * np.abs(want).max())
        # The damping term is really there (and the Fisher part is not negligible).
        assert np.linalg.norm(got - damping * np.asarray(v)) > 0.1 * np.linalg.norm(got)


def test_kl_hessian_is_exact_fisher_categorical():
    flat, _, outputs, hess, fvp = _tiny_problem(True)
    jac = jax.jit(jax.jacobian(lambda f: jax.nn.log_softmax(outputs(f))))(flat)
    jac = np.asarray(jac, np.float64)  # [N, A, P]
    probs = np.exp(_np_log_softmax(outputs(flat)))  # [N, A]
    n, n_act, _ = jac.shape
    fisher = np.zeros((flat.size, flat.size))
    for i in range(n):
        for a in range(n_act):  # exact expectation over actions, weighted by π(a|s)
            fisher += probs[i, a] * np.outer(jac[i, a], jac[i, a])
    fisher /= n
    assert np.all(probs.max(-1) - probs.min(-1) > 0.01)  # π is not uniform
    np.testing.assert_allclose(hess, fisher, atol=1e-4 * np.abs(fisher).max())
    # And the FVP uses it: (F + δI) v.
    v = np.random.default_rng(0).normal(size=flat.size)
    want = fisher @ v + 0.05 * v
    got = fvp(jnp.asarray(v, jnp.float32), 0.05)
    np.testing.assert_allclose(got, want, rtol=1e-3, atol=1e-4 * np.abs(want).max())


def test_kl_hessian_is_exact_fisher_gaussian():
    flat, obs, outputs, hess, _ = _tiny_problem(False)
    jac_mean, jac_lstd = (
        np.asarray(j, np.float64) for j in jax.jit(jax.jacobian(outputs))(flat)
    )  # [N, D, P] each
    _, log_std = outputs(flat)
    inv_var = np.exp(-2.0 * np.asarray(log_std, np.float64))  # [N, D]
    assert np.ptp(inv_var) > 0.1  # perturbed log-std: the weighting is visible
    # Fisher of N(μ, σ²) in (μ, log σ): diag(1/σ², 2), no cross terms.
    fisher = (
        np.einsum("nd,ndp,ndq->pq", inv_var, jac_mean, jac_mean)
        + 2.0 * np.einsum("ndp,ndq->pq", jac_lstd, jac_lstd)
    ) / obs.shape[0]
    np.testing.assert_allclose(hess, fisher, atol=1e-4 * np.abs(fisher).max())


# ----------------------------------------------------------------------------- line search


def _line_search(objective_and_kl, x0=(0.0,), expected=1.0, max_kl=1.0, k=10, accept_ratio=0.5):
    """Line search from ``x0`` along the unit step Δ = 1 with gᵀΔ = ``expected`` (jitted)."""
    return jax.jit(
        lambda x: backtracking_line_search(
            objective_and_kl, x, jnp.ones(1), jnp.float32(expected), max_kl, k, accept_ratio
        )
    )(jnp.array(x0, jnp.float32))


def test_line_search_accepts_largest_sufficient_fraction():
    # L(x) = x − 3x², gᵀΔ = 1: gain f − 3f² ≥ ½ f ⇔ f ≤ 1/6, so f = 1/8 is the largest.
    new, accepted, fraction, kl = _line_search(lambda x: (x[0] - 3.0 * x[0] ** 2, x[0] ** 2))
    assert bool(accepted)
    assert float(fraction) == pytest.approx(0.125)
    np.testing.assert_allclose(new, [0.125], rtol=1e-6)
    assert float(kl) == pytest.approx(0.125**2, rel=1e-5)


def test_line_search_respects_kl_limit():
    # Always improving linear objective; KL = x² ≤ 2·max_kl = 0.1 ⇔ f ≤ 0.316 → f = 1/4.
    new, accepted, fraction, kl = _line_search(lambda x: (x[0], x[0] ** 2), max_kl=0.05)
    assert bool(accepted)
    assert float(fraction) == pytest.approx(0.25)
    np.testing.assert_allclose(new, [0.25], rtol=1e-6)
    assert float(kl) <= 0.1


@pytest.mark.parametrize("bad", [np.nan, np.inf], ids=["nan", "inf"])
def test_line_search_skips_nonfinite_candidates(bad):
    # The full step gives NaN / +inf (an "infinite gain"); the half step is fine.
    def obj(x):
        return jnp.where(x[0] > 0.75, bad, x[0]), 0.0 * x[0]

    _, accepted, fraction, _ = _line_search(obj)
    assert bool(accepted) and float(fraction) == pytest.approx(0.5)

    # A NaN KL is not "within the trust region" either.
    def obj_kl(x):
        return x[0], jnp.where(x[0] > 0.75, jnp.nan, 0.0)

    _, accepted, fraction, _ = _line_search(obj_kl)
    assert bool(accepted) and float(fraction) == pytest.approx(0.5)


def test_line_search_all_rejected_leaves_params_unchanged():
    # Every step makes things worse.
    new, accepted, fraction, kl = _line_search(
        lambda x: (-((x[0] - 0.7) ** 2), 0.0 * x[0]), x0=(0.7,), accept_ratio=0.1
    )
    assert not bool(accepted)
    np.testing.assert_array_equal(new, np.float32([0.7]))
    assert float(fraction) == 0.0 and float(kl) == 0.0
    # Improving but always beyond the trust region: also rejected.
    new, accepted, _, _ = _line_search(lambda x: (x[0], 1.0 + x[0]), max_kl=0.1, k=5)
    assert not bool(accepted)
    np.testing.assert_array_equal(new, [0.0])


# ----------------------------------------------------------------------------- trpo_step


def _np_kl(policy, old_out, new_out) -> np.ndarray:
    """Mean KL(old ‖ new) over the batch, float64 closed forms."""
    if isinstance(policy.dist, Categorical):
        lp, lq = _np_log_softmax(old_out), _np_log_softmax(new_out)
        return float(np.mean(np.sum(np.exp(lp) * (lp - lq), -1)))
    (mp, lp), (mq, lq) = [tuple(np.asarray(x, np.float64) for x in o) for o in (old_out, new_out)]
    vp, vq = np.exp(2 * lp), np.exp(2 * lq)
    return float(np.mean(np.sum(lq - lp + (vp + (mp - mq) ** 2) / (2 * vq) - 0.5, -1)))


def _np_logp(policy, out, actions) -> np.ndarray:
    if isinstance(policy.dist, Categorical):
        return _np_log_softmax(out)[np.arange(len(actions)), np.asarray(actions)]
    mean, log_std = (np.asarray(x, np.float64) for x in out)
    z = (np.asarray(actions, np.float64) - mean) / np.exp(log_std)
    return -0.5 * np.sum(z**2 + 2 * log_std + np.log(2 * np.pi), -1)


@functools.cache
def _trpo_problem(discrete: bool):
    """Tiny policy, a batch of 200 sampled from it, and one compiled ``trpo_step``.

    ``max_kl``, ``accept_ratio``, ``cg_damping`` and ``cg_iters`` enter the step only
    arithmetically (or as a loop bound), so they are passed traced: every test of one
    policy kind shares one compilation. The categorical step uses the whole batch for
    Fisher-vector products (so its trust region can be checked exactly); the Gaussian
    one the default random 10%.
    """
    fvp_fraction = 1.0 if discrete else 0.1
    action_dim = 3 if discrete else 2
    policy = make_policy(obs_dim=3, action_dim=action_dim, discrete=discrete, hidden=(8,))
    params = jax.jit(policy.init)(jax.random.key(0))
    stats = ObsStats.identity(3)
    rng = np.random.default_rng(0)
    obs = jnp.asarray(rng.normal(size=(200, 3)), jnp.float32)
    apply = jax.jit(policy.apply)
    # Actions drawn from the initial policy (in NumPy: no eager JAX ops to compile).
    out = apply(params, stats, obs)
    if discrete:
        probs = np.exp(_np_log_softmax(out))
        actions = (probs.cumsum(-1) < rng.uniform(size=(200, 1))).sum(-1).clip(0, action_dim - 1)
        actions = jnp.asarray(actions, jnp.int32)
    else:
        mean, log_std = (np.asarray(x, np.float64) for x in out)
        actions = jnp.asarray(mean + np.exp(log_std) * rng.normal(size=mean.shape), jnp.float32)

    @jax.jit
    def step(p, adv, max_kl, accept_ratio, cg_damping=0.1, cg_iters=10):
        config = TRPOConfig(
            max_kl=max_kl,
            accept_ratio=accept_ratio,
            cg_damping=cg_damping,
            cg_iters=cg_iters,
            fvp_fraction=fvp_fraction,
        )
        return trpo_step(policy, p, stats, obs, actions, adv, jax.random.key(7), config)

    return policy, params, stats, obs, actions, step, apply


def _favouring_advantages(discrete: bool, actions) -> jax.Array:
    """Advantages that favour action 0 (discrete) or a₀ − a₁ large (continuous).

    Standardised, then offset by 0.25 so that L(θ_old) = mean(A) ≠ 0 (a reported "gain"
    that forgot to subtract L(θ_old) would show).
    """
    actions = np.asarray(actions, np.float64)
    adv = np.where(actions == 0, 1.0, -0.5) if discrete else actions[:, 0] - actions[:, 1]
    return jnp.asarray((adv - adv.mean()) / adv.std() + 0.25, jnp.float32)


def _check_trpo_outcome(
    policy, apply, params, new_params, stats, obs, actions, adv, metrics, max_kl
):
    """Either an accepted step within 2·max_kl that improves the surrogate, or no change."""
    old_out = apply(params, stats, obs)
    new_out = apply(new_params, stats, obs)
    flat_old, _ = ravel_pytree(params)
    flat_new, _ = ravel_pytree(new_params)
    assert np.all(np.isfinite(np.asarray(flat_new)))
    if float(metrics.accepted) == 1.0:
        kl = _np_kl(policy, old_out, new_out)
        assert 0.0 < kl <= 2.0 * max_kl
        ratio = np.exp(_np_logp(policy, new_out, actions) - _np_logp(policy, old_out, actions))
        adv64 = np.asarray(adv, np.float64)
        gain = float(np.mean(ratio * adv64) - np.mean(adv64))
        assert gain > 0.0
        # The reported diagnostics agree with the independent computation.
        np.testing.assert_allclose(float(metrics.kl), kl, rtol=2e-2, atol=1e-6)
        np.testing.assert_allclose(float(metrics.improvement), gain, rtol=2e-2, atol=1e-6)
        assert 0.0 < float(metrics.step_fraction) <= 1.0
    else:
        assert float(metrics.accepted) == 0.0
        np.testing.assert_array_equal(flat_new, flat_old)
        assert float(metrics.step_fraction) == 0.0
        assert float(metrics.kl) == 0.0


@pytest.mark.parametrize("discrete", [True, False], ids=["categorical", "gaussian"])
def test_trpo_step_accepted_within_trust_region(discrete):
    policy, params, stats, obs, actions, step, apply = _trpo_problem(discrete)
    adv = _favouring_advantages(discrete, actions)
    max_kl = 0.01
    new_params, metrics = step(params, adv, max_kl, 0.1)
    _check_trpo_outcome(
        policy, apply, params, new_params, stats, obs, actions, adv, metrics, max_kl
    )
    assert float(metrics.accepted) == 1.0
    # A natural step sized to the trust region: for a KL this small the quadratic model
    # is good, so KL ≈ fraction² · max_kl (measured: 1.1× and 1.4×; the Gaussian's
    # Fisher comes from a 10% subsample).
    frac = float(metrics.step_fraction)
    assert 0.5 * max_kl * frac**2 < float(metrics.kl) <= 2 * max_kl
    assert float(metrics.grad_norm) > 0.0
    # The favoured actions became more likely.
    old_out = apply(params, stats, obs)
    new_out = apply(new_params, stats, obs)
    if discrete:
        p_old = np.exp(_np_log_softmax(old_out))[:, 0]
        p_new = np.exp(_np_log_softmax(new_out))[:, 0]
        assert np.mean(p_new) > np.mean(p_old)
    else:
        shift = np.mean(np.asarray(new_out[0]) - np.asarray(old_out[0]), 0)
        assert shift[0] > 0 > shift[1]


@functools.cache
def _categorical_batch_kl_hessian():
    """Hessian of the full-batch mean KL(π_θ0 ‖ π_θ) at θ0 and ∇L(θ0), by our own code."""
    policy, params, stats, obs, actions, _, apply = _trpo_problem(True)
    flat, unravel = ravel_pytree(params)
    old_logits = apply(params, stats, obs)
    logp_old = jax.nn.log_softmax(old_logits)[jnp.arange(obs.shape[0]), actions]

    def kl_fn(f):
        lp = jax.nn.log_softmax(old_logits)
        lq = jax.nn.log_softmax(policy.apply(unravel(f), stats, obs))
        return jnp.mean(jnp.sum(jnp.exp(lp) * (lp - lq), -1))

    def surrogate(f, adv):
        lq = jax.nn.log_softmax(policy.apply(unravel(f), stats, obs))
        return jnp.mean(jnp.exp(lq[jnp.arange(obs.shape[0]), actions] - logp_old) * adv)

    hess = np.asarray(jax.jit(jax.hessian(kl_fn))(flat), np.float64)
    grad = jax.jit(jax.grad(surrogate))
    return hess, grad


def test_trpo_step_natural_direction_on_trust_region_boundary():
    # Fisher on the whole batch, CG run to P iterations: the full step is
    # β (H + δI)⁻¹ g with ½ Δθᵀ (H + δI) Δθ = max_kl exactly.
    policy, params, stats, obs, actions, step, apply = _trpo_problem(True)
    hess, grad = _categorical_batch_kl_hessian()
    adv = _favouring_advantages(True, actions)
    flat, _ = ravel_pytree(params)
    max_kl, damping = 0.01, 0.1
    new_params, metrics = step(params, adv, max_kl, 0.1, damping, flat.size)
    assert float(metrics.accepted) == 1.0
    _check_trpo_outcome(
        policy, apply, params, new_params, stats, obs, actions, adv, metrics, max_kl
    )
    frac = float(metrics.step_fraction)
    delta = (np.asarray(ravel_pytree(new_params)[0], np.float64) - np.asarray(flat)) / frac
    damped = hess + damping * np.eye(flat.size)
    np.testing.assert_allclose(0.5 * delta @ damped @ delta, max_kl, rtol=2e-2)
    g = np.asarray(grad(flat, adv), np.float64)
    np.testing.assert_allclose(np.linalg.norm(g), float(metrics.grad_norm), rtol=1e-3)
    natural = np.linalg.solve(damped, g)
    cos = delta @ natural / (np.linalg.norm(delta) * np.linalg.norm(natural))
    assert cos > 0.999, cos
    # Linear prediction of the gain: gᵀΔθ at the taken fraction.
    np.testing.assert_allclose(float(metrics.expected_improvement), frac * g @ delta, rtol=2e-2)


def test_trpo_step_backtracks_when_full_step_gains_too_little():
    # A huge trust region (max_kl = 1) and accept_ratio 0.95: the full step gains
    # < 0.95 of its linear prediction (measured: 0.92), the half step is accepted.
    policy, params, stats, obs, actions, step, apply = _trpo_problem(True)
    _, grad = _categorical_batch_kl_hessian()
    adv = _favouring_advantages(True, actions)
    flat, _ = ravel_pytree(params)
    max_kl, accept_ratio = 1.0, 0.95
    new_params, metrics = step(params, adv, max_kl, accept_ratio, 0.1, flat.size)
    _check_trpo_outcome(
        policy, apply, params, new_params, stats, obs, actions, adv, metrics, max_kl
    )
    assert float(metrics.accepted) == 1.0
    frac = float(metrics.step_fraction)
    assert frac == 0.5
    g = np.asarray(grad(flat, adv), np.float64)
    taken = np.asarray(ravel_pytree(new_params)[0], np.float64) - np.asarray(flat, np.float64)
    # The reported prediction is for the fraction actually taken.
    np.testing.assert_allclose(float(metrics.expected_improvement), g @ taken, rtol=1e-2)
    assert float(metrics.improvement) >= accept_ratio * float(metrics.expected_improvement)

    # Independently: the full step (twice the taken one) fails the sufficient-gain test.
    _, unravel = ravel_pytree(params)
    full = unravel(jnp.asarray(np.asarray(flat, np.float64) + taken / frac, jnp.float32))
    old_out, full_out = apply(params, stats, obs), apply(full, stats, obs)
    ratio = np.exp(_np_logp(policy, full_out, actions) - _np_logp(policy, old_out, actions))
    adv64 = np.asarray(adv, np.float64)
    full_gain = np.mean(ratio * adv64) - np.mean(adv64)
    assert full_gain < accept_ratio * (g @ taken / frac)


@pytest.mark.parametrize("discrete", [True, False], ids=["categorical", "gaussian"])
def test_trpo_step_rejected_leaves_params_unchanged(discrete):
    policy, params, stats, obs, actions, step, apply = _trpo_problem(discrete)
    adv = _favouring_advantages(discrete, actions)
    # No candidate can gain 10⁶ times its linear prediction.
    new_params, metrics = step(params, adv, 0.01, 1e6)
    assert float(metrics.accepted) == 0.0
    _check_trpo_outcome(policy, apply, params, new_params, stats, obs, actions, adv, metrics, 0.01)


@pytest.mark.parametrize("discrete", [True, False], ids=["categorical", "gaussian"])
def test_trpo_step_zero_advantages_no_nan(discrete):
    policy, params, stats, obs, actions, step, apply = _trpo_problem(discrete)
    adv = jnp.asarray(np.zeros(obs.shape[0], np.float32))
    new_params, metrics = step(params, adv, 0.01, 0.1)
    flat_new, _ = ravel_pytree(new_params)
    assert np.all(np.isfinite(np.asarray(flat_new)))
    for name in (
        "kl",
        "improvement",
        "expected_improvement",
        "step_fraction",
        "entropy",
        "grad_norm",
    ):
        assert np.isfinite(float(getattr(metrics, name))), name
    _check_trpo_outcome(policy, apply, params, new_params, stats, obs, actions, adv, metrics, 0.01)


@pytest.mark.parametrize("coef", [-0.5, 0.5])
def test_trpo_step_entropy_term_moves_only_log_std_by_the_trust_region(coef):
    """With zero advantages the surrogate is c_H · H(π) alone. For the state-independent
    log σ of a D-dimensional Gaussian, H = Σ log σ + const and the Fisher block is 2·I
    (KL ≈ Σ δ² for log σ moved by δ), with no coupling to the mean at θ_old. So the step
    moves every log σ by δ = sign(c_H)·sqrt(max_kl / (D·(1 + cg_damping/2))) (the damped
    trust region ½ sᵀ(F + d·I)s = max_kl), leaves the mean untouched, and c_H < 0 (the
    penalty used for experts, ``experts train --entropy-coef``) narrows the policy."""
    policy, params, stats, obs, actions, _, apply = _trpo_problem(False)
    max_kl, damping = 0.01, 0.1
    config = TRPOConfig(
        max_kl=max_kl, cg_damping=damping, entropy_coef=coef, entropy_bonus="surrogate"
    )
    adv = jnp.zeros(obs.shape[0], jnp.float32)
    new_params, metrics = jax.jit(
        lambda p: trpo_step(policy, p, stats, obs, actions, adv, jax.random.key(7), config)
    )(params)
    (mean0, log_std0), (mean1, log_std1) = apply(params, stats, obs), apply(new_params, stats, obs)
    dim = log_std0.shape[-1]
    delta = np.sign(coef) * np.sqrt(max_kl / (dim * (1.0 + damping / 2.0)))
    assert float(metrics.accepted) == 1.0
    np.testing.assert_allclose(np.asarray(log_std1 - log_std0), delta, rtol=1e-3)
    np.testing.assert_allclose(np.asarray(mean1), np.asarray(mean0), atol=1e-6)


def test_trpo_step_nan_advantage_leaves_params_unchanged():
    # A corrupted batch (one NaN advantage) makes g and every candidate NaN: the step
    # must be rejected with the old params returned, not NaN params.
    _, params, _, obs, _, step, _ = _trpo_problem(True)
    adv = np.zeros(obs.shape[0], np.float32)
    adv[3] = np.nan
    new_params, metrics = step(params, jnp.asarray(adv), 0.01, 0.1)
    assert float(metrics.accepted) == 0.0
    np.testing.assert_array_equal(ravel_pytree(new_params)[0], ravel_pytree(params)[0])


# ----------------------------------------------------------------------------- value fit


@functools.cache
def _value_problem(hidden: tuple[int, ...]):
    """V-net on obs ∈ [−3, 3], targets 100 + 50·sin(obs); compiled init/predict/fit.

    The Adam learning rate is passed traced, so a zero-rate fit (rescale only) and a
    real fit share one compilation.
    """
    value = make_value(obs_dim=1, hidden=hidden)
    obs = jnp.linspace(-3.0, 3.0, 256)[:, None]
    targets = 100.0 + 50.0 * jnp.sin(obs[:, 0])
    stats = ObsStats.from_data(obs)
    config = ValueConfig(epochs=40, minibatches=8)
    init = jax.jit(lambda k: init_value_state(value, k, config))
    predict = jax.jit(lambda vs: value_predict(value, vs, stats, obs))

    @jax.jit
    def fit(vs, k, lr):
        return fit_value(value, vs, stats, obs, targets, k, dataclasses.replace(config, lr=lr))

    return targets, init, predict, fit


def test_fit_value_reduces_loss_on_toy_regression():
    targets, init, predict, fit = _value_problem((32, 32))
    vstate = init(jax.random.key(0))
    mse_before = float(jnp.mean((predict(vstate) - targets) ** 2))
    new_state, final_loss = fit(vstate, jax.random.key(1), 1e-2)
    mse_after = float(jnp.mean((predict(new_state) - targets) ** 2))
    var = float(jnp.var(targets))

    targets64 = np.asarray(targets, np.float64)
    np.testing.assert_allclose(new_state.ret_mean, targets64.mean(), rtol=1e-5)
    np.testing.assert_allclose(new_state.ret_std, targets64.std(), rtol=1e-5)
    # The returned loss is the normalised MSE of the final network on the whole batch.
    np.testing.assert_allclose(
        float(final_loss), mse_after / float(new_state.ret_std) ** 2, rtol=1e-3
    )
    assert mse_before > var  # the initial net predicts O(1), far from 100 ± 35
    assert mse_after < 0.05 * var, (mse_before, mse_after, var)


def test_rescale_output_layer_preserves_predictions():
    _, init, predict, _ = _value_problem((32, 32))
    vstate = init(jax.random.key(3))
    vstate = vstate.replace(ret_mean=jnp.float32(3.0), ret_std=jnp.float32(2.0))
    before = np.asarray(predict(vstate), np.float64)
    assert np.ptp(before) > 1e-3  # the net's output varies (unit-scale last layer)

    new_mean, new_std = jnp.float32(120.0), jnp.float32(35.0)
    scale = vstate.ret_std / new_std
    shift = (vstate.ret_mean - new_mean) / new_std
    params = _rescale_output_layer(vstate.params, scale, shift)
    rescaled = ValueState(params, vstate.opt_state, new_mean, new_std)
    after = np.asarray(predict(rescaled), np.float64)
    np.testing.assert_allclose(after, before, rtol=1e-5, atol=1e-5 * np.abs(before).max())


def test_rescale_output_layer_touches_only_the_last_layer():
    # Twelve layers: "Dense_11" is the last although it sorts before "Dense_2" as text.
    rng = np.random.default_rng(0)
    layers = {
        f"Dense_{i}": {"kernel": rng.normal(size=(2, 2)), "bias": rng.normal(size=2)}
        for i in range(12)
    }
    params = {"params": layers}
    out = _rescale_output_layer(params, 0.5, 3.0)
    for name, layer in layers.items():
        if name == "Dense_11":
            np.testing.assert_allclose(out["params"][name]["kernel"], 0.5 * layer["kernel"])
            np.testing.assert_allclose(out["params"][name]["bias"], 0.5 * layer["bias"] + 3.0)
        else:
            np.testing.assert_array_equal(out["params"][name]["kernel"], layer["kernel"])
            np.testing.assert_array_equal(out["params"][name]["bias"], layer["bias"])
    # The input is not modified in place.
    assert out["params"]["Dense_11"] is not layers["Dense_11"]
    assert params["params"]["Dense_11"] is layers["Dense_11"]


def test_fit_value_popart_step_alone_preserves_predictions():
    # With a zero learning rate fit_value only moves the target scale and rescales.
    targets, init, predict, fit = _value_problem((32, 32))
    vstate = init(jax.random.key(4))
    vstate = vstate.replace(ret_mean=jnp.float32(-7.0), ret_std=jnp.float32(3.0))
    before = np.asarray(predict(vstate), np.float64)
    new_state, _ = fit(vstate, jax.random.key(5), 0.0)
    np.testing.assert_allclose(new_state.ret_mean, float(jnp.mean(targets)), rtol=1e-5)
    np.testing.assert_allclose(new_state.ret_std, float(jnp.std(targets)), rtol=1e-5)
    after = np.asarray(predict(new_state), np.float64)
    np.testing.assert_allclose(after, before, rtol=1e-5, atol=1e-5 * np.abs(before).max())

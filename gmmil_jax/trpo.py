"""Trust Region Policy Optimisation as pure functions (Schulman et al. 2015).

The pieces, each a documented top-level function:

- ``gae``: generalised advantage estimation (Schulman et al. 2016), time-major ``[T, B]``.
- ``fisher_vector_product``: ``(F + δI) v`` with F the Hessian of the mean KL, by a
  forward-over-reverse ``jvp`` of the KL gradient.
- ``conjugate_gradient``: fixed-iteration CG for ``F x = g``.
- ``backtracking_line_search``: halve the step until the surrogate improves by at least
  ``accept_ratio`` of its linear prediction and the KL stays ≤ 2·max_kl.
- ``trpo_step``: one policy update from a batch.
- ``fit_value``: the value function, fitted by Adam on normalised targets with the
  output scale kept by a PopArt-style rescale of the last layer (van Hasselt et al.
  2016); an Adam-fitted value function is the documented substitute for GAIL's
  trust-region value step.

Settings follow GAIL (Ho & Ermon 2016): max KL 0.01, 10 CG iterations, damping 0.1, the
Fisher-vector product on a random 10% of the batch, 10 backtracking steps.
"""

from __future__ import annotations

from typing import Any, Callable

import flax.struct
import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from gmmil_jax.config import TRPOConfig, ValueConfig
from gmmil_jax.networks import ObsStats, PolicyNetwork, ValueNetwork

Params = Any


# ----------------------------------------------------------------------------- advantages


def gae(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    terminated: jax.Array,
    done: jax.Array,
    gamma: float,
    lam: float,
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimates and value targets, all ``[T, B]``.

    δ_t = r_t + γ (1 − term_t) V(s'_t) − V(s_t)
    A_t = δ_t + γ λ (1 − done_t) A_{t+1},   A_T = 0

    ``s'_t`` is the observation reached by step t *before* any auto-reset, so a
    time-limit truncation (``done`` but not ``terminated``) bootstraps from V(s'_t)
    while a termination does not; ``done = terminated | truncated`` cuts the recursion.
    The last step of a rollout bootstraps from ``next_values[-1]``.

    Returns ``(advantages, targets)`` with ``targets = advantages + values``.
    """
    not_term = 1.0 - terminated.astype(values.dtype)
    not_done = 1.0 - done.astype(values.dtype)
    deltas = rewards + gamma * not_term * next_values - values

    def backward(carry, xs):
        delta, nd = xs
        adv = delta + gamma * lam * nd * carry
        return adv, adv

    _, advantages = jax.lax.scan(
        backward, jnp.zeros_like(deltas[0]), (deltas, not_done), reverse=True
    )
    return advantages, advantages + values


# ----------------------------------------------------------------------------- linear algebra


def fisher_vector_product(
    kl_fn: Callable[[jax.Array], jax.Array], flat_params: jax.Array, v: jax.Array, damping: float
) -> jax.Array:
    """(F + δ I) v where F = ∇²_θ KL(π_θold ‖ π_θ) at θ = θold.

    ``kl_fn(flat_params) -> scalar`` is the mean KL from the *fixed* old distribution to
    the policy at ``flat_params``; its Hessian at θold is the Fisher information matrix.
    Computed as the directional derivative of ∇KL along ``v`` (one jvp of a grad), so F
    is never formed. Shapes: ``flat_params, v: [P]``.
    """
    return jax.jvp(jax.grad(kl_fn), (flat_params,), (v,))[1] + damping * v


def conjugate_gradient(
    matvec: Callable[[jax.Array], jax.Array], b: jax.Array, iters: int, tol: float = 1e-10
) -> jax.Array:
    """Approximately solve ``A x = b`` for symmetric positive-definite A in ``iters`` steps.

    Standard CG from x₀ = 0 (Hestenes & Stiefel 1952; Nocedal & Wright Alg. 5.2), with
    a fixed iteration count so it compiles to a ``fori_loop``; once the squared residual
    drops below ``tol`` the remaining iterations leave x unchanged. ``b: [P]``.
    """

    def body(_, carry):
        x, r, p, rr = carry
        active = rr > tol
        ap = matvec(p)
        alpha = jnp.where(active, rr / jnp.maximum(jnp.vdot(p, ap), 1e-30), 0.0)
        x = x + alpha * p
        r = r - alpha * ap
        rr_new = jnp.vdot(r, r)
        beta = jnp.where(active, rr_new / jnp.maximum(rr, 1e-30), 0.0)
        p = jnp.where(active, r + beta * p, p)
        return x, r, p, jnp.where(active, rr_new, rr)

    x0 = jnp.zeros_like(b)
    x, *_ = jax.lax.fori_loop(0, iters, body, (x0, b, b, jnp.vdot(b, b)))
    return x


# ----------------------------------------------------------------------------- policy step


@flax.struct.dataclass
class TRPOMetrics:
    """Diagnostics of one ``trpo_step`` (scalars)."""

    kl: jax.Array
    """Mean KL(old ‖ new) over the batch after the step (0 when rejected)."""
    improvement: jax.Array
    """Surrogate gain L(θ_new) − L(θ_old)."""
    expected_improvement: jax.Array
    """Linear prediction gᵀΔθ of the gain for the accepted step fraction."""
    accepted: jax.Array
    """1.0 if a step was taken, 0.0 if the line search rejected every candidate."""
    step_fraction: jax.Array
    """Fraction of the full natural step that was taken."""
    entropy: jax.Array
    """Mean policy entropy before the step."""
    grad_norm: jax.Array
    """‖∇L‖ of the surrogate at θ_old."""


def backtracking_line_search(
    objective_and_kl: Callable[[jax.Array], tuple[jax.Array, jax.Array]],
    flat_params: jax.Array,
    full_step: jax.Array,
    expected_improvement: jax.Array,
    max_kl: float,
    max_backtracks: int,
    accept_ratio: float,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Largest step θ + 2⁻ᵏ·Δθ (k = 0..K−1) that improves the surrogate and keeps KL ≤ 2·max_kl.

    A candidate is accepted if its improvement is positive, at least ``accept_ratio``
    times the linear prediction 2⁻ᵏ·gᵀΔθ, and its mean KL is at most ``2 max_kl``. If no
    candidate qualifies, the parameters are left unchanged. Candidates are tried in
    order under a ``while_loop`` that stops at the first accepted one (usually k = 0),
    so a step costs one or two evaluations of the batch, not K.

    Returns ``(new_flat_params, accepted, fraction, kl)``.
    """
    base, _ = objective_and_kl(flat_params)
    dtype = flat_params.dtype

    def valid(k):
        frac = jnp.asarray(0.5, dtype) ** k
        value, kl = objective_and_kl(flat_params + frac * full_step)
        improve = value - base
        ok = (
            (improve > 0)
            & (improve >= accept_ratio * frac * expected_improvement)
            & (kl <= 2.0 * max_kl)
            & jnp.isfinite(value)
            & jnp.isfinite(kl)
        )
        return ok, frac, kl

    def cond(carry):
        k, accepted, _, _ = carry
        return (k < max_backtracks) & ~accepted

    def body(carry):
        k, _, _, _ = carry
        ok, frac, kl = valid(k)
        return k + 1, ok, frac, kl

    init = (jnp.int32(0), jnp.bool_(False), jnp.asarray(0.0, dtype), jnp.asarray(0.0, dtype))
    _, accepted, frac, kl = jax.lax.while_loop(cond, body, init)
    fraction = jnp.where(accepted, frac, 0.0)
    new_params = flat_params + fraction * full_step
    return new_params, accepted, fraction, jnp.where(accepted, kl, 0.0)


def trpo_step(
    policy: PolicyNetwork,
    params: Params,
    stats: ObsStats,
    obs: jax.Array,
    actions: jax.Array,
    advantages: jax.Array,
    key: jax.Array,
    config: TRPOConfig,
    log_prob_behaviour: jax.Array | None = None,
) -> tuple[Params, TRPOMetrics]:
    """One TRPO update of ``params`` from a batch of N samples.

    Shapes: ``obs [N, obs_dim]``, ``actions [N] or [N, act_dim]``, ``advantages [N]``
    (already normalised by the caller if desired).

    Maximises the importance-sampled surrogate
        L(θ) = mean_i [ π_θ(a_i|s_i) / π_b(a_i|s_i) · A_i ] + c_H · mean_i H(π_θ(·|s_i))

    (c_H = ``entropy_coef`` with ``entropy_bonus="surrogate"``; with ``"reward"``, the
    default, c_H = 0 here and the trainer adds −λ log π(a|s) to the rewards instead)
    subject to mean KL(π_θold ‖ π_θ) ≤ max_kl: the natural direction s = F⁻¹g comes from
    ``conjugate_gradient`` with ``fisher_vector_product`` on a random ``fvp_fraction`` of
    the batch, is scaled to the trust region, β = sqrt(2·max_kl / sᵀFs), and checked by
    ``backtracking_line_search``. ``log_prob_behaviour`` (default: the current policy)
    is the sampling policy's log-probability, for reusing a batch over several updates.
    """
    flat, unravel = ravel_pytree(params)
    dist = policy.dist
    old_dist = jax.lax.stop_gradient(policy.apply(params, stats, obs))
    logp_old = dist.log_prob(old_dist, actions)
    logp_b = logp_old if log_prob_behaviour is None else log_prob_behaviour

    def surrogate(flat_p):
        new_dist = policy.apply(unravel(flat_p), stats, obs)
        ratio = jnp.exp(dist.log_prob(new_dist, actions) - logp_b)
        ent = jnp.mean(dist.entropy(new_dist))
        coef = config.entropy_coef if config.entropy_bonus == "surrogate" else 0.0
        return jnp.mean(ratio * advantages) + coef * ent

    def mean_kl(flat_p, o, od):
        return jnp.mean(dist.kl(od, policy.apply(unravel(flat_p), stats, o)))

    n = obs.shape[0]
    n_sub = max(1, int(round(config.fvp_fraction * n)))
    idx = jax.random.permutation(key, n)[:n_sub]
    sub_obs = obs[idx]
    sub_old = jax.tree.map(lambda x: x[idx], old_dist)

    g = jax.grad(surrogate)(flat)

    def fvp(v):
        return fisher_vector_product(
            lambda p: mean_kl(p, sub_obs, sub_old), flat, v, config.cg_damping
        )

    step_dir = conjugate_gradient(fvp, g, config.cg_iters)
    shs = jnp.vdot(step_dir, fvp(step_dir))
    beta = jnp.sqrt(2.0 * config.max_kl / jnp.maximum(shs, 1e-12))
    full_step = beta * step_dir
    expected = jnp.vdot(g, full_step)

    new_flat, accepted, fraction, kl = backtracking_line_search(
        lambda p: (surrogate(p), mean_kl(p, obs, old_dist)),
        flat,
        full_step,
        expected,
        config.max_kl,
        config.max_backtracks,
        config.accept_ratio,
    )
    # A degenerate gradient (e.g. all-zero advantages) gives a NaN-free zero step.
    ok = jnp.all(jnp.isfinite(new_flat))
    new_flat = jnp.where(ok, new_flat, flat)
    metrics = TRPOMetrics(
        kl=kl,
        improvement=surrogate(new_flat) - surrogate(flat),
        expected_improvement=fraction * expected,
        accepted=(accepted & ok).astype(jnp.float32),
        step_fraction=fraction,
        entropy=jnp.mean(dist.entropy(old_dist)),
        grad_norm=jnp.linalg.norm(g),
    )
    return unravel(new_flat), metrics


# ----------------------------------------------------------------------------- value function


@flax.struct.dataclass
class ValueState:
    """Value network parameters, its Adam state, and the target scale (PopArt).

    V(s) = ret_mean + ret_std · net(s).
    """

    params: Params
    opt_state: Any
    ret_mean: jax.Array
    ret_std: jax.Array


def make_value_optimizer(config: ValueConfig) -> optax.GradientTransformation:
    """Adam with the configured learning rate."""
    return optax.adam(config.lr)


def init_value_state(value: ValueNetwork, key: jax.Array, config: ValueConfig) -> ValueState:
    params = value.init(key)
    return ValueState(
        params=params,
        opt_state=make_value_optimizer(config).init(params),
        ret_mean=jnp.float32(0.0),
        ret_std=jnp.float32(1.0),
    )


def value_predict(value: ValueNetwork, vstate: ValueState, stats: ObsStats, obs: jax.Array):
    """Denormalised value ``[...]`` of ``obs [..., obs_dim]``."""
    return vstate.ret_mean + vstate.ret_std * value.apply(vstate.params, stats, obs)


def _rescale_output_layer(params: Params, scale: jax.Array, shift: jax.Array) -> Params:
    """Replace the last Dense layer (w, b) by (w·scale, b·scale + shift)."""
    inner = dict(params["params"])
    layer_names = [k for k in inner if k.startswith("Dense_")]
    last = max(layer_names, key=lambda k: int(k.split("_")[1]))
    layer = dict(inner[last])
    layer["kernel"] = layer["kernel"] * scale
    layer["bias"] = layer["bias"] * scale + shift
    inner[last] = layer
    return {**params, "params": inner}


def fit_value(
    value: ValueNetwork,
    vstate: ValueState,
    stats: ObsStats,
    obs: jax.Array,
    targets: jax.Array,
    key: jax.Array,
    config: ValueConfig,
) -> tuple[ValueState, jax.Array]:
    """Fit V to ``targets [N]`` at ``obs [N, obs_dim]``; returns (state, final loss).

    First the target scale moves to the batch's mean/std and the last layer is
    rescaled so that predictions are unchanged (PopArt, "preserving outputs"); then
    ``epochs`` passes of Adam over ``minibatches`` shuffled minibatches minimise
    mean((net(s) − (target − μ)/σ)²).
    """
    new_mean = jnp.mean(targets)
    new_std = jnp.maximum(jnp.std(targets), 1e-3)
    scale = vstate.ret_std / new_std
    shift = (vstate.ret_mean - new_mean) / new_std
    params = _rescale_output_layer(vstate.params, scale, shift)
    norm_targets = (targets - new_mean) / new_std
    opt = make_value_optimizer(config)

    n = obs.shape[0]
    mb = n // config.minibatches

    def loss_fn(p, o, t):
        return jnp.mean((value.apply(p, stats, o) - t) ** 2)

    def epoch(carry, k):
        p, s = carry
        perm = jax.random.permutation(k, n)[: mb * config.minibatches]
        batches = perm.reshape(config.minibatches, mb)

        def step(carry, idx):
            p, s = carry
            loss, grads = jax.value_and_grad(loss_fn)(p, obs[idx], norm_targets[idx])
            updates, s = opt.update(grads, s, p)
            return (optax.apply_updates(p, updates), s), loss

        (p, s), _ = jax.lax.scan(step, (p, s), batches)
        return (p, s), None

    keys = jax.random.split(key, config.epochs)
    (params, opt_state), _ = jax.lax.scan(epoch, (params, vstate.opt_state), keys)
    final_loss = loss_fn(params, obs, norm_targets)
    return ValueState(params, opt_state, new_mean, new_std), final_loss

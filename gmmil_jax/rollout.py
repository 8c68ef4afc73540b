"""Collecting experience and evaluating policies, under ``lax.scan``.

``rollout`` steps a ``BatchedEnv`` for T steps with a stochastic policy and returns a
time-major ``Transition`` ``[T, B, ...]``. ``evaluate`` runs ``E`` fresh episodes (one
per environment copy) to their end and returns their undiscounted returns.
"""

from __future__ import annotations

from typing import Callable

import flax.struct
import jax
import jax.numpy as jnp

from gmmil_jax.envs import BatchedEnv, State
from gmmil_jax.networks import ObsStats, PolicyNetwork

ActFn = Callable[[jax.Array, jax.Array], jax.Array]
"""``act(key, obs [B, obs_dim]) -> actions [B, ...]``."""


@flax.struct.dataclass
class Transition:
    """One batch of experience, time-major.

    ``obs [T, B, obs_dim]`` is what the policy saw, ``action [T, B] (int32) or
    [T, B, act_dim]``, ``next_obs [T, B, obs_dim]`` the observation each step reached
    before any auto-reset (for bootstrapping truncated episodes), ``reward,
    terminated, truncated, done [T, B]`` float32, ``log_prob [T, B]`` the sampling
    policy's log π(a|s), and ``episode_return, episode_length [T, B]`` the finished
    episode's figures where ``done`` (else 0).
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    done: jax.Array
    next_obs: jax.Array
    log_prob: jax.Array
    episode_return: jax.Array
    episode_length: jax.Array


def rollout(
    env: BatchedEnv,
    policy: PolicyNetwork,
    params,
    stats: ObsStats,
    env_state: State,
    key: jax.Array,
    length: int,
) -> tuple[State, Transition]:
    """Step ``env`` ``length`` times sampling actions from ``policy``; time-major output."""

    def step(env_state, key):
        dist_params = policy.apply(params, stats, env_state.obs)
        action = policy.dist.sample(key, dist_params)
        log_prob = policy.dist.log_prob(dist_params, action)
        nxt = env.step(env_state, action)
        tr = Transition(
            obs=env_state.obs,
            action=action,
            reward=nxt.reward,
            terminated=nxt.info["terminated"],
            truncated=nxt.info["truncated"],
            done=nxt.done,
            next_obs=nxt.info["final_obs"],
            log_prob=log_prob,
            episode_return=nxt.metrics["episode_return"],
            episode_length=nxt.metrics["episode_length"],
        )
        return nxt, tr

    return jax.lax.scan(step, env_state, jax.random.split(key, length))


def policy_act_fn(policy: PolicyNetwork, params, stats: ObsStats, deterministic: bool) -> ActFn:
    """``act(key, obs)`` of a policy: a sample, or the mode when ``deterministic``."""

    def act(key, obs):
        dist_params = policy.apply(params, stats, obs)
        return (
            policy.dist.mode(dist_params) if deterministic else policy.dist.sample(key, dist_params)
        )

    return act


def random_act_fn(env: BatchedEnv) -> ActFn:
    """Uniformly random actions: a uniform discrete choice, or uniform in the action box."""
    spec = env.spec

    def act(key, obs):
        shape = obs.shape[:-1]
        if spec.discrete:
            return jax.random.randint(key, shape, 0, spec.action_dim, jnp.int32)
        return jax.random.uniform(
            key, shape + (spec.action_dim,), jnp.float32, spec.action_low, spec.action_high
        )

    return act


def evaluate(env: BatchedEnv, act: ActFn, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Returns and lengths ``[E]`` of the first episode of each of ``E = env.num_envs`` copies.

    Every copy starts from a fresh reset and steps until its first episode ends (by
    termination or by the time limit ``T = env.max_episode_steps``), under a
    ``lax.while_loop`` that stops once every copy has finished: nothing after a copy's
    first episode is read, and a falling policy's episodes end long before ``T`` (hopper's
    untrained one after ~150 of 1,000 steps), which on an accelerator, where each step of
    the loop costs its latency whatever the batch, is most of an evaluation's time. Step
    ``t`` draws its action with ``keys[t]`` of ``split(k_run, T)``, the keys of a
    full-length scan, so the numbers are those of stepping all ``T`` steps
    (``record_episodes``; under ``vmap`` the loop runs until every run has finished).
    """
    k_reset, k_run = jax.random.split(key)
    state = env.reset(k_reset)
    n = env.num_envs
    keys = jax.random.split(k_run, env.max_episode_steps)

    def running(carry):
        t, _, _, _, finished = carry
        return (t < env.max_episode_steps) & ~jnp.all(finished)

    def step(carry):
        t, state, returns, lengths, finished = carry
        nxt = env.step(state, act(keys[t], state.obs))
        first = (nxt.done > 0) & ~finished
        returns = jnp.where(first, nxt.metrics["episode_return"], returns)
        lengths = jnp.where(first, nxt.metrics["episode_length"], lengths)
        return t + 1, nxt, returns, lengths, finished | (nxt.done > 0)

    zeros = jnp.zeros(n, jnp.float32)
    init = (jnp.int32(0), state, zeros, zeros, jnp.zeros(n, bool))
    _, _, returns, lengths, _ = jax.lax.while_loop(running, step, init)
    return returns, lengths


def record_episodes(env: BatchedEnv, act: ActFn, key: jax.Array) -> dict[str, jax.Array]:
    """The first episode of each of ``E = env.num_envs`` copies, padded to the time limit.

    Returns ``obs [E, T, obs_dim]``, ``actions [E, T, ...]`` (zero after the episode
    ends), ``lengths [E]`` and ``returns [E]`` with ``T = env.max_episode_steps``.
    """
    k_reset, k_run = jax.random.split(key)
    state = env.reset(k_reset)
    n = env.num_envs

    def step(carry, key):
        state, finished = carry
        action = act(key, state.obs)
        nxt = env.step(state, action)
        live = ~finished
        out = dict(
            obs=jnp.where(live[:, None], state.obs, 0.0),
            actions=jnp.where(live.reshape((n,) + (1,) * (action.ndim - 1)), action, 0),
            live=live,
            ret=jnp.where(live & (nxt.done > 0), nxt.metrics["episode_return"], 0.0),
        )
        return (nxt, finished | (nxt.done > 0)), out

    _, out = jax.lax.scan(
        step, (state, jnp.zeros(n, bool)), jax.random.split(k_run, env.max_episode_steps)
    )
    return dict(
        obs=jnp.swapaxes(out["obs"], 0, 1),
        actions=jnp.swapaxes(out["actions"], 0, 1),
        lengths=jnp.sum(out["live"], axis=0).astype(jnp.int32),
        returns=jnp.sum(out["ret"], axis=0),
    )

"""Batching, time limit, auto-reset and episode statistics for raw tasks.

``BatchedEnv`` turns a raw single-environment task (no time limit) into the training
environment: ``num_envs`` copies stepped under ``vmap``, a time limit that *truncates*
(reported apart from termination), a fresh random reset of every finished copy, and the
return/length of each finished episode. It follows brax's ``Env``/``State`` API and
keeps its own bookkeeping in ``state.info``:

=====================  ==========  ===================================================
``info`` key           shape       meaning after ``step``
=====================  ==========  ===================================================
``terminated``         [B] f32     1 where the task ended (failure/success)
``truncated``          [B] f32     1 where the time limit cut the episode
``final_obs``          [B, obs]    observation reached by this step, *before* reset
``steps``              [B] i32     steps taken in the current episode
``return``             [B] f32     undiscounted return so far in the current episode
``whole``              [B] f32     1 where the current episode started at step 0 (0 for
                                   the shortened first episode of a spread start)
``key``                [B, 2]      per-environment PRNG keys for resets
=====================  ==========  ===================================================

``state.done`` is ``terminated | truncated``; ``state.obs`` is already the reset
observation where ``done``. ``state.metrics`` holds ``episode_return`` and
``episode_length``: the finished episode's figures where ``done`` and the episode was
whole, else 0 (so ``episode_length > 0`` marks the finished whole episodes).

**Spread starts** (``spread_starts=True``, the training environment): copies stepped in
lockstep from a common reset see the same window of every episode in every batch (with
1,000 copies × 50 steps and a 1,000-step limit, halfcheetah's batches would all be steps
0–49, then 50–99, ...). So ``reset`` gives copy i a step counter ``u_i ~ U{0, …, limit−1}``:
its first episode starts from a fresh reset state as usual but is truncated after
``limit − u_i`` steps. Truncation is bootstrapped (``final_obs``), so the cut costs the
learner nothing, and from then on the copies' episode phases are spread uniformly over
``[0, limit)``, as in a pipeline that samples whole episodes. The shortened episodes are
left out of the episode statistics (``whole``). Evaluation environments keep
``spread_starts=False``: every copy plays one whole episode from step 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gmmil_jax.envs.base import Env, State, TaskSpec


class BatchedEnv(Env):
    """``num_envs`` auto-resetting copies of ``env`` with a time limit."""

    def __init__(
        self,
        env: Env,
        num_envs: int,
        max_episode_steps: int | None = None,
        spread_starts: bool = False,
    ):
        if num_envs <= 0:
            raise ValueError(f"num_envs must be positive, got {num_envs}")
        self.env = env
        self.num_envs = num_envs
        self.max_episode_steps = int(max_episode_steps or env.spec.max_episode_steps)
        self.spread_starts = bool(spread_starts)

    @property
    def spec(self) -> TaskSpec:
        return self.env.spec

    @property
    def observation_size(self) -> int:
        return self.env.observation_size

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def backend(self) -> str:
        return self.env.backend

    @property
    def unwrapped(self) -> Env:
        return self.env.unwrapped

    def reset(self, key: jax.Array) -> State:
        """Reset all copies; ``key`` is one PRNG key.

        Step counters start at 0, or (``spread_starts``) uniformly in ``[0, limit)``.
        """
        keys = jax.random.split(key, self.num_envs + 2)
        state = jax.vmap(self.env.reset)(keys[2:])
        zeros = jnp.zeros(self.num_envs, jnp.float32)
        if self.spread_starts:
            steps = jax.random.randint(keys[1], (self.num_envs,), 0, self.max_episode_steps)
        else:
            steps = jnp.zeros(self.num_envs, jnp.int32)
        info = dict(state.info)
        info.update(
            terminated=zeros,
            truncated=zeros,
            final_obs=state.obs,
            steps=steps.astype(jnp.int32),
            **{"return": zeros},
            whole=(steps == 0).astype(jnp.float32),
            key=jax.random.split(keys[0], self.num_envs),
        )
        metrics = dict(state.metrics, episode_return=zeros, episode_length=zeros)
        return state.replace(reward=zeros, done=zeros, info=info, metrics=metrics)

    def step(self, state: State, action: jax.Array) -> State:
        """Step all copies with ``action [B, ...]``; finished copies are reset."""
        action = jnp.asarray(action)
        if action.shape[:1] != (self.num_envs,):
            raise ValueError(
                f"{self.spec.name}: expected a batch of {self.num_envs} actions "
                f"(leading axis), got shape {action.shape}"
            )
        info = state.info
        wrapper_keys = ("terminated", "truncated", "final_obs", "steps", "return", "whole", "key")
        inner_info = {k: v for k, v in info.items() if k not in wrapper_keys}
        inner_metrics = {
            k: v for k, v in state.metrics.items() if k not in ("episode_return", "episode_length")
        }
        inner = state.replace(info=inner_info, metrics=inner_metrics)
        nxt = jax.vmap(self.env.step)(inner, action)

        steps = info["steps"] + 1
        terminated = nxt.done.astype(jnp.float32)
        truncated = jnp.where(
            (steps >= self.max_episode_steps) & (terminated == 0), 1.0, 0.0
        ).astype(jnp.float32)
        done = jnp.maximum(terminated, truncated)
        ep_return = info["return"] + nxt.reward

        split = jax.vmap(lambda k: jax.random.split(k, 2))(info["key"])
        reset_if = getattr(self.env, "reset_if", None)
        if reset_if is not None:  # host engines reset only the finished copies
            fresh = jax.vmap(reset_if)(split[:, 1], done)
        else:
            fresh = jax.vmap(self.env.reset)(split[:, 1])

        def pick(new, old):
            mask = done.reshape(done.shape + (1,) * (old.ndim - 1)) > 0
            return jnp.where(mask, new, old)

        reset_pipeline = jax.tree.map(pick, fresh.pipeline_state, nxt.pipeline_state)
        reset_obs = pick(fresh.obs, nxt.obs)
        reset_info = jax.tree.map(pick, fresh.info, nxt.info)
        new_info = dict(reset_info)
        new_info.update(
            terminated=terminated,
            truncated=truncated,
            final_obs=nxt.obs,
            steps=jnp.where(done > 0, 0, steps).astype(jnp.int32),
            **{"return": jnp.where(done > 0, 0.0, ep_return).astype(jnp.float32)},
            whole=jnp.where(done > 0, 1.0, info["whole"]).astype(jnp.float32),
            key=split[:, 0],
        )
        # The episode length counts from the copy's reset, also for a shortened first one.
        counted = (done > 0) & (info["whole"] > 0)
        metrics = dict(nxt.metrics)
        metrics.update(
            episode_return=jnp.where(counted, ep_return, 0.0).astype(jnp.float32),
            episode_length=jnp.where(counted, steps, 0).astype(jnp.float32),
        )
        return nxt.replace(
            pipeline_state=reset_pipeline,
            obs=reset_obs,
            reward=nxt.reward.astype(jnp.float32),
            done=done,
            info=new_info,
            metrics=metrics,
        )

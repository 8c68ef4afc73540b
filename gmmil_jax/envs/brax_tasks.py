"""brax's own MJX environments behind a ``TaskSpec`` (``brax:<name>`` in ``gmmil_jax.envs.make``).

``make_brax_task(name)`` wraps one of them; they follow brax's definitions, not
gymnasium v4 (``version="brax"``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from gmmil_jax.envs.base import State, TaskEnv, TaskSpec, check_action

__all__ = ["BraxTask", "make_brax_task"]

_BRAX_NEVER_ENDS = {"halfcheetah", "humanoidstandup", "reacher", "pusher", "swimmer"}


def _strong(tree):
    """The same pytree with every leaf strongly typed (brax's step returns weak types)."""
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.asarray(x).dtype), tree)


class BraxTask(TaskEnv):
    """One of brax's own environments (``backend="mjx"``) behind a ``TaskSpec``.

    brax's definitions, not gymnasium v4 (``version="brax"``); 1000-step limit; actions
    checked with ``check_action``; reward, done, obs, metrics and the pipeline state cast
    to strong types so that ``reset`` and ``step`` states share one type.
    """

    def __init__(self, name: str):
        from brax import envs as brax_envs

        self.env = brax_envs.get_environment(name, backend="mjx")
        ranges = np.asarray(self.env.sys.actuator_ctrlrange, dtype=np.float64)
        low, high = (
            (float(ranges[:, 0].min()), float(ranges[:, 1].max())) if ranges.size else (-1.0, 1.0)
        )
        if low >= high:
            low, high = -1.0, 1.0
        # brax's observation_size runs an eager (uncompiled, slow) reset; trace one instead
        obs_dim = jax.eval_shape(self.env.reset, jax.random.key(0)).obs.shape[-1]
        self.spec = TaskSpec(
            name=f"brax:{name}",
            obs_dim=int(obs_dim),
            action_dim=int(self.env.action_size),
            discrete=False,
            max_episode_steps=1000,
            ends_on="never" if name in _BRAX_NEVER_ENDS else "failure",
            version="brax",
            action_low=low,
            action_high=high,
        )

    backend_name = "mjx"

    def _typed(self, state: State) -> State:
        return state.replace(
            pipeline_state=_strong(state.pipeline_state),
            obs=jnp.asarray(state.obs, jnp.float32),
            reward=jnp.asarray(state.reward, jnp.float32),
            done=jnp.asarray(state.done, jnp.float32),
            metrics={k: jnp.asarray(v, jnp.float32) for k, v in state.metrics.items()},
            info=_strong(state.info),
        )

    def reset(self, rng: jax.Array) -> State:
        return self._typed(self.env.reset(rng))

    def step(self, state: State, action: jax.Array) -> State:
        check_action(self.spec, action)
        return self._typed(self.env.step(state, jnp.asarray(action, jnp.float32)))


def make_brax_task(name: str) -> BraxTask:
    """``BraxTask(name)``, with a clear error for names brax does not know."""
    from brax import envs as brax_envs

    known = sorted(brax_envs._envs) if hasattr(brax_envs, "_envs") else []
    if known and name not in known:
        raise ValueError(f"unknown brax environment '{name}'; brax has: {', '.join(known)}")
    return BraxTask(name)

"""Tasks: ``make(name)`` builds a batched, auto-resetting JAX environment.

>>> env = make("cartpole", num_envs=8)
>>> state = env.reset(jax.random.key(0))          # obs [8, 4]
>>> state = env.step(state, jnp.zeros(8, jnp.int32))

Raw single-environment tasks (no time limit) come from ``make_raw``; both follow brax's
``Env``/``State`` API. ``spec(name)`` gives the static ``TaskSpec`` without building.
"""

from __future__ import annotations

import difflib

from gmmil_jax.envs.base import Env, State, TaskSpec, check_action
from gmmil_jax.envs.classic import CLASSIC_TASKS
from gmmil_jax.envs.mujoco import MUJOCO_TASKS, make_brax_task
from gmmil_jax.envs.wrappers import BatchedEnv

__all__ = [
    "Env",
    "State",
    "TaskSpec",
    "BatchedEnv",
    "check_action",
    "make",
    "make_raw",
    "names",
    "spec",
]

_REGISTRY = dict(CLASSIC_TASKS, **MUJOCO_TASKS)


def names() -> list[str]:
    """Registered task names."""
    return sorted(_REGISTRY)


class UnknownTaskError(ValueError):
    """Raised for a task name that is not registered."""


def _lookup(name: str):
    if name not in _REGISTRY:
        close = difflib.get_close_matches(name, names(), n=1)
        hint = f" Did you mean '{close[0]}'?" if close else ""
        raise UnknownTaskError(f"unknown task '{name}'; known tasks: {', '.join(names())}.{hint}")
    return _REGISTRY[name]


def make_raw(name: str) -> Env:
    """The single-environment task, without time limit or auto-reset.

    ``"brax:<name>"`` wraps brax's own MJX environment ``<name>`` (brax semantics).
    """
    if name.startswith("brax:"):
        return make_brax_task(name[len("brax:") :])
    return _lookup(name)()


def spec(name: str) -> TaskSpec:
    """Static description of task ``name``."""
    return make_raw(name).spec


def make(name: str, num_envs: int = 1, max_episode_steps: int | None = None) -> BatchedEnv:
    """``num_envs`` auto-resetting copies of task ``name`` with its time limit."""
    return BatchedEnv(make_raw(name), num_envs, max_episode_steps)

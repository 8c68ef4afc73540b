"""What every task is: a brax ``Env`` plus a static ``TaskSpec``.

A raw task follows brax's ``Env``/``State`` API (``reset(key) -> State``,
``step(state, action) -> State``) for a *single* environment, with no time limit:
``state.done`` is 1.0 only on true termination (failure or success). The time limit,
batching, auto-reset and episode statistics are added by ``gmmil_jax.envs.wrappers``.

Dtypes are explicit everywhere (float32 observations, rewards and ``done``; int32
discrete actions) so that ``reset`` and ``step`` return identically-typed states and
nothing retraces inside ``lax.scan``.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

__all__ = [
    "Env",
    "PHYSICS_PROFILES",
    "State",
    "TaskEnv",
    "TaskSpec",
    "check_action",
    "check_physics_profile",
]

PHYSICS_PROFILES = ("faithful", "fast")
"""Simulator settings a task can be built with: 'faithful' (the default) keeps the
reference model's solver, iterations and contacts; 'fast' (MuJoCo tasks only) spends less
solver effort and, where it pays, drops self-collisions (``gmmil_jax.envs.mujoco_task``)."""


def check_physics_profile(physics: str) -> None:
    """Raise a one-line ``ValueError`` for a profile not in ``PHYSICS_PROFILES``."""
    if physics not in PHYSICS_PROFILES:
        raise ValueError(
            f"unknown physics profile {physics!r}; valid profiles: {', '.join(PHYSICS_PROFILES)}"
        )


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """Static description of a task (hashable, closed over by compiled code)."""

    name: str
    """Registry name, e.g. ``"cartpole"``."""
    obs_dim: int
    """Length of the observation vector."""
    action_dim: int
    """Number of discrete actions (``discrete``) or length of the action vector."""
    discrete: bool
    """True for a categorical action space (int32 scalar actions)."""
    max_episode_steps: int
    """Time limit; reaching it truncates (bootstrapped), it does not terminate."""
    ends_on: Literal["failure", "success", "never"]
    """How an episode terminates early: decides the sign of imitation rewards."""
    version: str = "v0"
    """Semantics the task follows (gym v0 for classic control, gymnasium v4 for MuJoCo)."""
    action_low: float = -1.0
    """Lower bound of continuous actions (ignored for discrete tasks)."""
    action_high: float = 1.0
    """Upper bound of continuous actions (ignored for discrete tasks)."""
    physics_profile: str = "faithful"
    """Simulator settings (``PHYSICS_PROFILES``): 'faithful' keeps the reference model's
    solver, iterations and contacts; 'fast' (MuJoCo tasks only) is measured against it in
    benchmarks/NOTES.md. Recorded in every run's config.json (task spec) and in every
    expert record, so that results of the two profiles stay apart."""
    backend: str = "jax"
    """Who integrates the physics (``gmmil_jax.envs.engines``): 'jax' (the classic tasks'
    own JAX dynamics), 'mjx' or 'mujoco' (MuJoCo's C engine); recorded like the profile."""


class TaskEnv(Env):
    """A brax ``Env`` whose sizes come from its ``spec``; ``backend_name`` names the physics."""

    spec: TaskSpec
    backend_name: str = "jax"

    @property
    def observation_size(self) -> int:
        return self.spec.obs_dim

    @property
    def action_size(self) -> int:
        return self.spec.action_dim

    @property
    def backend(self) -> str:
        return self.backend_name


def check_action(spec: TaskSpec, action: jax.Array) -> None:
    """Raise a clear ``ValueError`` when ``action`` has the wrong shape or dtype.

    Runs at trace time (shapes and dtypes are static), so it costs nothing compiled.
    Discrete tasks take an integer scalar per environment; continuous tasks a float
    vector of length ``spec.action_dim``.
    """
    action = jnp.asarray(action)
    if spec.discrete:
        if action.shape != () or not jnp.issubdtype(action.dtype, jnp.integer):
            raise ValueError(
                f"{spec.name}: expected an integer scalar action in [0, {spec.action_dim}), "
                f"got shape {action.shape} dtype {action.dtype}; "
                "batch with gmmil_jax.envs.make(..., num_envs=B) instead of passing batches "
                "to a single environment."
            )
    else:
        if action.shape != (spec.action_dim,) or not jnp.issubdtype(action.dtype, jnp.floating):
            raise ValueError(
                f"{spec.name}: expected a float action of shape ({spec.action_dim},), "
                f"got shape {action.shape} dtype {action.dtype}."
            )

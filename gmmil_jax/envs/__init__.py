"""Tasks: ``make(name)`` builds a batched, auto-resetting JAX environment.

>>> env = make("cartpole", num_envs=8)
>>> state = env.reset(jax.random.key(0))          # obs [8, 4]
>>> state = env.step(state, jnp.zeros(8, jnp.int32))

Raw single-environment tasks (no time limit) come from ``make_raw``; both follow brax's
``Env``/``State`` API. ``spec(name)`` gives the static ``TaskSpec`` without building.

``physics`` picks the simulator settings of a MuJoCo task (``PHYSICS_PROFILES``):
``"faithful"`` (default, gymnasium's model) or ``"fast"`` (fewer solver iterations,
humanoid without self-collisions; what each task changes is in
``gmmil_jax.envs.mujoco_task``).
The classic tasks and ``brax:`` tasks have only ``"faithful"``. ``spec.physics_profile``
says which one an instance runs.

``backend`` picks who integrates a MuJoCo task (``gmmil_jax.envs.engines``): ``"mjx"``,
``"mujoco"`` (MuJoCo's C engine, stepped from inside the compiled program) or ``"auto"``
(the default: the C engine on a CPU platform, MJX on an accelerator). The classic tasks
are pure JAX and take only ``"auto"``. ``spec.backend`` says which one an instance runs.
"""

from __future__ import annotations

import difflib

from gmmil_jax.envs.base import (
    PHYSICS_PROFILES,
    Env,
    State,
    TaskSpec,
    check_action,
    check_physics_profile,
)
from gmmil_jax.envs.brax_tasks import make_brax_task
from gmmil_jax.envs.classic import CLASSIC_TASKS
from gmmil_jax.envs.engines import BACKENDS, PhysicsError, check_backend, resolve_backend
from gmmil_jax.envs.mujoco import MUJOCO_TASKS
from gmmil_jax.envs.wrappers import BatchedEnv

__all__ = [
    "BACKENDS",
    "PHYSICS_PROFILES",
    "PhysicsError",
    "Env",
    "State",
    "TaskSpec",
    "BatchedEnv",
    "check_action",
    "check_backend_for",
    "check_physics",
    "make",
    "make_raw",
    "names",
    "resolve_backend",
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


def check_physics(name: str, physics: str) -> None:
    """Raise a one-line ``ValueError`` unless task ``name`` has profile ``physics`` (no build)."""
    check_physics_profile(physics)
    if physics == "faithful":
        return
    if name.startswith("brax:"):
        why = "brax's environments keep brax's own settings"
    else:
        _lookup(name)
        if name in MUJOCO_TASKS:
            return
        why = "it is a classic-control task, not a MuJoCo one"
    raise ValueError(
        f"physics profile {physics!r} is for the MuJoCo tasks ({', '.join(MUJOCO_TASKS)}); "
        f"'{name}' has only 'faithful': {why}"
    )


def check_backend_for(name: str, backend: str) -> None:
    """Raise a one-line ``ValueError`` unless task ``name`` can run on ``backend`` (no build)."""
    check_backend(backend)
    if backend == "auto":
        return
    if name.startswith("brax:"):
        if backend == "mjx":
            return
        why = "brax's environments run on MJX only"
    else:
        _lookup(name)
        if name in MUJOCO_TASKS:
            return
        why = "it is a classic-control task in pure JAX, with no physics engine to choose"
    raise ValueError(
        f"physics backend {backend!r} is for the MuJoCo tasks ({', '.join(MUJOCO_TASKS)}); "
        f"'{name}' takes only 'auto': {why}"
    )


def make_raw(name: str, physics: str = "faithful", backend: str = "auto") -> Env:
    """The single-environment task, without time limit or auto-reset.

    ``"brax:<name>"`` wraps brax's own MJX environment ``<name>`` (brax semantics).
    ``physics``: ``"faithful"`` or (MuJoCo tasks) ``"fast"``; anything else is a
    ``ValueError`` naming the valid profiles (``check_physics``). ``backend``: ``"auto"``,
    ``"mjx"`` or ``"mujoco"`` (MuJoCo tasks; ``check_backend_for``).
    """
    check_physics(name, physics)
    check_backend_for(name, backend)
    if name.startswith("brax:"):
        return make_brax_task(name[len("brax:") :])
    factory = _lookup(name)
    return factory(physics=physics, backend=backend) if name in MUJOCO_TASKS else factory()


def spec(name: str, physics: str = "faithful", backend: str = "auto") -> TaskSpec:
    """Static description of task ``name`` under physics profile ``physics``."""
    return make_raw(name, physics, backend).spec


def make(
    name: str,
    num_envs: int = 1,
    max_episode_steps: int | None = None,
    physics: str = "faithful",
    spread_starts: bool = False,
    backend: str = "auto",
) -> BatchedEnv:
    """``num_envs`` auto-resetting copies of task ``name`` with its time limit.

    ``spread_starts``: desynchronise the copies' episodes (random initial step counters,
    see ``gmmil_jax.envs.wrappers``); for training batches, not for evaluation.
    """
    return BatchedEnv(make_raw(name, physics, backend), num_envs, max_episode_steps, spread_starts)

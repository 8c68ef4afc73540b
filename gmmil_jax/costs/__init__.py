"""Cost learners: the one pluggable reward slot of the trainer.

Every learner is a ``CostLearner`` of three pure functions (``init``, ``reward``,
``update``; see ``costs.base``); the trainer calls them without knowing which one runs.

- ``gmmil``: the MMD witness (Kim & Park), optionally importance-weighted (gmmil-is)
- ``gail``: a discriminator (Ho & Ermon 2016)
- ``fem``, ``gtal``: linear costs on fixed features (Abbeel & Ng 2004; Syed & Schapire 2007)
- ``true_reward``: the task's reward, to train experts

``from_config(config)`` builds the one a ``TrainConfig`` names.
"""

from __future__ import annotations

from typing import Any

from gmmil_jax.costs.base import CostLearner, shaped_true_reward, true_reward

__all__ = ["CostLearner", "true_reward", "shaped_true_reward", "from_config", "ALGORITHMS"]

ALGORITHMS = ("gmmil", "gmmil-is", "gail", "fem", "gtal", "true-reward")
"""Algorithms that run through the TRPO trainer (bc trains apart, see gmmil_jax.bc)."""


def from_config(config: Any, mesh: Any = None) -> CostLearner:
    """The cost learner a ``TrainConfig`` names (``config.algo``, ``config.shaping``)."""
    from gmmil_jax import envs

    spec = envs.spec(config.env)
    if config.algo not in ALGORITHMS:
        raise ValueError(
            f"unknown algorithm '{config.algo}' for the TRPO trainer; known: {', '.join(ALGORITHMS)}"
        )
    if config.algo in ("gmmil", "gmmil-is"):
        from gmmil_jax.costs.gmmil import make_gmmil

        return make_gmmil(spec, config.gmmil, mesh)
    if config.algo == "gail":
        from gmmil_jax.costs.gail import make_gail

        return make_gail(spec, config.gail)
    if config.algo in ("fem", "gtal"):
        from gmmil_jax.costs.linear import make_linear

        return make_linear(spec, config.algo, config.linear)
    if config.shaping is not None:
        from gmmil_jax.envs.classic import POTENTIALS

        if config.shaping not in POTENTIALS:
            raise ValueError(
                f"unknown shaping '{config.shaping}'; known: {', '.join(sorted(POTENTIALS))}"
            )
        return shaped_true_reward(POTENTIALS[config.shaping], config.gamma)
    return true_reward()

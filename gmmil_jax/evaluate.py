"""``python -m gmmil_jax.evaluate RUN``: score a trained run again, on either physics backend.

    python -m gmmil_jax.evaluate runs/hopper-gmmil-20261215-101500 --backend mujoco

Reads the run's ``config.json`` and its newest checkpoint (only the policy and its
observation statistics: the environment state in the checkpoint belongs to the backend
that trained it and is not needed), then plays ``--episodes`` fresh episodes per seed of
the true reward with sampled actions and with the policy's mode, on ``--backend``
(default ``mujoco``, MuJoCo's C engine: gymnasium's own physics, so an MJX-trained result
can always be checked on the reference engine). Prints one line per seed and, with
``--json``, writes the figures with the environment they were measured in.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import numpy as np

from gmmil_jax import checkpoints, envs, runs
from gmmil_jax.networks import ObsStats, make_policy
from gmmil_jax.rollout import evaluate, policy_act_fn

__all__ = ["evaluate_run", "main"]


def evaluate_run(
    run: str | Path,
    backend: str = "mujoco",
    episodes: int = 50,
    seed: int = 10_000,
    step: int | None = None,
) -> dict:
    """Returns ``[S, E]`` of run ``run``'s policy (stochastic and mode) on ``backend``.

    Raises ``ValueError`` / ``CheckpointError`` / ``RunFolderError`` with one line for a
    folder that is not a run, has no checkpoint, or a backend the task cannot take.
    """
    path = Path(run)
    config = runs.load_run_config(path)
    envs.check_backend_for(config.env, backend)
    if episodes <= 0:
        raise ValueError(f"--episodes must be positive, got {episodes}")
    env = envs.make(config.env, num_envs=episodes, physics=config.physics, backend=backend)
    spec = env.spec
    policy = make_policy(spec.obs_dim, spec.action_dim, spec.discrete, config.policy_hidden)
    keys = jax.random.split(jax.random.key(0), config.num_seeds)
    target = {
        "policy_params": jax.vmap(policy.init)(keys),
        "obs_stats": jax.vmap(lambda _: ObsStats.identity(spec.obs_dim))(keys),
    }
    step, saved = checkpoints.restore(path / "checkpoints", target, step=step, partial=True)
    saved["obs_stats"] = ObsStats(**saved["obs_stats"]) if isinstance(
        saved["obs_stats"], dict
    ) else saved["obs_stats"]

    @jax.jit
    def scores(params, stats, key):
        out = []
        for deterministic in (False, True):
            out.append(evaluate(env, policy_act_fn(policy, params, stats, deterministic), key)[0])
        return tuple(out)

    eval_keys = jax.random.split(jax.random.key(seed), config.num_seeds)
    stochastic, mode = [], []
    for s in range(config.num_seeds):
        params = jax.tree.map(lambda x: x[s], saved["policy_params"])
        stats = jax.tree.map(lambda x: x[s], saved["obs_stats"])
        r, d = jax.device_get(scores(params, stats, eval_keys[s]))
        stochastic.append(r)
        mode.append(d)
    return dict(
        run=str(path),
        env=config.env,
        algo=config.algo,
        trained_on=_trained_backend(path),
        backend=spec.backend,
        physics=config.physics,
        checkpoint_step=step,
        episodes=episodes,
        eval_seed=seed,
        returns=np.asarray(stochastic).tolist(),
        returns_deterministic=np.asarray(mode).tolist(),
        **runs.eval_summary(config.env, np.asarray(stochastic), np.asarray(mode)),
        **runs.environment_info(),
    )


def _trained_backend(path: Path) -> str | None:
    """The backend recorded in the run's config.json task spec (None for older runs)."""
    try:
        return json.loads((path / "config.json").read_text()).get("task", {}).get("backend")
    except (OSError, ValueError):
        return None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m gmmil_jax.evaluate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("run", help="a run folder (holds config.json and checkpoints/)")
    p.add_argument(
        "--backend", default="mujoco", choices=envs.BACKENDS, help="physics backend to score on"
    )
    p.add_argument("--episodes", type=int, default=50, help="episodes per seed and mode")
    p.add_argument("--seed", type=int, default=10_000, help="evaluation seed")
    p.add_argument("--step", type=int, default=None, help="checkpoint step (default: newest)")
    p.add_argument("--json", default=None, help="also write the result to this file")
    args = p.parse_args(argv)
    try:
        result = evaluate_run(args.run, args.backend, args.episodes, args.seed, args.step)
    except (ValueError, OSError, checkpoints.CheckpointError, runs.RunFolderError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    trained = result["trained_on"] or "an unrecorded backend"
    print(
        f"{result['env']} {result['algo']} (trained on {trained}), checkpoint "
        f"{result['checkpoint_step']}, scored on {result['backend']}, {args.episodes} episodes:"
    )
    norm = result["normalized_score"] or [None] * len(result["eval_return_mean"])
    norm_d = result["normalized_score_deterministic"] or [None] * len(norm)
    for s, (m, md, n, nd) in enumerate(
        zip(result["eval_return_mean"], result["eval_return_deterministic_mean"], norm, norm_d)
    ):
        extra = f"  normalised {n:.2f} / {nd:.2f}" if n is not None else ""
        print(f"  seed {s}: return {m:.1f} (sampled), {md:.1f} (mode){extra}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

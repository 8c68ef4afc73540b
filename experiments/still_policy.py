"""What a policy that does nothing scores: the zero action on each continuous MuJoCo task.

    python experiments/still_policy.py --tasks reacher hopper --episodes 50 \
        --out results/still-policy.json

The tables normalise a return as (R − random) / (expert − random), with the uniformly
random policy's return as 0 (``random_return`` of the shipped expert's record). Where the
control cost is large against the task's reward, random actions are far worse than none,
so a policy that holds still scores well above 0: on reacher a motionless arm is most of
the way to the expert. This plays a = 0 (the centre of every action box, which is what an
untrained Gaussian policy's mode plays) for ``--episodes`` fresh episodes from
``--seed`` and prints its return, its episode length and its normalised score beside the
record's expert and random returns, so that a cell of the tables can be read against
"did nothing".
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gmmil_jax import envs
from gmmil_jax.experts import ExpertError, load_expert
from gmmil_jax.rollout import evaluate
from gmmil_jax.runs import environment_info

MUJOCO = ("reacher", "halfcheetah", "hopper", "walker2d", "ant", "humanoid")


def zero_act_fn(action_dim: int):
    """``act(key, obs [..., obs_dim]) -> zeros [..., action_dim]``: the motionless policy."""

    def act(key, obs):
        del key
        return jnp.zeros(obs.shape[:-1] + (action_dim,), jnp.float32)

    return act


def still_policy(task: str, episodes: int = 50, seed: int = 10_000) -> dict:
    """The zero action's returns and lengths on ``task`` (``episodes`` fresh episodes),
    normalised with the shipped expert's record: ``return_mean, return_std, length_mean,
    normalised, expert_return, random_return``."""
    spec = envs.spec(task)
    if spec.discrete:
        raise ValueError(f"'{task}' has discrete actions: no zero action to play")
    record = load_expert(task).info
    expert, random = record["eval_return"]["mean"], record["random_return"]["mean"]
    env = envs.make(task, num_envs=episodes)
    act = zero_act_fn(spec.action_dim)
    returns, lengths = jax.jit(lambda k: evaluate(env, act, k))(jax.random.PRNGKey(seed))
    returns, lengths = np.asarray(returns, np.float64), np.asarray(lengths, np.float64)
    return dict(
        return_mean=float(returns.mean()),
        return_std=float(returns.std()),
        length_mean=float(lengths.mean()),
        normalised=float((returns.mean() - random) / (expert - random)),
        expert_return=float(expert),
        random_return=float(random),
        episodes=episodes,
        seed=seed,
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=list(MUJOCO), help="continuous tasks")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=10_000, help="the sweeps' evaluation seed")
    p.add_argument("--out", type=Path, default=None, help="write the figures as JSON here")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be at least 1, got {args.episodes}")
    results = {}
    for task in args.tasks:
        try:
            r = still_policy(task, args.episodes, args.seed)
        except (KeyError, ValueError, ExpertError) as err:
            print(f"error: {task}: {err}", file=sys.stderr)
            return 2
        results[task] = r
        print(
            f"{task:12s} zero action {r['return_mean']:10.2f} ± {r['return_std']:8.2f} "
            f"(length {r['length_mean']:6.1f}) = {r['normalised']:5.2f} normalised "
            f"(expert {r['expert_return']:.2f}, random {r['random_return']:.2f})"
        )
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        payload = dict(environment=environment_info(), tasks=results)
        args.out.write_text(json.dumps(payload, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

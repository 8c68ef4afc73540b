"""How a shipped expert's sampled return depends on its Gaussian's width (a diagnostic).

    python experiments/expert_width.py --env humanoid --scales 1 0.9 0.8 0.7 0.5
    python experiments/expert_width.py --env humanoid --scales 1 --episodes 500 --seed 20000 \
        --root runs/candidate     # a trained expert not yet shipped (runs/candidate/humanoid)

Evaluates the shipped expert of a continuous task on the true reward with its actions
sampled from N(mean(s), (c·σ)²) for each scale c (σ = exp(log_std), the policy's own
state-independent width), ``--episodes`` episodes from the same seed per scale, and prints
mean ± std and the number of episodes below ``--fall-below`` of the return. c = 1 is the
shipped policy (with ``--seed 10000`` it reproduces the record's fresh evaluation). What
it tells: whether a sampled policy's shortfall against its target is the width of its
Gaussian (the mode scores well; the samples fall) rather than its mean. It ships nothing:
a scaled policy is not one TRPO trained.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from gmmil_jax import envs
from gmmil_jax.experts import ExpertError, evaluate_act, expert_target, load_expert
from gmmil_jax.rollout import policy_act_fn


def _is_log_std(path) -> bool:
    return "log_std" in jax.tree_util.keystr(path)


def scale_width(params, factor: float):
    """``params`` with every ``log_std`` leaf shifted by log ``factor`` (σ → factor·σ)."""
    if not factor > 0:
        raise ValueError(f"a width scale must be positive, got {factor}")
    shift = math.log(factor)

    def leaf(path, x):
        return x + shift if _is_log_std(path) else x

    return jax.tree_util.tree_map_with_path(leaf, params)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", required=True, help="a continuous task with a shipped expert")
    p.add_argument("--scales", type=float, nargs="+", default=[1.0, 0.9, 0.8, 0.7, 0.5])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=10_000, help="the record's fresh-evaluation seed")
    p.add_argument("--fall-below", type=float, default=6000.0, help="count episodes below this")
    p.add_argument(
        "--root", type=Path, default=None,
        help="a folder of experts (<root>/<task>/expert.json) instead of the shipped ones, "
        "e.g. a candidate from `experts train --out <root>/<task>` before it replaces the shipped",
    )
    args = p.parse_args(argv)
    try:
        if envs.spec(args.env).discrete:
            raise ExpertError(f"'{args.env}' has discrete actions: its policy has no width")
        expert = load_expert(args.env, args.root)
        leaves = jax.tree_util.tree_leaves_with_path(expert.params)
        log_std = [x for k, x in leaves if _is_log_std(k)]
        record = expert.info["eval_return"]["mean"]
        print(
            f"{args.env}: mean log σ {float(jnp.mean(log_std[0])):.3f}, "
            f"target {expert_target(args.env)}, record {record:.1f}"
        )
        for c in args.scales:
            t = time.time()
            params = scale_width(expert.params, c)
            act = policy_act_fn(expert.policy, params, expert.obs_stats, False)
            r = evaluate_act(args.env, act, args.episodes, args.seed)
            falls = int((r < args.fall_below).sum())
            print(
                f"σ × {c:g}: {r.mean():.1f} ± {r.std():.1f} over {args.episodes} episodes, "
                f"{falls} below {args.fall_below:g} ({time.time() - t:.0f} s)"
            )
    except (ExpertError, KeyError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

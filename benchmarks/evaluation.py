"""The trainer's evaluation against the full-length scans it replaced: a ratio from one run.

    python benchmarks/evaluation.py --env hopper --episodes 50 --seeds 1

``Trainer.evaluate_modes`` (since session 32) steps the sampled and the mode evaluation
together (one ``vmap`` over the pair) in a ``lax.while_loop`` that stops once every copy's
first episode has ended: ``max`` of the episodes' lengths steps. Before, each was its own
``lax.scan`` of the full time limit ``T`` (``full_scan_modes`` below, that code): ``2 T``
steps whatever the policy. This times both on the trainer's initial policy (an untrained
policy: on the locomotion tasks it falls within a few hundred steps, as every policy does
early in training), checks that they return the same numbers to float32 rounding (the
batched pair may round the policy and the returns' sums differently in the last bit; the
largest difference is reported, and more than ``rtol`` 1e-5 + ``atol`` 1e-3 stops the
script: that is a bug, not rounding), and reports their compile
seconds, best-of-``--repeats`` wall and process-CPU seconds, the steps each stepped and the
ratios. Where every episode lasts the whole limit (a trained walker) the pair alone is left:
at most 2×, and less on the host engine, where a step's cost is its work, not its latency.
One JSON file under ``--out``.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
from common import compile_timed, say, script_parser, write_result

from gmmil_jax import experts
from gmmil_jax.config import preset
from gmmil_jax.rollout import policy_act_fn
from gmmil_jax.runs import environment_info
from gmmil_jax.trainer import Trainer, seed_keys


def full_scan_evaluate(env, act, key):
    """The evaluation before session 32: returns and lengths ``[E]`` after a ``lax.scan``
    of all ``T = env.max_episode_steps`` steps, keeping each copy's first episode."""
    k_reset, k_run = jax.random.split(key)
    state = env.reset(k_reset)
    n = env.num_envs

    def step(carry, k):
        state, returns, lengths, finished = carry
        nxt = env.step(state, act(k, state.obs))
        first = (nxt.done > 0) & ~finished
        returns = jnp.where(first, nxt.metrics["episode_return"], returns)
        lengths = jnp.where(first, nxt.metrics["episode_length"], lengths)
        return (nxt, returns, lengths, finished | (nxt.done > 0)), None

    zeros = jnp.zeros(n, jnp.float32)
    init = (state, zeros, zeros, jnp.zeros(n, bool))
    keys = jax.random.split(k_run, env.max_episode_steps)
    (_, returns, lengths, _), _ = jax.lax.scan(step, init, keys)
    return returns, lengths


def full_scan_modes(trainer: Trainer):
    """``(states [S], keys [S, 2]) -> (sampled [S, E], mode [S, E], their first episodes'
    lengths [S, E] and [S, E])``: two full-length scans."""

    def one(state, key):
        (r_s, l_s), (r_m, l_m) = (
            full_scan_evaluate(
                trainer.eval_env,
                policy_act_fn(trainer.policy, state.policy_params, state.obs_stats, det),
                key,
            )
            for det in (False, True)
        )
        return r_s, r_m, l_s, l_m

    return jax.vmap(one)


def best_wall_and_cpu(fn, args, repeats: int) -> tuple[float, float]:
    """The best wall and the best process-CPU seconds over ``repeats`` calls of ``fn(*args)``
    (both clocks on the same calls: a full-length scan on an accelerator costs minutes)."""
    wall = cpu = float("inf")
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn(*args))
        wall, cpu = min(wall, time.perf_counter() - t), min(cpu, time.process_time() - c)
    return wall, cpu


def main() -> None:
    parser = script_parser(__doc__)
    parser.add_argument("--env", default="hopper")
    parser.add_argument("--episodes", type=int, default=50, help="evaluation episodes (E)")
    parser.add_argument("--seeds", type=int, default=1, help="vmapped runs (S)")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    config = preset(args.env, algo="gmmil", num_trajs=1, num_envs=8, rollout_length=10,
                    chunk_size=1, iterations=1, eval_episodes=args.episodes,
                    num_seeds=args.seeds)  # fmt: skip
    trainer = Trainer(config)
    keys = seed_keys(config)
    state = trainer.init(keys, experts.expert_data_for(config))
    eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1000))(keys)
    limit = trainer.eval_env.max_episode_steps
    say(f"{args.env}: E = {args.episodes}, S = {args.seeds}, limit {limit} steps")

    rows = {}
    outputs = {}
    for name, fn in (("while_pair", jax.vmap(trainer.evaluate_modes_one)),
                     ("full_scans", full_scan_modes(trainer))):  # fmt: skip
        compiled, compile_s = compile_timed(fn, state, eval_keys)
        outputs[name] = [np.asarray(x) for x in compiled(state, eval_keys)]  # and warm-up
        wall, cpu = best_wall_and_cpu(compiled, (state, eval_keys), args.repeats)
        rows[name] = dict(compile_s=compile_s, wall_s=wall, cpu_s=cpu)
        say(f"  {name}: compile {compile_s:.1f} s, wall {wall:.3f} s, cpu {cpu:.3f} s")
    pairs = list(zip(outputs["while_pair"], outputs["full_scans"][:2]))  # the returns
    diff = max(float(np.max(np.abs(a - b))) for a, b in pairs)
    same = all(np.allclose(a, b, rtol=1e-5, atol=1e-3) for a, b in pairs)
    if not same:
        raise SystemExit(f"the two evaluations disagree by up to {diff:g} in a return: a bug")
    # the while loop steps until the longest first episode of either evaluation has ended
    # (the full scans' lengths: the same episodes, to the rounding checked above)
    lengths = np.stack(outputs["full_scans"][2:])
    rows["while_pair"]["steps"] = int(lengths.max())
    rows["full_scans"]["steps"] = 2 * limit
    ratios = dict(
        wall=rows["full_scans"]["wall_s"] / rows["while_pair"]["wall_s"],
        cpu=rows["full_scans"]["cpu_s"] / rows["while_pair"]["cpu_s"],
        steps=rows["full_scans"]["steps"] / rows["while_pair"]["steps"],
    )
    say(f"  same returns to rounding (largest difference {diff:.2g}); steps "
        f"{rows['while_pair']['steps']} against {rows['full_scans']['steps']}; full scans / "
        f"while pair: wall {ratios['wall']:.2f}x, cpu {ratios['cpu']:.2f}x")  # fmt: skip
    write_result(
        args.out,
        f"evaluation-{args.env}",
        environment_info(),
        args,
        rows=rows,
        ratios=ratios,
        same_returns=same,
        max_abs_difference=diff,
        mean_return=dict(zip(("sampled", "mode"), map(float, map(np.mean, outputs["while_pair"])))),
        max_first_episode_length=int(lengths.max()),
        time_limit=limit,
    )


if __name__ == "__main__":
    main()

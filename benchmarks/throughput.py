"""Env steps per second: the rollout alone, and the full training iteration.

    python benchmarks/throughput.py --env cartpole --num-envs 50 1000 --out benchmarks/results

For each batch size B (environments per run) it times, after compilation,
- ``rollout``: T steps of the batched env with the policy sampling actions,
- ``iteration``: a whole compiled chunk (rollout, GAE, TRPO step, value fit),
and writes one JSON file with device, versions, commit, compile times and steps/s (after
every batch size, so that a run cut at its time limit keeps what it measured).
Speed is reported as a ratio within one run (iteration ÷ rollout); absolute numbers
depend on the machine.
"""

from __future__ import annotations

import time

import jax
from common import best_time, say, script_parser, write_result

from gmmil_jax import envs
from gmmil_jax.config import preset
from gmmil_jax.networks import ObsStats, make_policy
from gmmil_jax.rollout import rollout
from gmmil_jax.runs import environment_info
from gmmil_jax.trainer import Trainer, seed_keys


def bench_rollout(task: str, num_envs: int, length: int, repeats: int) -> dict:
    env = envs.make(task, num_envs=num_envs)
    spec = env.spec
    policy = make_policy(spec.obs_dim, spec.action_dim, spec.discrete)
    params = policy.init(jax.random.PRNGKey(0))
    stats = ObsStats.identity(spec.obs_dim)
    state = jax.jit(env.reset)(jax.random.PRNGKey(1))  # eager: op by op, slow
    fn = jax.jit(lambda s, k: rollout(env, policy, params, stats, s, k, length))
    t = time.perf_counter()
    fn.lower(state, jax.random.PRNGKey(2)).compile()
    compile_s = time.perf_counter() - t
    best = best_time(fn, state, jax.random.PRNGKey(2), repeats=repeats)
    return dict(compile_s=compile_s, seconds=best, steps_per_s=num_envs * length / best)


def bench_iteration(task: str, num_envs: int, length: int, chunk: int, repeats: int) -> dict:
    config = preset(
        task,
        algo="true-reward",
        num_envs=num_envs,
        rollout_length=length,
        chunk_size=chunk,
        iterations=chunk,
        value={"minibatches": min(10, num_envs * length)},
    )
    trainer = Trainer(config)
    state = trainer.init(seed_keys(config))
    t = time.perf_counter()
    compiled = jax.jit(jax.vmap(trainer.chunk_one)).lower(state).compile()
    compile_s = time.perf_counter() - t
    best = best_time(compiled, state, repeats=repeats)
    return dict(
        compile_s=compile_s,
        seconds=best,
        steps_per_s=chunk * config.batch_size / best,
        batch_size=config.batch_size,
        iterations=chunk,
    )


def main() -> None:
    p = script_parser(__doc__)
    p.add_argument("--env", nargs="+", default=["cartpole"], help="tasks")
    p.add_argument("--num-envs", type=int, nargs="+", default=[50, 1000], help="batch sizes B")
    p.add_argument("--rollout-length", type=int, default=100, help="steps T per env per iteration")
    p.add_argument("--chunk", type=int, default=5, help="iterations per timed chunk")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats (best kept)")
    args = p.parse_args()
    info = environment_info()
    results = []
    for task in args.env:
        for b in args.num_envs:
            say(f"{task} B={b}: rollout")
            r = bench_rollout(task, b, args.rollout_length, args.repeats)
            say(f"  rollout: compile {r['compile_s']:.1f} s, {r['steps_per_s']:,.0f} steps/s")
            it = bench_iteration(task, b, args.rollout_length, args.chunk, args.repeats)
            row = dict(
                task=task,
                num_envs=b,
                rollout_length=args.rollout_length,
                rollout=r,
                iteration=it,
                iteration_over_rollout=it["steps_per_s"] / r["steps_per_s"],
            )
            results.append(row)
            print(
                f"{task:<12} B={b:<6} rollout {r['steps_per_s']:>12,.0f} steps/s   "
                f"iteration {it['steps_per_s']:>10,.0f} steps/s   ratio {row['iteration_over_rollout']:.2f}   "
                f"(compile {r['compile_s']:.1f} s / {it['compile_s']:.1f} s)",
                flush=True,
            )
            # after every row, so that a run cut at its time limit keeps what it measured
            path = write_result(args.out, "throughput", info, args, quiet=True, results=results)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

"""Env steps per second: the rollout alone, and the full training iteration.

    python benchmarks/throughput.py --env cartpole --num-envs 50 1000 --out benchmarks/results

For each batch size B (environments per run) it times, after compilation,
- ``rollout``: T steps of the batched env with the policy sampling actions,
- ``iteration``: a whole compiled chunk (rollout, GAE, TRPO step, value fit),
and writes one JSON file with device, versions, commit, compile times and steps/s (after
every measurement, so that a run cut at its time limit keeps what it measured: a batch size
whose rollout is timed but whose iteration is not waits under ``pending``). ``--resume``
reads that file back (same card: the device is in its name) and measures only what it lacks,
so a batch size too slow to compile in one sitting (humanoid's, on a GPU) ends over two.
Speed is reported as a ratio within one run (iteration ÷ rollout); absolute numbers
depend on the machine.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
from common import best_time, result_path, say, script_parser, write_result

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


def resumable(path: Path, args) -> tuple[list[dict], dict[str, dict]]:
    """``(rows, pending)`` from an earlier run's JSON at ``path`` when its rollout length,
    chunk and repeats are this run's; ``pending`` maps ``"<task>/<B>"`` to a timed rollout
    whose iteration is still to be measured. Nothing (``[], {}``) when absent or different."""
    if not path.is_file():
        return [], {}
    try:
        prev = json.loads(path.read_text())
    except json.JSONDecodeError:
        say(f"{path} is not readable JSON (a run cut while writing?); measuring afresh")
        return [], {}
    same = ("rollout_length", "chunk", "repeats")
    if any(prev.get("args", {}).get(k) != getattr(args, k) for k in same):
        say(f"{path} was measured with other {', '.join(same)}; measuring afresh")
        return [], {}
    return list(prev.get("results", [])), dict(prev.get("pending", {}))


def main() -> None:
    p = script_parser(__doc__)
    p.add_argument("--env", nargs="+", default=["cartpole"], help="tasks")
    p.add_argument("--num-envs", type=int, nargs="+", default=[50, 1000], help="batch sizes B")
    p.add_argument("--rollout-length", type=int, default=100, help="steps T per env per iteration")
    p.add_argument("--chunk", type=int, default=5, help="iterations per timed chunk")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats (best kept)")
    p.add_argument(
        "--resume", action="store_true",
        help="keep what this card's JSON in --out already holds and measure the rest",
    )  # fmt: skip
    args = p.parse_args()
    info = environment_info()
    path = result_path(args.out, "throughput", info)
    results, pending = resumable(path, args) if args.resume else ([], {})

    def save() -> None:
        write_result(args.out, "throughput", info, args, quiet=True, results=results,
                     pending=pending)  # fmt: skip

    done = {(row["task"], row["num_envs"]) for row in results}
    for task in args.env:
        for b in args.num_envs:
            if (task, b) in done:
                say(f"{task} B={b}: already in {path.name}, skipped")
                continue
            r = pending.get(f"{task}/{b}")
            if r is None:
                say(f"{task} B={b}: rollout")
                r = bench_rollout(task, b, args.rollout_length, args.repeats)
                pending[f"{task}/{b}"] = r
                save()
            else:
                say(f"{task} B={b}: rollout from {path.name}")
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
            del pending[f"{task}/{b}"]
            print(
                f"{task:<12} B={b:<6} rollout {r['steps_per_s']:>12,.0f} steps/s   "
                f"iteration {it['steps_per_s']:>10,.0f} steps/s   "
                f"ratio {row['iteration_over_rollout']:.2f}   "
                f"(compile {r['compile_s']:.1f} s / {it['compile_s']:.1f} s)",
                flush=True,
            )
            save()
    save()
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

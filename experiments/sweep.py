"""Every algorithm × dataset size × seed on one task, each algorithm as ONE vmapped program.

    python experiments/sweep.py --task cartpole --sizes 1 4 7 10 --seeds 3 --out results

For each algorithm the runs (sizes × seeds) are stacked on the trainer's leading run
axis: each run gets its own first-n trajectories of the shipped demonstrations, its own
random subsampling offsets and its own PRNG key, padded to a common expert-set size
(padding rows weigh 0). One compiled chunk then trains all of them. BC fits all runs in
one vmapped program as well. Writes ``<out>/<task>.json``: raw and normalised returns
per algorithm, size and seed, learning curves (train return, eval return per chunk,
MMD²), wall and compile times, device, versions, commit and the full configs.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gmmil_jax import data, experts
from gmmil_jax.bc import make_bc
from gmmil_jax.config import preset, to_dict
from gmmil_jax.trainer import Trainer, environment_info

TRPO_ALGOS = ("gmmil", "gmmil-is", "gail", "fem", "gtal")


def stacked_expert(task: str, sizes: list[int], seeds: list[int], subsample: int):
    """ExpertData ``[R, M, …]`` for runs (size, seed), R = len(sizes)·len(seeds)."""
    demos = experts.load_demos(task)
    parts, runs = [], []
    for n in sizes:
        d = demos.take(n)
        for s in seeds:
            parts.append(data.expert_data(d, subsample, [1000 * n + s]))
            runs.append((n, s))
    m = max(p.obs.shape[1] for p in parts)

    def pad(a):
        width = [(0, 0), (0, m - a.shape[1])] + [(0, 0)] * (a.ndim - 2)
        return np.pad(a, width)

    stacked = data.ExpertData(
        obs=np.concatenate([pad(p.obs) for p in parts]),
        actions=np.concatenate([pad(p.actions) for p in parts]),
        weights=np.concatenate([pad(p.weights) for p in parts]),
    )
    return stacked, runs


def run_keys(runs):
    return jnp.stack([jax.random.fold_in(jax.random.PRNGKey(s), n) for n, s in runs])


def sweep_trpo(config, expert, runs, log):
    trainer = Trainer(config)
    keys = run_keys(runs)
    t0 = time.perf_counter()
    state = trainer.init(keys, expert)
    compiled = trainer.chunk.lower(state).compile()
    compile_s = time.perf_counter() - t0
    curves: dict[str, list] = {
        "train_return": [],
        "mmd2": [],
        "eval_return": [],
        "eval_iteration": [],
    }
    eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 99))(keys)
    t1 = time.perf_counter()
    chunks = config.iterations // trainer.chunk_size
    for c in range(chunks):
        state, metrics = compiled(state)
        metrics = jax.tree.map(np.asarray, metrics)
        curves["train_return"].append(metrics["train_return"])
        if "mmd2" in metrics:
            curves["mmd2"].append(metrics["mmd2"])
        ret = np.asarray(
            trainer.evaluate(state, jax.vmap(lambda k: jax.random.fold_in(k, c))(eval_keys))
        )
        curves["eval_return"].append(ret.mean(axis=1))
        curves["eval_iteration"].append((c + 1) * trainer.chunk_size)
        log(
            f"  {config.algo:<9} iter {(c + 1) * trainer.chunk_size:>4}/{config.iterations}  "
            f"eval {ret.mean():8.1f}  ({time.perf_counter() - t1:6.1f} s)"
        )
    run_s = time.perf_counter() - t1
    final = ret  # [R, E] from the last chunk's evaluation
    out = dict(
        final_returns=final,
        train_return=np.concatenate(curves["train_return"], axis=1),
        mmd2=np.concatenate(curves["mmd2"], axis=1) if curves["mmd2"] else None,
        eval_curve=np.stack(curves["eval_return"], axis=1),
        eval_iteration=curves["eval_iteration"],
        compile_s=compile_s,
        run_s=run_s,
    )
    return out


def sweep_bc(config, expert, runs, log):
    _, train_one, evaluate_one = make_bc(config)
    keys = run_keys(runs)
    t0 = time.perf_counter()
    fit = jax.jit(jax.vmap(train_one))
    compiled = fit.lower(keys, expert).compile()
    compile_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    result = compiled(keys, expert)
    jax.block_until_ready(result)
    returns = np.asarray(
        jax.jit(jax.vmap(evaluate_one))(result, jax.vmap(lambda k: jax.random.fold_in(k, 99))(keys))
    )
    run_s = time.perf_counter() - t1
    log(f"  bc        {config.bc.steps} steps  eval {returns.mean():8.1f}  ({run_s:6.1f} s)")
    return dict(
        final_returns=returns,
        compile_s=compile_s,
        run_s=run_s,
        val_losses=np.asarray(result.val_losses),
    )


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--task", required=True)
    p.add_argument("--algos", nargs="+", default=list(TRPO_ALGOS) + ["bc"])
    p.add_argument("--sizes", type=int, nargs="+", default=[1, 4, 7, 10])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--iterations", type=int, default=None, help="default: the protocol's")
    p.add_argument("--chunk-size", type=int, default=25)
    p.add_argument("--out", default="results")
    args = p.parse_args()

    info = environment_info()
    rec = experts.load_expert(args.task).info
    expert_ret, random_ret = rec["eval_return"]["mean"], rec["random_return"]["mean"]
    seeds = list(range(args.seeds))
    out_path = Path(args.out) / f"{args.task}.json"
    out_path.parent.mkdir(parents=True, exist_ok=True)
    result = dict(
        task=args.task,
        environment=info,
        expert_return=expert_ret,
        random_return=random_ret,
        sizes=args.sizes,
        seeds=seeds,
        algorithms={},
    )
    if out_path.exists():  # resume: keep algorithms already done
        prev = json.loads(out_path.read_text())
        if prev.get("sizes") == args.sizes and prev.get("seeds") == seeds:
            result["algorithms"] = prev.get("algorithms", {})
    t_all = time.perf_counter()
    for algo in args.algos:
        if algo in result["algorithms"]:
            print(f"{algo}: already in {out_path}, skipped")
            continue
        overrides = dict(num_seeds=len(args.sizes) * len(seeds), chunk_size=args.chunk_size)
        if args.iterations:
            overrides["iterations"] = args.iterations
        config = preset(args.task, algo=algo, **overrides)
        expert, runs = stacked_expert(args.task, args.sizes, seeds, config.subsample or 1)
        print(
            f"{args.task} {algo}: {len(runs)} runs vmapped, expert sets padded to {expert.obs.shape[1]} pairs"
        )
        res = (sweep_bc if algo == "bc" else sweep_trpo)(config, expert, runs, print)
        final = res["final_returns"].mean(axis=1)
        norm = (final - random_ret) / (expert_ret - random_ret)
        entry = dict(
            config=to_dict(config),
            runs=[
                dict(num_trajs=n, seed=s, eval_return=float(final[i]), normalized=float(norm[i]))
                for i, (n, s) in enumerate(runs)
            ],
            table={
                str(n): dict(
                    mean=float(np.mean([norm[i] for i, r in enumerate(runs) if r[0] == n])),
                    std=float(np.std([norm[i] for i, r in enumerate(runs) if r[0] == n])),
                    raw=float(np.mean([final[i] for i, r in enumerate(runs) if r[0] == n])),
                )
                for n in args.sizes
            },
            compile_s=res["compile_s"],
            run_s=res["run_s"],
        )
        if "eval_curve" in res:
            entry["eval_curve"] = res["eval_curve"].tolist()
            entry["eval_iteration"] = res["eval_iteration"]
            tr = res["train_return"]  # [R, iterations]; NaN where no episode ended
            entry["train_return_curve"] = [
                [None if not np.isfinite(v) else float(v) for v in r] for r in tr
            ]
            if res["mmd2"] is not None:
                entry["mmd2_curve"] = res["mmd2"].tolist()
        result["algorithms"][algo] = entry
        result["wall_s"] = time.perf_counter() - t_all
        out_path.write_text(json.dumps(result))  # after every algorithm: an interruption loses one
        row = "  ".join(
            f"{n}: {entry['table'][str(n)]['mean']:.2f}±{entry['table'][str(n)]['std']:.2f}"
            for n in args.sizes
        )
        print(
            f"{args.task} {algo:<9} normalised  {row}   ({res['compile_s']:.0f} s compile, {res['run_s']:.0f} s run)"
        )
    print(f"wrote {out_path}")


if __name__ == "__main__":
    main()

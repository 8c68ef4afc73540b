"""Every algorithm × dataset size × seed on one task, each algorithm as ONE vmapped program.

    python experiments/sweep.py --task cartpole --sizes 1 4 7 10 --seeds 3 --out results

For each algorithm the runs (sizes × seeds) are stacked on the trainer's leading run
axis: each run gets its own first-n trajectories of the shipped demonstrations, its own
random subsampling offsets and its own PRNG key, padded to a common expert-set size
(padding rows weigh 0). One compiled chunk then trains all of them. BC fits all runs in
one vmapped program as well. Writes ``<out>/<task>.json``: raw and normalised returns
per algorithm, size and seed, learning curves (train return, eval return per chunk,
MMD²), wall and compile times, device, versions, commit and the full configs. The runs
of one algorithm are ``sweep_runs.py``; this file is the command line and the results file.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

# This checkout's package first: run from a second worktree, an editable install elsewhere
# would otherwise run (and record the commit of) the other checkout's gmmil_jax.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))  # its siblings, also when loaded by path
from sweep_runs import (  # noqa: E402, F401 (plateaued, SweepBook: reached as sweep.* too)
    SweepBook,
    plateaued,
    stacked_expert,
    sweep_bc,
    sweep_trpo,
)

from gmmil_jax import experts  # noqa: E402
from gmmil_jax.config import preset, to_dict  # noqa: E402
from gmmil_jax.runs import CODE_PATHS, environment_info  # noqa: E402

TRPO_ALGOS = ("gmmil", "gmmil-is", "gail", "fem", "gtal")
# The protocol's dataset sizes (hyperparameters.md); other tasks default to the classic ones.
PROTOCOL_SIZES = {
    "reacher": [4, 11, 18],
    "hopper": [4, 11, 18, 25],
    "walker2d": [4, 11, 18, 25],
    "ant": [4, 11, 18, 25],
    "halfcheetah": [4, 11, 18, 25],
    "humanoid": [80, 160, 240],
}
CLASSIC_SIZES = [1, 4, 7, 10]
_VARIANTS = {
    "gail-ent": ("gail", dict(trpo={"entropy_coef": 1e-3})),
    "gail-is": ("gail", dict(updates_per_batch=5)),
}


def json_rows(a: np.ndarray) -> list[list[float | None]]:
    """``a [R, K]`` as JSON rows: floats, None where not finite (JSON has no NaN)."""
    return [[float(v) if np.isfinite(v) else None for v in row] for row in np.asarray(a)]


def algo_settings(name: str) -> tuple[str, dict]:
    """The trainer algorithm and config overrides behind a sweep algorithm name."""
    if name in TRPO_ALGOS or name == "bc":
        return name, {}
    if name in _VARIANTS:
        return _VARIANTS[name]
    if name.startswith("gail-lr"):
        try:
            lr = float(name[len("gail-lr") :])
        except ValueError:
            lr = -1.0
        if lr > 0:
            return "gail", dict(gail={"lr": lr})
    known = ", ".join([*TRPO_ALGOS, "bc", *_VARIANTS, "gail-lr<rate>"])
    raise SystemExit(f"unknown algorithm '{name}'; choose from {known}")


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--task", required=True)
    p.add_argument("--algos", nargs="+", default=list(TRPO_ALGOS) + ["bc"])
    p.add_argument("--sizes", type=int, nargs="+", default=None, help="default: the protocol's")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--iterations", type=int, default=None, help="default: the protocol's")
    p.add_argument("--chunk-size", type=int, default=25)
    p.add_argument("--out", default="results")
    p.add_argument(
        "--checkpoint-dir", default=None, help="save state after every chunk; resume from it"
    )
    p.add_argument(
        "--light-checkpoints",
        action="store_true",
        help="leave the environments' state out of the checkpoints (MuJoCo's is ~97%% of "
        "them); a resume then starts fresh episodes, so it no longer repeats an "
        "uninterrupted run exactly",
    )
    p.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="wall budget of this invocation (compile excluded per algorithm)",
    )
    p.add_argument(
        "--plateau",
        nargs=2,
        type=float,
        default=None,
        metavar=("WINDOW", "TOL"),
        help="stop once every run's normalised eval varied < TOL over its last WINDOW evaluations",
    )
    p.add_argument(
        "--config",
        nargs="*",
        default=[],
        metavar="FIELD=VALUE",
        help="extra config overrides for every algorithm, e.g. num_envs=200",
    )
    p.add_argument(
        "--allow-dirty",
        action="store_true",
        help="write results from a working tree whose code (gmmil_jax/, experiments/, "
        "pyproject.toml) differs from its commit; they record commit_state 'dirty'",
    )
    args = p.parse_args()
    settings = {name: algo_settings(name) for name in args.algos}  # unknown names fail first
    sizes = args.sizes or PROTOCOL_SIZES.get(args.task, CLASSIC_SIZES)
    extra = {}
    for item in args.config:
        field, _, value = item.partition("=")
        try:
            extra[field] = json.loads(value)
        except json.JSONDecodeError:
            extra[field] = value  # a plain string, e.g. obs_norm=fixed

    info = environment_info()
    if info["commit_state"] == "dirty" and not args.allow_dirty:
        raise SystemExit(
            f"error: the code differs from commit {info['commit']} (uncommitted changes under "
            f"{', '.join(CODE_PATHS)}), so a result would not say which code made it; commit "
            "first, or pass --allow-dirty (the result then records commit_state 'dirty')"
        )
    rec = experts.load_expert(args.task).info
    expert_ret, random_ret = rec["eval_return"]["mean"], rec["random_return"]["mean"]

    def norm(returns):
        return (np.asarray(returns) - random_ret) / (expert_ret - random_ret)

    seeds = list(range(args.seeds))
    out_path = Path(args.out) / f"{args.task}.json"
    out_path.parent.mkdir(parents=True, exist_ok=True)
    result = dict(
        task=args.task,
        environment=info,
        expert_return=expert_ret,
        random_return=random_ret,
        sizes=sizes,
        seeds=seeds,
        algorithms={},
    )
    if out_path.exists():  # resume: keep algorithms already done
        prev = json.loads(out_path.read_text())
        if prev.get("sizes") == sizes and prev.get("seeds") == seeds:
            result["algorithms"] = prev.get("algorithms", {})
    t_all = time.perf_counter()
    for name in args.algos:
        if (
            result["algorithms"].get(name, {}).get("complete", True)
            and name in result["algorithms"]
        ):
            print(f"{name}: already in {out_path}, skipped")
            continue
        budget = None
        if args.max_minutes is not None:
            budget = args.max_minutes - (time.perf_counter() - t_all) / 60
            if budget <= 0:
                print(f"{name}: no time left (--max-minutes {args.max_minutes}); rerun to continue")
                break
        algo, overrides = settings[name]
        overrides = dict(
            overrides, **extra, num_seeds=len(sizes) * len(seeds), chunk_size=args.chunk_size
        )
        if args.iterations:
            overrides["iterations"] = args.iterations
        config = preset(args.task, algo=algo, **overrides)
        expert, runs = stacked_expert(args.task, sizes, seeds, config.subsample or 1)
        print(
            f"{args.task} {name}: {len(runs)} runs vmapped, "
            f"expert sets padded to {expert.obs.shape[1]} pairs"
        )
        if algo == "bc":
            res = sweep_bc(config, expert, runs, print)
        else:
            ckpt = (
                Path(args.checkpoint_dir) / f"{args.task}-{name}" if args.checkpoint_dir else None
            )
            plateau = (int(args.plateau[0]), args.plateau[1]) if args.plateau else None
            res = sweep_trpo(
                config, expert, runs, print, norm, ckpt, budget, plateau, args.light_checkpoints
            )
        final = res["final_returns"].mean(axis=1)
        normalized = norm(final)
        final_det = res["final_returns_deterministic"].mean(axis=1)
        normalized_det = norm(final_det)

        def size_table(norm_runs, raw_runs):
            return {
                str(n): dict(
                    mean=float(np.mean([norm_runs[i] for i, r in enumerate(runs) if r[0] == n])),
                    std=float(np.std([norm_runs[i] for i, r in enumerate(runs) if r[0] == n])),
                    raw=float(np.mean([raw_runs[i] for i, r in enumerate(runs) if r[0] == n])),
                )
                for n in sizes
            }

        entry = dict(
            config=to_dict(config),
            complete=res.get("complete", True),
            commit=info["commit"],
            commit_state=info["commit_state"],
            # 'table' and the runs' eval_return/normalized: sampled actions; the *_deterministic
            # ones: the policy's mode (the released pipeline's score), the same episodes' starts
            evaluation=dict(episodes=config.eval_episodes, modes=["sampled", "deterministic"]),
            runs=[
                dict(
                    num_trajs=n,
                    seed=s,
                    eval_return=float(final[i]),
                    normalized=float(normalized[i]),
                    eval_return_deterministic=float(final_det[i]),
                    normalized_deterministic=float(normalized_det[i]),
                )
                for i, (n, s) in enumerate(runs)
            ],
            table=size_table(normalized, final),
            table_deterministic=size_table(normalized_det, final_det),
            compile_s=res["compile_s"],
            run_s=res["run_s"],
        )
        if "best_step" in res:  # BC: the kept snapshot's step
            for i, run in enumerate(entry["runs"]):
                run["best_step"] = int(res["best_step"][i])
        if "eval_curve" in res:
            entry["eval_curve"] = res["eval_curve"].tolist()
            entry["eval_curve_deterministic"] = res["eval_curve_deterministic"].tolist()
            entry["eval_iteration"] = res["eval_iteration"]
            entry["iterations_done"] = res["eval_iteration"][-1]
            if res["stopped_at"] is not None:
                entry["plateau"] = dict(
                    window=plateau[0], tol=plateau[1], stopped_at=res["stopped_at"]
                )
            # [R, iterations]; None where no episode ended
            entry["train_return_curve"] = json_rows(res["train_return"])
            for metric, curve in res["cost_curves"].items():  # mmd2, disc_accuracy, …
                entry[f"{metric}_curve"] = json_rows(curve)
            if res["policy_std"] is not None:  # a Gaussian policy's σ at each evaluation
                entry["policy_std_curve"] = json_rows(res["policy_std"])
        result["algorithms"][name] = entry
        result["wall_s"] = time.perf_counter() - t_all
        out_path.write_text(json.dumps(result))  # after every algorithm: an interruption loses one
        state = "" if entry["complete"] else f"  [partial: {entry['iterations_done']} iterations]"
        for label, key in (("mode", "table_deterministic"), ("sampled", "table")):
            row = "  ".join(
                f"{n}: {entry[key][str(n)]['mean']:.2f}±{entry[key][str(n)]['std']:.2f}"
                for n in sizes
            )
            print(
                f"{args.task} {name:<9} normalised ({label:<7})  {row}   "
                f"({res['compile_s']:.0f} s compile, {res['run_s']:.0f} s run){state}"
            )
    print(f"wrote {out_path}")


if __name__ == "__main__":
    main()

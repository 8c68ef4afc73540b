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

from gmmil_jax import checkpoints, data, experts
from gmmil_jax.bc import make_bc
from gmmil_jax.config import preset, to_dict
from gmmil_jax.loop import Deadline, LoopResult, Progress, run_chunks
from gmmil_jax.runs import CODE_PATHS, environment_info
from gmmil_jax.trainer import Trainer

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


def plateaued(norm_curve: np.ndarray, window: int, tol: float) -> bool:
    """Whether every run's normalised eval return ``[R, evaluations]`` varied by less
    than ``tol`` (max − min) over its last ``window`` evaluations."""
    if window <= 0 or norm_curve.shape[1] < window:
        return False
    last = norm_curve[:, -window:]
    return bool(np.all(last.max(axis=1) - last.min(axis=1) < tol))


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


class SweepBook:
    """The sweep's hook and its books: per-chunk curves, the log line, the checkpoint and
    ``curves.json`` in ``checkpoint_dir`` (resumed from there), the plateau stop.

    ``curves``: ``train_return`` and ``mmd2`` ``[R, K]`` a chunk, ``eval_return`` and
    ``eval_return_deterministic`` ``[R]`` an evaluation, ``eval_iteration`` its iteration.
    """

    def __init__(self, algo, iterations, log, norm, checkpoint_dir=None, plateau=None):
        self.algo, self.iterations, self.log = algo, iterations, log
        self.norm, self.plateau = norm, plateau
        self.dir = Path(checkpoint_dir) if checkpoint_dir else None
        names = (
            "train_return",
            "mmd2",
            "eval_return",
            "eval_return_deterministic",
            "eval_iteration",
        )
        self.curves: dict[str, list] = {name: [] for name in names}
        self.run_s_before = 0.0
        self.stopped_at = None

    def resume(self, trainer, state, num_runs):
        """``(start iteration, state)``: the checkpoint and curves saved in ``checkpoint_dir``,
        or ``(0, state)`` where there are none."""
        if not self.dir or checkpoints.latest_step(self.dir / "state") is None:
            return 0, state
        start, state = checkpoints.restore(self.dir / "state", state)
        state = trainer.place(state)
        saved = json.loads((self.dir / "curves.json").read_text())
        curves = {
            k: [np.asarray(c) for c in v] if k != "eval_iteration" else v
            for k, v in saved["curves"].items()
        }
        # curves saved before the mode was evaluated: NaN for those chunks
        curves.setdefault("eval_return_deterministic", [])
        missing = len(curves["eval_return"]) - len(curves["eval_return_deterministic"])
        nan = np.full(num_runs, np.nan)
        curves["eval_return_deterministic"] = [nan] * missing + curves["eval_return_deterministic"]
        self.curves, self.run_s_before = curves, saved["run_s"]
        self.log(f"  {self.algo:<9} resumed at iteration {start} from {self.dir}")
        return start, state

    def __call__(self, p: Progress) -> bool:
        """Curves, the log line, the checkpoint and curves.json; True once plateaued."""
        curves = self.curves
        curves["train_return"].append(p.metrics["train_return"])
        if "mmd2" in p.metrics:
            curves["mmd2"].append(p.metrics["mmd2"])
        curves["eval_return"].append(p.eval_returns.mean(axis=1))
        curves["eval_return_deterministic"].append(p.eval_returns_deterministic.mean(axis=1))
        curves["eval_iteration"].append(p.iteration)
        elapsed = self.run_s_before + p.wall_s
        self.log(
            f"  {self.algo:<9} iter {p.iteration:>4}/{self.iterations}  "
            f"eval {p.eval_returns_deterministic.mean():8.1f} mode, "
            f"{p.eval_returns.mean():8.1f} sampled  ({elapsed:6.1f} s)"
        )
        if self.dir:
            self.save(p, elapsed)
        if self.plateau and plateaued(
            self.norm(np.stack(curves["eval_return"], axis=1)), *self.plateau
        ):
            self.stopped_at = p.iteration
            self.log(f"  {self.algo:<9} plateaued: stopped at iteration {self.stopped_at}")
            return True
        return False

    def save(self, p: Progress, elapsed: float) -> None:
        """The state after this chunk and the curves so far (``curves.json``)."""
        checkpoints.save(self.dir / "state", p.iteration, p.state, keep=1)
        curves = {
            k: [np.asarray(x).tolist() for x in v] if k != "eval_iteration" else v
            for k, v in self.curves.items()
        }
        (self.dir / "curves.json").write_text(json.dumps(dict(run_s=elapsed, curves=curves)))

    def result(self, trainer, loop: LoopResult, eval_keys, init_s: float) -> dict:
        """What ``sweep_trpo`` returns: the curves, the final returns (a run resumed after
        its last chunk: that chunk's evaluation again) and the times."""
        curves = self.curves
        if not curves["eval_return"]:
            raise SystemExit("nothing to evaluate: --iterations is below one chunk")
        ret, ret_det = loop.eval_returns, loop.eval_returns_deterministic
        if ret is None:  # resumed after the last chunk: the same evaluation as that chunk's
            last = len(curves["eval_return"]) - 1
            ret, ret_det = trainer.evaluate_modes(loop.state, fold_keys(eval_keys, last))
        return dict(
            final_returns=np.asarray(ret),
            final_returns_deterministic=np.asarray(ret_det),
            train_return=np.concatenate(curves["train_return"], axis=1),
            mmd2=np.concatenate(curves["mmd2"], axis=1) if curves["mmd2"] else None,
            eval_curve=np.stack(curves["eval_return"], axis=1),
            eval_curve_deterministic=np.stack(curves["eval_return_deterministic"], axis=1),
            eval_iteration=curves["eval_iteration"],
            compile_s=init_s + loop.compile_s,
            run_s=self.run_s_before + loop.wall_s,
            complete=loop.stopped != "deadline",
            stopped_at=self.stopped_at,
        )


def fold_keys(keys, data: int):
    """``fold_in(key, data)`` of every key of ``keys [R, 2]``."""
    return jax.vmap(lambda k: jax.random.fold_in(k, data))(keys)


def wall_budget(algo: str, max_minutes: float | None) -> list[Deadline]:
    """``--max-minutes``: the wall time of this call's chunks, evaluations included."""
    if max_minutes is None:
        return []
    message = f"  {algo:<9} stopped at iteration {{iteration}} (--max-minutes); rerun to continue"
    return [Deadline(60 * max_minutes, "loop", message=message)]


def sweep_trpo(
    config, expert, runs, log, norm, checkpoint_dir=None, max_minutes=None, plateau=None
):
    """Train all ``runs`` of one algorithm as one vmapped program; chunk by chunk, with
    evaluation after each. ``norm`` maps returns to normalised scores (for ``plateau``).
    Returns the curves and final returns, ``complete`` False when stopped by
    ``max_minutes`` (state and curves then wait in ``checkpoint_dir``). No NaN check: a
    run that diverges must not end the others (its NaN returns show in the results)."""
    trainer = Trainer(config)
    keys = run_keys(runs)
    t0 = time.perf_counter()
    state = trainer.init(keys, expert)
    init_s = time.perf_counter() - t0
    book = SweepBook(config.algo, config.iterations, log, norm, checkpoint_dir, plateau)
    start, state = book.resume(trainer, state, len(runs))
    eval_keys = fold_keys(keys, 99)
    loop = run_chunks(
        trainer,
        state,
        eval_keys=lambda c, it: fold_keys(eval_keys, c),
        first_chunk=start // trainer.chunk_size,
        deadlines=wall_budget(config.algo, max_minutes),
        hooks=[book],
        log=log,
        check_finite=False,
    )
    return book.result(trainer, loop, eval_keys, init_s)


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
    returns, returns_det = (
        np.asarray(r)
        for r in jax.jit(jax.vmap(evaluate_one))(
            result, jax.vmap(lambda k: jax.random.fold_in(k, 99))(keys)
        )
    )
    run_s = time.perf_counter() - t1
    log(
        f"  bc        {config.bc.steps} steps  eval {returns_det.mean():8.1f} mode, "
        f"{returns.mean():8.1f} sampled  ({run_s:6.1f} s)"
    )
    return dict(
        final_returns=returns,
        final_returns_deterministic=returns_det,
        compile_s=compile_s,
        run_s=run_s,
        val_losses=np.asarray(result.val_losses),
        val_accuracies=np.asarray(result.val_accuracies),
        best_step=np.asarray(result.best_step),
    )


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
            f"{args.task} {name}: {len(runs)} runs vmapped, expert sets padded to {expert.obs.shape[1]} pairs"
        )
        if algo == "bc":
            res = sweep_bc(config, expert, runs, print)
        else:
            ckpt = (
                Path(args.checkpoint_dir) / f"{args.task}-{name}" if args.checkpoint_dir else None
            )
            plateau = (int(args.plateau[0]), args.plateau[1]) if args.plateau else None
            res = sweep_trpo(config, expert, runs, print, norm, ckpt, budget, plateau)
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
            tr = res["train_return"]  # [R, iterations]; NaN where no episode ended
            entry["train_return_curve"] = [
                [None if not np.isfinite(v) else float(v) for v in r] for r in tr
            ]
            if res["mmd2"] is not None:
                entry["mmd2_curve"] = res["mmd2"].tolist()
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

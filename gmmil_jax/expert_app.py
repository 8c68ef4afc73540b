"""``python -m gmmil_jax.expert_app {train,demos,show,keep}`` (also ``python -m
gmmil_jax.experts …``): make and inspect experts. The app of the library
``gmmil_jax.experts``, kept outside it: training an expert runs the trainer's host loop
(``gmmil_jax.loop``), which the library of shipped experts must not import.

train  TRPO on the true reward, several seeds vmapped; the best seed (by evaluated
       return) is saved with its evaluation, the random policy's return and the config.
demos  stochastic rollouts of a saved expert, written as a demonstration dataset.
show   the shipped experts and their returns.
keep   after a continued stretch: the better-evaluated policy of two expert folders, and
       the newer one's training state either way; with --episodes both policies are
       scored again on the same fresh episodes and that decides.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import jax
import numpy as np

from gmmil_jax import checkpoints, data, envs
from gmmil_jax.config import preset, to_dict
from gmmil_jax.experts import (
    EXPERTS_DIR,
    ExpertError,
    demos_record,
    evaluate_act,
    expert_dir,
    expert_target,
    generate_demos,
    load_expert,
    load_expert_folder,
    random_policy_return,
    save_expert,
    shipped,
)
from gmmil_jax.networks import make_policy
from gmmil_jax.rollout import policy_act_fn
from gmmil_jax.loop import TrainingDivergedError, train
from gmmil_jax.loop.hooks import BEST_DIR, best_record
from gmmil_jax.runs import RunFolderError, environment_info, load_run_config
from gmmil_jax.trainer import WARM_START_FIELDS

# Expert training settings per task (the protocol's batch; more iterations where needed).
EXPERT_SETTINGS = {
    "cartpole": dict(iterations=100),
    "acrobot": dict(iterations=300),
    # MountainCar's −1 per step gives TRPO nothing to climb from a random start; an
    # energy potential (policy-invariant shaping) makes it dense. See costs.shaped_true_reward.
    "mountaincar": dict(iterations=300, shaping="mountaincar-energy"),
}
# MuJoCo experts: the protocol's 50,000-pair batch, running observation statistics (the
# state distribution moves far from the initial policy's), as many iterations as the
# wall budget (--max-minutes) allows; evaluated every 4 chunks, the best evaluation's
# networks kept (TRPO's return oscillates late in training; the shipped state is the
# better of the last and the best, re-evaluated on fresh episodes).
for _task in ("reacher", "halfcheetah", "hopper", "walker2d", "ant", "humanoid"):
    EXPERT_SETTINGS[_task] = dict(iterations=5000, obs_norm="running", eval_every=4, keep_best=True)


# `experts train` options that set the new run's TrainConfig (a --resume keeps its own):
# the top-level fields copied as they are, then those mapped (trpo.*, keep_best).
SIZE_SETTINGS = ("iterations", "num_envs", "rollout_length", "eval_episodes", "eval_every",
                 "chunk_size")  # fmt: skip
RUN_SETTINGS = (*SIZE_SETTINGS, "max_kl", "entropy_coef", "keep_best")


def _stop_by(args: argparse.Namespace) -> float | None:
    """``--deadline-minutes`` as a ``time.time()`` moment, counted from the command's start."""
    if args.deadline_minutes is None:
        return None
    if args.deadline_minutes <= 0:
        raise ValueError(f"--deadline-minutes must be positive, got {args.deadline_minutes}")
    return args.started + 60.0 * args.deadline_minutes


def cmd_train(args: argparse.Namespace) -> None:
    out = Path(args.out) if args.out else expert_dir(args.env)
    if (out / "expert.json").exists() and not args.force:
        raise ExpertError(f"{out} already holds an expert; pass --force to replace it")
    previous_s = 0.0
    if args.resume:
        ignored = [f"--{n.replace('_', '-')}" for n in RUN_SETTINGS if getattr(args, n) is not None]
        if ignored:  # the resumed run keeps its config.json: these would be dropped silently
            raise ExpertError(
                f"--resume continues {args.resume} with its own settings; {', '.join(ignored)} "
                "cannot change them (start a new stretch with --continue-from instead)"
            )
        run = Path(args.resume)
        previous = _continued_record(run)
        summary = run / "summary.json"
        if summary.is_file():  # training time of the earlier sessions of this run
            previous_s = float(json.loads(summary.read_text()).get("train_wall_s", 0.0))
        elif previous:  # killed before its first summary: at least the expert it continued
            previous_s = float(previous.get("wall_time_s", 0.0))
        t0 = time.perf_counter()
        result = train(None, resume=run, max_minutes=args.max_minutes, stop_by=_stop_by(args))
        config = load_run_config(run)
    else:
        overrides = dict(EXPERT_SETTINGS.get(args.env, {}))
        previous = _previous_expert(args)
        if previous:  # the continued run keeps the shapes it was trained with
            overrides.update(
                {k: previous["train_config"][k] for k in ("num_seeds", "policy_hidden", "obs_norm")}
            )
            args.num_seeds = overrides.pop("num_seeds")
            overrides["policy_hidden"] = tuple(overrides["policy_hidden"])
            previous_s = float(previous.get("wall_time_s", 0.0))
        for name in ("max_minutes", *SIZE_SETTINGS):
            if getattr(args, name) is not None:  # 0 too: validate() says what is wrong
                overrides[name] = getattr(args, name)
        trpo = {} if args.max_kl is None else dict(max_kl=args.max_kl)
        if args.entropy_coef is not None:  # in the surrogate: λ < 0 narrows the Gaussian
            trpo.update(entropy_coef=args.entropy_coef, entropy_bonus="surrogate")
        if trpo:
            overrides["trpo"] = trpo
        if args.keep_best is not None:
            overrides["keep_best"] = args.keep_best
        config = preset(
            args.env,
            algo="true-reward",
            num_seeds=args.num_seeds,
            seed=args.seed,
            run_dir=args.run_dir,
            name=f"expert-{args.env}-{time.strftime('%Y%m%d-%H%M%S')}",
            **overrides,
        )
        t0 = time.perf_counter()
        warm = None
        if previous:
            warm = _warm_start(Path(args.continue_from), Path(config.run_dir) / config.name, previous)
        result = train(config, warm_start=warm, stop_by=_stop_by(args))
    if config.env != args.env:
        raise ExpertError(f"run {args.resume} trains '{config.env}', not '{args.env}'")
    wall = previous_s + time.perf_counter() - t0
    summary_file = result.run_dir / "summary.json"
    summary = dict(json.loads(summary_file.read_text()), train_wall_s=wall)
    summary_file.write_text(json.dumps(summary, indent=2))
    per_seed = result.eval_returns.mean(axis=1)
    networks, shipped_state = _shipped_networks(result)
    chosen = jax.tree.map(lambda x: x[shipped_state["seed_index"]], networks)
    params, stats = chosen["policy_params"], chosen["obs_stats"]
    spec = envs.spec(args.env)
    policy = make_policy(spec.obs_dim, spec.action_dim, spec.discrete, config.policy_hidden)
    # A fresh evaluation (new seed) for the record, so selection does not bias it upward.
    returns = evaluate_act(args.env, policy_act_fn(policy, params, stats, False), 50, seed=10_000)
    info = dict(
        eval_return=dict(
            mean=float(returns.mean()), std=float(returns.std()), episodes=50, sampling="stochastic"
        ),
        random_return=random_policy_return(args.env, episodes=args.random_episodes),
        seed_eval_returns=[float(x) for x in per_seed],
        chosen_seed=config.seed + shipped_state["seed_index"],
        shipped_state=shipped_state,
        train_config=to_dict(config),
        iterations=result.summary["iterations"],
        env_steps_per_seed=result.summary["env_steps_per_seed"],
        curve=training_curve(result.run_dir / "metrics.jsonl"),
        run=str(result.run_dir),
        physics_profile=spec.physics_profile,
        wall_time_s=wall,
        compile_s=result.summary["compile_s"],
        environment=environment_info(),
    )
    if previous:
        info = _accumulated(previous, info)
    save_expert(out, args.env, config.policy_hidden, params, stats, info)
    # Every seed's networks and moments, so that a later session can continue training
    # (`--continue-from`) where a wall budget stopped this one.
    checkpoints.save(out / "train_state", 0, networks, keep=1)
    print(
        f"saved expert of {args.env} to {out}: return {returns.mean():.1f} ± {returns.std():.1f} "
        f"(random {info['random_return']['mean']:.1f}), {wall:.0f} s, "
        f"{info['env_steps_per_seed']:,} env steps per seed"
    )


def _shipped_networks(result) -> tuple[dict, dict]:
    """The networks an expert ships (``WARM_START_FIELDS``, every seed ``[S, ...]``) and
    which state they are: the last, or with ``keep_best`` the run's best evaluation where
    its best seed's mean sampled return beats the last one's (``{"snapshot", "iteration",
    "seed_index", "eval_return"}``; that return is the selecting evaluation's, biased up
    by the selection: the record's ``eval_return`` comes from fresh episodes)."""
    per_seed = result.eval_returns.mean(axis=1)
    networks = {k: jax.device_get(getattr(result.state, k)) for k in WARM_START_FIELDS}
    seed = int(np.argmax(per_seed))
    shipped = dict(
        snapshot="last",
        iteration=int(result.summary["iterations"]),
        seed_index=seed,
        eval_return=float(per_seed[seed]),
    )
    best = best_record(result.run_dir)
    if best is not None and best["eval_return"] > shipped["eval_return"]:
        _, networks = checkpoints.restore(result.run_dir / BEST_DIR, networks)
        shipped = dict(
            snapshot="best evaluation",
            iteration=int(best["iteration"]),
            seed_index=int(best["seed"]),
            eval_return=float(best["eval_return"]),
        )
    return networks, shipped


def _continuable_record(folder: Path, label: str = "") -> dict:
    """``folder/expert.json`` of an expert folder that can be continued (its
    ``train_state/`` beside it); ``ExpertError`` naming ``label`` + ``folder`` otherwise."""
    if not (folder / "train_state").is_dir() or not (folder / "expert.json").is_file():
        raise ExpertError(
            f"{label}{folder}: no expert.json and train_state/ there "
            "(experts saved by this version keep both)"
        )
    return json.loads((folder / "expert.json").read_text())


def _previous_expert(args: argparse.Namespace) -> dict | None:
    """The record of the expert ``--continue-from`` names (None without it)."""
    if not args.continue_from:
        return None
    folder = Path(args.continue_from)
    record = _continuable_record(folder, "--continue-from ")
    if record.get("task") != args.env:
        raise ExpertError(
            f"--continue-from {folder} is an expert of '{record.get('task')}', not '{args.env}'"
        )
    return record


CONTINUED_FILE = "continued_from.json"
"""In the run folder of a ``--continue-from`` run: the record of the expert it continued,
so that ``--resume`` of that run still adds the earlier sessions (``_accumulated``)."""


def _warm_start(folder: Path, run: Path, previous: dict):
    """``state -> state`` taking the networks and moments saved in ``folder/train_state``;
    it also writes ``previous`` into the new run's folder ``run`` (created by then)."""

    def warm(state):
        target = {k: getattr(state, k) for k in WARM_START_FIELDS}
        try:
            _, saved = checkpoints.restore(folder / "train_state", target)
        except checkpoints.CheckpointError as err:
            raise ExpertError(f"--continue-from {folder}: {err}") from None
        (run / CONTINUED_FILE).write_text(json.dumps(previous, indent=1))
        return state.replace(**saved)

    return warm


def _continued_record(run: Path) -> dict | None:
    """The expert record a ``--continue-from`` run started from (None for a fresh run)."""
    path = run / CONTINUED_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def _accumulated(previous: dict, info: dict) -> dict:
    """``info`` of a continued run with the earlier sessions' iterations, env steps,
    wall time and curve before its own."""
    offset = int(previous.get("iterations", 0))
    curve = {k: list(previous.get("curve", {}).get(k, [])) for k in info["curve"]}
    for k, values in info["curve"].items():
        curve[k] += [v + offset for v in values] if k == "iteration" else values
    sessions = previous.get("sessions") or [
        {k: previous.get(k) for k in ("run", "iterations", "wall_time_s", "environment")}
    ]
    own = {k: info.get(k) for k in ("run", "iterations", "environment")}
    own["wall_time_s"] = info["wall_time_s"] - float(previous.get("wall_time_s", 0.0))
    sessions.append(own)
    shipped = info.get("shipped_state")
    if shipped:  # on the whole record's iteration scale, like the curve
        info = dict(info, shipped_state=dict(shipped, iteration=offset + shipped["iteration"]))
    return dict(
        info,
        iterations=offset + info["iterations"],
        env_steps_per_seed=int(previous.get("env_steps_per_seed", 0)) + info["env_steps_per_seed"],
        curve=curve,
        sessions=sessions,
    )


def training_curve(metrics_file: Path) -> dict[str, list]:
    """Iteration, mean train return and per-seed eval return of every evaluated chunk."""
    curve: dict[str, list] = dict(iteration=[], train_return=[], eval_return=[])
    for line in metrics_file.read_text().splitlines():
        row = json.loads(line)
        if "eval_return" in row:
            curve["iteration"].append(row["iteration"])
            curve["train_return"].append(row.get("train_return"))
            curve["eval_return"].append(row["eval_return"])
    return curve


def cmd_demos(args: argparse.Namespace) -> None:
    root = Path(args.root) if args.root else None
    expert = load_expert(args.env, root)
    out = Path(args.out) if args.out else expert_dir(args.env, root) / "demos.npz"
    if out.exists() and not args.force:
        raise ExpertError(f"{out} exists; pass --force to replace it")
    demos = generate_demos(expert, args.num_trajs, args.seed)
    data.save(out, demos)
    if not args.out:  # the expert's own set: record how to regenerate it
        record_file = expert_dir(args.env, root) / "expert.json"
        record = json.loads(record_file.read_text())
        record["demos"] = demos_record(demos)
        record_file.write_text(json.dumps(record, indent=2) + "\n")
    print(
        f"wrote {demos.num_trajectories} trajectories of {args.env} to {out}: "
        f"return {demos.returns.mean():.1f} ± {demos.returns.std():.1f}, "
        f"{int(demos.lengths.sum())} state-action pairs"
    )


TRAINING_KEYS = (
    "iterations",
    "env_steps_per_seed",
    "curve",
    "sessions",
    "run",
    "wall_time_s",
    "compile_s",
    "train_config",
    "environment",
)
"""What an expert record says of the training behind its ``train_state/`` (the rest, of
the policy it ships: ``eval_return``, ``shipped_state``, ``demos``, …)."""


def kept_record(old: dict, new: dict) -> dict:
    """The record of ``old``'s policy with ``new``'s training state, where ``new`` (a
    stretch continued from ``old``) evaluated worse on fresh episodes: the policy fields
    stay ``old``'s, ``TRAINING_KEYS`` are ``new``'s (its totals include ``old``'s), and
    ``unshipped`` keeps what the newer state measured, so that the stretch is neither
    lost for the next ``--continue-from`` nor hidden."""
    record = dict(old, **{k: new[k] for k in TRAINING_KEYS if k in new})
    record["unshipped"] = {k: new.get(k) for k in ("eval_return", "shipped_state")}
    return record


def rescored(old: Path, new: Path, episodes: int, seed: int) -> dict:
    """Both experts' sampled policies on the true reward over the same ``episodes``
    episodes (``evaluate_act`` with one ``seed``: the same initial states and the same
    noise keys, so the per-episode difference ``d = r_new − r_old`` is paired):

        {"episodes", "seed", "old": {folder, mean, std}, "new": {…},
         "difference": {mean: d̄, se: std(d) / √episodes}}

    Two records' own evaluations are not comparable this way (their seeds and episode
    counts may differ): this is what ``keep --episodes`` decides by."""
    if episodes <= 0:
        raise ExpertError(f"--episodes must be positive, got {episodes}")
    returns = {}
    for folder in (old, new):
        expert = load_expert_folder(folder)
        returns[folder] = evaluate_act(expert.task, expert.act_fn(False), episodes, seed)
    d = returns[new] - returns[old]

    def summary(folder: Path) -> dict:
        r = returns[folder]
        return dict(folder=str(folder), mean=float(r.mean()), std=float(r.std()))

    return dict(
        episodes=episodes,
        seed=seed,
        sampling="stochastic",
        old=summary(old),
        new=summary(new),
        difference=dict(mean=float(d.mean()), se=float(d.std() / np.sqrt(episodes))),
    )


def cmd_keep(args: argparse.Namespace) -> None:
    old, new = Path(args.old), Path(args.new)
    # renames first, removals last: a crash in between leaves both states on disk, under these
    aside, state_aside = old.with_name(old.name + ".replaced"), old / "train_state.replaced"
    for left in (aside, state_aside):
        if left.exists():
            raise ExpertError(
                f"{left} is left from an interrupted keep: see which state {old} and {new} "
                f"hold (their expert.json), put the expert you want at {old}, remove {left} "
                "and run keep again"
            )
    records = {folder: _continuable_record(folder) for folder in (old, new)}
    if records[old].get("task") != records[new].get("task"):
        raise ExpertError(f"{old} and {new} are experts of different tasks")
    if records[new].get("iterations", 0) < records[old].get("iterations", 0):
        raise ExpertError(f"{new} has trained fewer iterations than {old}: not its continuation")
    comparison = None
    if args.episodes is None:  # each record's own evaluation
        ret = {f: records[f]["eval_return"]["mean"] for f in (old, new)}
    else:
        comparison = rescored(old, new, args.episodes, args.seed)
        ret = {old: comparison["old"]["mean"], new: comparison["new"]["mean"]}
        diff = comparison["difference"]
        print(
            f"on the same {args.episodes} episodes (seed {args.seed}): new {ret[new]:.1f} ± "
            f"{comparison['new']['std']:.1f}, old {ret[old]:.1f} ± {comparison['old']['std']:.1f}; "
            f"new − old {diff['mean']:.1f} ± {diff['se']:.1f} (SE, paired)"
        )
    if ret[new] >= ret[old]:
        if comparison is not None:
            (new / "expert.json").write_text(
                json.dumps(dict(records[new], kept_by=comparison), indent=2) + "\n"
            )
        old.rename(aside)
        new.rename(old)
        shutil.rmtree(aside)
        print(f"kept new expert: {ret[new]:.1f} >= {ret[old]:.1f}")
        return
    (old / "train_state").rename(state_aside)
    (new / "train_state").rename(old / "train_state")
    record = kept_record(records[old], records[new])
    if comparison is not None:
        record["kept_by"] = comparison
    (old / "expert.json").write_text(json.dumps(record, indent=2) + "\n")
    shutil.rmtree(state_aside)
    shutil.rmtree(new)
    print(
        f"new {ret[new]:.1f} < old {ret[old]:.1f}: old policy kept, with the new training "
        f"state ({record['iterations']} iterations)"
    )


def cmd_show(args: argparse.Namespace) -> None:
    if args.json:
        write_summary(Path(args.json))
    print(
        f"{'task':<12} {'expert return':>18} {'random return':>16} {'target':>8} {'demos':>6}  folder"
    )
    for task in shipped():
        e = load_expert(task)
        r, z = e.info["eval_return"], e.info["random_return"]
        demos = expert_dir(task) / "demos.npz"
        n = data.load(demos).num_trajectories if demos.is_file() else 0
        if not n and "demos" in e.info:  # regenerated on first use
            n = f"{e.info['demos']['num_trajectories']}*"
        target = expert_target(task)
        mark = "" if target is None or r["mean"] >= target else " (short)"
        target = "–" if target is None else f"{target:.1f}"
        print(
            f"{task:<12} {r['mean']:>9.1f} ± {r['std']:<6.1f} {z['mean']:>8.1f} ± {z['std']:<5.1f} "
            f"{target:>8} {n:>6}  {expert_dir(task)}{mark}"
        )


SUMMARY_KEYS = (
    "eval_return",
    "random_return",
    "demos",
    "iterations",
    "env_steps_per_seed",
    "wall_time_s",
    "physics_profile",
    "environment",
    "curve",
)


def write_summary(path: Path) -> None:
    """Every shipped expert's returns, demonstrations, training curve, wall time and
    device in one JSON file (``results/experts.json``), the table README cites."""
    rows = {}
    for task in shipped():
        info = load_expert(task).info
        rows[task] = {k: info[k] for k in SUMMARY_KEYS if k in info}
        rows[task]["train_config"] = {
            k: info.get("train_config", {}).get(k)
            for k in ("num_seeds", "num_envs", "rollout_length", "obs_norm", "max_minutes")
        }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rows, indent=1) + "\n")
    print(f"wrote {path}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m gmmil_jax.experts",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("train", help="train and save an expert on the true reward")
    p.add_argument("--env", required=True, help="task name")
    p.add_argument(
        "--num-seeds", type=int, default=3, help="seeds trained side by side; the best is kept"
    )
    p.add_argument("--seed", type=int, default=0, help="first seed")
    p.add_argument(
        "--iterations", type=int, default=None, help="override the task's expert iterations"
    )
    p.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="wall budget for training (compile excluded)",
    )
    p.add_argument(
        "--deadline-minutes",
        type=float,
        default=None,
        help="end training (at a chunk boundary) this many minutes after the command started, "
        "compilation included; evaluation and saving follow",
    )
    p.add_argument("--num-envs", type=int, default=None, help="override environments per seed")
    p.add_argument("--rollout-length", type=int, default=None, help="override steps per iteration")
    p.add_argument("--eval-episodes", type=int, default=None, help="override evaluation episodes")
    p.add_argument(
        "--eval-every", type=int, default=None, help="override chunks between evaluations"
    )
    p.add_argument(
        "--max-kl", type=float, default=None, help="override TRPO's KL step bound (trpo.max_kl)"
    )
    p.add_argument(
        "--entropy-coef",
        type=float,
        default=None,
        help="add λ·H(π) to TRPO's surrogate (trpo.entropy_coef, entropy_bonus 'surrogate'); "
        "λ < 0 penalises the entropy, narrowing the policy's σ faster than the KL bound alone",
    )
    p.add_argument(
        "--keep-best",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="ship the best evaluation's networks where they beat the last "
        "(default: on for the MuJoCo tasks)",
    )
    p.add_argument(
        "--chunk-size",
        type=int,
        default=None,
        help="iterations per compiled chunk (default 25): the deadline is checked between chunks",
    )
    p.add_argument(
        "--random-episodes", type=int, default=1000, help="episodes of the random policy measured"
    )
    p.add_argument("--run-dir", default="runs", help="where the training run folder goes")
    p.add_argument("--resume", default=None, help="continue this expert run folder, then save")
    p.add_argument(
        "--continue-from",
        default=None,
        help="start from the networks of this saved expert folder (fresh environments); "
        "its iterations, steps, wall time and curve are carried into the new record",
    )
    p.add_argument("--out", default=None, help=f"expert folder (default {EXPERTS_DIR}/<task>)")
    p.add_argument("--force", action="store_true", help="replace an existing expert")
    p.set_defaults(func=cmd_train)
    p = sub.add_parser("demos", help="write demonstrations of a saved expert")
    p.add_argument("--env", required=True, help="task name")
    p.add_argument("--num-trajs", type=int, default=25, help="trajectories to record")
    p.add_argument("--seed", type=int, default=0, help="rollout seed")
    p.add_argument(
        "--root", default=None, help="folder holding <task>/expert.json (default: shipped)"
    )
    p.add_argument("--out", default=None, help="output .npz (default: beside the expert)")
    p.add_argument("--force", action="store_true", help="replace an existing file")
    p.set_defaults(func=cmd_demos)
    p = sub.add_parser(
        "keep", help="keep the better policy of two expert folders and the newer training state"
    )
    p.add_argument("old", help="expert folder a stretch continued from (replaced or updated)")
    p.add_argument("new", help="the continued stretch's expert folder (removed)")
    p.add_argument(
        "--episodes", type=int, default=None,
        help="score both policies on these many fresh episodes from one --seed and keep the "
        "better by that (default: compare the two records' own evaluations)",
    )
    p.add_argument(
        "--seed", type=int, default=20_000,
        help="evaluation seed of --episodes (default 20000: not the records' 10000)",
    )
    p.set_defaults(func=cmd_keep)
    p = sub.add_parser("show", help="list the shipped experts")
    p.add_argument("--json", default=None, help="also write their records to this file")
    p.set_defaults(func=cmd_show)
    args = parser.parse_args(argv)
    args.started = time.time()  # --deadline-minutes counts from here
    try:
        if getattr(args, "env", None):
            envs.spec(args.env)
        if getattr(args, "num_trajs", 1) <= 0:
            raise ValueError(f"--num-trajs must be positive, got {args.num_trajs}")
        args.func(args)
    except (
        ValueError,
        ExpertError,
        RunFolderError,
        TrainingDivergedError,
        checkpoints.CheckpointError,
        data.DatasetError,
    ) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

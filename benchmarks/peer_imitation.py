"""The peer, side by side: HumanCompatibleAI ``imitation``'s GAIL, timed to a target return.

Wall-clock training time until the learned policy reaches a target true return, with the
setup (environments, networks, GAIL) and the evaluations timed apart, for ``imitation``'s
GAIL (PyTorch, a stable-baselines3 PPO generator, gymnasium environments) trained on OUR
shipped expert's demonstrations. Our side of the comparison is ``time_to_score.py``.

``imitation`` 1.0.1 (the newest release) pins gymnasium 0.29 and stable-baselines3 2.2,
which the project's environment (gymnasium 1.4, jax) cannot hold, so the peer runs in a
virtual environment of its own and the work is split in two steps that share one
``.npz`` file (no pickles):

1. ``export`` (the project's venv, imports ``gmmil_jax``): the first ``--num-trajs``
   trajectories of the shipped expert's demonstrations, concatenated, with the episode
   boundaries, how each ended and the expert's and the random policy's returns (for the
   normalised target);
2. ``train`` (the peer's venv, imports ``imitation``; ``gmmil_jax`` is never imported):
   GAIL on those demonstrations, evaluated after every ``--eval-every`` env steps.

Commands (repo root; the CPU figures in benchmarks/NOTES.md item 18 came from these)::

    # once: the peer's venv (torch first: the CPU build on disk, so that pip pulls no
    # CUDA torch of several GB as a dependency of imitation)
    python3.11 -m venv .peer-venv
    .peer-venv/bin/pip install torch==2.13.0
    .peer-venv/bin/pip install imitation==1.0.1 gymnasium[mujoco]==0.29.1 mujoco==3.17.0

    # 1. our demonstrations (4 trajectories, as time_to_score.py uses)
    JAX_PLATFORMS=cpu .venv/bin/python benchmarks/peer_imitation.py export --env cartpole
    # 2. the peer: 3 seeds, 2 torch threads
    .peer-venv/bin/python benchmarks/peer_imitation.py train --env cartpole \\
        --seeds 0 1 2 --threads 2 --device cpu --out benchmarks/results

On the accelerator, ``benchmarks/gpu_peer.sh`` runs both steps and our own
``time_to_score.py`` in one call (wheels from ``benchmarks/peer_wheels.sh``).

What the peer runs (``PEER_PRESETS``): ``imitation``'s documented GAIL example for
CartPole (PPO with 8 environments of 2,048 steps, 16,384 env steps a round; discriminator
``BasicRewardNet`` with ``RunningNorm`` inputs) and the tuned configurations of
``imitation``'s own benchmark (``benchmarking/example_gail_seals_*_best_hp_eval.json``)
for hopper, halfcheetah, walker2d and ant (reacher and humanoid, which it did not tune,
take hopper's). Environments are gymnasium's ``CartPole-v1`` and ``*-v4`` (MuJoCo's C
engine), vectorised with SB3's ``DummyVecEnv`` as ``imitation.util.util.make_vec_env``
builds them. As in ``time_to_score.py``, evaluation samples from the policy (stochastic)
on ``--eval-episodes`` fresh episodes of the true reward, in environments apart from the
training ones.

Conventions kept from ``time_to_score.py``/``common.py``: one JSON file under ``--out``
named ``peer-imitation-gail-<env>-<platform>-<device>.json`` (``cpu-cpu``, or
``gpu-<card>``), with the device, the versions and the commit (``GMMIL_COMMIT`` or git).
The file is rewritten after every evaluation, so a run cut short keeps its curve.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from peer_demos import (  # noqa: F401 (the file's names, as tests and callers know them)
    DEFAULT_DEMOS_DIR,
    GYM_IDS,
    GYM_KWARGS,
    SCHEMA,
    SCHEMA_VERSION,
    PeerDemoError,
    PeerDemos,
    export_demos,
    read_demos,
    write_demos,
)
from peer_gail import device_name, train_seed, warm_up_torch

DEFAULT_TARGET_RETURN = {"cartpole": 195.0}
"""Raw target returns; every other task defaults to ``DEFAULT_TARGET_SCORE``."""
DEFAULT_TARGET_SCORE = 0.9

_CARTPOLE = dict(
    source="imitation's documented GAIL example (docs, seals/CartPole-v0)",
    n_envs=8,
    ppo=dict(n_steps=2048, batch_size=64, ent_coef=0.0, learning_rate=4e-4, gamma=0.95, n_epochs=5),
    policy=dict(hidden=None, activation=None, normalize_features=False),
    gail=dict(demo_batch_size=1024, gen_replay_buffer_capacity=512, n_disc_updates_per_round=8),
    normalize_reward_output=False,
    eval_every=16_384,
    max_steps=500_000,
)


def _mujoco(source, rl_batch, ppo, hidden, activation, gail, eval_every=40_960):
    """A MuJoCo preset from imitation's benchmark JSON (``rl.batch_size`` = n_steps · 8)."""
    return dict(
        source=source,
        n_envs=8,
        ppo=dict(n_steps=rl_batch // 8, **ppo),
        policy=dict(hidden=hidden, activation=activation, normalize_features=True),
        gail=gail,
        normalize_reward_output=True,
        eval_every=eval_every,
        max_steps=5_000_000,
    )


_HOPPER = _mujoco(
    "imitation's benchmark, example_gail_seals_hopper_best_hp_eval.json",
    4096,
    dict(
        batch_size=512,
        clip_range=0.1,
        ent_coef=0.001255299425412744,
        gae_lambda=0.98,
        gamma=0.995,
        learning_rate=4.3984856156897565e-5,
        max_grad_norm=0.9,
        n_epochs=20,
        vf_coef=0.20315938606555833,
    ),
    [64, 64],
    "relu",
    dict(demo_batch_size=128, gen_replay_buffer_capacity=4096, n_disc_updates_per_round=8),
)

PEER_PRESETS: dict[str, dict[str, Any]] = {
    "cartpole": _CARTPOLE,
    "hopper": _HOPPER,
    "halfcheetah": _mujoco(
        "imitation's benchmark, example_gail_seals_half_cheetah_best_hp_eval.json",
        4096,
        dict(
            batch_size=64,
            clip_range=0.1,
            ent_coef=3.992371122209408e-6,
            gae_lambda=0.95,
            gamma=0.95,
            learning_rate=0.00026250519057717037,
            max_grad_norm=0.8,
            n_epochs=5,
            vf_coef=0.11483689492120866,
        ),
        [32, 32],  # imitation's FeedForward32Policy: 32 × 32, tanh
        "tanh",
        dict(demo_batch_size=8192, gen_replay_buffer_capacity=512, n_disc_updates_per_round=8),
    ),
    "walker2d": _mujoco(
        "imitation's benchmark, example_gail_seals_walker_best_hp_eval.json",
        16384,
        dict(
            batch_size=128,
            clip_range=0.4,
            ent_coef=0.0007566389899529574,
            gae_lambda=0.92,
            gamma=0.98,
            learning_rate=1.943992487657563e-5,
            max_grad_norm=0.6,
            n_epochs=20,
            vf_coef=0.6167177795726859,
        ),
        [64, 64],
        "relu",
        dict(demo_batch_size=512, gen_replay_buffer_capacity=16384, n_disc_updates_per_round=16),
        eval_every=49_152,
    ),
    "ant": _mujoco(
        "imitation's benchmark, example_gail_seals_ant_best_hp_eval.json",
        16384,
        dict(
            batch_size=16,
            clip_range=0.3,
            ent_coef=0.008871887607426377,
            gae_lambda=0.8,
            gamma=0.995,
            learning_rate=2.428297806883194e-5,
            max_grad_norm=0.9,
            n_epochs=10,
            vf_coef=0.4351450387648799,
        ),
        [32, 32],
        "tanh",
        dict(demo_batch_size=32, gen_replay_buffer_capacity=16384, n_disc_updates_per_round=8),
        eval_every=49_152,
    ),
    "reacher": dict(_HOPPER, source="hopper's (imitation's benchmark tuned no GAIL for reacher)"),
    "humanoid": dict(_HOPPER, source="hopper's (imitation's benchmark tuned no GAIL for humanoid)"),
}
"""What the peer runs per task. The MuJoCo ones come from imitation's benchmark on
seals' variants (fixed horizon); here gymnasium's v4 tasks end early, as ours do."""


# ----------------------------------------------------------------------------- results


def result_path(out: str | Path, stem: str, device: str) -> Path:
    """``<out>/<stem>-<device>.json``, named as ``common.result_path`` names ours (that
    module imports jax, which the peer's venv lacks)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return out / f"{stem}-{device.replace(':', '-').replace(' ', '_')}.json"


def git_commit() -> str | None:
    """GMMIL_COMMIT when set (the accelerator's copy has no .git), else git's HEAD."""
    if os.environ.get("GMMIL_COMMIT"):
        return os.environ["GMMIL_COMMIT"]
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
        )
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def resolve_target(
    task: str, demos: PeerDemos, target: float | None, target_score: float | None
) -> tuple[float, str]:
    """The raw target return and how it was chosen."""
    if target is not None:
        return float(target), "--target"
    if target_score is None and task in DEFAULT_TARGET_RETURN:
        return DEFAULT_TARGET_RETURN[task], "default raw return"
    score = DEFAULT_TARGET_SCORE if target_score is None else target_score
    lo, hi = demos.meta["random_return"], demos.meta["expert_return"]
    return lo + score * (hi - lo), f"{score} normalised (expert {hi:.1f}, random {lo:.1f})"


def rounds_of(eval_every: int, round_steps: int) -> int:
    """GAIL trains in whole rounds: the rounds per evaluation (at least one)."""
    return max(1, math.ceil(eval_every / round_steps))


def effective_config(task: str, demos: PeerDemos, args: argparse.Namespace) -> dict[str, Any]:
    """The preset with what this run changes: the eval increment in whole rounds and the
    demo batch capped at the number of demonstration transitions (imitation requires
    ``demo_batch_size`` ≤ transitions; 4 cartpole trajectories hold 800)."""
    cfg = json.loads(json.dumps(PEER_PRESETS[task]))
    round_steps = cfg["n_envs"] * cfg["ppo"]["n_steps"]
    eval_every = args.eval_every or cfg["eval_every"]
    cfg["rounds_per_eval"] = rounds_of(eval_every, round_steps)
    cfg["eval_every_effective"] = cfg["rounds_per_eval"] * round_steps
    gail = dict(cfg["gail"])
    transitions = int(demos.lengths.sum())
    if gail["demo_batch_size"] > transitions:
        gail["demo_batch_size"] = transitions
        cfg["demo_batch_size_capped_to_transitions"] = transitions
    cfg["gail_effective"] = gail
    return cfg


def train_main(args: argparse.Namespace) -> int:
    task = args.env
    demos_path = Path(args.demos or DEFAULT_DEMOS_DIR / f"{task}-n{args.num_trajs}.npz")
    try:
        demos = read_demos(demos_path, task)
    except PeerDemoError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    os.environ.setdefault("TQDM_DISABLE", "1")  # imitation's per-round progress bar
    # Before torch loads OpenMP: spinning worker threads made one cartpole round 20× slower
    # (358 s against 17.6 s, 2 threads) on the shared 2-core CPU; passive waiting favours
    # the peer. An OMP_WAIT_POLICY set by the caller is kept (and recorded).
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    t_import = time.perf_counter()
    import gymnasium  # noqa: F401
    import imitation.algorithms.adversarial.gail  # noqa: F401
    import stable_baselines3  # noqa: F401
    import torch

    if args.device == "cuda" and not torch.cuda.is_available():
        print("error: --device cuda but torch sees no CUDA device", file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    warm_up_torch(args.device)
    import_s = time.perf_counter() - t_import
    target, target_how = resolve_target(task, demos, args.target, args.target_score)
    cfg = effective_config(task, demos, args)
    device = device_name(args.device)
    path = result_path(args.out, f"peer-imitation-gail-{task}", device)
    record: dict[str, Any] = dict(
        peer="imitation GAIL (SB3 PPO generator)",
        environment=dict(
            device=device,
            torch_device=args.device,
            torch_threads=torch.get_num_threads(),
            omp_wait_policy=os.environ.get("OMP_WAIT_POLICY"),
            cpu=platform.processor() or platform.machine(),
            cpu_count=os.cpu_count(),
            python=sys.version.split()[0],
            versions={
                k: _version(k)
                for k in ("imitation", "stable-baselines3", "torch", "gymnasium", "numpy", "mujoco")
            },
            commit=git_commit(),
        ),
        task=task,
        gym_id=GYM_IDS[task],
        gym_kwargs=demos.meta.get("gym_kwargs") or {},
        max_episode_steps=args.max_episode_steps,
        target_return=target,
        target=target_how,
        demos=dict(
            file=str(demos_path),
            num_trajectories=demos.num_trajectories,
            transitions=int(demos.lengths.sum()),
            return_mean=float(demos.returns.mean()),
            expert_return=demos.meta["expert_return"],
            random_return=demos.meta["random_return"],
            actions_clipped=demos.meta.get("actions_clipped", 0),
        ),
        config=cfg,
        args=vars(args),
        import_s=import_s,
        seeds=[],
    )

    def write(partial=None):
        rec = dict(record, seeds=record["seeds"] + ([partial] if partial else []))
        reached = [s["time_to_target_s"] for s in rec["seeds"] if s["time_to_target_s"] is not None]
        rec["summary"] = dict(
            seeds=len(rec["seeds"]),
            reached=len(reached),
            time_to_target_s=dict(
                min=min(reached), max=max(reached), median=float(np.median(reached))
            )
            if reached
            else None,
            env_steps_to_target=[s["reached"]["env_steps"] for s in rec["seeds"] if s["reached"]],
            setup_s=[s["setup_s"] for s in rec["seeds"]],
        )
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(rec, indent=2) + "\n")
        tmp.replace(path)
        return rec

    print(
        f"{task} ({GYM_IDS[task]}): imitation {_version('imitation')} GAIL, {device} "
        f"({torch.get_num_threads()} torch threads), {demos.num_trajectories} expert "
        f"trajectories ({int(demos.lengths.sum())} transitions), target {target:.1f} "
        f"({target_how}), evaluated every {cfg['eval_every_effective']:,} env steps",
        flush=True,
    )
    for seed in args.seeds:
        r = train_seed(seed, demos, cfg, args, target, on_eval=write)
        record["seeds"].append(r)
        got = r["reached"]
        print(
            f"{task} seed {seed}: "
            + (
                f"reached {target:.1f} at {got['env_steps']:,} env steps after "
                f"{got['train_s']:.1f} s of training"
                if got
                else f"not reached in {r['env_steps']:,} env steps (best {r['best_return']:.1f})"
            )
            + f"; setup {r['setup_s']:.1f} s, evaluation {r['eval_s']:.1f} s apart",
            flush=True,
        )
    rec = write()
    s = rec["summary"]["time_to_target_s"]
    if s:
        print(
            f"time to {target:.1f}: {s['min']:.1f}–{s['max']:.1f} s of training "
            f"(median {s['median']:.1f}), {rec['summary']['reached']}/{len(args.seeds)} seeds"
        )
    print(f"wrote {path}")
    return 0


def export_main(args: argparse.Namespace) -> int:
    path = Path(args.demos or DEFAULT_DEMOS_DIR / f"{args.env}-n{args.num_trajs}.npz")
    try:
        d = export_demos(args.env, args.num_trajs, path)
    except PeerDemoError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(
        f"wrote {path}: {d.num_trajectories} {args.env} trajectories, {int(d.lengths.sum())} "
        f"transitions, mean return {d.returns.mean():.1f} (expert {d.meta['expert_return']:.1f}, "
        f"random {d.meta['random_return']:.1f})"
        + (
            f"; {d.meta['actions_clipped']} action entries clipped"
            if d.meta["actions_clipped"]
            else ""
        )
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="command", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--env", default="cartpole", choices=sorted(GYM_IDS))
    common.add_argument(
        "--num-trajs", type=int, default=4, help="expert trajectories (time_to_score.py's default)"
    )
    common.add_argument(
        "--demos",
        default=None,
        help=f"the .npz (default {DEFAULT_DEMOS_DIR}/<env>-n<num-trajs>.npz)",
    )
    sub.add_parser("export", parents=[common], help="our demonstrations → .npz (project venv)")
    t = sub.add_parser("train", parents=[common], help="imitation's GAIL on them (peer venv)")
    t.add_argument("--target", type=float, default=None, help="raw target return")
    t.add_argument(
        "--target-score",
        type=float,
        default=None,
        help=f"or a normalised one (default: cartpole 195 raw, others {DEFAULT_TARGET_SCORE})",
    )
    t.add_argument("--max-steps", type=int, default=None, help="env steps per seed (preset's)")
    t.add_argument(
        "--max-train-seconds", type=float, default=None, help="stop a seed after this training"
    )
    t.add_argument(
        "--eval-every", type=int, default=None, help="env steps, rounded up to whole GAIL rounds"
    )
    t.add_argument("--eval-episodes", type=int, default=50)
    t.add_argument("--max-episode-steps", type=int, default=None, help="gymnasium's by default")
    t.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    t.add_argument("--threads", type=int, default=2, help="torch threads")
    t.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    t.add_argument("--out", default="benchmarks/results")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "export":
        return export_main(args)
    if args.max_steps is None:
        args.max_steps = PEER_PRESETS[args.env]["max_steps"]
    return train_main(args)


if __name__ == "__main__":
    sys.exit(main())

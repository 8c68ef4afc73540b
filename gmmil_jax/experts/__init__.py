"""Shipped experts: trained TRPO policies, their evaluated returns and demonstrations.

Each task folder ``gmmil_jax/experts/<task>/`` holds

- ``policy/``: an orbax checkpoint of ``{"params", "obs_stats"}``,
- ``expert.json``: network shape, training config, wall time, env steps, the expert's
  evaluated return (stochastic policy, as GAIL sampled its demonstrations) and the
  uniformly random policy's return on the same task,
- ``demos.npz``: demonstrations rolled out stochastically from that policy
  (``gmmil_jax.data`` format).

``python -m gmmil_jax.experts train --env cartpole`` trains one (several seeds vmapped,
the best kept); ``python -m gmmil_jax.experts demos --env cartpole`` writes its
demonstrations; ``python -m gmmil_jax.experts show`` lists what is shipped.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from gmmil_jax import checkpoints, data, envs
from gmmil_jax.envs.engines import resolve_backend
from gmmil_jax.networks import ObsStats, PolicyNetwork, make_policy
from gmmil_jax.rollout import evaluate, policy_act_fn, random_act_fn, record_episodes

EXPERTS_DIR = Path(__file__).resolve().parent


class ExpertError(RuntimeError):
    """No expert for a task, or its files are broken."""


@dataclasses.dataclass(frozen=True)
class Expert:
    """A loaded expert policy with its record (``info`` is ``expert.json``)."""

    task: str
    policy: PolicyNetwork
    params: Any
    obs_stats: ObsStats
    info: dict[str, Any]

    def act_fn(self, deterministic: bool = False):
        return policy_act_fn(self.policy, self.params, self.obs_stats, deterministic)


# GAIL's released MuJoCo experts (the return of the policy its demonstrations were sampled
# from; ../shared/reference/published_results.md). A shipped expert's target is 0.9 of it
# (issue 16); reacher's is the absolute -4.5.
GAIL_EXPERT_RETURN = dict(
    hopper=3571.38, walker2d=6717.08, halfcheetah=4463.46, ant=4228.37, humanoid=9575.40
)
TARGET_FRACTION = 0.9
TARGET_RETURN = dict(reacher=-4.5)


def expert_target(task: str) -> float | None:
    """The return a shipped expert of ``task`` should reach, or None where none is set
    (the classic tasks): 0.9 × GAIL's released expert, reacher -4.5."""
    if task in TARGET_RETURN:
        return TARGET_RETURN[task]
    if task in GAIL_EXPERT_RETURN:
        return TARGET_FRACTION * GAIL_EXPERT_RETURN[task]
    return None


def expert_warning(config: Any, root: Path | None = None) -> str | None:
    """One line when an imitation run learns from a shipped expert short of its target.

    Such an expert still gives a valid run, but its demonstrations show a weaker behaviour
    than the paper's, and the normalised score divides by this expert's return, so the
    figure is not comparable to GAIL's published rows. None for ``--demos``, for true-reward
    training, for tasks without a target and for experts at it.
    """
    if config.algo == "true-reward" or config.demos:
        return None
    target = expert_target(config.env)
    info = _record(config.env, root) if target is not None else None
    if info is None:
        return None
    try:
        got, random = info["eval_return"]["mean"], info["random_return"]["mean"]
    except (KeyError, TypeError):  # malformed: load_expert says so itself
        return None
    if got >= target:
        return None
    gail = GAIL_EXPERT_RETURN.get(config.env)
    source = f"{TARGET_FRACTION} × GAIL's expert {gail:,.0f}" if gail else "GAIL's protocol"
    reached = (got - random) / (target - random) if target != random else float("nan")
    return (
        f"{config.env}: the shipped expert returns {got:,.1f} (random policy {random:,.1f}), "
        f"short of its target {target:,.1f} ({source}; {reached:.2f} of the way from random); "
        "the run imitates that weaker expert and its normalised score divides by its return, "
        "so it is not comparable to the published rows. The expert's training continues "
        "(README, 'Shipped experts'); --demos imitates a dataset of your own"
    )


def expert_dir(task: str, root: Path | None = None) -> Path:
    return (root or EXPERTS_DIR) / task


def _record(task: str, root: Path | None = None) -> dict[str, Any] | None:
    """``task``'s ``expert.json``, or None when there is none or it does not parse (the
    loaders that need it report that in their own words)."""
    path = expert_dir(task, root) / "expert.json"
    try:
        return json.loads(path.read_text()) if path.is_file() else None
    except (OSError, ValueError):
        return None


def save_expert(
    folder: Path, task: str, hidden: tuple[int, ...], params: Any, obs_stats: ObsStats, info: dict
) -> None:
    """Write ``policy/`` and ``expert.json`` into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    checkpoints.save(folder / "policy", 0, {"params": params, "obs_stats": obs_stats}, keep=1)
    record = dict(info, task=task, policy_hidden=list(hidden))
    (folder / "expert.json").write_text(json.dumps(record, indent=2) + "\n")


def load_expert(task: str, root: Path | None = None) -> Expert:
    """The expert of ``task`` (shipped, or under ``root``)."""
    folder = expert_dir(task, root)
    if not (folder / "expert.json").is_file():
        raise ExpertError(
            f"no expert for '{task}' in {folder}; train one with "
            f"`python -m gmmil_jax.experts train --env {task}`"
        )
    return load_expert_folder(folder, task)


def load_expert_folder(folder: Path, task: str | None = None) -> Expert:
    """The expert saved in ``folder`` (its ``expert.json`` and ``policy/``), whatever the
    folder's name: of ``task``, or of the task its record names (a candidate such as
    ``runs/humanoid.new`` before ``experts keep``)."""
    try:
        info = json.loads((Path(folder) / "expert.json").read_text())
    except (OSError, ValueError) as err:
        raise ExpertError(f"{folder}: no readable expert.json ({err})") from None
    task = task or info.get("task")
    if task not in envs.names():
        raise ExpertError(f"{folder}/expert.json names no known task (task: {task!r})")
    spec = envs.spec(task)
    policy = make_policy(spec.obs_dim, spec.action_dim, spec.discrete, tuple(info["policy_hidden"]))
    target = {
        "params": policy.init(jax.random.PRNGKey(0)),
        "obs_stats": ObsStats.identity(spec.obs_dim),
    }
    try:
        _, restored = checkpoints.restore(Path(folder) / "policy", target)
    except checkpoints.CheckpointError as err:
        raise ExpertError(f"expert of '{task}' in {folder} is unreadable: {err}") from None
    return Expert(task, policy, restored["params"], restored["obs_stats"], info)


def cache_dir() -> Path:
    """Where generated demonstrations are cached: ``$GMMIL_CACHE`` or ``~/.cache/gmmil_jax``."""
    return Path(os.environ.get("GMMIL_CACHE") or Path.home() / ".cache" / "gmmil_jax")


def demos_record(demos: data.Demonstrations) -> dict[str, Any]:
    """What ``expert.json`` keeps of a demonstration set, so that it can be regenerated
    (seed, count) and checked (returns, pairs) when the file itself is not shipped."""
    return dict(
        num_trajectories=demos.num_trajectories,
        seed=int(demos.metadata["seed"]),
        sampling=demos.metadata["sampling"],
        return_mean=float(demos.returns.mean()),
        return_std=float(demos.returns.std()),
        pairs=int(demos.lengths.sum()),
    )


def load_demos(
    task: str, num_trajectories: int | None = None, root: Path | None = None
) -> data.Demonstrations:
    """The demonstrations of ``task``'s expert (all, or the first ``num_trajectories``).

    Read from ``demos.npz`` beside the expert. Sets too large to ship (humanoid's 240
    trajectories are ~0.4 GB) are regenerated from the shipped policy with the seed and
    count that ``expert.json`` records ("demos"), once, then cached under ``cache_dir()``.
    """
    path = expert_dir(task, root) / "demos.npz"
    if not path.is_file():
        path = _generated_demos(task, root, path)
    demos = data.load(path, envs.spec(task))
    return demos if num_trajectories is None else demos.take(num_trajectories)


def _generated_demos(task: str, root: Path | None, shipped_path: Path) -> Path:
    """Path of the cached regeneration of ``task``'s recorded demonstrations (made if absent)."""
    record_file = expert_dir(task, root) / "expert.json"
    rec = json.loads(record_file.read_text()).get("demos") if record_file.is_file() else None
    if not rec:
        raise ExpertError(
            f"no demonstrations for '{task}' at {shipped_path}; write them with "
            f"`python -m gmmil_jax.experts demos --env {task}`"
        )
    # The record names the expert's set (returns, pairs): a retrained expert gets a new file.
    digest = hashlib.sha1(json.dumps(rec, sort_keys=True).encode()).hexdigest()[:10]
    name = f"{task}-n{rec['num_trajectories']}-seed{rec['seed']}-{digest}.npz"
    cached = cache_dir() / "demos" / name
    if cached.is_file():
        return cached
    print(
        f"generating {rec['num_trajectories']} {task} demonstrations from the shipped expert "
        f"(seed {rec['seed']}, as expert.json records) into {cached}; this runs once",
        flush=True,
    )
    demos = record_shipped_demos(load_expert(task, root), rec["num_trajectories"], rec["seed"])
    # Same seed and policy give the same draws; floating point may still differ between
    # devices and versions, so the check is statistical: the mean return must agree
    # within four standard errors of the recorded set.
    tol = 4 * rec["return_std"] / np.sqrt(rec["num_trajectories"]) + 1e-3 * abs(rec["return_mean"])
    got = float(demos.returns.mean())
    if abs(got - rec["return_mean"]) > tol:
        raise ExpertError(
            f"regenerated {task} demonstrations return {got:.1f}, the recorded set "
            f"{rec['return_mean']:.1f} (tolerance {tol:.1f}); the expert or the task changed"
        )
    data.save(cached, demos)
    return cached


def evaluate_act(task: str, act, episodes: int, seed: int) -> np.ndarray:
    """True-reward returns ``[episodes]`` of ``act`` on ``task`` (one compiled rollout)."""
    env = envs.make(task, num_envs=episodes)
    returns, _ = jax.jit(lambda k: evaluate(env, act, k))(jax.random.PRNGKey(seed))
    return np.asarray(returns)


def random_policy_return(task: str, episodes: int = 1000, seed: int = 0) -> dict[str, float]:
    """Mean and std of the uniformly random policy's return (normalisation's 0)."""
    env = envs.make(task, num_envs=1)
    returns = evaluate_act(task, random_act_fn(env), episodes, seed)
    return dict(mean=float(returns.mean()), std=float(returns.std()), episodes=episodes, seed=seed)


def record_shipped_demos(expert: Expert, num_trajectories: int, seed: int) -> data.Demonstrations:
    """``generate_demos`` for a regeneration of the recorded set: a MuJoCo task on MuJoCo's C
    engine on every platform, the engine its expert was trained and its demonstrations were
    recorded with. On an accelerator the compiled rollout reaches the engine through host
    callbacks (``gmmil_jax.envs.engines``), every copy stepped on the host's cores: humanoid's
    240 in 41.8 s on an H100's host, where MJX's compiles and latency-bound steps took 190 s
    (an H200) or more (RESULTS.md, the eighth hold). Should the engine fail there, one line
    says so and MJX records them."""
    if expert.task not in envs.MUJOCO_TASKS or resolve_backend("auto") == "mujoco":
        return generate_demos(expert, num_trajectories, seed)
    try:
        return generate_demos(expert, num_trajectories, seed, backend="mujoco")
    except Exception as err:  # noqa: BLE001 - the MJX path below is the fallback
        print(
            f"MuJoCo's C engine could not record {expert.task}'s demonstrations on this host "
            f"({type(err).__name__}: {err}); recording them with MJX instead",
            flush=True,
        )
        return generate_demos(expert, num_trajectories, seed)


def generate_demos(
    expert: Expert, num_trajectories: int, seed: int, backend: str = "auto"
) -> data.Demonstrations:
    """Roll the expert out stochastically; one trajectory per environment copy (MuJoCo
    tasks: on physics ``backend``, ``envs.make``'s)."""
    env = envs.make(expert.task, num_envs=num_trajectories, backend=backend)
    out = jax.jit(lambda k: record_episodes(env, expert.act_fn(False), k))(jax.random.PRNGKey(seed))
    out = jax.tree.map(np.asarray, out)
    spec = env.spec
    meta = dict(
        schema_version=data.SCHEMA_VERSION,
        task=spec.name,
        task_version=spec.version,
        num_trajectories=num_trajectories,
        seed=seed,
        sampling="stochastic",
        expert_return=float(expert.info["eval_return"]["mean"]),
        demo_return_mean=float(out["returns"].mean()),
        physics_profile=spec.physics_profile,
        created=time.strftime("%Y-%m-%d %H:%M:%S"),
    )
    actions = out["actions"].astype(np.int32 if spec.discrete else np.float32)
    return data.Demonstrations(out["obs"], actions, out["lengths"], out["returns"], meta)


def expert_data_for(config: Any) -> data.ExpertData:
    """The learner's expert input for a ``TrainConfig``: ``num_trajs`` trajectories of
    ``config.demos`` (default: the shipped ones), every ``config.subsample``-th pair from
    a random offset drawn per seed, stacked ``[num_seeds, M, …]``."""
    spec = envs.spec(config.env)
    if config.demos:
        demos = data.load(config.demos, spec)
    else:
        demos = load_demos(config.env)
    demos = demos.take(config.num_trajs)
    seeds = [config.seed + i for i in range(config.num_seeds)]
    return data.expert_data(demos, config.subsample or 1, seeds)


def demos_physics(config: Any) -> str | None:
    """The physics profile the run's demonstrations were recorded under: the dataset's
    ``physics_profile`` metadata (``--demos``), else the shipped expert's record; data
    without one (converted from gymnasium, D4RL, ...) count as 'faithful'. None when
    there is nothing to read (no expert, unreadable file: loading them reports that)."""
    try:
        if config.demos:  # the metadata member alone (an .npz reads members lazily)
            with np.load(config.demos, allow_pickle=False) as f:
                meta = json.loads(str(f["metadata"]))
        else:
            meta = _record(config.env)
            if meta is None:
                return None
    except Exception:  # unreadable: data.load / load_demos say so in their own words
        return None
    return str(meta.get("physics_profile", "faithful"))


def physics_warning(config: Any) -> str | None:
    """One line when an imitation run's physics profile differs from its demonstrations'.

    Legitimate (e.g. 'fast' physics imitating experts trained under 'faithful' physics),
    but the learner then matches a state distribution produced by slightly different
    dynamics, and its normalised score divides by returns measured under the other one.
    """
    if config.algo == "true-reward":
        return None
    recorded = demos_physics(config)
    if recorded is None or recorded == config.physics:
        return None
    return (
        f"{config.env}: the demonstrations were recorded under '{recorded}' physics and this "
        f"run simulates '{config.physics}' (--physics); the dynamics differ a little "
        "(benchmarks/NOTES.md item 19), and scores are normalised by the expert's "
        f"'{recorded}' returns"
    )


def has_record(task: str, root: Path | None = None) -> bool:
    """Whether ``task`` has an expert record (for normalised scores)."""
    return (expert_dir(task, root) / "expert.json").is_file()


def normalized_score(task: str, mean_return: float, root: Path | None = None) -> float:
    """(return − random) / (expert − random), from the expert's record."""
    info = json.loads((expert_dir(task, root) / "expert.json").read_text())
    lo, hi = info["random_return"]["mean"], info["eval_return"]["mean"]
    return (mean_return - lo) / (hi - lo)


def shipped() -> list[str]:
    """Tasks with an expert in the package."""
    return sorted(p.parent.name for p in EXPERTS_DIR.glob("*/expert.json"))


__all__ = [
    "cache_dir",
    "demos_physics",
    "demos_record",
    "Expert",
    "ExpertError",
    "EXPERTS_DIR",
    "evaluate_act",
    "expert_data_for",
    "has_record",
    "expert_dir",
    "generate_demos",
    "load_demos",
    "load_expert",
    "normalized_score",
    "physics_warning",
    "random_policy_return",
    "record_shipped_demos",
    "save_expert",
    "shipped",
]

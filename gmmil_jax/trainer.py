"""The trainer: one compiled chunk of iterations, vmapped over seeds, and the host loop.

One iteration (``Trainer.iteration``, per run):

    rollout (T × B env steps) → cost.reward → GAE → trpo_step → fit_value → cost.update

``Trainer.chunk`` scans ``K`` iterations and is ``jit(vmap(·))`` over the leading seed
axis of the ``TrainState``; it is the only large compiled program. ``train`` (host)
loops over chunks: metrics to ``metrics.jsonl``, a progress line, an evaluation, and a
checkpoint after each chunk. Nothing syncs with the host inside a chunk.

With several processes (``gmmil_jax.distributed``) the run axis is split over the devices
of all of them; every process runs the same host loop (the gathers of metrics and
checkpoints are collective) and process 0 alone writes the run folder.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from gmmil_jax import checkpoints, costs, distributed, envs, experts
from gmmil_jax.config import TrainConfig, from_dict, to_dict, validate
from gmmil_jax.costs.features import weighted_stats
from gmmil_jax.data import ExpertData
from gmmil_jax.networks import ObsStats, RunningMoments, make_policy, make_value
from gmmil_jax.rollout import Transition, evaluate, policy_act_fn, rollout
from gmmil_jax.trpo import (
    ValueState,
    fit_value,
    gae,
    init_value_state,
    trpo_step,
    value_predict,
)

Params = Any


@flax.struct.dataclass
class TrainState:
    """Everything one run carries between iterations (all arrays; leading seed axis when vmapped)."""

    policy_params: Params
    value: ValueState
    cost_state: Any
    env_state: envs.State
    obs_stats: ObsStats
    obs_moments: RunningMoments
    """Running observation moments (``config.obs_norm == 'running'``; else unused)."""
    key: jax.Array
    iteration: jax.Array


# What a new run may take over from an earlier one (train(warm_start=…)): the learned
# networks and observation moments, not the environments, PRNG keys or iteration count.
WARM_START_FIELDS = ("policy_params", "value", "obs_stats", "obs_moments")


def _flatten_tb(x: jax.Array) -> jax.Array:
    """[T, B, ...] → [T·B, ...]."""
    return x.reshape((-1,) + x.shape[2:])


class Trainer:
    """Builds the pure per-run functions and their compiled, seed-vmapped versions.

    ``init(keys [S], expert [S, …] or None) -> TrainState`` and ``chunk(state) -> (state,
    metrics)`` are jitted; ``metrics`` leaves are ``[S, K]``. ``evaluate(state, keys
    [S])`` returns true-reward episode returns ``[S, E]``. ``num_traces`` counts how often
    the chunk was traced (a test checks it stays 1).
    """

    def __init__(self, config: TrainConfig, cost: costs.CostLearner | None = None, mesh=None):
        validate(config)
        self.config = config
        # One physics profile for the rollout and the evaluation (config.physics).
        self.env = envs.make(
            config.env,
            num_envs=config.num_envs,
            physics=config.physics,
            spread_starts=config.spread_starts,
        )
        self.eval_env = envs.make(config.env, num_envs=config.eval_episodes, physics=config.physics)
        self.spec = self.env.spec
        self.policy = make_policy(
            self.spec.obs_dim, self.spec.action_dim, self.spec.discrete, config.policy_hidden
        )
        self.value = make_value(self.spec.obs_dim, config.value_hidden)
        if mesh is None and config.gmmil.shard and jax.local_device_count() > 1:
            mesh = jax.sharding.Mesh(np.array(jax.local_devices()), ("data",))
        self.mesh = mesh
        self.cost = cost if cost is not None else costs.from_config(config, mesh)
        self.chunk_size = chunk_length(config.iterations, config.chunk_size)
        self.num_traces = 0
        self._init = jax.jit(jax.vmap(self.init_one))
        self.chunk = jax.jit(jax.vmap(self.chunk_one), donate_argnums=0)
        self.evaluate = jax.jit(jax.vmap(self.evaluate_one))

    def init(self, keys: jax.Array, expert: ExpertData | None = None) -> TrainState:
        """Initial states of runs ``keys [R, 2]`` (expert ``[R, …]``), placed by ``place``."""
        # Placed again: leaves the compiler left replicated (constant initial biases) are
        # split like the chunk's outputs, so one compiled chunk takes every state.
        return self.place(self._init(*self.place((keys, expert))))

    def place(self, tree: Any) -> Any:
        """Shard the leading (run) axis of every leaf over the devices.

        Runs are independent, so the compiled chunk partitions along it without any
        communication and gives the numbers of one device. No-op on one device, with
        ``shard_runs`` off, with the witness sharded instead (``gmmil.shard``), or when
        the run count is not a multiple of the device count. With several processes the
        devices are those of all processes (``jax.devices()``): every process holds the
        same host ``tree`` and builds its own shards of it; there the no-op cases raise
        ``ValueError`` (see ``check_processes``).
        """
        devices = jax.devices()
        leaves = [x for x in jax.tree.leaves(tree) if x is not None]
        if jax.process_count() > 1:
            check_processes(self.config, np.shape(leaves[0])[0] if leaves else 0)
            mesh = jax.sharding.Mesh(np.array(devices), ("runs",))
            sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("runs"))
            return jax.tree.map(lambda x: _global_array(x, sharding), tree)
        if (
            len(devices) == 1
            or not self.config.shard_runs
            or self.config.gmmil.shard
            or not leaves
            or np.shape(leaves[0])[0] % len(devices)
        ):
            return tree
        mesh = jax.sharding.Mesh(np.array(devices), ("runs",))
        sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("runs"))
        return jax.device_put(tree, sharding)

    # ------------------------------------------------------------------ per-run functions

    def init_one(self, key: jax.Array, expert: ExpertData | None = None) -> TrainState:
        """Initial state of one run.

        With ``expert`` (imitation), observations are standardised with the expert's
        statistics; without (true reward), with those of a first rollout of the initial
        policy. That first batch also goes to ``cost.init`` (GMMIL's σ₁ is measured on it).
        """
        k_pol, k_val, k_env, k_roll, k_cost, key = jax.random.split(key, 6)
        cfg = self.config
        policy_params = self.policy.init(k_pol)
        env_state = self.env.reset(k_env)
        if expert is not None:
            stats = weighted_stats(expert.obs, expert.weights)
        else:
            identity = ObsStats.identity(self.spec.obs_dim)
            _, probe = rollout(
                self.env,
                self.policy,
                policy_params,
                identity,
                env_state,
                k_roll,
                cfg.rollout_length,
            )
            stats = ObsStats.from_data(probe.obs)
        moments = RunningMoments.empty(self.spec.obs_dim)
        if cfg.obs_norm == "running":
            moments = moments.update(probe.obs)
            stats = moments.stats()
        env_state, first = rollout(
            self.env, self.policy, policy_params, stats, env_state, k_roll, cfg.rollout_length
        )
        return TrainState(
            policy_params=policy_params,
            value=init_value_state(self.value, k_val, cfg.value),
            cost_state=self.cost.init(k_cost, expert, first),
            env_state=env_state,
            obs_stats=stats,
            obs_moments=moments,
            key=key,
            iteration=jnp.int32(0),
        )

    def policy_update(
        self, state: TrainState, batch: Transition, key: jax.Array
    ) -> tuple[TrainState, dict[str, jax.Array]]:
        """``updates_per_batch`` TRPO steps (and value fits) on one batch.

        Update k uses the importance weights w = π_θk(a|s) / π_0(a|s) of the current
        policy against the one that sampled the batch (w ≈ 1 at k = 0), both in the
        cost (GMMIL's c*) and in the TRPO surrogate.
        """
        cfg = self.config
        obs, actions = _flatten_tb(batch.obs), _flatten_tb(batch.action)
        logp_behaviour = _flatten_tb(batch.log_prob)

        def one(carry, key):
            params, vstate = carry
            k_trpo, k_val = jax.random.split(key)
            logp = self.policy.dist.log_prob(
                self.policy.apply(params, state.obs_stats, obs), actions
            )
            weights = jnp.exp(logp - logp_behaviour).reshape(batch.reward.shape)
            rewards, cost_metrics = self.cost.reward(state.cost_state, batch, weights)
            values = value_predict(self.value, vstate, state.obs_stats, batch.obs)
            next_values = value_predict(self.value, vstate, state.obs_stats, batch.next_obs)
            advantages, targets = gae(
                rewards,
                values,
                next_values,
                batch.terminated,
                batch.done,
                cfg.gamma,
                cfg.gae_lambda,
            )
            adv = _flatten_tb(advantages)
            if cfg.normalize_advantages:
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            params, tm = trpo_step(
                self.policy,
                params,
                state.obs_stats,
                obs,
                actions,
                adv,
                k_trpo,
                cfg.trpo,
                log_prob_behaviour=logp_behaviour,
            )
            vstate, value_loss = fit_value(
                self.value, vstate, state.obs_stats, obs, _flatten_tb(targets), k_val, cfg.value
            )
            metrics = dict(
                learned_reward=jnp.mean(rewards),
                kl=tm.kl,
                improvement=tm.improvement,
                accepted=tm.accepted,
                step_fraction=tm.step_fraction,
                entropy=tm.entropy,
                value_loss=value_loss,
                is_weight_max=jnp.max(weights),
                is_weight_min=jnp.min(weights),
                **cost_metrics,
            )
            return (params, vstate), metrics

        keys = jax.random.split(key, cfg.updates_per_batch)
        (params, vstate), per_update = jax.lax.scan(one, (state.policy_params, state.value), keys)
        # Log the first update's cost metrics (the batch as sampled) and the last step's.
        metrics = {
            k: (v[0] if k in ("mmd2", "is_weight_max", "is_weight_min") else v[-1])
            for k, v in per_update.items()
        }
        metrics["accepted"] = jnp.mean(per_update["accepted"])
        return state.replace(policy_params=params, value=vstate), metrics

    def iteration_one(self, state: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        """One training iteration of one run: rollout → cost → GAE → TRPO → value → cost update."""
        cfg = self.config
        key, k_roll, k_upd = jax.random.split(state.key, 3)
        env_state, batch = rollout(
            self.env,
            self.policy,
            state.policy_params,
            state.obs_stats,
            state.env_state,
            k_roll,
            cfg.rollout_length,
        )
        state, metrics = self.policy_update(state, batch, k_upd)
        cost_state, cost_metrics = self.cost.update(state.cost_state, batch)
        # Whole episodes only: the shortened first episodes of spread starts report length 0.
        finished = jnp.sum(batch.episode_length > 0)
        metrics.update(
            train_return=jnp.where(
                finished > 0, jnp.sum(batch.episode_return) / jnp.maximum(finished, 1), jnp.nan
            ),
            train_episodes=finished,
            true_reward=jnp.mean(batch.reward),
            **cost_metrics,
        )
        new_state = state.replace(
            cost_state=cost_state, env_state=env_state, key=key, iteration=state.iteration + 1
        )
        if cfg.obs_norm == "running":
            # After the update, so that the step above saw the statistics that sampled the batch.
            moments = state.obs_moments.update(batch.obs)
            new_state = new_state.replace(obs_moments=moments, obs_stats=moments.stats())
        return new_state, metrics

    def chunk_one(self, state: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        """``chunk_size`` iterations under ``lax.scan``; metrics are stacked ``[K]``."""
        self.num_traces += 1  # runs at trace time only
        return jax.lax.scan(lambda s, _: self.iteration_one(s), state, None, self.chunk_size)

    def evaluate_one(self, state: TrainState, key: jax.Array) -> jax.Array:
        """True-reward returns ``[E]`` of the current policy (``config.eval_deterministic``)."""
        act = policy_act_fn(
            self.policy, state.policy_params, state.obs_stats, self.config.eval_deterministic
        )
        returns, _ = evaluate(self.eval_env, act, key)
        return returns


def _global_array(x: Any, sharding: jax.sharding.Sharding) -> jax.Array:
    """``x`` (the same on every process) as one array over the devices of all processes;
    each process fills only its own shards."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        return jax.device_put(x, sharding)
    host = np.asarray(x)
    return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])


def check_processes(config: TrainConfig, num_runs: int) -> None:
    """With several processes, ``ValueError`` (one line) unless the runs split evenly
    over the devices of all processes, which is how they share the work."""
    if jax.process_count() == 1:
        return
    where = f"the {jax.device_count()} devices of {jax.process_count()} processes"
    if not config.shard_runs or config.gmmil.shard:
        raise ValueError(
            f"with several processes the runs are split over {where}; drop "
            "--no-shard-runs / --gmmil.shard"
        )
    n = jax.device_count()
    if num_runs % n:
        raise ValueError(
            f"{num_runs} runs cannot be split over {where}; pass --num-seeds a multiple "
            f"of {n} (e.g. --num-seeds {max(n, num_runs + (-num_runs) % n)})"
        )


def chunk_length(iterations: int, chunk_size: int) -> int:
    """Largest divisor of ``iterations`` not above ``chunk_size`` (one compiled chunk shape)."""
    k = max(1, min(chunk_size, iterations))
    while iterations % k:
        k -= 1
    return k


def seed_keys(config: TrainConfig) -> jax.Array:
    """``[S, 2]`` PRNG keys of runs ``seed, seed+1, …``."""
    return jnp.stack([jax.random.PRNGKey(config.seed + i) for i in range(config.num_seeds)])


# ============================================================================ host loop


class TrainingDivergedError(RuntimeError):
    """A non-finite value appeared; the last good checkpoint is kept."""


class RunFolderError(RuntimeError):
    """The run folder cannot be created, exists already, or is not a run."""


@dataclasses.dataclass
class TrainResult:
    """What ``train`` returns (host-side numpy)."""

    run_dir: Path
    state: TrainState
    """Final state (device arrays; with several processes, spread over all of them)."""
    eval_returns: np.ndarray
    """``[S, E]`` final evaluation returns."""
    summary: dict[str, Any]


def _git_commit() -> str | None:
    """GMMIL_COMMIT when set (the accelerator's copy has no usable .git), else git's HEAD."""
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
        return out.stdout.strip() or os.environ.get("GMMIL_COMMIT")
    except (OSError, subprocess.SubprocessError):
        return os.environ.get("GMMIL_COMMIT")


def environment_info() -> dict[str, Any]:
    """Device, versions and commit, recorded beside every result."""
    dev = jax.devices()[0]
    return dict(
        device=f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
        num_devices=jax.device_count(),
        num_processes=jax.process_count(),
        jax_version=jax.__version__,
        python=sys.version.split()[0],
        commit=_git_commit(),
    )


def eval_summary(task: str, returns: np.ndarray) -> dict[str, Any]:
    """Per-run mean/std of evaluation returns ``[S, E]`` and, where the task has an expert
    record, the normalised score (return − random) / (expert − random)."""
    means = returns.mean(axis=1)
    return dict(
        eval_return_mean=[float(x) for x in means],
        eval_return_std=[float(x) for x in returns.std(axis=1)],
        normalized_score=(
            [experts.normalized_score(task, float(x)) for x in means]
            if experts.has_record(task)
            else None
        ),
    )


def _to_host(tree: Any) -> Any:
    return distributed.to_host(tree)  # gathers across processes (collective)


def _first_bad_quantity(state: TrainState, metrics_host: dict[str, np.ndarray]) -> str | None:
    """Name of the first non-finite quantity among params and losses, else None.

    Only the parameters come to the host (not the environment state)."""
    checks = {
        "policy parameters": _to_host(state.policy_params),
        "value parameters": _to_host(state.value.params),
    }
    for name, tree in checks.items():
        if not all(np.all(np.isfinite(x)) for x in jax.tree.leaves(tree)):
            return name
    for name in ("value_loss", "kl", "learned_reward", "entropy"):
        if name in metrics_host and not np.all(np.isfinite(metrics_host[name])):
            return f"metric '{name}'"
    return None


def cpu_warning(config: TrainConfig) -> str | None:
    """A warning with a time estimate when a MuJoCo task is about to train on the CPU.

    The estimate is env steps ÷ the task's measured CPU rate
    (``envs.mujoco.CPU_ENV_STEPS_PER_S``, random actions, 2-core machine); the policy
    update adds to it, so it is a lower bound.
    """
    from gmmil_jax.envs.mujoco import CPU_ENV_STEPS_PER_S

    if jax.default_backend() != "cpu" or config.algo == "bc":
        return None
    rate = CPU_ENV_STEPS_PER_S.get(config.env)
    if rate is None:
        return None
    steps = config.iterations * config.batch_size * config.num_seeds
    hours = steps / rate / 3600.0
    if hours < 0.1:
        return None
    physics = ""
    if config.physics != "faithful":  # the rates were measured with faithful physics
        physics = f" with faithful physics ('{config.physics}' is quicker: NOTES item 19)"
    return (
        f"{config.env} on a CPU-only machine: {steps:,} env steps take at least "
        f"{hours:.1f} h here{physics} (measured {rate:,.0f} steps/s on a 2-core CPU); use a "
        "GPU, or fewer --iterations/--num-envs for a trial"
    )


def new_run_dir(config: TrainConfig) -> Path:
    """``<run_dir>/<name>``, created; refuses to reuse an existing run's folder.

    With several processes, process 0 names and creates it and every process gets that
    path (or process 0's error)."""
    name = config.name or f"{config.env}-{config.algo}-{time.strftime('%Y%m%d-%H%M%S')}"
    path = Path(config.run_dir) / distributed.broadcast_string(name)
    error = ""
    if distributed.is_main_process():
        try:
            _create_run_dir(path)
        except RunFolderError as err:
            error = str(err)
    error = distributed.broadcast_string(error)
    if error:
        raise RunFolderError(error)
    return path


def _create_run_dir(path: Path) -> None:
    if path.exists() and any(path.iterdir()):
        raise RunFolderError(
            f"run folder {path} already exists; pass --resume {path.name} to continue it "
            "or choose another --name"
        )
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write-test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as err:
        raise RunFolderError(f"cannot write the run folder {path}: {err.strerror}") from None


def latest_run(run_dir: str | Path) -> Path:
    """Most recently modified run folder (one that has a config.json) under ``run_dir``."""
    runs = [p for p in Path(run_dir).glob("*/config.json")]
    if not runs:
        raise RunFolderError(f"no run to resume in {run_dir}/ (no */config.json)")
    return max(runs, key=lambda p: p.stat().st_mtime).parent


def load_run_config(path: Path) -> TrainConfig:
    """The resolved config a run folder was started with."""
    cfg_file = path / "config.json"
    if not cfg_file.is_file():
        raise RunFolderError(f"{path} is not a run folder (no config.json)")
    try:
        data = json.loads(cfg_file.read_text())
        return from_dict(TrainConfig, data["config"])
    except (ValueError, KeyError, TypeError) as err:
        raise RunFolderError(f"{cfg_file} is corrupt or of another version: {err}") from None


def _append_jsonl(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("a") as f:
        for row in rows:
            f.write(json.dumps(row) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _truncate_metrics(path: Path, iteration: int) -> None:
    """Drop rows past ``iteration`` (written after the checkpoint a resume starts from)."""
    if not path.exists():
        return
    keep = [
        line
        for line in path.read_text().splitlines()
        if line.strip() and json.loads(line).get("iteration", 0) <= iteration
    ]
    path.write_text("".join(line + "\n" for line in keep))


def _rows(metrics: dict[str, np.ndarray], first_iteration: int, batch: int) -> list[dict]:
    """One JSON row per iteration: per-seed lists and their mean."""
    k = next(iter(metrics.values())).shape[1]
    rows = []
    for j in range(k):
        it = first_iteration + j + 1
        row: dict[str, Any] = dict(iteration=it, env_steps=it * batch)
        for name, value in metrics.items():
            per_seed = [float(v) for v in value[:, j]]
            row[name] = per_seed
        rows.append(row)
    return rows


def _silent(line: str) -> None:
    """The log of processes other than 0."""


def _fmt(x: float) -> str:
    return "nan" if not np.isfinite(x) else f"{x:.1f}"


def _board(path: Path):
    """A TensorBoard writer on ``<run>/tb`` (tensorboardX), or None where it is missing."""
    try:
        from tensorboardX import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(os.fspath(path / "tb"))


def _write_board(board, rows: list[dict[str, Any]]) -> None:
    """Seed-mean scalars of every metric row (and the evaluation where there is one)."""
    if board is None:
        return
    for row in rows:
        for name, value in row.items():
            if isinstance(value, list) and value and np.isfinite(value).any():
                board.add_scalar(name, float(np.nanmean(value)), row["iteration"])
    board.flush()


def _eta(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def _train_chunks(
    config,
    trainer,
    compiled_chunk,
    state,
    path,
    board,
    eval_keys,
    done_chunks,
    log,
    stop_after_chunks,
    stop_by=None,
):
    """The host loop over compiled chunks: NaN guard, metrics, evaluation, checkpoint,
    progress line. Returns ``(state, last evaluation [S, E] or None, run seconds)``.
    ``stop_by`` (a ``time.time()`` moment): stop at the last chunk boundary before it,
    judged by the slowest chunk so far (evaluation and checkpoint included).

    Every process runs it (the host copies and the checkpoint are collective); only
    process 0 writes metrics and TensorBoard (``board`` is None elsewhere) and logs."""
    ckpt_dir = path / "checkpoints"
    metrics_file = path / "metrics.jsonl"
    batch = config.batch_size
    total_chunks = config.iterations // trainer.chunk_size
    main = distributed.is_main_process()
    run_s = 0.0
    eval_returns = None
    last_saved = done_chunks * trainer.chunk_size  # no orbax call (collective) on errors
    slowest = 0.0  # wall seconds of the slowest chunk, host work included
    for c in range(done_chunks, total_chunks):
        t_wall = time.time()
        tc = time.perf_counter()
        state, metrics = compiled_chunk(state)
        metrics = _to_host(metrics)
        dt = time.perf_counter() - tc
        run_s += dt
        it = (c + 1) * trainer.chunk_size
        bad = _first_bad_quantity(state, metrics)
        if bad is not None:
            raise TrainingDivergedError(
                f"non-finite {bad} in iterations {it - trainer.chunk_size + 1}..{it}; "
                f"stopped, the last good checkpoint (iteration {last_saved}) is kept in "
                f"{ckpt_dir}"
            )
        rows = _rows(metrics, it - trainer.chunk_size, batch)
        last_chunk = c == total_chunks - 1
        evaluate_now = last_chunk or (config.eval_every and (c + 1) % config.eval_every == 0)
        eval_returns = None
        if evaluate_now:
            eval_returns = _to_host(
                trainer.evaluate(state, jax.vmap(lambda k: jax.random.fold_in(k, it))(eval_keys))
            )
            rows[-1]["eval_return"] = [float(x) for x in eval_returns.mean(axis=1)]
        try:
            if main:
                _append_jsonl(metrics_file, rows)
            checkpoints.save(ckpt_dir, it, _to_host(state), keep=config.keep_checkpoints)
            last_saved = it
            _write_board(board, rows)
        except OSError as err:
            raise RunFolderError(
                f"cannot write to {path} ({err.strerror or err}); stopped, the checkpoint at "
                f"iteration {last_saved} is kept; free space or fix permissions, then --resume"
            ) from None
        train_ret = (
            float(np.nanmean(metrics["train_return"][:, -1]))
            if np.isfinite(metrics["train_return"][:, -1]).any()
            else float("nan")
        )
        chunks_done_now = c + 1 - done_chunks
        eta = run_s / chunks_done_now * (total_chunks - c - 1)
        line = (
            f"[{config.env} {config.algo}] iter {it}/{config.iterations}  "
            f"env steps {it * batch * config.num_seeds:,}  "
            f"{trainer.chunk_size * batch * config.num_seeds / dt:,.0f} steps/s  "
            f"return {_fmt(train_ret)}"
        )
        if "mmd2" in metrics:
            line += f"  MMD² {float(np.mean(metrics['mmd2'][:, -1])):.4f}"
        if evaluate_now:
            line += f"  true return {_fmt(float(eval_returns.mean()))}"
            if experts.has_record(config.env):
                score = experts.normalized_score(config.env, float(eval_returns.mean()))
                line += f"  score {score:.2f}"
        line += f"  ETA {_eta(eta)}"
        log(line)
        if stop_after_chunks is not None and chunks_done_now >= stop_after_chunks:
            break
        if (
            config.max_minutes is not None
            and not last_chunk
            and distributed.agree(run_s > 60.0 * config.max_minutes)  # process 0's clock
        ):
            log(f"stopping at iteration {it}: past --max-minutes {config.max_minutes:g}")
            break
        slowest = max(slowest, time.time() - t_wall)
        if (
            stop_by is not None
            and not last_chunk
            and distributed.agree(time.time() + slowest > stop_by)
        ):
            log(f"stopping at iteration {it}: the next chunk would end past the deadline")
            break
    return state, eval_returns, run_s


def train(
    config: TrainConfig,
    *,
    resume: Path | None = None,
    cost: costs.CostLearner | None = None,
    expert: ExpertData | None = None,
    log: Callable[[str], None] = print,
    stop_after_chunks: int | None = None,
    max_minutes: float | None = None,
    warm_start: Callable[[TrainState], TrainState] | None = None,
    stop_by: float | None = None,
) -> TrainResult:
    """Train ``config.num_seeds`` runs to ``config.iterations``, resumably.

    Writes ``<run_dir>/<name>/{config.json, metrics.jsonl, summary.json, checkpoints/}``.
    With ``resume`` (a run folder), restores its newest checkpoint, drops metric rows
    written after it, and continues; the result equals that of an uninterrupted run.
    ``stop_after_chunks`` ends early (as if killed) for tests; ``max_minutes`` replaces
    ``config.max_minutes`` (the one setting a resumed run may change: its wall budget).
    ``warm_start`` maps the fresh host state of a new run to its starting state (e.g.
    the networks and observation moments of an earlier run, with fresh environments;
    ``WARM_START_FIELDS``). ``stop_by`` (a ``time.time()`` moment, compilation and
    everything else included) ends training at the last chunk boundary before it, as
    ``max_minutes`` does for training time alone; the result is saved as usual.
    """
    if resume is not None:
        path = Path(resume)
        config = load_run_config(path)  # a run continues with the config it started with
    else:
        path = None
    if max_minutes is not None:
        config = dataclasses.replace(config, max_minutes=max_minutes)
    # Bad options fail here, before anything is written.
    validate(config)
    check_processes(config, config.num_seeds)
    main = distributed.is_main_process()
    if not main:
        log = _silent  # process 0 reports for all
    cost = cost if cost is not None else costs.from_config(config)
    if expert is None and config.algo != "true-reward":
        expert = experts.expert_data_for(config)  # dataset errors surface before any write
    path = path or new_run_dir(config)
    trainer = Trainer(config, cost)
    ckpt_dir = path / "checkpoints"
    metrics_file = path / "metrics.jsonl"

    keys = seed_keys(config)
    t0 = time.perf_counter()
    state = trainer.init(keys, expert)
    start_iter = 0
    if resume is not None:
        start_iter, state = checkpoints.restore(ckpt_dir, _to_host(state))
        state = trainer.place(state)
        if main:
            _truncate_metrics(metrics_file, start_iter)
        log(f"resumed {path} at iteration {start_iter}")
    else:
        if warm_start is not None:
            state = trainer.place(warm_start(_to_host(state)))
        meta = dict(
            config=to_dict(config),
            environment=environment_info(),
            task=dataclasses.asdict(trainer.spec),
        )
        if main:
            (path / "config.json").write_text(json.dumps(meta, indent=2))
        checkpoints.save(ckpt_dir, 0, _to_host(state), keep=config.keep_checkpoints)
    if config.algo == "true-reward" and resume is None:
        shaping = f" + shaping '{config.shaping}'" if config.shaping else ""
        log(f"training on the TRUE task reward of {config.env}{shaping} (no imitation)")

    t_compile = time.perf_counter()
    compiled_chunk = trainer.chunk.lower(state).compile()
    compile_s = time.perf_counter() - t_compile
    init_s = t_compile - t0
    eval_keys = trainer.place(jax.vmap(lambda k: jax.random.fold_in(k, 7))(keys))

    batch = config.batch_size
    done_chunks = start_iter // trainer.chunk_size
    board = _board(path) if main else None
    try:
        state, eval_returns, run_s = _train_chunks(
            config,
            trainer,
            compiled_chunk,
            state,
            path,
            board,
            eval_keys,
            done_chunks,
            log,
            stop_after_chunks,
            stop_by,
        )
    except KeyboardInterrupt:
        last = checkpoints.latest_step(ckpt_dir)
        log(
            f"interrupted: {path} keeps its checkpoint at iteration {last}; continue with "
            f"`python -m gmmil_jax.run --run-dir {path.parent} --resume {path.name}`"
        )
        raise
    finally:
        if board is not None:
            board.close()
    if eval_returns is None:
        eval_returns = _to_host(trainer.evaluate(state, eval_keys))
    iterations = int(_to_host(state.iteration)[0])
    summary = dict(
        run=str(path),
        iterations=iterations,
        env_steps_per_seed=iterations * batch,
        physics=config.physics,
        **eval_summary(config.env, eval_returns),
        init_s=init_s,
        compile_s=compile_s,
        run_s=run_s,
        **environment_info(),
    )
    if main:
        (path / "summary.json").write_text(json.dumps(summary, indent=2))
    return TrainResult(path, state, eval_returns, summary)

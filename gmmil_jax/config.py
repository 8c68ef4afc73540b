"""Typed, frozen configuration, per-task presets, and the command line built from them.

Every field carries a one-line docstring (the string literal under it); ``--help`` is
generated from those, so the flags never drift from the dataclasses. Nested configs
become dotted flags: ``TrainConfig.trpo.max_kl`` is ``--trpo.max-kl``.

Presets are ``dataclasses.replace`` of the defaults; ``preset(task)`` gives the
protocol's settings for a task (../shared/reference/hyperparameters.md).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import json
import math
import textwrap
import types
import typing
from typing import Any, Literal, Optional


@dataclasses.dataclass(frozen=True)
class TRPOConfig:
    """Trust-region policy step (GAIL's settings)."""

    max_kl: float = 0.01
    """Trust-region radius: mean KL(old ‖ new) targeted by the natural step."""
    cg_iters: int = 10
    """Conjugate-gradient iterations for F⁻¹g."""
    cg_damping: float = 0.1
    """Damping δ added to the Fisher matrix: (F + δI)."""
    fvp_fraction: float = 0.1
    """Fraction of the batch (random) used for Fisher-vector products."""
    max_backtracks: int = 10
    """Line-search halvings of the full step before giving up (no update)."""
    accept_ratio: float = 0.1
    """Accept a step whose gain is at least this fraction of the predicted gain."""
    entropy_coef: float = 0.0
    """Weight λ of the policy's causal-entropy bonus (GAIL's λ; see entropy_bonus). With 'surrogate', λ < 0 penalises the entropy instead (it narrows a Gaussian policy's σ)."""
    entropy_bonus: Literal["reward", "surrogate"] = "reward"
    """Where λ enters: 'reward' adds −λ log π(a|s) of the sampling policy to every reward before GAE (the causal entropy, as GAIL's released code), 'surrogate' adds λ·H(π) to the TRPO surrogate (this package before)."""


@dataclasses.dataclass(frozen=True)
class ValueConfig:
    """Value-function fit (Adam on normalised targets; substitute for GAIL's TR step)."""

    lr: float = 1e-3
    """Adam learning rate."""
    epochs: int = 5
    """Passes over the batch per iteration."""
    minibatches: int = 10
    """Minibatches per pass."""


@dataclasses.dataclass(frozen=True)
class GMMILConfig:
    """GMMIL's kernel cost (Kim & Park): witness / MMD with median-heuristic bandwidths."""

    bandwidths: tuple[float, ...] = ()
    """Fixed bandwidths σ of the Gaussians exp(−‖x−x'‖²/σ) on standardised features (empty: the median heuristic's σ₁, σ₂)."""
    bandwidth_update_every: int = 0
    """Re-estimate σ₁ (expert vs current policy) every this many iterations (0: never)."""
    median_samples: int = 2048
    """Rows subsampled from each set for the median heuristic."""
    sigma2_pairs: Literal["all", "distinct"] = "all"
    """σ₂'s median over 'all' ordered expert pairs, the M zero self-distances included (the authors' code), or over the 'distinct' pairs i < j only."""
    block_size: int = 2048
    """Rows per block in the blockwise kernel evaluation (memory ∝ block_size²)."""
    precision: Literal["highest", "high", "default"] = "highest"
    """Matmul precision of the distance computation (lower is faster on GPUs, less exact)."""
    shard: bool = False
    """Split the witness over all local devices (jax.shard_map)."""


@dataclasses.dataclass(frozen=True)
class GAILConfig:
    """GAIL's discriminator (Ho & Ermon 2016)."""

    lr: float = 0.01
    """Adam learning rate of the discriminator (Fig. 2 sweeps it)."""
    hidden: tuple[int, ...] = (100, 100)
    """Hidden widths of the discriminator MLP (tanh)."""
    steps: int = 1
    """Adam steps per iteration."""
    entropy_reg: float = 1e-3
    """Weight of the discriminator's entropy regulariser: the loss subtracts this times the mean Bernoulli entropy of D on both sides (released GAIL; 0: none, this package before)."""
    input_norm: Literal["running", "fixed"] = "running"
    """Input standardisation: 'running' moments that start from the expert data and take in every update's policy batch and expert sample (released GAIL), or 'fixed' at the expert data's."""
    zero_init_output: bool = True
    """Zero-initialise the output layer, so D = ½ everywhere at first (released GAIL); off: a random layer."""
    discrete_head: Literal["per-action", "one-hot"] = "per-action"
    """Discrete actions: 'per-action' maps the standardised observation to one logit per action and takes the taken action's (released GAIL); 'one-hot' feeds [s, onehot(a)] to a single logit (this package before)."""


@dataclasses.dataclass(frozen=True)
class LinearConfig:
    """FEM's and GTAL's linear cost class (gmmil_jax.costs.linear)."""

    features: Literal["blocked", "additive"] = "blocked"
    """Discrete actions: 'blocked' puts [s, (0.01 s)²] in the block of the taken action, plus a constant (GAIL's released LinearReward); 'additive' uses [x, (0.01 x)², 1] of x = [s, onehot(a)] (this package before). Continuous actions use [x, (0.01 x)², 1] of [s, a] either way."""


@dataclasses.dataclass(frozen=True)
class BCConfig:
    """Behavioural cloning: maximum likelihood on the expert pairs."""

    lr: float = 1e-3
    """Adam learning rate."""
    batch_size: int = 128
    """Minibatch size."""
    steps: int = 1000
    """Adam steps (released: 1,000 on the classic tasks, 20,000 on MuJoCo; the presets)."""
    eval_every: int = 100
    """Validation interval (steps; released: 100 classic, 1,000 MuJoCo); the snapshot with the best validation accuracy is kept (discrete: minus the NLL, continuous: minus the squared error of the mean)."""
    train_fraction: float = 0.7
    """Fraction of the expert pairs used for training (the rest validates)."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run (or several seeds of it, vmapped)."""

    env: str = "cartpole"
    """Task name (see gmmil_jax.envs.names())."""
    physics: Literal["faithful", "fast"] = "faithful"
    """Simulator settings of a MuJoCo task: 'faithful' (gymnasium's model) or 'fast' (fewer solver iterations, humanoid without self-collisions; drift and speed in benchmarks/NOTES.md item 19). The training, evaluation and rendering environments all use it."""
    backend: Literal["auto", "mjx", "mujoco"] = "auto"
    """Who integrates a MuJoCo task's physics: 'mjx', 'mujoco' (MuJoCo's C engine, gymnasium's, called from the compiled loop) or 'auto' (the C engine on a CPU platform, MJX on an accelerator); the resolved choice is printed and recorded in summary.json. Classic tasks: 'auto' only."""
    algo: Literal["gmmil", "gmmil-is", "gail", "fem", "gtal", "bc", "true-reward"] = "gmmil"
    """Algorithm: an imitation cost learner, bc, or 'true-reward' (trains on the task reward: experts)."""
    num_trajs: int = 10
    """Expert trajectories given to the learner (the first N of the dataset)."""
    subsample: Optional[int] = None
    """Keep every k-th expert pair from a random offset (default: the task's protocol value)."""
    demos: Optional[str] = None
    """Demonstration file (.npz); default: the shipped expert's."""
    updates_per_batch: int = 1
    """TRPO updates per batch of trajectories (importance-weighted after the first; 5 for gmmil-is)."""
    obs_norm: Literal["fixed", "running"] = "fixed"
    """Observation standardisation: 'fixed' (the expert data's statistics, or the initial policy's for true-reward) or 'running' (those statistics, then merged with every policy batch: the MuJoCo experts, and imitation as the released GAIL code does; issue 15 item 7 measures both on hopper)."""
    max_minutes: Optional[float] = None
    """Stop after the first chunk that ends past this many minutes of training (compile excluded); the iterations reached are recorded."""
    shaping: Optional[str] = None
    """Potential-based shaping of the true reward (e.g. 'mountaincar-energy'); for training experts."""
    seed: int = 0
    """First random seed; runs use seed, seed+1, …"""
    num_seeds: int = 1
    """Independent runs trained side by side (vmapped in one compiled program)."""
    shard_runs: bool = True
    """Split the runs over all local devices (jax.sharding, the run axis); they stay on one device when their number is not a multiple of the device count, or with --gmmil.shard."""
    iterations: int = 300
    """Training iterations (one batch of env steps and one policy update each)."""
    chunk_size: int = 25
    """Iterations per compiled chunk; logging and checkpoints happen between chunks."""
    num_envs: int = 50
    """Parallel environments per run."""
    rollout_length: int = 100
    """Steps per environment per iteration (batch = num_envs × rollout_length)."""
    spread_starts: bool = True
    """Desynchronise the training copies: each starts with a random step counter in [0, limit), so batches cover every phase of the episodes instead of one window of all of them (gmmil_jax.envs.wrappers); off reproduces the lockstep copies of results before this option."""
    gamma: float = 0.995
    """Discount factor γ."""
    gae_lambda: float = 0.97
    """GAE λ."""
    normalize_advantages: bool = True
    """Standardise advantages over the batch before the policy step."""
    policy_hidden: tuple[int, ...] = (100, 100)
    """Hidden layer widths of the policy MLP (tanh)."""
    value_hidden: tuple[int, ...] = (100, 100)
    """Hidden layer widths of the value MLP (tanh)."""
    trpo: TRPOConfig = TRPOConfig()
    """Policy step settings."""
    value: ValueConfig = ValueConfig()
    """Value fit settings."""
    gmmil: GMMILConfig = GMMILConfig()
    """GMMIL cost settings."""
    gail: GAILConfig = GAILConfig()
    """GAIL discriminator settings."""
    linear: LinearConfig = LinearConfig()
    """FEM / GTAL cost class."""
    bc: BCConfig = BCConfig()
    """Behavioural cloning settings."""
    eval_episodes: int = 50
    """Episodes of the true reward per evaluation."""
    eval_every: int = 1
    """Evaluate every this many chunks (0: only at the end)."""
    eval_deterministic: bool = False
    """Headline evaluation (progress line, render's default): the policy's mode instead of a sample. Every evaluation records both figures either way (eval_return and eval_return_deterministic)."""
    run_dir: str = "runs"
    """Folder that holds one sub-folder per run."""
    name: Optional[str] = None
    """Run name (default: <env>-<algo>-<timestamp>)."""
    keep_checkpoints: int = 2
    """Checkpoints kept per run (one is written after every chunk)."""
    keep_best: bool = False
    """Also keep the networks of the best evaluation so far (sampled actions, best seed)
    in ``best/`` of the run folder, with ``best.json`` (iteration, seed, return); the
    expert trainer ships them where they beat the last state (``experts train``)."""

    @property
    def batch_size(self) -> int:
        """State-action pairs per iteration and run."""
        return self.num_envs * self.rollout_length


# ----------------------------------------------------------------------------- presets

_PRESETS: dict[str, dict[str, Any]] = {
    # 5,000 pairs per iteration, 300 iterations, every 10th / 5th expert pair
    # (hyperparameters.md, classic control).
    "cartpole": dict(num_envs=50, rollout_length=100, iterations=300, subsample=10),
    "acrobot": dict(num_envs=50, rollout_length=100, iterations=300, subsample=5),
    "mountaincar": dict(num_envs=50, rollout_length=100, iterations=300, subsample=5),
    # MuJoCo: 50,000 pairs per iteration (1,000 envs × 50 steps, episodes continue across
    # iterations); reacher 200 iterations on all pairs, locomotion 500 and every 20th pair,
    # humanoid 1,500.
    "reacher": dict(num_envs=1000, rollout_length=50, iterations=200, subsample=1, num_trajs=18),
    "halfcheetah": dict(
        num_envs=1000, rollout_length=50, iterations=500, subsample=20, num_trajs=25
    ),
    "hopper": dict(num_envs=1000, rollout_length=50, iterations=500, subsample=20, num_trajs=25),
    "walker2d": dict(num_envs=1000, rollout_length=50, iterations=500, subsample=20, num_trajs=25),
    "ant": dict(num_envs=1000, rollout_length=50, iterations=500, subsample=20, num_trajs=25),
    "humanoid": dict(
        num_envs=1000, rollout_length=50, iterations=1500, subsample=20, num_trajs=240
    ),
}

_MUJOCO_TASKS = ("reacher", "halfcheetah", "hopper", "walker2d", "ant", "humanoid")

_ALGO_PRESETS: dict[str, dict[str, Any]] = {
    # Fig. 4: five importance-weighted TRPO updates per batch.
    "gmmil-is": dict(updates_per_batch=5),
}


def preset(task: str, algo: str | None = None, **overrides: Any) -> TrainConfig:
    """Protocol defaults for ``task`` (and ``algo``), then ``overrides``.

    Nested configs may be given as dicts: ``preset("cartpole", trpo={"max_kl": 0.02})``.
    """
    task_preset = dict(_PRESETS.get(task, {}))
    if task in _MUJOCO_TASKS:  # released BC schedule on MuJoCo: 20,000 steps, checked every 1,000
        task_preset["bc"] = dict(steps=20000, eval_every=1000)
    base = replace(dataclasses.replace(TrainConfig(), env=task), **task_preset)
    algo = algo or overrides.pop("algo", None) or base.algo
    base = replace(base, algo=algo, **_ALGO_PRESETS.get(algo, {}))
    return replace(base, **overrides)


def replace(config: Any, **changes: Any) -> Any:
    """``dataclasses.replace`` that also accepts dicts for nested dataclass fields."""
    fixed = {}
    for name, value in changes.items():
        current = getattr(config, name)
        if dataclasses.is_dataclass(current) and isinstance(value, dict):
            value = replace(current, **value)
        fixed[name] = value
    return dataclasses.replace(config, **fixed)


# ----------------------------------------------------------------------------- (de)serialise


def to_dict(config: Any) -> dict[str, Any]:
    """Plain JSON-able dict (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def from_dict(cls: type, data: dict[str, Any]) -> Any:
    """Inverse of ``to_dict``; unknown keys are an error (a config of another version)."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields {sorted(unknown)}")
    kwargs = {}
    for name, value in data.items():
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            value = from_dict(tp, value)
        elif typing.get_origin(tp) is tuple:
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)


# ----------------------------------------------------------------------------- command line


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of dataclass ``cls`` (read from its source)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(nxt, ast.Expr) and isinstance(getattr(nxt, "value", None), ast.Constant):
                docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs


def add_config_arguments(parser: argparse.ArgumentParser, cls: type, prefix: str = "") -> None:
    """Add one ``--flag`` per (nested) field of ``cls``, with its docstring as help."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    defaults = cls()
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        dest = prefix + f.name
        flag = "--" + dest.replace("_", "-")
        default = getattr(defaults, f.name)
        help_text = docs.get(f.name, "")
        if dataclasses.is_dataclass(tp):
            add_config_arguments(parser, tp, prefix=dest + ".")
            continue
        kwargs: dict[str, Any] = dict(dest=dest, default=argparse.SUPPRESS)
        origin = typing.get_origin(tp)
        args = typing.get_args(tp)
        if tp is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif origin is Literal:
            kwargs["choices"] = list(args)
        elif origin is tuple:
            kwargs.update(nargs="+", type=args[0])
        elif origin in (typing.Union, types.UnionType):
            inner = [a for a in args if a is not type(None)][0]
            kwargs["type"] = inner
        else:
            kwargs["type"] = tp
        parser.add_argument(flag, help=f"{help_text} (default: {default})", **kwargs)


def config_from_args(cls: type, namespace: argparse.Namespace, base: Any) -> Any:
    """Apply the flags present in ``namespace`` (dotted names) on top of ``base``."""
    changes: dict[str, Any] = {}
    for dest, value in vars(namespace).items():
        parts = dest.split(".")
        if not hasattr(base, parts[0]):
            continue
        node = changes
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = tuple(value) if isinstance(value, list) else value
    return replace(base, **changes)


def validate(config: TrainConfig) -> None:
    """Raise ``ValueError`` with one clear line for values that cannot work."""
    positive = {
        "num_seeds": config.num_seeds,
        "iterations": config.iterations,
        "chunk_size": config.chunk_size,
        "num_envs": config.num_envs,
        "rollout_length": config.rollout_length,
        "eval_episodes": config.eval_episodes,
        "value.epochs": config.value.epochs,
        "value.minibatches": config.value.minibatches,
        "trpo.cg_iters": config.trpo.cg_iters,
        "trpo.max_backtracks": config.trpo.max_backtracks,
        "keep_checkpoints": config.keep_checkpoints,
    }
    for name, value in positive.items():
        if value <= 0:
            raise ValueError(f"--{name.replace('_', '-')} must be positive, got {value}")
    if not 0.0 < config.gamma <= 1.0:
        raise ValueError(f"--gamma must be in (0, 1], got {config.gamma}")
    if not 0.0 <= config.gae_lambda <= 1.0:
        raise ValueError(f"--gae-lambda must be in [0, 1], got {config.gae_lambda}")
    if config.trpo.max_kl <= 0:
        raise ValueError(f"--trpo.max-kl must be positive, got {config.trpo.max_kl}")
    if not 0.0 < config.trpo.fvp_fraction <= 1.0:
        raise ValueError(f"--trpo.fvp-fraction must be in (0, 1], got {config.trpo.fvp_fraction}")
    if config.value.minibatches > config.batch_size:
        raise ValueError(
            f"--value.minibatches ({config.value.minibatches}) exceeds the batch "
            f"({config.batch_size} pairs)"
        )
    if config.eval_every < 0:
        raise ValueError(f"--eval-every must be ≥ 0, got {config.eval_every}")
    for name, value in [
        ("num_trajs", config.num_trajs),
        ("updates_per_batch", config.updates_per_batch),
        ("gail.steps", config.gail.steps),
        ("bc.steps", config.bc.steps),
        ("bc.batch_size", config.bc.batch_size),
        ("bc.eval_every", config.bc.eval_every),
        ("gmmil.block_size", config.gmmil.block_size),
        ("gmmil.median_samples", config.gmmil.median_samples),
    ]:
        if value <= 0:
            raise ValueError(f"--{name.replace('_', '-')} must be positive, got {value}")
    if any(not (b > 0 and math.isfinite(b)) for b in config.gmmil.bandwidths):
        raise ValueError(
            f"--gmmil.bandwidths must be positive and finite, got {list(config.gmmil.bandwidths)}"
        )
    if config.gmmil.bandwidths and config.gmmil.bandwidth_update_every:
        raise ValueError(
            "--gmmil.bandwidths fixes σ; it cannot be combined with --gmmil.bandwidth-update-every"
        )
    if config.subsample is not None and config.subsample <= 0:
        raise ValueError(f"--subsample must be positive, got {config.subsample}")
    if config.gail.entropy_reg < 0:
        raise ValueError(f"--gail.entropy-reg must be ≥ 0, got {config.gail.entropy_reg}")
    if not math.isfinite(config.trpo.entropy_coef):
        raise ValueError(f"--trpo.entropy-coef must be finite, got {config.trpo.entropy_coef}")
    if config.trpo.entropy_coef < 0 and config.trpo.entropy_bonus != "surrogate":
        raise ValueError(
            f"--trpo.entropy-coef {config.trpo.entropy_coef} < 0 in the reward: "
            "an entropy penalty (λ < 0) needs --trpo.entropy-bonus surrogate"
        )
    if config.gail.lr <= 0 or config.bc.lr <= 0 or config.value.lr <= 0:
        raise ValueError("learning rates must be positive")
    if not 0.0 < config.bc.train_fraction < 1.0:
        raise ValueError(f"--bc.train-fraction must be in (0, 1), got {config.bc.train_fraction}")
    if config.obs_norm not in ("fixed", "running"):
        raise ValueError(f"--obs-norm must be 'fixed' or 'running', got {config.obs_norm!r}")
    if config.obs_norm == "running" and config.algo == "bc":
        raise ValueError("--obs-norm running needs policy batches; bc trains on the expert data only")
    if config.max_minutes is not None and not 0 < config.max_minutes < float("inf"):
        raise ValueError(f"--max-minutes must be positive and finite, got {config.max_minutes}")
    if config.algo == "true-reward" and config.updates_per_batch != 1:
        raise ValueError("--updates-per-batch > 1 needs an imitation cost (it reuses a batch)")
    if any(w <= 0 for w in config.policy_hidden + config.value_hidden + config.gail.hidden):
        raise ValueError("hidden layer widths must be positive")
    if config.backend != "auto":
        from gmmil_jax import envs  # not at module level: envs does not need the config

        envs.check_backend_for(config.env, config.backend)  # a MuJoCo task, a known backend
    if config.physics != "faithful":
        from gmmil_jax import envs  # not at module level: envs does not need the config

        envs.check_physics(config.env, config.physics)  # a MuJoCo task, a known profile

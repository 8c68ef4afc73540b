"""The compiled trainer: one chunk of iterations, vmapped over seeds.

One iteration (``Trainer.iteration_one``, per run):

    rollout (T × B env steps) → cost.reward → GAE → trpo_step → fit_value → cost.update

``Trainer.chunk`` scans ``K`` iterations and is ``jit(vmap(·))`` over the leading seed
axis of the ``TrainState``; it is the only large compiled program. Nothing syncs with the
host inside a chunk. The host loop around chunks (evaluation, checkpoints, logs, stop
rules) is ``gmmil_jax.loop``; the run folder it writes is ``gmmil_jax.runs``.

With several processes (``gmmil_jax.distributed``) the run axis is split over the devices
of all of them (``Trainer.place``, ``check_processes``).
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from gmmil_jax import costs, envs
from gmmil_jax.config import TrainConfig, validate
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
    [S])`` returns true-reward episode returns ``[S, E]`` (``config.eval_deterministic``),
    ``evaluate_modes`` those of sampled actions and of the mode, ``([S, E], [S, E])``.
    ``num_traces`` counts how often
    the chunk was traced (a test checks it stays 1).
    """

    def __init__(self, config: TrainConfig, cost: costs.CostLearner | None = None, mesh=None):
        validate(config)
        self.config = config
        # One physics profile and backend for the rollout and the evaluation.
        self.env = envs.make(
            config.env,
            num_envs=config.num_envs,
            physics=config.physics,
            spread_starts=config.spread_starts,
            backend=config.backend,
        )
        self.eval_env = envs.make(
            config.env,
            num_envs=config.eval_episodes,
            physics=config.physics,
            backend=config.backend,
        )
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
        self.evaluate_modes = jax.jit(jax.vmap(self.evaluate_modes_one))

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
        leaves = [x for x in jax.tree.leaves(tree) if x is not None]
        num_runs = np.shape(leaves[0])[0] if leaves else 0
        if jax.process_count() > 1:
            check_processes(self.config, num_runs)
        sharding = self.runs_sharding(num_runs) if leaves else None
        if sharding is None:
            return tree
        if jax.process_count() > 1:
            return jax.tree.map(lambda x: _global_array(x, sharding), tree)
        return jax.device_put(tree, sharding)

    def runs_sharding(self, num_runs: int) -> jax.sharding.NamedSharding | None:
        """The sharding ``place`` gives every leaf of ``num_runs`` runs (the leading axis
        split over ``jax.devices()``); None where ``place`` leaves a tree as it is."""
        devices = jax.devices()
        if jax.process_count() == 1 and (
            len(devices) == 1
            or not self.config.shard_runs
            or self.config.gmmil.shard
            or num_runs % len(devices)
        ):
            return None
        mesh = jax.sharding.Mesh(np.array(devices), ("runs",))
        return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("runs"))

    def state_shapes(self, keys: jax.Array, expert: ExpertData | None = None) -> Any:
        """What ``init(keys, expert)`` will return, as ``jax.ShapeDtypeStruct`` leaves
        (shape, dtype and ``place``'s sharding), traced without running or compiling it
        (``jax.eval_shape``): enough to compile the chunk and the evaluation while init
        compiles and runs. None where the placement is left to the compiler (several
        devices and ``place`` a no-op), which only the real outputs tell.
        """
        shapes = jax.eval_shape(self._init, keys, expert)
        sharding = self.runs_sharding(np.shape(keys)[0])
        if sharding is None:
            return shapes if len(jax.devices()) == 1 else None
        return jax.tree.map(
            lambda s: jax.ShapeDtypeStruct(
                s.shape, s.dtype, sharding=sharding, weak_type=s.weak_type
            ),
            shapes,
        )

    # ------------------------------------------------------------------ per-run functions

    def init_one(self, key: jax.Array, expert: ExpertData | None = None) -> TrainState:
        """Initial state of one run.

        With ``expert`` (imitation), observations are standardised with the expert's
        statistics; without (true reward), with those of a first rollout of the initial
        policy. That first batch also goes to ``cost.init`` (GMMIL's σ₁ is measured on it).
        With ``obs_norm='running'`` those statistics are the start of running moments that
        every policy batch then updates (imitation: counted as the expert's weight Σw pairs,
        as the released GAIL code seeds its policy's standardiser with the expert data).
        """
        k_pol, k_val, k_env, k_roll, k_cost, key = jax.random.split(key, 6)
        cfg = self.config
        policy_params = self.policy.init(k_pol)
        env_state = self.env.reset(k_env)
        probe = None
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
            if probe is None:
                moments = RunningMoments(jnp.sum(expert.weights), stats.mean, stats.std**2)
            else:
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
            bonus = jnp.zeros_like(rewards)
            if cfg.trpo.entropy_bonus == "reward" and cfg.trpo.entropy_coef:
                # GAIL's causal entropy: −λ log π(a|s) of the policy that sampled the batch,
                # in the reward before GAE (not λ·H in the surrogate).
                bonus = -cfg.trpo.entropy_coef * batch.log_prob
            rewards = rewards + bonus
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
                entropy_bonus=jnp.mean(bonus),
                kl=tm.kl,
                improvement=tm.improvement,
                accepted=tm.accepted,
                step_fraction=tm.step_fraction,
                entropy=tm.entropy,
                value_loss=value_loss,
                # Max |Â| of the advantages this step used: NaN if any is (the NaN check)
                advantage_abs_max=jnp.max(jnp.abs(adv)),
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
        # Over every update: a non-finite advantage in any of them reaches the NaN check
        metrics["advantage_abs_max"] = jnp.max(per_update["advantage_abs_max"])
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

    def evaluate_modes_one(self, state: TrainState, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """True-reward returns ``([E], [E])`` of sampled actions and of the policy's mode
        (the released GAIL pipeline scores the mode), from the same reset states.

        The two evaluations are one ``vmap`` over the pair (each copy plays
        ``where(mode, mode action, sampled action)``), so they step together: the
        environments are stepped in ``max`` of the two evaluations' lengths, not their
        sum; on an accelerator, where a step costs mostly its latency whatever the batch,
        that is up to half the evaluation's time (session 32's H100: ~105 s for hopper's
        two 1,000-step evaluations; the pair itself not yet timed there). The numbers are those of two separate ``evaluate`` calls to float32
        rounding: batched, the policy and the returns' sums may round differently in the
        last bit (hopper, 3 runs × 50 episodes: ≤ 2e-4 in returns of ~150; cartpole's are
        exact), which ``benchmarks/evaluation.py`` checks and reports.
        """
        params, stats = state.policy_params, state.obs_stats
        sampled = policy_act_fn(self.policy, params, stats, False)
        mode = policy_act_fn(self.policy, params, stats, True)

        def one(deterministic: jax.Array) -> jax.Array:
            def act(k, obs):
                return jnp.where(deterministic, mode(k, obs), sampled(k, obs))

            return evaluate(self.eval_env, act, key)[0]

        both = jax.vmap(one)(jnp.array([False, True]))
        return both[0], both[1]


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

"""How far the "fast" physics profile drifts from the faithful one, task by task.

    python benchmarks/physics_drift.py --env hopper humanoid --num-envs 16 --length 100

Both profiles start from the *same* states (``sample_qpos_qvel`` of the same keys, then
each profile's ``from_qpos_qvel``) and take the *same* uniformly random actions; the raw
tasks step side by side, without time limit or auto-reset. At steps 1, 20 and 100:

- ``obs_rel_rms``: RMS over copies and observation entries of (fast − faithful) / σ,
  σ the entry's standard deviation over the faithful rollout (floored at 1e-3 of the
  RMS σ, so constant entries do not divide by zero);
- ``reward_mean_abs_diff``: mean |r_fast − r_faithful|;
- both over the copies whose episode is still running in both profiles at that step
  (``compared``: how many; a terminated copy keeps being simulated, but its later states
  belong to no episode);
- ``termination_disagreement``: fraction of all copies terminated (at or before the
  step) in one profile and not in the other (``terminated``: each one's fraction).

``faithful_vs_nudged`` is the same comparison between the faithful profile and itself
started from states moved by U(±1e-6) (a few float32 roundings): the divergence that
chaos alone produces, the floor against which the fast profile's drift is read.

Over the horizon, chaotic divergence is expected (contacts made or missed by a float32
rounding in the faithful profile alone do the same), so the episode-level comparison is
of distributions: the mean return of the first episode (cut at ``--length`` steps) under
the random policy, fast minus faithful, in standard errors of that difference (``z``;
the two samples share their actions and start states, so this independent-samples
error overstates the spread of the difference: |z| < 3 is a lenient bound).

Float32 on MJX; device-independent up to float32 rounding, so CPU figures stand for the
GPU. One JSON per device under ``--out`` (``physics-drift-<device>.json``).
"""

from __future__ import annotations

import concurrent.futures
import json
import time
from typing import Any

import jax
import numpy as np
from common import result_path, script_parser

from gmmil_jax import envs
from gmmil_jax.runs import environment_info

MUJOCO_TASKS = ("reacher", "halfcheetah", "hopper", "walker2d", "ant", "humanoid")
HORIZONS = (1, 20, 100)
# XLA's fast-compile preset (as in tests/test_envs_mujoco.py): ~40% less compile time,
# the same arithmetic up to float32 rounding, for both profiles alike.
FAST_COMPILE = {
    "xla_cpu_opt_preset": "CPU_OPT_PRESET_FAST_COMPILE",
    "xla_llvm_disable_expensive_passes": True,
}


def random_actions(task: envs.Env, key: jax.Array, length: int, batch: int) -> jax.Array:
    """Uniform actions ``[length, batch, action_dim]`` in the task's control range."""
    spec = task.spec
    return jax.random.uniform(
        key, (length, batch, spec.action_dim), minval=spec.action_low, maxval=spec.action_high
    )


def rollout_fn(task: envs.Env, compiler_options: dict | None = None):
    """Jitted ``(qpos [B, nq], qvel [B, nv], actions [T, B, A]) -> (obs [T, B, obs_dim],
    reward [T, B], done [T, B])`` of the raw task (no time limit, no reset)."""

    def roll(qpos, qvel, actions):
        state = jax.vmap(task.from_qpos_qvel)(qpos, qvel)

        def step(s, a):
            s = jax.vmap(task.step)(s, a)
            return s, (s.obs, s.reward, s.done)

        return jax.lax.scan(step, state, actions)[1]

    return jax.jit(roll, compiler_options=compiler_options)


def start_states(task: envs.Env, key: jax.Array, batch: int) -> tuple[jax.Array, jax.Array]:
    """``(qpos [B, nq], qvel [B, nv])`` from the task's reset distribution."""
    return jax.vmap(task.sample_qpos_qvel)(jax.random.split(key, batch))


def first_episode_returns(reward: np.ndarray, done: np.ndarray) -> np.ndarray:
    """``[B]``: the return of each copy's first episode, up to its first termination
    (included: v4 pays that step's reward) or the end of the rollout."""
    terminated_before = np.cumsum(done, axis=0) - done > 0  # [T, B]: ended at an earlier step
    return np.where(terminated_before, 0.0, reward).sum(axis=0)


def drift_summary(
    faithful: tuple[np.ndarray, ...],
    fast: tuple[np.ndarray, ...],
    horizons: tuple[int, ...] = HORIZONS,
) -> dict[str, Any]:
    """The drift figures (module docstring) of two rollouts ``(obs [T, B, D], reward [T, B],
    done [T, B])`` from the same states and actions."""
    obs_a, rew_a, done_a = (np.asarray(x, np.float64) for x in faithful)
    obs_b, rew_b, done_b = (np.asarray(x, np.float64) for x in fast)
    length = obs_a.shape[0]
    sigma = obs_a.reshape(-1, obs_a.shape[-1]).std(axis=0)
    sigma = np.maximum(sigma, 1e-3 * np.sqrt(np.mean(sigma**2)) + 1e-12)
    ended_a, ended_b = np.cumsum(done_a, axis=0) > 0, np.cumsum(done_b, axis=0) > 0
    rows = {}
    for h in horizons:
        if h > length:
            continue
        t = h - 1
        # running at step h in both: ended at no earlier step (step h may end it)
        running = np.ones(obs_a.shape[1], bool) if t == 0 else ~ended_a[t - 1] & ~ended_b[t - 1]
        n = int(running.sum())
        rel = (obs_b[t, running] - obs_a[t, running]) / sigma
        rows[str(h)] = dict(
            compared=n,
            obs_rel_rms=float(np.sqrt(np.mean(rel**2))) if n else None,
            obs_rel_max=float(np.abs(rel).max()) if n else None,
            reward_mean_abs_diff=float(np.abs(rew_b[t, running] - rew_a[t, running]).mean())
            if n
            else None,
            termination_disagreement=float(np.mean(ended_a[t] != ended_b[t])),
            terminated=dict(first=float(ended_a[t].mean()), second=float(ended_b[t].mean())),
        )
    ret_a, ret_b = first_episode_returns(rew_a, done_a), first_episode_returns(rew_b, done_b)
    se = float(np.sqrt(ret_a.var(ddof=1) / ret_a.size + ret_b.var(ddof=1) / ret_b.size))
    diff = float(ret_b.mean() - ret_a.mean())
    return dict(
        steps=rows,
        first_episode_return=dict(
            horizon=length,
            faithful_mean=float(ret_a.mean()),
            faithful_std=float(ret_a.std(ddof=1)),
            fast_mean=float(ret_b.mean()),
            fast_std=float(ret_b.std(ddof=1)),
            difference=diff,
            standard_error=se,
            z=diff / se if se > 0 else (0.0 if diff == 0 else float("inf")),
        ),
    )


def measure(
    task_name: str,
    num_envs: int,
    length: int,
    seed: int = 0,
    compiler_options: dict | None = FAST_COMPILE,
    nudge: float | None = 1e-6,
) -> dict[str, Any]:
    """Roll both profiles of ``task_name`` side by side; ``drift_summary`` plus settings,
    and (``nudge``) the faithful profile against itself from nudged start states."""
    tasks = {p: envs.make_raw(task_name, physics=p) for p in ("faithful", "fast")}
    k_state, k_act = jax.random.split(jax.random.PRNGKey(seed))
    qpos, qvel = start_states(tasks["faithful"], k_state, num_envs)
    actions = random_actions(tasks["faithful"], k_act, length, num_envs)

    def compile_one(task):  # XLA compiles outside the GIL: both profiles side by side
        t = time.perf_counter()
        compiled = rollout_fn(task, compiler_options).lower(qpos, qvel, actions).compile()
        return compiled, time.perf_counter() - t

    with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
        compiled = dict(zip(tasks, pool.map(compile_one, tasks.values())))
    out, timing = {}, {}
    for profile, (fn, t_compile) in compiled.items():
        t = time.perf_counter()
        out[profile] = jax.tree.map(np.asarray, fn(qpos, qvel, actions))
        timing[profile] = dict(compile_s=t_compile, run_s=time.perf_counter() - t)
    result = dict(
        task=task_name,
        num_envs=num_envs,
        length=length,
        seed=seed,
        settings={p: physics_settings(t) for p, t in tasks.items()},
        timing=timing,
        **drift_summary(out["faithful"], out["fast"]),
    )
    if nudge:
        # The chaos floor: faithful against itself from start states moved by U(±nudge).
        k_q, k_v = jax.random.split(jax.random.fold_in(k_state, 1))
        qpos_n = qpos + jax.random.uniform(k_q, qpos.shape, minval=-nudge, maxval=nudge)
        qvel_n = qvel + jax.random.uniform(k_v, qvel.shape, minval=-nudge, maxval=nudge)
        nudged = jax.tree.map(np.asarray, compiled["faithful"][0](qpos_n, qvel_n, actions))
        result["faithful_vs_nudged"] = dict(nudge=nudge, **drift_summary(out["faithful"], nudged))
    return result


def physics_settings(task: envs.Env) -> dict[str, Any]:
    """The model settings a profile sets, read back from the compiled model."""
    from mujoco import mjx

    m = task.mj_model
    return dict(
        solver=int(m.opt.solver),
        iterations=int(m.opt.iterations),
        ls_iterations=int(m.opt.ls_iterations),
        integrator=int(m.opt.integrator),
        timestep=float(m.opt.timestep),
        frame_skip=int(task.frame_skip),
        candidate_contacts=int(mjx.make_data(task.mjx_model)._impl.ncon),
    )


def main() -> None:
    p = script_parser(__doc__)
    p.add_argument("--env", nargs="+", default=list(MUJOCO_TASKS), help="tasks")
    p.add_argument("--num-envs", type=int, default=16, help="copies B rolled side by side")
    p.add_argument("--length", type=int, default=100, help="steps T")
    p.add_argument("--seed", type=int, default=0, help="start states and actions")
    args = p.parse_args()
    info = environment_info()
    path = result_path(args.out, "physics-drift", info)
    results = []
    for task in args.env:
        r = measure(task, args.num_envs, args.length, args.seed)
        results.append(r)
        path.write_text(
            json.dumps(dict(environment=info, args=vars(args), results=results), indent=2)
        )
        ret = r["first_episode_return"]
        steps = "  ".join(
            f"t={h}: obs {s['obs_rel_rms']:.2g}σ r {s['reward_mean_abs_diff']:.2g} "
            f"term {s['termination_disagreement']:.2f} (n={s['compared']})"
            if s["compared"]
            else f"t={h}: term {s['termination_disagreement']:.2f} (n=0)"
            for h, s in r["steps"].items()
        )
        floor = r.get("faithful_vs_nudged", {}).get("steps", {})
        if floor:
            steps += "  | nudged faithful: " + "  ".join(
                f"t={h}: obs {s['obs_rel_rms']:.2g}σ term {s['termination_disagreement']:.2f}"
                if s["compared"]
                else f"t={h}: term {s['termination_disagreement']:.2f}"
                for h, s in floor.items()
            )
        print(
            f"{task:<12} {steps}  return {ret['faithful_mean']:.1f} → {ret['fast_mean']:.1f} "
            f"(z {ret['z']:+.2f})  [compile {r['timing']['faithful']['compile_s']:.0f}/"
            f"{r['timing']['fast']['compile_s']:.0f} s]",
            flush=True,
        )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

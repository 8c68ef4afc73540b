"""Env steps/s of our batched MuJoCo tasks beside raw ``mjx.step`` (the simulator's ceiling).

    python benchmarks/env_throughput.py --env hopper humanoid --num-envs 1000 4000 8000

For each task and batch B, after compilation, times T steps under ``lax.scan`` with
uniformly random actions in the task's control range (a task's scans compile side by side
in threads, then run one at a time):

- ``ours``: ``envs.make(task, B).step`` — physics, observation, reward, termination,
  time limit and auto-reset, i.e. what the trainer's rollout calls;
- ``raw``: ``vmap`` of ``frame_skip`` × ``mjx.step`` on the same ``mjx.Model`` (same
  solver settings, same frame skip), ctrl set to the action and nothing else.

``ours / raw`` is the fraction of the simulator's ceiling the task wrapper keeps. One
JSON file per device under ``--out`` with device, versions, commit, compile times.

``--backend mjx mujoco`` times each (task, batch) on both physics backends
(``gmmil_jax.envs.engines``): on ``mujoco`` (MuJoCo's C engine called from the compiled
scan, one host call per batched step) ``ours`` is the same wrapped ``env.step`` scan and
the ceiling is bare ``mujoco.rollout.rollout`` on the same batch, the same start states
and thread count, all ``T × frame_skip`` physics steps in one call with the actions held
over each frame skip (``rollout_c``: nothing but the C engine's own threaded loop);
``mujoco_over_rollout`` is ours' fraction of it, ``mujoco_over_mjx`` the speed of the C
backend against MJX's ``ours`` at the same batch on the same machine. The C backend runs
with MuJoCo's profiling timer off (``cengine.c``); ``rollout_c_untimed`` is the same bare
rollout with it off too (``mjcb_time`` unset during the call), the stricter ceiling, and
``ours_over_raw_untimed`` / ``ours_over_raw_cpu_untimed`` ours' fraction of it. ``--mjx-length``
shortens MJX's scans (a MuJoCo task on MJX steps at tens to hundreds of steps/s on a CPU).

``--physics faithful fast`` times each (task, batch) under both physics profiles
(``gmmil_jax.envs.make(..., physics=...)``; default: faithful alone). A row's top-level
figures are those of the first profile named (``physics`` says which; what
``table.py`` and ``experiments/budget.py`` read), each further profile's figures are
under ``by_physics[<profile>]``, and ``<profile>_over_<first>`` holds its speed ratio at
the same batch (ours and raw; > 1: faster).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import ctypes
import json
import os
import time
from pathlib import Path

import jax
import mujoco
import numpy as np
from common import best_cpu_time, best_time, compile_timed, result_path, say
from mujoco import mjx, rollout

from gmmil_jax import envs
from gmmil_jax.runs import environment_info

MUJOCO_TASKS = ("reacher", "halfcheetah", "hopper", "walker2d", "ant", "humanoid")


def _random_actions(key: jax.Array, spec: envs.TaskSpec, batch: int) -> jax.Array:
    """Uniform actions ``[batch, action_dim]`` in the task's control range."""
    return jax.random.uniform(
        key, (batch, spec.action_dim), minval=spec.action_low, maxval=spec.action_high
    )


def build_task(
    task: str, num_envs: int, length: int, physics: str = "faithful", backend: str = "mjx"
) -> dict:
    """The two jitted scans of one (task, batch, physics profile) and their arguments
    (``backend="mujoco"``: ours and the bare ``mujoco.rollout`` ceiling)."""
    env = envs.make(task, num_envs=num_envs, physics=physics, backend=backend)
    raw_task = envs.make_raw(task, physics=physics, backend=backend)
    spec = env.spec

    @jax.jit
    def ours(state, key):
        def step(s, k):
            s = env.step(s, _random_actions(k, spec, num_envs))
            return s, s.reward.sum()

        return jax.lax.scan(step, state, jax.random.split(key, length))

    frame_skip = raw_task.frame_skip
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))  # eager: ~74 s on a GPU (ant)
    key = jax.random.PRNGKey(1)
    opt = raw_task.mj_model.opt
    common = dict(
        task=task,
        num_envs=num_envs,
        length=length,
        frame_skip=frame_skip,
        physics=physics,
        backend=backend,
        solver=str(opt.solver),
        iterations=int(opt.iterations),
        ls_iterations=int(opt.ls_iterations),
        ours=(ours, (state, key)),
    )
    if backend == "mujoco":
        return dict(common, raw=_bare_rollout(raw_task, state, key, num_envs, length))
    model = raw_task.mjx_model

    @jax.jit
    def raw(data, key):
        def one(d, a):
            d = d.replace(ctrl=a)
            return jax.lax.fori_loop(0, frame_skip, lambda _, d: mjx.step(model, d), d)

        def step(d, k):
            d = jax.vmap(one)(d, _random_actions(k, spec, num_envs))
            return d, d.qpos[:, 0].sum()

        return jax.lax.scan(step, data, jax.random.split(key, length))

    return dict(
        common,
        candidate_contacts=int(state.pipeline_state._impl.ncon),
        raw=(raw, (state.pipeline_state, key)),
    )


def _bare_rollout(raw_task, state, key, num_envs: int, length: int):
    """``(fn, args)``: ``mujoco.rollout`` of every copy for ``length × frame_skip`` physics
    steps in one call, from the batch's start states, on one ``MjData`` per core (as the
    C backend uses), actions uniform and held over each frame skip."""
    model, fs = raw_task.mj_model, raw_task.frame_skip
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    start = np.asarray(envs.engines.CEngine.state_vector(state.pipeline_state))
    start = start[:, : mujoco.mj_stateSize(model, full)].copy()  # FULLPHYSICS comes first
    actions = np.asarray(_random_actions(key, raw_task.spec, num_envs * length), np.float64)
    control = np.repeat(actions.reshape(num_envs, length, 1, -1), fs, axis=2)
    control = control.reshape(num_envs, length * fs, -1)
    datas = [mujoco.MjData(model) for _ in range(os.cpu_count() or 1)]

    def fn(start, control):
        return rollout.rollout(model, datas, start, control, persistent_pool=True)

    return fn, (start, control)


def _untimed(fn):
    """``fn`` with MuJoCo's profiling timer (``mjcb_time``, installed by the ``mujoco``
    Python bindings) unset during each call, as the C backend runs its batches."""
    root = Path(mujoco.__file__).parent
    lib = next(p for p in sorted(root.iterdir()) if p.name.startswith("libmujoco."))
    lib = ctypes.CDLL(str(lib))
    timer = ctypes.c_void_p.in_dll(lib, "mjcb_time")

    def run(*args):
        saved, timer.value = timer.value, None
        try:
            return fn(*args)
        finally:
            timer.value = saved

    return run


def compile_all(jobs: list[dict], threads: int, skip_raw_mjx: bool = False) -> None:
    """Compile every scan, ``threads`` at a time (XLA compiles outside the GIL)."""
    work = [
        (job, kind)
        for job in jobs
        for kind in ("ours", "raw")
        if not (skip_raw_mjx and kind == "raw" and job["backend"] == "mjx")
    ]

    def one(item):
        job, kind = item
        fn, args = job[kind]
        if job["backend"] == "mujoco" and kind == "raw":  # plain host code: nothing to compile
            job["raw_compiled"], job["raw_compile_s"] = fn, 0.0
            return
        job[kind + "_compiled"], job[kind + "_compile_s"] = compile_timed(fn, *args)
        say(
            f"  compiled {kind} {job['task']} B={job['num_envs']} {job['backend']} "
            f"{job['physics']} in {job[kind + '_compile_s']:.1f} s"
        )

    with concurrent.futures.ThreadPoolExecutor(max_workers=threads) as pool:
        list(pool.map(one, work))


def time_job(job: dict, repeats: int) -> dict:
    steps = job["num_envs"] * job["length"]
    t_ours = best_time(job["ours_compiled"], *job["ours"][1], repeats=repeats)
    if "raw_compiled" in job:
        t_raw = best_time(job["raw_compiled"], *job["raw"][1], repeats=repeats)
    else:  # --skip-raw-mjx
        t_raw, job["raw_compile_s"] = float("nan"), float("nan")
    raw_name = "rollout_c" if job["backend"] == "mujoco" else "raw_mjx"
    row = dict(
        task=job["task"],
        num_envs=job["num_envs"],
        steps_timed=steps,
        frame_skip=job["frame_skip"],
        physics=job["physics"],
        backend=job["backend"],
        solver=job["solver"],
        iterations=job["iterations"],
        ls_iterations=job["ls_iterations"],
        ours=dict(compile_s=job["ours_compile_s"], seconds=t_ours, steps_per_s=steps / t_ours),
        ours_over_raw=t_raw / t_ours,
    )
    row[raw_name] = dict(compile_s=job["raw_compile_s"], seconds=t_raw, steps_per_s=steps / t_raw)
    if job["backend"] == "mujoco":  # both host loops: their CPU time is the steadier measure
        c_ours = best_cpu_time(job["ours_compiled"], *job["ours"][1], repeats=repeats)
        c_raw = best_cpu_time(job["raw_compiled"], *job["raw"][1], repeats=repeats)
        row["ours"]["cpu_s"], row[raw_name]["cpu_s"] = c_ours, c_raw
        row["ours_over_raw_cpu"] = c_raw / c_ours
        untimed = _untimed(job["raw_compiled"])
        t_u = best_time(untimed, *job["raw"][1], repeats=repeats)
        c_u = best_cpu_time(untimed, *job["raw"][1], repeats=repeats)
        row["rollout_c_untimed"] = dict(seconds=t_u, steps_per_s=steps / t_u, cpu_s=c_u)
        row["ours_over_raw_untimed"] = t_u / t_ours
        row["ours_over_raw_cpu_untimed"] = c_u / c_ours
    if "candidate_contacts" in job:
        row["candidate_contacts"] = job["candidate_contacts"]
    return row


def merge_profiles(rows: list[dict]) -> dict:
    """One row of a (task, batch) from its rows per profile (the first one on top)."""
    first = dict(rows[0])
    for other in rows[1:]:
        if other.get("backend") != first.get("backend"):
            continue
        name = other["physics"]
        first.setdefault("by_physics", {})[name] = other
        first[f"{name}_over_{first['physics']}"] = dict(
            ours=first["ours"]["seconds"] / other["ours"]["seconds"],
            raw_mjx=first["raw_mjx"]["seconds"] / other["raw_mjx"]["seconds"],
        )
    return first


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--env", nargs="+", default=list(MUJOCO_TASKS), help="tasks")
    p.add_argument(
        "--num-envs", type=int, nargs="+", default=[1000, 4000, 8000], help="batch sizes"
    )
    p.add_argument("--length", type=int, default=100, help="steps T per timed scan")
    p.add_argument("--repeats", type=int, default=2, help="timed repeats (best kept)")
    p.add_argument("--compile-threads", type=int, default=6, help="scans compiled at once")
    p.add_argument(
        "--physics",
        nargs="+",
        default=["faithful"],
        choices=envs.PHYSICS_PROFILES,
        help="physics profiles timed side by side (the first one's figures head each row)",
    )
    p.add_argument(
        "--backend",
        nargs="+",
        default=["mjx"],
        choices=("mjx", "mujoco"),
        help="physics backends timed side by side: mjx (against raw mjx.step) and mujoco "
        "(the C engine, against bare mujoco.rollout); the first one's figures head each row",
    )
    p.add_argument(
        "--mjx-length", type=int, default=None, help="steps per timed MJX scan (default --length)"
    )
    p.add_argument(
        "--skip-raw-mjx",
        action="store_true",
        help="time MJX's ours only, not raw mjx.step (halves MJX's compile time on a CPU)",
    )
    p.add_argument("--out", default="benchmarks/results", help="output folder")
    args = p.parse_args()
    if args.backend != ["mjx"] and args.out == "benchmarks/results":
        stem = "env-throughput-backends"
    else:
        stem = "env-throughput"
    info = environment_info()
    path = result_path(args.out, stem, info)
    results = []
    for task in args.env:
        # One task at a time: its batch sizes and profiles compile side by side, then run
        # one by one.
        jobs = [
            build_task(
                task,
                b,
                args.length if backend == "mujoco" else (args.mjx_length or args.length),
                physics,
                backend,
            )
            for b in args.num_envs
            for backend in args.backend
            for physics in args.physics
        ]
        t = time.perf_counter()
        compile_all(jobs, args.compile_threads, args.skip_raw_mjx)
        print(
            f"{task}: compiled {2 * len(jobs)} scans in {time.perf_counter() - t:.1f} s", flush=True
        )
        for b in args.num_envs:
            timed = []
            for job in (j for j in jobs if j["num_envs"] == b):
                r = time_job(job, args.repeats)
                timed.append(r)
                raw_name = "rollout_c" if r["backend"] == "mujoco" else "raw_mjx"
                label = "bare mujoco.rollout" if r["backend"] == "mujoco" else "raw mjx.step"
                print(
                    f"{task:<12} B={r['num_envs']:<6} {r['backend']:<6} {r['physics']:<9} "
                    f"ours {r['ours']['steps_per_s']:>12,.0f} steps/s   "
                    f"{label} {r[raw_name]['steps_per_s']:>12,.0f} steps/s   "
                    f"ours/raw {r['ours_over_raw']:.2f}"
                    + (f" (CPU time {r['ours_over_raw_cpu']:.2f})   " if "ours_over_raw_cpu" in r else "   ")
                    + (
                        f"untimed rollout: ours/raw {r['ours_over_raw_untimed']:.2f} "
                        f"(CPU time {r['ours_over_raw_cpu_untimed']:.2f})   "
                        if "ours_over_raw_untimed" in r
                        else ""
                    )
                    + f"(compile {r['ours']['compile_s']:.1f} s / {r[raw_name]['compile_s']:.1f} s)",
                    flush=True,
                )
            row = merge_profiles(timed)
            by_backend = {r["backend"]: r for r in timed if r["physics"] == args.physics[0]}
            if len(by_backend) > 1:
                row["by_backend"] = by_backend
                if {"mjx", "mujoco"} <= set(by_backend):
                    c, m = by_backend["mujoco"], by_backend["mjx"]
                    row["mujoco_over_rollout"] = c["ours_over_raw"]
                    row["mujoco_over_rollout_cpu"] = c["ours_over_raw_cpu"]
                    row["mujoco_over_rollout_untimed"] = c["ours_over_raw_untimed"]
                    row["mujoco_over_rollout_cpu_untimed"] = c["ours_over_raw_cpu_untimed"]
                    row["mujoco_over_mjx"] = c["ours"]["steps_per_s"] / m["ours"]["steps_per_s"]
                    print(
                        f"{task:<12} B={b:<6} C backend: {row['mujoco_over_rollout']:.2f} of bare "
                        f"mujoco.rollout, {row['mujoco_over_mjx']:.1f}x MJX",
                        flush=True,
                    )
            for name in args.physics[1:]:
                ratio = row[f"{name}_over_{args.physics[0]}"]
                print(
                    f"{task:<12} B={b:<6} {name}/{args.physics[0]}: ours {ratio['ours']:.2f}×, "
                    f"raw {ratio['raw_mjx']:.2f}×",
                    flush=True,
                )
            results.append(row)
            # Written after every row, so that a cut run keeps what it measured.
            path.write_text(
                json.dumps(dict(environment=info, args=vars(args), results=results), indent=2)
            )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

"""Where one training iteration's time goes: rollout, cost (witness), GAE, TRPO, value fit.

    python benchmarks/profile_iteration.py --env cartpole --algo gmmil

Each phase of ``Trainer.iteration_one`` is jitted on its own for one run at the task's
preset (or ``--num-envs``/``--rollout-length``), compiled, then timed (best of
``--repeats``) on the same inputs; the whole compiled iteration is timed beside them,
so ``sum of phases / iteration`` shows what fusion saves. One JSON file under ``--out``
with device, versions and commit, written after every phase (a row cut short has
``complete: false`` and the phases it measured) and a progress line per phase.

A task whose expert is not shipped yet is profiled on a synthetic expert set of the
protocol's size (num_trajs × episode length / subsample pairs of Gaussian noise): the
timing depends only on the shapes. The JSON says which was used.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
from common import (
    best_time,
    compile_timed,
    expert_of_size,
    say,
    script_parser,
    write_result,
)

from gmmil_jax import data, envs, experts
from gmmil_jax.config import preset
from gmmil_jax.rollout import rollout
from gmmil_jax.runs import environment_info
from gmmil_jax.trainer import Trainer, _flatten_tb, seed_keys
from gmmil_jax.trpo import fit_value, gae, trpo_step, value_predict


def expert_for(config) -> tuple[data.ExpertData | None, str]:
    """The shipped expert input of ``config``, or a synthetic one of the protocol's shape."""
    if config.algo == "true-reward":
        return None, "none"
    try:
        return experts.expert_data_for(config), "shipped"
    except experts.ExpertError:
        m = config.num_trajs * envs.spec(config.env).max_episode_steps // (config.subsample or 1)
        return expert_of_size(config.env, m, config.num_seeds)


def profile(config, expert, repeats: int, report=None) -> dict:
    """``{phase: {compile_s, seconds}}``, ``init_s`` and ``sum_of_phases_over_iteration``.
    Each phase is compiled once, timed, then run once more for the next phase's input;
    ``report(phase, so_far)`` after each (the script's progress line and partial JSON)."""
    t = time.perf_counter()
    trainer = Trainer(config)
    state = jax.tree.map(lambda x: x[0], trainer.init(seed_keys(config), expert))
    out = {"init_s": time.perf_counter() - t}  # the trainer and its first state, compiles included
    say(f"  init: {out['init_s']:.1f} s")
    cfg, key = trainer.config, jax.random.PRNGKey(1)

    def do_rollout(s):
        return rollout(
            trainer.env,
            trainer.policy,
            s.policy_params,
            s.obs_stats,
            s.env_state,
            key,
            cfg.rollout_length,
        )

    def do_cost(s, b):
        return trainer.cost.reward(s.cost_state, b, jnp.ones_like(b.reward))[0]

    def do_gae(s, b, r):
        v = value_predict(trainer.value, s.value, s.obs_stats, b.obs)
        nv = value_predict(trainer.value, s.value, s.obs_stats, b.next_obs)
        return gae(r, v, nv, b.terminated, b.done, cfg.gamma, cfg.gae_lambda)

    def do_trpo(s, b, a):
        return trpo_step(
            trainer.policy,
            s.policy_params,
            s.obs_stats,
            _flatten_tb(b.obs),
            _flatten_tb(b.action),
            _flatten_tb(a),
            key,
            cfg.trpo,
            log_prob_behaviour=_flatten_tb(b.log_prob),
        )[0]

    def do_value(s, b, t):
        return fit_value(
            trainer.value, s.value, s.obs_stats, _flatten_tb(b.obs), _flatten_tb(t), key, cfg.value
        )[0]

    def measure(name, fn, *args):
        compiled, c = compile_timed(fn, *args)
        out[name] = dict(compile_s=c, seconds=best_time(compiled, *args, repeats=repeats))
        if report is not None:
            report(name, out)
        return compiled(*args)

    _, batch = measure("rollout", do_rollout, state)
    rewards = measure("cost", do_cost, state, batch)
    adv, targets = measure("gae", do_gae, state, batch, rewards)
    measure("trpo", do_trpo, state, batch, adv)
    measure("value_fit", do_value, state, batch, targets)
    measure("iteration", trainer.iteration_one, state)
    parts = sum(v["seconds"] for k, v in out.items() if isinstance(v, dict) and k != "iteration")
    out["sum_of_phases_over_iteration"] = parts / out["iteration"]["seconds"]
    return out


def main() -> None:
    p = script_parser(__doc__)
    p.add_argument("--env", nargs="+", default=["cartpole"])
    p.add_argument("--algo", default="gmmil")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--rollout-length", type=int, default=None)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument(
        "--backend",
        default=None,
        choices=envs.BACKENDS,
        help="physics backend of the MuJoCo tasks (default: the preset's, auto); when given, "
        "the JSON is profile-<algo>-<backend>-<device>.json",
    )
    args = p.parse_args()
    info = environment_info()
    stem = f"profile-{args.algo}" + (f"-{args.backend}" if args.backend else "")
    results = []  # written after every phase (partial rows: complete false)
    for task in args.env:
        over = {
            k: v
            for k, v in dict(
                num_envs=args.num_envs, rollout_length=args.rollout_length, backend=args.backend
            ).items()
            if v
        }
        config = preset(task, algo=args.algo, **over)
        expert, source = expert_for(config)
        row = dict(
            task=task,
            algo=args.algo,
            batch_size=config.batch_size,
            backend=envs.spec(task, backend=config.backend).backend,
            expert=source,
            expert_pairs=None if expert is None else int(expert.weights[0].sum()),
            complete=False,
            phases={},
        )
        results.append(row)
        say(f"{task} {args.algo} B={config.batch_size}: profiling ({source} expert)")

        def report(name, so_far, row=row):
            v = so_far[name]
            say(f"  {name}: compile {v['compile_s']:.1f} s, {1e3 * v['seconds']:.1f} ms")
            row["phases"] = dict(so_far)
            write_result(args.out, stem, info, args, quiet=True, results=results)

        r = profile(config, expert, args.repeats, report)
        row.update(phases=r, complete=True)
        it = r["iteration"]["seconds"]
        shares = "  ".join(
            f"{k} {1e3 * v['seconds']:.1f} ms ({v['seconds'] / it:.0%})"
            for k, v in r.items()
            if isinstance(v, dict) and k != "iteration"
        )
        print(f"{task} {args.algo} B={config.batch_size}: iteration {1e3 * it:.1f} ms = {shares}")
    write_result(args.out, stem, info, args, results=results)


if __name__ == "__main__":
    main()

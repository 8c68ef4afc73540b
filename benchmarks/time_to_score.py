"""Wall clock until a learner first reaches a normalised score (compile time apart).

    python benchmarks/time_to_score.py --env cartpole --algos gmmil gail --score 0.9

Trains one seed per algorithm with the task's preset, evaluating (``--eval-episodes``
fresh episodes) after every chunk of ``--chunk-size`` iterations, and records the first
chunk whose mean return reaches ``--score`` normalised (or ``--return``), scored on the
policy's mode (``--on mode``, as RESULTS.md's tables since issue 15) or on its samples
(``--on sampled``); the curve keeps both. Reported per algorithm: compile seconds,
training seconds and env steps until the target (evaluation time excluded, measured
apart), the return reached, and the device. One JSON file under ``--out``. Compare
against a peer's time measured on the same machine (issue: speed), as a ratio. Each
chunk's return is printed as it comes, so that a run cut at a limit shows where it stood.
"""

from __future__ import annotations

import time

import jax
from common import script_parser, write_result

from gmmil_jax import experts
from gmmil_jax.config import preset
from gmmil_jax.loop import Deadline, compile_ahead, run_chunks
from gmmil_jax.runs import environment_info
from gmmil_jax.trainer import Trainer, seed_keys


def time_to_target(config, target_return: float, max_iterations: int, on: str = "mode") -> dict:
    """Train ``config`` (one seed) until the evaluated mean return, of the policy's mode
    (``on="mode"``) or of its samples (``"sampled"``), reaches the target."""
    if on not in ("mode", "sampled"):
        raise ValueError(f"on must be 'mode' or 'sampled', not {on!r}")
    trainer = Trainer(config)
    expert = None if config.algo == "true-reward" else experts.expert_data_for(config)
    keys = seed_keys(config)

    def eval_keys(chunk: int, iteration: int) -> jax.Array:
        return jax.vmap(lambda k: jax.random.fold_in(k, 1000 + chunk))(keys)

    t0 = time.perf_counter()
    ahead = compile_ahead(trainer, keys, expert, eval_keys)  # the chunk beside init's compile
    state = trainer.init(keys, expert)
    init_s = time.perf_counter() - t0
    print(f"  {config.algo} init (its first rollout compiled and run): {init_s:.1f} s; the "
          "chunk and the evaluation compile beside it", flush=True)  # fmt: skip
    curve, reached = [], None

    def target(p):
        """The curve point of every chunk; True (stop) once the target is reached."""
        nonlocal reached
        sampled = float(p.eval_returns.mean())
        mode = float(p.eval_returns_deterministic.mean())
        ret = mode if on == "mode" else sampled
        curve.append(dict(iteration=p.iteration, train_s=p.train_s, eval_return=ret,
                          eval_return_sampled=sampled, eval_return_mode=mode))  # fmt: skip
        # each chunk's line, so that a run cut at a time limit still shows where it stood
        wall = time.perf_counter() - t0  # less train_s: init, compiles and evaluations
        print(f"  {config.algo} iteration {p.iteration}: {p.train_s:.1f} s of training "
              f"({wall:.1f} s since init began), return {mode:.1f} mode, {sampled:.1f} sampled "
              f"(target {target_return:.1f})", flush=True)  # fmt: skip
        if ret >= target_return:
            reached = dict(
                iteration=p.iteration, env_steps=p.iteration * config.batch_size, train_s=p.train_s
            )
            return True
        return False

    print(f"  {config.algo} waiting for a {trainer.chunk_size}-iteration chunk and the "
          "evaluation to compile, then training: a line per chunk", flush=True)  # fmt: skip
    loop = run_chunks(
        trainer,
        state,
        eval_keys=eval_keys,
        programs=ahead,
        deadlines=[Deadline.chunks(max_iterations // trainer.chunk_size)],
        hooks=[target],
        check_finite=False,
    )
    compile_s = init_s + loop.compile_s
    return dict(
        algo=config.algo,
        scored_on=on,
        compile_s=compile_s,
        eval_s=loop.eval_s,
        reached=reached,
        final_return=curve[-1]["eval_return"] if curve else None,
        curve=curve,
        total_wall_s=compile_s + loop.train_s + loop.eval_s,
    )


def main() -> None:
    p = script_parser(__doc__)
    p.add_argument("--env", default="cartpole")
    p.add_argument("--algos", nargs="+", default=["gmmil", "gail"])
    p.add_argument("--score", type=float, default=None, help="target normalised score")
    p.add_argument(
        "--return", dest="target_return", type=float, default=None, help="or a raw return"
    )
    p.add_argument("--num-trajs", type=int, default=4)
    p.add_argument("--chunk-size", type=int, default=5)
    p.add_argument("--max-iterations", type=int, default=300)
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--on", choices=("mode", "sampled"), default="mode",
                   help="score the policy's mode (the tables' figure) or its samples")
    args = p.parse_args()
    if (args.score is None) == (args.target_return is None):
        p.error("give exactly one of --score and --return")
    target = args.target_return
    if target is None:
        info = experts.load_expert(args.env).info
        lo, hi = info["random_return"]["mean"], info["eval_return"]["mean"]
        target = lo + args.score * (hi - lo)
    results = []
    for algo in args.algos:
        config = preset(
            args.env,
            algo=algo,
            num_trajs=args.num_trajs,
            chunk_size=args.chunk_size,
            iterations=args.max_iterations,
            eval_episodes=args.eval_episodes,
        )
        r = time_to_target(config, target, args.max_iterations, args.on)
        results.append(r)
        got = r["reached"]
        print(
            f"{args.env} {algo:<10} target {target:.1f} ({args.on}): "
            + (
                f"reached at iteration {got['iteration']} ({got['env_steps']:,} env steps) after "
                f"{got['train_s']:.1f} s of training"
                if got
                else f"not reached in {args.max_iterations} iterations (last {r['final_return']:.1f})"
            )
            + f"; compile {r['compile_s']:.1f} s, total wall {r['total_wall_s']:.1f} s",
            flush=True,
        )
    info = environment_info()
    stem = f"time-to-score-{args.env}"
    write_result(args.out, stem, info, args, target_return=target, results=results)


if __name__ == "__main__":
    main()

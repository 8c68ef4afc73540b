"""The chunk and the evaluation compiled one after the other, and side by side: a ratio.

    python benchmarks/compile_overlap.py --env hopper --backend mjx

``run_chunks`` compiles ``trainer.chunk`` and ``trainer.evaluate_modes`` before the first
chunk. Until session 33 one after the other (the evaluation at its first call); since then
side by side (``compile_chunk_and_evaluation``: the evaluation in a second thread, XLA
compiling without Python's lock). On an MJX task each program holds a physics step, so each
compiles for minutes on a GPU host's CPU; hopper's time to 0.9 on an H100 spent 217 s in
these two compiles against 113 s of training (session 33). This times both ways, each in a
fresh process of its own (a fresh process has no compiled program to reuse; XLA's persistent
cache is off here) and in alternating order, ``--repeats`` times, and reports the best of
each, the ratio, and the host's core count (two compiles side by side need two cores: on a
host busy with other work the ratio falls towards 1). One JSON file under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from common import say, script_parser, write_result

from gmmil_jax.runs import environment_info


def compile_once(args, side_by_side: bool) -> dict:
    """Seconds to compile the chunk and the evaluation of a GMMIL trainer for ``args.env``
    (one seed), ``{"compile_s"}``. Both are lowered from the shapes of the trainer's initial
    state (``jax.eval_shape``: no init is compiled or run; one device). ``--num-envs`` and
    ``--rollout-length`` (the protocol's where not given) change the batch, not the
    programs' structure."""
    import jax

    from gmmil_jax import experts
    from gmmil_jax.config import preset
    from gmmil_jax.loop.core import compile_chunk_and_evaluation
    from gmmil_jax.trainer import Trainer, seed_keys

    sizes = {k: v for k, v in (("num_envs", args.num_envs),
                               ("rollout_length", args.rollout_length)) if v}  # fmt: skip
    config = preset(args.env, algo="gmmil", num_trajs=args.num_trajs, backend=args.backend,
                    num_seeds=1, **sizes)  # fmt: skip
    trainer = Trainer(config)
    keys = seed_keys(config)
    state = jax.eval_shape(trainer._init, keys, experts.expert_data_for(config))
    eval_keys = jax.eval_shape(jax.vmap(lambda k: jax.random.fold_in(k, 1000)), keys)
    t = time.perf_counter()
    if side_by_side:
        compile_chunk_and_evaluation(trainer, state, eval_keys)
    else:
        trainer.chunk.lower(state).compile()
        trainer.evaluate_modes.lower(state, eval_keys).compile()
    return dict(compile_s=time.perf_counter() - t)


def in_fresh_process(args, side_by_side: bool) -> dict:
    """``compile_once`` in a new Python process (this script, ``--child``)."""
    argv = [sys.executable, __file__, "--child", "side" if side_by_side else "sequential",
            *sys.argv[1:]]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    done = subprocess.run(argv, capture_output=True, text=True, env=env)
    if done.returncode:
        raise SystemExit(f"the {argv[3]} compile failed:\n{done.stdout}\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = script_parser(__doc__)
    parser.add_argument("--env", default="hopper")
    parser.add_argument("--backend", default="auto", choices=["auto", "mjx", "mujoco"])
    parser.add_argument("--num-trajs", type=int, default=25)
    parser.add_argument("--num-envs", type=int, default=None)
    parser.add_argument("--rollout-length", type=int, default=None)
    parser.add_argument("--repeats", type=int, default=1, help="pairs of fresh processes")
    parser.add_argument("--child", choices=["side", "sequential"], help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(compile_once(args, args.child == "side")))
        return
    info = environment_info()
    runs = {"sequential": [], "side_by_side": []}
    for r in range(args.repeats):
        for side in (r % 2 == 1, r % 2 == 0):  # alternate which goes first
            name = "side_by_side" if side else "sequential"
            row = in_fresh_process(args, side)
            runs[name].append(row)
            say(f"  {name}: chunk and evaluation compiled in {row['compile_s']:.1f} s")
    best = {name: min(row["compile_s"] for row in rows) for name, rows in runs.items()}
    ratio = best["sequential"] / best["side_by_side"]
    say(f"{args.env} ({args.backend}): sequential {best['sequential']:.1f} s, side by side "
        f"{best['side_by_side']:.1f} s: {ratio:.2f}x on {os.cpu_count()} cores")  # fmt: skip
    write_result(args.out, f"compile-overlap-{args.env}", info, args, runs=runs, best_s=best,
                 ratio=ratio, cpu_count=os.cpu_count())  # fmt: skip


if __name__ == "__main__":
    main()

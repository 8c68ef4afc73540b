"""A trainer's start, its three compiles one after the other and side by side: ratios.

    python benchmarks/compile_overlap.py --env hopper --backend mjx

Before its first chunk a run compiles three programs: the trainer's init (its first rollout),
the chunk and the evaluation (``trainer.evaluate_modes``). On an MJX task each holds a
physics step and compiles for minutes on a GPU host's CPU: hopper's time to 0.9 on an H100
spent 95 s in init and 217 s in the other two against 113 s of training (session 33). Three
ways of starting, ``--modes``:

- ``sequential``: init, then the chunk, then the evaluation (until session 33);
- ``side``: init, then the chunk and the evaluation side by side (session 33's
  ``compile_chunk_and_evaluation``: the evaluation in a second thread, XLA compiling without
  Python's lock);
- ``ahead``: all three side by side (session 34's ``compile_ahead``: the chunk and the
  evaluation compiled from ``Trainer.state_shapes`` while init compiles and runs).

Each start is timed from before init to both programs compiled, in a fresh process of its
own (a fresh process has no compiled program to reuse; XLA's persistent cache is off here),
the modes in rotating order, ``--repeats`` times; the JSON under ``--out`` holds every time,
the best of each mode, each mode's ratio against the first, and the host's core count (side by
side needs cores to spare: on a host busy with other work the ratios fall towards 1).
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


MODES = ("sequential", "side", "ahead")


def start_once(args, mode: str) -> dict:
    """One start of a GMMIL trainer for ``args.env`` (one seed) the ``mode`` way (``MODES``):
    ``{"init_s", "start_s"}``, the seconds from before init to init's state, and to the chunk
    and the evaluation compiled. ``--num-envs`` and ``--rollout-length`` (the protocol's
    where not given) change the batch, not the programs' structure."""
    import jax

    from gmmil_jax import experts
    from gmmil_jax.config import preset
    from gmmil_jax.loop.core import compile_ahead, compile_chunk_and_evaluation
    from gmmil_jax.trainer import Trainer, seed_keys

    sizes = {k: v for k, v in (("num_envs", args.num_envs),
                               ("rollout_length", args.rollout_length)) if v}  # fmt: skip
    config = preset(args.env, algo="gmmil", num_trajs=args.num_trajs, backend=args.backend,
                    num_seeds=1, **sizes)  # fmt: skip
    trainer = Trainer(config)
    keys = seed_keys(config)
    expert = experts.expert_data_for(config)

    def eval_keys(chunk: int, iteration: int) -> jax.Array:
        return jax.vmap(lambda k: jax.random.fold_in(k, 1000 + chunk))(keys)

    t = time.perf_counter()
    ahead = compile_ahead(trainer, keys, expert, eval_keys) if mode == "ahead" else None
    state = jax.block_until_ready(trainer.init(keys, expert))
    init_s = time.perf_counter() - t
    if mode == "ahead":
        if ahead is None or not ahead.fits(state):
            raise SystemExit("the programs compiled ahead do not fit init's state")
        ahead.result()
    elif mode == "side":
        compile_chunk_and_evaluation(trainer, state, eval_keys(0, 0))
    else:
        trainer.chunk.lower(state).compile()
        trainer.evaluate_modes.lower(state, eval_keys(0, 0)).compile()
    return dict(init_s=init_s, start_s=time.perf_counter() - t)


def in_fresh_process(args, mode: str) -> dict:
    """``start_once`` in a new Python process (this script, ``--child``)."""
    argv = [sys.executable, __file__, "--child", mode, *sys.argv[1:]]
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    done = subprocess.run(argv, capture_output=True, text=True, env=env)
    if done.returncode:
        raise SystemExit(f"the {mode} start failed:\n{done.stdout}\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = script_parser(__doc__)
    parser.add_argument("--env", default="hopper")
    parser.add_argument("--backend", default="auto", choices=["auto", "mjx", "mujoco"])
    parser.add_argument("--num-trajs", type=int, default=25)
    parser.add_argument("--num-envs", type=int, default=None)
    parser.add_argument("--rollout-length", type=int, default=None)
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES),
                        help="the ways timed; ratios are against the first")  # fmt: skip
    parser.add_argument("--repeats", type=int, default=1, help="rounds of fresh processes")
    parser.add_argument("--child", choices=MODES, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(start_once(args, args.child)))
        return
    info = environment_info()
    runs = {mode: [] for mode in args.modes}
    for r in range(args.repeats):
        k = r % len(args.modes)
        for mode in args.modes[k:] + args.modes[:k]:  # rotate which goes first
            row = in_fresh_process(args, mode)
            runs[mode].append(row)
            say(f"  {mode}: init {row['init_s']:.1f} s, both programs compiled at "
                f"{row['start_s']:.1f} s")  # fmt: skip
    best = {mode: min(row["start_s"] for row in rows) for mode, rows in runs.items()}
    first = args.modes[0]
    ratios = {mode: best[first] / best[mode] for mode in args.modes}
    say(f"{args.env} ({args.backend}), {os.cpu_count()} cores: " + ", ".join(
        f"{mode} {best[mode]:.1f} s ({ratios[mode]:.2f}x)" for mode in args.modes))  # fmt: skip
    write_result(args.out, f"compile-start-{args.env}", info, args, runs=runs, best_s=best,
                 ratios=ratios, cpu_count=os.cpu_count())  # fmt: skip


if __name__ == "__main__":
    main()

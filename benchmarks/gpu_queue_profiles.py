"""The accelerator queue's item sizes (``gpu_queue.py``): ``profile("gpu" | "toy", work)``.

``gpu``: the MuJoCo experts, benchmarks, sweeps and runs at accelerator sizes, each
narrowed by its environment knob (``QUEUE_EXPERTS``, ``QUEUE_BENCH``, ``QUEUE_SWEEPS``,
``QUEUE_PLATEAU``, ``QUEUE_CLASSIC``, ``EXPERT_SEEDS``, ``EXPERT_MINUTES``); ``toy``: the
same items at toy sizes on classic control (the CPU dry run, tests/test_gpu_queue.py).
"""

from __future__ import annotations

import os
from pathlib import Path

# Issue 16's targets: 0.9 × GAIL's expert return (reacher: −4.5), the numbers of
# gmmil_jax.experts.expert_target written out: the driver imports nothing of the package
# (tests/test_experts.py checks that the two agree)
TARGETS = dict(
    hopper=0.9 * 3571.38, walker2d=0.9 * 6717.08, halfcheetah=0.9 * 4463.46,
    ant=0.9 * 4228.37, humanoid=0.9 * 9575.40, reacher=-4.5,
)  # fmt: skip
MUJOCO = ("hopper", "halfcheetah", "walker2d", "reacher", "ant", "humanoid")
FIG1_ALGOS = ("gmmil", "gail", "gail-ent", "fem", "gtal", "bc")


def profile(name: str, work: Path) -> dict:
    """The items' sizes: the accelerator's, or the CPU dry run's toy ones."""
    bench = work / "bench"
    if name == "gpu":
        return dict(
            expert_tasks=os.environ.get("QUEUE_EXPERTS", " ".join(MUJOCO)).split(),
            # 5-iteration chunks: humanoid's first 25-iteration chunk (compile included) did not
            # end inside 7 minutes (15 Dec, five experts sharing an H200) nor 1.3 (17 Dec, alone)
            expert_args=["--num-seeds", os.environ.get("EXPERT_SEEDS", "3"), "--chunk-size", "5"],
            expert_minutes=float(os.environ.get("EXPERT_MINUTES", "9")),
            expert_min_minutes=3.0,  # less cannot compile, train a chunk, evaluate and save
            demos=lambda task: 240 if task == "humanoid" else 25,
            mem=lambda task: "0.3" if task == "humanoid" else "0.12",
            targets=TARGETS,
            # One item per task (name "<family>.<task>", QUEUE_BENCH takes either): hopper's 8
            # env scans alone compiled in 104 s on an H200, and six tasks in one 240-second
            # item were cut with nothing written (session 23); one task's 8 scans were cut at
            # 200 s, and the profile and trainer items at 200 and 240 s, all with nothing
            # written (session 25). So: the trainer's batch only (4 scans), longer limits, and
            # scripts that print each compile and write after each measurement.
            # Session 28 (H100): ant's item took 244 s, ~74 of them an eager reset before its
            # first compile (now jitted); humanoid's was cut at 300 s after 121 s of compiles,
            # its faithful scans still to time (so 20 steps, not 50); throughput.hopper was cut
            # at 300 s inside its first row (rollout 112 s, then the trainer's init and chunk).
            # Session 29 (H200): profile-gmmil.humanoid was cut at 360 s after generating its
            # 240 demonstrations (190 s, ~0.4 GB, too large to carry) and the trainer's init
            # (103 s); throughput.humanoid at the 408 s the budget left it (rollout 106 s).
            # Humanoid's profiles get 600 s; the demonstrations are cached for later items.
            # Session 33: the demonstrations come from the C engine (host callbacks), 42 s.
            # throughput.humanoid was cut inside its B = 1,000 row in four holds (sessions 29,
            # 31, 32, 33: rollout compiles 65-132 s): --resume keeps a timed rollout for the
            # next hold on the same card, which then times only the iteration.
            bench=[
                *((f"env-throughput.{task}", 420 if task == "humanoid" else 300,
                   ["benchmarks/env_throughput.py", "--env", task, "--num-envs", "1000",
                    "--length", "20" if task == "humanoid" else "50", "--physics", "faithful",
                    "fast", "--out", str(bench / "env" / task)]) for task in MUJOCO),
                ("witness", 120, ["benchmarks/witness.py", "--m", "12000", "--block", "2048",
                 "4096", "8192", "--rff-features", "1024", "--out", str(bench)]),
                ("witness-d14", 60, ["benchmarks/witness.py", "--m", "1250", "--d", "14",
                 "--block", "2048", "8192", "--rff-features", "1024", "--out",
                 str(bench / "d14")]),
                *((f"throughput.{task}", 540, ["benchmarks/throughput.py", "--env", task,
                   "--num-envs", "1000", "4000", "--rollout-length", "50", "--chunk", "2",
                   "--repeats", "2", "--resume", "--out", str(bench / "trainer" / task)])
                  for task in ("hopper", "humanoid")),
                *((f"profile-{algo}.{task}", 600 if task == "humanoid" else 360,
                   ["benchmarks/profile_iteration.py", "--env",
                   task, "--algo", algo, "--out", str(bench / f"profile-{algo}" / task)])
                  for algo in ("gmmil", "gail") for task in ("hopper", "humanoid")),
                # Issue 19's "GMMIL hopper to 0.9 normalised in ≤ 3 minutes": one seed from 25
                # trajectories, scored on the mode as the tables are, compile apart. Session 32
                # (H100) was cut at 540 s after 10 iterations: init 48 s, compiles ~107 s, 3.75 s
                # an iteration, and ~105 s per evaluation pair (two 1,000-step scans; since then
                # a while loop to the longest episode, the pair stepped together). The CPU's
                # curve from 25 first reaches 0.9 at 25-30 iterations: ~600 s at the new rates.
                ("time-to-score.hopper", 600, ["benchmarks/time_to_score.py", "--env", "hopper",
                 "--algos", "gmmil", "--score", "0.9", "--on", "mode", "--num-trajs", "25",
                 "--chunk-size", "5", "--max-iterations", "100", "--out",
                 str(bench / "tts" / "hopper")]),
                # Session 33 (H100): hopper's time to 0.9 spent 95 s in init and 217 s compiling
                # the chunk and the evaluation against 113 s of training; since session 34 the
                # three compile side by side (compile_ahead). Session 34's hold timed the
                # chunk and the evaluation one after the other (151 s, init apart) and was cut;
                # this times session 33's start against session 34's in fresh processes.
                ("compile-overlap.hopper", 480, ["benchmarks/compile_overlap.py", "--env",
                 "hopper", "--modes", "side", "ahead", "--out",
                 str(bench / "compile" / "hopper")]),
            ],  # fmt: skip
            bench_steps=os.environ.get(
                "QUEUE_BENCH", "env-throughput witness witness-d14 throughput profile-gmmil "
                "profile-gail time-to-score compile-overlap"
            ).split(),  # a short hold: e.g. QUEUE_BENCH=witness
            sweep_tasks=os.environ.get(
                "QUEUE_SWEEPS", "hopper halfcheetah walker2d ant reacher humanoid"
            ).split(),
            # light checkpoints: a 12-run MuJoCo sweep's full one (19 MiB packed, mostly the
            # environments) cannot come back, so a sweep cut at a hold's end restarted from 0
            # session 28: hopper's 12-run sweep given 223 s was killed before its first
            # 25-iteration chunk ended (session 23, H200: init and compile ~64 s, a chunk 214 s)
            sweep_min_s=420,
            sweep_args=[
                "--seeds", "3", "--light-checkpoints",
                "--plateau", *os.environ.get("QUEUE_PLATEAU", "5 0.02").split(),
            ],  # fmt: skip
            classic=(
                os.environ.get("QUEUE_CLASSIC", "cartpole acrobot mountaincar").split(),
                ["--seeds", "7", "--algos",
                 *os.environ.get("QUEUE_CLASSIC_ALGOS", "gmmil gail gail-ent fem gtal").split()],
            ),  # fmt: skip
            fig2=("hopper", ["--sizes", "25", "--algos", "gail-lr0.001", "gail-lr0.1"]),
            fig4=(("hopper", "halfcheetah"), ["--algos", "gmmil-is", "gail-is"]),
            peer=True,
            headline=("humanoid", ["--algo", "gmmil", "--num-trajs", "240"], 25.0,
                      TARGETS["humanoid"]),  # fmt: skip
        )
    if name == "toy":  # classic control, a few iterations: every path, in minutes on a CPU
        small = ["--config", "num_envs=4", "rollout_length=20", "eval_episodes=2"]
        bench_steps = os.environ.get("QUEUE_TOY_BENCH", "witness throughput profile-gmmil")
        algos = os.environ.get("QUEUE_TOY_ALGOS", "gmmil bc").split()
        return dict(
            expert_tasks=os.environ.get("QUEUE_EXPERTS", "cartpole").split(),
            expert_args=["--num-seeds", "1", "--iterations", "2", "--num-envs", "4",
                         "--rollout-length", "20", "--eval-episodes", "2",
                         "--random-episodes", "2"],  # fmt: skip
            expert_minutes=5.0,
            expert_min_minutes=1.0,
            demos=lambda task: 3,
            mem=lambda task: "0.1",
            targets=dict(cartpole=1e9),  # never reached: every hold continues it
            bench=[
                ("env-throughput", 300, ["benchmarks/env_throughput.py", "--env", "reacher",
                 "--num-envs", "2", "--length", "2", "--repeats", "1", "--out", str(bench)]),
                ("witness", 120, ["benchmarks/witness.py", "--n", "256", "--m", "64", "--d", "8",
                 "--block", "64", "--ceiling-size", "256", "--rff-features", "16",
                 "--repeats", "1", "--out", str(bench)]),
                ("throughput", 120, ["benchmarks/throughput.py", "--env", "cartpole",
                 "--num-envs", "4", "--rollout-length", "10", "--chunk", "1", "--repeats", "1",
                 "--resume", "--out", str(bench)]),
                ("profile-gmmil", 120, ["benchmarks/profile_iteration.py", "--env", "cartpole",
                 "--algo", "gmmil", "--num-envs", "4", "--rollout-length", "10",
                 "--repeats", "1", "--out", str(bench)]),
            ],  # fmt: skip
            bench_steps=bench_steps.split(),
            sweep_tasks=["cartpole"],
            sweep_min_s=120,
            sweep_args=["--seeds", "1", "--sizes", "1", "--iterations", "2", "--chunk-size",
                        "1", "--light-checkpoints", *small, "--algos", *algos],  # fmt: skip
            classic=(["cartpole"], ["--seeds", "1", "--sizes", "1", "--iterations", "2",
                                    "--chunk-size", "1", *small, "--algos", "fem"]),
            fig2=None,
            fig4=None,
            peer=False,
            headline=("cartpole", ["--algo", "gmmil", "--num-trajs", "4", "--iterations", "2",
                                   "--chunk-size", "1", "--num-envs", "4", "--rollout-length",
                                   "20", "--eval-episodes", "2"], 2.0, None),  # fmt: skip
        )
    raise SystemExit(f"unknown QUEUE_PROFILE {name!r} (gpu or toy)")

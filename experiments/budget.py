"""Device-time budget of the paper's reproduction, from measured throughput.

    python experiments/budget.py benchmarks/results/env-throughput-*-gpu-*.json \
        benchmarks/results/throughput-*-gpu-*.json benchmarks/results/witness-gpu-*.json

Per task, one algorithm's sweep trains R = sizes × seeds runs of ``iterations`` ×
50,000 env steps (hyperparameters.md). Its time is estimated as

    env   = R · iterations · 50,000 / (the fastest measured env steps/s)
    witness (GMMIL only) = R · iterations · N(N+M) / (kernel pairs/s measured)

with N = 50,000 policy pairs and M = the largest dataset's subsampled expert pairs.
The rate is the faster of the bare env loop (``env_throughput.py``) and, where measured, the
whole training iteration (``throughput.py``: rollout, GAE, TRPO and value fit, no cost
learner), whose larger batches come closer to a sweep's; each row names its source. Where
only the env loop is measured, TRPO, GAE and value fits are not in it (on hopper they cost
5% of an iteration: 0.95 of the rollout alone at 1,000 and 4,000 envs); the witness rate
is the slowest measured (humanoid's 393 dimensions), which overstates it for smaller tasks.
A sweep steps R × 1,000 environments at once: where the rate was measured at a smaller
batch (a GPU not yet full), the sweep runs faster than that rate and the row is an upper
estimate, not a floor (hopper on an H200: 16,412 steps/s at 1,000 environments, ~70,000
in a 12-run sweep, its evaluations and compile included). Each row says which. Prints a
markdown table for RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from table import env_results  # noqa: E402  (the benchmark files' reader, pure Python)

# task: (sizes, iterations, subsample)  [hyperparameters.md]
PROTOCOL = {
    "reacher": ([4, 11, 18], 200, 1, 50),
    "hopper": ([4, 11, 18, 25], 500, 20, 1000),
    "walker2d": ([4, 11, 18, 25], 500, 20, 1000),
    "halfcheetah": ([4, 11, 18, 25], 500, 20, 1000),
    "ant": ([4, 11, 18, 25], 500, 20, 1000),
    "humanoid": ([80, 160, 240], 1500, 20, 1000),
}
BATCH = 50_000
ENVS_PER_RUN = 1_000  # the protocol's 50,000 steps per iteration as 1,000 envs × 50 steps
# Trained algorithms per task sweep: GMMIL (+witness) and the env-bound others
# (GAIL λ=0 and 1e-3, FEM, GTAL), Fig. 4's two IS runs at one size, Fig. 2's 4 rates at one.
OTHERS_FULL = 4


def steps_per_s(files: list[dict]) -> dict[str, tuple[int, float, str, str]]:
    """Fastest measured (batch, steps/s, device, source) per task, where source is ``env``
    (our task wrapper's bare loop, ``env_throughput.py``) or ``iteration`` (a whole
    training iteration, ``throughput.py``)."""
    best: dict[str, tuple[int, float, str, str]] = {}
    for f in files:
        for r, env in env_results(f):
            rates = [(src, r[key]["steps_per_s"]) for src, key in
                     (("env", "ours"), ("iteration", "iteration")) if key in r]
            for source, rate in rates:
                prev = best.get(r["task"])
                if prev is None or rate > prev[1]:
                    best[r["task"]] = (r["num_envs"], rate, env.get("device") or "?", source)
    return best


def pairs_per_s(files: list[dict]) -> float | None:
    """The witness's measured kernel pairs/s at the trainer's default precision."""
    rates = [
        r["pairs_per_s"]
        for f in files
        for r in f.get("results", [])
        if r.get("precision") == "highest" and "pairs_per_s" in r
    ]
    return min(rates) if rates else None


def bound(measured_batch: int, runs: int) -> str:
    """What a row's time is: ``floor`` when its rate was measured at the sweep's batch
    (``runs`` × 1,000 environments) or above, ``upper estimate`` when below (the sweep's
    larger batch runs faster than the rate used)."""
    return "floor" if measured_batch >= runs * ENVS_PER_RUN else "upper estimate"


def budget(task: str, env_rate: float, witness_rate: float | None, seeds: int) -> dict:
    sizes, iters, sub, horizon = PROTOCOL[task]
    runs = len(sizes) * seeds
    m = max(sizes) * horizon // sub
    env_s = runs * iters * BATCH / env_rate
    wit_s = runs * iters * BATCH * (BATCH + m) / witness_rate if witness_rate else float("nan")
    one_size = iters * BATCH / env_rate * seeds  # one dataset size, all seeds
    total = (env_s + wit_s) + OTHERS_FULL * env_s + 2 * one_size + wit_s / len(sizes) + 4 * one_size
    return dict(
        task=task,
        runs=runs,
        env_steps=runs * iters * BATCH,
        env_s=env_s,
        witness_s=wit_s,
        total_s=total,
    )


def _minutes(seconds: float, fmt: str) -> str:
    """``seconds`` as minutes, or "–" where the witness was not measured (NaN)."""
    return "–" if seconds != seconds else f"{seconds / 60:{fmt}} min"


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("files", nargs="+", help="env-throughput, throughput and witness JSON files")
    p.add_argument("--seeds", type=int, default=3)
    args = p.parse_args()
    loaded = [json.loads(Path(f).read_text()) for f in args.files]
    env = steps_per_s(loaded)
    wit = pairs_per_s(loaded)
    print(
        f"witness: {wit:.3g} kernel pairs/s"
        if wit
        else "witness: not measured (GMMIL column blank)"
    )
    print(
        "\n| task | runs | env steps per algorithm | env steps/s (source, batch, device) "
        "| sweep batch "
        "| GMMIL env + witness | whole task sweep |"
    )
    print("|---|---|---|---|---|---|---|")
    grand = 0.0
    kinds: set[str] = set()
    for task in PROTOCOL:
        if task not in env:
            print(f"| {task} | – | – | not measured | – | – | – |")
            continue
        batch, rate, device, source = env[task]
        b = budget(task, rate, wit, args.seeds)
        kind = bound(batch, b["runs"])
        kinds.add(kind)
        grand += b["total_s"]
        print(
            f"| {task} | {b['runs']} | {b['env_steps'] / 1e6:.0f}M "
            f"| {rate:,.0f} ({source}, {batch}, {device}) | {b['runs'] * ENVS_PER_RUN:,} "
            f"| {_minutes(b['env_s'] + b['witness_s'], '.1f')} "
            f"| {_minutes(b['total_s'], '.0f')} ({kind}) |"
        )
    if kinds:
        kind = " and ".join(sorted(kinds))
        hours = "– (no witness rate)" if grand != grand else f"{grand / 3600:.1f} device-hours"
        print(f"\nAll measured tasks: {hours} ({kind}).")


if __name__ == "__main__":
    main()

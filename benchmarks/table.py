"""Markdown tables of the headline figures in benchmarks/results/*.json.

    python benchmarks/table.py [FOLDER]        # default: benchmarks/results

One table per kind of result file (by name, ``<name>-<platform>-<device>.json``), one
row per device and setting, the device and commit of each file beside its figures:

- ``env-throughput-*``: env steps/s of our task wrapper beside raw ``mjx.step`` (the
  simulator's ceiling), largest batch per task;
- ``throughput-*``: env steps/s of the whole training iteration beside the rollout
  alone, per task and batch;
- ``witness-*``: the witness's FLOP/s as a fraction of the same device's matmul rate,
  per precision and expert-set size;
- ``profile-*``: one iteration's time and its split over rollout, cost, GAE, TRPO and
  the value fit;
- ``time-to-score-*``: training seconds (compile apart) and env steps to the target;
- ``peer-imitation-*``: the peer's (``imitation``'s GAIL) training seconds and env steps
  to the same target return, per seed (``benchmarks/peer_imitation.py``);
- ``scaling-*``: the log-log slopes of iteration time against N, M and R, beside the
  work model's (R·N·(N+M) for GMMIL, R·N otherwise).

Files of other names are listed as skipped; a file that does not parse is reported and
skipped, never fatal.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Callable

Row = list[Any]


def _where(doc: dict) -> str:
    return _device_at(doc.get("environment", {}))


def _device_at(env: dict) -> str:
    return f"{env.get('device') or '?'} @{env.get('commit') or '?'}"


def _fmt(x: Any) -> str:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return "–" if x is None else str(x)
    if x != x:  # NaN
        return "–"
    if abs(x) >= 1000:
        return f"{x:,.0f}"
    if isinstance(x, int):
        return str(x)
    return f"{x:.3g}" if abs(x) < 10 else f"{x:.1f}"


def env_results(doc: dict) -> list[tuple[dict, dict]]:
    """The result rows of one ``env_throughput.py`` or ``throughput.py`` file (experiments/
    budget.py reads both through this), each with the environment it was measured in: its
    ``results`` with the file's, then those of its ``runs`` (a list of calls or a dict of
    named ones) with the run's own where it has one (a file that gathers several calls keeps
    theirs there, none at its top)."""
    top = doc.get("environment", {})
    results = [(r, top) for r in doc.get("results", [])]
    runs = doc.get("runs", [])
    for run in runs.values() if isinstance(runs, dict) else runs:
        results += [(r, run.get("environment", top)) for r in run.get("results", [])]
    return results


def env_throughput_rows(doc: dict) -> list[Row]:
    """Per task, backend and physics profile, its largest batch: ours, the simulator's own
    loop (raw ``mjx.step`` for MJX, ``mujoco.rollout`` for the C engine), ours/raw.

    A result's other physics profiles sit in its ``by_physics``."""
    results = env_results(doc)
    results += [(o, env) for r, env in results for o in r.get("by_physics", {}).values()]
    best: dict[tuple, tuple[dict, dict]] = {}
    for r, env in results:
        key = (r["task"], r.get("backend", "mjx"), r.get("physics", "faithful"))
        if key not in best or r["num_envs"] > best[key][0]["num_envs"]:
            best[key] = (r, env)
    return [
        [
            *key,
            r["num_envs"],
            r["ours"]["steps_per_s"],
            (r.get("raw_mjx") or r["rollout_c"])["steps_per_s"],
            r["ours_over_raw"],
            _device_at(env),
        ]
        for key, (r, env) in best.items()
    ]


def throughput_rows(doc: dict) -> list[Row]:
    return [
        [
            r["task"],
            r["num_envs"],
            r["rollout"]["steps_per_s"],
            r["iteration"]["steps_per_s"],
            r["iteration_over_rollout"],
            _where(doc),
        ]
        for r in doc.get("results", [])
    ]


def witness_rows(doc: dict) -> list[Row]:
    return [
        [
            r["n"],
            r["m"],
            r["d"],
            r["precision"],
            r["pairs_per_s"],
            r["flops_per_s"] / 1e12,
            r["ceiling_flops_per_s"] / 1e12,
            f"{100 * r['fraction_of_ceiling']:.0f}%",
            _where(doc),
        ]
        for r in doc.get("results", [])
        if "precision" in r
    ]


PHASES = ("rollout", "cost", "gae", "trpo", "value_fit")


def profile_rows(doc: dict) -> list[Row]:
    rows = []
    for r in doc.get("results", []):
        ph = r["phases"]
        if "iteration" not in ph:  # cut before the whole iteration was timed (complete: false)
            continue
        it = ph["iteration"]["seconds"]
        shares = [f"{100 * ph[k]['seconds'] / it:.0f}%" if k in ph else "–" for k in PHASES]
        expert = r.get("expert", "shipped")  # files before synthetic sets were all shipped
        rows.append([r["task"], r["algo"], r["batch_size"], expert, 1e3 * it, *shares, _where(doc)])
    return rows


def time_to_score_rows(doc: dict) -> list[Row]:
    task = doc.get("args", {}).get("env", "?")
    rows = []
    for r in doc.get("results", []):
        got = r.get("reached") or {}
        rows.append(
            [
                task,
                r["algo"],
                doc.get("target_return"),
                r.get("scored_on", "sampled"),  # files before --on were scored on samples
                got.get("iteration", "not reached"),
                got.get("env_steps"),
                got.get("train_s"),
                r["compile_s"],
                _where(doc),
            ]
        )
    return rows


def peer_rows(doc: dict) -> list[Row]:
    """Per seed of a peer run: training seconds and env steps to the target (or "not reached")."""
    env = doc.get("environment", {})
    threads = env.get("torch_threads")
    where = env.get("torch_device", "?") + (f", {threads} threads" if threads else "")
    rows = []
    for r in doc.get("seeds", []):
        got = r.get("reached") or {}
        rows.append(
            [
                doc.get("task", "?"),
                doc.get("peer", "?"),
                r["seed"],
                doc.get("target_return"),
                got.get("env_steps", "not reached"),
                got.get("train_s"),
                where,
                _where(doc),
            ]
        )
    return rows


def scaling_rows(doc: dict) -> list[Row]:
    sweeps, fits = doc.get("sweeps", {}), doc.get("fits", {})
    algos = sorted({a for s in sweeps.values() for a in s})
    rows = []
    for algo in algos:

        def slope(sweep: str) -> str:
            s = sweeps.get(sweep, {}).get(algo)
            return "–" if s is None else f"{s['slope']:.2f} ({s['model_slope']:.2f})"

        n = sweeps.get("n", {}).get(algo)
        last = f"{n['ratios'][-1]['measured']:.1f} ({n['ratios'][-1]['model']:.1f})" if n else "–"
        span = f"{n['sizes'][0]}→{n['sizes'][-1]}" if n else "–"
        share = "–"
        fit = fits.get(algo)
        if fit and fit["per_kernel_eval_s"]:
            big = max(fit["points"], key=lambda q: (q["runs"] == 1, q["n"], q["m"]))
            share = f"{100 * big['quadratic_share']:.0f}% at N={big['n']}, M={big['m']}"
        rows.append(
            [
                doc.get("task", "?"),
                algo,
                span,
                slope("n"),
                last,
                slope("m"),
                slope("runs"),
                share,
                _where(doc),
            ]
        )
    return rows


# name prefix → (title, headers, rows); "env-throughput" is tried before "throughput".
KINDS: dict[str, tuple[str, list[str], Callable[[dict], list[Row]]]] = {
    "env-throughput": (
        "Env steps/s: our task wrapper vs the simulator's own loop (raw mjx.step; "
        "mujoco.rollout for the C engine)",
        ["task", "backend", "physics", "B", "ours steps/s", "raw steps/s", "ours/raw",
         "device @commit"],  # fmt: skip
        env_throughput_rows,
    ),
    "throughput": (
        "Training iteration vs rollout alone (env steps/s)",
        [
            "task",
            "B",
            "rollout steps/s",
            "iteration steps/s",
            "iteration/rollout",
            "device @commit",
        ],
        throughput_rows,
    ),
    "witness": (
        "Witness vs the device's matmul ceiling",
        [
            "N",
            "M",
            "D",
            "precision",
            "pairs/s",
            "TFLOP/s",
            "ceiling TFLOP/s",
            "of ceiling",
            "device @commit",
        ],
        witness_rows,
    ),
    "profile": (
        "One iteration and its split",
        ["task", "algo", "batch", "expert", "iteration ms", *PHASES, "device @commit"],
        profile_rows,
    ),
    "time-to-score": (
        "Time to score (one seed, compile apart)",
        [
            "task",
            "algo",
            "target",
            "on",
            "iteration",
            "env steps",
            "train s",
            "compile s",
            "device @commit",
        ],
        time_to_score_rows,
    ),
    "peer-imitation": (
        "Peer: imitation's GAIL, time to the same target (training seconds only)",
        [
            "task",
            "peer",
            "seed",
            "target",
            "env steps",
            "train s",
            "torch",
            "device @commit",
        ],
        peer_rows,
    ),
    "scaling": (
        "Scaling: log-log slope of iteration time, measured (work model)",
        [
            "task",
            "algo",
            "N range",
            "slope in N",
            "t ratio last/first N",
            "slope in M",
            "slope in R",
            "N(N+M) term (fit)",
            "device @commit",
        ],
        scaling_rows,
    ),
}


def kind_of(path: Path) -> str | None:
    """The KINDS key a result file's name starts with (None: not a benchmark result)."""
    for kind in KINDS:
        if path.name.startswith(kind + "-") and path.suffix == ".json":
            return kind
    return None


def collect(folder: str | Path) -> tuple[dict[str, list[Row]], list[str]]:
    """Rows per kind from every ``*.json`` in ``folder``, and notes on files skipped."""
    rows: dict[str, list[Row]] = {k: [] for k in KINDS}
    notes = []
    for path in sorted(Path(folder).glob("*.json")):
        kind = kind_of(path)
        if kind is None:
            notes.append(f"{path.name}: not a known benchmark result, skipped")
            continue
        try:
            rows[kind] += KINDS[kind][2](json.loads(path.read_text()))
        except (json.JSONDecodeError, AttributeError, KeyError, TypeError, ValueError) as err:
            notes.append(f"{path.name}: unreadable ({type(err).__name__}: {err}), skipped")
    return rows, notes


def markdown(headers: list[str], rows: list[Row]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(_fmt(x) for x in row) + " |" for row in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("folder", nargs="?", default="benchmarks/results")
    args = p.parse_args(argv)
    if not Path(args.folder).is_dir():
        print(f"error: no folder {args.folder}", file=sys.stderr)
        return 2
    rows, notes = collect(args.folder)
    for kind, (title, headers, _) in KINDS.items():
        if rows[kind]:
            print(f"### {title}\n\n{markdown(headers, rows[kind])}\n")
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Sweep results (``experiments/sweep.py``'s ``<task>.json``) read for the figures:
validated, selected (the longest-trained entry per task and algorithm), and turned into
the points each figure draws; the published returns (``PUBLISHED``) beside them.
Drawing is ``figure_style.py`` and ``figures.py``; nothing here imports matplotlib.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np


TASK_ORDER = (
    "cartpole",
    "acrobot",
    "mountaincar",
    "reacher",
    "hopper",
    "walker2d",
    "halfcheetah",
    "ant",
    "humanoid",
)
"""Panel order; tasks of other names follow, alphabetically."""


GAIL_LR_PREFIX = "gail-lr"


PUBLISHED: dict[str, dict[str, Any]] = {
    "cartpole": dict(
        expert=200.0,
        sizes=(1, 4, 7, 10),
        bc=(72.0, 169.2, 188.6, 177.2),
        fem=(200.0, 200.0, 200.0, 199.7),
        gtal=(200.0, 200.0, 199.9, 200.0),
        gail=(200.0, 200.0, 200.0, 200.0),
    ),
    "acrobot": dict(
        expert=-75.25,
        sizes=(1, 4, 7, 10),
        bc=(-130.6, -93.2, -96.9, -95.1),
        fem=(-133.1, -94.2, -95.1, -77.2),
        gtal=(-81.4, -94.8, -95.8, -94.3),
        gail=(-77.3, -83.1, -82.6, -78.9),
    ),
    "mountaincar": dict(
        expert=-98.75,
        sizes=(1, 4, 7, 10),
        bc=(-136.8, -133.2, -127.3, -123.1),
        fem=(-101.0, -99.3, -100.6, -100.5),
        gtal=(-115.5, -143.6, -129.0, -120.0),
        gail=(-101.6, -101.3, -99.9, -100.8),
    ),
    "hopper": dict(
        expert=3571.38,
        sizes=(4, 11, 18, 25),
        bc=(50.6, 1025.8, 1949.1, 3384.0),
        fem=(3572.0, 3572.3, 3230.7, 3331.1),
        gtal=(3065.2, 3502.7, 3201.1, 3458.8),
        gail=(3614.2, 3615.0, 3600.7, 3560.9),
    ),
    "walker2d": dict(
        expert=6717.08,
        sizes=(4, 11, 18, 25),
        bc=(32.2, 5946.8, 1263.8, 1599.4),
        fem=(3648.2, 4723.4, 4184.3, 4368.1),
        gtal=(4945.9, 6139.3, 5288.7, 4687.8),
        gail=(4878.0, 6850.3, 6964.7, 6832.0),
    ),
    "ant": dict(
        expert=4228.37,
        sizes=(4, 11, 18, 25),
        bc=(1611.7, 3065.6, 2597.2, 3235.7),
        fem=(-2052.5, -4462.7, -5148.6, -5122.1),
        gtal=(-5743.8, -6252.2, -3067.1, -3271.4),
        gail=(3186.8, 3306.7, 3033.9, 4132.9),
    ),
    "halfcheetah": dict(
        expert=4463.46,
        sizes=(4, 11, 18, 25),
        bc=(-493.6, 637.6, 2705.0, 3718.6),
        fem=(734.0, -375.2, 343.6, 502.3),
        gtal=(1008.1, 226.1, 1084.3, 869.6),
        gail=(4515.7, 4280.6, 4749.4, 4840.1),
    ),
    "humanoid": dict(
        expert=9575.40,
        sizes=(80, 160, 240),
        bc=(1397.1, 3655.1, 5660.5),
        fem=(5093.1, 5120.5, 5192.3),
        gtal=(5096.4, 5412.5, 5145.9),
        gail=(10200.7, 10119.8, 10361.9),
    ),
}
"""Published raw mean returns (GAIL's released result files, 7 seeds classic control;
``/work/shared/reference/published_results.md``) per dataset size, and GAIL's expert
return. Reacher is not in those files."""


PUBLISHED_ALGOS = ("bc", "fem", "gtal", "gail")


PUBLISHED_LABELS = dict(bc="BC", fem="FEM", gtal="GTAL", gail="GAIL")


class FigureInputError(RuntimeError):
    """An input file cannot be read as a sweep result, or an output cannot be written."""


def _check(cond: bool, path: Path, what: str) -> None:
    if not cond:
        raise FigureInputError(f"{path}: {what}")


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def validate_sweep(result: Any, path: Path) -> dict[str, Any]:
    """``result`` if it has the layout ``experiments/sweep.py`` writes; else
    ``FigureInputError`` naming ``path`` and the first thing that is missing or wrong."""
    _check(isinstance(result, dict), path, "not a sweep result (top level is not an object)")
    for key, kind in (
        ("task", str),
        ("expert_return", float),
        ("random_return", float),
        ("sizes", list),
        ("seeds", list),
        ("algorithms", dict),
    ):
        _check(key in result, path, f"missing key '{key}' (not a sweep result?)")
        ok = _is_number(result[key]) if kind is float else isinstance(result[key], kind)
        _check(ok, path, f"'{key}' should be a {kind.__name__}, got {result[key]!r:.40}")
    _check(
        result["expert_return"] != result["random_return"],
        path,
        "expert_return equals random_return: scores cannot be normalised",
    )
    for name, entry in result["algorithms"].items():
        where = f"algorithms['{name}']"
        _check(isinstance(entry, dict), path, f"{where} is not an object")
        for key in ("config", "runs", "table"):
            _check(key in entry, path, f"{where} has no '{key}'")
        _check(
            isinstance(entry["config"], dict) and _is_number(entry["config"].get("iterations")),
            path,
            f"{where}['config'] has no number 'iterations'",
        )
        runs = entry["runs"]
        _check(isinstance(runs, list) and runs, path, f"{where}['runs'] is not a non-empty list")
        for i, run in enumerate(runs):
            _check(
                isinstance(run, dict)
                and all(_is_number(run.get(k)) for k in ("num_trajs", "seed")),
                path,
                f"{where}['runs'][{i}] lacks num_trajs or seed",
            )
        _check(isinstance(entry["table"], dict), path, f"{where}['table'] is not an object")
        for size, cell in entry["table"].items():
            _check(
                isinstance(cell, dict) and all(_is_number(cell.get(k)) for k in ("mean", "std")),
                path,
                f"{where}['table']['{size}'] lacks mean or std",
            )
        has_curve, has_iter = "eval_curve" in entry, "eval_iteration" in entry
        _check(has_curve == has_iter, path, f"{where} has only one of eval_curve, eval_iteration")
        if has_curve:
            curve, iters = entry["eval_curve"], entry["eval_iteration"]
            _check(
                isinstance(curve, list) and len(curve) == len(runs),
                path,
                f"{where}['eval_curve'] should have one row per run ({len(runs)})",
            )
            _check(
                isinstance(iters, list) and all(len(row) == len(iters) for row in curve),
                path,
                f"{where}['eval_curve'] rows should have one value per eval_iteration",
            )
        mode = entry.get("eval_curve_deterministic")
        if has_curve and mode is not None:  # older files have no mode curve: nothing to check
            _check(
                isinstance(mode, list)
                and len(mode) == len(runs)
                and all(isinstance(row, list) and len(row) == len(iters) for row in mode),
                path,
                f"{where}['eval_curve_deterministic'] should be as eval_curve: one row per run "
                f"({len(runs)}), one value per eval_iteration ({len(iters)})",
            )
    return result


def _read_json(path: Path) -> Any:
    """The JSON in ``path``; a ``FigureInputError`` naming it if missing, unreadable or not JSON."""
    _check(path.is_file(), path, "file not found")
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as err:
        raise FigureInputError(f"{path}: cannot read: {err}") from None
    except ValueError as err:
        raise FigureInputError(f"{path}: not JSON: {err}") from None


def load_sweep(path: str | Path) -> dict[str, Any]:
    """The validated sweep result in ``path`` (a ``<task>.json`` file)."""
    path = Path(path)
    return validate_sweep(_read_json(path), path)


def load_still_policy(path: str | Path) -> dict[str, float]:
    """``{task: return}``: the zero action's mean return per task from the file
    ``experiments/still_policy.py`` writes (``{"tasks": {task: {"return_mean": R, ...}}}``)."""
    path = Path(path)
    result = _read_json(path)
    tasks = result.get("tasks") if isinstance(result, dict) else None
    _check(
        isinstance(tasks, dict) and bool(tasks),
        path,
        "no 'tasks' object: not a file of experiments/still_policy.py",
    )
    levels = {}
    for task, row in tasks.items():
        ret = row.get("return_mean") if isinstance(row, dict) else None
        _check(_is_number(ret), path, f"tasks.{task}.return_mean is missing or not a number")
        levels[task] = float(ret)
    return levels


def still_levels(
    selected: dict[str, dict[str, dict[str, Any]]], still_returns: dict[str, float]
) -> dict[str, float]:
    """``{task: level}``: the zero action's return on each selected task that has one,
    normalised with the expert and random returns of the task's longest-trained file
    (``longest_trained``), so that the line sits on the same scale as the panel."""
    levels = {}
    for task, algos in selected.items():
        if task in still_returns and algos:
            chosen = longest_trained(algos)
            levels[task] = float(normalise(still_returns[task], chosen["expert"], chosen["random"]))
    return levels


def input_files(paths: Sequence[str | Path]) -> list[Path]:
    """The ``<task>.json`` files named by ``paths``, in command-line order: a file as
    given, a folder's files named after a task of ``TASK_ORDER`` (others are ignored)."""
    files = []
    for p in map(Path, paths):
        if p.is_dir():
            found = [p / f"{task}.json" for task in TASK_ORDER if (p / f"{task}.json").is_file()]
            _check(bool(found), p, f"no <task>.json in this folder (tasks: {' '.join(TASK_ORDER)})")
            files.extend(found)
        else:
            _check(p.is_file(), p, "file not found")
            files.append(p)
    return files


def training_length(name: str, config: dict[str, Any]) -> float:
    """How long an entry trained: TRPO iterations, or BC's gradient steps."""
    if name == "bc" and _is_number(config.get("bc", {}).get("steps")):
        return float(config["bc"]["steps"])
    return float(config["iterations"])


def trained_length(name: str, entry: dict[str, Any]) -> float:
    """``training_length`` of the entry's config, or, for an entry cut by ``--max-minutes``
    (``complete: false``), the iterations it did (``iterations_done``)."""
    if not entry.get("complete", True) and _is_number(entry.get("iterations_done")):
        return float(entry["iterations_done"])
    return training_length(name, entry["config"])


RUN_KEYS = frozenset(
    ("num_seeds", "num_trajs", "seed", "max_minutes", "chunk_size", "run_dir", "name")
)
"""Config keys that say how a sweep was run, not what was trained: entries differing only in
these (or in keys one of them lacks, from an older version) are one experiment."""

PER_RUN_KEYS = (
    "eval_curve",
    "eval_curve_deterministic",
    "train_return_curve",
    "mmd2_curve",
    "disc_loss_curve",
    "disc_accuracy_curve",
    "policy_std_curve",
)
"""An entry's lists with one row per run, in ``runs`` order."""


def merge_entries(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any] | None:
    """One entry of ``a``'s and ``b``'s runs where they are the same experiment at other
    dataset sizes (two sweeps of one algorithm, e.g. size 4 in one session and 25 in the
    next): configs equal but for ``RUN_KEYS``, the same evaluations (``table_deterministic``
    in both or neither, the same ``eval_iteration``) and disjoint sizes. ``runs``, the
    tables and ``PER_RUN_KEYS`` are joined, ``a`` first; ``merged_commits`` lists both
    commits. None where they are not one experiment."""
    ca, cb = a["config"], b["config"]
    same = all(ca[k] == cb[k] for k in set(ca) & set(cb) - RUN_KEYS)
    sizes_a, sizes_b = set(a["table"]), set(b["table"])
    if not same or sizes_a & sizes_b or a.get("complete", True) != b.get("complete", True):
        return None
    if ("table_deterministic" in a) != ("table_deterministic" in b):
        return None
    if a.get("eval_iteration") != b.get("eval_iteration"):
        return None
    merged = dict(a, runs=a["runs"] + b["runs"], table={**a["table"], **b["table"]})
    if "table_deterministic" in a:
        merged["table_deterministic"] = {**a["table_deterministic"], **b["table_deterministic"]}
    for key in PER_RUN_KEYS:
        if key in a and key in b:
            merged[key] = a[key] + b[key]
        else:
            merged.pop(key, None)
    merged["merged_commits"] = [e.get("commit") for e in (a, b)]
    return merged


def quality_rank(
    on_mode: bool, length: float, complete: bool, runs: int, order: int
) -> tuple[bool, float, bool, int, int]:
    """The sort key both ``select_entries`` (figures) and ``best_cells`` (tables) rank by,
    larger is better: scored on the policy's mode, then the iterations done, then complete
    (not cut by ``--max-minutes``), then the most runs (or seeds), then the later file."""
    return (on_mode, length, complete, runs, order)


def select_entries(
    sweeps: Sequence[tuple[Path, dict[str, Any]]],
) -> dict[str, dict[str, dict[str, Any]]]:
    """``{task: {algorithm: chosen}}`` over ``sweeps`` (``(path, result)``, command-line
    order). Where several files have a task's algorithm, the chosen one is scored on the
    policy's mode (``table_deterministic``, results since issue 15: the released pipeline's
    evaluation, BC's released schedule), then has the longest ``trained_length`` (what a cut
    entry did, not what it asked for: a cut 315-iteration entry beats a complete 200), then
    is complete (not cut by ``--max-minutes``), then has the most runs, then comes last (the
    order ``best_cells``, the glance tables, ranks cells in); except that files of one
    experiment at disjoint dataset sizes (``merge_entries``; the same length, expert and
    random returns) are joined into one entry, ranked by its runs.
    ``chosen`` holds ``entry`` (the algorithm's object), ``path`` (a list of paths where
    joined), ``expert``, ``random``, ``num_seeds`` and ``length``. Tasks are in
    ``TASK_ORDER``, algorithms in file order; a task whose files have no algorithm yet maps
    to ``{}``."""
    chosen: dict[str, dict[str, dict[str, Any]]] = {}

    def candidate(entry, name, path, result, order):
        length = trained_length(name, entry)
        return dict(
            entry=entry,
            path=path,
            expert=float(result["expert_return"]),
            random=float(result["random_return"]),
            num_seeds=len({run["seed"] for run in entry["runs"]}),
            length=length,
            rank=quality_rank(
                "table_deterministic" in entry,
                length,
                bool(entry.get("complete", True)),
                len(entry["runs"]),
                order,
            ),
            file_rank=(float(entry["config"]["iterations"]), len(entry["runs"]), order),
        )

    for order, (path, result) in enumerate(sweeps):
        task = result["task"]
        chosen.setdefault(task, {})
        for name, entry in result["algorithms"].items():
            cand = candidate(entry, name, path, result, order)
            old = chosen[task].get(name)
            if old is not None and cand["rank"][:3] == old["rank"][:3]:
                same_scale = (old["expert"], old["random"]) == (cand["expert"], cand["random"])
                merged = merge_entries(old["entry"], entry) if same_scale else None
                if merged is not None:
                    paths = old["path"] if isinstance(old["path"], list) else [old["path"]]
                    cand = candidate(merged, name, paths + [path], result, order)
            if old is None or cand["rank"] > old["rank"]:
                chosen[task][name] = cand
    known = [t for t in TASK_ORDER if t in chosen]
    return {t: chosen[t] for t in known + sorted(set(chosen) - set(known))}


def best_cells(
    sweeps: Sequence[tuple[Path, dict[str, Any]]],
) -> dict[str, dict[str, dict[int, dict[str, Any]]]]:
    """``{task: {algorithm: {size: cell}}}``: for each dataset size on its own, the
    best-trained table cell over ``sweeps`` (``(path, result)``, command-line order). Cells
    scored on the policy's mode come first (what the published rows were scored on), then
    the longest ``trained_length`` (a run cut by ``--max-minutes`` counts the iterations it
    did, so a cut 255-iteration cell beats a complete 50-iteration one), then a complete
    entry, then the most seeds at that size, then the later file. ``cell`` holds ``mean`` and
    ``std`` (normalised, over seeds), ``scoring`` (``'mode'`` or ``'sampled'``), ``length``,
    ``complete``, ``num_seeds``, ``path``, ``expert`` and ``random``. Tasks in
    ``TASK_ORDER``, algorithms in the order first met."""
    best: dict[str, dict[str, dict[int, dict[str, Any]]]] = {}
    for order, (path, result) in enumerate(sweeps):
        task = best.setdefault(result["task"], {})
        for name, entry in result["algorithms"].items():
            table, scoring = evaluation_table(entry)
            length, complete = trained_length(name, entry), bool(entry.get("complete", True))
            cells = task.setdefault(name, {})
            for size, value in table.items():
                n = int(float(size))
                seeds = len({r["seed"] for r in entry["runs"] if r["num_trajs"] == n})
                rank = quality_rank(scoring == "mode", length, complete, seeds, order)
                if n in cells and cells[n]["rank"] >= rank:
                    continue
                cells[n] = dict(
                    mean=float(value["mean"]),
                    std=float(value["std"]),
                    scoring=scoring,
                    length=length,
                    complete=complete,
                    num_seeds=seeds,
                    path=path,
                    expert=float(result["expert_return"]),
                    random=float(result["random_return"]),
                    rank=rank,
                )
    known = [t for t in TASK_ORDER if t in best]
    return {
        task: {
            name: {n: {k: v for k, v in c.items() if k != "rank"} for n, c in sorted(cells.items())}
            for name, cells in best[task].items()
        }
        for task in known + sorted(set(best) - set(known))
    }


def task_random_return(algos: dict[str, dict[str, Any]]) -> float | None:
    """Our random return for a task: that of the file of the chosen entry with the most
    iterations (every file of one task should agree: they read the same expert record);
    None without any entry."""
    if not algos:
        return None
    return longest_trained(algos)["random"]


def longest_trained(algos: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The chosen entry of a task (non-empty ``algos``) whose file trained longest: its
    expert and random returns normalise what is drawn beside the entries (the published
    rows, the zero action's level)."""
    return max(algos.values(), key=lambda c: c["file_rank"])


def normalise(raw: Any, expert: float, random: float) -> np.ndarray:
    """(raw − random) / (expert − random): expert 1, uniformly random policy 0."""
    return (np.asarray(raw, dtype=np.float64) - random) / (expert - random)


def evaluation_table(entry: dict[str, Any]) -> tuple[dict[str, Any], str]:
    """The entry's table of the evaluation on the policy's mode (``table_deterministic``,
    what the published rows were scored on), else its sampled ``table`` (results written
    before both were recorded); and which: ``'mode'`` or ``'sampled'``."""
    if "table_deterministic" in entry:
        return entry["table_deterministic"], "mode"
    return entry["table"], "sampled"


def dataset_size_points(chosen: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sizes, mean, std) of the normalised return over seeds, from the entry's
    ``evaluation_table`` (the mode where recorded), by increasing size."""
    table, _ = evaluation_table(chosen["entry"])
    sizes = sorted(table, key=float)
    return (
        np.array([float(n) for n in sizes]),
        np.array([table[n]["mean"] for n in sizes], dtype=np.float64),
        np.array([table[n]["std"] for n in sizes], dtype=np.float64),
    )


def published_points(task: str, random: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{algorithm: (sizes, normalised)}`` of the published returns of ``task``, normalised
    with GAIL's expert return and OUR random return (as in RESULTS.md); ``{}`` if none."""
    pub = PUBLISHED.get(task)
    if pub is None:
        return {}
    sizes = np.array(pub["sizes"], dtype=np.float64)
    return {a: (sizes, normalise(pub[a], pub["expert"], random)) for a in PUBLISHED_ALGOS}


def gail_learning_rate(name: str, config: dict[str, Any]) -> float | None:
    """The discriminator learning rate of a GAIL entry: the number after ``gail-lr`` in its
    name, or for plain ``gail`` its config's ``gail.lr``; None for other algorithms."""
    if name.startswith(GAIL_LR_PREFIX):
        try:
            return float(name[len(GAIL_LR_PREFIX) :])
        except ValueError:
            return None
    if name == "gail":
        return float(config.get("gail", {}).get("lr", 0.01))
    return None


def _cell(chosen: dict[str, Any], size: int) -> tuple[float, float] | None:
    """(mean, std) at ``size`` of the entry's ``evaluation_table`` (the mode where recorded,
    as Fig. 1's points), None where the entry has no such size."""
    cell = evaluation_table(chosen["entry"])[0].get(str(size))
    return None if cell is None else (float(cell["mean"]), float(cell["std"]))


def lr_points(algos: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """Fig. 2's data of one task, None without any ``gail-lr*`` entry: ``size`` (the largest
    dataset size of the GAIL entries), ``lr, mean, std [K]`` by increasing rate (GAIL entries
    lacking that size are left out) and ``gmmil`` = (mean, std) at that size or None, all from
    ``evaluation_table`` (the mode where recorded, as Fig. 1)."""
    if not any(name.startswith(GAIL_LR_PREFIX) for name in algos):
        return None
    gail = {}
    for name, chosen in algos.items():
        lr = gail_learning_rate(name, chosen["entry"]["config"])
        if lr is not None and lr > 0:
            gail[name] = (lr, chosen)
    sizes = [int(float(n)) for _, c in gail.values() for n in c["entry"]["table"]]
    if not sizes:  # only unparsable rates, or empty tables
        return None
    size = max(sizes)
    points = sorted((lr, *cell) for lr, c in gail.values() if (cell := _cell(c, size)) is not None)
    lr, mean, std = (np.array(v, dtype=np.float64) for v in zip(*points))
    return dict(
        size=size,
        lr=lr,
        mean=mean,
        std=std,
        gmmil=_cell(algos["gmmil"], size) if "gmmil" in algos else None,
    )


def evaluation_curve(entry: dict[str, Any]) -> tuple[list[list[float]], str]:
    """The entry's evaluation curves ``[R, C]`` on the policy's mode
    (``eval_curve_deterministic``, as ``evaluation_table`` takes the mode's table), else its
    sampled ``eval_curve`` (results written before both were recorded); and which:
    ``'mode'`` or ``'sampled'``. A resumed sweep's mode curve is NaN at the evaluations made
    before the mode was scored."""
    if "eval_curve_deterministic" in entry:
        return entry["eval_curve_deterministic"], "mode"
    return entry["eval_curve"], "sampled"


def curve_points(chosen: dict[str, Any], size: int) -> dict[str, np.ndarray] | None:
    """The normalised ``evaluation_curve`` (the mode where recorded, as Figs. 1 and 2) of the
    runs with ``size`` expert trajectories: ``iteration [C]`` and ``mean, lo, hi [C]``
    (mean, min and max over the seeds scored there; evaluations no seed was scored at are
    left out); None where the entry has no curve, no run of that size or none scored."""
    entry = chosen["entry"]
    if "eval_curve" not in entry:
        return None
    rows = [i for i, run in enumerate(entry["runs"]) if int(run["num_trajs"]) == size]
    if not rows:
        return None
    curve, _ = evaluation_curve(entry)
    values = normalise([curve[i] for i in rows], chosen["expert"], chosen["random"])
    scored = ~np.isnan(values).all(0)
    if not scored.any():
        return None
    values = values[:, scored]
    return dict(
        iteration=np.array(entry["eval_iteration"], dtype=np.float64)[scored],
        mean=np.nanmean(values, 0),
        lo=np.nanmin(values, 0),
        hi=np.nanmax(values, 0),
    )


def curve_sizes(chosen_list: Sequence[dict[str, Any]]) -> list[int]:
    """Dataset sizes with curves that every entry of ``chosen_list`` has (all of them if
    they share none), increasing."""
    per_entry = [
        {int(run["num_trajs"]) for run in c["entry"]["runs"]}
        for c in chosen_list
        if "eval_curve" in c["entry"]
    ]
    if not per_entry:
        return []
    common = set.intersection(*per_entry)
    return sorted(common or set.union(*per_entry))

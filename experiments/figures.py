"""The paper's Figures 1–4 as PNGs, from the sweep results of ``experiments/sweep.py``.

    python experiments/figures.py results results/protocol --out results/figures

Inputs are ``<task>.json`` files, or folders holding them (only files named after a task
are read from a folder). When one task and algorithm appear in several files, the run
with the longer training wins: more iterations (``config["iterations"]``; BC: its
``bc.steps``), then more runs, then the file named later on the command line. So
``results/protocol/`` (300 iterations, 7 seeds, GPU) replaces ``results/`` (100
iterations, 3 seeds, CPU) algorithm by algorithm; a footer under each figure says which
training length (iterations × seeds) each task's curves have. Scores are normalised as
(return − random) / (expert − random) with the expert and random returns of the file the
entry comes from; the published returns with GAIL's expert and our random return.

===============================  ==============================================================
file                             shows, one panel per task
===============================  ==============================================================
``fig1_dataset_size.png``        normalised return (mean ± std over seeds) against the number
                                 of expert trajectories: GMMIL, GAIL (λ = 0 and 1e-3), FEM,
                                 GTAL, BC; dashed with hollow markers the published BC, FEM,
                                 GTAL and GAIL (GAIL's released files, ``PUBLISHED``)
``fig2_gail_lr.png``             normalised return at the largest dataset size against GAIL's
                                 discriminator learning rate (``gail-lr<value>`` and ``gail``
                                 at its own rate); GMMIL, which has no such rate, as a band
``fig3_learning_curves.png``     normalised evaluation return against iteration, GMMIL and
                                 GAIL at the smallest and largest dataset size (mean over
                                 seeds, min–max band)
``fig4_importance_sampling.png`` the same for GMMIL-IS and GAIL-IS (several importance-
                                 weighted TRPO updates per batch) at the largest size, GMMIL
                                 and GAIL faint for reference; x is the iteration, i.e. the
                                 number of batches of trajectories sampled
===============================  ==============================================================

Every figure is always written, with a panel for every task of the inputs, so the set of
files is stable: a panel without its data says "not run yet" (and names what is missing),
a panel with part of it names the missing algorithms in a corner. One line is printed per
file written. Bad input (a missing file, a folder without task files, JSON that is not a sweep
result) prints one line ``error: <file>: <what is wrong>`` and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")  # files only, never a window (headless machines)

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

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

STYLES = {
    "gmmil": dict(label="GMMIL", color="C0", marker="o"),
    "gail": dict(label="GAIL (λ = 0)", color="C3", marker="s"),
    "gail-ent": dict(label="GAIL (λ = 1e-3)", color="C1", marker="D"),
    "fem": dict(label="FEM", color="C2", marker="^"),
    "gtal": dict(label="GTAL", color="C4", marker="v"),
    "bc": dict(label="BC", color="C5", marker="P"),
    "gmmil-is": dict(label="GMMIL-IS", color="C0", marker="o"),
    "gail-is": dict(label="GAIL-IS", color="C3", marker="s"),
}
"""Label, colour and marker per algorithm, the same in every figure."""

FIG1_ALGOS = ("gmmil", "gail", "gail-ent", "fem", "gtal", "bc")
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

PANEL_IN = (4.2, 3.2)
"""Width and height (inches) of one panel; a grid of at most ``MAX_COLUMNS`` columns."""
MAX_COLUMNS = 3
TOP_IN = 1.25
"""Height (inches) of the strip above the panels: figure title and legend."""
FOOTER_LINE_IN = 0.2
"""Height (inches) of one footer line (which training length each panel shows)."""
DPI = 100
FIGURE_FILES = (
    "fig1_dataset_size.png",
    "fig2_gail_lr.png",
    "fig3_learning_curves.png",
    "fig4_importance_sampling.png",
)
NOT_RUN = "not run yet"


class FigureInputError(RuntimeError):
    """An input file cannot be read as a sweep result, or an output cannot be written."""


# ----------------------------------------------------------------------------- loading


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
    return result


def load_sweep(path: str | Path) -> dict[str, Any]:
    """The validated sweep result in ``path`` (a ``<task>.json`` file)."""
    path = Path(path)
    _check(path.is_file(), path, "file not found")
    try:
        result = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as err:
        raise FigureInputError(f"{path}: cannot read: {err}") from None
    except ValueError as err:
        raise FigureInputError(f"{path}: not JSON: {err}") from None
    return validate_sweep(result, path)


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


def select_entries(
    sweeps: Sequence[tuple[Path, dict[str, Any]]],
) -> dict[str, dict[str, dict[str, Any]]]:
    """``{task: {algorithm: chosen}}`` over ``sweeps`` (``(path, result)``, command-line
    order). Where several files have a task's algorithm, the chosen one has the longest
    ``training_length``, then the most runs, then comes last. ``chosen`` holds ``entry``
    (the algorithm's object), ``path``, ``expert``, ``random``, ``num_seeds`` and
    ``length``. Tasks are in ``TASK_ORDER``, algorithms in file order; a task whose files
    have no algorithm yet maps to ``{}``."""
    chosen: dict[str, dict[str, dict[str, Any]]] = {}
    for order, (path, result) in enumerate(sweeps):
        task = result["task"]
        chosen.setdefault(task, {})
        for name, entry in result["algorithms"].items():
            cand = dict(
                entry=entry,
                path=path,
                expert=float(result["expert_return"]),
                random=float(result["random_return"]),
                num_seeds=len({run["seed"] for run in entry["runs"]}),
                length=training_length(name, entry["config"]),
                rank=(training_length(name, entry["config"]), len(entry["runs"]), order),
                file_rank=(float(entry["config"]["iterations"]), len(entry["runs"]), order),
            )
            old = chosen[task].get(name)
            if old is None or cand["rank"] > old["rank"]:
                chosen[task][name] = cand
    known = [t for t in TASK_ORDER if t in chosen]
    return {t: chosen[t] for t in known + sorted(set(chosen) - set(known))}


def task_random_return(algos: dict[str, dict[str, Any]]) -> float | None:
    """Our random return for a task: that of the file of the chosen entry with the most
    iterations (every file of one task should agree: they read the same expert record);
    None without any entry."""
    if not algos:
        return None
    return max(algos.values(), key=lambda c: c["file_rank"])["random"]


# ----------------------------------------------------------------------------- points


def normalise(raw: Any, expert: float, random: float) -> np.ndarray:
    """(raw − random) / (expert − random): expert 1, uniformly random policy 0."""
    return (np.asarray(raw, dtype=np.float64) - random) / (expert - random)


def dataset_size_points(chosen: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sizes, mean, std) of the normalised return over seeds, from the entry's ``table``,
    by increasing size."""
    table = chosen["entry"]["table"]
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
    cell = chosen["entry"]["table"].get(str(size))
    return None if cell is None else (float(cell["mean"]), float(cell["std"]))


def lr_points(algos: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """Fig. 2's data of one task, None without any ``gail-lr*`` entry: ``size`` (the largest
    dataset size of the GAIL entries), ``lr, mean, std [K]`` by increasing rate (GAIL entries
    lacking that size are left out) and ``gmmil`` = (mean, std) at that size or None."""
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


def curve_points(chosen: dict[str, Any], size: int) -> dict[str, np.ndarray] | None:
    """The normalised evaluation curve of the runs with ``size`` expert trajectories:
    ``iteration [C]`` and ``mean, lo, hi [C]`` (mean, min and max over seeds); None where the
    entry has no curve or no run of that size."""
    entry = chosen["entry"]
    if "eval_curve" not in entry:
        return None
    rows = [i for i, run in enumerate(entry["runs"]) if int(run["num_trajs"]) == size]
    if not rows:
        return None
    values = normalise([entry["eval_curve"][i] for i in rows], chosen["expert"], chosen["random"])
    return dict(
        iteration=np.array(entry["eval_iteration"], dtype=np.float64),
        mean=values.mean(0),
        lo=values.min(0),
        hi=values.max(0),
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


# ----------------------------------------------------------------------------- drawing


def grid_shape(num_panels: int) -> tuple[int, int]:
    """(rows, columns) of the panel grid: at most ``MAX_COLUMNS`` columns."""
    cols = max(1, min(MAX_COLUMNS, num_panels))
    return math.ceil(max(1, num_panels) / cols), cols


def _footer_in(footer_lines: int) -> float:
    return FOOTER_LINE_IN * footer_lines + (0.1 if footer_lines else 0.0)


def figure_pixels(num_panels: int, footer_lines: int = 0) -> tuple[int, int]:
    """(width, height) in pixels of a figure with ``num_panels`` panels and
    ``footer_lines`` lines of notes under them. Always ``MAX_COLUMNS`` panels wide, so
    that the legend fits; fewer panels are centred."""
    rows, cols = grid_shape(num_panels)
    height = PANEL_IN[1] * rows + TOP_IN + _footer_in(footer_lines)
    return round(PANEL_IN[0] * MAX_COLUMNS * DPI), round(height * DPI)


def _figure(
    num_panels: int, title: str, footer: Sequence[str] = ()
) -> tuple[plt.Figure, list[plt.Axes]]:
    rows, cols = grid_shape(num_panels)
    width, height = figure_pixels(num_panels, len(footer))
    fig = plt.figure(figsize=(width / DPI, height / DPI), dpi=DPI)
    fig_w, fig_h = width / DPI, height / DPI
    gap_w, gap_h = 0.75, 0.8  # inches: y labels; x label + the next panel's title
    bottom_in = 0.5 + _footer_in(len(footer))
    side_in = (fig_w - PANEL_IN[0] * cols) / 2  # centres a grid narrower than the figure
    axes_w = (PANEL_IN[0] * cols - 0.7 - 0.2 - gap_w * (cols - 1)) / cols
    axes_h = (fig_h - TOP_IN - 0.1 - bottom_in - gap_h * (rows - 1)) / rows
    fig.subplots_adjust(
        left=(side_in + 0.7) / fig_w,
        right=1 - (side_in + 0.2) / fig_w,
        top=1 - (TOP_IN + 0.1) / fig_h,
        bottom=bottom_in / fig_h,
        wspace=gap_w / axes_w,
        hspace=gap_h / axes_h,
    )
    axes = list(fig.subplots(rows, cols, squeeze=False).ravel())
    for ax in axes[num_panels:]:
        ax.set_visible(False)
    fig.suptitle(title, y=1 - 0.12 / fig_h, va="top", fontsize=12)
    for i, line in enumerate(footer):
        y = (0.1 + FOOTER_LINE_IN * (len(footer) - 1 - i)) / fig_h
        fig.text(0.7 / fig_w, y, line, fontsize=8, color="0.25", va="bottom")
    return fig, axes[: max(1, num_panels)]


def _legend(fig: plt.Figure, handles: list, ncol: int) -> None:
    fig.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, 1 - 0.42 / fig.get_figheight()),
        ncol=ncol,
        fontsize=8.5,
        frameon=False,
        handlelength=2.6,
        columnspacing=1.4,
    )


def _handle(algo: str, **kw) -> plt.Line2D:
    style = STYLES[algo]
    args = dict(color=style["color"], marker=style["marker"], lw=1.6, ms=5, label=style["label"])
    args.update(kw)
    return plt.Line2D([], [], **args)


def _not_run(ax: plt.Axes, what: str = "") -> None:
    ax.text(
        0.5,
        0.5,
        NOT_RUN + (f"\n({what})" if what else ""),
        ha="center",
        va="center",
        color="0.4",
        fontsize=10,
        transform=ax.transAxes,
    )
    ax.set_xticks([])
    ax.set_yticks([])


def _missing(ax: plt.Axes, names: Sequence[str]) -> None:
    """Name, in a corner of a panel that has some data, the algorithms it lacks."""
    if names:
        ax.text(
            0.98,
            0.08,
            f"{NOT_RUN}: " + ", ".join(label_of(n) for n in names),
            ha="right",
            va="bottom",
            color="0.35",
            fontsize=7.5,
            transform=ax.transAxes,
            bbox=dict(facecolor="white", edgecolor="none", alpha=0.8, pad=1.5),
        )


def _style_axes(ax: plt.Axes, title: str, xlabel: str, ylabel: str) -> None:
    ax.set_title(title, fontsize=9.5)
    ax.set_xlabel(xlabel, fontsize=8.5)
    ax.set_ylabel(ylabel, fontsize=8.5)
    ax.tick_params(labelsize=8)
    ax.grid(alpha=0.3)


def _reference_lines(ax: plt.Axes) -> None:
    ax.axhline(1.0, color="0.35", lw=0.9, ls=":", zorder=0)
    ax.axhline(0.0, color="0.6", lw=0.9, ls=":", zorder=0)


def _length_label(name: str, chosen: dict[str, Any]) -> str:
    if name == "bc":
        return f"{chosen['length']:.0f} steps × {chosen['num_seeds']} seeds"
    return f"{chosen['length']:.0f} it. × {chosen['num_seeds']} seeds"


def label_of(name: str) -> str:
    """The legend label of algorithm ``name`` (``gail-lr0.1``: "GAIL lr 0.1")."""
    if name in STYLES:
        return STYLES[name]["label"]
    if name.startswith(GAIL_LR_PREFIX):
        return f"GAIL lr {name[len(GAIL_LR_PREFIX) :]}"
    return name


def sources_note(algos: dict[str, dict[str, Any]], names: Sequence[str]) -> str:
    """Which training length each drawn algorithm has, grouped: ``"GMMIL [300 it. × 7 seeds];
    GAIL (λ = 0), FEM [100 it. × 3 seeds]"``."""
    groups: dict[str, list[str]] = {}
    for name in names:
        if name in algos:
            labels = groups.setdefault(_length_label(name, algos[name]), [])
            if label_of(name) not in labels:
                labels.append(label_of(name))
    return "; ".join(f"{', '.join(labels)} [{length}]" for length, labels in groups.items())


def footer_lines(notes: dict[str, str]) -> list[str]:
    """One line per distinct note of ``notes`` (``{task: note}``), naming its tasks."""
    groups: dict[str, list[str]] = {}
    for task, note in notes.items():
        if note:
            groups.setdefault(note, []).append(task)
    return [f"{', '.join(tasks)}: {note}" for note, tasks in groups.items()]


def _empty_figure(title: str, what: str) -> plt.Figure:
    fig, axes = _figure(1, title)
    _not_run(axes[0], what)
    return fig


def make_fig1(selected: dict[str, dict[str, dict[str, Any]]]) -> plt.Figure:
    """Fig. 1: normalised return against the number of expert trajectories, per task."""
    title = "Fig. 1 — normalised return against the number of expert trajectories"
    if not selected:
        return _empty_figure(title, "no task in the inputs")
    drawn = {task: [a for a in FIG1_ALGOS if a in algos] for task, algos in selected.items()}
    notes = {task: sources_note(selected[task], drawn[task]) for task in selected}
    fig, axes = _figure(len(selected), title, footer_lines(notes))
    for ax, (task, algos) in zip(axes, selected.items()):
        _style_axes(ax, task, "number of expert trajectories", "normalised return")
        for name in drawn[task]:
            sizes, mean, std = dataset_size_points(algos[name])
            style = STYLES[name]
            bars = ax.errorbar(
                sizes,
                mean,
                yerr=std,
                color=style["color"],
                marker=style["marker"],
                ms=4.5,
                lw=1.5,
                capsize=2.5,
            )
            bars.lines[0].set_gid(f"ours:{name}")  # the data line, not its caps
        random = task_random_return(algos)
        published = {} if random is None else published_points(task, random)
        for name, (sizes, norm) in published.items():
            style = STYLES[name]
            ax.plot(
                sizes,
                norm,
                color=style["color"],
                marker=style["marker"],
                ms=5,
                mfc="none",
                lw=1.0,
                ls="--",
                alpha=0.8,
                gid=f"published:{name}",
            )
        if not drawn[task]:
            _not_run(ax, ", ".join(FIG1_ALGOS))
            continue
        _reference_lines(ax)
        ticks = {float(n) for a in drawn[task] for n in algos[a]["entry"]["table"]}
        ax.set_xticks(sorted(ticks.union(*(sizes for sizes, _ in published.values()))))
        _missing(ax, [a for a in FIG1_ALGOS if a not in algos])
    # Legends fill columns first: ours on the first row, each published baseline under ours.
    handles = []
    for name in FIG1_ALGOS:
        handles.append(_handle(name))
        if name in PUBLISHED_ALGOS:
            label = f"{PUBLISHED_LABELS[name]}, published"
            handles.append(_handle(name, ls="--", mfc="none", lw=1.0, label=label))
        elif name == "gmmil":
            handles.append(plt.Line2D([], [], color="0.35", ls=":", label="expert 1, random 0"))
        else:
            handles.append(plt.Line2D([], [], alpha=0, label=" "))
    _legend(fig, handles, ncol=len(FIG1_ALGOS))
    return fig


def make_fig2(selected: dict[str, dict[str, dict[str, Any]]]) -> plt.Figure:
    """Fig. 2: GAIL's normalised return at the largest size against its discriminator
    learning rate, GMMIL as a band; tasks without ``gail-lr*`` entries say "not run yet"."""
    title = "Fig. 2 — GAIL's sensitivity to its discriminator learning rate"
    if not selected:
        return _empty_figure(title, "no task in the inputs")
    data = {task: lr_points(algos) for task, algos in selected.items()}
    notes = {}
    for task, algos in selected.items():
        lrs = sorted(
            (n for n in algos if n.startswith(GAIL_LR_PREFIX)),
            key=lambda n: gail_learning_rate(n, {}) or 0.0,
        )
        notes[task] = sources_note(algos, ["gmmil", "gail", *lrs]) if data[task] else ""
    fig, axes = _figure(len(selected), title, footer_lines(notes))
    for ax, (task, pts) in zip(axes, data.items()):
        if pts is None:
            _style_axes(ax, task, "discriminator learning rate", "normalised return")
            _not_run(ax, "gail-lr<value>")
            continue
        _style_axes(
            ax,
            f"{task} (n = {pts['size']})",
            "discriminator learning rate",
            "normalised return",
        )
        style = STYLES["gail"]
        bars = ax.errorbar(
            pts["lr"],
            pts["mean"],
            yerr=pts["std"],
            color=style["color"],
            marker=style["marker"],
            ms=5,
            lw=1.5,
            capsize=3,
        )
        bars.lines[0].set_gid("gail-lr")
        ax.set_xscale("log")
        if pts["gmmil"] is not None:
            mean, std = pts["gmmil"]
            ax.axhspan(mean - std, mean + std, color=STYLES["gmmil"]["color"], alpha=0.18, lw=0)
            ax.axhline(mean, color=STYLES["gmmil"]["color"], lw=1.6, gid="gmmil")
        _reference_lines(ax)
        _missing(ax, [] if pts["gmmil"] else ["gmmil"])
    handles = [
        _handle("gail", label="GAIL (λ = 0), mean ± std over seeds"),
        plt.Line2D([], [], color="C0", lw=6, alpha=0.35, label="GMMIL (no such rate), mean ± std"),
        plt.Line2D([], [], color="0.35", ls=":", label="expert = 1, random = 0"),
    ]
    _legend(fig, handles, ncol=3)
    return fig


def _draw_curve(ax: plt.Axes, pts: dict[str, np.ndarray], color: str, gid: str, **kw) -> None:
    shade = kw.pop("shade", True)
    ax.plot(pts["iteration"], pts["mean"], color=color, gid=gid, **kw)
    if shade:
        ax.fill_between(pts["iteration"], pts["lo"], pts["hi"], color=color, alpha=0.15, lw=0)


def _with_curves(algos: dict[str, dict[str, Any]], names: Sequence[str]) -> list[str]:
    return [a for a in names if a in algos and "eval_curve" in algos[a]["entry"]]


def make_fig3(selected: dict[str, dict[str, dict[str, Any]]]) -> plt.Figure:
    """Fig. 3: GMMIL's and GAIL's learning curves at the smallest and largest dataset size."""
    title = "Fig. 3 — learning curves, GMMIL against GAIL"
    if not selected:
        return _empty_figure(title, "no task in the inputs")
    pairs = {task: _with_curves(algos, ("gmmil", "gail")) for task, algos in selected.items()}
    notes = {task: sources_note(selected[task], pairs[task]) for task in selected}
    fig, axes = _figure(len(selected), title, footer_lines(notes))
    for ax, (task, algos) in zip(axes, selected.items()):
        sizes = curve_sizes([algos[a] for a in pairs[task]])
        ends = sorted({sizes[0], sizes[-1]}) if sizes else []
        sizes_txt = f" (n = {' and '.join(map(str, ends))})" if ends else ""
        _style_axes(
            ax, task + sizes_txt, "iteration (batches of trajectories)", "normalised eval. return"
        )
        if not pairs[task]:
            _not_run(ax, "gmmil, gail")
            continue
        for name in pairs[task]:
            for size in ends:
                pts = curve_points(algos[name], size)
                if pts is None:
                    continue
                small = size == ends[0] and len(ends) > 1
                _draw_curve(
                    ax,
                    pts,
                    STYLES[name]["color"],
                    f"{name}:n={size}",
                    ls="--" if small else "-",
                    lw=1.6,
                    marker="o" if len(pts["iteration"]) <= 30 else None,
                    ms=3,
                )
        _reference_lines(ax)
        _missing(ax, [a for a in ("gmmil", "gail") if a not in pairs[task]])
    handles = [  # legends fill columns first: GMMIL on the first row, GAIL on the second
        _handle("gmmil", marker=None, label="GMMIL, largest n"),
        _handle("gail", marker=None, label="GAIL (λ = 0), largest n"),
        _handle("gmmil", marker=None, ls="--", label="GMMIL, smallest n"),
        _handle("gail", marker=None, ls="--", label="GAIL (λ = 0), smallest n"),
        plt.Line2D([], [], color="0.5", lw=6, alpha=0.3, label="min–max over seeds"),
        plt.Line2D([], [], color="0.35", ls=":", label="expert = 1, random = 0"),
    ]
    _legend(fig, handles, ncol=3)
    return fig


def make_fig4(selected: dict[str, dict[str, dict[str, Any]]]) -> plt.Figure:
    """Fig. 4: learning curves with several importance-weighted updates per batch (GMMIL-IS,
    GAIL-IS) at the largest dataset size; GMMIL and GAIL (one update) faint."""
    title = "Fig. 4 — several TRPO updates per batch (importance sampling)"
    if not selected:
        return _empty_figure(title, "no task in the inputs")
    names = {
        task: _with_curves(algos, ("gmmil-is", "gail-is", "gmmil", "gail"))
        for task, algos in selected.items()
    }
    strong = {task: [a for a in names[task] if a.endswith("-is")] for task in selected}
    notes = {
        task: sources_note(selected[task], names[task]) if strong[task] else "" for task in selected
    }
    updates = sorted(
        {
            int(selected[task][name]["entry"]["config"].get("updates_per_batch", 1))
            for task in selected
            for name in strong[task]
        }
    )
    fig, axes = _figure(len(selected), title, footer_lines(notes))
    for ax, (task, algos) in zip(axes, selected.items()):
        sizes = curve_sizes([algos[a] for a in strong[task]])
        size = sizes[-1] if sizes else None
        _style_axes(
            ax,
            f"{task} (n = {size})" if size else task,
            "iteration (batches of trajectories sampled)",
            "normalised eval. return",
        )
        if not strong[task]:
            _not_run(ax, "gmmil-is, gail-is")
            continue
        for name in names[task]:
            pts = curve_points(algos[name], size)
            if pts is None:
                continue
            if name in strong[task]:
                _draw_curve(ax, pts, STYLES[name]["color"], name, lw=1.8)
            else:
                _draw_curve(
                    ax, pts, STYLES[name]["color"], name, lw=1.2, ls="--", alpha=0.45, shade=False
                )
        _reference_lines(ax)
        _missing(ax, [a for a in ("gmmil-is", "gail-is") if a not in strong[task]])
    k = "/".join(map(str, updates)) or "several"
    handles = [  # legends fill columns first: GMMIL on the first row, GAIL on the second
        _handle("gmmil-is", marker=None, label=f"GMMIL-IS ({k} updates per batch)"),
        _handle("gail-is", marker=None, label=f"GAIL-IS ({k} updates per batch)"),
        _handle("gmmil", marker=None, ls="--", alpha=0.45, lw=1.2, label="GMMIL (1 update)"),
        _handle("gail", marker=None, ls="--", alpha=0.45, lw=1.2, label="GAIL (1 update)"),
        plt.Line2D([], [], color="0.5", lw=6, alpha=0.3, label="min–max over seeds"),
        plt.Line2D([], [], color="0.35", ls=":", label="expert = 1, random = 0"),
    ]
    _legend(fig, handles, ncol=3)
    return fig


FIGURES = dict(zip(FIGURE_FILES, (make_fig1, make_fig2, make_fig3, make_fig4)))


def write_figures(
    selected: dict[str, dict[str, dict[str, Any]]], out_dir: str | Path
) -> list[Path]:
    """Draw the four figures of ``selected`` into ``out_dir`` (created if missing)."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise FigureInputError(
            f"{out}: cannot create the output folder: {err.strerror or err}"
        ) from None
    written = []
    for filename, make in FIGURES.items():
        fig = make(selected)
        path = out / filename
        try:
            fig.savefig(path, dpi=DPI, format="png")
        except OSError as err:
            raise FigureInputError(f"{path}: cannot write: {err.strerror or err}") from None
        finally:
            plt.close(fig)
        written.append(path)
    return written


# ----------------------------------------------------------------------------- command line


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python experiments/figures.py",
        description=(
            "The paper's Figures 1-4 as PNGs from sweep results (<task>.json files or "
            "folders of them); for a task and algorithm in several files the longest-trained wins."
        ),
    )
    parser.add_argument("inputs", nargs="+", metavar="INPUT", help="<task>.json files or folders")
    parser.add_argument("--out", default="results/figures", help="folder for the PNGs")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        sweeps = [(path, load_sweep(path)) for path in input_files(args.inputs)]
        selected = select_entries(sweeps)
        for path in write_figures(selected, args.out):
            print(f"wrote {path}")
    except FigureInputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The paper's Figures 1–4 as PNGs, from the sweep results of ``experiments/sweep.py``.

    python experiments/figures.py results results/protocol --out results/figures \
        --still-policy results/still-policy.json

Inputs are ``<task>.json`` files, or folders holding them (only files named after a task
are read from a folder). When one task and algorithm appear in several files, a complete
entry wins over one cut by ``--max-minutes``, then one scored on the policy's mode
(results since issue 15) over one scored on samples only, then the run with the longer
training: more iterations (``config["iterations"]``; BC: its ``bc.steps``), then more
runs, then the file named later on the command line. So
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
                                 GTAL, BC, scored on the policy's mode where the results hold
                                 it (as the published ones; the footer says which are on
                                 samples); dashed with hollow markers the published BC, FEM,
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

``--still-policy results/still-policy.json`` (``experiments/still_policy.py``'s file) adds,
on each panel of a task it has, the zero action's level on the panel's scale, dash-dotted
and labelled: where the control cost is large, doing nothing scores well above random
(reacher 0.81), and a curve under that line has learned less than holding still.

Every figure is always written, with a panel for every task of the inputs, so the set of
files is stable: a panel without its data says "not run yet" (and names what is missing),
a panel with part of it names the missing algorithms in a corner. One line is printed per
file written. Bad input (a missing file, a folder without task files, JSON that is not a sweep
result) prints one line ``error: <file>: <what is wrong>`` and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

sys.path.insert(0, str(Path(__file__).resolve().parent))  # its siblings, also when loaded by path
from figure_data import (  # noqa: E402, F401 (names the tests and report.py reach as figures.*)
    GAIL_LR_PREFIX,
    PUBLISHED,
    PUBLISHED_ALGOS,
    PUBLISHED_LABELS,
    TASK_ORDER,
    FigureInputError,
    curve_points,
    curve_sizes,
    dataset_size_points,
    evaluation_curve,
    evaluation_table,
    gail_learning_rate,
    input_files,
    load_still_policy,
    load_sweep,
    lr_points,
    normalise,
    published_points,
    select_entries,
    still_levels,
    task_random_return,
    training_length,
    validate_sweep,
)
from figure_style import (  # noqa: E402, F401
    DPI,
    STYLES,
    draw_curve,
    empty_figure,
    figure_grid,
    figure_pixels,
    footer_lines,
    grid_shape,
    handle,
    label_of,
    legend,
    missing,
    not_run,
    panel_axes,
    reference_lines,
    scoring_note,
    sources_note,
)

from gmmil_jax.plotting import plt, save_png  # noqa: E402

FIG1_ALGOS = ("gmmil", "gail", "gail-ent", "fem", "gtal", "bc")
FIGURE_FILES = (
    "fig1_dataset_size.png",
    "fig2_gail_lr.png",
    "fig3_learning_curves.png",
    "fig4_importance_sampling.png",
)
def make_fig1(
    selected: dict[str, dict[str, dict[str, Any]]], still: dict[str, float] | None = None
) -> plt.Figure:
    """Fig. 1: normalised return against the number of expert trajectories, per task."""
    title = "Fig. 1 — normalised return against the number of expert trajectories"
    if not selected:
        return empty_figure(title, "no task in the inputs")
    drawn = {task: [a for a in FIG1_ALGOS if a in algos] for task, algos in selected.items()}
    notes = {  # how long each trained, and which evaluation it is (the mode where recorded)
        task: sources_note(selected[task], drawn[task]) + scoring_note(selected[task], drawn[task])
        for task in selected
    }
    fig, axes = figure_grid(len(selected), title, footer_lines(notes))
    for ax, (task, algos) in zip(axes, selected.items()):
        panel_axes(ax, task, "number of expert trajectories", "normalised return")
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
            not_run(ax, ", ".join(FIG1_ALGOS))
            continue
        reference_lines(ax, (still or {}).get(task))
        ticks = {float(n) for a in drawn[task] for n in algos[a]["entry"]["table"]}
        ax.set_xticks(sorted(ticks.union(*(sizes for sizes, _ in published.values()))))
        missing(ax, [a for a in FIG1_ALGOS if a not in algos])
    # Legends fill columns first: ours on the first row, each published baseline under ours.
    handles = []
    for name in FIG1_ALGOS:
        handles.append(handle(name))
        if name in PUBLISHED_ALGOS:
            label = f"{PUBLISHED_LABELS[name]}, published"
            handles.append(handle(name, ls="--", mfc="none", lw=1.0, label=label))
        elif name == "gmmil":
            handles.append(plt.Line2D([], [], color="0.35", ls=":", label="expert 1, random 0"))
        else:
            handles.append(plt.Line2D([], [], alpha=0, label=" "))
    legend(fig, handles, ncol=len(FIG1_ALGOS))
    return fig


def make_fig2(
    selected: dict[str, dict[str, dict[str, Any]]], still: dict[str, float] | None = None
) -> plt.Figure:
    """Fig. 2: GAIL's normalised return at the largest size against its discriminator
    learning rate, GMMIL as a band; tasks without ``gail-lr*`` entries say "not run yet"."""
    title = "Fig. 2 — GAIL's sensitivity to its discriminator learning rate"
    if not selected:
        return empty_figure(title, "no task in the inputs")
    data = {task: lr_points(algos) for task, algos in selected.items()}
    notes = {}
    for task, algos in selected.items():
        lrs = sorted(
            (n for n in algos if n.startswith(GAIL_LR_PREFIX)),
            key=lambda n: gail_learning_rate(n, {}) or 0.0,
        )
        names = ["gmmil", "gail", *lrs]
        notes[task] = sources_note(algos, names) + scoring_note(algos, names) if data[task] else ""
    fig, axes = figure_grid(len(selected), title, footer_lines(notes))
    for ax, (task, pts) in zip(axes, data.items()):
        if pts is None:
            panel_axes(ax, task, "discriminator learning rate", "normalised return")
            not_run(ax, "gail-lr<value>")
            continue
        panel_axes(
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
        reference_lines(ax, (still or {}).get(task))
        missing(ax, [] if pts["gmmil"] else ["gmmil"])
    handles = [
        handle("gail", label="GAIL (λ = 0), mean ± std over seeds"),
        plt.Line2D([], [], color="C0", lw=6, alpha=0.35, label="GMMIL (no such rate), mean ± std"),
        plt.Line2D([], [], color="0.35", ls=":", label="expert = 1, random = 0"),
    ]
    legend(fig, handles, ncol=3)
    return fig


def _with_curves(algos: dict[str, dict[str, Any]], names: Sequence[str]) -> list[str]:
    return [a for a in names if a in algos and "eval_curve" in algos[a]["entry"]]


def make_fig3(
    selected: dict[str, dict[str, dict[str, Any]]], still: dict[str, float] | None = None
) -> plt.Figure:
    """Fig. 3: GMMIL's and GAIL's learning curves at the smallest and largest dataset size."""
    title = "Fig. 3 — learning curves, GMMIL against GAIL"
    if not selected:
        return empty_figure(title, "no task in the inputs")
    pairs = {task: _with_curves(algos, ("gmmil", "gail")) for task, algos in selected.items()}
    notes = {
        task: sources_note(selected[task], pairs[task])
        + scoring_note(selected[task], pairs[task], evaluation_curve)
        for task in selected
    }
    fig, axes = figure_grid(len(selected), title, footer_lines(notes))
    for ax, (task, algos) in zip(axes, selected.items()):
        sizes = curve_sizes([algos[a] for a in pairs[task]])
        ends = sorted({sizes[0], sizes[-1]}) if sizes else []
        sizes_txt = f" (n = {' and '.join(map(str, ends))})" if ends else ""
        panel_axes(
            ax, task + sizes_txt, "iteration (batches of trajectories)", "normalised eval. return"
        )
        if not pairs[task]:
            not_run(ax, "gmmil, gail")
            continue
        for name in pairs[task]:
            for size in ends:
                pts = curve_points(algos[name], size)
                if pts is None:
                    continue
                small = size == ends[0] and len(ends) > 1
                draw_curve(
                    ax,
                    pts,
                    STYLES[name]["color"],
                    f"{name}:n={size}",
                    ls="--" if small else "-",
                    lw=1.6,
                    marker="o" if len(pts["iteration"]) <= 30 else None,
                    ms=3,
                )
        reference_lines(ax, (still or {}).get(task))
        missing(ax, [a for a in ("gmmil", "gail") if a not in pairs[task]])
    handles = [  # legends fill columns first: GMMIL on the first row, GAIL on the second
        handle("gmmil", marker=None, label="GMMIL, largest n"),
        handle("gail", marker=None, label="GAIL (λ = 0), largest n"),
        handle("gmmil", marker=None, ls="--", label="GMMIL, smallest n"),
        handle("gail", marker=None, ls="--", label="GAIL (λ = 0), smallest n"),
        plt.Line2D([], [], color="0.5", lw=6, alpha=0.3, label="min–max over seeds"),
        plt.Line2D([], [], color="0.35", ls=":", label="expert = 1, random = 0"),
    ]
    legend(fig, handles, ncol=3)
    return fig


def make_fig4(
    selected: dict[str, dict[str, dict[str, Any]]], still: dict[str, float] | None = None
) -> plt.Figure:
    """Fig. 4: learning curves with several importance-weighted updates per batch (GMMIL-IS,
    GAIL-IS) at the largest dataset size; GMMIL and GAIL (one update) faint."""
    title = "Fig. 4 — several TRPO updates per batch (importance sampling)"
    if not selected:
        return empty_figure(title, "no task in the inputs")
    names = {
        task: _with_curves(algos, ("gmmil-is", "gail-is", "gmmil", "gail"))
        for task, algos in selected.items()
    }
    strong = {task: [a for a in names[task] if a.endswith("-is")] for task in selected}
    notes = {
        task: sources_note(selected[task], names[task])
        + scoring_note(selected[task], names[task], evaluation_curve)
        if strong[task]
        else ""
        for task in selected
    }
    updates = sorted(
        {
            int(selected[task][name]["entry"]["config"].get("updates_per_batch", 1))
            for task in selected
            for name in strong[task]
        }
    )
    fig, axes = figure_grid(len(selected), title, footer_lines(notes))
    for ax, (task, algos) in zip(axes, selected.items()):
        sizes = curve_sizes([algos[a] for a in strong[task]])
        size = sizes[-1] if sizes else None
        panel_axes(
            ax,
            f"{task} (n = {size})" if size else task,
            "iteration (batches of trajectories sampled)",
            "normalised eval. return",
        )
        if not strong[task]:
            not_run(ax, "gmmil-is, gail-is")
            continue
        for name in names[task]:
            pts = curve_points(algos[name], size)
            if pts is None:
                continue
            if name in strong[task]:
                draw_curve(ax, pts, STYLES[name]["color"], name, lw=1.8)
            else:
                draw_curve(
                    ax, pts, STYLES[name]["color"], name, lw=1.2, ls="--", alpha=0.45, shade=False
                )
        reference_lines(ax, (still or {}).get(task))
        missing(ax, [a for a in ("gmmil-is", "gail-is") if a not in strong[task]])
    k = "/".join(map(str, updates)) or "several"
    handles = [  # legends fill columns first: GMMIL on the first row, GAIL on the second
        handle("gmmil-is", marker=None, label=f"GMMIL-IS ({k} updates per batch)"),
        handle("gail-is", marker=None, label=f"GAIL-IS ({k} updates per batch)"),
        handle("gmmil", marker=None, ls="--", alpha=0.45, lw=1.2, label="GMMIL (1 update)"),
        handle("gail", marker=None, ls="--", alpha=0.45, lw=1.2, label="GAIL (1 update)"),
        plt.Line2D([], [], color="0.5", lw=6, alpha=0.3, label="min–max over seeds"),
        plt.Line2D([], [], color="0.35", ls=":", label="expert = 1, random = 0"),
    ]
    legend(fig, handles, ncol=3)
    return fig


FIGURES = dict(zip(FIGURE_FILES, (make_fig1, make_fig2, make_fig3, make_fig4)))


def write_figures(
    selected: dict[str, dict[str, dict[str, Any]]],
    out_dir: str | Path,
    still: dict[str, float] | None = None,
) -> list[Path]:
    """Draw the four figures of ``selected`` into ``out_dir`` (created if missing); with
    ``still`` (``{task: normalised level}``, ``still_levels``) the zero action's level on
    every panel of those tasks."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise FigureInputError(
            f"{out}: cannot create the output folder: {err.strerror or err}"
        ) from None
    written = []
    for filename, make in FIGURES.items():
        template = "{path}: cannot write: {reason}"
        path = save_png(make(selected, still), out / filename, DPI, FigureInputError, template)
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
    parser.add_argument(
        "--still-policy",
        metavar="JSON",
        help="the zero action's returns (experiments/still_policy.py's file, e.g. "
        "results/still-policy.json): draws that level on each panel of its tasks",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        sweeps = [(path, load_sweep(path)) for path in input_files(args.inputs)]
        selected = select_entries(sweeps)
        still = None
        if args.still_policy:
            still = still_levels(selected, load_still_policy(args.still_policy))
        for path in write_figures(selected, args.out, still):
            print(f"wrote {path}")
    except FigureInputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The look shared by the paper's four figures (``figures.py``): one label, colour and
marker per algorithm, the panel grid with a title, legend strip and footer notes (laid
out in inches by ``gmmil_jax.plotting``), and the panel decorations ("not run yet", the
missing algorithms, the expert and random reference lines).
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np
from figure_data import GAIL_LR_PREFIX, evaluation_table

from gmmil_jax.plotting import mean_band, panel_grid, plt, style_axes
from gmmil_jax.plotting import grid_shape as _grid_shape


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


PANEL_IN = (4.2, 3.2)
"""Width and height (inches) of one panel; a grid of at most ``MAX_COLUMNS`` columns."""


MAX_COLUMNS = 3


TOP_IN = 1.25
"""Height (inches) of the strip above the panels: figure title and legend."""


FOOTER_LINE_IN = 0.2
"""Height (inches) of one footer line (which training length each panel shows)."""


DPI = 100


NOT_RUN = "not run yet"


def grid_shape(num_panels: int) -> tuple[int, int]:
    """(rows, columns) of the panel grid: at most ``MAX_COLUMNS`` columns."""
    return _grid_shape(num_panels, MAX_COLUMNS)


def footer_in(footer_lines: int) -> float:
    return FOOTER_LINE_IN * footer_lines + (0.1 if footer_lines else 0.0)


def figure_pixels(num_panels: int, footer_lines: int = 0) -> tuple[int, int]:
    """(width, height) in pixels of a figure with ``num_panels`` panels and
    ``footer_lines`` lines of notes under them. Always ``MAX_COLUMNS`` panels wide, so
    that the legend fits; fewer panels are centred."""
    rows, cols = grid_shape(num_panels)
    height = PANEL_IN[1] * rows + TOP_IN + footer_in(footer_lines)
    return round(PANEL_IN[0] * MAX_COLUMNS * DPI), round(height * DPI)


def figure_grid(
    num_panels: int, title: str, footer: Sequence[str] = ()
) -> tuple[plt.Figure, list[plt.Axes]]:
    rows, cols = grid_shape(num_panels)
    width, height = figure_pixels(num_panels, len(footer))
    fig = plt.figure(figsize=(width / DPI, height / DPI), dpi=DPI)
    fig_w, fig_h = width / DPI, height / DPI
    gap_w, gap_h = 0.75, 0.8  # inches: y labels; x label + the next panel's title
    bottom_in = 0.5 + footer_in(len(footer))
    side_in = (fig_w - PANEL_IN[0] * cols) / 2  # centres a grid narrower than the figure
    axes = panel_grid(
        fig,
        rows,
        cols,
        left=side_in + 0.7,
        right=side_in + 0.2,
        top=TOP_IN + 0.1,
        bottom=bottom_in,
        wgap=gap_w,
        hgap=gap_h,
    )
    for ax in axes[num_panels:]:
        ax.set_visible(False)
    fig.suptitle(title, y=1 - 0.12 / fig_h, va="top", fontsize=12)
    for i, line in enumerate(footer):
        y = (0.1 + FOOTER_LINE_IN * (len(footer) - 1 - i)) / fig_h
        fig.text(0.7 / fig_w, y, line, fontsize=8, color="0.25", va="bottom")
    return fig, axes[: max(1, num_panels)]


def legend(fig: plt.Figure, handles: list, ncol: int) -> None:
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


def handle(algo: str, **kw) -> plt.Line2D:
    style = STYLES[algo]
    args = dict(color=style["color"], marker=style["marker"], lw=1.6, ms=5, label=style["label"])
    args.update(kw)
    return plt.Line2D([], [], **args)


def not_run(ax: plt.Axes, what: str = "") -> None:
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


def missing(ax: plt.Axes, names: Sequence[str]) -> None:
    """Name the algorithms a panel with some data lacks, in a line between its title and its
    frame (inside the frame it covered curves wherever it sat: mid-height is where GAIL's
    and BC's published rows cross)."""
    if names:
        ax.text(
            0.5,
            1.01,
            f"{NOT_RUN}: " + ", ".join(label_of(n) for n in names),
            ha="center",
            va="bottom",
            color="0.35",
            fontsize=7,
            transform=ax.transAxes,
        )
        ax.set_title(ax.get_title(), fontsize=ax.title.get_fontsize(), pad=13)


def panel_axes(ax: plt.Axes, title: str, xlabel: str, ylabel: str) -> None:
    style_axes(ax, title, xlabel, ylabel, title_size=9.5, label_size=8.5)


def reference_lines(ax: plt.Axes, still: float | None = None) -> None:
    """The expert (1) and random (0) levels, dotted; with ``still`` (the zero action's
    normalised return, ``still_levels``) also that level, dash-dotted and labelled at the
    panel's right edge: a curve at or under it has learned nothing that holding still does
    not already score (reacher's motionless arm: 0.81)."""
    ax.axhline(1.0, color="0.35", lw=0.9, ls=":", zorder=0)
    ax.axhline(0.0, color="0.6", lw=0.9, ls=":", zorder=0)
    if still is not None:
        ax.axhline(still, color="0.45", lw=0.9, ls="-.", zorder=0, gid="zero-action")
        ax.text(
            0.99,
            still,
            f"zero action {still:.2f}",
            transform=ax.get_yaxis_transform(),
            ha="right",
            va="bottom",
            fontsize=7,
            color="0.35",
        )


def length_label(name: str, chosen: dict[str, Any]) -> str:
    if name == "bc":
        return f"{chosen['length']:.0f} steps × {chosen['num_seeds']} seeds"
    cut = "" if chosen["entry"].get("complete", True) else ", cut by --max-minutes"
    return f"{chosen['length']:.0f} it. × {chosen['num_seeds']} seeds{cut}"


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
            labels = groups.setdefault(length_label(name, algos[name]), [])
            if label_of(name) not in labels:
                labels.append(label_of(name))
    return "; ".join(f"{', '.join(labels)} [{length}]" for length, labels in groups.items())


def scoring_note(
    algos: dict[str, dict[str, Any]],
    names: Sequence[str],
    evaluation: Callable[[dict[str, Any]], tuple[Any, str]] = evaluation_table,
) -> str:
    """Which evaluation the drawn algorithms' scores are (``evaluation(entry)[1]``:
    ``evaluation_table`` for points, ``evaluation_curve`` for curves; the mode where
    recorded), naming the shorter list: ``"; scored on the mode"``, ``"; on samples: GAIL
    (λ = 0), the others on the mode"``; ``""`` where none is drawn."""
    drawn = [label_of(n) for n in names if n in algos]
    sampled = [
        label_of(n)
        for n in names
        if n in algos and evaluation(algos[n]["entry"])[1] == "sampled"
    ]
    mode = [label for label in drawn if label not in sampled]
    if not drawn:
        return ""
    if not sampled or not mode:
        return "; scored on the mode" if not sampled else "; scored on samples"
    if len(mode) <= len(sampled):
        return f"; on the mode: {', '.join(mode)}, the others on samples"
    return f"; on samples: {', '.join(sampled)}, the others on the mode"


def footer_lines(notes: dict[str, str]) -> list[str]:
    """One line per distinct note of ``notes`` (``{task: note}``), naming its tasks."""
    groups: dict[str, list[str]] = {}
    for task, note in notes.items():
        if note:
            groups.setdefault(note, []).append(task)
    return [f"{', '.join(tasks)}: {note}" for note, tasks in groups.items()]


def empty_figure(title: str, what: str) -> plt.Figure:
    fig, axes = figure_grid(1, title)
    not_run(axes[0], what)
    return fig


def draw_curve(ax: plt.Axes, pts: dict[str, np.ndarray], color: str, gid: str, **kw) -> None:
    band = (pts["lo"], pts["hi"]) if kw.pop("shade", True) else None
    mean_band(ax, pts["iteration"], pts["mean"], band, color, 0.15, gid=gid, **kw)

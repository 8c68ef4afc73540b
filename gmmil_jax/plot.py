"""Learning curves of one or several runs in one PNG: ``python -m gmmil_jax.plot RUN [RUN ...]``.

``load_curves(run_dir)`` reads a run folder written by ``gmmil_jax.loop.train``
(``config.json`` and ``metrics.jsonl``) into numpy arrays; ``make_figure`` draws them;
``plot_runs`` saves that figure as a PNG. Panels, each only where some run has data:

================  ===========================================================  ==========
panel             quantity                                                     rows
================  ===========================================================  ==========
true return       ``eval_return``: mean true-reward return of the evaluation   evaluated
normalised score  (return − random) / (expert − random), from the expert record  evaluated
training return   ``train_return``: mean return of episodes finished in a batch  all
MMD²              ``mmd2``: GMMIL's squared MMD between policy and expert        all
================  ===========================================================  ==========

Each run is one colour: the mean over its seeds as a line, the min–max over seeds as a
band. The x axis is the iteration or the environment steps per seed (``--x``). Errors
the user can fix (not a run folder, no metrics yet, unwritable output) print one line
``error: …`` and exit 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from matplotlib.ticker import MaxNLocator

from gmmil_jax import experts
from gmmil_jax.plotting import mean_band, panel_grid, plt, save_png, style_axes
from gmmil_jax.plotting import grid_shape as _grid_shape

X_AXES = ("iteration", "env_steps")
X_LABELS = {"iteration": "iteration", "env_steps": "environment steps (per seed)"}
PANEL_TITLES = {
    "eval_return": "true return (evaluation)",
    "normalized_score": "normalised score",
    "train_return": "training return",
    "mmd2": "MMD²",
}
PANEL_SIZE_IN = (5.0, 3.6)
"""Width and height (inches) of one panel; the figure is a grid of at most 2 columns."""
DPI = 100


class PlotError(RuntimeError):
    """A run folder cannot be plotted, or the figure cannot be written."""


# ----------------------------------------------------------------------------- loading


def _read_rows(metrics_file: Path) -> list[dict[str, Any]]:
    """Rows of ``metrics.jsonl``; a partly written last line (a chunk being logged) is skipped."""
    lines = [line for line in metrics_file.read_text().splitlines() if line.strip()]
    rows = []
    for i, line in enumerate(lines):
        try:
            rows.append(json.loads(line))
        except ValueError:
            if i == len(lines) - 1:
                break
            raise PlotError(f"{metrics_file} line {i + 1} is not JSON") from None
    return rows


def _per_seed(rows: list[dict[str, Any]], name: str, num_seeds: int) -> np.ndarray:
    """``[N, S]`` float64 of metric ``name`` over ``rows`` (NaN where a row lacks it)."""
    out = np.full((len(rows), num_seeds), np.nan)
    for i, row in enumerate(rows):
        if name in row:
            values = np.atleast_1d(np.asarray(row[name], dtype=np.float64))
            out[i, : values.shape[0]] = values[:num_seeds]
    return out


def load_curves(run_dir: str | os.PathLike) -> dict[str, Any]:
    """Curves of one run folder as numpy arrays.

    Returns ``name`` (of the folder), ``path`` (as given), ``env``, ``algo``,
    ``num_seeds`` (S) and

    - ``iteration, env_steps [N]``: every logged iteration (env steps per seed),
    - ``train_return [N, S]`` and, if logged, ``mmd2 [N, S]`` (NaN where missing, e.g. a
      batch in which no episode finished),
    - ``eval_iteration, eval_env_steps [M]`` and ``eval_return [M, S]``: the evaluated
      rows (M may be 0),
    - ``normalized_score [M, S]`` where the task has an expert record, else ``None``.

    Raises ``PlotError`` for a folder without ``config.json`` or without metrics rows.
    """
    path = Path(run_dir)
    cfg_file = path / "config.json"
    if not cfg_file.is_file():
        raise PlotError(f"{path} is not a run folder (no config.json)")
    try:
        config = json.loads(cfg_file.read_text())["config"]
        env, algo = config["env"], config["algo"]
    except (ValueError, KeyError, TypeError) as err:
        raise PlotError(f"{cfg_file} is corrupt or of another version: {err}") from None
    metrics_file = path / "metrics.jsonl"
    rows = _read_rows(metrics_file) if metrics_file.is_file() else []
    if not rows:
        raise PlotError(
            f"{path} has no metrics yet (metrics.jsonl missing or empty): "
            "the first chunk of training has not finished"
        )
    num_seeds = int(config.get("num_seeds", len(rows[0].get("train_return", [0]))))
    evaluated = [row for row in rows if "eval_return" in row]
    curves: dict[str, Any] = dict(
        name=path.resolve().name,
        path=str(path),
        env=env,
        algo=algo,
        num_seeds=num_seeds,
        iteration=np.array([row["iteration"] for row in rows], dtype=np.int64),
        env_steps=np.array([row.get("env_steps", 0) for row in rows], dtype=np.int64),
        train_return=_per_seed(rows, "train_return", num_seeds),
        mmd2=_per_seed(rows, "mmd2", num_seeds) if any("mmd2" in r for r in rows) else None,
        eval_iteration=np.array([row["iteration"] for row in evaluated], dtype=np.int64),
        eval_env_steps=np.array([row.get("env_steps", 0) for row in evaluated], dtype=np.int64),
        eval_return=_per_seed(evaluated, "eval_return", num_seeds),
        normalized_score=None,
    )
    if experts.has_record(env):
        score = np.vectorize(lambda r: experts.normalized_score(env, float(r)), otypes=[float])
        curves["normalized_score"] = (
            score(curves["eval_return"]) if evaluated else np.zeros((0, num_seeds))
        )
    return curves


# ----------------------------------------------------------------------------- drawing


def panels_for(curves_list: Sequence[dict[str, Any]]) -> list[str]:
    """The panels to draw: true and training return always, the score and MMD² where any
    run has them."""
    panels = ["eval_return"]
    if any(c.get("normalized_score") is not None for c in curves_list):
        panels.append("normalized_score")
    panels.append("train_return")
    if any(c.get("mmd2") is not None for c in curves_list):
        panels.append("mmd2")
    return panels


def grid_shape(num_panels: int) -> tuple[int, int]:
    """(rows, columns) of the panel grid: at most two columns."""
    return _grid_shape(num_panels, 2)


def figure_pixels(num_panels: int, dpi: int = DPI) -> tuple[int, int]:
    """(width, height) in pixels of the PNG with ``num_panels`` panels."""
    rows, cols = grid_shape(num_panels)
    return round(PANEL_SIZE_IN[0] * cols * dpi), round(PANEL_SIZE_IN[1] * rows * dpi)


def _xy(curves: dict[str, Any], panel: str, x: str) -> tuple[np.ndarray, np.ndarray | None]:
    """(x [N], values [N, S]) of ``panel``; values None where the run lacks the metric."""
    values = curves.get(panel)
    if panel in ("eval_return", "normalized_score"):
        xs = curves["eval_" + x]
    else:
        xs = curves[x]
    return xs, values


def _mean_min_max(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, min and max over seeds of ``values [N, S]``, ignoring NaN (all-NaN rows: NaN)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows stay NaN
        return np.nanmean(values, 1), np.nanmin(values, 1), np.nanmax(values, 1)


def make_figure(curves_list: Sequence[dict[str, Any]], x: str = "iteration") -> plt.Figure:
    """One figure: a panel per quantity of ``panels_for``, one colour per run (mean line,
    min–max band over seeds), and one legend (run name and algorithm) above the panels."""
    if x not in X_AXES:
        raise PlotError(f"--x must be one of {', '.join(X_AXES)}, got '{x}'")
    if not curves_list:
        raise PlotError("no run to plot")
    panels = panels_for(curves_list)
    rows, cols = grid_shape(len(panels))
    width, height = figure_pixels(len(panels))
    fig = plt.figure(figsize=(width / DPI, height / DPI), dpi=DPI)
    # Margins in inches, so that the layout holds for any grid. The legend gets its own
    # strip at the top so that it never covers a curve.
    legend_in = 0.35 + 0.2 * math.ceil(len(curves_list) / 2)  # title row + entry rows
    axes = panel_grid(
        fig, rows, cols, left=0.75, right=0.2, top=legend_in + 0.3, bottom=0.5, wgap=0.8, hgap=0.8
    )
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    tasks = {c["env"] for c in curves_list}
    names = [c["name"] for c in curves_list]
    handles = []
    for i, curves in enumerate(curves_list):
        colour = colours[i % len(colours)]
        # Two folders of one name (runs/a/x, runs/b/x) are told apart by their paths.
        name = curves["name"] if names.count(curves["name"]) == 1 else curves.get("path", "?")
        details = f"{curves['env']}, {curves['algo']}" if len(tasks) > 1 else curves["algo"]
        label = f"{name} ({details})"
        for ax, panel in zip(axes, panels):
            xs, values = _xy(curves, panel, x)
            if values is None or values.size == 0:
                continue
            mean, lo, hi = _mean_min_max(values)
            marker = "o" if len(xs) <= 30 else None
            band = (lo, hi) if values.shape[1] > 1 else None
            mean_band(ax, xs, mean, band, colour, 0.2, lw=1.6, marker=marker, ms=3)
        handles.append(plt.Line2D([], [], color=colour, lw=1.6, label=label))
    for ax, panel in zip(axes, panels):
        style_axes(ax, PANEL_TITLES[panel], X_LABELS[x])
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        if not ax.lines:
            ax.text(0.5, 0.5, "no data yet", ha="center", va="center", transform=ax.transAxes)
        elif panel == "mmd2":
            finite = np.concatenate(
                [ln.get_ydata()[np.isfinite(ln.get_ydata())] for ln in ax.lines]
            )
            if finite.size and np.all(finite > 0):
                ax.set_yscale("log")
        if panel == "normalized_score" and ax.lines:
            ax.axhline(1.0, color="0.5", lw=0.8, ls="--")  # the expert
    for ax in axes[len(panels) :]:
        ax.set_visible(False)
    fig.legend(
        handles=handles,
        loc="upper center",
        ncol=min(2, len(handles)),
        fontsize=9,
        frameon=False,
        title=", ".join(sorted(tasks)),
        title_fontsize=9,
    )
    return fig


def plot_runs(
    curves_list: Sequence[dict[str, Any]], out_path: str | os.PathLike, x: str = "iteration"
) -> Path:
    """Draw ``curves_list`` (from ``load_curves``) into the PNG ``out_path``; returns its path.

    The image is ``figure_pixels(len(panels_for(curves_list)))`` pixels. Raises
    ``PlotError`` when ``out_path`` is not a ``.png`` or cannot be written.
    """
    out = Path(out_path)
    if out.suffix.lower() != ".png":
        raise PlotError(f"--out must be a .png file, got {out}")
    if not out.parent.is_dir():
        raise PlotError(f"cannot write {out}: folder {out.parent} does not exist")
    fig = make_figure(curves_list, x)
    return save_png(fig, out, DPI, PlotError, "cannot write {path}: {reason}")


# ----------------------------------------------------------------------------- command line


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m gmmil_jax.plot",
        description=(
            "Learning curves of training runs in one PNG: true (evaluation) return, "
            "normalised score, training return and MMD², mean over seeds with a min–max band."
        ),
    )
    parser.add_argument("runs", nargs="+", metavar="RUN", help="run folders (runs/<name>)")
    parser.add_argument(
        "--out",
        default=None,
        help="PNG to write (default: RUN/curves.png for one run, curves.png for several)",
    )
    parser.add_argument(
        "--x", choices=X_AXES, default="iteration", help="x axis: iteration or env steps per seed"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = args.out or (Path(args.runs[0]) / "curves.png" if len(args.runs) == 1 else "curves.png")
    try:
        curves_list = [load_curves(run) for run in args.runs]
        path = plot_runs(curves_list, out, x=args.x)
    except PlotError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The plotting core shared by ``gmmil_jax.plot`` (a run's curves) and
``experiments/figures.py`` (the paper's figures): headless matplotlib, a panel grid laid
out in inches, one axis style, a mean line with its band, and PNG writing with one-line
errors.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

import matplotlib

matplotlib.use("Agg")  # files only, never a window (headless machines)

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def grid_shape(num_panels: int, max_columns: int) -> tuple[int, int]:
    """(rows, columns) of a grid of ``num_panels`` panels (at least one) in at most
    ``max_columns`` columns."""
    cols = max(1, min(max_columns, num_panels))
    return math.ceil(max(1, num_panels) / cols), cols


def panel_grid(
    fig: plt.Figure,
    rows: int,
    cols: int,
    *,
    left: float,
    right: float,
    top: float,
    bottom: float,
    wgap: float,
    hgap: float,
) -> list[plt.Axes]:
    """``rows × cols`` axes of ``fig`` with margins and gaps in inches (so that the layout
    holds for any grid): ``left``/``right``/``top``/``bottom`` around the grid, ``wgap``
    between columns (y labels), ``hgap`` between rows (x label and the next title)."""
    fig_w, fig_h = fig.get_size_inches()
    axes_w = (fig_w - left - right - wgap * (cols - 1)) / cols
    axes_h = (fig_h - top - bottom - hgap * (rows - 1)) / rows
    fig.subplots_adjust(
        left=left / fig_w,
        right=1.0 - right / fig_w,
        bottom=bottom / fig_h,
        top=1.0 - top / fig_h,
        wspace=wgap / axes_w,
        hspace=hgap / axes_h,
    )
    return list(fig.subplots(rows, cols, squeeze=False).ravel())


def style_axes(
    ax: plt.Axes,
    title: str,
    xlabel: str,
    ylabel: str | None = None,
    *,
    title_size: float = 10,
    label_size: float = 9,
) -> None:
    """Title, axis labels, small ticks and a light grid: every panel of every figure."""
    ax.set_title(title, fontsize=title_size)
    ax.set_xlabel(xlabel, fontsize=label_size)
    if ylabel is not None:
        ax.set_ylabel(ylabel, fontsize=label_size)
    ax.tick_params(labelsize=8)
    ax.grid(alpha=0.3)


def mean_band(
    ax: plt.Axes,
    x: np.ndarray,
    mean: np.ndarray,
    band: tuple[np.ndarray, np.ndarray] | None,
    color: str,
    band_alpha: float,
    **line,
) -> None:
    """A mean line (``line``: matplotlib's keywords) and, where ``band`` is (lo, hi), the
    spread around it in the same colour, ``band_alpha`` opaque."""
    ax.plot(x, mean, color=color, **line)
    if band is not None:
        ax.fill_between(x, band[0], band[1], color=color, alpha=band_alpha, lw=0)


def save_png(
    fig: plt.Figure, path: Path, dpi: int, error: Callable[[str], Exception], template: str
) -> Path:
    """Write ``fig`` as the PNG ``path`` and close it; an OSError becomes ``error`` of
    ``template`` (with ``{path}`` and ``{reason}``), one line."""
    try:
        fig.savefig(path, dpi=dpi, format="png")
    except OSError as err:
        raise error(template.format(path=path, reason=err.strerror or err)) from None
    finally:
        plt.close(fig)
    return path

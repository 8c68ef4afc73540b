"""Markdown tables of normalised scores from sweep results.

    python experiments/report.py results/cartpole.json results/protocol/acrobot.json

One table per file: two rows per algorithm, the evaluation on the policy's mode (the
released GAIL pipeline's score, to set beside published rows) and on sampled actions
(results written before both were recorded have the sampled row only), a column per
dataset size, each cell the mean ± std over seeds of (return − random) / (expert −
random), then the iterations, the commit that made the row (``+dirty`` where the code
differed from it), and the algorithm's compile + run time.

    python experiments/report.py --summary results/mujoco-cpu results/mujoco-cpu-s24 ...

``--summary`` is one table per task over all the files (folders give their ``<task>.json``
files): for every algorithm and dataset size the best-trained cell any file has
(``best_cells`` in ``figure_data.py``: mode-scored first, then the most iterations done),
each with its length and seeds, beside the published rows of the same algorithms
(normalised with GAIL's expert and our random return, as in RESULTS.md). Bad input is one
line ``error: <file>: <what is wrong>`` and status 2, as for ``figures.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # its siblings, also when loaded by path
from figure_data import (  # noqa: E402
    PUBLISHED,
    PUBLISHED_ALGOS,
    FigureInputError,
    best_cells,
    input_files,
    load_sweep,
    normalise,
)
from figure_style import STYLES, label_of  # noqa: E402


def table(path: Path) -> str:
    """The markdown table of one ``results/<task>.json``."""
    result = json.loads(path.read_text())
    sizes = [str(n) for n in result["sizes"]]
    device = result.get("environment", {}).get("device", "?")
    lines = [
        f"**{result['task']}** (`{path}`; {len(result['seeds'])} seeds; {device})",
        "",
        "| algorithm | evaluation | "
        + " | ".join(f"{n} traj." for n in sizes)
        + " | iterations | commit | wall (compile + run) |",
        "|---|---|" + "---|" * (len(sizes) + 3),
    ]
    default_commit = result.get("environment", {}).get("commit") or "?"
    for algo, entry in result["algorithms"].items():
        iters = entry["config"].get("iterations", "–") if algo != "bc" else "–"
        wall = f"{entry['compile_s']:.0f} + {entry['run_s']:.0f} s"
        commit = entry.get("commit") or f"{default_commit} (file)"
        commit += "+dirty" if entry.get("commit_state") == "dirty" else ""
        for label, key in (("mode", "table_deterministic"), ("sampled", "table")):
            if key not in entry:
                continue
            cells = [
                f"{entry[key][n]['mean']:.2f} ± {entry[key][n]['std']:.2f}"
                if n in entry[key]
                else "–"
                for n in sizes
            ]
            lines.append(
                f"| {algo} | {label} | " + " | ".join(cells) + f" | {iters} | {commit} | {wall} |"
            )
    return "\n".join(lines)


def _number(x: float) -> str:
    """A return as RESULTS.md writes it: 3,326.0, -43.0, -4.06."""
    return f"{x:,.1f}" if abs(x) >= 10 else f"{x:.2f}"


def _cell_text(name: str, cell: dict) -> str:
    """``0.54 ± 0.09 · 255 it. (cut) · 3 seeds`` (BC: its gradient steps); ``· sampled``
    where the mode was not scored."""
    unit = "steps" if name == "bc" else "it."
    text = f"{cell['mean']:.2f} ± {cell['std']:.2f} · {cell['length']:g} {unit}"
    text += "" if cell["complete"] else " (cut)"
    text += f" · {cell['num_seeds']} seed{'s' if cell['num_seeds'] != 1 else ''}"
    return text + ("" if cell["scoring"] == "mode" else " · sampled")


def summary(paths: list[Path]) -> str:
    """One markdown table per task of ``best_cells`` over the sweep files ``paths``: our rows
    in ``STYLES`` order (then others), then the published rows of the algorithms we have and
    always GAIL's (the comparison the paper makes), each normalised with our random return."""
    cells = best_cells([(p, load_sweep(p)) for p in paths])
    blocks = []
    for task, algos in cells.items():
        if not algos:
            continue
        pub = PUBLISHED.get(task)
        ours = {n for by_size in algos.values() for n in by_size}
        sizes = sorted(ours | set(pub["sizes"] if pub else ()))
        cells_of_task = [c for by_size in algos.values() for c in by_size.values()]
        first = cells_of_task[0]
        head = f"ours: expert {_number(first['expert'])}, random {_number(first['random'])}"
        scales = {(c["expert"], c["random"]) for c in cells_of_task}
        if len(scales) > 1:  # files of older expert records: each cell is its own file's scale
            head += f" in the first file; {len(scales)} expert records among the files"
        if pub:
            head += f"; published: GAIL's expert {pub['expert']:,.2f}"
        lines = [
            f"**{task}** ({head})",
            "",
            "| algorithm | " + " | ".join(str(n) for n in sizes) + " |",
            "|---|" + "---|" * len(sizes),
        ]
        order = [a for a in STYLES if a in algos] + [a for a in algos if a not in STYLES]
        for name in order:
            label = label_of(name)
            row = [_cell_text(name, algos[name][n]) if n in algos[name] else "–" for n in sizes]
            lines.append(f"| {label}, ours | " + " | ".join(row) + " |")
        for name in (a for a in PUBLISHED_ALGOS if pub and (a in algos or a == "gail")):
            scores = normalise(pub[name], pub["expert"], first["random"])
            by_size = dict(zip(pub["sizes"], scores))
            row = [f"{by_size[n]:.2f}" if n in by_size else "–" for n in sizes]
            lines.append(f"| {STYLES[name]['label']}, published | " + " | ".join(row) + " |")
        used = sorted({str(c["path"]) for c in cells_of_task})
        lines += ["", "From: " + ", ".join(f"`{u}`" for u in used)]
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "files", nargs="+", type=Path, help="results/<task>.json files (or folders with --summary)"
    )
    p.add_argument(
        "--summary",
        action="store_true",
        help="one table per task: each algorithm's best-trained cell per size over all files",
    )
    args = p.parse_args()
    try:
        if args.summary:
            print(summary(input_files(args.files)))
        else:
            print("\n\n".join(table(f) for f in args.files))
    except FigureInputError as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()

"""Markdown tables of normalised scores from sweep results.

    python experiments/report.py results/cartpole.json results/protocol/acrobot.json

One table per file: a row per algorithm, a column per dataset size, each cell the mean ±
std over seeds of (return − random) / (expert − random), then the iterations, seeds,
device and the algorithm's compile + run time.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def table(path: Path) -> str:
    """The markdown table of one ``results/<task>.json``."""
    result = json.loads(path.read_text())
    sizes = [str(n) for n in result["sizes"]]
    device = result.get("environment", {}).get("device", "?")
    lines = [
        f"**{result['task']}** (`{path}`; {len(result['seeds'])} seeds; {device})",
        "",
        "| algorithm | "
        + " | ".join(f"{n} traj." for n in sizes)
        + " | iterations | wall (compile + run) |",
        "|---|" + "---|" * (len(sizes) + 2),
    ]
    for algo, entry in result["algorithms"].items():
        cells = [
            f"{entry['table'][n]['mean']:.2f} ± {entry['table'][n]['std']:.2f}"
            if n in entry["table"]
            else "–"
            for n in sizes
        ]
        iters = entry["config"].get("iterations", "–") if algo != "bc" else "–"
        wall = f"{entry['compile_s']:.0f} + {entry['run_s']:.0f} s"
        lines.append(f"| {algo} | " + " | ".join(cells) + f" | {iters} | {wall} |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("files", nargs="+", type=Path, help="results/<task>.json files")
    args = p.parse_args()
    print("\n\n".join(table(f) for f in args.files))


if __name__ == "__main__":
    main()

"""Markdown tables of normalised scores from sweep results.

    python experiments/report.py results/cartpole.json results/protocol/acrobot.json

One table per file: two rows per algorithm, the evaluation on the policy's mode (the
released GAIL pipeline's score, to set beside published rows) and on sampled actions
(results written before both were recorded have the sampled row only), a column per
dataset size, each cell the mean ± std over seeds of (return − random) / (expert −
random), then the iterations, the commit that made the row (``+dirty`` where the code
differed from it), and the algorithm's compile + run time.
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


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("files", nargs="+", type=Path, help="results/<task>.json files")
    args = p.parse_args()
    print("\n\n".join(table(f) for f in args.files))


if __name__ == "__main__":
    main()

"""What a hold of the accelerator queue (``gpu_queue.py``) sends back: ``pack(root, out)``.

Each group of finished pieces under ``<root>/work`` goes into ``<out>/<group>.tar.gz``
(at most ``MAX_FILE`` each: what one file back from ``$OUT`` may weigh; checkpoints that
do not fit stay behind, all but their curves.json), beside ``queue.log`` and ``queue.json``.
"""

from __future__ import annotations

import shutil
import tarfile
from pathlib import Path

GROUPS = ("experts", "bench", "sweep", "figs", "extra")
MAX_FILE = 16 * 2**20  # what one file back from $OUT may weigh
DEMOS_KEPT = 8 * 2**20  # larger demonstration sets stay behind (their recipe is in expert.json)


def pack(root: Path, out: Path) -> list[str]:
    """Each group's finished pieces as ``<out>/<group>.tar.gz``, plus the log and status."""
    work = root / "work"
    out.mkdir(parents=True, exist_ok=True)
    notes = []

    def keep(path: Path, no_ckpt: bool) -> bool:
        rel = path.relative_to(work).parts
        if rel[0] == "experts" and len(rel) > 1 and rel[1].endswith(".new"):
            return False  # training in progress
        if path.name == "demos.npz" and path.stat().st_size > DEMOS_KEPT:
            return False
        # without the checkpoints, their curves still go (a few kB: the record of a stopped run)
        return not (no_ckpt and len(rel) > 1 and rel[1] == "ckpt" and path.name != "curves.json")

    for group in GROUPS:
        if not (work / group).is_dir():
            continue
        target = out / f"{group}.tar.gz"
        ckpt = work / group / "ckpt"
        raw = sum(f.stat().st_size for f in ckpt.rglob("*") if f.is_file()) if ckpt.is_dir() else 0
        tries = (False, True) if raw <= 4 * MAX_FILE else (True,)  # hopeless: not even tried
        if raw > 4 * MAX_FILE:
            notes.append(f"{group}: checkpoints left out ({raw >> 20} MiB before compression)")
        for no_ckpt in tries:
            tmp = target.with_suffix(".part")
            with tarfile.open(tmp, "w:gz") as tar:
                for path in sorted((work / group).rglob("*")):
                    try:
                        if path.is_file() and keep(path, no_ckpt):
                            tar.add(path, arcname=str(path.relative_to(work)))
                    except (OSError, tarfile.TarError):  # removed while we read it
                        pass
            if tmp.stat().st_size <= MAX_FILE or no_ckpt:
                tmp.replace(target)
                break
            notes.append(f"{group}: checkpoints left out ({tmp.stat().st_size >> 20} MiB)")
        if target.stat().st_size > MAX_FILE:
            notes.append(f"{group}: {target.stat().st_size >> 20} MiB, over the limit")
    for name in ("queue.log", "queue.json"):
        if (root / name).is_file():
            shutil.copy2(root / name, out / name)
    return notes

"""The run folder: where a run lives on disk and what is written there.

    <run_dir>/<name>/config.json     resolved config, environment, task spec (write_config)
                     metrics.jsonl   one row per iteration, per-seed lists (append_jsonl)
                     checkpoints/    orbax steps (gmmil_jax.checkpoints)
                     tb/             TensorBoard scalars (open_board, write_board)
                     summary.json    final evaluation, timings, environment (write_json)

Everything that writes or reads a run (``gmmil_jax.loop.train``, ``gmmil_jax.bc``,
``gmmil_jax.render``, the expert app, the plots) goes through these helpers; nothing
here knows about the compiled trainer.
"""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from gmmil_jax import checkpoints, distributed, experts
from gmmil_jax.config import TrainConfig, from_dict, to_dict


class RunFolderError(RuntimeError):
    """The run folder cannot be created, exists already, or is not a run."""


def _git_commit() -> str | None:
    """GMMIL_COMMIT when set (the accelerator's copy has no usable .git), else git's HEAD."""
    if os.environ.get("GMMIL_COMMIT"):
        return os.environ["GMMIL_COMMIT"]
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
        )
        return out.stdout.strip() or os.environ.get("GMMIL_COMMIT")
    except (OSError, subprocess.SubprocessError):
        return os.environ.get("GMMIL_COMMIT")


CODE_PATHS = ("gmmil_jax", "experiments", "pyproject.toml")
"""What makes a result: a change under these paths makes the tree dirty (notes do not)."""


def commit_state(repo: str | Path | None = None) -> str:
    """'clean', 'dirty' or 'unknown': whether the code that runs is the commit recorded.

    Dirty: ``git status`` lists a change (tracked or untracked, ignored files aside) under
    ``CODE_PATHS`` of the repository holding ``repo`` (default: this package's). Where
    GMMIL_COMMIT names the commit (a copy without .git), GMMIL_COMMIT_STATE says it, or a
    GMMIL_COMMIT ending in '-dirty' (``git describe --always --dirty``); else 'unknown'."""
    if os.environ.get("GMMIL_COMMIT") and repo is None:
        if os.environ.get("GMMIL_COMMIT_STATE") in ("clean", "dirty"):
            return os.environ["GMMIL_COMMIT_STATE"]
        return "dirty" if os.environ["GMMIL_COMMIT"].endswith("-dirty") else "unknown"
    cwd = Path(repo) if repo is not None else Path(__file__).resolve().parent
    try:
        top = subprocess.run(
            ["git", "rev-parse", "--show-toplevel"],
            cwd=cwd, capture_output=True, text=True, timeout=10,
        )
        if top.returncode:
            return "unknown"
        out = subprocess.run(
            ["git", "status", "--porcelain", "--", *CODE_PATHS],
            cwd=top.stdout.strip(), capture_output=True, text=True, timeout=30,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if out.returncode:
        return "unknown"
    return "dirty" if out.stdout.strip() else "clean"


@functools.cache
def code_version() -> tuple[str | None, str]:
    """(commit, commit_state) of the code this process runs, read once, at the first call.

    Python reads its modules when it starts, so what a run executes is the tree as it was
    then: a later change under the checkout (another job writing an expert into
    ``gmmil_jax/experts``, an edit, a commit) must not turn the record written at the end of
    a long run (``summary.json``, ``expert.json``) into something its start did not run."""
    return _git_commit(), commit_state()


def environment_info() -> dict[str, Any]:
    """Device, versions, commit and whether the code was that commit's (``commit_state``,
    as at the process's first record: ``code_version``), recorded beside every result."""
    commit, state = code_version()
    dev = jax.devices()[0]
    return dict(
        device=f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
        num_devices=jax.device_count(),
        num_processes=jax.process_count(),
        jax_version=jax.__version__,
        python=sys.version.split()[0],
        commit=commit,
        commit_state=state,
    )


def eval_summary(
    task: str, returns: np.ndarray, returns_deterministic: np.ndarray | None = None
) -> dict[str, Any]:
    """Per-run mean/std of evaluation returns ``[S, E]`` (sampled actions) and, where the
    task has an expert record, the normalised score (return − random) / (expert − random);
    the same with ``_deterministic`` for the evaluation on the policy's mode."""

    def part(r, suffix):
        means = r.mean(axis=1)
        return {
            f"eval_return{suffix}_mean": [float(x) for x in means],
            f"eval_return{suffix}_std": [float(x) for x in r.std(axis=1)],
            f"normalized_score{suffix}": (
                [experts.normalized_score(task, float(x)) for x in means]
                if experts.has_record(task)
                else None
            ),
        }

    out = part(np.asarray(returns), "")
    if returns_deterministic is not None:
        out.update(part(np.asarray(returns_deterministic), "_deterministic"))
    return out


def cpu_warning(config: TrainConfig) -> str | None:
    """A warning with a time estimate when a MuJoCo task is about to train on the CPU.

    The estimate is env steps ÷ the task's measured CPU rate
    (``envs.mujoco.CPU_ENV_STEPS_PER_S``, random actions, 2-core machine); the policy
    update adds to it, so it is a lower bound.
    """
    from gmmil_jax.envs import resolve_backend
    from gmmil_jax.envs.mujoco import CPU_ENV_STEPS_PER_S, CPU_ENV_STEPS_PER_S_C

    if jax.default_backend() != "cpu" or config.algo == "bc":
        return None
    backend = resolve_backend(config.backend)
    rate = (CPU_ENV_STEPS_PER_S_C if backend == "mujoco" else CPU_ENV_STEPS_PER_S).get(config.env)
    if rate is None:
        return None
    steps = config.iterations * config.batch_size * config.num_seeds
    hours = steps / rate / 3600.0
    if hours < 0.1:
        return None
    physics = ""
    if config.physics != "faithful":  # the rates were measured with faithful physics
        physics = f" with faithful physics ('{config.physics}' is quicker: NOTES item 19)"
    return (
        f"{config.env} on a CPU-only machine: {steps:,} env steps take at least "
        f"{hours:.1f} h here{physics} on {backend} (measured {rate:,.0f} steps/s on a 2-core "
        "CPU); use a "
        "GPU, or fewer --iterations/--num-envs for a trial"
    )


def new_run_dir(config: TrainConfig) -> Path:
    """``<run_dir>/<name>``, created; refuses to reuse an existing run's folder.

    With several processes, process 0 names and creates it and every process gets that
    path (or process 0's error)."""
    name = config.name or f"{config.env}-{config.algo}-{time.strftime('%Y%m%d-%H%M%S')}"
    check_run_name(name, "--name")
    path = Path(config.run_dir) / distributed.broadcast_string(name)
    error = ""
    if distributed.is_main_process():
        try:
            create_run_dir(path)
        except RunFolderError as err:
            error = str(err)
    error = distributed.broadcast_string(error)
    if error:
        raise RunFolderError(error)
    return path


CLAIM_FILE = ".claimed"
"""Created with O_EXCL in every new run folder: of two processes starting the same name,
one gets it and the other fails before writing anything."""


def check_run_name(name: str, flag: str) -> None:
    """``RunFolderError`` unless ``name`` is one folder name (the run stays inside
    ``--run-dir``: no separator, no '..', not absolute)."""
    if not name or name in (".", "..") or "/" in name or os.sep in name:
        raise RunFolderError(
            f"{flag} '{name}' must be a plain folder name: runs stay inside --run-dir "
            "(use --run-dir to put them elsewhere)"
        )


def create_run_dir(path: Path) -> None:
    already = RunFolderError(
        f"run folder {path} already exists; pass --resume {path.name} to continue it "
        "or choose another --name"
    )
    if path.exists() and any(path.iterdir()):
        raise already
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd = os.open(path / CLAIM_FILE, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        os.write(fd, f"{os.getpid()}\n".encode())
        os.close(fd)
    except FileExistsError:  # another process claimed it between the check and here
        raise already from None
    except OSError as err:
        raise RunFolderError(f"cannot write the run folder {path}: {err.strerror}") from None


def latest_run(run_dir: str | Path) -> Path:
    """Most recently modified run folder under ``run_dir`` that can be resumed: a
    config.json and a checkpoint (a start aborted before its first checkpoint is not)."""
    runs = [
        p
        for p in Path(run_dir).glob("*/config.json")
        if checkpoints.latest_step(p.parent / "checkpoints") is not None
    ]
    if not runs:
        raise RunFolderError(
            f"no run to resume in {run_dir}/ (no */config.json with a checkpoint)"
        )
    return max(runs, key=lambda p: p.stat().st_mtime).parent


def load_run_config(path: Path) -> TrainConfig:
    """The resolved config a run folder was started with."""
    cfg_file = path / "config.json"
    if not cfg_file.is_file():
        raise RunFolderError(f"{path} is not a run folder (no config.json)")
    try:
        data = json.loads(cfg_file.read_text())
        return from_dict(TrainConfig, data["config"])
    except (ValueError, KeyError, TypeError) as err:
        raise RunFolderError(f"{cfg_file} is corrupt or of another version: {err}") from None


def append_jsonl(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("a") as f:
        for row in rows:
            f.write(json.dumps(row) + "\n")
        f.flush()
        os.fsync(f.fileno())


def truncate_metrics(path: Path, iteration: int) -> None:
    """Drop rows past ``iteration`` (written after the checkpoint a resume starts from)."""
    if not path.exists():
        return
    keep = [
        line
        for line in path.read_text().splitlines()
        if line.strip() and json.loads(line).get("iteration", 0) <= iteration
    ]
    path.write_text("".join(line + "\n" for line in keep))


def metric_rows(metrics: dict[str, np.ndarray], first_iteration: int, batch: int) -> list[dict]:
    """One JSON row per iteration: per-seed lists and their mean."""
    k = next(iter(metrics.values())).shape[1]
    rows = []
    for j in range(k):
        it = first_iteration + j + 1
        row: dict[str, Any] = dict(iteration=it, env_steps=it * batch)
        for name, value in metrics.items():
            per_seed = [float(v) for v in value[:, j]]
            row[name] = per_seed
        rows.append(row)
    return rows


def fmt(x: float) -> str:
    return "nan" if not np.isfinite(x) else f"{x:.1f}"


def eta(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class _LazyBoard:
    """A tensorboardX ``SummaryWriter`` on ``logdir`` made at the first scalar: a run
    that stops before its first chunk is written (divergence, Ctrl-C) adds no events file
    to its folder."""

    def __init__(self, writer_cls, logdir: str):
        self._writer_cls, self._logdir, self._writer = writer_cls, logdir, None

    def add_scalar(self, name: str, value: float, step: int) -> None:
        if self._writer is None:
            self._writer = self._writer_cls(self._logdir)
        self._writer.add_scalar(name, value, step)

    def flush(self) -> None:
        if self._writer is not None:
            self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()


def open_board(path: Path):
    """A TensorBoard writer on ``<run>/tb`` (tensorboardX; its events file is made at the
    first scalar), or None where it is missing."""
    try:
        from tensorboardX import SummaryWriter
    except ImportError:
        return None
    return _LazyBoard(SummaryWriter, os.fspath(path / "tb"))


def write_board(board, rows: list[dict[str, Any]]) -> None:
    """Seed-mean scalars of every metric row (and the evaluation where there is one)."""
    if board is None:
        return
    for row in rows:
        for name, value in row.items():
            if isinstance(value, list) and value and np.isfinite(value).any():
                board.add_scalar(name, float(np.nanmean(value)), row["iteration"])
    board.flush()


def write_config(path: Path, config: TrainConfig, **extra: Any) -> None:
    """``<run>/config.json``: the resolved config, the environment and ``extra`` (e.g. the
    task spec), the file a resume restarts from."""
    meta = dict(config=to_dict(config), environment=environment_info(), **extra)
    (path / "config.json").write_text(json.dumps(meta, indent=2))


def write_json(file: Path, record: dict[str, Any]) -> None:
    """``record`` as indented JSON (``summary.json``)."""
    file.write_text(json.dumps(record, indent=2))

"""The hooks ``train`` runs after each chunk: the run folder (with the best evaluation's
networks where ``keep_best``), the progress line.

Only process 0 writes metrics and TensorBoard and logs; the checkpoint is collective.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np

from gmmil_jax import checkpoints, distributed, experts, runs
from gmmil_jax.config import TrainConfig
from gmmil_jax.loop.core import Hook, Progress, to_host
from gmmil_jax.trainer import WARM_START_FIELDS

__all__ = ["BEST_DIR", "BEST_FILE", "RunFolder", "best_record", "progress_line"]

BEST_DIR, BEST_FILE = "best", "best.json"
"""In a run folder with ``keep_best``: the networks (``WARM_START_FIELDS``, every seed) of
the best evaluation so far, and its record ``{"iteration", "seed", "eval_return"}``
(``seed``: index of the best seed; ``eval_return``: its mean sampled return)."""


def best_record(path: Path) -> dict | None:
    """The ``best.json`` of run folder ``path`` (None where no evaluation was kept)."""
    file = Path(path) / BEST_FILE
    return json.loads(file.read_text()) if file.is_file() else None


class RunFolder:
    """The hook that writes a run folder after each chunk: metric rows (with the
    evaluation) to ``metrics.jsonl``, a checkpoint, TensorBoard scalars. Only process 0
    writes metrics and TensorBoard (``board`` None elsewhere); the checkpoint is
    collective. ``last_saved`` is the newest checkpoint's iteration. With
    ``config.keep_best`` it also keeps the best evaluation's networks (``BEST_DIR``)."""

    def __init__(self, path: Path, config: TrainConfig, chunk_size: int, last_saved: int, board):
        self.path, self.config, self.chunk_size = path, config, chunk_size
        self.last_saved = last_saved  # no orbax call (collective) on errors
        self.board = board
        self.main = distributed.is_main_process()
        best = best_record(path)  # a resumed run goes on from its best so far
        self.best = -np.inf if best is None else float(best["eval_return"])

    def __call__(self, p: Progress) -> None:
        rows = runs.metric_rows(p.metrics, p.iteration - self.chunk_size, self.config.batch_size)
        if p.eval_returns is not None:
            rows[-1]["eval_return"] = [float(x) for x in p.eval_returns.mean(axis=1)]
        if p.eval_returns_deterministic is not None:
            rows[-1]["eval_return_deterministic"] = [
                float(x) for x in p.eval_returns_deterministic.mean(axis=1)
            ]
        try:
            if self.main:
                runs.append_jsonl(self.path / "metrics.jsonl", rows)
            checkpoints.save(
                self.path / "checkpoints", p.iteration, to_host(p.state), keep=self.config.keep_checkpoints
            )
            self.last_saved = p.iteration
            if self.config.keep_best and p.eval_returns is not None:
                self._keep_if_best(p)
            runs.write_board(self.board, rows)
        except OSError as err:
            raise runs.RunFolderError(
                f"cannot write to {self.path} ({err.strerror or err}); stopped, the checkpoint at "
                f"iteration {self.last_saved} is kept; free space or fix permissions, then --resume"
            ) from None


    def _keep_if_best(self, p: Progress) -> None:
        """Save the networks of ``p.state`` where its best seed's mean sampled return beats
        every earlier evaluation of the run."""
        per_seed = p.eval_returns.mean(axis=1)
        seed = int(np.argmax(per_seed))
        if not float(per_seed[seed]) > self.best:
            return
        host = to_host(p.state)
        networks = {k: getattr(host, k) for k in WARM_START_FIELDS}
        checkpoints.save(self.path / BEST_DIR, p.iteration, networks, keep=1)
        self.best = float(per_seed[seed])
        record = dict(iteration=p.iteration, seed=seed, eval_return=self.best)
        if self.main:
            runs.write_json(self.path / BEST_FILE, record)


def progress_line(config: TrainConfig, chunk_size: int, log: Callable[[str], None]) -> Hook:
    """The hook that logs one line a chunk: iteration, env steps, speed, train return,
    MMD², the evaluation (and normalised score) where there is one, ETA."""
    batch = config.batch_size

    def hook(p: Progress) -> None:
        metrics, it = p.metrics, p.iteration
        train_ret = (
            float(np.nanmean(metrics["train_return"][:, -1]))
            if np.isfinite(metrics["train_return"][:, -1]).any()
            else float("nan")
        )
        eta = p.train_s / p.chunks_run * (p.num_chunks - p.chunk - 1)
        line = (
            f"[{config.env} {config.algo}] iter {it}/{config.iterations}  "
            f"env steps {it * batch * config.num_seeds:,}  "
            f"{chunk_size * batch * config.num_seeds / p.chunk_s:,.0f} steps/s  "
            # – : no episode finished in the last batch (not a NaN of the training)
            f"return {runs.fmt(train_ret) if np.isfinite(train_ret) else '–'}"
        )
        if "mmd2" in metrics:
            line += f"  MMD² {float(np.mean(metrics['mmd2'][:, -1])):.4f}"
        if p.eval_returns is not None:
            # the headline (config.eval_deterministic) first, the other in brackets
            evals = [("sampled", p.eval_returns), ("mode", p.eval_returns_deterministic)]
            if config.eval_deterministic:
                evals.reverse()
            for n, (label, returns) in enumerate(e for e in evals if e[1] is not None):
                ret = float(returns.mean())
                part = f"true return {runs.fmt(ret)}"
                if experts.has_record(config.env):
                    part += f"  score {experts.normalized_score(config.env, ret):.2f}"
                line += f"  {part}" if n == 0 else f"  ({label}: {part})"
            line += f"  [{p.eval_returns.shape[1]} eval episodes]"
        line += f"  ETA {runs.eta(eta)}"
        log(line)

    return hook

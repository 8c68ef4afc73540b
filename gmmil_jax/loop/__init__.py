"""The host loop: compiled chunks one after another, and what is done between them.

Three modules, each importing only the ones before it:

- ``core``: ``run_chunks(trainer, state, …, hooks)``, the one place a chunk loop is
  written: compiling the chunk, the NaN check, the evaluation schedule and one stop rule
  (``Deadline``); everything else is a hook that sees a ``Progress`` after each chunk
  (brax's ``progress_fn``).
- ``hooks``: the run folder (metrics, checkpoint, TensorBoard) and the progress line.
- ``training``: ``train``, the driver of the command line: a resumable run folder under
  ``config.run_dir`` over ``run_chunks`` with those hooks.

``experiments/sweep.py`` and ``benchmarks/time_to_score.py`` drive ``run_chunks`` with
their own hooks. With several processes (``gmmil_jax.distributed``) every process runs
the same loop and process 0 alone writes the run folder. Every name is importable from
here (``from gmmil_jax.loop import run_chunks, train``).
"""

from gmmil_jax.loop.core import (
    Ahead,
    CHECKED_METRICS,
    LIKELY_CAUSE,
    ZERO_BANDWIDTH_CAUSE,
    Deadline,
    Hook,
    LoopResult,
    Progress,
    TrainingDivergedError,
    compile_ahead,
    first_bad_quantity,
    run_chunks,
    to_host,
)
from gmmil_jax.loop.hooks import RunFolder, progress_line
from gmmil_jax.loop.training import TrainResult, stop_rules, train

__all__ = [
    "Ahead",
    "CHECKED_METRICS",
    "LIKELY_CAUSE",
    "ZERO_BANDWIDTH_CAUSE",
    "Deadline",
    "Hook",
    "LoopResult",
    "Progress",
    "RunFolder",
    "TrainResult",
    "TrainingDivergedError",
    "compile_ahead",
    "first_bad_quantity",
    "progress_line",
    "run_chunks",
    "stop_rules",
    "to_host",
    "train",
]

"""``train``: the command line's training run, a resumable run folder over ``run_chunks``.

A run folder under ``config.run_dir`` (``gmmil_jax.runs``), written after each chunk by
the ``RunFolder`` and ``progress_line`` hooks (``gmmil_jax.loop.hooks``); process 0 alone
writes it. ``train`` is its steps in order, each a function here: the config (a resumed
run's own), the up-front checks, the starting state (new, resumed or extended), the
chunks, the summary.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np

from gmmil_jax import checkpoints, costs, distributed, runs
from gmmil_jax.config import TrainConfig, validate
from gmmil_jax.data import ExpertData
from gmmil_jax.loop.core import (
    Ahead,
    Deadline,
    LoopResult,
    TrainingDivergedError,
    compile_ahead,
    run_chunks,
    to_host,
)
from gmmil_jax.loop.hooks import RunFolder, progress_line
from gmmil_jax.trainer import Trainer, TrainState, check_processes, seed_keys

__all__ = ["TrainResult", "stop_rules", "train"]


@dataclasses.dataclass
class TrainResult:
    """What ``train`` returns (host-side numpy)."""

    run_dir: Path
    state: TrainState
    """Final state (device arrays; with several processes, spread over all of them)."""
    eval_returns: np.ndarray
    """``[S, E]`` final evaluation returns (sampled actions)."""
    summary: dict[str, Any]
    eval_returns_deterministic: np.ndarray | None = None
    """``[S, E]`` final evaluation returns on the policy's mode."""


def _silent(line: str) -> None:
    """The log of processes other than 0."""


def train(
    config: TrainConfig,
    *,
    resume: Path | None = None,
    cost: costs.CostLearner | None = None,
    expert: ExpertData | None = None,
    log: Callable[[str], None] = print,
    stop_after_chunks: int | None = None,
    max_minutes: float | None = None,
    warm_start: Callable[[TrainState], TrainState] | None = None,
    stop_by: float | None = None,
    iterations: int | None = None,
    on_run_dir: Callable[[Path], None] | None = None,
) -> TrainResult:
    """Train ``config.num_seeds`` runs to ``config.iterations``, resumably.

    Writes ``<run_dir>/<name>/{config.json, metrics.jsonl, summary.json, checkpoints/}``.
    ``expert`` (``[S, …]`` or one set for all seeds) is the demonstration data an
    imitation algorithm learns from (``experts.expert_data_for(config)`` for the shipped
    ones; the command line resolves it); true-reward training takes none.
    With ``resume`` (a run folder), restores its newest checkpoint, drops metric rows
    written after it, and continues; the result equals that of an uninterrupted run.
    ``stop_after_chunks`` ends early (as if killed) for tests; ``max_minutes`` replaces
    ``config.max_minutes`` (the one setting a resumed run may change: its wall budget).
    ``warm_start`` maps the fresh host state of a new run to its starting state (e.g.
    the networks and observation moments of an earlier run, with fresh environments;
    ``WARM_START_FIELDS``). ``stop_by`` (a ``time.time()`` moment, compilation and
    everything else included) ends training at the last chunk boundary before it, as
    ``max_minutes`` does for training time alone; the result is saved as usual.
    ``iterations`` (with ``resume``) extends a run to more iterations than it was started
    with (never fewer); its config.json then records the new target. ``on_run_dir`` is
    called with the run folder as soon as it is made or found (before the task is built:
    the command line's Ctrl-C says from it what is kept).
    """
    config, extended_from = _resolved_config(config, resume, iterations, max_minutes)
    _check_inputs(config, expert)  # bad options fail here, before anything is written
    if not distributed.is_main_process():
        log = _silent  # process 0 reports for all
    cost = cost if cost is not None else costs.from_config(config)
    path = Path(resume) if resume is not None else runs.new_run_dir(config)
    if on_run_dir is not None:
        on_run_dir(path)
    trainer = Trainer(config, cost)
    keys = seed_keys(config)
    eval_keys = trainer.place(_fold(keys, 7))
    t0 = time.perf_counter()
    ahead = compile_ahead(trainer, keys, expert, lambda c, it: _fold(eval_keys, it))
    start_iter, state, finished = _start_state(
        trainer, path, keys, expert, resume is not None, extended_from, warm_start, log
    )
    _announce(trainer, resume is not None, log)
    init_s = time.perf_counter() - t0
    if finished:
        return _finished_result(trainer, path, state, start_iter, eval_keys, ahead, log)
    deadlines = stop_rules(config, stop_after_chunks, stop_by)
    loop = _run_in_folder(trainer, path, state, start_iter, eval_keys, deadlines, ahead, log)
    return _write_summary(trainer, path, loop, eval_keys, init_s, log)


def _fold(eval_keys: jax.Array, iteration: int) -> jax.Array:
    """The evaluation keys ``[S, 2]`` after ``iteration``: each seed's folded with it."""
    return jax.vmap(lambda k: jax.random.fold_in(k, iteration))(eval_keys)


def _resolved_config(
    config: TrainConfig, resume: Path | None, iterations: int | None, max_minutes: float | None
) -> tuple[TrainConfig, int | None]:
    """``(config, extended_from)``: the config a run goes on with (a resumed run's own,
    extended to ``iterations``; ``extended_from`` the iterations it was started with,
    else None), with ``max_minutes`` replacing its wall budget."""
    extended_from = None
    if resume is not None:
        path = Path(resume)
        config = runs.load_run_config(path)  # a run continues with the config it started with
        if iterations is not None and iterations != config.iterations:
            if iterations < config.iterations:
                raise ValueError(
                    f"--iterations {iterations} is below the {config.iterations} {path.name} "
                    "was started with; a resume only extends a run"
                )
            extended_from = config.iterations
            config = dataclasses.replace(config, iterations=iterations)
    if max_minutes is not None:
        config = dataclasses.replace(config, max_minutes=max_minutes)
    return config, extended_from


def _check_inputs(config: TrainConfig, expert: ExpertData | None) -> None:
    """The config, the process count and the expert data a run needs, checked."""
    validate(config)
    check_processes(config, config.num_seeds)
    if expert is None and config.algo != "true-reward":
        raise ValueError(
            f"--algo {config.algo} imitates demonstrations: pass expert= "
            "(experts.expert_data_for(config) for the shipped ones)"
        )
    if expert is not None and config.algo.startswith("gmmil") and not config.gmmil.bandwidths:
        pairs = int((np.asarray(expert.weights) > 0).sum(axis=-1).min())
        if pairs < 2:  # σ₂ = median expert-expert distance: NaN on every line otherwise
            raise ValueError(
                f"the expert set holds {pairs} state-action pair per run: GMMIL's median "
                "bandwidth needs at least 2; raise --num-trajs, lower --subsample or fix "
                "--gmmil.bandwidths"
            )


def _start_state(
    trainer: Trainer,
    path: Path,
    keys: jax.Array,
    expert: ExpertData | None,
    resumed: bool,
    extended_from: int | None,
    warm_start: Callable[[TrainState], TrainState] | None,
    log: Callable[[str], None],
) -> tuple[int, TrainState, bool]:
    """``(start_iter, state, finished)``. A new run: its first state (``warm_start``
    applied), with config.json and checkpoint 0 written. A resumed run: its newest
    checkpoint (extended where ``extended_from``), metric rows after it dropped;
    ``finished`` when it has reached its iterations and has its summary."""
    config, main = trainer.config, distributed.is_main_process()
    ckpt_dir = path / "checkpoints"
    state = trainer.init(keys, expert)
    if not resumed:
        if warm_start is not None:
            state = trainer.place(warm_start(to_host(state)))
        if main:
            runs.write_config(path, config, task=dataclasses.asdict(trainer.spec))
        checkpoints.save(ckpt_dir, 0, to_host(state), keep=config.keep_checkpoints)
        return 0, state, False
    start_iter, state = checkpoints.restore(ckpt_dir, to_host(state))
    state = trainer.place(state)
    if extended_from is not None:
        _record_extension(trainer, path, start_iter, extended_from, log)
    finished = start_iter >= config.iterations and (path / "summary.json").is_file()
    if main and not finished:
        runs.truncate_metrics(path / "metrics.jsonl", start_iter)
    if not finished:
        log(f"resumed {path} at iteration {start_iter}")
    return start_iter, state, finished


def _record_extension(
    trainer: Trainer, path: Path, start_iter: int, extended_from: int, log: Callable[[str], None]
) -> None:
    """A resumed run goes on to ``config.iterations``: its config.json records the new
    target and the iterations it was started with (``extended_from``)."""
    config = trainer.config
    if start_iter % trainer.chunk_size:
        raise ValueError(
            f"--iterations {config.iterations} splits into chunks of "
            f"{trainer.chunk_size}, which iteration {start_iter} of {path.name} does not "
            "end; choose a multiple of its --chunk-size"
        )
    if distributed.is_main_process():
        meta = json.loads((path / "config.json").read_text())
        meta["config"]["iterations"] = config.iterations
        meta.setdefault("extended_from", []).append(extended_from)
        (path / "config.json").write_text(json.dumps(meta, indent=2))
    log(f"extending {path} from {extended_from} to {config.iterations} iterations")


def _announce(trainer: Trainer, resumed: bool, log: Callable[[str], None]) -> None:
    """Say once who integrates a MuJoCo task, and that a new run trains on the true reward."""
    config, spec = trainer.config, trainer.spec
    if spec.backend != "jax":  # a MuJoCo task
        engine = {"mujoco": "MuJoCo's C engine", "mjx": "MJX"}[spec.backend]
        log(
            f"{config.env}: physics on {engine} (--backend {config.backend} -> "
            f"{spec.backend}), '{config.physics}' profile"
        )
    if config.algo == "true-reward" and not resumed:
        shaping = f" + shaping '{config.shaping}'" if config.shaping else ""
        log(f"training on the TRUE task reward of {config.env}{shaping} (no imitation)")


def _finished_result(
    trainer: Trainer,
    path: Path,
    state: TrainState,
    start_iter: int,
    eval_keys: jax.Array,
    ahead: Ahead | None,
    log: Callable[[str], None],
) -> TrainResult:
    """A finished run, resumed: its last evaluation again (the same keys and returns, by the
    evaluation compiled ahead of init where it fits) and its summary; nothing written."""
    last_keys = _fold(eval_keys, start_iter)
    fits = ahead is not None and ahead.fits(state)
    evaluate = ahead.result()[1] if fits else trainer.evaluate_modes
    eval_returns, eval_det = to_host(evaluate(state, last_keys))
    log(
        f"{path} is finished ({start_iter} of {trainer.config.iterations} iterations): "
        f"nothing changed; plot it with `python -m gmmil_jax.plot {path}`"
    )
    summary = json.loads((path / "summary.json").read_text())
    return TrainResult(path, state, eval_returns, summary, eval_det)


def stop_rules(
    config: TrainConfig, stop_after_chunks: int | None, stop_by: float | None
) -> list[Deadline]:
    """The deadlines of ``train``: ``stop_after_chunks``, ``config.max_minutes``, ``stop_by``."""
    deadlines = [Deadline.chunks(stop_after_chunks)] if stop_after_chunks is not None else []
    if config.max_minutes is not None:
        deadlines.append(Deadline.minutes(config.max_minutes))
    if stop_by is not None:
        deadlines.append(Deadline.by(stop_by))
    return deadlines


def _run_in_folder(
    trainer: Trainer,
    path: Path,
    state: TrainState,
    start_iter: int,
    eval_keys: jax.Array,
    deadlines: list[Deadline],
    ahead: Ahead | None,
    log: Callable[[str], None],
) -> LoopResult:
    """``run_chunks`` from ``start_iter`` with the ``RunFolder`` and ``progress_line``
    hooks (and the programs compiled ahead of init); a divergence or a Ctrl-C says which
    checkpoint is kept."""
    config, ckpt_dir = trainer.config, path / "checkpoints"
    board = runs.open_board(path) if distributed.is_main_process() else None
    folder = RunFolder(path, config, trainer.chunk_size, start_iter, board)
    try:
        return run_chunks(
            trainer,
            state,
            eval_keys=lambda c, it: _fold(eval_keys, it),
            first_chunk=start_iter // trainer.chunk_size,
            eval_every=config.eval_every,
            deadlines=deadlines,
            hooks=[folder, progress_line(config, trainer.chunk_size, log)],
            log=log,
            programs=ahead,
        )
    except TrainingDivergedError as err:
        raise TrainingDivergedError(
            f"{err}; stopped, the last good checkpoint (iteration {folder.last_saved}) is "
            f"kept in {ckpt_dir}"
        ) from None
    except KeyboardInterrupt:
        last = checkpoints.latest_step(ckpt_dir)
        log(
            f"interrupted: {path} keeps its checkpoint at iteration {last}; continue with "
            f"`python -m gmmil_jax.run --run-dir {path.parent} --resume {path.name}`"
        )
        raise
    finally:
        if board is not None:
            board.close()


def _write_summary(
    trainer: Trainer,
    path: Path,
    loop: LoopResult,
    eval_keys: jax.Array,
    init_s: float,
    log: Callable[[str], None],
) -> TrainResult:
    """The final evaluation (the last chunk's, where it had one) and summary.json."""
    config = trainer.config
    state, eval_returns, eval_det = loop.state, loop.eval_returns, loop.eval_returns_deterministic
    if eval_returns is None:
        eval_returns, eval_det = to_host(loop.evaluate(state, eval_keys))
    iterations = int(to_host(state.iteration)[0])
    summary = dict(
        run=str(path),
        iterations=iterations,
        env_steps_per_seed=iterations * config.batch_size,
        physics=config.physics,
        backend=trainer.spec.backend,
        **runs.eval_summary(config.env, eval_returns, eval_det),
        init_s=init_s,
        compile_s=loop.compile_s,
        run_s=loop.train_s,
        **runs.environment_info(),
    )
    if distributed.is_main_process():
        runs.write_json(path / "summary.json", summary)
    log(f"run written to {path}; plot it with `python -m gmmil_jax.plot {path}`")
    return TrainResult(path, state, eval_returns, summary, eval_det)

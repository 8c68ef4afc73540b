"""The host loop: compiled chunks one after another, and what is done between them.

``run_chunks(trainer, state, …, hooks)`` is the one place a chunk loop is written. It
owns what every driver of the compiled chunk needs: compiling it, the NaN check, the
evaluation schedule and one stop rule (``Deadline``). Everything else is a hook, a
callable that sees a ``Progress`` after each chunk and may ask to stop (brax's
``progress_fn``): the run folder (metrics, checkpoint, TensorBoard), the progress line,
the sweep's curves and plateau test, the benchmark's time to a target.

``train`` is the driver of the command line: a run folder under ``config.run_dir``,
resumable, over ``run_chunks`` with the ``RunFolder`` and ``progress_line`` hooks.
``experiments/sweep.py`` and ``benchmarks/time_to_score.py`` drive it with their own.

With several processes (``gmmil_jax.distributed``) every process runs the same loop (the
gathers of metrics and checkpoints are collective; deadlines follow process 0's clock)
and process 0 alone writes the run folder.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import numpy as np

from gmmil_jax import checkpoints, costs, distributed, experts, runs
from gmmil_jax.config import TrainConfig, validate
from gmmil_jax.data import ExpertData
from gmmil_jax.trainer import Trainer, TrainState, check_processes, seed_keys


class TrainingDivergedError(RuntimeError):
    """A non-finite value appeared; the last good checkpoint is kept."""


@dataclasses.dataclass
class Progress:
    """What a hook sees after each chunk (host-side numbers, device ``state``)."""

    chunk: int
    """Index of the chunk just run, counted over the whole run (a resume included)."""
    iteration: int
    """Iterations done after it."""
    first_chunk: int
    """The chunk this call of ``run_chunks`` started at (0, or a resumed checkpoint's)."""
    num_chunks: int
    """Chunks of the whole run (``iterations // chunk_size``)."""
    state: TrainState
    metrics: dict[str, np.ndarray]
    """``[S, K]`` per metric."""
    chunk_s: float
    """Seconds of this chunk's compiled program (its metrics' copy to the host included)."""
    train_s: float
    """Sum of ``chunk_s`` over this call."""
    wall_s: float
    """Wall seconds since this call's first chunk started (evaluations, hooks included)."""
    eval_returns: np.ndarray | None
    """``[S, E]`` true-reward returns of sampled actions, where this chunk was evaluated."""
    eval_returns_deterministic: np.ndarray | None = None
    """``[S, E]`` the same on the policy's mode (the released pipeline's score)."""

    @property
    def last(self) -> bool:
        return self.chunk == self.num_chunks - 1

    @property
    def chunks_run(self) -> int:
        return self.chunk + 1 - self.first_chunk


Hook = Callable[[Progress], "bool | None"]
"""Called after every chunk, in order; a true result stops the loop after this chunk."""


@dataclasses.dataclass(frozen=True)
class Deadline:
    """The one stop rule: after a chunk, stop when ``clock + next > at``.

    ``clock`` is ``'wall'`` (``time.time()``), ``'loop'`` (wall seconds since the first
    chunk of this call), ``'train'`` (seconds inside compiled chunks) or ``'chunks'``
    (chunks run by this call); ``next`` is 0, or with ``ahead`` an estimate of the next
    chunk (the slowest chunk so far with its host work; 1 on the chunk clock), so that
    the loop ends at the last boundary before ``at``. The last chunk of a run is never
    cut. ``message`` (with ``{iteration}``) is logged when it stops the loop.
    """

    at: float
    clock: str = "wall"
    ahead: bool = False
    message: str | None = None

    @classmethod
    def minutes(cls, minutes: float) -> Deadline:
        """``--max-minutes``: stop after the chunk whose training time passes it."""
        return cls(
            60.0 * minutes, "train", message=f"stopping at iteration {{iteration}}: past "
            f"--max-minutes {minutes:g}"
        )

    @classmethod
    def chunks(cls, count: int) -> Deadline:
        """Stop after ``count`` chunks (as if killed; tests)."""
        return cls(count, "chunks", ahead=True)

    @classmethod
    def by(cls, moment: float) -> Deadline:
        """End at the last chunk boundary before the ``time.time()`` moment ``moment``."""
        return cls(
            moment,
            "wall",
            ahead=True,
            message="stopping at iteration {iteration}: the next chunk would end past the deadline",
        )

    def passed(self, clocks: dict[str, float], slowest: float) -> bool:
        ahead = (1.0 if self.clock == "chunks" else slowest) if self.ahead else 0.0
        passed = clocks[self.clock] + ahead > self.at
        return passed if self.clock == "chunks" else distributed.agree(passed)  # process 0's clock


@dataclasses.dataclass
class LoopResult:
    """What ``run_chunks`` returns."""

    state: TrainState
    eval_returns: np.ndarray | None
    """``[S, E]`` of the last chunk run, where it was evaluated (sampled actions)."""
    eval_returns_deterministic: np.ndarray | None
    """``[S, E]`` the same on the policy's mode."""
    compile_s: float
    train_s: float
    eval_s: float
    wall_s: float
    stopped: str | None
    """``'deadline'``, ``'hook'``, or None (ran to the end)."""


def to_host(tree: Any) -> Any:
    return distributed.to_host(tree)  # gathers across processes (collective)


LIKELY_CAUSE = {
    "sigma1": "too few distinct expert or policy pairs for a median bandwidth; raise "
    "--num-trajs, lower --subsample or fix --gmmil.bandwidths",
    "mmd2": "non-finite features or importance weights reached the kernel",
    "learned_reward": "the cost learner diverged; lower its learning rate",
    "advantage_abs_max": "non-finite rewards or value predictions reached GAE",
    "value_loss": "non-finite rewards or returns reached the value fit",
}
"""The likely cause named beside a non-finite metric (``first_bad_quantity``)."""
LIKELY_CAUSE["sigma2"] = LIKELY_CAUSE["sigma1"]
ZERO_BANDWIDTH_CAUSE = (
    "the median distance is 0: the pairs it was taken over are all one point; use more "
    "varied --demos, raise --num-trajs, lower --subsample or fix --gmmil.bandwidths"
)
"""The likely cause of a median bandwidth of 0 (exp(−d/0) is NaN at d = 0: every MMD² after)."""
CHECKED_METRICS = (
    "sigma1", "sigma2", "mmd2", "learned_reward", "advantage_abs_max", "value_loss", "kl",
    "entropy",
)  # fmt: skip
"""Metrics the NaN check reads, in the order data flows through an iteration (bandwidths
→ MMD² → reward → advantages → value fit → TRPO), so that the quantity named is the
first one to go wrong, not one of its consequences (a σ₂ of 0 makes MMD², the reward,
the advantages and then the value parameters NaN)."""


def first_bad_quantity(state: TrainState, metrics_host: dict[str, np.ndarray]) -> str | None:
    """What went wrong first, with its likely cause, else None: a non-finite or zero
    bandwidth, a non-finite MMD², reward, advantage, loss, KL or entropy
    (``CHECKED_METRICS``, ``[S, K]`` each), then non-finite policy or value parameters.

    Only the parameters come to the host (not the environment state)."""
    for name in CHECKED_METRICS:
        if name not in metrics_host:
            continue
        values = np.asarray(metrics_host[name])
        if not np.all(np.isfinite(values)):
            cause = f" ({LIKELY_CAUSE[name]})" if name in LIKELY_CAUSE else ""
            return f"non-finite metric '{name}'{cause}"
        if name in ("sigma1", "sigma2") and not np.all(values > 0):
            return f"bandwidth '{name}' of 0 ({ZERO_BANDWIDTH_CAUSE})"
    checks = {
        "policy parameters": to_host(state.policy_params),
        "value parameters": to_host(state.value.params),
    }
    for name, tree in checks.items():
        if not all(np.all(np.isfinite(x)) for x in jax.tree.leaves(tree)):
            return f"non-finite {name}"
    return None


def run_chunks(
    trainer: Trainer,
    state: TrainState,
    *,
    eval_keys: Callable[[int, int], jax.Array],
    first_chunk: int = 0,
    eval_every: int = 1,
    deadlines: Sequence[Deadline] = (),
    hooks: Sequence[Hook] = (),
    log: Callable[[str], None] = print,
    check_finite: bool = True,
    compile_evaluation: bool = False,
) -> LoopResult:
    """Compile ``trainer.chunk`` for ``state``, then run chunks ``first_chunk ..
    iterations // chunk_size - 1``.

    After each chunk: the NaN check (``check_finite``: ``first_bad_quantity``; raises
    ``TrainingDivergedError`` naming the quantity, its likely cause and the iterations),
    an evaluation after every ``eval_every``-th chunk (0: none) and after the last one, with
    ``eval_keys(chunk, iteration) -> [S, 2]``, the hooks in order, then the deadlines.
    ``compile_evaluation`` compiles the evaluation before the first chunk (its first
    call is then not slower than the others; the seconds go to ``compile_s``).
    """
    config = trainer.config
    num_chunks = config.iterations // trainer.chunk_size
    t_compile = time.perf_counter()
    compiled = trainer.chunk.lower(state).compile()
    if compile_evaluation:
        jax.block_until_ready(trainer.evaluate_modes(state, eval_keys(first_chunk, 0)))
    compile_s = time.perf_counter() - t_compile
    train_s = eval_s = slowest = 0.0
    eval_returns, eval_det, stopped = None, None, None
    t_loop = time.time()
    for c in range(first_chunk, num_chunks):
        t_wall = time.time()
        tc = time.perf_counter()
        state, metrics = compiled(state)
        metrics = to_host(metrics)
        dt = time.perf_counter() - tc
        train_s += dt
        it = (c + 1) * trainer.chunk_size
        if check_finite:
            bad = first_bad_quantity(state, metrics)
            if bad is not None:
                raise TrainingDivergedError(
                    f"{bad} in iterations {it - trainer.chunk_size + 1}..{it}"
                )
        last = c == num_chunks - 1
        eval_returns = eval_det = None
        if last or (eval_every and (c + 1) % eval_every == 0):
            te = time.perf_counter()
            eval_returns, eval_det = to_host(trainer.evaluate_modes(state, eval_keys(c, it)))
            eval_s += time.perf_counter() - te
        wall_s = time.time() - t_loop
        progress = Progress(
            c, it, first_chunk, num_chunks, state, metrics, dt, train_s, wall_s, eval_returns, eval_det
        )
        if any([bool(hook(progress)) for hook in hooks]):
            stopped = "hook"
            break
        slowest = max(slowest, time.time() - t_wall)
        clocks = dict(wall=time.time(), loop=time.time() - t_loop, train=train_s, chunks=c + 1 - first_chunk)
        hit = None if last else next((d for d in deadlines if d.passed(clocks, slowest)), None)
        if hit is not None:
            if hit.message:
                log(hit.message.format(iteration=it))
            stopped = "deadline"
            break
    return LoopResult(
        state, eval_returns, eval_det, compile_s, train_s, eval_s, time.time() - t_loop, stopped
    )


# ============================================================================ train()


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


class RunFolder:
    """The hook that writes a run folder after each chunk: metric rows (with the
    evaluation) to ``metrics.jsonl``, a checkpoint, TensorBoard scalars. Only process 0
    writes metrics and TensorBoard (``board`` None elsewhere); the checkpoint is
    collective. ``last_saved`` is the newest checkpoint's iteration."""

    def __init__(self, path: Path, config: TrainConfig, chunk_size: int, last_saved: int, board):
        self.path, self.config, self.chunk_size = path, config, chunk_size
        self.last_saved = last_saved  # no orbax call (collective) on errors
        self.board = board
        self.main = distributed.is_main_process()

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
            runs.write_board(self.board, rows)
        except OSError as err:
            raise runs.RunFolderError(
                f"cannot write to {self.path} ({err.strerror or err}); stopped, the checkpoint at "
                f"iteration {self.last_saved} is kept; free space or fix permissions, then --resume"
            ) from None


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
    else:
        path = None
    if max_minutes is not None:
        config = dataclasses.replace(config, max_minutes=max_minutes)
    # Bad options fail here, before anything is written.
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
    main = distributed.is_main_process()
    if not main:
        log = _silent  # process 0 reports for all
    cost = cost if cost is not None else costs.from_config(config)
    path = path or runs.new_run_dir(config)
    if on_run_dir is not None:
        on_run_dir(path)
    trainer = Trainer(config, cost)
    ckpt_dir = path / "checkpoints"

    keys = seed_keys(config)
    t0 = time.perf_counter()
    state = trainer.init(keys, expert)
    start_iter, finished = 0, False
    if resume is not None:
        start_iter, state = checkpoints.restore(ckpt_dir, to_host(state))
        state = trainer.place(state)
        if extended_from is not None:
            if start_iter % trainer.chunk_size:
                raise ValueError(
                    f"--iterations {config.iterations} splits into chunks of "
                    f"{trainer.chunk_size}, which iteration {start_iter} of {path.name} does not "
                    "end; choose a multiple of its --chunk-size"
                )
            if main:
                meta = json.loads((path / "config.json").read_text())
                meta["config"]["iterations"] = config.iterations
                meta.setdefault("extended_from", []).append(extended_from)
                (path / "config.json").write_text(json.dumps(meta, indent=2))
            log(f"extending {path} from {extended_from} to {config.iterations} iterations")
        finished = start_iter >= config.iterations and (path / "summary.json").is_file()
        if main and not finished:
            runs.truncate_metrics(path / "metrics.jsonl", start_iter)
        if not finished:
            log(f"resumed {path} at iteration {start_iter}")
    else:
        if warm_start is not None:
            state = trainer.place(warm_start(to_host(state)))
        if main:
            runs.write_config(path, config, task=dataclasses.asdict(trainer.spec))
        checkpoints.save(ckpt_dir, 0, to_host(state), keep=config.keep_checkpoints)
    if trainer.spec.backend != "jax":  # a MuJoCo task: say once who integrates it
        engine = {"mujoco": "MuJoCo's C engine", "mjx": "MJX"}[trainer.spec.backend]
        log(
            f"{config.env}: physics on {engine} (--backend {config.backend} -> "
            f"{trainer.spec.backend}), '{config.physics}' profile"
        )
    if config.algo == "true-reward" and resume is None:
        shaping = f" + shaping '{config.shaping}'" if config.shaping else ""
        log(f"training on the TRUE task reward of {config.env}{shaping} (no imitation)")
    init_s = time.perf_counter() - t0
    eval_keys = trainer.place(jax.vmap(lambda k: jax.random.fold_in(k, 7))(keys))

    if finished:  # its last evaluation again (the same keys and returns); nothing written
        last_keys = jax.vmap(lambda k: jax.random.fold_in(k, start_iter))(eval_keys)
        eval_returns, eval_det = to_host(trainer.evaluate_modes(state, last_keys))
        log(
            f"{path} is finished ({start_iter} of {config.iterations} iterations): nothing "
            f"changed; plot it with `python -m gmmil_jax.plot {path}`"
        )
        summary = json.loads((path / "summary.json").read_text())
        return TrainResult(path, state, eval_returns, summary, eval_det)
    deadlines = [Deadline.chunks(stop_after_chunks)] if stop_after_chunks is not None else []
    if config.max_minutes is not None:
        deadlines.append(Deadline.minutes(config.max_minutes))
    if stop_by is not None:
        deadlines.append(Deadline.by(stop_by))
    board = runs.open_board(path) if main else None
    folder = RunFolder(path, config, trainer.chunk_size, start_iter, board)
    try:
        loop = run_chunks(
            trainer,
            state,
            eval_keys=lambda c, it: jax.vmap(lambda k: jax.random.fold_in(k, it))(eval_keys),
            first_chunk=start_iter // trainer.chunk_size,
            eval_every=config.eval_every,
            deadlines=deadlines,
            hooks=[folder, progress_line(config, trainer.chunk_size, log)],
            log=log,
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
    state, eval_returns, eval_det = loop.state, loop.eval_returns, loop.eval_returns_deterministic
    if eval_returns is None:
        eval_returns, eval_det = to_host(trainer.evaluate_modes(state, eval_keys))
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
    if main:
        runs.write_json(path / "summary.json", summary)
    log(f"run written to {path}; plot it with `python -m gmmil_jax.plot {path}`")
    return TrainResult(path, state, eval_returns, summary, eval_det)

"""``run_chunks``: compiled chunks one after another, the one chunk loop of the project.

It owns what every driver of the compiled chunk needs: compiling it, the NaN check, the
evaluation schedule and one stop rule (``Deadline``). Everything else is a hook, a
callable that sees a ``Progress`` after each chunk and may ask to stop (brax's
``progress_fn``): the run folder and the progress line (``gmmil_jax.loop.hooks``), the
sweep's curves and plateau test, the benchmark's time to a target.

With several processes (``gmmil_jax.distributed``) every process runs the same loop (the
gathers of metrics and checkpoints are collective; deadlines follow process 0's clock).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from typing import Any, Callable, Sequence

import jax
import numpy as np

from gmmil_jax import distributed
from gmmil_jax.trainer import Trainer, TrainState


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
    """Seconds spent compiling the chunk and the evaluation (compiled ahead: the wait for
    them after init)."""
    train_s: float
    eval_s: float
    wall_s: float
    stopped: str | None
    """``'deadline'``, ``'hook'``, or None (ran to the end)."""
    evaluate: Callable[[TrainState, jax.Array], Any]
    """The compiled ``trainer.evaluate_modes`` the loop used (``(state, keys [S, 2]) ->
    ([S, E], [S, E])``), for a final evaluation without compiling it again."""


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


def compile_chunk_and_evaluation(
    trainer: Trainer, state: TrainState, keys: jax.Array
) -> tuple[Callable, Callable]:
    """``(chunk, evaluate)``: ``trainer.chunk`` compiled for ``state`` and
    ``trainer.evaluate_modes`` for ``(state, keys [S, 2])``, side by side.

    The evaluation is lowered and compiled in a second thread while this one does the
    chunk. Tracing holds Python's lock, but XLA compiles without it, so on a host with
    cores to spare the two take about the longer one's time instead of the sum (an MJX
    task's chunk and evaluation each compile a physics step; ~100 s each on a GPU host).
    Both are the programs ``jax.jit`` would build: the same numbers. An error in either is
    raised here, after both have stopped.
    """
    box: dict[str, Any] = {}

    def compile_evaluation() -> None:
        try:
            box["evaluate"] = trainer.evaluate_modes.lower(state, keys).compile()
        except BaseException as e:  # noqa: BLE001 - re-raised below, in the caller's thread
            box["error"] = e

    thread = threading.Thread(target=compile_evaluation, name="compile-evaluation", daemon=True)
    thread.start()
    try:
        chunk = trainer.chunk.lower(state).compile()
    finally:
        thread.join()
    if "error" in box:
        raise box["error"]
    return chunk, box["evaluate"]


COMPILE_AHEAD = "compile-ahead"
"""The name of ``Ahead``'s thread."""


class Ahead:
    """The chunk and the evaluation compiling in a background thread for the state that
    ``trainer.init`` is about to return (``compile_ahead``); ``run_chunks(programs=…)``
    waits for them."""

    def __init__(self, trainer: Trainer, shapes: TrainState, keys: jax.Array):
        self.shapes = shapes
        self._box: dict[str, Any] = {}

        def compile_both() -> None:
            try:
                self._box["programs"] = compile_chunk_and_evaluation(trainer, shapes, keys)
            except BaseException as e:  # noqa: BLE001 - re-raised by result()
                self._box["error"] = e

        # Not a daemon: a process ending while XLA compiles in a daemon thread aborts
        # (SIGABRT at finalisation), so an error in init waits for the compile to end; the
        # command line ends at once instead (``gmmil_jax.run``, ``COMPILE_AHEAD``).
        self._thread = threading.Thread(target=compile_both, name=COMPILE_AHEAD)
        self._thread.start()

    def fits(self, state: TrainState) -> bool:
        """Whether ``state`` has the tree, shapes, dtypes and placement compiled for."""
        flat, tree = jax.tree.flatten(state)
        want, want_tree = jax.tree.flatten(self.shapes)

        def same(x: Any, s: jax.ShapeDtypeStruct) -> bool:
            t = jax.typeof(x)  # a restored checkpoint's leaves are not weakly typed
            placed = s.sharding is None or getattr(x, "sharding", None) == s.sharding
            return (t.shape, t.dtype, t.weak_type) == (s.shape, s.dtype, s.weak_type) and placed

        return tree == want_tree and all(same(x, s) for x, s in zip(flat, want))

    def result(self) -> tuple[Callable, Callable]:
        """``(chunk, evaluate)`` once compiled; an error in the thread is raised here."""
        self._thread.join()
        if "error" in self._box:
            raise self._box["error"]
        return self._box["programs"]


def compile_ahead(
    trainer: Trainer,
    keys: jax.Array,
    expert: Any,
    eval_keys: Callable[[int, int], jax.Array],
) -> Ahead | None:
    """Start compiling the chunk and the evaluation for ``trainer.init(keys, expert)``'s
    state before init runs; pass the result to ``run_chunks(programs=…)``.

    Init compiles its own program (one rollout: ~100 s for humanoid on a GPU host, the
    chunk's and the evaluation's as long again), so on a host with cores to spare the
    three compile side by side. The shapes come from ``trainer.state_shapes`` (traced, not
    run); ``eval_keys`` is ``run_chunks``'s (only its shape and placement are used). None
    where the placement is known only from init's outputs; ``run_chunks`` then compiles
    as before. The programs are those ``jax.jit`` would build: the same numbers.
    """
    shapes = trainer.state_shapes(keys, expert)
    if shapes is None:
        return None
    return Ahead(trainer, shapes, eval_keys(0, 0))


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
    programs: Ahead | None = None,
) -> LoopResult:
    """Compile ``trainer.chunk`` and the evaluation for ``state`` (side by side:
    ``compile_chunk_and_evaluation``; both in ``compile_s``), then run chunks
    ``first_chunk .. iterations // chunk_size - 1``.

    After each chunk: the NaN check (``check_finite``: ``first_bad_quantity``; raises
    ``TrainingDivergedError`` naming the quantity, its likely cause and the iterations),
    an evaluation after every ``eval_every``-th chunk (0: none) and after the last one, with
    ``eval_keys(chunk, iteration) -> [S, 2]``, the hooks in order, then the deadlines.
    Every evaluation, the first included, is then only run time (``eval_s``).
    ``programs`` (``compile_ahead``, started before init) are waited for instead, where
    they fit ``state`` (else compiled afresh); ``compile_s`` is then the wait after init.
    """
    config = trainer.config
    num_chunks = config.iterations // trainer.chunk_size
    t_compile = time.perf_counter()
    if programs is not None and programs.fits(state):
        compiled, evaluate = programs.result()
    else:
        if programs is not None:
            log("the state differs from the one compiled ahead of init; compiling again")
        compiled, evaluate = compile_chunk_and_evaluation(trainer, state, eval_keys(first_chunk, 0))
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
            eval_returns, eval_det = to_host(evaluate(state, eval_keys(c, it)))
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
        state, eval_returns, eval_det, compile_s, train_s, eval_s, time.time() - t_loop, stopped,
        evaluate,
    )

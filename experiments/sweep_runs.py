"""One algorithm of a sweep: all its runs (dataset sizes × seeds) as one vmapped program.

``stacked_expert`` stacks the runs' expert sets on the trainer's leading run axis (each
run its own first-n trajectories, subsampling offsets and PRNG key; padded to a common
size, padding rows weigh 0). ``sweep_trpo`` trains them over ``gmmil_jax.loop.run_chunks``
with the ``SweepBook`` hook (curves, log line, checkpoint, plateau stop); ``sweep_bc``
fits them in one vmapped BC program. ``experiments/sweep.py`` is the command line.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gmmil_jax import checkpoints, data, experts
from gmmil_jax.bc import make_bc
from gmmil_jax.loop import Deadline, LoopResult, Progress, compile_ahead, run_chunks
from gmmil_jax.trainer import Trainer


def plateaued(norm_curve: np.ndarray, window: int, tol: float) -> bool:
    """Whether every run's normalised eval return ``[R, evaluations]`` varied by less
    than ``tol`` (max − min) over its last ``window`` evaluations."""
    if window <= 0 or norm_curve.shape[1] < window:
        return False
    last = norm_curve[:, -window:]
    return bool(np.all(last.max(axis=1) - last.min(axis=1) < tol))


def policy_std(policy_params) -> np.ndarray | None:
    """``[R]`` the Gaussian policy's width per run: the mean over action dimensions of
    σ = exp(log_std) (``GaussianHead``'s state-independent parameter, stacked ``[R, D]``);
    None for a categorical policy (no ``log_std``). The sampled evaluation plays actions
    this wide about the mode, so it says how far the two scores can part."""
    found = [
        leaf
        for path, leaf in jax.tree_util.tree_leaves_with_path(policy_params)
        if getattr(path[-1], "key", None) == "log_std"
    ]
    if not found:
        return None
    (log_std,) = found
    return np.exp(np.asarray(log_std, dtype=np.float64)).mean(axis=-1)


def padded_curve(rows: list, reference: list) -> np.ndarray | None:
    """``[R, T]``: the recorded ``rows`` (each ``[R]`` or ``[R, K]``) side by side, NaN at the
    front for the entries of ``reference`` (the same layout, recorded all along) made before
    they were (a sweep resumed from older curves); None where none were."""
    if not rows:
        return None

    def columns(a):
        a = np.asarray(a, dtype=float)
        return a.reshape(a.shape[0], -1)

    pad = [np.full_like(columns(r), np.nan) for r in reference[: len(reference) - len(rows)]]
    return np.concatenate(pad + [columns(r) for r in rows], axis=1)


def mode_curve(curves: dict[str, list]) -> np.ndarray:
    """``[R, evaluations]`` of the mode's mean evaluation return, NaN for evaluations made
    before the mode was evaluated (all NaN for curves that never evaluated it)."""
    curve = padded_curve(curves["eval_return_deterministic"], curves["eval_return"])
    return np.full_like(np.stack(curves["eval_return"], axis=1), np.nan) if curve is None else curve


def std_curve(curves: dict[str, list]) -> np.ndarray | None:
    """``[R, evaluations]`` of the ``policy_std`` recorded at each evaluation (NaN before it
    was recorded); None where none was (a categorical policy)."""
    return padded_curve(curves.get("policy_std") or [], curves["eval_return"])


COST_CURVES = ("mmd2", "disc_loss", "disc_accuracy")
"""The cost learner's metrics kept for every iteration, ``[R, K]`` a chunk: GMMIL's MMD²
(of the batch as sampled), GAIL's discriminator loss and accuracy (after its update on the
batch: the fraction of policy and expert pairs it classifies right, ½ each)."""


def metric_curve(curves: dict[str, list], name: str) -> np.ndarray | None:
    """``[R, iterations]`` of the per-iteration metric ``name`` (NaN for the chunks before it
    was recorded); None where it never was (the cost learner has no such metric)."""
    return padded_curve(curves.get(name) or [], curves["train_return"])


def stacked_expert(task: str, sizes: list[int], seeds: list[int], subsample: int):
    """ExpertData ``[R, M, …]`` for runs (size, seed), R = len(sizes)·len(seeds)."""
    demos = experts.load_demos(task)
    parts, runs = [], []
    for n in sizes:
        d = demos.take(n)
        for s in seeds:
            parts.append(data.expert_data(d, subsample, [1000 * n + s]))
            runs.append((n, s))
    m = max(p.obs.shape[1] for p in parts)

    def pad(a):
        width = [(0, 0), (0, m - a.shape[1])] + [(0, 0)] * (a.ndim - 2)
        return np.pad(a, width)

    stacked = data.ExpertData(
        obs=np.concatenate([pad(p.obs) for p in parts]),
        actions=np.concatenate([pad(p.actions) for p in parts]),
        weights=np.concatenate([pad(p.weights) for p in parts]),
    )
    return stacked, runs


def run_keys(runs):
    return jnp.stack([jax.random.fold_in(jax.random.PRNGKey(s), n) for n, s in runs])


class SweepBook:
    """The sweep's hook and its books: per-chunk curves, the log line, the checkpoint and
    ``curves.json`` in ``checkpoint_dir`` (resumed from there), the plateau stop.

    ``curves``: ``train_return`` and the ``COST_CURVES`` ``[R, K]`` a chunk, ``eval_return``,
    ``eval_return_deterministic`` and ``policy_std`` (a Gaussian policy's) ``[R]`` an
    evaluation, ``eval_iteration`` its iteration.
    """

    def __init__(
        self, algo, iterations, log, norm, checkpoint_dir=None, plateau=None, light=False
    ):
        self.algo, self.iterations, self.log = algo, iterations, log
        self.norm, self.plateau = norm, plateau
        self.dir = Path(checkpoint_dir) if checkpoint_dir else None
        self.light = light  # checkpoints without the environments' state (light_part)
        names = (
            "train_return",
            *COST_CURVES,
            "eval_return",
            "eval_return_deterministic",
            "policy_std",
            "eval_iteration",
        )
        self.curves: dict[str, list] = {name: [] for name in names}
        self.run_s_before = 0.0
        self.stopped_at = None

    def resume(self, trainer, state):
        """``(start iteration, state)``: the checkpoint and curves saved in ``checkpoint_dir``,
        or ``(0, state)`` where there are none."""
        if not self.dir or checkpoints.latest_step(self.dir / "state") is None:
            return 0, state
        saved = json.loads((self.dir / "curves.json").read_text())
        if saved.get("light"):  # the environments start afresh, from the initial state's
            start, part = checkpoints.restore(self.dir / "state", light_part(state))
            state = state.replace(**part)
        else:
            start, state = checkpoints.restore(self.dir / "state", state)
        state = trainer.place(state)
        curves = {
            k: [np.asarray(c) for c in v] if k != "eval_iteration" else v
            for k, v in saved["curves"].items()
        }
        # older curves (saved before the mode, σ or the cost metrics were kept): NaN for
        # those evaluations or chunks (mode_curve, std_curve, metric_curve)
        for name in ("eval_return_deterministic", "policy_std", *COST_CURVES):
            curves.setdefault(name, [])
        self.curves, self.run_s_before = curves, saved["run_s"]
        fresh = " (light checkpoint: fresh episodes)" if saved.get("light") else ""
        self.log(f"  {self.algo:<9} resumed at iteration {start} from {self.dir}{fresh}")
        return start, state

    def __call__(self, p: Progress) -> bool:
        """Curves, the log line, the checkpoint and curves.json; True once plateaued."""
        curves = self.curves
        curves["train_return"].append(p.metrics["train_return"])
        for name in COST_CURVES:
            if name in p.metrics:
                curves[name].append(p.metrics[name])
        curves["eval_return"].append(p.eval_returns.mean(axis=1))
        curves["eval_return_deterministic"].append(p.eval_returns_deterministic.mean(axis=1))
        curves["eval_iteration"].append(p.iteration)
        std = policy_std(p.state.policy_params)
        if std is not None:
            curves["policy_std"].append(std)
        elapsed = self.run_s_before + p.wall_s
        width = "" if std is None else f", σ {std.mean():.3f}"
        self.log(
            f"  {self.algo:<9} iter {p.iteration:>4}/{self.iterations}  "
            f"eval {p.eval_returns_deterministic.mean():8.1f} mode, "
            f"{p.eval_returns.mean():8.1f} sampled{width}  ({elapsed:6.1f} s)"
        )
        if self.dir:
            self.save(p, elapsed)
        if self.plateau and plateaued(
            self.norm(np.stack(curves["eval_return"], axis=1)), *self.plateau
        ):
            self.stopped_at = p.iteration
            self.log(f"  {self.algo:<9} plateaued: stopped at iteration {self.stopped_at}")
            return True
        return False

    def save(self, p: Progress, elapsed: float) -> None:
        """The state after this chunk and the curves so far (``curves.json``)."""
        tree = light_part(p.state) if self.light else p.state
        checkpoints.save(self.dir / "state", p.iteration, tree, keep=1)
        curves = {
            k: [np.asarray(x).tolist() for x in v] if k != "eval_iteration" else v
            for k, v in self.curves.items()
        }
        record = dict(run_s=elapsed, curves=curves, light=self.light)
        (self.dir / "curves.json").write_text(json.dumps(record))

    def result(self, trainer, loop: LoopResult, eval_keys, init_s: float) -> dict:
        """What ``sweep_trpo`` returns: the curves, the final returns (a run resumed after
        its last chunk: that chunk's evaluation again) and the times."""
        curves = self.curves
        if not curves["eval_return"]:
            raise SystemExit("nothing to evaluate: --iterations is below one chunk")
        ret, ret_det = loop.eval_returns, loop.eval_returns_deterministic
        if ret is None:  # resumed after the last chunk: the same evaluation as that chunk's
            last = len(curves["eval_return"]) - 1
            ret, ret_det = loop.evaluate(loop.state, fold_keys(eval_keys, last))
        return dict(
            final_returns=np.asarray(ret),
            final_returns_deterministic=np.asarray(ret_det),
            train_return=np.concatenate(curves["train_return"], axis=1),
            cost_curves={
                name: c for name in COST_CURVES if (c := metric_curve(curves, name)) is not None
            },
            eval_curve=np.stack(curves["eval_return"], axis=1),
            eval_curve_deterministic=mode_curve(curves),
            eval_iteration=curves["eval_iteration"],
            policy_std=std_curve(curves),
            compile_s=init_s + loop.compile_s,
            run_s=self.run_s_before + loop.wall_s,
            complete=loop.stopped != "deadline",
            stopped_at=self.stopped_at,
        )


def light_part(state) -> dict:
    """A ``TrainState``'s fields less ``env_state``: what a light checkpoint keeps. A MuJoCo
    batch's environment state is ~97% of a checkpoint (hopper, 12 runs × 1,000 MJX
    environments: 77 of 80 MiB), too large to come back from the accelerator; the
    policy, value, cost and keys are what training needs to go on."""
    fields = [f.name for f in dataclasses.fields(state) if f.name != "env_state"]
    return {name: getattr(state, name) for name in fields}


def fold_keys(keys, value: int):
    """``fold_in(key, value)`` of every key of ``keys [R, 2]``."""
    return jax.vmap(lambda k: jax.random.fold_in(k, value))(keys)


def wall_budget(algo: str, max_minutes: float | None) -> list[Deadline]:
    """``--max-minutes``: the wall time of this call's chunks, evaluations included. A
    chunk starts only if it should end inside it (judged by the slowest chunk so far), so
    that a caller that kills the sweep at its budget still finds the chunks' results
    written (the accelerator queue's hopper sweep was killed mid-chunk before, its results
    lost with it)."""
    if max_minutes is None:
        return []
    message = f"  {algo:<9} stopped at iteration {{iteration}} (--max-minutes); rerun to continue"
    return [Deadline(60 * max_minutes, "loop", ahead=True, message=message)]


def sweep_trpo(
    config, expert, runs, log, norm, checkpoint_dir=None, max_minutes=None, plateau=None,
    light=False,
):  # fmt: skip
    """Train all ``runs`` of one algorithm as one vmapped program; chunk by chunk, with
    evaluation after each. ``norm`` maps returns to normalised scores (for ``plateau``).
    Returns the curves and final returns, ``complete`` False when stopped by
    ``max_minutes`` (state and curves then wait in ``checkpoint_dir``). No NaN check: a
    run that diverges must not end the others (its NaN returns show in the results).
    ``light``: checkpoints without the environments' state (``light_part``); a resume then
    starts fresh episodes, so it no longer repeats an uninterrupted run exactly."""
    trainer = Trainer(config)
    keys = run_keys(runs)
    eval_keys = fold_keys(keys, 99)
    t0 = time.perf_counter()
    ahead = compile_ahead(trainer, keys, expert, lambda c, it: fold_keys(eval_keys, c))
    state = trainer.init(keys, expert)
    init_s = time.perf_counter() - t0
    book = SweepBook(config.algo, config.iterations, log, norm, checkpoint_dir, plateau, light)
    start, state = book.resume(trainer, state)
    loop = run_chunks(
        trainer,
        state,
        programs=ahead,
        eval_keys=lambda c, it: fold_keys(eval_keys, c),
        first_chunk=start // trainer.chunk_size,
        deadlines=wall_budget(config.algo, max_minutes),
        hooks=[book],
        log=log,
        check_finite=False,
    )
    return book.result(trainer, loop, eval_keys, init_s)


def sweep_bc(config, expert, runs, log):
    _, train_one, evaluate_one = make_bc(config)
    keys = run_keys(runs)
    t0 = time.perf_counter()
    fit = jax.jit(jax.vmap(train_one))
    compiled = fit.lower(keys, expert).compile()
    compile_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    result = compiled(keys, expert)
    jax.block_until_ready(result)
    returns, returns_det = (
        np.asarray(r)
        for r in jax.jit(jax.vmap(evaluate_one))(
            result, jax.vmap(lambda k: jax.random.fold_in(k, 99))(keys)
        )
    )
    run_s = time.perf_counter() - t1
    log(
        f"  bc        {config.bc.steps} steps  eval {returns_det.mean():8.1f} mode, "
        f"{returns.mean():8.1f} sampled  ({run_s:6.1f} s)"
    )
    return dict(
        final_returns=returns,
        final_returns_deterministic=returns_det,
        compile_s=compile_s,
        run_s=run_s,
        val_losses=np.asarray(result.val_losses),
        val_accuracies=np.asarray(result.val_accuracies),
        best_step=np.asarray(result.best_step),
    )

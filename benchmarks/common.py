"""Helpers shared by the benchmark scripts (run as ``python benchmarks/<script>.py``)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np

from gmmil_jax import envs, experts
from gmmil_jax.data import ExpertData


def script_parser(doc: str) -> argparse.ArgumentParser:
    """A benchmark script's parser: its docstring as the help text, and ``--out``, the
    folder its JSON result goes to (``write_result``)."""
    p = argparse.ArgumentParser(
        description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--out", default="benchmarks/results", help="output folder")
    return p


_START = time.perf_counter()


def say(message: str) -> None:
    """Print ``[  12.3 s] message`` at once (seconds since the script's import): a run
    killed at its time limit (the accelerator queue's items) still shows where it was."""
    print(f"[{time.perf_counter() - _START:7.1f} s] {message}", flush=True)


def best_time(
    fn: Callable, *args: Any, repeats: int = 3, clock: Callable[[], float] = time.perf_counter
) -> float:
    """Best seconds of ``repeats`` calls of ``fn(*args)`` on ``clock`` (wall time by
    default), after one warm-up call."""
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        t = clock()
        jax.block_until_ready(fn(*args))
        best = min(best, clock() - t)
    return best


def best_cpu_time(fn: Callable, *args: Any, repeats: int = 3) -> float:
    """``best_time`` in process CPU seconds (all threads).

    On a machine shared with other jobs the wall time of a call swings with their load;
    the CPU time this process spends is much steadier, so ratios of two host-side loops
    (the C backend against bare ``mujoco.rollout``) are read from it.
    """
    return best_time(fn, *args, repeats=repeats, clock=time.process_time)


def compile_timed(fn: Callable, *args: Any) -> tuple[Any, float]:
    """``(jax.jit(fn) compiled for args, compile seconds)``."""
    t = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return compiled, time.perf_counter() - t


def result_path(out: str | Path, stem: str, info: dict[str, Any]) -> Path:
    """``<out>/<stem>-<device>.json`` (folder created), device from ``environment_info``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    device = info["device"].replace(":", "-").replace(" ", "_")
    return out / f"{stem}-{device}.json"


def write_result(
    out: str | Path, stem: str, info: dict[str, Any], args: Any, quiet: bool = False, **fields: Any
) -> Path:
    """``result_path(out, stem, info)`` holding the environment, the script's arguments and
    ``fields`` (indented JSON); prints its path (``quiet``: not, for the partial results a
    script writes after each measurement, so that a cut run keeps what it measured)."""
    path = result_path(out, stem, info)
    path.write_text(json.dumps(dict(environment=info, args=vars(args), **fields), indent=2))
    if not quiet:
        print(f"wrote {path}")
    return path


def expert_of_size(task: str, m: int, runs: int) -> tuple[ExpertData, str]:
    """``ExpertData [runs, m, …]``: the shipped pairs repeated to ``m`` rows (or synthetic)."""
    spec = envs.spec(task)
    try:
        obs, actions = experts.load_demos(task).pairs()
        source = f"shipped demonstrations ({obs.shape[0]} pairs) repeated to M rows"
    except (experts.ExpertError, FileNotFoundError):
        rng = np.random.default_rng(0)
        obs = rng.standard_normal((m, spec.obs_dim)).astype(np.float32)
        if spec.discrete:
            actions = rng.integers(0, spec.action_dim, m).astype(np.int32)
        else:
            actions = rng.uniform(spec.action_low, spec.action_high, (m, spec.action_dim))
            actions = actions.astype(np.float32)
        source = "synthetic: Gaussian observations, uniform actions (no shipped demonstrations)"
    idx = np.arange(m) % obs.shape[0]

    def stack(a):
        return np.ascontiguousarray(np.broadcast_to(a[idx], (runs,) + a[idx].shape))

    weights = np.ones((runs, m), np.float32)
    return ExpertData(obs=stack(obs), actions=stack(actions), weights=weights), source

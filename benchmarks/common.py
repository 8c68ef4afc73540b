"""Helpers shared by the benchmark scripts (run as ``python benchmarks/<script>.py``)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

import jax


def best_time(fn: Callable, *args: Any, repeats: int = 3) -> float:
    """Best wall seconds of ``repeats`` calls of ``fn(*args)``, after one warm-up call."""
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best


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

"""MJX on a CPU with jaxlib < 0.11: lower ``cholesky`` without LAPACK, so that it cannot hang.

jaxlib 0.10 (the newest on Python 3.11) runs a batched Cholesky on the CPU as the LAPACK
custom call ``lapack_?potrf_ffi``, which splits its batch over XLA's intra-op thread pool
and then waits, on a thread of that same pool, for the pieces (``ParallelBatchMap``). When
as many Cholesky calls run at once as the pool has threads (two on a 2-core machine: MJX
factorises the mass matrix and the Newton solver's Hessian of every copy, and XLA may run
both at once), every thread waits and none is left to do the work: the program stops at
0 % CPU and never returns (seen with ``benchmarks/env_throughput.py --backend mjx --env
halfcheetah --num-envs 1000``; every pool thread parked in ``BlockingCounter::Wait`` under
``CholeskyFactorization``). jaxlib 0.11 runs the batch inline, as does jaxlib on a GPU.

``use_hlo_cholesky_on_cpu()`` registers XLA's own Cholesky (the ``cholesky`` HLO op, which
XLA expands into plain loops) as the CPU lowering of ``jax.lax.linalg.cholesky_p`` for the
rest of the process: the same factor (float32 round-off), no custom call, nothing to wait
for. ``MujocoTask`` calls it when it builds an MJX task while JAX's platform is the CPU; the
C engine (the CPU default, ``--backend auto``) uses no Cholesky from JAX at all.
"""

from __future__ import annotations

import jax
from jax.interpreters import mlir

__all__ = ["needs_hlo_cholesky", "use_hlo_cholesky_on_cpu"]

_applied = False


def _jaxlib_version() -> tuple[int, ...]:
    import jaxlib.version

    return tuple(int(p) for p in jaxlib.version.__version__.split(".")[:2] if p.isdigit())


def needs_hlo_cholesky() -> bool:
    """True where the LAPACK Cholesky can hang: jaxlib < 0.11 with the CPU as the platform."""
    return _jaxlib_version() < (0, 11) and jax.default_backend() == "cpu"


def use_hlo_cholesky_on_cpu() -> bool:
    """Lower ``cholesky`` on the CPU to XLA's HLO op where ``needs_hlo_cholesky()`` (once per
    process; programs compiled earlier keep theirs). Returns whether the lowering is ours."""
    global _applied
    if not _applied and needs_hlo_cholesky():
        # jax's own lowering for platforms without LAPACK: the ``cholesky`` HLO op
        from jax._src.lax.linalg import _cholesky_lowering

        mlir.register_lowering(jax.lax.linalg.cholesky_p, _cholesky_lowering, platform="cpu")
        _applied = True
    return _applied

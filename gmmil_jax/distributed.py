"""Several processes (hosts) through ``jax.distributed``, JAX's multi-process runtime.

Every process runs the same program on its own local devices; ``initialize`` joins them
into one runtime, after which ``jax.devices()`` lists the devices of all processes and
a jitted function over arrays sharded on them runs as one SPMD program. The trainer
splits its run axis over these global devices (``Trainer.place``); each process builds
only its own shards, from the same host data. Process 0 writes the run folder; the
others compute and take part in the collectives (gathering metrics, checkpoints).

``initialize`` must come before anything else touches JAX's devices (``jax.devices()``,
the first computation): ``python -m gmmil_jax.run --distributed`` calls it first.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import numpy as np
from jax.experimental import multihost_utils


def initialize(
    coordinator: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    timeout_s: int = 300,
) -> None:
    """Join this process to the others of the job (``jax.distributed.initialize``).

    Arguments left out come from ``JAX_COORDINATOR_ADDRESS`` (``host:port`` of process
    0), ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID`` where set, else from the cluster
    JAX detects (SLURM, Open MPI, Kubernetes, Cloud TPU). On CPU the cross-process
    collectives go through gloo. ``timeout_s`` bounds the wait for the other processes.
    """
    if num_processes is None and os.environ.get("JAX_NUM_PROCESSES"):
        num_processes = int(os.environ["JAX_NUM_PROCESSES"])
    if process_id is None and os.environ.get("JAX_PROCESS_ID"):
        process_id = int(os.environ["JAX_PROCESS_ID"])
    # CPU devices only talk across processes through a collectives library; where this
    # jax has the option and leaves it off, choose gloo (shipped with jaxlib).
    if getattr(jax.config, "jax_cpu_collectives_implementation", "gloo") in (None, "", "none"):
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        coordinator_address=coordinator,
        num_processes=num_processes,
        process_id=process_id,
        initialization_timeout=timeout_s,
    )


def is_main_process() -> bool:
    """Whether this is process 0, the one that writes logs, metrics and run files."""
    return jax.process_index() == 0


def agree(flag: bool) -> bool:
    """Process 0's ``flag`` on every process, for decisions all must take together (stop)."""
    if jax.process_count() == 1:
        return bool(flag)
    return bool(np.asarray(multihost_utils.broadcast_one_to_all(np.int32(flag))))


def to_host(tree: Any) -> Any:
    """NumPy copy of every leaf of ``tree``, with its global shape.

    Arrays spread over the devices of several processes are gathered first
    (``process_allgather``): every process must call this at the same point. On one
    process it is ``np.asarray`` of each leaf.
    """

    def one(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(x)

    return jax.tree.map(one, tree)


def broadcast_string(text: str, max_bytes: int = 4096) -> str:
    """Process 0's ``text`` on every process (a run name, an error message)."""
    if jax.process_count() == 1:
        return text
    buf = np.zeros(max_bytes, np.uint8)
    raw = np.frombuffer(text.encode()[:max_bytes], np.uint8)
    buf[: raw.size] = raw
    out = np.asarray(multihost_utils.broadcast_one_to_all(buf))
    return bytes(out).rstrip(b"\0").decode(errors="replace")

"""Orbax checkpoints of pytrees (train states, policies), with clear errors.

A checkpoint folder holds numbered steps (``<dir>/<step>/``) written synchronously, so a
run killed at any moment leaves the previous complete step readable. Pytrees are saved
as Flax state dicts (plain nested dicts of arrays) and restored into the structure of a
freshly built ``target``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import numpy as np
import orbax.checkpoint as ocp


class CheckpointError(RuntimeError):
    """A checkpoint is missing, incomplete or does not match the model."""


def _manager(
    directory: Path, keep: int | None = None, create: bool = True, **kwargs: Any
) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(
        max_to_keep=keep, create=create, enable_async_checkpointing=False
    )
    return ocp.CheckpointManager(os.fspath(Path(directory).absolute()), options=options, **kwargs)


def _stored(tree: Any) -> Any:
    """The state dict of ``tree`` with every zero-size array (orbax cannot store them; e.g.
    ``mjx.Data.act`` of a model without activations) replaced by a one-element
    placeholder. ``restore`` puts the target's own empty arrays back."""
    return jax.tree.map(
        lambda x: np.zeros((1,), np.asarray(x).dtype) if np.size(x) == 0 else np.asarray(x),
        flax.serialization.to_state_dict(tree),
    )


def save(directory: Path, step: int, tree: Any, keep: int | None = None) -> None:
    """Write ``tree`` as step ``step`` under ``directory`` (keeping the newest ``keep``)."""
    state = _stored(tree)
    with _manager(directory, keep) as mgr:
        mgr.save(step, args=ocp.args.StandardSave(state), force=True)
        mgr.wait_until_finished()


def latest_step(directory: Path) -> int | None:
    """Newest complete step in ``directory``, or None when there is none."""
    if not Path(directory).is_dir():
        return None
    with _manager(directory, create=False) as mgr:
        return mgr.latest_step()


def restore(
    directory: Path, target: Any, step: int | None = None, partial: bool = False
) -> tuple[int, Any]:
    """Restore step ``step`` (default: newest) into the structure of ``target``.

    With ``partial``, ``target`` is a nested dict naming only some entries of the stored
    state dict (e.g. ``{"policy_params": …, "obs_stats": …}`` of a ``TrainState``); the
    rest (environment state, large for MuJoCo batches) is not read.
    Raises ``CheckpointError`` with one clear line when the folder has no checkpoint, or
    when the stored arrays do not match ``target`` (other task, network or seeds).
    """
    directory = Path(directory)
    step = latest_step(directory) if step is None else step
    if step is None:
        raise CheckpointError(f"no checkpoint found in {directory}")
    abstract = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype), _stored(target)
    )
    try:
        if partial:
            with _manager(
                directory, create=False, item_handlers=ocp.PyTreeCheckpointHandler()
            ) as mgr:
                restored = mgr.restore(
                    step,
                    args=ocp.args.PyTreeRestore(
                        item=abstract,
                        restore_args=ocp.checkpoint_utils.construct_restore_args(abstract),
                        partial_restore=True,
                    ),
                )
        else:
            with _manager(directory, create=False) as mgr:
                restored = mgr.restore(step, args=ocp.args.StandardRestore(abstract))
    except Exception as err:  # orbax raises many types; the user needs one line
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            f"checkpoint {directory}/{step} cannot be read or does not match this "
            f"configuration ({type(err).__name__}: {first[:200]})"
        ) from None
    mismatched = [
        (jax.tree_util.keystr(path), np.shape(r), a.shape)
        for (path, a), r in zip(
            jax.tree_util.tree_flatten_with_path(abstract)[0], jax.tree.leaves(restored)
        )
        if np.shape(r) != a.shape
    ]
    if mismatched:
        name, stored, wanted = mismatched[0]
        raise CheckpointError(
            f"checkpoint {directory}/{step} does not match this configuration: {name} has "
            f"shape {stored} there but {wanted} here (another task, network size or number "
            "of seeds?)"
        )
    full = jax.tree.map(
        lambda t, r: t if np.size(t) == 0 else r, flax.serialization.to_state_dict(target), restored
    )
    return step, flax.serialization.from_state_dict(target, full)

"""Expert demonstrations: a validated container, stored as ``.npz`` with a schema.

``Demonstrations`` holds ``N`` trajectories padded to the task's time limit ``T``:

- ``obs [N, T, obs_dim]`` float32: the observation at each step,
- ``actions [N, T]`` int32 (discrete) or ``[N, T, act_dim]`` float32,
- ``lengths [N]`` int32: valid steps of each trajectory (the rest is zero padding),
- ``returns [N]`` float32: undiscounted true return of each trajectory,

plus ``metadata``: schema version, task, task version, expert return, number of
trajectories, seed and how the actions were drawn. Files are plain ``.npz`` (no
pickles); the metadata is a JSON string inside it.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import flax.struct
import numpy as np

SCHEMA_VERSION = 1


class DatasetError(ValueError):
    """A demonstration file is missing, malformed, or does not fit the task."""


@dataclasses.dataclass(frozen=True)
class Demonstrations:
    """Padded expert trajectories (see the module docstring for shapes)."""

    obs: np.ndarray
    actions: np.ndarray
    lengths: np.ndarray
    returns: np.ndarray
    metadata: dict[str, Any]

    def __post_init__(self):
        validate(self)

    @property
    def num_trajectories(self) -> int:
        return int(self.obs.shape[0])

    @property
    def task(self) -> str:
        return str(self.metadata["task"])

    def valid_mask(self) -> np.ndarray:
        """``[N, T]`` True on the steps that belong to a trajectory."""
        return np.arange(self.obs.shape[1])[None, :] < self.lengths[:, None]

    def take(self, n: int) -> "Demonstrations":
        """The first ``n`` trajectories."""
        if not 0 < n <= self.num_trajectories:
            raise DatasetError(
                f"asked for {n} trajectories but the {self.task} dataset has "
                f"{self.num_trajectories}; generate more with `python -m gmmil_jax.experts demos`"
            )
        meta = dict(self.metadata, num_trajectories=n)
        return Demonstrations(
            self.obs[:n], self.actions[:n], self.lengths[:n], self.returns[:n], meta
        )

    def pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """All valid state-action pairs, ``obs [M, obs_dim]`` and ``actions [M, ...]``."""
        mask = self.valid_mask()
        return self.obs[mask], self.actions[mask]


_REQUIRED_META = ("schema_version", "task", "num_trajectories")


def validate(d: Demonstrations, task_spec: Any = None) -> None:
    """Raise ``DatasetError`` (one clear line) unless ``d`` is well formed.

    With ``task_spec`` (a ``TaskSpec``) also checks the task name and dimensions.
    """
    for key in _REQUIRED_META:
        if key not in d.metadata:
            raise DatasetError(f"dataset metadata lacks '{key}'")
    if d.metadata["schema_version"] != SCHEMA_VERSION:
        raise DatasetError(
            f"dataset schema version {d.metadata['schema_version']} is not supported "
            f"(this gmmil_jax reads version {SCHEMA_VERSION})"
        )
    if d.obs.ndim != 3:
        raise DatasetError(f"obs must be [N, T, obs_dim], got shape {d.obs.shape}")
    n, t, _ = d.obs.shape
    if n == 0:
        raise DatasetError("the dataset holds no trajectories")
    if d.actions.shape[:2] != (n, t):
        raise DatasetError(f"actions {d.actions.shape} do not match obs {d.obs.shape}")
    if d.lengths.shape != (n,) or d.returns.shape != (n,):
        raise DatasetError(f"lengths {d.lengths.shape} and returns {d.returns.shape} must be [{n}]")
    if np.any(d.lengths < 1) or np.any(d.lengths > t):
        raise DatasetError(f"trajectory lengths must lie in [1, {t}]")
    if int(d.metadata["num_trajectories"]) != n:
        raise DatasetError(
            f"metadata says {d.metadata['num_trajectories']} trajectories, arrays hold {n}"
        )
    mask = np.arange(t)[None, :] < d.lengths[:, None]
    if not (np.all(np.isfinite(d.obs[mask])) and np.all(np.isfinite(d.actions[mask]))):
        raise DatasetError("the dataset contains NaN or Inf in its observations or actions")
    if task_spec is not None:
        if d.metadata["task"] != task_spec.name:
            raise DatasetError(
                f"dataset is for task '{d.metadata['task']}', not '{task_spec.name}'"
            )
        if d.obs.shape[2] != task_spec.obs_dim:
            raise DatasetError(
                f"dataset observations have {d.obs.shape[2]} dimensions, "
                f"task '{task_spec.name}' has {task_spec.obs_dim}"
            )
        if task_spec.discrete:
            if d.actions.ndim != 2 or not np.issubdtype(d.actions.dtype, np.integer):
                raise DatasetError(f"task '{task_spec.name}' needs integer actions [N, T]")
            if np.any(d.actions[mask] < 0) or np.any(d.actions[mask] >= task_spec.action_dim):
                raise DatasetError(f"actions outside [0, {task_spec.action_dim}) in the dataset")
        elif d.actions.ndim != 3 or d.actions.shape[2] != task_spec.action_dim:
            raise DatasetError(
                f"dataset actions {d.actions.shape} do not match task '{task_spec.name}' "
                f"({task_spec.action_dim} action dimensions)"
            )


def save(path: str | Path, d: Demonstrations) -> None:
    """Write ``d`` to ``path`` (``.npz``, compressed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(
        tmp,
        obs=d.obs,
        actions=d.actions,
        lengths=d.lengths,
        returns=d.returns,
        metadata=np.array(json.dumps(d.metadata)),
    )
    tmp.replace(path)  # atomic: a crash never leaves half a dataset under the real name


def load(path: str | Path, task_spec: Any = None) -> Demonstrations:
    """Read and validate a dataset; with ``task_spec``, check it fits that task."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"no dataset at {path}")
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in ("obs", "actions", "lengths", "returns", "metadata")}
    except KeyError as err:
        raise DatasetError(f"{path} lacks the array {err}; is it a gmmil_jax dataset?") from None
    except Exception as err:  # zipfile/npy errors: truncated or not an npz at all
        raise DatasetError(
            f"{path} is corrupt or not an .npz file ({type(err).__name__})"
        ) from None
    try:
        metadata = json.loads(str(arrays["metadata"]))
    except json.JSONDecodeError:
        raise DatasetError(f"{path} has unreadable metadata") from None
    d = Demonstrations(
        obs=arrays["obs"].astype(np.float32),
        actions=arrays["actions"],
        lengths=arrays["lengths"].astype(np.int32),
        returns=arrays["returns"].astype(np.float32),
        metadata=metadata,
    )
    validate(d, task_spec)
    return d


# ----------------------------------------------------------------------------- learner input


@flax.struct.dataclass
class ExpertData:
    """The expert state-action pairs a learner receives, padded to a fixed size.

    ``obs [M, obs_dim]``, ``actions [M]`` (int32) or ``[M, act_dim]``, ``weights [M]``
    (1 for a real pair, 0 for padding). Stacked with a leading seed axis ``[S, M, …]``
    when several runs are vmapped, each run with its own subsampling offsets.
    """

    obs: np.ndarray
    actions: np.ndarray
    weights: np.ndarray

    @property
    def num_pairs(self) -> np.ndarray:
        return self.weights.sum(axis=-1)


def subsample_pairs(
    d: Demonstrations, every: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Every ``every``-th pair of each trajectory, from a random offset in [0, every)."""
    if every < 1:
        raise DatasetError(f"subsampling step must be ≥ 1, got {every}")
    obs, acts = [], []
    for i in range(d.num_trajectories):
        n = int(d.lengths[i])
        start = int(rng.integers(0, min(every, n)))
        obs.append(d.obs[i, start:n:every])
        acts.append(d.actions[i, start:n:every])
    return np.concatenate(obs), np.concatenate(acts)


def expert_data(d: Demonstrations, every: int, seeds: list[int]) -> ExpertData:
    """``ExpertData`` stacked over ``seeds`` (one random subsampling offset draw per seed)."""
    per_seed = [subsample_pairs(d, every, np.random.default_rng(s)) for s in seeds]
    m = max(o.shape[0] for o, _ in per_seed)

    def pad(a):
        return np.concatenate([a, np.zeros((m - a.shape[0],) + a.shape[1:], a.dtype)])

    return ExpertData(
        obs=np.stack([pad(o) for o, _ in per_seed]).astype(np.float32),
        actions=np.stack([pad(a) for _, a in per_seed]),
        weights=np.stack(
            [np.concatenate([np.ones(o.shape[0]), np.zeros(m - o.shape[0])]) for o, _ in per_seed]
        ).astype(np.float32),
    )

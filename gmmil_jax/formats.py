"""Demonstrations in the formats people already hold: import, export and ``convert``.

Every importer returns a validated ``data.Demonstrations`` for one task: observation and
action dimensions checked against ``envs.spec(task)``, discrete actions whole numbers in
``[0, action_dim)``, no NaN or Inf. Every failure is one ``data.DatasetError`` line that
says what is wrong and what to do. The formats, by the names ``--from``/``--to`` take:

``gmmil``
    our own ``.npz`` (``data.save``/``data.load``, schema v1).
``flat-npz``
    one ``.npz`` of concatenated steps, as stable-baselines3 or imitation's
    ``flatten_trajectories`` leave them: ``obs [M, obs_dim]``, ``acts`` (or ``actions``)
    ``[M]`` / ``[M, act_dim]``, ``dones [M]`` (True on the last step of each episode),
    optional ``rews`` (or ``rewards``) ``[M]``; ``next_obs`` must match ``obs`` in shape and
    is otherwise unused; ``infos`` is ignored (never unpickled).
``imitation``
    a HuggingFace ``datasets`` folder as ``imitation.data.serialize.save`` writes it
    (imitation >= 1.0): one row per trajectory, columns ``obs [T+1, obs_dim]``,
    ``acts [T(, act_dim)]``, ``infos [T]`` (jsonpickled strings, ignored), ``terminal``
    (bool) and, for ``TrajectoryWithRew``, ``rews [T]``. Needs ``pip install datasets``.
``imitation-pickle``
    a pickled list of imitation's ``Trajectory``/``TrajectoryWithRew`` (imitation < 1.0).
    Read only, through an unpickler that builds nothing but those trajectories, NumPy
    arrays and plain containers (no imitation import, no arbitrary code).
``d4rl``
    D4RL HDF5: flat ``observations [M, obs_dim]``, ``actions``, ``rewards``, ``terminals``,
    ``timeouts`` (older files lack ``timeouts``); an episode ends on the step where
    ``terminals`` or ``timeouts`` is set. Needs ``pip install h5py``.
``minari``
    Minari's HDF5 layout (``main_data.hdf5``, or a dataset folder holding
    ``data/main_data.hdf5``): groups ``episode_<i>`` with ``observations [T+1, obs_dim]``,
    ``actions [T(, act_dim)]``, ``rewards``, ``terminations``, ``truncations`` (``[T]`` or
    ``[T, 1]``). Only the HDF5 file is written, not Minari's dataset folder and metadata.
    Needs ``pip install h5py``.

Conventions shared by all of them:

- Our trajectories hold ``T`` observations for ``T`` actions. Formats that also store the
  observation after the last action (``imitation``, ``minari``) lose it on import; on
  export the last observation is repeated in its place (a stand-in, not a recorded state).
- We keep one return per trajectory, not per-step rewards. Exported rewards put each
  trajectory's return on its last step and zero elsewhere: returns survive every round
  trip, single rewards are not the environment's. A source without rewards gives NaN
  returns and ``metadata["returns_known"] = False``; exports then leave rewards out where
  the format allows it and write zeros (with a warning) where it does not.
- ``metadata["trajectory_ends"]`` says per trajectory whether it ``"terminated"`` or was
  ``"truncated"`` (time limit, or the recording stopped). A flat ``done`` does not say
  which: a done before the task's time limit counts as termination (never on tasks that
  cannot terminate). Trailing flat steps with no final done are **kept** as a truncated
  trajectory and flagged ``metadata["last_trajectory_incomplete"] = True``;
  ``drop_incomplete=True`` (``--drop-incomplete``) drops them with a warning instead.
- Trajectories are padded to the task's time limit. A longer one is refused, since it
  was probably recorded with another version of the task; ``clip=True`` (``--clip``)
  cuts it at the limit and marks it truncated.
- Files we export carry our metadata (task, seed, expert return, ...) beside the data
  (``gmmil_metadata``); importing such a file for another task is refused.

``python -m gmmil_jax.formats convert IN OUT --task TASK [--from F] [--to F]`` converts
between any of them (formats guessed from names and contents when omitted).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import io
import json
import pickle
import re
import shutil
import sys
import warnings
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gmmil_jax import data, envs
from gmmil_jax.data import DatasetError, Demonstrations
from gmmil_jax.envs import TaskSpec

FORMATS = ("gmmil", "flat-npz", "imitation", "imitation-pickle", "d4rl", "minari")
"""Names of the formats ``load`` reads."""
WRITABLE_FORMATS = ("gmmil", "flat-npz", "imitation", "d4rl", "minari")
"""Names of the formats ``save`` writes (no pickles: see the house style)."""

_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
_ZIP_MAGIC = b"PK\x03\x04"
_META_KEY = "gmmil_metadata"


# ----------------------------------------------------------------------------- episodes


@dataclasses.dataclass(frozen=True)
class Episode:
    """One trajectory as a foreign format holds it, before checking and padding.

    ``obs [T, obs_dim]`` (the observation before each action), ``actions [T]`` (discrete)
    or ``[T, act_dim]``, ``rewards [T]`` or None when unknown; ``terminated`` is True when
    the episode ended in a terminal state, False when it was cut.
    """

    obs: Any
    actions: Any
    rewards: Any
    terminated: bool


def _numeric(x: Any, what: str, where: str) -> np.ndarray:
    try:
        a = np.asarray(x)
    except (ValueError, TypeError):
        a = np.asarray([], dtype=object)  # ragged lists: reported below
    if a.dtype == object or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
        raise DatasetError(
            f"{where}: {what} are not a numeric array (got {type(x).__name__}, dtype "
            f"{a.dtype}); dict, image or ragged {what} are not supported"
        )
    return a


def _first_bad_step(bad: np.ndarray) -> int:
    return int(np.argwhere(bad)[0][0])


def check_obs(obs: Any, spec: TaskSpec, where: str) -> np.ndarray:
    """``obs [T, obs_dim]`` as float32, or a ``DatasetError`` naming the first problem."""
    a = _numeric(obs, "observations", where)
    if a.ndim != 2:
        raise DatasetError(
            f"{where}: observations must be [steps, {spec.obs_dim}], got shape {a.shape}"
        )
    if a.shape[1] != spec.obs_dim:
        raise DatasetError(
            f"{where}: observations have {a.shape[1]} dimensions but task '{spec.name}' has "
            f"{spec.obs_dim}; is the file for another task?"
        )
    a = a.astype(np.float32)
    bad = ~np.isfinite(a)
    if bad.any():
        raise DatasetError(
            f"{where}: the observation at step {_first_bad_step(bad)} contains NaN or Inf; "
            "repair or drop that trajectory"
        )
    return a


def check_actions(actions: Any, spec: TaskSpec, where: str) -> np.ndarray:
    """``actions [T]`` int32 (discrete) or ``[T, act_dim]`` float32, checked for ``spec``.

    Discrete actions may be stored as ``[T, 1]`` or as floats holding whole numbers; a
    continuous task with one action dimension accepts ``[T]``.
    """
    a = _numeric(actions, "actions", where)
    if spec.discrete:
        if a.ndim == 2 and a.shape[1] == 1:
            a = a[:, 0]
        if a.ndim != 1:
            raise DatasetError(
                f"{where}: task '{spec.name}' takes one integer action per step, got actions "
                f"of shape {a.shape} (one-hot actions: store their argmax)"
            )
        f = a.astype(np.float64)
        bad = ~np.isfinite(f)
        if bad.any():
            raise DatasetError(f"{where}: the action at step {_first_bad_step(bad)} is NaN or Inf")
        bad = f != np.round(f)
        if bad.any():
            t = _first_bad_step(bad)
            raise DatasetError(
                f"{where}: action {f[t]} at step {t} is not a whole number; task '{spec.name}' "
                f"takes integer actions in [0, {spec.action_dim})"
            )
        bad = (f < 0) | (f >= spec.action_dim)
        if bad.any():
            t = _first_bad_step(bad)
            raise DatasetError(
                f"{where}: action {int(f[t])} at step {t} is outside [0, {spec.action_dim}) "
                f"for task '{spec.name}'; is the file for another task?"
            )
        return f.astype(np.int32)
    if a.ndim == 1 and spec.action_dim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[1] != spec.action_dim:
        raise DatasetError(
            f"{where}: actions have shape {a.shape} but task '{spec.name}' takes "
            f"[steps, {spec.action_dim}]; is the file for another task?"
        )
    a = a.astype(np.float32)
    bad = ~np.isfinite(a)
    if bad.any():
        raise DatasetError(
            f"{where}: the action at step {_first_bad_step(bad)} contains NaN or Inf; "
            "repair or drop that trajectory"
        )
    return a


def _check_rewards(rewards: Any, steps: int, where: str) -> np.ndarray:
    r = _numeric(rewards, "rewards", where)
    if r.ndim == 2 and r.shape[1] == 1:
        r = r[:, 0]
    if r.shape != (steps,):
        raise DatasetError(f"{where}: rewards have shape {r.shape}, expected [{steps}]")
    r = r.astype(np.float64)
    bad = ~np.isfinite(r)
    if bad.any():
        raise DatasetError(f"{where}: the reward at step {_first_bad_step(bad)} is NaN or Inf")
    return r


def _flags(x: Any, steps: int, name: str, where: str) -> np.ndarray:
    """A ``[steps]`` boolean array from bools or 0/1 numbers (``[steps, 1]`` accepted)."""
    a = _numeric(x, name, where)
    if a.ndim == 2 and a.shape[1] == 1:
        a = a[:, 0]
    if a.shape != (steps,):
        raise DatasetError(f"{where}: '{name}' has shape {a.shape}, expected [{steps}]")
    if a.dtype != bool and not np.all((a == 0) | (a == 1)):
        raise DatasetError(f"{where}: '{name}' must hold booleans or 0/1")
    return a.astype(bool)


def _carried_metadata(stored: Any, spec: TaskSpec, where: str) -> dict[str, Any]:
    """Our metadata written beside exported data, checked to be for ``spec``'s task."""
    if stored is None:
        return {}
    try:
        meta = json.loads(str(stored))
    except json.JSONDecodeError:
        return {}  # someone else's note under our key: not ours to interpret
    if not isinstance(meta, dict):
        return {}
    if meta.get("task", spec.name) != spec.name:
        raise DatasetError(
            f"{where} holds demonstrations of task '{meta['task']}', not '{spec.name}'; "
            f"pass --task {meta['task']}"
        )
    return meta


def from_episodes(
    episodes: Sequence[Episode],
    spec: TaskSpec,
    source_format: str,
    source: str = "",
    *,
    clip: bool = False,
    metadata: Mapping[str, Any] | None = None,
) -> Demonstrations:
    """Check each episode against ``spec`` and pad them into ``Demonstrations``.

    Arrays are ``[N, T_max, ...]`` with ``T_max = spec.max_episode_steps``; returns are
    ``sum_t r_t`` (float64 sum, stored float32), NaN for an episode without rewards.
    ``metadata`` (ours, carried by a file we wrote) is kept under the fields set here.
    """
    label = source or f"the {source_format} input"
    if len(episodes) == 0:
        raise DatasetError(f"{label} holds no trajectories")
    limit = spec.max_episode_steps
    # Our own export wrote zero rewards for unknown returns: they stay unknown.
    rewards_written = (metadata or {}).get("returns_known", True)
    checked, clipped = [], 0
    for i, ep in enumerate(episodes):
        where = f"{label}: trajectory {i}"
        obs = check_obs(ep.obs, spec, where)
        acts = check_actions(ep.actions, spec, where)
        if len(obs) != len(acts):
            raise DatasetError(f"{where}: {len(obs)} observations for {len(acts)} actions")
        if len(acts) == 0:
            raise DatasetError(f"{where} has no steps; drop it")
        rews = None
        if ep.rewards is not None and rewards_written:
            rews = _check_rewards(ep.rewards, len(acts), where)
        terminated = bool(ep.terminated)
        if len(acts) > limit:
            if not clip:
                raise DatasetError(
                    f"{where} has {len(acts)} steps, more than the {limit}-step time limit of "
                    f"task '{spec.name}' ({spec.version}); was it recorded with another "
                    "version of the task? --clip cuts it at the limit"
                )
            obs, acts, rews = obs[:limit], acts[:limit], None if rews is None else rews[:limit]
            terminated, clipped = False, clipped + 1
        checked.append((obs, acts, rews, terminated))

    n = len(checked)
    act_shape = () if spec.discrete else (spec.action_dim,)
    obs_pad = np.zeros((n, limit, spec.obs_dim), np.float32)
    act_pad = np.zeros((n, limit) + act_shape, np.int32 if spec.discrete else np.float32)
    lengths = np.zeros(n, np.int32)
    returns = np.full(n, np.nan, np.float32)
    for i, (obs, acts, rews, _) in enumerate(checked):
        t = len(acts)
        obs_pad[i, :t], act_pad[i, :t], lengths[i] = obs, acts, t
        if rews is not None:
            returns[i] = np.sum(rews)
    meta = dict(metadata or {})
    meta.setdefault("task_version", spec.version)
    meta.update(
        schema_version=data.SCHEMA_VERSION,
        task=spec.name,
        num_trajectories=n,
        source_format=source_format,
        source=str(source),
        trajectory_ends=["terminated" if c[3] else "truncated" for c in checked],
        returns_known=bool(np.all(np.isfinite(returns))),
    )
    if clipped:
        meta["clipped_to_time_limit"] = clipped
    d = Demonstrations(obs_pad, act_pad, lengths, returns, meta)
    data.validate(d, spec)
    return d


def trajectory_ends(d: Demonstrations) -> list[str]:
    """``"terminated"`` or ``"truncated"`` per trajectory of ``d``.

    From ``metadata["trajectory_ends"]`` when an import recorded it, else inferred: a
    trajectory that stops before the task's time limit terminated (unless the task never
    terminates), one that reaches it was truncated.
    """
    n = d.num_trajectories
    ends = d.metadata.get("trajectory_ends")
    recorded = isinstance(ends, list) and len(ends) >= n
    if recorded and all(e in ("terminated", "truncated") for e in ends[:n]):
        return list(ends[:n])
    try:
        spec = envs.spec(d.task)
        limit, can_end = spec.max_episode_steps, spec.ends_on != "never"
    except ValueError:  # a task this version does not know: its padding is the limit
        limit, can_end = d.obs.shape[1], True
    return ["terminated" if can_end and t < limit else "truncated" for t in d.lengths]


def to_episodes(d: Demonstrations) -> list[Episode]:
    """The valid steps of each trajectory; rewards hold its return on the last step."""
    out = []
    for i, end in enumerate(trajectory_ends(d)):
        t = int(d.lengths[i])
        rewards = None
        if np.isfinite(d.returns[i]):
            rewards = np.zeros(t, np.float32)
            rewards[-1] = d.returns[i]
        out.append(Episode(d.obs[i, :t], d.actions[i, :t], rewards, end == "terminated"))
    return out


def _all_rewards(episodes: list[Episode], fmt: str, required: bool) -> list[np.ndarray] | None:
    if all(ep.rewards is not None for ep in episodes):
        return [ep.rewards for ep in episodes]
    if not required:
        return None
    warnings.warn(
        f"the returns are unknown; the {fmt} file gets zero rewards (not the environment's)",
        stacklevel=3,
    )
    return [np.zeros(len(ep.actions), np.float32) for ep in episodes]


# ----------------------------------------------------------------------------- flat steps


def _split_flat(
    obs: np.ndarray,
    actions: np.ndarray,
    rewards: np.ndarray | None,
    dones: np.ndarray,
    terminals: np.ndarray | None,
    spec: TaskSpec,
    where: str,
    drop_incomplete: bool,
) -> tuple[list[Episode], dict[str, Any]]:
    """Cut concatenated steps after each ``done``; ``terminals`` (if known) says which
    dones were terminations. Returns the episodes and metadata about the tail."""
    m = len(obs)
    ends = [int(e) for e in np.flatnonzero(dones) + 1]
    note: dict[str, Any] = {}
    if not ends or ends[-1] < m:
        tail = m - (ends[-1] if ends else 0)
        if drop_incomplete:
            if not ends:
                raise DatasetError(f"{where}: no step is marked done, so no episode is complete")
            warnings.warn(f"{where}: dropped the last {tail} steps (no final done)", stacklevel=4)
            note["dropped_incomplete_steps"] = tail
        else:
            ends.append(m)
            note["last_trajectory_incomplete"] = True
    episodes, start = [], 0
    for end in ends:
        if dones[end - 1]:
            if terminals is not None:
                terminated = bool(terminals[end - 1])
            else:
                terminated = spec.ends_on != "never" and end - start < spec.max_episode_steps
        else:
            terminated = False  # the incomplete tail
        r = None if rewards is None else rewards[start:end]
        episodes.append(Episode(obs[start:end], actions[start:end], r, terminated))
        start = end
    return episodes, note


def from_flat(
    obs: Any,
    actions: Any,
    dones: Any,
    spec: TaskSpec,
    rewards: Any = None,
    *,
    source: str = "",
    drop_incomplete: bool = False,
    clip: bool = False,
    metadata: Mapping[str, Any] | None = None,
) -> Demonstrations:
    """``Demonstrations`` from concatenated steps split after each done.

    ``obs [M, obs_dim]``, ``actions [M]`` / ``[M, act_dim]``, ``dones [M]``, ``rewards [M]``
    or None. See the module docstring for how trailing steps without a done are handled.
    """
    where = source or "flat arrays"
    obs = check_obs(obs, spec, where)
    actions = check_actions(actions, spec, where)
    m = len(obs)
    if m == 0:
        raise DatasetError(f"{where} holds no steps")
    if len(actions) != m:
        raise DatasetError(f"{where}: {m} observations but {len(actions)} actions")
    dones = _flags(dones, m, "dones", where)
    if rewards is not None:
        rewards = _check_rewards(rewards, m, where)
    episodes, note = _split_flat(obs, actions, rewards, dones, None, spec, where, drop_incomplete)
    meta = dict(metadata or {}, **note)
    return from_episodes(episodes, spec, "flat-npz", source, clip=clip, metadata=meta)


def to_flat(d: Demonstrations) -> dict[str, np.ndarray]:
    """The valid steps of ``d`` concatenated: ``obs [M, obs_dim]``, ``acts [M(, act_dim)]``,
    ``dones [M]`` (True on each trajectory's last step) and, when the returns are known,
    ``rews [M]`` (the return on the last step)."""
    episodes = to_episodes(d)
    flat = {
        "obs": np.concatenate([ep.obs for ep in episodes]),
        "acts": np.concatenate([ep.actions for ep in episodes]),
        "dones": np.concatenate(
            [np.arange(len(ep.actions)) == len(ep.actions) - 1 for ep in episodes]
        ),
    }
    rewards = _all_rewards(episodes, "flat-npz", required=False)
    if rewards is not None:
        flat["rews"] = np.concatenate(rewards).astype(np.float32)
    return flat


# ----------------------------------------------------------------------------- files


def _check_file(path: Path) -> None:
    if not path.exists():
        raise DatasetError(f"no file or folder at {path}")
    if path.is_file() and path.stat().st_size == 0:
        raise DatasetError(f"{path} is empty (0 bytes); was the download or export cut short?")


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0]}" if text else type(err).__name__


def _replace_atomically(path: Path, write) -> None:
    """``write(tmp)`` then move ``tmp`` onto ``path``: a crash never leaves half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        write(tmp)
        tmp.replace(path)
    finally:
        if tmp.is_dir():
            shutil.rmtree(tmp)
        elif tmp.exists():
            tmp.unlink()


def _read_npz(path: Path, names: Sequence[str]) -> tuple[dict[str, np.ndarray], list[str]]:
    """The arrays ``names`` that ``path`` holds (others are never read), and all its keys."""
    _check_file(path)
    try:
        with np.load(path, allow_pickle=False) as f:
            if not isinstance(f, np.lib.npyio.NpzFile):
                raise DatasetError(f"{path} is a single .npy array, not an .npz archive")
            files = list(f.files)
            arrays = {}
            for name in names:
                if name in files:
                    try:
                        arrays[name] = f[name]
                    except ValueError as err:
                        if "pickle" not in str(err):
                            raise
                        raise DatasetError(
                            f"{path}: '{name}' is stored as pickled Python objects; save it "
                            "as a numeric array"
                        ) from None
    except DatasetError:
        raise
    except (AttributeError, ValueError, OSError, EOFError, zipfile.BadZipFile) as err:
        raise DatasetError(
            f"{path} is corrupt, truncated or not an .npz file ({type(err).__name__})"
        ) from None
    except Exception as err:  # noqa: BLE001 (zlib, zip and npy errors of a damaged archive)
        raise DatasetError(f"{path} is corrupt or truncated ({type(err).__name__})") from None
    return arrays, files


def load_flat_npz(
    path: str | Path, spec: TaskSpec, *, drop_incomplete: bool = False, clip: bool = False
) -> Demonstrations:
    """Read a flat ``.npz`` (see ``flat-npz`` in the module docstring)."""
    path = Path(path)
    wanted = ("obs", "acts", "actions", "dones", "rews", "rewards", "next_obs", _META_KEY)
    arrays, files = _read_npz(path, wanted)
    acts = arrays.get("acts", arrays.get("actions"))
    if "obs" not in arrays or acts is None or "dones" not in arrays:
        raise DatasetError(
            f"{path} is not a flat demonstration file: it needs 'obs', 'acts' (or 'actions') "
            f"and 'dones' (True on each episode's last step); it has {', '.join(files) or 'nothing'}"
        )
    obs = arrays["obs"]
    if "next_obs" in arrays and arrays["next_obs"].shape != obs.shape:
        raise DatasetError(
            f"{path}: next_obs {arrays['next_obs'].shape} does not match obs {obs.shape}"
        )
    rewards = arrays.get("rews", arrays.get("rewards"))
    meta = _carried_metadata(arrays.get(_META_KEY), spec, str(path))
    return from_flat(
        obs,
        acts,
        arrays["dones"],
        spec,
        rewards,
        source=str(path),
        drop_incomplete=drop_incomplete,
        clip=clip,
        metadata=meta,
    )


def save_flat_npz(path: str | Path, d: Demonstrations) -> None:
    """Write ``to_flat(d)`` (plus our metadata as a JSON string) to a compressed ``.npz``."""
    arrays = dict(to_flat(d), **{_META_KEY: np.array(json.dumps(d.metadata))})

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:  # a file object: numpy adds no ".npz" to the name
            np.savez_compressed(f, **arrays)

    _replace_atomically(Path(path), write)


# ----------------------------------------------------------------------------- imitation


@dataclasses.dataclass(frozen=True)
class ImitationTrajectory:
    """The fields of imitation's ``TrajectoryWithRew``, without depending on imitation.

    ``obs [T+1, obs_dim]``, ``acts [T]`` / ``[T, act_dim]``, ``infos`` (None),
    ``terminal``, ``rews [T]`` float32 or None. ``imitation.data.types.TrajectoryWithRew(
    **vars(t))`` (or ``Trajectory`` when ``rews`` is None, dropping it) makes imitation's own.
    """

    obs: np.ndarray
    acts: np.ndarray
    infos: Any
    terminal: bool
    rews: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.acts)


def _field(item: Any, name: str) -> Any:
    if isinstance(item, Mapping):
        return item.get(name)
    return getattr(item, name, None)


def from_imitation(
    trajectories: Sequence[Any],
    spec: TaskSpec,
    *,
    source: str = "",
    clip: bool = False,
    metadata: Mapping[str, Any] | None = None,
) -> Demonstrations:
    """``Demonstrations`` from imitation-style trajectories (objects or mappings).

    Each item has ``obs [T+1, obs_dim]`` (one more observation than actions: the final
    one, dropped here), ``acts [T(, act_dim)]``, ``terminal`` (False when missing) and
    optionally ``rews [T]``; ``infos`` is ignored. Duck-typed: imitation need not be
    installed.
    """
    label = source or "imitation trajectories"
    if isinstance(trajectories, (str, Path, bytes)):
        raise DatasetError(f"{label}: got a path, not trajectories; read files with formats.load")
    try:
        items = list(trajectories)
    except TypeError:
        raise DatasetError(
            f"{label}: expected a sequence of trajectories, got {type(trajectories).__name__}"
        ) from None
    episodes = []
    for i, item in enumerate(items):
        where = f"{label}: trajectory {i}"
        obs, acts = _field(item, "obs"), _field(item, "acts")
        if obs is None or acts is None:
            raise DatasetError(
                f"{where} ({type(item).__name__}) has no 'obs' and 'acts'; expected imitation "
                "Trajectory objects or mappings with those fields"
            )
        obs = check_obs(obs, spec, where)
        acts = check_actions(acts, spec, where)
        if len(obs) != len(acts) + 1:
            raise DatasetError(
                f"{where}: {len(obs)} observations for {len(acts)} actions; imitation "
                "trajectories hold one more observation than actions (the final one)"
            )
        terminal = _field(item, "terminal")
        rews = _field(item, "rews")
        episodes.append(Episode(obs[:-1], acts, rews, bool(terminal)))
    return from_episodes(episodes, spec, "imitation", source, clip=clip, metadata=metadata)


def to_imitation(d: Demonstrations) -> list[ImitationTrajectory]:
    """``d`` as imitation-style trajectories; the final observation repeats the last one
    (we do not store it), ``rews`` hold the return on the last step (None if unknown)."""
    out = []
    for ep in to_episodes(d):
        obs = np.concatenate([ep.obs, ep.obs[-1:]])
        out.append(ImitationTrajectory(obs, ep.actions, None, ep.terminated, ep.rewards))
    return out


class _PickledTrajectory:
    """Receives the fields of a pickled imitation trajectory; imitation is never imported."""


# What a pickle of imitation trajectories may build: the trajectories, NumPy arrays,
# scalars and dtypes, and plain containers inside ``infos``. Anything else is refused,
# so loading a pickle cannot run code.
_PICKLE_ALLOWED = {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy._core.numeric", "_frombuffer"),
    ("copyreg", "_reconstructor"),
    ("_codecs", "encode"),  # bytes in protocols 0-2
    ("builtins", "object"),
    ("collections", "OrderedDict"),
}


class _TrajectoryUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if module.split(".")[0] == "imitation" and name in ("Trajectory", "TrajectoryWithRew"):
            return _PickledTrajectory
        module = {"copy_reg": "copyreg", "__builtin__": "builtins"}.get(
            module, module
        )  # protocol < 3
        if module == "numpy.core" or module.startswith("numpy.core."):
            module = "numpy._core" + module[len("numpy.core") :]  # pickles of NumPy < 2
        if (module, name) in _PICKLE_ALLOWED or module == "numpy.dtypes":
            return getattr(importlib.import_module(module), name)
        raise DatasetError(
            f"the pickle refers to '{module}.{name}', which this reader does not build (only "
            "imitation trajectories and NumPy arrays); save it with imitation's "
            "serialize.save and read the datasets folder instead"
        )


def load_imitation_pickle(
    path: str | Path, spec: TaskSpec, *, clip: bool = False
) -> Demonstrations:
    """Read a pickled list of imitation trajectories (imitation < 1.0), safely."""
    path = Path(path)
    _check_file(path)
    try:
        loaded = _TrajectoryUnpickler(io.BytesIO(path.read_bytes())).load()
    except DatasetError as err:
        raise DatasetError(f"{path}: {err}") from None
    except Exception as err:  # noqa: BLE001 (a damaged pickle fails in many ways)
        raise DatasetError(
            f"{path} is corrupt, truncated or not a pickle of trajectories ({type(err).__name__})"
        ) from None
    if not isinstance(loaded, (list, tuple)):
        raise DatasetError(
            f"{path} holds a pickled {type(loaded).__name__}, not a list of trajectories"
        )
    return from_imitation(loaded, spec, source=str(path), clip=clip)


def _import_datasets():
    try:
        return importlib.import_module("datasets")
    except ImportError:
        raise DatasetError(
            "imitation's datasets folders need HuggingFace datasets: pip install datasets"
        ) from None


def load_imitation_dataset(
    path: str | Path, spec: TaskSpec, *, clip: bool = False
) -> Demonstrations:
    """Read a datasets folder written by ``imitation.data.serialize.save``."""
    path = Path(path)
    hf = _import_datasets()
    _check_file(path)
    try:
        ds = hf.load_from_disk(str(path))
    except Exception as err:  # noqa: BLE001 (arrow, json and file errors alike)
        raise DatasetError(
            f"{path} is not a readable HuggingFace datasets folder ({_first_line(err)})"
        ) from None
    if not isinstance(ds, hf.Dataset):
        raise DatasetError(
            f"{path} holds several splits ({', '.join(ds)}); pass the folder of one of them"
        )
    missing = [c for c in ("obs", "acts") if c not in ds.column_names]
    if missing:
        raise DatasetError(
            f"{path} lacks the column(s) {', '.join(missing)}; is it imitation trajectories? "
            f"it has {', '.join(ds.column_names)}"
        )
    columns = [c for c in ("obs", "acts", "terminal", "rews") if c in ds.column_names]
    rows = ds.select_columns(columns).with_format("numpy")
    try:
        items = [rows[i] for i in range(len(rows))]
    except Exception as err:  # noqa: BLE001 (arrow errors of damaged shards)
        raise DatasetError(f"{path} has unreadable rows ({_first_line(err)})") from None
    meta = _carried_metadata(ds.info.description or None, spec, str(path))
    return from_imitation(items, spec, source=str(path), clip=clip, metadata=meta)


def save_imitation_dataset(path: str | Path, d: Demonstrations) -> None:
    """Write ``to_imitation(d)`` as imitation's datasets folder (what ``serialize.save``
    writes): columns obs, acts, infos (``"{}"``, jsonpickle's empty dict), terminal and,
    when the returns are known, rews. Our metadata goes in the dataset's description."""
    path = Path(path)
    hf = _import_datasets()
    if path.exists():
        raise DatasetError(f"{path} already exists; remove it or choose another folder")
    trajs = to_imitation(d)
    columns: dict[str, list[Any]] = {
        "obs": [t.obs for t in trajs],
        "acts": [t.acts for t in trajs],
        "infos": [["{}"] * len(t) for t in trajs],
        "terminal": [t.terminal for t in trajs],
    }
    if all(t.rews is not None for t in trajs):
        columns["rews"] = [t.rews for t in trajs]
    info = hf.DatasetInfo(description=json.dumps(d.metadata))
    dataset = hf.Dataset.from_dict(columns, info=info)
    bars = hf.is_progress_bar_enabled()
    hf.disable_progress_bars()  # the command line prints one summary line
    try:
        _replace_atomically(path, lambda tmp: dataset.save_to_disk(str(tmp)))
    finally:
        if bars:
            hf.enable_progress_bars()


# ----------------------------------------------------------------------------- HDF5


def _import_h5py():
    try:
        return importlib.import_module("h5py")
    except ImportError:
        raise DatasetError("HDF5 files (D4RL, Minari) need h5py: pip install h5py") from None


def _minari_file(path: Path) -> Path:
    """``path`` itself, or the ``main_data.hdf5`` inside a Minari dataset folder."""
    if path.is_dir():
        for candidate in (path / "data" / "main_data.hdf5", path / "main_data.hdf5"):
            if candidate.is_file():
                return candidate
        raise DatasetError(f"{path} is a folder without data/main_data.hdf5")
    return path


def _open_h5(path: Path):
    h5py = _import_h5py()
    _check_file(path)
    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise DatasetError(
            f"{path} is corrupt, truncated or not an HDF5 file ({_first_line(err)})"
        ) from None


def _h5_array(group: Any, name: str, where: str, required: bool = True) -> np.ndarray | None:
    if name not in group:
        if required:
            raise DatasetError(f"{where} lacks '{name}'; it has {', '.join(group.keys())}")
        return None
    item = group[name]
    if not hasattr(item, "shape"):
        raise DatasetError(
            f"{where}: '{name}' is a group (dict or tuple spaces), not an array; only flat "
            "vectors are supported"
        )
    try:
        return item[()]
    except (OSError, ValueError, TypeError) as err:
        raise DatasetError(f"{where}: '{name}' is unreadable ({_first_line(err)})") from None


def _h5_metadata(f: Any) -> Any:
    value = f.attrs.get(_META_KEY)
    return value.decode() if isinstance(value, bytes) else value


def load_d4rl(
    path: str | Path, spec: TaskSpec, *, drop_incomplete: bool = False, clip: bool = False
) -> Demonstrations:
    """Read a D4RL-style HDF5 file (see ``d4rl`` in the module docstring)."""
    path = Path(path)
    where = str(path)
    with _open_h5(path) as f:
        obs = check_obs(_h5_array(f, "observations", where), spec, where)
        actions = check_actions(_h5_array(f, "actions", where), spec, where)
        m = len(obs)
        if m == 0:
            raise DatasetError(f"{where} holds no steps")
        if len(actions) != m:
            raise DatasetError(f"{where}: {m} observations but {len(actions)} actions")
        raw_rewards = _h5_array(f, "rewards", where, required=False)
        rewards = None if raw_rewards is None else _check_rewards(raw_rewards, m, where)
        terminals = _h5_array(f, "terminals", where, required=False)
        timeouts = _h5_array(f, "timeouts", where, required=False)
        if terminals is None and timeouts is None:
            raise DatasetError(
                f"{where} has neither 'terminals' nor 'timeouts', so episodes cannot be told apart"
            )
        terminals = (
            np.zeros(m, bool) if terminals is None else _flags(terminals, m, "terminals", where)
        )
        timeouts = np.zeros(m, bool) if timeouts is None else _flags(timeouts, m, "timeouts", where)
        meta = _carried_metadata(_h5_metadata(f), spec, where)
    episodes, note = _split_flat(
        obs, actions, rewards, terminals | timeouts, terminals, spec, where, drop_incomplete
    )
    meta.update(note)
    return from_episodes(episodes, spec, "d4rl", where, clip=clip, metadata=meta)


def save_d4rl(path: str | Path, d: Demonstrations) -> None:
    """Write D4RL's flat layout: observations, actions, rewards (return on the last step),
    terminals and timeouts (one of the two set on each trajectory's last step)."""
    h5py = _import_h5py()
    episodes = to_episodes(d)
    rewards = _all_rewards(episodes, "d4rl", required=True)
    last = [np.arange(len(ep.actions)) == len(ep.actions) - 1 for ep in episodes]

    def write(tmp: Path) -> None:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("observations", data=np.concatenate([ep.obs for ep in episodes]))
            f.create_dataset("actions", data=np.concatenate([ep.actions for ep in episodes]))
            f.create_dataset("rewards", data=np.concatenate(rewards).astype(np.float32))
            f.create_dataset(
                "terminals",
                data=np.concatenate([e & ep.terminated for e, ep in zip(last, episodes)]),
            )
            f.create_dataset(
                "timeouts",
                data=np.concatenate([e & (not ep.terminated) for e, ep in zip(last, episodes)]),
            )
            f.attrs[_META_KEY] = json.dumps(d.metadata)

    _replace_atomically(Path(path), write)


_EPISODE_GROUP = re.compile(r"episode_(\d+)$")


def load_minari(path: str | Path, spec: TaskSpec, *, clip: bool = False) -> Demonstrations:
    """Read Minari's HDF5 layout (see ``minari`` in the module docstring)."""
    path = _minari_file(Path(path))
    with _open_h5(path) as f:
        names = sorted((int(m.group(1)), key) for key in f if (m := _EPISODE_GROUP.match(key)))
        if not names:
            raise DatasetError(
                f"{path} has no episode_<i> groups; is it a Minari file? it has "
                f"{', '.join(f.keys()) or 'nothing'}"
            )
        episodes = []
        for _, key in names:
            where = f"{path}: {key}"
            group = f[key]
            obs = check_obs(_h5_array(group, "observations", where), spec, where)
            actions = check_actions(_h5_array(group, "actions", where), spec, where)
            if len(obs) != len(actions) + 1:
                raise DatasetError(
                    f"{where}: {len(obs)} observations for {len(actions)} actions; Minari "
                    "episodes hold one more observation than actions (the final one)"
                )
            rewards = _h5_array(group, "rewards", where, required=False)
            terminations = _h5_array(group, "terminations", where, required=False)
            terminated = terminations is not None and len(terminations) > 0
            terminated = terminated and bool(np.asarray(terminations).reshape(-1)[-1])
            episodes.append(Episode(obs[:-1], actions, rewards, terminated))
        meta = _carried_metadata(_h5_metadata(f), spec, str(path))
    return from_episodes(episodes, spec, "minari", str(path), clip=clip, metadata=meta)


def save_minari(path: str | Path, d: Demonstrations) -> None:
    """Write Minari's HDF5 layout: ``episode_<i>`` groups (attributes ``id``,
    ``total_steps``) with observations ``[T+1, obs_dim]`` (the last one repeated),
    actions, rewards (return on the last step), terminations and truncations; the file
    has ``total_episodes``, ``total_steps`` and our metadata as attributes."""
    h5py = _import_h5py()
    episodes = to_episodes(d)
    rewards = _all_rewards(episodes, "minari", required=True)

    def write(tmp: Path) -> None:
        with h5py.File(tmp, "w") as f:
            f.attrs["total_episodes"] = len(episodes)
            f.attrs["total_steps"] = int(sum(len(ep.actions) for ep in episodes))
            f.attrs[_META_KEY] = json.dumps(d.metadata)
            for i, (ep, r) in enumerate(zip(episodes, rewards)):
                t = len(ep.actions)
                last = np.arange(t) == t - 1
                g = f.create_group(f"episode_{i}")
                g.attrs["id"], g.attrs["total_steps"] = i, t
                g.create_dataset("observations", data=np.concatenate([ep.obs, ep.obs[-1:]]))
                g.create_dataset("actions", data=ep.actions)
                g.create_dataset("rewards", data=np.asarray(r, np.float32))
                g.create_dataset("terminations", data=last & ep.terminated)
                g.create_dataset("truncations", data=last & (not ep.terminated))

    _replace_atomically(Path(path), write)


# ----------------------------------------------------------------------------- dispatch


def _check_format(fmt: str, writable: bool = False) -> None:
    known = WRITABLE_FORMATS if writable else FORMATS
    if fmt == "imitation-pickle" and writable:
        raise DatasetError(
            "imitation-pickle is read only (we write no pickles); write 'imitation', the "
            "datasets folder that imitation >= 1.0 reads"
        )
    if fmt not in known:
        raise DatasetError(f"unknown format '{fmt}'; known formats: {', '.join(known)}")


def _npz_format(path: Path) -> str:
    _, files = _read_npz(path, ())
    if {"lengths", "metadata"} <= set(files):
        return "gmmil"
    if "dones" in files:
        return "flat-npz"
    raise DatasetError(
        f"{path} is neither a gmmil_jax dataset (lengths, metadata) nor a flat file (obs, "
        f"acts, dones); it has {', '.join(files) or 'nothing'}"
    )


def _hdf5_format(path: Path) -> str:
    with _open_h5(path) as f:
        keys = list(f.keys())
    if any(_EPISODE_GROUP.match(k) for k in keys):
        return "minari"
    if "observations" in keys:
        return "d4rl"
    raise DatasetError(
        f"{path} is neither Minari (episode_<i> groups) nor D4RL (observations, actions, ...); "
        f"it has {', '.join(keys) or 'nothing'}"
    )


def guess_format(path: str | Path) -> str:
    """The format of an existing file or folder, from its name and then its contents."""
    path = Path(path)
    _check_file(path)
    if path.is_dir():
        if (path / "dataset_info.json").is_file() or (path / "state.json").is_file():
            return "imitation"
        if (path / "data" / "main_data.hdf5").is_file() or (path / "main_data.hdf5").is_file():
            return "minari"
        raise DatasetError(
            f"{path} is a folder but neither a datasets folder (dataset_info.json) nor a "
            "Minari dataset (data/main_data.hdf5)"
        )
    suffix = path.suffix.lower()
    with open(path, "rb") as f:
        magic = f.read(8)
    if suffix == ".npz" or (
        suffix not in (".h5", ".hdf5", ".pkl", ".pickle") and magic[:4] == _ZIP_MAGIC
    ):
        return _npz_format(path)
    if suffix in (".h5", ".hdf5") or magic == _HDF5_MAGIC:
        return _hdf5_format(path)
    if suffix in (".pkl", ".pickle") or magic[:1] == b"\x80":
        return "imitation-pickle"
    raise DatasetError(
        f"cannot tell the format of {path}; pass --from, one of {', '.join(FORMATS)}"
    )


def guess_output_format(path: str | Path) -> str:
    """The format to write at ``path``: ``.npz`` ours, ``.h5``/``.hdf5`` Minari, a name
    without suffix (a folder) imitation's datasets folder."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return "gmmil"
    if suffix in (".h5", ".hdf5"):
        return "minari"
    if suffix == "" or path.is_dir():
        return "imitation"
    if suffix in (".pkl", ".pickle"):
        _check_format("imitation-pickle", writable=True)
    raise DatasetError(
        f"cannot tell which format to write to {path}; pass --to, one of "
        f"{', '.join(WRITABLE_FORMATS)}"
    )


def load(
    path: str | Path,
    task: str | TaskSpec,
    fmt: str | None = None,
    *,
    drop_incomplete: bool = False,
    clip: bool = False,
) -> Demonstrations:
    """Read demonstrations of ``task`` from ``path`` in ``fmt`` (guessed when None).

    ``drop_incomplete`` (flat formats) and ``clip`` as in the module docstring.
    """
    spec = task if isinstance(task, TaskSpec) else envs.spec(task)
    path = Path(path)
    if fmt is None:
        fmt = guess_format(path)
    _check_format(fmt)
    if fmt == "gmmil":
        _check_file(path)
        return data.load(path, spec)
    if fmt == "flat-npz":
        return load_flat_npz(path, spec, drop_incomplete=drop_incomplete, clip=clip)
    if fmt == "imitation":
        return load_imitation_dataset(path, spec, clip=clip)
    if fmt == "imitation-pickle":
        return load_imitation_pickle(path, spec, clip=clip)
    if fmt == "d4rl":
        return load_d4rl(path, spec, drop_incomplete=drop_incomplete, clip=clip)
    return load_minari(path, spec, clip=clip)


def save(path: str | Path, d: Demonstrations, fmt: str | None = None) -> None:
    """Write ``d`` to ``path`` in ``fmt`` (from the name when None: ``guess_output_format``)."""
    if fmt is None:
        fmt = guess_output_format(path)
    _check_format(fmt, writable=True)
    writers = {
        "gmmil": data.save,
        "flat-npz": save_flat_npz,
        "imitation": save_imitation_dataset,
        "d4rl": save_d4rl,
        "minari": save_minari,
    }
    writers[fmt](Path(path), d)


def summary(d: Demonstrations) -> str:
    """``25 trajectories, 5000 state-action pairs, mean return 200.00``."""
    pairs = int(d.lengths.sum())
    known = bool(np.all(np.isfinite(d.returns)))
    ret = (
        f"mean return {float(d.returns.mean()):.2f}"
        if known
        else "mean return unknown (no rewards)"
    )
    return f"{d.num_trajectories} trajectories, {pairs} state-action pairs, {ret}"


# ----------------------------------------------------------------------------- command line


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m gmmil_jax.formats",
        description="Convert demonstrations between formats (see the gmmil_jax.formats docs).",
    )
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("convert", help="read IN, check it against TASK, write OUT")
    p.add_argument("input", metavar="IN", help="file or folder to read")
    p.add_argument("output", metavar="OUT", help="file or folder to write")
    p.add_argument("--task", required=True, help="task the demonstrations belong to")
    p.add_argument("--from", dest="fmt_in", metavar="FORMAT", help=f"one of {', '.join(FORMATS)}")
    p.add_argument(
        "--to", dest="fmt_out", metavar="FORMAT", help=f"one of {', '.join(WRITABLE_FORMATS)}"
    )
    p.add_argument(
        "--drop-incomplete",
        action="store_true",
        help="drop trailing flat steps with no final done (default: keep them, truncated)",
    )
    p.add_argument(
        "--clip", action="store_true", help="cut trajectories longer than the task's time limit"
    )
    args = parser.parse_args(argv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            spec = envs.spec(args.task)
            fmt_in = args.fmt_in or guess_format(args.input)
            fmt_out = args.fmt_out or guess_output_format(args.output)
            _check_format(fmt_in)
            _check_format(fmt_out, writable=True)
            if Path(args.input).resolve() == Path(args.output).resolve():
                raise DatasetError("IN and OUT are the same path; write to another one")
            d = load(args.input, spec, fmt_in, drop_incomplete=args.drop_incomplete, clip=args.clip)
            save(args.output, d, fmt_out)
        except (DatasetError, ValueError, OSError) as err:
            _print_warnings(caught)
            print(f"error: {err}", file=sys.stderr)
            return 2
    _print_warnings(caught)
    print(f"{args.output} ({fmt_out}) from {args.input} ({fmt_in}): {summary(d)}")
    return 0


def _print_warnings(caught: list[warnings.WarningMessage]) -> None:
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())

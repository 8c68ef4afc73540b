"""The demonstration file the peer reads: ``peer_imitation.py export`` writes it in the
project's venv (``export_demos``), ``train`` reads it in the peer's, which has no jax
(``read_demos``). One ``.npz`` of concatenated valid steps with their lengths, terminal
flags, returns and metadata (``PeerDemos``), validated on both sides.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


SCHEMA = "gmmil-peer-demos"


SCHEMA_VERSION = 1


DEFAULT_DEMOS_DIR = Path(tempfile.gettempdir()) / "gmmil-peer"


GYM_IDS = {
    "cartpole": "CartPole-v1",
    "reacher": "Reacher-v4",
    "halfcheetah": "HalfCheetah-v4",
    "hopper": "Hopper-v4",
    "walker2d": "Walker2d-v4",
    "ant": "Ant-v4",
    "humanoid": "Humanoid-v4",
}
"""Our task names → gymnasium ids. CartPole-v1 keeps our cartpole's dynamics and
observations but a 500-step limit (ours: 200, gym v0): ``--max-episode-steps 200``
matches ours; returns above 200 only make the peer's target easier to reach."""


GYM_KWARGS = {"ant": {"use_contact_forces": True}}
"""``gym.make`` arguments that give our observation (ant: 111 dimensions with the
clipped contact forces, as our task observes them; gymnasium's default has 27)."""


_ARRAYS = ("obs", "acts", "lengths", "terminal", "returns", "meta")


class PeerDemoError(ValueError):
    """The exported demonstrations are missing, malformed, or for another task."""


@dataclasses.dataclass(frozen=True)
class PeerDemos:
    """Demonstrations as the peer reads them: concatenated valid steps.

    ``obs [M, obs_dim]`` float32 (the observation before each action), ``acts [M]`` int64
    (discrete) or ``[M, act_dim]`` float32, ``lengths [N]`` (steps of each trajectory,
    summing to M), ``terminal [N]`` (True: ended in a terminal state; False: cut by the
    time limit), ``returns [N]`` (true return of each), ``meta`` (task, gymnasium id,
    expert and random returns, the source dataset's metadata).
    """

    obs: np.ndarray
    acts: np.ndarray
    lengths: np.ndarray
    terminal: np.ndarray
    returns: np.ndarray
    meta: dict[str, Any]

    @property
    def num_trajectories(self) -> int:
        return int(self.lengths.shape[0])

    @property
    def starts(self) -> np.ndarray:
        """``[N]`` index of each trajectory's first step in ``obs``/``acts``."""
        return np.concatenate([[0], np.cumsum(self.lengths)[:-1]]).astype(np.int64)

    def trajectories(self) -> list[tuple[np.ndarray, np.ndarray, bool]]:
        """``(obs [L+1, obs_dim], acts [L(, act_dim)], terminal)`` per trajectory, as
        imitation's ``Trajectory`` holds them. We store no observation after the last
        action: the last one is repeated in its place (``gmmil_jax.formats``' convention;
        GAIL's ``BasicRewardNet`` reads (s, a), not the next state)."""
        out = []
        for s, n, term in zip(self.starts, self.lengths, self.terminal):
            obs = self.obs[s : s + n]
            out.append((np.concatenate([obs, obs[-1:]]), self.acts[s : s + n], bool(term)))
        return out

    def normalized(self, mean_return: float) -> float:
        """(return − random) / (expert − random), from the exported record."""
        lo, hi = self.meta["random_return"], self.meta["expert_return"]
        return (mean_return - lo) / (hi - lo)


def write_demos(
    path: str | Path,
    demos: Any,
    *,
    expert_return: float,
    random_return: float,
    action_low: float | None = None,
    action_high: float | None = None,
    extra: dict[str, Any] | None = None,
) -> PeerDemos:
    """Write ``demos`` (a ``gmmil_jax.data.Demonstrations``) as the peer's ``.npz``.

    Continuous actions are clipped to ``[action_low, action_high]``: our Gaussian policy
    samples unbounded actions and MuJoCo clamps them to the control range, so the clipped
    action is the one that acted (and the one SB3 passes to the environment, hence the
    one imitation's generator buffer holds). How many entries were clipped is recorded.
    """
    from gmmil_jax import formats  # the project's venv only

    episodes = formats.to_episodes(demos)
    obs = np.concatenate([np.asarray(ep.obs, np.float32) for ep in episodes])
    acts = np.concatenate([np.asarray(ep.actions) for ep in episodes])
    clipped = 0
    if np.issubdtype(acts.dtype, np.integer):
        acts = acts.astype(np.int64)
    else:
        acts = acts.astype(np.float32)
        if action_low is not None and action_high is not None:
            clipped = int(np.sum((acts < action_low) | (acts > action_high)))
            acts = np.clip(acts, action_low, action_high)
    task = demos.task
    meta = dict(
        schema=SCHEMA,
        schema_version=SCHEMA_VERSION,
        task=task,
        gym_id=GYM_IDS.get(task),
        gym_kwargs=GYM_KWARGS.get(task, {}),
        num_trajectories=len(episodes),
        expert_return=float(expert_return),
        random_return=float(random_return),
        actions_clipped=clipped,
        source_metadata=demos.metadata,
        **(extra or {}),
    )
    out = PeerDemos(
        obs=obs,
        acts=acts,
        lengths=np.array([len(ep.actions) for ep in episodes], np.int64),
        terminal=np.array([bool(ep.terminated) for ep in episodes]),
        returns=np.asarray(demos.returns, np.float32),
        meta=meta,
    )
    _validate(out, str(path))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(
        tmp,
        obs=out.obs,
        acts=out.acts,
        lengths=out.lengths,
        terminal=out.terminal,
        returns=out.returns,
        meta=np.array(json.dumps(meta)),
    )
    tmp.replace(path)
    return out


def read_demos(path: str | Path, task: str | None = None) -> PeerDemos:
    """Read and check a file written by ``write_demos`` (``PeerDemoError``: one line)."""
    path = Path(path)
    if not path.is_file():
        raise PeerDemoError(
            f"no exported demonstrations at {path}; write them with the project's venv: "
            f"JAX_PLATFORMS=cpu .venv/bin/python benchmarks/peer_imitation.py export "
            f"--env {task or 'TASK'} --demos {path}"
        )
    try:
        with np.load(path, allow_pickle=False) as f:
            missing = [k for k in _ARRAYS if k not in f.files]
            if missing:
                raise PeerDemoError(
                    f"{path} lacks {', '.join(missing)}; is it a file that "
                    "`peer_imitation.py export` wrote?"
                )
            arrays = {k: f[k] for k in _ARRAYS}
    except PeerDemoError:
        raise
    except Exception as err:  # zip/npy errors, or an object array refused without pickles
        raise PeerDemoError(
            f"{path} is corrupt or not an .npz file ({type(err).__name__})"
        ) from None
    try:
        meta = json.loads(str(arrays["meta"]))
    except json.JSONDecodeError:
        raise PeerDemoError(f"{path} has unreadable metadata") from None
    if not isinstance(meta, dict) or meta.get("schema") != SCHEMA:
        raise PeerDemoError(f"{path} is not a {SCHEMA} file")
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise PeerDemoError(
            f"{path} has schema version {meta.get('schema_version')}, this script reads "
            f"{SCHEMA_VERSION}; export it again"
        )
    demos = PeerDemos(
        obs=arrays["obs"],
        acts=arrays["acts"],
        lengths=arrays["lengths"].astype(np.int64),
        terminal=arrays["terminal"].astype(bool),
        returns=arrays["returns"],
        meta=meta,
    )
    _validate(demos, str(path))
    if task is not None and meta.get("task") != task:
        raise PeerDemoError(f"{path} holds demonstrations of '{meta.get('task')}', not '{task}'")
    return demos


def _validate(d: PeerDemos, where: str) -> None:
    n = d.lengths.shape[0] if d.lengths.ndim == 1 else -1
    if n <= 0:
        raise PeerDemoError(
            f"{where}: lengths must be a non-empty [N] array, got {d.lengths.shape}"
        )
    if d.obs.ndim != 2 or d.obs.dtype != np.float32:
        raise PeerDemoError(
            f"{where}: obs must be float32 [M, obs_dim], got {d.obs.dtype} {d.obs.shape}"
        )
    m = d.obs.shape[0]
    if np.any(d.lengths < 1) or int(d.lengths.sum()) != m:
        raise PeerDemoError(
            f"{where}: trajectory lengths (sum {int(d.lengths.sum())}) must be ≥ 1 and add "
            f"up to the {m} steps"
        )
    if d.acts.shape[0] != m or d.acts.ndim not in (1, 2):
        raise PeerDemoError(f"{where}: acts {d.acts.shape} do not match obs {d.obs.shape}")
    if d.terminal.shape != (n,) or d.returns.shape != (n,):
        raise PeerDemoError(
            f"{where}: terminal {d.terminal.shape} and returns {d.returns.shape} must be [{n}]"
        )
    if not (np.all(np.isfinite(d.obs)) and np.all(np.isfinite(d.acts))):
        raise PeerDemoError(f"{where}: NaN or Inf in the observations or actions")
    for key in ("task", "expert_return", "random_return"):
        if key not in d.meta:
            raise PeerDemoError(f"{where}: metadata lacks '{key}'")
    if not d.meta["expert_return"] > d.meta["random_return"]:
        raise PeerDemoError(f"{where}: the expert's return does not exceed the random policy's")


def export_demos(
    task: str, num_trajs: int, path: str | Path, root: Path | None = None
) -> PeerDemos:
    """The first ``num_trajs`` shipped demonstrations of ``task`` into ``path`` (project venv).

    ``root`` is another experts folder (tests). Fails with one line when the task has no
    shipped expert."""
    from gmmil_jax import envs, experts  # the project's venv only

    if task not in GYM_IDS:
        raise PeerDemoError(f"no gymnasium task for '{task}'; the peer runs {sorted(GYM_IDS)}")
    if not experts.has_record(task, root):
        raise PeerDemoError(
            f"no shipped expert for '{task}' yet ({experts.expert_dir(task, root)}/expert.json): "
            f"the peer imitates our expert's demonstrations; train one with "
            f"`python -m gmmil_jax.experts train --env {task}`"
        )
    try:
        demos = experts.load_demos(task, num_trajs, root=root)
        info = json.loads((experts.expert_dir(task, root) / "expert.json").read_text())
    except (experts.ExpertError, ValueError, FileNotFoundError) as err:
        raise PeerDemoError(f"{task}: {str(err).splitlines()[0]}") from None
    spec = envs.spec(task)
    bounds = {} if spec.discrete else dict(action_low=spec.action_low, action_high=spec.action_high)
    return write_demos(
        path,
        demos,
        expert_return=info["eval_return"]["mean"],
        random_return=info["random_return"]["mean"],
        extra=dict(our_time_limit=spec.max_episode_steps, task_version=spec.version),
        **bounds,
    )

"""Video of a trained policy: ``python -m gmmil_jax.render RUN [--out video.mp4|frames_dir]``.

The run's newest checkpoint gives the policy (parameters and observation statistics of
run ``--run-index``, default 0: the first seed); it is rolled out on the run's MuJoCo task
with the MJX environment it was trained on (``rollout_qpos``: one compiled scan, the
positions ``qpos`` of every step), and each step is drawn by MuJoCo's own renderer
(``frames_from_qpos``: ``mj_forward`` at that ``qpos``, then ``mujoco.Renderer``).
``render_frames`` is the two together. Frames are written as an MP4 when imageio and
imageio-ffmpeg are installed, else as numbered PNGs in a folder. The drawing and writing
are ``gmmil_jax.frames``; the headless OpenGL platform, chosen before MuJoCo is imported,
``gmmil_jax.opengl`` (importing this module chooses it).

Errors the user can fix (not a run folder, a classic-control task, no checkpoint, no
OpenGL) print one line ``error: …`` and exit 2.
"""

from __future__ import annotations

import sys

# First: a headless OpenGL for MuJoCo (see gmmil_jax.opengl), before anything imports it.
from gmmil_jax.opengl import gl_problem

if __name__ == "__main__" and (_problem := gl_problem()):
    # The command's one-line error; MuJoCo (imported next) would die with a traceback.
    print(f"error: cannot render: {_problem}", file=sys.stderr)
    sys.exit(2)

import argparse  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, Sequence  # noqa: E402

import flax.serialization  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from gmmil_jax import checkpoints, envs  # noqa: E402
from gmmil_jax.config import TrainConfig  # noqa: E402
from gmmil_jax.envs.classic import CLASSIC_TASKS  # noqa: E402
from gmmil_jax.envs.mujoco import MUJOCO_TASKS  # noqa: E402
from gmmil_jax.frames import (  # noqa: E402
    CAMERAS,
    RenderError,
    frames_from_qpos,
    gl_platform,
    make_camera,
    mp4_writer_available,
    open_renderer,
    write_frames,
)
from gmmil_jax.networks import ObsStats, PolicyNetwork, make_policy  # noqa: E402
from gmmil_jax.rollout import ActFn, policy_act_fn  # noqa: E402
from gmmil_jax.runs import RunFolderError, load_run_config  # noqa: E402

__all__ = [
    "CAMERAS",
    "RenderError",
    "build_parser",
    "frames_from_qpos",
    "gl_platform",
    "main",
    "make_camera",
    "mj_model_of",
    "mp4_writer_available",
    "open_renderer",
    "render_frames",
    "restore_policy",
    "rollout_qpos",
    "write_frames",
]


# ----------------------------------------------------------------------------- the policy


def mj_model_of(task: envs.Env) -> mujoco.MjModel | None:
    """The ``MjModel`` of a MuJoCo task (ours or ``brax:<name>``), None for a classic one."""
    model = getattr(task, "mj_model", None)
    if model is None and hasattr(task, "env"):
        model = getattr(getattr(task.env, "sys", None), "mj_model", None)
    return model


def restore_policy(
    run_dir: Path, config: TrainConfig, run_index: int = 0
) -> tuple[int, PolicyNetwork, Any, ObsStats]:
    """``(step, policy, params, obs_stats)`` of run ``run_index`` from the newest checkpoint.

    Only ``policy_params`` and ``obs_stats`` of the stored ``TrainState`` (leading seed
    axis ``[S, …]``) are read: the environment and cost states, large for MuJoCo
    batches, stay on disk.
    """
    if not 0 <= run_index < config.num_seeds:
        raise RenderError(
            f"--run-index must be in [0, {config.num_seeds}) (the run has "
            f"{config.num_seeds} seed(s)), got {run_index}"
        )
    spec = envs.spec(config.env)
    policy = make_policy(spec.obs_dim, spec.action_dim, spec.discrete, config.policy_hidden)
    params = policy.init(jax.random.PRNGKey(0))
    stats = ObsStats.identity(spec.obs_dim)
    seeds = config.num_seeds
    target = jax.tree.map(
        lambda x: np.zeros((seeds,) + np.shape(x), np.asarray(x).dtype),
        {
            "policy_params": flax.serialization.to_state_dict(params),
            "obs_stats": flax.serialization.to_state_dict(stats),
        },
    )
    step, restored = checkpoints.restore(Path(run_dir) / "checkpoints", target, partial=True)
    one = jax.tree.map(lambda x: jnp.asarray(x[run_index]), restored)
    params = flax.serialization.from_state_dict(params, one["policy_params"])
    stats = flax.serialization.from_state_dict(stats, one["obs_stats"])
    return step, policy, params, stats


# ----------------------------------------------------------------------------- rollout → frames


def rollout_qpos(
    task: envs.Env, act_fn: ActFn, keys: jax.Array, num_steps: int
) -> dict[str, jax.Array]:
    """Roll ``E`` episodes of ``act_fn`` on the raw MJX ``task``, one per key of ``keys [E, 2]``.

    Each episode starts from ``task.reset(key)`` and runs ``num_steps`` steps (no auto-reset).
    Returns ``qpos [E, num_steps + 1, nq]`` (index 0: the reset state), ``lengths [E]``
    (int32: steps up to and including the first terminal one, else ``num_steps``) and
    ``returns [E]`` (true reward summed over those steps). Positions after the end of an
    episode are meaningless and are not drawn.
    """

    def episode(key):
        k_reset, k_act = jax.random.split(key)
        state = task.reset(k_reset)

        def step(carry, key):
            state, live, ret, length = carry
            action = act_fn(key, state.obs[None])[0]
            nxt = task.step(state, action)
            ret = ret + jnp.where(live, nxt.reward, 0.0)
            length = length + live.astype(jnp.int32)
            live = live & (nxt.done == 0)
            return (nxt, live, ret, length), nxt.pipeline_state.qpos

        init = (state, jnp.bool_(True), jnp.float32(0.0), jnp.int32(0))
        (_, _, ret, length), qpos = jax.lax.scan(step, init, jax.random.split(k_act, num_steps))
        qpos = jnp.concatenate([state.pipeline_state.qpos[None], qpos], axis=0)
        return dict(qpos=qpos, lengths=length, returns=ret)

    return jax.vmap(episode)(keys)


def render_frames(
    task: envs.Env,
    act_fn: ActFn,
    key: jax.Array,
    episodes: int,
    width: int,
    height: int,
    max_steps: int | None = None,
) -> np.ndarray:
    """Frames ``uint8 [T, height, width, 3]`` of ``episodes`` episodes of ``act_fn`` on ``task``.

    ``task`` is a raw MJX task (``envs.make_raw``); each episode lasts until its first
    termination or ``max_steps`` (default: the task's time limit) and contributes
    ``length + 1`` frames (its reset state first), episodes one after the other.
    """
    model = mj_model_of(task)
    if model is None:
        raise RenderError(f"'{task.spec.name}' has no MuJoCo model to render")
    if episodes <= 0:
        raise RenderError(f"--episodes must be positive, got {episodes}")
    num_steps = int(max_steps or task.spec.max_episode_steps)
    out = jax.jit(lambda k: rollout_qpos(task, act_fn, k, num_steps))(
        jax.random.split(key, episodes)
    )
    out = jax.tree.map(np.asarray, out)
    qpos = np.concatenate([q[: n + 1] for q, n in zip(out["qpos"], out["lengths"])], axis=0)
    return frames_from_qpos(model, qpos, width, height, make_camera(model, task.spec.name))


# ----------------------------------------------------------------------------- command line


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m gmmil_jax.render",
        description=(
            "Render a trained policy of a MuJoCo run (its newest checkpoint) with MuJoCo's "
            "renderer: an MP4 (with imageio-ffmpeg) or a folder of PNG frames."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("run", metavar="RUN", help="run folder (runs/<name>)")
    parser.add_argument(
        "--out",
        default=None,
        help="video.mp4 or a folder for PNG frames (default: RUN/render.mp4, or "
        "RUN/render_frames/ without imageio-ffmpeg)",
    )
    parser.add_argument("--episodes", type=int, default=1, help="episodes, one after the other")
    parser.add_argument("--seed", type=int, default=0, help="PRNG seed of resets and actions")
    parser.add_argument("--run-index", type=int, default=0, help="which of the run's seeds")
    parser.add_argument("--width", type=int, default=480, help="frame width in pixels")
    parser.add_argument("--height", type=int, default=360, help="frame height in pixels")
    parser.add_argument(
        "--max-steps", type=int, default=None, help="steps per episode (default: the time limit)"
    )
    parser.add_argument(
        "--deterministic",
        action="store_true",
        help="act with the policy's mode (default: sample, or the run's eval_deterministic)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    run = Path(args.run)
    try:
        config = load_run_config(run)
        if config.env in CLASSIC_TASKS:
            raise RenderError(
                f"'{config.env}' is a classic-control task without a MuJoCo model; "
                "rendering covers the MuJoCo tasks (" + ", ".join(sorted(MUJOCO_TASKS)) + ")"
            )
        if args.max_steps is not None and args.max_steps <= 0:
            raise RenderError(f"--max-steps must be positive, got {args.max_steps}")
        if args.episodes <= 0:
            raise RenderError(f"--episodes must be positive, got {args.episodes}")
        out = Path(args.out) if args.out else None
        if out is not None and out.suffix.lower() == ".mp4" and not out.parent.is_dir():
            raise RenderError(f"cannot write {out}: folder {out.parent} does not exist")
        # the run's own physics profile; either backend renders (only qpos is read)
        task = envs.make_raw(config.env, physics=config.physics, backend=config.backend)
        if mj_model_of(task) is None:
            raise RenderError(f"'{config.env}' has no MuJoCo model to render")
        step, policy, params, stats = restore_policy(run, config, args.run_index)
        # OpenGL before the rollout: a missing renderer should not wait for a compile.
        open_renderer(mj_model_of(task), args.width, args.height).close()
        deterministic = args.deterministic or config.eval_deterministic
        act = policy_act_fn(policy, params, stats, deterministic)
        frames = render_frames(
            task,
            act,
            jax.random.PRNGKey(args.seed),
            args.episodes,
            args.width,
            args.height,
            args.max_steps,
        )
        out = out or run / ("render.mp4" if mp4_writer_available() else "render_frames")
        # real time: one frame per environment step (brax tasks keep dt on their env)
        dt = getattr(task, "dt", None) or getattr(getattr(task, "env", None), "dt", 0.02)
        written = write_frames(frames, out, fps=1.0 / float(dt))
    except (
        ValueError,
        RunFolderError,
        RenderError,
        checkpoints.CheckpointError,
    ) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if out.suffix.lower() == ".mp4" and written != out:
        print(
            f"note: imageio-ffmpeg is not installed, so PNG frames were written instead of "
            f"{out} (pip install imageio-ffmpeg for MP4)",
            file=sys.stderr,
        )
    kind = "video" if written.suffix == ".mp4" else "frames"
    print(
        f"wrote {written} ({kind}: {frames.shape[0]} frames {args.width}×{args.height}, "
        f"{config.env}, {'mode' if deterministic else 'sampled'} actions of run "
        f"{args.run_index} at iteration {step})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

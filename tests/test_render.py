"""Rendering a run's policy: the checkpoint read, the errors, and real frames where OpenGL works.

A MuJoCo training run is far too slow to make on a CPU here, so the hopper "run" is a
run folder with the trainer's layout (``config.json`` and a checkpoint of a
``TrainState``) holding freshly initialised policy parameters; everything else about it
is what ``gmmil_jax.trainer.train`` writes.
"""

# First: when MuJoCo is not imported yet, gmmil_jax.render picks a headless OpenGL for it.
import gmmil_jax.render  # noqa: F401, I001

import ctypes.util
import json
import os
import subprocess
import sys
import tempfile
import warnings

import jax
import matplotlib.image
import numpy as np
import pytest

from gmmil_jax import checkpoints, envs
from gmmil_jax.config import preset, to_dict
from gmmil_jax.networks import ObsStats, make_policy
from gmmil_jax.render import (
    RenderError,
    frames_from_qpos,
    main,
    make_camera,
    mp4_writer_available,
    open_renderer,
    restore_policy,
    write_frames,
)
from gmmil_jax.trainer import TrainState

HIDDEN = (8,)


def fake_run(folder, task="hopper", num_seeds=2, step=7, checkpoint=True):
    """A run folder in the trainer's layout; returns (config, stacked policy params [S, …])."""
    config = preset(task, algo="gmmil", policy_hidden=HIDDEN, num_seeds=num_seeds)
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"config": to_dict(config)}))
    spec = envs.spec(task)
    policy = make_policy(spec.obs_dim, spec.action_dim, spec.discrete, HIDDEN)
    params = jax.vmap(policy.init)(jax.random.split(jax.random.PRNGKey(3), num_seeds))
    if checkpoint:
        s = num_seeds
        state = TrainState(
            policy_params=params,
            value=np.zeros(s, np.float32),  # stand-ins: restore_policy must not read these
            cost_state={"witness": np.zeros((s, 5), np.float32)},
            env_state=np.zeros((s, 3), np.float32),
            obs_stats=ObsStats(
                np.full((s, spec.obs_dim), 0.5, np.float32),
                np.arange(1, s + 1, dtype=np.float32)[:, None].repeat(spec.obs_dim, 1),
            ),
            obs_moments=np.zeros(s, np.float32),
            key=np.zeros((s, 2), np.uint32),
            iteration=np.full(s, step, np.int32),
        )
        checkpoints.save(folder / "checkpoints", step, state)
    return config, params


def _error(capsys):
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, lines
    return lines[0]


def test_not_a_run_folder(tmp_path, capsys):
    assert main([str(tmp_path)]) == 2
    assert "is not a run folder (no config.json)" in _error(capsys)


def test_classic_task_is_one_clear_line(tmp_path, capsys):
    fake_run(tmp_path / "cp", task="cartpole", checkpoint=False)
    assert main([str(tmp_path / "cp"), "--out", str(tmp_path / "v.mp4")]) == 2
    line = _error(capsys)
    assert "'cartpole' is a classic-control task without a MuJoCo model" in line
    assert "hopper" in line  # says what can be rendered
    assert not (tmp_path / "v.mp4").exists() and not (tmp_path / "v_frames").exists()


def test_missing_checkpoint(tmp_path, capsys):
    fake_run(tmp_path / "hop", checkpoint=False)
    assert main([str(tmp_path / "hop")]) == 2
    assert "no checkpoint found" in _error(capsys)


def test_restore_policy_reads_one_seed_of_the_train_state(tmp_path):
    config, params = fake_run(tmp_path / "hop")
    step, policy, restored, stats = restore_policy(tmp_path / "hop", config, run_index=1)
    assert step == 7 and policy.obs_dim == 11
    for got, saved in zip(jax.tree.leaves(restored), jax.tree.leaves(params)):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(saved)[1])
    np.testing.assert_array_equal(np.asarray(stats.std), np.full(11, 2.0, np.float32))
    with pytest.raises(RenderError, match="--run-index must be in"):
        restore_policy(tmp_path / "hop", config, run_index=2)


def test_checkpoint_of_another_network_is_one_clear_line(tmp_path, capsys):
    fake_run(tmp_path / "hop")
    cfg = json.loads((tmp_path / "hop" / "config.json").read_text())
    cfg["config"]["policy_hidden"] = [16]
    (tmp_path / "hop" / "config.json").write_text(json.dumps(cfg))
    assert main([str(tmp_path / "hop")]) == 2
    assert "does not match" in _error(capsys)


def test_png_frames_round_trip(tmp_path):
    frames = np.random.default_rng(0).integers(0, 256, (3, 6, 8, 3), dtype=np.uint8)
    written = write_frames(frames, tmp_path / "frames", fps=25)
    files = sorted(written.glob("frame_*.png"))
    assert [f.name for f in files] == ["frame_00000.png", "frame_00001.png", "frame_00002.png"]
    back = np.stack([np.round(matplotlib.image.imread(f)[..., :3] * 255) for f in files])
    np.testing.assert_array_equal(back, frames)


def test_mp4_or_frames_folder(tmp_path):
    frames = np.zeros((4, 48, 64, 3), np.uint8)
    frames[:, :, :, 0] = np.arange(4)[:, None, None] * 60  # a red ramp over time
    written = write_frames(frames, tmp_path / "v.mp4", fps=25)
    if mp4_writer_available():
        import imageio.v3 as iio

        assert written == tmp_path / "v.mp4"
        video = iio.imread(written)
        assert video.shape == (4, 48, 64, 3)
        assert video[-1, ..., 0].mean() > video[0, ..., 0].mean() + 100
    else:
        assert written == tmp_path / "v_frames" and not (tmp_path / "v.mp4").exists()
        assert len(list(written.glob("frame_*.png"))) == 4


def test_bad_gl_setting_is_one_clear_line(tmp_path):
    """``MUJOCO_GL`` that would crash ``import mujoco``: one line before MuJoCo is imported."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", MUJOCO_GL="nonsense")

    def render_cli():
        return subprocess.run(
            [sys.executable, "-m", "gmmil_jax.render", str(tmp_path)],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )

    proc = render_cli()
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: cannot render: MUJOCO_GL=nonsense is not a MuJoCo OpenGL platform; "
        "use egl, osmesa or glfw"
    ]
    if ctypes.util.find_library("OSMesa") is None:
        env["MUJOCO_GL"] = "osmesa"
        proc = render_cli()
        assert proc.returncode == 2 and "apt install libosmesa6" in proc.stderr


def _renderer_or_skip(model):
    """Skip (saying why) where this process has no OpenGL: e.g. MuJoCo was imported by an
    earlier test module before a headless platform could be chosen."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # GLFW's complaints about the missing display
            open_renderer(model, 8, 8).close()
    except RenderError as err:
        pytest.skip(f"no OpenGL in this process: {err}")


def test_frames_from_qpos_draws_the_configurations():
    model = envs.make_raw("hopper").mj_model
    _renderer_or_skip(model)
    qpos = np.tile(model.qpos0, (2, 1))
    qpos[1, 3] = 1.0  # bend the thigh: only the robot changes, the tracking camera follows
    frames = frames_from_qpos(model, qpos, 64, 48, make_camera(model, "hopper"))
    assert frames.shape == (2, 48, 64, 3) and frames.dtype == np.uint8
    assert frames[0].std() > 10  # a scene, not a blank buffer
    assert np.abs(frames[0].astype(int) - frames[1]).max() > 50


@pytest.mark.slow
def test_render_command_on_hopper(tmp_path):
    """The whole command: restore, MJX rollout of the initial policy, frames on disk."""
    fake_run(tmp_path / "hop")
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.setdefault(
        "JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "gmmil-jax-test-cache")
    )
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    # Compiling the MJX step dominates; for 6 steps, XLA's optimisations only cost time.
    env["XLA_FLAGS"] = env.get("XLA_FLAGS", "") + (
        " --xla_cpu_opt_preset=CPU_OPT_PRESET_FAST_COMPILE"
        " --xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
    )
    out = tmp_path / "frames"
    proc = subprocess.run(
        [sys.executable, "-m", "gmmil_jax.render", str(tmp_path / "hop"), "--out", str(out)]
        + ["--max-steps", "6", "--width", "64", "--height", "48", "--seed", "1"],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    if proc.returncode == 2 and errors and "cannot render" in errors[0]:
        pytest.skip(errors[0])
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"wrote {out}" in proc.stdout and "hopper" in proc.stdout
    files = sorted(out.glob("frame_*.png"))
    assert 2 <= len(files) <= 7  # reset frame + up to 6 steps (the episode may end early)
    frames = np.stack([matplotlib.image.imread(f)[..., :3] for f in files])
    assert frames.shape[1:] == (48, 64, 3)
    assert np.abs(frames[0] - frames[-1]).max() > 0.1  # the hopper moved

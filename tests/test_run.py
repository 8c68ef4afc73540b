"""The command line, through ``subprocess``: a smoke run, help, and bad input."""

import json
import os
import shutil
import subprocess
import sys
import tempfile

import pytest

TINY = [
    "--num-envs",
    "4",
    "--rollout-length",
    "16",
    "--eval-episodes",
    "4",
    "--value.minibatches",
    "2",
    "--value.epochs",
    "1",
    "--policy-hidden",
    "16",
    "--value-hidden",
    "16",
]


def run_cli(*args, cwd=None, module="gmmil_jax.run"):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.setdefault(
        "JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "gmmil-jax-test-cache")
    )
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=600,
    )


def error_lines(proc):
    """stderr lines that are ours (MJX's import chatter aside)."""
    return [l for l in proc.stderr.splitlines() if l.startswith("error:")]


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    proc = run_cli(
        "--env",
        "cartpole",
        "--algo",
        "true-reward",
        "--iterations",
        "4",
        "--chunk-size",
        "2",
        *TINY,
        "--run-dir",
        str(root),
        "--name",
        "smoke",
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return root, proc


def test_smoke_run_writes_the_run_folder(smoke_run):
    root, proc = smoke_run
    run = root / "smoke"
    assert "TRUE task reward" in proc.stdout
    lines = [l for l in proc.stdout.splitlines() if l.startswith("[cartpole")]
    assert len(lines) == 2 and "iter 4/4" in lines[-1] and "steps/s" in lines[-1]
    assert "return" in lines[-1] and "true return" in lines[-1]
    config = json.loads((run / "config.json").read_text())
    assert config["config"]["num_envs"] == 4 and config["environment"]["jax_version"]
    rows = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4]
    assert sorted(p.name for p in (run / "checkpoints").iterdir() if p.name.isdigit())[-1] == "4"
    assert json.loads((run / "summary.json").read_text())["iterations"] == 4


@pytest.mark.parametrize("algo", ["gmmil", "bc"])
def test_imitation_smoke_run(algo, tmp_path):
    proc = run_cli(
        "--env",
        "cartpole",
        "--algo",
        algo,
        "--num-trajs",
        "1",
        "--iterations",
        "2",
        "--chunk-size",
        "2",
        "--bc.steps",
        "200",
        *TINY,
        "--run-dir",
        str(tmp_path),
        "--name",
        algo,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((tmp_path / algo / "summary.json").read_text())
    assert len(summary["normalized_score"]) == 1
    line = [l for l in proc.stdout.splitlines() if l.startswith("[cartpole")][-1]
    assert "score" in line and "true return" in line
    if algo == "gmmil":
        assert "MMD²" in line


def test_help_documents_every_option():
    proc = run_cli("--help")
    assert proc.returncode == 0
    for flag, doc in [
        ("--trpo.max-kl", "Trust-region radius"),
        ("--num-seeds", "vmapped"),
        ("--resume", "last checkpoint"),
        ("--value.lr", "Adam"),
    ]:
        assert flag in proc.stdout and doc in proc.stdout, flag


@pytest.mark.parametrize(
    "args, message",
    [
        (["--env", "cartpol"], "unknown task 'cartpol'"),
        (["--env", "cartpole", "--num-envs", "0"], "--num-envs must be positive"),
        (["--env", "cartpole", "--gamma", "1.5"], "--gamma must be in"),
        (["--env", "cartpole", "--trpo.max-kl", "-1"], "--trpo.max-kl must be positive"),
        (
            ["--env", "cartpole", "--trpo.entropy-coef", "-0.1"],
            "an entropy penalty (λ < 0) needs --trpo.entropy-bonus surrogate",
        ),
        (
            ["--env", "cartpole", "--algo", "true-reward", "--shaping", "nope"],
            "unknown shaping 'nope'",
        ),
        (["--env", "cartpole", "--num-trajs", "999"], "asked for 999 trajectories"),
        (["--env", "cartpole", "--num-trajs", "0"], "--num-trajs must be positive"),
        (["--env", "cartpole", "--subsample", "0"], "--subsample must be positive"),
        (
            ["--env", "cartpole", "--demos", "gmmil_jax/experts/acrobot/demos.npz"],
            "dataset is for task 'acrobot', not 'cartpole'",
        ),
        (["--env", "cartpole", "--demos", "/nonexistent/demos.npz"], "no dataset at"),
        (["--env", "cartpole", "--algo", "foo"], "invalid choice: 'foo'"),
        (["--env", "cartpole", "--num-envs", "-5"], "--num-envs must be positive"),
        (["--env", "cartpole", "--eval-episodes", "0"], "--eval-episodes must be positive"),
        (["--env", "cartpole", "--gmmil.bandwidths", "0"], "--gmmil.bandwidths must be positive"),
        (["--env", "cartpole", "--gail.lr", "0"], "learning rates must be positive"),
        (["--env", "cartpole", "--algo", "bc", "--obs-norm", "running"], "bc trains on the expert"),
        (["--env", "cartpole", "--backend", "mujoco"], "'cartpole' takes only 'auto'"),
        (["--env", "hopper", "--backend", "gpu"], "invalid choice: 'gpu'"),
        (["--env", "cartpole", "--max-minutes", "-1"], "--max-minutes must be positive"),
        (["--env", "cartpole", "--num-envs", "lots"], "invalid int value: 'lots'"),
    ],
)
def test_bad_input_is_one_clear_line(args, message, tmp_path):
    proc = run_cli(*args, "--run-dir", str(tmp_path))
    assert proc.returncode == 2
    errors = error_lines(proc)
    assert len(errors) == 1 and message in errors[0], proc.stderr[-1000:]
    assert not any(tmp_path.iterdir())  # nothing written


def test_resume_without_a_run(tmp_path):
    proc = run_cli("--resume", "--run-dir", str(tmp_path))
    assert proc.returncode == 2 and "no run to resume" in error_lines(proc)[0]


def _snapshot(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_existing_run_name_is_not_overwritten(smoke_run, tmp_path):
    root, _ = smoke_run
    shutil.copytree(root / "smoke", tmp_path / "smoke")
    before = _snapshot(tmp_path / "smoke")
    proc = run_cli("--env", "cartpole", *TINY, "--run-dir", str(tmp_path), "--name", "smoke")
    assert proc.returncode == 2 and "already exists" in error_lines(proc)[0]
    assert _snapshot(tmp_path / "smoke") == before


def test_corrupt_checkpoint_is_reported_and_nothing_overwritten(smoke_run, tmp_path):
    root, _ = smoke_run
    shutil.copytree(root / "smoke", tmp_path / "smoke")
    step = tmp_path / "smoke" / "checkpoints" / "4"
    for f in step.rglob("*"):
        if f.is_file() and f.stat().st_size > 0:
            f.write_bytes(b"garbage")
    before = _snapshot(tmp_path / "smoke")
    proc = run_cli("--resume", "smoke", "--run-dir", str(tmp_path))
    assert proc.returncode == 2
    assert "cannot be read" in error_lines(proc)[0], proc.stderr[-1500:]
    assert _snapshot(tmp_path / "smoke") == before


def test_missing_checkpoint_folder(smoke_run, tmp_path):
    root, _ = smoke_run
    shutil.copytree(root / "smoke", tmp_path / "smoke")
    shutil.rmtree(tmp_path / "smoke" / "checkpoints")
    proc = run_cli("--resume", "smoke", "--run-dir", str(tmp_path))
    assert proc.returncode == 2 and "no checkpoint found" in error_lines(proc)[0]


def _bad_npz(path, **change):
    """The shipped cartpole demos with some arrays replaced (a hand-made bad file)."""
    import numpy as np

    src = dict(np.load("gmmil_jax/experts/cartpole/demos.npz", allow_pickle=False))
    src.update(change)
    np.savez(path, **src)
    return path


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: _bad_npz(p, obs=_with_nan()), "contains NaN or Inf"),
        (lambda p: p.write_bytes(b"PK\x03\x04 truncated") and p, "is corrupt"),
        (lambda p: p.write_bytes(b"") or p, "is corrupt"),
    ],
    ids=["nan-in-data", "truncated-file", "empty-file"],
)
def test_bad_dataset_file_is_one_clear_line(make, message, tmp_path):
    path = make(tmp_path / "demos.npz")
    runs = tmp_path / "runs"
    proc = run_cli("--env", "cartpole", "--demos", str(path), "--run-dir", str(runs))
    assert proc.returncode == 2
    errors = error_lines(proc)
    assert len(errors) == 1 and message in errors[0], proc.stderr[-1000:]
    assert not runs.exists() or not any(runs.iterdir())


def _with_nan():
    import numpy as np

    obs = np.load("gmmil_jax/experts/cartpole/demos.npz")["obs"].copy()
    obs[0, 3, 1] = np.nan
    return obs


def test_unwritable_run_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    proc = run_cli("--env", "cartpole", "--run-dir", str(blocker / "runs"))
    assert proc.returncode == 2
    assert "cannot write the run folder" in error_lines(proc)[0]
    assert blocker.read_text() == "not a folder"


def test_resume_with_another_network_is_refused(smoke_run, tmp_path):
    """A run folder whose checkpoint does not fit its config (edited by hand)."""
    root, _ = smoke_run
    shutil.copytree(root / "smoke", tmp_path / "smoke")
    cfg_file = tmp_path / "smoke" / "config.json"
    meta = json.loads(cfg_file.read_text())
    meta["config"]["policy_hidden"] = [32]
    cfg_file.write_text(json.dumps(meta))
    before = _snapshot(tmp_path / "smoke")
    proc = run_cli("--resume", "smoke", "--run-dir", str(tmp_path))
    assert proc.returncode == 2
    assert "does not match this configuration" in error_lines(proc)[0], proc.stderr[-1500:]
    assert _snapshot(tmp_path / "smoke") == before


def test_humanoid_on_a_cpu_warns_with_a_time_estimate():
    from gmmil_jax.config import preset
    from gmmil_jax.runs import cpu_warning

    warning = cpu_warning(preset("humanoid", algo="gmmil"))
    assert warning and "humanoid on a CPU-only machine" in warning and " h here" in warning
    assert cpu_warning(preset("cartpole", algo="gmmil")) is None


def test_compile_cache_flag_points_jax_at_the_folder(tmp_path, monkeypatch):
    import jax

    from gmmil_jax.run import build_parser, enable_compile_cache

    before = jax.config.jax_compilation_cache_dir
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    try:
        enable_compile_cache("off")
        assert jax.config.jax_compilation_cache_dir == before
        enable_compile_cache(str(tmp_path / "xla"))
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "xla")
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", "/elsewhere")  # the user's own wins
        enable_compile_cache(str(tmp_path / "other"))
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "xla")
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
    monkeypatch.setenv("GMMIL_COMPILE_CACHE", str(tmp_path / "env"))
    assert build_parser().parse_args([]).compile_cache == str(tmp_path / "env")

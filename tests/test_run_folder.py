"""Saved runs under a newcomer's mistakes (issue 17), through the command line: each
mistake prints one line, and no byte of an earlier run changes (the folder is hashed
before and after)."""

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import pytest

TINY = [
    "--num-envs", "4", "--rollout-length", "16", "--eval-episodes", "4",
    "--value.minibatches", "2", "--value.epochs", "1",
    "--policy-hidden", "16", "--value-hidden", "16",
]  # fmt: skip


def _env():
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.setdefault(
        "JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "gmmil-jax-test-cache")
    )
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    return env


def cli(*args):
    cmd = [sys.executable, "-m", "gmmil_jax.run", *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=600)


def errors(proc):
    return [line for line in proc.stderr.splitlines() if line.startswith("error:")]


def digest(folder):
    """One hash of every file's path and bytes under ``folder``."""
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(folder)).encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """A finished 4-iteration true-reward run ``done`` (2 chunks)."""
    root = tmp_path_factory.mktemp("runs")
    proc = cli("--env", "cartpole", "--algo", "true-reward", "--iterations", "4",
               "--chunk-size", "2", *TINY, "--run-dir", str(root), "--name", "done")  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    return root, proc


def copy_of(done, tmp_path):
    root, _ = done
    shutil.copytree(root / "done", tmp_path / "done")
    return tmp_path / "done"


def test_a_run_ends_with_its_folder_and_the_plot_command(done):
    root, proc = done
    last = proc.stdout.strip().splitlines()[-1]
    assert str(root / "done") in last and f"python -m gmmil_jax.plot {root / 'done'}" in last


@pytest.mark.parametrize("name", ["../outside", "/tmp/absolute-run", "a/b", ".."])
def test_names_stay_inside_the_run_dir(name, tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    proc = cli("--env", "cartpole", *TINY, "--run-dir", str(runs), "--name", name)
    assert proc.returncode == 2 and len(errors(proc)) == 1, proc.stderr[-1500:]
    assert "must be a plain folder name" in errors(proc)[0]
    assert list(tmp_path.iterdir()) == [runs] and not any(runs.iterdir())
    assert not os.path.exists("/tmp/absolute-run")


def test_resume_name_outside_the_run_dir_is_refused(done, tmp_path):
    folder = copy_of(done, tmp_path)
    before = digest(tmp_path)
    proc = cli("--resume", "../done", "--run-dir", str(tmp_path / "sub"))
    assert proc.returncode == 2 and "must be a plain folder name" in errors(proc)[0]
    assert digest(tmp_path) == before and folder.is_dir()


def test_resuming_a_finished_run_changes_nothing(done, tmp_path):
    folder = copy_of(done, tmp_path)
    before = digest(folder)
    proc = cli("--resume", "done", "--run-dir", str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-1500:]
    assert "is finished (4 of 4 iterations): nothing changed" in proc.stdout
    assert digest(folder) == before


@pytest.mark.parametrize(
    "flags", [["--env", "acrobot"], ["--rollout-length", "32"], ["--num-envs", "8", "--seed", "3"]]
)
def test_flags_resume_cannot_honour_are_refused(flags, done, tmp_path):
    folder = copy_of(done, tmp_path)
    before = digest(folder)
    proc = cli("--resume", "done", *flags, "--run-dir", str(tmp_path))
    assert proc.returncode == 2 and len(errors(proc)) == 1, proc.stderr[-1500:]
    line = errors(proc)[0]
    assert "--resume continues done with the config it started with" in line
    assert all(f in line for f in flags if f.startswith("--"))
    assert digest(folder) == before


def test_an_aborted_folder_without_checkpoint_is_not_a_resume_target(done, tmp_path):
    folder = copy_of(done, tmp_path)
    aborted = tmp_path / "aborted"
    aborted.mkdir()
    shutil.copy(folder / "config.json", aborted / "config.json")  # newer, no checkpoint
    before = digest(tmp_path)
    proc = cli("--resume", "--run-dir", str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-1500:]
    assert f"{folder} is finished" in proc.stdout  # the complete run, not the aborted one
    assert digest(tmp_path) == before


def test_a_second_start_of_the_same_name_fails_before_writing(tmp_path):
    """Two processes, one name, seconds apart: the second fails, the first's folder
    (config.json included) is the first's and the first run finishes."""
    args = ["--env", "cartpole", "--algo", "true-reward", "--iterations", "2", *TINY,
            "--run-dir", str(tmp_path), "--name", "same"]  # fmt: skip
    first = subprocess.Popen(
        [sys.executable, "-m", "gmmil_jax.run", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
    )  # fmt: skip
    try:
        deadline = time.time() + 300
        while not (tmp_path / "same" / ".claimed").exists():
            assert time.time() < deadline and first.poll() is None, first.communicate()
            time.sleep(0.05)
        second = cli(*args[:-4], "--num-envs", "8", *args[-4:])
        assert second.returncode == 2 and "already exists" in errors(second)[0]
    finally:
        out, err = first.communicate(timeout=600)
    assert first.returncode == 0, err[-1500:]
    config = json.loads((tmp_path / "same" / "config.json").read_text())["config"]
    assert config["num_envs"] == 4


def test_an_expert_set_too_small_for_the_median_heuristic_is_refused(tmp_path):
    proc = cli("--env", "cartpole", "--num-trajs", "1", "--subsample", "1000", *TINY,
               "--run-dir", str(tmp_path))  # fmt: skip
    assert proc.returncode == 2 and len(errors(proc)) == 1, proc.stderr[-1500:]
    assert "median bandwidth needs at least 2" in errors(proc)[0]
    assert not any(tmp_path.iterdir())


def test_no_finished_episode_prints_a_dash_not_nan(tmp_path):
    """Mountaincar's episodes last 200 steps: none ends within 2 × 16 steps."""
    proc = cli("--env", "mountaincar", "--algo", "true-reward", "--iterations", "2",
               "--chunk-size", "1", *TINY, "--run-dir", str(tmp_path))  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-1500:]
    progress = [line for line in proc.stdout.splitlines() if " iter " in line]
    assert progress and all("return –" in line and "nan" not in line for line in progress)


def start_slow_hopper(tmp_path, name):
    """``python -m gmmil_jax.run`` on hopper under MJX, uncompiled and uncached (tens of
    seconds to build and compile on a CPU), as a ``Popen`` with line-buffered output."""
    # --backend mjx: on a CPU 'auto' is the C engine, whose chunk ends in a second or two
    args = ["--env", "hopper", "--backend", "mjx", "--algo", "true-reward", "--iterations", "1",
            "--num-envs", "32",
            "--rollout-length", "500", "--eval-episodes", "1", "--run-dir", str(tmp_path),
            "--name", name, "--compile-cache", "off"]  # fmt: skip
    env = dict(_env(), PYTHONUNBUFFERED="1")
    env.pop("JAX_COMPILATION_CACHE_DIR")  # compile for real
    _let_the_child_receive_sigint()
    return subprocess.Popen(
        [sys.executable, "-m", "gmmil_jax.run", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip


def _let_the_child_receive_sigint() -> None:
    """A shell's background job without job control (`cmd &` in a script, as CI or `nohup`
    may start the suite) begins with SIGINT ignored; a child inherits an ignored signal,
    and Python keeps an ignored SIGINT ignored, as it should, so the test would wait out
    its timeout instead of testing the answer (what session 14's two "failures under load"
    were). A caught signal is reset to its default on exec: catch it here, then."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def interrupt(proc):
    """SIGINT ``proc``; its output, stderr and the seconds it took to end."""
    assert proc.poll() is None, "finished before the signal: the test needs a slower start"
    sent = time.time()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=600)
    return out, err, time.time() - sent


def test_ctrl_c_is_answered_within_seconds_inside_a_compiled_chunk(tmp_path):
    """SIGINT while hopper's first chunk compiles and runs (uncached, 16,000 MJX steps an
    iteration: tens of seconds on a CPU with Python blocked in XLA, where a plain
    KeyboardInterrupt waits for the chunk to end): the command ends within seconds with
    exit 130 and one line, and the checkpoint of iteration 0 stays readable."""
    proc = start_slow_hopper(tmp_path, "slow")
    for line in proc.stdout:  # printed after the initial checkpoint, before the chunk
        if "training on the TRUE task reward" in line:
            break
    time.sleep(25.0)  # past tracing (Python), inside XLA's compilation or the chunk itself
    out, err, answered_s = interrupt(proc)
    assert proc.returncode == 130, err[-1500:]
    assert answered_s < 10.0, answered_s
    lines = [line for line in err.splitlines() if line.startswith("interrupted")]
    assert len(lines) == 1 and "keeps its checkpoint at iteration 0" in lines[0], err[-1500:]
    assert "--resume slow" in lines[0]
    from gmmil_jax import checkpoints

    assert checkpoints.latest_step(tmp_path / "slow" / "checkpoints") == 0


def test_ctrl_c_while_a_mujoco_task_initialises_is_answered_and_frees_the_name(tmp_path):
    """SIGINT 3 s after the run folder is claimed, while hopper's MJX task is built and
    its first programs compile (no config.json or checkpoint yet): the command ends within
    seconds with exit 130 and one line saying nothing was saved; the folder, which held
    only its claim, is removed, so the same --name can start again (it used to say "the
    last checkpoint is kept; continue with --resume", and the name stayed taken by a
    folder with nothing to resume)."""
    proc = start_slow_hopper(tmp_path, "init")
    folder = tmp_path / "init"
    deadline = time.time() + 300
    while not (folder / ".claimed").exists():
        assert time.time() < deadline and proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    time.sleep(3.0)  # past the claim: the task and its first compiled programs
    assert not (folder / "config.json").exists(), "initialised already: needs a slower start"
    out, err, answered_s = interrupt(proc)
    assert proc.returncode == 130, err[-1500:]
    assert answered_s < 10.0, answered_s
    lines = [line for line in err.splitlines() if line.startswith("interrupted")]
    assert lines == [
        f"interrupted before the first checkpoint: nothing was saved ({folder} is removed); "
        "start again"
    ], err[-1500:]
    assert not folder.exists() and list(tmp_path.iterdir()) == []
    assert "Traceback" not in err, err[-1500:]  # e.g. one landing in JAX's gc callback


def test_a_ctrl_c_python_cannot_raise_prints_no_traceback():
    """A KeyboardInterrupt raised where Python can only report it (a ``__del__``, JAX's gc
    callback) printed "Exception ignored … Traceback" beside the one line; with
    ``answer_ctrl_c`` it is left to the watcher, silently."""
    provoke = "class A:\n    def __del__(self):\n        raise KeyboardInterrupt\nA()\nprint('alive')"
    plain = subprocess.run([sys.executable, "-c", provoke], capture_output=True, text=True)
    assert "Exception ignored" in plain.stderr  # what the test provokes
    code = "from gmmil_jax.run import answer_ctrl_c\nanswer_ctrl_c()\n" + provoke
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(), timeout=300
    )
    assert proc.returncode == 0 and proc.stdout.splitlines()[-1] == "alive", proc.stderr[-1500:]
    assert "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr


def test_resume_honours_a_new_max_minutes(tmp_path):
    """--max-minutes is the one flag a resume takes (it used to be dropped silently: the
    run's own tiny budget stopped it again after one chunk)."""
    first = cli("--env", "cartpole", "--algo", "true-reward", "--iterations", "6",
                "--chunk-size", "2", *TINY, "--run-dir", str(tmp_path), "--name", "cut",
                "--max-minutes", "1e-9")  # fmt: skip
    assert first.returncode == 0 and "past --max-minutes" in first.stdout, first.stderr[-1500:]
    resumed = cli("--resume", "cut", "--run-dir", str(tmp_path), "--max-minutes", "1000")
    assert resumed.returncode == 0, resumed.stderr[-1500:]
    assert "past --max-minutes" not in resumed.stdout
    assert json.loads((tmp_path / "cut" / "summary.json").read_text())["iterations"] == 6


def test_a_non_finite_bandwidth_or_mmd2_is_named_with_its_likely_cause():
    """The NaN check after each chunk (``loop.first_bad_quantity``) looks at GMMIL's σ₁,
    σ₂ and MMD² too: with one expert pair they were NaN on every line of a run that
    exited 0."""
    from types import SimpleNamespace

    import numpy as np

    from gmmil_jax.loop import first_bad_quantity

    params = {"w": np.ones(3, np.float32)}
    state = SimpleNamespace(policy_params=params, value=SimpleNamespace(params=params))
    finite = dict(kl=np.zeros((2, 2)), learned_reward=np.zeros((2, 2)))
    assert first_bad_quantity(state, dict(finite, sigma2=np.ones((2, 2)))) is None
    bad = first_bad_quantity(state, dict(finite, sigma2=np.full((2, 2), np.nan)))
    assert bad.startswith("non-finite metric 'sigma2'") and "median bandwidth" in bad
    bad = first_bad_quantity(state, dict(finite, mmd2=np.array([[0.1, np.inf]])))
    assert bad.startswith("non-finite metric 'mmd2'")
    # a σ of 0 is named before the NaN MMD² and NaN parameters it leads to
    nan_params = SimpleNamespace(policy_params={"w": np.full(3, np.nan)}, value=state.value)
    both = dict(finite, sigma2=np.array([[1.0, 0.0]]), mmd2=np.full((1, 2), np.nan))
    bad = first_bad_quantity(nan_params, both)
    assert bad.startswith("bandwidth 'sigma2' of 0") and "all one point" in bad
    assert first_bad_quantity(nan_params, finite) == "non-finite policy parameters"


def test_a_zero_median_bandwidth_stops_a_real_run_at_once(tmp_path):
    """``--demos`` whose 200 pairs are all one state-action pair pass the up-front check
    (which counts pairs) but give σ₂ = median ‖y − y'‖² = 0, so exp(−d/σ₂) is NaN at
    d = 0 and MMD², the reward, the advantages and the value fit follow. The command ends
    after its first chunk with one line naming σ₂ and the likely cause, exit 2; the run
    folder holds its config and the checkpoint of iteration 0, no metric row; resuming it
    stops the same way and changes no byte of it."""
    import numpy as np

    from gmmil_jax import checkpoints, data, experts

    shipped = experts.load_demos("cartpole").take(1)
    obs = np.broadcast_to(shipped.obs[:, :1], shipped.obs.shape).copy()
    actions = np.broadcast_to(shipped.actions[:, :1], shipped.actions.shape).copy()
    demos = tmp_path / "one-point.npz"
    data.save(demos, data.Demonstrations(
        obs, actions, shipped.lengths, shipped.returns, shipped.metadata))  # fmt: skip
    runs = tmp_path / "runs"
    proc = cli("--env", "cartpole", "--demos", str(demos), "--num-trajs", "1", "--subsample",
               "1", "--iterations", "4", "--chunk-size", "2", *TINY, "--run-dir", str(runs),
               "--name", "same")  # fmt: skip
    assert proc.returncode == 2 and len(errors(proc)) == 1, proc.stderr[-1500:]
    line = errors(proc)[0]
    assert line.startswith("error: bandwidth 'sigma2' of 0 (the median distance is 0"), line
    assert "more varied --demos" in line and "in iterations 1..2;" in line, line
    assert "the last good checkpoint (iteration 0) is kept" in line, line
    folder = runs / "same"
    assert sorted(p.name for p in folder.iterdir()) == [".claimed", "checkpoints", "config.json"]
    assert checkpoints.latest_step(folder / "checkpoints") == 0
    before = digest(folder)
    again = cli("--resume", "same", "--run-dir", str(runs))
    assert again.returncode == 2 and errors(again) == [line], again.stderr[-1500:]
    assert digest(folder) == before


@pytest.mark.parametrize("minutes", ["nan", "inf"])
def test_a_non_finite_max_minutes_is_refused(minutes, done, tmp_path):
    """``--max-minutes nan`` used to pass the check (nan <= 0 is False) and never stop."""
    folder = copy_of(done, tmp_path)
    before = digest(tmp_path)
    proc = cli("--env", "cartpole", *TINY, "--run-dir", str(tmp_path), "--max-minutes", minutes)
    assert proc.returncode == 2 and len(errors(proc)) == 1, proc.stderr[-1500:]
    assert "--max-minutes must be positive and finite" in errors(proc)[0]
    assert digest(tmp_path) == before and folder.is_dir()


def test_a_small_trial_evaluates_on_proportionately_few_episodes(tmp_path):
    """``--num-envs 4`` without ``--eval-episodes``: 4 evaluation episodes, not the
    preset's 50 (the README's MuJoCo trial spent minutes on them); the progress line says
    it, and an explicit ``--eval-episodes`` wins."""
    base = ["--env", "cartpole", "--algo", "true-reward", "--iterations", "2", "--chunk-size",
            "2", "--num-envs", "4", "--rollout-length", "16", "--run-dir", str(tmp_path)]  # fmt: skip
    for extra, episodes in (([], 4), (["--eval-episodes", "6"], 6)):
        proc = cli(*base, *extra)
        assert proc.returncode == 0, proc.stderr[-1500:]
        progress = [line for line in proc.stdout.splitlines() if " iter " in line]
        assert f"[{episodes} eval episodes]" in progress[-1], progress


def test_resume_with_a_larger_iterations_extends_the_run_and_says_so(done, tmp_path):
    folder = copy_of(done, tmp_path)
    before = digest(folder)
    fewer = cli("--resume", "done", "--iterations", "2", "--run-dir", str(tmp_path))
    assert fewer.returncode == 2 and "a resume only extends a run" in errors(fewer)[0]
    assert digest(folder) == before
    proc = cli("--resume", "done", "--iterations", "8", "--run-dir", str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-1500:]
    assert f"extending {folder} from 4 to 8 iterations" in proc.stdout
    rows = [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == list(range(1, 9))
    meta = json.loads((folder / "config.json").read_text())
    assert meta["config"]["iterations"] == 8 and meta["extended_from"] == [4]
    assert json.loads((folder / "summary.json").read_text())["iterations"] == 8

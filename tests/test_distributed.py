"""Two real processes (``jax.distributed`` on localhost) give the numbers of one.

``python -m gmmil_jax.run --coordinator localhost:PORT --num-processes 2 --process-id I``
is started twice, each process seeing 2 CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=2``; cross-process collectives
through gloo), so the 4 GMMIL runs of cartpole are split over 4 devices of 2 processes.
The same command without the three flags trains the same 4 runs in one process; the
metrics, evaluations and final parameters must agree, and only process 0 may write.
Every process has a timeout, so a coordinator that never answers cannot hang the tests.
"""

import json
import os
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np
import pytest

TIMEOUT_S = 300
"""Seconds all processes of one test together may take before they are killed."""
RUN = [
    "--env",
    "cartpole",
    "--algo",
    "gmmil",
    "--iterations",
    "4",
    "--chunk-size",
    "2",
    "--num-trajs",
    "2",
    "--eval-episodes",
    "2",
    "--num-envs",
    "4",
    "--rollout-length",
    "16",
    "--value.minibatches",
    "2",
    "--value.epochs",
    "1",
    "--policy-hidden",
    "16",
    "--value-hidden",
    "16",
]
# The last line of a process whose jaxlib cannot run CPU collectives across processes
# (no gloo): the test is skipped then, not failed.
NO_COLLECTIVES = ("Multiprocess computations aren't implemented", "gloo", "Gloo")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _env(devices: int) -> dict[str, str]:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    flags = [
        f
        for f in env.get("XLA_FLAGS", "").split()
        if not f.startswith("--xla_force_host_platform_device_count")
    ]
    env["XLA_FLAGS"] = " ".join([*flags, f"--xla_force_host_platform_device_count={devices}"])
    env.setdefault(
        "JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "gmmil-jax-test-cache")
    )
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    return env


def _start(args: list[str], devices: int) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "gmmil_jax.run", *args],
        env=_env(devices),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _finish(procs: list[subprocess.Popen]) -> list[tuple[int, str, str]]:
    """Wait for every process (killing all of them ``TIMEOUT_S`` after this call)."""
    deadline = time.monotonic() + TIMEOUT_S
    out = []
    try:
        for p in procs:
            stdout, stderr = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
            out.append((p.returncode, stdout, stderr))
    except subprocess.TimeoutExpired:
        for p in procs:
            p.kill()
            p.communicate()
        pytest.fail(f"a process did not finish within {TIMEOUT_S} s (hung coordinator?)")
    return out


def _two_processes(args: list[str]) -> list[subprocess.Popen]:
    """Processes 0 and 1 of one job, coordinated on a free localhost port."""
    launch = ["--coordinator", f"localhost:{_free_port()}", "--num-processes", "2"]
    extra = ["--distributed-timeout", "60"]
    return [_start([*launch, "--process-id", str(i), *extra, *args], 2) for i in range(2)]


def _final_params(run_dir: str) -> list[np.ndarray]:
    import jax
    import orbax.checkpoint as ocp

    stored = ocp.StandardCheckpointer().restore(
        os.path.join(run_dir, "checkpoints", "4", "default")
    )
    return [np.asarray(x) for x in jax.tree.leaves(stored["policy_params"])]


def _skip_without_collectives(results):
    for rc, _, stderr in results:
        last = (stderr.strip().splitlines() or [""])[-1]
        if rc != 0 and any(m in last for m in NO_COLLECTIVES):
            pytest.skip(f"this jaxlib has no cross-process CPU collectives (gloo): {last}")


def test_two_processes_match_one_process(tmp_path):
    multi = _two_processes([*RUN, "--num-seeds", "4", "--run-dir", str(tmp_path / "multi")])
    single = _start([*RUN, "--num-seeds", "4", "--run-dir", str(tmp_path / "single")], 1)
    results = _finish([*multi, single])
    _skip_without_collectives(results[:2])
    for rc, _, stderr in results:
        assert rc == 0, stderr[-3000:]
    (_, out0, _), (_, out1, _), _ = results
    # Process 0 reports and writes; process 1 only computes.
    assert "iter 4/4" in out0 and "iter " not in out1
    (run_multi,) = (tmp_path / "multi").iterdir()
    (run_single,) = (tmp_path / "single").iterdir()
    summary = json.loads((run_multi / "summary.json").read_text())
    assert summary["num_processes"] == 2 and summary["num_devices"] == 4
    assert json.loads((run_single / "summary.json").read_text())["num_processes"] == 1

    rows_multi = [json.loads(x) for x in (run_multi / "metrics.jsonl").read_text().splitlines()]
    rows_single = [json.loads(x) for x in (run_single / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows_multi] == [1, 2, 3, 4]
    for a, b in zip(rows_multi, rows_single):
        for name in ("mmd2", "kl", "learned_reward", "train_return"):
            np.testing.assert_allclose(a[name], b[name], rtol=1e-4, atol=1e-6, err_msg=name)
        assert a.get("eval_return") == b.get("eval_return")
    single_summary = json.loads((run_single / "summary.json").read_text())
    assert summary["eval_return_mean"] == single_summary["eval_return_mean"]
    for a, b in zip(_final_params(str(run_multi)), _final_params(str(run_single))):
        assert a.shape[0] == 4
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def test_runs_not_a_multiple_of_the_devices_is_one_clear_line(tmp_path):
    results = _finish(_two_processes([*RUN, "--num-seeds", "3", "--run-dir", str(tmp_path)]))
    _skip_without_collectives(results)
    for rc, _, stderr in results:
        errors = [line for line in stderr.splitlines() if line.startswith("error:")]
        assert rc == 2 and len(errors) == 1, stderr[-2000:]
        assert "3 runs cannot be split over the 4 devices of 2 processes" in errors[0]
        assert "--num-seeds 4" in errors[0]
    assert not any(tmp_path.iterdir())  # nothing written

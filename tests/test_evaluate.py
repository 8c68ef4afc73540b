"""``python -m gmmil_jax.evaluate``: a trained run scored again on either physics backend."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gmmil_jax.config import preset
from gmmil_jax.evaluate import evaluate_run
from gmmil_jax.loop import train


@pytest.fixture(scope="module")
def reacher_run(tmp_path_factory):
    """A tiny reacher run trained on the C engine (true reward, 1 iteration, 2 seeds)."""
    root = tmp_path_factory.mktemp("runs")
    tiny = dict(num_seeds=2, num_envs=4, rollout_length=10, iterations=1, eval_episodes=2)
    config = preset(
        "reacher", algo="true-reward", backend="mujoco", run_dir=str(root), name="tiny", **tiny
    )
    result = train(config, log=lambda line: None)
    assert result.summary["backend"] == "mujoco"
    return result.run_dir


def test_a_run_scores_the_same_on_both_backends(reacher_run):
    # reacher has no contacts: MJX (float32) and the C engine (float64) agree to ~1e-5 per
    # step, so the policy's mode gets the same return on both from the same resets.
    c = evaluate_run(reacher_run, backend="mujoco", episodes=4)
    m = evaluate_run(reacher_run, backend="mjx", episodes=4)
    assert c["trained_on"] == "mujoco" and (c["backend"], m["backend"]) == ("mujoco", "mjx")
    det_c, det_m = np.asarray(c["returns_deterministic"]), np.asarray(m["returns_deterministic"])
    assert det_c.shape == (2, 4) and np.all(det_c < 0)  # reacher's reward is a cost
    np.testing.assert_allclose(det_m, det_c, rtol=1e-3, atol=1e-3)
    assert not np.allclose(det_c[0], det_c[1])  # two seeds, two different policies
    again = evaluate_run(reacher_run, backend="mujoco", episodes=4)
    assert again["returns"] == c["returns"]  # deterministic given the seed


def test_command_line_and_its_bad_input(reacher_run, tmp_path):
    out = tmp_path / "eval.json"
    cmd = [sys.executable, "-m", "gmmil_jax.evaluate", str(reacher_run)]
    done = subprocess.run(cmd + ["--episodes", "2", "--json", str(out)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "trained on mujoco" in done.stdout and "seed 1: return" in done.stdout
    assert json.loads(out.read_text())["episodes"] == 2
    bad = subprocess.run(cmd + ["--backend", "gpu"], capture_output=True, text=True)
    assert bad.returncode == 2 and "invalid choice: 'gpu'" in bad.stderr
    missing = subprocess.run(cmd[:-1] + [str(tmp_path / "nope")], capture_output=True, text=True)
    assert missing.returncode == 2 and "error:" in missing.stderr
    assert len(missing.stderr.strip().splitlines()) == 1

"""``python -m gmmil_jax.experts train``: a saved expert, and a later session continuing it."""

import json

import jax
import numpy as np
import pytest

from gmmil_jax import checkpoints
from gmmil_jax.experts.__main__ import main

SMALL = [
    "--env", "cartpole", "--iterations", "4", "--num-envs", "8", "--rollout-length", "25",
    "--eval-episodes", "4", "--random-episodes", "10", "--num-seeds", "2",
]  # fmt: skip


def test_an_expert_run_continues_from_its_saved_networks(tmp_path):
    first, second = tmp_path / "first", tmp_path / "second"
    runs = str(tmp_path / "runs")
    main(["train", *SMALL, "--out", str(first), "--run-dir", runs])
    rec1 = json.loads((first / "expert.json").read_text())
    assert rec1["iterations"] == 4 and (first / "train_state").is_dir()

    main(["train", *SMALL, "--out", str(second), "--run-dir", runs, "--continue-from", str(first)])
    rec2 = json.loads((second / "expert.json").read_text())
    assert rec2["iterations"] == 8
    assert rec2["env_steps_per_seed"] == 2 * rec1["env_steps_per_seed"]
    assert [s["iterations"] for s in rec2["sessions"]] == [4, 4]
    assert rec2["wall_time_s"] == pytest.approx(
        rec1["wall_time_s"] + rec2["sessions"][1]["wall_time_s"]
    )
    assert rec2["curve"]["iteration"] == rec1["curve"]["iteration"] + [
        i + 4 for i in rec1["curve"]["iteration"]
    ]
    # the second run started from the first one's final networks (its step-0 checkpoint)
    _, end_of_first = checkpoints.restore(first / "train_state", _like(first / "train_state"))
    run2 = sorted((tmp_path / "runs").iterdir())[-1]
    _, start_of_second = checkpoints.restore(
        run2 / "checkpoints", {"policy_params": end_of_first["policy_params"]}, step=0, partial=True
    )
    jax.tree.map(
        np.testing.assert_array_equal,
        start_of_second["policy_params"],
        end_of_first["policy_params"],
    )


def test_resuming_a_continued_run_keeps_the_earlier_sessions(tmp_path):
    first, second, third = tmp_path / "first", tmp_path / "second", tmp_path / "third"
    runs = str(tmp_path / "runs")
    main(["train", *SMALL, "--out", str(first), "--run-dir", runs])
    main(["train", *SMALL, "--out", str(second), "--run-dir", runs, "--continue-from", str(first)])
    run2 = sorted((tmp_path / "runs").iterdir())[-1]
    # the continued run's own folder, resumed (as after a kill): the same record as --out gave
    main(["train", "--env", "cartpole", "--random-episodes", "10", "--resume", str(run2),
          "--out", str(third)])  # fmt: skip
    rec2 = json.loads((second / "expert.json").read_text())
    rec3 = json.loads((third / "expert.json").read_text())
    assert rec3["iterations"] == rec2["iterations"] == 8
    assert rec3["env_steps_per_seed"] == rec2["env_steps_per_seed"]
    assert [s["iterations"] for s in rec3["sessions"]] == [4, 4]
    assert rec3["curve"]["iteration"] == rec2["curve"]["iteration"]
    assert rec3["wall_time_s"] >= rec2["wall_time_s"]


def _like(folder):
    """A target of the saved train_state's own structure (read back from itself)."""
    import orbax.checkpoint as ocp

    step_dir = sorted(p for p in folder.iterdir() if p.name.isdigit())[-1]
    meta = ocp.StandardCheckpointer().metadata(step_dir / "default")
    tree = getattr(meta, "item_metadata", meta)
    return jax.tree.map(lambda m: np.zeros(m.shape, m.dtype), dict(tree))


def test_the_chunk_size_is_an_option(tmp_path):
    # the deadline is checked between chunks: the GPU queue trains humanoid in short ones
    out = tmp_path / "x"
    main(["train", *SMALL, "--chunk-size", "2", "--out", str(out), "--run-dir", str(tmp_path)])
    rec = json.loads((out / "expert.json").read_text())
    assert rec["train_config"]["chunk_size"] == 2 and rec["iterations"] == 4


def test_continue_from_a_folder_without_train_state_is_a_clear_error(tmp_path, capsys):
    code = main(["train", *SMALL, "--out", str(tmp_path / "x"), "--continue-from", str(tmp_path)])
    assert code != 0
    err = capsys.readouterr().err
    assert "no expert.json and train_state" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("flag", ["--chunk-size", "--num-envs", "--iterations", "--max-minutes"])
def test_a_zero_size_is_a_clear_error_not_the_default(tmp_path, capsys, flag):
    argv = ["train", "--env", "cartpole", flag, "0", "--out", str(tmp_path / "x")]
    assert main(argv) != 0
    err = capsys.readouterr().err
    assert f"{flag} must be positive" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_a_nonpositive_deadline_is_a_clear_error(tmp_path, capsys):
    code = main(["train", *SMALL, "--out", str(tmp_path / "x"), "--deadline-minutes", "0"])
    assert code != 0
    err = capsys.readouterr().err
    assert "--deadline-minutes must be positive" in err and len(err.strip().splitlines()) == 1

"""``python -m gmmil_jax.experts train``: a saved expert, and a later session continuing it."""

import json
import shutil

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


def test_keep_best_keeps_the_best_evaluation_of_the_run(tmp_path):
    out, runs = tmp_path / "best", tmp_path / "runs"
    main(["train", *SMALL, "--iterations", "6", "--chunk-size", "1", "--eval-every", "1",
          "--keep-best", "--out", str(out), "--run-dir", str(runs)])  # fmt: skip
    run = next(runs.iterdir())
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    evals = [(max(r["eval_return"]), r["iteration"], int(np.argmax(r["eval_return"])))
             for r in rows if "eval_return" in r]  # fmt: skip
    top = max(evals, key=lambda e: e[0])  # the first of equal maxima: a tie does not replace it
    best = json.loads((run / "best.json").read_text())
    assert (best["eval_return"], best["iteration"], best["seed"]) == pytest.approx(top)
    assert checkpoints.latest_step(run / "best") == best["iteration"]
    record = json.loads((out / "expert.json").read_text())
    shipped = record["shipped_state"]
    if best["eval_return"] > evals[-1][0]:
        assert shipped["snapshot"] == "best evaluation"
        assert shipped["iteration"] == best["iteration"]
    else:
        assert shipped["snapshot"] == "last" and shipped["iteration"] == 6


def test_the_shipped_networks_are_the_best_evaluations_where_it_beats_the_last(tmp_path):
    from types import SimpleNamespace

    from gmmil_jax.expert_app import _shipped_networks
    from gmmil_jax.trainer import WARM_START_FIELDS

    def nets(value):
        return {k: {"w": np.full((2, 3), value, np.float32)} for k in WARM_START_FIELDS}

    checkpoints.save(tmp_path / "best", 4, nets(1.0), keep=1)
    (tmp_path / "best.json").write_text(json.dumps(dict(iteration=4, seed=1, eval_return=50.0)))

    def result(last_returns):
        state = SimpleNamespace(**nets(2.0))
        returns = np.array(last_returns, np.float32)[:, None]
        return SimpleNamespace(state=state, eval_returns=returns, run_dir=tmp_path,
                               summary=dict(iterations=8))  # fmt: skip

    networks, shipped = _shipped_networks(result([10.0, 40.0]))
    assert shipped == dict(snapshot="best evaluation", iteration=4, seed_index=1, eval_return=50.0)
    np.testing.assert_array_equal(networks["policy_params"]["w"], 1.0)
    networks, shipped = _shipped_networks(result([60.0, 40.0]))
    assert shipped == dict(snapshot="last", iteration=8, seed_index=0, eval_return=60.0)
    np.testing.assert_array_equal(networks["policy_params"]["w"], 2.0)


def test_a_resumed_run_keeps_its_best_so_far(tmp_path):
    """A resumed run compares later evaluations with the best one before the cut."""
    from gmmil_jax.config import preset
    from gmmil_jax.loop.hooks import RunFolder

    config = preset("cartpole", algo="true-reward", keep_best=True)
    assert RunFolder(tmp_path, config, 1, 0, None).best == -np.inf
    (tmp_path / "best.json").write_text(json.dumps(dict(iteration=3, seed=0, eval_return=42.5)))
    assert RunFolder(tmp_path, config, 1, 3, None).best == 42.5


def _expert_folder(path, task, iterations, eval_mean, marker):
    """A stand-in expert folder: its record, a policy/ and a train_state/ telling which."""
    for sub in ("policy", "train_state"):
        (path / sub).mkdir(parents=True)
        (path / sub / "from").write_text(marker)
    record = dict(
        task=task,
        eval_return=dict(mean=eval_mean, std=1.0, episodes=50, sampling="stochastic"),
        shipped_state=dict(snapshot="best evaluation", iteration=iterations - 1, seed_index=0),
        demos=dict(num_trajectories=25, return_mean=eval_mean),
        iterations=iterations,
        env_steps_per_seed=100 * iterations,
        curve=dict(iteration=list(range(iterations)), train_return=[], eval_return=[]),
        sessions=[dict(iterations=iterations)],
        wall_time_s=float(iterations),
    )
    (path / "expert.json").write_text(json.dumps(record))
    return record


def test_keep_ships_the_better_policy_and_the_newer_training_state(tmp_path, capsys):
    old, new = tmp_path / "hopper", tmp_path / "hopper.new"
    # a continued stretch that evaluated worse: the old policy, the new training state
    before = _expert_folder(old, "hopper", 10, 3000.0, "old")
    after = _expert_folder(new, "hopper", 15, 2900.0, "new")
    assert main(["keep", str(old), str(new)]) == 0
    assert "old policy kept" in capsys.readouterr().out
    assert not new.exists() and not (old / "train_state.replaced").exists()
    assert (old / "policy" / "from").read_text() == "old"
    assert (old / "train_state" / "from").read_text() == "new"
    record = json.loads((old / "expert.json").read_text())
    for key in ("eval_return", "shipped_state", "demos"):
        assert record[key] == before[key]
    for key in ("iterations", "env_steps_per_seed", "curve", "sessions", "wall_time_s"):
        assert record[key] == after[key]
    assert record["unshipped"] == {k: after[k] for k in ("eval_return", "shipped_state")}
    # the next stretch evaluates better: it replaces the folder whole
    after = _expert_folder(new, "hopper", 20, 3100.0, "newer")
    assert main(["keep", str(old), str(new)]) == 0
    assert json.loads((old / "expert.json").read_text()) == after
    assert (old / "policy" / "from").read_text() == "newer" and not new.exists()


def test_keep_refuses_folders_that_are_not_one_expert_continued(tmp_path, capsys):
    old, new = tmp_path / "old", tmp_path / "new"
    _expert_folder(old, "hopper", 10, 3000.0, "old")
    _expert_folder(new, "walker2d", 15, 2900.0, "new")
    assert main(["keep", str(old), str(new)]) == 2
    assert "different tasks" in capsys.readouterr().err
    _expert_folder(tmp_path / "short", "hopper", 5, 2900.0, "short")
    assert main(["keep", str(old), str(tmp_path / "short")]) == 2
    assert "fewer iterations" in capsys.readouterr().err
    assert main(["keep", str(old), str(tmp_path / "missing")]) == 2
    assert "no expert.json" in capsys.readouterr().err
    # nothing was touched
    assert (old / "train_state" / "from").read_text() == "old" and new.is_dir()


@pytest.mark.parametrize("left", ["old.replaced", "old/train_state.replaced"])
def test_keep_names_what_an_interrupted_keep_left(tmp_path, capsys, left):
    old, new = tmp_path / "old", tmp_path / "new"
    _expert_folder(old, "hopper", 10, 3000.0, "old")
    _expert_folder(new, "hopper", 15, 3100.0 if left == "old.replaced" else 2900.0, "new")
    (tmp_path / left).mkdir()
    assert main(["keep", str(old), str(new)]) == 2
    err = capsys.readouterr().err
    assert "interrupted keep" in err and str(tmp_path / left) in err and "Traceback" not in err
    assert (old / "train_state" / "from").read_text() == "old" and new.is_dir()


def test_keep_with_episodes_decides_by_scoring_both_on_the_same_episodes(tmp_path, capsys):
    """``keep --episodes N --seed S`` scores both policies on the same N episodes
    (``evaluate_act``) and keeps the better by that, not by the records: here the
    continuation's record claims 1e9 while its policy is an untrained network."""
    from gmmil_jax.experts import evaluate_act, expert_dir, load_expert_folder, save_expert

    old, new = tmp_path / "cartpole", tmp_path / "cartpole.new"
    shutil.copytree(expert_dir("cartpole"), old)
    (old / "train_state").mkdir()
    before = json.loads((old / "expert.json").read_text())
    expert = load_expert_folder(old)
    claim = dict(before, iterations=1, eval_return=dict(before["eval_return"], mean=1e9))
    untrained = expert.policy.init(jax.random.PRNGKey(1))
    save_expert(new, "cartpole", tuple(before["policy_hidden"]), untrained, expert.obs_stats, claim)
    (new / "train_state").mkdir()
    (new / "train_state" / "from").write_text("new")
    assert main(["keep", str(old), str(new), "--episodes", "0"]) == 2
    assert "--episodes must be positive" in capsys.readouterr().err and new.is_dir()

    want = {f: evaluate_act("cartpole", load_expert_folder(f).act_fn(False), 8, 5) for f in (old, new)}
    assert main(["keep", str(old), str(new), "--episodes", "8", "--seed", "5"]) == 0
    out = capsys.readouterr().out
    assert "on the same 8 episodes (seed 5)" in out and "old policy kept" in out
    assert not new.exists() and (old / "train_state" / "from").read_text() == "new"
    jax.tree.map(np.testing.assert_array_equal, load_expert_folder(old).params, expert.params)
    record = json.loads((old / "expert.json").read_text())
    assert record["eval_return"] == before["eval_return"] and record["iterations"] == 1
    kept_by = record["kept_by"]
    assert (kept_by["episodes"], kept_by["seed"]) == (8, 5)
    assert kept_by["old"]["mean"] == pytest.approx(want[old].mean())
    assert kept_by["new"]["mean"] == pytest.approx(want[new].mean())
    d = want[new] - want[old]
    assert kept_by["difference"]["mean"] == pytest.approx(d.mean())
    assert kept_by["difference"]["se"] == pytest.approx(d.std() / np.sqrt(8))
    # a continuation with the same policy scores the same on the same episodes: it is kept
    save_expert(new, "cartpole", tuple(before["policy_hidden"]), expert.params, expert.obs_stats,
                dict(claim, iterations=2))  # fmt: skip
    (new / "train_state").mkdir()
    assert main(["keep", str(old), str(new), "--episodes", "8", "--seed", "5"]) == 0
    assert "kept new expert" in capsys.readouterr().out and not new.exists()
    record = json.loads((old / "expert.json").read_text())
    assert record["iterations"] == 2 and record["kept_by"]["difference"] == dict(mean=0.0, se=0.0)
    assert record["kept_by"]["new"]["mean"] == pytest.approx(want[old].mean())


def test_an_expert_folder_loads_whatever_its_name(tmp_path):
    from gmmil_jax.experts import ExpertError, expert_dir, load_expert, load_expert_folder

    folder = tmp_path / "candidate"
    shutil.copytree(expert_dir("cartpole"), folder)
    got, shipped = load_expert_folder(folder), load_expert("cartpole")
    assert got.task == "cartpole"
    jax.tree.map(np.testing.assert_array_equal, got.params, shipped.params)
    record = json.loads((folder / "expert.json").read_text())
    (folder / "expert.json").write_text(json.dumps(dict(record, task="pong")))
    with pytest.raises(ExpertError, match="names no known task"):
        load_expert_folder(folder)
    (folder / "expert.json").write_text("{")
    with pytest.raises(ExpertError, match="no readable expert.json"):
        load_expert_folder(folder)


def test_trpo_overrides_reach_the_run_config(tmp_path):
    """``--max-kl`` and ``--entropy-coef`` (in the surrogate: λ < 0 is a penalty) are the
    run's TRPO settings, as recorded in its config.json and the expert's train_config."""
    out, runs = tmp_path / "x", tmp_path / "runs"
    main(["train", *SMALL, "--iterations", "1", "--max-kl", "0.02", "--entropy-coef", "-0.05",
          "--out", str(out), "--run-dir", str(runs)])  # fmt: skip
    trpo = json.loads((next(runs.iterdir()) / "config.json").read_text())["config"]["trpo"]
    want = dict(max_kl=0.02, entropy_coef=-0.05, entropy_bonus="surrogate")
    assert {k: trpo[k] for k in want} == want
    record = json.loads((out / "expert.json").read_text())
    assert {k: record["train_config"]["trpo"][k] for k in want} == want


def test_resume_refuses_settings_it_would_drop(tmp_path, capsys):
    """``--resume`` continues a run with its own config.json: a TRPO or size override given
    beside it would be dropped silently, so it is refused in one line naming the flags,
    before the run folder is read."""
    code = main(["train", "--env", "cartpole", "--resume", str(tmp_path / "run"),
                 "--entropy-coef", "-0.03", "--max-kl", "0.02", "--out", str(tmp_path / "x")])  # fmt: skip
    assert code != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "--max-kl, --entropy-coef cannot change them" in err and "--continue-from" in err
    assert not (tmp_path / "x").exists()

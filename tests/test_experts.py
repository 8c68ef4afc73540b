"""The shipped experts: they load, score what their record says, and their demos fit."""

import numpy as np
import pytest
from _scripts import load_script

from gmmil_jax import data, envs
from gmmil_jax.experts import (
    ExpertError,
    evaluate_act,
    expert_dir,
    generate_demos,
    load_demos,
    load_expert,
    normalized_score,
    shipped,
)

# What issue 2 asks of the experts, on the true task reward.
MIN_RETURN = {"cartpole": 195.0, "acrobot": -80.0, "mountaincar": -110.0}


def test_all_classic_experts_are_shipped():
    assert set(MIN_RETURN) <= set(shipped())


@pytest.mark.parametrize("task", sorted(MIN_RETURN))
def test_expert_scores_its_record(task):
    expert = load_expert(task)
    info = expert.info
    assert info["eval_return"]["mean"] >= MIN_RETURN[task]
    assert info["random_return"]["mean"] < info["eval_return"]["mean"]
    # a fresh evaluation (other seed) agrees with the record within sampling error
    returns = evaluate_act(task, expert.act_fn(False), 50, seed=123)
    se = max(info["eval_return"]["std"], returns.std()) / np.sqrt(50)
    assert abs(returns.mean() - info["eval_return"]["mean"]) < 4 * se + 1.0
    assert returns.mean() >= MIN_RETURN[task] - 3.0
    assert normalized_score(task, info["eval_return"]["mean"]) == pytest.approx(1.0)
    assert normalized_score(task, info["random_return"]["mean"]) == pytest.approx(0.0)


@pytest.mark.parametrize("task", sorted(MIN_RETURN))
def test_shipped_demos(task):
    demos = load_demos(task)
    spec = envs.spec(task)
    assert demos.num_trajectories >= 10
    assert demos.metadata["task"] == task and demos.metadata["sampling"] == "stochastic"
    assert demos.obs.shape[1:] == (spec.max_episode_steps, spec.obs_dim)
    # the recorded returns are the demos' own (cartpole/mountaincar: ±1 per step)
    if task == "cartpole":
        np.testing.assert_array_equal(demos.returns, demos.lengths)
    if task == "mountaincar":
        np.testing.assert_array_equal(demos.returns, -demos.lengths)
    assert demos.returns.mean() >= MIN_RETURN[task] - 5.0


def test_demos_are_reproducible_from_the_expert():
    expert = load_expert("cartpole")
    a = generate_demos(expert, 4, seed=7)
    b = generate_demos(expert, 4, seed=7)
    np.testing.assert_array_equal(a.obs, b.obs)
    np.testing.assert_array_equal(a.actions, b.actions)


def test_recorded_demos_come_from_the_c_engine_on_an_accelerator_and_mjx_if_it_fails(
    monkeypatch, capsys
):
    """``record_shipped_demos`` asks for MuJoCo's C engine where the platform's own choice
    is MJX (an accelerator: faked here), falls back to MJX in one line should the engine
    fail, and leaves the classic tasks (and a CPU platform) on ``auto``."""
    import gmmil_jax.experts as experts_module

    calls = []

    def fake(expert, n, seed, backend="auto"):
        calls.append((expert.task, backend))
        return f"demos on {backend}"

    monkeypatch.setattr(experts_module, "generate_demos", fake)
    hopper = experts_module.Expert("hopper", None, None, None, {})
    monkeypatch.setattr(experts_module, "resolve_backend", lambda b: "mujoco")  # a CPU
    assert experts_module.record_shipped_demos(hopper, 2, 0) == "demos on auto"
    monkeypatch.setattr(experts_module, "resolve_backend", lambda b: "mjx")  # an accelerator
    assert experts_module.record_shipped_demos(hopper, 2, 0) == "demos on mujoco"
    cartpole = experts_module.Expert("cartpole", None, None, None, {})
    assert experts_module.record_shipped_demos(cartpole, 2, 0) == "demos on auto"

    def failing(expert, n, seed, backend="auto"):
        calls.append((expert.task, backend))
        if backend == "mujoco":
            raise RuntimeError("no engine")
        return f"demos on {backend}"

    monkeypatch.setattr(experts_module, "generate_demos", failing)
    calls.clear()
    assert experts_module.record_shipped_demos(hopper, 2, 0) == "demos on auto"
    assert calls == [("hopper", "mujoco"), ("hopper", "auto")]
    out = capsys.readouterr().out
    assert "C engine could not record hopper's demonstrations" in out and "no engine" in out


def test_generate_demos_on_the_c_engine_is_the_cpus_auto():
    """On a CPU ``auto`` is the C engine: asking for it by name records the same set."""
    expert = load_expert("hopper")
    a = generate_demos(expert, 2, seed=3)
    b = generate_demos(expert, 2, seed=3, backend="mujoco")
    np.testing.assert_array_equal(a.obs, b.obs)
    np.testing.assert_array_equal(a.returns, b.returns)


def test_missing_expert_is_a_clear_error(tmp_path):
    with pytest.raises(ExpertError, match="no expert for 'cartpole'.*experts train"):
        load_expert("cartpole", root=tmp_path)
    with pytest.raises(ExpertError, match="no demonstrations"):
        load_demos("cartpole", root=tmp_path)
    with pytest.raises(data.DatasetError, match="asked for 999"):
        load_demos("cartpole", 999)


def _expert_without_demos(tmp_path, task):
    import shutil

    from gmmil_jax.experts import expert_dir

    folder = tmp_path / "experts" / task
    shutil.copytree(expert_dir(task), folder, ignore=shutil.ignore_patterns("demos.npz"))
    return tmp_path / "experts", folder


def test_unshipped_demos_are_regenerated_from_the_record_and_cached(tmp_path, monkeypatch):
    import gmmil_jax.experts as ex

    monkeypatch.setenv("GMMIL_CACHE", str(tmp_path / "cache"))
    root, _ = _expert_without_demos(tmp_path, "acrobot")
    shipped_demos = load_demos("acrobot")
    regenerated = load_demos("acrobot", root=root)
    rec = load_expert("acrobot").info["demos"]
    assert regenerated.num_trajectories == rec["num_trajectories"] == shipped_demos.num_trajectories
    assert regenerated.metadata["seed"] == rec["seed"]
    assert abs(regenerated.returns.mean() - rec["return_mean"]) < 4 * rec["return_std"] / 5 + 0.1
    cached = list((tmp_path / "cache" / "demos").glob("acrobot-*.npz"))
    assert len(cached) == 1
    # a second load reads the cache instead of rolling out again
    monkeypatch.setattr(ex, "generate_demos", lambda *a: pytest.fail("regenerated twice"))
    again = load_demos("acrobot", 3, root=root)
    np.testing.assert_array_equal(again.obs, regenerated.obs[:3])


def test_a_retrained_expert_does_not_read_the_old_experts_cached_demos(tmp_path, monkeypatch):
    """The cache is keyed by the record: a new expert.json (another expert's returns) rolls
    out again instead of handing back the previous expert's set."""
    import json

    import gmmil_jax.experts as ex

    monkeypatch.setenv("GMMIL_CACHE", str(tmp_path / "cache"))
    root, folder = _expert_without_demos(tmp_path, "acrobot")
    load_demos("acrobot", root=root)
    rec = json.loads((folder / "expert.json").read_text())
    rec["demos"]["return_std"] *= 1.5  # as a retrained expert records another set
    (folder / "expert.json").write_text(json.dumps(rec))
    calls = []
    real = ex.generate_demos
    monkeypatch.setattr(ex, "generate_demos", lambda *a: calls.append(a) or real(*a))
    load_demos("acrobot", root=root)
    assert len(calls) == 1
    assert len(list((tmp_path / "cache" / "demos").glob("acrobot-*.npz"))) == 2


def test_regenerated_demos_that_disagree_with_the_record_are_refused(tmp_path, monkeypatch):
    import json

    monkeypatch.setenv("GMMIL_CACHE", str(tmp_path / "cache"))
    root, folder = _expert_without_demos(tmp_path, "mountaincar")
    rec = json.loads((folder / "expert.json").read_text())
    rec["demos"]["return_mean"] = -190.0  # as if the expert or task had changed
    (folder / "expert.json").write_text(json.dumps(rec))
    with pytest.raises(ExpertError, match="recorded set -190.0.*changed"):
        load_demos("mountaincar", root=root)
    assert not list((tmp_path / "cache").rglob("*.npz"))  # nothing wrong is cached


MUJOCO = ("reacher", "halfcheetah", "hopper", "walker2d", "ant", "humanoid")
MIN_DEMOS = {"humanoid": 240}


@pytest.mark.parametrize("task", MUJOCO)
def test_mujoco_expert_record_and_demos(task):
    if task not in shipped():
        pytest.skip(f"no {task} expert shipped yet (benchmarks/cpu_experts.sh or gpu_queue.sh)")
    import jax

    expert = load_expert(task)
    info, spec = expert.info, envs.spec(task)
    assert info["physics_profile"] == "faithful"
    assert info["eval_return"]["mean"] > info["random_return"]["mean"]
    assert info["eval_return"]["episodes"] >= 50 and info["random_return"]["episodes"] >= 100
    # trained on a GPU (MJX) or on a CPU, where the 'auto' backend is MuJoCo's C engine
    device = info["environment"]["device"]
    assert device.startswith(("gpu", "cpu"))
    if device.startswith("cpu"):
        assert info["train_config"].get("backend", "auto") in ("auto", "mujoco")
    rec = info["demos"]
    assert rec["num_trajectories"] >= MIN_DEMOS.get(task, 25)
    # the policy acts on the task's observations
    env = envs.make(task, num_envs=2)
    state = env.reset(jax.random.PRNGKey(0))
    action = expert.act_fn(True)(jax.random.PRNGKey(1), state.obs)
    assert action.shape == (2, spec.action_dim)
    shipped_file = expert_dir(task) / "demos.npz"
    if shipped_file.is_file():  # small enough to ship: it is the recorded set
        demos = data.load(shipped_file, spec)
        assert demos.num_trajectories == rec["num_trajectories"]
        assert demos.returns.mean() == pytest.approx(rec["return_mean"], rel=1e-5)
        assert demos.obs.shape[1:] == (spec.max_episode_steps, spec.obs_dim)


def test_expert_targets_agree_with_the_published_experts_and_the_queue():
    """0.9 × GAIL's released expert return (figure_data's transcription of
    published_results.md), reacher -4.5; the accelerator queue trains to the same ones."""
    from gmmil_jax.experts import expert_target

    published = load_script("experiments/figure_data.py").PUBLISHED
    queue = load_script("benchmarks/gpu_queue_profiles.py").TARGETS
    for task in ("hopper", "walker2d", "halfcheetah", "ant", "humanoid"):
        assert expert_target(task) == pytest.approx(0.9 * published[task]["expert"], rel=1e-6)
        assert queue[task] == pytest.approx(expert_target(task), rel=1e-12)
    assert expert_target("reacher") == queue["reacher"] == -4.5
    assert expert_target("cartpole") is None


def test_an_expert_short_of_its_target_warns_in_one_line(tmp_path):
    import dataclasses
    import json

    from gmmil_jax.config import preset
    from gmmil_jax.experts import expert_warning

    folder = tmp_path / "humanoid"
    folder.mkdir()
    record = dict(eval_return=dict(mean=229.6, std=64.7), random_return=dict(mean=120.4, std=34.3))
    (folder / "expert.json").write_text(json.dumps(record))
    base = preset("humanoid", algo="gmmil")
    warning = expert_warning(base, tmp_path)
    assert warning and "\n" not in warning
    assert "229.6" in warning and "8,617.9" in warning and "9,575" in warning
    assert "0.01 of the way" in warning  # (229.6 − 120.4) / (8,617.9 − 120.4)
    # an imitation of one's own dataset, or training on the true reward: no warning
    assert expert_warning(dataclasses.replace(base, demos="mine.npz"), tmp_path) is None
    assert expert_warning(preset("humanoid", algo="true-reward"), tmp_path) is None
    # at the target, a classic task (no target), no record, an unreadable record: none
    record["eval_return"]["mean"] = 8700.0
    (folder / "expert.json").write_text(json.dumps(record))
    assert expert_warning(base, tmp_path) is None
    assert expert_warning(preset("cartpole", algo="gmmil"), tmp_path) is None
    assert expert_warning(preset("hopper", algo="gmmil"), tmp_path) is None
    (folder / "expert.json").write_text("{")
    assert expert_warning(base, tmp_path) is None

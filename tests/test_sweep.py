"""experiments/sweep.py: algorithm variants, plateau stopping, and resuming a cut sweep."""

import json
import subprocess
import sys

import numpy as np
import pytest
from _scripts import load_script

from gmmil_jax import runs
from gmmil_jax.config import preset

sweep = load_script("experiments/sweep.py")


def test_variants_map_to_the_papers_settings():
    algo, over = sweep.algo_settings("gail-ent")
    assert preset("hopper", algo=algo, **over).trpo.entropy_coef == 1e-3
    algo, over = sweep.algo_settings("gail-is")
    assert preset("hopper", algo=algo, **over).updates_per_batch == 5
    algo, over = sweep.algo_settings("gail-lr0.003")
    assert algo == "gail" and preset("hopper", algo=algo, **over).gail.lr == 0.003
    assert sweep.algo_settings("gmmil") == ("gmmil", {})
    for bad in ("gial", "gail-lr", "gail-lr-1", "gail-lrfast"):
        with pytest.raises(SystemExit, match=f"unknown algorithm '{bad}'"):
            sweep.algo_settings(bad)


def test_plateau_needs_every_run_flat_over_the_window():
    flat = np.array([[0.5, 0.9, 0.91, 0.9], [0.2, 0.95, 0.96, 0.95]])
    assert sweep.plateaued(flat, 3, 0.02)
    assert not sweep.plateaued(flat, 4, 0.02)  # the first evaluation is in the window
    one_moving = flat.copy()
    one_moving[1, -1] = 0.8
    assert not sweep.plateaued(one_moving, 3, 0.02)
    assert not sweep.plateaued(flat[:, :2], 3, 1.0)  # too few evaluations yet
    assert not sweep.plateaued(flat, 0, 1.0)


def _run(monkeypatch, out, *extra, commit_state="clean"):
    argv = [
        "sweep.py", "--task", "cartpole", "--algos", "gmmil", "--sizes", "1", "4",
        "--seeds", "1", "--iterations", "4", "--chunk-size", "2", "--out", str(out),
        "--config", "num_envs=8", "rollout_length=25", "eval_episodes=4", *extra,
    ]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    # the working tree the tests run in is rarely clean: say which state to see
    info = {**runs.environment_info(), "commit_state": commit_state}
    monkeypatch.setattr(sweep, "environment_info", lambda: info)
    sweep.main()
    return json.loads((out / "cartpole.json").read_text())


def test_a_cut_sweep_resumes_to_the_uninterrupted_result(tmp_path, monkeypatch):
    whole = _run(monkeypatch, tmp_path / "whole")["algorithms"]["gmmil"]
    assert whole["complete"] and whole["iterations_done"] == 4

    ckpt = tmp_path / "ckpt"
    cut = _run(
        monkeypatch, tmp_path / "cut", "--checkpoint-dir", str(ckpt), "--max-minutes", "1e-4"
    )
    part = cut["algorithms"]["gmmil"]
    assert not part["complete"] and part["iterations_done"] == 2
    resumed = _run(monkeypatch, tmp_path / "cut", "--checkpoint-dir", str(ckpt))
    done = resumed["algorithms"]["gmmil"]
    assert done["complete"] and done["iterations_done"] == 4
    np.testing.assert_allclose(done["eval_curve"], whole["eval_curve"], rtol=1e-5)
    np.testing.assert_allclose(
        [r["eval_return"] for r in done["runs"]],
        [r["eval_return"] for r in whole["runs"]],
        rtol=1e-5,
    )
    # a finished algorithm is not run again
    monkeypatch.setattr(sweep, "sweep_trpo", lambda *a, **k: pytest.fail("ran again"))
    _run(monkeypatch, tmp_path / "cut", "--checkpoint-dir", str(ckpt))


def test_a_light_checkpoint_leaves_the_environments_out_and_resumes(tmp_path, monkeypatch):
    """--light-checkpoints: the saved state has no env_state, the sweep resumes from it to
    the end (fresh episodes, so not equal to the uninterrupted run: only its length is)."""
    from gmmil_jax import checkpoints

    ckpt = tmp_path / "ckpt"
    light = ["--checkpoint-dir", str(ckpt), "--light-checkpoints"]
    cut = _run(monkeypatch, tmp_path / "cut", *light, "--max-minutes", "1e-4")
    assert cut["algorithms"]["gmmil"]["iterations_done"] == 2
    saved = json.loads((ckpt / "cartpole-gmmil" / "curves.json").read_text())
    assert saved["light"] is True
    stored = checkpoints.restore(
        ckpt / "cartpole-gmmil" / "state", {"iteration": np.zeros(2, np.int32)}, partial=True
    )[1]
    assert np.asarray(stored["iteration"]).tolist() == [2, 2]
    (metadata,) = (ckpt / "cartpole-gmmil" / "state").glob("*/default/_METADATA")
    assert "policy_params" in metadata.read_text() and "env_state" not in metadata.read_text()
    done = _run(monkeypatch, tmp_path / "cut", *light)["algorithms"]["gmmil"]
    assert done["complete"] and done["iterations_done"] == 4
    assert len(done["eval_curve"][0]) == 2 and np.all(np.isfinite(done["eval_curve"]))


def test_a_sweep_records_both_evaluations_and_its_commit(tmp_path, monkeypatch):
    entry = _run(monkeypatch, tmp_path / "both")["algorithms"]["gmmil"]
    assert entry["commit_state"] == "clean" and entry["commit"]
    for run in entry["runs"]:
        assert np.isfinite(run["eval_return_deterministic"])
        assert np.isfinite(run["normalized_deterministic"])
    assert set(entry["table_deterministic"]) == set(entry["table"]) == {"1", "4"}
    assert np.shape(entry["eval_curve_deterministic"]) == np.shape(entry["eval_curve"])
    assert "policy_std_curve" not in entry  # cartpole: a categorical policy


def test_a_dirty_tree_is_refused_without_allow_dirty(tmp_path, monkeypatch):
    with pytest.raises(SystemExit, match="allow-dirty"):
        _run(monkeypatch, tmp_path / "refused", commit_state="dirty")
    assert not (tmp_path / "refused" / "cartpole.json").exists()
    entry = _run(monkeypatch, tmp_path / "allowed", "--allow-dirty", commit_state="dirty")
    assert entry["algorithms"]["gmmil"]["commit_state"] == "dirty"
    assert entry["environment"]["commit_state"] == "dirty"


def test_a_runs_last_record_keeps_the_code_state_of_its_start(monkeypatch):
    """A long run's summary.json is written hours after its config.json; another job
    writing into the checkout meanwhile (humanoid's stretch replacing its expert files under
    ``gmmil_jax/``) made the end record say 'dirty' of code that ran clean (walker2d's
    expert, session 12)."""
    states = iter(["clean", "dirty"])
    monkeypatch.setattr(runs, "commit_state", lambda repo=None: next(states))
    runs.code_version.cache_clear()
    try:
        start, end = runs.environment_info(), runs.environment_info()
    finally:
        runs.code_version.cache_clear()
    assert start["commit_state"] == end["commit_state"] == "clean"
    assert start["commit"] == end["commit"]


def test_commit_state_follows_changes_to_code_paths(tmp_path):
    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    git("config", "user.email", "t@t")
    git("config", "user.name", "t")
    (tmp_path / "gmmil_jax").mkdir()
    (tmp_path / "gmmil_jax" / "a.py").write_text("x = 1\n")
    (tmp_path / "RESULTS.md").write_text("notes\n")
    git("add", ".")
    git("commit", "-q", "-m", "init")
    assert runs.commit_state(tmp_path) == "clean"
    (tmp_path / "RESULTS.md").write_text("edited notes\n")  # not code: still clean
    assert runs.commit_state(tmp_path) == "clean"
    (tmp_path / "gmmil_jax" / "a.py").write_text("x = 2\n")
    assert runs.commit_state(tmp_path) == "dirty"
    git("commit", "-q", "-am", "two")
    (tmp_path / "gmmil_jax" / "new.py").write_text("")  # an untracked module counts too
    assert runs.commit_state(tmp_path) == "dirty"


def test_the_witness_probe_reads_a_sweeps_checkpoint(tmp_path, monkeypatch):
    """experiments/witness_probe.py on a cut cartpole sweep: it restores the checkpoint the
    sweep stopped at, and over the whole batch the expert's pairs are paid exactly MMD more
    than the policy's own (E_x c(x) − E_y c(y) = MMD²/MMD), whatever the shift."""
    probe = load_script("experiments/witness_probe.py")
    ckpt = tmp_path / "ckpt"
    _run(monkeypatch, tmp_path / "cut", "--checkpoint-dir", str(ckpt), "--max-minutes", "1e-4")
    argv = ["--sweep", str(tmp_path / "cut" / "cartpole.json"), "--checkpoint-dir", str(ckpt),
            "--run", "1", "--probe-pairs", str(8 * 25), "--groups", "x:0:2", "angle:2:4",
            "--out", str(tmp_path / "probe.json")]  # fmt: skip
    report = probe.main(argv)
    assert report["iteration"] == 2 and report["run"] == {"num_trajs": 4, "seed": 0}
    rewards = {row["actions"]: row["reward"] for row in report["rewards"]}
    assert set(rewards) == {"sampled", "expert's pairs"}  # discrete: no scaled modes
    gap = rewards["expert's pairs"] - rewards["sampled"]
    assert abs(gap - np.sqrt(report["mmd2"])) <= 1e-4 * max(1.0, gap)
    assert set(report["distance_policy_expert"]) == {"x", "angle", "action"}
    assert json.loads((tmp_path / "probe.json").read_text())["mmd2"] == report["mmd2"]
    with pytest.raises(SystemExit, match="name:start:stop"):
        probe.main([*argv[:4], "--groups", "x:0"])
    with pytest.raises(SystemExit, match="no 'gail' entry"):
        probe.main([*argv[:4], "--algo", "gail"])


def test_group_distances_match_brute_force():
    probe = load_script("experiments/witness_probe.py")
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(13, 6)), rng.normal(size=(9, 6))
    groups = {"a": slice(0, 2), "b": slice(2, 6)}
    got = probe.group_distances(x, y, groups)
    for name, cols in groups.items():
        ref = np.mean(np.sum((x[:, None, cols] - y[None, :, cols]) ** 2, -1))
        np.testing.assert_allclose(got[name], ref, rtol=1e-10)


def test_policy_std_is_each_runs_mean_sigma_and_none_for_categorical():
    """``policy_std`` of a vmapped Gaussian policy (2 runs, 3 action dimensions) is the mean
    over dimensions of exp(log_std), by hand; a categorical policy has none."""
    import jax

    from gmmil_jax.networks import make_policy

    sweep_runs = load_script("experiments/sweep_runs.py")
    keys = jax.random.split(jax.random.key(0), 2)
    params = jax.vmap(make_policy(5, 3, False, (8,)).init)(keys)
    log_std = np.array([[0.0, -1.0, 0.5], [-2.0, -2.0, -2.0]])
    flat = jax.tree_util.tree_leaves_with_path(params)
    (path,) = [p for p, _ in flat if getattr(p[-1], "key", None) == "log_std"]

    def put(p, leaf):
        return log_std if p == path else leaf

    params = jax.tree_util.tree_map_with_path(put, params)
    np.testing.assert_allclose(
        sweep_runs.policy_std(params), np.exp(log_std).mean(axis=1), rtol=1e-6
    )
    categorical = jax.vmap(make_policy(5, 2, True, (8,)).init)(keys)
    assert sweep_runs.policy_std(categorical) is None


def test_std_curve_pads_evaluations_made_before_it_was_recorded():
    sweep_runs = load_script("experiments/sweep_runs.py")
    curves = dict(eval_return=[np.zeros(2)] * 3, policy_std=[np.array([0.5, 0.4])])
    curve = sweep_runs.std_curve(curves)
    assert curve.shape == (2, 3) and np.isnan(curve[:, :2]).all()
    np.testing.assert_array_equal(curve[:, 2], [0.5, 0.4])
    assert sweep_runs.std_curve(dict(eval_return=[np.zeros(2)], policy_std=[])) is None
    assert sweep.json_rows(curve)[0] == [None, None, 0.5]


@pytest.mark.slow
def test_a_gaussian_sweep_records_its_policy_std_and_resumes_it(tmp_path, monkeypatch):
    """reacher (a Gaussian policy, MuJoCo's C engine), 4 iterations in chunks of 2, cut
    after the first chunk and resumed: ``policy_std_curve`` has a σ per run and evaluation,
    near the initial σ = 1, its first column the one the cut saved in ``curves.json``."""
    out, ckpt = tmp_path / "out", tmp_path / "ckpt"
    argv = [
        "sweep.py", "--task", "reacher", "--algos", "gmmil", "--sizes", "1", "--seeds", "2",
        "--iterations", "4", "--chunk-size", "2", "--out", str(out), "--checkpoint-dir", str(ckpt),
        "--config", "num_envs=4", "rollout_length=25", "eval_episodes=2",
    ]  # fmt: skip
    info = {**runs.environment_info(), "commit_state": "clean"}
    monkeypatch.setattr(sweep, "environment_info", lambda: info)
    monkeypatch.setattr(sys, "argv", [*argv, "--max-minutes", "1e-4"])
    sweep.main()
    saved = json.loads((ckpt / "reacher-gmmil" / "curves.json").read_text())["curves"]
    assert np.shape(saved["policy_std"]) == (1, 2)
    monkeypatch.setattr(sys, "argv", argv)
    sweep.main()
    done = json.loads((out / "reacher.json").read_text())["algorithms"]["gmmil"]
    std = np.array(done["policy_std_curve"], dtype=float)
    assert done["complete"] and std.shape == (2, 2) and np.all((std > 0.5) & (std < 1.5))
    np.testing.assert_allclose(std[:, 0], saved["policy_std"][0], rtol=1e-6)


def test_metric_curve_pads_chunks_made_before_it_was_recorded():
    sweep_runs = load_script("experiments/sweep_runs.py")
    curves = dict(train_return=[np.zeros((2, 3)), np.zeros((2, 2))])
    curves["disc_accuracy"] = [np.ones((2, 2))]  # recorded from the second chunk on
    curve = sweep_runs.metric_curve(curves, "disc_accuracy")
    assert curve.shape == (2, 5) and np.isnan(curve[:, :3]).all() and (curve[:, 3:] == 1).all()
    assert sweep_runs.metric_curve(curves, "mmd2") is None


def test_a_gail_sweep_records_its_discriminator_and_resumes_it(tmp_path, monkeypatch):
    """GAIL's discriminator loss and accuracy per run and iteration in the sweep's JSON;
    a sweep cut with curves saved before they were kept resumes with None for that chunk."""
    ckpt = tmp_path / "ckpt"
    gail = ["--algos", "gail", "--checkpoint-dir", str(ckpt)]
    _run(monkeypatch, tmp_path / "out", *gail, "--max-minutes", "1e-4")
    saved_path = ckpt / "cartpole-gail" / "curves.json"
    saved = json.loads(saved_path.read_text())
    assert np.shape(saved["curves"]["disc_accuracy"]) == (1, 2, 2)  # [chunks, R, K]
    for name in ("disc_accuracy", "disc_loss"):  # as a sweep of an older version saved it
        del saved["curves"][name]
    saved_path.write_text(json.dumps(saved))
    entry = _run(monkeypatch, tmp_path / "out", *gail)["algorithms"]["gail"]
    assert entry["complete"] and "mmd2_curve" not in entry
    for name in ("disc_accuracy_curve", "disc_loss_curve"):
        curve = np.array(entry[name], dtype=float)  # None → NaN
        assert curve.shape == (2, 4), name
        assert np.isnan(curve[:, :2]).all() and np.isfinite(curve[:, 2:]).all(), name
    acc = np.array(entry["disc_accuracy_curve"], dtype=float)[:, 2:]
    assert ((acc >= 0) & (acc <= 1)).all()
    assert (np.array(entry["disc_loss_curve"], dtype=float)[:, 2:] > 0).all()


def test_mode_curve_pads_evaluations_made_before_the_mode_was_scored():
    sweep_runs = load_script("experiments/sweep_runs.py")
    curves = dict(eval_return=[np.zeros(2), np.zeros(2), np.zeros(2)])
    curves["eval_return_deterministic"] = [np.ones(2)]  # scored from the third evaluation on
    curve = sweep_runs.mode_curve(curves)
    assert curve.shape == (2, 3) and np.isnan(curve[:, :2]).all() and (curve[:, 2] == 1).all()
    curves["eval_return_deterministic"] = []  # never scored: all NaN, the same shape
    curve = sweep_runs.mode_curve(curves)
    assert curve.shape == (2, 3) and np.isnan(curve).all()


def test_a_sweep_cut_before_the_mode_was_kept_resumes_with_nan_for_that_evaluation(
    tmp_path, monkeypatch
):
    ckpt = tmp_path / "ckpt"
    _run(monkeypatch, tmp_path / "out", "--checkpoint-dir", str(ckpt), "--max-minutes", "1e-4")
    saved_path = ckpt / "cartpole-gmmil" / "curves.json"
    saved = json.loads(saved_path.read_text())
    del saved["curves"]["eval_return_deterministic"]  # as a sweep of an older version saved it
    saved_path.write_text(json.dumps(saved))
    entry = _run(monkeypatch, tmp_path / "out", "--checkpoint-dir", str(ckpt))["algorithms"]
    mode = np.array(entry["gmmil"]["eval_curve_deterministic"], dtype=float)  # None → NaN
    assert mode.shape == (2, 2)
    assert np.isnan(mode[:, 0]).all() and np.isfinite(mode[:, 1]).all()
    assert np.isfinite(entry["gmmil"]["eval_curve"]).all()

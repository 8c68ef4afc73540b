"""The compiled trainer: one trace, determinism, resume, divergence, learning."""

import dataclasses
import json
import time

import jax
import numpy as np
import pytest

from gmmil_jax import costs
from gmmil_jax.config import preset
from gmmil_jax.loop import TrainingDivergedError, train
from gmmil_jax.trainer import Trainer, chunk_length, seed_keys

TINY = dict(
    num_envs=4,
    rollout_length=16,
    chunk_size=2,
    iterations=4,
    eval_episodes=4,
    value={"minibatches": 2, "epochs": 1},
    policy_hidden=(16,),
    value_hidden=(16,),
)


def tiny(task="cartpole", **kw):
    return preset(task, algo="true-reward", **{**TINY, **kw})


def test_chunk_compiles_once_across_chunks():
    config = tiny(num_seeds=2)
    trainer = Trainer(config)
    state = trainer.init(seed_keys(config))
    for _ in range(3):
        state, metrics = trainer.chunk(state)
    jax.block_until_ready(metrics)
    assert trainer.num_traces == 1
    assert metrics["kl"].shape == (2, config.chunk_size)
    assert np.asarray(state.iteration).tolist() == [6, 6]


def test_chunk_and_evaluation_compile_side_by_side_into_jits_programs(monkeypatch):
    """``compile_chunk_and_evaluation``: the evaluation compiled in a second thread gives
    ``jax.jit``'s numbers (and the chunk its metrics); a failure there is raised in the
    caller's thread once both have stopped, not lost with the thread."""
    import threading

    from gmmil_jax.loop import core

    config = tiny(num_seeds=2)
    trainer = Trainer(config)
    state = trainer.init(seed_keys(config))
    keys = jax.vmap(lambda k: jax.random.fold_in(k, 5))(seed_keys(config))
    real = trainer.evaluate_modes
    threads, fail = [], []

    class Spy:  # trainer.evaluate_modes as the loop sees it, noting where it is lowered
        def lower(self, *args):
            threads.append(threading.current_thread().name)
            if fail:
                raise RuntimeError("evaluation cannot lower")
            return real.lower(*args)

    monkeypatch.setattr(trainer, "evaluate_modes", Spy())
    chunk, evaluate = core.compile_chunk_and_evaluation(trainer, state, keys)
    assert threads == ["compile-evaluation"]
    for got, want in zip(evaluate(state, keys), real(state, keys)):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    reference = jax.jit(jax.vmap(trainer.chunk_one))(state)[1]
    metrics = chunk(state)[1]  # donates state: last
    for name in reference:
        np.testing.assert_array_equal(np.asarray(metrics[name]), np.asarray(reference[name]))
    fail.append(True)
    with pytest.raises(RuntimeError, match="cannot lower"):
        core.compile_chunk_and_evaluation(trainer, trainer.init(seed_keys(config)), keys)


def test_chunk_compiled_ahead_of_init_runs_the_loop_of_one_compiled_after(monkeypatch):
    """``compile_ahead``: the chunk and the evaluation compiled from ``state_shapes`` while
    init runs give ``run_chunks``'s numbers compiled after init; a state they do not fit
    (another run count, a restored host copy's dtypes) is compiled for afresh, and an
    error in the background thread is raised by ``result``, not lost with the thread."""
    from gmmil_jax.loop import compile_ahead, run_chunks, to_host

    config = tiny(num_seeds=2)
    keys = seed_keys(config)

    def folded(keys):
        return lambda c, it: jax.vmap(lambda k: jax.random.fold_in(k, it))(keys)

    def shapes(tree):
        return jax.tree.map(lambda x: (np.shape(x), np.dtype(x.dtype)), tree)

    eval_keys = folded(keys)
    trainer = Trainer(config)
    ahead = compile_ahead(trainer, keys, None, eval_keys)
    state = trainer.init(keys)
    assert shapes(ahead.shapes) == shapes(state)
    assert ahead.fits(state) and ahead.fits(to_host(state))
    three = jax.tree.map(lambda x: np.concatenate([x, x[:1]]), to_host(state))
    wide = state.replace(iteration=np.zeros(2, np.int16))
    assert not ahead.fits(three) and not ahead.fits(wide)
    got = run_chunks(trainer, state, eval_keys=eval_keys, programs=ahead)

    plain = Trainer(config)
    want = run_chunks(plain, plain.init(keys), eval_keys=eval_keys)
    for a, b in zip(*(jax.tree.leaves(r.state.policy_params) for r in (got, want))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(got.eval_returns, want.eval_returns)
    np.testing.assert_array_equal(got.eval_returns_deterministic, want.eval_returns_deterministic)

    lines, other = [], tiny(num_seeds=3)
    two_runs = compile_ahead(Trainer(config), keys, None, eval_keys)
    three_runs = Trainer(other)
    state = three_runs.init(seed_keys(other))
    loop = run_chunks(
        three_runs, state, eval_keys=folded(seed_keys(other)), programs=two_runs, log=lines.append
    )
    assert loop.eval_returns.shape[0] == 3
    assert any("compiling again" in ln for ln in lines)

    broken = Trainer(config)

    class Refuses:
        def lower(self, *args):
            raise RuntimeError("chunk cannot lower")

    monkeypatch.setattr(broken, "chunk", Refuses())
    with pytest.raises(RuntimeError, match="cannot lower"):
        compile_ahead(broken, keys, None, eval_keys).result()


def test_same_seed_same_metrics_and_seeds_differ():
    config = tiny(num_seeds=2)
    out = []
    for _ in range(2):
        trainer = Trainer(config)
        state = trainer.init(seed_keys(config))
        state, metrics = trainer.chunk(state)
        out.append(jax.tree.map(np.asarray, metrics))
    for name in out[0]:
        np.testing.assert_array_equal(out[0][name], out[1][name], err_msg=name)
    # the two vmapped runs are different seeds, not copies
    assert not np.allclose(out[0]["improvement"][0], out[0]["improvement"][1])


def test_chunk_length_divides_iterations():
    assert chunk_length(300, 25) == 25
    assert chunk_length(30, 25) == 15
    assert chunk_length(7, 25) == 7
    assert chunk_length(13, 5) == 1


def _rows(path):
    return [json.loads(line) for line in (path / "metrics.jsonl").read_text().splitlines()]


def test_killed_and_resumed_run_matches_uninterrupted(tmp_path):
    config = tiny(iterations=6, num_seeds=2, run_dir=str(tmp_path))
    full = train(preset_replace(config, name="full"), log=lambda s: None)
    train(preset_replace(config, name="cut"), log=lambda s: None, stop_after_chunks=1)
    # a partial row written after the last checkpoint must be dropped on resume
    with (tmp_path / "cut" / "metrics.jsonl").open("a") as f:
        f.write(json.dumps({"iteration": 3, "kl": [9.0, 9.0]}) + "\n")
    resumed = train(config, resume=tmp_path / "cut", log=lambda s: None)
    assert _rows(tmp_path / "full") == _rows(tmp_path / "cut")
    np.testing.assert_array_equal(full.eval_returns, resumed.eval_returns)
    assert resumed.summary["iterations"] == 6


def preset_replace(config, **kw):
    import dataclasses

    return dataclasses.replace(config, **kw)


def test_nan_stops_training_and_keeps_last_checkpoint(tmp_path):
    base = costs.true_reward()

    def poisoned(state, batch, weights=None):
        # NaN rewards from the second iteration on: the value loss goes non-finite
        return batch.reward * jax.numpy.where(state >= 1, jax.numpy.nan, 1.0), {}

    def update(state, batch):
        return state + 1, {}

    cost = costs.CostLearner(base.init, poisoned, update, name="poisoned")
    config = tiny(iterations=4, run_dir=str(tmp_path), name="nan")
    with pytest.raises(
        TrainingDivergedError, match="non-finite .* last good checkpoint \\(iteration 0\\)"
    ):
        train(config, cost=cost, log=lambda s: None)
    assert (tmp_path / "nan" / "checkpoints" / "0").is_dir()


def test_non_finite_advantages_are_a_metric_the_nan_check_names():
    """Value predictions of NaN (as NaN observations would make them) with finite rewards:
    GAE's advantages are NaN, and the check names them, before the value fit's loss and
    parameters that follow from them (issue 17). Finite advantages give max |Â| itself."""
    from gmmil_jax.loop import first_bad_quantity

    config = tiny(iterations=2, num_seeds=2)
    trainer = Trainer(config)
    state = trainer.init(seed_keys(config))
    _, metrics = trainer.chunk(state)
    good = np.asarray(metrics["advantage_abs_max"])
    assert good.shape == (2, 2) and np.all(np.isfinite(good)) and np.all(good >= 1.0)  # std 1

    state = trainer.init(seed_keys(config))
    nan_value = jax.tree.map(lambda x: x * np.nan, state.value.params)
    state = state.replace(value=state.value.replace(params=nan_value))
    state, metrics = trainer.chunk(state)
    metrics = jax.tree.map(np.asarray, metrics)
    assert np.all(np.isnan(metrics["advantage_abs_max"]))
    assert np.all(np.isfinite(metrics["learned_reward"]))
    bad = first_bad_quantity(state, metrics)
    assert bad == (
        "non-finite metric 'advantage_abs_max' (non-finite rewards or value predictions "
        "reached GAE)"
    ), bad


@pytest.mark.slow
def test_trpo_solves_cartpole_on_three_seeds(tmp_path):
    """TRPO on the true reward reaches the 200-step cap on each of 3 seeds (CPU)."""
    config = preset(
        "cartpole",
        algo="true-reward",
        num_seeds=3,
        iterations=30,
        chunk_size=10,
        run_dir=str(tmp_path),
    )
    result = train(config, log=lambda s: None)
    per_seed = result.eval_returns.mean(axis=1)
    assert per_seed.min() >= 195.0, per_seed


def test_ctrl_c_run_resumes_to_the_uninterrupted_result(tmp_path):
    """KeyboardInterrupt after the 2nd chunk's checkpoint: resume equals a run never cut."""
    config = tiny(iterations=6, run_dir=str(tmp_path))
    full = train(preset_replace(config, name="full"), log=lambda s: None)
    lines = []

    def interrupting_log(line):
        lines.append(line)
        if sum(" iter " in x for x in lines) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(preset_replace(config, name="cut"), log=interrupting_log)
    assert "keeps its checkpoint at iteration 4" in lines[-1] and "--resume cut" in lines[-1]
    resumed = train(config, resume=tmp_path / "cut", log=lambda s: None)
    np.testing.assert_array_equal(full.eval_returns, resumed.eval_returns)
    assert _rows(tmp_path / "full") == _rows(tmp_path / "cut")


def test_disk_full_stops_with_one_line_and_keeps_the_last_checkpoint(tmp_path, monkeypatch):
    import errno

    from gmmil_jax import checkpoints
    from gmmil_jax.runs import RunFolderError

    real_save = checkpoints.save

    def save(directory, step, tree, keep=None):
        if step >= 4:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_save(directory, step, tree, keep)

    monkeypatch.setattr(checkpoints, "save", save)
    with pytest.raises(RunFolderError, match="No space left on device.*iteration 2 is kept"):
        train(tiny(iterations=6, run_dir=str(tmp_path), name="r"), log=lambda s: None)
    assert checkpoints.latest_step(tmp_path / "r" / "checkpoints") == 2


def test_progress_line_has_eta_and_tensorboard_events_are_written(tmp_path):
    lines = []
    train(tiny(run_dir=str(tmp_path), name="r"), log=lines.append)
    progress = [x for x in lines if " iter " in x]
    assert progress and all(" ETA " in x for x in progress)
    assert progress[-1].endswith("ETA 0:00")
    events = list((tmp_path / "r" / "tb").glob("events.out.tfevents.*"))
    assert events and events[0].stat().st_size > 0


def test_max_minutes_stops_after_the_chunk_that_passes_it(tmp_path):
    lines = []
    result = train(
        tiny(iterations=8, run_dir=str(tmp_path), name="r", max_minutes=1e-9), log=lines.append
    )
    assert result.summary["iterations"] == 2  # the first chunk, then stop
    assert any("past --max-minutes" in x for x in lines)
    assert result.eval_returns.shape == (1, 4)


def test_stop_by_ends_at_the_last_chunk_boundary_before_the_deadline(tmp_path):
    """A deadline already near stops after the first chunk (whose time sets the estimate);
    a distant one lets all chunks run."""
    lines = []
    config = tiny(iterations=8, run_dir=str(tmp_path))
    near = train(dataclasses.replace(config, name="near"), stop_by=time.time(), log=lines.append)
    assert near.summary["iterations"] == 2
    assert any("past the deadline" in x for x in lines)
    far = train(dataclasses.replace(config, name="far"), stop_by=time.time() + 3600)
    assert far.summary["iterations"] == 8


def test_running_observation_statistics_match_numpy():
    """RunningMoments merged batch by batch equals the mean/var of all batches at once."""
    from gmmil_jax.networks import RunningMoments

    rng = np.random.default_rng(0)
    batches = [rng.normal(3.0, 2.0, size=(n, 5)).astype(np.float32) for n in (7, 1, 40)]
    m = RunningMoments.empty(5)
    for b in batches:
        m = m.update(b)
    allx = np.concatenate(batches).astype(np.float64)
    np.testing.assert_allclose(m.mean, allx.mean(0), rtol=1e-5)
    np.testing.assert_allclose(m.var, allx.var(0), rtol=1e-4)
    assert float(m.count) == len(allx)


def test_running_obs_norm_moves_the_statistics_during_training():
    config = tiny(obs_norm="running")
    trainer = Trainer(config)
    state = trainer.init(seed_keys(config))
    before = np.asarray(state.obs_moments.count)
    state, _ = trainer.chunk(state)
    after = np.asarray(state.obs_moments.count)
    np.testing.assert_array_equal(after - before, 2 * config.batch_size)
    np.testing.assert_allclose(state.obs_stats.std, np.sqrt(state.obs_moments.var), rtol=1e-6)


def test_running_obs_norm_of_imitation_starts_from_the_expert_and_moves():
    """Issue 15.7, the released GAIL code: the policy's standardiser is seeded with the expert
    data (count Σw, its weighted mean and variance), then every policy batch is merged in."""
    from gmmil_jax.config import validate
    from gmmil_jax.experts import expert_data_for

    config = preset("cartpole", algo="gmmil", obs_norm="running", num_trajs=4, **TINY)
    expert = expert_data_for(config)
    trainer = Trainer(config)
    state = trainer.init(seed_keys(config), expert)
    w = np.asarray(expert.weights[0], np.float64)
    x = np.asarray(expert.obs[0], np.float64)
    mean = (w[:, None] * x).sum(0) / w.sum()
    var = (w[:, None] * (x - mean) ** 2).sum(0) / w.sum()
    np.testing.assert_allclose(state.obs_moments.count[0], w.sum())
    np.testing.assert_allclose(state.obs_moments.mean[0], mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(state.obs_moments.var[0], var, rtol=1e-4, atol=1e-6)
    state, _ = trainer.chunk(state)
    np.testing.assert_allclose(
        state.obs_moments.count[0], w.sum() + config.chunk_size * config.batch_size
    )
    with pytest.raises(ValueError, match="bc trains on the expert data only"):
        validate(preset("cartpole", algo="bc", obs_norm="running"))


# ----------------------------------------------------------------------------- issue 15


def _spy_zero_cost():
    """A cost learner whose reward is 0; its metric is the batch's mean log π(a|s)."""
    import jax.numpy as jnp

    def reward(state, batch, weights=None):
        return jnp.zeros_like(batch.reward), dict(spy_logp=jnp.mean(batch.log_prob))

    return dataclasses.replace(costs.true_reward(), reward=reward, name="spy")


@pytest.mark.parametrize("mode", ["reward", "surrogate"])
def test_causal_entropy_bonus_is_in_the_reward_before_gae(mode):
    """Released GAIL (``ImitationOptimizer.step``): rcurr += −policy_ent_reg · log π(a|s)
    of the sampling policy, before the advantages. With a zero cost the rewards TRPO sees
    are exactly that bonus; the old ``surrogate`` option leaves the rewards at 0."""
    lam = 0.25
    config = tiny(trpo={"entropy_coef": lam, "entropy_bonus": mode})
    trainer = Trainer(config, cost=_spy_zero_cost())
    state = trainer.init(seed_keys(config))
    _, m = trainer.chunk(state)
    m = jax.tree.map(np.asarray, m)
    if mode == "reward":
        ref = -lam * m["spy_logp"]  # −λ · mean log π(a|s) over the batch
        np.testing.assert_allclose(m["learned_reward"], ref, rtol=1e-5)
        np.testing.assert_allclose(m["entropy_bonus"], ref, rtol=1e-5)
        assert (m["learned_reward"] > 0).all()  # −log π > 0 for a stochastic policy
    else:
        np.testing.assert_array_equal(m["learned_reward"], 0.0)


def _np_mlp(layers, x):
    names = sorted(layers, key=lambda s: int(s.split("_")[1]))
    h = np.asarray(x, np.float64)
    for i, name in enumerate(names):
        h = h @ np.asarray(layers[name]["kernel"], np.float64) + np.asarray(layers[name]["bias"])
        h = np.tanh(h) if i < len(names) - 1 else h
    return h


def test_evaluation_records_the_mode_and_samples(tmp_path):
    """Every evaluation scores the policy's mode too (the released pipeline: argmax of a
    Gibbs policy's probabilities, ``sample_actions(deterministic=True)``), recorded in
    metrics.jsonl and summary.json beside the sampled figure."""
    from gmmil_jax.rollout import policy_act_fn

    config = tiny(run_dir=str(tmp_path), name="modes", num_seeds=2)
    result = train(config, log=lambda s: None)
    summary = json.loads((tmp_path / "modes" / "summary.json").read_text())
    for key in ("eval_return_mean", "eval_return_deterministic_mean"):
        assert len(summary[key]) == 2 and np.isfinite(summary[key]).all()
    assert summary["normalized_score_deterministic"] is not None
    rows = [json.loads(x) for x in (tmp_path / "modes" / "metrics.jsonl").read_text().splitlines()]
    assert "eval_return_deterministic" in rows[-1] and "eval_return" in rows[-1]
    np.testing.assert_allclose(
        summary["eval_return_deterministic_mean"], result.eval_returns_deterministic.mean(1)
    )
    # the mode is the argmax of the NumPy logits on standardised observations
    trainer = Trainer(config)
    one = jax.tree.map(lambda x: np.asarray(x)[0], result.state)
    obs = np.random.default_rng(0).normal(size=(64, 4)) * [1.0, 1.0, 0.1, 1.0]
    act = policy_act_fn(trainer.policy, one.policy_params, one.obs_stats, True)
    x = (obs - np.asarray(one.obs_stats.mean)) / np.asarray(one.obs_stats.std)
    ref = np.argmax(_np_mlp(one.policy_params["params"], x), axis=1)
    np.testing.assert_array_equal(np.asarray(act(jax.random.PRNGKey(0), obs)), ref)
    # and the trainer's mode evaluation is the eval_deterministic one
    keys = jax.vmap(lambda k: jax.random.fold_in(k, 3))(seed_keys(config))
    sampled, mode = trainer.evaluate_modes(result.state, keys)
    det = Trainer(dataclasses.replace(config, eval_deterministic=True)).evaluate(result.state, keys)
    np.testing.assert_array_equal(np.asarray(mode), np.asarray(det))
    sampled_only = trainer.evaluate(result.state, keys)
    np.testing.assert_array_equal(np.asarray(sampled), np.asarray(sampled_only))

"""The compiled trainer: one trace, determinism, resume, divergence, learning."""

import json

import jax
import numpy as np
import pytest

from gmmil_jax import costs
from gmmil_jax.config import preset
from gmmil_jax.trainer import (
    Trainer,
    TrainingDivergedError,
    chunk_length,
    seed_keys,
    train,
)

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

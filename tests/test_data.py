"""Demonstration datasets: schema, round trip, validation errors."""

import json

import numpy as np
import pytest

from gmmil_jax import data, envs


def make_demos(n=3, t=200, task="cartpole"):
    spec = envs.spec(task)
    rng = np.random.default_rng(0)
    lengths = np.array([t, t // 2, 7][:n], np.int32)
    obs = rng.normal(size=(n, t, spec.obs_dim)).astype(np.float32)
    actions = rng.integers(0, spec.action_dim, size=(n, t)).astype(np.int32)
    mask = np.arange(t)[None] < lengths[:, None]
    obs[~mask] = 0
    actions[~mask] = 0
    meta = dict(
        schema_version=data.SCHEMA_VERSION,
        task=task,
        task_version="v0",
        num_trajectories=n,
        seed=0,
        expert_return=200.0,
    )
    return data.Demonstrations(obs, actions, lengths, lengths.astype(np.float32), meta)


def test_round_trip(tmp_path):
    d = make_demos()
    data.save(tmp_path / "d.npz", d)
    e = data.load(tmp_path / "d.npz", envs.spec("cartpole"))
    for name in ("obs", "actions", "lengths", "returns"):
        np.testing.assert_array_equal(getattr(d, name), getattr(e, name))
    assert e.metadata == d.metadata
    obs, act = e.pairs()
    assert obs.shape == (200 + 100 + 7, 4) and act.shape == (307,)
    assert e.take(2).num_trajectories == 2 and e.take(2).metadata["num_trajectories"] == 2


def test_dataset_of_another_task(tmp_path):
    data.save(tmp_path / "d.npz", make_demos())
    with pytest.raises(data.DatasetError, match="for task 'cartpole', not 'acrobot'"):
        data.load(tmp_path / "d.npz", envs.spec("acrobot"))


def test_dimension_mismatch(tmp_path):
    d = make_demos()
    meta = dict(d.metadata, task="mountaincar")
    bad = data.Demonstrations(d.obs, d.actions, d.lengths, d.returns, meta)
    with pytest.raises(data.DatasetError, match="4 dimensions, task 'mountaincar' has 2"):
        data.validate(bad, envs.spec("mountaincar"))


def test_truncated_file(tmp_path):
    data.save(tmp_path / "d.npz", make_demos())
    raw = (tmp_path / "d.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(data.DatasetError, match="corrupt"):
        data.load(tmp_path / "cut.npz")


def test_missing_file_and_array(tmp_path):
    with pytest.raises(data.DatasetError, match="no dataset"):
        data.load(tmp_path / "none.npz")
    np.savez(tmp_path / "x.npz", obs=np.zeros((1, 2, 3)))
    with pytest.raises(data.DatasetError, match="lacks the array"):
        data.load(tmp_path / "x.npz")


def test_nan_empty_and_too_many():
    d = make_demos()
    obs = d.obs.copy()
    obs[0, 3, 1] = np.nan
    with pytest.raises(data.DatasetError, match="NaN"):
        data.Demonstrations(obs, d.actions, d.lengths, d.returns, d.metadata)
    with pytest.raises(data.DatasetError, match="no trajectories"):
        data.Demonstrations(
            d.obs[:0],
            d.actions[:0],
            d.lengths[:0],
            d.returns[:0],
            dict(d.metadata, num_trajectories=0),
        )
    with pytest.raises(data.DatasetError, match="asked for 5 trajectories .* has 3"):
        d.take(5)


def test_schema_version_and_action_range(tmp_path):
    d = make_demos()
    with pytest.raises(data.DatasetError, match="schema version 99"):
        data.Demonstrations(
            d.obs, d.actions, d.lengths, d.returns, dict(d.metadata, schema_version=99)
        )
    acts = d.actions.copy()
    acts[0, 0] = 5
    bad = data.Demonstrations(d.obs, acts, d.lengths, d.returns, d.metadata)
    with pytest.raises(data.DatasetError, match="actions outside"):
        data.validate(bad, envs.spec("cartpole"))


def test_no_pickles_in_files(tmp_path):
    data.save(tmp_path / "d.npz", make_demos())
    with np.load(tmp_path / "d.npz", allow_pickle=False) as f:
        assert json.loads(str(f["metadata"]))["task"] == "cartpole"

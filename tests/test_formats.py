"""Foreign demonstration formats: round trips, the conventions of each, clear errors."""

import dataclasses
import importlib.util
import os
import pickle
import subprocess
import sys
import types
from typing import Any

import numpy as np
import pytest

from gmmil_jax import data, envs, experts, formats

HAS_H5PY = importlib.util.find_spec("h5py") is not None
HAS_DATASETS = importlib.util.find_spec("datasets") is not None
needs_h5py = pytest.mark.skipif(not HAS_H5PY, reason="h5py is not installed (pip install h5py)")
needs_datasets = pytest.mark.skipif(
    not HAS_DATASETS, reason="HuggingFace datasets is not installed (pip install datasets)"
)


@pytest.fixture(scope="module")
def cartpole():
    return experts.load_demos("cartpole", num_trajectories=4)


@pytest.fixture(scope="module")
def hopper():
    """Synthetic continuous demonstrations with hopper's sizes (no physics is run)."""
    spec = envs.spec("hopper")
    n, t = 3, spec.max_episode_steps
    lengths = np.array([5, 17, t], np.int32)  # two terminate early, one reaches the limit
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(n, t, spec.obs_dim)).astype(np.float32)
    actions = rng.uniform(-1, 1, size=(n, t, spec.action_dim)).astype(np.float32)
    pad = np.arange(t)[None] >= lengths[:, None]
    obs[pad], actions[pad] = 0, 0
    returns = rng.normal(size=n).astype(np.float32) * 100
    meta = {
        "schema_version": data.SCHEMA_VERSION,
        "task": "hopper",
        "task_version": spec.version,
        "num_trajectories": n,
        "seed": 1,
    }
    return data.Demonstrations(obs, actions, lengths, returns, meta)


@pytest.fixture(params=["cartpole", "hopper"])
def demos(request):
    return request.getfixturevalue(request.param)


def assert_same(d, e):
    for name in ("obs", "actions", "lengths", "returns"):
        np.testing.assert_array_equal(getattr(d, name), getattr(e, name), err_msg=name)
    assert e.actions.dtype == d.actions.dtype and e.task == d.task


def carried(meta):
    """Metadata minus what an import adds."""
    added = ("source_format", "source", "trajectory_ends", "returns_known")
    return {k: v for k, v in meta.items() if k not in added}


def flat_cartpole(path, **arrays):
    """A flat file of 7 cartpole steps: episodes end after steps 2 and 4, 2 steps trail."""
    base = {
        "obs": np.arange(28, dtype=np.float32).reshape(7, 4),
        "acts": np.array([0, 1, 1, 0, 1, 0, 1]),
        "dones": np.array([0, 0, 1, 0, 1, 0, 0], bool),
        "rews": np.ones(7, np.float32),
    }
    base.update(arrays)
    np.savez(path, **{k: v for k, v in base.items() if v is not None})
    return path


# ----------------------------------------------------------------------------- round trips


def test_flat_npz_round_trip(demos, tmp_path):
    path = tmp_path / "flat.npz"
    formats.save(path, demos, "flat-npz")
    with np.load(path) as f:
        m = int(demos.lengths.sum())
        assert f["obs"].shape == (m, demos.obs.shape[2]) and f["dones"].sum() == len(demos.lengths)
        np.testing.assert_allclose(f["rews"].sum(), demos.returns.sum(), rtol=1e-5)
    assert formats.guess_format(path) == "flat-npz"
    back = formats.load(path, demos.task)
    assert_same(demos, back)
    assert carried(back.metadata) == demos.metadata
    assert back.metadata["trajectory_ends"] == formats.trajectory_ends(demos)


def test_flat_npz_splits_at_dones_and_keeps_the_tail(tmp_path):
    infos = np.array([{"x": 1}] * 7, dtype=object)  # pickled: must never be read
    path = flat_cartpole(
        tmp_path / "f.npz",
        acts=None,
        actions=np.array([0, 1, 1, 0, 1, 0, 1]),  # the other common name
        next_obs=np.zeros((7, 4), np.float32),
        infos=infos,
    )
    d = formats.load(path, "cartpole")
    assert d.lengths.tolist() == [3, 2, 2] and d.returns.tolist() == [3, 2, 2]
    np.testing.assert_array_equal(d.obs[1, :2], np.arange(12, 20).reshape(2, 4))
    assert d.metadata["trajectory_ends"] == ["terminated", "terminated", "truncated"]
    assert d.metadata["last_trajectory_incomplete"] is True
    with pytest.warns(UserWarning, match="dropped the last 2 steps"):
        kept = formats.load(path, "cartpole", drop_incomplete=True)
    assert kept.lengths.tolist() == [3, 2] and kept.metadata["dropped_incomplete_steps"] == 2
    formats.save(tmp_path / "kept.npz", kept)  # the metadata it added is plain JSON
    assert data.load(tmp_path / "kept.npz").metadata == kept.metadata


def test_flat_without_rewards_has_unknown_returns(tmp_path):
    d = formats.load(flat_cartpole(tmp_path / "f.npz", rews=None), "cartpole")
    assert np.isnan(d.returns).all() and d.metadata["returns_known"] is False
    assert "mean return unknown" in formats.summary(d)
    assert "rews" not in formats.to_flat(d)
    if HAS_H5PY:  # the format needs rewards: zeros are written, and read back as unknown
        with pytest.warns(UserWarning, match="returns are unknown"):
            formats.save(tmp_path / "m.h5", d)
        assert np.isnan(formats.load(tmp_path / "m.h5", "cartpole").returns).all()


def test_imitation_list_round_trip(demos):
    trajs = formats.to_imitation(demos)
    spec = envs.spec(demos.task)
    for traj, t, end in zip(trajs, demos.lengths, formats.trajectory_ends(demos)):
        assert len(traj) == t and traj.obs.shape == (t + 1, spec.obs_dim)
        np.testing.assert_array_equal(traj.obs[-1], traj.obs[-2])  # the stand-in final obs
        assert traj.terminal == (end == "terminated") and traj.rews.shape == (t,)
    spec = envs.spec(demos.task)
    assert_same(demos, formats.from_imitation(trajs, spec))
    assert_same(demos, formats.from_imitation([vars(t) for t in trajs], spec))  # mappings


def _fake_imitation_classes(monkeypatch):
    """imitation's trajectory classes, registered under their real module for pickling."""

    @dataclasses.dataclass(frozen=True)
    class Trajectory:
        obs: Any
        acts: Any
        infos: Any
        terminal: bool

    @dataclasses.dataclass(frozen=True)
    class TrajectoryWithRew(Trajectory):
        rews: Any

    module = types.ModuleType("imitation.data.types")
    for cls in (Trajectory, TrajectoryWithRew):
        cls.__module__, cls.__qualname__ = module.__name__, cls.__name__
        setattr(module, cls.__name__, cls)
    for name in ("imitation", "imitation.data"):
        monkeypatch.setitem(sys.modules, name, types.ModuleType(name))
    monkeypatch.setitem(sys.modules, module.__name__, module)
    return Trajectory, TrajectoryWithRew


@pytest.mark.parametrize("protocol", [0, pickle.HIGHEST_PROTOCOL])
def test_imitation_pickle_without_imitation(cartpole, tmp_path, monkeypatch, protocol):
    with monkeypatch.context() as m:
        _, with_rew = _fake_imitation_classes(m)
        trajs = [
            with_rew(t.obs, t.acts, [{"v": np.float64(1.5)}] * len(t), t.terminal, t.rews)
            for t in formats.to_imitation(cartpole)
        ]
        raw = pickle.dumps(trajs, protocol=protocol)
    (tmp_path / "trajs.pkl").write_bytes(raw)  # read back with the fake classes gone
    assert formats.guess_format(tmp_path / "trajs.pkl") == "imitation-pickle"
    assert_same(cartpole, formats.load(tmp_path / "trajs.pkl", "cartpole"))


def test_pickle_that_runs_code_is_refused(tmp_path):
    class Payload:
        def __reduce__(self):
            return (os.system, ("echo should-not-run",))

    (tmp_path / "evil.pkl").write_bytes(pickle.dumps([Payload()]))
    with pytest.raises(data.DatasetError, match=r"refers to '\w+\.system'.*does not build"):
        formats.load(tmp_path / "evil.pkl", "cartpole")


@needs_datasets
def test_imitation_datasets_folder_round_trip(demos, tmp_path):
    import datasets

    path = tmp_path / "trajs"
    formats.save(path, demos)  # a name without suffix: imitation's datasets folder
    ds = datasets.load_from_disk(str(path))
    assert set(ds.column_names) == {"obs", "acts", "infos", "terminal", "rews"}
    assert len(ds[0]["obs"]) == len(ds[0]["acts"]) + 1 and ds[0]["infos"][0] == "{}"
    assert formats.guess_format(path) == "imitation"
    back = formats.load(path, demos.task)
    assert_same(demos, back)
    assert carried(back.metadata) == demos.metadata


@needs_h5py
@pytest.mark.parametrize("fmt", ["minari", "d4rl"])
def test_hdf5_round_trip(demos, tmp_path, fmt):
    path = tmp_path / "demos.hdf5"
    formats.save(path, demos, fmt)
    assert formats.guess_format(path) == fmt
    back = formats.load(path, demos.task)
    assert_same(demos, back)
    assert back.metadata["trajectory_ends"] == formats.trajectory_ends(demos)


@needs_h5py
def test_minari_layout_and_dataset_folder(hopper, tmp_path):
    import h5py

    path = tmp_path / "hopper-expert-v0" / "data" / "main_data.hdf5"
    formats.save(path, hopper, "minari")
    with h5py.File(path) as f:
        assert f.attrs["total_episodes"] == 3 and f.attrs["total_steps"] == 5 + 17 + 1000
        ep = f["episode_1"]
        assert ep["observations"].shape == (18, 11) and ep["actions"].shape == (17, 3)
        assert ep["terminations"][-1] and not ep["truncations"][-1]
        assert f["episode_2"]["truncations"][-1] and not f["episode_2"]["terminations"][-1]
    folder = tmp_path / "hopper-expert-v0"
    assert formats.guess_format(folder) == "minari"
    assert_same(hopper, formats.load(folder, "hopper"))


@needs_h5py
def test_d4rl_episodes_end_at_terminals_and_timeouts(tmp_path):
    import h5py

    with h5py.File(tmp_path / "d.h5", "w") as f:
        f["observations"] = np.arange(28, dtype=np.float32).reshape(7, 4)
        f["actions"] = np.array([[0], [1], [1], [0], [1], [0], [1]], np.float32)
        f["rewards"] = np.arange(7, dtype=np.float32)
        f["terminals"] = np.array([0, 0, 1, 0, 0, 0, 0], bool)
        f["timeouts"] = np.array([0, 0, 0, 0, 1, 0, 0], bool)
    d = formats.load(tmp_path / "d.h5", "cartpole")
    assert d.lengths.tolist() == [3, 2, 2] and d.returns.tolist() == [3, 7, 11]
    assert d.metadata["trajectory_ends"] == ["terminated", "truncated", "truncated"]
    assert d.actions.dtype == np.int32  # whole-number floats [M, 1] become integers


def test_missing_optional_packages_say_what_to_install(cartpole, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "h5py", None)
    monkeypatch.setitem(sys.modules, "datasets", None)
    with pytest.raises(data.DatasetError, match="pip install h5py"):
        formats.save(tmp_path / "x.h5", cartpole)
    (tmp_path / "hf").mkdir()
    (tmp_path / "hf" / "dataset_info.json").write_text("{}")
    with pytest.raises(data.DatasetError, match="pip install datasets"):
        formats.load(tmp_path / "hf", "cartpole")


# ----------------------------------------------------------------------------- errors


def test_wrong_task_dimensions(cartpole, tmp_path):
    with pytest.raises(data.DatasetError, match="4 dimensions but task 'mountaincar' has 2"):
        formats.load(flat_cartpole(tmp_path / "f.npz"), "mountaincar")
    formats.save(tmp_path / "c.npz", cartpole, "flat-npz")
    with pytest.raises(data.DatasetError, match="task 'cartpole', not 'acrobot'; pass --task"):
        formats.load(tmp_path / "c.npz", "acrobot")  # same sizes: caught by our metadata
    bad = [{"obs": np.zeros((4, 11)), "acts": np.zeros((3, 2)), "terminal": True}]
    with pytest.raises(data.DatasetError, match=r"shape \(3, 2\) but task 'hopper' takes"):
        formats.from_imitation(bad, envs.spec("hopper"))


def test_nan_in_observations(tmp_path):
    obs = np.zeros((7, 4), np.float32)
    obs[3, 1] = np.nan
    with pytest.raises(data.DatasetError, match="observation at step 3 contains NaN"):
        formats.load(flat_cartpole(tmp_path / "f.npz", obs=obs), "cartpole")


def test_discrete_actions_out_of_range_or_fractional(tmp_path):
    acts = np.array([0, 1, 2, 0, 1, 0, 1])
    with pytest.raises(data.DatasetError, match=r"action 2 at step 2 is outside \[0, 2\)"):
        formats.load(flat_cartpole(tmp_path / "a.npz", acts=acts), "cartpole")
    acts = np.array([0, 1, 0.5, 0, 1, 0, 1])
    with pytest.raises(data.DatasetError, match="action 0.5 at step 2 is not a whole number"):
        formats.load(flat_cartpole(tmp_path / "b.npz", acts=acts), "cartpole")


def test_imitation_needs_the_final_observation():
    trajs = [{"obs": np.zeros((3, 4)), "acts": np.zeros(3, int), "terminal": True}]
    with pytest.raises(data.DatasetError, match="3 observations for 3 actions; imitation"):
        formats.from_imitation(trajs, envs.spec("cartpole"))


def test_trajectory_longer_than_the_time_limit(tmp_path):
    n = 250  # e.g. CartPole-v1 data for our 200-step v0 task
    path = flat_cartpole(
        tmp_path / "long.npz",
        obs=np.zeros((n, 4), np.float32),
        acts=np.zeros(n, int),
        dones=np.arange(n) == n - 1,
        rews=np.ones(n, np.float32),
    )
    with pytest.raises(data.DatasetError, match="250 steps, more than the 200-step time limit"):
        formats.load(path, "cartpole")
    d = formats.load(path, "cartpole", clip=True)
    assert d.lengths.tolist() == [200] and d.returns.tolist() == [200]
    assert d.metadata["trajectory_ends"] == ["truncated"]


@pytest.mark.parametrize("name", ["e.npz", "e.pkl", "e.h5"])
def test_empty_file(tmp_path, name):
    (tmp_path / name).write_bytes(b"")
    with pytest.raises(data.DatasetError, match=r"is empty \(0 bytes\)"):
        formats.load(tmp_path / name, "cartpole")


def test_truncated_or_corrupt_files(cartpole, tmp_path):
    writers = [("flat.npz", "flat-npz"), ("trajs.pkl", None), ("ours.npz", "gmmil")]
    if HAS_H5PY:
        writers.append(("m.hdf5", "minari"))
    for name, fmt in writers:
        path = tmp_path / name
        if fmt is None:
            path.write_bytes(pickle.dumps([vars(t) for t in formats.to_imitation(cartpole)]))
        else:
            formats.save(path, cartpole, fmt)
        raw = path.read_bytes()
        path.write_bytes(raw[: len(raw) // 2])
        with pytest.raises(data.DatasetError, match="corrupt"):
            formats.load(path, "cartpole")
    (tmp_path / "noise.npz").write_bytes(np.random.default_rng(0).bytes(1000))
    with pytest.raises(data.DatasetError, match="corrupt"):
        formats.load(tmp_path / "noise.npz", "cartpole")


def test_unknown_formats(cartpole, tmp_path):
    (tmp_path / "demos.csv").write_text("obs,acts\n")
    with pytest.raises(
        data.DatasetError, match="cannot tell the format of .*demos.csv; pass --from"
    ):
        formats.load(tmp_path / "demos.csv", "cartpole")
    with pytest.raises(data.DatasetError, match="unknown format 'csv'; known formats: gmmil"):
        formats.load(tmp_path / "demos.csv", "cartpole", fmt="csv")
    with pytest.raises(data.DatasetError, match="imitation-pickle is read only"):
        formats.save(tmp_path / "x.pkl", cartpole)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(data.DatasetError, match="neither a gmmil_jax dataset .* it has x"):
        formats.load(tmp_path / "other.npz", "cartpole")
    with pytest.raises(data.DatasetError, match="needs 'obs', 'acts' .* and 'dones'"):
        formats.load(tmp_path / "other.npz", "cartpole", fmt="flat-npz")
    with pytest.raises(data.DatasetError, match="no file or folder"):
        formats.load(tmp_path / "missing.npz", "cartpole")


# ----------------------------------------------------------------------------- command line


def test_cli_convert_smoke(tmp_path):
    src = flat_cartpole(tmp_path / "flat.npz")
    out = tmp_path / "ours.npz"
    result = subprocess.run(
        [sys.executable, "-m", "gmmil_jax.formats", "convert", src, out, "--task", "cartpole"],
        check=False,
        capture_output=True,
        text=True,
        env=dict(os.environ, JAX_PLATFORMS="cpu"),
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    line = result.stdout.strip()
    assert "(gmmil) from" in line and "(flat-npz)" in line
    assert line.endswith("3 trajectories, 7 state-action pairs, mean return 2.33")
    assert data.load(out, envs.spec("cartpole")).lengths.tolist() == [3, 2, 2]


def test_cli_errors_are_one_line_with_exit_code_2(tmp_path, capsys):
    src = flat_cartpole(tmp_path / "flat.npz")
    cases = [
        (["--task", "mountaincar"], "4 dimensions but task 'mountaincar' has 2"),
        (["--task", "cartpole", "--from", "parquet"], "unknown format 'parquet'"),
        (["--task", "cartpol"], "unknown task 'cartpol'"),
    ]
    for extra, message in cases:
        code = formats.main(["convert", str(src), str(tmp_path / "o.npz"), *extra])
        err = capsys.readouterr().err.strip()
        assert code == 2 and err.startswith("error: ") and message in err
        assert "\n" not in err

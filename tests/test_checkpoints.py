"""Checkpoints: round trips, zero-size arrays, clear errors."""

import numpy as np
import pytest

from gmmil_jax import checkpoints


def test_round_trip_keeps_zero_size_arrays(tmp_path):
    """Orbax cannot store empty arrays (``mjx.Data.act`` of most models): they come back
    from the target with their shape and dtype, the rest from the file."""
    tree = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "act": np.zeros((4, 0), np.float32)}
    checkpoints.save(tmp_path / "c", 3, tree)
    target = {"a": np.zeros((2, 3), np.float32), "act": np.zeros((4, 0), np.float32)}
    step, back = checkpoints.restore(tmp_path / "c", target)
    assert step == 3
    np.testing.assert_array_equal(back["a"], tree["a"])
    assert back["act"].shape == (4, 0)


def test_mismatched_target_is_one_clear_error(tmp_path):
    checkpoints.save(tmp_path / "c", 1, {"a": np.zeros(3, np.float32)})
    with pytest.raises(checkpoints.CheckpointError, match="does not match"):
        checkpoints.restore(tmp_path / "c", {"a": np.zeros(5, np.float32)})

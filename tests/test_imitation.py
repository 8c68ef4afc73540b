"""Imitation end to end on the CPU: GMMIL learns cartpole from a single trajectory."""

import pytest

from gmmil_jax.config import preset
from gmmil_jax.experts import expert_data_for
from gmmil_jax.loop import train


@pytest.mark.slow
def test_gmmil_imitates_cartpole_from_one_trajectory(tmp_path):
    config = preset(
        "cartpole",
        algo="gmmil",
        num_trajs=1,
        num_seeds=2,
        iterations=40,
        chunk_size=20,
        run_dir=str(tmp_path),
    )
    result = train(config, expert=expert_data_for(config), log=lambda s: None)
    scores = result.summary["normalized_score"]
    assert min(scores) >= 0.9, scores

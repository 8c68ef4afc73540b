"""``experiments/still_policy.py``: the zero action's score, read against the tables' scale."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _scripts import load_script

from gmmil_jax.experts import evaluate_act, load_expert

still = load_script("experiments/still_policy.py")


def test_zero_act_fn_plays_the_centre_of_the_box_for_every_copy():
    act = still.zero_act_fn(3)
    a = act(jax.random.PRNGKey(0), jnp.ones((4, 2, 11)))
    assert a.shape == (4, 2, 3) and a.dtype == jnp.float32
    np.testing.assert_array_equal(a, 0.0)


def test_reacher_standing_still_against_the_record_scale():
    """On reacher the control cost makes random actions far worse than none: the zero action
    scores well above the random 0, normalised with the shipped record's two returns; the same
    returns come from the package's own evaluation of the same act and seed."""
    r = still.still_policy("reacher", episodes=5, seed=3)
    info = load_expert("reacher").info
    expert, random = info["eval_return"]["mean"], info["random_return"]["mean"]
    assert (r["expert_return"], r["random_return"]) == (expert, random)
    reference = evaluate_act("reacher", still.zero_act_fn(2), 5, 3)
    assert r["return_mean"] == pytest.approx(float(reference.mean()), rel=1e-6)
    assert r["normalised"] == pytest.approx((r["return_mean"] - random) / (expert - random))
    assert r["return_mean"] > random and r["length_mean"] == 50.0  # reacher never ends early


def test_errors_name_the_task(tmp_path, capsys):
    with pytest.raises(ValueError, match="discrete actions"):
        still.still_policy("cartpole", episodes=1)
    assert still.main(["--tasks", "hoper", "--episodes", "1"]) == 2
    assert "hoper" in capsys.readouterr().err
    out = tmp_path / "s.json"
    assert still.main(["--tasks", "reacher", "--episodes", "2", "--out", str(out)]) == 0
    written = json.loads(out.read_text())
    assert set(written) == {"environment", "tasks"} and "reacher" in written["tasks"]

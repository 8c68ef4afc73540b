"""``experiments/expert_width.py``: a shipped expert's sampled return at a scaled width."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _scripts import load_script

from gmmil_jax import envs
from gmmil_jax.networks import make_policy

width = load_script("experiments/expert_width.py")


def test_scale_width_scales_sigma_and_nothing_else():
    spec = envs.spec("reacher")
    policy = make_policy(spec.obs_dim, spec.action_dim, spec.discrete, (8,))
    params = policy.init(jax.random.PRNGKey(0))
    scaled = width.scale_width(params, 0.5)
    for (path, before), after in zip(
        jax.tree_util.tree_leaves_with_path(params), jax.tree_util.tree_leaves(scaled)
    ):
        if "log_std" in jax.tree_util.keystr(path):
            np.testing.assert_allclose(jnp.exp(after), 0.5 * jnp.exp(before), rtol=1e-6)
        else:
            np.testing.assert_array_equal(after, before)
    with pytest.raises(ValueError, match="positive"):
        width.scale_width(params, 0.0)


@pytest.mark.parametrize(
    "env, message", [("cartpole", "discrete actions"), ("nosuchtask", "nosuchtask")]
)
def test_bad_tasks_are_one_line_errors(capsys, env, message):
    assert width.main(["--env", env]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and message in err and "Traceback" not in err


def test_scale_one_is_the_shipped_policy(capsys):
    """At σ × 1 the script's return is the shipped expert's own sampled evaluation."""
    from gmmil_jax.experts import evaluate_act, load_expert

    assert width.main(["--env", "reacher", "--scales", "1", "--episodes", "4", "--seed", "3"]) == 0
    line = [x for x in capsys.readouterr().out.splitlines() if x.startswith("σ × 1:")][0]
    expert = load_expert("reacher")
    returns = evaluate_act("reacher", expert.act_fn(False), 4, 3)
    assert line.startswith(f"σ × 1: {returns.mean():.1f} ± {returns.std():.1f} over 4 episodes")


def test_root_evaluates_an_expert_outside_the_package(capsys, tmp_path):
    """``--root`` loads ``<root>/<task>``: a copy of the shipped expert scores as the shipped;
    a root without the task is a one-line error that names the folder."""
    import shutil

    from gmmil_jax.experts import expert_dir

    shutil.copytree(expert_dir("reacher"), tmp_path / "reacher")
    args = ["--env", "reacher", "--scales", "1", "--episodes", "3", "--seed", "5"]
    assert width.main(args) == 0
    shipped = capsys.readouterr().out.splitlines()[-1]
    assert width.main(args + ["--root", str(tmp_path)]) == 0
    copied = capsys.readouterr().out.splitlines()[-1]
    assert copied.split(" (")[0] == shipped.split(" (")[0]
    assert width.main(args + ["--root", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "empty" in err and "Traceback" not in err

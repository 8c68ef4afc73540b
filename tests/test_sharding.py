"""Runs sharded over several devices give the numbers of one device.

The check runs in a subprocess that sees 4 CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=4``): 4 GMMIL runs of cartpole, one
compiled chunk, once with the run axis split over the 4 devices (``shard_runs``, the
default) and once on one device; metrics and parameters must agree. Then the same
through ``train()`` (two chunks, evaluation, checkpoints; the sharded chunk compiled ahead
of init from ``Trainer.state_shapes``).
"""

import json
import os
import subprocess
import sys

import jax

_SCRIPT = r"""
import json
import jax, numpy as np
from gmmil_jax import experts
from gmmil_jax.config import preset
from gmmil_jax.trainer import Trainer, seed_keys

out = {"devices": jax.local_device_count()}
for shard in (True, False):
    config = preset("cartpole", algo="gmmil", num_seeds=4, num_trajs=2, shard_runs=shard,
                    num_envs=4, rollout_length=16, iterations=2, chunk_size=2, eval_episodes=2,
                    value={"minibatches": 2, "epochs": 1}, policy_hidden=(16,), value_hidden=(16,))
    trainer = Trainer(config)
    state = trainer.init(seed_keys(config), experts.expert_data_for(config))
    leaf = jax.tree.leaves(state.policy_params)[0]
    state, metrics = trainer.chunk(state)
    out[str(shard)] = dict(
        devices_of_state=len(leaf.sharding.device_set),
        mmd2=np.asarray(metrics["mmd2"]).tolist(),
        kl=np.asarray(metrics["kl"]).tolist(),
        params=[np.asarray(x).ravel()[:50].tolist() for x in jax.tree.leaves(state.policy_params)],
    )
    # The whole host loop too: two chunks (the second one takes the first one's output
    # shardings), evaluation and checkpoints.
    import dataclasses, tempfile
    from gmmil_jax.loop import train
    shapes = trainer.state_shapes(seed_keys(config), experts.expert_data_for(config))
    out[str(shard)]["compiled_ahead"] = shapes is not None
    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        result = train(dataclasses.replace(config, iterations=4, run_dir=tmp, name="r"),
                       expert=experts.expert_data_for(config), log=lines.append)
    out[str(shard)]["compiled_again"] = any("compiling again" in ln for ln in lines)
    out[str(shard)]["train_params"] = [
        np.asarray(x).ravel()[:50].tolist() for x in jax.tree.leaves(result.state.policy_params)
    ]
    out[str(shard)]["train_eval"] = np.asarray(result.eval_returns).tolist()
print("RESULT " + json.dumps(out))
"""


def test_runs_sharded_over_four_devices_match_one_device():
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"
    ).strip()
    cache = jax.config.jax_compilation_cache_dir
    if cache:
        env.update(JAX_COMPILATION_CACHE_DIR=cache, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    proc = subprocess.run(
        [sys.executable, "-c", _SCRIPT], env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    out = json.loads(line[len("RESULT ") :])
    assert out["devices"] == 4
    sharded, single = out["True"], out["False"]
    assert sharded["devices_of_state"] == 4 and single["devices_of_state"] == 1
    # the chunk compiled ahead of init for the sharded state, and that program ran; with
    # the placement left to the compiler (not sharded), nothing is compiled ahead
    assert sharded["compiled_ahead"] and not sharded["compiled_again"]
    assert not single["compiled_ahead"] and not single["compiled_again"]
    import numpy as np

    for name in ("mmd2", "kl"):
        np.testing.assert_allclose(sharded[name], single[name], rtol=1e-5, atol=1e-7)
    # one iteration: float32 sums in another order drift by up to ~4e-5 relative on the
    # smallest weights (seen after issue 15's sigma2 and spread starts); a real error moves them
    # by 1e-2 or more
    for a, b in zip(sharded["params"], single["params"]):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    # Four iterations through CG and line searches: float32 sums in another order (one
    # run per device against four vmapped) drift by ~1e-6 absolute; a real error (runs
    # mixed up, a chunk on wrong shardings) moves these parameters by 1e-2 or more.
    for a, b in zip(sharded["train_params"], single["train_params"]):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(sharded["train_eval"], single["train_eval"], rtol=1e-5)

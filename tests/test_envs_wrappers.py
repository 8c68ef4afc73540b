"""The batched, auto-resetting env: truncation apart from termination, episode stats."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gmmil_jax import envs
from gmmil_jax.rollout import evaluate, random_act_fn, record_episodes


def _run(env, actions_fn, steps, key=0):
    state = env.reset(jax.random.PRNGKey(key))
    step = jax.jit(env.step)
    out = []
    for t in range(steps):
        nxt = step(state, actions_fn(t))
        out.append((state, nxt))
        state = nxt
    return out


def test_time_limit_truncates_and_resets():
    # MountainCar pushing right from the valley never reaches the goal in 200 steps:
    # the episode must end by truncation exactly at step 200, not by termination.
    env = envs.make("mountaincar", num_envs=3)
    hist = _run(env, lambda t: jnp.full(3, 2, jnp.int32), 201)
    dones = np.array([np.asarray(n.done) for _, n in hist])
    trunc = np.array([np.asarray(n.info["truncated"]) for _, n in hist])
    term = np.array([np.asarray(n.info["terminated"]) for _, n in hist])
    assert term.sum() == 0
    assert np.all(trunc[199] == 1) and trunc[:199].sum() == 0 and np.all(dones == trunc)
    last = hist[199][1]
    np.testing.assert_allclose(np.asarray(last.metrics["episode_return"]), -200.0)
    np.testing.assert_allclose(np.asarray(last.metrics["episode_length"]), 200.0)
    # after the reset: a fresh start in the reset range, counters back to 0
    assert np.all(np.asarray(last.info["steps"]) == 0)
    assert np.all(np.asarray(last.info["return"]) == 0)
    assert np.all((np.asarray(last.obs[:, 0]) >= -0.6) & (np.asarray(last.obs[:, 0]) <= -0.4))
    assert np.all(np.asarray(last.obs[:, 1]) == 0.0)
    # final_obs is the pre-reset observation (the car is not back in the reset range)
    assert not np.allclose(np.asarray(last.info["final_obs"]), np.asarray(last.obs))


def test_termination_is_not_truncation_and_resets_freshly():
    env = envs.make("cartpole", num_envs=4)
    hist = _run(env, lambda t: jnp.ones(4, jnp.int32), 40)  # always push right: falls
    term = np.array([np.asarray(n.info["terminated"]) for _, n in hist])
    trunc = np.array([np.asarray(n.info["truncated"]) for _, n in hist])
    assert trunc.sum() == 0 and np.all(term.sum(0) >= 1)
    t_end = int(np.argmax(term[:, 0]))
    end = hist[t_end][1]
    length = float(end.metrics["episode_length"][0])
    assert length == t_end + 1 and float(end.metrics["episode_return"][0]) == length
    # the terminal observation is beyond the threshold, the new one is a fresh reset
    final = np.asarray(end.info["final_obs"][0])
    assert abs(final[0]) > 2.4 or abs(final[2]) > 12 * 2 * np.pi / 360
    assert np.all(np.abs(np.asarray(end.obs[0])) <= 0.05)
    # fresh resets differ between environment copies (per-copy keys)
    firsts = [np.asarray(hist[int(np.argmax(term[:, i]))][1].obs[i]) for i in range(4)]
    assert len({tuple(f) for f in firsts}) == 4


def test_wrong_batch_of_actions_is_a_clear_error():
    env = envs.make("cartpole", num_envs=4)
    state = env.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="batch of 4 actions"):
        env.step(state, jnp.zeros(3, jnp.int32))
    with pytest.raises(ValueError, match="integer scalar action"):
        env.step(state, jnp.zeros(4, jnp.float32))


def test_unknown_task_names_the_known_ones():
    with pytest.raises(ValueError, match="unknown task 'cartpol'.*cartpole"):
        envs.make("cartpol")


def test_evaluate_and_record_agree_on_first_episodes():
    env = envs.make("cartpole", num_envs=16)
    act = random_act_fn(env)
    key = jax.random.PRNGKey(3)
    returns, lengths = jax.jit(lambda k: evaluate(env, act, k))(key)
    rec = jax.jit(lambda k: record_episodes(env, act, k))(key)
    np.testing.assert_array_equal(np.asarray(returns), np.asarray(rec["returns"]))
    np.testing.assert_array_equal(np.asarray(lengths), np.asarray(rec["lengths"]))
    assert rec["obs"].shape == (16, 200, 4)
    # cartpole pays +1 per step: return = length; padding after the episode is zero
    np.testing.assert_array_equal(np.asarray(rec["returns"]), np.asarray(rec["lengths"]))
    n0 = int(rec["lengths"][0])
    assert np.all(np.asarray(rec["obs"][0, n0:]) == 0) and np.any(
        np.asarray(rec["obs"][0, :n0]) != 0
    )
    # random cartpole lasts about 22 steps (gym's known figure)
    assert 12 < float(returns.mean()) < 35


class _CountingEnv:
    """``env`` whose every batched step is counted on the host (``jax.debug.callback``)."""

    def __init__(self, env):
        self.env, self.steps = env, 0
        self.num_envs, self.max_episode_steps = env.num_envs, env.max_episode_steps

    def _count(self):
        self.steps += 1

    def reset(self, key):
        return self.env.reset(key)

    def step(self, state, action):
        jax.debug.callback(self._count)
        return self.env.step(state, action)


def test_evaluate_stops_once_every_first_episode_ended_and_keeps_the_full_scans_numbers():
    """evaluate's while loop against record_episodes' full 200-step scan: the same returns
    and lengths (the same per-step keys), alone and vmapped over runs, in as many steps as
    the longest first episode, not the time limit."""
    counting = _CountingEnv(envs.make("cartpole", num_envs=16))
    act = random_act_fn(counting.env)
    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    returns, lengths = jax.jit(lambda k: evaluate(counting, act, k))(keys[0])
    jax.effects_barrier()
    rec = jax.jit(lambda k: record_episodes(counting.env, act, k))(keys[0])
    np.testing.assert_array_equal(np.asarray(returns), np.asarray(rec["returns"]))
    np.testing.assert_array_equal(np.asarray(lengths), np.asarray(rec["lengths"]))
    longest = int(np.max(np.asarray(lengths)))
    assert longest < 200 and counting.steps == longest  # random cartpole: ~22 steps
    counting.steps = 0
    both = jax.jit(jax.vmap(lambda k: evaluate(counting, act, k)))(keys)
    jax.effects_barrier()
    for i, k in enumerate(keys):
        alone = jax.jit(lambda k: record_episodes(counting.env, act, k))(k)
        np.testing.assert_array_equal(np.asarray(both[0][i]), np.asarray(alone["returns"]))
        np.testing.assert_array_equal(np.asarray(both[1][i]), np.asarray(alone["lengths"]))
    assert counting.steps == int(np.max(np.asarray(both[1])))  # until every run has finished


def test_brax_training_wrappers_accept_the_raw_tasks():
    from brax.envs.wrappers import training

    env = training.wrap(envs.make_raw("acrobot"), episode_length=200, action_repeat=1)
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 5))
    step = jax.jit(env.step)
    for _ in range(3):
        state = step(state, jnp.ones(5, jnp.int32))
    assert state.obs.shape == (5, 4)
    assert np.all(np.asarray(state.info["steps"]) == 3)


def test_spread_starts_desynchronise_the_copies_and_leave_short_episodes_out():
    # Lockstep copies (issue 15): with spread starts each copy's step counter begins
    # uniformly in [0, limit), its first episode is cut at limit − u_i (truncated,
    # bootstrapped), and from then on the copies are at spread phases of their episodes.
    limit, n = 200, 400
    env = envs.make("mountaincar", num_envs=n, spread_starts=True)
    state = env.reset(jax.random.PRNGKey(3))
    u = np.asarray(state.info["steps"])
    assert u.min() >= 0 and u.max() < limit
    # roughly uniform: every quarter of [0, limit) holds 25% ± 7% of the copies
    quarters = np.histogram(u, bins=4, range=(0, limit))[0] / n
    assert np.all(np.abs(quarters - 0.25) < 0.07), quarters
    assert np.array_equal(np.asarray(state.info["whole"]), (u == 0).astype(np.float32))
    # pushing right never reaches the goal: every episode ends by truncation
    hist = _run(env, lambda t: jnp.full(n, 2, jnp.int32), limit + 10, key=3)
    trunc = np.array([np.asarray(nx.info["truncated"]) for _, nx in hist])
    first_cut = trunc.argmax(axis=0)  # index of each copy's first truncation
    np.testing.assert_array_equal(first_cut, limit - u - 1)
    lengths = np.array([np.asarray(nx.metrics["episode_length"]) for _, nx in hist])
    # the shortened first episodes (u > 0) are not reported; whole ones report `limit`
    cut = lengths[first_cut, np.arange(n)]
    np.testing.assert_array_equal(cut, np.where(u == 0, limit, 0))
    # after the first cut the counters stay spread: they equal (t + u) mod limit
    steps_late = np.asarray(hist[-1][1].info["steps"])
    np.testing.assert_array_equal(steps_late, (u + limit + 10) % limit)
    assert len(np.unique(steps_late)) > limit // 2


def test_lockstep_is_the_default_of_make_and_spread_starts_the_trainer_default():
    from gmmil_jax.config import preset
    from gmmil_jax.trainer import Trainer

    state = envs.make("cartpole", num_envs=50).reset(jax.random.PRNGKey(0))
    assert np.all(np.asarray(state.info["steps"]) == 0)
    config = preset("mountaincar", algo="true-reward", num_envs=50, iterations=1)
    trainer = Trainer(config)
    assert trainer.env.spread_starts and not trainer.eval_env.spread_starts
    ts = trainer.init(jax.random.PRNGKey(0)[None])
    # the initial policy rarely reaches mountaincar's goal: after init's rollouts the
    # counters are still spread over [0, 200) (in lockstep they would all be equal)
    steps = np.asarray(ts.env_state.info["steps"])[0]
    assert len(np.unique(steps)) > 40, steps

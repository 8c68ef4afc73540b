"""Classic-control tasks (gmmil_jax.envs.classic) against gymnasium 1.4, side by side.

gymnasium's classic-control envs are pure python/numpy in float64; ours are float32 JAX.
Every comparison starts both from the *same* float32 state (cast to float64 for
gymnasium), so only arithmetic precision differs.

Tolerances (float32 eps = 1.2e-7):
* cartpole / mountaincar, one step: a handful of float32 roundings of O(1) quantities,
  so ``rtol=1e-5`` with a small ``atol`` (1e-6 cartpole, 1e-7 mountaincar whose
  velocities are O(0.07)) -- observed errors are ~1e-7 relative.
* acrobot, one step: RK4 with four derivative evaluations, each a chain of divisions by
  ``d1`` and ``m2 lc2^2 + I2 - d2^2/d1``; in the range used (|dth1| <= 2pi,
  |dth2| <= 4pi) observed errors are <= 3e-6 absolute, so ``atol=1e-4``. Over the full
  velocity range (up to 9pi = 28 rad/s) the float32 rounding of the inputs alone is
  ~3e-6 and one step amplifies it; observed <= 4e-4 there, so ``atol=1e-4, rtol=1e-4``.
  Angles are compared modulo 2pi (a value within float32 rounding of +-pi may wrap on
  one side and not on the other).
* rollouts: errors compound and grow with the dynamics' instability (cartpole's pole
  falls with rate ~sqrt(g/l) ~ 4/s; acrobot is chaotic, so only 10 steps), so the
  tolerances are 10x looser than one step (cartpole/mountaincar ``1e-5``/``1e-6``
  absolute, acrobot ``1e-4`` abs + rel); observed errors are <= 1e-6. Rollouts are
  compared up to gymnasium's termination step (there are no auto-resets in raw tasks).
* termination / reward must agree exactly except for states whose next state lies within
  1e-5 of a termination threshold (acrobot: within 1e-4, its state tolerance, since the
  height ``-cos th1 - cos(th1 + th2)`` moves by up to ~2x the angle error); such states
  are skipped and must be rare.

Semantic note: gymnasium's CartPole returns reward 0 (and warns) when stepped *after* a
termination; it tracks that in ``steps_beyond_terminated``, which we reset to None before
every reference step so the terminal step gets reward +1 as in gym v0.
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gmmil_jax.envs.base import State, TaskSpec
from gmmil_jax.envs.classic import CLASSIC_TASKS, Acrobot, CartPole, MountainCar

GYM_IDS = {"cartpole": "CartPole-v1", "acrobot": "Acrobot-v1", "mountaincar": "MountainCar-v0"}
N_STATES = 200
THETA_THR = 12 * 2 * math.pi / 360


# ----------------------------------------------------------------------------- helpers
def _gym_env(name):
    env = gym.make(GYM_IDS[name]).unwrapped
    env.reset(seed=123)
    return env


def _gym_step(name, env, state, action):
    """One gymnasium step from ``state`` (float64); returns (next physics state, r, term)."""
    env.state = np.array(state, dtype=np.float64)
    if name == "cartpole":
        env.steps_beyond_terminated = None  # else a terminal step after another gets r=0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, reward, terminated, truncated, _ = env.step(int(action))
    assert not truncated
    # acrobot: gymnasium observes cos/sin; its internal state is the v0 observation.
    return np.asarray(env.state, dtype=np.float64), float(reward), bool(terminated)


def _gym_reset_states(name, n, seed):
    env = gym.make(GYM_IDS[name]).unwrapped
    out = []
    for i in range(n):
        env.reset(seed=seed + i)
        out.append(np.asarray(env.state, dtype=np.float64))
    return np.asarray(out).astype(np.float32)


def _random_states(name, n, rng, full_range=False):
    if name == "cartpole":
        hi = np.array([2.4, 2.0, 0.21, 2.5])
        s = rng.uniform(-hi, hi, size=(n, 4))
    elif name == "acrobot":
        hi = np.array(
            [np.pi, np.pi, 4 * np.pi, 9 * np.pi]
            if full_range
            else [np.pi, np.pi, 2 * np.pi, 4 * np.pi]
        )
        s = rng.uniform(-hi, hi, size=(n, 4))
    else:
        s = np.stack([rng.uniform(-1.2, 0.6, n), rng.uniform(-0.07, 0.07, n)], axis=1)
        # a few states exactly at the left wall, moving left, to exercise v = 0 there
        s[:10, 0] = -1.2
        s[:10, 1] = -np.abs(s[:10, 1])
    return s.astype(np.float32)


def _margin(name, prev, nxt, action):
    """Distance of gymnasium's float64 step to a discontinuity (termination or the wall)."""
    if name == "cartpole":
        return min(abs(abs(nxt[0]) - 2.4), abs(abs(nxt[2]) - THETA_THR))
    if name == "acrobot":
        return abs(-math.cos(nxt[0]) - math.cos(nxt[0] + nxt[1]) - 1.0)
    # mountaincar: goal position, goal velocity (only matters past the goal), left wall
    m = abs(nxt[0] - 0.5)
    if nxt[0] >= 0.5 - 1e-5:
        m = min(m, abs(nxt[1]))
    v = np.clip(prev[1] + (action - 1) * 0.001 - 0.0025 * math.cos(3 * prev[0]), -0.07, 0.07)
    if prev[0] + v > -1.2 - 1e-4:  # unclipped position just at the wall
        m = min(m, abs(prev[0] + v + 1.2))
    return m


MARGIN = {"cartpole": 1e-5, "acrobot": 1e-4, "mountaincar": 1e-5}
TOL = {  # (rtol, atol) for one step; see the module docstring
    "cartpole": (1e-5, 1e-6),
    "acrobot": (0.0, 1e-4),
    "mountaincar": (1e-5, 1e-7),
}


def _state_diff(name, ours, ref):
    d = np.asarray(ours, np.float64) - ref
    if name == "acrobot":
        d[..., :2] = (d[..., :2] + np.pi) % (2 * np.pi) - np.pi
    return d


def _assert_close(name, ours, ref, rtol, atol, what):
    d = np.abs(_state_diff(name, ours, ref))
    bad = d > atol + rtol * np.abs(ref)
    assert not bad.any(), (
        f"{name} {what}: max abs err {d.max(axis=0)}; first bad at {np.argwhere(bad)[:5]}"
    )


def _batched_step(env):
    return jax.jit(jax.vmap(lambda s, a: env.step(env.from_state(s), a)))


# ----------------------------------------------------------------------------- one step
def _one_step_check(name, states, rtol, atol):
    env = CLASSIC_TASKS[name]()
    genv = _gym_env(name)
    n_act = env.action_size
    step = _batched_step(env)
    S = np.repeat(states, n_act, axis=0)
    A = np.tile(np.arange(n_act, dtype=np.int32), len(states))
    out = step(jnp.asarray(S), jnp.asarray(A))
    ours_s = np.asarray(out.pipeline_state)
    ours_o = np.asarray(out.obs)
    ours_r = np.asarray(out.reward)
    ours_d = np.asarray(out.done)
    assert ours_s.dtype == np.float32 and ours_o.dtype == np.float32
    np.testing.assert_array_equal(ours_o, ours_s)  # obs is the physics state (v0 layout)

    keep, n_term = [], 0
    ref_s, ref_r, ref_d = [], [], []
    for s, a in zip(S, A):
        ns, r, term = _gym_step(name, genv, s, a)
        ref_s.append(ns)
        ref_r.append(r)
        ref_d.append(term)
        keep.append(_margin(name, s.astype(np.float64), ns, int(a)) > MARGIN[name])
        n_term += term
    keep = np.asarray(keep)
    ref_s, ref_r, ref_d = np.asarray(ref_s), np.asarray(ref_r), np.asarray(ref_d)
    assert keep.mean() > 0.95, f"too many near-threshold states skipped: {(~keep).sum()}"

    _assert_close(name, ours_o[keep], ref_s[keep], rtol, atol, "next obs")
    np.testing.assert_array_equal(ours_d[keep], ref_d[keep].astype(np.float32))
    np.testing.assert_array_equal(ours_r[keep], ref_r[keep].astype(np.float32))
    return n_term


@pytest.mark.parametrize("name", list(CLASSIC_TASKS))
def test_one_step_matches_gymnasium(name):
    rng = np.random.default_rng(0)
    states = np.concatenate(
        [_random_states(name, N_STATES - 50, rng), _gym_reset_states(name, 50, seed=1000)]
    )
    rtol, atol = TOL[name]
    n_term = _one_step_check(name, states, rtol, atol)
    if name == "cartpole":
        assert n_term > 0  # the random range crosses the thresholds
    if name == "mountaincar":
        assert n_term > 0


def test_acrobot_one_step_full_velocity_range():
    rng = np.random.default_rng(1)
    states = _random_states("acrobot", N_STATES, rng, full_range=True)
    _one_step_check("acrobot", states, rtol=1e-4, atol=1e-4)


def test_acrobot_terminal_reward_and_done():
    # Near the goal: some next states are terminal (reward 0, done 1), others not.
    rng = np.random.default_rng(2)
    states = np.stack(
        [
            rng.uniform(2.2, 3.1, 200) * rng.choice([-1, 1], 200),
            rng.uniform(-0.6, 0.6, 200),
            rng.uniform(-2, 2, 200),
            rng.uniform(-3, 3, 200),
        ],
        axis=1,
    ).astype(np.float32)
    n_term = _one_step_check("acrobot", states, 0.0, 1e-4)
    assert 0 < n_term < 3 * len(states)


def test_mountaincar_left_wall_stops_car():
    env = MountainCar()
    s = env.step(env.from_state(jnp.array([-1.19, -0.07], jnp.float32)), jnp.int32(0))
    np.testing.assert_array_equal(np.asarray(s.obs), np.array([-1.2, 0.0], np.float32))
    assert float(s.done) == 0.0 and float(s.reward) == -1.0


# ----------------------------------------------------------------------------- rollouts
ROLLOUT = {  # (n_steps, rtol, atol); observed max abs errors: 8.5e-7, 4.8e-7, 1.8e-7
    "cartpole": (50, 1e-5, 1e-5),
    "acrobot": (10, 1e-4, 1e-4),
    "mountaincar": (50, 1e-5, 1e-6),
}


@pytest.mark.parametrize("name", list(CLASSIC_TASKS))
def test_rollout_matches_gymnasium(name):
    n_steps, rtol, atol = ROLLOUT[name]
    env = CLASSIC_TASKS[name]()
    genv = _gym_env(name)
    n_roll = 20
    rng = np.random.default_rng(3)
    starts = _gym_reset_states(name, n_roll, seed=2000)
    actions = rng.integers(0, env.action_size, size=(n_roll, n_steps)).astype(np.int32)

    def rollout(s0, acts):
        def body(st, a):
            st = env.step(st, a)
            return st, (st.pipeline_state, st.reward, st.done)

        return jax.lax.scan(body, env.from_state(s0), acts)[1]

    ours_s, ours_r, ours_d = map(np.asarray, jax.jit(jax.vmap(rollout))(starts, actions))

    checked = 0
    for i in range(n_roll):
        s = starts[i].astype(np.float64)
        ref_s, ref_r, ref_d, near = [], [], [], False
        for t in range(n_steps):
            ns, r, term = _gym_step(name, genv, s, actions[i, t])
            near |= _margin(name, s, ns, int(actions[i, t])) <= MARGIN[name] * 10
            s = ns
            ref_s.append(ns), ref_r.append(r), ref_d.append(term)
            if term:
                break
        if near:
            continue
        k = len(ref_s)
        _assert_close(name, ours_s[i, :k], np.asarray(ref_s), rtol, atol, f"rollout {i}")
        np.testing.assert_array_equal(ours_r[i, :k], np.asarray(ref_r, np.float32))
        np.testing.assert_array_equal(ours_d[i, :k], np.asarray(ref_d, np.float32))
        checked += 1
    assert checked >= n_roll - 2


# ----------------------------------------------------------------------------- resets
RESET_RANGES = {  # per dimension: (low, high); low == high means constant
    "cartpole": [(-0.05, 0.05)] * 4,
    "acrobot": [(-0.1, 0.1)] * 4,
    "mountaincar": [(-0.6, -0.4), (0.0, 0.0)],
}


@pytest.mark.parametrize("name", list(CLASSIC_TASKS))
def test_reset_distribution(name):
    env = CLASSIC_TASKS[name]()
    n = 5000
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), n))
    obs = np.asarray(states.obs, np.float64)
    np.testing.assert_array_equal(np.asarray(states.pipeline_state), np.asarray(states.obs))
    assert obs.shape == (n, env.observation_size)
    assert np.all(np.asarray(states.done) == 0) and np.all(np.asarray(states.reward) == 0)
    for j, (lo, hi) in enumerate(RESET_RANGES[name]):
        x = obs[:, j]
        if lo == hi:
            np.testing.assert_array_equal(x, lo)
            continue
        assert x.min() >= lo and x.max() <= hi
        mean, std = (lo + hi) / 2, (hi - lo) / math.sqrt(12)
        # mean within 4 standard errors; the std's relative standard error for a uniform
        # is sqrt((kurtosis - 1) / (4 n)) = sqrt(0.8 / 20000) = 0.6%, so 3% is ~5 sigma.
        assert abs(x.mean() - mean) < 4 * std / math.sqrt(n), (j, x.mean())
        assert abs(x.std() / std - 1) < 0.03, (j, x.std())
    # distinct keys give distinct states
    assert len(np.unique(obs[:, 0])) > n * 0.99


# ----------------------------------------------------------------------------- API / dtypes
def _types(state):
    return jax.tree.map(lambda a: (a.shape, a.dtype, getattr(a, "weak_type", False)), state)


@pytest.mark.parametrize("name", list(CLASSIC_TASKS))
def test_reset_and_step_types_identical(name):
    env = CLASSIC_TASKS[name]()
    key = jax.random.key(1)
    s0 = env.reset(key)
    s1 = env.step(s0, jnp.int32(1))
    assert _types(s0) == _types(s1)
    assert jax.tree.structure(s0) == jax.tree.structure(s1)
    j0 = jax.jit(env.reset)(key)
    j1 = jax.jit(env.step)(j0, jnp.int32(0))
    assert _types(j0) == _types(j1) == _types(s0)
    for leaf in jax.tree.leaves(s1):
        assert leaf.dtype == jnp.float32 and not leaf.weak_type
    assert s1.reward.shape == () and s1.done.shape == ()
    assert s1.obs.shape == (env.observation_size,)
    assert s1.metrics == {}
    # the State is a valid lax.scan carry (fails if reset/step types differed)
    final, _ = jax.lax.scan(lambda s, a: (env.step(s, a), None), j0, jnp.zeros(5, jnp.int32))
    assert _types(final) == _types(j0)
    # from_state gives the same types as reset
    assert _types(env.from_state(np.asarray(s1.pipeline_state, np.float64))) == _types(s0)


@pytest.mark.parametrize("name", list(CLASSIC_TASKS))
def test_info_passed_through(name):
    env = CLASSIC_TASKS[name]()
    s0 = env.reset(jax.random.key(2))
    s0 = s0.replace(info={"steps": jnp.int32(7)})
    s1 = jax.jit(env.step)(s0, jnp.int32(1))
    assert set(s1.info) == {"steps"} and int(s1.info["steps"]) == 7
    assert s1.metrics == {}


@pytest.mark.parametrize("name", list(CLASSIC_TASKS))
def test_check_action_rejects_bad_actions(name):
    env = CLASSIC_TASKS[name]()
    s0 = env.reset(jax.random.key(3))
    with pytest.raises(ValueError, match=name):
        env.step(s0, jnp.float32(1.0))
    with pytest.raises(ValueError, match=name):
        env.step(s0, jnp.zeros((2,), jnp.int32))
    with pytest.raises(ValueError, match=name):
        jax.jit(env.step)(s0, jnp.zeros((1,), jnp.int32))
    env.step(s0, 1)  # a python int is an integer scalar: accepted


def test_specs_and_registry():
    expected = {
        "cartpole": (CartPole, 4, 2, "failure"),
        "acrobot": (Acrobot, 4, 3, "success"),
        "mountaincar": (MountainCar, 2, 3, "success"),
    }
    assert set(CLASSIC_TASKS) == set(expected)
    for name, (cls, obs_dim, n_act, ends_on) in expected.items():
        assert CLASSIC_TASKS[name] is cls
        env = cls()
        spec = env.spec
        assert isinstance(spec, TaskSpec)
        assert (spec.name, spec.obs_dim, spec.action_dim) == (name, obs_dim, n_act)
        assert spec.discrete and spec.max_episode_steps == 200
        assert spec.ends_on == ends_on and spec.version == "v0"
        assert env.observation_size == obs_dim and env.action_size == n_act
        assert env.backend == "jax"
        assert isinstance(env.reset(jax.random.key(0)), State)
        assert cls.__doc__ and "gym v0" in cls.__doc__
        with pytest.raises(ValueError):
            env.from_state(jnp.zeros(obs_dim + 1))


def test_no_time_limit_inside_raw_task():
    # MountainCar with no push never reaches the goal: 300 steps (> 200) stay not-done.
    env = MountainCar()
    s0 = env.reset(jax.random.key(4))
    final, dones = jax.lax.scan(
        lambda s, a: (env.step(s, a), env.step(s, a).done), s0, jnp.ones(300, jnp.int32)
    )
    assert float(dones.max()) == 0.0

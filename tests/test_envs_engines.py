"""The C-engine backend (gmmil_jax.envs.engines) against gymnasium 1.4's v4 envs.

Both sides step the same compiled ``MjModel`` with MuJoCo's C engine in float64, so they
must agree to float64 round-off, not to float32 tolerances as MJX does
(``test_envs_mujoco.py``). Each comparison starts from gymnasium's own data after a reset
and a few random steps (floor contacts, a non-zero solver warm start), copied into our
``HostData`` with ``CEngine.data_from``; then both sides take the same float32 random
actions for 200 steps without resets (gymnasium keeps stepping past a termination, and so
does the raw task). Compared every step: the float64 physics state (qpos, qvel, warm
start), the observation (ours is float32: to float32 rounding), the reward (ours computed
in float32 from float32 fields) and the termination flag (exactly). Humanoid: gymnasium's
model is switched to Newton, as our task's is (``gmmil_jax.envs.mujoco``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from gmmil_jax import envs
from gmmil_jax.envs.engines import STATE_SPEC, CEngine
from gmmil_jax.envs.mujoco import MUJOCO_TASKS
from test_envs_mujoco import GYM_IDS, _gym_env  # the same gymnasium twins as the MJX tests
from test_run_folder import digest  # a run folder's hash, as the catalogue tests take it

TASKS = list(GYM_IDS)
STEPS = 200
# |Δx| / dt in float32: positions of O(1-10) m rounded to ~1e-6 m, divided by dt >= 0.008 s
REWARD_ATOL = {"reacher": 1e-5, "halfcheetah": 1e-3, "hopper": 1e-3, "walker2d": 1e-3,
               "ant": 1e-3, "humanoid": 2e-3}


def _gym_state(genv) -> np.ndarray:
    out = np.zeros(mujoco.mj_stateSize(genv.model, STATE_SPEC))
    mujoco.mj_getState(genv.model, genv.data, out, STATE_SPEC)
    return out


@pytest.fixture(scope="module")
def stepper():
    cache = {}

    def get(name):
        if name not in cache:
            task = MUJOCO_TASKS[name](backend="mujoco")
            cache[name] = (task, jax.jit(task.step))
        return cache[name]

    return get


@pytest.mark.parametrize("name", TASKS)
def test_rollout_matches_gymnasium_to_float64_roundoff(name, stepper):
    task, step = stepper(name)
    assert task.spec.backend == "mujoco" and isinstance(task.engine, CEngine)
    genv = _gym_env(name)
    rng = np.random.default_rng(7)
    low, high = task.spec.action_low, task.spec.action_high
    genv.reset(seed=11)
    for _ in range(5):  # into contact, with a warm start
        genv.step(rng.uniform(low, high, task.action_size).astype(np.float32))
    data = task.engine.data_from(genv.data)
    state = task._state_at(data)
    np.testing.assert_allclose(np.asarray(state.obs), genv._get_obs(), rtol=2e-7, atol=1e-6)
    terms_ours, terms_gym, worst = [], [], 0.0
    for t in range(STEPS):
        action = rng.uniform(low, high, task.action_size).astype(np.float32)
        state = step(state, jnp.asarray(action))
        obs, reward, terminated, _, _ = genv.step(action)
        ref = _gym_state(genv)
        ours = CEngine.state_vector(state.pipeline_state)
        err = np.max(np.abs(ours - ref) / (1.0 + np.abs(ref)))
        worst = max(worst, err)
        assert err <= 1e-12, f"{name} step {t}: state differs by {err:.2e}"
        np.testing.assert_allclose(
            np.asarray(state.obs), obs, rtol=1e-6, atol=1e-5, err_msg=f"{name} step {t}"
        )
        assert abs(float(state.reward) - reward) <= REWARD_ATOL[name], (t, state.reward, reward)
        terms_ours.append(bool(state.done))
        terms_gym.append(bool(terminated))
    assert terms_ours == terms_gym  # the same termination step (and every step after)


@pytest.mark.parametrize("name", TASKS)
def test_reset_is_gymnasiums_reset(name, stepper):
    """``from_qpos_qvel`` is gymnasium's ``mj_resetData`` + ``set_state`` (zero warm start)."""
    task, _ = stepper(name)
    genv = _gym_env(name)
    qpos, qvel = (np.asarray(x) for x in task.sample_qpos_qvel(jax.random.key(5)))
    state = jax.jit(task.from_qpos_qvel)(qpos, qvel)
    mujoco.mj_resetData(genv.model, genv.data)
    genv.set_state(qpos.astype(np.float64), qvel.astype(np.float64))
    np.testing.assert_array_equal(CEngine.state_vector(state.pipeline_state), _gym_state(genv))
    np.testing.assert_allclose(np.asarray(state.obs), genv._get_obs(), rtol=2e-7, atol=1e-6)


def test_batched_under_vmap_over_runs_equals_one_copy_at_a_time(stepper):
    """The trainer's shape: vmap(seeds) ∘ BatchedEnv(vmap(copies)): one host call, the same
    numbers as stepping each copy alone; only finished copies are reset."""
    env = envs.make("hopper", num_envs=3, backend="mujoco", max_episode_steps=4)
    task, step_one = stepper("hopper")
    keys = jax.random.split(jax.random.key(0), 2)
    states = jax.vmap(env.reset)(keys)
    actions = jax.random.uniform(jax.random.key(1), (6, 2, 3, 3), jnp.float32, -1, 1)
    step = jax.jit(jax.vmap(env.step))
    for t in range(6):
        before = states
        states = step(states, actions[t])
        for s in range(2):
            for i in range(3):
                one = jax.tree.map(lambda x: x[s, i], before)
                ref = step_one(one, actions[t, s, i])
                if float(states.done[s, i]) == 0:
                    np.testing.assert_array_equal(
                        np.asarray(states.pipeline_state.state[s, i]),
                        np.asarray(ref.pipeline_state.state),
                    )
                np.testing.assert_array_equal(
                    np.asarray(states.info["final_obs"][s, i]), np.asarray(ref.obs)
                )
    # the 4-step limit truncated every copy at t = 3; their new states are fresh resets
    assert np.all(np.asarray(states.info["steps"]) == 2)
    qpos = np.asarray(states.pipeline_state.qpos)
    assert np.all(np.isfinite(qpos)) and len(np.unique(qpos[..., 1])) == 6


def test_backend_choice_and_bad_input():
    assert envs.resolve_backend("auto") == ("mujoco" if jax.default_backend() == "cpu" else "mjx")
    assert envs.make("hopper", backend="mjx").spec.backend == "mjx"
    assert envs.make("cartpole").spec.backend == "jax"
    with pytest.raises(ValueError, match="unknown physics backend 'cuda'; valid backends: auto, mjx, mujoco"):
        envs.make("hopper", backend="cuda")
    with pytest.raises(ValueError, match="'cartpole' takes only 'auto'"):
        envs.make("cartpole", backend="mujoco")
    with pytest.raises(ValueError, match="brax's environments run on MJX only"):
        envs.make_raw("brax:hopper", backend="mujoco")


def test_unstable_simulation_is_one_clear_error(stepper):
    task, step = stepper("hopper")
    state = task._state_at(task.engine.forward(*task.sample_qpos_qvel(jax.random.key(0))))
    bits = np.asarray(state.pipeline_state.state).copy()
    vec = bits.view(np.float64)
    vec[1 + task.nq + 2] = 1e30  # qvel[2]: huge velocity -> MuJoCo's BADQACC warning
    bad = state.replace(pipeline_state=state.pipeline_state.replace(state=jnp.asarray(bits)))
    with pytest.raises(Exception, match="hopper: MuJoCo reports an unstable simulation"):
        jax.block_until_ready(step(bad, jnp.zeros(3, jnp.float32)))


def _engine_and_python_loop(name):
    """``(task, engine, python)``: two ``CEngine``s of ``name``'s task, the second forced
    onto the Python loop over copies (its host functions step in Python)."""
    task = MUJOCO_TASKS[name](backend="mujoco")
    engine, python = (
        CEngine(task.mj_model, name, task.frame_skip, task.host_fields, task.needs_cfrc_ext)
        for _ in range(2)
    )
    python._native = None
    return task, engine, python


@pytest.mark.parametrize("name", ["hopper", "humanoid"])
def test_c_loop_equals_the_python_loop_bit_for_bit(name):
    """The C loop over copies (cengine.c) makes the same MuJoCo calls as the Python loop."""
    from gmmil_jax.envs import engines

    if engines.native_loop() is None:
        pytest.skip("no C compiler: the Python loop is the only one")
    task, native, python = _engine_and_python_loop(name)
    assert native._native is not None
    n = 37  # not a multiple of the thread count
    keys = jax.random.split(jax.random.key(1), n)
    q, v = (np.asarray(x) for x in jax.vmap(task.sample_qpos_qvel)(keys))
    mask = np.arange(n) % 3 != 0
    d_n, d_p = native._host_forward(mask, q, v), python._host_forward(mask, q, v)
    for a, b in zip(jax.tree.leaves(d_n), jax.tree.leaves(d_p)):
        np.testing.assert_array_equal(a, b)
    state = np.asarray(native._host_forward(np.ones(n, bool), q, v).state)
    rng = np.random.default_rng(0)
    for _ in range(3):
        act = rng.uniform(task.spec.action_low, task.spec.action_high, (n, task.action_size))
        act = act.astype(np.float32)
        d_n, d_p = native._host_step(state, act), python._host_step(state, act)
        for a, b in zip(jax.tree.leaves(d_n), jax.tree.leaves(d_p)):
            np.testing.assert_array_equal(a, b)
        state = np.asarray(d_n.state)


@pytest.mark.parametrize("name", ["hopper", "humanoid"])
def test_ffi_targets_equal_the_python_loop_bit_for_bit(name):
    """The XLA FFI targets (cengine_ffi.cc), called from compiled code under one and two
    ``vmap``s and unbatched, give the Python loop's reset and step to the bit."""
    from gmmil_jax.envs import engines

    if engines.ffi_library() is None:
        pytest.skip("no C++ compiler: the C loop goes through jax.pure_callback")
    task, ffi, python = _engine_and_python_loop(name)
    assert ffi._slot is not None
    n = 37
    q, v = jax.vmap(task.sample_qpos_qvel)(jax.random.split(jax.random.key(1), n))
    mask = np.arange(n) % 3 != 0

    def same(ours, ref):
        for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(ref), strict=True):
            np.testing.assert_array_equal(np.asarray(a), b)

    reset = jax.jit(jax.vmap(ffi.reset_if))
    same(reset(jnp.asarray(mask), q, v), python._host_forward(mask, np.asarray(q), np.asarray(v)))
    data = reset(jnp.ones(n, bool), q, v)
    step = jax.jit(jax.vmap(ffi.step))
    rng = np.random.default_rng(0)
    for _ in range(3):
        act = rng.uniform(task.spec.action_low, task.spec.action_high, (n, task.action_size))
        act = act.astype(np.float32)
        ref = python._host_step(np.asarray(data.state), act)
        same(step(data, act), ref)
        same(jax.jit(jax.vmap(jax.vmap(ffi.step)))(*jax.tree.map(lambda x: x[None], (data, act))),
             jax.tree.map(lambda x: x[None], ref))  # fmt: skip
        same(jax.jit(ffi.step)(*jax.tree.map(lambda x: x[5], (data, act))),
             jax.tree.map(lambda x: x[5], ref))  # fmt: skip
        data = step(data, act)


def test_a_diverging_simulation_inside_a_run_stops_it_with_one_line(tmp_path, monkeypatch, capsys):
    """``python -m gmmil_jax.run`` on hopper (C engine): a copy's velocity blown up inside a
    compiled chunk makes MuJoCo itself report the divergence; the command answers with
    one line naming the task and the kept checkpoint (exit 2, no traceback), and the
    checkpoints saved before are unchanged to the byte."""
    from gmmil_jax import run as run_cli
    from gmmil_jax.envs import engines

    base = ["--env", "hopper", "--backend", "mujoco", "--algo", "true-reward",
            "--num-envs", "4", "--rollout-length", "20", "--eval-episodes", "1",
            "--chunk-size", "1", "--run-dir", str(tmp_path), "--name", "h"]  # fmt: skip
    assert run_cli.main([*base, "--iterations", "1"]) == 0
    ckpt = tmp_path / "h" / "checkpoints"
    before = digest(ckpt)
    capsys.readouterr()

    real = engines.CEngine.step
    huge = jnp.asarray(np.array([1e30]).view(np.uint32))  # float64 1e30 as its two words

    def diverging(self, data, action):  # every step after the resume: every copy explodes
        i = 1 + self.model.nq + 2  # qvel[2] (the state vector starts with time)
        return real(self, data.replace(state=data.state.at[2 * i : 2 * i + 2].set(huge)), action)

    monkeypatch.setattr(engines.CEngine, "step", diverging)
    run_cli._RUN.clear()
    rc = run_cli.main(["--run-dir", str(tmp_path), "--resume", "h", "--iterations", "3"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("error: hopper: MuJoCo reports an unstable"), err
    assert "keeps its checkpoint at iteration 1" in err[0] and str(tmp_path / "h") in err[0]
    assert digest(ckpt) == before


def test_physics_error_message_finds_the_line_in_xla_text():
    from gmmil_jax.envs import engines

    text = ("INTERNAL: CpuCallback error: Traceback (most recent call last):\n  File ...\n"
            "gmmil_jax.envs.engines.PhysicsError: ant: MuJoCo reports an unstable simulation "
            "in copies 0-3 (NaN)\n\nAt:\n  ...")  # fmt: skip
    assert engines.physics_error_message(RuntimeError(text)) == (
        "ant: MuJoCo reports an unstable simulation in copies 0-3 (NaN)"
    )
    assert engines.physics_error_message(RuntimeError("out of memory")) is None
    assert engines.physics_error_message(engines.PhysicsError("x: y")) == "x: y"

"""MuJoCo tasks (gmmil_jax.envs.mujoco) against gymnasium 1.4's v4 envs, side by side.

gymnasium steps the same XML on MuJoCo's C engine in float64; ours steps it on MJX in
float32. Every comparison starts both sides from the *same* state: gymnasium's
``mj_resetData`` + ``set_state(qpos, qvel)`` (an ``mj_forward``) on float32-representable
``qpos``/``qvel``, and that very ``MjData`` moved to MJX with ``mjx.put_data`` as our
``pipeline_state`` (its pytree type equals ``reset``'s, checked below, so one compiled
``step`` serves both). Humanoid: gymnasium's model is switched to the Newton solver too,
so that both sides simulate the same model. States come from gymnasium's own resets
followed by 0-40 random-action steps (so most hopper/walker2d/humanoid/halfcheetah states
touch the floor), plus small noise (``U(±1e-3)`` on ``qpos``, ``U(±1e-2)`` on ``qvel``);
where a trajectory terminated, the state before the terminating step is kept with that
step's action, so terminations are covered (plus hand-made states for ant's z > 1 and
hopper's |q̇| > 100 branches).

Ant: MJX 3.17 orients the friction pyramid of a plane-capsule contact differently from
MuJoCo's C engine when the capsule is steep (``_steep_capsule_contact``), which most of
ant's floor contacts are (lower legs). Those states are counted and only sanity-checked;
the tight comparison covers ant's other states (airborne, shallow contacts), its
rollouts run until the first steep contact, and its contact-force observation is checked
on the C engine's own contact solution (``test_ant_contact_forces_from_the_c_solution``).

Compile budget (CI: 2 loaded CPU cores): one ``jit`` of ``step`` per task (unbatched,
XLA's ``FAST_COMPILE`` preset: ~40% less compile time, the same arithmetic up to float32
rounding), reused by every check; the initial states need no compile (``put_data``);
``reset`` runs compiled inside the batched wrapper's step (auto-reset) for hopper; the
reset *distribution* is checked on ``sample_qpos_qvel`` (what ``reset`` feeds to
``from_qpos_qvel``), a tiny compile; the types of ``reset``'s output come from
``jax.eval_shape`` traces (no compile).

Tolerances ``|ours - gym| <= atol + rtol |gym|`` (float32 eps = 1.2e-7), per task, in
``TOL`` (one step) and ``ROLLOUT_TOL`` (20 steps); the comments there give the largest
errors observed, and the tolerances sit 5-20x above them. Where float32 rounding is
amplified:
* reacher (RK4, no contacts, 2 joints): a few ulps of O(1) quantities per substep.
* hopper, walker2d, ant without steep contacts: the Newton solve of contact and joint-limit
  forces of O(100) in float32; errors ~1e-6 (hopper, ant) to ~5e-5 (walker2d) on
  velocities.
* halfcheetah (Euler, 5 substeps): joint velocities of O(10) through contact and limit
  solves; ~1e-4. Over 20 steps its gait amplifies that to ~2e-2 (0.2% of the velocities):
  the loosest rollout tolerance.
* humanoid: ``cfrc_ext`` (contact forces of O(100) N in the observation) carries the
  solver's float32 residual directly, ~1e-2 absolute: it has its own tolerance.
* Rewards: Δx/dt divides a position error by dt (0.008-0.05 s).
Terminations must agree exactly, except for next states within the qpos tolerance of a
termination threshold (skipped; they must be rare).
"""

from __future__ import annotations

import dataclasses
import warnings

import gymnasium as gym
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from gmmil_jax import envs
from gmmil_jax.envs.base import Env, State
from gmmil_jax.envs.mujoco import MUJOCO_TASKS, gymnasium_asset_path, load_model
from gmmil_jax.envs.wrappers import BatchedEnv

GYM_IDS = {
    "reacher": "Reacher-v4",
    "halfcheetah": "HalfCheetah-v4",
    "hopper": "Hopper-v4",
    "walker2d": "Walker2d-v4",
    "ant": "Ant-v4",
    "humanoid": "Humanoid-v4",
}
TASKS = list(GYM_IDS)
N_STATES = 24
N_STATES_ANT = 48  # most of ant's floor contacts are steep-capsule ones (skipped)
ROLLOUT_STEPS = 20
FAST_COMPILE = {
    "xla_cpu_opt_preset": "CPU_OPT_PRESET_FAST_COMPILE",
    "xla_llvm_disable_expensive_passes": True,
}

# One step, per task: obs (atol, rtol), reward atol, the qpos distance to a termination
# threshold below which termination is not compared, and for ant/humanoid the contact
# forces in the observation (atol, rtol). [largest errors observed here]
TOL = {
    # [obs 8e-7, reward 1e-7]
    "reacher": {"obs": (1e-5, 1e-5), "reward": 1e-6, "qpos": 1e-5},
    # [obs 9e-5 (joint velocities of O(10)), reward 1.3e-6]
    "halfcheetah": {"obs": (1e-3, 1e-4), "reward": 2e-5, "qpos": 1e-4},
    # [obs 3.3e-6, reward 6e-7]
    "hopper": {"obs": (5e-5, 1e-5), "reward": 1e-5, "qpos": 1e-5},
    # [obs 5e-5, reward 2e-6]
    "walker2d": {"obs": (5e-4, 1e-4), "reward": 2e-5, "qpos": 1e-4},
    # [obs 2.4e-6, reward 1.3e-6; states without steep-capsule contacts]
    "ant": {"obs": (5e-5, 1e-5), "reward": 1e-5, "qpos": 1e-5, "cfrc": (1e-3, 0.0)},
    # [obs 3.6e-5, cfrc_ext 1.3e-2 on forces of O(100) N, reward 2.5e-6]
    "humanoid": {"obs": (5e-4, 1e-4), "reward": 2e-5, "qpos": 1e-4, "cfrc": (0.1, 1e-3)},
}
# 20-step rollouts: errors compound through contacts (halfcheetah's gait is the most
# sensitive: a contact made or missed by a float32 rounding). [largest errors observed]
ROLLOUT_TOL = {
    # [obs 1.5e-6, reward 1.4e-7]
    "reacher": {"obs": (2e-5, 1e-5), "reward": 2e-6},
    # [obs 1.9e-2, reward 3e-3]
    "halfcheetah": {"obs": (0.1, 1e-2), "reward": 0.02},
    # [obs 7e-6, reward 1.3e-6]
    "hopper": {"obs": (1e-4, 1e-5), "reward": 1e-5},
    # [obs 7e-5, reward 7e-6]
    "walker2d": {"obs": (1e-3, 1e-4), "reward": 1e-4},
    # [obs 2.2e-6, reward 1.4e-7; until the first steep-capsule contact]
    "ant": {"obs": (1e-4, 1e-5), "reward": 1e-5, "cfrc": (1e-3, 0.0)},
    # [obs 5e-5, cfrc_ext 6e-3, reward 4e-6]
    "humanoid": {"obs": (5e-4, 1e-4), "reward": 5e-5, "cfrc": (0.05, 1e-3)},
}
# Half-widths of the uniform reset noise (qpos, qvel); None: Gaussian (tasks.md).
UNIFORM_RESET = {
    "reacher": (0.1, 0.005),
    "halfcheetah": (0.1, None),
    "hopper": (5e-3, 5e-3),
    "walker2d": (5e-3, 5e-3),
    "ant": (0.1, None),
    "humanoid": (1e-2, 1e-2),
}
# Observation slices holding contact forces (checked with TOL[...]["cfrc"]).
CFRC_SLICE = {"ant": slice(27, 111), "humanoid": slice(292, 376)}


# ----------------------------------------------------------------------------- helpers
def _gym_env(name):
    kwargs = {"use_contact_forces": True} if name == "ant" else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make(GYM_IDS[name], **kwargs).unwrapped
    if name == "humanoid":
        env.model.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    return env


def _gym_set(genv, qpos, qvel):
    """Fresh data at (qpos, qvel): zero warm start, zero cfrc_ext, then mj_forward."""
    mujoco.mj_resetData(genv.model, genv.data)
    genv.set_state(np.asarray(qpos, np.float64), np.asarray(qvel, np.float64))


def _state_from_gym(genv, env) -> State:
    """Our State holding gymnasium's current MjData (put on MJX, float32)."""
    d = mjx.put_data(genv.model, genv.data, impl="jax")
    obs = np.asarray(genv._get_obs(), np.float32)
    return State(
        pipeline_state=d,
        obs=jnp.asarray(obs),
        reward=jnp.zeros((), jnp.float32),
        done=jnp.zeros((), jnp.float32),
        metrics={},
        info={},
    )


def _random_action(rng, env):
    low, high = env.spec.action_low, env.spec.action_high
    return rng.uniform(low, high, env.action_size).astype(np.float32)


def _gym_start_states(name, genv, env, n, seed):
    """``n`` (qpos, qvel, action) float32 triples from gymnasium trajectories (see top)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        genv.reset(seed=seed + i)
        q, v = genv.data.qpos.copy(), genv.data.qvel.copy()
        action = _random_action(rng, env)
        for _ in range(int(rng.integers(0, 41))):
            _, _, terminated, _, _ = genv.step(action)
            if terminated:
                break  # keep the pre-terminal (q, v) and the action that ended it
            q, v = genv.data.qpos.copy(), genv.data.qvel.copy()
            action = _random_action(rng, env)
        q = q + rng.uniform(-1e-3, 1e-3, q.shape)
        v = v + rng.uniform(-1e-2, 1e-2, v.shape)
        out.append((q.astype(np.float32), v.astype(np.float32), action))
    return out


def _extra_states(name, env):
    """Hand-made states ending through rarer branches: (float32 qpos, qvel, action)."""
    qpos = np.array(env.mj_model.qpos0, np.float32)
    qvel = np.zeros(env.nv, np.float32)
    action = np.zeros(env.action_size, np.float32)
    if name == "ant":  # in the air above z = 1
        qpos[2] = 1.1
    elif name == "hopper":  # the foot joint spinning at > 100 rad/s
        qvel[5] = 150.0
    else:
        return []
    return [(qpos, qvel, action)]


def _threshold_margin(name, qpos, qvel):
    """Distance of the next state to the nearest termination threshold (inf: none)."""
    z = qpos[1] if name in ("hopper", "walker2d") else qpos[2]
    if name == "hopper":
        state = np.abs(np.concatenate([qpos[2:], qvel]))
        return min(abs(z - 0.7), abs(abs(qpos[2]) - 0.2), float(np.min(np.abs(state - 100))))
    if name == "walker2d":
        return min(abs(z - 0.8), abs(z - 2.0), abs(abs(qpos[2]) - 1.0))
    if name == "ant":
        return min(abs(z - 0.2), abs(z - 1.0))
    if name == "humanoid":
        return min(abs(z - 1.0), abs(z - 2.0))
    return np.inf


def _floor_proximity(genv, qpos, qvel, action):
    """Geoms near gymnasium's floor over the step from (qpos, qvel), at the start and after
    each physics substep: (geom type, |z of the geom axis|, distance of the geom's lowest
    point to the floor minus the pair's contact margin) for spheres and capsules."""
    m = genv.model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.ctrl[:] = qpos, qvel, action
    mujoco.mj_forward(m, d)
    plane, sphere, capsule = (
        int(mujoco.mjtGeom.mjGEOM_PLANE),
        int(mujoco.mjtGeom.mjGEOM_SPHERE),
        int(mujoco.mjtGeom.mjGEOM_CAPSULE),
    )
    types = np.asarray(m.geom_type, int)
    (floor,) = np.flatnonzero(types == plane)
    geoms = [
        g
        for g in range(m.ngeom)
        if types[g] in (sphere, capsule)
        and (
            m.geom_contype[g] & m.geom_conaffinity[floor]
            or m.geom_contype[floor] & m.geom_conaffinity[g]
        )
    ]
    found = []
    for k in range(genv.frame_skip + 1):
        if k:
            mujoco.mj_step(m, d)
        normal = d.geom_xmat[floor].reshape(3, 3)[:, 2]
        for g in geoms:
            axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
            radius, half = (
                m.geom_size[g, 0],
                m.geom_size[g, 1] if types[g] == capsule else 0.0,
            )
            height = np.dot(d.geom_xpos[g] - d.geom_xpos[floor], normal)
            lowest = height - half * abs(np.dot(axis, normal)) - radius
            margin = m.geom_margin[g] + m.geom_margin[floor]
            found.append((int(types[g]), abs(float(np.dot(axis, normal))), float(lowest - margin)))
    return found


def _touches_floor(genv, qpos, qvel, action):
    return any(gap < 0 for _, _, gap in _floor_proximity(genv, qpos, qvel, action))


def _steep_capsule_contact(genv, qpos, qvel, action):
    """True if a capsule tilted more than ~53 deg from the floor comes near it in the step.

    MJX 3.17's plane-capsule collision orients the contact's tangent frame along the
    capsule axis projected on the plane only if that projection has norm >= 0.5 (tilt
    < 60 deg), else it falls back to a fixed world axis; MuJoCo's C engine always uses the
    projected axis. With pyramidal friction cones the pyramid is then rotated, and the
    contact forces differ (by ~10% of qacc in ant states). Contacts can be made at the
    intermediate RK4 stages of a substep, so "near" is within 0.02 of the contact margin
    (a leg tip moving at 2 m/s for one 0.01 s substep), and 0.6 instead of 0.5 leaves
    room for tilts that change within the step.
    """
    capsule = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
    return any(
        kind == capsule and np.sqrt(max(0.0, 1 - az * az)) < 0.6 and gap < 0.02
        for kind, az, gap in _floor_proximity(genv, qpos, qvel, action)
    )


def _obs_error_ok(name, ours, ref, tol=None):
    """Elementwise tolerance check; returns (ok, max abs error, max abs cfrc error)."""
    tol = tol or TOL[name]
    atol, rtol = tol["obs"]
    bound = np.full(ref.shape, atol) + rtol * np.abs(ref)
    err = np.abs(ours - ref)
    cfrc_err = 0.0
    if name in CFRC_SLICE:
        sl = CFRC_SLICE[name]
        c_atol, c_rtol = tol["cfrc"]
        bound[..., sl] = c_atol + c_rtol * np.abs(ref[..., sl])
        cfrc_err = float(err[..., sl].max())
        err_main = np.delete(err, np.arange(ref.shape[-1])[sl], axis=-1)
    else:
        err_main = err
    return bool(np.all(err <= bound)), float(err_main.max()), cfrc_err


def _types(tree):
    """Tree structure and (shape, dtype, weak_type) of every leaf, arrays or avals alike."""

    def leaf(x):
        aval = x if isinstance(x, jax.ShapeDtypeStruct) else jax.typeof(x)
        return tuple(x.shape), str(x.dtype), bool(aval.weak_type)

    return jax.tree.structure(tree), [leaf(x) for x in jax.tree.leaves(tree)]


class _Task:
    """One task's env, gymnasium twin and compiled step (built once per test module)."""

    def __init__(self, name):
        self.name = name
        self.env = MUJOCO_TASKS[name](backend="mjx")  # MJX against the C engine
        self.genv = _gym_env(name)
        self.traces = 0

        def counted_step(state, action):
            self.traces += 1  # runs only while tracing
            return self.env.step(state, action)

        self.step = jax.jit(counted_step, compiler_options=FAST_COMPILE)

    def gym_step(self, qpos, qvel, action):
        """From (qpos, qvel): our State, then both sides' (obs, reward, terminated)."""
        _gym_set(self.genv, qpos, qvel)
        state = _state_from_gym(self.genv, self.env)
        obs, reward, terminated, truncated, _ = self.genv.step(action)
        assert not truncated
        return state, (obs, reward, terminated)


@pytest.fixture(scope="module")
def tasks():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = _Task(name)
        return cache[name]

    return get


# ------------------------------------------------------------------------------- specs
@pytest.mark.parametrize("name", TASKS)
def test_spec_and_model(name, tasks):
    t = tasks(name)
    env, genv = t.env, t.genv
    cls = MUJOCO_TASKS[name]
    # the class-level spec states the model's bounds (the backend is the instance's choice)
    assert env.spec == dataclasses.replace(cls.spec, backend="mjx")
    assert env.spec.version == "v4" and not env.spec.discrete
    assert env.spec.max_episode_steps == (50 if name == "reacher" else 1000)
    expected_end = "never" if name in ("reacher", "halfcheetah") else "failure"
    assert env.spec.ends_on == expected_end
    assert env.observation_size == genv.observation_space.shape[0] == env.spec.obs_dim
    assert env.action_size == genv.action_space.shape[0]
    # gymnasium's bounds are the model's ctrlrange cast to float32
    np.testing.assert_array_equal(genv.action_space.low, np.float32(env.spec.action_low))
    np.testing.assert_array_equal(genv.action_space.high, np.float32(env.spec.action_high))
    assert env.frame_skip == genv.frame_skip and env.dt == pytest.approx(genv.dt)
    assert env.backend == "mjx"
    assert env.mj_model.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    assert envs.spec(name, backend="mjx") == env.spec


@pytest.mark.parametrize("name", TASKS)
def test_model_equals_gymnasiums_load_and_compiles_without_a_warning(name, tmp_path, monkeypatch):
    """``load_model`` against ``MjModel.from_xml_path`` (how gymnasium loads the asset):
    every numeric array equal, half_cheetah's deprecated ``settotalmass`` included, and no
    MuJoCo warning (MuJoCo appends each one to ./MUJOCO_LOG.TXT)."""
    xml_file = MUJOCO_TASKS[name].xml_file
    monkeypatch.chdir(tmp_path)
    model = load_model(xml_file)
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists(), (tmp_path / "MUJOCO_LOG.TXT").read_text()
    reference = mujoco.MjModel.from_xml_path(gymnasium_asset_path(xml_file))
    compared = 0
    for field in dir(reference):
        value = getattr(reference, field)
        if not field.startswith("_") and isinstance(value, np.ndarray):
            np.testing.assert_array_equal(getattr(model, field), value, err_msg=field)
            compared += 1
    assert compared > 100
    if name == "halfcheetah":
        assert model.body_mass.sum() == pytest.approx(14.0)


# ---------------------------------------------------------------------------- one step
@pytest.mark.parametrize("name", TASKS)
def test_one_step_matches_gymnasium(name, tasks):
    t = tasks(name)
    tol = TOL[name]
    worst = {"obs": 0.0, "cfrc": 0.0, "reward": 0.0}
    worst_steep = {"obs": 0.0, "cfrc": 0.0, "reward": 0.0}
    checked_done = skipped = n_done = n_contact = n_steep = 0
    n_states = N_STATES_ANT if name == "ant" else N_STATES
    states = _gym_start_states(name, t.genv, t.env, n_states, seed=1000)
    for qpos, qvel, action in states + _extra_states(name, t.env):
        in_contact = _touches_floor(t.genv, qpos, qvel, action)
        steep = _steep_capsule_contact(t.genv, qpos, qvel, action)
        state, (g_obs, g_reward, g_term) = t.gym_step(qpos, qvel, action)
        nxt = t.step(state, jnp.asarray(action))
        obs, reward, done = np.asarray(nxt.obs), float(nxt.reward), float(nxt.done)
        ok, obs_err, cfrc_err = _obs_error_ok(name, obs, g_obs)
        errors = {"obs": obs_err, "cfrc": cfrc_err, "reward": abs(reward - g_reward)}
        if steep and name == "ant":
            # the known MJX plane-capsule frame difference: same contacts, rotated friction
            # pyramid; only sanity is checked here (see _steep_capsule_contact)
            n_steep += 1
            worst_steep = {k: max(worst_steep[k], v) for k, v in errors.items()}
            assert np.all(np.isfinite(obs)) and errors["reward"] < 1.0
            continue
        n_contact += in_contact
        worst = {k: max(worst[k], v) for k, v in errors.items()}
        assert ok, f"{name}: obs differs from gymnasium by {np.abs(obs - g_obs).max():.3g}"
        assert errors["reward"] <= tol["reward"], (name, reward, g_reward)
        if _threshold_margin(name, t.genv.data.qpos, t.genv.data.qvel) < tol["qpos"]:
            skipped += 1
            continue
        assert done == float(g_term), (name, done, g_term)
        checked_done += 1
        n_done += int(g_term)
    print(
        f"{name}: one-step max errors {worst} over {checked_done + skipped} states "
        f"({n_contact} touching the floor); terminations {n_done}/{checked_done} "
        f"(skipped {skipped}); steep-capsule contacts {n_steep}, their errors {worst_steep}"
    )
    assert skipped <= N_STATES // 4
    if name != "reacher":
        assert n_contact >= 3, "too few contact states: the contact physics went unchecked"
    if name != "halfcheetah" and name != "reacher":
        assert n_done > 0, "no terminating state: the termination check is vacuous"


# ----------------------------------------------------------------------------- rollouts
def _steps_until_steep_contact(t, actions, qpos, qvel):
    """How many steps of gymnasium's trajectory precede the first steep-capsule contact."""
    genv = t.genv
    _gym_set(genv, qpos, qvel)
    for k, action in enumerate(actions):
        if _steep_capsule_contact(genv, genv.data.qpos.copy(), genv.data.qvel.copy(), action):
            return k
        genv.step(action)
    return len(actions)


@pytest.mark.parametrize("name", TASKS)
def test_rollout_matches_gymnasium(name, tasks):
    """20 steps under random actions from a gymnasium reset, each side left to run.

    Every task is included; ant only up to its first steep-capsule contact (the known MJX
    difference, see ``_steep_capsule_contact``), after which the trajectories part.
    """
    t = tasks(name)
    rng = np.random.default_rng(7)
    tol = ROLLOUT_TOL[name]
    worst = {"obs": 0.0, "cfrc": 0.0, "reward": 0.0}
    compared = 0
    for episode in range(2):
        t.genv.reset(seed=500 + episode)
        qpos = t.genv.data.qpos.astype(np.float32)
        qvel = t.genv.data.qvel.astype(np.float32)
        actions = [_random_action(rng, t.env) for _ in range(ROLLOUT_STEPS)]
        n_steps = ROLLOUT_STEPS
        if name == "ant":
            n_steps = _steps_until_steep_contact(t, actions, qpos, qvel)
        _gym_set(t.genv, qpos, qvel)
        state = _state_from_gym(t.genv, t.env)
        for action in actions[:n_steps]:
            g_obs, g_reward, g_term, _, _ = t.genv.step(action)
            state = t.step(state, jnp.asarray(action))
            obs = np.asarray(state.obs)
            ok, obs_err, cfrc_err = _obs_error_ok(name, obs, g_obs, tol)
            errors = {
                "obs": obs_err,
                "cfrc": cfrc_err,
                "reward": abs(float(state.reward) - g_reward),
            }
            worst = {k: max(worst[k], v) for k, v in errors.items()}
            assert ok, f"{name}: step {compared}: obs differs by {np.abs(obs - g_obs).max():.3g}"
            assert errors["reward"] <= tol["reward"], (name, float(state.reward), g_reward)
            compared += 1
            if g_term:
                break
    print(f"{name}: rollout max errors {worst} over {compared} steps")
    assert compared >= (4 if name == "ant" else 20)  # ant: the fall before touching down


def test_ant_contact_forces_from_the_c_solution(tasks):
    """Ant's contact-force observation and cost, given MuJoCo's own contact solution.

    Steep-capsule contacts make the MJX solve differ (see ``_steep_capsule_contact``), so
    this checks the rest of the path on the C engine's solved data: ``mj_forward`` +
    ``mj_rnePostConstraint`` in float64, the data put on MJX, ``mjx.rne_postconstraint``
    there (a small compile), then our observation of it vs gymnasium's ``_get_obs``.
    """
    t = tasks("ant")
    rne = jax.jit(lambda d: mjx.rne_postconstraint(t.env.mjx_model, d))
    n_forces = 0
    for qpos, qvel, action in _gym_start_states("ant", t.genv, t.env, 24, seed=2000):
        _gym_set(t.genv, qpos, qvel)
        t.genv.data.ctrl[:] = action
        mujoco.mj_forward(t.genv.model, t.genv.data)
        mujoco.mj_rnePostConstraint(t.genv.model, t.genv.data)
        if t.genv.data.ncon == 0:
            continue
        d = rne(mjx.put_data(t.genv.model, t.genv.data, impl="jax"))
        ref = t.genv.data.cfrc_ext
        np.testing.assert_allclose(np.asarray(d._impl.cfrc_ext), ref, rtol=1e-4, atol=1e-3)
        np.testing.assert_allclose(
            np.asarray(t.env._obs(d)), t.genv._get_obs(), rtol=1e-4, atol=1e-4
        )
        n_forces += int(np.any(np.abs(ref) > 1e-3))
    assert n_forces >= 5


# --------------------------------------------------------------------------- resets
@pytest.mark.parametrize("name", TASKS)
def test_reset_distribution_matches_gymnasium(name, tasks):
    t = tasks(name)
    env, genv = t.env, t.genv
    n_ours, n_gym = 512, 200
    keys = jax.random.split(jax.random.key(0), n_ours)
    q_ours, v_ours = (
        np.asarray(x, np.float64) for x in jax.jit(jax.vmap(env.sample_qpos_qvel))(keys)
    )
    q_gym, v_gym = [], []
    for i in range(n_gym):
        genv.reset(seed=i)
        q_gym.append(genv.data.qpos.copy())
        v_gym.append(genv.data.qvel.copy())
    q_gym, v_gym = np.asarray(q_gym), np.asarray(v_gym)
    for label, ours, ref in (("qpos", q_ours, q_gym), ("qvel", v_ours, v_gym)):
        assert ours.shape[1:] == ref.shape[1:]
        sd_ref = ref.std(0)
        const = sd_ref == 0
        # constant coordinates (reacher's target velocity) agree exactly
        np.testing.assert_array_equal(
            ours[:, const], np.broadcast_to(ref[0, const], ours[:, const].shape)
        )
        sd = np.sqrt((ours.var(0) * n_ours + ref.var(0) * n_gym) / (n_ours + n_gym))[~const]
        # 5 sigma of the difference of two sample means / sample stds (normal kurtosis,
        # which bounds the uniform's): ~1e-6 false alarms over all coordinates.
        mean_err = np.abs(ours.mean(0) - ref.mean(0))[~const]
        assert np.all(mean_err <= 5 * sd * np.sqrt(1 / n_ours + 1 / n_gym)), (
            name,
            label,
            mean_err / sd,
        )
        sd_err = np.abs(ours.std(0) - ref.std(0))[~const]
        assert np.all(sd_err <= 5 * sd * np.sqrt(0.5 * (1 / n_ours + 1 / n_gym))), (
            name,
            label,
            sd_err / sd,
        )
        # supports: uniform noise stays within its bound (tasks.md) around qpos0 / 0
        scale = UNIFORM_RESET[name][0 if label == "qpos" else 1]
        if scale is not None:
            center = genv.init_qpos if label == "qpos" else genv.init_qvel
            coords = slice(0, 2) if name == "reacher" else slice(None)  # the arm only
            for x in (ours, ref):
                assert np.all(np.abs(x - center)[:, coords] <= scale + 1e-6), (name, label)
    if name == "reacher":  # the target: uniform on the disc of radius 0.2
        assert np.all(np.linalg.norm(q_ours[:, 2:], axis=1) < 0.2)
        assert np.all(v_ours[:, 2:] == 0)


@pytest.mark.parametrize("name", TASKS)
def test_reset_and_step_share_one_type(name, tasks):
    """``reset`` (hence ``from_qpos_qvel``), ``put_data`` and ``step`` states have one
    pytree type (shapes, dtypes, weak types), so the compiled step never retraces."""
    t = tasks(name)
    _gym_set(t.genv, t.genv.init_qpos, t.genv.init_qvel)
    state = _state_from_gym(t.genv, t.env)
    nxt = t.step(state, jnp.zeros(t.env.action_size, jnp.float32))
    reset_type = jax.eval_shape(t.env.reset, jax.random.key(0))
    assert _types(state) == _types(reset_type) == _types(nxt)
    t.step(nxt, jnp.zeros(t.env.action_size, jnp.float32))
    assert t.traces == 1  # every earlier test stepped put_data states and step outputs


# ---------------------------------------------------------------------------- bad input
def test_bad_actions_raise(tasks):
    t = tasks("hopper")
    _gym_set(t.genv, t.genv.init_qpos, t.genv.init_qvel)
    state = _state_from_gym(t.genv, t.env)
    with pytest.raises(ValueError, match=r"hopper: expected a float action of shape \(3,\)"):
        t.env.step(state, jnp.zeros(4, jnp.float32))
    with pytest.raises(ValueError, match="got shape \\(2, 3\\)"):
        t.env.step(state, jnp.zeros((2, 3), jnp.float32))
    with pytest.raises(ValueError, match="dtype int32"):
        t.env.step(state, jnp.zeros(3, jnp.int32))
    with pytest.raises(ValueError, match="expected qpos"):
        t.env.from_qpos_qvel(jnp.zeros(5), jnp.zeros(6))


class _FixedStart(Env):
    """``env`` whose reset returns one given state (builds a wrapper state uncompiled)."""

    def __init__(self, env, state):
        self.env, self.state = env, state

    spec = property(lambda self: self.env.spec)
    observation_size = property(lambda self: self.env.observation_size)
    action_size = property(lambda self: self.env.action_size)
    backend = property(lambda self: self.env.backend)

    def reset(self, rng):
        return self.state

    def step(self, state, action):
        return self.env.step(state, action)


def test_batched_hopper_through_wrapper(tasks):
    """``envs.make("hopper", num_envs=2)`` steps, truncates and auto-resets.

    One compile: the wrapper's step, whose auto-reset runs the real ``reset`` (vmapped
    ``sample_qpos_qvel`` + ``from_qpos_qvel``). The start state carries the wrapper's own
    bookkeeping (its ``reset`` over a fixed inner state, uncompiled) and has the type of
    ``env.reset``'s output (checked by tracing). A 2-step limit makes step 2 truncate, so
    its observations are fresh resets: they must equal gymnasium's ``_get_obs`` there.
    """
    t = tasks("hopper")
    assert envs.make("hopper", num_envs=2).max_episode_steps == 1000
    env = envs.make("hopper", num_envs=2, max_episode_steps=2, backend="mjx")
    assert env.spec == t.env.spec and env.backend == "mjx"
    _gym_set(t.genv, t.genv.init_qpos, t.genv.init_qvel)
    inner = _state_from_gym(t.genv, t.env)
    state = BatchedEnv(_FixedStart(t.env, inner), 2).reset(jax.random.key(3))
    reset_type = jax.eval_shape(env.reset, jax.random.key(3))
    assert _types(state) == _types(reset_type)
    with pytest.raises(ValueError, match="batch of 2 actions"):
        env.step(state, jnp.zeros(3, jnp.float32))

    step = jax.jit(env.step, compiler_options=FAST_COMPILE)
    actions = jnp.asarray([[0.5, -0.5, 0.2], [-0.3, 0.1, 0.9]], jnp.float32)
    state = step(state, actions)
    _, (g_obs, g_reward, g_term) = t.gym_step(
        t.genv.init_qpos, t.genv.init_qvel, np.asarray(actions[1])
    )
    np.testing.assert_allclose(np.asarray(state.obs[1]), g_obs, atol=TOL["hopper"]["obs"][0])
    assert abs(float(state.reward[1]) - g_reward) <= TOL["hopper"]["reward"] and not g_term
    np.testing.assert_array_equal(np.asarray(state.info["steps"]), [1, 1])
    assert np.all(np.asarray(state.done) == 0)

    state = step(state, actions)
    np.testing.assert_array_equal(np.asarray(state.info["truncated"]), [1, 1])
    np.testing.assert_array_equal(np.asarray(state.info["terminated"]), [0, 0])
    np.testing.assert_array_equal(np.asarray(state.metrics["episode_length"]), [2, 2])
    np.testing.assert_array_equal(np.asarray(state.info["steps"]), [0, 0])
    qpos, qvel = np.asarray(state.pipeline_state.qpos), np.asarray(state.pipeline_state.qvel)
    assert not np.allclose(qpos[0], qpos[1])  # two different random resets
    for i in range(2):
        assert np.all(np.abs(qpos[i] - t.genv.init_qpos) <= 5e-3 + 1e-6)
        _gym_set(t.genv, qpos[i], qvel[i])
        np.testing.assert_allclose(np.asarray(state.obs[i]), t.genv._get_obs(), atol=1e-6)
    assert np.all(np.isfinite(np.asarray(state.info["final_obs"])))


# ---------------------------------------------------------------------------- registry
def test_registry_and_brax_names():
    for name in TASKS:
        assert name in envs.names()
    raw = envs.make_raw("brax:hopper")
    assert raw.spec.version == "brax" and raw.spec.obs_dim == raw.observation_size == 11
    assert raw.spec.ends_on == "failure" and raw.spec.action_dim == 3
    with pytest.raises(ValueError, match="unknown brax environment"):
        envs.make_raw("brax:nope")

"""The six MuJoCo tasks (gymnasium v4 semantics) on MJX, float32.

Each raw task loads gymnasium's own XML asset (``gymnasium/envs/mujoco/assets/``), builds
the ``mujoco.MjModel`` and its ``mjx.Model`` once per instance, and steps like
gymnasium's ``MujocoEnv.do_simulation``: ``ctrl = action`` (MuJoCo clamps it to
``actuator_ctrlrange``), ``frame_skip`` calls of ``mjx.step`` under ``lax.fori_loop``,
then ``mjx.rne_postconstraint`` (MuJoCo's ``mj_rnePostConstraint``) where ``cfrc_ext``
is observed (ant, humanoid). ``state.pipeline_state`` is the ``mjx.Data``. There is no
time limit here: ``state.done`` is 1.0 only on termination (an unhealthy state); the
limit (``spec.max_episode_steps``) is added by ``gmmil_jax.envs.wrappers``.

As in gymnasium, every quantity read from the data after a step that is not ``qpos`` or
``qvel`` (``xpos``, ``xipos``, ``cinert``, ``cvel``, ``qfrc_actuator``, ``cfrc_ext``) is
the one the integrator's last evaluation left there (for RK4: the fourth stage), not a
fresh forward pass at the new state. "Before the step" positions (ant's torso,
humanoid's centre of mass, reacher's fingertip) are read from the incoming data in the
same way, so they equal the previous step's "after" values (or the reset's
``mj_forward``). Reset observations of ``cfrc_ext`` are 0, as after gymnasium's
``mj_resetData`` + ``mj_forward``. ``dt = opt.timestep * frame_skip``;
``q = qpos``, ``q̇ = qvel``, ``x = q[0]``, ``‖·‖²`` a sum of squares:

===========  ==========  ================================================  ===============================================  ==================================
task         frame_skip  observation (dim)                                 reward                                           terminates when
===========  ==========  ================================================  ===============================================  ==================================
reacher      2 (0.02)    cos q[:2], sin q[:2], q[2:], q̇[:2],               −‖tip − target‖ (before the step) − ‖a‖²          never
                         tip − target (11)
halfcheetah  5 (0.05)    q[1:], q̇ (17)                                      Δx/dt − 0.1‖a‖²                                  never
hopper       4 (0.008)   q[1:], clip(q̇, ±10) (11)                          Δx/dt + 1 − 1e-3‖a‖²                             not (all \\|(q[2:], q̇)\\| < 100,
                                                                                                                            q[1] > 0.7, \\|q[2]\\| < 0.2)
walker2d     4 (0.008)   q[1:], clip(q̇, ±10) (17)                          Δx/dt + 1 − 1e-3‖a‖²                             not (0.8 < q[1] < 2, \\|q[2]\\| < 1)
ant          5 (0.05)    q[2:], q̇, clip(cfrc_ext, ±1) of 14 bodies (111)   Δx_torso/dt + 1 − 0.5‖a‖² − 5e-4‖clip(cfrc)‖²     not (q, q̇ finite, 0.2 ≤ q[2] ≤ 1)
humanoid     5 (0.015)   q[2:], q̇, cinert, cvel, qfrc_actuator,           1.25 Δx_com/dt + 5 − 0.1‖a‖²                     not (1 < q[2] < 2)
                         cfrc_ext (22+23+140+84+23+84 = 376)
===========  ==========  ================================================  ===============================================  ==================================

The healthy bonus is paid on every step, the terminal one included (v4). Resets, with
``q0 = qpos0`` of the model: reacher ``q = q0 + U(±0.1)``, then the target ``q[2:]``
uniform on the disc of radius 0.2 (gymnasium rejection-samples the square ``U(±0.2)²``
until ``‖g‖ < 0.2``: the same distribution), ``q̇ = U(±0.005)`` with the target's
``q̇ = 0``; halfcheetah and ant ``q = q0 + U(±0.1)``, ``q̇ = 0.1 N(0, 1)``; hopper and
walker2d ``U(±5e-3)`` on both; humanoid ``U(±1e-2)`` on both. (Free-joint quaternions
get the noise unnormalised, as in gymnasium.)

Humanoid: gymnasium's ``humanoid.xml`` selects the PGS solver, which MJX does not
implement, so this task switches the model to the **Newton** solver (all other options
as in the XML: RK4, 50 iterations). Every other XML is used as it is. MJX computes in
float32 and MuJoCo in float64, so trajectories agree with gymnasium over one step and
short horizons, not bit for bit over an episode (see ``tests/test_envs_mujoco.py``).

Known MJX difference (ant): MJX 3.17's plane-capsule collision aligns the contact's
tangent frame with the capsule axis projected on the floor only where that projection
has norm >= 0.5 (capsule tilted < 60 deg), and falls back to a fixed world axis
otherwise; MuJoCo's C engine always uses the projected axis. With pyramidal friction
cones the friction pyramid is then rotated, so contact forces of steep capsules (ant's
lower legs) differ from gymnasium's (one step: up to ~10% of ``qacc``). Planar models
(hopper, walker2d, halfcheetah) are unaffected (their capsules lie in the x-z plane, and
the pyramid is symmetric under the 90 deg rotation between the two frames); humanoid's
feet are spheres.

Physics profiles (``physics=`` of ``gmmil_jax.envs.make``; ``spec.physics_profile``).
**faithful**, the default, is everything above: gymnasium's XML as it is (humanoid's
solver aside), i.e. Newton with ``opt.iterations`` 100 (humanoid 50) and
``opt.ls_iterations`` 50, tolerance 1e-8, every contact pair the XML allows. **fast**
changes the compiled ``MjModel`` before ``mjx.put_model`` (``FastPhysics``, the class
attribute ``fast_physics``) and nothing else: integrator, timestep, frame skip, masses,
joints, actuators, observation, reward, termination and resets are the faithful ones.

===========  ===============================  ==================================================
task         Newton iterations / line search  candidate contacts (MJX evaluates all of them)
===========  ===============================  ==================================================
reacher      100 / 50 → 1 / 4                 unchanged: none
halfcheetah  100 / 50 → 1 / 4                 unchanged: 16, body-floor only in the XML
hopper       100 / 50 → 1 / 4                 unchanged: 11 (8 body-floor, 3 self pairs)
walker2d     100 / 50 → 1 / 4                 unchanged: 14, body-floor only in the XML
ant          100 / 50 → 1 / 4                 unchanged: 25, body-floor only in the XML
humanoid     50 / 50 → 1 / 4                  29 of 138: limb-limb pairs dropped (``conaffinity
                                              = 0`` on every geom but the floor), body-floor kept
===========  ===============================  ==================================================

1 / 4 are the settings of brax's own MJX ant and humanoid (brax also turns off
``eulerdamp`` and keeps only feet-floor contacts; neither is done here). Why they pay in
MJX: under ``vmap`` the line search is a fixed-length scan whose every iteration runs (its
``lax.cond`` becomes a select), the Newton ``while_loop`` runs until the slowest copy of
the batch stops, and every candidate contact is computed every step (no broadphase). The
faithful solve mostly stops early (capped at 4 / 8 iterations, hopper's random rollouts
stayed bit-identical), so most of its cost is spent in full-length line-search scans.
1 / 4 goes further: one Newton step from the warm start is an approximate solve, about
1e-2 of an observation's spread per step, compounding over an episode, so trajectories
part from the faithful ones within ~20 steps while returns and termination rates agree
(a slightly different simulator with the same statistics, not a faster copy). Hopper's
three self pairs never touched in 30 random episodes and dropping them did not change its
speed, so they stay. Speed and drift (from the same states and actions) are in
``benchmarks/NOTES.md`` item 19 and ``tests/test_physics_profiles.py``; the experts are
trained and recorded under faithful physics.

``make_brax_task(name)`` wraps one of brax's own MJX environments (``brax:<name>`` in
``gmmil_jax.envs.make``) with a ``TaskSpec``; those follow brax's definitions, not v4.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from gmmil_jax.envs.base import State, TaskEnv, TaskSpec, check_action, check_physics_profile
from gmmil_jax.envs.engines import CEngine, HostData, resolve_backend

__all__ = [
    "MUJOCO_TASKS",
    "Ant",
    "BraxTask",
    "CPU_ENV_STEPS_PER_S",
    "CPU_ENV_STEPS_PER_S_C",
    "FastPhysics",
    "HalfCheetah",
    "Hopper",
    "Humanoid",
    "Reacher",
    "Walker2d",
    "gymnasium_asset_path",
    "make_brax_task",
]


def gymnasium_asset_path(xml_file: str) -> str:
    """Path of ``xml_file`` among the installed gymnasium's MuJoCo assets.

    Found without importing ``gymnasium.envs.mujoco`` (whose import needs the rendering
    extras of ``gymnasium[mujoco]``); only the asset files are needed.
    """
    found = importlib.util.find_spec("gymnasium")
    if found is None or not found.submodule_search_locations:
        raise ImportError("the MuJoCo tasks load gymnasium's XML assets: install gymnasium==1.4.0")
    root = next(iter(found.submodule_search_locations))
    path = os.path.join(root, "envs", "mujoco", "assets", xml_file)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"gymnasium asset {xml_file} not found at {path}")
    return path


def _cfrc_ext(d: mjx.Data | HostData) -> jax.Array:
    """``cfrc_ext [nbody, 6]`` (MJX keeps it, like ``cinert``, in the JAX-specific ``_impl``)."""
    return d.cfrc_ext if isinstance(d, HostData) else d._impl.cfrc_ext


def _cinert(d: mjx.Data | HostData) -> jax.Array:
    """``cinert [nbody, 10]`` from the JAX-specific part of the data."""
    return d.cinert if isinstance(d, HostData) else d._impl.cinert


def _body_id(model: mujoco.MjModel, name: str) -> int:
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if i < 0:
        raise ValueError(f"body '{name}' not in the model")
    return int(i)


@dataclasses.dataclass(frozen=True)
class FastPhysics:
    """What the "fast" physics profile changes in a task's compiled ``MjModel``.

    Only solver effort and the set of candidate contacts: integrator, timestep, frame
    skip, masses, joints, actuators, observation, reward and termination are the
    faithful task's.
    """

    iterations: int
    """Newton iterations per physics step (``opt.iterations``; faithful: 100, humanoid 50)."""
    ls_iterations: int
    """Line-search iterations per Newton iteration (``opt.ls_iterations``; faithful: 50)."""
    floor_contacts_only: bool = False
    """Drop geom-geom contacts between the bodies (self-collisions): every geom but the
    floor gets ``conaffinity = 0``, so only body-floor contacts remain candidates."""

    def apply(self, model: mujoco.MjModel) -> None:
        """Change ``model`` in place (before ``mjx.put_model``)."""
        model.opt.iterations = self.iterations
        model.opt.ls_iterations = self.ls_iterations
        if self.floor_contacts_only:
            floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
            if floor < 0:
                raise ValueError("floor_contacts_only needs a geom named 'floor'")
            for g in range(model.ngeom):
                if g != floor:
                    model.geom_conaffinity[g] = 0
            model.geom_contype[floor] = 1
            model.geom_conaffinity[floor] = 1


class _MujocoTask(TaskEnv):
    """Shared plumbing: model loading, physics step, State construction.

    Subclasses set ``spec``, ``xml_file``, ``frame_skip``, ``needs_cfrc_ext``,
    ``host_fields`` and the hooks ``sample_qpos_qvel``, ``_obs`` and ``_reward_terminated``.
    ``backend`` picks who integrates (``gmmil_jax.envs.engines``): ``"mjx"`` (the data is
    an ``mjx.Data``) or ``"mujoco"`` (MuJoCo's C engine; a ``HostData`` with the fields in
    ``host_fields``); ``"auto"`` resolves by platform.
    """

    spec: TaskSpec
    xml_file: str
    frame_skip: int
    needs_cfrc_ext: bool = False
    host_fields: tuple[str, ...] = ("qpos", "qvel")
    """``MjData`` fields the observation and reward read (the C engine copies only these)."""

    fast_physics: FastPhysics = FastPhysics(iterations=1, ls_iterations=4)
    """What ``physics="fast"`` changes in this task's model (see the module docstring)."""

    def __init__(self, physics: str = "faithful", backend: str = "auto"):
        check_physics_profile(physics)
        backend = resolve_backend(backend)
        model = mujoco.MjModel.from_xml_path(gymnasium_asset_path(self.xml_file))
        self._configure(model)
        if physics == "fast":
            self.fast_physics.apply(model)
        ranges = np.asarray(model.actuator_ctrlrange, dtype=np.float64)
        if not model.actuator_ctrllimited.all() or not (ranges == ranges[0]).all():
            raise ValueError(f"{self.spec.name}: expected one ctrlrange shared by all actuators")
        # The instance spec takes its action bounds from the model; the class-level spec
        # states the same values so that they can be read without building the model.
        self.spec = dataclasses.replace(
            type(self).spec,
            action_low=float(ranges[0, 0]),
            action_high=float(ranges[0, 1]),
            physics_profile=physics,
            backend=backend,
        )
        if model.nu != self.spec.action_dim:
            raise ValueError(f"{self.spec.name}: model has {model.nu} actuators")
        self.mj_model = model
        self.mjx_model = mjx.put_model(model, impl="jax")
        self.backend_name = backend
        self.engine = (
            CEngine(model, self.spec.name, self.frame_skip, self.host_fields, self.needs_cfrc_ext)
            if backend == "mujoco"
            else None
        )
        self.dt = float(model.opt.timestep) * self.frame_skip
        self._qpos0 = np.asarray(model.qpos0, dtype=np.float32)

    def _configure(self, model: mujoco.MjModel) -> None:
        """Hook to adapt the compiled model before it goes to MJX (humanoid: solver); the
        "fast" profile's changes (``fast_physics``) are applied after it."""

    # --- sizes ---------------------------------------------------------------------
    backend_name = "mjx"

    @property
    def nq(self) -> int:
        return int(self.mj_model.nq)

    @property
    def nv(self) -> int:
        return int(self.mj_model.nv)

    # --- task hooks ----------------------------------------------------------------
    def sample_qpos_qvel(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The reset distribution: ``(qpos [nq], qvel [nv])`` float32 (``reset`` = this, then
        ``from_qpos_qvel``)."""
        raise NotImplementedError

    def _obs(self, d: mjx.Data) -> jax.Array:
        raise NotImplementedError

    def _reward_terminated(
        self, d0: mjx.Data, d1: mjx.Data, action: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        """(reward, terminated) of the step from data ``d0`` to ``d1`` under ``action``."""
        raise NotImplementedError

    def _uniform(self, key, shape, scale):
        return jax.random.uniform(key, shape, jnp.float32, minval=-scale, maxval=scale)

    # --- physics -------------------------------------------------------------------
    def physics_step(self, d: mjx.Data | HostData, action: jax.Array) -> mjx.Data | HostData:
        """``ctrl = action``; ``frame_skip`` physics steps; then the post-constraint RNE if used."""
        if self.engine is not None:
            return self.engine.step(d, action)
        d = d.replace(ctrl=jnp.asarray(action, jnp.float32))
        d = jax.lax.fori_loop(0, self.frame_skip, lambda _, d: mjx.step(self.mjx_model, d), d)
        if self.needs_cfrc_ext:
            d = mjx.rne_postconstraint(self.mjx_model, d)
        return d

    # --- brax API ------------------------------------------------------------------
    def from_qpos_qvel(self, qpos: jax.Array, qvel: jax.Array) -> State:
        """A ``State`` at generalised coordinates ``qpos [nq]``, velocities ``qvel [nv]``.

        Like gymnasium's ``set_state`` after ``mj_resetData``: fresh data with ``ctrl = 0``,
        then ``mjx.forward``. ``reward = done = 0`` even if the state is unhealthy.
        """
        qpos = jnp.asarray(qpos, jnp.float32)
        qvel = jnp.asarray(qvel, jnp.float32)
        if qpos.shape != (self.nq,) or qvel.shape != (self.nv,):
            raise ValueError(
                f"{self.spec.name}: expected qpos ({self.nq},) and qvel ({self.nv},), "
                f"got {qpos.shape} and {qvel.shape}."
            )
        if self.engine is not None:
            d = self.engine.forward(qpos, qvel)
        else:
            d = mjx.make_data(self.mjx_model).replace(qpos=qpos, qvel=qvel)
            d = mjx.forward(self.mjx_model, d)
        return self._state_at(d)

    def _state_at(self, d: mjx.Data | HostData) -> State:
        return State(
            pipeline_state=d,
            obs=self._obs(d).astype(jnp.float32),
            reward=jnp.zeros((), jnp.float32),
            done=jnp.zeros((), jnp.float32),
            metrics={},
            info={},
        )

    def reset(self, rng: jax.Array) -> State:
        return self.from_qpos_qvel(*self.sample_qpos_qvel(rng))

    def reset_if(self, rng: jax.Array, done: jax.Array) -> State:
        """``reset(rng)`` where ``done``; elsewhere any state of the right type (the batch
        wrapper keeps the stepped one there). The C engine computes only the ``done`` rows."""
        if self.engine is None:
            return self.reset(rng)
        qpos, qvel = self.sample_qpos_qvel(rng)
        return self._state_at(self.engine.reset_if(done > 0, qpos, qvel))

    def step(self, state: State, action: jax.Array) -> State:
        check_action(self.spec, action)
        action = jnp.asarray(action, jnp.float32)
        d0 = state.pipeline_state
        d1 = self.physics_step(d0, action)
        reward, terminated = self._reward_terminated(d0, d1, action)
        return State(
            pipeline_state=d1,
            obs=self._obs(d1).astype(jnp.float32),
            reward=jnp.asarray(reward, jnp.float32),
            done=jnp.asarray(terminated, jnp.float32),
            metrics=state.metrics,
            info=state.info,
        )


class Reacher(_MujocoTask):
    """Reacher, gymnasium v4 (never terminates; 50-step limit).

    obs ``[cos q0, cos q1, sin q0, sin q1, q2, q3 (target), q̇0, q̇1, tip − target (3)]``;
    reward ``−‖tip − target‖ − ‖a‖²`` with the distance read *before* the step (v4), from
    the incoming data: it equals ``−‖obs[8:11]‖`` of the previous observation. Reset
    ``q = q0 + U(±0.1)``, target uniform on the disc ``‖g‖ < 0.2``, ``q̇ = U(±0.005)``
    for the arm and 0 for the target. 2 MuJoCo steps of 0.01 s (RK4) per env step.
    """

    spec = TaskSpec(
        name="reacher",
        obs_dim=11,
        action_dim=2,
        discrete=False,
        max_episode_steps=50,
        ends_on="never",
        version="v4",
    )
    xml_file = "reacher.xml"
    frame_skip = 2
    host_fields = ("qpos", "qvel", "xpos")

    def __init__(self, physics: str = "faithful", backend: str = "auto"):
        super().__init__(physics, backend)
        self._tip = _body_id(self.mj_model, "fingertip")
        self._target = _body_id(self.mj_model, "target")

    def _tip_to_target(self, d):
        return d.xpos[self._tip] - d.xpos[self._target]

    def sample_qpos_qvel(self, key):
        k_q, k_r, k_th, k_v = jax.random.split(key, 4)
        qpos = self._qpos0 + self._uniform(k_q, (self.nq,), 0.1)
        # U(±0.2)² conditioned on ‖g‖ < 0.2 is uniform on the disc: r = 0.2 √u, θ ~ U(0, 2π).
        r = 0.2 * jnp.sqrt(jax.random.uniform(k_r, (), jnp.float32))
        th = jax.random.uniform(k_th, (), jnp.float32, maxval=2 * np.pi)
        qpos = qpos.at[-2:].set(jnp.stack([r * jnp.cos(th), r * jnp.sin(th)]))
        qvel = self._uniform(k_v, (self.nv,), 0.005).at[-2:].set(0.0)
        return qpos, qvel

    def _obs(self, d):
        theta = d.qpos[:2]
        return jnp.concatenate(
            [jnp.cos(theta), jnp.sin(theta), d.qpos[2:], d.qvel[:2], self._tip_to_target(d)]
        )

    def _reward_terminated(self, d0, d1, action):
        reward = -jnp.linalg.norm(self._tip_to_target(d0)) - jnp.sum(jnp.square(action))
        return reward, jnp.zeros((), bool)


class HalfCheetah(_MujocoTask):
    """HalfCheetah, gymnasium v4 (never terminates).

    obs ``[q[1:], q̇]`` (17); reward ``(x1 − x0)/dt − 0.1‖a‖²`` with ``x = q[0]``,
    ``dt = 0.05`` (5 Euler steps of 0.01 s). Reset ``q = q0 + U(±0.1)``,
    ``q̇ = 0.1 N(0, 1)``.
    """

    spec = TaskSpec(
        name="halfcheetah",
        obs_dim=17,
        action_dim=6,
        discrete=False,
        max_episode_steps=1000,
        ends_on="never",
        version="v4",
    )
    xml_file = "half_cheetah.xml"
    frame_skip = 5

    def sample_qpos_qvel(self, key):
        k_q, k_v = jax.random.split(key)
        qpos = self._qpos0 + self._uniform(k_q, (self.nq,), 0.1)
        qvel = 0.1 * jax.random.normal(k_v, (self.nv,), jnp.float32)
        return qpos, qvel

    def _obs(self, d):
        return jnp.concatenate([d.qpos[1:], d.qvel])

    def _reward_terminated(self, d0, d1, action):
        forward = (d1.qpos[0] - d0.qpos[0]) / self.dt
        return forward - 0.1 * jnp.sum(jnp.square(action)), jnp.zeros((), bool)


class _PlanarWalker(_MujocoTask):
    """Hopper and Walker2d: planar, ``q = [x, z, angle, joints...]``."""

    frame_skip = 4

    def sample_qpos_qvel(self, key):
        k_q, k_v = jax.random.split(key)
        qpos = self._qpos0 + self._uniform(k_q, (self.nq,), 5e-3)
        qvel = self._uniform(k_v, (self.nv,), 5e-3)
        return qpos, qvel

    def _obs(self, d):
        return jnp.concatenate([d.qpos[1:], jnp.clip(d.qvel, -10.0, 10.0)])

    def _healthy(self, d):
        raise NotImplementedError

    def _reward_terminated(self, d0, d1, action):
        forward = (d1.qpos[0] - d0.qpos[0]) / self.dt
        reward = forward + 1.0 - 1e-3 * jnp.sum(jnp.square(action))
        return reward, ~self._healthy(d1)


class Hopper(_PlanarWalker):
    """Hopper, gymnasium v4 (ends on failure).

    obs ``[q[1:], clip(q̇, ±10)]`` (11); reward ``Δx/dt + 1 − 1e-3‖a‖²`` (``dt = 0.008``,
    4 RK4 steps of 0.002 s; the +1 is paid on the terminal step too). Healthy iff every
    entry of ``(q[2:], q̇)`` lies in ``(−100, 100)``, ``z = q[1] > 0.7`` and
    ``|q[2]| < 0.2`` (all strict, NaN unhealthy). Reset ``U(±5e-3)`` on ``q`` and ``q̇``.
    """

    spec = TaskSpec(
        name="hopper",
        obs_dim=11,
        action_dim=3,
        discrete=False,
        max_episode_steps=1000,
        ends_on="failure",
        version="v4",
    )
    xml_file = "hopper.xml"

    def _healthy(self, d):
        state = jnp.concatenate([d.qpos[2:], d.qvel])
        z, angle = d.qpos[1], d.qpos[2]
        return (
            jnp.all((state > -100.0) & (state < 100.0)) & (z > 0.7) & (angle > -0.2) & (angle < 0.2)
        )


class Walker2d(_PlanarWalker):
    """Walker2d, gymnasium v4 (ends on failure).

    obs ``[q[1:], clip(q̇, ±10)]`` (17); reward ``Δx/dt + 1 − 1e-3‖a‖²`` (``dt = 0.008``).
    Healthy iff ``0.8 < z = q[1] < 2`` and ``−1 < q[2] < 1``. Reset ``U(±5e-3)``.
    """

    spec = TaskSpec(
        name="walker2d",
        obs_dim=17,
        action_dim=6,
        discrete=False,
        max_episode_steps=1000,
        ends_on="failure",
        version="v4",
    )
    xml_file = "walker2d.xml"

    def _healthy(self, d):
        z, angle = d.qpos[1], d.qpos[2]
        return (z > 0.8) & (z < 2.0) & (angle > -1.0) & (angle < 1.0)


class Ant(_MujocoTask):
    """Ant, gymnasium v4 with ``use_contact_forces=True`` (ends on failure; Ant-v1 layout).

    obs ``[q[2:] (13), q̇ (14), clip(cfrc_ext, ±1) (14 bodies × 6 = 84)]`` = 111; reward
    ``Δx_torso/dt + 1 − 0.5‖a‖² − 5e-4‖clip(cfrc_ext, ±1)‖²`` with the torso's ``xpos``
    (``dt = 0.05``, 5 RK4 steps of 0.01 s). Healthy iff ``q`` and ``q̇`` are finite and
    ``0.2 ≤ q[2] ≤ 1`` (inclusive). Reset ``q = q0 + U(±0.1)``, ``q̇ = 0.1 N(0, 1)``.

    Contacts of steeply tilted legs differ from gymnasium's through MJX's plane-capsule
    contact frame (see the module docstring).
    """

    spec = TaskSpec(
        name="ant",
        obs_dim=111,
        action_dim=8,
        discrete=False,
        max_episode_steps=1000,
        ends_on="failure",
        version="v4",
    )
    xml_file = "ant.xml"
    frame_skip = 5
    needs_cfrc_ext = True
    host_fields = ("qpos", "qvel", "xpos", "cfrc_ext")

    def __init__(self, physics: str = "faithful", backend: str = "auto"):
        super().__init__(physics, backend)
        self._torso = _body_id(self.mj_model, "torso")

    def sample_qpos_qvel(self, key):
        k_q, k_v = jax.random.split(key)
        qpos = self._qpos0 + self._uniform(k_q, (self.nq,), 0.1)
        qvel = 0.1 * jax.random.normal(k_v, (self.nv,), jnp.float32)
        return qpos, qvel

    def _contact_forces(self, d):
        return jnp.clip(_cfrc_ext(d), -1.0, 1.0)

    def _obs(self, d):
        return jnp.concatenate([d.qpos[2:], d.qvel, self._contact_forces(d).ravel()])

    def _reward_terminated(self, d0, d1, action):
        forward = (d1.xpos[self._torso, 0] - d0.xpos[self._torso, 0]) / self.dt
        ctrl_cost = 0.5 * jnp.sum(jnp.square(action))
        contact_cost = 5e-4 * jnp.sum(jnp.square(self._contact_forces(d1)))
        reward = forward + 1.0 - ctrl_cost - contact_cost
        z = d1.qpos[2]
        healthy = (
            jnp.all(jnp.isfinite(d1.qpos))
            & jnp.all(jnp.isfinite(d1.qvel))
            & (z >= 0.2)
            & (z <= 1.0)
        )
        return reward, ~healthy


class Humanoid(_MujocoTask):
    """Humanoid, gymnasium v4 (ends on failure), with the **Newton** solver instead of PGS.

    gymnasium's ``humanoid.xml`` asks for PGS, which MJX does not implement; the model is
    switched to Newton (iterations 50 and RK4 kept). obs ``[q[2:] (22), q̇ (23),
    cinert (14 × 10), cvel (14 × 6), qfrc_actuator (23), cfrc_ext (14 × 6)]`` = 376;
    reward ``1.25 Δx_com/dt + 5 − 0.1‖a‖²`` with the mass-weighted mean of the bodies'
    ``xipos`` (``dt = 0.015``, 5 RK4 steps of 0.003 s; the cost uses the unclamped
    ``ctrl = a``; actions in ``±0.4``). Healthy iff ``1 < q[2] < 2``. Reset ``U(±1e-2)``.
    """

    spec = TaskSpec(
        name="humanoid",
        obs_dim=376,
        action_dim=17,
        discrete=False,
        max_episode_steps=1000,
        ends_on="failure",
        version="v4",
        action_low=-0.4,
        action_high=0.4,
    )
    xml_file = "humanoid.xml"
    frame_skip = 5
    needs_cfrc_ext = True
    host_fields = ("qpos", "qvel", "xipos", "cinert", "cvel", "qfrc_actuator", "cfrc_ext")
    # 109 of its 138 candidate contacts come from limb-limb pairs (in gymnasium's XML
    # every geom collides with every one of a non-adjacent body); the 29 with the floor stay.
    fast_physics = FastPhysics(iterations=1, ls_iterations=4, floor_contacts_only=True)

    def __init__(self, physics: str = "faithful", backend: str = "auto"):
        super().__init__(physics, backend)
        mass = np.asarray(self.mj_model.body_mass, dtype=np.float64)
        self._mass_weights = (mass / mass.sum()).astype(np.float32)

    def _configure(self, model):
        model.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON

    def sample_qpos_qvel(self, key):
        k_q, k_v = jax.random.split(key)
        qpos = self._qpos0 + self._uniform(k_q, (self.nq,), 1e-2)
        qvel = self._uniform(k_v, (self.nv,), 1e-2)
        return qpos, qvel

    def _obs(self, d):
        return jnp.concatenate(
            [
                d.qpos[2:],
                d.qvel,
                _cinert(d).ravel(),
                d.cvel.ravel(),
                d.qfrc_actuator,
                _cfrc_ext(d).ravel(),
            ]
        )

    def _com_x(self, d):
        return jnp.dot(self._mass_weights, d.xipos[:, 0])

    def _reward_terminated(self, d0, d1, action):
        forward = 1.25 * (self._com_x(d1) - self._com_x(d0)) / self.dt
        reward = forward + 5.0 - 0.1 * jnp.sum(jnp.square(action))
        z = d1.qpos[2]
        return reward, ~((z > 1.0) & (z < 2.0))


MUJOCO_TASKS: dict[str, type[_MujocoTask]] = {
    "reacher": Reacher,
    "halfcheetah": HalfCheetah,
    "hopper": Hopper,
    "walker2d": Walker2d,
    "ant": Ant,
    "humanoid": Humanoid,
}

# Env steps/s of ``envs.make(task, B)`` under random actions on the 2-core CPU machine this
# project is tested on, per backend (benchmarks/env_throughput.py; measured while other
# jobs ran, so conservative). Used only for the warning before a long MuJoCo run on a CPU.
# C engine ('mujoco'), B = 1,000, machine loaded ~5x (env-throughput-backends-cpu-cpu.json):
CPU_ENV_STEPS_PER_S_C: dict[str, float] = {
    "reacher": 15000.0,
    "halfcheetah": 10000.0,
    "hopper": 4000.0,
    "walker2d": 2850.0,
    "ant": 1880.0,
    "humanoid": 1100.0,
}
# MJX, B = 128 (env-throughput-cpu-cpu.json):
CPU_ENV_STEPS_PER_S: dict[str, float] = {
    "reacher": 6395.0,
    "halfcheetah": 303.0,
    "hopper": 136.0,
    "walker2d": 41.0,
    "ant": 48.0,
    "humanoid": 37.0,
}


# ----------------------------------------------------------------------------- brax
_BRAX_NEVER_ENDS = {"halfcheetah", "humanoidstandup", "reacher", "pusher", "swimmer"}


def _strong(tree):
    """The same pytree with every leaf strongly typed (brax's step returns weak types)."""
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.asarray(x).dtype), tree)


class BraxTask(TaskEnv):
    """One of brax's own environments (``backend="mjx"``) behind a ``TaskSpec``.

    brax's definitions, not gymnasium v4 (``version="brax"``); 1000-step limit; actions
    checked with ``check_action``; reward, done, obs, metrics and the pipeline state cast
    to strong types so that ``reset`` and ``step`` states share one type.
    """

    def __init__(self, name: str):
        from brax import envs as brax_envs

        self.env = brax_envs.get_environment(name, backend="mjx")
        ranges = np.asarray(self.env.sys.actuator_ctrlrange, dtype=np.float64)
        low, high = (
            (float(ranges[:, 0].min()), float(ranges[:, 1].max())) if ranges.size else (-1.0, 1.0)
        )
        if low >= high:
            low, high = -1.0, 1.0
        # brax's observation_size runs an eager (uncompiled, slow) reset; trace one instead
        obs_dim = jax.eval_shape(self.env.reset, jax.random.key(0)).obs.shape[-1]
        self.spec = TaskSpec(
            name=f"brax:{name}",
            obs_dim=int(obs_dim),
            action_dim=int(self.env.action_size),
            discrete=False,
            max_episode_steps=1000,
            ends_on="never" if name in _BRAX_NEVER_ENDS else "failure",
            version="brax",
            action_low=low,
            action_high=high,
        )

    backend_name = "mjx"

    def _typed(self, state: State) -> State:
        return state.replace(
            pipeline_state=_strong(state.pipeline_state),
            obs=jnp.asarray(state.obs, jnp.float32),
            reward=jnp.asarray(state.reward, jnp.float32),
            done=jnp.asarray(state.done, jnp.float32),
            metrics={k: jnp.asarray(v, jnp.float32) for k, v in state.metrics.items()},
            info=_strong(state.info),
        )

    def reset(self, rng: jax.Array) -> State:
        return self._typed(self.env.reset(rng))

    def step(self, state: State, action: jax.Array) -> State:
        check_action(self.spec, action)
        return self._typed(self.env.step(state, jnp.asarray(action, jnp.float32)))


def make_brax_task(name: str) -> BraxTask:
    """``BraxTask(name)``, with a clear error for names brax does not know."""
    from brax import envs as brax_envs

    known = sorted(brax_envs._envs) if hasattr(brax_envs, "_envs") else []
    if known and name not in known:
        raise ValueError(f"unknown brax environment '{name}'; brax has: {', '.join(known)}")
    return BraxTask(name)

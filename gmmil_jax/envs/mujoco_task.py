"""What the six MuJoCo tasks share: the model, the physics profile, the physics step.

``MujocoTask`` loads gymnasium's XML asset (``gymnasium_asset_path``, ``load_model``),
builds the ``mujoco.MjModel`` and its ``mjx.Model`` once per instance, applies the physics
profile (``FastPhysics``) and steps the physics on a backend of ``gmmil_jax.envs.engines``
(MJX or MuJoCo's C engine). The tasks (observation, reward, termination, resets) are its
subclasses in ``gmmil_jax.envs.mujoco``.

Physics profiles (``physics=`` of ``gmmil_jax.envs.make``; ``spec.physics_profile``).
**faithful**, the default, is the tasks as ``gmmil_jax.envs.mujoco`` documents them:
gymnasium's XML as it is (humanoid's solver aside), i.e. Newton with ``opt.iterations``
100 (humanoid 50) and ``opt.ls_iterations`` 50, tolerance 1e-8, every contact pair the
XML allows. **fast**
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
from gmmil_jax.envs.mjx_cpu import use_hlo_cholesky_on_cpu

__all__ = [
    "FastPhysics",
    "MujocoTask",
    "body_id",
    "cfrc_ext",
    "cinert",
    "gymnasium_asset_path",
    "load_model",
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


def load_model(xml_file: str) -> mujoco.MjModel:
    """Compile gymnasium's asset ``xml_file`` into the ``MjModel`` that
    ``MjModel.from_xml_path`` gives (gymnasium's own load), every array equal.

    One attribute is applied apart: ``<compiler settotalmass="M">`` (half_cheetah's 14,
    which scales every body's mass and inertia so that they sum to M). MuJoCo 3.x
    deprecates it with a warning on each compile, written to stderr and to
    ``./MUJOCO_LOG.TXT`` of whoever runs the task, and will drop it (which would silently
    give halfcheetah a 21.2 kg cheetah). So the spec is compiled without it and the
    compiled model rescaled as the warning advises: ``mj_setTotalmass(model, M)``, then
    ``mj_setConst`` for the constants that depend on the masses.
    """
    spec = mujoco.MjSpec.from_file(gymnasium_asset_path(xml_file))
    total_mass = spec.compiler.settotalmass
    spec.compiler.settotalmass = -1.0  # MuJoCo's "unset"
    model = spec.compile()
    if total_mass > 0:
        mujoco.mj_setTotalmass(model, total_mass)
        mujoco.mj_setConst(model, mujoco.MjData(model))
    return model


def cfrc_ext(d: mjx.Data | HostData) -> jax.Array:
    """``cfrc_ext [nbody, 6]`` (MJX keeps it, like ``cinert``, in the JAX-specific ``_impl``)."""
    return d.cfrc_ext if isinstance(d, HostData) else d._impl.cfrc_ext


def cinert(d: mjx.Data | HostData) -> jax.Array:
    """``cinert [nbody, 10]`` from the JAX-specific part of the data."""
    return d.cinert if isinstance(d, HostData) else d._impl.cinert


def body_id(model: mujoco.MjModel, name: str) -> int:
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


class MujocoTask(TaskEnv):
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
        model = load_model(self.xml_file)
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
        if backend == "mjx":  # jaxlib < 0.11 on a CPU: a batched LAPACK Cholesky can hang
            use_hlo_cholesky_on_cpu()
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

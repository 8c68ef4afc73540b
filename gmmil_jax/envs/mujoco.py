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

Physics profiles (``physics=`` of ``gmmil_jax.envs.make``: **faithful**, the default, is
everything above; **fast** spends less solver effort), the model loading and the physics
step the tasks share are in ``gmmil_jax.envs.mujoco_task``; brax's own environments
(``brax:<name>``) in ``gmmil_jax.envs.brax_tasks``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from gmmil_jax.envs.base import TaskSpec
from gmmil_jax.envs.brax_tasks import BraxTask, make_brax_task
from gmmil_jax.envs.mujoco_task import (
    FastPhysics,
    MujocoTask,
    body_id,
    cfrc_ext,
    cinert,
    gymnasium_asset_path,
    load_model,
)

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
    "MujocoTask",
    "Reacher",
    "Walker2d",
    "gymnasium_asset_path",
    "load_model",
    "make_brax_task",
]


class Reacher(MujocoTask):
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
        self._tip = body_id(self.mj_model, "fingertip")
        self._target = body_id(self.mj_model, "target")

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


class HalfCheetah(MujocoTask):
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


class _PlanarWalker(MujocoTask):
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


class Ant(MujocoTask):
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
        self._torso = body_id(self.mj_model, "torso")

    def sample_qpos_qvel(self, key):
        k_q, k_v = jax.random.split(key)
        qpos = self._qpos0 + self._uniform(k_q, (self.nq,), 0.1)
        qvel = 0.1 * jax.random.normal(k_v, (self.nv,), jnp.float32)
        return qpos, qvel

    def _contact_forces(self, d):
        return jnp.clip(cfrc_ext(d), -1.0, 1.0)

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


class Humanoid(MujocoTask):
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
                cinert(d).ravel(),
                d.cvel.ravel(),
                d.qfrc_actuator,
                cfrc_ext(d).ravel(),
            ]
        )

    def _com_x(self, d):
        return jnp.dot(self._mass_weights, d.xipos[:, 0])

    def _reward_terminated(self, d0, d1, action):
        forward = 1.25 * (self._com_x(d1) - self._com_x(d0)) / self.dt
        reward = forward + 5.0 - 0.1 * jnp.sum(jnp.square(action))
        z = d1.qpos[2]
        return reward, ~((z > 1.0) & (z < 2.0))


MUJOCO_TASKS: dict[str, type[MujocoTask]] = {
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
# C engine ('mujoco'), B = 1,000, after the FFI targets (7d4f4eb), machine loaded 6-7x:
# benchmarks/results/env-throughput-backends-mujoco-cpu-cpu.json, 'ours_steps_per_s' of the
# 'r1-after' and 'r2-after' rows, the lower of the two, rounded down (reacher 87,014 /
# 82,681; halfcheetah 28,639 / 29,820; hopper 15,904 / 18,205; walker2d 8,508 / 13,073;
# ant 3,952 / 6,138; humanoid 3,249 / 4,579).
CPU_ENV_STEPS_PER_S_C: dict[str, float] = {
    "reacher": 82000.0,
    "halfcheetah": 28000.0,
    "hopper": 15000.0,
    "walker2d": 8500.0,
    "ant": 3900.0,
    "humanoid": 3200.0,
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

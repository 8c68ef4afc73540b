"""Classic-control tasks (gym v0 semantics) in pure JAX, float32.

Three raw single-environment tasks following brax's ``Env``/``State`` API. There is no
time limit here: ``state.done`` is 1.0 only on true termination; the 200-step limit
(``spec.max_episode_steps``) is added by ``gmmil_jax.envs.wrappers``. Actions are int32
scalars (categorical policy). ``state.pipeline_state`` is the float32 physics state.

CartPole (gym v0; ends on failure). State/obs ``[x, xd, th, thd]``; force ``F = +10``
for action 1, ``-10`` otherwise; ``g=9.8, m_c=1, m_p=0.1, l=0.5`` (half length),
``M = m_c + m_p``, ``tau=0.02``::

    temp = (F + m_p l thd^2 sin th) / M
    thdd = (g sin th - cos th temp) / (l (4/3 - m_p cos^2 th / M))
    xdd  = temp - m_p l thdd cos th / M
    explicit Euler: x += tau xd; xd += tau xdd; th += tau thd; thd += tau thdd

reward +1 on every step (terminal step included); terminates when ``|x| > 2.4`` or
``|th| > 12 deg``; reset ``U(-0.05, 0.05)^4``.

Acrobot (gym v0 observation layout; ends on success). State/obs ``[th1, th2, dth1,
dth2]`` (angles wrapped to ``[-pi, pi]``); actions 0/1/2 -> torque ``a = -1/0/+1`` (no
torque noise); links 1 m, 1 kg, COM 0.5, MOI 1, ``g=9.8``, "book" dynamics::

    d1 = m1 lc1^2 + m2 (l1^2 + lc2^2 + 2 l1 lc2 cos th2) + I1 + I2
    d2 = m2 (lc2^2 + l1 lc2 cos th2) + I2
    phi2 = m2 lc2 g cos(th1 + th2 - pi/2)
    phi1 = -m2 l1 lc2 dth2^2 sin th2 - 2 m2 l1 lc2 dth2 dth1 sin th2
           + (m1 lc1 + m2 l1) g cos(th1 - pi/2) + phi2
    ddth2 = (a + d2/d1 phi1 - m2 l1 lc2 dth1^2 sin th2 - phi2) / (m2 lc2^2 + I2 - d2^2/d1)
    ddth1 = -(d2 ddth2 + phi1) / d1

one classical RK4 step over ``dt = 0.2`` with the torque held constant, then wrap both
angles to ``[-pi, pi]``, clip ``dth1`` to ``+-4 pi`` and ``dth2`` to ``+-9 pi``;
terminal when ``-cos th1 - cos(th1 + th2) > 1``; reward -1 per step, 0 on the terminal
step; reset ``U(-0.1, 0.1)^4``.

MountainCar (gym v0; ends on success). State/obs ``[p, v]``; actions 0/1/2::

    v += (action - 1) 0.001 - 0.0025 cos(3 p);  v = clip(v, -0.07, 0.07)
    p += v;  p = clip(p, -1.2, 0.6);  if p == -1.2 and v < 0: v = 0

terminates when ``p >= 0.5`` and ``v >= 0``; reward -1 every step; reset
``p ~ U(-0.6, -0.4)``, ``v = 0``.

Every returned leaf is a strongly typed float32 array (reward and done included), so
``reset`` and ``step`` produce pytrees of identical structure, shapes and dtypes.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from gmmil_jax.envs.base import State, TaskEnv, TaskSpec, check_action

__all__ = ["CartPole", "Acrobot", "MountainCar", "CLASSIC_TASKS"]


class _ClassicEnv(TaskEnv):
    """Shared plumbing: sizes, backend, State construction."""

    spec: TaskSpec

    # --- task-specific hooks -------------------------------------------------------
    def _sample_state(self, key: jax.Array) -> jax.Array:
        raise NotImplementedError

    def _dynamics(self, s: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Return (next physics state, reward, terminated) as float32 arrays."""
        raise NotImplementedError

    def _obs(self, s: jax.Array) -> jax.Array:
        return s

    # --- brax API ------------------------------------------------------------------
    def from_state(self, physics_state: jax.Array) -> State:
        """A ``State`` starting from a given physics state vector (reward = done = 0).

        ``done`` is 0 even if ``physics_state`` is itself terminal, as after ``reset``.
        """
        s = jnp.asarray(physics_state, dtype=jnp.float32)
        if s.shape != (self.spec.obs_dim,):
            raise ValueError(
                f"{self.spec.name}: expected a physics state of shape ({self.spec.obs_dim},), "
                f"got {s.shape}."
            )
        return State(
            pipeline_state=s,
            obs=self._obs(s),
            reward=jnp.float32(0),
            done=jnp.float32(0),
            metrics={},
            info={},
        )

    def reset(self, rng: jax.Array) -> State:
        return self.from_state(self._sample_state(rng))

    def step(self, state: State, action: jax.Array) -> State:
        check_action(self.spec, action)
        action = jnp.asarray(action)
        s = jnp.asarray(state.pipeline_state, dtype=jnp.float32)
        ns, reward, terminated = self._dynamics(s, action)
        return State(
            pipeline_state=ns,
            obs=self._obs(ns),
            reward=jnp.asarray(reward, dtype=jnp.float32),
            done=jnp.asarray(terminated, dtype=jnp.float32),
            metrics={},
            info=state.info,
        )


class CartPole(_ClassicEnv):
    """CartPole, gym v0 semantics (ends on failure).

    ``F = +-10``; ``temp = (F + m_p l thd^2 sin th) / M``;
    ``thdd = (g sin th - cos th temp) / (l (4/3 - m_p cos^2 th / M))``;
    ``xdd = temp - m_p l thdd cos th / M``; explicit Euler with ``tau = 0.02`` (positions
    updated with the old velocities). Reward +1 every step including the terminal one;
    terminal when ``|x| > 2.4`` or ``|th| > 12 deg``. Reset ``U(-0.05, 0.05)^4``.
    """

    spec = TaskSpec(
        name="cartpole",
        obs_dim=4,
        action_dim=2,
        discrete=True,
        max_episode_steps=200,
        ends_on="failure",
        version="v0",
    )

    gravity = 9.8
    masscart = 1.0
    masspole = 0.1
    length = 0.5  # half the pole length
    force_mag = 10.0
    tau = 0.02
    x_threshold = 2.4
    theta_threshold = 12 * 2 * math.pi / 360

    def _sample_state(self, key):
        return jax.random.uniform(key, (4,), jnp.float32, minval=-0.05, maxval=0.05)

    def _dynamics(self, s, action):
        x, x_dot, theta, theta_dot = s[0], s[1], s[2], s[3]
        total_mass = self.masspole + self.masscart
        polemass_length = self.masspole * self.length
        force = jnp.where(action == 1, jnp.float32(self.force_mag), jnp.float32(-self.force_mag))
        cos_t = jnp.cos(theta)
        sin_t = jnp.sin(theta)
        temp = (force + polemass_length * theta_dot**2 * sin_t) / total_mass
        thetaacc = (self.gravity * sin_t - cos_t * temp) / (
            self.length * (4.0 / 3.0 - self.masspole * cos_t**2 / total_mass)
        )
        xacc = temp - polemass_length * thetaacc * cos_t / total_mass
        ns = jnp.stack(
            [
                x + self.tau * x_dot,
                x_dot + self.tau * xacc,
                theta + self.tau * theta_dot,
                theta_dot + self.tau * thetaacc,
            ]
        ).astype(jnp.float32)
        terminated = (
            (ns[0] < -self.x_threshold)
            | (ns[0] > self.x_threshold)
            | (ns[2] < -self.theta_threshold)
            | (ns[2] > self.theta_threshold)
        )
        return ns, jnp.float32(1.0), terminated


def _wrap(x: jax.Array, m: float, M: float) -> jax.Array:
    """Wrap into ``[m, M]`` like repeated ``x -= (M - m)`` while ``x > M`` (and ``+=`` while
    ``x < m``), with the number of repetitions computed in closed form."""
    diff = M - m
    x = jnp.where(x > M, x - diff * jnp.ceil((x - M) / diff), x)
    x = jnp.where(x < m, x + diff * jnp.ceil((m - x) / diff), x)
    return x


class Acrobot(_ClassicEnv):
    """Acrobot, gym v0 observation layout ``[th1, th2, dth1, dth2]`` (ends on success).

    Torque ``a = action - 1`` in {-1, 0, +1}, no noise; "book" dynamics (see the module
    docstring) integrated by one RK4 step over ``dt = 0.2`` with ``a`` held constant;
    angles then wrapped to ``[-pi, pi]``, ``dth1`` clipped to ``+-4 pi``, ``dth2`` to
    ``+-9 pi``. Terminal when ``-cos th1 - cos(th1 + th2) > 1``; reward -1 per step and 0
    on the terminal step. Reset ``U(-0.1, 0.1)^4``.
    """

    spec = TaskSpec(
        name="acrobot",
        obs_dim=4,
        action_dim=3,
        discrete=True,
        max_episode_steps=200,
        ends_on="success",
        version="v0",
    )

    dt = 0.2
    link_length_1 = 1.0
    link_mass_1 = 1.0
    link_mass_2 = 1.0
    link_com_pos_1 = 0.5
    link_com_pos_2 = 0.5
    link_moi = 1.0
    gravity = 9.8
    max_vel_1 = 4 * math.pi
    max_vel_2 = 9 * math.pi

    def _sample_state(self, key):
        return jax.random.uniform(key, (4,), jnp.float32, minval=-0.1, maxval=0.1)

    def _dsdt(self, s: jax.Array, a: jax.Array) -> jax.Array:
        m1, m2 = self.link_mass_1, self.link_mass_2
        l1 = self.link_length_1
        lc1, lc2 = self.link_com_pos_1, self.link_com_pos_2
        I1 = I2 = self.link_moi
        g = self.gravity
        theta1, theta2, dtheta1, dtheta2 = s[0], s[1], s[2], s[3]
        d1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * jnp.cos(theta2)) + I1 + I2
        d2 = m2 * (lc2**2 + l1 * lc2 * jnp.cos(theta2)) + I2
        phi2 = m2 * lc2 * g * jnp.cos(theta1 + theta2 - math.pi / 2.0)
        phi1 = (
            -m2 * l1 * lc2 * dtheta2**2 * jnp.sin(theta2)
            - 2 * m2 * l1 * lc2 * dtheta2 * dtheta1 * jnp.sin(theta2)
            + (m1 * lc1 + m2 * l1) * g * jnp.cos(theta1 - math.pi / 2.0)
            + phi2
        )
        ddtheta2 = (a + d2 / d1 * phi1 - m2 * l1 * lc2 * dtheta1**2 * jnp.sin(theta2) - phi2) / (
            m2 * lc2**2 + I2 - d2**2 / d1
        )
        ddtheta1 = -(d2 * ddtheta2 + phi1) / d1
        return jnp.stack([dtheta1, dtheta2, ddtheta1, ddtheta2])

    def _dynamics(self, s, action):
        torque = action.astype(jnp.float32) - 1.0
        dt = self.dt
        k1 = self._dsdt(s, torque)
        k2 = self._dsdt(s + dt / 2.0 * k1, torque)
        k3 = self._dsdt(s + dt / 2.0 * k2, torque)
        k4 = self._dsdt(s + dt * k3, torque)
        ns = s + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        ns = jnp.stack(
            [
                _wrap(ns[0], -math.pi, math.pi),
                _wrap(ns[1], -math.pi, math.pi),
                jnp.clip(ns[2], -self.max_vel_1, self.max_vel_1),
                jnp.clip(ns[3], -self.max_vel_2, self.max_vel_2),
            ]
        ).astype(jnp.float32)
        terminated = -jnp.cos(ns[0]) - jnp.cos(ns[1] + ns[0]) > 1.0
        reward = jnp.where(terminated, jnp.float32(0.0), jnp.float32(-1.0))
        return ns, reward, terminated


class MountainCar(_ClassicEnv):
    """MountainCar, gym v0 semantics (ends on success).

    ``v += (action - 1) 0.001 - 0.0025 cos(3 p)``, clipped to ``+-0.07``; ``p += v``,
    clipped to ``[-1.2, 0.6]``; ``v = 0`` if ``p == -1.2`` and ``v < 0`` (inelastic left
    wall). Terminal when ``p >= 0.5`` and ``v >= 0``; reward -1 every step. Reset
    ``p ~ U(-0.6, -0.4)``, ``v = 0``.
    """

    spec = TaskSpec(
        name="mountaincar",
        obs_dim=2,
        action_dim=3,
        discrete=True,
        max_episode_steps=200,
        ends_on="success",
        version="v0",
    )

    min_position = -1.2
    max_position = 0.6
    max_speed = 0.07
    goal_position = 0.5
    goal_velocity = 0.0
    force = 0.001
    gravity = 0.0025

    def _sample_state(self, key):
        p = jax.random.uniform(key, (), jnp.float32, minval=-0.6, maxval=-0.4)
        return jnp.stack([p, jnp.float32(0.0)])

    def _dynamics(self, s, action):
        position, velocity = s[0], s[1]
        push = (action.astype(jnp.float32) - 1.0) * self.force
        velocity = velocity + push + jnp.cos(3 * position) * (-self.gravity)
        velocity = jnp.clip(velocity, -self.max_speed, self.max_speed)
        position = jnp.clip(position + velocity, self.min_position, self.max_position)
        velocity = jnp.where(
            (position == jnp.float32(self.min_position)) & (velocity < 0),
            jnp.float32(0.0),
            velocity,
        )
        ns = jnp.stack([position, velocity]).astype(jnp.float32)
        terminated = (position >= self.goal_position) & (velocity >= self.goal_velocity)
        return ns, jnp.float32(-1.0), terminated


CLASSIC_TASKS: dict[str, type[_ClassicEnv]] = {
    "cartpole": CartPole,
    "acrobot": Acrobot,
    "mountaincar": MountainCar,
}


def mountaincar_energy(obs: jax.Array) -> jax.Array:
    """Mechanical energy of MountainCar ``obs [..., 2]``, scaled to O(10): a shaping potential.

    E(p, v) = 0.5 v² + (gravity / 3) (sin 3p + 1); the dynamics' gravity term
    −gravity·cos 3p is −dE/dp. Multiplied by 1e4 so one pump swing is worth a few units.
    """
    p, v = obs[..., 0], obs[..., 1]
    return 1e4 * (0.5 * v**2 + MountainCar.gravity / 3.0 * (jnp.sin(3.0 * p) + 1.0))


POTENTIALS = {"mountaincar-energy": mountaincar_energy}
"""Shaping potentials Φ(obs) by name, for potential-based reward shaping of experts."""

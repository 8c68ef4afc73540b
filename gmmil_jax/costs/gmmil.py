"""GMMIL: the MMD witness as the cost (Kim & Park, Algorithm 1 and "multiple updates").

With the policy batch X = {x_i} (N pairs), the expert set Y = {y_j} (M pairs) and
features x = standardise([s, a]), the cost of a pair z is the normalised witness

    c(z) = f(z) / MMD,   f(z) = 1/N Σ_i w_i k(x_i, z) − 1/M Σ_j k(y_j, z),
    MMD² = 1/N² Σ_ii' w_i w_i' k(x_i, x_i') + 1/M² Σ_jj' k(y_j, y_j') − 2/(NM) Σ_ij w_i k(x_i, y_j)

where w_i = 1 for plain GMMIL and w_i = π_θ(a_i|s_i)/π_0(a_i|s_i) for the k-th of several
TRPO updates on one batch (the paper's c*: its extra term (1/N)Σ(w_i − 1)k(x_i, z) folded
into the first sum; its norm is the reweighted MMD). The kernel is the sum of two
Gaussians with bandwidths σ₁ = median ‖y − x⁰‖² (expert vs the *initial* policy's batch)
and σ₂ = median ‖y − y'‖² (within the expert set; by default over all M² ordered pairs,
the zero self-distances included, as the authors' code does: ``sigma2_pairs``). The
reward is −c, shifted by its batch extreme to be ≥ 0 on tasks that end on failure and
≤ 0 on tasks that end on success.

The authors' code also appends a constant 1 to x and divides by the dimension; both leave
the median-heuristic kernel unchanged (a constant feature adds nothing to distances, and
the median scales with them), so they are omitted.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from gmmil_jax import kernels
from gmmil_jax.config import GMMILConfig
from gmmil_jax.costs.base import CostLearner
from gmmil_jax.costs.features import raw_features, sign_shift, weighted_stats
from gmmil_jax.envs.base import TaskSpec
from gmmil_jax.networks import ObsStats, standardize


@flax.struct.dataclass
class GMMILState:
    """Expert features and the kernel, per run."""

    expert_x: jax.Array
    """[M, D] standardised expert features."""
    expert_w: jax.Array
    """[M] 1 for a real pair, 0 for padding."""
    feature_stats: ObsStats
    """Standardisation of [s, a] (the expert's mean and std)."""
    bandwidths: jax.Array
    """[2] σ₁ (expert vs policy), σ₂ (within expert)."""
    sum_yy: jax.Array
    """Σ_jj' k(y_j, y_j') over the expert set (constant while the bandwidths are)."""
    iteration: jax.Array
    key: jax.Array


def _mmd2(state: GMMILState, w: jax.Array, sx: jax.Array, sy: jax.Array) -> jax.Array:
    """Biased MMD² from the policy's kernel sums at its own pairs: ``sx [N]`` over the
    policy (weights ``w [N]``), ``sy [N]`` over the expert."""
    m = jnp.sum(state.expert_w)
    n = float(w.shape[0])  # n² of a MuJoCo batch (50,000²) overflows a Python int cast to int32
    return jnp.dot(w, sx) / n**2 + state.sum_yy / m**2 - 2.0 * jnp.dot(w, sy) / (n * m)


def _normalised_witness(state, n: int, sz_x, sz_y, mmd2) -> jax.Array:
    """c(z) = (1/N Σ_i w_i k(x_i, z) − 1/M Σ_j k(y_j, z)) / MMD from the kernel sums at z."""
    m = jnp.sum(state.expert_w)
    return (sz_x / float(n) - sz_y / m) / jnp.sqrt(jnp.maximum(mmd2, 1e-12))


def witness(
    state: GMMILState,
    x: jax.Array,
    z: jax.Array,
    weights: jax.Array | None = None,
    block_size: int = kernels.DEFAULT_BLOCK,
    precision="highest",
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The normalised witness of a policy batch, at pairs inside or outside it.

    ``x [N, D]``: the batch's standardised features (``weights [N]``, ones by default);
    ``z [L, D]``: where to evaluate it. Returns ``(c(z) [L], c(x) [N], MMD²)`` with c as in
    the module docstring; the reward TRPO sees at z is ``−c(z) + shift_offset(−c(x))``
    (features.py). For probing a trained cost (experiments/witness_probe.py); the training
    reward computes c(x) alone.
    """
    w = jnp.ones(x.shape[0], x.dtype) if weights is None else weights
    kw = dict(block_size=block_size, precision=precision)

    bw = state.bandwidths

    def sums(points):  # over the batch, over the expert set
        return (
            kernels.kernel_sums(points, x, bw, w, **kw),
            kernels.kernel_sums(points, state.expert_x, bw, state.expert_w, **kw),
        )

    # at the batch's own pairs as the reward computes them: the symmetric policy sums
    sx = kernels.symmetric_kernel_sums(x, bw, w, **kw)
    sy = kernels.kernel_sums(x, state.expert_x, bw, state.expert_w, **kw)
    mmd2 = _mmd2(state, w, sx, sy)
    n = x.shape[0]
    c_z = _normalised_witness(state, n, *sums(z), mmd2)
    return c_z, _normalised_witness(state, n, sx, sy, mmd2), mmd2


def make_gmmil(spec: TaskSpec, config: GMMILConfig, mesh=None) -> CostLearner:
    """The GMMIL cost learner (see the module docstring)."""
    kw = dict(block_size=config.block_size, precision=config.precision)

    def features(state_stats, obs, actions):
        x = raw_features(spec, obs, actions)
        return standardize(x.reshape(-1, x.shape[-1]), state_stats)

    def expert_sum(y, w, bw):
        return jnp.dot(w, kernels.kernel_sums(y, y, bw, w, **kw))

    def init(key, expert, first_batch):
        k_med1, k_med2, key = jax.random.split(key, 3)
        raw = raw_features(spec, expert.obs, expert.actions)
        stats = weighted_stats(raw, expert.weights)
        y = standardize(raw, stats)
        x0 = features(stats, first_batch.obs, first_batch.action)
        sigma1 = kernels.median_sq_distance(
            y, x0, k_med1, config.median_samples, x_weights=expert.weights
        )
        sigma2 = kernels.median_sq_distance(
            y, None, k_med2, config.median_samples, x_weights=expert.weights,
            pairs=config.sigma2_pairs,
        )
        bw = jnp.stack([sigma1, sigma2])
        if config.bandwidths:  # fixed by the user instead of the median heuristic
            bw = jnp.asarray(config.bandwidths, jnp.float32)
        return GMMILState(
            y, expert.weights, stats, bw, expert_sum(y, expert.weights, bw), jnp.int32(0), key
        )

    def reward(state, batch, weights=None):
        x = features(state.feature_stats, batch.obs, batch.action)
        n = x.shape[0]
        w = jnp.ones(n, x.dtype) if weights is None else weights.reshape(-1)
        if mesh is None:  # the policy-policy sums are symmetric: half the kernel blocks
            sx = kernels.symmetric_kernel_sums(x, state.bandwidths, w, **kw)
            sy = kernels.kernel_sums(x, state.expert_x, state.bandwidths, state.expert_w, **kw)
        else:
            sx, sy = kernels.embedding_sums(
                x, x, state.expert_x, state.bandwidths, w, state.expert_w, mesh=mesh, **kw
            )
        mmd2 = _mmd2(state, w, sx, sy)
        cost = _normalised_witness(state, n, sx, sy, mmd2)
        r = sign_shift(-cost, spec.ends_on).reshape(batch.reward.shape)
        return r, dict(mmd2=mmd2, sigma1=state.bandwidths[0], sigma2=state.bandwidths[1])

    def update(state, batch):
        it = state.iteration + 1
        if config.bandwidth_update_every <= 0:
            return state.replace(iteration=it), {}
        key, k_med = jax.random.split(state.key)
        x = features(state.feature_stats, batch.obs, batch.action)
        new_sigma1 = kernels.median_sq_distance(
            state.expert_x, x, k_med, config.median_samples, x_weights=state.expert_w
        )
        refresh = (it % config.bandwidth_update_every) == 0
        bw = jnp.where(refresh, state.bandwidths.at[0].set(new_sigma1), state.bandwidths)
        sum_yy = jax.lax.cond(
            refresh, lambda: expert_sum(state.expert_x, state.expert_w, bw), lambda: state.sum_yy
        )
        return state.replace(iteration=it, key=key, bandwidths=bw, sum_yy=sum_yy), {}

    return CostLearner(init, reward, update, name="gmmil")

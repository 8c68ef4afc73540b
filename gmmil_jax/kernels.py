"""Gaussian kernels, the median heuristic, MMD² and the MMD witness function.

The kernel is a sum of Gaussians over a set of bandwidths σ (Kim & Park; Li et al. 2015):

    k(x, x') = Σ_σ exp(−‖x − x'‖² / σ)

With samples x ~ p (N of them, the policy) and y ~ q (M, the expert):

    MMD²_b  = 1/N² Σ_ii' k(x_i, x_i') + 1/M² Σ_jj' k(y_j, y_j') − 2/(NM) Σ_ij k(x_i, y_j)
    MMD²_u  = the same with the diagonal terms removed: 1/(N(N−1)) Σ_{i≠i'} …   (Gretton et al. 2012)
    f(z)    = 1/N Σ_i k(x_i, z) − 1/M Σ_j k(y_j, z)          (the unnormalised witness)

Every pairwise quantity is evaluated blockwise in matrix-product form,
‖a‖² + ‖b‖² − 2 a bᵀ, so the matrix units do the work and memory stays at
``block_size²`` floats whatever N and M are. ``mesh`` shards the rows of the query
set over devices (``jax.shard_map``); the numbers are the same on one device as on
several. ``rff_witness`` is a random-Fourier-feature approximation (Rahimi & Recht 2007).

Shapes: ``x [N, D]``, ``y [M, D]``, ``z [L, D]``, ``bandwidths [K]``.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

DEFAULT_BLOCK = 2048


def sq_distances(a: jax.Array, b: jax.Array, precision: Any = "highest") -> jax.Array:
    """Squared Euclidean distances ``[A, B]`` = ‖a‖² + ‖b‖² − 2 a bᵀ, clipped at 0."""
    aa = jnp.sum(a * a, axis=-1)[:, None]
    bb = jnp.sum(b * b, axis=-1)[None, :]
    ab = jnp.dot(a, b.T, precision=precision)
    return jnp.maximum(aa + bb - 2.0 * ab, 0.0)


def gaussian_kernel(
    a: jax.Array, b: jax.Array, bandwidths: jax.Array, precision: Any = "highest"
) -> jax.Array:
    """Kernel matrix ``[A, B]``: Σ_σ exp(−‖a_i − b_j‖² / σ).

    The sum over the (few, static) bandwidths is unrolled into ``[A, B]`` terms rather
    than reduced over a trailing ``[A, B, K]`` axis: XLA's CPU backend vectorises the
    former and not the latter (4× on the witness, ``benchmarks/NOTES.md``).
    """
    d = sq_distances(a, b, precision)
    inv = 1.0 / jnp.asarray(bandwidths, a.dtype).reshape(-1)
    out = jnp.exp(-d * inv[0])
    for i in range(1, inv.shape[0]):
        out = out + jnp.exp(-d * inv[i])
    return out


def balanced_block(n: int, block_size: int) -> int:
    """Rows per block for ``n`` rows in blocks of at most ``block_size``: the same number
    of blocks, each as even as possible (rounded up to 8 rows), so that padding stays
    below 8 rows per block instead of up to a whole block (N = 5,000 in blocks of 2,048
    would pad to 6,144 rows; balanced, to 5,016)."""
    if n <= block_size:
        return n
    blocks = -(-n // block_size)
    return min(block_size, -(-(-(-n // blocks)) // 8) * 8)


def _pad_rows(a: jax.Array, multiple: int) -> tuple[jax.Array, int]:
    n = a.shape[0]
    pad = (-n) % multiple
    return jnp.pad(a, ((0, pad),) + ((0, 0),) * (a.ndim - 1)), n


def kernel_sums(
    z: jax.Array,
    x: jax.Array,
    bandwidths: jax.Array,
    weights: jax.Array | None = None,
    block_size: int = DEFAULT_BLOCK,
    precision: Any = "highest",
) -> jax.Array:
    """Weighted kernel sums ``[L]``: s_l = Σ_i w_i k(x_i, z_l)  (w = 1 by default).

    Blockwise over both ``z`` and ``x``: ``lax.map`` over blocks of z, ``lax.scan`` over
    blocks of x, so at most ``block_size × block_size`` kernel values exist at a time.
    """
    w = jnp.ones(x.shape[0], x.dtype) if weights is None else weights.astype(x.dtype)
    bz = balanced_block(z.shape[0], block_size)
    bx = balanced_block(x.shape[0], block_size)
    zp, nz = _pad_rows(z, bz)
    xp, _ = _pad_rows(x, bx)
    wp, _ = _pad_rows(w, bx)  # padded x rows weigh 0
    xb = xp.reshape(-1, bx, x.shape[1])
    wb = wp.reshape(-1, bx)

    def one_z_block(zblk):
        def acc(total, xw):
            xblk, wblk = xw
            return total + gaussian_kernel(zblk, xblk, bandwidths, precision) @ wblk, None

        total, _ = jax.lax.scan(acc, jnp.zeros(zblk.shape[0], z.dtype), (xb, wb))
        return total

    out = jax.lax.map(one_z_block, zp.reshape(-1, bz, z.shape[1]))
    return out.reshape(-1)[:nz]


def symmetric_kernel_sums(
    x: jax.Array,
    bandwidths: jax.Array,
    weights: jax.Array | None = None,
    block_size: int = DEFAULT_BLOCK,
    precision: Any = "highest",
) -> jax.Array:
    """``kernel_sums(x, x, …)``: s_l = Σ_i w_i k(x_i, x_l) ``[N]``, at about half the cost.

    k is symmetric, so of the nb × nb blocks of the kernel matrix only those with
    I ≤ J are evaluated (nb(nb+1)/2 of them, one ``lax.scan`` step each): block K_IJ
    adds K_IJ w_J to rows I and, off the diagonal, K_IJᵀ w_I to rows J.
    """
    w = jnp.ones(x.shape[0], x.dtype) if weights is None else weights.astype(x.dtype)
    b = balanced_block(x.shape[0], block_size)
    xp, n = _pad_rows(x, b)
    wp, _ = _pad_rows(w, b)  # padded rows weigh 0
    nb = xp.shape[0] // b
    xb, wb = xp.reshape(nb, b, x.shape[1]), wp.reshape(nb, b)
    pairs = np.array([(i, j) for i in range(nb) for j in range(i, nb)], np.int32)

    def step(out, ij):
        i, j = ij[0], ij[1]
        k = gaussian_kernel(xb[i], xb[j], bandwidths, precision)
        out = out.at[i].add(k @ wb[j])
        return out.at[j].add(jnp.where(i != j, wb[i] @ k, 0.0)), None

    out, _ = jax.lax.scan(step, jnp.zeros((nb, b), x.dtype), jnp.asarray(pairs))
    return out.reshape(-1)[:n]


def _sharded_rows(fn, z: jax.Array, mesh: Mesh | None, *replicated):
    """Apply ``fn(z_shard, *replicated)`` with the rows of ``z`` split over ``mesh``."""
    if mesh is None or mesh.size == 1:
        return fn(z, *replicated)
    axis = mesh.axis_names[0]
    zp, n = _pad_rows(z, mesh.size)
    specs = (P(axis),) + tuple(jax.tree.map(lambda _: P(), r) for r in replicated)
    out = jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=P(axis), check_vma=False)(
        zp, *replicated
    )
    return out[:n]


def embedding_sums(
    z: jax.Array,
    x: jax.Array,
    y: jax.Array,
    bandwidths: jax.Array,
    x_weights: jax.Array | None = None,
    y_weights: jax.Array | None = None,
    block_size: int = DEFAULT_BLOCK,
    mesh: Mesh | None = None,
    precision: Any = "highest",
) -> tuple[jax.Array, jax.Array]:
    """Both kernel sums at the query points: (Σ_i w_i k(x_i, z), Σ_j v_j k(y_j, z)), each ``[L]``.

    The rows of ``z`` are split over ``mesh`` (if given); ``x``, ``y`` are replicated.
    """
    wx = jnp.ones(x.shape[0], x.dtype) if x_weights is None else x_weights.astype(x.dtype)
    wy = jnp.ones(y.shape[0], y.dtype) if y_weights is None else y_weights.astype(y.dtype)

    def local(zs, x, y, wx, wy, bw):
        sx = kernel_sums(zs, x, bw, wx, block_size, precision)
        sy = kernel_sums(zs, y, bw, wy, block_size, precision)
        return jnp.stack([sx, sy], axis=-1)

    out = _sharded_rows(local, z, mesh, x, y, wx, wy, jnp.asarray(bandwidths, z.dtype))
    return out[:, 0], out[:, 1]


def witness(
    z: jax.Array,
    x: jax.Array,
    y: jax.Array,
    bandwidths: jax.Array,
    x_weights: jax.Array | None = None,
    y_weights: jax.Array | None = None,
    block_size: int = DEFAULT_BLOCK,
    mesh: Mesh | None = None,
    precision: Any = "highest",
) -> jax.Array:
    """Unnormalised MMD witness ``[L]``: f(z) = 1/N Σ_i w_i k(x_i, z) − 1/M Σ_j k(y_j, z).

    ``x``: policy samples, ``y``: expert samples. ``x_weights`` (default 1) enter as in
    the paper's importance-weighted cost, where w_i = π_θ(a_i|s_i)/π_0(a_i|s_i) turns
    the first term into the reweighted mean embedding of the new policy (still divided
    by N). ``y_weights`` (default 1) mask padded expert rows: M = Σ_j v_j.
    """
    sx, sy = embedding_sums(z, x, y, bandwidths, x_weights, y_weights, block_size, mesh, precision)
    m = y.shape[0] if y_weights is None else jnp.sum(y_weights)
    return sx / x.shape[0] - sy / m


def mmd2(
    x: jax.Array,
    y: jax.Array,
    bandwidths: jax.Array,
    unbiased: bool = False,
    block_size: int = DEFAULT_BLOCK,
    mesh: Mesh | None = None,
    precision: Any = "highest",
) -> jax.Array:
    """MMD² between samples ``x [N, D]`` and ``y [M, D]`` (biased by default; see module doc).

    The biased estimate of two identical sample sets is exactly 0. The unbiased one
    drops the diagonals, using k(x, x) = K (the number of bandwidths).
    """
    bw = jnp.asarray(bandwidths, x.dtype)

    def sums(a, b):
        return jnp.sum(
            _sharded_rows(
                lambda a_, b_, bw_: kernel_sums(a_, b_, bw_, None, block_size, precision),
                a,
                mesh,
                b,
                bw,
            )
        )

    # floats: n² of a MuJoCo batch (50,000²) overflows the int32 that JAX casts a Python int to
    n, m = float(x.shape[0]), float(y.shape[0])
    sxx, syy, sxy = sums(x, x), sums(y, y), sums(x, y)
    if not unbiased:
        return sxx / n**2 + syy / m**2 - 2.0 * sxy / (n * m)
    k_diag = bw.shape[0]
    return (
        (sxx - n * k_diag) / (n * (n - 1))
        + (syy - m * k_diag) / (m * (m - 1))
        - 2.0 * sxy / (n * m)
    )


def mmd2_from_sums(
    sum_xx: jax.Array, sum_yy: jax.Array, sum_xy: jax.Array, n: int, m: int
) -> jax.Array:
    """Biased MMD² from the three kernel sums Σk(x,x'), Σk(y,y'), Σk(x,y)."""
    n, m = float(n), float(m)  # n² overflows int32 at MuJoCo batch sizes
    return sum_xx / n**2 + sum_yy / m**2 - 2.0 * sum_xy / (n * m)


def median_sq_distance(
    x: jax.Array,
    y: jax.Array | None = None,
    key: jax.Array | None = None,
    max_samples: int = 2048,
    x_weights: jax.Array | None = None,
    y_weights: jax.Array | None = None,
    pairs: str = "distinct",
) -> jax.Array:
    """Median heuristic: the median of squared pairwise distances ‖x_i − y_j‖².

    With ``y=None``, the pairs within ``x``: the distinct pairs i < j
    (``pairs="distinct"``), or ``"all"`` ordered pairs (i, j), the zero self-distances
    i = j included, as the GMMIL authors' code takes the median of the whole M × M
    distance matrix (it matters only for small sets: M zeros among M² entries). Sets larger than
    ``max_samples`` are subsampled without replacement (``key`` required then), so the
    cost is at most ``max_samples²`` distances. Rows with weight 0 (padding) are left out.
    """

    def sub(a, w, k):
        w = jnp.ones(a.shape[0], bool) if w is None else w > 0
        if a.shape[0] <= max_samples:
            return a, w
        if k is None:
            raise ValueError(f"median_sq_distance: {a.shape[0]} rows > max_samples; pass a key")
        idx = jax.random.permutation(k, a.shape[0])[:max_samples]
        return a[idx], w[idx]

    kx, ky = (None, None) if key is None else jax.random.split(key)
    xs, wx = sub(x, x_weights, kx)
    if pairs not in ("distinct", "all"):
        raise ValueError(f"median_sq_distance: pairs must be 'distinct' or 'all', got {pairs!r}")
    if y is None:
        i = jnp.arange(xs.shape[0])
        same = i[:, None] == i[None, :]
        d = jnp.where(same, 0.0, sq_distances(xs, xs))  # exact zeros on the diagonal
        order = (i[:, None] < i[None, :]) if pairs == "distinct" else jnp.ones_like(same)
        valid = wx[:, None] & wx[None, :] & order
    else:
        ys, wy = sub(y, y_weights, ky)
        d = sq_distances(xs, ys)
        valid = wx[:, None] & wy[None, :]
    return jnp.nanmedian(jnp.where(valid, d, jnp.nan))


# ----------------------------------------------------------------------------- random features


def rff_params(key: jax.Array, dim: int, bandwidths: jax.Array, num_features: int) -> dict:
    """Frequencies and phases of random Fourier features for the Gaussian-sum kernel.

    exp(−‖δ‖²/σ) is the characteristic function of ω ~ N(0, (2/σ) I); each bandwidth
    gets ``num_features`` frequencies, so that φ(x)ᵀφ(x') ≈ k(x, x').
    """
    bw = jnp.asarray(bandwidths, jnp.float32)
    k_w, k_b = jax.random.split(key)
    omega = (
        jax.random.normal(k_w, (bw.shape[0], dim, num_features)) * jnp.sqrt(2.0 / bw)[:, None, None]
    )
    phase = jax.random.uniform(k_b, (bw.shape[0], num_features), maxval=2 * jnp.pi)
    return dict(omega=omega, phase=phase)


def rff_features(x: jax.Array, params: dict) -> jax.Array:
    """φ(x) ``[N, K·F]`` with φ(x)ᵀφ(x') ≈ Σ_σ exp(−‖x − x'‖²/σ)."""
    proj = jnp.einsum("nd,kdf->nkf", x, params["omega"]) + params["phase"]
    f = params["omega"].shape[-1]
    return (jnp.sqrt(2.0 / f) * jnp.cos(proj)).reshape(x.shape[0], -1)


def rff_witness(z: jax.Array, x: jax.Array, y: jax.Array, params: dict) -> jax.Array:
    """Witness ``[L]`` through random features: f(z) ≈ φ(z)ᵀ(mean φ(x) − mean φ(y)), O((N+M+L)·F)."""
    mean_diff = jnp.mean(rff_features(x, params), 0) - jnp.mean(rff_features(y, params), 0)
    return rff_features(z, params) @ mean_diff

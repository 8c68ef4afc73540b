"""Kernels, the median heuristic, MMD² and the witness (gmmil_jax.kernels).

* Every quantity against a float64 NumPy reference written from the module docstring
  (dense kernel matrices, no blocks), on random data; the package runs in float32, so
  the tolerance is a relative error of 1e-4 (max |error| / max |reference|).
* Blockwise evaluation (block sizes 7 and 16, N, M, L not multiples of them) against
  one block holding everything.
* Sharded against unsharded: the sharded values come from a subprocess that sees 4 CPU
  devices (XLA's device count must be fixed before jax starts, so not this process), the
  unsharded ones from this process.
* Properties: MMD²_b(X, X) = 0; MMD²_u is unbiased (mean over 200 small draws ≈ 0 for
  p = q, ≈ the population value for p ≠ q, in standard errors) while MMD²_b is not;
  random Fourier features converge to the exact witness.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gmmil_jax import kernels

RTOL = 1e-4
BW = np.array([0.8, 3.0])  # two bandwidths, of the order of the squared distances below

# Jitted once per module (static sizes closed over), so repeated shapes compile once; the
# eager calls would retrace the inner lax.map/scan on every call.
kernel_sums = jax.jit(kernels.kernel_sums, static_argnames=("block_size", "precision"))
witness = jax.jit(kernels.witness, static_argnames=("block_size", "mesh", "precision"))
mmd2 = jax.jit(kernels.mmd2, static_argnames=("unbiased", "block_size", "mesh", "precision"))
median_sq_distance = jax.jit(
    kernels.median_sq_distance, static_argnames=("max_samples", "pairs")
)


def rel_err(got, ref) -> float:
    got, ref = np.asarray(got, np.float64), np.asarray(ref, np.float64)
    return float(np.max(np.abs(got - ref)) / max(np.max(np.abs(ref)), 1e-300))


def f32(a):
    return jnp.asarray(a, jnp.float32)


# ----------------------------------------------------------------------------- references


def np_kernel(a, b, bw):
    """Σ_σ exp(−‖a_i − b_j‖²/σ) in float64, from explicit differences."""
    d = np.sum((a[:, None, :].astype(np.float64) - b[None, :, :]) ** 2, axis=-1)
    return sum(np.exp(-d / s) for s in np.asarray(bw, np.float64))


def np_witness(z, x, y, bw, wx=None, wy=None):
    wx = np.ones(len(x)) if wx is None else np.asarray(wx, np.float64)
    wy = np.ones(len(y)) if wy is None else np.asarray(wy, np.float64)
    return np_kernel(z, x, bw) @ wx / len(x) - np_kernel(z, y, bw) @ wy / wy.sum()


def np_mmd2(x, y, bw, unbiased=False):
    kxx, kyy, kxy = np_kernel(x, x, bw), np_kernel(y, y, bw), np_kernel(x, y, bw)
    n, m = len(x), len(y)
    if not unbiased:
        return kxx.sum() / n**2 + kyy.sum() / m**2 - 2 * kxy.sum() / (n * m)
    off = lambda k: k.sum() - np.trace(k)  # noqa: E731
    return off(kxx) / (n * (n - 1)) + off(kyy) / (m * (m - 1)) - 2 * kxy.sum() / (n * m)


def gaussian_pair_mmd2(mu, s2, dim, bw):
    """Population MMD² of N(0, s²I) vs N(μ, s²I) under Σ_σ exp(−‖δ‖²/σ), closed form.

    δ = x − x' ~ N(m, 2s²I) per coordinate, and E exp(−δ²/σ) = (1 + 4s²/σ)^{-1/2}
    exp(−m²/(σ + 4s²)); so MMD² = Σ_σ (1 + 4s²/σ)^{-D/2} (2 − 2 exp(−‖μ‖²/(σ + 4s²))).
    """
    return sum(
        (1 + 4 * s2 / s) ** (-dim / 2) * (2 - 2 * np.exp(-np.sum(mu**2) / (s + 4 * s2))) for s in bw
    )


@pytest.fixture(scope="module")
def data():
    """x [53, 3] (policy), y [41, 3] (expert, shifted), z [37, 3]; none a multiple of 7 or 16.

    ``y_pad [50, 3]``: y and 9 rows of far-away garbage, ``mask [50]`` 1 on the rows of y.
    """
    rng = np.random.default_rng(0)
    d = dict(
        x=rng.normal(size=(53, 3)),
        y=rng.normal(size=(41, 3)) * 1.2 + 0.4,
        z=rng.normal(size=(37, 3)) * 1.5,
        wx=rng.uniform(0.2, 2.0, size=53),
        z3=rng.normal(size=(3, 3)),
    )
    d["y_pad"] = np.concatenate([d["y"], rng.normal(size=(9, 3)) * 50.0])
    d["mask"] = np.concatenate([np.ones(41), np.zeros(9)])
    return d


# ----------------------------------------------------------------------------- float64 references


def test_gaussian_kernel_matches_numpy(data):
    got = kernels.gaussian_kernel(f32(data["z"]), f32(data["x"]), f32(BW))
    assert got.shape == (37, 53)
    assert rel_err(got, np_kernel(data["z"], data["x"], BW)) <= RTOL
    # k(a, a) = K, the number of bandwidths (the unbiased MMD² relies on it)
    diag = np.diag(np.asarray(kernels.gaussian_kernel(f32(data["x"]), f32(data["x"]), f32(BW))))
    np.testing.assert_allclose(diag, len(BW), rtol=1e-5)


def test_sq_distances_are_clipped_at_zero():
    a = f32(np.full((3, 2), 1e3) + np.arange(3)[:, None] * 1e-4)
    assert np.all(np.asarray(kernels.sq_distances(a, a)) >= 0.0)


@pytest.mark.parametrize("block_size", [7, 4096])
def test_kernel_sums_weighted_matches_numpy(data, block_size):
    got = kernel_sums(
        f32(data["z"]), f32(data["x"]), f32(BW), f32(data["wx"]), block_size=block_size
    )
    ref = np_kernel(data["z"], data["x"], BW) @ data["wx"]
    assert got.shape == (37,)
    assert rel_err(got, ref) <= RTOL
    unweighted = kernel_sums(f32(data["z"]), f32(data["x"]), f32(BW), block_size=block_size)
    assert rel_err(unweighted, np_kernel(data["z"], data["x"], BW).sum(1)) <= RTOL


@pytest.mark.parametrize("block_size", [7, 4096])
def test_witness_with_weights_and_padding_matches_numpy(data, block_size):
    x, y, z, wx = data["x"], data["y"], data["z"], data["wx"]
    # 9 padded expert rows of garbage, masked by y_weights: M is the number of real rows
    y_pad, mask = data["y_pad"], data["mask"]
    ref = np_witness(z, x, y, BW, wx)
    got = witness(f32(z), f32(x), f32(y_pad), f32(BW), f32(wx), f32(mask), block_size=block_size)
    assert got.shape == (37,)
    assert rel_err(got, ref) <= RTOL
    # the same without padding, and the unweighted witness
    got = witness(f32(z), f32(x), f32(y), f32(BW), f32(wx), block_size=block_size)
    assert rel_err(got, ref) <= RTOL
    got = witness(f32(z), f32(x), f32(y), f32(BW), block_size=block_size)
    assert rel_err(got, np_witness(z, x, y, BW)) <= RTOL


@pytest.mark.parametrize("block_size", [7, 4096])
@pytest.mark.parametrize("unbiased", [False, True])
def test_mmd2_matches_numpy(data, block_size, unbiased):
    got = mmd2(f32(data["x"]), f32(data["y"]), f32(BW), unbiased=unbiased, block_size=block_size)
    assert got.shape == ()
    assert rel_err(got, np_mmd2(data["x"], data["y"], BW, unbiased)) <= RTOL


def test_mmd2_from_sums_equals_mmd2(data):
    x, y = data["x"], data["y"]
    sums = [np_kernel(a, b, BW).sum() for a, b in ((x, x), (y, y), (x, y))]
    got = kernels.mmd2_from_sums(*map(jnp.float32, sums), len(x), len(y))
    assert rel_err(got, np_mmd2(x, y, BW)) <= RTOL


# ------------------------------------------------------------------------ blockwise = unblocked


@pytest.mark.parametrize("block_size", [7, 16])
def test_blockwise_equals_one_block(data, block_size):
    x, y, z, wx = (f32(data[k]) for k in ("x", "y", "z", "wx"))
    big = 4096  # ≥ every N, M, L here: a single block
    tight = 1e-5  # the same float32 sums in a different order
    pairs = [
        (
            kernel_sums(z, x, f32(BW), wx, block_size=block_size),
            kernel_sums(z, x, f32(BW), wx, block_size=big),
        ),
        (
            witness(z, x, y, f32(BW), wx, block_size=block_size),
            witness(z, x, y, f32(BW), wx, block_size=big),
        ),
        (mmd2(x, y, f32(BW), block_size=block_size), mmd2(x, y, f32(BW), block_size=big)),
        (
            mmd2(x, y, f32(BW), unbiased=True, block_size=block_size),
            mmd2(x, y, f32(BW), unbiased=True, block_size=big),
        ),
    ]
    for blocked, whole in pairs:
        assert rel_err(blocked, whole) <= tight


# ----------------------------------------------------------------------------- MMD² properties


def test_biased_mmd2_of_a_set_with_itself_is_zero(data):
    for block_size in (7, 4096):
        v = mmd2(f32(data["x"]), f32(data["x"]), f32(BW), block_size=block_size)
        assert abs(float(v)) <= 1e-6
    # and it is clearly positive between different sets
    assert float(mmd2(f32(data["x"]), f32(data["y"]), f32(BW))) > 1e-2


@pytest.fixture(scope="module")
def draws_mmd2():
    """Biased and unbiased MMD² of 200 independent draws, n = 8 vs m = 10 points in 2-D."""
    n, m, dim, reps = 8, 10, 2, 200

    @jax.jit
    def both(key, shift):
        kx, ky = jax.random.split(key)
        x = jax.random.normal(kx, (n, dim))
        y = jax.random.normal(ky, (m, dim)) + shift
        return (mmd2(x, y, f32(BW)), mmd2(x, y, f32(BW), unbiased=True))

    run = jax.jit(jax.vmap(both, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(42), reps)
    return lambda shift: [np.asarray(v, np.float64) for v in run(keys, f32(shift))]


def test_unbiased_mmd2_is_unbiased_for_equal_distributions(draws_mmd2):
    biased, unbiased = draws_mmd2(np.zeros(2))
    se = unbiased.std(ddof=1) / np.sqrt(len(unbiased))
    assert abs(unbiased.mean()) < 4 * se
    assert (unbiased < 0).any()  # an unbiased estimate of 0 must go negative
    # the biased one is ≥ 0 always, and its mean is many standard errors above 0
    assert (biased >= -1e-6).all()
    assert biased.mean() > 10 * biased.std(ddof=1) / np.sqrt(len(biased))


def test_unbiased_mmd2_mean_matches_population_value(draws_mmd2):
    mu = np.array([0.8, 0.0])
    # population value: closed form, and an estimate from 3000 + 3000 samples that agrees
    population = gaussian_pair_mmd2(mu, 1.0, 2, BW)
    rng = np.random.default_rng(3)
    big = mmd2(
        f32(rng.normal(size=(3000, 2))),
        f32(rng.normal(size=(3000, 2)) + mu),
        f32(BW),
        unbiased=True,
    )
    assert abs(float(big) - population) < 0.05 * population
    biased, unbiased = draws_mmd2(mu)
    se = unbiased.std(ddof=1) / np.sqrt(len(unbiased))
    assert abs(unbiased.mean() - population) < 4 * se
    # the biased estimator of the same draws overshoots by many standard errors
    assert biased.mean() - population > 10 * biased.std(ddof=1) / np.sqrt(len(biased))


# ----------------------------------------------------------------------------- median heuristic


def np_median_pairs(x, y=None):
    if y is None:
        d = np.sum((x[:, None] - x[None]) ** 2, -1)
        return np.median(d[np.triu_indices(len(x), 1)])
    return np.median(np.sum((x[:, None] - y[None]) ** 2, -1))


def test_median_sq_distance_matches_numpy(data):
    x, y = data["x"], data["y"]
    assert rel_err(median_sq_distance(f32(x), f32(y)), np_median_pairs(x, y)) <= RTOL
    assert rel_err(median_sq_distance(f32(x)), np_median_pairs(x)) <= RTOL


def test_median_sq_distance_leaves_out_rows_of_weight_zero(data):
    x, y = data["x"], data["y"]
    rng = np.random.default_rng(5)
    xg = np.concatenate([x, rng.normal(size=(7, 3)) * 100.0])  # padding: far-away garbage
    yg = np.concatenate([y, rng.normal(size=(4, 3)) * 100.0])
    wx = np.concatenate([np.ones(len(x)), np.zeros(7)])
    wy = np.concatenate([np.ones(len(y)), np.zeros(4)])
    got = median_sq_distance(f32(xg), f32(yg), x_weights=f32(wx), y_weights=f32(wy))
    assert rel_err(got, np_median_pairs(x, y)) <= RTOL
    got = median_sq_distance(f32(xg), x_weights=f32(wx))
    assert rel_err(got, np_median_pairs(x)) <= RTOL
    # interleaved padding too (the mask is per row, not a suffix)
    perm = rng.permutation(len(xg))
    got = median_sq_distance(f32(xg[perm]), x_weights=f32(wx[perm]))
    assert rel_err(got, np_median_pairs(x)) <= RTOL


def authors_median(x):
    """The GMMIL authors' σ₂: np.median of the whole M × M matrix XX + XXᵀ − 2XXᵀ, its
    zero diagonal included (``MMDReward._get_median_bandwidth``)."""
    xx = np.sum(x * x, axis=1)
    d = xx[:, None] + xx[None, :] - 2 * x @ x.T
    np.fill_diagonal(d, 0.0)
    return np.median(d.reshape(-1))


def test_median_over_all_ordered_pairs_includes_the_zero_self_distances():
    """``pairs='all'`` follows the authors: for a small set (cartpole, one trajectory: 20
    pairs) the M zeros move the median down; ``'distinct'`` keeps i < j only."""
    rng = np.random.default_rng(11)
    x = rng.normal(size=(20, 5))
    ref = authors_median(x)
    assert ref < np_median_pairs(x) * 0.99  # the zeros matter at M = 20
    assert rel_err(median_sq_distance(f32(x), pairs="all"), ref) <= RTOL
    assert rel_err(median_sq_distance(f32(x), pairs="distinct"), np_median_pairs(x)) <= RTOL
    # padding rows stay out of both
    xg = np.concatenate([x, rng.normal(size=(6, 5)) * 100.0])
    w = np.concatenate([np.ones(20), np.zeros(6)])
    assert rel_err(median_sq_distance(f32(xg), x_weights=f32(w), pairs="all"), ref) <= RTOL


def test_median_sq_distance_subsampled_is_a_reasonable_estimate():
    """1500 × 1200 rows subsampled to 400 each: the estimate lies between the 44th and 56th
    percentiles of all 1.8M distances (measured over 30 keys, 256 of 3000 rows stay
    within the 46th–54th), and the padding stays out."""
    rng = np.random.default_rng(7)
    x, y = rng.normal(size=(1500, 3)), rng.normal(size=(1200, 3)) + 0.5
    sq = lambda a, b: (a * a).sum(1)[:, None] + (b * b).sum(1)[None] - 2 * a @ b.T  # noqa: E731
    d_xy = sq(x, y).ravel()
    d_xx = sq(x, x)[np.triu_indices(1500, 1)]
    band = lambda d: np.quantile(d, [0.44, 0.56])  # noqa: E731
    wx = (rng.uniform(size=1500) > 0.1).astype(np.float32)  # ~10% padding rows ...
    xg = np.where(wx[:, None] > 0, x, 1e3)  # ... holding far-away garbage

    med = jax.jit(lambda k, a, b, w: median_sq_distance(a, b, k, 400, x_weights=w))
    med_self = jax.jit(lambda k, a: median_sq_distance(a, None, k, 400))
    lo_xy, hi_xy = band(d_xy)
    lo_xx, hi_xx = band(d_xx)
    lo_w, hi_w = band(sq(x[wx > 0], y).ravel())
    ones = f32(np.ones(1500))
    values = []
    for seed in range(3):
        key = jax.random.PRNGKey(seed)
        v = float(med(key, f32(x), f32(y), ones))
        assert lo_xy <= v <= hi_xy
        assert lo_xx <= float(med_self(key, f32(x))) <= hi_xx
        assert lo_w <= float(med(key, f32(xg), f32(y), f32(wx))) <= hi_w
        values.append(v)
    assert len(set(values)) > 1  # the key chooses the subsample
    assert float(med(jax.random.PRNGKey(0), f32(x), f32(y), ones)) == values[0]
    with pytest.raises(ValueError, match="pass a key"):
        kernels.median_sq_distance(f32(x), f32(y), None, 400)


# ----------------------------------------------------------------------------- random features


def test_rff_witness_approaches_exact_witness():
    """Monte-Carlo error ∝ sqrt(K/F). Measured max |error| over 200 queries (10 keys):
    F = 64: 0.05–0.14; F = 4096: 0.007–0.017, against a witness of max |f| ≈ 0.34. The
    bound 0.05 for F = 4096 leaves ~3× headroom and is still 7× below the witness scale.
    The kernel itself, φ(a)ᵀφ(b) ≈ k(a, b) on 40 × 40 pairs: max error 0.048–0.068 over
    10 keys (entrywise std ≈ 0.011 ≈ sqrt(K/(2F))), bound 0.1."""
    rng = np.random.default_rng(11)
    z, x = f32(rng.normal(size=(200, 3))), f32(rng.normal(size=(300, 3)))
    y = f32(rng.normal(size=(250, 3)) * 1.3 + 0.3)
    bw = f32([2.0, 8.0])
    exact = np.asarray(witness(z, x, y, bw))
    assert np.abs(exact).max() > 0.2
    kernel_40 = np_kernel(np.asarray(z[:40]), np.asarray(z[:40]), np.asarray(bw))

    @jax.jit
    def errors(key):
        """max |rff − exact| of the witness with 64 and 4096 features, and of the kernel."""
        out = []
        for f in (64, 4096):
            params = kernels.rff_params(key, 3, bw, f)
            assert params["omega"].shape == (2, 3, f)
            assert kernels.rff_features(x, params).shape == (300, 2 * f)
            out.append(jnp.max(jnp.abs(kernels.rff_witness(z, x, y, params) - exact)))
        phi = kernels.rff_features(z[:40], params)
        out.append(jnp.max(jnp.abs(phi @ phi.T - kernel_40)))
        return jnp.stack(out)

    for seed in range(3):
        err_64, err_4096, err_kernel = np.asarray(errors(jax.random.PRNGKey(seed)))
        assert err_4096 < err_64
        assert err_4096 < 0.05
        assert err_kernel < 0.1


# ----------------------------------------------------------------------------- sharded = unsharded

_SHARDED_SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax, jax.numpy as jnp, numpy as np
    from gmmil_jax import kernels

    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("data",))
    d = {k: jnp.asarray(v) for k, v in np.load(sys.argv[1]).items()}

    @jax.jit
    def sharded(x, y, y_pad, mask, wx, z, z3, bw):
        # everything in one program, so it compiles once
        kw = dict(x_weights=wx, y_weights=mask, mesh=mesh)
        return dict(
            witness_z_7=kernels.witness(z, x, y_pad, bw, block_size=7, **kw),
            witness_z3_7=kernels.witness(z3, x, y_pad, bw, block_size=7, **kw),
            witness_z_4096=kernels.witness(z, x, y_pad, bw, block_size=4096, **kw),
            mmd2_biased=kernels.mmd2(x, y, bw, block_size=7, mesh=mesh),
            mmd2_unbiased=kernels.mmd2(x, y, bw, unbiased=True, block_size=7, mesh=mesh),
        )

    out = sharded(**d)
    print("RESULT " + json.dumps(dict(
        devices=len(jax.devices()), mesh_size=mesh.size,
        values={k: np.asarray(v, np.float64).tolist() for k, v in out.items()})))
    """
)


def test_sharded_equals_unsharded_on_four_cpu_devices(data, tmp_path):
    """The query rows split over 4 CPU devices: L = 37 and N = 53 not divisible by 4, L = 3
    fewer rows than devices. The unsharded values are computed here, on one device."""
    names = ("x", "y", "y_pad", "mask", "wx", "z", "z3")
    arrays = {k: np.asarray(data[k], np.float32) for k in names}
    arrays["bw"] = np.asarray(BW, np.float32)
    np.savez(tmp_path / "data.npz", **arrays)
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    flags = env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"
    env["XLA_FLAGS"] = flags.strip()
    cache = jax.config.jax_compilation_cache_dir  # share the session's compile cache (conftest)
    if cache:
        env.update(
            JAX_COMPILATION_CACHE_DIR=cache,
            JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
            JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0",
        )
    proc = subprocess.run(
        [sys.executable, "-c", _SHARDED_SCRIPT, str(tmp_path / "data.npz")],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    out = json.loads(line[len("RESULT ") :])
    assert out["devices"] == 4 and out["mesh_size"] == 4
    got = {k: np.asarray(v) for k, v in out["values"].items()}

    a = {k: f32(v) for k, v in arrays.items()}
    w = dict(x_weights=a["wx"], y_weights=a["mask"])
    ref = dict(
        witness_z_7=witness(a["z"], a["x"], a["y_pad"], a["bw"], block_size=7, **w),
        witness_z3_7=witness(a["z3"], a["x"], a["y_pad"], a["bw"], block_size=7, **w),
        witness_z_4096=witness(a["z"], a["x"], a["y_pad"], a["bw"], block_size=4096, **w),
        mmd2_biased=mmd2(a["x"], a["y"], a["bw"], block_size=7),
        mmd2_unbiased=mmd2(a["x"], a["y"], a["bw"], unbiased=True, block_size=7),
    )
    assert set(got) == set(ref)
    for name in ref:
        assert got[name].shape == ref[name].shape, name
    for name in ("witness_z_7", "witness_z3_7", "witness_z_4096"):
        assert rel_err(got[name], ref[name]) <= 1e-6, name
    # MMD² (0.14 and 0.06 here) is a difference of kernel means of order 1 (their sum is
    # `scale`), so float32 reordering moves it by a few ulps of those, more relative to the
    # value itself: measured 4e-7 and 8e-7 of the value (1.5e-6–3e-6 on other data), 5e-8
    # of `scale`
    scale = sum(
        float(np.mean(np_kernel(p, q, BW))) * c
        for p, q, c in (
            (data["x"], data["x"], 1),
            (data["y"], data["y"], 1),
            (data["x"], data["y"], 2),
        )
    )
    for name in ("mmd2_biased", "mmd2_unbiased"):
        assert float(ref[name]) > 0.02, name
        assert rel_err(got[name], ref[name]) <= 1e-5, name
        assert abs(float(got[name]) - float(ref[name])) <= 1e-6 * scale, name


@pytest.mark.parametrize("n", [1, 7, 8, 100, 2047, 2048, 2049, 5000, 50_000, 51_250])
@pytest.mark.parametrize("block_size", [16, 2048])
def test_balanced_blocks_keep_the_block_count_and_pad_little(n, block_size):
    b = kernels.balanced_block(n, block_size)
    blocks = -(-n // b)
    assert 1 <= b <= block_size
    assert blocks == -(-n // block_size)  # as many blocks as before, none larger
    assert blocks * b - n < max(8, 8 * blocks) or n <= block_size  # at most 8 padded rows per block


@pytest.mark.parametrize("n, block_size", [(1, 16), (37, 16), (64, 16), (100, 7), (50, 4096)])
def test_symmetric_kernel_sums_match_the_full_evaluation(n, block_size):
    rng = np.random.default_rng(n)
    x = f32(rng.normal(size=(n, 5)))
    w = f32(rng.uniform(0.2, 2.0, size=n))
    dense = np.exp(
        -((np.asarray(x, np.float64)[:, None] - np.asarray(x, np.float64)[None]) ** 2).sum(-1)[
            ..., None
        ]
        / BW
    ).sum(-1)
    want = dense @ np.asarray(w, np.float64)  # s_l = Σ_i w_i k(x_i, x_l), k symmetric
    sym = jax.jit(kernels.symmetric_kernel_sums, static_argnames=("block_size",))
    np.testing.assert_allclose(sym(x, f32(BW), w, block_size=block_size), want, rtol=2e-5)
    full = kernel_sums(x, x, f32(BW), w, block_size=block_size)
    np.testing.assert_allclose(sym(x, f32(BW), w, block_size=block_size), full, rtol=2e-5)


def test_mmd2_at_mujoco_batch_sizes_does_not_overflow():
    # n = 50,000 policy pairs: n² = 2.5e9 does not fit the int32 that JAX makes of a Python
    # int, which raised OverflowError inside GMMIL's reward at the MuJoCo protocol's batch.
    from gmmil_jax.kernels import mmd2_from_sums

    n, m = 50_000, 12_000
    got = float(mmd2_from_sums(jnp.float32(n * n * 0.5), jnp.float32(m * m * 0.7),
                               jnp.float32(n * m * 0.4), n, m))
    assert abs(got - (0.5 + 0.7 - 0.8)) < 1e-5

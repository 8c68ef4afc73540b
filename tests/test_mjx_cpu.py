"""MJX on a CPU with jaxlib < 0.11: ``cholesky`` lowered to XLA's HLO op, not the LAPACK
custom call whose batch split can hang the intra-op pool (gmmil_jax/envs/mjx_cpu.py)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from gmmil_jax import envs
from gmmil_jax.envs import mjx_cpu


def _spd(batch: int, n: int, seed: int = 0) -> np.ndarray:
    a = np.random.default_rng(seed).normal(size=(batch, n, n))
    return (a @ a.transpose(0, 2, 1) + n * np.eye(n)).astype(np.float32)


def test_an_mjx_task_on_the_cpu_lowers_cholesky_without_lapack():
    envs.make_raw("hopper", backend="mjx")  # the MJX task applies it where it is needed
    factor = jax.jit(lambda m: jax.scipy.linalg.cho_factor(m, lower=True)[0])
    text = factor.lower(_spd(4, 3)).as_text()
    if not mjx_cpu.needs_hlo_cholesky():  # jaxlib >= 0.11 or an accelerator: left as it is
        assert not mjx_cpu.use_hlo_cholesky_on_cpu()
        pytest.skip("jaxlib >= 0.11 or not a CPU: LAPACK's batch runs inline")
    assert mjx_cpu.use_hlo_cholesky_on_cpu()
    assert "potrf" not in text and "cholesky" in text


def test_the_hlo_cholesky_is_numpys_factor_and_nan_where_not_positive_definite():
    mjx_cpu.use_hlo_cholesky_on_cpu()
    m = _spd(1000, 9)
    m[3] = -np.eye(9, dtype=np.float32)  # not positive definite
    lower = np.tril(np.asarray(jax.jit(lambda x: jax.lax.linalg.cholesky(x))(m)))
    reference = np.linalg.cholesky(np.delete(m, 3, axis=0).astype(np.float64))
    np.testing.assert_allclose(np.delete(lower, 3, axis=0), reference, rtol=1e-5, atol=1e-5)
    assert np.isnan(lower[3]).any()

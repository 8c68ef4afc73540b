"""Test session setup: CPU only, and a persistent compilation cache.

Many tests build a trainer of the same tiny configuration; XLA's persistent cache lets
the second and later builds skip compilation (the results are identical either way).
"""

import os
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

_cache = os.environ.get(
    "GMMIL_TEST_CACHE", os.path.join(tempfile.gettempdir(), "gmmil-jax-test-cache")
)
jax.config.update("jax_compilation_cache_dir", _cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

"""The C side of the ``mujoco`` backend, built and loaded on first use.

``native_loop()`` is the loop over copies (``cengine.c``, called through ctypes);
``ffi_library()`` the same loop as the XLA FFI targets ``FFI_STEP`` and ``FFI_RESET``
(``cengine_ffi.cc``, registered with JAX for the CPU platform). Each is compiled against
the installed ``mujoco`` wheel's headers and library into a shared object cached under
``$GMMIL_CACHE`` (default ``~/.cache/gmmil_jax``)``/cengine``, named by a hash of the
sources and the MuJoCo (and, for the FFI, JAX) version, so a new version rebuilds. Where
no compiler works either one is ``None``, with one warning, and ``engines.CEngine`` falls
back: FFI → ``jax.pure_callback`` into the C loop → the Python loop.
``GMMIL_CENGINE=callback`` skips the FFI targets, ``GMMIL_CENGINE=python`` both.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import warnings
from pathlib import Path

import jax
import mujoco

__all__ = ["FFI_RESET", "FFI_STEP", "ffi_library", "native_loop"]

_NATIVE: list = []  # [ctypes function or None], filled on first use


def native_loop():
    """The C loop over copies (``cengine.c``), built once per source and MuJoCo version;
    ``None`` (with one warning) where no C compiler works, or with ``GMMIL_CENGINE=python``."""
    if _NATIVE:
        return _NATIVE[0]
    fn = None
    if os.environ.get("GMMIL_CENGINE", "").lower() != "python":
        try:
            fn = _build_native()
        except (OSError, subprocess.CalledProcessError, StopIteration) as err:
            _warn_not_built(
                "the C loop", err,
                "stepping the copies from Python instead (slower for small models)",
            )  # fmt: skip
    _NATIVE.append(fn)
    return fn


def _warn_not_built(what: str, err: BaseException, instead: str) -> None:
    """The one warning of a failed build: what, the compiler's first words, the fallback."""
    detail = getattr(err, "stderr", b"") or b""
    warnings.warn(
        f"gmmil_jax: {what} of the 'mujoco' backend could not be built "
        f"({type(err).__name__}: {detail.decode(errors='replace').strip()[:200] or err}); "
        f"{instead}",
        stacklevel=3,  # the caller of native_loop / ffi_library, as before the helper
    )


def _compiled(src: Path, suffix: bytes, compiler: list[str], flags: list[str]) -> Path:
    """``src`` built into a shared object under the cache, once per source and versions."""
    root = Path(mujoco.__file__).parent
    lib = next(p for p in sorted(root.iterdir()) if p.name.startswith("libmujoco."))
    digest = hashlib.sha256(src.read_bytes() + suffix + mujoco.__version__.encode())
    digest.update(str(lib).encode())
    cache = Path(os.environ.get("GMMIL_CACHE", Path.home() / ".cache" / "gmmil_jax"))
    so = cache / "cengine" / f"{src.stem}-{digest.hexdigest()[:16]}.so"
    if not so.exists():
        so.parent.mkdir(parents=True, exist_ok=True)
        tmp = so.with_name(f"{so.name}.{os.getpid()}.tmp")
        cmd = [*compiler, "-O2", "-shared", "-fPIC", "-I", str(root / "include"), *flags]
        cmd += [str(src), "-o", str(tmp), str(lib), f"-Wl,-rpath,{root}", "-lpthread"]
        subprocess.run(cmd, check=True, capture_output=True)
        os.replace(tmp, so)  # atomic: concurrent builders never load a half-written file
    return so


def _build_native():
    src = Path(__file__).with_name("cengine.c")
    so = _compiled(src, b"", [os.environ.get("CC", "cc")], [])
    fn = ctypes.CDLL(str(so)).gmmil_batch
    p, i, l = ctypes.c_void_p, ctypes.c_int, ctypes.c_long
    fn.argtypes = [p, p, i, l, i, i, i, i, i, p, p, p, p, p, p, p]
    fn.restype = i
    return fn


_FFI: list = []  # [ctypes library or None], filled on first use

FFI_STEP, FFI_RESET = "gmmil_cengine_step", "gmmil_cengine_reset"


def ffi_library():
    """The batched step and reset as XLA FFI targets (``cengine_ffi.cc``: ``cengine.c``
    behind XLA's FFI, no Python per call), built and registered once; ``None`` (with one
    warning) where no C++ compiler works, or with ``GMMIL_CENGINE=python`` / ``callback``
    (the C loop through ``jax.pure_callback``, as before the FFI targets)."""
    if _FFI:
        return _FFI[0]
    lib = None
    if native_loop() is not None and os.environ.get("GMMIL_CENGINE", "").lower() != "callback":
        here = Path(__file__).parent
        try:
            so = _compiled(
                here / "cengine_ffi.cc",
                (here / "cengine.c").read_bytes() + jax.__version__.encode(),
                [os.environ.get("CXX", "c++"), "-std=c++17"],
                ["-I", str(here), "-I", jax.ffi.include_dir()],
            )
            lib = ctypes.CDLL(str(so))
            lib.gmmil_register.argtypes = [ctypes.c_void_p, ctypes.c_void_p] + [ctypes.c_int] * 5
            lib.gmmil_register.argtypes += [ctypes.c_char_p]
            lib.gmmil_register.restype = ctypes.c_int
            lib.gmmil_unregister.argtypes, lib.gmmil_unregister.restype = [ctypes.c_int], None
            jax.ffi.register_ffi_target(FFI_STEP, jax.ffi.pycapsule(lib.GmmilStep), "cpu")
            jax.ffi.register_ffi_target(FFI_RESET, jax.ffi.pycapsule(lib.GmmilReset), "cpu")
        except (OSError, subprocess.CalledProcessError) as err:
            _warn_not_built(
                "the XLA FFI targets", err,
                "calling the C loop through jax.pure_callback instead (slower for small batches)",
            )  # fmt: skip
            lib = None
    _FFI.append(lib)
    return lib

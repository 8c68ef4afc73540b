"""Who integrates a MuJoCo task's physics: MJX (on device) or MuJoCo's C engine (on the host).

A MuJoCo task (``gmmil_jax.envs.mujoco``) defines its observation, reward, termination,
reset distribution and frame skip once, as JAX functions of a *data* object with the
fields of ``mujoco.MjData`` it reads (``qpos``, ``qvel``, ``xpos``, ``xipos``, ``cvel``,
``qfrc_actuator``, ``cinert``, ``cfrc_ext``). An engine supplies that data:

========  ==========================================================================
backend   what integrates
========  ==========================================================================
``mjx``   ``mjx.step`` × frame_skip (float32, compiled, vmapped; built for accelerators)
``mujoco``  MuJoCo's C engine, the one gymnasium steps (float64), called from inside the
          compiled program: one host call per batched env step, whatever the batch
          (environments × vmapped runs), stepping every copy with ``mj_step(nstep=
          frame_skip)`` (+ ``mj_rnePostConstraint`` where ``cfrc_ext`` is observed, as
          gymnasium's ``do_simulation``) on one thread per core
``auto``  ``mujoco`` where JAX's default platform is the CPU, else ``mjx``
========  ==========================================================================

The C engine's state lives in the JAX carry as ``HostData.state``: the float64 vector of
``mjSTATE_FULLPHYSICS | mjSTATE_WARMSTART`` (time, qpos, qvel, act, ..., and the solver's
warm start, which gymnasium's persistent ``MjData`` carries from step to step), stored as
its bit pattern in ``uint32 [2 n]`` so that JAX's float32 never rounds it. The fields the
task reads are float32 copies of what ``mj_step`` left in the ``MjData`` (the integrator's
last evaluation, exactly as gymnasium reads them). So a trajectory on this backend is
gymnasium's trajectory to float64 round-off (``tests/test_envs_engines.py``), and runs,
checkpoints and ``vmap`` treat the state like any other array.

The loop over copies runs in C where a C compiler is found (``cengine.c``, built on first
use against the installed ``mujoco`` wheel's headers and library by ``cbuild.py``, cached
under ``~/.cache/gmmil_jax/cengine``; the same MuJoCo calls in the same order as the Python
loop, which stays as the fallback and as the reference it is tested against). Where a
C++ compiler is found too, the host call is an XLA FFI target (``cengine_ffi.cc``: the
same C loop, handed XLA's own buffers; no Python, no copies per step), else a
``jax.pure_callback`` into the C loop through ctypes. ``GMMIL_CENGINE=callback`` forces
the callback, ``GMMIL_CENGINE=python`` the Python loop (through the callback).

Resets go through the host only for the copies that need one: ``reset_if(key, done)``
samples ``(qpos, qvel)`` in JAX and runs ``mj_resetData`` + ``mj_forward`` on the rows
where ``done`` (gymnasium's ``reset``), leaving zeros elsewhere (``BatchedEnv`` keeps the
stepped data there). A step that MuJoCo reports unstable (``mjWARN_BADQACC``: NaN, Inf or
huge accelerations, after which MuJoCo silently resets that copy) raises
``PhysicsError`` naming the task, the copy and MuJoCo's message; the compiled program
fails and the host loop stops with its last checkpoint.
"""

from __future__ import annotations

import ctypes
import os
import threading
import weakref
from concurrent.futures import ThreadPoolExecutor
from typing import Sequence

import flax.struct
import jax
import jax.numpy as jnp
import mujoco
import numpy as np

# The C loop and the FFI targets are built in cbuild.py; re-exported here, where they are used.
from gmmil_jax.envs.cbuild import FFI_RESET, FFI_STEP, ffi_library, native_loop

__all__ = [
    "BACKENDS",
    "HOST_FIELDS",
    "CEngine",
    "HostData",
    "PhysicsError",
    "physics_error_message",
    "check_backend",
    "resolve_backend",
]

BACKENDS = ("auto", "mjx", "mujoco")
"""Physics backends of the MuJoCo tasks (``envs.make(..., backend=...)``, ``--backend``)."""

HOST_FIELDS = ("qpos", "qvel", "xpos", "xipos", "cvel", "qfrc_actuator", "cinert", "cfrc_ext")
"""``MjData`` fields a task may read (each task names the ones it needs)."""

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS | mujoco.mjtState.mjSTATE_WARMSTART

# MuJoCo's warnings of a diverged simulation (after each, mj_step resets that MjData).
_UNSTABLE = {
    int(mujoco.mjtWarning.mjWARN_BADQPOS): "qpos",
    int(mujoco.mjtWarning.mjWARN_BADQVEL): "qvel",
    int(mujoco.mjtWarning.mjWARN_BADQACC): "qacc",
}


class PhysicsError(RuntimeError):
    """MuJoCo reported an unstable simulation (NaN, Inf or huge accelerations)."""


_UNSTABLE_MARK = "MuJoCo reports an unstable simulation"


def physics_error_message(err: BaseException) -> str | None:
    """The ``PhysicsError`` message that ``err`` carries, or None.

    Raised inside a host callback of a compiled chunk, a ``PhysicsError`` reaches the
    caller as XLA's runtime error whose text holds the original message among the
    callback's traceback; this finds that one line (``"<task>: MuJoCo reports …"``)."""
    seen = err
    while seen is not None:
        if isinstance(seen, PhysicsError):
            return str(seen)
        seen = seen.__cause__ or seen.__context__
    for line in str(err).splitlines():
        at = line.find(_UNSTABLE_MARK)
        if at >= 0:
            head = line[:at].rstrip()  # "...PhysicsError: hopper:" -> the task name
            task = head.rsplit(" ", 1)[-1] if head.endswith(":") else ""
            return f"{task} {line[at:]}".strip()
    return None


def check_backend(backend: str) -> None:
    """Raise a one-line ``ValueError`` for a backend not in ``BACKENDS``."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown physics backend {backend!r}; valid backends: {', '.join(BACKENDS)}")


def resolve_backend(backend: str) -> str:
    """``'auto'`` → ``'mujoco'`` on a CPU platform, ``'mjx'`` on an accelerator; else as given."""
    check_backend(backend)
    if backend != "auto":
        return backend
    return "mujoco" if jax.default_backend() == "cpu" else "mjx"


@flax.struct.dataclass
class HostData:
    """One copy's C-engine data as the task sees it (leading batch axes when batched).

    ``state``: ``uint32 [2 n]``, the bit pattern of the float64 physics state
    (``mjSTATE_FULLPHYSICS | mjSTATE_WARMSTART``, ``n = mj_stateSize``); the other fields
    are float32 copies of ``MjData``'s (``qpos [nq]``, ``qvel [nv]``, ``xpos, xipos
    [nbody, 3]``, ``cvel [nbody, 6]``, ``qfrc_actuator [nv]``, ``cinert [nbody, 10]``,
    ``cfrc_ext [nbody, 6]``); a field the task does not read has a zero-length first axis.
    """

    state: jax.Array
    qpos: jax.Array
    qvel: jax.Array
    xpos: jax.Array
    xipos: jax.Array
    cvel: jax.Array
    qfrc_actuator: jax.Array
    cinert: jax.Array
    cfrc_ext: jax.Array


def _field_shape(model: mujoco.MjModel, name: str) -> tuple[int, ...]:
    return {
        "qpos": (model.nq,),
        "qvel": (model.nv,),
        "xpos": (model.nbody, 3),
        "xipos": (model.nbody, 3),
        "cvel": (model.nbody, 6),
        "qfrc_actuator": (model.nv,),
        "cinert": (model.nbody, 10),
        "cfrc_ext": (model.nbody, 6),
    }[name]


class CEngine:
    """MuJoCo's C engine behind pure JAX functions of one copy (batched by ``vmap``).

    ``forward(qpos, qvel) -> HostData``, ``reset_if(done, qpos, qvel) -> HostData`` and
    ``step(data, action) -> HostData`` are FFI calls (``jax.ffi.ffi_call``; else
    ``jax.pure_callback``s) with ``vmap_method="broadcast_all"``: under any number of
    ``vmap``s they make one host call with every copy's rows, which are split over
    ``num_threads`` threads (default: one per core), each with its own ``MjData``.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        task: str,
        frame_skip: int,
        fields: Sequence[str],
        rne_post_constraint: bool,
        num_threads: int | None = None,
    ):
        unknown = set(fields) - set(HOST_FIELDS)
        if unknown:
            raise ValueError(f"{task}: unknown MjData fields {sorted(unknown)}")
        self.model = model
        self.task = task
        self.frame_skip = int(frame_skip)
        self.fields = tuple(fields)
        self.rne_post_constraint = bool(rne_post_constraint)
        self.num_threads = int(num_threads or os.cpu_count() or 1)
        self.state_size = int(mujoco.mj_stateSize(model, STATE_SPEC))
        self._shapes = {
            f: _field_shape(model, f) if f in self.fields else (0,) for f in HOST_FIELDS
        }
        self._datas = [mujoco.MjData(model) for _ in range(self.num_threads)]
        self._native = native_loop()
        self._data_ptrs = (ctypes.c_void_p * self.num_threads)(*(d._address for d in self._datas))
        # Views onto each MjData's arrays, fetched once: per copy, a pybind attribute lookup
        # costs about as much as a small model's physics step.
        self._views = {
            id(d): (d.ctrl, [(f, getattr(d, f)) for f in self.fields]) for d in self._datas
        }
        self._pool = ThreadPoolExecutor(self.num_threads) if self.num_threads > 1 else None
        # Callbacks of different devices (several CPU devices) may run at once: one at a time.
        self._lock = threading.Lock()
        self._slot = None  # this engine's slot in the FFI library (None: pure_callback)
        # The FFI targets are CPU ones: on an accelerator ('--backend mujoco' there) the
        # compiled loop reaches the C loop through jax.pure_callback, which any platform has.
        on_cpu = jax.default_backend() == "cpu"
        lib = ffi_library() if self._native is not None and on_cpu else None
        if lib is not None:
            self._slot = lib.gmmil_register(
                model._address, self._data_ptrs, self.num_threads, self.frame_skip,
                int(self.rne_post_constraint), int(STATE_SPEC), self.state_size,
                task.encode(),
            )  # fmt: skip
            # Before the MjData go: a stale slot number then fails instead of stepping them.
            weakref.finalize(self, lib.gmmil_unregister, self._slot)

    # --- shapes --------------------------------------------------------------------
    def _result_shapes(self, batch: tuple[int, ...]) -> HostData:
        out = {"state": jax.ShapeDtypeStruct(batch + (2 * self.state_size,), jnp.uint32)}
        for f in HOST_FIELDS:
            out[f] = jax.ShapeDtypeStruct(batch + self._shapes[f], jnp.float32)
        return HostData(**out)

    def _empty(self, n: int) -> dict[str, np.ndarray]:
        out = {"state": np.zeros((n, self.state_size), np.float64)}
        for f in HOST_FIELDS:
            out[f] = np.zeros((n,) + self._shapes[f], np.float32)
        return out

    def _pack(self, out: dict[str, np.ndarray], batch: tuple[int, ...]) -> HostData:
        state = np.ascontiguousarray(out.pop("state")).view(np.uint32)
        return HostData(
            state=state.reshape(batch + (2 * self.state_size,)),
            **{f: out[f].reshape(batch + self._shapes[f]) for f in HOST_FIELDS},
        )

    # --- host work -----------------------------------------------------------------
    def _read(self, d: mujoco.MjData, out: dict[str, np.ndarray], i: int) -> None:
        mujoco.mj_getState(self.model, d, out["state"][i], STATE_SPEC)
        views = self._views.get(id(d))  # None for an outside MjData (data_from)
        for f, view in views[1] if views else [(f, getattr(d, f)) for f in self.fields]:
            out[f][i] = view

    def _parallel(self, fn, n: int) -> None:
        """``fn(d, lo, hi)`` over row ranges, one per thread (its own ``MjData``)."""
        if self._pool is None or n < 2 * self.num_threads:
            fn(self._datas[0], 0, n)
            return
        bounds = np.linspace(0, n, self.num_threads + 1).astype(int)
        futures = [
            self._pool.submit(fn, d, lo, hi)
            for d, lo, hi in zip(self._datas, bounds[:-1], bounds[1:])
        ]
        for f in futures:
            f.result()  # re-raises a thread's PhysicsError

    def _call_native(self, out, mode, n, state=None, ctrl=None, mask=None, qpos=None, qvel=None):
        """One ``gmmil_batch`` call (``cengine.c``) filling ``out``; raises on divergence."""

        def ptr(a):
            return None if a is None else a.ctypes.data

        fields = (ctypes.c_void_p * len(HOST_FIELDS))(
            *(ptr(out[f]) if f in self.fields else None for f in HOST_FIELDS)
        )
        with self._lock:
            unstable = self._native(
                self.model._address, self._data_ptrs, self.num_threads, n, mode,
                self.frame_skip, int(self.rne_post_constraint), int(STATE_SPEC),
                self.state_size, ptr(state), ptr(ctrl), ptr(mask), ptr(qpos), ptr(qvel),
                ptr(out["state"]), fields,
            )  # fmt: skip
        if unstable:
            raise PhysicsError(
                f"{self.task}: MuJoCo reports an unstable simulation (NaN, Inf or huge values "
                "in qpos, qvel or qacc) in a batch of "
                f"{n} copies; the run stops here and keeps its last checkpoint. Lower the "
                "policy's actions or check the model."
            )

    def _host_forward(self, mask, qpos, qvel):
        batch = qpos.shape[:-1]
        mask = np.broadcast_to(np.asarray(mask, bool), batch).reshape(-1)
        qpos = np.ascontiguousarray(qpos, np.float64).reshape(-1, self.model.nq)
        qvel = np.ascontiguousarray(qvel, np.float64).reshape(-1, self.model.nv)
        out = self._empty(qpos.shape[0])
        if self._native is not None:
            mask8 = np.ascontiguousarray(mask, np.uint8)
            self._call_native(out, 1, qpos.shape[0], mask=mask8, qpos=qpos, qvel=qvel)
            return self._pack(out, batch)
        rows = np.flatnonzero(mask)

        def work(d, lo, hi):
            for i in rows[lo:hi]:
                mujoco.mj_resetData(self.model, d)
                d.qpos[:] = qpos[i]
                d.qvel[:] = qvel[i]
                mujoco.mj_forward(self.model, d)
                self._read(d, out, i)

        with self._lock:
            self._parallel(work, rows.size)
        return self._pack(out, batch)

    def _host_step(self, state, action):
        batch = action.shape[:-1]
        state = np.ascontiguousarray(state).reshape(-1, 2 * self.state_size).view(np.float64)
        action = np.ascontiguousarray(action, np.float64).reshape(-1, self.model.nu)
        out = self._empty(action.shape[0])
        if self._native is not None:
            self._call_native(out, 0, action.shape[0], state=state, ctrl=action)
            return self._pack(out, batch)
        model, fs, spec, rne = self.model, self.frame_skip, STATE_SPEC, self.rne_post_constraint
        step, set_state = mujoco.mj_step, mujoco.mj_setState

        def work(d, lo, hi):
            ctrl = self._views[id(d)][0]
            before = [d.warning[w].number for w in _UNSTABLE]
            for i in range(lo, hi):
                set_state(model, d, state[i], spec)
                ctrl[:] = action[i]
                step(model, d, nstep=fs)
                if rne:
                    mujoco.mj_rnePostConstraint(model, d)
                self._read(d, out, i)
            # Checked once per thread: a diverged copy is rare and stops the run anyway.
            for (w, what), n in zip(_UNSTABLE.items(), before):
                if d.warning[w].number != n:
                    raise PhysicsError(
                        f"{self.task}: MuJoCo reports an unstable simulation in copies {lo}-{hi - 1} "
                        f"(NaN, Inf or huge value in {what} at DOF {d.warning[w].lastinfo}); "
                        "the run stops here and keeps its last checkpoint. Lower the "
                        "policy's actions or check the model."
                    )

        with self._lock:
            self._parallel(work, action.shape[0])
        return self._pack(out, batch)

    # --- JAX side ------------------------------------------------------------------
    def forward(self, qpos: jax.Array, qvel: jax.Array) -> HostData:
        """Gymnasium's reset at ``(qpos [nq], qvel [nv])``: ``mj_resetData``, set, ``mj_forward``."""
        return self.reset_if(jnp.ones((), bool), qpos, qvel)

    def reset_if(self, done: jax.Array, qpos: jax.Array, qvel: jax.Array) -> HostData:
        """``forward`` where ``done`` (bool scalar per copy), zeros elsewhere (host skips them)."""
        args = (jnp.asarray(done, bool), jnp.asarray(qpos, jnp.float32))
        args += (jnp.asarray(qvel, jnp.float32),)
        return self._call(FFI_RESET, self._host_forward, qpos.shape[:-1], args)

    def step(self, data: HostData, action: jax.Array) -> HostData:
        """``ctrl = action``; ``mj_step(nstep=frame_skip)``; the post-constraint RNE if used."""
        action = jnp.asarray(action, jnp.float32)
        return self._call(FFI_STEP, self._host_step, action.shape[:-1], (data.state, action))

    def _call(self, target: str, host_fn, batch: tuple[int, ...], args) -> HostData:
        """One host call for every copy under any ``vmap``s: the FFI target where built (XLA
        hands C its buffers), else ``host_fn`` through ``jax.pure_callback``."""
        shapes = self._result_shapes(batch)
        if self._slot is None:
            return jax.pure_callback(host_fn, shapes, *args, vmap_method="broadcast_all")
        order = ("state",) + HOST_FIELDS
        out = jax.ffi.ffi_call(
            target, [getattr(shapes, f) for f in order], vmap_method="broadcast_all"
        )(*args, slot=np.int64(self._slot))
        return HostData(**dict(zip(order, out)))

    # --- helpers for tests and tools -------------------------------------------------
    def data_from(self, d: mujoco.MjData) -> HostData:
        """The ``HostData`` of an existing ``MjData`` (e.g. gymnasium's), unbatched."""
        out = self._empty(1)
        self._read(d, out, 0)
        return jax.tree.map(jnp.asarray, self._pack(out, ()))

    @staticmethod
    def state_vector(data: HostData) -> np.ndarray:
        """The float64 physics state ``[..., n]`` held in ``data.state``."""
        bits = np.ascontiguousarray(np.asarray(data.state))
        return bits.view(np.float64)

/* The C backend's batched step and reset as XLA FFI handlers (no Python on the path).
 *
 * Built on first use by gmmil_jax/envs/engines.py (a C++17 compiler, the headers of the
 * installed `mujoco` wheel and of jaxlib's `jax.ffi.include_dir()`), registered with
 * `jax.ffi.register_ffi_target` and called with `jax.ffi.ffi_call`: XLA hands the
 * handler its own input and output buffers, so a batched env step costs one C call and
 * no host copies, where `jax.pure_callback` goes through Python, converts every operand
 * and copies every result.
 *
 * The MuJoCo work is `gmmil_batch` of cengine.c (included below, the same code the
 * ctypes path calls), on the engine registered under `slot` (`gmmil_register`: the
 * model, one mjData per thread, frame skip, ...). A slot number, not a pointer, goes
 * into the compiled program, so the program (and the persistent compilation cache's
 * key) is the same in every process that builds its engines in the same order.
 *
 *   gmmil_cengine_step(state u32[..., 2n], action f32[..., nu]; slot)
 *   gmmil_cengine_reset(mask pred[...], qpos f32[..., nq], qvel f32[..., nv]; slot)
 *     -> state u32[..., 2n], the 8 fields of HOST_FIELDS as f32 (zero-length: not read)
 */
#include <mujoco/mujoco.h>
#include <pthread.h>
#include <string.h>

#include <cstdint>
#include <mutex>
#include <string>
#include <vector>

#include "xla/ffi/api/ffi.h"

extern "C" {
#include "cengine.c"
}

namespace ffi = xla::ffi;

namespace {

struct Slot {
  const mjModel* m;
  std::vector<mjData*> datas;
  int nstep, rne, spec, nstate;
  std::string task;
  std::mutex lock;  // one batch at a time on these mjData (several CPU devices may call)
};

std::mutex slots_lock;
std::vector<Slot*> slots;  // null once unregistered; numbers are never reused

Slot* get_slot(int64_t slot) {
  std::lock_guard<std::mutex> g(slots_lock);
  return slot >= 0 && slot < (int64_t)slots.size() ? slots[slot] : nullptr;
}

ffi::Error run_batch(Slot* s, long n, int mode, int nthreads, const mjtNum* state_in, const mjtNum* ctrl,
                     const unsigned char* mask, const mjtNum* qpos, const mjtNum* qvel,
                     ffi::Result<ffi::Buffer<ffi::U32>>& state_out,
                     float* const* fields) {
  if ((long)state_out->element_count() != 2 * n * s->nstate)
    return ffi::Error::InvalidArgument(s->task + ": C engine: state output of the wrong size");
  int unstable;
  {
    std::lock_guard<std::mutex> g(s->lock);
    unstable = gmmil_batch(s->m, s->datas.data(), nthreads, n, mode, s->nstep,
                           s->rne, s->spec, s->nstate, state_in, ctrl, mask, qpos, qvel,
                           reinterpret_cast<mjtNum*>(state_out->typed_data()), fields);
  }
  if (unstable)
    return ffi::Error::Internal(
        s->task +
        ": MuJoCo reports an unstable simulation (NaN, Inf or huge values in qpos, qvel or "
        "qacc) in a batch of " + std::to_string(n) +
        " copies; the run stops here and keeps its last checkpoint. Lower the policy's "
        "actions or check the model.");
  return ffi::Error::Success();
}

template <typename R>
float* field_or_null(R& r) {
  return r->element_count() ? r->typed_data() : nullptr;
}

using F32Out = ffi::Result<ffi::Buffer<ffi::F32>>;

ffi::Error Step(int64_t slot, ffi::Buffer<ffi::U32> state, ffi::Buffer<ffi::F32> action,
                ffi::Result<ffi::Buffer<ffi::U32>> state_out, F32Out qpos, F32Out qvel,
                F32Out xpos, F32Out xipos, F32Out cvel, F32Out qfrc, F32Out cinert,
                F32Out cfrc) {
  Slot* s = get_slot(slot);
  if (!s) return ffi::Error::InvalidArgument("C engine: unknown engine slot");
  const int nu = s->m->nu;
  const long n = nu ? (long)action.element_count() / nu : 0;
  if ((long)state.element_count() != 2 * n * s->nstate)
    return ffi::Error::InvalidArgument(s->task + ": C engine: state and action batches differ");
  std::vector<mjtNum> ctrl(action.typed_data(), action.typed_data() + n * nu);
  float* const fields[F_N] = {field_or_null(qpos),   field_or_null(qvel),
                              field_or_null(xpos),   field_or_null(xipos),
                              field_or_null(cvel),   field_or_null(qfrc),
                              field_or_null(cinert), field_or_null(cfrc)};
  return run_batch(s, n, 0, (int)s->datas.size(), reinterpret_cast<const mjtNum*>(state.typed_data()), ctrl.data(),
                   nullptr, nullptr, nullptr, state_out, fields);
}

ffi::Error Reset(int64_t slot, ffi::Buffer<ffi::PRED> mask, ffi::Buffer<ffi::F32> qpos_in,
                 ffi::Buffer<ffi::F32> qvel_in, ffi::Result<ffi::Buffer<ffi::U32>> state_out,
                 F32Out qpos, F32Out qvel, F32Out xpos, F32Out xipos, F32Out cvel,
                 F32Out qfrc, F32Out cinert, F32Out cfrc) {
  Slot* s = get_slot(slot);
  if (!s) return ffi::Error::InvalidArgument("C engine: unknown engine slot");
  const int nq = s->m->nq, nv = s->m->nv;
  const long n = (long)qpos_in.element_count() / nq;
  if ((long)mask.element_count() != n || (long)qvel_in.element_count() != n * nv)
    return ffi::Error::InvalidArgument(s->task + ": C engine: reset batches differ");
  // Rows not reset are zeros (as the Python loop leaves them); the wrapper keeps its own.
  memset(state_out->typed_data(), 0, state_out->size_bytes());
  F32Out* outs[F_N] = {&qpos, &qvel, &xpos, &xipos, &cvel, &qfrc, &cinert, &cfrc};
  float* fields[F_N];
  for (int f = 0; f < F_N; f++) {
    fields[f] = field_or_null(*outs[f]);
    if (fields[f]) memset(fields[f], 0, (*outs[f])->size_bytes());
  }
  // Called every env step, mostly with no copy to reset: then nothing runs, and a few
  // copies run on the calling thread (the rows, not the copies to reset, are split).
  const bool* m = mask.typed_data();
  long todo = 0;
  for (long i = 0; i < n; i++) todo += m[i];
  if (!todo) return ffi::Error::Success();
  std::vector<mjtNum> q(qpos_in.typed_data(), qpos_in.typed_data() + n * nq);
  std::vector<mjtNum> v(qvel_in.typed_data(), qvel_in.typed_data() + n * nv);
  const int nthreads = todo < 4 * (long)s->datas.size() ? 1 : (int)s->datas.size();
  return run_batch(s, n, 1, nthreads, nullptr, nullptr,
                   reinterpret_cast<const unsigned char*>(mask.typed_data()), q.data(),
                   v.data(), state_out, fields);
}

}  // namespace

extern "C" int gmmil_register(const mjModel* m, mjData* const* datas, int nthreads, int nstep,
                              int rne, int spec, int nstate, const char* task) {
  Slot* s = new Slot();
  s->m = m;
  s->datas.assign(datas, datas + nthreads);
  s->nstep = nstep;
  s->rne = rne;
  s->spec = spec;
  s->nstate = nstate;
  s->task = task;
  std::lock_guard<std::mutex> g(slots_lock);
  slots.push_back(s);
  return (int)slots.size() - 1;
}

/* Called when the engine is garbage-collected (before its mjData are freed): its slot
 * then answers "unknown engine slot" instead of stepping freed memory. */
extern "C" void gmmil_unregister(int slot) {
  Slot* s = nullptr;
  {
    std::lock_guard<std::mutex> g(slots_lock);
    if (slot < 0 || slot >= (int)slots.size()) return;
    s = slots[slot];
    slots[slot] = nullptr;
  }
  if (s) {
    { std::lock_guard<std::mutex> g(s->lock); }  // a batch in flight finishes first
    delete s;
  }
}

#define GMMIL_OUTS                                                                  \
  .Ret<ffi::Buffer<ffi::U32>>()                                                     \
      .Ret<ffi::Buffer<ffi::F32>>()                                                 \
      .Ret<ffi::Buffer<ffi::F32>>()                                                 \
      .Ret<ffi::Buffer<ffi::F32>>()                                                 \
      .Ret<ffi::Buffer<ffi::F32>>()                                                 \
      .Ret<ffi::Buffer<ffi::F32>>()                                                 \
      .Ret<ffi::Buffer<ffi::F32>>()                                                 \
      .Ret<ffi::Buffer<ffi::F32>>()                                                 \
      .Ret<ffi::Buffer<ffi::F32>>()

XLA_FFI_DEFINE_HANDLER_SYMBOL(GmmilStep, Step,
                              ffi::Ffi::Bind()
                                  .Attr<int64_t>("slot")
                                  .Arg<ffi::Buffer<ffi::U32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>() GMMIL_OUTS);

XLA_FFI_DEFINE_HANDLER_SYMBOL(GmmilReset, Reset,
                              ffi::Ffi::Bind()
                                  .Attr<int64_t>("slot")
                                  .Arg<ffi::Buffer<ffi::PRED>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>() GMMIL_OUTS);

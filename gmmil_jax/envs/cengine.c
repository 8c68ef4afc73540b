/* The C backend's inner loop: step or reset a batch of copies of one MuJoCo model.
 *
 * Built on first use by gmmil_jax/envs/engines.py (gcc, against the headers and
 * libmujoco of the installed `mujoco` wheel) and called through ctypes, which releases
 * the GIL. Each of `nthreads` threads owns one mjData and a contiguous range of rows:
 *
 *   step:  mj_setState(state_in[i]); ctrl = ctrl[i]; nstep × mj_step;
 *          [mj_rnePostConstraint]; mj_getState -> state_out[i]; fields -> float32
 *   reset: where mask[i]: mj_resetData; qpos, qvel = qpos[i], qvel[i]; mj_forward;
 *          mj_getState -> state_out[i]; fields -> float32
 *
 * exactly the calls of the Python loop in engines.py (and of gymnasium's step/reset).
 * Returns the number of threads whose mjData recorded a BADQPOS/BADQVEL/BADQACC warning
 * during the call (the simulation diverged); 0 when all is well.
 *
 * MuJoCo's profiling timer is off while a batch runs: the `mujoco` Python bindings install
 * `mjcb_time` (a clock read), which every mj_step calls at each of its ~20 timed stages to
 * fill `d->timer`, profiling figures that nothing here reads and that are no part of the
 * physics state; on small models those clock reads were a third of a step's CPU time.
 * The last batch to finish puts the callback back.
 */
#include <mujoco/mujoco.h>
#include <pthread.h>
#include <string.h>

enum { F_QPOS, F_QVEL, F_XPOS, F_XIPOS, F_CVEL, F_QFRC_ACTUATOR, F_CINERT, F_CFRC_EXT, F_N };

typedef struct {
  const mjModel* m;
  mjData* d;
  long lo, hi;
  int mode; /* 0 step, 1 reset */
  int nstep, rne, spec, nstate;
  const mjtNum* state_in;
  const mjtNum* ctrl;
  const unsigned char* mask;
  const mjtNum* qpos;
  const mjtNum* qvel;
  mjtNum* state_out;
  float* const* fields;
  int unstable;
} Job;

static int field_size(const mjModel* m, int f) {
  switch (f) {
    case F_QPOS: return m->nq;
    case F_QVEL: return m->nv;
    case F_XPOS: return 3 * m->nbody;
    case F_XIPOS: return 3 * m->nbody;
    case F_CVEL: return 6 * m->nbody;
    case F_QFRC_ACTUATOR: return m->nv;
    case F_CINERT: return 10 * m->nbody;
    case F_CFRC_EXT: return 6 * m->nbody;
  }
  return 0;
}

static const mjtNum* field_ptr(const mjData* d, int f) {
  switch (f) {
    case F_QPOS: return d->qpos;
    case F_QVEL: return d->qvel;
    case F_XPOS: return d->xpos;
    case F_XIPOS: return d->xipos;
    case F_CVEL: return d->cvel;
    case F_QFRC_ACTUATOR: return d->qfrc_actuator;
    case F_CINERT: return d->cinert;
    case F_CFRC_EXT: return d->cfrc_ext;
  }
  return 0;
}

static int warnings(const mjData* d) {
  return d->warning[mjWARN_BADQPOS].number + d->warning[mjWARN_BADQVEL].number +
         d->warning[mjWARN_BADQACC].number;
}

static pthread_mutex_t timer_lock = PTHREAD_MUTEX_INITIALIZER;
static int timer_users = 0;
static mjfTime saved_timer = 0;

static void timer_off(void) {
  pthread_mutex_lock(&timer_lock);
  if (timer_users++ == 0) {
    saved_timer = mjcb_time;
    mjcb_time = 0;
  }
  pthread_mutex_unlock(&timer_lock);
}

static void timer_back(void) {
  pthread_mutex_lock(&timer_lock);
  if (--timer_users == 0) mjcb_time = saved_timer;
  pthread_mutex_unlock(&timer_lock);
}

static void read_out(Job* j, long i) {
  mj_getState(j->m, j->d, j->state_out + i * j->nstate, j->spec);
  for (int f = 0; f < F_N; f++) {
    float* dst = j->fields[f];
    if (!dst) continue;
    int n = field_size(j->m, f);
    const mjtNum* src = field_ptr(j->d, f);
    dst += i * n;
    for (int k = 0; k < n; k++) dst[k] = (float)src[k];
  }
}

static void* run(void* arg) {
  Job* j = (Job*)arg;
  const mjModel* m = j->m;
  mjData* d = j->d;
  int before = warnings(d);
  for (long i = j->lo; i < j->hi; i++) {
    if (j->mode == 0) {
      mj_setState(m, d, j->state_in + i * j->nstate, j->spec);
      memcpy(d->ctrl, j->ctrl + i * m->nu, sizeof(mjtNum) * m->nu);
      for (int k = 0; k < j->nstep; k++) mj_step(m, d);
      if (j->rne) mj_rnePostConstraint(m, d);
    } else {
      if (!j->mask[i]) continue;
      mj_resetData(m, d);
      memcpy(d->qpos, j->qpos + i * m->nq, sizeof(mjtNum) * m->nq);
      memcpy(d->qvel, j->qvel + i * m->nv, sizeof(mjtNum) * m->nv);
      mj_forward(m, d);
    }
    read_out(j, i);
  }
  j->unstable = warnings(d) != before;
  return 0;
}

int gmmil_batch(const mjModel* m, mjData* const* datas, int nthreads, long n, int mode,
                int nstep, int rne, int spec, int nstate, const mjtNum* state_in,
                const mjtNum* ctrl, const unsigned char* mask, const mjtNum* qpos,
                const mjtNum* qvel, mjtNum* state_out, float* const* fields) {
  Job jobs[64];
  pthread_t threads[64];
  if (nthreads > 64) nthreads = 64;
  if (nthreads > n) nthreads = n > 0 ? (int)n : 1;
  for (int t = 0; t < nthreads; t++) {
    Job j = {m, datas[t], n * t / nthreads, n * (t + 1) / nthreads, mode, nstep, rne, spec,
             nstate, state_in, ctrl, mask, qpos, qvel, state_out, fields, 0};
    jobs[t] = j;
  }
  timer_off();
  for (int t = 1; t < nthreads; t++) pthread_create(&threads[t], 0, run, &jobs[t]);
  run(&jobs[0]);
  int unstable = jobs[0].unstable;
  for (int t = 1; t < nthreads; t++) {
    pthread_join(threads[t], 0);
    unstable += jobs[t].unstable;
  }
  timer_back();
  return unstable;
}

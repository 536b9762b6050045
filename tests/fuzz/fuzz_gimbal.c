/* Seeded random and adversarial calls of the generated gimbal C, with an oracle per call.
 *
 * Built together with generated/<real>/gimbal.c and fuzz_abi.h (written by tests/fuzz/run.py
 * from gimbalgen/abi.py: every gimbal_params field with its rule and flag, the sensors, the
 * flags), normally with -fsanitize=address,undefined -fno-sanitize-recover=all.
 *
 *   fuzz_gimbal SEED CALLS TICKS [--ctrl-first K] [--episode-first E] [--verbose] [--no-fill]
 *
 * CALLS gimbal_ctrl_step calls (call k draws from its own stream: seed and k), then TICKS
 * estimator ticks in episodes (gimbal_state_init, then gimbal_step / gimbal_mekf_step; episode e
 * draws from seed and e). Deterministic for a seed. --ctrl-first / --episode-first start at a
 * later call or episode (to replay one that a failure names); --verbose prints every call;
 * --no-fill leaves outputs and states uninitialised before the calls (for valgrind).
 *
 * What each call is checked for, from what was fed (not from what the code computed):
 *  - gimbal_params_check() == the ABI's rules applied here (the camera inertia's definiteness
 *    is not judged where the precision cannot tell: overflow, underflow, cancellation);
 *  - a broken parameter in the part the entry point reads: status == GIMBAL_STATUS_BAD_PARAMS
 *    exactly, the torques 0, the state (and gimbal_mekf_step's outputs) byte for byte untouched,
 *    gimbal_state_init returns the estimator part's flags; a broken parameter in the other part
 *    changes nothing;
 *  - gimbal_ctrl_step: a NaN/inf input: status == INPUT_NONFINITE exactly, torques 0; else a
 *    quaternion r0 or r3d with | |r| - 1 | > UNIT_TOL: status == NONUNIT exactly, torques 0;
 *  - a computed torque: finite; |tau| <= tau_max; tau == tau_ff + tau_fb saturated to
 *    +-tau_max; SATURATED iff some |tau_ff + tau_fb| > tau_max; TAU_NONFINITE only with all
 *    torques 0, and never for plausible inputs with ordinary parameters; SINGULAR iff
 *    |cos q2| < cos 80 deg (not judged within a rounding band of the threshold); no other flag;
 *  - gimbal_step / gimbal_mekf_step: REJECT_* == the samples whose valid bit is clear or whose
 *    magnitude is not below FZ_SATURATION of the full scale (gyro_range, accel_range; below
 *    Q_RANGE for the encoders);
 *    COASTING == no IMU0 gyro and (no IMU3 gyro or no encoders); BAD_SETPOINT == the set-point
 *    non-finite or non-unit, with torques 0 and no torque flag; the encoder angles used == the
 *    sample when it is accepted and not flagged FAULT_Q (off its gyro prediction); no flag but
 *    the documented ones (REJECT_*, COASTING, REINIT and the diagnoses); without a fault the
 *    state is finite; a state made non-finite (a fault injected between ticks) is flagged
 *    REINIT (or DIVERGED / RESUMED, which re-initialise too) within FZ_WINDOW ticks (the check
 *    runs on a slice per tick; the most it took is the summary's reinit_latency_max), and
 *    REINIT leaves exactly the state that gimbal_state_init makes from the same sample;
 *    gimbal_step == gimbal_mekf_step then gimbal_ctrl_step on its outputs, bit for bit (any
 *    NaN equal to any NaN);
 *  - "ordinary" episodes (no valid but extreme parameter, no accepted encoder outlier so far):
 *    the whole state finite after every tick, never REINIT without a fault, the estimate finite
 *    with unit quaternions. Elsewhere what happens instead is counted as a note (the summary's
 *    "notes", with the first place): not a failure, as the contract allows it;
 *  - the return value == out->status; the inputs (const) unchanged; a repeated call gives the
 *    same bytes (no hidden state, every output written);
 *  - then ticks/4 identification ticks in episodes (gimbal_ident_start, _step, _finish): bad
 *    parameters refused (BAD_PARAMS exactly, tau 0, the state untouched), a start without
 *    encoders refused (SENSOR, the state untouched); every step: the return == out->status, no
 *    undocumented flag, the torque finite, |tau| <= tau_max, tau_ff == tau, tau_fb == 0, tau 0
 *    once aborted (MOVED, SENSOR, TRACKING, CORRUPT, sticky); through bad samples, state faults
 *    and a jump into the record or to its end; the fit: WRITTEN only after DONE, no abort and no
 *    refusal, and then p's camera == res->camera and gimbal_params_check passes, else p byte for
 *    byte unchanged; also of crafted states that the fit accepts, and of unphysical ones.
 * Every flag seen is counted; the summary is one JSON line (failures: the number of checks
 * that failed; exit status 1 then). */
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "gimbal.h"
#include "fuzz_abi.h"

typedef gimbal_real real;

#if GIMBALGEN_REAL_IS_FLOAT
#define R_NAME "float"
#define R_MAX FLT_MAX
#define R_MIN FLT_MIN
#define R_EPS FLT_EPSILON
#define R_MAX_10_EXP FLT_MAX_10_EXP
#define R_NEXT(x, y) nextafterf((x), (y))
#define R_ABS(x) fabsf(x)
#else
#define R_NAME "double"
#define R_MAX DBL_MAX
#define R_MIN DBL_MIN
#define R_EPS DBL_EPSILON
#define R_MAX_10_EXP DBL_MAX_10_EXP
#define R_NEXT(x, y) nextafter((x), (y))
#define R_ABS(x) fabs(x)
#endif

#define PI 3.14159265358979323846
#define TS 0.001
#define G 9.81
/* chance per tick of a bad sample and of one at the full scale (-D to experiment) */
#ifndef FZ_P_BAD
#define FZ_P_BAD 0.08
#endif
#ifndef FZ_P_EDGE
#define FZ_P_EDGE 0.03
#endif
#define COS80_SQ 0.030153689607045803 /* cos(80 deg)^2 */

/* ---- PRNG: splitmix64, one stream per call / episode ---------------------------------- */

static uint64_t rng;

static uint64_t rnd_u64(void) {
  uint64_t z = (rng += 0x9E3779B97F4A7C15ull);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

static void rnd_seed(uint64_t seed, uint64_t stream, uint64_t index) {
  rng = seed ^ (stream << 56) ^ (index * 0xD1B54A32D192ED03ull);
  (void)rnd_u64();
  (void)rnd_u64();
}

static double rnd_u(void) { return (double)(rnd_u64() >> 11) * (1.0 / 9007199254740992.0); }
static double rnd_range(double a, double b) { return a + (b - a) * rnd_u(); }
static unsigned rnd_below(unsigned n) { return (unsigned)(rnd_u64() % n); }
static int rnd_chance(double p) { return rnd_u() < p; }
static double rnd_sign(void) { return (rnd_u64() & 1u) ? 1.0 : -1.0; }

static double rnd_normal(void) {
  double u = rnd_u(), v = rnd_u();
  if (u < 1e-300) u = 1e-300;
  return sqrt(-2.0 * log(u)) * cos(2.0 * PI * v);
}

/* ---- checks, cases, flags ---------------------------------------------------------------- */

#define CHECK_LIST(X)                                                                            \
  X(params_check_rules) X(return_is_status) X(inputs_unchanged) X(repeat_same_bytes)            \
  X(bad_params_status) X(bad_params_zero_torque) X(bad_params_state_untouched)                  \
  X(bad_params_outputs_untouched) X(other_group_params_ignored)                                 \
  X(input_nonfinite_status) X(input_nonfinite_zero_torque) X(nonunit_status)                    \
  X(nonunit_zero_torque) X(only_documented_flags) X(torque_finite) X(torque_within_tau_max)     \
  X(torque_is_saturated_sum) X(saturated_iff_sum_exceeds) X(tau_nonfinite_zero_torque)          \
  X(no_tau_nonfinite_when_plausible) X(singular_iff_cos_q2) X(reject_bits) X(coasting)          \
  X(bad_setpoint) X(bad_setpoint_zero_torque) X(q_used_is_sample_or_held)                       \
  X(state_checked_part_finite) X(state_finite)                                                  \
  X(reinit_after_injected_fault) X(reinit_is_fresh_init) X(no_reinit_when_ordinary)             \
  X(estimate_finite) X(estimate_unit) X(init_returns_estimator_flags)                           \
  X(init_bad_state_untouched) X(init_state_finite) X(step_is_estimator_then_controller)         \
  X(no_estimate_until_ready) X(no_torque_until_ready)                                           \
  X(model_kernels_finite) X(ident_start_rules) X(ident_bad_params) X(ident_return_is_status)    \
  X(ident_only_documented_flags) X(ident_torque_finite) X(ident_torque_within_tau_max)          \
  X(ident_torque_is_ff) X(ident_abort_zero_torque) X(ident_finish_rules)

#define CASE_LIST(X)                                                                             \
  X(ctrl_plausible) X(ctrl_nonfinite) X(ctrl_extreme_finite) X(ctrl_nonunit)                    \
  X(ctrl_nonunit_boundary) X(ctrl_gimbal_lock) X(ctrl_wild) X(ctrl_rot_ff_zero)                 \
  X(params_default) X(params_valid) X(params_valid_extreme) X(params_bad)                       \
  X(params_bad_boundary) X(params_bad_other_group) X(params_spd_undecided)                      \
  X(ep_default) X(ep_valid) X(ep_extreme_valid) X(ep_lock) X(tick_gimbal_step)                  \
  X(tick_mekf_step) X(tick_valid_bits) X(tick_bad_sample) X(tick_full_scale_edge)               \
  X(tick_outage) X(tick_blackout) X(tick_frozen) X(tick_acc_lie) X(tick_state_wild) X(tick_inrange_outlier) X(tick_bad_setpoint)                                   \
  X(tick_bad_params_controller) X(tick_bad_params_estimator) X(tick_state_fault)                \
  X(tick_compare) X(init_bad_params) X(ident_run) X(ident_bad_sample) X(ident_state_fault) \
  X(ident_near_end) X(ident_finish_crafted) X(ident_finish_unphysical)

/* What the code does that the contract allows but that is worth knowing (counted, with the
 * first place it happened; not failures): only outside "ordinary" episodes, i.e. with valid but
 * extreme parameters or after an accepted encoder outlier, or after an injected fault
 * (tests/fuzz/README.md). */
#define NOTE_LIST(X)                                                                             \
  X(init_state_nonfinite) X(unchecked_state_nonfinite) X(estimate_nonfinite)                     \
  X(reinit_without_fault) X(attitude_nonunit) X(step_differs_on_wild_estimate)                   \
  X(step_launders_tau_hold)

#define AS_ENUM(n) n,
#define AS_NAME(n) #n,
enum { CHECK_LIST(AS_ENUM) N_CHECKS };
enum { CASE_LIST(AS_ENUM) N_CASES };
enum { NOTE_LIST(AS_ENUM) N_NOTES };
static const char *const note_name[] = {NOTE_LIST(AS_NAME)};
static unsigned long note_count[N_NOTES];
static char note_first[N_NOTES][160];
static const char *const check_name[] = {CHECK_LIST(AS_NAME)};
static const char *const case_name[] = {CASE_LIST(AS_NAME)};
static unsigned long check_count[N_CHECKS], check_fail[N_CHECKS], case_count[N_CASES];
static unsigned long flag_count[FZ_N_FLAGS];
static unsigned long failures, failed_units, dumps;
static int unit_failed, last_failed, verbose;
static int fill = 1; /* 0 (--no-fill, for valgrind): outputs and states start uninitialised */

/* Fill what the code is to write with a pattern, so that the checks see what it did not write
 * (with --no-fill, valgrind sees it instead). */
static void prefill(void *p, int byte, size_t n) {
  if (fill) memset(p, byte, n);
}
static char where[160];

#define MAX_MESSAGES 40
#define MAX_DUMPS 8

static void fail(int id, const char *msg) {
  ++check_fail[id];
  if (++failures <= MAX_MESSAGES) printf("FAIL %s: %s: %s\n", check_name[id], where, msg);
  unit_failed = 1;
}

static void note(int id) {
  if (note_count[id]++ == 0) strcpy(note_first[id], where);
}

#define CHECK(id, cond, msg)            \
  do {                                  \
    ++check_count[id];                  \
    last_failed = !(cond);              \
    if (last_failed) fail(id, msg);     \
  } while (0)

static void count_kind(uint32_t flags, int kind) {
  size_t i;
  for (i = 0; i < FZ_N_FLAGS; ++i) {
    if (FZ_FLAGS[i].params == kind && (flags & FZ_FLAGS[i].mask)) ++flag_count[i];
  }
}
static void count_status(uint32_t status) { count_kind(status, 0); }
static void count_params_flags(uint32_t flags) { count_kind(flags, 1); }

/* ---- reals ------------------------------------------------------------------------------ */

static real *at(void *base, size_t offset) { return (real *)(void *)((char *)base + offset); }
static const real *cat(const void *base, size_t offset) {
  return (const real *)(const void *)((const char *)base + offset);
}

static int finite_n(const real *x, int n) {
  int i;
  for (i = 0; i < n; ++i) {
    if (!isfinite(x[i])) return 0;
  }
  return 1;
}

static int zero_n(const real *x, int n) {
  int i;
  for (i = 0; i < n; ++i) {
    if (x[i] != (real)0) return 0;
  }
  return 1;
}

/* A huge or tiny finite value, or a special one, of either sign. */
static real adv_finite(void) {
  double m;
  switch (rnd_below(12)) {
    case 0: return (real)(rnd_sign() * R_MAX);
    case 1: return (real)(rnd_sign() * R_MAX * rnd_range(0.25, 1.0));
    case 2: return (real)(rnd_sign() * 1e30);
    case 3: return (real)(rnd_sign() * sqrt(R_MAX) * rnd_range(0.5, 2.0)); /* squares overflow */
    case 4: return (real)(rnd_sign() * R_MIN);
    case 5: return (real)(rnd_sign() * R_MIN * rnd_range(0.0, 1.0));     /* subnormal */
    case 6: return (real)rnd_sign() * R_NEXT((real)0, (real)1);          /* the smallest */
    case 7: return (rnd_u64() & 1u) ? (real)-0.0 : (real)0.0;
    case 8: return (real)(rnd_sign() * rnd_range(1e3, 1e7));
    case 9:
      m = pow(10.0, rnd_range(-R_MAX_10_EXP - 6, R_MAX_10_EXP));
      return (real)(rnd_sign() * m);
    case 10: return (real)(rnd_sign() * 1e-30);
    default: return (real)rnd_sign();
  }
}

static real adv_nonfinite(void) {
  switch (rnd_below(4)) {
    case 0: return (real)NAN;
    case 1: return -(real)NAN;
    case 2: return (real)INFINITY;
    default: return -(real)INFINITY;
  }
}

static void random_quat(real r[4]) {
  double v[4], n;
  int i;
  do {
    n = 0;
    for (i = 0; i < 4; ++i) {
      v[i] = rnd_normal();
      n += v[i] * v[i];
    }
  } while (n < 1e-6);
  n = sqrt(n);
  for (i = 0; i < 4; ++i) r[i] = (real)(v[i] / n);
}

/* |r| without overflow or underflow. */
static double norm4(const real r[4]) {
  double m = 0, s = 0;
  int i;
  for (i = 0; i < 4; ++i) {
    if (fabs((double)r[i]) > m) m = fabs((double)r[i]);
  }
  if (m == 0) return 0;
  for (i = 0; i < 4; ++i) s += ((double)r[i] / m) * ((double)r[i] / m);
  return m * sqrt(s);
}

/* 1: unit within UNIT_TOL, 0: not, -1: within rounding of the tolerance (either is right). */
static int unit_oracle(const real r[4]) {
  const double d = fabs(norm4(r) - 1.0) - FZ_UNIT_TOL;
  if (fabs(d) <= 64 * R_EPS) return -1;
  return d < 0;
}

/* SINGULAR: |cos q2| < cos 80 deg; -1 within rounding of the threshold, or for q2 NaN (not
 * known: the controller's angles of a tick that re-initialised are gone). */
static int singular_oracle(real q2) {
  const double c = cos((double)q2);
  if (q2 != q2) return -1;
  const double d = c * c - COS80_SQ;
  if (fabs(d) <= 1024 * R_EPS) return -1;
  return d < 0;
}

/* ---- parameters ------------------------------------------------------------------------- */

typedef struct {
  uint32_t group[2];  /* expected flags of the controller's and the estimator's fields */
  int spd_undecided;  /* the inertia's definiteness not decidable in this precision */
  int rotation_undecided; /* an IMU mounting within rounding of the tolerance */
} params_verdict;

/* Positive definiteness of xx yy zz xy xz yz by its leading minors: 1, 0, or -1 where the
 * precision cannot decide (an intermediate product beyond its range, or cancellation). */
static int spd_oracle(const real v[6]) {
  const double a = v[0], b = v[1], c = v[2], d = v[3], e = v[4], f = v[5];
  const double t[] = {a * b, d * d, b * c, f * f, d * c, f * e, d * f, b * e,
                      a * (b * c - f * f), d * (d * c - f * e), e * (d * f - b * e)};
  const double m2 = t[0] - t[1], m3 = t[8] - t[9] + t[10];
  size_t i;
  if (!(a > 0)) return 0;
  for (i = 0; i < sizeof t / sizeof t[0]; ++i) {
    const double x = fabs(t[i]);
    if (!isfinite(x) || x > R_MAX / 8 || (x != 0 && x < R_MIN * 1e3)) return -1;
  }
  if (fabs(m2) <= 64 * R_EPS * (fabs(t[0]) + fabs(t[1]))) return -1;
  if (fabs(m3) <= 256 * R_EPS * (fabs(t[8]) + fabs(t[9]) + fabs(t[10]) + fabs(a * t[2]) +
                                 fabs(d * t[4]) + fabs(e * t[6])))
    return -1;
  return m2 > 0 && m3 > 0;
}

/* A unit quaternion within FZ_ROTATION_TOL (the ABI's rule | |r|^2 - 1 | <= tol): 1, 0, or -1
 * within rounding of the tolerance. */
static int mounting_oracle(const real r[4]) {
  const double n = norm4(r), d = fabs(n * n - 1.0) - FZ_ROTATION_TOL;
  if (fabs(d) <= 64 * R_EPS) return -1;
  return d < 0;
}

/* The rule's range, per entry (spd: only finiteness here), from the ABI's bounds. */
static int rule_holds(const fz_param *f, real x) {
  return x >= (real)f->lo && x <= (real)f->hi;
}

static params_verdict params_oracle(const gimbal_params *p) {
  params_verdict v;
  size_t i;
  int j;
  memset(&v, 0, sizeof v);
  for (i = 0; i < FZ_N_PARAMS; ++i) {
    const fz_param *f = &FZ_PARAMS[i];
    const real *x = cat(p, f->offset);
    int nonfinite = 0, bad = 0;
    for (j = 0; j < f->length; ++j) {
      if (!isfinite(x[j])) nonfinite = 1;
      else if (!rule_holds(f, x[j])) bad = 1;
    }
    if (!nonfinite && f->check == FZ_CHECK_SPD) {
      const int pd = spd_oracle(x);
      if (pd == 0) bad = 1;
      if (pd < 0) v.spd_undecided = 1;
    }
    if (!nonfinite && f->check == FZ_CHECK_QUATERNION) {
      const int rot = mounting_oracle(x);
      bad = rot == 0;                 /* the entries' bounds follow from the rule */
      if (rot < 0) v.rotation_undecided = 1;
    }
    if (!nonfinite && f->check == FZ_CHECK_SIGN) {
      for (j = 0; j < f->length; ++j) bad |= !(x[j] == 1 || x[j] == -1);
    }
    if (nonfinite || bad) v.group[f->group] |= f->flag | (nonfinite ? GIMBAL_PARAMS_NONFINITE : 0u);
  }
  return v;
}

/* gimbal_params_check() against the rules; returns which groups are broken (bit 0 controller,
 * bit 1 estimator), as the code sees them where the oracle cannot decide. */
static int check_params(const gimbal_params *p) {
  const params_verdict v = params_oracle(p);
  const uint32_t got = gimbal_params_check(p), want = v.group[0] | v.group[1];
  /* where the oracle cannot decide, the undecided rule's flag may be set beyond the rules' */
  const uint32_t maybe = (v.spd_undecided ? GIMBAL_PARAMS_CAMERA : 0u) |
                         (v.rotation_undecided ? GIMBAL_PARAMS_CALIBRATION : 0u);
  const int agree = (got & ~maybe) == (want & ~maybe) && (want & maybe & ~got) == 0u;
  int broken;
  count_params_flags(got);
  if (v.spd_undecided) ++case_count[params_spd_undecided];
  CHECK(params_check_rules, agree, "gimbal_params_check() differs from the ABI's rules");
  if (!agree) {
    char m[96];
    sprintf(m, "gimbal_params_check = 0x%lx, rules: 0x%lx", (unsigned long)got,
            (unsigned long)want);
    if (failures <= MAX_MESSAGES) printf("     %s\n", m);
  }
  broken = (v.group[0] != 0u || (v.spd_undecided && (got & GIMBAL_PARAMS_CAMERA))) ? 1 : 0;
  if (v.group[1] != 0u || (v.rotation_undecided && (got & GIMBAL_PARAMS_CALIBRATION))) broken |= 2;
  return broken;
}

/* A value that breaks field f's rule (or a NaN/inf), or sits just inside/outside its range. */
static real bad_value(const fz_param *f, int *boundary) {
  const real lo = f->lo > -R_MAX ? (real)f->lo : R_MIN;   /* a finite-only rule: near 0 */
  const real hi = (real)f->hi;
  *boundary = 0;
  switch (rnd_below(8)) {
    case 0: case 1: return adv_nonfinite();
    case 2: case 3: return adv_finite();
    case 4: return (real)(-rnd_range(1e-3, 10));
    default:
      *boundary = 1;
      switch (rnd_below(6)) {
        case 0: return lo;
        case 1: return R_NEXT(lo, -R_MAX);
        case 2: return hi;
        case 3: return R_NEXT(hi, R_MAX);
        case 4: return (real)-0.0;
        default: return -lo;
      }
  }
}

static void dump_reals(const char *name, const real *x, int n) {
  int i;
  printf("    %-22s = {", name);
  for (i = 0; i < n; ++i) printf("%s%a", i ? ", " : "", (double)x[i]);
  printf("}  /*");
  for (i = 0; i < n; ++i) printf(" %.9g", (double)x[i]);
  printf(" */\n");
}

static void dump_params(const gimbal_params *p) {
  gimbal_params d;
  size_t i;
  gimbal_params_default(&d);
  printf("    gimbal_params: the defaults but\n");
  for (i = 0; i < FZ_N_PARAMS; ++i) {
    const fz_param *f = &FZ_PARAMS[i];
    if (memcmp(cat(p, f->offset), cat(&d, f->offset), (size_t)f->length * sizeof(real)) != 0)
      dump_reals(f->name, cat(p, f->offset), f->length);
  }
}

static void dump_fields(const fz_field *fields, int n, const void *s) {
  int i;
  for (i = 0; i < n; ++i) dump_reals(fields[i].name, cat(s, fields[i].offset), fields[i].length);
}

/* The parameters of a call: the defaults, valid variations, or some fields broken. */
enum { P_DEFAULT, P_VALID, P_EXTREME, P_BAD };

static void vary_params(gimbal_params *p, int extreme) {
  size_t i;
  int j;
  for (i = 0; i < FZ_N_PARAMS; ++i) {
    const fz_param *f = &FZ_PARAMS[i];
    real *x = at(p, f->offset);
    if (!rnd_chance(extreme ? 0.3 : 0.5)) continue;
    for (j = 0; j < f->length; ++j) {
      real v = x[j];
      switch (f->check) {
        case FZ_CHECK_UNIT:
          v = (real)(rnd_below(3) == 0 ? 0.0 : rnd_below(2) ? 1.0 : rnd_u());
          break;
        case FZ_CHECK_SPD:
          if (j < 3) v = (real)(x[j] * rnd_range(0.7, 1.4)); /* stays diagonally dominant */
          break;
        case FZ_CHECK_BANDWIDTH:
          v = (real)(extreme && rnd_chance(0.5) ? (rnd_chance(0.5) ? FZ_BANDWIDTH_MAX : R_MIN)
                                                 : rnd_range(1, FZ_BANDWIDTH_MAX));
          break;
        case FZ_CHECK_NONNEGATIVE:
        case FZ_CHECK_SCALE0:
          v = extreme && rnd_chance(0.3) ? (real)0 : (real)(x[j] * rnd_range(0.0, 3.0));
          break;
        case FZ_CHECK_POSITIVE:
        case FZ_CHECK_SCALE:
        case FZ_CHECK_SLEW:
        case FZ_CHECK_TORQUE:
          if (extreme) {                 /* anywhere in the rule's range, its ends included */
            switch (rnd_below(3)) {
              case 0: v = (real)f->lo; break;
              case 1: v = (real)pow(10.0, rnd_range(log10(f->lo), log10(f->hi))); break;
              default: v = (real)f->hi; break;
            }
          } else {
            v = (real)(x[j] * rnd_range(0.5, 2.0));
          }
          break;
        case FZ_CHECK_EXTENT:            /* either sign, anywhere up to the rule's bound */
          v = extreme ? (real)(rnd_sign() * (rnd_chance(0.3) ? f->hi
                                             : pow(10.0, rnd_range(-6, log10(f->hi)))))
                      : (real)(x[j] + rnd_range(-0.02, 0.02));
          break;
        case FZ_CHECK_QUATERNION:        /* the world model's sensors are frame-aligned */
        case FZ_CHECK_SIGN:
        case FZ_CHECK_ANGLE:
          break;
        case FZ_CHECK_EARTH:             /* any latitude; the poles' rate as the ends */
          v = extreme && rnd_chance(0.3) ? (real)(rnd_sign() * f->hi) : (real)rnd_range(f->lo, f->hi);
          break;
        case FZ_CHECK_WARMUP:            /* a tick up to a second: the episode runs beyond it */
          v = extreme && rnd_chance(0.3) ? (real)f->lo : (real)rnd_range(f->lo, 1.0);
          break;
        default:
          v = extreme ? adv_finite() : (real)(x[j] + rnd_range(-0.02, 0.02));
          if (!isfinite(v)) v = (real)0;
          break;
      }
      x[j] = v;
    }
  }
}

/* Break 1-3 entries (of `group`, or of any group when group < 0). Returns the groups hit. */
static int break_params(gimbal_params *p, int group, int *boundary) {
  int n = 1 + (int)rnd_below(3), hit = 0, k;
  *boundary = 0;
  for (k = 0; k < n; ++k) {
    const fz_param *f;
    int b;
    unsigned j;
    do {
      f = &FZ_PARAMS[rnd_below((unsigned)FZ_N_PARAMS)];
    } while (group >= 0 && f->group != group);
    /* the entry drawn before its value: the two sides of an assignment are evaluated in an
     * unspecified order, and gcc and clang would draw differently */
    j = rnd_below((unsigned)f->length);
    at(p, f->offset)[j] = bad_value(f, &b);
    *boundary |= b;
    hit |= 1 << f->group;
  }
  return hit;
}

static int choose_params(gimbal_params *p) {
  const double u = rnd_u();
  int boundary;
  gimbal_params_default(p);
  if (u < 0.35) {
    ++case_count[params_default];
    return P_DEFAULT;
  }
  if (u < 0.55) {
    vary_params(p, 0);
    ++case_count[params_valid];
    return P_VALID;
  }
  if (u < 0.70) {
    vary_params(p, 1);
    ++case_count[params_valid_extreme];
    return P_EXTREME;
  }
  if (rnd_chance(0.5)) vary_params(p, 0);
  if (break_params(p, -1, &boundary) == 2) ++case_count[params_bad_other_group];
  ++case_count[boundary ? params_bad_boundary : params_bad];
  return P_BAD;
}

/* ---- the torque, shared by gimbal_ctrl_step and gimbal_step ------------------------------ */

#define TORQUE_FLAGS (GIMBAL_STATUS_SATURATED | GIMBAL_STATUS_SINGULAR | GIMBAL_STATUS_TAU_NONFINITE)
#define REJECT_ALL                                                                          \
  (GIMBAL_MEKF_REJECT_OMEGA0 | GIMBAL_MEKF_REJECT_ACC0 | GIMBAL_MEKF_REJECT_OMEGA3 |        \
   GIMBAL_MEKF_REJECT_ACC3 | GIMBAL_MEKF_REJECT_Q)
#define MEKF_ALL (REJECT_ALL | GIMBAL_MEKF_COASTING | GIMBAL_MEKF_REINIT | FZ_DIAG_MASK | \
                  GIMBAL_MEKF_NOT_READY)

static int zero_torque(const gimbal_ctrl_output *o) {
  return zero_n(o->tau, 3) && zero_n(o->tau_ff, 3) && zero_n(o->tau_fb, 3);
}

/* A computed torque: `allowed` the flags that may accompany it (besides TORQUE_FLAGS). */
static void check_torque(const gimbal_params *p, const gimbal_ctrl_output *o, real q2,
                         int plausible, uint32_t allowed) {
  const int sing = singular_oracle(q2);
  int i, sat = 0, clamp_ok = 1, within = 1;
  CHECK(only_documented_flags, (o->status & ~(TORQUE_FLAGS | allowed)) == 0u,
        "a flag other than SATURATED, SINGULAR, TAU_NONFINITE with a computed torque");
  if (sing >= 0)
    CHECK(singular_iff_cos_q2, ((o->status & GIMBAL_STATUS_SINGULAR) != 0u) == sing,
          sing ? "|cos q2| < cos 80 deg without SINGULAR" : "SINGULAR with |cos q2| > cos 80 deg");
  for (i = 0; i < 3; ++i) {
    if (!(R_ABS(o->tau[i]) <= p->tau_max[i])) within = 0;
  }
  CHECK(torque_within_tau_max, within, "|tau| > tau_max (or NaN)");
  if (o->status & GIMBAL_STATUS_TAU_NONFINITE) {
    CHECK(tau_nonfinite_zero_torque, zero_torque(o), "TAU_NONFINITE with a torque != 0");
    CHECK(no_tau_nonfinite_when_plausible, !plausible,
          "TAU_NONFINITE from a plausible state with ordinary parameters");
    return;
  }
  CHECK(torque_finite, finite_n(o->tau, 3) && finite_n(o->tau_ff, 3) && finite_n(o->tau_fb, 3),
        "a non-finite torque without TAU_NONFINITE");
  for (i = 0; i < 3; ++i) {
    const real s = o->tau_ff[i] + o->tau_fb[i], m = p->tau_max[i];
    const real want = s > m ? m : s < -m ? -m : s;
    if (R_ABS(s) > m) sat = 1;
    if (!(o->tau[i] == want)) clamp_ok = 0;
  }
  CHECK(torque_is_saturated_sum, clamp_ok, "tau != tau_ff + tau_fb saturated to +-tau_max");
  CHECK(saturated_iff_sum_exceeds, ((o->status & GIMBAL_STATUS_SATURATED) != 0u) == sat,
        sat ? "|tau_ff + tau_fb| > tau_max without SATURATED"
            : "SATURATED with every |tau_ff + tau_fb| <= tau_max");
}

/* ---- gimbal_ctrl_step ------------------------------------------------------------------- */

static void plausible_ctrl_input(gimbal_ctrl_input *in) {
  int i;
  for (i = 0; i < 3; ++i) {
    in->q[i] = (real)rnd_range(-PI, PI);
    in->dq[i] = (real)rnd_range(-3, 3);
    in->omega3[i] = (real)rnd_range(-3, 3);
    in->omega3d[i] = (real)rnd_range(-2, 2);
    in->omega0[i] = (real)rnd_range(-3, 3);
    in->domega0[i] = (real)rnd_range(-30, 30);
  }
  if (rnd_chance(0.5)) in->q[1] = (real)rnd_range(-1.2, 1.2);
  random_quat(in->r0);
  random_quat(in->r3d);
  {
    /* the specific force of a handle at rest, give or take 2 m/s^2 */
    const double w = in->r0[0], x = in->r0[1], y = in->r0[2], z = in->r0[3];
    const double up[3] = {2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z};
    for (i = 0; i < 3; ++i) in->acc0[i] = (real)(G * up[i] + 2 * rnd_normal());
  }
}

static real *random_entry(gimbal_ctrl_input *in) {
  const fz_field *f = &FZ_FIELDS_CTRL_INPUT[rnd_below(FZ_N_FIELDS_CTRL_INPUT)];
  return at(in, f->offset) + rnd_below((unsigned)f->length);
}

static void scale_quat(real r[4], int *boundary) {
  static const double factor[] = {0.0, 1e-20, 0.5, 0.9, 0.98, 1.02, 1.05, 2.0, 1e10, 1e20, 1e30};
  double k;
  int i;
  *boundary = rnd_chance(0.4);
  if (*boundary) {
    k = 1.0 + rnd_sign() * FZ_UNIT_TOL * (1.0 + rnd_range(-1e-3, 1e-3)); /* around the tolerance */
  } else {
    k = factor[rnd_below(sizeof factor / sizeof factor[0])];
  }
  for (i = 0; i < 4; ++i) r[i] = (real)(r[i] * k);
  if (k == 0.0 && rnd_chance(0.5)) r[rnd_below(4)] = (real)-0.0;
}

static real lock_angle(void) {
  const double deg = PI / 180;
  switch (rnd_below(8)) {
    case 0: return (real)(rnd_sign() * PI / 2);
    case 1: return R_NEXT((real)(rnd_sign() * PI / 2), (real)(rnd_sign() * 4));
    case 2: return (real)(rnd_sign() * (80 * deg + rnd_range(-1e-3, 1e-3)));
    case 3: return (real)(rnd_sign() * (100 * deg + rnd_range(-1e-3, 1e-3)));
    case 4: return (real)(rnd_sign() * rnd_range(80 * deg, 100 * deg));
    case 5: return (real)(rnd_sign() * (PI / 2 + PI * (double)rnd_below(2000)));
    case 6: return (real)(rnd_sign() * rnd_range(100 * deg, PI));
    default: return (real)(rnd_sign() * pow(10.0, rnd_range(1, R_MAX_10_EXP)));
  }
}

static uint64_t seed;

#define OUT_BYTES (offsetof(gimbal_ctrl_output, status) + sizeof(uint32_t)) /* without padding */
#define EST_BYTES (offsetof(gimbal_mekf_output, status) + sizeof(uint32_t))
#define N_STATE (sizeof(gimbal_state) / sizeof(real))

static int inputs_finite(const gimbal_ctrl_input *in) {
  int i;
  for (i = 0; i < FZ_N_FIELDS_CTRL_INPUT; ++i) {
    const fz_field *f = &FZ_FIELDS_CTRL_INPUT[i];
    if (!finite_n(cat(in, f->offset), f->length)) return 0;
  }
  return 1;
}

static void model_kernels(const gimbal_params *p, const gimbal_ctrl_input *in, int judge) {
  real D[9], Et[9], g[3], Jr[12], A[12];
  gimbal_D(p, in->q, D);
  gimbal_Et(p, in->q, in->r0, Et);
  gimbal_g(p, in->q, in->r0, g);
  gimbal_Jr(p, in->q, in->r0, Jr);
  gimbal_A(p, in->q, in->r0, A);
  if (judge)
    CHECK(model_kernels_finite,
          finite_n(D, 9) && finite_n(Et, 9) && finite_n(g, 3) && finite_n(Jr, 12) && finite_n(A, 12),
          "gimbal_D/Et/g/Jr/A non-finite for a plausible state and valid parameters");
}

static void ctrl_call(unsigned long k) {
  gimbal_params p, p0;
  gimbal_ctrl_input in, in0;
  gimbal_ctrl_output out, out2;
  int pmode, kase, broken, ret, plausible, i, n, bnd = 0, u0, u3;
  double u;
  rnd_seed(seed, 1, k);
  sprintf(where, "ctrl call %lu", k);
  unit_failed = 0;
  pmode = choose_params(&p);
  plausible_ctrl_input(&in);
  u = rnd_u();
  if (u < 0.30) {
    kase = ctrl_plausible;
  } else if (u < 0.45) {
    kase = ctrl_nonfinite;
    n = 1 + (int)rnd_below(3);
    for (i = 0; i < n; ++i) *random_entry(&in) = adv_nonfinite();
    if (rnd_chance(0.3)) *random_entry(&in) = adv_finite();
  } else if (u < 0.65) {
    kase = ctrl_extreme_finite;
    n = 1 + (int)rnd_below(4);
    for (i = 0; i < n; ++i) *random_entry(&in) = adv_finite();
  } else if (u < 0.75) {
    const int which = (int)rnd_below(3);
    int b2 = 0;
    if (which != 1) scale_quat(in.r0, &bnd);
    if (which != 0) scale_quat(in.r3d, &b2);
    kase = (bnd || b2) ? ctrl_nonunit_boundary : ctrl_nonunit;
  } else if (u < 0.90) {
    kase = ctrl_gimbal_lock;
    in.q[1] = lock_angle();
    if (rnd_chance(0.3)) bnd = 1, *random_entry(&in) = adv_finite();
  } else {
    kase = ctrl_wild;
    for (i = 0; i < FZ_N_FIELDS_CTRL_INPUT; ++i) {
      const fz_field *f = &FZ_FIELDS_CTRL_INPUT[i];
      int j;
      for (j = 0; j < f->length; ++j) {
        if (rnd_chance(0.3)) at(&in, f->offset)[j] = rnd_chance(0.1) ? adv_nonfinite() : adv_finite();
      }
    }
  }
  ++case_count[kase];
  plausible = (kase == ctrl_plausible || (kase == ctrl_gimbal_lock && !bnd)) && pmode <= P_VALID;
  if (p.rot_ff == (real)0) ++case_count[ctrl_rot_ff_zero];
  p0 = p;
  in0 = in;
  prefill(&out, 0xA5, sizeof out);
  ret = gimbal_ctrl_step(&p, &in, &out);
  count_status(out.status);
  CHECK(return_is_status, ret == (int)out.status, "return value != out->status");
  CHECK(inputs_unchanged, !memcmp(&p, &p0, sizeof p) && !memcmp(&in, &in0, sizeof in),
        "gimbal_ctrl_step changed its const inputs");
  if (rnd_chance(0.125)) {
    prefill(&out2, 0x5A, sizeof out2);
    (void)gimbal_ctrl_step(&p, &in, &out2);
    CHECK(repeat_same_bytes, !memcmp(&out, &out2, OUT_BYTES),
          "a repeated call gave other bytes (an output not written, or hidden state)");
  }
  if ((k & 7u) == 0) model_kernels(&p, &in, plausible);
  broken = check_params(&p);
  if (broken & 1) {
    CHECK(bad_params_status, out.status == GIMBAL_STATUS_BAD_PARAMS,
          "controller parameter broken: status != BAD_PARAMS exactly");
    CHECK(bad_params_zero_torque, zero_torque(&out), "BAD_PARAMS with a torque != 0");
  } else {
    if (broken & 2)
      CHECK(other_group_params_ignored, !(out.status & GIMBAL_STATUS_BAD_PARAMS),
            "BAD_PARAMS from an estimator parameter, which gimbal_ctrl_step does not read");
    u0 = unit_oracle(in.r0);
    u3 = unit_oracle(in.r3d);
    if (!inputs_finite(&in)) {
      CHECK(input_nonfinite_status, out.status == GIMBAL_STATUS_INPUT_NONFINITE,
            "a NaN/inf input: status != INPUT_NONFINITE exactly");
      CHECK(input_nonfinite_zero_torque, zero_torque(&out), "INPUT_NONFINITE with a torque != 0");
    } else if (u0 == 0 || u3 == 0 ||
               ((u0 < 0 || u3 < 0) && out.status == GIMBAL_STATUS_NONUNIT)) {
      CHECK(nonunit_status, out.status == GIMBAL_STATUS_NONUNIT,
            "| |r0| - 1 | or | |r3d| - 1 | > UNIT_TOL: status != NONUNIT exactly");
      CHECK(nonunit_zero_torque, zero_torque(&out), "NONUNIT with a torque != 0");
    } else {
      check_torque(&p, &out, in.q[1], plausible, 0u);
    }
  }
  if (verbose) printf("%s: case %s, status 0x%lx\n", where, case_name[kase], (unsigned long)out.status);
  if (unit_failed) {
    ++failed_units;
    if (dumps++ < MAX_DUMPS) {
      printf("  reproducer: fuzz_gimbal %llu 1 0 --ctrl-first %lu  (case %s)\n",
             (unsigned long long)seed, k, case_name[kase]);
      dump_params(&p);
      printf("    gimbal_ctrl_input:\n");
      dump_fields(FZ_FIELDS_CTRL_INPUT, FZ_N_FIELDS_CTRL_INPUT, &in);
      printf("    -> status 0x%lx\n", (unsigned long)out.status);
      dump_reals("tau", out.tau, 3);
      dump_reals("tau_ff", out.tau_ff, 3);
      dump_reals("tau_fb", out.tau_fb, 3);
    }
  }
}

/* ---- the estimator and the whole tick ----------------------------------------------------- */

static void qmul(const double a[4], const double b[4], double r[4]) {
  r[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3];
  r[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2];
  r[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1];
  r[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0];
}

/* v_child = R(r)^T v_parent */
static void rot_t(const double r[4], const double v[3], double out[3]) {
  const double w = r[0], x = r[1], y = r[2], z = r[3];
  const double R[3][3] = {{w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)},
                          {2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)},
                          {2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z}};
  int i;
  for (i = 0; i < 3; ++i) out[i] = R[0][i] * v[0] + R[1][i] * v[1] + R[2][i] * v[2];
}

static void axis_quat(double angle, int axis, double r[4]) {
  r[0] = cos(angle / 2);
  r[1] = r[2] = r[3] = 0;
  r[1 + axis] = sin(angle / 2);
}

/* A hand-held gimbal, roughly: the handle turns and shakes, the joints move; the samples follow
 * eq. (9) for IMU3's gyro (no lever arms), with biases and noise. Plausible, not exact. */
typedef struct {
  double h[4], w0[3], q[3], dq[3], b0[3], b3[3], acc[3];
  double cam[4], w3[3]; /* the camera's attitude r_I^3 and rate (frame 3), from the last sample */
  double sp_off[4];     /* the set-point: the camera's attitude turned by this (a degree or two) */
  double q2_target;
  int lock, shake, outage[FZ_N_SENSORS], fault_pending;
  int blackout;             /* ticks left of a blackout (no state faults meanwhile) */
  int frozen[FZ_N_SENSORS];             /* ticks a sensor still repeats frz_val (a frozen bus) */
  real frz_val[FZ_N_SENSORS][3];
  int acc_lie;                          /* ticks both accelerometers still read lie[] too much */
  double lie[3];
  int tainted; /* a tick ran with valid but extreme parameters (or the episode has them) */
} world;

static void world_init(world *w) {
  int i;
  memset(w, 0, sizeof *w);
  {
    /* eq. (6) with yaw zero, as gimbal_state_init assumes: the handle tilted by up to 30 deg */
    double a[4], b[4], v[3], n = 0;
    axis_quat(rnd_range(-0.5, 0.5), 0, a);
    axis_quat(rnd_range(-0.5, 0.5), 1, b);
    qmul(a, b, w->h);
    for (i = 0; i < 3; ++i) {
      v[i] = rnd_normal();
      n += v[i] * v[i];
    }
    n = sqrt(n) + 1e-12;
    w->sp_off[0] = cos(rnd_range(0, 2 * PI / 180) / 2);
    for (i = 0; i < 3; ++i) w->sp_off[1 + i] = sqrt(1 - w->sp_off[0] * w->sp_off[0]) * v[i] / n;
  }
  for (i = 0; i < 3; ++i) {
    w->w0[i] = rnd_range(-0.5, 0.5);
    w->q[i] = rnd_range(-1, 1);
    w->dq[i] = rnd_range(-0.5, 0.5);
    w->b0[i] = rnd_range(-0.01, 0.01);
    w->b3[i] = rnd_range(-0.01, 0.01);
  }
  w->lock = rnd_chance(0.25);
  w->q2_target = rnd_sign() * PI / 2 + rnd_range(-0.2, 0.2);
}

static void world_step(world *w) {
  double n = 0, d[4], h[4];
  int i;
  for (i = 0; i < 3; ++i) {
    w->w0[i] += 0.05 * rnd_normal() - 0.002 * w->w0[i];
    if (fabs(w->w0[i]) > 3) w->w0[i] *= 0.9;
    w->dq[i] += 0.05 * rnd_normal() - 0.002 * w->dq[i];
    if (fabs(w->dq[i]) > 2) w->dq[i] *= 0.9;
    n += w->w0[i] * w->w0[i];
  }
  if (w->lock) w->dq[1] += 0.01 * (w->q2_target - w->q[1]) - 0.01 * w->dq[1];
  for (i = 0; i < 3; ++i) w->q[i] += w->dq[i] * TS;
  n = sqrt(n);
  d[0] = cos(n * TS / 2);
  for (i = 0; i < 3; ++i) d[1 + i] = n > 0 ? sin(n * TS / 2) * w->w0[i] / n : 0;
  qmul(w->h, d, h);
  n = sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2] + h[3] * h[3]);
  for (i = 0; i < 4; ++i) w->h[i] = h[i] / n;
  if (w->shake > 0) {
    --w->shake;
  } else if (rnd_chance(0.002)) {
    w->shake = 50 + (int)rnd_below(500);
    for (i = 0; i < 3; ++i) w->acc[i] = 3 * rnd_normal();
  } else {
    w->acc[0] = w->acc[1] = w->acc[2] = 0;
  }
}

static void world_sample(world *w, gimbal_sensors *in) {
  double f0[3], fI[3], r03[4], a[4], b[4], c[4], w3[3], f3[3], t[3];
  double r32[4], r31[4], rz[4], ry[4];
  int i;
  memset(in, 0, sizeof *in); /* the padding after valid too (double), which memcmp reads */
  for (i = 0; i < 3; ++i) fI[i] = w->acc[i];
  fI[2] += G;
  rot_t(w->h, fI, f0);
  axis_quat(w->q[0], 1, a);
  axis_quat(w->q[1], 2, b);
  axis_quat(w->q[2], 0, c);
  qmul(a, b, ry);
  qmul(ry, c, r03);
  /* eq. (9): omega3 = R30 omega0 + R31 [0, dq1, 0] + R32 [0, 0, dq2] + [dq3, 0, 0] */
  rot_t(r03, w->w0, w3);
  qmul(b, c, rz);
  memcpy(r31, rz, sizeof r31);
  memcpy(r32, c, sizeof r32);
  t[0] = 0, t[1] = w->dq[0], t[2] = 0;
  rot_t(r31, t, f3);
  for (i = 0; i < 3; ++i) w3[i] += f3[i];
  t[0] = 0, t[1] = 0, t[2] = w->dq[1];
  rot_t(r32, t, f3);
  for (i = 0; i < 3; ++i) w3[i] += f3[i];
  w3[0] += w->dq[2];
  qmul(w->h, r03, w->cam);
  memcpy(w->w3, w3, sizeof w3);
  rot_t(r03, f0, f3);
  for (i = 0; i < 3; ++i) {
    in->omega0[i] = (real)(w->w0[i] + w->b0[i] + 1e-3 * rnd_normal());
    in->acc0[i] = (real)(f0[i] + 0.01 * rnd_normal());
    in->omega3[i] = (real)(w3[i] + w->b3[i] + 1e-3 * rnd_normal());
    in->acc3[i] = (real)(f3[i] + 0.01 * rnd_normal());
    in->q[i] = (real)(floor(w->q[i] / 2.4e-5 + 0.5) * 2.4e-5);
  }
  in->valid = GIMBAL_VALID_ALL;
}

/* The magnitude a sample must stay below to be used: FZ_SATURATION of an IMU's full scale (in
 * the precision's arithmetic, as the generated C computes it), FZ_Q_RANGE for the encoders. */
static real sample_limit(const fz_sensor *f, const gimbal_params *p) {
  return f->range >= 0 ? (real)FZ_SATURATION * *cat(p, (size_t)f->range) : (real)FZ_Q_RANGE;
}

/* A sample value that is rejected, or sits at the limit. Returns 1 if the value is below the
 * limit (an outlier that the estimator accepts), 2 if that is an encoder sample. */
static int bad_sample(gimbal_sensors *in, const gimbal_params *p, int edge) {
  const fz_sensor *f = &FZ_SENSORS[rnd_below(FZ_N_SENSORS)];
  real *x = at(in, f->offset) + rnd_below(3);
  const real range = sample_limit(f, p);
  const real sign = (real)rnd_sign();
  if (edge) {
    *x = rnd_chance(0.5) ? sign * range : sign * R_NEXT(range, 0);
  } else {
    switch (rnd_below(3)) {
      case 0: *x = adv_nonfinite(); break;
      case 1: *x = adv_finite(); break;
      default: *x = sign * (real)(range * rnd_range(1.0, 100.0)); break;
    }
  }
  if (verbose)
    printf("%s: sample %s[%d] := %a (%g)%s\n", where, f->name, (int)(x - cat(in, f->offset)),
           (double)*x, (double)*x, R_ABS(*x) < range ? ", below the limit" : "");
  return R_ABS(*x) < range ? (f->range < 0 ? 2 : 1) : 0;
}

/* An accepted encoder outlier (up to Q_RANGE = 100 rad: a jump of up to 100 rad in 1 ms) can
 * leave a finite but wild estimate (docs in tests/fuzz/README.md): the rest of the episode is not
 * held to the ordinary checks. Accepted gyro and accelerometer outliers (up to their full
 * scale) are held to them. */
static void taint_outlier(world *w, int accepted) {
  if (accepted) ++case_count[tick_inrange_outlier];
  if (accepted == 2) w->tainted = 1;
}

/* gimbal_state as the vector of its reals (all its fields are gimbal_real). */
static real *state_reals(gimbal_state *s) { return (real *)(void *)s; }

static int state_all_finite(const gimbal_state *s, size_t n) {
  return finite_n((const real *)(const void *)s, (int)n);
}

/* A state just re-initialised (READY) from a sample: the window's first phase and P the
 * initial diagonal one (a propagated P has off-diagonal terms). */
static int looks_reinitialised(const gimbal_state *s) {
  int i, j, k = 0, n = 0;
  while (n * (n + 1) / 2 < (int)(sizeof s->P / sizeof s->P[0])) ++n;
  if (s->ready != 1 || s->phase != 0) return 0;
  for (i = 0; i < n; ++i)
    for (j = i; j < n; ++j, ++k)
      if (j != i && s->P[k] != 0) return 0;
  return 1;
}

/* Two runs of reals the same bit for bit, but any NaN equal to any NaN: the sign and payload of
 * a NaN an operation makes are not specified (IEEE 754), and compilers differ. */
static int same_bits(const void *a, const void *b, size_t bytes) {
  const real *x = (const real *)a, *y = (const real *)b;
  size_t i;
  for (i = 0; i < bytes / sizeof(real); ++i) {
    if (memcmp(&x[i], &y[i], sizeof(real)) != 0 && !(x[i] != x[i] && y[i] != y[i])) return 0;
  }
  return 1;
}

/* The first non-finite field of a struct (for the failure messages). */
static const char *first_nonfinite(const fz_field *fields, int n, const void *x) {
  int i;
  for (i = 0; i < n; ++i) {
    if (!finite_n(cat(x, fields[i].offset), fields[i].length)) return fields[i].name;
  }
  return "-";
}

/* One line of detail under the failure just reported. */
#define DETAIL(...)                                        \
  do {                                                     \
    if (last_failed && failures <= MAX_MESSAGES) {         \
      printf("     ");                                     \
      printf(__VA_ARGS__);                                 \
      printf("\n");                                        \
    }                                                      \
  } while (0)

static void fail_detail(const char *what, const char *name) {
  if (last_failed && failures <= MAX_MESSAGES) printf("     %s: %s\n", what, name);
}

static void set_ctrl_input(gimbal_ctrl_input *c, const gimbal_mekf_output *o,
                           const gimbal_setpoint *sp) {
  memcpy(c->q, o->q, sizeof c->q);
  memcpy(c->dq, o->dq, sizeof c->dq);
  memcpy(c->r0, o->r0, sizeof c->r0);
  memcpy(c->acc0, o->acc0, sizeof c->acc0);
  memcpy(c->omega3, o->omega3, sizeof c->omega3);
  memcpy(c->r3d, sp->r3d, sizeof c->r3d);
  memcpy(c->omega3d, sp->omega3d, sizeof c->omega3d);
  memcpy(c->omega0, o->omega0, sizeof c->omega0);
  memcpy(c->domega0, o->domega0, sizeof c->domega0);
}

static unsigned long cmp_n; /* gimbal_step against gimbal_mekf_step + gimbal_ctrl_step */

static int idx_omega0 = -1, idx_omega3 = -1, idx_q = -1;

/* After a tick that ran (no BAD_PARAMS): the state, REINIT. */
/* After a tick that ran (no BAD_PARAMS). ordinary: the episode so far had only ordinary
 * parameters (no valid but extreme value); fault: a non-finite state was injected. */
static int nonfinite_run; /* ticks in a row that ended with a non-finite state, no REINIT */
static int reinit_latency_max; /* the most ticks from an injected fault to its re-initialisation */

/* The re-initialisations a tick flags: REINIT (the integrity check), or DIVERGED / RESUMED (the
 * diagnoses that re-initialise after the tick: a corrupted gate or outage counter ends so). */
#define FLAGGED_REINIT (GIMBAL_MEKF_REINIT | GIMBAL_MEKF_DIVERGED | GIMBAL_MEKF_RESUMED)

static int check_state_after(const gimbal_state *s, const gimbal_params *p, const gimbal_sensors *in,
                             uint32_t status, int fault, int ordinary, int warming) {
  const int reinit = (status & GIMBAL_MEKF_REINIT) != 0u;
  int pending = 0;
  real r0[4];
  /* a fault in a field the tick rewrites before reading it vanishes: then the whole state is
   * finite again, propagated, not re-initialised (a re-initialisation must say so). The check
   * covers a slice of the state per tick: a fault still present is caught within FZ_WINDOW
   * ticks of its injection (fault counts the ticks since). */
  if (fault) {
    int ok = (status & FLAGGED_REINIT) != 0u;
    if (!ok) {
      gimbal_state fresh;
      prefill(&fresh, 0x3C, sizeof fresh);
      (void)gimbal_state_init(&fresh, p, in);
      /* exactly a fresh state, or one re-initialised from the sample, without the flag: an
       * unflagged re-initialisation (but a power-up tick rebuilds the state from its sums,
       * nothing summed yet: a fresh one); else still non-finite within the window: caught
       * later (the check covers a slice per tick) */
      /* warming: a power-up tick (ready 0 before it), which rebuilds the state from its sums,
       * and on its last tick initialises the estimate from them (READY): no re-initialisation */
      if ((memcmp(&fresh, s, sizeof fresh) != 0 || (status & GIMBAL_MEKF_NOT_READY)) &&
          (warming || !looks_reinitialised(s))) {
        ok = state_all_finite(s, FZ_N_REALS_STATE);
        if (!ok && fault <= FZ_WINDOW) pending = 1, ok = 1;
      }
    }
    CHECK(reinit_after_injected_fault, ok,
          "a non-finite state (fault injected) without REINIT within FZ_WINDOW ticks");
    fail_detail("first non-finite state field", first_nonfinite(FZ_FIELDS_STATE, FZ_N_FIELDS_STATE, s));
  }
  if ((status & FLAGGED_REINIT) && fault > reinit_latency_max) reinit_latency_max = fault;
  if (reinit) {
    /* from the sample at once (the heading kept where finite), or, from a power-up whose sums
     * went non-finite, a power-up again: a finite state at the window's start either way (phase
     * 1 when the tick guard re-initialised before the tick ran: then, with a valid but extreme
     * parameter, that tick may overflow again) */
    CHECK(reinit_is_fresh_init,
          (state_all_finite(s, FZ_N_REALS_STATE) || !ordinary) && s->phase <= 1 &&
              (s->ready == 1 || (status & GIMBAL_MEKF_NOT_READY)),
          "the state after REINIT is not a fresh, finite estimate or power-up");
    if (!fault) {
      CHECK(no_reinit_when_ordinary, !ordinary, "REINIT from in-range samples and ordinary parameters");
      note(reinit_without_fault);
    }
    nonfinite_run = 0;
  } else {
    /* the state is non-finite for at most FZ_WINDOW ticks without REINIT (the check covers a
     * slice per tick) */
    nonfinite_run = state_all_finite(s, FZ_STATE_CHECKED) ? 0 : nonfinite_run + 1;
    CHECK(state_checked_part_finite, nonfinite_run <= FZ_WINDOW,
          "the state non-finite for more than FZ_WINDOW ticks without REINIT");
  }
  if (ordinary && !pending) {
    CHECK(state_finite, state_all_finite(s, N_STATE), "a state entry non-finite after the tick");
    fail_detail("first non-finite state field", first_nonfinite(FZ_FIELDS_STATE, FZ_N_FIELDS_STATE, s));
  } else if (!state_all_finite(s, N_STATE) && !reinit) {
    note(unchecked_state_nonfinite);
  }
  gimbal_state_attitude(s, r0);
  if (!ordinary && !(finite_n(r0, 4) && fabs(norm4(r0) - 1) <= FZ_UNIT_TOL)) note(attitude_nonunit);
  if (ordinary && !pending) {
    CHECK(estimate_unit, finite_n(r0, 4) && fabs(norm4(r0) - 1) <= FZ_UNIT_TOL,
          "gimbal_state_attitude not a unit quaternion");
    DETAIL("|gimbal_state_attitude| = %.9g, |s->r0| = %.9g, rot_c %g rot_v %g %g %g", norm4(r0),
           norm4(s->r0), (double)s->rot_c, (double)s->rot_v[0], (double)s->rot_v[1],
           (double)s->rot_v[2]);
  }
  return pending;
}

static void tick(world *w, gimbal_state *s, const gimbal_params *base, unsigned long e,
                 unsigned long t) {
  gimbal_params p = *base, p0;
  gimbal_sensors in, in0;
  gimbal_setpoint sp, sp0;
  gimbal_state before;
  uint32_t rej = 0, status;
  int accepted[FZ_N_SENSORS], i, j, coast, broken, fault = 0, use_mekf, bnd = 0, bad_sp, usp;
  int plausible = !w->tainted; /* ordinary parameters so far and now, a good set-point */
  int ordinary, broke = 0;
  const real *q_used;
  real q_cal[3];
  sprintf(where, "episode %lu tick %lu", e, t);
  unit_failed = 0;
  world_step(w);
  world_sample(w, &in);
  for (i = 0; i < FZ_N_SENSORS; ++i) {
    if (w->outage[i] > 0) {
      --w->outage[i];
      in.valid &= ~FZ_SENSORS[i].valid;
      ++case_count[tick_outage];
    } else if (rnd_chance(0.0002)) {
      w->outage[i] = 1 + (int)rnd_below(400);
    }
  }
  if (rnd_chance(0.001)) {
    ++case_count[tick_blackout];
    /* every sensor gone for long enough that the estimate is re-initialised when they return
     * (DEGRADED, then RESUMED) */
    const int n = 200 + (int)rnd_below(300);
    for (i = 0; i < FZ_N_SENSORS; ++i) w->outage[i] = n;
    w->blackout = n + 1;
  }
  if (w->blackout > 0) --w->blackout;
  for (i = 0; i < FZ_N_SENSORS; ++i) {
    real *x = at(&in, FZ_SENSORS[i].offset);
    if (w->frozen[i] > 0) {
      --w->frozen[i];
      for (j = 0; j < 3; ++j) x[j] = w->frz_val[i][j];
      ++case_count[tick_frozen];
    } else if (rnd_chance(0.0005)) {
      w->frozen[i] = 5 + (int)rnd_below(60);
      for (j = 0; j < 3; ++j) w->frz_val[i][j] = x[j];
    }
  }
  if (w->acc_lie > 0) {
    /* both accelerometers agree on a wrong specific force: the position bound runs away, the
     * accelerometer block gates, the watchdog re-initialises */
    --w->acc_lie;
    for (j = 0; j < 3; ++j) in.acc0[j] += (real)w->lie[j], in.acc3[j] += (real)w->lie[j];
    ++case_count[tick_acc_lie];
  } else if (rnd_chance(0.001)) {
    w->acc_lie = 300 + (int)rnd_below(500);
    for (j = 0; j < 3; ++j) w->lie[j] = 15 * rnd_normal();
  }
  if (rnd_chance(0.08)) {
    ++case_count[tick_valid_bits];
    if (rnd_chance(0.3)) in.valid = (uint32_t)rnd_u64();  /* the high bits too */
    else in.valid &= ~(1u << rnd_below(FZ_N_SENSORS)) & ~(rnd_chance(0.5) ? 1u << rnd_below(FZ_N_SENSORS) : 0u);
  }
  if (rnd_chance(FZ_P_BAD)) {
    ++case_count[tick_bad_sample];
    taint_outlier(w, bad_sample(&in, &p, 0));
  }
  if (rnd_chance(FZ_P_EDGE)) {
    ++case_count[tick_full_scale_edge];
    taint_outlier(w, bad_sample(&in, &p, 1));
  }
  {
    double r[4];
    qmul(w->cam, w->sp_off, r);
    for (i = 0; i < 4; ++i) sp.r3d[i] = (real)r[i];
    for (i = 0; i < 3; ++i) sp.omega3d[i] = (real)w->w3[i];
  }
  if (rnd_chance(0.03)) {
    ++case_count[tick_bad_setpoint];
    plausible = 0;
    if (rnd_chance(0.5)) {
      real *x = rnd_chance(0.6) ? &sp.r3d[rnd_below(4)] : &sp.omega3d[rnd_below(3)];
      *x = rnd_chance(0.5) ? adv_nonfinite() : adv_finite();
    } else {
      scale_quat(sp.r3d, &bnd);
    }
  }
  if (rnd_chance(0.03)) {
    const int hit = break_params(&p, (int)rnd_below(3) - 1, &bnd);
    plausible = 0;
    broke = 1;
    if (hit & 1) ++case_count[tick_bad_params_controller];
    if (hit & 2) ++case_count[tick_bad_params_estimator];
  }
  if (w->fault_pending) fault = w->fault_pending + 1;    /* ticks since the injection */
  /* not in a blackout: a fault there re-initialises from a sample without a tilt, a power-up,
   * and the blackout's end would never say RESUMED */
  if (w->blackout == 0 && rnd_chance(0.003)) {
    ++case_count[tick_state_fault];
    const unsigned idx = rnd_below(FZ_STATE_CHECKED);
    state_reals(s)[idx] = rnd_chance(0.7) ? (real)NAN : adv_nonfinite();
    if (verbose) printf("%s: fault injected: state real %u := %g\n", where, idx, (double)state_reals(s)[idx]);
    fault = 1;
  }
  if (s->ready == 1 && rnd_chance(0.003)) {
    /* a finite but wrong estimate (the handle 50 m away): the accelerometer block gates it
     * window after window until the watchdog re-initialises (DIVERGED); not in a power-up,
     * which rebuilds the state from its sums */
    ++case_count[tick_state_wild];
    for (i = 0; i < 3; ++i) s->pos[i] = (real)(50.0 * rnd_sign());
    plausible = 0;
  }
  if (fault) plausible = 0;
  use_mekf = rnd_chance(0.2);
  before = *s;
  in0 = in;
  sp0 = sp;
  p0 = p;
  for (i = 0; i < FZ_N_SENSORS; ++i) {
    const fz_sensor *f = &FZ_SENSORS[i];
    const real *x = cat(&in, f->offset);
    const real range = sample_limit(f, &p);
    accepted[i] = (in.valid & f->valid) != 0u;
    for (j = 0; j < 3; ++j) {
      if (!(R_ABS(x[j]) < range)) accepted[i] = 0;
    }
    if (!accepted[i]) rej |= f->reject;
  }
  coast = !accepted[idx_omega0] && (!accepted[idx_omega3] || !accepted[idx_q]);
  /* the sample calibrated as the kernel does it, in the same precision: direction (reading - zero) */
  for (j = 0; j < 3; ++j) q_cal[j] = p.encoder_direction[j] * (in.q[j] - p.encoder_zero[j]);
  q_used = q_cal;
  broken = check_params(&p);
  /* a "broken" finite-only field may hold a valid but extreme value: the state may go wild */
  if (broke && (use_mekf ? !(broken & 2) : !broken)) w->tainted = 1;
  ordinary = !w->tainted;
  if (use_mekf) {
    gimbal_mekf_output o, o0;
    ++case_count[tick_mekf_step];
    prefill(&o, 0xA5, sizeof o);
    if (fill) o0 = o;
    status = (uint32_t)gimbal_mekf_step(s, &p, &in, &o);
    count_status(o.status);
    CHECK(return_is_status, status == o.status, "return value != out->status");
    CHECK(inputs_unchanged, !memcmp(&p, &p0, sizeof p) && !memcmp(&in, &in0, sizeof in),
          "gimbal_mekf_step changed its const inputs");
    if (broken & 2) {
      CHECK(bad_params_status, o.status == GIMBAL_STATUS_BAD_PARAMS,
            "estimator parameter broken: status != BAD_PARAMS exactly");
      CHECK(bad_params_state_untouched, !memcmp(s, &before, sizeof before),
            "BAD_PARAMS but the state changed");
      if (fill)
        CHECK(bad_params_outputs_untouched, !memcmp(&o, &o0, offsetof(gimbal_mekf_output, status)),
              "BAD_PARAMS but gimbal_mekf_step wrote its outputs");
      if (fault) w->fault_pending = fault > 1 ? fault - 1 : 1;    /* no tick ran */
    } else {
      if (broken & 1)
        CHECK(other_group_params_ignored, !(o.status & GIMBAL_STATUS_BAD_PARAMS),
              "BAD_PARAMS from a controller parameter, which gimbal_mekf_step does not read");
      CHECK(only_documented_flags, (o.status & ~MEKF_ALL) == 0u,
            "gimbal_mekf_step: a flag other than REJECT_*, COASTING, REINIT, the diagnoses");
      CHECK(reject_bits, (o.status & REJECT_ALL) == rej, "REJECT_* != the samples rejected");
      CHECK(coasting, ((o.status & GIMBAL_MEKF_COASTING) != 0u) == coast,
            "COASTING != no IMU0 gyro and (no IMU3 gyro or no encoders)");
      if (!fault && ordinary) {
        CHECK(estimate_finite,
              finite_n((const real *)(const void *)&o, (int)(offsetof(gimbal_mekf_output, status) / sizeof(real))),
              "a non-finite estimate");
        CHECK(estimate_unit, fabs(norm4(o.r0) - 1) <= FZ_UNIT_TOL && fabs(norm4(o.r3) - 1) <= FZ_UNIT_TOL,
              "the estimate's r0 or r3 is not a unit quaternion");
      } else if (!fault &&
                 !finite_n((const real *)(const void *)&o, (int)(offsetof(gimbal_mekf_output, status) / sizeof(real)))) {
        note(estimate_nonfinite);
      }
      /* an encoder off its gyro prediction is dead-reckoned (FAULT_Q), as is a rejected one;
       * during the power-up there is no estimate (zeros, identity attitudes). A REINIT tick's
       * estimate is from the corrupted state (a NaN in the encoder test's flags loses the
       * diagnoses: REINIT at once) */
      if (o.status & GIMBAL_MEKF_NOT_READY)
        CHECK(no_estimate_until_ready, o.r0[0] == 1 && o.r3[0] == 1 && zero_n(o.q, 3) && zero_n(o.dq, 3),
              "NOT_READY with an estimate");
      else if (accepted[idx_q] && !(o.status & (GIMBAL_MEKF_FAULT_Q | GIMBAL_MEKF_REINIT)))
        CHECK(q_used_is_sample_or_held, o.q[0] == q_used[0] && o.q[1] == q_used[1] && o.q[2] == q_used[2],
              "out->q is not the calibrated encoder sample, accepted without FAULT_Q");
      DETAIL("out->q %a %a %a, expected (%s) %a %a %a", (double)o.q[0], (double)o.q[1],
             (double)o.q[2], accepted[idx_q] ? "the sample" : "held", (double)q_used[0],
             (double)q_used[1], (double)q_used[2]);
      w->fault_pending = check_state_after(s, &p, &in, o.status, fault, ordinary, before.ready == 0) ? fault : 0;
    }
  } else {
    gimbal_ctrl_output out;
    ++case_count[tick_gimbal_step];
    prefill(&out, 0xA5, sizeof out);
    status = (uint32_t)gimbal_step(s, &p, &in, &sp, &out);
    count_status(out.status);
    CHECK(return_is_status, status == out.status, "return value != out->status");
    CHECK(inputs_unchanged, !memcmp(&p, &p0, sizeof p) && !memcmp(&in, &in0, sizeof in) &&
                                !memcmp(&sp, &sp0, sizeof sp),
          "gimbal_step changed its const inputs");
    if (broken) {
      CHECK(bad_params_status, out.status == GIMBAL_STATUS_BAD_PARAMS,
            "parameter broken: status != BAD_PARAMS exactly");
      CHECK(bad_params_zero_torque, zero_torque(&out), "BAD_PARAMS with a torque != 0");
      CHECK(bad_params_state_untouched, !memcmp(s, &before, sizeof before),
            "BAD_PARAMS but the state changed");
      if (fault) w->fault_pending = fault > 1 ? fault - 1 : 1;    /* no tick ran */
    } else {
      CHECK(reject_bits, (out.status & REJECT_ALL) == rej, "REJECT_* != the samples rejected");
      CHECK(coasting, ((out.status & GIMBAL_MEKF_COASTING) != 0u) == coast,
            "COASTING != no IMU0 gyro and (no IMU3 gyro or no encoders)");
      usp = unit_oracle(sp.r3d);
      bad_sp = !finite_n(sp.r3d, 4) || !finite_n(sp.omega3d, 3) || usp == 0 ||
               (usp < 0 && (out.status & GIMBAL_STATUS_BAD_SETPOINT));
      CHECK(bad_setpoint, ((out.status & GIMBAL_STATUS_BAD_SETPOINT) != 0u) == bad_sp,
            bad_sp ? "a non-finite or non-unit set-point without BAD_SETPOINT"
                   : "BAD_SETPOINT with a good set-point");
      if (bad_sp) {
        CHECK(bad_setpoint_zero_torque, zero_torque(&out) &&
                                            !(out.status & ~(MEKF_ALL | GIMBAL_STATUS_BAD_SETPOINT)),
              "BAD_SETPOINT with a torque != 0 or a torque flag");
      } else if (out.status & GIMBAL_MEKF_NOT_READY) {
        CHECK(no_torque_until_ready, zero_torque(&out) &&
                                         !(out.status & ~(MEKF_ALL | GIMBAL_STATUS_BAD_SETPOINT)),
              "NOT_READY with a torque != 0 or a torque flag");
      } else {
        /* the joint angles the controller used: the sample, or its prediction (the state keeps
         * them; a re-initialisation after the tick took the sample's) */
        check_torque(&p, &out, (out.status & FLAGGED_REINIT) ? (real)NAN : s->q_prev[1],
                     plausible, MEKF_ALL);
        /* a fault injected into tau_hold (non-finite or beyond the integrity check's bound),
         * which only gimbal_step keeps and rewrites before its slice is checked:
         * gimbal_mekf_step may find it (REINIT) where gimbal_step has not */
        if (!(R_ABS(before.tau_hold[0]) <= FZ_STATE_BOUND &&
              R_ABS(before.tau_hold[1]) <= FZ_STATE_BOUND &&
              R_ABS(before.tau_hold[2]) <= FZ_STATE_BOUND)) {
          note(step_launders_tau_hold);
        } else if (rnd_chance(0.1)) {
          /* the whole tick is the estimator, then the controller on its outputs */
          gimbal_state s2 = before;
          gimbal_mekf_output o2;
          gimbal_ctrl_input c2in;
          gimbal_ctrl_output c2;
          int same_state, same_torque;
          uint32_t expect;
          ++case_count[tick_compare];
          (void)gimbal_mekf_step(&s2, &p, &in, &o2);
          set_ctrl_input(&c2in, &o2, &sp);
          (void)gimbal_ctrl_step(&p, &c2in, &c2);
          /* the state but tau_hold, which only gimbal_step keeps: the last trusted
           * feedforward, held while DEGRADED (then the torque is it, saturated, no feedback) */
          same_state = same_bits(s, &s2, offsetof(gimbal_state, tau_hold)) &&
                       same_bits(&s->tau_hold[3], &s2.tau_hold[3],
                                 sizeof s2 - offsetof(gimbal_state, tau_hold[3]));
          expect = o2.status | c2.status;
          if (out.status & GIMBAL_MEKF_DEGRADED) {
            /* the weight of the held feedforward on the deg_run-th degraded tick in a row (a
             * re-initialisation after the tick, DIVERGED or RESUMED, reset the state's) */
            const int after_reinit = (out.status & FLAGGED_REINIT) != 0u;
            const double run = after_reinit ? fmin((double)before.deg_run + 1, FZ_RESUME_TICKS)
                                            : (double)s->deg_run;
            const double w = fmin(fmax((FZ_DEG_HOLD + FZ_DEG_FADE - run) / FZ_DEG_FADE, 0.0), 1.0);
            expect = o2.status | (c2.status & GIMBAL_STATUS_SINGULAR);
            same_torque = 1;
            for (j = 0; j < 3; ++j) {
              const real h = before.tau_hold[j], m = p.tau_max[j];
              const double wh = w * h, sat = wh > m ? m : wh < -m ? -m : wh;
              /* tau_max lowered since: the faded hold beyond it */
              if (R_ABS(out.tau_ff[j]) > m) expect |= GIMBAL_STATUS_SATURATED;
              same_torque &= out.tau_fb[j] == 0 && fabs(out.tau_ff[j] - wh) <= 4 * R_EPS * fabs(wh) &&
                             out.tau[j] == (out.tau_ff[j] > m ? m : out.tau_ff[j] < -m ? -m : out.tau_ff[j]) &&
                             fabs(out.tau[j] - sat) <= 4 * R_EPS * fabs(sat) &&
                             (after_reinit || s->tau_hold[j] == h);
            }
          } else {
            same_torque = !memcmp(&out, &c2, offsetof(gimbal_ctrl_output, status));
            for (j = 0; j < 3; ++j) same_torque &= R_ABS(s->tau_hold[j]) <= p.tau_max[j];
          }
          ++cmp_n;
          if ((!ordinary || fault) && (out.status != expect || !same_torque)) {
            /* a wild estimate (or one from a faulty state): gimbal_ctrl_step refuses a non-finite or non-unit one
             * (INPUT_NONFINITE, NONUNIT) that gimbal_step uses; or the fused kernel overflows
             * where the two calls do not (TAU_NONFINITE in one); the estimator's part agrees */
            note(step_differs_on_wild_estimate);
            CHECK(step_is_estimator_then_controller,
                  (out.status & MEKF_ALL) == o2.status && same_state,
                  "gimbal_step's estimator part != gimbal_mekf_step (bit for bit)");
          } else {
            CHECK(step_is_estimator_then_controller,
                  out.status == expect && same_state && same_torque,
                  "gimbal_step != gimbal_mekf_step then gimbal_ctrl_step on its outputs (bit for bit)"
                  " (DEGRADED: the held feedforward)");
          }
          DETAIL("gimbal_step status 0x%lx, parts 0x%lx + 0x%lx; same state %d, same torques %d",
                 (unsigned long)out.status, (unsigned long)o2.status, (unsigned long)c2.status,
                 same_state, same_torque);
        }
      }
      w->fault_pending = check_state_after(s, &p, &in, out.status, fault, ordinary, before.ready == 0) ? fault : 0;
    }
  }
  if (verbose)
    printf("%s: %s, valid 0x%lx, params broken %d, status 0x%lx; b0 %.3g %.3g %.3g, b3 %.3g %.3g "
           "%.3g, vel %.3g %.3g %.3g, dq %.3g %.3g %.3g, P00 %.3g, rot_c %.3g%s\n",
           where, use_mekf ? "gimbal_mekf_step" : "gimbal_step", (unsigned long)in.valid, broken,
           (unsigned long)status, (double)s->b0[0], (double)s->b0[1], (double)s->b0[2],
           (double)s->b3[0], (double)s->b3[1], (double)s->b3[2], (double)s->vel[0],
           (double)s->vel[1], (double)s->vel[2], (double)s->dq[0], (double)s->dq[1],
           (double)s->dq[2], (double)s->P[0], (double)s->rot_c, w->tainted ? ", tainted" : "");
  if (unit_failed) {
    ++failed_units;
    if (dumps++ < MAX_DUMPS) {
      printf("  reproducer: fuzz_gimbal %llu 0 %lu --episode-first %lu  (tick %lu of the episode, %s)\n",
             (unsigned long long)seed, t + 1, e, t, use_mekf ? "gimbal_mekf_step" : "gimbal_step");
      dump_params(&p);
      printf("    gimbal_sensors (valid 0x%lx):\n", (unsigned long)in.valid);
      dump_fields(FZ_FIELDS_SENSORS, FZ_N_FIELDS_SENSORS, &in);
      printf("    gimbal_setpoint:\n");
      dump_fields(FZ_FIELDS_SETPOINT, FZ_N_FIELDS_SETPOINT, &sp);
      printf("    -> status 0x%lx\n", (unsigned long)status);
      {
        /* what the estimator handed the controller: gimbal_mekf_step from the state before */
        gimbal_state s2 = before;
        gimbal_mekf_output o2;
        gimbal_ctrl_input c2in;
        gimbal_ctrl_output c2;
        memset(&o2, 0, sizeof o2);
        (void)gimbal_mekf_step(&s2, &p, &in, &o2);
        printf("    gimbal_mekf_step from the state before: status 0x%lx\n", (unsigned long)o2.status);
        dump_fields(FZ_FIELDS_MEKF_OUTPUT, FZ_N_FIELDS_MEKF_OUTPUT, &o2);
        set_ctrl_input(&c2in, &o2, &sp);
        (void)gimbal_ctrl_step(&p, &c2in, &c2);
        printf("    gimbal_ctrl_step on it: status 0x%lx\n", (unsigned long)c2.status);
        dump_reals("tau_ff (before zeroing)", c2.tau_ff, 3);
      }
    }
  }
}

/* One episode: gimbal_state_init (first with broken parameters, sometimes), then its ticks. */
static unsigned long episode(unsigned long e, unsigned long budget) {
  gimbal_params p;
  gimbal_state s;
  gimbal_sensors first;
  world w;
  unsigned long n, t;
  double u;
  int ordinary = 1, bnd;
  uint32_t r;
  rnd_seed(seed, 2, e);
  u = rnd_u();
  n = 100 + rnd_below(900);
  if (n > budget) n = budget;
  gimbal_params_default(&p);
  if (u < 0.45) {
    ++case_count[ep_default];
  } else if (u < 0.75) {
    ++case_count[ep_valid];
    vary_params(&p, 0);
  } else {
    ++case_count[ep_extreme_valid];
    vary_params(&p, 1);
    ordinary = 0;
  }
  /* mostly a short power-up, so that the episode has ticks after READY (the default's second
   * would be the whole episode) */
  if (rnd_chance(0.85)) p.warmup_time = (real)rnd_range(0.002, 0.05);
  world_init(&w);
  w.tainted = !ordinary;
  if (w.lock) ++case_count[ep_lock];
  world_sample(&w, &first);
  if (rnd_chance(0.2)) first.valid = (uint32_t)rnd_u64();
  sprintf(where, "episode %lu init", e);
  unit_failed = 0;
  prefill(&s, 0xA5, sizeof s);
  if (rnd_chance(0.4)) {
    gimbal_params bad = p;
    gimbal_state s0;
    params_verdict v;
    ++case_count[init_bad_params];
    if (fill) s0 = s;
    (void)break_params(&bad, (int)rnd_below(3) - 1, &bnd);
    v = params_oracle(&bad);
    r = gimbal_state_init(&s, &bad, &first);
    count_params_flags(r);
    CHECK(init_returns_estimator_flags, r == v.group[1],
          "gimbal_state_init's return != the estimator part's flags");
    if (r != 0u && fill)
      CHECK(init_bad_state_untouched, !memcmp(&s, &s0, sizeof s), "refused, yet the state changed");
    else if (r == 0u)
      prefill(&s, 0xA5, sizeof s);
  }
  r = gimbal_state_init(&s, &p, &first);
  CHECK(init_returns_estimator_flags, r == 0u, "gimbal_state_init refused valid parameters");
  if (ordinary) {
    CHECK(init_state_finite, state_all_finite(&s, N_STATE), "gimbal_state_init left a non-finite state");
    fail_detail("first non-finite state field", first_nonfinite(FZ_FIELDS_STATE, FZ_N_FIELDS_STATE, &s));
  } else if (!state_all_finite(&s, N_STATE)) {
    note(init_state_nonfinite);
  }
  if (unit_failed) ++failed_units;
  for (t = 0; t < n; ++t) tick(&w, &s, &p, e, t);
  return n;
}


/* ---- camera identification ----------------------------------------------------------------- */

#define IDENT_ABORTS \
  (GIMBAL_IDENT_MOVED | GIMBAL_IDENT_SENSOR | GIMBAL_IDENT_TRACKING | GIMBAL_IDENT_CORRUPT)
#define IDENT_ALL ((GIMBAL_IDENT_CORRUPT << 1) - 1u)

static unsigned long ident_ticks;

/* A state the fit will accept or refuse at will: DONE, many rows, a diagonal square-root
 * information R = r 1, z = R beta with beta the base parameters of p's camera (scaled by
 * `scale`: -1 gives a negative inertia), a small residual. */
static void ident_craft(gimbal_ident_state *s, const gimbal_params *p, double scale) {
  static const unsigned index[] = GIMBAL_IDENT_BASE_INDEX;
  const unsigned nb = GIMBAL_IDENT_N_BASE;
  const double m = (double)p->camera_mass;
  double c[3], pi[10], J[6];
  unsigned i;
  for (i = 0; i < 3; ++i) c[i] = (double)p->camera_com[i];
  for (i = 0; i < 6; ++i) J[i] = (double)p->camera_inertia[i];
  /* I_O = J + m (|c|^2 1 - c c^T), Pinocchio's order xx xy yy xz yz zz */
  {
    const double cc = c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
    pi[0] = m;
    pi[1] = m * c[0], pi[2] = m * c[1], pi[3] = m * c[2];
    pi[4] = J[0] + m * (cc - c[0] * c[0]);
    pi[5] = J[3] - m * c[0] * c[1];
    pi[6] = J[1] + m * (cc - c[1] * c[1]);
    pi[7] = J[4] - m * c[0] * c[2];
    pi[8] = J[5] - m * c[1] * c[2];
    pi[9] = J[2] + m * (cc - c[2] * c[2]);
  }
  memset(s->R, 0, sizeof s->R);
  memset(s->z, 0, sizeof s->z);
  for (i = 0; i < nb; ++i) {
    const unsigned d = i * nb - i * (i - 1u) / 2u;   /* R[i][i] in the packed triangle */
    s->R[d] = (real)1e6;
    s->z[i] = (real)(1e6 * scale * pi[index[i]]);
  }
  s->rss = (real)1e-6;
  s->rows = (real)30000;
  s->diag = (real)GIMBAL_IDENT_DONE;
}

static void ident_finish_check(const gimbal_ident_state *s, const gimbal_params *p) {
  gimbal_params q = *p;
  gimbal_ident_result res;
  uint32_t r;
  prefill(&res, 0x5A, sizeof res);
  r = gimbal_ident_finish(s, &q, &res);
  count_kind(r, 2);
  CHECK(ident_finish_rules, r == res.status, "gimbal_ident_finish's return != res->status");
  if (r & GIMBAL_IDENT_WRITTEN) {
    CHECK(ident_finish_rules, (r & GIMBAL_IDENT_DONE) && !(r & IDENT_ABORTS) &&
          !(r & (GIMBAL_IDENT_UNCERTAIN | GIMBAL_IDENT_NOT_PHYSICAL)),
          "WRITTEN without DONE, after an abort, or with a refusal");
    CHECK(ident_finish_rules, gimbal_params_check(&q) == 0u,
          "WRITTEN a camera gimbal_params_check refuses");
    CHECK(ident_finish_rules, q.camera_mass == res.camera[0] && q.camera_com[0] == res.camera[1] &&
          q.camera_inertia[5] == res.camera[9], "WRITTEN, yet p's camera is not res->camera");
  } else {
    CHECK(ident_finish_rules, !memcmp(&q, p, sizeof q), "not WRITTEN, yet gimbal_params changed");
  }
}

/* One identification episode: start (sometimes first with broken parameters or without an
 * encoder sample), ticks on the hand-held world (the handle moves: MOVED is the usual end)
 * with bad samples, state faults and broken parameters, then the fit, sometimes of a crafted
 * state. */
static unsigned long ident_episode(unsigned long e, unsigned long budget) {
  gimbal_params p;
  gimbal_ident_state s;
  gimbal_sensors in;
  gimbal_ctrl_output out;
  world w;
  unsigned long n, t;
  uint32_t r, seen = 0;
  int bnd, j;
  rnd_seed(seed, 3, e);
  ++case_count[ident_run];
  n = 50 + rnd_below(450);
  if (n > budget) n = budget;
  gimbal_params_default(&p);
  world_init(&w);
  world_sample(&w, &in);
  sprintf(where, "ident episode %lu start", e);
  unit_failed = 0;
  prefill(&s, 0xA5, sizeof s);
  if (rnd_chance(0.3)) {                                                  /* saturating */
    const unsigned j = rnd_below(3);
    p.tau_max[j] = (real)rnd_range(0.001, 0.05);
  }
  if (rnd_chance(0.25)) {
    gimbal_params bad = p;
    gimbal_ident_state s0 = s;
    params_verdict v;
    (void)break_params(&bad, (int)rnd_below(2), &bnd);
    v = params_oracle(&bad);
    r = gimbal_ident_start(&s, &bad, &in);
    count_kind(r, 2);
    if (!v.spd_undecided && !v.rotation_undecided && (v.group[0] | v.group[1]) != 0u) {
      CHECK(ident_bad_params, r == GIMBAL_IDENT_BAD_PARAMS, "start: bad parameters not refused");
      if (fill) CHECK(ident_bad_params, !memcmp(&s, &s0, sizeof s), "start refused, state changed");
    }
    prefill(&s, 0xA5, sizeof s);
  }
  if (rnd_chance(0.15)) {
    gimbal_ident_state s0 = s;
    in.valid &= ~GIMBAL_VALID_Q;
    r = gimbal_ident_start(&s, &p, &in);
    count_kind(r, 2);
    CHECK(ident_start_rules, r == GIMBAL_IDENT_SENSOR, "start without encoders not refused");
    if (fill) CHECK(ident_start_rules, !memcmp(&s, &s0, sizeof s), "start refused, state changed");
    in.valid |= GIMBAL_VALID_Q;
  }
  r = gimbal_ident_start(&s, &p, &in);
  CHECK(ident_start_rules, r == 0u, "start refused a plausible sample");
  if (r != 0u) return n;
  if (rnd_chance(0.2)) {
    /* close to the end: the settle's sums as if averaged, the record's last ticks */
    ++case_count[ident_near_end];
    for (j = 0; j < 3; ++j) s.acc_sum[j] = (real)(1000.0 * (double)in.acc0[j]);
    s.k = (real)(rnd_chance(0.5) ? FZ_IDENT_TICKS - rnd_below(300)
                                 : FZ_IDENT_TICKS / 8 + rnd_below(FZ_IDENT_TICKS / 2));
  }
  for (t = 0; t < n; ++t) {
    const gimbal_params *pp = &p;
    gimbal_params bad;
    gimbal_ident_state s0;
    int bad_params = 0;
    sprintf(where, "ident episode %lu tick %lu", e, t);
    world_sample(&w, &in);
    if (rnd_chance(0.05)) {
      ++case_count[ident_bad_sample];
      if (rnd_chance(0.5)) in.valid = (uint32_t)rnd_u64();
      else {
        const unsigned n = rnd_below(FZ_N_SENSORS), j = rnd_below(3);
        at(&in, FZ_SENSORS[n].offset)[j] = adv_nonfinite();
      }
    }
    if (rnd_chance(0.01)) {
      ++case_count[ident_state_fault];
      /* a quarter on the tick count or the flags, which the sanity test guards (CORRUPT) */
      const unsigned k_at = (unsigned)(offsetof(gimbal_ident_state, k) / sizeof(real));
      const unsigned d_at = (unsigned)(offsetof(gimbal_ident_state, diag) / sizeof(real));
      const unsigned idx = rnd_chance(0.25) ? (rnd_chance(0.5) ? k_at : d_at)
                                            : rnd_below(FZ_N_REALS_IDENT_STATE);
      ((real *)(void *)&s)[idx] = rnd_chance(0.5) ? adv_nonfinite() : adv_finite();
      /* a finite value in the flags may be a valid one (0: no abort so far): the memory of the
       * aborts is gone, and nothing can tell; one in the tick count may make valid again a state
       * that an earlier fault there made CORRUPT (reported, never recorded in the flags) */
      if (idx == d_at && finite_n(&s.diag, 1)) seen = 0;
      if (idx == k_at && finite_n(&s.k, 1)) seen &= ~(uint32_t)GIMBAL_IDENT_CORRUPT;
    }
    if (rnd_chance(0.02)) {
      params_verdict v;
      bad = p;
      (void)break_params(&bad, (int)rnd_below(2), &bnd);
      v = params_oracle(&bad);
      if (!v.spd_undecided && !v.rotation_undecided) {
        pp = &bad;
        bad_params = (v.group[0] | v.group[1]) != 0u;
      }
    }
    s0 = s;
    prefill(&out, 0x5A, sizeof out);
    r = gimbal_ident_step(&s, pp, &in, &out);
    ++ident_ticks;
    count_kind(r, 2);
    CHECK(ident_return_is_status, r == out.status, "return != out->status");
    CHECK(ident_only_documented_flags, (r & ~IDENT_ALL) == 0u, "an undocumented flag");
    CHECK(ident_torque_finite, finite_n(out.tau, 3) && finite_n(out.tau_ff, 3) &&
          finite_n(out.tau_fb, 3), "a non-finite torque");
    for (j = 0; j < 3; ++j) {
      CHECK(ident_torque_within_tau_max, fabs((double)out.tau[j]) <= (double)pp->tau_max[j] ||
            bad_params, "|tau| > tau_max");
      CHECK(ident_torque_is_ff, out.tau_ff[j] == out.tau[j] && out.tau_fb[j] == 0,
            "tau_ff != tau or tau_fb != 0");
    }
    if (bad_params) {
      CHECK(ident_bad_params, r == GIMBAL_IDENT_BAD_PARAMS && out.tau[0] == 0 &&
            out.tau[1] == 0 && out.tau[2] == 0, "bad parameters: not BAD_PARAMS with tau = 0");
      CHECK(ident_bad_params, !memcmp(&s, &s0, sizeof s), "bad parameters: the state changed");
      continue;
    }
    if ((r | seen) & IDENT_ABORTS) {
      CHECK(ident_abort_zero_torque, out.tau[0] == 0 && out.tau[1] == 0 && out.tau[2] == 0,
            "aborted, yet a torque");
      CHECK(ident_abort_zero_torque, (r & IDENT_ABORTS) != 0u, "an abort forgotten");
    }
    seen |= r & IDENT_ABORTS;
  }
  sprintf(where, "ident episode %lu finish", e);
  ident_finish_check(&s, &p);
  ++case_count[ident_finish_crafted];
  ident_craft(&s, &p, 1.0);
  ident_finish_check(&s, &p);
  if (rnd_chance(0.5)) {
    ++case_count[ident_finish_unphysical];
    ident_craft(&s, &p, -1.0);
    ident_finish_check(&s, &p);
  }
  if (unit_failed) ++failed_units;
  return n;
}

static void print_counts(const char *key, const char *const *names, const unsigned long *c, size_t n,
                         int nonzero_only) {
  size_t i;
  int first = 1;
  printf("\"%s\": {", key);
  for (i = 0; i < n; ++i) {
    if (nonzero_only && !c[i]) continue;
    printf("%s\"%s\": %lu", first ? "" : ", ", names[i], c[i]);
    first = 0;
  }
  printf("}");
}

int main(int argc, char **argv) {
  unsigned long calls, ticks, k, done = 0, e, ctrl_first = 0, ep_first = 0, total = 0;
  const char *flag_names[FZ_N_FLAGS];
  int i;
  if (argc < 4) {
    fprintf(stderr, "usage: %s SEED CALLS TICKS [--ctrl-first K] [--episode-first E] [--verbose] "
                    "[--no-fill]\n",
            argv[0]);
    return 2;
  }
  seed = strtoull(argv[1], NULL, 0);
  calls = strtoul(argv[2], NULL, 0);
  ticks = strtoul(argv[3], NULL, 0);
  for (i = 4; i < argc; ++i) {
    if (!strcmp(argv[i], "--ctrl-first") && i + 1 < argc) ctrl_first = strtoul(argv[++i], NULL, 0);
    else if (!strcmp(argv[i], "--episode-first") && i + 1 < argc) ep_first = strtoul(argv[++i], NULL, 0);
    else if (!strcmp(argv[i], "--verbose")) verbose = 1;
    else if (!strcmp(argv[i], "--no-fill")) fill = 0;
    else {
      fprintf(stderr, "unknown argument %s\n", argv[i]);
      return 2;
    }
  }
  for (i = 0; i < FZ_N_SENSORS; ++i) {
    if (!strcmp(FZ_SENSORS[i].name, "omega0")) idx_omega0 = i;
    if (!strcmp(FZ_SENSORS[i].name, "omega3")) idx_omega3 = i;
    if (!strcmp(FZ_SENSORS[i].name, "q")) idx_q = i;
  }
  if (idx_omega0 < 0 || idx_omega3 < 0 || idx_q < 0) {
    fprintf(stderr, "fuzz_abi.h: sensors omega0, omega3, q expected\n");
    return 2;
  }
  for (k = 0; k < calls; ++k) ctrl_call(ctrl_first + k);
  for (e = ep_first; done < ticks; ++e) done += episode(e, ticks - done);
  {
    /* the identification: a quarter of the estimator's ticks */
    unsigned long id_done = 0, ie;
    for (ie = 0; id_done < ticks / 4; ++ie) id_done += ident_episode(ie, ticks / 4 - id_done);
  }
  for (i = 0; i < N_CHECKS; ++i) total += check_count[i];
  for (i = 0; i < (int)FZ_N_FLAGS; ++i) flag_names[i] = FZ_FLAGS[i].name;
  printf("{\"harness\": \"fuzz_gimbal\", \"real\": \"%s\", \"seed\": %llu, \"ctrl_calls\": %lu, "
         "\"ticks\": %lu, \"episodes\": %lu, \"failures\": %lu, \"failed_units\": %lu, "
         "\"checks_total\": %lu, \"ident_ticks\": %lu, ",
         R_NAME, (unsigned long long)seed, calls, done, e - ep_first, failures, failed_units, total,
         ident_ticks);
  print_counts("checks", check_name, check_count, N_CHECKS, 0);
  printf(", ");
  print_counts("check_failures", check_name, check_fail, N_CHECKS, 1);
  printf(", ");
  print_counts("flags", flag_names, flag_count, FZ_N_FLAGS, 0);
  printf(", ");
  print_counts("cases", case_name, case_count, N_CASES, 0);
  printf(", ");
  print_counts("notes", note_name, note_count, N_NOTES, 0);
  printf(", \"reinit_latency_max\": %d", reinit_latency_max);
  printf(", \"notes_first\": {");
  for (i = 0; i < N_NOTES; ++i) printf("%s\"%s\": \"%s\"", i ? ", " : "", note_name[i], note_first[i]);
  printf("}}\n");
  return failures ? 1 : 0;
}

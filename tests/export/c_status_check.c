/* c_status_check.c -- drives the typed API of a casmm export through good and bad calls and prints one line
 * per case; tests/export/test_c_status.py builds it against the export (same -Werror flags) and reads the
 * lines. Inputs are the export's own defaults (casmm_default_x0, _gains, _params, ...), so the program
 * works for any export.
 *
 * Each line: CASE status=S name=NAME all_nan=0|1 all_finite=0|1 same_as_raw=0|1|-1
 *   all_nan / all_finite  of the outputs the typed function wrote
 *   same_as_raw           outputs bit for bit equal (memcmp) to the raw CasADi function on the same inputs
 *                         (-1: not compared)
 *   raw_finite=0|1        (controller and plant cases) whether the raw function's outputs were finite */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "casmm_export.h"

#define NC (CASMM_NTAU + CASMM_NXC + 1) /* controller outputs, packed: tau, e0_next, lambda_c */
#define NPL (CASMM_NXP + 1)                          /* plant outputs: x_next, lambda_h */
#define NL (CASMM_NX + CASMM_NY)                     /* closed-loop step outputs: x_next, y */
#define NSTEPS 200

static int all_nan(const double* v, int n) {
  int i;
  for (i = 0; i < n; ++i)
    if (!isnan(v[i])) return 0;
  return 1;
}

static int all_finite(const double* v, int n) {
  int i;
  for (i = 0; i < n; ++i)
    if (!isfinite(v[i])) return 0;
  return 1;
}

static void line(const char* name, int status, const double* out, int n, const double* raw) {
  printf("%s status=%d name=%s all_nan=%d all_finite=%d same_as_raw=%d", name, status, casmm_status_name(status),
         all_nan(out, n), all_finite(out, n), raw ? !memcmp(out, raw, sizeof(double) * (size_t)n) : -1);
  if (raw) printf(" raw_finite=%d", all_finite(raw, n));
  printf("\n");
}

typedef struct {
  double q[CASMM_NQ], nu[CASMM_NNU], lambda_h, t, dt, e0[CASMM_MAX1(CASMM_NXC)], g[CASMM_NG], p[CASMM_NP];
} ctrl_in;

/* typed and raw controller on the same inputs; outputs packed tau | e0_next | lambda_c */
static void ctrl_case(const char* name, const ctrl_in* in, int null_q) {
  casmm_ctrl_work work, raw_work;
  double out[NC], raw[NC];
  int status;
  memset(out, 0, sizeof out);
  memset(raw, 0, sizeof raw);
  status = casmm_controller(&work, null_q ? 0 : in->q, in->nu, in->lambda_h, in->t, in->dt, in->e0, in->g, in->p,
                            out, out + CASMM_NTAU, out + NC - 1);
  raw_work.arg[0] = in->q;
  raw_work.arg[1] = in->nu;
  raw_work.arg[2] = &in->lambda_h;
  raw_work.arg[3] = &in->t;
  raw_work.arg[4] = &in->dt;
  raw_work.arg[5] = in->e0;
  raw_work.arg[6] = in->g;
  raw_work.arg[7] = in->p;
  raw_work.res[0] = raw;
  raw_work.res[1] = raw + CASMM_NTAU;
  raw_work.res[2] = raw + NC - 1;
  casmm_ctrl_step(raw_work.arg, raw_work.res, raw_work.iw, raw_work.w, 0);
  line(name, status, out, NC, raw);
}

static ctrl_in base_ctrl(void) {
  casmm_measure_work mw;
  ctrl_in in;
  int i;
  casmm_measure(&mw, casmm_default_x0, casmm_default_params, in.q, in.nu, 0);
  in.lambda_h = 0.0;
  in.t = 0.5;
  in.dt = CASMM_DT;
  for (i = 0; i < CASMM_MAX1(CASMM_NXC); ++i) in.e0[i] = i < CASMM_NXC ? 1e-3 * (i + 1) : 0.0;
  memcpy(in.g, casmm_default_gains, sizeof in.g);
  memcpy(in.p, casmm_default_params, sizeof in.p);
  return in;
}

static void controller_cases(void) {
  ctrl_in in;
  casmm_ctrl_work work;
  double tau[CASMM_NTAU];
  int i, status;
  in = base_ctrl();
  ctrl_case("ctrl.finite", &in, 0);
  in.t = 5.0;
  in.lambda_h = 10.0;
  ctrl_case("ctrl.finite_contact", &in, 0);
  in = base_ctrl(); in.q[1] = NAN; ctrl_case("ctrl.q_nan", &in, 0);
  in = base_ctrl(); in.nu[0] = INFINITY; ctrl_case("ctrl.nu_inf", &in, 0);
  in = base_ctrl(); in.lambda_h = NAN; ctrl_case("ctrl.lambda_nan", &in, 0);
  in = base_ctrl(); in.e0[0] = -INFINITY; ctrl_case(CASMM_NXC > 0 ? "ctrl.e0_inf" : "ctrl.e0_unused", &in, 0);
  in = base_ctrl(); in.g[CASMM_NG - 1] = INFINITY; ctrl_case("ctrl.g_inf", &in, 0);
  in = base_ctrl(); in.p[3] = NAN; ctrl_case("ctrl.p_nan", &in, 0);
  in = base_ctrl(); in.t = NAN; ctrl_case("ctrl.t_nan", &in, 0);
  in = base_ctrl(); in.t = INFINITY; ctrl_case("ctrl.t_inf", &in, 0);
  in = base_ctrl(); in.dt = 0.0; ctrl_case("ctrl.dt_zero", &in, 0);
  in = base_ctrl(); in.dt = -1e-3; ctrl_case("ctrl.dt_negative", &in, 0);
  in = base_ctrl(); in.dt = NAN; ctrl_case("ctrl.dt_nan", &in, 0);
  in = base_ctrl(); in.dt = INFINITY; ctrl_case("ctrl.dt_inf", &in, 0);
  in = base_ctrl(); in.t = NAN; in.dt = -1.0; ctrl_case("ctrl.t_checked_before_dt", &in, 0);
  in = base_ctrl(); ctrl_case("ctrl.null_q", &in, 1);
  /* finite inputs whose torque overflows: every gain at 1e308 */
  in = base_ctrl();
  for (i = 0; i < CASMM_NG; ++i) in.g[i] = 1e308;
  ctrl_case("ctrl.output_overflow", &in, 0);
  /* outputs skipped (NULL): the outputs are checked all the same */
  status = casmm_controller(&work, in.q, in.nu, in.lambda_h, in.t, in.dt, in.e0, in.g, in.p, 0, 0, 0);
  printf("ctrl.output_overflow_null_outputs status=%d name=%s\n", status, casmm_status_name(status));
  in = base_ctrl();
  status = casmm_controller(&work, in.q, in.nu, in.lambda_h, in.t, in.dt, in.e0, in.g, in.p, tau, 0, 0);
  printf("ctrl.finite_tau_only status=%d name=%s all_finite=%d\n", status, casmm_status_name(status),
         all_finite(tau, CASMM_NTAU));
}

typedef struct {
  double x[CASMM_NXP], tau[CASMM_NTAU], t, dt, p[CASMM_NP], scales[CASMM_NSCALES], wall[CASMM_NWALL];
} plant_in;

static void plant_case(const char* name, const plant_in* in, int null_wall) {
  casmm_plant_work work, raw_work;
  double out[NPL], raw[NPL];
  int status;
  memset(out, 0, sizeof out);
  memset(raw, 0, sizeof raw);
  status = casmm_plant(&work, in->x, in->tau, in->t, in->dt, in->p, in->scales, null_wall ? 0 : in->wall, out,
                       out + CASMM_NXP);
  raw_work.arg[0] = in->x;
  raw_work.arg[1] = in->tau;
  raw_work.arg[2] = &in->t;
  raw_work.arg[3] = &in->dt;
  raw_work.arg[4] = in->p;
  raw_work.arg[5] = in->scales;
  raw_work.arg[6] = null_wall ? 0 : in->wall;
  raw_work.res[0] = raw;
  raw_work.res[1] = raw + CASMM_NXP;
  raw_work.res[2] = 0;
  raw_work.res[3] = 0;
  casmm_plant_step(raw_work.arg, raw_work.res, raw_work.iw, raw_work.w, 0);
  line(name, status, out, NPL, raw);
}

static plant_in base_plant(void) {
  plant_in in;
  int i;
  memcpy(in.x, casmm_default_x0, sizeof in.x);
  for (i = 0; i < CASMM_NTAU; ++i) in.tau[i] = 0.5 * (i + 1);
  in.t = 0.5;
  in.dt = CASMM_DT;
  memcpy(in.p, casmm_default_params, sizeof in.p);
  memcpy(in.scales, casmm_default_scales, sizeof in.scales);
  memcpy(in.wall, casmm_default_wall, sizeof in.wall);
  return in;
}

static void plant_cases(void) {
  plant_in in;
  casmm_measure_work mw;
  double m[CASMM_NQ + CASMM_NNU + CASMM_NXT], x_bad[CASMM_NXP];
  int status;
  in = base_plant();
  plant_case("plant.finite", &in, 0);
  plant_case("plant.wall_null", &in, 1);
  in = base_plant(); in.x[2] = NAN; plant_case("plant.x_nan", &in, 0);
  in = base_plant(); in.tau[0] = -INFINITY; plant_case("plant.tau_inf", &in, 0);
  in = base_plant(); in.wall[1] = NAN; plant_case("plant.wall_nan", &in, 0);
  in = base_plant(); in.scales[0] = NAN; plant_case("plant.scales_nan", &in, 0);
  in = base_plant(); in.t = NAN; plant_case("plant.t_nan", &in, 0);
  in = base_plant(); in.dt = 0.0; plant_case("plant.dt_zero", &in, 0);
  in = base_plant(); in.dt = -1e-3; plant_case("plant.dt_negative", &in, 0);
  status = casmm_measure(&mw, casmm_default_x0, casmm_default_params, m, m + CASMM_NQ, m + CASMM_NQ + CASMM_NNU);
  line("measure.finite", status, m, CASMM_NQ + CASMM_NNU + CASMM_NXT, 0);
  memcpy(x_bad, casmm_default_x0, sizeof x_bad);
  x_bad[0] = NAN;
  status = casmm_measure(&mw, x_bad, casmm_default_params, m, m + CASMM_NQ, m + CASMM_NQ + CASMM_NNU);
  line("measure.x_nan", status, m, CASMM_NQ + CASMM_NNU + CASMM_NXT, 0);
}

/* the raw generated loop step, n samples from x0 (the reference the typed loop must equal) */
static int raw_loop(const double* x0, double t0, double dt, long n, const double* g, double* x_final) {
  casmm_loop_work w;
  double x[CASMM_NX], xn[CASMM_NX], y[CASMM_NY];
  long k;
  int i;
  memcpy(x, x0, sizeof x);
  for (k = 0; k < n; ++k) {
    double t = t0 + (double)k * dt;
    w.arg[0] = x;
    w.arg[1] = &t;
    w.arg[2] = &dt;
    w.arg[3] = g;
    w.arg[4] = casmm_default_params;
    w.arg[5] = casmm_default_params;
    w.arg[6] = casmm_default_scales;
    w.arg[7] = casmm_default_wall;
    w.res[0] = xn;
    w.res[1] = y;
    if (casmm_loop_step(w.arg, w.res, w.iw, w.w, 0)) return 1;
    for (i = 0; i < CASMM_NX; ++i) x[i] = xn[i];
  }
  memcpy(x_final, x, sizeof x);
  return 0;
}

static double x_traj[NSTEPS * CASMM_NX], y_traj[NSTEPS * CASMM_NY];

static void loop_cases(void) {
  casmm_loop_work work;
  double out[NL], x_final[CASMM_NX], raw_final[CASMM_NX], x_bad[CASMM_NX], g_big[CASMM_NG];
  const double *g = casmm_default_gains, *p = casmm_default_params, *sc = casmm_default_scales;
  const double* wall = casmm_default_wall;
  long k, first_bad = -1, untouched = 0;
  int i, status;

  status = casmm_closed_loop_step(&work, casmm_default_x0, 0.0, CASMM_DT, g, p, p, sc, wall, out, out + CASMM_NX);
  raw_loop(casmm_default_x0, 0.0, CASMM_DT, 1, g, raw_final);
  line("loop_step.finite", status, out, CASMM_NX, raw_final);
  memcpy(x_bad, casmm_default_x0, sizeof x_bad);
  x_bad[CASMM_NX - 1] = NAN;
  status = casmm_closed_loop_step(&work, x_bad, 0.0, CASMM_DT, g, p, p, sc, wall, out, out + CASMM_NX);
  line("loop_step.x_nan", status, out, NL, 0);
  status = casmm_closed_loop_step(&work, casmm_default_x0, 0.0, -CASMM_DT, g, p, p, sc, wall, out, out + CASMM_NX);
  line("loop_step.dt_negative", status, out, NL, 0);
  status = casmm_closed_loop_step(&work, casmm_default_x0, NAN, CASMM_DT, g, p, p, sc, wall, out, out + CASMM_NX);
  line("loop_step.t_nan", status, out, NL, 0);

  status = casmm_closed_loop(&work, casmm_default_x0, 0.0, CASMM_DT, NSTEPS, g, p, p, sc, wall, x_final, x_traj,
                             y_traj);
  raw_loop(casmm_default_x0, 0.0, CASMM_DT, NSTEPS, g, raw_final);
  line("loop.finite", status, x_final, CASMM_NX, raw_final);
  status = casmm_closed_loop(&work, casmm_default_x0, 0.0, CASMM_DT, NSTEPS, g, p, p, sc, wall, x_final, 0, 0);
  line("loop.finite_no_traj", status, x_final, CASMM_NX, raw_final);
  status = casmm_closed_loop(&work, casmm_default_x0, 0.0, CASMM_DT, -1, g, p, p, sc, wall, x_final, 0, 0);
  line("loop.n_negative", status, x_final, CASMM_NX, 0);
  status = casmm_closed_loop(&work, casmm_default_x0, NAN, CASMM_DT, NSTEPS, g, p, p, sc, wall, x_final, x_traj,
                             y_traj);
  line("loop.t0_nan", status, x_traj, NSTEPS * CASMM_NX, 0);
  status = casmm_closed_loop(&work, casmm_default_x0, 1e308, 1e306, NSTEPS, g, p, p, sc, wall, x_final, 0, 0);
  line("loop.t_last_overflows", status, x_final, CASMM_NX, 0);
  status = casmm_closed_loop(&work, casmm_default_x0, 0.0, 0.0, NSTEPS, g, p, p, sc, wall, x_final, 0, 0);
  line("loop.dt_zero", status, x_final, CASMM_NX, 0);
  status = casmm_closed_loop(&work, x_bad, 0.0, CASMM_DT, NSTEPS, g, p, p, sc, wall, x_final, 0, 0);
  line("loop.x0_nan", status, x_final, CASMM_NX, 0);

  /* a loop that blows up from finite inputs: gains at 1e308 */
  for (i = 0; i < CASMM_NG; ++i) g_big[i] = 1e308;
  for (k = 0; k < NSTEPS * CASMM_NX; ++k) x_traj[k] = 12345.0; /* sentinel: rows not written keep it */
  status = casmm_closed_loop(&work, casmm_default_x0, 0.0, CASMM_DT, NSTEPS, g_big, p, p, sc, wall, x_final, x_traj,
                             y_traj);
  for (k = 0; k < NSTEPS && first_bad < 0; ++k)
    if (!all_finite(x_traj + k * CASMM_NX, CASMM_NX) || !all_finite(y_traj + k * CASMM_NY, CASMM_NY)) first_bad = k;
  for (k = first_bad + 1; first_bad >= 0 && k < NSTEPS; ++k) untouched += x_traj[k * CASMM_NX] == 12345.0;
  line("loop.blows_up", status, x_final, CASMM_NX, 0);
  printf("loop.blows_up_rows first_bad=%ld untouched_after=%ld of=%ld final_is_row=%d\n", first_bad, untouched,
         first_bad >= 0 ? NSTEPS - first_bad - 1 : -1L,
         first_bad >= 0 && !memcmp(x_final, x_traj + first_bad * CASMM_NX, sizeof x_final));
}

int main(void) {
  int s;
  for (s = 1; s >= -7; --s) printf("status %d %s\n", s, casmm_status_name(s));
  controller_cases();
  plant_cases();
  loop_cases();
  return 0;
}

/*
 * torqueshape's MPC controller (ts_mpc.h for the interface), one translation unit: this
 * driver, the generated QP data and estimator functions (ts_mpc_qp.c, CasADi), the gear
 * tables (ts_mpc_tables.h, ts_est_tables.h), the estimator (ts_estimator.c), the torque
 * monitor (torque_monitor.c) and DAQP (vendored sources, MIT, names under ts_ by
 * daqp_names.h). ts_mpc_control: the estimator update, the guards (ts_guards), then the step
 * below. DAQP's allocations are served from the arena inside ts_mpc_state during
 * ts_mpc_init only; malloc is never called.
 *
 * One period, in the order of torqueshape.controllers.mpc.LinearMpc.step:
 *   z0 = (x_hat, past commands newest first)
 *   d_side += min(1, T/tau) (z0 - (A z + B u + f + d_side))   in one contact, physical states
 *   r_k = clip(r + (r - r_prev) k, Tmin, Tmax), k = 1..N      (preview "ramp")
 *   r_k <- clip(r_k - offset) inside the engine's range       (the torque signal's offset)
 *   r_k <- sign(r_k) min(|r_k|, R n_k T)                      (the rise after a closure)
 *   the twist rate soft-thresholded by the dead band while settled
 *   plan = shift(previous solution); the departure seed; the schedule; H, g, A, bounds
 *   DAQP from the previous active set on the rows with a finite bound, at most
 *   TS_MPC_MAX_ITERATIONS
 *   u = x[0], then the torque monitor.
 * A failed solve (or a non-finite input, or an unknown gear) gives the fallback: the request
 * at TS_MPC_FAULT_RATE from the last command, the plan following it.
 */
#ifdef TS_MPC_PROFILE /* the QP data's and the solve's wall time per step (POSIX clock) */
#define _POSIX_C_SOURCE 199309L
#include <time.h>
static long long ts_now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}
#define TS_TIC(var) long long var = ts_now_ns()
#define TS_TOC(var, field) (s->field = ts_now_ns() - (var))
#else
#define TS_TIC(var) (void)0
#define TS_TOC(var, field) (void)0
#endif
#include <math.h>
#include <stdlib.h>
#include <stdio.h>
#include <string.h>

#include "ts_mpc.h"

/* ---- DAQP, its allocations from the arena ------------------------------------------- */
static ts_mpc_state *ts_arena_owner = NULL; /* set during ts_mpc_init only */

static void *ts_arena_calloc(size_t count, size_t size) {
    size_t bytes = count * size, start;
    ts_mpc_state *s = ts_arena_owner;
    if (s == NULL) return NULL;
    start = (s->arena_used + 15u) & ~(size_t)15u;
    if (start + bytes > sizeof(s->arena)) return NULL;
    s->arena_used = start + bytes;
    memset(s->arena + start, 0, bytes);
    return s->arena + start;
}

static void ts_arena_free(void *p) { (void)p; }

#include "daqp_names.h"
#define malloc(n) ts_arena_calloc(1, (n))
#define calloc(n, size) ts_arena_calloc((n), (size))
#define free(p) ts_arena_free(p)
#include "daqp/src/api.c"
#include "daqp/src/auxiliary.c"
#include "daqp/src/avi.c"
#include "daqp/src/bnb.c"
#include "daqp/src/daqp.c"
#include "daqp/src/daqp_prox.c"
#include "daqp/src/eq_elim.c"
#include "daqp/src/factorization.c"
#include "daqp/src/hierarchical.c"
#include "daqp/src/presolve.c"
#include "daqp/src/utils.c"
#undef malloc
#undef calloc
#undef free

/* ---- the generated QP data and the tables ------------------------------------------- */
#define casadi_real ts_real
#define casadi_int long long
#include "ts_mpc_qp.c"
#include "ts_mpc_tables.h"
#include "torque_monitor.c"
#include "ts_estimator.c"

#define TS_MPC_POSITIVE 0
#define TS_MPC_NEGATIVE 1

static ts_real ts_clip(ts_real x, ts_real lo, ts_real hi) {
    return x < lo ? lo : (x > hi ? hi : x);
}

static ts_real ts_rate_limit(ts_real previous, ts_real target, ts_real rate) {
    ts_real step = rate * (ts_real)TS_MPC_SAMPLE_TIME;
    return previous + ts_clip(target - previous, -step, step);
}

static int ts_table_of(int gear) {
    int i;
    for (i = 0; i < TS_MPC_NGEARS; ++i)
        if (ts_mpc_gear_codes[i] == gear) return i;
    return -1;
}

/* The mode code of lash angle phi: +2 positive contact, +1 the final drive's sub-gap, -1
 * the transmission's, -2 negative contact (torqueshape.controllers.mpc_qp.mode_code). */
static int ts_mode_code(ts_real phi, ts_real half_gap, ts_real flank) {
    if (phi > half_gap) return 2;
    if (phi < -half_gap) return -2;
    return phi < flank ? -1 : 1;
}

static void ts_push_past(ts_mpc_state *s, ts_real u) {
    int i;
    for (i = 0; i + 1 < TS_MPC_DELAY; ++i) s->past[i] = s->past[i + 1];
    s->past[TS_MPC_DELAY - 1] = u;
}

static ts_real ts_last_rate(const ts_mpc_state *s) {
    return s->request_rates[(s->rates_next + TS_MPC_RATE_WINDOW - 1) % TS_MPC_RATE_WINDOW];
}

/* The monitor's envelope for the gear's tables (its engine range), set when the gear is. */
static void ts_monitor_setup(ts_monitor_settings *m, const ts_mpc_gear_table *g) {
    m->overdelivery_nm = (ts_real)TS_MPC_MONITOR_OVERDELIVERY;
    m->withhold_margin_nm = (ts_real)TS_MPC_MONITOR_WITHHOLD;
    m->sustain_band_nm = (ts_real)TS_MPC_MONITOR_BAND;
    m->torque_min = g->torque_min;
    m->torque_max = g->torque_max;
    m->window = TS_MPC_MONITOR_WINDOW;
    m->delivered = TS_MPC_MONITOR_DELIVERED;
    m->delay = TS_MPC_MONITOR_DELAY;
    m->lag = (ts_real)TS_MPC_MONITOR_LAG;
}

/* DAQP on the QP's shape with placeholder data (H = I, no constraint active), its
 * workspace from the arena; the iteration cap, and no elimination of equalities. */
static int ts_daqp_setup(ts_mpc_state *s) {
    DAQPProblem *qp;
    DAQPWorkspace *work;
    int i;
    ts_arena_owner = s;
    s->arena_used = 0;
    qp = (DAQPProblem *)ts_arena_calloc(1, sizeof(DAQPProblem));
    work = (DAQPWorkspace *)ts_arena_calloc(1, sizeof(DAQPWorkspace));
    if (qp == NULL || work == NULL) { ts_arena_owner = NULL; return -2; }
    memset(s->qp_H, 0, sizeof(s->qp_H));
    memset(s->qp_A, 0, sizeof(s->qp_A));
    for (i = 0; i < TS_MPC_NV; ++i) { s->qp_H[i * TS_MPC_NV + i] = 1; s->qp_f[i] = 0; }
    for (i = 0; i < TS_MPC_NV + TS_MPC_NC; ++i) { s->qp_upper[i] = 1; s->qp_lower[i] = -1; }
    qp->n = TS_MPC_NV;
    qp->m = TS_MPC_NV + TS_MPC_NC;
    qp->ms = TS_MPC_NV;
    qp->H = s->qp_H; qp->f = s->qp_f; qp->A = s->qp_A;
    qp->bupper = s->qp_upper; qp->blower = s->qp_lower;
    work->settings = NULL;
    allocate_daqp_settings(work);
    if (work->settings == NULL) { ts_arena_owner = NULL; return -2; }
    daqp_default_settings(work->settings);
    work->settings->iter_limit = TS_MPC_MAX_ITERATIONS;
    work->settings->eq_reduction = DAQP_EQ_REDUCTION_OFF;
    i = setup_daqp(qp, work, NULL);
    ts_arena_owner = NULL;
    if (s->arena_used >= sizeof(s->arena)) return -2;
    if (i < 0) return -3;
    s->daqp_problem = qp;
    s->daqp_work = work;
    return 0;
}

int ts_mpc_init(ts_mpc_state *s, int gear, ts_real initial_request, int production_sensors) {
    const ts_mpc_gear_table *g;
    ts_real r0;
    int i, table = ts_table_of(gear), flag;
    if (table < 0) return -1;
    memset(s, 0, sizeof(*s));
    s->table = table;
    g = &ts_mpc_tables[table];
    r0 = ts_clip(initial_request, g->torque_min, g->torque_max);
    for (i = 0; i < TS_MPC_DELAY; ++i) s->past[i] = r0;
    s->last = r0;
    s->last_request = initial_request;
    for (i = 0; i < TS_MPC_N; ++i) s->plan[i] = r0;
    s->in_contact = 1000000L; /* a run starts settled on the request's side */
    s->production_sensors = production_sensors;
    ts_est_init(&s->est, table);
    flag = ts_daqp_setup(s);
    if (flag < 0) return flag;
    ts_monitor_setup(&s->monitor_settings, g);
    return ts_monitor_init(&s->monitor_settings, &s->monitor, initial_request) < 0 ? -1 : 0;
}

/* d_side <- d_side + gain (z0 - (A z + B u + f + d_side)) over the physical states, where the
 * last step and this one are in the same contact. */
static void ts_update_disturbance(ts_mpc_state *s, const ts_real *z0) {
    const ts_mpc_gear_table *g = &ts_mpc_tables[s->table];
    int code, now, side, mode, i, j;
    ts_real *d, e;
    if (TS_MPC_DISTURBANCE_GAIN <= 0 || !s->previous_valid) return;
    code = ts_mode_code(s->previous_z[TS_MPC_LASH_INDEX], g->half_gap, g->flank);
    now = ts_mode_code(z0[TS_MPC_LASH_INDEX], g->half_gap, g->flank);
    if (code != now || (code != 2 && code != -2)) return;
    side = code > 0 ? TS_MPC_POSITIVE : TS_MPC_NEGATIVE;
    mode = code > 0 ? TS_MPC_MODE_POSITIVE : TS_MPC_MODE_NEGATIVE;
    d = s->disturbance[side];
    for (i = 0; i < TS_MPC_NZ - TS_MPC_DELAY; ++i) {
        e = g->B[mode][i] * s->previous_u + g->f[mode][i] + d[i];
        for (j = 0; j < TS_MPC_NZ; ++j) e += g->A[mode][i + j * TS_MPC_NZ] * s->previous_z[j];
        d[i] += (ts_real)TS_MPC_DISTURBANCE_GAIN * (z0[i] - e);
    }
}

/* The tracked request over the horizon (module comment): previewed, offset, rise-shaped. */
static void ts_tracked_request(ts_mpc_state *s, const ts_mpc_input *in, const ts_real *z0,
                               ts_real *ref) {
    const ts_mpc_gear_table *g = &ts_mpc_tables[s->table];
    ts_real r = in->driver_request, rate = (r - s->last_request) / (ts_real)TS_MPC_SAMPLE_TIME;
    ts_real x, rise, top = 0;
    int k, side, code;
    long n, count = 0;
    for (k = 0; k < TS_MPC_N; ++k) {
        x = TS_MPC_PREVIEW_RAMP ? r + rate * (ts_real)TS_MPC_SAMPLE_TIME * (ts_real)(k + 1) : r;
        x = ts_clip(x, g->torque_min, g->torque_max);
        if (x <= g->torque_min) ref[k] = g->torque_min;
        else if (x >= g->torque_max) ref[k] = g->torque_max;
        else ref[k] = ts_clip(x - in->signal_offset, g->torque_min, g->torque_max);
    }
    if (TS_MPC_RISE_RATE <= 0) return;
    for (k = 0; k < TS_MPC_RATE_WINDOW; ++k)
        if (s->request_rates[k] > top) top = s->request_rates[k];
    if (TS_MPC_RISE_PER_REQUEST_RATE <= 0) rise = (ts_real)TS_MPC_RISE_RATE;
    else {
        rise = (ts_real)TS_MPC_RISE_PER_REQUEST_RATE * top;
        if (rise < (ts_real)TS_MPC_RISE_RATE_FLOOR) rise = (ts_real)TS_MPC_RISE_RATE_FLOOR;
        if (rise > (ts_real)TS_MPC_RISE_RATE) rise = (ts_real)TS_MPC_RISE_RATE;
    }
    side = ref[TS_MPC_N - 1] >= 0 ? 2 : -2;
    code = ts_mode_code(z0[TS_MPC_LASH_INDEX], g->half_gap, g->flank);
    if (code == side) s->in_contact += 1;
    else if (code == -side) s->in_contact = 0;
    for (k = 0; k < TS_MPC_N; ++k) {
        if (s->in_contact > 0) n = s->in_contact + k;
        else {
            if ((int)s->modes[k + 2 < TS_MPC_N ? k + 2 : TS_MPC_N] == side) count += 1;
            n = count;
        }
        if (n > 0) {
            x = rise * (ts_real)n * (ts_real)TS_MPC_SAMPLE_TIME;
            if (fabs(ref[k]) > x) ref[k] = ref[k] > 0 ? x : (ref[k] < 0 ? -x : 0);
        }
    }
}

/* z0 with the twist rate soft-thresholded by the dead band while settled, about the
 * momentum-weighted mean speed (LinearMpc.settled_state). */
static void ts_settled_state(const ts_mpc_state *s, ts_real r, const ts_real *z0, ts_real *z) {
    const ts_mpc_gear_table *g = &ts_mpc_tables[s->table];
    ts_real j1 = g->inertia_engine, j2 = g->inertia_wheel, dw, mean, kept;
    int k, settled = r == s->last_request && fabs(s->modes[0]) == 2;
    memcpy(z, z0, sizeof(ts_real) * TS_MPC_NZ);
    for (k = 1; k <= TS_MPC_N && settled; ++k) settled = s->modes[k] == s->modes[0];
    if (TS_MPC_DEAD_BAND <= 0 || !settled || !s->production_sensors) return;
    dw = z0[0] - z0[1];
    mean = (j1 * z0[0] + j2 * z0[1]) / (j1 + j2);
    kept = fabs(dw) - (ts_real)TS_MPC_DEAD_BAND;
    kept = kept > 0 ? (dw >= 0 ? kept : -kept) : 0;
    z[0] = mean + j2 / (j1 + j2) * kept;
    z[1] = mean - j1 / (j1 + j2) * kept;
}

/* The contact modes' affine terms with d added while the pedal is held at rest on that
 * flank (LinearMpc.model_with_disturbance). */
static void ts_model_offsets(ts_mpc_state *s) {
    const ts_mpc_gear_table *g = &ts_mpc_tables[s->table];
    ts_real moving = ts_last_rate(s);
    int m, i, k, all;
    memcpy(s->model_f, g->f, sizeof(s->model_f));
    if (moving > 1e-6) s->pedal_moved = 1;
    if (!s->pedal_moved || moving > 1e-6) return;
    for (m = 0; m < 2; ++m) {
        ts_real code = m == TS_MPC_POSITIVE ? 2 : -2;
        int mode = m == TS_MPC_POSITIVE ? TS_MPC_MODE_POSITIVE : TS_MPC_MODE_NEGATIVE;
        for (all = 1, k = 0; k <= TS_MPC_N; ++k) all = all && s->modes[k] == code;
        if (all)
            for (i = 0; i < TS_MPC_NZ; ++i) s->model_f[mode][i] += s->disturbance[m][i];
    }
}

/* The QP data of this step, written into DAQP's problem arrays; the schedule into out. */
static int ts_qp_data(ts_mpc_state *s, const ts_real *z, const ts_real *plan,
                      const ts_real *ref, ts_mpc_output *out) {
    const ts_mpc_gear_table *g = &ts_mpc_tables[s->table];
    ts_real last = s->last;
    int m, i, flag;
    for (m = 0; m < 4; ++m) {
        s->qp_arg[4 + m] = g->A[m];
        s->qp_arg[8 + m] = g->B[m];
        s->qp_arg[12 + m] = s->model_f[m];
    }
    s->qp_arg[0] = z; s->qp_arg[1] = plan; s->qp_arg[2] = ref; s->qp_arg[3] = &last;
    s->qp_arg[16] = g->p;
    s->qp_res[0] = s->qp_H; s->qp_res[1] = s->qp_f; s->qp_res[2] = s->qp_A;
    s->qp_res[3] = s->qp_lower + TS_MPC_NV; s->qp_res[4] = s->qp_upper + TS_MPC_NV;
    s->qp_res[5] = s->qp_lower; s->qp_res[6] = s->qp_upper; s->qp_res[7] = out->modes;
    flag = ts_mpc_qp(s->qp_arg, s->qp_res, s->qp_iw, s->qp_w, 0);
    for (i = 0; i < TS_MPC_NV + TS_MPC_NC; ++i) {
        if (s->qp_upper[i] > (ts_real)DAQP_INF) s->qp_upper[i] = (ts_real)DAQP_INF;
        if (s->qp_lower[i] < -(ts_real)DAQP_INF) s->qp_lower[i] = -(ts_real)DAQP_INF;
    }
    return flag;
}

/* The general rows with a finite bound moved to the front of DAQP's arrays, in order (a row
 * off this step, both bounds infinite, would only cost DAQP its share of M = A R^-1);
 * row_kept maps them back. Their count. */
static int ts_compact_rows(ts_mpc_state *s) {
    int r, mc = 0;
    ts_real lo, hi;
    for (r = 0; r < TS_MPC_NC; ++r) {
        lo = s->qp_lower[TS_MPC_NV + r];
        hi = s->qp_upper[TS_MPC_NV + r];
        if (!(lo > -(ts_real)DAQP_INF || hi < (ts_real)DAQP_INF)) continue;
        if (mc != r) {
            memmove(&s->qp_A[mc * TS_MPC_NV], &s->qp_A[r * TS_MPC_NV],
                    sizeof(ts_real) * TS_MPC_NV);
            s->qp_lower[TS_MPC_NV + mc] = lo;
            s->qp_upper[TS_MPC_NV + mc] = hi;
        }
        s->row_kept[mc++] = r;
    }
    return mc;
}

/* DAQP on this step's QP from the last solve's working set, bound for bound and row for row
 * (the warm start; with -DTS_MPC_COLD from an empty one): every part of the data changes with
 * the schedule. The solution into s->qp_x; the working set kept by bound and row for the next
 * step. (Shifting it a stage, as the plan is, measured no fewer iterations.) */
static int ts_solve(ts_mpc_state *s, int *iterations) {
    DAQPWorkspace *work = (DAQPWorkspace *)s->daqp_work;
    DAQPProblem *qp = (DAQPProblem *)s->daqp_problem;
    DAQPResult res;
    int flag, i, mc = ts_compact_rows(s);
    for (i = 0; i < TS_MPC_NV; ++i) s->qp_sense[i] = s->row_sense[i] & 3;
    for (i = 0; i < mc; ++i)
        s->qp_sense[TS_MPC_NV + i] = s->row_sense[TS_MPC_NV + s->row_kept[i]] & 3;
#ifdef TS_MPC_COLD /* for the benchmark: every solve from an empty working set */
    memset(s->qp_sense, 0, sizeof(s->qp_sense));
#endif
    qp->m = TS_MPC_NV + mc;
    qp->sense = s->qp_sense;
    memset(s->row_sense, 0, sizeof(s->row_sense));
    *iterations = 0;
    flag = daqp_update_ldp(DAQP_UPDATE_Rinv + DAQP_UPDATE_M + DAQP_UPDATE_v + DAQP_UPDATE_d
                           + DAQP_UPDATE_sense, work, qp);
    if (flag < 0) return flag;
    res.x = s->qp_x;
    res.lam = s->qp_lam;
    daqp_solve(&res, work);
    *iterations = res.iter;
    if (res.exitflag > 0) {
        for (i = 0; i < TS_MPC_NV; ++i) s->row_sense[i] = work->sense[i];
        for (i = 0; i < mc; ++i)
            s->row_sense[TS_MPC_NV + s->row_kept[i]] = work->sense[TS_MPC_NV + i];
    }
    return res.exitflag;
}

static int ts_finite_input(const ts_mpc_input *in) {
    int i, ok = isfinite(in->driver_request) && isfinite(in->signal_offset);
    for (i = 0; i < 4; ++i) ok = ok && isfinite(in->state[i]);
    return ok;
}

ts_real ts_mpc_pass_through(ts_mpc_state *s, ts_real driver_request, ts_real rate) {
    ts_real u;
    int k;
    /* a request or a rate that is not a finite number: the last request, the safe rate */
    if (!isfinite(driver_request)) driver_request = s->last_request;
    if (!isfinite(rate) || rate <= 0) rate = (ts_real)TS_MPC_FAULT_RATE;
    u = ts_rate_limit(s->last, driver_request, rate);
    for (k = 0; k < TS_MPC_N; ++k) s->plan[k] = u;
    s->previous_valid = 0;
    ts_push_past(s, u);
    s->issued += 1;
    s->last = u;
    s->last_request = driver_request;
    return u;
}

void ts_mpc_applied(ts_mpc_state *s, ts_real command, int own) {
    if (!isfinite(command)) { command = s->last; own = 0; } /* never into the delay line */
    if (!own) {
        if (s->issued > s->confirmed) s->past[TS_MPC_DELAY - 1] = command;
        else ts_push_past(s, command);
        s->last = command;
        s->previous_valid = 0;
    }
    s->issued = s->confirmed = s->issued > s->confirmed + 1 ? s->issued : s->confirmed + 1;
}

/* The gear of this step: its tables, the disturbance estimate restarted on a change. */
static int ts_select_gear(ts_mpc_state *s, int gear, int *status) {
    int table = ts_table_of(gear);
    if (table < 0) { *status |= TS_MPC_BAD_GEAR; return -1; }
    if (table != s->table) {
        s->table = table;
        ts_monitor_setup(&s->monitor_settings, &ts_mpc_tables[table]);
        memset(s->disturbance, 0, sizeof(s->disturbance));
        s->previous_valid = 0;
        *status |= TS_MPC_GEAR_CHANGED;
    }
    return 0;
}

static ts_real ts_monitored(ts_mpc_state *s, ts_real request, ts_real u, int *status) {
    int clamped = 0;
    ts_real out = ts_monitor_step(&s->monitor_settings, &s->monitor, request, u, &clamped);
    if (clamped) {
        *status |= TS_MPC_MONITOR_CLAMP;
        s->monitor_clamps += 1;
        s->past[TS_MPC_DELAY - 1] = out; /* the delay line holds what the engine is given */
        s->last = out;
        s->previous_valid = 0;
    }
    return out;
}

/* A period the fallback or a guard holds: the request at ``rate`` from the last command
 * (ts_mpc_pass_through: a non-finite request holds the last one), the schedule kept, then the
 * monitor; the command that leaves. */
static ts_real ts_held(ts_mpc_state *s, ts_real request, ts_real rate, ts_mpc_output *out,
                       int *status) {
    ts_real u = ts_mpc_pass_through(s, request, rate);
    out->qp_command = u;
    memcpy(out->modes, s->modes, sizeof(s->modes));
    return out->command = ts_monitored(s, request, u, status);
}

static void ts_accept(ts_mpc_state *s, const ts_real *z0, ts_mpc_output *out) {
    ts_real u = s->qp_x[0];
    int k;
    for (k = 0; k < TS_MPC_N; ++k) s->plan[k] = s->qp_x[k];
    memcpy(s->previous_z, z0, sizeof(ts_real) * TS_MPC_NZ);
    s->previous_u = u;
    s->previous_valid = 1;
    ts_push_past(s, u);
    s->issued += 1;
    s->last = u;
    memcpy(s->modes, out->modes, sizeof(s->modes));
}

int ts_mpc_step(ts_mpc_state *s, const ts_mpc_input *in, ts_mpc_output *out) {
    ts_real z0[TS_MPC_NZ], z[TS_MPC_NZ], plan[TS_MPC_N], ref[TS_MPC_N], u;
    int k, flag, status = TS_MPC_OK;
    s->steps += 1;
    out->iterations = 0;
    if (!ts_finite_input(in)) status |= TS_MPC_BAD_INPUT;
    else ts_select_gear(s, in->gear, &status);
    if (status & (TS_MPC_BAD_INPUT | TS_MPC_BAD_GEAR)) {
        ts_held(s, in->driver_request, (ts_real)TS_MPC_FAULT_RATE, out, &status);
        return out->status = status;
    }
    for (k = 0; k < 4; ++k) z0[k] = in->state[k];
    for (k = 0; k < TS_MPC_DELAY; ++k) z0[4 + k] = s->past[TS_MPC_DELAY - 1 - k];
    ts_update_disturbance(s, z0);
    for (k = 0; k < TS_MPC_N; ++k) plan[k] = s->plan[k + 1 < TS_MPC_N ? k + 1 : TS_MPC_N - 1];
    s->request_rates[s->rates_next] = (ts_real)fabs(in->driver_request - s->last_request)
                                      / (ts_real)TS_MPC_SAMPLE_TIME;
    s->rates_next = (s->rates_next + 1) % TS_MPC_RATE_WINDOW;
    ts_tracked_request(s, in, z0, ref);
    ts_settled_state(s, in->driver_request, z0, z);
    s->last_request = in->driver_request;
    ts_model_offsets(s);
    {
        TS_TIC(data_start);
        flag = ts_qp_data(s, z, plan, ref, out);
        TS_TOC(data_start, profile_data_ns);
    }
    if (flag == 0) {
        TS_TIC(solve_start);
        flag = ts_solve(s, &out->iterations);
        TS_TOC(solve_start, profile_solve_ns);
    } else {
        flag = -100;
    }
    if (out->iterations > s->max_iterations_seen) s->max_iterations_seen = out->iterations;
    if (flag <= 0 || !isfinite(s->qp_x[0])) {
        status |= TS_MPC_SOLVER_FAILED;
        if (flag == DAQP_EXIT_ITERLIMIT) { status |= TS_MPC_ITERATION_CAP; s->iteration_caps++; }
        s->solver_failures += 1;
        u = ts_mpc_pass_through(s, in->driver_request, (ts_real)TS_MPC_FAULT_RATE);
        memset(s->row_sense, 0, sizeof(s->row_sense)); /* the next solve starts cold */
    } else {
        ts_accept(s, z0, out);
        u = s->last;
    }
    out->qp_command = u;
    out->command = ts_monitored(s, in->driver_request, u, &status);
    return out->status = status;
}

int ts_mpc_step_flat(ts_mpc_state *s, int gear, ts_real driver_request, const ts_real *state4,
                     ts_real signal_offset, ts_real *command) {
    ts_mpc_input in;
    ts_mpc_output out;
    int k;
    in.gear = gear;
    in.driver_request = driver_request;
    for (k = 0; k < 4; ++k) in.state[k] = state4[k];
    in.signal_offset = signal_offset;
    ts_mpc_step(s, &in, &out);
    *command = out.command;
    return out.status;
}

/* The estimate's part of the output. */
static void ts_estimate_out(const ts_mpc_state *s, ts_mpc_output *out) {
    const ts_est_state *e = &s->est;
    int i;
    for (i = 0; i < 4; ++i) out->estimate[i] = e->x[i];
    out->signal_offset = e->x[TS_EST_I_OFFSET];
    out->half_gap = e->x[TS_EST_I_HALF_GAP];
    out->estimator_mode = e->mode;
    out->channels_out = 0;
    for (i = 0; i < TS_EST_M; ++i) out->channels_out |= e->out[i] << i;
    out->wheel_fault[0] = e->wheel_bad[0];
    out->wheel_fault[1] = e->wheel_bad[1];
}

/* The guards of LinearMpc._guarded on this period's estimate: the status bit of the one that
 * holds the period (0: none) and its rate into *rate; a stall the estimator resolves sets
 * TS_MPC_STALL_CLOSED in *status and leaves its new estimate in s->est. */
static int ts_guards(ts_mpc_state *s, const ts_mpc_sensors *in, ts_real *rate, int *status) {
    const ts_mpc_gear_table *g = &ts_mpc_tables[s->table];
    ts_real slip = in->sensors.engine_speed - in->sensors.turbine_speed;
    int on_drive;
    int slipping = fabs(slip) > (ts_real)TS_MPC_SLIP_LIMIT;
    if (slipping && !s->slip_active) s->slip_episodes += 1;
    s->slip_active = slipping;
    if (slipping) {  /* the model's locked clutch does not hold */
        *rate = (ts_real)TS_MPC_TORQUE_RATE_LIMIT;
        return TS_MPC_SLIP_HELD;
    }
    if (!ts_est_healthy(&s->est)) {  /* a faulty sensor: the request, slowly */
        if (!s->fault_active) s->fault_episodes += 1;
        s->fault_active = 1;
        *rate = (ts_real)TS_MPC_FAULT_RATE;
        return TS_MPC_FAULT_HELD;
    }
    s->fault_active = 0;
    *rate = (ts_real)TS_MPC_FAULT_RATE;
    on_drive = ts_mode_code(s->est.x[TS_EST_I_PHI], g->half_gap, g->flank) == 2
               || s->est.mode == TS_EST_POSITIVE;
    if (on_drive || in->driver_request <= (ts_real)TS_MPC_STALL_REQUEST) {
        s->stall_count = 0;
        s->stall_unresolved = 0;
        return 0;
    }
    if (++s->stall_count < TS_MPC_STALL_PERIODS) return s->stall_unresolved ? TS_MPC_STALL_HELD : 0;
    s->stall_count = 0;
    s->stalls += 1;
    *status |= TS_MPC_STALL_DECLARED;
    if (ts_est_assume_closed(&s->est, 1)) { *status |= TS_MPC_STALL_CLOSED; return 0; }
    s->stall_unresolved = 1;
    return TS_MPC_STALL_HELD;
}

int ts_mpc_control(ts_mpc_state *s, const ts_mpc_sensors *in, ts_mpc_output *out) {
    ts_mpc_input step;
    ts_real rate = 0;
    int status = 0, held, k, table = ts_table_of(in->gear);
    if (table >= 0) {
        ts_select_gear(s, in->gear, &status);
        if (ts_est_update(&s->est, table, &in->sensors, s->last)) status |= TS_MPC_ESTIMATOR_START;
        held = ts_guards(s, in, &rate, &status);
    } else {
        held = 0;  /* no tables: ts_mpc_step's fallback (TS_MPC_BAD_GEAR) */
    }
    ts_estimate_out(s, out);
    out->hold_rate = held ? rate : 0;
    if (held) {
        s->steps += 1;
        out->iterations = 0;
        ts_held(s, in->driver_request, rate, out, &status);
        return out->status = status | held;
    }
    step.gear = in->gear;
    step.driver_request = in->driver_request;
    for (k = 0; k < 4; ++k) step.state[k] = s->est.x[k];
    step.signal_offset = s->est.x[TS_EST_I_OFFSET];
    return out->status = ts_mpc_step(s, &step, out) | status;
}

int ts_mpc_control_flat(ts_mpc_state *s, int gear, ts_real driver_request,
                        const ts_real *sensors6, ts_real *command) {
    ts_mpc_sensors in;
    ts_mpc_output out;
    in.gear = gear;
    in.driver_request = driver_request;
    in.sensors.engine_speed = sensors6[0];
    in.sensors.turbine_speed = sensors6[1];
    in.sensors.output_speed = sensors6[2];
    in.sensors.wheel_speed_left = sensors6[3];
    in.sensors.wheel_speed_right = sensors6[4];
    in.sensors.torque_signal = sensors6[5];
    ts_mpc_control(s, &in, &out);
    *command = out.command;
    return out.status;
}

int ts_mpc_gear_count(void) { return TS_MPC_NGEARS; }

int ts_mpc_gear(int index) {
    return index >= 0 && index < TS_MPC_NGEARS ? ts_mpc_gear_codes[index] : 0;
}

size_t ts_mpc_state_size(void) { return sizeof(ts_mpc_state); }

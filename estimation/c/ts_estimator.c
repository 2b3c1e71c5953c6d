/*
 * The backlash Kalman filter (ts_estimator.h), a line-by-line port of
 * torqueshape.estimation.backlash_kalman.BacklashKalman and estimation.faults; included in
 * ts_mpc.c's translation unit, every function static. Equations:
 *
 *   mode m, x+ = A_m x + B u + f_m; y = C_m' x + c_m' (the tooth speeds read a_i periods
 *   late: row c_i - a_i c_i (A_m - I), constant -a_i c_i f_m; the hub row read at its age
 *   along the line H0 .. Hb); the Kalman period and its score l in ts_est_kalman (CasADi).
 *   Near the flank ahead in a gap: g <- max(0, g + l_closed - l_open), closed when g > h.
 *   Past the flank by overrun x alpha: closed without the test.
 */
#include "ts_estimator.h"

static ts_real ts_est_max(ts_real a, ts_real b) { return a > b ? a : b; }

static int ts_est_contact(int mode) {
    return mode == TS_EST_NEGATIVE || mode == TS_EST_POSITIVE;
}

/* np.interp over the full-load curve, held beyond its ends [N.m] */
static ts_real ts_est_full_load(ts_real w) {
    const ts_real *xp = ts_est_full_load_speed, *fp = ts_est_full_load_torque;
    int j;
    if (w <= xp[0]) return fp[0];
    if (w >= xp[TS_EST_FULL_LOAD_POINTS - 1]) return fp[TS_EST_FULL_LOAD_POINTS - 1];
    for (j = 0; w >= xp[j + 1]; ++j) {}
    return (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]) * (w - xp[j]) + fp[j];
}

/* the command clipped to what the engine delivers at its speed: motoring .. full load */
static ts_real ts_est_engine_range(ts_real u, ts_real w) {
    ts_real top = ts_est_full_load(ts_est_max(w, 1));
    ts_real lo = (ts_real)TS_EST_MOTORING_TORQUE;
    return u < lo ? lo : (u > top ? top : u);
}

/* T_road = r/n F(v), v = w r/n: F = m g (a + b v^2) v / sqrt(v^2 + 0.1^2) + 1/2 rho A Cd v|v|
 * on the level (plant.components.road_load_force) */
static ts_real ts_est_road_torque(const ts_est_gear_table *g, ts_real w) {
    ts_real r_n = g->rolling_radius / g->total_ratio, v = w * g->rolling_radius / g->total_ratio;
    ts_real rolling = (ts_real)TS_EST_MASS * (ts_real)TS_EST_GRAVITY * 1 *
                      ((ts_real)TS_EST_ROLLING + (ts_real)TS_EST_ROLLING_QUADRATIC * v * v) *
                      (v / sqrt(v * v + (ts_real)0.1 * (ts_real)0.1));
    return r_n * (rolling + (ts_real)TS_EST_DRAG * v * fabs(v) + 0);
}

/* a tooth-period speed's averaging span [s] at its shaft's speed */
static ts_real ts_est_span(ts_real pitch, ts_real speed) {
    return pitch / ts_est_max(fabs(speed), 1);
}

/* round(8 a) / 8, halves to even as Python's round */
static ts_real ts_est_eighths(ts_real a) { return (ts_real)rint(8 * a) / 8; }

/* b(w): the hub speed's age [periods] at the engine-side wheel speed w */
static ts_real ts_est_hub_age(const ts_est_gear_table *g, ts_real w) {
    if (!TS_EST_PRODUCTION) return 0;
    return ts_est_eighths(((ts_real)TS_EST_BUS_LATENCY + (ts_real)0.5 * (ts_real)TS_EST_BUS_PERIOD
                           + (ts_real)0.5 * ts_est_span((ts_real)TS_EST_ABS_PITCH,
                                                        w / g->total_ratio))
                          / (ts_real)TS_MPC_SAMPLE_TIME);
}

static ts_real ts_est_row_dot(const ts_real *row, const ts_real *x) {
    ts_real sum = 0;
    int j;
    for (j = 0; j < TS_EST_N; ++j) sum += row[j] * x[j];
    return sum;
}

/* the crank's, turbine's and output's ages [periods]: half each wheel's span at its speed */
static void ts_est_speed_ages(ts_est_state *e, const ts_est_gear_table *g) {
    static const ts_real pitch[3] = {(ts_real)TS_EST_CRANK_PITCH, (ts_real)TS_EST_TURBINE_PITCH,
                                     (ts_real)TS_EST_OUTPUT_PITCH};
    ts_real ratio[3];
    int i;
    ratio[0] = ratio[1] = 1;
    ratio[2] = g->gear_ratio;
    for (i = 0; i < 3; ++i) {
        ts_real speed = ts_est_row_dot(&g->C[e->mode][i * TS_EST_N], e->x) / ratio[i];
        e->ages[i] = TS_EST_PRODUCTION
            ? ts_est_eighths(ts_est_span(pitch[i], speed) / 2 / (ts_real)TS_MPC_SAMPLE_TIME)
            : 0;
    }
}

/* R0 at the start speed w (estimation.model.measurement_noise), diagonal */
static void ts_est_noise(ts_est_state *e, const ts_est_gear_table *g, ts_real w) {
    static const ts_real pitch[4] = {(ts_real)TS_EST_CRANK_PITCH, (ts_real)TS_EST_TURBINE_PITCH,
                                     (ts_real)TS_EST_OUTPUT_PITCH, (ts_real)TS_EST_ABS_PITCH};
    static const ts_real timer[4] = {(ts_real)TS_EST_CRANK_TIMER, (ts_real)TS_EST_TURBINE_TIMER,
                                     (ts_real)TS_EST_OUTPUT_TIMER, (ts_real)TS_EST_ABS_TIMER};
    ts_real speed[4], ratio[4], rating = (ts_real)TS_EST_RATING;
    int i;
    if (!TS_EST_PRODUCTION) {
        for (i = 0; i < 4; ++i) e->R0[i] = (ts_real)1e-4;
        e->R0[4] = (ts_real)1e-2;
        return;
    }
    speed[0] = speed[1] = w;
    speed[2] = w / g->gear_ratio;
    speed[3] = w / g->total_ratio;
    ratio[0] = ratio[1] = 1;
    ratio[2] = g->gear_ratio;
    ratio[3] = g->total_ratio;
    for (i = 0; i < 4; ++i) {
        ts_real span = ts_est_span(pitch[i], speed[i]);
        ts_real q = ratio[i] * fabs(speed[i]) * timer[i] / span, lag = rating * span / 2;
        e->R0[i] = q * q + lag * lag;
    }
    {
        ts_real bus = (ts_real)0.5 * rating * (ts_real)TS_EST_BUS_PERIOD / 2;
        e->R0[3] += bus * bus;
    }
    e->R0[4] = (ts_real)TS_EST_TORQUE_NOISE * (ts_real)TS_EST_TORQUE_NOISE;
}

/* this period's C (column-major), c and R of ``mode`` at the ages in e (measurement_rows) */
static void ts_est_rows(ts_est_state *e, const ts_est_gear_table *g, int mode) {
    const ts_real *Cm = g->C[mode], *A = g->A[mode];
    ts_real row[TS_EST_N], cA[TS_EST_N];
    int i, j, k;
    for (i = 0; i < TS_EST_M; ++i) {
        for (j = 0; j < TS_EST_N; ++j) row[j] = Cm[i * TS_EST_N + j];
        if (i < 3) {
            ts_real a = e->ages[i];
            for (j = 0; j < TS_EST_N; ++j) cA[j] = 0;
            for (k = 0; k < TS_EST_A_NNZ; ++k)  /* c_i A over A's nonzeros, column-major */
                cA[ts_est_a_col[k]] += Cm[i * TS_EST_N + ts_est_a_row[k]] * A[k];
            for (j = 0; j < TS_EST_N; ++j) row[j] -= a * (cA[j] - Cm[i * TS_EST_N + j]);
            e->c[i] = -a * ts_est_row_dot(&Cm[i * TS_EST_N], g->f[mode]);
        } else {
            e->c[i] = 0;
        }
        if (i == 3 && TS_EST_PRODUCTION && TS_EST_N_HUB_LAG > 0) {
            ts_real age = e->age < 0 ? 0 : (e->age > TS_EST_N_HUB_LAG ? TS_EST_N_HUB_LAG : e->age);
            int tap = (int)floor(age);
            ts_real mu;
            if (tap > TS_EST_N_HUB_LAG - 1) tap = TS_EST_N_HUB_LAG - 1;
            mu = age - tap;
            for (j = 0; j < TS_EST_N; ++j) row[j] = 0;
            /* taps: 0 the hub node's own row, t >= 1 the line's t-th state */
            if (tap == 0) for (j = 0; j < TS_EST_N; ++j) row[j] = (1 - mu) * g->hub_node[mode][j];
            else row[TS_EST_I_HUB_LAG + tap - 1] = 1 - mu;
            row[TS_EST_I_HUB_LAG + tap] += mu;
        }
        for (j = 0; j < TS_EST_N; ++j) e->C[i + j * TS_EST_M] = row[j];
    }
    for (i = 0; i < TS_EST_M * TS_EST_M; ++i) e->R[i] = 0;
    for (i = 0; i < TS_EST_M; ++i)
        e->R[i * (TS_EST_M + 1)] = e->R0[i] + g->ringing[mode][i];
}

/* one predict-update with the transition of mode_a and this period's rows (ts_est_rows, of
 * the mode the update is for; BacklashKalman._run) into (xn, Pn, prior); returns the score */
static ts_real ts_est_run(ts_est_state *e, const ts_est_gear_table *g, const ts_real *x,
                          const ts_real *P, int mode_a, ts_real u, ts_real *xn, ts_real *Pn,
                          ts_real *prior) {
    ts_real y[TS_EST_M], score = 0;
    int i;
    for (i = 0; i < TS_EST_M; ++i) y[i] = e->y[i] - e->c[i];
    e->arg[0] = x; e->arg[1] = P; e->arg[2] = &u; e->arg[3] = y; e->arg[4] = e->valid;
    e->arg[5] = g->A[mode_a]; e->arg[6] = g->B; e->arg[7] = g->f[mode_a]; e->arg[8] = g->Q;
    e->arg[9] = e->C; e->arg[10] = e->R;
    e->res[0] = xn; e->res[1] = Pn; e->res[2] = prior; e->res[3] = e->nu; e->res[4] = e->S;
    e->res[5] = &score;
    ts_est_kalman(e->arg, e->res, e->iw, e->w, 0);
    return score;
}

/* the channel gates on this sample against the prior (ChannelMonitor.check) on this
 * period's rows, skipped while the converter slips; y as measured, non-finite included */
static void ts_est_check(ts_est_state *e, const ts_est_gear_table *g, const ts_real *y,
                         int mode_a, ts_real u) {
    ts_real floors[TS_EST_M];
    int i, periods;
    if (fabs(y[0] - y[1]) > (ts_real)TS_EST_SLIP_LIMIT) return;
    e->arg[0] = e->x; e->arg[1] = e->P; e->arg[2] = &u; e->arg[3] = g->A[mode_a];
    e->arg[4] = g->B; e->arg[5] = g->f[mode_a]; e->arg[6] = g->Q; e->arg[7] = e->C;
    e->arg[8] = e->c; e->arg[9] = e->R;
    e->res[0] = e->predicted; e->res[1] = e->spread;
    ts_est_prior(e->arg, e->res, e->iw, e->w, 0);
    for (i = 0; i < 4; ++i) floors[i] = (ts_real)TS_EST_FLOOR_SPEED;
    floors[4] = (ts_real)TS_EST_FLOOR_TORQUE;
    for (i = 0; i < TS_EST_M; ++i) {
        int outside = !(fabs(y[i] - e->predicted[i])
                        <= ts_est_max((ts_real)TS_EST_FAULT_GATE * e->spread[i], floors[i]));
        periods = i < 4 ? TS_EST_FAULT_PERIODS : 1;  /* a torque signal's jump at once */
        e->count[i] = outside != e->out[i] ? e->count[i] + 1 : 0;
        if (e->count[i] >= (e->out[i] ? TS_EST_RECOVERY : periods)) {
            e->out[i] = outside;
            e->count[i] = 0;
            if (outside) e->channel_faults += 1;
        }
    }
}

/* the two rear wheel speeds -> the usable mean [rad/s], NaN when neither is (WheelCheck) */
static ts_real ts_est_wheels(ts_est_state *e, ts_real left, ts_real right) {
    ts_real v[2], sum = 0;
    int i, good = 0, bad[2];
    v[0] = left;
    v[1] = right;
    for (i = 0; i < 2; ++i) {
        e->wheel_repeats[i] = v[i] == e->wheel_last[i] ? e->wheel_repeats[i] + 1 : 0;
        e->wheel_last[i] = v[i];
    }
    for (i = 0; i < 2; ++i) {
        ts_real other = v[1 - i];
        if (!isfinite(v[i])) bad[i] = TS_EST_WHEEL_NAN;
        else if (isfinite(other) && other > (ts_real)TS_EST_WHEEL_MIN_SPEED && v[i] < 0.5 * other)
            bad[i] = TS_EST_WHEEL_DROPPED;
        else if (e->wheel_repeats[i] >= TS_EST_FROZEN_PERIODS
                 && e->wheel_repeats[1 - i] < TS_EST_FROZEN_PERIODS)
            bad[i] = TS_EST_WHEEL_FROZEN;
        else bad[i] = TS_EST_WHEEL_OK;
    }
    for (i = 0; i < 2; ++i) {
        if (bad[i] && bad[i] != e->wheel_bad[i]) e->wheel_faults += 1;
        e->wheel_bad[i] = bad[i];
        if (!bad[i]) { sum += v[i]; ++good; }
    }
    return good ? sum / good : (ts_real)NAN;
}

/* the settled start the first sample implies (BacklashKalman._start) */
static void ts_est_start(ts_est_state *e, const ts_est_gear_table *g,
                         const ts_est_measurement *m, ts_real applied) {
    ts_real w = m->engine_speed, road, shaft, side, jt;
    int k;
    if (!(isfinite(w) && w > 1)) w = m->turbine_speed;
    if (!(isfinite(w) && w > 1)) w = 150;
    ts_est_noise(e, g, w);
    applied = ts_est_engine_range(applied, w);
    road = ts_est_road_torque(g, w);
    jt = g->inertia_engine + g->inertia_wheel;
    shaft = g->inertia_wheel * (applied - g->engine_damping * w - road) / jt + road;
    side = shaft >= 0 ? 1 : -1;
    for (k = 0; k < TS_EST_N; ++k) e->x[k] = 0;
    e->x[0] = e->x[1] = w;
    e->x[2] = side * g->half_gap + shaft / g->stiffness;
    e->x[3] = applied;
    for (k = 0; k < TS_EST_DELAY; ++k) e->x[4 + k] = applied;
    e->x[TS_EST_I_OFFSET] = isfinite(m->torque_signal) ? m->torque_signal - applied : 0;
    e->x[TS_EST_I_HALF_GAP] = g->half_gap;
    for (k = 0; k < TS_EST_N_TORQUE_LAG; ++k)
        e->x[TS_EST_I_TORQUE_LAG + k] = e->x[3] + e->x[TS_EST_I_OFFSET];
    for (k = 0; k < TS_EST_N_HUB_LAG; ++k) e->x[TS_EST_I_HUB_LAG + k] = w;
    for (k = 0; k < TS_EST_N * TS_EST_N; ++k) e->P[k] = 0;
    for (k = 0; k < TS_EST_N; ++k) {
        ts_real sd = ts_est_spread[k] < 0 ? (ts_real)TS_EST_LASH_SPREAD * g->half_gap
                                          : ts_est_spread[k];
        e->P[k * (TS_EST_N + 1)] = sd * sd;
    }
    e->mode = side > 0 ? TS_EST_POSITIVE : TS_EST_NEGATIVE;
    e->cusum = 0;
    e->started = 1;
}

/* the sub-gap flank as a multiple of alpha: phi_f = alpha (2 b_tx / alpha_nominal - 1) */
static ts_real ts_est_sub_gap(const ts_est_gear_table *g) {
    return 2 * g->transmission_half_gap / g->half_gap - 1;
}

/* each mode's (lower, upper) flank as a multiple of alpha; +-1e30 for none */
static void ts_est_weights(const ts_est_gear_table *g, int mode, ts_real *lo, ts_real *hi) {
    ts_real w = ts_est_sub_gap(g);
    static const ts_real far = (ts_real)1e30;
    switch (mode) {
    case TS_EST_NEGATIVE: *lo = -far; *hi = -1; break;
    case TS_EST_GAP_TRANSMISSION: *lo = -1; *hi = w; break;
    case TS_EST_GAP_FINAL_DRIVE: *lo = w; *hi = 1; break;
    default: *lo = 1; *hi = far; break;
    }
}

/* the mode of lash angle phi at half gap a (EstimatorModel.mode_of) */
static int ts_est_mode_of(const ts_est_gear_table *g, ts_real phi, ts_real a) {
    if (phi >= a) return TS_EST_POSITIVE;
    if (phi <= -a) return TS_EST_NEGATIVE;
    return phi < a * ts_est_sub_gap(g) ? TS_EST_GAP_TRANSMISSION : TS_EST_GAP_FINAL_DRIVE;
}

/* (x, P) given that the flank of weight w closed within the period since (_closed) */
static void ts_est_closed(ts_est_state *e, ts_real weight) {
    const int ip = TS_EST_I_PHI, ia = TS_EST_I_HALF_GAP, n = TS_EST_N;
    ts_real v = e->x[0] - e->x[1], T = (ts_real)TS_MPC_SAMPLE_TIME;
    ts_real hP[TS_EST_N], Ph[TS_EST_N], z, r, s, innovation;
    int i, j;
    for (i = 0; i < n * n; ++i) e->Pb[i] = e->P[i];
    for (i = 0; i < n; ++i) e->xb[i] = e->x[i];
    if (v * (weight * e->x[ia] - e->x[ip]) <= 0) return;  /* past it already */
    z = (ts_real)-0.5 * v * T;
    r = (v * T) * (v * T) / 12 + (ts_real)1e-6;
    for (j = 0; j < n; ++j) {
        hP[j] = e->P[ip + j * n] - weight * e->P[ia + j * n];
        Ph[j] = e->P[j + ip * n] - weight * e->P[j + ia * n];
    }
    s = hP[ip] - weight * hP[ia] + r;
    innovation = z - (e->x[ip] - weight * e->x[ia]);
    for (i = 0; i < n; ++i) e->xb[i] = e->x[i] + Ph[i] / s * innovation;
    for (j = 0; j < n; ++j)
        for (i = 0; i < n; ++i) e->Pb[i + j * n] = e->P[i + j * n] - Ph[i] / s * hP[j];
    for (j = 0; j < n; ++j)
        for (i = 0; i < j; ++i) {
            ts_real mean = (ts_real)0.5 * (e->Pb[i + j * n] + e->Pb[j + i * n]);
            e->Pb[i + j * n] = e->Pb[j + i * n] = mean;
        }
}

static void ts_est_enter(ts_est_state *e, int mode, const ts_real *x, const ts_real *P) {
    int i;
    e->mode = mode;
    if (x != e->x) for (i = 0; i < TS_EST_N; ++i) e->x[i] = x[i];
    if (P != e->P) for (i = 0; i < TS_EST_N * TS_EST_N; ++i) e->P[i] = P[i];
}

/* the flank ahead (weight on alpha) of the gap mode moving in direction d, and the mode
 * beyond it */
static int ts_est_ahead(const ts_est_state *e, const ts_est_gear_table *g, ts_real d,
                        ts_real *weight) {
    ts_real lo, hi;
    ts_est_weights(g, e->mode, &lo, &hi);
    *weight = d > 0 ? hi : lo;
    return e->mode + (d > 0 ? 1 : -1);
}

/* one period (BacklashKalman._advance), y the channels as measured */
static void ts_est_advance(ts_est_state *e, const ts_est_gear_table *g, const ts_real *y,
                           ts_real u) {
    const int ip = TS_EST_I_PHI;
    int natural, mode, i;
    e->age = ts_est_hub_age(g, e->x[1]);
    natural = ts_est_mode_of(g, e->x[ip], e->x[TS_EST_I_HALF_GAP]);
    ts_est_speed_ages(e, g);
    mode = (ts_est_contact(e->mode) || natural == e->mode) ? natural : e->mode;
    ts_est_rows(e, g, mode);  /* the rows of the mode this update is for, once */
    ts_est_check(e, g, y, e->mode, u);
    for (i = 0; i < TS_EST_M; ++i) {
        e->valid[i] = (isfinite(y[i]) && !e->out[i]) ? 1 : 0;
        e->y[i] = e->valid[i] > 0 ? y[i] : 0;
    }
    e->score_a = ts_est_run(e, g, e->x, e->P, e->mode, u, e->xa, e->Pa, e->prior);
    if (!ts_est_contact(e->mode)) {
        ts_real lo, hi, weight, a = e->x[TS_EST_I_HALF_GAP];
        ts_real d = e->x[0] - e->x[1] >= 0 ? 1 : -1;
        int beyond = ts_est_ahead(e, g, d, &weight);
        ts_est_weights(g, e->mode, &lo, &hi);
        if (!(d * (weight * a - e->prior[ip]) > (ts_real)TS_EST_CLOSURE_WINDOW * (hi - lo) * a)) {
            ts_real sum;
            ts_est_closed(e, weight);
            ts_est_rows(e, g, beyond);
            e->score_b = ts_est_run(e, g, e->xb, e->Pb, beyond, u, e->xbn, e->Pbn, e->prior_b);
            sum = e->cusum + e->score_b - e->score_a;
            e->cusum = sum > 0 ? sum : 0;
            if (e->cusum > (ts_real)TS_EST_IMPACT_THRESHOLD) {
                e->closures += 1;
                e->cusum = 0;
                ts_est_enter(e, beyond, e->xbn, e->Pbn);
                return;
            }
        } else {
            e->cusum = 0;
        }
    } else {
        e->cusum = 0;
    }
    if (ts_est_contact(natural) && !ts_est_contact(mode)) {
        ts_real lo, hi, a = e->x[TS_EST_I_HALF_GAP], over = (ts_real)TS_EST_CLOSURE_OVERRUN * a;
        ts_est_weights(g, e->mode, &lo, &hi);
        if (e->prior[ip] > hi * a + over || e->prior[ip] < lo * a - over) mode = natural;
    }
    ts_est_enter(e, mode, e->xa, e->Pa);
}

static int ts_est_finite(const ts_est_state *e) {
    int i;
    for (i = 0; i < TS_EST_N; ++i) if (!isfinite(e->x[i])) return 0;
    for (i = 0; i < TS_EST_N * TS_EST_N; ++i) if (!isfinite(e->P[i])) return 0;
    return 1;
}

/* the filter on table ``table``, started by its first update; the fault checks cleared */
static void ts_est_init(ts_est_state *e, int table) {
    memset(e, 0, sizeof(*e));
    e->table = table;
    e->wheel_last[0] = e->wheel_last[1] = (ts_real)NAN;
}

/* one period: the sample m and the command applied over the last period; returns 1 when the
 * filter (re)started on this sample (a first sample, a non-finite state, a new table) */
static int ts_est_update(ts_est_state *e, int table, const ts_est_measurement *m,
                         ts_real applied) {
    const ts_est_gear_table *g = &ts_est_tables[table];
    ts_real y[TS_EST_M], hub;
    if (!e->started || table != e->table || !ts_est_finite(e)) {
        if (e->started) e->restarts += 1;
        e->table = table;
        ts_est_start(e, g, m, applied);
        return 1;
    }
    applied = ts_est_engine_range(applied, e->x[0]);
    hub = ts_est_wheels(e, m->wheel_speed_left, m->wheel_speed_right);
    y[0] = m->engine_speed;
    y[1] = m->turbine_speed;
    y[2] = m->output_speed * g->gear_ratio;
    y[3] = hub * g->total_ratio;
    y[4] = m->torque_signal;
    ts_est_advance(e, g, y, applied);
    return 0;
}

/* the flank ahead in direction d taken as closed (BacklashKalman.assume_closed): phi on it,
 * its covariance that of w alpha; 0 (nothing changed) in a contact or past that flank */
static int ts_est_assume_closed(ts_est_state *e, ts_real direction) {
    const ts_est_gear_table *g = &ts_est_tables[e->table];
    const int ip = TS_EST_I_PHI, ia = TS_EST_I_HALF_GAP, n = TS_EST_N;
    ts_real weight, row[TS_EST_N], diag;
    int beyond, j;
    if (!e->started || ts_est_contact(e->mode)) return 0;
    beyond = ts_est_ahead(e, g, direction, &weight);
    if (direction * (weight * e->x[ia] - e->x[ip]) <= 0) return 0;
    e->x[ip] = weight * e->x[ia];
    diag = weight * weight * e->P[ia + ia * n] + (ts_real)1e-6;
    for (j = 0; j < n; ++j) row[j] = weight * e->P[ia + j * n];
    for (j = 0; j < n; ++j) { e->P[ip + j * n] = row[j]; e->P[j + ip * n] = row[j]; }
    e->P[ip + ip * n] = diag;
    e->closures += 1;
    e->assumed_closures += 1;
    e->cusum = 0;
    e->mode = beyond;
    return 1;
}

/* no channel left out and both wheel speeds usable */
static int ts_est_healthy(const ts_est_state *e) {
    int i;
    for (i = 0; i < TS_EST_M; ++i) if (e->out[i]) return 0;
    return !e->wheel_bad[0] && !e->wheel_bad[1];
}

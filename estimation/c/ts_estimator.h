/*
 * The backlash Kalman filter of torqueshape.estimation.backlash_kalman in C: one linear
 * Kalman filter per mode of the piecewise-affine reduced model, the mode chosen from the
 * estimated lash angle, the closure test (a CUSUM of the two hypotheses' log-likelihoods),
 * the overrun, the controller's "assume closed", and the sensor fault checks (the wheel
 * speeds' NaN / dropout / frozen checks and the channels' innovation gates).
 *
 * Part of the ts_mpc translation unit (ts_mpc.c includes ts_estimator.c); its tables and
 * sizes come from ts_est_tables.h, its two generated functions (ts_est_kalman,
 * ts_est_prior) from ts_mpc_qp.c. Units SI, engine-side frame.
 */
#ifndef TS_ESTIMATOR_H
#define TS_ESTIMATOR_H

#include "ts_mpc_config.h"
#include "torque_monitor.h" /* ts_real */
#include "ts_est_tables.h"

/* the filter's modes, in the order of the lash angle */
#define TS_EST_NEGATIVE 0
#define TS_EST_GAP_TRANSMISSION 1
#define TS_EST_GAP_FINAL_DRIVE 2
#define TS_EST_POSITIVE 3

/* why a wheel speed is not used: none, not a number, dropped out, frozen */
#define TS_EST_WHEEL_OK 0
#define TS_EST_WHEEL_NAN 1
#define TS_EST_WHEEL_DROPPED 2
#define TS_EST_WHEEL_FROZEN 3

typedef struct {
    ts_real engine_speed;       /* crank [rad/s] */
    ts_real turbine_speed;      /* transmission input [rad/s] */
    ts_real output_speed;       /* transmission output [rad/s] */
    ts_real wheel_speed_left;   /* rear wheels [rad/s] */
    ts_real wheel_speed_right;
    ts_real torque_signal;      /* the ECU's delivered-torque estimate [N.m] */
} ts_est_measurement;

typedef struct {
    int table, started, mode;
    ts_real x[TS_EST_N], P[TS_EST_N * TS_EST_N];  /* P column-major (symmetric) */
    ts_real cusum;                /* the closure test's */
    ts_real age, ages[3];         /* the hub's and the tooth speeds' ages [periods] */
    ts_real R0[TS_EST_M];         /* the sensors' noise at the start speed (diag) */
    ts_real wheel_last[2];
    int wheel_repeats[2], wheel_bad[2];
    int count[TS_EST_M], out[TS_EST_M];  /* the channel gates */
    long restarts, closures, assumed_closures, channel_faults, wheel_faults;
    /* one period's scratch */
    ts_real C[TS_EST_M * TS_EST_N];      /* this period's rows, column-major */
    ts_real c[TS_EST_M], R[TS_EST_M * TS_EST_M], y[TS_EST_M], valid[TS_EST_M];
    ts_real xa[TS_EST_N], Pa[TS_EST_N * TS_EST_N], prior[TS_EST_N];
    ts_real xb[TS_EST_N], Pb[TS_EST_N * TS_EST_N];
    ts_real xbn[TS_EST_N], Pbn[TS_EST_N * TS_EST_N], prior_b[TS_EST_N];
    ts_real nu[TS_EST_M], S[TS_EST_M * TS_EST_M], score_a, score_b;
    ts_real predicted[TS_EST_M], spread[TS_EST_M];
    const ts_real *arg[TS_EST_SZ_ARG];
    ts_real *res[TS_EST_SZ_RES];
    long long iw[TS_EST_SZ_IW + 1];
    ts_real w[TS_EST_SZ_W + 1];
} ts_est_state;

#endif

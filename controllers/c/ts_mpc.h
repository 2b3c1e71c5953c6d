/*
 * torqueshape's MPC as an ECU component, for every gear of one truck: the backlash Kalman
 * filter on the production sensors, the guards (slipping converter, faulty sensor, stalled
 * tip-in), the reference shaping, the mode schedule and condensed QP, DAQP's solve and the
 * torque monitor (torqueshape.controllers.mpc.LinearMpc with its BacklashKalman).
 *
 * Call order, one 10 ms task: sample -> ts_mpc_control -> actuate the command ->
 * ts_mpc_applied with the command the engine was actually given. A caller with its own
 * estimator and guards calls ts_mpc_step with the estimate instead (or, while its guards
 * hold the period, ts_mpc_pass_through). All state lives in ts_mpc_state, which the caller
 * owns; ts_mpc_init takes what DAQP's workspace needs from the arena inside it, once, and no
 * step allocates. Every exported symbol starts with ts_.
 *
 * Units are SI in the engine-side frame: rad/s, rad, N.m, s; the sensors at their shafts.
 */
#ifndef TS_MPC_H
#define TS_MPC_H

#include <stddef.h>

#include "ts_mpc_config.h"
#include "torque_monitor.h"
#include "ts_estimator.h"

#ifdef __cplusplus
extern "C" {
#endif

/* status bits of ts_mpc_step */
#define TS_MPC_OK 0
#define TS_MPC_SOLVER_FAILED 1   /* DAQP did not return an optimum: the fallback command */
#define TS_MPC_ITERATION_CAP 2   /* ... because it reached TS_MPC_MAX_ITERATIONS */
#define TS_MPC_MONITOR_CLAMP 4   /* the torque monitor changed the command */
#define TS_MPC_GEAR_CHANGED 8    /* a new gear's tables: the disturbance estimate restarts */
#define TS_MPC_BAD_INPUT 16      /* a non-finite input: the fallback command */
#define TS_MPC_BAD_GEAR 32       /* a gear outside the tables: the fallback command */
/* ts_mpc_control's guards and estimator */
#define TS_MPC_SLIP_HELD 64      /* the converter slips: the request at the rate limit */
#define TS_MPC_FAULT_HELD 128    /* a sensor is faulty: the request at fault_rate */
#define TS_MPC_STALL_CLOSED 256  /* a stalled tip-in: the flank ahead taken as closed */
#define TS_MPC_STALL_HELD 512    /* ... which the estimator could not: the request at fault_rate */
#define TS_MPC_ESTIMATOR_START 1024 /* the estimator (re)started on this sample */
#define TS_MPC_STALL_DECLARED 2048  /* a stall declared this period (with 256 or 512) */

typedef struct {
    int gear;                     /* 1 .. 10, or -1 for reverse (ts_mpc_gears) */
    ts_real driver_request;       /* the pedal's torque request [N.m] */
    ts_real state[4];             /* estimated w_engine, w_wheel * i [rad/s], lash angle [rad],
                                     delivered torque [N.m] */
    ts_real signal_offset;        /* estimated offset of the ECU's torque signal [N.m] */
} ts_mpc_input;

/* ts_mpc_control's input: the production sensors as read this period */
typedef struct {
    int gear;                     /* 1 .. 10, or -1 for reverse (ts_mpc_gears) */
    ts_real driver_request;       /* the pedal's torque request [N.m] */
    ts_est_measurement sensors;   /* crank, turbine, output, rear wheels [rad/s], torque
                                     signal [N.m], each at its own shaft */
} ts_mpc_sensors;

typedef struct {
    ts_real command;              /* what leaves for the engine [N.m] */
    ts_real qp_command;           /* the QP's first command, before the monitor [N.m] */
    int status;                   /* TS_MPC_* bits */
    int iterations;               /* DAQP's iterations this step */
    ts_real modes[TS_MPC_N + 1];  /* the schedule: +2 positive contact, +1 the final drive's
                                     sub-gap, -1 the transmission's, -2 negative contact */
    /* ts_mpc_control only: what the estimator gave the step */
    ts_real estimate[4];          /* w_engine, w_wheel * i [rad/s], lash angle [rad], delivered
                                     torque [N.m] */
    ts_real signal_offset, half_gap;  /* [N.m], [rad] */
    int estimator_mode;           /* TS_EST_NEGATIVE .. TS_EST_POSITIVE */
    int channels_out;             /* bit i: channel i left out (crank, turbine, output, hub,
                                     torque signal) */
    int wheel_fault[2];           /* TS_EST_WHEEL_*: left, right */
    ts_real hold_rate;            /* > 0: a guard held this period at this rate [N.m/s] */
} ts_mpc_output;

typedef struct {
    int table;                                /* index of the gear's tables */
    ts_real past[TS_MPC_DELAY];               /* commands in the engine delay, oldest first */
    ts_real last, last_request;
    ts_real plan[TS_MPC_N];                   /* the last solution */
    ts_real modes[TS_MPC_N + 1];              /* its schedule */
    long in_contact;                          /* periods in contact on the request's side */
    ts_real request_rates[TS_MPC_RATE_WINDOW];/* |request rate| of the last second, a ring */
    int rates_next;
    ts_real disturbance[2][TS_MPC_NZ];        /* d per contact side: positive, negative */
    ts_real previous_z[TS_MPC_NZ];
    ts_real previous_u;
    int previous_valid;
    int pedal_moved, production_sensors;
    long issued, confirmed;
    long steps, solver_failures, iteration_caps, monitor_clamps;
    int max_iterations_seen;
    long long profile_data_ns, profile_solve_ns; /* with -DTS_MPC_PROFILE: the last step's */
    ts_monitor_settings monitor_settings;     /* the torque monitor's envelope, this gear's */
    ts_monitor_state monitor;                 /* ... and its window */
    /* ts_mpc_control: the estimator and the guards */
    ts_est_state est;
    int slip_active, fault_active, stall_unresolved;
    long stall_count, slip_episodes, fault_episodes, stalls;
    /* QP data and DAQP */
    ts_real qp_H[TS_MPC_NV * TS_MPC_NV], qp_f[TS_MPC_NV], qp_A[TS_MPC_NC * TS_MPC_NV];
    ts_real qp_upper[TS_MPC_NV + TS_MPC_NC], qp_lower[TS_MPC_NV + TS_MPC_NC];
    ts_real qp_x[TS_MPC_NV], qp_lam[TS_MPC_NV + TS_MPC_NC];
    int qp_sense[TS_MPC_NV + TS_MPC_NC];      /* the working set handed to DAQP */
    int row_sense[TS_MPC_NV + TS_MPC_NC];     /* the last solve's, by bound and row */
    int row_kept[TS_MPC_NC];                  /* the rows with a finite bound, this step */
    ts_real model_f[4][TS_MPC_NZ];
    const ts_real *qp_arg[TS_MPC_QP_SZ_ARG];
    ts_real *qp_res[TS_MPC_QP_SZ_RES];
    long long qp_iw[TS_MPC_QP_SZ_IW + 1];
    ts_real qp_w[TS_MPC_QP_SZ_W + 1];
    void *daqp_problem, *daqp_work;           /* inside the arena */
    unsigned char arena[TS_MPC_ARENA_BYTES];
    size_t arena_used;
} ts_mpc_state;

/* Start at rest in gear ``gear`` with ``initial_request`` held; production_sensors: 1 where
 * the estimate comes from production sensors (the settled twist-rate dead band applies).
 * 0 on success, -1 an unknown gear, -2 the arena too small, -3 DAQP's setup failed.
 * Not reentrant: while it runs, DAQP's allocator points at this state's arena (one file-scope
 * pointer, cleared on return); ts_mpc_step on different states may run concurrently. */
int ts_mpc_init(ts_mpc_state *s, int gear, ts_real initial_request, int production_sensors);

/* One period: out->command is what leaves for the engine. Returns out->status. */
int ts_mpc_step(ts_mpc_state *s, const ts_mpc_input *in, ts_mpc_output *out);

/* ts_mpc_step with scalars and arrays only, for Simulink's C Caller block and other callers
 * without the structs: state4 = (w_engine, w_wheel * i, lash angle, delivered torque), the
 * command out through *command. Returns the status bits. */
int ts_mpc_step_flat(ts_mpc_state *s, int gear, ts_real driver_request, const ts_real *state4,
                     ts_real signal_offset, ts_real *command);

/* One period of the whole controller from the sensors: the estimator update (with the command
 * applied last period), the guards (a slipping converter, a faulty sensor, a stalled tip-in),
 * ts_mpc_step and the torque monitor; out->command is what leaves for the engine. The
 * estimator starts on the first call and restarts on a gear change or a non-finite state.
 * Returns out->status. */
int ts_mpc_control(ts_mpc_state *s, const ts_mpc_sensors *in, ts_mpc_output *out);

/* ts_mpc_control with scalars and arrays only (the C Caller block): sensors6 = (crank,
 * turbine, output, left wheel, right wheel [rad/s], torque signal [N.m]). Returns the status. */
int ts_mpc_control_flat(ts_mpc_state *s, int gear, ts_real driver_request,
                        const ts_real *sensors6, ts_real *command);

/* The request at ``rate`` [N.m/s] from the last command, for periods the caller's guards
 * hold (a slipping converter, a faulty sensor, a stalled tip-in): nothing is learned. A
 * request that is not finite holds the last one; a rate that is not positive and finite is
 * the settings' fault_rate. */
ts_real ts_mpc_pass_through(ts_mpc_state *s, ts_real driver_request, ts_real rate);

/* The command the engine was given this period; own = 0 where it was not this module's
 * (the delay line then holds it, and there is no one-step error to learn from). A command
 * that is not finite is taken as the last one. */
void ts_mpc_applied(ts_mpc_state *s, ts_real command, int own);

/* The gears in the tables (1 .. 10, -1 reverse) and how many. */
int ts_mpc_gear_count(void);
int ts_mpc_gear(int index);

/* sizeof(ts_mpc_state), for callers that allocate it from another language. */
size_t ts_mpc_state_size(void);

#ifdef __cplusplus
}
#endif

#endif

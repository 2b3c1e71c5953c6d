/*
 * Example: run a recorded tip-in through the MPC module and write its commands.
 *
 *     ./ts_mpc_main input.csv output.csv
 *
 * input.csv, a header line then one row per 10 ms period, either the sensors (the whole
 * controller, ts_mpc_control):
 *     t,gear,driver_request,engine_speed,turbine_speed,output_speed,wheel_speed_left,
 *     wheel_speed_right,torque_signal
 * or the estimate (a caller with its own estimator and guards, ts_mpc_step):
 *     t,gear,driver_request,w_engine,w_wheel,lash_angle,delivered_torque,signal_offset,hold_rate
 * (SI units; hold_rate > 0: the caller's guards hold this period, ts_mpc_pass_through at that
 * rate [N.m/s]; 0: ts_mpc_step). The header says which. The first row's driver_request is the
 * request held before.
 * output.csv: t,command,qp_command,status,iterations,step_ns (the wall time of the call);
 * built with -DTS_MPC_PROFILE also data_ns,solve_ns (the QP data's and the solve's share).
 *
 * Built with -DTS_MAIN_REPEAT=R, step_ns is the least of R timed calls of the same step, each
 * from a copy of the state before it (what the step costs, without the machine's
 * preemptions); the run itself goes on from one ordinary call.
 *
 * Built with -DTS_COUNT_ALLOC and -Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc,--wrap=free
 * it also prints how many allocations init and the steps made (GNU ld).
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "ts_mpc.h"

#ifdef TS_COUNT_ALLOC
static long ts_allocations = 0;
void *__real_malloc(size_t n);
void *__real_calloc(size_t n, size_t m);
void *__real_realloc(void *p, size_t n);
void __real_free(void *p);
void *__wrap_malloc(size_t n) { ts_allocations++; return __real_malloc(n); }
void *__wrap_calloc(size_t n, size_t m) { ts_allocations++; return __real_calloc(n, m); }
void *__wrap_realloc(void *p, size_t n) { ts_allocations++; return __real_realloc(p, n); }
void __wrap_free(void *p) { if (p != NULL) ts_allocations++; __real_free(p); }
#endif

static long long now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}

static ts_mpc_state state; /* several hundred kB: static, not on the stack */
#ifdef TS_MAIN_REPEAT
static ts_mpc_state scratch;
#endif

/* One period from a row of nine numbers v: the whole controller on the sensors, or the step
 * on the estimate; *held: a guard held the period. */
static void run_row(ts_mpc_state *s, int sensors, const double *v, ts_mpc_output *output,
                    int *held) {
    int k;
    if (sensors) {
        ts_mpc_sensors in;
        in.gear = (int)v[1];
        in.driver_request = (ts_real)v[2];
        in.sensors.engine_speed = (ts_real)v[3];
        in.sensors.turbine_speed = (ts_real)v[4];
        in.sensors.output_speed = (ts_real)v[5];
        in.sensors.wheel_speed_left = (ts_real)v[6];
        in.sensors.wheel_speed_right = (ts_real)v[7];
        in.sensors.torque_signal = (ts_real)v[8];
        ts_mpc_control(s, &in, output);
        *held = output->hold_rate > 0;
    } else if (v[8] > 0) {
        output->command = output->qp_command = ts_mpc_pass_through(s, (ts_real)v[2],
                                                                   (ts_real)v[8]);
        output->status = output->iterations = 0;
        *held = 1;
    } else {
        ts_mpc_input in;
        in.gear = (int)v[1];
        in.driver_request = (ts_real)v[2];
        for (k = 0; k < 4; ++k) in.state[k] = (ts_real)v[3 + k];
        in.signal_offset = (ts_real)v[7];
        ts_mpc_step(s, &in, output);
        *held = 0;
    }
}

int main(int argc, char **argv) {
    FILE *in, *out;
    char line[1024];
    double v[9];
    ts_mpc_output output;
    long long start, took, least = 0;
    long rows = 0, init_allocations = 0;
    int started = 0, sensors, held;
    if (argc != 3) {
        fprintf(stderr, "usage: %s input.csv output.csv\n", argv[0]);
        return 2;
    }
    in = fopen(argv[1], "r");
    out = fopen(argv[2], "w");
    if (in == NULL || out == NULL) {
        fprintf(stderr, "cannot open %s or %s\n", argv[1], argv[2]);
        return 2;
    }
    if (fgets(line, sizeof line, in) == NULL) return 2; /* the header */
    sensors = strstr(line, "engine_speed") != NULL;
#ifdef TS_MPC_PROFILE
    fprintf(out, "t,command,qp_command,status,iterations,step_ns,data_ns,solve_ns\n");
#else
    fprintf(out, "t,command,qp_command,status,iterations,step_ns\n");
#endif
    while (fgets(line, sizeof line, in) != NULL) {
        if (sscanf(line, "%lf,%lf,%lf,%lf,%lf,%lf,%lf,%lf,%lf", &v[0], &v[1], &v[2], &v[3],
                   &v[4], &v[5], &v[6], &v[7], &v[8]) != 9) {
            fprintf(stderr, "row %ld: expected 9 numbers\n", rows + 1);
            return 2;
        }
        if (!started) {
            int flag = ts_mpc_init(&state, (int)v[1], (ts_real)v[2],
                                   sensors ? TS_EST_PRODUCTION : 1);
            if (flag != 0) { fprintf(stderr, "ts_mpc_init: %d\n", flag); return 1; }
#ifdef TS_COUNT_ALLOC
            init_allocations = ts_allocations;
            ts_allocations = 0;
#endif
            started = 1;
        }
#ifdef TS_MAIN_REPEAT
        {
            int rep;
            for (rep = 0; rep < TS_MAIN_REPEAT; ++rep) {
                scratch = state;
                start = now_ns();
                run_row(&scratch, sensors, v, &output, &held);
                took = now_ns() - start;
                if (rep == 0 || took < least) least = took;
            }
        }
#endif
        start = now_ns();
        run_row(&state, sensors, v, &output, &held);
        ts_mpc_applied(&state, output.command, 1);
        took = now_ns() - start;
#ifdef TS_MAIN_REPEAT
        took = least;
#else
        (void)least;
#endif
        fprintf(out, "%.6f,%.17g,%.17g,%d,%d,%lld", v[0], (double)output.command,
                (double)output.qp_command, output.status, output.iterations, took);
#ifdef TS_MPC_PROFILE
        fprintf(out, ",%lld,%lld", held ? 0LL : state.profile_data_ns,
                held ? 0LL : state.profile_solve_ns);
#else
        (void)held;
#endif
        fprintf(out, "\n");
        rows++;
    }
    fclose(in);
    fclose(out);
    printf("%ld steps; solver failures %ld, iteration caps %ld, monitor clamps %ld, "
           "most iterations %d\n", rows, state.solver_failures, state.iteration_caps,
           state.monitor_clamps, state.max_iterations_seen);
    if (sensors)
        printf("estimator: restarts %ld, closures %ld (assumed %ld), channel faults %ld, "
               "wheel faults %ld; slip episodes %ld, fault episodes %ld, stalls %ld\n",
               state.est.restarts, state.est.closures, state.est.assumed_closures,
               state.est.channel_faults, state.est.wheel_faults, state.slip_episodes,
               state.fault_episodes, state.stalls);
#ifdef TS_COUNT_ALLOC
    printf("allocations: init %ld, steps %ld\n", init_allocations, ts_allocations);
#else
    (void)init_allocations;
#endif
    return 0;
}

/*
 * The torque monitor (torqueshape.controllers.monitor): with W the last n requests, each
 * clipped to [torque_min, torque_max], the command leaves inside
 *
 *     u[k] <= max(W) + b                        always
 *     u[k] >= min(W) - m                        when max(W) - min(W) <= band
 *
 * b the overdelivery bound, m the withholding margin, band the sustain band [N.m]. A command
 * outside is clamped and counted; a command that is not finite becomes the clipped request
 * (counted); a request that is not finite is replaced by the last finite one. C99, no
 * allocation, no global state: the caller owns the state struct.
 *
 * With delivered = 1 the bounds apply to the torque the engine's nominal model delivers
 * from the commands let through, T[j+1] = a T[j] + (1 - a) sat(u[j - d]): the command u[k]
 * is bounded by lo <= a T[k+d] + (1 - a) u[k] <= hi (torqueshape.controllers.monitor).
 *
 * Define TS_MONITOR_FLOAT to build in float instead of double.
 */
#ifndef TS_TORQUE_MONITOR_H
#define TS_TORQUE_MONITOR_H

#ifndef TS_MONITOR_MAX_WINDOW
#define TS_MONITOR_MAX_WINDOW 512
#endif
#ifndef TS_MONITOR_MAX_DELAY
#define TS_MONITOR_MAX_DELAY 64
#endif

#ifdef TS_MONITOR_FLOAT
typedef float ts_real;
#else
typedef double ts_real;
#endif

typedef struct {
    ts_real overdelivery_nm;    /* b */
    ts_real withhold_margin_nm; /* m */
    ts_real sustain_band_nm;    /* band */
    ts_real torque_min;         /* what the engine delivers: motoring ... */
    ts_real torque_max;         /* ... full load */
    int window;                 /* n, in [1, TS_MONITOR_MAX_WINDOW] */
    int delivered;              /* 1: bound the modelled delivered torque, 0: the command */
    int delay;                  /* d, the engine's delay [periods], in [0, TS_MONITOR_MAX_DELAY] */
    ts_real lag;                /* a = exp(-T/tau), the engine's lag over one period, [0, 1) */
} ts_monitor_settings;

typedef struct {
    ts_real requests[TS_MONITOR_MAX_WINDOW]; /* the last n requests, a ring */
    int next;                                /* where the next request goes */
    ts_real last;                            /* the last finite request */
    long clamps;                             /* commands clamped or replaced */
    ts_real line[TS_MONITOR_MAX_DELAY];      /* the commands let through, in the delay */
    int line_next;                           /* the oldest of them */
    ts_real delivered;                       /* the modelled delivered torque now [N.m] */
} ts_monitor_state;

/* Start with the window full of the request held before the run; 0, or -1 for a window
 * outside [1, TS_MONITOR_MAX_WINDOW]. */
int ts_monitor_init(const ts_monitor_settings *s, ts_monitor_state *st, ts_real initial);

/* The command that leaves for the engine this period; *clamped is 1 when it was changed. */
ts_real ts_monitor_step(const ts_monitor_settings *s, ts_monitor_state *st, ts_real request,
                        ts_real command, int *clamped);

#endif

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
 * Define TS_MONITOR_FLOAT to build in float instead of double.
 */
#include <math.h>

#ifndef TS_MONITOR_MAX_WINDOW
#define TS_MONITOR_MAX_WINDOW 512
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
} ts_monitor_settings;

typedef struct {
    ts_real requests[TS_MONITOR_MAX_WINDOW]; /* the last n requests, a ring */
    int next;                                /* where the next request goes */
    ts_real last;                            /* the last finite request */
    long clamps;                             /* commands clamped or replaced */
} ts_monitor_state;

/* Start with the window full of the request held before the run; 0, or -1 for a window
 * outside [1, TS_MONITOR_MAX_WINDOW]. */
static ts_real ts_monitor_clip(const ts_monitor_settings *s, ts_real request) {
    if (request < s->torque_min) return s->torque_min;
    if (request > s->torque_max) return s->torque_max;
    return request;
}

int ts_monitor_init(const ts_monitor_settings *s, ts_monitor_state *st, ts_real initial) {
    int i;
    if (s->window < 1 || s->window > TS_MONITOR_MAX_WINDOW) return -1;
    initial = ts_monitor_clip(s, initial);
    for (i = 0; i < s->window; ++i) st->requests[i] = initial;
    st->next = 0;
    st->last = initial;
    st->clamps = 0;
    return 0;
}

/* The command that leaves for the engine this period; *clamped is 1 when it was changed. */
ts_real ts_monitor_step(const ts_monitor_settings *s, ts_monitor_state *st, ts_real request,
                        ts_real command, int *clamped) {
    ts_real top, bottom, hi, lo;
    int i, held;
    request = isfinite(request) ? ts_monitor_clip(s, request) : st->last;
    st->last = request;
    st->requests[st->next] = request;
    st->next = (st->next + 1) % s->window;
    top = bottom = st->requests[0];
    for (i = 1; i < s->window; ++i) {
        if (st->requests[i] > top) top = st->requests[i];
        if (st->requests[i] < bottom) bottom = st->requests[i];
    }
    hi = top + s->overdelivery_nm;
    held = top - bottom <= s->sustain_band_nm;
    lo = bottom - s->withhold_margin_nm;
    *clamped = 0;
    if (!isfinite(command)) {
        *clamped = 1;
        st->clamps += 1;
        return request;
    }
    if (command > hi || (held && command < lo)) {
        *clamped = 1;
        st->clamps += 1;
        return command > hi ? hi : lo;
    }
    return command;
}

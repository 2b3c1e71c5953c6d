/* The torque monitor: the law is in torque_monitor.h. C99, no allocation, no global state. */
#include <math.h>

#include "torque_monitor.h"

static ts_real ts_monitor_clip(const ts_monitor_settings *s, ts_real request) {
    if (request < s->torque_min) return s->torque_min;
    if (request > s->torque_max) return s->torque_max;
    return request;
}

int ts_monitor_init(const ts_monitor_settings *s, ts_monitor_state *st, ts_real initial) {
    int i;
    if (s->window < 1 || s->window > TS_MONITOR_MAX_WINDOW) return -1;
    if (s->delay < 0 || s->delay > TS_MONITOR_MAX_DELAY || !(s->lag >= 0 && s->lag < 1))
        return -1;
    initial = ts_monitor_clip(s, initial);
    for (i = 0; i < s->window; ++i) st->requests[i] = initial;
    for (i = 0; i < s->delay; ++i) st->line[i] = initial;
    st->line_next = 0;
    st->delivered = initial;
    st->next = 0;
    st->last = initial;
    st->clamps = 0;
    return 0;
}

/* The delivered bounds [lo, hi] as bounds on this period's command (the header's law). */
static void ts_monitor_command_bounds(const ts_monitor_settings *s, const ts_monitor_state *st,
                                      ts_real *hi, ts_real *lo, int held) {
    ts_real a = s->lag, ahead = st->delivered;
    int i;
    for (i = 0; i < s->delay; ++i)
        ahead = a * ahead + (1 - a) * ts_monitor_clip(s, st->line[(st->line_next + i) % s->delay]);
    *hi = (*hi - a * ahead) / (1 - a);
    if (held) *lo = (*lo - a * ahead) / (1 - a);
}

/* One period of the engine model: the line's oldest command acts, ``command`` enters. */
static void ts_monitor_advance(const ts_monitor_settings *s, ts_monitor_state *st,
                               ts_real command) {
    ts_real a = s->lag, oldest = s->delay ? st->line[st->line_next] : command;
    st->delivered = a * st->delivered + (1 - a) * ts_monitor_clip(s, oldest);
    if (s->delay) {
        st->line[st->line_next] = command;
        st->line_next = (st->line_next + 1) % s->delay;
    }
}

ts_real ts_monitor_step(const ts_monitor_settings *s, ts_monitor_state *st, ts_real request,
                        ts_real command, int *clamped) {
    ts_real top, bottom, hi, lo, out;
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
    if (s->delivered) ts_monitor_command_bounds(s, st, &hi, &lo, held);
    *clamped = 0;
    if (!isfinite(command)) {  /* the request; in the delivered basis, bounded */
        *clamped = 1;
        st->clamps += 1;
        out = request > hi ? hi : (held && request < lo ? lo : request);
    } else if (command > hi || (held && command < lo)) {
        *clamped = 1;
        st->clamps += 1;
        out = command > hi ? hi : lo;
    } else {
        out = command;
    }
    if (s->delivered) ts_monitor_advance(s, st, out);
    return out;
}

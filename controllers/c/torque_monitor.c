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
    initial = ts_monitor_clip(s, initial);
    for (i = 0; i < s->window; ++i) st->requests[i] = initial;
    st->next = 0;
    st->last = initial;
    st->clamps = 0;
    return 0;
}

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

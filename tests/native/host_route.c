/*
 * host_route.c - host-only harness for tests/test_port_common.py (never built for a board): the
 * routing of outgoing frames and the radio receive queue (firmware/ports/common/frame_route.c),
 * with callbacks that record what they were handed.
 */
#include <string.h>

#include "frame_route.h"

#define LOG_MAX 8192

typedef struct {
    uint8_t serial[LOG_MAX], radio[LOG_MAX];
    size_t serial_len, radio_len;
    uint32_t serial_calls, radio_calls, actions;
    uint32_t tick;
    float u, w;
} sink_t;

static sink_t sink;
static route_out_t route;
static route_rxq_t rxq;

static void append(uint8_t *log, size_t *at, const uint8_t *buf, size_t len)
{
    if (*at + len <= LOG_MAX) {
        memcpy(log + *at, buf, len);
        *at += len;
    }
}

static void on_serial(void *ctx, const uint8_t *buf, size_t len)
{
    sink_t *s = ctx;
    append(s->serial, &s->serial_len, buf, len);
    s->serial_calls++;
}

static void on_radio(void *ctx, const uint8_t *buf, size_t len)
{
    sink_t *s = ctx;
    append(s->radio, &s->radio_len, buf, len);
    s->radio_calls++;
}

static void on_action(void *ctx, uint32_t tick, float u, float w)
{
    sink_t *s = ctx;
    s->actions++;
    s->tick = tick;
    s->u = u;
    s->w = w;
}

/* radio, action: 1 to install that callback */
void host_route_init(int radio, int action)
{
    memset(&sink, 0, sizeof sink);
    memset(&route, 0, sizeof route);
    route.serial = on_serial;
    route.radio = radio ? on_radio : NULL;
    route.action = action ? on_action : NULL;
    route.ctx = &sink;
}

void host_route_write(const uint8_t *wire, size_t len) { route_write(&route, wire, len); }
size_t host_route_serial(uint8_t *out) { memcpy(out, sink.serial, sink.serial_len); return sink.serial_len; }
size_t host_route_radio(uint8_t *out) { memcpy(out, sink.radio, sink.radio_len); return sink.radio_len; }

/* counters: 0 serial calls, 1 radio calls, 2 actions, 3 radio_sent, 4 radio_dropped, 5 tick */
uint32_t host_route_count(int which)
{
    uint32_t v[6];
    v[0] = sink.serial_calls;
    v[1] = sink.radio_calls;
    v[2] = sink.actions;
    v[3] = route.radio_sent;
    v[4] = route.radio_dropped;
    v[5] = sink.tick;
    return (which >= 0 && which < 6) ? v[which] : 0;
}

void host_route_last_action(float *uw) { uw[0] = sink.u; uw[1] = sink.w; }

void host_rxq_init(void) { route_rxq_init(&rxq); }
int host_rxq_push(const uint8_t *data, size_t len) { return route_rxq_push(&rxq, data, len); }
size_t host_rxq_pop(uint8_t *out, size_t cap) { return route_rxq_pop(&rxq, out, cap); }
uint32_t host_rxq_dropped_full(void) { return rxq.dropped_full; }
uint32_t host_rxq_dropped_size(void) { return rxq.dropped_size; }
int host_rxq_slots(void) { return (int)ROUTE_RXQ_SLOTS; }
int host_radio_check(const uint8_t *wire, size_t len) { return route_radio_check(wire, len); }

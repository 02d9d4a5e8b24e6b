/*
 * host_radio_loop.c - host-only harness for tests/test_port_common.py (never built for a board):
 * the shared port loop with a second link, as the esp32 port runs it: serial bytes from a script,
 * radio frames from a route_rxq_t through port_io_t.frame_in and route_radio_check, and the
 * board's answers through route_write to a serial log, a radio log and an action callback.
 */
#include <string.h>

#include "frame_route.h"
#include "port_loop.h"

#define LOG_MAX 8192

static board_t board;
static proto_rx_t rx;
static route_out_t route;
static route_rxq_t q;
static const uint8_t *script;
static size_t script_len, script_at;
static uint32_t clock_ms, rejected, actions;
static float last_uw[2];
static uint8_t serial_log[LOG_MAX], radio_log[LOG_MAX];
static size_t serial_len, radio_len;

static void append(uint8_t *log, size_t *at, const uint8_t *buf, size_t len)
{
    if (*at + len <= LOG_MAX) {
        memcpy(log + *at, buf, len);
        *at += len;
    }
}

static void to_serial(void *ctx, const uint8_t *buf, size_t len) { (void)ctx; append(serial_log, &serial_len, buf, len); }
static void to_radio(void *ctx, const uint8_t *buf, size_t len) { (void)ctx; append(radio_log, &radio_len, buf, len); }

static void on_action(void *ctx, uint32_t tick, float u, float w)
{
    (void)ctx;
    (void)tick;
    actions++;
    last_uw[0] = u;
    last_uw[1] = w;
}

/* The script in chunks of 7 bytes (frames split across reads); then, once the radio queue is
 * drained too, the link is gone and port_loop returns. */
static int rd(void *ctx, uint8_t *buf, size_t cap, uint32_t wait_ms)
{
    size_t n = script_len - script_at;
    (void)ctx;
    (void)wait_ms;
    if (n == 0) {
        return q.count == 0 ? -1 : 0;
    }
    n = n < 7 ? n : 7;
    n = n < cap ? n : cap;
    memcpy(buf, script + script_at, n);
    script_at += n;
    return (int)n;
}

static void wr(void *ctx, const uint8_t *buf, size_t len) { (void)ctx; route_write(&route, buf, len); }
static uint32_t now(void *ctx) { (void)ctx; return clock_ms++; }

/* Radio frames only after the whole script (EPISODE, SENSE) has been read, as on a robot. */
static int frame_in(void *ctx, uint8_t *buf, size_t cap)
{
    (void)ctx;
    while (script_at == script_len) {
        size_t n = route_rxq_pop(&q, buf, cap);
        if (n == 0) {
            return 0;
        }
        if (route_radio_check(buf, n)) {
            return (int)n;
        }
        rejected++;
    }
    return 0;
}

void host_loop_init(void)
{
    route_rxq_init(&q);
    serial_len = radio_len = 0;
    clock_ms = rejected = actions = 0;
}

int host_loop_radio(const uint8_t *data, size_t len) { return route_rxq_push(&q, data, len); }

void host_loop_run(uint32_t id, uint32_t timeout_ms, const uint8_t *serial, size_t len)
{
    port_io_t io;
    script = serial;
    script_len = len;
    script_at = 0;
    board_init(&board, id, timeout_ms);
    proto_rx_init(&rx);
    memset(&route, 0, sizeof route);
    route.serial = to_serial;
    route.radio = to_radio;
    route.action = on_action;
    io.read = rd;
    io.write = wr;
    io.now_ms = now;
    io.frame_in = frame_in;
    io.ctx = NULL;
    port_loop(&board, &rx, &io);
}

size_t host_loop_serial(uint8_t *out) { memcpy(out, serial_log, serial_len); return serial_len; }
size_t host_loop_radio_out(uint8_t *out) { memcpy(out, radio_log, radio_len); return radio_len; }
uint32_t host_loop_rejected(void) { return rejected; }
uint32_t host_loop_actions(void) { return actions; }
uint32_t host_loop_errors(void) { return board.errors; }
void host_loop_uw(float *uw) { uw[0] = last_uw[0]; uw[1] = last_uw[1]; }

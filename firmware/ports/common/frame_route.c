/* frame_route.c - see frame_route.h. */
#include "frame_route.h"

#include <string.h>

static void flush(const route_out_t *r, const uint8_t *from, const uint8_t *to)
{
    if (to > from) {
        r->serial(r->ctx, from, (size_t)(to - from));
    }
}

void route_write(route_out_t *r, const uint8_t *wire, size_t len)
{
    const uint8_t *run = wire; /* start of the serial bytes not yet written */
    size_t start = 0, i;
    proto_frame_t f;
    proto_status_t st;
    for (i = 0; i < len; ++i) {
        size_t n;
        if (wire[i] != 0x00) {
            continue;
        }
        n = i + 1 - start; /* this frame, its delimiter included */
        if (n > 1 && proto_decode(wire + start, n, &f, &st) == PROTO_E_OK) {
            if (f.type == PROTO_T_ACTION && r->action != NULL) {
                r->action(r->ctx, f.u.action.tick, f.u.action.u, f.u.action.w);
            } else if ((f.type == PROTO_T_NEIGHBOUR_MSG || f.type == PROTO_T_SHAPE || f.type == PROTO_T_HANDSHAKE) &&
                       r->radio != NULL) {
                flush(r, run, wire + start);
                run = wire + i + 1;
                if (n <= PROTO_ESPNOW_MAX) {
                    r->radio(r->ctx, wire + start, n);
                    r->radio_sent++;
                } else {
                    r->radio_dropped++;
                }
            }
        }
        start = i + 1;
    }
    flush(r, run, wire + len); /* a tail without a delimiter is passed on as it is */
}

void route_rxq_init(route_rxq_t *q) { memset(q, 0, sizeof *q); }

int route_rxq_push(route_rxq_t *q, const uint8_t *data, size_t len)
{
    uint32_t slot;
    if (len == 0 || len > PROTO_ESPNOW_MAX) {
        q->dropped_size++;
        return 0;
    }
    if (q->count >= ROUTE_RXQ_SLOTS) {
        q->dropped_full++;
        return 0;
    }
    slot = (q->head + q->count) % ROUTE_RXQ_SLOTS;
    memcpy(q->data[slot], data, len);
    q->len[slot] = (uint8_t)len;
    q->count++;
    return 1;
}

size_t route_rxq_pop(route_rxq_t *q, uint8_t *out, size_t cap)
{
    size_t n;
    if (q->count == 0) {
        return 0;
    }
    n = q->len[q->head];
    if (n > cap) {
        n = 0; /* caller's buffer too small: the frame is lost, not truncated */
    } else {
        memcpy(out, q->data[q->head], n);
    }
    q->head = (q->head + 1u) % ROUTE_RXQ_SLOTS;
    q->count--;
    return n;
}

int route_radio_check(const uint8_t *wire, size_t len)
{
    proto_frame_t f;
    proto_status_t st;
    if (len == 0 || len > PROTO_ESPNOW_MAX) {
        return 0;
    }
    return proto_decode(wire, len, &f, &st) == PROTO_E_OK &&
           (f.type == PROTO_T_NEIGHBOUR_MSG || f.type == PROTO_T_SHAPE || f.type == PROTO_T_HANDSHAKE);
}

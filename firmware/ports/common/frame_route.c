/* frame_route.c - see frame_route.h. */
#include "frame_route.h"

#include <string.h>

#include "cobs.h"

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

void route_listen_set(route_listen_t *l, const uint8_t *ids, int n)
{
    int i;
    memset(l->listed, 0, sizeof l->listed);
    for (i = 0; i < n; ++i) {
        l->listed[ids[i] >> 3] |= (uint8_t)(1u << (ids[i] & 7u));
    }
}

/* a radio frame's body (COBS undone, delimiter optional), at least its header: its length, or 0 */
static size_t peek(const uint8_t *wire, size_t len, uint8_t body[PROTO_ESPNOW_MAX])
{
    size_t n = 0;
    if (len > 0 && wire[len - 1] == 0x00) {
        --len; /* the delimiter */
    }
    if (len == 0 || len > PROTO_ESPNOW_MAX || cobs_decode(wire, len, body, PROTO_ESPNOW_MAX, &n) != 0 ||
        n < PROTO_HEADER_LEN) {
        return 0;
    }
    return n;
}

int route_radio_wanted(const route_listen_t *l, const uint8_t *wire, size_t len)
{
    uint8_t body[PROTO_ESPNOW_MAX];
    const size_t n = peek(wire, len, body);
    uint8_t sender;
    if (n == 0) {
        return 0;
    }
    if (body[1] == PROTO_T_SHAPE || body[1] == PROTO_T_HANDSHAKE) {
        return 1;
    }
    if (body[1] != PROTO_T_NEIGHBOUR_MSG || n <= PROTO_HEADER_LEN + PROTO_NEIGHBOUR_MSG_SENDER_OFF) {
        return 0;
    }
    sender = body[PROTO_HEADER_LEN + PROTO_NEIGHBOUR_MSG_SENDER_OFF];
    return (l->listed[sender >> 3] >> (sender & 7u)) & 1u;
}

int route_message_layer(const uint8_t *wire, size_t len)
{
    uint8_t body[PROTO_ESPNOW_MAX];
    const size_t n = peek(wire, len, body);
    if (n == 0 || body[1] != PROTO_T_NEIGHBOUR_MSG || n <= PROTO_HEADER_LEN + PROTO_NEIGHBOUR_MSG_LAYER_OFF) {
        return -1;
    }
    return body[PROTO_HEADER_LEN + PROTO_NEIGHBOUR_MSG_LAYER_OFF] ? 1 : 0;
}

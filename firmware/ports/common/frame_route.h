/*
 * frame_route.h - where a board's outgoing frames go on a port with more than a serial link, and
 * the queue for frames a radio delivers.  Portable C99, no static state, no malloc.
 *
 * Out: route_write() takes what the board wrote (whole wire frames, each ending in 0x00, as
 * port_loop always writes them) and sends NEIGHBOUR_MSG, SHAPE (a formation switch's relay) and
 * HANDSHAKE frames (the slot handshake's chunks, handshake.h) to the radio, one whole wire frame (COBS + 0x00) per radio frame, and everything else (HELLO,
 * ACTION, ERROR) to serial; it hands
 * each ACTION's (tick, u, w) to the motor callback.  With no radio, every byte goes to serial
 * unchanged.  A NEIGHBOUR_MSG longer than one radio frame (PROTO_ESPNOW_MAX) is dropped and
 * counted; at hidden <= 44 (PROTO_MSG_MAX_ELEMS) none is (firmware/PROTOCOL.md).
 *
 * In: a radio callback (another task) pushes each received frame into a route_rxq_t; the main
 * loop pops them and keeps only those route_radio_check() accepts: a valid NEIGHBOUR_MSG, SHAPE or
 * HANDSHAKE.
 * A radio hears anyone, so an EPISODE or SENSE arriving by air is never handed to the board; a SHAPE
 * from the serial console comes in by the serial link like any host frame.  The
 * queue itself takes no lock: a port with two threads serialises push and pop (a spinlock).
 */
#ifndef FRAME_ROUTE_H
#define FRAME_ROUTE_H

#include <stddef.h>
#include <stdint.h>

#include "protocol.h"

typedef struct {
    void (*serial)(void *ctx, const uint8_t *buf, size_t len);
    void (*radio)(void *ctx, const uint8_t *buf, size_t len);     /* NULL: no radio */
    void (*action)(void *ctx, uint32_t tick, float u, float w); /* NULL: no motors */
    void *ctx;
    uint32_t radio_sent;
    uint32_t radio_dropped; /* NEIGHBOUR_MSG frames too long for one radio frame */
} route_out_t;

/* Route wire bytes the board wrote (see above); runs of serial frames go out in one call. */
void route_write(route_out_t *r, const uint8_t *wire, size_t len);

#ifndef ROUTE_RXQ_SLOTS
#define ROUTE_RXQ_SLOTS 8u /* a tick brings at most 2 messages from each of K_MAX neighbours, but the
                              main loop drains the queue every turn */
#endif

typedef struct {
    uint8_t data[ROUTE_RXQ_SLOTS][PROTO_ESPNOW_MAX];
    uint8_t len[ROUTE_RXQ_SLOTS];
    uint32_t head, count;
    uint32_t dropped_full; /* arrived while every slot was taken (the newest is dropped) */
    uint32_t dropped_size; /* empty, or longer than PROTO_ESPNOW_MAX */
} route_rxq_t;

void route_rxq_init(route_rxq_t *q);
/* Copy one received radio frame in: 1 when queued, 0 when dropped (counted). */
int route_rxq_push(route_rxq_t *q, const uint8_t *data, size_t len);
/* The oldest frame into out (cap >= PROTO_ESPNOW_MAX): its length, or 0 when the queue is empty. */
size_t route_rxq_pop(route_rxq_t *q, uint8_t *out, size_t cap);

/* 1 when a radio frame is a valid NEIGHBOUR_MSG, SHAPE or HANDSHAKE (the only frames a board takes
 * from the air). */
int route_radio_check(const uint8_t *wire, size_t len);

/* Robots a board listens to by air: the ids its last SENSE listed (bit id of listed[id / 8]).  On a
 * shared channel a board hears the whole room, and its receive queue (ROUTE_RXQ_SLOTS) would fill
 * with frames it discards anyway while its loop computes; a radio callback keeps only what
 * route_radio_wanted() passes (hil_sim/channel.py models the queue so). */
typedef struct {
    uint8_t listed[(PROTO_TEAM_MAX + 7) / 8];
} route_listen_t;

/* The SENSE list's ids (n of them) become the ones listened to. */
void route_listen_set(route_listen_t *l, const uint8_t *ids, int n);

/* 1 when a radio frame should be queued: a NEIGHBOUR_MSG from a listed sender, or any SHAPE or
 * HANDSHAKE (a relay or the slot handshake: from anyone); 0 otherwise (not a frame, or a sender
 * not listed).  Decodes only the COBS framing, not the CRC (the loop checks that). */
int route_radio_wanted(const route_listen_t *l, const uint8_t *wire, size_t len);

/* The layer (0 or 1) of a NEIGHBOUR_MSG wire frame, -1 for any other frame (its turn on a shared
 * channel is the layer's: ports/common/channel_turns.h). */
int route_message_layer(const uint8_t *wire, size_t len);

#endif /* FRAME_ROUTE_H */

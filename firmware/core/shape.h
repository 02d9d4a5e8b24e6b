/*
 * shape.h - formation switching on one board: the next shape, on its way through the swarm.
 *
 * A SHAPE command (firmware/PROTOCOL.md) names a shape by its epoch (0 is the EPISODE's, each
 * switch one more, compared mod 256), the tick label `at` from which every board holds it, and its
 * points, PROTO_SHAPE_CHUNK to a frame.  It enters the swarm at any board (from a host, or a
 * serial console: sender PROTO_CONSOLE) and spreads by the radio: a board that holds chunks of a
 * shape newer than its own relays one of them each tick (round robin, alongside its layer-0
 * message) until SHAPE_RELAY_TICKS after it switched, so a neighbour that lost a copy hears it
 * again.  A chunk of an older epoch than the newest heard is ignored; a newer epoch replaces an
 * incomplete one.
 *
 * How boards agree on the tick without a global clock: `at` is a tick *label*, and labels are
 * Lamport clocks (board.h): every board's label is raised to the highest sender tick it hears, so
 * neighbours' labels agree to within the radio's delay, and the whole team switches within a
 * tick or two of each other (a board that only completes the shape after `at` switches at once).
 * The host that injects the command picks `at` a lead ahead of its own tick (`swarmform run
 * --switch`: 20 ticks), which the flood must beat: the runtime reports each board's switch tick.
 *
 * What a board holds: the incoming shape's points, 8 B each, never the N x N distance matrix
 * (64 KB of float at N = 128).  sizeof(shape_t) on the RP2040 (arm-none-eabi-gcc -mcpu=cortex-m0plus
 * -O2, the probe of board.h): 2,052 B at the default SHAPE_MAX = PROTO_TEAM_MAX (254), 1,044 B
 * with -DSHAPE_MAX=128; the FE310 image (16 KB of RAM, full) builds -DSHAPE_MAX=24.  At the switch, the placement (placement.h) takes the point of the slot it
 * holds (and of the one a pending swap would revert to); afterwards it learns the points of slots it
 * trades into from the partner's message, as before.
 */
#ifndef SHAPE_H
#define SHAPE_H

#include <stdint.h>

#include "protocol.h"

#ifndef SHAPE_MAX
#define SHAPE_MAX PROTO_TEAM_MAX /* the largest team this board can switch; -DSHAPE_MAX overrides */
#endif
#define SHAPE_CHUNKS ((SHAPE_MAX + PROTO_SHAPE_CHUNK - 1) / PROTO_SHAPE_CHUNK)
#define SHAPE_RELAY_TICKS 30 /* a board keeps relaying a shape this long after it switched */

typedef struct {
    float pt[SHAPE_MAX][2]; /* the incoming shape's points, by slot */
    uint32_t at;            /* its switch label */
    uint32_t relay_until;   /* relaying ends at this label (after the switch) */
    uint32_t have;          /* its chunks held: bit c = slots c * PROTO_SHAPE_CHUNK.. */
    uint8_t n;              /* team size */
    uint8_t epoch;          /* the shape in use */
    uint8_t incoming;       /* the newest epoch heard (== epoch: none incoming) */
    uint8_t next;           /* the chunk relayed next */
    uint8_t relaying;
} shape_t;

typedef enum { SHAPE_IGNORED, SHAPE_TAKEN, SHAPE_BAD_TEAM } shape_take_t;

void shape_init(shape_t *s, uint8_t team_size);

/* A SHAPE frame heard (decoded, so its chunk is well formed): SHAPE_TAKEN when it brought a newer
 * shape or a chunk not held yet, SHAPE_BAD_TEAM for another team size (or one above SHAPE_MAX). */
shape_take_t shape_take(shape_t *s, const proto_shape_t *m);

/* Before the go of a handshake episode (board.h): a chunk of the start shape (epoch 0, from the
 * operator), held in pt like an incoming one; SHAPE_IGNORED for another epoch or a chunk held. */
shape_take_t shape_take_start(shape_t *s, const proto_shape_t *m);

/* Whether every chunk of the shape in pt is held. */
int shape_whole(const shape_t *s);

/* At label t, before the placement's tick: whether the incoming shape is complete and due (then the
 * caller switches the placement to s->pt, and calls shape_switched). */
int shape_due(const shape_t *s, uint32_t t);
void shape_switched(shape_t *s, uint32_t t);

/* The chunk this board relays at label t (filled into out, sender and tick as given): 1, or 0 when
 * it has nothing to relay. */
int shape_relay(shape_t *s, uint32_t t, uint8_t sender, proto_shape_t *out);

#endif /* SHAPE_H */

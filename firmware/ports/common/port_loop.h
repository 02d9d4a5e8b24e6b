/*
 * port_loop.h - the main loop every port runs over its byte link (stdin/stdout, a tty, a UART):
 * send HELLO, then split the incoming bytes into frames, hand each to the board, write what the
 * board answers, and poll its layer deadline.  The port supplies the link and a millisecond clock.
 */
#ifndef PORT_LOOP_H
#define PORT_LOOP_H

#include <stddef.h>
#include <stdint.h>

#include "board.h"

#define PORT_IDLE_WAIT_MS 100u /* the longest read wait when no deadline is pending */

typedef struct {
    /* read up to cap bytes, waiting at most wait_ms for the first; 0 when none came, < 0 when the
     * link is gone (the loop then returns) */
    int (*read)(void *ctx, uint8_t *buf, size_t cap, uint32_t wait_ms);
    void (*write)(void *ctx, const uint8_t *buf, size_t len);
    uint32_t (*now_ms)(void *ctx); /* may wrap */
    /* optional (NULL when the port has one link): the next whole frame from a second link, a radio
     * (COBS bytes, delimiter optional, at most PROTO_ESPNOW_MAX), its length, 0 when none waits;
     * never blocks.  Such frames go to the board like serial ones; the answers go to write. */
    int (*frame_in)(void *ctx, uint8_t *buf, size_t cap);
    void *ctx;
} port_io_t;

/* Runs until io->read reports the link gone. */
void port_loop(board_t *b, proto_rx_t *rx, const port_io_t *io);

#endif /* PORT_LOOP_H */

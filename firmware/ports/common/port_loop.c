/* port_loop.c - see port_loop.h. */
#include "port_loop.h"

void port_loop(board_t *b, proto_rx_t *rx, const port_io_t *io)
{
    uint8_t out[BOARD_OUT_MAX];
    uint8_t in[64];
    uint8_t radio[PROTO_ESPNOW_MAX];
    size_t n = board_hello(b, out, sizeof out);
    io->write(io->ctx, out, n);
    for (;;) {
        int got = io->read(io->ctx, in, sizeof in, board_wait_ms(b, io->now_ms(io->ctx), PORT_IDLE_WAIT_MS));
        int i;
        if (got < 0) {
            return;
        }
        for (i = 0; i < got; ++i) {
            int len = proto_rx_push(rx, in[i]);
            n = 0;
            if (len > 0) {
                n = board_on_frame(b, rx->buf, (size_t)len, io->now_ms(io->ctx), out, sizeof out);
            } else if (len < 0) { /* longer than any frame: dropped at its delimiter */
                n = board_reject(b, PROTO_E_OVERSIZE, 0, PROTO_NO_FIELD, out, sizeof out);
            }
            if (n > 0) {
                io->write(io->ctx, out, n);
            }
        }
        while (io->frame_in != NULL && (got = io->frame_in(io->ctx, radio, sizeof radio)) > 0) {
            n = board_on_frame(b, radio, (size_t)got, io->now_ms(io->ctx), out, sizeof out);
            if (n > 0) {
                io->write(io->ctx, out, n);
            }
        }
        n = board_poll(b, io->now_ms(io->ctx), out, sizeof out);
        if (n > 0) {
            io->write(io->ctx, out, n);
        }
    }
}

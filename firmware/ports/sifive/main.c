/*
 * sifive/main.c - the board core as a bare-metal rv32imc image for qemu-system-riscv32
 * -machine sifive_e (the FE310: RV32IMAC, no FPU; the image is built rv32imc int8 like the
 * ESP32-C3): the port loop over UART0 at 115200 8N1, a millisecond clock from the CLINT's mtime.
 * Start-up is picolibc's crt0 (sifive_e.ld).  Run:
 *   qemu-system-riscv32 -machine sifive_e -nographic -monitor none -serial stdio -kernel image.elf
 */
#include <stdint.h>

#include "port_loop.h"
#include "sifive_e.h"

#ifndef QEMU_BOARD_ID
#define QEMU_BOARD_ID 0x00C3u
#endif
/* An emulated UART moves bytes slowly and unevenly (QEMU hands the guest a few bytes per main-loop
 * turn, as its main loop finds time, and ignores the baud divider), so a layer of messages takes
 * as long as the loaded host machine makes it: the deadline is 5 s here, long enough that no
 * message of a test's exchange arrives after it.  A real board's deadline is computed from its
 * link's rate in ports/common/link_timing.h (spec/link_timing.py: 35 ms for K_MAX int8 messages on
 * UART0 at 921600). */
#ifndef QEMU_LAYER_TIMEOUT_MS
#define QEMU_LAYER_TIMEOUT_MS 5000u
#endif

static board_t board;
static proto_rx_t rx;

static uint32_t now_ms(void *ctx)
{
    uint64_t t = mtime_read();
    (void)ctx;
    /* the low 32 bits of the milliseconds since reset: wraps at 2^32 ms like any uint32 clock */
#if SIFIVE_MTIME_HZ == 32768u
    return (uint32_t)((t * 125u) >> 12); /* t * 1000 / 32768 */
#else
    return (uint32_t)(t / (SIFIVE_MTIME_HZ / 1000u));
#endif
}

static int link_read(void *ctx, uint8_t *buf, size_t cap, uint32_t wait_ms)
{
    uint32_t start = now_ms(ctx);
    size_t n = 0;
    if (cap == 0) {
        return 0;
    }
    while (!uart_read_byte(buf)) {
        if (now_ms(ctx) - start >= wait_ms) {
            return 0;
        }
    }
    for (n = 1; n < cap && uart_read_byte(buf + n); ++n) { /* drain what else the FIFO holds */
    }
    return (int)n;
}

static void link_write(void *ctx, const uint8_t *buf, size_t len)
{
    (void)ctx;
    uart_write(buf, (uint32_t)len);
}

int main(void)
{
    port_io_t io;
    uart_init(115200u);
    board_init(&board, QEMU_BOARD_ID, QEMU_LAYER_TIMEOUT_MS);
    proto_rx_init(&rx);
    io.read = link_read;
    io.write = link_write;
    io.now_ms = now_ms;
    io.frame_in = NULL; /* one link */
    io.ctx = 0;
    port_loop(&board, &rx, &io);
    return 0;
}

/*
 * qemu/main.c - the board core as a bare-metal image for qemu-system-arm -M mps2-an385
 * (Cortex-M3, soft float): the port loop over CMSDK UART0 at 115200 8N1, a millisecond clock
 * from SysTick.  Run:
 *   qemu-system-arm -M mps2-an385 -nographic -monitor none -serial stdio -kernel image.elf
 * (or -serial pty and open the pty it names).
 */
#include <stdint.h>

#include "an385.h"
#include "port_loop.h"

#ifndef QEMU_BOARD_ID
#define QEMU_BOARD_ID 0x00E3u
#endif
/* An emulated UART moves bytes slowly and unevenly (QEMU hands the guest one byte per main-loop
 * turn, as its main loop finds time, and ignores the baud divider), so a layer of messages takes
 * as long as the loaded host machine makes it: the deadline is 5 s here, long enough that no
 * message of a test's exchange arrives after it.  A real board's deadline is computed from its
 * link's rate in ports/common/link_timing.h (spec/link_timing.py: 35 ms for K_MAX int8 messages on
 * UART0 at 921600). */
#ifndef QEMU_LAYER_TIMEOUT_MS
#define QEMU_LAYER_TIMEOUT_MS 5000u
#endif

static volatile uint32_t ms;
static board_t board;
static proto_rx_t rx;

void systick_handler(void);
void systick_handler(void) { ms++; }

static uint32_t now_ms(void *ctx)
{
    (void)ctx;
    return ms;
}

static int link_read(void *ctx, uint8_t *buf, size_t cap, uint32_t wait_ms)
{
    uint32_t start = ms;
    (void)ctx;
    if (cap == 0) {
        return 0;
    }
    while (!uart_read_byte(buf)) {
        if (ms - start >= wait_ms) {
            return 0;
        }
    }
    return 1;
}

static void link_write(void *ctx, const uint8_t *buf, size_t len)
{
    (void)ctx;
    uart_write(buf, (uint32_t)len);
}

int main(void)
{
    port_io_t io;
    SYST_RVR = AN385_CLOCK_HZ / 1000u - 1u;
    SYST_CVR = 0;
    SYST_CSR = 0x7u; /* core clock, interrupt, enable */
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

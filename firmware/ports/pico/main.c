/*
 * pico/main.c - the board core on a Raspberry Pi Pico (RP2040) or Pico 2 (RP2350), Pico SDK 2.x:
 * the shared port loop over USB CDC (default) or UART0 (-DSWARMFORM_LINK_UART; 921600 8N1, an
 * interrupt-filled receive ring), a millisecond clock from the SDK timer, and each ACTION driven
 * to two wheel PWM outputs through ports/common/drive.c.  The baud rate and the layer timeout are
 * ports/common/link_timing.h's (board_config.h).
 *
 * By default the loop runs on core 1 with a stack of its own: a tick's deepest call chain
 * (port_loop's output buffer, a decoded frame, the policy's scratch) needs more than the stack the
 * SDK reserves for core 0 (PICO_STACK_SIZE, 2 KB by default, in the 4 KB SCRATCH_Y bank).  Core 0
 * keeps the USB stack's interrupt and otherwise sleeps.  With -DSWARMFORM_LOOP_ON_CORE0 (CMake
 * SWARMFORM_CORE=0: emulators with one core, or a user who wants core 1) the loop runs on core 0,
 * whose stack then has SCRATCH_Y and the unused SCRATCH_X below it, 8 KB.
 */
#include <stdint.h>

#include "board_config.h"
#include "frame_route.h"
#include "hardware/gpio.h" /* (and through it hardware/irq.h: the UART0 receive interrupt) */
#include "hardware/pwm.h"
#include "drive.h"
#include "pico/stdlib.h"
#include "port_loop.h"
#ifdef SWARMFORM_LINK_UART
#include "hardware/uart.h"
#else
#include "pico/stdio_usb.h"
#endif

#ifndef SWARMFORM_LOOP_ON_CORE0
#include "pico/multicore.h"
#define LOOP_STACK_WORDS 4096u /* 16 KB */
static uint32_t loop_stack[LOOP_STACK_WORDS];
#endif

static board_t board;
static proto_rx_t rx;
static route_out_t route;
static drive_t drive;

static uint32_t now_ms(void *ctx)
{
    (void)ctx;
    return to_ms_since_boot(get_absolute_time());
}

#ifdef SWARMFORM_LINK_UART
/* UART0's receive ring: the interrupt empties the 32-byte RX FIFO into it as bytes come (at 921600
 * the FIFO fills in 0.35 ms, less than a policy stage or the write of one frame), the loop takes
 * from it.  One writer (the IRQ), one reader (the loop), on the same core: free-running indices. */
static uint8_t rx_ring[LINK_UART_RX_RING];
static volatile uint32_t rx_head, rx_tail;
static volatile uint32_t rx_dropped; /* bytes that found the ring full (then a frame fails its CRC) */

static void on_uart0_rx(void)
{
    while (uart_is_readable(uart0)) {
        uint8_t c = (uint8_t)uart_get_hw(uart0)->dr;
        uint32_t h = rx_head;
        if (h - rx_tail < LINK_UART_RX_RING) {
            rx_ring[h & (LINK_UART_RX_RING - 1u)] = c;
            rx_head = h + 1u;
        } else {
            rx_dropped++;
        }
    }
}

static void uart0_rx_irq_init(void) /* on the core that runs the loop: its reads race only the IRQ */
{
    irq_set_exclusive_handler(UART0_IRQ, on_uart0_rx);
    irq_set_enabled(UART0_IRQ, true);
    uart_set_irqs_enabled(uart0, true, false); /* RX (FIFO at its 1/8 level) and RX timeout */
}

static int link_read(void *ctx, uint8_t *buf, size_t cap, uint32_t wait_ms)
{
    absolute_time_t end = make_timeout_time_us((uint64_t)wait_ms * 1000u);
    uint32_t tail = rx_tail;
    size_t n = 0;
    (void)ctx;
    if (cap == 0) {
        return 0;
    }
    while (rx_head == tail) {
        /* UARTFR, not just the ring: a byte the IRQ has not taken yet is no reason to give up the
         * wait (and an emulator reads a run of empty-FIFO polls as "waiting for the host") */
        if (!uart_is_readable(uart0) && time_reached(end)) {
            return 0;
        }
    }
    while (n < cap && rx_head != tail) { /* take what the ring holds, no more waiting */
        buf[n++] = rx_ring[tail & (LINK_UART_RX_RING - 1u)];
        tail++;
    }
    rx_tail = tail;
    return (int)n;
}

static void serial_write(void *ctx, const uint8_t *buf, size_t len)
{
    (void)ctx;
    uart_write_blocking(uart0, buf, len);
}
#else
static int link_read(void *ctx, uint8_t *buf, size_t cap, uint32_t wait_ms)
{
    size_t n = 0;
    int c;
    (void)ctx;
    if (cap == 0) {
        return 0;
    }
    c = getchar_timeout_us(wait_ms * 1000u);
    while (c != PICO_ERROR_TIMEOUT && c >= 0) { /* then whatever else has already arrived */
        buf[n++] = (uint8_t)c;
        if (n == cap) {
            break;
        }
        c = getchar_timeout_us(0);
    }
    return (int)n;
}

static void serial_write(void *ctx, const uint8_t *buf, size_t len)
{
    size_t i;
    (void)ctx;
    for (i = 0; i < len; ++i) {
        putchar_raw(buf[i]); /* raw: a 0x0A inside a frame must not become 0x0D 0x0A */
    }
    stdio_flush();
}
#endif

static void set_wheel(uint pwm_pin, uint dir_pin, const drive_wheel_t *cmd)
{
    gpio_put(dir_pin, cmd->forward);
    pwm_set_chan_level(pwm_gpio_to_slice_num(pwm_pin), pwm_gpio_to_channel(pwm_pin),
                       (uint16_t)(cmd->duty * (float)PWM_WRAP + 0.5f));
}

static void on_action(void *ctx, uint32_t tick, float u, float w)
{
    drive_wheel_t wheels[2];
    (void)ctx;
    (void)tick;
    drive_command(&drive, u, w, wheels);
    set_wheel(LEFT_PWM_PIN, LEFT_DIR_PIN, &wheels[0]);
    set_wheel(RIGHT_PWM_PIN, RIGHT_DIR_PIN, &wheels[1]);
}

static void link_write(void *ctx, const uint8_t *buf, size_t len)
{
    (void)ctx;
    route_write(&route, buf, len); /* all to serial; ACTIONs also to the wheels */
}

static void motor_init(void)
{
    const uint pins[2] = {LEFT_PWM_PIN, RIGHT_PWM_PIN}, dirs[2] = {LEFT_DIR_PIN, RIGHT_DIR_PIN};
    int i;
    for (i = 0; i < 2; ++i) {
        uint slice = pwm_gpio_to_slice_num(pins[i]);
        gpio_set_function(pins[i], GPIO_FUNC_PWM);
        pwm_set_wrap(slice, PWM_WRAP);
        pwm_set_chan_level(slice, pwm_gpio_to_channel(pins[i]), 0);
        pwm_set_enabled(slice, true);
        gpio_init(dirs[i]);
        gpio_set_dir(dirs[i], GPIO_OUT);
        gpio_put(dirs[i], 0);
    }
}

static void run_loop(void)
{
    port_io_t io;
#ifdef SWARMFORM_LINK_UART
    uart0_rx_irq_init();
#endif
    board_init(&board, SWARMFORM_BOARD_ID, SWARMFORM_LAYER_TIMEOUT_MS);
    proto_rx_init(&rx);
    route.serial = serial_write;
    route.radio = NULL; /* no radio on a Pico: neighbour messages travel over the host link */
    route.action = on_action;
    route.ctx = NULL;
    io.read = link_read;
    io.write = link_write;
    io.now_ms = now_ms;
    io.frame_in = NULL;
    io.ctx = NULL;
    port_loop(&board, &rx, &io); /* never returns: a serial link does not close */
}

int main(void)
{
    motor_init();
    if (drive_init(&drive, ROBOT_WHEEL_BASE, ROBOT_WHEEL_RADIUS, ROBOT_WHEEL_OMEGA_MAX, LEFT_DIR_INVERT,
                   RIGHT_DIR_INVERT) != MIXER_OK) {
        for (;;) {
            tight_loop_contents(); /* bad board_config.h geometry: wheels stay off */
        }
    }
#ifdef SWARMFORM_LINK_UART
    uart_init(uart0, LINK_UART_BAUD); /* ports/common/link_timing.h: 921600 */
    gpio_set_function(LINK_UART_TX_PIN, GPIO_FUNC_UART);
    gpio_set_function(LINK_UART_RX_PIN, GPIO_FUNC_UART);
#else
    stdio_usb_init();
    stdio_set_translate_crlf(&stdio_usb, false);
    while (!stdio_usb_connected()) { /* HELLO goes out once, so wait for the host to open the port */
        sleep_ms(10);
    }
#endif
#ifdef SWARMFORM_LOOP_ON_CORE0
    run_loop(); /* one core (an emulator, or core 1 left to the user); the USB IRQ preempts it */
#else
    multicore_launch_core1_with_stack(run_loop, loop_stack, sizeof loop_stack);
    for (;;) {
        sleep_ms(1000); /* core 0: only the USB interrupt (and the SDK's timer) run here */
    }
#endif
}

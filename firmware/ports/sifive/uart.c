/* uart.c - SiFive UART0 (polled) and the CLINT's mtime (see sifive_e.h). */
#include "sifive_e.h"

void uart_init(uint32_t baud)
{
    UART_IE = 0; /* polled: no interrupts */
    UART_DIV = SIFIVE_TLCLK_HZ / baud - 1u;
    UART_TXCTRL = UART_TXCTRL_TXEN; /* one stop bit, watermark 0 */
    UART_RXCTRL = UART_RXCTRL_RXEN;
}

void uart_write(const uint8_t *buf, uint32_t len)
{
    uint32_t i;
    for (i = 0; i < len; ++i) {
        while (UART_TXDATA & UART_TXDATA_FULL) {
        }
        UART_TXDATA = buf[i];
    }
}

int uart_read_byte(uint8_t *byte)
{
    uint32_t r = UART_RXDATA; /* one read: it pops the FIFO */
    if (r & UART_RXDATA_EMPTY) {
        return 0;
    }
    *byte = (uint8_t)r;
    return 1;
}

uint64_t mtime_read(void)
{
    uint32_t hi, lo;
    do { /* the low half may carry into the high half between the two reads */
        hi = CLINT_MTIME_HI;
        lo = CLINT_MTIME_LO;
    } while (CLINT_MTIME_HI != hi);
    return ((uint64_t)hi << 32) | lo;
}

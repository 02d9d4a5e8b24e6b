/* uart.c - CMSDK APB UART0, polled (see an385.h). */
#include "an385.h"

void uart_init(uint32_t baud)
{
    UART_CTRL = 0;
    UART_BAUDDIV = AN385_CLOCK_HZ / baud;
    UART_STATE = UART_STATE_OVERRUNS; /* clear any overrun */
    UART_CTRL = UART_CTRL_TX_EN | UART_CTRL_RX_EN;
}

void uart_write(const uint8_t *buf, uint32_t len)
{
    uint32_t i;
    for (i = 0; i < len; ++i) {
        while (UART_STATE & UART_STATE_TXFULL) {
        }
        UART_DATA = buf[i];
    }
}

int uart_read_byte(uint8_t *byte)
{
    if (!(UART_STATE & UART_STATE_RXFULL)) {
        return 0;
    }
    *byte = (uint8_t)UART_DATA;
    return 1;
}

/*
 * an385.h - the few AN385 / Cortex-M3 registers the image uses.
 * CMSDK APB UART0 (registers as QEMU's hw/char/cmsdk-apb-uart.c models them: a one-byte buffer
 * each way, no FIFO) and SysTick.  The AN385 clocks the core and the APB at 25 MHz.
 */
#ifndef AN385_H
#define AN385_H

#include <stdint.h>

#define AN385_CLOCK_HZ 25000000u

#define REG32(addr) (*(volatile uint32_t *)(addr))

#define UART0_BASE 0x40004000u
#define UART_DATA REG32(UART0_BASE + 0x00u)
#define UART_STATE REG32(UART0_BASE + 0x04u) /* bit 0 TX full, bit 1 RX full, 2/3 overruns (W1C) */
#define UART_CTRL REG32(UART0_BASE + 0x08u)  /* bit 0 TX enable, bit 1 RX enable */
#define UART_BAUDDIV REG32(UART0_BASE + 0x10u) /* >= 16; QEMU ignores smaller values */
#define UART_STATE_TXFULL 0x1u
#define UART_STATE_RXFULL 0x2u
#define UART_STATE_OVERRUNS 0xCu
#define UART_CTRL_TX_EN 0x1u
#define UART_CTRL_RX_EN 0x2u

#define SYST_CSR REG32(0xE000E010u) /* bit 0 enable, bit 1 interrupt, bit 2 core clock */
#define SYST_RVR REG32(0xE000E014u)
#define SYST_CVR REG32(0xE000E018u)

void uart_init(uint32_t baud);
void uart_write(const uint8_t *buf, uint32_t len);
int uart_read_byte(uint8_t *byte); /* 1 when a byte was waiting, else 0; never blocks */

#endif /* AN385_H */

/*
 * sifive_e.h - the few FE310 registers the image uses, as QEMU's -machine sifive_e models them
 * (QEMU 7.2: hw/char/sifive_uart.c, hw/intc/riscv_aclint.c).
 * UART0: txdata (bit 31 "full" on read; QEMU always reads 0, it sends at once), rxdata (bit 31
 * "empty", else the byte in bits 0-7; a read pops the byte from an 8-byte receive FIFO), txctrl /
 * rxctrl (bit 0 enable; txctrl bit 1 two stop bits), div (baud = tlclk / (div + 1); QEMU ignores it).
 * CLINT mtime: a 64-bit up-counter, read as two 32-bit halves.  It counts at 10 MHz in QEMU 7.2's
 * sifive_e (the ACLINT's default timebase; measured: 10,000,000 counts a second of wall time), at
 * the 32.768 kHz always-on clock on a real FE310: -DSIFIVE_MTIME_HZ=32768u there.
 */
#ifndef SIFIVE_E_H
#define SIFIVE_E_H

#include <stdint.h>

#define REG32(addr) (*(volatile uint32_t *)(addr))

#define UART0_BASE 0x10013000u
#define UART_TXDATA REG32(UART0_BASE + 0x00u)
#define UART_RXDATA REG32(UART0_BASE + 0x04u)
#define UART_TXCTRL REG32(UART0_BASE + 0x08u)
#define UART_RXCTRL REG32(UART0_BASE + 0x0Cu)
#define UART_IE REG32(UART0_BASE + 0x10u)
#define UART_DIV REG32(UART0_BASE + 0x18u)
#define UART_TXDATA_FULL 0x80000000u
#define UART_RXDATA_EMPTY 0x80000000u
#define UART_TXCTRL_TXEN 0x1u
#define UART_RXCTRL_RXEN 0x1u

/* the HiFive1's tlclk after reset (hfclk from the 16 MHz crystal would be the same order); only
 * the real chip divides by it */
#ifndef SIFIVE_TLCLK_HZ
#define SIFIVE_TLCLK_HZ 16000000u
#endif

#define CLINT_BASE 0x02000000u
#define CLINT_MTIME_LO REG32(CLINT_BASE + 0xBFF8u)
#define CLINT_MTIME_HI REG32(CLINT_BASE + 0xBFFCu)
#ifndef SIFIVE_MTIME_HZ
#define SIFIVE_MTIME_HZ 10000000u
#endif

void uart_init(uint32_t baud);
void uart_write(const uint8_t *buf, uint32_t len);
int uart_read_byte(uint8_t *byte); /* 1 when a byte was waiting, else 0; never blocks */
uint64_t mtime_read(void);         /* the CLINT's 64-bit mtime, torn-read safe */

#endif /* SIFIVE_E_H */

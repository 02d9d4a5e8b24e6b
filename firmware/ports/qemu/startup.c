/*
 * startup.c - Cortex-M3 start-up for the AN385 image: the vector table (initial stack pointer,
 * reset and the core's exceptions; SysTick drives the millisecond clock), and the reset handler,
 * which copies .data from its load address, zeroes .bss and calls main.
 */
#include <stdint.h>
#include <string.h>

#include "an385.h"

extern uint32_t __data_start, __data_end, __data_load, __bss_start, __bss_end;
extern void __stack_top(void); /* a linker symbol: the end of SRAM, never called */
int main(void);

void reset_handler(void);
void systick_handler(void);

static void default_handler(void)
{
    for (;;) {
    }
}

__attribute__((section(".vectors"), used)) static void (*const vectors[16])(void) = {
    __stack_top,     /* initial SP */
    reset_handler,   /* reset */
    default_handler, /* NMI */
    default_handler, /* HardFault */
    default_handler, /* MemManage */
    default_handler, /* BusFault */
    default_handler, /* UsageFault */
    0, 0, 0, 0,
    default_handler, /* SVCall */
    default_handler, /* DebugMonitor */
    0,
    default_handler, /* PendSV */
    systick_handler, /* SysTick */
};

void reset_handler(void)
{
    memcpy(&__data_start, &__data_load, (size_t)((uint8_t *)&__data_end - (uint8_t *)&__data_start));
    memset(&__bss_start, 0, (size_t)((uint8_t *)&__bss_end - (uint8_t *)&__bss_start));
    main();
    for (;;) {
    }
}

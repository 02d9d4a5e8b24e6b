/* sifive_e.ld - the FE310 memory map as QEMU's -machine sifive_e (not revb) models it, for
 * picolibc's picolibc.ld and crt0 (which set sp and gp, copy .data, zero .bss and call main):
 *   mask ROM 0x00001000 (QEMU's reset vector: lui t0, 0x20400; jr t0)
 *   QSPI0 XIP flash 0x20000000 (512 MB window; the HiFive1 keeps its bootloader below 0x20400000),
 *     the image from 0x20400000: .init with _start first, then .text, .rodata and .data's load copy
 *   DTIM 0x80000000, 16 KB (QEMU refuses any other -m): .data, .bss, then the stack, which grows
 *     down from the top; picolibc.ld's .stack section makes the link fail if __stack_size does not
 *     fit beside .data and .bss */
__flash = 0x20400000;
__flash_size = 0x00C00000; /* to the end of the HiFive1's 16 MB part */
__ram = 0x80000000;
__ram_size = 0x4000;
__stack_size = DEFINED(__stack_size) ? __stack_size : 0x15C0; /* 5.4 KB: the int8 board measured 5,096 B deep (tests/test_rv32_port.py, protocol v3), leaving the rest of the 16 KB to .bss */

INCLUDE picolibc.ld

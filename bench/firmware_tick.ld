/* bench/firmware.py: flash at 0x10000000, RAM at 0x20000000 (the emulator maps both). */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x10000000, LENGTH = 2M
    RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 256K
}
SECTIONS
{
    .text : { *(.text*) *(.rodata*) *(.srodata*) } > FLASH
    .data : { *(.data*) *(.sdata*) *(.tdata*) } > RAM AT > FLASH
    .bss (NOLOAD) : { *(.bss*) *(.sbss*) *(.tbss*) *(COMMON) } > RAM
}

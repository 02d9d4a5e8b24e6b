"""The boards the toolchain builds for: memory, FPU, cross compiler and flags, size tool.

Budgets are datasheet SRAM / the usual module flash:
  RP2040 264 KB RAM / 2 MB flash (Cortex-M0+, no FPU)     RP2350 520 KB / 4 MB (Cortex-M33, FPU)
  ESP32  520 KB / 4 MB (Xtensa LX6, FPU)                   ESP32-C3 400 KB / 4 MB (RISC-V rv32imc, no FPU)
"""

from __future__ import annotations

from dataclasses import dataclass

KB = 1024


@dataclass(frozen=True)
class Target:
    name: str
    ram: int
    flash: int
    fpu: bool
    cc: str | None  # cross compiler (None: the host's gcc)
    flags: tuple[str, ...]
    size_tool: str = "size"


TARGETS = {
    "host": Target("host", 0, 0, True, None, ("-Os",)),
    "rp2040": Target("rp2040", 264 * KB, 2048 * KB, False, "arm-none-eabi-gcc",
                     ("-mcpu=cortex-m0plus", "-mthumb", "-Os"), "arm-none-eabi-size"),
    "rp2350": Target("rp2350", 520 * KB, 4096 * KB, True, "arm-none-eabi-gcc",
                     ("-mcpu=cortex-m33", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv5-sp-d16", "-Os"),
                     "arm-none-eabi-size"),
    "esp32": Target("esp32", 520 * KB, 4096 * KB, True, "xtensa-esp32-elf-gcc", ("-mlongcalls", "-Os"),
                    "xtensa-esp32-elf-size"),
    "esp32c3": Target("esp32c3", 400 * KB, 4096 * KB, False, "riscv64-unknown-elf-gcc",
                      ("--specs=picolibc.specs", "-march=rv32imc", "-mabi=ilp32", "-Os"),
                     "riscv64-unknown-elf-size"),
}

# What `swarmform firmware build --target` takes (toolchain/firmware_build.py): the ports' programs and
# images, the portable core as a static library for these TARGETS boards, and the Pico SDK apps.
LIB_TARGETS = ("rp2040", "rp2350", "esp32c3")
SDK_TARGETS = ("pico", "pico2")  # whole board images through the vendor SDK (toolchain/pico_build.py)
BUILD_TARGETS = ("host", "qemu-m3", "qemu-rv32", *LIB_TARGETS, *SDK_TARGETS)

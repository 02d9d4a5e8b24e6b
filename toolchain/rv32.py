"""Build firmware/ports/sifive: the board core + one exported policy + the shared port loop as a
bare-metal rv32imc image for `qemu-system-riscv32 -machine sifive_e` (the ESP32-C3's ISA and
flags, toolchain/targets.py TARGETS["esp32c3"]; int8 is the scheme a core without an FPU runs).

Start-up and the link come from picolibc (`--specs=picolibc.specs`, `--crt0=minimal`: sp, gp,
.data copied, .bss zeroed, main) with firmware/ports/sifive/sifive_e.ld giving picolibc.ld the
sifive_e memory map.  Cached like every port build (spec/build_cache.py compile_cached).
"""

from __future__ import annotations

import re
from pathlib import Path

from swarmform.spec.build_cache import compile_cached
from swarmform.spec.errors import InputError

from .host import CORE, PORTS, STRICT, board_sources
from .targets import TARGETS

SIFIVE = PORTS / "sifive"
# the FE310's 16 KB DTIM holds a message cache of K_MAX + 1 senders, not the default K_MAX + 4 (a real
# ESP32-C3 has 400 KB and the default); teams up to 18 still never evict (firmware/core/board.h).
# Likewise it holds an incoming shape of 8 points (64 B; firmware/core/shape.h), not 254: formation
# switching on this image takes teams of up to 8 (the DTIM is full: 24 B to spare).
SIFIVE_FLAGS = [*TARGETS["esp32c3"].flags, "-ffunction-sections", "-fdata-sections", *STRICT,
                "-DBOARD_CACHE=17", "-DSHAPE_MAX=24", "-DHANDSHAKE_TEAM_MAX=24"]
SIFIVE_LINK = ("--crt0=minimal", f"-T{SIFIVE / 'sifive_e.ld'}", "-Wl,--gc-sections", "-lm")


def build_sifive_port(export_dir: Path, cc: str = "riscv64-unknown-elf-gcc") -> Path:
    """firmware/ports/sifive as an ELF image for qemu-system-riscv32 -machine sifive_e."""
    export_dir = Path(export_dir)
    scheme = re.search(r'#define POLICY_SCHEME_NAME "(\w+)"', (export_dir / "policy_model.h").read_text())
    if scheme is None or scheme.group(1) != "int8":
        raise InputError(f"{export_dir}: a {scheme.group(1) if scheme else 'unknown'} export; the sifive_e "
                         "image is int8 only (its 16 KB DTIM holds an int8 board_t and the stack, "
                         "not a float one); export with --quant int8")
    src = [SIFIVE / "main.c", SIFIVE / "uart.c", *board_sources(export_dir)]
    return compile_cached(cc, SIFIVE_FLAGS, src, [CORE, PORTS / "common", SIFIVE, export_dir], "image.elf",
                          SIFIVE_LINK, (SIFIVE / "sifive_e.ld",))

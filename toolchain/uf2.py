"""UF2, the drag-and-drop image format of the Pico's BOOTSEL drive: one home for its constants and
its writer (`swarmform flash` reads images with them too).

A UF2 file is 512-byte blocks, each carrying up to 476 bytes (here always 256: the RP2040 boot ROM
writes flash a 256-byte page at a time and only accepts that) for one flash address, the block's
number and the file's block count, and the chip family it is for:

  0  magic0 0x0A324655      4  magic1 0x9E5D5157     8  flags (0x2000: family id present)
  12 target address         16 payload bytes          20 block number      24 number of blocks
  28 family id              32 payload (476 bytes, zero padded)            508 magic end 0x0AB16F30
"""

from __future__ import annotations

import struct

MAGIC0, MAGIC1, MAGIC_END = 0x0A324655, 0x9E5D5157, 0x0AB16F30
FLAG_NOT_MAIN_FLASH, FLAG_FAMILY = 0x1, 0x2000
BLOCK, PAYLOAD_MAX, PAGE = 512, 476, 256
FAMILIES = {  # board -> {family id: what}; the first of each is the one a build for it writes
    "rp2040": {0xE48BFF56: "RP2040"},
    "rp2350": {0xE48BFF59: "RP2350 Arm-S", 0xE48BFF5A: "RP2350 RISC-V", 0xE48BFF57: "absolute"},
}
FLASH_BASE = 0x10000000  # XIP flash of the RP2040 and RP2350: where a .bin of a flash build starts
_HEAD = struct.Struct("<8I")


def write(image: bytes, family: int, base: int = FLASH_BASE) -> bytes:
    """The UF2 of a flat binary that starts at `base`, in 256-byte pages (the last one zero padded)."""
    if not image:
        raise ValueError("an empty image has no UF2")
    pages = [image[i:i + PAGE] for i in range(0, len(image), PAGE)]
    out = bytearray()
    for n, page in enumerate(pages):
        head = _HEAD.pack(MAGIC0, MAGIC1, FLAG_FAMILY, base + n * PAGE, PAGE, n, len(pages), family)
        data = page.ljust(PAGE, b"\x00").ljust(PAYLOAD_MAX, b"\x00")
        out += head + data + struct.pack("<I", MAGIC_END)
    return bytes(out)


def blocks(data: bytes) -> list[dict]:
    """Each block's header fields (magic errors raise ValueError naming the block)."""
    if not data or len(data) % BLOCK:
        raise ValueError(f"{len(data)} bytes is not a whole number of {BLOCK}-byte UF2 blocks")
    out = []
    for i in range(len(data) // BLOCK):
        b = data[i * BLOCK:(i + 1) * BLOCK]
        m0, m1, flags, addr, size, no, count, family = _HEAD.unpack_from(b)
        end = int.from_bytes(b[508:512], "little")
        if (m0, m1) != (MAGIC0, MAGIC1) or end != MAGIC_END:
            raise ValueError(f"block {i} has bad UF2 magic (start 0x{m0:08X} 0x{m1:08X}, end 0x{end:08X})")
        out.append({"flags": flags, "addr": addr, "size": size, "block": no, "count": count,
                    "family": family, "payload": b[32:32 + size]})
    return out

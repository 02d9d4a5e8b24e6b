"""The toolchain room's command-line options: `firmware build` and `flash`.  The target and board
choices are the toolchain's own lists (targets.py, flash.py); nothing heavy is imported, since
`swarmform` builds its parser from this module on every call.
"""

from __future__ import annotations

from .flash import BOARDS
from .targets import BUILD_TARGETS


def add_firmware_build_arguments(p) -> None:
    p.add_argument("--target", required=True, choices=BUILD_TARGETS,
                   help="host/qemu-m3/qemu-rv32: the port program/image; rp2040/rp2350/esp32c3: a static "
                        "library of the core; pico/pico2: the Pico SDK app (.elf, .bin, .uf2)")
    p.add_argument("--policy", required=True, help="a `swarmform export` folder")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--link", default=None, choices=["usb", "uart"],
                   help="pico/pico2: the host link, USB CDC or UART0 on GP0/GP1 (default usb)")
    p.add_argument("--sdk", default=None,
                   help="pico/pico2: a Pico SDK folder or pico-sdk .tar.gz (default PICO_SDK_PATH, "
                        "else pico-sdk-*.tar.gz in $SWARMFORM_DEPS: point the build at your SDK with "
                        "--sdk, PICO_SDK_PATH or SWARMFORM_DEPS)")
    p.add_argument("--core", type=int, default=None, choices=[0, 1],
                   help="pico/pico2: the core the port loop runs on (default 1; 0 for one-core emulators)")


def add_flash_arguments(p) -> None:
    p.add_argument("--board", required=True, choices=BOARDS)
    p.add_argument("--port", default=None,
                   help="serial port (ESP32: required), or a Pico's mounted BOOTSEL drive folder")
    p.add_argument("--image", required=True, help=".bin, ESP-IDF build folder, or .uf2")
    p.add_argument("--baud", type=int, default=460800, help="esptool baud rate (default 460800)")
    p.add_argument("--offset", default=None, help="ESP32: flash offset (default: 0x10000 app, 0x0 merged)")
    p.add_argument("--dry-run", action="store_true", help="print the commands/copies; run nothing")

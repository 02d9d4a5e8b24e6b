"""The esp32 port's app (firmware/ports/esp32/main/main.c) checked against the real ESP-IDF headers.

No Xtensa compiler, ESP-IDF toolchain or libraries are on this machine, so nothing links: the app is
compiled for the ESP32-C3's ISA (riscv64-unknown-elf-gcc -march=rv32imc_zicsr_zifencei -mabi=ilp32,
picolibc) with -fsyntax-only -Wall -Wextra -Werror against the ESP-IDF headers (an
esp-idf-v*-headers.tar.gz in $SWARMFORM_DEPS: headers, Kconfig and CMake files, extracted once into
the build cache).  Its sdkconfig.h is made by ESP-IDF's own generator (kconfgen, PyPI's
esp-idf-kconfig) from the IDF Kconfig tree, the app's Kconfig.projbuild, its sdkconfig.defaults and
one menuconfig variant's choices (with IDF 5.5's picolibc, the C library this compiler has).  What
the headers' macros and types need of the app is checked; what IDF's code does with it is not, and
the classic ESP32 (Xtensa) is not checked at all.  tests/test_esp32_check.py runs every variant.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from swarmform.firmware import PORTS, ROOT
from swarmform.spec.build_cache import build_root
from swarmform.spec.errors import InputError

from .pico_build import deps_folders, extract_once

CC = "riscv64-unknown-elf-gcc"
# menuconfig's choices beyond the app's sdkconfig.defaults: the host link, ESP-NOW, the channel preset
VARIANTS = {
    "uart0 espnow-1m": ["CONFIG_SWARMFORM_CHANNEL_ESPNOW_1M=y"],
    "uart0 espnow-6m": ["CONFIG_SWARMFORM_CHANNEL_ESPNOW_6M=y"],
    "usb-jtag espnow-24m": ["CONFIG_SWARMFORM_LINK_USB_JTAG=y", "CONFIG_SWARMFORM_CHANNEL_ESPNOW_24M=y",
                            "CONFIG_SWARMFORM_ESPNOW_CHANNEL=6"],
    "uart0 no radio": ["CONFIG_SWARMFORM_ESPNOW=n"],
}
_SKIP = ("esp32s", "esp32h", "esp32p", "esp32c2", "esp32c5", "esp32c6", "xtensa", "/esp32/", "linux",
         "Kernel-SMP")


def find_idf_headers() -> Path:
    """The ESP-IDF headers' components folder; InputError naming where it looked."""
    tarballs = sorted(t for d in deps_folders() if d.is_dir() for t in d.glob("esp-idf-v*-headers.tar.gz"))
    if not tarballs:
        raise InputError("no ESP-IDF headers: put esp-idf-v*-headers.tar.gz in $SWARMFORM_DEPS")
    found = list(extract_once(tarballs[-1], "esp-idf-headers").glob("*/components"))
    if len(found) != 1:
        raise InputError(f"{tarballs[-1]}: holds no single ESP-IDF components folder")
    return found[0]


def include_dirs(components: Path) -> list[Path]:
    """The esp32c3's include folders: every component's, FreeRTOS's port and config for RISC-V."""
    own = [components / p for p in ("newlib/platform_include", "soc/esp32c3/register",
                                    "freertos/config/include", "freertos/config/include/freertos",
                                    "freertos/config/riscv/include",
                                    "freertos/FreeRTOS-Kernel/include/freertos",
                                    "freertos/FreeRTOS-Kernel/portable/riscv/include/freertos")]
    rest = sorted(p for p in components.rglob("include") if p.is_dir() and not any(s in str(p) for s in _SKIP)
                  and p != components / "freertos" / "config" / "include")
    return own + rest


def sdkconfig(components: Path, choices: list[str], out: Path) -> Path:
    """sdkconfig.h for the esp32c3 by kconfgen: the IDF Kconfig tree with every component's Kconfig
    and Kconfig.projbuild (the app's included), the app's sdkconfig.defaults, then `choices`."""
    idf = components.parent
    out.mkdir(parents=True, exist_ok=True)
    app = PORTS / "esp32"
    (out / "kconfigs.in").write_text("".join(f'source "{k}"\n' for k in sorted(components.glob("*/Kconfig"))))
    projbuild = [*sorted(components.glob("*/Kconfig.projbuild")), app / "main" / "Kconfig.projbuild"]
    (out / "kconfigs_projbuild.in").write_text("".join(f'source "{k}"\n' for k in projbuild))
    (out / "choices.defaults").write_text("".join(f"{c}\n" for c in ["CONFIG_LIBC_PICOLIBC=y", *choices]))
    version = idf.name.removeprefix("esp-idf-v").removesuffix("-headers")
    env = {**os.environ, "IDF_PATH": str(idf), "IDF_TARGET": "esp32c3", "IDF_VERSION": version,
           "IDF_INIT_VERSION": version, "IDF_ENV_FPGA": "", "IDF_TOOLCHAIN": "gcc",
           "COMPONENT_KCONFIGS_SOURCE_FILE": str(out / "kconfigs.in"),
           "COMPONENT_KCONFIGS_PROJBUILD_SOURCE_FILE": str(out / "kconfigs_projbuild.in")}
    header = out / "sdkconfig.h"
    cmd = [sys.executable, "-m", "kconfgen", "--kconfig", str(idf / "Kconfig"), "--defaults",
           str(app / "sdkconfig.defaults"), "--defaults", str(out / "choices.defaults"), "--output", "header",
           str(header)]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    if res.returncode != 0:
        raise InputError(f"kconfgen could not make {header}:\n{res.stderr[-2000:]}")
    return header


def check(export_dir: Path, choices: list[str], source: Path | None = None) -> subprocess.CompletedProcess:
    """Compile main.c (or `source`) for one configuration; the finished process (returncode, stderr)."""
    components = find_idf_headers()
    tag = "-".join(c.removeprefix("CONFIG_SWARMFORM_").lower().replace("=", "") for c in choices)
    cfg_dir = build_root() / "esp32-check" / tag
    sdkconfig(components, choices, cfg_dir)
    preset = [f"-DSWARMFORM_CHANNEL_{c.split('SWARMFORM_CHANNEL_')[1].split('=')[0]}" for c in choices
              if c.startswith("CONFIG_SWARMFORM_CHANNEL_") and c.endswith("=y")]
    main = PORTS / "esp32" / "main"
    cmd = [CC, "--specs=picolibc.specs", "-march=rv32imc_zicsr_zifencei", "-mabi=ilp32", "-std=gnu11",
           "-fsyntax-only", "-Wall", "-Wextra", "-Werror", *preset, f"-I{cfg_dir}", f"-I{main}",
           f"-I{ROOT / 'core'}", f"-I{PORTS / 'common'}", f"-I{export_dir}",
           *(a for d in include_dirs(components) for a in ("-isystem", str(d))),
           str(source or main / "main.c")]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)

"""The esp32 port's app (firmware/ports/esp32/main/main.c) checked against the real ESP-IDF headers.

No Xtensa compiler, ESP-IDF toolchain or libraries are on this machine, so nothing links: the app is
compiled for the ESP32-C3's ISA (riscv64-unknown-elf-gcc -march=rv32imc_zicsr -mabi=ilp32, picolibc)
with -fsyntax-only -Wall -Wextra -Werror against the ESP-IDF headers (an esp-idf-v*-headers.tar.gz in
$SWARMFORM_DEPS, extracted once into the build cache), with an sdkconfig.h written here for each
configuration: what the headers' macros and types need of the app is checked, what IDF's code does
with it is not.  tests/test_esp32_check.py runs every menuconfig variant of the port.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

from swarmform.firmware import PORTS, ROOT
from swarmform.spec.build_cache import build_root
from swarmform.spec.errors import InputError

from .pico_build import deps_folders, extract_once

CC = "riscv64-unknown-elf-gcc"
# what an esp32c3 sdkconfig.h gives the headers the app includes (IDF 5.5 menuconfig defaults)
BASE = dict(
    IDF_TARGET_ESP32C3=1, IDF_TARGET='"esp32c3"', IDF_TARGET_ARCH_RISCV=1, FREERTOS_HZ=1000,
    ESP_SYSTEM_SINGLE_CORE_MODE=1, FREERTOS_UNICORE=1, FREERTOS_NUMBER_OF_CORES=1,
    FREERTOS_MAX_TASK_NAME_LEN=16, FREERTOS_TASK_NOTIFICATION_ARRAY_ENTRIES=1, LOG_MAXIMUM_LEVEL=3,
    LOG_DEFAULT_LEVEL=3, ESP_WIFI_ENABLED=1, SOC_WIFI_SUPPORTED=1, ESP_WIFI_STATIC_RX_BUFFER_NUM=10,
    ESP_WIFI_DYNAMIC_RX_BUFFER_NUM=32, ESP_WIFI_TX_BUFFER_TYPE=1, ESP_WIFI_STATIC_TX_BUFFER_NUM=0,
    ESP_WIFI_DYNAMIC_TX_BUFFER_NUM=32, ESP_WIFI_CACHE_TX_BUFFER_NUM=0, ESP_WIFI_CSI_ENABLED=0,
    ESP_WIFI_AMPDU_RX_ENABLED=1, ESP_WIFI_AMPDU_TX_ENABLED=1, ESP_WIFI_AMSDU_TX_ENABLED=0,
    ESP_WIFI_NVS_ENABLED=1, ESP_WIFI_TX_BA_WIN=6, ESP_WIFI_RX_BA_WIN=6, ESP_WIFI_MGMT_SBUF_NUM=32,
    ESP_WIFI_ENABLE_WPA3_SAE=1, ESP_WIFI_ESPNOW_MAX_ENCRYPT_NUM=7, ESP_WIFI_DYNAMIC_RX_MGMT_BUF=0,
    ESP_WIFI_RX_MGMT_BUF_NUM_DEF=5, ESP_WIFI_STA_DISCONNECTED_PM_ENABLE=1, ESP_WIFI_TX_HETB_QUEUE_NUM=3,
    # the port's own (main/Kconfig.projbuild)
    SWARMFORM_BOARD_ID=1, SWARMFORM_LAYER_TIMEOUT_MS=39, SWARMFORM_LEFT_PWM_GPIO=2,
    SWARMFORM_RIGHT_PWM_GPIO=3, SWARMFORM_LEFT_DIR_GPIO=4, SWARMFORM_RIGHT_DIR_GPIO=5)
# menuconfig's choices: the host link, ESP-NOW on or off, the radio channel preset
VARIANTS = {
    "uart0 espnow-1m": {"SWARMFORM_LINK_UART0": 1, "SWARMFORM_ESPNOW": 1, "SWARMFORM_ESPNOW_CHANNEL": 1,
                        "SWARMFORM_CHANNEL_ESPNOW_1M": 1},
    "uart0 espnow-6m": {"SWARMFORM_LINK_UART0": 1, "SWARMFORM_ESPNOW": 1, "SWARMFORM_ESPNOW_CHANNEL": 1,
                        "SWARMFORM_CHANNEL_ESPNOW_6M": 1},
    "usb-jtag espnow-24m": {"SWARMFORM_LINK_USB_JTAG": 1, "SWARMFORM_ESPNOW": 1,
                            "SWARMFORM_ESPNOW_CHANNEL": 6, "SWARMFORM_CHANNEL_ESPNOW_24M": 1},
    "uart0 no radio": {"SWARMFORM_LINK_UART0": 1},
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


def check(export_dir: Path, variant: dict, source: Path | None = None) -> subprocess.CompletedProcess:
    """Compile main.c (or `source`) for one configuration; the finished process (returncode, stderr)."""
    components = find_idf_headers()
    cfg_dir = build_root() / "esp32-check" / "_".join(f"{k}{v}" for k, v in sorted(variant.items()))[:120]
    cfg_dir.mkdir(parents=True, exist_ok=True)
    cfg = {**BASE, **variant}
    (cfg_dir / "sdkconfig.h").write_text("".join(f"#define CONFIG_{k} {v}\n" for k, v in cfg.items()))
    preset = [f"-DSWARMFORM_CHANNEL_{k.split('SWARMFORM_CHANNEL_')[1]}" for k in variant
              if k.startswith("SWARMFORM_CHANNEL_")]
    main = PORTS / "esp32" / "main"
    cmd = [CC, "--specs=picolibc.specs", "-march=rv32imc_zicsr", "-mabi=ilp32", "-std=gnu11", "-fsyntax-only",
           "-Wall", "-Wextra", "-Werror", *preset, f"-I{cfg_dir}", f"-I{main}", f"-I{ROOT / 'core'}",
           f"-I{PORTS / 'common'}", f"-I{export_dir}",
           *(a for d in include_dirs(components) for a in ("-isystem", str(d))),
           str(source or main / "main.c")]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)

"""`swarmform firmware build --target pico|pico2`: the Pico SDK app of firmware/ports/pico, built by
the SDK's own CMake, with the UF2 written here (picotool is not needed: PICO_NO_PICOTOOL=1).

The SDK comes from --sdk (a checkout, or a pico-sdk-*.tar.gz extracted once into the build cache),
else PICO_SDK_PATH, else a pico-sdk-*.tar.gz in SWARMFORM_DEPS or in a `shared/deps` folder beside
the checkout (where the project's development machines keep it).  Outputs in --out:
swarmform_pico.elf, .bin, .uf2 (the chip's family id, 256-byte pages at 0x10000000) and
build/ (the CMake tree, reused by the next build into the same --out).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tarfile
from pathlib import Path

from swarmform.firmware import PORTS, ROOT
from swarmform.spec.build_cache import build_failed, build_root
from swarmform.spec.errors import InputError

from . import manifest, uf2

PICO_TARGETS = {"pico": ("rp2040", "RP2040"), "pico2": ("rp2350", "RP2350")}  # target -> (board, chip)
LINKS = ("usb", "uart")
APP = "swarmform_pico"


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        raise InputError(f"{name} not found on PATH: the Pico SDK build needs it "
                         "(apt-get install cmake gcc-arm-none-eabi libnewlib-arm-none-eabi)")
    return path


def extract_once(tarball: Path, kind: str) -> Path:
    """A tarball's contents, extracted once into the build cache under `kind` (keyed by its bytes)."""
    key = hashlib.sha256(tarball.read_bytes()).hexdigest()[:16]
    dest = build_root() / kind / key
    done = dest / ".extracted"
    if not done.is_file():
        tmp = dest.with_name(dest.name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        with tarfile.open(tarball) as tar:
            try:
                tar.extractall(tmp, filter="data")  # no links out of the folder, no device files
            except TypeError:  # Python before 3.10.12 / 3.11.4 has no filter argument
                tar.extractall(tmp)
        shutil.rmtree(dest, ignore_errors=True)
        os.replace(tmp, dest)
        done.write_text(str(tarball) + "\n")
    return dest


def _extract(tarball: Path) -> Path:
    """The SDK folder of a tarball, extracted once into the build cache."""
    dest = extract_once(tarball, "pico-sdk")
    found = [p.parent.parent for p in dest.glob("*/external/pico_sdk_import.cmake")]
    if len(found) != 1:
        raise InputError(f"{tarball}: holds no single Pico SDK folder (external/pico_sdk_import.cmake)")
    return found[0]


def deps_folders() -> list[Path]:
    """Where inputs no registry offers are looked for (the Pico SDK tarball, the RP2040 boot ROM):
    $SWARMFORM_DEPS, then ../shared/deps beside a checkout."""
    places = [Path(os.environ["SWARMFORM_DEPS"])] if os.environ.get("SWARMFORM_DEPS") else []
    places.append(ROOT.parent.parent / "shared" / "deps")
    return places


def _tarballs() -> list[Path]:
    return sorted(t for d in deps_folders() if d.is_dir() for t in d.glob("pico-sdk-*.tar.gz"))


def find_sdk(sdk: str | Path | None = None) -> Path:
    """The Pico SDK folder to build with (see the module docstring for the order); InputError naming
    what was tried when there is none."""
    if sdk:
        p = Path(sdk)
        if p.is_file() and p.name.endswith((".tar.gz", ".tgz")):
            return _extract(p)
        if (p / "external" / "pico_sdk_import.cmake").is_file():
            return p
        raise InputError(f"--sdk {sdk}: not a Pico SDK folder (no external/pico_sdk_import.cmake) "
                         "nor a pico-sdk .tar.gz")
    env = os.environ.get("PICO_SDK_PATH")
    if env:
        if not (Path(env) / "external" / "pico_sdk_import.cmake").is_file():
            raise InputError(f"PICO_SDK_PATH={env}: not a Pico SDK folder "
                             "(no external/pico_sdk_import.cmake)")
        return Path(env)
    found = _tarballs()
    if found:
        return _extract(found[-1])
    raise InputError("no Pico SDK: pass --sdk DIR|pico-sdk.tar.gz, set PICO_SDK_PATH, or put "
                     "pico-sdk-*.tar.gz in $SWARMFORM_DEPS")


def _run(cmd: list[str], log: Path) -> str:
    """cmd, or BuildFailed with the first error lines (CMake and make print them to both streams)
    and the whole output in `log`."""
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise build_failed(cmd, res.stdout + res.stderr, log)
    return res.stdout


def build_pico(target: str, policy: Path, out: Path, link: str = "usb", sdk: str | Path | None = None,
               core: int = 1, layer_timeout_ms: int | None = None,
               copy_to_ram: bool = False) -> dict[str, Path]:
    """Configure and build the pico port for `target` (pico | pico2); {"elf", "bin", "uf2"} paths.
    copy_to_ram: the SDK's copy_to_ram binary type (the image runs from SRAM, not through XIP)."""
    if target not in PICO_TARGETS:
        raise InputError(f"--target {target}: one of {', '.join(PICO_TARGETS)}")
    if link not in LINKS:
        raise InputError(f"--link {link}: one of {', '.join(LINKS)}")
    if core not in (0, 1):
        raise InputError(f"--core {core}: 0 or 1")
    policy, out = Path(policy).resolve(), Path(out).resolve()
    manifest.read(policy)
    missing = [n for n in manifest.C_FILES if not (policy / n).is_file()]
    if missing:
        raise InputError(f"--policy {policy}: not a `swarmform export` folder (no {', '.join(missing)})")
    cmake, sdk_dir = _tool("cmake"), find_sdk(sdk)
    _tool("arm-none-eabi-gcc")
    tree = out / "build"
    defs = {"PICO_SDK_PATH": sdk_dir, "PICO_BOARD": target, "SWARMFORM_POLICY": policy,
            "SWARMFORM_LINK": link, "SWARMFORM_CORE": core, "PICO_NO_PICOTOOL": 1,
            "SWARMFORM_LAYER_TIMEOUT_MS": "" if layer_timeout_ms is None else int(layer_timeout_ms),
            "SWARMFORM_COPY_TO_RAM": "ON" if copy_to_ram else "OFF"}
    tree.mkdir(parents=True, exist_ok=True)
    _run([cmake, "-S", str(PORTS / "pico"), "-B", str(tree), *(f"-D{k}={v}" for k, v in defs.items())],
         tree / "configure.log")
    _run([cmake, "--build", str(tree), "-j", str(os.cpu_count() or 1)], tree / "build.log")
    paths = {}
    for ext in ("elf", "bin"):
        src = tree / f"{APP}.{ext}"
        if not src.is_file():
            raise RuntimeError(f"the Pico SDK build made no {src}")
        paths[ext] = out / src.name
        shutil.copy2(src, paths[ext])
    board = PICO_TARGETS[target][0]
    family = next(iter(uf2.FAMILIES[board]))
    paths["uf2"] = out / f"{APP}.uf2"
    paths["uf2"].write_bytes(uf2.write(paths["bin"].read_bytes(), family))
    return paths

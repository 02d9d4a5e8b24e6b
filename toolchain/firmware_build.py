"""`swarmform firmware build`: the board core + one exported policy, built for a target.

  host     firmware/ports/host as a POSIX program (gcc)               -> swarmform-board
  qemu-m3  firmware/ports/qemu as an mps2-an385 image (Cortex-M3)     -> image.elf
  qemu-rv32 firmware/ports/sifive as a sifive_e image (rv32imc, int8)  -> image.elf
  rp2040 / rp2350 / esp32c3: the portable core + policy as a static library (the Pico SDK and
           ESP-IDF projects link it; the SDKs are not on this machine)  -> libswarmform.a
Compiler flags come from toolchain/host.py (host, qemu), toolchain/rv32.py (qemu-rv32) and
toolchain/targets.py TARGETS (boards); sizes from the matching `size` tool.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

from swarmform.spec.build_cache import build_failed
from swarmform.spec.errors import InputError

from . import host, manifest, rv32
from .targets import BUILD_TARGETS, LIB_TARGETS, SDK_TARGETS, TARGETS

# the portable core: everything but the port (no I/O, no clock)
LIB_FLAGS = ("-ffunction-sections", "-fdata-sections")


def _tool(name: str, target: str) -> str:
    path = shutil.which(name)
    if path is None:
        raise InputError(f"{name} not found on PATH: building --target {target} needs it")
    return path


def toolchain(target: str) -> tuple[str, str, str | None]:
    """(compiler, size tool, archiver or None) of a build target; InputError when one is missing."""
    if target == "host":
        return host.gcc(), _tool("size", target), None
    if target == "qemu-m3":
        return _tool("arm-none-eabi-gcc", target), _tool("arm-none-eabi-size", target), None
    if target == "qemu-rv32":
        return _tool("riscv64-unknown-elf-gcc", target), _tool("riscv64-unknown-elf-size", target), None
    t = TARGETS[target]
    assert t.cc is not None
    ar = re.sub(r"gcc$", "ar", t.cc)
    return _tool(t.cc, target), _tool(t.size_tool, target), _tool(ar, target)


def check_policy(policy: Path) -> Path:
    policy = Path(policy)
    missing = [n for n in manifest.C_FILES if not (policy / n).is_file()]
    if missing:
        raise InputError(f"--policy {policy}: not a `swarmform export` folder (no {', '.join(missing)})")
    return policy


def lib_flags(target: str) -> list[str]:
    """Compiler flags of a board target's static library (footprint TARGETS + the strict set)."""
    return [*host.STRICT, *TARGETS[target].flags, *LIB_FLAGS]


def lib_sources(policy: Path) -> list[Path]:
    return [*(host.CORE / n for n in host.BOARD_CORE), host.CORE / "mixer.c", *host.nn_sources(),
            Path(policy) / "policy_model.c"]


def _run(cmd: list[str], log: Path | None = None) -> str:
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise build_failed(cmd, res.stderr, log or Path(cmd[-1]).with_suffix(".log"))
    return res.stdout


def build_static_lib(target: str, policy: Path, out: Path) -> Path:
    cc, _, ar = toolchain(target)
    assert ar is not None
    obj_dir = Path(out) / "obj"
    obj_dir.mkdir(parents=True, exist_ok=True)
    objs = []
    for src in lib_sources(policy):
        obj = obj_dir / f"{src.stem}.o"
        _run([cc, *lib_flags(target), f"-I{host.CORE}", f"-I{policy}", "-c", str(src), "-o", str(obj)])
        objs.append(obj)
    lib = Path(out) / "libswarmform.a"
    lib.unlink(missing_ok=True)
    _run([ar, "rcs", str(lib), *map(str, objs)])
    return lib


def sizes(size_tool: str, artifact: Path) -> list[dict]:
    """Berkeley `size` rows (text, data, bss) per object of the artifact, and a total row."""
    rows = []
    for line in _run([size_tool, "-B", str(artifact)]).splitlines()[1:]:
        f = line.split()
        if len(f) >= 6:
            name = Path(f[5]).name.split(" ")[0]
            rows.append({"name": name, "text": int(f[0]), "data": int(f[1]), "bss": int(f[2])})
    if len(rows) > 1:
        rows.append({"name": "total", **{k: sum(r[k] for r in rows) for k in ("text", "data", "bss")}})
    return rows


def build(target: str, policy: Path, out: Path, **sdk_options) -> tuple[Path, list[dict]]:
    """Build one target into `out`; (artifact, size rows).  sdk_options (link, sdk, core) go to
    the SDK targets' build."""
    if target not in BUILD_TARGETS:
        raise InputError(f"--target {target}: one of {', '.join(BUILD_TARGETS)}")
    policy = check_policy(policy)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if target in SDK_TARGETS:
        from .pico_build import build_pico

        paths = build_pico(target, policy, out, **sdk_options)
        return paths["uf2"], sizes(_tool("arm-none-eabi-size", target), paths["elf"])
    cc, size_tool, _ = toolchain(target)
    if target in LIB_TARGETS:
        art = build_static_lib(target, policy, out)
    else:
        if target == "host":
            built = host.build_host_port(policy)
        elif target == "qemu-rv32":
            built = rv32.build_sifive_port(policy, cc)
        else:
            built = host.build_qemu_port(policy, cc)
        art = out / built.name
        shutil.copy2(built, art)
    return art, sizes(size_tool, art)


def format_table(target: str, artifact: Path, rows: list[dict]) -> str:
    lines = [f"{target}: {artifact}", f"{'object':<24} {'text':>8} {'data':>8} {'bss':>8}"]
    lines += [f"{r['name']:<24} {r['text']:>8} {r['data']:>8} {r['bss']:>8}" for r in rows]
    return "\n".join(lines)


def cmd_firmware(args) -> int:
    opts = {k: getattr(args, k) for k in ("link", "sdk", "core") if getattr(args, k, None) is not None}
    art, rows = build(args.target, Path(args.policy), Path(args.out), **opts)
    print(format_table(args.target, art, rows))
    return 0

"""The board-side core files beside the policy (protocol, COBS, CRC, observation builder, mixer)
build -std=c99 -Werror -pedantic with the host gcc and each board's cross compiler, keep no
static state, and include nothing beyond the freestanding-friendly headers."""

from __future__ import annotations

import re
import subprocess

import pytest

from swarmform.export.footprint import _kind, _sections
from swarmform.toolchain.host import CORE, STRICT
from swarmform.toolchain.targets import TARGETS

FILES = ("protocol.c", "cobs.c", "crc16.c", "obs.c", "placement.c", "shape.c", "safety.c", "mixer.c",
         "board.c", "policy_io.c")
ALLOWED_INCLUDES = {"stdint.h", "stddef.h", "string.h", "math.h"}


@pytest.mark.toolchain
@pytest.mark.parametrize("target,scheme,compiler,size_tool", [
    ("host", "f32", "gcc", "size"), ("rp2040", "int8", "arm-none-eabi-gcc", "arm-none-eabi-size"),
    ("rp2350", "f32", "arm-none-eabi-gcc", "arm-none-eabi-size"),
    ("esp32c3", "int8", "riscv64-unknown-elf-gcc", "riscv64-unknown-elf-size")])
def test_core_builds_strict_without_static_state(n10_export, tmp_path, target, scheme, compiler, size_tool):
    from tools import require

    cc = require(compiler)
    require(size_tool)
    policy_dir = n10_export(scheme)
    flags = [*STRICT, *TARGETS[target].flags, f"-I{CORE}", f"-I{policy_dir}"]
    for name in FILES:
        obj = tmp_path / f"{name}.o"
        res = subprocess.run([cc, *flags, "-c", str(CORE / name), "-o", str(obj)], capture_output=True,
                             text=True)
        assert res.returncode == 0, f"{compiler} {name}:\n{res.stderr}"
        sections = _sections(size_tool, obj)
        static = {s: n for s, n in sections.items() if _kind(s) in ("data", "bss") and n}
        assert not static, f"{name} keeps static state on {target}: {static}"
        assert any(_kind(s) == "text" and n for s, n in sections.items())


def test_core_includes_only_portable_headers():
    for name in (*FILES, *(f.replace(".c", ".h") for f in FILES), "policy.h"):
        if not (CORE / name).is_file():  # policy_io.c implements half of policy.h
            continue
        text = (CORE / name).read_text()
        system = set(re.findall(r"#include <([^>]+)>", text))
        assert system <= ALLOWED_INCLUDES, f"{name} includes {system - ALLOWED_INCLUDES}"
        assert not re.search(r"\b(malloc|calloc|free|printf)\s*\(", text), name


def test_the_board_state_machine_is_scheme_free():
    """board.c reaches the policy only through policy.h's scheme-free door; the scheme lives in
    policy.c and policy_io.c."""
    text = (CORE / "board.c").read_text()
    assert "POLICY_SCHEME" not in text and "POLICY_Q_" not in text
    assert "policy_msg_in" in text and "policy_node_in" in text

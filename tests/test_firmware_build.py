"""`swarmform firmware build` for every target from the exported reference n10 weights (conftest.py)."""

from __future__ import annotations

import pytest
from tools import require

from swarmform.cli import main

TOOLS = {"host": ("gcc", "size"), "qemu-m3": ("arm-none-eabi-gcc", "arm-none-eabi-size"),
         "rp2040": ("arm-none-eabi-gcc", "arm-none-eabi-ar", "arm-none-eabi-size"),
         "rp2350": ("arm-none-eabi-gcc", "arm-none-eabi-ar", "arm-none-eabi-size"),
         "esp32c3": ("riscv64-unknown-elf-gcc", "riscv64-unknown-elf-ar", "riscv64-unknown-elf-size"),
         "qemu-rv32": ("riscv64-unknown-elf-gcc", "riscv64-unknown-elf-size")}
SCHEME = {"host": "int8", "qemu-m3": "int8", "rp2040": "int8", "rp2350": "f32", "esp32c3": "w8a32",
          "qemu-rv32": "int8"}


@pytest.mark.parametrize("target", list(TOOLS))
def test_builds_and_prints_sizes(target, n10_export, tmp_path, capsys):
    for tool in TOOLS[target]:
        require(tool)
    policy = n10_export(SCHEME[target])
    capsys.readouterr()  # the export's own report
    assert main(["firmware", "build", "--target", target, "--policy", str(policy),
                 "--out", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"{target}: ")
    assert lines[1].split() == ["object", "text", "data", "bss"]
    last = lines[-1].split()  # the image, or the library's total row
    assert int(last[1]) > 0
    assert any(tmp_path.glob("*.a" if target in ("rp2040", "rp2350", "esp32c3") else "*"))


def test_bad_policy_dir_is_input_error(tmp_path, capsys):
    assert main(["firmware", "build", "--target", "host", "--policy", str(tmp_path / "nope"),
                 "--out", str(tmp_path / "out")]) == 2
    assert "policy_model.h" in capsys.readouterr().err


def test_missing_compiler_is_input_error(tmp_path, capsys, monkeypatch, n10_export):
    monkeypatch.setenv("PATH", str(tmp_path))
    assert main(["firmware", "build", "--target", "rp2040", "--policy", str(n10_export("int8")),
                 "--out", str(tmp_path / "out")]) == 2
    assert "arm-none-eabi-gcc" in capsys.readouterr().err

"""toolchain/pico_build.py and toolchain/uf2.py: the Pico SDK app built by the SDK's CMake, its UF2
written here and accepted by `swarmform flash`; the SDK found as documented, or an error naming
what was tried.

The SDK is no Debian or PyPI package: the build test runs where one can be found (--sdk,
PICO_SDK_PATH, or a pico-sdk-*.tar.gz in $SWARMFORM_DEPS or ../shared/deps) and is skipped where
none is (a user's clone), but fails under SWARMFORM_REQUIRE_TOOLCHAINS on a machine that names its
deps folder (tools.require_dep; .ci/run sets SWARMFORM_DEPS when one exists); cmake and
arm-none-eabi-gcc are required as usual."""

from __future__ import annotations

import pytest

from swarmform.spec.errors import InputError
from swarmform.toolchain import flash, pico_build, uf2


def _drive(tmp_path, board_id: str):
    d = tmp_path / board_id
    d.mkdir()
    (d / "INFO_UF2.TXT").write_text(f"UF2 Bootloader v3.0\nBoard-ID: {board_id}\n")
    return d


def test_uf2_pages_carry_the_image_and_the_family(tmp_path):
    image = bytes(range(256)) * 3 + b"\x7f" * 10  # three full pages and a short one
    data = uf2.write(image, 0xE48BFF56)
    blocks = uf2.blocks(data)
    assert [b["block"] for b in blocks] == [0, 1, 2, 3] and {b["count"] for b in blocks} == {4}
    assert [b["addr"] for b in blocks] == [0x10000000 + 256 * i for i in range(4)]
    assert b"".join(b["payload"] for b in blocks)[:len(image)] == image
    assert blocks[-1]["payload"][10:] == bytes(246)  # the last page zero padded
    path = tmp_path / "app.uf2"
    path.write_bytes(data)
    flash.check_uf2(path, "rp2040")
    with pytest.raises(flash.FlashError, match="not for --board rp2350"):
        flash.check_uf2(path, "rp2350")
    with pytest.raises(ValueError):
        uf2.write(b"", 0xE48BFF56)


def test_a_missing_sdk_is_named(tmp_path, monkeypatch):
    with pytest.raises(InputError, match="--sdk .*not a Pico SDK"):
        pico_build.find_sdk(tmp_path)
    monkeypatch.setenv("PICO_SDK_PATH", str(tmp_path))
    with pytest.raises(InputError, match="PICO_SDK_PATH=.*not a Pico SDK"):
        pico_build.find_sdk()
    monkeypatch.delenv("PICO_SDK_PATH")
    monkeypatch.setenv("SWARMFORM_DEPS", str(tmp_path))
    monkeypatch.setattr(pico_build, "_tarballs", lambda: [])
    with pytest.raises(InputError, match="no Pico SDK"):
        pico_build.find_sdk()


def test_bad_options_are_refused_before_building(tmp_path, n10_export):
    with pytest.raises(InputError, match="--link"):
        pico_build.build_pico("pico", n10_export("int8"), tmp_path, link="spi")
    with pytest.raises(InputError, match="--target"):
        pico_build.build_pico("pico3", n10_export("int8"), tmp_path)
    with pytest.raises(InputError, match="manifest.json"):
        pico_build.build_pico("pico", tmp_path, tmp_path / "out")


def _sdk_or_skip():
    from tools import require, require_dep

    require("cmake")
    require("arm-none-eabi-gcc")
    return require_dep(pico_build.find_sdk, "Pico SDK")


@pytest.mark.toolchain
@pytest.mark.slow
@pytest.mark.parametrize("target,link,core,scheme", [("pico", "uart", 0, "int8"), ("pico", "usb", 1, "int8"),
                                                     ("pico2", "uart", 1, "f32")])
def test_the_sdk_app_builds_and_flashes(tmp_path, n10_export, target, link, core, scheme):
    sdk = _sdk_or_skip()
    from swarmform.toolchain.firmware_build import build

    art, rows = build(target, n10_export(scheme), tmp_path / "pico", link=link, sdk=sdk, core=core)
    assert art.name == "swarmform_pico.uf2" and (tmp_path / "pico" / "swarmform_pico.elf").is_file()
    text, bss = rows[0]["text"], rows[0]["bss"]
    assert 20_000 < text < 256 * 1024 and bss < 64 * 1024  # the core, the policy and the SDK's stdlib
    image = (tmp_path / "pico" / "swarmform_pico.bin").read_bytes()
    blocks = uf2.blocks(art.read_bytes())
    assert b"".join(b["payload"] for b in blocks)[:len(image)] == image
    board = pico_build.PICO_TARGETS[target][0]
    drive = _drive(tmp_path, {"rp2040": "RPI-RP2", "rp2350": "RP2350"}[board])
    steps = flash.plan(board, art, str(drive), 0, None, True)  # what `swarmform flash --dry-run` runs
    assert steps and str(art) in steps[0].line()

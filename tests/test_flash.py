"""`swarmform flash`: image checks, board checks, exact dry-run commands, the UF2 drive copy, errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from tools import HANG_GUARD_S

from swarmform.cli import main
from swarmform.toolchain import flash
from swarmform.toolchain.flash import FlashError

PY = sys.executable


# --- image builders ---------------------------------------------------------------------------


def esp_image(chip_id: int, app: bool = True, size: int = 256) -> bytes:
    """A minimal ESP image: 8-byte header, 16-byte extended header, one segment header, payload."""
    hdr = bytes([0xE9, 1, 2, 0x20]) + (0x40080000).to_bytes(4, "little")
    ext = bytes([0xEE, 0, 0, 0]) + chip_id.to_bytes(2, "little") + bytes(10)
    seg = (0x3F400020).to_bytes(4, "little") + (size - 32).to_bytes(4, "little")
    body = bytearray(size - 32)
    if app:
        body[0:4] = (0xABCD5432).to_bytes(4, "little")  # esp_app_desc_t.magic_word
    return hdr + ext + seg + bytes(body)


def uf2(families: list[int], flags: int = 0x2000, bad_end: bool = False) -> bytes:
    out = b""
    for i, fam in enumerate(families):
        blk = bytearray(512)
        for off, val in ((0, 0x0A324655), (4, 0x9E5D5157), (8, flags), (12, 0x10000000 + 256 * i),
                         (16, 256), (20, i), (24, len(families)), (28, fam),
                         (508, 0xDEADBEEF if bad_end else 0x0AB16F30)):
            blk[off:off + 4] = val.to_bytes(4, "little")
        out += bytes(blk)
    return out


def write(p: Path, data: bytes) -> Path:
    p.write_bytes(data)
    return p


def drive(root: Path, name: str, board_id: str) -> Path:
    d = root / name
    d.mkdir(parents=True)
    (d / "INFO_UF2.TXT").write_text(f"UF2 Bootloader v3.0\nModel: Raspberry Pi RP2\nBoard-ID: {board_id}\n")
    (d / "INDEX.HTM").write_text("<html></html>")
    return d


def dry(capsys, *argv: str) -> list[str]:
    assert main(["flash", *argv, "--dry-run"]) == 0
    return capsys.readouterr().out.splitlines()


# --- ESP image checks -------------------------------------------------------------------------


def test_esp_image_kind_and_chip_id(tmp_path):
    assert flash.esp_image_kind(write(tmp_path / "a.bin", esp_image(0)), "esp32") == "app"
    assert flash.esp_image_kind(write(tmp_path / "c.bin", esp_image(5)), "esp32c3") == "app"
    # C3 merged image: the bootloader (no app descriptor) at 0x0
    assert flash.esp_image_kind(write(tmp_path / "m.bin", esp_image(5, app=False)), "esp32c3") == "merged"
    # ESP32 merged image: 0xFF up to the bootloader at 0x1000
    merged = b"\xff" * 0x1000 + esp_image(0, app=False)
    assert flash.esp_image_kind(write(tmp_path / "m32.bin", merged), "esp32") == "merged"
    with pytest.raises(FlashError, match=r"m32\.bin: header chip_id \(bytes 4108-4109\) is 0x0000"):
        flash.esp_image_kind(tmp_path / "m32.bin", "esp32c3")


def test_esp_image_wrong_chip_is_refused_naming_file_and_field(tmp_path):
    img = write(tmp_path / "app.bin", esp_image(0))
    with pytest.raises(FlashError) as e:
        flash.esp_image_kind(img, "esp32c3")
    assert str(img) in str(e.value) and "chip_id (bytes 12-13) is 0x0000 (esp32)" in str(e.value)
    assert "needs 0x0005" in str(e.value)


def test_esp_image_bad_magic_and_short(tmp_path):
    bad = bytearray(esp_image(0))
    bad[0] = 0x7F
    with pytest.raises(FlashError, match=r"bad\.bin: first byte 0x7F is not the ESP image magic 0xE9"):
        flash.esp_image_kind(write(tmp_path / "bad.bin", bytes(bad)), "esp32")
    with pytest.raises(FlashError, match="too short"):
        flash.esp_image_kind(write(tmp_path / "tiny.bin", b"\xe9\x01"), "esp32")
    with pytest.raises(FlashError, match="is not the ESP image magic"):
        flash.esp_image_kind(write(tmp_path / "x.uf2", uf2([0xE48BFF56])), "esp32")


# --- ESP dry runs (exact argv) ----------------------------------------------------------------


V5_OPTS = ["--before", "default-reset", "--after", "hard-reset", "write-flash", "-z",
           "--flash-mode", "dio", "--flash-freq", "40m", "--flash-size", "detect"]
V4_OPTS = ["--before", "default_reset", "--after", "hard_reset", "write_flash", "-z",
           "--flash_mode", "dio", "--flash_freq", "40m", "--flash_size", "detect"]


@pytest.mark.parametrize("board,chip_id", [("esp32", 0), ("esp32c3", 5)])
def test_esp_dry_run_app_image(capsys, tmp_path, board, chip_id):
    img = write(tmp_path / "swarmform.bin", esp_image(chip_id))
    lines = dry(capsys, "--board", board, "--port", "/dev/ttyUSB9", "--image", str(img))
    v5 = flash.esptool_v5()
    opts = V5_OPTS if v5 else V4_OPTS
    assert [line.split() for line in lines] == [
        [PY, "-m", "esptool", "--port", "/dev/ttyUSB9", "--baud", "460800", "read-mac" if v5 else "read_mac"],
        [PY, "-m", "esptool", "--chip", board, "--port", "/dev/ttyUSB9", "--baud", "460800", *opts,
         "0x10000", str(img)],
    ]


def test_esp_argv_both_spellings_and_offsets(tmp_path):
    app = write(tmp_path / "app.bin", esp_image(5))
    merged = write(tmp_path / "merged.bin", esp_image(5, app=False))
    for v5, opts in ((True, V5_OPTS), (False, V4_OPTS)):
        probe, w = flash.plan("esp32c3", app, "/dev/ttyACM0", 921600, None, dry_run=True, v5=v5)
        assert probe.probe == "esp32c3"
        assert list(w.argv) == [PY, "-m", "esptool", "--chip", "esp32c3", "--port", "/dev/ttyACM0",
                                "--baud", "921600", *opts, "0x10000", str(app)]
    _, w = flash.plan("esp32c3", merged, "/dev/ttyACM0", dry_run=True, v5=True)
    assert list(w.argv[-2:]) == ["0x0", str(merged)]
    _, w = flash.plan("esp32c3", app, "/dev/ttyACM0", offset=0x20000, dry_run=True, v5=True)
    assert list(w.argv[-2:]) == ["0x20000", str(app)]


def test_esp_offset_override_through_cli(capsys, tmp_path):
    img = write(tmp_path / "app.bin", esp_image(0))
    lines = dry(capsys, "--board", "esp32", "--port", "/dev/ttyUSB0", "--image", str(img),
                "--offset", "0x8000")
    assert lines[-1].split()[-2:] == ["0x8000", str(img)]


def idf_build(root: Path, chip: str = "esp32c3", chip_id: int = 5) -> Path:
    b = root / "build"
    (b / "bootloader").mkdir(parents=True)
    (b / "partition_table").mkdir()
    write(b / "bootloader" / "bootloader.bin", esp_image(chip_id, app=False))
    write(b / "partition_table" / "partition-table.bin", b"\xaa\x50" + bytes(3070))
    write(b / "swarmform.bin", esp_image(chip_id))
    # the shape ESP-IDF writes (build/flasher_args.json)
    doc = {
        "write_flash_args": ["--flash_mode", "dio", "--flash_size", "2MB", "--flash_freq", "80m"],
        "flash_settings": {"flash_mode": "dio", "flash_size": "2MB", "flash_freq": "80m"},
        "flash_files": {"0x0": "bootloader/bootloader.bin", "0x10000": "swarmform.bin",
                        "0x8000": "partition_table/partition-table.bin"},
        "bootloader": {"offset": "0x0", "file": "bootloader/bootloader.bin", "encrypted": "false"},
        "app": {"offset": "0x10000", "file": "swarmform.bin", "encrypted": "false"},
        "partition-table": {"offset": "0x8000", "file": "partition_table/partition-table.bin",
                            "encrypted": "false"},
        "extra_esptool_args": {"after": "hard_reset", "before": "default_reset", "stub": True, "chip": chip},
    }
    (b / "flasher_args.json").write_text(json.dumps(doc, indent=4))
    return b


def test_idf_build_folder(tmp_path):
    b = idf_build(tmp_path)
    _, w = flash.plan("esp32c3", b, "/dev/ttyACM0", dry_run=True, v5=True)
    assert list(w.argv) == [
        PY, "-m", "esptool", "--chip", "esp32c3", "--port", "/dev/ttyACM0", "--baud", "460800",
        "--before", "default-reset", "--after", "hard-reset", "write-flash", "-z",
        "--flash-mode", "dio", "--flash-size", "2MB", "--flash-freq", "80m",
        "0x0", str(b / "bootloader/bootloader.bin"), "0x8000", str(b / "partition_table/partition-table.bin"),
        "0x10000", str(b / "swarmform.bin")]
    with pytest.raises(FlashError, match=r"flasher_args\.json: extra_esptool_args\.chip is 'esp32c3'"):
        flash.plan("esp32", b, "/dev/ttyUSB0", dry_run=True)
    with pytest.raises(FlashError, match="--offset does not apply"):
        flash.plan("esp32c3", b, "/dev/ttyACM0", offset=0, dry_run=True)


def test_idf_build_folder_checks_its_images(tmp_path):
    b = idf_build(tmp_path)
    write(b / "swarmform.bin", esp_image(0))  # an ESP32 app in a C3 build
    with pytest.raises(FlashError, match=r"swarmform\.bin: header chip_id"):
        flash.plan("esp32c3", b, "/dev/ttyACM0", dry_run=True)
    (b / "swarmform.bin").unlink()
    with pytest.raises(FlashError, match=r"swarmform\.bin does not exist \(named in .*flasher_args\.json\)"):
        flash.plan("esp32c3", b, "/dev/ttyACM0", dry_run=True)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FlashError, match="no flasher_args.json"):
        flash.plan("esp32c3", empty, "/dev/ttyACM0", dry_run=True)


# --- the chip probe, on esptool's real output -------------------------------------------------

V5_ESP32 = """esptool v5.1.0
Connected to ESP32 on /dev/ttyUSB0:
Chip type:          ESP32-D0WD-V3 (revision v3.1)
Features:           Wi-Fi, BT, Dual Core + LP Core, 240MHz, Vref calibration in eFuse, Coding Scheme None
Crystal frequency:  40MHz
MAC:                a0:b7:65:12:34:56

Stub flasher running.

MAC:                a0:b7:65:12:34:56

Hard resetting via RTS pin...
"""

V4_ESP32C3 = """esptool.py v4.7.0
Serial port /dev/ttyACM0
Connecting...
Detecting chip type... ESP32-C3
Chip is ESP32-C3 (QFN32) (revision v0.4)
Features: WiFi, BLE, Embedded Flash 4MB (XMC)
Crystal is 40MHz
MAC: 34:85:18:01:23:45
Uploading stub...
Running stub...
Stub running...
MAC: 34:85:18:01:23:45
Hard resetting via RTS pin...
"""

V4_ESP32 = """esptool.py v4.8.1
Serial port /dev/ttyUSB0
Connecting....
Detecting chip type... Unsupported detection protocol, switching and trying again...
Connecting....
Detecting chip type... ESP32
Chip is ESP32-D0WD-V3 (revision v3.0)
Features: WiFi, BT, Dual Core, 240MHz, VRef calibration in efuse, Coding Scheme None
Crystal is 40MHz
MAC: 24:0a:c4:00:11:22
"""

NO_BOARD = """esptool v5.6.0
Serial port /dev/ttyUSB0:
Connecting......................................

A fatal error occurred: Failed to connect to Espressif device: No serial data received.
"""


def test_parse_chip_from_real_output():
    assert flash.parse_chip(V5_ESP32) == "ESP32"
    # only the description lines: the variant name still says which chip
    assert flash.parse_chip("Chip is ESP32-D0WD-V3 (revision v3.0)\n") == "ESP32"
    assert flash.parse_chip("Chip type:          ESP32-C3 (QFN32) (revision v0.4)\n") == "ESP32-C3"
    assert flash.parse_chip(V4_ESP32C3) == "ESP32-C3"
    assert flash.parse_chip(V4_ESP32) == "ESP32"
    assert flash.parse_chip(NO_BOARD) is None


def test_check_chip_refuses_the_wrong_chip():
    flash.check_chip(V5_ESP32, "esp32", "/dev/ttyUSB0")
    flash.check_chip(V4_ESP32C3, "esp32c3", "/dev/ttyACM0")
    with pytest.raises(FlashError, match=r"/dev/ttyUSB0: the connected chip is ESP32, not esp32c3"):
        flash.check_chip(V5_ESP32, "esp32c3", "/dev/ttyUSB0")
    with pytest.raises(FlashError, match="connected chip is ESP32, not esp32c3"):
        flash.check_chip(V4_ESP32, "esp32c3", "/dev/ttyUSB0")
    with pytest.raises(FlashError, match="ESP32-C3, not esp32"):
        flash.check_chip(V4_ESP32C3, "esp32", "/dev/ttyACM0")
    with pytest.raises(FlashError, match="did not report a chip type.*No serial data received"):
        flash.check_chip(NO_BOARD, "esp32", "/dev/ttyUSB0")


def test_installed_esptool_accepts_the_planned_argv(tmp_path):
    """Real esptool parses our write and probe commands and gets as far as opening the (missing) port."""
    pytest.importorskip("esptool")  # in the dev extra: present wherever the tests are installed
    img = write(tmp_path / "app.bin", esp_image(5))
    port = str(tmp_path / "ttyNONE")
    for step in flash.plan("esp32c3", img, port, dry_run=True):
        r = subprocess.run(step.argv, capture_output=True, text=True, timeout=HANG_GUARD_S)  # hang guard
        out = r.stdout + r.stderr
        assert r.returncode != 0
        assert "No such option" not in out and "No such command" not in out, out
        assert f"Could not open {port}" in out, out
        assert flash.parse_chip(out) is None


# --- UF2 checks -------------------------------------------------------------------------------


def test_uf2_families(tmp_path):
    assert flash.uf2_families(write(tmp_path / "a.uf2", uf2([0xE48BFF56] * 3))) == {0xE48BFF56}
    # RP2350 images may open with an 'absolute' block (E10 workaround); not-main-flash blocks are ignored
    mixed = uf2([0xE48BFF57]) + uf2([0xE48BFF59] * 2) + uf2([0], flags=0x1)
    assert flash.uf2_families(write(tmp_path / "b.uf2", mixed)) == {0xE48BFF57, 0xE48BFF59}
    flash.check_uf2(tmp_path / "b.uf2", "rp2350")


def test_uf2_wrong_family_is_refused(tmp_path):
    rp2040 = write(tmp_path / "pico.uf2", uf2([0xE48BFF56] * 2))
    rp2350 = write(tmp_path / "pico2.uf2", uf2([0xE48BFF59] * 2))
    riscv = write(tmp_path / "pico2rv.uf2", uf2([0xE48BFF5A]))
    flash.check_uf2(rp2040, "rp2040")
    flash.check_uf2(rp2350, "rp2350")
    flash.check_uf2(riscv, "rp2350")
    with pytest.raises(FlashError, match=r"pico\.uf2: UF2 familyID 0xE48BFF56 \(RP2040\) is not for --board"):
        flash.check_uf2(rp2040, "rp2350")
    with pytest.raises(FlashError, match=r"pico2\.uf2: UF2 familyID 0xE48BFF59 \(RP2350 Arm-S\).*rp2040"):
        flash.check_uf2(rp2350, "rp2040")
    with pytest.raises(FlashError, match=r"0x1C5F21B0 \(not a Raspberry Pi family\)"):
        flash.check_uf2(write(tmp_path / "esp.uf2", uf2([0x1C5F21B0])), "rp2040")


def test_uf2_bad_format(tmp_path):
    with pytest.raises(FlashError, match=r"short\.uf2: 700 bytes is not a whole number of 512-byte"):
        flash.uf2_families(write(tmp_path / "short.uf2", uf2([0xE48BFF56]) + bytes(188)))
    with pytest.raises(FlashError, match=r"end\.uf2: block 0 has bad UF2 magic.*end 0xDEADBEEF"):
        flash.uf2_families(write(tmp_path / "end.uf2", uf2([0xE48BFF56], bad_end=True)))
    with pytest.raises(FlashError, match=r"bin\.uf2: block 0 has bad UF2 magic"):
        flash.uf2_families(write(tmp_path / "bin.uf2", esp_image(0, size=512)))
    with pytest.raises(FlashError, match=r"nofam\.uf2: block 1 has no familyID"):
        flash.uf2_families(write(tmp_path / "nofam.uf2", uf2([0xE48BFF56]) + uf2([0], flags=0)))
    with pytest.raises(FlashError, match=r"app\.bin: --board rp2040 takes a \.uf2 image"):
        flash.plan("rp2040", write(tmp_path / "app.bin", esp_image(0)), dry_run=True)


# --- Pico targets -----------------------------------------------------------------------------


def test_uf2_copy_to_drive_really_copies(tmp_path, capsys):
    img = write(tmp_path / "swarmform.uf2", uf2([0xE48BFF56] * 4))
    mnt = drive(tmp_path / "media", "RPI-RP2", "RPI-RP2")
    assert main(["flash", "--board", "rp2040", "--port", str(mnt), "--image", str(img)]) == 0
    assert (mnt / "swarmform.uf2").read_bytes() == img.read_bytes()
    assert f"copied {img} to {mnt / 'swarmform.uf2'}" in capsys.readouterr().out


def test_uf2_dry_run_copies_nothing(tmp_path, capsys):
    img = write(tmp_path / "fw.uf2", uf2([0xE48BFF59] * 2))
    mnt = drive(tmp_path, "RP2350", "RP2350")
    lines = dry(capsys, "--board", "rp2350", "--port", str(mnt), "--image", str(img))
    assert lines == [f"cp {img} {mnt / 'fw.uf2'}"]
    assert not (mnt / "fw.uf2").exists()


def test_uf2_drive_of_the_other_board_is_refused(tmp_path):
    img = write(tmp_path / "fw.uf2", uf2([0xE48BFF59]))
    mnt = drive(tmp_path, "RPI-RP2", "RPI-RP2")
    with pytest.raises(FlashError, match=r"RPI-RP2: INFO_UF2\.TXT Board-ID is for rp2040, not rp2350"):
        flash.plan("rp2350", img, str(mnt))
    plain = tmp_path / "plain"
    plain.mkdir()
    with pytest.raises(FlashError, match=r"plain: no INFO_UF2\.TXT"):
        flash.plan("rp2350", img, str(plain))


def test_drive_search(tmp_path, monkeypatch):
    img = write(tmp_path / "fw.uf2", uf2([0xE48BFF56]))
    root = tmp_path / "media"
    (root / "USBSTICK").mkdir(parents=True)
    pico2 = drive(root, "RP2350", "RP2350")
    monkeypatch.setattr(flash.shutil, "which", lambda tool: None)
    with pytest.raises(FlashError, match=r"no rp2040 BOOTSEL drive mounted; found .*RP2350 \(rp2350\)"):
        flash.plan("rp2040", img, roots=[root])
    pico = drive(root, "RPI-RP2", "RPI-RP2")
    assert flash.find_drives([root]) == [pico2, pico]
    [step] = flash.plan("rp2040", img, roots=[root])
    assert step.dst == pico / "fw.uf2"
    drive(tmp_path / "other", "RPI-RP2", "RPI-RP2")
    with pytest.raises(FlashError, match="several BOOTSEL drives"):
        flash.plan("rp2040", img, roots=[root, tmp_path / "other"])


def test_no_drive_uses_picotool_or_says_what_to_do(tmp_path, monkeypatch, capsys):
    img = write(tmp_path / "fw.uf2", uf2([0xE48BFF56]))
    empty = tmp_path / "media"
    empty.mkdir()
    monkeypatch.setattr(flash.shutil, "which", lambda tool: None)
    with pytest.raises(FlashError, match="no RPI-RP2 drive mounted and picotool not on PATH"):
        flash.plan("rp2040", img, roots=[empty])
    monkeypatch.setattr(flash.shutil, "which", lambda tool: f"/usr/bin/{tool}")
    [step] = flash.plan("rp2040", img, roots=[empty])
    assert step.argv == ("picotool", "load", "-x", str(img))


def test_pico_serial_port_dry_run(tmp_path, capsys):
    img = write(tmp_path / "fw.uf2", uf2([0xE48BFF56]))
    lines = dry(capsys, "--board", "rp2040", "--port", "/dev/ttyACM7", "--image", str(img))
    assert lines == [f"picotool load -f -x {img}"]


def test_pico_missing_serial_port(tmp_path, capsys):
    img = write(tmp_path / "fw.uf2", uf2([0xE48BFF56]))
    assert main(["flash", "--board", "rp2040", "--port", "/dev/ttyACM9", "--image", str(img)]) == 2
    assert "/dev/ttyACM9 does not exist" in capsys.readouterr().err


# --- errors through the command line (exit status 2, file named) -------------------------------


def test_missing_port_exits_2(tmp_path, capsys):
    img = write(tmp_path / "app.bin", esp_image(0))
    assert main(["flash", "--board", "esp32", "--port", "/dev/ttyUSB9", "--image", str(img)]) == 2
    assert "swarmform flash: error: /dev/ttyUSB9 does not exist" in capsys.readouterr().err


def test_missing_image_exits_2(tmp_path, capsys):
    gone = tmp_path / "nope.bin"
    assert main(["flash", "--board", "esp32c3", "--port", "/dev/ttyUSB0", "--image", str(gone),
                 "--dry-run"]) == 2
    assert f"{gone} does not exist" in capsys.readouterr().err
    assert main(["flash", "--board", "rp2040", "--image", str(tmp_path / "nope.uf2")]) == 2
    assert "nope.uf2 does not exist" in capsys.readouterr().err


def test_wrong_chip_image_exits_2_in_a_subprocess(tmp_path):
    img = write(tmp_path / "esp32app.bin", esp_image(0))
    r = subprocess.run([PY, "-c", "import sys; from swarmform.cli import main; sys.exit(main())",
                        "flash", "--board", "esp32c3", "--port", "/dev/ttyUSB0", "--image", str(img),
                        "--dry-run"], capture_output=True, text=True, cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 2, r.stderr
    assert f"{img}: header chip_id (bytes 12-13) is 0x0000 (esp32)" in r.stderr
    assert r.stdout == ""


def test_esptool_missing_is_named(tmp_path, monkeypatch, capsys):
    img = write(tmp_path / "app.bin", esp_image(0))
    port = write(tmp_path / "ttyFAKE", b"")
    monkeypatch.setattr(flash.importlib.util, "find_spec", lambda name: None)
    assert main(["flash", "--board", "esp32", "--port", str(port), "--image", str(img)]) == 2
    assert "pip install swarmform[flash]" in capsys.readouterr().err


def test_esp_needs_port_and_pico_refuses_offset(tmp_path, capsys):
    img = write(tmp_path / "app.bin", esp_image(0))
    assert main(["flash", "--board", "esp32", "--image", str(img), "--dry-run"]) == 2
    assert "--board esp32 needs --port" in capsys.readouterr().err
    u = write(tmp_path / "fw.uf2", uf2([0xE48BFF56]))
    assert main(["flash", "--board", "rp2040", "--image", str(u), "--offset", "0x0", "--dry-run"]) == 2
    assert "--offset applies to ESP32 boards only" in capsys.readouterr().err
    assert main(["flash", "--board", "esp32", "--port", "/dev/x", "--image", str(img), "--offset", "zz"]) == 2
    assert "--offset 'zz' is not a number" in capsys.readouterr().err

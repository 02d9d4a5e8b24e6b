"""`swarmform flash`: write a firmware image to one board, after checking the image is for that board.

    swarmform flash --board esp32|esp32c3 --port /dev/ttyUSB0 --image build/app.bin [--offset 0x10000]
    swarmform flash --board esp32c3 --port /dev/ttyACM0 --image build/          # an ESP-IDF build folder
    swarmform flash --board rp2040|rp2350 --image build/swarmform.uf2 [--port /media/me/RPI-RP2]
    ... --dry-run                                # print each command / copy, one per line; run nothing

ESP32 family (needs esptool: `pip install swarmform[flash]`):
  * `--image FILE.bin` must be an ESP image (first byte 0xE9) whose header chip id (bytes 12-13) is the
    board's (esp32 0x0000, esp32c3 0x0005). An app image (`idf.py build`'s build/<project>.bin, whose
    first segment starts with esp_app_desc_t, magic 0xABCD5432) goes at 0x10000; anything else, i.e.
    a merged image (`esptool merge-bin`, bootloader first: at 0x0 on the C3, at 0x1000 on the ESP32 with
    0xFF padding before it), goes at 0x0. `--offset` overrides the choice.
  * `--image DIR` is an ESP-IDF build folder: its flasher_args.json names bootloader, partition table and
    app with their offsets, the chip (must be --board's) and the flash mode/size/frequency.
  * Before writing, `esptool read-mac` (chip auto-detected) asks the board what it is; a chip other than
    --board is refused. The write is
    `python -m esptool --chip C --port P --baud B --before default-reset --after hard-reset
    write-flash -z --flash-mode dio --flash-freq 40m --flash-size detect OFFSET IMAGE`
    (esptool v5 spelling; with esptool v4 the v4 spelling, write_flash / --flash_mode / default_reset).

Pico family:
  * `--image FILE.uf2` must be UF2 (512-byte blocks, magics 0x0A324655 0x9E5D5157 ... 0x0AB16F30) whose
    blocks all carry a family id for --board: rp2040 0xE48BFF56; rp2350 0xE48BFF59 (Arm-S),
    0xE48BFF5A (RISC-V) or 0xE48BFF57 (absolute).
  * Where it goes: `--port DIR` names the mounted BOOTSEL drive; without --port the drive is looked
    for under /media/$USER, /run/media/$USER and /Volumes (a folder holding INFO_UF2.TXT). The drive's
    INFO_UF2.TXT "Board-ID:" must be the board's (RPI-RP2 = rp2040, RP2350 = rp2350). The file is
    copied onto the drive; the board reboots into it.
  * No drive mounted but picotool on PATH: `picotool load -x IMAGE` (board held in BOOTSEL).
  * `--port /dev/ttyACM0` (a serial port: the board runs firmware with USB stdio): `picotool load -f -x
    IMAGE [--ser SERIAL]` - picotool's -f reboots the running board into BOOTSEL, loads, then runs it;
    SERIAL (the port's USB serial number) picks that one board when several are plugged in.

--dry-run checks the image and board exactly as a real run does but needs neither the port, the drive
nor esptool/picotool to exist.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from swarmform.spec.errors import InputError

from . import uf2

ESP_BOARDS = {"esp32": 0x0000, "esp32c3": 0x0005}  # board -> image header chip id
PICO_BOARDS = uf2.FAMILIES
BOARDS = (*ESP_BOARDS, *PICO_BOARDS)
UF2_FAMILIES = {k: v for fam in PICO_BOARDS.values() for k, v in fam.items()}
BOARD_IDS = {"RPI-RP2": "rp2040", "RP2350": "rp2350"}  # INFO_UF2.TXT Board-ID -> board
ESP_MAGIC = 0xE9
APP_DESC_MAGIC = 0xABCD5432
APP_OFFSET, MERGED_OFFSET = 0x10000, 0x0
CHIP_NAMES = {"ESP32": "esp32", "ESP32-C3": "esp32c3"}  # esptool CHIP_NAME -> board
DEFAULT_BAUD = 460800


class FlashError(InputError):
    """Bad image, board, port or missing tool: the CLI prints it and exits 2."""


@dataclass(frozen=True)
class Step:
    """One thing a flash does: run `argv`, or copy `src` to `dst`."""

    argv: tuple[str, ...] = ()
    src: Path | None = None
    dst: Path | None = None
    probe: str | None = None  # board name the chip must answer as (a read-mac probe)

    def line(self) -> str:
        if self.src is not None:
            return shlex.join(["cp", str(self.src), str(self.dst)])
        return shlex.join(self.argv)


# --- ESP images -------------------------------------------------------------------------------


def esp_image_kind(path: Path, board: str) -> str:
    """'app' or 'merged' for a valid ESP image for `board`; FlashError naming the file and field."""
    data = _read(path)
    header_at = 0
    if data[:1] == b"\xff" and len(data) > 0x1000 and data[0x1000] == ESP_MAGIC:
        header_at = 0x1000  # ESP32 merged image: 0xFF padding, bootloader at 0x1000
    if len(data) < header_at + 24:
        raise FlashError(f"{path}: {len(data)} bytes is too short for an ESP image header (24 bytes)")
    if data[header_at] != ESP_MAGIC:
        raise FlashError(f"{path}: first byte 0x{data[0]:02X} is not the ESP image magic 0xE9 "
                         "(not an esptool/ESP-IDF .bin)")
    chip_id = int.from_bytes(data[header_at + 12:header_at + 14], "little")
    want = ESP_BOARDS[board]
    if chip_id != want:
        names = {v: k for k, v in ESP_BOARDS.items()}
        other = names.get(chip_id, "another chip")
        raise FlashError(f"{path}: header chip_id (bytes {header_at + 12}-{header_at + 13}) is "
                         f"0x{chip_id:04X} ({other}), but --board {board} needs 0x{want:04X}")
    if header_at == 0 and len(data) >= 36 and int.from_bytes(data[32:36], "little") == APP_DESC_MAGIC:
        return "app"
    return "merged"


def idf_flash_files(build: Path, board: str) -> tuple[list[tuple[int, Path]], list[str]]:
    """(offset, file) pairs and write-flash options from an ESP-IDF build folder's flasher_args.json."""
    fa = build / "flasher_args.json"
    if not fa.is_file():
        raise FlashError(f"{build}: no flasher_args.json (not an ESP-IDF build folder; run `idf.py build`)")
    try:
        doc = json.loads(fa.read_text())
        files = doc["flash_files"]
        chip = doc.get("extra_esptool_args", {}).get("chip")
        wargs = [str(a) for a in doc.get("write_flash_args", [])]
        pairs = sorted((int(off, 0), build / rel) for off, rel in files.items())
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise FlashError(f"{fa}: not a valid flasher_args.json ({exc})") from exc
    if chip is not None and chip != board:
        raise FlashError(f"{fa}: extra_esptool_args.chip is {chip!r}, but --board is {board}")
    if not pairs:
        raise FlashError(f"{fa}: flash_files is empty")
    for _, f in pairs:
        if not f.is_file():
            raise FlashError(f"{f} does not exist (named in {fa})")
        if f.read_bytes()[:1] == bytes([ESP_MAGIC]):
            esp_image_kind(f, board)  # bootloader and app: checks the chip id
    app = doc.get("app", {}).get("file") if isinstance(doc.get("app"), dict) else None
    if app and esp_image_kind(build / app, board) != "app":
        raise FlashError(f"{build / app}: no esp_app_desc_t (magic 0xABCD5432) - not an app image")
    return pairs, wargs


def esptool_v5() -> bool:
    """Whether the installed esptool spells commands v5's way (write-flash); True when not installed."""
    try:
        from importlib.metadata import version
        return int(version("esptool").split(".")[0]) >= 5
    except Exception:  # not installed, or an odd version string: the current spelling
        return True


def _spell(word: str, v5: bool) -> str:
    """`word` (a command, option or choice) as the installed esptool spells it."""
    lead = "--" if word.startswith("--") else ""
    body = word[len(lead):]
    return lead + (body.replace("_", "-") if v5 else body.replace("-", "_"))


def esp_steps(board: str, port: str, image: Path, baud: int, offset: int | None, v5: bool) -> list[Step]:
    if image.is_dir():
        if offset is not None:
            raise FlashError(f"--offset does not apply to an ESP-IDF build folder ({image}): "
                             "flasher_args.json gives the offsets")
        pairs, wargs = idf_flash_files(image, board)
        opts = [_spell(a, v5) if a.startswith("--") else a for a in wargs]
    else:
        kind = esp_image_kind(image, board)
        if offset is None:
            offset = APP_OFFSET if kind == "app" else MERGED_OFFSET
        pairs = [(offset, image)]
        opts = [_spell("--flash_mode", v5), "dio", _spell("--flash_freq", v5), "40m",
                _spell("--flash_size", v5), "detect"]
    base = [sys.executable, "-m", "esptool"]
    probe = [*base, "--port", port, "--baud", str(baud), _spell("read_mac", v5)]
    write = [*base, "--chip", board, "--port", port, "--baud", str(baud),
             "--before", _spell("default_reset", v5), "--after", _spell("hard_reset", v5),
             _spell("write_flash", v5), "-z", *opts]
    for off, f in pairs:
        write += [f"0x{off:X}", str(f)]
    return [Step(argv=tuple(probe), probe=board), Step(argv=tuple(write))]


_CHIP_NAME_PATTERNS = (  # esptool's CHIP_NAME (ESP32, ESP32-C3)
    re.compile(r"^Connected to (\S+) on ", re.M),         # esptool v5
    re.compile(r"Detecting chip type\.\.\.\s*(ESP\S+)"),  # v4 and v5; the last one counts
)
_CHIP_DESC_PATTERNS = (  # the chip description (ESP32-D0WD-V3, ESP32-C3 (QFN32))
    re.compile(r"^Chip is (\S+)", re.M),                  # esptool v4
    re.compile(r"^Chip type:\s+(\S+)", re.M),             # esptool v5
)
_ESP32_VARIANTS = ("ESP32-D0WD", "ESP32-D2WD", "ESP32-S0WD", "ESP32-U4WDH", "ESP32-PICO")


def parse_chip(output: str) -> str | None:
    """The chip name (ESP32, ESP32-C3, ...) from esptool's connect output, or None."""
    for pat in _CHIP_NAME_PATTERNS:
        found = pat.findall(output)
        if found:
            return found[-1].rstrip(":,")
    for pat in _CHIP_DESC_PATTERNS:
        m = pat.search(output)
        if m:
            desc = m.group(1).rstrip(":,")
            return "ESP32" if desc.upper().startswith(_ESP32_VARIANTS) else desc
    return None


def check_chip(output: str, board: str, port: str) -> None:
    """FlashError unless esptool's output says the chip on `port` is `board`."""
    name = parse_chip(output)
    if name is None:
        tail = " | ".join(output.strip().splitlines()[-3:])
        raise FlashError(f"{port}: esptool did not report a chip type ({tail or 'no output'})")
    got = CHIP_NAMES.get(name.upper())
    if got != board:
        raise FlashError(f"{port}: the connected chip is {name}, not {board} (--board {board}); "
                         "wrong board or wrong port?")


# --- UF2 images -------------------------------------------------------------------------------


def uf2_families(path: Path) -> set[int]:
    """Family ids of a valid UF2's main-flash blocks; FlashError naming the file, block and field."""
    try:
        found = uf2.blocks(_read(path))
    except ValueError as exc:
        raise FlashError(f"{path}: {exc}; not a UF2 file") from None
    fams: set[int] = set()
    for i, b in enumerate(found):
        if b["flags"] & uf2.FLAG_NOT_MAIN_FLASH:
            continue
        if not b["flags"] & uf2.FLAG_FAMILY:
            raise FlashError(f"{path}: block {i} has no familyID (flag 0x2000 unset); "
                             "cannot tell which chip it is for")
        fams.add(b["family"])
    if not fams:
        raise FlashError(f"{path}: no main-flash blocks")
    return fams


def check_uf2(path: Path, board: str) -> None:
    allowed = PICO_BOARDS[board]
    for fam in sorted(uf2_families(path)):
        if fam not in allowed:
            what = UF2_FAMILIES.get(fam, "not a Raspberry Pi family")
            ok = ", ".join(f"0x{k:08X}" for k in allowed)
            raise FlashError(f"{path}: UF2 familyID 0x{fam:08X} ({what}) is not for --board {board} "
                             f"(expected {ok})")


def drive_board(mount: Path) -> str | None:
    """The board of a BOOTSEL drive from its INFO_UF2.TXT Board-ID, None if unknown."""
    for line in (mount / "INFO_UF2.TXT").read_text(errors="replace").splitlines():
        if line.startswith("Board-ID:"):
            return BOARD_IDS.get(line.split(":", 1)[1].strip())
    return None


def find_drives(roots: list[Path] | None = None) -> list[Path]:
    """Mounted folders holding INFO_UF2.TXT under the usual removable-media roots."""
    if roots is None:
        user = os.environ.get("USER") or os.environ.get("LOGNAME") or ""
        roots = [Path("/media") / user, Path("/run/media") / user, Path("/Volumes")]
    found = []
    for root in roots:
        if root.is_dir():
            found += sorted(p for p in root.iterdir() if (p / "INFO_UF2.TXT").is_file())
    return found


def _usb_serial(port: str) -> str | None:
    try:
        from serial.tools import list_ports
    except ImportError:  # pragma: no cover - pyserial is a dependency
        return None
    real = os.path.realpath(port)
    for p in list_ports.comports():
        if os.path.realpath(p.device) == real:
            return p.serial_number
    return None


def pico_steps(board: str, port: str | None, image: Path, dry_run: bool,
               roots: list[Path] | None = None) -> list[Step]:
    if image.suffix.lower() != ".uf2":
        raise FlashError(f"{image}: --board {board} takes a .uf2 image")
    check_uf2(image, board)
    if port is not None and Path(port).is_dir():
        mount = Path(port)
        if not (mount / "INFO_UF2.TXT").is_file():
            raise FlashError(f"{mount}: no INFO_UF2.TXT - not a mounted RPI-RP2/RP2350 BOOTSEL drive")
        got = drive_board(mount)
        if got != board:
            raise FlashError(f"{mount}: INFO_UF2.TXT Board-ID is for {got or 'an unknown board'}, "
                             f"not {board}")
        return [Step(src=image, dst=mount / image.name)]
    if port is not None:  # a serial port: board running USB-stdio firmware
        if not dry_run and not os.path.exists(port):
            raise FlashError(f"{port} does not exist")
        if not dry_run and shutil.which("picotool") is None:
            raise FlashError(f"--port {port} is a serial port: rebooting the board into BOOTSEL needs "
                             "picotool on PATH (or hold BOOTSEL, plug in, and pass the drive as --port)")
        argv = ["picotool", "load", "-f", "-x", str(image)]
        ser = None if dry_run else _usb_serial(port)
        if ser:
            argv += ["--ser", ser]
        return [Step(argv=tuple(argv))]
    drives = find_drives(roots)
    mine = [d for d in drives if drive_board(d) == board]
    if len(mine) > 1:
        raise FlashError("several BOOTSEL drives mounted (" + ", ".join(map(str, mine)) +
                         "); name one with --port")
    if mine:
        return [Step(src=image, dst=mine[0] / image.name)]
    if drives:
        others = ", ".join(f"{d} ({drive_board(d) or 'unknown'})" for d in drives)
        raise FlashError(f"no {board} BOOTSEL drive mounted; found {others}")
    if not dry_run and shutil.which("picotool") is None:
        name = "RPI-RP2" if board == "rp2040" else "RP2350"
        raise FlashError(f"no {name} drive mounted and picotool not on PATH: hold BOOTSEL while plugging "
                         "the board in (or pass its mount folder as --port), or install picotool")
    return [Step(argv=("picotool", "load", "-x", str(image)))]


# --- running ----------------------------------------------------------------------------------


def _read(path: Path) -> bytes:
    if not path.exists():
        raise FlashError(f"{path} does not exist")
    if path.is_dir():
        raise FlashError(f"{path} is a folder, not an image file")
    return path.read_bytes()


def plan(board: str, image: Path, port: str | None = None, baud: int = DEFAULT_BAUD,
         offset: int | None = None, dry_run: bool = False, v5: bool | None = None,
         roots: list[Path] | None = None) -> list[Step]:
    """Check image and board and return the steps a flash runs; FlashError on anything wrong."""
    if board not in BOARDS:
        raise FlashError(f"--board {board!r}: one of {', '.join(BOARDS)}")
    if not image.exists():
        raise FlashError(f"{image} does not exist")
    if board in PICO_BOARDS:
        if offset is not None:
            raise FlashError("--offset applies to ESP32 boards only (a UF2 carries its addresses)")
        return pico_steps(board, port, image, dry_run, roots)
    if port is None:
        raise FlashError(f"--board {board} needs --port (the serial port, e.g. /dev/ttyUSB0)")
    if v5 is None:
        v5 = esptool_v5()
    steps = esp_steps(board, port, image, baud, offset, v5)
    if not dry_run:
        if not os.path.exists(port):
            raise FlashError(f"{port} does not exist")
        if importlib.util.find_spec("esptool") is None:
            raise FlashError("esptool is not installed: pip install swarmform[flash]")
    return steps


def _copy(src: Path, dst: Path) -> None:
    with open(src, "rb") as fi, open(dst, "wb") as fo:
        shutil.copyfileobj(fi, fo)
        fo.flush()
        os.fsync(fo.fileno())


def execute(steps: list[Step]) -> int:
    """Run the steps in order; 0, or the first failing command's exit status."""
    for step in steps:
        if step.src is not None:
            _copy(step.src, step.dst)
            print(f"copied {step.src} to {step.dst}")
            continue
        if step.probe is not None:
            r = subprocess.run(step.argv, capture_output=True, text=True, timeout=120)
            check_chip(r.stdout + r.stderr, step.probe, step.argv[step.argv.index("--port") + 1])
            continue
        r = subprocess.run(step.argv)
        if r.returncode != 0:
            print(f"swarmform flash: `{step.line()}` exited with status {r.returncode}", file=sys.stderr)
            return 1
    return 0


def cmd_flash(args) -> int:
    """The `swarmform flash` subcommand (args: board, port, image, baud, offset, dry_run)."""
    offset = None
    if args.offset is not None:
        try:
            offset = int(args.offset, 0)
        except ValueError as exc:
            raise FlashError(f"--offset {args.offset!r} is not a number (e.g. 0x10000)") from exc
    steps = plan(args.board, Path(args.image), args.port, args.baud, offset, args.dry_run)
    if args.dry_run:
        for s in steps:
            print(s.line())
        return 0
    return execute(steps)

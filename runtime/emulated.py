"""RP2040s in the loop: the Pico SDK image of firmware/ports/pico run by rp2040js as a board.

`Rp2040Engine` boots the SDK-built image (`toolchain/pico_build.py`, `--link uart|usb --core 0`:
rp2040js emulates one core) in rp2040js with the RP2040 B1 boot ROM, under the Node runner
toolchain/rp2040js/run_image.mjs, and joins its UART0 (`link="uart"`) or its USB CDC port
(`link="usb"`) to a run like SerialEngine (runtime/bridge.py) joins a board on a serial port: the
same engine interface (hello / feed / poll / attach / close), the board's frames read on a thread
and handed to the callback `runtime.board.serve` attaches.

  swarmform run --boards 10 --model EXPORT --emulate rp2040:0,3       # UART0
  swarmform run --boards 10 --model EXPORT --emulate rp2040-usb:0,3   # USB CDC

The runner paces UART0 at the link's baud rate (spec/link_timing.py UART0_BAUD, 921600 8N1: one byte
per 10.85 us, what the image's uart_init sets from ports/common/link_timing.h) in EMULATED time,
both ways, and counts the CPU's cycles at the firmware's clk_sys.  It holds a byte back while the RX
FIFO is full (as RTS flow control would) and counts it (`stats["rxStalls"]`): the image's UART0
interrupt empties the FIFO into a ring, so a board that keeps up has none.  USB CDC has no baud rate:
rp2040js's USB host model enumerates the device and raises DTR (what the firmware waits for before
its HELLO), and each full-speed packet takes its bus time at 12 Mbit/s, nothing more (see
run_image.mjs).  Emulated time is not wall time:
rp2040js runs the firmware slower than the chip, and while the board only waits for the host
its clock runs on with the wall clock (`idle="wall"`, what `--emulate` runs, as a real board's
clock does) or is frozen (`idle="freeze"`, for counting a tick's cycles).  In a frozen wait a
lockstep world's layer close (`poll`) lets the board's clock run past its layer deadline.

The image is built per export and layer timeout into the build cache (build_root()/rp2040js/...),
the boot ROM found as the Pico SDK tarball is (SWARMFORM_DEPS, else ../shared/deps beside the
checkout) or given as SWARMFORM_RP2040_BOOTROM, and the runner's node_modules installed on first
use with `npm ci` (toolchain/rp2040js/package-lock.json pins rp2040js).
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import select
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import swarmform.toolchain as _toolchain  # its folder holds the Node runner
from swarmform.spec import link_timing as _link
from swarmform.spec import protocol as P
from swarmform.spec.errors import InputError

from .bridge import SerialEngine

BACKEND = "rp2040js"
EMULATORS = {"rp2040": "uart", "rp2040-usb": "usb"}  # --emulate kind -> the image's host link
LINKS = ("uart", "usb")

RUNNER_DIR = Path(_toolchain.__file__).resolve().parent / "rp2040js"
RUNNER = RUNNER_DIR / "run_image.mjs"
BOOTROM_NAME = "rp2040-bootrom-b1.bin"
_T_SENSE, _T_MSG = P.BY_NAME["SENSE"].code, P.BY_NAME["NEIGHBOUR_MSG"].code
LINK_BAUD = _link.UART0_BAUD  # firmware/ports/pico/board_config.h LINK_UART_BAUD (link_timing.h)


class EmulatorError(InputError):
    """What an emulated board needs and lacks (node, npm, the boot ROM, an int8 export...)."""


class Emulate(tuple):
    """parse_emulate's board indices (a tuple, as RunSpec.emulate), with the host link of their
    images as `.link`: "uart" (`rp2040:`) or "usb" (`rp2040-usb:`)."""

    def __new__(cls, indices=(), link: str = "uart"):
        self = super().__new__(cls, indices)
        self.link = link
        return self

    def __getnewargs__(self):  # pickled with its link (RunSpec travels to the worker processes)
        return tuple(self), self.link


def parse_emulate(text: str | None) -> tuple[int, ...]:
    """`--emulate rp2040:0,3` -> (0, 3) over UART0, `--emulate rp2040-usb:0,3` -> (0, 3) over
    USB CDC (an `Emulate`: its `.link` says which)."""
    if not text:
        return ()
    kind, _, idx = text.partition(":")
    if kind not in EMULATORS or not idx:
        raise EmulatorError(f"--emulate {text}: expected {'|'.join(EMULATORS)}:I,J,... (board indices)")
    try:
        out = tuple(int(x) for x in idx.split(","))
    except ValueError:
        raise EmulatorError(f"--emulate {text}: board indices are integers") from None
    if len(set(out)) != len(out):
        raise EmulatorError(f"--emulate {text}: a board index appears twice")
    return Emulate(out, EMULATORS[kind])


def find_bootrom() -> Path:
    """The RP2040 B1 boot ROM: SWARMFORM_RP2040_BOOTROM, else rp2040-bootrom-b1.bin in
    SWARMFORM_DEPS or in ../shared/deps beside the checkout (toolchain/pico_build.py's places)."""
    from swarmform.toolchain.pico_build import deps_folders

    if os.environ.get("SWARMFORM_RP2040_BOOTROM"):
        p = Path(os.environ["SWARMFORM_RP2040_BOOTROM"])
        if not p.is_file():
            raise EmulatorError(f"SWARMFORM_RP2040_BOOTROM={p}: no such file")
        return p
    places = deps_folders()
    for d in places:
        if (d / BOOTROM_NAME).is_file():
            return d / BOOTROM_NAME
    raise EmulatorError(f"no RP2040 boot ROM: put {BOOTROM_NAME} in $SWARMFORM_DEPS (tried "
                        f"{', '.join(map(str, places))}) or set SWARMFORM_RP2040_BOOTROM")


def node() -> str:
    path = shutil.which("node")
    if path is None:
        raise EmulatorError("node not found on PATH: rp2040js needs Node.js >= 18")
    return path


def ensure_runner() -> Path:
    """The runner script, its node_modules installed (`npm ci`, once, under a lock)."""
    marker = RUNNER_DIR / "node_modules" / "rp2040js" / "package.json"
    if marker.is_file():
        return RUNNER
    npm = shutil.which("npm")
    if npm is None:
        raise EmulatorError(f"{marker.parent} is not installed and npm is not on PATH "
                            f"(run `npm ci` in {RUNNER_DIR})")
    from swarmform.spec.build_cache import build_root

    with _lock(build_root() / "rp2040js" / "npm-ci.lock"):
        if not marker.is_file():
            res = subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=RUNNER_DIR,
                                 capture_output=True, text=True)
            if res.returncode != 0:
                raise EmulatorError(f"npm ci in {RUNNER_DIR} failed:\n{(res.stdout + res.stderr)[-2000:]}")
    return RUNNER


def build_image(export: Path, layer_timeout_ms: int | None = None, copy_to_ram: bool = False,
                link: str = "uart") -> Path:
    """The SDK image (.bin) of `export` for an emulated RP2040 (host link `link`, loop on core 0),
    built into the build cache; the SDK's CMake makes a rebuild of an unchanged tree a no-op."""
    from swarmform.spec.build_cache import build_root
    from swarmform.toolchain import manifest
    from swarmform.toolchain.pico_build import build_pico

    export = Path(export).resolve()
    scheme = manifest.read(export).doc.get("scheme")
    if scheme not in (None, "int8"):
        raise EmulatorError(f"{export}: a {scheme} export; the RP2040 (no FPU) runs int8 exports only")
    h = hashlib.sha256(str(export).encode())
    for name in manifest.C_FILES:
        h.update((export / name).read_bytes())
    if link not in LINKS:
        raise EmulatorError(f"link={link!r}: one of {', '.join(LINKS)}")
    key = f"{h.hexdigest()[:12]}-t{layer_timeout_ms}{'-ram' if copy_to_ram else ''}" + \
        ("-usb" if link == "usb" else "")
    out = build_root() / "rp2040js" / key
    kw = {"copy_to_ram": True} if copy_to_ram else {}
    with _lock(out.with_suffix(".lock")):
        return build_pico("pico", export, out, link=link, core=0, layer_timeout_ms=layer_timeout_ms,
                          **kw)["bin"]


class _lock:
    def __init__(self, path: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path

    def __enter__(self):
        self.f = open(self.path, "w")
        fcntl.flock(self.f, fcntl.LOCK_EX)

    def __exit__(self, *exc):
        self.f.close()


class _Pipes:
    """The runner's stdin/stdout with the part of pyserial's Serial that SerialEngine uses."""

    in_waiting = 0

    def __init__(self, proc: subprocess.Popen):
        self.proc = proc
        self.rfd = proc.stdout.fileno()

    def read(self, n: int) -> bytes:
        if not select.select([self.rfd], [], [], 0.05)[0]:
            return b""
        chunk = os.read(self.rfd, 65536)
        if not chunk:
            raise OSError(f"rp2040js exited (code {self.proc.poll()})")
        return chunk

    def write(self, data: bytes) -> None:
        self.proc.stdin.write(data)

    def flush(self) -> None:
        self.proc.stdin.flush()

    def close(self) -> None:
        pass


class Rp2040Engine(SerialEngine):
    """The SDK image `image` (.bin or .uf2) on an rp2040js RP2040; frames over its UART0, or over
    its USB CDC port with `link="usb"` (an image built with that link; `baud` is then unused)."""

    backend = BACKEND

    def __init__(self, image: str | Path, baud: int = LINK_BAUD, idle: str = "freeze",
                 layer_timeout_ms: int | None = None, hello_timeout_s: float = 60.0,
                 bootrom: str | Path | None = None, trace: bool = False, extra: tuple[str, ...] = (),
                 link: str = "uart"):
        if idle not in ("freeze", "wall"):
            raise EmulatorError(f"idle={idle!r}: freeze or wall")
        if link not in LINKS:
            raise EmulatorError(f"link={link!r}: one of {', '.join(LINKS)}")
        runner = ensure_runner()
        self.link = link
        self.port = f"rp2040js{'-usb' if link == 'usb' else ''}:{Path(image).name}"
        self.layer_timeout_ms = layer_timeout_ms
        self.stats: dict | None = None
        self._stderr = tempfile.TemporaryFile()
        ctl_r, self._ctl = os.pipe()
        cmd = [node(), str(runner), "--bootrom", str(bootrom or find_bootrom()), "--image", str(image),
               "--link", link, "--baud", str(baud), "--idle", idle, "--control-fd", str(ctl_r),
               *(["--trace"] if trace else []), *extra]
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=self._stderr, pass_fds=(ctl_r,))
        finally:
            os.close(ctl_r)
        self.ser = _Pipes(self.proc)
        self.errors = self.ignored = self.frames_in = 0
        self.bytes_out = 0  # bytes written to the board's UART (its stdin)
        self._tick, self._expect, self._got = None, set(), ({}, {})
        self._hello = b""
        self._hello_seen = threading.Event()
        self._lock = threading.Lock()
        self._cb = None
        self.failure = None
        self._early = []
        self._stop = threading.Event()
        self._write_lock = threading.Lock()
        self._close_lock = threading.Lock()
        self._thread = threading.Thread(target=self._reader, name=f"rp2040js {image}", daemon=True)
        self._thread.start()
        if hello_timeout_s > 0 and not self.wait_hello(hello_timeout_s):
            self.close()
            raise EmulatorError(f"{self.port}: no HELLO within {hello_timeout_s:g} s "
                                f"({self.stderr_text()[-500:]!r})")

    def feed(self, wire: bytes, now_ms: int) -> list[bytes]:
        self._note_fed(wire)
        with self._write_lock:
            self.ser.write(bytes(wire))
            self.ser.flush()
            self.bytes_out += len(wire)
        return []

    def _note_fed(self, wire: bytes) -> None:
        """Which neighbours this tick's SENSE named, and whose messages of each layer were fed."""
        t, tick, layer = P.frame_head(wire)
        if t not in (_T_SENSE, _T_MSG):
            return
        try:
            _, v = P.decode(wire)
        except P.ProtocolError:
            return
        if t == _T_SENSE:
            self._tick, self._expect, self._got = tick, {n["id"] for n in v["nbr"]}, ({}, {})
        elif tick == self._tick and layer in (0, 1):
            self._got[layer][v["sender"]] = True

    def _missing(self) -> bool:
        """A neighbour of this tick whose message of some layer was never fed (lost, or late)."""
        return self._tick is not None and any(not self._expect <= set(g) for g in self._got)

    def poll(self, now_ms: int) -> list[bytes]:
        """A lockstep layer close: let the board's clock run past its layer deadline once the frames
        written so far are in its FIFO, if it still waits then (see run_image.mjs --control-fd)."""
        # Every message this tick's SENSE promised was fed: the board ends its layers by itself (a
        # close it is processed after is one the board has moved past, or soon will).
        if self.layer_timeout_ms is not None and self._missing():
            self.advance(int(self.layer_timeout_ms) + 1)
        return []

    def advance(self, ms: int) -> None:
        """Let the board's clock run `ms` milliseconds further once the bytes written so far are in
        its RX FIFO and it waits again, if it has sent no frame more by then (run_image.mjs
        --control-fd "advance")."""
        try:
            with self._write_lock:  # the bytes written so far come first
                os.write(self._ctl, f"advance {int(ms)} {self.bytes_out} {self.frames_in}\n".encode())
        except OSError:
            pass

    def stderr_text(self) -> str:
        self._stderr.seek(0)
        return self._stderr.read().decode(errors="replace")

    def close(self) -> None:
        with self._close_lock:  # serve closes its engines, and so does whoever made them
            self._close()

    def _close(self) -> None:
        self._stop.set()  # the runner's end of output is no failure now
        if self._ctl >= 0:
            os.close(self._ctl)
            self._ctl = -1
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()  # the runner prints its stats and exits at stdin's end
            except OSError:
                pass
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._thread.join(timeout=2)
        for f in (self.proc.stdin, self.proc.stdout):
            try:
                f.close()
            except OSError:
                pass
        if self._ctl >= 0:
            os.close(self._ctl)
            self._ctl = -1
        for line in self.stderr_text().splitlines():
            if line.startswith("stats "):
                self.stats = json.loads(line[6:])


class EmulatedBoards:
    """The boards `indices` of a run as Rp2040Engines, served to `endpoint` on a thread (what
    `swarmform run --emulate` starts beside the worker processes)."""

    def __init__(self, spec, endpoint: str, indices: tuple[int, ...]):
        from .board import serve

        bad = sorted({i for i in indices if not 0 <= i < spec.n} | set(indices) & set(spec.external))
        if bad:
            raise EmulatorError(f"--emulate: indices {bad} are not robots of a team of {spec.n} "
                                f"(0..{spec.n - 1}), or are --external too")
        if spec.backend != "native":
            raise EmulatorError(f"--emulate needs --backend native (an int8 export), not {spec.backend}")
        link = getattr(indices, "link", "uart")  # parse_emulate's Emulate; a plain tuple: UART0
        image = build_image(spec.model, spec.layer_timeout_ms, link=link)
        # a real board's clock runs while it waits; a frozen one (idle="freeze", for the cycle bench)
        # can be left waiting for good when a lockstep close races a late delivery
        idle = "wall"
        self.engines: list[Rp2040Engine] = []
        self.error: BaseException | None = None
        try:
            for _ in indices:
                self.engines.append(Rp2040Engine(image, idle=idle, layer_timeout_ms=spec.layer_timeout_ms,
                                                 link=link))
        except BaseException:
            self.close()
            raise

        def main():
            try:
                serve(endpoint, spec.run, list(zip(indices, self.engines, strict=True)),
                      spec.layer_timeout_ms, clock_seed=spec.seed, max_drift=spec.drift,
                      clock_sync=spec.clock_sync)
            except BaseException as exc:  # noqa: BLE001 - kept: the world sees the boards go silent
                self.error = exc

        self.thread = threading.Thread(target=main, name="swarmform-rp2040js", daemon=True)
        self.thread.start()

    def close(self) -> None:
        t = getattr(self, "thread", None)
        if t is not None:
            t.join(timeout=10)  # the world's stop ends serve
        for e in self.engines:
            e.close()

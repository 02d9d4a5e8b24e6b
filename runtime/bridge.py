"""A board on a serial line as an engine: `swarmform bridge` joins a real (or emulated) board to a run.

`SerialEngine` has the engine interface of runtime/engine.py, so runtime.board.serve relays its
frames between Zenoh and the board like any other engine's, except that the answers are not the
return value of `feed`: the board computes on its own clock and its frames arrive on a reader
thread, which hands each one to the callback `serve` gives `attach` (it queues them as "frames"
events for the board's worker thread).  `poll` does nothing: a serial board keeps its own layer
deadlines (a lockstep close cannot move a real board's clock, so a layer with a lost message waits
for the board's own timeout).

  swarmform bridge --port /dev/ttyACM0 --id 3 --connect tcp/192.168.1.10:7447

The board's HELLO is the first frame it sends after the port opens: opening a port resets its
input buffer, and many boards (ESP32, Arduino-style USB serial) reboot when DTR toggles, so the
engine waits up to `hello_timeout_s` for it.  A board that said HELLO before the port opened and
does not reboot is asked again: a HELLO sent to a board is answered with its own (board.c), so
`ask_hello` recovers it; only a board whose firmware predates that joins without one.
"""

from __future__ import annotations

import threading

from swarmform.spec import protocol as P
from swarmform.spec.errors import InputError

BACKEND = "serial"
_T_HELLO, _T_ERROR = P.BY_NAME["HELLO"].code, P.BY_NAME["ERROR"].code
_MAX_FRAME = P.WIRE_MAX  # a longer run of bytes without 0x00 is line noise, not a frame


class SerialPortError(InputError):
    """A serial port that does not exist or cannot be opened; names the port."""


class SerialEngine:
    """A board on `port` (pyserial): frames written as they come, its answers through `attach`."""

    backend = BACKEND

    def __init__(self, port: str, baud: int | None = None, hello_timeout_s: float = 3.0):
        from swarmform.spec.link_timing import UART0_BAUD

        baud = UART0_BAUD if baud is None else baud  # the ports' UART0 rate (spec/link_timing.py)
        try:
            import serial
        except ImportError:  # pragma: no cover - pyserial is a runtime dependency
            raise SerialPortError(f"{port}: pyserial is not installed (pip install pyserial)") from None
        self.port = port
        try:
            self.ser = serial.Serial(port, baud, timeout=0.05, write_timeout=10)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise SerialPortError(f"serial port {port}: cannot open it ({exc})") from None
        self.errors = 0  # ERROR frames the board sent
        self.ignored = 0  # bytes that were no frame (line noise, a boot log): dropped
        self.frames_in = 0  # whole frames read from the board
        self._hello = b""
        self._hello_seen = threading.Event()
        self._lock = threading.Lock()
        self._cb = None
        self.failure: str | None = None  # why the reader stopped (the port went away), if it did
        self._early: list[bytes] = []  # frames read before attach()
        self._stop = threading.Event()
        self._write_lock = threading.Lock()
        self._thread = threading.Thread(target=self._reader, name=f"serial {port}", daemon=True)
        self._thread.start()
        if hello_timeout_s > 0:
            self.wait_hello(hello_timeout_s)

    # ---- the engine interface -------------------------------------------------------------------
    def hello(self) -> bytes:
        """The board's first HELLO frame (wire bytes), or b"" if none came."""
        return self._hello

    def wait_hello(self, timeout_s: float) -> bytes:
        self._hello_seen.wait(timeout_s)
        return self._hello

    def ask_hello(self, timeout_s: float) -> bytes:
        """Send a HELLO (zero fields): the board answers with its own; wait for it."""
        self.feed(P.encode("HELLO", {"board_id": 0, "fw_version": 0, "contract_version": 0,
                                     "model_hash": [0] * P.MODEL_HASH_BYTES}), 0)
        return self.wait_hello(timeout_s)

    def feed(self, wire: bytes, now_ms: int) -> list[bytes]:
        """Write one frame to the board; its answers come later through the attach callback."""
        with self._write_lock:
            self.ser.write(bytes(wire))
            self.ser.flush()
        return []

    def poll(self, now_ms: int) -> list[bytes]:
        return []  # the board keeps its own deadlines

    def attach(self, callback) -> None:
        """callback(wire) for every frame the board sends from now on (and those already read)."""
        with self._lock:
            self._cb = callback
            early, self._early = self._early, []
        for w in early:
            callback(w)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        try:
            self.ser.close()
        except OSError:
            pass

    # ---- the reader thread ----------------------------------------------------------------------
    def _reader(self) -> None:
        import serial

        buf = b""
        while not self._stop.is_set():
            try:
                chunk = self.ser.read(max(1, self.ser.in_waiting))
            except (serial.SerialException, OSError, TypeError) as exc:
                if not self._stop.is_set():
                    self.failure = f"serial port {self.port}: {exc}"
                return
            if not chunk:
                continue
            buf += chunk
            *frames, buf = buf.split(b"\x00")
            if len(buf) > _MAX_FRAME:
                self.ignored += len(buf)
                buf = b""
            for f in frames:
                if f:
                    self._frame(f + b"\x00")

    def _frame(self, wire: bytes) -> None:
        try:
            body = P.cobs_decode(wire[:-1])
            P.decode_body(body)  # the CRC: a frame garbled on the line is dropped here, not relayed
            typ = body[1]
        except (P.ProtocolError, IndexError):
            self.ignored += len(wire)
            return
        self.frames_in += 1
        if typ == _T_HELLO:
            if not self._hello:
                self._hello = wire
                self._hello_seen.set()
            return  # a board that rebooted says HELLO again: nothing for the world
        if typ == _T_ERROR:
            self.errors += 1
        with self._lock:
            cb = self._cb
            if cb is None:
                self._early.append(wire)
                return
        cb(wire)


def cmd_bridge(args) -> int:
    """`swarmform bridge`: one serial board joins the run at `--connect` as board `--id`."""
    from .board import serve

    if args.id < 0:
        raise SerialPortError(f"--id {args.id}: a board index is 0..N-1")
    engine = SerialEngine(args.port, args.baud, args.hello_timeout)
    if not engine.hello() and not engine.ask_hello(args.hello_timeout):
        print(f"swarmform bridge: no HELLO from {args.port} within {args.hello_timeout:g} s; joining "
              "without one", flush=True)
    print(f"swarmform bridge: board {args.id} on {args.port} -> {args.connect} (run {args.run!r})",
          flush=True)
    try:
        serve(args.connect, args.run, [(args.id, engine)], args.layer_timeout_ms)
    except KeyboardInterrupt:
        pass
    finally:
        engine.close()  # serve closes it as well; twice is harmless
    print(f"swarmform bridge: board {args.id} done ({engine.frames_in} frames from the board, "
          f"{engine.errors} ERROR)", flush=True)
    return 0

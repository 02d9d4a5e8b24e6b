"""The per-gateway batch: how the world and a gateway of boards exchange a tick's frames in a few puts.

A gateway is one Zenoh session serving one or more boards: a worker process of `swarmform run`, a
`swarmform board`, a `swarmform bridge`.  Every frame the world sends any of the gateway's boards
(SENSE, the radio's deliveries, a lockstep close) goes out on the gateway's one `down` key, and every
frame its boards send (NEIGHBOUR_MSG broadcasts, ACTION, ERROR) comes back on its one `up` key, a
put carrying every record ready at that moment.  Per tick that is a handful of puts per gateway
instead of several per board: per-put cost, not the frames, bounded the runtime (issue 15: 33 us
of the world's CPU and 41 us of a worker's per message at N = 100).

A record is (kind u8, arg u16, length u16, payload), little-endian, back to back.  For SENSE,
CLOSE, TX and OUT, arg is the board's index (the robot index of keys.py) and the payload one wire
frame of firmware/PROTOCOL.md, unchanged; CLOSE's payload is (tick u32, layer u8), and its arg
ALL (0xFFFF) closes the layer for every board of the gateway.  An RX record is one
broadcast as the radio delivers it to this gateway: arg is the number k of receivers, the payload
their k indices (u16 each) and then the sender's wire frame, unchanged.  The radio does the range
filtering and the loss draws, so the gateway hands each listed board the frame and no other board
gets it: a broadcast crosses to each gateway once, not once per receiver.  Records of one put keep
their order, and Zenoh keeps the order of one publisher's puts, so a gateway sees a tick's SENSE
before that tick's deliveries.
"""

from __future__ import annotations

import struct

import numpy as np

SENSE, RX, CLOSE, TX, OUT = 1, 2, 3, 4, 5  # world -> gateway: SENSE, RX, CLOSE; gateway -> world: TX, OUT
KINDS = {SENSE: "sense", RX: "rx", CLOSE: "close", TX: "tx", OUT: "out"}
DOWN, UP = (SENSE, RX, CLOSE), (TX, OUT)
_REC = struct.Struct("<BHH")
_CLOSE = struct.Struct("<IB")
PAYLOAD_MAX = 0xFFFF
ALL = 0xFFFF  # a CLOSE record's arg: every board of the gateway (a board index is below TEAM_MAX)


class BatchError(ValueError):
    """A batch that does not parse: names the record and byte offset at fault."""


def close_body(tick: int, layer: int) -> bytes:
    return _CLOSE.pack(tick & 0xFFFFFFFF, layer)


def parse_close(body: bytes) -> tuple[int, int]:
    if len(body) != _CLOSE.size:
        raise BatchError(f"close record: {len(body)} bytes, expected {_CLOSE.size} (tick u32, layer u8)")
    return _CLOSE.unpack(body)


class Batch:
    """Records waiting for one put."""

    __slots__ = ("parts",)

    def __init__(self):
        self.parts: list[bytes] = []

    def add(self, kind: int, arg: int, payload: bytes) -> None:
        if len(payload) > PAYLOAD_MAX:
            raise BatchError(f"{KINDS.get(kind, kind)} record (arg {arg}): {len(payload)} bytes, "
                             f"at most {PAYLOAD_MAX}")
        self.parts.append(_REC.pack(kind, arg, len(payload)))
        self.parts.append(payload)

    def __bool__(self) -> bool:
        return bool(self.parts)

    def take(self) -> bytes:
        """The batch's bytes, and the batch emptied."""
        out = b"".join(self.parts)
        self.parts = []
        return out


def rx_body(receivers, wire: bytes) -> tuple[int, bytes]:
    """(arg, payload) of an RX record: `wire` for the boards `receivers` (ints below 2**16)."""
    r = np.asarray(receivers, dtype="<u2")
    return len(r), r.tobytes() + wire


def rx_parts(arg: int, payload: bytes) -> tuple[list[int], bytes]:
    """(receivers, wire) of an RX record."""
    n = 2 * arg
    if len(payload) <= n:
        raise BatchError(f"RX record: {arg} receivers need {n} bytes before the frame, "
                         f"the payload has {len(payload)}")
    return list(struct.unpack_from(f"<{arg}H", payload)), payload[n:]


def records(payload: bytes, allowed: tuple[int, ...]):
    """Yield (kind, arg, payload) of a batch; a kind not in `allowed`, a record that runs past the
    end, or a trailing fragment raises BatchError (what came before it was already yielded)."""
    view, off, end = memoryview(payload), 0, len(payload)
    k = 0
    while off < end:
        if end - off < _REC.size:
            raise BatchError(f"record {k} at byte {off}: {end - off} bytes left, "
                             f"a record header is {_REC.size}")
        kind, arg, n = _REC.unpack_from(payload, off)
        off += _REC.size
        if kind not in allowed:
            raise BatchError(f"record {k} at byte {off - _REC.size}: kind {kind} "
                             f"(expected {', '.join(KINDS[a] for a in allowed)})")
        if off + n > end:
            raise BatchError(f"record {k} ({KINDS[kind]}, arg {arg}): {n} bytes announced, {end - off} left")
        yield kind, arg, bytes(view[off:off + n])
        off += n
        k += 1

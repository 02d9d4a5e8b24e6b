"""The wire frames the runtime packs and reads itself, for speed: no Zenoh, no per-field table walk.

The world builds a SENSE frame per board every tick (`sense_frame`, numpy-packed), a free-running
board relabels the latest one with its own tick (`restamp_sense`), and the radio reads only the head
of each broadcast it relays (`message_head`).  Every layout here comes from the frame table
(spec/protocol.py: `fixed_struct`, `record_dtype`, `fields_struct`), so nothing is defined twice;
tests/test_runtime.py and tests/test_free_run.py hold the packed frames to `protocol.encode`'s bytes.
"""

from __future__ import annotations

import struct

import numpy as np

from swarmform.hil_sim.server import Sensed
from swarmform.spec import protocol as P

_SENSE_FIXED = P.fixed_struct("SENSE")  # tick, vel_body, n_nbr
_SENSE_REC = P.record_dtype("SENSE")  # id, rel_pos, rel_heading: packed, 13 bytes
_T_SENSE = P.BY_NAME["SENSE"].code


def sense_frame(tick: int, s: Sensed) -> bytes:
    """The SENSE wire frame of one robot (neighbours by robot id, the world's index): what
    protocol.encode("SENSE", ...) gives, byte for byte (tested), packed with numpy because the world
    builds N of them every tick."""
    rec = np.empty(len(s.ids), dtype=_SENSE_REC)
    rec["id"] = s.ids
    rec["rel_pos"], rec["rel_heading"] = s.rel_pos, s.rel_heading
    body = (bytes((P.VERSION, _T_SENSE)) + _SENSE_FIXED.pack(tick, float(s.vel_body[0]), float(s.vel_body[1]),
                                                            len(s.ids)) + rec.tobytes())
    return P.cobs_encode(body + struct.pack("<H", P.crc16_ccitt_false(body))) + b"\x00"


def restamp_sense(wire: bytes, tick: int) -> bytes:
    """A SENSE wire frame with its tick replaced (CRC and COBS redone): how a free-running board
    labels the world's latest sensing with its own tick counter."""
    body = P.cobs_decode(wire[:-1] if wire.endswith(b"\x00") else wire, "SENSE")
    if len(body) < P.HEADER_LEN + _SENSE_FIXED.size + P.CRC_LEN or body[1] != _T_SENSE:
        raise P.ProtocolError("TYPE", "SENSE", "type", "not a SENSE frame")
    body = body[:P.HEADER_LEN] + struct.pack("<I", tick & 0xFFFFFFFF) + body[P.HEADER_LEN + 4:-P.CRC_LEN]
    return P.cobs_encode(body + struct.pack("<H", P.crc16_ccitt_false(body))) + b"\x00"


_T_MSG = P.BY_NAME["NEIGHBOUR_MSG"].code
_MSG_HEAD = P.fixed_struct("NEIGHBOUR_MSG")  # tick, layer, sender, payload_len
_SHAPE_HEAD = P.fields_struct(P.BY_NAME["SHAPE"].fields[:2])  # tick, sender: the table's first two fields


def message_head(wire: bytes) -> tuple[int, int, int]:
    """(tick, layer, sender slot) of a broadcast's wire frame, a NEIGHBOUR_MSG or a SHAPE (layer
    P.SHAPE_LAYER), checking framing, CRC, version and type (the radio relays the frame's bytes
    unchanged; the receiving board checks the rest)."""
    body = P.cobs_decode(wire[:-1] if wire.endswith(b"\x00") else wire, "NEIGHBOUR_MSG")
    if len(body) < P.HEADER_LEN + _MSG_HEAD.size + P.CRC_LEN:
        raise P.ProtocolError("SHORT", "NEIGHBOUR_MSG", "length", f"{len(body)} bytes")
    if P.crc16_ccitt_false(body[:-P.CRC_LEN]) != struct.unpack_from("<H", body, len(body) - P.CRC_LEN)[0]:
        raise P.ProtocolError("CRC", "NEIGHBOUR_MSG", "crc", "CRC mismatch")
    if body[0] == P.VERSION and body[1] == P.T_SHAPE:
        tick, sender = _SHAPE_HEAD.unpack_from(body, P.HEADER_LEN)
        return tick, P.SHAPE_LAYER, sender
    if body[0] != P.VERSION or body[1] != _T_MSG:
        raise P.ProtocolError("TYPE", f"type 0x{body[1]:02x}", "type",
                              "the radio carries NEIGHBOUR_MSG and SHAPE only")
    tick, layer, sender, _ = _MSG_HEAD.unpack_from(body, P.HEADER_LEN)
    if layer > 1:
        raise P.ProtocolError("RANGE", "NEIGHBOUR_MSG", "layer", f"{layer} is not 0 or 1")
    return tick, layer, sender

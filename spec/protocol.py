"""The board wire protocol (firmware/PROTOCOL.md), defined once: the table below and its codec.

`python -m swarmform.generated` writes firmware/core/protocol_defs.h and the tables of
firmware/PROTOCOL.md from this table, and a test checks the committed files equal the generated
ones, so neither the C codec nor the document can drift from this one.

A frame on the wire is COBS(body) followed by one 0x00 delimiter, where body = version u8 | type u8
| payload | CRC-16/CCITT-FALSE (u16, little-endian) over version..payload.  Every multi-byte field
is little-endian; floats are IEEE-754 binary32.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

import cobs.cobs as _cobs

# The sizes the wire shares with the world and the contract live in spec.limits; they are names
# of this module too, since the frame table below is built from them.
from swarmform.spec.limits import LATENT_DIM, SENSE_MAX, TEAM_MAX

# 2: EPISODE carries the starting slot's point instead of a distance row; a layer-0 message carries
# the slot held now, its point, the sender's placement estimate and its swap proposal
# (trainer/placement.py)
# 3: SHAPE (formation switching, firmware/core/shape.h); a layer-0 message carries the shape epoch
# 4: ERROR CONFLICT: a board heard a message carrying its own robot id (a slot claimed twice)
# 5: HANDSHAKE (the slot handshake on the board, firmware/core/handshake.h); EPISODE names the robot
# by `id`, its number in the team, and with the HANDSHAKE flag the board claims its slot itself;
# ERROR TABLE
VERSION = 5
ESPNOW_MAX = 250  # one ESP-NOW frame
MSG_MAX_ELEMS = 44  # message vector length limit: keeps a whole layer-0 frame under ESPNOW_MAX
MODEL_HASH_BYTES = 8  # the first 16 hex digits of the model hash
EPISODE_SAFETY = 0x01  # EPISODE flags bit: the board's safety layer is on
EPISODE_FREE = 0x02  # EPISODE flags bit: the board runs in the world's time (free-running)
EPISODE_HANDSHAKE = 0x04  # EPISODE flags bit: the board claims its slot by the handshake (HANDSHAKE)
EPISODE_FLAGS = EPISODE_SAFETY | EPISODE_FREE | EPISODE_HANDSHAKE
SHAPE_CHUNK = 24  # points of a shape per SHAPE frame: a frame stays under ESPNOW_MAX
SHAPE_LAYER = 2  # the radio layer a SHAPE broadcast draws its losses from (hil_sim/radio.py)
CONSOLE = 0xFF  # SHAPE sender: a host or a serial console, not a robot
HANDSHAKE_CHUNK = 47  # (id, z0) records per HANDSHAKE frame: a whole wire frame stays under ESPNOW_MAX
HANDSHAKE_LAYER = 2  # the radio layer a HANDSHAKE broadcast draws its losses from (hil_sim/radio.py)
HANDSHAKE_DONE = 0x01  # HANDSHAKE flags bit: the sender's table is complete and its claim final
NO_CLAIM = 0xFF  # HANDSHAKE claim: the sender has claimed no slot yet
HANDSHAKE_ROUND_MS = 200  # a board's handshake round ends this long after its last send, at the latest


class ProtocolError(ValueError):
    """A frame that cannot be encoded or decoded; names the frame and the field."""

    def __init__(self, code: str, frame: str, field: str, detail: str):
        self.code, self.frame, self.field = code, frame, field
        super().__init__(f"{code}: frame {frame}, field {field}: {detail}")


@dataclass(frozen=True)
class Field:
    name: str
    fmt: str  # struct code: B (u8), H (u16), I (u32), f (f32)
    count: int = 1
    doc: str = ""
    default: int | tuple | None = None  # what an encoder writes when the value is not given (None: required)

    @property
    def size(self) -> int:
        return struct.calcsize("<" + self.fmt) * self.count


@dataclass(frozen=True)
class Frame:
    """A fixed part, then optionally `count_field` records of `record`, at most `max_count`."""

    name: str
    code: int
    fields: tuple[Field, ...]
    doc: str
    record: tuple[Field, ...] = ()
    record_name: str = ""
    count_field: str = ""
    max_count: int = 0

    @property
    def fixed_len(self) -> int:
        return sum(f.size for f in self.fields)

    @property
    def record_len(self) -> int:
        return sum(f.size for f in self.record)

    @property
    def max_len(self) -> int:
        return self.fixed_len + self.record_len * self.max_count


FRAMES: tuple[Frame, ...] = (
    Frame("HELLO", 0x01, (
        Field("board_id", "I", doc="hardware id of the board"),
        Field("fw_version", "I", doc="firmware version, major << 16 | minor << 8 | patch"),
        Field("contract_version", "H", doc="observation contract version of the model"),
        Field("model_hash", "B", MODEL_HASH_BYTES, "first 8 bytes of the model hash"),
    ), "board -> host at start-up and on request"),
    Frame("EPISODE", 0x02, (
        Field("team_size", "B", doc=f"N, robots in the team (1..{TEAM_MAX})"),
        Field("id", "B", doc="own robot id (< team_size): the robot's number, its name in every frame; "
              "without the HANDSHAKE flag also the slot it starts with"),
        Field("z", "f", LATENT_DIM, "own latent code z_i"),
        Field("q", "f", 2, "without the HANDSHAKE flag, the starting slot's point of the shape, metres "
              "(the shape's own frame); with it unused (0): the point comes from the SHAPE of epoch 0",
              default=(0.0, 0.0)),
        Field("flags", "B", doc=f"bit 0 ({EPISODE_SAFETY}): the safety layer filters every ACTION "
              f"(firmware/core/safety.h); bit 1 ({EPISODE_FREE}): free-running, an ACTION applies from "
              "the moment it goes out (the odometry counts each for the time it held: "
              f"firmware/core/board.h); bit 2 ({EPISODE_HANDSHAKE}): the board claims its slot by the "
              "slot handshake before its first tick (firmware/core/handshake.h), the shape's points "
              "coming as SHAPE frames of epoch 0; other bits 0", default=0),
    ), "host -> board at episode start"),
    Frame("SENSE", 0x03, (
        Field("tick", "I", doc="control tick"),
        Field("vel_body", "f", 2, "own velocity over the last step, body frame, m/s"),
        Field("n_nbr", "B", doc="neighbours listed"),
    ), "host -> board each tick: what the robot's sensors report",
        (Field("id", "B", doc="neighbour's robot id"),
         Field("rel_pos", "f", 2, "p_j - p_i in the body frame, metres"),
         Field("rel_heading", "f", doc="theta_j - theta_i, radians")), "nbr", "n_nbr", SENSE_MAX),
    Frame("NEIGHBOUR_MSG", 0x04, (
        Field("tick", "I", doc="control tick the message belongs to"),
        Field("layer", "B", doc="0 (m0, z, v_body, slot) or 1 (m1)"),
        Field("sender", "B", doc="sender's robot id"),
        Field("payload_len", "B", doc=f"bytes of payload (<= {ESPNOW_MAX}: one ESP-NOW frame)"),
    ), "board <-> host/radio: one layer message, payload as in the MSG layouts",
        (Field("byte", "B", doc="payload byte"),), "payload", "payload_len", ESPNOW_MAX),
    Frame("ACTION", 0x05, (
        Field("tick", "I", doc="control tick"),
        Field("u", "f", doc="forward command in [-1, 1]"),
        Field("w", "f", doc="turn command in [-1, 1]"),
    ), "board -> host each tick"),
    Frame("ERROR", 0x06, (
        Field("code", "B", doc="an ERRORS code"),
        Field("about", "B", doc="type of the offending frame, 0 when unknown"),
        Field("detail", "H", doc="offending field's index (fixed, then record fields); 0xFFFF: none"),
        Field("count", "I", doc="errors this board has counted since start"),
    ), "either way: a frame was rejected, never acted on"),
    Frame("SHAPE", 0x07, (
        Field("tick", "I", doc="the sender's tick label when it sent this copy (0 from a console)"),
        Field("sender", "B", doc=f"robot id of the board that sent it; {CONSOLE} (0xFF): a host or console"),
        Field("epoch", "B", doc="the shape's number (0: the EPISODE's, +1 per switch, mod 256); newer wins"),
        Field("at", "I", doc="tick label from which every board holds this shape"),
        Field("team_size", "B", doc="N: the shape has a point per slot"),
        Field("first", "B", doc=f"slot of the first point here, a multiple of {SHAPE_CHUNK}"),
        Field("n_pts", "B", doc=f"points here: {SHAPE_CHUNK}, or what is left of team_size"),
    ), "host/console/radio -> board, board -> radio: one chunk of the next shape (formation switch)",
        (Field("q", "f", 2, "point of slot first + k, metres (the shape's own frame)"),), "pt", "n_pts",
        SHAPE_CHUNK),
    Frame("HANDSHAKE", 0x08, (
        Field("round", "H", doc="the sender's handshake round"),
        Field("sender", "B", doc="sender's robot id"),
        Field("team_size", "B", doc="N: the team the table is of"),
        Field("flags", "B",
              doc=f"bit 0 ({HANDSHAKE_DONE}): the sender knows every code and its claim is final"),
        Field("claim", "B", doc=f"the slot the sender claims; {NO_CLAIM} (0xFF): none yet"),
        Field("first", "B", doc=f"first robot id this chunk covers, a multiple of {HANDSHAKE_CHUNK}"),
        Field("n_codes", "B", doc=f"records here (<= {HANDSHAKE_CHUNK}): the codes the sender knows of "
              f"ids first .. first + {HANDSHAKE_CHUNK - 1}"),
    ), "board -> radio: one chunk of the sender's code table (the slot handshake, handshake.h)",
        (Field("id", "B", doc="robot id, ascending, inside the chunk and the team"),
         Field("z0", "f", doc="that robot's z[0]: its slot is the rank of it")), "code", "n_codes",
        HANDSHAKE_CHUNK),
)
BY_NAME = {f.name: f for f in FRAMES}
BY_CODE = {f.code: f for f in FRAMES}

# Layout of a NEIGHBOUR_MSG payload (the same bytes the runtime carries over Zenoh).
MSG_ENC_F32, MSG_ENC_Q16 = 1, 2  # float32, or int16 fixed point x = q / 2^frac (int8 scheme)
MSG_HEAD: tuple[Field, ...] = (
    Field("encoding", "B", doc="MSG_ENC_F32 or MSG_ENC_Q16"),
    Field("frac", "B", doc="fraction bits for Q16 (0 for f32)"),
    Field("count", "B", doc=f"message length (hidden size), <= {MSG_MAX_ELEMS}"),
)
MSG0_EXTRA: tuple[Field, ...] = (  # after the vector, layer 0 only
    Field("z", "f", LATENT_DIM, "sender's latent code"),
    Field("v_body", "f", 2, "sender's velocity in its body frame, m/s"),
    Field("slot", "B", doc="the slot the sender holds now (slots are traded: trainer/placement.py)"),
    Field("q", "f", 2, "that slot's point of the shape, metres"),
    Field("placement", "f", 4, "sender's estimate of the shape's placement in its body frame: origin x, y, "
          "then x-axis cos, sin"),
    Field("prop", "B", doc=f"robot id the sender proposes a slot swap to; {0xFF} (0xFF): none"),
    Field("blocked", "B", doc="1: the sender's safety layer keeps it from its point (trainer/placement.py): "
          "a swap with it needs less gain; else 0"),
    Field("shape", "B", doc="epoch of the shape the sender holds (SHAPE): no swap across a switch"),
)
NO_PROPOSAL = 0xFF
MSG_HEAD_LEN = sum(f.size for f in MSG_HEAD)
MSG0_EXTRA_LEN = sum(f.size for f in MSG0_EXTRA)
assert MSG_HEAD_LEN + 4 * MSG_MAX_ELEMS + MSG0_EXTRA_LEN <= ESPNOW_MAX, "a layer-0 message must fit ESP-NOW"

# Rejection reasons, the same codes in C (PROTO_E_*) and in ERROR frames; firmware/PROTOCOL.md's
# table is generated from these lines.
ERRORS: tuple[tuple[str, str], ...] = (
    ("OK", "no error"),
    ("COBS", "a 0x00 inside the frame, or a COBS code running past its end"),
    ("OVERSIZE", "more than PROTO_WIRE_MAX wire bytes, or a payload longer than its type's largest"),
    ("SHORT", "a body shorter than version + type + CRC, or a payload shorter than its fixed part"),
    ("CRC", "CRC mismatch (checked before version and type, so noise never reads as a bad type)"),
    ("VERSION", f"a protocol version this codec does not speak (not {VERSION})"),
    ("TYPE", "unknown frame type"),
    ("LENGTH", "the payload length is not fixed part + count x record (field: the count)"),
    ("RANGE", f"a count above its maximum; EPISODE team_size 0 or above {TEAM_MAX} (or above what a "
              "board holds, with the handshake flag), id >= team_size, an undefined flag; SHAPE off its "
              "chunk grid or of another length; HANDSHAKE of another team size, off its chunk grid, sender "
              "or claim outside the team; NEIGHBOUR_MSG layer > 1; ERROR code unknown"),
    ("NOSPACE", "(encoder only) the output buffer is too small"),
    ("ORDER", "(board) a valid frame out of order: nothing but EPISODE (or HELLO) before an episode, "
              "SENSE while a tick runs, a frame only a board sends; a late, early, repeated or "
              "out-of-order NEIGHBOUR_MSG is not one (the board caches it)"),
    ("MODEL", "(board) a neighbour message whose encoding, fraction bits or length is not this model's"),
    ("CONFLICT", "(board) a neighbour message or handshake chunk carrying this board's own robot id: two "
                 "robots with one id (field: sender); sent once an episode, every such frame ignored"),
    ("TABLE", "a HANDSHAKE chunk whose code table contradicts itself (ids not ascending, outside the chunk "
              "or the team) or the board's (another code for an id it knows); refused whole"),
)
ERROR_CODE = {name: i for i, (name, _) in enumerate(ERRORS)}

HEADER_LEN = 2  # version, type
CRC_LEN = 2


def wire_len_max(body_len: int) -> int:
    """Most wire bytes a body of body_len bytes takes: COBS adds at most one byte per 254, plus one,
    then the 0x00 delimiter."""
    return body_len + body_len // 254 + 2


BODY_MAX = HEADER_LEN + max(f.max_len for f in FRAMES) + CRC_LEN
WIRE_MAX = wire_len_max(BODY_MAX)


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor ("123456789" -> 0x29B1).
    binascii.crc_hqx is this polynomial, unreflected, from a given start value."""
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    """Each run between zeros becomes (length + 1, run), runs of 254 or more split as 0xFF blocks.

    The `cobs` package's C does the work; it leaves out the empty group that firmware/core/cobs.c
    (and this codec, always) writes after a last run of a multiple of 254 bytes, so that is added."""
    out = _cobs.encode(data)
    if len(data) < 254:  # no run fills a block
        return out
    last_run = len(data) - 1 - bytes(data).rfind(0)
    return out + b"\x01" if last_run and last_run % 254 == 0 else out


def cobs_decode(data: bytes, frame: str = "?", limit: int | None = None) -> bytes:
    """COBS bytes (no delimiter) -> body; with `limit`, only as far as the first `limit` body bytes
    (a header peek), which may then come back longer than asked.

    The `cobs` package's C decodes a sound frame whole; one it refuses is walked again here, which
    names what is wrong or, for a peek, judges only the bytes the peek reads."""
    try:
        return _cobs.decode(data)
    except _cobs.DecodeError:
        return _cobs_walk(data, frame, limit)


def _cobs_walk(data: bytes, frame: str, limit: int | None) -> bytes:
    out, i, n = bytearray(), 0, len(data)
    while i < n and (limit is None or len(out) < limit):
        code = data[i]
        if code == 0 or i + code > n:
            raise ProtocolError("COBS", frame, "framing", f"code {code} at byte {i} of {n}")
        block = data[i + 1:i + code]
        if 0 in block:
            raise ProtocolError("COBS", frame, "framing", f"zero byte inside the block at {i}")
        out += block
        i += code
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def _check(frame: str, f: Field, v):
    vals = list(v) if f.count > 1 else [v]
    if len(vals) != f.count:
        raise ProtocolError("LENGTH", frame, f.name, f"{len(vals)} values, layout has {f.count}")
    for x in vals:
        if f.fmt == "f":
            if not isinstance(x, (int, float)) or isinstance(x, bool):
                raise ProtocolError("RANGE", frame, f.name, f"{x!r} is not a number")
        else:
            lim = 1 << (8 * struct.calcsize(f.fmt))
            if not isinstance(x, int) or isinstance(x, bool) or not 0 <= x < lim:
                raise ProtocolError("RANGE", frame, f.name, f"{x!r} is not an unsigned int < {lim}")
    return vals


def _pack(frame: str, fields, values: dict) -> bytes:
    out = bytearray()
    for f in fields:
        if f.name not in values and f.default is None:
            raise ProtocolError("LENGTH", frame, f.name, "missing")
        out += struct.pack(f"<{f.count}{f.fmt}", *_check(frame, f, values.get(f.name, f.default)))
    return bytes(out)


def _unpack(fields, data: bytes, off: int) -> tuple[dict, int]:
    out = {}
    for f in fields:
        vals = struct.unpack_from(f"<{f.count}{f.fmt}", data, off)
        out[f.name] = vals[0] if f.count == 1 else list(vals)
        off += f.size
    return out, off


def _ranges(fr: Frame, v: dict):
    """Semantic limits the layout alone does not express (the C decoder checks the same)."""
    n = v.get(fr.count_field) if fr.count_field else None
    if n is not None and n > fr.max_count:
        raise ProtocolError("RANGE", fr.name, fr.count_field, f"{n} > {fr.max_count}")
    if fr.name == "EPISODE":
        if not 1 <= v["team_size"] <= TEAM_MAX:
            raise ProtocolError("RANGE", fr.name, "team_size", f"{v['team_size']} not in 1..{TEAM_MAX}")
        if v["id"] >= v["team_size"]:
            raise ProtocolError("RANGE", fr.name, "id", f"{v['id']} >= team_size {v['team_size']}")
        if v.get("flags", 0) & ~EPISODE_FLAGS:
            raise ProtocolError("RANGE", fr.name, "flags", f"0x{v['flags']:02x}: only bits 0 (safety), "
                                "1 (free) and 2 (handshake) are defined")
    if fr.name == "NEIGHBOUR_MSG" and v["layer"] > 1:
        raise ProtocolError("RANGE", fr.name, "layer", f"{v['layer']} is not 0 or 1")
    if fr.name == "SHAPE":
        if not 1 <= v["team_size"] <= TEAM_MAX:
            raise ProtocolError("RANGE", fr.name, "team_size", f"{v['team_size']} not in 1..{TEAM_MAX}")
        left = v["team_size"] - v["first"]
        if v["first"] % SHAPE_CHUNK or left <= 0:
            raise ProtocolError("RANGE", fr.name, "first", f"{v['first']}: not a multiple of {SHAPE_CHUNK} "
                                f"below team_size {v['team_size']}")
        if v["n_pts"] != min(SHAPE_CHUNK, left):
            raise ProtocolError("RANGE", fr.name, "n_pts", f"{v['n_pts']}: the chunk at {v['first']} of "
                                f"{v['team_size']} points has {min(SHAPE_CHUNK, left)}")
    if fr.name == "HANDSHAKE":
        _handshake_ranges(v)
    if fr.name == "ERROR" and v["code"] >= len(ERRORS):
        raise ProtocolError("RANGE", fr.name, "code", f"{v['code']} is not an error code")


def _handshake_ranges(v: dict) -> None:
    """A HANDSHAKE chunk's header against its team (RANGE) and, once its records are read, its
    records against the chunk (TABLE); firmware/core/protocol.c checks the same."""
    n = v["team_size"]
    if not 1 <= n <= TEAM_MAX:
        raise ProtocolError("RANGE", "HANDSHAKE", "team_size", f"{n} not in 1..{TEAM_MAX}")
    if v["sender"] >= n:
        raise ProtocolError("RANGE", "HANDSHAKE", "sender", f"{v['sender']} >= team_size {n}")
    if v["claim"] != NO_CLAIM and v["claim"] >= n:
        raise ProtocolError("RANGE", "HANDSHAKE", "claim", f"{v['claim']} >= team_size {n}")
    if v["flags"] & ~HANDSHAKE_DONE:
        raise ProtocolError("RANGE", "HANDSHAKE", "flags",
                            f"0x{v['flags']:02x}: only bit 0 (done) is defined")
    if v["first"] % HANDSHAKE_CHUNK or v["first"] >= n:
        raise ProtocolError("RANGE", "HANDSHAKE", "first",
                            f"{v['first']}: not a multiple of {HANDSHAKE_CHUNK} "
                            f"below team_size {n}")
    codes = v.get("code")
    if codes is None:  # decode: the records are checked once read
        return
    last = v["first"] - 1
    for r in codes:
        i = r["id"] if isinstance(r, dict) else r
        if not last < i < min(n, v["first"] + HANDSHAKE_CHUNK):
            raise ProtocolError("TABLE", "HANDSHAKE", "code.id", f"id {i} after {last}: ids ascend inside "
                                f"{v['first']}..{min(n, v['first'] + HANDSHAKE_CHUNK) - 1}")
        last = i


def encode_body(name: str, values: dict) -> bytes:
    """The frame body (version, type, payload, CRC) before COBS."""
    if name not in BY_NAME:
        raise ProtocolError("TYPE", name, "type", f"unknown frame; known: {', '.join(BY_NAME)}")
    fr = BY_NAME[name]
    v = dict(values)
    records = []
    if fr.count_field:
        records = list(v.get(fr.record_name, []))
        if v.setdefault(fr.count_field, len(records)) != len(records):
            raise ProtocolError("LENGTH", name, fr.count_field,
                                f"{v[fr.count_field]} but {len(records)} {fr.record_name} records")
    _ranges(fr, v)
    body = bytes([VERSION, fr.code]) + _pack(name, fr.fields, v)
    for r in records:
        r = r if isinstance(r, dict) else {fr.record[0].name: r}
        body += _pack(name, fr.record, r)
    return body + struct.pack("<H", crc16_ccitt_false(body))


def encode(name: str, values: dict) -> bytes:
    """Wire bytes of one frame: COBS(body) + 0x00."""
    return cobs_encode(encode_body(name, values)) + b"\x00"


def decode_body(body: bytes) -> tuple[str, dict]:
    if len(body) > BODY_MAX:
        raise ProtocolError("OVERSIZE", "?", "length", f"{len(body)} bytes > BODY_MAX {BODY_MAX}")
    if len(body) < HEADER_LEN + CRC_LEN:
        raise ProtocolError("SHORT", "?", "length", f"{len(body)} bytes < {HEADER_LEN + CRC_LEN}")
    fr = BY_CODE.get(body[1])
    fname = fr.name if fr else f"type 0x{body[1]:02x}"
    (crc,) = struct.unpack_from("<H", body, len(body) - CRC_LEN)
    if crc != crc16_ccitt_false(body[:-CRC_LEN]):
        raise ProtocolError("CRC", fname, "crc", f"got 0x{crc:04x}, computed "
                            f"0x{crc16_ccitt_false(body[:-CRC_LEN]):04x}")
    if body[0] != VERSION:
        raise ProtocolError("VERSION", fname, "version", f"{body[0]}, this codec speaks {VERSION}")
    if fr is None:
        raise ProtocolError("TYPE", fname, "type", "unknown frame type")
    payload = body[HEADER_LEN:-CRC_LEN]
    if len(payload) > fr.max_len:
        raise ProtocolError("OVERSIZE", fr.name, "length", f"{len(payload)} bytes > {fr.max_len}")
    if len(payload) < fr.fixed_len:
        raise ProtocolError("SHORT", fr.name, "length", f"{len(payload)} bytes < fixed part {fr.fixed_len}")
    v, off = _unpack(fr.fields, payload, 0)
    n = v[fr.count_field] if fr.count_field else 0
    if fr.count_field and n > fr.max_count:
        raise ProtocolError("RANGE", fr.name, fr.count_field, f"{n} > {fr.max_count}")
    if len(payload) != fr.fixed_len + n * fr.record_len:
        raise ProtocolError("LENGTH", fr.name, fr.count_field or "length",
                            f"{len(payload)} bytes, layout needs {fr.fixed_len + n * fr.record_len}")
    _ranges(fr, v)
    if fr.count_field:
        recs = []
        for _ in range(n):
            r, off = _unpack(fr.record, payload, off)
            recs.append(r if len(fr.record) > 1 else r[fr.record[0].name])
        v[fr.record_name] = recs
        if fr.name == "HANDSHAKE":
            _handshake_ranges(v)
    return fr.name, v


def decode(wire: bytes) -> tuple[str, dict]:
    """One frame's wire bytes (the trailing 0x00 delimiter optional) -> (frame name, values)."""
    if wire.endswith(b"\x00"):
        wire = wire[:-1]
    if len(wire) > WIRE_MAX:
        raise ProtocolError("OVERSIZE", "?", "length", f"{len(wire)} wire bytes > WIRE_MAX {WIRE_MAX}")
    return decode_body(cobs_decode(wire))


def split_frames(stream: bytes) -> list[bytes]:
    """Whole frames back to back (each ending in its 0x00) -> one bytes per frame, delimiter kept."""
    return [p + b"\x00" for p in stream.split(b"\x00")[:-1]]


# Every per-tick frame (SENSE, NEIGHBOUR_MSG, ACTION) starts its fixed part with the tick, u32, and
# a NEIGHBOUR_MSG follows it with the layer: what the runtime's relays look at, at every frame.
assert all(BY_NAME[n].fields[0].name == "tick" and BY_NAME[n].fields[0].fmt == "I"
           for n in ("SENSE", "NEIGHBOUR_MSG", "ACTION"))
assert BY_NAME["NEIGHBOUR_MSG"].fields[1].name == "layer"
assert BY_NAME["SHAPE"].fields[0].name == "tick" and BY_NAME["SHAPE"].fields[1].name == "sender"
T_SHAPE = BY_NAME["SHAPE"].code
#: the frames a board broadcasts over the radio (the rest go to its host)
T_HANDSHAKE = BY_NAME["HANDSHAKE"].code
RADIO_TYPES = frozenset({BY_NAME["NEIGHBOUR_MSG"].code, T_SHAPE, T_HANDSHAKE})
assert wire_len_max(HEADER_LEN + BY_NAME["HANDSHAKE"].max_len + CRC_LEN) <= ESPNOW_MAX, \
    "a HANDSHAKE frame must fit one ESP-NOW frame"
_TICK_LAYER = struct.Struct("<IB")


def frame_head(wire: bytes) -> tuple[int, int, int]:
    """(type, tick, layer) of a frame from its first body bytes, COBS-decoded only that far and not
    checked (no CRC): for relays handling frames that a codec checks at the end.  tick is -1 for a
    frame too short to have one (a HANDSHAKE's round); layer is the radio layer of a broadcast (a
    NEIGHBOUR_MSG's, SHAPE_LAYER for a SHAPE, HANDSHAKE_LAYER for a HANDSHAKE), -1 for a frame that
    is not one."""
    try:
        b = cobs_decode(wire[:-1] if wire.endswith(b"\x00") else wire, limit=HEADER_LEN + 5)
    except ProtocolError:
        return -1, -1, -1
    if len(b) < HEADER_LEN + 4:
        return (b[1] if len(b) > 1 else -1), -1, -1
    tick, layer = _TICK_LAYER.unpack_from(b + b"\x00", HEADER_LEN)
    if b[1] == T_HANDSHAKE:  # no tick: its round
        return b[1], tick & 0xFFFF, HANDSHAKE_LAYER
    layer = layer if b[1] == BY_NAME["NEIGHBOUR_MSG"].code else SHAPE_LAYER if b[1] == T_SHAPE else -1
    return b[1], tick, layer


# ---- the layouts as struct / numpy types (for code that packs frames itself, for speed) -----------
_NP = {"B": "u1", "H": "<u2", "I": "<u4", "f": "<f4"}


def fields_struct(fields: tuple[Field, ...]) -> struct.Struct:
    return struct.Struct("<" + "".join(f"{f.count}{f.fmt}" for f in fields))


def fixed_struct(name: str) -> struct.Struct:
    """The fixed part of frame `name` (after version and type) as a struct, from the table."""
    return fields_struct(BY_NAME[name].fields)


def record_dtype(name: str):
    """One record of frame `name` as a packed numpy dtype, from the table."""
    import numpy as np

    return np.dtype([(f.name, _NP[f.fmt], (f.count,)) if f.count > 1 else (f.name, _NP[f.fmt])
                     for f in BY_NAME[name].record])


_ACTION = BY_NAME["ACTION"]
_ACTION_BODY = struct.Struct("<BB" + fields_struct(_ACTION.fields).format.lstrip("<") + "H")


def decode_action(wire: bytes) -> tuple[int, float, float]:
    """(tick, u, w) of an ACTION frame: decode()'s checks and values, without its general table walk
    (the world takes one per board per tick).  Anything else raises ProtocolError, as decode() would
    for a bad frame, and a well-formed frame of another type raises TYPE."""
    body = cobs_decode(wire[:-1] if wire.endswith(b"\x00") else wire, "ACTION")
    if len(body) != _ACTION_BODY.size or body[0] != VERSION or body[1] != _ACTION.code:
        return _not_an_action(body)
    version, code, tick, u, w, crc = _ACTION_BODY.unpack(body)
    if crc != crc16_ccitt_false(body[:-CRC_LEN]):
        return _not_an_action(body)
    return tick, u, w


def _not_an_action(body: bytes):
    name, _ = decode_body(body)  # raises what is wrong with it, if anything is
    raise ProtocolError("TYPE", name, "type", "not an ACTION frame")


# ---- NEIGHBOUR_MSG payloads -----------------------------------------------------------------------
def decode_message(layer: int, payload: bytes) -> dict:
    """One layer message's payload (a board's C builds them, protocol.c; the tests' too,
    tests/wire_messages.py) -> {"m", "frac"} and, on layer 0, the extra fields."""
    name = f"MSG{layer}"
    if len(payload) < MSG_HEAD_LEN:
        raise ProtocolError("SHORT", name, "length", f"{len(payload)} bytes < header {MSG_HEAD_LEN}")
    head, off = _unpack(MSG_HEAD, payload, 0)
    if head["encoding"] not in (MSG_ENC_F32, MSG_ENC_Q16):
        raise ProtocolError("RANGE", name, "encoding", f"{head['encoding']} is not 1 (f32) or 2 (q16)")
    if head["count"] > MSG_MAX_ELEMS:
        raise ProtocolError("RANGE", name, "count", f"{head['count']} > {MSG_MAX_ELEMS}")
    elem = 4 if head["encoding"] == MSG_ENC_F32 else 2
    need = MSG_HEAD_LEN + elem * head["count"] + (MSG0_EXTRA_LEN if layer == 0 else 0)
    if len(payload) != need:
        raise ProtocolError("LENGTH", name, "length", f"{len(payload)} bytes, layout needs {need}")
    m = list(struct.unpack_from(f"<{head['count']}{'f' if elem == 4 else 'h'}", payload, off))
    out = {"m": m, "frac": head["frac"] if elem == 2 else None}
    if layer == 0:
        extra, _ = _unpack(MSG0_EXTRA, payload, off + elem * head["count"])
        out.update(extra)
    return out


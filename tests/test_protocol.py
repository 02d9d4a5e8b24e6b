"""The wire protocol: the generated header is current, the Python codec round-trips, and the C
codec in firmware/core agrees with it byte for byte on valid frames and on the reason it rejects
corrupt ones (hypothesis-generated frames, mutations and random bytes)."""

from __future__ import annotations

import ctypes
import struct
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from wire_messages import encode_message

from swarmform.firmware import ROOT as FIRMWARE
from swarmform.spec import features, limits
from swarmform.spec import protocol as P
from swarmform.spec import protocol_header as G

HERE = Path(__file__).resolve().parent
FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(scope="module")
def clib():
    from tools import require

    require("gcc")
    from swarmform.toolchain.host import CORE, compile_shared

    src = [CORE / "protocol.c", CORE / "cobs.c", CORE / "crc16.c", HERE / "native" / "host_protocol.c"]
    lib = ctypes.CDLL(str(compile_shared(src, [CORE], "protocol")))
    for fn in ("host_error_name", "host_frame_name", "host_field_name"):
        getattr(lib, fn).restype = ctypes.c_char_p
    return lib


def c_frame(lib, wire: bytes):
    """(rc, (code, frame, field), re-encoded bytes or None) from the C codec."""
    out, n, s = (ctypes.c_uint8 * 1024)(), ctypes.c_size_t(), (ctypes.c_uint8 * 4)()
    rc = lib.host_frame_roundtrip(wire, ctypes.c_size_t(len(wire)), out, ctypes.c_size_t(1024),
                                  ctypes.byref(n), s)
    return rc, (s[0], s[1], s[2] | s[3] << 8), bytes(out[:n.value]) if rc == 0 else None


def c_msg(lib, layer: int, payload: bytes):
    out, n, s = (ctypes.c_uint8 * 512)(), ctypes.c_size_t(), (ctypes.c_uint8 * 4)()
    rc = lib.host_msg_roundtrip(layer, payload, ctypes.c_size_t(len(payload)), out, ctypes.c_size_t(512),
                                ctypes.byref(n), s)
    return rc, bytes(out[:n.value]) if rc == 0 else None


def py_status(wire: bytes):
    """The Python decoder's verdict in the C status form (code, frame type, field index)."""
    try:
        P.decode(wire)
        return None
    except P.ProtocolError as e:
        fr = P.BY_NAME.get(e.frame)
        typ = fr.code if fr else (int(e.frame[7:], 16) if e.frame.startswith("type 0x") else 0)
        names = [f.name for f in fr.fields] if fr else []
        return P.ERROR_CODE[e.code], typ, names.index(e.field) if e.field in names else 0xFFFF


# ---- hypothesis frames ---------------------------------------------------------------------------
F32 = st.floats(width=32, allow_nan=False)
U8, U16, U32 = (st.integers(0, 2**b - 1) for b in (8, 16, 32))


def _episode(n):
    return st.fixed_dictionaries({"team_size": st.just(n), "id": st.integers(0, n - 1),
                                  "z": st.lists(F32, min_size=4, max_size=4),
                                  "q": st.lists(F32, min_size=2, max_size=2),
                                  "flags": st.sampled_from([0, P.EPISODE_SAFETY])})


def _shape(n):
    """A well-formed SHAPE chunk of a team of n: its first slot a multiple of the chunk size."""
    return st.integers(0, (n - 1) // P.SHAPE_CHUNK).flatmap(lambda c: st.fixed_dictionaries({
        "tick": U32, "sender": U8, "epoch": U8, "at": U32, "team_size": st.just(n),
        "first": st.just(c * P.SHAPE_CHUNK),
        "pt": st.lists(st.lists(F32, min_size=2, max_size=2), min_size=_chunk_len(n, c),
                       max_size=_chunk_len(n, c))}))


def _chunk_len(n: int, c: int) -> int:
    return min(P.SHAPE_CHUNK, n - c * P.SHAPE_CHUNK)


NBR = st.fixed_dictionaries({"id": U8, "rel_pos": st.lists(F32, min_size=2, max_size=2), "rel_heading": F32})
FRAMES = st.one_of(
    st.tuples(st.just("HELLO"), st.fixed_dictionaries({
        "board_id": U32, "fw_version": U32, "contract_version": U16,
        "model_hash": st.lists(U8, min_size=8, max_size=8)})),
    st.tuples(st.just("EPISODE"), st.integers(1, P.TEAM_MAX).flatmap(_episode)),
    st.tuples(st.just("SENSE"), st.fixed_dictionaries({
        "tick": U32, "vel_body": st.lists(F32, min_size=2, max_size=2),
        "nbr": st.lists(NBR, max_size=P.SENSE_MAX)})),
    st.tuples(st.just("NEIGHBOUR_MSG"), st.fixed_dictionaries({
        "tick": U32, "layer": st.integers(0, 1), "sender": U8,
        "payload": st.lists(U8, max_size=P.ESPNOW_MAX)})),
    st.tuples(st.just("ACTION"), st.fixed_dictionaries({"tick": U32, "u": F32, "w": F32})),
    st.tuples(st.just("ERROR"), st.fixed_dictionaries({
        "code": st.integers(0, len(P.ERRORS) - 1), "about": U8, "detail": U16, "count": U32})),
    st.tuples(st.just("SHAPE"), st.integers(1, P.TEAM_MAX).flatmap(_shape)),
)


def _f32(v):
    """Values as float32 holds them (what a decode gives back)."""
    if isinstance(v, float):
        return struct.unpack("<f", struct.pack("<f", v))[0]
    if isinstance(v, list):
        return [_f32(x) for x in v]
    if isinstance(v, dict):
        return {k: _f32(x) for k, x in v.items()}
    return v


# ---- the one definition ---------------------------------------------------------------------------
def test_a_stale_protocol_md_is_caught_and_its_prose_kept():
    """Edits inside a generated block are stale (and rewritten); edits to the prose are not."""
    text = (FIRMWARE / G.DOC).read_text()
    stale = text.replace(f"| PROTO_TEAM_MAX | {P.TEAM_MAX} |", "| PROTO_TEAM_MAX | 32 |")
    assert stale != text and G.document(stale) == text
    prose = text.replace("## Framing", "## Framing, by hand")
    assert G.document(prose) == prose
    no_marker = text.replace(G.end_marker("errors"), "")
    with pytest.raises(ValueError, match="end generated: errors"):
        G.document(no_marker)


def test_the_document_states_every_limit_from_the_table():
    """The numbers that once drifted (433/436 bytes, team 1..32) come from the table now."""
    text = (FIRMWARE / G.DOC).read_text()
    for macro, value, _ in G.LIMITS:
        assert f"| {macro} | {value} |" in text
    assert f"N, robots in the team (1..{limits.TEAM_MAX})" in text
    assert f"EPISODE team_size 0 or above {limits.TEAM_MAX}" in text


def test_limits_come_from_one_home():
    assert (P.TEAM_MAX, P.SENSE_MAX, P.LATENT_DIM) == (limits.TEAM_MAX, limits.SENSE_MAX, limits.LATENT_DIM)
    assert P.BY_NAME["SENSE"].max_count == limits.SENSE_MAX
    z = [f for f in (*P.BY_NAME["EPISODE"].fields, *P.MSG0_EXTRA) if f.name == "z"]
    assert [f.count for f in z] == [limits.LATENT_DIM] * 2
    c = {"TEAM_MAX": P.TEAM_MAX, "SENSE_MAX_NBR": P.SENSE_MAX, "LATENT_DIM": P.LATENT_DIM}
    assert all(f"#define PROTO_{name} {value} " in G.header() for name, value in c.items())
    assert not hasattr(P, "N_MAX") and not hasattr(P, "SENSE_MAX_NBR")  # the confusable old names


def test_limits_fit_the_contract_and_one_espnow_frame():
    assert P.SENSE_MAX >= features.K_MAX
    assert features.K_MAX <= 255 and P.TEAM_MAX <= 255  # ids and counts are u8
    big0 = encode_message(0, [1.0] * P.MSG_MAX_ELEMS, z=[0.0] * 4, v_body=[0.0] * 2, slot=0)
    assert len(big0) <= P.ESPNOW_MAX
    # the whole serial frame of a hidden-32 layer-0 message fits one ESP-NOW frame too
    m0 = encode_message(0, [1.5] * 32, z=[0.0] * 4, v_body=[0.0] * 2, slot=3)
    wire = P.encode("NEIGHBOUR_MSG", {"tick": 1, "layer": 0, "sender": 3, "payload": m0})
    assert len(m0) == 3 + 32 * 4 + 52 and len(wire) <= P.ESPNOW_MAX
    # a full SHAPE chunk too (formation switching relays it over the radio)
    shape = P.encode("SHAPE", {"tick": 1, "sender": 3, "epoch": 1, "at": 9, "team_size": P.TEAM_MAX,
                               "first": 0, "pt": [[1.5, -1.5]] * P.SHAPE_CHUNK})
    assert len(shape) <= P.ESPNOW_MAX


def test_crc_and_cobs_known_answers(clib):
    assert P.crc16_ccitt_false(b"123456789") == 0x29B1
    vectors = {b"\x00": b"\x01\x01", b"\x00\x00": b"\x01\x01\x01",
               b"\x11\x22\x00\x33": b"\x03\x11\x22\x02\x33", b"\x11\x00\x00\x00": b"\x02\x11\x01\x01\x01",
               bytes(range(1, 255)): b"\xff" + bytes(range(1, 255)) + b"\x01"}
    for raw, enc in vectors.items():
        assert P.cobs_encode(raw) == enc and P.cobs_decode(enc) == raw
    assert clib.host_wire_max() == P.WIRE_MAX


def test_the_c_crc_equals_python_on_every_length(clib):
    """crc16.c (a nibble table) against protocol.py's (binascii) on the check string and random data."""
    import ctypes

    import numpy as np

    fn = clib.crc16_ccitt_false
    fn.restype, fn.argtypes = ctypes.c_uint16, [ctypes.c_char_p, ctypes.c_size_t]
    assert fn(b"123456789", 9) == 0x29B1 and fn(b"", 0) == 0xFFFF
    rng = np.random.default_rng(5)
    for n in [*range(0, 40), 254, 255, 256, 537, 538]:
        for _ in range(5):
            data = bytes(rng.integers(0, 256, n, dtype=np.uint8))
            assert fn(data, n) == P.crc16_ccitt_false(data), n


def _cobs_rule(data: bytes) -> bytes:
    """COBS as the wire writes it (firmware/core/cobs.c): each run between zeros as (length + 1, run),
    runs of 254 or more split as 0xFF blocks, an empty group after a run that fills its last block."""
    out = bytearray()
    for part in data.split(b"\x00"):
        while len(part) >= 254:
            out += b"\xff" + part[:254]
            part = part[254:]
        out.append(len(part) + 1)
        out += part
    return bytes(out)


# runs of nonzero bytes joined by zeros, the lengths around the 254-byte block edge drawn often
RUN_LENGTHS = st.one_of(st.sampled_from([0, 1, 253, 254, 255, 507, 508, 509]), st.integers(0, 300))
COBS_DATA = st.lists(st.tuples(RUN_LENGTHS, st.integers(1, 255)), max_size=4).map(
    lambda runs: b"\x00".join(bytes([b]) * n for n, b in runs))


@FAST
@given(st.one_of(COBS_DATA, st.binary(max_size=600)))
def test_cobs_the_package_the_c_and_the_rule_agree(clib, data):
    """spec/protocol.py's COBS (the `cobs` package's C, plus the empty group it leaves out) against
    the rule and against cobs.c, byte for byte, both ways."""
    size, buf = ctypes.c_size_t, ctypes.c_char_p
    clib.cobs_encode.restype, clib.cobs_encode.argtypes = size, [buf, size, buf, size]
    clib.cobs_decode.argtypes = [buf, size, buf, size, ctypes.POINTER(size)]
    enc = P.cobs_encode(data)
    assert enc == _cobs_rule(data)
    out = ctypes.create_string_buffer(P.wire_len_max(len(data)) + 1)
    n = clib.cobs_encode(data, len(data), out, len(out))
    assert out.raw[:n] == enc
    assert P.cobs_decode(enc) == data and P.cobs_decode(enc, limit=7)[:7] == data[:7]
    got, got_len = ctypes.create_string_buffer(len(data) + 1), ctypes.c_size_t()
    assert clib.cobs_decode(enc, len(enc), got, len(got), ctypes.byref(got_len)) == 0
    assert got.raw[:got_len.value] == data


@FAST
@given(st.binary(max_size=300))
def test_cobs_decode_of_any_bytes_is_the_walk(wire):
    """Any bytes, sound or not: the package's decoder gives what the walk gives (which names the
    fault when there is one), and a peek judges only the bytes it reads."""
    try:
        want = P._cobs_walk(wire, "?", None)
    except P.ProtocolError as e:
        with pytest.raises(P.ProtocolError) as got:
            P.cobs_decode(wire)
        assert str(got.value) == str(e)
    else:
        assert P.cobs_decode(wire) == want
    try:
        peek = P._cobs_walk(wire, "?", 5)
    except P.ProtocolError as e:
        with pytest.raises(P.ProtocolError) as got:
            P.cobs_decode(wire, limit=5)
        assert str(got.value) == str(e)
    else:
        assert P.cobs_decode(wire, limit=5)[:len(peek)] == peek


# ---- Python and C codecs --------------------------------------------------------------------------
@FAST
@given(FRAMES)
def test_python_round_trip(frame):
    name, values = frame
    wire = P.encode(name, values)
    assert wire.endswith(b"\x00") and b"\x00" not in wire[:-1] and len(wire) <= P.WIRE_MAX
    fr = P.BY_NAME[name]
    expect = _f32(values)
    if fr.count_field:
        expect[fr.count_field] = len(values[fr.record_name])
    assert P.decode(wire) == (name, expect)


@FAST
@given(FRAMES)
def test_c_codec_matches_python_byte_for_byte(clib, frame):
    wire = P.encode(*frame)
    rc, status, again = c_frame(clib, wire)
    assert rc == 0, status
    assert again == wire


@FAST
@given(st.integers(0, 1), st.integers(0, P.MSG_MAX_ELEMS), st.booleans(), st.data())
def test_message_payloads_match(clib, layer, count, q16, data):
    if q16:
        m = data.draw(st.lists(st.integers(-32768, 32767), min_size=count, max_size=count))
        frac = data.draw(st.integers(0, 15))
    else:
        m, frac = data.draw(st.lists(F32, min_size=count, max_size=count)), None
    extra = {} if layer else {"z": data.draw(st.lists(F32, min_size=4, max_size=4)),
                              "v_body": data.draw(st.lists(F32, min_size=2, max_size=2)),
                              "slot": data.draw(U8), "q": data.draw(st.lists(F32, min_size=2, max_size=2)),
                              "placement": data.draw(st.lists(F32, min_size=4, max_size=4)),
                              "prop": data.draw(U8)}
    payload = encode_message(layer, m, frac=frac, **extra)
    got = P.decode_message(layer, payload)
    assert got["m"] == _f32(m) and got["frac"] == frac
    assert c_msg(clib, layer, payload) == (0, payload)
    with pytest.raises(P.ProtocolError) as e:
        P.decode_message(layer, payload[:-1])
    assert e.value.code in ("LENGTH", "SHORT") and e.value.frame == f"MSG{layer}"
    assert c_msg(clib, layer, payload[:-1])[0] == P.ERROR_CODE[e.value.code]


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(FRAMES, st.lists(st.tuples(st.integers(0, 10_000), U8), min_size=1, max_size=4), st.integers(0, 3))
def test_corrupted_frames_rejected_alike(clib, frame, flips, cut):
    """Flip bytes and cut the tail of valid frames: C and Python accept or reject together, for the
    same reason, frame and field; what C accepts it re-encodes to the same bytes."""
    wire = bytearray(P.encode(*frame)[:-1])
    for at, val in flips:
        wire[at % len(wire)] = val
    wire = bytes(wire[:len(wire) - cut])
    rc, status, again = c_frame(clib, wire)
    expect = py_status(wire)
    if expect is None:
        assert rc == 0 and again == (wire if wire.endswith(b"\x00") else wire + b"\x00")
    else:
        assert (rc, status) == (expect[0], expect), (wire.hex(), P.ERRORS[expect[0]])


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(FRAMES, st.lists(st.tuples(st.integers(0, 10_000), U8), max_size=3), st.integers(-3, 3))
def test_mutated_bodies_with_valid_crc_rejected_alike(clib, frame, flips, resize):
    """Mutate the body and fix its CRC, so the checks after the CRC (version, type, lengths,
    counts, ranges) are reached: C and Python still agree."""
    body = bytearray(P.encode_body(*frame)[:-2])
    for at, val in flips:
        body[at % len(body)] = val
    body = body[:len(body) + resize] if resize < 0 else body + bytes(resize)
    wire = _wire(_recrc(bytes(body) + b"\0\0"))
    rc, status, again = c_frame(clib, wire)
    expect = py_status(wire)
    if expect is None:
        assert rc == 0 and again == wire
    else:
        assert (rc, status) == (expect[0], expect), (wire.hex(), P.ERRORS[expect[0]])


@FAST
@given(st.binary(max_size=P.WIRE_MAX + 8))
def test_random_bytes_rejected_alike(clib, wire):
    rc, status, _ = c_frame(clib, wire)
    expect = py_status(wire)
    assert (rc == 0) == (expect is None)
    if expect is not None:
        assert status == expect


# ---- corrupt input, by name ------------------------------------------------------------------------
def _body(name, values):
    return P.encode_body(name, values)


def _wire(body: bytes) -> bytes:
    return P.cobs_encode(body) + b"\x00"


def _recrc(body: bytes) -> bytes:
    return body[:-2] + struct.pack("<H", P.crc16_ccitt_false(body[:-2]))


ACTION = {"tick": 7, "u": 0.5, "w": -0.25}
EPISODE = {"team_size": 3, "id": 1, "z": [0.0] * 4, "q": [0.5, -0.25]}
EPISODE_BODY = P.encode_body("EPISODE", EPISODE)
SHAPE = {"tick": 1, "sender": 2, "epoch": 1, "at": 9, "team_size": 40, "first": 0,
         "pt": [[0.01 * k, 0.0] for k in range(P.SHAPE_CHUNK)]}
SHAPE_BODY = P.encode_body("SHAPE", SHAPE)


def _set(body: bytes, at: int, value: int) -> bytes:
    """Wire bytes of body with byte `at` replaced and the CRC made valid again."""
    return _wire(_recrc(body[:at] + bytes([value]) + body[at + 1:]))


CASES = {
    "bad crc": (_wire(_body("ACTION", ACTION)[:-1] + b"\x99"), "CRC", "ACTION", "crc"),
    "truncated": (_wire(_recrc(_body("ACTION", ACTION)[:-3] + b"\x00\x00")), "SHORT", "ACTION", "length"),
    "too short for a header": (_wire(bytes([P.VERSION]) + b"\x05\x00"), "SHORT", "?", "length"),
    "unknown type": (_wire(_recrc(bytes([P.VERSION]) + b"\x7f\x00\x00")), "TYPE", "type 0x7f", "type"),
    "wrong version": (_wire(_recrc(bytes([P.VERSION - 1]) + _body("ACTION", ACTION)[1:])), "VERSION",
                      "ACTION", "version"),
    "oversize for its type": (_wire(_recrc(_body("ACTION", ACTION)[:-2] + b"\x01\x02\x00\x00")),
                              "OVERSIZE", "ACTION", "length"),
    "oversize on the wire": (b"\x05" * (P.WIRE_MAX + 1), "OVERSIZE", "?", "length"),
    "zero inside cobs": (b"\x05\x01\x00\x03", "COBS", "?", "framing"),
    "count past its maximum": (_set(EPISODE_BODY, 2, P.TEAM_MAX + 1), "RANGE", "EPISODE", "team_size"),
    "no team": (_set(EPISODE_BODY, 2, 0x00), "RANGE", "EPISODE", "team_size"),
    "id outside the team": (_set(EPISODE_BODY, 3, 0x03), "RANGE", "EPISODE", "id"),
    "an undefined episode flag": (_set(EPISODE_BODY, 28, 0x08), "RANGE", "EPISODE", "flags"),
    # SHAPE body: version, type, tick u32, sender, epoch, at u32, team_size (byte 12), first, n_pts
    "a shape chunk off the chunk grid": (_set(SHAPE_BODY, 13, 3), "RANGE", "SHAPE", "first"),
    "a shape chunk past the team": (_set(SHAPE_BODY, 13, 2 * P.SHAPE_CHUNK), "RANGE", "SHAPE", "first"),
    "a shape chunk longer than its team": (_set(SHAPE_BODY, 12, 10), "RANGE", "SHAPE", "n_pts"),
    "a shape of no team": (_set(SHAPE_BODY, 12, 0), "RANGE", "SHAPE", "team_size"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_corrupt_input_names_frame_and_field(clib, case):
    wire, code, frame, field = CASES[case]
    with pytest.raises(P.ProtocolError) as e:
        P.decode(wire)
    assert (e.value.code, e.value.frame, e.value.field) == (code, frame, field)
    assert f"frame {frame}, field {field}" in str(e.value)
    rc, status, _ = c_frame(clib, wire)
    assert rc == P.ERROR_CODE[code] and status == py_status(wire)
    assert clib.host_error_name(rc).decode() == code
    fr = P.BY_NAME.get(frame)
    if fr is not None:
        assert clib.host_frame_name(status[1]).decode() == frame
        names = [f.name for f in fr.fields]
        assert clib.host_field_name(status[1], status[2]).decode() == (field if field in names else "-")


def test_encoder_refuses_out_of_range_fields():
    bad = [("EPISODE", {**EPISODE, "id": 3}, "id"), ("EPISODE", {**EPISODE, "q": [0.0]}, "q"),
           ("EPISODE", {**EPISODE, "team_size": 0}, "team_size"),
           ("NEIGHBOUR_MSG", {"tick": 0, "layer": 2, "sender": 0, "payload": []}, "layer"),
           ("NEIGHBOUR_MSG", {"tick": 0, "layer": 0, "sender": 0, "payload": [0] * 251}, "payload_len"),
           ("ACTION", {"tick": -1, "u": 0.0, "w": 0.0}, "tick"), ("ACTION", {"tick": 0, "u": 0.0}, "w"),
           ("SENSE", {"tick": 0, "vel_body": [0.0], "nbr": []}, "vel_body"),
           ("SHAPE", {**SHAPE, "first": 1}, "first"), ("SHAPE", {**SHAPE, "pt": SHAPE["pt"][:3]}, "n_pts"),
           ("SHAPE", {**SHAPE, "team_size": P.TEAM_MAX + 1}, "team_size")]
    for name, values, field in bad:
        with pytest.raises(P.ProtocolError) as e:
            P.encode(name, values)
        assert e.value.frame == name and e.value.field == field, (name, field, str(e.value))
    with pytest.raises(P.ProtocolError, match="frame BOGUS"):
        P.encode("BOGUS", {})
    with pytest.raises(P.ProtocolError, match="MSG0, field count"):
        encode_message(0, [0.0] * (P.MSG_MAX_ELEMS + 1), z=[0.0] * 4, v_body=[0.0] * 2, slot=0)


@FAST
@given(st.lists(st.one_of(FRAMES.map(lambda f: P.encode(*f)), st.binary(max_size=40),
                          st.just(b"\x07" * (P.WIRE_MAX + 3) + b"\x00")), max_size=6))
def test_stream_splits_at_delimiters(clib, chunks):
    """The serial receiver: frames come back at each 0x00, empty ones are skipped, and one longer
    than WIRE_MAX is dropped (-1) without touching its neighbours."""
    stream = b"".join(chunks)
    lens, out = (ctypes.c_int * 4096)(), (ctypes.c_uint8 * len(stream or b"0"))()
    n = clib.host_rx_split(stream, ctypes.c_size_t(len(stream)), lens, 4096, out)
    parts = stream.split(b"\x00")[:-1]
    expect = [-1 if len(p) > P.WIRE_MAX else len(p) for p in parts if p]
    assert list(lens[:n]) == expect
    kept = b"".join(p for p in parts if 0 < len(p) <= P.WIRE_MAX)
    assert bytes(out[:sum(x for x in expect if x > 0)]) == kept


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(-1, 1, width=32), st.floats(-1, 1, width=32),
       st.integers(0, 40), st.integers(0, 255))
def test_decode_action_agrees_with_decode(tick, u, w, at, flip):
    """The world's fast ACTION path gives decode()'s values, and refuses whatever decode() refuses
    (a flipped byte anywhere) or a frame of another type."""
    wire = P.encode("ACTION", {"tick": tick, "u": u, "w": w})
    _, v = P.decode(wire)
    assert P.decode_action(wire) == (v["tick"], v["u"], v["w"])
    bad = bytearray(wire)
    bad[at % (len(wire) - 1)] ^= flip or 1
    try:
        name, v = P.decode(bytes(bad))
    except P.ProtocolError:
        with pytest.raises(P.ProtocolError):
            P.decode_action(bytes(bad))
    else:  # (a flip the CRC cannot see: then both read the same frame)
        assert name != "ACTION" or P.decode_action(bytes(bad)) == (v["tick"], v["u"], v["w"])
    with pytest.raises(P.ProtocolError, match="not an ACTION"):
        P.decode_action(P.encode("ERROR", {"code": 1, "about": 5, "detail": 0, "count": 3}))

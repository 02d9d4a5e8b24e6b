"""NEIGHBOUR_MSG payloads built in Python, for tests: the product never builds one (a board's C does,
firmware/core/protocol.c); the tests build them to feed the boards and the codec.  The decoder,
spec.protocol.decode_message, is the product's (the relay reads a payload's shape epoch)."""

from __future__ import annotations

import struct

from swarmform.spec import protocol as P
from swarmform.spec.protocol import _pack  # the field packer with its range checks: the C's rules


def encode_message(layer: int, m, *, frac: int | None = None, z=None, v_body=None, slot=None, q=(0.0, 0.0),
                   placement=(0.0, 0.0, 1.0, 0.0), prop=P.NO_PROPOSAL, blocked=0, shape=0) -> bytes:
    """Payload bytes of one layer message: m as float32, or as int16 Q`frac` when frac is given."""
    m = list(m)
    name = f"MSG{layer}"
    if layer not in (0, 1):
        raise P.ProtocolError("RANGE", name, "layer", f"{layer} is not 0 or 1")
    if len(m) > P.MSG_MAX_ELEMS:
        raise P.ProtocolError("OVERSIZE", name, "count", f"{len(m)} > MSG_MAX_ELEMS {P.MSG_MAX_ELEMS}")
    enc = P.MSG_ENC_F32 if frac is None else P.MSG_ENC_Q16
    out = _pack(name, P.MSG_HEAD, {"encoding": enc, "frac": frac or 0, "count": len(m)})
    if enc == P.MSG_ENC_Q16:
        if not all(isinstance(q, int) and -32768 <= q <= 32767 for q in m):
            raise P.ProtocolError("RANGE", name, "m", "Q16 messages take int16 values")
        out += struct.pack(f"<{len(m)}h", *m)
    else:
        out += struct.pack(f"<{len(m)}f", *m)
    if layer == 0:
        out += _pack(name, P.MSG0_EXTRA, {"z": z, "v_body": v_body, "slot": slot, "q": q,
                                           "placement": placement, "prop": prop, "blocked": blocked,
                                           "shape": shape})
    return out

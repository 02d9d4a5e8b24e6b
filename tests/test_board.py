"""The board's control tick (firmware/core/board.c) driven by protocol frames: its m0, m1 and
action equal the policy's stages run on the contract's features (trainer.contract via
test_obs.py's reference, the same exported C policy through toolchain.host.PolicyLib), the layer
goes on at the deadline without a neighbour that has no message, a late message is kept (never
an ORDER error), and bad or out-of-order frames get ERROR frames.  The message cache and tick
label in detail: test_board_cache.py."""

from __future__ import annotations

import ctypes
import re
from pathlib import Path

import numpy as np
import pytest
from test_obs import py_observe, robot
from wire_messages import encode_message

from swarmform.export.quantize import EDGE_BITS
from swarmform.export.verify import to_fixed
from swarmform.spec import features
from swarmform.spec import protocol as P

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
K, H = features.K_MAX, 32
TIMEOUT = 20  # ms a layer waits


@pytest.fixture(scope="module", params=["f32", "int8"])
def built(request, n10_export):
    from tools import require

    require("gcc")
    from swarmform.toolchain.host import BOARD_CORE, CORE, PolicyLib, compile_shared, nn_sources

    d = n10_export(request.param)
    src = [CORE / n for n in BOARD_CORE]
    src += [*nn_sources(), d / "policy_model.c", HERE / "native" / "host_board.c"]
    lib = ctypes.CDLL(str(compile_shared(src, [CORE, d], "board")))
    for fn in ("host_board_frame", "host_board_poll", "host_board_hello"):
        getattr(lib, fn).restype = ctypes.c_size_t
    lib.host_board_errors.restype = lib.host_board_ignored.restype = ctypes.c_uint32
    policy = PolicyLib(d)
    assert policy.hidden == H and policy.k_max == K and policy.scheme == request.param
    q = None
    if request.param == "int8":  # the fixed-point formats, from the generated header
        text = (d / "policy_model.h").read_text()
        q = {k.lower(): int(v) for k, v in re.findall(r"#define POLICY_Q_(\w+) (-?\d+)", text)}
    return lib, policy, q


class Board:
    def __init__(self, lib):
        self.lib = lib
        lib.host_board_init(0xB0A4D, TIMEOUT)

    def _frames(self, out, n) -> list[tuple[str, dict]]:
        raw = bytes(out[:n])
        return [P.decode(f) for f in raw.split(b"\x00")[:-1]]

    def feed(self, name_or_wire, values=None, now=0):
        wire = P.encode(name_or_wire, values) if values is not None else name_or_wire
        out = (ctypes.c_uint8 * self.lib.host_board_out_max())()
        n = self.lib.host_board_frame(wire, ctypes.c_size_t(len(wire)), ctypes.c_uint32(now), out,
                                      ctypes.c_size_t(len(out)))
        return self._frames(out, n)

    def poll(self, now):
        out = (ctypes.c_uint8 * self.lib.host_board_out_max())()
        n = self.lib.host_board_poll(ctypes.c_uint32(now), out, ctypes.c_size_t(len(out)))
        return self._frames(out, n)


def _scene(seed: int, n: int):
    rng = np.random.default_rng(seed)
    team = max(12, n + 1)
    r = robot(rng, n, team)
    r["rel_pos"] = rng.uniform(-0.6, 0.6, (n, 2)).astype(np.float32)
    ids = rng.permutation([s for s in range(team) if s != r["slot"]])[:n]
    r["msg_slot"] = ids.astype(np.uint8)  # robot ids are the slots robots start with
    r["have"] = np.ones(n, np.uint8)
    r["target"] = r["q"].copy()  # the first tick: the placement sits on the robot, so the target is its point
    return rng, r, team


def _episode(r, team):
    return {"team_size": team, "id": r["slot"], "z": r["z"].tolist(), "q": r["q"].tolist()}


def _sense(r, tick):
    return {"tick": tick, "vel_body": r["vel_body"].tolist(),
            "nbr": [{"id": int(i), "rel_pos": p.tolist(), "rel_heading": float(h)}
                    for i, p, h in zip(r["msg_slot"], r["rel_pos"], r["rel_heading"], strict=True)]}


def _msg(tick, layer, sender, m, r=None, j=None, q=None):
    """A neighbour's message; q: the int8 formats (m is then int16, sent as Q16)."""
    extra = {} if layer else {"z": r["msg_z"][j].tolist(), "v_body": r["msg_v"][j].tolist(), "slot": sender,
                              "q": r["msg_q"][j].tolist()}
    frac = None if q is None else q[f"msg{layer}"]
    return {"tick": tick, "layer": layer, "sender": sender,
            "payload": encode_message(layer, m.tolist(), frac=frac, **extra)}


def _payload(frame, layer):
    name, v = frame
    assert name == "NEIGHBOUR_MSG" and v["layer"] == layer
    return np.array(P.decode_message(layer, bytes(v["payload"]))["m"])


def _same(got, want, q):
    """int8: bit for bit; float: to float32 rounding."""
    if q is None:
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    else:
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("seed,n", [(0, 5), (1, 20), (2, 1)])
def test_one_tick_equals_the_policy_on_the_contracts_features(built, seed, n):
    lib, policy, q = built
    rng, r, team = _scene(seed, n)
    r["prev_action"][:] = 0.0  # a fresh episode: no previous command
    late = int(rng.integers(0, n))  # this neighbour's m1 misses the deadline
    b = Board(lib)
    assert b.feed("EPISODE", _episode(r, team)) == []
    out = b.feed("SENSE", _sense(r, 7))
    kept, valid, node, edge = py_observe(r)
    if q is not None:  # the int8 board holds its features as to_fixed does
        node, edge = to_fixed(node, q["node"]), to_fixed(edge, q["edge"], EDGE_BITS)
    keep = np.flatnonzero(kept)
    m0 = policy.stage_a(node[None])[0]
    assert len(out) == 1 and out[0][1]["tick"] == 7 and out[0][1]["sender"] == r["slot"]
    _same(_payload(out[0], 0), m0, q)

    if q is None:
        m0_nbr, m1_nbr = (rng.normal(0, 1, (n, H)).astype(np.float32) for _ in range(2))
    else:
        m0_nbr, m1_nbr = (rng.integers(-3000, 3000, (n, H)).astype(np.int16) for _ in range(2))
    dt = policy.dtype
    order = rng.permutation(n)
    out = []
    for j in order:  # from everyone sensed; those beyond K_MAX are cached, not used
        out += b.feed("NEIGHBOUR_MSG", _msg(7, 0, int(r["msg_slot"][j]), m0_nbr[j], r, j, q), now=1)
    assert lib.host_board_ignored() == 0
    mask = np.zeros(K, np.uint8)
    mask[:len(keep)] = valid[keep]
    e = np.zeros((K, edge.shape[1]), policy.edge_dtype)
    e[:len(keep)] = edge[keep]
    nb0 = np.zeros((K, H), dt)
    nb0[:len(keep)] = m0_nbr[keep]
    m1 = policy.stage_b(m0[None], nb0[None], e[None], mask[None])[0]
    assert len(out) == 1
    _same(_payload(out[0], 1), m1, q)

    out = []
    for j in order:
        if j != late:
            out += b.feed("NEIGHBOUR_MSG", _msg(7, 1, int(r["msg_slot"][j]), m1_nbr[j], q=q), now=2)
    late_row = list(keep).index(late) if late in keep else None
    if late_row is not None:
        assert out == [] and b.poll(TIMEOUT) == []  # the deadline runs from the m1 send (t = 1)
        out = b.poll(TIMEOUT + 1)
    mask1 = mask.copy()
    if late_row is not None:
        mask1[late_row] = 0
    nb1 = np.zeros((K, H), dt)
    nb1[:len(keep)] = m1_nbr[keep]
    act, _ = policy.stage_c(m1[None], nb1[None], e[None], mask1[None], np.zeros((1, H), dt))
    if q is not None:
        act = act.astype(np.float32) / np.float32(32768)  # Q15 -> the ACTION frame's float
    assert [name for name, _ in out] == ["ACTION"] and out[0][1]["tick"] == 7
    _same(np.array([out[0][1]["u"], out[0][1]["w"]], np.float32), act[0], q)
    assert lib.host_board_phase() == 1 and lib.host_board_errors() == 0


def test_alone_the_tick_runs_through(built):
    lib, _, q = built
    _, r, team = _scene(3, 0)
    b = Board(lib)
    b.feed("EPISODE", _episode(r, team))
    out = b.feed("SENSE", _sense(r, 1))
    assert [(n, v.get("layer")) for n, v in out] == [("NEIGHBOUR_MSG", 0), ("NEIGHBOUR_MSG", 1),
                                                     ("ACTION", None)]


def test_missing_m0_drops_the_neighbour_at_the_deadline_and_a_late_one_is_kept(built):
    lib, _, q = built
    rng, r, team = _scene(4, 3)
    b = Board(lib)
    b.feed("EPISODE", _episode(r, team))
    b.feed("SENSE", _sense(r, 2), now=100)
    one = np.ones(H, np.float32 if q is None else np.int16)
    b.feed("NEIGHBOUR_MSG", _msg(2, 0, int(r["msg_slot"][0]), one, r, 0, q), now=101)
    assert b.poll(100 + TIMEOUT - 1) == []
    out = b.poll(100 + TIMEOUT)
    assert [n for n, _ in out] == ["NEIGHBOUR_MSG"] and out[0][1]["layer"] == 1
    late = b.feed("NEIGHBOUR_MSG", _msg(2, 0, int(r["msg_slot"][1]), one, r, 1, q), now=130)
    assert late == []  # too late for this tick: cached for the next, no ERROR
    assert b.feed("NEIGHBOUR_MSG", _msg(2, 0, int(r["msg_slot"][1]), one, r, 1, q), now=131) == []
    assert lib.host_board_ignored() == 1  # the repeat
    assert [n for n, _ in b.poll(100 + 2 * TIMEOUT)] == ["ACTION"]
    assert lib.host_board_errors() == 0


def test_deadline_survives_the_millisecond_counter_wrapping(built):
    lib, _, q = built
    _, r, team = _scene(6, 2)
    b = Board(lib)
    b.feed("EPISODE", _episode(r, team))
    b.feed("SENSE", _sense(r, 3), now=2**32 - 5)  # the deadline wraps past zero
    assert b.poll(2**32 - 1) == [] and b.poll(TIMEOUT - 6) == []
    out = b.poll(TIMEOUT - 5)  # no neighbour in layer 0: stage c has nobody to wait for
    assert [(n, v.get("layer")) for n, v in out] == [("NEIGHBOUR_MSG", 1), ("ACTION", None)]


def test_bad_and_out_of_order_frames_get_errors_and_are_counted(built):
    lib, _, q = built
    _, r, team = _scene(5, 2)
    b = Board(lib)
    errs = [b.feed("SENSE", _sense(r, 1))]  # no episode yet
    body = P.encode_body("ACTION", {"tick": 1, "u": 0.0, "w": 0.0})
    errs.append(b.feed(P.cobs_encode(body[:-1] + bytes([body[-1] ^ 0x5A])) + b"\x00"))  # bad CRC
    b.feed("EPISODE", _episode(r, team))
    errs.append(b.feed("ACTION", {"tick": 1, "u": 0.0, "w": 0.0}))  # a board's own frame
    b.feed("SENSE", _sense(r, 1))
    errs.append(b.feed("SENSE", _sense(r, 2)))  # the tick is still running
    errs.append(b.feed("NEIGHBOUR_MSG", {"tick": 1, "layer": 0, "sender": int(r["msg_slot"][0]),
                                         "payload": encode_message(1, [0.0] * H)}))  # wrong layout
    errs.append(b.feed("NEIGHBOUR_MSG", {"tick": 1, "layer": 0, "sender": int(r["msg_slot"][0]),
                                         "payload": encode_message(0, [0.0] * 8, z=[0.0] * 4,
                                                                   v_body=[0.0] * 2, slot=0)}))
    codes = [(e[0][0], P.ERRORS[e[0][1]["code"]][0], e[0][1]["count"]) for e in errs]
    assert codes == [("ERROR", "ORDER", 1), ("ERROR", "CRC", 2), ("ERROR", "ORDER", 3),
                     ("ERROR", "ORDER", 4), ("ERROR", "LENGTH", 5), ("ERROR", "MODEL", 6)]
    assert lib.host_board_errors() == 6 and lib.host_board_phase() == 2  # still waiting for m0


def test_hello_reports_identity(built):
    lib, policy, _ = built
    Board(lib)
    out = (ctypes.c_uint8 * 64)()
    n = lib.host_board_hello(out, ctypes.c_size_t(64))
    name, v = P.decode(bytes(out[:n]))
    assert name == "HELLO" and v["board_id"] == 0xB0A4D
    assert bytes(v["model_hash"]).hex() == policy.model_hash[:16]
    assert v["contract_version"] == features.CONTRACT_VERSION and v["fw_version"] == 0x000100

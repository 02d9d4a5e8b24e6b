"""runtime/engine.py: one board behind a frame interface, three backends, one state machine.

Every backend is the C board core (board.c through toolchain/board_lib.py); native runs the
export's C policy, onnx and torch supply the policy stages from Python.  They run an N=10 world
tick with the test as the radio; their actions agree with each other and with
tests/board_reference.py's board_tick, and the same bad or out-of-order frames get the same ERROR frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from wire_messages import encode_message

from swarmform.runtime import engine as En
from swarmform.spec import protocol as P

REPO = Path(__file__).resolve().parent.parent
CKPT = REPO / "tests" / "data" / "n10_reference.pt"  # the weights n10_export exports (conftest.py)
TIMEOUT = 20
H = 32


@pytest.fixture(scope="module")
def exports(n10_export):
    return {s: n10_export(s) for s in ("f32", "int8")}


@pytest.fixture(scope="module")
def gcc():
    from tools import require

    require("gcc")


def _decode_all(frames):
    return [P.decode(f) for f in frames]


# ---- an N=10 world, its frames, and the test as the radio ----------------------------------------
def _world(seed=0, n=10):
    from swarmform.hil_sim.templates import builtin
    from swarmform.hil_sim.world import World

    w = World(n, dtype=torch.float32)  # the frames carry float32: the world holds exactly those
    w.reset(builtin("hexagonal", n), seed=seed, episodes=1)
    return w


def _frames(world, tick, e=0):
    """Per robot: EPISODE and SENSE wire frames (ids are slots), and whom it senses."""
    from swarmform.trainer.observe import body_velocity

    s = world.sense()
    vb = body_velocity(world)[e]
    slot = world.slot[e].tolist()
    out = []
    for i in range(world.n):
        ids = torch.nonzero(s.mask[e, i]).flatten().tolist()
        ep = P.encode("EPISODE", {"team_size": world.n, "id": slot[i], "z": world.z[e, i].tolist(),
                                  "q": world.templates[e].points[slot[i]].tolist()})
        se = P.encode("SENSE", {"tick": tick, "vel_body": vb[i].tolist(), "nbr": [
            {"id": slot[j], "rel_pos": s.rel_pos[e, i, j].tolist(),
             "rel_heading": float(s.rel_heading[e, i, j])} for j in ids]})
        out.append((ep, se, ids))
    return out


def _tick(engines, world, tick, episode, now=0):
    """EPISODE (optional) and SENSE to every board, each NEIGHBOUR_MSG routed to the boards that
    sensed its sender; returns the (N, 2) actions."""
    frames = _frames(world, tick)
    slot_to_robot = {int(s): i for i, s in enumerate(world.slot[0].tolist())}
    heard_by = {i: [r for r, (_, _, ids) in enumerate(frames) if i in ids] for i in range(world.n)}
    queue = []
    for i, (eng, (ep, se, _)) in enumerate(zip(engines, frames, strict=True)):
        if episode:
            assert eng.feed(ep, now) == []
        queue += [(i, f) for f in eng.feed(se, now)]
    acts = {}
    while queue:
        i, wire = queue.pop(0)
        name, v = P.decode(wire)
        if name == "ACTION":
            assert v["tick"] == tick and i not in acts
            acts[i] = (v["u"], v["w"])
            continue
        assert name == "NEIGHBOUR_MSG" and slot_to_robot[v["sender"]] == i, (name, v)
        for r in heard_by[i]:
            queue += [(r, f) for f in engines[r].feed(wire, now)]
    assert sorted(acts) == list(range(world.n))
    assert all(e.errors == 0 and e.ignored == 0 for e in engines)
    return np.array([acts[i] for i in range(world.n)], np.float32)


def _run(backend, model, world_seed=0, ticks=2):
    w = _world(world_seed)
    engines = [En.open_engine(backend, model, 100 + i, TIMEOUT) for i in range(w.n)]
    out = []
    for t in range(ticks):
        a = _tick(engines, w, t + 1, episode=t == 0)
        out.append(a)
        w.step(torch.from_numpy(a)[None])
    return np.stack(out)


def _reference(world_seed=0, ticks=2):
    """board_tick (tests/board_reference.py) on the same world: tanh(mu), the deterministic action
    the C sends."""
    from board_reference import board_tick

    from swarmform.trainer.checkpoint import load_model

    actor, _ = load_model(CKPT)
    w = _world(world_seed)
    h = torch.zeros(w.n, actor.hidden)
    out = []
    for _ in range(ticks):
        mu, h = board_tick(actor, w, 0, h)
        a = torch.tanh(mu)
        out.append(a.numpy())
        w.step(a[None])
    return np.stack(out)


@pytest.fixture(scope="module")
def actions(exports, gcc):
    return {"native": _run("native", exports["f32"]), "native_int8": _run("native", exports["int8"]),
            "onnx": _run("onnx", exports["f32"]), "torch": _run("torch", CKPT),
            "ref": _reference()}


def test_the_ticks_move_the_robots(actions):
    a = actions["native"]
    assert a.shape == (2, 10, 2) and float(np.abs(a).max()) > 0.05 and float(a.std()) > 0.01
    assert not np.allclose(a[0], a[1])


def test_onnx_equals_native_f32(actions):
    np.testing.assert_allclose(actions["onnx"], actions["native"], rtol=0, atol=1e-5)


def test_torch_equals_board_tick(actions):
    np.testing.assert_allclose(actions["torch"], actions["ref"], rtol=0, atol=1e-5)
    np.testing.assert_allclose(actions["torch"], actions["native"], rtol=0, atol=1e-5)


def test_native_int8_is_near_f32(actions):
    err = float(np.abs(actions["native_int8"] - actions["native"]).max())
    assert 0 < err <= 0.1, err


def test_torch_opens_an_export_folder_through_its_manifest(exports):
    a = En.open_engine("torch", exports["f32"], 7, TIMEOUT)
    b = En.open_engine("torch", CKPT, 7, TIMEOUT)
    assert a.backend == "torch" and a.hello() == b.hello()


def test_hello_is_the_same_from_every_backend(exports, gcc):
    hellos = {b: En.open_engine(b, exports["f32"], 0xB0A4D, TIMEOUT).hello() for b in En.BACKENDS}
    assert len(set(hellos.values())) == 1, hellos
    name, v = P.decode(hellos["native"])
    fw = En.open_engine("native", exports["f32"], 0, TIMEOUT).fw_version
    board_h = (REPO / "firmware" / "core" / "board.h").read_text()
    assert f"#define BOARD_FW_VERSION 0x{fw:06X}UL" in board_h
    assert name == "HELLO" and v["board_id"] == 0xB0A4D and v["fw_version"] == fw
    ask = P.encode("HELLO", {"board_id": 0, "fw_version": 0, "contract_version": 0,
                             "model_hash": [0] * P.MODEL_HASH_BYTES})
    for b in ("native", "onnx"):  # a HELLO sent to a board asks for its own, before any episode too
        e = En.open_engine(b, exports["f32"], 0xB0A4D, TIMEOUT)
        assert e.feed(ask, 0) == [hellos[b]] and e.errors == 0


def test_bad_inputs_raise_input_errors(tmp_path, exports):
    from swarmform.spec.errors import InputError

    with pytest.raises(InputError, match="manifest.json"):
        En.open_engine("onnx", tmp_path, 0, TIMEOUT)
    with pytest.raises(InputError, match="backend"):
        En.open_engine("tflite", exports["f32"], 0, TIMEOUT)
    with pytest.raises(InputError, match="nope.pt"):
        En.open_engine("torch", tmp_path / "nope.pt", 0, TIMEOUT)
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(InputError, match="manifest.json"):
        En.open_engine("native", tmp_path, 0, TIMEOUT)


# ---- several native boards in one process ---------------------------------------------------------
def test_two_native_boards_in_one_process_are_independent(exports, gcc):
    w = _world(3)
    fr = _frames(w, 5)
    a_in = [fr[0][0], fr[0][1]]
    b_in = [fr[4][0], fr[4][1]]
    a, b = (En.open_engine("native", exports["f32"], i, TIMEOUT) for i in (1, 2))
    got_a, got_b = [], []
    for x, y in zip(a_in, b_in, strict=True):  # interleaved
        got_a += a.feed(x, 0)
        got_b += b.feed(y, 0)
    got_a += a.poll(TIMEOUT)
    got_b += b.poll(TIMEOUT)
    got_a += a.poll(2 * TIMEOUT)
    got_b += b.poll(2 * TIMEOUT)
    for inputs, got in ((a_in, got_a), (b_in, got_b)):
        fresh = En.open_engine("native", exports["f32"], 9, TIMEOUT)
        want = [f for x in inputs for f in fresh.feed(x, 0)] + fresh.poll(TIMEOUT) + fresh.poll(2 * TIMEOUT)
        assert got == want
        assert [n for n, _ in _decode_all(got)] == ["NEIGHBOUR_MSG", "NEIGHBOUR_MSG", "ACTION"]
    assert got_a != got_b


# ---- ERROR parity: the same bad frames get the same answers -------------------------------------------
def _body(type_code, payload, version=P.VERSION, crc_xor=0):
    body = bytes([version, type_code]) + payload
    crc = P.crc16_ccitt_false(body) ^ crc_xor
    return P.cobs_encode(body + crc.to_bytes(2, "little")) + b"\x00"


def _bad_inputs():
    z = [0.1, -0.2, 0.3, 0.4]
    ep = P.encode("EPISODE", {"team_size": 6, "id": 2, "z": z, "q": [0.5, 0.0]})
    nbr = [{"id": i, "rel_pos": [0.1 * i, -0.05 * i], "rel_heading": 0.2 * i} for i in (0, 1, 3, 4)]
    sense = P.encode("SENSE", {"tick": 9, "vel_body": [0.01, 0.0], "nbr": nbr})

    def msg(tick=9, layer=0, sender=1, payload=None):
        if payload is None:
            payload = (encode_message(0, [0.5] * H, z=z, v_body=[0.0, 0.0], slot=sender) if layer == 0
                       else encode_message(1, [0.25] * H))
        return P.encode("NEIGHBOUR_MSG", {"tick": tick, "layer": layer, "sender": sender, "payload": payload})

    good_action = P.encode_body("ACTION", {"tick": 1, "u": 0.0, "w": 0.0})
    rng = np.random.default_rng(0)
    seq = [
        b"\x00", b"\x01\x00", b"\x05\x01\x02\x00", bytes([0xFF] * 500) + b"\x00",  # garbage
        P.cobs_encode(good_action[:-1] + bytes([good_action[-1] ^ 0x5A])) + b"\x00",  # bad CRC
        sense,  # before any EPISODE
        msg(),
        _body(0x02, bytes([0, 0]) + b"\x00" * 16),  # team_size 0
        _body(0x02, bytes([3, 3]) + b"\x00" * 28),  # slot >= team_size
        _body(0x03, b"\x00" * 12 + bytes([40])),  # n_nbr above its maximum
        _body(0x03, b"\x00" * 12 + bytes([2]) + b"\x00" * 13),  # length mismatch
        _body(0x03, b"\x00" * 5),  # short payload
        _body(0x05, b"\x00" * 12, version=P.VERSION + 1),
        _body(0x77, b"\x00" * 4),
        _body(0x06, bytes([99, 0, 0, 0, 0, 0, 0, 0])),  # unknown error code
        _body(0x04, b"\x00" * 4 + bytes([2, 1, 0])),  # layer 2
        _body(0x05, b"\x00" * 13),  # ACTION too long
        ep,
        P.encode("ACTION", {"tick": 1, "u": 0.0, "w": 0.0}),  # a board's own frame
        msg(),  # before SENSE: cached for the tick
        sense,
        sense,  # the tick is running
        msg(tick=8),  # a sender whose clock runs ahead: cached (replaces the first copy)
        msg(sender=9),  # not sensed: cached too (it may be kept next tick)
        msg(payload=encode_message(0, list(range(H)), frac=8, z=z, v_body=[0, 0], slot=1)),  # Q16
        msg(payload=encode_message(0, [0.5] * 8, z=z, v_body=[0, 0], slot=1)),  # wrong count
        msg(payload=encode_message(1, [0.5] * H)),  # layer-1 layout on layer 0
        msg(payload=bytes([7, 0, H]) + b"\x00" * (4 * H + 25)),  # unknown encoding
        msg(payload=b"\x01\x00"),  # short
        msg(payload=bytes([1, 3, H]) + b"\x00" * (4 * H + 25)),  # frac on f32
        msg(layer=1, sender=3),  # early layer 1: kept
        msg(layer=1, sender=3),  # repeat: ignored
        msg(sender=0), msg(sender=0),  # the second ignored
        msg(sender=1), msg(sender=3),
        msg(sender=4),  # the last m0: m1 goes out
        msg(sender=4),  # layer 0 while waiting for m1
        msg(layer=1, sender=0), msg(layer=1, sender=1), msg(layer=1, sender=4),  # ACTION
        msg(layer=1, sender=4),  # after the tick
    ]
    seq += [bytes(rng.integers(0, 256, int(rng.integers(1, 60)), dtype=np.uint8)) + b"\x00"
            for _ in range(100)]
    return seq


def test_errors_are_the_same_from_python_and_native(exports, gcc):
    py = En.open_engine("onnx", exports["f32"], 3, TIMEOUT)
    nat = En.open_engine("native", exports["f32"], 3, TIMEOUT)
    kinds = []
    for i, wire in enumerate(_bad_inputs()):
        a, b = py.feed(wire, i), nat.feed(wire, i)
        names = [n for n, _ in _decode_all(b)]
        if names and names[0] == "ERROR":
            assert a == b, (i, wire, _decode_all(a), _decode_all(b))  # code, about, detail, count
            kinds.append(P.decode(b[0])[1]["code"])
        else:
            assert [n for n, _ in _decode_all(a)] == names, i
        assert (py.errors, py.ignored) == (nat.errors, nat.ignored), i
    codes = {P.ERRORS[c][0] for c in kinds}
    assert {"COBS", "OVERSIZE", "SHORT", "CRC", "VERSION", "TYPE", "LENGTH", "RANGE", "ORDER",
            "MODEL"} <= codes, codes
    assert nat.ignored == 6 and nat.errors > 100  # repeats and older copies, never ERROR


# ---- the deadline path --------------------------------------------------------------------------------
def test_a_missing_m0_is_dropped_at_the_deadline_alike(exports, gcc):
    w = _world(1)
    fr = _frames(w, 3)
    i = max(range(w.n), key=lambda r: len(fr[r][2]))  # the robot sensing the most
    ids = fr[i][2]
    assert len(ids) >= 3
    slots = w.slot[0].tolist()
    others = [En.open_engine("native", exports["f32"], 50 + j, TIMEOUT) for j in range(w.n)]
    m0 = {}
    for j, eng in enumerate(others):  # the neighbours' real m0 and m1 messages
        eng.feed(fr[j][0], 0)
        m0[j] = eng.feed(fr[j][1], 0)[0]
    late = ids[1]
    results = {}
    for backend in ("onnx", "native"):
        eng = En.open_engine(backend, exports["f32"], 1, TIMEOUT)
        eng.feed(fr[i][0], 100)
        out = eng.feed(fr[i][1], 100)
        for j in ids:
            if j != late:
                out += eng.feed(m0[j], 101)
        assert eng.poll(100 + TIMEOUT - 1) == []
        out += eng.poll(100 + TIMEOUT)  # m1 without the late neighbour
        assert [(n, v.get("layer")) for n, v in _decode_all(out)][-1] == ("NEIGHBOUR_MSG", 1)
        # too late for this tick: cached for the next one, never an ERROR
        assert eng.feed(m0[late], 100 + TIMEOUT + 1) == []
        m1 = P.encode("NEIGHBOUR_MSG", {"tick": 3, "layer": 1, "sender": slots[ids[0]],
                                        "payload": encode_message(1, [0.3] * H)})
        out += eng.feed(m1, 100 + TIMEOUT + 2)
        assert eng.poll(100 + 2 * TIMEOUT - 1) == []
        out += eng.poll(100 + 2 * TIMEOUT)  # ACTION without the m1s still missing
        results[backend] = _decode_all(out)
        assert [n for n, _ in results[backend]] == ["NEIGHBOUR_MSG"] * 2 + ["ACTION"]
        assert eng.errors == 0
    for (na, va), (_, vb) in zip(results["onnx"], results["native"], strict=True):
        if na == "ACTION":
            np.testing.assert_allclose([va["u"], va["w"]], [vb["u"], vb["w"]], atol=1e-5)
        else:
            ma = P.decode_message(va["layer"], bytes(va["payload"]))
            mb = P.decode_message(vb["layer"], bytes(vb["payload"]))
            np.testing.assert_allclose(ma.pop("m"), mb.pop("m"), atol=1e-5)
            assert ma == mb


@pytest.mark.parametrize("backend", ["native", "onnx"])
def test_the_native_and_onnx_paths_never_load_trainer_or_export(exports, gcc, backend):
    """(torch itself comes in with hil_sim, whose package imports its World.)"""
    import subprocess
    import sys

    code = ("import sys; from swarmform.runtime.engine import open_engine; "
            f"e = open_engine({backend!r}, {str(exports['f32'])!r}, 1, 20); e.hello(); "
            "bad = sorted(m for m in sys.modules if m.startswith(('swarmform.trainer', 'swarmform.expo'))); "
            "print(bad); sys.exit(1 if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr


def test_a_failing_python_stage_raises_from_feed(exports, gcc):
    """A stage that raises inside the C call is not swallowed by ctypes: feed raises it."""
    eng = En.open_engine("onnx", exports["f32"], 1, TIMEOUT)
    w = _world(2)
    ep, se, _ = _frames(w, 1)[0]
    assert eng.feed(ep, 0) == []

    def broken(node):
        raise RuntimeError("stage a exploded")

    eng.stages.stage_a = broken
    with pytest.raises(RuntimeError, match="stage a exploded"):
        eng.feed(se, 0)


def test_there_is_one_board_state_machine():
    """No Python copy of board.c: the engines hold no phase logic and no frame decoder."""
    text = (REPO / "runtime" / "engine.py").read_text()
    for marker in ("WAIT_M0", "WAIT_SENSE", "def _decode", "crc16", "cobs"):
        assert marker not in text, marker


def test_a_team_beyond_the_role_code_runs_alike(exports, gcc):
    """A slot past the contract's ROLE_SLOTS: an all-zero role, the same with Python and C stages."""
    team = min(P.TEAM_MAX, 40)
    ep = P.encode("EPISODE", {"team_size": team, "id": team - 1, "z": [0.3, -0.1, 0.2, 0.0],
                              "q": [0.4, 0.0]})
    se = P.encode("SENSE", {"tick": 4, "vel_body": [0.05, 0.01], "nbr": [
        {"id": 2, "rel_pos": [0.3, 0.1], "rel_heading": 0.5},
        {"id": 38, "rel_pos": [-0.2, 0.25], "rel_heading": -1.0}]})
    got = {}
    for backend in ("onnx", "native"):
        eng = En.open_engine(backend, exports["f32"], 1, TIMEOUT)
        assert eng.feed(ep, 0) == []
        out = eng.feed(se, 0)
        assert len(out) == 1 and eng.errors == 0
        got[backend] = P.decode_message(0, bytes(P.decode(out[0])[1]["payload"]))
    np.testing.assert_allclose(got["onnx"].pop("m"), got["native"].pop("m"), atol=1e-5)
    assert got["onnx"] == got["native"]


@pytest.mark.parametrize("backend", ["native", "onnx"])
def test_feed_all_equals_feeding_each_frame_in_turn(exports, gcc, backend):
    """A host hands a board a radio batch in one call (board_lib_on_frames): the frames it sends
    back, ERRORs for a bad frame in the middle included, are those of feeding the frames one by one."""
    w = _world(3)
    frames = _frames(w, 1)
    one = [En.open_engine(backend, exports["f32"], 100 + i, TIMEOUT) for i in range(w.n)]
    many = [En.open_engine(backend, exports["f32"], 100 + i, TIMEOUT) for i in range(w.n)]
    out: dict[int, list[bytes]] = {}
    for i, (ep, se, _) in enumerate(frames):
        for e in (one[i], many[i]):
            assert e.feed(ep, 0) == []
        out[i] = one[i].feed(se, 0)
        assert many[i].feed(se, 0) == out[i]
    bad = _body(P.BY_NAME["NEIGHBOUR_MSG"].code, b"\x01\x00\x00\x00", crc_xor=1)
    for _layer in range(2):
        sent = {i: [f for f in out[i] if P.decode(f)[0] == "NEIGHBOUR_MSG"] for i in range(w.n)}
        out = {}
        for r, (_, _, ids) in enumerate(frames):
            stream = [f for j in ids for f in sent[j]]
            stream[1:1] = [bad]  # an ERROR in the middle, and the frames after it still taken
            got = [f for wire in stream for f in one[r].feed(wire, 0)]
            assert many[r].feed_all(b"".join(stream), 0) == got
            out[r] = got
    assert all(P.decode(f)[0] in ("ACTION", "ERROR") for fs in out.values() for f in fs)
    assert sum(P.decode(f)[0] == "ACTION" for fs in out.values() for f in fs) == w.n
    assert [e.errors for e in many] == [e.errors for e in one] and min(e.errors for e in one) == 2

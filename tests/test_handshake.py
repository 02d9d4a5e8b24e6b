"""The slot handshake on the board (firmware/core/handshake.c, in board.c's state machine): the C
boards against their batched twin (trainer/handshake.py) on the same radio draws, the go, and bad
input refused by code while the board keeps going."""

from __future__ import annotations

import numpy as np
import pytest

from swarmform.hil_sim.radio import RadioConfig, handshake_lost
from swarmform.hil_sim.server import EpisodeServer
from swarmform.hil_sim.templates import builtin
from swarmform.runtime.handshake_relay import relay_handshake, start_frames
from swarmform.runtime.switching import points_frames
from swarmform.spec import protocol as P
from swarmform.toolchain.board_lib import Board, native_lib
from swarmform.trainer.handshake import ROUND_STEPS, run_handshake

PHASE_HANDSHAKE = 4  # board_phase_t's BOARD_HANDSHAKE


@pytest.fixture(scope="module")
def lib(n10_export):
    return native_lib(n10_export("f32"))


def _team(lib, srv: EpisodeServer) -> list[Board]:
    boards = [Board(lib, i, 50) for i in range(srv.n)]
    for i, b in enumerate(boards):
        for w in start_frames(srv.n, i, srv.latent(i), srv.shape_points(), 0):
            assert b.feed(w, 0) == []
    return boards


@pytest.mark.parametrize("n, loss, episodes", [(10, 0.0, 3), (10, 0.5, 4), (10, 0.9, 3), (21, 0.5, 2),
                                               (100, 0.2, 1), (100, 0.5, 2)])
def test_the_boards_equal_their_batched_twin_on_the_same_draws(lib, n, loss, episodes):
    """Claims, finals, rounds, conflicts, revisions and chunks sent: the C boards on the in-process
    relay and the batched twin, episode by episode, on hil_sim.radio.handshake_lost's draws; and the
    claims are the world's ranks (the twin batches the episodes together).  N = 100 at loss 0.5: a
    done table of three chunks heard in part (the relay refuses a board that sends twice a step)."""
    cfg = RadioConfig(loss=loss)
    servers = [EpisodeServer(builtin("hexagonal", n), 0, e, 1, radio=cfg) for e in range(episodes)]
    z0 = np.array([[s.latent(i)[0] for i in range(n)] for s in servers], dtype=np.float32)
    hear = np.stack([s.radio.in_range for s in servers])
    lost = None if loss == 0 else (lambda e, k: handshake_lost(cfg, n, 0, e, k))
    twin = run_handshake(z0, hear, lost, ROUND_STEPS, 20_000)
    for e, srv in enumerate(servers):
        run = relay_handshake(_team(lib, srv), srv.radio.in_range,
                              None if lost is None else (lambda k, e=e: lost(e, k)))
        r = run.reports
        assert run.claims == srv.slots.tolist() == twin.slot[e].tolist()
        assert [x["finished"] for x in r] == twin.final[e].tolist() == [True] * n
        assert [x["round"] for x in r] == twin.rounds[e].tolist()
        assert sum(x["conflicts"] for x in r) == twin.conflicts[e]
        assert sum(x["revisions"] for x in r) == twin.revisions[e]
        assert run.frames == twin.frames[e] and run.steps == twin.steps[e]


def test_a_split_team_claims_provisionally_like_the_twin(lib):
    """Two groups out of each other's range never complete: each board claims its rank among the
    codes it knows after 2N + 2 rounds (provisional), the same in C and in the twin, and two robots
    end up claiming one slot (recorded, not corrected)."""
    n = 5
    z0 = np.array([[0.3, -1.0, 0.8, 0.1, -0.4]], dtype=np.float32)
    hear = np.zeros((1, n, n), dtype=bool)
    for a, b in ((0, 1), (1, 2), (3, 4)):
        hear[0, a, b] = hear[0, b, a] = True
    boards = [Board(lib, i, 50) for i in range(n)]
    for i, b in enumerate(boards):
        for w in start_frames(n, i, [float(z0[0, i]), 0.0, 0.0, 0.0], np.zeros((n, 2)), 0):
            b.feed(w, 0)
    run = relay_handshake(boards, hear[0], max_steps=400)
    twin = run_handshake(z0, hear, None, ROUND_STEPS, 400)
    assert run.claims == twin.slot[0].tolist() == [1, 0, 2, 1, 0]
    assert not any(x["finished"] for x in run.reports) and all(x["provisional"] for x in run.reports)
    assert [x["round"] for x in run.reports] == twin.rounds[0].tolist()


def test_every_chunk_fits_one_espnow_frame_at_team_max(lib):
    """A done table of 254 robots goes out as six chunks, each a whole wire frame of at most 250 B."""
    n = P.TEAM_MAX
    b = Board(lib, 7, 50)
    for w in start_frames(n, 7, [0.5, 0, 0, 0], np.zeros((n, 2)), 0):
        assert b.feed(w, 0) == []
    others = [P.encode("HANDSHAKE", {"round": 0, "sender": 8, "team_size": n, "flags": 0, "claim": P.NO_CLAIM,
                                     "first": f, "code": [{"id": i, "z0": 0.001 * i} for i in
                                                          range(f, min(n, f + P.HANDSHAKE_CHUNK)) if i != 7]})
              for f in range(0, n, P.HANDSHAKE_CHUNK)]
    first = b.poll(0)  # round 0: only its own code
    assert len(first) == 1
    for w in others:
        assert b.feed(w, 1) == []
    sent = []
    while chunks := b.poll(2):  # the round is complete (its one neighbour sent): the whole table
        sent += chunks
    assert len(sent) == 6 and max(len(w) for w in sent) <= P.ESPNOW_MAX
    heads = [P.decode(w)[1] for w in sent]
    assert all(h["flags"] == P.HANDSHAKE_DONE for h in heads) and sum(h["n_codes"] for h in heads) == n
    assert b.handshake["claim"] == sum(1 for i in range(n) if i != 7 and 0.001 * i < 0.5)


def _board_in_handshake(lib, n: int = 3, z0: float = 0.25) -> Board:
    b = Board(lib, 0, 50)
    for w in start_frames(n, 0, [z0, 0, 0, 0], np.array([[0.1 * i, 0.0] for i in range(n)]), 0):
        b.feed(w, 0)
    assert b.phase == PHASE_HANDSHAKE
    return b


def _chunk(**kw) -> bytes:
    v = {"round": 0, "sender": 1, "team_size": 3, "flags": 0, "claim": P.NO_CLAIM, "first": 0,
         "code": [{"id": 1, "z0": -0.5}]}
    v.update(kw)
    return P.encode("HANDSHAKE", v)


def _forged(values: dict, records: list[tuple[int, float]], count: int | None = None, cut: int = 0) -> bytes:
    """A HANDSHAKE chunk built past the encoder's checks (a forger's, or noise that kept its CRC):
    `count` records announced, the payload `cut` bytes short."""
    import struct

    body = bytes([P.VERSION, P.T_HANDSHAKE]) + P.fixed_struct("HANDSHAKE").pack(
        *(values[k] for k in ("round", "sender", "team_size", "flags", "claim", "first")),
        len(records) if count is None else count) + b"".join(struct.pack("<Bf", i, z) for i, z in records)
    body = body[:len(body) - cut]
    return P.cobs_encode(body + struct.pack("<H", P.crc16_ccitt_false(body))) + b"\x00"


def _error(frames: list[bytes]) -> tuple[str, str, str]:
    assert len(frames) == 1
    name, v = P.decode(frames[0])
    assert name == "ERROR"
    return P.ERRORS[v["code"]][0], v["about"], v["detail"]


HEAD = {"round": 0, "sender": 1, "team_size": 3, "flags": 0, "claim": P.NO_CLAIM, "first": 0}
F = {f.name: k for k, f in enumerate(P.BY_NAME["HANDSHAKE"].fields + P.BY_NAME["HANDSHAKE"].record)}
BAD = {
    "truncated in its records": (_forged(HEAD, [(1, 0.0), (2, 0.1)], cut=3), "LENGTH", F["n_codes"]),
    "truncated in its header": (_forged(HEAD, [], cut=4), "SHORT", None),
    "oversized": (_forged(HEAD, [(1, 0.0)] * 60), "OVERSIZE", None),
    "another team size": (_chunk(team_size=4), "RANGE", F["team_size"]),
    "ids not ascending": (_forged(HEAD, [(2, 0.1), (1, 0.2)]), "TABLE", F["id"]),
    "an id twice": (_forged(HEAD, [(1, 0.1), (1, 0.2)]), "TABLE", F["id"]),
    "an id outside the team": (_forged({**HEAD, "team_size": 3}, [(3, 0.1)]), "TABLE", F["id"]),
    "a code that is not a number": (_chunk(code=[{"id": 1, "z0": float("nan")}]), "TABLE", F["z0"]),
    "another code for an id it knows": (_chunk(code=[{"id": 0, "z0": 0.75}]), "TABLE", F["z0"]),
    "its own id from another robot": (_chunk(sender=0), "CONFLICT", F["sender"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_chunk_is_refused_by_code_and_the_board_goes_on(lib, case):
    wire, code, field = BAD[case]
    b = _board_in_handshake(lib)
    before = b.errors
    got, about, detail = _error(b.feed(wire, 1))
    assert got == code and b.errors == before + 1
    if field is not None:
        assert (about, detail) == (P.T_HANDSHAKE, field)
    # nothing of it was merged, and good chunks still are
    assert b.feed(_chunk(sender=1, code=[{"id": 1, "z0": -0.5}]), 2) == []
    assert b.feed(_chunk(sender=2, code=[{"id": 2, "z0": 0.9}], round=0), 3) == []
    sent = []
    while chunks := b.poll(4):
        sent += chunks
    assert P.decode(sent[0])[1]["flags"] == P.HANDSHAKE_DONE and b.handshake["claim"] == 1


def test_the_python_codec_refuses_what_the_c_refuses():
    for case in ("ids not ascending", "an id twice", "an id outside the team"):
        with pytest.raises(P.ProtocolError) as e:
            P.decode(BAD[case][0])
        assert (e.value.code, e.value.field) == ("TABLE", "code.id")
    with pytest.raises(P.ProtocolError) as e:
        _chunk(first=5)
    assert (e.value.code, e.value.field) == ("RANGE", "first")


def test_the_go_starts_the_episode_at_the_claimed_slot_and_point(lib):
    """A SENSE before the shape is whole is refused (the board has no point to drive to); the first
    SENSE after it is the go: the layer-0 message carries the claim and its point, and handshake
    chunks after the go are ignored, counted."""
    n = 3
    b = Board(lib, 0, 50)
    b.feed(P.encode("EPISODE", {"team_size": n, "id": 0, "z": [0.25, 0, 0, 0],
                                "flags": P.EPISODE_HANDSHAKE}), 0)
    sense = P.encode("SENSE", {"tick": 0, "vel_body": [0.0, 0.0], "nbr": []})
    assert _error(b.feed(sense, 1)) == ("ORDER", P.T_SHAPE, P.BY_NAME["SHAPE"].fields.index(
        next(f for f in P.BY_NAME["SHAPE"].fields if f.name == "n_pts")))
    pts = np.array([[0.1, 0.0], [0.2, 0.0], [0.3, 0.0]])
    for w in points_frames(pts, epoch=0, at=0, tick=0):
        assert b.feed(w, 2) == []
    b.feed(_chunk(sender=1, code=[{"id": 1, "z0": -0.5}]), 3)
    b.feed(_chunk(sender=2, code=[{"id": 2, "z0": 0.9}]), 3)
    while b.poll(4):
        pass
    assert b.handshake["claim"] == 1 and b.handshake["finished"]
    out = [P.decode(w) for w in b.feed(sense, 5)]
    m0 = next(v for name, v in out if name == "NEIGHBOUR_MSG" and v["layer"] == 0)
    msg = P.decode_message(0, bytes(m0["payload"]))
    assert m0["sender"] == 0 and msg["slot"] == 1 and msg["q"] == pytest.approx([0.2, 0.0])
    ignored = b.ignored
    assert b.feed(_chunk(sender=2, code=[{"id": 2, "z0": 0.9}]), 6) == [] and b.ignored == ignored + 1
    assert b.handshake["claim"] == 1 and b.handshake["finished"]


def test_a_chunk_before_any_episode_is_ignored_not_refused(lib):
    """A radio hears anyone: a faster neighbour's chunk before this board's EPISODE is no error."""
    b = Board(lib, 0, 50)
    before = b.ignored
    assert b.feed(_chunk(sender=1), 0) == [] and b.ignored == before + 1 and b.errors == 0


def test_a_neighbours_message_before_the_own_sense_is_the_go_and_is_kept(lib, n10_export):
    """On free-running clocks a neighbour can tick first: its layer-0 message starts this board's
    episode (the go has come) and is cached, so the board's first tick uses it without waiting."""
    from wire_messages import encode_message

    b = _board_in_handshake(lib)
    b.feed(_chunk(sender=1, code=[{"id": 1, "z0": -0.5}]), 1)
    b.feed(_chunk(sender=2, code=[{"id": 2, "z0": 0.9}]), 1)
    while b.poll(2):
        pass
    msg = P.encode("NEIGHBOUR_MSG", {"tick": 0, "layer": 0, "sender": 1, "payload": list(encode_message(
        0, [0.0] * 32, z=[-0.5, 0, 0, 0], v_body=[0.0, 0.0], slot=0, q=[0.1, 0.0], placement=[0, 0, 1, 0],
        prop=255))})
    assert b.feed(msg, 3) == [] and b.phase != PHASE_HANDSHAKE and b.handshake["claim"] == 1
    sense = P.encode("SENSE", {"tick": 0, "vel_body": [0.0, 0.0], "nbr": [
        {"id": 1, "rel_pos": [0.05, 0.0], "rel_heading": 0.0}]})
    out = [P.decode(w)[0] for w in b.feed(sense, 4)]
    assert out == ["NEIGHBOUR_MSG", "NEIGHBOUR_MSG"]  # m0, then m1 at once: neighbour 1's m0 was in

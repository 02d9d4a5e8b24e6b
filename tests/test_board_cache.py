"""board.c's neighbour-message cache and tick label (firmware/core/board.h), seen from the stages:
a CallbackBoard whose three policy stages are Python records, so each test reads the exact mask,
edge features and neighbour messages stages b and c got.  Expected edges come from the contract
(trainer.contract.build_edges with msg_age, with_age), so the C is held to the Python rules the
batched model mirrors: a late, early, repeated or out-of-order message is never an ORDER error;
ages, A_MAX expiry, the Lamport label, eviction and restarts."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from wire_messages import encode_message

from swarmform.spec import features
from swarmform.spec import protocol as P
from swarmform.trainer import contract, contract_c

H, K, ND, ED = 8, features.K_MAX, features.NODE_DIM, features.EDGE_DIM
A_MAX = features.A_MAX
AGE = ED - 1  # msg_age: the last edge feature
CACHE = K + 4  # board.h's BOARD_CACHE default (POLICY_K_MAX + 4)
TIMEOUT = 20  # ms a layer waits
F32 = np.float32


@pytest.fixture(scope="module")
def lib():
    from tools import require

    require("gcc")
    from swarmform.toolchain.board_lib import callback_lib

    return callback_lib(contract_c.header(), H, "ab" * 8, K, ND, ED)


class Record:
    """Policy stages that return fixed outputs and keep copies of everything they are given."""

    backend = "record"

    def __init__(self):
        self.b: list[dict] = []
        self.c: list[dict] = []

    def stage_a(self, node):
        return np.full((1, H), 0.5, F32)

    def stage_b(self, m0_own, m0_nbr, edge, mask):
        self.b.append({"m": m0_nbr[0].copy(), "edge": edge[0].copy(), "mask": mask[0].copy()})
        return np.full((1, H), 0.25, F32)

    def stage_c(self, m1_own, m1_nbr, edge, mask, h):
        self.c.append({"m": m1_nbr[0].copy(), "edge": edge[0].copy(), "mask": mask[0].copy()})
        return np.array([[0.125, -0.5]], F32), h


def m_of(sender: int, tick: int, layer: int) -> np.ndarray:
    """A message vector that names its sender, tick and layer (float32, as the wire carries it)."""
    return np.full(H, 100.0 * layer + sender + tick / 1000.0, F32)


def v_of(sender: int, tick: int):
    return [0.01 * sender, -0.002 * tick]


def z_of(sender: int, tick: int):
    return [0.1 * sender, 0.01 * tick, -0.3, 0.7]


class Rig:
    """One board (own slot 0) in a team; neighbours are slots 1.. at fixed sensed poses."""

    def __init__(self, lib, team: int = 8):
        from swarmform.toolchain.board_lib import CallbackBoard

        self.st = Record()
        self.board = CallbackBoard(lib, self.st, 7, TIMEOUT)
        self.team = team
        self.d_row = [0.0] + [0.2 + 0.05 * j for j in range(1, team)]
        self.vel = [0.03, -0.01]
        # own point at the origin, sender j's at (d_row[j], 0): the desired distance is d_row[j]
        assert self.feed("EPISODE", {"team_size": team, "id": 0, "z": [0.5, -0.5, 0.25, 0.0],
                                     "q": [0.0, 0.0]}) == []

    def pose(self, sender: int):
        return [0.05 * sender, 0.3 - 0.02 * sender], 0.1 * sender - 0.4

    def feed(self, name, values, now=0):
        return [P.decode(f) for f in self.board.feed(P.encode(name, values), now)]

    def poll(self, now):
        return [P.decode(f) for f in self.board.poll(now)]

    def finish(self, t0):
        """Both layer deadlines of a tick sensed at t0 pass: its ACTION."""
        out = self.poll(t0 + TIMEOUT) + self.poll(t0 + 2 * TIMEOUT)
        assert names(out)[-1][0] == "ACTION", names(out)
        return out

    def sense(self, tick, ids, now=0):
        nbr = [{"id": j, "rel_pos": self.pose(j)[0], "rel_heading": self.pose(j)[1]} for j in ids]
        return self.feed("SENSE", {"tick": tick, "vel_body": self.vel, "nbr": nbr}, now)

    def msg(self, sender, tick, layer, now=0, tag=None):
        """sender's layer message of its tick `tick` (contents from tag's tick when given)."""
        c = tick if tag is None else tag
        extra = {} if layer else {"z": z_of(sender, c), "v_body": v_of(sender, c), "slot": sender,
                                  "q": [self.d_row[sender] if sender < self.team else 0.0, 0.0]}
        return self.feed("NEIGHBOUR_MSG", {"tick": tick, "layer": layer, "sender": sender,
                                           "payload": encode_message(layer, m_of(sender, c, layer).tolist(),
                                                                     **extra)}, now)

    def edges(self, rows):
        """Stage b's edges by the contract: rows [(sender, content tick, age)] in kept order, or
        None for a row without a usable message."""
        k = len(rows)
        mask = torch.tensor([[r is not None for r in rows]])
        ids = [r[0] if r else 0 for r in rows]
        t = lambda x: torch.tensor(np.asarray(x, F32))[None]
        e = contract.build_edges(
            mask, t([self.pose(j)[0] for j in ids]), t([self.pose(j)[1] for j in ids]), t(self.vel),
            t([v_of(r[0], r[1]) if r else [0, 0] for r in rows]),
            t([z_of(r[0], r[1]) if r else [0] * 4 for r in rows]),
            t([self.d_row[j] for j in ids]), t([r[2] if r else 0 for r in rows]))[0].numpy()
        out = np.zeros((K, ED), F32)
        out[:k] = e
        return out


def names(frames):
    return [(n, v.get("layer"), v.get("tick")) for n, v in frames]


def same_edges(got, want):
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(got[:, AGE], want[:, AGE])  # msg_age exactly age / A_MAX


def test_a_repeated_message_is_ignored_and_counted(lib):
    g = Rig(lib)
    assert names(g.sense(1, [1, 2])) == [("NEIGHBOUR_MSG", 0, 1)]
    assert g.msg(1, 1, 0) == []
    assert g.msg(1, 1, 0) == [] and g.board.ignored == 1  # the same tick again
    out = g.msg(2, 1, 0)
    assert names(out) == [("NEIGHBOUR_MSG", 1, 1)]
    assert g.msg(2, 1, 0) == []  # a repeat
    # own id from another robot (a board never hears itself): two robots claim slot 0.  The first
    # such message of the episode is answered ERROR CONFLICT naming the sender field; all are ignored
    err = g.msg(0, 1, 0)
    assert [n for n, _ in err] == ["ERROR"]
    e = err[0][1]
    assert e["code"] == P.ERROR_CODE["CONFLICT"] and e["about"] == P.BY_NAME["NEIGHBOUR_MSG"].code
    assert e["detail"] == 2  # NEIGHBOUR_MSG's field 2: sender
    assert g.msg(0, 1, 1) == [] and g.board.errors == 1
    assert g.board.ignored == 4
    assert names(g.msg(1, 1, 1) + g.msg(2, 1, 1)) == [("ACTION", None, 1)]
    assert g.msg(2, 1, 1) == [] and g.board.ignored == 5
    b = g.st.b[0]
    assert list(b["mask"]) == [1, 1] + [0] * (K - 2)
    np.testing.assert_array_equal(b["m"][:2], [m_of(1, 1, 0), m_of(2, 1, 0)])
    assert not b["m"][2:].any()
    same_edges(b["edge"], g.edges([(1, 1, 0), (2, 1, 0)]))


def test_a_bad_message_is_answered_and_leaves_the_cache_alone(lib):
    g = Rig(lib)
    g.sense(1, [1, 2])
    g.msg(1, 1, 0)
    for payload in (encode_message(0, [0.5] * (H - 1), z=z_of(1, 2), v_body=v_of(1, 2), slot=1),
                    encode_message(1, [0.5] * H)):  # another model's length; layer 1's layout
        wire = P.encode("NEIGHBOUR_MSG", {"tick": 2, "layer": 0, "sender": 1, "payload": payload})
        name, v = P.decode(g.board.feed(wire, 0)[0])
        assert name == "ERROR" and P.ERRORS[v["code"]][0] in ("MODEL", "LENGTH")
    assert (g.board.errors, g.board.ignored) == (2, 0)
    assert names(g.msg(2, 1, 0)) == [("NEIGHBOUR_MSG", 1, 1)]
    np.testing.assert_array_equal(g.st.b[0]["m"][0], m_of(1, 1, 0))
    same_edges(g.st.b[0]["edge"], g.edges([(1, 1, 0), (2, 1, 0)]))


def test_an_older_message_after_a_newer_one_is_ignored(lib):
    g = Rig(lib)
    assert g.msg(1, 3, 0) == [] and g.msg(1, 2, 0) == []  # overtaken on the way
    assert g.board.ignored == 1
    assert g.msg(1, 2, 1) == [] and g.msg(1, 1, 1) == [] and g.board.ignored == 2  # per layer
    out = g.sense(1, [1])  # label max(1, heard 3) = 3; the tick-3 m0 is there: m1 goes out at once
    assert names(out) == [("NEIGHBOUR_MSG", 0, 3), ("NEIGHBOUR_MSG", 1, 3)]
    np.testing.assert_array_equal(g.st.b[0]["m"][0], m_of(1, 3, 0))
    same_edges(g.st.b[0]["edge"], g.edges([(1, 3, 0)]))
    assert names(g.poll(TIMEOUT)) == [("ACTION", None, 3)]  # its m1 is of tick 2: used, 1 old
    c = g.st.c[0]
    assert list(c["mask"][:2]) == [1, 0]
    np.testing.assert_array_equal(c["m"][0], m_of(1, 2, 1))
    assert c["edge"][0, AGE] == F32(1 / 3)


def test_an_early_message_is_held_used_fresh_and_moves_the_label(lib):
    g = Rig(lib)
    g.sense(1, [1, 2])
    g.msg(1, 1, 0)
    g.msg(2, 1, 0)
    assert g.msg(1, 2, 0) == []  # sender 1 already runs tick 2: held for it
    assert g.msg(2, 5, 0) == []  # sender 2 is far ahead (its clock runs ahead)
    assert names(g.msg(1, 1, 1) + g.msg(2, 1, 1)) == [("ACTION", None, 1)]
    assert g.board.errors == 0 and g.board.ignored == 0
    out = g.sense(2, [1, 2])  # label max(2, 1 + 1, heard 5) = 5
    assert names(out) == [("NEIGHBOUR_MSG", 0, 5)]
    assert names(g.msg(1, 5, 0)) == [("NEIGHBOUR_MSG", 1, 5)]  # both m0 now of tick >= 5
    b = g.st.b[1]
    np.testing.assert_array_equal(b["m"][:2], [m_of(1, 5, 0), m_of(2, 5, 0)])
    same_edges(b["edge"], g.edges([(1, 5, 0), (2, 5, 0)]))
    assert names(g.msg(1, 5, 1) + g.msg(2, 5, 1)) == [("ACTION", None, 5)]
    assert names(g.sense(3, [1, 2])) == [("NEIGHBOUR_MSG", 0, 6)]  # the previous label + 1


def test_a_sender_ahead_of_the_label_counts_as_age_zero(lib):
    g = Rig(lib)
    g.sense(4, [1, 2])
    g.msg(1, 4, 0)
    assert names(g.msg(2, 6, 0)) == [("NEIGHBOUR_MSG", 1, 4)]  # tick 6 >= 4 completes layer 0
    same_edges(g.st.b[0]["edge"], g.edges([(1, 4, 0), (2, 6, 0)]))


def test_a_message_a_max_old_is_used_and_one_older_is_dropped(lib):
    g = Rig(lib)
    g.msg(1, 10, 0)
    g.msg(2, 9, 0)
    g.msg(3, 10 + A_MAX, 0)
    assert names(g.sense(10 + A_MAX, [1, 2, 3], now=100)) == [("NEIGHBOUR_MSG", 0, 13)]
    assert g.poll(100 + TIMEOUT - 1) == []  # 1 and 2 have no fresh m0: the layer waits
    assert names(g.poll(100 + TIMEOUT)) == [("NEIGHBOUR_MSG", 1, 13)]
    b = g.st.b[0]
    assert list(b["mask"][:4]) == [1, 0, 1, 0]
    assert b["edge"][0, AGE] == 1.0 and b["edge"][2, AGE] == 0.0
    same_edges(b["edge"], g.edges([(1, 10, A_MAX), None, (3, 13, 0)]))
    np.testing.assert_array_equal(b["m"][:3], [m_of(1, 10, 0), np.zeros(H, F32), m_of(3, 13, 0)])


def test_a_late_message_is_stored_without_error_and_used_next_tick_one_old(lib):
    g = Rig(lib)
    g.sense(1, [1, 2], now=0)
    g.msg(1, 1, 0, now=1)
    assert names(g.poll(TIMEOUT)) == [("NEIGHBOUR_MSG", 1, 1)]  # 2's m0 missed the deadline
    assert list(g.st.b[0]["mask"][:2]) == [1, 0]
    assert g.msg(2, 1, 0, now=TIMEOUT + 1) == []  # late: stored, no ERROR
    assert names(g.msg(1, 1, 1, now=TIMEOUT + 2)) == [("ACTION", None, 1)]  # 2 is not in layer 1
    g.msg(2, 1, 1, now=TIMEOUT + 3)  # its late m1 too
    assert g.board.errors == 0 and g.board.ignored == 0
    g.sense(2, [1, 2], now=100)
    g.msg(1, 2, 0, now=101)
    assert names(g.poll(100 + TIMEOUT)) == [("NEIGHBOUR_MSG", 1, 2)]
    b = g.st.b[1]
    assert list(b["mask"][:2]) == [1, 1]
    same_edges(b["edge"], g.edges([(1, 2, 0), (2, 1, 1)]))
    np.testing.assert_array_equal(b["m"][1], m_of(2, 1, 0))
    g.msg(1, 2, 1, now=102)
    assert names(g.poll(100 + 2 * TIMEOUT + 1)) == [("ACTION", None, 2)]  # m1 of 2: tick 1's
    c = g.st.c[1]
    assert list(c["mask"][:2]) == [1, 1]
    np.testing.assert_array_equal(c["m"][:2], [m_of(1, 2, 1), m_of(2, 1, 1)])
    assert list(c["edge"][:2, AGE]) == [0.0, F32(1 / 3)]


def test_stage_c_sees_layer_1_ages_not_layer_0_ages(lib):
    g = Rig(lib)
    g.msg(1, 1, 1)  # sender 1's m1 of tick 1, sender 2 never sends m1
    g.msg(3, 2, 1)
    g.sense(3, [1, 2, 3], now=0)  # label 3
    for j in (1, 2, 3):
        g.msg(j, 3, 0)
    assert names(g.poll(TIMEOUT * 2 + 1)) == [("ACTION", None, 3)]
    b, c = g.st.b[0], g.st.c[0]
    want_b = g.edges([(1, 3, 0), (2, 3, 0), (3, 3, 0)])
    same_edges(b["edge"], want_b)
    assert list(c["mask"][:4]) == [1, 0, 1, 0]
    want_c = contract.with_age(torch.tensor(want_b), torch.tensor([2.0, 0, 1] + [0] * (K - 3)),
                               torch.tensor(c["mask"].astype(bool))).numpy()
    same_edges(c["edge"], want_c)
    assert list(c["edge"][:3, AGE]) == [F32(2 / 3), 0.0, F32(1 / 3)]
    np.testing.assert_array_equal(c["edge"][:, :AGE], b["edge"][:, :AGE])
    np.testing.assert_array_equal(c["m"][:3], [m_of(1, 1, 1), np.zeros(H, F32), m_of(3, 2, 1)])


def test_messages_that_complete_a_layer_before_sense_run_it_at_once(lib):
    g = Rig(lib)
    for j in (1, 2):
        g.msg(j, 4, 0)
        g.msg(j, 4, 1)
    out = g.sense(4, [1, 2])
    assert names(out) == [("NEIGHBOUR_MSG", 0, 4), ("NEIGHBOUR_MSG", 1, 4), ("ACTION", None, 4)]
    assert g.st.c[0]["mask"][:2].all()


def test_senders_not_kept_this_tick_are_cached_for_the_next(lib):
    g = Rig(lib)
    g.sense(1, [1])
    assert g.msg(2, 1, 0) == [] and g.board.ignored == 0  # not sensed this tick: cached
    assert names(g.msg(1, 1, 0)) == [("NEIGHBOUR_MSG", 1, 1)]
    assert names(g.poll(2 * TIMEOUT)) == [("ACTION", None, 1)]
    g.sense(2, [1, 2], now=100)
    g.msg(1, 2, 0)
    assert names(g.poll(100 + TIMEOUT)) == [("NEIGHBOUR_MSG", 1, 2)]
    same_edges(g.st.b[1]["edge"], g.edges([(1, 2, 0), (2, 1, 1)]))


def test_a_full_cache_evicts_the_sender_whose_newest_message_is_oldest(lib):
    g = Rig(lib, team=64)
    for j in range(1, CACHE + 1):
        g.msg(j, 9 if j == 7 else 10, 0)  # 7 is the oldest
    g.msg(5, 12, 1)  # 5's newest is its layer-1 message
    assert g.msg(40, 10, 0) == []  # a new sender: 7 goes
    assert g.msg(41, 10, 0) == []  # all at 10 but 5: the lowest sender id goes (1)
    assert g.board.ignored == 0
    assert g.msg(8, 9, 0) == [] and g.board.ignored == 1  # 8 is still cached (tick 10)
    g.sense(12, [1, 5, 7, 8, 40, 41], now=0)
    assert names(g.poll(TIMEOUT)) == [("NEIGHBOUR_MSG", 1, 12)]
    assert list(g.st.b[0]["mask"][:7]) == [0, 1, 0, 1, 1, 1, 0]
    assert g.msg(7, 8, 0) == [] and g.board.ignored == 1  # no entry left: taken, older or not


def test_a_full_cache_never_evicts_a_kept_neighbour(lib):
    g = Rig(lib, team=64)
    kept = list(range(1, K + 1))
    g.sense(5, kept, now=0)
    for j in kept:
        g.msg(j, 4 if j == 3 else 5, 0)  # 3 is kept, and its message is the oldest in the cache
    g.poll(TIMEOUT)
    g.poll(2 * TIMEOUT)
    for j in range(40, 40 + CACHE):  # far more new senders than free entries
        g.msg(j, 5, 0)
    assert g.board.ignored == 0
    g.sense(6, kept, now=100)
    g.poll(100 + TIMEOUT)
    assert g.st.b[1]["mask"][:K].all()  # every kept neighbour still has its m0 (3's is 2 old)


def test_an_expired_entry_takes_a_lower_tick(lib):
    g = Rig(lib)
    g.msg(1, 10, 0)
    g.sense(10 + A_MAX, [1])  # label 13: the tick-10 m0 is A_MAX old, not expired
    assert g.msg(1, 9, 0) == [] and g.board.ignored == 1
    g.finish(0)
    assert list(g.st.b[0]["mask"][:2]) == [1, 0]
    g.sense(14, [1], now=100)  # now it is A_MAX + 1 old: expired
    assert g.msg(1, 0, 0) == [] and g.board.ignored == 1  # restarted at tick 0: taken
    assert g.msg(1, 0, 0) == [] and g.board.ignored == 1  # (still expired, so taken again)
    assert names(g.poll(100 + TIMEOUT)) == [("NEIGHBOUR_MSG", 1, 14), ("ACTION", None, 14)]
    assert not g.st.b[1]["mask"].any()  # tick 0 is 14 old: not used
    assert g.msg(1, 12, 0) == [] and g.board.ignored == 1  # newer than the restart's 0
    assert g.msg(1, 11, 0) == [] and g.board.ignored == 2  # 12 is 2 old at label 14: kept
    assert names(g.sense(15, [1])) == [("NEIGHBOUR_MSG", 0, 15)]


def test_messages_before_any_episode_are_still_out_of_order(lib):
    from swarmform.toolchain.board_lib import CallbackBoard

    b = CallbackBoard(lib, Record(), 7, TIMEOUT)
    wire = P.encode("NEIGHBOUR_MSG", {"tick": 1, "layer": 1, "sender": 2,
                                      "payload": encode_message(1, [0.0] * H)})
    name, v = P.decode(b.feed(wire, 0)[0])
    assert name == "ERROR" and P.ERRORS[v["code"]][0] == "ORDER" and b.errors == 1

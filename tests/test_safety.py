"""The safety layer (firmware/core/safety.c, trainer/safety.py): the C filter picks what the batched
one picks; a filtered command never takes a robot within R of a sensed neighbour's position (nor one
step closer to a neighbour already inside R); a board with the EPISODE's safety flag sends the
filtered ACTION; and a team of boards with the layer on does not touch in a run where it touches
without it."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest
import torch
from wire_messages import encode_message

from swarmform.hil_sim.sensing import Sensing
from swarmform.spec import features
from swarmform.spec import protocol as P
from swarmform.spec.world import DEFAULT
from swarmform.trainer import contract_c
from swarmform.trainer.safety import CHECK_RANGE, filter_action, safe_radius

R, L = safe_radius(), DEFAULT.step_len


class Nbr(ctypes.Structure):
    _fields_ = [("id", ctypes.c_uint8), ("rel_pos", ctypes.c_float * 2), ("rel_heading", ctypes.c_float)]


@pytest.fixture(scope="module")
def lib():
    from tools import require

    require("gcc")
    from swarmform.toolchain.board_lib import callback_lib

    lib = callback_lib(contract_c.header(), 8, "ab" * 8, features.K_MAX, features.NODE_DIM,
                       features.EDGE_DIM)
    lib.safety_filter.restype = ctypes.c_int
    return lib


def c_filter(lib, rel_pos: np.ndarray, action) -> tuple[np.ndarray, int]:
    nbr = (Nbr * max(1, len(rel_pos)))()
    for k, p in enumerate(rel_pos):
        nbr[k].id, nbr[k].rel_pos[0], nbr[k].rel_pos[1] = k, float(p[0]), float(p[1])
    a = (ctypes.c_float * 2)(*map(float, action))
    changed = lib.safety_filter(nbr, len(rel_pos), a)
    return np.array([a[0], a[1]]), changed


def sensing_of(rel_pos: np.ndarray) -> Sensing:
    """One robot's sensing of neighbours at rel_pos (k, 2), as a (1, 1, k) batch."""
    p = torch.as_tensor(rel_pos, dtype=torch.float64)[None, None]
    rng = p.norm(dim=-1)
    return Sensing(torch.ones_like(rng, dtype=torch.bool), p, torch.zeros_like(rng), rng)


def scenes(seed: int, count: int):
    """Crowded scenes: 1-8 neighbours 25-70 mm away (some inside R), float32 like a SENSE, and a
    command that mostly drives into them."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        k = int(rng.integers(1, 9))
        r = rng.uniform(0.025, 0.070, k)
        a = rng.uniform(-np.pi, np.pi, k)
        rel = np.stack([r * np.cos(a), r * np.sin(a)], 1).astype(np.float32)
        yield rel, rng.uniform(-1, 1, 2).astype(np.float32)


def step_of(action) -> np.ndarray:
    turn = float(action[1]) * DEFAULT.dtheta_max
    return float(action[0]) * L * np.array([np.cos(turn), np.sin(turn)])


def test_the_c_filter_picks_what_the_batched_one_picks(lib):
    changed = 0
    for rel, act in scenes(0, 400):
        got, ch = c_filter(lib, rel, act)
        want = filter_action(torch.as_tensor(act, dtype=torch.float64)[None, None], sensing_of(rel))[0, 0]
        np.testing.assert_allclose(got, want.numpy(), atol=1e-6)
        changed += ch
    assert 100 < changed < 400  # the scenes exercise both: commands kept and commands replaced


def test_a_filtered_step_keeps_clear_of_every_neighbour(lib):
    for rel, act in scenes(1, 400):
        got, _ = c_filter(lib, rel, act)
        s = step_of(got)
        for p in rel.astype(np.float64):
            r = np.linalg.norm(p)
            if r >= CHECK_RANGE:
                continue
            if r >= R:
                assert np.linalg.norm(p - s) >= R - 1e-6
            else:
                assert p @ s <= 1e-9  # inside R: not one step closer
    # a command that is safe already is kept exactly
    far = np.array([[0.2, 0.0], [0.0, -0.1]], np.float32)
    assert c_filter(lib, far, [0.7, -0.3]) == (pytest.approx([0.7, -0.3]), 0)
    # straight at a robot 36 mm ahead: a full step would take it to 31 mm, under R
    assert R > 0.031
    got, ch = c_filter(lib, np.array([[0.036, 0.0]], np.float32), [1.0, 0.0])
    assert ch == 1 and np.linalg.norm([0.036, 0.0] - step_of(got)) >= R - 1e-6


def _board(lib, flags: int):
    from test_board_cache import TIMEOUT, Record

    from swarmform.toolchain.board_lib import CallbackBoard

    board = CallbackBoard(lib, Record(), 7, TIMEOUT)  # Record's stage c: (0.125, -0.5)
    board.feed(P.encode("EPISODE", {"team_size": 4, "id": 0, "z": [0.0] * 4, "q": [0.0, 0.0],
                                    "flags": flags}), 0)
    return board


def test_a_board_with_the_flag_sends_the_filtered_action(lib):
    """Record's stages always command (0.125, -0.5); a neighbour 32 mm ahead makes it unsafe."""
    sense = P.encode("SENSE", {"tick": 0, "vel_body": [0.0, 0.0],
                               "nbr": [{"id": 1, "rel_pos": [0.032, -0.004], "rel_heading": 0.0}]})
    msg = P.encode("NEIGHBOUR_MSG", {"tick": 0, "layer": 0, "sender": 1, "payload": encode_message(
        0, [0.0] * 8, z=[0.0] * 4, v_body=[0.0, 0.0], slot=1)})
    msg1 = P.encode("NEIGHBOUR_MSG", {"tick": 0, "layer": 1, "sender": 1,
                                      "payload": encode_message(1, [0.0] * 8)})
    want, _ = c_filter(lib, np.array([[0.032, -0.004]], np.float32), [0.125, -0.5])
    assert not np.allclose(want, [0.125, -0.5])
    for flags, expect in ((0, [0.125, -0.5]), (P.EPISODE_SAFETY, want)):
        board = _board(lib, flags)
        out = [P.decode(w) for w in board.feed(sense, 0) + board.feed(msg, 0) + board.feed(msg1, 0)]
        (action,) = [v for name, v in out if name == "ACTION"]
        assert [action["u"], action["w"]] == pytest.approx(list(expect), abs=1e-6)
        assert board.filtered == (1 if flags else 0)


def test_boards_with_the_safety_layer_touch_less_and_still_form(n10_export):
    """Ten native boards, lockstep, circular episodes of 150 ticks: the layer filters, the team
    touches less than without it (the full benchmark: docs/on-the-floor.md), and it
    still forms the shape."""
    from swarmform.hil_sim.server import EpisodeServer
    from swarmform.hil_sim.templates import builtin
    from swarmform.runtime.engine import open_engine
    from swarmform.runtime.local import run_local

    export = n10_export("f32")
    touched = {False: 0, True: 0}
    for episode in range(3):
        for on in (False, True):
            engines = [open_engine("native", export, i, 5000) for i in range(10)]
            res, st = run_local(EpisodeServer(builtin("circular", 10), 0, episode, 150), engines, safety=on)
            touched[on] += res.collisions
            assert (st["filtered"] > 0) == on and res.score.match_d < 0.25
    assert touched[True] < touched[False] / 3, touched


def test_a_blocked_board_proposes_a_swap_a_free_one_would_not():
    """trainer/placement.py's blocked rule: a swap that costs a little summed squared distance (gain
    -0.1 d^2: the neighbour beside the point takes it) is proposed only when the pair involves a
    blocked board."""
    from swarmform.hil_sim.templates import builtin
    from swarmform.hil_sim.world import World
    from swarmform.trainer.placement import BLOCKED_MARGIN, SWAP_MARGIN, SwarmPlacement

    world = World(3)
    world.reset(builtin("triangular", 3), seed=0, episodes=1)
    placement = SwarmPlacement(world)
    d = DEFAULT.d
    # i = 0 sees j = 1 33 mm ahead; i's point is 50 mm away, 40 mm to the left of j; j's where j stands
    sensed = sensing_of(np.array([[0.0, 0.0], [0.033, 0.0], [0.0, 0.3]]))
    placement.shapes[0][0, placement.slot[0, 0]] = torch.tensor([0.030, 0.040], dtype=torch.float64)
    q_j = torch.zeros(1, 3, 3, 2, dtype=torch.float64)
    q_j[0, 0, 1] = torch.tensor([0.033, 0.0])
    slot_j = placement.slot[:, None, :].expand(1, 3, 3).clone()
    usable = torch.zeros(1, 3, 3, dtype=torch.bool)
    usable[0, 0, 1] = True
    gain = 2 * 0.033 * (0.030 - 0.033)
    assert BLOCKED_MARGIN * d * d < gain < 0 < SWAP_MARGIN * d * d  # a loss, and a small one
    for relaxed, want in ((False, -1), (True, 1)):
        flags = torch.zeros(1, 3, 3, dtype=torch.bool)
        flags[0, 0, 1] = relaxed
        placement._propose(sensed, usable, slot_j, q_j, flags)
        assert int(placement.prop[0, 0]) == want


def test_a_board_boxed_in_says_it_is_blocked(lib):
    """board.c: a board whose safety layer changes its command 5 ticks running, far from its point,
    sends blocked = 1 in its layer-0 message from the next tick on; without the flag it never does."""
    from test_board_cache import TIMEOUT, Record

    from swarmform.toolchain.board_lib import CallbackBoard

    ring = [{"id": k + 1, "rel_pos": [0.031 * np.cos(a), 0.031 * np.sin(a)], "rel_heading": 0.0}
            for k, a in enumerate(np.linspace(0, 2 * np.pi, 6, endpoint=False))]
    for flags in (0, P.EPISODE_SAFETY):
        board = CallbackBoard(lib, Record(), 7, TIMEOUT)  # Record's stage c drives on: (0.125, -0.5)
        board.feed(P.encode("EPISODE", {"team_size": 8, "id": 0, "z": [0.0] * 4, "q": [0.3, 0.0],
                                        "flags": flags}), 0)
        sent = []
        for t in range(8):
            out = [P.decode(w) for w in board.feed(P.encode("SENSE", {"tick": t, "vel_body": [0.0, 0.0],
                                                                      "nbr": ring}), 0)]
            out += [P.decode(w) for w in board.poll(TIMEOUT) + board.poll(2 * TIMEOUT)]
            (m0,) = [v for name, v in out if name == "NEIGHBOUR_MSG" and v["layer"] == 0]
            sent.append(P.decode_message(0, bytes(m0["payload"]))["blocked"])
        assert sent == ([0] * 5 + [1] * 3 if flags else [0] * 8), sent  # ticks 0-4 changed, so from 5

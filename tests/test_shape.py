"""Formation switching on a board (firmware/core/shape.c inside board.c) and in the worlds.

A board takes a SHAPE command's chunks, relays one a tick, switches at the stated tick label only
once it holds every chunk, ignores older epochs and repeats, lets a newer epoch replace an
incomplete one, refuses another team size, and stops relaying after the switch; its layer-0
message carries the shape epoch and, from the switch on, its slot's point of the new shape.  The
batched world's flood (World.command_shape, trainer/shape_flood.py inside trainer/placement.py) and
a team of C boards switched by the SHAPE flood (runtime/local.py) switch each board at the same
tick, late ones included, and no trade is judged across a switch."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_board_cache import TIMEOUT, Record

from swarmform.hil_sim.templates import builtin
from swarmform.hil_sim.world import World
from swarmform.runtime.switching import Switch, SwitchSpecError, parse_switch, shape_frames
from swarmform.spec import features
from swarmform.spec import protocol as P
from swarmform.trainer import contract_c
from swarmform.trainer.placement import SwarmPlacement
from swarmform.trainer.teacher import placement_action

RELAY_TICKS = 30  # shape.h's SHAPE_RELAY_TICKS


@pytest.fixture(scope="module")
def lib():
    from tools import require

    require("gcc")
    from swarmform.toolchain.board_lib import callback_lib

    return callback_lib(contract_c.header(), 8, "ab" * 8, features.K_MAX, features.NODE_DIM,
                        features.EDGE_DIM)


class Alone:
    """One board, slot `slot` of a team of n, with no neighbour: every SENSE runs a whole tick."""

    def __init__(self, lib, n: int = 10, slot: int = 3, q=(0.01, 0.02)):
        from swarmform.toolchain.board_lib import CallbackBoard

        self.board = CallbackBoard(lib, Record(), 7, TIMEOUT)
        self.n, self.slot = n, slot
        episode = {"team_size": n, "id": slot, "z": [0.0] * 4, "q": list(q)}
        assert self.feed(P.encode("EPISODE", episode)) == []

    def feed(self, wire: bytes) -> list[tuple[str, dict]]:
        return [P.decode(f) for f in self.board.feed(wire, 0)]

    def tick(self, t: int) -> tuple[list[dict], dict]:
        """SENSE at tick t: (SHAPE relays sent, the layer-0 message's payload decoded)."""
        out = self.feed(P.encode("SENSE", {"tick": t, "vel_body": [0.0, 0.0], "nbr": []}))
        assert [n for n, _ in out][-1] == "ACTION", out
        shapes = [v for n, v in out if n == "SHAPE"]
        m0 = [v for n, v in out if n == "NEIGHBOUR_MSG" and v["layer"] == 0]
        assert len(m0) == 1 and all(n != "ERROR" for n, _ in out)
        return shapes, P.decode_message(0, bytes(m0[0]["payload"]))


def _points(n: int, scale: float = 1.0) -> np.ndarray:
    return np.stack([0.03 * np.arange(n), -0.02 * np.arange(n) ** 0.5], 1).astype(np.float32) * scale


def _template(pts):
    from swarmform.hil_sim.templates import Template

    return Template("test", np.asarray(pts, dtype=np.float64))


def test_a_board_switches_at_the_stated_tick_and_relays_until_after_it(lib):
    b = Alone(lib)
    pts = _points(10)
    (chunk,) = shape_frames(_template(pts), epoch=1, at=5, tick=0)
    assert b.feed(chunk) == []
    for t in range(5):
        relays, m0 = b.tick(t)
        assert m0["shape"] == 0 and m0["q"] == pytest.approx([0.01, 0.02])  # the EPISODE's point until then
        (r,) = relays  # one chunk a tick, relayed as its own: sender, tick label
        assert (r["sender"], r["tick"], r["epoch"], r["at"], r["first"]) == (3, t, 1, 5, 0)
        np.testing.assert_array_equal(np.float32(r["pt"]), pts)
    relays, m0 = b.tick(5)
    assert m0["shape"] == 1 and m0["q"] == pytest.approx(pts[3].tolist())  # its slot's point, new shape
    assert len(relays) == 1
    for t in range(6, 5 + RELAY_TICKS):
        assert len(b.tick(t)[0]) == 1
    assert b.tick(5 + RELAY_TICKS)[0] == []  # relayed long enough after the switch
    assert b.feed(chunk) == [] and b.tick(6 + RELAY_TICKS)[0] == []  # the shape in use: not again


def test_an_incomplete_shape_waits_and_a_late_chunk_switches_at_once(lib):
    n = 30  # two chunks: slots 0..23 and 24..29
    b = Alone(lib, n=n, slot=25)
    pts = _points(n)
    first, second = shape_frames(_template(pts), epoch=1, at=2, tick=0)
    b.feed(first)
    for t in range(4):
        relays, m0 = b.tick(t)
        assert m0["shape"] == 0 and [r["first"] for r in relays] == [0]  # only what it holds
    b.feed(second)
    relays, m0 = b.tick(4)  # past `at`: complete now, so it switches at this tick
    assert m0["shape"] == 1 and m0["q"] == pytest.approx(pts[25].tolist())
    seen = {r["first"] for t in range(5, 9) for r in b.tick(t)[0]}
    assert seen == {0, P.SHAPE_CHUNK}  # round robin over the held chunks


def test_epochs_older_repeated_newer_and_another_team(lib):
    n = 30
    b = Alone(lib, n=n, slot=1)
    a_pts, b_pts = _points(n), _points(n, scale=2.0)
    a1, _ = shape_frames(_template(a_pts), epoch=2, at=3, tick=0)
    b1, b2 = shape_frames(_template(b_pts), epoch=3, at=6, tick=0)
    old, _ = shape_frames(_template(b_pts), epoch=1, at=1, tick=0)
    b.feed(a1)
    b.feed(a1)  # a repeat changes nothing
    b.feed(old)  # an older epoch than the newest heard: ignored
    relays, _ = b.tick(0)
    assert [(r["epoch"], r["at"]) for r in relays] == [(2, 3)]
    b.feed(b1)  # a newer epoch replaces the incomplete one
    b.feed(b2)
    relays, m0 = b.tick(1)
    assert [(r["epoch"], r["at"]) for r in relays] == [(3, 6)]
    for t in range(2, 6):
        assert b.tick(t)[1]["shape"] == 0  # epoch 2 never completed; epoch 3 is due at 6
    m0 = b.tick(6)[1]
    assert m0["shape"] == 3 and m0["q"] == pytest.approx(b_pts[1].tolist())
    # another team size: refused with the field named, nothing taken
    other = P.encode("SHAPE", {"tick": 0, "sender": P.CONSOLE, "epoch": 9, "at": 0, "team_size": 12,
                               "first": 0, "pt": [[0.0, 0.0]] * 12})
    ((name, err),) = b.feed(other)
    assert name == "ERROR" and P.ERRORS[err["code"]][0] == "RANGE" and err["about"] == P.T_SHAPE
    assert [f.name for f in P.BY_NAME["SHAPE"].fields][err["detail"]] == "team_size"
    assert b.tick(7)[1]["shape"] == 3


def test_a_shape_before_an_episode_is_out_of_order(lib):
    from swarmform.toolchain.board_lib import CallbackBoard

    board = CallbackBoard(lib, Record(), 7, TIMEOUT)
    (chunk,) = shape_frames(builtin("circular", 10), epoch=1, at=5, tick=0)
    ((name, err),) = [P.decode(f) for f in board.feed(chunk, 0)]
    assert name == "ERROR" and P.ERRORS[err["code"]][0] == "ORDER"


def test_switch_specs_parse_and_bad_ones_name_the_item(tmp_path):
    start, sw = parse_switch("triangular@0, circular@200,hexagonal@400", 10)
    assert start.name == "triangular" and [(s.at, s.template.name) for s in sw] == [(200, "circular"),
                                                                                     (400, "hexagonal")]
    f = tmp_path / "mine.json"
    f.write_text('{"points": [[0, 0], [0.05, 0], [0, 0.05]]}')
    assert parse_switch(f"circular@0,{f}@50", 3)[1][0].template.name == "mine"
    for spec, what in [("circular@5,triangular@100", "@0"), ("circular@0,triangular@10", "at least"),
                       ("circular@0,blob@100", "unknown shape"), ("circular@0,triangular@x", "whole number"),
                       ("circular", "SHAPE@TICK"), ("all@0", "one shape")]:
        with pytest.raises(SwitchSpecError, match=what):
            parse_switch(spec, 10)


def test_the_batched_flood_switches_at_the_label_and_judges_no_trade_across_it():
    """World.command_shape into robot 0: on a clean radio the flood reaches every board before the
    label, so from that tick every target is the new shape's point of the slot held, and copies
    sent before it (the old shape's points) start no trade; the world scores the new shape from the
    label on, not before."""
    world = World(10)
    world.reset(builtin("hexagonal", 10), seed=2, episodes=4)
    placement = SwarmPlacement(world)
    world.robot_state["placement"] = placement
    new, at = builtin("circular", 10), 60
    for t in range(at):
        if t == at - 5:
            world.command_shape(new, at=at)
        assert world.templates[0].name == "hexagonal"
        world.step(placement_action(placement.tick(world), world.sense(), world.cfg))
        assert bool((placement.flood.epoch == 0).all())
    assert bool(placement.flood.have.all()) and placement.flood.relays > 0
    proposals_before = placement.prop.clone()
    targets = placement.tick(world)
    assert bool((placement.flood.switched_at == at).all())
    q = torch.as_tensor(new.points)[placement.slot]
    assert torch.allclose(placement.own_q(), q)
    assert torch.allclose(targets, placement.c + torch.stack([
        placement.o[..., 0] * q[..., 0] - placement.o[..., 1] * q[..., 1],
        placement.o[..., 1] * q[..., 0] + placement.o[..., 0] * q[..., 1]], -1))
    assert bool((placement.prop < 0).all()), proposals_before  # this tick's copies are all the old shape's
    assert world.templates[0] is new and torch.allclose(world.d_slot[0], torch.as_tensor(new.distances))


def test_the_flood_twin_takes_chunks_as_a_board_does():
    """shape_take's rules, batched: a newer epoch replaces an incomplete one, an older one and the
    shape in use are ignored, a board switches only when whole and due, and relays one held chunk a
    tick, round robin, until SHAPE_RELAY_TICKS after its switch."""
    from types import SimpleNamespace

    from swarmform.trainer.shape_flood import SHAPE_RELAY_TICKS, ShapeFlood

    assert SHAPE_RELAY_TICKS == RELAY_TICKS
    n = 30  # two chunks
    f = ShapeFlood(1, n)
    cmd = lambda tick, epoch, at: SimpleNamespace(tick=tick, epoch=epoch, at=at, entry=0)  # noqa: E731
    one = lambda r, epoch, chunk: tuple(torch.tensor([v]) for v in (0, r, epoch, chunk))  # noqa: E731
    f._at = torch.tensor([0, 5, 9])
    f._take(*one(1, 1, 1))
    assert f.incoming[0, 1] == 1 and f.have[0, 1].tolist() == [False, True] and f.at[0, 1] == 5
    f._take(*one(1, 2, 0))  # newer: what was held of epoch 1 goes
    assert f.incoming[0, 1] == 2 and f.have[0, 1].tolist() == [True, False] and f.at[0, 1] == 9
    f._take(*one(1, 1, 1))  # older: ignored
    assert f.have[0, 1].tolist() == [True, False]
    f._take(*one(1, 2, 1))
    assert not bool(f.begin(8)[0, 1]) and bool(f.begin(9)[0, 1])  # whole, and due at its label
    f._take(*one(1, 2, 0))  # the shape in use: ignored, nothing changes
    assert f.epoch[0, 1] == 2 and f.switched_at[0, 1] == 9
    world = SimpleNamespace(pos=torch.zeros(1, n, 2), cfg=SimpleNamespace(r_comm=1.0), radio=None)
    sent = []
    for t in range(10, 10 + SHAPE_RELAY_TICKS + 2):
        before = f.relays
        f.relay(t, world)
        if f.relays > before:
            sent.append(t)
    assert sent == list(range(10, 9 + SHAPE_RELAY_TICKS))  # until 30 ticks after the switch at 9
    g = ShapeFlood(1, n)
    g.begin(0, [cmd(0, 1, 3)])  # the entry board has the whole command at once
    assert g.have[0, 0].all() and not g.have[0, 1:].any()
    chunks = []
    for t in range(3):
        g.relay(t, world)
        (parts,) = g._due[t + 1]
        chunks.append(int(parts[3][0]))
        g.begin(t + 1)
    assert chunks == [0, 1, 0] and bool(g.have.all())  # round robin, heard by all in range


def test_c_boards_switched_by_the_flood_follow_the_batched_world(n10_export):
    """Ten torch boards (board.c) switched by the SHAPE command into board 0, against the batched
    actor whose world switches every robot at the same tick: every board switches at the stated
    tick, and tick by tick (tests/batched_reference.py) the batched world stepped with the boards'
    actions lands on their positions bit for bit and every action, before the switch and after it,
    is the float64 batched actor's to within (t + 1) x 64 ulps.  Measured on an AMD EPYC (AVX2, no
    AVX-512): at most 0.15 of that bound (2.2e-5 by tick 60), 0.03 after the switch (6.4e-6); with
    ATEN_CPU_CAPABILITY=default 0.14 (1.4e-5) and 0.02 (4.8e-6).  (Closed-loop positions, the
    comparison before, measured 1.0017e-6 against 1e-6 before the switch here.)"""
    from batched_reference import follow_batched, record_steps

    from swarmform.hil_sim.server import EpisodeServer
    from swarmform.runtime.engine import open_engine
    from swarmform.runtime.local import run_local

    n, at, ticks = 10, 60, 70
    a, b = builtin("circular", n), builtin("triangular", n)
    model = n10_export("f32") / "model.pt"
    engines = [open_engine("torch", model, i, 5000) for i in range(n)]
    server = EpisodeServer(a, 0, 0, ticks)
    actions, after = record_steps(server)  # what the world applies each tick, where it lands
    res, st = run_local(server, engines, switches=[Switch(at, b)], safety=False)
    (rep,) = st["switches"]
    assert rep["boards_switched"] == n and set(rep["switched"].values()) == {at}
    assert len(actions) == ticks and np.array_equal(after[-1], res.final)
    follow_batched(model, a, actions, after, switch=(at, b))


def test_the_batched_flood_switches_each_board_when_the_c_boards_do(n10_export):
    """Thirty torch boards (board.c, two SHAPE chunks) on a radio that loses half the frames and
    delays some by a tick, the command into board 0 only 4 ticks ahead: some boards complete the
    shape after the label.  The batched world, stepped with the boards' actions (so its robots stand
    where the boards' did) and its flood on the same radio draws, switches every board at the tick
    the board's own layer-0 message says it did, late ones and ones that never did included."""
    from batched_reference import record_steps

    from swarmform.hil_sim.radio import RadioConfig
    from swarmform.hil_sim.server import EpisodeServer
    from swarmform.runtime.engine import open_engine
    from swarmform.runtime.local import run_local

    n, at, lead, ticks, seed = 30, 8, 4, 20, 3
    radio = RadioConfig(loss=0.5, jitter=1)
    a, b = builtin("circular", n), builtin("triangular", n)
    model = n10_export("f32") / "model.pt"
    engines = [open_engine("torch", model, i, 5000) for i in range(n)]
    server = EpisodeServer(a, seed, 0, ticks, radio=radio)
    actions, after = record_steps(server)
    _, st = run_local(server, engines, switches=[Switch(at, b)], safety=False, lead=lead)
    (rep,) = st["switches"]
    boards = np.full(n, -1)
    for i, tick in rep["switched"].items():
        boards[int(i)] = tick
    world = World(n, radio=radio)
    world.reset(a, seed=seed, episodes=1)
    placement = SwarmPlacement(world)
    world.robot_state["placement"] = placement
    for t, (act, pos) in enumerate(zip(actions, after, strict=True)):
        if t == at - lead:
            world.command_shape(b, at=at)
        placement.tick(world)
        world.step(torch.as_tensor(np.asarray(act, dtype=np.float64))[None])
        assert np.array_equal(world.positions()[0], np.asarray(pos)), t
    twin = placement.flood.switched_at[0].numpy()
    assert (boards > at).any() and (boards == at).any(), boards  # the case is one of late boards
    assert np.array_equal(twin, boards), (twin, boards)

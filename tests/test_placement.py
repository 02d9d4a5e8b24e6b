"""The boards' shared placement and slot swaps (trainer/placement.py): odometry, consensus, the handshake."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from swarmform.hil_sim.benchmark import EvalSpec, run_shape
from swarmform.hil_sim.radio import RadioConfig
from swarmform.hil_sim.sensing import body_velocity
from swarmform.hil_sim.start import EpisodeStart
from swarmform.hil_sim.templates import builtin
from swarmform.hil_sim.world import World
from swarmform.trainer.placement import SwarmPlacement, rotate
from swarmform.trainer.teacher import SpringTeacher, placement_action


def _world_frame(world: World, placement: SwarmPlacement) -> tuple[torch.Tensor, torch.Tensor]:
    """Every robot's estimate (origin, x-axis) brought into the world frame, for checking only."""
    own = torch.stack([torch.cos(world.heading), torch.sin(world.heading)], -1)
    return world.pos + rotate(own, placement.c), rotate(own, placement.o)


def _run(world: World, placement: SwarmPlacement, ticks: int) -> None:
    for _ in range(ticks):
        world.step(placement_action(placement.tick(world), world.sense(), world.cfg))


def test_odometry_keeps_a_lone_robots_estimate_still_in_the_world():
    """No neighbour: the estimate only moves by the robot's own odometry, so in the world frame it
    stays where it started while the robot drives and turns."""
    world = World(3)
    far = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])  # out of each other's range
    world.load(EpisodeStart(far, np.array([[0.3, -1.0, 2.0]]), np.zeros((1, 3, 4)), np.array([[0, 1, 2]])),
               builtin("triangular", 3))
    placement = SwarmPlacement(world)
    start = world.pos.clone()
    rng = np.random.default_rng(0)
    for _ in range(40):
        placement.tick(world)
        world.step(torch.as_tensor(rng.uniform(-1, 1, (1, 3, 2))))
    placement.tick(world)
    c_world, o_world = _world_frame(world, placement)
    assert torch.allclose(c_world, start, atol=1e-12)
    assert torch.allclose(o_world[0, :, 0], torch.cos(torch.tensor([0.3, -1.0, 2.0], dtype=torch.float64)))


@pytest.mark.parametrize("radio", [None, RadioConfig(loss=0.3, latency=1, jitter=1)], ids=["ideal", "lossy"])
def test_the_team_agrees_on_one_placement(radio):
    """From 'the template sits on me', neighbour averaging reaches one placement for the whole team
    (copies are paired with the pose sensed when they were sent, so stale copies do not drag it)."""
    world = World(10, radio=radio)
    world.reset(builtin("hexagonal", 10), seed=3, episodes=4)
    placement = SwarmPlacement(world, swaps=False)
    _run(world, placement, 1)
    c0, _ = _world_frame(world, placement)
    assert (c0 - c0.mean(1, keepdim=True)).norm(dim=-1).max() > 0.01  # they start apart
    _run(world, placement, 150)
    placement.tick(world)
    c, o = _world_frame(world, placement)
    assert (c - c.mean(1, keepdim=True)).norm(dim=-1).max() < 1e-4
    assert (o - o.mean(1, keepdim=True)).norm(dim=-1).max() < 1e-3


@pytest.mark.parametrize("loss", [0.0, 0.5])
def test_swaps_keep_the_slots_a_permutation(loss):
    """Over the lossy radio the handshake takes and reverts swaps; every episode ends with every
    slot held by exactly one robot, and swapping brings the robots to their points."""
    n, e = 21, 8
    world = World(n, radio=RadioConfig(loss=loss))
    world.reset(builtin("rectangular", n), seed=1, episodes=e)
    placement = SwarmPlacement(world)
    start = world.slot.clone()
    _run(world, placement, 300)
    assert placement.swaps > 0
    if loss:
        assert placement.reverts > 0  # the revert path ran, and still
    for k in range(e):
        assert sorted(world.slot[k].tolist()) == list(range(n)), f"episode {k}: {world.slot[k].tolist()}"
    assert not torch.equal(world.slot, start)
    assert torch.equal(world.d_pair[0, 0, 1], world.d_slot[0, world.slot[0, 0], world.slot[0, 1]])
    assert float(placement.tick(world).norm(dim=-1).mean()) < 0.25 * world.cfg.d


def test_swap_gain_is_the_pair_cost_drop():
    """The closed form 2 p_j . R(o)(q_i - q_j) equals the drop of the pair's summed squared distances."""
    rng = np.random.default_rng(5)
    c, p = rng.normal(size=2), rng.normal(size=2)
    a = rng.uniform(-math.pi, math.pi)
    o = np.array([math.cos(a), math.sin(a)])
    qi, qj = rng.normal(size=2), rng.normal(size=2)

    def t(q):
        return c + np.array([o[0] * q[0] - o[1] * q[1], o[1] * q[0] + o[0] * q[1]])

    before = (t(qi) ** 2).sum() + ((p - t(qj)) ** 2).sum()
    after = (t(qj) ** 2).sum() + ((p - t(qi)) ** 2).sum()
    closed = 2 * p @ (t(qi) - t(qj))
    assert math.isclose(before - after, closed, rel_tol=1e-12, abs_tol=1e-12)


def test_ticking_out_of_step_is_refused():
    world = World(5)
    world.reset(builtin("circular", 5), seed=0, episodes=1)
    placement = SwarmPlacement(world)
    placement.tick(world)
    with pytest.raises(ValueError, match="once per world step"):
        placement.tick(world)


def test_placement_teacher_closes_a_large_circle():
    """N = 21's large circle, which no spring teacher forms (0.006 on the full protocol)."""
    spec = EvalSpec(21, seeds=1, episodes=8)
    res = run_shape(SpringTeacher("placement"), builtin("circular", 21), spec, progress=False)
    assert res.metrics["succ@0.25d"] >= 0.875


RADIOS = {"ideal": None, "lossy": RadioConfig(loss=0.3), "late": RadioConfig(loss=0.2, latency=1, jitter=1),
          "phase": RadioConfig(phase=True, loss=0.2)}


@pytest.mark.parametrize("radio", list(RADIOS.values()), ids=list(RADIOS))
def test_the_board_runs_the_batched_placement(n10_export, radio):
    """firmware/core/placement.c inside board.c, fed the world's SENSE frames and its neighbours'
    layer-0 messages (routed as the batched radio routes them), sends the slot, placement estimate and
    proposal that trainer/placement.py computes for that robot, tick after tick, swaps and reverts
    included.  The world executes the boards' own commands (their odometry is what they
    commanded); robot ids on the wire are the slots robots start with."""
    from tools import require

    require("gcc")
    from swarmform.runtime import engine as En
    from swarmform.spec import protocol as P

    n, ticks = 10, 40
    world = World(n, dtype=torch.float32, radio=radio)
    world.reset(builtin("rectangular", n), seed=4, episodes=1)
    placement = SwarmPlacement(world)
    engines = [En.open_engine("native", n10_export("f32"), 100 + i, 20) for i in range(n)]
    ids = world.slot[0].tolist()  # fixed: a robot's id is the slot it starts with
    points = world.templates[0].points
    wires: dict[tuple[int, int], bytes] = {}  # (sender, tick) -> its layer-0 wire frame
    prev_mask = torch.zeros(n, n, dtype=torch.bool)  # who sensed whom last tick (the ideal radio)
    swaps = 0
    for t in range(ticks):
        placement.tick(world)
        s = world.sense()
        vb = body_velocity(world.heading, world.vel)[0]
        sent, actions = {}, torch.zeros(1, n, 2)
        for i, eng in enumerate(engines):
            if t == 0:
                ep = {"team_size": n, "id": ids[i], "z": world.z[0, i].tolist(),
                      "q": points[ids[i]].tolist()}
                assert eng.feed(P.encode("EPISODE", ep), 0) == []
            for j in range(n):  # the newest copy of each sender this board holds as the tick begins
                if radio is not None:
                    sent_at = int(world.radio.held_before[0, i, j])
                elif bool(prev_mask[i, j]):
                    sent_at = t - 1
                else:
                    continue
                if (j, sent_at) in wires:
                    eng.feed(wires[(j, sent_at)], 0)
            nbr = [{"id": ids[j], "rel_pos": s.rel_pos[0, i, j].tolist(),
                    "rel_heading": float(s.rel_heading[0, i, j])}
                   for j in torch.nonzero(s.mask[0, i]).flatten().tolist()]
            out = [P.decode(f) for f in eng.feed(P.encode("SENSE", {"tick": t, "vel_body": vb[i].tolist(),
                                                                     "nbr": nbr}), 0)]
            m0 = [v for name, v in out if name == "NEIGHBOUR_MSG" and v["layer"] == 0]
            assert len(m0) == 1 and m0[0]["sender"] == ids[i]
            sent[i] = m0[0]
            got = P.decode_message(0, bytes(m0[0]["payload"]))
            want_prop = int(placement.sent_prop[0, 0, i])
            assert got["slot"] == int(world.slot[0, i]), (t, i)
            assert got["prop"] == (P.NO_PROPOSAL if want_prop < 0 else ids[want_prop]), (t, i)
            np.testing.assert_allclose(got["placement"],
                                       torch.cat([placement.c[0, i], placement.o[0, i]]).numpy(),
                                       atol=2e-5, err_msg=f"tick {t}, robot {i}")
            np.testing.assert_allclose(got["q"], points[int(world.slot[0, i])], atol=1e-6)
            for k in range(1, 3):  # the layers close at their deadlines: this test checks the placement
                for name, v in (P.decode(f) for f in eng.poll(10**6 * t + 100 * k)):
                    if name == "ACTION":
                        actions[0, i] = torch.tensor([v["u"], v["w"]])
        for i in range(n):
            fields = ("tick", "layer", "sender", "payload")
            wires[(i, t)] = P.encode("NEIGHBOUR_MSG", {k: sent[i][k] for k in fields})
        prev_mask = s.mask[0].clone()
        world.step(actions)
        swaps = placement.swaps
    assert swaps > 0

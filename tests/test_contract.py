"""The observation contract (trainer.contract) and the batched observation (trainer.observe).

Feature values are checked against numbers worked out by hand from the table's documented
definitions, not against the library's own formulas.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from swarmform.hil_sim.start import EpisodeStart, sample_batch
from swarmform.hil_sim.templates import builtin
from swarmform.hil_sim.world import World
from swarmform.spec.features import (
    EDGE_DIM,
    EDGE_FEATURES,
    K_MAX,
    NEAR_DIST,
    NODE_DIM,
    NODE_FEATURES,
    TARGET_CLIP,
    table_rows,
)
from swarmform.spec.limits import LATENT_DIM
from swarmform.spec.world import DEFAULT
from swarmform.trainer.contract import build_edges, build_node, keep_nearest
from swarmform.trainer.observe import observe

D, R, V = DEFAULT.d, DEFAULT.r_comm, DEFAULT.v_max
F64 = torch.float64


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _slices(table) -> dict[str, slice]:
    return {name: slice(off, off + size) for name, off, size, _, _ in table_rows(table)}


NODE = _slices(NODE_FEATURES)
EDGE = _slices(EDGE_FEATURES)


# ---- the tables ---------------------------------------------------------------------------------
def test_dims_are_the_sum_of_the_table_sizes():
    assert NODE_DIM == sum(f.size for f in NODE_FEATURES)
    assert EDGE_DIM == sum(f.size for f in EDGE_FEATURES)
    # the numbers the exporter and the firmware are sized by
    assert NODE_DIM == 2 + 1 + 1 + 1 + 1 + 2 + 1 + LATENT_DIM + 2 + 1 == 16  # nothing sized by the team
    assert EDGE_DIM == 2 + 1 + 2 + 2 + 2 + LATENT_DIM + 1 + 1 + 2 + 2 + 1 == 20
    assert len({f.name for f in NODE_FEATURES}) == len(NODE_FEATURES)
    assert len({f.name for f in EDGE_FEATURES}) == len(EDGE_FEATURES)


@pytest.mark.parametrize("table,dim", [(NODE_FEATURES, NODE_DIM), (EDGE_FEATURES, EDGE_DIM)])
def test_table_rows_are_contiguous(table, dim):
    rows = table_rows(table)
    assert [r[0] for r in rows] == [f.name for f in table]
    assert [r[2] for r in rows] == [f.size for f in table]
    assert [r[3] for r in rows] == [f.scale for f in table]
    assert [r[4] for r in rows] == [f.doc for f in table]
    assert rows[0][1] == 0
    for (_, off, size, _, _), (_, nxt, _, _, _) in zip(rows, rows[1:], strict=False):
        assert nxt == off + size
    assert rows[-1][1] + rows[-1][2] == dim
    assert all(r[3] > 0 for r in rows)


# ---- build_edges --------------------------------------------------------------------------------
def _random_edge_inputs(gen, b=3, k=7):
    rel_pos = (torch.rand(b, k, 2, generator=gen, dtype=F64) - 0.5) * 0.3
    rel_heading = (torch.rand(b, k, generator=gen, dtype=F64) - 0.5) * 2 * math.pi
    vel = (torch.rand(b, 2, generator=gen, dtype=F64) - 0.5) * 0.1
    nbr_vel = (torch.rand(b, k, 2, generator=gen, dtype=F64) - 0.5) * 0.1
    nbr_z = torch.randn(b, k, 4, generator=gen, dtype=F64)
    d_des = 0.03 + 0.2 * torch.rand(b, k, generator=gen, dtype=F64)
    return rel_pos, rel_heading, vel, nbr_vel, nbr_z, d_des


def test_build_edges_zeroes_masked_out_rows():
    gen = torch.Generator().manual_seed(3)
    inputs = _random_edge_inputs(gen)
    mask = torch.rand(3, 7, generator=gen) < 0.5
    mask[0, 0], mask[0, 1] = True, False
    e = build_edges(mask, *inputs)
    assert e.shape == (3, 7, EDGE_DIM)
    assert torch.all(e[~mask] == 0)
    # kept rows are the unmasked computation, untouched
    full = build_edges(torch.ones_like(mask), *inputs)
    assert torch.equal(e[mask], full[mask])
    assert torch.all(full[~mask].abs().sum(-1) > 0)  # so the zeros above were the mask's doing


def test_build_edges_hand_case():
    # neighbour 0: at body-frame (0.03, 0.04) -> distance 0.05, bearing (sin, cos) = (0.8, 0.6);
    #   heading pi/3 relative to i; sends v = (0.02, -0.01) in its own frame; D = 2d (> d).
    # neighbour 1: at (-0.02, 0), heading -pi/2, D = 0.03 (< d, so the spring weight is 1).
    # neighbour 2: masked out.
    rel_pos = torch.tensor([[[0.03, 0.04], [-0.02, 0.0], [0.05, 0.05]]], dtype=F64)
    rel_heading = torch.tensor([[math.pi / 3, -math.pi / 2, 1.0]], dtype=F64)
    vel = torch.tensor([[0.01, 0.005]], dtype=F64)
    nbr_vel = torch.tensor([[[0.02, -0.01], [0.01, 0.0], [0.03, 0.03]]], dtype=F64)
    nbr_z = torch.tensor([[[0.1, -0.2, 0.3, -0.4], [1.0, 2.0, 3.0, 4.0], [9.0, 9.0, 9.0, 9.0]]],
                         dtype=F64)
    d_des = torch.tensor([[2 * D, 0.03, 0.05]], dtype=F64)
    mask = torch.tensor([[True, True, False]])
    e = build_edges(mask, rel_pos, rel_heading, vel, nbr_vel, nbr_z, d_des)[0]

    def check(row, name, want):
        np.testing.assert_allclose(e[row, EDGE[name]].numpy(), np.asarray(want, dtype=float),
                                   rtol=0, atol=1e-12, err_msg=f"row {row}, {name}")

    # neighbour 0
    c, s = 0.5, math.sqrt(3) / 2
    check(0, "rel_pos", [0.03 / R, 0.04 / R])
    check(0, "dist", [0.05 / D])
    check(0, "bearing", [0.8, 0.6])
    check(0, "rel_heading", [s, c])
    vj = (c * 0.02 - s * -0.01, s * 0.02 + c * -0.01)  # j's velocity rotated into i's frame
    check(0, "rel_vel", [(vj[0] - 0.01) / V, (vj[1] - 0.005) / V])
    check(0, "z_src", [0.1, -0.2, 0.3, -0.4])
    check(0, "d_des", [2.0])
    err = 0.05 - 2 * D  # -0.04: too close, the spring pushes away from j
    check(0, "dist_err", [err / D])
    check(0, "spring", [err * 0.6 / D, err * 0.8 / D])
    check(0, "spring_w", [err * 0.6 / D * 0.25, err * 0.8 / D * 0.25])  # (d / 2d)^2
    # neighbour 1: straight behind, rotated by -90 degrees
    check(1, "rel_pos", [-0.02 / R, 0.0])
    check(1, "dist", [0.02 / D])
    check(1, "bearing", [0.0, -1.0])
    check(1, "rel_heading", [-1.0, 0.0])
    check(1, "rel_vel", [(0.0 - 0.01) / V, (-0.01 - 0.005) / V])
    check(1, "z_src", [1.0, 2.0, 3.0, 4.0])
    check(1, "d_des", [0.03 / D])
    check(1, "dist_err", [(0.02 - 0.03) / D])
    check(1, "spring", [(0.02 - 0.03) * -1.0 / D, 0.0])
    check(1, "spring_w", [(0.02 - 0.03) * -1.0 / D, 0.0])  # weight (d / max(0.03, d))^2 = 1
    # neighbour 2
    assert torch.all(e[2] == 0)


# ---- build_node ---------------------------------------------------------------------------------
def test_build_node_hand_case():
    # robot 0: four neighbours and one masked-out entry (closer than all, ahead: must be ignored)
    #   j0 (0.04, 0)    dist 0.040 ahead   near   front (0.045 - 0.040) / 0.015 = 1/3
    #   j1 (-0.03, 0)   dist 0.030 behind  near   (behind: no front risk)
    #   j2 (0, 0.1)     dist 0.100 beside
    #   j3 (0.01, 0)    masked out
    #   j4 (0.03, 0.02) dist 0.0361 ahead  near   front (0.045 - 0.0361) / 0.015 = 0.596
    # robot 1: alone.
    assert NEAR_DIST == pytest.approx(0.045) and DEFAULT.contact_dist == pytest.approx(0.03)
    rel_pos = torch.tensor([[[0.04, 0.0], [-0.03, 0.0], [0.0, 0.1], [0.01, 0.0], [0.03, 0.02]],
                            [[0.0, 0.0]] * 5], dtype=F64)
    dist = torch.sqrt((rel_pos**2).sum(-1))
    mask = torch.tensor([[True, True, True, False, True], [False] * 5])
    vel = torch.tensor([[0.006, 0.008], [0.0, 0.0]], dtype=F64)  # speed 0.01 = 0.2 v_max
    prev = torch.tensor([[0.5, -0.2], [-0.1, 1.0]], dtype=F64)
    z = torch.tensor([[0.5, -1.0, 2.0, 0.0], [1.0, 1.0, 1.0, 1.0]], dtype=F64)
    target = torch.tensor([[0.03, -0.04], [0.3, 0.4]], dtype=F64)  # 0.05 m (inside the clip), 0.5 m
    x = build_node(vel, prev, z, target, mask, dist, rel_pos)
    assert x.shape == (2, NODE_DIM)

    def check(row, name, want):
        np.testing.assert_allclose(x[row, NODE[name]].numpy(), np.asarray(want, dtype=float),
                                   rtol=0, atol=1e-12, err_msg=f"row {row}, {name}")

    check(0, "vel_body", [0.12, 0.16])
    check(0, "nn_dist", [0.03 / D])
    check(0, "risk_near", [3 / 4])
    check(0, "risk_front", [(0.045 - math.hypot(0.03, 0.02)) / 0.015])
    check(0, "stuck", [0.5 - 0.2])
    check(0, "prev_action", [0.5, -0.2])
    check(0, "degree", [4 / K_MAX])
    check(0, "z", [0.5, -1.0, 2.0, 0.0])
    check(0, "target", [0.03 / D, -0.04 / D])
    check(0, "target_far", [0.05 / R])
    # alone: nearest neighbour "at r_comm", no risk, not stuck (|u_prev| = 0.1 with speed 0 -> 0.1)
    check(1, "nn_dist", [R / D])
    check(1, "risk_near", [0.0])
    check(1, "risk_front", [0.0])
    check(1, "stuck", [0.1])
    check(1, "degree", [0.0])
    check(1, "target", [TARGET_CLIP * 0.6 / D, TARGET_CLIP * 0.8 / D])  # clipped to TARGET_CLIP
    check(1, "target_far", [1.0])  # clipped to r_comm


def test_build_node_caps_risk_near_and_front():
    # six neighbours inside contact distance, one dead ahead: counts cap at 4, front at 1
    ang = torch.linspace(0, 2 * math.pi, 7, dtype=F64)[:-1]
    rel_pos = 0.029 * torch.stack([torch.cos(ang), torch.sin(ang)], -1)[None]
    dist = torch.sqrt((rel_pos**2).sum(-1))
    mask = torch.ones(1, 6, dtype=torch.bool)
    x = build_node(torch.zeros(1, 2, dtype=F64), torch.tensor([[1.0, 0.0]], dtype=F64),
                   torch.zeros(1, 4, dtype=F64), torch.zeros(1, 2, dtype=F64), mask, dist, rel_pos)[0]
    assert float(x[NODE["risk_near"]]) == pytest.approx(1.0)
    assert float(x[NODE["risk_front"]]) == pytest.approx(1.0)
    assert float(x[NODE["stuck"]]) == pytest.approx(1.0)  # full command, not moving
    assert float(x[NODE["degree"]]) == pytest.approx(6 / K_MAX)


# ---- keep_nearest -------------------------------------------------------------------------------
def test_keep_nearest_keeps_exactly_the_k_nearest():
    gen = torch.Generator().manual_seed(11)
    b, k_all, k = 50, 30, K_MAX
    dist = torch.rand(b, k_all, generator=gen, dtype=F64)
    mask = torch.rand(b, k_all, generator=gen) < 0.7
    mask[0] = True  # 30 candidates
    mask[1] = False
    mask[1, :5] = True  # fewer than k: all kept
    kept = keep_nearest(mask, dist, k)
    assert not torch.any(kept & ~mask)
    for row in range(b):
        cand = torch.nonzero(mask[row]).flatten()
        want = cand[torch.argsort(dist[row, cand])][:k]
        assert sorted(torch.nonzero(kept[row]).flatten().tolist()) == sorted(want.tolist()), row
    assert int(kept[0].sum()) == k and int(kept[1].sum()) == 5


def test_keep_nearest_ties_by_index_and_short_rows_untouched():
    mask = torch.ones(1, 20, dtype=torch.bool)
    mask[0, 3] = False
    dist = torch.full((1, 20), 0.1, dtype=F64)
    kept = keep_nearest(mask, dist, 16)
    assert torch.nonzero(kept[0]).flatten().tolist() == [i for i in range(17) if i != 3]
    small = torch.rand(2, 16) < 0.5
    assert torch.equal(keep_nearest(small, torch.rand(2, 16), 16), small)


# ---- observe: locality and scale ----------------------------------------------------------------
def _load(world: World, pos, heading, z, slot, tpl) -> None:
    world.load(EpisodeStart(pos[None], heading[None], z[None], slot[None]), tpl)


def test_observe_is_local():
    """Moving a robot that stays outside r_comm of robot i changes nothing robot i observes."""
    n, i, j = 8, 0, 7
    rng = np.random.default_rng(5)
    # robots 0..3 in a cluster around the origin, 4..6 in a second cluster 0.5 m away, 7 between
    pos = np.concatenate([rng.uniform(-0.05, 0.05, (4, 2)), 0.5 + rng.uniform(-0.05, 0.05, (3, 2)),
                          [[0.3, 0.3]]])
    heading = rng.uniform(-math.pi, math.pi, n)
    z = rng.standard_normal((n, 4))
    slot = np.argsort(np.argsort(z[:, 0]))
    tpl = builtin("circular", n)
    moved = pos.copy()
    moved[j] = [0.52, 0.49]  # now inside the second cluster, still far from robot i
    for p in (pos, moved):
        assert np.linalg.norm(p[j] - p[i]) > R
    vel = torch.as_tensor(rng.uniform(-0.05, 0.05, (1, n, 2)))
    last = torch.as_tensor(rng.uniform(-1, 1, (1, n, 2)))
    obs = []
    for p in (pos, moved):
        w = World(n)
        _load(w, p, heading, z, slot, tpl)
        w.vel, w.last_action = vel.clone(), last.clone()
        obs.append(observe(w))
    a, b = obs
    assert int(a.mask[0, i].sum()) == 3  # i does see its own cluster
    assert torch.equal(a.node[0, i], b.node[0, i])
    assert torch.equal(a.edge[0, i], b.edge[0, i])
    assert torch.equal(a.mask[0, i], b.mask[0, i])
    for k in range(4):  # the whole first cluster is untouched
        assert torch.equal(a.node[0, k], b.node[0, k]) and torch.equal(a.edge[0, k], b.edge[0, k])
    # ... while the second cluster, which robot 7 joined, does see the move
    assert not torch.equal(a.node[0, 4], b.node[0, 4])
    assert bool(b.mask[0, 4, j]) and not bool(a.mask[0, 4, j])


@pytest.mark.parametrize("n", [4, 10, 30])
def test_observe_features_finite_and_bounded(n):
    gen = torch.Generator().manual_seed(n)
    world = World(n)
    tpl = [builtin(s, n) for s in ("triangular", "circular", "rectangular", "hexagonal")]
    world.reset(tpl, seed=7, episodes=4)
    worst = 0.0
    for step in range(6):
        obs = observe(world)
        assert obs.node.shape == (4, n, NODE_DIM) and obs.edge.shape == (4, n, n, EDGE_DIM)
        for x in (obs.node, obs.edge):
            assert bool(torch.isfinite(x).all()), step
            worst = max(worst, float(x.abs().max()))
        assert torch.all(obs.edge[~obs.mask] == 0)
        assert int(obs.mask.sum(-1).max()) <= K_MAX
        action = torch.rand(4, n, 2, generator=gen, dtype=F64) * 2 - 1
        world.step(action)
    assert worst < 50
    # random states beyond the sampler's: a tight random blob with random velocities and commands
    pos = torch.rand(4, n, 2, generator=gen, dtype=F64) * 0.1 * math.sqrt(n / 4)
    start = EpisodeStart(pos.numpy(), (torch.rand(4, n, generator=gen, dtype=F64).numpy() - 0.5) * 6.28,
                         torch.randn(4, n, 4, generator=gen, dtype=F64).numpy(),
                         np.stack([np.random.default_rng(e).permutation(n) for e in range(4)]))
    world.load(start, tpl)
    world.vel = (torch.rand(4, n, 2, generator=gen, dtype=F64) - 0.5) * 0.4  # push-apart speeds
    world.last_action = torch.rand(4, n, 2, generator=gen, dtype=F64) * 2 - 1
    obs = observe(world)
    for x in (obs.node, obs.edge):
        assert bool(torch.isfinite(x).all())
        assert float(x.abs().max()) < 50


def test_observe_rows_match_sensing():
    """Spot check observe() against the world's own sensing for one robot of one episode."""
    n = 6
    world = World(n)
    world.load(sample_batch(n, 2, 1), builtin("triangular", n))
    s = world.sense()
    obs = observe(world)
    i = 0
    for j in range(n):
        if not bool(s.mask[0, i, j]):
            assert torch.all(obs.edge[0, i, j] == 0)
            continue
        x, y = (float(v) for v in s.rel_pos[0, i, j])
        assert float(obs.edge[0, i, j, EDGE["rel_pos"]][0]) == pytest.approx(x / R, abs=1e-6)
        assert float(obs.edge[0, i, j, EDGE["rel_pos"]][1]) == pytest.approx(y / R, abs=1e-6)
        want_d = float(world.d_slot[0, world.slot[0, i], world.slot[0, j]])
        assert float(obs.edge[0, i, j, EDGE["d_des"]][0]) == pytest.approx(want_d / D, abs=1e-6)
        np.testing.assert_allclose(obs.edge[0, i, j, EDGE["z_src"]].numpy(), world.z[0, j].numpy(),
                                   atol=1e-6)
    # the first tick: the placement sits on the robot along its heading, so the target is its slot's point
    q = torch.as_tensor(world.templates[0].points[int(world.slot[0, i])])
    want = q * min(1.0, TARGET_CLIP / float(q.norm())) / D
    np.testing.assert_allclose(obs.node[0, i, NODE["target"]].numpy(), want.numpy(), atol=1e-6)

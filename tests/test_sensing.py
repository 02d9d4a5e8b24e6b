"""Sensing and strict locality: what robot i sees, and does, depends on robots inside r_comm only."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from board_reference import board_inputs

from swarmform.hil_sim.sensing import nearest_first, sense
from swarmform.hil_sim.server import EpisodeServer
from swarmform.hil_sim.start import EpisodeStart
from swarmform.hil_sim.templates import builtin
from swarmform.hil_sim.world import World
from swarmform.spec.features import K_MAX
from swarmform.spec.limits import LATENT_DIM, SENSE_MAX
from swarmform.spec.world import DEFAULT, SensorNoise
from swarmform.trainer.contract import keep_nearest
from swarmform.trainer.teacher import spring_action

R = DEFAULT.r_comm
N = 9


def comm_graph(pos: torch.Tensor) -> torch.Tensor:
    """The truth the sensing is held to: (E, N, N) bool, j strictly inside r_comm of i, j != i."""
    diff = pos[:, None, :, :] - pos[:, :, None, :]
    eye = torch.eye(pos.shape[1], dtype=torch.bool)
    return ((diff**2).sum(-1) < R**2) & ~eye


def _world(pos: np.ndarray, heading: np.ndarray, noise: SensorNoise | None = None, slot=None) -> World:
    n = len(pos)
    world = World(n, noise=noise)
    slot = np.arange(n) if slot is None else slot
    start = EpisodeStart(pos[None], heading[None], np.zeros((1, n, LATENT_DIM)), np.asarray(slot)[None])
    world.load(start, builtin("hexagonal", n), noise_seed=17)
    return world


def _scene(seed: int):
    """Random robots in a 0.5 m square, robot i and a robot k outside r_comm of i, and a new place for
    k, again outside r_comm of i (and, to move something that matters, near some other robot)."""
    rng = np.random.default_rng(seed)
    while True:
        pos = rng.uniform(-0.25, 0.25, (N, 2))
        dist = np.hypot(*(pos[:, None] - pos[None]).transpose(2, 0, 1))
        if (dist + np.eye(N)).min() < 0.035:
            continue
        i = int(rng.integers(N))
        others = [j for j in range(N) if j != i and dist[i, j] >= R * 1.01]
        nbrs = [j for j in range(N) if j != i and dist[i, j] < R * 0.99]
        if others and nbrs:
            break
    k = others[int(rng.integers(len(others)))]
    while True:
        new = rng.uniform(-0.4, 0.4, 2)
        if np.hypot(*(new - pos[i])) >= R * 1.01:
            break
    moved = pos.copy()
    moved[k] = new
    heading = rng.uniform(-math.pi, math.pi, N)
    slot = rng.permutation(N)
    return pos, moved, heading, slot, i, k, nbrs


def _row(s, i):
    return [s.mask[0, i], s.rel_pos[0, i], s.rel_heading[0, i], s.range[0, i], s.bearing[0, i]]


NOISE = SensorNoise(range_std=0.004, bearing_std=0.05, heading_std=0.1)


@pytest.mark.parametrize("noise", [None, NOISE], ids=["exact", "noisy"])
@pytest.mark.parametrize("seed", range(6))
def test_moving_a_far_robot_changes_nothing_for_i(seed, noise):
    pos, moved, heading, slot, i, k, _ = _scene(seed)
    w1, w2 = _world(pos, heading, noise, slot), _world(moved, heading, noise, slot)
    s1, s2 = w1.sense(), w2.sense()
    for a, b in zip(_row(s1, i), _row(s2, i), strict=True):
        assert torch.equal(a, b)
    a1 = spring_action(s1, w1.d_pair)[0, i]
    a2 = spring_action(s2, w2.d_pair)[0, i]
    assert torch.equal(a1, a2)
    # the move was real: some robot's view did change (k's own row at least)
    assert not torch.equal(s1.rel_pos, s2.rel_pos)
    # and i's entries for non-neighbours are exactly zero
    assert not bool(s1.mask[0, i, k])
    assert float(s1.rel_pos[0, i, k].abs().sum()) == 0.0
    assert float(s1.range[0, i, k]) == 0.0 and float(s1.rel_heading[0, i, k]) == 0.0


@pytest.mark.parametrize("seed", range(3))
def test_moving_a_neighbour_does_change_what_i_senses(seed):
    """The control of the locality test: a neighbour's move is seen by i."""
    pos, _, heading, slot, i, _, nbrs = _scene(seed)
    moved = pos.copy()
    moved[nbrs[0]] += (pos[i] - pos[nbrs[0]]) * 0.1  # a little closer to i, still a neighbour
    s1, s2 = _world(pos, heading, None, slot).sense(), _world(moved, heading, None, slot).sense()
    assert torch.equal(s1.mask[0, i], s2.mask[0, i])
    assert not torch.equal(s1.rel_pos[0, i], s2.rel_pos[0, i])
    assert not torch.equal(s1.range[0, i], s2.range[0, i])


def test_moving_a_neighbour_changes_the_teachers_action():
    pos = np.array([[0.0, 0.0], [0.1, 0.0], [0.5, 0.5], [0.9, 0.5]])
    heading = np.zeros(4)
    w1 = _world(pos, heading)
    moved = pos.copy()
    moved[1] = [0.0, 0.1]
    w2 = _world(moved, heading)
    a1 = spring_action(w1.sense(), w1.d_pair)[0, 0]
    a2 = spring_action(w2.sense(), w2.d_pair)[0, 0]
    np.testing.assert_allclose(a1.numpy(), [1.0, 0.0], atol=1e-12)  # pulled straight ahead
    np.testing.assert_allclose(a2.numpy(), [0.0, 1.0], atol=1e-12)  # pulled to the left: turn first


@pytest.mark.parametrize("seed", range(3))
def test_noise_never_touches_the_mask(seed):
    pos, _, heading, slot, *_ = _scene(seed)
    exact = _world(pos, heading, None, slot).sense()
    noisy = _world(pos, heading, SensorNoise(range_std=0.05, bearing_std=0.5, heading_std=0.5), slot).sense()
    truth = comm_graph(torch.as_tensor(pos[None]))
    assert torch.equal(exact.mask, truth)
    assert torch.equal(noisy.mask, truth)
    m = truth[..., None]
    # noise is on: neighbours' measurements differ from the exact ones ...
    assert float((noisy.rel_pos - exact.rel_pos).abs().max()) > 1e-3
    assert float((noisy.rel_heading - exact.rel_heading).abs().max()) > 1e-3
    # ... and non-neighbours stay exactly zero
    assert float((noisy.rel_pos * ~m).abs().max()) == 0.0
    assert float((noisy.range * ~truth).abs().max()) == 0.0
    assert float((noisy.rel_heading * ~truth).abs().max()) == 0.0
    # the sensed range is the norm of the sensed relative position
    np.testing.assert_allclose(noisy.range.numpy(), noisy.rel_pos.norm(dim=-1).numpy(), atol=1e-15)


def test_noise_statistics_and_caching():
    rng = np.random.default_rng(0)
    pos = rng.uniform(-0.05, 0.05, (1, 40, 2))
    heading = torch.zeros(1, 40, dtype=torch.float64)
    noise = SensorNoise(range_std=0.002)
    g = torch.Generator().manual_seed(0)
    s = sense(torch.as_tensor(pos), heading, noise=noise, generator=g)
    e = sense(torch.as_tensor(pos), heading)
    err = (s.range - e.range)[s.mask & (e.range > 0.01)]
    assert abs(float(err.mean())) < 3e-4
    assert 0.0015 < float(err.std()) < 0.0025
    # the world draws noise once per step: sense() twice in a tick gives the same reading
    world = _world(pos[0, :12], np.zeros(12), noise)
    assert world.sense() is world.sense()


def test_body_frame():
    # robot 0 at the origin facing +y; robot 1 0.1 m ahead of it; robot 2 0.1 m to its right
    pos = np.array([[0.0, 0.0], [0.0, 0.1], [0.1, 0.0], [0.5, 0.5]])
    heading = np.array([math.pi / 2, math.pi, -math.pi / 2 + 0.3, 0.0])
    s = sense(torch.as_tensor(pos[None]), torch.as_tensor(heading[None]))
    np.testing.assert_allclose(s.rel_pos[0, 0, 1].numpy(), [0.1, 0.0], atol=1e-15)
    np.testing.assert_allclose(s.rel_pos[0, 0, 2].numpy(), [0.0, -0.1], atol=1e-15)
    assert float(s.bearing[0, 0, 2]) == pytest.approx(-math.pi / 2)
    assert float(s.range[0, 1, 2]) == pytest.approx(math.sqrt(0.02))
    # rel_heading[i, j] = wrap(theta_j - theta_i)
    assert float(s.rel_heading[0, 0, 1]) == pytest.approx(math.pi / 2)
    assert float(s.rel_heading[0, 1, 2]) == pytest.approx(-math.pi / 2 + 0.3 - math.pi + 2 * math.pi)
    assert s.mask[0].tolist() == [[False, True, True, False], [True, False, True, False],
                                  [True, True, False, False], [False, False, False, False]]


def test_comm_radius_is_strict():
    pos = torch.tensor([[[0.0, 0.0], [R, 0.0], [0.0, R * (1 - 1e-9)]]], dtype=torch.float64)
    for m in (comm_graph(pos)[0], sense(pos, torch.zeros(1, 3, dtype=torch.float64)).mask[0]):
        assert not bool(m[0, 1]) and not bool(m[1, 0])
        assert bool(m[0, 2]) and bool(m[2, 0])
        assert not bool(m.diagonal().any())


# ---- the neighbour-selection rule: one function, every site ---------------------------------------
def _rule(mask, dist, k: int) -> list[int]:
    """The rule as written: the neighbours sorted by (distance, index), the first k."""
    return sorted((i for i in range(len(mask)) if mask[i]), key=lambda i: (float(dist[i]), i))[:k]


def test_nearest_first_is_the_rule_ties_and_all():
    gen = torch.Generator().manual_seed(5)
    mask = torch.rand(40, 24, generator=gen) < 0.6
    dist = torch.randint(0, 6, (40, 24), generator=gen).double() / 10  # many equal distances
    for k in (1, 5, K_MAX, 24, 30):
        order, valid = nearest_first(mask, dist, k)
        assert order.shape == valid.shape == (40, min(24, k))
        for row in range(40):
            want = _rule(mask[row], dist[row], k)
            assert order[row, valid[row]].tolist() == want, (k, row)
            assert valid[row].tolist() == [True] * len(want) + [False] * (order.shape[1] - len(want))


@pytest.mark.parametrize("noise", [None, NOISE], ids=["exact", "noisy"])
def test_every_site_selects_the_same_neighbours(noise):
    """A crowd (more than SENSE_MAX in range of some robots): the SENSE list, the board's kept
    neighbours (tests/board_reference.py, export/rollout.py) and the contract's mask all apply the one
    rule."""
    from swarmform.export.rollout import per_board
    from swarmform.trainer.observe import observe

    n, rng = 60, np.random.default_rng(4)
    server = EpisodeServer(builtin("hexagonal", n), seed=4, episode=0, horizon=10, noise=noise)
    pos = np.round(rng.uniform(-0.12, 0.12, (n, 2)), 2)  # on a 1 cm grid: equal ranges happen
    z = np.zeros((1, n, LATENT_DIM))
    start = EpisodeStart(pos[None], rng.uniform(-3, 3, (1, n)), z, np.arange(n)[None])
    server.world.load(start, server.template, noise_seed=17)
    s = server.world.sense()
    mask, rng = s.mask[0], s.range[0]
    sensed = server.sense_all()
    kept = keep_nearest(s.mask, s.range)[0]
    boards = per_board(server.world, observe(server.world), torch.zeros(1, server.n, 1))
    assert max(int(m.sum()) for m in mask) > SENSE_MAX
    for i in range(server.n):
        assert sensed[i].ids == _rule(mask[i], rng[i], SENSE_MAX)
        nearest = _rule(mask[i], rng[i], K_MAX)
        assert board_inputs(server.world, 0, i).nbr == nearest == sensed[i].ids[:K_MAX]
        assert torch.nonzero(kept[i]).flatten().tolist() == sorted(nearest)
        assert boards.nbr[i, boards.mask[i]].tolist() == nearest

"""The GAT+GRU actor: per-board form against the batched form, equivariance, cost, gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from board_reference import board_inputs, board_tick
from torch.distributions import Normal

from swarmform.hil_sim.start import EpisodeStart, sample_batch
from swarmform.hil_sim.templates import builtin
from swarmform.hil_sim.world import World
from swarmform.spec.features import EDGE_DIM, HIDDEN, K_MAX, NODE_DIM
from swarmform.trainer.actor import Actor
from swarmform.trainer.observe import observe

# The two forms compute the same function in a different order (per board over K_MAX padded
# neighbours vs batched over the whole team, and a permuted team), so they are compared in float64,
# where no kernel's summation order matters: float64's unit roundoff 1.1e-16, times the longest dot
# product (3 x HIDDEN = 96 terms, Higham's gamma_n bound for any order) and the sizes along the
# way (|weights x inputs| summed <= ~30 for these std 0.3 nets), through some 10 layers, is about
# 3e-12 at worst; measured (AMD EPYC, AVX2 and ATEN_CPU_CAPABILITY=default) below 1e-14.  In
# float32 the same comparisons measured 2.7e-6 with torch's AVX2 kernels and 3.2e-6 with
# ATEN_CPU_CAPABILITY=default against the former 1e-5: a margin that depended on the CPU.  A real
# difference between the forms (a neighbour dropped, k_max not reached, an edge transposed) is
# 1e-3 or more (test_board_tick_with_fewer_boards_than_k_max_differs_when_truncated).
F64 = torch.float64
TOL = 1e-11


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _actor(seed: int = 0, std: float = 0.3, hidden: int = HIDDEN) -> Actor:
    torch.manual_seed(seed)
    actor = Actor(hidden=hidden)
    with torch.no_grad():
        for p in actor.parameters():
            p.normal_(0.0, std)
    return actor


def _hex_patch(n: int, spacing: float) -> np.ndarray:
    """The n lattice points of a triangular (hexagonally packed) lattice nearest the origin."""
    pts = [(spacing * (a + b / 2), spacing * b * math.sqrt(3) / 2)
           for a in range(-8, 9) for b in range(-8, 9)]
    pts.sort(key=lambda p: (round(math.hypot(*p), 9), math.atan2(p[1], p[0])))
    return np.array(pts[:n])


def _world(pos, heading, z, slot, tpl, vel=None, last=None) -> World:
    w = World(len(pos))
    w.load(EpisodeStart(pos[None], heading[None], z[None], slot[None]), tpl)
    if vel is not None:
        w.vel = torch.as_tensor(vel[None], dtype=w.dtype)
    if last is not None:
        w.last_action = torch.as_tensor(last[None], dtype=w.dtype)
    return w


def _random_state(n: int, pos: np.ndarray, seed: int):
    rng = np.random.default_rng(seed)
    heading = rng.uniform(-math.pi, math.pi, n)
    z = rng.standard_normal((n, 4))
    slot = np.argsort(np.argsort(z[:, 0]))
    vel = rng.uniform(-0.05, 0.05, (n, 2))
    last = rng.uniform(-1, 1, (n, 2))
    return pos, heading, z, slot, vel, last


def _sampled_state(n: int, seed: int):
    return _random_state(n, sample_batch(n, seed, 1).pos[0], seed)


def _dense_state(n: int = 30, seed: int = 1):
    return _random_state(n, _hex_patch(n, 0.035), seed)


# ---- (a) per-board parity -----------------------------------------------------------------------
@pytest.mark.parametrize("case", ["n10", "dense30"])
def test_board_tick_equals_batched_forward(case):
    state = _sampled_state(10, 4) if case == "n10" else _dense_state(30)
    n = len(state[0])
    world = _world(*state[:4], builtin("triangular", n), vel=state[4], last=state[5])
    counts = world.sense().mask[0].sum(-1)
    if case == "dense30":
        assert int((counts > K_MAX).sum()) >= 5, counts  # truncation to the nearest 16 is exercised
        # and the truncation keeps the nearest ones, nearest first
        b = board_inputs(world, 0, int(counts.argmax()))
        rng_ = world.sense().range[0, int(counts.argmax())]
        kept = rng_[b.nbr]
        assert len(b.nbr) == K_MAX and torch.all(kept[1:] >= kept[:-1])
        others = [j for j in torch.nonzero(world.sense().mask[0, int(counts.argmax())]).flatten().tolist()
                  if j not in b.nbr]
        assert float(rng_[others].min()) >= float(kept.max())
    else:
        assert int(counts.min()) >= 1 and int(counts.max()) <= K_MAX
    actor = _actor(seed=n).to(F64)
    gen = torch.Generator().manual_seed(n)
    h = torch.randn(1, n, actor.hidden, generator=gen, dtype=F64)
    obs = observe(world, dtype=F64)
    with torch.no_grad():
        mu, h_new = actor(obs.node, obs.edge, obs.mask, h)
    mu_b, h_b = board_tick(actor, world, 0, h[0], dtype=F64)
    assert mu_b.shape == (n, 2) and h_b.shape == (n, actor.hidden)
    # non-trivial: the actions spread, and the state moved away from the one given
    assert float(mu.std()) > 0.1 and float((h_new - h).abs().max()) > 0.1
    assert float((mu[0] - mu_b).abs().max()) <= TOL
    assert float((h_new[0] - h_b).abs().max()) <= TOL


def test_board_tick_with_fewer_boards_than_k_max_differs_when_truncated():
    """With k_max = 4 the per-board form really drops far neighbours (so k_max reaches it)."""
    state = _dense_state(30)
    world = _world(*state[:4], builtin("triangular", 30), vel=state[4], last=state[5])
    actor = _actor(seed=2).to(F64)
    h = torch.zeros(30, actor.hidden, dtype=F64)
    mu16, _ = board_tick(actor, world, 0, h, dtype=F64)
    mu4, _ = board_tick(actor, world, 0, h, k_max=4, dtype=F64)
    obs4 = observe(world, k_max=4, dtype=F64)
    with torch.no_grad():
        mu4_batched, _ = actor(obs4.node, obs4.edge, obs4.mask, h[None])
    assert float((mu4 - mu4_batched[0]).abs().max()) <= TOL
    assert float((mu4 - mu16).abs().max()) > 1e-3


# ---- (b) permutation equivariance ---------------------------------------------------------------
@pytest.mark.parametrize("case", ["n10", "dense30"])
def test_permutation_equivariance(case):
    pos, heading, z, slot, vel, last = _sampled_state(10, 8) if case == "n10" else _dense_state(30, 3)
    n = len(pos)
    if case == "dense30":  # break the lattice's exact distance ties, which are broken by index
        pos = pos + np.random.default_rng(0).uniform(-2e-4, 2e-4, pos.shape)
    tpl = builtin("circular", n)
    perm = np.random.default_rng(n).permutation(n)
    assert not np.array_equal(perm, np.arange(n))
    actor = _actor(seed=5).to(F64)
    h = torch.randn(1, n, actor.hidden, generator=torch.Generator().manual_seed(1), dtype=F64)
    w1 = _world(pos, heading, z, slot, tpl, vel, last)
    w2 = _world(pos[perm], heading[perm], z[perm], slot[perm], tpl, vel[perm], last[perm])
    with torch.no_grad():
        o1, o2 = observe(w1, dtype=F64), observe(w2, dtype=F64)
        mu1, h1 = actor(o1.node, o1.edge, o1.mask, h)
        mu2, h2 = actor(o2.node, o2.edge, o2.mask, h[:, perm])
    p = torch.as_tensor(perm)
    assert torch.equal(o2.mask[0], o1.mask[0][p][:, p])
    assert float((mu2[0] - mu1[0, p]).abs().max()) <= TOL
    assert float((h2[0] - h1[0, p]).abs().max()) <= TOL
    assert float(mu1.std()) > 0.1  # a constant output would pass trivially


# ---- (c) a robot alone --------------------------------------------------------------------------
def _isolated_world():
    n = 6
    pos, heading, z, slot, vel, last = _sampled_state(n, 2)
    pos = pos.copy()
    pos[0] = [2.0, 2.0]  # far from everyone
    world = _world(pos, heading, z, slot, builtin("triangular", n), vel, last)
    assert not bool(world.sense().mask[0, 0].any()) and not bool(world.sense().mask[0, :, 0].any())
    return world


def test_robot_without_neighbours_gets_a_finite_action():
    world = _isolated_world()
    actor = _actor(seed=9).to(F64)
    h = torch.randn(1, world.n, actor.hidden, generator=torch.Generator().manual_seed(0), dtype=F64)
    obs = observe(world, dtype=F64)
    assert not bool(obs.mask[0, 0].any())
    with torch.no_grad():
        mu, h_new = actor(obs.node, obs.edge, obs.mask, h)
        # alone, both attention layers reduce to elu(own message)
        m0 = actor.stage_a(obs.node[0, 0])
        m1 = actor.gat2.message(torch.nn.functional.elu(m0))
        h2 = torch.nn.functional.elu(m1)
        g = actor.gru(h2[None], h[0, :1])[0]
        mu_alone = actor.head(g)
    assert bool(torch.isfinite(mu).all()) and bool(torch.isfinite(h_new).all())
    assert float((h_new[0, 0] - g).abs().max()) <= TOL
    assert float((mu[0, 0] - mu_alone).abs().max()) <= TOL
    assert bool(torch.isfinite(torch.tanh(mu[0, 0])).all())


def test_board_tick_for_a_robot_without_neighbours():
    world = _isolated_world()
    actor = _actor(seed=9).to(F64)
    h = torch.zeros(world.n, actor.hidden, dtype=F64)
    mu_b, _ = board_tick(actor, world, 0, h, dtype=F64)
    obs = observe(world, dtype=F64)
    with torch.no_grad():
        mu, _ = actor(obs.node, obs.edge, obs.mask, h[None])
    assert float((mu[0] - mu_b).abs().max()) <= TOL


# ---- (d) cost on a board ------------------------------------------------------------------------
def _hand_macs(h: int, fn: int, fe: int, k: int, aggregate: bool) -> int:
    enc = fn * h + h * h  # enc1 (fn -> h), enc2 (h -> h)
    per_layer = (h * h  # the sender's message W h
                 + h  # own score term a_dst . m_i
                 + fe * h  # U ebar, once: sum_j alpha_ji U e_ji = U sum_j alpha_ji e_ji
                 + k * h  # a_src . m_j
                 + k * fe)  # (U^T a_edge) . e_ji
    if aggregate:
        per_layer += k * (h + fe)  # sum_j alpha_ji m_j and sum_j alpha_ji e_ji
    gru = 3 * h * h + 3 * h * h  # three gates, input and hidden matrices
    head = 2 * h
    return enc + 2 * per_layer + gru + head


def test_macs_by_hand():
    actor = Actor()
    assert (actor.hidden, actor.node_dim, actor.edge_dim) == (32, NODE_DIM, EDGE_DIM) == (32, 16, 20)
    m8 = actor.macs(8)
    assert 10_000 <= m8 <= 100_000
    assert m8 == _hand_macs(32, 16, 20, 8, aggregate=True) == 12_800
    # linear in k; the per-neighbour cost is the two layers' edge work (folded: no H x E per edge)
    assert actor.macs(16) - actor.macs(8) == 8 * 2 * (2 * 32 + 2 * 20)
    # and the count follows the layer shapes: the encoder's and GRU's weights are all multiplied
    n_weights = sum(p.numel() for name, p in actor.named_parameters()
                    if name.startswith(("enc", "gru", "head")) and name.endswith(("weight", "weight_ih",
                                                                                    "weight_hh")))
    assert actor.macs(0) == n_weights + 2 * (32 * 32 + 32 + 32 * 20)


def test_message_sizes():
    # layer 0 also carries z (4), v_body (2) and the slot (1) on the wire; the model part is hidden
    assert Actor().message_sizes == (32, 32)
    assert Actor(hidden=16).message_sizes == (16, 16)
    actor = _actor()
    m0 = actor.stage_a(torch.zeros(NODE_DIM))
    assert m0.shape == (actor.message_sizes[0],)
    m1 = actor.stage_b(m0, torch.zeros(K_MAX, 32), torch.zeros(K_MAX, EDGE_DIM),
                       torch.zeros(K_MAX, dtype=torch.bool))
    assert m1.shape == (actor.message_sizes[1],)


# ---- (e) gradients ------------------------------------------------------------------------------
def test_batched_forward_is_differentiable():
    state = _sampled_state(8, 6)
    world = _world(*state[:4], builtin("rectangular", 8), vel=state[4], last=state[5])
    actor = Actor()
    obs = observe(world)
    h = torch.zeros(1, 8, actor.hidden)
    mu, h1 = actor(obs.node, obs.edge, obs.mask, h)
    mu, h2 = actor(obs.node, obs.edge, obs.mask, h1)  # through the recurrent state too
    target = torch.rand(1, 8, 2, generator=torch.Generator().manual_seed(0)) * 2 - 1
    x = torch.zeros(1, 8, 2)
    loss = ((torch.tanh(mu) - target) ** 2).mean() + h2.pow(2).mean() \
        - Normal(mu, actor.log_std.exp()).log_prob(x).mean()
    loss.backward()
    for name, p in actor.named_parameters():
        assert p.grad is not None, name
        assert bool(torch.isfinite(p.grad).all()), name
        assert float(p.grad.abs().max()) > 0, name

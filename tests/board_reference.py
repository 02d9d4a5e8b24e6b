"""One robot's tick, built only from what that robot has: the per-board form of the actor, a test
reference (the product runs the boards' C, firmware/core/board.c; only tests run this).

`BoardInputs` is what robot i holds at a tick (its own odometry and command, z_i, slot, the shape's
distance row, and per neighbour: sensed pose, received id, z_j, v_j, slot_j).  `board_tick` runs the
three stages with explicit message exchanges between robots; tests hold it to the batched form,
and the firmware's C step mirrors it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from swarmform.hil_sim.radio import Radio, RadioConfig
from swarmform.hil_sim.sensing import nearest_first
from swarmform.hil_sim.world import World
from swarmform.spec.features import A_MAX, K_MAX
from swarmform.spec.limits import LATENT_DIM
from swarmform.trainer.actor import Actor
from swarmform.trainer.contract import build_edges, build_node, with_age
from swarmform.trainer.observe import body_velocity
from swarmform.trainer.placement import targets as placement_targets


@dataclass
class BoardInputs:
    vel_body: torch.Tensor  # (2,)
    prev_action: torch.Tensor  # (2,)
    z: torch.Tensor  # (LATENT_DIM,)
    slot: int
    target: torch.Tensor  # (2,) own slot's point in the body frame (the board's placement, trainer.placement)
    d_row: torch.Tensor  # (N,) desired distance from own slot to every slot
    nbr: list[int]  # neighbour ids, at most K_MAX, nearest first
    rel_pos: torch.Tensor  # (K, 2) sensed, body frame
    rel_heading: torch.Tensor  # (K,)


def board_inputs(world: World, e: int, i: int, k_max: int = K_MAX) -> BoardInputs:
    """Robot i of episode e: its own state and its sensed neighbour list (nearest k_max kept)."""
    s = world.sense()
    order, valid = nearest_first(s.mask[e, i], s.range[e, i], k_max)
    ids = order[valid]
    target = placement_targets(world)[e, i]  # the placement first: it may trade this tick's slot
    slot = int(world.slot[e, i])
    return BoardInputs(body_velocity(world)[e, i], world.last_action[e, i], world.z[e, i], slot, target,
                       world.d_slot[e, slot], ids.tolist(), s.rel_pos[e, i, ids], s.rel_heading[e, i, ids])


def _pad(x: torch.Tensor, k: int) -> torch.Tensor:
    pad = torch.zeros((k - x.shape[0], *x.shape[1:]), dtype=x.dtype)
    return torch.cat([x, pad]) if x.shape[0] < k else x


def _stack_pad(rows: list[torch.Tensor], shape: tuple, k: int, dtype) -> torch.Tensor:
    return _pad(torch.stack(rows), k) if rows else torch.zeros((k, *shape), dtype=dtype)


@torch.no_grad()
def board_tick(actor: Actor, world: World, e: int, h: torch.Tensor, k_max: int = K_MAX,
               dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """Every robot of episode e computes its own tick; returns (mu (N, 2), h' (N, H)).

    Messages: layer 0 carries (m0, z, v_body, slot); layer 1 carries m1.  Neighbour inputs are
    padded to k_max with a mask, as on a board.
    """
    n = world.n
    inp = [board_inputs(world, e, i, k_max) for i in range(n)]
    mask = torch.zeros(n, k_max, dtype=torch.bool)
    edges, nodes = [], []
    for i, b in enumerate(inp):
        k = len(b.nbr)
        mask[i, :k] = True
        # what i received from each neighbour j in its layer-0 message, padded to k_max as on a board
        dt = b.rel_pos.dtype
        nbr_v = _stack_pad([inp[j].vel_body for j in b.nbr], (2,), k_max, dt)
        nbr_z = _stack_pad([inp[j].z for j in b.nbr], (LATENT_DIM,), k_max, dt)
        d_des = _stack_pad([b.d_row[inp[j].slot] for j in b.nbr], (), k_max, dt)
        rel_pos, rel_heading = _pad(b.rel_pos, k_max), _pad(b.rel_heading, k_max)
        edges.append(build_edges(mask[i], rel_pos, rel_heading, b.vel_body, nbr_v, nbr_z, d_des))
        dist = torch.sqrt((rel_pos**2).sum(-1))
        nodes.append(build_node(b.vel_body, b.prev_action, b.z, b.target, mask[i], dist, rel_pos))
    m0 = [actor.stage_a(nodes[i].to(dtype)) for i in range(n)]  # (a) each board alone
    m1 = []
    for i, b in enumerate(inp):  # (b) after the first exchange
        got = _pad(torch.stack([m0[j] for j in b.nbr]), k_max) if b.nbr else torch.zeros(k_max, actor.hidden)
        m1.append(actor.stage_b(m0[i], got, edges[i].to(dtype), mask[i]))
    mus, hs = [], []
    for i, b in enumerate(inp):  # (c) after the second exchange
        got = _pad(torch.stack([m1[j] for j in b.nbr]), k_max) if b.nbr else torch.zeros(k_max, actor.hidden)
        mu, hi = actor.stage_c(m1[i], got, edges[i].to(dtype), mask[i], h[i])
        mus.append(mu)
        hs.append(hi)
    return torch.stack(mus), torch.stack(hs)


class RadioTeam:
    """Every robot of episode `e` as its own board, with the message cache of firmware/core/board.c,
    over the runtime's one-broadcast-at-a-time radio (hil_sim.radio.Radio) of `episode` of `seed`.

    A board keeps, per sender and layer, the copy with the highest sender tick that has arrived; at
    its tick it uses a kept neighbour's copy when it is at most A_MAX ticks old, with that age as the
    msg_age feature.  Ticks run in lockstep (all stage a, then all stage b, then all stage c), and a
    message with delay 0 is in before the layer closes.  Tests hold this to the batched form
    (trainer.held_copies): the same radio, routed two ways."""

    def __init__(self, actor: Actor, world: World, e: int, cfg: RadioConfig, seed: int, episode: int,
                 k_max: int = K_MAX, dtype=torch.float32):
        self.actor, self.world, self.e, self.k_max, self.dtype = actor, world, e, k_max, dtype
        self.radio = Radio(cfg, world.n, seed, episode, world.cfg.r_comm)
        self.cache: list[dict[tuple[int, int], tuple[int, object]]] = [{} for _ in range(world.n)]
        self.pending: dict[int, list[tuple[int, int, int, int, object]]] = {}
        self.h = torch.zeros(world.n, actor.hidden)

    def _deliver(self, i: int, j: int, layer: int, tick: int, payload) -> None:
        old = self.cache[i].get((j, layer))
        if old is None or tick > old[0]:  # a copy older than the one held is out of order: dropped
            self.cache[i][(j, layer)] = (tick, payload)

    def _broadcast(self, j: int, layer: int, tick: int, payload) -> None:
        for i, delay in self.radio.route(j, layer):
            if delay == 0:
                self._deliver(i, j, layer, tick, payload)
            else:
                self.pending.setdefault(tick + delay, []).append((i, j, layer, tick, payload))

    def _copy(self, i: int, j: int, layer: int, tick: int):
        got = self.cache[i].get((j, layer))
        if got is None or tick - got[0] > A_MAX:
            return None, 0
        return got[1], tick - got[0]

    @torch.no_grad()
    def tick(self) -> torch.Tensor:
        """One tick of every board; returns mu (N, 2)."""
        world, n, k_max = self.world, self.world.n, self.k_max
        t = world.t
        self.radio.begin(t, world.positions()[self.e])
        for i, j, layer, sent, payload in self.pending.pop(t, []):
            self._deliver(i, j, layer, sent, payload)
        inp = [board_inputs(world, self.e, i, k_max) for i in range(n)]
        m0 = []
        for i, b in enumerate(inp):  # (a): every board alone, then its layer-0 broadcast
            mask = torch.zeros(k_max, dtype=torch.bool)
            mask[:len(b.nbr)] = True
            rel_pos = _pad(b.rel_pos, k_max)
            dist = torch.sqrt((rel_pos**2).sum(-1))
            node = build_node(b.vel_body, b.prev_action, b.z, b.target, mask, dist, rel_pos)
            m0.append(self.actor.stage_a(node.to(self.dtype)))
            self._broadcast(i, 0, t, (m0[i], b.z, b.vel_body, b.slot))
        edges, masks, m1 = [], [], []
        for i, b in enumerate(inp):  # (b): the layer-0 copies this board holds
            dt = b.rel_pos.dtype
            mask = torch.zeros(k_max, dtype=torch.bool)
            got = torch.zeros(k_max, self.actor.hidden)
            nbr_v, nbr_z = torch.zeros(k_max, 2, dtype=dt), torch.zeros(k_max, LATENT_DIM, dtype=dt)
            d_des, age = torch.zeros(k_max, dtype=dt), torch.zeros(k_max, dtype=dt)
            for r, j in enumerate(b.nbr):
                copy, a = self._copy(i, j, 0, t)
                if copy is None:
                    continue
                msg, z, v, slot = copy
                mask[r], got[r], nbr_v[r], nbr_z[r], d_des[r], age[r] = True, msg, v, z, b.d_row[slot], a
            edge = build_edges(mask, _pad(b.rel_pos, k_max), _pad(b.rel_heading, k_max), b.vel_body, nbr_v,
                               nbr_z, d_des, age).to(self.dtype)
            edges.append(edge)
            masks.append(mask)
            m1.append(self.actor.stage_b(m0[i], got, edge, mask))
            self._broadcast(i, 1, t, m1[i])
        mus = []
        for i, b in enumerate(inp):  # (c): the layer-1 copies, with their own ages
            mask1 = torch.zeros(k_max, dtype=torch.bool)
            got = torch.zeros(k_max, self.actor.hidden)
            age1 = torch.zeros(k_max)
            for r, j in enumerate(b.nbr):
                copy, a = self._copy(i, j, 1, t)
                if copy is not None and masks[i][r]:
                    mask1[r], got[r], age1[r] = True, copy, a
            edge1 = with_age(edges[i], age1, mask1)
            mu, self.h[i] = self.actor.stage_c(m1[i], got, edge1, mask1, self.h[i])
            mus.append(mu)
        return torch.stack(mus)

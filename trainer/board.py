"""One robot's tick, built only from what that robot has: the per-board form of the actor.

`BoardInputs` is what robot i holds at a tick (its own odometry and command, z_i, slot, the shape's
distance row, and per neighbour: sensed pose, received id, z_j, v_j, slot_j).  `board_tick` runs the
three stages with explicit message exchanges between robots; tests hold it to the batched form,
and the firmware's C step mirrors it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from swarmform.hil_sim.limits import LATENT_DIM
from swarmform.hil_sim.sensing import nearest_first
from swarmform.hil_sim.world import World

from .actor import Actor
from .contract import K_MAX, build_edges, build_node
from .observe import body_velocity


@dataclass
class BoardInputs:
    vel_body: torch.Tensor  # (2,)
    prev_action: torch.Tensor  # (2,)
    z: torch.Tensor  # (LATENT_DIM,)
    slot: int
    d_row: torch.Tensor  # (N,) desired distance from own slot to every slot
    nbr: list[int]  # neighbour ids, at most K_MAX, nearest first
    rel_pos: torch.Tensor  # (K, 2) sensed, body frame
    rel_heading: torch.Tensor  # (K,)


def board_inputs(world: World, e: int, i: int, k_max: int = K_MAX) -> BoardInputs:
    """Robot i of episode e: its own state and its sensed neighbour list (nearest k_max kept)."""
    s = world.sense()
    order, valid = nearest_first(s.mask[e, i], s.range[e, i], k_max)
    ids = order[valid]
    return BoardInputs(body_velocity(world)[e, i], world.last_action[e, i], world.z[e, i],
                       int(world.slot[e, i]), world.d_slot[e, int(world.slot[e, i])], ids.tolist(),
                       s.rel_pos[e, i, ids], s.rel_heading[e, i, ids])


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
        nodes.append(build_node(b.vel_body, b.prev_action, b.z, torch.tensor(b.slot), mask[i], dist, rel_pos))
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

"""Observations of the whole batched world at once, exactly as each robot would build its own.

The dense form keeps an (E, N, N) neighbour axis (j over all robots, masked to the K_MAX nearest
inside r_comm).  What j "sends" (z_j, its body-frame velocity, its slot through D) is read from
the world here; on boards it arrives in the layer-0 message.  Each robot's target comes from its
board's placement estimate (trainer.placement.targets, ticked once per world tick).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from swarmform.hil_sim import sensing
from swarmform.hil_sim.world import World
from swarmform.spec.features import A_MAX, K_MAX

from .contract import build_edges, build_node, keep_nearest
from .held_copies import HeldCopies, MessageHistory, route
from .placement import targets as placement_targets


@dataclass
class Obs:
    node: torch.Tensor  # (E, N, NODE_DIM)
    edge: torch.Tensor  # (E, N, N, EDGE_DIM), [e, i, j] = edge j -> i
    mask: torch.Tensor  # (E, N, N) bool, j is one of i's processed neighbours (with a layer-0 copy)
    copies: HeldCopies | None = None  # with a radio: which copies each robot holds (None: all fresh)


def body_velocity(world: World) -> torch.Tensor:
    return sensing.body_velocity(world.heading, world.vel)


def copy_distances(world: World, age0: torch.Tensor) -> torch.Tensor:
    """(E, N, N) desired distance from the point of i's slot now to the point j's copy carries (age0
    ticks old): a copy carries its sender's slot and point of that tick, slots are traded, and a
    copy sent before a formation switch carries the old shape's point."""
    placement = world.robot_state["placement"]
    sent = placement.sent_q  # (A_MAX + 2, E, N, 2): points 0.. ticks ago
    e, n = world.episodes, world.n
    q_j = sent[age0.clamp(max=sent.shape[0] - 1), torch.arange(e)[:, None, None],
               torch.arange(n)[None, None, :]]
    diff = q_j - placement.own_q()[:, :, None, :]
    return torch.sqrt((diff * diff).sum(-1))


def observe(world: World, k_max: int = K_MAX, dtype: torch.dtype = torch.float32,
            history: MessageHistory | None = None, max_age: int = A_MAX) -> Obs:
    """Every robot's observation.  With `history` (and a world with a radio), each robot uses the
    copy of each neighbour's messages its cache holds: v_j from the layer-0 copy, msg_age its age,
    and a neighbour without a usable copy drops out of the edges (still sensed: node features)."""
    sensed = world.sense()
    kept = keep_nearest(sensed.mask, sensed.range, k_max)
    vb = body_velocity(world)
    n = world.n
    nbr_z = world.z[:, None, :, :].expand(-1, n, -1, -1)
    copies, age0, mask = None, None, kept
    if history is None:
        nbr_v = vb[:, None, :, :].expand(-1, n, -1, -1)
    else:
        age0, age1, mask, mask1 = route(world.message_ages(), kept, max_age)
        copies = history.held(age0, age1, mask, mask1)
        vel = history.velocities(vb)  # (A_MAX + 1, E, N, 2)
        nbr_v = vel[age0, torch.arange(world.episodes)[:, None, None], torch.arange(n)[None, None, :]]
    m = kept.to(world.dtype)
    rel_pos = sensed.rel_pos * m.unsqueeze(-1)
    dist = sensed.range * m
    node = build_node(vb, world.last_action, world.z, placement_targets(world), kept, dist, rel_pos)
    d_des = world.d_pair if age0 is None else copy_distances(world, age0)
    edge = build_edges(mask, rel_pos, sensed.rel_heading * m, vb, nbr_v, nbr_z, d_des * m, age0)
    return Obs(node.to(dtype), edge.to(dtype), mask, copies)

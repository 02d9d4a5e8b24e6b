"""Observations of the whole batched world at once, exactly as each robot would build its own.

The dense form keeps an (E, N, N) neighbour axis (j over all robots, masked to the K_MAX nearest
inside r_comm).  What j "sends" (z_j, its body-frame velocity, its slot through D) is read from
the world here; on boards it arrives in the layer-0 message.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from swarmform.hil_sim import sensing
from swarmform.hil_sim.world import World

from .contract import K_MAX, build_edges, build_node, keep_nearest


@dataclass
class Obs:
    node: torch.Tensor  # (E, N, NODE_DIM)
    edge: torch.Tensor  # (E, N, N, EDGE_DIM), [e, i, j] = edge j -> i
    mask: torch.Tensor  # (E, N, N) bool, j is one of i's processed neighbours


def body_velocity(world: World) -> torch.Tensor:
    return sensing.body_velocity(world.heading, world.vel)


def observe(world: World, k_max: int = K_MAX, dtype: torch.dtype = torch.float32) -> Obs:
    sensed = world.sense()
    mask = keep_nearest(sensed.mask, sensed.range, k_max)
    vb = body_velocity(world)
    n = world.n
    nbr_v = vb[:, None, :, :].expand(-1, n, -1, -1)
    nbr_z = world.z[:, None, :, :].expand(-1, n, -1, -1)
    m = mask.to(world.dtype)
    rel_pos = sensed.rel_pos * m.unsqueeze(-1)
    dist = sensed.range * m
    node = build_node(vb, world.last_action, world.z, world.slot, mask, dist, rel_pos)
    edge = build_edges(mask, rel_pos, sensed.rel_heading * m, vb, nbr_v, nbr_z, world.d_pair * m)
    return Obs(node.to(dtype), edge.to(dtype), mask)

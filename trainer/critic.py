"""The centralized critic (training only): per-robot values from the whole team's state.

Each robot's own observation is joined with what no robot may use at run time: its position
relative to the team centroid, its heading, its current stress; a mean over the team gives the
critic the global picture (deep-sets pooling keeps it permutation-invariant, any N).
"""

from __future__ import annotations

import torch
from torch import nn

from swarmform.hil_sim.world import World
from swarmform.spec.features import NODE_DIM

from .reward import stress

GLOBAL_DIM = 5


def critic_inputs(world: World, node: torch.Tensor) -> torch.Tensor:
    rel = (world.pos - world.pos.mean(1, keepdim=True)) / world.cfg.r_comm
    g = torch.cat([rel, torch.sin(world.heading)[..., None], torch.cos(world.heading)[..., None],
                   stress(world)[..., None]], -1)
    return torch.cat([node, g.to(node.dtype)], -1)


class Critic(nn.Module):
    def __init__(self, hidden: int = 128):
        super().__init__()
        self.embed = nn.Sequential(nn.Linear(NODE_DIM + GLOBAL_DIM, hidden), nn.Tanh(),
                                   nn.Linear(hidden, hidden), nn.Tanh())
        self.value = nn.Sequential(nn.Linear(2 * hidden, hidden), nn.Tanh(), nn.Linear(hidden, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (..., N, NODE_DIM + GLOBAL_DIM) -> values (..., N)."""
        h = self.embed(x)
        pooled = h.mean(-2, keepdim=True).expand_as(h)
        return self.value(torch.cat([h, pooled], -1)).squeeze(-1)

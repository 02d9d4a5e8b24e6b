"""The actor as a policy of the benchmark protocol (deterministic: a = tanh(mu))."""

from __future__ import annotations

import torch

from .actor import Actor
from .observe import observe


class ActorPolicy:
    def __init__(self, actor: Actor, name: str = "model"):
        self.actor, self.name = actor, name
        self.h: torch.Tensor | None = None

    def reset(self, world) -> None:
        self.h = self.actor.initial_state(world.episodes, world.n)

    def act(self, world) -> torch.Tensor:
        obs = observe(world)
        mu, self.h = self.actor(obs.node, obs.edge, obs.mask, self.h)
        return torch.tanh(mu).to(world.dtype)

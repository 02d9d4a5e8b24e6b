"""The actor as a policy of the benchmark protocol (deterministic: a = tanh(mu))."""

from __future__ import annotations

import torch

from swarmform.spec.features import A_MAX

from .actor import Actor
from .held_copies import MessageHistory
from .observe import body_velocity, observe


class ActorPolicy:
    """In a world with a radio, every robot acts on the copies of its neighbours' messages that the
    radio delivered (trainer.held_copies), up to max_age ticks old (0: refuse late messages, the rule
    before contract v2); otherwise on fresh ones."""

    def __init__(self, actor: Actor, name: str = "model", max_age: int = A_MAX):
        self.actor, self.name, self.max_age = actor, name, max_age
        self.h: torch.Tensor | None = None
        self.history: MessageHistory | None = None

    def reset(self, world) -> None:
        self.h = self.actor.initial_state(world.episodes, world.n)
        radio = getattr(world, "radio", None)
        self.history = None if radio is None else MessageHistory(world.episodes, world.n, self.actor.hidden)

    def run_free(self, template, seed: int, proto, safety: bool = False):
        """A seed's episodes in free-running time (trainer/free_time.py): (finals, onsets per tick, the
        boards' handshake outcome)."""
        from .free_time import run_free

        final, onsets, stats = run_free(self.actor, template, seed, proto.episodes, proto.horizon,
                                    cfg=proto.cfg, radio=proto.radio, safety=safety, noise=proto.noise,
                                    max_age=self.max_age)
        return final, onsets, stats.get("handshake")

    def act(self, world) -> torch.Tensor:
        obs = observe(world, history=self.history, max_age=self.max_age)
        mu, self.h = self.actor(obs.node, obs.edge, obs.mask, self.h, obs.copies)
        if self.history is not None:
            self.history.push(obs.copies, body_velocity(world))
        return torch.tanh(mu).to(world.dtype)

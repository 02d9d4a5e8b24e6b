"""Neighbour messages over the radio, in the batched form: which copy of j's messages robot i holds.

The world's radio (hil_sim.radio) says how old the newest copy is that receiver i holds of sender
j's layer-0 and layer-1 messages; `MessageHistory` keeps what every robot sent in the last A_MAX
ticks, so the batched actor can hand each receiver exactly the copy a board's cache would hold
(firmware/core/board.c).  A copy older than A_MAX, or none, masks the neighbour out of that layer.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from swarmform.spec.features import A_MAX


@dataclass
class HeldCopies:
    """One tick's routing: per receiver i and sender j, the age of the copy used at each layer.

    age0, age1 (E, N, N) long, clipped to 0..A_MAX; mask0 = kept & a layer-0 copy <= A_MAX old;
    mask1 = mask0 & a layer-1 copy <= A_MAX old.  past0/past1 (A_MAX, E, N, H): what each robot sent
    1..A_MAX ticks ago.  `received` records this tick's own messages in `sent` for the history."""

    age0: torch.Tensor
    age1: torch.Tensor
    mask0: torch.Tensor
    mask1: torch.Tensor
    past0: torch.Tensor | None = None
    past1: torch.Tensor | None = None
    sent: dict[int, torch.Tensor] = field(default_factory=dict)

    def received(self, layer: int, m_now: torch.Tensor) -> torch.Tensor:
        """(E, N, H) messages sent now -> (E, N, N, H): [e, i, j] the copy of j's message i holds
        (zeros where j has no history yet; masked entries are never read)."""
        self.sent[layer] = m_now
        past = self.past0 if layer == 0 else self.past1
        if past is None:
            past = m_now.new_zeros((A_MAX, *m_now.shape))
        hist = torch.cat([m_now.unsqueeze(0), past.to(m_now.dtype)], 0)  # (A_MAX + 1, E, N, H)
        age = self.age0 if layer == 0 else self.age1
        e, n = m_now.shape[0], m_now.shape[1]
        ei = torch.arange(e)[:, None, None]
        ji = torch.arange(n)[None, None, :]
        return hist[age, ei, ji]


def route(ages: tuple[torch.Tensor, torch.Tensor], kept: torch.Tensor,
          max_age: int = A_MAX) -> tuple[torch.Tensor, ...]:
    """The world's raw ages (huge where no copy) and the kept-neighbour mask -> (age0, age1, mask0,
    mask1), ages clipped to 0..A_MAX.  max_age=0 is the rule of firmware before contract v2: a
    message not in by its own tick's deadline is refused (the robustness table's baseline)."""
    a0, a1 = ages
    mask0 = kept & (a0 <= max_age)
    mask1 = mask0 & (a1 <= max_age)
    return a0.clamp(0, A_MAX), a1.clamp(0, A_MAX), mask0, mask1


class MessageHistory:
    """What every robot sent in the last A_MAX ticks: m0, m1 (E, N, H) and body velocity (E, N, 2).
    Index 0 of each stack is one tick ago."""

    def __init__(self, e: int, n: int, hidden: int, dtype=torch.float32, vel_dtype=torch.float64):
        self.m0 = torch.zeros(A_MAX, e, n, hidden, dtype=dtype)
        self.m1 = torch.zeros(A_MAX, e, n, hidden, dtype=dtype)
        self.vel = torch.zeros(A_MAX, e, n, 2, dtype=vel_dtype)

    def velocities(self, vel_now: torch.Tensor) -> torch.Tensor:
        """(A_MAX + 1, E, N, 2): body velocities now and 1..A_MAX ticks ago."""
        return torch.cat([vel_now.unsqueeze(0), self.vel.to(vel_now.dtype)], 0)

    def select(self, episodes: torch.Tensor) -> MessageHistory:
        """A copy holding only `episodes` (trainer/free_time.py's trial rounds)."""
        out = MessageHistory.__new__(MessageHistory)
        out.m0, out.m1, out.vel = (x.index_select(1, episodes) for x in (self.m0, self.m1, self.vel))
        return out

    def held(self, age0, age1, mask0, mask1) -> HeldCopies:
        return HeldCopies(age0, age1, mask0, mask1, self.m0, self.m1)

    def push(self, copies: HeldCopies, vel_now: torch.Tensor, detach: bool = True) -> None:
        """After the tick: the messages `copies` saw sent, and the velocity they carried (training
        keeps the graph, detach=False, so a stale message's gradient reaches the tick that sent it)."""
        m0, m1 = copies.sent[0], copies.sent[1]
        if detach:
            m0, m1 = m0.detach(), m1.detach()
        self.m0 = torch.cat([m0.unsqueeze(0), self.m0[:-1]], 0)
        self.m1 = torch.cat([m1.unsqueeze(0), self.m1[:-1]], 0)
        self.vel = torch.cat([vel_now.unsqueeze(0).to(self.vel.dtype), self.vel[:-1]], 0)

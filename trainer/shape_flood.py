"""The SHAPE flood of firmware/core/shape.c, batched: E episodes x N boards, a tick at a time.

A formation switch is a command that enters one board (the entry robot, as from a serial console)
with the new shape's points and the tick label `at` it holds from (World.command_shape).  Every
board that holds chunks of a shape newer than its own relays one of them a tick (round robin over
the chunks it holds), alongside its layer-0 message, until SHAPE_RELAY_TICKS after it switched; it
switches at `at` once it holds every chunk, or at once when it completes later.  A chunk of an
older epoch than the newest heard is ignored, and a newer epoch replaces an incomplete one, so what
a board ends up holding does not depend on the order in which a tick's chunks come in.

The relays go through the world's radio as the runtime's do (runtime/radio_relay.py): receivers
within r_comm of the sender's true position at that tick, minus that tick's layer-2 losses
(hil_sim.radio.draws), each delayed by its layer-2 delay.  A chunk relayed during tick t arrives
after the receivers' own SENSE of t, so it counts from tick t + max(1, delay).

trainer/placement.py holds a ShapeFlood and reads each board's epoch from it: a board that has not
switched still drives to the old shape's point.  tests/test_shape.py holds it equal to a team of C
boards switched by the flood on the same radio draws (runtime/local.py).
"""

from __future__ import annotations

import copy
from collections import defaultdict
from dataclasses import dataclass

import numpy as np
import torch

from swarmform.hil_sim.radio import in_range
from swarmform.spec import protocol as P

SHAPE_RELAY_TICKS = 30  # firmware/core/shape.h: a board relays a shape this long after it switched


@dataclass(frozen=True)
class ShapeCommand:
    """A switch as the world hands it to the entry board (every episode at once)."""

    tick: int  # the tick the entry board gets the command's chunks, before its SENSE
    epoch: int  # 1 for the first switch of the episode, then 2, ...
    points: torch.Tensor  # (E, N, 2) the new shape's points by slot, metres
    at: int  # the tick label every board holds it from
    entry: int = 0  # the robot it enters at


class ShapeFlood:
    """Every board's shape_t (shape.h), as (E, N) tensors; epochs as plain integers (a team sees far
    fewer than 256 switches an episode, so the C's mod-256 comparison never wraps here)."""

    def __init__(self, episodes: int, n: int):
        self.e, self.n = episodes, n
        self.chunks = -(-n // P.SHAPE_CHUNK)
        z = lambda dtype: torch.zeros(episodes, n, dtype=dtype)  # noqa: E731
        self.epoch = z(torch.long)  # the shape in use
        self.incoming = z(torch.long)  # the newest epoch heard (== epoch: none incoming)
        self.have = torch.zeros(episodes, n, self.chunks, dtype=torch.bool)  # chunks held of `incoming`
        self.at = z(torch.long)
        self.next = z(torch.long)  # the chunk relayed next
        self.relaying = z(torch.bool)
        self.relay_until = z(torch.long)
        self.switched_at = torch.full((episodes, n), -1, dtype=torch.long)  # tick of the last switch
        self._at = torch.zeros(1, dtype=torch.long)  # [epoch]: the command's `at` (every chunk carries it)
        self._due: dict[int, list[tuple]] = defaultdict(list)  # tick -> chunks arriving then
        self.relays = 0  # chunks sent (one per board and tick it relays)
        self.lost = 0  # (chunk, receiver in range) pairs the radio dropped

    # ---- one tick, in a board's order: what came in, the switch, (the placement), the relay ------
    def begin(self, t: int, commands=()) -> torch.Tensor:
        """Tick t's start: the chunks due now and any command handed in now are taken, then every
        board that can switches.  Returns (E, N) bool: the boards that switched at t."""
        for c in commands:
            if c.tick == t:
                if c.epoch >= len(self._at):
                    grow = torch.zeros(c.epoch + 1 - len(self._at), dtype=torch.long)
                    self._at = torch.cat([self._at, grow])
                self._at[c.epoch] = c.at
                every = self.e * self.chunks  # every chunk, at the entry board of every episode
                self._take(torch.arange(self.e).repeat_interleave(self.chunks), torch.full((every,), c.entry),
                           torch.full((every,), c.epoch), torch.arange(self.chunks).repeat(self.e))
        arriving = self._due.pop(t, [])
        if arriving:
            self._take(*(torch.cat(parts) for parts in zip(*arriving, strict=True)))
        due = (self.incoming != self.epoch) & self.have.all(-1) & (t >= self.at)
        self.epoch = torch.where(due, self.incoming, self.epoch)
        self.relay_until = torch.where(due, t + SHAPE_RELAY_TICKS, self.relay_until)
        self.switched_at = torch.where(due, t, self.switched_at)
        return due

    def relay(self, t: int, world) -> None:
        """Tick t's relays (beside the layer-0 messages), heard by the robots within r_comm of the
        sender at the world's true positions, minus tick t's layer-2 draws (BatchedRadio.layer2[k] =
        (lost, delay), (N, N) [sender, receiver]; a world without a radio delivers every one)."""
        done = (self.incoming == self.epoch) & (t >= self.relay_until)
        self.relaying &= ~done
        send = self.relaying & self.have.any(-1)
        if not bool(send.any()):
            return
        order = (self.next[..., None] + torch.arange(self.chunks)) % self.chunks  # round robin from next
        first = torch.gather(self.have, 2, order).to(torch.int8).argmax(-1)
        chunk = torch.gather(order, 2, first[..., None]).squeeze(-1)
        self.next = torch.where(send, (chunk + 1) % self.chunks, self.next)
        self.relays += int(send.sum())
        hear = in_range(np.asarray(world.pos), world.cfg.r_comm)
        layer2 = getattr(world.radio, "layer2", None)
        for k in torch.nonzero(send.any(-1)).flatten().tolist():
            senders = torch.nonzero(send[k]).flatten().numpy()
            got = hear[k][senders]  # (S, N) [sender, receiver]
            delay = np.zeros(got.shape, dtype=np.int64)
            if layer2 is not None and layer2[k] is not None:
                lost, d = layer2[k]
                self.lost += int((got & lost[senders]).sum())
                got, delay = got & ~lost[senders], d[senders]
            s_idx, r_idx = np.nonzero(got)
            if not len(s_idx):
                continue
            when = t + np.maximum(1, delay[s_idx, r_idx])
            src = torch.as_tensor(senders[s_idx])
            for tick in np.unique(when).tolist():
                m = torch.as_tensor(when == tick)
                s, r = src[m], torch.as_tensor(r_idx)[m]
                self._due[tick].append((torch.full((len(s),), k), r, self.incoming[k, s], chunk[k, s]))

    def select(self, episodes: torch.Tensor) -> ShapeFlood:
        """A copy holding only `episodes` (SwarmPlacement.select, a free-running trial round)."""
        out = copy.copy(self)
        out.e = len(episodes)
        for k, v in vars(self).items():
            if torch.is_tensor(v) and k != "_at":
                setattr(out, k, v.index_select(0, episodes))
        where = torch.full((self.e,), -1, dtype=torch.long)
        where[episodes] = torch.arange(len(episodes))
        out._due = defaultdict(list)
        for tick, parts in self._due.items():
            for e, r, epoch, chunk in parts:
                m = where[e] >= 0
                out._due[tick].append((where[e][m], r[m], epoch[m], chunk[m]))
        return out

    # ---- shape_take, for many chunks at once ------------------------------------------------------
    def _take(self, e: torch.Tensor, r: torch.Tensor, epoch: torch.Tensor, chunk: torch.Tensor) -> None:
        """Chunks (epoch, chunk) arriving at boards (e, r), in any order: the newest epoch among a
        board's arrivals replaces an older incoming one; its chunks are held unless the board
        already switched to it."""
        top = torch.full_like(self.incoming, -1)
        top.view(-1).scatter_reduce_(0, e * self.n + r, epoch, "amax")
        newer = top > self.incoming
        if bool(newer.any()):
            self.incoming = torch.where(newer, top, self.incoming)
            self.at = torch.where(newer, self._at[top.clamp(min=0)], self.at)
            self.have &= ~newer[..., None]
            self.next = torch.where(newer, 0, self.next)
            self.relaying |= newer
        keep = (epoch == self.incoming[e, r]) & (self.incoming[e, r] != self.epoch[e, r])
        self.have[e[keep], r[keep], chunk[keep]] = True

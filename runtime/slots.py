"""Slots without an oracle: the boards rank their latent codes by flooding them over the radio.

BENCHMARK.md gives robot i the slot rho_i = rank of z_i[0] among the team.  No board knows the
others' codes, so at episode start each runs this flood over neighbour broadcasts only:

  round r: broadcast (r, own index, done?, every (index, z0) known so far); merge what arrives;
           wait until every start neighbour not yet done has sent its round-r (or later) message,
           or the round's timeout, then go to round r + 1.
  done:    at the start of a round a board that knows all N codes broadcasts its table marked done
           and stops; its slot is the rank of its own z0 among them.

Information travels one hop a round, so on a connected start graph (BENCHMARK redraws starts
until it is) a board of eccentricity e knows everything after round e - 1 and is done at round e:
the flood ends within the graph's diameter + 1 rounds, and without loss no round waits for its
timeout.  A done board answers every later message from a board that is not done with its table
again, so a lost final broadcast is repaired rather than waited on forever.  The world records
the claimed slots against the rank it computes itself (hil_sim.server.EpisodeServer.slots) and
corrects nothing: a robot is named by its claim from then on.  A board that reaches max_rounds
without every code claims its rank among those it knows, which can be wrong (`run_lossy` and
`bench/slots.py` measure how often).

Payload (little-endian): round u16, sender u16, done u8, count u16, then count x (index u16,
z0 f64).  z0 travels as float64 so every board ranks exactly the same numbers as the world.
"""

from __future__ import annotations

import struct

_HEAD = struct.Struct("<HHBH")
_REC = struct.Struct("<Hd")


class SlotError(ValueError):
    """A handshake payload that does not parse."""


def encode(round_: int, sender: int, done: bool, known: dict[int, float]) -> bytes:
    out = bytearray(_HEAD.pack(round_, sender, int(done), len(known)))
    for idx in sorted(known):
        out += _REC.pack(idx, known[idx])
    return bytes(out)


def decode(payload: bytes) -> tuple[int, int, bool, dict[int, float]]:
    if len(payload) < _HEAD.size:
        raise SlotError(f"slot message of {len(payload)} bytes is shorter than its {_HEAD.size}-byte header")
    round_, sender, done, count = _HEAD.unpack_from(payload)
    if len(payload) != _HEAD.size + count * _REC.size:
        raise SlotError(f"slot message from {sender}: {len(payload)} bytes for {count} records")
    known = dict(_REC.unpack_from(payload, _HEAD.size + k * _REC.size) for k in range(count))
    return round_, sender, bool(done), known


class SlotFlood:
    """One board's side of the flood.  Drive it with `outgoing()` / `receive()` / `advance()`."""

    def __init__(self, index: int, z0: float, n: int, neighbours: list[int], max_rounds: int | None = None):
        self.index, self.n = index, n
        self.neighbours = set(neighbours) - {index}
        self.known: dict[int, float] = {index: float(z0)}
        self.round = 0
        self.finished = False
        self.max_rounds = max_rounds if max_rounds is not None else 2 * n + 2
        self._done_nbrs: set[int] = set()
        self._heard: dict[int, int] = {}  # neighbour -> latest round heard from it
        self._reply_to: set[int] = set()  # not-done boards a finished board answers

    def outgoing(self) -> bytes:
        """This round's broadcast; after it, a board that knew everything is finished."""
        done = len(self.known) == self.n or self.round >= self.max_rounds
        msg = encode(self.round, self.index, done, self.known)
        if done:
            self.finished = True
        return msg

    def receive(self, payload: bytes) -> bytes | None:
        """Merge a neighbour's broadcast; returns a repeat of the own table when a finished board
        hears from one that is not done (else None)."""
        round_, sender, done, known = decode(payload)
        if sender == self.index:
            return None
        self.known.update(known)
        if done:
            self._done_nbrs.add(sender)
        self._heard[sender] = max(round_, self._heard.get(sender, -1))
        if self.finished and not done:
            return encode(self.round, self.index, True, self.known)
        return None

    def round_complete(self) -> bool:
        return all(j in self._done_nbrs or self._heard.get(j, -1) >= self.round for j in self.neighbours)

    def advance(self) -> None:
        """Go to the next round (its messages were all in, or its timeout passed)."""
        self.round += 1

    @property
    def slot(self) -> int:
        """Rank of own z0 among the codes known (ties by index, as hil_sim.start.slots_from_latents)."""
        me = (self.known[self.index], self.index)
        return sum(1 for i, z in self.known.items() if (z, i) < me)


def run_lossy(z0: list[float], neighbours: list[list[int]], hears, max_rounds: int | None = None
              ) -> tuple[list[int], int]:
    """The flood with a lossy radio, every board's round ending together (as if each round waited for
    its timeout): `hears(sender, k)` gives the robots that receive sender's k-th transmission, a
    finished board's answers included (each transmission draws its own losses, as on the air).
    Returns (slots, rounds until every board finished)."""
    n = len(z0)
    boards = [SlotFlood(i, z0[i], n, neighbours[i], max_rounds) for i in range(n)]
    sent = [0] * n
    rounds = 0
    while not all(b.finished for b in boards):
        air = [(i, b.outgoing()) for i, b in enumerate(boards) if not b.finished]
        while air:
            i, msg = air.pop(0)
            k, sent[i] = sent[i], sent[i] + 1
            for j in hears(i, k):
                reply = boards[j].receive(msg)
                if reply is not None:
                    air.append((j, reply))
        for b in boards:
            if not b.finished:
                b.advance()
        rounds += 1
    return [b.slot for b in boards], rounds


def run_in_process(z0: list[float], neighbours: list[list[int]]) -> tuple[list[int], int]:
    """The flood on a fixed graph with no loss, every board in lockstep: (slots, rounds).  For
    tests and for the world's report of how many rounds the radio needed."""
    return run_lossy(z0, neighbours, lambda i, k: neighbours[i])

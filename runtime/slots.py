"""Slots without an oracle: the boards rank their latent codes by flooding them over the radio.

BENCHMARK.md gives robot i the slot rho_i = rank of z_i[0] among the team.  No board knows the
others' codes, so at episode start each runs this flood over neighbour broadcasts only:

  round r: broadcast (r, own index, done?, own claim, every (index, z0) known so far); merge what
           arrives; wait until every start neighbour not yet done has sent its round-r (or later)
           message, or the round's timeout, then go to round r + 1.
  done:    at the start of a round a board that knows all N codes broadcasts its table marked done
           and stops; its slot is the rank of its own z0 among them, and it is final.

Information travels one hop a round, so on a connected start graph (BENCHMARK redraws starts
until it is) a board of eccentricity e knows everything after round e - 1 and is done at round e:
the flood ends within the graph's diameter + 1 rounds, and without loss no round waits for its
timeout.  A done board answers every later message from a board that is not done with its table
again, so a lost final broadcast is repaired rather than waited on forever.

Loss heavy enough that a board still lacks codes after `max_rounds` (2N + 2): the board claims
its rank among the codes it knows, marked provisional (the team may be short of a robot, and a
robot that never claims never moves), and goes on flooding, one round per timeout.  Its claim
travels in every message it sends, so a board that hears its own claim from another robot has
detected a conflict (`conflicts`); every code that arrives is merged and the claim re-ranked
(`revisions`), so the conflict is repaired by the codes the two exchange, and the claim becomes
final once the table is complete.  Two complete tables never give one slot twice: (z0, index) are
distinct.  If the team really is short of a robot, tables stop growing at the robots present and
every board ranks the same set, so the claims are still distinct (ranks 0..m-1 of the m present).

The world records the claims against the rank it computes itself (hil_sim.server.EpisodeServer
.slots) and corrects nothing: a robot is named by its last claim before the first tick.

Payload (little-endian): round u16, sender u16, done u8, claim u16 (NO_CLAIM: none yet), count
u16, then count x (index u16, z0 f64).  z0 travels as float64 so every board ranks exactly the
same numbers as the world.
"""

from __future__ import annotations

import struct

_HEAD = struct.Struct("<HHBHH")
_REC = struct.Struct("<Hd")
NO_CLAIM = 0xFFFF


class SlotError(ValueError):
    """A handshake payload that does not parse."""


def encode(round_: int, sender: int, done: bool, known: dict[int, float], claim: int | None = None) -> bytes:
    out = bytearray(_HEAD.pack(round_, sender, int(done), NO_CLAIM if claim is None else claim, len(known)))
    for idx in sorted(known):
        out += _REC.pack(idx, known[idx])
    return bytes(out)


def decode(payload: bytes) -> tuple[int, int, bool, int | None, dict[int, float]]:
    """(round, sender, done, claim or None, known)."""
    if len(payload) < _HEAD.size:
        raise SlotError(f"slot message of {len(payload)} bytes is shorter than its {_HEAD.size}-byte header")
    round_, sender, done, claim, count = _HEAD.unpack_from(payload)
    if len(payload) != _HEAD.size + count * _REC.size:
        raise SlotError(f"slot message from {sender}: {len(payload)} bytes for {count} records")
    known = dict(_REC.unpack_from(payload, _HEAD.size + k * _REC.size) for k in range(count))
    return round_, sender, bool(done), None if claim == NO_CLAIM else claim, known


class SlotFlood:
    """One board's side of the flood.  Drive it with `outgoing()` / `receive()` / `advance()`;
    `claimed` says a slot is claimed (final once `finished`); `slot` is the claim."""

    def __init__(self, index: int, z0: float, n: int, neighbours: list[int], max_rounds: int | None = None):
        self.index, self.n = index, n
        self.neighbours = set(neighbours) - {index}
        self.known: dict[int, float] = {index: float(z0)}
        self.round = 0
        self.finished = False
        self.claimed = False  # a slot claimed: provisional until finished
        self.max_rounds = max_rounds if max_rounds is not None else 2 * n + 2
        self.conflicts = 0  # messages that carried this board's own claim from another robot
        self.revisions = 0  # times the claim changed after it was first made
        self._claim: int | None = None
        self._done_nbrs: set[int] = set()
        self._heard: dict[int, int] = {}  # neighbour -> latest round heard from it
        self._reply_to: set[int] = set()  # neighbours heard not done, and not done since
        self._repeats = 0

    @property
    def complete(self) -> bool:
        return len(self.known) == self.n

    @property
    def provisional(self) -> bool:
        """Claimed on a table still short of codes: the board floods on, one round per timeout."""
        return self.claimed and not self.finished

    def outgoing(self) -> bytes:
        """This round's broadcast; after it, a board that knew everything is finished, and one past
        max_rounds without that has a provisional claim."""
        done = self.complete
        if done or self.round >= self.max_rounds:
            self._set_claim()
        msg = encode(self.round, self.index, done, self.known, self._claim)
        if done:
            self.finished = True
        return msg

    def receive(self, payload: bytes) -> bytes | None:
        """Merge a neighbour's broadcast; returns a repeat of the own table when a finished board
        hears from one that is not done (else None)."""
        round_, sender, done, claim, known = decode(payload)
        if sender == self.index:
            return None
        if self.claimed and claim is not None and claim == self._claim:
            self.conflicts += 1
        self.known.update(known)
        if done:
            self._done_nbrs.add(sender)
            self._reply_to.discard(sender)
        elif self.finished:
            self._reply_to.add(sender)
        self._heard[sender] = max(round_, self._heard.get(sender, -1))
        if self.provisional:
            self._set_claim()
        if self.finished and not done:
            return encode(self.round, self.index, True, self.known, self._claim)
        return None

    def repeat(self) -> bytes | None:
        """A finished board's table again, while a neighbour it heard not done has not been heard
        done since (once a round: the answer to one message is as lossy as the message), at most
        max_rounds times: a neighbour's own done broadcast may have been the one lost."""
        if not self.finished or not self._reply_to or self._repeats >= self.max_rounds:
            return None
        self._repeats += 1
        return encode(self.round, self.index, True, self.known, self._claim)

    def round_complete(self) -> bool:
        return all(j in self._done_nbrs or self._heard.get(j, -1) >= self.round for j in self.neighbours)

    def advance(self) -> None:
        """Go to the next round (its messages were all in, or its timeout passed)."""
        self.round += 1

    def _set_claim(self) -> None:
        s = self.slot
        if self.claimed and s != self._claim:
            self.revisions += 1
        self._claim, self.claimed = s, True

    @property
    def slot(self) -> int:
        """Rank of own z0 among the codes known (ties by index, as hil_sim.start.slots_from_latents)."""
        me = (self.known[self.index], self.index)
        return sum(1 for i, z in self.known.items() if (z, i) < me)


def run_lossy(z0: list[float], neighbours: list[list[int]], hears, max_rounds: int | None = None,
              give_up: int | None = None) -> tuple[list[int], int, dict]:
    """The flood with a lossy radio, every board's round ending together (as if each round waited for
    its timeout): `hears(sender, k)` gives the robots that receive sender's k-th transmission, a
    finished board's answers included (each transmission draws its own losses, as on the air).
    Stops when every board is finished or after `give_up` rounds (default 50 N: the world's flood
    timeout), the claims then as they stand.  Returns (slots, rounds, counts) with counts the
    boards' conflicts detected, revisions and provisional claims made."""
    n = len(z0)
    boards = [SlotFlood(i, z0[i], n, neighbours[i], max_rounds) for i in range(n)]
    give_up = 50 * n if give_up is None else give_up
    sent = [0] * n
    rounds = 0
    provisional: set[int] = set()
    while not all(b.finished for b in boards) and rounds < give_up:
        air = [(i, b.outgoing() if not b.finished else b.repeat()) for i, b in enumerate(boards)]
        air = [(i, m) for i, m in air if m is not None]
        provisional |= {i for i, b in enumerate(boards) if b.provisional}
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
    counts = {"conflicts": sum(b.conflicts for b in boards), "revisions": sum(b.revisions for b in boards),
              "provisional": len(provisional), "unfinished": sum(not b.finished for b in boards)}
    return [b.slot for b in boards], rounds, counts


def run_in_process(z0: list[float], neighbours: list[list[int]]) -> tuple[list[int], int]:
    """The flood on a fixed graph with no loss, every board in lockstep: (slots, rounds).  For
    tests and for the world's report of how many rounds the radio needed."""
    slots, rounds, _ = run_lossy(z0, neighbours, lambda i, k: neighbours[i])
    return slots, rounds

"""The slot handshake of firmware/core/handshake.c, batched: E episodes of N boards at once, in numpy.

Each board floods the (id, z0) codes it knows in HANDSHAKE chunks until it knows all N, then claims
the rank of its own code (firmware/core/handshake.h tells the whole algorithm).  The boards run on a
synchronous step driver (`run_handshake`); tests/test_handshake.py drives the C boards the same way
on the same radio draws (hil_sim.radio.handshake_lost) and holds them equal to this file.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from swarmform.hil_sim.radio import handshake_lost, in_range
from swarmform.spec.link_timing import HANDSHAKE_STEP_MS
from swarmform.spec.protocol import HANDSHAKE_CHUNK, HANDSHAKE_ROUND_MS, NO_CLAIM

#: lost(e, k) -> (N, N) bool [sender, receiver]: every board's k-th chunk transmission of episode e
LostFn = Callable[[int, int], np.ndarray]


@dataclass
class HandshakeOutcome:
    slot: np.ndarray  # (E, N) int: the slot each board starts with at the go
    final: np.ndarray  # (E, N) bool: table complete and claim final by the end
    rounds: np.ndarray  # (E, N) int: each board's round at the end (a finished board's: when it finished)
    steps: np.ndarray  # (E,) int: steps run until every board had finished (max_steps if not all did)
    conflicts: np.ndarray  # (E,) int: chunks that carried a board's own claim from another, all boards
    revisions: np.ndarray  # (E,) int: claim changes, all boards
    provisional: np.ndarray  # (E,) int: boards that claimed before their table was complete
    frames: np.ndarray  # (E,) int: chunk transmissions, all boards

    def right(self, truth: np.ndarray) -> np.ndarray:
        """(E,) bool: every board's slot is its slot in `truth` (E, N)."""
        return (self.slot == truth).all(-1)

    def duplicates(self) -> np.ndarray:
        """(E,) bool: some slot is taken by two boards."""
        ordered = np.sort(self.slot, axis=-1)
        return (ordered[:, 1:] == ordered[:, :-1]).any(-1)


class _LostTables:
    """lost(e, k), drawn once per (episode, transmission index): every board's k-th transmission of
    episode e reads the same table, so one draw serves them all."""

    def __init__(self, lost: LostFn, episodes: int, n: int):
        self.lost = lost
        self.table = np.zeros((episodes, 0, n, n), dtype=bool)  # [e, k, sender, receiver]
        self.drawn = np.zeros((episodes, 0), dtype=bool)

    def rows(self, e: np.ndarray, k: np.ndarray, sender: np.ndarray) -> np.ndarray:
        """(M, N) bool: lost to each receiver, of sender[m]'s k[m]-th transmission in episode e[m]."""
        self._grow(int(k.max(initial=-1)) + 1)
        todo = ~self.drawn[e, k]
        for ee, kk in set(zip(e[todo].tolist(), k[todo].tolist(), strict=True)):
            self.table[ee, kk] = self.lost(ee, kk)
            self.drawn[ee, kk] = True
        return self.table[e, k, sender]

    def _grow(self, need: int) -> None:
        have = self.drawn.shape[1]
        if need <= have:
            return
        more = max(need, 2 * have) - have  # doubling: a long run regrows only log(K) times
        e, _, n, _ = self.table.shape
        self.table = np.concatenate([self.table, np.zeros((e, more, n, n), dtype=bool)], 1)
        self.drawn = np.concatenate([self.drawn, np.zeros((e, more), dtype=bool)], 1)


@dataclass
class _Boards:
    """Every board's handshake_t, as arrays: (E, N) per board, (E, N, N) [e, board, other robot]."""

    less: np.ndarray  # (z0, id) of the other below the board's own: the other ranks before it
    known: np.ndarray
    nbr: np.ndarray
    fresh: np.ndarray
    done: np.ndarray
    owed: np.ndarray
    round_of: np.ndarray
    round: np.ndarray
    deadline: np.ndarray
    answers: np.ndarray
    conflicts: np.ndarray
    revisions: np.ndarray
    sent: np.ndarray  # chunk transmissions so far: the index the next one takes
    claim: np.ndarray
    started: np.ndarray
    finished: np.ndarray
    owe: np.ndarray
    provisional: np.ndarray

    @classmethod
    def start(cls, z0: np.ndarray) -> _Boards:
        e, n = z0.shape
        ids = np.arange(n)
        mine, other = z0[:, :, None], z0[:, None, :]
        less = (other < mine) | ((other == mine) & (ids[None, :] < ids[:, None]))
        known = np.broadcast_to(np.eye(n, dtype=bool), (e, n, n)).copy()  # its own code alone
        pairs = {f: np.zeros((e, n, n), dtype=bool) for f in ("nbr", "fresh", "done", "owed")}
        counts = {f: np.zeros((e, n), dtype=np.int64)
                  for f in ("round", "deadline", "answers", "conflicts", "revisions", "sent")}
        flags = {f: np.zeros((e, n), dtype=bool) for f in ("started", "finished", "owe", "provisional")}
        return cls(less=less, known=known, round_of=np.zeros((e, n, n), dtype=np.int64),
                   claim=np.full((e, n), NO_CLAIM, dtype=np.int64), **pairs, **counts, **flags)

    def rank(self) -> np.ndarray:
        """(E, N): each board's rank of its own code among the codes it knows."""
        return (self.known & self.less).sum(-1)


def _chunks(n: int) -> list[slice]:
    return [slice(lo, min(lo + HANDSHAKE_CHUNK, n)) for lo in range(0, n, HANDSHAKE_CHUNK)]


def _deliver(b: _Boards, chunks: np.ndarray, index: np.ndarray, hear: np.ndarray,
             lost: _LostTables | None) -> None:
    """Every chunk sent in the step before: `chunks` (E, N, C) the chunks each board sent, `index`
    (E, N, C) their transmission indices.  Each is taken whole by every receiver in range that
    does not lose it; the senders' round, claim and done flag are those of their send (they change
    only in polls)."""
    n = b.known.shape[1]
    sent_known = b.known.astype(np.float32)  # the tables as sent, before this step merges into them
    got_chunks = np.zeros(hear.shape, dtype=np.int64)  # [e, sender, receiver]
    for c, ids in enumerate(_chunks(n)):
        got = chunks[..., c, None] & hear
        if lost is not None:
            e, i = np.nonzero(chunks[..., c])
            got[e, i] &= ~lost.rows(e, index[e, i, c], i)
        got_chunks += got
        # receiver r learns id x when some sender it got this chunk from knew x
        learnt = np.matmul(got.transpose(0, 2, 1).astype(np.float32), sent_known[:, :, ids]) > 0
        b.known[:, :, ids] |= learnt
    got_from = got_chunks.transpose(0, 2, 1)  # [e, receiver, sender]
    heard = got_from > 0

    own_claim = (b.claim[:, :, None] == b.claim[:, None, :]) & (b.claim[:, :, None] != NO_CLAIM)
    b.conflicts += (got_from * own_claim).sum(-1)  # counted per chunk, as each is taken
    b.nbr |= heard
    b.fresh |= heard
    b.round_of = np.where(heard, np.maximum(b.round_of, b.round[:, None, :]), b.round_of)
    heard_done = heard & b.finished[:, None, :]
    b.done |= heard_done
    b.owed &= ~heard_done
    # a finished board owes its table to a neighbour heard not done
    heard_short = heard & ~b.finished[:, None, :] & b.finished[:, :, None]
    b.owed |= heard_short
    b.owe |= heard_short.any(-1)


def _poll(b: _Boards, now: int, round_steps: int, polled: np.ndarray) -> np.ndarray:
    """One poll of every board of the `polled` (E,) episodes at `now`; (E, N) bool: the boards that
    begin a send (at most one each)."""
    n = b.known.shape[1]
    most = 2 * n + 2  # rounds before a provisional claim, and timed answers of a finished board
    complete = b.known.sum(-1) == n
    heard_all = ((b.fresh & (b.done | (b.round_of >= b.round[:, :, None]))) | ~b.nbr).all(-1)
    round_complete = b.nbr.any(-1) & heard_all
    timed_out = now - b.deadline >= 0
    was_finished = b.finished.copy()

    due = polled[:, None] & ~was_finished & (~b.started | timed_out | round_complete | complete)
    b.round += due & b.started
    b.started |= due
    claims = due & (complete | (b.round >= most))
    rank = b.rank()
    b.revisions += claims & (b.claim != NO_CLAIM) & (rank != b.claim)
    b.claim = np.where(claims, rank, b.claim)
    b.provisional |= claims & ~complete
    b.finished |= due & complete

    answer_now = polled[:, None] & was_finished & b.owe
    answer_timed = (polled[:, None] & was_finished & ~b.owe & b.owed.any(-1) & timed_out
                    & (b.answers < most))
    b.owe &= ~answer_now
    b.answers += answer_timed

    sends = due | answer_now | answer_timed
    b.deadline = np.where(sends, now + round_steps, b.deadline)
    b.fresh &= ~sends[:, :, None]
    return sends


def _send(b: _Boards, sends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The chunks of the `sends` (E, N): (chunks (E, N, C), transmission index (E, N, C)).  A send
    is every chunk of the table that holds a known id, in ascending order, each the board's next
    transmission."""
    n = b.known.shape[1]
    holds = np.stack([b.known[:, :, ids].any(-1) for ids in _chunks(n)], -1)
    chunks = sends[:, :, None] & holds
    index = b.sent[:, :, None] + np.cumsum(chunks, -1) - chunks
    b.sent += chunks.sum(-1)
    return chunks, index


def run_handshake(z0: np.ndarray, hear: np.ndarray, lost: LostFn | None, round_steps: int,
                  max_steps: int) -> HandshakeOutcome:
    """The handshake of E episodes of N boards, stepped until each episode's boards have all finished
    or `max_steps` steps have run.

    z0 (E, N): each robot's code (compared as float32, ties by robot id).  hear (E, N, N) bool
    [sender, receiver]: in radio range.  lost(e, k): the losses of every board's k-th chunk
    transmission of episode e (hil_sim.radio.handshake_lost), None for a lossless radio.
    round_steps: HANDSHAKE_ROUND_MS in steps.

    Step s (now = s) first delivers every chunk sent in step s - 1, all of them before any poll, then
    polls every board once: it begins a send (all its chunks) or sends nothing.  An episode stops
    after the step in which its last board finished: steps = that step's index + 1 (at no stop,
    max_steps).
    """
    z0 = np.asarray(z0, dtype=np.float32)
    hear = np.asarray(hear, dtype=bool)
    episodes, n = z0.shape
    b = _Boards.start(z0)
    tables = None if lost is None else _LostTables(lost, episodes, n)
    running = np.ones(episodes, dtype=bool)
    steps = np.full(episodes, max_steps, dtype=np.int64)
    chunks = np.zeros((episodes, n, len(_chunks(n))), dtype=bool)
    index = np.zeros(chunks.shape, dtype=np.int64)
    for s in range(max_steps):
        if not running.any():
            break
        _deliver(b, chunks, index, hear, tables)
        chunks, index = _send(b, _poll(b, s, round_steps, running))
        stopped = running & b.finished.all(-1)
        steps[stopped] = s + 1
        running &= ~stopped
        chunks &= running[:, None, None]  # a stopped episode's last chunks are never taken

    return HandshakeOutcome(
        slot=np.where(b.claim != NO_CLAIM, b.claim, b.rank()), final=b.finished.copy(), rounds=b.round.copy(),
        steps=steps, conflicts=b.conflicts.sum(-1), revisions=b.revisions.sum(-1),
        provisional=b.provisional.sum(-1), frames=b.sent.sum(-1))


#: a round's timeout in steps of the relay (HANDSHAKE_ROUND_MS over HANDSHAKE_STEP_MS, rounded up as
#: the board's `now - deadline >= 0` rounds it)
ROUND_STEPS = -(-HANDSHAKE_ROUND_MS // HANDSHAKE_STEP_MS)
#: the Zenoh world's flood timeout (runtime/run.py RunSpec.flood_timeout_s, 30 s) in steps: after it
#: the go comes whatever the claims
MAX_STEPS = 30_000 // HANDSHAKE_STEP_MS


def world_handshake(world, radio=None, seed: int = 0, first_episode: int = 0) -> HandshakeOutcome:
    """The handshake of a batched world's boards at its episodes' start (hil_sim.world.World after
    reset or load): their codes, who hears whom at the start positions, and the world's radio (a
    lossy one's draws as the runtime's, hil_sim.radio.handshake_lost), or `radio` (a RadioConfig)
    for episodes first_episode.. of `seed` when the world carries none of its own (trainer/free_time.py)."""
    z0 = world.z[..., 0].detach().cpu().numpy().astype(np.float32)
    hear = in_range(world.start_pos, world.cfg.r_comm)
    if radio is not None:
        cfgs, episode0 = [radio] * world.episodes, first_episode
    elif world.radio is not None:
        cfgs, seed, episode0 = world.radio.cfgs, world.radio.seed, world.radio.episode0
    else:
        cfgs, episode0 = [], 0
    lost = None
    if any(c.loss > 0 for c in cfgs):
        def lost(e: int, k: int) -> np.ndarray:
            return handshake_lost(cfgs[e], world.n, seed, episode0 + e, k)
    return run_handshake(z0, hear, lost, ROUND_STEPS, MAX_STEPS)

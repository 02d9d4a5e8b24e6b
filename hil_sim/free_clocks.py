"""Board crystals, one model for both forms: the drift and phase each free-running board draws, and
the phase lock that pulls a team's ticks together.

Board i's crystal runs off nominal by a drift uniform in [-max_drift, +max_drift] (+-2 %), drawn
from (clock seed, board index), and its first tick comes a phase uniform in [0, 1) of a period
after the start, drawn per episode.  Its tick k is due at (phase + k) x period / (1 + drift) +
shift, where `shift` is the phase lock's: a board notes when each neighbour's layer-0 message came
in, relative to its own last tick and wrapped into half a period either way, and at its next tick
moves its schedule by `sync` times their mean; before its first tick it takes the first such
message as its first tick, so a team comes up in phase.

`crystal` is the draw, and the per-board clock (runtime/board_clock.py, the Zenoh board's and the
emulated-time team's) and the batched clocks here (trainer/free_time.py, the batched world in
free-running time) both take theirs from it, so the same (seed, board, episode) is the same
crystal everywhere.
"""

from __future__ import annotations

import heapq

import numpy as np

DRIFT = 0.02  # a board crystal's largest rate error in a free-running run: +-2 %
_CLOCK_KEY = 0xC10C  # SeedSequence key of the boards' crystals


def crystal(seed: int, index: int, episode: int, max_drift: float = DRIFT) -> tuple[float, float]:
    """(drift, phase) of board `index`'s crystal in `episode` of clock seed `seed`."""
    drift = float(np.random.default_rng([seed, index, _CLOCK_KEY]).uniform(-max_drift, max_drift))
    phase = float(np.random.default_rng([seed, index, episode, _CLOCK_KEY]).random())
    return drift, phase


def wrap_offset(dt: np.ndarray, period: np.ndarray) -> np.ndarray:
    """An arrival `dt` after the receiver's last tick, wrapped into half a period either way (the
    phase lock's reading: a message a whole period late reads as on time)."""
    e = np.mod(dt, period)
    return np.where(e > period / 2, e - period, e)


class BatchedClocks:
    """E x N crystals (episode k is `episode0 + k`), times in ms from the episode's start.

    `due(k)` is every board's tick k; `heard(arrival, got)` feeds the phase lock with layer-0
    arrivals, and `ticked(at)` applies it at the boards' tick, as BoardClock.take does."""

    def __init__(self, e: int, n: int, seed: int, episode0: int, rate: float = 10.0,
                 max_drift: float = DRIFT, sync: float = 0.0,
                 clocks: list[tuple[float, float]] | None = None):
        if not 0.0 <= sync <= 1.0:
            raise ValueError(f"clock sync gain {sync}: must be in [0, 1]")
        if clocks is not None:  # one (drift, phase) per board, every episode alike (a test's)
            draws = np.asarray([clocks] * e, dtype=np.float64)
        else:
            draws = np.asarray([[crystal(seed, i, episode0 + k, max_drift) for i in range(n)]
                                for k in range(e)], dtype=np.float64)
        self.drift, self.phase = draws[..., 0], draws[..., 1]
        self.sync = sync
        self.period = 1.0 / ((rate / 1000.0) * (1.0 + self.drift))  # (E, N) ms, as BoardClock.begin
        self.shift = np.zeros((e, n))
        self.first: np.ndarray | None = None
        self.last = np.full((e, n), np.nan)  # each board's last tick (ms); none yet
        self._sum = np.zeros((e, n))  # offsets heard since the last tick
        self._count = np.zeros((e, n))

    def due(self, k: int) -> np.ndarray:
        if k == 0 and self.first is not None:  # first ticks taken from a neighbour's (start_in_phase)
            return self.first
        return (self.phase + k) * self.period + self.shift

    def start_in_phase(self, hears: np.ndarray) -> np.ndarray:
        """Before its first tick a board with the lock takes the first layer-0 message it hears as
        its own first tick (BoardClock.heard): `hears` (E, N, N) [receiver, sender], who hears whose
        first message.  Messages go out at the sender's tick and arrive at once, so each board's
        first tick is the earliest first tick it is reached from, its own included.  Returns the
        order the first ticks run in (E, N), as the emulated-time team's event queue runs them."""
        own = self.due(0)
        first = own.copy()
        if self.sync:
            for _ in range(first.shape[1]):
                new = np.minimum(first, np.where(hears, first[:, None, :], np.inf).min(-1))
                if np.array_equal(new, first):
                    break
                first = new
            self.shift += first - own
            self.first = first  # exactly the tick heard (shift alone would round)
        return np.stack([_first_order(first[k], own[k], hears[k], bool(self.sync)) for k in range(len(own))])

    def heard(self, arrival: np.ndarray, got: np.ndarray, order: np.ndarray | None = None) -> None:
        """Layer-0 messages arriving at `arrival` (E, N, N) [receiver, sender] where `got`, since each
        receiver's last tick (BoardClock.heard; none count before a board's first tick).  They are
        summed one by one in the order they arrive (at one instant, by `order` (E, N), the senders'
        rank; default their index), as a board sums them, so the lock moves by the same float."""
        if not self.sync:
            return
        take = got & ~np.isnan(self.last)[..., None]
        off = wrap_offset(arrival - np.nan_to_num(self.last)[..., None], self.period[..., None])
        off = np.where(take, off, 0.0)
        rank = np.broadcast_to(np.arange(take.shape[-1]) if order is None else order[:, None, :], take.shape)
        by = np.lexsort((rank, np.where(take, arrival, np.inf)), axis=-1)
        off, take_s = np.take_along_axis(off, by, -1), np.take_along_axis(take, by, -1)
        for k in range(take.shape[-1]):
            self._sum = np.where(take_s[..., k], self._sum + off[..., k], self._sum)
        self._count += take.sum(-1)

    def ticked(self, at: np.ndarray) -> None:
        """Every board ran a tick at `at` (E, N): the phase lock moves its later ticks."""
        if self.sync:
            has = self._count > 0
            self.shift += np.where(has, self.sync * self._sum / np.maximum(self._count, 1), 0.0)
            self._sum[:] = 0.0
            self._count[:] = 0.0
        self.last = np.asarray(at, dtype=np.float64).copy()


def _first_order(first: np.ndarray, own: np.ndarray, hears: np.ndarray, sync: bool) -> np.ndarray:
    """One episode's first ticks in the order they run: by time, and at one instant the
    lowest-indexed board due, a board reached by a message due once the message is in (the order a
    phase lock's board hears its neighbours in, relative to its own tick, moves its second one)."""
    n = len(first)
    due = [(float(own[i]), i) for i in range(n) if not sync or own[i] == first[i]]
    heapq.heapify(due)
    queued = {i for _, i in due}
    order = np.zeros(n, dtype=np.int64)
    for rank in range(n):
        t, i = heapq.heappop(due)
        order[i] = rank
        for r in np.flatnonzero(hears[:, i]).tolist() if sync else ():
            if r not in queued and first[r] == t:
                heapq.heappush(due, (t, r))
                queued.add(r)
    return order

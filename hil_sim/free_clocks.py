"""Board crystals, one model for both forms: the drift and phase each free-running board draws, and
the phase lock that pulls a team's ticks together.

Board i's crystal runs off nominal by a drift uniform in [-max_drift, +max_drift] (+-2 %), drawn
from (clock seed, board index), and its first tick comes a phase uniform in [0, 1) of a period
after the start, drawn per episode.  Its tick k is due at (phase + k) x period / (1 + drift) +
shift, where `shift` is the phase lock's: a board notes when each neighbour's layer-0 message came
in, relative to its own last tick and wrapped into half a period either way, and at its next tick
moves its schedule by `sync` times their mean.

`crystal` is the draw, and the per-board clock (runtime/board_clock.py, the Zenoh board's and the
emulated-time team's) and the batched clocks here (trainer/free_time.py, the batched world in
free-running time) both take theirs from it, so the same (seed, board, episode) is the same
crystal everywhere.
"""

from __future__ import annotations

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
        self.last = np.full((e, n), np.nan)  # each board's last tick (ms); none yet
        self._sum = np.zeros((e, n))  # offsets heard since the last tick
        self._count = np.zeros((e, n))

    def due(self, k: int) -> np.ndarray:
        return (self.phase + k) * self.period + self.shift

    def heard(self, arrival: np.ndarray, got: np.ndarray) -> None:
        """Layer-0 messages arriving at `arrival` (E, N, N) [receiver, sender] where `got`, since each
        receiver's last tick (BoardClock.heard; none count before a board's first tick)."""
        if not self.sync:
            return
        take = got & ~np.isnan(self.last)[..., None]
        off = wrap_offset(arrival - np.nan_to_num(self.last)[..., None], self.period[..., None])
        self._sum += np.where(take, off, 0.0).sum(-1)
        self._count += take.sum(-1)

    def ticked(self, at: np.ndarray) -> None:
        """Every board ran a tick at `at` (E, N): the phase lock moves its later ticks."""
        if self.sync:
            has = self._count > 0
            self.shift += np.where(has, self.sync * self._sum / np.maximum(self._count, 1), 0.0)
            self._sum[:] = 0.0
            self._count[:] = 0.0
        self.last = np.asarray(at, dtype=np.float64).copy()

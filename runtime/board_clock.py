"""A board's crystal: the tick clock a free-running board runs on, drawn board-side.

A rate off nominal by a drift uniform in [-max_drift, +max_drift] (+-2 %), drawn from (clock seed,
board index), and a phase uniform in [0, 1) of a period, drawn per episode (hil_sim/free_clocks.py:
the draw and the lock's reading, shared with the batched world's clocks).  The Zenoh board
(runtime/board.py) reads it against the wall clock; the virtual-time team (runtime/free_local.py)
against emulated time, so both runs draw the same crystals from the same seed.
"""

from __future__ import annotations

from swarmform.hil_sim.free_clocks import DRIFT, crystal, wrap_offset


class BoardClock:
    """A free-running board's tick clock: nominal `rate` Hz off by `drift`, first tick `phase` of a
    period after `start`; tick k is due at start + (phase + k) / (rate (1 + drift)) + shift.

    The phase lock (`sync` > 0) is the board's own: it hears its neighbours' layer-0 messages, which
    each board sends when its tick senses, and notes when each came relative to its own last tick
    (`heard`), wrapped into half a period either way; at its next tick it moves its schedule
    (`shift`) by `sync` times their mean.  Every board doing so pulls the team's ticks together, so
    they sense the world at nearly the same instant, whatever their phases and crystals (a board
    off by drift_i is pulled back each tick; the team keeps a common rate).  It reads only its own
    clock and its own radio: arrival times, never a neighbour's clock.  sync 0: the free crystal."""

    def __init__(self, seed: int, index: int, episode: int, max_drift: float = DRIFT, sync: float = 0.0):
        if not 0.0 <= sync <= 1.0:
            raise ValueError(f"clock sync gain {sync}: must be in [0, 1]")
        self.drift, self.phase = crystal(seed, index, episode, max_drift)
        self.sync = sync
        self.start: float | None = None
        self.period = 0.1
        self.shift = 0.0  # the phase lock's moves of the schedule, in the clock's units
        self.next = 0  # the crystal's next tick number
        self.run = 0  # ticks the engine ran
        self.skipped = 0  # ticks a late wake-up missed (their numbers are not reused)
        self.unsensed = 0  # ticks before the world's first sensing came: nothing to sense yet
        self.last: float | None = None  # when the last tick ran
        self.first_at: float | None = None  # the first tick, when a neighbour's message set it
        self._offsets: list[float] = []

    def begin(self, now: float, rate: float) -> None:
        self.start, self.period = now, 1.0 / (rate * (1.0 + self.drift))

    def due_at(self, k: int) -> float:
        if k == 0 and self.first_at is not None:  # the first tick, taken from a neighbour's
            return self.first_at
        return self.start + (self.phase + k) * self.period + self.shift

    def heard(self, now: float) -> None:
        """A neighbour's layer-0 message came in at `now` (the phase lock's input).  Before its first
        tick, a board with the lock starts in phase with it: its first tick is then (hil_sim/
        free_clocks.py), so a team comes up in phase from the first board to tick outwards."""
        if not self.sync:
            return
        if self.last is None:
            if self.start is not None and self.next == 0 and now < self.due_at(0):
                self.shift += now - self.due_at(0)
                self.first_at = now
            return
        self._offsets.append(float(wrap_offset(now - self.last, self.period)))

    def take(self, now: float) -> int | None:
        """The tick to run now, if one is due: the latest due one (earlier ones missed by a late
        wake-up are skipped and counted); None before it.  The phase lock moves the next one."""
        if self.start is None or now < self.due_at(self.next):
            return None
        k = max(self.next, int((now - self.start - self.shift) / self.period - self.phase))
        while self.due_at(k) > now:  # float rounding at a boundary
            k -= 1
        self.skipped += k - self.next
        self.next = k + 1
        self.last = now
        if self._offsets:
            self.shift += self.sync * sum(self._offsets) / len(self._offsets)
            self._offsets.clear()
        return k

    def summary(self) -> dict:
        return {"drift": self.drift, "phase": self.phase, "rate_hz": 1.0 / self.period,
                "ticks_counted": self.next, "ticks_run": self.run, "skipped": self.skipped,
                "unsensed": self.unsensed, "sync": self.sync, "shift_periods": self.shift / self.period}

"""The radio's relay of the boards' broadcasts, no Zenoh: who hears a wire frame, when, and when a
layer is complete.  Shared by the Zenoh world (runtime/world.py) and the in-process lockstep
reference (runtime/local.py), which is why it is apart from both.

`TickRouter` serves the world's clock (lockstep and realtime): one tick's bookkeeping, the radio's
whole (layer, sender, receiver) table of the tick read once.  `FreeRouter` serves free-running boards
(runtime/free_clock.py): every broadcast routed whatever its tick, delays turned into wall time.
Both go through hil_sim's Radio at the robots' current positions (range, loss, latency, jitter).

Late messages.  A broadcast the radio's latency or jitter puts off by d ticks reaches its receivers
at the start of tick t + d, before that tick's SENSE (counted `late`).  The board keeps it: board.c
caches each neighbour's newest layer-0 and layer-1 message with the sender's tick and uses it while
it is at most A_MAX ticks old (trainer/contract.py), its age an input of the policy; a late, early,
repeated or out-of-order message is never an ORDER error.  `delivered` counts deliveries in the tick
they were sent, `lost` receivers in range the loss draw dropped.  Only a broadcast of an earlier
tick than the world's (a realtime board past its tick) is not relayed (`stale`).

Lockstep's close.  When every live board has broadcast its layer-L message of the tick, no further
one can come (`TickRouter.newly_complete`): the world then sends each board a CLOSE for (tick, L),
after the deliveries, so a board still waiting for a lost message goes on without it at once.
"""

from __future__ import annotations

import heapq
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from swarmform.hil_sim.server import EpisodeServer
from swarmform.spec import protocol as P

from .wire_packing import message_head


def hear(radio, sender: int, layer: int, tick: int, alive: np.ndarray):
    """One broadcast through the radio: (receivers now, (receivers, delays in ticks) later, receivers
    in range the loss draw dropped), live receivers (`alive`, a bool per robot) only, receivers
    ascending; the draws are those of `tick`."""
    js, delays = radio.route_arrays(sender, layer, tick=tick)
    lost = int(np.count_nonzero(radio.in_range[sender])) - len(js)
    live = alive[js]
    js, delays = js[live], delays[live]
    now = delays == 0
    return js[now], (js[~now], delays[~now]), lost


def _mask(n: int, members: set[int]) -> np.ndarray:
    m = np.zeros(n, dtype=bool)
    m[list(members)] = True
    return m


@dataclass
class TickRouter:
    """One tick's radio bookkeeping, shared by the Zenoh world and LocalTeam: who hears a broadcast,
    what waits for a later tick, and when a layer is complete (every live board has sent it).

    The radio's draws cover the whole (layer, sender, receiver) table of a tick, so the router reads
    the table once per tick (`_table`) and a broadcast only looks up its row: `receivers`, or with
    `groups` (a group index per robot: the Zenoh world's gateways) `by_group`, the row split by group
    as ready-packed receiver lists.  Deliveries put off by latency or jitter are (receivers, wire)."""

    server: EpisodeServer
    alive: set[int]
    groups: np.ndarray | None = None  # (N,) group of each robot, -1 for none; with n_groups
    n_groups: int = 0
    tick: int = 0
    sent: dict[int, set[int]] = field(default_factory=lambda: {0: set(), 1: set()})
    closed: set[int] = field(default_factory=set)
    pending: dict[int, list[tuple[np.ndarray, bytes]]] = field(default_factory=lambda: defaultdict(list))
    stale: int = 0  # broadcasts of an earlier tick (a late board): not relayed
    delivered: int = 0  # (receiver, message) deliveries in the tick they were sent
    late: int = 0  # deliveries the radio's latency or jitter put off to a later tick (then used)
    lost: int = 0  # receivers in range that the radio's loss draw dropped

    def __post_init__(self):
        self.alive = set(self.alive)
        self.live = _mask(self.server.n, self.alive)
        self._tab: dict | None = None
        self._shape_now: dict[int, np.ndarray] = {}

    def drop(self, i: int) -> None:
        """Board i is gone: no delivery to it, no layer waits for it."""
        self.alive.discard(i)
        self.live[i] = False
        self._tab = None

    def counts(self) -> dict[str, int]:
        """The radio's message counts of the episode so far (a run's summary reports them), and the
        shared channel's (hil_sim/radio.shared_channel) when there is one."""
        channel = dict(self.server.radio.channel)
        return {"delivered": self.delivered, "late": self.late, "lost": self.lost, "stale": self.stale,
                **({"channel": channel} if channel else {})}

    def begin(self, tick: int) -> list[tuple[np.ndarray, bytes]]:
        """Start a tick; returns the delayed deliveries now due."""
        self.tick, self.sent, self.closed, self._tab = tick, {0: set(), 1: set()}, set(), None
        self._shape_now: dict[int, np.ndarray] = {}
        due = [(js[self.live[js]], w) for js, w in self.pending.pop(tick, [])]
        return [(js, w) for js, w in due if js.size]

    def _table(self) -> dict:
        """This tick's routing, every (layer, sender) at once: live receivers now, later, lost."""
        if self._tab is None:
            radio = self.server.radio
            heard, delay = radio.tick_table(self.tick)
            n_lost = radio.in_range.sum(1)[None] - heard.sum(2)  # in range, dropped by the loss draw
            heard = heard & self.live[None, None, :]
            now = heard & (delay == 0)
            t = {"now": now, "delay": delay, "late": heard & (delay > 0), "n_now": now.sum(2),
                 "n_lost": n_lost}
            t["any_late"] = bool(t["late"].any())
            self._tab = t
        return self._tab

    def broadcast(self, sender: int, wire: bytes) -> int:
        """A board's NEIGHBOUR_MSG: its layer (look its receivers up with `receivers` or `by_group`),
        or -1 for a stale one (not relayed)."""
        tick, layer, _ = message_head(wire)
        if tick != self.tick:
            self.stale += 1
            return -1
        if layer == P.SHAPE_LAYER:
            return self._shape(sender, wire)
        self.sent[layer].add(sender)
        t = self._table()
        self.lost += int(t["n_lost"][layer, sender])
        self.delivered += int(t["n_now"][layer, sender])
        if t["any_late"] and t["late"][layer, sender].any():
            later = np.flatnonzero(t["late"][layer, sender])
            self._later(later, t["delay"][layer, sender, later], wire)
        return layer

    def _later(self, later: np.ndarray, delays: np.ndarray, wire: bytes) -> None:
        """Receivers the radio delays: each due at the start of tick + delay (used while <= A_MAX old)."""
        for d in np.unique(delays).tolist():
            self.pending[self.tick + d].append((later[delays == d], wire))
        self.late += len(later)

    def _shape(self, sender: int, wire: bytes) -> int:
        """A SHAPE relay (a few per tick, around a switch only): routed on its own from the radio's
        layer-2 draws of this tick, outside the per-tick table of the policy's two layers."""
        if sender not in self._shape_now:
            now, (later, delays), lost = hear(self.server.radio, sender, P.SHAPE_LAYER, self.tick, self.live)
            self._shape_now[sender] = now
            self.lost += lost
            self.delivered += len(now)
            self._later(later, delays, wire)
        return P.SHAPE_LAYER

    def receivers(self, layer: int, sender: int) -> np.ndarray:
        """The live robots that get `sender`'s broadcast of `layer` now (ascending)."""
        if layer == P.SHAPE_LAYER:
            return self._shape_now.get(sender, np.zeros(0, dtype=np.int64))
        return np.flatnonzero(self._table()["now"][layer, sender])

    def by_group(self, layer: int, sender: int) -> list[tuple[int, int, bytes]]:
        """`receivers` of layer 0 or 1 split by group: (group, count, receivers as u16 little-endian),
        groups ascending."""
        t = self._table()
        if "starts" not in t:
            order = np.argsort(self.groups, kind="stable")  # receivers of a row come out by group
            l_, s_, c_ = np.nonzero(t["now"][:, :, order])
            r = order[c_]
            key = (l_ * self.server.n + s_) * self.n_groups + self.groups[r]
            t["starts"] = np.concatenate([[0], np.cumsum(np.bincount(key, minlength=2 * self.server.n
                                                                     * self.n_groups))]).tolist()
            t["buf"] = r.astype("<u2").tobytes()
        base = (layer * self.server.n + sender) * self.n_groups
        st, buf = t["starts"], t["buf"]
        return [(g, st[base + g + 1] - st[base + g], buf[2 * st[base + g]:2 * st[base + g + 1]])
                for g in range(self.n_groups) if st[base + g + 1] > st[base + g]]

    def newly_complete(self) -> list[int]:
        """Layers every live board has now sent and that were not closed yet."""
        out = [layer for layer in (0, 1) if layer not in self.closed and self.alive <= self.sent[layer]]
        self.closed.update(out)
        return out


@dataclass
class FreeRouter:
    """The radio of a free-running episode (mode "free"): every broadcast is routed whatever its
    tick (boards on their own clocks label their messages with their own ticks; nothing is stale),
    through hil_sim's Radio at the robots' current positions: loss drawn per message (the draws of
    the sender's tick label), latency and jitter in ticks turned into wall time at the nominal
    period.  Delayed deliveries wait in a heap until they are due."""

    server: EpisodeServer
    alive: set[int]
    period_s: float
    delivered: int = 0  # (receiver, message) deliveries at once
    late: int = 0  # deliveries the radio's latency or jitter put off (by delay x period_s)
    lost: int = 0  # receivers in range that the radio's loss draw dropped
    due_heap: list = field(default_factory=list)  # (due time, sequence, receivers, wire)
    _seq: int = 0

    def __post_init__(self):
        self.alive = set(self.alive)
        self.live = _mask(self.server.n, self.alive)

    def drop(self, i: int) -> None:
        self.alive.discard(i)
        self.live[i] = False

    def counts(self) -> dict[str, int]:
        return {"delivered": self.delivered, "late": self.late, "lost": self.lost, "stale": 0}

    def broadcast(self, sender: int, wire: bytes, now: float) -> np.ndarray:
        """A board's NEIGHBOUR_MSG at wall time `now`: the receivers that get it now."""
        tick, layer, _ = message_head(wire)
        at_once, (later, delays), lost = hear(self.server.radio, sender, layer, tick, self.live)
        self.lost += lost
        for d in np.unique(delays).tolist():
            self._seq += 1
            heapq.heappush(self.due_heap, (now + d * self.period_s, self._seq, later[delays == d], wire))
        self.late += len(later)
        self.delivered += len(at_once)
        return at_once

    def next_due(self) -> float | None:
        return self.due_heap[0][0] if self.due_heap else None

    def due(self, now: float) -> list[tuple[np.ndarray, bytes]]:
        """Delayed deliveries whose time has come (to receivers still alive)."""
        out = []
        while self.due_heap and self.due_heap[0][0] <= now:
            _, _, js, w = heapq.heappop(self.due_heap)
            js = js[self.live[js]]
            if js.size:
                out.append((js, w))
        return out


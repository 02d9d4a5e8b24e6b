"""The world server on Zenoh: one hil_sim episode at a time, served to boards, with the radio.

Per episode (hil_sim.server.EpisodeServer holds the world, the radio model and the score):
  1. `ctl` start to every live board: team size, own latent z_i, the shape's distance matrix, the
     robots it senses at its start position, the mode, and (only with slots="world") its slot.
  2. The slot handshake (runtime/slots.py): boards flood their codes over `flood_tx`; the radio
     delivers each transmission to the boards inside r_comm, losses drawn per transmission.  Every
     board claims a slot on `status` (provisional when it passed the flood's last round short of
     codes, and claimed again each time the codes that come revise it); the world waits for every
     claim to be final or its flood timeout, records the claims against the rank of the latents
     and corrects none: a robot is named by its last claim in every SENSE.
  3. Each tick: a SENSE frame to every live board (neighbours named by slot), then every
     NEIGHBOUR_MSG a board broadcasts goes, through the radio (range, loss, latency, jitter), to the
     boards that can hear it; ACTION frames come back and the world steps.

Late messages.  A broadcast the radio's latency or jitter puts off by d ticks reaches its receivers
at the start of tick t + d, before that tick's SENSE (counted `late`).  The board keeps it: board.c
caches each neighbour's newest layer-0 and layer-1 message with the sender's tick and uses it while
it is at most A_MAX ticks old (trainer/contract.py), its age an input of the policy; a late, early,
repeated or out-of-order message is never an ORDER error.  `delivered` counts deliveries in the tick
they were sent, `lost` receivers in range the loss draw dropped.  Only a broadcast of an earlier
tick than the world's (a realtime board past its tick) is not relayed (`stale`).

Timing.  lockstep: the world waits for every live board (or `deadline_s`); when every live board
has broadcast its layer-L message of the tick, no further one can come, so the radio sends each
board a CLOSE for (tick, L), after the deliveries: a board still waiting for a lost message goes on
without it at once instead of at its own deadline.  With no loss a lockstep
episode is deterministic: it equals LocalTeam's in-process run (runtime/local.py) exactly.
realtime: ticks on the wall clock at `rate` Hz; no close, boards use their own layer deadlines; an
ACTION not in by the end of the tick is a miss and the robot keeps its last action.
free (`swarmform run --clock free`): no world tick reaches a board.  Every board runs its own clock
(runtime/board.py: a crystal off by up to +-2 % and a random phase, drawn board-side; the world never
sees them) and at each of its ticks senses with the latest sensing the world published, under its
own tick counter.  The world steps physics on its own wall clock at `rate` Hz, applying each robot
the last ACTION its board sent (zero before the first), and after each step publishes every robot's
sensing.  The radio (`FreeRouter`) relays every broadcast whatever its tick, loss drawn per message,
latency and jitter in ticks turned into wall time at the nominal period; no close, no deadline.

Transport.  A tick's frames travel per host (a Zenoh session serving boards: a worker process, a
`swarmform board`, a bridge), batched (runtime/hostlink.py): the world adds each record for board i
to the batch of i's host (named in i's `ready`) and flushes one put per host at each step of the
tick (SENSE out; each batch of events routed); a host sends its boards' frames the same way.

Faults.  Liveliness tokens tell the world which boards exist: a board that dies mid-episode stops
its robot (action 0) and is no longer waited for; a board that (re)appears joins at the next
episode.  Every wait has a timeout.  The world's log has one row per tick (free: per world step).
"""

from __future__ import annotations

import gc
import heapq
import json
import queue
import struct
import time
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
import zenoh

from swarmform.hil_sim.server import EpisodeResult, EpisodeServer, Sensed

from . import hostlink as H
from . import protocol as P
from . import slots as S
from .keys import Keys
from .switching import Switcher

_SENSE_FIXED = P.fixed_struct("SENSE")  # tick, vel_body, n_nbr
_SENSE_REC = P.record_dtype("SENSE")  # id, rel_pos, rel_heading: packed, 13 bytes
_T_SENSE = P.BY_NAME["SENSE"].code


def sense_frame(tick: int, s: Sensed, slot_of: np.ndarray) -> bytes:
    """The SENSE wire frame of one robot: what protocol.encode("SENSE", ...) gives, byte for byte
    (tested), packed with numpy because the world builds N of them every tick."""
    rec = np.empty(len(s.ids), dtype=_SENSE_REC)
    rec["id"] = slot_of[s.ids]
    rec["rel_pos"], rec["rel_heading"] = s.rel_pos, s.rel_heading
    body = (bytes((P.VERSION, _T_SENSE)) + _SENSE_FIXED.pack(tick, float(s.vel_body[0]), float(s.vel_body[1]),
                                                            len(s.ids)) + rec.tobytes())
    return P.cobs_encode(body + struct.pack("<H", P.crc16_ccitt_false(body))) + b"\x00"


def restamp_sense(wire: bytes, tick: int) -> bytes:
    """A SENSE wire frame with its tick replaced (CRC and COBS redone): how a free-running board
    labels the world's latest sensing with its own tick counter."""
    body = P.cobs_decode(wire[:-1] if wire.endswith(b"\x00") else wire, "SENSE")
    if len(body) < P.HEADER_LEN + _SENSE_FIXED.size + P.CRC_LEN or body[1] != _T_SENSE:
        raise P.ProtocolError("TYPE", "SENSE", "type", "not a SENSE frame")
    body = body[:P.HEADER_LEN] + struct.pack("<I", tick & 0xFFFFFFFF) + body[P.HEADER_LEN + 4:-P.CRC_LEN]
    return P.cobs_encode(body + struct.pack("<H", P.crc16_ccitt_false(body))) + b"\x00"


_T_MSG = P.BY_NAME["NEIGHBOUR_MSG"].code
_MSG_HEAD = P.fixed_struct("NEIGHBOUR_MSG")  # tick, layer, sender, payload_len
_SHAPE_HEAD = struct.Struct("<IB")  # a SHAPE's tick and sender


def message_head(wire: bytes) -> tuple[int, int, int]:
    """(tick, layer, sender slot) of a broadcast's wire frame, a NEIGHBOUR_MSG or a SHAPE (layer
    P.SHAPE_LAYER), checking framing, CRC, version and type (the radio relays the frame's bytes
    unchanged; the receiving board checks the rest)."""
    body = P.cobs_decode(wire[:-1] if wire.endswith(b"\x00") else wire, "NEIGHBOUR_MSG")
    if len(body) < P.HEADER_LEN + _MSG_HEAD.size + P.CRC_LEN:
        raise P.ProtocolError("SHORT", "NEIGHBOUR_MSG", "length", f"{len(body)} bytes")
    if P.crc16_ccitt_false(body[:-P.CRC_LEN]) != struct.unpack_from("<H", body, len(body) - P.CRC_LEN)[0]:
        raise P.ProtocolError("CRC", "NEIGHBOUR_MSG", "crc", "CRC mismatch")
    if body[0] == P.VERSION and body[1] == P.T_SHAPE:
        tick, sender = _SHAPE_HEAD.unpack_from(body, P.HEADER_LEN)
        return tick, P.SHAPE_LAYER, sender
    if body[0] != P.VERSION or body[1] != _T_MSG:
        raise P.ProtocolError("TYPE", f"type 0x{body[1]:02x}", "type",
                              "the radio carries NEIGHBOUR_MSG and SHAPE only")
    tick, layer, sender, _ = _MSG_HEAD.unpack_from(body, P.HEADER_LEN)
    if layer > 1:
        raise P.ProtocolError("RANGE", "NEIGHBOUR_MSG", "layer", f"{layer} is not 0 or 1")
    return tick, layer, sender


def waiting_events(q: queue.Queue, timeout: float, most: int = 4096) -> list:
    """The next event (waiting up to `timeout`) and every one already behind it, up to `most`: one
    batch to handle, and what it produces goes out in one put per host."""
    try:
        out = [q.get(timeout=timeout)]
    except queue.Empty:
        return []
    while len(out) < most:
        try:
            out.append(q.get_nowait())
        except queue.Empty:
            break
    return out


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
    `groups` (a group index per robot: the Zenoh world's hosts) `by_group`, the row split by group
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
        """The radio's message counts of the episode so far (a run's summary reports them)."""
        return {"delivered": self.delivered, "late": self.late, "lost": self.lost, "stale": self.stale}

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


class WorldPeer:
    """The world's side of a run, on an open Zenoh session (the router's own, or a client's)."""

    def __init__(self, session: zenoh.Session, keys: Keys, n: int, mode: str = "lockstep",
                 rate: float = 10.0, deadline_s: float = 10.0, flood_timeout_s: float = 10.0,
                 slots: str = "handshake", on_tick=None, switches: list | None = None, safety: bool = True):
        if mode not in ("lockstep", "realtime", "free"):
            raise ValueError(f"mode {mode!r}: lockstep, realtime or free")
        if slots not in ("handshake", "world"):
            raise ValueError(f"slots {slots!r}: handshake or world")
        self.s, self.k, self.n, self.mode, self.rate = session, keys, n, mode, rate
        self.deadline_s, self.flood_timeout_s, self.slots_mode = deadline_s, flood_timeout_s, slots
        self.on_tick = on_tick
        self.switches = list(switches or [])  # runtime/switching.py: every episode's formation switches
        self.safety = safety  # the boards' safety layer (EPISODE flags; firmware/core/safety.h)
        self._sw: Switcher | None = None
        self.q: queue.Queue = queue.Queue()
        self.alive: set[int] = set()
        self.hello: dict[int, dict] = {}
        self.errors: dict[int, int] = defaultdict(int)
        self.board_counts: dict[int, dict] = {}  # each board's `counts` answer to the last `end`
        self._pub = {}
        self._down: dict[str, H.Batch] = defaultdict(H.Batch)  # per host, until the next flush
        self._hosts: list[str] = []  # this episode's hosts, and each board's index into them
        self._hix = np.full(n, -1, dtype=np.int64)
        self._abort: Exception | None = None

        def queue_as(kind):
            return lambda s: self.q.put((kind, keys.index_of(s.key_expr), s.payload.to_bytes()))

        self._subs = [session.declare_subscriber(key, queue_as(kind)) for kind, key in
                      (("flood", keys.all_flood_tx), ("status", keys.all_status))]
        self._subs.append(session.declare_subscriber(
            keys.all_up, lambda s: self.q.put(("up", keys.host_of(s.key_expr), s.payload.to_bytes()))))
        self._subs.append(session.liveliness().declare_subscriber(keys.all_alive, self._on_alive,
                                                                  history=True))

    def abort(self, exc: Exception) -> None:
        """End the run from another thread (a board worker died): every wait of the world takes
        its events from the queue, so the next one taken raises exc."""
        self._abort = exc
        self.q.put(("abort", -1, b""))

    def _on_alive(self, sample) -> None:
        i = self.k.index_of(sample.key_expr)
        self.q.put(("alive" if sample.kind == zenoh.SampleKind.PUT else "dead", i, b""))

    def _put(self, key: str, payload: bytes) -> None:
        if key not in self._pub:
            self._pub[key] = self.s.declare_publisher(key, reliability=zenoh.Reliability.RELIABLE,
                                                      congestion_control=zenoh.CongestionControl.BLOCK)
        self._pub[key].put(payload)

    def _ctl(self, i: int, msg: dict) -> None:
        self._put(self.k.ctl(i), json.dumps(msg).encode())

    def _send(self, i: int, kind: int, payload: bytes) -> None:
        """A record for board i, to its host's next batch (`_flush`)."""
        self._down[self.hello[i]["host"]].add(kind, i, payload)

    def _deliver(self, receivers: np.ndarray, wire: bytes) -> None:
        """A broadcast to the boards `receivers` (ascending): one RX record per host they are on."""
        hosts = self._hix[receivers]
        for g in np.unique(hosts).tolist():
            self._down[self._hosts[g]].add(H.RX, *H.rx_body(receivers[hosts == g], wire))

    def _index_hosts(self, team: set[int]) -> None:
        """Each board's host as an index (for `_deliver`), from the boards' `ready`."""
        self._hosts = sorted({self.hello[i]["host"] for i in team})
        ix = {h: k for k, h in enumerate(self._hosts)}
        self._hix = np.full(self.n, -1, dtype=np.int64)
        for i in team:
            self._hix[i] = ix[self.hello[i]["host"]]

    def _flush(self) -> None:
        """One put per host with records waiting."""
        for host, batch in self._down.items():
            if batch:
                self._put(self.k.down(host), batch.take())

    def _events(self, batch: list, stats: dict | None = None):
        """The events of a batch taken from the queue, each host's `up` batch opened into its
        records ("tx" or "out", board index, frame); a batch that does not parse is counted as an
        error (its records before the fault are kept)."""
        for kind, i, payload in batch:
            if kind != "up":
                yield kind, i, payload
                continue
            try:
                for k, board, frame in H.records(payload, H.UP):
                    yield H.KINDS[k], board, frame
            except H.BatchError:
                if stats is not None:
                    stats["errors"] += 1

    # ---- events -----------------------------------------------------------------------------
    def _membership(self, kind: str, i: int, payload: bytes) -> dict | None:
        """Presence and status events, handled alike in every phase; a status event's message."""
        if kind == "abort":
            raise self._abort
        if kind == "alive":
            self.alive.add(i)
            if i not in self.hello:
                # A board that came up before this world subscribed announced itself to no one;
                # its ctl subscriber exists before its token, so this request cannot be lost.
                self._ctl(i, {"type": "hello"})
        elif kind == "dead":
            self.alive.discard(i)
            self.hello.pop(i, None)  # a board that comes back announces itself again
        elif kind == "status":
            st = json.loads(payload)
            if st.get("type") == "ready" and isinstance(st.get("host"), str):  # (hostlink.py's boards)
                self.hello[i] = st
            return st
        return None

    def wait_for_boards(self, timeout_s: float, count: int | None = None) -> set[int]:
        """Until `count` (default N) boards are alive and ready, or the timeout; returns them."""
        want = self.n if count is None else count
        end = time.monotonic() + timeout_s
        while True:
            ready = {i for i in self.alive if i in self.hello and i < self.n}
            if len(ready) >= want:
                return ready
            left = end - time.monotonic()
            if left <= 0:
                return ready
            try:
                kind, i, payload = self.q.get(timeout=min(left, 0.2))
            except queue.Empty:
                continue
            self._membership(kind, i, payload)

    def _drain(self) -> None:
        """Apply membership events left in the queue between episodes; drop stale traffic."""
        while True:
            try:
                kind, i, payload = self.q.get_nowait()
            except queue.Empty:
                return
            self._membership(kind, i, payload)

    # ---- an episode -------------------------------------------------------------------------
    def run_episode(self, server: EpisodeServer) -> tuple[EpisodeResult, dict]:
        # What exists now (modules, the world, torch) lives the whole run: collected once, then out
        # of the cyclic collector's sight, so a full collection during a tick walks only what the
        # episode made (lockstep N = 100 went from about 49 to 52 ticks/s with it).
        gc.collect()
        gc.freeze()
        self._drain()
        team = {i for i in self.alive if i in self.hello and i < self.n}
        stats = {"episode": server.episode, "shape": server.template.name, "boards": len(team),
                 "misses": 0, "stale": 0, "errors": 0, "rejected": defaultdict(int), "died": [],
                 "slots_ok": None, "flood_s": 0.0}
        truth = server.slots
        points = server.shape_points().tolist()
        self._index_hosts(team)
        for i in sorted(team):
            msg = {"type": "start", "episode": server.episode, "n": self.n, "z": server.latent(i),
                   "points": points, "neighbours": server.start_neighbours(i), "mode": self.mode,
                   "safety": self.safety}
            if self.mode == "free":
                msg["rate"] = self.rate  # the boards' nominal tick rate (each board's crystal is its own)
            if self.slots_mode == "world":
                msg["slot"] = int(truth[i])
            self._ctl(i, msg)
        slot_of = self._handshake(server, team, truth, stats)
        self._sw = Switcher(server, self.switches, entry=min(team) if team else 0)
        if self.mode == "free":
            return self._free_episode(server, team, slot_of, stats)
        log = []
        actions = np.zeros((self.n, 2))
        router = TickRouter(server, set(team), groups=self._hix, n_groups=len(self._hosts))
        period = 1.0 / self.rate
        t_next = time.monotonic()
        # realtime: the world's own work between one tick's deadline and the next tick's SENSE
        # being out (step, sense, encode, publish), kept as a running mean and taken off the
        # deadline, so every SENSE goes out on the clock and boards get the rest of the period.
        work, t_after = 0.005, None
        while not server.done:
            tick = server.tick
            for js, w in router.begin(tick):
                self._deliver(js, w)
            self._switch_tick(tick, router.alive)
            senses = server.sense_all()
            for i in sorted(router.alive):
                self._send(i, H.SENSE, sense_frame(tick, senses[i], slot_of))
            self._flush()
            if t_after is not None:
                work = 0.8 * work + 0.2 * (time.monotonic() - t_after)
            if self.mode == "realtime":
                end = t_next + period - work
                got = self._collect(router, tick, actions, stats, end)
                time.sleep(max(0.0, end - time.monotonic()))  # all in early: keep the rate
            else:
                got = self._collect(router, tick, actions, stats, time.monotonic() + self.deadline_s)
            t_after = time.monotonic()
            misses = len(router.alive - got)
            stats["misses"] += misses
            for i in set(range(self.n)) - router.alive:
                actions[i] = 0.0  # a robot without a live board stops
            pos = server.positions().tolist()  # where the radio routed this tick
            heading = server.headings().tolist()
            onsets = server.step(actions)
            self._sw.after_step(tick)
            row = {"tick": tick, "pos": pos, "heading": heading, "alive": len(router.alive), "misses": misses,
                   "onsets": onsets, "stale": router.stale, "delivered": router.delivered}
            if self._sw.active:
                row["target"] = server.template.name  # the shape this tick is scored on
            log.append(row)
            if self.on_tick is not None:
                self.on_tick(server, row)
            t_next += period
        stats.update(router.counts())
        stats["switches"] = self._sw.finish(len(team))
        for i in sorted(self.alive & team):
            self._ctl(i, {"type": "end", "episode": server.episode})
        stats["ignored"] = self._board_counts(server.episode, team & self.alive, stats)
        stats["filtered"] = self._filtered()
        stats["rejected"] = dict(sorted(stats["rejected"].items()))
        return server.result(stats["misses"], log), stats

    def _filtered(self) -> int | None:
        """ACTIONs the boards' safety layers changed this episode (their `end` counts); None if a
        board does not count them (a board on a serial line)."""
        got = [c.get("filtered") for c in self.board_counts.values()]
        return sum(got) if got and all(isinstance(k, int) for k in got) else None

    def _switch_tick(self, tick: int, alive: set[int]) -> None:
        """A formation switch's world side at the start of `tick`: the command into the entry board
        (as from its console; runtime/switching.py), and from the switch's tick the scored shape."""
        sw = self._sw
        if not sw.active:
            return
        sw.begin(tick)
        if sw.entry in alive:
            for w in sw.commands(tick):
                self._deliver(np.array([sw.entry]), w)

    def _board_counts(self, episode: int, team: set[int], stats: dict, timeout_s: float = 2.0) -> int | None:
        """The messages the boards ignored this episode (not kept, repeated), as each board answers
        `end` with its counts; None if a board did not answer in time (a board of older code).
        ERROR frames still on the way (the last tick's) are counted in stats."""
        ignored: dict[int, int] = {}
        self.board_counts = {}
        end = time.monotonic() + timeout_s
        while not team <= set(ignored) and (left := end - time.monotonic()) > 0:
            try:
                got = [self.q.get(timeout=min(left, 0.2))]
            except queue.Empty:
                continue
            for kind, i, payload in self._events(got, stats):
                if kind == "out":
                    self._board_frame(i, payload, stats)
                    continue
                st = self._membership(kind, i, payload)
                if kind == "dead":
                    team = team - {i}
                elif st is not None and st.get("type") == "counts" and st.get("episode") == episode:
                    ignored[i] = st.get("ignored")
                    self.board_counts[i] = st
        known = team <= set(ignored) and all(isinstance(k, int) for k in ignored.values())
        return sum(ignored.values()) if known else None

    # ---- a free-running episode ------------------------------------------------------------
    def _free_episode(self, server: EpisodeServer, team: set[int], slot_of: np.ndarray,
                      stats: dict) -> tuple[EpisodeResult, dict]:
        """The world on its own clock: every period a physics step with each robot's last ACTION,
        then every robot's sensing published; the boards tick on theirs (module docstring)."""
        period = 1.0 / self.rate
        router = FreeRouter(server, set(team), period)
        actions = np.zeros((self.n, 2))
        fresh: set[int] = set()  # boards whose ACTION came since the last step
        stats.update(actions={i: 0 for i in sorted(team)}, overruns=0)
        log = []
        self._switch_tick(server.tick, router.alive)
        self._publish_sensing(server, router.alive, slot_of)
        t_next = time.monotonic() + period
        while not server.done:
            self._free_collect(router, actions, fresh, stats, t_next)
            misses = len(router.alive - fresh)  # robots that keep their last ACTION this step
            stats["misses"] += misses
            fresh = set()
            for i in set(range(self.n)) - router.alive:
                actions[i] = 0.0  # a robot without a live board stops
            pos = server.positions().tolist()
            heading = server.headings().tolist()
            step = server.tick
            onsets = server.step(actions)
            self._sw.after_step(step)
            if not server.done:
                self._switch_tick(server.tick, router.alive)
            self._publish_sensing(server, router.alive, slot_of)
            row = {"tick": step, "pos": pos, "heading": heading, "alive": len(router.alive), "misses": misses,
                   "onsets": onsets, "stale": 0, "delivered": router.delivered, "late": router.late,
                   "lost": router.lost}
            if self._sw.active:
                row["target"] = server.template.name
            log.append(row)
            if self.on_tick is not None:
                self.on_tick(server, row)
            t_next += period
            if t_next < time.monotonic() - period:  # more than a period behind (a loaded machine):
                stats["overruns"] += 1  # the next step comes at once, not a burst of them
                t_next = time.monotonic()
        stats.update(router.counts())
        stats["switches"] = self._sw.finish(len(team))
        for i in sorted(self.alive & team):
            self._ctl(i, {"type": "end", "episode": server.episode})
        stats["ignored"] = self._board_counts(server.episode, team & self.alive, stats)
        stats["filtered"] = self._filtered()
        stats["rejected"] = dict(sorted(stats["rejected"].items()))
        stats["board_ticks"] = {i: c.get("ticks") for i, c in sorted(self.board_counts.items())}
        stats["clocks"] = {i: c.get("clock") for i, c in sorted(self.board_counts.items())}
        return server.result(stats["misses"], log), stats

    def _publish_sensing(self, server: EpisodeServer, alive: set[int], slot_of: np.ndarray) -> None:
        """Every live robot's sensing now, as a SENSE frame whose tick is the world's step (a
        free-running board relabels it with its own tick when it senses)."""
        senses = server.sense_all()
        for i in sorted(alive):
            self._send(i, H.SENSE, sense_frame(server.tick, senses[i], slot_of))
        self._flush()

    def _free_collect(self, router: FreeRouter, actions: np.ndarray, fresh: set[int], stats: dict,
                      until: float) -> None:
        """Route broadcasts, deliver what the radio delayed, take ACTIONs, until `until`."""
        while True:
            now = time.monotonic()
            due = router.due(now)
            for js, w in due:
                self._deliver(js, w)
            if now >= until and not due:
                self._flush()
                return
            nxt = router.next_due()
            wait = max(0.0, min(until, nxt if nxt is not None else until) - now)
            batch = waiting_events(self.q, 0.0 if due else wait)
            now = time.monotonic()
            for kind, i, payload in self._events(batch, stats):
                if kind == "tx" and i in router.alive:
                    try:
                        self._deliver(router.broadcast(i, payload, now), payload)
                    except P.ProtocolError:
                        stats["errors"] += 1
                        continue
                    if self._sw.watching(router.server.tick):
                        self._sw.heard(i, router.server.tick, payload)  # a board's epoch, at world time
                elif kind == "out":
                    try:
                        _, u, w = P.decode_action(payload)
                    except P.ProtocolError:  # an ERROR frame, or a bad frame
                        self._board_frame(i, payload, stats)
                        continue
                    if i in router.alive:
                        actions[i] = (u, w)  # whatever its tick: the latest
                        fresh.add(i)
                        stats["actions"][i] = stats["actions"].get(i, 0) + 1
                else:
                    self._membership(kind, i, payload)
                    if kind == "dead" and i in router.alive:
                        router.drop(i)
                        stats["died"].append([router.server.tick, i])
            self._flush()

    def _handshake(self, server: EpisodeServer, team: set[int], truth: np.ndarray, stats: dict) -> np.ndarray:
        """Relay the flood until every board of the team has a final claim (or the timeout: then
        a board's last claim, provisional or not, stands; one that claimed nothing keeps the world's
        rank as a placeholder)."""
        claims: dict[int, int] = {}
        final: set[int] = set()
        revised = 0  # claims announced again with another slot (a provisional one repaired)
        sent: dict[int, int] = defaultdict(int)  # each board's flood transmissions so far
        t0 = time.monotonic()
        end = t0 + self.flood_timeout_s
        rounds = 0
        while not team <= (final | (team - self.alive)) and time.monotonic() < end:
            try:
                kind, i, payload = self.q.get(timeout=max(0.0, min(0.2, end - time.monotonic())))
            except queue.Empty:
                continue
            st = self._membership(kind, i, payload)
            if st is not None and st.get("type") == "slot" and st.get("episode") == server.episode:
                slot = int(st["slot"])
                revised += i in claims and claims[i] != slot
                claims[i] = slot
                if st.get("final", True):
                    final.add(i)
                rounds = max(rounds, int(st.get("rounds", 0)))
            elif kind == "flood":
                try:
                    S.decode(payload)
                except S.SlotError:
                    stats["errors"] += 1
                    continue
                # Each transmission draws its own losses (the k-th of board i draws as tick -1 - k): a
                # finished board's repeated answer is a new transmission, not the lost one again.
                k, sent[i] = sent[i], sent[i] + 1
                for j, _ in server.radio.route(i, 2, tick=-1 - k):
                    if j in team:
                        self._put(self.k.flood_rx(j), payload)
        stats["flood_s"] = time.monotonic() - t0
        stats["flood_rounds"] = rounds
        stats["slot_revisions"] = revised
        stats["slots_provisional"] = len((set(claims) - final) & team)  # claims the timeout left provisional
        ok = all(claims.get(i) == int(truth[i]) for i in team) and len(team) == self.n
        stats["slots_ok"] = ok
        if self.slots_mode == "world":
            stats["slots_ok"] = None  # nothing to check: the world assigned them
            return truth
        if not ok:  # recorded, not corrected: a real swarm has no one to correct it
            stats["slot_mismatch"] = {i: [claims.get(i), int(truth[i])] for i in sorted(team)
                                      if claims.get(i) != int(truth[i])}
        # A robot is named by the id it claimed (what its own messages carry and a neighbour's
        # sensor reads); one that claimed nothing keeps the world's rank as a placeholder.
        named = truth.copy()
        for i, c in claims.items():
            named[i] = c
        stats["slot_duplicates"] = len(claims) - len(set(claims.values()))
        return named

    def _collect(self, router: TickRouter, tick: int, actions: np.ndarray, stats: dict,
                 deadline: float) -> set[int]:
        """Route broadcasts and gather ACTIONs of `tick` until every live board answered or the
        deadline.  Events are taken in batches (all that are waiting), and a batch's deliveries go
        out as one put per host (hostlink.py), so the radio costs a put per host per batch, not one
        per message."""
        got: set[int] = set()
        while not router.alive <= got:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            batch = waiting_events(self.q, left)
            if not batch:
                break
            for kind, i, payload in self._events(batch, stats):
                self._event(router, tick, actions, stats, got, kind, i, payload)
            if self.mode == "lockstep":  # after the deliveries, in the same put: they come first
                for layer in router.newly_complete():
                    for host in self._hosts:
                        self._down[host].add(H.CLOSE, H.ALL, H.close_body(tick, layer))
            self._flush()
        return got

    def _event(self, router, tick, actions, stats, got, kind, i, payload) -> None:
        if kind == "tx" and i in router.alive:
            try:
                layer = router.broadcast(i, payload)
            except P.ProtocolError:
                stats["errors"] += 1
                return
            if layer == 0 and self._sw.watching(tick):
                self._sw.heard(i, tick, payload)
            if layer == P.SHAPE_LAYER:  # a few a tick, around a switch: no per-tick table of their own
                self._deliver(router.receivers(layer, i), payload)
                return
            for g, k, receivers in (router.by_group(layer, i) if layer >= 0 else ()):
                self._down[self._hosts[g]].add(H.RX, k, receivers + payload)  # hostlink's RX record
        elif kind == "out":
            try:
                t, u, w = P.decode_action(payload)
            except P.ProtocolError:  # an ERROR frame (the board rejected one), or a bad frame
                self._board_frame(i, payload, stats)
                return
            if t == tick and i in router.alive:
                actions[i] = (u, w)
                got.add(i)
        else:
            self._membership(kind, i, payload)
            if kind == "dead" and i in router.alive:  # its robot stops; no layer waits for it
                router.drop(i)
                stats["died"].append([tick, i])

    def _board_frame(self, i: int, payload: bytes, stats: dict) -> tuple[str, dict] | None:
        """A board's frame on `out`, decoded; an ERROR (the board rejected a frame) or a frame that
        does not decode is counted in stats and gives None."""
        try:
            name, v = P.decode(payload)
        except P.ProtocolError:
            stats["errors"] += 1
            return None
        if name != "ERROR":
            return name, v
        self.errors[i] += 1
        stats["errors"] += 1
        stats["rejected"][P.ERRORS[v["code"]][0]] += 1  # decode checked the code
        return None

    def stop_boards(self) -> None:
        for i in sorted(self.alive):
            self._ctl(i, {"type": "stop"})

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        for p in self._pub.values():
            p.undeclare()

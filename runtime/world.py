"""The world server on Zenoh: one hil_sim episode at a time, served to boards, with the radio.

Per episode (hil_sim.server.EpisodeServer holds the world, the radio model and the score):
  1. `ctl` start to every live board: team size, own latent z_i, the shape's points, the mode (the
     operator's setup; its gateway gives the board an EPISODE with the handshake flag and the shape
     as SHAPE frames of epoch 0).  No slot, no neighbour list: the world knows both, the boards not.
  2. The slot handshake (firmware/core/handshake.h), run by the boards: their HANDSHAKE chunks come
     in as any broadcast, and the radio delivers each to the boards inside r_comm, losses drawn per
     transmission (the k-th of board i draws as hil_sim.radio.handshake_lost(..., k)).  The world
     reads each chunk's header for its report only (the claim, done) and waits until every board has
     sent a done chunk, or its flood timeout: then the operator's go, the first SENSE.  The claims are
     recorded against the rank of the latents and corrected by no one.
  3. Each tick: a SENSE frame to every live board (neighbours named by robot id), then every
     NEIGHBOUR_MSG a board broadcasts goes, through the radio (range, loss, latency, jitter), to the
     boards that can hear it; ACTION frames come back and the world steps.

The radio's relay (who hears a broadcast; late, lost and stale messages; when a layer is complete)
is runtime/radio_relay.py, shared with the in-process run; the wire frames the world packs itself
are runtime/wire_packing.py.

Timing.  lockstep: the world waits for every live board (or `deadline_s`); when every live board
has broadcast its layer-L message of the tick, no further one can come, so the radio sends each
board a CLOSE for (tick, L), after the deliveries: a board still waiting for a lost message goes on
without it at once instead of at its own deadline.  With no loss a lockstep
episode is deterministic: it equals the in-process run (runtime/local.py, run_local) exactly.
realtime: ticks on the wall clock at `rate` Hz; no close, boards use their own layer deadlines; an
ACTION not in by the end of the tick is a miss and the robot keeps its last action.
free (`swarmform run --clock free`): no world tick reaches a board; every board runs its own clock
and the world steps physics on its own (runtime/free_clock.py, handed the episode after the
handshake).

Transport.  A tick's frames travel per gateway (a Zenoh session serving boards: a worker process, a
`swarmform board`, a bridge), batched (runtime/gateway_batch.py): the world adds each record for board i
to the batch of i's gateway (named in i's `ready`) and flushes one put per gateway at each step of the
tick (SENSE out; each batch of events routed); a gateway sends its boards' frames the same way.

Faults.  Liveliness tokens tell the world which boards exist: a board that dies mid-episode stops
its robot (action 0) and is no longer waited for; a board that (re)appears joins at the next
episode.  Every wait has a timeout.  The world's log has one row per tick (free: per world step).
"""

from __future__ import annotations

import gc
import json
import queue
import time
from collections import defaultdict

import numpy as np
import zenoh

from swarmform.hil_sim.radio import handshake_lost
from swarmform.hil_sim.server import EpisodeResult, EpisodeServer
from swarmform.spec import protocol as P
from swarmform.spec.keys import Keys

from . import gateway_batch as H
from .events import waiting_events
from .free_clock import free_episode
from .radio_relay import TickRouter
from .switching import Switcher
from .wire_packing import sense_frame


class WorldPeer:
    """The world's side of a run, on an open Zenoh session (the router's own, or a client's)."""

    def __init__(self, session: zenoh.Session, keys: Keys, n: int, mode: str = "lockstep",
                 rate: float = 10.0, deadline_s: float = 10.0, flood_timeout_s: float = 10.0,
                 on_tick=None, switches: list | None = None, safety: bool = True):
        if mode not in ("lockstep", "realtime", "free"):
            raise ValueError(f"mode {mode!r}: lockstep, realtime or free")
        self.s, self.k, self.n, self.mode, self.rate = session, keys, n, mode, rate
        self.deadline_s, self.flood_timeout_s = deadline_s, flood_timeout_s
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
        self._down: dict[str, H.Batch] = defaultdict(H.Batch)  # per gateway, until the next flush
        self._gateways: list[str] = []  # this episode's gateways, and each board's index into them
        self._hix = np.full(n, -1, dtype=np.int64)
        self._abort: Exception | None = None

        def queue_as(kind):
            return lambda s: self.q.put((kind, keys.index_of(s.key_expr), s.payload.to_bytes()))

        self._subs = [session.declare_subscriber(keys.all_status, queue_as("status"))]
        self._subs.append(session.declare_subscriber(
            keys.all_up, lambda s: self.q.put(("up", keys.gateway_of(s.key_expr), s.payload.to_bytes()))))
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
        """A record for board i, to its gateway's next batch (`_flush`)."""
        self._down[self.hello[i]["gateway"]].add(kind, i, payload)

    def _deliver(self, receivers: np.ndarray, wire: bytes) -> None:
        """A broadcast to the boards `receivers` (ascending): one RX record per gateway they are on."""
        gateways = self._hix[receivers]
        for g in np.unique(gateways).tolist():
            self._down[self._gateways[g]].add(H.RX, *H.rx_body(receivers[gateways == g], wire))

    def _index_hosts(self, team: set[int]) -> None:
        """Each board's gateway as an index (for `_deliver`), from the boards' `ready`."""
        self._gateways = sorted({self.hello[i]["gateway"] for i in team})
        ix = {h: k for k, h in enumerate(self._gateways)}
        self._hix = np.full(self.n, -1, dtype=np.int64)
        for i in team:
            self._hix[i] = ix[self.hello[i]["gateway"]]

    def _flush(self) -> None:
        """One put per gateway with records waiting."""
        for gateway, batch in self._down.items():
            if batch:
                self._put(self.k.down(gateway), batch.take())

    def _events(self, batch: list, stats: dict | None = None):
        """The events of a batch taken from the queue, each gateway's `up` batch opened into its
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
            if st.get("type") == "ready" and isinstance(st.get("gateway"), str):  # (gateway_batch.py)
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
        points = server.shape_points().tolist()
        self._index_hosts(team)
        for i in sorted(team):
            msg = {"type": "start", "episode": server.episode, "n": self.n, "z": server.latent(i),
                   "points": points, "mode": self.mode, "safety": self.safety}
            if self.mode == "free":
                msg["rate"] = self.rate  # the boards' nominal tick rate (each board's crystal is its own)
            self._ctl(i, msg)
        self._handshake(server, team, stats)
        self._sw = Switcher(server, self.switches, entry=min(team) if team else 0)
        if self.mode == "free":
            return free_episode(self, server, team, stats)
        return self._tick_episode(server, team, stats)

    def _tick_episode(self, server: EpisodeServer, team: set[int], stats: dict) -> tuple[EpisodeResult, dict]:
        """The world's clock (lockstep, realtime): each tick SENSE out, broadcasts relayed, ACTIONs
        in (module docstring), then a physics step."""
        log = []
        actions = np.zeros((self.n, 2))
        router = TickRouter(server, set(team), groups=self._hix, n_groups=len(self._gateways))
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
                self._send(i, H.SENSE, sense_frame(tick, senses[i]))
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
            self._log_tick(server, log, {"tick": tick, "pos": pos, "heading": heading,
                                         "alive": len(router.alive), "misses": misses, "onsets": onsets,
                                         "stale": router.stale, "delivered": router.delivered})
            t_next += period
        self._finish(server, team, router, stats)
        return server.result(stats["misses"], log), stats

    def _log_tick(self, server: EpisodeServer, log: list, row: dict) -> None:
        """A row of the world's log (one per tick; free: per world step), with the shape it is scored
        on while a switch runs, and to `on_tick`."""
        if self._sw.active:
            row["target"] = server.template.name  # the shape this tick is scored on
        log.append(row)
        if self.on_tick is not None:
            self.on_tick(server, row)

    def _finish(self, server: EpisodeServer, team: set[int], router, stats: dict) -> None:
        """An episode's end, whatever the clock: the radio's counts and the switches into stats,
        `end` to every board and the counts they answer with."""
        stats.update(router.counts())
        stats["switches"] = self._sw.finish(len(team))
        for i in sorted(self.alive & team):
            self._ctl(i, {"type": "end", "episode": server.episode})
        stats["ignored"] = self._board_counts(server.episode, team & self.alive, stats)
        stats["filtered"] = self._filtered()
        stats["rejected"] = dict(sorted(stats["rejected"].items()))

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

    def _handshake(self, server: EpisodeServer, team: set[int], stats: dict) -> None:
        """Relay the boards' HANDSHAKE chunks until every board of the team has sent one marked done
        (its claim final) or the flood timeout; a board's last claim stands either way."""
        claims: dict[int, int] = {}
        final: set[int] = set()
        rounds = revised = 0  # revised: claims sent again with another slot (a provisional one repaired)
        sent: dict[int, int] = defaultdict(int)  # each board's chunks so far: the k of its loss draw
        lost: dict[int, np.ndarray] = {}  # every board's k-th chunk draws from one table: drawn once
        members = np.zeros(self.n, dtype=bool)
        members[sorted(team)] = True
        cfg = server.radio.cfg
        t0 = time.monotonic()
        end = t0 + self.flood_timeout_s
        while not team <= (final | (team - self.alive)) and time.monotonic() < end:
            batch = waiting_events(self.q, max(0.0, min(0.2, end - time.monotonic())))
            for kind, i, payload in self._events(batch, stats):
                if kind == "out":
                    self._board_frame(i, payload, stats)
                    continue
                if kind != "tx":
                    self._membership(kind, i, payload)
                    continue
                try:
                    name, v = P.decode(payload)
                except P.ProtocolError:
                    stats["errors"] += 1
                    continue
                if name != "HANDSHAKE" or i not in team:
                    continue
                if v["claim"] != P.NO_CLAIM:
                    revised += i in claims and claims[i] != v["claim"]
                    claims[i] = v["claim"]
                if v["flags"] & P.HANDSHAKE_DONE:
                    final.add(i)
                rounds = max(rounds, v["round"])
                k, sent[i] = sent[i], sent[i] + 1
                if k not in lost:
                    lost[k] = handshake_lost(cfg, self.n, server.seed, server.episode, k)
                reach = server.radio.in_range[i] & ~lost[k][i] & members
                if reach.any():
                    self._deliver(np.flatnonzero(reach), payload)
            self._flush()
        truth = server.slots
        stats["flood_s"] = time.monotonic() - t0
        stats["flood_rounds"] = rounds
        stats["slot_revisions"] = revised
        stats["slots_provisional"] = len((set(claims) - final) & team)  # claims the timeout left provisional
        stats["slots_ok"] = all(claims.get(i) == int(truth[i]) for i in team) and len(team) == self.n
        if not stats["slots_ok"]:  # recorded, not corrected: a real swarm has no one to correct it
            stats["slot_mismatch"] = {i: [claims.get(i), int(truth[i])] for i in sorted(team)
                                      if claims.get(i) != int(truth[i])}
        stats["slot_duplicates"] = len(claims) - len(set(claims.values()))

    def _collect(self, router: TickRouter, tick: int, actions: np.ndarray, stats: dict,
                 deadline: float) -> set[int]:
        """Route broadcasts and gather ACTIONs of `tick` until every live board answered or the
        deadline.  Events are taken in batches (all that are waiting), and a batch's deliveries go
        out as one put per gateway (gateway_batch.py), so the radio costs a put per gateway per batch, not one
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
                    for gateway in self._gateways:
                        self._down[gateway].add(H.CLOSE, H.ALL, H.close_body(tick, layer))
            self._flush()
        return got

    def _event(self, router, tick, actions, stats, got, kind, i, payload) -> None:
        if kind == "tx" and P.frame_head(payload)[0] == P.T_HANDSHAKE:
            stats["handshake_late"] = stats.get("handshake_late", 0) + 1  # sent before the go reached it
        elif kind == "tx" and i in router.alive:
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
                self._down[self._gateways[g]].add(H.RX, k, receivers + payload)  # gateway_batch's RX record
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

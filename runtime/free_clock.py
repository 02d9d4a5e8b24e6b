"""A free-running episode (`swarmform run --clock free`): the world on its own clock, no world tick.

No world tick reaches a board.  Every board runs its own clock (runtime/board.py: a crystal off by up
to +-2 % and a random phase, drawn board-side; the world never sees them) and at each of its ticks
senses with the latest sensing the world published, under its own tick counter.  The world steps
physics on its own wall clock, `substeps` steps a period of 1 / `rate` s (hil_sim.server
FREE_SUBSTEPS by default, `--substeps`), each ACTION applying from the instant it lands until the
next one (zero before the first), and after each step publishes every robot's sensing: a board
senses the world as it is at its own tick, and its action moves the robot from when it arrives, as
on a real robot.  One step a period (`--substeps 1`) is the coarse world before it, where a board
off the world's phase senses a snapshot up to a period old.  The radio
(radio_relay.FreeRouter) relays every broadcast whatever its tick, loss drawn per message, latency
and jitter in ticks turned into wall time at the nominal period; no close, no deadline.

The world's other clocks (lockstep, realtime) and everything a free episode shares with them (the
start, the slot handshake, the transport, the end) are the WorldPeer's (runtime/world.py), which
hands a free episode to `free_episode` after the handshake.  The log has one row per world step.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from swarmform.hil_sim.server import EpisodeResult, EpisodeServer
from swarmform.spec import protocol as P

from . import gateway_batch as H
from .events import waiting_events
from .radio_relay import FreeRouter
from .wire_packing import sense_frame

if TYPE_CHECKING:
    from .world import WorldPeer


def free_episode(peer: WorldPeer, server: EpisodeServer, team: set[int],
                 stats: dict) -> tuple[EpisodeResult, dict]:
    """The world on its own clock: `server.substeps` physics steps a period, each applying every
    robot its ACTIONs weighted by how long each held in the step, then every robot's sensing
    published; the boards tick on theirs (module docstring)."""
    period = 1.0 / peer.rate
    step_s = period / server.substeps
    router = FreeRouter(server, set(team), period)
    land = _Landing(peer.n, time.monotonic())
    fresh: set[int] = set()  # boards whose ACTION came since the last period began
    stats.update(actions={i: 0 for i in sorted(team)}, overruns=0)
    log = []
    peer._switch_tick(server.tick, router.alive)
    publish_sensing(peer, server, router.alive)
    t_next = time.monotonic() + step_s
    while not server.done:
        first = server.world.t % server.substeps == 0
        if first:  # a period begins: the log row's start
            pos, heading = server.positions().tolist(), server.headings().tolist()
            tick, onsets_before = server.tick, server.tick_onsets
            onsets = 0
        _collect(peer, router, land, fresh, stats, t_next)
        for i in set(range(peer.n)) - router.alive:
            land.stop(i)  # a robot without a live board stops
        onsets += server.step(land.command(time.monotonic()))
        if server.world.t % server.substeps == 0:  # the period's last step
            misses = len(router.alive - fresh)  # robots that kept their last ACTION all period
            stats["misses"] += misses
            fresh = set()
            peer._sw.after_step(tick)
            if not server.done:
                peer._switch_tick(server.tick, router.alive)
            if server.substeps > 1:
                onsets = server.tick_onsets - onsets_before
            peer._log_tick(server, log, {"tick": tick, "pos": pos, "heading": heading,
                                         "alive": len(router.alive), "misses": misses, "onsets": onsets,
                                         "stale": 0, "delivered": router.delivered, "late": router.late,
                                         "lost": router.lost})
        publish_sensing(peer, server, router.alive)
        t_next += step_s
        if t_next < time.monotonic() - period:  # more than a period behind (a loaded machine):
            stats["overruns"] += 1  # the next step comes at once, not a burst of them
            t_next = time.monotonic()
    peer._finish(server, team, router, stats)
    stats["board_ticks"] = {i: c.get("ticks") for i, c in sorted(peer.board_counts.items())}
    stats["clocks"] = {i: c.get("clock") for i, c in sorted(peer.board_counts.items())}
    return server.result(stats["misses"], log), stats


class _Landing:
    """Each robot's ACTION from the instant it lands, on the wall clock: a physics step's command is
    each robot's actions weighted by how long each held in the step (exact for the turn, which is
    linear in w); with one step a period the step before the landing never sees it."""

    def __init__(self, n: int, now: float):
        self.actions = np.zeros((n, 2))  # the latest ACTION of each robot (zero before the first)
        self.held = np.zeros((n, 2))  # sum of action x seconds held, this step
        self.since = np.full(n, now)  # when the action now held began to count, this step
        self.t0 = now  # when this step began

    def landed(self, i: int, u: float, w: float, now: float) -> None:
        self.held[i] += self.actions[i] * (now - self.since[i])
        self.since[i] = now
        self.actions[i] = (u, w)

    def stop(self, i: int) -> None:
        self.actions[i] = 0.0
        self.held[i] = 0.0

    def command(self, now: float) -> np.ndarray:
        """This step's (N, 2) command, ending it at `now`."""
        span = now - self.t0
        if span <= 0:
            return self.actions.copy()
        out = (self.held + self.actions * (now - self.since)[:, None]) / span
        self.held[:] = 0.0
        self.since[:] = now
        self.t0 = now
        return out


def publish_sensing(peer: WorldPeer, server: EpisodeServer, alive: set[int]) -> None:
    """Every live robot's sensing now, as a SENSE frame whose tick is the world's step (a
    free-running board relabels it with its own tick when it senses)."""
    senses = server.sense_all()
    for i in sorted(alive):
        peer._send(i, H.SENSE, sense_frame(server.tick, senses[i]))
    peer._flush()


def _collect(peer: WorldPeer, router: FreeRouter, land: _Landing, fresh: set[int], stats: dict,
             until: float) -> None:
    """Route broadcasts, deliver what the radio delayed, take ACTIONs, until `until`."""
    while True:
        now = time.monotonic()
        due = router.due(now)
        for js, w in due:
            peer._deliver(js, w)
        if now >= until and not due:
            peer._flush()
            return
        nxt = router.next_due()
        wait = max(0.0, min(until, nxt if nxt is not None else until) - now)
        batch = waiting_events(peer.q, 0.0 if due else wait)
        now = time.monotonic()
        for kind, i, payload in peer._events(batch, stats):
            if kind == "tx" and P.frame_head(payload)[0] == P.T_HANDSHAKE:
                stats["handshake_late"] = stats.get("handshake_late", 0) + 1  # before its first tick
            elif kind == "tx" and i in router.alive:
                try:
                    peer._deliver(router.broadcast(i, payload, now), payload)
                except P.ProtocolError:
                    stats["errors"] += 1
                    continue
                if peer._sw.watching(router.server.tick):
                    peer._sw.heard(i, router.server.tick, payload)  # a board's epoch, at world time
            elif kind == "out":
                try:
                    _, u, w = P.decode_action(payload)
                except P.ProtocolError:  # an ERROR frame, or a bad frame
                    peer._board_frame(i, payload, stats)
                    continue
                if i in router.alive:
                    land.landed(i, u, w, now)  # whatever its tick: the latest, from now
                    fresh.add(i)
                    stats["actions"][i] = stats["actions"].get(i, 0) + 1
            else:
                peer._membership(kind, i, payload)
                if kind == "dead" and i in router.alive:
                    router.drop(i)
                    stats["died"].append([router.server.tick, i])
        peer._flush()

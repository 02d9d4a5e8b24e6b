"""A team of engines in one process, no Zenoh: the lockstep reference the distributed run must equal.

Same world (hil_sim.server.EpisodeServer), same radio bookkeeping (runtime.radio_relay.TickRouter), same
engines and frames as `swarmform run --mode lockstep`, only the transport is a Python queue.  In
lockstep a board's layer ends when all its neighbours' messages are in or the radio closes the layer,
and a board combines its neighbours by row, not by arrival order, so the Zenoh run and this one give
the same actions bit for bit: tests/test_runtime.py holds them to it.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from swarmform.hil_sim.radio import handshake_lost
from swarmform.hil_sim.server import EpisodeResult, EpisodeServer
from swarmform.spec import protocol as P

from .handshake_relay import HandshakeRun, relay_handshake, start_frames
from .radio_relay import TickRouter
from .switching import Switcher
from .wire_packing import sense_frame

_T_MSG, _T_ACTION = P.BY_NAME["NEIGHBOUR_MSG"].code, P.BY_NAME["ACTION"].code


def start_team(server: EpisodeServer, engines: list, safety: bool, free: bool = False) -> HandshakeRun:
    """Every engine's start (EPISODE with the handshake flag, the shape as SHAPE frames of epoch 0)
    and the boards' slot handshake over the episode's radio, in process (runtime/handshake_relay.py);
    the first SENSE after it is the go.  free: the boards run in the world's time (EPISODE_FREE:
    each ACTION applies from when it goes out)."""
    n = server.n
    flags = (P.EPISODE_SAFETY if safety else 0) | (P.EPISODE_FREE if free else 0)
    points = server.shape_points()
    for i, eng in enumerate(engines):
        for w in start_frames(n, i, server.latent(i), points, flags):
            eng.feed(w, 0)
    cfg = server.radio.cfg
    lost = None if cfg.loss <= 0 else (lambda k: handshake_lost(cfg, n, server.seed, server.episode, k))
    return relay_handshake(engines, server.radio.in_range, lost)


def handshake_stats(server: EpisodeServer, run: HandshakeRun) -> dict:
    """How the boards' claims compare with the rank the world computes (recorded, never corrected)."""
    claims = run.claims
    got = [c for c in claims if c is not None]
    return {"slots_ok": claims == server.slots.tolist(), "flood_rounds": run.rounds,
            "slot_duplicates": len(got) - len(set(got)), "handshake_frames": run.frames}


def run_local(server: EpisodeServer, engines: list, layer_timeout_ms: int = 5000,
              switches: list | None = None,
              safety: bool = True, lead: int | None = None) -> tuple[EpisodeResult, dict]:
    """One lockstep episode; engines[i] drives robot i (its layer timeout: layer_timeout_ms);
    `switches` (runtime/switching.py) go into robot 0 as the Zenoh world hands them in, `lead` ticks
    ahead (default lead_for(N)); `safety`: the boards' safety layer (EPISODE flags), on as in
    `swarmform run`."""
    n = server.n
    hs = start_team(server, engines, safety)
    sw = Switcher(server, list(switches or []), entry=0, lead=lead)
    router = TickRouter(server, set(range(n)))
    actions = np.zeros((n, 2))
    log = []
    # Each board's clock: it only moves when the radio closes a layer, by more than the layer
    # timeout, so the board's own deadline then lies in the past (a virtual clock, like the Zenoh
    # board's skew).
    clock = [0] * n
    step_ms = layer_timeout_ms + 1
    work: deque = deque()  # broadcasts not yet through the radio
    waiting: dict[int, int | None] = {}  # the layer each board waits for

    def take(i: int, frames: list[bytes]) -> None:
        for w in frames:
            t, _, layer = P.frame_head(w)
            if t in P.RADIO_TYPES:
                if t == _T_MSG:
                    waiting[i] = layer
                work.append((i, w))
            elif t == _T_ACTION:
                waiting[i] = None
                _, v = P.decode(w)
                actions[i] = [v["u"], v["w"]]

    while not server.done:
        tick = server.tick
        for js, w in router.begin(tick):
            for j in js.tolist():  # a late message, before the SENSE: cached, used while <= A_MAX old
                engines[j].feed(w, clock[j])
        sw.begin(tick)
        for w in sw.commands(tick):
            take(sw.entry, engines[sw.entry].feed(w, clock[sw.entry]))
        for i, s in enumerate(server.sense_all()):
            take(i, engines[i].feed(sense_frame(tick, s), clock[i]))
        while True:
            while work:
                i, w = work.popleft()
                layer = router.broadcast(i, w)
                if layer == 0 and sw.watching(tick):
                    sw.heard(i, tick, w)
                for j in (router.receivers(layer, i).tolist() if layer >= 0 else ()):
                    take(j, engines[j].feed(w, clock[j]))
            done = router.newly_complete()
            if not done:
                break
            for layer in done:
                for i in range(n):
                    if waiting.get(i) == layer:
                        clock[i] += step_ms
                        take(i, engines[i].poll(clock[i]))
        pos = server.positions().tolist()  # where the radio routed this tick
        onsets = server.step(actions)
        sw.after_step(tick)
        log.append({"tick": tick, "pos": pos, "alive": n, "misses": 0, "onsets": onsets,
                    "stale": router.stale, "delivered": router.delivered})
    errors = sum(getattr(e, "errors", 0) for e in engines)
    ignored = sum(getattr(e, "ignored", 0) for e in engines)
    filtered = sum(getattr(e, "filtered", 0) for e in engines)
    return server.result(0, log), {**handshake_stats(server, hs), "errors": errors, "ignored": ignored,
                                   "filtered": filtered,
                                   "switches": sw.finish(n),
                                   **router.counts()}

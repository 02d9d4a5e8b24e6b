"""A free-running team in emulated time, in one process: every board on its own clock, replayable.

`swarmform run --clock free` runs boards against the wall clock, so no two runs are the same and
a figure is only as good as the machine's timing.  This is the same episode on a virtual clock:
the world and every board keep time in emulated milliseconds, and one event queue orders what
happens, so a run replays exactly from its seeds (no wall clock is read).

  world    physics steps at k x period (nominal `rate` Hz), k = 1..horizon, applying each robot the
           last ACTION that has landed (zero before the first), then publishes every robot's
           sensing (its SENSE frame, labelled with the world's step); the first at time 0.
  board i  its crystal (runtime/board_clock.py, the Zenoh board's draws: drift and phase from the
           clock seed) ticks at (phase_i + m) x period / (1 + drift_i): at tick m it hands its
           engine the latest sensing published, relabelled m (the board's own counter; board.c
           makes the Lamport label of it).  A tick still waiting when the next one comes is ended
           past its deadlines first, its output dropped (runtime/board.py `_abandon`).  With
           `sync` the crystal's phase lock (BoardClock) moves its ticks by what it heard.
  compute  what an engine emits for an input at t goes out at t + compute_ms (stage time on the
           board; 0: instant).  An ACTION lands then and holds until the next one: a physics step
           applies each robot's actions weighted by how long each held in it.
  deadline a board waiting for a layer is polled at its deadline (the emission + layer timeout).
  radio    runtime/radio_relay.FreeRouter, as the Zenoh world's free mode: receivers in range at
           the robots' positions now, the loss and delay draws of the sender's tick label, a delay
           of d ticks is d nominal periods.

Events at the same instant go in a fixed order (world step, deliveries, deadlines, board ticks,
by board index), so nothing depends on a hash or a thread.  The slot handshake is run_local's (the
flood on the start graph, in process); no formation switch is taken here.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from swarmform.hil_sim.server import EpisodeResult, EpisodeServer
from swarmform.spec import protocol as P
from swarmform.spec.link_timing import CLOCK_SYNC, free_layer_timeout_ms

from .board_clock import DRIFT, BoardClock
from .local import handshake_stats, start_team
from .radio_relay import FreeRouter
from .wire_packing import restamp_sense, sense_frame

_T_MSG, _T_ACTION = P.BY_NAME["NEIGHBOUR_MSG"].code, P.BY_NAME["ACTION"].code
# same-instant order: the world's step (and its sensing) first, then what the radio delivers, then
# outputs that land, deadlines, and last the board ticks that read the sensing
_STEP, _DELIVER, _EMIT, _DEADLINE, _TICK = range(5)


def phase_spread(last_ticks: list[float], period: float) -> float:
    """How far apart in phase the boards' last ticks lie, as a fraction of the period: the
    narrowest arc of the period that holds them all."""
    ph = np.sort(np.mod(np.asarray(last_ticks, dtype=np.float64), period) / period)
    gaps = np.diff(np.concatenate([ph, ph[:1] + 1.0]))
    return float(1.0 - gaps.max())


def run_free_local(server: EpisodeServer, engines: list, *, rate: float = 10.0, drift: float = DRIFT,
                   clock_seed: int = 0, layer_timeout_ms: int | None = None, compute_ms: float = 0.0,
                   safety: bool = True,
                   clocks: list[tuple[float, float]] | None = None,
                   sync: float = CLOCK_SYNC, actuation: str = "landed") -> tuple[EpisodeResult, dict]:
    """One free-running episode in emulated time; engines[i] drives robot i (module docstring).
    The world steps `server.substeps` times a period.  clocks: (drift, phase) per board instead of
    the crystals' draws (a test's: drift 0, phase 0 is lockstep's timing).  actuation "landed": an
    ACTION applies from the instant it lands; "latest": each physics step applies the last ACTION
    in, whole (the Zenoh free mode's world, runtime/free_clock.py)."""
    if actuation not in ("landed", "latest"):
        raise ValueError(f"actuation {actuation!r}: 'landed' or 'latest'")
    n = server.n
    period = 1000.0 / rate  # ms
    step_ms = period / server.substeps
    timeout = free_layer_timeout_ms(rate) if layer_timeout_ms is None else layer_timeout_ms
    hs = start_team(server, engines, safety, free=True)
    crystals = [BoardClock(clock_seed, i, server.episode, drift, sync) for i in range(n)]
    for i, c in enumerate(crystals):
        if clocks is not None:
            c.drift, c.phase = clocks[i]
        c.begin(0.0, rate / 1000.0)  # periods in ms
    router = FreeRouter(server, set(range(n)), period)
    actions = np.zeros((n, 2))
    # An ACTION applies from the instant it lands: a physics step's action is each robot's actions
    # weighted by how long each held in that step (exact for the turn, which is linear in w).
    held = np.zeros((n, 2))  # sum of action x time held, this physics step
    since = np.zeros(n)  # when the action now held began to count, this physics step
    waiting = [False] * n  # the engine waits for a layer (it sent a message, no ACTION yet)
    sensed: dict[int, list[bytes]] = {}  # the world's physics step -> every robot's SENSE then
    queue: list = []
    seq = 0
    stats = {"abandoned": 0, "actions": [0] * n, "sense_reused": 0,
             "steps_without_action": 0, "steps_with_two": 0}
    fresh = [0] * n  # ACTIONs landed since the last world step
    last_sensed = [-1] * n  # the world step whose sensing a board's last tick read

    def push(t: float, kind: int, i: int, payload=None) -> None:
        nonlocal seq
        seq += 1
        heapq.heappush(queue, (t, kind, i, seq, payload))

    def emit(t: float, i: int, frames: list[bytes]) -> None:
        """What engine i produced at t: out at t + compute_ms; a message starts a layer's wait."""
        for w in frames:
            kind = P.frame_head(w)[0]
            if kind == _T_MSG:
                waiting[i] = True
                push(t + compute_ms + timeout, _DEADLINE, i)
            elif kind == _T_ACTION:
                waiting[i] = False
            if kind in (_T_MSG, _T_ACTION):
                push(t + compute_ms, _EMIT, i, w)

    def sensing(i: int) -> bytes:
        """Robot i's sensing now (the world's latest step), built once a physics step."""
        at = server.world.t
        if at not in sensed:
            sensed.clear()
            sensed[at] = [sense_frame(server.tick, s) for s in server.sense_all()]
        return sensed[at][i]

    def heard0(j: int, t: float, w: bytes) -> None:  # board j's phase lock hears a layer-0 message
        kind, _, layer = P.frame_head(w)
        if kind == _T_MSG and layer == 0:
            c = crystals[j]
            before = c.due_at(c.next)
            c.heard(t)
            if c.due_at(c.next) != before:  # its first tick moved to now (BoardClock.heard)
                push(c.due_at(c.next), _TICK, j)

    def ms(t: float) -> int:
        return int(math.floor(t)) & 0xFFFFFFFF

    for i, c in enumerate(crystals):
        push(c.due_at(0), _TICK, i)
    push(step_ms, _STEP, -1)
    log = []
    while not server.done:
        due = router.next_due()
        if due is not None and (due, _DELIVER) < queue[0][:2]:
            t, kind, i, payload = due, _DELIVER, -1, None
        else:
            t, kind, i, _, payload = heapq.heappop(queue)
        if kind == _STEP:
            if server.world.t % server.substeps == 0:  # a period begins: the log's row
                for j in range(n):  # ACTIONs that landed in the period before
                    stats["steps_without_action"] += server.world.t > 0 and fresh[j] == 0
                    stats["steps_with_two"] += fresh[j] > 1
                    fresh[j] = 0
                log.append({"tick": server.tick, "pos": server.positions().tolist(), "alive": n,
                            "misses": 0, "onsets": 0, "stale": 0, "delivered": router.delivered})
            held += actions * (t - since)[:, None]
            log[-1]["onsets"] += server.step(held / step_ms if actuation == "landed" else actions)
            held[:] = 0.0
            since[:] = t
            push(t + step_ms, _STEP, -1)
        elif kind == _DELIVER:
            for js, w in router.due(t):
                for j in js.tolist():
                    heard0(j, t, w)
                    emit(t, j, engines[j].feed(w, ms(t)))
        elif kind == _EMIT:
            if P.frame_head(payload)[0] == _T_ACTION:
                _, v = P.decode(payload)
                held[i] += actions[i] * (t - since[i])
                since[i] = t
                actions[i] = [v["u"], v["w"]]
                fresh[i] += 1
                stats["actions"][i] += 1
            else:
                for j in router.broadcast(i, payload, t).tolist():
                    heard0(j, t, payload)
                    emit(t, j, engines[j].feed(payload, ms(t)))
        elif kind == _DEADLINE:
            if waiting[i]:
                emit(t, i, engines[i].poll(ms(t)))
        else:  # a tick of board i's crystal
            c = crystals[i]
            k = c.take(t)
            if k is None:  # a tick the board's first-tick alignment moved earlier: it ran then
                continue
            c.run += 1
            push(c.due_at(c.next), _TICK, i)
            if waiting[i]:  # the last tick still waits: end it past its deadlines, drop its output
                stats["abandoned"] += 1
                for _ in range(2):
                    if not waiting[i]:
                        break
                    frames = engines[i].poll(ms(t + 2 * timeout + 1))
                    waiting[i] = any(P.frame_head(w)[0] == _T_MSG for w in frames)
                waiting[i] = False
            stats["sense_reused"] += last_sensed[i] == server.world.t
            last_sensed[i] = server.world.t
            emit(t, i, engines[i].feed(restamp_sense(sensing(i), k), ms(t)))
    errors = sum(getattr(e, "errors", 0) for e in engines)
    ignored = sum(getattr(e, "ignored", 0) for e in engines)
    filtered = sum(getattr(e, "filtered", 0) for e in engines)
    stats["phase_spread"] = phase_spread([c.last for c in crystals], period)
    stats["ticks"] = [c.run for c in crystals]
    return server.result(0, log), {**handshake_stats(server, hs), "errors": errors, "ignored": ignored,
                                   "filtered": filtered,
                                   "clocks": [c.summary() for c in crystals], **stats, **router.counts()}


def free_team_rows(export_dir, n: int, templates: list, episodes: int, seed: int = 0, substeps: int = 10,
                   sync: float = CLOCK_SYNC, drift: float = DRIFT, radio=None, horizon: int | None = None,
                   safety: bool = True) -> list[tuple[str, dict]]:
    """Native boards of `export_dir` on their own clocks in emulated time, `episodes` episodes of
    `seed` a shape: (shape name, BENCHMARK metrics) per template (hil_sim.scoring.summarize)."""
    from swarmform.hil_sim.radio import CLEAN
    from swarmform.hil_sim.scoring import summarize
    from swarmform.spec.world import horizon_for

    from .engine import open_engine

    rows = []
    for tp in templates:
        scores, coll = [], []
        for ep in range(episodes):
            server = EpisodeServer(tp, seed, ep, horizon or horizon_for(n), radio=radio or CLEAN,
                                   substeps=substeps)
            engines = [open_engine("native", export_dir, i, free_layer_timeout_ms(10.0)) for i in range(n)]
            res, _ = run_free_local(server, engines, drift=drift, sync=sync, clock_seed=seed, safety=safety)
            scores.append(res.score)
            coll.append(res.collisions)
        m = summarize(scores, np.array(coll), n)
        m["match_d_max"] = max(s.match_d for s in scores)
        rows.append((tp.name, m))
    return rows

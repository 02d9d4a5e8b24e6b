"""Boards on Zenoh: a gateway (one session) relaying wire frames between the world and its engines.

The engine is anything with the board's frame interface (runtime/engine.py: native, onnx, torch;
runtime/bridge.py: a real or emulated board on a serial line).  This file only moves frames:
  gateway/<g>/down: SENSE, RX -> engine i      engine i's NEIGHBOUR_MSG, ACTION, ERROR -> gateway/<g>/up
(records tagged with the board's index, runtime/gateway_batch.py).  At an episode's start it gives
the engine what the operator gives a robot (runtime/handshake_relay.start_frames: an EPISODE with
the handshake flag, the shape as SHAPE frames) and polls it often while the board runs its slot
handshake (firmware/core/handshake.h); the board's HANDSHAKE chunks go up like any broadcast.

A lockstep CLOSE record (runtime/world.py) makes the engine go on past the layer it is waiting
for, as if its deadline had passed.  All the boards of a gateway share one thread and one session
(`serve`): zenoh's callbacks only queue events, so each engine is driven by one thread and sees its
frames in order, and whatever the boards send while the thread works through the events waiting
goes out in one put.

Free-running (the world's `start` says mode "free", `swarmform run --clock free`): the board has
a clock of its own (`BoardClock`), the world's SENSE frames are only its sensors' latest reading,
and at each tick of its clock the board hands the engine that reading as a SENSE with its own tick
counter.  Neighbours' messages go to the engine as they come, whatever their tick (board.c caches
them).  A tick still running when the next one comes is ended past its deadlines first (as in
realtime).  The clock is the board's crystal: a rate off nominal by a drift uniform in
[-drift, +drift] (+-2 %), drawn from (clock seed, board index), and a phase uniform in [0, 1) of a
period, drawn per episode; the world never learns them (the `counts` a board sends at the end
carries them for the run's summary).  Ticks are counted by the crystal: a tick the worker thread
wakes too late for (a loaded machine) is skipped, counted, and its number not reused.
"""

from __future__ import annotations

import gc
import json
import os
import queue
import time
import traceback

import numpy as np
import zenoh

from swarmform.spec import protocol as P
from swarmform.spec.keys import Keys
from swarmform.spec.link_timing import CLOCK_SYNC

from . import gateway_batch as H
from .board_clock import DRIFT, BoardClock
from .events import waiting_events
from .handshake_relay import start_frames
from .session_config import config
from .wire_packing import restamp_sense

_T_MSG, _T_ACTION = (P.BY_NAME[n].code for n in ("NEIGHBOUR_MSG", "ACTION"))


def now_ms() -> int:
    return int(time.monotonic() * 1000) & 0xFFFFFFFF


class Gateway:
    """A Zenoh session's boards as the world sees them: one `down` key in, one `up` key out.  Boards
    add their frames to `batch`; `flush` sends what is there in one put."""

    def __init__(self, session: zenoh.Session, keys: Keys):
        self.name = str(session.zid())
        self.batch = H.Batch()
        self._up = session.declare_publisher(keys.up(self.name), reliability=zenoh.Reliability.RELIABLE,
                                             congestion_control=zenoh.CongestionControl.BLOCK)

    def flush(self) -> None:
        if self.batch:
            self._up.put(self.batch.take())

    def close(self) -> None:
        self._up.undeclare()


class BoardPeer:
    def __init__(self, session: zenoh.Session, keys: Keys, gateway: Gateway, index: int, engine,
                 events: queue.Queue, layer_timeout_ms: int,
                 clock_seed: int = 0, max_drift: float = DRIFT, clock_sync: float = CLOCK_SYNC):
        self.s, self.k, self.gateway, self.i, self.engine = session, keys, gateway, index, engine
        self.layer_timeout_ms = layer_timeout_ms
        self.clock_seed, self.max_drift, self.clock_sync = clock_seed, max_drift, clock_sync
        self.clock: BoardClock | None = None  # free-running: this episode's clock
        self.rate = 10.0  # free-running: the nominal tick rate (the world's `start` says)
        self.sensed: bytes | None = None  # free-running: the sensors' latest reading (a SENSE frame)
        self.stopped = False
        self.waiting: tuple[int, int] | None = None  # (tick, layer) the engine waits for
        self.episode: dict | None = None
        self.handshaking = False  # the board runs its slot handshake: poll it often
        self.mode = "lockstep"
        self.frames_in = self.frames_out = self.abandoned = 0
        self.ignored_before = 0  # the engine's ignored count when the episode began
        self.poll_at = 0.0  # when the layer the engine waits for reaches its deadline
        # The engine's clock is the wall clock plus `skew`: a lockstep close adds more than a layer
        # timeout to it, so the engine's deadline for that layer (and every later one) has passed.
        self.skew = 0
        put = events.put
        self._subs = [session.declare_subscriber(keys.ctl(index),
                                                 lambda s: put((self, "ctl", s.payload.to_bytes())))]
        opts = dict(reliability=zenoh.Reliability.RELIABLE, congestion_control=zenoh.CongestionControl.BLOCK)
        self._status = session.declare_publisher(keys.status(index), **opts)
        self._token = session.liveliness().declare_token(keys.alive(index))
        self.announce()

    def now(self) -> int:
        return (now_ms() + self.skew) & 0xFFFFFFFF

    def announce(self) -> None:
        """Tell the world this board is ready, with its HELLO (model hash, contract version)."""
        hello = {}
        try:
            name, hello = P.decode(self.engine.hello())
        except (P.ProtocolError, TypeError):
            pass
        if "model_hash" in hello:
            hello["model_hash"] = bytes(hello["model_hash"]).hex()
        backend = getattr(self.engine, "backend", "?")
        self._status.put(json.dumps({"type": "ready", "index": self.i, "backend": backend,
                                     "gateway": self.gateway.name, "hello": hello}).encode())

    # ---- frames out -----------------------------------------------------------------------------
    def _note(self, t: int, tick: int, layer: int) -> None:
        """What the engine waits for after sending a frame: the next layer after a message, nothing
        after an ACTION."""
        if t == _T_MSG:
            self.waiting = (tick, layer)
            self.poll_at = time.monotonic() + self.layer_timeout_ms / 1000
        elif t == _T_ACTION:
            self.waiting = None

    def dispatch(self, frames: list[bytes]) -> None:
        for w in frames:
            self.frames_out += 1
            t, tick, layer = P.frame_head(w)
            self._note(t, tick, layer)
            self.gateway.batch.add(H.TX if t in P.RADIO_TYPES else H.OUT, self.i, w)

    # ---- events ---------------------------------------------------------------------------------
    def handle(self, kind: str, payload: bytes) -> None:
        self.frames_in += 1
        if kind == "sense":
            self.handshaking = False  # the go: the board's claim stands as it is
        if kind == "sense" and self.mode == "free":
            # the crystal starts with the first sensing after the handshake (none after the episode's end)
            if self.clock is not None and self.clock.start is None:
                self.clock.begin(time.monotonic(), self.rate)
            self.sensed = payload  # read at this board's next tick
        elif kind == "sense":
            if self.waiting is not None:
                self._abandon()
            self.dispatch(self.engine.feed(payload, self.now()))
        elif kind == "close":
            if self.waiting == H.parse_close(payload):
                self.skew += self.layer_timeout_ms + 1
                self.dispatch(self.engine.poll(self.now()))
        elif kind == "rx":
            # Neighbours' messages, back to back.  A tick's SENSE and its deliveries come on the one
            # down key, in order, so a message never overtakes its SENSE; a free-running board takes
            # them whatever their tick (board.c caches each for the tick that uses it).
            if self.clock is not None and self.clock.sync:  # the phase lock hears layer-0 messages
                now = time.monotonic()
                for w in P.split_frames(payload):
                    t, _, layer = P.frame_head(w)
                    if t == _T_MSG and layer == 0:
                        self.clock.heard(now)
            feed_all = getattr(self.engine, "feed_all", None)
            if feed_all is not None:
                self.dispatch(feed_all(payload, self.now()))
            else:
                for w in P.split_frames(payload):
                    self.dispatch(self.engine.feed(w, self.now()))
        elif kind == "frames":  # an engine that answers on its own thread (a serial board)
            self.dispatch([payload])
        elif kind == "ctl":
            self._on_ctl(json.loads(payload))

    def _abandon(self) -> None:
        """A new SENSE while the last tick still waits (realtime, a late board): end that tick now,
        past its deadlines, and drop what it would send (the world has moved on), so the board takes
        the new tick instead of refusing it."""
        self.abandoned += 1
        for _ in range(2):
            if self.waiting is None:
                break
            self.skew += self.layer_timeout_ms + 1
            frames = self.engine.poll(self.now())
            if not frames:
                break
            for w in frames:
                self._note(*P.frame_head(w))
        self.waiting = None

    def _on_ctl(self, msg: dict) -> None:
        t = msg.get("type")
        if t == "start":
            self.ignored_before = self._ignored() or 0
            self.episode = msg
            self.mode = msg.get("mode", "lockstep")
            self.waiting = None
            self.sensed = None
            self.clock = None
            if self.mode == "free":
                self.clock = BoardClock(self.clock_seed, self.i, int(msg.get("episode", 0)), self.max_drift,
                                        self.clock_sync)
                self.rate = float(msg.get("rate", 10.0))
            # free-running (a crystal of its own): each ACTION applies from when it goes out
            flags = ((P.EPISODE_SAFETY if msg.get("safety") else 0)
                     | (0 if self.clock is None else P.EPISODE_FREE))
            for w in start_frames(msg["n"], self.i, msg["z"], np.asarray(msg["points"]), flags):
                self.dispatch(self.engine.feed(w, self.now()))
            self.handshaking = True
        elif t == "end":
            self.episode, self.waiting, self.handshaking = None, None, False
            counts = {"type": "counts", "episode": msg.get("episode"),
                      "ignored": self._ignored_this_episode(),
                      "filtered": getattr(self.engine, "filtered", None)}  # the safety layer's, this episode
            if self.clock is not None:  # free-running: the ticks this board ran, and its crystal
                counts.update(ticks=self.clock.run, clock=self.clock.summary())
                self.clock = None
            self._status.put(json.dumps(counts).encode())
        elif t == "hello":
            self.announce()
        elif t == "stop":
            self.stopped = True

    def _ignored(self) -> int | None:
        """Messages the engine did not take (not kept this tick, or repeated); None if it does not
        count them (a board on a serial line)."""
        n = getattr(self.engine, "ignored", None)
        return None if n is None else int(n)

    def _ignored_this_episode(self) -> int | None:
        n = self._ignored()
        return None if n is None else n - self.ignored_before

    def timers(self) -> None:
        """Deadlines that pass without a frame: realtime and free-running layer deadlines, the
        handshake's sends (its rounds' timeouts, its answers: the board decides at a poll), and a
        free-running board's own ticks."""
        timed = self.mode in ("realtime", "free")
        if self.handshaking:
            while frames := self.engine.poll(self.now()):  # a table of many chunks may take a few calls
                self.dispatch(frames)
        elif self.waiting is not None and timed and time.monotonic() >= self.poll_at:
            self.dispatch(self.engine.poll(self.now()))
        if self.clock is not None and self.episode is not None and self.clock.start is not None:
            self._free_tick()

    def _free_tick(self) -> None:
        """A tick of this board's own clock, if one is due: the latest sensing, labelled with the
        crystal's tick number, to the engine (a tick still running is ended first)."""
        k = self.clock.take(time.monotonic())
        if k is None:
            return
        if self.sensed is None:  # nothing sensed yet (the world's first reading is on its way)
            self.clock.unsensed += 1
            return
        if self.waiting is not None:
            self._abandon()
        wire = restamp_sense(self.sensed, k)
        self.clock.run += 1
        self.dispatch(self.engine.feed(wire, self.now()))

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._token.undeclare()


def serve(endpoint: str, run: str, boards: list[tuple[int, object]], layer_timeout_ms: int,
          zenoh_mode: str = "client", max_s: float | None = None, parent: int | None = None,
          clock_seed: int = 0, max_drift: float = DRIFT, clock_sync: float = CLOCK_SYNC) -> None:
    """Run boards (index, engine) as one gateway until the world stops them, the parent process is
    gone, or max_s.  clock_seed, max_drift, clock_sync: the boards' crystals in a free-running run
    and their phase lock (BoardClock)."""
    keys = Keys(run)
    events: queue.Queue = queue.Queue()
    session = zenoh.open(config(zenoh_mode, connect=[endpoint]))
    gateway = Gateway(session, keys)
    peers: dict[int, BoardPeer] = {}
    # The down key first: a board's liveliness token tells the world it may send, so by then every
    # subscriber a board listens on exists.
    down = session.declare_subscriber(keys.down(gateway.name),
                                      lambda s: events.put((None, "down", s.payload.to_bytes())))
    for index, engine in boards:
        peers[index] = p = BoardPeer(session, keys, gateway, index, engine, events, layer_timeout_ms,
                                     clock_seed=clock_seed, max_drift=max_drift, clock_sync=clock_sync)
        if hasattr(engine, "attach"):  # a serial engine pushes the board's answers into the queue
            engine.attach(lambda w, p=p: events.put((p, "frames", w)))
    gc.collect()
    gc.freeze()  # engines, sessions, modules live as long as the gateway: no collection walks them
    t_end = None if max_s is None else time.monotonic() + max_s
    t_timers = 0.0
    try:
        while not all(p.stopped for p in peers.values()):
            if t_end is not None and time.monotonic() > t_end:
                break
            if parent is not None and os.getppid() != parent:
                break
            for peer, kind, payload in waiting_events(events, 0.002, most=256):
                if peer is None:
                    _down(peers, payload)
                else:
                    peer.handle(kind, payload)
            now = time.monotonic()
            if now >= t_timers:  # deadlines are milliseconds apart: check them every 2 ms, not per event
                t_timers = now + 0.002
                for p in peers.values():
                    p.timers()
            gateway.flush()
    finally:
        gateway.flush()
        down.undeclare()
        for p in peers.values():
            p.close()
        gateway.close()
        session.close()
        for _, engine in boards:
            if hasattr(engine, "close"):
                engine.close()


def _down(peers: dict[int, BoardPeer], payload: bytes) -> None:
    """A batch from the world: each record to its board, in order.  An RX record's frame goes to the
    boards it lists (the radio's receivers): collected per board and fed together, before that
    board's next record of another kind and at the end.  A record for a board not on this gateway is a
    stray and dropped."""
    rx: dict[int, list[bytes]] = {}

    def feed_rx(index: int) -> None:
        frames = rx.pop(index, None)
        if frames:
            peers[index].handle("rx", b"".join(frames))

    try:
        for kind, arg, body in H.records(payload, H.DOWN):
            if kind == H.RX:
                receivers, wire = H.rx_parts(arg, body)
                for j in receivers:
                    if j in peers:
                        rx.setdefault(j, []).append(wire)
            elif kind == H.CLOSE and arg == H.ALL:
                for index, peer in peers.items():
                    feed_rx(index)
                    peer.handle("close", body)
            elif arg in peers:
                feed_rx(arg)
                peers[arg].handle(H.KINDS[kind], body)
    except H.BatchError as exc:
        print(f"swarmform board: a bad batch on the down key, the rest dropped: {exc}", flush=True)
    for index in list(rx):
        feed_rx(index)


def worker_main(endpoint: str, run: str, indices: list[int], backend: str, model: str,
                layer_timeout_ms: int, parent: int, last_words=None,
                clock: tuple[int, float, float] = (0, DRIFT, CLOCK_SYNC)) -> None:
    """A worker process's entry (multiprocessing, spawn): its share of the team's boards.

    If it fails, it sends "Type: message" down `last_words` (a Connection) for the parent to end the
    run with, and exits 1; only an error that is not bad input (a bug) prints its traceback here.
    """
    try:
        _serve_share(endpoint, run, indices, backend, model, layer_timeout_ms, parent, clock)
    except KeyboardInterrupt:  # Ctrl-C reaches the whole process group: the parent reports it
        raise SystemExit(130) from None
    except BaseException as exc:
        from swarmform.spec.errors import InputError

        if last_words is not None:
            try:
                last_words.send(f"{type(exc).__name__}: {exc}")
            except OSError:
                pass  # the parent is gone
        if not isinstance(exc, InputError):
            traceback.print_exc()
        raise SystemExit(1) from None


def _serve_share(endpoint: str, run: str, indices: list[int], backend: str, model: str,
                 layer_timeout_ms: int, parent: int,
                 clock: tuple[int, float, float] = (0, DRIFT, CLOCK_SYNC)) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from .engine import open_engine

    if backend == "torch":
        import torch

        torch.set_num_threads(1)
    from pathlib import Path

    boards = [(i, open_engine(backend, Path(model), board_id=i, layer_timeout_ms=layer_timeout_ms))
              for i in indices]
    serve(endpoint, run, boards, layer_timeout_ms, parent=parent, clock_seed=clock[0], max_drift=clock[1],
          clock_sync=clock[2])

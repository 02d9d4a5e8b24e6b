"""`swarmform run`: a router, the world and N boards over Zenoh on this machine, episodes scored.

Unless --connect names a router, a Zenoh router listens on loopback inside this process and the
world uses that same session.  Boards are spread over worker processes (spawned, one per core by
default), each board its own Zenoh session in client mode to the router.  Boards named with
--external are not started here: `swarmform board` or `swarmform bridge` elsewhere joins them.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from swarmform.hil_sim.benchmark import EVAL_SEED_BASE, EvalSpec, ShapeResult, format_table
from swarmform.hil_sim.config import DEFAULT, SensorNoise, horizon_for
from swarmform.hil_sim.errors import InputError
from swarmform.hil_sim.scoring import summarize
from swarmform.hil_sim.server import EpisodeServer, RadioConfig
from swarmform.hil_sim.templates import Template

from .board import worker_main
from .keys import Keys, config
from .world import WorldPeer


class RunError(InputError):
    """A run that cannot start or finish as asked (boards missing, a model mismatch)."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class RunSpec:
    n: int
    templates: list[Template]
    model: Path
    backend: str = "native"
    mode: str = "lockstep"
    rate: float = 10.0
    radio: RadioConfig = field(default_factory=RadioConfig)
    noise: SensorNoise | None = None
    episodes: int = 1
    seed: int = EVAL_SEED_BASE
    horizon: int | None = None
    connect: str | None = None
    listen: str | None = None
    external: tuple[int, ...] = ()
    workers: int | None = None
    layer_timeout_ms: int | None = None
    slots: str = "handshake"
    deadline_s: float = 10.0
    join_timeout_s: float = 60.0
    rejoin_s: float = 15.0  # before each later episode, how long to wait for a missing board
    run: str = "default"
    status: bool = True
    on_tick: object = None  # called as on_tick(server, row) after every tick (tests, tools)

    def __post_init__(self):
        self.horizon = horizon_for(self.n) if self.horizon is None else self.horizon
        if self.layer_timeout_ms is None:
            # lockstep: the radio's close ends a layer; the board's own deadline only guards a
            # stalled world.  realtime: two layers must fit a tick with room for the ACTION.
            self.layer_timeout_ms = 5000 if self.mode == "lockstep" else max(1, int(400 / self.rate))


@dataclass
class RunResult:
    results: list[ShapeResult]
    episodes: list[dict]
    wall_s: float
    ticks: int


class StatusLine:
    """One live line: tick, boards alive, deadline misses, current match_d (every 10 ticks)."""

    def __init__(self, enabled: bool, hook=None):
        self.enabled = enabled and sys.stderr.isatty()
        self.hook = hook
        self.misses = 0
        self.match = float("nan")

    def __call__(self, server: EpisodeServer, row: dict) -> None:
        self.misses += row["misses"]
        if self.hook is not None:
            self.hook(server, row)
        if not self.enabled:
            return
        if row["tick"] % 10 == 0 or server.done:
            from swarmform.hil_sim.scoring import score_episode

            self.match = score_episode(server.positions(), server.template.points, DEFAULT.d).match_d
        sys.stderr.write(f"\r{server.template.name:<12} ep {server.episode:<3} tick {row['tick'] + 1:>4}/"
                         f"{server.horizon}  alive {row['alive']:>3}  misses {self.misses:>5}  "
                         f"match_d {self.match:6.3f}   ")
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def start_workers(spec: RunSpec, endpoint: str) -> list[mp.Process]:
    local = [i for i in range(spec.n) if i not in spec.external]
    w = spec.workers or min(len(local), os.cpu_count() or 1)
    ctx = mp.get_context("spawn")  # never fork a process that holds a zenoh runtime
    procs = []
    for k in range(w):
        share = local[k::w]
        if share:
            p = ctx.Process(target=worker_main, daemon=True,
                            args=(endpoint, spec.run, share, spec.backend, str(spec.model),
                                  spec.layer_timeout_ms, os.getpid()))
            p.start()
            procs.append(p)
    return procs


def check_team(world: WorldPeer, ready: set[int], spec: RunSpec) -> None:
    missing = sorted(set(range(spec.n)) - ready)
    if missing:
        raise RunError(f"boards {missing} did not join within {spec.join_timeout_s:.0f} s "
                       f"(key {world.k.alive(missing[0])}); is every board started and connected?")
    hashes = {i: world.hello[i].get("hello", {}).get("model_hash") for i in ready}
    known = {h for h in hashes.values() if h}
    if len(known) > 1:
        raise RunError("boards run different models: "
                       + ", ".join(f"board {i} {h}" for i, h in sorted(hashes.items())))


def shutdown(world: WorldPeer, session, procs: list, join_s: float = 5.0) -> None:
    """Stop the boards, wait for the workers (bounded; terminated if they hang), close the world."""
    world.stop_boards()
    for p in procs:
        p.join(timeout=join_s)
        if p.is_alive():
            p.terminate()
            p.join(timeout=2)
    world.close()
    session.close()


def run(spec: RunSpec, log_path: str | None = None) -> RunResult:
    if spec.connect:
        session = zenoh.open(config("client", connect=[spec.connect]))
        endpoint = spec.connect
    else:
        endpoint = spec.listen or f"tcp/127.0.0.1:{free_port()}"
        session = zenoh.open(config("router", listen=[endpoint]))
    keys = Keys(spec.run)
    status = StatusLine(spec.status, spec.on_tick)
    world = WorldPeer(session, keys, spec.n, spec.mode, spec.rate, spec.deadline_s, slots=spec.slots,
                      on_tick=status)
    procs = start_workers(spec, endpoint)
    log = open(log_path, "w") if log_path else None
    t0 = time.monotonic()
    ticks = 0
    try:
        check_team(world, world.wait_for_boards(spec.join_timeout_s), spec)
        results, episodes = [], []
        for template in spec.templates:
            finals, coll, scores = [], [], []
            for e in range(spec.episodes):
                if episodes:  # a board lost earlier may be restarting: give it a moment to rejoin
                    world.wait_for_boards(spec.rejoin_s)
                server = EpisodeServer(template, spec.seed, e, spec.horizon, noise=spec.noise,
                                       radio=spec.radio)
                res, stats = world.run_episode(server)
                ticks += res.ticks
                status.done()
                finals.append(res.final)
                coll.append(res.collisions)
                scores.append(res.score)
                stats.update(match_d=res.score.match_d, collisions=res.collisions, ticks=res.ticks)
                episodes.append(stats)
                if log:
                    for row in res.log:
                        log.write(json.dumps({"shape": template.name, "episode": e, **row}) + "\n")
                    log.write(json.dumps({"episode_summary": stats}) + "\n")
                    log.flush()
            metrics = summarize(scores, np.asarray(coll), spec.n)
            results.append(ShapeResult(template, metrics, np.stack(finals), scores))
        return RunResult(results, episodes, time.monotonic() - t0, ticks)
    finally:
        shutdown(world, session, procs)
        if log:
            log.close()


def table(spec: RunSpec, rr: RunResult) -> str:
    proto = EvalSpec(spec.n, seeds=1, episodes=spec.episodes, horizon=spec.horizon)
    return format_table(spec.n, rr.results, proto, f"{spec.backend} boards")

"""`swarmform run`: a router, the world and N boards over Zenoh on this machine, episodes scored.

Unless --connect names a router, a Zenoh router listens on loopback inside this process and the
world uses that same session.  Boards are spread over worker processes (spawned, one per core by
default), each board its own Zenoh session in client mode to the router.  Boards named with
--external are not started here: `swarmform board` or `swarmform bridge` elsewhere joins them.

Modes (runtime/world.py): lockstep (the default; bit-exact with runtime/local.py), realtime
(`--mode realtime`: the world's clock ticks every board), free (`--clock free`: every board on its
own drifting clock, the world stepping physics on its own; `drift` and the seed give the boards'
crystals in the workers, never to the world).  Layer timeouts by default: lockstep 5 s (the radio's
close ends a layer), realtime 40 % of a tick, free spec/link_timing.py's FREE_WINDOW (25 ms at 10 Hz).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from multiprocessing.connection import wait as wait_any
from pathlib import Path

import numpy as np
import zenoh

from swarmform.hil_sim.benchmark import EVAL_SEED_BASE, EvalSpec, ShapeResult, format_table
from swarmform.hil_sim.scoring import summarize
from swarmform.hil_sim.server import FREE_SUBSTEPS, EpisodeServer, RadioConfig
from swarmform.hil_sim.templates import Template
from swarmform.spec.errors import InputError
from swarmform.spec.keys import Keys
from swarmform.spec.limits import TEAM_MAX
from swarmform.spec.link_timing import CLOCK_SYNC, free_layer_timeout_ms
from swarmform.spec.world import DEFAULT, SensorNoise, horizon_for

from .board import worker_main
from .board_clock import DRIFT
from .session_config import config
from .world import WorldPeer

MODES = ("lockstep", "realtime", "free")  # free: `--clock free`, every board on its own clock


class RunError(InputError):
    """A run that cannot start or finish as asked (boards missing, a model mismatch)."""


class RunSpecError(RunError):
    """A run setting out of its range (team size, board indices, workers, rate, ticks...)."""


class ModelFolderError(RunError):
    """An export folder that lacks a file the boards' backend needs."""


class WorkerError(RunError):
    """A board worker process that died before the run ended: names it, its boards and its error."""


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
    emulate: tuple[int, ...] = ()  # boards run here as emulated RP2040s (runtime/emulated.py)
    workers: int | None = None
    layer_timeout_ms: int | None = None
    deadline_s: float = 10.0
    #: how long the world relays the boards' slot handshake for final claims (a round times out after
    #: HANDSHAKE_ROUND_MS = 0.2 s on a board; bench/slots.py has the rounds it takes under loss)
    flood_timeout_s: float = 30.0
    join_timeout_s: float = 60.0
    rejoin_s: float = 15.0  # before each later episode, how long to wait for a missing board
    run: str = "default"
    status: bool = True
    on_tick: object = None  # called as on_tick(server, row) after every tick (tests, tools)
    drift: float = DRIFT  # free: each board's crystal is off its nominal rate by up to this (board-side)
    clock_sync: float = CLOCK_SYNC  # free: the boards' phase lock gain (runtime/board_clock.py); 0: off
    substeps: int = FREE_SUBSTEPS  # free: the world's physics steps a period (hil_sim/server.py)
    #: formation switches of every episode (runtime/switching.py); templates is then the starting shape
    switches: list = field(default_factory=list)
    safety: bool = True  # the boards' safety layer (firmware/core/safety.h); off: the policy's raw command

    def __post_init__(self):
        check_limits(self)
        if self.horizon is None:  # with switches: the benchmark's horizon after the last one
            self.horizon = horizon_for(self.n) + (self.switches[-1].at if self.switches else 0)
        if self.switches and self.horizon <= self.switches[-1].at:
            raise RunSpecError(f"--horizon {self.horizon}: the last switch is at tick "
                               f"{self.switches[-1].at}; "
                               "an episode must run past it")
        if self.switches and len(self.templates) != 1:
            raise RunSpecError("--switch names the starting shape itself: one shape, not --shape all")
        if self.layer_timeout_ms is None:
            # lockstep: the radio's close ends a layer; the board's own deadline only guards a
            # stalled world.  realtime: two layers must fit a tick with room for the ACTION.
            # free: the batched world's layer window, a quarter tick (spec/link_timing.py FREE_WINDOW).
            if self.mode == "free":
                self.layer_timeout_ms = free_layer_timeout_ms(self.rate)
            else:
                self.layer_timeout_ms = 5000 if self.mode == "lockstep" else max(1, int(400 / self.rate))


def check_limits(spec: RunSpec) -> None:
    """Every setting inside its range, before anything starts: past one, a board would refuse its
    EPISODE frame (team size above the wire's TEAM_MAX) or the run would wait for nothing."""
    if spec.mode not in MODES:
        raise RunSpecError(f"mode {spec.mode!r}: one of {', '.join(MODES)}")
    if spec.mode == "free" and spec.radio.phase:
        raise RunSpecError("--clock free runs every board on its own clock: the radio's modelled clock "
                           "phases (RadioConfig.phase, the batched world's) would count them twice")
    if not 0.0 <= spec.drift < 0.5:
        raise RunSpecError(f"clock drift {spec.drift}: must be in [0, 0.5)")
    if not 1 <= spec.substeps <= 100:
        raise RunSpecError(f"--substeps {spec.substeps}: the world takes 1 to 100 physics steps a period")
    if not 0.0 <= spec.clock_sync <= 1.0:
        raise RunSpecError(f"--clock-sync {spec.clock_sync}: the phase lock's gain must be in [0, 1]")
    if not 3 <= spec.n <= TEAM_MAX:
        raise RunSpecError(f"--boards {spec.n}: a team has 3 to {TEAM_MAX} robots (TEAM_MAX: an "
                           "EPISODE frame's team_size is bounded by it)")
    bad = sorted({i for i in spec.external if not 0 <= i < spec.n})
    if bad:
        raise RunSpecError(f"--external: indices {bad} are not robots of a team of {spec.n} "
                           f"(0..{spec.n - 1})")
    positive = {"--workers": spec.workers, "--episodes": spec.episodes, "--horizon": spec.horizon}
    for flag, value in positive.items():
        if value is not None and value < 1:
            raise RunSpecError(f"{flag} {value}: must be >= 1")
    for flag, value in {"--rate": spec.rate, "--deadline": spec.deadline_s,
                        "--join-timeout": spec.join_timeout_s}.items():
        if not value > 0:  # also refuses NaN
            raise RunSpecError(f"{flag} {value}: must be > 0")
    if spec.seed < 0:
        raise RunSpecError(f"--seed {spec.seed}: must be >= 0")
    sigmas = (spec.noise.range_std, spec.noise.bearing_std, spec.noise.heading_std) if spec.noise else ()
    if any(not sigma >= 0 for sigma in sigmas):
        raise RunSpecError(f"--noise {spec.noise}: a standard deviation must be >= 0")
    if spec.layer_timeout_ms is not None and not 1 <= spec.layer_timeout_ms < 2**31:
        raise RunSpecError(f"layer timeout {spec.layer_timeout_ms} ms: must be 1 ms .. 2^31 ms")


_NEEDS = {"native": ("policy_contract.h", "policy_model.h", "policy_model.c"),
          "onnx": ("policy_contract.h",)}


def check_model(backend: str, model: Path) -> None:
    """The files the boards' backend reads, checked (and the native board core built) here, once,
    before a board starts: a broken folder is one line naming the file, not a traceback per worker
    and a join timeout."""
    from swarmform.toolchain import manifest

    model = Path(model)
    if backend == "torch":
        from swarmform.trainer.checkpoint import load_model

        load_model(manifest.read(model).model_file if model.is_dir() else model)
        return
    man = manifest.read(model)
    for name in _NEEDS[backend]:
        if not (model / name).is_file():
            raise ModelFolderError(f"{model / name}: no such file (--backend {backend} needs "
                                   f"{', '.join(_NEEDS[backend])} of a `swarmform export` folder)")
    if backend == "onnx":
        from swarmform.toolchain.onnx_stages import STAGES

        for stage in STAGES:
            man.onnx_stage(stage)  # names the missing .onnx file
    else:
        from swarmform.toolchain import board_lib

        board_lib.native_lib(model)  # a gcc failure is reported here; the workers reuse the build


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
        self.drawn = False  # a line is on the terminal, not yet ended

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
        self.drawn = True

    def done(self) -> None:
        if self.drawn:
            sys.stderr.write("\n")
            self.drawn = False


@dataclass
class Worker:
    """A board worker process and the read end of the pipe it sends its exception text down."""

    index: int
    boards: list[int]
    proc: mp.Process
    last_words: object  # multiprocessing Connection

    def failure(self) -> str:
        """Why it ended, once it has: its exception ("Type: message"), or else its exit code."""
        text = None
        try:
            if self.last_words.poll():
                text = self.last_words.recv()
        except (EOFError, OSError):
            pass
        self.proc.join(timeout=1)  # its sentinel fired: it is ending, so its exit code is moments away
        code = self.proc.exitcode
        if text is None:
            killed = f" (killed by signal {-code})" if code is not None and code < 0 else ""
            text = f"exit code {code}{killed}"
        shown = ", ".join(map(str, self.boards[:8])) + (", ..." if len(self.boards) > 8 else "")
        return f"board worker {self.index} (pid {self.proc.pid}, boards {shown}) died: {text}"


class Workers:
    """The board worker processes of a run, and a thread that tells the world at once when one of
    them ends before the run stops them: a worker's error ends the run with its text (its boards'
    tokens going away alone would read as boards lost, and the run would go on without them)."""

    def __init__(self, spec: RunSpec, endpoint: str):
        local = [i for i in range(spec.n) if i not in spec.external and i not in spec.emulate]
        w = spec.workers or min(len(local), os.cpu_count() or 1)
        ctx = mp.get_context("spawn")  # never fork a process that holds a zenoh runtime
        self.all: list[Worker] = []
        self.crash: str | None = None  # the first worker death, as WorkerError's message
        self._stopping = threading.Event()
        self._watcher: threading.Thread | None = None
        for k in range(w):
            share = local[k::w]
            if share:
                reader, writer = ctx.Pipe(duplex=False)
                p = ctx.Process(target=worker_main, daemon=True,
                                args=(endpoint, spec.run, share, spec.backend, str(spec.model),
                                      spec.layer_timeout_ms, os.getpid(), writer,
                                      (spec.seed, spec.drift, spec.clock_sync)))
                p.start()
                writer.close()  # only the worker writes
                self.all.append(Worker(k, share, p, reader))

    @property
    def procs(self) -> list[mp.Process]:
        return [w.proc for w in self.all]

    def watch(self, on_crash) -> None:
        """Call on_crash(WorkerError) from a thread as soon as a worker ends while the run needs it."""
        def loop():
            pending = {w.proc.sentinel: w for w in self.all}
            while pending and not self._stopping.is_set():
                for sentinel in wait_any(list(pending), timeout=0.25):
                    w = pending.pop(sentinel)
                    if not self._stopping.is_set() and self.crash is None:
                        self.crash = w.failure()
                        on_crash(WorkerError(self.crash))

        self._watcher = threading.Thread(target=loop, name="swarmform-workers", daemon=True)
        self._watcher.start()

    def check(self) -> None:
        """Raise the first worker's death, if there was one (the last episode may have ended before
        the world saw it)."""
        if self.crash is not None:
            raise WorkerError(self.crash)

    def stop_watching(self) -> None:
        """The run is over: workers may exit now (shutdown joins them)."""
        self._stopping.set()
        if self._watcher is not None:
            self._watcher.join(timeout=2)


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
    check_model(spec.backend, spec.model)
    if spec.connect:
        session = zenoh.open(config("client", connect=[spec.connect]))
        endpoint = spec.connect
    else:
        endpoint = spec.listen or f"tcp/127.0.0.1:{free_port()}"
        session = zenoh.open(config("router", listen=[endpoint]))
    keys = Keys(spec.run)
    status = StatusLine(spec.status, spec.on_tick)
    world = WorldPeer(session, keys, spec.n, spec.mode, spec.rate, spec.deadline_s, spec.flood_timeout_s,
                      on_tick=status, switches=spec.switches, safety=spec.safety)
    workers: Workers | None = None
    emulated = None
    log = open(log_path, "w") if log_path else None
    t0 = time.monotonic()
    ticks = 0
    try:
        if spec.emulate:  # the SDK image built and booted in rp2040js before the join wait starts
            from .emulated import EmulatedBoards

            emulated = EmulatedBoards(spec, endpoint, spec.emulate)
        workers = Workers(spec, endpoint)
        workers.watch(world.abort)  # a worker's death ends whatever wait the world is in
        check_team(world, world.wait_for_boards(spec.join_timeout_s), spec)
        results, episodes = [], []
        for template in spec.templates:
            finals, coll, scores = [], [], []
            for e in range(spec.episodes):
                if episodes:  # a board lost earlier may be restarting: give it a moment to rejoin
                    world.wait_for_boards(spec.rejoin_s)
                server = EpisodeServer(template, spec.seed, e, spec.horizon, noise=spec.noise,
                                       radio=spec.radio, substeps=spec.substeps if spec.mode == "free" else 1)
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
            scored = spec.switches[-1].template if spec.switches else template  # what the end is scored on
            results.append(ShapeResult(scored, metrics, np.stack(finals), scores))
        workers.check()
        return RunResult(results, episodes, time.monotonic() - t0, ticks)
    finally:
        status.done()
        if workers is not None:
            workers.stop_watching()
        shutdown(world, session, workers.procs if workers is not None else [])
        if emulated is not None:
            emulated.close()
        if log:
            log.close()


def team_label(spec: RunSpec) -> str:
    """Who the boards are: the backend, and the boards started elsewhere or emulated."""
    label = f"{spec.backend} boards"
    if spec.emulate:
        link = getattr(spec.emulate, "link", "uart")
        label += f" + RP2040 {','.join(map(str, spec.emulate))} (rp2040js, {link})"
    if spec.external:
        label += f" + external {','.join(map(str, spec.external))}"
    return label


def table(spec: RunSpec, rr: RunResult) -> str:
    proto = EvalSpec(spec.n, seeds=1, episodes=spec.episodes, horizon=spec.horizon)
    return format_table(spec.n, rr.results, proto, f"{spec.backend} boards")  # the summary names the rest

"""The Zenoh runtime's figures on this machine: lockstep ticks/s, boards sustained at 10 Hz, latency.

Every run is the real runtime of `swarmform run`: a Zenoh router inside this process, the world
(runtime.world.WorldPeer) on the router's session here, and the boards (native backend: the
firmware core through ctypes) in spawned worker processes, one per core, each board its own Zenoh
client session (runtime.board.serve).  The bench assembles run() from the same pieces
(runtime.run.start_workers' layout) so that it can time the phases apart:

  join       worker spawn until every board is alive and ready (imports, engines, sessions);
  handshake  the boards' slot handshake of the episode (firmware/core/handshake.c), from the episode's stats;
  ticks      from the world's on_tick of the first tick to that of the last: ticks/s over
             (ticks - 1) intervals, the handshake and start-up excluded.

1. lockstep ticks/s for each --lockstep N, and the in-process reference (runtime.local.run_local,
   the same engines, world and radio bookkeeping with a Python queue for Zenoh, no handshake) for
   the same N and ticks: the ratio is what Zenoh, the processes and the scheduling cost.
2. realtime at --rate Hz: N rises through --realtime until the miss rate (ACTIONs not in by the end
   of their tick / (boards x ticks)) passes 1 %; the table names the largest N under 1 %.  Per run,
   over the ticks only (from the first tick's end to the last's: start-up and the slot handshake
   left out), the deliveries (radio messages received) and the world's puts per tick, and the CPU
   of the world process (world thread + the in-process router's threads) and of the workers (from
   /proc), per tick and per delivery, to tell which side saturates the two cores.  --hog runs the
   sweep again beside a busy loop pinned to the last core.  --profile adds the world thread's own
   sections per tick (SENSE encoding, publishing, radio routing, world step).
3. board-to-board latency through the real world relay: the workers of these runs wrap each engine
   (a TracingEngine, this file; runtime/ is unchanged) and log time.monotonic() (CLOCK_MONOTONIC,
   comparable across processes) when their engine emits a NEIGHBOUR_MSG (right before its host puts
   it in the up batch) and when a neighbour's delivery reaches the engine (after the worker's event
   queue: the latency the firmware sees).  Pairs match on (tick, layer, sender slot); p50/p99 over
   every delivery of the run.

    python bench/runtime.py [--export DIR] [--quick] [--hog] [--json FILE] [--profile]

Without --export the f32 export of --model is built once into a temporary folder
(`swarmform export --quant f32 --target rp2350 --calib 4`).  The model (n10 by default) runs at any
N up to the wire's TEAM_MAX; these runs measure the runtime's throughput, not formation quality.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from swarmform.models import DIR as MODELS
from swarmform.spec import protocol as P

REPO = Path(__file__).resolve().parent.parent
_BENCH = Path(__file__).resolve().parent

SHAPE = "circular"
_T_MSG = P.BY_NAME["NEIGHBOUR_MSG"].code
_MSG_FIXED = P.fixed_struct("NEIGHBOUR_MSG")  # tick, layer, sender, payload_len


# ---- the tracing worker (runs in the spawned processes) -----------------------------------------
class TracingEngine:
    """An engine that logs when NEIGHBOUR_MSG frames leave it and reach it: (kind, tick, layer,
    sender slot, board index, t) with kind 0 = sent, 1 = received."""

    def __init__(self, engine, index: int, log: list):
        self.e, self.i, self.log = engine, index, log
        self.backend = getattr(engine, "backend", "?")

    def hello(self) -> bytes:
        return self.e.hello()

    def _head(self, wire: bytes):
        """(tick, layer, sender) of a NEIGHBOUR_MSG, from its fixed part only; None for others."""
        try:
            body = P.cobs_decode(wire[:-1], limit=P.HEADER_LEN + _MSG_FIXED.size)
        except P.ProtocolError:
            return None
        if len(body) < P.HEADER_LEN + _MSG_FIXED.size or body[1] != _T_MSG:
            return None
        return _MSG_FIXED.unpack_from(body, P.HEADER_LEN)[:3]

    def _out(self, frames: list[bytes]) -> list[bytes]:
        t = time.monotonic()
        for w in frames:
            h = self._head(w)
            if h is not None:
                self.log.append((0, *h, self.i, t))
        return frames

    def feed(self, wire: bytes, now_ms: int) -> list[bytes]:
        h = self._head(wire)
        if h is not None:
            self.log.append((1, *h, self.i, time.monotonic()))
        return self._out(self.e.feed(wire, now_ms))

    def poll(self, now_ms: int) -> list[bytes]:
        return self._out(self.e.poll(now_ms))


def bench_worker(endpoint: str, run: str, indices: list[int], export: str, layer_timeout_ms: int,
                 parent: int, trace: str | None) -> None:
    """runtime.board.worker_main for the native backend, engines wrapped when `trace` names a file."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from swarmform.runtime.board import serve
    from swarmform.runtime.engine import open_engine

    log: list = []
    boards = []
    for i in indices:
        e = open_engine("native", Path(export), board_id=i, layer_timeout_ms=layer_timeout_ms)
        boards.append((i, TracingEngine(e, i, log) if trace else e))
    serve(endpoint, run, boards, layer_timeout_ms, parent=parent)
    if trace:
        np.save(trace, np.asarray(log, dtype=np.float64).reshape(-1, 6))


# ---- CPU accounting -----------------------------------------------------------------------------
_CLK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """utime + stime of a process (all its threads), in seconds."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _CLK


# ---- one run ------------------------------------------------------------------------------------
class Sections:
    """--profile: wall time the world thread spends in named sections (monkey-patched wrappers)."""

    def __init__(self):
        self.t: dict[str, float] = {}
        self.undo: list = []

    def wrap(self, owner, name: str, label: str) -> None:
        fn = getattr(owner, name)
        acc = self.t

        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                acc[label] = acc.get(label, 0.0) + time.perf_counter() - t0

        setattr(owner, name, timed)
        self.undo.append((owner, name, fn))

    def restore(self) -> None:
        for owner, name, fn in reversed(self.undo):
            setattr(owner, name, fn)
        self.undo.clear()


def zenoh_run(export: Path, n: int, ticks: int, mode: str, rate: float = 10.0, trace: bool = False,
              profile: bool = False, seed: int = 0) -> dict:
    """One episode of `ticks` ticks on the real runtime; timings, misses, CPU, latency samples."""
    import zenoh

    import swarmform.runtime.radio_relay as R
    import swarmform.runtime.world as W
    from swarmform.hil_sim.server import EpisodeServer
    from swarmform.hil_sim.templates import builtin
    from swarmform.runtime.run import RunSpec, free_port, shutdown
    from swarmform.runtime.session_config import config
    from swarmform.spec.keys import Keys

    spec = RunSpec(n=n, templates=[builtin(SHAPE, n)], model=export, mode=mode, rate=rate, horizon=ticks)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(config("router", listen=[endpoint]))
    keys = Keys(spec.run)
    stamps: list[float] = []
    procs: list = []
    cpu_ticks: list[tuple[float, float, int, int]] = []  # (world, workers) CPU s, deliveries, puts

    def on_tick(server, row):
        stamps.append(time.monotonic())
        if len(stamps) == 1 or server.done:  # the ticks' CPU, the handshake and start-up left out
            cpu_ticks.append((cpu_s(os.getpid()), sum(cpu_s(p.pid) for p in procs), row["delivered"],
                              puts[0]))

    world = W.WorldPeer(session, keys, n, mode, rate, spec.deadline_s, on_tick=on_tick)
    puts = [0]
    put = world._put

    def counted_put(key, payload):
        puts[0] += 1
        put(key, payload)

    world._put = counted_put
    tmp = tempfile.mkdtemp(prefix="bench_rt_")
    w = min(n, os.cpu_count() or 1)
    ctx = mp.get_context("spawn")
    traces = []
    t0 = time.monotonic()
    for k in range(w):
        path = os.path.join(tmp, f"trace{k}.npy") if trace else None
        traces.append(path)
        p = ctx.Process(target=bench_worker, daemon=True,
                        args=(endpoint, spec.run, list(range(n))[k::w], str(export), spec.layer_timeout_ms,
                              os.getpid(), path))
        p.start()
        procs.append(p)
    sec = Sections() if profile else None
    try:
        ready = world.wait_for_boards(spec.join_timeout_s)
        if len(ready) < n:
            raise RuntimeError(f"only {len(ready)} of {n} boards joined within {spec.join_timeout_s} s")
        t_join = time.monotonic() - t0
        server = EpisodeServer(spec.templates[0], seed, 0, ticks, radio=spec.radio)
        if sec:
            sec.wrap(W, "sense_frame", "encode SENSE")  # the name the tick loop calls
            sec.wrap(world, "_put", "publish (all puts)")
            sec.wrap(R.TickRouter, "broadcast", "radio route")
            sec.wrap(server, "sense_all", "world sense")
            sec.wrap(server, "step", "world step")
            sec.wrap(world, "_collect", "collect (incl. waits)")
        t_ep = time.monotonic()
        res, stats = world.run_episode(server)
        t_ep = time.monotonic() - t_ep
    finally:
        if sec:
            sec.restore()
        shutdown(world, session, procs, join_s=10)
    span = stamps[-1] - stamps[0] if len(stamps) > 1 else float("nan")
    (w0, k0, d0, p0), (w1, k1, d1, p1) = cpu_ticks[0], cpu_ticks[-1]
    gaps = max(1, len(stamps) - 1)  # tick intervals between the two samples
    deliveries = max(1, d1 - d0)
    out = {"n": n, "mode": mode, "ticks": res.ticks, "join_s": t_join, "handshake_s": stats["flood_s"],
           "ticks_s": span, "tps": (len(stamps) - 1) / span if span > 0 else float("nan"),
           "misses": stats["misses"], "miss_rate": stats["misses"] / (n * res.ticks),
           "errors": stats["errors"], "stale": stats["stale"],
           "delivered_per_tick": (res.log[-1]["delivered"] / res.ticks) if res.log else 0.0,
           "broadcasts_per_tick": 2 * n,  # every board sends a layer-0 and a layer-1 message
           # CPU between the first tick's end and the last's (handshake and start-up left out)
           "world_cpu_ms": 1e3 * (w1 - w0) / gaps, "workers_cpu_ms": 1e3 * (k1 - k0) / gaps,
           "world_us_per_delivery": 1e6 * (w1 - w0) / deliveries,
           "workers_us_per_delivery": 1e6 * (k1 - k0) / deliveries,
           "world_puts_per_tick": (p1 - p0) / gaps,
           "episode_s": t_ep}
    if sec:
        out["sections_ms"] = {k: 1e3 * v / res.ticks for k, v in sec.t.items()}
    if trace:
        out.update(latency(traces))
    return out


def latency(paths: list[str | None]) -> dict:
    logs = [np.load(p) for p in paths if p and os.path.exists(p)]
    if not logs:
        return {"lat_n": 0, "lat_p50_ms": float("nan"), "lat_p99_ms": float("nan")}
    a = np.concatenate(logs)
    sent = {(int(r[1]), int(r[2]), int(r[3])): r[5] for r in a[a[:, 0] == 0]}
    lat = [r[5] - sent[k] for r in a[a[:, 0] == 1]
           if (k := (int(r[1]), int(r[2]), int(r[3]))) in sent]
    lat = np.asarray(lat) * 1e3
    if lat.size == 0:
        return {"lat_n": 0, "lat_p50_ms": float("nan"), "lat_p99_ms": float("nan")}
    return {"lat_n": int(lat.size), "lat_p50_ms": float(np.percentile(lat, 50)),
            "lat_p99_ms": float(np.percentile(lat, 99)), "lat_max_ms": float(lat.max())}


def local_run(export: Path, n: int, ticks: int, seed: int = 0) -> dict:
    from swarmform.hil_sim.server import EpisodeServer
    from swarmform.hil_sim.templates import builtin
    from swarmform.runtime.engine import open_engine
    from swarmform.runtime.local import run_local

    server = EpisodeServer(builtin(SHAPE, n), seed, 0, ticks)
    engines = [open_engine("native", export, i, 5000) for i in range(n)]
    stamps, step = [], server.step

    def timed_step(actions):  # the same span as the Zenoh run's: first tick's end to the last's
        out = step(actions)
        stamps.append(time.monotonic())
        return out

    server.step = timed_step
    c0 = time.process_time()
    res, _ = run_local(server, engines)
    cpu = time.process_time() - c0
    return {"n": n, "ticks": res.ticks, "tps": (len(stamps) - 1) / (stamps[-1] - stamps[0]),
            "cpu_ms": 1e3 * cpu / res.ticks}


# ---- the CPU hog ---------------------------------------------------------------------------------
def _spin() -> None:
    while True:
        pass


def start_hog() -> mp.Process:
    """A busy loop pinned to the last core (a user's other work on the second core): the runtime's
    processes stay unpinned and share what is left."""
    p = mp.get_context("spawn").Process(target=_spin, daemon=True)
    p.start()
    os.sched_setaffinity(p.pid, {max(os.sched_getaffinity(0))})
    return p


# ---- the tables ---------------------------------------------------------------------------------
def realtime_sweep(args, export: Path, sizes: list[int], hog: bool, rows: dict) -> int | None:
    """N rising through `sizes` until the miss rate passes 1 %: the largest N under it."""
    title = " with a CPU hog on the second core" if hog else ""
    print(f"\n## 2{'b' if hog else ''}. realtime at {args.rate:g} Hz{title} ({args.rt_ticks} ticks; "
          f"miss = ACTION late for its tick)\n")
    hdr = ("| N | misses | miss rate | ticks/s | deliveries/tick | world puts/tick | world CPU ms/tick "
           "| workers CPU ms/tick | world CPU us/delivery | workers CPU us/delivery |")
    print(hdr + (" world-thread sections ms/tick |" if args.profile else ""))
    print("|---:" * 10 + "|" + ("---|" if args.profile else ""), flush=True)
    best = None
    spinner = start_hog() if hog else None
    try:
        for n in sizes:
            r = zenoh_run(export, n, args.rt_ticks, "realtime", rate=args.rate, profile=args.profile)
            r["hog"] = hog
            rows["realtime"].append(r)
            extra = ""
            if args.profile:
                extra = " " + ", ".join(f"{k} {v:.1f}" for k, v in r["sections_ms"].items()) + " |"
            print(f"| {n} | {r['misses']} | {100 * r['miss_rate']:.2f} % | {r['tps']:.2f} | "
                  f"{r['delivered_per_tick']:.0f} | {r['world_puts_per_tick']:.0f} | "
                  f"{r['world_cpu_ms']:.1f} | {r['workers_cpu_ms']:.1f} | {r['world_us_per_delivery']:.1f} | "
                  f"{r['workers_us_per_delivery']:.1f} |{extra}", flush=True)
            if r["miss_rate"] >= 0.01:
                break
            best = n
    finally:
        if spinner is not None:
            spinner.terminate()
            spinner.join(timeout=5)
    print(f"\nlargest N under 1 % misses at {args.rate:g} Hz{title}: {best if best is not None else 'none'}"
          f" (swept {','.join(map(str, sizes))})", flush=True)
    return best


# ---- the tables ---------------------------------------------------------------------------------
def build_export(model: Path) -> Path:
    out = Path(tempfile.mkdtemp(prefix="bench_rt_export_")) / "f32"
    subprocess.run([sys.executable, "-m", "swarmform.cli", "export", "--model", str(model), "--quant", "f32",
                    "--out", str(out), "--target", "rp2350", "--calib", "4"], check=True, cwd=REPO,
                   stdout=subprocess.DEVNULL)
    return out


def machine_note() -> str:
    return f"{os.cpu_count()} cores, CPU only, Python {sys.version.split()[0]}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, default=MODELS / "n10.pt")
    ap.add_argument("--export", type=Path, default=None, help="an export folder (default: build one)")
    ap.add_argument("--lockstep", default="10,28,100", help="team sizes of the lockstep table")
    ap.add_argument("--ticks", type=int, default=100, help="lockstep ticks per run")
    ap.add_argument("--realtime", default="60,100,140,180,200,220,254",
                    help="team sizes of the realtime sweep, in order; it stops after the first over 1 %%")
    ap.add_argument("--rt-ticks", type=int, default=150, help="realtime ticks per run (15 s at 10 Hz)")
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--latency", default="10,28", help="team sizes of the lockstep latency runs")
    ap.add_argument("--profile", action="store_true", help="world-thread sections in the realtime runs")
    ap.add_argument("--hog", action="store_true",
                    help="run the realtime sweep a second time beside a busy loop pinned to the last core")
    ap.add_argument("--quick", action="store_true", help="smoke run: N 4, few ticks, one run per table")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.quick:
        args.lockstep, args.ticks, args.realtime, args.rt_ticks, args.latency = "4", 10, "4", 10, "4"
    sizes = lambda s: [int(x) for x in s.split(",") if x]  # noqa: E731
    t_all = time.monotonic()
    export = args.export or build_export(args.model)
    print(f"# runtime bench: {machine_note()}; native boards, shape {SHAPE}, export {export}\n", flush=True)
    rows: dict = {"machine": machine_note(), "lockstep": [], "realtime": [], "latency": []}

    print(f"## 1. lockstep ticks/s ({args.ticks} ticks after the boards joined)\n")
    print("| N | Zenoh ticks/s | local ticks/s | Zenoh / local | deliveries/tick | world puts/tick "
          "| world CPU ms/tick | workers CPU ms/tick | CPU us/delivery (world + workers) "
          "| join s | handshake s |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|", flush=True)
    for n in sizes(args.lockstep):
        z = zenoh_run(export, n, args.ticks, "lockstep")
        loc = local_run(export, n, args.ticks)
        rows["lockstep"].append({"zenoh": z, "local": loc})
        print(f"| {n} | {z['tps']:.1f} | {loc['tps']:.1f} | {z['tps'] / loc['tps']:.2f} | "
              f"{z['delivered_per_tick']:.0f} | {z['world_puts_per_tick']:.0f} | {z['world_cpu_ms']:.1f} | "
              f"{z['workers_cpu_ms']:.1f} | "
              f"{z['world_us_per_delivery'] + z['workers_us_per_delivery']:.1f} | "
              f"{z['join_s']:.1f} | {z['handshake_s']:.2f} |", flush=True)

    best = None
    for hog in ([False, True] if args.hog else [False]):
        found = realtime_sweep(args, export, sizes(args.realtime), hog, rows)
        best = found if not hog else best
        rows["realtime_best_hog" if hog else "realtime_best"] = found

    print("\n## 3. board-to-board NEIGHBOUR_MSG latency through the world relay\n")
    print("| N | mode | deliveries | p50 ms | p99 ms | max ms |")
    print("|---:|---|---:|---:|---:|---:|", flush=True)
    lat_runs = [(n, "lockstep") for n in sizes(args.latency)]
    if best is not None and not args.quick:
        lat_runs.append((best, "realtime"))
    for n, mode in lat_runs:
        r = zenoh_run(export, n, args.rt_ticks if mode == "realtime" else min(args.ticks, 50), mode,
                      rate=args.rate, trace=True)
        rows["latency"].append(r)
        print(f"| {n} | {mode}{f' {args.rate:g} Hz' if mode == 'realtime' else ''} | {r['lat_n']} | "
              f"{r['lat_p50_ms']:.2f} | {r['lat_p99_ms']:.2f} | {r.get('lat_max_ms', float('nan')):.2f} |",
              flush=True)
    wall = time.monotonic() - t_all
    rows["wall_s"] = wall
    print(f"\nbench wall time {wall:.0f} s ({machine_note()})")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""What free-running time does to the swarm, one cause at a time, in emulated time (issue 27).

Native boards of the int8 RP2040 export, the safety layer on, the benchmark's episodes, each row a
timing model of the team (runtime/free_local.py; the lockstep rows are runtime/local.py):

  lockstep                    every board senses the world's step and acts before the next
  lockstep, motion gain       lockstep, each robot moving and turning 1 / (1 + drift_i) of what it
                              commands: the odometry error a crystal off by drift_i alone causes
  free, drift 0, S=1          own phase, nominal rate; the world steps once a tick, so every board
                              senses the same snapshot (the Zenoh free mode's world)
  free, drift 2 %, S=1        the Zenoh free mode: own phase, own rate, one world step a tick
  free, drift 0, S=10         own phase, nominal rate, the world in 10 substeps a tick: each board
                              senses the world as it is at its own tick, its action applies from
                              the instant it lands (S=1 rows: each step applies the last ACTION in)
  free, drift 2 %, S=10       both: the faithful free-running model
  ... + phase lock            the boards' phase lock on (runtime/board_clock.py, gain CLOCK_SYNC):
                              each board moves its ticks by when its neighbours' messages come
The free rows without "phase lock" run with the lock off.  Scored as BENCHMARK.md (succ@0.25d,
worst robot, match_d in d, coll/N: contact onsets per tick).  Every run replays exactly.

    python bench/free_clock.py [--n 10] [--episodes 1] [--model models/n10.pt] [--loss 0]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from swarmform.export.commands import export
from swarmform.hil_sim.radio import RadioConfig
from swarmform.hil_sim.scoring import summarize
from swarmform.hil_sim.server import EpisodeServer
from swarmform.hil_sim.templates import builtin
from swarmform.models import DIR as MODELS
from swarmform.runtime.board_clock import DRIFT, BoardClock
from swarmform.runtime.engine import open_engine
from swarmform.runtime.free_local import run_free_local
from swarmform.runtime.local import run_local
from swarmform.spec.link_timing import CLOCK_SYNC, free_layer_timeout_ms
from swarmform.spec.world import horizon_for

SHAPES = ("triangular", "hexagonal", "circular", "rectangular")
ROWS = (("lockstep", None, None, 0.0), ("lockstep, motion gain", None, "gain", 0.0),
        ("free, drift 0, S=1", 1, 0.0, 0.0), ("free, drift 2 %, S=1", 1, DRIFT, 0.0),
        ("free, drift 0, S=10", 10, 0.0, 0.0), ("free, drift 2 %, S=10", 10, DRIFT, 0.0),
        ("free, drift 2 %, S=1, phase lock", 1, DRIFT, CLOCK_SYNC),
        ("free, drift 2 %, S=4, phase lock", 4, DRIFT, CLOCK_SYNC),
        ("free, drift 2 %, S=10, phase lock", 10, DRIFT, CLOCK_SYNC))
# S=1 is the Zenoh free mode's world: each step applies the last ACTION in, whole


def episode(export_dir: Path, n: int, shape: str, ep: int, loss: float, substeps, drift, sync: float):
    radio = RadioConfig(loss=loss)
    free = substeps is not None
    server = EpisodeServer(builtin(shape, n), 0, ep, horizon_for(n), radio=radio,
                           substeps=substeps if free else 1)
    timeout = free_layer_timeout_ms(10.0) if free else 5000
    engines = [open_engine("native", export_dir, i, timeout) for i in range(n)]
    if free:
        return run_free_local(server, engines, drift=drift, sync=sync,
                              actuation="latest" if substeps == 1 else "landed")
    if drift == "gain":  # each robot moves 1 / (1 + drift_i) of its command: what its crystal does
        gain = np.array([1.0 / (1.0 + BoardClock(0, i, ep).drift) for i in range(n)])[:, None]
        step = server.step
        server.step = lambda a: step(np.asarray(a) * gain)
    return run_local(server, engines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--episodes", type=int, default=1, help="episodes a shape")
    ap.add_argument("--model", default=str(MODELS / "n10.pt"), help="a checkpoint (exported to int8 here)")
    ap.add_argument("--rows", default=None, help="row numbers to run, e.g. 0,8 (default: all)")
    ap.add_argument("--loss", type=float, default=0.0, help="radio loss probability")
    args = ap.parse_args(argv)
    print(f"N = {args.n}, {args.episodes} episode(s) a shape, loss {args.loss:g}, "
          f"{Path(args.model).name} int8")
    print("| timing | succ@0.25d | worst robot | match_d mean | match_d max | coll/N | wall s |")
    print("|---|---:|---:|---:|---:|---:|---:|", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        exp = Path(tmp) / "int8"
        export(args.model, "int8", exp, "rp2040", 32, False, log=lambda *a: None)
        rows = ROWS if args.rows is None else [ROWS[int(k)] for k in args.rows.split(",")]
        for label, substeps, drift, sync in rows:
            t0 = time.perf_counter()
            scores, coll = [], []
            for shape in SHAPES:
                for ep in range(args.episodes):
                    res, _ = episode(exp, args.n, shape, ep, args.loss, substeps, drift, sync)
                    scores.append(res.score)
                    coll.append(res.collisions)
            m = summarize(scores, np.array(coll), args.n)
            worst = max(s.match_d for s in scores)
            print(f"| {label} | {m['succ@0.25d']:.3f} | {m['worst_robot']:.3f} | {m['match_d']:.3f} | "
                  f"{worst:.3f} | {m['coll_per_n']:.2f} | {time.perf_counter() - t0:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

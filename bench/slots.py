"""The slot flood (runtime/slots.py) under radio loss: how often every robot claims the right slot,
and in how many rounds, with no one to correct a claim.

For each team size and loss, episodes 0..K-1 of seed 0 (the starts `swarmform eval` and `run` use):
the boards' start graph, their codes, and the world's radio (hil_sim.radio, each transmission its
own loss draws, a finished board's answers included) drive `slots.run_lossy`, every board's round
ending together as if each waited for its timeout (0.5 s in `swarmform run`).  "right" counts the
episodes where every claim is the rank the world computes; "duplicates" the episodes where two
robots claim one slot.

    python bench/slots.py [--n 10,21] [--loss 0,0.2,0.5,0.9] [--episodes 100]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from swarmform.hil_sim.server import EpisodeServer, RadioConfig
from swarmform.hil_sim.templates import builtin
from swarmform.runtime.slots import run_lossy


def flood(n: int, loss: float, episode: int) -> tuple[bool, bool, int]:
    """(every claim right, some slot claimed twice, rounds) of one episode's flood."""
    srv = EpisodeServer(builtin("hexagonal", n), 0, episode, 1, radio=RadioConfig(loss=loss))
    neighbours = [srv.start_neighbours(i) for i in range(n)]
    z0 = [srv.latent(i)[0] for i in range(n)]
    slots, rounds = run_lossy(z0, neighbours, lambda i, k: [j for j, _ in srv.radio.route(i, 2, tick=-1 - k)])
    return slots == srv.slots.tolist(), len(set(slots)) < n, rounds


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", default="10,21", help="team sizes")
    ap.add_argument("--loss", default="0,0.2,0.5,0.9", help="radio loss probabilities")
    ap.add_argument("--episodes", type=int, default=100)
    args = ap.parse_args(argv)
    print(f"slot flood, {args.episodes} episodes per row, seed 0; rounds end together (each its timeout)\n")
    print("| N | loss | right | duplicates | rounds mean | rounds max | wall s |")
    print("|---:|---:|---:|---:|---:|---:|---:|", flush=True)
    for n in (int(x) for x in args.n.split(",")):
        for loss in (float(x) for x in args.loss.split(",")):
            t0 = time.perf_counter()
            rows = [flood(n, loss, e) for e in range(args.episodes)]
            right, dup, rounds = (np.array(c) for c in zip(*rows, strict=True))
            print(f"| {n} | {loss:g} | {int(right.sum())}/{len(rows)} | {int(dup.sum())} | "
                  f"{rounds.mean():.2f} | {rounds.max()} | {time.perf_counter() - t0:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

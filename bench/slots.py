"""The slot flood (runtime/slots.py) under radio loss: how often every robot claims the right slot,
and in how many rounds, with no one to correct a claim.

For each team size and loss, episodes 0..K-1 of seed 0 (the starts `swarmform eval` and `run` use):
the boards' start graph, their codes, and the world's radio (hil_sim.radio, each transmission its
own loss draw, a finished board's answers and repeats included) drive `slots.run_lossy`, every
board's round ending together as if each waited for its timeout (0.5 s in `swarmform run`).
"right" counts the episodes where every claim is the rank the world computes; "duplicates" those
where two robots claim one slot; "provisional" those where some board passed max_rounds (2N + 2)
short of codes and claimed on what it knew; "conflicts" the messages in which a board heard its own
(provisional) claim from another robot; "revisions" the times a claim changed once made.  Rounds:
until every board's claim is final (a board finishes with every code).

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


def flood(n: int, loss: float, episode: int) -> tuple[bool, bool, int, dict]:
    """(every claim right, some slot claimed twice, rounds, counts) of one episode's flood."""
    srv = EpisodeServer(builtin("hexagonal", n), 0, episode, 1, radio=RadioConfig(loss=loss))
    neighbours = [srv.start_neighbours(i) for i in range(n)]
    z0 = [srv.latent(i)[0] for i in range(n)]
    slots, rounds, counts = run_lossy(z0, neighbours,
                                      lambda i, k: [j for j, _ in srv.radio.route(i, 2, tick=-1 - k)])
    return slots == srv.slots.tolist(), len(set(slots)) < n, rounds, counts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", default="10,21", help="team sizes")
    ap.add_argument("--loss", default="0,0.2,0.5,0.9", help="radio loss probabilities")
    ap.add_argument("--episodes", type=int, default=100)
    args = ap.parse_args(argv)
    print(f"slot flood, {args.episodes} episodes per row, seed 0; rounds end together (each its timeout)\n")
    print("| N | loss | right | duplicates | provisional | conflicts | revisions | rounds mean | rounds max "
          "| wall s |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|", flush=True)
    for n in (int(x) for x in args.n.split(",")):
        for loss in (float(x) for x in args.loss.split(",")):
            t0 = time.perf_counter()
            rows = [flood(n, loss, e) for e in range(args.episodes)]
            right, dup, rounds = (np.array(c) for c in list(zip(*rows, strict=True))[:3])
            counts = [r[3] for r in rows]
            prov = sum(c["provisional"] > 0 for c in counts)
            conflicts, revisions = (sum(c[k] for c in counts) for k in ("conflicts", "revisions"))
            print(f"| {n} | {loss:g} | {int(right.sum())}/{len(rows)} | {int(dup.sum())} | {prov} | "
                  f"{conflicts} | {revisions} | {rounds.mean():.2f} | {rounds.max()} | "
                  f"{time.perf_counter() - t0:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

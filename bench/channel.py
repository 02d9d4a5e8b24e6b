"""What one shared channel does to a lockstep tick, by preset and team size (hil_sim/channel.py).

    python bench/channel.py [--n 10,21,50,100] [--episodes 16] [--ticks 20]

The robots stand at the benchmark's start positions of seed 0 (every robot within r_comm of a
few others, the team in a square of the benchmark's size), which stay put: the figures are the
channel's alone, with no policy.  Per preset and N: the channel's utilisation (% of the tick on the
air), and per robot and tick the frames that collided, never got on the air, came in after the
receiver's window (per receiver in range) and were dropped at a full receive queue; then the share
of (kept neighbour, layer) copies a board had on time.  Today's frames: 132 B and 80 B on the wire
(hidden 32, int8), 3.49 ms of channel a robot and tick at 1 Mbit/s with the mean backoff.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from swarmform.hil_sim import channel as C
from swarmform.hil_sim.radio import DESIGN_WIRE_BYTES, in_range
from swarmform.hil_sim.start import sample_batch
from swarmform.spec.channel import CHANNELS
from swarmform.spec.world import DEFAULT


def measure(preset: str, n: int, episodes: int, ticks: int) -> dict:
    ch = CHANNELS[preset]
    pos = np.asarray(sample_batch(n, 0, episodes, DEFAULT).pos)
    hear, kept = in_range(pos, DEFAULT.r_comm), C.kept_neighbours(pos, DEFAULT.r_comm)
    rng = np.random.default_rng(0)
    sums = {"busy": 0.0, "collided": 0, "unsent": 0, "late": 0, "queue": 0, "kept_on_time": 0, "kept": 0}
    for _ in range(ticks):
        backoff = rng.integers(0, ch.cw_min + 1, (episodes, 2, n))
        none = np.zeros((episodes, 2, n, n), dtype=bool)
        res = C.simulate(ch, backoff, hear, kept, none, DESIGN_WIRE_BYTES)
        on_time = ~res.lost & ~res.late  # [episode, layer, sender, receiver]
        want = kept.transpose(0, 2, 1)[:, None]  # [episode, 1, sender, receiver]: receiver keeps sender
        sums["busy"] += float(res.busy_us.sum())
        sums["collided"] += int(res.collided.sum())
        sums["unsent"] += int(res.unsent.sum())
        sums["late"] += int((res.late & hear[:, None]).sum())
        sums["queue"] += int(res.queue_dropped.sum())
        sums["kept_on_time"] += int((on_time & want).sum())
        sums["kept"] += 2 * int(want.sum())
    per = episodes * ticks * n
    return {"utilisation": 100.0 * sums["busy"] / (episodes * ticks * C.TICK_US),
            "collided": sums["collided"] / per, "unsent": sums["unsent"] / per, "late": sums["late"] / per,
            "queue": sums["queue"] / per, "kept_on_time": sums["kept_on_time"] / max(1, sums["kept"])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", default="10,21,50,100", help="team sizes")
    ap.add_argument("--episodes", type=int, default=16)
    ap.add_argument("--ticks", type=int, default=20, help="ticks per episode (fresh backoffs each)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    print(f"{'preset':<12}{'N':>5}{'util %':>9}{'collided':>10}{'unsent':>9}{'late':>8}{'queue':>8}"
          f"{'kept on time':>14}")
    for preset in CHANNELS:
        for n in (int(x) for x in args.n.split(",")):
            m = measure(preset, n, args.episodes, args.ticks)
            print(f"{preset:<12}{n:>5}{m['utilisation']:>9.1f}{m['collided']:>10.3f}{m['unsent']:>9.3f}"
                  f"{m['late']:>8.3f}{m['queue']:>8.3f}{m['kept_on_time']:>14.3f}", flush=True)
    print(f"per robot and tick except util and kept on time; {args.episodes} episodes x {args.ticks} "
          f"ticks of seed 0's start positions; wall {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
